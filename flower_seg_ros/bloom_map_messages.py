"""The ``bloom_mapper`` node's messages <-> the ROS-free bloom map (no rclpy node here).

In: ``vision_msgs/Detection2DArray`` (the segmenter's ``detections``) and its
``sensor_msgs/CameraInfo`` make camera-frame rays (:func:`detection_rays`: each detection's
bounding-box centre, undistorted and rectified by ``image_geometry.PinholeCameraModel``);
``geometry_msgs/TransformStamped`` makes a :class:`~flower_seg_ros.core.bloom_map.geometry.
Transform`. A depth image (``sensor_msgs/Image``, REP 118's ``32FC1`` metres or ``16UC1``
millimetres, decoded by :func:`flower_seg_ros.image_codec.decode_depth`) gives each detection
its depth (:func:`detection_depths`: in its bounding box, :func:`detection_boxes`). Out: the
per-tree counts as a ``visualization_msgs/MarkerArray`` (:func:`tree_markers`), the landmarks
as one ``POINTS`` marker, and the bloom density as a ``nav_msgs/OccupancyGrid``
(:func:`density_grid_msg`). The node and ``flower-seg map`` (on the messages of a bag) look up
the camera with :func:`camera_pose` and turn a frame into the mapper's input with
:func:`mapper_frame` (its rays, pose and :func:`camera_view`: what the image shows).
"""

import copy
from dataclasses import dataclass

from flower_seg_ros import image_codec
from flower_seg_ros.core import defaults
from flower_seg_ros.core.bloom_map import depth as core_depth
from flower_seg_ros.core.bloom_map.geometry import CameraView, Transform
from geometry_msgs.msg import Point
from image_geometry import PinholeCameraModel
from nav_msgs.msg import OccupancyGrid
import numpy as np
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

#: Marker namespaces of :func:`tree_markers`.
TREE_NAMESPACE, LABEL_NAMESPACE, LANDMARK_NAMESPACE = 'trees', 'tree_counts', 'flowers'


def frame_key(header):
    """Return the key a frame is known by: ``(sec, nanosec, frame_id)`` of its header."""
    return (int(header.stamp.sec), int(header.stamp.nanosec), str(header.frame_id))


def camera_info_at(infos, stamp):
    """Return a frame's camera info: the one of its ``stamp``, else the nearest in time.

    ``infos``: camera infos keyed by their stamps ``(sec, nanosec)``; ``stamp``: the frame's
    ``(sec, nanosec)``. None when ``infos`` is empty. The node (the last few received) and
    ``flower-seg map`` (a bag's) choose the same way; intrinsics rarely change, and where
    they do (a zoom) the nearest is the likeliest.
    """
    if not infos:
        return None
    stamp = (int(stamp[0]), int(stamp[1]))
    info = infos.get(stamp)
    if info is not None:
        return info
    target = stamp[0] * 10 ** 9 + stamp[1]
    return infos[min(infos, key=lambda s: abs(s[0] * 10 ** 9 + s[1] - target))]


#: Distortion models ``image_geometry`` rectifies (OpenCV's ``undistortPoints``, the pinhole
#: model) -> the ``D`` lengths it takes for each. ``equidistant`` (fisheye) is not among them:
#: ``image_geometry`` would undistort it with the pinhole formulas, wrongly.
DISTORTION_MODELS = {'plumb_bob': (0, 4, 5), 'rational_polynomial': (0, 8, 12, 14)}


