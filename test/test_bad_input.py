"""Bad input that ``flower-seg fuzz`` found mishandled, each case as it was found.

- ``camera_model``: a ``CameraInfo`` whose ``D`` length OpenCV does not take raised
  ``cv2.error`` on every point (the mapper node counted a mapping error, ``flower-seg map``
  stopped); NaN or infinite numbers, ``P[5]`` = 0, unknown and fisheye distortion models gave
  NaN rays or wrong ones, silently. Now each is a ``ValueError`` naming the field, which the
  node counts as ``skipped_bad_camera_info`` and ``map`` as a frame with an unusable camera
  info.
- ``flower-seg map`` on a bag whose ``/tf`` or ``camera_info`` messages do not deserialize
  ended in a Python traceback (rclpy's ``RMWError``) and wrote nothing; now they are left out
  and counted, and the run maps what it can place.
- A bag whose message definition is damaged gave a multi-line error (rosbags quotes the whole
  definition); now it is one line.
"""

import math
from pathlib import Path

from flower_seg_ros import cli
from flower_seg_ros.bloom_map_messages import camera_model
from flower_seg_ros.tools.lib.bag_io import typestore
import pytest

OUTPUTS = ('trees.csv', 'trees.geojson', 'bloom_map.png', 'map_state.json')
INFO_TOPIC = '/camera/camera_info'


