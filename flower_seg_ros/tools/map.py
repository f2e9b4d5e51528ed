"""``flower-seg map BAG... --trees FILE -o OUT``: flowers per tree from recorded row drives.

Runs the segmenter's pipeline and the bloom mapper over the bags, offline
(:mod:`flower_seg_ros.tools.lib.map_bags`): any rosbag2 with a camera topic
(``sensor_msgs/Image`` or ``CompressedImage``; by default the bag's one image topic), its
``camera_info`` beside it (image_transport's naming) and ``/tf`` + ``/tf_static`` that reach the
map frame from the images' ``frame_id``. Writes ``OUT/trees.csv`` (``tree_id``, ``row_id``,
``x``, ``y``, ``flowers``), ``OUT/trees.geojson``, ``OUT/bloom_map.png`` (flowers per tree and
where on the canopy, along each row) and ``OUT/map_state.json`` (a rerun goes on from it).
A frame that cannot be decoded, has no camera info or no transform is skipped, counted, and
the run goes on; a bag that cannot be opened, or the trees file, stops it with exit status 2.
"""

import sys

from flower_seg_ros.core.bloom_map import mapper as core

HELP = ('Count the flowers per tree of row drives recorded as rosbag2 bags (segmenter + bloom '
        'mapper offline); writes trees.csv, trees.geojson and a heat map.')

#: Frames between two saves of OUT/map_state.json.
SAVE_EVERY = 10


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
    parser.add_argument('--map-frame', default='map', help='frame of the trees (default map)')
    parser.add_argument('--gate', type=float, default=core.DEFAULT_GATE,
                        help='a detection this close (m) to a flower is that flower '
                             f'(default {core.DEFAULT_GATE:g})')
    parser.add_argument('--min-observations', type=int, default=core.DEFAULT_MIN_OBSERVATIONS,
                        help='frames that must see a flower before it counts (default '
                             f'{core.DEFAULT_MIN_OBSERVATIONS})')
    parser.add_argument('--max-tree-distance', type=float,
                        default=core.DEFAULT_MAX_TREE_DISTANCE,
                        help='a flower farther (m) from every trunk is on no tree (default '
                             f'{core.DEFAULT_MAX_TREE_DISTANCE:g})')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    add_pipeline_arguments(parser)


def run(args):
    from pathlib import Path

    from flower_seg_ros.core.bloom_map.trees import read_trees, TreesFileError
    from flower_seg_ros.tools.lib import map_bags
    from flower_seg_ros.tools.lib.bag_io import BagInputError, open_image_topic
    from flower_seg_ros.tools.segment import build_config

    try:
        config = build_config(args)
        trees = read_trees(args.trees)
        mapper = core.BloomMapper(trees, gate=args.gate, min_observations=args.min_observations,
                                  max_tree_distance=args.max_tree_distance)
        topics = []
        for bag in args.bags:
            topic = args.topic or map_bags.image_topic_of(bag)
            open_image_topic(bag, topic)
            topics.append(topic)
    except (ValueError, TreesFileError, BagInputError) as error:
        print(f'flower-seg map: {error}', file=sys.stderr)
        return 2
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    state = out / 'map_state.json'
    if state.exists():
        try:
            mapper.load(state)
        except ValueError as error:
            print(f'flower-seg map: {error}; remove it to start over', file=sys.stderr)
            return 2
        print(f'flower-seg map: going on from {state} ({mapper.landmarks.frames} frames done)',
              file=sys.stderr)
    from flower_seg_ros.core.pipeline import FlowerSegmenter
    segmenter = FlowerSegmenter.from_model_file(args.model, device=args.device, config=config)
    stats = _map_bags(args, segmenter, mapper, topics, state)
    mapper.save(state)
    _write_outputs(out, mapper)
    counts, unassigned = mapper.tree_counts()
    print(f'{int(counts.sum())} flowers on {len(trees)} trees ({unassigned} on no tree) from '
          f'{stats["mapped"]} frames; skipped: {stats["bad"]} undecodable, '
          f'{stats["no_info"]} without camera info, {stats["no_tf"]} without a transform; '
          f'wrote {out / "trees.csv"}')
    return 0


def _map_bags(args, segmenter, mapper, topics, state):
    from flower_seg_ros import bloom_map_messages as messages, segmenter_messages
    from flower_seg_ros.core.counting import instance_means
    from flower_seg_ros.tools.lib import map_bags
    from flower_seg_ros.tools.lib.bag_io import open_image_topic, read_frames
    from std_msgs.msg import Header

    stats = {'mapped': 0, 'bad': 0, 'no_info': 0, 'no_tf': 0}
    total = sum(open_image_topic(bag, topic).count for bag, topic in zip(args.bags, topics))
    bar = None
    if not args.no_progress:
        from tqdm import tqdm
        bar = tqdm(total=total, unit='frame', desc='map', file=sys.stderr)
    try:
        for bag, topic in zip(args.bags, topics):
            geometry = map_bags.read_geometry(bag, map_bags.camera_info_topic(topic))

            for frame in read_frames(bag, topic):
                if bar is not None:
                    bar.update(1)
                header = Header(frame_id=frame.frame_id)
                header.stamp.sec, header.stamp.nanosec = frame.stamp
                key = messages.frame_key(header)
                if key in mapper.landmarks:
                    continue
                if frame.image is None:
                    stats['bad'] += 1
                    continue
                info = map_bags.camera_info_at(geometry, frame.stamp)
                if info is None:
                    stats['no_info'] += 1
                    continue
                stamped, _ = map_bags.lookup_camera(geometry, args.map_frame, frame.frame_id,
                                                    frame.stamp)
                if stamped is None:
                    stats['no_tf'] += 1
                    continue
                result = segmenter.segment(frame.image)
                detections = segmenter_messages.detections_msg(
                    header, result.count.instances, instance_means(result.count,
                                                                   result.scores.fg))
                rays = messages.detection_rays(messages.camera_model(info), detections)
                mapper.add_frame(key, messages.transform_of(stamped), rays)
                stats['mapped'] += 1
                if stats['mapped'] % SAVE_EVERY == 0:
                    mapper.save(state)
    finally:
        if bar is not None:
            bar.close()
    return stats


def _write_outputs(out, mapper):
    from flower_seg_ros.core.bloom_map.trees import write_trees
    from flower_seg_ros.tools.lib.bloom_heatmap import write_heatmap

    counts, _ = mapper.tree_counts()
    write_trees(out / 'trees.csv', mapper.trees, counts)
    write_trees(out / 'trees.geojson', mapper.trees, counts)
    positions, _ = mapper.landmark_positions()
    write_heatmap(out / 'bloom_map.png', mapper.trees, counts, positions)
