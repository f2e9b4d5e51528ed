"""A whole simulated row of 20 trees through the bloom mapper, with ideal detections.

The detections are each visible blossom's own pixels in the frame (from the renderer's truth),
made into the segmenter's ``detections`` message and rays with ``image_geometry``, the poses
from the drive's noisy odometry: what the mapper alone does with a full row. ``flower-seg
bench-map`` measures the same at full size (docs/bloom-map.md).
"""

from flower_seg_ros import bloom_map_messages
from flower_seg_ros.core.bloom_map.trees import trees_along_row
from flower_seg_ros.core.synthetic.row import RowDrive
from flower_seg_ros.tools.bench_map import camera_info_of, ideal_rays, map_drive
import pytest


@pytest.fixture(scope='module')
def row():
    # 640 px: blossoms of ~6 px, a 2 Hz drive at 1.4 m/s (each flower in ~4 frames).
    drive = RowDrive(trees=20, image_width=640, image_height=480, seed=5)
    c = drive.config
    model = bloom_map_messages.camera_model(camera_info_of(c))
    trees = trees_along_row((0.0, c.camera_range), 0.0, c.tree_spacing, c.trees)
    return drive, trees, ideal_rays(drive, model)


def test_every_visible_flower_is_counted_once_on_its_tree(row):
    drive, trees, (rays, counts, ids) = row
    figures = map_drive(drive, trees, rays, counts, range(len(rays)), 0.0, ids)
    _, visible = drive.truth_per_tree()
    assert visible.sum() > 200 and (visible > 0).all()
    assert figures['mape'] <= 3.0, figures
    assert figures['found'] >= 98.0, figures    # nearly every visible flower has a landmark
    assert figures['twice'] <= 2.0 and figures['right_tree'] >= 95.0, figures
    assert figures['median_error'] <= 0.05, figures
    # The sum of the per-frame counts counts a flower once per frame that sees it.
    assert figures['summed'] > 250.0


def test_half_the_frames_give_the_same_counts(row):
    drive, trees, (rays, counts, ids) = row
    every = map_drive(drive, trees, rays, counts, range(len(rays)), 0.0, ids)
    half = map_drive(drive, trees, rays, counts, range(0, len(rays), 2), 0.0, ids)
    assert half['total'] == pytest.approx(every['total'], abs=5.0)
    assert half['summed'] == pytest.approx(every['summed'] / 2, rel=0.1)


def test_bench_map_maps_the_network_at_the_scale_map_would_choose(tmp_path, capsys):
    import json
    import re

    from flower_seg_ros import cli
    # A short row of small frames: the bench's whole path, ideal and network, in seconds.
    rc = cli.main(['bench-map', '--seeds', '1', '--trees', '2', '--width', '320',
                   '--network-seeds', '1', '--scale', 'auto', '--json', str(tmp_path / 'r.json')])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    chosen = re.search(r'network: --scale auto: ([0-9.]+) ', captured.err)
    assert chosen, captured.err
    assert f'per frame at scale {chosen.group(1)} (median)' in captured.out
    results = json.loads((tmp_path / 'r.json').read_text())
    assert set(results['network']) == {'3 km/h, 1 Hz', '3 km/h, 0.5 Hz', '6 km/h, 2 Hz',
                                       '6 km/h, 1 Hz', '6 km/h, 0.5 Hz'}
    for figures in results['network'].values():
        assert 0.0 <= figures[0]['found'] <= 100.0
