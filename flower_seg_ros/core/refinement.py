"""RGR: Monte Carlo region growing refinement of the foreground score map (Step 3).

Dias, Tabb and Medeiros (2018) refine the coarse CNN score map with RGR (Dias and Medeiros,
arXiv 1802.07789): high-confidence foreground and background pixels seed a SNIC-style
region growing in CIELAB (Achanta and Suesstrunk, CVPR 2017); every cluster then takes the
fraction of its pixels whose score exceeds ``tau0`` and the fractions are averaged over
several Monte Carlo draws of the seeds. This module is our own implementation of the
description in ``shared/notes/rgr.md``.

Regions, all defined on the foreground score ``S`` (:func:`rgr_regions`):

- vote map ``V = S > tau0``;
- high-confidence foreground ``R_F = S > tau_f``, thinned: its erosion by a 3x3 cross
  (10 iterations) OR its skeleton, so that thin parts keep seeds;
- high-confidence background ``R_B``: pixels farther than 10 cross dilations from any pixel
  with ``S > tau_b``, OR the skeleton of ``S <= tau_b``;
- far background: the distance part of ``R_B`` eroded by a ``far_margin`` x ``far_margin``
  square. It is never grown into and keeps the vote 0;
- seed candidates ``R_H`` = near background (``R_B`` minus far background) OR ``R_F``.

Growth runs on the bounding crops of the connected components of the non-far region only,
so the cost follows the detections rather than the frame size. The compiled kernels use
numba (``cache=True``): the first call in a process loads (or, on a fresh install, compiles)
them; :func:`warm_up` triggers that explicitly.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
import math
import os
import threading
import time

import cv2
from flower_seg_ros.core.validation import (
    check_int, check_open_interval, check_range, check_rgb_image, check_score_map)
import numba
import numpy as np
from skimage.morphology import skeletonize

#: Iterations of the 3x3 cross erosion that thins ``R_F`` (reference value).
FG_EROSION_ITERATIONS = 10
#: Pixels within this many 3x3 cross dilations of ``S > tau_b`` are not in ``R_B``.
BG_DILATION_ITERATIONS = 10
#: The skeleton of ``S <= tau_b`` is computed inside this many cross dilations of
#: ``S > tau_b`` (see :func:`rgr_regions`); only its part within
#: ``BG_DILATION_ITERATIONS`` matters, the rest of ``R_B`` is background anyway.
BG_SKELETON_BAND = 3 * BG_DILATION_ITERATIONS

GROW_TILE = int(os.environ.get('RGR_TILE', '0'))
_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
_BLOCKED = -2
_FREE = -1


@dataclass(frozen=True)
class RGRParams:
    """Parameters of :func:`refine_rgr`.

    Attributes
    ----------
    tau0 : float
        Vote threshold, in (0, 1): a pixel votes "flower" when ``S > tau0``.
    tau_b : float
        High-confidence background threshold, in (0, 1).
    tau_f : float or None
        High-confidence foreground threshold, in (0, 1) and above ``tau_b``. ``None`` means
        ``1.25 * tau0`` (the paper's choice); then ``tau0`` must be below 0.8.
    n_sets : int
        Number of Monte Carlo seed sets, at least 1.
    cell_size : int
        Pixels of seed candidate area per seed, at least 1: each set draws
        ``ceil(|R_H| / cell_size)`` seeds.
    compactness : float
        SNIC compactness ``m``, at least 0; the spatial term of the distance is weighted by
        ``m**2 * K / N`` (``K`` seeds, ``N = H * W`` pixels).
    far_margin : int
        Side, in pixels, of the square that erodes ``R_B`` into the far background, at
        least 0 (0 and 1 leave ``R_B`` unchanged, so every background pixel is far).
    seed : int
        Seed of the random generator, at least 0. Set ``i`` uses the ``i``-th child of
        ``numpy.random.SeedSequence(seed)``.

    Raises
    ------
    ValueError
        When a field is out of range; the message starts with the field's name.
    """

    tau0: float = 0.3
    tau_b: float = 0.1
    tau_f: float | None = None
    n_sets: int = 10
    cell_size: int = 10
    compactness: float = 0.1
    far_margin: int = 80
    seed: int = 0

    def __post_init__(self):
        check_open_interval(self.tau0, 'tau0')
        check_open_interval(self.tau_b, 'tau_b')
        if self.tau_f is None:
            if 1.25 * self.tau0 >= 1.0:
                raise ValueError(
                    f'tau0: with tau_f unset, tau_f = 1.25 * tau0 = {1.25 * self.tau0} must '
                    'be below 1; set tau_f explicitly')
        else:
            check_open_interval(self.tau_f, 'tau_f')
        if self.tau_f_value <= self.tau_b:
            raise ValueError(
                f'tau_f: must exceed tau_b = {self.tau_b}, got {self.tau_f_value}')
        check_int(self.n_sets, 'n_sets', 1)
        check_int(self.cell_size, 'cell_size', 1)
        check_range(self.compactness, 'compactness', 0.0, math.inf, high_open=True)
        check_int(self.far_margin, 'far_margin', 0)
        check_int(self.seed, 'seed', 0)

    @property
    def tau_f_value(self):
        """The effective high-confidence foreground threshold (``1.25 * tau0`` if unset)."""
        return float(1.25 * self.tau0 if self.tau_f is None else self.tau_f)


@dataclass
class RGRResult:
    """Output of :func:`refine_rgr`.

    Attributes
    ----------
    mask : (H, W) ndarray of bool
        Refined flower mask, ``mean_vote > 0.5``.
    mean_vote : (H, W) ndarray of float32
        Per-pixel cluster vote (fraction of the cluster's pixels with ``S > tau0``), averaged
        over the Monte Carlo sets. 0 in the far background.
    spread : (H, W) ndarray of float32
        Standard deviation (``ddof=0``) of the per-set votes, an uncertainty map. 0 in the far
        background and wherever growth did not reach.
    """

    mask: np.ndarray
    mean_vote: np.ndarray
    spread: np.ndarray


@dataclass
class RGRRegions:
    """The regions of :func:`rgr_regions`, all (H, W) bool arrays.

    Attributes
    ----------
    vote : ndarray of bool
        ``S > tau0``.
    foreground : ndarray of bool
        Thinned high-confidence foreground ``R_F``.
    background : ndarray of bool
        High-confidence background ``R_B``.
    far : ndarray of bool
        Far background, never grown into.
    seeds : ndarray of bool
        Seed candidates ``R_H`` (near background OR ``R_F``).
    """

    vote: np.ndarray
    foreground: np.ndarray
    background: np.ndarray
    far: np.ndarray
    seeds: np.ndarray


# ---------------------------------------------------------------------------------------------
# Regions


def _far_background(fg_score, params):
    """Return ``(detections dilated, R_B distance part, far)`` as uint8 images."""
    det = (fg_score > params.tau_b).astype(np.uint8)
    near_det = cv2.dilate(det, _CROSS, iterations=BG_DILATION_ITERATIONS)
    rb_dist = (near_det == 0).astype(np.uint8)
    if params.far_margin > 1:
        kernel = np.ones((params.far_margin, params.far_margin), np.uint8)
        far = cv2.erode(rb_dist, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=1)
    else:
        far = rb_dist.copy()
    return det, rb_dist, far


def _crop_regions(score, det, rb_dist, params):
    """Return ``(R_F thinned, R_B)`` as bool arrays on one crop of the score map."""
    rf = (score > params.tau_f_value).astype(np.uint8)
    rf_thin = cv2.erode(rf, _CROSS, iterations=FG_EROSION_ITERATIONS,
                        borderType=cv2.BORDER_CONSTANT, borderValue=1) > 0
    if rf.any():
        rf_thin |= skeletonize(rf > 0)
    band = cv2.dilate(det, _CROSS, iterations=BG_SKELETON_BAND) > 0
    band &= score <= params.tau_b
    rb = rb_dist > 0
    if band.any():
        rb |= skeletonize(band)
    return rf_thin, rb


def _non_far_components(far):
    """Label the 8-connected components of the non-far region; return (labels, boxes)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        (far == 0).astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    boxes = [(int(y), int(y + h), int(x), int(x + w))
             for x, y, w, h, _ in stats[1:n]]
    return labels, boxes


def rgr_regions(fg_score, params=RGRParams()):
    """Compute the RGR regions of a foreground score map.

    Parameters
    ----------
    fg_score : (H, W) ndarray of float
        Normalised foreground score ``S``, finite, in [0, 1].
    params : RGRParams, optional
        Thresholds and far-background margin.

    Returns
    -------
    regions : RGRRegions
        Vote map, thinned ``R_F``, ``R_B``, far background and seed candidates.

    Raises
    ------
    ValueError
        If ``fg_score`` is not a finite 2-D float array in [0, 1] or ``params`` is not an
        :class:`RGRParams`.

    Notes
    -----
    The skeleton of ``S <= tau_b`` is computed on that set intersected with
    ``BG_SKELETON_BAND`` (30) cross dilations of ``S > tau_b``, and only inside the crops
    around the non-far components. This bounds the thinning to a few iterations; only the
    skeleton's part within ``BG_DILATION_ITERATIONS`` (10) of ``S > tau_b`` can change
    ``R_B``, and there the band's skeleton follows the full skeleton (the medial lines of
    gaps narrower than about 20 px between detections). The far background is the erosion
    of the distance part of ``R_B`` only: a skeleton pixel lies within 10 px of a pixel
    with ``S > tau_b``, so for ``far_margin > 21`` it cannot change the erosion anyway.
    """
    check_score_map(fg_score, name='fg_score', unit_interval=True)
    _check_params(params)
    det, rb_dist, far = _far_background(fg_score, params)
    labels, boxes = _non_far_components(far)
    foreground, background = _seed_regions(fg_score, det, rb_dist, boxes, params)
    far = far > 0
    seeds = (background & ~far) | foreground
    return RGRRegions(vote=fg_score > params.tau0, foreground=foreground,
                      background=background, far=far, seeds=seeds)


def _seed_regions(fg_score, det, rb_dist, boxes, params):
    """Return ``(R_F thinned, R_B)``; the skeletons are computed inside ``boxes`` only."""
    foreground = np.zeros(fg_score.shape, bool)
    background = rb_dist > 0
    for y0, y1, x0, x1 in boxes:
        rf_thin, rb = _crop_regions(fg_score[y0:y1, x0:x1], det[y0:y1, x0:x1],
                                    rb_dist[y0:y1, x0:x1], params)
        foreground[y0:y1, x0:x1] |= rf_thin
        background[y0:y1, x0:x1] |= rb
    return foreground, background


# ---------------------------------------------------------------------------------------------
# Compiled kernels


_LOW32 = np.uint64(0xFFFFFFFF)
_SHIFT32 = np.uint64(32)


@numba.njit(cache=True, nogil=True)
def _heap_push(heap, size, item):
    """Insert ``item`` into the 4-ary min-heap ``heap[:size]``; return the new size."""
    slot = size
    while slot > 0:
        parent = (slot - 1) >> 2
        if heap[parent] <= item:
            break
        heap[slot] = heap[parent]
        slot = parent
    heap[slot] = item
    return size + 1


@numba.njit(cache=True, nogil=True)
def _heap_pop(heap, size):
    """Remove the root of the 4-ary min-heap ``heap[:size]``; return the new size."""
    size -= 1
    if size == 0:
        return size
    item = heap[size]
    slot = 0
    while True:
        first = 4 * slot + 1
        if first >= size:
            break
        best = first
        value = heap[first]
        last = min(first + 4, size)
        for c in range(first + 1, last):
            if heap[c] < value:
                value = heap[c]
                best = c
        if value >= item:
            break
        heap[slot] = value
        slot = best
    heap[slot] = item
    return size


@numba.njit(cache=True, nogil=True)
def _draw_seeds(n_candidates, uniforms):
    """Partial Fisher-Yates: ``len(uniforms)`` distinct indices below ``n_candidates``."""
    k = uniforms.shape[0]
    perm = np.arange(n_candidates).astype(np.int32)
    for i in range(k):
        j = i + int(uniforms[i] * (n_candidates - i))
        if j >= n_candidates:
            j = n_candidates - 1
        tmp = perm[i]
        perm[i] = perm[j]
        perm[j] = tmp
    return perm[:k].copy()


@numba.njit(cache=True, nogil=True)
def _enlarge(heap):
    bigger = np.empty(2 * heap.shape[0], heap.dtype)
    bigger[:heap.shape[0]] = heap
    return bigger


@numba.njit(cache=True, nogil=True)
def _offer(i, k, c0, c1, c2, c3, c4, w, state, best, tent, feat, stride, heap, size, key32,
           key_bits):
    """Offer the free 8-neighbours of pixel ``i`` to cluster ``k``; return the heap size."""
    st = stride[i]
    for o in range(8):
        if o == 0:
            j = i - st - 1
        elif o == 1:
            j = i - st
        elif o == 2:
            j = i - st + 1
        elif o == 3:
            j = i - 1
        elif o == 4:
            j = i + 1
        elif o == 5:
            j = i + st - 1
        elif o == 6:
            j = i + st
        else:
            j = i + st + 1
        if state[j] != _FREE:
            continue
        d0 = feat[j, 0] - c0
        d1 = feat[j, 1] - c1
        d2 = feat[j, 2] - c2
        d3 = feat[j, 3] - c3
        d4 = feat[j, 4] - c4
        d = d0 * d0 + d1 * d1 + d2 * d2 + w * (d3 * d3 + d4 * d4)
        if d < best[j]:
            best[j] = d
            tent[j] = k
            key32[0] = d
            item = (np.uint64(key_bits[0]) << _SHIFT32) | np.uint64(j)
            size = _heap_push(heap, size, item)
    return size


@numba.njit(cache=True, nogil=True)
def _grow_set(template, feat, vflag, stride, offsets, candidates, uniforms, spatial_weight,
              out):
    """Grow one Monte Carlo set and write each pixel's cluster vote into ``out``.

    ``template`` holds ``_BLOCKED`` (-2) for pixels that may not be grown into and
    ``_FREE`` (-1) for the others; ``feat`` is (P, 5) float32 (L, a, b, x, y); ``stride`` is
    the row stride of each pixel's crop and ``offsets`` the start of each crop. Pixels never
    reached get their own vote ``vflag``.

    The queue is a lazy 4-ary heap of ``(float32 key bits << 32) | pixel`` (non-negative
    float32 keys order like their bit patterns): a pixel is pushed only when an offer beats
    its best offer so far (``best``, cluster in ``tent``), and stale entries of labelled
    pixels are skipped when popped. The first pop of a pixel is therefore its smallest
    offer, as in SNIC. Crops are independent (growth cannot leave a component), so they are
    grown one after the other, which keeps the heap small and the memory access local.
    """
    n_pix = template.shape[0]
    state = template.copy()
    best = np.full(n_pix, np.inf, np.float32)
    tent = np.empty(n_pix, np.int32)
    seeds = candidates[_draw_seeds(candidates.shape[0], uniforms)]
    k_seeds = seeds.shape[0]
    cent = np.zeros((k_seeds, 5), np.float32)
    count = np.zeros(k_seeds, np.int32)
    votes = np.zeros(k_seeds, np.int32)
    for s in range(k_seeds):
        i = seeds[s]
        state[i] = s
        count[s] = 1
        votes[s] = vflag[i]
        for f in range(5):
            cent[s, f] = feat[i, f]
    key32 = np.zeros(1, np.float32)
    key_bits = key32.view(np.uint32)
    w = np.float32(spatial_weight)
    heap = np.empty(max(16, n_pix // 4), np.uint64)
    for c in range(offsets.shape[0] - 1):
        size = 0
        for i in range(offsets[c], offsets[c + 1]):
            k = state[i]
            if k < 0:
                continue
            if size + 8 > heap.shape[0]:
                heap = _enlarge(heap)
            size = _offer(i, k, cent[k, 0], cent[k, 1], cent[k, 2], cent[k, 3], cent[k, 4], w,
                          state, best, tent, feat, stride, heap, size, key32, key_bits)
        while size > 0:
            i = np.int64(heap[0] & _LOW32)
            size = _heap_pop(heap, size)
            if state[i] != _FREE:
                continue
            k = tent[i]
            state[i] = k
            n = count[k] + 1
            count[k] = n
            votes[k] += vflag[i]
            inv = np.float32(1.0) / np.float32(n)
            c0 = cent[k, 0] + (feat[i, 0] - cent[k, 0]) * inv
            c1 = cent[k, 1] + (feat[i, 1] - cent[k, 1]) * inv
            c2 = cent[k, 2] + (feat[i, 2] - cent[k, 2]) * inv
            c3 = cent[k, 3] + (feat[i, 3] - cent[k, 3]) * inv
            c4 = cent[k, 4] + (feat[i, 4] - cent[k, 4]) * inv
            cent[k, 0] = c0
            cent[k, 1] = c1
            cent[k, 2] = c2
            cent[k, 3] = c3
            cent[k, 4] = c4
            if size + 8 > heap.shape[0]:
                heap = _enlarge(heap)
            size = _offer(i, k, c0, c1, c2, c3, c4, w, state, best, tent, feat, stride, heap,
                          size, key32, key_bits)
    frac = np.empty(k_seeds, np.float32)
    for s in range(k_seeds):
        frac[s] = np.float32(votes[s]) / np.float32(count[s])
    for i in range(n_pix):
        v = state[i]
        if v >= 0:
            out[i] = frac[v]
        elif v == _FREE:
            out[i] = np.float32(vflag[i])


@numba.njit(cache=True, nogil=True)
def _combine(votes, template, flat_index, mean_out, spread_out, start, stop):
    """Mean and std over sets for packed pixels ``start:stop``, scattered to the image."""
    n_sets = votes.shape[0]
    for i in range(start, stop):
        if template[i] == _BLOCKED:
            continue
        s1 = 0.0
        s2 = 0.0
        for s in range(n_sets):
            v = np.float64(votes[s, i])
            s1 += v
            s2 += v * v
        mean = s1 / n_sets
        var = s2 / n_sets - mean * mean
        if var < 0.0:
            var = 0.0
        g = flat_index[i]
        mean_out[g] = mean
        spread_out[g] = math.sqrt(var)


@numba.njit(cache=True, nogil=True)
def _pack(image, vote, seeds, labels, boxes, offsets, template, rgb, vflag, feat, stride,
          flat_index):
    """Copy each component's crop (with a one-pixel blocked border) into the packed arrays."""
    width = image.shape[1]
    n_cand = 0
    for c in range(boxes.shape[0]):
        y0, y1, x0, x1 = boxes[c, 0], boxes[c, 1], boxes[c, 2], boxes[c, 3]
        wp = x1 - x0 + 2
        base = offsets[c]
        for yy in range(y1 - y0 + 2):
            for xx in range(wp):
                p = base + yy * wp + xx
                stride[p] = wp
                y = y0 + yy - 1
                x = x0 + xx - 1
                if yy == 0 or xx == 0 or y >= y1 or x >= x1 or labels[y, x] != boxes[c, 4]:
                    template[p] = _BLOCKED
                    continue
                template[p] = _FREE
                rgb[p, 0] = image[y, x, 0]
                rgb[p, 1] = image[y, x, 1]
                rgb[p, 2] = image[y, x, 2]
                vflag[p] = vote[y, x]
                feat[p, 3] = x
                feat[p, 4] = y
                flat_index[p] = y * width + x
                if seeds[y, x]:
                    n_cand += 1
    candidates = np.empty(n_cand, np.int32)
    n = 0
    for p in range(template.shape[0]):
        if template[p] == _FREE:
            y = flat_index[p] // width
            x = flat_index[p] - y * width
            if seeds[y, x]:
                candidates[n] = p
                n += 1
    return candidates


# ---------------------------------------------------------------------------------------------
# Driver


def _tile_boxes(boxes, tile):
    """Split component boxes into tiles; rows ``(y0, y1, x0, x1, component label)``."""
    rows = []
    for label, (y0, y1, x0, x1) in enumerate(boxes, start=1):
        step = tile if tile > 0 else max(y1 - y0, x1 - x0)
        for ty in range(y0, y1, step):
            for tx in range(x0, x1, step):
                rows.append((ty, min(ty + step, y1), tx, min(tx + step, x1), label))
    return np.asarray(rows, np.int64).reshape(-1, 5)


def _check_params(params):
    if not isinstance(params, RGRParams):
        raise ValueError(f'params: expected RGRParams, got {type(params).__name__}')


def _lab(rgb):
    """CIELAB of packed uint8 RGB pixels, (P, 3) float32 in CIE units.

    OpenCV's 8-bit conversion stores ``L * 255 / 100`` and ``a + 128``, ``b + 128``; we undo
    that scaling, so L lies in [0, 100] and a, b in about [-128, 127] (quantised to about
    0.4 and 1 unit, far below the colour differences that matter here).
    """
    lab = cv2.cvtColor(rgb.reshape(-1, 1, 3), cv2.COLOR_RGB2LAB).reshape(-1, 3)
    out = lab.astype(np.float32)
    out[:, 0] *= np.float32(100.0 / 255.0)
    out[:, 1:] -= np.float32(128.0)
    return out


def _n_threads(n_sets):
    return max(1, min(n_sets, os.cpu_count() or 1))


_WARM = threading.Lock()
_warmed = False


def warm_up():
    """Load (or compile) the numba kernels once per process; later calls return at once."""
    global _warmed
    with _WARM:
        if _warmed:
            return
        image = np.zeros((8, 8, 3), np.uint8)
        image[2:6, 2:6] = 255
        score = np.zeros((8, 8), np.float32)
        score[2:6, 2:6] = 0.9
        score[1, 1] = 0.2
        _refine(image, score, RGRParams(n_sets=2, far_margin=2))
        _warmed = True


def refine_rgr(image, fg_score, params=RGRParams()):
    """Refine a foreground score map by Monte Carlo region growing (RGR).

    Parameters
    ----------
    image : (H, W, 3) ndarray of uint8
        RGB image the scores belong to.
    fg_score : (H, W) ndarray of float
        Normalised foreground score ``S`` (Eq. 2 of the paper), finite, in [0, 1].
    params : RGRParams, optional
        Thresholds, number of sets, seed density, compactness, far margin and RNG seed.

    Returns
    -------
    result : RGRResult
        ``mask`` (bool), ``mean_vote`` and ``spread`` (float32), all (H, W).

    Raises
    ------
    ValueError
        If ``image`` is not a non-empty (H, W, 3) uint8 array, ``fg_score`` is not a finite
        float array of shape (H, W) with values in [0, 1], or ``params`` is not an
        :class:`RGRParams`; the message starts with the argument's name.

    Notes
    -----
    Regions are those of :func:`rgr_regions`. Each of the ``n_sets`` sets draws
    ``K = ceil(|R_H| / cell_size)`` seeds uniformly without replacement from ``R_H``, using
    the ``i``-th child of ``numpy.random.SeedSequence(params.seed)``, so results are
    deterministic for a seed and the sets differ from each other. Growth is SNIC's: a
    priority queue keyed by the distance, seeds at 0; the minimum is popped, labelled with
    its cluster, the cluster centroid (L, a, b, x, y) is updated online, and unlabelled
    8-neighbours are offered with ``d = |c_k - c_i|**2 + (m**2 K / N) |p_k - p_i|**2``.
    The queue keeps one entry per pixel with its smallest offer (a decrease-key heap),
    which pops pixels in the same order as SNIC's queue of all offers. Growth never enters
    the far background. Each cluster votes the fraction of its pixels with ``S > tau0``;
    ``mean_vote`` averages the votes over the sets, ``mask = mean_vote > 0.5``. Far
    background votes 0; a non-far pixel that no growth reaches (a component with no seed
    candidates) votes ``S > tau0``. The sets run on ``min(n_sets, cpu_count)`` threads.
    """
    check_rgb_image(image, 'image')
    check_score_map(fg_score, shape=image.shape, name='fg_score', unit_interval=True)
    _check_params(params)
    warm_up()
    return _refine(image, fg_score, params)


class _Clock:
    """Accumulate wall-clock seconds per stage into a dict (no-op for ``None``)."""

    def __init__(self, timings):
        self.timings = timings
        self.last = time.perf_counter()

    def __call__(self, stage):
        if self.timings is not None:
            now = time.perf_counter()
            self.timings[stage] = self.timings.get(stage, 0.0) + now - self.last
            self.last = now


def _refine(image, fg_score, params, timings=None):
    """Run RGR without validation; ``timings`` (a dict) receives seconds per stage."""
    clock = _Clock(timings)
    height, width = fg_score.shape
    mean_vote = np.zeros((height, width), np.float32)
    spread = np.zeros((height, width), np.float32)
    det, rb_dist, far = _far_background(fg_score, params)
    if far.all():
        return RGRResult(mask=mean_vote > 0.5, mean_vote=mean_vote, spread=spread)
    labels, boxes = _non_far_components(far)
    foreground, background = _seed_regions(fg_score, det, rb_dist, boxes, params)
    seeds = (background & (far == 0)) | foreground
    vote = fg_score > params.tau0
    clock('regions')
    box_arr = _tile_boxes(boxes, GROW_TILE)
    sizes = (box_arr[:, 1] - box_arr[:, 0] + 2) * (box_arr[:, 3] - box_arr[:, 2] + 2)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    n_pix = int(offsets[-1])
    template = np.empty(n_pix, np.int32)
    rgb = np.zeros((n_pix, 3), np.uint8)
    vflag = np.zeros(n_pix, np.uint8)
    feat = np.zeros((n_pix, 5), np.float32)
    stride = np.empty(n_pix, np.int64)
    flat_index = np.zeros(n_pix, np.int64)
    candidates = _pack(np.ascontiguousarray(image), vote, seeds, labels, box_arr, offsets,
                       template, rgb, vflag, feat, stride, flat_index)
    clock('pack')
    feat[:, :3] = _lab(rgb)
    clock('lab')
    n_cand = candidates.shape[0]
    k_seeds = -(-n_cand // params.cell_size)
    spatial_weight = params.compactness ** 2 * k_seeds / (height * width)
    children = np.random.SeedSequence(params.seed).spawn(params.n_sets)
    uniforms = [np.random.default_rng(child).random(k_seeds) for child in children]
    votes = np.empty((params.n_sets, n_pix), np.float32)

    def grow(s):
        _grow_set(template, feat, vflag, stride, offsets, candidates, uniforms[s],
                  spatial_weight, votes[s])

    n_threads = _n_threads(params.n_sets)
    mean_flat = mean_vote.reshape(-1)
    spread_flat = spread.reshape(-1)
    bounds = np.linspace(0, n_pix, n_threads + 1).astype(np.int64)

    def combine(t):
        _combine(votes, template, flat_index, mean_flat, spread_flat, bounds[t], bounds[t + 1])

    if n_threads == 1:
        for s in range(params.n_sets):
            grow(s)
        clock('grow')
        combine(0)
    else:
        with ThreadPoolExecutor(n_threads) as pool:
            list(pool.map(grow, range(params.n_sets)))
            clock('grow')
            list(pool.map(combine, range(n_threads)))
    clock('combine')
    return RGRResult(mask=mean_vote > 0.5, mean_vote=mean_vote, spread=spread)
