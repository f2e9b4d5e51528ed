"""``flower-seg segment INPUT... -o OUT``: segment and count flowers in image files or folders.

For every image the full pipeline runs (portraits -> network -> fusion -> softmax ->
refinement (``--refinement``: RGR by default, DenseCRF, both, or none) -> counting) and the tool
writes ``OUT/<stem>_mask.png`` (0/255, the input's size), with
``--overlay`` also ``OUT/<stem>_overlay.jpg`` (flowers tinted, instance centroids marked), and
``OUT/counts.csv`` with one row per input (file, flower_count, flower_pixel_fraction, seconds,
status, error, mask), here or with ``--ray`` on a Ray cluster, with the same CSV: see
:mod:`flower_seg_ros.tools.lib.segment_images`. An unreadable or otherwise failing file is
reported on stderr and in its CSV row; the other files are still processed and the exit code
is 1.

With ``--topic`` the inputs are rosbag2 recordings (sqlite3 or MCAP) and the camera topic's
frames are segmented instead, here or with ``--ray`` on a Ray cluster: see
:mod:`flower_seg_ros.tools.lib.segment_bags`.
"""

import sys

HELP = ('Segment and count flowers in image files or folders, or in a camera topic of rosbag2 '
        'bags (--topic; --ray for a Ray cluster); writes masks or a result bag + CSV.')

#: ``--crf-*`` options: option suffix -> DenseCRFParams field.
CRF_OPTIONS = {
    'gaussian-sxy': ('gaussian_sxy', float, 'smoothness kernel width, image pixels (default 3)'),
    'gaussian-compat': ('gaussian_compat', float, 'smoothness kernel weight, 0 = off (default 3)'),
    'bilateral-sxy': ('bilateral_sxy', float,
                      'appearance kernel width, image pixels (default 80)'),
    'bilateral-srgb': ('bilateral_srgb', float,
                       'appearance kernel colour width, 8-bit RGB units (default 13)'),
    'bilateral-compat': ('bilateral_compat', float,
                         'appearance kernel weight, 0 = off (default 10)'),
    'iterations': ('iterations', int, 'mean-field iterations (default 5)'),
    'work-scale': ('work_scale', float, 'resolution the CRF runs at, as a fraction of the image '
                   'in (0, 1] (default: half of --scale, at most 1: 0.25 at the default scale '
                   '0.5, as the node; 1.0 = full resolution, ~10x slower)'),
}

#: Refinement resolutions unless ``--rgr-work-scale`` / ``--crf-work-scale`` say otherwise,
#: as factors of ``--scale`` (capped at 1): at the default scale 0.5 they are the node's
#: defaults (RGR 0.5, CRF 0.25; the CRF's measured to refine FruitCount and the real
#: negatives as well as 0.5 at a third of the time, README). Following the scale keeps the
#: refinement at the network's level of detail, so a 5184x3456 photo at scale 0.25 is
#: refined at the same number of pixels per flower as a 2704x1520 frame at 0.5.
RGR_WORK_SCALE_PER_SCALE = 1.0
CRF_WORK_SCALE_PER_SCALE = 0.5


