"""``flower-seg bench-map-node``: the bloom mapper's memory in a long replay, counts over SIGKILL.

Both nodes run as subprocesses (``python -m flower_seg_ros.segmenter_node``, ``python -m
flower_seg_ros.bloom_mapper_node``) on their own ROS domain with the loopback-only Fast DDS
profile, as ``flower-seg bench-node`` runs the segmenter; their logs go to files in the work
folder (``--workdir``, else a temporary one).

1. ``replay`` (memory): a simulated row (``--drive DIR`` from ``flower-seg simulate-row``,
   else one rendered here: ``--trees`` trees, ``--width`` px JPEG frames at ``--rate`` Hz) is
   replayed in a loop for ``--minutes``: its images on ``image/compressed`` (or ``image``)
   and its ``camera_info`` (sensor-data QoS, as a camera driver publishes them), its ``/tf``
   and ``/tf_static``, at the bag's own pace. Each pass shifts every stamp (headers and
   transforms alike) by the pass's offset, so the segmenter and the mapper see new frames
   whose transforms agree with them; the map re-maps the same flowers at the same positions
   (association merges them). The segmenter segments what it can (it drops the frames that
   arrive while it is busy, counted) and the mapper maps its ``detections`` onto the trees of
   the drive's ``trees.csv``. Both processes' RSS (``/proc/PID/status``) is sampled every
   ``--sample-interval`` s; after ``--warmup`` s: first, last, max, the drift (last - first) /
   first and the drift of the peaks (the last third's max against the first third's, as
   bench-node), target: the peaks grow by at most 5 %, and both nodes' frame counters from
   ``/diagnostics``. The samples go to ``replay_rss.csv`` in the work folder.
2. ``restart`` (SIGKILL): a row of ``--restart-trees`` trees at ``--restart-width`` px is
   rendered here and every frame's ideal detections (each visible blossom's pixels, from the
   truth: ``bench_map.ideal_rays``' detections) are published as the segmenter's
   ``vision_msgs/Detection2DArray``, reliable, with the frame's ``camera_info`` and the
   camera's pose (``map -> camera_optical_frame`` on ``/tf`` at the frame's stamp), one frame
   every 1 / ``--restart-rate`` s. Run *uninterrupted*: one mapper over the whole row, then
   ``~/save``. Run *hold*: the same frames; after the middle frame the mapper is killed with
   SIGKILL and started again with the same ``state_file``; the sender holds the next frames
   until the new mapper's subscriptions have matched, then resends the last ``--resend`` s of
   frames (those the killed mapper had received but not yet mapped; the ones it had mapped
   come back from its journal, and a frame that comes again unchanged changes nothing, as
   its header says) and goes on.
   Run *drop* (as a camera that does not wait): frames at the drive's own rate, the sender
   going on while the mapper is down, so those frames are lost. Printed: the per-tree counts'
   largest difference to the uninterrupted run (target 1 %), the totals (a frame counted twice
   would add flowers), the frames the restarted mapper reloaded (snapshot, journal) and got
   again. Also printed: the mapper's CPU per frame of 200 detections with and without the
   journal.
3. ``mapper-soak`` (not part of ``both``): the restart phase's row looped into one mapper at
   ``--soak-rate`` for ``--soak-minutes``, re-stamped per pass as the replay: the mapper's RSS,
   its frames (held and sealed) and flowers at the end of the warm-up and at the end.
"""

import argparse
import contextlib
import csv
import math
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time

from flower_seg_ros.tools.bench_node import rss_bytes
from flower_seg_ros.tools.lib.ros_domain import _ros_env

HELP = ('Benchmark the bloom_mapper node: RSS of segmenter + mapper over a looping replay, '
        'per-tree counts across a SIGKILL of the mapper.')

TARGET_RSS_DRIFT = 0.05
TARGET_COUNT_DIFFERENCE = 0.01
MAPPER_NAME = '/bloom_mapper'
SEGMENTER_NAME = '/segmenter'
CAMERA_FRAME = 'camera_optical_frame'


