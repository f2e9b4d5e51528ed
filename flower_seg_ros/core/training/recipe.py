"""The training recipe (Section III-A of the paper), on rendered scenes and real pixels.

The paper starts from DeepLab-ResNet-101 pretrained on COCO-Stuff, keeps the *leaf* and
*flower* classification branches (network surgery) as the (background, flower) head, and
fine-tunes on 100 AppleA images cut into 321×321 portraits at scales 0.5–1.5, mirroring the
portraits that contain flowers, with learning rate 1e-4·(1 − i/N)^0.9.

Here (see docs/MODEL_CARD.md), :func:`run_recipe`:

1. **Pretrains** a multi-class :class:`~flower_seg_ros.core.network.FlowerNet` (the synthetic
   generator's ``SCENE_CLASSES``) on synthetic AppleA scenes, from the ImageNet encoder: it
   stands in for the COCO-Stuff pretraining.
2. **Surgery**: keeps the leaf and flower rows of the classifier as (background, flower).
3. **Fine-tunes** on batches that mix (``RecipeConfig.mix``) portraits of 100 synthetic AppleA
   scenes laid out like the real USDA AppleA training masks, flowerless real orchard tiles
   (pure negatives, drawn by hard-negative mining weights), composites (blossoms pasted on
   real tiles) and crops of real photographs labelled only by blossom polygons (the other
   pixels ignored); AdamW at 1e-4·(1 − i/N)^0.9. Without real tiles, rendered portraits only.

4. **Calibrates** (with real tiles): adds the bias to the flower score that lets
   ``RecipeConfig.calibrate_fp`` of the flowerless training pixels pass τ0 = 0.3
   (:func:`~flower_seg_ros.core.training.evaluation.calibrate_flower_bias`): the real data
   make the network cautious, and the node's thresholds should keep their meaning.

``RecipeConfig.init`` continues the fine-tuning from given two-branch weights (no pretraining,
surgery or fresh-head comparison); :mod:`.fewshot` continues it on a user's own photographs
with the same batches. Everything checkpoints, so a run resumes where it stopped.
"""

from dataclasses import asdict, dataclass, field
import json
import math
import pathlib
import time

import cv2
from flower_seg_ros.core import network as net_mod
from flower_seg_ros.core.training.batches import (
    mixed_batches, portrait_batches, pretrain_batches)
from flower_seg_ros.core.training.crops import portrait_index, PORTRAIT_SIZE
from flower_seg_ros.core.training.evaluation import (
    calibrate_flower_bias, evaluate_sets, negative_scores, network_segmenter)
from flower_seg_ros.core.training.loop import (
    IGNORE, Logger, make_optimizer, run_phase, train_mode)
from flower_seg_ros.core.training.mining import HardNegativeMiner
from flower_seg_ros.core.training.scenes import (
    APPLEA_NET_SHAPE, read_scene, render_cache, scene_net_shape, SceneBank)
from flower_seg_ros.core.training.sources import (
    fruitcount_cutouts, NegativeBank, partial_label_bank, synthetic_cutouts)
import numpy as np
import torch
import torch.nn.functional as F

SURGERY_KEEP = ('leaf', 'flower')

PRETRAIN_SEED_BASE = 20000
FINETUNE_SEED_BASE = 10000
VAL_SEED_BASE = 90000


