"""Record small rosbag2 bags with ``rosbags`` itself (as a recorder would) for the bag tests."""

import argparse
import csv
from pathlib import Path

import cv2
from flower_seg_ros import image_codec
from flower_seg_ros.tools import segment
from flower_seg_ros.tools.lib import bag_io
import numpy as np

SAMPLES = Path(__file__).resolve().parents[1] / 'flower_seg_ros' / 'data' / 'samples'
#: 1 s between frames from this log time on (ns), stamps 0.25 s before the log time.
T0 = 1_700_000_000 * 10**9
TOPIC = '/cam/image_raw'
#: Small and fast: 96×54 frames at network scale 1, portraits of 32, one RGR set.
FAST = ['--scale', '1.0', '--portrait-size', '32', '--sets', '1', '--refinement', 'rgr',
        '--no-progress']


def segment_main(argv):
    """Run ``flower-seg segment`` with ``argv`` in this process; return its exit code."""
    parser = argparse.ArgumentParser(prog='flower-seg segment')
    segment.add_arguments(parser)
    return segment.run(parser.parse_args(argv))


def csv_rows(path):
    """Return the rows of the CSV file ``path`` as dicts."""
    with open(path, newline='') as stream:
        return list(csv.DictReader(stream))


def sample_frames(width=96, count=3):
    """Return the bundled synthetic sample frames as RGB arrays ``width`` pixels wide."""
    frames = []
    for path in sorted(SAMPLES.glob('appleb_sample_[0-9].jpg'))[:count]:
        image = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        height = round(image.shape[0] * width / image.shape[1])
        frames.append(cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA))
    assert frames, f'no sample images in {SAMPLES}'
    return frames


def stamp_of(index):
    """Return the header stamp (sec, nanosec) recorded for frame ``index``."""
    return divmod(T0 + index * 10**9 - 250_000_000, 10**9)


def log_time_of(index):
    return T0 + index * 10**9


def record(path, frames, topic='/cam/image_raw', storage='sqlite3', compressed=None,
           encoding='rgb8', frame_id='orchard_cam', extra=()):
    """Write ``frames`` (RGB uint8) to a new bag at ``path`` and return the path.

    ``compressed`` ('jpeg' / 'png') writes sensor_msgs/CompressedImage, else sensor_msgs/Image
    in ``encoding`` (converted from RGB). ``extra`` is a list of (index, raw CDR bytes or
    message) written on the topic in place of frame ``index``.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    store = bag_io.typestore()
    msgtype = bag_io.COMPRESSED_TYPE if compressed else bag_io.IMAGE_TYPE
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    replaced = dict(extra)
    with Writer(path, version=Writer.VERSION_LATEST, storage_plugin=plugin) as writer:
        connection = writer.add_connection(topic, msgtype, typestore=store)
        for index, image in enumerate(frames):
            if index in replaced:
                message = replaced[index]
            else:
                message = make_message(image, index, compressed, encoding, frame_id)
            data = message if isinstance(message, (bytes, bytearray)) else (
                store.serialize_cdr(message, msgtype))
            writer.write(connection, log_time_of(index), data)
    return Path(path)


def header(index, frame_id='orchard_cam'):
    types = bag_io.typestore().types
    sec, nanosec = stamp_of(index)
    return types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec), frame_id=frame_id)


def make_message(image, index, compressed=None, encoding='rgb8', frame_id='orchard_cam'):
    """Return the rosbags message of RGB ``image`` as frame ``index``."""
    types = bag_io.typestore().types
    if compressed:
        fmt, data = image_codec.encode_compressed(image, compressed)
        return types[bag_io.COMPRESSED_TYPE](header=header(index, frame_id), format=fmt,
                                             data=np.frombuffer(data, np.uint8))
    fields = image_codec.encode_array(encoding, convert_rgb(image, encoding))
    return types[bag_io.IMAGE_TYPE](
        header=header(index, frame_id), height=fields['height'], width=fields['width'],
        encoding=fields['encoding'], is_bigendian=int(fields['is_bigendian']),
        step=fields['step'], data=np.frombuffer(fields['data'], np.uint8))


def convert_rgb(image, encoding):
    """Lay out an RGB image as ``encoding`` wants it (channel order, depth, mosaic)."""
    if encoding == 'rgb8':
        return image
    if encoding == 'bgr8':
        return np.ascontiguousarray(image[:, :, ::-1])
    if encoding in ('rgba8', 'bgra8'):
        colour = image if encoding == 'rgba8' else image[:, :, ::-1]
        return np.ascontiguousarray(np.dstack([colour, np.full(image.shape[:2], 255,
                                                               np.uint8)]))
    if encoding.startswith('mono'):
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        return gray if encoding == 'mono8' else gray.astype(np.uint16) * 257
    if encoding.startswith('bayer_'):
        pattern = encoding.split('_')[1][:4]
        mosaic = np.zeros(image.shape[:2], np.uint8)
        channel = {'r': 0, 'g': 1, 'b': 2}
        for k, letter in enumerate(pattern):
            dy, dx = divmod(k, 2)
            mosaic[dy::2, dx::2] = image[dy::2, dx::2, channel[letter]]
        return mosaic if encoding.endswith('8') else mosaic.astype(np.uint16) * 257
    raise ValueError(f'encoding: {encoding!r} not laid out here')


def read_topic(bag, topic):
    """Return the deserialized messages of ``topic`` in ``bag`` as (log time, message)."""
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(bag)], default_typestore=bag_io.typestore()) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        return [(t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages(connections=connections)]
