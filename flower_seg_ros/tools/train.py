"""``flower-seg train``: the paper's training recipe on synthetic scenes, or fine-tuning on data.

Without ``--data``: render (and cache) synthetic scenes, pretrain a 7-class network, keep the
leaf and flower branches (surgery), fine-tune on 100 synthetic AppleA scenes laid out like the
real USDA AppleA training masks, and compare against a fresh two-class head. With
``--data DIR`` (photographs with ``masks/`` as ``flower-seg annotate`` writes them, the USDA
release as laid out, or ``images/`` + ``masks/`` folders): few-shot fine-tuning of a two-branch
network (``--init``, default the shipped weights) on those photographs mixed with rendered
scenes and real flowerless tiles (:mod:`flower_seg_ros.core.training.fewshot`), a held-out
check that prints F1 before and after, ``--minutes`` budget, and a model card beside the
weights. Checkpoints go to ``--out``; an interrupted run resumes (``--no-resume``: start over).
"""

import json
import pathlib
import sys

from flower_seg_ros.tools.options import add_scale_option

HELP = 'train the flower network (synthetic recipe, or fine-tune on labelled photos)'
# core.network.ENCODERS, spelled out so that building the parser does not import torch
ENCODER_CHOICES = ('efficientnet-lite0', 'efficientnet-lite2')


def add_arguments(parser):
    parser.add_argument('--out', default='runs/train',
                        help='run folder: scene cache, checkpoints, log, report '
                             '(default: %(default)s)')
    parser.add_argument('--data', default=None, metavar='ROOT',
                        help='fine-tune on labelled photographs in ROOT instead of the '
                             'synthetic recipe')
    parser.add_argument('--species', default=None,
                        help='with --data on the USDA layout: species to use (e.g. AppleA)')
    parser.add_argument('--split', default=None,
                        help='with --data: split to train on (train, val or all; default: '
                             'train where the layout has splits, else every photograph)')
    parser.add_argument('--init', default=None, metavar='WEIGHTS',
                        help='starting two-branch weights. With --data: default the shipped '
                             'weights. Synthetic recipe: continue fine-tuning from WEIGHTS '
                             '(no pretraining, surgery or fresh-head comparison)')
    parser.add_argument('--encoder', default=None, choices=ENCODER_CHOICES,
                        help='synthetic recipe: the encoder to pretrain from ImageNet '
                             '(default: efficientnet-lite0); --data and --init take the '
                             "weights' own encoder")
    add_scale_option(parser, text='with --data: image-to-network scale (default 0.25 for '
                                  '≥4000 px wide photos, else 0.5)')
    parser.add_argument('--steps', type=int, default=None,
                        help='fine-tuning steps (default: 1700 synthetic, 500 with --data; '
                             'with --minutes at most this many)')
    parser.add_argument('--minutes', type=float, default=0.0, metavar='N',
                        help='with --data: budget of the whole run in minutes; the number of '
                             'steps is chosen to fit and every run stops cleanly at its share, '
                             'still writing weights (default: no budget)')
    parser.add_argument('--check-runs', type=int, default=1, metavar='K',
                        help='with --data: held-out check runs before the final one, each '
                             'holding out --holdout photographs and printing their F1 before '
                             'and after (0: no check; default: %(default)s)')
    parser.add_argument('--holdout', type=int, default=1, metavar='N',
                        help='with --data: photographs held out per check run (default: '
                             '%(default)s, leave-one-out)')
    parser.add_argument('--tau0', type=float, default=0.3,
                        help="with --data: the check's threshold (default: %(default)s)")
    parser.add_argument('--pretrain-steps', type=int, default=300)
    parser.add_argument('--pretrain-scenes', type=int, default=60)
    parser.add_argument('--finetune-scenes', type=int, default=None,
                        help='rendered scenes of the fine-tuning batches (default: 100, 8 with '
                             '--data)')
    parser.add_argument('--compare-steps', type=int, default=50,
                        help='steps of the surgery vs fresh-head comparison (0: skip)')
    parser.add_argument('--val-scenes', type=int, default=4,
                        help='held-out synthetic AppleA and Peach scenes for the sanity F1')
    parser.add_argument('--eval-every', type=int, default=250)
    parser.add_argument('--batch-size', type=int, default=8)
    parser.add_argument('--lr', type=float, default=1e-4, help='fine-tuning base LR')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--threads', type=int, default=0, help='torch threads (0: all CPUs)')
    parser.add_argument('--render-workers', type=int, default=2)
    parser.add_argument('--scene-size', type=int, nargs=2, default=None, metavar=('H', 'W'),
                        help='synthetic scene shape at network resolution (default 864 1296)')
    parser.add_argument('--deadline', default=None, metavar='HH:MM',
                        help='UTC time by which the synthetic recipe must end: the fine-tuning '
                             'length N is chosen from the measured step time to fit')
    parser.add_argument('--negatives', default='', metavar='DIR',
                        help='flowerless real photographs mixed into the fine-tuning batches, one '
                             'sub-folder per source (default: shared/data/real_negatives/train '
                             'when present; "none": rendered portraits only)')
    parser.add_argument('--negatives-val', default='', metavar='DIR',
                        help='flowerless photographs only measured at each mining round, never '
                             'trained on (default: shared/data/real_negatives/val; "none")')
    parser.add_argument('--cutouts', default='', metavar='DIR',
                        help='folder with via_train.json: its labelled blossoms are pasted onto '
                             'the real tiles and its photographs trained on (polygons as flower; '
                             'default: shared/data/real_photos/fruitcount; "none")')
    parser.add_argument('--real-traces', default='', metavar='DIR',
                        help='synthetic recipe: <stem>.traces.png of the --cutouts photographs '
                             '(flower-seg annotate) whose background traces are trained as '
                             "background (default: the repository's data/fruitcount_traces/"
                             'masks; "none")')
    parser.add_argument('--mix', type=float, nargs=4, default=None,
                        metavar=('RENDERED', 'NEGATIVE', 'COMPOSITE', 'LABELLED'),
                        help='batch shares of rendered portraits, real negatives, blossoms '
                             'on real tiles and crops of labelled photographs: the --data '
                             'photographs, else the --cutouts ones (their polygons as flower, '
                             'sure background as background, the rest ignored) (default: '
                             '0.375 0.25 0.25 0.125; with --data 0.25 0.125 0.125 0.5)')
    parser.add_argument('--negatives-per-source', type=int, default=None, metavar='N',
                        help='at most N real tiles of each source (default: all; 100 with '
                             '--data)')
    parser.add_argument('--calibrate-fp', type=float, default=0.004, metavar='F',
                        help='after fine-tuning with real tiles, shift the flower score so that '
                             'this fraction of the flowerless training pixels passes tau0 0.3 '
                             '(0: no calibration; default: %(default)s)')
    parser.add_argument('--distractors', type=float, default=0.35, metavar='P',
                        help='probability that a fine-tuning crop gets real-orchard flower '
                             'look-alikes (stones, sky gaps, hail nets, posts, buildings, weeds, '
                             'pale fruit) painted on its background (default: %(default)s)')
    parser.add_argument('--small-blossom-weight', type=float, metavar='W',
                        help='weigh the fine-tuning loss of a blossom under '
                             "40 px by sqrt(a 40 px disc's area / its area), at most W, so a "
                             'blossom weighs by its diameter, not its area (1: off; default: '
                             "the recipe's, RecipeConfig.small_blossom_weight)")
    parser.add_argument('--mine-every', type=int, default=300,
                        help='steps between hard-negative mining rounds (default: %(default)s)')
    parser.add_argument('--checkpoint-every', type=int, default=50)
    parser.add_argument('--no-augment', action='store_true', help='no photometric augmentation')
    parser.add_argument('--no-resume', action='store_true',
                        help='start over even if checkpoints exist in --out')
    parser.add_argument('--install', action='store_true',
                        help='copy the result to the package weights '
                             '(flower_seg_ros/models/flower_net.pt)')
    parser.add_argument('--output', default=None, metavar='PATH',
                        help='also copy the resulting weights to PATH')
    parser.add_argument('--no-progress', action='store_true', help='no progress bars')