@dataclass
class RecipeConfig:
    """Settings of :func:`run_recipe` (all step counts are optimiser steps)."""

    out_dir: str = 'runs/train'
    seed: int = 0
    batch_size: int = 8
    pretrain_scenes: int = 60
    pretrain_steps: int = 300
    pretrain_crop: int = 257
    pretrain_lr: float = 5e-4
    encoder_lr_factor: float = 0.2     # pretraining: encoder LR = factor × head LR
    classifier_lr_factor: float = 10.0  # fine-tuning: classifier LR = factor × LR
    finetune_scenes: int = 100
    finetune_steps: int = 1700
    finetune_lr: float = 1e-4
    power: float = 0.9
    weight_decay: float = 1e-4
    freeze_blocks: int = None          # stem + blocks < n fixed (None: stride-4 end, 3 / 4)
    encoder: str = 'efficientnet-lite0'  # pretraining's encoder (cfg.init brings its own)
    compare_steps: int = 50            # surgery vs fresh two-class head after this many steps
    val_scenes: int = 4                # per validation species (AppleA, Peach)
    eval_every: int = 250
    checkpoint_every: int = 50
    augment: bool = True
    scene_shape: tuple = APPLEA_NET_SHAPE
    portrait_size: int = PORTRAIT_SIZE
    val_shape: tuple = None            # None -> each species' network-resolution shape
    render_workers: int = 2
    usda_masks: str = ''               # '' -> the synthetic package's default folder
    threads: int = 0                   # 0 -> all CPUs available
    progress: bool = True
    deadline: float = 0.0              # time.time() by which the recipe must end (0: none)
    init: str = ''                     # two-branch weights to continue fine-tuning from
    negatives: str = ''                # flowerless real tiles ('' default folder, 'none' off)
    negatives_per_source: int = 0      # at most this many tiles of each source (0: all)
    negatives_val: str = ''            # tiles only measured, never trained on ('none' off)
    cutouts: str = ''                  # VIA-labelled real photos ('' FruitCount, 'none' off)
    real_traces: str = ''              # traces adding background to them ('' the repo's, 'none')
    mix: tuple = (0.375, 0.25, 0.25, 0.125)  # rendered, negatives, composites, labelled photos
    mine_every: int = 300              # hard-negative mining round every this many steps
    real_background: float = 0.3       # rendered portraits with real sky and ground pixels
    calibrate_fp: float = 0.004        # flowerless real pixels passing tau0 after calibration
    distractors: float = 0.35          # crops with real-orchard look-alikes painted in
    looks: tuple = (0.55, 0.35, 0.10)  # composites' clusters lit diffuse, sunlit, backlit
    sky_clusters: float = 0.2          # composites' clusters centred on sky-like pixels
    sunlit: float = 0.2                # crops whose flowers the sun lights (augmentation)
    extra: dict = field(default_factory=dict)


def _scene_jobs(cfg, root):
    from flower_seg_ros.core.synthetic import usda_mask_paths
    shape = tuple(cfg.scene_shape)
    masks = usda_mask_paths(cfg.usda_masks) if cfg.usda_masks else usda_mask_paths()
    masks = sorted(masks)[:cfg.finetune_scenes]
    if len(masks) < cfg.finetune_scenes:
        raise ValueError(f'finetune_scenes: {cfg.finetune_scenes} requested, only '
                         f'{len(masks)} USDA masks found')
    seed = cfg.seed * 1000
    pre = [('AppleA', PRETRAIN_SEED_BASE + seed + i, shape, None,
            root / 'pretrain' / f'{i:04d}') for i in range(cfg.pretrain_scenes)]
    fine = [('AppleA', FINETUNE_SEED_BASE + seed + i, shape, str(m),
             root / 'finetune' / f'{i:04d}_{pathlib.Path(m).stem}') for i, m in enumerate(masks)]
    val = {}
    for species in ('AppleA', 'Peach'):
        val[species] = [(species, VAL_SEED_BASE + seed + 100 * len(val) + i,
                         tuple(cfg.val_shape) if cfg.val_shape else scene_net_shape(species),
                         None, root / 'val' / f'{species}_{i:02d}')
                        for i in range(cfg.val_scenes)]
    return pre, fine, val


def _freeze_blocks(freeze_blocks, model):
    """``freeze_blocks``, or for None the end of ``model``'s stride-4 stage."""
    if freeze_blocks is None:
        return net_mod.stride4_end(model.arch['encoder'])
    return freeze_blocks


def fresh_head(model, seed):
    """Copy of ``model`` (two classes) with the classifier re-initialised (no surgery)."""
    new = net_mod.FlowerNet(num_classes=2, **model.arch)
    new.load_state_dict(model.state_dict())
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        fan_in = new.classifier.weight.shape[1]
        bound = 1.0 / math.sqrt(fan_in)
        new.classifier.weight.uniform_(-bound, bound, generator=gen)
        new.classifier.bias.uniform_(-bound, bound, generator=gen)
    return new


