"""DenseCRF: fully connected CRF refinement of the foreground score map (beyond the paper).

A two-label (background, flower) fully connected CRF of Kraehenbuehl and Koltun ("Efficient
inference in fully connected CRFs with Gaussian edge potentials", NIPS 2011), the
refinement of DeepLab: the unary is the negative log of the network's softmax
probabilities ``[bg, fg]`` (Eq. 2, :func:`~flower_seg_ros.core.normalization.softmax_scores`),
the pairwise term is Potts with two Gaussian kernels, a smoothness kernel on position
(``gaussian_sxy``, ``gaussian_compat``) and an appearance (bilateral) kernel on position and
RGB colour (``bilateral_sxy``, ``bilateral_srgb``, ``bilateral_compat``). A few mean-field
iterations give the marginal ``Q_fg``; the mask is ``Q_fg > threshold`` (0.5: the arg max).

Inference is not our own code: it is the PyPI package ``pydensecrf2`` (pinned in
``requirements.txt``), Philipp Kraehenbuehl's C++ implementation with permutohedral-lattice
filtering, called with its defaults (diagonal kernels, symmetric normalisation). It runs on
one thread and holds the Python GIL while it filters. The default weights are the usual
DeepLab / pydensecrf example settings but for the colour width: 8 instead of 13, because a
wider one counts pale sky, grass and bark as like the petals and lets them outvote small
blossoms (docs/evaluation.md, "The CRF's colour width"). They must follow the network's
calibration, so measure before relying on them.

``DenseCRFParams.work_scale`` runs the CRF on a resized copy of the image and the
probabilities (``cv2.INTER_AREA``) with the spatial widths ``gaussian_sxy`` and
``bilateral_sxy`` multiplied by it, so that the kernels cover the same part of the image,
and resizes ``Q_fg`` back (``cv2.INTER_LINEAR``). With the symmetric normalisation the
pairwise messages are weighted means rather than sums, so the compatibilities need no
rescaling. The cost is about ``work_scale ** 2`` of full resolution.
"""

from dataclasses import dataclass
import math
import time

import cv2
from flower_seg_ros.core.refinement.result import RefinementResult
from flower_seg_ros.core.validation import (
    check_int, check_open_interval, check_range, check_rgb_image, check_score_map)
import numpy as np

#: The PyPI distribution that provides the ``pydensecrf`` module, and its pinned version.
PYDENSECRF_REQUIREMENT = 'pydensecrf2==1.1'


@dataclass(frozen=True)
class DenseCRFParams:
    """Parameters of :func:`refine_densecrf`.

    Attributes
    ----------
    gaussian_sxy : float
        Spatial standard deviation of the smoothness kernel, in image pixels (at full
        resolution), positive.
    gaussian_compat : float
        Weight (Potts compatibility) of the smoothness kernel, at least 0; 0 leaves it out.
    bilateral_sxy : float
        Spatial standard deviation of the appearance kernel, in image pixels (at full
        resolution), positive.
    bilateral_srgb : float
        Colour standard deviation of the appearance kernel, in 8-bit RGB units, positive.
    bilateral_compat : float
        Weight of the appearance kernel, at least 0; 0 leaves it out.
    iterations : int
        Mean-field iterations, 1 to 100.
    threshold : float
        The mask is ``Q_fg > threshold``, in (0, 1); 0.5 is the arg max of the two labels.
    clip : float
        Probabilities are clipped to ``[clip, 1]`` before the log of the unary, in
        (0, 0.5): a probability of 0 would make the unary infinite.
    work_scale : float
        Resolution of the CRF, in (0, 1]: 1 (the default) is full resolution (the shipped
        pipeline, ``PipelineConfig()``, runs it at a lower one); below 1 the CRF runs on the
        image and the probabilities resized by this linear factor, with both spatial widths
        scaled by it, and ``Q_fg`` is resized back.

    Raises
    ------
    ValueError
        When a field is out of range; the message starts with the field's name.
    """

    gaussian_sxy: float = 3.0
    gaussian_compat: float = 3.0
    bilateral_sxy: float = 80.0
    bilateral_srgb: float = 8.0
    bilateral_compat: float = 10.0
    iterations: int = 5
    threshold: float = 0.5
    clip: float = 1e-5
    work_scale: float = 1.0

    def __post_init__(self):
        check_range(self.gaussian_sxy, 'gaussian_sxy', 0.0, math.inf, low_open=True,
                    high_open=True)
        check_range(self.gaussian_compat, 'gaussian_compat', 0.0, math.inf, high_open=True)
        check_range(self.bilateral_sxy, 'bilateral_sxy', 0.0, math.inf, low_open=True,
                    high_open=True)
        check_range(self.bilateral_srgb, 'bilateral_srgb', 0.0, math.inf, low_open=True,
                    high_open=True)
        check_range(self.bilateral_compat, 'bilateral_compat', 0.0, math.inf, high_open=True)
        check_int(self.iterations, 'iterations', 1, 100)
        check_open_interval(self.threshold, 'threshold')
        check_open_interval(self.clip, 'clip', 0.0, 0.5)
        check_range(self.work_scale, 'work_scale', 0.0, 1.0, low_open=True)


def _check_params(params):
    if not isinstance(params, DenseCRFParams):
        raise ValueError(f'params: expected DenseCRFParams, got {type(params).__name__}')


