"""The segmentation pipeline of the paper's Algorithm 1, free of ROS.

Data flows one way::

    image -> resize by ``scale`` -> portraits -> scorer (CNN) -> fusion (Eq. 1)
          -> resize back to the image size -> softmax (Eq. 2) -> refinement -> counting

With ``extra_scales`` the image is also scored at those multiples of ``scale`` and the raw
scores of every scale are averaged before the softmax (multi-scale inference: each blossom
seen at more than one size; measured in ``docs/evaluation.md``, "Multi-scale inference").

``PipelineConfig()`` holds the shipped defaults (its numbers and names in
:mod:`flower_seg_ros.core.defaults`), the one home of the values the ``segmenter`` node declares
(and ``config/segmenter.yaml`` repeats), ``flower-seg segment`` and the benchmark tools start
from: scale 0.5, ``rgr+densecrf`` refinement (the paper's RGR, then a DenseCRF on
its mean vote, chosen on real photographs: ``docs/evaluation.md#choosing-the-refinement``) with
RGR at half and the CRF at a quarter of the image's resolution (:func:`refinement_work_scales`
of the scale). :meth:`PipelineConfig.paper` is the paper's pipeline, plain RGR at full
resolution, what the Table 4 comparisons of ``flower-seg evaluate`` keep. ``refinement``
selects ``rgr``, ``densecrf``, ``rgr+densecrf`` or ``none`` (see
:func:`flower_seg_ros.core.refinement.refine`).

:class:`FlowerSegmenter` runs it with any scorer that maps uint8 portraits n×r×r×3 to raw
scores n×2×r×r (channel 0 = m_B, channel 1 = m_F), normally
:class:`flower_seg_ros.core.network.TorchPortraitScorer`. Every stage is timed; the
timings (seconds) are returned with the result.
"""

from dataclasses import dataclass, field
import threading
import time

from flower_seg_ros.core.counting import count_flowers, FlowerCount
from flower_seg_ros.core.defaults import (  # noqa: F401 - the shipped defaults, from here too
    CRF_WORK_SCALE_PER_SCALE, DEFAULT_REFINEMENT, DEFAULT_SCALE, DEFAULT_SPLIT_DEPTH,
    refinement_work_scales, RGR_WORK_SCALE_PER_SCALE)
from flower_seg_ros.core.normalization import softmax_scores
from flower_seg_ros.core.portraits import (
    check_overlap, check_portrait_size, check_scale, fuse_portraits, make_layout,
    resize_image, resize_scores, score_portraits, split_portraits)
from flower_seg_ros.core.refinement import (
    check_method, DenseCRFParams, refine, RGRDenseCRFParams, RGRParams, ThresholdParams)
from flower_seg_ros.core.validation import (
    check_int, check_range, check_rgb_image, check_score_map)
import numpy as np


def default_rgr():
    """Return the shipped RGR: the paper's parameters, at the default scale's work scale."""
    return RGRParams(work_scale=refinement_work_scales(DEFAULT_SCALE)[0])


def default_densecrf():
    """Return the shipped DenseCRF: the usual weights, at the default scale's work scale."""
    return DenseCRFParams(work_scale=refinement_work_scales(DEFAULT_SCALE)[1])


