"""rosbag2 recordings in and out, without ROS: the ``rosbags`` library (sqlite3 and MCAP).

:func:`open_image_topic` checks that a bag can be opened and holds the camera topic with an
image type; :func:`read_frames` yields the topic's frames in recording order, each decoded to
RGB or carrying the reason it cannot be; :func:`probe_frames` decodes a few chosen ones
(what ``--scale auto`` looks at); :class:`ResultBagWriter` writes ``mask`` (mono8),
``flowers`` (geometry_msgs/PoseArray) and ``detections`` (vision_msgs/Detection2DArray, where
vision_msgs is installed) with the input headers and recording times, so a player shows them
beside the camera and a mapping node can take them. Every error names the bag and the topic.

A bag is a rosbag2 folder (``metadata.yaml`` beside its ``.db3`` or ``.mcap`` files) or a
single ``.db3`` / ``.mcap`` file.
"""

from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from flower_seg_ros import image_codec
import numpy as np

IMAGE_TYPE = 'sensor_msgs/msg/Image'
COMPRESSED_TYPE = 'sensor_msgs/msg/CompressedImage'
IMAGE_TYPES = (IMAGE_TYPE, COMPRESSED_TYPE)
#: Storage formats of :class:`ResultBagWriter` (rosbag2 storage plugin names).
STORAGE_FORMATS = ('mcap', 'sqlite3')
BAG_FILE_SUFFIXES = ('.db3', '.mcap')


class BagInputError(ValueError):
    """A bag that cannot be read, or a topic it lacks or holds with another type."""


@dataclass
class Frame:
    """One camera message of a bag.

    ``image`` is the RGB uint8 frame, or None with ``error`` saying why the message was
    skipped (undecodable data, unsupported encoding).
    """

    log_time: int          # ns, the time the recorder received the message (bag order)
    stamp: tuple           # (sec, nanosec) of the message header
    frame_id: str
    image: np.ndarray = None
    error: str = ''


def is_bag(path):
    """Return True when ``path`` is a rosbag2 folder or a single ``.db3`` / ``.mcap`` file."""
    path = Path(path)
    if path.is_dir():
        return (path / 'metadata.yaml').is_file()
    return path.is_file() and path.suffix.lower() in BAG_FILE_SUFFIXES


def bag_name(path):
    """Return the name a bag goes by in outputs: its folder name or its file stem."""
    path = Path(path)
    return path.name if path.is_dir() else path.stem


def format_stamp(stamp):
    """Return a header stamp ``(sec, nanosec)`` as ``'sec.nanosec'`` (nanosec 9 digits)."""
    return f'{int(stamp[0])}.{int(stamp[1]):09d}'


def typestore():
    """Return the rosbags type store of ROS 2 Jazzy (message definitions built in)."""
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


def _open_reader(bag):
    from rosbags.highlevel import AnyReader
    try:   # the constructor checks the path and the storage format already
        reader = AnyReader([Path(bag)], default_typestore=typestore())
        reader.open()
    except FileNotFoundError as error:
        raise BagInputError(f'bag {bag}: cannot be opened ({error})') from None
    except Exception as error:  # noqa: B902 - rosbags, sqlite and mcap raise many types
        # One line: rosbags quotes a whole message definition it cannot parse.
        detail = ' '.join(str(error).split())
        if len(detail) > 200:
            detail = detail[:200] + ' ...'
        raise BagInputError(f'bag {bag}: cannot be opened, not a readable rosbag2 bag '
                            f'({type(error).__name__}: {detail})') from None
    return reader


@dataclass
class TopicInfo:
    """What a bag holds on the camera topic: type, message count and time range (ns)."""

    bag: str
    topic: str
    msgtype: str
    count: int
    start: int
    end: int


