"""`flower-seg segment ... --ray` on a real local Ray (``ray.init(num_cpus=2)``).

Bags (``--topic``): the same CSV as the single-process run, result bags in order, a killed
worker's chunks retried, and chunks that keep failing reported (and done by a rerun). Image
folders: the same CSV, masks and overlays as the single-process run.
"""

import os
from pathlib import Path
import re
import signal
import threading
import time

import bag_harness as bh
import numpy as np
import pytest

ray = pytest.importorskip('ray')

TOPIC, FAST = bh.TOPIC, bh.FAST
main, rows_of = bh.segment_main, bh.csv_rows


@pytest.fixture(scope='module')
def local_ray():
    # A new local Ray even where a cluster was started on the machine (ray start).
    ray.init(address='local', num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    folder = tmp_path_factory.mktemp('bags')
    frames = bh.sample_frames(96)
    return [bh.record(folder / 'row1', frames * 2, storage='mcap'),
            bh.record(folder / 'row2', frames, storage='sqlite3', compressed='png')]


def test_ray_two_workers_give_the_single_process_csv_and_ordered_result_bags(
        tmp_path, local_ray, bags, model_path, capsys):
    common = ['--topic', TOPIC, '--model', str(model_path), '--chunk-frames', '2'] + FAST
    assert main([str(b) for b in bags] + ['-o', str(tmp_path / 'here')] + common) == 0
    assert main([str(b) for b in bags] + ['-o', str(tmp_path / 'ray'), '--ray', '--workers',
                                          '2', '--write-bag', str(tmp_path / 'res')]
                + common) == 0
    err = capsys.readouterr().err
    assert 'Ray with 2 CPU(s): 2 worker(s), 5 chunk(s)' in err
    here, on_ray = rows_of(tmp_path / 'here' / 'counts.csv'), rows_of(tmp_path / 'ray' /
                                                                      'counts.csv')
    assert len(on_ray) == 9
    drop = ('seconds',)
    assert [{k: v for k, v in r.items() if k not in drop} for r in on_ray] == [
        {k: v for k, v in r.items() if k not in drop} for r in here]
    masks = bh.read_topic(tmp_path / 'res' / 'row1', '/cam/mask')
    assert [t for t, _ in masks] == [bh.log_time_of(i) for i in range(6)]
    assert len(bh.read_topic(tmp_path / 'res' / 'row2', '/cam/flowers')) == 3
    assert len(bh.read_topic(tmp_path / 'res' / 'row2', '/cam/detections')) == 3


def test_ray_on_an_image_folder_gives_the_single_process_csv_and_files(tmp_path, local_ray,
                                                                       model_path, capsys):
    import cv2

    folder = tmp_path / 'photos'
    folder.mkdir()
    for i, frame in enumerate(bh.sample_frames(96)):
        assert cv2.imwrite(str(folder / f'f{i}.png'), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    (folder / 'broken.jpg').write_bytes(b'not a jpeg')
    common = ['--model', str(model_path), '--overlay'] + FAST
    assert main([str(folder), '-o', str(tmp_path / 'here')] + common) == 1
    assert main([str(folder), '-o', str(tmp_path / 'ray'), '--ray', '--workers', '2']
                + common) == 1
    assert 'Ray with 2 CPU(s): 2 worker(s), 4 image(s)' in capsys.readouterr().err
    here, on_ray = (rows_of(tmp_path / name / 'counts.csv') for name in ('here', 'ray'))

    def same(row):
        return {k: v.replace('/ray/', '/here/') for k, v in row.items() if k != 'seconds'}
    assert [same(r) for r in on_ray] == [same(r) for r in here]
    assert [r['status'] for r in here] == ['error', 'ok', 'ok', 'ok']   # broken.jpg first
    for name in ('f0_mask.png', 'f2_overlay.jpg'):
        assert np.array_equal(cv2.imread(str(tmp_path / 'ray' / name)),
                              cv2.imread(str(tmp_path / 'here' / name))), name


def _busy_worker_pids():
    """Return the pids of the Ray actors now running a unit (Ray titles them by the method)."""
    pids = []
    for path in Path('/proc').glob('[0-9]*/cmdline'):
        try:
            title = path.read_bytes().split(b'\0')[0].decode(errors='replace')
        except OSError:
            continue
        if title.strip().startswith('ray::SegmentWorker.process'):
            pids.append(int(path.parent.name))
    return pids


def _kill_a_busy_worker(stop):
    """SIGKILL one actor process while it runs a unit, as a crash would; Ray restarts it.

    Only an actor that is running a unit is killed: one killed while it still loads the
    network (``__init__``) would be restarted with its queued units intact, and the run would
    see no failure at all.
    """
    while not stop.is_set():
        pids = _busy_worker_pids()
        if pids:
            try:
                os.kill(pids[0], signal.SIGKILL)
                return
            except ProcessLookupError:    # it finished that unit just now; look again
                pass
        time.sleep(0.05)


def test_killed_worker_chunks_are_retried_and_nothing_is_lost(tmp_path, local_ray, bags,
                                                              model_path, capsys):
    stop = threading.Event()
    killer = threading.Thread(target=_kill_a_busy_worker, args=(stop,))
    killer.start()
    try:
        rc = main([str(bags[0]), '-o', str(tmp_path / 'out'), '--topic', TOPIC, '--model',
                   str(model_path), '--chunk-frames', '1', '--ray', '--workers', '2',
                   '--retries', '2'] + FAST)
    finally:
        stop.set()
        killer.join()
    err = capsys.readouterr().err
    assert rc == 0, err
    assert re.search(r'failed on worker [01]: .*; retrying \(1/2\)', err), err
    rows = rows_of(tmp_path / 'out' / 'counts.csv')
    assert [r['log_time_ns'] for r in rows] == [str(bh.log_time_of(i)) for i in range(6)]
    assert all(r['status'] == 'ok' for r in rows)


def test_chunks_failing_after_the_retries_are_reported_and_a_rerun_does_them(
        tmp_path, local_ray, bags, model_path, capsys):
    stop = threading.Event()
    killer = threading.Thread(target=_kill_a_busy_worker, args=(stop,))
    argv = [str(bags[0]), '-o', str(tmp_path / 'out'), '--topic', TOPIC, '--model',
            str(model_path), '--chunk-frames', '1', '--ray', '--workers', '2'] + FAST
    killer.start()
    try:
        rc = main(argv + ['--retries', '0'])
    finally:
        stop.set()
        killer.join()
    err = capsys.readouterr().err
    assert rc == 1
    failed = [line for line in err.splitlines() if line.startswith('  failed:')]
    assert failed and all(f'bag {bags[0].resolve()}, topic {TOPIC}' in line
                          for line in failed)
    assert all('failed 1 time(s) on Ray' in line for line in failed)
    kept = rows_of(tmp_path / 'out' / 'counts.csv')
    assert len(kept) == 6 - len(failed)          # the other worker's chunks are all there
    assert main(argv) == 0
    assert f'resuming: {len(kept)} frame(s)' in capsys.readouterr().err
    rows = rows_of(tmp_path / 'out' / 'counts.csv')
    assert [r['log_time_ns'] for r in rows] == [str(bh.log_time_of(i)) for i in range(6)]
