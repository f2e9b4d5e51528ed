"""The ``segmenter`` node: a thin ROS 2 layer over :class:`FlowerSegmenter`.

Topics (relative names but ``/diagnostics``, so namespaces and ``-r`` remapping work):

- subscribes ``image`` (sensor_msgs/Image), sensor-data QoS with depth 1; with the read-only
  parameter ``input_transport:=compressed`` it subscribes ``image/compressed``
  (sensor_msgs/CompressedImage, JPEG or PNG, image_transport's naming) instead;
- publishes ``mask`` (mono8, 0/255, input size and header), ``detections``
  (vision_msgs/Detection2DArray, input header, one Detection2D per counted flower in the
  count's order: pixel bbox, ``class_id`` ``'flower'``, ``score`` = the mean softmax flower
  probability over its pixels, in [0, 1]; conventions in
  :mod:`flower_seg_ros.segmenter_messages`), ``bloom_count`` (std_msgs/UInt32, the flowers
  in this frame: summed over frames it counts a flower once per frame that sees it; per-tree
  counts come from the bloom mapper), ``flowers`` (geometry_msgs/PoseArray, deprecated, see
  below), and, only while subscribed, ``overlay`` (rgb8) and ``uncertainty`` (32FC1, the
  spread of the Monte Carlo votes, in [0, 0.5]);
- publishes its diagnostics on the absolute ``/diagnostics`` (diagnostic_msgs/DiagnosticArray,
  one status named ``<fully qualified node name>: flower segmentation``, as diagnostic_updater
  does: :mod:`flower_seg_ros.diagnostics`).

``flowers`` (input header, one pose per counted flower at its centroid, ``position`` =
(column, row, 0) in pixels) is deprecated in favour of ``detections`` and will be removed: a
Pose means metres in the header's frame, so RViz and tf2 place these pixel positions wrongly.
It is still published, as before.

The input subscription and the ``mask``, ``overlay`` and ``uncertainty`` publishers take the
standard QoS override parameters, keyed by the fully qualified topic name after namespace and
remapping: ``qos_overrides./image.subscription.reliability`` in the root namespace,
``qos_overrides./cam0/image.subscription.reliability`` under ``-r __ns:=/cam0``.

The parameters' defaults are the core's: :class:`~flower_seg_ros.core.pipeline.PipelineConfig`
(``config/segmenter.yaml`` repeats them, and a test checks it does).

Topics, parameters and services exist as soon as the process has loaded the network. The
worker thread first warms the pipeline up (one pass over a small synthetic frame: numba
compiles RGR on a fresh install, torch initialises; seconds); meanwhile the diagnostics say
``warming up`` and a frame that arrives waits in the mailbox for it. The subscription callback
only checks the message layout and parks the frame in a one-slot mailbox; the worker runs the
pipeline on the newest frame. A frame that replaces one still waiting in the mailbox is
counted as dropped. Changing a refinement or counting parameter (``tau0`` and friends,
``refinement``, the ``crf_*`` weights) re-refines the last frame from its cached scores on the
worker thread and republishes it (mask, detections, count, ...) with the same header: a
consumer of ``detections`` must replace the detections it holds for that stamp, not add to them
(the bloom mapper does).

With ``auto_scale`` the worker probes frames for their scale (``choose_scale``, as
``segment --scale auto``) until one shows flowers and sets its own ``scale`` parameter to the
choice, or keeps it after :data:`AUTO_SCALE_FRAMES` frames without (diagnostics ``auto_scale``).

``refinement`` selects the method (``rgr``, the paper's; ``densecrf``; ``rgr+densecrf``, the
default; ``none`` = ``S > tau0``, see :func:`flower_seg_ros.core.refinement.refine`).
With ``densecrf`` and ``none`` the ``uncertainty`` image is all zeros (no Monte Carlo sets).
The CRF (pydensecrf2) holds the Python GIL while it runs, so the node's callbacks (frame
receipt, parameter services) wait for it meanwhile.

The parameters (defaults, descriptors, the config they make) are
:mod:`flower_seg_ros.segmenter_parameters`; the messages in and out <-> numpy
:mod:`flower_seg_ros.segmenter_messages`; this module is the node around them.
"""

import collections
import copy
import os
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from flower_seg_ros import diagnostics, image_codec, segmenter_messages
from flower_seg_ros.core.counting import instance_means
from flower_seg_ros.core.pipeline import FlowerSegmenter
from flower_seg_ros.core.scale_choice import choose_scale
from flower_seg_ros.node_process import run_node
from flower_seg_ros.segmenter_parameters import (CONFIG_FIELDS, DESCRIPTORS, make_config,
                                                 NODE_DEFAULTS, parameter_defaults, PARAMETERS,
                                                 REFINE_PARAMETERS)
