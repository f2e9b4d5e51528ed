"""``flower-seg map``'s work: bags of a row drive -> segmenter -> bloom mapper, offline.

Per bag: the geometry first (every ``/tf`` and ``/tf_static`` message into a ``tf2_ros.Buffer``,
the camera infos by stamp), then the camera frames in recording order through the pipeline;
each frame's counted flowers become the segmenter node's ``detections`` message
(:func:`flower_seg_ros.segmenter_messages.detections_msg`), whose rays
(:func:`flower_seg_ros.bloom_map_messages.detection_rays`) go into the
:class:`~flower_seg_ros.core.bloom_map.mapper.BloomMapper` with the camera pose at the frame's
stamp, exactly as the two nodes do it live. Messages are deserialized with rclpy's own
serialization, so tf2 and image_geometry see real ROS messages.

The mapper's state is saved to ``OUT/map_state.json`` every few frames and at the end; a rerun
loads it and skips the frames it holds (resumable).
"""

from dataclasses import dataclass, field
from pathlib import PurePosixPath

from flower_seg_ros.tools.lib.bag_io import _open_reader, BagInputError, IMAGE_TYPES

CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
TF_TYPE = 'tf2_msgs/msg/TFMessage'


def camera_info_topic(image_topic):
    """Return the ``camera_info`` topic beside an image topic (image_transport's naming).

    ``/cam/image_raw`` and ``/cam/image_raw/compressed`` -> ``/cam/camera_info``.
    """
    parts = PurePosixPath(image_topic).parts
    parts = [p for p in parts if p != '/']
    if parts and parts[-1] == 'compressed':
        parts = parts[:-1]
    return ''.join('/' + p for p in parts[:-1]) + '/camera_info'


def image_topic_of(bag):
    """Return the one image topic of ``bag``; BagInputError if it has none or several."""
    reader = _open_reader(bag)
    try:
        topics = sorted({c.topic for c in reader.connections if c.msgtype in IMAGE_TYPES})
    finally:
        reader.close()
    if len(topics) != 1:
        raise BagInputError(f'bag {bag}: {len(topics)} image topics '
                            f'({", ".join(topics) or "none"}); name one with --topic')
    return topics[0]


@dataclass
class BagGeometry:
    """The transforms and camera infos of one bag."""

    buffer: object                              # tf2_ros.Buffer
    infos: dict = field(default_factory=dict)   # (sec, nanosec) -> CameraInfo
    transforms: int = 0


def read_geometry(bag, info_topic):
    """Read ``/tf``, ``/tf_static`` and ``info_topic`` of ``bag`` into a :class:`BagGeometry`."""
    from rclpy.duration import Duration
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CameraInfo
    from tf2_msgs.msg import TFMessage
    import tf2_ros

    reader = _open_reader(bag)
    try:
        connections = [c for c in reader.connections
                       if (c.topic in ('/tf', '/tf_static') and c.msgtype == TF_TYPE)
                       or (c.topic == info_topic and c.msgtype == CAMERA_INFO_TYPE)]
        span = max(1.0, (reader.end_time - reader.start_time) / 1e9 + 10.0)
        geometry = BagGeometry(tf2_ros.Buffer(cache_time=Duration(seconds=span)))
        for connection, _, raw in reader.messages(connections=connections):
            if connection.msgtype == CAMERA_INFO_TYPE:
                info = deserialize_message(bytes(raw), CameraInfo)
                geometry.infos[(info.header.stamp.sec, info.header.stamp.nanosec)] = info
                continue
            message = deserialize_message(bytes(raw), TFMessage)
            for transform in message.transforms:
                if connection.topic == '/tf_static':
                    geometry.buffer.set_transform_static(transform, 'bag')
                else:
                    geometry.buffer.set_transform(transform, 'bag')
                geometry.transforms += 1
    finally:
        reader.close()
    return geometry


def camera_info_at(geometry, stamp):
    """Return the camera info of ``stamp`` (sec, nanosec), else the nearest one; None if none."""
    if not geometry.infos:
        return None
    info = geometry.infos.get(tuple(stamp))
    if info is not None:
        return info
    target = stamp[0] * 10 ** 9 + stamp[1]
    nearest = min(geometry.infos, key=lambda s: abs(s[0] * 10 ** 9 + s[1] - target))
    return geometry.infos[nearest]


def lookup_camera(geometry, map_frame, frame_id, stamp):
    """Return the ``TransformStamped`` map_frame <- frame_id at ``stamp``, or the tf2 error."""
    from rclpy.time import Time
    import tf2_ros
    try:
        return geometry.buffer.lookup_transform(map_frame, frame_id,
                                                Time(seconds=stamp[0], nanoseconds=stamp[1])), ''
    except (tf2_ros.LookupException, tf2_ros.ConnectivityException,
            tf2_ros.ExtrapolationException, tf2_ros.InvalidArgumentException) as error:
        return None, str(error).splitlines()[0] if str(error) else type(error).__name__
