"""Sliding-window portraits and score fusion (Algorithm 1 line 1 and Eq. 1 of the paper).

An image is split into ``r×r`` portraits laid out on a regular grid whose stride is
``r - round(s·r)``, so that each portrait shares a fraction ``s`` of its width (and height)
with each immediate neighbour. Portraits that run past the bottom or right edge, and images
smaller than one portrait, are padded by reflection (the edge pixel is not repeated).

Fusion keeps from every portrait only its central area: the overlap between two neighbours
is split halfway, so each image pixel takes its score from exactly one portrait, the one
whose centre is nearest (ties go to the later portrait); portraits on the border keep to
the image edge. The keep boxes therefore tile the image exactly.

The scale factor of the paper (155-pixel portraits on 2704×1520 frames against 321 on
5184×3456) is handled by resizing the image before splitting (:func:`resize_image`) and the
fused score maps back afterwards (:func:`resize_scores`).
"""

from dataclasses import dataclass

import cv2
from flower_seg_ros.core.validation import check_int, check_range
import numpy as np

MIN_PORTRAIT_SIZE = 16


@dataclass(frozen=True)
class PortraitLayout:
    """Where each portrait sits in the (already scaled) image and which part of it is kept."""

    image_shape: tuple  # (H, W) of the image that was split
    size: int  # r
    overlap: float  # s
    origins: np.ndarray  # (n, 2) int64: top-left (y, x) of each portrait in the image
    keep: np.ndarray  # (n, 4) int64: (y0, y1, x0, x1) of each portrait's central area

    @property
    def count(self):
        """Return the number of portraits."""
        return int(self.origins.shape[0])

    @property
    def grid_shape(self):
        """Return the number of portrait rows and columns."""
        rows = np.unique(self.origins[:, 0]).size
        cols = np.unique(self.origins[:, 1]).size
        return rows, cols

    @property
    def stride(self):
        """Return the distance between the origins of two neighbouring portraits."""
        return portrait_stride(self.size, self.overlap)


def portrait_stride(size, overlap):
    """Return the grid stride ``r - round(s·r)`` for portrait size ``r`` and overlap ``s``."""
    size = check_portrait_size(size)
    overlap = check_overlap(overlap)
    return size - int(round(overlap * size))


def check_portrait_size(size, name='size'):
    """Return ``size`` if it is an integer of at least 16 pixels."""
    return check_int(size, name, MIN_PORTRAIT_SIZE)


def check_overlap(overlap, name='overlap'):
    """Return ``overlap`` as a float in [0, 0.5)."""
    return check_range(overlap, name, 0.0, 0.5, high_open=True)