from geometry_msgs.msg import PoseArray
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (HistoryPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy)
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import UInt32
from vision_msgs.msg import Detection2DArray


NODE_NAME = 'segmenter'

#: With ``auto_scale``: frames probed without enough flowers before the node keeps its scale.
AUTO_SCALE_FRAMES = 10

# input_transport -> (message type, relative topic), image_transport's naming.
INPUT_TRANSPORTS = {'raw': (Image, 'image'), 'compressed': (CompressedImage, 'image/compressed')}

# The public names; those of the parameters are segmenter_parameters', importable from here too.
__all__ = ['CONFIG_FIELDS', 'DESCRIPTORS', 'INPUT_TRANSPORTS', 'main', 'NODE_DEFAULTS',
           'NODE_NAME', 'parameter_defaults', 'PARAMETERS', 'REFINE_PARAMETERS', 'SegmenterNode']


def _auto_scale_state(on):
    """Return ``auto_scale``'s state as it starts: probing when ``on``, else off.

    ``state`` is 'probing' (``frames`` probed so far), then 'chosen' or 'kept' (``choice``
    says what), or 'off'.
    """
    return {'state': 'probing' if on else 'off', 'frames': 0, 'choice': ''}


class _Frame:
    __slots__ = ('msg', 'received')

    def __init__(self, msg, received):
        self.msg = msg
        self.received = received


