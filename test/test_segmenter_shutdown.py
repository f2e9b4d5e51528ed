"""Clean shutdown of the segmenter process on SIGTERM / SIGINT (ROS_DOMAIN_ID 62).

Each case starts ``python -m flower_seg_ros.segmenter_node`` (what the console script runs),
waits until it answers on its parameter service, optionally keeps its worker busy, sends the
signal and checks: exit within 2 s, exit status 0, no traceback on stdout or stderr.
"""

import signal
import time

import pytest
import ros_harness as rh
from time_limits import limit

DOMAIN_ID = 62

pytestmark = pytest.mark.timing


@pytest.fixture(scope='module')
def client():
    client = rh.Client(DOMAIN_ID)
    yield client
    client.close()


def _start_and_wait(client):
    process = rh.start_segmenter(DOMAIN_ID, ['-p', 'scale:=1.0'])
    try:
        assert 'tau0' in client.list_parameters('/segmenter', timeout=60.0)
    except AssertionError:
        _, _, out, err = rh.stop_process(process, signal.SIGKILL)
        raise AssertionError(f'segmenter did not come up:\n{out}\n{err}')
    return process


def _check_clean(elapsed, code, out, err):
    assert 'Traceback' not in out + err, out + err
    assert code == 0, (code, out, err)
    assert elapsed < limit(2.0), f'took {elapsed:.2f} s to exit'


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_idle_node_exits_cleanly(client, sig):
    process = _start_and_wait(client)
    _check_clean(*rh.stop_process(process, sig))


def test_busy_node_exits_cleanly_on_sigterm(client):
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image
    process = _start_and_wait(client)
    publisher = client.node.create_publisher(Image, 'image', qos_profile_sensor_data)
    try:
        assert client.spin_until(lambda: publisher.get_subscription_count() > 0, 10.0)
        msg = rh.image_msg(rh.flower_frame(), time.time_ns())
        # Keep frames coming at 30 Hz so the worker is in the middle of the pipeline.
        for _ in range(15):
            publisher.publish(msg)
            client.spin_for(1.0 / 30.0)
        result = rh.stop_process(process, signal.SIGTERM)
        _check_clean(*result)
        assert 'ready' in result[3]   # it did start (log on stderr)
    finally:
        client.node.destroy_publisher(publisher)


def test_invalid_startup_parameter_is_one_clear_line(client):
    process = rh.start_segmenter(DOMAIN_ID, ['-p', 'tau0:=1.5'])
    out, err = process.communicate(timeout=limit(60))
    assert process.returncode == 1
    assert 'Traceback' not in out + err
    assert 'tau0' in err
