"""The bloom mapper across a kill: its journal (ROS-free) and the real node SIGKILLed mid-row.

The core tests stop a journaling :class:`~flower_seg_ros.core.bloom_map.mapper.BloomMapper`
without a save, as a kill does (the journal file is left as written), and reload it. The ROS
test (ROS_DOMAIN_ID 78) runs ``flower-seg bench-map-node``'s restart runs on a short rendered
row (6 trees, 640 px, ideal detections): the real ``bloom_mapper`` node as a subprocess over
the whole row, then again with a SIGKILL after the middle frame and a restart on the same
``state_file``, the sender holding the frames meanwhile and resending the last half second.
"""

import json

from flower_seg_ros.core.bloom_map.mapper import BloomMapper, journal_path
from flower_seg_ros.core.bloom_map.trees import trees_along_row
import numpy as np
import pytest
from test_bloom_map_core import camera_at, drive, FLOWERS, PER_TREE
from time_limits import limit

DOMAIN_ID = 78
TREES = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
XS = np.arange(-0.5, 3.6, 0.5)


def journaling(path):
    mapper = BloomMapper(TREES)
    mapper.start_journal(path)
    return mapper


def reloaded(path):
    mapper = BloomMapper(TREES)
    return mapper, mapper.load(path)


def test_journal_keeps_every_frame_mapped_since_the_last_snapshot(tmp_path):
    path = tmp_path / 'state.json'
    mapper = journaling(path)
    drive(mapper, xs=XS[:4], noise=0.002)
    mapper.save(path)                       # the snapshot: 4 frames, the journal emptied
    assert journal_path(path).read_text() == ''
    drive(mapper, xs=XS, noise=0.002, seed=1)   # frames 0-3 again (replaced), 4-8 new
    mapper.add_frame((999, 0, 'camera'), camera_at(0.0), [[0, 0, -1.0]])   # one rejected
    # Killed here: no save. The snapshot has 4 frames, the journal the 10 frames since.
    assert len(journal_path(path).read_text().splitlines()) == 10
    loaded, report = reloaded(path)
    assert (report.snapshot_frames, report.journal_frames, report.torn) == (4, 10, False)
    assert loaded.landmarks.frames == mapper.landmarks.frames == len(XS) + 1
    assert loaded.tree_counts()[0].tolist() == mapper.tree_counts()[0].tolist() == PER_TREE
    assert loaded.rejected == mapper.rejected == 1
    # The journal's points are the points as integrated (the snapshot's are rounded to 1 um):
    # the landmarks sit where the killed mapper had them, but for the order of the sums.
    np.testing.assert_allclose(np.sort(loaded.landmark_positions()[0], axis=0),
                               np.sort(mapper.landmark_positions()[0], axis=0), atol=1e-12)


def test_a_frame_given_again_unchanged_changes_nothing_and_is_not_journaled(tmp_path):
    path = tmp_path / 'state.json'
    mapper = journaling(path)
    drive(mapper, noise=0.002)
    positions = mapper.landmark_positions()[0].copy()
    lines = journal_path(path).read_text()
    camera = camera_at(float(XS[3]))
    key = (103, 0, 'camera')
    points = mapper.landmarks._frames[key][1]
    update = mapper.add_frame(key, camera, camera.inverse().apply(points) * 3.0)
    assert update.repeated and not update.replaced and update.observations == len(points)
    np.testing.assert_array_equal(mapper.landmark_positions()[0], positions)
    assert journal_path(path).read_text() == lines
    # A point moved by a millimetre is a change: the frame is replaced, and journaled.
    moved = points + np.array([0.001, 0.0, 0.0])
    update = mapper.add_frame(key, camera, camera.inverse().apply(moved))
    assert update.replaced and not update.repeated
    assert len(journal_path(path).read_text().splitlines()) == len(lines.splitlines()) + 1


