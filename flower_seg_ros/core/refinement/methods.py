"""One entry point for every refinement method: :func:`refine`.

Methods (:data:`METHODS`), each with its own frozen parameter object:

- ``rgr`` (the paper's, :func:`refine`'s default): Monte Carlo region growing, :class:`RGRParams`
  (:func:`~flower_seg_ros.core.refinement.rgr.refine_rgr`);
- ``densecrf``: a fully connected CRF on the softmax probabilities, :class:`DenseCRFParams`
  (:func:`~flower_seg_ros.core.refinement.densecrf.refine_densecrf`);
- ``rgr+densecrf``: RGR first, then the CRF with RGR's mean vote as the unary (the shipped
  pipeline's, :class:`~flower_seg_ros.core.pipeline.PipelineConfig`), :class:`RGRDenseCRFParams`;
- ``none``: plain thresholding ``S > tau0``, :class:`ThresholdParams`.

All return a :class:`RefinementResult` (``mask``, ``mean_vote``, ``spread``, ``method``).
"""

from dataclasses import dataclass, field
import time

# METHODS: the methods refine() offers; the first, the paper's, is its default (the shipped
# pipeline's is PipelineConfig.refinement, rgr+densecrf). Defined with the shipped defaults,
# which the command line reads without importing numpy.
from flower_seg_ros.core.defaults import METHODS
from flower_seg_ros.core.refinement.densecrf import (
    crf_marginal, DenseCRFParams, refine_densecrf)
from flower_seg_ros.core.refinement.result import RefinementResult
from flower_seg_ros.core.refinement.rgr import refine_rgr, RGRParams
from flower_seg_ros.core.validation import (
    check_open_interval, check_rgb_image, check_score_map)
import numpy as np


@dataclass(frozen=True)
class ThresholdParams:
    """Parameters of the ``none`` method: ``mask = S > tau0``.

    Attributes
    ----------
    tau0 : float
        Threshold, in (0, 1) (the paper's "thresholded CNN" uses RGR's ``tau0``, 0.3).

    Raises
    ------
    ValueError
        When ``tau0`` is out of range; the message starts with ``tau0``.
    """

    tau0: float = 0.3

    def __post_init__(self):
        check_open_interval(self.tau0, 'tau0')


@dataclass(frozen=True)
class RGRDenseCRFParams:
    """Parameters of the ``rgr+densecrf`` method: RGR, then the CRF on RGR's mean vote.

    Attributes
    ----------
    rgr : RGRParams
        The RGR run whose mean vote ``V`` becomes the CRF's unary, ``-log(clip([1 - V, V]))``.
    densecrf : DenseCRFParams
        The CRF's kernels, iterations, threshold and working resolution.

    Raises
    ------
    ValueError
        When a field is not of its type; the message starts with the field's name.
    """

    rgr: RGRParams = field(default_factory=RGRParams)
    densecrf: DenseCRFParams = field(default_factory=DenseCRFParams)

    def __post_init__(self):
        if not isinstance(self.rgr, RGRParams):
            raise ValueError(f'rgr: expected RGRParams, got {type(self.rgr).__name__}')
        if not isinstance(self.densecrf, DenseCRFParams):
            raise ValueError(
                f'densecrf: expected DenseCRFParams, got {type(self.densecrf).__name__}')


#: The parameter class each method takes.
PARAMS_TYPES = {'rgr': RGRParams, 'densecrf': DenseCRFParams,
                'rgr+densecrf': RGRDenseCRFParams, 'none': ThresholdParams}


def check_method(method, name='method'):
    """Return ``method`` if it is one of :data:`METHODS`, else raise ValueError."""
    if not isinstance(method, str) or method not in METHODS:
        choices = ', '.join(repr(m) for m in METHODS)
        raise ValueError(f'{name}: expected one of {choices}, got {method!r}')
    return method


def refine_threshold(image, fg_score, params=ThresholdParams()):
    """Plain thresholding, the ``none`` method: ``mask = S > tau0``, ``mean_vote = S``.

    ``spread`` is zeros. Same arguments and errors as :func:`refine`.
    """
    check_rgb_image(image, 'image')
    check_score_map(fg_score, shape=image.shape, name='fg_score', unit_interval=True)
    if not isinstance(params, ThresholdParams):
        raise ValueError(f'params: expected ThresholdParams, got {type(params).__name__}')
    score = np.asarray(fg_score)
    return RefinementResult(mask=score > params.tau0, mean_vote=score.astype(np.float32),
                            spread=np.zeros(score.shape, np.float32), method='none')


