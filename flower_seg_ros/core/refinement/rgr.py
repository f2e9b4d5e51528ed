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

This module is the driver (:func:`refine_rgr`); the parts live beside it, in the order of
the data: :mod:`.rgr_params` (parameters, results, shared constants), :mod:`.rgr_regions`
(regions, crops, skeletons, packing), :mod:`.rgr_growing` (the compiled growth of one seed
set, the sets on threads) and :mod:`.rgr_voting` (mean and spread of the votes). Every
name this module exported before the split is still importable from it.
"""

import math
import os
import threading
import time

import cv2
# The parts, in the order of the data: parameters, regions and packing, growth, voting. Their
# names (including the private kernels the tests drive) stay importable from here.
from flower_seg_ros.core.refinement.rgr_growing import (  # noqa: F401
    _BUCKET_BASE, _CHUNK, _draw_seeds, _grow_set, _N_BUCKETS, grow_sets)
from flower_seg_ros.core.refinement.rgr_params import (  # noqa: F401
    _as_score, _BLOCKED, _check_params, _FREE, _Radii, BG_DILATION_ITERATIONS,
    BG_SKELETON_BAND, FG_EROSION_ITERATIONS, RGRParams, RGRRegions, RGRResult, TAU_F_FACTOR)
from flower_seg_ros.core.refinement.rgr_regions import (  # noqa: F401
    _far_background, _non_far_components, _thin, pack_crops, rgr_regions, thin)
from flower_seg_ros.core.refinement.rgr_voting import combine_votes
from flower_seg_ros.core.validation import check_rgb_image, check_score_map
import numpy as np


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
    n_threads = _n_threads(params.n_sets)
    packed = pack_crops(image, fg_score, dist, far, params, radii, n_threads)
    clock('regions')
    packed.add_colour()
    clock('lab')
    k_seeds = -(-packed.candidates.shape[0] // params.cell_size)
    spatial_weight = params.compactness ** 2 * k_seeds / (height * width)
    children = np.random.SeedSequence(params.seed).spawn(params.n_sets)
    uniforms = [np.random.default_rng(child).random(k_seeds) for child in children]
    votes = grow_sets(packed, uniforms, spatial_weight, n_threads)
    clock('grow')
    combine_votes(votes, packed, mean_vote, spread, n_threads)
    clock('combine')
    return RGRResult(mask=mean_vote > 0.5, mean_vote=mean_vote, spread=spread)
