"""``flower-seg simulate-row -o DIR``: a rendered drive along a row, as a rosbag2 with its truth.

Writes ``DIR/bag/`` (rosbag2, MCAP: the camera's images, ``camera_info``, ``/tf`` and
``/tf_static``; with ``--depth`` also ``/camera/depth/image_raw``, 32FC1 metres, each image's
header; :mod:`flower_seg_ros.tools.lib.row_bag`), ``DIR/trees.csv`` (``tree_id``,
``row_id``, ``x``, ``y`` of each trunk in the map frame) and ``DIR/truth.csv`` (``tree_id``,
``flowers`` = blossoms rendered on the tree, ``visible_flowers`` = those some frame sees
unoccluded). The scene: :mod:`flower_seg_ros.core.synthetic.row`.
"""

import sys

HELP = ('Render a drive along an orchard row (flowers placed in 3-D on the trees) as a '
        'rosbag2 bag, with the trees file and the per-tree truth.')


def add_arguments(parser):
    from flower_seg_ros.core.synthetic.row_config import RowDriveConfig
    d = RowDriveConfig()
    parser.add_argument('-o', '--output', required=True, metavar='DIR',
                        help='output folder (created; must not hold a bag already)')
    parser.add_argument('--trees', type=int, default=d.trees, help=f'trees in the row '
                        f'(default {d.trees})')
    parser.add_argument('--spacing', type=float, default=d.tree_spacing,
                        help=f'metres between trunks (default {d.tree_spacing:g})')
    parser.add_argument('--speed', type=float, default=d.speed, metavar='M_PER_S',
                        help=f'driving speed, m/s (default {d.speed:g})')
    parser.add_argument('--rate', type=float, default=d.rate, metavar='HZ',
                        help=f'camera frames per second (default {d.rate:g})')
    parser.add_argument('--seed', type=int, default=d.seed, help='scene and noise seed')
    parser.add_argument('--range', type=float, default=d.camera_range, dest='camera_range',
                        help=f'camera to canopy, m (default {d.camera_range:g})')
    parser.add_argument('--height', type=float, default=d.camera_height, dest='camera_height',
                        help=f'camera height, m (default {d.camera_height:g})')
    parser.add_argument('--width', type=int, default=d.image_width,
                        help=f'image width, px (default {d.image_width}; height 3/4 of it)')
    parser.add_argument('--hfov', type=float, default=d.hfov_deg,
                        help=f'horizontal field of view, degrees (default {d.hfov_deg:g})')
    parser.add_argument('--odometry-noise', type=float, default=d.odometry_noise,
                        help='odometry random walk, m per sqrt(m) driven '
                             f'(default {d.odometry_noise:g})')
    parser.add_argument('--odometry-drift', type=float, default=d.odometry_drift,
                        help='odometry scale error, e.g. 0.01 = 1 %% long '
                             f'(default {d.odometry_drift:g})')
    parser.add_argument('--raw', action='store_true',
                        help='sensor_msgs/Image (rgb8) instead of JPEG CompressedImage')
    parser.add_argument('--depth', action='store_true',
                        help="also write each frame's depth image (/camera/depth/image_raw, "
                             "32FC1 metres, 0 = no depth) with the image's header")
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')


def run(args):
    import csv
    from pathlib import Path

    from flower_seg_ros.core.synthetic.row import RowDrive, RowDriveConfig
    from flower_seg_ros.tools.lib.row_bag import write_row_bag

    out = Path(args.output)
    if (out / 'bag').exists():
        print(f'error: {out / "bag"} exists already; choose another output folder',
              file=sys.stderr)
        return 2
    try:
        config = RowDriveConfig(
            trees=args.trees, tree_spacing=args.spacing, speed=args.speed, rate=args.rate,
            camera_range=args.camera_range, camera_height=args.camera_height,
            image_width=args.width, image_height=int(round(args.width * 3 / 4)),
            hfov_deg=args.hfov, odometry_noise=args.odometry_noise,
            odometry_drift=args.odometry_drift, seed=args.seed)
    except ValueError as error:
        print(f'error: {error}', file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    print(f'rendering a row of {config.trees} trees ({config.view_width:.2f} m of canopy per '
          f'frame)...', file=sys.stderr)
    drive = RowDrive(config)
    bar = None
    if not args.no_progress:
        from tqdm import tqdm
        bar = tqdm(total=len(drive.frame_times), unit='frame', desc='frames', file=sys.stderr)

    def progress(done, total):
        if bar is not None:
            bar.update(1)

    try:
        written = write_row_bag(out / 'bag', drive, compressed=not args.raw, progress=progress,
                                depth=args.depth)
    finally:
        if bar is not None:
            bar.close()
    from flower_seg_ros.core.bloom_map.trees import write_trees, trees_along_row
    trees = trees_along_row((0.0, config.camera_range), 0.0, config.tree_spacing,
                            config.trees)
    flowers, visible = drive.truth_per_tree()
    write_trees(out / 'trees.csv', trees)
    with open(out / 'truth.csv', 'w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(['tree_id', 'row_id', 'x', 'y', 'flowers', 'visible_flowers'])
        for tree, n, v in zip(trees, flowers, visible):
            writer.writerow([tree.tree_id, tree.row_id, f'{tree.x:.4f}', f'{tree.y:.4f}',
                             int(n), int(v)])
    print(f'wrote {out / "bag"} ({written} frames), {out / "trees.csv"}, {out / "truth.csv"} '
          f'({int(flowers.sum())} flowers, {int(visible.sum())} visible)')
    return 0
