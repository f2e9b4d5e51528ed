"""The restart phase of ``flower-seg bench-map-node``: per-tree counts over a SIGKILL; its soak.

:class:`RestartRow`: a row of ``--restart-trees`` trees at ``--restart-width`` px rendered
here, every frame's ideal detections (each visible blossom's pixels, from the truth:
``bench_map.ideal_rays``' detections) as the segmenter's ``vision_msgs/Detection2DArray``,
with the frame's ``camera_info`` and the camera's pose (``map -> camera_optical_frame`` on
``/tf`` at the frame's stamp).

:class:`RestartBench` sends them, reliable, into the real mapper (a subprocess:
:func:`~.map_node_harness.start_node`), one frame every 1 / ``--restart-rate`` s
(:func:`restart_phase`). Run *uninterrupted*: one mapper over the whole row, then ``~/save``.
Run *hold*: the same frames; after the middle frame the mapper is killed with SIGKILL and
started again with the same ``state_file``; the sender holds the next frames until the new
mapper's subscriptions have matched, then resends the last ``--resend`` s of frames (those the
killed mapper had received but not yet mapped; the ones it had mapped come back from its
journal, and a frame that comes again unchanged changes nothing, as its header says) and goes
on. Run *drop* (as a camera that does not wait): frames at the drive's own rate, the sender
going on while the mapper is down, so those frames are lost. Printed: the per-tree counts'
largest difference to the uninterrupted run (:func:`compare`; target
:data:`TARGET_COUNT_DIFFERENCE`, 1 %), the totals (a frame counted twice would add flowers),
the frames the restarted mapper reloaded (snapshot, journal) and got again; and the mapper's
CPU per frame of 200 detections with and without the journal (:func:`journal_cost`, in this
process, ROS-free).

:func:`mapper_soak_phase` (``--phase mapper-soak``): the same row looped into one mapper at
``--soak-rate`` for ``--soak-minutes``, re-stamped per pass as the replay: the mapper's RSS
(target: its peaks grow by at most 5 %), its frames (held and sealed) and flowers at the end
of the warm-up and at the end. The samples go to ``soak_rss.csv`` in the work folder.
"""

import math
import pathlib
import signal
import time

from flower_seg_ros.tools.lib.map_node_harness import _int, _mb, _read_counts, \
    _rss_figures, _set_stamp, _write_samples, camera_info_of, Client, MAPPER_NAME, \
    start_node, TARGET_RSS_DRIFT
from flower_seg_ros.tools.lib.ros_domain import rss_bytes, stop_node_process

TARGET_COUNT_DIFFERENCE = 0.01
CAMERA_FRAME = 'camera_optical_frame'


class RestartRow:
    """A rendered row's frames as the mapper gets them: detections, camera_info, the pose."""

    def __init__(self, trees=20, width=1280, seed=0):
        from flower_seg_ros import segmenter_messages
        from flower_seg_ros.core.bloom_map.trees import trees_along_row
        from flower_seg_ros.core.counting import FlowerInstance
        from flower_seg_ros.core.synthetic.row import frame_detections, RowDrive
        from std_msgs.msg import Header
        self.drive = RowDrive(trees=trees, image_width=width,
                              image_height=int(round(width * 3 / 4)), seed=seed)
        c = self.drive.config
        self.trees = trees_along_row((0.0, c.camera_range), 0.0, c.tree_spacing, c.trees)
        self.frames = []   # (stamp ns, Detection2DArray, CameraInfo, TFMessage)
        for frame in self.drive.frames():
            # The ideal detections of bench_map.ideal_rays: each visible blossom's pixels.
            found = [d for d in frame_detections(frame.instances) if self.drive.visible[d[0]]]
            instances = [FlowerInstance(area=a, centroid=ce, bbox=b) for _, a, ce, b in found]
            header = Header(frame_id=CAMERA_FRAME)
            _set_stamp(header.stamp, frame.stamp_ns)
            detections = segmenter_messages.detections_msg(header, instances,
                                                           [1.0] * len(instances))
            info = camera_info_of(c)
            info.header = header
            self.frames.append((frame.stamp_ns, detections, info, self._tf(frame)))

    def _tf(self, frame):
        from geometry_msgs.msg import TransformStamped
        from tf2_msgs.msg import TFMessage
        pose = self.drive.odometry_camera_to_map(frame.index)
        msg = TransformStamped()
        _set_stamp(msg.header.stamp, frame.stamp_ns)
        msg.header.frame_id, msg.child_frame_id = 'map', CAMERA_FRAME
        t, q = pose.translation, pose.quaternion()
        msg.transform.translation.x, msg.transform.translation.y, \
            msg.transform.translation.z = (float(v) for v in t)
        msg.transform.rotation.x, msg.transform.rotation.y, msg.transform.rotation.z, \
            msg.transform.rotation.w = (float(v) for v in q)
        return TFMessage(transforms=[msg])

    def write_trees(self, path):
        from flower_seg_ros.core.bloom_map.trees import write_trees
        write_trees(path, self.trees)


