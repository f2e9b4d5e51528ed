"""A simulated row drive (:class:`~flower_seg_ros.core.synthetic.row.RowDrive`) as a rosbag2.

Topics, as a camera driver and a localisation stack record them:

- ``/camera/image_raw/compressed`` (sensor_msgs/CompressedImage, JPEG) or, with
  ``compressed=False``, ``/camera/image_raw`` (sensor_msgs/Image, rgb8);
- ``/camera/camera_info`` (sensor_msgs/CameraInfo, plumb_bob, no distortion), one per image,
  the same header;
- with ``depth=True``, ``/camera/depth/image_raw`` (sensor_msgs/Image, ``32FC1`` metres along
  the optical axis, 0 = no depth: the frame's
  :meth:`~flower_seg_ros.core.synthetic.row.RowDrive.depth_image`), one per image, the same
  header (a depth camera registered to the colour camera);
- ``/tf_static`` (``map -> odom``, identity; ``base_link -> camera_optical_frame``) and
  ``/tf`` (``odom -> base_link``, the drift-prone odometry, at ``tf_rate``).

Every message is stored at its stamp (the drive starts at 2026-01-01T00:00:00Z).
"""

from pathlib import Path

import cv2
from flower_seg_ros.tools.lib.bag_io import COMPRESSED_TYPE, IMAGE_TYPE, typestore
import numpy as np

IMAGE_TOPIC = '/camera/image_raw'
CAMERA_INFO_TOPIC = '/camera/camera_info'
DEPTH_TOPIC = '/camera/depth/image_raw'
MAP_FRAME, ODOM_FRAME, BASE_FRAME = 'map', 'odom', 'base_link'
CAMERA_FRAME = 'camera_optical_frame'
_TF = 'tf2_msgs/msg/TFMessage'
_INFO = 'sensor_msgs/msg/CameraInfo'


def write_row_bag(path, drive, compressed=True, jpeg_quality=90, storage='mcap',
                  progress=None, depth=False):
    """Write ``drive`` to a new bag folder ``path``; return the number of images written.

    ``progress(done, total)`` is called after each image; ``depth`` adds the depth images.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore()
    types = store.types
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    writer = Writer(Path(path), version=Writer.VERSION_LATEST, storage_plugin=plugin)
    image_type = COMPRESSED_TYPE if compressed else IMAGE_TYPE
    image_topic = IMAGE_TOPIC + '/compressed' if compressed else IMAGE_TOPIC
    c = drive.config
    writer.open()
    try:
        images = writer.add_connection(image_topic, image_type, typestore=store)
        infos = writer.add_connection(CAMERA_INFO_TOPIC, _INFO, typestore=store)
        depths = (writer.add_connection(DEPTH_TOPIC, IMAGE_TYPE, typestore=store) if depth
                  else None)
        tf = writer.add_connection('/tf', _TF, typestore=store)
        tf_static = writer.add_connection('/tf_static', _TF, typestore=store,
                                          offered_qos_profiles=_latched_qos())

        def header(stamp_ns, frame_id):
            return types['std_msgs/msg/Header'](
                stamp=types['builtin_interfaces/msg/Time'](sec=int(stamp_ns // 10 ** 9),
                                                           nanosec=int(stamp_ns % 10 ** 9)),
                frame_id=frame_id)

        def transform(stamp_ns, parent, child, rotation, translation):
            from flower_seg_ros.core.bloom_map.geometry import Transform
            q = Transform(np.asarray(rotation, float), np.asarray(translation, float)).quaternion()
            return types['geometry_msgs/msg/TransformStamped'](
                header=header(stamp_ns, parent), child_frame_id=child,
                transform=types['geometry_msgs/msg/Transform'](
                    translation=types['geometry_msgs/msg/Vector3'](
                        x=float(translation[0]), y=float(translation[1]),
                        z=float(translation[2])),
                    rotation=types['geometry_msgs/msg/Quaternion'](
                        x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))))

        start = drive.stamp_ns(0.0)
        camera = drive.base_to_optical()
        static = types[_TF](transforms=[
            transform(start, MAP_FRAME, ODOM_FRAME, np.eye(3), (0.0, 0.0, 0.0)),
            transform(start, BASE_FRAME, CAMERA_FRAME, camera.rotation, camera.translation)])
        writer.write(tf_static, start, store.serialize_cdr(static, _TF))
        messages = []
        for t, (x, y) in zip(drive.odometry_times, drive.odometry_xy):
            stamp = drive.stamp_ns(t)
            msg = types[_TF](transforms=[transform(stamp, ODOM_FRAME, BASE_FRAME, np.eye(3),
                                                   (x, y, 0.0))])
            messages.append((stamp, 0, tf, store.serialize_cdr(msg, _TF)))
        k = c.camera_matrix()
        p = np.concatenate([k, np.zeros((3, 1))], axis=1)
        total = len(drive.frame_times)
        written = 0
        for frame in drive.frames(depth=depth):
            stamp = frame.stamp_ns
            head = header(stamp, CAMERA_FRAME)
            info = types[_INFO](
                header=head, height=c.image_height, width=c.image_width,
                distortion_model='plumb_bob', d=np.zeros(5), k=k.ravel(), r=np.eye(3).ravel(),
                p=p.ravel(), binning_x=0, binning_y=0,
                roi=types['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0,
                                                              width=0, do_rectify=False))
            if compressed:
                ok, data = cv2.imencode('.jpg', cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR),
                                        [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
                image = types[COMPRESSED_TYPE](header=head, format='rgb8; jpeg compressed bgr8',
                                               data=np.frombuffer(data.tobytes(), np.uint8))
            else:
                image = types[IMAGE_TYPE](
                    header=head, height=c.image_height, width=c.image_width, encoding='rgb8',
                    is_bigendian=0, step=3 * c.image_width,
                    data=np.ascontiguousarray(frame.image).reshape(-1))
            # Images and their infos go in stamp order among the odometry.
            while messages and messages[0][0] <= stamp:
                writer.write(*_without_order(messages.pop(0)))
            writer.write(infos, stamp, store.serialize_cdr(info, _INFO))
            writer.write(images, stamp, store.serialize_cdr(image, image_type))
            if depth:
                pixels = np.ascontiguousarray(frame.depth, dtype='<f4')
                depth_image = types[IMAGE_TYPE](
                    header=head, height=c.image_height, width=c.image_width, encoding='32FC1',
                    is_bigendian=0, step=4 * c.image_width, data=pixels.view(np.uint8).ravel())
                writer.write(depths, stamp, store.serialize_cdr(depth_image, IMAGE_TYPE))
            written += 1
            if progress is not None:
                progress(written, total)
        for message in messages:
            writer.write(*_without_order(message))
    finally:
        writer.close()
    return written


def _without_order(message):
    stamp, _, connection, data = message
    return connection, stamp, data


def _latched_qos():
    """Return the offered QoS of ``/tf_static`` (transient local): a player latches it too."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    forever = QosTime(sec=2147483647, nsec=4294967295)
    return [Qos(history=QosHistory.KEEP_LAST, depth=1, reliability=QosReliability.RELIABLE,
                durability=QosDurability.TRANSIENT_LOCAL, deadline=forever, lifespan=forever,
                liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=forever,
                avoid_ros_namespace_conventions=False)]
