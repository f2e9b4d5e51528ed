"""A camera topic of rosbag2 bags cut into chunks of frames, and one chunk segmented.

A chunk (:class:`Chunk`) holds the frames of one topic of one bag within a range of recording
times: the unit of work of a bag run, in this process (:mod:`.segment_bags`) or on a Ray actor
(:mod:`.ray_pool`); both run :func:`process_chunk`. Masks travel between processes as PNG bytes
(:func:`pack_mask`).
"""

import collections
from dataclasses import dataclass, field
import math
import time

from flower_seg_ros.tools.lib import bag_io

DEFAULT_CHUNK_FRAMES = 50


@dataclass(frozen=True)
class Chunk:
    """The frames of ``topic`` in ``bag`` with ``start <= log time < stop`` (ns)."""

    index: int
    bag: str
    topic: str
    start: int
    stop: int

    def describe(self):
        return f'bag {self.bag}, topic {self.topic}, log times [{self.start}, {self.stop}) ns'


@dataclass
class FrameOutput:
    """What the result bag needs of one segmented frame."""

    log_time: int
    stamp: tuple
    frame_id: str
    mask: object                  # H×W bool array, or PNG bytes when packed for transport
    instances: tuple              # the counted flowers (core.counting.FlowerInstance)
    scores: list                  # each one's mean flower probability, as the node's detections


@dataclass
class ChunkResult:
    """Rows and result-bag outputs of one chunk; ``error`` set when reading stopped early."""

    chunk: Chunk
    rows: list = field(default_factory=list)
    outputs: list = field(default_factory=list)
    error: str = ''
    seconds: float = 0.0          # wall time of the chunk on its worker
    worker: str = ''


def plan_chunks(infos, chunk_frames=DEFAULT_CHUNK_FRAMES):
    """Split each bag's time range into chunks of about ``chunk_frames`` frames of its topic.

    ``infos`` are :class:`.bag_io.TopicInfo`; a topic's frames are assumed spread evenly over
    the bag's time range (true of a camera at a steady rate). Chunks are numbered in order.
    """
    if chunk_frames < 1:
        raise ValueError(f'--chunk-frames: must be >= 1, got {chunk_frames}')
    chunks = []
    for info in infos:
        if info.count == 0:
            continue
        pieces = max(1, math.ceil(info.count / chunk_frames))
        span = info.end + 1 - info.start
        edges = [info.start + (span * k) // pieces for k in range(pieces)] + [info.end + 1]
        for start, stop in zip(edges[:-1], edges[1:]):
            if stop > start:
                chunks.append(Chunk(len(chunks), info.bag, info.topic, start, stop))
    return chunks


def frame_key(bag, topic, log_time, stamp):
    """Return the key a frame has in the CSV (bag, topic, log time, 'sec.nanosec')."""
    return (str(bag), str(topic), str(int(log_time)), bag_io.format_stamp(stamp))


def process_chunk(segmenter, chunk, done=(), write_masks=False, pack_masks=False,
                  on_frame=None):
    """Segment the frames of ``chunk`` not in ``done``; return its :class:`ChunkResult`.

    Args:
        segmenter: a :class:`flower_seg_ros.core.pipeline.FlowerSegmenter`.
        chunk: the :class:`Chunk`.
        done: a collection of :func:`frame_key` keys to skip (frames in the CSV already).
        write_masks: also return a :class:`FrameOutput` per segmented frame.
        pack_masks: store those masks as PNG bytes (small, for sending between processes).
        on_frame: called with (row, output or None) after each frame, as it happens.

    A frame that does not decode becomes a ``skipped`` row, a pipeline failure an ``error``
    row; a bag that stops reading part-way ends the chunk with ``error`` set and the frames
    before it kept.
    """
    import numpy as np

    from flower_seg_ros.core.counting import instance_means

    result = ChunkResult(chunk)
    started = time.perf_counter()
    done = set(done)

    def skip(log_time, stamp):
        return frame_key(chunk.bag, chunk.topic, log_time, stamp) in done

    frames = bag_io.read_frames(chunk.bag, chunk.topic, chunk.start, chunk.stop, skip=skip)
    try:
        for frame in frames:
            row = {'bag': chunk.bag, 'topic': chunk.topic, 'log_time_ns': str(frame.log_time),
                   'stamp': bag_io.format_stamp(frame.stamp), 'frame_id': frame.frame_id}
            output = None
            if frame.image is None:
                row.update(status='skipped', error=frame.error)
            else:
                try:
                    tic = time.perf_counter()
                    segmented = segmenter.segment(frame.image)
                    seconds = time.perf_counter() - tic
                    mask = np.asarray(segmented.mask, dtype=bool)
                    row.update(flower_count=str(segmented.count.count),
                               flower_pixel_fraction=f'{mask.mean():.6f}',
                               seconds=f'{seconds:.3f}', status='ok', error='')
                    if write_masks:
                        scores = instance_means(segmented.count, segmented.scores.fg)
                        output = FrameOutput(frame.log_time, frame.stamp, frame.frame_id,
                                             pack_mask(mask) if pack_masks else mask,
                                             segmented.count.instances, scores.tolist())
                except Exception as error:  # noqa: B902 - report the frame, go on
                    row.update(status='error', error=str(error) or type(error).__name__)
            result.rows.append(row)
            if output is not None:
                result.outputs.append(output)
            if on_frame is not None:
                on_frame(row, output)
    except bag_io.BagInputError as error:
        result.error = str(error)
    result.seconds = time.perf_counter() - started
    return result


def pack_mask(mask):
    """Return a bool mask as PNG bytes (a few kB instead of H×W bytes)."""
    import cv2
    import numpy as np
    ok, encoded = cv2.imencode('.png', mask.astype(np.uint8) * 255)
    if not ok:
        raise RuntimeError('mask: PNG encoding failed')
    return encoded.tobytes()


def unpack_mask(mask):
    """Return the bool mask of :func:`pack_mask` bytes (arrays pass through)."""
    if not isinstance(mask, (bytes, bytearray)):
        return mask
    import cv2
    import numpy as np
    return cv2.imdecode(np.frombuffer(mask, np.uint8), cv2.IMREAD_GRAYSCALE) > 0


def split_done(chunks, done):
    """Return chunk index -> the done keys inside that chunk (sent with its task)."""
    by_chunk = collections.defaultdict(set)
    spans = collections.defaultdict(list)
    for chunk in chunks:
        spans[(chunk.bag, chunk.topic)].append(chunk)
    for key in done:
        for chunk in spans.get((key[0], key[1]), ()):
            if chunk.start <= int(key[2]) < chunk.stop:
                by_chunk[chunk.index].add(key)
                break
    return {chunk.index: frozenset(by_chunk[chunk.index]) for chunk in chunks}
