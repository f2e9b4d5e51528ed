"""``flower-seg map BAG... --trees FILE -o OUT``: flowers per tree from recorded row drives.

Runs the segmenter's pipeline and the bloom mapper over the bags, offline
(:mod:`flower_seg_ros.tools.lib.map_bags`): any rosbag2 with a camera topic
(``sensor_msgs/Image`` or ``CompressedImage``; by default the bag's one image topic), its
``camera_info`` beside it (image_transport's naming) and ``/tf`` + ``/tf_static`` that reach the
map frame from the images' ``frame_id``. Writes ``OUT/trees.csv`` (``tree_id``, ``row_id``,
``x``, ``y``, ``flowers``), ``OUT/trees.geojson``, ``OUT/bloom_map.png`` (flowers per tree and
where on the canopy, along each row) and ``OUT/map_state.json`` (a rerun goes on from it).
With ``--detections-topic T`` the bags' recorded ``vision_msgs/Detection2DArray`` on ``T``
(the segmenter node's, recorded live with its ``camera_info`` and ``/tf``) are mapped instead,
without segmenting (:func:`~flower_seg_ros.tools.lib.map_bags.run_detections`): a mapping
parameter tried again costs seconds, not the network's minutes.
The scale is chosen from a few of the frames (``--scale auto``, the default:
:func:`~flower_seg_ros.tools.segment.choose_scale`): a row camera's blossoms are as large as
its range and lens make them, not as the node's 0.5 for vehicle frames assumes. The scale
used is recorded in ``OUT/map_run.json``; a rerun that goes on from ``map_state.json`` keeps
it (more bags would otherwise probe other frames).
With ``--depth-topic`` (depth images aligned with the camera, REP 118 encodings) a frame's
flowers sit at their depth where its depth image (same stamp) gives one, else on the canopy.
A frame that cannot be decoded, has no camera info, an unusable one (no intrinsics, NaN, a
distortion model or ``D`` length it cannot rectify) or no transform is skipped, counted, and
the run goes on; so are ``/tf``, camera info and depth messages that do not deserialize, and
``/tf`` transforms whose stamps lie far outside the bag's time (left out, counted). A bag that
cannot be opened, or the trees file, stops it with exit status 2.

``--ray [ADDRESS]`` segments the frames on Ray actors (chunks of ``--chunk-frames`` frames by
recording time, as ``flower-seg segment --topic T --ray`` does) and maps them here in
recording order through the one-process run's code, so both give the same trees; a chunk that
fails every ``--retries`` is reported, exit status 1, and a rerun maps it.
"""

import sys

from flower_seg_ros.core import defaults
from flower_seg_ros.tools.lib.bag_chunks import DEFAULT_CHUNK_FRAMES
from flower_seg_ros.tools.options import add_ray_options, check_ray_options

HELP = ('Count the flowers per tree of row drives recorded as rosbag2 bags (segmenter + bloom '
        'mapper offline); writes trees.csv, trees.geojson and a heat map.')

#: Frames between two saves of OUT/map_state.json.
SAVE_EVERY = 10
#: The scale the run segments at, for a rerun that goes on from the state.
RUN_FILE = 'map_run.json'


