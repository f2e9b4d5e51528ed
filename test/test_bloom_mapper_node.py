"""The bloom_mapper node over real DDS on loopback (ROS_DOMAIN_ID 76).

Each test runs a :class:`~flower_seg_ros.bloom_mapper_node.BloomMapperNode` in this process
(its own namespace, on the client's executor; its worker thread does the mapping) and drives
it with published messages as a camera and the segmenter do: ``camera_info`` and ``depth``
(best effort, as camera drivers publish them), the segmenter's ``detections`` and the camera's
pose on ``/tf`` or ``/tf_static``. The flowers are known 3-D points on the canopy plane
y = 1.5 m; each frame's detections are their projections (fx = fy = 500, 640x480) from a
camera at (x, 0, 1.5) looking along +y. What comes back is read as a user reads it: the
``tree_counts`` labels, the ``bloom_density`` grid, ``/diagnostics``, the files ``~/save``
writes.
"""

import csv
import json

from flower_seg_ros.core.bloom_map.geometry import Transform
import numpy as np
import pytest
import ros_harness as rh
from time_limits import limit

DOMAIN_ID = 76
CAMERA = 'camera_optical_frame'
HEIGHT = 1.5
#: The camera's optical axes in the map: x right = +x, y down = -z, z forward = +y.
OPTICAL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]).T
#: Trees at x = 0, 1.5, 3 on the row y = 1.5 (the row-line parameters).
ROW = {'tree_count': 3, 'tree_spacing': 1.5, 'row_start_y': 1.5}
#: Flowers on the canopy plane y = 1.5: three on tree 1 (x = 0), three on tree 2 (x = 1.5).
FLOWERS = np.array([[-0.3, 1.5, 1.2], [0.2, 1.5, 1.9], [0.4, 1.5, 1.0],
                    [1.1, 1.5, 1.4], [1.4, 1.5, 2.0], [1.7, 1.5, 1.1]])


def camera_pose(x):
    """Return the :class:`Transform` camera optical frame -> map of a camera at (x, 0, 1.5)."""
    return Transform(OPTICAL, np.array([x, 0.0, HEIGHT]))


def project(camera_x, points=FLOWERS, noise=0.0, seed=0):
    """Return the pixel-centre coordinates (u, v) of the ``points`` inside the 640x480 image."""
    camera = camera_pose(camera_x).inverse().apply(points)
    u = 500.0 * camera[:, 0] / camera[:, 2] + 319.5
    v = 500.0 * camera[:, 1] / camera[:, 2] + 239.5
    uv = np.stack([u, v], axis=1) + np.random.default_rng(seed).normal(0.0, noise, (len(u), 2))
    inside = (camera[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) \
        & (uv[:, 1] < 480)
    return uv[inside]


def transform_msg(pose, stamp_ns, child=CAMERA):
    from geometry_msgs.msg import TransformStamped
    msg = TransformStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 10**9)
    msg.header.frame_id, msg.child_frame_id = 'map', child
    t, q = pose.translation, pose.quaternion()
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = (
        float(v) for v in t)
    (msg.transform.rotation.x, msg.transform.rotation.y, msg.transform.rotation.z,
     msg.transform.rotation.w) = (float(v) for v in q)
    return msg


def camera_info_msg(stamp_ns=0, frame_id=CAMERA, rectification=True):
    """Return a calibrated 640x480 camera's info: K, P = [K|0], plumb_bob zeros, R I or 0."""
    from sensor_msgs.msg import CameraInfo
    info = CameraInfo()
    info.header.stamp.sec, info.header.stamp.nanosec = divmod(int(stamp_ns), 10**9)
    info.header.frame_id = frame_id
    info.width, info.height = 640, 480
    info.distortion_model = 'plumb_bob'
    info.d = [0.0] * 5
    info.k = [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]
    if rectification:
        info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [500.0, 0.0, 319.5, 0.0, 0.0, 500.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    return info


def detections_msg(stamp_ns, pixels, frame_id=CAMERA):
    """Return the segmenter's Detection2DArray: a 'flower' bbox centred on each pixel."""
    from vision_msgs.msg import Detection2D, Detection2DArray, ObjectHypothesisWithPose
    msg = Detection2DArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 10**9)
    msg.header.frame_id = frame_id
    for u, v in pixels:
        detection = Detection2D()
        detection.header = msg.header
        detection.bbox.center.position.x, detection.bbox.center.position.y = float(u), float(v)
        detection.bbox.size_x = detection.bbox.size_y = 14.0
        hypothesis = ObjectHypothesisWithPose()
        hypothesis.hypothesis.class_id, hypothesis.hypothesis.score = 'flower', 0.9
        detection.results.append(hypothesis)
        msg.detections.append(detection)
    return msg


