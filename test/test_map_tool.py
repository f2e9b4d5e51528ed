"""``flower-seg map`` over a simulated row: per-tree counts, the heat map, resuming, bad input.

``--ray``: a real local Ray (``ray.init(num_cpus=2)``) gives the one-process run's trees.
"""

import csv
import json
from pathlib import Path
import re

import cv2
from flower_seg_ros import cli
from flower_seg_ros.core.bloom_map.trees import read_trees
from flower_seg_ros.tools.lib.bag_io import typestore
import pytest

OUTPUTS = ('trees.csv', 'trees.geojson', 'bloom_map.png', 'map_state.json')


@pytest.fixture(scope='module')
def row(tmp_path_factory):
    """Simulate a two-tree row driven fast: three 320 px frames (the network: s each)."""
    out = tmp_path_factory.mktemp('row') / 'row'
    rc = cli.main(['simulate-row', '-o', str(out), '--trees', '2', '--speed', '2.8',
                   '--rate', '1', '--seed', '2', '--width', '320', '--no-progress'])
    assert rc == 0
    return out


def run_map(bag, trees, out, model_path, *extra):
    return cli.main(['map', str(bag), '--trees', str(trees), '-o', str(out), '--model',
                     str(model_path), '--scale', '1.0', '--no-progress', *extra])


def image_count(bag):
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(bag)], default_typestore=typestore()) as reader:
        return sum(c.msgcount for c in reader.connections
                   if c.topic == '/camera/image_raw/compressed')


def test_map_writes_counts_heatmap_and_state_then_resumes(row, tmp_path, model_path, capsys):
    out = tmp_path / 'map'
    frames = image_count(row / 'bag')
    assert frames >= 2
    rc = run_map(row / 'bag', row / 'trees.csv', out, model_path)
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert f'from {frames} frames' in captured.out
    assert 'skipped: 0 undecodable, 0 without camera info, 0 without a transform' in captured.out
    for name in OUTPUTS:
        assert (out / name).is_file(), name
    assert not list(out.glob('*.tmp'))
    # trees.csv: the trees file's trees, each with its flowers.
    with open(out / 'trees.csv', newline='') as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ['tree_id', 'row_id', 'x', 'y', 'flowers']
    assert [r['tree_id'] for r in rows] == [t.tree_id for t in read_trees(row / 'trees.csv')]
    counts = [int(r['flowers']) for r in rows]
    assert all(n >= 0 for n in counts)
    # The GeoJSON says the same; both read back as trees files.
    features = json.loads((out / 'trees.geojson').read_text())['features']
    assert [f['properties']['flowers'] for f in features] == counts
    assert read_trees(out / 'trees.geojson') == read_trees(out / 'trees.csv')
    heatmap = cv2.imread(str(out / 'bloom_map.png'))
    assert heatmap is not None and heatmap.shape[0] > 40 and heatmap.shape[1] > 40
    state = json.loads((out / 'map_state.json').read_text())
    assert len(state['map']['frames']) == frames
    assert f'{sum(counts)} flowers on 2 trees' in captured.out

    # A rerun goes on from the state: no frame mapped again, the same counts.
    before = (out / 'map_state.json').read_text()
    rc = run_map(row / 'bag', row / 'trees.csv', out, model_path)
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert f'going on from {out / "map_state.json"} ({frames} frames done)' in captured.err
    assert 'from 0 frames' in captured.out
    with open(out / 'trees.csv', newline='') as handle:
        assert [int(r['flowers']) for r in csv.DictReader(handle)] == counts
    assert json.loads((out / 'map_state.json').read_text()) == json.loads(before)


