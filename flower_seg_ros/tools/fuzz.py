"""``flower-seg fuzz``: bad input into the running nodes and the bag tools, every bit counted.

Three targets, bounded by ``--count`` (messages into the nodes, all kinds together) and
``--minutes`` (the whole run), drawn from ``--seed``:

1. **segmenter**: the node (``python -m flower_seg_ros.segmenter_node``) runs as a subprocess on
   its own ROS domain (``--domain-id``, loopback-only Fast DDS as ``bench-node``) with
   ``input_transport:=compressed``, a reliable subscription and ``max_input_pixels`` of
   :data:`SEGMENTER_CAP_FRAMES` good frames (so a header bit-flipped to a larger size is refused
   as ``too_large`` instead of stalling the CPU). Half the messages go to its
   ``image/compressed``: random bytes, truncated, bit-flipped and junk-headed JPEG/PNG, wrong
   ``format`` strings, empty data, declared sizes huge, zero or larger than the data, tiny,
   grey, RGBA and 16-bit images, and good frames (crops of the shipped samples) in between
   (:data:`SEGMENTER_KINDS`). Each payload is classified here with the node's own code
   (:func:`~flower_seg_ros.segmenter_messages.check_frame` as its subscription callback calls
   it, :func:`~flower_seg_ros.segmenter_messages.decode_frame` as its worker does), so its
   ``/diagnostics`` counters must reconcile with what was sent: the bad ones by reason at
   receipt exactly; a payload that passes the header check is processed, dropped (replaced in
   the mailbox while the worker was busy) or, if it does not decode, bad at decoding;
   ``received = processed + dropped + bad + pipeline errors``. Every
   :data:`SEGMENTER_SYNC_EVERY` payloads one goes to the idle node, its fate then certain. A
   good frame sent last must come back as the ``mask`` and ``detections`` it gave before the
   fuzz.
2. **mapper**: the bloom mapper (``python -m flower_seg_ros.bloom_mapper_node``, a row of three
   trees, ``tf_timeout:=0``, diagnostics at 10 Hz) gets the other half: ``Detection2DArray``
   frames with NaN, infinite, negative, huge or inverted boxes, none or very many detections,
   unknown, empty or odd ``frame_id`` s, stamps from the far future, zero or out of range, a
   camera with no transform at the stamp; each frame with a ``CameraInfo`` of its own stamp,
   good or bad (zero/NaN/infinite K, P or R, wrong ``D`` lengths, NaN ``D``, unknown or fisheye
   distortion models, zero size) (:data:`MAPPER_KINDS`); a few frames come before any camera
   info, and the node is started once on a trees file and once on a state file that do not
   parse (exit status 1, one line). A replica here (the same
   :class:`~flower_seg_ros.core.bloom_map.mapper.BloomMapper`, a ``tf2_ros.Buffer`` with the
   same transforms, :mod:`flower_seg_ros.bloom_map_messages`) predicts each frame's fate, so
   the node's counters must equal the prediction reason by reason, with the detections it
   integrated and its flower count; the last good frame must be mapped. Frames go in blocks
   of :data:`MAPPER_BLOCK`, each block's camera infos first (the node keeps the last 50 by
   stamp), the next block after the node has done this one.
3. **bags**: bit-flipped, truncated and metadata-damaged copies of a small simulated row drive
   (``flower-seg simulate-row``; MCAP, and a sqlite3 ``.db3`` copy: the format the project's
   ``--write-bag-storage sqlite3`` writes), also with sound containers around damaged
   messages, a copy without ``/tf`` and ``/tf_static``, and a trees file that does not parse,
   through ``flower-seg segment BAG --topic T -o OUT`` and ``flower-seg map BAG --trees F -o
   OUT`` (``--bag-tools``; ``--refinement none``) as subprocesses: each must end with exit
   status 0, 1 or 2 (never a signal), never print a Python traceback, say why on stderr when
   it is not 0, and leave nothing half-written in ``OUT`` (no ``*.tmp``; every CSV, JSON and
   PNG complete; ``map`` with status 0 or 1 has all of its outputs).

Prints, per target, the messages sent by kind, what the node counted by reason, the
unaccounted (must be 0), whether the node is alive and the next good frame was processed, the
bag runs by exit status and the tracebacks seen (must be 0). Exit status 0 when every check
passes, 1 otherwise, 2 for bad options.
"""

import argparse
import array
import collections
import contextlib
import csv
import json
import math
import os
import pathlib
import random
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time

HELP = ('Fuzz the segmenter and bloom mapper nodes and the segment/map bag tools with bad '
        'input: every bad input counted, nodes alive, the next good frame processed.')

#: The good frames' size (width, height): small, so the node on a CPU keeps up with them.
FRAME_SIZE = (160, 120)
#: The segmenter's max_input_pixels during the fuzz, in good frames.
SEGMENTER_CAP_FRAMES = 16
#: Messages the segmenter may be behind (sent, not yet received by it) before sending waits.
SEGMENTER_WINDOW = 200
#: Every this many payloads, one that passes the header check goes to the node while it idles.
SEGMENTER_SYNC_EVERY = 40
#: Messages between two progress lines.
PROGRESS_EVERY = 1000
#: Mapper frames per block (the node keeps the camera infos of the last 50 stamps).
MAPPER_BLOCK = 40
#: Camera infos published back to back (the node's camera_info history holds 5).
INFO_BURST = 3
#: The mapper's camera frames: one on /tf_static, one on /tf at a single stamp only.
STATIC_CAMERA, MOVING_CAMERA = 'fuzz_camera', 'fuzz_moving_camera'
MOVING_STAMP = (1_700_000_000, 0)
IMAGE_TOPIC = '/camera/image_raw/compressed'

#: Segmenter payload kind -> weight.
SEGMENTER_KINDS = {
    'good_jpeg': 4, 'good_png': 2, 'random_bytes': 12, 'empty': 3, 'truncated_jpeg': 10,
    'truncated_png': 7, 'bitflip_jpeg': 18, 'bitflip_png': 10, 'junk_after_header': 5,
    'wrong_format': 8, 'huge_declared': 5, 'larger_declared': 3,
    'zero_declared': 3, 'tiny_image': 4,
    'odd_image': 4, 'big_random': 2,
}
#: Mapper frame kind -> weight (each frame also carries a camera info of its stamp).
MAPPER_KINDS = {
    'good': 30, 'no_detections': 4, 'many_detections': 2, 'nan_boxes': 5, 'inf_boxes': 5,
    'negative_boxes': 4, 'huge_boxes': 4, 'inverted_boxes': 4, 'unknown_frame': 5,
    'empty_frame_id': 3, 'odd_frame_id': 3, 'no_transform_at_stamp': 5, 'far_future': 3,
    'zero_stamp': 2, 'odd_stamp': 3, 'bad_camera_info': 18,
}
#: Bad camera info kinds (a frame of kind ``bad_camera_info`` takes one).
CAMERA_INFO_FAULTS = ('zero_k', 'nan_k', 'inf_k', 'inf_cx', 'd_length_3', 'd_length_6',
                      'd_length_100', 'nan_d', 'unknown_model', 'equidistant', 'zero_size',
                      'nan_p', 'zero_fy', 'nan_r', 'huge_d')