def add_arguments(parser):
    """Add the bench-map-node options to ``parser``."""
    parser.add_argument('--phase', choices=('replay', 'restart', 'both', 'mapper-soak'),
                        default='both',
                        help='what to run: both = replay then restart (default); '
                             'mapper-soak = the mapper alone fed the restart row in a loop')
    parser.add_argument('--minutes', type=float, default=10.0,
                        help='replay: minutes of looping replay, warm-up included (default 10)')
    parser.add_argument('--warmup', type=float, default=60.0,
                        help='replay: seconds before the RSS figures start (default 60)')
    parser.add_argument('--drive', default=None, metavar='DIR',
                        help='replay: a flower-seg simulate-row folder (DIR/bag, trees.csv); '
                             'default: render one')
    parser.add_argument('--trees', type=int, default=10,
                        help='replay: trees of the rendered row (default 10)')
    parser.add_argument('--width', type=int, default=1920,
                        help='replay: image width of the rendered row, px (default 1920, '
                             "height 3/4: simulate-row's default camera)")
    parser.add_argument('--rate', type=float, default=2.0,
                        help='replay: frames per second of the rendered row (default 2)')
    parser.add_argument('--seed', type=int, default=0, help="the rows' seed (default 0)")
    parser.add_argument('--sample-interval', type=float, default=1.0,
                        help='replay: seconds between RSS samples (default 1)')
    parser.add_argument('--segmenter-param', action='append', default=[],
                        metavar='NAME:=VALUE',
                        help='replay: extra segmenter parameter, e.g. scale:=0.5 (repeatable)')
    parser.add_argument('--mapper-param', action='append', default=[], metavar='NAME:=VALUE',
                        help='replay: extra bloom_mapper parameter, e.g. keep_frames:=20 '
                             '(repeatable)')
    parser.add_argument('--restart-trees', type=int, default=20,
                        help='restart: trees of the row (default 20)')
    parser.add_argument('--restart-width', type=int, default=1280,
                        help='restart: image width, px (default 1280, height 3/4)')
    parser.add_argument('--restart-rate', type=float, default=10.0,
                        help='restart: frames per second sent in the uninterrupted and hold '
                             "runs (default 10; the drop run sends at the drive's rate)")
    parser.add_argument('--resend', type=float, default=2.0,
                        help='restart, hold run: seconds of frames sent again after the '
                             'restart (default 2)')
    parser.add_argument('--soak-minutes', type=float, default=5.0,
                        help='mapper-soak: minutes (default 5)')
    parser.add_argument('--soak-rate', type=float, default=10.0,
                        help='mapper-soak: frames per second (default 10)')
    parser.add_argument('--domain-id', type=int, default=88,
                        help='ROS_DOMAIN_ID of the nodes and this process (default 88)')
    parser.add_argument('--workdir', default=None, metavar='DIR',
                        help='keep the rendered rows, state files and node logs here '
                             '(default: a temporary folder, removed)')
    parser.add_argument('--startup-timeout', type=float, default=120.0,
                        help='seconds to wait for a node to come up (default 120)')


def _mb(value):
    return value / 2**20