def test_killed_before_the_first_snapshot_and_a_torn_last_line(tmp_path):
    path = tmp_path / 'state.json'
    mapper = journaling(path)
    path.unlink()                           # as if killed before the snapshot's rename
    drive(mapper, noise=0.002)
    journal = journal_path(path)
    lines = journal.read_text().splitlines()
    journal.write_text('\n'.join(lines) + '\n' + lines[-1][:len(lines[-1]) // 2])
    loaded, report = reloaded(path)
    assert (report.snapshot_frames, report.journal_frames, report.torn) == (0, len(XS), True)
    assert loaded.tree_counts()[0].tolist() == PER_TREE
    # Journaling again rewrites the snapshot whole and starts an empty journal: the torn
    # line is gone, and the next kill reloads the same map.
    loaded.start_journal(path)
    assert journal.read_text() == ''
    again, report = reloaded(path)
    assert (report.snapshot_frames, report.journal_frames) == (len(XS), 0)
    assert again.tree_counts()[0].tolist() == PER_TREE


def test_a_snapshot_and_a_journal_not_yet_emptied_count_once(tmp_path):
    # Killed between the snapshot's rename and the journal's truncation: the journal's frames
    # are in the snapshot too; its sequence number says so.
    path = tmp_path / 'state.json'
    mapper = journaling(path)
    drive(mapper, noise=0.002)
    journal = journal_path(path)
    kept = journal.read_text()
    mapper.save(path)
    journal.write_text(kept)
    loaded, report = reloaded(path)
    assert (report.snapshot_frames, report.journal_frames) == (len(XS), 0)
    assert loaded.tree_counts()[0].tolist() == PER_TREE
    # A journal line replayed on a map that has its frame (no sequence number to tell)
    # replaces that frame: a re-delivered frame is never counted twice.
    state = json.loads(path.read_text())
    state['journal_seq'] = 0
    path.write_text(json.dumps(state))
    loaded, report = reloaded(path)
    assert (report.snapshot_frames, report.journal_frames) == (len(XS), len(XS))
    assert loaded.landmarks.frames == len(XS)
    assert loaded.tree_counts()[0].tolist() == PER_TREE
    assert len(loaded.landmarks) == len(FLOWERS)


def test_a_journal_line_broken_in_the_middle_is_a_value_error(tmp_path):
    path = tmp_path / 'state.json'
    mapper = journaling(path)
    drive(mapper)
    journal = journal_path(path)
    lines = journal.read_text().splitlines()
    lines[2] = lines[2][:10]
    journal.write_text('\n'.join(lines) + '\n')
    with pytest.raises(ValueError, match='journal .*line 3 is not a frame'):
        BloomMapper(TREES).load(path)


def test_sealed_frames_count_the_same_and_a_repeat_of_one_is_ignored(tmp_path):
    every = BloomMapper(TREES)
    drive(every, noise=0.002)
    bounded = BloomMapper(TREES, keep_frames=3)
    drive(bounded, noise=0.002)
    assert (bounded.landmarks.frames, bounded.landmarks.held_frames) == (len(XS), 3)
    assert bounded.tree_counts()[0].tolist() == every.tree_counts()[0].tolist() == PER_TREE
    np.testing.assert_allclose(bounded.landmark_positions()[0], every.landmark_positions()[0],
                               atol=1e-12)
    # The first frame is sealed: given again it changes nothing; the last is held: replaced.
    camera = camera_at(float(XS[0]))
    update = bounded.add_frame((100, 0, 'camera'), camera, [[0.0, 0.0, 1.0]])
    assert update.sealed and update.observations == 0 and (100, 0, 'camera') in bounded.landmarks
    assert bounded.tree_counts()[0].tolist() == PER_TREE
    last = (100 + len(XS) - 1, 0, 'camera')
    update = bounded.add_frame(last, camera_at(float(XS[-1])), np.zeros((0, 3)))
    assert update.replaced and not update.sealed
    assert bounded.landmarks.frames == len(XS)
    # The state file holds the 3 frames' observations, the sealed frames' sums and keys.
    path = tmp_path / 'state.json'
    bounded.save(path)
    state = json.loads(path.read_text())
    assert len(state['map']['frames']) == 3 and len(state['map']['sealed']['keys']) == 6
    loaded, _ = reloaded_bounded(path, keep_frames=3)
    assert loaded.tree_counts()[0].tolist() == bounded.tree_counts()[0].tolist()
    np.testing.assert_allclose(loaded.landmark_positions()[0], bounded.landmark_positions()[0],
                               atol=1e-5)
    assert loaded.add_frame((101, 0, 'camera'), camera, [[0.0, 0.0, 1.0]]).sealed
    assert (loaded.landmarks.frames, loaded.landmarks.held_frames) == (len(XS), 3)


def test_a_bounded_journaling_mapper_reloads_as_it_was(tmp_path):
    path = tmp_path / 'state.json'
    mapper = BloomMapper(TREES, keep_frames=2)
    mapper.start_journal(path)
    drive(mapper, xs=XS[:5], noise=0.002)
    mapper.save(path)                       # 2 frames held, 3 sealed in the snapshot
    drive(mapper, xs=XS, noise=0.002, seed=1)   # 0-2 sealed: ignored, 3-4 replaced, 5-8 new
    loaded, report = reloaded_bounded(path, keep_frames=2)
    assert report.snapshot_frames == 5 and report.journal_frames == 6
    assert loaded.landmarks.frames == mapper.landmarks.frames == len(XS)
    assert loaded.landmarks.held_frames == 2
    assert loaded.tree_counts()[0].tolist() == mapper.tree_counts()[0].tolist() == PER_TREE
    # A version 1 state (every frame held, no sealed part) still loads.
    old = BloomMapper(TREES)
    drive(old)
    old.save(path)
    state = json.loads(path.read_text())
    state['version'] = 1
    del state['map']['keep_frames']
    path.write_text(json.dumps(state))
    journal_path(path).unlink()
    loaded, report = reloaded_bounded(path, keep_frames=None)
    assert report.snapshot_frames == len(XS) and loaded.tree_counts()[0].tolist() == PER_TREE


def reloaded_bounded(path, keep_frames):
    mapper = BloomMapper(TREES, keep_frames=keep_frames)
    return mapper, mapper.load(path)


@pytest.mark.timing
def test_sigkilled_mapper_restarted_mid_row_counts_as_an_uninterrupted_one(tmp_path):
    from flower_seg_ros.tools.lib.map_restart import compare, RestartBench, RestartRow
    row = RestartRow(trees=6, width=640, seed=0)
    n = len(row.frames)
    assert n >= 12 and all(len(f[1].detections) for f in row.frames)
    bench = RestartBench(row, tmp_path, DOMAIN_ID, startup_timeout=limit(60.0))
    try:
        a = bench.uninterrupted(rate=10.0)
        b = bench.killed('hold', rate=10.0, resend_s=0.5)
    finally:
        bench.close()
    av, bv = a['values'], b['values']
    assert a['saved'] and b['saved'], (a, b)
    assert int(av['frames_mapped']) == n and a['total'] > 150, av
    # The restarted mapper had the killed one's mapped frames back from its journal (no
    # snapshot since the start: state_period 10 s), got the resent ones and the rest, and
    # left the resent frames it had as they were (unchanged) instead of adding them.
    assert int(bv['frames_reloaded']) + int(bv['frames_from_journal']) >= n // 2 - 2, bv
    assert int(bv['frames_from_journal']) >= 1, bv
    assert int(bv['frames_in_map']) == n, bv
    assert int(bv['frames_repeated']) >= 1, bv
    assert int(bv['frames_replaced']) == int(bv['frames_repeated']), bv
    assert int(bv['frames_received']) == n - b['kill_at'] + b['resent'], (bv, b)
    # The same frames in the same order, the journal's points exact: the same map.
    assert compare(a['counts'], b['counts']) == (0, 0.0), (a['counts'], b['counts'])
    assert b['counts'] == a['counts'] and int(bv['flowers']) == int(av['flowers']), (av, bv)
