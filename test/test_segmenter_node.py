"""The segmenter node over real DDS on loopback (ROS_DOMAIN_ID 61).

The node runs as a subprocess (``python -m flower_seg_ros.segmenter_node`` with
``config/segmenter.yaml``) with the shipped network; this process publishes small frames and
talks to the node's parameter services as ``ros2 param set/get`` do. The image subscription
is switched to reliable with depth 20 through its QoS override parameters, so every frame
published here reaches the node's callback (the node's own one-frame mailbox does the
dropping) and the frame counters are exact.
"""

import time

from flower_seg_ros.image_codec import encode_array
import numpy as np
import pytest
import ros_harness as rh
from time_limits import limit

DOMAIN_ID = 61
NODE = '/segmenter'


@pytest.fixture(scope='module')
def ros():
    process = rh.start_segmenter(DOMAIN_ID, [
        '-p', 'scale:=1.0',
        '-p', 'qos_overrides./image.subscription.reliability:=reliable',
        '-p', 'qos_overrides./image.subscription.depth:=20'])
    client = rh.Client(DOMAIN_ID)
    try:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image
        publisher = client.node.create_publisher(
            Image, 'image', QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        outputs = rh.Outputs(client)
        names = client.list_parameters(NODE, timeout=60.0)
        assert 'tau0' in names
        assert client.spin_until(
            lambda: publisher.get_subscription_count() > 0
            and outputs.subs[0].get_publisher_count() > 0, 20.0), 'node not matched'
        yield _Ros(process, client, publisher, outputs)
    finally:
        client.close()
        elapsed, code, out, err = rh.stop_process(process)
        print(out[-3000:], err[-3000:])


class _Ros:
    def __init__(self, process, client, publisher, outputs):
        self.process, self.client, self.publisher, self.outputs = (
            process, client, publisher, outputs)
        self._stamp = int(time.time() * 1e9)

    def next_stamp(self):
        self._stamp += 1_000_000
        return self._stamp

    def publish(self, image, encoding='rgb8', frame_id='camera', **fields):
        stamp = self.next_stamp()
        msg = rh.image_msg(image, stamp, frame_id=frame_id, encoding=encoding)
        for name, value in fields.items():
            setattr(msg, name, value)
        self.publisher.publish(msg)
        return msg

    def wait_mask(self, stamp, after=0, timeout=30.0):
        """Wait for a mask with ``stamp`` among the masks after index ``after``."""
        def find():
            for msg in self.outputs.masks[after:]:
                if rh.stamp_ns(msg.header) == stamp:
                    return msg
            return None
        self.client.spin_until(lambda: find() is not None, timeout)
        found = find()
        assert found is not None, f'no mask for stamp {stamp} within {limit(timeout):g} s'
        return found

    def wait_diag(self, predicate, timeout=15.0):
        ok = self.client.spin_until(
            lambda: predicate(self.outputs.last_diagnostics()), timeout)
        assert ok, f'diagnostics never matched; last: {self.outputs.last_diagnostics()}'
        return self.outputs.last_diagnostics()

    def flowers_for(self, stamp, timeout=10.0):
        return _last_for(self.client, self.outputs.flowers, stamp, timeout)

    def detections_for(self, stamp, timeout=10.0):
        return _last_for(self.client, self.outputs.detections, stamp, timeout)

    def alive(self):
        assert self.process.poll() is None, 'segmenter process died'


def _last_for(client, messages, stamp, timeout, after=0):
    """Wait for a message with ``stamp`` among ``messages[after:]``; return the last or None."""
    def find():
        matches = [m for m in messages[after:] if rh.stamp_ns(m.header) == stamp]
        return matches[-1] if matches else None
    client.spin_until(lambda: find() is not None, timeout)
    return find()


def _int(diag, key):
    return int(diag.get(key, 0))


def _fmt(stamp):
    """Format a stamp in ns as the node writes it in diagnostics ('sec.nanosec')."""
    return f'{stamp // 10**9}.{stamp % 10**9:09d}'


@pytest.mark.timing
def test_image_in_mask_and_count_out_with_input_header(ros):
    frame = rh.flower_frame()
    sent = ros.publish(frame, frame_id='orchard_cam')
    stamp = rh.stamp_ns(sent.header)
    mask = ros.wait_mask(stamp)
    assert mask.header.frame_id == 'orchard_cam'
    assert (mask.header.stamp.sec, mask.header.stamp.nanosec) == (
        sent.header.stamp.sec, sent.header.stamp.nanosec)
    assert (mask.height, mask.width, mask.encoding) == (240, 320, 'mono8')
    assert mask.step == 320 and len(mask.data) == 240 * 320
    values = set(np.unique(rh.mask_array(mask)).tolist())
    assert values <= {0, 255}
    flowers = ros.flowers_for(stamp)
    assert flowers is not None and flowers.header.frame_id == 'orchard_cam'
    assert ros.client.spin_until(lambda: len(ros.outputs.counts) > 0, 5.0)
    assert ros.outputs.counts[-1].data == len(flowers.poses)
    for pose in flowers.poses:   # centroids in pixel coordinates, inside the mask
        col, row = int(round(pose.position.x)), int(round(pose.position.y))
        assert 0 <= row < 240 and 0 <= col < 320
    # The detections: same header, one per counted flower, in the same order; each pixel
    # bbox holds its flower's centroid.
    detections = ros.detections_for(stamp)
    assert detections is not None and detections.header == sent.header
    assert len(detections.detections) == len(flowers.poses)
    for detection, pose in zip(detections.detections, flowers.poses):
        box = detection.bbox
        assert detection.header == sent.header and detection.id == ''
        assert abs(pose.position.x - box.center.position.x) <= box.size_x / 2
        assert abs(pose.position.y - box.center.position.y) <= box.size_y / 2
        assert [r.hypothesis.class_id for r in detection.results] == ['flower']
        assert 0.0 <= detection.results[0].hypothesis.score <= 1.0
    diag = ros.wait_diag(lambda d: d.get('last_stamp') == _fmt(stamp))
    assert float(diag['last_latency_s']) >= float(diag['last_processing_s']) > 0.0


# Two discs (row, col, radius) for the in-process node: a white one its scorer is sure of
# (flower probability 0.95) and a grey one it is less sure of (0.73).
DISCS = {255: (30, 40, 10), 205: (80, 110, 7)}


def disc_scorer(portraits):
    """Score bright pixels as flowers: raw m_F - m_B = (min channel - 180) / 25, else -4."""
    level = portraits.min(axis=3).astype(np.float32)
    m_f = np.where(level > 180, (level - 180) / 25.0, -4.0)
    return np.stack([np.zeros_like(m_f), m_f], axis=1)


def disc_frame():
    image = np.full((120, 160, 3), (60, 110, 45), np.uint8)
    rows, cols = np.ogrid[:120, :160]
    for level, (r, c, rad) in DISCS.items():
        image[(rows - r) ** 2 + (cols - c) ** 2 <= rad ** 2] = level
    return image


@pytest.fixture(scope='module')
def fake(ros):
    """Run a segmenter in this process (namespace /fake): :func:`disc_scorer`, no refinement."""
    from flower_seg_ros.segmenter_node import SegmenterNode
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    client = ros.client
    node = SegmenterNode(scorer=disc_scorer, context=client.context, namespace='fake',
                         parameter_overrides=[
                             Parameter('scale', value=1.0), Parameter('refinement', value='none'),
                             Parameter('qos_overrides./fake/image.subscription.reliability',
                                       value='reliable')])
    client.executor.add_node(node)
    publisher = client.node.create_publisher(
        Image, 'fake/image', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    outputs = rh.Outputs(client, prefix='fake/', node_name='/fake/segmenter')
    try:
        assert client.spin_until(
            lambda: publisher.get_subscription_count() > 0
            and outputs.subs[3].get_publisher_count() > 0, 20.0), 'fake node not matched'
        yield _Ros(None, client, publisher, outputs)
    finally:
        node.stop()
        client.executor.remove_node(node)
        node.destroy_node()


def test_detections_are_the_drawn_discs_with_header_and_scores(fake):
    sent = fake.publish(disc_frame(), frame_id='orchard_cam')
    detections = fake.detections_for(rh.stamp_ns(sent.header), timeout=30.0)
    assert detections is not None, 'no detections'
    assert detections.header == sent.header
    assert len(detections.detections) == 2
    found = {}
    for detection in detections.detections:
        assert detection.header == sent.header and detection.id == ''
        box = detection.bbox
        (hypothesis,) = detection.results
        assert hypothesis.hypothesis.class_id == 'flower'
        found[(box.center.position.y, box.center.position.x, box.size_y, box.size_x,
               box.center.theta)] = hypothesis.hypothesis.score
    # A disc of radius rad at (r, c) spans rows r - rad .. r + rad: centre (c, r) exactly
    # (pixel centres), size 2 rad + 1; its score is the mean flower probability.
    white, grey = ((r, c, 2 * rad + 1, 2 * rad + 1, 0.0) for r, c, rad in DISCS.values())
    assert set(found) == {white, grey}
    assert found[white] == pytest.approx(1 / (1 + np.exp(-3.0)), abs=1e-3)
    assert found[grey] == pytest.approx(1 / (1 + np.exp(-1.0)), abs=1e-3)
    assert 0.0 <= found[grey] < found[white] <= 1.0


def test_detections_republished_with_the_same_header_after_tau0(fake):
    assert fake.client.set_parameter('/fake/segmenter', 'tau0', 0.3).successful
    sent = fake.publish(disc_frame())
    stamp = rh.stamp_ns(sent.header)
    first = fake.detections_for(stamp, timeout=30.0)
    assert first is not None and len(first.detections) == 2
    index = len(fake.outputs.detections)
    try:
        # Above the grey disc's 0.73: the frame comes again, same header, one flower left.
        assert fake.client.set_parameter('/fake/segmenter', 'tau0', 0.75).successful
        again = _last_for(fake.client, fake.outputs.detections, stamp, 15.0, after=index)
        assert again is not None, 'detections not republished'
        assert again.header == sent.header
        assert [d.header for d in again.detections] == [sent.header]
        assert again.detections[0].bbox.size_x == 2 * DISCS[255][2] + 1
    finally:
        fake.client.set_parameter('/fake/segmenter', 'tau0', 0.3)


def test_auto_scale_chooses_the_scale_from_the_first_frame_with_flowers(ros):
    """Blossoms 51 px across ask for scale 40 / 51: the node sets its own ``scale`` to 0.8."""
    from flower_seg_ros.segmenter_node import SegmenterNode
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    client = ros.client
    node = SegmenterNode(scorer=disc_scorer, context=client.context, namespace='auto',
                         parameter_overrides=[
                             Parameter('auto_scale', value=True),
                             Parameter('refinement', value='none'),
                             Parameter('qos_overrides./auto/image.subscription.reliability',
                                       value='reliable')])
    client.executor.add_node(node)
    publisher = client.node.create_publisher(
        Image, 'auto/image', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    auto = _Ros(None, client, publisher,
                rh.Outputs(client, prefix='auto/', node_name='/auto/segmenter'))
    try:
        assert client.spin_until(
            lambda: publisher.get_subscription_count() > 0
            and auto.outputs.subs[3].get_publisher_count() > 0, 20.0), 'node not matched'
        # A frame without flowers: probed, nothing chosen, segmented at the scale it has.
        empty = auto.publish(np.full((240, 320, 3), (60, 110, 45), np.uint8))
        auto.wait_mask(rh.stamp_ns(empty.header))
        diag = auto.wait_diag(lambda d: d.get('auto_scale') == 'probing (1 frames so far)')
        assert float(diag['scale']) == 0.5
        image = np.full((240, 320, 3), (60, 110, 45), np.uint8)
        rows, cols = np.ogrid[:240, :320]
        for r in (55, 175):
            for c in (55, 160, 265):
                image[(rows - r) ** 2 + (cols - c) ** 2 <= 25 ** 2] = 255
        sent = auto.publish(image)
        stamp = rh.stamp_ns(sent.header)
        auto.wait_mask(stamp)
        assert client.get_parameter('/auto/segmenter', 'scale') == 0.8
        diag = auto.wait_diag(lambda d: d.get('auto_scale', '').startswith('chosen'))
        assert diag['auto_scale'].startswith(f'chosen: 0.8 from the frame of {_fmt(stamp)}')
        assert float(diag['scale']) == 0.8
        detections = auto.detections_for(stamp)
        assert detections is not None and len(detections.detections) == 6
        # Chosen once: the next frames keep it; asked again, the next frame is probed again.
        assert client.set_parameter('/auto/segmenter', 'auto_scale', True).successful
        assert auto.wait_diag(lambda d: d.get('auto_scale', '').startswith('chosen'))
        assert client.set_parameter('/auto/segmenter', 'auto_scale', False).successful
        assert client.set_parameter('/auto/segmenter', 'auto_scale', True).successful
        again = auto.publish(np.full((240, 320, 3), (60, 110, 45), np.uint8))
        auto.wait_mask(rh.stamp_ns(again.header))
        auto.wait_diag(lambda d: d.get('auto_scale') == 'probing (1 frames so far)')
        assert client.get_parameter('/auto/segmenter', 'scale') == 0.8
        # A scale set by hand while probing ends the probes: the flowers are not probed.
        assert client.set_parameter('/auto/segmenter', 'scale', 0.6).successful
        auto.wait_diag(lambda d: d.get('auto_scale') == 'kept: scale set by hand')
        sent = auto.publish(image)
        auto.wait_mask(rh.stamp_ns(sent.header))
        assert client.get_parameter('/auto/segmenter', 'scale') == 0.6
    finally:
        node.stop()
        client.executor.remove_node(node)
        node.destroy_node()


@pytest.mark.timing
def test_encodings_through_the_node_give_the_same_mask(ros):
    frame = rh.flower_frame(seed=5)
    reference = ros.wait_mask(rh.stamp_ns(ros.publish(frame).header))
    bgr = ros.publish(np.ascontiguousarray(frame[:, :, ::-1]), encoding='bgr8')
    np.testing.assert_array_equal(rh.mask_array(ros.wait_mask(rh.stamp_ns(bgr.header))),
                                  rh.mask_array(reference))
    rgba = np.dstack([frame, np.full(frame.shape[:2], 255, np.uint8)])
    sent = ros.publish(rgba, encoding='rgba8')
    np.testing.assert_array_equal(rh.mask_array(ros.wait_mask(rh.stamp_ns(sent.header))),
                                  rh.mask_array(reference))
    gray16 = (frame.mean(axis=2) * 257).astype(np.uint16)
    fields = encode_array('mono16', gray16)
    sent = ros.publish(np.frombuffer(fields['data'], np.uint8).reshape(240, 640),
                       encoding='mono16', width=320, step=640)
    assert ros.wait_mask(rh.stamp_ns(sent.header)).width == 320
    mosaic = np.zeros(frame.shape[:2], np.uint8)
    mosaic[0::2, 0::2] = frame[0::2, 0::2, 0]
    mosaic[0::2, 1::2] = frame[0::2, 1::2, 1]
    mosaic[1::2, 0::2] = frame[1::2, 0::2, 1]
    mosaic[1::2, 1::2] = frame[1::2, 1::2, 2]
    sent = ros.publish(mosaic, encoding='bayer_rggb8')
    mask = ros.wait_mask(rh.stamp_ns(sent.header))
    assert (mask.height, mask.width) == (240, 320)


@pytest.mark.timing
def test_frames_of_different_sizes_in_one_stream(ros):
    # As the bundled samples come from the player: landscape vehicle frames and a portrait
    # photograph in one stream. Each mask has its frame's size; the same frame after another
    # size gives the same mask.
    landscape = rh.flower_frame(seed=17)
    portrait = rh.flower_frame(height=300, width=180, n_flowers=5, seed=19)
    masks = []
    for frame in (landscape, portrait, landscape):
        sent = ros.publish(frame)
        mask = ros.wait_mask(rh.stamp_ns(sent.header))
        assert (mask.height, mask.width, mask.step) == frame.shape[:2] + (frame.shape[1],)
        masks.append(rh.mask_array(mask))
    np.testing.assert_array_equal(masks[2], masks[0])
    ros.alive()


@pytest.mark.timing
def test_tau0_set_through_parameter_service_rerefines_and_republishes(ros):
    # A low and a high tau0 (tau_F = 1.25 tau0 must stay in (tau_B, 1)): the soft borders of
    # the blossoms' scores differ between the two even for a confident network.
    low, high = 0.15, 0.75
    frame = rh.flower_frame(seed=7, n_flowers=12)
    assert ros.client.set_parameter(NODE, 'tau0', low).successful
    ros.client.spin_for(0.3)
    first = ros.publish(frame)
    stamp = rh.stamp_ns(first.header)
    mask_low = rh.mask_array(ros.wait_mask(stamp))
    diag = ros.wait_diag(lambda d: d.get('last_stamp') == _fmt(stamp))
    republished_before = _int(diag, 'frames_republished')
    processed_before = _int(diag, 'frames_processed')

    index = len(ros.outputs.masks)
    result = ros.client.set_parameter(NODE, 'tau0', high)
    assert result.successful, result.reason
    assert ros.client.get_parameter(NODE, 'tau0') == pytest.approx(high)
    # The last frame comes again, same header, refined at the new tau0 - no new frame sent.
    republished = ros.wait_mask(stamp, after=index)
    assert republished.header.frame_id == first.header.frame_id
    mask_high = rh.mask_array(republished)
    assert (mask_high != mask_low).any(), f'tau0 {low} -> {high} did not change the mask'
    diag = ros.wait_diag(lambda d: _int(d, 'frames_republished') > republished_before)
    assert _int(diag, 'frames_processed') == processed_before   # from cached scores

    # The next frame uses the new tau0: the same image gives the republished mask.
    again = ros.publish(frame)
    np.testing.assert_array_equal(rh.mask_array(ros.wait_mask(rh.stamp_ns(again.header))),
                                  mask_high)
    # And back: re-refining that frame at the low tau0 gives the first mask again.
    index = len(ros.outputs.masks)
    assert ros.client.set_parameter(NODE, 'tau0', low).successful
    back = ros.wait_mask(rh.stamp_ns(again.header), after=index)
    np.testing.assert_array_equal(rh.mask_array(back), mask_low)


@pytest.mark.timing
@pytest.mark.parametrize('value,why', [
    (1.5, 'range'), (-0.2, 'range'), (0.0, 'tau0'), (1.0, 'tau0'), ('high', 'type'),
    (0.05, 'tau_f'),   # tau_F = 1.25 * 0.05 = 0.0625 is not above tau_B = 0.1
])
def test_invalid_tau0_refused_with_reason_and_old_value_kept(ros, value, why):
    assert ros.client.set_parameter(NODE, 'tau0', 0.3).successful
    result = ros.client.set_parameter(NODE, 'tau0', value)
    assert not result.successful
    assert why in result.reason.lower(), result.reason
    assert ros.client.get_parameter(NODE, 'tau0') == pytest.approx(0.3)


def _set_and_wait_republished(ros, name, value, stamp):
    """Set a re-refining parameter; return the republished mask of the frame ``stamp``."""
    index = len(ros.outputs.masks)
    result = ros.client.set_parameter(NODE, name, value)
    assert result.successful, result.reason
    return rh.mask_array(ros.wait_mask(stamp, after=index))


@pytest.mark.timing
def test_refinement_switch_rerefines_and_republishes(ros):
    frame = rh.orchard_frame(1)
    assert ros.client.get_parameter(NODE, 'refinement') == 'rgr+densecrf'   # the yaml
    first = ros.publish(frame)
    stamp = rh.stamp_ns(first.header)
    mask_default = rh.mask_array(ros.wait_mask(stamp))
    diag = ros.wait_diag(lambda d: d.get('last_stamp') == _fmt(stamp))
    assert diag['refinement'] == 'rgr+densecrf'
    republished = _int(diag, 'frames_republished')
    processed = _int(diag, 'frames_processed')
    try:
        # rgr+densecrf -> densecrf: the last frame comes again, same header, refined by
        # the CRF on the softmax alone.
        mask_crf = _set_and_wait_republished(ros, 'refinement', 'densecrf', stamp)
        assert (mask_crf != mask_default).any(), 'rgr+densecrf -> densecrf: same mask'
        ros.wait_diag(lambda d: _int(d, 'frames_republished') > republished
                      and d.get('refinement') == 'densecrf')
        # The CRF weights are dynamic too: no pairwise terms at all is the unary's arg max.
        _set_and_wait_republished(ros, 'crf_gaussian_compat', 0.0, stamp)
        mask_bare = _set_and_wait_republished(ros, 'crf_bilateral_compat', 0.0, stamp)
        assert (mask_bare != mask_crf).any(), 'the CRF weights did not change the mask'
        # The next frame is refined by the CRF with those weights.
        again = ros.publish(frame)
        stamp = rh.stamp_ns(again.header)
        np.testing.assert_array_equal(rh.mask_array(ros.wait_mask(stamp)), mask_bare)
        _set_and_wait_republished(ros, 'crf_gaussian_compat', 3.0, stamp)
        restored = _set_and_wait_republished(ros, 'crf_bilateral_compat', 10.0, stamp)
        np.testing.assert_array_equal(restored, mask_crf)
        # Back to the default: the first mask again (deterministic), from the cached scores.
        np.testing.assert_array_equal(
            _set_and_wait_republished(ros, 'refinement', 'rgr+densecrf', stamp), mask_default)
        diag = ros.wait_diag(lambda d: d.get('refinement') == 'rgr+densecrf'
                             and _int(d, 'frames_republished') == republished + 6)
        assert _int(diag, 'frames_processed') == processed + 1   # one new frame only
    finally:
        for name, value in (('refinement', 'rgr+densecrf'), ('crf_gaussian_compat', 3.0),
                            ('crf_bilateral_compat', 10.0)):
            ros.client.set_parameter(NODE, name, value)


@pytest.mark.timing
@pytest.mark.parametrize('name,value,why', [
    ('refinement', 'crf', "one of 'rgr', 'densecrf'"), ('refinement', '', 'refinement'),
    ('refinement', 3, 'type'), ('crf_bilateral_sxy', 0.5, 'range'),
    ('crf_bilateral_sxy', 80, 'type'), ('crf_bilateral_srgb', 300.0, 'range'),
    ('crf_bilateral_compat', -1.0, 'range'), ('crf_gaussian_sxy', 0.0, 'range'),
    ('crf_gaussian_compat', 101.0, 'range'), ('crf_iterations', 0, 'range'),
    ('crf_work_scale', 1.5, 'range'), ('crf_work_scale', 0.0, 'range')])
def test_invalid_refinement_refused_with_reason_and_old_value_kept(ros, name, value, why):
    before = ros.client.get_parameter(NODE, name)
    result = ros.client.set_parameter(NODE, name, value)
    assert not result.successful
    assert why in result.reason.lower(), result.reason
    assert ros.client.get_parameter(NODE, name) == before


def test_refinement_parameters_are_described():
    from flower_seg_ros.segmenter_node import PARAMETERS, REFINE_PARAMETERS
    for name in ('refinement', 'crf_gaussian_sxy', 'crf_gaussian_compat', 'crf_bilateral_sxy',
                 'crf_bilateral_srgb', 'crf_bilateral_compat', 'crf_iterations',
                 'crf_work_scale'):
        assert name in PARAMETERS and name in REFINE_PARAMETERS, name
        descriptor = PARAMETERS[name][1]
        if name != 'refinement':
            assert descriptor.get('floating_point_range') or descriptor.get('integer_range')


@pytest.mark.timing
def test_read_only_and_ranged_parameters(ros):
    result = ros.client.set_parameter(NODE, 'model_path', '/tmp/other.pt')
    assert not result.successful and 'read-only' in result.reason.lower().replace('_', '-')
    assert not ros.client.set_parameter(NODE, 'device', 'cuda:0').successful
    assert not ros.client.set_parameter(NODE, 'mc_sets', 0).successful
    assert not ros.client.set_parameter(NODE, 'overlap', 0.5).successful
    descriptor = ros.client.describe_parameter(NODE, 'tau0')
    assert descriptor.description and descriptor.floating_point_range
    assert descriptor.floating_point_range[0].to_value == pytest.approx(1.0)
    assert ros.client.describe_parameter(NODE, 'model_path').read_only
    crf = ros.client.describe_parameter(NODE, 'crf_bilateral_sxy')
    assert crf.description and crf.floating_point_range[0].from_value == pytest.approx(1.0)
    assert 'densecrf' in ros.client.describe_parameter(NODE, 'refinement').description
    # Values come from config/segmenter.yaml, except the scale overridden on the command line.
    assert ros.client.get_parameter(NODE, 'mc_sets') == 10
    assert ros.client.get_parameter(NODE, 'scale') == pytest.approx(1.0)


@pytest.mark.timing
def test_malformed_frames_are_counted_and_skipped(ros):
    before = ros.wait_diag(lambda d: 'frames_bad' in d)
    frame = rh.flower_frame(height=40, width=40, n_flowers=2, radius=5)
    ros.publish(frame, encoding='yuv422')
    ros.publish(frame, step=100)                        # row shorter than width * 3
    ros.publish(frame, step=130)                        # data shorter than step * height
    ros.publish(np.zeros((0, 0, 3), np.uint8))          # zero size
    ros.wait_diag(lambda d: _int(d, 'frames_bad') >= _int(before, 'frames_bad') + 4)
    assert ros.client.set_parameter(NODE, 'max_input_pixels', 1000).successful
    try:
        ros.publish(frame)                              # 1600 pixels > 1000
        diag = ros.wait_diag(lambda d: _int(d, 'frames_bad') >= _int(before, 'frames_bad') + 5)
    finally:
        assert ros.client.set_parameter(NODE, 'max_input_pixels', 20_000_000).successful
    for key in ('bad_unknown_encoding', 'bad_bad_step', 'bad_bad_data_length',
                'bad_zero_size', 'bad_too_large'):
        assert _int(diag, key) == _int(before, key) + 1, key
    ros.alive()
    good = ros.publish(rh.flower_frame())
    assert ros.wait_mask(rh.stamp_ns(good.header)).width == 320


@pytest.mark.timing
def test_overlay_and_uncertainty_only_while_subscribed(ros):
    frame = rh.flower_frame(seed=11)
    sent = ros.publish(frame)
    ros.wait_mask(rh.stamp_ns(sent.header))
    diag = ros.wait_diag(lambda d: d.get('last_stamp') == _fmt(rh.stamp_ns(sent.header)))
    assert _int(diag, 'overlays_published') == 0
    assert _int(diag, 'uncertainty_published') == 0

    extra = rh.Outputs(ros.client, overlay=True, uncertainty=True)
    try:
        assert ros.client.spin_until(
            lambda: extra.subs[-1].get_publisher_count() > 0
            and extra.subs[-2].get_publisher_count() > 0, 10.0)
        ros.client.spin_for(0.5)
        sent = ros.publish(frame)
        stamp = rh.stamp_ns(sent.header)
        assert ros.client.spin_until(lambda: extra.overlays and extra.uncertainty, 30.0)
        overlay, spread = extra.overlays[-1], extra.uncertainty[-1]
        assert rh.stamp_ns(overlay.header) == stamp == rh.stamp_ns(spread.header)
        assert (overlay.encoding, overlay.height, overlay.width) == ('rgb8', 240, 320)
        assert (spread.encoding, spread.height, spread.width) == ('32FC1', 240, 320)
        values = np.frombuffer(spread.data, '<f4')
        assert np.isfinite(values).all() and values.min() >= 0.0 and values.max() <= 0.5
        pixels = np.frombuffer(overlay.data, np.uint8).reshape(240, 320, 3)
        mask = rh.mask_array(ros.wait_mask(stamp)) > 0
        np.testing.assert_array_equal(pixels[~mask], frame[~mask])
    finally:
        for sub in extra.subs:
            ros.client.node.destroy_subscription(sub)


@pytest.mark.timing
def test_30hz_publisher_keeps_latency_bounded_and_processes_newest(ros):
    frame = rh.flower_frame(seed=13)
    ros.client.spin_for(0.3)
    before = ros.wait_diag(lambda d: 'frames_received' in d)
    index = len(ros.outputs.masks)
    diag_index = len(ros.outputs.diagnostics)
    sent = []
    period = 1.0 / 30.0
    next_time = time.monotonic()
    for _ in range(60):
        sent.append(rh.stamp_ns(ros.publish(frame).header))
        next_time += period
        while time.monotonic() < next_time:
            ros.client.executor.spin_once(timeout_sec=max(0.0, next_time - time.monotonic()))
    received0 = _int(before, 'frames_received')
    diag = ros.wait_diag(
        lambda d: _int(d, 'frames_received') == received0 + 60
        and _int(d, 'frames_processed') + _int(d, 'frames_dropped')
        == _int(before, 'frames_processed') + _int(before, 'frames_dropped') + 60
        and d.get('last_stamp') == _fmt(sent[-1]), 60.0)
    processed = _int(diag, 'frames_processed') - _int(before, 'frames_processed')
    dropped = _int(diag, 'frames_dropped') - _int(before, 'frames_dropped')
    assert dropped > 0 and processed + dropped == 60
    # The newest frame is always the one processed: the last one sent is among the outputs,
    # outputs come in publishing order, and no frame waits for more than a few frame periods.
    ros.wait_mask(sent[-1], after=index)
    stamps = [rh.stamp_ns(m.header) for m in ros.outputs.masks[index:]]
    assert stamps == sorted(stamps) and set(stamps) <= set(sent)
    waits = [float(d['last_queue_wait_s']) for d in ros.outputs.diagnostics[diag_index:]
             if 'last_queue_wait_s' in d]
    assert waits and max(waits) < limit(0.5), waits
    # Receipt-to-mask latency = one processing time plus that short wait, frame by frame.
    for d in ros.outputs.diagnostics[diag_index:]:
        if 'last_latency_s' in d:
            assert float(d['last_latency_s']) < float(d['last_processing_s']) + limit(0.5), d
