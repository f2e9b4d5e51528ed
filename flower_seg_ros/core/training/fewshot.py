"""Few-shot fine-tuning on a grower's own photographs (``flower-seg train --data DIR``).

Starts from two-branch weights (``RecipeConfig.init``, default the shipped ones) and continues
the recipe's fine-tuning with the recipe's own batches (:func:`~.batches.mixed_batches`), in
the shares ``RecipeConfig.mix``: portraits of a few rendered scenes, flowerless real tiles,
blossoms pasted onto real tiles, and crops of the user's photographs -- fully labelled (a
mask) or partly (freehand traces; the untraced pixels are ``IGNORE`` and left out of the
loss). The rendered and real shares keep what the network knew while it learns the orchard;
then, as in the recipe, the flower bias is calibrated on the real tiles
(:func:`~.evaluation.calibrate_flower_bias`) so that τ0 keeps its meaning.

**Held-out check.** Before the final run on every photograph, ``check_runs`` runs each hold
out ``holdout`` photographs (leave-one-out by default), train on the rest with the same
schedule, and score the held-out ones with the pipeline before (the starting weights) and
after (:func:`~.evaluation.labelled_photo_scores`): the F1 to expect on the orchard's other
photographs, which a model scored on its own training photographs would not tell.

**Budget.** ``minutes`` bounds the whole command: the schedule length N comes from a timed
probe so that every run fits its share, and each run stops cleanly at its share and still
writes its weights (the last run the final ones).

The result is ``OUT/flower_net.pt`` (the node loads it with ``model_path``) and its model card
``OUT/flower_net.card.json`` + ``OUT/flower_net.card.md``: base weights, photographs, steps,
minutes, the check's F1 before and after.
"""

import json
import pathlib
import sys
import time

import cv2
from flower_seg_ros.core import network as net_mod
from flower_seg_ros.core.metrics import Confusion, segmentation_scores
from flower_seg_ros.core.training.batches import mixed_batches
from flower_seg_ros.core.training.crops import portrait_index
from flower_seg_ros.core.training.evaluation import calibrate_flower_bias, labelled_photo_scores
from flower_seg_ros.core.training.loop import Logger, make_optimizer, run_phase
from flower_seg_ros.core.training.real_data import real_sources
from flower_seg_ros.core.training.recipe import (
    _finetune_steps, _freeze_blocks, _scene_jobs, RecipeConfig)
from flower_seg_ros.core.training.scenes import render_cache, SceneBank
from flower_seg_ros.core.training.sources import load_labelled_bank
from flower_seg_ros.core.validation import check_int
import numpy as np
import torch

#: Batch shares (rendered, negatives, composites, the user's photographs) of a few-shot run.
FEW_SHOT_MIX = (0.25, 0.125, 0.125, 0.5)
#: Rendered scenes of a few-shot run (the recipe's first ones, so its render cache serves).
FEW_SHOT_SCENES = 8


def few_shot_config(**changes):
    """Return the :class:`RecipeConfig` of a few-shot run: the recipe's, with these defaults.

    500 steps, :data:`FEW_SHOT_MIX`, :data:`FEW_SHOT_SCENES` rendered scenes, 100 real tiles
    per source, no validation tiles or mining rounds (the check measures the user's photos).
    """
    base = {'out_dir': 'runs/fewshot', 'finetune_steps': 500, 'mix': FEW_SHOT_MIX,
            'finetune_scenes': FEW_SHOT_SCENES, 'negatives_per_source': 100,
            'negatives_val': 'none', 'pretrain_scenes': 0, 'val_scenes': 0, 'compare_steps': 0}
    base.update(changes)
    return RecipeConfig(**base)


def copy_weights(final, final_path=None):
    """Copy the run's ``final`` weights to ``final_path`` (folders made) when it is given.

    Returns the paths that hold the weights now (``final`` first); each gets its card.
    """
    written = [pathlib.Path(final)]
    if final_path is not None:
        final_path = pathlib.Path(final_path)
        final_path.parent.mkdir(parents=True, exist_ok=True)
        final_path.write_bytes(written[0].read_bytes())
        written.append(final_path)
    return written


