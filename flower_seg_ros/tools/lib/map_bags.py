"""``flower-seg map``'s work: bags of a row drive -> segmenter -> bloom mapper, offline.

Per bag: the geometry first (every ``/tf`` and ``/tf_static`` message into a ``tf2_ros.Buffer``,
the camera infos by stamp), then the camera frames in recording order through the pipeline;
each frame's counted flowers become the segmenter node's ``detections`` message
(:func:`flower_seg_ros.segmenter_messages.detections_msg`), whose rays
(:func:`flower_seg_ros.bloom_map_messages.detection_rays`) go into the
:class:`~flower_seg_ros.core.bloom_map.mapper.BloomMapper` with the camera pose at the frame's
stamp, exactly as the two nodes do it live. Messages are deserialized with rclpy's own
serialization, so tf2 and image_geometry see real ROS messages.

The frames are cut into chunks by recording time (:func:`.bag_chunks.plan_chunks`), each
segmented by :func:`.map_chunks.detect_chunk` into the flowers' boxes and scores: here, chunk
after chunk (:func:`run_here`), or on Ray actors (:func:`run_on_ray`, :mod:`.ray_pool`). Either
way :class:`BagsMapper` maps every frame, bag after bag in recording order, through one
function (:meth:`BagsMapper.map_frame`), so the Ray run gives the one-process run's trees.

The mapper's state is saved to ``OUT/map_state.json`` every few frames and at the end; a rerun
loads it and skips the frames it holds (resumable).
"""

from dataclasses import dataclass, field
from pathlib import PurePosixPath

from flower_seg_ros.tools.lib.bag_io import _open_reader, BagInputError, IMAGE_TYPES

CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
TF_TYPE = 'tf2_msgs/msg/TFMessage'
DEPTH_TYPE = 'sensor_msgs/msg/Image'
DETECTIONS_TYPE = 'vision_msgs/msg/Detection2DArray'


def camera_info_topic(image_topic):
    """Return the ``camera_info`` topic beside an image topic (image_transport's naming).

    ``/cam/image_raw`` and ``/cam/image_raw/compressed`` -> ``/cam/camera_info``.
    """
    parts = PurePosixPath(image_topic).parts
    parts = [p for p in parts if p != '/']
    if parts and parts[-1] == 'compressed':
        parts = parts[:-1]
    return ''.join('/' + p for p in parts[:-1]) + '/camera_info'


def image_topic_of(bag, depth_topic=None):
    """Return the one image topic of ``bag`` but ``depth_topic``; BagInputError if not one."""
    reader = _open_reader(bag)
    try:
        topics = sorted({c.topic for c in reader.connections
                         if c.msgtype in IMAGE_TYPES and c.topic != depth_topic})
    finally:
        reader.close()
    if len(topics) != 1:
        raise BagInputError(f'bag {bag}: {len(topics)} image topics '
                            f'({", ".join(topics) or "none"}); name one with --topic')
    return topics[0]


@dataclass
class BagGeometry:
    """The transforms and camera infos of one bag."""

    buffer: object                              # tf2_ros.Buffer
    infos: dict = field(default_factory=dict)   # (sec, nanosec) -> CameraInfo
    transforms: int = 0
    depths: object = None                       # DepthImages of the bag, or None
    #: /tf, /tf_static and camera info messages left out: they do not deserialize, or tf2
    #: refuses the transform.
    bad_messages: int = 0


def check_depth_topic(bag, topic):
    """Raise :class:`BagInputError` unless ``bag`` records ``topic`` as a ``sensor_msgs/Image``."""
    _check_topic(bag, topic, DEPTH_TYPE, 'depth')


def check_detections_topic(bag, topic):
    """Return the messages ``bag`` records on detections ``topic`` (``Detection2DArray``).

    Raises:
        BagInputError: the bag has no such topic, or it holds another type.
    """
    return _check_topic(bag, topic, DETECTIONS_TYPE, 'detections')