def test_map_chooses_the_scale_from_the_frames_and_again_when_it_goes_on(
        row, tmp_path, model_path, capsys):
    def map_auto(*more_bags):
        rc = cli.main(['map', str(row / 'bag'), *more_bags, '--trees', str(row / 'trees.csv'),
                       '-o', str(tmp_path / 'map'), '--model', str(model_path), '--no-progress'])
        err = capsys.readouterr().err
        assert rc == 0, err
        found = re.search(r'flower-seg map: --scale auto: (.*)', err)
        assert found, err
        return found.group(1)

    first = map_auto()
    scale = json.loads((tmp_path / 'map' / 'map_run.json').read_text())['scale']
    assert first.startswith(f'{scale:g} ') or first.startswith('no flowers'), first
    # The rerun goes on at the scale the first run had, without probing again, even given more
    # input (the bag twice: the probes would fall on other frames).
    again = map_auto(str(row / 'bag'))
    assert again.startswith(f'going on at {scale:g}, the scale the run chose first'), again
    # A recorded scale that does not read: a clear message, nothing changed.
    (tmp_path / 'map' / 'map_run.json').write_text('{"scale": "large"}')
    before = (tmp_path / 'map' / 'map_state.json').read_text()
    rc = cli.main(['map', str(row / 'bag'), '--trees', str(row / 'trees.csv'), '-o',
                   str(tmp_path / 'map'), '--model', str(model_path), '--no-progress'])
    err = capsys.readouterr().err
    assert rc == 2 and 'map_run.json: no scale to go on at' in err, err
    assert (tmp_path / 'map' / 'map_state.json').read_text() == before


def test_map_corrupt_state_exit_2(row, tmp_path, model_path, capsys):
    out = tmp_path / 'map'
    out.mkdir()
    (out / 'map_state.json').write_text('{"version": 1, "map": {"gate"')
    assert run_map(row / 'bag', row / 'trees.csv', out, model_path) == 2
    err = capsys.readouterr().err
    assert 'map_state.json' in err and 'remove it to start over' in err
    assert sorted(p.name for p in out.iterdir()) == ['map_state.json']