def add_arguments(parser):
    parser.add_argument('inputs', nargs='+', metavar='INPUT',
                        help='image files and/or folders of images; with --topic, rosbag2 '
                             'bags (folders with metadata.yaml, or .db3 / .mcap files)')
    parser.add_argument('-o', '--output', required=True, metavar='OUT',
                        help='output folder (created if needed)')
    parser.add_argument('--model', default=None, metavar='PATH',
                        help='network weights file (default: the weights shipped in the package)')
    parser.add_argument('--tau0', type=float, default=None,
                        help='RGR vote threshold tau0 in (0, 1) (default 0.3, as in the paper); '
                             'tau_F = 1.25 tau0')
    parser.add_argument('--scale', type=float, default=None,
                        help='image-to-network scale factor (default 0.5, for 2704x1520 '
                             'GoPro-like frames; use 0.25 for 5184x3456 AppleA-like photos)')
    parser.add_argument('--portrait-size', type=int, default=None,
                        help='portrait side r in network pixels (default 321)')
    parser.add_argument('--overlap', type=float, default=None,
                        help='portrait overlap fraction s in [0, 0.5) (default 0.10)')
    parser.add_argument('--sets', type=int, default=None,
                        help='number of RGR Monte Carlo sets (default 10)')
    parser.add_argument('--seed', type=int, default=None, help='RGR random seed (default 0)')
    parser.add_argument('--rgr-work-scale', type=float, default=None,
                        help='resolution RGR runs at, as a fraction of the image in (0, 1] '
                             '(default: --scale, at most 1; 1.0 = full resolution as the '
                             'paper)')
    parser.add_argument('--refinement', default='rgr+densecrf',
                        choices=('rgr', 'densecrf', 'rgr+densecrf', 'none'),
                        help='refinement of the scores: rgr (the paper), densecrf (fully '
                             'connected CRF on the softmax), rgr+densecrf (the CRF on the RGR '
                             'mean vote; the default, chosen on real photographs) or none '
                             '(score > tau0)')
    for suffix, (_, kind, text) in CRF_OPTIONS.items():
        parser.add_argument(f'--crf-{suffix}', type=kind, default=None,
                            help=f'DenseCRF {text}')
    parser.add_argument('--min-area', type=int, default=None,
                        help='smallest flower counted, in image pixels (default 30)')
    parser.add_argument('--split-touching', action='store_true',
                        help='split touching flowers when counting')
    parser.add_argument('--device', default='cpu', help="torch device, e.g. 'cpu' or 'cuda'")
    parser.add_argument('--batch-size', type=int, default=None,
                        help='portraits per network batch (default 8)')
    parser.add_argument('--overlay', action='store_true',
                        help='also write <stem>_overlay.jpg (tinted flowers + centroids)')
    parser.add_argument('--recursive', action='store_true',
                        help='look for images in sub-folders of folder inputs too')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--timings', action='store_true',
                        help='print per-stage seconds of each image (network, fusion + '
                             'softmax, refinement and its stages, counting, reading and '
                             'writing) and their medians at the end')
    bags = parser.add_argument_group('rosbag2 input (with --topic)')
    bags.add_argument('--topic', default=None,
                      help='camera topic of the bags (sensor_msgs/Image or CompressedImage), '
                           'e.g. /cam/image_raw; OUT/counts.csv gets one row per frame and a '
                           'rerun skips the frames it holds')
    bags.add_argument('--write-bag', default=None, metavar='DIR',
                      help='also write DIR/<bag name>, a bag with <ns>/mask (mono8) and '
                           '<ns>/flowers (PoseArray) on the input headers and times')
    bags.add_argument('--write-bag-storage', default='mcap', choices=('mcap', 'sqlite3'),
                      help='storage format of the result bags (default mcap)')
    bags.add_argument('--chunk-frames', type=int, default=None,
                      help='frames per unit of work, by recording time (default 50)')
    ray = parser.add_argument_group('Ray (image files, or bags with --topic)')
    ray.add_argument('--ray', nargs='?', const='', default=None, metavar='ADDRESS',
                     help='run the images (or the bag chunks) on Ray: a new local Ray without '
                          'ADDRESS, else the cluster at ADDRESS (e.g. 10.0.0.5:6379 or auto)')
    ray.add_argument('--workers', type=int, default=None,
                     help='Ray actors, one network each (default: cluster CPUs / '
                          '--cpus-per-worker)')
    ray.add_argument('--cpus-per-worker', type=float, default=1.0,
                     help='CPUs Ray reserves per actor (default 1)')
    ray.add_argument('--retries', type=int, default=2,
                     help='times a failed Ray task (an image or a chunk) is sent out again, '
                          'and a dead actor restarted (default 2)')