@pytest.fixture(scope='module')
def client():
    from tf2_ros import StaticTransformBroadcaster, TransformBroadcaster
    client = rh.Client(DOMAIN_ID, name='bloom_mapper_test')
    try:
        client.static_tf = StaticTransformBroadcaster(client.node)
        client.static_tf.sendTransform(transform_msg(camera_pose(0.0), 0))
        client.tf = TransformBroadcaster(client.node)
        client.stamp = 1_700_000_000 * 10**9
        yield client
    finally:
        client.close()


def next_stamp(client):
    client.stamp += 100_000_000
    return client.stamp


class Mapper:
    """A bloom_mapper node in namespace ``/<namespace>`` and the test's ends of its topics."""

    def __init__(self, client, namespace, **parameters):
        from diagnostic_msgs.msg import DiagnosticArray
        from flower_seg_ros.bloom_mapper_node import BloomMapperNode
        from nav_msgs.msg import OccupancyGrid
        from rclpy.parameter import Parameter
        from rclpy.qos import (DurabilityPolicy, qos_profile_sensor_data, QoSProfile,
                               ReliabilityPolicy)
        from sensor_msgs.msg import CameraInfo, Image
        from vision_msgs.msg import Detection2DArray
        from visualization_msgs.msg import MarkerArray
        parameters.setdefault('tf_timeout', 1.0)   # only a frame without a transform waits
        self.client, self.namespace = client, namespace
        self.name = f'/{namespace}/bloom_mapper'
        self.node = BloomMapperNode(
            context=client.context, namespace=namespace,
            parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()])
        client.executor.add_node(self.node)
        node = client.node
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.detections_pub = node.create_publisher(Detection2DArray,
                                                    f'/{namespace}/detections', reliable)
        self.info_pub = node.create_publisher(CameraInfo, f'/{namespace}/camera_info',
                                              qos_profile_sensor_data)
        self.depth_pub = node.create_publisher(Image, f'/{namespace}/depth',
                                               qos_profile_sensor_data)
        self.markers, self.grids, self.diagnostics = [], [], []
        self.subs = [
            node.create_subscription(MarkerArray, f'/{namespace}/tree_counts',
                                     self.markers.append, self.latched),
            node.create_subscription(OccupancyGrid, f'/{namespace}/bloom_density',
                                     self.grids.append, self.latched),
            node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                     reliable),
        ]
        assert client.spin_until(
            lambda: self.detections_pub.get_subscription_count() > 0
            and self.info_pub.get_subscription_count() > 0
            and self.depth_pub.get_subscription_count() > 0
            and self.subs[0].get_publisher_count() > 0, 10.0), 'mapper not matched'

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name == f'{self.name}: bloom map':
                values = {kv.key: kv.value for kv in status.values}
                self.diagnostics.append((status.level, status.message, values))

    def publish_info(self, stamp_ns=0, **options):
        self.info_pub.publish(camera_info_msg(stamp_ns, **options))
        assert self.client.spin_until(
            lambda: self.node.diagnostics_values()['camera_info_received'] > 0, 5.0)

    def publish_depth(self, stamp_ns, depth, encoding='32FC1', frame_id=CAMERA):
        """Publish a depth image (best effort: again until the node has it)."""
        received = self.node.diagnostics_values()['depth_received']
        msg = rh.image_msg(depth, stamp_ns, frame_id, encoding=encoding)
        for _ in range(10):
            self.depth_pub.publish(msg)
            if self.client.spin_until(
                    lambda: self.node.diagnostics_values()['depth_received'] > received, 1.0):
                return
        raise AssertionError('the depth image never reached the mapper')

    def publish(self, stamp_ns, pixels, frame_id=CAMERA):
        msg = detections_msg(stamp_ns, pixels, frame_id)
        self.detections_pub.publish(msg)
        return msg

    def wait_values(self, timeout=10.0, **expected):
        """Wait until the node's counters hold ``expected``; return them."""
        def matches():
            values = self.node.diagnostics_values()
            return all(values[k] == v for k, v in expected.items())
        self.client.spin_until(matches, timeout)
        values = self.node.diagnostics_values()
        assert matches(), f'counters never matched {expected}: {values}'
        return values

    def labels(self):
        """Return the last tree_counts labels as a tree_id -> flowers dict."""
        if not self.markers:
            return {}
        texts = [m.text for m in self.markers[-1].markers if m.ns == 'tree_counts']
        return {tree: int(n) for tree, n in (t.split(': ') for t in texts)}

    def wait_labels(self, expected, after=0, timeout=10.0):
        """Wait for a tree_counts message (after index ``after``) with ``expected`` labels."""
        self.client.spin_until(
            lambda: len(self.markers) > after and self.labels() == expected, timeout)
        assert len(self.markers) > after and self.labels() == expected, \
            (self.labels(), self.node.diagnostics_values())

    def wait_diagnostics(self, predicate, timeout=10.0):
        ok = self.client.spin_until(
            lambda: self.diagnostics and predicate(*self.diagnostics[-1]), timeout)
        assert ok, f'diagnostics never matched; last: {self.diagnostics[-1:]}'
        return self.diagnostics[-1]

    def save(self):
        from std_srvs.srv import Trigger
        service = self.client.node.create_client(Trigger, f'{self.name}/save')
        try:
            assert service.wait_for_service(timeout_sec=limit(5.0))
            return self.client.call(service, Trigger.Request())
        finally:
            self.client.node.destroy_client(service)

    def close(self):
        """Stop the node as ``ros2 run``'s shutdown does: worker, files, then destroy."""
        if self.node is None:
            return
        self.node.stop()
        self.client.executor.remove_node(self.node)
        self.node.destroy_node()
        self.node = None
        for sub in self.subs:
            self.client.node.destroy_subscription(sub)
        self.client.node.destroy_publisher(self.detections_pub)
        self.client.node.destroy_publisher(self.info_pub)
        self.client.node.destroy_publisher(self.depth_pub)