def write_tf_only_bag(path):
    """Write a bag with /tf and no image topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    store = typestore()
    types = store.types
    message = types['tf2_msgs/msg/TFMessage'](transforms=[])
    writer = Writer(path, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        connection = writer.add_connection('/tf', 'tf2_msgs/msg/TFMessage', typestore=store)
        writer.write(connection, 1, store.serialize_cdr(message, 'tf2_msgs/msg/TFMessage'))
    finally:
        writer.close()
    return path


@pytest.mark.parametrize('case, match', [
    ('missing trees', 'trees file .*nowhere.csv'),
    ('bad trees', 'line 2: x'),
    ('no images', '0 image topics'),
    ('not a bag', 'cannot be opened'),
    ('missing bag', 'cannot be opened'),
    ('workers without ray', '--workers needs --ray'),
    ('no depth topic', 'depth topic /camera/depth/image_raw: no such topic'),
])
def test_map_bad_input_exit_2_writes_nothing(row, tmp_path, model_path, capsys, case, match):
    bag, trees = row / 'bag', row / 'trees.csv'
    if case == 'missing trees':
        trees = tmp_path / 'nowhere.csv'
    elif case == 'bad trees':
        trees = tmp_path / 'bad.csv'
        trees.write_text('tree_id,row_id,x,y\n1,1,one,1.5\n')
    elif case == 'no images':
        bag = write_tf_only_bag(tmp_path / 'tf_only')
    elif case == 'not a bag':
        bag = tmp_path / 'notes.txt'
        bag.write_text('not a bag\n')
    elif case == 'missing bag':
        bag = tmp_path / 'gone'
    out = tmp_path / 'out'
    extra = {'workers without ray': ['--workers', '2'],
             'no depth topic': ['--depth-topic', '/camera/depth/image_raw']}.get(case, [])
    capsys.readouterr()
    assert run_map(bag, trees, out, model_path, *extra) == 2
    err = capsys.readouterr().err
    assert err.startswith('flower-seg map: ')
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err
    assert re.search(match, err), err
    assert not out.exists()


@pytest.fixture
def local_ray():
    ray = pytest.importorskip('ray')
    # A new local Ray even where a cluster was started on the machine (ray start).
    ray.init(address='local', num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


def test_map_on_ray_gives_the_one_process_trees(row, tmp_path, model_path, local_ray, capsys):
    bag, trees = row / 'bag', row / 'trees.csv'
    assert run_map(bag, trees, tmp_path / 'here', model_path) == 0
    here = capsys.readouterr().out
    rc = run_map(bag, trees, tmp_path / 'ray', model_path, '--ray', '--workers', '2',
                 '--chunk-frames', '1')
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    frames = image_count(bag)
    assert f'Ray with 2 CPU(s): 2 worker(s), {frames} chunk(s)' in captured.err
    assert captured.out.replace('/ray/', '/here/') == here
    assert (tmp_path / 'ray' / 'trees.csv').read_text() == (
        tmp_path / 'here' / 'trees.csv').read_text()
    with open(tmp_path / 'ray' / 'trees.csv', newline='') as handle:
        assert sum(int(r['flowers']) for r in csv.DictReader(handle)) > 0
    states = [json.loads((tmp_path / name / 'map_state.json').read_text())
              for name in ('here', 'ray')]
    assert states[0] == states[1]
    # A rerun on Ray sends the state's frames to the workers as done: none mapped again.
    assert run_map(bag, trees, tmp_path / 'ray', model_path, '--ray', '--workers', '2') == 0
    assert 'from 0 frames' in capsys.readouterr().out
    assert json.loads((tmp_path / 'ray' / 'map_state.json').read_text()) == states[1]


def test_map_places_flowers_at_the_depth_images_depth(tmp_path, model_path, capsys):
    """With --depth-topic the flowers sit at the depth image's depth, not on the trunk plane."""
    row = tmp_path / 'row'
    assert cli.main(['simulate-row', '-o', str(row), '--trees', '2', '--speed', '2.8',
                     '--rate', '1', '--seed', '2', '--width', '320', '--depth',
                     '--no-progress']) == 0
    frames = image_count(row / 'bag')
    # The trees file says the trunks stand 0.3 m farther than they do: on the canopy plane the
    # flowers land there; at their depth, where the simulated canopy is (y = 1.5 m).
    moved = tmp_path / 'moved.csv'
    moved.write_text(''.join(
        line if i == 0 else line.replace(',1.5000', ',1.8000')
        for i, line in enumerate((row / 'trees.csv').read_text().splitlines(True))))
    ys = {}
    # With the depth images beside them the bag has two image topics: the camera is named.
    for name, extra in (('plane', ['--topic', '/camera/image_raw/compressed']),
                        ('depth', ['--depth-topic', '/camera/depth/image_raw'])):
        capsys.readouterr()
        assert run_map(row / 'bag', moved, tmp_path / name, model_path, *extra) == 0
        out = capsys.readouterr().out
        if name == 'depth':
            assert f'; {frames} at their depth (0 depth images that do not decode)' in out
        state = json.loads((tmp_path / name / 'map_state.json').read_text())
        points = [p for frame in state['map']['frames'] for p in frame['points']]
        assert points, 'the network found no flower'
        ys[name] = sorted(p[1] for p in points)[len(points) // 2]
    assert ys['plane'] == pytest.approx(1.8, abs=0.01)
    assert ys['depth'] == pytest.approx(1.5, abs=0.03)


def write_live_recording(row_bag, path, model_path, republish_empty=False):
    """Write what ``ros2 bag record`` of the live nodes would hold of the row's drive.

    The row's /tf, /tf_static and camera info as recorded, and the segmenter's detections of
    each frame (those ``flower-seg map`` makes of it, as the node's ``Detection2DArray``) on
    /camera/detections; no images. ``republish_empty``: the header of the frame with the most
    flowers comes again at the end with no detections, as the node republishes a frame after a
    parameter change; its key ``[sec, nanosec, frame_id]`` is returned.
    """
    from flower_seg_ros import segmenter_messages
    from flower_seg_ros.core.pipeline import FlowerSegmenter
    from flower_seg_ros.tools import map as map_tool
    from flower_seg_ros.tools.lib import bag_io
    from flower_seg_ros.tools.lib.map_chunks import Box, detect_frame
    from flower_seg_ros.tools.segment import build_config
    from rclpy.serialization import serialize_message
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from std_msgs.msg import Header
    import argparse

    parser = argparse.ArgumentParser()
    map_tool.add_arguments(parser)
    config = build_config(parser.parse_args([str(row_bag), '--trees', 't', '-o', 'o',
                                             '--scale', '1.0']))
    segmenter = FlowerSegmenter.from_model_file(model_path, config=config)
    store = typestore()
    store.register(bag_io.vision_msgs_types())
    writer = Writer(path, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        with AnyReader([Path(row_bag)], default_typestore=typestore()) as reader:
            keep = [c for c in reader.connections if 'image' not in c.topic]
            out = {c.topic: writer.add_connection(c.topic, c.msgtype, typestore=store)
                   for c in keep}
            for connection, t, raw in reader.messages(connections=keep):
                writer.write(out[connection.topic], t, bytes(raw))
        detections = writer.add_connection('/camera/detections', bag_io.DETECTIONS_TYPE,
                                           typestore=store)
        fullest = None
        for frame in bag_io.read_frames(row_bag, '/camera/image_raw/compressed'):
            found = detect_frame(segmenter, frame)
            header = Header(frame_id=found.frame_id)
            header.stamp.sec, header.stamp.nanosec = found.stamp
            msg = segmenter_messages.detections_msg(header, [Box(b) for b in found.boxes],
                                                    found.scores)
            writer.write(detections, frame.log_time, serialize_message(msg))
            if fullest is None or len(msg.detections) > len(fullest.detections):
                fullest = msg
            last_time = frame.log_time
        if republish_empty:
            assert fullest.detections   # the test needs a frame with flowers
            fullest.detections = []
            writer.write(detections, last_time + 1, serialize_message(fullest))
            stamp = fullest.header.stamp
            return [stamp.sec, stamp.nanosec, fullest.header.frame_id]
    finally:
        writer.close()
    return path


def test_map_of_recorded_detections_gives_the_trees_of_the_images(
        row, tmp_path, model_path, capsys):
    trees = row / 'trees.csv'
    assert run_map(row / 'bag', trees, tmp_path / 'images', model_path) == 0
    from_images = capsys.readouterr().out
    live = write_live_recording(row / 'bag', tmp_path / 'live', model_path)
    rc = run_map(live, trees, tmp_path / 'detections', model_path,
                 '--detections-topic', '/camera/detections')
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    frames = image_count(row / 'bag')
    assert f'from {frames} frames' in captured.out
    assert captured.out.replace('/detections/', '/images/') == from_images
    assert (tmp_path / 'detections' / 'trees.csv').read_text() == (
        tmp_path / 'images' / 'trees.csv').read_text()
    # A rerun maps nothing again; a topic the bag lacks, or --ray, is refused.
    assert run_map(live, trees, tmp_path / 'detections', model_path,
                   '--detections-topic', '/camera/detections') == 0
    assert 'from 0 frames' in capsys.readouterr().out
    for extra, match in ((['--detections-topic', '/cam/nothing'],
                          'detections topic /cam/nothing: no such topic'),
                         (['--detections-topic', '/camera/detections', '--ray'],
                          '--ray: not with --detections-topic')):
        assert run_map(live, trees, tmp_path / 'refused', model_path, *extra) == 2
        err = capsys.readouterr().err
        assert match in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / 'refused').exists()


def test_a_recorded_frame_republished_replaces_the_first(row, tmp_path, model_path, capsys):
    trees = row / 'trees.csv'
    assert run_map(row / 'bag', trees, tmp_path / 'images', model_path) == 0
    live = tmp_path / 'live'
    key = write_live_recording(row / 'bag', live, model_path, republish_empty=True)
    assert run_map(live, trees, tmp_path / 'map', model_path,
                   '--detections-topic', '/camera/detections') == 0
    states = [{tuple(f['key']): f['points'] for f in json.loads(
        (tmp_path / name / 'map_state.json').read_text())['map']['frames']}
        for name in ('images', 'map')]
    # The republished frame holds its second (empty) detections; every other frame is as the
    # images gave it, and the map holds each frame once.
    assert states[0][tuple(key)] and states[1][tuple(key)] == []
    del states[0][tuple(key)], states[1][tuple(key)]
    assert states[0] == states[1]