def open_image_topic(bag, topic):
    """Check that ``bag`` opens and records ``topic`` as an image; return its :class:`TopicInfo`.

    Raises:
        BagInputError: naming the bag and topic when the bag cannot be opened, has no such
            topic (the message lists the image topics it has) or records it with another type.
    """
    reader = _open_reader(bag)
    try:
        connections = [c for c in reader.connections if c.topic == topic]
        if not connections:
            images = sorted({c.topic for c in reader.connections if c.msgtype in IMAGE_TYPES})
            others = ', '.join(images) if images else 'none'
            raise BagInputError(f'bag {bag}: no topic {topic} (image topics in the bag: '
                                f'{others})')
        types = sorted({c.msgtype for c in connections})
        wrong = [t for t in types if t not in IMAGE_TYPES]
        if wrong:
            raise BagInputError(f'bag {bag}: topic {topic} has type {", ".join(wrong)}, not '
                                f'{IMAGE_TYPE} or {COMPRESSED_TYPE}')
        return TopicInfo(bag=str(bag), topic=topic, msgtype=types[0],
                         count=sum(c.msgcount for c in connections),
                         start=int(reader.start_time), end=int(reader.end_time))
    finally:
        reader.close()


def decode_message(msgtype, msg):
    """Return the RGB uint8 frame of a deserialized Image or CompressedImage message.

    Raises:
        image_codec.ImageFormatError: the message's fields or data cannot make a frame.
    """
    if msgtype == COMPRESSED_TYPE:
        return image_codec.decode_compressed_rgb(msg.format, msg.data)
    return image_codec.decode_rgb(msg.encoding, msg.height, msg.width, msg.step, msg.data,
                                  is_bigendian=bool(msg.is_bigendian))


def read_frames(bag, topic, start=None, stop=None, skip=None):
    """Yield the :class:`Frame` of every ``topic`` message with ``start <= log time < stop``.

    ``skip(log_time, stamp)`` true means the frame is already done: it is not decoded and not
    yielded. A message that does not deserialize or decode is yielded with ``error`` set.

    Raises:
        BagInputError: the bag or topic is unusable (see :func:`open_image_topic`), or
            reading stops part-way (a truncated or corrupt file); the message names the bag,
            the topic and the last good log time. Frames yielded before it stay valid.
    """
    open_image_topic(bag, topic)             # a clear error for a bad bag or topic
    reader = _open_reader(bag)
    last = None
    try:
        connections = [c for c in reader.connections if c.topic == topic]
        messages = reader.messages(connections=connections, start=start, stop=stop)
        while True:
            try:
                connection, log_time, raw = next(messages)
            except StopIteration:
                return
            except Exception as error:  # noqa: B902 - truncated sqlite/mcap data
                where = f'after log time {last} ns' if last is not None else 'at the start'
                raise BagInputError(f'bag {bag}, topic {topic}: reading stopped {where} '
                                    f'({type(error).__name__}: {error}); the bag is truncated '
                                    'or corrupt') from None
            last = log_time
            frame = _frame(reader, connection.msgtype, log_time, raw, skip)
            if frame is not None:
                yield frame
    finally:
        reader.close()


def probe_frames(infos, indices):
    """Yield the RGB frames at positions ``indices`` of the camera topics of ``infos``.

    ``infos`` are :class:`TopicInfo` of one or more bags, their frames counted one after the
    other in that order (as a run reads them); only the wanted frames are decoded. A frame
    that does not decode is left out, so fewer frames may come. Raises
    :class:`BagInputError` as :func:`read_frames` does, after the frames read before it.
    """
    wanted = sorted({int(i) for i in indices})
    first = 0
    for info in infos:
        local = {i - first for i in wanted if first <= i < first + info.count}
        first += info.count
        if not local:
            continue
        read = [0]                  # frames read so far; the ones not wanted are not decoded

        def skip(*_, read=read, local=local):
            read[0] += 1
            return read[0] - 1 not in local

        frames = read_frames(info.bag, info.topic, skip=skip)
        for frame in frames:
            if frame.image is not None:
                yield frame.image
            if read[0] > max(local):
                frames.close()      # the last wanted frame is read: the rest is not
                break


