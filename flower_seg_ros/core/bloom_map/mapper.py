"""The bloom mapper: frames of detections in, flowers per tree and a bloom-density grid out.

:class:`BloomMapper` takes, per frame, the camera's pose in the map and the camera-frame rays
of the frame's detections (a ray per flower: the undistorted pixel through the optical centre;
the ROS node and ``flower-seg map`` make them with ``image_geometry``), and optionally their
depths (:mod:`.depth`, from a depth image). It places each flower at its depth along its ray
where it has one, else projects the ray onto the canopy (:mod:`.geometry`), matches them to
the landmarks (:mod:`.association`) and counts the landmarks per tree (:mod:`.trees`).
Its state (every frame's observations) is saved to and reloaded from a JSON file, so a
restarted mapper goes on where it stopped.
"""

from dataclasses import dataclass
import json
import os
from pathlib import Path

from flower_seg_ros.core import defaults
from flower_seg_ros.core.bloom_map.association import LandmarkMap
from flower_seg_ros.core.bloom_map.geometry import OffsetPlane, RowPlanes
from flower_seg_ros.core.bloom_map.trees import assign_to_trees
import numpy as np

#: The defaults of the mapper, whose home is :mod:`flower_seg_ros.core.defaults` (the
#: ``bloom_mapper`` node's parameters and ``flower-seg map``'s options read them there).
DEFAULT_GATE = defaults.BLOOM_MAP_GATE
DEFAULT_ROW_OFFSET = defaults.BLOOM_MAP_ROW_OFFSET
DEFAULT_MAX_TREE_DISTANCE = defaults.BLOOM_MAP_MAX_TREE_DISTANCE
DEFAULT_MIN_OBSERVATIONS = defaults.BLOOM_MAP_MIN_OBSERVATIONS
DEFAULT_GRID_RESOLUTION = defaults.BLOOM_MAP_GRID_RESOLUTION
STATE_VERSION = 1


@dataclass(frozen=True)
class DensityGrid:
    """Landmarks per cell of a regular x-y grid in the map frame."""

    origin: tuple          # (x, y) of the grid's lower-left corner, metres
    resolution: float      # metres per cell
    counts: np.ndarray     # int64 (rows = y, columns = x)