# ----------------------------------------------------------------- processes
def start_node(module, domain_id, parameters, log_path):
    """Start ``python -m flower_seg_ros.<module>`` with ``-p NAME:=VALUE`` per parameter.

    stdout and stderr go to ``log_path`` (appended): a pipe nobody reads would fill up and
    block the node over a long run.
    """
    command = [sys.executable, '-m', 'flower_seg_ros.' + module, '--ros-args']
    for name, value in parameters.items():
        command += ['-p', f'{name}:={value}']
    log = open(log_path, 'a')
    try:
        return subprocess.Popen(command, env=_ros_env(domain_id), stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
    finally:
        log.close()


def stop_node(process, timeout=15.0):
    """SIGINT ``process`` (the nodes save on the way out); return its exit status."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    try:
        return process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        return process.wait()


def _log_tail(path, lines=15):
    try:
        return '\n'.join(pathlib.Path(path).read_text(errors='replace').splitlines()[-lines:])
    except OSError:
        return ''


class Client:
    """This process's ROS end: publishers, the ``/diagnostics`` of both nodes, services."""

    def __init__(self, domain_id, name='bench_map_node'):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        os.environ.update({k: v for k, v in _ros_env(domain_id).items()
                           if k in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'AMENT_PREFIX_PATH')})
        os.environ.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.diagnostics = {}   # node name -> (monotonic receipt time, key -> value)
        self.matched = {}       # topic -> publications matched so far (total_count)
        from diagnostic_msgs.msg import DiagnosticArray
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)

    def _on_diag(self, msg):
        for status in msg.status:
            node, separator, _ = status.name.rpartition(': ')
            if separator:
                self.diagnostics[node] = (time.monotonic(),
                                          {kv.key: kv.value for kv in status.values})

    def values(self, node):
        """Return the last diagnostics values of ``node`` (a dict, empty before any)."""
        return self.diagnostics.get(node, (0.0, {}))[1]

    def since(self, node):
        """Return when (monotonic) the last diagnostics of ``node`` came, 0 before any."""
        return self.diagnostics.get(node, (0.0, {}))[0]

    def publisher(self, msg_type, topic, qos):
        """Create a publisher whose matched subscriptions are counted in :attr:`matched`."""
        from rclpy.event_handler import PublisherEventCallbacks
        self.matched[topic] = 0

        def on_matched(info, topic=topic):
            self.matched[topic] = max(self.matched[topic], int(info.total_count))

        return self.node.create_publisher(
            msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(matched=on_matched))

    def spin_until(self, predicate, timeout, processes=()):
        """Spin until ``predicate()`` or ``timeout`` s; RuntimeError if a process exits."""
        deadline = time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            for process in processes:
                if process.poll() is not None:
                    raise RuntimeError(f'{" ".join(process.args[2:3])} exited with status '
                                       f'{process.returncode}')
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def spin_for(self, seconds):
        self.spin_until(lambda: False, seconds)

    def call_save(self, timeout=30.0):
        """Call the mapper's ``~/save``; return its response (None when it did not answer)."""
        from std_srvs.srv import Trigger
        client = self.node.create_client(Trigger, MAPPER_NAME + '/save')
        try:
            if not self.spin_until(client.service_is_ready, timeout):
                return None
            future = client.call_async(Trigger.Request())
            self.spin_until(future.done, timeout)
            return future.result() if future.done() else None
        finally:
            self.node.destroy_client(client)

    def close(self):
        import rclpy
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)


def _int(values, key):
    try:
        return int(float(values.get(key, 0)))
    except ValueError:
        return 0


# ----------------------------------------------------------------- replay
def _render_row(out, trees, width, rate, seed):
    from flower_seg_ros.tools import simulate_row
    parser = argparse.ArgumentParser()
    simulate_row.add_arguments(parser)
    code = simulate_row.run(parser.parse_args(
        ['-o', str(out), '--trees', str(trees), '--width', str(width), '--rate', str(rate),
         '--seed', str(seed), '--no-progress']))
    if code != 0:
        raise RuntimeError(f'simulate-row failed (status {code})')