def _check_topic(bag, topic, msgtype, what):
    reader = _open_reader(bag)
    try:
        found = [c for c in reader.connections if c.topic == topic]
    finally:
        reader.close()
    types = {c.msgtype for c in found}
    if types != {msgtype}:
        listed = ', '.join(sorted(types)) or 'no such topic'
        raise BagInputError(f'bag {bag}: {what} topic {topic}: {listed} (expected {msgtype})')
    return sum(c.msgcount for c in found)


class DepthImages:
    """The depth images of a bag's ``topic``, read one at a time by stamp.

    Opening indexes the messages' stamps and recording times (one pass over the topic);
    :meth:`at` reads the one image of a stamp again, so a row's depth images are never all in
    memory. Raises :class:`BagInputError` if the bag has no such ``sensor_msgs/Image`` topic.
    """

    def __init__(self, bag, topic):
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import Image

        self._deserialize = lambda raw: deserialize_message(bytes(raw), Image)
        self.bag, self.topic = bag, topic
        self._reader = _open_reader(bag)
        self._connections = [c for c in self._reader.connections
                             if c.topic == topic and c.msgtype == DEPTH_TYPE]
        if not self._connections:
            self._reader.close()
            raise BagInputError(f'bag {bag}: no depth topic {topic} ({DEPTH_TYPE})')
        self._log_times = {}
        #: Depth messages that do not deserialize: left out (their frames go on the canopy).
        self.bad_messages = 0
        try:
            for _, log_time, raw in _messages(bag, self._reader, self._connections,
                                              f'depth topic {topic}'):
                try:
                    header = self._deserialize(raw).header
                except Exception:  # noqa: B902 - rclpy raises RMWError (and others)
                    self.bad_messages += 1
                    continue
                self._log_times[(header.stamp.sec, header.stamp.nanosec)] = log_time
        except BagInputError:
            self._reader.close()
            raise

    def at(self, stamp):
        """Return the depth ``Image`` with header stamp ``stamp`` (sec, nanosec), or None."""
        log_time = self._log_times.get(tuple(stamp))
        if log_time is None:
            return None
        for _, _, raw in self._reader.messages(connections=self._connections, start=log_time,
                                               stop=log_time + 1):
            msg = self._deserialize(raw)
            if (msg.header.stamp.sec, msg.header.stamp.nanosec) == tuple(stamp):
                return msg
        return None

    def close(self):
        self._reader.close()


def read_geometry(bag, info_topic):
    """Read ``/tf``, ``/tf_static`` and ``info_topic`` of ``bag`` into a :class:`BagGeometry`.

    A message that does not deserialize (a damaged recording), a transform tf2 refuses, and a
    ``/tf`` transform whose stamp lies farther from the median stamp of its frame pair than the
    bag is long (a damaged stamp: inserted, one far-future stamp would make tf2 drop every later
    transform as too old, ``TF_OLD_DATA``) are left out and counted in ``bad_messages``; the
    frames they would have placed are then skipped as without a transform or camera info, and
    counted.

    Raises:
        BagInputError: reading stops part-way (a truncated or corrupt file), naming the bag.
    """
    from rclpy.duration import Duration
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CameraInfo
    from tf2_msgs.msg import TFMessage
    import tf2_ros

    reader = _open_reader(bag)
    try:
        connections = [c for c in reader.connections
                       if (c.topic in ('/tf', '/tf_static') and c.msgtype == TF_TYPE)
                       or (c.topic == info_topic and c.msgtype == CAMERA_INFO_TYPE)]
        span = max(1.0, (reader.end_time - reader.start_time) / 1e9 + 10.0)
        geometry = BagGeometry(tf2_ros.Buffer(cache_time=Duration(seconds=span)))
        dynamic = []    # the /tf transforms, inserted once their stamps are checked
        for connection, _, raw in _messages(bag, reader, connections, 'the transforms and '
                                            'camera infos'):
            msg_type = CameraInfo if connection.msgtype == CAMERA_INFO_TYPE else TFMessage
            try:
                message = deserialize_message(bytes(raw), msg_type)
            except Exception:  # noqa: B902 - rclpy raises RMWError (and others) for bad CDR
                geometry.bad_messages += 1
                continue
            if msg_type is CameraInfo:
                stamp = message.header.stamp
                geometry.infos[(stamp.sec, stamp.nanosec)] = message
                continue
            if connection.topic != '/tf_static':
                dynamic.extend(message.transforms)
                continue
            for transform in message.transforms:
                _set_transform(geometry, transform, static=True)
    finally:
        reader.close()
    plausible, outliers = _plausible_stamps(dynamic, span)
    geometry.bad_messages += outliers
    for transform in plausible:
        _set_transform(geometry, transform, static=False)
    return geometry