def _frame(reader, msgtype, log_time, raw, skip):
    try:
        msg = reader.deserialize(raw, msgtype)
    except Exception as error:  # noqa: B902 - malformed CDR raises many types
        return Frame(log_time=log_time, stamp=(0, 0), frame_id='',
                     error=f'message does not deserialize as {msgtype} '
                           f'({type(error).__name__}: {error})')
    stamp = (int(msg.header.stamp.sec), int(msg.header.stamp.nanosec))
    frame = Frame(log_time=log_time, stamp=stamp, frame_id=str(msg.header.frame_id))
    if skip is not None and skip(log_time, stamp):
        return None
    try:
        frame.image = decode_message(msgtype, msg)
    except image_codec.ImageFormatError as error:
        frame.error = f'{error.reason}: {error}'
    return frame


def output_namespace(topic):
    """Return the namespace the outputs of camera ``topic`` go to, as the node's would.

    ``/cam/image_raw`` -> ``/cam``; ``/cam/image/compressed`` -> ``/cam`` (image_transport's
    sub-topic is dropped); ``/image`` -> ``''``.
    """
    parts = PurePosixPath('/' + topic.strip('/')).parts[1:]
    if parts and parts[-1] == 'compressed' and len(parts) >= 2:
        parts = parts[:-1]
    return ''.join('/' + part for part in parts[:-1])


#: The vision_msgs messages of a ``Detection2DArray``, dependencies first.
VISION_MSGS = ('Point2D', 'Pose2D', 'BoundingBox2D', 'ObjectHypothesis',
               'ObjectHypothesisWithPose', 'Detection2D', 'Detection2DArray')
DETECTIONS_TYPE = 'vision_msgs/msg/Detection2DArray'


def vision_msgs_types():
    """Return the rosbags types of vision_msgs' detections, or None where it is not installed.

    rosbags' stores lack vision_msgs; its definitions are read from the installed package's
    ``share/vision_msgs/msg/*.msg`` (found through the ament index), so the result bag's
    detections are those of the vision_msgs the nodes use.
    """
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('vision_msgs')) / 'msg'
    except (ImportError, LookupError, ValueError):
        return None
    from rosbags.typesys import get_types_from_msg
    types = {}
    for name in VISION_MSGS:
        try:
            text = (share / f'{name}.msg').read_text(encoding='utf-8')
        except OSError:
            return None
        types.update(get_types_from_msg(text, f'vision_msgs/msg/{name}'))
    return types


