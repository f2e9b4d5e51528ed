"""Detections of one frame matched to the map's landmarks in 3D: each flower once.

Every frame's detections, projected into the map frame (:mod:`.geometry`), are assigned to the
existing landmarks by a gated minimum-cost assignment (Hungarian, cost = 3-D distance): a
detection farther than ``gate`` metres from every landmark, or left over by the assignment,
starts a new landmark. Positions are in the map, so the camera's motion is already taken out;
the assignment is one-to-one, so two flowers of a frame never merge into one landmark.

A landmark's position is the mean of its observations. The map keeps each frame's
observations under the frame's key (its stamp and frame id), so a frame given again (the
segmenter republishes a frame with the same header after a parameter change) *replaces* its
earlier observations: nothing is counted twice, and a landmark only that frame saw goes away. A
frame given again with the same points (resent after a restart) changes nothing. Frames may
come in any order.

Holding every frame's observations makes the map grow with the frames, not with the flowers
(a camera looking at the same trees for an hour). With ``keep_frames`` the map holds the
observations of the last ``keep_frames`` frames only (by when they came): an older frame is
*sealed*, its observations stay in its landmarks' sums for good and only its key is kept, so
a sealed frame given again is ignored (it was counted; it can no longer be replaced).

A frame may come with its camera's view (:class:`~.geometry.FrameView`): then the map can say,
for each landmark, in how many frames it was in view (:meth:`LandmarkMap.views`), which the
mapper weighs landmarks by (:class:`~.mapper.BloomMapper`'s ``min_support``). A sealed frame's
view is folded into the landmarks it had in view when it was sealed.
"""

from dataclasses import dataclass

from flower_seg_ros.core.bloom_map.geometry import FrameView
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
    sealed: bool = False   # the frame's key was sealed (keep_frames): ignored, nothing changed
    repeated: bool = False   # the frame came again with the same points: nothing changed
    #: Per detection of the frame, in its order: placed in the map (its ray met the canopy, or
    #: it had a depth); :meth:`frame_landmarks` holds the placed ones only. Set by
    #: :meth:`~.mapper.BloomMapper.add_frame` (None from :meth:`LandmarkMap.integrate`).
    placed: np.ndarray = None


#: Metres within which every point of a frame given again must be to its first delivery's
#: for the frame to count as repeated (unchanged): the state file's rounding (1 um).
REPEAT_TOLERANCE = 2e-6


