"""Portraits and crops cut from training images (Section III-A).

The fine-tuning set is every ``321×321`` portrait of every image resized by the five scales
0.5–1.5, flower portraits also mirrored (:func:`portrait_index`, :func:`extract_portrait`);
pretraining and the real tiles use random multi-scale crops (:func:`random_crop`). Crops past
an image border are reflect-padded.
"""

import math

import cv2
import numpy as np

SCALES = (0.5, 0.75, 1.0, 1.25, 1.5)
PORTRAIT_SIZE = 321
MIN_FLOWER_PIXELS = 16           # a portrait "contains flowers" above this many flower pixels


def _tile_origins(length, size):
    if length <= size:
        return [0]
    origins = list(range(0, length - size, size))
    return origins + [length - size]


def portrait_index(mask_list, scales=SCALES, size=PORTRAIT_SIZE, mirror=True,
                   min_flower_pixels=MIN_FLOWER_PIXELS):
    """Index of the fine-tuning portraits.

    Each image (given by its flower mask at network resolution) is resized by every scale in
    ``scales`` and cut into ``size×size`` tiles covering it (the last tile of a row or column
    is aligned to the border; images smaller than a tile are reflect-padded). Tiles whose mask
    holds more than ``min_flower_pixels`` flower pixels are also listed mirrored horizontally
    and vertically (Section III-A).

    Returns an int64 array (n, 6): image index, scale index, y, x (in the scaled image), flip
    (0 none, 1 horizontal, 2 vertical) and has-flowers (0/1).
    """
    rows = []
    for i, mask in enumerate(mask_list):
        h, w = mask.shape
        integral = cv2.integral(mask.astype(np.uint8))
        for si, s in enumerate(scales):
            hs, ws = max(1, int(round(h * s))), max(1, int(round(w * s)))
            for y in _tile_origins(hs, size):
                for x in _tile_origins(ws, size):
                    y0, x0 = min(h, int(y / s)), min(w, int(x / s))
                    y1, x1 = min(h, int(math.ceil((y + size) / s))), min(w, int(
                        math.ceil((x + size) / s)))
                    n_flower = (integral[y1, x1] - integral[y0, x1] - integral[y1, x0]
                                + integral[y0, x0])
                    has = int(n_flower * s * s > min_flower_pixels)
                    rows.append((i, si, y, x, 0, has))
                    if mirror and has:
                        rows.append((i, si, y, x, 1, has))
                        rows.append((i, si, y, x, 2, has))
    return np.asarray(rows, dtype=np.int64).reshape(-1, 6)


def _reflect_crop(array, y0, x0, h, w):
    """Crop ``array[y0:y0+h, x0:x0+w]``, reflect-padding whatever lies outside."""
    H, W = array.shape[:2]
    cy0, cx0 = max(0, y0), max(0, x0)
    cy1, cx1 = min(H, y0 + h), min(W, x0 + w)
    crop = array[cy0:cy1, cx0:cx1]
    pads = (cy0 - y0, y0 + h - cy1, cx0 - x0, x0 + w - cx1)
    if any(pads):
        border = cv2.BORDER_REFLECT_101 if min(H, W) > 1 else cv2.BORDER_REPLICATE
        crop = cv2.copyMakeBorder(np.ascontiguousarray(crop), *pads, border)
    return crop


def extract_portrait(image, target, scale, y, x, size=PORTRAIT_SIZE, flip=0):
    """Cut the ``size×size`` portrait at ``(y, x)`` of ``image`` resized by ``scale``.

    ``target`` (H×W uint8 labels) is resampled by nearest neighbour. ``flip`` 1 mirrors
    horizontally, 2 vertically. Returns ``(portrait uint8 size×size×3, target size×size)``.
    """
    n = int(round(size / scale))
    y0, x0 = int(round(y / scale)), int(round(x / scale))
    img = _reflect_crop(image, y0, x0, n, n)
    tgt = _reflect_crop(target, y0, x0, n, n)
    if n != size:
        interp = cv2.INTER_AREA if scale < 1.0 else cv2.INTER_LINEAR
        img = cv2.resize(img, (size, size), interpolation=interp)
        tgt = cv2.resize(tgt, (size, size), interpolation=cv2.INTER_NEAREST)
    if flip == 1:
        img, tgt = img[:, ::-1], tgt[:, ::-1]
    elif flip == 2:
        img, tgt = img[::-1], tgt[::-1]
    return np.ascontiguousarray(img), np.ascontiguousarray(tgt)


def random_crop(image, target, rng, size, scales=(0.5, 1.5), center=None):
    """Cut a random ``size×size`` crop at a random scale in the range ``scales``, mirrored.

    The crop covers ``size / scale`` source pixels (reflect-padded past the borders) resized
    to ``size``; ``target`` is resampled by nearest neighbour. ``center`` (y, x), if given,
    is a pixel the crop must contain.
    """
    s = float(rng.uniform(*scales))
    n = max(1, int(round(size / s)))
    h, w = image.shape[:2]
    lo_y, hi_y, lo_x, hi_x = 0, max(0, h - n), 0, max(0, w - n)
    if center is not None:
        cy, cx = int(center[0]), int(center[1])
        lo_y, hi_y = max(lo_y, min(hi_y, cy - n + 1)), max(0, min(hi_y, cy))
        lo_x, hi_x = max(lo_x, min(hi_x, cx - n + 1)), max(0, min(hi_x, cx))
    y0 = int(rng.integers(lo_y, hi_y + 1))
    x0 = int(rng.integers(lo_x, hi_x + 1))
    img = _reflect_crop(image, y0, x0, n, n)
    tgt = _reflect_crop(target, y0, x0, n, n)
    if n != size:
        interp = cv2.INTER_AREA if n > size else cv2.INTER_LINEAR
        img = cv2.resize(img, (size, size), interpolation=interp)
        tgt = cv2.resize(tgt, (size, size), interpolation=cv2.INTER_NEAREST)
    if rng.random() < 0.5:
        img, tgt = img[:, ::-1], tgt[:, ::-1]
    if rng.random() < 0.5:
        img, tgt = img[::-1], tgt[::-1]
    return np.ascontiguousarray(img), np.ascontiguousarray(tgt)
