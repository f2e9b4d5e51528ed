"""Real data sources of the fine-tuning batches: flowerless real tiles and blossom cut-outs.

* :class:`NegativeBank`: real orchard photographs without flowers (``shared/data/
  real_negatives/train``, one sub-folder per source), every pixel background. They are the
  pure negatives of the batches and the backgrounds the blossoms are pasted onto.
* :class:`Cutout`: one blossom with a soft alpha, cut from a real photograph along a VIA
  polygon (:func:`fruitcount_cutouts`) or from a rendered scene along its flower mask
  (:func:`synthetic_cutouts`).
* :func:`partial_label_bank`: real photographs whose only labels are blossom polygons (VIA),
  every other pixel ``IGNORE``: the network learns real blossoms in their real context without
  being told that the unlabelled blossoms beside them are background.
* :func:`load_labelled_bank`: a user's labelled photographs at network resolution, fully
  labelled (a mask) or partly (freehand traces, the untraced pixels ``IGNORE``), their
  targets from :func:`load_target`.

A file that cannot serve (corrupt, grey-scale, CMYK, tiny, a mask of another size) is skipped
and listed in the bank's ``skipped`` with its path and the reason; loading goes on.
"""

from dataclasses import dataclass, field
import pathlib

import cv2
from flower_seg_ros.core import datasets, label_files
from flower_seg_ros.core.training.loop import IGNORE
from flower_seg_ros.core.training.scenes import default_scale_for, SceneBank
import numpy as np


@dataclass
class NegativeBank:
    """Flowerless real photographs in memory (uint8 RGB), with their source and path."""

    images: list = field(default_factory=list)
    sources: list = field(default_factory=list)
    paths: list = field(default_factory=list)
    skipped: list = field(default_factory=list)  # (path, reason) of the files not loaded

    def __len__(self):
        return len(self.images)

    @classmethod
    def load(cls, root, limit=None, progress=False):
        """Load the images under ``root``: one sub-folder per source, or images directly.

        ``limit`` keeps at most that many images per source (in name order). Raises
        ValueError when ``root`` is missing or holds no image at all.
        """
        from tqdm import tqdm
        root = pathlib.Path(root)
        if not root.is_dir():
            raise ValueError(f'negatives: {root} is not a folder')
        folders = sorted(p for p in root.iterdir() if p.is_dir()) or [root]
        bank = cls()
        files = []
        for folder in folders:
            source = folder.name if folder != root else root.name
            found = label_files.list_images(folder)[:limit]
            files += [(source, path) for path in found]
        if not files:
            raise ValueError(f'negatives: no images in {root} or its sub-folders')
        for source, path in tqdm(files, desc='negatives', disable=not progress,
                                 dynamic_ncols=True):
            try:
                image = label_files.load_photo(path)
            except ValueError as error:
                bank.skipped.append((str(path), str(error)))
                continue
            bank.images.append(image)
            bank.sources.append(source)
            bank.paths.append(str(path))
        if not bank.images:
            raise ValueError(f'negatives: none of the {len(files)} images in {root} could be '
                             f'read (first: {bank.skipped[0][1]})')
        return bank

    def source_names(self):
        """Return the sources in first-seen order."""
        return list(dict.fromkeys(self.sources))


@dataclass
class Cutout:
    """A blossom to paste: RGB pixels and a soft alpha (float32 in [0, 1]) of the same size."""

    rgb: np.ndarray
    alpha: np.ndarray
    origin: str = ''

    @property
    def diameter(self):
        """Return the equivalent circle diameter, in pixels, of the opaque part (alpha > 0.5)."""
        return float(2.0 * np.sqrt(np.count_nonzero(self.alpha > 0.5) / np.pi))


def _cut(image, mask, origin, margin=3, feather=0.8):
    ys, xs = np.nonzero(mask)
    if ys.size < 9:
        return None
    h, w = mask.shape
    y0, y1 = max(0, ys.min() - margin), min(h, ys.max() + margin + 1)
    x0, x1 = max(0, xs.min() - margin), min(w, xs.max() + margin + 1)
    alpha = mask[y0:y1, x0:x1].astype(np.float32)
    alpha = cv2.GaussianBlur(alpha, (0, 0), feather)
    return Cutout(np.ascontiguousarray(image[y0:y1, x0:x1]), alpha, origin)