def holdout_folds(order, check_runs, holdout):
    """Held-out photographs of each check run: disjoint blocks of ``holdout`` from ``order``.

    At most ``len(order) // holdout`` runs, and none when fewer than ``holdout + 1``
    photographs are left to train on.
    """
    check_runs = check_int(check_runs, 'check_runs', 0)
    holdout = check_int(holdout, 'holdout', 1)
    runs = min(check_runs, len(order) // holdout) if len(order) > holdout else 0
    return [list(order[k * holdout:(k + 1) * holdout]) for k in range(runs)]


def _pooled(entries, key):
    """Dataset scores from the per-photograph confusions ``key`` of several checks."""
    conf = sum((Confusion(e[key]['tp'], e[key]['fp'], e[key]['fn'], 0) for e in entries),
               Confusion())
    return {k: float(v) for k, v in segmentation_scores(conf).items()}


def _say(logger, text):
    """Log ``text`` and show it on stderr even while progress bars run."""
    logger.line(text)
    if not logger.echo:
        print(text, file=sys.stderr, flush=True)


def finetune_few_shot(samples, cfg, scale=None, minutes=0.0, check_runs=1, holdout=1,
                      tau0=0.3, final_path=None, resume=True, labelled_anywhere=0.5,
                      command=''):
    """Fine-tune on a user's labelled photographs mixed with the recipe's data; check; card.

    Args:
        samples: ``datasets.Sample`` list (unlabelled ones and files that cannot serve are
            skipped and listed in the report).
        cfg: a :class:`RecipeConfig` (see :func:`few_shot_config`): ``init``, steps, LR,
            batch, mix, rendered scenes, real tiles, calibration, ``out_dir``.
        scale: image-to-network scale of the photographs (None: 0.25 from 4000 px, else 0.5).
        minutes: budget of the whole call (0: none); see the module docstring.
        check_runs, holdout: the held-out check (0 runs: none).
        tau0: threshold of the check's F1 (the pipeline's default 0.3).
        final_path: also write the weights (and their card) there.
        labelled_anywhere: share of the photograph crops centred on any labelled pixel
            rather than on a blossom.

    Returns the report dict (also the card, ``OUT/flower_net.card.json``).
    """
    started = time.time()
    if minutes < 0:
        raise ValueError(f'minutes: must be ≥ 0, got {minutes}')
    deadline = started + 60.0 * minutes if minutes else None
    out = pathlib.Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    logger = Logger(out, echo=not cfg.progress)
    torch.set_num_threads(cfg.threads or net_mod.default_num_threads())
    cv2.setNumThreads(1)
    torch.manual_seed(cfg.seed)
    init_path = pathlib.Path(cfg.init) if cfg.init else net_mod.default_model_path()
    base = net_mod.load_flower_net(init_path)
    if base.num_classes != 2:
        raise ValueError(f'init: {init_path} has {base.num_classes} classes; few-shot '
                         'fine-tuning needs a two-branch network')
    if cfg.finetune_scenes < 1:
        raise ValueError('finetune_scenes: few-shot batches need at least one rendered scene')
    bank = load_labelled_bank(samples, scale, cfg.progress)
    for path, reason in bank.skipped:
        _say(logger, f'skipped {path}: {reason}')
    photos = bank.samples
    _say(logger, f'{len(photos)} labelled photographs ('
         f'{sum(p.status == "labelled" for p in photos)} fully, '
         f'{sum(p.status == "partly labelled" for p in photos)} partly); base weights '
         f'{init_path}')

    # the recipe's data, shared by every run: rendered scenes, real tiles, cut-outs
    jobs = _scene_jobs(cfg, out / 'cache')[1]
    render_cache(jobs, workers=cfg.render_workers, progress=cfg.progress)
    scenes = SceneBank([j[4] for j in jobs])
    index = portrait_index(scenes.flowers, size=cfg.portrait_size)
    real = real_sources(cfg, scenes, logger, labelled_photos=False)
    from flower_seg_ros.core.synthetic import SCENE_CLASSES

    def batches(train):
        labelled = SceneBank.from_arrays([bank.images[i] for i in train],
                                         [bank.flowers[i] for i in train])
        return mixed_batches(
            scenes, index, cfg.batch_size, cfg.seed, real['negatives'], real['cutout_sets'],
            miner=real['miner'], mix=tuple(cfg.mix), augment=cfg.augment,
            size=cfg.portrait_size, real_background=cfg.real_background,
            background_classes=[SCENE_CLASSES.index('sky'), SCENE_CLASSES.index('ground')],
            labelled=labelled, labelled_anywhere=labelled_anywhere,
            distractors=cfg.distractors, looks=tuple(cfg.looks),
            sky_clusters=cfg.sky_clusters, sunlit=cfg.sunlit)

    # fully labelled photographs are held out first: their F1 covers every pixel
    order = sorted(range(len(photos)), key=lambda i: photos[i].status != 'labelled')
    folds = holdout_folds(order, check_runs, holdout)
    if check_runs and not folds:
        _say(logger, f'held-out check skipped: it needs more than {holdout} labelled '
                     'photograph(s)')
    runs = [(f'check_{k}', held) for k, held in enumerate(folds)] + [('final', [])]
    report_path = out / 'report.json'
    report = {'started': time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime(started)),
              'checks': []}
    steps = None
    after_work = 0.0                       # measured seconds of calibration + scoring per run
    for k, (name, held) in enumerate(runs):
        train = [i for i in range(len(photos)) if i not in held]
        batch_fn = batches(train)
        run_deadline = None
        if deadline is not None:
            share = (deadline - time.time()) / (len(runs) - k)
            reserve = after_work or 0.1 * share
            run_deadline = time.time() + max(0.0, share - reserve)
        if steps is None:
            steps = _finetune_steps(cfg, out / runs[0][0] / 'finetune.ckpt', base, batch_fn,
                                    {}, run_deadline, logger, resume)
        held_samples = [photos[i] for i in held]
        before = None
        if held_samples:
            before = labelled_photo_scores(base, held_samples, scale, (tau0,))
        model, info = _train_run(name, out / name, init_path, batch_fn, steps, cfg,
                                 run_deadline, real, logger, resume)
        t_after = time.time()
        if held_samples:
            after = labelled_photo_scores(model, held_samples, scale, (tau0,))
            check = {'held_out': [p.name for p in held_samples], 'steps_done': info['steps_done'],
                     'before': before, 'after': after}
            report['checks'].append(check)
            t = f'{tau0:g}'
            _say(logger, f'check {k + 1}/{len(folds)}: held out {", ".join(check["held_out"])}: '
                         f'F1 CNN+RGR {before["rgr"][t]["f1"]:.3f} -> {after["rgr"][t]["f1"]:.3f}'
                         f', CNN fg>{t} {before["cnn"][t]["f1"]:.3f} -> '
                         f'{after["cnn"][t]["f1"]:.3f}')
        after_work = (time.time() - t_after) + info.get('calibration_s', 0.0)
        report_path.write_text(json.dumps(report, indent=1))

    t = f'{tau0:g}'
    if report['checks']:
        before_photos = [e for c in report['checks'] for e in c['before']['photos']]
        after_photos = [e for c in report['checks'] for e in c['after']['photos']]
        report['check'] = {
            'tau0': tau0, 'holdout': holdout, 'runs': len(report['checks']),
            'f1_before': {m: _pooled(before_photos, f'{m}@{t}')['f1'] for m in ('cnn', 'rgr')},
            'f1_after': {m: _pooled(after_photos, f'{m}@{t}')['f1'] for m in ('cnn', 'rgr')},
            'measured_on': 'the held-out photographs of every check run, TP/FP/FN summed; '
                           'only labelled pixels count (traced pixels of a partly labelled '
                           'photograph)'}
        c = report['check']
        _say(logger, f'held-out check ({c["runs"]} run(s), {holdout} photograph(s) held out '
                     f'each): F1 CNN+RGR {c["f1_before"]["rgr"]:.3f} -> '
                     f'{c["f1_after"]["rgr"]:.3f}, CNN fg>{t} {c["f1_before"]["cnn"]:.3f} -> '
                     f'{c["f1_after"]["cnn"]:.3f}')
    final = out / 'flower_net.pt'
    final.write_bytes((out / 'final' / 'flower_net.pt').read_bytes())
    card = _card(report, info, cfg, init_path, base, bank, photos, scale, steps, minutes,
                 started, final, real, command)
    written = copy_weights(final, final_path)
    for path in written:
        write_card(card, path)
    _say(logger, f'wrote {", ".join(str(p) for p in written)} ({info["steps_done"]}/{steps} '
                 f'steps, {card["minutes"]:.1f} min) and the model card beside')
    report_path.write_text(json.dumps(report, indent=1))
    return card