def add_arguments(parser):
    from flower_seg_ros.tools.segment import add_pipeline_arguments
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='rosbag2 bags (folders with metadata.yaml, or .db3 / .mcap files)')
    parser.add_argument('--trees', required=True, metavar='FILE',
                        help='trees file: CSV (tree_id, row_id, x, y) or GeoJSON points, map '
                             'frame')
    parser.add_argument('-o', '--output', required=True, metavar='OUT',
                        help='output folder (created if needed)')
    parser.add_argument('--topic', default=None,
                        help="camera topic (default: the bag's one image topic)")
    parser.add_argument('--detections-topic', default=None, metavar='TOPIC',
                        help='map the vision_msgs/Detection2DArray recorded on TOPIC (e.g. '
                             "the segmenter node's /cam/detections, with its camera_info "
                             'and /tf, by ros2 bag record) instead of segmenting images: '
                             'no network, so the pipeline options and --ray do not apply')
    parser.add_argument('--depth-topic', default=None,
                        help='depth images aligned with the camera (sensor_msgs/Image 32FC1 m '
                             'or 16UC1 mm, e.g. /camera/depth/image_raw): flowers at their '
                             'depth where a frame has one, else on the canopy plane')
    parser.add_argument('--map-frame', default='map', help='frame of the trees (default map)')
    parser.add_argument('--gate', type=float, default=defaults.BLOOM_MAP_GATE,
                        help='a detection this close (m) to a flower is that flower '
                             f'(default {defaults.BLOOM_MAP_GATE:g})')
    parser.add_argument('--min-observations', type=int,
                        default=defaults.BLOOM_MAP_MIN_OBSERVATIONS,
                        help='frames that must see a flower before it counts (default '
                             f'{defaults.BLOOM_MAP_MIN_OBSERVATIONS})')
    parser.add_argument('--max-tree-distance', type=float,
                        default=defaults.BLOOM_MAP_MAX_TREE_DISTANCE,
                        help='a flower farther (m) from every trunk is on no tree (default '
                             f'{defaults.BLOOM_MAP_MAX_TREE_DISTANCE:g})')
    parser.add_argument('--min-support', type=float, default=defaults.BLOOM_MAP_MIN_SUPPORT,
                        help='a flower seen in fewer than this share of the frames that had '
                             'it in view counts as that share (a piece of a flower other '
                             'frames saw whole); 0: every flower counts as one (default '
                             f'{defaults.BLOOM_MAP_MIN_SUPPORT:g})')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    add_pipeline_arguments(parser, auto_scale='always', map_counting=True)
    parser.add_argument('--chunk-frames', type=int, default=DEFAULT_CHUNK_FRAMES,
                        help='frames per unit of work, by recording time (default '
                             f'{DEFAULT_CHUNK_FRAMES})')
    add_ray_options(
        parser, 'Ray',
        ray_help='segment the frames on Ray: a new local Ray without ADDRESS, else the '
                 'cluster at ADDRESS (e.g. 10.0.0.5:6379 or auto); mapped here',
        retries_help='times a failed chunk is sent out again, and a dead actor restarted '
                     '(default 2)')


def _check_options(args):
    """Refuse Ray options out of range, or without ``--ray``, and a bad ``--chunk-frames``.

    ``--detections-topic`` maps recorded detections: no camera topic, no Ray.
    """
    check_ray_options(args)
    if args.chunk_frames < 1:
        raise ValueError(f'--chunk-frames: must be >= 1, got {args.chunk_frames}')
    if args.detections_topic is not None:
        for option, given in (('--topic', args.topic is not None),
                              ('--ray', args.ray is not None)):
            if given:
                raise ValueError(f'{option}: not with --detections-topic (recorded detections '
                                 'are mapped here, without segmenting)')


def run(args):
    from pathlib import Path

    from flower_seg_ros.core.bloom_map.mapper import BloomMapper
    from flower_seg_ros.core.bloom_map.trees import read_trees, TreesFileError
    from flower_seg_ros.tools.lib import map_bags
    from flower_seg_ros.tools.lib.bag_chunks import plan_chunks
    from flower_seg_ros.tools.lib.bag_io import BagInputError, open_image_topic
    from flower_seg_ros.tools.segment import build_config

    try:
        _check_options(args)
        auto = args.scale in (None, 'auto')
        if auto:
            args.scale = None             # every other option is checked before the probes
        config = build_config(args)
        trees = read_trees(args.trees)
        mapper = BloomMapper(trees, gate=args.gate, min_observations=args.min_observations,
                             max_tree_distance=args.max_tree_distance,
                             min_support=args.min_support)
        infos, total = [], 0
        for bag in args.bags:
            if args.detections_topic:
                total += map_bags.check_detections_topic(bag, args.detections_topic)
            else:
                topic = args.topic or map_bags.image_topic_of(bag, args.depth_topic)
                infos.append(open_image_topic(bag, topic))
                total += infos[-1].count
            if args.depth_topic:
                map_bags.check_depth_topic(bag, args.depth_topic)
        chunks = plan_chunks(infos, args.chunk_frames)
    except (ValueError, TreesFileError, BagInputError) as error:
        print(f'flower-seg map: {error}', file=sys.stderr)
        return 2
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    state = out / 'map_state.json'
    going_on = state.exists()
    if going_on:
        try:
            mapper.load(state)
        except ValueError as error:
            print(f'flower-seg map: {error}; remove it to start over', file=sys.stderr)
            return 2
        print(f'flower-seg map: going on from {state} ({mapper.landmarks.frames} frames done)',
              file=sys.stderr)
    if not args.detections_topic:
        try:
            config = _run_scale(args, out / RUN_FILE, auto, going_on, infos)
        except ValueError as error:     # the run file, or the model file of the probes
            print(f'flower-seg map: {error}', file=sys.stderr)
            return 2
    bags_mapper = map_bags.BagsMapper(mapper, args.map_frame, lambda: mapper.save(state),
                                      SAVE_EVERY, depth_topic=args.depth_topic)
    try:
        failed = _map_chunks(args, config, chunks, bags_mapper, total)
    except (ValueError, BagInputError) as error:   # the model file, the Ray address, a bag
        print(f'flower-seg map: {error}', file=sys.stderr)
        return 2
    mapper.save(state)
    _write_outputs(out, mapper)
    counts, unassigned = mapper.tree_counts()
    stats = bags_mapper.stats
    print(f'{int(counts.sum())} flowers on {len(trees)} trees ({unassigned} on no tree) from '
          f'{stats["mapped"]} frames; skipped: {stats["bad"]} undecodable, '
          f'{stats["no_info"]} without camera info, {stats["no_tf"]} without a transform, '
          f'{stats["bad_info"]} with an unusable camera info'
          + (f'; left out {stats["bad_messages"]} /tf, camera info or depth messages that '
             'do not deserialize or stamps far outside the bag' if stats['bad_messages']
             else '')
          + (f'; {stats["with_depth"]} at their depth ({stats["depth_errors"]} depth images '
             'that do not decode)' if args.depth_topic else '')
          + f'; wrote {out / "trees.csv"}')
    for chunk, reason in failed:
        print(f'  failed: {chunk.describe()}: {reason}', file=sys.stderr)
    return 1 if failed else 0


