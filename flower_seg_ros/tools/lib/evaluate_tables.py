"""The Table 4 run of ``flower-seg evaluate`` (all but the before/after table), in steps.

:func:`run` checks the options (:class:`_TableOptions`), loads the network, builds the sets
(synthetic, or ``--data``), tunes the HSV baseline, scores every set
(:func:`~flower_seg_ros.tools.lib.evaluate_sets.evaluate_sets`), the labelled real photographs
and the flowerless ones (:mod:`flower_seg_ros.tools.lib.evaluate_real`), and writes the report
(:mod:`flower_seg_ros.tools.lib.evaluate_report`). Bad input is one line on stderr and exit
status 2.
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
    DEFAULT_REAL_TRACES, evaluate_negatives, evaluate_real_photos, refinement_keys)
from flower_seg_ros.tools.lib.evaluate_report import (
    plot_sweep, render_negatives_table, render_table, write_outputs)
from flower_seg_ros.tools.lib.evaluate_sets import (
    apply_hsv, data_sets, EvalCache, evaluate_sets, hsv_train_scale, HSV_TRAIN_SEED_BASE,
    SET_SIZES, synthetic_sets, tune_hsv, VAL_SEED_BASE)
from flower_seg_ros.tools.options import crf_params, option_error


def run(args):
    """Score the sets (and the real photographs), write the report; return the exit status."""
    # The core (torch, the network) loads before the clock of the report's wall time starts.
    from flower_seg_ros.core import datasets, network, pipeline, validation  # noqa: F401

    total_start = time.perf_counter()
    progress = not args.no_progress
    try:
        options = _table_options(args)
        model_path, model = _load_model(args)
    except ValueError as error:
        return _usage_error(error)
    scorer = network.TorchPortraitScorer(model, device=args.device,
                                         batch_size=options.base_config.batch_size)
    segmenter_for = _segmenter_factory(scorer, options, args.split_touching,
                                       args.split_depth)
    out_dir = Path(args.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    cache = EvalCache(None if args.no_cache else args.cache_dir)
    model_sha = network.model_file_sha256(model_path)
    timer = _Timer()
    try:
        mode, sets, data_description = _evaluation_sets(args, options.min_area, cache)
        _check_network_scales(sets, args.resolution_scale, options.base_config)
        hsv = _tune_hsv_baseline(args, sets, progress, cache, timer)
    except ValueError as error:
        return _usage_error(error)
    results, rows = evaluate_sets(sets, segmenter_for, hsv.thresholds, args.tau0, args.sweep,
                                  args.sweep_images, options.rgr_base, args.split_touching,
                                  args.overlays, out_dir, timer, progress, cache,
                                  f'model={model_sha}', options.refinements, options.crf_grid,
                                  split_depth=args.split_depth)
    if args.sweep:
        plot_sweep(results, out_dir / 'tau0_sweep.png', args.tau0)
    try:
        real, real_rows = _real_photo_scores(args, options, segmenter_for, hsv, out_dir, timer,
                                             progress)
        negatives, negative_rows = _flowerless_scores(args, options, segmenter_for, hsv,
                                                      out_dir, timer, progress)
    except ValueError as error:
        return _usage_error(error)
    notes = _option_notes(args) + [_cache_note(cache)]
    info = _run_info(args, mode, data_description, model_path, model_sha, options, hsv, notes)
    info['seconds_total'] = time.perf_counter() - total_start
    info['timings'] = {k: round(v, 2) for k, v in timer.totals.items()}
    write_outputs(out_dir, info, results, rows, real, real_rows, args.tau0, args.sweep,
                  negatives, negative_rows)
    _print_tables(results, negatives, out_dir, info['seconds_total'])
    return 0


def _usage_error(error):
    """Print ``error`` as the tool's one-line message; return exit status 2."""
    print(f'flower-seg evaluate: {error}', file=sys.stderr)
    return 2


@dataclasses.dataclass(frozen=True)
class _TableOptions:
    """The checked options of a Table 4 run, as the core's parameters."""

    rgr_base: object        # RGRParams: the paper's, with --tau0 and --sets
    refinements: list       # the refinements with rows of their own (refinement_keys)
    densecrf: object        # DenseCRFParams of the --crf-* options
    crf_grid: tuple         # the (bilateral_srgb, bilateral_compat) pairs of --crf-sweep
    base_config: object     # PipelineConfig.paper() with the CRF, batch and portrait size
    min_area: int           # the smallest counted flower (--min-area or the pipeline's)