class LandmarkMap:
    """Flower landmarks built from per-frame observations (3-D points in the map frame).

    Args:
        gate: association gate, metres.
        keep_frames: None holds every frame's observations (any frame can be replaced);
            else only the last ``keep_frames`` frames' (see the module's doc: older frames
            are sealed).
    """

    def __init__(self, gate=0.05, keep_frames=None):
        gate = float(gate)
        if not np.isfinite(gate) or gate <= 0:
            raise ValueError(f'gate: expected a distance > 0 m, got {gate!r}')
        if keep_frames is not None and int(keep_frames) < 1:
            raise ValueError(f'keep_frames: expected None or >= 1, got {keep_frames!r}')
        self.gate = gate
        self.keep_frames = None if keep_frames is None else int(keep_frames)
        self._sums = np.zeros((0, 3))
        self._counts = np.zeros(0, dtype=np.int64)
        self._frames = {}   # key -> (landmark indices, points), in the order they came
        self._sealed = set()                     # keys of the sealed frames
        self._sealed_sums = np.zeros((0, 3))     # the sealed frames' part of _sums ...
        self._sealed_counts = np.zeros(0, dtype=np.int64)   # ... and of _counts
        self._sealed_views = np.zeros(0, dtype=np.int64)    # ... and sealed frames viewing it
        self._views = {}                         # key -> FrameView, for frames that had one
        #: Goes up with every change to the landmarks (a frame integrated, replaced, sealed).
        self.revision = 0

    def __contains__(self, key):
        """Return whether frame ``key`` has been integrated (held or sealed)."""
        key = tuple(key)
        return key in self._frames or key in self._sealed

    def frame_landmarks(self, key):
        """Return the landmark index of each observation of held frame ``key``, in its order.

        Raises:
            KeyError: the frame is not held (never integrated, or sealed).
        """
        return self._frames[tuple(key)][0].copy()

    def __len__(self):
        """Return the number of live landmarks."""
        return int(np.count_nonzero(self._counts))

    @property
    def frames(self):
        """Return the number of frames integrated (held and sealed)."""
        return len(self._frames) + len(self._sealed)

    @property
    def held_frames(self):
        """Return the number of frames whose observations are held (replaceable)."""
        return len(self._frames)

    def positions(self, min_observations=1):
        """Return the (n, 3) positions and (n,) observation counts of the landmarks."""
        keep = self.indices(min_observations)
        return self._sums[keep] / self._counts[keep, None], self._counts[keep].copy()

    def indices(self, min_observations=1):
        """Return the indices of the landmarks (those :meth:`positions` gives, in its order)."""
        return np.flatnonzero(self._counts >= max(1, int(min_observations)))

    def views(self, min_observations=1):
        """Return, per landmark of :meth:`positions`, the frames that had it in view.

        Counted over the frames that came with a view (:meth:`integrate`'s ``view``) at the
        landmark's position now, plus the sealed frames that had it in view when they were
        sealed; never fewer than its observations (a frame without a view, or a flower on the
        view's edge, still saw it).
        """
        keep = self.indices(min_observations)
        positions = self._sums[keep] / self._counts[keep, None]
        # Landmarks started since the last seal have no sealed views yet.
        sealed = np.zeros(len(self._counts), dtype=np.int64)
        sealed[:len(self._sealed_views)] = self._sealed_views
        seen = sealed[keep]
        for view in self._views.values():
            seen += view.sees(positions)
        return np.maximum(seen, self._counts[keep])

    def integrate(self, key, points, view=None):
        """Add the (n, 3) map ``points`` of frame ``key``; return a :class:`FrameUpdate`.

        A ``key`` seen before has its earlier points removed first (the frame replaced).
        ``view``: the frame's :class:`~.geometry.FrameView` (None: the frame counts only where
        it saw a flower, :meth:`views`).
        """
        key = tuple(key)   # as __contains__ and from_state have it
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(points).all():
            raise ValueError('points: not all finite')
        if key in self._sealed:
            return FrameUpdate(observations=0, matched=0, new=0, replaced=False, removed=0,
                               sealed=True)
        held = self._frames.get(key)
        if held is not None and held[1].shape == points.shape \
                and np.allclose(held[1], points, rtol=0.0, atol=REPEAT_TOLERANCE):
            # Delivered again as it was (a sender resending after a restart): replacing it
            # would re-run its association after the frames that came since, and could move
            # a flower; keeping it is what an uninterrupted mapper has.
            return FrameUpdate(observations=len(points), matched=len(points), new=0,
                               replaced=False, removed=0, repeated=True)
        replaced, removed = held is not None, 0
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
        if view is not None:
            self._views[key] = view
        self.revision += 1
        if self.keep_frames is not None:
            while len(self._frames) > self.keep_frames:
                self._seal(next(iter(self._frames)))
        return FrameUpdate(observations=len(points), matched=len(points) - n_new, new=n_new,
                           replaced=replaced, removed=removed)

    def _seal(self, key):
        """Fold frame ``key``'s observations into its landmarks for good; keep its key."""
        indices, points = self._frames.pop(key)
        grow = len(self._counts) - len(self._sealed_counts)
        if grow:
            self._sealed_sums = np.concatenate([self._sealed_sums, np.zeros((grow, 3))])
            self._sealed_counts = np.concatenate([self._sealed_counts,
                                                  np.zeros(grow, dtype=np.int64)])
            self._sealed_views = np.concatenate([self._sealed_views,
                                                 np.zeros(grow, dtype=np.int64)])
        np.add.at(self._sealed_sums, indices, points)
        np.add.at(self._sealed_counts, indices, 1)
        view = self._views.pop(key, None)
        if view is not None:
            live = np.flatnonzero(self._counts)
            self._sealed_views[live] += view.sees(self._sums[live] / self._counts[live, None])
        self._sealed.add(key)

    def _remove(self, key):
        indices, points = self._frames.pop(key)
        self._views.pop(key, None)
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
        frames = []
        for key, (indices, points) in self._frames.items():
            frame = {'key': list(key), 'landmarks': indices.tolist(),
                     'points': points.round(6).tolist()}
            if key in self._views:
                frame['view'] = self._views[key].state()
            frames.append(frame)
        state = {'gate': self.gate, 'keep_frames': self.keep_frames, 'frames': frames,
                 'landmarks': len(self._counts)}
        if self._sealed:
            # The sealed frames' part of each landmark they saw (sums and count), and their
            # keys; the held frames' part follows from their observations.
            seen = np.flatnonzero(self._sealed_counts)
            state['sealed'] = {
                'keys': [list(key) for key in self._sealed],
                'landmarks': seen.tolist(),
                'sums': self._sealed_sums[seen].round(6).tolist(),
                'counts': self._sealed_counts[seen].tolist()}
            viewed = np.flatnonzero(self._sealed_views)
            state['sealed']['viewed'] = {'landmarks': viewed.tolist(),
                                         'views': self._sealed_views[viewed].tolist()}
        return state

    @classmethod
    def from_state(cls, state, gate=None, keep_frames=None):
        """Rebuild a map from :meth:`state`'s dict (the landmarks follow from the frames).

        ``gate`` None takes the state's; ``keep_frames`` is the new map's (None: hold every
        frame), whatever the state's was: one smaller than the frames held seals the oldest.
        """
        landmarks = cls(gate if gate is not None else state['gate'], keep_frames=keep_frames)
        n = int(state['landmarks'])
        landmarks._sums = np.zeros((n, 3))
        landmarks._counts = np.zeros(n, dtype=np.int64)
        landmarks._sealed_sums = np.zeros((n, 3))
        landmarks._sealed_counts = np.zeros(n, dtype=np.int64)
        landmarks._sealed_views = np.zeros(n, dtype=np.int64)
        sealed = state.get('sealed')
        if sealed:
            seen = np.asarray(sealed['landmarks'], dtype=np.int64)
            sums = np.asarray(sealed['sums'], dtype=np.float64).reshape(-1, 3)
            counts = np.asarray(sealed['counts'], dtype=np.int64)
            if not len(seen) == len(sums) == len(counts) or (len(seen) and seen.max() >= n):
                raise ValueError("state: the sealed frames' landmarks do not match")
            landmarks._sealed_sums[seen] = sums
            landmarks._sealed_counts[seen] = counts
            landmarks._sums += landmarks._sealed_sums
            landmarks._counts += landmarks._sealed_counts
            landmarks._sealed = {tuple(key) for key in sealed['keys']}
            viewed = sealed.get('viewed', {'landmarks': [], 'views': []})
            which = np.asarray(viewed['landmarks'], dtype=np.int64)
            views = np.asarray(viewed['views'], dtype=np.int64)
            if len(which) != len(views) or (len(which) and which.max() >= n):
                raise ValueError("state: the sealed frames' views do not match")
            landmarks._sealed_views[which] = views
        for frame in state['frames']:
            indices = np.asarray(frame['landmarks'], dtype=np.int64)
            points = np.asarray(frame['points'], dtype=np.float64).reshape(-1, 3)
            if len(indices) != len(points) or (len(indices) and indices.max() >= n):
                raise ValueError("state: a frame's landmarks and points do not match")
            np.add.at(landmarks._sums, indices, points)
            np.add.at(landmarks._counts, indices, 1)
            landmarks._frames[tuple(frame['key'])] = (indices, points)
            if 'view' in frame:
                landmarks._views[tuple(frame['key'])] = FrameView.from_state(frame['view'])
        if landmarks.keep_frames is not None:
            while len(landmarks._frames) > landmarks.keep_frames:
                landmarks._seal(next(iter(landmarks._frames)))
        return landmarks