def camera_model(info):
    """Return the ``PinholeCameraModel`` of a ``CameraInfo``; ValueError if it is unusable.

    Unusable (the message says which field): no focal length (``K[0]``, ``K[4]``, ``P[0]`` and
    ``P[5]`` must be > 0), no image size, a NaN or infinite value in ``K``, ``D``, ``R`` or
    ``P`` (every ray would be NaN), a distortion model ``image_geometry`` does not rectify
    (:data:`DISTORTION_MODELS`; an empty model only with ``D`` all zero), or a ``D`` length
    that model does not have (OpenCV would raise on every point). A rectification matrix ``R``
    left all zero (drivers of monocular cameras do) is taken as the identity, a monocular
    camera's ``R``: ``image_geometry`` would otherwise rectify every point to NaN.
    """
    k, p, r, d = list(info.k), list(info.p), list(info.r), list(info.d)
    if len(k) != 9 or not (k[0] > 0 and k[4] > 0) or info.width == 0 or info.height == 0:
        raise ValueError('camera_info: no intrinsics (K[0] and K[4] must be > 0, width and '
                         'height set)')
    if len(p) != 12 or not (p[0] > 0 and p[5] > 0):
        raise ValueError('camera_info: no projection matrix P (P[0] and P[5] must be > 0)')
    for name, values in (('K', k), ('D', d), ('R', r), ('P', p)):
        if not np.all(np.isfinite(values)):
            raise ValueError(f'camera_info: {name} holds NaN or infinite values')
    model_name = str(info.distortion_model)
    if model_name == '':
        if any(d):
            raise ValueError('camera_info: distortion coefficients D without a '
                             'distortion_model')
    elif model_name not in DISTORTION_MODELS:
        raise ValueError(f'camera_info: distortion_model {model_name!r} is not rectified here '
                         f'(supported: {", ".join(DISTORTION_MODELS)})')
    elif len(d) not in DISTORTION_MODELS[model_name]:
        raise ValueError(f'camera_info: {len(d)} distortion coefficients D for '
                         f'{model_name} (expected '
                         f'{" or ".join(str(n) for n in DISTORTION_MODELS[model_name][1:])})')
    if not any(r):
        info = copy.deepcopy(info)
        info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    model = PinholeCameraModel()
    model.fromCameraInfo(info)
    return model


def detection_rays(model, detections):
    """Return the (n, 3) optical-frame rays of a ``Detection2DArray``'s bounding-box centres."""
    rays = np.zeros((len(detections.detections), 3))
    for i, detection in enumerate(detections.detections):
        centre = detection.bbox.center.position
        rectified = model.rectifyPoint((centre.x, centre.y))
        rays[i] = model.projectPixelTo3dRay(rectified)
    return rays


def detection_boxes(detections):
    """Return the (n, 4) pixel boxes ``(y0, x0, y1, x1)`` (half-open) of a Detection2DArray.

    The bbox's centre is in pixel-centre coordinates (the segmenter's convention,
    :mod:`flower_seg_ros.segmenter_messages`: ``center = (x0 + x1) / 2 - 0.5``), so the box's
    edges are ``center + 0.5 ± size / 2``: ``x0 .. x1`` as pixel edges, pixel ``c`` spanning
    ``[c, c + 1)`` (floats for other detectors' boxes).
    """
    boxes = np.zeros((len(detections.detections), 4))
    for i, detection in enumerate(detections.detections):
        box = detection.bbox
        x, y = box.center.position.x + 0.5, box.center.position.y + 0.5
        boxes[i] = (y - box.size_y / 2, x - box.size_x / 2, y + box.size_y / 2,
                    x + box.size_x / 2)
    return boxes


def depth_image(msg):
    """Return the H×W float32 depths (metres, NaN = none) of a depth ``sensor_msgs/Image``.

    Raises:
        flower_seg_ros.image_codec.ImageFormatError: not a 32FC1/16UC1 image of valid layout.
    """
    return image_codec.decode_depth(msg.encoding, msg.height, msg.width, msg.step, msg.data,
                                    is_bigendian=bool(msg.is_bigendian))


def detection_depths(depth_msg, detections, info):
    """Return the (n,) depths (metres, NaN = none) of a Detection2DArray's detections.

    ``depth_msg`` is the frame's depth image, aligned with the camera image of ``info`` (the
    ``CameraInfo``: its ``width`` × ``height``; a depth image of another size has the boxes
    scaled to it); each detection's depth is the median of the valid depths in the central
    half of its box (:func:`flower_seg_ros.core.bloom_map.depth.detection_depths`). Raises
    :class:`~flower_seg_ros.image_codec.ImageFormatError` as :func:`depth_image`.
    """
    return core_depth.detection_depths(depth_image(depth_msg), detection_boxes(detections),
                                       image_shape=(info.height, info.width))


