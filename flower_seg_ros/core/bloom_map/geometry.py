"""Rigid transforms and the canopy surfaces that detection rays are projected onto.

A detection is a ray from the camera's optical centre (the camera's optical frame: z forward,
x right, y down). Without a depth image the flower is taken to lie on the canopy, a vertical
plane: either the plane through a row's trunks (:class:`RowPlanes`, from the trees file) or a
plane at a fixed offset in front of the camera (:class:`OffsetPlane`, the camera's range to the
canopy). Positions are metres in the map frame.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Transform:
    """A rigid transform ``p_target = rotation @ p_source + translation``."""

    rotation: np.ndarray     # 3×3
    translation: np.ndarray  # (3,)

    @classmethod
    def from_quaternion(cls, translation, quaternion):
        """Return the transform of a translation (x, y, z) and a quaternion (x, y, z, w)."""
        x, y, z, w = (float(v) for v in quaternion)
        norm = np.sqrt(x * x + y * y + z * z + w * w)
        if not np.isfinite(norm) or norm < 1e-9:
            raise ValueError(f'quaternion: not a rotation: {tuple(quaternion)!r}')
        x, y, z, w = x / norm, y / norm, z / norm, w / norm
        rotation = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        return cls(rotation, np.asarray(translation, dtype=np.float64).reshape(3))

    def quaternion(self):
        """Return the rotation as the unit quaternion x, y, z, w (w >= 0)."""
        # Shepperd: the largest of |x|, |y|, |z|, |w| from the diagonal, the others from the
        # off-diagonal sums and differences (signs from the diagonal alone fail at 180°).
        m = self.rotation
        d = np.diag(m)
        squares = 1.0 + np.array([d[0] - d[1] - d[2], -d[0] + d[1] - d[2],
                                  -d[0] - d[1] + d[2], d.sum()])
        k = int(np.argmax(squares))
        s = 2.0 * np.sqrt(max(squares[k], 1e-12))   # 4 * |q[k]|
        if k == 0:
            q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
        elif k == 1:
            q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
        elif k == 2:
            q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
        else:
            q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
        q = np.array(q) / np.linalg.norm(q)
        return -q if q[3] < 0 else q

    def __matmul__(self, other):
        """Compose: ``(a @ b).apply(p) == a.apply(b.apply(p))``."""
        return Transform(self.rotation @ other.rotation,
                         self.rotation @ other.translation + self.translation)

    def apply(self, points):
        """Transform (n, 3) points (or one (3,) point)."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def rotate(self, vectors):
        """Rotate (n, 3) direction vectors (no translation)."""
        return np.asarray(vectors, dtype=np.float64) @ self.rotation.T

    def inverse(self):
        """Return the inverse transform."""
        rotation = self.rotation.T
        return Transform(rotation, -rotation @ self.translation)


@dataclass(frozen=True)
class CameraView:
    """The part of the world a camera's image shows: a rectangle of normalised coordinates.

    ``x_range`` and ``y_range`` bound ``x / z`` and ``y / z`` of a point in the camera's
    optical frame (z forward): the rectified image, less a margin. A point in front of the
    camera (z > 0) within both is in view. The bloom map counts, for each flower, the frames
    whose view holds it (:meth:`~.association.LandmarkMap.views`).
    """

    x_range: tuple
    y_range: tuple

    def __post_init__(self):
        for name in ('x_range', 'y_range'):
            low, high = (float(v) for v in getattr(self, name))
            if not (np.isfinite(low) and np.isfinite(high) and low < high):
                raise ValueError(f'{name}: expected finite low < high, got {(low, high)!r}')
            object.__setattr__(self, name, (low, high))

    def sees(self, camera_to_map, points):
        """Return the (n,) bool: which map ``points`` a camera at ``camera_to_map`` has in view."""
        camera = camera_to_map.inverse().apply(np.asarray(points, dtype=np.float64)
                                               .reshape(-1, 3))
        z = camera[:, 2]
        ahead = z > 1e-9
        safe = np.where(ahead, z, 1.0)
        x, y = camera[:, 0] / safe, camera[:, 1] / safe
        return (ahead & (x >= self.x_range[0]) & (x <= self.x_range[1])
                & (y >= self.y_range[0]) & (y <= self.y_range[1]))