@dataclass
class PipelineConfig:
    """Parameters of :class:`FlowerSegmenter`; validated on construction.

    ``scale`` is the linear factor from image pixels to network pixels (0.5 for
    2704×1520 GoPro-like frames, 0.25 for 5184×3456 AppleA-like ones).
    ``extra_scales``: multiples of ``scale`` at which the image is scored too, the raw scores
    (m_B, m_F) of all the scales averaged at image resolution; ``()`` (the default) scores at
    ``scale`` alone. ``(1.5,)`` adds one pass 1.5× finer, 3.25× the network's pixels. The
    refinement works at ``scale``'s resolutions; a bias on m_F shifts the mean as it shifts
    each scale's scores, so an operating point carries over.
    ``split_at_detections``: count a refined region that holds several separate CNN
    detections (``S > tau0`` components) as that many flowers (see
    :func:`~flower_seg_ros.core.counting.count_flowers` ``markers``); ignored when
    ``split_touching`` is set.
    ``split_touching`` / ``split_depth``: split touching flowers at the saddles of their
    distance transform, where a maximum rises ``split_depth`` pixels above the saddle
    (:func:`~flower_seg_ros.core.counting.count_flowers`).
    ``refinement``: one of :data:`~flower_seg_ros.core.refinement.METHODS`, ``'rgr'`` (the
    paper's, with ``rgr``), ``'densecrf'`` (with ``densecrf``), ``'rgr+densecrf'`` (the
    default: RGR with ``rgr``, then the CRF with ``densecrf`` on its mean vote) or ``'none'``
    (``S > rgr.tau0``). ``rgr.tau0`` is also the detection threshold of
    ``split_at_detections`` whatever the refinement.

    The defaults are the shipped ones (the node's, ``flower-seg segment``'s): see the module
    docstring; :meth:`paper` gives the paper's pipeline.
    """

    portrait_size: int = 321
    overlap: float = 0.10
    scale: float = DEFAULT_SCALE
    extra_scales: tuple = ()
    batch_size: int = 8
    rgr: RGRParams = field(default_factory=default_rgr)
    min_flower_area: int = 30
    split_touching: bool = False
    split_depth: float = DEFAULT_SPLIT_DEPTH
    split_at_detections: bool = True
    refinement: str = DEFAULT_REFINEMENT
    densecrf: DenseCRFParams = field(default_factory=default_densecrf)

    @classmethod
    def paper(cls, **changes):
        """Return the paper's pipeline: plain RGR (``refinement='rgr'``) at full resolution.

        The RGR and DenseCRF parameters are their classes' defaults (``work_scale`` 1), what
        the Table 4 comparisons of ``flower-seg evaluate`` and the benchmarks of the paper's
        refinement use; ``changes`` (field=value) override any field.
        """
        fields = {'refinement': 'rgr', 'rgr': RGRParams(), 'densecrf': DenseCRFParams()}
        fields.update(changes)
        return cls(**fields)

    def __post_init__(self):
        check_portrait_size(self.portrait_size, 'portrait_size')
        check_overlap(self.overlap, 'overlap')
        check_scale(self.scale, 'scale')
        if not isinstance(self.extra_scales, (tuple, list)):
            raise ValueError(f'extra_scales: expected a tuple of factors, got '
                             f'{self.extra_scales!r}')
        self.extra_scales = tuple(
            check_range(f, 'extra_scales', 0.0, np.inf, low_open=True)
            for f in self.extra_scales)
        for factor in self.extra_scales:
            if self.scale * factor > 4.0:
                raise ValueError(f'extra_scales: {factor:g} x scale {self.scale:g} = '
                                 f'{self.scale * factor:g}, above the largest scale 4')
        check_int(self.batch_size, 'batch_size', 1)
        if not isinstance(self.rgr, RGRParams):
            raise ValueError(f'rgr: expected an RGRParams, got {type(self.rgr).__name__}')
        check_method(self.refinement, 'refinement')
        if not isinstance(self.densecrf, DenseCRFParams):
            raise ValueError(
                f'densecrf: expected a DenseCRFParams, got {type(self.densecrf).__name__}')
        check_int(self.min_flower_area, 'min_flower_area', 1)
        if not isinstance(self.split_touching, (bool, np.bool_)):
            raise ValueError(f'split_touching: expected a bool, got {self.split_touching!r}')
        check_range(self.split_depth, 'split_depth', 0.0, np.inf, low_open=True)
        if not isinstance(self.split_at_detections, (bool, np.bool_)):
            raise ValueError(
                f'split_at_detections: expected a bool, got {self.split_at_detections!r}')


