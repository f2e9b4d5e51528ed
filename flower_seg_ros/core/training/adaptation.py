"""Zero-label adaptation to a new orchard (``flower-seg adapt``): iterative self-training.

A drive through the grower's orchard records thousands of unlabelled frames; the network was
trained on other orchards. :func:`adapt_to_orchard` teaches it the new one without a label,
the way self-training does it in domain adaptation (class-balanced pseudo-labels, Zou et al.,
ECCV 2018; consistency under flips and colour changes, FixMatch, Sohn et al. 2020):

1. **Teacher views** (:func:`teacher_views`): the current weights score every photograph at
   network resolution as it is, mirrored and with another exposure (optionally also enlarged
   1.5 times, the ``'finer'`` view, where blossoms too small at that scale show); the views'
   flower probabilities are averaged (``mean``) and their extremes kept (``low``, ``high``).
2. **Pseudo-labels** (:func:`pseudo_labels`), per pixel, ``IGNORE`` unless sure:
   *flower* where the mean probability passes the operating point τ0 and lies in the most
   confident ``flower_keep`` share of the pixels that do (a class-balanced threshold, taken
   over all the photographs), eroded by one pixel (blossom outlines are the least sure);
   *background* where no view gives more than ``background_below``, farther than
   ``margin`` network pixels from anything the teacher marks at ``near``, and not pale
   (bright, colourless pixels may be the sunlit blossoms the teacher misses: left out of the
   loss, not taught as background).
3. **Student** (:func:`~flower_seg_ros.core.training.batches.mixed_batches`): the recipe's
   batches with the photographs as the labelled share (:data:`ADAPT_MIX`): rendered
   portraits, flowerless real tiles and blossoms pasted on real tiles stay in every batch, so
   the network can drift neither into "everything is flower" nor into "nothing is"; the
   photograph crops get the recipe's random scales, mirrors and colour augmentation.
4. **Operating point**: after each round the flower score is recalibrated on the flowerless
   real tiles to the share of false pixels the base weights were calibrated to
   (:func:`~flower_seg_ros.core.training.evaluation.calibrate_flower_bias`): the source
   calibration carries over, τ0 keeps its meaning, and the target's marked share (reported
   before and after) moves only because the network now sees more of its blossoms.
5. **Rounds**: the adapted weights become the next round's teacher (``rounds``), so the
   blossoms the student learnt to see become labels in turn.

``minutes`` bounds the whole call: the first round's labelling is timed, and each round's
number of steps is chosen from a timed probe to fit its share. Every round checkpoints
(labels, optimiser steps, weights), so a stopped run resumes where it was.
"""

import dataclasses
from dataclasses import dataclass, field
import json
import pathlib
import sys
import time

import cv2
from flower_seg_ros.core import network as net_mod
from flower_seg_ros.core.defaults import (
    ADAPT_MAX_GROWTH, ADAPT_MINUTES, ADAPT_ROUNDS, ADAPT_STEPS, DEFAULT_SCALE)
from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
from flower_seg_ros.core.portraits import resize_image
from flower_seg_ros.core.training.batches import mixed_batches
from flower_seg_ros.core.training.crops import portrait_index
from flower_seg_ros.core.training.evaluation import calibrate_flower_bias, flower_margins
from flower_seg_ros.core.training.fewshot import copy_weights, few_shot_config, finished_run
from flower_seg_ros.core.training.loop import IGNORE, Logger, make_optimizer, run_phase
from flower_seg_ros.core.training.pseudo_labels import (
    DEFAULT_VIEWS, flower_threshold, pseudo_labels, PseudoLabelParams, teacher_views)
from flower_seg_ros.core.training.real_data import real_sources as _real_sources
from flower_seg_ros.core.training.recipe import _finetune_steps, _freeze_blocks, _scene_jobs
from flower_seg_ros.core.training.scenes import render_cache, SceneBank
from flower_seg_ros.core.validation import check_int
import numpy as np
import torch

#: Batch shares (rendered, flowerless real tiles, composites, the orchard's photographs).
ADAPT_MIX = (0.25, 0.125, 0.125, 0.5)
#: Seconds kept after a round's last step for its calibration on the flowerless tiles.
CALIBRATION_S = 40.0