@dataclass(frozen=True)
class FrameView:
    """One frame's view of the map: where its camera was and what its image shows."""

    camera_to_map: Transform
    view: CameraView

    def sees(self, points):
        """Return the (n,) bool: which map ``points`` the frame had in view."""
        return self.view.sees(self.camera_to_map, points)

    def state(self):
        """Return the view as 16 numbers (rotation row-major, translation, x and y ranges)."""
        return (self.camera_to_map.rotation.ravel().round(9).tolist()
                + self.camera_to_map.translation.round(6).tolist()
                + list(self.view.x_range) + list(self.view.y_range))

    @classmethod
    def from_state(cls, values):
        """Return the view of :meth:`state`'s numbers; ValueError if they are not 16 finite."""
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if len(values) != 16 or not np.isfinite(values).all():
            raise ValueError(f'view: expected 16 finite numbers, got {len(values)}')
        return cls(Transform(values[:9].reshape(3, 3), values[9:12]),
                   CameraView(tuple(values[12:14]), tuple(values[14:16])))


def ray_plane(origin, directions, point, normal):
    """Intersect rays from ``origin`` with the plane through ``point`` with ``normal``.

    Returns ``(distance, points)``: the distance along each (unit) direction, ``inf`` where the
    ray is parallel to the plane or meets it behind the origin, and the (n, 3) hit points.
    """
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    normal = np.asarray(normal, dtype=np.float64)
    denominator = directions @ normal
    with np.errstate(divide='ignore', invalid='ignore'):
        distance = ((np.asarray(point, dtype=np.float64) - origin) @ normal) / denominator
    distance = np.where(np.isfinite(distance) & (distance > 0), distance, np.inf)
    hits = origin + directions * np.where(np.isfinite(distance), distance, 0.0)[:, None]
    return distance, hits


class OffsetPlane:
    """The canopy as a vertical plane ``offset`` metres in front of the camera.

    The plane is perpendicular to the horizontal part of the optical axis (map z is up): a
    camera that looks sideways at a row sees the canopy at its range, whatever its heading.
    """

    def __init__(self, offset):
        offset = float(offset)
        if not np.isfinite(offset) or offset <= 0:
            raise ValueError(f'row_offset: expected a distance > 0 m, got {offset!r}')
        self.offset = offset

    def project(self, camera_to_map, rays):
        """Return the (n, 3) map points of camera-frame ``rays`` and a bool mask of hits."""
        origin = camera_to_map.translation
        axis = camera_to_map.rotation[:, 2].copy()
        axis[2] = 0.0
        length = np.linalg.norm(axis)
        if length < 1e-6:   # looking straight up or down: no canopy in front
            n = len(rays)
            return np.zeros((n, 3)), np.zeros(n, dtype=bool)
        normal = axis / length
        distance, hits = ray_plane(origin, camera_to_map.rotate(rays),
                                   origin + self.offset * normal, normal)
        return hits, np.isfinite(distance)


class RowPlanes:
    """The canopy as the vertical planes through each row's trunks (from the trees file).

    Each row's trunks are fitted with a line (least squares in the map's x-y plane); a ray is
    projected onto the first row plane it meets within that row's extent (its end trunks plus
    ``margin`` metres), so a camera between two rows maps onto the row it looks at.
    """

    def __init__(self, trees, margin=1.0):
        by_row = {}
        for tree in trees:
            by_row.setdefault(tree.row_id, []).append((tree.x, tree.y))
        self.rows = []
        for row_id, xy in by_row.items():
            xy = np.asarray(xy, dtype=np.float64)
            centre = xy.mean(axis=0)
            if len(xy) == 1:
                raise ValueError(f'trees: row {row_id!r} has one tree; a row plane needs two '
                                 'or more (or give row_offset instead)')
            _, _, vt = np.linalg.svd(xy - centre)
            direction = vt[0]
            along = (xy - centre) @ direction
            self.rows.append((row_id, centre, direction, along.min() - margin,
                              along.max() + margin))

    def project(self, camera_to_map, rays):
        """Return the (n, 3) map points of camera-frame ``rays`` and a bool mask of hits."""
        origin = camera_to_map.translation
        directions = camera_to_map.rotate(rays)
        best = np.full(len(directions), np.inf)
        points = np.zeros((len(directions), 3))
        for _, centre, direction, low, high in self.rows:
            normal = np.array([-direction[1], direction[0], 0.0])
            distance, hits = ray_plane(origin, directions, [centre[0], centre[1], 0.0], normal)
            along = (hits[:, :2] - centre) @ direction
            better = np.isfinite(distance) & (along >= low) & (along <= high) & (distance < best)
            best[better] = distance[better]
            points[better] = hits[better]
        return points, np.isfinite(best)