@dataclass
class ScoreMaps:
    """Fused score maps at image resolution."""

    m_b: np.ndarray  # raw background scores M_B, float32 H×W
    m_f: np.ndarray  # raw foreground scores M_F, float32 H×W
    bg: np.ndarray  # softmax-normalised background probability (Eq. 2)
    fg: np.ndarray  # softmax-normalised flower probability (Eq. 2)
    timings: dict = field(default_factory=dict)  # stage -> seconds for computing these maps

    @property
    def shape(self):
        """Return the (H, W) of the maps."""
        return tuple(self.fg.shape)


@dataclass
class SegmentationResult:
    """Output of :meth:`FlowerSegmenter.segment` / :meth:`FlowerSegmenter.refine`."""

    mask: np.ndarray  # bool H×W, refined flower mask
    count: FlowerCount  # flower instances in ``mask``
    scores: ScoreMaps
    mean_vote: np.ndarray  # float32 H×W, RGR mean cluster vote, CRF Q_fg or S (``none``)
    spread: np.ndarray  # float32 H×W, RGR vote spread (uncertainty); zeros: densecrf, none
    timings: dict  # stage name -> seconds, in pipeline order
    refinement: str = DEFAULT_REFINEMENT  # the refinement method that made ``mask``
    # seconds of the refinement's own stages (RGR: regions, lab, grow, combine, resize; the
    # CRF's as crf_*), part of ``timings['refine']``
    refine_timings: dict = field(default_factory=dict)

    @property
    def total_time(self):
        """Return the sum of the stage timings in seconds."""
        return float(sum(self.timings.values()))