def _via_photos(folder, via_names, skipped):
    """Yield ``(name, image, regions)`` of the labelled photographs of VIA files in ``folder``.

    Photographs without a region are left out; unreadable ones are appended to ``skipped`` as
    ``(path, reason)``. A missing annotation file raises ValueError.
    """
    folder = pathlib.Path(folder)
    paths = [folder / name for name in via_names]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise ValueError(f'via_names: annotation files not found: {", ".join(missing)}')
    for name, regions in sorted(datasets.parse_via(paths).items()):
        if not regions:
            continue
        try:
            image = label_files.load_photo(folder / name)
        except ValueError as error:
            skipped.append((str(folder / name), str(error)))
            continue
        yield name, image, regions


def fruitcount_cutouts(folder=datasets.FRUITCOUNT, via_names=('via_train.json',)):
    """Cut the labelled blossoms (VIA polygons) of ``folder`` out of their photographs.

    Only the annotation files named in ``via_names`` are used, so the photographs of the
    others (FruitCount's ``via_val.json``: ``Tree_9_East_a``) stay out of training and measure
    recall on blossoms the network never saw. Returns ``(cutouts, skipped)``.
    """
    cutouts, skipped = [], []
    for name, image, regions in _via_photos(folder, via_names, skipped):
        for k, shape in enumerate(regions):
            cut = _cut(image, datasets.shape_mask(shape, image.shape), f'{name}#{k}')
            if cut is not None:
                cutouts.append(cut)
    return cutouts, skipped