def finished_run(weights, record, steps, logger, name):
    """Return ``(model, info)`` of a run that finished at ``weights``, else None.

    Finished: the file loads and its training record ``record`` says ``steps`` steps (a
    run of another length is not this one). Says so in the log as ``<name>: reusing``.
    """
    if not pathlib.Path(weights).is_file():
        return None
    model = net_mod.load_flower_net(weights)
    info = model.training_info.get(record)
    if not info or info.get('steps') != steps:
        return None
    logger.line(f'{name}: reusing {weights}')
    return model, info


def _train_run(name, run_dir, init_path, batch_fn, steps, cfg, deadline, real, logger, resume):
    """One fine-tuning run from ``init_path``; a finished run (weights on disk) is reused."""
    weights = run_dir / 'flower_net.pt'
    finished = finished_run(weights, 'few_shot_run', steps, logger, name) if resume else None
    if finished:
        return finished
    run_dir.mkdir(parents=True, exist_ok=True)
    model = net_mod.load_flower_net(init_path)
    opt = make_optimizer(model, cfg.finetune_lr, cfg.weight_decay, 1.0,
                         _freeze_blocks(cfg.freeze_blocks, model), cfg.classifier_lr_factor)
    t = time.time()
    losses = run_phase(name, model, opt, batch_fn, steps, cfg.finetune_lr,
                       run_dir / 'finetune.ckpt', logger, cfg.power, cfg.checkpoint_every,
                       resume, progress=cfg.progress, deadline=deadline,
                       small_blossom_weight=cfg.small_blossom_weight)
    info = {'steps': steps, 'steps_done': len(losses), 'stopped_early': model.stopped_early,
            'first10': float(np.mean(losses[:10])), 'last10': float(np.mean(losses[-10:])),
            'train_s': time.time() - t, 'elapsed_s': model.phase_elapsed}
    if real['miner'] is not None and cfg.calibrate_fp > 0:
        t = time.time()
        info['calibration'] = calibrate_flower_bias(model, real['negatives'], cfg.calibrate_fp)
        info['calibration_s'] = time.time() - t
    training = dict(model.training_info)
    training['few_shot_run'] = info
    net_mod.save_flower_net(model, weights, training=training)
    return net_mod.load_flower_net(weights), info


