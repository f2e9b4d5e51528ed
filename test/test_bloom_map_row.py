"""A whole simulated row of 20 trees through the bloom mapper, with ideal detections.

The detections are each visible blossom's own pixels in the frame (from the renderer's truth),
made into the segmenter's ``detections`` message and rays with ``image_geometry``, the poses
from the drive's noisy odometry: what the mapper alone does with a full row. ``flower-seg
bench-map`` measures the same at full size (docs/bloom-map.md).
"""

from flower_seg_ros import bloom_map_messages
from flower_seg_ros.core.bloom_map.trees import trees_along_row
from flower_seg_ros.core.defaults import BLOOM_MAP_MIN_SUPPORT as MIN_SUPPORT
from flower_seg_ros.core.synthetic.row import RowDrive
from flower_seg_ros.tools.bench_map import camera_info_of, ideal_rays, map_drive
import pytest


@pytest.fixture(scope='module')
def row():
    # 640 px: blossoms of ~6 px, a 2 Hz drive at 1.4 m/s (each flower in ~4 frames).
    drive = RowDrive(trees=20, image_width=640, image_height=480, seed=5)
    c = drive.config
    info = camera_info_of(c)
    model = bloom_map_messages.camera_model(info)
    trees = trees_along_row((0.0, c.camera_range), 0.0, c.tree_spacing, c.trees)
    return drive, trees, ideal_rays(drive, model), bloom_map_messages.camera_view(model, info)


def mapped(row, indices, min_support=MIN_SUPPORT):
    drive, trees, (rays, counts, ids), view = row
    return map_drive(drive, trees, rays, counts, indices, 0.0, ids, view, min_support)


@pytest.mark.parametrize('min_support', [MIN_SUPPORT, 0.0])
def test_every_visible_flower_is_counted_once_on_its_tree(row, min_support):
    drive, trees, (rays, counts, ids), view = row
    figures = mapped(row, range(len(rays)), min_support)
    _, visible = drive.truth_per_tree()
    assert visible.sum() > 200 and (visible > 0).all()
    assert figures['mape'] <= 3.0, figures
    assert figures['found'] >= 98.0, figures    # nearly every visible flower has a landmark
    assert figures['twice'] <= 2.0 and figures['right_tree'] >= 95.0, figures
    assert figures['median_error'] <= 0.05, figures
    # The sum of the per-frame counts counts a flower once per frame that sees it.
    assert figures['summed'] > 250.0
    # Where the count comes from: ideal detections show visible blossoms only, and the parts
    # add up to the per-tree counts (each rounded: at most half a flower a tree apart).
    assert figures['budget_hidden'] == figures['budget_empty'] == 0.0, figures
    assert figures['budget_own'] == pytest.approx(figures['found'], abs=0.5), figures
    parts = sum(figures[f'budget_{key}'] for key in ('own', 'second', 'hidden', 'empty'))
    assert parts == pytest.approx(figures['total'], abs=100 * 0.5 * len(trees) / visible.sum())
    assert figures['budget_missed'] == pytest.approx(100.0 - figures['found'], abs=0.5)


def test_half_the_frames_give_the_same_counts(row):
    _, _, (rays, _, _), _ = row
    every = mapped(row, range(len(rays)))
    half = mapped(row, range(0, len(rays), 2))
    assert half['total'] == pytest.approx(every['total'], abs=5.0)
    assert half['summed'] == pytest.approx(every['summed'] / 2, rel=0.1)


def test_bench_map_maps_the_network_at_the_scale_map_would_choose(tmp_path, capsys):
    import json
    import re

    from flower_seg_ros import cli
    # A short row of small frames: the bench's whole path, ideal and network, in seconds.
    # Both countings of the mapper, the weighted one and every landmark one.
    rc = cli.main(['bench-map', '--seeds', '1', '--trees', '2', '--width', '320',
                   '--network-seeds', '1', '--scale', 'auto', '--min-support', '0.5', '0',
                   '--json', str(tmp_path / 'r.json')])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    chosen = re.search(r'network: --scale auto: ([0-9.]+) ', captured.err)
    assert chosen, captured.err
    assert f'per frame at scale {chosen.group(1)} (median)' in captured.out
    results = json.loads((tmp_path / 'r.json').read_text())
    conditions = {'3 km/h, 1 Hz', '3 km/h, 0.5 Hz', '6 km/h, 2 Hz', '6 km/h, 1 Hz',
                  '6 km/h, 0.5 Hz'}
    assert set(results['network']) == {f'{c}, min_support {s}' for c in conditions
                                       for s in ('0.5', '0')}
    assert len(results['truth']) == 2 * 8
    for figures in results['network'].values():
        assert 0.0 <= figures[0]['found'] <= 100.0
    # The masks split by the true blossoms are mapped in every network condition.
    assert set(results['split_by_truth']) == set(results['network'])
    assert '| network, split by truth | 3 km/h, 1 Hz, min_support 0.5 |' in captured.out
    assert '| network | 3 km/h, 1 Hz, min_support 0.5 |' in captured.out
    # Every visible blossom of the network's frames is alone, merged, split or in no region.
    frames = results['network_frames']
    assert frames['blossoms'] > 0 and frames['blossoms'] == frames['alone'] + sum(
        frames[f'blossoms_{key}'] for key in ('merged', 'split', 'missed'))
    assert 'network blossoms (as evaluate tallies real ones): ' in captured.out
    # The budget table: one row per condition, its first figure the counted share.
    budget = captured.out.split('where the counts come from')[1]
    for name, figures in results['network'].items():
        counted = figures[0]['total']
        assert f'| network | {name} | {counted:.1f} |' in budget
    assert cli.main(['bench-map', '--min-support', '1.5']) == 2