#: Predicted / counted mapper outcomes, in the node's diagnostics names.
MAPPER_OUTCOMES = ('frames_mapped', 'skipped_no_camera_info', 'skipped_bad_camera_info',
                   'skipped_no_transform', 'errors', 'frames_dropped')
SEGMENTER_REASONS = ('unknown_encoding', 'bad_step', 'bad_data_length', 'zero_size',
                     'too_large', 'unknown_format', 'corrupt_compressed')


def add_arguments(parser):
    """Add the fuzz options to ``parser``."""
    parser.add_argument('--count', type=int, default=10_000,
                        help='messages into the two nodes, all kinds (default 10000; half to '
                             'each node)')
    parser.add_argument('--minutes', type=float, default=15.0,
                        help='time bound of the whole run; each target stops sending at its '
                             'share (default 15)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    parser.add_argument('--bag-runs', type=int, default=12,
                        help='corrupted bags, each through segment and map, besides the bag '
                             'without /tf and the bad trees file (default 12)')
    parser.add_argument('--bag-tools', default='segment,map',
                        help='the tools the bags go through (default segment,map)')
    parser.add_argument('--targets', default='segmenter,mapper,bags',
                        help='comma-separated: segmenter, mapper, bags (default all three)')
    parser.add_argument('--domain-id', type=int, default=89,
                        help='ROS_DOMAIN_ID of the nodes and this process (default 89)')
    parser.add_argument('--work', default=None, metavar='DIR',
                        help='keep the simulated bag, its corrupted copies and the outputs '
                             'here (default: a temporary folder, removed)')
    parser.add_argument('--startup-timeout', type=float, default=120.0,
                        help='seconds to wait for a node to come up (default 120)')


# ---------------------------------------------------------------------- reporting

class Report:
    """Checks and the lines printed with them; :attr:`failed` is the failed checks' names."""

    def __init__(self):
        self.failed = []

    def check(self, name, ok, detail=''):
        """Print ``name`` as passed or FAILED (with ``detail``); remember a failure."""
        print(f'  [{"ok" if ok else "FAILED"}] {name}' + (f': {detail}' if detail else ''),
              flush=True)
        if not ok:
            self.failed.append(name)
        return ok


def _counts_text(counter, keys=None):
    keys = keys if keys is not None else sorted(counter)
    return ', '.join(f'{key} {counter[key]}' for key in keys if counter[key]) or 'none'


# ---------------------------------------------------------------------- node processes

class NodeProcess:
    """A node run as ``python -m MODULE --ros-args ARGS`` on the fuzz's domain, log to a file."""

    def __init__(self, module, ros_args, domain_id, log_path):
        from flower_seg_ros.tools.bench_node import _ros_env
        self.log_path = pathlib.Path(log_path)
        self._log = open(self.log_path, 'w')
        command = [sys.executable, '-m', module, '--ros-args'] + list(ros_args)
        self.process = subprocess.Popen(command, env=_ros_env(domain_id),
                                        stdout=self._log, stderr=subprocess.STDOUT,
                                        start_new_session=True)

    def alive(self):
        return self.process.poll() is None

    def stop(self):
        """SIGINT, wait up to 15 s (then kill); return (exit status, log text)."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        try:
            self.process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._log.close()
        return self.process.returncode, self.log_path.read_text(errors='replace')


class Client:
    """This process's ROS node: publishers, subscriptions and a spin-until loop."""

    def __init__(self, domain_id):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from flower_seg_ros.tools.bench_node import _ros_env
        os.environ.update({k: v for k, v in _ros_env(domain_id).items()
                           if k in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'AMENT_PREFIX_PATH')})
        os.environ.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node('flower_seg_fuzz', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout, process=None):
        """Spin until ``predicate()`` or ``timeout`` s; stop early if ``process`` died."""
        deadline = time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            if process is not None and not process.alive():
                break
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def close(self):
        import rclpy
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)


def _int_values(values):
    out = {}
    for key, value in values.items():
        try:
            out[key] = int(value)
        except ValueError:
            out[key] = value
    return out


# ---------------------------------------------------------------------- segmenter payloads

SAMPLES = pathlib.Path(__file__).resolve().parents[1] / 'data' / 'samples'


def _good_images(rng, count=3):
    """Return ``count`` small orchard frames (RGB uint8) with blossoms, to encode and damage.

    Crops of :data:`FRAME_SIZE` from the shipped sample frames where 5-35 % of the pixels are
    flower (the network finds blossoms there at the node's default scale); rendered scenes if
    the samples are not there.
    """
    import cv2
    import numpy as np
    width, height = FRAME_SIZE
    crops = []
    for path in sorted(SAMPLES.glob('appleb_sample_*_mask.png')):
        image = cv2.imread(str(path).replace('_mask.png', '.jpg'))
        truth = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None or truth is None:
            continue
        for y in range(0, image.shape[0] - height, height):
            for x in range(0, image.shape[1] - width, width):
                if 0.05 <= (truth[y:y + height, x:x + width] > 127).mean() <= 0.35:
                    crops.append(np.ascontiguousarray(
                        image[y:y + height, x:x + width, ::-1]))
    if len(crops) >= count:
        return rng.sample(crops, count)
    from flower_seg_ros.core.synthetic import render_scene
    return [np.ascontiguousarray(render_scene('AppleB', rng.randrange(1000),
                                              shape=(height, width)).image)
            for _ in range(count)]


def _flip(data, rng, flips):
    data = bytearray(data)
    for _ in range(flips):
        index = rng.randrange(len(data))
        data[index] ^= 1 << rng.randrange(8)
    return bytes(data)


def _with_size(codec, data, width, height):
    """Return ``data`` (an encoded image) with its header declaring ``width`` × ``height``."""
    data = bytearray(data)
    if codec == 'png':
        data[16:24] = struct.pack('>II', width, height)
        return bytes(data)
    position = 2
    while position + 9 <= len(data):
        marker = data[position + 1]
        length = int.from_bytes(data[position + 2:position + 4], 'big')
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            data[position + 5:position + 9] = struct.pack('>HH', height, width)
            return bytes(data)
        position += 2 + length
    raise ValueError('no JPEG frame header')


