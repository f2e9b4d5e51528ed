"""Real photographs in ``flower-seg evaluate``: recall on sparse labels, false positives.

* :func:`evaluate_real_photos`: recall on the labelled blossoms of real photographs (VIA
  polygons). The labels are sparse, so precision and IoU cannot be measured on the whole
  image; where traces (``masks/<stem>.traces.png`` of ``flower-seg annotate``) add background,
  the F1 and precision on the traced pixels are reported beside the recall.
* :func:`evaluate_negatives`: real orchard photographs without any flower, where every marked
  pixel and every counted flower is a false positive.

Both report the HSV baseline, the thresholded CNN and one row per refinement (CNN + RGR by
default; ``refinements`` adds CNN + DenseCRF and CNN + RGR + DenseCRF) side by side.
"""

from pathlib import Path
import sys
import time

from flower_seg_ros.core.datasets import FRUITCOUNT, FRUITCOUNT_TRACES, REAL_NEGATIVES
from flower_seg_ros.core.defaults import METHODS as REFINEMENT_METHODS

DEFAULT_REAL_PHOTOS = FRUITCOUNT
DEFAULT_REAL_NEGATIVES = REAL_NEGATIVES / 'val'
DEFAULT_REAL_TRACES = FRUITCOUNT_TRACES
REAL_MIN_COVER = 0.3
#: The refinements ``flower-seg evaluate --refinements`` accepts: core.refinement.METHODS, from
#: core.defaults, so that building the command line does not import the refinement code.
REFINEMENTS = REFINEMENT_METHODS
#: Short name of each refinement (``none`` is the thresholded CNN row, ``cnn``).
REFINEMENT_LABELS = {'rgr': 'RGR', 'densecrf': 'DenseCRF', 'rgr+densecrf': 'RGR + DenseCRF'}
#: The methods of the default report: HSV baseline, thresholded CNN, CNN + RGR.
METHODS = ('hsv', 'cnn', 'rgr')
METHOD_NAMES = {'hsv': 'HSV-based', 'cnn': 'CNN (fg > τ0)',
                **{key: f'CNN + {label}' for key, label in REFINEMENT_LABELS.items()}}


def refinement_keys(refinements=('rgr',)):
    """Return the refinements that get their own rows, in order, without repeats.

    ``none`` (plain ``S > tau0``) is the thresholded CNN row that is always reported, so it
    gets no row of its own.
    """
    keys = []
    for name in refinements:
        if name not in REFINEMENTS:
            choices = ', '.join(repr(m) for m in REFINEMENTS)
            raise ValueError(f'refinements: expected one of {choices}, got {name!r}')
        if name != 'none' and name not in keys:
            keys.append(name)
    return tuple(keys)


def method_keys(refinements=('rgr',)):
    """Return the row keys: ``hsv``, ``cnn`` and then each of :func:`refinement_keys`."""
    return ('hsv', 'cnn', *refinement_keys(refinements))


def _method_masks(segmenter, image, hsv_mask, tau0, refinements, timer, stage):
    """Score ``image`` once and return ``(masks, refined)`` for every method.

    ``masks`` maps ``'hsv'``, ``'cnn'`` (fg > ``tau0``) and each refinement key to a bool mask;
    ``refined`` maps each refinement key to its ``SegmentationResult``. The network's and each
    refinement's seconds (refinement + counting) go to ``timer`` under ``'<stage>: ...'``.
    """
    import numpy as np

    start = time.perf_counter()
    scores = segmenter.score(image)
    timer.add(f'{stage}: network scores', time.perf_counter() - start)
    refined = {}
    for key in refinements:
        start = time.perf_counter()
        refined[key] = segmenter.refine(image, scores, rgr=None, refinement=key)
        timer.add(f'{stage}: {REFINEMENT_LABELS[key]} + counting', time.perf_counter() - start)
    masks = {'hsv': hsv_mask(image), 'cnn': scores.fg > tau0,
             **{key: np.asarray(r.mask, bool) for key, r in refined.items()}}
    return masks, refined


