"""The colour-threshold baseline the paper compares against (Hočevar et al. 2014).

A pixel is "flower" when its HSV colour lies inside a box: hue in a range of degrees
(0-360, wrapping round when ``hue_low > hue_high``), saturation and value in ranges of
[0, 1]. Connected components (8-connectivity) of the thresholded mask are then kept only if
their area lies in ``[min_area, max_area]`` (size filtering).

:func:`grid_search_hsv` tunes the thresholds for pixel F1 on a training set. HSV is
computed once per image and quantised into bins; a 3-D histogram of flower and of
background pixels over all images then gives the TP and FP of *every* threshold box of the
coarse grid at once (prefix sums), without touching the images again. The best few boxes
are re-evaluated exactly on the images together with a grid of size filters, and the best
of those is returned.
"""

from dataclasses import dataclass

import cv2
from flower_seg_ros.core.metrics import f1_score
from flower_seg_ros.core.validation import (
    check_binary_mask, check_int, check_range, check_rgb_image)
import numpy as np
from scipy import ndimage

_EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True)
class HSVThresholds:
    """An HSV box plus a size filter.

    Hue is in degrees [0, 360]: a pixel is inside when ``hue_low <= h < hue_high``, or, if
    ``hue_low > hue_high`` (a range wrapping round 0/360), when ``h >= hue_low`` or
    ``h < hue_high``; ``hue_low = 0, hue_high = 360`` accepts every hue. Saturation and value
    are in [0, 1]: inside when ``sat_min <= s <= sat_max`` and ``val_min <= v <= val_max``.
    Components smaller than ``min_area`` or larger than ``max_area`` pixels are removed
    (``max_area=None``: no upper limit).
    """

    hue_low: float = 0.0
    hue_high: float = 360.0
    sat_min: float = 0.0
    sat_max: float = 0.25
    val_min: float = 0.7
    val_max: float = 1.0
    min_area: int = 0
    max_area: int | None = None

    def __post_init__(self):
        check_range(self.hue_low, 'hue_low', 0.0, 360.0)
        check_range(self.hue_high, 'hue_high', 0.0, 360.0)
        if self.hue_low == self.hue_high:
            raise ValueError(f'hue_high: equals hue_low ({self.hue_low}), an empty hue range')
        check_range(self.sat_min, 'sat_min', 0.0, 1.0)
        check_range(self.sat_max, 'sat_max', 0.0, 1.0)
        if self.sat_max < self.sat_min:
            raise ValueError(f'sat_max: {self.sat_max} is below sat_min {self.sat_min}')
        check_range(self.val_min, 'val_min', 0.0, 1.0)
        check_range(self.val_max, 'val_max', 0.0, 1.0)
        if self.val_max < self.val_min:
            raise ValueError(f'val_max: {self.val_max} is below val_min {self.val_min}')
        check_int(self.min_area, 'min_area', 0)
        if self.max_area is not None:
            check_int(self.max_area, 'max_area', max(1, self.min_area))


def rgb_to_hsv(image):
    """Return float32 H×W×3 HSV of an RGB uint8 image: hue in [0, 360), s and v in [0, 1]."""
    check_rgb_image(image, 'image')
    hsv = cv2.cvtColor(image.astype(np.float32) * np.float32(1.0 / 255.0), cv2.COLOR_RGB2HSV)
    hue = hsv[:, :, 0]
    hue[hue >= 360.0] -= 360.0
    return hsv


def threshold_hsv(hsv, thresholds):
    """Return the bool mask of the HSV box of ``thresholds`` (no size filtering)."""
    h, s, v = hsv[:, :, 0], hsv[:, :, 1], hsv[:, :, 2]
    t = thresholds
    mask = (s >= t.sat_min) & (s <= t.sat_max) & (v >= t.val_min) & (v <= t.val_max)
    if not (t.hue_low <= 0.0 and t.hue_high >= 360.0):
        if t.hue_low < t.hue_high:
            mask &= (h >= t.hue_low) & (h < t.hue_high)
        else:
            mask &= (h >= t.hue_low) | (h < t.hue_high)
    return mask


def size_filter(mask, min_area=0, max_area=None):
    """Remove 8-connected components of ``mask`` outside ``[min_area, max_area]`` pixels."""
    if min_area <= 1 and max_area is None:
        return mask
    labels, n = ndimage.label(mask, structure=_EIGHT)
    if n == 0:
        return mask
    areas = np.bincount(labels.ravel())
    keep = areas >= min_area
    if max_area is not None:
        keep &= areas <= max_area
    keep[0] = False
    return keep[labels]