def _run_scale(args, run_file, auto, going_on, infos):
    """Settle the scale of the run; return its config.

    ``--scale auto`` probes the frames (:func:`~flower_seg_ros.tools.segment.choose_scale`),
    except in a run that goes on from its state: that one keeps the scale ``run_file``
    recorded, so frames mapped before and after a rerun (with more bags, say) are segmented
    alike. The scale used is recorded in ``run_file``.
    """
    import json

    from flower_seg_ros.tools.segment import build_config, choose_scale

    if auto and going_on and run_file.exists():
        try:
            args.scale = float(json.loads(run_file.read_text())['scale'])
        except (ValueError, KeyError, TypeError) as error:
            raise ValueError(f'{run_file}: no scale to go on at ({error}); remove it, or give '
                             '--scale') from None
        print(f'flower-seg map: --scale auto: going on at {args.scale:g}, the scale the run '
              f'chose first ({run_file.name})', file=sys.stderr)
    elif auto:
        choose_scale(args, 'map', infos)
    config = build_config(args)
    tmp = run_file.with_name(run_file.name + '.tmp')
    tmp.write_text(json.dumps({'scale': config.scale}) + '\n')
    tmp.replace(run_file)
    return config


def _map_chunks(args, config, chunks, bags_mapper, total):
    """Segment and map the chunks, here or on Ray; return the failed (chunk, reason)."""
    from tqdm import tqdm

    from flower_seg_ros.tools.lib import map_bags

    bar = tqdm(total=total, unit='frame', desc='map', file=sys.stderr,
               disable=args.no_progress, dynamic_ncols=True)

    def log(text):
        tqdm.write(text.replace('flower-seg segment:', 'flower-seg map:', 1), file=sys.stderr)

    try:
        if args.detections_topic:
            map_bags.run_detections(args.bags, args.detections_topic, bags_mapper, bar)
            return []
        if args.ray is not None:
            return map_bags.run_on_ray(args, config, chunks, bags_mapper, bar, log)
        from flower_seg_ros.core.pipeline import FlowerSegmenter
        segmenter = FlowerSegmenter.from_model_file(args.model, device=args.device,
                                                    config=config)
        failed = map_bags.run_here(segmenter, chunks, bags_mapper, bar)
        for chunk, reason in failed:
            log(f'flower-seg map: {reason}')
        return failed
    finally:
        bar.close()


def _write_outputs(out, mapper):
    from flower_seg_ros.core.bloom_map.trees import write_trees
    from flower_seg_ros.tools.lib.bloom_heatmap import write_heatmap

    counts, _ = mapper.tree_counts()
    write_trees(out / 'trees.csv', mapper.trees, counts)
    write_trees(out / 'trees.geojson', mapper.trees, counts)
    positions, _ = mapper.landmark_positions()
    write_heatmap(out / 'bloom_map.png', mapper.trees, counts, positions)