def read_replay(bag):
    """Return the bag's messages as ``(bag time ns, topic, rclpy message, stamps)``, in order.

    ``stamps`` are the message's original header stamps (ns): the header's, or each
    transform's for a TFMessage; the replay re-stamps from them on every pass.
    """
    from rclpy.serialization import deserialize_message
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image
    from tf2_msgs.msg import TFMessage
    types = {'sensor_msgs/msg/CompressedImage': CompressedImage,
             'sensor_msgs/msg/Image': Image, 'sensor_msgs/msg/CameraInfo': CameraInfo,
             'tf2_msgs/msg/TFMessage': TFMessage}
    messages = []
    with AnyReader([pathlib.Path(bag)]) as reader:
        for connection, log_time, raw in reader.messages():
            msg_type = types.get(connection.msgtype)
            if msg_type is None or (msg_type is Image and 'depth' in connection.topic):
                continue
            msg = deserialize_message(bytes(raw), msg_type)
            if msg_type is TFMessage:
                stamps = [_ns(t.header.stamp) for t in msg.transforms]
            else:
                stamps = [_ns(msg.header.stamp)]
            messages.append((int(log_time), connection.topic, msg, stamps))
    messages.sort(key=lambda m: m[0])
    return messages


def _ns(stamp):
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def _set_stamp(stamp, ns):
    stamp.sec, stamp.nanosec = divmod(int(ns), 10**9)


def _restamp(msg, stamps, offset):
    if hasattr(msg, 'transforms'):
        for transform, ns in zip(msg.transforms, stamps):
            _set_stamp(transform.header.stamp, ns + offset)
    else:
        _set_stamp(msg.header.stamp, stamps[0] + offset)


def _rss_figures(samples, warmup_end, second_half=None):
    """RSS figures of ``(monotonic, bytes)`` samples after ``warmup_end``: a dict.

    ``second_half`` ``(began, duration)`` adds the same figures over the samples from
    ``began + duration / 2`` on (key ``second_half``): whether the RSS has levelled off.
    """
    after = [rss for t, rss in samples if t >= warmup_end]
    if len(after) < 3:
        return None
    third = max(1, len(after) // 3)
    first_peak, last_peak = max(after[:third]), max(after[-third:])
    figures = {'start': samples[0][1], 'first': after[0], 'last': after[-1],
               'max': max(after), 'min': min(after), 'samples': len(after),
               'drift': (after[-1] - after[0]) / after[0],
               'peak_drift': (last_peak - first_peak) / first_peak, 'second_half': None}
    if second_half is not None:
        began, duration = second_half
        half = _rss_figures(samples, began + duration / 2)
        if half is not None:
            half['from_s'] = duration / 2
            figures['second_half'] = half
    return figures


def replay_phase(args, workdir, log=print):
    """Run the replay soak; return its figures (a dict) after printing them."""
    from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, \
        ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image
    from tf2_msgs.msg import TFMessage

    if args.drive:
        drive = pathlib.Path(args.drive)
    else:
        drive = workdir / 'replay_row'
        log(f'rendering a row of {args.trees} trees at {args.width} px, {args.rate:g} Hz '
            f'into {drive} ...')
        _render_row(drive, args.trees, args.width, args.rate, args.seed)
    messages = read_replay(drive / 'bag')
    images = [m for m in messages if m[2].__class__.__name__ in ('Image', 'CompressedImage')]
    if len(images) < 2:
        raise RuntimeError(f'{drive / "bag"}: fewer than two images')
    start, end = messages[0][0], messages[-1][0]
    image_period = (images[-1][0] - images[0][0]) / (len(images) - 1)
    span = end - start + int(image_period)   # one pass, and a frame's gap before the next
    compressed = images[0][2].__class__ is CompressedImage
    log(f'replay: {len(images)} frames ({images[0][2].__class__.__name__}'
        f'{"" if compressed else " rgb8"}, {1e9 / image_period:.2f} Hz), one pass '
        f'{span / 1e9:.1f} s, looped for {args.minutes:g} min')

    client = Client(args.domain_id)
    sensor = qos_profile_sensor_data
    publishers = {
        'image': client.publisher(CompressedImage if compressed else Image,
                                  'image/compressed' if compressed else 'image', sensor),
        'info': client.publisher(CameraInfo, 'camera_info', sensor),
        'tf': client.publisher(TFMessage, '/tf', QoSProfile(depth=100)),
        'tf_static': client.publisher(
            TFMessage, '/tf_static',
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))}
    state_file = workdir / 'replay_state.json'
    segmenter_parameters = {'input_transport': 'compressed' if compressed else 'raw'}
    for param in args.segmenter_param:
        name, _, value = param.partition(':=')
        segmenter_parameters[name] = value
    segmenter = start_node('segmenter_node', args.domain_id, segmenter_parameters,
                           workdir / 'segmenter.log')
    mapper_parameters = {'trees_file': drive / 'trees.csv', 'state_file': state_file,
                         'output_file': workdir / 'replay_counts.csv'}
    for param in args.mapper_param:
        name, _, value = param.partition(':=')
        mapper_parameters[name] = value
    mapper = start_node('bloom_mapper_node', args.domain_id, mapper_parameters,
                        workdir / 'replay_mapper.log')
    processes = {'segmenter': segmenter, 'mapper': mapper}
    try:
        started = time.monotonic()
        up = client.spin_until(
            lambda: (publishers['image'].get_subscription_count() > 0
                     and client.values(MAPPER_NAME) and client.values(SEGMENTER_NAME)),
            args.startup_timeout, processes.values())
        if not up:
            raise RuntimeError('the segmenter or the mapper did not come up in time '
                               f'(logs in {workdir})')
        log(f'nodes up after {time.monotonic() - started:.1f} s (segmenter pid '
            f'{segmenter.pid}, mapper pid {mapper.pid})')
        figures = _replay_loop(args, client, publishers, messages, start, span, processes)
        _write_samples(workdir / 'replay_rss.csv', figures.pop('samples'), started)
        seg, mapped = client.values(SEGMENTER_NAME), client.values(MAPPER_NAME)
        figures['segmenter_values'], figures['mapper_values'] = seg, mapped
        response = client.call_save()
        figures['saved'] = bool(response and response.success)
        figures['state_bytes'] = state_file.stat().st_size if state_file.exists() else 0
        figures['counts'] = _read_counts(workdir / 'replay_counts.csv')
        figures['truth'] = _read_truth(drive / 'truth.csv')
    finally:
        logs = {'segmenter': workdir / 'segmenter.log', 'mapper': workdir / 'replay_mapper.log'}
        for name, process in processes.items():
            code = stop_node(process)
            if code != 0:
                log(f'{name} stopped with status {code}; its log ends:\n'
                    f'{_log_tail(logs[name])}')
        client.close()
    _print_replay(args, figures, log)
    return figures


