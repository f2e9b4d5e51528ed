"""``flower-seg fuzz``'s mapper target: bad frames into the bloom mapper, its fate predicted.

The bloom mapper (``python -m flower_seg_ros.bloom_mapper_node``, a row of three trees,
``tf_timeout:=0``, diagnostics at 10 Hz) runs as a subprocess on the fuzz's ROS domain
(:class:`.fuzz_harness.NodeProcess`) and gets its share of the messages: ``Detection2DArray``
frames of every kind and a ``CameraInfo`` of each frame's stamp, good or bad
(:mod:`.fuzz_mapper_messages`); a few frames come before any camera info, and the node is
started once on a trees file and once on a state file that do not parse (exit status 1, one
line). A replica here (:class:`MapperReplica`: the same
:class:`~flower_seg_ros.core.bloom_map.mapper.BloomMapper`, a ``tf2_ros.Buffer`` with the same
transforms, :mod:`flower_seg_ros.bloom_map_messages`) predicts each frame's fate, so the node's
counters must equal the prediction reason by reason (:data:`MAPPER_OUTCOMES`), with the
detections it integrated and its flower count; the last good frame must be mapped
(:class:`MapperFuzz`). Frames go in blocks of :data:`MAPPER_BLOCK`, each block's camera infos
first (the node keeps the last 50 by stamp), the next block after the node has done this one.
"""

import collections
import pathlib
import random
import subprocess
import time

from flower_seg_ros.tools.lib.fuzz_harness import (
    _counts_text, _int_values, NodeProcess, PROGRESS_EVERY)
from flower_seg_ros.tools.lib.fuzz_mapper_messages import (
    _good_boxes, _static_transform, camera_info, detections, mapper_frame_of, MAPPER_KINDS,
    MOVING_CAMERA, MOVING_STAMP, STATIC_CAMERA)

#: Mapper frames per block (the node keeps the camera infos of the last 50 stamps).
MAPPER_BLOCK = 40
#: Camera infos published back to back (the node's camera_info history holds 5).
INFO_BURST = 3
#: Predicted / counted mapper outcomes, in the node's diagnostics names.
MAPPER_OUTCOMES = ('frames_mapped', 'skipped_bad_stamp', 'skipped_no_camera_info',
                   'skipped_bad_camera_info', 'skipped_no_transform', 'errors', 'frames_dropped')


class MapperReplica:
    """What the bloom mapper node does with a frame, done here with the same code.

    The node's ``_map_frame`` step by step: the frame's camera info (same stamp, else the
    latest), :func:`~flower_seg_ros.bloom_map_messages.camera_model`,
    :func:`~flower_seg_ros.bloom_map_messages.camera_pose` on a buffer with the same transforms
    (no wait: ``tf_timeout`` 0), :func:`~flower_seg_ros.bloom_map_messages.mapper_frame` and the
    same ``BloomMapper``.
    """

    def __init__(self, trees):
        from flower_seg_ros.core.bloom_map import mapper as core
        import tf2_ros
        from rclpy.duration import Duration
        # The node's parameters: its defaults but min_observations (1, so every mapped
        # detection shows in the flower count).
        self.mapper = core.BloomMapper(trees, row_offset=core.DEFAULT_ROW_OFFSET,
                                       gate=core.DEFAULT_GATE, min_observations=1,
                                       max_tree_distance=core.DEFAULT_MAX_TREE_DISTANCE,
                                       keep_frames=core.DEFAULT_KEEP_FRAMES or None)
        self.buffer = tf2_ros.Buffer(cache_time=Duration(seconds=120))
        self.infos = collections.OrderedDict()
        self.detections = 0

    def add_transform(self, transform, static):
        if static:
            self.buffer.set_transform_static(transform, 'fuzz')
        else:
            self.buffer.set_transform(transform, 'fuzz')

    def add_info(self, info):
        self.infos[(info.header.stamp.sec, info.header.stamp.nanosec)] = info
        while len(self.infos) > 50:
            self.infos.popitem(last=False)

    def outcome(self, msg):
        """Map ``msg`` as the node would; return (outcome counter name, detail)."""
        from flower_seg_ros import bloom_map_messages as messages
        from rclpy.duration import Duration
        from rclpy.time import Time
        try:
            try:
                stamp_time = Time.from_msg(msg.header.stamp)
            except ValueError as error:
                return 'skipped_bad_stamp', str(error)
            if not self.infos:
                return 'skipped_no_camera_info', ''
            stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            info = self.infos.get(stamp, next(reversed(self.infos.values())))
            try:
                model = messages.camera_model(info)
            except ValueError as error:
                return 'skipped_bad_camera_info', str(error)
            stamped, reason = messages.camera_pose(
                self.buffer, 'map', msg.header.frame_id, stamp_time,
                timeout=Duration(seconds=0.0))
            if stamped is None:
                return 'skipped_no_transform', reason
            update = messages.mapper_frame(msg, model, info, stamped).add_to(self.mapper)
            self.detections += update.observations
            return 'frames_mapped', ''
        except Exception as error:  # noqa: B902 - the node counts it in 'errors'
            return 'errors', f'{type(error).__name__}: {str(error)[:80]}'


