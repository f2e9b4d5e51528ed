"""The bloom mapper's messages on known cameras: the view a CameraInfo gives, a mapped frame."""

from flower_seg_ros import bloom_map_messages as messages
from flower_seg_ros import segmenter_messages
from flower_seg_ros.core.bloom_map.geometry import CameraView, Transform
from flower_seg_ros.core.bloom_map.mapper import BloomMapper
from flower_seg_ros.core.counting import FlowerInstance
from geometry_msgs.msg import TransformStamped
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header


def camera_info(width=640, height=480, d=(0.0,) * 5):
    info = CameraInfo(width=width, height=height, distortion_model='plumb_bob', d=list(d))
    info.k = [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [500.0, 0.0, 319.5, 0.0, 0.0, 500.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    return info


def test_camera_view_of_a_pinhole_is_its_image_less_the_margin():
    info = camera_info()
    view = messages.camera_view(messages.camera_model(info), info, margin=20)
    # Pixel 20 (its left edge at 19.5) to pixel 619 (right edge 619.5), centre 319.5, f 500.
    assert view.x_range == pytest.approx(((19.5 - 319.5) / 500, (619.5 - 319.5) / 500))
    assert view.y_range == pytest.approx(((19.5 - 239.5) / 500, (459.5 - 239.5) / 500))
    whole = messages.camera_view(messages.camera_model(info), info, margin=0)
    assert whole.x_range == pytest.approx((-0.64, 0.64))
    # A tiny image keeps a view: the margin shrinks to a quarter of its smaller side.
    small = camera_info(width=32, height=24)
    tiny = messages.camera_view(messages.camera_model(small), small, margin=20)
    assert tiny.x_range[0] < tiny.x_range[1] and tiny.y_range[0] < tiny.y_range[1]


def test_camera_view_of_a_distorted_lens_stays_inside_its_rectified_edges():
    # Barrel distortion: the rectified image's edges bulge outwards at the corners and are
    # pinched at the middle of each side; the view is the rectangle inside them.
    info = camera_info(d=(-0.3, 0.1, 0.0, 0.0, 0.0))
    model = messages.camera_model(info)
    view = messages.camera_view(model, info, margin=0)
    for u, v in [(-0.5, 239.5), (639.5, 239.5), (319.5, -0.5), (319.5, 479.5), (-0.5, -0.5)]:
        ray = model.projectPixelTo3dRay(model.rectifyPoint((u, v)))
        x, y = ray[0] / ray[2], ray[1] / ray[2]
        assert abs(x) >= min(-view.x_range[0], view.x_range[1]) - 1e-9 \
            or abs(y) >= min(-view.y_range[0], view.y_range[1]) - 1e-9
    # A point through the middle of the left edge is on or outside the view; one a little
    # inside it is in view.
    edge = model.projectPixelTo3dRay(model.rectifyPoint((-0.5, 239.5)))
    assert edge[0] / edge[2] <= view.x_range[0] + 1e-9
    inside = model.projectPixelTo3dRay(model.rectifyPoint((40.0, 239.5)))
    identity = Transform(np.eye(3), np.zeros(3))
    assert view.sees(identity, [np.asarray(inside) * 2.0]).tolist() == [True]


def test_mapper_frame_carries_the_view_into_the_map():
    info = camera_info()
    model = messages.camera_model(info)
    header = Header(frame_id='camera_optical_frame')
    header.stamp.sec = 7
    msg = segmenter_messages.detections_msg(
        header, [FlowerInstance(area=50, centroid=(239.5, 319.5), bbox=(235, 315, 245, 325))],
        [0.9])
    stamped = TransformStamped()     # the optical axis along map +y (x right, y down)
    stamped.transform.rotation.x = -np.sqrt(0.5)
    stamped.transform.rotation.w = np.sqrt(0.5)
    frame = messages.mapper_frame(msg, model, info, stamped)
    assert frame.key == (7, 0, 'camera_optical_frame') and frame.depths is None
    assert isinstance(frame.view, CameraView) and frame.depth_error == ''
    np.testing.assert_allclose(frame.rays, [[0.0, 0.0, 1.0]], atol=1e-9)
    mapper = BloomMapper(row_offset=2.0)
    update = frame.add_to(mapper)
    assert update.new == 1
    # The frame's view holds its one flower: seen in the one frame that had it in view.
    assert mapper.landmarks.views().tolist() == [1]