@pytest.fixture
def mappers(client):
    started = []

    def start(namespace, **parameters):
        started.append(Mapper(client, namespace, **parameters))
        return started[-1]
    yield start
    for mapper in started:
        mapper.close()


def drive(client, mapper, camera_xs=(0.0, 0.5, 1.0), noise=0.3):
    """Publish one frame per camera position, its pose on /tf at the frame's stamp."""
    frames = []
    for index, x in enumerate(camera_xs):
        stamp = next_stamp(client)
        client.tf.sendTransform(transform_msg(camera_pose(x), stamp, child='rig_optical'))
        frames.append(mapper.publish(stamp, project(x, noise=noise, seed=index),
                                     frame_id='rig_optical'))
    return frames


def test_flowers_seen_in_three_frames_are_counted_once_on_their_tree(client, mappers):
    mapper = mappers('moving', **ROW)
    mapper.publish_info()
    # The camera moves 0.5 m between frames: 3 + 5 + 5 detections of 6 flowers.
    assert [len(project(x)) for x in (0.0, 0.5, 1.0)] == [3, 5, 5]
    drive(client, mapper)
    values = mapper.wait_values(frames_mapped=3, detections=13)
    assert values['flowers'] == 6 and values['flowers_on_trees'] == 6
    assert values['skipped_no_transform'] == 0 and values['errors'] == 0
    mapper.wait_labels({'1': 3, '2': 3, '3': 0})
    labels = [m for m in mapper.markers[-1].markers if m.ns == 'tree_counts']
    assert {m.type for m in labels} == {9}   # TEXT_VIEW_FACING
    assert [(m.pose.position.x, m.pose.position.y) for m in labels] == [
        (0.0, 1.5), (1.5, 1.5), (3.0, 1.5)]
    assert all(m.header.frame_id == 'map' for m in mapper.markers[-1].markers)
    flowers = [m for m in mapper.markers[-1].markers if m.ns == 'flowers'][0]
    found = np.array([(p.x, p.y, p.z) for p in flowers.points])
    nearest = np.linalg.norm(found[:, None] - FLOWERS[None], axis=2).min(axis=0)
    assert nearest.max() < 0.01   # each flower where it is (0.3 px noise: ~1 mm)
    status = mapper.wait_diagnostics(lambda level, message, values: values['frames_mapped'] == '3')
    assert status[:2] == (b'\x00', 'ok')


