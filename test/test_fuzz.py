"""``flower-seg fuzz``: its classifiers and checks, then the command run small (ROS_DOMAIN_ID 79).

The classifiers and checks are what make "every bad input counted" checkable: each is tested
on inputs whose fate is known. The run sends a few hundred messages into the two nodes and two
damaged bags (plus the bag without ``/tf`` and the bad trees file) through ``flower-seg map``
and must report every check passed.
"""

import array
import os
import pathlib
import re
import subprocess
import sys

from flower_seg_ros.tools.lib.fuzz_bags import check_output, corrupt_bag
from flower_seg_ros.tools.lib.fuzz_mapper import MapperReplica
from flower_seg_ros.tools.lib.fuzz_mapper_messages import (
    _static_transform, camera_info, CAMERA_INFO_FAULTS, detections, STATIC_CAMERA)
from flower_seg_ros.tools.lib.fuzz_segmenter import (
    _with_size, classify_frame, SEGMENTER_KINDS, segmenter_payload)
import numpy as np
import pytest
import ros_harness as rh
from time_limits import limit

DOMAIN_ID = 79


def _compressed(fmt, data):
    from sensor_msgs.msg import CompressedImage
    msg = CompressedImage(format=fmt)
    msg.data = array.array('B', data)
    return msg


@pytest.fixture(scope='module')
def encoded():
    from flower_seg_ros.image_codec import encode_compressed
    image = rh.flower_frame(120, 160)
    return encode_compressed(image, 'jpeg'), encode_compressed(image, 'png')


