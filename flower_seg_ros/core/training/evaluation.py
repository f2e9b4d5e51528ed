"""Measurements taken while training: network scores, synthetic F1, real false positives.

Scores come from the pipeline itself (:class:`~flower_seg_ros.core.pipeline.FlowerSegmenter`
at network resolution: portraits, fusion, softmax), the figures from
:mod:`flower_seg_ros.core.metrics`, so training reports what the node would see.
"""

from flower_seg_ros.core import network as net_mod
from flower_seg_ros.core.metrics import confusion, segmentation_scores
from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
from flower_seg_ros.core.training.crops import PORTRAIT_SIZE
from flower_seg_ros.core.training.scenes import default_scale_for, read_scene
import numpy as np
import torch


def network_segmenter(model, scale=1.0, size=PORTRAIT_SIZE, overlap=0.10, batch_size=8):
    """Return a :class:`FlowerSegmenter` around ``model`` (puts ``model`` in eval mode)."""
    # Eager, not frozen: the model is still being trained, and freezing would cost a trace
    # per evaluation.
    scorer = net_mod.TorchPortraitScorer(model, batch_size=batch_size,
                                         num_threads=torch.get_num_threads(), frozen=False)
    return FlowerSegmenter(scorer, PipelineConfig(portrait_size=size, overlap=overlap,
                                                  scale=scale, batch_size=batch_size))


def thresholded_f1(model, val_sets, thresholds=(0.3, 0.5)):
    """Pixel F1 of thresholded flower scores, from TP/FP/FN summed over each set's scenes.

    ``val_sets`` maps a name to a list of scene folders. Returns
    ``{name: {threshold: {f1, precision, recall}}}``.
    """
    was_training = model.training
    segmenter = network_segmenter(model)
    out = {}
    for name, folders in val_sets.items():
        sums = {t: [] for t in thresholds}
        for folder in folders:
            image, _, truth = read_scene(folder)
            fg = segmenter.score(image).fg
            for t in thresholds:
                sums[t].append(confusion(fg > t, truth))
        out[name] = {}
        for t in thresholds:
            scores = segmentation_scores(sum(sums[t]))
            out[name][str(t)] = {k: scores[k] for k in ('f1', 'precision', 'recall')}
    model.train(was_training)
    return out


def negative_scores(model, bank, scale=0.5, threshold=0.3, batch_size=8):
    """Score every flowerless image of a :class:`NegativeBank` (every marked pixel is false).

    Returns a dict of arrays over the images: ``fp_fraction`` (share of pixels with flower
    probability above ``threshold``) and ``max_score``; plus ``by_source``: the pixel-weighted
    false-positive fraction of each source. ``scale`` resizes the images first (0.5: a 640 px
    tile becomes one 321 px portrait, fast enough to run between training phases).
    """
    was_training = model.training
    segmenter = network_segmenter(model, scale=scale, batch_size=batch_size)
    fractions, maxima = [], []
    for image in bank.images:
        fg = segmenter.score(image).fg
        fractions.append(float(np.mean(fg > threshold)))
        maxima.append(float(fg.max()))
    model.train(was_training)
    fractions = np.asarray(fractions)
    by_source = {s: float(fractions[[k for k, src in enumerate(bank.sources) if src == s]].mean())
                 for s in bank.source_names()}
    return {'fp_fraction': fractions, 'max_score': np.asarray(maxima), 'by_source': by_source}


def flower_margins(model, images, scale=0.5, stride=1):
    """Return ``d = m_F - m_B`` (float32, every ``stride``-th pixel) of each image at ``scale``.

    Scored by the pipeline's own portraits and fusion
    (:func:`~flower_seg_ros.core.training.evaluation.network_segmenter`).
    """
    was_training = model.training
    segmenter = network_segmenter(model, scale=scale)
    out = []
    for image in images:
        maps = segmenter.score(image)
        out.append(np.ascontiguousarray((maps.m_f - maps.m_b)[::stride, ::stride]))
    model.train(was_training)
    return out


