"""Image and label files on disk: the one place that lists, names and reads them.

Annotation (:mod:`flower_seg_ros.annotation`, :mod:`flower_seg_ros.core.annotations`),
training (:mod:`flower_seg_ros.core.training`), evaluation and the tools read photographs,
masks and traces through this module, so that they all agree on what a file holds:

* **Images**: files whose extension is in :data:`IMAGE_EXTENSIONS` (case-insensitive; hidden
  files are skipped). :func:`images_by_stem` refuses two images of one folder that share a stem
  (``a.jpg`` and ``a.png``): they would share one label file. :func:`load_image` reads any of
  them as ``uint8`` H×W×3 RGB (pixels as stored: EXIF orientation is ignored, like the masks);
  :func:`load_photo` is the same decoding with the checks a training or test photograph needs.
* **Masks**: ``<stem>.png``, one channel (or three equal ones), 0/255 or 0/1, the image's size
  (:func:`load_mask`). ``flower-seg annotate`` writes 0/255.
* **Traces**: ``<stem>.traces.png`` beside the mask, uint8, the image's size: 0 not traced,
  1 background trace, 2 flower trace (:func:`load_traces`).

The annotation layout keeps the label files of ``DIR/<stem>.jpg`` in ``DIR/masks/``
(:func:`mask_path`, :func:`traces_path`); a folder of masks and traces is read by
:func:`labels_by_stem`. Every reader raises :class:`LabelFileError` (a ``ValueError``) naming the
file and the reason.
"""

from pathlib import Path

import cv2
import numpy as np

#: Extensions of image files (lower case).
IMAGE_EXTENSIONS = ('.png', '.jpg', '.jpeg', '.bmp', '.tif', '.tiff', '.webp', '.ppm')
#: Sub-folder of a photo folder that holds its label files (the annotation layout).
MASKS_DIR = 'masks'
#: File-name ending of the freehand traces beside a mask (``masks/<stem>.traces.png``).
TRACES_SUFFIX = '.traces.png'
#: Values of a traces file.
TRACE_NONE, TRACE_BACKGROUND, TRACE_FLOWER = 0, 1, 2
#: Real photographs smaller than this on either side are refused as training or test images.
MIN_PHOTO_SIDE = 64


class LabelFileError(ValueError):
    """An image or label file that cannot be used (missing, undecodable, wrong size or values)."""


# ------------------------------------------------------------------------------------------
# Listing and naming

def is_image_file(path):
    """Return True if ``path`` is a file with an image extension that is not hidden."""
    path = Path(path)
    return (path.suffix.lower() in IMAGE_EXTENSIONS and not path.name.startswith('.')
            and path.is_file())


def list_images(folder):
    """Return the image files directly inside ``folder``, sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if is_image_file(p))


def images_by_stem(folder):
    """Return the images of ``folder`` as ``{stem: path}``, sorted by name.

    Raises:
        LabelFileError when two images share a stem (``a.jpg`` and ``a.png``), naming both:
        they would share one mask file.
    """
    stems = {}
    for path in list_images(folder):
        if path.stem in stems:
            raise LabelFileError(
                f'root: two images share the stem {path.stem!r}: {stems[path.stem]} and '
                f'{path}; their labels would share one file, so rename or move one')
        stems[path.stem] = path
    return stems


def labels_by_stem(mask_dir):
    """Masks and traces of ``mask_dir`` by stem: ``({stem: mask}, {stem: traces})``.

    An absent folder holds none. Raises :class:`LabelFileError` when two masks share a stem.
    """
    masks, traces = {}, {}
    if not Path(mask_dir).is_dir():
        return masks, traces
    for path in list_images(mask_dir):
        if path.name.lower().endswith(TRACES_SUFFIX):
            traces[path.name[:-len(TRACES_SUFFIX)]] = path
            continue
        if path.stem in masks:
            raise LabelFileError(f'root: two masks share the stem {path.stem!r}: '
                                 f'{masks[path.stem]} and {path}')
        masks[path.stem] = path
    return masks, traces


def mask_path(folder, stem):
    """Return ``folder/masks/<stem>.png``."""
    return Path(folder) / MASKS_DIR / f'{stem}.png'


def traces_path(folder, stem):
    """Return ``folder/masks/<stem>.traces.png``."""
    return Path(folder) / MASKS_DIR / f'{stem}{TRACES_SUFFIX}'


# ------------------------------------------------------------------------------------------
# Reading

def image_size(path):
    """Return ``(height, width)`` of an image file from its header, without decoding it.

    Raises:
        LabelFileError when the file is missing or is not an image PIL can identify.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            width, height = image.size
    except (OSError, UnidentifiedImageError, Image.DecompressionBombError) as error:
        raise LabelFileError(f'{Path(path).name} is not a readable image ({error})') from None
    return height, width


def _decode(path, what):
    """Return ``(path, array)``: the file decoded as stored (OpenCV, any depth and channels)."""
    path = Path(path)
    if not path.is_file():
        raise LabelFileError(f'path: {what} file {path} does not exist')
    data = np.fromfile(str(path), dtype=np.uint8)
    array = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if array is None or array.size == 0:  # a file cut short does not decode either
        raise LabelFileError(f'path: {path} is not a readable image')
    return path, array


