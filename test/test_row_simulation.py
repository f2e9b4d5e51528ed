"""The simulated row drive (RowDrive) and ``flower-seg simulate-row``'s bag, trees and truth."""

import csv
import math
from pathlib import Path

from flower_seg_ros import cli
from flower_seg_ros.core.bloom_map.geometry import Transform
from flower_seg_ros.core.bloom_map.trees import read_trees
from flower_seg_ros.core.synthetic.row import (BASE_TO_OPTICAL_ROTATION, frame_detections,
                                               RowDrive)
from flower_seg_ros.core.synthetic.row_config import RowDriveConfig
from flower_seg_ros.tools.lib.bag_io import typestore
import numpy as np
import pytest

SMALL = {'trees': 3, 'image_width': 320, 'image_height': 240, 'seed': 1}


@pytest.fixture(scope='module')
def drive():
    return RowDrive(**SMALL)


def rotation_angle(a, b):
    """Return the angle (rad) of the rotation between rotation matrices ``a`` and ``b``."""
    return math.acos(min(1.0, max(-1.0, (np.trace(a.T @ b) - 1) / 2)))


def test_drive_covers_the_row_and_truth_is_per_tree(drive):
    c = drive.config
    np.testing.assert_allclose(drive.tree_x, [0.0, 1.5, 3.0])
    # The first frame sees the first tree's cell enter, the last one the last's leave.
    xs = drive.true_base_x(drive.frame_times)
    assert xs[0] == pytest.approx(-c.tree_spacing / 2 - c.view_width / 2)
    assert xs[-1] <= 3.0 + c.tree_spacing / 2 + c.view_width / 2 + 1e-9
    assert xs[-1] > 3.0 + c.tree_spacing / 2 + c.view_width / 2 - c.speed / c.rate
    np.testing.assert_allclose(np.diff(drive.frame_times), 1 / c.rate)
    # Blossoms on the canopy plane, within the trees' cells and the canopy's height.
    on_tree = drive.blossom_tree >= 0
    # The rendered blossoms beyond the end trees' cells are hidden by the hedge: no tree's.
    assert not drive.visible[~on_tree].any()
    b = drive.blossom_xyz[on_tree]
    assert len(b) > 50
    np.testing.assert_allclose(b[:, 1], c.camera_range)
    assert b[:, 0].min() >= -0.75 - 0.02 and b[:, 0].max() <= 3.75 + 0.02
    # (a blossom the canopy's edge cuts may have its centre up to a radius beyond it)
    assert b[:, 2].min() >= 0.5 - 0.1 and b[:, 2].max() <= 0.5 + 2 * 2.0 / 1.5 + 0.1
    assert np.median(b[:, 2]) == pytest.approx(0.5 + 2.0 / 1.5, abs=0.5)
    # Each blossom's tree is its nearest trunk.
    np.testing.assert_array_equal(drive.blossom_tree[on_tree],
                                  np.abs(b[:, :1] - drive.tree_x[None]).argmin(axis=1))
    flowers, visible = drive.truth_per_tree()
    assert flowers.shape == visible.shape == (3,)
    assert flowers.sum() == len(b) and visible.sum() == drive.visible.sum()
    assert (visible <= flowers).all() and (visible > 0).all()
    # Visible blossoms are inside the drive's views (height and along the row).
    seen = drive.blossom_xyz[drive.visible]
    assert (np.abs(seen[:, 2] - c.camera_height) < c.image_height / 2 * drive.pixel).all()


def test_same_seed_same_drive_other_seed_other_drive(drive):
    again = RowDrive(**SMALL)
    np.testing.assert_array_equal(again.blossom_xyz, drive.blossom_xyz)
    np.testing.assert_array_equal(again.frame(2).image, drive.frame(2).image)
    other = RowDrive(**dict(SMALL, seed=2))
    assert len(other.blossom_xyz) != len(drive.blossom_xyz) or not np.array_equal(
        other.blossom_xyz, drive.blossom_xyz)


def test_frame_instances_agree_with_the_true_pose(drive):
    c = drive.config
    inverse_k = np.linalg.inv(c.camera_matrix())
    errors, wrong_pose = [], []
    for frame in drive.frames():
        assert frame.image.shape == (240, 320, 3) and frame.image.dtype == np.uint8
        assert frame.instances.shape == (240, 320)
        assert frame.stamp_ns == drive.stamp_ns(drive.frame_times[frame.index])
        other = drive.true_camera_to_map((frame.index + 1) % len(drive.frame_times))
        for blossom, area, (row, col), _ in frame_detections(frame.instances):
            if not drive.visible[blossom]:
                continue
            for pose, out in ((frame.camera_to_map, errors), (other, wrong_pose)):
                ray = pose.rotate(inverse_k @ [col, row, 1.0])
                origin = pose.translation
                point = origin + (c.camera_range - origin[1]) / ray[1] * ray
                out.append(np.linalg.norm(point - drive.blossom_xyz[blossom]))
    assert len(errors) > 20
    assert np.median(errors) < 0.015 and max(errors) < 0.04
    assert np.median(wrong_pose) > 0.3          # the check sees a pose one frame off


