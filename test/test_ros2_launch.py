"""``ros2 launch flower_seg_ros segmenter.launch.py`` from a colcon install (ROS_DOMAIN_ID 71, 72).

The real launch: player and segmenter on the bundled frames (2704x1520 and 858x1151 in one stream);
a count arrives (``ros2 topic echo --once``), the params file given on the command line is the one
in force (``ros2 param get``); then Ctrl-C (SIGINT to the process group, twice: the terminal's and
launch's own) while the segmenter is busy: every process finishes cleanly, ``ros2 launch`` exits 0
within 2 s, no traceback. (SIGTERM to ``ros2 launch`` itself cancels it and leaves its processes
running, launch's documented behaviour; the nodes' own SIGTERM is tested in test_ros2_cli.py and
test_segmenter_shutdown.py.) Bad start-up input ends the launch with status 1 and the error line,
without hanging. Last, the ``launch_testing`` test ``test/launch_tests/segmenter_launch.py`` runs
under ``launch_test`` (domain 72).
"""

import re
import shlex
import subprocess

import pytest
import ros_harness as rh
from time_limits import limit

DOMAIN_ID = 71
LAUNCH_TESTING_DOMAIN_ID = 72
LAUNCH = 'ros2 launch flower_seg_ros segmenter.launch.py'

pytestmark = pytest.mark.timing


def _check_clean_launch_exit(elapsed, code, output):
    assert 'Traceback' not in output and 'KeyboardInterrupt' not in output, output
    assert 'process has died' not in output, output
    assert len(re.findall(r'process has finished cleanly', output)) == 2, output
    assert code == 0, (code, output)
    assert elapsed < limit(2.0), f'ros2 launch took {elapsed:.2f} s to exit\n{output}'


def test_launch_counts_and_stops_cleanly_on_ctrl_c_while_busy(ros2_install, ros2_daemon, tmp_path):
    params = tmp_path / 'segmenter.yaml'
    params.write_text('/**:\n  ros__parameters:\n    tau0: 0.45\n')
    launch = rh.UserProcess(ros2_install, DOMAIN_ID,
                            f'{LAUNCH} rate:=1.0 params_file:={shlex.quote(str(params))}',
                            tmp_path / 'launch.log')
    try:
        assert launch.wait_for_output(r'ready: subscribed to /image', 120.0), launch.output()
        result = rh.run_ros2(ros2_install, DOMAIN_ID, ['topic', 'echo', '--once', '/bloom_count',
                                                       'std_msgs/msg/UInt32'], timeout=180.0)
        assert re.search(r'^data: \d+$', result.stdout, re.MULTILINE), \
            result.stdout + result.stderr + launch.output()
        result = rh.run_ros2(ros2_install, DOMAIN_ID, ['param', 'get', '/segmenter', 'tau0'])
        assert result.stdout.strip() == 'Double value is: 0.45', result.stdout + result.stderr
        # Frames keep coming at 1 Hz and each takes the segmenter about that long: it is busy.
        _check_clean_launch_exit(*launch.stop('interrupt'))
    finally:
        launch.kill()


def test_launch_with_a_missing_params_file_fails_at_once(ros2_install, tmp_path):
    missing = tmp_path / 'missing.yaml'
    launch = rh.UserProcess(ros2_install, DOMAIN_ID, f'{LAUNCH} params_file:={missing}',
                            tmp_path / 'launch.log')
    try:
        code = launch.process.wait(timeout=limit(60.0))
    finally:
        launch.kill()
    output = launch.output()
    assert code == 1, output
    assert f'params_file {missing}: not a readable file' in output
    assert 'process started' not in output   # nothing was started with the defaults


def test_launch_with_a_wrong_typed_parameter_fails_without_hanging(ros2_install, tmp_path):
    params = tmp_path / 'segmenter.yaml'
    params.write_text('/**:\n  ros__parameters:\n    mc_sets: many\n')
    launch = rh.UserProcess(ros2_install, DOMAIN_ID, f'{LAUNCH} params_file:={params}',
                            tmp_path / 'launch.log')
    try:
        code = launch.process.wait(timeout=limit(90.0))   # the player alone would wait forever
    finally:
        launch.kill()
    output = launch.output()
    assert code == 1, output
    errors = [line for line in output.splitlines() if '[segmenter] error:' in line]
    assert len(errors) == 1 and "'mc_sets'" in errors[0], output
    assert 'segmenter exited with status 1' in output
    assert 'Traceback' not in output
    assert 'process has finished cleanly' in output   # the player, stopped by the launch


def test_launch_testing_test_of_the_launch_file(ros2_install):
    rh.require_ros2()
    test_file = rh.ROOT / 'test' / 'launch_tests' / 'segmenter_launch.py'
    command = rh.sourced(ros2_install, f'launch_test {shlex.quote(str(test_file))}')
    result = subprocess.run(['bash', '-c', command], env=rh.ros_env(LAUNCH_TESTING_DOMAIN_ID),
                            cwd=str(ros2_install), capture_output=True, text=True,
                            timeout=limit(400))
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    # Both the active tests and the post-shutdown checks ran.
    assert re.search(r'Ran [1-9]\d* tests?', output), output
    assert 'test_count_and_mask_arrive' in output and 'test_exit_codes' in output, output