class RestartBench:
    """The restart phase's runs of the real mapper over a :class:`RestartRow`."""

    TOPICS = ('detections', 'camera_info', '/tf')

    def __init__(self, row, workdir, domain_id, startup_timeout=120.0, log=print):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo
        from tf2_msgs.msg import TFMessage
        from vision_msgs.msg import Detection2DArray
        self.row, self.workdir, self.domain_id = row, pathlib.Path(workdir), domain_id
        self.startup_timeout, self.log = startup_timeout, log
        self.trees_file = self.workdir / 'restart_trees.csv'
        row.write_trees(self.trees_file)
        self.client = Client(domain_id, name='bench_map_node_restart')
        # Reliable with a history as long as the row: nothing is lost on the way to a live
        # subscription (the mapper keeps 50 in its own).
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.publishers = {
            'detections': self.client.publisher(Detection2DArray, 'detections', reliable),
            'camera_info': self.client.publisher(CameraInfo, 'camera_info', reliable),
            '/tf': self.client.publisher(TFMessage, '/tf', QoSProfile(depth=100))}

    def close(self):
        self.client.close()

    def _launch(self, name, log_name=None, extra=None):
        """Start run ``name``'s mapper (its state file, its counts file; log ``log_name``)."""
        parameters = {'trees_file': self.trees_file,
                      'state_file': self.workdir / f'{name}_state.json',
                      'output_file': self.workdir / f'{name}_counts.csv',
                      'tf_timeout': 1.0, 'state_period': 10.0}
        parameters.update(extra or {})
        # UDP only: a SIGKILLed subscriber restarted over Fast DDS's shared memory can match
        # the publishers here and receive nothing (see config/fastdds_loopback_udp.xml).
        return start_node('bloom_mapper_node', self.domain_id, parameters,
                          self.workdir / f'{log_name or name}_mapper.log',
                          profile='fastdds_loopback_udp.xml')

    def _start(self, name, log_name=None, extra=None):
        matched = dict(self.client.matched)
        process = self._launch(name, log_name, extra)
        started = time.monotonic()
        # A new mapper is there when each of its subscriptions has matched a publisher here.
        up = self.client.spin_until(
            lambda: all(self.client.matched[t] > matched[t] for t in self.TOPICS),
            self.startup_timeout, [process])
        if not up:
            stop_node_process(process)
            raise RuntimeError(f'the mapper did not subscribe in time (log: '
                               f'{self.workdir / f"{log_name or name}_mapper.log"})')
        self.client.spin_for(0.3)   # the reader's side of the match, too
        return process, time.monotonic() - started

    def _send(self, index):
        _, detections, info, tf = self.row.frames[index]
        self.publishers['/tf'].publish(tf)
        self.publishers['camera_info'].publish(info)
        self.publishers['detections'].publish(detections)

    def _paced(self, indices, rate, process=None, until=None):
        """Send frames ``indices`` at ``rate``; stop before the first one ``until()`` holds."""
        period = 1.0 / rate
        began = time.monotonic()
        sent = []
        for n, index in enumerate(indices):
            if until is not None and until():
                break
            due = began + n * period
            self.client.spin_until(lambda due=due: time.monotonic() >= due, period + 1.0,
                                   [process] if process is not None else [])
            self._send(index)
            sent.append(index)
        return sent

    def _finish(self, name, process, expected=None):
        """Wait for the mapper to map what it got, ``~/save``, read the counts; stop it."""
        last = time.monotonic()

        def settled():
            values = self.client.values(MAPPER_NAME)
            if self.client.since(MAPPER_NAME) < last + 1.2 or _int(values, 'queue'):
                return False
            received = _int(values, 'frames_received')
            return expected is None or received >= expected

        if not self.client.spin_until(settled, 30.0, [process]):
            self.log(f'  {name}: the mapper had not mapped everything after 30 s')
        values = dict(self.client.values(MAPPER_NAME))
        response = self.client.call_save()
        code = stop_node_process(process)
        counts = _read_counts(self.workdir / f'{name}_counts.csv')
        return {'values': values, 'saved': bool(response and response.success),
                'exit': code, 'counts': counts, 'total': sum(counts.values())}

    def uninterrupted(self, rate):
        """Run one mapper over every frame; return its figures."""
        name = 'uninterrupted'
        process, _ = self._start(name)
        sent = self._paced(range(len(self.row.frames)), rate, process)
        result = self._finish(name, process, expected=len(sent))
        result['sent'] = len(sent)
        return result

    def killed(self, mode, rate, resend_s=2.0, kill_at=None):
        """Run with a SIGKILL after frame ``kill_at`` (default the middle); return figures.

        ``mode`` ``'hold'``: the frames after the kill wait for the restarted mapper's
        subscriptions, and the last ``resend_s`` seconds' frames before the kill are sent
        again first. ``'drop'``: the sender goes on at ``rate`` meanwhile; frames sent before
        the restarted mapper has matched are lost.
        """
        name = mode
        n = len(self.row.frames)
        kill_at = n // 2 if kill_at is None else kill_at
        process, _ = self._start(name)
        first = self._paced(range(kill_at), rate, process)
        before = dict(self.client.values(MAPPER_NAME))
        process.send_signal(signal.SIGKILL)
        process.wait()
        killed_at = time.monotonic()
        result = {'kill_at': kill_at, 'mapped_before_kill_diag': _int(before, 'frames_mapped')}
        if mode == 'hold':
            process, _ = self._start(name, log_name=name + '_restarted')
            result['down_s'] = time.monotonic() - killed_at
            resend = min(kill_at, int(math.ceil(resend_s * rate)))
            rest = list(range(kill_at - resend, n))
            sent = self._paced(rest, rate, process)
            result.update(resent=resend, lost_while_down=0)
        else:
            matched = dict(self.client.matched)
            process = self._launch(name, log_name=name + '_restarted')

            def up():
                return all(self.client.matched[t] > matched[t] for t in self.TOPICS)

            # The camera goes on: frames sent before the new mapper matched reach nobody.
            lost = self._paced(range(kill_at, n), rate, process, until=up)
            result['down_s'] = time.monotonic() - killed_at
            result['lost_while_down'] = len(lost)
            self.client.spin_for(0.3)
            sent = self._paced(range(kill_at + len(lost), n), rate, process)
            result['resent'] = 0
            if not up():
                self.log('  drop: the row ended before the restarted mapper had subscribed')
        result.update(self._finish(name, process, expected=len(sent)))
        result['sent'] = len(first) + len(sent) + result['lost_while_down']
        return result


