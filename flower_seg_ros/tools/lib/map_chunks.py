"""``flower-seg map``'s unit of work: a chunk of camera frames segmented into detections.

A chunk is a :class:`.bag_chunks.Chunk` (the frames of one bag's camera topic within a range
of recording times, :func:`.bag_chunks.plan_chunks`). :func:`detect_chunk` runs the pipeline
on its frames, in this process or on a Ray actor (:mod:`.ray_pool`), and keeps per frame only
what the mapper needs (:class:`FrameDetections`: stamp, ``frame_id``, each counted flower's
bbox and score, or why the frame was skipped), never a mask. The driver maps those frames
(:class:`.map_bags.BagsMapper`) in recording order.
"""

from dataclasses import dataclass, field
import time

from flower_seg_ros.tools.lib import bag_io


@dataclass
class FrameDetections:
    """One frame of a chunk: its header and counted flowers, or why it was skipped.

    ``boxes`` is None for a frame that was not segmented: undecodable (``skipped`` says why)
    or left out by the chunk's ``wanted`` (the driver knows the frame cannot be placed).
    """

    log_time: int
    stamp: tuple                  # (sec, nanosec) of the header
    frame_id: str
    boxes: list = None            # (y0, x0, y1, x1) per counted flower, half-open
    scores: list = None           # instance_means over scores.fg, one per box
    skipped: str = ''

    @property
    def key(self):
        """The frame's key in the mapper: ``(sec, nanosec, frame_id)`` of its header."""
        return frame_key(self)


@dataclass(frozen=True)
class Box:
    """A counted flower as the detections message wants it (a FlowerInstance's ``bbox``)."""

    bbox: tuple


@dataclass
class MapChunkResult:
    """The frames of one chunk in recording order; ``error`` set when it stopped early."""

    chunk: object                 # bag_chunks.Chunk
    frames: list = field(default_factory=list)
    already: int = 0              # frames skipped as done (in the mapper state)
    error: str = ''
    seconds: float = 0.0
    worker: str = ''


def frame_key(frame):
    """Return the mapper key ``(sec, nanosec, frame_id)`` of a frame (its stamp and frame id).

    A :class:`.bag_io.Frame` or a :class:`FrameDetections`; the same key as the node's
    (:func:`flower_seg_ros.bloom_map_messages.frame_key` of the header).
    """
    return (int(frame.stamp[0]), int(frame.stamp[1]), str(frame.frame_id))


def detect_frame(segmenter, frame):
    """Segment a decoded :class:`.bag_io.Frame`; return its :class:`FrameDetections`."""
    from flower_seg_ros.core.counting import instance_means

    result = segmenter.segment(frame.image)
    instances = result.count.instances
    return FrameDetections(
        frame.log_time, tuple(frame.stamp), frame.frame_id,
        boxes=[tuple(int(v) for v in i.bbox) for i in instances],
        scores=[float(s) for s in instance_means(result.count, result.scores.fg)])


def detect_chunk(segmenter, chunk, done=(), wanted=None, on_frame=None):
    """Segment the frames of ``chunk`` whose key is not in ``done``; return the result.

    Args:
        segmenter: a :class:`flower_seg_ros.core.pipeline.FlowerSegmenter`.
        chunk: the :class:`.bag_chunks.Chunk`.
        done: mapper keys ``(sec, nanosec, frame_id)`` of frames mapped already: left out.
        wanted: ``wanted(frame)`` false means the frame is not segmented (it cannot be
            mapped); None segments every decodable frame.
        on_frame: called with each :class:`FrameDetections` as it is done.

    A pipeline failure raises (on Ray the chunk is retried); a bag that stops reading
    part-way ends the chunk with ``error`` set and the frames before it kept.
    """
    result = MapChunkResult(chunk)
    started = time.perf_counter()
    try:
        for frame in bag_io.read_frames(chunk.bag, chunk.topic, chunk.start, chunk.stop):
            if frame_key(frame) in done:
                result.already += 1
                continue
            if frame.image is None:
                detections = FrameDetections(frame.log_time, tuple(frame.stamp),
                                             frame.frame_id, skipped=frame.error)
            elif wanted is not None and not wanted(frame):
                detections = FrameDetections(frame.log_time, tuple(frame.stamp),
                                             frame.frame_id)
            else:
                detections = detect_frame(segmenter, frame)
            result.frames.append(detections)
            if on_frame is not None:
                on_frame(detections)
    except bag_io.BagInputError as error:
        result.error = str(error)
    result.seconds = time.perf_counter() - started
    return result