def test_classify_frame_as_the_segmenter_takes_it(encoded):
    (jpeg_format, jpeg), (png_format, png) = encoded
    cap = 160 * 120 * 16
    assert classify_frame(_compressed(jpeg_format, jpeg), cap) == ('ok', '')
    assert classify_frame(_compressed(png_format, png), cap) == ('ok', '')
    assert classify_frame(_compressed(jpeg_format, jpeg[:len(jpeg) // 2]), cap) == (
        'receipt', 'corrupt_compressed')
    assert classify_frame(_compressed('bmp', png), cap) == ('receipt', 'unknown_format')
    assert classify_frame(_compressed('png', b''), cap) == ('receipt',
                                                            'corrupt_compressed')
    huge = _with_size('png', png, 100_000, 100_000)
    assert classify_frame(_compressed(png_format, huge), cap) == ('receipt', 'too_large')
    empty = _with_size('jpeg', jpeg, 0, 120)
    assert classify_frame(_compressed(jpeg_format, empty), cap) == ('receipt',
                                                                    'zero_size')
    # A flipped bit in the PNG's image data: the header passes, libpng's CRC check does not.
    middle = bytearray(png)
    middle[len(png) // 2] ^= 0x10
    assert classify_frame(_compressed(png_format, bytes(middle)), cap) == (
        'decode', 'corrupt_compressed')


def test_every_segmenter_payload_kind_is_made():
    import random
    rng = random.Random(0)
    from flower_seg_ros.image_codec import encode_compressed
    images = [rh.flower_frame(120, 160)]
    encoded = [(encode_compressed(images[0], 'jpeg'), encode_compressed(images[0], 'png'))]
    for kind in SEGMENTER_KINDS:
        fmt, data = segmenter_payload(kind, rng, images, encoded)
        assert isinstance(fmt, str) and isinstance(data, bytes), kind
    with pytest.raises(ValueError, match='kind'):
        segmenter_payload('nonsense', rng, images, encoded)


def test_mapper_replica_predicts_each_skip_reason():
    from flower_seg_ros.core.bloom_map.trees import trees_along_row
    replica = MapperReplica(trees_along_row((0.0, 1.5), 0.0, 1.5, 3))
    stamp = (1_700_000_100, 0)
    good = detections(stamp, STATIC_CAMERA, [(320.0, 240.0, 10.0, 10.0)])
    assert replica.outcome(good)[0] == 'skipped_no_camera_info'
    replica.add_info(camera_info(stamp))
    assert replica.outcome(good)[0] == 'skipped_no_transform'
    replica.add_transform(_static_transform(STATIC_CAMERA, 0.75, (0, 0)), True)
    assert replica.outcome(good) == ('frames_mapped', '')
    assert replica.detections == 1 and len(replica.mapper.landmarks) == 1
    for fault in CAMERA_INFO_FAULTS:
        if fault == 'huge_d':            # finite: accepted, its rays land nowhere
            continue
        bad_stamp = (1_700_000_200, CAMERA_INFO_FAULTS.index(fault))
        replica.add_info(camera_info(bad_stamp, fault))
        frame = detections(bad_stamp, STATIC_CAMERA, [(320.0, 240.0, 10.0, 10.0)])
        assert replica.outcome(frame)[0] == 'skipped_bad_camera_info', fault
    # A stamp before 1970: rclpy's Time refuses it, the node skips and counts the frame.
    replica.add_info(camera_info((-5, 0)))
    negative = detections((-5, 0), STATIC_CAMERA, [(320.0, 240.0, 10.0, 10.0)])
    assert replica.outcome(negative)[0] == 'skipped_bad_stamp'


def test_check_output_finds_what_is_half_written(tmp_path):
    out = tmp_path / 'out'
    out.mkdir()
    assert check_output(out, 'segment', 1) == []
    (out / 'counts.csv').write_text('a,b,c\n1,2,3\n')
    assert check_output(out, 'segment', 0) == []
    (out / 'counts.csv').write_text('a,b,c\n1,2\n')
    assert check_output(out, 'segment', 0) == ['counts.csv: incomplete rows']
    (out / 'counts.csv').unlink()
    (out / 'counts.csv.tmp').write_text('')
    assert check_output(out, 'segment', 0) == ['counts.csv.tmp left behind']
    (out / 'counts.csv.tmp').unlink()
    (out / 'map_state.json').write_text('{"version": 1, "map"')
    problems = check_output(out, 'map', 0)
    assert any(p.startswith('map_state.json: ') for p in problems)
    assert 'trees.csv missing' in problems and 'bloom_map.png missing' in problems
    assert check_output(tmp_path / 'nowhere', 'map', 2) == []


def test_corrupt_bag_damages_what_it_says(tmp_path):
    import random
    source = tmp_path / 'bag'
    source.mkdir()
    (source / 'metadata.yaml').write_text('rosbag2_bagfile_information:\n  version: 5\n')
    (source / 'bag.mcap').write_bytes(bytes(range(256)) * 400)
    rng = random.Random(0)
    line = corrupt_bag(source, tmp_path / 'cut', 'truncate', rng)
    size = (tmp_path / 'cut' / 'bag.mcap').stat().st_size
    assert size < 102_400 and f'cut to {size} of 102400 bytes' in line
    line = corrupt_bag(source, tmp_path / 'flipped', 'bitflip', rng)
    flips = int(re.search(r'(\d+) bits flipped', line).group(1))
    before = np.frombuffer((source / 'bag.mcap').read_bytes(), np.uint8)
    after = np.frombuffer((tmp_path / 'flipped' / 'bag.mcap').read_bytes(), np.uint8)
    changed = int(np.unpackbits(before ^ after).sum())
    assert 0 < changed <= flips and changed % 2 == flips % 2   # a bit flipped twice is back


@pytest.mark.timing
def test_fuzz_small_run_passes_every_check(tmp_path):
    command = [sys.executable, '-m', 'flower_seg_ros.cli', 'fuzz', '--count', '300',
               '--bag-runs', '2', '--bag-tools', 'map', '--minutes', '4', '--seed', '1',
               '--domain-id', str(DOMAIN_ID), '--work', str(tmp_path / 'work')]
    env = rh.ros_env(DOMAIN_ID)
    done = subprocess.run(command, env=env, cwd=str(rh.ROOT), stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, errors='replace',
                          timeout=limit(400))
    out = done.stdout
    assert done.returncode == 0, out[-6000:]
    assert re.search(r'fuzz: all checks passed in \d+ s', out), out[-3000:]
    assert 'FAILED' not in out
    # Both nodes: everything sent arrived and is accounted for, the last good frame came back.
    assert len(re.findall(r'lost in transport 0; unaccounted 0', out)) == 2, out
    assert re.search(r'\[ok\] segmenter: next good frame processed: mask 160x120', out)
    assert '[ok] mapper: next good frame mapped' in out
    sent = re.search(r'sent (\d+) messages in [\d.]+ s: ', out)
    assert sent and int(sent.group(1)) == 150
    # The bags: the two damaged ones, the one without /tf and the bad trees file, all mapped
    # or refused without a traceback.
    runs = re.search(r'(\d+) tool runs in \d+ s; by exit status: (.*); tracebacks 0', out)
    assert runs and int(runs.group(1)) == 4, out[-3000:]
    assert 'map 2' in runs.group(2)          # the trees file that does not parse
    assert not list(pathlib.Path(tmp_path / 'work').rglob('*.stderr.txt'))
    assert os.path.isfile(tmp_path / 'work' / 'segmenter.log')
