"""The image player over loopback DDS (ROS_DOMAIN_ID 64): files in, rgb8 images out."""

import subprocess
import sys

import numpy as np
import pytest
import ros_harness as rh
from time_limits import limit

DOMAIN_ID = 64


@pytest.fixture(scope='module')
def client():
    client = rh.Client(DOMAIN_ID)
    yield client
    client.close()


@pytest.mark.timing
def test_player_publishes_folder_in_order_each_at_its_size_then_exits(client, tmp_path):
    import cv2
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image
    # Two sizes in one folder, landscape then portrait, as the bundled samples are.
    frames = [rh.flower_frame(height=60, width=80, n_flowers=2, radius=5, seed=1),
              rh.flower_frame(height=90, width=48, n_flowers=2, radius=5, seed=2)]
    for index, frame in enumerate(frames):
        cv2.imwrite(str(tmp_path / f'frame_{index}.png'), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    (tmp_path / 'notes.txt').write_text('not an image')
    cv2.imwrite(str(tmp_path / 'frame_0_mask.png'), np.zeros((60, 80), np.uint8))
    received = []
    client.node.create_subscription(Image, 'image', received.append, qos_profile_sensor_data)
    process = subprocess.Popen(
        [sys.executable, '-m', 'flower_seg_ros.image_player', '--ros-args',
         '-p', f'path:={tmp_path}', '-p', 'rate:=5', '-p', 'frame_id:=cam9',
         '-p', 'loop:=false', '-p', 'wait_for_subscribers:=true'],
        env=rh.ros_env(DOMAIN_ID), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert client.spin_until(lambda: len(received) >= 2 or process.poll() is not None,
                                 30.0)
        out, err = process.communicate(timeout=limit(10))
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, err
    assert 'Traceback' not in err
    assert len(received) == 2
    for msg, frame in zip(received, frames):
        height, width = frame.shape[:2]
        assert (msg.encoding, msg.height, msg.width, msg.step) == (
            'rgb8', height, width, width * 3)
        assert msg.header.frame_id == 'cam9'
        np.testing.assert_array_equal(
            np.frombuffer(msg.data, np.uint8).reshape(height, width, 3), frame)
    assert rh.stamp_ns(received[1].header) > rh.stamp_ns(received[0].header)


def test_bundled_samples_are_listed_without_their_masks():
    from flower_seg_ros.image_player import list_images, samples_dir
    files = list_images(samples_dir())
    # Three synthetic vehicle frames, then the real photograph (name order: what the demo
    # and the launch play; scripts/demo.sh's default of 4 frames is one pass).
    assert [f.name for f in files] == [
        'appleb_sample_0.jpg', 'appleb_sample_1.jpg', 'appleb_sample_2.jpg',
        'fruitcount_Tree_9_East_a.jpg']
    assert len(list_images(samples_dir(), exclude='')) == len(files) + 3   # the 3 masks


def test_the_bundled_real_photograph_is_small_and_credited():
    from flower_seg_ros.image_player import read_rgb, samples_dir
    photo = samples_dir() / 'fruitcount_Tree_9_East_a.jpg'
    assert photo.stat().st_size < 300_000
    assert read_rgb(photo).shape == (1151, 858, 3)
    assert read_rgb(photo, resize_width=640).shape == (859, 640, 3)   # as test_ros2_cli plays it
    credits = (samples_dir() / 'CREDITS.md').read_text()
    for needed in (photo.name, 'github.com/aborger/FruitCount', 'MIT License',
                   'Copyright (c) 2020 Aaron Borger', 'Permission is hereby granted'):
        assert needed in credits, needed


@pytest.mark.timing
def test_player_refuses_a_missing_folder(tmp_path):
    result = subprocess.run(
        [sys.executable, '-m', 'flower_seg_ros.image_player', '--ros-args',
         '-p', f'path:={tmp_path / "missing"}'],
        env=rh.ros_env(DOMAIN_ID), capture_output=True, text=True, timeout=limit(30))
    assert result.returncode == 1
    assert 'path' in result.stderr and 'Traceback' not in result.stderr


@pytest.mark.timing
def test_player_stopped_while_starting_exits_cleanly(tmp_path):
    # What launch does when the segmenter fails at once: the SIGINT shuts the ROS context down
    # (rclpy's handler) while the player is still creating its node, which then fails on the
    # dead context. That is a stop, not an error: status 0 and no traceback.
    script = (
        'import sys, rclpy\n'
        'from flower_seg_ros import image_player\n'
        'class StoppedWhileStarting(image_player.ImagePlayer):\n'
        '    def __init__(self):\n'
        '        rclpy.try_shutdown()\n'
        '        super().__init__()\n'
        'image_player.ImagePlayer = StoppedWhileStarting\n'
        f'sys.exit(image_player.main(["--ros-args", "-p", "path:={tmp_path}"]))\n')
    result = subprocess.run([sys.executable, '-c', script], env=rh.ros_env(DOMAIN_ID),
                            capture_output=True, text=True, timeout=limit(60))
    assert result.returncode == 0, result.stderr
    assert 'Traceback' not in result.stderr and 'error' not in result.stderr, result.stderr


@pytest.mark.timing
def test_a_late_ctrl_c_during_clean_up_exits_cleanly():
    # The first Ctrl-C may reach Python only once the node is already cleaning up: the
    # console scripts end with status 0 and no traceback then too.
    script = (
        'import sys, types\n'
        'from flower_seg_ros import node_process\n'
        'def main(interrupts):\n'
        '    raise KeyboardInterrupt\n'
        'sys.modules["late_interrupt"] = types.SimpleNamespace(main=main)\n'
        'sys.exit(node_process._run("late_interrupt"))\n')
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            timeout=limit(60))
    assert result.returncode == 0 and 'Traceback' not in result.stderr, result.stderr