def segment_hsv(image, thresholds):
    """Segment flowers in an RGB uint8 image by HSV thresholds plus size filtering."""
    if not isinstance(thresholds, HSVThresholds):
        raise ValueError(
            f'thresholds: expected HSVThresholds, got {type(thresholds).__name__}')
    hsv = rgb_to_hsv(image)
    mask = threshold_hsv(hsv, thresholds)
    return size_filter(mask, thresholds.min_area, thresholds.max_area)


def grid_search_hsv(images, masks, hue_bins=36, sat_bins=20, val_bins=20,
                    min_areas=(0, 10, 30, 100, 300), max_areas=(None,), top_k=5,
                    search_sat_min=False, search_val_max=False):
    """Tune :class:`HSVThresholds` for pixel F1 (summed over the images) on a training set.

    Args:
        images: sequence of RGB uint8 images.
        masks: matching sequence of bool flower masks (ground truth).
        hue_bins: hue grid of ``360 / hue_bins`` degrees; every range of whole bins,
            including ranges wrapping round 0/360, and the full circle are tried.
        sat_bins, val_bins: saturation / value grid steps of ``1 / bins``.
        min_areas, max_areas: size filters tried on the ``top_k`` best colour boxes.
        top_k: how many of the best colour boxes (by histogram F1) are re-evaluated with
            the size filters on the images.
        search_sat_min, search_val_max: also search a lower saturation bound and an upper
            value bound (default: fixed at 0 and 1, the usual "bright, unsaturated" box).

    Returns:
        ``(thresholds, f1)``: the best :class:`HSVThresholds` and its F1 on the training
        set, from summed TP/FP/FN over all images.
    """
    # A single image / mask may be passed as such; anything else is a sequence of them.
    images = [images] if isinstance(images, np.ndarray) and images.ndim == 3 else list(images)
    masks = [masks] if isinstance(masks, np.ndarray) and masks.ndim == 2 else list(masks)
    if not images:
        raise ValueError('images: no training images given')
    if len(masks) != len(images):
        raise ValueError(f'masks: {len(masks)} masks for {len(images)} images')
    hue_bins = check_int(hue_bins, 'hue_bins', 2, 360)
    sat_bins = check_int(sat_bins, 'sat_bins', 2, 256)
    val_bins = check_int(val_bins, 'val_bins', 2, 256)
    top_k = check_int(top_k, 'top_k', 1)
    min_areas = [check_int(a, 'min_areas', 0) for a in min_areas]
    max_areas = [None if a is None else check_int(a, 'max_areas', 1) for a in max_areas]
    if not min_areas or not max_areas:
        raise ValueError('min_areas: need at least one min_area and one max_area')

    # One pass over the images: HSV, bins, and flower / background histograms.
    hsvs, truths = [], []
    hist_f = np.zeros(hue_bins * sat_bins * val_bins, np.int64)
    hist_b = np.zeros_like(hist_f)
    for i, (image, mask) in enumerate(zip(images, masks)):
        check_rgb_image(image, f'images[{i}]')
        truth = check_binary_mask(mask, shape=image.shape, name=f'masks[{i}]')
        hsv = rgb_to_hsv(image)
        hb = np.minimum((hsv[:, :, 0] * (hue_bins / 360.0)).astype(np.int64), hue_bins - 1)
        sb = np.minimum((hsv[:, :, 1] * sat_bins).astype(np.int64), sat_bins - 1)
        vb = np.minimum((hsv[:, :, 2] * val_bins).astype(np.int64), val_bins - 1)
        code = (hb * sat_bins + sb) * val_bins + vb
        hist_f += np.bincount(code[truth], minlength=hist_f.size)
        hist_b += np.bincount(code[~truth], minlength=hist_b.size)
        hsvs.append(hsv)
        truths.append(truth)
    n_flower = int(hist_f.sum())
    shape3 = (hue_bins, sat_bins, val_bins)
    candidates = _best_boxes(hist_f.reshape(shape3), hist_b.reshape(shape3), n_flower, top_k,
                             search_sat_min, search_val_max)

    best = (-1.0, None)
    for _, (h_lo, h_hi, s_lo, s_hi, v_lo, v_hi) in candidates:
        colour = HSVThresholds(
            hue_low=h_lo * 360.0 / hue_bins, hue_high=h_hi * 360.0 / hue_bins,
            sat_min=s_lo / sat_bins, sat_max=s_hi / sat_bins,
            val_min=v_lo / val_bins, val_max=v_hi / val_bins)
        raw = [threshold_hsv(hsv, colour) for hsv in hsvs]
        labelled = [_label_areas(m) for m in raw]
        for min_area in min_areas:
            for max_area in max_areas:
                if max_area is not None and max_area < max(1, min_area):
                    continue
                totals = np.zeros(3, np.int64)
                for (labels, areas), truth in zip(labelled, truths):
                    keep = areas >= min_area
                    if max_area is not None:
                        keep &= areas <= max_area
                    keep[0] = False
                    pred = keep[labels]
                    t = np.count_nonzero(pred & truth)
                    totals += (t, np.count_nonzero(pred) - t, np.count_nonzero(truth) - t)
                score = f1_score(*totals.tolist())
                if score > best[0]:
                    best = (score, HSVThresholds(
                        colour.hue_low, colour.hue_high, colour.sat_min, colour.sat_max,
                        colour.val_min, colour.val_max, min_area, max_area))
    return best[1], float(best[0])


