"""``flower-seg bench-map``: per-tree counts of the bloom map on simulated rows, against truth.

For each seed one row is rendered (:class:`~flower_seg_ros.core.synthetic.row.RowDrive`) and
driven at 3 km/h with 4 frames a second; slower rates, 6 km/h (every second frame of the same
positions) and dropped frames are subsets of those frames, so every condition sees the same
flowers. Each condition maps its frames with a fresh
:class:`~flower_seg_ros.core.bloom_map.mapper.BloomMapper`, the detections going through the
segmenter's ``detections`` message and ``image_geometry`` as in the nodes, the poses from the
drive's odometry (noise, and a drift where named). Detections are either ideal (each visible
blossom's pixels in the frame, from the truth: what association alone can do) or the shipped
network's (``--network-seeds``: the pipeline at ``--scale`` on the 1 Hz frames, or the 2 Hz
ones with ``--network-hz 2``, as
``flower-seg map`` and the launch file's segmenter run it: the node's refinement work scales,
touching flowers split, ``--split-depth``; ``--scale auto`` chooses the scale as ``map``
does). Printed per
condition, means over the seeds: per-tree MAPE and R² against the visible truth, the sum of
the per-frame counts (what summing ``bloom_count`` gives), and by identity (each detection is
the true blossom most of its pixels show, a landmark the blossom most of its detections are):
the visible blossoms that have a landmark (found), those with a second one (twice), detected
blossoms left without one (lost), on the right tree, and the landmarks' median position
error. The mapper counts as the nodes do, a landmark seen in few of the frames that had it in
view weighing less (``--min-support``, 0: each landmark one flower). For the network, how its
regions go wrong: merged, split, empty; and its masks split by the true blossoms (the occluded
ones left out, :func:`~flower_seg_ros.core.bloom_map.scoring.truth_split`): what a perfect
separation of touching flowers would give. A second table says where each condition's count
comes from (:func:`~flower_seg_ros.core.bloom_map.scoring.count_budget`) and how the sparse
and the dense trees lean. Last, the mapper's CPU time per frame of 200
detections and per count of the flowers per tree.
"""

import sys

from flower_seg_ros.tools.lib.map_node_harness import camera_info_of

HELP = ('Measure the bloom map on simulated rows: per-tree count errors, double counts, rate '
        'and speed invariance, drift, mapper CPU per frame.')

KMH = 1 / 3.6
BASE_RATE = 4.0      # Hz of the rendered drive at 3 km/h


def add_arguments(parser):
    from flower_seg_ros.tools.options import add_model_option, add_split_options
    parser.add_argument('--seeds', type=int, default=3, help='rows rendered (default 3)')
    parser.add_argument('--trees', type=int, default=20, help='trees per row (default 20)')
    parser.add_argument('--width', type=int, default=1920,
                        help='image width, px (default 1920; height 3/4)')
    parser.add_argument('--network-seeds', type=int, default=0,
                        help='rows (of --seeds) also mapped with the network (default 0)')
    from flower_seg_ros.tools.options import scale_or_auto
    parser.add_argument('--network-hz', type=int, choices=(1, 2), default=1,
                        help='the network segments the 1 Hz frames (the conditions that '
                             'are subsets of them: 3 km/h at 1 and 0.5 Hz, 6 km/h at 2, 1 and '
                             '0.5 Hz) or the 2 Hz ones (every condition, at twice the time; '
                             'default 1)')
    parser.add_argument('--scale', type=scale_or_auto, default=1.0,
                        help='the network runs at this scale, or auto: chosen from three of '
                             "the first row's frames, as flower-seg map does (default 1.0)")
    # The network counts as flower-seg map and the launch file do.
    add_split_options(parser, map_counting=True)
    add_model_option(parser)
    from flower_seg_ros.core import defaults
    parser.add_argument('--min-support', type=float, nargs='+',
                        default=[defaults.BLOOM_MAP_MIN_SUPPORT], metavar='S',
                        help="the mapper's min_support; several map every condition with "
                             'each (default '
                             f'{defaults.BLOOM_MAP_MIN_SUPPORT:g}; 0: every landmark counts '
                             'as one)')
    parser.add_argument('--json', default=None, metavar='FILE', help='also write the figures')