def test_frames_out_of_order_give_the_same_counts(client, mappers):
    mapper = mappers('reversed', **ROW)
    mapper.publish_info()
    # The poses go out first (tf keeps them), the frames newest first: one mapping, as in order.
    frames = []
    for index, x in enumerate((0.0, 0.5, 1.0)):
        stamp = next_stamp(client)
        client.tf.sendTransform(transform_msg(camera_pose(x), stamp, child='rig_optical'))
        frames.append((stamp, project(x, noise=0.3, seed=index)))
    for stamp, pixels in reversed(frames):
        mapper.publish(stamp, pixels, frame_id='rig_optical')
    values = mapper.wait_values(frames_mapped=3, detections=13)
    assert values['flowers'] == 6 and values['skipped_no_transform'] == 0
    mapper.wait_labels({'1': 3, '2': 3, '3': 0})


def test_republished_frame_replaces_its_detections(client, mappers):
    # Replacement alone: every landmark one flower (min_support 0; the next test weighs them).
    mapper = mappers('republish', min_support=0.0, **ROW)
    mapper.publish_info()
    frames = drive(client, mapper)
    mapper.wait_values(frames_mapped=3)
    mapper.wait_labels({'1': 3, '2': 3, '3': 0})
    # The segmenter republishes the last frame with the same header (a parameter change),
    # twice: the counts stay.
    for times in (1, 2):
        seen = len(mapper.markers)
        mapper.detections_pub.publish(frames[-1])
        mapper.wait_values(frames_mapped=3 + times, frames_replaced=times)
        mapper.wait_labels({'1': 3, '2': 3, '3': 0}, after=seen)
    assert mapper.node.diagnostics_values()['flowers'] == 6
    # Republished with fewer detections (a higher threshold): the first frame (x = 0) keeps
    # the flower at x = -0.3 only, the last (x = 1) the one at 1.4 only. Of the flowers they
    # lose, those at 0.2, 0.4 and 1.1 are still in the second frame; the one at 1.7 was in
    # the last frame only: it goes.
    first = frames[0]
    first.detections = first.detections[:1]
    mapper.detections_pub.publish(first)
    last = frames[-1]
    last.detections = [d for d in last.detections
                       if abs(d.bbox.center.position.x - project(1.0)[3][0]) < 1.0]
    mapper.detections_pub.publish(last)
    values = mapper.wait_values(frames_mapped=7, frames_replaced=4)
    mapper.wait_labels({'1': 3, '2': 2, '3': 0})
    assert values['flowers'] == 5


def test_a_flower_seen_in_one_of_the_frames_viewing_it_counts_as_that_share(client, mappers):
    mapper = mappers('support', **ROW)
    mapper.publish_info()
    # Frames at x 0, 0.5 and 1 all have the flower at x 0.4 in view; only the middle one
    # detects it (a piece of a cluster the others saw whole, say): a third of a flower.
    for x in (0.0, 0.5, 1.0):
        stamp = next_stamp(client)
        client.tf.sendTransform(transform_msg(camera_pose(x), stamp, child='rig_optical'))
        points = FLOWERS if x == 0.5 else np.delete(FLOWERS, 2, axis=0)
        mapper.publish(stamp, project(x, points=points), frame_id='rig_optical')
    values = mapper.wait_values(frames_mapped=3)
    mapper.wait_labels({'1': 2, '2': 3, '3': 0})
    assert values['landmarks'] == 6 and values['flowers'] == 5
    assert values['flowers_on_trees'] == 5


