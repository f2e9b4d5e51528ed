"""``flower-seg fuzz``'s mapper input: camera infos good or faulty, detections of each kind.

The bloom mapper's fuzz (:mod:`.fuzz_mapper`) sends ``Detection2DArray`` frames
(:func:`detections`, of a kind drawn from :data:`MAPPER_KINDS` by :func:`mapper_frame_of`)
with NaN, infinite, negative, huge or inverted boxes, none or very many detections, unknown,
empty or odd ``frame_id`` s, stamps from the far future, zero or out of range, a camera with no
transform at the stamp; each frame with a ``CameraInfo`` of its own stamp (:func:`camera_info`),
good or bad (:data:`CAMERA_INFO_FAULTS`: zero/NaN/infinite K, P or R, wrong ``D`` lengths, NaN
``D``, unknown or fisheye distortion models, zero size). The two cameras
(:data:`STATIC_CAMERA` on ``/tf_static``, :data:`MOVING_CAMERA` on ``/tf`` at
:data:`MOVING_STAMP` only) are placed by :func:`_static_transform`.
"""

import math

#: The mapper's camera frames: one on /tf_static, one on /tf at a single stamp only.
STATIC_CAMERA, MOVING_CAMERA = 'fuzz_camera', 'fuzz_moving_camera'
MOVING_STAMP = (1_700_000_000, 0)
#: Mapper frame kind -> weight (each frame also carries a camera info of its stamp).
MAPPER_KINDS = {
    'good': 30, 'no_detections': 4, 'many_detections': 2, 'nan_boxes': 5, 'inf_boxes': 5,
    'negative_boxes': 4, 'huge_boxes': 4, 'inverted_boxes': 4, 'unknown_frame': 5,
    'empty_frame_id': 3, 'odd_frame_id': 3, 'no_transform_at_stamp': 5, 'far_future': 3,
    'zero_stamp': 2, 'odd_stamp': 3, 'bad_camera_info': 18,
}
#: Bad camera info kinds (a frame of kind ``bad_camera_info`` takes one).
CAMERA_INFO_FAULTS = ('zero_k', 'nan_k', 'inf_k', 'inf_cx', 'd_length_3', 'd_length_6',
                      'd_length_100', 'nan_d', 'unknown_model', 'equidistant', 'zero_size',
                      'nan_p', 'zero_fy', 'nan_r', 'huge_d')


def _stamp(msg_header, stamp):
    msg_header.stamp.sec, msg_header.stamp.nanosec = stamp


