"""The replay phase of ``flower-seg bench-map-node``: segmenter + mapper RSS in a long replay.

A simulated row (a ``flower-seg simulate-row`` folder: ``--drive DIR``, else the one the
command renders: ``--trees`` trees, ``--width`` px JPEG frames at ``--rate`` Hz) is replayed
in a loop for ``--minutes`` into the segmenter and the bloom mapper, both started here as
subprocesses (:func:`~.map_node_harness.start_node`): its images on ``image/compressed`` (or
``image``) and its ``camera_info`` (sensor-data QoS, as a camera driver publishes them), its
``/tf`` and ``/tf_static``, at the bag's own pace. Each pass shifts every stamp (headers and
transforms alike) by the pass's offset, so the segmenter and the mapper see new frames whose
transforms agree with them; the map re-maps the same flowers at the same positions
(association merges them). The segmenter segments what it can (it drops the frames that
arrive while it is busy, counted) and the mapper maps its ``detections`` onto the trees of
the drive's ``trees.csv``.

Both processes' RSS (``/proc/PID/status``) is sampled every ``--sample-interval`` s; after
``--warmup`` s: first, last, max, the drift (last - first) / first and the drift of the peaks
(:func:`~.map_node_harness._rss_figures`), target: the peaks grow by at most 5 %, over the
whole replay and over its second half; and both nodes' frame counters from ``/diagnostics``,
the state file's size after ``~/save`` and the per-tree counts against the visible truth.
The samples go to ``replay_rss.csv`` in the work folder.
"""

import csv
import pathlib
import time

from flower_seg_ros.tools.lib.map_node_harness import _int, _log_tail, _mb, _read_counts, \
    _rss_figures, _set_stamp, _write_samples, Client, MAPPER_NAME, SEGMENTER_NAME, \
    start_node, TARGET_RSS_DRIFT
from flower_seg_ros.tools.lib.ros_domain import rss_bytes, stop_node_process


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


def _restamp(msg, stamps, offset):
    if hasattr(msg, 'transforms'):
        for transform, ns in zip(msg.transforms, stamps):
            _set_stamp(transform.header.stamp, ns + offset)
    else:
        _set_stamp(msg.header.stamp, stamps[0] + offset)


def replay_phase(args, workdir, drive, log=print):
    """Run the replay soak of ``drive`` (a simulate-row folder); print, return its figures."""
    from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, \
        ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image
    from tf2_msgs.msg import TFMessage

    drive = pathlib.Path(drive)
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
            code = stop_node_process(process)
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