def test_without_camera_info_nothing_is_mapped(client, mappers):
    mapper = mappers('no_info', **ROW)
    stamp = next_stamp(client)
    mapper.publish(stamp, project(0.0))
    mapper.wait_values(skipped_no_camera_info=1, frames_received=1)
    level, message, values = mapper.wait_diagnostics(
        lambda level, message, values: values['skipped_no_camera_info'] == '1')
    assert level == b'\x01' and 'no camera_info' in message
    assert values['frames_mapped'] == '0' and values['flowers'] == '0'
    # The camera info comes (R left zero, as some drivers leave it: a monocular camera's is
    # the identity): the next frames are mapped.
    mapper.publish_info(rectification=False)
    mapper.publish(next_stamp(client), project(0.0))
    values = mapper.wait_values(frames_mapped=1)
    assert values['flowers'] == 3 and values['errors'] == 0
    mapper.wait_labels({'1': 3, '2': 0, '3': 0})


def test_frame_without_transform_is_skipped_and_counted(client, mappers):
    mapper = mappers('no_tf', tf_timeout=0.2, **ROW)
    mapper.publish_info()
    mapper.publish(next_stamp(client), project(0.0), frame_id='nowhere_optical')
    values = mapper.wait_values(skipped_no_transform=1)
    assert values['frames_mapped'] == 0 and 'nowhere_optical' in values['last_transform_error']
    level, message, values = mapper.wait_diagnostics(
        lambda level, message, values: values['skipped_no_transform'] == '1')
    assert level == b'\x01' and 'no transform' in message
    # It keeps working: the next frame, on the static camera frame, is mapped.
    mapper.publish(next_stamp(client), project(0.0))
    mapper.wait_values(frames_mapped=1, skipped_no_transform=1)
    mapper.wait_labels({'1': 3, '2': 0, '3': 0})


def test_frame_stamped_before_1970_is_skipped_and_counted(client, mappers):
    mapper = mappers('old_stamp', **ROW)
    mapper.publish_info()
    mapper.publish(-10**9, project(0.0))        # sec -1: rclpy's Time refuses it
    values = mapper.wait_values(skipped_bad_stamp=1)
    assert values['frames_mapped'] == 0 and values['errors'] == 0
    level, message, _ = mapper.wait_diagnostics(
        lambda level, message, values: values['skipped_bad_stamp'] == '1')
    assert level == b'\x01' and 'before 1970' in message
    # Detections whose rays miss the canopy are counted, not placed.
    mapper.publish(next_stamp(client), np.vstack([[np.nan, 240.0], project(0.0)]))
    values = mapper.wait_values(frames_mapped=1, detections_not_placed=1)
    assert values['flowers'] == 3


def _trees_csv(tmp_path):
    path = tmp_path / 'trees.csv'
    path.write_text('tree_id,row_id,x,y,variety\nA1,A,0.0,1.5,gala\nA2,A,1.5,1.5,gala\n'
                    'A3,A,3.0,1.5,fuji\n')
    return path


def test_restart_with_state_file_keeps_the_counts(client, mappers, tmp_path):
    options = {'trees_file': str(_trees_csv(tmp_path)), 'state_file': str(tmp_path / 'state.json')}
    first = mappers('restart', **options)
    first.publish_info()
    frames = drive(client, first)
    first.wait_values(frames_mapped=3)
    first.wait_labels({'A1': 3, 'A2': 3, 'A3': 0})
    first.close()   # stop() saves the state
    assert (tmp_path / 'state.json').is_file()
    second = mappers('restart', **options)
    second.wait_labels({'A1': 3, 'A2': 3, 'A3': 0})
    assert second.node.diagnostics_values()['flowers'] == 6
    # The reloaded map knows its frames: one republished now replaces, it adds nothing.
    second.publish_info()
    client.tf.sendTransform(transform_msg(camera_pose(0.5), rh.stamp_ns(frames[1].header),
                                          child='rig_optical'))
    second.detections_pub.publish(frames[1])
    values = second.wait_values(frames_mapped=1, frames_replaced=1)
    assert values['flowers'] == 6