def _conditions(n_frames, rng):
    """(name, frame indices, drift) of each condition, over the 4 Hz frames at 3 km/h."""
    every = list(range(n_frames))
    half = every[::2]
    dropped = sorted(rng.choice(half, size=len(half) // 2, replace=False).tolist())
    return [
        ('3 km/h, 2 Hz', half, 0.0),
        ('3 km/h, 1 Hz', every[::4], 0.0),
        ('3 km/h, 0.5 Hz', every[::8], 0.0),
        ('6 km/h, 2 Hz', every[::4], 0.0),
        ('6 km/h, 1 Hz', every[::8], 0.0),
        ('6 km/h, 0.5 Hz', every[::16], 0.0),
        ('3 km/h, 2 Hz, 50 % dropped', dropped, 0.0),
        ('3 km/h, 2 Hz, 1 % drift', half, 0.01),
    ]


def _rays(model, header, instances, scores):
    from flower_seg_ros import bloom_map_messages, segmenter_messages
    msg = segmenter_messages.detections_msg(header, instances, scores)
    return bloom_map_messages.detection_rays(model, msg)


def _header(stamp_ns):
    from std_msgs.msg import Header
    header = Header(frame_id='camera_optical_frame')
    header.stamp.sec, header.stamp.nanosec = divmod(int(stamp_ns), 10 ** 9)
    return header


def ideal_rays(drive, model):
    """Return the rays of every frame's ideal detections, the per-frame counts, blossom ids.

    Each visible blossom with pixels in the frame is one detection, made into the segmenter's
    ``detections`` message and its rays with ``model`` (a ``PinholeCameraModel``).
    """
    from flower_seg_ros.core.counting import FlowerInstance
    from flower_seg_ros.core.synthetic.row import frame_detections
    rays, counts, ids = [], [], []
    for frame in drive.frames():
        # The truth's visible blossoms are the ones a perfect detector finds.
        found = [d for d in frame_detections(frame.instances) if drive.visible[d[0]]]
        instances = [FlowerInstance(area=a, centroid=c, bbox=b) for _, a, c, b in found]
        rays.append(_rays(model, _header(frame.stamp_ns), instances, [1.0] * len(instances)))
        counts.append(len(instances))
        ids.append([blossom for blossom, _, _, _ in found])
    return rays, counts, ids


def _network_rays(drive, model, segmenter, indices):
    import time

    import numpy as np

    from flower_seg_ros.core.bloom_map.scoring import region_blossoms, truth_split
    from flower_seg_ros.core.blossom_recall import blossom_separation
    from flower_seg_ros.core.counting import instance_means
    from flower_seg_ros.core.synthetic.row import frame_detections
    rays, counts, ids, seconds = {}, {}, {}, []
    # The same masks split by the true blossoms, the occluded ones left out: what a perfect
    # separation of touching flowers would count (rays, counts, ids as for the network's).
    split = ({}, {}, {})
    # Where the counts go: regions counted against visible blossoms in the frame, the mask's
    # pixels against the blossoms' pixels, blossoms whose centre the mask covers; regions that
    # cover two or more blossoms (merged), show no blossom (empty), or show a blossom another
    # region of the frame shows more of (split).
    # And the visible blossoms as flower-seg evaluate tallies real ones (blossom_separation):
    # alone in their region, merged with another, split over several, in none.
    tally = dict.fromkeys(('regions', 'blossoms', 'touched', 'tp', 'marked', 'truth', 'merged',
                           'empty', 'split', 'alone', 'blossoms_merged', 'blossoms_split',
                           'blossoms_missed'), 0)
    for frame in drive.frames(indices):
        started = time.perf_counter()
        result = segmenter.segment(frame.image)
        seconds.append(time.perf_counter() - started)
        visible = [d for d in frame_detections(frame.instances) if drive.visible[d[0]]]
        truth = frame.instances > 0
        tally['regions'] += result.count.count
        tally['blossoms'] += len(visible)
        tally['touched'] += sum(bool(result.mask[int(round(r)), int(round(c))])
                                for _, _, (r, c), _ in visible)
        tally['tp'] += int(np.count_nonzero(result.mask & truth))
        tally['marked'] += int(np.count_nonzero(result.mask))
        tally['truth'] += int(np.count_nonzero(truth))
        blossom, covers = region_blossoms(result.count.labels, frame.instances)
        shown = blossom[blossom >= 0]
        tally['merged'] += int(np.count_nonzero(covers >= 2))
        tally['empty'] += int(np.count_nonzero(blossom < 0))
        tally['split'] += len(shown) - len(np.unique(shown))
        shown_ids = np.array([d[0] + 1 for d in visible], dtype=frame.instances.dtype)
        separation = blossom_separation(
            result.count.labels, np.where(np.isin(frame.instances, shown_ids), frame.instances, 0))
        tally['alone'] += separation['alone']
        for key in ('merged', 'split', 'missed'):
            tally[f'blossoms_{key}'] += separation[key]
        ids[frame.index] = blossom.tolist()
        rays[frame.index] = _rays(model, _header(frame.stamp_ns), result.count.instances,
                                  instance_means(result.count, result.scores.fg))
        counts[frame.index] = result.count.count
        perfect = truth_split(result.mask, frame.instances, drive.visible)
        split[0][frame.index] = _rays(model, _header(frame.stamp_ns), perfect.instances,
                                      [1.0] * perfect.count)
        split[1][frame.index] = perfect.count
        split[2][frame.index] = region_blossoms(perfect.labels, frame.instances)[0].tolist()
        print(f'  network: frame {frame.index}: {result.count.count} flowers, '
              f'{seconds[-1]:.1f} s', file=sys.stderr)
    return rays, counts, ids, seconds, tally, split


def _auto_segmenter(drive, segmenter, indices, args):
    """Choose the scale from three of the frames ``indices``, as ``flower-seg map`` does."""
    from dataclasses import replace

    from flower_seg_ros.core.pipeline import FlowerSegmenter
    from flower_seg_ros.core.scale_choice import choose_scale, probe_indices
    probes = [indices[i] for i in probe_indices(len(indices))]
    choice = choose_scale(segmenter, [frame.image for frame in drive.frames(probes)])
    args.scale = choice.scale if choice.scale is not None else segmenter.config.scale
    print(f'  network: --scale auto: {args.scale:g} (blossoms {choice.diameter or 0:.0f} px at '
          f'probe {choice.trusted})', file=sys.stderr)
    return FlowerSegmenter(segmenter.scorer, replace(segmenter.config, scale=args.scale))


def map_drive(drive, trees, rays, counts, indices, drift, ids, view, min_support):
    """Map frames ``indices`` of ``drive`` with a fresh mapper; return the figures (a dict).

    ``rays``/``counts`` per frame (:func:`ideal_rays` or the network's), the poses from the
    drive's odometry with scale ``drift``; ``ids``: the true blossom of each detection of each
    frame (-1: none), which the landmarks are scored by (a detection whose ray missed the
    canopy is not in the map, and is left out); ``view``: the camera's
    :class:`~flower_seg_ros.core.bloom_map.geometry.CameraView`, ``min_support`` the mapper's.
    """
    from flower_seg_ros.core.bloom_map.mapper import BloomMapper
    from flower_seg_ros.core.bloom_map.scoring import (count_budget, count_errors,
                                                       identity_matches)
    from flower_seg_ros.core.bloom_map.trees import assign_to_trees

    odometry = drive.odometry_path(drift)
    mapper = BloomMapper(trees, min_support=min_support)
    placed = {}                    # frame -> the true blossom of each detection in the map
    for index in indices:
        update = mapper.add_frame((index,), drive.odometry_camera_to_map(index, odometry),
                                  rays[index], view=view)
        placed[index] = [blossom for blossom, kept in zip(ids[index], update.placed) if kept]
    per_tree, _ = mapper.tree_counts()
    _, visible = drive.truth_per_tree()
    figures = count_errors(per_tree, visible)
    summed = sum(counts[i] for i in indices)
    figures['summed'] = 100.0 * summed / max(1, int(visible.sum()))
    positions, _ = mapper.landmark_positions()
    owner = assign_to_trees(positions[:, :2], trees, mapper.max_tree_distance)
    live = mapper.landmarks.indices(mapper.min_observations)
    observations = [(int(landmark), blossom) for index in indices
                    for landmark, blossom in zip(mapper.landmarks.frame_landmarks((index,)),
                                                 placed[index])]
    figures.update(identity_matches(
        [pair for pair in observations if pair[1] >= 0], dict(zip(live.tolist(), positions)),
        dict(zip(live.tolist(), owner)), drive.blossom_xyz, drive.blossom_tree,
        visible=drive.visible))
    # The per-tree counts hold the landmarks on a tree, the truth the visible blossoms on one:
    # so does the budget (its parts add up to the counts, before their rounding).
    on = owner >= 0
    budget = count_budget(observations, live[on], mapper.landmark_weights()[on],
                          drive.visible & (drive.blossom_tree >= 0))
    figures.update({f'budget_{key}': value for key, value in budget.items()})
    figures['per_tree'] = per_tree.tolist()
    return figures


def _mapper_cpu(drive, trees, rays, model, view):
    """Seconds per frame of 200 detections (rays + association) into a full row's map.

    And seconds per count of that map's flowers per tree (their views and weights).
    """
    import time

    import numpy as np

    from flower_seg_ros.core.bloom_map.mapper import BloomMapper
    from flower_seg_ros.core.counting import FlowerInstance
    mapper = BloomMapper(trees)
    for index in range(0, len(rays), 2):
        mapper.add_frame((index,), drive.odometry_camera_to_map(index), rays[index], view=view)
    rng = np.random.default_rng(0)
    c = drive.config
    instances = []
    for _ in range(200):
        r, col = rng.uniform(10, c.image_height - 10), rng.uniform(10, c.image_width - 10)
        instances.append(FlowerInstance(area=100, centroid=(r, col),
                                        bbox=(int(r) - 5, int(col) - 5, int(r) + 5,
                                              int(col) + 5)))
    from flower_seg_ros import bloom_map_messages, segmenter_messages
    # The message is the segmenter's work; the mapper's is its rays and the association.
    msg = segmenter_messages.detections_msg(_header(0), instances, [1.0] * 200)
    times = []
    for repeat in range(20):
        index = (repeat * 7) % len(rays)
        pose = drive.odometry_camera_to_map(index)
        started = time.process_time()
        frame_rays = bloom_map_messages.detection_rays(model, msg)
        mapper.add_frame(('cpu', repeat), pose, frame_rays, view=view)
        times.append(time.process_time() - started)
    counting = []
    for repeat in range(5):
        # A count works the weights out once per change of the map (later ones reuse them):
        # each is timed after a frame more.
        mapper.add_frame(('count', repeat), drive.odometry_camera_to_map(repeat), frame_rays,
                         view=view)
        started = time.process_time()
        mapper.tree_counts()
        counting.append(time.process_time() - started)
    return (float(np.median(times)), float(np.median(counting)), len(mapper.landmarks),
            mapper.landmarks.held_frames)


def run(args):
    import json

    import numpy as np

    from flower_seg_ros import bloom_map_messages
    from flower_seg_ros.core.bloom_map.trees import trees_along_row
    from flower_seg_ros.core.synthetic.row import RowDrive

    if args.seeds < 1 or args.trees < 2 or args.network_seeds > args.seeds \
            or not all(0.0 <= s <= 1.0 for s in args.min_support):
        print('flower-seg bench-map: need --seeds >= 1, --trees >= 2, --network-seeds <= '
              '--seeds, --min-support in [0, 1]', file=sys.stderr)
        return 2
    segmenter = None
    if args.network_seeds:
        import dataclasses

        from flower_seg_ros.core.defaults import BLOOM_MAP_CRF_BILATERAL_SRGB, DEFAULT_SCALE
        from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
        # As flower-seg map and the launch file's segmenter have it: the node's work scales
        # and a map's CRF colour width.
        densecrf = dataclasses.replace(PipelineConfig().densecrf,
                                       bilateral_srgb=BLOOM_MAP_CRF_BILATERAL_SRGB)
        segmenter = FlowerSegmenter.from_model_file(args.model, config=PipelineConfig(
            scale=DEFAULT_SCALE if args.scale == 'auto' else args.scale, densecrf=densecrf,
            split_touching=args.split_touching, split_depth=args.split_depth))
    results = {'truth': {}, 'network': {}, 'split_by_truth': {}}
    network_seconds = []
    cpu = None
    for seed in range(args.seeds):
        drive = RowDrive(trees=args.trees, image_width=args.width,
                         image_height=int(round(args.width * 3 / 4)), speed=3 * KMH,
                         rate=BASE_RATE, seed=seed)
        c = drive.config
        info = camera_info_of(c)
        model = bloom_map_messages.camera_model(info)
        view = bloom_map_messages.camera_view(model, info)
        trees = trees_along_row((0.0, c.camera_range), 0.0, c.tree_spacing, c.trees)
        flowers, visible = drive.truth_per_tree()
        print(f'seed {seed}: {int(visible.sum())} visible flowers ({int(flowers.sum())} '
              f'rendered), {len(drive.frame_times)} frames at 4 Hz', file=sys.stderr)
        rays, counts, ids = ideal_rays(drive, model)
        conditions = _conditions(len(rays), np.random.default_rng(seed))
        for name, indices, drift in conditions:
            for support in args.min_support:
                results['truth'].setdefault(_row(name, support, args), []).append(
                    map_drive(drive, trees, rays, counts, indices, drift, ids, view, support))
        if cpu is None:
            cpu = _mapper_cpu(drive, trees, rays, model, view)
        if seed < args.network_seeds:
            one_hz = sorted(set(conditions[1][1]))
            segmented = sorted(set(conditions[0][1])) if args.network_hz == 2 else one_hz
            if args.scale == 'auto':
                segmenter = _auto_segmenter(drive, segmenter, one_hz, args)
            net_rays, net_counts, net_ids, seconds, tally, split = _network_rays(
                drive, model, segmenter, segmented)
            totals = results.setdefault('network_frames', dict.fromkeys(tally, 0))
            for key, value in tally.items():
                totals[key] += value
            network_seconds += seconds
            for name, indices, drift in conditions:
                if not set(indices) <= set(segmented):
                    continue
                for support in args.min_support:
                    results['network'].setdefault(_row(name, support, args), []).append(
                        map_drive(drive, trees, net_rays, net_counts, indices, drift,
                                  net_ids, view, support))
                    results['split_by_truth'].setdefault(_row(name, support, args), []).append(
                        map_drive(drive, trees, *split[:2], indices, drift, split[2], view,
                                  support))
            results['network_seconds_per_frame'] = float(np.median(network_seconds))
    (results['mapper_cpu_s_per_200'], results['counting_cpu_s'], results['counting_flowers'],
     results['counting_frames']) = cpu
    _print(results, args)
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump(results, handle, indent=1)
    return 0


def _row(condition, support, args):
    """Return the row name of ``condition`` mapped at ``support`` (named when several)."""
    return condition if len(args.min_support) == 1 else f'{condition}, min_support {support:g}'


#: The rows of the tables: the kinds of detections, in order.
DETECTIONS = {'truth': 'ideal', 'network': 'network',
              'split_by_truth': 'network, split by truth'}


def _means(runs):
    """Return ``mean(key)``: a figure's mean over ``runs`` (the seeds of one condition)."""
    import numpy as np

    def mean(key):
        # A figure with nothing to measure in every run (R² of a row of trees with equal
        # counts) is NaN, printed as such.
        values = [r[key] for r in runs if not np.isnan(r[key])]
        return float(np.mean(values)) if values else float('nan')
    return mean


def _print(results, args):
    print(f'bloom map on simulated rows: {args.trees} trees, {args.seeds} seeds, '
          f'{args.width} px; per-tree counts against the visible truth')
    header = ('| detections | condition | MAPE % | R² | counted % of truth | summed bloom_count '
              '% | found % | twice % | lost % | right tree % | median error cm |')
    print(header)
    print('|' + '---|' * 11)
    rows = [(DETECTIONS[kind], name, _means(runs))
            for kind in DETECTIONS for name, runs in results.get(kind, {}).items()]
    for kind, name, mean in rows:
        print(f'| {kind} | {name} | {mean("mape"):.1f} '
              f'| {mean("r2"):.3f} | {mean("total"):.1f} | {mean("summed"):.0f} '
              f'| {mean("found"):.1f} | {mean("twice"):.1f} | {mean("lost"):.1f} '
              f'| {mean("right_tree"):.1f} | {100 * mean("median_error"):.1f} |')
    print('where the counts come from, percent of the visible truth (own + second + hidden + '
          "empty = counted); the trees' signed error, the third with the fewest visible "
          'flowers and the third with the most')
    print('| detections | condition | counted % | own % | second % | hidden % | empty % '
          '| missed % | sparse trees % | dense trees % |')
    print('|' + '---|' * 10)
    for kind, name, mean in rows:
        print(f'| {kind} | {name} | {mean("total"):.1f} | {mean("budget_own"):.1f} '
              f'| {mean("budget_second"):.1f} | {mean("budget_hidden"):.1f} '
              f'| {mean("budget_empty"):.1f} | {mean("budget_missed"):.1f} '
              f'| {mean("sparse_error"):+.1f} | {mean("dense_error"):+.1f} |')
    print(f'mapper CPU per frame of 200 detections (rays + association, one core): '
          f'{1000 * results["mapper_cpu_s_per_200"]:.1f} ms; counting the flowers per tree '
          f'({results["counting_flowers"]} landmarks, their views in the '
          f'{results["counting_frames"]} frames held): {1000 * results["counting_cpu_s"]:.1f} ms')
    if 'network_frames' in results:
        t = results['network_frames']
        blossoms = max(1, t['blossoms'])
        print(f'network per frame ({args.network_hz} Hz frames of the {args.network_seeds} '
              f'network row{"s" if args.network_seeds > 1 else ""}): {t["regions"]} flowers '
              f'counted for {t["blossoms"]} visible blossoms '
              f'({100 * t["regions"] / blossoms:.0f} %); mask pixel precision '
              f'{100 * t["tp"] / max(1, t["marked"]):.1f} %, recall '
              f'{100 * t["tp"] / max(1, t["truth"]):.1f} %; '
              f'{100 * t["touched"] / blossoms:.0f} % of the visible blossoms have their '
              'centre in the mask')
        regions = max(1, t['regions'])
        print(f'network regions: {100 * t["merged"] / regions:.0f} % cover two or more '
              f'blossoms, {100 * t["split"] / regions:.0f} % show a blossom another region of the '
              f'frame shows more of, {100 * t["empty"] / regions:.0f} % show none')
        print(f'network blossoms (as evaluate tallies real ones): '
              f'{100 * t["alone"] / blossoms:.0f} % alone in their region, '
              f'{100 * t["blossoms_merged"] / blossoms:.0f} % merged with another, '
              f'{100 * t["blossoms_split"] / blossoms:.0f} % split, '
              f'{100 * t["blossoms_missed"] / blossoms:.0f} % in none')
    if 'network_seconds_per_frame' in results:
        print(f'network: {results["network_seconds_per_frame"]:.1f} s per frame at scale '
              f'{args.scale:g} (median)')
