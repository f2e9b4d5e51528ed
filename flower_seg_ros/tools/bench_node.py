"""``flower-seg bench-node``: latency and memory of the segmenter node over loopback DDS.

Starts the node as a subprocess (``python -m flower_seg_ros.segmenter_node``, default
parameters unless ``--params-file``/``--param`` say otherwise) on its own ROS domain with the
loopback-only Fast DDS profile, and publishes 2704×1520 ``rgb8`` frames (synthetic AppleB-like
orchard scenes, about 3 % flower pixels) on its ``image`` topic with sensor-data QoS, as a camera
driver does.

1. Latency: frames one at a time (the next after the previous mask came back); the node's
   receipt-to-mask-published time per frame comes from its diagnostics (``last_latency_s``,
   stamped with the frame's ``header.stamp``), the end-to-end time (publish here to mask
   received here) is measured here.
2. Memory: a warm-up stream at ``--rate`` Hz until the node has processed two frames under
   that load, then ``--frames`` frames at ``--rate`` Hz; the node process's RSS
   (``/proc/PID/status``) is sampled every ``--sample-interval`` s. Prints first/last/max RSS,
   the drift (last - first) / first and the drift of the peaks (last third vs first third:
   RSS swings with the pipeline stage within a frame, growth shows in the peaks), plus the
   processed/dropped counts and the latency seen meanwhile.
"""

import argparse
import pathlib
import statistics
import sys
import tempfile
import time

from flower_seg_ros.tools.lib.ros_domain import (
    RosClient, rss_bytes, start_node_process, stop_node_process)

HELP = 'Benchmark the ROS segmenter node: receipt-to-mask latency and RSS at 30 Hz.'

TARGET_LATENCY_S = 1.5
TARGET_RSS_DRIFT = 0.05


def add_arguments(parser):
    """Add the bench-node options to ``parser``."""
    parser.add_argument('--frames', type=int, default=600,
                        help='frames published in the memory phase (default 600)')
    parser.add_argument('--rate', type=float, default=30.0,
                        help='publishing rate of the memory phase, Hz (default 30)')
    parser.add_argument('--latency-frames', type=int, default=10,
                        help='frames sent one at a time in the latency phase (default 10)')
    parser.add_argument('--width', type=int, default=2704)
    parser.add_argument('--height', type=int, default=1520)
    parser.add_argument('--scenes', type=int, default=2,
                        help='distinct synthetic scenes to cycle through (default 2)')
    parser.add_argument('--domain-id', type=int, default=87,
                        help='ROS_DOMAIN_ID for the node and this process (default 87)')
    parser.add_argument('--params-file', default=None,
                        help='segmenter parameters file (default: built-in defaults)')
    parser.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='extra segmenter parameter, e.g. --param tau0:=0.4 (repeatable)')
    parser.add_argument('--sample-interval', type=float, default=0.5,
                        help='seconds between RSS samples (default 0.5)')
    parser.add_argument('--startup-timeout', type=float, default=120.0,
                        help='seconds to wait for the node to subscribe (default 120)')
    parser.add_argument('--frame-timeout', type=float, default=60.0,
                        help='latency phase: seconds to wait for each mask (default 60)')


def _frames(args):
    from flower_seg_ros.core.synthetic import render_scene
    import numpy as np
    frames = []
    for seed in range(args.scenes):
        scene = render_scene('AppleB', seed, shape=(args.height, args.width))
        frames.append((np.ascontiguousarray(scene.image), float(scene.flower_mask.mean())))
    return frames


def _mb(value):
    return value / 2**20


def run(args):
    """Run the benchmark and print the figures; return 0 when both targets are met."""
    if args.frames < 1 or args.rate <= 0 or args.latency_frames < 1:
        print('frames, rate and latency-frames must be positive', file=sys.stderr)
        return 2
    print(f'rendering {args.scenes} synthetic {args.width}x{args.height} scene(s) ...',
          flush=True)
    frames = _frames(args)
    print('flower pixels per scene: ' + ', '.join(f'{f:.1%}' for _, f in frames))

    ros_args = ['--params-file', args.params_file] if args.params_file else []
    for param in args.param:
        ros_args += ['-p', param]
    # The node's log goes to a file: a pipe read only at the end fills up with its warnings
    # over a long run and blocks the node.
    with tempfile.TemporaryDirectory(prefix='flower_seg_bench_node_') as logs:
        log_path = pathlib.Path(logs) / 'segmenter.log'
        process = start_node_process('flower_seg_ros.segmenter_node', ros_args, args.domain_id,
                                     log_path)
        bench = None
        try:
            bench = _Bench(args, frames, process)
            return bench.run()
        finally:
            if bench is not None:
                bench.close()
            started = time.monotonic()
            code = stop_node_process(process, timeout=10.0)
            print(f'node stopped by SIGINT in {time.monotonic() - started:.2f} s, '
                  f'exit status {code}')
            if code != 0:
                print(log_path.read_text(errors='replace')[-2000:], file=sys.stderr)