def _table_options(args):
    """Return the run's :class:`_TableOptions`; ValueError naming the first bad option."""
    from flower_seg_ros.core.pipeline import PipelineConfig

    _check_run_numbers(args)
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
    if args.extra_scales is not None:
        try:
            base_config = dataclasses.replace(base_config, extra_scales=tuple(args.extra_scales))
        except ValueError as error:
            raise option_error(error, {'extra_scales': '--extra-scales'}) from None
    _check_scales(args, base_config)
    min_area = base_config.min_flower_area if args.min_area is None else args.min_area
    return _TableOptions(rgr_base, refinements, densecrf, crf_grid, base_config, min_area)


def _check_run_numbers(args):
    """Check the resolution scale, τ0, the sweep and the image counts (ValueError)."""
    from flower_seg_ros.core.validation import check_open_interval, check_range

    check_range(args.resolution_scale, 'resolution_scale', 0.0, 1.0, low_open=True)
    check_open_interval(args.tau0, 'tau0')
    for tau in args.sweep:
        check_open_interval(tau, 'sweep')
    if args.images is not None and args.images < 1:
        raise ValueError(f'images: must be at least 1, got {args.images}')
    if args.real_looks and args.real_photos is None:
        raise ValueError('real_looks: needs --real-photos (the photographs it re-lights)')
    if args.hsv_train_images < 1:
        raise ValueError(f'hsv_train_images: must be at least 1, got '
                         f'{args.hsv_train_images}')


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


def _check_pydensecrf():
    """Raise ValueError with the pip requirement when ``pydensecrf`` cannot be imported."""
    from flower_seg_ros.core.refinement import PYDENSECRF_REQUIREMENT

    try:
        import pydensecrf.densecrf  # noqa: F401
    except ImportError as error:
        raise ValueError(f'refinements: DenseCRF needs the pip package '
                         f'{PYDENSECRF_REQUIREMENT} (pip install {PYDENSECRF_REQUIREMENT}): '
                         f'{error}') from None


def _check_scales(args, config):
    """Check the scales given on the command line: in (0, 4], at ``config``'s extras too."""
    from flower_seg_ros.core.validation import check_range

    for value, name in ((args.scale, 'scale'), (args.real_scale, 'real_scale'),
                        (args.negatives_scale, 'negatives_scale')):
        if value is not None:
            check_range(value, name, 0.0, 4.0, low_open=True)
            _check_extra_scales(config, value, f'--{name.replace("_", "-")} {value:g}')


def _check_extra_scales(config, scale, where):
    """Raise ValueError naming ``--extra-scales`` when ``config`` at ``scale`` is invalid."""
    try:
        dataclasses.replace(config, scale=scale)
    except ValueError as error:
        raise ValueError(f'{option_error(error, {"extra_scales": "--extra-scales"})} '
                         f'(at {where})') from None


def _load_model(args):
    """Return ``(path, network)`` of ``--model`` (default the shipped weights); ValueError."""
    from flower_seg_ros.core.network import default_model_path, load_flower_net

    model_path = Path(args.model) if args.model else default_model_path()
    return model_path, load_flower_net(model_path, device=args.device)


def _segmenter_factory(scorer, options, split_touching, split_depth):
    """Return ``segmenter_for(scale, min_area)``: one FlowerSegmenter per pair, made once."""
    from flower_seg_ros.core.pipeline import FlowerSegmenter

    segmenters = {}

    def segmenter_for(scale, set_min_area):
        key = (scale, set_min_area)
        if key not in segmenters:
            config = dataclasses.replace(options.base_config, scale=scale,
                                         rgr=options.rgr_base, min_flower_area=set_min_area,
                                         split_touching=split_touching,
                                         split_depth=split_depth)
            segmenters[key] = FlowerSegmenter(scorer, config)
        return segmenters[key]

    return segmenter_for


class _Timer:
    """Seconds per stage, summed over the run (the report's Time table)."""

    def __init__(self):
        self.totals = {}

    def add(self, name, seconds):
        self.totals[name] = self.totals.get(name, 0.0) + seconds


def _evaluation_sets(args, min_area, cache):
    """Return ``(mode, sets, description)``: the synthetic sets, or those of ``--data``."""
    if args.data is None:
        sets = synthetic_sets(args.species or list(SET_SIZES), args.images,
                              args.resolution_scale, min_area, args.scale, cache)
        return 'synthetic', sets, _synthetic_description(sets, args.resolution_scale)
    sets = data_sets(args.data, args.split, args.species if args.species else None,
                     args.images, args.scale, min_area)
    description = f'{args.data} (split {args.split}): ' + '; '.join(
        f'{s.name} {len(s.items)} images, network scale {s.network_scale:g}' for s in sets)
    return 'real dataset', sets, description