@dataclass
class AdaptConfig:
    """Settings of :func:`adapt_to_orchard` beyond the recipe's (``recipe``)."""

    scale: float = DEFAULT_SCALE     # image-to-network scale of the photographs
    minutes: float = ADAPT_MINUTES   # budget of the whole call (0: none, ``steps`` per round)
    rounds: int = ADAPT_ROUNDS       # teacher -> student rounds
    steps: int = ADAPT_STEPS         # at most this many optimiser steps per round
    views: tuple = DEFAULT_VIEWS
    labels: PseudoLabelParams = field(default_factory=PseudoLabelParams)
    labelled_anywhere: float = 0.5   # photograph crops centred on any labelled pixel
    calibrate_fp: float = None       # None: what the base weights were calibrated to
    max_growth: float = ADAPT_MAX_GROWTH  # marked share of the photographs: at most this x
    #                                       the base's (None: no cap)


def _say(logger, text):
    logger.line(text)
    if not logger.echo:
        print(text, file=sys.stderr, flush=True)


def _teacher(model):
    """Return a :class:`FlowerSegmenter` of ``model`` for images at network scale."""
    scorer = net_mod.TorchPortraitScorer(model, num_threads=torch.get_num_threads(),
                                         frozen=None)
    return FlowerSegmenter(scorer, PipelineConfig(scale=1.0))


def _label_round(model, model_path, photos, cfg, folder, logger, progress):
    """Teacher views and pseudo-labels of every photograph; cached in ``folder``.

    The cache is taken only when the same teacher (``model_path``'s SHA-256) labelled with the
    same views. Returns ``(labels, summary, reused)``: ``reused`` when it was taken.
    """
    from tqdm import tqdm
    folder.mkdir(parents=True, exist_ok=True)
    summary_path = folder / 'labels.json'
    teacher_sha256 = net_mod.model_file_sha256(model_path)
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        labels = [cv2.imread(str(folder / f'{k:04d}.png'), cv2.IMREAD_UNCHANGED)
                  for k in range(len(photos))]
        # Labels of another teacher (an earlier round trained again) or of other views (a run
        # resumed with --views changed) are made again.
        if summary.get('teacher_sha256') == teacher_sha256 \
                and summary.get('views') == list(cfg.views) and all(
                lab is not None and lab.shape == p.shape[:2] for lab, p in zip(labels, photos)):
            logger.line(f'labels: reusing {folder}')
            return labels, summary, True
    t = time.time()
    segmenter = _teacher(model)
    scores = [teacher_views(segmenter, p, cfg.views)
              for p in tqdm(photos, desc='teacher', disable=not progress, dynamic_ncols=True)]
    threshold = flower_threshold(scores, cfg.labels)
    labels = [pseudo_labels(p, s, cfg.labels, threshold) for p, s in zip(photos, scores)]
    for k, lab in enumerate(labels):
        cv2.imwrite(str(folder / f'{k:04d}.png'), lab)
    pixels = float(sum(lab.size for lab in labels))
    summary = {
        'flower_threshold': threshold,
        'marked_fraction': float(sum(np.sum(s.mean > cfg.labels.tau0) for s in scores) / pixels),
        'flower_fraction': float(sum(np.sum(lab == 1) for lab in labels) / pixels),
        'background_fraction': float(sum(np.sum(lab == 0) for lab in labels) / pixels),
        'ignored_fraction': float(sum(np.sum(lab == IGNORE) for lab in labels) / pixels),
        'views': list(cfg.views), 'teacher_sha256': teacher_sha256,
        'seconds': time.time() - t}
    summary_path.write_text(json.dumps(summary, indent=1))
    return labels, summary, False


