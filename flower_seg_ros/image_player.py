"""The ``image_player`` node: publishes image files as ``sensor_msgs/Image`` (rgb8).

Parameters:
    path: a folder of images or one image file; empty = the sample frames bundled with the
        package (``flower_seg_ros/data/samples``: three synthetic 2704×1520 vehicle frames
        and a real 858×1151 photograph, ``CREDITS.md`` there).
    rate: frames per second (> 0).
    loop: start over after the last file.
    frame_id: ``header.frame_id`` of the published images.
    max_frames: stop (and exit) after this many frames; 0 = no limit.
    wait_for_subscribers: do not start publishing before the ``image`` topic has a
        subscriber (so the first frames are not lost while a segmenter loads its network).
    exclude: glob of file names in the folder to skip (default ``*_mask.*``, the
        ground-truth masks stored beside the bundled frames).
    resize_width: if > 0, resize each image to this width (keeping the aspect ratio).

Images are decoded once at start-up and published with ``header.stamp`` = the time of
publication, in name order. They need not share a size: each message carries its own image's
``height``, ``width`` and ``step``. The topic (relative ``image``) uses sensor-data QoS (best
effort, depth 1), overridable through the ``qos_overrides.<topic>.publisher.*`` parameters,
where ``<topic>`` is the fully qualified topic name after namespace and remapping:
``qos_overrides./image.publisher.reliability`` in the root namespace,
``qos_overrides./cam0/image.publisher.reliability`` under ``-r __ns:=/cam0``.
"""

import array
import copy
import fnmatch
import pathlib
import sys

from flower_seg_ros.node_process import run_node
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor
import rclpy
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import Image


def samples_dir():
    """Return the folder of the sample frames bundled with the package."""
    return pathlib.Path(__file__).resolve().parent / 'data' / 'samples'


def list_images(path, exclude='*_mask.*'):
    """Return the image files at ``path`` (a folder, sorted by name, or a single file).

    In a folder, names matching the glob ``exclude`` (default: ground-truth masks stored
    next to the frames, ``*_mask.*``) are left out; an empty pattern keeps every image.
    Images are the files :mod:`flower_seg_ros.core.label_files` takes for images.
    """
    from flower_seg_ros.core.label_files import IMAGE_EXTENSIONS, list_images as images_in

    path = pathlib.Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise ValueError(f'path: {path} is neither an image file nor a folder')
    files = [p for p in images_in(path) if not (exclude and fnmatch.fnmatch(p.name, exclude))]
    if not files:
        raise ValueError(f'path: no image files ({", ".join(IMAGE_EXTENSIONS)}) in {path}')
    return files


def read_rgb(path, resize_width=0):
    """Read an image file as an H×W×3 uint8 RGB array (optionally resized to a width).

    Read as every tool reads images (:func:`flower_seg_ros.core.label_files.load_image`).
    """
    import cv2

    from flower_seg_ros.core.label_files import load_image

    rgb = load_image(path)
    if resize_width and resize_width != rgb.shape[1]:
        height = max(1, round(rgb.shape[0] * resize_width / rgb.shape[1]))
        rgb = cv2.resize(rgb, (resize_width, height), interpolation=cv2.INTER_AREA)
    return rgb


def rgb_message(image, frame_id=''):
    """Return a ``sensor_msgs/Image`` (rgb8) holding an H×W×3 uint8 array (stamp unset)."""
    msg = Image()
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(image.shape[0]), int(image.shape[1])
    msg.encoding = 'rgb8'
    msg.is_bigendian = 0
    msg.step = msg.width * 3
    msg.data = array.array('B', image.tobytes())
    return msg


class ImagePlayer(Node):
    """Publishes a list of image files on ``image`` at a fixed rate."""

    def __init__(self, **kwargs):
        super().__init__('image_player', **kwargs)
        self.declare_parameter('path', '', ParameterDescriptor(
            description='Folder of images or one image file; empty = bundled samples.',
            read_only=True))
        self.declare_parameter('rate', 1.0, ParameterDescriptor(
            description='Frames per second, in (0, 1000] (integer or float).', read_only=True,
            dynamic_typing=True))
        self.declare_parameter('loop', True, ParameterDescriptor(
            description='Start over after the last file.'))
        self.declare_parameter('frame_id', 'camera', ParameterDescriptor(
            description='header.frame_id of the published images.'))
        self.declare_parameter('max_frames', 0, ParameterDescriptor(
            description='Stop after this many frames; 0 = no limit.',
            integer_range=[IntegerRange(from_value=0, to_value=2**31 - 1, step=1)]))
        self.declare_parameter('wait_for_subscribers', False, ParameterDescriptor(
            description='Hold the first frame until the image topic has a subscriber.'))
        self.declare_parameter('exclude', '*_mask.*', ParameterDescriptor(
            description='Glob of file names in the folder not to publish (masks).',
            read_only=True))
        self.declare_parameter('resize_width', 0, ParameterDescriptor(
            description='Resize images to this width (0 = keep size).', read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=100_000, step=1)]))

        path = self.get_parameter('path').value or str(samples_dir())
        width = self.get_parameter('resize_width').value
        files = list_images(path, self.get_parameter('exclude').value)
        self._messages = [rgb_message(read_rgb(f, width)) for f in files]
        self._names = [f.name for f in files]
        self._index = 0
        self.published = 0
        self.finished = False

        qos = copy.copy(qos_profile_sensor_data)
        qos.depth = 1
        self._pub = self.create_publisher(
            Image, 'image', qos,
            qos_overriding_options=QoSOverridingOptions.with_default_policies())
        rate = self.get_parameter('rate').value
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 < rate <= 1000:
            raise ValueError(f'rate: must be a number in (0, 1000] Hz, got {rate!r}')
        rate = float(rate)
        self._timer = self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(f'publishing {len(files)} image(s) from {path} at {rate} Hz '
                               f'on {self._pub.topic_name}')

    def _tick(self):
        if self.finished:
            return
        if (self.get_parameter('wait_for_subscribers').value
                and self._pub.get_subscription_count() == 0):
            return
        max_frames = self.get_parameter('max_frames').value
        if self._index >= len(self._messages):
            if not self.get_parameter('loop').value:
                self._finish('end of the image list')
                return
            self._index = 0
        msg = self._messages[self._index]
        msg.header.frame_id = self.get_parameter('frame_id').value
        msg.header.stamp = self.get_clock().now().to_msg()
        self._pub.publish(msg)
        self.get_logger().debug(f'published {self._names[self._index]}')
        self._index += 1
        self.published += 1
        if max_frames and self.published >= max_frames:
            self._finish(f'{max_frames} frame(s) published')

    def _finish(self, why):
        self.finished = True
        self._timer.cancel()
        self.get_logger().info(f'done: {why}')


def _spin_until_finished(node):
    while rclpy.ok() and not node.finished:
        rclpy.spin_once(node, timeout_sec=0.1)


def main(args=None, interrupts=None):
    """Entry point of ``ros2 run flower_seg_ros image_player``; return the exit status."""
    return run_node('image_player', ImagePlayer, args=args, interrupts=interrupts,
                    spin=_spin_until_finished)


if __name__ == '__main__':
    sys.exit(main())