def _label_areas(mask):
    labels, n = ndimage.label(mask, structure=_EIGHT)
    return labels, np.bincount(labels.ravel(), minlength=n + 1)


def _best_boxes(hist_f, hist_b, n_flower, top_k, search_sat_min, search_val_max,
                chunk_cells=2_000_000):
    """Return the ``top_k`` HSV boxes on the bin grid by F1, as ``[(f1, edges)]``.

    ``edges`` = (hue_lo, hue_hi, s_lo, s_hi, v_lo, v_hi) in bins: hue ``[lo, hi)`` with
    wrap-around when ``lo > hi`` (and ``hi = 0`` meaning up to 360), the full circle as
    (0, hue_bins); saturation ``[s_lo, s_hi)`` and value ``[v_lo, v_hi)``. Without
    ``search_sat_min`` only ``s_lo = 0``; without ``search_val_max`` only ``v_hi = val_bins``.
    All boxes are scored from prefix sums of the histograms, in chunks of saturation/value
    boxes to bound memory.
    """
    nh, ns, nv = hist_f.shape
    stacked = np.stack([hist_f, hist_b])  # 2×nh×ns×nv
    # cv[c, h, s, v] = sum over saturation bins < s and value bins >= v.
    cs = np.zeros((2, nh, ns + 1, nv), np.int64)
    np.cumsum(stacked, axis=2, out=cs[:, :, 1:])
    cv = np.zeros((2, nh, ns + 1, nv + 1), np.int64)
    cv[:, :, :, :nv] = np.cumsum(cs[:, :, :, ::-1], axis=3)[:, :, :, ::-1]
    s_lo = np.arange(ns) if search_sat_min else np.array([0])
    v_hi = np.arange(1, nv + 1) if search_val_max else np.array([nv])
    sl, sh, vl, vh = np.meshgrid(s_lo, np.arange(1, ns + 1), np.arange(nv), v_hi,
                                 indexing='ij')
    valid = (sl < sh) & (vl < vh)
    sl, sh, vl, vh = sl[valid], sh[valid], vl[valid], vh[valid]
    # Hue ranges: every start bin and length 1..nh-1, plus the full circle once.
    lo, length = np.meshgrid(np.arange(nh), np.arange(1, nh), indexing='ij')
    lo = np.concatenate([lo.ravel(), [0]])
    length = np.concatenate([length.ravel(), [nh]])
    hi = np.where(length == nh, nh, (lo + length) % nh)
    chunk = max(1, chunk_cells // lo.size)
    best = []
    for start in range(0, sl.size, chunk):
        b = slice(start, start + chunk)
        # Per hue bin, the sum over the s/v box (inclusion-exclusion): 2×nh×B.
        box = (cv[:, :, sh[b], vl[b]] - cv[:, :, sl[b], vl[b]] - cv[:, :, sh[b], vh[b]]
               + cv[:, :, sl[b], vh[b]])
        # Sum over hue ranges via prefix sums of the doubled hue axis (wrap-around).
        ch = np.zeros((2, 2 * nh + 1, box.shape[2]), np.int64)
        np.cumsum(np.concatenate([box, box], axis=1), axis=1, out=ch[:, 1:])
        sums = ch[:, lo + length] - ch[:, lo]  # 2×R×B
        tp, fp = sums[0], sums[1]
        f1 = f1_score(tp, fp, n_flower - tp)
        flat = f1.ravel()
        k = min(top_k, flat.size)
        for idx in np.argpartition(-flat, k - 1)[:k]:
            r, j = divmod(int(idx), f1.shape[1])
            j += start
            best.append((float(flat[idx]), (int(lo[r]) if length[r] < nh else 0, int(hi[r]),
                                            int(sl[j]), int(sh[j]), int(vl[j]), int(vh[j]))))
        best.sort(key=lambda item: -item[0])
        del best[top_k:]
    return best


def hsv_search_space_size(hue_bins=36, sat_bins=20, val_bins=20, search_sat_min=False,
                          search_val_max=False):
    """Return how many colour boxes :func:`grid_search_hsv` scores from the histograms."""
    n_s = sat_bins * (sat_bins + 1) // 2 if search_sat_min else sat_bins
    n_v = val_bins * (val_bins + 1) // 2 if search_val_max else val_bins
    return (hue_bins * (hue_bins - 1) + 1) * n_s * n_v
