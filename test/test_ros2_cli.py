"""The segmenter driven with the real ``ros2`` CLI from a colcon install (ROS_DOMAIN_ID 70).

As a user does: ``source install/setup.bash``, then ``ros2 run flower_seg_ros segmenter`` in a
namespace (``-r __ns:=/cam0``) with a remapped output and a parameters file, and
``ros2 run flower_seg_ros image_player`` in the same namespace; ``ros2 topic list``,
``ros2 topic echo --once``, ``ros2 topic hz``, ``ros2 param get/set/describe``. Then Ctrl-C
(SIGINT to the process group, twice) and SIGTERM: exit status 0, no traceback, within 2 s.
Everything stays on loopback (``ros_harness.ros_env``); the ``ros2`` daemon of this domain is
started for the module and stopped after it.
"""

import re
import time

import pytest
import ros_harness as rh
from time_limits import limit

pytestmark = pytest.mark.timing

DOMAIN_ID = 70
NODE = '/cam0/segmenter'
PARAMS = """/**:
  ros__parameters:
    tau0: 0.35
    mc_sets: 5
    scale: 0.5
"""


def _segmenter_command(*ros_args):
    return 'ros2 run flower_seg_ros segmenter --ros-args ' + ' '.join(ros_args)


def _check_clean_exit(elapsed, code, output):
    assert 'Traceback' not in output and 'KeyboardInterrupt' not in output, output
    assert code == 0, (code, output)
    assert elapsed < limit(2.0), f'took {elapsed:.2f} s to exit\n{output}'


@pytest.fixture(scope='module')
def cam0(ros2_install, ros2_daemon, tmp_path_factory):
    """Start the segmenter and the image player under /cam0, both with ``ros2 run``."""
    logs = tmp_path_factory.mktemp('cam0')
    params = logs / 'cam0.yaml'
    params.write_text(PARAMS)
    segmenter = rh.UserProcess(
        ros2_install, DOMAIN_ID, _segmenter_command(
            '-r', '__ns:=/cam0', '-r', 'mask:=flower_mask', '--params-file', str(params)),
        logs / 'segmenter.log')
    player = rh.UserProcess(
        ros2_install, DOMAIN_ID, 'ros2 run flower_seg_ros image_player --ros-args '
        '-r __ns:=/cam0 -p rate:=2.0 -p resize_width:=640 -p frame_id:=cam0_optical '
        '-p wait_for_subscribers:=true', logs / 'player.log')
    try:
        assert segmenter.wait_for_output(r'ready: subscribed to /cam0/image', 90.0), \
            segmenter.output()
        yield segmenter, player
    finally:
        player.kill()
        segmenter.kill()


def test_topic_list_shows_the_namespaced_and_remapped_topics(ros2_install, cam0):
    segmenter, _ = cam0
    # Diagnostics go to the absolute /diagnostics, where an aggregator listens.
    expected = {'/cam0/image', '/cam0/flower_mask', '/cam0/bloom_count', '/cam0/flowers',
                '/diagnostics', '/cam0/overlay', '/cam0/uncertainty'}
    deadline = time.monotonic() + limit(30.0)
    while True:
        result = rh.run_ros2(ros2_install, DOMAIN_ID, ['topic', 'list', '--no-daemon'])
        topics = set(result.stdout.split())
        if expected <= topics or time.monotonic() > deadline:
            break
    assert expected <= topics, (result.stdout, result.stderr, segmenter.output())
    assert '/mask' not in topics and '/cam0/mask' not in topics
    assert '/cam0/diagnostics' not in topics


def test_diagnostics_reach_the_absolute_topic_named_by_the_node(ros2_install, cam0):
    result = rh.run_ros2(ros2_install, DOMAIN_ID,
                         ['topic', 'echo', '--once', '/diagnostics',
                          'diagnostic_msgs/msg/DiagnosticArray'], timeout=60.0)
    assert result.returncode == 0, result.stdout + result.stderr
    assert '/cam0/segmenter: flower segmentation' in result.stdout, result.stdout
    assert 'hardware_id: none' in result.stdout, result.stdout


def test_param_get_reads_the_params_file(ros2_install, cam0):
    result = rh.run_ros2(ros2_install, DOMAIN_ID, ['param', 'get', NODE, 'mc_sets'])
    assert result.stdout.strip() == 'Integer value is: 5', result.stdout + result.stderr
    result = rh.run_ros2(ros2_install, DOMAIN_ID, ['param', 'get', NODE, 'refinement'])
    assert result.stdout.strip() == 'String value is: rgr+densecrf', result.stdout