def _set_transform(geometry, transform, static):
    try:
        if static:
            geometry.buffer.set_transform_static(transform, 'bag')
        else:
            geometry.buffer.set_transform(transform, 'bag')
    except Exception:  # noqa: B902 - tf2 refuses e.g. an empty frame id
        geometry.bad_messages += 1
        return
    geometry.transforms += 1


def _plausible_stamps(transforms, span):
    """Return (transforms, outliers): those within ``span`` s of their pair's median stamp.

    A pair is (parent, child) frame; its median stamp stands even when some stamps are
    damaged, and every stamp recorded in a bag ``span - 10`` s long lies within ``span`` s of
    it.
    """
    import numpy as np

    by_pair = {}
    for transform in transforms:
        stamp = transform.header.stamp
        key = (transform.header.frame_id, transform.child_frame_id)
        by_pair.setdefault(key, []).append(stamp.sec * 10**9 + stamp.nanosec)
    medians = {key: float(np.median(stamps)) for key, stamps in by_pair.items()}
    kept = []
    for transform in transforms:
        stamp = transform.header.stamp
        median = medians[(transform.header.frame_id, transform.child_frame_id)]
        if abs(stamp.sec * 10**9 + stamp.nanosec - median) <= span * 1e9:
            kept.append(transform)
    return kept, len(transforms) - len(kept)


def _messages(bag, reader, connections, what):
    """Yield (connection, log time, raw) of ``connections``; a reading error: BagInputError."""
    messages = reader.messages(connections=connections)
    while True:
        try:
            item = next(messages)
        except StopIteration:
            return
        except Exception as error:  # noqa: B902 - truncated sqlite/mcap data
            raise BagInputError(f'bag {bag}: reading {what} stopped ({type(error).__name__}: '
                                f'{error}); the bag is truncated or corrupt') from None
        yield item


def lookup_camera(geometry, map_frame, frame_id, stamp):
    """Return the ``TransformStamped`` map_frame <- frame_id at ``stamp``, or the tf2 error.

    :func:`flower_seg_ros.bloom_map_messages.camera_pose` on the bag's buffer, as the node
    looks it up (no wait: the bag's transforms are all in the buffer).
    """
    from flower_seg_ros.bloom_map_messages import camera_pose
    from rclpy.time import Time
    return camera_pose(geometry.buffer, map_frame, frame_id,
                       Time(seconds=stamp[0], nanoseconds=stamp[1]))


def _camera(geometry, stamp):
    """Return ``(camera info, PinholeCameraModel)`` of the frame at ``stamp``.

    ``(None, None)`` without a camera info; ``(info, None)`` for one
    :func:`~flower_seg_ros.bloom_map_messages.camera_model` refuses.
    """
    from flower_seg_ros.bloom_map_messages import camera_info_at, camera_model
    info = camera_info_at(geometry.infos, stamp)
    if info is None:
        return None, None
    try:
        return info, camera_model(info)
    except ValueError:
        return info, None


