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

``--baseline W0`` (or ``--data`` on a folder labelled by ``flower-seg annotate``) makes the
before/after table of a fine-tuning instead (:mod:`flower_seg_ros.tools.lib.evaluate_photos`).
"""

import dataclasses
import datetime
import json
import os
from pathlib import Path
import platform
import shlex
import sys
import time

from flower_seg_ros.tools.lib.evaluate_real import (
    DEFAULT_REAL_NEGATIVES, DEFAULT_REAL_PHOTOS, DEFAULT_REAL_TRACES, evaluate_negatives,
    evaluate_real_photos, refinement_keys, REFINEMENTS)
from flower_seg_ros.tools.lib.evaluate_report import (
    plot_sweep, render_negatives_table, render_table, write_outputs)
from flower_seg_ros.tools.lib.evaluate_sets import (
    apply_hsv, data_sets, default_cache_dir, EvalCache, evaluate_sets, hsv_train_scale,
    HSV_TRAIN_SEED_BASE, SET_SIZES, synthetic_sets, tune_hsv, VAL_SEED_BASE)
from flower_seg_ros.tools.options import (
    add_model_option, add_refinement_options, add_scale_option, crf_params, option_error)

HELP = ('Evaluate on the synthetic AppleA/AppleB/Peach/Pear validation sets (or --data ROOT): '
        'Table 4, count error, τ0 sweep plot, overlays, real-photo recall.')

DEFAULT_SWEEP = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)
# The --crf-sweep grid: DenseCRF bilateral colour width (srgb) × bilateral weight (compat).
DEFAULT_CRF_SWEEP_SRGB = (5.0, 13.0, 30.0)
DEFAULT_CRF_SWEEP_COMPAT = (5.0, 10.0)


def add_arguments(parser):
    parser.add_argument('-o', '--output', default='flower_seg_evaluation', metavar='OUT',
                        help='output folder for the report, CSV/JSON, plot and overlays')
    add_model_option(parser, 'network weights')
    parser.add_argument('--data', default=None, metavar='ROOT',
                        help='evaluate a real dataset (USDA release layout or images/+masks/) '
                             'instead of the synthetic sets; a folder of photographs labelled '
                             'by `flower-seg annotate` gets the before/after table')
    parser.add_argument('--baseline', default=None, metavar='W0',
                        help='with --data: the before/after table of --model against W0 on '
                             'the labelled photographs, with the τ0 sweep (default W0 for an '
                             'annotated folder: the weights --model was fine-tuned from, else '
                             'the shipped ones)')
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
    add_scale_option(parser, text='image-to-network scale for every set, overriding the default '
                                  '(AppleA 0.25, the 2704×1520 sets 0.5, divided by the '
                                  'resolution scale; a plain images/+masks/ --data set 0.5)')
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
    # The default row is the paper's pipeline (PipelineConfig.paper()): plain RGR.
    parser.add_argument('--refinements', nargs='+', default=['rgr'], choices=REFINEMENTS,
                        metavar='NAME',
                        help='refinements to compare, one row each: rgr (CNN + RGR, the '
                             'default), densecrf (CNN + DenseCRF), rgr+densecrf (CNN + RGR + '
                             'DenseCRF); none is the CNN (fg > τ0) row reported anyway')
    # The CRF's weights and resolution; RGR refines at full resolution, as the paper.
    add_refinement_options(parser, refinement=False, rgr_work_scale=False, work_scales='paper')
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
    parser.add_argument('--real-traces', default=str(DEFAULT_REAL_TRACES), metavar='DIR',
                        help='with --real-photos: folder of <stem>.traces.png (flower-seg '
                             'annotate) whose background traces give precision and F1 on the '
                             "traced pixels (default: the repository's data/fruitcount_traces/"
                             'masks when present; "none" to skip)')
    parser.add_argument('--real-scale', type=float, default=0.5,
                        help='network scale for the real photos (default 0.5: their labelled '
                             'blossoms are ~55 px across, AppleA flowers ~117 px at 0.25)')
    parser.add_argument('--real-negatives', nargs='?', const=str(DEFAULT_REAL_NEGATIVES),
                        default=None, metavar='DIR',
                        help='also report false positives on flowerless real photographs in '
                             'DIR, one sub-folder per source (default DIR '
                             '../shared/data/real_negatives/val next to the repository)')
    parser.add_argument('--negatives-look-alikes', action='store_true',
                        help='with --real-negatives: measure every flowerless photograph a '
                             'second time with real-orchard flower look-alikes painted in '
                             '(stones, sky gaps, hail nets, posts, buildings, weeds, pale '
                             'fruit; seeded by file name), reported as "<source> + look-alikes"')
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
                raise option_error(error, {'bilateral_srgb': '--crf-sweep-srgb',
                                           'bilateral_compat': '--crf-sweep-compat'}) from None
            if (srgb, compat) not in grid:
                grid.append((srgb, compat))
    return tuple(grid)


def real_traces(value):
    """Return the ``--real-traces`` folder: None for "none", or for a default that is absent."""
    if value == 'none':
        return None
    if value == str(DEFAULT_REAL_TRACES) and not DEFAULT_REAL_TRACES.is_dir():
        return None
    return value


def _check_pydensecrf():
    """Raise ValueError with the pip requirement when ``pydensecrf`` cannot be imported."""
    from flower_seg_ros.core.refinement import PYDENSECRF_REQUIREMENT

    try:
        import pydensecrf.densecrf  # noqa: F401
    except ImportError as error:
        raise ValueError(f'refinements: DenseCRF needs the pip package '
                         f'{PYDENSECRF_REQUIREMENT} (pip install {PYDENSECRF_REQUIREMENT}): '
                         f'{error}') from None


class _Timer:
    """Seconds per stage, summed over the run (the report's Time table)."""

    def __init__(self):
        self.totals = {}

    def add(self, name, seconds):
        self.totals[name] = self.totals.get(name, 0.0) + seconds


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


def run(args):
    from flower_seg_ros.tools.lib import evaluate_photos
    try:
        if evaluate_photos.wanted(args):
            return evaluate_photos.run(args)
    except ValueError as error:
        print(f'flower-seg evaluate: {error}', file=sys.stderr)
        return 2
    return _run_tables(args)


def _run_tables(args):
    import torch

    from flower_seg_ros.core.datasets import find_dataset
    from flower_seg_ros.core.network import (default_model_path, load_flower_net,
                                             model_file_sha256)
    from flower_seg_ros.core.network import TorchPortraitScorer
    from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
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
        # Table 4 compares the paper's pipeline: plain RGR, RGR and the CRF at full resolution.
        paper = PipelineConfig.paper()
        rgr_changes = {} if args.sets is None else {'n_sets': args.sets}
        rgr_base = dataclasses.replace(paper.rgr, tau0=args.tau0, **rgr_changes)
        refinements = list(refinement_keys(args.refinements))
        densecrf = crf_params(args, paper.densecrf)
        crf_grid = crf_sweep_grid(args, densecrf)
        if crf_grid or any('densecrf' in r for r in refinements):
            _check_pydensecrf()
        base_config = dataclasses.replace(paper, densecrf=densecrf)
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
    model_sha = model_file_sha256(model_path)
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
    for eval_set in sets:
        if not 0.0 < eval_set.network_scale <= 4.0:
            print(f'flower-seg evaluate: {eval_set.name}: network scale '
                  f'{eval_set.network_scale:g} (after --resolution-scale '
                  f'{args.resolution_scale:g}) is outside (0, 4]; use a larger '
                  '--resolution-scale or set --scale', file=sys.stderr)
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
                refinements=refinements, traces_dir=real_traces(args.real_traces))
        except ValueError as error:
            print(f'flower-seg evaluate: {error}', file=sys.stderr)
            return 2
    negatives, negative_rows = None, None
    if args.real_negatives is not None:
        try:
            negatives, negative_rows = evaluate_negatives(
                args.real_negatives, segmenter_for(args.negatives_scale, min_area),
                lambda image: apply_hsv(image, thresholds, min(1.0, args.negatives_scale)),
                args.tau0, out_dir, timer, progress, refinements=refinements,
                look_alikes=args.negatives_look_alikes)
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