def adapt_to_orchard(photos, out_dir, cfg=None, recipe=None, final_path=None, resume=True,
                     command='', progress=True, names=None):
    """Adapt two-branch weights to unlabelled photographs of an orchard; write weights + card.

    Args:
        photos: uint8 RGB photographs (any size; each is resized by ``cfg.scale``).
        out_dir: run folder: labels, checkpoints, rounds' weights, ``flower_net.pt`` and its
            card (``flower_net.card.json`` / ``.md``).
        cfg: :class:`AdaptConfig`.
        recipe: the :class:`~flower_seg_ros.core.training.recipe.RecipeConfig` of the student
            runs (default: :func:`~.fewshot.few_shot_config` with :data:`ADAPT_MIX`); its
            ``init`` is the base weights (default: the shipped ones).
        final_path: also write the weights (and their card) there.
        names: a name per photograph for the card (default: their numbers).

    Returns the card (a dict). ValueError for no photographs or a budget too short to train.
    """
    started = time.time()
    cfg = cfg or AdaptConfig()
    check_int(cfg.rounds, 'rounds', 1)
    check_int(cfg.steps, 'steps', 1)
    if cfg.minutes < 0:
        raise ValueError(f'minutes: must be ≥ 0, got {cfg.minutes}')
    photos = list(photos)
    if not photos:
        raise ValueError('photos: no photograph to adapt to')
    names = list(names) if names is not None else [f'{k:04d}' for k in range(len(photos))]
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    recipe = recipe or few_shot_config(out_dir=str(out), mix=ADAPT_MIX)
    logger = Logger(out, echo=not progress)
    torch.set_num_threads(recipe.threads or net_mod.default_num_threads())
    cv2.setNumThreads(1)
    torch.manual_seed(recipe.seed)
    deadline = started + 60.0 * cfg.minutes if cfg.minutes else None
    base_path = pathlib.Path(recipe.init) if recipe.init else net_mod.default_model_path()
    base = net_mod.load_flower_net(base_path)
    if base.num_classes != 2:
        raise ValueError(f'init: {base_path} has {base.num_classes} classes; adaptation needs '
                         'a two-branch network')
    target_fp = cfg.calibrate_fp
    if target_fp is None:
        target_fp = (base.training_info.get('calibration') or {}).get(
            'target_fp', recipe.calibrate_fp)
    images = [resize_image(p, cfg.scale) for p in photos]
    del photos
    _say(logger, f'{len(images)} photographs at scale {cfg.scale:g} '
                 f'({images[0].shape[1]}x{images[0].shape[0]} network px); base weights '
                 f'{base_path}')

    jobs = _scene_jobs(recipe, out / 'cache')[1]
    render_cache(jobs, workers=recipe.render_workers, progress=progress)
    scenes = SceneBank([j[4] for j in jobs])
    index = portrait_index(scenes.flowers, size=recipe.portrait_size)
    real = _real_sources(recipe, scenes, logger, labelled_photos=False)
    if real['negatives'] is None:
        raise ValueError('negatives: adaptation needs the flowerless real tiles (the source '
                         'mix and the calibration)')
    from flower_seg_ros.core.synthetic import SCENE_CLASSES

    teacher, teacher_path = base, base_path
    rounds, label_s = [], None
    for k in range(cfg.rounds):
        folder = out / f'round_{k}'
        if deadline is not None and k and (
                time.time() + 1.5 * label_s + CALIBRATION_S + 120.0 > deadline):
            _say(logger, f'round {k}: skipped, the budget is spent')
            break
        labels, summary, reused = _label_round(teacher, teacher_path, images, cfg,
                                               folder / 'labels', logger, progress)
        if not reused:
            # A round's training belongs to its labels: what an earlier run trained on
            # other labels (another teacher, other views) is not resumed.
            for stale in (folder / 'finetune.ckpt', folder / 'flower_net.pt'):
                stale.unlink(missing_ok=True)
        label_s = label_s or summary['seconds']
        _say(logger, f'round {k}: teacher marks {100 * summary["marked_fraction"]:.2f} % of '
                     f'the photographs; labels: flower {100 * summary["flower_fraction"]:.2f} %'
                     f' (threshold {summary["flower_threshold"]:.3f}), background '
                     f'{100 * summary["background_fraction"]:.1f} %, ignored '
                     f'{100 * summary["ignored_fraction"]:.1f} %')
        bank = SceneBank.from_arrays(images, labels)
        if not any(np.any(lab != IGNORE) for lab in labels):
            # nothing sure to learn from the photographs: the round keeps the source mix
            # (and the calibration) rather than failing or inventing labels
            _say(logger, f'round {k}: the teacher is sure of no pixel of the photographs; '
                         'training on the source mix alone')
            bank = None
        batch_fn = mixed_batches(
            scenes, index, recipe.batch_size, recipe.seed + k, real['negatives'],
            real['cutout_sets'], miner=real['miner'], mix=tuple(recipe.mix),
            augment=recipe.augment, size=recipe.portrait_size,
            real_background=recipe.real_background,
            background_classes=[SCENE_CLASSES.index('sky'), SCENE_CLASSES.index('ground')],
            labelled=bank, labelled_anywhere=cfg.labelled_anywhere,
            distractors=recipe.distractors, looks=tuple(recipe.looks),
            sky_clusters=recipe.sky_clusters, sunlit=recipe.sunlit)
        run_deadline = None
        if deadline is not None:
            # later rounds label again; each round calibrates; the card scores one view
            later = (cfg.rounds - k - 1) * label_s
            reserve = (cfg.rounds - k) * CALIBRATION_S + label_s / len(cfg.views)
            share = (deadline - time.time() - later - reserve) / (cfg.rounds - k)
            if share < 60.0:
                if k == 0:
                    raise ValueError(f'minutes: {cfg.minutes:g} is too short: labelling the '
                                     f'photographs took {label_s / 60:.1f} min and leaves no '
                                     'time to train')
                _say(logger, f'round {k}: skipped, the budget is spent')
                break
            run_deadline = time.time() + share
        weights = folder / 'flower_net.pt'
        round_recipe = dataclasses.replace(recipe, finetune_steps=cfg.steps)
        steps = _finetune_steps(round_recipe, folder / 'finetune.ckpt', teacher, batch_fn, {},
                                run_deadline, logger, resume)
        if k == 0:
            share_cap = (1.0 if cfg.max_growth is None
                         else min(1.0, cfg.max_growth * summary['marked_fraction']))
        model, info = _student(folder, teacher_path, batch_fn, steps, recipe, run_deadline,
                               real, target_fp, logger, resume, progress,
                               (images, share_cap, cfg.labels.tau0))
        info.update(labels=summary, teacher=str(teacher_path))
        rounds.append(info)
        _say(logger, f'round {k}: {info["steps_done"]}/{steps} steps, flower bias '
                     f'{info["calibration"]["bias"]:+.3f} (flowerless tiles '
                     f'{100 * info["calibration"]["fp_after"]:.2f} % at τ0 '
                     f'{info["calibration"]["tau0"]:g})')
        note = cap_note(info['share_cap'], cfg.max_growth)
        if note:
            _say(logger, f'round {k}: {note}')
        teacher, teacher_path = model, weights

    if not rounds:
        raise ValueError('minutes: the budget ended before the first round could train')
    after = _marked_fraction(teacher, images, cfg.labels.tau0)
    final = out / 'flower_net.pt'
    final.write_bytes(pathlib.Path(teacher_path).read_bytes())
    card = _card(cfg, recipe, base_path, base, names, rounds, after, target_fp, started,
                 command)
    model = net_mod.load_flower_net(final)
    training = dict(model.training_info)
    training['adaptation'] = card
    training['recipe'] = 'zero-label adaptation (self-training) of ' + str(base_path)
    net_mod.save_flower_net(model, final, training=training)
    card['weights_sha256'] = net_mod.model_file_sha256(final)
    written = copy_weights(final, final_path)
    for path in written:
        write_adapt_card(card, path)
    _say(logger, f'marked share of the photographs at τ0 {cfg.labels.tau0:g}: '
                 f'{100 * card["marked_before"]:.2f} % -> {100 * after:.2f} %; wrote '
                 f'{", ".join(str(p) for p in written)} ({card["minutes"]:.1f} min)')
    return card