def test_param_describe_shows_description_and_range(ros2_install, cam0):
    result = rh.run_ros2(ros2_install, DOMAIN_ID, ['param', 'describe', NODE, 'tau0'])
    assert result.returncode == 0, result.stderr
    assert 'Type: double' in result.stdout
    assert 'RGR seed threshold tau0' in result.stdout
    assert 'Min value: 0.0' in result.stdout and 'Max value: 1.0' in result.stdout
    result = rh.run_ros2(ros2_install, DOMAIN_ID, ['param', 'describe', NODE, 'model_path'])
    assert 'Read only: true' in result.stdout.replace('True', 'true'), result.stdout


def test_param_set_out_of_range_is_refused_with_the_range(ros2_install, cam0):
    result = rh.run_ros2(ros2_install, DOMAIN_ID, ['param', 'set', NODE, 'tau0', '1.5'])
    # ros2 param set reports the refusal on stderr (and still exits 0).
    assert 'Setting parameter failed' in result.stderr, result.stdout + result.stderr
    assert 'Min: 0.0, Max: 1.0, value: 1.5' in result.stderr, result.stderr
    result = rh.run_ros2(ros2_install, DOMAIN_ID, ['param', 'get', NODE, 'tau0'])
    assert result.stdout.strip() == 'Double value is: 0.35', result.stdout


def test_echo_once_gets_a_count_and_a_mono8_mask_with_the_camera_header(ros2_install, cam0):
    result = rh.run_ros2(ros2_install, DOMAIN_ID,
                         ['topic', 'echo', '--once', '--no-arr', '/cam0/flower_mask',
                          'sensor_msgs/msg/Image'],
                         timeout=120.0)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'encoding: mono8' in result.stdout
    assert 'frame_id: cam0_optical' in result.stdout
    assert 'width: 640' in result.stdout
    result = rh.run_ros2(ros2_install, DOMAIN_ID, ['topic', 'echo', '--once', '/cam0/bloom_count',
                                                   'std_msgs/msg/UInt32'], timeout=60.0)
    assert re.search(r'^data: \d+$', result.stdout, re.MULTILINE), result.stdout + result.stderr


def test_param_set_in_range_takes_effect(ros2_install, cam0):
    result = rh.run_ros2(ros2_install, DOMAIN_ID, ['param', 'set', NODE, 'tau0', '0.4'])
    assert result.stdout.strip() == 'Set parameter successful', result.stdout + result.stderr
    result = rh.run_ros2(ros2_install, DOMAIN_ID, ['param', 'get', NODE, 'tau0'])
    assert result.stdout.strip() == 'Double value is: 0.4', result.stdout


def test_topic_hz_of_the_masks_is_at_most_the_camera_rate(ros2_install, cam0, tmp_path):
    hz = rh.UserProcess(ros2_install, DOMAIN_ID, 'ros2 topic hz --window 4 /cam0/flower_mask',
                        tmp_path / 'hz.log')
    try:
        found = hz.wait_for_output(r'average rate: ([0-9.]+)', 90.0)
    finally:
        _, _, output = hz.stop()
    assert found, output
    rate = float(found.group(1))
    print(f'ros2 topic hz /cam0/flower_mask: {rate:.2f} Hz (camera 2 Hz, 640 wide)')
    assert 0.0 < rate <= 2.0 * 1.25, output


def test_ctrl_c_twice_while_busy_exits_cleanly(cam0):
    """The last test of the module: Ctrl-C while frames keep coming (the worker is busy)."""
    segmenter, player = cam0
    assert segmenter.wait_for_output(r'pipeline warmed up', 60.0), segmenter.output()
    player_result = player.stop('interrupt')
    # The segmenter's mailbox may still hold the last frame: Ctrl-C it in the middle of that.
    segmenter_result = segmenter.stop('interrupt')
    _check_clean_exit(*segmenter_result)
    _check_clean_exit(*player_result)


@pytest.mark.parametrize('how', ['interrupt', 'sigterm_child'])
def test_idle_segmenter_under_ros2_run_exits_cleanly(ros2_install, tmp_path, how):
    segmenter = rh.UserProcess(ros2_install, DOMAIN_ID, _segmenter_command('-r', '__ns:=/idle'),
                               tmp_path / 'segmenter.log')
    try:
        assert segmenter.wait_for_output(r'ready: subscribed to /idle/image', 90.0), \
            segmenter.output()
        _check_clean_exit(*segmenter.stop(how))
    finally:
        segmenter.kill()


def test_wrong_typed_parameter_through_ros2_run_fails_with_one_line(ros2_install, tmp_path):
    segmenter = rh.UserProcess(ros2_install, DOMAIN_ID, _segmenter_command('-p', 'tau0:=high'),
                               tmp_path / 'segmenter.log')
    try:
        code = segmenter.process.wait(timeout=limit(60.0))
    finally:
        segmenter.kill()
    output = segmenter.output()
    assert code == 1, output
    errors = [line for line in output.splitlines() if line.startswith('[segmenter] error:')]
    assert len(errors) == 1 and 'tau0' in errors[0] and 'DOUBLE' in errors[0], output
    assert 'Traceback' not in output