class BloomMapper:
    """Landmarks from projected detections, counted per tree.

    Args:
        trees: the trees (:class:`~.trees.Tree`) flowers are counted on; empty counts the
            landmarks only.
        row_offset: with no trees (or ``use_row_planes=False``), the canopy is a vertical plane
            this far (m) in front of the camera; with trees, the planes through their rows.
        gate: association gate, metres (:class:`~.association.LandmarkMap`).
        min_observations: frames that must see a landmark before it counts.
        max_tree_distance: a landmark farther than this (m, x-y) from every trunk is on no tree.
    """

    def __init__(self, trees=(), row_offset=DEFAULT_ROW_OFFSET, gate=DEFAULT_GATE,
                 min_observations=DEFAULT_MIN_OBSERVATIONS,
                 max_tree_distance=DEFAULT_MAX_TREE_DISTANCE, use_row_planes=True):
        self.trees = list(trees)
        if self.trees and use_row_planes:
            self.canopy = RowPlanes(self.trees)
        else:
            self.canopy = OffsetPlane(row_offset)
        self.min_observations = int(min_observations)
        if self.min_observations < 1:
            raise ValueError(f'min_observations: expected >= 1, got {min_observations!r}')
        self.max_tree_distance = float(max_tree_distance)
        self.landmarks = LandmarkMap(gate)
        self.rejected = 0     # detections whose ray met no canopy (and had no depth)
        #: Detections placed at their depth (:meth:`add_frame`'s ``depths``), not on the canopy;
        #: counted since construction (not in the state file).
        self.depth_placed = 0

    def add_frame(self, key, camera_to_map, rays, depths=None):
        """Add one frame's detections; return its :class:`~.association.FrameUpdate`.

        Args:
            key: hashable id of the frame, e.g. ``(sec, nanosec, frame_id)``; a key given again
                replaces that frame's earlier detections.
            camera_to_map: :class:`~.geometry.Transform` of the camera's optical frame into
                the map at the frame's stamp.
            rays: (n, 3) directions in the optical frame (any length, not all zero).
            depths: None, or (n,) depths in metres, one per ray (e.g.
                :func:`~.depth.detection_depths` of the frame's depth image): the optical z of
                the flower's point, as depth images store it (not the distance along the ray).
                Where a depth is finite and > 0 (and the ray points forward, z > 0), the flower
                is the camera-frame point ``ray / ray_z * depth`` in the map; elsewhere (NaN,
                0, inf, or ``depths`` None) the ray is projected onto the canopy as without.
        """
        rays = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
        points, hit = self.canopy.project(camera_to_map, rays)
        if depths is not None:
            depths = np.asarray(depths, dtype=np.float64).reshape(-1)
            if len(depths) != len(rays):
                raise ValueError(f'depths: {len(depths)} for {len(rays)} rays')
            placed = np.isfinite(depths) & (depths > 0) & (rays[:, 2] > 0)
            if placed.any():
                camera_points = rays[placed] * (depths[placed] / rays[placed, 2])[:, None]
                points[placed] = camera_to_map.apply(camera_points)
                hit = hit | placed
            self.depth_placed += int(np.count_nonzero(placed))
        self.rejected += int(np.count_nonzero(~hit))
        return self.landmarks.integrate(tuple(key), points[hit])

    def landmark_positions(self):
        """Return the (n, 3) positions and observation counts of the counted landmarks."""
        return self.landmarks.positions(self.min_observations)

    def tree_counts(self):
        """Return ``(counts per tree, unassigned)``: flowers on each of :attr:`trees`, and off."""
        positions, _ = self.landmark_positions()
        owner = assign_to_trees(positions[:, :2], self.trees, self.max_tree_distance)
        counts = np.bincount(owner[owner >= 0], minlength=len(self.trees))
        return counts[:len(self.trees)], int(np.count_nonzero(owner < 0))

    def density_grid(self, resolution=DEFAULT_GRID_RESOLUTION, margin=1.0):
        """Return the landmarks per ``resolution`` cell over the trees and landmarks (+ margin)."""
        positions, _ = self.landmark_positions()
        xy = [positions[:, :2]] + ([np.array([(t.x, t.y) for t in self.trees])]
                                   if self.trees else [])
        xy = np.concatenate(xy) if any(len(a) for a in xy) else np.zeros((1, 2))
        low = np.floor((xy.min(axis=0) - margin) / resolution) * resolution
        high = xy.max(axis=0) + margin
        shape = np.maximum(1, np.ceil((high - low) / resolution).astype(int))
        cells = np.floor((positions[:, :2] - low) / resolution).astype(int)
        counts = np.zeros((shape[1], shape[0]), dtype=np.int64)
        np.add.at(counts, (cells[:, 1], cells[:, 0]), 1)
        return DensityGrid((float(low[0]), float(low[1])), float(resolution), counts)

    # ----------------------------------------------------------------- state file
    def save(self, path):
        """Write the mapper's observations to ``path`` (JSON, written beside and renamed)."""
        path = Path(path)
        state = {'version': STATE_VERSION, 'rejected': self.rejected,
                 'map': self.landmarks.state()}
        tmp = path.with_name(path.name + '.tmp')
        tmp.write_text(json.dumps(state), encoding='utf-8')
        os.replace(tmp, path)

    def load(self, path):
        """Replace the observations with those saved in ``path`` by :meth:`save`.

        Raises:
            ValueError: the file is not a mapper state (the message names it).
        """
        try:
            state = json.loads(Path(path).read_text(encoding='utf-8'))
            if state.get('version') != STATE_VERSION:
                raise ValueError(f'version {state.get("version")!r}, expected {STATE_VERSION}')
            landmarks = LandmarkMap.from_state(state['map'], gate=self.landmarks.gate)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
            raise ValueError(f'mapper state {path}: cannot be loaded ({error})') from None
        self.landmarks = landmarks
        self.rejected = int(state.get('rejected', 0))
