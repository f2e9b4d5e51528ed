"""The command-line options several ``flower-seg`` sub-commands share, defined once.

* :func:`add_model_option`: ``--model PATH``, the network weights (default: the shipped ones);
* :func:`add_scale_option`: ``--scale``, image -> network pixels; :func:`add_extra_scales_option`:
  ``--extra-scales``, multi-scale inference;
* :func:`add_refinement_options`: ``--refinement`` (one of
  :data:`~flower_seg_ros.core.defaults.METHODS`), ``--rgr-work-scale`` and the DenseCRF
  options ``--crf-*`` (:data:`CRF_OPTIONS`, ``--crf-work-scale``);
* :func:`add_split_options`: ``--split-touching`` / ``--split-depth``, per frame or for a map;
* :func:`crf_params`: the ``DenseCRFParams`` those options give; :func:`option_error`: a
  parameter's ValueError worded with the option's name.

Their defaults are the shipped pipeline's (:mod:`flower_seg_ros.core.defaults`, what
``PipelineConfig()`` is built from); this module imports nothing heavy, as ``flower-seg`` builds
every sub-command's parser at each call.
"""

import argparse

from flower_seg_ros.core.defaults import (
    BLOOM_MAP_CRF_BILATERAL_SRGB, BLOOM_MAP_SPLIT_DEPTH, BLOOM_MAP_SPLIT_TOUCHING,
    CRF_WORK_SCALE_PER_SCALE, DEFAULT_REFINEMENT, DEFAULT_SCALE, DEFAULT_SPLIT_DEPTH, METHODS,
    refinement_work_scales, RGR_WORK_SCALE_PER_SCALE)

#: ``--crf-*`` weight options: option suffix -> (DenseCRFParams field, type, help). The defaults
#: the helps name are DenseCRFParams's (test/test_tool_options.py checks them).
CRF_OPTIONS = {
    'gaussian-sxy': ('gaussian_sxy', float, 'smoothness kernel width, image pixels (default 3)'),
    'gaussian-compat': ('gaussian_compat', float, 'smoothness kernel weight, 0 = off (default 3)'),
    'bilateral-sxy': ('bilateral_sxy', float,
                      'appearance kernel width, image pixels (default 80), or 80 x '
                      'sqrt(0.5 / scale) where the CRF resolution follows --scale'),
    'bilateral-srgb': ('bilateral_srgb', float,
                       'appearance kernel colour width, 8-bit RGB units (default 8)'),
    'bilateral-compat': ('bilateral_compat', float,
                         'appearance kernel weight, 0 = off (default 10)'),
    'iterations': ('iterations', int, 'mean-field iterations (default 5)'),
}

#: How ``--rgr-work-scale`` and ``--crf-work-scale`` default (see :func:`add_refinement_options`).
WORK_SCALE_DEFAULTS = ('follow-scale', 'shipped', 'paper')

REFINEMENT_HELP = ('refinement of the scores: rgr (the paper), densecrf (fully connected CRF on '
                   'the softmax), rgr+densecrf (the CRF on the RGR mean vote; the default, '
                   'chosen on real photographs) or none (score > tau0)')


def add_model_option(parser, purpose='network weights file'):
    """Add ``--model PATH`` (default None: the weights shipped in the package)."""
    parser.add_argument('--model', default=None, metavar='PATH',
                        help=f'{purpose} (default: the weights shipped in the package)')


def scale_or_auto(text):
    """Parse a ``--scale`` value: a number, or ``auto`` (chosen from the blossoms)."""
    if text == 'auto':
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'auto', got {text!r}") from None