def test_save_writes_csv_and_geojson(client, mappers, tmp_path):
    output = tmp_path / 'out' / 'counts.csv'
    output.parent.mkdir()
    mapper = mappers('save', trees_file=str(_trees_csv(tmp_path)), output_file=str(output))
    mapper.publish_info()
    drive(client, mapper)
    mapper.wait_values(frames_mapped=3)
    response = mapper.save()
    assert response.success, response.message
    assert str(output) in response.message
    with open(output, newline='') as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ['tree_id', 'row_id', 'x', 'y', 'flowers']
    assert [(r['tree_id'], r['row_id'], float(r['x']), float(r['y']), int(r['flowers']))
            for r in rows] == [('A1', 'A', 0.0, 1.5, 3), ('A2', 'A', 1.5, 1.5, 3),
                               ('A3', 'A', 3.0, 1.5, 0)]
    geojson = json.loads((tmp_path / 'out' / 'counts.geojson').read_text())
    assert geojson['type'] == 'FeatureCollection'
    assert [(f['properties']['tree_id'], f['properties']['flowers'],
             f['geometry']['coordinates']) for f in geojson['features']] == [
        ('A1', 3, [0.0, 1.5]), ('A2', 3, [1.5, 1.5]), ('A3', 0, [3.0, 1.5])]


def test_save_without_files_says_so(client, mappers):
    response = mappers('save_nothing').save()
    assert not response.success and 'output_file' in response.message


def test_bloom_density_reaches_a_late_subscriber(client, mappers):
    from nav_msgs.msg import OccupancyGrid
    mapper = mappers('density', grid_resolution=0.5, **ROW)
    mapper.publish_info()
    drive(client, mapper)
    mapper.wait_values(frames_mapped=3)
    mapper.wait_labels({'1': 3, '2': 3, '3': 0})
    # A subscriber that comes after the last publication (RViz opened late) gets it.
    late = []
    sub = client.node.create_subscription(OccupancyGrid, '/density/bloom_density', late.append,
                                          mapper.latched)
    try:
        assert client.spin_until(lambda: late, 5.0), 'no bloom_density for a late subscriber'
    finally:
        client.node.destroy_subscription(sub)
    grid = late[-1]
    assert grid.header.frame_id == 'map' and grid.info.resolution == 0.5
    assert len(grid.data) == grid.info.width * grid.info.height
    data = np.array(grid.data).reshape(grid.info.height, grid.info.width)
    assert data.max() == 100 and data.min() == 0
    # The cells hold the six flowers: the fullest cell is 100, the others in proportion.
    flowers = [m for m in mapper.markers[-1].markers if m.ns == 'flowers'][0]
    found = np.array([(p.x, p.y) for p in flowers.points])
    assert len(found) == 6
    cells = np.floor((found - [grid.info.origin.position.x,
                               grid.info.origin.position.y]) / 0.5).astype(int)
    per_cell = np.zeros(data.shape, dtype=int)
    np.add.at(per_cell, (cells[:, 1], cells[:, 0]), 1)
    assert np.array_equal(data, np.round(100 * per_cell / per_cell.max()))


def flower_positions(mapper):
    """Return the (n, 3) flower landmarks of the last tree_counts message."""
    flowers = [m for m in mapper.markers[-1].markers if m.ns == 'flowers'][0]
    return np.array([(p.x, p.y, p.z) for p in flowers.points])