def _synthetic_description(sets, resolution_scale):
    """Return the report's description of the synthetic sets: seeds, sizes and scales."""
    from flower_seg_ros.core.synthetic import NATIVE_SHAPE

    shapes = []
    for s in sets:
        h, w = NATIVE_SHAPE[s.name]
        shapes.append(f'{s.name} {len(s.items)} images at '
                      f'{round(w * resolution_scale)}×{round(h * resolution_scale)}')
    return (f'synthetic validation scenes rendered by render_scene (seeds '
            f'{VAL_SEED_BASE} + 1000·species index + i, disjoint from the training '
            f'seeds): ' + '; '.join(shapes) +
            f'; resolution scale {resolution_scale:g} of native; network scale ' +
            ', '.join(f'{s.name} {s.network_scale:g}' for s in sets))


def _check_network_scales(sets, resolution_scale, config):
    """Raise ValueError for a set scored outside (0, 4]: at its scale or an extra scale."""
    for eval_set in sets:
        if not 0.0 < eval_set.network_scale <= 4.0:
            raise ValueError(f'{eval_set.name}: network scale {eval_set.network_scale:g} '
                             f'(after --resolution-scale {resolution_scale:g}) is outside '
                             '(0, 4]; use a larger --resolution-scale or set --scale')
        _check_extra_scales(config, eval_set.network_scale,
                            f"{eval_set.name}'s network scale {eval_set.network_scale:g}")


@dataclasses.dataclass(frozen=True)
class _HsvBaseline:
    """The tuned HSV baseline: its thresholds, F1 on its training images, the report's text."""

    thresholds: object
    train_f1: float
    description: str


def _tune_hsv_baseline(args, sets, progress, cache, timer):
    """Grid-search the HSV thresholds on AppleA training images; return an _HsvBaseline.

    The real AppleA training split of ``--data`` when it has one, else synthetic scenes.
    """
    train_samples = _real_hsv_training_images(args)
    train_scale = hsv_train_scale(args.resolution_scale if args.data is None else 1.0)
    if train_samples is None:
        hsv_source = (f'{args.hsv_train_images} synthetic AppleA training scenes (seeds '
                      f'{HSV_TRAIN_SEED_BASE}+i, rendered at {train_scale:g} of 5184×3456)')
    else:
        hsv_source = (f'the first {min(args.hsv_train_images, len(train_samples))} real AppleA '
                      f'training images of {args.data} (resized by 0.25)')
    print(f'flower-seg evaluate: HSV grid search on {hsv_source}', file=sys.stderr)
    thresholds, hsv_f1, hsv_seconds = tune_hsv(args.hsv_train_images, train_scale,
                                               progress, cache, train_samples)
    timer.add('HSV grid search (incl. rendering)', hsv_seconds)
    description = (
        f'thresholds {thresholds} grid-searched for F1 on {hsv_source}; training F1 '
        f'{100 * hsv_f1:.1f}%; applied to every image resized to '
        f'the same relative resolution (' + ', '.join(
            f'{s.name} ×{s.hsv_scale:g}' for s in sets) + '; mask upsampled back), so the '
        'size filter means about the same on every set')
    return _HsvBaseline(thresholds, hsv_f1, description)


def _real_hsv_training_images(args):
    """Return the real AppleA training split of ``--data``, or None (synthetic scenes)."""
    from flower_seg_ros.core.datasets import find_dataset

    if args.data is None:
        return None
    try:
        return find_dataset(args.data, species='AppleA', split='train')
    except ValueError:
        return None            # no real AppleA training split: synthetic scenes


def _real_photo_scores(args, options, segmenter_for, hsv, out_dir, timer, progress):
    """Return ``(summary, rows)`` of the labelled real photographs, (None, None) without them."""
    if args.real_photos is None:
        return None, None
    segmenter = segmenter_for(args.real_scale, options.min_area)
    real, rows = evaluate_real_photos(
        args.real_photos, segmenter,
        lambda image: apply_hsv(image, hsv.thresholds, min(1.0, args.real_scale)),
        args.tau0, args.real_overlays, out_dir, timer, progress,
        refinements=options.refinements, traces_dir=real_traces(args.real_traces))
    if args.real_looks:
        from flower_seg_ros.tools.lib.evaluate_looks import evaluate_looks
        start = time.perf_counter()
        real['looks'] = evaluate_looks(
            args.real_photos, segmenter, (options.refinements or ['none'])[0],
            traces_dir=real_traces(args.real_traces), progress=progress)
        timer.add('real photos: camera looks', time.perf_counter() - start)
    return real, rows


