"""The real data of a fine-tuning: flowerless tiles, blossom cut-outs, partly labelled photos.

:func:`real_sources` loads what :mod:`.recipe`, :mod:`.fewshot` and :mod:`.adaptation` mix
into their batches beside the rendered scenes: the flowerless real orchard tiles (pure
negatives, with their hard-negative miner) and the validation tiles that are only measured,
the real blossom cut-outs (FruitCount polygons) and synthetic ones, and the real photographs
labelled only by blossom polygons and traces.
"""

import pathlib

from flower_seg_ros.core import network as net_mod
from flower_seg_ros.core.training.evaluation import network_segmenter
from flower_seg_ros.core.training.mining import HardNegativeMiner
from flower_seg_ros.core.training.sources import (
    fruitcount_cutouts, NegativeBank, partial_label_bank, synthetic_cutouts)
import numpy as np


def _resolve(setting, default):
    """'' -> ``default`` if it exists (else None); 'none' -> None; else the path."""
    if setting == 'none':
        return None
    if setting:
        return pathlib.Path(setting)
    return default if default.exists() else None


def _flower_probability(segmenter):
    """Return a function giving ``segmenter``'s flower probability map of an image."""
    def flower_probability(image):
        return segmenter.score(image).fg
    return flower_probability


def real_sources(cfg, fine_bank, logger, labelled_photos=True):
    """Load the real tiles, the validation tiles and the blossom cut-outs of ``cfg``.

    ``cfg`` is a :class:`~flower_seg_ros.core.training.recipe.RecipeConfig` (its
    ``negatives``, ``negatives_val``, ``cutouts``, ``real_traces``, ``init`` and ``mix``);
    ``fine_bank`` the rendered fine-tuning scenes, whose flowers give synthetic cut-outs.
    Returns a dict: ``negatives`` and ``negatives_val`` (:class:`NegativeBank` or None),
    ``cutout_sets``, ``labelled`` (partly labelled photographs or None), ``miner``
    (:class:`HardNegativeMiner` over the negatives, None without them) and ``summary``.

    ``labelled_photos`` also loads the ``cfg.cutouts`` photographs as a partly labelled bank
    (the recipe's fourth share); few-shot fine-tuning fills that share with the user's own.
    """
    from flower_seg_ros.core import datasets
    negatives_root = _resolve(cfg.negatives, datasets.REAL_NEGATIVES / 'train')
    result = {'negatives': None, 'negatives_val': None, 'cutout_sets': [], 'miner': None,
              'labelled': None, 'summary': {'negatives': None}}
    if negatives_root is None:
        logger.line('no real negatives: fine-tuning on rendered portraits only')
        return result
    negatives = NegativeBank.load(negatives_root, limit=cfg.negatives_per_source or None,
                                  progress=cfg.progress)
    for path, reason in negatives.skipped:
        logger.line(f'negatives: skipped {path}: {reason}')
    val_root = _resolve(cfg.negatives_val, datasets.REAL_NEGATIVES / 'val')
    if val_root is not None and val_root.resolve() == negatives_root.resolve():
        raise ValueError(f'negatives_val: {val_root} is the training folder itself')
    negatives_val = NegativeBank.load(val_root) if val_root is not None else None
    rng = np.random.default_rng([int(cfg.seed), 11])
    cutout_sets, summary = [], {}
    cutout_root = _resolve(cfg.cutouts, datasets.FRUITCOUNT)
    if cutout_root is not None:
        real_cuts, skipped = fruitcount_cutouts(cutout_root)
        for path, reason in skipped:
            logger.line(f'cutouts: skipped {path}: {reason}')
        cutout_sets.append(real_cuts)
        summary['real_cutouts'] = {'folder': str(cutout_root), 'count': len(real_cuts),
                                   'via_files': ['via_train.json']}
    if cutout_root is not None and labelled_photos:
        teacher_path = cfg.init or (net_mod.default_model_path()
                                    if net_mod.default_model_path().is_file() else None)
        teacher = _flower_probability(
            network_segmenter(net_mod.load_flower_net(teacher_path))) if teacher_path else None
        traces_root = _resolve(cfg.real_traces, datasets.FRUITCOUNT_TRACES)
        labelled = partial_label_bank(cutout_root, teacher=teacher, traces_dir=traces_root)
        for path, reason in labelled.skipped:
            logger.line(f'labelled photos: skipped {path}: {reason}')
        fractions = [float(np.mean(t == 0)) for t in labelled.flowers]
        result['labelled'] = labelled
        summary['labelled_photos'] = {'folder': str(cutout_root), 'photos': len(labelled),
                                      'names': list(labelled.names),
                                      'via_files': ['via_train.json'],
                                      'labels': 'blossom polygons = flower; dark pixels and '
                                                'pixels the teacher scores < 0.05, > 8 px from '
                                                'a polygon = background; background traces = '
                                                'background; the rest ignored',
                                      'traces': str(traces_root) if traces_root else None,
                                      'teacher': str(teacher_path),
                                      'background_fraction': fractions}
    synth_cuts = synthetic_cutouts(fine_bank.images, fine_bank.flowers, rng)
    cutout_sets.append(synth_cuts)
    summary['synthetic_cutouts'] = len(synth_cuts)
    summary['negatives'] = {'folder': str(negatives_root), 'tiles': len(negatives),
                            'sources': {s: negatives.sources.count(s)
                                        for s in negatives.source_names()},
                            'skipped': negatives.skipped}
    if negatives_val is not None:
        summary['negatives_val'] = {'folder': str(val_root), 'tiles': len(negatives_val),
                                    'use': 'measured at each mining round, never trained on'}
    summary['mix'] = list(cfg.mix)
    logger.line(f'real data: {len(negatives)} negative tiles, '
                f'{sum(len(c) for c in cutout_sets)} blossom cut-outs, mix {cfg.mix}')
    result.update(negatives=negatives, negatives_val=negatives_val, cutout_sets=cutout_sets,
                  miner=HardNegativeMiner(negatives), summary=summary)
    return result
