"""The bloom mapper: frames of detections in, flowers per tree and a bloom-density grid out.

:class:`BloomMapper` takes, per frame, the camera's pose in the map and the camera-frame rays
of the frame's detections (a ray per flower: the undistorted pixel through the optical centre;
the ROS node and ``flower-seg map`` make them with ``image_geometry``), and optionally their
depths (:mod:`.depth`, from a depth image). It places each flower at its depth along its ray
where it has one, else projects the ray onto the canopy (:mod:`.geometry`), matches them to
the landmarks (:mod:`.association`) and counts the landmarks per tree (:mod:`.trees`).
Given each frame's view (what its image shows, :class:`~.geometry.CameraView`), it counts a
landmark seen in fewer than ``min_support`` of the frames that had it in view as that share
of a flower: the network splits a cluster of blossoms into different pieces in different
frames, and a piece only some frames showed is more often a second landmark of a flower the
others saw whole (or nothing) than a flower of its own; the more frames a second, the more such
pieces, so without it the counts grow with the frame rate (docs/bloom-map.md#measured).
Its state (the held frames' observations, the sealed frames' part of the landmarks and their
keys: :class:`~.association.LandmarkMap`) is saved to and reloaded from a JSON file, so a
restarted mapper goes on where it stopped. With a journal (:meth:`BloomMapper.start_journal`)
every frame added is also appended to ``<state file>.journal`` as it is mapped (one JSON line,
flushed to the operating system at once) and the journal is emptied by each snapshot
(:meth:`BloomMapper.save`); :meth:`BloomMapper.load` replays it on top of the snapshot, so a
mapper killed between two snapshots (SIGKILL, an out-of-memory kill) loses no frame it had
mapped. A power loss can still lose the lines the kernel had not written to disk (no fsync).
"""

from dataclasses import dataclass, replace
import json
import os
from pathlib import Path

from flower_seg_ros.core import defaults
from flower_seg_ros.core.bloom_map.association import LandmarkMap
from flower_seg_ros.core.bloom_map.geometry import CameraView, FrameView, OffsetPlane, \
    RowPlanes
from flower_seg_ros.core.bloom_map.trees import assign_to_trees
import numpy as np

#: The defaults of the mapper, whose home is :mod:`flower_seg_ros.core.defaults` (the
#: ``bloom_mapper`` node's parameters and ``flower-seg map``'s options read them there).
DEFAULT_GATE = defaults.BLOOM_MAP_GATE
DEFAULT_ROW_OFFSET = defaults.BLOOM_MAP_ROW_OFFSET
DEFAULT_MAX_TREE_DISTANCE = defaults.BLOOM_MAP_MAX_TREE_DISTANCE
DEFAULT_MIN_OBSERVATIONS = defaults.BLOOM_MAP_MIN_OBSERVATIONS
DEFAULT_GRID_RESOLUTION = defaults.BLOOM_MAP_GRID_RESOLUTION
DEFAULT_KEEP_FRAMES = defaults.BLOOM_MAP_KEEP_FRAMES
DEFAULT_MIN_SUPPORT = defaults.BLOOM_MAP_MIN_SUPPORT
#: Version of the state file :meth:`BloomMapper.save` writes (3: the frames' views; 2: sealed
#: frames); version 1 and 2 files load too (their frames add no views).
STATE_VERSION = 3
STATE_VERSIONS = (1, 2, 3)
#: The journal of a state file ``path`` is ``path`` + this (:func:`journal_path`).
JOURNAL_SUFFIX = '.journal'


def journal_path(state_path):
    """Return the journal file of the state file ``state_path`` (``<state_path>.journal``)."""
    return Path(str(state_path) + JOURNAL_SUFFIX)


@dataclass(frozen=True)
class LoadReport:
    """What :meth:`BloomMapper.load` found."""

    snapshot_frames: int   # frames in the state file (0 when there was none)
    journal_frames: int    # frames replayed from the journal, on top of them
    torn: bool             # the journal's last line was cut short (a kill while writing it)


