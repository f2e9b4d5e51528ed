"""The ``segmenter`` node's messages <-> numpy: the input frame in, mask, overlay and flowers out.

The field-level work (layouts, codecs, encoders) is :mod:`flower_seg_ros.image_codec`'s; here
are the message types around it. :func:`check_frame` (cheap, header only) and
:func:`decode_frame` take a ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage`` and raise
:class:`~flower_seg_ros.image_codec.ImageFormatError` for a bad one; the builders make the
node's output messages with the input's header. No rclpy: message packages only.
"""

import array

from flower_seg_ros import image_codec
from geometry_msgs.msg import Pose, PoseArray
from sensor_msgs.msg import CompressedImage, Image


def check_frame(msg, max_pixels):
    """Check the layout (or compressed header) of ``msg`` without decoding it."""
    if isinstance(msg, CompressedImage):
        image_codec.check_compressed(msg.format, msg.data, max_pixels=max_pixels)
    else:
        image_codec.check_layout(msg.encoding, msg.height, msg.width, msg.step,
                                 len(msg.data), max_pixels=max_pixels)


def decode_frame(msg):
    """Return the RGB image (H, W, 3) uint8 of an Image or CompressedImage ``msg``."""
    if isinstance(msg, CompressedImage):
        return image_codec.decode_compressed_rgb(msg.format, msg.data)
    return image_codec.decode_rgb(msg.encoding, msg.height, msg.width, msg.step,
                                  msg.data, is_bigendian=bool(msg.is_bigendian))


def mask_msg(header, mask):
    """Return the ``mask`` output: mono8, 0/255."""
    return image_msg(header, image_codec.encode_mono8(mask))


def overlay_msg(header, image, mask):
    """Return the ``overlay`` output: ``image`` with ``mask`` blended in, rgb8."""
    return image_msg(header, image_codec.encode_rgb8(image_codec.overlay_rgb(image, mask)))


def uncertainty_msg(header, spread):
    """Return the ``uncertainty`` output: the spread of the Monte Carlo votes, 32FC1."""
    return image_msg(header, image_codec.encode_32fc1(spread))


def flowers_msg(header, instances):
    """Return the ``flowers`` output: one pose per counted flower, at its centroid (x, y)."""
    flowers = PoseArray(header=header)
    for instance in instances:
        pose = Pose()
        pose.position.x = float(instance.centroid[1])
        pose.position.y = float(instance.centroid[0])
        flowers.poses.append(pose)
    return flowers


def image_msg(header, fields):
    """Return a ``sensor_msgs/Image`` of ``header`` and an image_codec encoder's ``fields``."""
    msg = Image(header=header)
    msg.height = fields['height']
    msg.width = fields['width']
    msg.encoding = fields['encoding']
    msg.is_bigendian = int(fields['is_bigendian'])
    msg.step = fields['step']
    msg.data = array.array('B', fields['data'])
    return msg
