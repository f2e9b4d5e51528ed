"""The bloom map's ROS-free core on known scenes: transforms, rays, association, mapper, depth.

Trees files: test_bloom_map_trees.py; scores against the truth: test_bloom_map_scoring.py.
"""

import json
import math

from flower_seg_ros.core.bloom_map.association import LandmarkMap
from flower_seg_ros.core.bloom_map.depth import detection_depths
from flower_seg_ros.core.bloom_map.geometry import (CameraView, FrameView, OffsetPlane,
                                                    ray_plane, RowPlanes, Transform)
from flower_seg_ros.core.bloom_map.mapper import BloomMapper
from flower_seg_ros.core.bloom_map.trees import Tree, trees_along_row
import numpy as np
import pytest

#: Optical frame (z forward, x right, y down) of a camera looking along map +y, z up.
LOOK_PLUS_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def camera_at(x, y=0.0, z=1.5, rotation=LOOK_PLUS_Y):
    return Transform(rotation, np.array([x, y, z]))


def rays_to(camera, points):
    """Return the optical-frame rays from ``camera`` to map ``points`` (unnormalised)."""
    return camera.inverse().apply(points)


def rotation_about(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    q = np.concatenate([axis * math.sin(angle / 2), [math.cos(angle / 2)]])
    return Transform.from_quaternion([0, 0, 0], q).rotation


# ----------------------------------------------------------------- geometry

def test_from_quaternion_known_rotations():
    quarter_z = Transform.from_quaternion([1, 2, 3], [0, 0, math.sin(math.pi / 4),
                                                      math.cos(math.pi / 4)])
    np.testing.assert_allclose(quarter_z.apply([1.0, 0.0, 0.0]), [1.0, 3.0, 3.0], atol=1e-12)
    # Not normalised: the same rotation.
    scaled = Transform.from_quaternion([0, 0, 0], [0, 0, 2.0, 2.0])
    np.testing.assert_allclose(scaled.rotation, quarter_z.rotation, atol=1e-12)
    np.testing.assert_allclose(Transform.from_quaternion([0, 0, 0], [0, 0, 0, 1]).rotation,
                               np.eye(3))
    with pytest.raises(ValueError, match='quaternion'):
        Transform.from_quaternion([0, 0, 0], [0, 0, 0, 0])
    with pytest.raises(ValueError, match='quaternion'):
        Transform.from_quaternion([0, 0, 0], [0, 0, math.nan, 1])


@pytest.mark.parametrize('quaternion', [
    (0, 0, 0, 1), (1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0),          # 180° about an axis
    (1, 1, 0, 0), (1, -1, 0, 0), (0, 1, -1, 0), (1, -1, 1, 0),       # 180°, mixed signs
    (-0.5, 0.5, -0.5, 0.5), (0.3, -0.2, 0.5, 0.01), (0.01, 0.02, -0.03, -0.99)])
def test_quaternion_round_trip(quaternion):
    q = np.asarray(quaternion, float) / np.linalg.norm(quaternion)
    transform = Transform.from_quaternion([0.5, -1, 2], q)
    back = transform.quaternion()
    assert back[3] >= 0 and np.linalg.norm(back) == pytest.approx(1.0)
    np.testing.assert_allclose(back, q if q[3] >= 0 else -q, atol=1e-9)
    np.testing.assert_allclose(Transform.from_quaternion([0, 0, 0], back).rotation,
                               transform.rotation, atol=1e-9)


def test_quaternion_round_trip_random_rotations():
    rng = np.random.default_rng(3)
    for q in rng.standard_normal((200, 4)):
        rotation = Transform.from_quaternion([0, 0, 0], q).rotation
        back = Transform.from_quaternion([0, 0, 0], Transform(rotation, np.zeros(3)).quaternion())
        np.testing.assert_allclose(back.rotation, rotation, atol=1e-9)


def test_compose_and_inverse():
    a = Transform(rotation_about([0, 0, 1], 0.7), np.array([1.0, 2.0, 0.5]))
    b = Transform(rotation_about([1, 1, 0], -1.2), np.array([-0.3, 0.0, 2.0]))
    points = np.random.default_rng(0).uniform(-5, 5, (10, 3))
    np.testing.assert_allclose((a @ b).apply(points), a.apply(b.apply(points)), atol=1e-12)
    identity = a @ a.inverse()
    np.testing.assert_allclose(identity.rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(identity.translation, 0.0, atol=1e-12)
    np.testing.assert_allclose(a.inverse().apply(a.apply(points)), points, atol=1e-12)
    # rotate() turns directions and ignores the translation.
    np.testing.assert_allclose(a.rotate([[1.0, 0, 0]]), a.apply([[1.0, 0, 0]]) - a.translation,
                               atol=1e-12)
    assert a.apply([1.0, 0.0, 0.0]).shape == (3,)


def test_ray_plane_hits_misses_and_behind():
    origin = np.array([0.0, 0.0, 1.0])
    directions = np.array([[0, 1, 0], [1, 1, 0] / np.sqrt(2), [1, 0, 0], [0, -1, 0]])
    distance, hits = ray_plane(origin, directions, [0, 2, 0], [0, 1, 0])
    np.testing.assert_allclose(distance[:2], [2.0, 2 * np.sqrt(2)])
    np.testing.assert_allclose(hits[:2], [[0, 2, 1], [2, 2, 1]], atol=1e-12)
    assert np.isinf(distance[2])   # parallel
    assert np.isinf(distance[3])   # the plane is behind


def test_offset_plane_at_its_range_whatever_the_heading():
    plane = OffsetPlane(1.5)
    for heading in (0.0, 0.8, math.pi):
        pose = Transform(rotation_about([0, 0, 1], heading) @ LOOK_PLUS_Y,
                         np.array([3.0, -1.0, 1.2]))
        rays = np.array([[0, 0, 1], [0.3, -0.2, 1], [-0.5, 0.4, 1]])
        points, hit = plane.project(pose, rays)
        assert hit.all()
        axis = pose.rotation[:, 2]
        np.testing.assert_allclose((points - pose.translation) @ axis, 1.5, atol=1e-9)
        # On the rays: the points are along each ray's map direction.
        directions = pose.rotate(rays)
        along = points - pose.translation
        np.testing.assert_allclose(np.cross(along, directions), 0.0, atol=1e-9)
    # A ray pointing backwards never meets the canopy.
    _, hit = plane.project(camera_at(0.0), np.array([[0, 0, -1.0]]))
    assert not hit.any()
    # A camera looking straight down has no canopy in front.
    down = Transform(np.diag([1.0, -1.0, -1.0]), np.zeros(3))
    _, hit = plane.project(down, np.array([[0, 0, 1.0]]))
    assert not hit.any()
    for bad in (0, -1, math.inf, math.nan):
        with pytest.raises(ValueError, match='row_offset'):
            OffsetPlane(bad)


def test_row_planes_project_onto_the_row_in_view():
    trees = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
    planes = RowPlanes(trees)
    camera = camera_at(1.0)
    targets = np.array([[1.0, 1.5, 1.5], [2.5, 1.5, 2.0], [-0.5, 1.5, 1.0]])
    points, hit = planes.project(camera, rays_to(camera, targets))
    assert hit.all()
    np.testing.assert_allclose(points, targets, atol=1e-9)
    # Beyond the row's extent (its end trunks + 1 m): no hit.
    _, hit = planes.project(camera, rays_to(camera, np.array([[5.5, 1.5, 1.5]])))
    assert not hit.any()
    with pytest.raises(ValueError, match='one tree'):
        RowPlanes([Tree('1', 'a', 0.0, 0.0)])


def test_row_planes_first_row_a_ray_meets_within_its_extent():
    # Row A at y = 1.5 (x 0..3, margin 1 m), row B behind it at y = 3 (x 0..9).
    trees = (trees_along_row((0.0, 1.5), 0.0, 1.5, 3, row_id='A')
             + trees_along_row((0.0, 3.0), 0.0, 3.0, 4, row_id='B', first_id=10))
    planes = RowPlanes(trees)
    camera = camera_at(0.0, z=1.0)
    rays = rays_to(camera, np.array([[1.0, 1.5, 1.0],      # row A
                                     [3.0, 1.0, 1.0],      # meets A at x = 4.5 (beyond): B
                                     [-3.0, 1.0, 1.0]]))   # beyond both rows' extents
    points, hit = planes.project(camera, rays)
    np.testing.assert_array_equal(hit, [True, True, False])
    np.testing.assert_allclose(points[0], [1.0, 1.5, 1.0], atol=1e-9)
    np.testing.assert_allclose(points[1], [9.0, 3.0, 1.0], atol=1e-9)
    # A camera between the rows looking at B (-y rotated to +y is B's side) maps onto B.
    between = camera_at(2.0, y=2.0)
    points, hit = planes.project(between, rays_to(between, np.array([[2.0, 3.0, 1.5]])))
    assert hit.all()
    np.testing.assert_allclose(points[0], [2.0, 3.0, 1.5], atol=1e-9)
    # ... and turned around, onto A.
    back = camera_at(2.0, y=2.0, rotation=rotation_about([0, 0, 1], math.pi) @ LOOK_PLUS_Y)
    points, hit = planes.project(back, rays_to(back, np.array([[2.0, 1.5, 1.5]])))
    assert hit.all()
    np.testing.assert_allclose(points[0], [2.0, 1.5, 1.5], atol=1e-9)


# ----------------------------------------------------------------- association

def test_landmarks_gated_one_to_one():
    landmarks = LandmarkMap(gate=0.05)
    first = np.array([[0.0, 1.5, 1.0], [0.2, 1.5, 1.0], [1.0, 1.5, 1.0]])
    update = landmarks.integrate((0, 0, 'cam'), first)
    assert (update.observations, update.matched, update.new) == (3, 0, 3)
    # The same flowers a little off, plus one new flower and one beyond the gate.
    second = np.array([[0.01, 1.5, 1.0], [0.21, 1.51, 1.0], [0.5, 1.5, 1.0], [1.08, 1.5, 1.0]])
    update = landmarks.integrate((1, 0, 'cam'), second)
    assert (update.matched, update.new, update.replaced) == (2, 2, False)
    assert len(landmarks) == 5 and landmarks.frames == 2
    positions, counts = landmarks.positions()
    assert sorted(counts.tolist()) == [1, 1, 1, 2, 2]
    np.testing.assert_allclose(positions[0], [0.005, 1.5, 1.0])
    # min_observations keeps the landmarks seen twice.
    positions, counts = landmarks.positions(min_observations=2)
    assert len(positions) == 2 and (counts == 2).all()
    # Two detections of one frame near one landmark never merge: one joins, one is new.
    update = landmarks.integrate((2, 0, 'cam'), [[1.0, 1.5, 1.01], [1.0, 1.5, 0.99]])
    assert (update.matched, update.new) == (1, 1)


def test_landmarks_assignment_is_minimum_cost():
    landmarks = LandmarkMap(gate=0.05)
    landmarks.integrate(('a',), [[0.0, 0.0, 0.0], [0.06, 0.0, 0.0]])
    # Greedy nearest-first would give the first point to landmark 1 (0.02 away) and leave
    # the second (0.04 from landmark 1, 0.1 from landmark 0) new; the assignment matches both.
    update = landmarks.integrate(('b',), [[0.04, 0.0, 0.0], [0.1, 0.0, 0.0]])
    assert (update.matched, update.new) == (2, 0)
    assert len(landmarks) == 2


def test_landmarks_frame_given_again_replaces_it():
    landmarks = LandmarkMap(gate=0.05)
    landmarks.integrate((0, 0, 'cam'), [[0.0, 1.5, 1.0], [1.0, 1.5, 1.0]])
    landmarks.integrate((1, 0, 'cam'), [[0.0, 1.5, 1.0], [2.0, 1.5, 1.0]])
    assert len(landmarks) == 3
    # Frame 1 again with one flower fewer: the landmark only it held goes, nothing doubles.
    update = landmarks.integrate((1, 0, 'cam'), [[0.01, 1.5, 1.0]])
    assert update.replaced and update.removed == 1
    assert (update.matched, update.new) == (1, 0)
    assert len(landmarks) == 2 and landmarks.frames == 2
    positions, counts = landmarks.positions()
    order = np.argsort(positions[:, 0])
    np.testing.assert_allclose(positions[order, 0], [0.005, 1.0])
    assert counts[order].tolist() == [2, 1]
    assert (1, 0, 'cam') in landmarks and [1, 0, 'cam'] in landmarks
    assert (9, 0, 'cam') not in landmarks
    # Replaced by an empty frame: its landmarks that others saw stay.
    update = landmarks.integrate((1, 0, 'cam'), np.zeros((0, 3)))
    assert update.removed == 0 and len(landmarks) == 2
    update = landmarks.integrate((0, 0, 'cam'), np.zeros((0, 3)))
    assert update.removed == 2 and len(landmarks) == 0
    assert landmarks.positions()[0].shape == (0, 3)


def test_landmarks_reject_bad_input():
    for gate in (0, -0.1, math.nan):
        with pytest.raises(ValueError, match='gate'):
            LandmarkMap(gate)
    with pytest.raises(ValueError, match='finite'):
        LandmarkMap().integrate(('a',), [[0.0, math.nan, 0.0]])


def test_landmarks_state_round_trip():
    rng = np.random.default_rng(1)
    flowers = rng.uniform(0, 3, (20, 3))
    landmarks = LandmarkMap(gate=0.05)
    for frame in range(4):
        seen = flowers[frame * 3:frame * 3 + 10] + rng.normal(0, 0.005, (10, 3))
        landmarks.integrate((frame, 500, 'cam'), seen)
    landmarks.integrate((1, 500, 'cam'), flowers[3:8])     # a replaced frame
    state = json.loads(json.dumps(landmarks.state()))
    again = LandmarkMap.from_state(state)
    assert again.gate == landmarks.gate and again.frames == landmarks.frames
    assert len(again) == len(landmarks)
    for a, b in zip(landmarks.positions(), again.positions()):
        np.testing.assert_allclose(a, b, atol=1e-5)
    assert (2, 500, 'cam') in again
    # The rebuilt map goes on as the original would.
    extra = flowers[15:20] + 0.001
    assert again.integrate((9, 0, 'cam'), extra) == landmarks.integrate((9, 0, 'cam'), extra)
    assert LandmarkMap.from_state(state, gate=0.2).gate == 0.2
    state['frames'][0]['landmarks'] = state['frames'][0]['landmarks'][:-1]
    with pytest.raises(ValueError, match='do not match'):
        LandmarkMap.from_state(state)


# ----------------------------------------------------------------- mapper

#: Flowers on the canopy plane through the trunks (y = 1.5), around three trees.
FLOWERS = np.array([[-0.3, 1.5, 1.2], [0.2, 1.5, 1.8], [0.4, 1.5, 1.0],      # tree 1
                    [1.3, 1.5, 1.5], [1.7, 1.5, 2.1],                        # tree 2
                    [2.8, 1.5, 1.1], [3.1, 1.5, 1.6], [3.3, 1.5, 2.0], [3.05, 1.5, 1.3]])
PER_TREE = [3, 2, 4]


def drive(mapper, flowers=FLOWERS, xs=np.arange(-0.5, 3.6, 0.5), view=1.5, noise=0.0,
          seed=0):
    """Add a frame per camera x (looking at +y) seeing the flowers within ``view`` m."""
    rng = np.random.default_rng(seed)
    for i, x in enumerate(xs):
        camera = camera_at(float(x))
        seen = flowers[np.abs(flowers[:, 0] - x) < view / 2]
        rays = rays_to(camera, seen) + rng.normal(0, noise, (len(seen), 3))
        mapper.add_frame((100 + i, 0, 'camera'), camera, rays)


@pytest.mark.parametrize('use_row_planes', [True, False])
def test_mapper_counts_known_flowers_once_per_tree(use_row_planes):
    trees = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
    mapper = BloomMapper(trees, row_offset=1.5, use_row_planes=use_row_planes)
    drive(mapper, noise=0.002)
    positions, observations = mapper.landmark_positions()
    assert len(positions) == len(FLOWERS)
    assert (observations >= 2).all()          # each flower in several frames, one landmark
    order = np.lexsort(positions.T[::-1])
    np.testing.assert_allclose(positions[order], FLOWERS[np.lexsort(FLOWERS.T[::-1])],
                               atol=0.01)
    counts, unassigned = mapper.tree_counts()
    assert counts.tolist() == PER_TREE and unassigned == 0
    assert mapper.rejected == 0


def test_mapper_frame_given_again_and_rays_that_miss():
    trees = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
    mapper = BloomMapper(trees)
    camera = camera_at(0.0)
    rays = rays_to(camera, FLOWERS[:3])
    mapper.add_frame((1, 0, 'camera'), camera, rays)
    update = mapper.add_frame([1, 0, 'camera'], camera, rays[:2])
    # Only that frame held its three landmarks: they go, and its two flowers start again.
    assert update.replaced and (update.removed, update.new) == (3, 2)
    assert mapper.tree_counts()[0].tolist() == [2, 0, 0]
    # A ray looking backwards or far beyond the row meets no canopy.
    update = mapper.add_frame((2, 0, 'camera'), camera, [[0, 0, -1.0], [1.0, 0, 0.01]])
    assert update.observations == 0 and mapper.rejected == 2
    # Among rays that meet it, the update says which detections are in the map: the frame's
    # landmarks are theirs, in order (the first flower's, then a new one for the third).
    update = mapper.add_frame((3, 0, 'camera'), camera, [rays[0], [0, 0, -1.0], rays[2]])
    assert update.placed.tolist() == [True, False, True] and mapper.rejected == 3
    assert (update.matched, update.new) == (1, 1)
    landmarks = mapper.landmarks.frame_landmarks((3, 0, 'camera'))
    assert len(landmarks) == 2
    assert landmarks[0] == mapper.landmarks.frame_landmarks((1, 0, 'camera'))[0]


def test_mapper_min_observations_and_max_tree_distance():
    trees = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
    mapper = BloomMapper(trees, min_observations=2, max_tree_distance=0.25)
    drive(mapper, xs=[-0.5, 0.0, 0.5, 3.5], view=1.0)
    # Seen twice: the flowers at x -0.3, 0.2 and 0.4 (tree 3's only by the frame at 3.5);
    # of those, only the one at 0.2 is within 0.25 m of a trunk.
    positions, observations = mapper.landmark_positions()
    np.testing.assert_allclose(np.sort(positions[:, 0]), [-0.3, 0.2, 0.4], atol=1e-9)
    assert (observations == 2).all()
    assert len(mapper.landmarks) == 6
    counts, unassigned = mapper.tree_counts()
    assert counts.tolist() == [1, 0, 0] and unassigned == 2
    with pytest.raises(ValueError, match='min_observations'):
        BloomMapper(trees, min_observations=0)


def test_mapper_without_trees_counts_landmarks_only():
    mapper = BloomMapper(row_offset=1.5)
    drive(mapper)
    counts, unassigned = mapper.tree_counts()
    assert counts.shape == (0,) and unassigned == len(FLOWERS)


def test_density_grid_cell_counts():
    trees = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
    mapper = BloomMapper(trees)
    drive(mapper)
    grid = mapper.density_grid(resolution=0.5, margin=1.0)
    assert grid.resolution == 0.5
    assert grid.counts.sum() == len(FLOWERS)
    # Every flower in its cell, the cells from the grid's origin.
    expected = np.zeros_like(grid.counts)
    for x, y, _ in FLOWERS:
        column = int(math.floor((x - grid.origin[0]) / 0.5))
        row = int(math.floor((y - grid.origin[1]) / 0.5))
        expected[row, column] += 1
    np.testing.assert_array_equal(grid.counts, expected)
    # The grid spans the trees and flowers with the margin: origin at or below min - margin.
    assert grid.origin[0] <= -0.3 - 1.0 and grid.origin[0] > -0.3 - 1.5
    assert grid.origin[1] <= 1.5 - 1.0
    assert grid.origin[0] + grid.counts.shape[1] * 0.5 >= 3.3 + 1.0
    assert grid.origin[1] + grid.counts.shape[0] * 0.5 >= 1.5 + 1.0
    # The cells of tree 3 (x 2.8 .. 3.3) hold its four flowers.
    columns = slice(int((2.5 - grid.origin[0]) / 0.5), int((3.5 - grid.origin[0]) / 0.5))
    assert grid.counts[:, columns].sum() == 4
    empty = BloomMapper().density_grid()
    assert empty.counts.sum() == 0 and empty.counts.size >= 1


#: What the cameras of :func:`drive` see of the canopy 1.5 m in front: x within 0.75 m.
VIEW = CameraView((-0.5, 0.5), (-1.0, 1.0))


def test_camera_view_sees_what_is_in_front_within_its_ranges():
    camera = camera_at(0.0)
    view = CameraView((-0.5, 0.5), (-0.4, 0.3))
    points = [[0.0, 1.5, 1.5],        # on the optical axis
              [0.74, 1.5, 1.5],       # x / z = 0.493
              [0.76, 1.5, 1.5],       # 0.507: beyond the right edge
              [0.0, -1.5, 1.5],       # behind the camera
              [0.0, 1.5, 2.11],       # up 0.61 m: y / z = -0.407, above the top
              [0.0, 1.5, 1.06]]       # down 0.44 m: y / z = 0.293
    assert view.sees(camera, points).tolist() == [True, True, False, False, False, True]
    frame_view = FrameView(camera, view)
    again = FrameView.from_state(frame_view.state())
    assert again.sees(points).tolist() == frame_view.sees(points).tolist()
    with pytest.raises(ValueError, match='x_range'):
        CameraView((0.5, -0.5), (-1.0, 1.0))
    with pytest.raises(ValueError, match='16 finite'):
        FrameView.from_state([0.0] * 15)


def drive_with_piece(mapper, piece=(0.3, 1.5, 1.2), in_frame=2):
    """:func:`drive` with views, and a piece of a flower seen by frame ``in_frame`` alone.

    The piece is 0.1 m from tree 1's flower at x 0.2 (beyond the gate): the frames at x 0, 0.5
    and 1.0 have it in view.
    """
    for i, x in enumerate(np.arange(-0.5, 3.6, 0.5)):
        camera = camera_at(float(x))
        seen = FLOWERS[np.abs(FLOWERS[:, 0] - x) < 0.75]
        if i == in_frame:
            seen = np.vstack([seen, piece])
        mapper.add_frame((100 + i, 0, 'camera'), camera, rays_to(camera, seen), view=VIEW)


def test_a_piece_seen_in_few_of_the_frames_viewing_it_counts_as_that_share():
    trees = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
    mapper = BloomMapper(trees)
    drive_with_piece(mapper)
    positions, observations = mapper.landmark_positions()
    assert len(positions) == len(FLOWERS) + 1
    views = mapper.landmarks.views()
    piece = int(np.argmin(np.linalg.norm(positions - [0.3, 1.5, 1.2], axis=1)))
    assert (observations[piece], views[piece]) == (1, 3)
    # Every flower is seen by every frame that has it in view: support 1.
    flowers = np.arange(len(positions)) != piece
    np.testing.assert_array_equal(views[flowers], observations[flowers])
    weights = mapper.landmark_weights()
    assert weights[piece] == pytest.approx(1 / 3) and (weights[flowers] == 1.0).all()
    counts, unassigned = mapper.tree_counts()
    assert counts.tolist() == PER_TREE and unassigned == 0
    assert mapper.density_grid().counts.sum() == pytest.approx(len(FLOWERS) + 1 / 3)
    # min_support 0 counts every landmark as one, as frames without a view do.
    plain = BloomMapper(trees, min_support=0.0)
    drive_with_piece(plain)
    assert plain.tree_counts()[0].tolist() == [4, 2, 4]
    unviewed = BloomMapper(trees)
    drive(unviewed)
    unviewed.add_frame((102, 0, 'camera'), camera_at(0.5),
                       rays_to(camera_at(0.5), np.vstack([FLOWERS[:3], [0.3, 1.5, 1.2]])))
    assert unviewed.tree_counts()[0].tolist() == [4, 2, 4]
    with pytest.raises(ValueError, match='min_support'):
        BloomMapper(trees, min_support=1.5)
    with pytest.raises(TypeError, match='CameraView'):
        mapper.add_frame((1, 0, 'camera'), camera_at(0.0), [[0.0, 0.0, 1.0]],
                         view=(-0.5, 0.5))


def test_a_piece_seen_in_half_its_views_counts_whole():
    trees = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
    mapper = BloomMapper(trees)
    drive_with_piece(mapper)
    # A second frame sees the piece (frame 3, the camera at 1.0): 2 of 3, a flower.
    camera = camera_at(1.0)
    seen = np.vstack([FLOWERS[np.abs(FLOWERS[:, 0] - 1.0) < 0.75], [0.3, 1.5, 1.2]])
    mapper.add_frame((103, 0, 'camera'), camera, rays_to(camera, seen), view=VIEW)
    assert mapper.tree_counts()[0].tolist() == [4, 2, 4]
    # The frame given again without the piece: replaced, the piece back to 1 of 3.
    mapper.add_frame((103, 0, 'camera'), camera, rays_to(camera, seen[:-1]), view=VIEW)
    assert mapper.tree_counts()[0].tolist() == PER_TREE
    positions, _ = mapper.landmark_positions()
    piece = int(np.argmin(np.linalg.norm(positions - [0.3, 1.5, 1.2], axis=1)))
    assert mapper.landmarks.views()[piece] == 3
    # Given again changed and without a view: that frame no longer counts as a view.
    mapper.add_frame((103, 0, 'camera'), camera, rays_to(camera, seen[:-2]))
    assert mapper.landmarks.views()[piece] == 2


def test_weights_are_worked_out_once_per_change_of_the_map(tmp_path, monkeypatch):
    trees = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
    mapper = BloomMapper(trees)
    drive_with_piece(mapper)
    calls = []
    views = LandmarkMap.views
    monkeypatch.setattr(LandmarkMap, 'views', lambda self, *a: calls.append(1) or views(self, *a))
    counts = mapper.tree_counts()[0].tolist()
    grid = mapper.density_grid().counts.sum()
    assert mapper.tree_counts()[0].tolist() == counts == PER_TREE and len(calls) == 1
    assert grid == pytest.approx(len(FLOWERS) + 1 / 3)
    # A frame given again unchanged changes nothing; one more frame, the map again.
    camera = camera_at(0.0)
    seen = FLOWERS[np.abs(FLOWERS[:, 0]) < 0.75]
    mapper.add_frame((101, 0, 'camera'), camera, rays_to(camera, seen), view=VIEW)
    mapper.tree_counts()
    assert len(calls) == 1
    mapper.add_frame((200, 0, 'camera'), camera, rays_to(camera, seen), view=VIEW)
    assert mapper.tree_counts()[0].tolist() == PER_TREE and len(calls) == 2
    # So do another min_support and a reloaded map.
    mapper.min_support = 0.0
    assert mapper.tree_counts()[0].tolist() == [4, 2, 4]
    mapper.min_support = 0.5
    mapper.save(tmp_path / 'map_state.json')
    mapper.load(tmp_path / 'map_state.json')
    assert mapper.tree_counts()[0].tolist() == PER_TREE and len(calls) == 3


def test_views_survive_sealing_the_state_file_and_the_journal(tmp_path):
    trees = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
    held = BloomMapper(trees, keep_frames=None)
    drive_with_piece(held)
    # Three frames held: the oldest six sealed, their views folded into the landmarks.
    sealed = BloomMapper(trees, keep_frames=3)
    drive_with_piece(sealed)
    assert sealed.landmarks.held_frames == 3
    np.testing.assert_array_equal(sealed.landmarks.views(), held.landmarks.views())
    path = tmp_path / 'map_state.json'
    sealed.save(path)
    assert json.loads(path.read_text())['version'] == 3
    loaded = BloomMapper(trees, keep_frames=3)
    loaded.load(path)
    np.testing.assert_array_equal(loaded.landmarks.views(), held.landmarks.views())
    np.testing.assert_allclose(loaded.landmark_weights(), held.landmark_weights())
    # A mapper killed after journaling its frames, without a snapshot, has them back.
    journaled = BloomMapper(trees, keep_frames=None)
    journaled.start_journal(tmp_path / 'killed.json')
    drive_with_piece(journaled)
    replayed = BloomMapper(trees, keep_frames=None)
    report = replayed.load(tmp_path / 'killed.json')
    assert report.journal_frames == 9
    np.testing.assert_array_equal(replayed.landmarks.views(), held.landmarks.views())
    assert replayed.tree_counts()[0].tolist() == PER_TREE


def test_mapper_save_load_round_trip(tmp_path):
    trees = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
    mapper = BloomMapper(trees)
    drive(mapper, noise=0.002)
    mapper.add_frame((999, 0, 'camera'), camera_at(0.0), [[0, 0, -1.0]])   # one rejected
    path = tmp_path / 'map_state.json'
    mapper.save(path)
    assert not list(tmp_path.glob('*.tmp'))
    loaded = BloomMapper(trees)
    loaded.load(path)
    assert loaded.rejected == 1
    assert loaded.landmarks.frames == mapper.landmarks.frames
    assert loaded.tree_counts()[0].tolist() == PER_TREE
    np.testing.assert_allclose(loaded.landmark_positions()[0], mapper.landmark_positions()[0],
                               atol=1e-5)
    # The loaded mapper knows its frames: one given again replaces, not adds.
    assert (100, 0, 'camera') in loaded.landmarks
    drive(loaded, noise=0.002)
    assert loaded.tree_counts()[0].tolist() == PER_TREE
    assert loaded.landmarks.frames == mapper.landmarks.frames


@pytest.mark.parametrize('text', ['{"version": 1, "map": {"gate": 0.05, "fram',   # cut short
                                  '[]', '"state"', '{"version": 1}', '{"version": 99, "map": {}}',
                                  '{"version": 1, "map": {"gate": 0.05, "landmarks": 1, '
                                  '"frames": [{"key": [1], "landmarks": [4], '
                                  '"points": [[0, 0, 0]]}]}}', ''])
def test_mapper_load_corrupt_state_is_a_value_error(tmp_path, text):
    path = tmp_path / 'map_state.json'
    path.write_text(text, encoding='utf-8')
    mapper = BloomMapper()
    drive(mapper)
    before = mapper.landmarks.frames
    with pytest.raises(ValueError, match='mapper state .*map_state.json.*cannot be loaded'):
        mapper.load(path)
    assert mapper.landmarks.frames == before          # the mapper is left as it was


def test_mapper_load_missing_file(tmp_path):
    with pytest.raises(ValueError, match='cannot be loaded'):
        BloomMapper().load(tmp_path / 'none.json')


# ----------------------------------------------------------------- depth

def test_detection_depths_median_of_the_central_half():
    depth = np.full((20, 20), 9.0)              # the box's outer quarter: must not count
    depth[6:10, 6:10] = 1.0 + 0.01 * np.arange(4)[None, :] + 0.1 * np.arange(4)[:, None]
    # Box rows/columns 4..11: its central half is rows/columns 6..9.
    got = detection_depths(depth, [(4, 4, 12, 12)])
    assert got.shape == (1,) and got[0] == pytest.approx(np.median(depth[6:10, 6:10]))
    # A constant plane: its depth, whatever the box.
    flat = np.full((30, 40), 2.5, np.float32)
    np.testing.assert_allclose(detection_depths(flat, [(0, 0, 30, 40), (3, 7, 4, 8),
                                                       (10, 10, 12.5, 17.2)]), 2.5)
    # A one-pixel box: that pixel; a 2x2 box: its first pixel, the one whose centre is in
    # the central half [y0 + 0.5, y1 - 0.5).
    ramp = np.arange(400, dtype=float).reshape(20, 20) + 1
    assert detection_depths(ramp, [(3, 5, 4, 6)])[0] == ramp[3, 5]
    assert detection_depths(ramp, [(3, 5, 5, 7)])[0] == ramp[3, 5]
    assert detection_depths(ramp, np.zeros((0, 4))).shape == (0,)


def test_detection_depths_uses_the_valid_pixels_only():
    depth = np.full((20, 20), 1.5)
    depth[6:10, 6:8] = [[0.0, np.nan], [np.inf, -np.inf], [0.0, 0.0], [np.nan, np.nan]]
    depth[6:10, 8:10] = [[1.0, 1.1], [1.2, 1.3], [1.4, 1.5], [1.6, 1.7]]
    # The box's central half (rows, columns 6..9): half without depth, half 1.0 .. 1.7.
    assert detection_depths(depth, [(4, 4, 12, 12)])[0] == pytest.approx(1.35)
    # None valid: NaN; a box outside the image or empty: NaN.
    depth[:, :] = np.nan
    depth[0, 0] = 0.0
    got = detection_depths(depth, [(4, 4, 12, 12), (0, 0, 1, 1), (30, 30, 40, 40), (5, 5, 5, 9)])
    assert np.isnan(got).all()
    with pytest.raises(ValueError, match='depth'):
        detection_depths(np.zeros(5), [(0, 0, 1, 1)])


def test_detection_depths_scales_boxes_to_another_size():
    # The depth image at half the camera image's size, each pixel's depth its column's.
    depth = np.tile(np.arange(16, dtype=float) + 1, (10, 1))
    # Camera box columns 8..15 = depth columns 4..7: central half 5, 6 (depths 6, 7).
    got = detection_depths(depth, [(4, 8, 12, 16)], image_shape=(20, 32))
    assert got[0] == pytest.approx(6.5)
    # The same box in the depth image's own pixels (no image_shape): columns 8..15 there.
    assert detection_depths(depth, [(4, 8, 12, 16)])[0] == pytest.approx(12.5)
    with pytest.raises(ValueError, match='image_shape'):
        detection_depths(depth, [(4, 8, 12, 16)], image_shape=(0, 32))


#: A 160x120 pinhole camera (pixel-centre convention).
FOCAL, CX, CY = 100.0, 79.5, 59.5


def tilted_plane_depth(width=160, height=120):
    """Return the depth image of the plane map y = 1.2 + 0.2 x seen by ``camera_at(0.0)``.

    The camera's optical z is map y and its optical x map x: a pixel's ray (x', y', 1) meets
    the plane at optical depth t = 1.2 / (1 - 0.2 x').
    """
    x = (np.arange(width) - CX) / FOCAL
    return np.tile(1.2 / (1.0 - 0.2 * x), (height, 1))


def test_mapper_places_flowers_at_the_depth_of_a_known_plane():
    camera = camera_at(0.0)
    xs = np.array([-0.3, -0.1, 0.0, 0.15, 0.35])
    flowers = np.stack([xs, 1.2 + 0.2 * xs, [1.3, 1.6, 1.5, 1.2, 1.75]], axis=1)
    optical = camera.inverse().apply(flowers)
    u = FOCAL * optical[:, 0] / optical[:, 2] + CX
    v = FOCAL * optical[:, 1] / optical[:, 2] + CY
    # 9x9 pixel boxes centred on the flowers (edges at the pixel-centre coordinate + 0.5).
    boxes = np.stack([v + 0.5 - 4.5, u + 0.5 - 4.5, v + 0.5 + 4.5, u + 0.5 + 4.5], axis=1)
    depths = detection_depths(tilted_plane_depth(), boxes)
    np.testing.assert_allclose(depths, optical[:, 2], atol=0.003)
    rays = np.stack([(u - CX) / FOCAL, (v - CY) / FOCAL, np.ones(len(u))], axis=1)
    rays *= np.array([0.5, 2.0, 3.0, 1.0, 7.0])[:, None]     # any length
    # The canopy (the trunks' row plane) is at y = 1.5: the depths put them on the tilted one.
    mapper = BloomMapper(trees_along_row((0.0, 1.5), 0.0, 1.5, 3))
    update = mapper.add_frame((1, 0, 'camera'), camera, rays, depths)
    assert update.new == 5 and mapper.depth_placed == 5 and mapper.rejected == 0
    positions, _ = mapper.landmark_positions()
    order = np.argsort(positions[:, 0])
    np.testing.assert_allclose(positions[order], flowers, atol=0.005)
    # Exactly the depth given: the camera-frame point ray / ray_z * depth.
    exact = BloomMapper(row_offset=1.5)
    exact.add_frame((1, 0, 'camera'), camera, rays, optical[:, 2])
    np.testing.assert_allclose(np.sort(exact.landmark_positions()[0][:, 0]), xs, atol=1e-12)


def test_mapper_invalid_depth_falls_back_to_the_canopy():
    camera = camera_at(0.0)
    rays = rays_to(camera, FLOWERS[:3])     # on the row plane y = 1.5
    mapper = BloomMapper(trees_along_row((0.0, 1.5), 0.0, 1.5, 3))
    depths = [np.nan, 0.0, 1.2]
    mapper.add_frame((1, 0, 'camera'), camera, rays, depths)
    positions, _ = mapper.landmark_positions()
    order = np.argsort(positions[:, 0])
    expected = FLOWERS[:3].copy()
    expected[2] = camera.apply(rays[2] / rays[2, 2] * 1.2)   # the one with a depth
    np.testing.assert_allclose(positions[order], expected[np.argsort(expected[:, 0])],
                               atol=1e-9)
    assert expected[2, 1] == pytest.approx(1.2) and mapper.depth_placed == 1
    # inf, negative and None: the canopy; a ray looking backwards with a depth: no point.
    canopy = BloomMapper(trees_along_row((0.0, 1.5), 0.0, 1.5, 3))
    canopy.add_frame((1, 0, 'camera'), camera, rays, [np.inf, -1.0, np.nan])
    canopy.add_frame((2, 0, 'camera'), camera, rays)
    canopy.add_frame((3, 0, 'camera'), camera, [[0.0, 0.0, -1.0]], [1.0])
    positions, observations = canopy.landmark_positions()
    np.testing.assert_allclose(positions[np.argsort(positions[:, 0])], FLOWERS[:3], atol=1e-9)
    assert (observations == 2).all() and canopy.depth_placed == 0 and canopy.rejected == 1
    # A ray that misses the canopy but has a depth is placed.
    placed = BloomMapper(trees_along_row((0.0, 1.5), 0.0, 1.5, 3))
    update = placed.add_frame((1, 0, 'camera'), camera, [[1.0, 0.0, 0.01]], [0.5])
    assert update.observations == 1 and placed.rejected == 0
    with pytest.raises(ValueError, match='depths'):
        placed.add_frame((2, 0, 'camera'), camera, rays, [1.0])
