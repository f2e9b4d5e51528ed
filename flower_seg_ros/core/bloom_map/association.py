"""Detections of one frame matched to the map's landmarks in 3D: each flower once.

Every frame's detections, projected into the map frame (:mod:`.geometry`), are assigned to the
existing landmarks by a gated minimum-cost assignment (Hungarian, cost = 3-D distance): a
detection farther than ``gate`` metres from every landmark, or left over by the assignment,
starts a new landmark. Positions are in the map, so the camera's motion is already taken out;
the assignment is one-to-one, so two flowers of a frame never merge into one landmark.

A landmark's position is the mean of its observations. The map keeps each frame's
observations under the frame's key (its stamp and frame id), so a frame given again (the
segmenter republishes a frame with the same header after a parameter change) *replaces* its
earlier observations: nothing is counted twice, and a landmark only that frame saw goes away.
Frames may come in any order.
"""

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class FrameUpdate:
    """What one frame did to the map."""

    observations: int   # detections placed in the map
    matched: int        # ... that joined an existing landmark
    new: int            # ... that started one
    replaced: bool      # the frame's key had been integrated before: its old observations went
    removed: int        # landmarks that only the replaced observations held


class LandmarkMap:
    """Flower landmarks built from per-frame observations (3-D points in the map frame)."""

    def __init__(self, gate=0.05):
        gate = float(gate)
        if not np.isfinite(gate) or gate <= 0:
            raise ValueError(f'gate: expected a distance > 0 m, got {gate!r}')
        self.gate = gate
        self._sums = np.zeros((0, 3))
        self._counts = np.zeros(0, dtype=np.int64)
        self._frames = {}   # key -> (landmark indices, points)

    def __contains__(self, key):
        """Return whether frame ``key`` has been integrated."""
        return tuple(key) in self._frames

    def frame_landmarks(self, key):
        """Return the landmark index of each observation of frame ``key``, in its order."""
        return self._frames[tuple(key)][0].copy()

    def __len__(self):
        """Return the number of live landmarks."""
        return int(np.count_nonzero(self._counts))

    @property
    def frames(self):
        """Return the number of frames integrated."""
        return len(self._frames)

    def positions(self, min_observations=1):
        """Return the (n, 3) positions and (n,) observation counts of the landmarks."""
        keep = self.indices(min_observations)
        return self._sums[keep] / self._counts[keep, None], self._counts[keep].copy()

    def indices(self, min_observations=1):
        """Return the indices of the landmarks (those :meth:`positions` gives, in its order)."""
        return np.flatnonzero(self._counts >= max(1, int(min_observations)))

    def integrate(self, key, points):
        """Add the (n, 3) map ``points`` of frame ``key``; return a :class:`FrameUpdate`.

        A ``key`` seen before has its earlier points removed first (the frame replaced).
        """
        key = tuple(key)   # as __contains__ and from_state have it
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(points).all():
            raise ValueError('points: not all finite')
        replaced, removed = key in self._frames, 0
        if replaced:
            removed = self._remove(key)
        indices = self._assign(points)
        fresh = indices < 0
        n_new = int(fresh.sum())
        if n_new:
            first = len(self._counts)
            indices[fresh] = np.arange(first, first + n_new)
            self._sums = np.concatenate([self._sums, np.zeros((n_new, 3))])
            self._counts = np.concatenate([self._counts, np.zeros(n_new, dtype=np.int64)])
        np.add.at(self._sums, indices, points)
        np.add.at(self._counts, indices, 1)
        self._frames[key] = (indices, points)
        return FrameUpdate(observations=len(points), matched=len(points) - n_new, new=n_new,
                           replaced=replaced, removed=removed)

    def _remove(self, key):
        indices, points = self._frames.pop(key)
        np.subtract.at(self._sums, indices, points)
        np.subtract.at(self._counts, indices, 1)
        gone = np.unique(indices[self._counts[indices] == 0])
        self._sums[gone] = 0.0
        return len(gone)

    def _assign(self, points):
        """Return the landmark index of each point, -1 for those that start a new one."""
        result = np.full(len(points), -1, dtype=np.int64)
        live = np.flatnonzero(self._counts)
        if len(points) == 0 or len(live) == 0:
            return result
        # Only the landmarks near this frame's footprint take part.
        positions = self._sums[live] / self._counts[live, None]
        low, high = points.min(axis=0) - self.gate, points.max(axis=0) + self.gate
        near = np.all((positions >= low) & (positions <= high), axis=1)
        live, positions = live[near], positions[near]
        if len(live) == 0:
            return result
        pairs = cKDTree(positions).query_ball_point(points, self.gate)
        rows = [i for i, found in enumerate(pairs) if found]
        if not rows:
            return result
        columns = sorted({j for i in rows for j in pairs[i]})
        column_of = {j: c for c, j in enumerate(columns)}
        # Pairs outside the gate cost more than any gated pair, so the assignment never takes
        # one while a gated alternative exists; they are dropped afterwards.
        cost = np.full((len(rows), len(columns)), 1e6)
        for r, i in enumerate(rows):
            js = pairs[i]
            cost[r, [column_of[j] for j in js]] = np.linalg.norm(positions[js] - points[i],
                                                                 axis=1)
        assigned_rows, assigned_columns = linear_sum_assignment(cost)
        for r, c in zip(assigned_rows, assigned_columns):
            if cost[r, c] <= self.gate:
                result[rows[r]] = live[columns[c]]
        return result

    # ----------------------------------------------------------------- state
    def state(self):
        """Return the map as a JSON-able dict (see :meth:`from_state`)."""
        return {'gate': self.gate,
                'frames': [{'key': list(key), 'landmarks': indices.tolist(),
                            'points': points.round(6).tolist()}
                           for key, (indices, points) in self._frames.items()],
                'landmarks': len(self._counts)}

    @classmethod
    def from_state(cls, state, gate=None):
        """Rebuild a map from :meth:`state`'s dict (the landmarks follow from the frames)."""
        landmarks = cls(gate if gate is not None else state['gate'])
        n = int(state['landmarks'])
        landmarks._sums = np.zeros((n, 3))
        landmarks._counts = np.zeros(n, dtype=np.int64)
        for frame in state['frames']:
            indices = np.asarray(frame['landmarks'], dtype=np.int64)
            points = np.asarray(frame['points'], dtype=np.float64).reshape(-1, 3)
            if len(indices) != len(points) or (len(indices) and indices.max() >= n):
                raise ValueError("state: a frame's landmarks and points do not match")
            np.add.at(landmarks._sums, indices, points)
            np.add.at(landmarks._counts, indices, 1)
            landmarks._frames[tuple(frame['key'])] = (indices, points)
        return landmarks
