"""``flower-seg evaluate``: the paper's Table 4 on synthetic (or real) sets, τ0 sweep, overlays.

Synthetic mode (default) renders the validation sets AppleA (30 images), AppleB (18), Peach (24)
and Pear (18) (``--species YoungHD`` adds 12 scenes of a rendered young high-density orchard)
with :func:`render_scene` from fixed seeds (distinct from the training seeds) at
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
before/after table of a fine-tuning instead (:mod:`flower_seg_ros.tools.lib.evaluate_photos`);
else the Table 4 run is :func:`flower_seg_ros.tools.lib.evaluate_tables.run`.
"""

import sys

from flower_seg_ros.tools.lib import evaluate_tables
from flower_seg_ros.tools.lib.evaluate_real import (
    DEFAULT_REAL_NEGATIVES, DEFAULT_REAL_PHOTOS, DEFAULT_REAL_TRACES, REFINEMENTS)
from flower_seg_ros.tools.lib.evaluate_sets import default_cache_dir, EXTRA_SET_SIZES, SET_SIZES
from flower_seg_ros.tools.options import (add_extra_scales_option, add_model_option,
                                          add_refinement_options, add_scale_option,
                                          add_split_options)

HELP = ('Evaluate on the synthetic AppleA/AppleB/Peach/Pear validation sets (or --data ROOT): '
        'Table 4, count error, τ0 sweep plot, overlays, real-photo recall.')

DEFAULT_SWEEP = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)
# The --crf-sweep grid: DenseCRF bilateral colour width (srgb) × bilateral weight (compat).
DEFAULT_CRF_SWEEP_SRGB = (5.0, 8.0, 30.0)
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
    parser.add_argument('--species', nargs='+', default=None,
                        choices=tuple(SET_SIZES) + tuple(EXTRA_SET_SIZES),
                        help="sets to evaluate (default: the paper's four; YoungHD, a "
                             'rendered young high-density orchard, only when named)')
    parser.add_argument('--images', type=int, default=None, metavar='N',
                        help='use only the first N images of each set (default: 30/18/24/18)')
    parser.add_argument('--resolution-scale', type=float, default=1.0, metavar='F',
                        help='render synthetic scenes at F times native resolution (the '
                             'network scale is divided by F so the network sees the same '
                             'pixels); stated in the report (default 1.0)')
    add_scale_option(parser, text='image-to-network scale for every set, overriding the default '
                                  '(AppleA 0.25, the 2704×1520 sets 0.5, divided by the '
                                  'resolution scale; a plain images/+masks/ --data set 0.5)')
    add_extra_scales_option(parser)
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
                        help='bilateral colour widths of --crf-sweep (default 5 8 30)')
    parser.add_argument('--crf-sweep-compat', type=float, nargs='+',
                        default=list(DEFAULT_CRF_SWEEP_COMPAT), metavar='COMPAT',
                        help='bilateral weights of --crf-sweep (default 5 10)')
    parser.add_argument('--min-area', type=int, default=None,
                        help='smallest counted flower in native-resolution pixels (default '
                             "the pipeline's 30; scaled by F² with --resolution-scale)")
    add_split_options(parser)    # counts predictions and truth alike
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
    parser.add_argument('--real-looks', action='store_true',
                        help='with --real-photos: score the labelled photographs again under '
                             'each camera look (warm and cool light, over-exposure, hard sun, '
                             'phone sharpening and tone mapping, JPEG q50, half size) with the '
                             'first refinement: which looks the network misses blossoms in')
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


def run(args):
    from flower_seg_ros.tools.lib import evaluate_photos
    try:
        if evaluate_photos.wanted(args):
            return evaluate_photos.run(args)
    except ValueError as error:
        print(f'flower-seg evaluate: {error}', file=sys.stderr)
        return 2
    return evaluate_tables.run(args)
