"""The ``bloom_mapper`` node: the segmenter's detections along a row -> flowers per tree.

A thin ROS 2 layer over :class:`~flower_seg_ros.core.bloom_map.mapper.BloomMapper`.

Topics (relative names but ``/diagnostics``, ``/tf`` and ``/tf_static``):

- subscribes ``detections`` (vision_msgs/Detection2DArray, the segmenter's) and
  ``camera_info`` (sensor_msgs/CameraInfo, beside the image as cameras publish it: remap both
  with the camera's namespace). A frame's camera info is the one with the same stamp, else
  the nearest in time of the last few (intrinsics rarely change); without any, frames are not
  mapped and the diagnostics say so;
- subscribes ``depth`` (sensor_msgs/Image, REP 118's ``32FC1`` metres or ``16UC1``
  millimetres: a depth camera's ``<camera>/depth/image_raw`` remapped to ``depth``, aligned
  with the image: the same view, at its size or another), sensor-data QoS. A frame uses the
  depth image with exactly its stamp (the last 50 are kept): each detection is placed at the
  median valid depth in the central half of its box, the canopy plane where it has none (no
  depth there, or no depth image of that stamp, or one that does not decode: counted);
- looks up ``map_frame <- detections' frame_id`` at each frame's stamp with tf2, waiting up to
  ``tf_timeout`` seconds for the transform; a frame still without one is skipped and counted,
  as is one stamped before 1970 (``skipped_bad_stamp``: rclpy and tf2 take no such time);
- publishes ``tree_counts`` (visualization_msgs/MarkerArray: a trunk cylinder and a label
  ``"<tree_id>: <flowers>"`` per tree, the flower landmarks as points), ``bloom_density``
  (nav_msgs/OccupancyGrid in ``map_frame``, 100 = the fullest cell; reliable, transient local,
  so a late RViz gets the last one) once a second while the map changes, and its diagnostics
  on ``/diagnostics`` (diagnostic_updater, status ``<node>: bloom map``).

Every flower is counted once: detections are placed at their depth (with a depth image), else
projected onto the canopy (the vertical planes through the rows of ``trees_file``, else a plane
``row_offset`` metres in front of the camera) and matched to the landmarks in 3-D (``gate``
metres). A frame is known by its header: one that comes again (the segmenter republishes its
last frame with the same header after a parameter change) replaces its earlier detections, one
that comes again unchanged (resent after a restart) changes nothing (both count as
``frames_replaced``, the unchanged ones also as ``frames_repeated``).
Frames may arrive out of order or not at all (dropped): nothing assumes a rate. The mapper holds
the detections of the last ``keep_frames`` frames to replace them; an older frame stays counted
and, should it come again, is ignored (``frames_ignored_sealed``), so the map grows with the
flowers, not with the hours of driving.

Trees come from ``trees_file`` (CSV or GeoJSON, :mod:`flower_seg_ros.core.bloom_map.trees`) or,
without one, from a row line: ``tree_count`` trees ``tree_spacing`` apart from
(``row_start_x``, ``row_start_y``) along ``row_heading`` (radians). The service ``~/save``
(std_srvs/Trigger) writes ``output_file`` (CSV and GeoJSON, same stem) and ``state_file``; both
are also written at shutdown, and ``state_file`` every ``state_period`` seconds. With a
``state_file`` every mapped frame is also appended to ``<state_file>.journal`` as it is mapped
(flushed per frame; each save of ``state_file`` empties it), so a mapper killed outright
(SIGKILL, out of memory) loses none of the frames it had mapped: a mapper that starts with an
existing ``state_file`` or journal goes on from both (the diagnostics' ``frames_reloaded`` and
``frames_from_journal``). Frames received but still queued when it died are lost, and so are
frames published while it is down (the subscription is volatile); a frame delivered again
after the restart (same header) changes nothing when the map has it unchanged, so a sender may
resend the last seconds' frames without counting anything twice.
"""

import collections
import os
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from flower_seg_ros import bloom_map_messages as messages
from flower_seg_ros.core.bloom_map import mapper as core
from flower_seg_ros.core.bloom_map.trees import read_trees, trees_along_row, write_trees
from flower_seg_ros.node_process import run_node
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger
import tf2_ros
from vision_msgs.msg import Detection2DArray
from visualization_msgs.msg import MarkerArray