def _card(report, info, cfg, init_path, base, bank, photos, scale, steps, minutes, started,
          final, real, command):
    """Return the model card of the final weights (also stored in their ``training`` entry)."""
    card = {
        'kind': 'few-shot fine-tuning on labelled photographs (flower-seg train --data)',
        'date': time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime()),
        'command': command,
        'base_weights': {'path': str(init_path), 'sha256': net_mod.model_file_sha256(init_path),
                         'recipe': base.training_info.get('recipe', '')},
        'photos': [{'name': p.name, 'path': str(p.image_path), 'status': p.status}
                   for p in photos],
        'skipped': [{'path': p, 'reason': r} for p, r in bank.skipped],
        'scale': scale if scale is not None else 'auto (0.25 from 4000 px wide, else 0.5)',
        'steps': steps, 'steps_done': info['steps_done'],
        'stopped_early': info['stopped_early'],
        'minutes_budget': minutes or None, 'minutes': (time.time() - started) / 60.0,
        'batch_size': cfg.batch_size, 'lr': f'{cfg.finetune_lr}*(1-i/N)^{cfg.power}',
        'seed': cfg.seed, 'small_blossom_weight': cfg.small_blossom_weight,
        'mix': {'rendered': cfg.mix[0], 'negatives': cfg.mix[1], 'composites': cfg.mix[2],
                'photos': cfg.mix[3]},
        'rendered_scenes': cfg.finetune_scenes, 'real_data': real['summary'],
        'calibration': info.get('calibration'),
        'check': report.get('check'),
        'checks': [{'held_out': c['held_out'],
                    'f1_before': {m: c['before'][m] for m in ('cnn', 'rgr')},
                    'f1_after': {m: c['after'][m] for m in ('cnn', 'rgr')}}
                   for c in report['checks']],
    }
    model = net_mod.load_flower_net(final)
    training = dict(model.training_info)
    training['few_shot'] = {k: v for k, v in card.items() if k != 'real_data'}
    training['recipe'] = 'few-shot fine-tuning of ' + str(init_path)
    net_mod.save_flower_net(model, final, training=training)
    card['weights_sha256'] = net_mod.model_file_sha256(final)
    return card