def camera_pose(buffer, map_frame, frame_id, time, timeout=None):
    """Return ``(TransformStamped, '')`` of ``map_frame <- frame_id`` at ``time``, else ``None``.

    ``buffer`` is a ``tf2_ros.Buffer``, ``time`` an ``rclpy.time.Time``; with ``timeout`` (an
    ``rclpy.duration.Duration``) the lookup waits that long for the transform. Every tf2
    failure (no such frame, no path, a stamp outside the cache, a timeout) gives
    ``(None, reason)``, the reason the first line of tf2's message.
    """
    import tf2_ros
    try:
        if timeout is None:
            return buffer.lookup_transform(map_frame, frame_id, time), ''
        return buffer.lookup_transform(map_frame, frame_id, time, timeout=timeout), ''
    except tf2_ros.TransformException as error:
        text = str(error)
        return None, text.splitlines()[0] if text else type(error).__name__


@dataclass(frozen=True)
class MapperFrame:
    """One frame as ``BloomMapper.add_frame`` takes it (:func:`mapper_frame`)."""

    key: tuple                  # the frame's header (frame_key)
    camera_to_map: Transform    # the camera's pose at the frame's stamp
    rays: np.ndarray            # (n, 3) optical-frame rays of the detections
    depths: np.ndarray          # (n,) their depths, or None without a usable depth image
    view: CameraView            # what the image shows (camera_view)
    depth_error: str = ''       # why the depth image did not decode ('' when it did or none)

    def add_to(self, mapper):
        """Add the frame to ``mapper``; return its ``FrameUpdate``."""
        return mapper.add_frame(self.key, self.camera_to_map, self.rays, self.depths,
                                view=self.view)


def camera_view(model, info, margin=defaults.BLOOM_MAP_VIEW_MARGIN):
    """Return the :class:`CameraView` of a camera: its rectified image less ``margin`` px.

    The image's edges are rectified (``model``, the :func:`camera_model` of ``info``) at 17
    points each and the largest rectangle of normalised coordinates within them is kept, so a
    distorted image's bulging or pinched edges never count a point outside it as in view. The
    margin is at most a quarter of the image's smaller side.
    """
    width, height = int(info.width), int(info.height)
    margin = min(float(margin), (min(width, height) - 1) / 4.0)
    key = (width, height, str(info.distortion_model), tuple(info.k), tuple(info.d),
           tuple(info.r), tuple(info.p), margin)
    view = _VIEWS.get(key)
    if view is None:
        if len(_VIEWS) >= 16:   # a camera's calibration rarely changes: a few are enough
            _VIEWS.clear()
        view = _VIEWS[key] = _rectified_view(model, width, height, margin)
    return view


#: The views :func:`camera_view` made, by the calibration (68 rectified points each: 1.6 ms).
_VIEWS = {}


def _rectified_view(model, width, height, margin):
    """Return the view inside the rectified edges of a ``width`` x ``height`` image."""
    steps = np.linspace(0.0, 1.0, 17)   # odd: the middle of each edge is one
    low_x, high_x = margin - 0.5, width - 0.5 - margin
    low_y, high_y = margin - 0.5, height - 0.5 - margin
    along_x = low_x + steps * (high_x - low_x)
    along_y = low_y + steps * (high_y - low_y)

    def normalised(u, v):
        ray = model.projectPixelTo3dRay(model.rectifyPoint((float(u), float(v))))
        return ray[0] / ray[2], ray[1] / ray[2]

    left = max(normalised(low_x, v)[0] for v in along_y)
    right = min(normalised(high_x, v)[0] for v in along_y)
    top = max(normalised(u, low_y)[1] for u in along_x)
    bottom = min(normalised(u, high_y)[1] for u in along_x)
    return CameraView((left, right), (top, bottom))