def test_frame_depth_is_the_canopy_plane_seen_from_the_true_pose(drive):
    c = drive.config
    frame = drive.frame(3, depth=True)
    assert drive.frame(3).depth is None
    depth = frame.depth
    assert depth.shape == (240, 320) and depth.dtype == np.float32
    # Each pixel with depth: its ray at that optical z is a point on the canopy plane.
    v, u = np.nonzero(depth > 0)
    optical = (np.linalg.inv(c.camera_matrix()) @ np.stack([u, v, np.ones_like(u)])).T
    points = frame.camera_to_map.apply(optical * depth[v, u, None])
    np.testing.assert_allclose(points[:, 1], c.camera_range, atol=1e-5)
    assert points[:, 2].min() >= 0.5 - 1e-6 and points[:, 2].max() <= 0.5 + 4 / 1.5 + 1e-6
    # Below the canopy (the bottom rows see the ground under 0.5 m): no depth.
    assert (depth[-1] == 0).all() and (depth[c.image_height // 2] > 0).all()
    assert depth[120, 160] == pytest.approx(c.camera_range, abs=0.01)


def test_frame_blossom_pixels_are_blossom_coloured(drive):
    frame = drive.frame(len(drive.frame_times) // 2)
    blossom = frame.instances > 0
    assert 0.005 < blossom.mean() < 0.5
    # AppleA's blossoms are pale: brighter and less green-dominated than the canopy around.
    inside, outside = frame.image[blossom].astype(float), frame.image[~blossom].astype(float)
    assert inside.mean() > outside.mean() + 30
    assert inside[:, 2].mean() > outside[:, 2].mean() + 40


def test_frame_detections_of_a_known_instance_image():
    instances = np.zeros((20, 30), np.int32)
    instances[2:8, 3:9] = 5          # blossom 4: 36 px
    instances[10:12, 20:22] = 2      # blossom 1: 4 px, under min_area
    instances[12:18, 20:30] = 9      # blossom 8: 60 px
    found = frame_detections(instances, min_area=30)
    assert [(b, a) for b, a, _, _ in found] == [(4, 36), (8, 60)]
    np.testing.assert_allclose(found[0][2], (4.5, 5.5))
    assert found[0][3] == (2, 3, 8, 9) and found[1][3] == (12, 20, 18, 30)
    assert [b for b, *_ in frame_detections(instances, min_area=1)] == [1, 4, 8]
    assert frame_detections(np.zeros((5, 5), np.int32)) == []


def test_odometry_is_the_true_pose_without_noise_or_drift():
    exact = RowDrive(**dict(SMALL, trees=1), odometry_noise=0.0, odometry_drift=0.0)
    wobble = math.radians(exact.config.wobble_deg)
    for index in range(len(exact.frame_times)):
        truth = exact.true_camera_to_map(index)
        odometry = exact.odometry_camera_to_map(index)
        np.testing.assert_allclose(odometry.translation, truth.translation, atol=1e-9)
        assert rotation_angle(odometry.rotation, truth.rotation) < 5 * math.sqrt(3) * wobble
        np.testing.assert_allclose(odometry.rotation, BASE_TO_OPTICAL_ROTATION, atol=1e-12)
    steady = RowDrive(**dict(SMALL, trees=1), odometry_noise=0.0, wobble_deg=0.0)
    for index in (0, len(steady.frame_times) - 1):
        truth, odometry = steady.true_camera_to_map(index), steady.odometry_camera_to_map(index)
        np.testing.assert_allclose(odometry.rotation, truth.rotation, atol=1e-12)
        np.testing.assert_allclose(odometry.translation, truth.translation, atol=1e-9)


def test_odometry_noise_and_drift(drive):
    c = drive.config
    # The default noise: the path wanders a little, starts where the truth does.
    np.testing.assert_allclose(drive.odometry_xy[0], [drive.path_start, 0.0], atol=1e-12)
    truth_x = drive.true_base_x(drive.odometry_times)
    error = np.abs(drive.odometry_xy[:, 0] - truth_x)
    assert 0 < error.max() < 0.05
    # A 10 % drift: 10 % of the distance driven too far, on top of the same walk.
    drifted = drive.odometry_path(0.1)
    np.testing.assert_allclose(drifted[:, 0] - drive.odometry_xy[:, 0],
                               0.1 * c.speed * drive.odometry_times, atol=1e-12)
    np.testing.assert_array_equal(drifted[:, 1], drive.odometry_xy[:, 1])
    last = len(drive.frame_times) - 1
    far = drive.odometry_camera_to_map(last, drifted).translation[0]
    near = drive.odometry_camera_to_map(last).translation[0]
    assert far - near == pytest.approx(0.1 * c.speed * drive.frame_times[last], abs=1e-9)
    # The odometry samples cover every frame.
    assert drive.odometry_times[-1] >= drive.frame_times[-1]


@pytest.mark.parametrize('field, value', [
    ('trees', 0), ('trees', 2.5), ('tree_spacing', 0.0), ('speed', -1.0), ('rate', 0),
    ('camera_range', 0.0), ('camera_height', -0.5), ('image_width', 32),
    ('image_height', 10), ('image_width', 320.5), ('hfov_deg', 5.0), ('hfov_deg', 170.0),
    ('odometry_noise', -0.1), ('odometry_drift', -1.0), ('wobble_deg', -1.0),
    ('exposure', -0.001), ('tf_rate', 0.0), ('seed', -1), ('speed', math.nan),
    ('rate', math.inf), ('trees', 'three')])
def test_invalid_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=f'^{field}: '):
        RowDriveConfig(**{field: value})


def test_valid_config_edges():
    assert RowDriveConfig(odometry_drift=-0.02).odometry_drift == -0.02   # 2 % short
    config = RowDriveConfig(image_width=320, image_height=240, hfov_deg=90.0, camera_range=1.5)
    assert config.focal == pytest.approx(160.0)
    assert config.view_width == pytest.approx(3.0)
    np.testing.assert_allclose(config.camera_matrix(),
                               [[160, 0, 159.5], [0, 160, 119.5], [0, 0, 1]])


# ----------------------------------------------------------------- flower-seg simulate-row

def read_bag(path):
    """Return ``{topic: [(log time, message), ...]}`` and ``{topic: msgtype}`` of a bag."""
    from rosbags.highlevel import AnyReader
    messages, types = {}, {}
    with AnyReader([Path(path)], default_typestore=typestore()) as reader:
        for connection in reader.connections:
            types[connection.topic] = connection.msgtype
        for connection, log_time, raw in reader.messages():
            messages.setdefault(connection.topic, []).append(
                (log_time, reader.deserialize(raw, connection.msgtype)))
    return messages, types


def stamp_ns(header):
    return header.stamp.sec * 10 ** 9 + header.stamp.nanosec


ARGS = ['--trees', '2', '--speed', '2.0', '--rate', '2', '--seed', '4', '--width', '320',
        '--no-progress']


@pytest.fixture(scope='module')
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp('simulate') / 'row'
    rc = cli.main(['simulate-row', '-o', str(out)] + ARGS)
    assert rc == 0
    return out


def test_simulate_row_writes_bag_trees_and_truth(simulated):
    out = simulated
    drive = RowDrive(trees=2, speed=2.0, rate=2.0, seed=4, image_width=320, image_height=240)
    n = len(drive.frame_times)
    assert (out / 'bag' / 'metadata.yaml').is_file()
    assert list((out / 'bag').glob('*.mcap'))
    messages, types = read_bag(out / 'bag')
    assert types == {'/camera/image_raw/compressed': 'sensor_msgs/msg/CompressedImage',
                     '/camera/camera_info': 'sensor_msgs/msg/CameraInfo',
                     '/tf': 'tf2_msgs/msg/TFMessage', '/tf_static': 'tf2_msgs/msg/TFMessage'}
    images = messages['/camera/image_raw/compressed']
    infos = messages['/camera/camera_info']
    assert len(images) == len(infos) == n
    assert len(messages['/tf']) == len(drive.odometry_times)
    assert len(messages['/tf_static']) == 1
    # Each camera_info has its image's header; messages are stored at their stamps.
    for (image_time, image), (info_time, info), t in zip(images, infos, drive.frame_times):
        assert stamp_ns(image.header) == stamp_ns(info.header) == drive.stamp_ns(t)
        assert image.header.frame_id == info.header.frame_id == 'camera_optical_frame'
        assert image_time == info_time == stamp_ns(image.header)
        assert (info.width, info.height) == (320, 240)
        np.testing.assert_allclose(np.reshape(info.k, (3, 3)), drive.config.camera_matrix())
    # The images decode to the drive's frames (JPEG: close, not equal).
    import cv2
    decoded = cv2.imdecode(np.frombuffer(bytes(images[1][1].data), np.uint8), cv2.IMREAD_COLOR)
    expected = cv2.cvtColor(drive.frame(1).image, cv2.COLOR_RGB2BGR)
    assert decoded.shape == expected.shape
    assert np.abs(decoded.astype(int) - expected).mean() < 6
    # /tf_static: map -> odom (identity), base_link -> camera (the mount); /tf the odometry.
    static = {t.child_frame_id: t for t in messages['/tf_static'][0][1].transforms}
    assert static['odom'].header.frame_id == 'map'
    assert static['camera_optical_frame'].header.frame_id == 'base_link'
    r = static['camera_optical_frame'].transform.rotation
    mount = Transform.from_quaternion([0, 0, 0], [r.x, r.y, r.z, r.w])
    np.testing.assert_allclose(mount.rotation, BASE_TO_OPTICAL_ROTATION, atol=1e-9)
    assert static['camera_optical_frame'].transform.translation.z == pytest.approx(1.5)
    odometry = [m.transforms[0] for _, m in messages['/tf']]
    assert {(t.header.frame_id, t.child_frame_id) for t in odometry} == {('odom', 'base_link')}
    xs = np.array([t.transform.translation.x for t in odometry])
    np.testing.assert_allclose(xs, drive.odometry_xy[:, 0], atol=1e-9)
    # trees.csv: the trunks on the canopy line; truth.csv: the drive's truth per tree.
    trees = read_trees(out / 'trees.csv')
    assert [(t.tree_id, t.x, t.y) for t in trees] == [('1', 0.0, 1.5), ('2', 1.5, 1.5)]
    with open(out / 'truth.csv', newline='') as handle:
        rows = list(csv.DictReader(handle))
    flowers, visible = drive.truth_per_tree()
    assert [r['tree_id'] for r in rows] == ['1', '2']
    assert [int(r['flowers']) for r in rows] == flowers.tolist()
    assert [int(r['visible_flowers']) for r in rows] == visible.tolist()


def test_simulate_row_refuses_an_existing_bag(simulated, capsys):
    before = sorted((p.name, p.stat().st_size, p.stat().st_mtime_ns)
                    for p in (simulated / 'bag').iterdir())
    truth = (simulated / 'truth.csv').read_bytes()
    capsys.readouterr()
    rc = cli.main(['simulate-row', '-o', str(simulated)] + ARGS)
    assert rc == 2
    assert 'exists already' in capsys.readouterr().err
    after = sorted((p.name, p.stat().st_size, p.stat().st_mtime_ns)
                   for p in (simulated / 'bag').iterdir())
    assert after == before and (simulated / 'truth.csv').read_bytes() == truth


def test_simulate_row_bad_option_exit_2_writes_nothing(tmp_path, capsys):
    out = tmp_path / 'row'
    rc = cli.main(['simulate-row', '-o', str(out), '--trees', '0', '--width', '320',
                   '--no-progress'])
    assert rc == 2
    assert 'trees' in capsys.readouterr().err
    assert not out.exists()


def test_simulate_row_depth_writes_the_depth_images_with_the_image_headers(tmp_path):
    from flower_seg_ros import image_codec
    out = tmp_path / 'row'
    assert cli.main(['simulate-row', '-o', str(out), '--depth'] + ARGS) == 0
    messages, types = read_bag(out / 'bag')
    assert types['/camera/depth/image_raw'] == 'sensor_msgs/msg/Image'
    images, depths = messages['/camera/image_raw/compressed'], messages['/camera/depth/image_raw']
    assert len(depths) == len(images) > 1
    for (image_time, image), (depth_time, depth) in zip(images, depths):
        assert depth_time == image_time
        assert stamp_ns(depth.header) == stamp_ns(image.header)
        assert depth.header.frame_id == image.header.frame_id == 'camera_optical_frame'
        assert (depth.encoding, depth.width, depth.height, depth.step) == ('32FC1', 320, 240,
                                                                           1280)
        metres = image_codec.decode_depth(depth.encoding, depth.height, depth.width, depth.step,
                                          depth.data, bool(depth.is_bigendian))
        # The canopy plane at the image centre: the camera's range (1.5 m, a small wobble).
        assert metres[120, 160] == pytest.approx(1.5, abs=0.01)
        assert (metres[-1] == 0).all()     # the ground below the canopy: no depth