def card_paths(weights):
    """Return the model card files beside ``weights``: ``(NAME.card.json, NAME.card.md)``."""
    weights = pathlib.Path(weights)
    stem = weights.name[:-len(weights.suffix)] if weights.suffix else weights.name
    return weights.with_name(stem + '.card.json'), weights.with_name(stem + '.card.md')


def write_card(card, weights):
    """Write ``card`` beside ``weights`` as JSON and as a short markdown page."""
    json_path, md_path = card_paths(weights)
    json_path.write_text(json.dumps(card, indent=1))
    lines = [f'# Model card: {pathlib.Path(weights).name}', '',
             f'{card["kind"]}, {card["date"]}.', '',
             f'- Base weights: `{card["base_weights"]["path"]}` '
             f'(sha256 {card["base_weights"]["sha256"][:12]}…)',
             f'- Photographs: {len(card["photos"])} ('
             + ', '.join(f'{p["name"]} {p["status"]}' for p in card['photos']) + ')',
             f'- Skipped: {len(card["skipped"])}' + ''.join(
                 f'\n  - `{s["path"]}`: {s["reason"]}' for s in card['skipped']),
             f'- Steps: {card["steps_done"]} of {card["steps"]}'
             + (' (stopped by the budget)' if card['stopped_early'] else '')
             + f', batch {card["batch_size"]}, LR {card["lr"]}, seed {card["seed"]}',
             f'- Minutes: {card["minutes"]:.1f}'
             + (f' (budget {card["minutes_budget"]:g})' if card['minutes_budget'] else ''),
             '- Batch shares: ' + ', '.join(f'{k} {v:g}' for k, v in card['mix'].items()),
             f'- Calibration: {json.dumps(card["calibration"])}']
    check = card.get('check')
    if check:
        lines += ['', f'## Held-out check (τ0 {check["tau0"]:g})', '',
                  f'{check["runs"]} run(s), {check["holdout"]} photograph(s) held out each; '
                  f'{check["measured_on"]}.', '',
                  '| | F1 before | F1 after |', '|---|---|---|',
                  f'| CNN + RGR | {100 * check["f1_before"]["rgr"]:.1f} % | '
                  f'{100 * check["f1_after"]["rgr"]:.1f} % |',
                  f'| CNN (fg > τ0) | {100 * check["f1_before"]["cnn"]:.1f} % | '
                  f'{100 * check["f1_after"]["cnn"]:.1f} % |']
    else:
        lines += ['', 'No held-out check (too few labelled photographs, or --check-runs 0).']
    md_path.write_text('\n'.join(lines) + '\n')
    return json_path, md_path
