"""What the phases of ``flower-seg bench-map-node`` share: node processes, a ROS end, figures.

- :func:`start_node`: ``python -m flower_seg_ros.<module>`` as a subprocess on its own ROS
  domain with the loopback-only Fast DDS profile, its parameters as ``-p``, its log appended
  to a file in the work folder (:func:`.ros_domain.start_node_process`, as ``bench-node`` and
  ``fuzz`` start theirs; :func:`.ros_domain.stop_node_process` stops it with SIGINT, the nodes
  saving on the way out);
- :class:`Client`: this process's ROS end on that domain: publishers whose matched
  subscriptions are counted (a restarted node is up when they have all matched again), the
  last ``/diagnostics`` values of each node, the mapper's ``~/save``;
- :func:`camera_info_of`: the ``sensor_msgs/CameraInfo`` of a simulated drive's camera, as
  ``flower-seg simulate-row`` writes it (``flower-seg bench-map`` maps with it too);
- :func:`_rss_figures`: a process's RSS samples (:func:`.ros_domain.rss_bytes`) after the
  warm-up: first, last, max, min, the drift (last - first) / first and the drift of the peaks
  (the last third's max against the first third's, as bench-node), whose target
  (:data:`TARGET_RSS_DRIFT`) is growth by at most 5 %; :func:`_write_samples` writes the
  samples as CSV;
- :func:`_read_counts`: the per-tree counts a mapper wrote (its ``output_file``).
"""

import csv
import pathlib
import time

from flower_seg_ros.tools.lib.ros_domain import RosClient, start_node_process

TARGET_RSS_DRIFT = 0.05
MAPPER_NAME = '/bloom_mapper'
SEGMENTER_NAME = '/segmenter'


def _mb(value):
    return value / 2**20


# ----------------------------------------------------------------- processes
def start_node(module, domain_id, parameters, log_path, profile=None):
    """Start node ``flower_seg_ros.<module>`` with ``-p NAME:=VALUE`` per parameter.

    Its log is appended to ``log_path``; ``profile`` as :func:`.ros_domain.start_node_process`.
    """
    ros_args = [item for name, value in parameters.items() for item in ('-p', f'{name}:={value}')]
    return start_node_process('flower_seg_ros.' + module, ros_args, domain_id, log_path,
                              profile=profile, append=True)


def _log_tail(path, lines=15):
    try:
        return '\n'.join(pathlib.Path(path).read_text(errors='replace').splitlines()[-lines:])
    except OSError:
        return ''


class Client(RosClient):
    """This process's ROS end: publishers, the ``/diagnostics`` of both nodes, services."""

    def __init__(self, domain_id, name='bench_map_node'):
        super().__init__(domain_id, name)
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


def _int(values, key):
    try:
        return int(float(values.get(key, 0)))
    except ValueError:
        return 0


# ----------------------------------------------------------------- messages
def _set_stamp(stamp, ns):
    stamp.sec, stamp.nanosec = divmod(int(ns), 10**9)


def camera_info_of(config):
    """Return the ``sensor_msgs/CameraInfo`` of a drive's camera (as simulate-row writes it)."""
    from sensor_msgs.msg import CameraInfo
    info = CameraInfo()
    info.width, info.height = config.image_width, config.image_height
    info.distortion_model = 'plumb_bob'
    info.d = [0.0] * 5
    k = config.camera_matrix()
    info.k = k.ravel().tolist()
    info.r = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    info.p = [k[0, 0], 0.0, k[0, 2], 0.0, 0.0, k[1, 1], k[1, 2], 0.0, 0.0, 0.0, 1.0, 0.0]
    return info


# ----------------------------------------------------------------- figures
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