class ResultBagWriter:
    """Write a segmenter's outputs of each frame to a new rosbag2 bag.

    ``<ns>/mask`` (mono8), ``<ns>/flowers`` (PoseArray: flower centroids in pixel coordinates,
    x = column, y = row, as the node publishes them) and, where vision_msgs is installed
    (:func:`vision_msgs_types`; :attr:`detections_topic` None without), ``<ns>/detections``
    (``vision_msgs/Detection2DArray`` as the node's: a pixel bbox, class ``flower`` and the
    mean flower probability per counted flower), so a mapping node can run on the result bag.
    Each message gets the input frame's header and is stored at the input's recording time,
    so the result bag replays in step with the camera bag. Use as a context manager; the bag
    is closed (and readable) whatever ends the run.
    """

    def __init__(self, path, topic, storage='mcap'):
        from rosbags.rosbag2 import StoragePlugin, Writer
        if storage not in STORAGE_FORMATS:
            raise ValueError(f'storage: expected one of {STORAGE_FORMATS}, got {storage!r}')
        self.path = Path(path)
        self._store = typestore()
        vision = vision_msgs_types()
        if vision is not None:
            self._store.register(vision)
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self._writer = Writer(self.path, version=Writer.VERSION_LATEST, storage_plugin=plugin)
        namespace = output_namespace(topic)
        self.mask_topic, self.flowers_topic = namespace + '/mask', namespace + '/flowers'
        self.detections_topic = namespace + '/detections' if vision is not None else None
        self._writer.open()
        self._mask = self._writer.add_connection(self.mask_topic, IMAGE_TYPE,
                                                 typestore=self._store)
        self._flowers = self._writer.add_connection(
            self.flowers_topic, 'geometry_msgs/msg/PoseArray', typestore=self._store)
        self._detections = None
        if self.detections_topic is not None:
            self._detections = self._writer.add_connection(
                self.detections_topic, DETECTIONS_TYPE, typestore=self._store)
        self.written = 0

    def write(self, log_time, stamp, frame_id, mask, instances, scores):
        """Write one frame: its mask (H×W bool or 0/255) and counted flowers.

        ``instances``: the :class:`~flower_seg_ros.core.counting.FlowerInstance` of the count;
        ``scores``: one mean flower probability per instance.
        """
        from flower_seg_ros.core.counting import FLOWER_CLASS, pixel_box
        if len(scores) != len(instances):
            raise ValueError(f'scores: expected {len(instances)}, got {len(scores)}')
        types = self._store.types
        header = types['std_msgs/msg/Header'](
            stamp=types['builtin_interfaces/msg/Time'](sec=int(stamp[0]),
                                                       nanosec=int(stamp[1])),
            frame_id=str(frame_id))
        fields = image_codec.encode_mono8(mask)
        image = types[IMAGE_TYPE](
            header=header, height=fields['height'], width=fields['width'],
            encoding='mono8', is_bigendian=0, step=fields['step'],
            data=np.frombuffer(fields['data'], dtype=np.uint8))
        pose_type, point_type = types['geometry_msgs/msg/Pose'], types['geometry_msgs/msg/Point']
        quaternion = types['geometry_msgs/msg/Quaternion']

        def pose(x=0.0, y=0.0):
            return pose_type(position=point_type(x=float(x), y=float(y), z=0.0),
                             orientation=quaternion(x=0.0, y=0.0, z=0.0, w=1.0))

        poses = [pose(instance.centroid[1], instance.centroid[0]) for instance in instances]
        flowers = types['geometry_msgs/msg/PoseArray'](header=header, poses=poses)
        self._writer.write(self._mask, int(log_time),
                           self._store.serialize_cdr(image, IMAGE_TYPE))
        self._writer.write(self._flowers, int(log_time),
                           self._store.serialize_cdr(flowers, 'geometry_msgs/msg/PoseArray'))
        if self._detections is not None:
            detections = []
            for instance, score in zip(instances, scores):
                (x, y), (size_x, size_y) = pixel_box(instance.bbox)
                box = types['vision_msgs/msg/BoundingBox2D'](
                    center=types['vision_msgs/msg/Pose2D'](
                        position=types['vision_msgs/msg/Point2D'](x=x, y=y), theta=0.0),
                    size_x=size_x, size_y=size_y)
                # No 3-D pose: a zero one, as the node's.
                hypothesis = types['vision_msgs/msg/ObjectHypothesisWithPose'](
                    hypothesis=types['vision_msgs/msg/ObjectHypothesis'](
                        class_id=FLOWER_CLASS, score=float(score)),
                    pose=types['geometry_msgs/msg/PoseWithCovariance'](
                        pose=pose(), covariance=np.zeros(36)))
                detections.append(types['vision_msgs/msg/Detection2D'](
                    header=header, results=[hypothesis], bbox=box, id=''))
            array = types[DETECTIONS_TYPE](header=header, detections=detections)
            self._writer.write(self._detections, int(log_time),
                               self._store.serialize_cdr(array, DETECTIONS_TYPE))
        self.written += 1

    def close(self):
        self._writer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()