def _student(folder, init_path, batch_fn, steps, recipe, deadline, real, target_fp, logger,
             resume, progress, share_cap):
    """Train one round's student from ``init_path``, calibrate it; reuse a finished round.

    ``share_cap`` is ``(photographs, share, tau0)``: after the calibration the flower bias is
    lowered further, if need be, until at most ``share`` of the photographs' pixels pass
    ``tau0`` (:func:`cap_marked_share`).
    """
    weights = folder / 'flower_net.pt'
    finished = (finished_run(weights, 'adaptation_round', steps, logger, folder.name)
                if resume else None)
    if finished:
        return finished
    model = net_mod.load_flower_net(init_path)
    opt = make_optimizer(model, recipe.finetune_lr, recipe.weight_decay, 1.0,
                         _freeze_blocks(recipe.freeze_blocks, model),
                         recipe.classifier_lr_factor)
    t = time.time()
    losses = run_phase(folder.name, model, opt, batch_fn, steps, recipe.finetune_lr,
                       folder / 'finetune.ckpt', logger, recipe.power,
                       recipe.checkpoint_every, resume, progress=progress, deadline=deadline,
                       small_blossom_weight=recipe.small_blossom_weight)
    info = {'steps': steps, 'steps_done': len(losses), 'stopped_early': model.stopped_early,
            'first10': float(np.mean(losses[:10])), 'last10': float(np.mean(losses[-10:])),
            'train_s': time.time() - t}
    info['calibration'] = calibrate_flower_bias(model, real['negatives'], target_fp)
    info['share_cap'] = cap_marked_share(model, *share_cap)
    info['calibration']['bias'] += info['share_cap']['shift']
    training = dict(model.training_info)
    training['adaptation_round'] = info
    training['calibration'] = info['calibration']
    net_mod.save_flower_net(model, weights, training=training)
    return net_mod.load_flower_net(weights), info


