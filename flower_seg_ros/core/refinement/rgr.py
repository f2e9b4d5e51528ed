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
so the cost follows the detections rather than the frame size. ``RGRParams.work_scale``
(default 1, the paper's full resolution) optionally runs the whole refinement on a
resized copy of the image and scores and resizes the votes back, for frame rates that
full-resolution growth cannot reach. The compiled kernels use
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
from numba.cpython.unsafe.numbers import trailing_zeros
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

_BLOCK = 8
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
        High-confidence foreground threshold, positive and above ``tau_b``. ``None`` means
        ``1.25 * tau0`` (the paper's choice). A value of 1 or more leaves ``R_F`` empty (no
        score exceeds 1): the sets then seed from the near background only.
    n_sets : int
        Number of Monte Carlo seed sets, at least 1.
    cell_size : int
        Pixels of seed candidate area per seed, at least 1: each set draws
        ``ceil(|R_H| / cell_size)`` seeds.
    compactness : float
        SNIC compactness ``m``, at least 0; the spatial term of the distance is weighted by
        ``m**2 * K / N`` (``K`` seeds, ``N = H * W`` pixels).
    far_margin : int
        Side, in pixels, of the square that erodes the distance part of ``R_B`` into the
        far background, at least 0 (0 and 1: no erosion, the whole distance part is far and
        only the background skeleton near detections remains as background seeds).
    seed : int
        Seed of the random generator, at least 0. Set ``i`` uses the ``i``-th child of
        ``numpy.random.SeedSequence(seed)``.
    work_scale : float
        Resolution of the refinement, in (0, 1]. 1 (the default) is the paper's
        full-resolution RGR. Below 1, :func:`refine_rgr` resizes the image and the score map
        by this linear factor (``cv2.INTER_AREA``), runs RGR there with ``far_margin`` and
        the 10 erosion / dilation iterations scaled by it (rounded, at least 1 iteration),
        and resizes ``mean_vote`` and ``spread`` back (``cv2.INTER_LINEAR``);
        ``mask = mean_vote > 0.5`` at full size. ``cell_size`` stays in working pixels and
        ``N`` in the spatial weight is the working pixel count. Growth costs about
        ``work_scale ** 2`` of full resolution; boundaries are only as fine as the working
        grid. :func:`rgr_regions` ignores it.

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
    work_scale: float = 1.0

    def __post_init__(self):
        check_open_interval(self.tau0, 'tau0')
        check_open_interval(self.tau_b, 'tau_b')
        if self.tau_f is not None:
            # tau_f >= 1 is allowed: no score exceeds 1, so R_F is empty and RGR seeds from the
            # near background only (what 1.25 * tau0 gives for tau0 >= 0.8).
            check_range(self.tau_f, 'tau_f', 0.0, math.inf, low_open=True, high_open=True)
        if self.tau_f_value <= self.tau_b:
            raise ValueError(
                f'tau_f: must exceed tau_b = {self.tau_b}, got {self.tau_f_value}')
        check_int(self.n_sets, 'n_sets', 1)
        check_int(self.cell_size, 'cell_size', 1)
        check_range(self.compactness, 'compactness', 0.0, math.inf, high_open=True)
        check_int(self.far_margin, 'far_margin', 0)
        check_int(self.seed, 'seed', 0)
        check_range(self.work_scale, 'work_scale', 0.0, 1.0, low_open=True)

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


@dataclass(frozen=True)
class _Radii:
    """Morphology sizes in working pixels (all of them scale with ``work_scale``)."""

    fg_erosion: int = FG_EROSION_ITERATIONS
    bg_dilation: int = BG_DILATION_ITERATIONS
    bg_band: int = BG_SKELETON_BAND
    far_margin: int = 80

    @classmethod
    def scaled(cls, params, scale):
        def size(n, low):
            return max(low, int(math.floor(n * scale + 0.5)))
        bg = size(BG_DILATION_ITERATIONS, 1)
        return cls(fg_erosion=size(FG_EROSION_ITERATIONS, 1), bg_dilation=bg, bg_band=3 * bg,
                   far_margin=size(params.far_margin, 0))


def _far_background(fg_score, params, radii):
    """Return ``(dist, far)``: L1 distance to ``S > tau_b`` (float32) and far (uint8).

    ``dist > 10`` is the distance part of ``R_B``: an L1 (city block) distance above ``n``
    is exactly "not reached by ``n`` dilations with the 3x3 cross". ``None, None`` when no
    pixel has ``S > tau_b`` (everything is far background).
    """
    clear = (fg_score <= params.tau_b).astype(np.uint8)
    if clear.all():
        return None, None
    dist = cv2.distanceTransform(clear, cv2.DIST_L1, 3)
    rb_dist = (dist > radii.bg_dilation).astype(np.uint8)
    if radii.far_margin > 1:
        kernel = np.ones((radii.far_margin, radii.far_margin), np.uint8)
        far = cv2.erode(rb_dist, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=1)
    else:
        far = rb_dist
    return dist, far


def _non_far_components(far):
    """Group the non-far region into crops; return ``(block labels, boxes)``.

    The non-far mask is reduced to 8x8 blocks (a block is non-far if any pixel is) and the
    blocks' 8-connected components are labelled: each pixel-level component lies inside
    one block component, so growth never crosses from one crop to another. ``boxes`` rows
    are ``(y0, y1, x0, x1, label)`` in pixels.
    """
    h, w = far.shape
    hb, wb = -(-h // _BLOCK), -(-w // _BLOCK)
    non_far = cv2.copyMakeBorder((far == 0).astype(np.uint8) * 255, 0, hb * _BLOCK - h, 0,
                                 wb * _BLOCK - w, cv2.BORDER_CONSTANT, value=0)
    blocks = (cv2.resize(non_far, (wb, hb), interpolation=cv2.INTER_AREA) > 0).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(blocks, connectivity=8,
                                                           ltype=cv2.CV_32S)
    boxes = np.array([(y * _BLOCK, min(h, (y + bh) * _BLOCK), x * _BLOCK,
                       min(w, (x + bw) * _BLOCK), label)
                      for label, (x, y, bw, bh, _) in enumerate(stats[1:n], start=1)],
                     np.int64).reshape(-1, 5)
    return labels, boxes


def _crop_regions(fg_score, dist, box, params, radii):
    """Return ``(R_F thinned, band skeleton)`` as bool arrays on the crop ``box``.

    ``R_B`` on the crop is ``dist > radii.bg_dilation`` OR the band skeleton.
    """
    dtype = fg_score.dtype.type
    top, bottom, left, right = (int(v) for v in box[:4])
    rf, band, box = _box_masks(fg_score, dist, top, bottom, left, right,
                               dtype(params.tau_f_value), dtype(params.tau_b),
                               radii.bg_band)
    rf_thin = np.zeros(rf.shape, bool)
    y0, y1, x0, x1 = box
    if y1 > y0:
        # On the tight box of R_F (plus a ring of non-R_F pixels where the crop allows) the
        # erosion and the thinning are the same as on the whole crop. Erosion by the cross,
        # n times == L1 distance to the nearest non-R_F pixel above n (outside the image
        # counts as R_F, as for cv2.erode's default border).
        sub = np.ascontiguousarray(rf[y0:y1, x0:x1])
        rf_thin[y0:y1, x0:x1] = (cv2.distanceTransform(sub, cv2.DIST_L1, 3)
                                 > radii.fg_erosion)
        _add_skeleton(sub, rf_thin[y0:y1, x0:x1])
    return rf_thin, _thin(band)


def _add_skeleton(mask, out):
    """OR the skeleton of the uint8 ``mask`` into the bool array ``out`` (same shape).

    The skeleton is :func:`skimage.morphology.skeletonize`, run per 8-connected component on
    the component's box plus a one-pixel ring: it decides each pixel from its 3x3
    neighbourhood, which never holds pixels of another component, so this equals
    skeletonising the whole mask while thinning only where the components are.
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8,
                                                           ltype=cv2.CV_32S)
    h, w = mask.shape
    for i in range(1, n):
        x, y, bw, bh = (int(v) for v in stats[i, :4])
        y0, y1, x0, x1 = max(0, y - 1), min(h, y + bh + 1), max(0, x - 1), min(w, x + bw + 1)
        out[y0:y1, x0:x1] |= skeletonize(labels[y0:y1, x0:x1] == i)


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
    The skeleton of ``R_F`` is :func:`skimage.morphology.skeletonize` on the box around
    ``R_F``; the skeleton of the background is a Zhang-Suen thinning (:func:`thin`), which
    only examines boundary pixels and so stays cheap on the large background band. For
    small flowers the skeleton is most of their seeds, so its exact form matters: it
    decides how many clusters a small flower starts with. The skeleton of ``S <= tau_b`` is
    computed on that set intersected with ``BG_SKELETON_BAND`` (30) cross dilations of
    ``S > tau_b``, and only inside the crops around the non-far region. This bounds the
    thinning to a few iterations; only the skeleton's part within
    ``BG_DILATION_ITERATIONS`` (10) of ``S > tau_b`` can change ``R_B``, and there the
    band's skeleton follows the full one (the medial lines of gaps narrower than about
    20 px between detections). The far background is the erosion of the distance part of
    ``R_B`` only: a skeleton pixel lies within 10 px of a pixel with ``S > tau_b``, so for
    ``far_margin > 21`` it could not change the erosion anyway.
    """
    check_score_map(fg_score, name='fg_score', unit_interval=True)
    _check_params(params)
    fg_score = _as_score(fg_score)
    shape = fg_score.shape
    foreground = np.zeros(shape, bool)
    radii = _Radii.scaled(params, 1.0)
    dist, far = _far_background(fg_score, params, radii)
    if dist is None:
        background = np.ones(shape, bool)
        return RGRRegions(vote=np.zeros(shape, bool), foreground=foreground,
                          background=background, far=background.copy(),
                          seeds=np.zeros(shape, bool))
    background = dist > radii.bg_dilation
    _, boxes = _non_far_components(far)
    for y0, y1, x0, x1, _ in boxes:
        rf_thin, band_skeleton = _crop_regions(fg_score, dist, (y0, y1, x0, x1), params,
                                               radii)
        foreground[y0:y1, x0:x1] |= rf_thin
        background[y0:y1, x0:x1] |= band_skeleton
    far = far > 0
    seeds = (background & ~far) | foreground
    return RGRRegions(vote=fg_score > params.tau0, foreground=foreground,
                      background=background, far=far, seeds=seeds)


def thin(mask):
    """Skeletonise a binary mask by Zhang-Suen thinning.

    Parameters
    ----------
    mask : (H, W) ndarray of bool or uint8
        The set to thin; pixels outside the array count as background.

    Returns
    -------
    skeleton : (H, W) ndarray of bool
        A one-pixel-wide, 8-connected subset of ``mask`` with the topology of ``mask``.

    Notes
    -----
    Zhang and Suen, "A fast parallel algorithm for thinning digital patterns", CACM 1984.
    Only pixels on the current boundary are examined in each sub-iteration, so the cost
    follows the area removed rather than ``H * W`` times the number of iterations.
    """
    return _thin(np.asarray(mask).astype(np.uint8))


# ---------------------------------------------------------------------------------------------
# Compiled kernels


#: Bucket queue: a key ``d`` goes to bucket ``(bits(float32(d)) >> 16) - _BUCKET_BASE``,
#: i.e. buckets are 1/128 of an octave of ``d`` wide (0.8 %, 0.4 % in colour distance)
#: between ``2**-10`` and ``2**22``; smaller keys share bucket 0, larger the last one.
_N_BUCKETS = 32 * 128
_BUCKET_BASE = 117 << 7
_DY = (-1, -1, -1, 0, 0, 1, 1, 1)
_DX = (-1, 0, 1, -1, 1, -1, 0, 1)
#: OpenCV's 8-bit L is ``L * 255 / 100``; squared scale back to CIE units.
_L_SCALE2 = (100.0 / 255.0) ** 2


@numba.njit(cache=True, nogil=True)
def _draw_seeds(n_candidates, uniforms):
    """Partial Fisher-Yates: ``len(uniforms)`` distinct indices below ``n_candidates``."""
    k = uniforms.shape[0]
    perm = np.empty(n_candidates, np.int32)
    for i in range(n_candidates):
        perm[i] = i
    for i in range(k):
        j = i + int(uniforms[i] * (n_candidates - i))
        if j >= n_candidates:
            j = n_candidates - 1
        tmp = perm[i]
        perm[i] = perm[j]
        perm[j] = tmp
    return perm[:k].copy()


#: Queue entries (int32 pixel indices) live in chunks of this many; a bucket is a linked
#: list of chunks, filled at its tail and emptied from its head (first in, first out).
_CHUNK = 64


@numba.njit(cache=True, nogil=True, error_model='numpy')
def _grow_set(template, colour, crops, candidates, uniforms, spatial_weight, out, rec, pool,
              chunk_next):
    """Grow one Monte Carlo set and write each pixel's cluster vote into ``out``.

    ``template`` holds ``_BLOCKED`` (-2) for pixels that may not be grown into and
    ``_FREE`` (-1) for the others; ``colour`` packs the 8-bit Lab colour and the vote flag
    of each pixel as ``L | a << 8 | b << 16 | v << 24``; ``crops`` rows are
    ``(start, stop, row stride)`` of each crop in the packed arrays (a pixel's crop
    coordinates follow from its index and the stride). Pixels never reached get their own
    vote. ``rec`` ((P, 2) int32), ``pool`` (int32, ``_CHUNK`` per chunk) and ``chunk_next``
    (int32, one per chunk) are work buffers, reused across sets. Returns 0, or -1 when
    ``pool`` ran out of chunks (``out`` is then incomplete: retry with more chunks).

    Per pixel the set keeps ``state`` (``>= 0``: cluster label; -1: free; -2: blocked;
    ``-3 - k``: offered to cluster ``k``) and ``best`` (the smallest offer so far),
    interleaved in ``rec`` for locality. An offer is queued only when it beats ``best``, so
    the first time a pixel leaves the queue it carries its smallest offer and its cluster is
    the one in ``state``; later (stale) entries are skipped, as in SNIC. Distances are
    float32. The queue is a bucket queue with 0.8 % wide buckets in ``d`` (first in, first
    out within a bucket): it orders pixels as SNIC's exact queue except between offers that
    differ by less than a bucket width (0.4 % in colour distance, finer than the 8-bit Lab
    input); the tests compare it with an exact heapq SNIC. Crops do not touch (growth
    cannot leave a component), so they are grown one by one. No array is allocated or
    rebound inside the loop: rebinding an array variable there makes numba count
    references on every iteration, which cost half of the time of an earlier version.
    Pixel indices are unsigned (no negative-index wraparound code), ``rec`` is addressed
    flat, and crop rows come from a float reciprocal of the stride (no 64-bit division).
    Blocked, seed and labelled pixels have ``best = -inf``, so the single test
    ``d < best`` rejects them (one unpredictable branch per neighbour instead of two).
    """
    n_pix = template.shape[0]
    flat = rec.reshape(-1)
    recf = flat.view(np.float32)
    for i in range(n_pix):
        t = template[i]
        flat[2 * i] = t
        recf[2 * i + 1] = -np.inf if t == _BLOCKED else np.inf
    seeds = candidates[_draw_seeds(candidates.shape[0], uniforms)]
    k_seeds = seeds.shape[0]
    # Cluster record: L, a, b (8-bit Lab units), x, y (crop coordinates), count, votes.
    cent = np.zeros((k_seeds, 8), np.float32)
    # Mark the seeds; they are numbered in packed order when their crop starts, so that
    # the clusters of neighbouring pixels have neighbouring records in ``cent``.
    for s in range(k_seeds):
        flat[2 * seeds[s]] = 0
        recf[2 * seeds[s] + 1] = -np.inf
    next_label = 0
    key32 = np.zeros(1, np.float32)
    key_bits = key32.view(np.int32)
    w = np.float32(spatial_weight)
    ls2 = np.float32(_L_SCALE2)
    fdy = np.array(_DY, np.float32)
    fdx = np.array(_DX, np.float32)
    offsets = np.empty(8, np.int64)
    # Per bucket: head chunk and read position, tail chunk and write position.
    head_chunk = np.full(_N_BUCKETS, -1, np.int32)
    head_pos = np.zeros(_N_BUCKETS, np.int32)
    tail_chunk = np.full(_N_BUCKETS, -1, np.int32)
    tail_pos = np.zeros(_N_BUCKETS, np.int32)
    nonempty = np.zeros(_N_BUCKETS // 64, np.uint64)
    one = np.uint64(1)
    all_bits = ~np.uint64(0)
    n_chunks = chunk_next.shape[0]
    for c in range(crops.shape[0]):
        start, stop, stride = crops[c, 0], crops[c, 1], crops[c, 2]
        for o in range(8):
            offsets[o] = _DY[o] * stride + _DX[o]
        inv_stride = 1.0 / stride
        n_alloc = 0
        free_chunk = -1
        live = 0
        cur = _N_BUCKETS
        # Seeds leave the queue first (key 0); then the queue holds the offers.
        first = True
        i = start
        while True:
            if first:
                while i < stop and flat[2 * i] < 0:
                    i += 1
                if i == stop:
                    first = False
                    continue
                k = next_label
                next_label += 1
                flat[2 * i] = k
                col = colour[i]
                loc = i - start
                yy = np.int64(np.float64(loc) * inv_stride)
                xx = loc - yy * stride
                if xx < 0:
                    yy -= 1
                    xx += stride
                elif xx >= stride:
                    yy += 1
                    xx -= stride
                cent[k, 0] = col & 255
                cent[k, 1] = (col >> 8) & 255
                cent[k, 2] = (col >> 16) & 255
                cent[k, 3] = xx
                cent[k, 4] = yy
                cent[k, 5] = 1.0
                cent[k, 6] = (col >> 24) & 255
                pix = np.uint64(i)
                i += 1
            else:
                if live == 0:
                    break
                word_index = cur >> 6
                word = nonempty[word_index] & (all_bits << np.uint64(cur & 63))
                while word == 0:
                    word_index += 1
                    word = nonempty[word_index]
                cur = (word_index << 6) + trailing_zeros(word)
                hc = head_chunk[cur]
                hp = head_pos[cur]
                pix = np.uint64(pool[hc * _CHUNK + hp])
                hp += 1
                if hc == tail_chunk[cur] and hp == tail_pos[cur]:
                    chunk_next[hc] = free_chunk
                    free_chunk = hc
                    head_chunk[cur] = -1
                    tail_chunk[cur] = -1
                    nonempty[word_index] &= ~(one << np.uint64(cur & 63))
                elif hp == _CHUNK:
                    head_chunk[cur] = chunk_next[hc]
                    head_pos[cur] = 0
                    chunk_next[hc] = free_chunk
                    free_chunk = hc
                else:
                    head_pos[cur] = hp
                live -= 1
                v = flat[2 * pix]
                if v >= 0:
                    continue
                k = -3 - v
                flat[2 * pix] = k
                recf[2 * pix + 1] = -np.inf
                col = colour[pix]
                loc = np.int64(pix) - start
                yy = np.int64(np.float64(loc) * inv_stride)
                xx = loc - yy * stride
                if xx < 0:
                    yy -= 1
                    xx += stride
                elif xx >= stride:
                    yy += 1
                    xx -= stride
                n = cent[k, 5] + np.float32(1.0)
                inv = np.float32(1.0) / n
                cent[k, 0] += (np.float32(col & 255) - cent[k, 0]) * inv
                cent[k, 1] += (np.float32((col >> 8) & 255) - cent[k, 1]) * inv
                cent[k, 2] += (np.float32((col >> 16) & 255) - cent[k, 2]) * inv
                cent[k, 3] += (np.float32(xx) - cent[k, 3]) * inv
                cent[k, 4] += (np.float32(yy) - cent[k, 4]) * inv
                cent[k, 5] = n
                cent[k, 6] += np.float32((col >> 24) & 255)
            c0 = cent[k, 0]
            c1 = cent[k, 1]
            c2 = cent[k, 2]
            py = np.float32(yy) - cent[k, 4]
            px = np.float32(xx) - cent[k, 3]
            for o in range(8):
                j = np.uint64(np.int64(pix) + offsets[o])
                col = colour[j]
                d0 = np.float32(col & 255) - c0
                d1 = np.float32((col >> 8) & 255) - c1
                d2 = np.float32((col >> 16) & 255) - c2
                dy = py + fdy[o]
                dx = px + fdx[o]
                d = ls2 * d0 * d0 + d1 * d1 + d2 * d2 + w * (dx * dx + dy * dy)
                if d < recf[2 * j + 1]:
                    recf[2 * j + 1] = d
                    flat[2 * j] = -3 - k
                    key32[0] = d
                    b = (key_bits[0] >> 16) - _BUCKET_BASE
                    if b < 0:
                        b = 0
                    elif b >= _N_BUCKETS:
                        b = _N_BUCKETS - 1
                    tc = tail_chunk[b]
                    tp = tail_pos[b]
                    if tc < 0 or tp == _CHUNK:
                        if free_chunk >= 0:
                            nc = free_chunk
                            free_chunk = chunk_next[nc]
                        elif n_alloc < n_chunks:
                            nc = n_alloc
                            n_alloc += 1
                        else:
                            return -1
                        chunk_next[nc] = -1
                        if tc < 0:
                            head_chunk[b] = nc
                            head_pos[b] = 0
                            nonempty[b >> 6] |= one << np.uint64(b & 63)
                        else:
                            chunk_next[tc] = nc
                        tc = nc
                        tp = 0
                        tail_chunk[b] = nc
                    pool[tc * _CHUNK + tp] = np.int32(j)
                    tail_pos[b] = tp + 1
                    live += 1
                    if b < cur:
                        cur = b
    frac = np.empty(k_seeds, np.float32)
    for s in range(k_seeds):
        frac[s] = cent[s, 6] / cent[s, 5]
    for i in range(n_pix):
        v = flat[2 * i]
        if v >= 0:
            out[i] = frac[v]
        elif v != _BLOCKED:
            out[i] = np.float32((colour[i] >> 24) & 255)
    return 0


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
def _thin(mask):
    """Zhang-Suen thinning of a uint8 mask (outside is background); bool skeleton."""
    h, w = mask.shape
    wp = w + 2
    img = np.zeros((h + 2) * wp, np.uint8)
    n_set = 0
    for y in range(h):
        for x in range(w):
            if mask[y, x]:
                img[(y + 1) * wp + x + 1] = 1
                n_set += 1
    listed = np.zeros(img.shape[0], np.uint8)
    cand = np.empty(n_set, np.int64)
    n_cand = 0
    offs = np.array([-wp, -wp + 1, 1, wp + 1, wp, wp - 1, -1, -wp - 1])
    for p in range(img.shape[0]):
        if img[p]:
            for o in range(8):
                if not img[p + offs[o]]:
                    cand[n_cand] = p
                    n_cand += 1
                    listed[p] = 1
                    break
    delete = np.empty(n_set, np.int64)
    nb = np.empty(8, np.uint8)
    changed = True
    while changed:
        changed = False
        for step in range(2):
            n_del = 0
            for c in range(n_cand):
                p = cand[c]
                count = 0
                for o in range(8):
                    nb[o] = img[p + offs[o]]
                    count += nb[o]
                if count < 2 or count > 6:
                    continue
                transitions = 0
                for o in range(8):
                    if nb[o] == 0 and nb[(o + 1) % 8] == 1:
                        transitions += 1
                if transitions != 1:
                    continue
                # nb: 0 = P2 (north), 1 = P3, 2 = P4 (east), 3 = P5, 4 = P6 (south), 5 = P7,
                # 6 = P8 (west), 7 = P9.
                if step == 0:
                    if nb[0] * nb[2] * nb[4] or nb[2] * nb[4] * nb[6]:
                        continue
                else:
                    if nb[0] * nb[2] * nb[6] or nb[0] * nb[4] * nb[6]:
                        continue
                delete[n_del] = p
                n_del += 1
            if n_del == 0:
                continue
            changed = True
            for d in range(n_del):
                img[delete[d]] = 0
            # Keep the surviving candidates, then add the set neighbours of removed pixels.
            kept = 0
            for c in range(n_cand):
                if img[cand[c]]:
                    cand[kept] = cand[c]
                    kept += 1
            n_cand = kept
            for d in range(n_del):
                p = delete[d]
                for o in range(8):
                    q = p + offs[o]
                    if img[q] and not listed[q]:
                        listed[q] = 1
                        cand[n_cand] = q
                        n_cand += 1
    out = np.empty((h, w), np.bool_)
    for y in range(h):
        for x in range(w):
            out[y, x] = img[(y + 1) * wp + x + 1] != 0
    return out


@numba.njit(cache=True, nogil=True)
def _box_masks(score, dist, top, bottom, left, right, tau_f, tau_b, band_width):
    """Return the crop masks ``S > tau_f`` and ``S <= tau_b and dist <= band_width``.

    Both are uint8 arrays of the crop ``[top:bottom, left:right]``; the third output is the
    box ``(y0, y1, x0, x1)`` of the first mask grown by one pixel (empty when it is empty).
    """
    h, w = bottom - top, right - left
    rf = np.zeros((h, w), np.uint8)
    band = np.zeros((h, w), np.uint8)
    y0, y1, x0, x1 = h, -1, w, -1
    for y in range(h):
        for x in range(w):
            v = score[top + y, left + x]
            if v > tau_f:
                rf[y, x] = 1
                y0 = min(y0, y)
                y1 = max(y1, y)
                x0 = min(x0, x)
                x1 = max(x1, x)
            elif v <= tau_b and dist[top + y, left + x] <= band_width:
                band[y, x] = 1
    if y1 < 0:
        return rf, band, (0, 0, 0, 0)
    return rf, band, (max(0, y0 - 1), min(h, y1 + 2), max(0, x0 - 1), min(w, x1 + 2))


@numba.njit(cache=True, nogil=True)
def _pack_box(image, fg_score, tau0, dist, far, block_labels, label, rf_thin, band_skeleton,
              y0, x0, base, template, rgb, seed_flag, vflag, flat_index, bg_dilation):
    """Copy one crop into the packed arrays at ``base``, with a one-pixel blocked border.

    The crop starts at ``(y0, x0)`` of the full-size arrays and has the shape of
    ``rf_thin``. A pixel is free when it is not far and its 8x8 block has ``label``; it is
    a seed candidate when it is in ``R_F`` (thinned) or ``R_B``.
    """
    h, w = rf_thin.shape
    wp = w + 2
    width = image.shape[1]
    for yy in range(h + 2):
        for xx in range(wp):
            p = base + yy * wp + xx
            template[p] = _BLOCKED
    for y in range(h):
        gy = y0 + y
        by = gy >> 3
        row = base + (y + 1) * wp + 1
        for x in range(w):
            gx = x0 + x
            if far[gy, gx] or block_labels[by, gx >> 3] != label:
                continue
            p = row + x
            template[p] = _FREE
            rgb[p, 0] = image[gy, gx, 0]
            rgb[p, 1] = image[gy, gx, 1]
            rgb[p, 2] = image[gy, gx, 2]
            vflag[p] = fg_score[gy, gx] > tau0
            seed_flag[p] = (rf_thin[y, x] or band_skeleton[y, x]
                            or dist[gy, gx] > bg_dilation)
            flat_index[p] = gy * width + gx


@numba.njit(cache=True, nogil=True)
def _pack_colour(lab, vflag, template, colour):
    for p in range(colour.shape[0]):
        if template[p] == _FREE:
            colour[p] = (np.int32(lab[p, 0]) | (np.int32(lab[p, 1]) << 8)
                         | (np.int32(lab[p, 2]) << 16) | (np.int32(vflag[p]) << 24))


# ---------------------------------------------------------------------------------------------
# Driver


def _as_score(fg_score):
    """C-contiguous float32 or float64 view or copy (other float types become float64)."""
    if fg_score.dtype not in (np.float32, np.float64):
        fg_score = fg_score.astype(np.float64)
    return np.ascontiguousarray(fg_score)


def _check_params(params):
    if not isinstance(params, RGRParams):
        raise ValueError(f'params: expected RGRParams, got {type(params).__name__}')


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
        for dtype in (np.float32, np.float64):
            score = np.zeros((8, 8), dtype)
            score[2:6, 2:6] = 0.9
            score[1, 1] = 0.2
            _refine(image, score, RGRParams(n_sets=2, far_margin=2))
        _warmed = True


def refine_rgr(image, fg_score, params=RGRParams(), timings=None):
    """Refine a foreground score map by Monte Carlo region growing (RGR).

    Parameters
    ----------
    image : (H, W, 3) ndarray of uint8
        RGB image the scores belong to.
    fg_score : (H, W) ndarray of float
        Normalised foreground score ``S`` (Eq. 2 of the paper), finite, in [0, 1].
    params : RGRParams, optional
        Thresholds, number of sets, seed density, compactness, far margin and RNG seed.
    timings : dict, optional
        If given, receives the wall-clock seconds of each stage that ran: ``regions``
        (thresholds, distance transform, far background, crops, skeletons, packing), ``lab``
        (colour conversion), ``grow`` (all Monte Carlo sets), ``combine`` (mean, spread)
        and, with ``params.work_scale < 1``, ``resize`` (to and from the working size).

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
    8-neighbours are offered with ``d = |c_k - c_i|**2 + (m**2 K / N) |p_k - p_i|**2``,
    ``N = H * W``. Colours are CIELAB from OpenCV's 8-bit conversion of the uint8 RGB
    image (D65, sRGB gamma), in CIE units: L = L8 * 100 / 255, a = a8 - 128, b = b8 - 128.
    An offer is queued only when it beats the pixel's best offer so far, and the queue is
    a bucket queue whose buckets are 0.8 % wide in ``d``; pixels leave it in SNIC's order
    except between offers closer than that (see ``_grow_set``). Growth never enters the
    far background. Each cluster votes the fraction of its pixels with ``S > tau0``;
    ``mean_vote`` averages the votes over the sets, ``mask = mean_vote > 0.5``. Far
    background votes 0; a non-far pixel that no growth reaches (a component with no seed
    candidates) votes ``S > tau0``. The sets run on ``min(n_sets, cpu_count)`` threads.
    With ``params.work_scale < 1`` all of this happens on the image and scores resized by
    that factor, and ``mean_vote`` / ``spread`` are resized back (see :class:`RGRParams`).
    """
    check_rgb_image(image, 'image')
    check_score_map(fg_score, shape=image.shape, name='fg_score', unit_interval=True)
    _check_params(params)
    warm_up()
    image = np.ascontiguousarray(image)
    fg_score = _as_score(fg_score)
    if params.work_scale == 1.0:
        return _refine(image, fg_score, params, timings)
    clock = _Clock(timings)
    height, width = fg_score.shape
    size = (max(1, int(math.floor(width * params.work_scale + 0.5))),
            max(1, int(math.floor(height * params.work_scale + 0.5))))
    small_image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    # INTER_AREA averages, so the scores stay in [0, 1].
    small_score = _as_score(cv2.resize(fg_score, size, interpolation=cv2.INTER_AREA))
    clock('resize')
    small = _refine(small_image, small_score, params, timings,
                    _Radii.scaled(params, params.work_scale))
    clock = _Clock(timings)
    mean_vote = cv2.resize(small.mean_vote, (width, height), interpolation=cv2.INTER_LINEAR)
    spread = cv2.resize(small.spread, (width, height), interpolation=cv2.INTER_LINEAR)
    clock('resize')
    return RGRResult(mask=mean_vote > 0.5, mean_vote=mean_vote, spread=spread)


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


def _refine(image, fg_score, params, timings=None, radii=None):
    """Run RGR without validation; ``timings`` (a dict) receives seconds per stage."""
    clock = _Clock(timings)
    if radii is None:
        radii = _Radii.scaled(params, 1.0)
    height, width = fg_score.shape
    mean_vote = np.zeros((height, width), np.float32)
    spread = np.zeros((height, width), np.float32)
    dist, far = _far_background(fg_score, params, radii)
    if dist is None or far.all():
        clock('regions')
        return RGRResult(mask=mean_vote > 0.5, mean_vote=mean_vote, spread=spread)
    block_labels, boxes = _non_far_components(far)
    sizes = (boxes[:, 1] - boxes[:, 0] + 2) * (boxes[:, 3] - boxes[:, 2] + 2)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    n_pix = int(offsets[-1])
    template = np.empty(n_pix, np.int32)
    rgb = np.zeros((n_pix, 3), np.uint8)
    seed_flag = np.zeros(n_pix, np.uint8)
    vflag = np.zeros(n_pix, np.uint8)
    flat_index = np.zeros(n_pix, np.int64)
    tau0 = fg_score.dtype.type(params.tau0)

    def pack(c):
        y0, y1, x0, x1, label = boxes[c]
        rf_thin, band_skeleton = _crop_regions(fg_score, dist, (y0, y1, x0, x1), params,
                                               radii)
        _pack_box(image, fg_score, tau0, dist, far, block_labels, label, rf_thin,
                  band_skeleton, y0, x0, offsets[c], template, rgb, seed_flag, vflag,
                  flat_index, radii.bg_dilation)

    n_threads = _n_threads(params.n_sets)
    with ThreadPoolExecutor(n_threads) as pool:
        # Largest crops first, so that the threads finish together.
        list(pool.map(pack, np.argsort(-sizes, kind='stable')))
    candidates = np.flatnonzero(seed_flag).astype(np.int32)
    clock('regions')
    lab = cv2.cvtColor(rgb.reshape(-1, 1, 3), cv2.COLOR_RGB2LAB).reshape(-1, 3)
    colour = np.zeros(n_pix, np.int32)
    _pack_colour(lab, vflag, template, colour)
    crops = np.stack([offsets[:-1], offsets[1:], boxes[:, 3] - boxes[:, 2] + 2], 1)
    clock('lab')
    n_cand = candidates.shape[0]
    k_seeds = -(-n_cand // params.cell_size)
    spatial_weight = params.compactness ** 2 * k_seeds / (height * width)
    children = np.random.SeedSequence(params.seed).spawn(params.n_sets)
    uniforms = [np.random.default_rng(child).random(k_seeds) for child in children]
    votes = np.empty((params.n_sets, n_pix), np.float32)

    buffers = threading.local()

    def grow(s):
        # Work buffers per thread, reused by the sets it runs (fresh pages cost faults).
        if not hasattr(buffers, 'rec'):
            buffers.rec = np.empty((n_pix, 2), np.int32)
            buffers.chunks = n_pix // _CHUNK + _N_BUCKETS
            buffers.pool = None
        while True:
            if buffers.pool is None or buffers.chunk_next.shape[0] < buffers.chunks:
                buffers.pool = np.empty(buffers.chunks * _CHUNK, np.int32)
                buffers.chunk_next = np.empty(buffers.chunks, np.int32)
            if _grow_set(template, colour, crops, candidates, uniforms[s], spatial_weight,
                         votes[s], buffers.rec, buffers.pool, buffers.chunk_next) == 0:
                return
            buffers.chunks *= 2

    mean_flat = mean_vote.reshape(-1)
    spread_flat = spread.reshape(-1)
    bounds = np.linspace(0, n_pix, n_threads + 1).astype(np.int64)

    def combine(t):
        _combine(votes, template, flat_index, mean_flat, spread_flat, bounds[t], bounds[t + 1])

    with ThreadPoolExecutor(n_threads) as pool:
        list(pool.map(grow, range(params.n_sets)))
        clock('grow')
        list(pool.map(combine, range(n_threads)))
    clock('combine')
    return RGRResult(mask=mean_vote > 0.5, mean_vote=mean_vote, spread=spread)
