"""RGR parameters, results and the constants shared by its parts (see :mod:`.rgr`)."""

from dataclasses import dataclass
import math

from flower_seg_ros.core.validation import check_int, check_open_interval, check_range
import numpy as np

#: Iterations of the 3x3 cross erosion that thins ``R_F`` (reference value).
FG_EROSION_ITERATIONS = 10
#: Pixels within this many 3x3 cross dilations of ``S > tau_b`` are not in ``R_B``.
BG_DILATION_ITERATIONS = 10
#: The skeleton of ``S <= tau_b`` is computed inside this many cross dilations of
#: ``S > tau_b`` (see :func:`rgr_regions`); only its part within
#: ``BG_DILATION_ITERATIONS`` matters, the rest of ``R_B`` is background anyway.
BG_SKELETON_BAND = 3 * BG_DILATION_ITERATIONS

#: ``tau_f = TAU_F_FACTOR * tau0`` when ``RGRParams.tau_f`` is unset (the paper's choice).
TAU_F_FACTOR = 1.25

#: Growth template codes of a packed pixel: may not be grown into / free to grow into.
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
        ``TAU_F_FACTOR * tau0`` = ``1.25 * tau0`` (the paper's choice). A value of 1 or more
        leaves ``R_F`` empty (no score exceeds 1): the sets then seed from the near background
        only.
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
        full-resolution RGR; the shipped pipeline (``PipelineConfig()``) refines at a lower
        one. Below 1, :func:`refine_rgr` resizes the image and the score map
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
        return float(TAU_F_FACTOR * self.tau0 if self.tau_f is None else self.tau_f)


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


def _as_score(fg_score):
    """C-contiguous float32 or float64 view or copy (other float types become float64)."""
    if fg_score.dtype not in (np.float32, np.float64):
        fg_score = fg_score.astype(np.float64)
    return np.ascontiguousarray(fg_score)


def _check_params(params):
    if not isinstance(params, RGRParams):
        raise ValueError(f'params: expected RGRParams, got {type(params).__name__}')