def mapper_soak(bench, minutes, rate, warmup, sample_interval=1.0, extra=None):
    """Loop ``bench``'s row into one mapper at ``rate`` for ``minutes``; return the figures.

    Every pass re-stamps the row's frames (detections, camera_info, pose) by the pass's
    offset, so they are new frames of the same flowers at the same places: the map's flowers
    stay, its frames grow. The mapper's RSS is sampled every ``sample_interval`` s; the
    diagnostics are read at the end of the warm-up and at the end.
    """
    row = bench.row
    n = len(row.frames)
    span = row.frames[-1][0] - row.frames[0][0] + int(1e9 / row.drive.config.rate)
    process, _ = bench._start('soak', extra=extra)
    samples, at_warmup = [], None
    began = time.monotonic()
    period = 1.0 / rate
    sent = 0
    try:
        while time.monotonic() - began < minutes * 60.0:
            offset = (sent // n) * span
            stamp, detections, info, tf = row.frames[sent % n]
            for msg in (detections, info):
                _set_stamp(msg.header.stamp, stamp + offset)
            _set_stamp(tf.transforms[0].header.stamp, stamp + offset)
            due = began + sent * period
            while time.monotonic() < due:
                now = time.monotonic()
                if not samples or now - samples[-1][0] >= sample_interval:
                    samples.append((now, rss_bytes(process.pid)))
                    if at_warmup is None and now - began >= warmup:
                        at_warmup = dict(bench.client.values(MAPPER_NAME))
                bench.client.executor.spin_once(timeout_sec=min(max(due - now, 0.0), 0.005))
            if process.poll() is not None:
                raise RuntimeError(f'the mapper exited with status {process.returncode}')
            bench._send(sent % n)
            sent += 1
        publish_time = time.monotonic() - began
        result = bench._finish('soak', process, expected=sent)
    finally:
        if process.poll() is None:
            stop_node_process(process)
    state = bench.workdir / 'soak_state.json'
    result.update(sent=sent, passes=sent / n, publish_time=publish_time,
                  at_warmup=at_warmup or {}, state_bytes=state.stat().st_size,
                  rss=_rss_figures(samples, began + warmup), extra=dict(extra or {}))
    _write_samples(bench.workdir / 'soak_rss.csv', {'mapper': samples}, began)
    return result


def mapper_soak_phase(args, workdir, log=print):
    """Run the mapper-only soak on the restart phase's row; print and return the figures."""
    extra = {}
    for param in args.mapper_param:
        name, _, value = param.partition(':=')
        extra[name] = value
    log(f'mapper soak: rendering a row of {args.restart_trees} trees at {args.restart_width} '
        'px (ideal detections) ...')
    row = RestartRow(trees=args.restart_trees, width=args.restart_width, seed=args.seed)
    bench = RestartBench(row, workdir, args.domain_id, startup_timeout=args.startup_timeout)
    try:
        f = mapper_soak(bench, args.soak_minutes, args.soak_rate, args.warmup,
                        args.sample_interval, extra)
    finally:
        bench.close()
    w, v, r = f['at_warmup'], f['values'], f['rss']
    given = ', '.join(f'{k}:={val}' for k, val in extra.items()) or 'defaults'
    log(f'\nmapper soak ({given}): {f["sent"]} frames of {len(row.frames)} ({f["passes"]:.1f} '
        f'passes of the row, {sum(len(x[1].detections) for x in row.frames) / len(row.frames):.0f}'
        f' detections per frame) sent in {f["publish_time"]:.0f} s '
        f'({f["sent"] / f["publish_time"]:.1f} Hz); figures after the {args.warmup:g} s warm-up:')
    ok = r is not None and r['peak_drift'] <= TARGET_RSS_DRIFT
    if r is not None:
        log(f'  mapper RSS: at start {_mb(r["start"]):.0f} MiB; after warm-up first '
            f'{_mb(r["first"]):.1f} MiB, last {_mb(r["last"]):.1f} MiB, max {_mb(r["max"]):.1f}'
            f' MiB; drift {r["drift"]:+.2%}, peaks (last third vs first third) '
            f'{r["peak_drift"]:+.2%} (target: peaks grow <= {TARGET_RSS_DRIFT:.0%})')
    for label, values in (('at the end of the warm-up', w), ('at the end', v)):
        log(f'  {label}: mapped {_int(values, "frames_mapped")}, frames in the map '
            f'{_int(values, "frames_in_map")} (detections held: {_int(values, "frames_held")}),'
            f' flowers {_int(values, "flowers")}, dropped {_int(values, "frames_dropped")}, '
            f'skipped without a transform {_int(values, "skipped_no_transform")}')
    log(f'  state file after ~/save: {f["state_bytes"] / 1024:.0f} KiB; per-tree total '
        f'{f["total"]} flowers')
    f['ok'] = ok
    return f


def journal_cost(row, workdir, repeats=20):
    """Return the median CPU seconds of a frame of 200 detections, without and with journal.

    Each into the map of ``row`` (a :class:`RestartRow`: its ideal detections mapped first),
    the association's and the journal's time (the rays are given), one core, ROS-free.
    """
    import numpy as np

    from flower_seg_ros import bloom_map_messages
    from flower_seg_ros.core.bloom_map.mapper import BloomMapper
    drive = row.drive
    c = drive.config
    model = bloom_map_messages.camera_model(row.frames[0][2])
    row_rays = [bloom_map_messages.detection_rays(model, f[1]) for f in row.frames]
    rng = np.random.default_rng(0)
    # Rays through 200 pixels spread over the image: all meet the canopy.
    pixels = np.stack([rng.uniform(0, c.image_width, 200), rng.uniform(0, c.image_height, 200),
                       np.ones(200)], axis=1)
    rays = pixels @ np.linalg.inv(c.camera_matrix()).T
    times = {}
    for journaled in (False, True):
        mapper = BloomMapper(row.trees)
        for index, frame_rays in enumerate(row_rays):
            mapper.add_frame(('row', index), drive.odometry_camera_to_map(index), frame_rays)
        if journaled:
            mapper.start_journal(pathlib.Path(workdir) / 'journal_cost_state.json')
        n = len(row.frames)
        seconds = []
        for repeat in range(repeats):
            pose = drive.odometry_camera_to_map(repeat % n)
            started = time.process_time()
            mapper.add_frame(('cost', repeat), pose, rays)
            seconds.append(time.process_time() - started)
        mapper.close_journal()
        times[journaled] = float(np.median(seconds))
    return times[False], times[True]


def compare(a, b):
    """Return the per-tree counts ``b`` - ``a``: the largest difference and largest fraction.

    ``a`` and ``b`` map tree id -> flowers (a tree missing from ``b`` has none); the
    fraction is the difference over ``a``'s count (over 1 for a tree ``a`` has none on).
    """
    differences = [(b.get(tree, 0) - count, count) for tree, count in a.items()]
    if not differences:
        return 0, 0.0
    worst = max((d for d, _ in differences), key=abs)
    relative = max((d / max(1, c) for d, c in differences), key=abs)
    return worst, relative


def restart_phase(workdir, domain_id, trees=20, width=1280, seed=0, rate=10.0, resend=2.0,
                  modes=('hold', 'drop'), startup_timeout=120.0, log=print):
    """Run the uninterrupted run and one killed run per mode; return the figures (a dict)."""
    log(f'restart: rendering a row of {trees} trees at {width} px (ideal detections) ...')
    row = RestartRow(trees=trees, width=width, seed=seed)
    n = len(row.frames)
    detections = sum(len(f[1].detections) for f in row.frames)
    drive_rate = row.drive.config.rate
    log(f'restart: {n} frames ({detections} detections, {detections / n:.0f} per frame; the '
        f'drive at {drive_rate:g} Hz)')
    bench = RestartBench(row, workdir, domain_id, startup_timeout=startup_timeout, log=log)
    figures = {'frames': n, 'detections': detections, 'rate': rate, 'drive_rate': drive_rate,
               'runs': {}, 'journal_cost': journal_cost(row, workdir)}
    try:
        figures['runs']['uninterrupted'] = bench.uninterrupted(rate)
        for mode in modes:
            figures['runs'][mode] = bench.killed(mode, rate if mode == 'hold' else drive_rate,
                                                 resend_s=resend)
    finally:
        bench.close()
    _print_restart(figures, log)
    return figures


def _print_restart(f, log):
    runs = f['runs']
    a = runs['uninterrupted']
    av = a['values']
    log(f'\nrestart: {f["frames"]} frames of ideal detections, reliable, at {f["rate"]:g} Hz '
        f'(the drop run at the drive\'s {f["drive_rate"]:g} Hz)')
    without, journaled = f['journal_cost']
    log(f'  mapper CPU per frame of 200 detections (association, one core): '
        f'{1000 * without:.1f} ms, with the journal {1000 * journaled:.1f} ms')
    log(f'  uninterrupted: {a["total"]} flowers on {len(a["counts"])} trees '
        f'({_int(av, "flowers")} landmarks, {_int(av, "frames_in_map")} frames in the map, '
        f'{_int(av, "frames_mapped")} mapped of {a["sent"]} sent)')
    ok = True
    for mode in ('hold', 'drop'):
        if mode not in runs:
            continue
        b = runs[mode]
        v = b['values']
        worst, relative = compare(a['counts'], b['counts'])
        log(f'  {mode}: SIGKILL after frame {b["kill_at"]} of {f["frames"]}, mapper down '
            f'{b["down_s"]:.1f} s; restarted mapper reloaded {_int(v, "frames_reloaded")} '
            f'frames from the snapshot + {_int(v, "frames_from_journal")} from the journal, '
            f'received {_int(v, "frames_received")} (resent {b["resent"]}, '
            f'{_int(v, "frames_replaced")} of them frames it had, {_int(v, "frames_repeated")} '
            f'unchanged), lost while down '
            f'{b["lost_while_down"]}; {_int(v, "frames_in_map")} frames in the map')
        log(f'    {b["total"]} flowers on the trees vs {a["total"]} uninterrupted '
            f'({b["total"] - a["total"]:+d}, {(b["total"] - a["total"]) / max(1, a["total"]):+.2%}'
            f'), landmarks {_int(v, "flowers")} vs {_int(av, "flowers")}; per tree the '
            f'largest difference {worst:+d} flowers, the largest relative {relative:+.1%} '
            f'(target within +-{TARGET_COUNT_DIFFERENCE:.0%})')
        if mode == 'hold':
            ok = ok and abs(relative) <= TARGET_COUNT_DIFFERENCE and b['total'] <= a['total'] \
                and _int(v, 'frames_in_map') == f['frames']
    f['ok'] = ok
    return ok
