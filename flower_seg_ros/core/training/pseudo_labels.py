"""Pseudo-labels of ``flower-seg adapt``: the teacher's views and the pixels it is sure of.

Steps 1 and 2 of :mod:`flower_seg_ros.core.training.adaptation` (see its docstring for the
method): :func:`teacher_views` scores a photograph as it is, mirrored, re-exposed and
(optionally) enlarged; :func:`flower_threshold` is the class-balanced flower threshold over
all the photographs; :func:`pseudo_labels` turns one photograph's :class:`TeacherScores` into
flower, background and ``IGNORE`` pixels by the rules of :class:`PseudoLabelParams`.
"""

from dataclasses import dataclass, field

import cv2
from flower_seg_ros.core import defaults
from flower_seg_ros.core.portraits import resize_image
from flower_seg_ros.core.training.loop import IGNORE
from flower_seg_ros.core.validation import check_int
import numpy as np

#: The teacher's views of a photograph (:func:`teacher_views`), and those it takes by default;
#: their home is :mod:`flower_seg_ros.core.defaults` (``flower-seg adapt --views`` reads them
#: there without importing torch).
VIEWS = defaults.ADAPT_VIEWS
DEFAULT_VIEWS = defaults.ADAPT_DEFAULT_VIEWS
#: The ``'finer'`` view scores the photograph this many times finer: the factor multi-scale
#: inference was measured best at (docs/evaluation.md#multi-scale-inference---extra-scales).
FINER_FACTOR = 1.5


@dataclass
class PseudoLabelParams:
    """Which pixels of a photograph become flower, background or ``IGNORE`` (network px)."""

    tau0: float = 0.3                # the operating point: flower candidates pass it
    flower_keep: float = 0.7         # most confident share of the candidates kept as flower
    erode: int = 1                   # px taken off every flower region's outline
    background_below: float = 0.05   # every view below this to be background
    near: float = 0.1                # a pixel the teacher marks at this ...
    margin: int = 8                  # ... keeps background labels this many px away
    pale_value: float = 0.6          # HSV value above this and ...
    pale_saturation: float = 0.3     # ... saturation below this: pale, never background

    def __post_init__(self):
        for name in ('tau0', 'flower_keep', 'background_below', 'near', 'pale_value',
                     'pale_saturation'):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0:
                raise ValueError(f'{name}: must lie in (0, 1], got {value}')
        check_int(self.erode, 'erode', 0)
        check_int(self.margin, 'margin', 0)
        if not self.background_below < self.near <= self.tau0:
            raise ValueError('background_below < near <= tau0 expected, got '
                             f'{self.background_below}, {self.near}, {self.tau0}')


@dataclass
class TeacherScores:
    """Flower probability of one photograph over the teacher's views (float32 H×W each)."""

    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    views: tuple = field(default_factory=tuple)


def _exposure(image):
    """Return the photograph with another exposure: gamma 1.4 and 10 % less light."""
    lut = (255.0 * 0.9 * (np.arange(256) / 255.0) ** 1.4 + 0.5).astype(np.uint8)
    return cv2.LUT(image, lut)


def teacher_views(segmenter, image, views=DEFAULT_VIEWS):
    """Score ``image`` (uint8 RGB at network resolution) under each of ``views``.

    ``segmenter`` is a :class:`FlowerSegmenter` at scale 1; ``'identity'`` scores the image,
    ``'mirror'`` its left-right mirror (the map mirrored back), ``'exposure'`` a darker copy
    (:func:`_exposure`), ``'finer'`` the image enlarged :data:`FINER_FACTOR` times (the map
    averaged back down to the image's size), where blossoms too small at the photographs'
    scale are seen. Returns :class:`TeacherScores`.
    """
    if not views or any(v not in VIEWS for v in views):
        raise ValueError(f'views: expected some of {VIEWS}, got {views!r}')
    maps = []
    for view in views:
        if view == 'mirror':
            maps.append(segmenter.score(np.ascontiguousarray(image[:, ::-1])).fg[:, ::-1])
        elif view == 'exposure':
            maps.append(segmenter.score(_exposure(image)).fg)
        elif view == 'finer':
            # the map is area-averaged back down: a pixel keeps the mean of what it became
            fg = segmenter.score(resize_image(image, FINER_FACTOR)).fg
            maps.append(cv2.resize(np.asarray(fg, np.float32), image.shape[1::-1],
                                   interpolation=cv2.INTER_AREA))
        else:
            maps.append(segmenter.score(image).fg)
    stack = np.stack([np.asarray(m, np.float32) for m in maps])
    return TeacherScores(mean=stack.mean(axis=0), low=stack.min(axis=0),
                         high=stack.max(axis=0), views=tuple(views))


def flower_threshold(scores, params):
    """Class-balanced flower threshold over the photographs' :class:`TeacherScores`.

    The ``1 - flower_keep`` quantile of the mean probabilities that pass ``tau0`` (never below
    ``tau0``): the most confident ``flower_keep`` share of the candidates of *all* the
    photographs become flower, so a photograph full of blossoms gives more labels than one
    with a few, and a teacher that is unsure everywhere gives fewer.
    """
    candidates = [s.mean[s.mean > params.tau0] for s in scores]
    candidates = np.concatenate(candidates) if candidates else np.zeros(0, np.float32)
    if not candidates.size:
        return 1.0
    return max(params.tau0, float(np.quantile(candidates, 1.0 - params.flower_keep)))


def pale_pixels(image, params):
    """Bool map of the bright, colourless pixels of a uint8 RGB image (maybe petals)."""
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    return ((hsv[..., 2] > 255 * params.pale_value)
            & (hsv[..., 1] < 255 * params.pale_saturation))


def pseudo_labels(image, scores, params, threshold):
    """Pseudo-label map (uint8: 1 flower, 0 background, ``IGNORE``) of one photograph.

    ``scores`` are its :class:`TeacherScores`, ``threshold`` the flower threshold of
    :func:`flower_threshold`; see the module docstring for the rules.
    """
    labels = np.full(scores.mean.shape, IGNORE, np.uint8)
    flower = (scores.mean >= threshold) & (scores.low > params.near)
    if params.erode:
        kernel = np.ones((2 * params.erode + 1,) * 2, np.uint8)
        flower = cv2.erode(flower.astype(np.uint8), kernel) > 0
    marked = (scores.high >= params.near).astype(np.uint8)
    if params.margin:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * params.margin + 1,) * 2)
        marked = cv2.dilate(marked, kernel)
    background = (scores.high < params.background_below) & (marked == 0)
    background &= ~pale_pixels(image, params)
    labels[background] = 0
    labels[flower] = 1
    return labels
