"""Record the segmenter's output: per-frame counts and latency, masks and overlays as PNG.

Usage: python -m flower_seg_ros.recorder [--out demo_out] [--frames N] [--timeout S]

Subscribes (relative names) ``mask``, ``overlay`` and ``flowers``, and ``/diagnostics`` for the
status of the segmenter in its own namespace. For each processed frame it prints its size
(width x height: frames of several sizes may share the stream), the bloom count, the
end-to-end latency (mask receipt here minus ``header.stamp``, i.e. including
transport) and the node's own receipt-to-mask-published latency from its diagnostics, split
into the time the frame waited in the node's one-slot mailbox (a frame that arrives while the
previous one is processed waits for it) and the processing time (the figure
``flower-seg bench-node`` reports), and writes
``<out>/mask_NNNN.png`` and ``<out>/overlay_NNNN.png``.
Exits 0 after ``--frames`` frames, 1 on timeout. Subscribing to ``overlay`` is what makes the
node publish overlays.
"""

import argparse
import pathlib
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from flower_seg_ros import diagnostics, image_codec
from flower_seg_ros.node_process import run_node
from geometry_msgs.msg import PoseArray
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image


def _stamp_key(header):
    return (header.stamp.sec, header.stamp.nanosec)


def _stamp_seconds(key):
    return key[0] + key[1] * 1e-9


class Recorder(Node):
    """Collects the segmenter outputs frame by frame (keyed by ``header.stamp``)."""

    def __init__(self, out_dir, max_frames=None, **kwargs):
        super().__init__('flower_recorder', **kwargs)
        self.max_frames = max_frames
        self.out_dir = pathlib.Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.frames = {}       # stamp -> dict(index, size, count, e2e, node_latency, ...)
        self.order = []
        self.done = []         # completed frame records, in order
        self.diagnostics = {}
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(Image, 'mask', self._on_mask, qos)
        self.create_subscription(Image, 'overlay', self._on_overlay, qos)
        self.create_subscription(PoseArray, 'flowers', self._on_flowers, 10)
        self.create_subscription(DiagnosticArray, diagnostics.TOPIC, self._on_diagnostics, 10)

    def _record(self, header):
        key = _stamp_key(header)
        if key not in self.frames:
            self.frames[key] = {'index': len(self.order), 'stamp': key, 'frame_id':
                                header.frame_id, 'size': None, 'count': None, 'e2e': None,
                                'node_latency': None, 'printed': False}
            self.order.append(key)
        return self.frames[key]

    def _on_mask(self, msg):
        now = self.get_clock().now().nanoseconds * 1e-9
        record = self._record(msg.header)
        record['e2e'] = now - _stamp_seconds(record['stamp'])
        record['size'] = f'{msg.width}x{msg.height}'
        self._save(msg, 'mask', record['index'])
        # A newer mask flushes older frames still waiting for their diagnostics.
        for key in self.order[:-1]:
            self._maybe_print(self.frames[key], force=True)
        self._maybe_print(record)

    def _on_overlay(self, msg):
        self._save(msg, 'overlay', self._record(msg.header)['index'])

    def _on_flowers(self, msg):
        record = self._record(msg.header)
        record['count'] = len(msg.poses)
        self._maybe_print(record)

    def _on_diagnostics(self, msg):
        for values in diagnostics.segmenter_values(msg, namespace=self.get_namespace()):
            self.diagnostics = values
            stamp = values.get('last_stamp')
            if stamp and 'last_latency_s' in values:
                sec, nanosec = stamp.split('.')
                key = (int(sec), int(nanosec))
                if key in self.frames and self.frames[key]['node_latency'] is None:
                    record = self.frames[key]
                    record['node_latency'] = float(values['last_latency_s'])
                    for name in ('queue_wait', 'processing'):
                        if f'last_{name}_s' in values:
                            record[name] = float(values[f'last_{name}_s'])
                    self._maybe_print(record)

    def _save(self, msg, kind, index):
        if self.max_frames is not None and index >= self.max_frames:
            return
        import cv2
        image = image_codec.decode_rgb(msg.encoding, msg.height, msg.width, msg.step, msg.data)
        path = self.out_dir / f'{kind}_{index:04d}.png'
        if kind == 'mask':
            cv2.imwrite(str(path), image[:, :, 0])
        else:
            cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))

    def _maybe_print(self, record, force=False):
        if record['printed'] or record['count'] is None or record['e2e'] is None:
            return
        if self.max_frames is not None and len(self.done) >= self.max_frames:
            return
        if record['node_latency'] is None and not force:
            return
        record['printed'] = True
        node = (f'{record["node_latency"]:.3f} s' if record['node_latency'] is not None
                else 'n/a')
        if 'processing' in record and 'queue_wait' in record:
            node += (f' (waited {record["queue_wait"]:.3f} s, processing '
                     f'{record["processing"]:.3f} s)')
        print(f'frame {record["index"]:4d}  {record["size"]:>9s}  '
              f'stamp {_stamp_seconds(record["stamp"]):.3f}  '
              f'blooms {record["count"]:4d}  latency: node {node}, end-to-end '
              f'{record["e2e"]:.3f} s  -> {self.out_dir}/mask_{record["index"]:04d}.png',
              flush=True)
        self.done.append(record)


def build_parser():
    parser = argparse.ArgumentParser(prog='python -m flower_seg_ros.recorder',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('--out', default='demo_out', help='output folder (default demo_out)')
    parser.add_argument('--frames', type=int, default=4, help='frames to record (default 4)')
    parser.add_argument('--timeout', type=float, default=300.0,
                        help='give up after this many seconds (default 300)')
    return parser


def _record(node, args):
    """Spin until ``--frames`` frames are recorded or ``--timeout``; print the summary."""
    code = 0
    deadline = time.monotonic() + args.timeout
    while rclpy.ok() and len(node.done) < args.frames:
        if time.monotonic() > deadline:
            print(f'[recorder] timeout: {len(node.done)} of {args.frames} frames after '
                  f'{args.timeout:.0f} s', file=sys.stderr)
            code = 1
            break
        rclpy.spin_once(node, timeout_sec=0.1)
    grace = time.monotonic() + 1.0   # let the last overlay arrive
    while rclpy.ok() and time.monotonic() < grace:
        rclpy.spin_once(node, timeout_sec=0.1)
    values = node.diagnostics
    if values:
        print('segmenter diagnostics: ' + ', '.join(
            f'{key}={values[key]}' for key in (
                'frames_received', 'frames_processed', 'frames_dropped', 'frames_bad',
                'latency_mean_s', 'latency_max_s') if key in values))
    print(f'saved {len(node.done)} masks and overlays in {node.out_dir}')
    return code


def main(argv=None):
    """Record ``--frames`` processed frames, then print a summary; return the exit status."""
    args, ros_args = build_parser().parse_known_args(argv)
    return run_node('recorder', lambda: Recorder(args.out, max_frames=args.frames),
                    args=[sys.argv[0]] + ros_args, spin=lambda node: _record(node, args),
                    interrupted_status=130)


if __name__ == '__main__':
    sys.exit(main())
