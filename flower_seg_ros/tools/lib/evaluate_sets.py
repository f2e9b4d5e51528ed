"""Evaluation sets of ``flower-seg evaluate`` and the loop that scores them.

* the sets: :func:`synthetic_sets` renders the synthetic validation sets from fixed seeds,
  :func:`data_sets` reads a real dataset folder; both return :class:`EvalSet` lists of
  :class:`EvalItem` images, loaded through the on-disk :class:`EvalCache`;
* the HSV baseline: :func:`tune_hsv` grid-searches its thresholds on AppleA training images,
  :func:`apply_hsv` runs it at the resolution of a set;
* the loop: :func:`evaluate_sets` scores every image with every method, runs the τ0 and
  DenseCRF sweeps and writes the overlay strips; it returns the per-set results and the
  per-image rows that :mod:`flower_seg_ros.tools.lib.evaluate_report` writes out.
"""

import dataclasses
import hashlib
import math
import os
from pathlib import Path
import sys
import time

from flower_seg_ros.core.defaults import DEFAULT_SPLIT_DEPTH
from flower_seg_ros.tools.lib.evaluate_real import (
    method_keys, METHOD_NAMES, refinement_keys, REFINEMENT_LABELS)

SET_SIZES = {'AppleA': 30, 'AppleB': 18, 'Peach': 24, 'Pear': 18}
# Rendered-only looks (RENDER_PROFILES beyond the paper's four): evaluated on request
# (--species), never by default, so the paper's four-set evaluation stays as it was.
EXTRA_SET_SIZES = {'YoungHD': 12}
# Image-to-network scale at native resolution: AppleA 5184×3456 photographs at 0.25, the
# 2704×1520 GoPro sets at 0.5 (the paper's 321 vs 155 px portraits); the YoungHD phone frames
# (2560×1920, blossoms 15-40 px) at 0.75, where their blossoms are 10-30 px.
NETWORK_SCALE = {'AppleA': 0.25, 'AppleB': 0.5, 'Peach': 0.5, 'Pear': 0.5, 'YoungHD': 0.75}
# Seeds: validation scene i of species k (its index in RENDER_PROFILES: AppleA 0 ... YoungHD 4)
# uses VAL_SEED_BASE + 1000 k + i; the HSV tuning scenes
# (synthetic AppleA train) use HSV_TRAIN_SEED_BASE + i. Both lie far from the training seeds.
VAL_SEED_BASE = 9_100_000
HSV_TRAIN_SEED_BASE = 9_200_000
# Refinements whose mask does not depend on τ0 (the CRF thresholds its own marginal).
TAU0_INDEPENDENT = ('densecrf',)
# The scores of every row and table (also the column order of the CSV files).
SCORE_KEYS = ('iou', 'f1', 'recall', 'precision')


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
    from flower_seg_ros.core.synthetic import NATIVE_SHAPE, render_scene, RENDER_PROFILES

    cache = cache or EvalCache(None)
    code = source_hash(Path(synthetic.__file__).parent)
    sizes = {**SET_SIZES, **EXTRA_SET_SIZES}
    sets = []
    for name in species:
        count = sizes[name] if images is None else min(images, sizes[name])
        native = NATIVE_SHAPE[name]
        shape = (max(16, round(native[0] * resolution_scale)),
                 max(16, round(native[1] * resolution_scale)))
        items = []
        for i in range(count):
            seed = VAL_SEED_BASE + 1000 * RENDER_PROFILES.index(name) + i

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
                  score_key='', refinements=('rgr',), crf_sweep=(),
                  split_depth=DEFAULT_SPLIT_DEPTH):
    """Score every image of every set with every method (and the τ0 and CRF sweeps).

    The methods are the HSV baseline, the thresholded CNN and one per name of
    ``refinements`` (``none`` is the thresholded CNN itself), each refinement with the
    segmenter's :class:`DenseCRFParams`. The τ0 sweep re-runs the refinements that depend
    on τ0; a DenseCRF row (:data:`TAU0_INDEPENDENT`) is computed once and holds the same
    figures at every τ0. ``crf_sweep`` lists ``(bilateral_srgb, bilateral_compat)`` pairs,
    run on the sweep images with each CRF refinement (``densecrf`` when none is chosen).
    ``split_touching`` / ``split_depth`` count predictions and truth alike
    (:func:`~flower_seg_ros.core.counting.count_flowers`).

    Returns (results per set, per-image rows).
    """
    import numpy as np
    from tqdm import tqdm

    from flower_seg_ros.core.blossom_recall import BlossomRecall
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
        primary = refinements[0] if refinements else 'cnn'
        blossoms = BlossomRecall()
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
                f'r={segmenter.config.portrait_size}/s={segmenter.config.overlap}'
                + ''.join(f'/x{f:g}' for f in segmenter.config.extra_scales))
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
                                       split_touching=split_touching,
                                       split_depth=split_depth).count
            for method in ('hsv', 'cnn'):
                method_counts[method] = count_flowers(masks[method], min_area=eval_set.min_area,
                                                      split_touching=split_touching,
                                                      split_depth=split_depth).count
            timer.add('counting', time.perf_counter() - start)
            true_counts.append(true_count)
            blossoms.add(truth, masks[primary], image)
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
            'true_counts': true_counts, 'overlays': overlays,
            'blossom_recall': {'method': METHOD_NAMES[primary], **blossoms.summary()}}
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

    from flower_seg_ros.tools.lib.overlays import add_caption, downscale, error_overlay
    from flower_seg_ros.tools.lib.overlays import TP_COLOUR, TP_COLOUR_ON_BLUE, write_small_png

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