def test_depth_image_of_its_stamp_places_the_flowers_at_its_depth(client, mappers):
    mapper = mappers('depth', **ROW)
    mapper.publish_info()
    pixels = project(0.0)          # flowers 0-2 on the canopy plane y = 1.5
    assert len(pixels) == 3
    # A depth image of the frame's stamp, 1.2 m everywhere (the camera's optical z is map y):
    # the flowers are 1.2 m in front of the camera, on their rays, not on the row plane.
    stamp = next_stamp(client)
    mapper.publish_depth(stamp, np.full((480, 640), 1.2, np.float32))
    mapper.publish(stamp, pixels)
    values = mapper.wait_values(frames_mapped=1, frames_mapped_with_depth=1)
    assert values['detections_at_depth'] == 3 and values['frames_mapped_on_canopy'] == 0
    mapper.wait_labels({'1': 3, '2': 0, '3': 0})
    expected = FLOWERS[:3] * [1.2 / 1.5, 1.0, 1.0]
    expected[:, 1] = 1.2
    expected[:, 2] = HEIGHT + (FLOWERS[:3, 2] - HEIGHT) * 1.2 / 1.5
    found = flower_positions(mapper)
    np.testing.assert_allclose(found[np.argsort(found[:, 0])], expected, atol=1e-3)
    # A frame whose stamp has no depth image (the last one is another stamp's): the canopy,
    # as without depth; three more flowers, on the row plane.
    seen = len(mapper.markers)
    mapper.publish(next_stamp(client), pixels)
    values = mapper.wait_values(frames_mapped=2, frames_mapped_on_canopy=1)
    assert values['frames_mapped_with_depth'] == 1 and values['detections_at_depth'] == 3
    mapper.wait_labels({'1': 6, '2': 0, '3': 0}, after=seen)
    found = flower_positions(mapper)
    on_canopy = found[np.abs(found[:, 1] - 1.5) < 1e-6]
    np.testing.assert_allclose(on_canopy[np.argsort(on_canopy[:, 0])], FLOWERS[:3], atol=1e-3)
    # 16UC1 millimetres at half the image's size (boxes scaled): the same 1.2 m, the same
    # flowers seen again.
    stamp = next_stamp(client)
    mapper.publish_depth(stamp, np.full((240, 320), 1200, np.uint16), encoding='16UC1')
    mapper.publish(stamp, pixels)
    values = mapper.wait_values(frames_mapped=3, frames_mapped_with_depth=2)
    assert values['detections_at_depth'] == 6 and values['landmarks'] == 6
    # A depth image that does not decode (mono16 is no depth encoding): the canopy, counted.
    stamp = next_stamp(client)
    mapper.publish_depth(stamp, np.full((480, 640), 1200, np.uint16), encoding='mono16')
    mapper.publish(stamp, pixels)
    values = mapper.wait_values(frames_mapped=4, frames_mapped_on_canopy=2, depth_errors=1)
    assert values['landmarks'] == 6 and 'mono16' in values['last_depth_error']
    level, message, _ = mapper.wait_diagnostics(
        lambda level, message, values: values['depth_errors'] == '1')
    assert level == b'\x01' and 'depth' in message


def test_detection_boxes_are_the_segmenters_pixel_boxes():
    from flower_seg_ros import bloom_map_messages as messages
    # The segmenter's box rows 1..4, columns 2..7 (half-open 1..5, 2..8): centre
    # ((2 + 8) / 2 - 0.5, (1 + 5) / 2 - 0.5) = (4.5, 2.5), size 6 x 4; and a one-pixel one.
    msg = detections_msg(0, [(4.5, 2.5), (7.0, 3.0)])
    msg.detections[0].bbox.size_x, msg.detections[0].bbox.size_y = 6.0, 4.0
    msg.detections[1].bbox.size_x = msg.detections[1].bbox.size_y = 1.0
    np.testing.assert_allclose(messages.detection_boxes(msg), [(1, 2, 5, 8), (3, 7, 4, 8)])
    assert messages.detection_boxes(detections_msg(0, [])).shape == (0, 4)


def test_a_frame_takes_the_camera_info_of_its_stamp_else_the_nearest():
    from flower_seg_ros import bloom_map_messages as messages
    infos = {(10, 0): 'a', (11, 0): 'b', (12, 500_000_000): 'c'}
    assert messages.camera_info_at(infos, (11, 0)) == 'b'
    assert messages.camera_info_at(infos, (11, 400_000_000)) == 'b'   # 0.4 s from b
    assert messages.camera_info_at(infos, (11, 900_000_000)) == 'c'   # 0.6 s from c, 0.9 from b
    assert messages.camera_info_at(infos, (99, 0)) == 'c'             # after the last
    assert messages.camera_info_at(infos, (0, 0)) == 'a'              # before the first
    assert messages.camera_info_at({}, (11, 0)) is None
