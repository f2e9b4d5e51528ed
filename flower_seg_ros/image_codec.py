"""Raw ``sensor_msgs/Image`` fields <-> numpy arrays, without rclpy.

The segmenter node hands the fields of an incoming message (encoding, height, width, step,
is_bigendian, data) to :func:`check_layout` in the subscription callback (cheap, no copy) and
to :func:`decode_rgb` on its worker thread. Both raise :class:`ImageFormatError` (a
``ValueError``) whose message names the offending field, so the node can log it and count the
frame as bad. The encoders build the field values of the node's output images.

Depth images (REP 118's ``32FC1`` metres and ``16UC1`` millimetres, as depth cameras publish
them) go through :func:`decode_depth` to ``float32`` metres.

``sensor_msgs/CompressedImage`` (JPEG or PNG, as image_transport's ``compressed`` plugin and
most recorders write it) goes through :func:`check_compressed` (header only: format, size) and
:func:`decode_compressed_rgb` in the same way.
"""

import numpy as np

# Encoding -> (channels, bytes per channel).
_LAYOUT = {
    'rgb8': (3, 1),
    'bgr8': (3, 1),
    'rgba8': (4, 1),
    'bgra8': (4, 1),
    'mono8': (1, 1),
    'mono16': (1, 2),
    'bayer_rggb8': (1, 1),
    'bayer_bggr8': (1, 1),
    'bayer_gbrg8': (1, 1),
    'bayer_grbg8': (1, 1),
    'bayer_rggb16': (1, 2),
    'bayer_bggr16': (1, 2),
    'bayer_gbrg16': (1, 2),
    'bayer_grbg16': (1, 2),
}

SUPPORTED_ENCODINGS = tuple(sorted(_LAYOUT))

# Bayer pattern (the colours of the top-left 2×2 cell, row by row) -> OpenCV conversion name.
_BAYER_TO_RGB = {
    'rggb': 'COLOR_BayerRGGB2RGB',
    'bggr': 'COLOR_BayerBGGR2RGB',
    'gbrg': 'COLOR_BayerGBRG2RGB',
    'grbg': 'COLOR_BayerGRBG2RGB',
}


class ImageFormatError(ValueError):
    """An image message whose fields cannot be turned into an RGB frame."""

    def __init__(self, message, reason):
        super().__init__(message)
        #: Short machine-readable category, used as a diagnostics counter name.
        self.reason = reason


def check_layout(encoding, height, width, step, data_length, max_pixels=None):
    """Check the fields of an image message without touching its pixels.

    Args:
        encoding: the message's ``encoding`` string.
        height, width: image size in pixels.
        step: bytes per row.
        data_length: ``len(data)``.
        max_pixels: refuse images with more than this many pixels (None: no cap).

    Returns:
        (channels, bytes_per_channel) of the encoding.

    Raises:
        ImageFormatError: with ``reason`` one of 'unknown_encoding', 'zero_size',
            'too_large', 'bad_step', 'bad_data_length'.
    """
    if encoding not in _LAYOUT:
        raise ImageFormatError(
            f'encoding: unsupported {encoding!r} (supported: {", ".join(SUPPORTED_ENCODINGS)})',
            'unknown_encoding')
    channels, depth = _LAYOUT[encoding]
    _check_size(encoding, channels * depth, height, width, step, data_length, max_pixels)
    return channels, depth


def _check_size(encoding, pixel_bytes, height, width, step, data_length, max_pixels):
    """Raise :class:`ImageFormatError` unless size, step and data length fit ``pixel_bytes``."""
    if height <= 0 or width <= 0:
        raise ImageFormatError(f'height/width: image is empty ({width}×{height})', 'zero_size')
    if max_pixels is not None and height * width > max_pixels:
        raise ImageFormatError(
            f'height/width: {width}×{height} = {height * width} pixels exceeds the cap '
            f'max_input_pixels={max_pixels}', 'too_large')
    row_bytes = width * pixel_bytes
    if step < row_bytes:
        raise ImageFormatError(
            f'step: {step} bytes per row is less than width × {pixel_bytes} bytes per '
            f'pixel = {row_bytes} for {encoding}', 'bad_step')
    if data_length != step * height:
        raise ImageFormatError(
            f'data: length {data_length} differs from step × height = {step} × {height} = '
            f'{step * height}', 'bad_data_length')


