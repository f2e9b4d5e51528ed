"""The result every refinement method returns (see :func:`~.methods.refine`)."""

from dataclasses import dataclass

import numpy as np


@dataclass
class RefinementResult:
    """Output of :func:`flower_seg_ros.core.refinement.refine`, whatever the method.

    Attributes
    ----------
    mask : (H, W) ndarray of bool
        Refined flower mask.
    mean_vote : (H, W) ndarray of float32
        The per-pixel flower belief the mask thresholds: RGR's mean cluster vote (``rgr``),
        the CRF's marginal ``Q_fg`` (``densecrf``, ``rgr+densecrf``) or the score ``S``
        itself (``none``), all in [0, 1].
    spread : (H, W) ndarray of float32
        Uncertainty: RGR's vote spread (``rgr``, and ``rgr+densecrf``, where it is the
        spread of the votes the CRF started from); zeros for ``densecrf`` and ``none``,
        which have no Monte Carlo sets.
    method : str
        The method that produced it (one of :data:`~.methods.METHODS`).
    """

    mask: np.ndarray
    mean_vote: np.ndarray
    spread: np.ndarray
    method: str = 'rgr'