def mapper_frame(detections, model, info, camera, depth=None):
    """Return the :class:`MapperFrame` of a frame's ``Detection2DArray``.

    The node and ``flower-seg map`` both map a frame this way. ``model`` is the
    :func:`camera_model` of ``info``, ``camera`` the frame's ``TransformStamped``
    (:func:`camera_pose`), ``depth`` the frame's depth ``Image`` or None. The frame's key is
    its header (:func:`frame_key`), its view the camera's :func:`camera_view`; when ``depth``
    does not decode, ``depth_error`` says why and the frame goes on the canopy.
    """
    rays = detection_rays(model, detections)
    depths, depth_error = None, ''
    if depth is not None:
        try:
            depths = detection_depths(depth, detections, info)
        except image_codec.ImageFormatError as error:
            depth_error = str(error)
    return MapperFrame(frame_key(detections.header), transform_of(camera), rays, depths,
                       camera_view(model, info), depth_error)


def transform_of(stamped):
    """Return the :class:`Transform` of a ``geometry_msgs/TransformStamped``."""
    t, q = stamped.transform.translation, stamped.transform.rotation
    return Transform.from_quaternion((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))


def tree_markers(frame_id, stamp, trees, counts, landmarks=None, height=3.2):
    """Return a ``MarkerArray``: a trunk cylinder and a count label per tree, the flowers.

    Each tree gets a ``CYLINDER`` (namespace ``trees``) at its trunk and a
    ``TEXT_VIEW_FACING`` label ``"<tree_id>: <flowers>"`` above it (``tree_counts``); marker ids
    are the trees' order. ``landmarks`` ((n, 3) map positions) adds one ``POINTS`` marker
    (``flowers``). Every marker replaces the one of the same namespace and id.
    """
    array = MarkerArray()
    top = max(1, int(max(counts))) if len(counts) else 1
    for index, (tree, count) in enumerate(zip(trees, counts)):
        shade = float(count) / top
        trunk = _marker(frame_id, stamp, TREE_NAMESPACE, index, Marker.CYLINDER)
        trunk.pose.position.x, trunk.pose.position.y = tree.x, tree.y
        trunk.pose.position.z = height / 2
        trunk.scale.x = trunk.scale.y = 0.08 + 0.3 * shade
        trunk.scale.z = height
        trunk.color = ColorRGBA(r=1.0, g=1.0 - 0.6 * shade, b=1.0 - shade, a=0.6)
        label = _marker(frame_id, stamp, LABEL_NAMESPACE, index, Marker.TEXT_VIEW_FACING)
        label.pose.position.x, label.pose.position.y = tree.x, tree.y
        label.pose.position.z = height + 0.3
        label.scale.z = 0.25
        label.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
        label.text = f'{tree.tree_id}: {int(count)}'
        array.markers.extend([trunk, label])
    if landmarks is not None:
        points = _marker(frame_id, stamp, LANDMARK_NAMESPACE, 0, Marker.POINTS)
        points.scale.x = points.scale.y = 0.03
        points.color = ColorRGBA(r=1.0, g=0.9, b=0.95, a=1.0)
        points.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in landmarks]
        array.markers.append(points)
    return array


def _marker(frame_id, stamp, namespace, index, kind):
    marker = Marker()
    marker.header.frame_id = frame_id
    marker.header.stamp = stamp
    marker.ns, marker.id, marker.type, marker.action = namespace, index, kind, Marker.ADD
    marker.pose.orientation.w = 1.0
    return marker


def density_grid_msg(grid, frame_id, stamp):
    """Return the ``OccupancyGrid`` of a density grid (:class:`~.mapper.DensityGrid`).

    Cell value = 100 × flowers in the cell / flowers in the fullest cell.
    """
    msg = OccupancyGrid()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.info.map_load_time = stamp
    msg.info.resolution = float(grid.resolution)
    msg.info.height, msg.info.width = (int(n) for n in grid.counts.shape)
    msg.info.origin.position.x, msg.info.origin.position.y = grid.origin
    msg.info.origin.orientation.w = 1.0
    top = max(1, int(grid.counts.max())) if grid.counts.size else 1
    msg.data = np.round(100.0 * grid.counts / top).astype(np.int8).ravel().tolist()
    return msg
