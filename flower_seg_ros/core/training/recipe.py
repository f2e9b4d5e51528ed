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
    calibrate_flower_bias, negative_scores, thresholded_f1)
from flower_seg_ros.core.training.loop import (
    IGNORE, Logger, make_optimizer, run_phase, train_mode)
from flower_seg_ros.core.training.real_data import real_sources
from flower_seg_ros.core.training.scenes import (
    APPLEA_NET_SHAPE, read_scene, render_cache, scene_net_shape, SceneBank)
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
    small_blossom_weight: float = 1.0  # fine-tuning loss: small blossoms' pixels up to this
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
    run = _Run(cfg, resume, logger)
    pre_jobs, fine_jobs, val_sets = _render_scenes(cfg, run)
    init_model, pre_model = _pretrain(cfg, run, pre_jobs, val_sets)
    fine_bank, real, batch_fn = _finetune_data(cfg, run, fine_jobs)
    final_run = run.out / 'flower_net.pt'
    if not (final_run.is_file() and resume):
        model = init_model if init_model is not None else net_mod.surgery(pre_model, SURGERY_KEEP)
        _finetune(cfg, run, model, batch_fn, val_sets, real, init_model, final_run)
    model = _calibrate(cfg, run, net_mod.load_flower_net(final_run), real['miner'], final_run)
    _final_eval(run, model, val_sets, real['negatives_val'])
    _compare_fresh_head(cfg, run, pre_model, batch_fn, val_sets)
    run.report['timings']['total_s'] = (run.report['timings'].get('total_s', 0.0)
                                        + time.time() - run.t0)
    run.save()
    if final_path is not None:
        final_path = pathlib.Path(final_path)
        final_path.parent.mkdir(parents=True, exist_ok=True)
        final_path.write_bytes(final_run.read_bytes())
        run.logger.line(f'installed {final_path} ({final_path.stat().st_size / 1e6:.1f} MB)')
    return run.report