def camera_info(**fields):
    """Return a good 640x480 plumb_bob CameraInfo with ``fields`` changed."""
    from sensor_msgs.msg import CameraInfo
    info = CameraInfo(width=640, height=480, distortion_model='plumb_bob', d=[0.0] * 5)
    info.k = [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [500.0, 0.0, 319.5, 0.0, 0.0, 500.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    for name, value in fields.items():
        setattr(info, name, value)
    return info


K = [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]
P = [500.0, 0.0, 319.5, 0.0, 0.0, 500.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]


@pytest.mark.parametrize('fields, match', [
    ({'d': [0.1, 0.0, 0.0]}, '3 distortion coefficients D for plumb_bob'),
    ({'d': [0.0] * 6}, '6 distortion coefficients'),
    ({'distortion_model': 'rational_polynomial', 'd': [0.0] * 5}, '5 distortion coeff'),
    ({'d': [math.nan] * 5}, 'D holds NaN'),
    ({'k': K[:2] + [math.inf] + K[3:]}, 'K holds NaN or infinite'),
    ({'r': [math.nan] * 9}, 'R holds NaN'),
    ({'p': P[:5] + [0.0] + P[6:]}, r'P\[5\] must be > 0'),
    ({'distortion_model': 'fuzzy_lens'}, "distortion_model 'fuzzy_lens'"),
    ({'distortion_model': 'equidistant', 'd': [0.1, 0.0, 0.0, 0.0]}, "'equidistant'"),
    ({'distortion_model': '', 'd': [0.1, 0.0, 0.0, 0.0, 0.0]}, 'without a distortion_model'),
    ({'k': [math.nan] * 9}, 'no intrinsics'),
    ({'width': 0}, 'no intrinsics'),
])
def test_camera_model_refuses_what_it_cannot_rectify(fields, match):
    with pytest.raises(ValueError, match=match):
        camera_model(camera_info(**fields))


@pytest.mark.parametrize('fields', [
    {}, {'d': []}, {'d': [0.0] * 4}, {'distortion_model': '', 'd': []},
    {'distortion_model': 'rational_polynomial', 'd': [0.01] * 8},
    {'r': [0.0] * 9},
])
def test_camera_model_takes_the_usual_calibrations(fields):
    model = camera_model(camera_info(**fields))
    ray = model.projectPixelTo3dRay(model.rectifyPoint((319.5, 239.5)))
    assert all(math.isfinite(v) for v in ray)
    assert ray[2] == pytest.approx(1.0)


@pytest.fixture(scope='module')
def row(tmp_path_factory):
    """Simulate a two-tree row, 320 px frames at 1 Hz: a few frames."""
    out = tmp_path_factory.mktemp('row') / 'row'
    assert cli.main(['simulate-row', '-o', str(out), '--trees', '2', '--speed', '2.8',
                     '--rate', '1', '--seed', '2', '--width', '320', '--no-progress']) == 0
    return out


def rewrite(source, target, change):
    """Copy bag ``source`` to ``target`` (MCAP), each message's CDR through ``change``."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    store = typestore()
    writer = Writer(target, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    counts = {}
    try:
        with AnyReader([Path(source)], default_typestore=store) as reader:
            connections = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store)
                           for c in reader.connections}
            for connection, log_time, raw in reader.messages():
                index = counts.setdefault(connection.topic, 0)
                counts[connection.topic] += 1
                writer.write(connections[connection.id], log_time,
                             change(connection.topic, index, bytes(raw)))
    finally:
        writer.close()
    return counts


def run_map(bag, trees, out, model_path):
    return cli.main(['map', str(bag), '--trees', str(trees), '-o', str(out), '--model',
                     str(model_path), '--scale', '1.0', '--no-progress'])


def test_map_leaves_out_tf_and_camera_info_that_do_not_deserialize(row, tmp_path, model_path,
                                                                   capsys):
    def change(topic, index, raw):
        # Every camera info but the first, and one /tf message, cut to their CDR header.
        if (topic == INFO_TOPIC and index > 0) or (topic == '/tf' and index == 5):
            return raw[:6]
        return raw

    counts = rewrite(row / 'bag', tmp_path / 'bag', change)
    left_out = (counts[INFO_TOPIC] - 1) + 1
    out = tmp_path / 'out'
    capsys.readouterr()
    assert run_map(tmp_path / 'bag', row / 'trees.csv', out, model_path) == 0
    captured = capsys.readouterr()
    assert 'Traceback' not in captured.err
    # The frames take the one camera info left (the nearest); the transforms go on.
    frames = counts['/camera/image_raw/compressed']
    assert f'from {frames} frames' in captured.out, captured.out
    assert (f'left out {left_out} /tf, camera info or depth messages that do not '
            'deserialize or stamps far outside the bag') in captured.out
    for name in OUTPUTS:
        assert (out / name).is_file(), name


def test_map_skips_and_counts_frames_with_an_unusable_camera_info(row, tmp_path, model_path,
                                                                  capsys):
    store = typestore()

    def change(topic, index, raw):
        if topic != INFO_TOPIC:
            return raw
        info = store.deserialize_cdr(raw, 'sensor_msgs/msg/CameraInfo')
        info.d = info.d[:3]     # OpenCV takes no 3-coefficient D: every frame's
        return store.serialize_cdr(info, 'sensor_msgs/msg/CameraInfo')

    counts = rewrite(row / 'bag', tmp_path / 'bag', change)
    frames = counts['/camera/image_raw/compressed']
    out = tmp_path / 'out'
    capsys.readouterr()
    assert run_map(tmp_path / 'bag', row / 'trees.csv', out, model_path) == 0
    captured = capsys.readouterr()
    assert 'Traceback' not in captured.err
    assert (f'from 0 frames; skipped: 0 undecodable, 0 without camera info, 0 without a '
            f'transform, {frames} with an unusable camera info') in captured.out, captured.out
    for name in OUTPUTS:
        assert (out / name).is_file(), name


def test_a_damaged_message_definition_gives_one_line(row, tmp_path, model_path, capsys):
    data = (row / 'bag' / 'bag.mcap').read_bytes()
    definition = b'MSG: geometry_msgs/Vector3'
    assert definition in data
    (tmp_path / 'bag.mcap').write_bytes(data.replace(definition, b'MSG> geometry_msgs/Vector3'))
    out = tmp_path / 'out'
    capsys.readouterr()
    assert run_map(tmp_path / 'bag.mcap', row / 'trees.csv', out, model_path) == 2
    err = capsys.readouterr().err
    assert err.startswith('flower-seg map: ') and 'cannot be opened' in err
    assert len(err.strip().splitlines()) == 1 and len(err) < 600, err
    assert not out.exists()


def test_map_leaves_out_a_transform_stamped_far_outside_the_bag(row, tmp_path, model_path,
                                                                capsys):
    from flower_seg_ros.tools.lib.map_bags import read_geometry
    store = typestore()

    def change(topic, index, raw):
        # One bit of one /tf stamp's seconds flipped: 12 days later. Inserted, it made tf2 drop
        # every later transform as too old, so no frame after it had a pose.
        if topic != '/tf' or index != 3:
            return raw
        message = store.deserialize_cdr(raw, 'tf2_msgs/msg/TFMessage')
        message.transforms[0].header.stamp.sec ^= 1 << 20
        return store.serialize_cdr(message, 'tf2_msgs/msg/TFMessage')

    counts = rewrite(row / 'bag', tmp_path / 'bag', change)
    sound = read_geometry(row / 'bag', INFO_TOPIC)
    damaged = read_geometry(tmp_path / 'bag', INFO_TOPIC)
    assert damaged.bad_messages == 1 and damaged.transforms == sound.transforms - 1
    out = tmp_path / 'out'
    capsys.readouterr()
    assert run_map(tmp_path / 'bag', row / 'trees.csv', out, model_path) == 0
    captured = capsys.readouterr()
    frames = counts['/camera/image_raw/compressed']
    assert (f'from {frames} frames; skipped: 0 undecodable, 0 without camera info, 0 without '
            'a transform') in captured.out, captured.out
    assert 'left out 1 /tf' in captured.out
