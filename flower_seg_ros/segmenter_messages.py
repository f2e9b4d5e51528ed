"""The ``segmenter`` node's messages <-> numpy: the input frame in; mask, detections, etc. out.

The field-level work (layouts, codecs, encoders) is :mod:`flower_seg_ros.image_codec`'s; here
are the message types around it. :func:`check_frame` (cheap, header only) and
:func:`decode_frame` take a ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage`` and raise
:class:`~flower_seg_ros.image_codec.ImageFormatError` for a bad one; the builders make the
node's output messages with the input's header. No rclpy: message packages only.

Pixel coordinates (``flowers``, ``detections``) are those of the input image, in pixel-centre
convention: ``x`` = column, ``y`` = row, and the centre of pixel (row ``r``, column ``c``) is
``(x, y) = (c, r)``, so the pixel covers ``[c - 0.5, c + 0.5) × [r - 0.5, r + 0.5)``. This is
the centroid's convention (the mean of the pixels' indices) and that of OpenCV and
``image_geometry.PinholeCameraModel`` (calibrated ``cx``, ``cy``; ``projectPixelTo3dRay``).

:func:`detections_msg` makes one ``vision_msgs/Detection2D`` per counted flower: the bbox is
the instance's pixel bounding box, half-open rows ``y0 .. y1 - 1`` and columns
``x0 .. x1 - 1``; its edges lie at ``x0 - 0.5`` and ``x1 - 0.5`` (``y`` alike), so
``center.position`` = ``((x0 + x1) / 2 - 0.5, (y0 + y1) / 2 - 0.5)``, ``size_x`` = ``x1 - x0``
and ``size_y`` = ``y1 - y0`` (whole pixels; :func:`.counting.pixel_box`, which
``flower-seg segment --write-bag`` uses too), ``center.theta`` = 0. A one-pixel flower at
(r, c) has its centre at (c, r) and size 1 × 1. vision_msgs has no area field: a flower's
area (its pixel count) is in the ``mask``; the bbox gives its extent only.
"""
import array

from flower_seg_ros import image_codec
from flower_seg_ros.core.counting import FLOWER_CLASS, pixel_box
from geometry_msgs.msg import Pose, PoseArray
from sensor_msgs.msg import CompressedImage, Image
from vision_msgs.msg import Detection2D, Detection2DArray, ObjectHypothesisWithPose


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
    """Return the ``flowers`` output (deprecated): a pose per counted flower at its centroid.

    ``position`` = (column, row, 0) in pixels; :func:`detections_msg` supersedes it.
    """
    flowers = PoseArray(header=header)
    for instance in instances:
        pose = Pose()
        pose.position.x = float(instance.centroid[1])
        pose.position.y = float(instance.centroid[0])
        flowers.poses.append(pose)
    return flowers


def detections_msg(header, instances, scores):
    """Return the ``detections`` output: one Detection2D per counted flower, in order.

    ``instances``: the :class:`~flower_seg_ros.core.counting.FlowerInstance` of the count;
    ``scores``: one score per instance (the node passes the mean flower probability over its
    pixels, :func:`~flower_seg_ros.core.counting.instance_means`). Every detection has the
    array's ``header``, the bbox of the module docstring, one hypothesis (``class_id``
    ``'flower'``, ``score``; its ``pose`` left zero: no 3-D position) and an empty ``id``
    (the segmenter does not track flowers).
    """
    if len(scores) != len(instances):
        raise ValueError(f'scores: expected {len(instances)}, got {len(scores)}')
    detections = Detection2DArray(header=header)
    for instance, score in zip(instances, scores):
        (x, y), (size_x, size_y) = pixel_box(instance.bbox)
        detection = Detection2D(header=header)
        detection.bbox.center.position.x = x
        detection.bbox.center.position.y = y
        detection.bbox.center.theta = 0.0
        detection.bbox.size_x = size_x
        detection.bbox.size_y = size_y
        hypothesis = ObjectHypothesisWithPose()
        hypothesis.hypothesis.class_id = FLOWER_CLASS
        hypothesis.hypothesis.score = float(score)
        detection.results.append(hypothesis)
        detection.id = ''
        detections.detections.append(detection)
    return detections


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