def refine_rgr_densecrf(image, fg_score, params=RGRDenseCRFParams(), timings=None):
    """RGR, then the dense CRF with RGR's mean vote ``V`` as the unary (``rgr+densecrf``).

    The CRF's unary is ``-log(clip([1 - V, V]))``: RGR's cluster votes, which follow
    colour boundaries but are 0 in the far background, replace the network's softmax.
    ``mask = Q_fg > params.densecrf.threshold``, ``mean_vote = Q_fg``, ``spread`` =
    RGR's vote spread (the uncertainty of the unary the CRF started from). ``timings``
    receives RGR's stages (see ``refine_rgr``) and the CRF's (prefixed ``crf_``). Same
    errors as :func:`refine`.
    """
    if not isinstance(params, RGRDenseCRFParams):
        raise ValueError(f'params: expected RGRDenseCRFParams, got {type(params).__name__}')
    voted = refine_rgr(image, fg_score, params.rgr, timings=timings)
    vote = np.clip(voted.mean_vote, 0.0, 1.0)
    crf_timings = None if timings is None else {}
    q_fg = crf_marginal(np.ascontiguousarray(image), vote, 1.0 - vote, params.densecrf,
                        crf_timings)
    if timings is not None:
        for stage, seconds in crf_timings.items():
            timings['crf_' + stage] = timings.get('crf_' + stage, 0.0) + seconds
    return RefinementResult(mask=q_fg > params.densecrf.threshold, mean_vote=q_fg,
                            spread=voted.spread, method='rgr+densecrf')


def refine(image, fg_score, method='rgr', params=None, bg_score=None, timings=None):
    """Refine a foreground score map with the chosen method.

    Parameters
    ----------
    image : (H, W, 3) ndarray of uint8
        RGB image the scores belong to.
    fg_score : (H, W) ndarray of float
        Normalised foreground score ``S`` (Eq. 2), finite, in [0, 1].
    method : str, optional
        One of :data:`METHODS`: ``'rgr'`` (default), ``'densecrf'``, ``'rgr+densecrf'``,
        ``'none'``.
    params : optional
        The method's parameter object (:data:`PARAMS_TYPES`: :class:`RGRParams`,
        :class:`DenseCRFParams`, :class:`RGRDenseCRFParams`, :class:`ThresholdParams`);
        ``None`` means that class's defaults.
    bg_score : (H, W) ndarray of float, optional
        The softmax's background probability, used by ``densecrf`` only (``None``:
        ``1 - fg_score``).
    timings : dict, optional
        Receives seconds per stage of the method (``rgr``, ``densecrf``, ``rgr+densecrf``)
        and, for every method, ``total``.

    Returns
    -------
    result : RefinementResult
        ``mask`` (bool), ``mean_vote`` and ``spread`` (float32), all (H, W), and ``method``.
        ``mean_vote`` is RGR's mean vote, the CRF's ``Q_fg`` or ``S``; ``spread`` is RGR's
        vote spread for ``rgr`` and ``rgr+densecrf``, zeros for ``densecrf`` and ``none``.

    Raises
    ------
    ValueError
        For an unknown ``method`` (message starts with ``method``), ``params`` of another
        method's class (``params``), or a bad image / score map (the argument's name).
    ImportError
        For ``densecrf`` and ``rgr+densecrf`` when ``pydensecrf2`` is not installed.
    """
    check_method(method)
    expected = PARAMS_TYPES[method]
    if params is None:
        params = expected()
    if not isinstance(params, expected):
        raise ValueError(f'params: method {method!r} takes {expected.__name__}, got '
                         f'{type(params).__name__}')
    start = time.perf_counter()
    if method == 'rgr':
        voted = refine_rgr(image, fg_score, params, timings=timings)
        result = RefinementResult(mask=voted.mask, mean_vote=voted.mean_vote,
                                  spread=voted.spread, method='rgr')
    elif method == 'densecrf':
        result = refine_densecrf(image, fg_score, params, bg_score=bg_score, timings=timings)
    elif method == 'rgr+densecrf':
        result = refine_rgr_densecrf(image, fg_score, params, timings=timings)
    else:
        result = refine_threshold(image, fg_score, params)
    if timings is not None:
        timings['total'] = time.perf_counter() - start
    return result