def _axis_layout(length, size, stride):
    """Origins and keep intervals of the portraits along one axis of ``length`` pixels."""
    if length <= size:
        count = 1
    else:
        count = -(-(length - size) // stride) + 1
    origins = np.arange(count, dtype=np.int64) * stride
    # Boundary between portrait i and i+1: first pixel nearer to the centre of i+1.
    # Centres are o + (r - 1) / 2, so the midpoint is o_i + (r - 1 + stride) / 2.
    bounds = origins[:-1] + (size + stride) // 2
    starts = np.concatenate(([0], bounds))
    stops = np.concatenate((bounds, [length]))
    return origins, starts, stops


def make_layout(image_shape, size=321, overlap=0.10):
    """Return the :class:`PortraitLayout` for an image of shape ``(H, W)`` (or ``(H, W, C)``)."""
    size = check_portrait_size(size)
    overlap = check_overlap(overlap)
    if len(image_shape) < 2 or image_shape[0] < 1 or image_shape[1] < 1:
        raise ValueError(f'image_shape: expected a non-empty (H, W), got {tuple(image_shape)}')
    height, width = int(image_shape[0]), int(image_shape[1])
    stride = portrait_stride(size, overlap)
    oy, y0, y1 = _axis_layout(height, size, stride)
    ox, x0, x1 = _axis_layout(width, size, stride)
    rows, cols = oy.size, ox.size
    origins = np.empty((rows * cols, 2), dtype=np.int64)
    origins[:, 0] = np.repeat(oy, cols)
    origins[:, 1] = np.tile(ox, rows)
    keep = np.empty((rows * cols, 4), dtype=np.int64)
    keep[:, 0] = np.repeat(y0, cols)
    keep[:, 1] = np.repeat(y1, cols)
    keep[:, 2] = np.tile(x0, rows)
    keep[:, 3] = np.tile(x1, rows)
    origins.setflags(write=False)
    keep.setflags(write=False)
    return PortraitLayout((height, width), size, overlap, origins, keep)


def _reflect_indices(start, size, length):
    """Return indices ``start .. start+size-1`` folded into ``[0, length)`` by reflection."""
    idx = np.arange(start, start + size, dtype=np.int64)
    if length == 1:
        return np.zeros_like(idx)
    period = 2 * (length - 1)
    idx = np.mod(idx, period)
    return np.where(idx >= length, period - idx, idx)


def _reflect_past_end(count, length):
    """Return an index (slice when possible) for ``count`` pixels reflected past the end."""
    if count <= length - 1:
        stop = length - 2 - count
        return slice(length - 2, stop if stop >= 0 else None, -1)
    return _reflect_indices(length, count, length)


def _check_image(image, name='image'):
    if not isinstance(image, np.ndarray):
        raise ValueError(f'{name}: expected a numpy array, got {type(image).__name__}')
    if image.ndim not in (2, 3):
        raise ValueError(f'{name}: expected shape (H, W) or (H, W, C), got {image.shape}')
    if image.size == 0:
        raise ValueError(f'{name}: image is empty, shape {image.shape}')
    return image


def check_out(out, shape, dtype, name='out'):
    """Return ``out`` if it is a writeable C-contiguous array of ``shape`` and ``dtype``.

    ``out=None`` allocates a new array. Reusing output arrays across same-sized frames avoids
    the page faults of fresh allocations, which dominate split and fusion on many systems.
    """
    if out is None:
        return np.empty(shape, dtype=dtype)
    if not isinstance(out, np.ndarray):
        raise ValueError(f'{name}: expected a numpy array, got {type(out).__name__}')
    if out.shape != tuple(shape) or out.dtype != np.dtype(dtype):
        raise ValueError(f'{name}: expected shape {tuple(shape)} and dtype {np.dtype(dtype)}, '
                         f'got {out.shape} {out.dtype}')
    if not out.flags.c_contiguous or not out.flags.writeable:
        raise ValueError(f'{name}: must be a writeable C-contiguous array')
    return out


def split_portraits(image, size=321, overlap=0.10, out=None):
    """Split ``image`` into overlapping ``size×size`` portraits.

    Args:
        image: H×W×C or H×W array of any dtype.
        size: portrait side ``r`` in pixels (at least 16).
        overlap: fraction ``s`` in [0, 0.5) of a portrait shared with each neighbour.
        out: optional n×r×r×C array (image dtype) to fill instead of allocating one.

    Returns:
        ``(portraits, layout)``: portraits is n×r×r×C (or n×r×r), the same dtype as the
        image, C-contiguous; parts beyond the image are filled by reflection.
    """
    image = _check_image(image)
    layout = make_layout(image.shape, size, overlap)
    height, width = layout.image_shape
    r = layout.size
    out = check_out(out, (layout.count, r, r) + image.shape[2:], image.dtype)
    for i, (oy, ox) in enumerate(layout.origins.tolist()):
        if oy + r <= height and ox + r <= width:
            out[i] = image[oy:oy + r, ox:ox + r]
            continue
        # Ragged border: copy what lies inside, fill the rest by reflection. A portrait
        # that is cut off ends exactly at the image edge, so its padding is the reflection
        # past that edge: a reversed slice of the image (an index array only for images
        # smaller than the padding).
        hy = min(r, height - oy)
        hx = min(r, width - ox)
        out[i, :hy, :hx] = image[oy:oy + hy, ox:ox + hx]
        rows = _reflect_past_end(r - hy, height) if hy < r else None
        cols = _reflect_past_end(r - hx, width) if hx < r else None
        if cols is not None:
            out[i, :hy, hx:] = image[oy:oy + hy][:, cols]
        if rows is not None:
            out[i, hy:, :hx] = image[rows][:, ox:ox + hx]
            if cols is not None:
                out[i, hy:, hx:] = image[rows][:, cols]
    return out, layout


def fuse_portraits(scores, layout, out=None):
    """Fuse per-portrait score maps into image-sized maps (Eq. 1).

    Args:
        scores: n×C×r×r array of per-portrait scores (any real dtype), in the order of
            ``layout.origins``.
        layout: the :class:`PortraitLayout` returned by :func:`split_portraits`.
        out: optional C×H×W float32 array to fill instead of allocating one.

    Returns:
        C×H×W float32 array; each pixel comes from the keep box of exactly one portrait.
    """
    if not isinstance(layout, PortraitLayout):
        raise ValueError(f'layout: expected a PortraitLayout, got {type(layout).__name__}')
    if not isinstance(scores, np.ndarray):
        raise ValueError(f'scores: expected a numpy array, got {type(scores).__name__}')
    r = layout.size
    if scores.ndim != 4 or scores.shape[0] != layout.count or scores.shape[2:] != (r, r):
        raise ValueError(
            f'scores: expected shape ({layout.count}, C, {r}, {r}) for this layout, '
            f'got {scores.shape}')
    if scores.shape[1] == 0:
        raise ValueError(f'scores: has no channels, shape {scores.shape}')
    if not (np.issubdtype(scores.dtype, np.floating) or np.issubdtype(scores.dtype, np.integer)):
        raise ValueError(f'scores: expected a real-valued array, got {scores.dtype}')
    height, width = layout.image_shape
    fused = check_out(out, (scores.shape[1], height, width), np.float32)
    for i, ((oy, ox), (y0, y1, x0, x1)) in enumerate(
            zip(layout.origins.tolist(), layout.keep.tolist())):
        fused[:, y0:y1, x0:x1] = scores[i, :, y0 - oy:y1 - oy, x0 - ox:x1 - ox]
    return fused


def keep_coverage(layout):
    """Return an int32 H×W array counting how many keep boxes cover each pixel (should be 1)."""
    if not isinstance(layout, PortraitLayout):
        raise ValueError(f'layout: expected a PortraitLayout, got {type(layout).__name__}')
    cover = np.zeros(layout.image_shape, dtype=np.int32)
    for y0, y1, x0, x1 in layout.keep.tolist():
        cover[y0:y1, x0:x1] += 1
    return cover


def iter_batches(portraits, batch_size):
    """Yield ``(start, stop, batch)`` views of ``portraits`` with at most ``batch_size`` items."""
    batch_size = check_int(batch_size, 'batch_size', 1)
    if not isinstance(portraits, np.ndarray) or portraits.ndim < 1:
        raise ValueError('portraits: expected an array of portraits')
    for start in range(0, portraits.shape[0], batch_size):
        stop = min(start + batch_size, portraits.shape[0])
        yield start, stop, portraits[start:stop]


def score_portraits(portraits, scorer, batch_size=8, out=None):
    """Run ``scorer`` on ``portraits`` in batches and return n×C×r×r float32 scores.

    ``scorer`` maps a batch b×r×r×3 (uint8) to a b×C×r×r real array (for example
    :class:`flower_seg_ros.core.network.TorchPortraitScorer`). Its output is checked: the
    batch size and portrait size must match and C must stay the same for every batch.
    ``out``: optional n×C×r×r float32 array to fill; the scorer must then return C channels.
    """
    if not callable(scorer):
        raise ValueError(f'scorer: expected a callable, got {type(scorer).__name__}')
    if not isinstance(portraits, np.ndarray) or portraits.ndim < 3:
        raise ValueError('portraits: expected an n×r×r(×C) array')
    n, r = portraits.shape[0], portraits.shape[1]
    if n == 0:
        raise ValueError('portraits: no portraits to score')
    for start, stop, batch in iter_batches(portraits, batch_size):
        result = np.asarray(scorer(batch))
        expected = (stop - start, r, r)
        if result.ndim != 4 or (result.shape[0],) + result.shape[2:] != expected:
            raise ValueError(
                f'scorer: returned shape {result.shape} for a batch of shape {batch.shape}; '
                f'expected ({stop - start}, C, {r}, {r})')
        if start == 0:
            if out is not None and out.ndim == 4 and out.shape[1] != result.shape[1]:
                raise ValueError(f'scorer: returned {result.shape[1]} channels, expected '
                                 f'{out.shape[1]} (the channels of out)')
            out = check_out(out, (n, result.shape[1], r, r), np.float32)
        elif result.shape[1] != out.shape[1]:
            raise ValueError(
                f'scorer: returned {result.shape[1]} channels, earlier batches had '
                f'{out.shape[1]}')
        out[start:stop] = result
    return out


def scaled_shape(shape, scale):
    """Return the ``(h, w)`` an image of ``shape`` gets after resizing by ``scale`` (≥ 1 px)."""
    scale = check_scale(scale)
    return (max(1, int(round(shape[0] * scale))), max(1, int(round(shape[1] * scale))))


def check_scale(scale, name='scale'):
    """Return ``scale`` as a float in (0, 4]."""
    return check_range(scale, name, 0.0, 4.0, low_open=True)


def resize_image(image, scale):
    """Resize an H×W(×C) image by the linear factor ``scale``.

    Area averaging when shrinking, bilinear when enlarging; ``scale == 1`` returns the image
    itself (no copy).
    """
    image = _check_image(image)
    scale = check_scale(scale)
    if scale == 1.0:
        return image
    height, width = scaled_shape(image.shape, scale)
    if (height, width) == image.shape[:2]:
        return image
    interp = cv2.INTER_AREA if scale < 1.0 else cv2.INTER_LINEAR
    resized = cv2.resize(image, (width, height), interpolation=interp)
    if image.ndim == 3 and resized.ndim == 2:
        resized = resized[:, :, None]
    return resized


def resize_scores(maps, shape):
    """Resize C×h×w score maps to C×H×W (``shape`` = (H, W)) by bilinear interpolation.

    Returns float32; maps already of the requested size are returned as float32 unchanged.
    """
    if not isinstance(maps, np.ndarray) or maps.ndim != 3 or maps.size == 0:
        got = maps.shape if isinstance(maps, np.ndarray) else type(maps).__name__
        raise ValueError(f'maps: expected a non-empty C×h×w array, got {got}')
    if len(shape) < 2 or int(shape[0]) < 1 or int(shape[1]) < 1:
        raise ValueError(f'shape: expected a positive (H, W), got {tuple(shape)}')
    height, width = int(shape[0]), int(shape[1])
    maps = maps.astype(np.float32, copy=False)
    if maps.shape[1:] == (height, width):
        return maps
    out = np.empty((maps.shape[0], height, width), dtype=np.float32)
    for c in range(maps.shape[0]):
        out[c] = cv2.resize(maps[c], (width, height), interpolation=cv2.INTER_LINEAR)
    return out