def add_scale_option(parser, default=None, text=None, auto=False):
    """Add ``--scale`` (image -> network pixels; None: the pipeline's); ``text``: its help.

    ``auto``: the option also takes ``auto`` (the tool chooses the scale from a first pass,
    :mod:`flower_seg_ros.core.scale_choice`; ``text`` should say so).
    """
    if text is None:
        text = (f'image-to-network scale factor (default {DEFAULT_SCALE:g}, for 2704x1520 '
                'vehicle frames; 0.75 for phone photos, 0.25 for 5184x3456 photographs)')
    parser.add_argument('--scale', type=scale_or_auto if auto else float, default=default,
                        help=text)


def add_extra_scales_option(parser):
    """Add ``--extra-scales F [F ...]``: multiples of the scale the image is also scored at."""
    parser.add_argument('--extra-scales', type=float, nargs='+', default=None, metavar='F',
                        help='also score each image at these multiples of --scale and average '
                             'the scores of all the scales (multi-scale inference; 1.5: one '
                             'pass 1.5x finer, about 3.5x the network time; default: --scale '
                             'alone)')


def add_refinement_options(parser, refinement=True, rgr_work_scale=True, crf_weights=True,
                           crf_work_scale=True, work_scales='follow-scale', map_counting=False):
    """Add ``--refinement``, ``--rgr-work-scale``, the ``--crf-*`` weights, ``--crf-work-scale``.

    ``refinement`` ... ``crf_work_scale`` choose which. ``work_scales`` (one of
    :data:`WORK_SCALE_DEFAULTS`) says how the two work scales default: ``follow-scale``: None,
    the tool follows ``--scale`` (:func:`~flower_seg_ros.core.defaults.refinement_work_scales`,
    what ``segment`` does); ``shipped``: the shipped pipeline's numbers; ``paper``: None, the
    parameter classes' full resolution (the Table 4 comparisons of ``evaluate``).
    ``map_counting``: the CRF's colour width defaults to a map's
    (:data:`~flower_seg_ros.core.defaults.BLOOM_MAP_CRF_BILATERAL_SRGB`).
    """
    if work_scales not in WORK_SCALE_DEFAULTS:
        raise ValueError(f'work_scales: expected one of {WORK_SCALE_DEFAULTS}, '
                         f'got {work_scales!r}')
    rgr_default, crf_default = refinement_work_scales(DEFAULT_SCALE)
    if refinement:
        parser.add_argument('--refinement', default=DEFAULT_REFINEMENT, choices=METHODS,
                            help=REFINEMENT_HELP)
    if rgr_work_scale:
        text = 'resolution RGR runs at, as a fraction of the image in (0, 1] (default: '
        text += {'follow-scale': f'{RGR_WORK_SCALE_PER_SCALE:g} x --scale, at most 1; 1.0 = '
                                 'full resolution as the paper)',
                 'shipped': f'{rgr_default:g}, the node default)',
                 'paper': '1, full resolution as the paper)'}[work_scales]
        parser.add_argument('--rgr-work-scale', type=float,
                            default=rgr_default if work_scales == 'shipped' else None,
                            help=text)
    if crf_weights:
        for suffix, (_, kind, text) in CRF_OPTIONS.items():
            default = None
            if suffix == 'bilateral-srgb' and map_counting:
                default = BLOOM_MAP_CRF_BILATERAL_SRGB
                text = text.replace('(default 8)', f'(default {default:g} for a map)')
            parser.add_argument(f'--crf-{suffix}', type=kind, default=default,
                                help=f'DenseCRF {text}')
    if crf_work_scale:
        text = 'DenseCRF resolution, as a fraction of the image in (0, 1] (default: '
        text += {'follow-scale': f'{CRF_WORK_SCALE_PER_SCALE:g} x --scale, at most 1: '
                                 f'{crf_default:g} at the default scale {DEFAULT_SCALE:g}, as '
                                 'the node; 1.0 = full resolution, ~10x slower)',
                 'shipped': f'{crf_default:g}, the node default)',
                 'paper': '1, full resolution)'}[work_scales]
        parser.add_argument('--crf-work-scale', type=float,
                            default=crf_default if work_scales == 'shipped' else None,
                            help=text)