def _pydensecrf():
    """Import ``pydensecrf.densecrf`` and ``pydensecrf.utils``; a clear error if missing."""
    try:
        import pydensecrf.densecrf as densecrf
        import pydensecrf.utils as utils
    except ImportError as error:
        raise ImportError(
            f'densecrf: refinement method needs the pip package {PYDENSECRF_REQUIREMENT} '
            f'(pip install {PYDENSECRF_REQUIREMENT}): {error}') from error
    return densecrf, utils


def _lap(timings, stage, since):
    now = time.perf_counter()
    if timings is not None:
        timings[stage] = timings.get(stage, 0.0) + now - since
    return now


def crf_marginal(image, fg_prob, bg_prob, params, timings=None):
    """Return the CRF's flower marginal ``Q_fg`` (float32, image size); no validation.

    ``fg_prob`` and ``bg_prob`` are the per-pixel label probabilities the unary is made
    from (``-log(clip(p))``, pydensecrf's ``unary_from_softmax``); ``timings`` (a dict)
    receives seconds for ``resize``, ``unary``, ``pairwise`` (building the lattices) and
    ``inference``.
    """
    densecrf, utils = _pydensecrf()
    start = time.perf_counter()
    height, width = fg_prob.shape
    scale = params.work_scale
    if scale != 1.0:
        size = (max(1, int(math.floor(width * scale + 0.5))),
                max(1, int(math.floor(height * scale + 0.5))))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        # INTER_AREA averages, so the probabilities stay in [0, 1].
        fg_prob = cv2.resize(np.asarray(fg_prob, np.float32), size,
                             interpolation=cv2.INTER_AREA)
        bg_prob = cv2.resize(np.asarray(bg_prob, np.float32), size,
                             interpolation=cv2.INTER_AREA)
        start = _lap(timings, 'resize', start)
    work_h, work_w = fg_prob.shape
    probs = np.stack([np.asarray(bg_prob, np.float32), np.asarray(fg_prob, np.float32)])
    unary = np.ascontiguousarray(utils.unary_from_softmax(probs, clip=params.clip))
    crf = densecrf.DenseCRF2D(work_w, work_h, 2)
    crf.setUnaryEnergy(unary)
    start = _lap(timings, 'unary', start)
    if params.gaussian_compat > 0.0:
        crf.addPairwiseGaussian(sxy=params.gaussian_sxy * scale, compat=params.gaussian_compat)
    if params.bilateral_compat > 0.0:
        crf.addPairwiseBilateral(sxy=params.bilateral_sxy * scale, srgb=params.bilateral_srgb,
                                 # pydensecrf refuses read-only buffers: require a
                                 # writable C-contiguous copy when needed
                                 rgbim=np.require(image, np.uint8, ['C', 'W']),
                                 compat=params.bilateral_compat)
    start = _lap(timings, 'pairwise', start)
    q = np.asarray(crf.inference(params.iterations), np.float32)
    q_fg = np.ascontiguousarray(q[1].reshape(work_h, work_w))
    start = _lap(timings, 'inference', start)
    if scale != 1.0:
        q_fg = cv2.resize(q_fg, (width, height), interpolation=cv2.INTER_LINEAR)
        _lap(timings, 'resize', start)
    return q_fg


def refine_densecrf(image, fg_score, params=DenseCRFParams(), bg_score=None, timings=None):
    """Refine a foreground score map with a fully connected CRF (DenseCRF).

    Parameters
    ----------
    image : (H, W, 3) ndarray of uint8
        RGB image the scores belong to (the appearance kernel's colours).
    fg_score : (H, W) ndarray of float
        Normalised foreground score ``S`` (Eq. 2), finite, in [0, 1].
    params : DenseCRFParams, optional
        Kernel widths and weights, iterations, threshold, clip and working resolution.
    bg_score : (H, W) ndarray of float, optional
        The softmax's background probability (``ScoreMaps.bg``); ``None`` means
        ``1 - fg_score``. With ``params.clip`` at 1e-5 the two differ only below the clip.
    timings : dict, optional
        Receives the seconds of each stage (see :func:`crf_marginal`).

    Returns
    -------
    result : RefinementResult
        ``mask = Q_fg > params.threshold``, ``mean_vote = Q_fg`` (the CRF's flower marginal
        after ``params.iterations`` mean-field steps), ``spread`` zeros (no Monte Carlo
        sets), ``method = 'densecrf'``; all (H, W).

    Raises
    ------
    ValueError
        If ``image`` is not a non-empty (H, W, 3) uint8 array, ``fg_score`` / ``bg_score``
        are not finite float arrays of shape (H, W) in [0, 1], or ``params`` is not a
        :class:`DenseCRFParams`; the message starts with the argument's name.
    ImportError
        If ``pydensecrf2`` is not installed.
    """
    check_rgb_image(image, 'image')
    check_score_map(fg_score, shape=image.shape, name='fg_score', unit_interval=True)
    if bg_score is None:
        bg_score = 1.0 - np.asarray(fg_score, np.float32)
    else:
        check_score_map(bg_score, shape=image.shape, name='bg_score', unit_interval=True)
    _check_params(params)
    q_fg = crf_marginal(image, fg_score, bg_score, params, timings)
    return RefinementResult(mask=q_fg > params.threshold, mean_vote=q_fg,
                            spread=np.zeros(q_fg.shape, np.float32), method='densecrf')
