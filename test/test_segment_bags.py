"""`flower-seg segment BAG --topic` on bags recorded here with rosbags.

sqlite3 and MCAP, raw and compressed, from the bundled samples: counts.csv, result bags,
resuming and bad input.
"""

import argparse

import bag_harness as bh
from flower_seg_ros.core.pipeline import FlowerSegmenter
from flower_seg_ros.tools import segment
from flower_seg_ros.tools.lib import bag_io
import numpy as np
import pytest

TOPIC, FAST = bh.TOPIC, bh.FAST
main, rows_of = bh.segment_main, bh.csv_rows


@pytest.fixture(scope='module')
def frames():
    return bh.sample_frames(96)


@pytest.fixture(scope='module')
def reference(frames, model_path):
    """Count and flower fraction of each sample frame segmented directly."""
    parser = argparse.ArgumentParser()
    segment.add_arguments(parser)
    config = segment.build_config(parser.parse_args(['x', '-o', 'y'] + FAST))
    segmenter = FlowerSegmenter.from_model_file(model_path, config=config)
    results = [segmenter.segment(image) for image in frames]
    return [(r.count.count, float(np.mean(r.mask))) for r in results]


def test_sqlite_and_mcap_raw_and_compressed_bags_give_counts_and_result_bags(
        tmp_path, frames, reference, model_path, capsys):
    bags = {
        'raw_sqlite': bh.record(tmp_path / 'raw_sqlite', frames, storage='sqlite3'),
        'bgr_mcap': bh.record(tmp_path / 'bgr_mcap', frames, storage='mcap', encoding='bgr8'),
        'png_mcap': bh.record(tmp_path / 'png_mcap', frames, storage='mcap', compressed='png'),
        'jpeg_sqlite': bh.record(tmp_path / 'jpeg_sqlite', frames, storage='sqlite3',
                                 compressed='jpeg'),
    }
    out, results = tmp_path / 'out', tmp_path / 'results'
    rc = main([str(p) for p in bags.values()] + [
        '-o', str(out), '--topic', TOPIC, '--model', str(model_path), '--write-bag',
        str(results)] + FAST)
    assert rc == 0, capsys.readouterr().err
    rows = rows_of(out / 'counts.csv')
    assert [r['bag'] for r in rows] == [str(p.resolve()) for p in bags.values()
                                        for _ in frames]        # ordered by bag, then time
    for name, path in bags.items():
        mine = [r for r in rows if r['bag'] == str(path.resolve())]
        assert [r['log_time_ns'] for r in mine] == [str(bh.log_time_of(i)) for i in range(3)]
        assert [r['stamp'] for r in mine] == [bag_io.format_stamp(bh.stamp_of(i))
                                              for i in range(3)]
        assert {r['frame_id'] for r in mine} == {'orchard_cam'}
        assert {r['topic'] for r in mine} == {TOPIC}
        assert all(r['status'] == 'ok' and float(r['seconds']) > 0 for r in mine)
        if name != 'jpeg_sqlite':       # lossless: the frames themselves
            assert [(int(r['flower_count']), float(r['flower_pixel_fraction']))
                    for r in mine] == [(c, pytest.approx(f, abs=1e-6)) for c, f in reference]
        # The result bag: mask and flowers beside the camera, on the input headers and times.
        masks = bh.read_topic(results / name, '/cam/mask')
        flowers = bh.read_topic(results / name, '/cam/flowers')
        detections = bh.read_topic(results / name, '/cam/detections')
        assert [t for t, _ in masks] == [bh.log_time_of(i) for i in range(3)]
        assert [t for t, _ in detections] == [t for t, _ in flowers] == [t for t, _ in masks]
        for (t, mask), (_, poses), (_, found), row in zip(masks, flowers, detections, mine):
            # The node's Detection2DArray: one flower per pose, its bbox around the centroid.
            assert found.header.stamp == mask.header.stamp
            assert len(found.detections) == len(poses.poses)
            for detection, pose in zip(found.detections, poses.poses):
                (hypothesis,) = detection.results
                assert hypothesis.hypothesis.class_id == 'flower'
                assert 0.0 < hypothesis.hypothesis.score <= 1.0
                box = detection.bbox
                assert box.size_x >= 1 and box.size_y >= 1
                assert abs(pose.position.x - box.center.position.x) <= box.size_x / 2
                assert abs(pose.position.y - box.center.position.y) <= box.size_y / 2
            assert (mask.header.stamp.sec, mask.header.stamp.nanosec) == tuple(
                int(x) for x in row['stamp'].split('.'))
            assert mask.header.frame_id == poses.header.frame_id == 'orchard_cam'
            assert (mask.encoding, mask.height, mask.width) == ('mono8', 54, 96)
            pixels = np.asarray(mask.data).reshape(54, 96)
            assert set(np.unique(pixels).tolist()) <= {0, 255}
            assert (pixels > 0).mean() == pytest.approx(float(row['flower_pixel_fraction']),
                                                        abs=1e-6)
            assert len(poses.poses) == int(row['flower_count'])
    assert sum(int(r['flower_count']) for r in rows) > 0      # the samples hold flowers


