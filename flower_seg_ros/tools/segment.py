"""``flower-seg segment INPUT... -o OUT``: segment and count flowers in image files or folders.

The scale is chosen from the images themselves unless ``--scale`` gives it (``auto``, the
default for image files: :func:`choose_scale`; bags take the node's default unless given
``--scale auto``, which probes a few of their frames).

For every image the full pipeline runs (portraits -> network -> fusion -> softmax ->
refinement (``--refinement``: RGR then a DenseCRF by default, RGR, DenseCRF or none) ->
counting) with the shipped defaults (``PipelineConfig()``) and the tool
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

from flower_seg_ros.core.defaults import DEFAULT_SCALE
from flower_seg_ros.tools.options import (
    add_extra_scales_option, add_model_option, add_ray_options, add_refinement_options,
    add_scale_option, add_split_options, check_ray_options, crf_params, option_error)

HELP = ('Segment and count flowers in image files or folders, or in a camera topic of rosbag2 '
        'bags (--topic; --ray for a Ray cluster); writes masks or a result bag + CSV.')


def add_arguments(parser):
    parser.add_argument('inputs', nargs='+', metavar='INPUT',
                        help='image files and/or folders of images; with --topic, rosbag2 '
                             'bags (folders with metadata.yaml, or .db3 / .mcap files)')
    parser.add_argument('-o', '--output', required=True, metavar='OUT',
                        help='output folder (created if needed)')
    add_pipeline_arguments(parser, auto_scale='files')
    _add_output_arguments(parser)


def add_pipeline_arguments(parser, auto_scale=None, map_counting=False):
    """Add the pipeline's options (model, scale, tau0, refinement, counting, device...).

    :func:`build_config` makes the ``PipelineConfig`` of them; ``flower-seg map`` takes them
    too. ``auto_scale`` offers ``--scale auto`` (:func:`choose_scale`): ``'files'``, the
    default for image files, bags at the node's scale (``segment``); ``'always'``, the default
    for every input (``map``). ``map_counting``: the counting defaults are a map's
    (:data:`~flower_seg_ros.core.defaults.BLOOM_MAP_SPLIT_TOUCHING`,
    ``BLOOM_MAP_SPLIT_DEPTH``), with ``--no-split-touching`` to count unsplit, the
    refinement's work scales default to the node's instead of following the scale, and the
    CRF's colour width to a map's (``BLOOM_MAP_CRF_BILATERAL_SRGB``).
    """
    if auto_scale not in (None, 'files', 'always'):
        raise ValueError(f"auto_scale: expected None, 'files' or 'always', got {auto_scale!r}")
    add_model_option(parser)
    parser.add_argument('--tau0', type=float, default=None,
                        help='RGR vote threshold tau0 in (0, 1) (default 0.3, as in the paper); '
                             'tau_F = 1.25 tau0')
    if auto_scale:
        default = ('the default for image files; bags: '
                   f'{DEFAULT_SCALE:g}, the node default, unless auto' if auto_scale == 'files'
                   else 'the default')
        add_scale_option(parser, auto=True, text=(
            f'image-to-network scale factor, or auto ({default}: chosen so that the blossoms '
            'a first pass finds on a few of the images or frames are about 40 network px '
            'across). 0.5 suits 2704x1520 vehicle frames, 0.75 phone photos, 0.25 5184x3456 '
            'photographs'))
    else:
        add_scale_option(parser, text=(
            f'image-to-network scale factor (default {DEFAULT_SCALE:g}, the node default); '
            'choose it so that blossoms are about 40 network px across'))
    add_extra_scales_option(parser)
    parser.add_argument('--portrait-size', type=int, default=None,
                        help='portrait side r in network pixels (default 321)')
    parser.add_argument('--overlap', type=float, default=None,
                        help='portrait overlap fraction s in [0, 0.5) (default 0.10)')
    parser.add_argument('--sets', type=int, default=None,
                        help='number of RGR Monte Carlo sets (default 10)')
    parser.add_argument('--seed', type=int, default=None, help='RGR random seed (default 0)')
    # The refinement's resolutions follow --scale (core.defaults.refinement_work_scales); a
    # map's are the segmenter node's, as bloom_map.launch.py runs it: at scale 1.5 on a
    # simulated row they counted better (docs/bloom-map.md#measured).
    add_refinement_options(parser, work_scales='shipped' if map_counting else 'follow-scale',
                           map_counting=map_counting)
    parser.add_argument('--min-area', type=int, default=None,
                        help='smallest flower counted, in image pixels (default 30)')
    add_split_options(parser, map_counting)
    parser.add_argument('--device', default='cpu', help="torch device, e.g. 'cpu' or 'cuda'")
    parser.add_argument('--batch-size', type=int, default=None,
                        help='portraits per network batch (default 8)')


def _add_output_arguments(parser):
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
                      help='also write DIR/<bag name>, a bag with <ns>/mask (mono8), '
                           '<ns>/flowers (PoseArray) and <ns>/detections '
                           '(vision_msgs/Detection2DArray, where vision_msgs is installed) on '
                           'the input headers and times')
    bags.add_argument('--write-bag-storage', default='mcap', choices=('mcap', 'sqlite3'),
                      help='storage format of the result bags (default mcap)')
    bags.add_argument('--chunk-frames', type=int, default=None,
                      help='frames per unit of work, by recording time (default 50)')
    add_ray_options(
        parser, 'Ray (image files, or bags with --topic)',
        ray_help='run the images (or the bag chunks) on Ray: a new local Ray without '
                 'ADDRESS, else the cluster at ADDRESS (e.g. 10.0.0.5:6379 or auto)',
        retries_help='times a failed Ray task (an image or a chunk) is sent out again, and a '
                     'dead actor restarted (default 2)')


def build_config(args):
    """Return the PipelineConfig of the parsed arguments: ``PipelineConfig()`` changed by them.

    Unless ``--rgr-work-scale`` / ``--crf-work-scale`` say otherwise, the refinement follows
    ``--scale`` as :func:`~flower_seg_ros.core.scale_choice.scaled_config` has it (its
    resolutions and, where the CRF's follows, its appearance width, unless
    ``--crf-bilateral-sxy`` is given): at the default scale they are the shipped ones.
    Raises ValueError naming the option for a value out of range.
    """
    import dataclasses

    from flower_seg_ros.core.pipeline import PipelineConfig
    from flower_seg_ros.core.portraits import check_scale
    from flower_seg_ros.core.scale_choice import scaled_config

    shipped = PipelineConfig()
    if args.scale == 'auto':
        raise ValueError('--scale auto: the scale must be chosen first (choose_scale)')
    scale = check_scale(shipped.scale if args.scale is None else args.scale)
    # The refinement follows the scale; a given --crf-work-scale stops its width following too.
    following = scaled_config(shipped, scale,
                              follow_width=getattr(args, 'crf_work_scale', None) is None)
    rgr_changes = {name: value for name, value in (
        ('work_scale', args.rgr_work_scale), ('tau0', args.tau0), ('n_sets', args.sets),
        ('seed', args.seed)) if value is not None}
    try:
        rgr = dataclasses.replace(following.rgr, **rgr_changes)
    except ValueError as error:
        # tau_F is 1.25 tau0: a tau0 that puts it below tau_B is the option at fault.
        options = {'work_scale': '--rgr-work-scale', 'n_sets': '--sets', 'tau0': '--tau0',
                   'tau_f': '--tau0', 'seed': '--seed'}
        raise option_error(error, options) from None
    changes = {name: value for name, value in (
        ('portrait_size', args.portrait_size), ('overlap', args.overlap),
        ('batch_size', args.batch_size), ('min_flower_area', args.min_area),
        ('extra_scales', args.extra_scales)) if value is not None}
    if args.split_touching:
        changes['split_touching'] = True
    changes['split_depth'] = args.split_depth
    densecrf = crf_params(args, following.densecrf)
    try:
        return dataclasses.replace(following, rgr=rgr, refinement=args.refinement,
                                   densecrf=densecrf, **changes)
    except ValueError as error:
        options = {'portrait_size': '--portrait-size', 'overlap': '--overlap',
                   'batch_size': '--batch-size', 'extra_scales': '--extra-scales',
                   'min_flower_area': '--min-area', 'split_depth': '--split-depth'}
        raise option_error(error, options) from None


def _check_options(args):
    """Refuse options that do not fit the input (bag-only ones without ``--topic``, ...)."""
    from flower_seg_ros.tools.lib.bag_io import is_bag
    check_ray_options(args)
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


def choose_scale(args, tool='segment', topics=None):
    """For ``--scale auto``: set ``args.scale`` from a first pass over a few of the inputs.

    Probes up to :data:`~flower_seg_ros.core.scale_choice.PROBE_IMAGES` images spread over
    the inputs (the image files ``args.inputs``, or the frames of ``topics``, the
    :class:`~flower_seg_ros.tools.lib.bag_io.TopicInfo` of the bags' camera topics) with the
    shipped pipeline (:func:`flower_seg_ros.core.scale_choice.choose_scale`) and says on
    stderr what it saw. Inputs that cannot be read are passed over here (the run itself
    reports them); without a readable one, or without flowers at any probe scale, the default
    scale is kept.
    """
    from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
    from flower_seg_ros.core import scale_choice

    images = _probe_image_files(args) if topics is None else _probe_bag_frames(topics)
    args.scale = DEFAULT_SCALE
    if not images:
        print(f'flower-seg {tool}: --scale auto: no readable image to choose the scale from; '
              f'keeping {DEFAULT_SCALE:g}', file=sys.stderr)
        return
    segmenter = FlowerSegmenter.from_model_file(args.model, device=args.device,
                                                config=PipelineConfig())
    choice = scale_choice.choose_scale(segmenter, images)
    seen = ', '.join(f'{p["scale"]:g}: {p["flowers"]} flowers'
                     + (f' {p["diameter"]:.0f} px' if p['flowers'] else '')
                     for p in choice.probes)
    if choice.scale is None:
        print(f'flower-seg {tool}: --scale auto: no flowers in {len(images)} probe images '
              f'({seen}); keeping {DEFAULT_SCALE:g}', file=sys.stderr)
    else:
        args.scale = choice.scale
        print(f'flower-seg {tool}: --scale auto: {choice.scale:g} (blossoms '
              f'{choice.diameter:.0f} px at probe {choice.trusted:g}; probes {seen}; '
              f'{len(images)} images)', file=sys.stderr)


def _probe_image_files(args):
    from flower_seg_ros.core import scale_choice
    from flower_seg_ros.tools.lib.segment_images import collect_inputs, read_image

    files, _ = collect_inputs(args.inputs, args.recursive)
    images = []
    for index in scale_choice.probe_indices(len(files)):
        try:
            images.append(read_image(files[index])[0])
        except (OSError, ValueError):
            continue
    return images


def _probe_bag_frames(topics):
    from flower_seg_ros.core import scale_choice
    from flower_seg_ros.tools.lib.bag_io import BagInputError, probe_frames

    images = []
    try:
        for image in probe_frames(topics, scale_choice.probe_indices(
                sum(info.count for info in topics))):
            images.append(image)
    except BagInputError:
        pass                    # a damaged bag: the frames read before the damage still count
    return images


def _bag_topics(args):
    """Return the camera topics of the bags that open and hold ``args.topic``."""
    from flower_seg_ros.tools.lib.bag_io import BagInputError, open_image_topic

    topics = []
    for bag in args.inputs:
        try:
            topics.append(open_image_topic(bag, args.topic))
        except BagInputError:
            continue
    return topics


def run(args):
    try:
        auto = args.scale == 'auto' or (args.scale is None and args.topic is None)
        if auto:
            args.scale = None             # every other option is checked before the probes
        config = build_config(args)
        _check_options(args)
        if auto:
            choose_scale(args, topics=None if args.topic is None else _bag_topics(args))
            config = build_config(args)
    except ValueError as error:
        print(f'flower-seg segment: {error}', file=sys.stderr)
        return 2
    if args.topic is not None:
        from flower_seg_ros.tools.lib import segment_bags
        return segment_bags.run(args, config)
    from flower_seg_ros.tools.lib import segment_images
    return segment_images.run(args, config)