def run_recipe(cfg, resume=True, final_path=None, logger=None):
    """Run (or resume) pretraining, surgery, fine-tuning and the surgery-vs-fresh comparison.

    Writes into ``cfg.out_dir``: scene caches, checkpoints, ``pretrain.pt`` (7 classes),
    ``flower_net.pt`` (the two-branch result, also copied to ``final_path`` if given),
    ``report.json`` with losses, timings and sanity F1s. Returns the report dict.
    """
    net_mod.encoder_spec(cfg.encoder)  # an unknown encoder fails before any rendering
    out = pathlib.Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    logger = logger or Logger(out, echo=not cfg.progress)
    threads = cfg.threads or net_mod.default_num_threads()
    torch.set_num_threads(threads)
    cv2.setNumThreads(1)
    torch.manual_seed(cfg.seed)
    from flower_seg_ros.core.synthetic import SCENE_CLASSES
    report_path = out / 'report.json'
    report = json.loads(report_path.read_text()) if resume and report_path.is_file() else {}
    report['config'] = {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in asdict(cfg).items()}
    report.setdefault('timings', {})

    def save_report():
        report_path.write_text(json.dumps(report, indent=1))

    t0 = time.time()
    pre_jobs, fine_jobs, val_jobs = _scene_jobs(cfg, out / 'cache')
    if cfg.init:
        pre_jobs = []
    all_jobs = pre_jobs + fine_jobs + [j for v in val_jobs.values() for j in v]
    logger.line(f'rendering {len(all_jobs)} scenes (cached ones are skipped)')
    render_cache(all_jobs, workers=cfg.render_workers, progress=cfg.progress)
    report['timings'].setdefault('render_s', time.time() - t0)
    val_sets = {k: [pathlib.Path(j[4]) for j in v] for k, v in val_jobs.items()}
    save_report()

    # (a) pretraining on multi-class synthetic scenes (skipped when continuing from cfg.init)
    init_model = None
    if cfg.init:
        init_model = net_mod.load_flower_net(cfg.init)
        if init_model.num_classes != 2:
            raise ValueError(f'init: {cfg.init} has {init_model.num_classes} classes; '
                             'continuing the fine-tuning needs a two-branch network')
        pre_model = None
    else:
        pre_path = out / 'pretrain.pt'
        if pre_path.is_file() and resume:
            pre_model = net_mod.load_flower_net(pre_path)
        else:
            bank = SceneBank([j[4] for j in pre_jobs])
            pre_model = net_mod.build_flower_net(num_classes=len(SCENE_CLASSES),
                                                 class_names=SCENE_CLASSES, encoder=cfg.encoder)
            opt = make_optimizer(pre_model, cfg.pretrain_lr, cfg.weight_decay,
                                 cfg.encoder_lr_factor,
                                 _freeze_blocks(cfg.freeze_blocks, pre_model))
            t = time.time()
            losses = run_phase('pretrain', pre_model, opt,
                               pretrain_batches(bank, cfg.batch_size, cfg.pretrain_crop, cfg.seed,
                                                cfg.augment, SCENE_CLASSES.index('flower')),
                               cfg.pretrain_steps, cfg.pretrain_lr, out / 'pretrain.ckpt', logger,
                               cfg.power, cfg.checkpoint_every, resume, progress=cfg.progress)
            report['pretrain'] = {'losses_every_10': _every(losses, 10),
                                  'first50': float(np.mean(losses[:50])),
                                  'last50': float(np.mean(losses[-50:])),
                                  'elapsed_s': pre_model.phase_elapsed, 'wall_s': time.time() - t}
            net_mod.save_flower_net(pre_model, pre_path, half=False,
                                    training={'phase': 'pretrain', 'steps': cfg.pretrain_steps})
            del bank
            save_report()
        pre_model.eval()
        with torch.no_grad():
            report['pretrain_flower_leaf_activation'] = _mean_activations(pre_model, val_sets)

    # (b) surgery, (c) fine-tuning
    fine_bank = SceneBank([j[4] for j in fine_jobs])
    index = portrait_index(fine_bank.flowers, size=cfg.portrait_size)
    report['finetune_portraits'] = {'total': int(len(index)),
                                    'with_flowers': int(index[:, 5].sum()),
                                    'mirrored': int((index[:, 4] > 0).sum())}
    real = _real_sources(cfg, fine_bank, logger)
    report['real_data'] = real['summary']
    miner = real['miner']
    if miner is not None:
        from flower_seg_ros.core.synthetic import SCENE_CLASSES as classes
        batch_fn = mixed_batches(
            fine_bank, index, cfg.batch_size, cfg.seed, real['negatives'], real['cutout_sets'],
            miner=miner, mix=tuple(cfg.mix), augment=cfg.augment, size=cfg.portrait_size,
            labelled=real['labelled'],
            real_background=cfg.real_background, distractors=cfg.distractors,
            looks=tuple(cfg.looks), sky_clusters=cfg.sky_clusters, sunlit=cfg.sunlit,
            background_classes=[classes.index('sky'), classes.index('ground')])
    else:
        batch_fn = portrait_batches(fine_bank, index, cfg.batch_size, cfg.seed, cfg.augment,
                                    size=cfg.portrait_size)
    final_run = out / 'flower_net.pt'
    compare = report.setdefault('compare', {})
    deadline = cfg.deadline or None
    if not (final_run.is_file() and resume):
        if init_model is not None:
            model = init_model
        else:
            model = net_mod.surgery(pre_model, SURGERY_KEEP)
        opt = make_optimizer(model, cfg.finetune_lr, cfg.weight_decay, 1.0,
                             _freeze_blocks(cfg.freeze_blocks, model), cfg.classifier_lr_factor)
        evals = report.setdefault('finetune_evals', {})
        steps = _finetune_steps(cfg, out / 'finetune.ckpt', model, batch_fn, val_sets,
                                deadline, logger, resume,
                                n_negatives=len(miner.bank) if miner is not None else 0)
        report['finetune_steps'] = steps

        mining = report.setdefault('mining', [])
        miner_path = out / 'miner.json'
        if miner is not None and resume and miner_path.is_file():
            miner.load_state(json.loads(miner_path.read_text()))
            mining[:] = miner.history

        def mine(step, m):
            record = miner.mine(m, step)
            if real['negatives_val'] is not None:
                val = negative_scores(m, real['negatives_val'], miner.scale, miner.threshold)
                record['val_fp_fraction'] = float(val['fp_fraction'].mean())
                record['val_by_source'] = val['by_source']
            mining.append(record)
            miner_path.write_text(json.dumps(miner.state()))
            logger.line(f'mining at step {step}: false-positive fraction train '
                        f'{record["fp_fraction"]:.4f}, val {record.get("val_fp_fraction", -1):.4f}'
                        f', {record["tiles_with_fp"]} of {len(miner.bank)} tiles marked')
            save_report()

        if miner is not None and not mining:
            mine(0, model)

        def on_step(step, m):
            if miner is not None and step % cfg.mine_every == 0 and step < steps:
                mine(step, m)
            if step == cfg.compare_steps and 'surgery' not in compare:
                compare['surgery'] = {'eval': evaluate_sets(m, val_sets)}
                save_report()
            if step % cfg.eval_every == 0 and str(step) not in evals:
                evals[str(step)] = evaluate_sets(m, val_sets)
                logger.line(f'finetune eval step {step}: {_f1_summary(evals[str(step)])}')
                save_report()
        t = time.time()
        losses = run_phase('finetune', model, opt, batch_fn, steps,
                           cfg.finetune_lr, out / 'finetune.ckpt', logger, cfg.power,
                           cfg.checkpoint_every, resume, on_step=on_step,
                           progress=cfg.progress, deadline=deadline)
        m_steps = min(cfg.compare_steps, len(losses))
        if m_steps and 'surgery' in compare:
            compare['surgery']['losses_every_10'] = _every(losses[:m_steps], 10)
            compare['surgery']['first10'] = float(np.mean(losses[:10]))
            compare['surgery']['last20'] = float(np.mean(losses[max(0, m_steps - 20):m_steps]))
        report['finetune'] = {'losses_every_10': _every(losses, 10),
                              'first50': float(np.mean(losses[:50])),
                              'last50': float(np.mean(losses[-50:])),
                              'steps_done': len(losses), 'stopped_early': model.stopped_early,
                              'elapsed_s': model.phase_elapsed, 'wall_s': time.time() - t}
        training = {'recipe': 'synthetic pretrain (7 classes) -> surgery (leaf, flower) -> '
                              'fine-tune on synthetic AppleA portraits',
                    'pretrain_steps': cfg.pretrain_steps, 'finetune_steps': steps,
                    'finetune_steps_done': len(losses),
                    'batch_size': cfg.batch_size, 'seed': cfg.seed,
                    'finetune_portraits': report['finetune_portraits'],
                    'optimizer': 'AdamW', 'lr': f'{cfg.finetune_lr}*(1-i/N)^{cfg.power}',
                    'date': time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}
        if miner is not None:
            training['recipe'] += ' mixed with real flowerless tiles and real-tile composites'
            training['real_data'] = real['summary']
        if init_model is not None:
            training['recipe'] = training['recipe'].replace(
                'synthetic pretrain (7 classes) -> surgery (leaf, flower) -> fine-tune',
                'continued fine-tuning')
            training['continued_from'] = {'path': str(cfg.init),
                                          'training': init_model.training_info}
            training.pop('pretrain_steps')
        net_mod.save_flower_net(model, final_run, training=training)
        save_report()
    model = net_mod.load_flower_net(final_run)
    if miner is not None and cfg.calibrate_fp > 0 and 'calibration' not in model.training_info:
        # after fine-tuning (and in a resumed run whose fine-tuning had ended without it)
        calibration = calibrate_flower_bias(model, miner.bank, cfg.calibrate_fp)
        info = dict(model.training_info)
        info['calibration'] = calibration
        net_mod.save_flower_net(model, final_run, training=info)
        model = net_mod.load_flower_net(final_run)
        report['calibration'] = calibration
        logger.line(f'calibration: flower bias {calibration["bias"]:+.3f}, false positives on '
                    f'the training tiles {calibration["fp_before"]:.4f} -> '
                    f'{calibration["fp_after"]:.4f} (target {cfg.calibrate_fp})')
        save_report()
    report['final_eval'] = evaluate_sets(model, val_sets)
    logger.line(f'final eval: {_f1_summary(report["final_eval"])}')
    if real['negatives_val'] is not None and 'final_negatives_val' not in report:
        val = negative_scores(model, real['negatives_val'])
        report['final_negatives_val'] = {'fp_fraction': float(val['fp_fraction'].mean()),
                                         'by_source': val['by_source']}
        logger.line(f'final real-negative false-positive fraction (val, scale 0.5): '
                    f'{report["final_negatives_val"]["fp_fraction"]:.4f}')
    save_report()

    # surgery vs fresh two-class head, same data and schedule, compare_steps steps
    steps = int(report.get('finetune_steps', cfg.finetune_steps))
    late = deadline is not None and time.time() > deadline
    if late and 'fresh' not in compare:
        compare['skipped'] = 'deadline reached before the fresh-head comparison'
        logger.line('fresh-head comparison skipped: deadline reached')
    if pre_model is not None and cfg.compare_steps > 0 and 'fresh' not in compare \
            and not late and 'surgery' in compare:
        fresh = fresh_head(net_mod.surgery(pre_model, SURGERY_KEEP), cfg.seed)
        opt = make_optimizer(fresh, cfg.finetune_lr, cfg.weight_decay, 1.0,
                             _freeze_blocks(cfg.freeze_blocks, fresh), cfg.classifier_lr_factor)
        losses = run_phase('fresh-head', fresh, opt, batch_fn, steps,
                           cfg.finetune_lr, out / 'fresh.ckpt', logger, cfg.power,
                           cfg.checkpoint_every, resume, stop_at=cfg.compare_steps,
                           progress=cfg.progress)
        compare['fresh'] = {'losses_every_10': _every(losses, 10),
                            'first10': float(np.mean(losses[:10])),
                            'last20': float(np.mean(losses[-20:])),
                            'eval': evaluate_sets(fresh, val_sets)}
        compare['steps'] = cfg.compare_steps
        save_report()
    report['timings']['total_s'] = report['timings'].get('total_s', 0.0) + time.time() - t0
    save_report()
    if final_path is not None:
        final_path = pathlib.Path(final_path)
        final_path.parent.mkdir(parents=True, exist_ok=True)
        final_path.write_bytes(final_run.read_bytes())
        logger.line(f'installed {final_path} ({final_path.stat().st_size / 1e6:.1f} MB)')
    return report