@pytest.mark.parametrize('encoding', sorted(bag_io.image_codec.SUPPORTED_ENCODINGS))
def test_every_node_encoding_reads_from_a_bag(tmp_path, frames, encoding):
    bag = bh.record(tmp_path / 'bag', frames[:1], encoding=encoding, storage='mcap')
    (frame,) = list(bag_io.read_frames(bag, TOPIC))
    assert frame.error == '' and frame.image.shape == (54, 96, 3)
    expected = bh.convert_rgb(frames[0], encoding)
    if encoding in ('rgb8', 'bgr8', 'rgba8', 'bgra8'):
        np.testing.assert_array_equal(frame.image, frames[0])
    elif encoding.startswith('mono'):
        gray = expected if expected.dtype == np.uint8 else (expected // 257).astype(np.uint8)
        np.testing.assert_array_equal(frame.image[:, :, 1], gray)
    else:                                           # demosaiced: close to the original
        assert np.abs(frame.image.astype(int) - frames[0]).mean() < 25


def test_rerun_skips_frames_already_in_the_csv(tmp_path, frames, model_path, capsys):
    bag = bh.record(tmp_path / 'run', frames, storage='mcap', compressed='jpeg',
                    topic='/cam/image/compressed')
    out, results = tmp_path / 'out', tmp_path / 'results'
    argv = [str(bag), '-o', str(out), '--topic', '/cam/image/compressed', '--model',
            str(model_path), '--write-bag', str(results), '--chunk-frames', '1'] + FAST
    assert main(argv) == 0
    first = rows_of(out / 'counts.csv')
    # An interrupted run: the last frame's row never made it, the second row is cut short.
    lines = (out / 'counts.csv').read_text().splitlines(keepends=True)
    (out / 'counts.csv').write_text(''.join(lines[:2]) + lines[2][:20])
    capsys.readouterr()
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert 'resuming: 1 frame(s)' in err and '2 new this run' in err
    assert rows_of(out / 'counts.csv') == [
        {**row, 'seconds': again['seconds']} if i else row
        for i, (row, again) in enumerate(zip(first, rows_of(out / 'counts.csv')))]
    # The first result bag is untouched; the rerun's frames went to a second one.
    assert len(bh.read_topic(results / 'run', '/cam/mask')) == 3
    assert [t for t, _ in bh.read_topic(results / 'run-2', '/cam/mask')] == [
        bh.log_time_of(1), bh.log_time_of(2)]
    assert main(argv) == 0                          # nothing left: nothing done
    assert '0 new this run' in capsys.readouterr().err
    assert not (results / 'run-3').exists()


def test_corrupt_and_unsupported_frames_are_skipped_with_their_reason(tmp_path, frames,
                                                                      model_path, capsys):
    types = bag_io.typestore().types
    fmt, jpeg = bag_io.image_codec.encode_compressed(frames[1], 'jpeg')
    truncated = types[bag_io.COMPRESSED_TYPE](header=bh.header(1), format=fmt,
                                              data=np.frombuffer(jpeg[:len(jpeg) // 2], np.uint8))
    garbage = types[bag_io.COMPRESSED_TYPE](header=bh.header(2), format='jpeg',
                                            data=np.arange(500, dtype=np.uint8))
    bag = bh.record(tmp_path / 'bad_jpeg', frames * 2, storage='mcap', compressed='jpeg',
                    topic='/cam/image/compressed',
                    extra=[(1, truncated), (2, garbage), (4, b'\x00\x01\x00\x00\x07')])
    out = tmp_path / 'out'
    rc = main([str(bag), '-o', str(out), '--topic', '/cam/image/compressed', '--model',
               str(model_path)] + FAST)
    assert rc == 1
    rows = rows_of(out / 'counts.csv')
    assert [r['status'] for r in rows] == ['ok', 'skipped', 'skipped', 'ok', 'skipped', 'ok']
    assert 'truncated' in rows[1]['error'] and 'corrupt_compressed' in rows[1]['error']
    assert rows[1]['stamp'] == bag_io.format_stamp(bh.stamp_of(1))   # the header was fine
    assert 'not a JPEG' in rows[2]['error']
    assert 'does not deserialize' in rows[4]['error']
    err = capsys.readouterr().err
    assert '3 frame(s) segmented, 3 skipped' in err

    raw = bh.record(tmp_path / 'yuv', frames[:2], extra=[(0, _yuv(types, frames[0]))])
    assert main([str(raw), '-o', str(tmp_path / 'out2'), '--topic', TOPIC, '--model',
                 str(model_path)] + FAST) == 1
    rows = rows_of(tmp_path / 'out2' / 'counts.csv')
    assert [r['status'] for r in rows] == ['skipped', 'ok']
    assert 'unknown_encoding' in rows[0]['error'] and 'yuv422' in rows[0]['error']


def _yuv(types, image):
    return types[bag_io.IMAGE_TYPE](header=bh.header(0), height=image.shape[0],
                                    width=image.shape[1], encoding='yuv422', is_bigendian=0,
                                    step=image.shape[1] * 2,
                                    data=np.zeros(image.shape[0] * image.shape[1] * 2,
                                                  np.uint8))


def test_bad_bags_are_named_and_the_good_one_still_runs(tmp_path, frames, model_path, capsys):
    from rosbags.rosbag2 import Writer
    good = bh.record(tmp_path / 'good', frames[:1])
    other_topic = bh.record(tmp_path / 'other_topic', frames[:1], topic='/left/image_raw')
    store = bag_io.typestore()
    wrong_type = tmp_path / 'wrong_type'
    with Writer(wrong_type, version=9) as writer:
        connection = writer.add_connection(TOPIC, 'std_msgs/msg/String', typestore=store)
        writer.write(connection, bh.T0, store.serialize_cdr(
            store.types['std_msgs/msg/String'](data='hello'), 'std_msgs/msg/String'))
    empty = tmp_path / 'empty'
    with Writer(empty, version=9) as writer:
        writer.add_connection(TOPIC, bag_io.IMAGE_TYPE, typestore=store)
    truncated_mcap = bh.record(tmp_path / 'cut_mcap', frames * 4, storage='mcap')
    mcap_file = next(truncated_mcap.glob('*.mcap'))
    mcap_file.write_bytes(mcap_file.read_bytes()[:mcap_file.stat().st_size // 2])
    corrupt_db = bh.record(tmp_path / 'cut_db3', frames, storage='sqlite3')
    db_file = next(corrupt_db.glob('*.db3'))
    db_file.write_bytes(db_file.read_bytes()[:1024])
    not_a_bag = tmp_path / 'notes'
    not_a_bag.mkdir()
    inputs = [good, other_topic, wrong_type, empty, truncated_mcap, corrupt_db, not_a_bag]
    out = tmp_path / 'out'
    rc = main([str(p) for p in inputs] + ['-o', str(out), '--topic', TOPIC, '--model',
                                          str(model_path)] + FAST)
    err = capsys.readouterr().err
    assert rc == 1
    rows = rows_of(out / 'counts.csv')
    assert [r['status'] for r in rows if r['bag'] == str(good.resolve())] == ['ok']
    failures = [line for line in err.splitlines() if line.startswith('  failed:')]
    text = '\n'.join(failures)
    assert f'bag {other_topic.resolve()}: no topic {TOPIC}' in text
    assert '/left/image_raw' in text                         # what the bag has instead
    assert f'topic {TOPIC} has type std_msgs/msg/String' in text
    assert f'bag {empty.resolve()}: topic {TOPIC} holds no frames' in text
    assert f'bag {corrupt_db.resolve()}' in text
    assert str(not_a_bag) in text and 'not a rosbag2 bag' in text
    assert f'bag {truncated_mcap.resolve()}' in text
    # The truncated MCAP kept what could be read before the cut, naming bag and topic.
    cut = [r for r in rows if r['bag'] == str(truncated_mcap.resolve())]
    assert all(r['status'] == 'ok' for r in cut) and len(cut) < 12


def test_bag_options_need_topic_and_csv_of_another_run_is_kept(tmp_path, frames, model_path,
                                                               capsys):
    bag = bh.record(tmp_path / 'bag', frames[:1])
    assert main([str(bag), '-o', str(tmp_path / 'o')]) == 2
    assert 'name its camera topic with --topic' in capsys.readouterr().err
    assert main([str(tmp_path), '-o', str(tmp_path / 'o'), '--write-bag', 'x']) == 2
    assert '--write-bag needs --topic' in capsys.readouterr().err
    assert main([str(tmp_path), '-o', str(tmp_path / 'o'), '--workers', '2']) == 2
    assert '--workers needs --ray' in capsys.readouterr().err
    out = tmp_path / 'images_out'
    out.mkdir()
    (out / 'counts.csv').write_text('file,flower_count\na.png,3\n')
    assert main([str(bag), '-o', str(out), '--topic', TOPIC, '--model', str(model_path)]
                + FAST) == 2
    assert 'exists with other columns' in capsys.readouterr().err
    assert (out / 'counts.csv').read_text() == 'file,flower_count\na.png,3\n'


@pytest.mark.parametrize('chunk_frames', [1, 2, 3, 50])
def test_chunks_cover_every_frame_once(tmp_path, frames, chunk_frames):
    from flower_seg_ros.tools.lib import segment_bags
    bag = bh.record(tmp_path / 'bag', (frames * 3)[:7], storage='mcap')
    chunks = segment_bags.plan_chunks([bag_io.open_image_topic(bag, TOPIC)], chunk_frames)
    assert len(chunks) == -(-7 // chunk_frames)
    seen = [f.log_time for c in chunks for f in bag_io.read_frames(bag, TOPIC, c.start, c.stop)]
    assert seen == [bh.log_time_of(i) for i in range(7)]


@pytest.mark.parametrize('topic,namespace', [
    ('/cam/image_raw', '/cam'), ('/cam/image/compressed', '/cam'), ('/image', ''),
    ('/a/b/image_rect', '/a/b'), ('/image/compressed', ''),
])
def test_result_topics_sit_beside_the_camera(topic, namespace):
    assert bag_io.output_namespace(topic) == namespace


def test_without_vision_msgs_the_result_bag_has_mask_and_flowers(
        tmp_path, frames, model_path, capsys, monkeypatch):
    monkeypatch.setattr(bag_io, 'vision_msgs_types', lambda: None)
    bag = bh.record(tmp_path / 'bag', frames[:1], storage='mcap')
    rc = main([str(bag), '-o', str(tmp_path / 'out'), '--topic', TOPIC, '--model',
               str(model_path), '--write-bag', str(tmp_path / 'results')] + FAST)
    assert rc == 0
    assert 'no detections: vision_msgs' in capsys.readouterr().err
    from rosbags.highlevel import AnyReader
    with AnyReader([tmp_path / 'results' / 'bag'], default_typestore=bag_io.typestore()) as r:
        assert sorted((c.topic, c.msgcount) for c in r.connections) == [
            ('/cam/flowers', 1), ('/cam/mask', 1)]


def test_scale_auto_probes_the_bag_frames_as_it_probes_image_files(
        tmp_path, model_path, capsys):
    """The same frame as a file and in a bag gives the same choice; bad bags are passed over."""
    import re

    import cv2

    image = cv2.cvtColor(cv2.imread(str(bh.SAMPLES / 'appleb_sample_0.jpg')),
                         cv2.COLOR_BGR2RGB)[380:1140, 676:2028]     # the middle, blossoms whole
    path = tmp_path / 'frame.png'
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    bag = bh.record(tmp_path / 'bag', [image], compressed='jpeg', storage='mcap')
    not_a_bag = tmp_path / 'notes'
    not_a_bag.mkdir()
    chosen = {}
    for name, inputs, extra in (('file', [path], []),
                                ('bag', [not_a_bag, bag], ['--topic', TOPIC])):
        rc = main([str(p) for p in inputs] + ['-o', str(tmp_path / name), '--model',
                                              str(model_path), '--scale', 'auto',
                                              '--no-progress', *extra])
        err = capsys.readouterr().err
        found = re.search(r'--scale auto: ([0-9.]+) \(blossoms .* 1 images\)', err)
        assert found, err
        chosen[name] = float(found.group(1))
        assert rc == (1 if name == 'bag' else 0), err      # the folder that is no bag: failed
    assert chosen['bag'] == chosen['file']
    assert chosen['bag'] > 0.5          # these blossoms want a finer scale than the node's
    assert [r['status'] for r in rows_of(tmp_path / 'bag' / 'counts.csv')] == ['ok']


def test_scale_auto_on_bags_without_a_readable_frame_keeps_the_default(
        tmp_path, model_path, capsys):
    bag = bh.record(tmp_path / 'bag', [np.zeros((8, 8, 3), np.uint8)],
                    extra=[(0, b'\x00\x01\x00\x00 not a message')])
    rc = main([str(bag), '-o', str(tmp_path / 'out'), '--topic', TOPIC, '--model',
               str(model_path), '--scale', 'auto', '--no-progress'])
    err = capsys.readouterr().err
    assert 'no readable image to choose the scale from; keeping 0.5' in err
    assert rc == 1, err                  # the frame is reported as the run's own failure


def test_probe_frames_reads_the_wanted_frames_of_several_bags_in_order(tmp_path):
    # Frame k is filled with grey level 10 k: which frames came back is read off the pixels.
    frames = [np.full((6, 8, 3), 10 * k, np.uint8) for k in range(7)]
    first = bh.record(tmp_path / 'first', frames[:3], compressed='png')
    second = bh.record(tmp_path / 'second', frames[3:], storage='mcap')
    topics = [bag_io.open_image_topic(bag, TOPIC) for bag in (first, second)]
    levels = [int(image[0, 0, 0]) for image in bag_io.probe_frames(topics, [6, 0, 3, 3])]
    assert levels == [0, 30, 60]            # positions counted over both bags, each once
    assert list(bag_io.probe_frames(topics, [])) == []
