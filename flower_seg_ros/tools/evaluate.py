"""``flower-seg evaluate``: the paper's Table 4 on synthetic (or real) sets, τ0 sweep, overlays.

Synthetic mode (default) renders the validation sets AppleA (30 images), AppleB (18), Peach (24)
and Pear (18) with :func:`render_scene` from fixed seeds (distinct from the training seeds) at
native resolution, or reduced by ``--resolution-scale`` for speed. ``--data ROOT`` evaluates a
real dataset found by :func:`find_dataset` (the USDA release as laid out, or images/ + masks/).

For each set three methods are scored side by side in the Table 4 layout (IoU, F1, recall,
precision; dataset figures from summed TP/FP/FN over the set's images):

* HSV-based: :func:`segment_hsv` with thresholds grid-searched for F1 on synthetic AppleA
  *training* scenes (separate seeds), as the paper tuned all methods on AppleA train;
* CNN (fg > τ0): the normalised network score thresholded at τ0;
* CNN + RGR: the full pipeline;
* with ``--refinements``, one row per refinement instead (``rgr`` CNN + RGR, ``densecrf``
  CNN + DenseCRF, ``rgr+densecrf`` CNN + RGR + DenseCRF; ``none`` is the thresholded row),
  the CRF's weights from the ``--crf-*`` options.

plus the count error (MAE, MAPE) of each method against the connected components of the
ground truth. The network scores of an image are computed once and reused for every method and
every τ0 of the sweep (only thresholding and the refinements re-run; the DenseCRF mask does
not depend on τ0, its threshold is ``DenseCRFParams.threshold``). ``--crf-sweep`` adds F1 over
a grid of the CRF's bilateral colour width and weight. ``--real-photos`` adds recall on the
sparsely labelled real blossoms (VIA polygons); precision and IoU are never reported there;
``--real-negatives`` the false positives on flowerless real photographs.

Outputs in OUT: ``report.md``, ``summary.csv``, ``per_image.csv``, ``tau0_sweep.csv``,
``results.json``, ``tau0_sweep.png``, overlays (TP blue, FN red, FP magenta) and, with
``--crf-sweep``, ``crf_sweep.csv``.
"""

import csv
import dataclasses
import datetime
import hashlib
import json
import math
import os
from pathlib import Path
import platform
import shlex
import sys
import time

from flower_seg_ros.tools.evaluate_real import (
    DEFAULT_REAL_NEGATIVES, DEFAULT_REAL_PHOTOS, evaluate_negatives, evaluate_real_photos,
    method_keys, METHOD_NAMES, refinement_keys, REFINEMENT_LABELS, REFINEMENTS)
from flower_seg_ros.tools.segment import CRF_OPTIONS

HELP = ('Evaluate on the synthetic AppleA/AppleB/Peach/Pear validation sets (or --data ROOT): '
        'Table 4, count error, τ0 sweep plot, overlays, real-photo recall.')

SET_SIZES = {'AppleA': 30, 'AppleB': 18, 'Peach': 24, 'Pear': 18}
# Image-to-network scale at native resolution: AppleA 5184×3456 photographs at 0.25, the
# 2704×1520 GoPro sets at 0.5 (the paper's 321 vs 155 px portraits).
NETWORK_SCALE = {'AppleA': 0.25, 'AppleB': 0.5, 'Peach': 0.5, 'Pear': 0.5}
# Seeds: validation scene i of species k uses VAL_SEED_BASE + 1000 k + i; the HSV tuning scenes
# (synthetic AppleA train) use HSV_TRAIN_SEED_BASE + i. Both lie far from the training seeds.
VAL_SEED_BASE = 9_100_000
HSV_TRAIN_SEED_BASE = 9_200_000
DEFAULT_SWEEP = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)
# The --crf-sweep grid: DenseCRF bilateral colour width (srgb) × bilateral weight (compat).
DEFAULT_CRF_SWEEP_SRGB = (5.0, 13.0, 30.0)
DEFAULT_CRF_SWEEP_COMPAT = (5.0, 10.0)
# Refinements whose mask does not depend on τ0 (the CRF thresholds its own marginal).
TAU0_INDEPENDENT = ('densecrf',)

# Table 4 of the paper (%, IoU / F1 / recall / precision), real photographs.
PAPER_TABLE4 = {
    'AppleA': {'HSV-based': (28.0, 43.7, 56.5, 35.7), 'Sppx+Clarifai': (51.3, 67.8, 73.2, 63.1),
               'DeepLab+RGR': (71.4, 83.3, 87.7, 79.4)},
    'AppleB': {'HSV-based': (49.3, 66.0, 58.9, 75.1), 'Sppx+Clarifai': (50.6, 67.2, 68.4, 66.1),
               'DeepLab+RGR': (63.0, 77.3, 91.2, 67.1)},
    'Peach': {'HSV-based': (0.1, 1.4, 1.4, 1.6), 'Sppx+Clarifai': (49.1, 67.2, 71.3, 61.2),
              'DeepLab+RGR': (59.0, 74.2, 64.8, 86.8)},
    'Pear': {'HSV-based': (39.7, 56.8, 65.6, 50.1), 'Sppx+Clarifai': (40.5, 57.6, 49.6, 68.7),
             'DeepLab+RGR': (75.4, 86.0, 79.2, 94.1)},
}
SCORE_KEYS = ('iou', 'f1', 'recall', 'precision')