def build_config(args):
    """Return the PipelineConfig for the parsed arguments (None = the pipeline's defaults)."""
    import dataclasses

    from flower_seg_ros.core.pipeline import PipelineConfig
    from flower_seg_ros.core.portraits import check_scale
    from flower_seg_ros.core.refinement import DenseCRFParams, RGRParams

    scale = check_scale(PipelineConfig().scale if args.scale is None else args.scale)
    rgr_work_scale = (min(1.0, RGR_WORK_SCALE_PER_SCALE * scale)
                      if args.rgr_work_scale is None else args.rgr_work_scale)
    rgr_changes = {name: value for name, value in (
        ('tau0', args.tau0), ('n_sets', args.sets), ('seed', args.seed)) if value is not None}
    try:
        rgr = dataclasses.replace(RGRParams(), work_scale=rgr_work_scale, **rgr_changes)
    except ValueError as error:
        name, _, reason = str(error).partition(':')
        option = {'work_scale': '--rgr-work-scale', 'n_sets': '--sets'}.get(name, f'--{name}')
        raise ValueError(f'{option}:{reason}') from None
    changes = {name: value for name, value in (
        ('portrait_size', args.portrait_size), ('overlap', args.overlap), ('scale', args.scale),
        ('batch_size', args.batch_size), ('min_flower_area', args.min_area)) if value is not None}
    if args.split_touching:
        changes['split_touching'] = True
    crf_changes = {'work_scale': min(1.0, CRF_WORK_SCALE_PER_SCALE * scale)}
    for suffix, (name, _, _) in CRF_OPTIONS.items():
        value = getattr(args, 'crf_' + suffix.replace('-', '_'), None)
        if value is not None:
            crf_changes[name] = value
    try:
        densecrf = DenseCRFParams(**crf_changes)
    except ValueError as error:
        # Name the option rather than the field: '--crf-work-scale: must lie in ...'.
        name, _, reason = str(error).partition(':')
        option = next((f'--crf-{suffix}' for suffix, (field, _, _) in CRF_OPTIONS.items()
                       if field == name), name)
        raise ValueError(f'{option}:{reason}') from None
    return dataclasses.replace(PipelineConfig(), rgr=rgr, refinement=args.refinement,
                               densecrf=densecrf, **changes)


def _check_options(args):
    """Refuse options that do not fit the input (bag-only ones without ``--topic``, ...)."""
    from flower_seg_ros.tools.lib.bag_io import is_bag
    if args.workers is not None and args.workers < 1:
        raise ValueError(f'--workers: must be >= 1, got {args.workers}')
    if args.retries < 0:
        raise ValueError(f'--retries: must be >= 0, got {args.retries}')
    if not args.cpus_per_worker > 0:
        raise ValueError(f'--cpus-per-worker: must be > 0, got {args.cpus_per_worker}')
    if args.workers is not None and args.ray is None:
        raise ValueError('--workers needs --ray')
    if args.topic is None:
        for name in ('write_bag', 'chunk_frames'):
            if getattr(args, name, None) is not None:
                raise ValueError(f'--{name.replace("_", "-")} needs --topic (bag input)')
        bags = [item for item in args.inputs if is_bag(item)]
        if bags:
            raise ValueError(f'{bags[0]} is a rosbag2 bag: name its camera topic with --topic')
        if args.timings and args.ray is not None:
            raise ValueError('--timings times the stages in this process: not with --ray')
        return
    if args.chunk_frames is None:
        args.chunk_frames = 50
    if args.chunk_frames < 1:
        raise ValueError(f'--chunk-frames: must be >= 1, got {args.chunk_frames}')
    if args.overlay:
        raise ValueError('--overlay is for image files; with --topic use --write-bag')


def run(args):
    try:
        config = build_config(args)
        _check_options(args)
    except ValueError as error:
        print(f'flower-seg segment: {error}', file=sys.stderr)
        return 2
    if args.topic is not None:
        from flower_seg_ros.tools.lib import segment_bags
        return segment_bags.run(args, config)
    from flower_seg_ros.tools.lib import segment_images
    return segment_images.run(args, config)
