"""The segmenter with ``input_transport:=compressed`` over real DDS (ROS_DOMAIN_ID 75).

The node subscribes ``image/compressed`` (sensor_msgs/CompressedImage); JPEG and PNG frames
give a mask with the input header, and corrupt or unsupported data is counted as bad and
skipped while the node goes on.
"""

import array
import time

from flower_seg_ros.image_codec import encode_compressed
import numpy as np
import pytest
import ros_harness as rh

DOMAIN_ID = 75
NODE = '/segmenter'

pytestmark = pytest.mark.timing


@pytest.fixture(scope='module')
def ros():
    process = rh.start_segmenter(DOMAIN_ID, [
        '-p', 'scale:=1.0', '-p', 'input_transport:=compressed',
        '-p', 'qos_overrides./image/compressed.subscription.reliability:=reliable',
        '-p', 'qos_overrides./image/compressed.subscription.depth:=20'])
    client = rh.Client(DOMAIN_ID)
    try:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CompressedImage
        publisher = client.node.create_publisher(
            CompressedImage, 'image/compressed',
            QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
        outputs = rh.Outputs(client)
        assert 'input_transport' in client.list_parameters(NODE, timeout=60.0)
        assert client.spin_until(
            lambda: publisher.get_subscription_count() > 0
            and outputs.subs[0].get_publisher_count() > 0, 20.0), 'node not matched'
        yield client, publisher, outputs, process
    finally:
        client.close()
        _, _, out, err = rh.stop_process(process)
        print(out[-3000:], err[-3000:])


def _compressed(data, fmt, stamp_ns, frame_id='orchard_cam'):
    from sensor_msgs.msg import CompressedImage
    msg = CompressedImage(format=fmt)
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.data = array.array('B', data)
    return msg


def _wait_mask(client, outputs, stamp, timeout=30.0):
    def find():
        return next((m for m in outputs.masks if rh.stamp_ns(m.header) == stamp), None)
    client.spin_until(lambda: find() is not None, timeout)
    mask = find()
    assert mask is not None, f'no mask for stamp {stamp}'
    return mask


def test_jpeg_and_png_frames_give_masks_with_the_input_header(ros):
    client, publisher, outputs, process = ros
    frame = rh.orchard_frame()
    stamp = int(time.time() * 1e9)
    masks = {}
    for k, codec in enumerate(('jpeg', 'png')):
        fmt, data = encode_compressed(frame, codec)
        publisher.publish(_compressed(data, fmt, stamp + k))
        masks[codec] = _wait_mask(client, outputs, stamp + k)
        assert masks[codec].header.frame_id == 'orchard_cam'
        assert (masks[codec].height, masks[codec].width) == (240, 320)
        assert masks[codec].encoding == 'mono8'
    png = rh.mask_array(masks['png'])
    assert (png > 0).any()                          # the frame's blossoms are found
    # JPEG loses a little colour; the masks still agree on nearly every pixel.
    assert (png == rh.mask_array(masks['jpeg'])).mean() > 0.97
    assert client.get_parameter(NODE, 'input_transport') == 'compressed'
    assert not client.set_parameter(NODE, 'input_transport', 'raw').successful


def test_corrupt_and_unsupported_compressed_frames_are_counted_and_skipped(ros):
    client, publisher, outputs, process = ros
    frame = rh.flower_frame(height=40, width=40, n_flowers=2, radius=5)
    fmt, jpeg = encode_compressed(frame, 'jpeg')
    stamp = int(time.time() * 1e9)

    def diag():
        return outputs.last_diagnostics()
    assert client.spin_until(lambda: 'bad_corrupt_compressed' in diag(), 15.0)
    before = dict(diag())
    publisher.publish(_compressed(jpeg[:len(jpeg) // 2], fmt, stamp))        # truncated
    publisher.publish(_compressed(np.arange(300, dtype=np.uint8).tobytes(), 'png', stamp + 1))
    publisher.publish(_compressed(jpeg, '16UC1; compressedDepth png', stamp + 2))
    assert client.spin_until(
        lambda: int(diag().get('frames_bad', 0)) >= int(before['frames_bad']) + 3, 15.0)
    after = diag()
    assert int(after['bad_corrupt_compressed']) == int(before['bad_corrupt_compressed']) + 2
    assert int(after['bad_unknown_format']) == int(before['bad_unknown_format']) + 1
    assert process.poll() is None
    publisher.publish(_compressed(jpeg, fmt, stamp + 3))
    assert _wait_mask(client, outputs, stamp + 3).width == 40