NODE_NAME = 'bloom_mapper'
#: Frames waiting for the worker at most; more drop the oldest (counted as frames_dropped).
MAX_QUEUE = 100
#: camera_info and depth messages kept (by arrival) for the frames of their stamps.
KEEP_STAMPED = 50
TASK = 'bloom map'

#: name -> (default, description). The numbers' defaults are the core's.
PARAMETERS = {
    'map_frame': ('map', 'frame the flowers and trees are mapped in'),
    'trees_file': ('', 'CSV or GeoJSON of the trunks (tree_id, row_id, x, y in map_frame)'),
    'row_id': ('1', 'row id of the trees of the row line (no trees_file)'),
    'row_start_x': (0.0, 'first trunk of the row line, x (m, map_frame)'),
    'row_start_y': (0.0, 'first trunk of the row line, y (m, map_frame)'),
    'row_heading': (0.0, 'direction of the row line, radians from the map x axis'),
    'tree_spacing': (1.5, 'metres between the trunks of the row line'),
    'tree_count': (0, 'trees on the row line; 0 = no trees (landmarks only)'),
    'row_offset': (core.DEFAULT_ROW_OFFSET,
                   'canopy distance in front of the camera (m) when no trees give the rows'),
    'gate': (core.DEFAULT_GATE, 'a detection this close (m) to a landmark is that flower'),
    'min_observations': (core.DEFAULT_MIN_OBSERVATIONS,
                         'frames that must see a flower before it counts'),
    'max_tree_distance': (core.DEFAULT_MAX_TREE_DISTANCE,
                          'a flower farther (m) from every trunk is on no tree'),
    'min_support': (core.DEFAULT_MIN_SUPPORT,
                    'a flower seen in fewer than this share of the frames that had it in view '
                    'counts as that share (a piece of a flower other frames saw whole); 0 = '
                    'every flower counts as one'),
    'grid_resolution': (core.DEFAULT_GRID_RESOLUTION, 'bloom_density cell size (m)'),
    'tf_timeout': (0.5, "seconds to wait for a frame's transform before skipping it"),
    'output_file': ('', 'per-tree counts written by ~/save and at shutdown (.csv; .geojson '
                        'beside it)'),
    'state_file': ('', "the map's observations: reloaded at start, saved periodically, each "
                       'frame journaled in <state_file>.journal between saves'),
    'state_period': (10.0, 'seconds between state_file saves'),
    'keep_frames': (core.DEFAULT_KEEP_FRAMES,
                    'frames whose detections are held to be replaced when they come again '
                    '(older ones stay counted, a repeat of one is ignored); 0 = all'),
}