class FlowerSegmenter:
    """Segment and count flowers: portraits -> CNN -> fusion -> softmax -> refine -> count."""

    def __init__(self, scorer, config=None):
        if not callable(scorer):
            raise ValueError(f'scorer: expected a callable, got {type(scorer).__name__}')
        if config is None:
            config = PipelineConfig()
        if not isinstance(config, PipelineConfig):
            raise ValueError(f'config: expected a PipelineConfig, got {type(config).__name__}')
        self.scorer = scorer
        self.config = config
        # Work arrays reused across same-sized frames (portraits, raw scores and, when the
        # maps are resized back, the fused maps): fresh multi-megabyte allocations cost
        # page faults that would otherwise dominate split and fusion. None of them is part
        # of a returned result. The lock makes concurrent score() calls safe.
        self._buffers = {}
        self._lock = threading.Lock()

    def _buffer(self, name, shape, dtype):
        buf = self._buffers.get(name)
        if buf is None or buf.shape != tuple(shape) or buf.dtype != np.dtype(dtype):
            buf = np.empty(shape, dtype=dtype)
            self._buffers[name] = buf
        return buf

    @classmethod
    def from_model_file(cls, path=None, device='cpu', config=None):
        """Build a segmenter around the network weights at ``path`` (default: shipped ones)."""
        from flower_seg_ros.core import network  # lazy: torch is heavy

        if config is None:
            config = PipelineConfig()
        if not isinstance(config, PipelineConfig):
            raise ValueError(f'config: expected a PipelineConfig, got {type(config).__name__}')
        model = network.load_flower_net(path, device=device)
        scorer = network.TorchPortraitScorer(model, device=device, batch_size=config.batch_size)
        return cls(scorer, config)

    def score(self, image):
        """Return the fused and normalised :class:`ScoreMaps` of an RGB uint8 image."""
        check_rgb_image(image, 'image')
        with self._lock:
            return self._score(image)

    def _score(self, image):
        cfg = self.config
        timings = {}
        clock = time.perf_counter()

        def lap(name):
            nonlocal clock
            now = time.perf_counter()
            timings[name] = timings.get(name, 0.0) + now - clock
            clock = now

        scales = (cfg.scale,) + tuple(cfg.scale * f for f in cfg.extra_scales)
        total = None
        for index, scale in enumerate(scales):
            fused = self._score_at(image, scale, f'{index}', lap)
            if total is None:
                total = fused
            else:
                total += fused
        if len(scales) > 1:
            total /= np.float32(len(scales))
            lap('fuse')
        bg, fg = softmax_scores(total[0], total[1])
        lap('softmax')
        return ScoreMaps(m_b=total[0], m_f=total[1], bg=bg, fg=fg, timings=timings)

    def _score_at(self, image, scale, key, lap):
        """Return the fused raw scores 2×H×W of ``image`` scored at ``scale``, a new array."""
        cfg = self.config
        scaled = resize_image(image, scale)
        lap('resize')
        layout = make_layout(scaled.shape, cfg.portrait_size, cfg.overlap)
        r = layout.size
        portraits, _ = split_portraits(
            scaled, r, cfg.overlap,
            out=self._buffer('portraits' + key, (layout.count, r, r, 3), np.uint8))
        lap('split')
        raw = score_portraits(portraits, self.scorer, cfg.batch_size,
                              out=self._buffer('raw' + key, (layout.count, 2, r, r), np.float32))
        lap('network')
        if not np.isfinite(raw).all():
            raise ValueError('scorer: returned NaN or inf scores')
        resized = scaled.shape[:2] != image.shape[:2]
        # The fused maps become the result unless they are resized back: reuse only then.
        fused_out = (self._buffer('fused' + key, (2,) + scaled.shape[:2], np.float32)
                     if resized else None)
        fused = fuse_portraits(raw, layout, out=fused_out)
        lap('fuse')
        fused = resize_scores(fused, image.shape[:2])
        lap('resize_back')
        return fused

    def refine(self, image, scores, rgr=None, refinement=None, densecrf=None):
        """Refine ``scores`` of ``image`` and count the flowers.

        ``refinement`` (a method name), ``rgr`` (:class:`RGRParams`) and ``densecrf``
        (:class:`DenseCRFParams`) override the config's; ``none`` thresholds at
        ``rgr.tau0``. The CRF's unary is the softmax ``[scores.bg, scores.fg]``.
        """
        check_rgb_image(image, 'image')
        if not isinstance(scores, ScoreMaps):
            raise ValueError(f'scores: expected ScoreMaps, got {type(scores).__name__}')
        check_score_map(scores.fg, shape=image.shape, name='scores.fg', unit_interval=True)
        if rgr is None:
            rgr = self.config.rgr
        if not isinstance(rgr, RGRParams):
            raise ValueError(f'rgr: expected an RGRParams, got {type(rgr).__name__}')
        method = check_method(self.config.refinement if refinement is None else refinement,
                              'refinement')
        if densecrf is None:
            densecrf = self.config.densecrf
        if not isinstance(densecrf, DenseCRFParams):
            raise ValueError(
                f'densecrf: expected a DenseCRFParams, got {type(densecrf).__name__}')
        params = {'rgr': rgr, 'densecrf': densecrf,
                  'rgr+densecrf': RGRDenseCRFParams(rgr=rgr, densecrf=densecrf),
                  'none': ThresholdParams(tau0=rgr.tau0)}[method]
        timings = dict(scores.timings)
        refine_timings = {}
        start = time.perf_counter()
        refined = refine(image, scores.fg, method, params, bg_score=scores.bg,
                         timings=refine_timings)
        mid = time.perf_counter()
        split_touching = self.config.split_touching
        markers = (scores.fg > rgr.tau0
                   if self.config.split_at_detections and not split_touching else None)
        count = count_flowers(refined.mask, min_area=self.config.min_flower_area,
                              split_touching=split_touching,
                              split_depth=self.config.split_depth, markers=markers)
        timings['refine'] = mid - start
        timings['count'] = time.perf_counter() - mid
        return SegmentationResult(mask=refined.mask, count=count, scores=scores,
                                  mean_vote=refined.mean_vote, spread=refined.spread,
                                  timings=timings, refinement=method,
                                  refine_timings=refine_timings)

    def segment(self, image):
        """Run the whole pipeline on an RGB uint8 image."""
        return self.refine(image, self.score(image))