def cap_marked_share(model, images, share, tau0):
    """Lower ``model``'s flower bias until at most ``share`` of ``images``' pixels pass τ0.

    ``images`` are at network scale. The guard against self-training's runaway ("everything is
    flower"): a student may find up to :attr:`AdaptConfig.max_growth` times the blossom pixels
    its base weights found in the photographs, not more, whatever its calibration on the
    flowerless tiles says. Returns ``dict(share, before, after, shift)``; ``shift`` (<= 0) was
    added to the bias.
    """
    margins = np.concatenate([m.ravel() for m in flower_margins(model, images, scale=1.0)])
    cut = float(np.log(tau0 / (1.0 - tau0)))        # fg > tau0  <=>  m_F - m_B > cut
    before = float(np.mean(margins > cut))
    shift = 0.0
    if before > share:
        shift = cut - float(np.quantile(margins, 1.0 - share))
        with torch.no_grad():
            model.classifier.bias[1] += shift
    return {'share': share, 'before': before, 'after': float(np.mean(margins + shift > cut)),
            'shift': shift}


def cap_note(cap, max_growth):
    """Say what the cap of :func:`cap_marked_share` did to a student; '' when it did nothing.

    ``cap`` is its result. A cap that binds may hold back a student that only found the
    blossoms its base missed (docs/fine-tuning.md#how-far-the-adapted-weights-may-grow), so the
    user is told how much the student marked and what it was allowed.
    """
    if max_growth is None or not cap['shift'] < 0.0:
        return ''
    return (f'capped: the student marked {100 * cap["before"]:.2f} % of the photographs, '
            f'{max_growth:g} x the base allows {100 * cap["share"]:.2f} %; flower score '
            f'{cap["shift"]:+.2f}. A base that missed most of the blossoms may need a larger '
            'max_growth (flower-seg adapt --max-growth)')


def _marked_fraction(model, images, tau0):
    """Share of the photographs' pixels whose flower probability passes ``tau0``."""
    segmenter = _teacher(model)
    marked = sum(int(np.sum(segmenter.score(im).fg > tau0)) for im in images)
    return marked / float(sum(im.shape[0] * im.shape[1] for im in images))


