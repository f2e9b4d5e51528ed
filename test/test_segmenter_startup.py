"""Start-up of the segmenter process (ROS_DOMAIN_ID 73).

* Topics, parameters and services exist while the pipeline still warms up (here with an empty
  numba cache, as on a fresh install: RGR compiles for seconds); the diagnostics say
  ``warming up``; a frame sent then is kept and processed once the warm-up ends.
* Bad start-up input (a missing or unreadable model file, a missing or malformed parameters
  file, a wrong-typed parameter): exit status 1, one ``[segmenter] error:`` line naming it, no
  traceback, no hang.
"""

import subprocess
import sys
import time

import pytest
import ros_harness as rh
from time_limits import limit

DOMAIN_ID = 73
NODE = '/segmenter'

pytestmark = pytest.mark.timing


def test_topics_and_parameters_exist_while_warming_up_and_the_first_frame_is_kept(tmp_path):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    # Reliable input, so the frame is not lost in DDS: what is checked is the node itself.
    process = rh.start_segmenter(DOMAIN_ID, [
        '-p', 'scale:=1.0', '-p', 'qos_overrides./image.subscription.reliability:=reliable'],
        env_extra={'NUMBA_CACHE_DIR': str(tmp_path / 'numba-cache')})
    client = rh.Client(DOMAIN_ID)
    try:
        publisher = client.node.create_publisher(
            Image, 'image', QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
        outputs = rh.Outputs(client)
        # The frame goes out the moment the node subscribes: early in the warm-up.
        assert client.spin_until(lambda: publisher.get_subscription_count() > 0, 120.0)
        stamp = time.time_ns()
        publisher.publish(rh.image_msg(rh.flower_frame(), stamp))
        assert 'tau0' in client.list_parameters(NODE, timeout=30.0)
        assert client.spin_until(
            lambda: all(sub.get_publisher_count() > 0 for sub in outputs.subs), 30.0), \
            'output publishers missing'
        assert client.spin_until(
            lambda: outputs.last_diagnostics().get('state') == 'warming up', 30.0), \
            f'no "warming up" diagnostics; last: {outputs.last_diagnostics()}'
        assert client.spin_until(
            lambda: any(rh.stamp_ns(m.header) == stamp for m in outputs.masks), 300.0), \
            'the frame sent during the warm-up got no mask'
        # The frame arrived while the node was still warming up: kept, not dropped.
        assert any(d.get('state') == 'warming up' and d.get('frames_received') == '1'
                   for d in outputs.diagnostics), outputs.diagnostics
        assert client.spin_until(
            lambda: outputs.last_diagnostics().get('frames_processed') == '1', 10.0)
        last = outputs.last_diagnostics()
        assert last['state'] == 'running' and last['frames_dropped'] == '0', last
        print(f'warm-up with an empty numba cache: {float(last["warm_up_s"]):.1f} s')
    finally:
        client.close()
        elapsed, code, out, err = rh.stop_process(process)
    assert code == 0 and 'Traceback' not in out + err, out + err


def _bad_inputs(tmp_path):
    not_a_model = tmp_path / 'not_a_model.pt'
    not_a_model.write_bytes(b'these are not network weights\n')
    malformed = tmp_path / 'malformed.yaml'
    malformed.write_text('/**:\n  ros__parameters:\n    tau0: [0.3\n')
    wrong_type = tmp_path / 'wrong_type.yaml'
    wrong_type.write_text('/**:\n  ros__parameters:\n    tau0: high\n')
    missing = tmp_path / 'missing'
    return {
        'missing model': (['-p', f'model_path:={missing}.pt'],
                          [f'{missing}.pt', 'file not found']),
        'unreadable model': (['-p', f'model_path:={not_a_model}'],
                             [str(not_a_model), 'cannot be read']),
        'missing params file': (['--params-file', f'{missing}.yaml'],
                                [f'{missing}.yaml', 'params file']),
        'malformed params file': (['--params-file', str(malformed)],
                                  [str(malformed), 'params file']),
        'wrong-typed parameter': (['-p', 'mc_sets:=2.5'], ["'mc_sets'", 'INTEGER']),
        'wrong type in params file': (['--params-file', str(wrong_type)],
                                      ["'tau0'", 'DOUBLE']),
    }


@pytest.mark.parametrize('case', ['missing model', 'unreadable model', 'missing params file',
                                  'malformed params file', 'wrong-typed parameter',
                                  'wrong type in params file'])
def test_bad_startup_input_is_one_error_line_and_status_1(tmp_path, case):
    ros_args, names = _bad_inputs(tmp_path)[case]
    # Without config/segmenter.yaml first: rcl keeps a typed value from an earlier params
    # file over a later wrong-typed one (-p tau0:=high after it is silently ignored).
    process = subprocess.Popen(
        [sys.executable, '-m', 'flower_seg_ros.segmenter_node', '--ros-args', *ros_args],
        env=rh.ros_env(DOMAIN_ID), cwd=str(rh.ROOT), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = process.communicate(timeout=limit(120))
    except Exception:
        rh.stop_process(process, timeout=1.0)
        raise
    assert process.returncode == 1, (out, err)
    assert 'Traceback' not in out + err, err
    errors = [line for line in err.splitlines() if line.startswith('[segmenter] error:')]
    assert len(errors) == 1, err
    for name in names:
        assert name in errors[0], errors[0]