def _positive(value, name):
    if value is not None and value < 1:
        raise ValueError(f'{name}: must be at least 1, got {value}')


def parse_deadline(text, now=None):
    """Return the ``time.time()`` value of the next UTC wall-clock time ``HH:MM``."""
    import time
    try:
        hours, minutes = (int(v) for v in text.split(':'))
        if not (0 <= hours < 24 and 0 <= minutes < 60):
            raise ValueError
    except ValueError:
        raise ValueError(f'--deadline: expected HH:MM (UTC), got {text!r}') from None
    now = time.time() if now is None else now
    day = now - now % 86400
    when = day + hours * 3600 + minutes * 60
    return when if when > now else when + 86400


def _command():
    import shlex
    return 'flower-seg ' + ' '.join(shlex.quote(a) for a in sys.argv[1:])


def _few_shot(args, final):
    """Run the few-shot fine-tuning of ``--data`` and return the summary to print."""
    from flower_seg_ros.core import datasets, training
    layout = datasets.dataset_layout(args.data)
    split = args.split
    if split is None:
        split = 'train' if layout in ('usda', 'splits') else 'all'
    samples = datasets.find_dataset(args.data, species=args.species,
                                    split=None if split == 'all' else split)
    if args.check_runs < 0:
        raise ValueError(f'--check-runs: must be ≥ 0, got {args.check_runs}')
    _positive(args.holdout, '--holdout')
    if not 0.0 < args.tau0 < 1.0:
        raise ValueError(f'--tau0: must lie in (0, 1), got {args.tau0}')
    if args.minutes < 0:
        raise ValueError(f'--minutes: must be ≥ 0, got {args.minutes}')
    changes = {}
    if args.mix is not None:
        changes['mix'] = tuple(args.mix)
    if args.finetune_scenes is not None:
        changes['finetune_scenes'] = args.finetune_scenes
    if args.negatives_per_source is not None:
        changes['negatives_per_source'] = args.negatives_per_source
    if args.small_blossom_weight is not None:
        changes['small_blossom_weight'] = args.small_blossom_weight
    cfg = training.few_shot_config(
        out_dir=args.out, seed=args.seed, batch_size=args.batch_size,
        finetune_steps=args.steps or 500, finetune_lr=args.lr,
        checkpoint_every=args.checkpoint_every, augment=not args.no_augment,
        render_workers=args.render_workers, threads=args.threads,
        progress=not args.no_progress, init=args.init or '', negatives=args.negatives,
        cutouts=args.cutouts, calibrate_fp=args.calibrate_fp, distractors=args.distractors,
        scene_shape=tuple(args.scene_size) if args.scene_size else training.APPLEA_NET_SHAPE,
        **changes)
    card = training.finetune_few_shot(
        samples, cfg, scale=args.scale, minutes=args.minutes, check_runs=args.check_runs,
        holdout=args.holdout, tau0=args.tau0, final_path=final, resume=not args.no_resume,
        command=_command())
    return {k: card[k] for k in ('steps', 'steps_done', 'minutes', 'check', 'calibration',
                                 'skipped')}


