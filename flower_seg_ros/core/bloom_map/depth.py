"""A depth image sampled per detection: the depth the mapper places each flower at.

A depth image (metres, the camera's optical-frame z of each pixel's point, as REP 118 depth
images store it) aligned with the camera image: the same view, pixel for pixel, or the same
view at another resolution (a depth image registered to the colour camera and scaled). A
detection's depth is the median of the valid depths (finite and > 0; 0, NaN and ±inf are no
depth) in the central half of its box, so its edges (background, the neighbour flower's
depth) and pixels without depth do not move it.
"""

import numpy as np


def detection_depths(depth, boxes, image_shape=None):
    """Return each detection's depth (metres) from a depth image: NaN where it has none.

    Args:
        depth: H×W array of depths in metres (float; 0, NaN and ±inf = no depth).
        boxes: (n, 4) pixel boxes ``(y0, x0, y1, x1)`` in the camera image, half-open: rows
            ``y0 .. y1 - 1`` and columns ``x0 .. x1 - 1`` (as edges: row ``r`` spans
            ``[r, r + 1)``); floats are taken as such edges.
        image_shape: ``(height, width)`` of the camera image the boxes are in; None: the depth
            image's. Another size scales the boxes by ``depth height / height`` (rows) and
            ``depth width / width`` (columns), edge to edge.

    Returns:
        (n,) float64: the median of the valid depths of the pixels whose centres lie in the
        central half of the (scaled) box, the box shrunk by a quarter of its height and width
        on each side (a quarter of its area, around its centre); a box whose central half holds
        no pixel centre takes the pixel under its centre. NaN when none of those pixels has a
        valid depth or the box lies outside the image.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f'depth: expected an H×W array, got shape {depth.shape}')
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    height, width = depth.shape
    if image_shape is not None:
        image_height, image_width = (float(n) for n in image_shape)
        if not (image_height > 0 and image_width > 0):
            raise ValueError(f'image_shape: expected a positive (height, width), got '
                             f'{tuple(image_shape)!r}')
        boxes = boxes * [height / image_height, width / image_width,
                         height / image_height, width / image_width]
    out = np.full(len(boxes), np.nan)
    for i, (y0, x0, y1, x1) in enumerate(boxes):
        rows = _central_pixels(y0, y1, height)
        columns = _central_pixels(x0, x1, width)
        if rows is None or columns is None:
            continue
        values = np.asarray(depth[rows, columns], dtype=np.float64)
        valid = values[np.isfinite(values) & (values > 0)]
        if valid.size:
            out[i] = np.median(valid)
    return out


def _central_pixels(low, high, size):
    """Return the slice of pixels (of ``size``) centred in the central half of [low, high)."""
    if not (np.isfinite(low) and np.isfinite(high)) or high <= low:
        return None
    quarter = (high - low) / 4
    # Pixel k's centre is k + 0.5: those with low + quarter <= k + 0.5 < high - quarter.
    first = int(np.ceil(low + quarter - 0.5))
    stop = int(np.ceil(high - quarter - 0.5))
    if stop <= first:   # too small a box: the pixel under its centre
        first = int(np.floor((low + high) / 2))
        stop = first + 1
    first, stop = max(first, 0), min(stop, size)
    return slice(first, stop) if stop > first else None