class BagsMapper:
    """The driver's side: geometry per bag, and each segmented frame into the mapper.

    ``save()`` is called every ``save_every`` mapped frames. ``stats`` counts the frames
    ``mapped`` and those skipped as ``bad`` (undecodable), ``no_info``, ``bad_info`` (a camera
    info :func:`~flower_seg_ros.bloom_map_messages.camera_model` refuses) and ``no_tf``, and
    the geometry and depth messages left out as ``bad_messages`` (they do not deserialize).
    """

    def __init__(self, mapper, map_frame, save, save_every, depth_topic=None):
        self.mapper = mapper
        self.map_frame_id = map_frame
        self.save = save
        self.save_every = save_every
        self.depth_topic = depth_topic
        self.stats = {'mapped': 0, 'bad': 0, 'no_info': 0, 'bad_info': 0, 'no_tf': 0,
                      'with_depth': 0, 'depth_errors': 0, 'bad_messages': 0}
        self._bag = None
        self._geometry = None

    def geometry(self, bag, topic):
        """Return the :class:`BagGeometry` of ``bag`` (read once while its frames come)."""
        if self._bag != (bag, topic):
            if self._geometry is not None and self._geometry.depths is not None:
                self._geometry.depths.close()
            self._geometry = read_geometry(bag, camera_info_topic(topic))
            self.stats['bad_messages'] += self._geometry.bad_messages
            if self.depth_topic:
                self._geometry.depths = DepthImages(bag, self.depth_topic)
                self.stats['bad_messages'] += self._geometry.depths.bad_messages
            self._bag = (bag, topic)
        return self._geometry

    def placed(self, geometry, frame):
        """Return whether ``frame`` (stamp, frame_id) has a usable camera info and a pose."""
        return (_camera(geometry, frame.stamp)[1] is not None
                and lookup_camera(geometry, self.map_frame_id, frame.frame_id,
                                  frame.stamp)[0] is not None)

    def map_frame(self, geometry, frame):
        """Map one :class:`.map_chunks.FrameDetections`, as the two nodes do it live.

        Skips a frame the mapper holds already; counts one it cannot place.
        """
        from flower_seg_ros import segmenter_messages
        from flower_seg_ros.tools.lib.map_chunks import Box
        from std_msgs.msg import Header

        if frame.key in self.mapper.landmarks:
            return
        if frame.skipped:
            self.stats['bad'] += 1
            return

        def message():
            if frame.boxes is None:
                raise RuntimeError(f'frame {frame.key}: placed but not segmented')
            header = Header(frame_id=frame.frame_id)
            header.stamp.sec, header.stamp.nanosec = frame.stamp
            return segmenter_messages.detections_msg(
                header, [Box(box) for box in frame.boxes], frame.scores)

        self.map_detections(geometry, frame.stamp, frame.frame_id, message)

    def map_detections(self, geometry, stamp, frame_id, message):
        """Map the ``Detection2DArray`` that ``message()`` gives, for a frame it can place.

        The camera info and pose at ``stamp`` are looked up first; a frame without them is
        counted and ``message`` is not called.
        """
        from flower_seg_ros import bloom_map_messages as messages

        info, model = _camera(geometry, stamp)
        if info is None:
            self.stats['no_info'] += 1
            return
        if model is None:
            self.stats['bad_info'] += 1
            return
        stamped, _ = lookup_camera(geometry, self.map_frame_id, frame_id, stamp)
        if stamped is None:
            self.stats['no_tf'] += 1
            return
        detections = message()
        depth = geometry.depths.at(stamp) if geometry.depths is not None else None
        frame = messages.mapper_frame(detections, model, info, stamped, depth)
        frame.add_to(self.mapper)
        self.stats['depth_errors'] += int(bool(frame.depth_error))
        self.stats['with_depth'] += int(frame.depths is not None)
        self.stats['mapped'] += 1
        if self.stats['mapped'] % self.save_every == 0:
            self.save()

    def map_result(self, result):
        """Map the frames of a :class:`.map_chunks.MapChunkResult`, in their order."""
        if not result.frames:
            return
        geometry = self.geometry(result.chunk.bag, result.chunk.topic)
        for frame in result.frames:
            self.map_frame(geometry, frame)