def real_traces(value):
    """Return the ``--real-traces`` folder: None for "none", or for a default that is absent."""
    if value == 'none':
        return None
    if value == str(DEFAULT_REAL_TRACES) and not DEFAULT_REAL_TRACES.is_dir():
        return None
    return value


def _flowerless_scores(args, options, segmenter_for, hsv, out_dir, timer, progress):
    """Return ``(summary, rows)`` of the flowerless photographs, (None, None) without them.

    Each unreadable file is reported on stderr.
    """
    if args.real_negatives is None:
        return None, None
    negatives, negative_rows = evaluate_negatives(
        args.real_negatives, segmenter_for(args.negatives_scale, options.min_area),
        lambda image: apply_hsv(image, hsv.thresholds, min(1.0, args.negatives_scale)),
        args.tau0, out_dir, timer, progress, refinements=options.refinements,
        look_alikes=args.negatives_look_alikes)
    for entry in negatives['skipped']:
        print(f'flower-seg evaluate: skipped {entry["path"]}: {entry["reason"]}',
              file=sys.stderr)
    return negatives, negative_rows


def _option_notes(args):
    """Return the report's notes on the options: reduced resolution, --scale, ``none``."""
    notes = []
    if args.resolution_scale != 1.0 and args.data is None:
        seen = ('the network sees the same pixels as at native resolution (its scale is '
                'divided by the same factor)' if args.scale is None else
                f'the network scale was set to {args.scale:g} (--scale)')
        notes.append(f'Scenes were rendered at {args.resolution_scale:g}× native resolution '
                     f'for speed; {seen}; RGR, the HSV baseline and the metrics work on the '
                     'reduced images.')
    elif args.scale is not None:
        notes.append(f'Network scale set to {args.scale:g} for every set (--scale).')
    if args.extra_scales:
        factors = ', '.join(f'{f:g}' for f in args.extra_scales)
        notes.append(f'Every image was also scored at {factors} times its network scale and '
                     'the raw scores of all the scales averaged (--extra-scales).')
    if 'none' in args.refinements:
        notes.append('`--refinements none` (plain fg > τ0) is the CNN (fg > τ0) row, reported '
                     'in every table anyway; it has no row of its own.')
    return notes


def _cache_note(cache):
    """Return the report's note on the cache: its hits and misses, or that there was none."""
    if cache.root is not None:
        return (f'Cache {cache.root}: {cache.hits} hits, {cache.misses} misses (rendered '
                'scenes and network scores; a hit skips rendering or the network, so the '
                'time below is that of a fresh run only when there are no hits).')
    return 'No cache was used: every scene was rendered and scored in this run.'


def _run_info(args, mode, data_description, model_path, model_sha, options, hsv, notes):
    """Return the report's ``info``: command, machine, model, data and methods of the run."""
    import torch

    return {
        'mode': mode, 'command': _command_line(),
        'date': datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M'),
        'machine': f'{platform.machine()}, {os.cpu_count()} CPU cores',
        'torch_threads': torch.get_num_threads(), 'device': args.device,
        'model': str(model_path), 'model_sha256': model_sha,
        'model_training': _model_training_info(model_path), 'data_description': data_description,
        'n_sets': options.rgr_base.n_sets, 'rgr_seed': options.rgr_base.seed,
        'tau_b': options.rgr_base.tau_b,
        'hsv_description': hsv.description, 'hsv_thresholds': str(hsv.thresholds),
        'hsv_train_f1': hsv.train_f1,
        'split_touching': args.split_touching, 'split_depth': args.split_depth,
        'resolution_scale': args.resolution_scale,
        'refinements': options.refinements, 'densecrf': dataclasses.asdict(options.densecrf),
        'crf_sweep': [list(point) for point in options.crf_grid], 'notes': notes}


def _command_line():
    """Return the command line of this run, as ``flower-seg evaluate ...`` when it was."""
    if len(sys.argv) > 1 and sys.argv[1] == 'evaluate':
        return 'flower-seg evaluate ' + ' '.join(shlex.quote(a) for a in sys.argv[2:])
    return ' '.join(shlex.quote(a) for a in sys.argv)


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


def _print_tables(results, negatives, out_dir, seconds):
    """Print Table 4 (and the false positives) on stderr, and where the report went."""
    print(render_table(results), file=sys.stderr)
    if negatives is not None:
        print(render_negatives_table(negatives), file=sys.stderr)
    print(f'flower-seg evaluate: wrote {out_dir / "report.md"} in {seconds:.0f} s',
          file=sys.stderr)