def camera_info(stamp, fault=None):
    """Return the fuzz camera's CameraInfo (640x480, fx = fy = 500) at ``stamp``, ``fault``-y.

    ``fault`` is one of :data:`CAMERA_INFO_FAULTS` or None (a good one).
    """
    from sensor_msgs.msg import CameraInfo
    nan, inf = math.nan, math.inf
    info = CameraInfo()
    _stamp(info.header, stamp)
    info.header.frame_id = STATIC_CAMERA
    info.width, info.height = 640, 480
    info.distortion_model = 'plumb_bob'
    d = [0.0] * 5
    k = [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]
    r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    p = [500.0, 0.0, 319.5, 0.0, 0.0, 500.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    if fault == 'zero_k':
        k = [0.0] * 9
    elif fault == 'nan_k':
        k = [nan] * 9
    elif fault == 'inf_k':
        k[0] = k[4] = inf
    elif fault == 'inf_cx':
        k[2] = p[2] = inf
    elif fault in ('d_length_3', 'd_length_6', 'd_length_100'):
        d = [0.01] * int(fault.rsplit('_', 1)[1])
    elif fault == 'nan_d':
        d = [nan] * 5
    elif fault == 'huge_d':
        d = [1e300] * 5
    elif fault == 'unknown_model':
        info.distortion_model = 'fuzzy_lens'
    elif fault == 'equidistant':
        info.distortion_model, d = 'equidistant', [0.1, 0.01, 0.0, 0.0]
    elif fault == 'zero_size':
        info.width = info.height = 0
    elif fault == 'nan_p':
        p = [nan] * 12
    elif fault == 'zero_fy':
        p[5] = 0.0
    elif fault == 'nan_r':
        r = [nan] * 9
    elif fault is not None:
        raise ValueError(f'fault: unknown {fault!r}')
    info.d, info.k, info.r, info.p = d, k, r, p
    return info


def detections(stamp, frame_id, boxes):
    """Return a Detection2DArray of ``boxes`` ((cx, cy, size_x, size_y) each)."""
    from vision_msgs.msg import Detection2D, Detection2DArray, ObjectHypothesisWithPose
    msg = Detection2DArray()
    _stamp(msg.header, stamp)
    msg.header.frame_id = frame_id
    for cx, cy, sx, sy in boxes:
        detection = Detection2D()
        detection.header = msg.header
        detection.bbox.center.position.x, detection.bbox.center.position.y = cx, cy
        detection.bbox.size_x, detection.bbox.size_y = sx, sy
        hypothesis = ObjectHypothesisWithPose()
        hypothesis.hypothesis.class_id, hypothesis.hypothesis.score = 'flower', 0.9
        detection.results.append(hypothesis)
        msg.detections.append(detection)
    return msg


def _good_boxes(rng, n):
    return [(rng.uniform(0, 639), rng.uniform(0, 479), rng.uniform(4, 30), rng.uniform(4, 30))
            for _ in range(n)]


def mapper_frame_of(kind, rng, stamp):
    """Return (stamp, frame_id, boxes, camera info fault) of one mapper frame of ``kind``."""
    nan, inf = math.nan, math.inf
    frame_id, fault = STATIC_CAMERA, None
    boxes = _good_boxes(rng, rng.randrange(1, 12))
    if kind == 'no_detections':
        boxes = []
    elif kind == 'many_detections':
        boxes = _good_boxes(rng, rng.randrange(1000, 4000))
    elif kind in ('nan_boxes', 'inf_boxes', 'negative_boxes', 'huge_boxes', 'inverted_boxes'):
        value = {'nan_boxes': lambda: nan, 'inf_boxes': lambda: rng.choice((inf, -inf)),
                 'negative_boxes': lambda: -rng.uniform(1, 1e6),
                 'huge_boxes': lambda: rng.choice((1e300, 1.7e308, 1e12))}.get(kind)
        for _ in range(rng.randrange(1, 4)):
            if kind == 'inverted_boxes':
                box = (rng.uniform(0, 639), rng.uniform(0, 479), -rng.uniform(1, 50),
                       rng.choice((0.0, -1.0, nan)))
            else:
                box = list(_good_boxes(rng, 1)[0])
                for index in rng.sample(range(4), rng.randrange(1, 5)):
                    box[index] = value()
            boxes.insert(rng.randrange(len(boxes) + 1), tuple(box))
    elif kind == 'unknown_frame':
        frame_id = rng.choice(('no_such_camera', 'camera', 'map_', 'fuzz_camera_2'))
    elif kind == 'empty_frame_id':
        frame_id = ''
    elif kind == 'odd_frame_id':
        frame_id = rng.choice(('/' + STATIC_CAMERA, STATIC_CAMERA + ' ', 'a' * 2000,
                               'caméra/optique', 'map', '\t', '..', 'a b'))
    elif kind == 'no_transform_at_stamp':
        frame_id = MOVING_CAMERA
    elif kind == 'far_future':
        stamp = (rng.randrange(2**30, 2**31 - 1), rng.randrange(10**9))
        frame_id = rng.choice((STATIC_CAMERA, MOVING_CAMERA))
    elif kind == 'zero_stamp':
        stamp = (0, 0)
    elif kind == 'odd_stamp':
        stamp = rng.choice(((stamp[0], 2**32 - 1), (-stamp[0], 0), (-1, 999_999_999),
                            (-2**31, 0)))
    elif kind == 'bad_camera_info':
        fault = rng.choice(CAMERA_INFO_FAULTS)
    elif kind != 'good':
        raise ValueError(f'kind: unknown {kind!r}')
    return stamp, frame_id, boxes, fault


def _static_transform(child, x, stamp):
    """Return map <- ``child``: a camera at (x, 0, 1.5) looking along +y (at the row)."""
    from geometry_msgs.msg import TransformStamped
    msg = TransformStamped()
    _stamp(msg.header, stamp)
    msg.header.frame_id, msg.child_frame_id = 'map', child
    msg.transform.translation.x, msg.transform.translation.z = float(x), 1.5
    # Optical axes: x right = +x, y down = -z, z forward = +y: a rotation of -90 deg about x.
    half = math.sqrt(0.5)
    msg.transform.rotation.x, msg.transform.rotation.w = -half, half
    return msg