def to_array(encoding, height, width, step, data, is_bigendian=False, max_pixels=None):
    """Return the message pixels as an H×W (mono/bayer) or H×W×C array of the native dtype.

    ``data`` may be ``bytes``, ``bytearray``, ``memoryview``, ``array.array('B')`` or a uint8
    numpy array. Row padding (``step`` larger than the row) is removed. The result is a view
    into ``data`` where possible; copy it before keeping it beyond ``data``'s lifetime.
    """
    channels, depth = check_layout(encoding, height, width, step, len(data), max_pixels)
    buffer = np.frombuffer(data, dtype=np.uint8)
    rows = buffer.reshape(height, step)[:, :width * channels * depth]
    if depth == 2:
        dtype = np.dtype('>u2' if is_bigendian else '<u2')
        pixels = np.ascontiguousarray(rows).view(dtype).astype(np.uint16, copy=False)
    else:
        pixels = rows
    if channels == 1:
        return pixels.reshape(height, width)
    return pixels.reshape(height, width, channels)


def decode_rgb(encoding, height, width, step, data, is_bigendian=False, max_pixels=None):
    """Convert the fields of an image message to a contiguous H×W×3 ``uint8`` RGB array.

    16-bit encodings are reduced to 8 bits by rounding ``value / 257`` (65535 -> 255); mono
    images are replicated to three channels; Bayer mosaics are demosaiced with OpenCV
    (bilinear); alpha channels are dropped.
    """
    pixels = to_array(encoding, height, width, step, data, is_bigendian, max_pixels)
    if pixels.dtype == np.uint16:
        pixels = _to_8bit(pixels)
    if encoding == 'rgb8':
        return np.ascontiguousarray(pixels)
    if encoding == 'bgr8':
        return np.ascontiguousarray(pixels[:, :, ::-1])
    if encoding == 'rgba8':
        return np.ascontiguousarray(pixels[:, :, :3])
    if encoding == 'bgra8':
        return np.ascontiguousarray(pixels[:, :, 2::-1])
    if encoding in ('mono8', 'mono16'):
        return np.repeat(pixels[:, :, None], 3, axis=2)
    # bayer_*
    import cv2
    if height < 2 or width < 2:
        raise ImageFormatError(
            f'height/width: a Bayer mosaic needs at least 2×2 pixels, got {width}×{height}',
            'zero_size')
    pattern = encoding.split('_')[1][:4]
    code = getattr(cv2, _BAYER_TO_RGB[pattern])
    return cv2.cvtColor(np.ascontiguousarray(pixels), code)


#: Depth image encodings (REP 118) -> sample dtype (little-endian; big-endian by the message's
#: ``is_bigendian``) and metres per unit.
_DEPTH_LAYOUT = {
    '32FC1': ('<f4', 1.0),      # metres; NaN = no depth, ±inf = too close / too far
    '16UC1': ('<u2', 0.001),    # millimetres; 0 = no depth
}

DEPTH_ENCODINGS = tuple(sorted(_DEPTH_LAYOUT))


def decode_depth(encoding, height, width, step, data, is_bigendian=False, max_pixels=None):
    """Convert the fields of a depth image message to a contiguous H×W ``float32`` array, metres.

    The encodings are REP 118's, as depth cameras publish them: ``32FC1`` (metres, passed
    through as they are: NaN = no depth, ±inf = out of range) and ``16UC1`` (millimetres,
    divided by 1000; 0 = no depth becomes NaN). Each pixel is the depth along the optical axis
    (the point's z in the optical frame), not the distance along its ray. Row padding is
    removed; the result is a copy.

    Raises:
        ImageFormatError: reason ``'unknown_encoding'`` (not a depth encoding, e.g. ``mono16``
            or ``rgb8``) or those of :func:`check_layout`: 'zero_size', 'too_large',
            'bad_step', 'bad_data_length'.
    """
    if encoding not in _DEPTH_LAYOUT:
        raise ImageFormatError(
            f'encoding: unsupported depth encoding {encoding!r} (supported: '
            f'{", ".join(DEPTH_ENCODINGS)}, metres and millimetres)', 'unknown_encoding')
    dtype, scale = _DEPTH_LAYOUT[encoding]
    dtype = np.dtype(dtype).newbyteorder('>' if is_bigendian else '<')
    _check_size(encoding, dtype.itemsize, height, width, step, len(data), max_pixels)
    buffer = np.frombuffer(data, dtype=np.uint8)
    rows = np.ascontiguousarray(buffer.reshape(height, step)[:, :width * dtype.itemsize])
    values = rows.view(dtype).reshape(height, width)
    if encoding == '32FC1':
        return values.astype(np.float32)
    metres = values.astype(np.float32) * np.float32(scale)
    metres[values == 0] = np.nan
    return metres


#: CompressedImage formats decoded here (the codec part of the ``format`` field).
COMPRESSED_FORMATS = ('jpeg', 'png')