def _card(cfg, recipe, base_path, base, names, rounds, after, target_fp, started, command):
    labels = rounds[0]['labels']
    return {
        'kind': 'zero-label adaptation to unlabelled photographs (flower-seg adapt)',
        'date': time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime()),
        'command': command,
        'base_weights': {'path': str(base_path), 'sha256': net_mod.model_file_sha256(base_path),
                         'recipe': base.training_info.get('recipe', '')},
        'photos': list(names), 'scale': cfg.scale,
        'minutes_budget': cfg.minutes or None, 'minutes': (time.time() - started) / 60.0,
        'rounds': [{k: r[k] for k in ('steps', 'steps_done', 'stopped_early', 'first10',
                                      'last10', 'labels', 'calibration', 'teacher')}
                   for r in rounds],
        'views': list(cfg.views), 'pseudo_labels': dict(cfg.labels.__dict__),
        'mix': {'rendered': recipe.mix[0], 'negatives': recipe.mix[1],
                'composites': recipe.mix[2], 'photos': recipe.mix[3]},
        'composite_blossoms': ('rendered only' if recipe.cutouts == 'none' else
                               f'rendered and the real ones of {recipe.cutouts or "FruitCount"}'),
        'operating_point': {
            'tau0': cfg.labels.tau0, 'bias': rounds[-1]['calibration']['bias'],
            'flowerless_fp_target': target_fp,
            'rule': "the base weights' calibration carried over: the flower score is shifted "
                    'so that this share of flowerless real tiles passes tau0 after each round',
            'max_growth': cfg.max_growth,
            'share_cap': [r.get('share_cap') for r in rounds]},
        'marked_before': labels['marked_fraction'], 'marked_after': after,
    }


def write_adapt_card(card, weights):
    """Write the adaptation ``card`` beside ``weights`` (JSON and a short markdown page)."""
    from flower_seg_ros.core.training.fewshot import card_paths
    json_path, md_path = card_paths(weights)
    json_path.write_text(json.dumps(card, indent=1))
    op = card['operating_point']
    lines = [f'# Model card: {pathlib.Path(weights).name}', '',
             f'{card["kind"]}, {card["date"]}.', '',
             f'- Command: `{card["command"]}`' if card['command'] else '- Command: (API call)',
             f'- Base weights: `{card["base_weights"]["path"]}` '
             f'(sha256 {card["base_weights"]["sha256"][:12]}…)',
             f'- Photographs: {len(card["photos"])} at scale {card["scale"]:g}, no labels',
             f'- Minutes: {card["minutes"]:.1f}'
             + (f' (budget {card["minutes_budget"]:g})' if card['minutes_budget'] else ''),
             f'- Teacher views: {", ".join(card["views"])}',
             '- Batch shares: ' + ', '.join(f'{k} {v:g}' for k, v in card['mix'].items())
             + f'; composites of {card["composite_blossoms"]} blossoms',
             f'- Operating point: τ0 {op["tau0"]:g}, flower bias {op["bias"]:+.3f}; '
             f'{op["rule"]} ({100 * op["flowerless_fp_target"]:.2f} %)',
             f'- Marked share of the photographs at τ0: {100 * card["marked_before"]:.2f} % '
             f'(base) -> {100 * card["marked_after"]:.2f} % (adapted); '
             + (f'at most {op["max_growth"]:g} x the base\'s' if op['max_growth']
                else 'no cap'), '',
             '| round | steps | pseudo-labels: flower / background / ignored | flowerless '
             'tiles after calibration | marked share of the photographs: student -> capped |',
             '|---|---|---|---|---|']
    for k, (r, cap) in enumerate(zip(card['rounds'], op['share_cap'])):
        lab = r['labels']
        lines.append(f'| {k} | {r["steps_done"]}/{r["steps"]} | '
                     f'{100 * lab["flower_fraction"]:.2f} / '
                     f'{100 * lab["background_fraction"]:.1f} / '
                     f'{100 * lab["ignored_fraction"]:.1f} % | '
                     f'{100 * r["calibration"]["fp_after"]:.2f} % | '
                     f'{100 * cap["before"]:.2f} -> {100 * cap["after"]:.2f} % |')
    md_path.write_text('\n'.join(lines) + '\n')
