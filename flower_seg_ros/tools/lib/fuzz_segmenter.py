"""``flower-seg fuzz``'s segmenter target: bad payloads into the node, its counters reconciled.

The node (``python -m flower_seg_ros.segmenter_node``) runs as a subprocess on its own ROS
domain (``--domain-id``, loopback-only Fast DDS as ``bench-node``;
:class:`.fuzz_harness.NodeProcess`) with ``input_transport:=compressed``, a reliable
subscription and ``max_input_pixels`` of
:data:`SEGMENTER_CAP_FRAMES` good frames (so a header bit-flipped to a larger size is refused
as ``too_large`` instead of stalling the CPU). Its share of the messages goes to its
``image/compressed`` (:func:`segmenter_payload`): random bytes, truncated, bit-flipped and
junk-headed JPEG/PNG, wrong ``format`` strings, empty data, declared sizes huge, zero or larger
than the data, tiny, grey, RGBA and 16-bit images, and good frames (crops of the shipped
samples, :func:`_good_images`) in between (:data:`SEGMENTER_KINDS`). Each payload is
classified here with the node's own code (:func:`classify_frame`:
:func:`~flower_seg_ros.segmenter_messages.check_frame` as its subscription callback calls it,
:func:`~flower_seg_ros.segmenter_messages.decode_frame` as its worker does), so its
``/diagnostics`` counters must reconcile with what was sent (:class:`SegmenterFuzz`): the bad
ones by reason at receipt exactly; a payload that passes the header check is processed,
dropped (replaced in the mailbox while the worker was busy) or, if it does not decode, bad at
decoding; ``received = processed + dropped + bad + pipeline errors``. Every
:data:`SEGMENTER_SYNC_EVERY` payloads one goes to the idle node, its fate then certain. A good
frame sent last must come back as the ``mask`` and ``detections`` it gave before the fuzz.
"""

import array
import collections
import contextlib
import os
import pathlib
import random
import struct
import sys
import time

from flower_seg_ros.tools.lib.fuzz_harness import (
    _counts_text, _flip, _int_values, NodeProcess, PROGRESS_EVERY)

#: The good frames' size (width, height): small, so the node on a CPU keeps up with them.
FRAME_SIZE = (160, 120)
#: The segmenter's max_input_pixels during the fuzz, in good frames.
SEGMENTER_CAP_FRAMES = 16
#: Messages the segmenter may be behind (sent, not yet received by it) before sending waits.
SEGMENTER_WINDOW = 200
#: Every this many payloads, one that passes the header check goes to the node while it idles.
SEGMENTER_SYNC_EVERY = 40
#: Segmenter payload kind -> weight.
SEGMENTER_KINDS = {
    'good_jpeg': 4, 'good_png': 2, 'random_bytes': 12, 'empty': 3, 'truncated_jpeg': 10,
    'truncated_png': 7, 'bitflip_jpeg': 18, 'bitflip_png': 10, 'junk_after_header': 5,
    'wrong_format': 8, 'huge_declared': 5, 'larger_declared': 3,
    'zero_declared': 3, 'tiny_image': 4,
    'odd_image': 4, 'big_random': 2,
}
SEGMENTER_REASONS = ('unknown_encoding', 'bad_step', 'bad_data_length', 'zero_size',
                     'too_large', 'unknown_format', 'corrupt_compressed')


# ---------------------------------------------------------------------- segmenter payloads

SAMPLES = pathlib.Path(__file__).resolve().parents[2] / 'data' / 'samples'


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
            node.stopped_cleanly(self.report, 'segmenter')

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