class _Bench(RosClient):

    def __init__(self, args, frames, process):
        super().__init__(args.domain_id, 'bench_node_client')
        self.args, self.process = args, process
        self.messages = [self._message(image) for image, _ in frames]
        self.mask_times = {}     # stamp ns -> monotonic receipt time of the mask
        self.node_latency = {}   # stamp ns -> node-side latency (s) from diagnostics
        self.diagnostics = {}
        self.frame_rss = None    # list while the memory window is on
        self._setup_ros()

    def _message(self, image):
        import array
        from sensor_msgs.msg import Image
        msg = Image()
        msg.header.frame_id = 'bench_camera'
        msg.height, msg.width = image.shape[:2]
        msg.encoding, msg.step = 'rgb8', image.shape[1] * 3
        msg.data = array.array('B', image.tobytes())
        return msg

    def _setup_ros(self):
        import copy
        from diagnostic_msgs.msg import DiagnosticArray
        from flower_seg_ros import diagnostics
        from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image
        qos = copy.copy(qos_profile_sensor_data)
        qos.depth = 1
        self.publisher = self.node.create_publisher(Image, 'image', qos)
        reliable = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(Image, 'mask', self._on_mask, reliable)
        self.node.create_subscription(DiagnosticArray, diagnostics.TOPIC, self._on_diag, 50)

    def _on_mask(self, msg):
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        self.mask_times.setdefault(stamp, time.monotonic())

    def _on_diag(self, msg):
        from flower_seg_ros import diagnostics
        for values in diagnostics.segmenter_values(msg, node_name='/segmenter'):
            self.diagnostics = values
            if 'last_stamp' in values and 'last_latency_s' in values:
                sec, nanosec = values['last_stamp'].split('.')
                stamp = int(sec) * 10**9 + int(nanosec)
                if stamp not in self.node_latency and self.frame_rss is not None:
                    # RSS right after a frame's mask went out: comparable states of the node.
                    self.frame_rss.append(rss_bytes(self.process.pid))
                self.node_latency[stamp] = float(values['last_latency_s'])

    def spin_until(self, predicate, timeout):
        deadline = time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f'segmenter exited with status {self.process.returncode}')
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def publish(self, index):
        msg = self.messages[index % len(self.messages)]
        now_ns = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now_ns, 10**9)
        self.publisher.publish(msg)
        return now_ns

    def run(self):
        args = self.args
        started = time.monotonic()
        if not self.spin_until(lambda: self.publisher.get_subscription_count() > 0,
                               args.startup_timeout):
            print('segmenter did not subscribe in time', file=sys.stderr)
            return 1
        print(f'node up after {time.monotonic() - started:.1f} s (pid {self.process.pid}, '
              f'RSS {_mb(rss_bytes(self.process.pid)):.0f} MiB)', flush=True)
        latency_ok = self._latency_phase()
        memory_ok = self._memory_phase()
        return 0 if latency_ok and memory_ok else 1

    def _latency_phase(self):
        args = self.args
        node_lat, e2e = [], []
        lost = 0
        for index in range(args.latency_frames):
            sent_at = time.monotonic()
            stamp = self.publish(index)
            if not self.spin_until(lambda: stamp in self.mask_times
                                   and stamp in self.node_latency, args.frame_timeout):
                lost += 1
                continue
            node_lat.append(self.node_latency[stamp])
            e2e.append(self.mask_times[stamp] - sent_at)
            self.spin_until(lambda: False, 0.2)
        print(f'\nlatency, {args.width}x{args.height} rgb8, one frame at a time '
              f'({len(node_lat)} of {args.latency_frames} frames came back):')
        if not node_lat:
            print('  no masks came back')
            return False
        print(f'  node receipt -> mask published: median {statistics.median(node_lat):.3f} s, '
              f'min {min(node_lat):.3f} s, max {max(node_lat):.3f} s '
              f'(target <= {TARGET_LATENCY_S} s)')
        print(f'  end to end (publish -> mask received here): median '
              f'{statistics.median(e2e):.3f} s, max {max(e2e):.3f} s')
        stages = {k[len('stage_'):-len('_s')]: float(v) for k, v in self.diagnostics.items()
                  if k.startswith('stage_') and k.endswith('_s')}
        if stages:
            print('  pipeline stages of the last frame: ' + ', '.join(
                f'{name} {seconds:.3f} s' for name, seconds in stages.items()))
        if lost:
            print(f'  {lost} frame(s) got no mask within {args.frame_timeout:g} s')
        return statistics.median(node_lat) <= TARGET_LATENCY_S

    def _stream(self, frames, start_index, samples, stop=None):
        """Publish ``frames`` frames at ``--rate`` Hz, sampling RSS; ``stop()`` ends early."""
        args = self.args
        period = 1.0 / args.rate
        start = time.monotonic()
        next_sample = start
        published = 0
        for index in range(frames):
            target = start + index * period
            while True:
                now = time.monotonic()
                if now >= next_sample:
                    samples.append((now, rss_bytes(self.process.pid)))
                    next_sample += args.sample_interval
                if now >= target:
                    break
                self.executor.spin_once(timeout_sec=min(target - now, 0.005))
            self.publish(start_index + index)
            published += 1
            if stop is not None and stop():
                break
        return published, time.monotonic() - start

    def _memory_phase(self):
        args = self.args
        # Warm-up stream: until the node has processed two frames under the 30 Hz load, so
        # the working set (network activations, score maps, RGR buffers) is established.
        self.spin_until(lambda: False, 1.0)
        # The node is idle here and its last diagnostics are current: the baseline of the
        # frames it receives from both streams. (Its diagnostics come about once a second, so
        # those at the end of the warm-up lag the frames then on the wire.)
        idle_before = dict(self.diagnostics)
        processed0 = int(self.diagnostics.get('frames_processed', 0))
        warm_samples = []
        warm_frames, warm_time = self._stream(
            int(args.rate * args.frame_timeout * 3), 0, warm_samples,
            stop=lambda: int(self.diagnostics.get('frames_processed', 0)) >= processed0 + 2)
        before = dict(self.diagnostics)
        latencies_before = set(self.node_latency)
        samples = []
        self.frame_rss = []
        published, publish_time = self._stream(args.frames, warm_frames, samples)

        def idle():
            d = self.diagnostics
            return (int(d.get('frames_received', -1)) == int(d.get('frames_processed', 0))
                    + int(d.get('frames_dropped', 0)) + int(d.get('frames_bad', 0)))

        # Let the node finish the frame in progress (up to --frame-timeout), still sampling.
        end = time.monotonic() + args.frame_timeout
        settle = time.monotonic() + 1.5
        next_sample = time.monotonic()
        while time.monotonic() < end and not (time.monotonic() > settle and idle()):
            self.executor.spin_once(timeout_sec=0.05)
            if time.monotonic() >= next_sample:
                samples.append((time.monotonic(), rss_bytes(self.process.pid)))
                next_sample += args.sample_interval
        samples.append((time.monotonic(), rss_bytes(self.process.pid)))
        after = dict(self.diagnostics)
        frame_rss, self.frame_rss = self.frame_rss, None

        def delta(key):
            return int(after.get(key, 0)) - int(before.get(key, 0))

        received = (int(after.get('frames_received', 0))
                    - int(idle_before.get('frames_received', 0)))

        rss = [value for _, value in samples]
        first, last, peak = rss[0], rss[-1], max(rss)
        drift = (last - first) / first
        third = max(1, len(rss) // 3)
        peak_drift = (max(rss[-third:]) - max(rss[:third])) / max(rss[:third])
        window = [v for k, v in self.node_latency.items() if k not in latencies_before]
        print(f'\nmemory: warm-up stream of {warm_frames} frames ({warm_time:.1f} s, until 2 '
              f'frames were processed), then {published} frames at {args.rate:g} Hz '
              f'(published in {publish_time:.1f} s = {published / publish_time:.1f} Hz):')
        print(f'  node RSS: first {_mb(first):.0f} MiB, last {_mb(last):.0f} MiB, '
              f'max {_mb(peak):.0f} MiB, min {_mb(min(rss)):.0f} MiB over {len(rss)} samples '
              f'every {args.sample_interval:g} s')
        print(f'  drift (last - first) / first: {drift:+.2%}; peak of the last third vs peak '
              f'of the first third: {peak_drift:+.2%} (target within +-{TARGET_RSS_DRIFT:.0%}; '
              f'RSS swings within a frame with the pipeline stage, the peaks show growth)')
        if len(frame_rss) >= 2:
            print(f'  node RSS right after each processed frame ({len(frame_rss)} frames): '
                  f'first {_mb(frame_rss[0]):.0f} MiB, last {_mb(frame_rss[-1]):.0f} MiB, '
                  f'max {_mb(max(frame_rss)):.0f} MiB, drift '
                  f'{(frame_rss[-1] - frame_rss[0]) / frame_rss[0]:+.2%}')
        print(f'  node counters: received {delta("frames_received")}, processed '
              f'{delta("frames_processed")}, dropped (replaced while busy) '
              f'{delta("frames_dropped")}, bad {delta("frames_bad")}; lost in transport '
              f'{warm_frames + published - received} of the {warm_frames + published} '
              f'published in both streams')
        if window:
            print(f'  node latency meanwhile: median {statistics.median(window):.3f} s, '
                  f'max {max(window):.3f} s over {len(window)} processed frames')
        return abs(peak_drift) <= TARGET_RSS_DRIFT


def main(argv=None):
    """Run ``bench-node`` standalone (``python -m flower_seg_ros.tools.bench_node``)."""
    parser = argparse.ArgumentParser(description=HELP)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