def _replay_loop(args, client, publishers, messages, start, span, processes):
    """Publish the passes until ``--minutes`` are up; sample RSS; return the figures."""
    by_topic = {'/tf': 'tf', '/tf_static': 'tf_static'}
    duration = args.minutes * 60.0
    began = time.monotonic()
    warmup_end = began + args.warmup
    wall_base = time.time_ns()   # stamps of the first pass start now
    samples = {name: [] for name in processes}
    next_sample = began
    published = {'image': 0, 'tf_static': 0}
    passes = 0
    static_sent = False
    while time.monotonic() - began < duration:
        offset = wall_base - start + passes * span
        pass_began = began + passes * span / 1e9
        for log_time, topic, msg, stamps in messages:
            kind = by_topic.get(topic)
            if kind is None:
                kind = 'info' if msg.__class__.__name__ == 'CameraInfo' else 'image'
            if kind == 'tf_static':
                if static_sent:   # latched: once is what a static broadcaster does
                    continue
                static_sent = True
            due = pass_began + (log_time - start) / 1e9
            while True:
                now = time.monotonic()
                if now >= next_sample:
                    for name, process in processes.items():
                        if process.poll() is not None:
                            raise RuntimeError(f'{name} exited with status '
                                               f'{process.returncode}')
                        samples[name].append((now, rss_bytes(process.pid)))
                    next_sample += args.sample_interval
                if now >= due:
                    break
                client.executor.spin_once(timeout_sec=min(due - now, 0.005))
            if now - began >= duration:
                break
            _restamp(msg, stamps, offset)
            publishers[kind].publish(msg)
            if kind == 'image':
                published['image'] += 1
        passes += 1
    publish_time = time.monotonic() - began
    # Let the segmenter finish its frame and the mapper its queue, still sampling.
    settle_end = time.monotonic() + 30.0
    while time.monotonic() < settle_end:
        seg, mapped = client.values(SEGMENTER_NAME), client.values(MAPPER_NAME)
        received = _int(seg, 'frames_received')
        done = (_int(seg, 'frames_processed') + _int(seg, 'frames_dropped')
                + _int(seg, 'frames_bad'))
        if (time.monotonic() - began > publish_time + 3.0 and received <= done
                and _int(mapped, 'queue') == 0):
            break
        client.spin_for(0.5)
        for name, process in processes.items():
            samples[name].append((time.monotonic(), rss_bytes(process.pid)))
    client.spin_for(1.5)   # one more diagnostics period of both
    return {'published': published['image'], 'passes': passes, 'publish_time': publish_time,
            'samples': samples,
            'rss': {name: _rss_figures(s, warmup_end, second_half=(began, duration))
                    for name, s in samples.items()},
            'warmup': args.warmup}