class SegmenterNode(Node):
    """ROS 2 node wrapping :class:`flower_seg_ros.core.pipeline.FlowerSegmenter`."""

    def __init__(self, scorer=None, **kwargs):
        """Create the node; ``scorer`` replaces the network (else loaded from ``model_path``)."""
        super().__init__(NODE_NAME, **kwargs)
        for name, (default, descriptor) in PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(**descriptor))
        self._values = {name: self.get_parameter(name).value for name in PARAMETERS}
        # Validates the start-up values (ValueError naming the field).
        self._config = self._make_config(self._values)

        if scorer is None:
            self._segmenter = FlowerSegmenter.from_model_file(
                self._values['model_path'] or None, device=self._values['device'],
                config=self._config)
            self._scorer = self._segmenter.scorer
        else:
            self._scorer = scorer
            self._segmenter = self._make_segmenter(self._config)

        self._lock = threading.Lock()
        self._wakeup = threading.Condition(self._lock)
        self._pending = None          # newest frame waiting for the worker
        self._refine_requested = False
        self._stop = False
        self._last = None             # (header, image, scores) of the last processed frame
        self._stats = collections.Counter()
        self._bad_reasons = collections.Counter()
        self._latencies = collections.deque(maxlen=100)
        self._last_frame = {}
        self._warming_up = True       # until the worker's warm-up pass has ended
        self._auto_scale = _auto_scale_state(self._values['auto_scale'])
        self._choosing_scale = False  # the worker is setting the scale auto_scale chose
        self._warm_up_error = None
        self._warm_up_seconds = None

        image_qos = copy.copy(qos_profile_sensor_data)
        image_qos.depth = 1
        out_qos = QoSProfile(depth=2, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE)
        overridable = QoSOverridingOptions.with_default_policies
        self._mask_pub = self.create_publisher(Image, 'mask', out_qos,
                                               qos_overriding_options=overridable())
        self._count_pub = self.create_publisher(UInt32, 'bloom_count', 10)
        self._flowers_pub = self.create_publisher(PoseArray, 'flowers', 10)
        self._detections_pub = self.create_publisher(Detection2DArray, 'detections', 10)
        self._overlay_pub = self.create_publisher(Image, 'overlay', out_qos,
                                                  qos_overriding_options=overridable())
        self._uncertainty_pub = self.create_publisher(Image, 'uncertainty', out_qos,
                                                      qos_overriding_options=overridable())
        self._diag_pub = self.create_publisher(DiagnosticArray, diagnostics.TOPIC, 10)
        self._sub = self._subscribe_input(image_qos, overridable())
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)

        self._worker = threading.Thread(target=self._run_worker, name='segmenter-worker',
                                        daemon=True)
        self._worker.start()
        self.get_logger().info(
            f'ready: subscribed to {self._sub.topic_name}, scale={self._values["scale"]}, '
            f'tau0={self._values["tau0"]}, refinement={self._values["refinement"]}, '
            f'device={self._values["device"]}; warming up')

    # ----------------------------------------------------------------- configuration
    # The PipelineConfig of parameter values; ValueError, starting with the field's name.
    _make_config = staticmethod(make_config)

    def _warm_up(self):
        """Run the pipeline once on a small synthetic frame (on the worker thread).

        This loads (or compiles) the numba kernels of RGR and initialises torch, so the first
        real frame has a normal latency. A failure is logged and shown in the diagnostics;
        the node keeps running (each frame then reports its own error).
        """
        started = time.monotonic()
        yy, xx = np.mgrid[0:96, 0:96]
        frame = np.empty((96, 96, 3), dtype=np.uint8)
        frame[:] = (60, 110, 45)
        frame[(yy - 48) ** 2 + (xx - 40) ** 2 < 100] = (245, 240, 245)
        with self._lock:
            segmenter = self._segmenter
        try:
            segmenter.segment(frame)
        except Exception as error:  # noqa: B902 - report it, frames may still work
            self._warm_up_error = repr(error)
            self.get_logger().error(f'pipeline warm-up failed: {error!r}')
        seconds = time.monotonic() - started
        with self._lock:
            self._warming_up = False
            self._warm_up_seconds = seconds
        if self._warm_up_error is None and not self._stop:
            self.get_logger().info(f'pipeline warmed up in {seconds:.2f} s')

    def _make_segmenter(self, config):
        return FlowerSegmenter(self._scorer, config)

    def _check_parameters(self, parameters):
        values = dict(self._values)
        for parameter in parameters:
            if parameter.name in values:
                values[parameter.name] = parameter.value
        try:
            self._make_config(values)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters):
        with self._lock:
            changed = {p.name for p in parameters
                       if p.name in self._values and self._values[p.name] != p.value}
            if not changed:
                return
            for parameter in parameters:
                if parameter.name in changed:
                    self._values[parameter.name] = parameter.value
            self._config = self._make_config(self._values)
            self._segmenter = self._make_segmenter(self._config)
            if 'auto_scale' in changed:
                self._auto_scale = _auto_scale_state(self._values['auto_scale'])
            elif ('scale' in changed and self._auto_scale['state'] == 'probing'
                    and not self._choosing_scale):
                # A scale given by hand while probing is the user's choice: the probes stop.
                self._auto_scale.update(state='kept', choice='scale set by hand')
            if changed & set(REFINE_PARAMETERS):
                self._refine_requested = True
                self._wakeup.notify()
        self.get_logger().info('parameters set: ' + ', '.join(
            f'{name}={self._values[name]}' for name in sorted(changed)))

    # ----------------------------------------------------------------- input
    def _subscribe_input(self, qos, qos_options):
        """Subscribe ``image`` or, with ``input_transport:=compressed``, ``image/compressed``."""
        transport = self._values['input_transport']
        if transport not in INPUT_TRANSPORTS:
            raise ValueError(f'input_transport: {transport!r} is not one of '
                             f'{", ".join(INPUT_TRANSPORTS)}')
        msg_type, topic = INPUT_TRANSPORTS[transport]
        return self.create_subscription(msg_type, topic, self._on_image, qos,
                                        qos_overriding_options=qos_options)

    def _on_image(self, msg):
        received = time.monotonic()
        with self._lock:
            self._stats['received'] += 1
            cap = int(self._values['max_input_pixels'])
        try:
            segmenter_messages.check_frame(msg, cap)
        except image_codec.ImageFormatError as error:
            self._count_bad(error)
            return
        with self._lock:
            if self._pending is not None:
                self._stats['dropped'] += 1
            self._pending = _Frame(msg, received)
            self._wakeup.notify()

    def _count_bad(self, error):
        with self._lock:
            self._stats['bad'] += 1
            self._bad_reasons[error.reason] += 1
            total = self._stats['bad']
        self.get_logger().warning(f'skipping bad frame ({total} so far): {error}',
                                  throttle_duration_sec=5.0)

    # ----------------------------------------------------------------- worker
    def _run_worker(self):
        self._warm_up()
        while True:
            with self._lock:
                while not (self._stop or self._pending is not None or self._refine_requested):
                    self._wakeup.wait()
                if self._stop:
                    return
                if self._refine_requested:
                    self._refine_requested = False
                    job, frame = 'refine', None
                else:
                    job, frame = 'frame', self._pending
                    self._pending = None
                segmenter = self._segmenter
            try:
                if job == 'refine':
                    self._refine_last(segmenter)
                else:
                    self._process(frame, segmenter)
            except image_codec.ImageFormatError as error:
                self._count_bad(error)
            except Exception as error:  # noqa: B902 - keep the node running, report it
                if self._stop or not self.context.ok():
                    return
                with self._lock:
                    self._stats['errors'] += 1
                self.get_logger().error(f'pipeline failed on a frame: {error!r}',
                                        throttle_duration_sec=5.0)

    def _process(self, frame, segmenter):
        msg = frame.msg
        started = time.monotonic()
        image = segmenter_messages.decode_frame(msg)
        with self._lock:
            probing = self._auto_scale['state'] == 'probing'
        if probing:
            segmenter = self._choose_scale(image, segmenter, msg.header)
        scores = segmenter.score(image)
        result = segmenter.refine(image, scores)
        if self._stop:
            return
        published = self._publish_result(msg.header, image, result)
        with self._lock:
            self._last = (msg.header, image, scores)
            self._stats['processed'] += 1
            self._latencies.append(published - frame.received)
            self._last_frame = {
                'last_stamp': f'{msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d}',
                'last_latency_s': published - frame.received,
                'last_queue_wait_s': started - frame.received,
                'last_processing_s': published - started,
                'last_count': result.count.count,
            }
            for stage, seconds in result.timings.items():
                self._last_frame[f'stage_{stage}_s'] = seconds
        self._publish_diagnostics()

    def _choose_scale(self, image, segmenter, header):
        """Probe ``image`` for the scale (``auto_scale``); return the segmenter to use.

        On a choice the node sets its own ``scale`` parameter (so ``ros2 param get`` and the
        parameter events show it) and the frame is segmented at it.
        """
        choice = choose_scale(segmenter, [image])
        stamp = f'{header.stamp.sec}.{header.stamp.nanosec:09d}'
        with self._lock:
            if self._auto_scale['state'] != 'probing':      # switched off meanwhile
                return self._segmenter
            self._auto_scale['frames'] += 1
            frames = self._auto_scale['frames']
        if choice.scale is None:
            if frames >= AUTO_SCALE_FRAMES:
                with self._lock:
                    self._auto_scale.update(state='kept', choice=(
                        f'no flowers in {frames} frames; scale kept'))
                self.get_logger().warning(
                    f'auto_scale: too few flowers in {frames} frames at any probe scale; '
                    f'keeping scale {self._values["scale"]}')
            return segmenter
        text = (f'{choice.scale:g} from the frame of {stamp} (blossoms {choice.diameter:.0f} px '
                f'at probe {choice.trusted:g})')
        with self._lock:
            self._choosing_scale = True       # not a scale set by hand
        result = self.set_parameters([Parameter('scale', Parameter.Type.DOUBLE,
                                                float(choice.scale))])[0]
        with self._lock:
            self._choosing_scale = False
            if result.successful:
                self._auto_scale.update(state='chosen', choice=text)
            else:
                self._auto_scale.update(state='kept', choice=f'{text} refused: {result.reason}')
            segmenter = self._segmenter
        self.get_logger().info(f'auto_scale: scale {text}' if result.successful
                               else f'auto_scale: {self._auto_scale["choice"]}')
        return segmenter

    def _refine_last(self, segmenter):
        with self._lock:
            last = self._last
        if last is None:
            return
        header, image, scores = last
        started = time.monotonic()
        result = segmenter.refine(image, scores)
        if self._stop:
            return
        self._publish_result(header, image, result)
        with self._lock:
            self._stats['republished'] += 1
            self._last_frame['last_count'] = result.count.count
            self._last_frame['last_refine_s'] = time.monotonic() - started
        self._publish_diagnostics()

    def _publish_result(self, header, image, result):
        """Publish all outputs of one frame; return the time the mask was published."""
        self._mask_pub.publish(segmenter_messages.mask_msg(header, result.mask))
        mask_published = time.monotonic()
        self._count_pub.publish(UInt32(data=int(result.count.count)))
        self._flowers_pub.publish(segmenter_messages.flowers_msg(header, result.count.instances))
        self._detections_pub.publish(segmenter_messages.detections_msg(
            header, result.count.instances, instance_means(result.count, result.scores.fg)))
        if self._overlay_pub.get_subscription_count() > 0:
            self._overlay_pub.publish(segmenter_messages.overlay_msg(header, image, result.mask))
            with self._lock:
                self._stats['overlays'] += 1
        if self._uncertainty_pub.get_subscription_count() > 0:
            self._uncertainty_pub.publish(
                segmenter_messages.uncertainty_msg(header, result.spread))
            with self._lock:
                self._stats['uncertainty'] += 1
        return mask_published

    # ----------------------------------------------------------------- diagnostics
    def diagnostics_values(self):
        """Return the current counters and latency figures as a name -> value dict."""
        with self._lock:
            latencies = list(self._latencies)
            values = {
                'frames_received': self._stats['received'],
                'frames_processed': self._stats['processed'],
                'frames_dropped': self._stats['dropped'],
                'frames_bad': self._stats['bad'],
                'frames_republished': self._stats['republished'],
                'pipeline_errors': self._stats['errors'],
                'overlays_published': self._stats['overlays'],
                'uncertainty_published': self._stats['uncertainty'],
            }
            for reason in ('unknown_encoding', 'bad_step', 'bad_data_length', 'zero_size',
                           'too_large', 'unknown_format', 'corrupt_compressed'):
                values['bad_' + reason] = self._bad_reasons[reason]
            values.update(self._last_frame)
            values['state'] = 'warming up' if self._warming_up else 'running'
            if self._warm_up_seconds is not None:
                values['warm_up_s'] = self._warm_up_seconds
            values['tau0'] = self._values['tau0']
            values['refinement'] = self._values['refinement']
            values['scale'] = self._values['scale']
            auto = self._auto_scale
            values['auto_scale'] = (f'probing ({auto["frames"]} frames so far)'
                                    if auto['state'] == 'probing'
                                    else f'{auto["state"]}: {auto["choice"]}'
                                    if auto['choice'] else auto['state'])
        if latencies:
            values['latency_mean_s'] = sum(latencies) / len(latencies)
            values['latency_max_s'] = max(latencies)
        return values

    def _publish_diagnostics(self):
        if self._stop:
            return
        values = self.diagnostics_values()
        if self._warm_up_error is not None:
            level, message = diagnostics.ERROR, f'warm-up failed: {self._warm_up_error}'
        elif values['pipeline_errors']:
            level, message = diagnostics.ERROR, 'pipeline errors'
        elif values['frames_bad']:
            level, message = diagnostics.WARN, 'bad frames skipped'
        elif values['state'] == 'warming up':
            level, message = diagnostics.OK, 'warming up'
        else:
            level, message = diagnostics.OK, 'ok'
        array_msg = diagnostics.make_array(self.get_clock().now().to_msg(),
                                           self.get_fully_qualified_name(), level, message,
                                           values)
        try:
            self._diag_pub.publish(array_msg)
        except Exception:  # noqa: B902 - the context may be shutting down
            if not self._stop and self.context.ok():
                raise

    # ----------------------------------------------------------------- shutdown
    def stop(self, timeout=1.0):
        """Stop the worker thread and wait up to ``timeout`` s; return True when it ended.

        A worker still warming up is not waited for (it has nothing to publish, and a numba
        compilation cannot be interrupted): True as well.
        """
        with self._lock:
            self._stop = True
            self._wakeup.notify_all()
            warming_up = self._warming_up
        self._worker.join(0.0 if warming_up else timeout)
        return warming_up or not self._worker.is_alive()


def _stop_worker(node):
    # Half a second lets a frame that is nearly done publish; longer, and a stop under
    # ros2 launch on a busy machine passes 2 s (the CRF holds the GIL).
    if not node.stop(timeout=0.5):
        # The ROS context may be gone already (signal), so not through rosout.
        print('[segmenter] worker still busy with a frame at shutdown; exiting anyway',
              file=sys.stderr)


def main(args=None, fast_exit=True, interrupts=None):
    """Entry point of ``ros2 run flower_seg_ros segmenter``.

    :func:`~flower_seg_ros.node_process.run_node` runs the node: bad start-up input (ROS
    arguments, a parameters file, a parameter value or type, the model file) gives one error
    line and exit status 1. After a clean shutdown (worker stopped, node destroyed, ROS context
    shut down) the process leaves with ``os._exit`` when ``fast_exit`` is true: tearing down
    torch and the other extension modules in the interpreter's finalisation takes seconds on a
    busy machine, and there is nothing left to release.
    """
    code = run_node(NODE_NAME, SegmenterNode, args=args, interrupts=interrupts,
                    before_destroy=_stop_worker)
    if fast_exit:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == '__main__':
    sys.exit(main())