def labelled_recall(pred, label_masks, min_cover=REAL_MIN_COVER):
    """Recall of ``pred`` on sparsely labelled objects (no precision: unlabelled ones exist).

    Args:
        pred: bool H×W predicted flower mask.
        label_masks: list of bool H×W masks, one per labelled blossom.
        min_cover: a blossom counts as detected when at least this fraction of it is predicted.

    Returns:
        dict with ``pixel_recall`` (predicted fraction of the union of the labels),
        ``label_pixels``, ``hit_pixels``, ``labelled`` (number of blossoms), ``detected``
        (those covered at least ``min_cover``) and ``detected_fraction``.
    """
    import numpy as np

    if not label_masks:
        union = np.zeros(pred.shape, bool)
    else:
        union = np.logical_or.reduce(label_masks)
    label_pixels = int(union.sum())
    hit_pixels = int((union & pred).sum())
    detected = 0
    for mask in label_masks:
        area = int(mask.sum())
        if area and (mask & pred).sum() >= min_cover * area:
            detected += 1
    return {'pixel_recall': hit_pixels / label_pixels if label_pixels else float('nan'),
            'label_pixels': label_pixels, 'hit_pixels': hit_pixels,
            'labelled': len(label_masks), 'detected': detected,
            'detected_fraction': detected / len(label_masks) if label_masks else float('nan')}


def traced_confusion(pred, traces):
    """Confusion of ``pred`` on the traced pixels only (2 flower, 1 background, 0 untraced)."""
    from flower_seg_ros.core.label_files import TRACE_FLOWER, TRACE_NONE
    from flower_seg_ros.core.metrics import Confusion, confusion

    traced = traces != TRACE_NONE
    if not traced.any():
        return Confusion()
    return confusion(pred[traced][None], (traces == TRACE_FLOWER)[traced][None])


def background_marked(conf):
    """Share of the background traces marked flower: FP / (FP + TN) of a traced confusion."""
    return conf.fp / max(1, conf.fp + conf.tn)


class LabelledPhotos:
    """The photographs of a folder that carry VIA blossom polygons, and their traces.

    ``via_files``: the folder's ``via_*.json``; ``shapes``: their regions per file name;
    ``names``: the photographs with at least one region, sorted; ``traced``: name -> its
    ``<stem>.traces.png`` in ``traces_dir``, for the photographs traced there.

    Raises:
        ValueError: no annotation files in ``folder``, or ``traces_dir`` is no folder.
    """

    def __init__(self, folder, traces_dir=None):
        from flower_seg_ros.core.datasets import parse_via
        from flower_seg_ros.core.label_files import labels_by_stem

        self.folder = Path(folder)
        self.via_files = sorted(self.folder.glob('via_*.json'))
        if not self.via_files:
            raise ValueError(f'real_photos: no via_*.json annotation files in {self.folder}')
        self.shapes = parse_via(self.via_files)
        self.names = sorted(name for name, s in self.shapes.items() if s)
        self.traces_dir = None if traces_dir is None else Path(traces_dir)
        self.traced = {}
        if self.traces_dir is not None:
            if not self.traces_dir.is_dir():
                raise ValueError(f'real_traces: no such folder {self.traces_dir}')
            by_stem = labels_by_stem(self.traces_dir)[1]
            self.traced = {name: by_stem[Path(name).stem] for name in self.names
                           if Path(name).stem in by_stem}

    def load(self, name):
        """Return ``(image, blossom masks, traces or None)`` of the photograph ``name``."""
        from flower_seg_ros.core.datasets import shape_mask
        from flower_seg_ros.core.label_files import load_image, load_traces

        path = self.folder / name
        image = load_image(path)
        labels = [shape_mask(s, image.shape) for s in self.shapes[name]]
        traces = (load_traces(self.traced[name], shape=image.shape[:2], image_path=path)
                  if name in self.traced else None)
        return image, labels, traces