class _Run:
    """What the steps of :func:`run_recipe` share: the folder, the logger and the report."""

    def __init__(self, cfg, resume, logger):
        self.out = pathlib.Path(cfg.out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.logger = logger or Logger(self.out, echo=not cfg.progress)
        self.resume = resume
        self.deadline = cfg.deadline or None
        torch.set_num_threads(cfg.threads or net_mod.default_num_threads())
        cv2.setNumThreads(1)
        torch.manual_seed(cfg.seed)
        self.report_path = self.out / 'report.json'
        self.report = (json.loads(self.report_path.read_text())
                       if resume and self.report_path.is_file() else {})
        self.report['config'] = {k: (list(v) if isinstance(v, tuple) else v)
                                 for k, v in asdict(cfg).items()}
        self.report.setdefault('timings', {})
        self.compare = self.report.setdefault('compare', {})
        self.t0 = time.time()

    def save(self):
        self.report_path.write_text(json.dumps(self.report, indent=1))


def _render_scenes(cfg, run):
    """Render (or find cached) the scenes; return the pretraining, fine-tuning and val sets."""
    pre_jobs, fine_jobs, val_jobs = _scene_jobs(cfg, run.out / 'cache')
    if cfg.init:
        pre_jobs = []
    all_jobs = pre_jobs + fine_jobs + [j for v in val_jobs.values() for j in v]
    run.logger.line(f'rendering {len(all_jobs)} scenes (cached ones are skipped)')
    render_cache(all_jobs, workers=cfg.render_workers, progress=cfg.progress)
    run.report['timings'].setdefault('render_s', time.time() - run.t0)
    val_sets = {k: [pathlib.Path(j[4]) for j in v] for k, v in val_jobs.items()}
    run.save()
    return pre_jobs, fine_jobs, val_sets


def _pretrain(cfg, run, pre_jobs, val_sets):
    """Pretrain on multi-class scenes (a), or load ``cfg.init``; return ``(init, pretrained)``."""
    from flower_seg_ros.core.synthetic import SCENE_CLASSES

    if cfg.init:
        init_model = net_mod.load_flower_net(cfg.init)
        if init_model.num_classes != 2:
            raise ValueError(f'init: {cfg.init} has {init_model.num_classes} classes; '
                             'continuing the fine-tuning needs a two-branch network')
        return init_model, None
    pre_path = run.out / 'pretrain.pt'
    if pre_path.is_file() and run.resume:
        pre_model = net_mod.load_flower_net(pre_path)
    else:
        bank = SceneBank([j[4] for j in pre_jobs])
        pre_model = net_mod.build_flower_net(num_classes=len(SCENE_CLASSES),
                                             class_names=SCENE_CLASSES, encoder=cfg.encoder)
        opt = make_optimizer(pre_model, cfg.pretrain_lr, cfg.weight_decay,
                             cfg.encoder_lr_factor, _freeze_blocks(cfg.freeze_blocks, pre_model))
        t = time.time()
        losses = run_phase('pretrain', pre_model, opt,
                           pretrain_batches(bank, cfg.batch_size, cfg.pretrain_crop, cfg.seed,
                                            cfg.augment, SCENE_CLASSES.index('flower')),
                           cfg.pretrain_steps, cfg.pretrain_lr, run.out / 'pretrain.ckpt',
                           run.logger, cfg.power, cfg.checkpoint_every, run.resume,
                           progress=cfg.progress)
        run.report['pretrain'] = {'losses_every_10': _every(losses, 10),
                                  'first50': float(np.mean(losses[:50])),
                                  'last50': float(np.mean(losses[-50:])),
                                  'elapsed_s': pre_model.phase_elapsed, 'wall_s': time.time() - t}
        net_mod.save_flower_net(pre_model, pre_path, half=False,
                                training={'phase': 'pretrain', 'steps': cfg.pretrain_steps})
        del bank
        run.save()
    pre_model.eval()
    with torch.no_grad():
        run.report['pretrain_flower_leaf_activation'] = _mean_activations(pre_model, val_sets)
    return None, pre_model


def _finetune_data(cfg, run, fine_jobs):
    """Load the fine-tuning scenes and the real data; return ``(bank, real, batch_fn)``."""
    from flower_seg_ros.core.synthetic import SCENE_CLASSES

    fine_bank = SceneBank([j[4] for j in fine_jobs])
    index = portrait_index(fine_bank.flowers, size=cfg.portrait_size)
    run.report['finetune_portraits'] = {'total': int(len(index)),
                                        'with_flowers': int(index[:, 5].sum()),
                                        'mirrored': int((index[:, 4] > 0).sum())}
    real = real_sources(cfg, fine_bank, run.logger)
    run.report['real_data'] = real['summary']
    if real['miner'] is None:
        return fine_bank, real, portrait_batches(fine_bank, index, cfg.batch_size, cfg.seed,
                                                 cfg.augment, size=cfg.portrait_size)
    batch_fn = mixed_batches(
        fine_bank, index, cfg.batch_size, cfg.seed, real['negatives'], real['cutout_sets'],
        miner=real['miner'], mix=tuple(cfg.mix), augment=cfg.augment, size=cfg.portrait_size,
        labelled=real['labelled'],
        real_background=cfg.real_background, distractors=cfg.distractors,
        looks=tuple(cfg.looks), sky_clusters=cfg.sky_clusters, sunlit=cfg.sunlit,
        background_classes=[SCENE_CLASSES.index('sky'), SCENE_CLASSES.index('ground')])
    return fine_bank, real, batch_fn


def _finetune(cfg, run, model, batch_fn, val_sets, real, init_model, final_run):
    """Fine-tune the two-branch ``model`` (b, c), mining and evaluating; save ``final_run``."""
    report, miner = run.report, real['miner']
    opt = make_optimizer(model, cfg.finetune_lr, cfg.weight_decay, 1.0,
                         _freeze_blocks(cfg.freeze_blocks, model), cfg.classifier_lr_factor)
    evals = report.setdefault('finetune_evals', {})
    steps = _finetune_steps(cfg, run.out / 'finetune.ckpt', model, batch_fn, val_sets,
                            run.deadline, run.logger, run.resume,
                            n_negatives=len(miner.bank) if miner is not None else 0)
    report['finetune_steps'] = steps
    mine = _miner_rounds(run, miner, real['negatives_val'])

    def on_step(step, m):
        if miner is not None and step % cfg.mine_every == 0 and step < steps:
            mine(step, m)
        if step == cfg.compare_steps and 'surgery' not in run.compare:
            run.compare['surgery'] = {'eval': thresholded_f1(m, val_sets)}
            run.save()
        if step % cfg.eval_every == 0 and str(step) not in evals:
            evals[str(step)] = thresholded_f1(m, val_sets)
            run.logger.line(f'finetune eval step {step}: {_f1_summary(evals[str(step)])}')
            run.save()

    if miner is not None and not report['mining']:
        mine(0, model)
    t = time.time()
    losses = run_phase('finetune', model, opt, batch_fn, steps,
                       cfg.finetune_lr, run.out / 'finetune.ckpt', run.logger, cfg.power,
                       cfg.checkpoint_every, run.resume, on_step=on_step,
                       progress=cfg.progress, deadline=run.deadline,
                       small_blossom_weight=cfg.small_blossom_weight)
    m_steps = min(cfg.compare_steps, len(losses))
    if m_steps and 'surgery' in run.compare:
        run.compare['surgery']['losses_every_10'] = _every(losses[:m_steps], 10)
        run.compare['surgery']['first10'] = float(np.mean(losses[:10]))
        run.compare['surgery']['last20'] = float(np.mean(losses[max(0, m_steps - 20):m_steps]))
    report['finetune'] = {'losses_every_10': _every(losses, 10),
                          'first50': float(np.mean(losses[:50])),
                          'last50': float(np.mean(losses[-50:])),
                          'steps_done': len(losses), 'stopped_early': model.stopped_early,
                          'elapsed_s': model.phase_elapsed, 'wall_s': time.time() - t}
    net_mod.save_flower_net(model, final_run, training=_training_info(
        cfg, report, steps, len(losses), miner is not None, init_model))
    run.save()


def _miner_rounds(run, miner, negatives_val):
    """Return ``mine(step, model)``: a hard-negative mining round, recorded and saved."""
    mining = run.report.setdefault('mining', [])
    miner_path = run.out / 'miner.json'
    if miner is not None and run.resume and miner_path.is_file():
        miner.load_state(json.loads(miner_path.read_text()))
        mining[:] = miner.history

    def mine(step, m):
        if any(r.get('step') == step for r in mining):
            return                          # done before the run was stopped and resumed
        record = miner.mine(m, step)
        if negatives_val is not None:
            val = negative_scores(m, negatives_val, miner.scale, miner.threshold)
            record['val_fp_fraction'] = float(val['fp_fraction'].mean())
            record['val_by_source'] = val['by_source']
        mining.append(record)
        miner_path.write_text(json.dumps(miner.state()))
        run.logger.line(f'mining at step {step}: false-positive fraction train '
                        f'{record["fp_fraction"]:.4f}, val '
                        f'{record.get("val_fp_fraction", -1):.4f}, {record["tiles_with_fp"]} '
                        f'of {len(miner.bank)} tiles marked')
        run.save()
    return mine


def _training_info(cfg, report, steps, steps_done, with_real, init_model):
    """Return the ``training`` entry of the fine-tuned weights file."""
    training = {'recipe': 'synthetic pretrain (7 classes) -> surgery (leaf, flower) -> '
                          'fine-tune on synthetic AppleA portraits',
                'pretrain_steps': cfg.pretrain_steps, 'finetune_steps': steps,
                'finetune_steps_done': steps_done,
                'batch_size': cfg.batch_size, 'seed': cfg.seed,
                'finetune_portraits': report['finetune_portraits'],
                'optimizer': 'AdamW', 'lr': f'{cfg.finetune_lr}*(1-i/N)^{cfg.power}',
                'small_blossom_weight': cfg.small_blossom_weight,
                'date': time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}
    if with_real:
        training['recipe'] += ' mixed with real flowerless tiles and real-tile composites'
        training['real_data'] = report['real_data']
    if init_model is not None:
        training['recipe'] = training['recipe'].replace(
            'synthetic pretrain (7 classes) -> surgery (leaf, flower) -> fine-tune',
            'continued fine-tuning')
        training['continued_from'] = {'path': str(cfg.init),
                                      'training': init_model.training_info}
        training.pop('pretrain_steps')
    return training


def _calibrate(cfg, run, model, miner, final_run):
    """Calibrate the flower bias on the real tiles (d), once; return the model to evaluate."""
    # After fine-tuning (and in a resumed run whose fine-tuning had ended without it).
    if miner is None or cfg.calibrate_fp <= 0 or 'calibration' in model.training_info:
        return model
    calibration = calibrate_flower_bias(model, miner.bank, cfg.calibrate_fp)
    info = dict(model.training_info)
    info['calibration'] = calibration
    net_mod.save_flower_net(model, final_run, training=info)
    run.report['calibration'] = calibration
    run.logger.line(f'calibration: flower bias {calibration["bias"]:+.3f}, false positives on '
                    f'the training tiles {calibration["fp_before"]:.4f} -> '
                    f'{calibration["fp_after"]:.4f} (target {cfg.calibrate_fp})')
    run.save()
    return net_mod.load_flower_net(final_run)


def _final_eval(run, model, val_sets, negatives_val):
    """Measure the final F1 on the synthetic sets and false positives on the real val tiles."""
    report = run.report
    report['final_eval'] = thresholded_f1(model, val_sets)
    run.logger.line(f'final eval: {_f1_summary(report["final_eval"])}')
    if negatives_val is not None and 'final_negatives_val' not in report:
        val = negative_scores(model, negatives_val)
        report['final_negatives_val'] = {'fp_fraction': float(val['fp_fraction'].mean()),
                                         'by_source': val['by_source']}
        run.logger.line(f'final real-negative false-positive fraction (val, scale 0.5): '
                        f'{report["final_negatives_val"]["fp_fraction"]:.4f}')
    run.save()


def _compare_fresh_head(cfg, run, pre_model, batch_fn, val_sets):
    """Compare surgery with a fresh two-class head: same data, ``cfg.compare_steps`` steps."""
    compare = run.compare
    steps = int(run.report.get('finetune_steps', cfg.finetune_steps))
    late = run.deadline is not None and time.time() > run.deadline
    if late and 'fresh' not in compare:
        compare['skipped'] = 'deadline reached before the fresh-head comparison'
        run.logger.line('fresh-head comparison skipped: deadline reached')
    if pre_model is None or cfg.compare_steps <= 0 or 'fresh' in compare or late \
            or 'surgery' not in compare:
        return
    fresh = fresh_head(net_mod.surgery(pre_model, SURGERY_KEEP), cfg.seed)
    opt = make_optimizer(fresh, cfg.finetune_lr, cfg.weight_decay, 1.0,
                         _freeze_blocks(cfg.freeze_blocks, fresh), cfg.classifier_lr_factor)
    losses = run_phase('fresh-head', fresh, opt, batch_fn, steps,
                       cfg.finetune_lr, run.out / 'fresh.ckpt', run.logger, cfg.power,
                       cfg.checkpoint_every, run.resume, stop_at=cfg.compare_steps,
                       progress=cfg.progress)
    compare['fresh'] = {'losses_every_10': _every(losses, 10),
                        'first10': float(np.mean(losses[:10])),
                        'last20': float(np.mean(losses[-20:])),
                        'eval': thresholded_f1(fresh, val_sets)}
    compare['steps'] = cfg.compare_steps
    run.save()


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