def calibrate_flower_bias(model, bank, target_fp, tau0=0.3, scale=0.5, stride=2,
                          limit=6.0):
    """Shift the flower score m_F so that ``target_fp`` of flowerless pixels pass ``tau0``.

    Every image of ``bank`` (a NegativeBank of real photographs without flowers) is scored at
    ``scale``; ``d = m_F - m_B`` is sampled every ``stride`` pixels. The bias ``b`` with
    ``P(d + b > logit(tau0)) = target_fp`` is added to the flower row of ``model``'s
    classifier (in place), which moves every threshold of the pipeline (``tau0``, ``tau_F``,
    ``tau_B``) together, as a recalibration of Eq. 2 would. ``b`` is clipped to
    ``[-limit, limit]``. Returns a dict with the bias and the false-positive fractions at
    ``tau0`` before and after.
    """
    if not 0.0 < target_fp < 1.0:
        raise ValueError(f'target_fp: must lie in (0, 1), got {target_fp}')
    d = np.concatenate([m.ravel() for m in flower_margins(model, bank.images, scale, stride)])
    edge = float(np.log(tau0 / (1.0 - tau0)))
    bias = float(np.clip(edge - np.quantile(d, 1.0 - target_fp), -limit, limit))
    with torch.no_grad():
        model.classifier.bias[1] += bias
    return {'bias': bias, 'target_fp': float(target_fp), 'tau0': float(tau0),
            'scale': float(scale), 'images': len(bank.images),
            'fp_before': float(np.mean(d > edge)), 'fp_after': float(np.mean(d + bias > edge))}


def labelled_photo_scores(model, samples, scale, taus=(0.3,), refine=True, progress=False):
    """F1 of ``model`` on a user's labelled photographs, at each τ0, over the labelled pixels.

    Each photograph of ``samples`` (``datasets.Sample`` with a mask or traces) is scored once
    by the pipeline at ``scale`` (None: 0.25 from 4000 px, else 0.5; portraits, fusion,
    softmax); the CNN row thresholds the flower score at each τ0 of ``taus``, the CNN + RGR
    row refines it with the pipeline's RGR at that τ0 (``refine``). Only labelled pixels
    count: every pixel of a fully labelled photograph, the traced ones of a partly labelled
    one. Returns ``{'cnn': {tau: scores}, 'rgr': {tau: scores}, 'photos': [...]}`` with the
    dataset figures of :func:`~flower_seg_ros.core.metrics.segmentation_scores` over the
    summed TP/FP/FN and, per photograph, its confusion at each τ0; ``skipped`` lists the
    ``(path, reason)`` of photographs that cannot be scored (unreadable, a label file of
    another size, traces that mark nothing). ValueError when none can.
    """
    import dataclasses

    from tqdm import tqdm

    from flower_seg_ros.core.label_files import load_photo
    from flower_seg_ros.core.refinement import RGRParams
    from flower_seg_ros.core.training.loop import IGNORE
    from flower_seg_ros.core.training.sources import load_target

    samples = list(samples)
    if not samples:
        raise ValueError('samples: no labelled photograph to score')
    was_training = model.training
    segmenters = {}
    methods = ('cnn', 'rgr') if refine else ('cnn',)
    taus = [float(t) for t in taus]
    totals = {(m, t): [] for m in methods for t in taus}
    photos, skipped = [], []
    for sample in tqdm(samples, desc='score photos', disable=not progress, dynamic_ncols=True):
        try:
            image = load_photo(sample.image_path)
            target = load_target(sample, image.shape)
        except ValueError as error:
            skipped.append((str(sample.image_path), str(error)))
            continue
        valid = target != IGNORE
        if not valid.any():
            skipped.append((str(sample.image_path), 'its traces mark no pixel'))
            continue
        truth = target == 1
        s = scale if scale is not None else default_scale_for(image.shape)
        if s not in segmenters:
            segmenters[s] = network_segmenter(model, scale=s)
        segmenter = segmenters[s]
        scores = segmenter.score(image)
        entry = {'name': sample.name, 'status': sample.status,
                 'labelled_fraction': float(valid.mean())}
        for t in taus:
            masks = {'cnn': scores.fg > t}
            if refine:
                rgr = dataclasses.replace(RGRParams(), tau0=t, tau_f=None)
                masks['rgr'] = np.asarray(
                    segmenter.refine(image, scores, rgr=rgr, refinement='rgr').mask, bool)
            for m in methods:
                pred = masks[m]
                conf = (confusion(pred, truth) if valid.all() else
                        confusion(pred[valid][None], truth[valid][None]))
                totals[(m, t)].append(conf)
                entry[f'{m}@{t:g}'] = {'tp': conf.tp, 'fp': conf.fp, 'fn': conf.fn}
        photos.append(entry)
    model.train(was_training)
    if not photos:
        raise ValueError('samples: no photograph could be scored ('
                         + '; '.join(f'{p}: {r}' for p, r in skipped[:3]) + ')')
    out = {m: {f'{t:g}': segmentation_scores(sum(totals[(m, t)]))
               for t in taus} for m in methods}
    out['photos'] = photos
    out['skipped'] = skipped
    return out