def add_arguments(parser):
    parser.add_argument('-o', '--output', default='flower_seg_evaluation', metavar='OUT',
                        help='output folder for the report, CSV/JSON, plot and overlays')
    parser.add_argument('--model', default=None, metavar='PATH',
                        help='network weights (default: the weights shipped in the package)')
    parser.add_argument('--data', default=None, metavar='ROOT',
                        help='evaluate a real dataset (USDA release layout or images/+masks/) '
                             'instead of the synthetic sets')
    parser.add_argument('--split', default='val', choices=('train', 'val', 'all'),
                        help='split of --data to evaluate (default val)')
    parser.add_argument('--species', nargs='+', default=None, choices=tuple(SET_SIZES),
                        help='sets to evaluate (default: all four)')
    parser.add_argument('--images', type=int, default=None, metavar='N',
                        help='use only the first N images of each set (default: 30/18/24/18)')
    parser.add_argument('--resolution-scale', type=float, default=1.0, metavar='F',
                        help='render synthetic scenes at F times native resolution (the '
                             'network scale is divided by F so the network sees the same '
                             'pixels); stated in the report (default 1.0)')
    parser.add_argument('--scale', type=float, default=None,
                        help='image-to-network scale for every set, overriding the default '
                             '(AppleA 0.25, the 2704×1520 sets 0.5, divided by the resolution '
                             'scale; a plain images/+masks/ --data set 0.5)')
    parser.add_argument('--portrait-size', type=int, default=None,
                        help='portrait side in network pixels (default 321)')
    parser.add_argument('--tau0', type=float, default=0.3, help='τ0 of the main table (0.3)')
    parser.add_argument('--sweep', type=float, nargs='*', default=list(DEFAULT_SWEEP),
                        metavar='TAU0', help='τ0 values of the sweep (default 0.1 ... 0.7); '
                        'give none to skip the sweep')
    parser.add_argument('--sweep-images', type=int, default=None, metavar='N',
                        help='run the sweep on the first N images of each set (default all)')
    parser.add_argument('--sets', type=int, default=None,
                        help='RGR Monte Carlo sets (default 10)')
    parser.add_argument('--refinements', nargs='+', default=['rgr'], choices=REFINEMENTS,
                        metavar='NAME',
                        help='refinements to compare, one row each: rgr (CNN + RGR, the '
                             'default), densecrf (CNN + DenseCRF), rgr+densecrf (CNN + RGR + '
                             'DenseCRF); none is the CNN (fg > τ0) row reported anyway')
    for suffix, (_, kind, text) in CRF_OPTIONS.items():
        parser.add_argument(f'--crf-{suffix}', type=kind, default=None,
                            help=f'DenseCRF {text}')
    parser.add_argument('--crf-sweep', action='store_true',
                        help='also sweep the DenseCRF bilateral colour width × weight on the '
                             'first --sweep-images images of each set (crf_sweep.csv)')
    parser.add_argument('--crf-sweep-srgb', type=float, nargs='+',
                        default=list(DEFAULT_CRF_SWEEP_SRGB), metavar='SRGB',
                        help='bilateral colour widths of --crf-sweep (default 5 13 30)')
    parser.add_argument('--crf-sweep-compat', type=float, nargs='+',
                        default=list(DEFAULT_CRF_SWEEP_COMPAT), metavar='COMPAT',
                        help='bilateral weights of --crf-sweep (default 5 10)')
    parser.add_argument('--min-area', type=int, default=None,
                        help='smallest counted flower in native-resolution pixels (default '
                             "the pipeline's 30; scaled by F² with --resolution-scale)")
    parser.add_argument('--split-touching', action='store_true',
                        help='split touching flowers when counting (predictions and truth)')
    parser.add_argument('--hsv-train-images', type=int, default=12, metavar='N',
                        help='synthetic AppleA training scenes for the HSV grid search (12)')
    parser.add_argument('--overlays', type=int, default=2, metavar='N',
                        help='overlay strips per set (HSV | CNN | the first refinement, '
                             'CNN+RGR by default), default 2')
    parser.add_argument('--real-photos', nargs='?', const=str(DEFAULT_REAL_PHOTOS),
                        default=None, metavar='DIR',
                        help='also report recall on the labelled real blossoms in DIR '
                             '(VIA via_train.json / via_val.json; default DIR '
                             '../shared/data/real_photos/fruitcount next to the repository)')
    parser.add_argument('--real-scale', type=float, default=0.5,
                        help='network scale for the real photos (default 0.5: their labelled '
                             'blossoms are ~55 px across, AppleA flowers ~117 px at 0.25)')
    parser.add_argument('--real-negatives', nargs='?', const=str(DEFAULT_REAL_NEGATIVES),
                        default=None, metavar='DIR',
                        help='also report false positives on flowerless real photographs in '
                             'DIR, one sub-folder per source (default DIR '
                             '../shared/data/real_negatives/val next to the repository)')
    parser.add_argument('--negatives-scale', type=float, default=0.5,
                        help='network scale for the flowerless photographs (default 0.5, as '
                             '`flower-seg segment` uses for photographs under 4000 px)')
    parser.add_argument('--real-overlays', type=int, default=3, metavar='N',
                        help='real-photo overlays to write (default 3)')
    parser.add_argument('--cache-dir', default=str(default_cache_dir()), metavar='DIR',
                        help='cache of rendered scenes and network scores (default %(default)s)')
    parser.add_argument('--no-cache', action='store_true', help='do not read or write a cache')
    parser.add_argument('--device', default='cpu', help="torch device ('cpu', 'cuda')")
    parser.add_argument('--batch-size', type=int, default=None, help='portraits per batch')
    parser.add_argument('--no-progress', action='store_true', help='no progress bars')


# --------------------------------------------------------------------------------------------
# Evaluation sets

@dataclasses.dataclass
class EvalItem:
    """One image of an evaluation set; ``load()`` returns (RGB image, bool truth mask)."""

    name: str
    load: object
    seed: int | None = None
    key: str | None = None      # identifies the image for the on-disk cache (None: no cache)


@dataclasses.dataclass
class EvalSet:
    name: str
    items: list
    network_scale: float        # pipeline scale for these images (as loaded)
    hsv_scale: float            # images are resized by this before the HSV baseline
    min_area: int               # counting min area in loaded-image pixels


class EvalCache:
    """On-disk cache of rendered scenes and network scores, so a re-run skips that work.

    Scenes are keyed by species, seed, shape and a hash of the synthetic-scene source code;
    scores by the image key, the weights file's sha256 and the scoring parameters. Scores are
    stored as the exact float32 raw maps (m_B, m_F) and normalised again with the pipeline's
    softmax, so cached and fresh runs give identical results. ``root`` None disables it.
    """

    def __init__(self, root):
        self.root = None if root is None else Path(root)
        self.hits = 0
        self.misses = 0

    def _path(self, kind, key):
        digest = hashlib.sha256(key.encode()).hexdigest()[:24]
        return self.root / kind / f'{digest}.npz'

    def scene(self, key, render):
        """Return (image, mask) for ``key``, calling ``render()`` on a miss."""
        import numpy as np

        if self.root is None:
            return render()
        path = self._path('scenes', key)
        if path.is_file():
            try:
                with np.load(path) as data:
                    self.hits += 1
                    return data['image'], data['mask']
            except (OSError, ValueError, KeyError):
                pass                                       # unreadable entry: render again
        self.misses += 1
        image, mask = render()
        self._write(path, image=image, mask=np.asarray(mask, bool))
        return image, mask

    def scores(self, key, compute):
        """Return ScoreMaps for ``key``, calling ``compute()`` on a miss."""
        import numpy as np

        from flower_seg_ros.core.normalization import softmax_scores
        from flower_seg_ros.core.pipeline import ScoreMaps

        if self.root is None or key is None:
            return compute()
        path = self._path('scores', key)
        if path.is_file():
            try:
                with np.load(path) as data:
                    m_b, m_f = data['m_b'], data['m_f']
                bg, fg = softmax_scores(m_b, m_f)
                self.hits += 1
                return ScoreMaps(m_b=m_b, m_f=m_f, bg=bg, fg=fg, timings={'cached': 0.0})
            except (OSError, ValueError, KeyError):
                pass
        self.misses += 1
        scores = compute()
        self._write(path, m_b=np.asarray(scores.m_b, np.float32),
                    m_f=np.asarray(scores.m_f, np.float32))
        return scores

    def _write(self, path, **arrays):
        import numpy as np

        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.stem + f'.{os.getpid()}.tmp.npz')
        np.savez(tmp, **arrays)
        os.replace(tmp, path)


def source_hash(package_dir):
    """Return a short sha256 over the ``*.py`` files of a folder (to key cached scenes)."""
    digest = hashlib.sha256()
    for path in sorted(Path(package_dir).glob('*.py')):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def default_cache_dir():
    """Return ``$XDG_CACHE_HOME/flower_seg_ros/evaluate`` (``~/.cache`` by default)."""
    base = os.environ.get('XDG_CACHE_HOME') or Path.home() / '.cache'
    return Path(base) / 'flower_seg_ros' / 'evaluate'


def hsv_factor(species, resolution_scale):
    """Resize factor applied to a loaded image before the HSV baseline.

    The baseline works at the network resolution of each set (AppleA 0.25 of native, the
    2704×1520 sets 0.5), where flowers have about the same size in pixels, and never enlarges.
    """
    return min(1.0, NETWORK_SCALE.get(species, 0.5) / resolution_scale)


def hsv_train_scale(resolution_scale):
    """Native-relative resolution of the AppleA training scenes used to tune the baseline."""
    return min(NETWORK_SCALE['AppleA'], resolution_scale)


def synthetic_sets(species, images=None, resolution_scale=1.0, min_area=30, scale=None,
                   cache=None):
    """Return the synthetic validation sets (deterministic seeds) as :class:`EvalSet` list.

    ``scale`` overrides the network scale of every set (default: ``NETWORK_SCALE`` divided by
    ``resolution_scale``, so the network sees the pixels it would see at native resolution).
    """
    from flower_seg_ros.core import synthetic
    from flower_seg_ros.core.synthetic import NATIVE_SHAPE, render_scene, SPECIES

    cache = cache or EvalCache(None)
    code = source_hash(Path(synthetic.__file__).parent)
    sets = []
    for name in species:
        count = SET_SIZES[name] if images is None else min(images, SET_SIZES[name])
        native = NATIVE_SHAPE[name]
        shape = (max(16, round(native[0] * resolution_scale)),
                 max(16, round(native[1] * resolution_scale)))
        items = []
        for i in range(count):
            seed = VAL_SEED_BASE + 1000 * SPECIES.index(name) + i

            key = f'scene/{code}/{name}/{seed}/{shape[0]}x{shape[1]}'

            def render(name=name, seed=seed, shape=shape):
                scene = render_scene(name, seed, shape=shape)
                return scene.image, scene.flower_mask

            def load(key=key, render=render):
                return cache.scene(key, render)
            items.append(EvalItem(f'{name}_{i:02d}', load, seed, key))
        net_scale = NETWORK_SCALE[name] / resolution_scale if scale is None else scale
        sets.append(EvalSet(name, items, net_scale, hsv_factor(name, resolution_scale),
                            max(1, round(min_area * resolution_scale ** 2))))
    return sets