def partial_label_bank(folder=datasets.FRUITCOUNT, via_names=('via_train.json',), scale=0.5,
                       teacher=None, margin=8, dark=0.3, teacher_below=0.05, traces_dir=None):
    """Photographs of ``folder`` with their VIA blossom polygons, at network ``scale``.

    Targets: 1 inside a polygon; 0 (background) for pixels farther than ``margin`` network
    pixels from every polygon that are dark (HSV value < ``dark``: petals never are) or that
    ``teacher`` (a callable giving the flower probability of an image, e.g. the weights being
    continued) scores below ``teacher_below``; :data:`IGNORE` everywhere else, because sparse
    labels leave many visible blossoms unmarked. Without any background the network learns
    that every pixel of such a photograph is flower.

    ``traces_dir`` (``<stem>.traces.png`` files of ``flower-seg annotate``, e.g.
    :data:`~flower_seg_ros.core.datasets.FRUITCOUNT_TRACES`) adds what a person traced: its
    background traces are background (outside the polygons), its flower traces flower. A traced
    photograph of ``folder`` without a polygon in any ``via_*.json`` joins with its traces
    alone; one with polygons only in other VIA files (e.g. the held-out ``via_val.json``) stays
    out. Photographs without a polygon or traces are left out; unreadable ones are listed in
    the bank's ``skipped``. Returns a :class:`SceneBank` (``flowers`` = targets).
    """
    from flower_seg_ros.core.portraits import resize_image
    images, targets, skipped, names, full_shapes = [], [], [], [], []
    for name, image, regions in _via_photos(folder, via_names, skipped):
        labelled = np.logical_or.reduce([datasets.shape_mask(s, image.shape) for s in regions])
        small = resize_image(image, scale)
        size = (small.shape[1], small.shape[0])
        labelled = cv2.resize(labelled.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
        target = np.where(labelled > 0, 1, IGNORE).astype(np.uint8)
        far = cv2.distanceTransform((labelled == 0).astype(np.uint8), cv2.DIST_L2, 3) > margin
        sure = cv2.cvtColor(small, cv2.COLOR_RGB2HSV)[..., 2] < dark * 255
        if teacher is not None:
            sure |= np.asarray(teacher(small)) < teacher_below
        target[far & sure] = 0
        images.append(small)
        targets.append(target)
        names.append(name)
        full_shapes.append(image.shape[:2])
    if traces_dir is not None:
        _add_traces(pathlib.Path(folder), pathlib.Path(traces_dir), scale, images, targets,
                    names, full_shapes, skipped)
    bank = SceneBank.from_arrays(images, targets)
    bank.skipped = skipped
    bank.names = names
    return bank


def _add_traces(folder, traces_dir, scale, images, targets, names, full_shapes, skipped):
    """Apply the traces of ``traces_dir`` to the loaded photographs; add traced-only ones."""
    from flower_seg_ros.core.portraits import resize_image
    with_polygons = {n for n, r in datasets.parse_via(sorted(folder.glob('via_*.json'))).items()
                     if r}
    loaded = {name: i for i, name in enumerate(names)}
    photos = label_files.images_by_stem(folder)
    for stem, path in sorted(label_files.labels_by_stem(traces_dir)[1].items()):
        if stem not in photos:
            continue
        photo = photos[stem]
        name = photo.name
        if name not in loaded and name in with_polygons:
            continue                        # labelled for another purpose, e.g. held out
        try:
            if name in loaded:
                shape = images[loaded[name]].shape[:2]
                full = label_files.load_traces(path, shape=full_shapes[loaded[name]],
                                               image_path=photo)
            else:
                image = label_files.load_photo(photo)
                full = label_files.load_traces(path, shape=image.shape[:2], image_path=photo)
                small = resize_image(image, scale)
                shape = small.shape[:2]
        except ValueError as error:
            skipped.append((str(path), str(error)))
            continue
        traces = cv2.resize(full, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
        if name in loaded:
            target = targets[loaded[name]]
        else:
            target = np.full(shape, IGNORE, np.uint8)
            images.append(small)
            targets.append(target)
            names.append(name)
            full_shapes.append(image.shape[:2])
        target[(traces == label_files.TRACE_BACKGROUND) & (target != 1)] = 0
        target[traces == label_files.TRACE_FLOWER] = 1


def synthetic_cutouts(images, flower_masks, rng, limit=400, min_area=25):
    """Cut up to ``limit`` rendered blossoms (connected flower components) out of scenes."""
    candidates = []
    for i, mask in enumerate(flower_masks):
        n, labels, stats, _ = cv2.connectedComponentsWithStats(
            (np.asarray(mask) > 0).astype(np.uint8), connectivity=8)
        for k in range(1, n):
            if stats[k, cv2.CC_STAT_AREA] >= min_area:
                candidates.append((i, k, labels))
    cutouts = []
    if not candidates:
        return cutouts
    order = rng.permutation(len(candidates))[:limit]
    for j in sorted(order):
        i, k, labels = candidates[j]
        cut = _cut(images[i], labels == k, f'synthetic:{i}#{k}', margin=2, feather=0.6)
        if cut is not None:
            cutouts.append(cut)
    return cutouts


def load_target(sample, shape):
    """Training target of a labelled ``sample`` at full size: 1 flower, 0 background, IGNORE.

    A mask (``sample.mask_path``) labels every pixel; without one, the freehand traces
    (``sample.traces_path``: 2 flower, 1 background) label the traced pixels and every other
    pixel is :data:`IGNORE`. ``shape`` is the photograph's; a label file of another size, an
    unreadable one or a sample without labels raises ValueError naming the file.
    """
    if sample.mask_path is not None:
        mask = label_files.load_mask(sample.mask_path, shape=shape, image_path=sample.image_path)
        return mask.astype(np.uint8)
    if sample.traces_path is None:
        raise ValueError(f'sample: {sample.image_path} has neither a mask nor traces')
    traces = label_files.load_traces(sample.traces_path, shape=shape, image_path=sample.image_path)
    target = np.full(traces.shape, IGNORE, np.uint8)
    target[traces == label_files.TRACE_BACKGROUND] = 0
    target[traces == label_files.TRACE_FLOWER] = 1
    return target


def load_labelled_bank(samples, scale=None, progress=True):
    """Load labelled samples (``datasets.Sample``) resized to network resolution.

    Targets come from :func:`load_target` (``IGNORE`` where a partly labelled photograph is
    not traced). Samples without labels, whose image or label file cannot be read, or whose
    label file is of another size, are skipped and listed in the bank's ``skipped``;
    ValueError when none is left. The bank's ``samples`` are the loaded ones, in order.
    """
    from tqdm import tqdm

    from flower_seg_ros.core.portraits import resize_image
    images, targets, skipped, loaded = [], [], [], []
    for sample in tqdm(samples, desc='load', disable=not progress, dynamic_ncols=True):
        if sample.mask_path is None and sample.traces_path is None:
            skipped.append((str(sample.image_path), 'unlabelled (no mask, no traces)'))
            continue
        try:
            image = label_files.load_photo(sample.image_path)
            target = load_target(sample, image.shape)
        except ValueError as error:
            skipped.append((str(sample.image_path), str(error)))
            continue
        if not np.any(target != IGNORE):
            skipped.append((str(sample.image_path), 'its traces mark no pixel'))
            continue
        s = scale if scale is not None else default_scale_for(image.shape)
        image = resize_image(image, s)
        target = cv2.resize(target, (image.shape[1], image.shape[0]),
                            interpolation=cv2.INTER_NEAREST)
        images.append(image)
        targets.append(target)
        loaded.append(sample)
    if not images:
        first = skipped[0][1] if skipped else 'no samples'
        raise ValueError(f'data: no usable labelled photograph ({first})')
    bank = SceneBank.from_arrays(images, targets)
    bank.skipped = skipped
    bank.samples = loaded
    return bank
