"""Evaluation metrics: pixel-level segmentation scores (the paper's Table 4) and count errors.

Per-dataset segmentation figures are computed from the TP/FP/FN pixel counts summed over all
images (a micro average, as a single big image would be scored), not as the mean of the
per-image figures; :class:`SegmentationAccumulator` reports both and says which is which.

Zero denominators (for example an image without flowers where nothing was predicted) are
resolved as: the ratio is 1.0 if the image has no errors at all (FP = FN = 0), else 0.0.

Count errors: per image ``|predicted - true|``; MAE is their mean; MAPE is the mean of
``|predicted - true| / true`` in percent over the images whose true count is positive.
Images with a true count of 0 have no defined percentage error: they are left out of the
MAPE and their number is reported (``mape_excluded``); if every true count is 0 the MAPE is
NaN. They still count in the MAE.
"""

from dataclasses import dataclass, field
import math

from flower_seg_ros.core.validation import check_binary_mask
import numpy as np

DATASET_METHOD = 'summed TP/FP/FN over all images (micro average)'


@dataclass(frozen=True)
class Confusion:
    """Pixel counts of a binary segmentation against its ground truth."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0

    def __post_init__(self):
        for name in ('tp', 'fp', 'fn', 'tn'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f'{name}: expected a non-negative integer, got {value!r}')
            object.__setattr__(self, name, int(value))

    def __add__(self, other):
        if not isinstance(other, Confusion):
            return NotImplemented
        return Confusion(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn,
                         self.tn + other.tn)

    def __radd__(self, other):
        # Lets sum() start from 0.
        if other == 0:
            return self
        return NotImplemented

    @property
    def total(self):
        """Return the number of pixels counted."""
        return self.tp + self.fp + self.fn + self.tn


def confusion(pred, truth):
    """Return the :class:`Confusion` of the bool mask ``pred`` against ``truth`` (same shape)."""
    pred = check_binary_mask(pred, name='pred')
    truth = check_binary_mask(truth, shape=pred.shape, name='truth')
    tp = int(np.count_nonzero(pred & truth))
    n_pred = int(np.count_nonzero(pred))
    n_true = int(np.count_nonzero(truth))
    fp = n_pred - tp
    fn = n_true - tp
    return Confusion(tp, fp, fn, pred.size - tp - fp - fn)


def _ratio(num, den, perfect):
    if den > 0:
        return num / den
    return 1.0 if perfect else 0.0


def f1_score(tp, fp, fn):
    """Return ``F1 = 2TP / (2TP + FP + FN)`` of pixel counts (numbers or arrays of them).

    Where all three are 0 (nothing to find, nothing found) F1 is 1.0, as in
    :func:`segmentation_scores`. Arrays give an array of F1s, numbers a float.
    """
    tp, fp, fn = (np.asarray(value, np.float64) for value in (tp, fp, fn))
    den = 2 * tp + fp + fn
    f1 = np.where(den > 0, 2 * tp / np.maximum(den, 1), 1.0)
    return float(f1) if f1.ndim == 0 else f1


def segmentation_scores(conf):
    """Return ``dict(iou=, f1=, recall=, precision=)`` as fractions in [0, 1].

    ``iou = TP / (TP + FP + FN)``, ``f1 = 2TP / (2TP + FP + FN)``, ``recall = TP / (TP + FN)``,
    ``precision = TP / (TP + FP)``. A zero denominator gives 1.0 when FP = FN = 0 and 0.0
    otherwise.
    """
    if not isinstance(conf, Confusion):
        raise ValueError(f'conf: expected a Confusion, got {type(conf).__name__}')
    perfect = conf.fp == 0 and conf.fn == 0
    return {
        'iou': _ratio(conf.tp, conf.tp + conf.fp + conf.fn, perfect),
        'f1': f1_score(conf.tp, conf.fp, conf.fn),
        'recall': _ratio(conf.tp, conf.tp + conf.fn, perfect),
        'precision': _ratio(conf.tp, conf.tp + conf.fp, perfect),
    }


@dataclass
class SegmentationAccumulator:
    """Collects per-image confusions; the dataset figures come from the summed TP/FP/FN."""

    names: list = field(default_factory=list)
    confusions: list = field(default_factory=list)

    def add(self, pred, truth, name=None):
        """Score one image, remember it, and return its :class:`Confusion`."""
        conf = confusion(pred, truth)
        self.add_confusion(conf, name)
        return conf

    def add_confusion(self, conf, name=None):
        """Remember an already computed :class:`Confusion`."""
        if not isinstance(conf, Confusion):
            raise ValueError(f'conf: expected a Confusion, got {type(conf).__name__}')
        self.names.append(str(name) if name is not None else f'image_{len(self.names)}')
        self.confusions.append(conf)

    def __len__(self):
        return len(self.confusions)

    @property
    def total(self):
        """Return the summed :class:`Confusion` over all images."""
        return sum(self.confusions, Confusion())

    def per_image(self):
        """Return a list of ``dict(name=, tp=, fp=, fn=, tn=, iou=, f1=, recall=, precision=)``."""
        rows = []
        for name, conf in zip(self.names, self.confusions):
            row = {'name': name, 'tp': conf.tp, 'fp': conf.fp, 'fn': conf.fn, 'tn': conf.tn}
            row.update(segmentation_scores(conf))
            rows.append(row)
        return rows

    def dataset_scores(self):
        """Return the dataset scores from the summed TP/FP/FN (see :data:`DATASET_METHOD`)."""
        if not self.confusions:
            raise ValueError('accumulator: no images were added')
        return segmentation_scores(self.total)

    def mean_image_scores(self):
        """Return the unweighted mean of the per-image scores (macro average, for reference)."""
        if not self.confusions:
            raise ValueError('accumulator: no images were added')
        rows = [segmentation_scores(c) for c in self.confusions]
        return {key: float(np.mean([row[key] for row in rows])) for key in rows[0]}

    def summary(self):
        """Return a dict with the per-image rows, dataset scores and how they were computed."""
        total = self.total
        return {
            'images': len(self),
            'per_image': self.per_image(),
            'dataset': self.dataset_scores(),
            'dataset_method': DATASET_METHOD,
            'dataset_counts': {'tp': total.tp, 'fp': total.fp, 'fn': total.fn, 'tn': total.tn},
            'mean_of_images': self.mean_image_scores(),
        }

    def format_report(self):
        """Return a human-readable table; the dataset line states it uses summed counts."""
        keys = ('iou', 'f1', 'recall', 'precision')

        def line(name, scores):
            return f'{name[:32]:<32} ' + ' '.join(f'{100 * scores[k]:6.1f}%' for k in keys)

        lines = [f'{"image":<32} {"IoU":>7} {"F1":>7} {"recall":>7} {"precis.":>7}']
        lines.extend(line(row['name'], row) for row in self.per_image())
        lines.append(line('dataset', self.dataset_scores()))
        lines.append(f'dataset figures: {DATASET_METHOD}, {len(self)} images')
        return '\n'.join(lines)


@dataclass(frozen=True)
class CountErrors:
    """Counting errors over a set of images (see the module docstring for MAPE)."""

    abs_errors: tuple  # per image |predicted - true|
    mae: float
    mape: float  # percent, over images with true count > 0; NaN if there are none
    mape_images: int  # images that entered the MAPE
    mape_excluded: int  # images left out of the MAPE because their true count is 0


def _check_counts(values, name):
    if isinstance(values, (str, bytes)):
        raise ValueError(f'{name}: expected a sequence of counts, got {values!r}')
    try:
        items = list(values)
    except TypeError:
        raise ValueError(f'{name}: expected a sequence of counts, got {values!r}') from None
    out = []
    for v in items:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f'{name}: counts must be non-negative integers, got {v!r}')
        out.append(int(v))
    return out


def count_errors(predicted, true):
    """Return :class:`CountErrors` for per-image predicted and true flower counts."""
    predicted = _check_counts(predicted, 'predicted')
    true = _check_counts(true, 'true')
    if len(predicted) != len(true):
        raise ValueError(f'predicted: {len(predicted)} counts for {len(true)} true counts')
    if not true:
        raise ValueError('true: no counts given')
    abs_errors = tuple(abs(p - t) for p, t in zip(predicted, true))
    mae = sum(abs_errors) / len(abs_errors)
    pct = [100.0 * e / t for e, t in zip(abs_errors, true) if t > 0]
    mape = sum(pct) / len(pct) if pct else math.nan
    return CountErrors(abs_errors, mae, mape, len(pct), len(true) - len(pct))