def _write_samples(path, samples, started):
    """Write the RSS samples as CSV: seconds since the nodes started, then MiB per node."""
    names = sorted(samples)
    with open(path, 'w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(['seconds'] + [f'{name}_mib' for name in names])
        for rows in zip(*(samples[name] for name in names)):
            writer.writerow([f'{rows[0][0] - started:.1f}']
                            + [f'{_mb(rss):.2f}' for _, rss in rows])


def _read_counts(path):
    """Return ``tree_id -> flowers`` of a mapper's output CSV (empty when missing)."""
    if not pathlib.Path(path).exists():
        return {}
    with open(path, newline='') as handle:
        return {row['tree_id']: int(row['flowers']) for row in csv.DictReader(handle)}


def _read_truth(path):
    if not pathlib.Path(path).exists():
        return {}
    with open(path, newline='') as handle:
        return {row['tree_id']: int(row['visible_flowers']) for row in csv.DictReader(handle)}


def _print_replay(args, f, log):
    log(f'\nreplay: {f["published"]} frames published in {f["publish_time"]:.0f} s '
        f'({f["published"] / f["publish_time"]:.2f} Hz, {f["passes"]} passes of the row); '
        f'RSS sampled every {args.sample_interval:g} s, figures after the {f["warmup"]:g} s '
        'warm-up:')
    ok = True
    for name in ('segmenter', 'mapper'):
        r = f['rss'][name]
        if r is None:
            log(f'  {name}: too few samples after the warm-up')
            ok = False
            continue
        log(f'  {name} RSS: at start {_mb(r["start"]):.0f} MiB; after warm-up first '
            f'{_mb(r["first"]):.1f} MiB, last {_mb(r["last"]):.1f} MiB, max {_mb(r["max"]):.1f}'
            f' MiB, min {_mb(r["min"]):.1f} MiB over {r["samples"]} samples; drift '
            f'{r["drift"]:+.2%}, peaks (last third vs first third) {r["peak_drift"]:+.2%} '
            f'(target: peaks grow <= {TARGET_RSS_DRIFT:.0%})')
        h = r['second_half']
        if h is not None:
            log(f'    second half of the replay (from {h["from_s"]:.0f} s): first '
                f'{_mb(h["first"]):.1f} MiB, last {_mb(h["last"]):.1f} MiB, max '
                f'{_mb(h["max"]):.1f} MiB; drift {h["drift"]:+.2%}, peaks {h["peak_drift"]:+.2%}')
        # The target is on growth, read off the peaks (RSS swings within a frame with the
        # pipeline's stage, as bench-node says): shrinking is fine.
        ok = ok and r['peak_drift'] <= TARGET_RSS_DRIFT
    s, m = f['segmenter_values'], f['mapper_values']
    log(f'  segmenter: received {_int(s, "frames_received")}, processed '
        f'{_int(s, "frames_processed")}, dropped (replaced while busy) '
        f'{_int(s, "frames_dropped")}, bad {_int(s, "frames_bad")}; lost in transport '
        f'{f["published"] - _int(s, "frames_received")}')
    log(f'  mapper: received {_int(m, "frames_received")}, mapped {_int(m, "frames_mapped")},'
        f' dropped {_int(m, "frames_dropped")}, skipped without a transform '
        f'{_int(m, "skipped_no_transform")} / camera_info '
        f'{_int(m, "skipped_no_camera_info")}, errors {_int(m, "errors")}; detections '
        f'{_int(m, "detections")}; frames in the map {_int(m, "frames_in_map")} (their '
        f'detections held: {_int(m, "frames_held")}), flowers {_int(m, "flowers")} '
        f'({_int(m, "flowers_on_trees")} on trees)')
    log(f'  state file after ~/save: {f["state_bytes"] / 1024:.0f} KiB '
        f'({f["state_bytes"] / max(1, _int(m, "frames_in_map")) / 1024:.1f} KiB per frame '
        'in the map)')
    if f['counts'] and f['truth']:
        counted, truth = sum(f['counts'].values()), sum(f['truth'].values())
        log(f'  per-tree counts: {counted} flowers on the trees for {truth} visible in the '
            f'row ({100 * counted / max(1, truth):.0f} %)')
    f['ok'] = ok
    return ok


# ----------------------------------------------------------------- restart
class RestartRow:
    """A rendered row's frames as the mapper gets them: detections, camera_info, the pose."""

    def __init__(self, trees=20, width=1280, seed=0):
        from flower_seg_ros import segmenter_messages
        from flower_seg_ros.core.bloom_map.trees import trees_along_row
        from flower_seg_ros.core.counting import FlowerInstance
        from flower_seg_ros.core.synthetic.row import frame_detections, RowDrive
        from flower_seg_ros.tools.bench_map import camera_info_of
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
        return start_node('bloom_mapper_node', self.domain_id, parameters,
                          self.workdir / f'{log_name or name}_mapper.log')

    def _start(self, name, log_name=None, extra=None):
        matched = dict(self.client.matched)
        process = self._launch(name, log_name, extra)
        started = time.monotonic()
        # A new mapper is there when each of its subscriptions has matched a publisher here.
        up = self.client.spin_until(
            lambda: all(self.client.matched[t] > matched[t] for t in self.TOPICS),
            self.startup_timeout, [process])
        if not up:
            stop_node(process)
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
        code = stop_node(process)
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
            stop_node(process)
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


# ----------------------------------------------------------------- main
def run(args):
    """Run the phases and print the figures; return 0 when the targets are met."""
    if args.minutes <= 0 or args.warmup < 0 or args.rate <= 0 or args.restart_rate <= 0:
        print('minutes, rate and restart-rate must be positive', file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        if args.workdir:
            workdir = pathlib.Path(args.workdir)
            workdir.mkdir(parents=True, exist_ok=True)
        else:
            workdir = pathlib.Path(stack.enter_context(
                tempfile.TemporaryDirectory(prefix='bench_map_node_')))
        ok = True
        if args.phase in ('replay', 'both'):
            ok = replay_phase(args, workdir)['ok'] and ok
        if args.phase == 'mapper-soak':
            ok = mapper_soak_phase(args, workdir)['ok'] and ok
        if args.phase in ('restart', 'both'):
            ok = restart_phase(workdir, args.domain_id, trees=args.restart_trees,
                               width=args.restart_width, seed=args.seed,
                               rate=args.restart_rate, resend=args.resend,
                               startup_timeout=args.startup_timeout)['ok'] and ok
    return 0 if ok else 1


def main(argv=None):
    """Run ``bench-map-node`` standalone (``python -m flower_seg_ros.tools.bench_map_node``)."""
    parser = argparse.ArgumentParser(description=HELP)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