class BloomMapperNode(Node):
    """ROS 2 node wrapping :class:`~flower_seg_ros.core.bloom_map.mapper.BloomMapper`."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        for name, (default, description) in PARAMETERS.items():
            self.declare_parameter(name, default,
                                   ParameterDescriptor(description=description,
                                                       read_only=True))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        self._p = p
        if p['trees_file']:
            self._trees = read_trees(p['trees_file'])
        elif p['tree_count'] > 0:
            self._trees = trees_along_row((p['row_start_x'], p['row_start_y']),
                                          p['row_heading'], p['tree_spacing'],
                                          p['tree_count'], row_id=p['row_id'])
        else:
            self._trees = []
        self._mapper = core.BloomMapper(self._trees, row_offset=p['row_offset'], gate=p['gate'],
                                        min_observations=p['min_observations'],
                                        max_tree_distance=p['max_tree_distance'],
                                        keep_frames=p['keep_frames'] or None,
                                        min_support=p['min_support'])
        self._reloaded = core.LoadReport(snapshot_frames=0, journal_frames=0, torn=False)
        if p['state_file']:
            if (os.path.exists(p['state_file'])
                    or os.path.exists(core.journal_path(p['state_file']))):
                self._reloaded = self._mapper.load(p['state_file'])
                self.get_logger().info(
                    f'map reloaded from {p["state_file"]}: {self._reloaded.snapshot_frames} '
                    f'frames from the snapshot, {self._reloaded.journal_frames} from the '
                    f'journal{" (its last line cut short)" if self._reloaded.torn else ""}; '
                    f'{len(self._mapper.landmarks)} flowers')
            # Snapshot now (the journal folded in), then journal every frame mapped.
            self._mapper.start_journal(p['state_file'])

        self._lock = threading.Lock()
        self._wakeup = threading.Condition(self._lock)
        self._queue = collections.deque()
        self._infos = collections.OrderedDict()   # stamp -> CameraInfo, the last few
        self._depths = collections.OrderedDict()  # stamp -> depth Image, the last few
        self._stats = collections.Counter()
        self._changed = True
        self._stop = False

        self._tf_buffer = tf2_ros.Buffer(cache_time=Duration(seconds=120))
        self._tf_listener = tf2_ros.TransformListener(self._tf_buffer, self)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._markers_pub = self.create_publisher(MarkerArray, 'tree_counts', latched)
        self._grid_pub = self.create_publisher(OccupancyGrid, 'bloom_density', latched)
        # Best effort matches the camera drivers' sensor-data publishers and reliable ones.
        self.create_subscription(CameraInfo, 'camera_info', self._on_camera_info,
                                 qos_profile_sensor_data)
        self.create_subscription(Image, 'depth', self._on_depth, qos_profile_sensor_data)
        self._detections_sub = self.create_subscription(Detection2DArray, 'detections',
                                                        self._on_detections, 50)
        self.create_service(Trigger, '~/save', self._on_save)
        self.create_timer(1.0, self._publish_map)
        if p['state_file']:
            self.create_timer(max(0.5, float(p['state_period'])), self._save_state)

        import diagnostic_updater
        self._updater = diagnostic_updater.Updater(self)
        self._updater.setHardwareID('none')
        # '<fully qualified name>: bloom map', as the segmenter's: the mappers of two cameras
        # stay apart (the Updater's own use_fqn gives '//bloom_mapper' in the root namespace).
        self._updater.node_name = self.get_fully_qualified_name()
        self._updater.add(TASK, self._diagnose)

        self._worker = threading.Thread(target=self._run_worker, name='bloom-mapper-worker',
                                        daemon=True)
        self._worker.start()
        canopy = ('the planes through the rows' if self._trees
                  else f'a plane {p["row_offset"]} m ahead')
        self.get_logger().info(f'ready: {len(self._trees)} trees, canopy on {canopy}, '
                               f'mapping in {p["map_frame"]}')

    # ----------------------------------------------------------------- input
    def _on_camera_info(self, msg):
        with self._lock:
            self._stats['camera_info_received'] += 1
            _keep(self._infos, msg)

    def _on_depth(self, msg):
        with self._lock:   # decoded on the worker, for the frame of its stamp only
            self._stats['depth_received'] += 1
            _keep(self._depths, msg)

    def _on_detections(self, msg):
        with self._lock:
            self._stats['received'] += 1
            if len(self._queue) >= MAX_QUEUE:
                # Behind by MAX_QUEUE frames (each may wait tf_timeout for its transform):
                # the oldest goes, counted, so the map keeps up with the drive.
                self._queue.popleft()
                self._stats['dropped'] += 1
            self._queue.append(msg)
            self._wakeup.notify()

    def _camera_info_for(self, stamp):
        with self._lock:
            return messages.camera_info_at(self._infos, (stamp.sec, stamp.nanosec))

    # ----------------------------------------------------------------- worker
    def _run_worker(self):
        while True:
            with self._lock:
                while not (self._stop or self._queue):
                    self._wakeup.wait()
                if self._stop:
                    return
                msg = self._queue.popleft()
            try:
                self._map_frame(msg)
            except Exception as error:  # noqa: B902 - a bad frame never stops the mapper
                with self._lock:
                    self._stats['errors'] += 1
                self.get_logger().error(f'mapping a frame failed: {error!r}',
                                        throttle_duration_sec=5.0)

    def _map_frame(self, msg):
        try:
            stamp = Time.from_msg(msg.header.stamp)
        except ValueError:   # before 1970 (a negative sec): neither rclpy nor tf2 takes it
            with self._lock:
                self._stats['skipped_bad_stamp'] += 1
            return
        info = self._camera_info_for(msg.header.stamp)
        if info is None:
            with self._lock:
                self._stats['skipped_no_camera_info'] += 1
            return
        try:
            model = messages.camera_model(info)
        except ValueError as error:
            with self._lock:
                self._stats['skipped_bad_camera_info'] += 1
                self._bad_info = str(error)
            return
        stamped, reason = messages.camera_pose(
            self._tf_buffer, self._p['map_frame'], msg.header.frame_id, stamp,
            timeout=Duration(seconds=float(self._p['tf_timeout'])))
        if stamped is None:
            with self._lock:
                self._stats['skipped_no_transform'] += 1
                self._last_tf_error = reason
            return
        with self._lock:
            depth_msg = self._depths.get((msg.header.stamp.sec, msg.header.stamp.nanosec))
        frame = messages.mapper_frame(msg, model, info, stamped, depth_msg)
        with self._lock:
            if frame.depth_error:   # mapped on the canopy, counted
                self._stats['depth_errors'] += 1
                self._bad_depth = frame.depth_error
            placed = self._mapper.depth_placed
            update = frame.add_to(self._mapper)
            self._stats['mapped'] += 1
            self._stats['mapped_with_depth' if frame.depths is not None
                        else 'mapped_on_canopy'] += 1
            self._stats['detections_at_depth'] += self._mapper.depth_placed - placed
            # A frame that came again unchanged replaced its detections by the same ones.
            self._stats['replaced'] += int(update.replaced or update.repeated)
            self._stats['sealed'] += int(update.sealed)
            self._stats['repeated'] += int(update.repeated)
            self._stats['detections'] += update.observations
            self._changed = True

    # ----------------------------------------------------------------- output
    def tree_counts(self):
        """Return ``(trees, counts per tree, flowers on no tree)`` (thread-safe)."""
        with self._lock:
            counts, unassigned = self._mapper.tree_counts()
        return self._trees, counts, unassigned

    def _publish_map(self):
        with self._lock:
            if not self._changed:
                return
            self._changed = False
            counts, _ = self._mapper.tree_counts()
            positions, _ = self._mapper.landmark_positions()
            grid = self._mapper.density_grid(float(self._p['grid_resolution']))
        stamp = self.get_clock().now().to_msg()
        frame = self._p['map_frame']
        self._markers_pub.publish(messages.tree_markers(frame, stamp, self._trees, counts,
                                                        landmarks=positions))
        self._grid_pub.publish(messages.density_grid_msg(grid, frame, stamp))

    def save(self):
        """Write ``output_file`` (+ GeoJSON) and ``state_file``; return what was written."""
        written = []
        trees, counts, _ = self.tree_counts()
        output = self._p['output_file']
        if output:
            base, _ = os.path.splitext(output)
            for path in (base + '.csv', base + '.geojson'):
                write_trees(path, trees, counts)
                written.append(path)
        if self._save_state():
            written.append(self._p['state_file'])
        return written

    def _save_state(self):
        if not self._p['state_file']:
            return False
        with self._lock:
            self._mapper.save(self._p['state_file'])
        return True

    def _on_save(self, request, response):
        try:
            written = self.save()
        except OSError as error:
            response.success, response.message = False, f'cannot write: {error}'
            return response
        response.success = bool(written)
        response.message = ('wrote ' + ', '.join(written) if written
                            else 'nothing to write: set output_file and/or state_file')
        return response

    def _diagnose(self, status):
        values = self.diagnostics_values()
        for key, value in values.items():
            status.add(key, f'{value:.6g}' if isinstance(value, float) else str(value))
        # The levels are bytes (diagnostic_msgs' byte field): an int fails in the timer.
        ok, warn, error = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
        if values['errors']:
            status.summary(error, 'mapping errors')
        elif values['frames_received'] and not values['frames_mapped'] \
                and values['skipped_no_camera_info']:
            status.summary(warn, 'no camera_info: detections are not mapped')
        elif values['skipped_bad_camera_info']:
            status.summary(warn, 'camera_info without intrinsics')
        elif values['skipped_bad_stamp']:
            status.summary(warn, 'frames skipped: stamps before 1970')
        elif values['skipped_no_transform']:
            status.summary(warn, 'frames skipped: no transform to ' + self._p['map_frame'])
        elif values['depth_errors']:
            status.summary(warn, 'depth images that do not decode: frames on the canopy')
        else:
            status.summary(ok, 'ok')
        return status

    def diagnostics_values(self):
        """Return the mapper's counters as a name -> value dict."""
        with self._lock:
            counts, unassigned = self._mapper.tree_counts()
            values = {
                'camera_info_received': self._stats['camera_info_received'],
                'frames_received': self._stats['received'],
                'frames_mapped': self._stats['mapped'],
                'frames_mapped_with_depth': self._stats['mapped_with_depth'],
                'frames_mapped_on_canopy': self._stats['mapped_on_canopy'],
                'frames_replaced': self._stats['replaced'],
                'frames_dropped': self._stats['dropped'],
                'skipped_no_camera_info': self._stats['skipped_no_camera_info'],
                'skipped_bad_camera_info': self._stats['skipped_bad_camera_info'],
                'skipped_no_transform': self._stats['skipped_no_transform'],
                'skipped_bad_stamp': self._stats['skipped_bad_stamp'],
                'errors': self._stats['errors'],
                'frames_reloaded': self._reloaded.snapshot_frames,
                'frames_from_journal': self._reloaded.journal_frames,
                'frames_in_map': self._mapper.landmarks.frames,
                'frames_held': self._mapper.landmarks.held_frames,
                'frames_ignored_sealed': self._stats['sealed'],
                'frames_repeated': self._stats['repeated'],
                'detections': self._stats['detections'],
                # Rays that meet no canopy (or are not finite) without a depth: in the map's
                # state, so counted since the map began, across restarts.
                'detections_not_placed': self._mapper.rejected,
                'detections_at_depth': self._stats['detections_at_depth'],
                'depth_received': self._stats['depth_received'],
                'depth_errors': self._stats['depth_errors'],
                # What the map counts (landmarks by their weight, min_support), and the
                # landmarks themselves (a piece of a flower is one landmark, a share of one).
                'flowers': int(counts.sum()) + unassigned,
                'landmarks': len(self._mapper.landmarks),
                'flowers_on_trees': int(counts.sum()),
                'flowers_on_no_tree': unassigned,
                'trees': len(self._trees),
                'queue': len(self._queue),
            }
            if getattr(self, '_last_tf_error', None):
                values['last_transform_error'] = self._last_tf_error
            if getattr(self, '_bad_info', None):
                values['last_camera_info_error'] = self._bad_info
            if getattr(self, '_bad_depth', None):
                values['last_depth_error'] = self._bad_depth
        return values

    # ----------------------------------------------------------------- shutdown
    def stop(self, timeout=2.0):
        """Finish the queued frames (up to ``timeout`` s), stop the worker and save."""
        with self._lock:
            self._stop = not self._queue
            self._wakeup.notify_all()
        deadline = time.monotonic() + timeout
        while self._queue and time.monotonic() < deadline:
            time.sleep(0.02)
        with self._lock:
            self._stop = True
            self._wakeup.notify_all()
        self._worker.join(timeout)
        try:
            self.save()
        except OSError as error:
            print(f'[bloom_mapper] cannot save at shutdown: {error}', file=sys.stderr)
        with self._lock:
            self._mapper.close_journal()


def _keep(by_stamp, msg):
    """Keep ``msg`` in ``by_stamp`` under its header's stamp, the last KEEP_STAMPED only."""
    by_stamp[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg
    while len(by_stamp) > KEEP_STAMPED:
        by_stamp.popitem(last=False)


def _stop(node):
    node.stop()


def main(args=None, interrupts=None):
    """Entry point of ``ros2 run flower_seg_ros bloom_mapper``."""
    return run_node(NODE_NAME, BloomMapperNode, args=args, interrupts=interrupts,
                    before_destroy=_stop)


if __name__ == '__main__':
    sys.exit(main())