_JPEG_START = b'\xff\xd8'
_JPEG_END = b'\xff\xd9'
_PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
# JPEG start-of-frame markers (baseline, progressive, lossless, ...) carrying the image size.
_JPEG_SOF = frozenset((0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE,
                       0xCF))


def compressed_codec(format_field):
    """Return ``'jpeg'`` or ``'png'`` for a CompressedImage ``format`` string.

    Accepts the plain names (``jpeg``, ``jpg``, ``png``) and image_transport's
    ``"<encoding>; <codec> compressed <encoding>"`` form (e.g. ``"bgr8; jpeg compressed
    bgr8"``). Raises :class:`ImageFormatError` (reason ``'unknown_format'``) for anything else,
    such as ``compressedDepth``.
    """
    text = str(format_field).strip().lower()
    words = text.replace(';', ' ').split()
    if 'compresseddepth' not in words:
        for word in words:
            if word in ('jpeg', 'jpg'):
                return 'jpeg'
            if word == 'png':
                return 'png'
    raise ImageFormatError(
        f'format: unsupported compressed format {format_field!r} (supported: '
        f'{", ".join(COMPRESSED_FORMATS)}, also as "<encoding>; <codec> compressed ...")',
        'unknown_format')


def compressed_size(format_field, data):
    """Return (codec, height, width) of compressed image ``data`` from its header alone.

    Raises:
        ImageFormatError: reason ``'unknown_format'`` (``format`` not JPEG/PNG) or
            ``'corrupt_compressed'`` (the data is not a whole image of that codec: wrong
            signature, no size header, or a JPEG without its end marker, i.e. truncated).
    """
    codec = compressed_codec(format_field)
    data = bytes(data) if not isinstance(data, (bytes, bytearray)) else data
    if codec == 'png':
        if len(data) < 24 or data[:8] != _PNG_SIGNATURE or data[12:16] != b'IHDR':
            raise ImageFormatError('data: not a PNG image (no PNG signature and IHDR header)',
                                   'corrupt_compressed')
        width = int.from_bytes(data[16:20], 'big')
        height = int.from_bytes(data[20:24], 'big')
        return codec, height, width
    if data[:2] != _JPEG_START:
        raise ImageFormatError('data: not a JPEG image (no start-of-image marker)',
                               'corrupt_compressed')
    if not bytes(data[-64:]).rstrip(b'\x00').endswith(_JPEG_END):
        raise ImageFormatError('data: JPEG without its end-of-image marker (truncated)',
                               'corrupt_compressed')
    position = 2
    while position + 4 <= len(data):
        if data[position] != 0xFF:
            break
        marker = data[position + 1]
        length = int.from_bytes(data[position + 2:position + 4], 'big')
        if marker in _JPEG_SOF and position + 9 <= len(data):
            height = int.from_bytes(data[position + 5:position + 7], 'big')
            width = int.from_bytes(data[position + 7:position + 9], 'big')
            return codec, height, width
        position += 2 + length
    raise ImageFormatError('data: JPEG without a frame header (corrupt)', 'corrupt_compressed')


def check_compressed(format_field, data, max_pixels=None):
    """Check a CompressedImage's format and header size without decoding; return the codec.

    Raises:
        ImageFormatError: reason 'unknown_format', 'corrupt_compressed', 'zero_size' or
            'too_large' (more than ``max_pixels`` pixels).
    """
    codec, height, width = compressed_size(format_field, data)
    if height <= 0 or width <= 0:
        raise ImageFormatError(f'height/width: image is empty ({width}×{height})', 'zero_size')
    if max_pixels is not None and height * width > max_pixels:
        raise ImageFormatError(
            f'height/width: {width}×{height} = {height * width} pixels exceeds the cap '
            f'max_input_pixels={max_pixels}', 'too_large')
    return codec


def decode_compressed_rgb(format_field, data, max_pixels=None):
    """Decode a CompressedImage (JPEG or PNG) to a contiguous H×W×3 ``uint8`` RGB array.

    Grey images are replicated to three channels, alpha is dropped and 16-bit PNGs are reduced
    to 8 bits as :func:`decode_rgb` does. Raises :class:`ImageFormatError` as
    :func:`check_compressed`, and with reason ``'corrupt_compressed'`` when the decoder fails.
    """
    import cv2
    check_compressed(format_field, data, max_pixels)
    buffer = np.frombuffer(data, dtype=np.uint8)
    pixels = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED)
    if pixels is None or pixels.size == 0:
        raise ImageFormatError(f'data: the {compressed_codec(format_field)} data does not '
                               'decode (corrupt)', 'corrupt_compressed')
    if pixels.dtype == np.uint16:
        pixels = _to_8bit(pixels)
    if pixels.dtype != np.uint8:
        raise ImageFormatError(f'data: unsupported sample type {pixels.dtype}',
                               'corrupt_compressed')
    if pixels.ndim == 2:
        return np.repeat(pixels[:, :, None], 3, axis=2)
    if pixels.shape[2] == 4:
        return np.ascontiguousarray(pixels[:, :, 2::-1])
    return np.ascontiguousarray(pixels[:, :, ::-1])


