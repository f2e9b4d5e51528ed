"""``ros2 launch flower_seg_ros bloom_map.launch.py`` from a colcon install (ROS_DOMAIN_ID 77).

As a user does: ``source install/setup.bash``, then one launch of segmenter + bloom mapper in
the namespace ``/cam0`` with the camera's image topic remapped, ``use_sim_time:=false`` and
the mapper's files and ``row_offset`` given. The real ``ros2`` CLI sees both nodes in
``/cam0``, the mapper subscribed to ``/cam0/detections`` (the segmenter's output) and
``/cam0/camera_info``, and the parameters in force (``ros2 param get``). Then Ctrl-C (SIGINT
to the process group, twice): both nodes finish cleanly, ``ros2 launch`` exits 0, no
traceback, and the mapper wrote its output and state files at shutdown.
"""

import re
import shlex
import time

from flower_seg_ros.core.defaults import BLOOM_MAP_CRF_BILATERAL_SRGB, BLOOM_MAP_SPLIT_DEPTH
import pytest
import ros_harness as rh
from time_limits import limit

DOMAIN_ID = 77
MAPPER = '/cam0/bloom_mapper'

pytestmark = pytest.mark.timing


def _wait_ros2(install, args, predicate, timeout=30.0):
    """Run ``ros2 ARGS`` until ``predicate(stdout)`` holds or ``timeout``; return the result."""
    deadline = time.monotonic() + limit(timeout)
    while True:
        result = rh.run_ros2(install, DOMAIN_ID, args)
        if predicate(result.stdout) or time.monotonic() > deadline:
            return result
        time.sleep(0.5)


def test_launch_runs_both_nodes_in_the_namespace_and_stops_cleanly(ros2_install, ros2_daemon,
                                                                   tmp_path):
    share = ros2_install / 'flower_seg_ros' / 'share' / 'flower_seg_ros'
    assert (share / 'launch' / 'bloom_map.launch.py').is_file()   # setup.py installs it
    output, state = tmp_path / 'counts.csv', tmp_path / 'state.json'
    launch = rh.UserProcess(
        ros2_install, DOMAIN_ID,
        'ros2 launch flower_seg_ros bloom_map.launch.py namespace:=cam0 use_sim_time:=false '
        'image:=color/image_raw camera_info:=color/camera_info depth:=depth/image_raw '
        'row_offset:=2.0 '
        f'output_file:={shlex.quote(str(output))} state_file:={shlex.quote(str(state))}',
        tmp_path / 'launch.log')
    try:
        assert launch.wait_for_output(r'ready: subscribed to /cam0/color/image_raw', 120.0), \
            launch.output()
        assert launch.wait_for_output(r'\[bloom_mapper.*ready: 0 trees, canopy on a plane 2.0 m',
                                      30.0), launch.output()
        result = _wait_ros2(ros2_install, ['node', 'list', '--no-daemon'],
                            lambda out: {'/cam0/segmenter', MAPPER} <= set(out.split()))
        assert {'/cam0/segmenter', MAPPER} <= set(result.stdout.split()), \
            result.stdout + result.stderr
        result = _wait_ros2(ros2_install, ['node', 'info', MAPPER, '--no-daemon'],
                            lambda out: '/cam0/detections:' in out
                            and '/cam0/color/camera_info:' in out
                            and '/cam0/depth/image_raw:' in out)
        subscribers = result.stdout.split('Subscribers:')[1].split('Publishers:')[0]
        assert '/cam0/detections: vision_msgs/msg/Detection2DArray' in subscribers, result.stdout
        assert '/cam0/color/camera_info: sensor_msgs/msg/CameraInfo' in subscribers, \
            result.stdout
        assert '/cam0/depth/image_raw: sensor_msgs/msg/Image' in subscribers, result.stdout
        result = _wait_ros2(ros2_install, ['node', 'info', '/cam0/segmenter', '--no-daemon'],
                            lambda out: '/cam0/detections:' in out)
        publishers = result.stdout.split('Publishers:')[1].split('Service Servers:')[0]
        assert '/cam0/detections: vision_msgs/msg/Detection2DArray' in publishers, result.stdout
        for node, name, expected in ((MAPPER, 'use_sim_time', 'Boolean value is: False'),
                                     ('/cam0/segmenter', 'use_sim_time',
                                      'Boolean value is: False'),
                                     (MAPPER, 'row_offset', 'Double value is: 2.0'),
                                     (MAPPER, 'output_file', f'String value is: {output}'),
                                     # a map counts each flower of a cluster (the yaml: not)
                                     ('/cam0/segmenter', 'split_touching',
                                      'Boolean value is: True'),
                                     ('/cam0/segmenter', 'split_depth',
                                      f'Double value is: {BLOOM_MAP_SPLIT_DEPTH}'),
                                     # and chooses its scale from the frames
                                     ('/cam0/segmenter', 'auto_scale',
                                      'Boolean value is: True'),
                                     # with a map's CRF colour width
                                     ('/cam0/segmenter', 'crf_bilateral_srgb',
                                      f'Double value is: {BLOOM_MAP_CRF_BILATERAL_SRGB}')):
            result = rh.run_ros2(ros2_install, DOMAIN_ID, ['param', 'get', node, name])
            assert result.stdout.strip() == expected, (node, name, result.stdout, result.stderr)
        elapsed, code, log = launch.stop('interrupt')
    finally:
        launch.kill()
    assert 'Traceback' not in log and 'KeyboardInterrupt' not in log, log
    assert 'process has died' not in log, log
    assert len(re.findall(r'process has finished cleanly', log)) == 2, log
    assert code == 0, (code, log)
    assert elapsed < limit(5.0), f'ros2 launch took {elapsed:.2f} s to exit\n{log}'
    # The mapper saved at shutdown (no trees: the header only) and its state.
    assert output.read_text().splitlines() == ['tree_id,row_id,x,y']
    assert (tmp_path / 'counts.geojson').is_file() and state.is_file()