def run(args):
    from flower_seg_ros.core import network, training
    try:
        for name in ('steps', 'pretrain_steps', 'pretrain_scenes', 'finetune_scenes',
                     'batch_size', 'val_scenes', 'eval_every', 'checkpoint_every',
                     'mine_every', 'negatives_per_source'):
            _positive(getattr(args, name), '--' + name.replace('_', '-'))
        if args.compare_steps < 0:
            raise ValueError(f'--compare-steps: must be ≥ 0, got {args.compare_steps}')
        if args.mix is not None and (min(args.mix) < 0 or not sum(args.mix) > 0):
            raise ValueError(f'--mix: expected four non-negative shares, got {args.mix}')
        if not 0.0 <= args.calibrate_fp < 1.0:
            raise ValueError(f'--calibrate-fp: must lie in [0, 1), got {args.calibrate_fp}')
        if args.small_blossom_weight is not None and not args.small_blossom_weight >= 1.0:
            raise ValueError(f'--small-blossom-weight: must be >= 1, got '
                             f'{args.small_blossom_weight}')
        if not args.lr > 0:
            raise ValueError(f'--lr: must be positive, got {args.lr}')
        if args.encoder and (args.data or args.init):
            raise ValueError('--encoder: only for the synthetic recipe without --init (the '
                             'starting weights bring their own encoder)')
        final = None
        if args.install:
            final = network.default_model_path()
        if args.output:
            final = pathlib.Path(args.output)
        if args.data:
            report = _few_shot(args, final)
            if args.install and args.output:
                network.default_model_path().write_bytes(pathlib.Path(args.output).read_bytes())
        else:
            cfg = training.RecipeConfig(
                out_dir=args.out, seed=args.seed, batch_size=args.batch_size,
                pretrain_scenes=args.pretrain_scenes, pretrain_steps=args.pretrain_steps,
                finetune_scenes=args.finetune_scenes or 100, finetune_steps=args.steps or 1700,
                finetune_lr=args.lr, compare_steps=args.compare_steps,
                val_scenes=args.val_scenes, eval_every=args.eval_every,
                checkpoint_every=args.checkpoint_every, augment=not args.no_augment,
                render_workers=args.render_workers, threads=args.threads,
                progress=not args.no_progress,
                deadline=parse_deadline(args.deadline) if args.deadline else 0.0,
                init=args.init or '', encoder=args.encoder or 'efficientnet-lite0',
                negatives=args.negatives,
                negatives_val=args.negatives_val, cutouts=args.cutouts,
                real_traces=args.real_traces,
                mix=tuple(args.mix or training.RecipeConfig.mix),
                negatives_per_source=args.negatives_per_source or 0,
                mine_every=args.mine_every, calibrate_fp=args.calibrate_fp,
                distractors=args.distractors,
                small_blossom_weight=(training.RecipeConfig.small_blossom_weight
                                      if args.small_blossom_weight is None
                                      else args.small_blossom_weight),
                scene_shape=tuple(args.scene_size) if args.scene_size
                else training.APPLEA_NET_SHAPE)
            report = training.run_recipe(cfg, resume=not args.no_resume, final_path=final)
            if args.install and args.output:
                network.default_model_path().write_bytes(pathlib.Path(args.output).read_bytes())
            report = {k: report[k] for k in ('timings', 'calibration', 'final_eval',
                                             'final_negatives_val',
                                             'mining', 'compare') if k in report}
    except (ValueError, network.ModelFileError) as exc:
        print(f'flower-seg train: error: {exc}', file=sys.stderr)
        return 2
    print(json.dumps(report, indent=1))
    return 0