def _odd_image(rng, image):
    """Return (format, data) of a valid but unusual image: grey, RGBA or 16-bit PNG, ..."""
    import cv2
    import numpy as np
    choice = rng.randrange(4)
    if choice == 0:
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        return 'mono8; png compressed mono8', cv2.imencode('.png', grey)[1].tobytes()
    if choice == 1:
        rgba = cv2.cvtColor(image, cv2.COLOR_RGB2BGRA)
        return 'png', cv2.imencode('.png', rgba)[1].tobytes()
    if choice == 2:
        wide = image.astype(np.uint16) * 257
        return 'rgb16; png compressed rgb16', cv2.imencode('.png', wide[:, :, ::-1])[1].tobytes()
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return 'jpg', cv2.imencode('.jpg', grey)[1].tobytes()


def segmenter_payload(kind, rng, images, encoded):
    """Return (format, data) of one payload of ``kind`` (:data:`SEGMENTER_KINDS`)."""
    from flower_seg_ros.image_codec import encode_compressed
    import numpy as np
    jpeg, png = encoded[rng.randrange(len(encoded))]
    if kind == 'good_jpeg':
        return jpeg
    if kind == 'good_png':
        return png
    if kind == 'random_bytes':
        return (rng.choice(('jpeg', 'png', 'rgb8; jpeg compressed bgr8')),
                rng.randbytes(rng.randrange(1, 2048)))
    if kind == 'big_random':
        return rng.choice(('jpeg', 'png')), rng.randbytes(rng.randrange(50_000, 300_000))
    if kind == 'empty':
        return rng.choice(('jpeg', 'png', '')), b''
    if kind in ('truncated_jpeg', 'truncated_png'):
        fmt, data = jpeg if kind == 'truncated_jpeg' else png
        return fmt, data[:rng.randrange(0, len(data))]
    if kind in ('bitflip_jpeg', 'bitflip_png'):
        fmt, data = jpeg if kind == 'bitflip_jpeg' else png
        return fmt, _flip(data, rng, rng.choice((1, 1, 2, 4, 8, 32)))
    if kind == 'junk_after_header':
        fmt, data = jpeg if rng.random() < 0.5 else png
        keep = rng.randrange(2, 40)
        junk = rng.randbytes(rng.randrange(0, 4096))
        return fmt, data[:keep] + junk + (b'\xff\xd9' if rng.random() < 0.5 else b'')
    if kind == 'wrong_format':
        fmt, data = jpeg if rng.random() < 0.5 else png
        wrong = rng.choice(('bmp', 'tiff', 'compressedDepth png', 'rgb8; compressedDepth',
                            '8UC1; jpeg2000', 'jpeg' if fmt != 'jpeg' else 'png',
                            'p n g', 'JPEG ', '\u00e9\u00e8; jp\u00e9g', 'x' * 300))
        return wrong, data
    if kind in ('huge_declared', 'larger_declared', 'zero_declared'):
        codec = 'jpeg' if rng.random() < 0.5 else 'png'
        fmt, data = jpeg if codec == 'jpeg' else png
        if kind == 'zero_declared':
            width, height = rng.choice(((0, 0), (0, 120), (160, 0)))
        elif kind == 'larger_declared':   # within the cap, more than the data holds
            width, height = rng.choice(((480, 360), (320, 960), (1280, 240)))
        elif codec == 'png':
            width, height = rng.choice(((100_000, 100_000), (2**31 - 1, 2), (60_000, 1_000)))
        else:
            width, height = rng.choice(((65_535, 65_535), (60_000, 1_000), (8_000, 8_000)))
        return fmt, _with_size(codec, data, width, height)
    if kind == 'tiny_image':
        shape = rng.choice(((1, 1), (2, 2), (1, 64), (64, 1), (3, 5), (8, 8)))
        tiny = np.asarray(images[0][:shape[0], :shape[1]])
        return encode_compressed(np.ascontiguousarray(tiny), rng.choice(('jpeg', 'png')))
    if kind == 'odd_image':
        return _odd_image(rng, images[rng.randrange(len(images))])
    raise ValueError(f'kind: unknown {kind!r}')


def classify_frame(msg, cap):
    """Return how the segmenter node takes ``msg``, with its own checks in its order.

    ``('receipt', reason)``: refused by its subscription callback; ``('decode', reason)``:
    refused by its worker; ``('error', repr)``: anything but a counted reason (a bug);
    ``('ok', '')``: decodes.
    """
    from flower_seg_ros import image_codec, segmenter_messages
    with _quiet_stderr():
        return _classify_frame(msg, cap, image_codec, segmenter_messages)


@contextlib.contextmanager
def _quiet_stderr():
    """Point file descriptor 2 at /dev/null meanwhile.

    libpng and libjpeg write to it directly about every corrupt image they meet.
    """
    sys.stderr.flush()
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def _classify_frame(msg, cap, image_codec, segmenter_messages):
    try:
        segmenter_messages.check_frame(msg, cap)
    except image_codec.ImageFormatError as error:
        return 'receipt', error.reason
    except Exception as error:  # noqa: B902 - the callback would raise: a finding
        return 'error', f'check_frame: {error!r}'
    try:
        segmenter_messages.decode_frame(msg)
    except image_codec.ImageFormatError as error:
        return 'decode', error.reason
    except Exception as error:  # noqa: B902 - counted as a pipeline error: a finding
        return 'error', f'decode_frame: {error!r}'
    return 'ok', ''


# ---------------------------------------------------------------------- segmenter target