def run_here(segmenter, chunks, bags_mapper, bar=None):
    """Segment and map ``chunks`` in order in this process; return the failed (chunk, reason).

    A frame that cannot be placed (no camera info or transform) is not segmented.
    """
    from flower_seg_ros.tools.lib.map_chunks import detect_chunk

    failed = []
    for chunk in chunks:
        geometry = bags_mapper.geometry(chunk.bag, chunk.topic)

        def on_frame(frame, geometry=geometry):
            bags_mapper.map_frame(geometry, frame)
            if bar is not None:
                bar.update(1)

        result = detect_chunk(segmenter, chunk, done=bags_mapper.mapper.landmarks,
                              wanted=lambda frame: bags_mapper.placed(geometry, frame),
                              on_frame=on_frame)
        if bar is not None:
            bar.update(result.already)
        if result.error:
            failed.append((chunk, result.error))
    return failed


def run_detections(bags, topic, bags_mapper, bar=None):
    """Map the ``Detection2DArray`` messages recorded on ``topic`` in ``bags``, in order.

    No segmenting: the detections a segmenter made live (``ros2 bag record``) are mapped as
    the mapper node maps them, with the bag's camera infos and transforms (the camera info
    beside ``topic``: ``/cam/detections`` -> ``/cam/camera_info``). A frame recorded again
    with the same header (the segmenter republishes its last frame after a parameter change)
    replaces the earlier one, as in the node; a frame the mapper held before this run (its
    state) is left out (resumable). One that does not deserialize is counted as ``bad``.

    Raises:
        BagInputError: reading stops part-way (a truncated or corrupt file), naming the bag.
    """
    from flower_seg_ros import bloom_map_messages as messages
    from rclpy.serialization import deserialize_message
    from vision_msgs.msg import Detection2DArray

    held_before, mapped = set(), set()   # keys from the state; keys mapped by this run
    for bag in bags:
        geometry = bags_mapper.geometry(bag, topic)
        reader = _open_reader(bag)
        try:
            connections = [c for c in reader.connections if c.topic == topic]
            for _, _, raw in _messages(bag, reader, connections, topic):
                if bar is not None:
                    bar.update(1)
                try:
                    msg = deserialize_message(bytes(raw), Detection2DArray)
                except Exception:  # noqa: B902 - rclpy raises RMWError (and others)
                    bags_mapper.stats['bad'] += 1
                    continue
                key = messages.frame_key(msg.header)
                if key in held_before:
                    continue
                if key in bags_mapper.mapper.landmarks and key not in mapped:
                    held_before.add(key)
                    continue
                mapped.add(key)
                bags_mapper.map_detections(geometry, key[:2], key[2], lambda msg=msg: msg)
        finally:
            reader.close()


class InOrder:
    """Chunk results that arrive in any order, handed on in chunk order (failed: empty)."""

    def __init__(self, chunks, take):
        self._count = len(chunks)
        self._take = take
        self._waiting = {}
        self._next = 0

    def add(self, result):
        self._waiting[result.chunk.index] = result
        while self._next < self._count and self._next in self._waiting:
            self._take(self._waiting.pop(self._next))
            self._next += 1


def run_on_ray(args, config, chunks, bags_mapper, bar=None, log=print):
    """Segment ``chunks`` on Ray actors and map them here in chunk order.

    Returns the failed (chunk, reason): a chunk that failed every retry (nothing of it is
    mapped; a rerun does it) or stopped reading part-way (the frames before are mapped).

    Raises:
        ValueError: a bad weights file, or no Ray cluster at ``args.ray``.
    """
    from flower_seg_ros.tools.lib import ray_pool
    from flower_seg_ros.tools.lib.map_chunks import detect_chunk, MapChunkResult

    done = frozenset(tuple(frame['key'])
                     for frame in bags_mapper.mapper.landmarks.state()['frames'])
    refs = {}

    def task_args(chunk):
        # The done keys go to the object store once, not with every chunk.
        if 'done' not in refs:
            import ray
            refs['done'] = ray.put(done)
        return (refs['done'],)

    ordered = InOrder(chunks, bags_mapper.map_result)

    def on_result(result):
        if bar is not None:
            bar.update(len(result.frames) + result.already)
        ordered.add(result)

    return ray_pool.run_units(
        chunks, detect_chunk, args, config, on_result=on_result,
        failed_result=lambda chunk, reason: MapChunkResult(chunk, error=reason),
        task_args=task_args, log=log)