def _file_key(sample):
    parts = []
    for path in (sample.image_path, sample.mask_path):
        stat = Path(path).stat()
        parts.append(f'{Path(path).resolve()}:{stat.st_size}:{stat.st_mtime_ns}')
    return 'file/' + '|'.join(parts)


def data_sets(root, split, species=None, images=None, scale=None, min_area=30):
    """Return evaluation sets from a dataset folder (USDA layout per species, or one plain set)."""
    from flower_seg_ros.core.datasets import find_dataset, load_sample

    samples = find_dataset(root, species=species, split=None if split == 'all' else split)
    groups = {}
    for sample in samples:
        if sample.mask_path is None:
            raise ValueError(f'data: {sample.image_path} has no mask; evaluation needs masks')
        groups.setdefault(sample.species or Path(root).name, []).append(sample)
    sets = []
    for name, group in groups.items():
        if images is not None:
            group = group[:images]
        items = [EvalItem(s.name, (lambda s=s: load_sample(s)), None, _file_key(s))
                 for s in group]
        if scale is not None:
            net_scale = scale
        else:
            net_scale = NETWORK_SCALE.get(name, 0.5)
        sets.append(EvalSet(name, items, net_scale, min(1.0, net_scale), min_area))
    return sets


# --------------------------------------------------------------------------------------------
# HSV baseline tuning

def tune_hsv(count, render_scale=NETWORK_SCALE['AppleA'], progress=True, cache=None,
             samples=None):
    """Grid-search HSV thresholds for F1 on AppleA training images.

    Without ``samples``: ``count`` synthetic AppleA training scenes (seeds
    ``HSV_TRAIN_SEED_BASE + i``) rendered at ``render_scale`` of 5184×3456 (default 0.25, the
    network scale, which is the resolution at which the baseline is then applied to every set,
    so its size filter means the same everywhere). With ``samples`` (real AppleA training
    :class:`Sample` s): the first ``count`` of them, resized by 0.25. Returns
    (thresholds, f1, seconds).
    """
    import cv2
    from tqdm import tqdm

    from flower_seg_ros.core import synthetic
    from flower_seg_ros.core.datasets import load_sample
    from flower_seg_ros.core.hsv_baseline import grid_search_hsv
    from flower_seg_ros.core.synthetic import NATIVE_SHAPE, render_scene

    cache = cache or EvalCache(None)
    native = NATIVE_SHAPE['AppleA']
    shape = (max(16, round(native[0] * render_scale)), max(16, round(native[1] * render_scale)))
    code = source_hash(Path(synthetic.__file__).parent)
    start = time.perf_counter()
    images, masks = [], []
    n = count if samples is None else min(count, len(samples))
    for i in tqdm(range(n), desc='HSV tuning images', disable=not progress, file=sys.stderr):
        if samples is None:
            seed = HSV_TRAIN_SEED_BASE + i

            def render(seed=seed):
                scene = render_scene('AppleA', seed, shape=shape)
                return scene.image, scene.flower_mask
            image, mask = cache.scene(f'scene/{code}/AppleA/{seed}/{shape[0]}x{shape[1]}',
                                      render)
        else:
            image, mask = load_sample(samples[i])
            factor = NETWORK_SCALE['AppleA']
            size = (max(1, round(image.shape[1] * factor)), max(1, round(image.shape[0] * factor)))
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
            mask = cv2.resize(mask.astype('uint8'), size, interpolation=cv2.INTER_NEAREST) > 0
        images.append(image)
        masks.append(mask)
    thresholds, f1 = grid_search_hsv(images, masks)
    return thresholds, float(f1), time.perf_counter() - start