@dataclass(frozen=True)
class DensityGrid:
    """Landmarks per cell of a regular x-y grid in the map frame."""

    origin: tuple          # (x, y) of the grid's lower-left corner, metres
    resolution: float      # metres per cell
    counts: np.ndarray     # float64 flowers (landmarks by their weight; rows = y, columns = x)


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
        keep_frames: only the last ``keep_frames`` frames' detections are held (to be
            replaced), older ones sealed (:class:`~.association.LandmarkMap`); None holds
            every frame's (any frame can be replaced: memory and the state file grow with the
            frames).
        min_support: a landmark observed in fewer than this share of the frames that had it in
            view (frames added with a ``view``) weighs that share, the others one
            (:meth:`landmark_weights`); 0 counts every landmark as one.
    """

    def __init__(self, trees=(), row_offset=DEFAULT_ROW_OFFSET, gate=DEFAULT_GATE,
                 min_observations=DEFAULT_MIN_OBSERVATIONS,
                 max_tree_distance=DEFAULT_MAX_TREE_DISTANCE, use_row_planes=True,
                 keep_frames=DEFAULT_KEEP_FRAMES, min_support=DEFAULT_MIN_SUPPORT):
        self.trees = list(trees)
        if self.trees and use_row_planes:
            self.canopy = RowPlanes(self.trees)
        else:
            self.canopy = OffsetPlane(row_offset)
        self.min_observations = int(min_observations)
        if self.min_observations < 1:
            raise ValueError(f'min_observations: expected >= 1, got {min_observations!r}')
        self.max_tree_distance = float(max_tree_distance)
        self.min_support = float(min_support)
        if not 0.0 <= self.min_support <= 1.0:
            raise ValueError(f'min_support: expected a share in [0, 1], got {min_support!r}')
        self.landmarks = LandmarkMap(gate, keep_frames=keep_frames)
        self._weights = None   # (what they were made for, weights): landmark_weights'
        self.rejected = 0     # detections whose ray met no canopy (and had no depth)
        #: Detections placed at their depth (:meth:`add_frame`'s ``depths``), not on the canopy;
        #: counted since construction (not in the state file).
        self.depth_placed = 0
        self._journal = None        # open journal file (start_journal), or None
        self._journal_file = None   # its path
        self._journal_seq = 0       # sequence number of the last frame journaled

    def add_frame(self, key, camera_to_map, rays, depths=None, view=None):
        """Add one frame's detections; return its :class:`~.association.FrameUpdate`.

        Its ``placed`` says which detections are in the map; the others' rays met no canopy
        (counted in :attr:`rejected`).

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
            view: the :class:`~.geometry.CameraView` of the frame's image, or None (the frame
                then adds no views: its flowers count as one, :meth:`landmark_weights`).
        """
        if view is not None and not isinstance(view, CameraView):
            raise TypeError(f'view: expected a CameraView or None, got {type(view).__name__}')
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
        rejected = int(np.count_nonzero(~hit))
        frame_view = FrameView(camera_to_map, view) if view is not None else None
        update = replace(self.landmarks.integrate(tuple(key), points[hit], frame_view),
                         placed=hit)
        if update.sealed or update.repeated:   # nothing changed: nothing to journal
            return update
        self.rejected += rejected
        if self._journal is not None:
            self._append(tuple(key), points[hit], rejected, frame_view)
        return update

    def _append(self, key, points, rejected, frame_view):
        """Append one mapped frame to the journal and hand it to the operating system."""
        self._journal_seq += 1
        # The points as integrated (json writes floats as repr: they read back exactly), so a
        # replay puts every flower where the killed mapper had it.
        entry = {'seq': self._journal_seq, 'key': list(key), 'points': points.tolist(),
                 'rejected': rejected}
        if frame_view is not None:
            entry['view'] = frame_view.state()
        line = json.dumps(entry)
        self._journal.write(line + '\n')
        # flush, not fsync: the kernel has the line once write() returns, so a killed process
        # loses nothing; fsync per frame would cost a disk round trip each.
        self._journal.flush()

    def landmark_positions(self):
        """Return the (n, 3) positions and observation counts of the counted landmarks."""
        return self.landmarks.positions(self.min_observations)

    def landmark_weights(self):
        """Return the weight of each counted landmark (:meth:`landmark_positions`' order).

        A landmark observed in ``o`` of the ``v`` frames that had it in view
        (:meth:`~.association.LandmarkMap.views`) weighs ``o / v`` when that is below
        :attr:`min_support`, else one: a flower seen in most of its frames is one flower,
        a piece seen in few is the share of one it was seen as.
        """
        # The counts, the grid and the diagnostics all ask between two frames: the views (every
        # landmark into every held frame) are worked out once per change of the map.
        made_for = (self.landmarks, self.landmarks.revision, self.min_observations,
                    self.min_support)
        if self._weights is not None and self._weights[0] == made_for:
            return self._weights[1].copy()
        keep = self.landmarks.indices(self.min_observations)
        if self.min_support <= 0.0 or not len(keep):
            weights = np.ones(len(keep))
        else:
            _, observations = self.landmarks.positions(self.min_observations)
            support = observations / self.landmarks.views(self.min_observations)
            weights = np.where(support >= self.min_support, 1.0, support)
        self._weights = (made_for, weights)
        return weights.copy()

    def tree_counts(self):
        """Return ``(counts per tree, unassigned)``: flowers on each of :attr:`trees`, and off.

        Sums of the landmarks' weights (:meth:`landmark_weights`), rounded to whole flowers.
        """
        positions, _ = self.landmark_positions()
        weights = self.landmark_weights()
        owner = assign_to_trees(positions[:, :2], self.trees, self.max_tree_distance)
        on = owner >= 0
        counts = np.bincount(owner[on], weights=weights[on], minlength=len(self.trees))
        counts = np.rint(counts[:len(self.trees)]).astype(np.int64)
        return counts, int(np.rint(weights[~on].sum()))

    def density_grid(self, resolution=DEFAULT_GRID_RESOLUTION, margin=1.0):
        """Return the flowers per ``resolution`` cell over the trees and landmarks (+ margin).

        Each landmark adds its weight (:meth:`landmark_weights`) to its cell.
        """
        positions, _ = self.landmark_positions()
        weights = self.landmark_weights()
        xy = [positions[:, :2]] + ([np.array([(t.x, t.y) for t in self.trees])]
                                   if self.trees else [])
        xy = np.concatenate(xy) if any(len(a) for a in xy) else np.zeros((1, 2))
        low = np.floor((xy.min(axis=0) - margin) / resolution) * resolution
        high = xy.max(axis=0) + margin
        shape = np.maximum(1, np.ceil((high - low) / resolution).astype(int))
        cells = np.floor((positions[:, :2] - low) / resolution).astype(int)
        counts = np.zeros((shape[1], shape[0]))
        np.add.at(counts, (cells[:, 1], cells[:, 0]), weights)
        return DensityGrid((float(low[0]), float(low[1])), float(resolution), counts)

    # ----------------------------------------------------------------- state file
    def save(self, path):
        """Write the mapper's observations to ``path`` (JSON, written beside and renamed).

        The snapshot holds every frame added so far; when the mapper journals into
        ``path``'s journal (:meth:`start_journal`), the journal is emptied after it. A crash
        between the rename and the emptying is harmless: the snapshot records the sequence
        number of the last frame journaled, and :meth:`load` skips the lines up to it.
        """
        path = Path(path)
        state = {'version': STATE_VERSION, 'rejected': self.rejected,
                 'journal_seq': self._journal_seq, 'map': self.landmarks.state()}
        tmp = path.with_name(path.name + '.tmp')
        # Streamed, not one string of the whole state per save (every state_period): that
        # grew the node's RSS by about 1 MiB a minute (docs/bloom-map.md, Memory and restart).
        with open(tmp, 'w', encoding='utf-8') as handle:
            json.dump(state, handle)
        os.replace(tmp, path)
        if self._journal is not None and self._journal_file == journal_path(path):
            self._journal.truncate(0)   # opened for appending: the next line goes at 0

    def start_journal(self, path):
        """Journal every frame added from now on for the state file ``path``.

        Writes the snapshot (:meth:`save`) first, so the journal starts empty beside a state
        file that holds everything the mapper has now (e.g. what :meth:`load` replayed: a
        journal cut short by a kill is rewritten whole). Each :meth:`add_frame` then appends
        its frame to :func:`journal_path` ``(path)``, flushed; each later :meth:`save` to
        ``path`` empties it. Costs about a millisecond per frame of 200 detections.
        """
        self.close_journal()
        self._journal_file = journal_path(path)
        self._journal = open(self._journal_file, 'a', encoding='utf-8')
        self.save(path)

    def close_journal(self):
        """Stop journaling (the journal file stays as it is)."""
        if self._journal is not None:
            self._journal.close()
        self._journal = self._journal_file = None

    def load(self, path):
        """Replace the observations with those saved in ``path`` and its journal.

        ``path`` (written by :meth:`save`) may be missing when its journal exists (a mapper
        killed before its first snapshot). The journal's frames after the snapshot's are
        integrated in their order, each under its key (a key already in the map replaces
        that frame, as :meth:`add_frame` does: a line replayed twice counts once). A last
        line cut short (killed while writing it) is left out. Returns a :class:`LoadReport`.

        Raises:
            ValueError: the file or the journal is not a mapper's (the message names it).
        """
        path = Path(path)
        journal = journal_path(path)
        try:
            if path.exists() or not journal.exists():
                state = json.loads(path.read_text(encoding='utf-8'))
                if state.get('version') not in STATE_VERSIONS:
                    raise ValueError(f'version {state.get("version")!r}, expected one of '
                                     f'{", ".join(map(str, STATE_VERSIONS))}')
                landmarks = LandmarkMap.from_state(state['map'], gate=self.landmarks.gate,
                                                   keep_frames=self.landmarks.keep_frames)
            else:
                state = {}
                landmarks = LandmarkMap(self.landmarks.gate,
                                        keep_frames=self.landmarks.keep_frames)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
            raise ValueError(f'mapper state {path}: cannot be loaded ({error})') from None
        snapshot_frames = landmarks.frames
        rejected = int(state.get('rejected', 0))
        seq = int(state.get('journal_seq', 0))
        replayed, torn = 0, False
        if journal.exists():
            lines = journal.read_text(encoding='utf-8').split('\n')
            for number, line in enumerate(lines, 1):
                if not line:
                    continue
                try:
                    entry = json.loads(line)
                    entry_seq = int(entry['seq'])
                    key = tuple(entry['key'])
                    points = np.asarray(entry['points'], dtype=np.float64).reshape(-1, 3)
                    entry_rejected = int(entry['rejected'])
                    view = FrameView.from_state(entry['view']) if 'view' in entry else None
                except (ValueError, KeyError, TypeError) as error:
                    if number == len(lines):   # no newline after it: written when killed
                        torn = True
                        break
                    raise ValueError(f'mapper journal {journal}: line {number} is not a '
                                     f'frame ({error})') from None
                if entry_seq <= seq:   # in the snapshot already (see save)
                    continue
                landmarks.integrate(key, points, view)
                rejected += entry_rejected
                seq = entry_seq
                replayed += 1
        self.landmarks = landmarks
        self.rejected = rejected
        self._journal_seq = seq
        return LoadReport(snapshot_frames=snapshot_frames, journal_frames=replayed, torn=torn)