def add_split_options(parser, map_counting=False):
    """Add ``--split-touching`` and ``--split-depth``: how touching flowers are counted.

    The defaults are the pipeline's (unsplit, :data:`DEFAULT_SPLIT_DEPTH`) or, with
    ``map_counting``, a map's (:data:`BLOOM_MAP_SPLIT_TOUCHING`, :data:`BLOOM_MAP_SPLIT_DEPTH`),
    with ``--no-split-touching`` to count unsplit.
    """
    split_touching, split_depth = ((BLOOM_MAP_SPLIT_TOUCHING, BLOOM_MAP_SPLIT_DEPTH)
                                   if map_counting else (False, DEFAULT_SPLIT_DEPTH))
    parser.add_argument('--split-touching', action='store_true', default=split_touching,
                        help='split touching flowers when counting' +
                             (' (the default for maps)' if split_touching else ''))
    if map_counting:
        parser.add_argument('--no-split-touching', dest='split_touching',
                            action='store_false', help='count touching flowers as one')
    parser.add_argument('--split-depth', type=float, default=split_depth,
                        help='with --split-touching: pixels a distance peak must rise above '
                             f'its saddle to count as a flower (default {split_depth:g}'
                             '; smaller splits more)')


def option_error(error, options):
    """Return ``error`` (``'field: reason'``) as ``ValueError('--option: reason')``.

    ``options`` maps a parameter field to its option; a field it lacks is kept as it is.
    """
    name, _, reason = str(error).partition(':')
    return ValueError(f'{options.get(name, name)}:{reason}')


def crf_params(args, base=None):
    """Return ``base`` (a DenseCRFParams, default the class's) with the ``--crf-*`` values given.

    ``--crf-work-scale`` too when the parser has it. Raises ValueError naming the option
    (``--crf-work-scale: must lie in ...``) for a value out of range.
    """
    import dataclasses

    from flower_seg_ros.core.refinement import DenseCRFParams

    base = DenseCRFParams() if base is None else base
    options = {field: f'--crf-{suffix}' for suffix, (field, _, _) in CRF_OPTIONS.items()}
    options['work_scale'] = '--crf-work-scale'
    changes = {}
    for field, option in options.items():
        value = getattr(args, option[2:].replace('-', '_'), None)
        if value is not None:
            changes[field] = value
    try:
        return dataclasses.replace(base, **changes)
    except ValueError as error:
        raise option_error(error, options) from None


def add_ray_options(parser, title, ray_help, retries_help):
    """Add the Ray options (``--ray [ADDRESS] --workers --cpus-per-worker --retries``).

    ``segment`` and ``map`` share them (:mod:`flower_seg_ros.tools.lib.ray_pool` reads them);
    :func:`check_ray_options` checks them.
    """
    ray = parser.add_argument_group(title)
    ray.add_argument('--ray', nargs='?', const='', default=None, metavar='ADDRESS',
                     help=ray_help)
    ray.add_argument('--workers', type=int, default=None,
                     help='Ray actors, one network each (default: cluster CPUs / '
                          '--cpus-per-worker)')
    ray.add_argument('--cpus-per-worker', type=float, default=1.0,
                     help='CPUs Ray reserves per actor (default 1)')
    ray.add_argument('--retries', type=int, default=2, help=retries_help)
    return ray


def check_ray_options(args):
    """Raise ValueError for a Ray option out of range, or given without ``--ray``."""
    if args.workers is not None and args.workers < 1:
        raise ValueError(f'--workers: must be >= 1, got {args.workers}')
    if args.retries < 0:
        raise ValueError(f'--retries: must be >= 0, got {args.retries}')
    if not args.cpus_per_worker > 0:
        raise ValueError(f'--cpus-per-worker: must be > 0, got {args.cpus_per_worker}')
    if args.workers is not None and args.ray is None:
        raise ValueError('--workers needs --ray')
