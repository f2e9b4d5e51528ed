"""Refinement of the foreground score map (Step 3): RGR, a dense CRF, both, or none.

:func:`refine` dispatches to the method chosen by name (:data:`METHODS`), each with its own
frozen parameter object:

- ``rgr`` (:func:`refine`'s default, the paper's Monte Carlo region growing): :mod:`.rgr`,
  :class:`RGRParams`;
- ``densecrf`` (a fully connected CRF, beyond the paper): :mod:`.densecrf`,
  :class:`DenseCRFParams`;
- ``rgr+densecrf`` (the CRF with RGR's mean vote as the unary; the shipped pipeline's, see
  :class:`~flower_seg_ros.core.pipeline.PipelineConfig`): :class:`RGRDenseCRFParams`;
- ``none`` (plain ``S > tau0``): :class:`ThresholdParams`.

Every name of the former single module ``refinement`` (``refine_rgr``, ``RGRParams``,
``RGRResult``, ``rgr_regions``, ``thin``, ``warm_up``, ...) is still importable from here;
the RGR internals live in :mod:`flower_seg_ros.core.refinement.rgr`.
"""

from flower_seg_ros.core.refinement.densecrf import (  # noqa: F401
    crf_marginal, DenseCRFParams, PYDENSECRF_REQUIREMENT, refine_densecrf)
from flower_seg_ros.core.refinement.methods import (  # noqa: F401
    check_method, METHODS, PARAMS_TYPES, refine, refine_rgr_densecrf, refine_threshold,
    RGRDenseCRFParams, ThresholdParams)
from flower_seg_ros.core.refinement.result import RefinementResult  # noqa: F401
from flower_seg_ros.core.refinement.rgr import (  # noqa: F401
    BG_DILATION_ITERATIONS, BG_SKELETON_BAND, FG_EROSION_ITERATIONS, refine_rgr, rgr_regions,
    RGRParams, RGRRegions, RGRResult, TAU_F_FACTOR, thin, warm_up)