class SegmenterFuzz:
    """The segmenter target: payloads into ``image/compressed``, its counters reconciled."""

    def __init__(self, args, client, report, work, budget, deadline):
        self.args, self.client, self.report, self.work = args, client, report, work
        self.budget, self.deadline = budget, deadline
        self.rng = random.Random(args.seed)
        self.diagnostics = {}
        self.masks, self.detections = {}, {}
        width, height = FRAME_SIZE
        self.cap = SEGMENTER_CAP_FRAMES * width * height

    def run(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from flower_seg_ros import diagnostics
        from flower_seg_ros.image_codec import encode_compressed
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CompressedImage, Image
        from vision_msgs.msg import Detection2DArray

        images = _good_images(self.rng)
        encoded = [(encode_compressed(image, 'jpeg'), encode_compressed(image, 'png'))
                   for image in images]
        print(f'\nsegmenter: input_transport compressed, reliable, max_input_pixels '
              f'{self.cap}; {self.budget} payloads (good frames {FRAME_SIZE[0]}x'
              f'{FRAME_SIZE[1]})', flush=True)
        node = NodeProcess('flower_seg_ros.segmenter_node', [
            '-p', 'input_transport:=compressed', '-p', f'max_input_pixels:={self.cap}',
            '-p', 'qos_overrides./image/compressed.subscription.reliability:=reliable',
            '-p', 'qos_overrides./image/compressed.subscription.depth:=1000'],
            self.args.domain_id, self.work / 'segmenter.log')
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        c = self.client.node
        publisher = c.create_publisher(CompressedImage, 'image/compressed', reliable)
        subs = [c.create_subscription(Image, 'mask', self._on_mask, QoSProfile(
                    depth=5, reliability=ReliabilityPolicy.RELIABLE)),
                c.create_subscription(Detection2DArray, 'detections', self._on_detections, 10),
                c.create_subscription(DiagnosticArray, diagnostics.TOPIC, self._on_diag, 50)]
        try:
            return self._fuzz(node, publisher, encoded, images)
        finally:
            for sub in subs:
                c.destroy_subscription(sub)
            c.destroy_publisher(publisher)
            code, log = node.stop()
            tracebacks = log.count('Traceback (most recent call last)')
            self.report.check('segmenter stopped cleanly by SIGINT', code == 0,
                              f'exit status {code}')
            self.report.check('no traceback in the segmenter log', tracebacks == 0,
                              f'{tracebacks} (log {node.log_path})' if tracebacks else '0')

    def _on_mask(self, msg):
        self.masks[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg

    def _on_detections(self, msg):
        self.detections[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg

    def _on_diag(self, msg):
        from flower_seg_ros import diagnostics
        for values in diagnostics.segmenter_values(msg, node_name='/segmenter'):
            self.diagnostics = _int_values(values)

    def _value(self, key):
        return int(self.diagnostics.get(key, 0))

    def _idle(self, sent):
        d = self.diagnostics
        return (d.get('state') == 'running' and self._value('frames_received') == sent
                and sent == self._value('frames_processed') + self._value('frames_dropped')
                + self._value('frames_bad') + self._value('pipeline_errors'))

    def _message(self, fmt, data, stamp, frame_id='fuzz_camera'):
        from sensor_msgs.msg import CompressedImage
        msg = CompressedImage(format=fmt)
        msg.header.frame_id = frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
        msg.data = array.array('B', data)
        return msg

    def _fuzz(self, node, publisher, encoded, images):
        args, report = self.args, self.report
        started = time.monotonic()
        if not self.client.spin_until(lambda: publisher.get_subscription_count() > 0
                                      and self.diagnostics.get('state') == 'running',
                                      args.startup_timeout, node):
            report.check('segmenter came up', False, 'no subscription / not warmed up')
            return
        print(f'  node up and warmed up after {time.monotonic() - started:.1f} s', flush=True)
        # The good frame of the end, once before the fuzz: the node must give it the same
        # mask and detections after.
        reference_stamp = (1_799_999_999, 0)
        fmt, data = encoded[0][0]
        publisher.publish(self._message(fmt, data, reference_stamp, 'fuzz_final'))
        if not self.client.spin_until(lambda: reference_stamp in self.masks
                                      and reference_stamp in self.detections, 60.0, node):
            report.check('segmenter: a good frame before the fuzz came back', False)
            return
        self.client.spin_until(lambda: self._idle(1), 10.0, node)
        kinds = list(SEGMENTER_KINDS)
        weights = [SEGMENTER_KINDS[k] for k in kinds]
        sent = collections.Counter({'reference_good_jpeg': 1})
        # ('receipt', reason), ('decode', reason), ('ok', '')
        expected = collections.Counter({('ok', ''): 1})
        findings = collections.Counter()
        total = 1
        stamp_ns = 1_800_000_000 * 10**9
        fuzz_started = time.monotonic()
        synced = collections.Counter()
        next_sync = 0
        while total < self.budget - 1 and time.monotonic() < self.deadline and node.alive():
            kind = self.rng.choices(kinds, weights)[0]
            fmt, data = segmenter_payload(kind, self.rng, images, encoded)
            stamp_ns += 10**6
            msg = self._message(fmt, data, divmod(stamp_ns, 10**9))
            stage, reason = classify_frame(msg, self.cap)
            expected[(stage, reason)] += 1
            if stage == 'error':
                findings[reason] += 1
            # Now and then a payload that passes the header check goes to an idle node, so
            # the worker's decoding meets it for sure and its fate is known exactly.
            sync = stage in ('ok', 'decode') and total >= next_sync
            if sync:
                next_sync = total + SEGMENTER_SYNC_EVERY
                self.client.spin_until(lambda: self._idle(total), 30.0, node)
                before = self._value('frames_processed'), self._value('bad_corrupt_compressed')
            publisher.publish(msg)
            sent[kind] += 1
            total += 1
            self.client.executor.spin_once(timeout_sec=0)
            if sync:
                if stage == 'ok':
                    want = before[0] + 1, before[1]
                else:
                    want = before[0], before[1] + 1
                self.client.spin_until(lambda: self._idle(total), 30.0, node)
                synced[stage] += 1
                if (self._value('frames_processed'),
                        self._value('bad_corrupt_compressed')) != want:
                    synced['not as predicted'] += 1
            if total % PROGRESS_EVERY == 0:
                print(f'  ... {total} sent ({time.monotonic() - fuzz_started:.0f} s)',
                      flush=True)
            if total - self._value('frames_received') > SEGMENTER_WINDOW:
                self.client.spin_until(
                    lambda: total - self._value('frames_received') <= SEGMENTER_WINDOW // 2,
                    30.0, node)
        fuzz_seconds = time.monotonic() - fuzz_started
        # The next good frame after the fuzz: it must come back as a mask and detections.
        self.client.spin_until(lambda: self._idle(total), 60.0, node)
        final_stamp = divmod(stamp_ns + 10**9, 10**9)
        fmt, data = encoded[0][0]
        publisher.publish(self._message(fmt, data, final_stamp, 'fuzz_final'))
        sent['final_good_jpeg'] += 1
        expected[('ok', '')] += 1
        total += 1
        came_back = self.client.spin_until(
            lambda: final_stamp in self.masks and final_stamp in self.detections, 60.0, node)
        self.client.spin_until(lambda: self._idle(total), 30.0, node)
        self._print(sent, expected, findings, total, fuzz_seconds, node, came_back, final_stamp,
                    synced, reference_stamp)

    def _print(self, sent, expected, findings, total, seconds, node, came_back, final_stamp,
               synced, reference_stamp):
        report = self.report
        v = self._value
        print(f'  sent {total} messages in {seconds:.1f} s: {_counts_text(sent)}')
        receipt = collections.Counter({r: n for (s, r), n in expected.items() if s == 'receipt'})
        decode = sum(n for (s, _), n in expected.items() if s == 'decode')
        decodable = expected[('ok', '')]
        print(f"  the node's own checks say: bad at receipt {sum(receipt.values())} "
              f'({_counts_text(receipt)}); bad at decoding {decode} (corrupt_compressed); '
              f'decodable {decodable}')
        counted = collections.Counter({r: v('bad_' + r) for r in SEGMENTER_REASONS})
        print(f'  node counted: received {v("frames_received")}, processed '
              f'{v("frames_processed")}, dropped {v("frames_dropped")}, bad {v("frames_bad")} '
              f'({_counts_text(counted)}), pipeline errors {v("pipeline_errors")}')
        lost = total - v('frames_received')
        unaccounted = v('frames_received') - (v('frames_processed') + v('frames_dropped')
                                              + v('frames_bad') + v('pipeline_errors'))
        decode_bad = counted['corrupt_compressed'] - receipt['corrupt_compressed']
        print(f'  lost in transport {lost}; unaccounted {unaccounted}; bad at decoding counted '
              f'{decode_bad} of {decode} (the others were replaced in the mailbox first)')
        report.check('segmenter: every message received', lost == 0, f'{lost} lost')
        report.check('segmenter: unaccounted 0', unaccounted == 0, str(unaccounted))
        report.check('segmenter: bad at receipt counted by reason',
                     all(counted[r] == receipt[r] for r in SEGMENTER_REASONS
                         if r != 'corrupt_compressed'),
                     f'node {_counts_text(counted)} vs {_counts_text(receipt)}')
        report.check('segmenter: bad at decoding counted, never more than sent',
                     0 <= decode_bad <= decode, f'{decode_bad} of {decode}')
        report.check('segmenter: the processed frames were decodable ones',
                     v('frames_processed') <= decodable,
                     f'{v("frames_processed")} of {decodable}')
        print(f'  sent to the idle node one at a time: {synced["ok"]} decodable, '
              f'{synced["decode"]} bad at decoding; outcome not as predicted: '
              f'{synced["not as predicted"]}')
        report.check('segmenter: payloads sent to the idle node processed or counted as '
                     'predicted', synced['not as predicted'] == 0
                     and synced['ok'] + synced['decode'] > 0, str(synced['not as predicted']))
        report.check('segmenter: no pipeline errors', v('pipeline_errors') == 0,
                     str(v('pipeline_errors')))
        report.check('segmenter: every payload is refused with a counted reason or decodes',
                     not findings, _counts_text(findings))
        report.check('segmenter: node alive', node.alive())
        same = False
        if came_back:
            mask, dets = self.masks[final_stamp], self.detections[final_stamp]
            before = self.masks[reference_stamp], self.detections[reference_stamp]
            same = (bytes(mask.data) == bytes(before[0].data)
                    and len(dets.detections) == len(before[1].detections))
            detail = (f'mask {mask.width}x{mask.height}, {len(dets.detections)} detections, '
                      f'{"the same as" if same else "NOT the same as"} before the fuzz')
        else:
            detail = 'no mask/detections within 60 s'
        report.check('segmenter: next good frame processed', came_back and same, detail)


# ---------------------------------------------------------------------- mapper messages

def _stamp(msg_header, stamp):
    msg_header.stamp.sec, msg_header.stamp.nanosec = stamp


def camera_info(stamp, fault=None):
    """Return the fuzz camera's CameraInfo (640x480, fx = fy = 500) at ``stamp``, ``fault``-y.

    ``fault`` is one of :data:`CAMERA_INFO_FAULTS` or None (a good one).
    """
    from sensor_msgs.msg import CameraInfo
    nan, inf = math.nan, math.inf
    info = CameraInfo()
    _stamp(info.header, stamp)
    info.header.frame_id = STATIC_CAMERA
    info.width, info.height = 640, 480
    info.distortion_model = 'plumb_bob'
    d = [0.0] * 5
    k = [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]
    r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    p = [500.0, 0.0, 319.5, 0.0, 0.0, 500.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    if fault == 'zero_k':
        k = [0.0] * 9
    elif fault == 'nan_k':
        k = [nan] * 9
    elif fault == 'inf_k':
        k[0] = k[4] = inf
    elif fault == 'inf_cx':
        k[2] = p[2] = inf
    elif fault in ('d_length_3', 'd_length_6', 'd_length_100'):
        d = [0.01] * int(fault.rsplit('_', 1)[1])
    elif fault == 'nan_d':
        d = [nan] * 5
    elif fault == 'huge_d':
        d = [1e300] * 5
    elif fault == 'unknown_model':
        info.distortion_model = 'fuzzy_lens'
    elif fault == 'equidistant':
        info.distortion_model, d = 'equidistant', [0.1, 0.01, 0.0, 0.0]
    elif fault == 'zero_size':
        info.width = info.height = 0
    elif fault == 'nan_p':
        p = [nan] * 12
    elif fault == 'zero_fy':
        p[5] = 0.0
    elif fault == 'nan_r':
        r = [nan] * 9
    elif fault is not None:
        raise ValueError(f'fault: unknown {fault!r}')
    info.d, info.k, info.r, info.p = d, k, r, p
    return info


def detections(stamp, frame_id, boxes):
    """Return a Detection2DArray of ``boxes`` ((cx, cy, size_x, size_y) each)."""
    from vision_msgs.msg import Detection2D, Detection2DArray, ObjectHypothesisWithPose
    msg = Detection2DArray()
    _stamp(msg.header, stamp)
    msg.header.frame_id = frame_id
    for cx, cy, sx, sy in boxes:
        detection = Detection2D()
        detection.header = msg.header
        detection.bbox.center.position.x, detection.bbox.center.position.y = cx, cy
        detection.bbox.size_x, detection.bbox.size_y = sx, sy
        hypothesis = ObjectHypothesisWithPose()
        hypothesis.hypothesis.class_id, hypothesis.hypothesis.score = 'flower', 0.9
        detection.results.append(hypothesis)
        msg.detections.append(detection)
    return msg


def _good_boxes(rng, n):
    return [(rng.uniform(0, 639), rng.uniform(0, 479), rng.uniform(4, 30), rng.uniform(4, 30))
            for _ in range(n)]


def mapper_frame_of(kind, rng, stamp):
    """Return (stamp, frame_id, boxes, camera info fault) of one mapper frame of ``kind``."""
    nan, inf = math.nan, math.inf
    frame_id, fault = STATIC_CAMERA, None
    boxes = _good_boxes(rng, rng.randrange(1, 12))
    if kind == 'no_detections':
        boxes = []
    elif kind == 'many_detections':
        boxes = _good_boxes(rng, rng.randrange(1000, 4000))
    elif kind in ('nan_boxes', 'inf_boxes', 'negative_boxes', 'huge_boxes', 'inverted_boxes'):
        value = {'nan_boxes': lambda: nan, 'inf_boxes': lambda: rng.choice((inf, -inf)),
                 'negative_boxes': lambda: -rng.uniform(1, 1e6),
                 'huge_boxes': lambda: rng.choice((1e300, 1.7e308, 1e12))}.get(kind)
        for _ in range(rng.randrange(1, 4)):
            if kind == 'inverted_boxes':
                box = (rng.uniform(0, 639), rng.uniform(0, 479), -rng.uniform(1, 50),
                       rng.choice((0.0, -1.0, nan)))
            else:
                box = list(_good_boxes(rng, 1)[0])
                for index in rng.sample(range(4), rng.randrange(1, 5)):
                    box[index] = value()
            boxes.insert(rng.randrange(len(boxes) + 1), tuple(box))
    elif kind == 'unknown_frame':
        frame_id = rng.choice(('no_such_camera', 'camera', 'map_', 'fuzz_camera_2'))
    elif kind == 'empty_frame_id':
        frame_id = ''
    elif kind == 'odd_frame_id':
        frame_id = rng.choice(('/' + STATIC_CAMERA, STATIC_CAMERA + ' ', 'a' * 2000,
                               'caméra/optique', 'map', '\t', '..', 'a b'))
    elif kind == 'no_transform_at_stamp':
        frame_id = MOVING_CAMERA
    elif kind == 'far_future':
        stamp = (rng.randrange(2**30, 2**31 - 1), rng.randrange(10**9))
        frame_id = rng.choice((STATIC_CAMERA, MOVING_CAMERA))
    elif kind == 'zero_stamp':
        stamp = (0, 0)
    elif kind == 'odd_stamp':
        stamp = rng.choice(((stamp[0], 2**32 - 1), (-stamp[0], 0), (-1, 999_999_999),
                            (-2**31, 0)))
    elif kind == 'bad_camera_info':
        fault = rng.choice(CAMERA_INFO_FAULTS)
    elif kind != 'good':
        raise ValueError(f'kind: unknown {kind!r}')
    return stamp, frame_id, boxes, fault


# ---------------------------------------------------------------------- mapper target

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
            if not self.infos:
                return 'skipped_no_camera_info', ''
            stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            info = self.infos.get(stamp, next(reversed(self.infos.values())))
            try:
                model = messages.camera_model(info)
            except ValueError as error:
                return 'skipped_bad_camera_info', str(error)
            stamped, reason = messages.camera_pose(
                self.buffer, 'map', msg.header.frame_id, Time.from_msg(msg.header.stamp),
                timeout=Duration(seconds=0.0))
            if stamped is None:
                return 'skipped_no_transform', reason
            key, camera, rays, depths, _ = messages.mapper_frame(msg, model, info, stamped)
            update = self.mapper.add_frame(key, camera, rays, depths)
            self.detections += update.observations
            return 'frames_mapped', ''
        except Exception as error:  # noqa: B902 - the node counts it in 'errors'
            return 'errors', f'{type(error).__name__}: {str(error)[:80]}'


def _static_transform(child, x, stamp):
    """Return map <- ``child``: a camera at (x, 0, 1.5) looking along +y (at the row)."""
    from geometry_msgs.msg import TransformStamped
    msg = TransformStamped()
    _stamp(msg.header, stamp)
    msg.header.frame_id, msg.child_frame_id = 'map', child
    msg.transform.translation.x, msg.transform.translation.z = float(x), 1.5
    # Optical axes: x right = +x, y down = -z, z forward = +y: a rotation of -90 deg about x.
    half = math.sqrt(0.5)
    msg.transform.rotation.x, msg.transform.rotation.w = -half, half
    return msg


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
            code, log = node.stop()
            tracebacks = log.count('Traceback (most recent call last)')
            self.report.check('mapper stopped cleanly by SIGINT', code == 0,
                              f'exit status {code}')
            self.report.check('no traceback in the mapper log', tracebacks == 0,
                              f'{tracebacks} (log {node.log_path})' if tracebacks else '0')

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
              f'detections integrated {v("detections")}, flowers {v("flowers")} '
              f'({v("flowers_on_trees")} on trees)')
        unaccounted = v('frames_received') - sum(v(k) for k in MAPPER_OUTCOMES) - v('queue')
        lost = frames - (v('frames_received') - sum(base.values()))
        rejected = self.replica.mapper.rejected
        print(f'  lost in transport {lost}; unaccounted {unaccounted}; detections the mapper '
              f'placed nowhere (non-finite or off the canopy; not in its diagnostics): '
              f'{rejected}')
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
        report.check('mapper: flowers as predicted', v('flowers') == len(self.replica.mapper
                                                                         .landmarks),
                     f'node {v("flowers")}, predicted {len(self.replica.mapper.landmarks)}')
        report.check('mapper: node alive', self.node.alive())
        report.check('mapper: next good frame mapped', mapped_final,
                     f'frames_mapped {v("frames_mapped")}, detections {v("detections")}')


# ---------------------------------------------------------------------- bags

def _tool(*arguments, timeout=600):
    """Run ``flower-seg ARGUMENTS`` (this interpreter); return (status, stdout, stderr, s)."""
    started = time.monotonic()
    command = [sys.executable, '-m', 'flower_seg_ros.cli'] + [str(a) for a in arguments]
    try:
        done = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, errors='replace', timeout=timeout)
        code, out, err = done.returncode, done.stdout, done.stderr
    except subprocess.TimeoutExpired as expired:
        code, out, err = 'timeout', str(expired.stdout or ''), str(expired.stderr or '')
    return code, out, err, time.monotonic() - started


def rewrite_bag(source, target, storage='mcap', keep=None, damage=None):
    """Write the messages of bag ``source`` to a new bag ``target`` (``mcap`` or ``sqlite3``).

    ``keep(topic)`` false leaves a topic out; ``damage(topic, raw)`` returns the serialized
    message to write instead of ``raw`` (e.g. bit-flipped: a bag whose container is sound and
    whose messages are not). Returns the messages damaged.
    """
    from flower_seg_ros.tools.lib.bag_io import _open_reader, typestore
    from rosbags.rosbag2 import StoragePlugin, Writer
    reader = _open_reader(source)
    store = typestore()
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    writer = Writer(pathlib.Path(target), version=Writer.VERSION_LATEST, storage_plugin=plugin)
    writer.open()
    damaged = 0
    try:
        connections = {}
        for connection in reader.connections:
            if keep is None or keep(connection.topic):
                connections[connection.id] = writer.add_connection(
                    connection.topic, connection.msgtype, typestore=store)
        for connection, log_time, raw in reader.messages():
            if connection.id not in connections:
                continue
            data = bytes(raw)
            if damage is not None:
                changed = damage(connection.topic, data)
                damaged += int(changed != data)
                data = changed
            writer.write(connections[connection.id], log_time, data)
    finally:
        writer.close()
        reader.close()
    return damaged


def _damage_messages(rng):
    """Return a ``damage`` for :func:`rewrite_bag`: a third of the messages bit-flipped or cut.

    The flips go after the 4-byte CDR header, mostly into the first 64 bytes (the header's
    stamp and frame_id, sequence lengths, the camera info's and transforms' numbers).
    """
    def damage(topic, raw):
        if rng.random() > 0.33 or len(raw) <= 4:
            return raw
        if rng.random() < 0.25:
            return raw[:rng.randrange(len(raw))]
        data = bytearray(raw)
        for _ in range(rng.choice((1, 2, 4))):
            reach = min(len(data), 64) if rng.random() < 0.8 else len(data)
            index = rng.randrange(4, max(5, reach))
            if index < len(data):
                data[index] ^= 1 << rng.randrange(8)
        return bytes(data)
    return damage


def corrupt_bag(source, target, kind, rng):
    """Copy bag folder ``source`` to ``target`` with its data file ``kind``-damaged.

    ``bitflip``: bits flipped, half in the first and last 16 KiB (headers, index, summary),
    half anywhere; ``truncate``: cut at a random point; ``metadata``: ``metadata.yaml`` cut
    short or bit-flipped; ``messages``: the messages' serialized data damaged in a sound
    container (:func:`rewrite_bag`). Returns a line saying what was done.
    """
    if kind == 'messages':
        storage = 'sqlite3' if any(p.suffix == '.db3' for p in pathlib.Path(source).iterdir()) \
            else 'mcap'
        damaged = rewrite_bag(source, target, storage, damage=_damage_messages(rng))
        return f'{damaged} serialized messages bit-flipped or cut, the container sound'
    shutil.copytree(source, target)
    data_file = next(p for p in sorted(pathlib.Path(target).iterdir())
                     if p.suffix in ('.mcap', '.db3'))
    if kind == 'metadata':
        meta = pathlib.Path(target) / 'metadata.yaml'
        text = meta.read_bytes()
        if rng.random() < 0.5:
            meta.write_bytes(text[:rng.randrange(len(text))])
            return f'metadata.yaml cut to {meta.stat().st_size} of {len(text)} bytes'
        meta.write_bytes(_flip(text, rng, 8))
        return 'metadata.yaml: 8 bits flipped'
    data = data_file.read_bytes()
    if kind == 'truncate':
        size = rng.randrange(len(data))
        data_file.write_bytes(data[:size])
        return f'{data_file.name} cut to {size} of {len(data)} bytes'
    data = bytearray(data)
    flips = rng.choice((1, 4, 16, 64, 256))
    edge = min(16384, len(data) // 2)
    for index in range(flips):
        if index % 2 == 0:
            at = rng.randrange(edge) if rng.random() < 0.5 else len(data) - 1 - rng.randrange(edge)
        else:
            at = rng.randrange(len(data))
        data[at] ^= 1 << rng.randrange(8)
    data_file.write_bytes(bytes(data))
    return f'{data_file.name}: {flips} bits flipped'


def check_output(out, tool, code):
    """Return the problems of a tool's output folder ``out`` (empty list: nothing half-written).

    No ``*.tmp`` left; every CSV parses with every row complete; every JSON parses; every PNG
    reads; ``map`` with status 0 or 1 wrote trees.csv, trees.geojson, bloom_map.png and
    map_state.json.
    """
    out = pathlib.Path(out)
    problems = []
    if not out.exists():
        return problems
    for path in out.rglob('*'):
        if path.is_dir():
            continue
        if path.name.endswith('.tmp'):
            problems.append(f'{path.name} left behind')
        elif path.suffix == '.csv':
            with open(path, newline='') as stream:
                rows = list(csv.reader(stream))
            if not rows or any(len(row) != len(rows[0]) for row in rows):
                problems.append(f'{path.name}: incomplete rows')
        elif path.suffix in ('.json', '.geojson'):
            try:
                json.loads(path.read_text())
            except ValueError as error:
                problems.append(f'{path.name}: {error}')
        elif path.suffix == '.png':
            import cv2
            if cv2.imread(str(path)) is None:
                problems.append(f'{path.name}: does not read')
    if tool == 'map' and code in (0, 1):
        for name in ('trees.csv', 'trees.geojson', 'bloom_map.png', 'map_state.json'):
            if not (out / name).is_file():
                problems.append(f'{name} missing')
    return problems


class BagFuzz:
    """The bag target: damaged copies of a simulated row through ``segment`` and ``map``."""

    def __init__(self, args, report, work, deadline):
        self.args, self.report, self.work, self.deadline = args, report, work, deadline
        self.rng = random.Random(args.seed + 2)
        self.tools = [t.strip() for t in args.bag_tools.split(',') if t.strip()]
        self.codes = collections.Counter()
        self.tracebacks = 0
        self.problems = []

    def run(self):
        work = self.work / 'bags'
        work.mkdir()
        print('\nbags: simulating a small row drive (2 trees, 320x240 JPEG) ...', flush=True)
        row = work / 'row'
        code, _, err, seconds = _tool('simulate-row', '-o', row, '--trees', 2, '--width',
                                      320, '--rate', 1, '--no-progress', '--seed',
                                      self.args.seed)
        if not self.report.check('bags: the simulated bag was written', code == 0,
                                 err[-300:] if code else ''):
            return
        sources = {'mcap': row / 'bag'}
        try:
            rewrite_bag(row / 'bag', work / 'row_db3', 'sqlite3')
            sources['db3'] = work / 'row_db3'
        except Exception as error:  # noqa: B902 - say so, the MCAP runs still go
            self.report.check('bags: sqlite3 copy of the bag', False, repr(error))
        trees = row / 'trees.csv'
        started = time.monotonic()
        cases = [('mcap without /tf and /tf_static', None, 'no_tf'),
                 ('trees file that does not parse', None, 'bad_trees')]
        formats = sorted(sources)
        corruptions = ('messages', 'bitflip', 'truncate', 'messages', 'metadata', 'bitflip')
        for index in range(self.args.bag_runs):
            fmt = formats[index % len(formats)]
            corruption = corruptions[(index // len(formats)) % len(corruptions)]
            cases.append((fmt, sources[fmt], corruption))
        runs = 0
        for index, (label, source, kind) in enumerate(cases):
            if time.monotonic() > self.deadline:
                print('  time is up: no more bag runs')
                break
            bag, trees_file = work / f'case{index}', trees
            if kind == 'no_tf':
                rewrite_bag(sources['mcap'], bag,
                            keep=lambda topic: topic not in ('/tf', '/tf_static'))
                what = 'no /tf, /tf_static'
            elif kind == 'bad_trees':
                bag, trees_file = sources['mcap'], work / 'bad_trees.csv'
                trees_file.write_bytes(b'tree_id,row_id,x\n1,1,zero\n\xff\xfe,2\n')
                what = 'trees file: a missing column, text for a number, bad UTF-8'
            else:
                what = corrupt_bag(source, bag, kind, self.rng)
            print(f'  case {index}: {label} ({what})', flush=True)
            tools = [('segment', ('segment', bag, '--topic', IMAGE_TOPIC)),
                     ('map', ('map', bag, '--trees', trees_file))]
            for tool, arguments in tools:
                if tool not in self.tools or (kind == 'bad_trees' and tool == 'segment'):
                    continue
                out = work / f'out{index}_{tool}'
                # No refinement: the damage is in reading and decoding, and the CPU time
                # goes to more runs.
                code, stdout, err, seconds = _tool(*arguments, '-o', out, '--no-progress',
                                                   '--refinement', 'none')
                runs += 1
                self._check_run(tool, code, stdout, err, out, seconds)
        self._print(runs, time.monotonic() - started)

    def _check_run(self, tool, code, stdout, err, out, seconds):
        self.codes[f'{tool} {code}'] += 1
        tracebacks = (stdout + err).count('Traceback (most recent call last)')
        self.tracebacks += tracebacks
        # What the user reads: the tool's own line on stderr (libjpeg and tf2 write there
        # too), else its summary.
        lines = [line.strip() for line in err.splitlines() if 'flower-seg' in line]
        lines += [line.strip() for line in stdout.splitlines() if line.strip()][-1:]
        lines += [line.strip() for line in err.splitlines() if line.strip()][-1:]
        message = lines[0][:200] if lines else ''
        problems = []
        if code not in (0, 1, 2):
            problems.append(f'exit status {code}')
        if tracebacks:
            problems.append(f'{tracebacks} traceback(s): {message}')
        if code != 0 and not err.strip():
            problems.append('no message saying why')
        problems += check_output(out, tool, code)
        print(f'    {tool}: exit {code} in {seconds:.0f} s: {message}', flush=True)
        for problem in problems:
            print(f'      problem: {problem}')
        self.problems += [f'{tool}: {p}' for p in problems]
        if tracebacks:
            (out.parent / f'{out.name}.stderr.txt').write_text(stdout + err)

    def _print(self, runs, seconds):
        report = self.report
        print(f'  {runs} tool runs in {seconds:.0f} s; by exit status: '
              f'{_counts_text(self.codes)}; tracebacks {self.tracebacks}')
        report.check('bags: every run ended with exit status 0, 1 or 2',
                     all(k.split()[1] in ('0', '1', '2') for k in self.codes))
        report.check('bags: tracebacks 0', self.tracebacks == 0, str(self.tracebacks))
        report.check('bags: clear messages, nothing half-written', not self.problems,
                     '; '.join(self.problems[:5]))


# ---------------------------------------------------------------------- main

def run(args):
    """Run the fuzz over ``--targets``; print the figures; return 0 when every check passed."""
    targets = [t.strip() for t in args.targets.split(',') if t.strip()]
    unknown = sorted(set(targets) - {'segmenter', 'mapper', 'bags'})
    if unknown or not targets:
        print(f'flower-seg fuzz: --targets: unknown {", ".join(unknown) or "(none)"} (choose '
              'from segmenter, mapper, bags)', file=sys.stderr)
        return 2
    if args.count < 20 or args.minutes <= 0 or args.bag_runs < 0:
        print('flower-seg fuzz: --count must be >= 20, --minutes > 0, --bag-runs >= 0',
              file=sys.stderr)
        return 2
    tools = {t.strip() for t in args.bag_tools.split(',') if t.strip()}
    if not tools or tools - {'segment', 'map'}:
        print(f'flower-seg fuzz: --bag-tools: {args.bag_tools!r} (choose from segment, map)',
              file=sys.stderr)
        return 2
    report = Report()
    started = time.monotonic()
    end = started + 60.0 * args.minutes
    nodes = [t for t in targets if t in ('segmenter', 'mapper')]
    # Time shares: the segmenter is slowest per message (good frames run the network).
    shares = {'segmenter': 0.45, 'mapper': 0.3, 'bags': 0.25}
    work = pathlib.Path(args.work or tempfile.mkdtemp(prefix='flower-seg-fuzz-'))
    work.mkdir(parents=True, exist_ok=True)
    print(f'flower-seg fuzz: seed {args.seed}, {args.count} messages into '
          f'{" and ".join(nodes) or "no node"}, {args.bag_runs} corrupted bags, at most '
          f'{args.minutes:g} min, ROS domain {args.domain_id}; work in {work}', flush=True)
    client = None
    try:
        if nodes:
            client = Client(args.domain_id)
        budget = {name: args.count // len(nodes) for name in nodes}
        if nodes:
            budget[nodes[-1]] += args.count - sum(budget.values())
        share_left = sum(shares[t] for t in targets)
        for target in targets:
            now = time.monotonic()
            deadline = now + (end - now) * shares[target] / share_left
            share_left -= shares[target]
            if target == 'segmenter':
                SegmenterFuzz(args, client, report, work, budget[target], deadline).run()
            elif target == 'mapper':
                MapperFuzz(args, client, report, work, budget[target], deadline).run()
            else:
                BagFuzz(args, report, work, end).run()
    finally:
        if client is not None:
            client.close()
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    elapsed = time.monotonic() - started
    if report.failed:
        print(f'\nfuzz: {len(report.failed)} check(s) FAILED in {elapsed:.0f} s: '
              + '; '.join(report.failed))
        return 1
    print(f'\nfuzz: all checks passed in {elapsed:.0f} s')
    return 0


def main(argv=None):
    """Run ``fuzz`` standalone (``python -m flower_seg_ros.tools.fuzz``)."""
    parser = argparse.ArgumentParser(description=HELP)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
