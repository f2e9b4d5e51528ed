"""``launch_testing`` test of ``segmenter.launch.py``: run with ``launch_test THIS_FILE``.

test/test_ros2_launch.py runs it from a colcon install (``source install/setup.bash``), so
the launch file, the executables and the parameters are the installed ones. Active tests: the
segmenter warms up, and a count and a mono8 mask with the player's header arrive. After the
shutdown (launch_testing stops every process with SIGINT): every exit status is 0, and no
process printed a traceback. The waits are limits scaled by ``FLOWER_SEG_TEST_TIME_FACTOR``
(``test/time_limits.py``, which the environment of ``launch_test`` passes on).
"""

import os
import sys
import time
import unittest

from ament_index_python.packages import get_package_share_directory
import launch
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
import launch_testing
import launch_testing.actions
import launch_testing.asserts
import pytest
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import UInt32

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from time_limits import limit  # noqa: E402, I100


@pytest.mark.launch_test
def generate_test_description():
    launch_file = os.path.join(get_package_share_directory('flower_seg_ros'), 'launch',
                               'segmenter.launch.py')
    return launch.LaunchDescription([
        IncludeLaunchDescription(PythonLaunchDescriptionSource(launch_file),
                                 launch_arguments={'rate': '1.0'}.items()),
        launch_testing.actions.ReadyToTest(),
    ])


class TestSegmenterLaunch(unittest.TestCase):

    @classmethod
    def setUpClass(cls):
        rclpy.init()
        cls.node = rclpy.create_node('segmenter_launch_test')

    @classmethod
    def tearDownClass(cls):
        cls.node.destroy_node()
        rclpy.shutdown()

    def test_count_and_mask_arrive(self, proc_output):
        counts, masks = [], []
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        subs = [self.node.create_subscription(UInt32, 'bloom_count', counts.append, reliable),
                self.node.create_subscription(Image, 'mask', masks.append, reliable)]
        try:
            deadline = time.monotonic() + limit(180.0)
            while not (counts and masks) and time.monotonic() < deadline:
                rclpy.spin_once(self.node, timeout_sec=0.1)
        finally:
            for sub in subs:
                self.node.destroy_subscription(sub)
        self.assertTrue(counts and masks, f'no bloom_count and mask within {limit(180.0):g} s')
        mask = masks[0]
        # The size of one of the bundled frames the player plays (vehicle frames, a photo).
        from flower_seg_ros.image_player import list_images, read_rgb, samples_dir
        sizes = {read_rgb(path).shape[1::-1] for path in list_images(samples_dir())}
        self.assertEqual(mask.encoding, 'mono8')
        self.assertIn((mask.width, mask.height), sizes)
        self.assertEqual(mask.header.frame_id, 'camera')   # the player's, copied
        self.assertTrue(set(mask.data) <= {0, 255})
        proc_output.assertWaitFor('pipeline warmed up', timeout=limit(10))


@launch_testing.post_shutdown_test()
class TestSegmenterLaunchShutdown(unittest.TestCase):

    def test_exit_codes(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)

    def test_no_traceback(self, proc_output):
        for output in proc_output:
            text = output.text.decode(errors='replace')
            self.assertNotIn('Traceback', text)
            self.assertNotIn('KeyboardInterrupt', text)