def load_image(path):
    """Read an image file as ``uint8`` H×W×3 RGB.

    Alpha is dropped, grey images are expanded to three channels and 16-bit images are
    scaled to 8 bits. EXIF orientation is ignored (pixels as stored, like the masks).

    Raises:
        LabelFileError naming the file if it is missing or cannot be decoded.
    """
    path, image = _decode(path, 'image')
    if image.dtype == np.uint16:
        image = ((image.astype(np.uint32) + 128) // 257).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise LabelFileError(f'path: {path} has unsupported pixel type {image.dtype} '
                             f'(expected 8- or 16-bit)')
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = cv2.cvtColor(image[:, :, 0], cv2.COLOR_GRAY2RGB)
    elif image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    else:
        raise LabelFileError(f'path: {path} has unsupported shape {image.shape}')
    return np.ascontiguousarray(image)


def load_photo(path, min_side=MIN_PHOTO_SIDE):
    """Read a colour photograph for training or testing as ``uint8`` H×W×3 RGB.

    Decoded as :func:`load_image`, but a photograph that carries no colour (grey-scale), is
    stored in CMYK (print separations, whose colours decoders convert differently) or is
    smaller than ``min_side`` pixels on a side is refused (from its header) rather than
    converted.

    Raises:
        LabelFileError naming the file and the reason.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with Image.open(path) as photo:
            mode, (width, height) = photo.mode, photo.size
    except (OSError, UnidentifiedImageError, Image.DecompressionBombError) as error:
        raise LabelFileError(f'path: {path} is not a readable image ({error})') from None
    if mode == 'CMYK':
        raise LabelFileError(f'path: {path} is a CMYK image; expected an RGB photograph')
    if mode in ('1', 'L', 'LA', 'I', 'I;16', 'F'):
        raise LabelFileError(f'path: {path} is a grey-scale image (mode {mode}); expected an '
                             'RGB photograph')
    if min(width, height) < min_side:
        raise LabelFileError(f'path: {path} is {width}x{height}, smaller than {min_side} px on '
                             'a side')
    return load_image(path)


def _one_channel(array, path, what, expected):
    """Return the first channel of ``array`` after checking the colour channels agree."""
    if array.ndim == 2:
        return array
    channels = array[:, :, :3] if array.shape[2] >= 3 else array
    if array.shape[2] == 4 and np.any(array[:, :, 3] != array[:, :, 3].flat[0]):
        raise LabelFileError(f'path: {what} {path} has a varying alpha channel; expected '
                             f'{expected}')
    first = channels[:, :, 0]
    if any(np.any(channels[:, :, c] != first) for c in range(1, channels.shape[2])):
        raise LabelFileError(f'path: {what} {path} is a colour image (its channels differ); '
                             f'expected {expected}')
    return first


def _check_shape(array, shape, path, what, image_path):
    if shape is not None and tuple(array.shape) != tuple(shape[:2]):
        image_text = f'image {image_path}' if image_path is not None else 'the photo'
        raise LabelFileError(
            f'path: {what} {path} is {array.shape[1]}x{array.shape[0]} (WxH) but {image_text} '
            f'is {shape[1]}x{shape[0]}: this {what} belongs to another image size')


def load_mask(path, shape=None, image_path=None):
    """Read a binary mask file (0/255 or 0/1) as a bool H×W array.

    Args:
        path: the mask file.
        shape: optional (H, W[, C]) the mask must match (the image's shape).
        image_path: optional image file named in the size-mismatch message.

    Raises:
        LabelFileError naming the file if it is unreadable, not binary (values other than
        0/255 or 0/1, or differing colour channels), or of a different size than ``shape``
        (naming the image too when ``image_path`` is given).
    """
    path, mask = _decode(path, 'mask')
    mask = _one_channel(mask, path, 'mask', 'a single-channel binary mask (0/255 or 0/1)')
    values = np.unique(mask)
    value_set = set(values.tolist())
    if not (value_set <= {0, 1} or value_set <= {0, 255}):
        shown = values[:8].tolist()
        raise LabelFileError(f'path: mask {path} is not binary: holds values {shown}'
                             + (' ...' if values.size > 8 else '') + ' (expected 0/255 or 0/1)')
    _check_shape(mask, shape, path, 'mask', image_path)
    return mask > 0


def load_traces(path, shape=None, image_path=None):
    """Read a traces file (0 not traced, 1 background, 2 flower) as a uint8 H×W array.

    Raises:
        LabelFileError naming the file if it is unreadable, holds other values or channels
        that differ, or is of a different size than ``shape`` (naming the image too).
    """
    path, traces = _decode(path, 'traces')
    traces = _one_channel(traces, path, 'traces', 'one channel of 0/1/2')
    if traces.dtype != np.uint8:
        raise LabelFileError(f'path: traces {path} has pixel type {traces.dtype}; expected '
                             'uint8')
    values = np.unique(traces)
    if not set(values.tolist()) <= {TRACE_NONE, TRACE_BACKGROUND, TRACE_FLOWER}:
        raise LabelFileError(f'path: traces {path} holds values {values[:8].tolist()} '
                             '(expected 0 not traced, 1 background, 2 flower)')
    _check_shape(traces, shape, path, 'traces', image_path)
    return np.ascontiguousarray(traces)