def evaluate_real_photos(folder, segmenter, hsv_mask, tau0, overlay_count, out_dir, timer,
                         progress=True, held_out_via='via_val.json', refinements=('rgr',),
                         traces_dir=None):
    """Recall on the labelled blossoms of the real photographs (VIA polygons).

    ``hsv_mask(image)`` is the HSV baseline's mask; ``refinements`` (names of
    :data:`REFINEMENTS`) get one row each, refined with the segmenter's own parameters. The
    overlays show the first of them (the thresholded CNN when there is none). Besides the
    totals over every labelled photograph, the summary gives them over the photographs of
    ``held_out_via`` alone: the training recipe cuts its real blossoms out of the other
    annotation files only, so these are blossoms no training run has seen.

    ``traces_dir`` (a folder of ``<stem>.traces.png``, e.g. :data:`DEFAULT_REAL_TRACES`) adds,
    for the photographs traced there, the confusion on the traced pixels: precision, F1 and
    the fraction of the background traces marked (:func:`traced_confusion`).

    ``separation`` tells, for the first method, how its flowers counted as the segmenter counts
    them (its ``split_touching`` / ``split_depth``) separate the labelled blossoms
    (:func:`~flower_seg_ros.core.blossom_recall.blossom_separation`).
    """
    import numpy as np
    from tqdm import tqdm

    from flower_seg_ros.core.blossom_recall import (
        blossom_separation, BlossomRecall, SEPARATION_MIN_COVER)
    from flower_seg_ros.core.counting import count_flowers
    from flower_seg_ros.core.datasets import parse_via
    from flower_seg_ros.core.metrics import Confusion, segmentation_scores
    from flower_seg_ros.tools.lib.overlays import add_caption, detection_overlay, outline
    from flower_seg_ros.tools.lib.overlays import write_small_png

    refinements = refinement_keys(refinements)
    methods = method_keys(refinements)
    primary = refinements[0] if refinements else 'cnn'
    photos = LabelledPhotos(folder, traces_dir)
    folder, via_files, names, traced = photos.folder, photos.via_files, photos.names, photos.traced
    held_out = set()
    if (folder / held_out_via).is_file():
        held_out = {n for n, s in parse_via(folder / held_out_via).items() if s}
    rows, overlays = [], []
    groups = ('all', 'held_out')
    totals = {(g, m): {'label_pixels': 0, 'hit_pixels': 0, 'labelled': 0, 'detected': 0,
                       'flower_fraction': [], 'traced': Confusion(), 'traced_images': 0}
              for g in groups for m in methods}
    blossoms = {group: BlossomRecall(min_cover=REAL_MIN_COVER) for group in groups}
    separation = {group: {} for group in groups}
    config = segmenter.config
    for name in tqdm(names, desc='real photos', disable=not progress, file=sys.stderr):
        image, labels, traces = photos.load(name)
        masks, refined = _method_masks(segmenter, image, hsv_mask, tau0, refinements, timer,
                                       'real photos')
        if primary in refined:
            counted = refined[primary].count
        else:
            counted = count_flowers(masks[primary], min_area=config.min_flower_area,
                                    split_touching=config.split_touching,
                                    split_depth=config.split_depth)
        tally = blossom_separation(counted.labels, labels)
        for group in groups if name in held_out else groups[:1]:
            blossoms[group].add(labels, masks[primary], image)
            for key, value in tally.items():
                separation[group][key] = separation[group].get(key, 0) + value
        for method in methods:
            stats = labelled_recall(masks[method], labels)
            fraction = float(masks[method].mean())
            conf = traced_confusion(masks[method], traces) if traces is not None else None
            for group in groups if name in held_out else groups[:1]:
                for key in ('label_pixels', 'hit_pixels', 'labelled', 'detected'):
                    totals[group, method][key] += stats[key]
                totals[group, method]['flower_fraction'].append(fraction)
                if conf is not None:
                    totals[group, method]['traced'] += conf
                    totals[group, method]['traced_images'] += 1
            row = {'image': name, 'held_out': int(name in held_out),
                   'method': METHOD_NAMES[method],
                   'labelled': stats['labelled'], 'detected': stats['detected'],
                   'pixel_recall': f'{stats["pixel_recall"]:.4f}',
                   'predicted_flower_fraction': f'{fraction:.4f}',
                   'traced_precision': '', 'traced_f1': '', 'background_traces_marked': ''}
            if conf is not None:
                scores = segmentation_scores(conf)
                row.update(traced_precision=f'{scores["precision"]:.4f}',
                           traced_f1=f'{scores["f1"]:.4f}',
                           background_traces_marked=f'{background_marked(conf):.4f}')
            rows.append(row)
        if len(overlays) < overlay_count:
            union = np.logical_or.reduce(labels)
            panel = detection_overlay(image, masks[primary],
                                      [inst.centroid for inst in counted.instances])
            outline(panel, union, colour=(0, 255, 0))
            short = METHOD_NAMES[primary].replace(' + ', '+')
            add_caption(panel, f'{name}: {short} (yellow), labels (green)')
            out = Path(out_dir) / f'real_{Path(name).stem}.png'
            write_small_png(out, panel, max_side=700)
            overlays.append(out.name)
    summary = {group: {} for group in groups}
    for (group, method), t in totals.items():
        if not t['flower_fraction']:
            continue
        summary[group][METHOD_NAMES[method]] = {
            'pixel_recall': t['hit_pixels'] / t['label_pixels'] if t['label_pixels'] else None,
            'labelled': t['labelled'], 'detected': t['detected'],
            'detected_fraction': t['detected'] / t['labelled'] if t['labelled'] else None,
            'mean_predicted_flower_fraction': float(np.mean(t['flower_fraction']))}
        if t['traced_images']:
            conf, scores = t['traced'], segmentation_scores(t['traced'])
            summary[group][METHOD_NAMES[method]]['traced'] = {
                'images': t['traced_images'], 'precision': scores['precision'],
                'recall': scores['recall'], 'f1': scores['f1'],
                'background_marked': background_marked(conf),
                'flower_pixels': conf.tp + conf.fn, 'background_pixels': conf.fp + conf.tn}
    return {'folder': str(folder.resolve()), 'images': names, 'held_out': sorted(held_out),
            'held_out_via': held_out_via,
            'traces_dir': str(photos.traces_dir.resolve()) if traced else None,
            'traced_images': sorted(traced),
            'via_files': [p.name for p in via_files], 'min_cover': REAL_MIN_COVER,
            'scale': segmenter.config.scale, 'summary': summary['all'],
            'summary_held_out': summary['held_out'], 'overlays': overlays,
            'blossom_recall': {'method': METHOD_NAMES[primary],
                               **{group: blossoms[group].summary() for group in groups}},
            'separation': {'method': METHOD_NAMES[primary],
                           'split_touching': bool(config.split_touching),
                           'split_depth': float(config.split_depth),
                           # The thresholded CNN's regions are its detections: nothing to split.
                           'split_at_detections': bool(config.split_at_detections
                                                       and primary in refinements),
                           'min_cover': SEPARATION_MIN_COVER, **separation}}, rows