class MapperFuzz:
    """The mapper target: detections and camera infos in blocks, its counters predicted."""

    def __init__(self, args, client, report, work, budget, deadline):
        self.args, self.client, self.report, self.work = args, client, report, work
        self.budget, self.deadline = budget, deadline
        self.rng = random.Random(args.seed + 1)
        self.diagnostics = {}

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name == '/bloom_mapper: bloom map':
                self.diagnostics = _int_values({kv.key: kv.value for kv in status.values})

    def _value(self, key):
        value = self.diagnostics.get(key, 0)
        return value if isinstance(value, int) else 0

    def _done(self, frames):
        v = self._value
        return (v('frames_received') >= frames and v('queue') == 0
                and v('frames_received') == sum(v(k) for k in MAPPER_OUTCOMES))

    def run(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from flower_seg_ros.core.bloom_map.trees import trees_along_row
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo
        from vision_msgs.msg import Detection2DArray
        from tf2_ros import StaticTransformBroadcaster, TransformBroadcaster

        print(f'\nmapper: 3 trees 1.5 m apart on the row y = 1.5 m, tf_timeout 0; {self.budget} '
              'messages (detections and camera infos)', flush=True)
        self._bad_start_files()
        node = NodeProcess('flower_seg_ros.bloom_mapper_node', [
            '-p', 'tree_count:=3', '-p', 'tree_spacing:=1.5', '-p', 'row_start_y:=1.5',
            '-p', 'tf_timeout:=0.0', '-p', 'min_observations:=1',
            '-p', 'diagnostic_updater.period:=0.1'], self.args.domain_id,
            self.work / 'bloom_mapper.log')
        c = self.client.node
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.detections_pub = c.create_publisher(Detection2DArray, 'detections', reliable)
        self.info_pub = c.create_publisher(CameraInfo, 'camera_info', reliable)
        sub = c.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.static_tf = StaticTransformBroadcaster(c)
        self.tf = TransformBroadcaster(c)
        self.replica = MapperReplica(trees_along_row((0.0, 1.5), 0.0, 1.5, 3))
        try:
            self._fuzz(node)
        finally:
            c.destroy_subscription(sub)
            c.destroy_publisher(self.detections_pub)
            c.destroy_publisher(self.info_pub)
            node.stopped_cleanly(self.report, 'mapper')

    def _bad_start_files(self):
        """Start the node on a trees file, then a state file, that does not parse.

        Each must end with exit status 1 and one line naming the file, no traceback.
        """
        trees = self.work / 'bad_trees.csv'
        trees.write_bytes(b'tree_id,row_id,x\n1,1,zero\n\xff\xfe,2\n')
        state = self.work / 'bad_state.json'
        state.write_text('{"version": 1, "map": {"gate"')
        for what, parameter in (('trees file', f'trees_file:={trees}'),
                                ('state file', f'state_file:={state}')):
            node = NodeProcess('flower_seg_ros.bloom_mapper_node', ['-p', parameter],
                               self.args.domain_id, self.work / 'bloom_mapper_bad_start.log')
            try:
                node.process.wait(timeout=self.args.startup_timeout)
            except subprocess.TimeoutExpired:
                pass
            code, log = node.stop()
            lines = [line for line in log.splitlines() if line.strip()]
            one_line = (len(lines) == 1 and lines[0].startswith('[bloom_mapper] error: ')
                        and pathlib.Path(parameter.split(':=')[1]).name in lines[0])
            print(f'  start with a {what} that does not parse: exit {code}: '
                  f'{lines[-1][:160] if lines else "(nothing said)"}')
            self.report.check(f'mapper: a {what} that does not parse: exit 1, one line, no '
                              'traceback', code == 1 and one_line and 'Traceback' not in log)

    def _send_infos(self, infos):
        """Publish ``infos``; again (idempotent: by stamp) until the node counted them all.

        The node subscribes ``camera_info`` with sensor-data QoS (best effort, depth 5): a
        burst would overwrite its history before its executor takes them, so they go a few
        at a time.
        """
        for _ in range(4):
            target = self._value('camera_info_received') + len(infos)
            for index, info in enumerate(infos):
                self.info_pub.publish(info)
                self.replica.add_info(info)
                if index % INFO_BURST == INFO_BURST - 1:
                    self.client.spin_until(lambda: False, 0.01)
            self.sent['camera_info'] += len(infos)
            if self.client.spin_until(lambda: self._value('camera_info_received') >= target,
                                      2.0, self.node):
                return True
        return False

    def _fuzz(self, node):
        args, report, rng = self.args, self.report, self.rng
        self.node = node
        self.sent = collections.Counter()
        started = time.monotonic()
        if not self.client.spin_until(lambda: self.detections_pub.get_subscription_count() > 0
                                      and self.info_pub.get_subscription_count() > 0
                                      and 'frames_received' in self.diagnostics,
                                      args.startup_timeout, node):
            report.check('mapper came up', False, 'no subscription / diagnostics')
            return
        print(f'  node up after {time.monotonic() - started:.1f} s', flush=True)
        stamp = [1_700_000_100, 0]

        def next_stamp():
            stamp[1] += 10_000_000
            if stamp[1] >= 10**9:
                stamp[0], stamp[1] = stamp[0] + 1, 0
            return tuple(stamp)

        predicted = collections.Counter()
        frames = 0
        kinds_sent = collections.Counter()
        # Frames before any camera info: skipped, counted as such.
        for _ in range(5):
            msg = detections(next_stamp(), STATIC_CAMERA, _good_boxes(rng, 3))
            predicted[self.replica.outcome(msg)[0]] += 1
            self.detections_pub.publish(msg)
            kinds_sent['before_camera_info'] += 1
            frames += 1
        self.client.spin_until(lambda: self._done(frames), 10.0, node)
        # The transforms, then warm-up frames until both cameras map (the transforms arrived).
        static = _static_transform(STATIC_CAMERA, 0.75, (0, 0))
        moving = _static_transform(MOVING_CAMERA, 2.25, MOVING_STAMP)
        self.static_tf.sendTransform(static)
        self.replica.add_transform(static, True)
        self.replica.add_transform(moving, False)
        warm = False
        for _ in range(20):
            self.tf.sendTransform(moving)
            self.client.spin_until(lambda: False, 0.2)
            mapped = self._value('frames_mapped')
            pair = [detections(next_stamp(), STATIC_CAMERA, _good_boxes(rng, 3)),
                    detections(MOVING_STAMP, MOVING_CAMERA, _good_boxes(rng, 3))]
            self._send_infos([camera_info((pair[0].header.stamp.sec,
                                           pair[0].header.stamp.nanosec))])
            for msg in pair:
                self.detections_pub.publish(msg)
            frames += 2
            kinds_sent['warm_up'] += 2
            self.client.spin_until(lambda: self._done(frames), 5.0, node)
            if self._value('frames_mapped') == mapped + 2:
                for msg in pair:
                    self.replica.outcome(msg)
                predicted['frames_mapped'] += 2
                warm = True
                break
            # Not both mapped (a transform not there yet): the counters after the warm-up
            # are the fuzz's baseline, so these frames are not predicted.
        if not report.check('mapper: both cameras placed before the fuzz', warm):
            return
        base = {key: self._value(key) for key in MAPPER_OUTCOMES}
        base_detections = self._value('detections')
        replica_base = self.replica.detections
        # Detections placed nowhere, node and replica, from here on.
        self.not_placed_base = (self._value('detections_not_placed'),
                                self.replica.mapper.rejected)
        predicted = collections.Counter()
        details = collections.defaultdict(collections.Counter)
        kinds = list(MAPPER_KINDS)
        weights = [MAPPER_KINDS[k] for k in kinds]
        messages = sum(self.sent.values()) + frames
        fuzz_started = time.monotonic()
        sent_before = frames
        in_sync = True
        while messages < self.budget - 2 and time.monotonic() < self.deadline and node.alive():
            block, infos, used = [], [], set()
            while len(block) < min(MAPPER_BLOCK, (self.budget - 2 - messages) // 2):
                kind = rng.choices(kinds, weights)[0]
                frame_stamp, frame_id, boxes, fault = mapper_frame_of(kind, rng, next_stamp())
                if frame_stamp in used:
                    continue                # one camera info per stamp in a block
                used.add(frame_stamp)
                block.append((kind, fault, detections(frame_stamp, frame_id, boxes)))
                infos.append(camera_info(frame_stamp, fault))
            if not block:
                break
            in_sync &= self._send_infos(infos)
            for kind, fault, msg in block:
                outcome, detail = self.replica.outcome(msg)
                predicted[outcome] += 1
                # Why, in few words: the kind of frame (and camera info fault), the exception.
                cause = f'{kind} {fault}' if fault else kind
                if outcome == 'errors':
                    cause += ' ' + detail.split(':')[0]
                details[outcome][cause] += 1
                self.detections_pub.publish(msg)
                kinds_sent[kind] += 1
                frames += 1
            if messages // PROGRESS_EVERY != (messages + 2 * len(block)) // PROGRESS_EVERY:
                print(f'  ... {messages + 2 * len(block)} sent '
                      f'({time.monotonic() - fuzz_started:.0f} s)', flush=True)
            messages += 2 * len(block)
            self.client.spin_until(lambda: self._done(frames), 60.0, node)
        fuzz_seconds = time.monotonic() - fuzz_started
        # The next good frame: mapped, its detections integrated.
        self.client.spin_until(lambda: self._done(frames), 30.0, node)
        before = self._value('frames_mapped'), self._value('detections')
        final = detections(next_stamp(), STATIC_CAMERA, _good_boxes(rng, 5))
        self._send_infos([camera_info((final.header.stamp.sec, final.header.stamp.nanosec))])
        predicted[self.replica.outcome(final)[0]] += 1
        self.detections_pub.publish(final)
        kinds_sent['final_good'] += 1
        frames += 1
        mapped_final = self.client.spin_until(
            lambda: self._done(frames) and self._value('frames_mapped') == before[0] + 1
            and self._value('detections') > before[1], 30.0, node)
        self._print(kinds_sent, predicted, details, base, base_detections, replica_base,
                    frames - sent_before, fuzz_seconds, mapped_final, in_sync)

    def _print(self, kinds_sent, predicted, details, base, base_detections, replica_base,
               frames, seconds, mapped_final, in_sync):
        report, v = self.report, self._value
        total = sum(kinds_sent.values()) + self.sent['camera_info']
        print(f'  sent {total} messages in {seconds:.1f} s (fuzz part): '
              f'{self.sent["camera_info"]} camera infos (one per frame of its stamp; repeated '
              f'until counted), detections frames {_counts_text(kinds_sent)}')
        counted = collections.Counter({k: v(k) - base[k] for k in MAPPER_OUTCOMES})
        print(f"  predicted by the node's own code: {_counts_text(predicted, MAPPER_OUTCOMES)}")
        for outcome in MAPPER_OUTCOMES:
            if details.get(outcome) and outcome != 'frames_mapped':
                print(f'    {outcome}: {_counts_text(details[outcome])}')
        print(f'  node counted (fuzz part): {_counts_text(counted, MAPPER_OUTCOMES)}; in all: '
              f'received {v("frames_received")}, camera infos {v("camera_info_received")}, '
              f'detections integrated {v("detections")}, landmarks {v("landmarks")}, flowers '
              f'{v("flowers")} ({v("flowers_on_trees")} on trees)')
        unaccounted = v('frames_received') - sum(v(k) for k in MAPPER_OUTCOMES) - v('queue')
        lost = frames - (v('frames_received') - sum(base.values()))
        not_placed = v('detections_not_placed') - self.not_placed_base[0]
        predicted_not_placed = self.replica.mapper.rejected - self.not_placed_base[1]
        print(f'  lost in transport {lost}; unaccounted {unaccounted}; detections the mapper '
              f'placed nowhere (non-finite or off the canopy): {not_placed}, predicted '
              f'{predicted_not_placed}')
        report.check('mapper: detections placed nowhere as predicted',
                     not_placed == predicted_not_placed,
                     f'node {not_placed}, predicted {predicted_not_placed}')
        report.check('mapper: camera infos all counted by the node', in_sync)
        report.check('mapper: every frame received', lost == 0, f'{lost} lost')
        report.check('mapper: unaccounted 0', unaccounted == 0, str(unaccounted))
        report.check('mapper: counted by reason as predicted',
                     all(counted[k] == predicted[k] for k in MAPPER_OUTCOMES),
                     f'node {_counts_text(counted, MAPPER_OUTCOMES)}')
        if counted['errors']:
            print(f'  note: {counted["errors"]} frame(s) counted as mapping errors (logged as '
                  f'errors), not under a skip reason: {_counts_text(details["errors"])}')
        node_detections = v('detections') - base_detections
        replica_detections = self.replica.detections - replica_base
        report.check('mapper: detections integrated as predicted',
                     node_detections == replica_detections,
                     f'node {node_detections}, predicted {replica_detections}')
        landmarks = len(self.replica.mapper.landmarks)
        report.check('mapper: landmarks as predicted', v('landmarks') == landmarks,
                     f'node {v("landmarks")}, predicted {landmarks}')
        counts, unassigned = self.replica.mapper.tree_counts()
        flowers = int(counts.sum()) + unassigned
        report.check('mapper: flowers as predicted', v('flowers') == flowers,
                     f'node {v("flowers")}, predicted {flowers}')
        report.check('mapper: node alive', self.node.alive())
        report.check('mapper: next good frame mapped', mapped_final,
                     f'frames_mapped {v("frames_mapped")}, detections {v("detections")}')