def apply_hsv(image, thresholds, scale):
    """Run the HSV baseline on ``image`` resized by ``scale``; return a mask at full size."""
    import cv2

    from flower_seg_ros.core.hsv_baseline import segment_hsv

    h, w = image.shape[:2]
    if abs(scale - 1.0) > 1e-9:
        small = cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))),
                           interpolation=cv2.INTER_AREA)
    else:
        small = image
    mask = segment_hsv(small, thresholds)
    if mask.shape != (h, w):
        mask = cv2.resize(mask.astype('uint8'), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    return mask


# --------------------------------------------------------------------------------------------
# Main evaluation loop

class _Timer:
    def __init__(self):
        self.totals = {}

    def add(self, name, seconds):
        self.totals[name] = self.totals.get(name, 0.0) + seconds


def _scores(conf):
    from flower_seg_ros.core.metrics import segmentation_scores

    return {k: float(v) for k, v in segmentation_scores(conf).items() if k in SCORE_KEYS}


def _conf_dict(conf):
    return {'tp': int(conf.tp), 'fp': int(conf.fp), 'fn': int(conf.fn), 'tn': int(conf.tn)}


def _count_summary(predicted, true):
    """Count errors of one method on one set; MAPE in percent (None where undefined)."""
    from flower_seg_ros.core.metrics import count_errors

    errors = count_errors(predicted, true)
    return {'mae': float(errors.mae),
            'mape_percent': None if math.isnan(errors.mape) else float(errors.mape),
            'mape_images': errors.mape_images, 'mape_excluded': errors.mape_excluded,
            'predicted_total': int(sum(predicted)), 'true_total': int(sum(true))}


def evaluate_sets(sets, segmenter_for, hsv_thresholds, tau0, sweep, sweep_images, rgr_base,
                  split_touching, overlay_count, out_dir, timer, progress=True, cache=None,
                  score_key='', refinements=('rgr',), crf_sweep=()):
    """Score every image of every set with every method (and the τ0 and CRF sweeps).

    The methods are the HSV baseline, the thresholded CNN and one per name of
    ``refinements`` (``none`` is the thresholded CNN itself), each refinement with the
    segmenter's :class:`DenseCRFParams`. The τ0 sweep re-runs the refinements that depend
    on τ0; a DenseCRF row (:data:`TAU0_INDEPENDENT`) is computed once and holds the same
    figures at every τ0. ``crf_sweep`` lists ``(bilateral_srgb, bilateral_compat)`` pairs,
    run on the sweep images with each CRF refinement (``densecrf`` when none is chosen).

    Returns (results per set, per-image rows).
    """
    import numpy as np
    from tqdm import tqdm

    from flower_seg_ros.core.counting import count_flowers
    from flower_seg_ros.core.metrics import Confusion, confusion

    cache = cache or EvalCache(None)
    refinements = refinement_keys(refinements)
    methods = method_keys(refinements)
    sweep_methods = ('cnn', *refinements)
    crf_refinements = tuple(r for r in refinements if 'densecrf' in r) or ('densecrf',)
    crf_sweep = tuple(crf_sweep or ())
    results, rows = {}, []
    taus = sorted(set(sweep) | {tau0})
    for eval_set in sets:
        segmenter = segmenter_for(eval_set.network_scale, eval_set.min_area)
        crf_base = segmenter.config.densecrf
        totals = {m: Confusion(0, 0, 0, 0) for m in methods}
        sweep_totals = {(m, t): Confusion(0, 0, 0, 0) for m in sweep_methods for t in taus}
        crf_totals = {(r, point): Confusion(0, 0, 0, 0) for r in crf_refinements
                      for point in crf_sweep}
        counts = {m: [] for m in methods}
        true_counts = []
        n_sweep = len(eval_set.items)
        if sweep_images is not None:
            n_sweep = min(sweep_images, n_sweep)
        overlays = []
        bar = tqdm(eval_set.items, desc=f'evaluate {eval_set.name}', unit='image',
                   disable=not progress, file=sys.stderr)
        for index, item in enumerate(bar):
            start = time.perf_counter()
            image, truth = item.load()
            timer.add('load/render', time.perf_counter() - start)
            truth = np.asarray(truth, bool)
            start = time.perf_counter()
            key = None if item.key is None else (
                f'{item.key}/{score_key}/scale={segmenter.config.scale}/'
                f'r={segmenter.config.portrait_size}/s={segmenter.config.overlap}')
            scores = cache.scores(key, lambda: segmenter.score(image))
            timer.add('network scores (incl. resize, fuse, softmax)',
                      time.perf_counter() - start)
            start = time.perf_counter()
            hsv_mask = apply_hsv(image, hsv_thresholds, eval_set.hsv_scale)
            timer.add('HSV baseline', time.perf_counter() - start)
            masks = {'hsv': hsv_mask}
            method_counts = {}
            in_sweep = index < n_sweep
            item_taus = taus if in_sweep else [tau0]
            for tau in item_taus:
                start = time.perf_counter()
                cnn_mask = scores.fg > tau
                timer.add('threshold', time.perf_counter() - start)
                if tau == tau0:
                    masks['cnn'] = cnn_mask
                if tau in sweep and in_sweep:
                    sweep_totals[('cnn', tau)] += confusion(cnn_mask, truth)
                rgr = dataclasses.replace(rgr_base, tau0=tau, tau_f=None)
                for name in refinements:
                    if tau != tau0 and name in TAU0_INDEPENDENT:
                        continue                      # the same mask at every τ0: see below
                    start = time.perf_counter()
                    refined = segmenter.refine(image, scores, rgr=rgr, refinement=name)
                    timer.add(f'{REFINEMENT_LABELS[name]} + counting',
                              time.perf_counter() - start)
                    if tau in sweep and in_sweep:
                        sweep_totals[(name, tau)] += confusion(refined.mask, truth)
                    if tau == tau0:
                        masks[name] = np.asarray(refined.mask, bool)
                        method_counts[name] = refined.count.count
            for name in refinements:
                if name in TAU0_INDEPENDENT and in_sweep:
                    conf = confusion(masks[name], truth)
                    for tau in set(sweep) - {tau0}:     # τ0 itself: added with the main run
                        sweep_totals[(name, tau)] += conf
            if in_sweep and crf_sweep:
                start = time.perf_counter()
                rgr = dataclasses.replace(rgr_base, tau0=tau0, tau_f=None)
                for name in crf_refinements:
                    for srgb, compat in crf_sweep:
                        params = dataclasses.replace(crf_base, bilateral_srgb=srgb,
                                                     bilateral_compat=compat)
                        if params == crf_base and name in masks:
                            mask = masks[name]        # the main table's own run
                        else:
                            mask = segmenter.refine(image, scores, rgr=rgr, refinement=name,
                                                    densecrf=params).mask
                        crf_totals[(name, (srgb, compat))] += confusion(mask, truth)
                timer.add('CRF sweep', time.perf_counter() - start)
            start = time.perf_counter()
            true_count = count_flowers(truth, min_area=eval_set.min_area,
                                       split_touching=split_touching).count
            for method in ('hsv', 'cnn'):
                method_counts[method] = count_flowers(masks[method], min_area=eval_set.min_area,
                                                      split_touching=split_touching).count
            timer.add('counting', time.perf_counter() - start)
            true_counts.append(true_count)
            for method in methods:
                conf = confusion(masks[method], truth)
                totals[method] += conf
                counts[method].append(method_counts[method])
                row = {'set': eval_set.name, 'image': item.name,
                       'seed': '' if item.seed is None else item.seed,
                       'method': METHOD_NAMES[method], **_conf_dict(conf)}
                row.update({k: f'{v:.4f}' for k, v in _scores(conf).items()})
                row.update({'true_count': true_count, 'predicted_count': method_counts[method],
                            'height': image.shape[0], 'width': image.shape[1]})
                rows.append(row)
            if len(overlays) < overlay_count:
                start = time.perf_counter()
                overlays.append(_write_overlay(out_dir, eval_set.name, item.name, image, truth,
                                               masks, tau0, refinements[:1]))
                timer.add('overlays', time.perf_counter() - start)
        bar.close()
        results[eval_set.name] = {
            'images': len(eval_set.items), 'sweep_images': n_sweep,
            'network_scale': eval_set.network_scale, 'min_area': eval_set.min_area,
            'methods': {METHOD_NAMES[m]: {**_scores(totals[m]), **_conf_dict(totals[m]),
                                          'counts': _count_summary(counts[m], true_counts)}
                        for m in methods},
            'sweep': {METHOD_NAMES[m]: {f'{t:g}': _scores(sweep_totals[(m, t)]) for t in sweep}
                      for m in sweep_methods},
            'true_counts': true_counts, 'overlays': overlays}
        if any(m in TAU0_INDEPENDENT for m in refinements):
            results[eval_set.name]['sweep_tau0_independent'] = [
                METHOD_NAMES[m] for m in refinements if m in TAU0_INDEPENDENT]
        if crf_sweep:
            results[eval_set.name]['crf_sweep'] = {
                METHOD_NAMES[name]: [
                    {'bilateral_srgb': srgb, 'bilateral_compat': compat,
                     **_scores(crf_totals[(name, (srgb, compat))]),
                     **_conf_dict(crf_totals[(name, (srgb, compat))])}
                    for srgb, compat in crf_sweep]
                for name in crf_refinements}
    return results, rows


def _write_overlay(out_dir, set_name, item_name, image, truth, masks, tau0, refinements=('rgr',)):
    """Write the strip HSV-based | CNN fg > τ0 | the first of ``refinements`` (if any)."""
    import numpy as np

    from flower_seg_ros.tools.overlays import add_caption, downscale, error_overlay
    from flower_seg_ros.tools.overlays import TP_COLOUR, TP_COLOUR_ON_BLUE, write_small_png

    # Cyan true positives on AppleB's blue background panel, as in the paper's Fig. 7.
    tp_colour = TP_COLOUR_ON_BLUE if set_name == 'AppleB' else TP_COLOUR
    captions = [('hsv', 'HSV-based'), ('cnn', f'CNN fg>{tau0:g}')]
    captions += [(name, METHOD_NAMES[name]) for name in refinements[:1]]
    panels = []
    for method, caption in captions:
        panel = downscale(error_overlay(image, masks[method], truth, tp_colour=tp_colour), 600)
        panels.append(add_caption(panel, f'{item_name}: {caption}'))
    gap = np.full((panels[0].shape[0], 6, 3), 255, np.uint8)
    parts = [panels[0]]
    for panel in panels[1:]:
        parts += [gap, panel]
    strip = np.concatenate(parts, axis=1)
    path = Path(out_dir) / f'overlay_{item_name}.png'
    write_small_png(path, strip, max_side=strip.shape[1])
    return path.name


# --------------------------------------------------------------------------------------------
# Outputs

def plot_sweep(results, path, tau0):
    """Write the Fig. 10-style plot: F1 vs τ0 per dataset (CNN+RGR solid, fg > τ0 dashed).

    Other refinements get their own marker; a τ0-independent one (DenseCRF) a dotted line.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    colours = {'AppleA': 'tab:red', 'AppleB': 'tab:blue', 'Peach': 'tab:purple',
               'Pear': 'tab:green'}
    for name, res in results.items():
        colour = colours.get(name)
        independent = res.get('sweep_tau0_independent', [])
        # The refinements first, then the thresholded CNN (the legend order of the paper).
        order = sorted(res['sweep'], key=lambda method: method == METHOD_NAMES['cnn'])
        for method in order:
            curve = res['sweep'][method]
            taus = sorted(curve, key=float)
            if not taus:
                continue
            short = next((label for key, label in REFINEMENT_LABELS.items()
                          if METHOD_NAMES[key] == method), 'fg>τ0')
            style = {'CNN + RGR': '-o', METHOD_NAMES['cnn']: '--',
                     METHOD_NAMES['rgr+densecrf']: '-^'}.get(method, ':s')
            ax.plot([float(t) for t in taus], [100 * curve[t]['f1'] for t in taus], style,
                    color=colour, label=f'{name} {short}' + (
                        ' (τ0-indep.)' if method in independent else ''),
                    markersize=4, alpha=0.6 if method == METHOD_NAMES['cnn'] else 1.0)
    ax.axvline(tau0, color='grey', linewidth=0.8, linestyle=':')
    ax.set_xlabel('τ0')
    ax.set_ylabel('F1 (%)')
    ax.set_title('Segmentation F1 vs τ0 (synthetic validation sets)')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _pct(value):
    return '–' if value is None or (isinstance(value, float) and math.isnan(value)) \
        else f'{100 * value:.1f}%'


def _percent(value):
    return '–' if value is None else f'{value:.1f}%'


def write_outputs(out_dir, info, results, rows, real, real_rows, tau0, sweep, negatives=None,
                  negative_rows=None):
    """Write report.md, summary.csv, per_image.csv, tau0_sweep.csv and results.json.

    When measured, also real_photos.csv, real_negatives.csv and crf_sweep.csv.
    """
    out_dir = Path(out_dir)
    with open(out_dir / 'per_image.csv', 'w', newline='') as stream:
        fields = ['set', 'image', 'seed', 'method', 'tp', 'fp', 'fn', 'tn', *SCORE_KEYS,
                  'true_count', 'predicted_count', 'height', 'width']
        writer = csv.DictWriter(stream, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    with open(out_dir / 'summary.csv', 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(['set', 'method', 'images', *SCORE_KEYS, 'tp', 'fp', 'fn',
                         'count_mae', 'count_mape_percent', 'true_flowers',
                         'predicted_flowers'])
        for name, res in results.items():
            for method, m in res['methods'].items():
                c = m['counts']
                writer.writerow([name, method, res['images'],
                                 *(f'{m[k]:.4f}' for k in SCORE_KEYS), m['tp'], m['fp'],
                                 m['fn'], f'{c["mae"]:.3f}',
                                 '' if c['mape_percent'] is None else f'{c["mape_percent"]:.2f}',
                                 c['true_total'], c['predicted_total']])
    with open(out_dir / 'tau0_sweep.csv', 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(['set', 'method', 'tau0', 'images', *SCORE_KEYS])
        for name, res in results.items():
            for method, curve in res['sweep'].items():
                for tau, s in sorted(curve.items(), key=lambda kv: float(kv[0])):
                    writer.writerow([name, method, tau, res['sweep_images'],
                                     *(f'{s[k]:.4f}' for k in SCORE_KEYS)])
    if any(res.get('crf_sweep') for res in results.values()):
        with open(out_dir / 'crf_sweep.csv', 'w', newline='') as stream:
            writer = csv.writer(stream)
            writer.writerow(['set', 'method', 'bilateral_srgb', 'bilateral_compat', 'images',
                             *SCORE_KEYS, 'tp', 'fp', 'fn'])
            for name, res in results.items():
                for method, points in res.get('crf_sweep', {}).items():
                    for point in points:
                        writer.writerow([name, method, f'{point["bilateral_srgb"]:g}',
                                         f'{point["bilateral_compat"]:g}', res['sweep_images'],
                                         *(f'{point[k]:.4f}' for k in SCORE_KEYS),
                                         point['tp'], point['fp'], point['fn']])
    if real is not None:
        with open(out_dir / 'real_photos.csv', 'w', newline='') as stream:
            writer = csv.DictWriter(stream, fieldnames=list(real_rows[0]))
            writer.writeheader()
            writer.writerows(real_rows)
    if negatives is not None and negative_rows:
        with open(out_dir / 'real_negatives.csv', 'w', newline='') as stream:
            writer = csv.DictWriter(stream, fieldnames=list(negative_rows[0]))
            writer.writeheader()
            writer.writerows(negative_rows)
    payload = {'info': info, 'sets': results, 'real_photos': real, 'real_negatives': negatives}
    (out_dir / 'results.json').write_text(json.dumps(payload, indent=1, default=str) + '\n')
    (out_dir / 'report.md').write_text(render_report(info, results, real, tau0, sweep,
                                                     negatives))


def render_negatives_table(negatives):
    """Return the plain-text false-positive table of the flowerless photographs."""
    width = max([16] + [len(m) for methods in negatives['sources'].values() for m in methods])
    lines = [f'{"source":14s} {"method":{width}s} {"images":>6s} {"marked":>8s} '
             f'{"flowers/img":>11s}']
    for source, methods in negatives['sources'].items():
        for method, s in methods.items():
            lines.append(f'{source:14s} {method:{width}s} {s["images"]:6d} '
                         f'{100 * s["marked_fraction"]:7.2f}% '
                         f'{s["false_flowers_per_image"]:11.2f}')
    return '\n'.join(lines)


def render_report(info, results, real, tau0, sweep, negatives=None):
    """Return the Markdown report."""
    lines = [f'# Flower segmentation evaluation ({info["mode"]})', '']
    lines += [f'- Command: `{info["command"]}`',
              f'- Date (UTC): {info["date"]}; machine: {info["machine"]}; torch threads: '
              f'{info["torch_threads"]}; device: {info["device"]}',
              f'- Model: `{info["model"]}` (sha256 {info["model_sha256"][:16]}…)']
    if info.get('model_training'):
        lines.append(f'- Model training info: {info["model_training"]}')
    lines += [f'- Data: {info["data_description"]}',
              f'- τ0 = {tau0:g} (τB = {info["tau_b"]:g}, τF = 1.25·τ0), RGR Monte Carlo sets: '
              f'{info["n_sets"]}, RGR seed {info["rgr_seed"]}',
              f'- HSV-based baseline: {info["hsv_description"]}']
    refinements = info.get('refinements', ['rgr'])
    if refinements != ['rgr']:
        lines.append('- Refinements compared (`--refinements`): ' + ', '.join(
            METHOD_NAMES[r] for r in refinements) + ('' if refinements else 'none') +
            ' (plus the CNN (fg > τ0) row, which is `none`)')
    uses_crf = bool(info.get('crf_sweep')) or any('densecrf' in r for r in refinements)
    if info.get('densecrf') and uses_crf:
        crf = info['densecrf']
        lines.append(
            f'- DenseCRF: Gaussian sxy {crf["gaussian_sxy"]:g} / compat '
            f'{crf["gaussian_compat"]:g}, bilateral sxy {crf["bilateral_sxy"]:g} / srgb '
            f'{crf["bilateral_srgb"]:g} / compat {crf["bilateral_compat"]:g}, '
            f'{crf["iterations"]} iterations, work scale {crf["work_scale"]:g}; mask '
            f'Q_fg > {crf["threshold"]:g} (`DenseCRFParams.threshold`, not τ0' + (
                '; CNN + RGR + DenseCRF starts from the RGR vote at τ0'
                if 'rgr+densecrf' in refinements else '') + ')')
    lines += ['- **Dataset figures are computed from TP/FP/FN summed over all pixels of all '
              'images of a set** (not means of per-image scores); per-image scores are in '
              '`per_image.csv`.', '']
    lines += ["## Segmentation (the paper's Table 4 layout)", '',
              '| Dataset | Method | IoU | F1 | Recall | Precision |',
              '|---|---|---:|---:|---:|---:|']
    for name, res in results.items():
        first = True
        for method, m in res['methods'].items():
            label = f'*{name}* ({res["images"]})' if first else ''
            first = False
            lines.append(f'| {label} | {method} | ' + ' | '.join(
                _pct(m[k]) for k in SCORE_KEYS) + ' |')
        paper = PAPER_TABLE4.get(name)
        where = ' (real photos)' if info['mode'] == 'synthetic' else ''
        if paper:
            for pname in ('HSV-based', 'DeepLab+RGR'):
                lines.append(f'| | paper {pname}{where} | ' + ' | '.join(
                    f'{v:.1f}%' for v in paper[pname]) + ' |')
    lines.append('')
    if any(name in PAPER_TABLE4 for name in results) and refinements:
        several = len(refinements) > 1
        if several:
            lines += ['### Targets (issue 3)', '',
                      '| Dataset | Method | F1 | paper DeepLab+RGR F1 | ≥ paper | > HSV F1 | '
                      '≥ fg>τ0 F1 |', '|---|---|---:|---:|:-:|:-:|:-:|']
        else:
            label = REFINEMENT_LABELS[refinements[0]]
            lines += ['### Targets (issue 3)', '',
                      f'| Dataset | CNN+{label.replace(" + ", "+")} F1 | paper DeepLab+RGR F1 '
                      f'| ≥ paper | > HSV F1 | {label} ≥ fg>τ0 F1 |',
                      '|---|---:|---:|:-:|:-:|:-:|']
        for name, res in results.items():
            m = res['methods']
            paper_f1 = PAPER_TABLE4.get(name, {}).get('DeepLab+RGR', (None, None))[1]
            for refinement in refinements:
                f1 = m[METHOD_NAMES[refinement]]['f1']
                ok_paper = '–' if paper_f1 is None else (
                    'yes' if 100 * f1 >= paper_f1 else 'no')
                ok_hsv = 'yes' if f1 > m['HSV-based']['f1'] else 'no'
                ok_thr = 'yes' if f1 >= m[METHOD_NAMES['cnn']]['f1'] else 'no'
                method = f' {METHOD_NAMES[refinement]} |' if several else ''
                lines.append(f'| {name} |{method} {_pct(f1)} | '
                             f'{"–" if paper_f1 is None else f"{paper_f1:.1f}%"} | {ok_paper} | '
                             f'{ok_hsv} (HSV {_pct(m["HSV-based"]["f1"])}) | {ok_thr} '
                             f'(fg>τ0 {_pct(m[METHOD_NAMES["cnn"]]["f1"])}) |')
        lines.append('')
    lines += ['## Counting (connected components, min area in pixels as stated)', '',
              'True count = connected components of the ground-truth mask with the same '
              'minimum area (touching flowers merge in the truth as in the prediction' +
              (', split by the distance-transform option' if info['split_touching'] else '') +
              '). MAPE is over images with at least one true flower.', '',
              '| Dataset | true flowers | Method | predicted | MAE (per image) | MAPE |',
              '|---|---:|---|---:|---:|---:|']
    for name, res in results.items():
        first = True
        for method, m in res['methods'].items():
            c = m['counts']
            lines.append(f'| {name if first else ""} | {c["true_total"] if first else ""} | '
                         f'{method} | {c["predicted_total"]} | {c["mae"]:.2f} | '
                         f'{_percent(c["mape_percent"])} |')
            first = False
    lines.append('')
    if sweep:
        any_res = next(iter(results.values()))
        sweep_text = ', '.join(f'{t:g}' for t in sorted(sweep))
        subset_text = ', '.join(f'{r["sweep_images"]} {n}' for n, r in results.items())
        refined_names = [METHOD_NAMES[r] for r in refinements]
        independent = any_res.get('sweep_tau0_independent', [])
        rerun = ', '.join(['thresholding'] + [
            REFINEMENT_LABELS[r] for r in refinements if METHOD_NAMES[r] not in independent])
        rerun = ' and '.join(rerun.rsplit(', ', 1))
        lines += ['## τ0 sweep (Fig. 10)', '',
                  f'F1 of {", ".join(refined_names) or "no refinement"} (and of plain '
                  f'thresholding fg > τ0) for τ0 in '
                  f'{sweep_text}, on the first {subset_text} '
                  f'images (network scores computed once per image, only {rerun} '
                  f're-run; τF = 1.25·τ0 throughout).']
        if independent:
            lines[-1] += (f' {", ".join(independent)} does not depend on τ0: its mask is '
                          'Q_fg > `DenseCRFParams.threshold`, so its row repeats one value '
                          '(marked τ0-independent).')
        columns = sorted(any_res['sweep'][METHOD_NAMES['cnn']], key=float)
        lines += ['', '![τ0 sweep](tau0_sweep.png)', '',
                  '| Dataset | Method | ' + ' | '.join(f'τ0={t}' for t in columns) + ' |',
                  '|---|---|' + '---:|' * len(columns)]
        for name, res in results.items():
            for method, curve in res['sweep'].items():
                shown = method + (' (τ0-independent)'
                                  if method in res.get('sweep_tau0_independent', []) else '')
                lines.append(f'| {name} | {shown} | ' + ' | '.join(
                    _pct(curve[t]['f1']) for t in sorted(curve, key=float)) + ' |')
        lines.append('')
    if any(res.get('crf_sweep') for res in results.values()):
        crf = info.get('densecrf') or {}
        subset_text = ', '.join(f'{r["sweep_images"]} {n}' for n, r in results.items())
        lines += ['## DenseCRF bilateral kernel sweep', '',
                  'F1 (from summed TP/FP/FN, as above) for each bilateral colour width srgb × '
                  f'bilateral weight compat, on the first {subset_text} images; the other CRF '
                  f'weights as in the main table (bilateral sxy {crf.get("bilateral_sxy", 0):g}, '
                  f'Gaussian sxy {crf.get("gaussian_sxy", 0):g} / compat '
                  f'{crf.get("gaussian_compat", 0):g}, {crf.get("iterations", 0)} iterations), '
                  f'τ0 = {tau0:g} for RGR where it is part of the method. All figures in '
                  '`crf_sweep.csv`.', '']
        for name, res in results.items():
            for method, points in res.get('crf_sweep', {}).items():
                compats = sorted({p['bilateral_compat'] for p in points})
                srgbs = sorted({p['bilateral_srgb'] for p in points})
                f1 = {(p['bilateral_srgb'], p['bilateral_compat']): p['f1'] for p in points}
                lines += [f'{name}, {method} (F1):', '',
                          '| srgb | ' + ' | '.join(f'compat={c:g}' for c in compats) + ' |',
                          '|---:|' + '---:|' * len(compats)]
                for srgb in srgbs:
                    lines.append(f'| {srgb:g} | ' + ' | '.join(
                        _pct(f1.get((srgb, c))) for c in compats) + ' |')
                lines.append('')
    strip_text = ' | '.join(['HSV-based', 'CNN fg > τ0'] +
                            [METHOD_NAMES[r] for r in refinements[:1]])
    lines += ['## Overlays', '', f'Each strip: {strip_text}. Colours as '
              "in the paper's figures: **blue = true positive (cyan on AppleB, whose background "
              "panel is blue, as in the paper's Fig. 7), red = false negative, magenta = false "
              'positive** (downscaled).', '']
    for name, res in results.items():
        for overlay in res['overlays']:
            lines += [f'![{name} {overlay}]({overlay})', '']
    if real is not None:
        lines += ['## Real photographs (recall on labelled blossoms only)', '',
                  f'{len(real["images"])} photographs from `{real["folder"]}` '
                  f'({", ".join(real["via_files"])}, class "Blossom"), network scale '
                  f'{real["scale"]:g}. The labels are sparse (many visible blossoms carry no '
                  'polygon), so **precision, IoU and counts cannot be measured and are not '
                  'reported**. A blossom counts as detected when at least '
                  f'{100 * real["min_cover"]:.0f} % of its polygon is predicted. The predicted '
                  'flower fraction of the image is shown so that a method marking everything '
                  'cannot hide behind its recall.', '',
                  '| Method | pixel recall in polygons | blossoms detected | predicted flower '
                  'fraction of image |', '|---|---:|---:|---:|']
        for method, s in real['summary'].items():
            lines.append(f'| {method} | {_pct(s["pixel_recall"])} | {s["detected"]}/'
                         f'{s["labelled"]} ({_pct(s["detected_fraction"])}) | '
                         f'{_pct(s["mean_predicted_flower_fraction"])} |')
        lines.append('')
        if real.get('held_out'):
            lines += [f'Held out from training (`{real["held_out_via"]}`: '
                      f'{", ".join(real["held_out"])}; the training recipe cuts real blossoms '
                      'out of the other annotation files only):', '',
                      '| Method | pixel recall in polygons | blossoms detected | predicted flower '
                      'fraction of image |', '|---|---:|---:|---:|']
            for method, s in real['summary_held_out'].items():
                lines.append(f'| {method} | {_pct(s["pixel_recall"])} | {s["detected"]}/'
                             f'{s["labelled"]} ({_pct(s["detected_fraction"])}) | '
                             f'{_pct(s["mean_predicted_flower_fraction"])} |')
            lines.append('')
        for overlay in real['overlays']:
            lines += [f'![{overlay}]({overlay})', '']
    if negatives is not None:
        lines += ['## Flowerless real photographs (false positives)', '',
                  f'Every image in `{negatives["folder"]}` holds no flower, so every marked pixel '
                  'and every counted flower is false. Network scale '
                  f'{negatives["scale"]:g}; flowers counted as in the pipeline (components of at '
                  f'least {negatives["min_flower_area"]} px).', '',
                  '| Source | Method | images | marked pixels | false flowers per image |',
                  '|---|---|---:|---:|---:|']
        for source, methods in negatives['sources'].items():
            for method, s in methods.items():
                lines.append(f'| {source} | {method} | {s["images"]} | '
                             f'{100 * s["marked_fraction"]:.2f} % | '
                             f'{s["false_flowers_per_image"]:.2f} |')
        lines.append('')
        if negatives['skipped']:
            lines += [f'Skipped {len(negatives["skipped"])} unreadable files: ' + '; '.join(
                f'`{e["path"]}` ({e["reason"]})' for e in negatives['skipped']), '']
        for overlay in negatives['overlays']:
            lines += [f'![{overlay}]({overlay})', '']
    lines += ['## Time', '', f'Total wall time {info["seconds_total"]:.0f} s '
              f'({info["seconds_total"] / 60:.1f} min). Per stage (s):', '',
              '| Stage | seconds |', '|---|---:|']
    for stage, seconds in info['timings'].items():
        lines.append(f'| {stage} | {seconds:.1f} |')
    lines.append('')
    if info.get('notes'):
        lines += ['## Notes', ''] + [f'- {note}' for note in info['notes']] + ['']
    return '\n'.join(lines)


def _sha256(path):
    digest = hashlib.sha256()
    with open(path, 'rb') as stream:
        for chunk in iter(lambda: stream.read(1 << 20), b''):
            digest.update(chunk)
    return digest.hexdigest()


def _model_training_info(path):
    import torch

    try:
        payload = torch.load(str(path), map_location='cpu', weights_only=True)
    except Exception:                                  # described by the loader's own error
        return None
    training = payload.get('training') if isinstance(payload, dict) else None
    if not training:
        return None
    text = json.dumps(training, default=str)
    return text if len(text) <= 400 else text[:400] + '…'


def crf_params(args):
    """Return the DenseCRFParams of the ``--crf-*`` options (unset: the class's defaults).

    Raises ValueError naming the option (``--crf-work-scale: ...``) for an out-of-range value.
    """
    from flower_seg_ros.core.refinement import DenseCRFParams

    changes = {}
    for suffix, (field, _, _) in CRF_OPTIONS.items():
        value = getattr(args, 'crf_' + suffix.replace('-', '_'), None)
        if value is not None:
            changes[field] = value
    try:
        return DenseCRFParams(**changes)
    except ValueError as error:
        name, _, reason = str(error).partition(':')
        option = next((f'--crf-{suffix}' for suffix, (field, _, _) in CRF_OPTIONS.items()
                       if field == name), name)
        raise ValueError(f'{option}:{reason}') from None


def crf_sweep_grid(args, base):
    """Return the ``(bilateral_srgb, bilateral_compat)`` pairs of ``--crf-sweep`` (or ``()``).

    Every pair must make a valid DenseCRFParams with ``base``; else ValueError naming the
    option (``--crf-sweep-srgb`` or ``--crf-sweep-compat``).
    """
    if not args.crf_sweep:
        return ()
    grid = []
    for srgb in args.crf_sweep_srgb:
        for compat in args.crf_sweep_compat:
            try:
                dataclasses.replace(base, bilateral_srgb=srgb, bilateral_compat=compat)
            except ValueError as error:
                name, _, reason = str(error).partition(':')
                option = {'bilateral_srgb': '--crf-sweep-srgb',
                          'bilateral_compat': '--crf-sweep-compat'}.get(name, name)
                raise ValueError(f'{option}:{reason}') from None
            if (srgb, compat) not in grid:
                grid.append((srgb, compat))
    return tuple(grid)


def _check_pydensecrf():
    """Raise ValueError with the pip requirement when ``pydensecrf`` cannot be imported."""
    from flower_seg_ros.core.refinement import PYDENSECRF_REQUIREMENT

    try:
        import pydensecrf.densecrf  # noqa: F401
    except ImportError as error:
        raise ValueError(f'refinements: DenseCRF needs the pip package '
                         f'{PYDENSECRF_REQUIREMENT} (pip install {PYDENSECRF_REQUIREMENT}): '
                         f'{error}') from None


def run(args):
    import torch

    from flower_seg_ros.core.datasets import find_dataset
    from flower_seg_ros.core.network import default_model_path, load_flower_net
    from flower_seg_ros.core.network import TorchPortraitScorer
    from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
    from flower_seg_ros.core.refinement import RGRParams
    from flower_seg_ros.core.validation import check_open_interval, check_range

    total_start = time.perf_counter()
    progress = not args.no_progress
    try:
        check_range(args.resolution_scale, 'resolution_scale', 0.0, 1.0, low_open=True)
        check_open_interval(args.tau0, 'tau0')
        for tau in args.sweep:
            check_open_interval(tau, 'sweep')
        if args.images is not None and args.images < 1:
            raise ValueError(f'images: must be at least 1, got {args.images}')
        if args.hsv_train_images < 1:
            raise ValueError(f'hsv_train_images: must be at least 1, got '
                             f'{args.hsv_train_images}')
        rgr_changes = {} if args.sets is None else {'n_sets': args.sets}
        rgr_base = dataclasses.replace(RGRParams(), tau0=args.tau0, **rgr_changes)
        refinements = list(refinement_keys(args.refinements))
        densecrf = crf_params(args)
        crf_grid = crf_sweep_grid(args, densecrf)
        if crf_grid or any('densecrf' in r for r in refinements):
            _check_pydensecrf()
        base_config = PipelineConfig(densecrf=densecrf)
        if args.batch_size is not None:
            base_config = dataclasses.replace(base_config, batch_size=args.batch_size)
        if args.portrait_size is not None:
            base_config = dataclasses.replace(base_config, portrait_size=args.portrait_size)
        for value, name in ((args.scale, 'scale'), (args.real_scale, 'real_scale'),
                            (args.negatives_scale, 'negatives_scale')):
            if value is not None:
                check_range(value, name, 0.0, 4.0, low_open=True)
        min_area = base_config.min_flower_area if args.min_area is None else args.min_area
    except ValueError as error:
        print(f'flower-seg evaluate: {error}', file=sys.stderr)
        return 2
    species = args.species or list(SET_SIZES)
    model_path = Path(args.model) if args.model else default_model_path()
    try:
        model = load_flower_net(model_path, device=args.device)
    except ValueError as error:
        print(f'flower-seg evaluate: {error}', file=sys.stderr)
        return 2
    scorer = TorchPortraitScorer(model, device=args.device, batch_size=base_config.batch_size)
    segmenters = {}

    def segmenter_for(scale, set_min_area):
        key = (scale, set_min_area)
        if key not in segmenters:
            config = dataclasses.replace(base_config, scale=scale, rgr=rgr_base,
                                         min_flower_area=set_min_area,
                                         split_touching=args.split_touching)
            segmenters[key] = FlowerSegmenter(scorer, config)
        return segmenters[key]

    out_dir = Path(args.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    cache = EvalCache(None if args.no_cache else args.cache_dir)
    model_sha = _sha256(model_path)
    timer = _Timer()
    notes = []
    try:
        if args.data is None:
            mode = 'synthetic'
            sets = synthetic_sets(species, args.images, args.resolution_scale, min_area,
                                  args.scale, cache)
            shapes = []
            from flower_seg_ros.core.synthetic import NATIVE_SHAPE
            for s in sets:
                h, w = NATIVE_SHAPE[s.name]
                shapes.append(f'{s.name} {len(s.items)} images at '
                              f'{round(w * args.resolution_scale)}×'
                              f'{round(h * args.resolution_scale)}')
            data_description = (
                f'synthetic validation scenes rendered by render_scene (seeds '
                f'{VAL_SEED_BASE} + 1000·species index + i, disjoint from the training '
                f'seeds): ' + '; '.join(shapes) +
                f'; resolution scale {args.resolution_scale:g} of native; network scale ' +
                ', '.join(f'{s.name} {s.network_scale:g}' for s in sets))
        else:
            mode = 'real dataset'
            sets = data_sets(args.data, args.split, args.species if args.species else None,
                             args.images, args.scale, min_area)
            data_description = f'{args.data} (split {args.split}): ' + '; '.join(
                f'{s.name} {len(s.items)} images, network scale {s.network_scale:g}'
                for s in sets)
    except ValueError as error:
        print(f'flower-seg evaluate: {error}', file=sys.stderr)
        return 2
    if args.resolution_scale != 1.0 and args.data is None:
        seen = ('the network sees the same pixels as at native resolution (its scale is '
                'divided by the same factor)' if args.scale is None else
                f'the network scale was set to {args.scale:g} (--scale)')
        notes.append(f'Scenes were rendered at {args.resolution_scale:g}× native resolution '
                     f'for speed; {seen}; RGR, the HSV baseline and the metrics work on the '
                     'reduced images.')
    elif args.scale is not None:
        notes.append(f'Network scale set to {args.scale:g} for every set (--scale).')
    if 'none' in args.refinements:
        notes.append('`--refinements none` (plain fg > τ0) is the CNN (fg > τ0) row, reported '
                     'in every table anyway; it has no row of its own.')
    train_samples = None
    if args.data is not None:
        try:
            train_samples = find_dataset(args.data, species='AppleA', split='train')
        except ValueError:
            train_samples = None            # no real AppleA training split: synthetic scenes
    train_scale = hsv_train_scale(args.resolution_scale if args.data is None else 1.0)
    if train_samples is None:
        hsv_source = (f'{args.hsv_train_images} synthetic AppleA training scenes (seeds '
                      f'{HSV_TRAIN_SEED_BASE}+i, rendered at {train_scale:g} of 5184×3456)')
    else:
        hsv_source = (f'the first {min(args.hsv_train_images, len(train_samples))} real AppleA '
                      f'training images of {args.data} (resized by 0.25)')
    print(f'flower-seg evaluate: HSV grid search on {hsv_source}', file=sys.stderr)
    try:
        thresholds, hsv_f1, hsv_seconds = tune_hsv(args.hsv_train_images, train_scale,
                                                   progress, cache, train_samples)
    except ValueError as error:
        print(f'flower-seg evaluate: {error}', file=sys.stderr)
        return 2
    timer.add('HSV grid search (incl. rendering)', hsv_seconds)
    hsv_description = (
        f'thresholds {thresholds} grid-searched for F1 on {hsv_source}; training F1 '
        f'{100 * hsv_f1:.1f}%; applied to every image resized to '
        f'the same relative resolution (' + ', '.join(
            f'{s.name} ×{s.hsv_scale:g}' for s in sets) + '; mask upsampled back), so the '
        'size filter means about the same on every set')
    results, rows = evaluate_sets(sets, segmenter_for, thresholds, args.tau0, args.sweep,
                                  args.sweep_images, rgr_base, args.split_touching,
                                  args.overlays, out_dir, timer, progress, cache,
                                  f'model={model_sha}', refinements, crf_grid)
    if args.sweep:
        plot_sweep(results, out_dir / 'tau0_sweep.png', args.tau0)
    real, real_rows = None, None
    if args.real_photos is not None:
        try:
            real, real_rows = evaluate_real_photos(
                args.real_photos, segmenter_for(args.real_scale, min_area),
                lambda image: apply_hsv(image, thresholds, min(1.0, args.real_scale)),
                args.tau0, args.real_overlays, out_dir, timer, progress,
                refinements=refinements)
        except ValueError as error:
            print(f'flower-seg evaluate: {error}', file=sys.stderr)
            return 2
    negatives, negative_rows = None, None
    if args.real_negatives is not None:
        try:
            negatives, negative_rows = evaluate_negatives(
                args.real_negatives, segmenter_for(args.negatives_scale, min_area),
                lambda image: apply_hsv(image, thresholds, min(1.0, args.negatives_scale)),
                args.tau0, out_dir, timer, progress, refinements=refinements)
        except ValueError as error:
            print(f'flower-seg evaluate: {error}', file=sys.stderr)
            return 2
        for entry in negatives['skipped']:
            print(f'flower-seg evaluate: skipped {entry["path"]}: {entry["reason"]}',
                  file=sys.stderr)
    if len(sys.argv) > 1 and sys.argv[1] == 'evaluate':
        command = 'flower-seg evaluate ' + ' '.join(shlex.quote(a) for a in sys.argv[2:])
    else:
        command = ' '.join(shlex.quote(a) for a in sys.argv)
    info = {
        'mode': mode, 'command': command,
        'date': datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M'),
        'machine': f'{platform.machine()}, {os.cpu_count()} CPU cores',
        'torch_threads': torch.get_num_threads(), 'device': args.device,
        'model': str(model_path), 'model_sha256': model_sha,
        'model_training': _model_training_info(model_path), 'data_description': data_description,
        'n_sets': rgr_base.n_sets, 'rgr_seed': rgr_base.seed, 'tau_b': rgr_base.tau_b,
        'hsv_description': hsv_description, 'hsv_thresholds': str(thresholds),
        'hsv_train_f1': hsv_f1,
        'split_touching': args.split_touching, 'resolution_scale': args.resolution_scale,
        'refinements': refinements, 'densecrf': dataclasses.asdict(densecrf),
        'crf_sweep': [list(point) for point in crf_grid], 'notes': notes}
    if cache.root is not None:
        notes.append(f'Cache {cache.root}: {cache.hits} hits, {cache.misses} misses (rendered '
                     'scenes and network scores; a hit skips rendering or the network, so the '
                     'time below is that of a fresh run only when there are no hits).')
    else:
        notes.append('No cache was used: every scene was rendered and scored in this run.')
    info['seconds_total'] = time.perf_counter() - total_start
    info['timings'] = {k: round(v, 2) for k, v in timer.totals.items()}
    write_outputs(out_dir, info, results, rows, real, real_rows, args.tau0, args.sweep,
                  negatives, negative_rows)
    print(render_table(results), file=sys.stderr)
    if negatives is not None:
        print(render_negatives_table(negatives), file=sys.stderr)
    print(f'flower-seg evaluate: wrote {out_dir / "report.md"} in '
          f'{info["seconds_total"]:.0f} s', file=sys.stderr)
    return 0


def render_table(results):
    """Return a plain-text Table 4 for the terminal."""
    width = max([16] + [len(m) for res in results.values() for m in res['methods']])
    lines = [f'{"set":8s} {"method":{width}s} {"IoU":>7s} {"F1":>7s} {"recall":>7s} '
             f'{"prec.":>7s}']
    for name, res in results.items():
        for method, m in res['methods'].items():
            lines.append(f'{name:8s} {method:{width}s} ' + ' '.join(
                f'{100 * m[k]:6.1f}%' for k in SCORE_KEYS))
    return '\n'.join(lines)