def evaluate_negatives(folder, segmenter, hsv_mask, tau0, out_dir, timer, progress=True,
                       overlays_per_source=2, refinements=('rgr',), look_alikes=False):
    """Measure false positives on flowerless real photographs: every marked pixel is wrong.

    ``folder`` holds one sub-folder per source (or the images directly). Per source and
    method (HSV, thresholded CNN, one row per name of ``refinements``): the marked pixel
    fraction over all its images, the false flowers per image (the counted flowers of each
    refinement's result; connected components of at least the pipeline's ``min_flower_area``
    for the other two) and the worst image of the first refinement (the thresholded CNN when
    there is none). Unreadable files are skipped and listed. Returns ``(summary, rows)``.

    With ``look_alikes`` every image is measured a second time, as the source
    ``<source> + look-alikes``, with flower look-alikes of real orchards painted in (stones,
    sky gaps, hail nets, posts, buildings, weeds, pale fruit: the training distractors of
    :mod:`flower_seg_ros.core.training.distractors`), seeded by the file name so that every
    run and every model sees the same ones.
    """
    import zlib

    import numpy as np
    from tqdm import tqdm

    from flower_seg_ros.core.counting import count_flowers
    from flower_seg_ros.core.label_files import list_images, load_photo
    from flower_seg_ros.tools.lib.overlays import add_caption, error_overlay, write_small_png

    refinements = refinement_keys(refinements)
    methods = method_keys(refinements)
    primary = refinements[0] if refinements else 'cnn'
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f'real_negatives: {folder} is not a folder')
    sources = sorted(p for p in folder.iterdir() if p.is_dir()) or [folder]
    files = [(s.name, path) for s in sources for path in list_images(s)]
    if not files:
        raise ValueError(f'real_negatives: no images in {folder} or its sub-folders')
    min_area = segmenter.config.min_flower_area
    rows, skipped, worst = [], [], {}
    per = {}
    for source, path in tqdm(files, desc='real negatives', disable=not progress,
                             file=sys.stderr):
        try:
            image = load_photo(path)
        except ValueError as error:
            skipped.append({'path': str(path), 'reason': str(error)})
            continue
        variants = [(source, image)]
        if look_alikes:
            from flower_seg_ros.core.training.distractors import add_distractors
            rng = np.random.default_rng(zlib.crc32(f'{source}/{path.name}'.encode()))
            painted = add_distractors(image, np.zeros(image.shape[:2], np.uint8), rng,
                                      texture=image[::-1, ::-1], count=(2, 3))
            variants.append((f'{source} + look-alikes', painted))
        for name, variant in variants:
            masks, refined = _method_masks(segmenter, variant, hsv_mask, tau0, refinements,
                                           timer, 'real negatives')
            for method in methods:
                mask = masks[method]
                flowers = (refined[method].count.count if method in refined
                           else count_flowers(mask, min_area=min_area).count)
                marked = int(np.count_nonzero(mask))
                entry = per.setdefault((name, method), {'pixels': 0, 'marked': 0,
                                                        'flowers': 0, 'images': 0})
                entry['pixels'] += mask.size
                entry['marked'] += marked
                entry['flowers'] += flowers
                entry['images'] += 1
                rows.append({'source': name, 'image': path.name,
                             'method': METHOD_NAMES[method],
                             'marked_fraction': f'{marked / mask.size:.5f}',
                             'false_flowers': flowers})
                if method == primary and marked / mask.size > worst.get(name, (-1.0,))[0]:
                    worst[name] = (marked / mask.size, path.name, variant, mask)
    summary = {}
    for (source, method), e in per.items():
        summary.setdefault(source, {})[METHOD_NAMES[method]] = {
            'images': e['images'], 'marked_fraction': e['marked'] / e['pixels'],
            'false_flowers_per_image': e['flowers'] / e['images']}
    overlays = []
    short = METHOD_NAMES[primary].replace(' + ', '+')
    for source, (fraction, name, image, mask) in sorted(worst.items()):
        if overlays_per_source <= 0:
            break
        panel = error_overlay(image, mask, np.zeros(mask.shape, bool))
        add_caption(panel, f'{source}/{name}: {short} marks {100 * fraction:.1f} % (magenta)')
        slug = source.replace(' + ', '_')
        out = Path(out_dir) / f'negative_{slug}_{Path(name).stem}.png'
        write_small_png(out, panel, max_side=500)
        overlays.append(out.name)
    return {'folder': str(folder.resolve()), 'scale': segmenter.config.scale,
            'min_flower_area': min_area, 'sources': summary, 'skipped': skipped,
            'overlays': overlays}, rows