def _finetune_steps(cfg, ckpt_path, model, batch_fn, val_sets, deadline, logger, resume,
                    n_negatives=0):
    """Fine-tuning schedule length N: the configured one, or what fits before ``deadline``.

    With a deadline, six probe steps on a copy of ``model`` time one step (the median of the
    last three: the first steps are 2-3x slower while torch warms up); N is chosen so
    that fine-tuning, the fresh-head comparison and the evaluations end before the deadline
    (at least 100 steps, at most ``cfg.finetune_steps``); ``n_negatives`` real tiles are
    scored at every mining round. A resumed run keeps its N.
    """
    ckpt_path = pathlib.Path(ckpt_path)
    if resume and ckpt_path.is_file():
        return int(torch.load(ckpt_path, map_location='cpu', weights_only=True)['steps'])
    if deadline is None:
        return cfg.finetune_steps
    import copy
    probe = copy.deepcopy(model)
    opt = make_optimizer(probe, cfg.finetune_lr, cfg.weight_decay, 1.0,
                         _freeze_blocks(cfg.freeze_blocks, probe))
    times = []
    for step in range(6):
        t = time.time()
        train_mode(probe)
        x, y = batch_fn(step)
        loss = F.cross_entropy(probe(x), y, ignore_index=IGNORE)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        times.append(time.time() - t)
    del probe, opt
    t_step = float(np.median(times[3:])) * 1.1
    n_val = sum(len(v) for v in val_sets.values())
    # one evaluation scores ~15 portraits per scene; inference ≈ 1/2.5 of a training step
    per_eval = n_val * 15 * t_step / cfg.batch_size / 2.5
    compare_steps = 0 if cfg.init else cfg.compare_steps  # a continued run has no comparison
    left = deadline - time.time() - compare_steps * t_step - 3 * per_eval - 60.0
    # a mining round scores every real tile as one portrait (plus the val tiles)
    per_mine = 1.3 * n_negatives * t_step / cfg.batch_size / 2.5
    steps = left / (t_step + per_eval / cfg.eval_every + per_mine / cfg.mine_every)
    steps = int(max(min(100, cfg.finetune_steps), min(cfg.finetune_steps, steps)))
    logger.line(f'finetune: {t_step:.2f} s/step measured, {left / 60:.1f} min left for '
                f'fine-tuning -> N = {steps} steps')
    return steps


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


def _real_sources(cfg, fine_bank, logger, labelled_photos=True):
    """Load the real tiles, the validation tiles and the blossom cut-outs of ``cfg``.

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


def _every(values, k):
    return [round(float(np.mean(values[i:i + k])), 5) for i in range(0, len(values), k)]


def _f1_summary(evals):
    return ', '.join(f'{name} F1@{t} {v["f1"]:.3f}' for name, ts in evals.items()
                     for t, v in ts.items())


def _mean_activations(model, val_sets):
    """Mean logit of each class of ``model`` over the first AppleA validation scene."""
    folders = val_sets.get('AppleA') or next(iter(val_sets.values()))
    image, _, _ = read_scene(folders[0])
    x = net_mod.normalise_batch(image[None, :PORTRAIT_SIZE, :PORTRAIT_SIZE])
    logits = model(x)[0]
    return {name: float(logits[i].mean()) for i, name in enumerate(model.class_names)}