def encode_compressed(image, codec='jpeg', quality=90):
    """Return (format, data bytes) of a CompressedImage holding an H×W×3 RGB ``uint8`` image.

    ``format`` is written as image_transport's compressed plugin does (``"rgb8; jpeg
    compressed bgr8"``).
    """
    import cv2
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f'image: expected an H×W×3 uint8 array, got {image.dtype} {image.shape}')
    if codec not in COMPRESSED_FORMATS:
        raise ValueError(f'codec: expected one of {COMPRESSED_FORMATS}, got {codec!r}')
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if codec == 'jpeg' else []
    ok, encoded = cv2.imencode('.jpg' if codec == 'jpeg' else '.png',
                               np.ascontiguousarray(image[:, :, ::-1]), params)
    if not ok:
        raise ValueError(f'image: {codec} encoding failed')
    return f'rgb8; {codec} compressed bgr8', encoded.tobytes()


def _to_8bit(pixels):
    return ((pixels.astype(np.uint32) + 128) // 257).astype(np.uint8)


def encode_mono8(mask):
    """Field values of a ``mono8`` image for a 2-D bool/0-1 mask: 0 background, 255 flower.

    Returns:
        dict with encoding, height, width, step, is_bigendian, data (bytes).
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f'mask: expected a 2-D array, got shape {mask.shape}')
    pixels = np.where(mask > 0, np.uint8(255), np.uint8(0))
    return _fields('mono8', pixels, pixels.shape[1])


def encode_rgb8(image):
    """Field values of an ``rgb8`` image for an H×W×3 ``uint8`` array."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f'image: expected an H×W×3 uint8 array, got {image.dtype} {image.shape}')
    return _fields('rgb8', image, image.shape[1] * 3)


def encode_32fc1(values):
    """Field values of a ``32FC1`` image (little-endian float32) for a 2-D float array."""
    values = np.asarray(values)
    if values.ndim != 2:
        raise ValueError(f'values: expected a 2-D array, got shape {values.shape}')
    pixels = np.ascontiguousarray(values, dtype='<f4')
    return _fields('32FC1', pixels, pixels.shape[1] * 4)


def encode_array(encoding, pixels, is_bigendian=False):
    """Field values for ``pixels`` in one of :data:`SUPPORTED_ENCODINGS` (used by tests/tools).

    ``pixels`` must already be laid out as the encoding says (e.g. BGR order for ``bgr8``,
    a mosaic for ``bayer_*``); 16-bit encodings take uint16 arrays.
    """
    if encoding not in _LAYOUT:
        raise ValueError(f'encoding: unsupported {encoding!r}')
    channels, depth = _LAYOUT[encoding]
    pixels = np.asarray(pixels)
    expected_dtype = np.uint16 if depth == 2 else np.uint8
    if pixels.dtype != expected_dtype:
        raise ValueError(f'pixels: expected {np.dtype(expected_dtype)}, got {pixels.dtype}')
    shape_ok = pixels.ndim == 2 if channels == 1 else (
        pixels.ndim == 3 and pixels.shape[2] == channels)
    if not shape_ok:
        raise ValueError(f'pixels: shape {pixels.shape} does not fit {encoding}')
    if depth == 2:
        pixels = pixels.astype('>u2' if is_bigendian else '<u2')
    fields = _fields(encoding, pixels, pixels.shape[1] * channels * depth)
    fields['is_bigendian'] = bool(is_bigendian)
    return fields


def _fields(encoding, pixels, step):
    return {
        'encoding': encoding,
        'height': int(pixels.shape[0]),
        'width': int(pixels.shape[1]),
        'step': int(step),
        'is_bigendian': False,
        'data': np.ascontiguousarray(pixels).tobytes(),
    }


def overlay_rgb(image, mask, color=(255, 0, 255), alpha=0.5):
    """Return ``image`` with the mask tinted in ``color`` (blend ``alpha``) and outlined.

    Args:
        image: H×W×3 uint8 RGB.
        mask: H×W bool.
    """
    out = image.copy()
    mask = np.asarray(mask, dtype=bool)
    if mask.any():
        tint = np.asarray(color, dtype=np.float32)
        blended = out[mask].astype(np.float32) * (1.0 - alpha) + tint * alpha
        out[mask] = np.round(blended).astype(np.uint8)
        import cv2
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, tuple(int(c) for c in color), 1)
    return out
