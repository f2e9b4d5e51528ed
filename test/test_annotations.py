"""Label files of an annotation folder (core.annotations); seeded RGR (core.refinement.seeded)."""

import resource

import cv2
from flower_seg_ros.core import annotations, label_files
from flower_seg_ros.core.refinement.rgr import RGRParams
from flower_seg_ros.core.refinement.seeded import refine_seeded, toggle_blob, work_scale_for
import numpy as np
import pytest


def _scene():
    """Green foliage with three white discs: A scored as flower, B missed, C a false alarm."""
    rng = np.random.default_rng(0)
    image = np.empty((120, 160, 3), np.uint8)
    image[:] = (60, 110, 50)
    image = np.clip(image + rng.normal(0, 6, image.shape), 0, 255).astype(np.uint8)
    score = np.full((120, 160), 0.02, np.float32)
    for (x, y), s in (((40, 40), 0.95), ((110, 40), 0.02)):
        cv2.circle(image, (x, y), 14, (240, 238, 230), -1)
        cv2.circle(score, (x, y), 16, s, -1)
    cv2.circle(score, (80, 95), 12, 0.9, -1)  # C: a scored blob on plain foliage
    return image, score


def test_seeded_rgr_keeps_the_model_and_forces_every_trace():
    image, score = _scene()
    traces = np.zeros(score.shape, np.uint8)
    cv2.line(traces, (100, 40), (120, 40), label_files.TRACE_FLOWER, 5)  # across missed B
    cv2.circle(traces, (80, 95), 13, label_files.TRACE_BACKGROUND, -1)  # over false alarm C
    result = refine_seeded(image, score, traces, RGRParams(n_sets=4, far_margin=10))
    disc_a = np.zeros(score.shape, np.uint8)
    cv2.circle(disc_a, (40, 40), 14, 1, -1)
    assert result.mask[disc_a > 0].mean() > 0.9  # the model's own detection stays
    assert result.mask[traces == label_files.TRACE_FLOWER].all()
    assert not result.mask[traces == label_files.TRACE_BACKGROUND].any()
    plain = refine_seeded(image, score, np.zeros_like(traces),
                          RGRParams(n_sets=4, far_margin=10))
    assert plain.mask[95, 80] and not plain.mask[40, 110]  # without traces: the model's view


def test_seeded_rgr_rejects_bad_traces():
    image, score = _scene()
    with pytest.raises(ValueError, match='traces: expected a 120x160 array'):
        refine_seeded(image, score, np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match='values must be 0, 1 or 2'):
        refine_seeded(image, score, np.full(score.shape, 3, np.uint8))


def test_work_scale_brings_large_photos_to_the_working_size():
    assert work_scale_for((240, 320)) == 1.0
    assert work_scale_for((3456, 5184)) == pytest.approx((3e6 / (3456 * 5184)) ** 0.5)


def test_toggle_blob_off_on_and_refused():
    mask = np.zeros((50, 60), bool)
    mask[5:15, 5:15] = True
    mask[30:40, 30:40] = True
    score = np.zeros((50, 60), np.float32)
    score[20:26, 45:55] = 0.2  # a faint detection
    off, turned_on, changed = toggle_blob(mask, (7, 7), score)
    assert not turned_on and changed == 100 and not off[5:15, 5:15].any() and off[35, 35]
    on, turned_on, changed = toggle_blob(mask, (50, 22), score)
    assert turned_on and changed == 60 and on[20:26, 45:55].all()
    assert toggle_blob(mask, (0, 49), score)[0] is None  # nothing there
    wide = np.full((50, 60), 0.2, np.float32)
    assert toggle_blob(np.zeros((50, 60), bool), (1, 1), wide)[0] is None  # not a blob


def _write(path, array):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), array)


def test_photo_status_of_each_kind_of_photo(tmp_path):
    photo = np.zeros((30, 40, 3), np.uint8)
    for stem in ('labelled', 'partly', 'fresh', 'wrong'):
        _write(tmp_path / f'{stem}.png', photo)
    (tmp_path / 'broken.jpg').write_bytes(b'no image')
    _write(label_files.mask_path(tmp_path, 'labelled'), np.zeros((30, 40), np.uint8))
    _write(label_files.traces_path(tmp_path, 'partly'), np.zeros((30, 40), np.uint8))
    _write(label_files.mask_path(tmp_path, 'wrong'), np.zeros((3, 4), np.uint8))
    photos = label_files.images_by_stem(tmp_path)
    assert list(photos) == ['broken', 'fresh', 'labelled', 'partly', 'wrong']
    status = {stem: annotations.photo_status(tmp_path, stem, path)
              for stem, path in photos.items()}
    assert status['labelled'].status == annotations.LABELLED
    assert status['partly'].status == annotations.PARTLY_LABELLED
    assert status['fresh'].status == annotations.UNLABELLED
    assert status['broken'].status == annotations.UNREADABLE
    assert 'not a readable image' in status['broken'].message
    assert status['wrong'].status == annotations.UNLABELLED
    assert 'wrong.png is 4x3 but the photo is 40x30' in status['wrong'].message


def test_mask_and_traces_files_are_checked_for_size_and_values(tmp_path):
    path = tmp_path / 'masks' / 'x.png'
    _write(path, np.zeros((3, 4), np.uint8))
    with pytest.raises(label_files.LabelFileError,
                       match='is 4x3 .*but the photo is 5x6: this mask belongs to another'):
        label_files.load_mask(path, (6, 5))
    _write(path, np.full((6, 5), 7, np.uint8))
    with pytest.raises(label_files.LabelFileError, match=r'holds values \[7\]'):
        label_files.load_traces(path, (6, 5))
    path.write_bytes(b'garbage')
    with pytest.raises(label_files.LabelFileError, match='x.png is not a readable image'):
        label_files.load_mask(path, (6, 5))


def test_a_failed_write_leaves_the_old_files_and_no_temporary_file(tmp_path):
    mask_file, traces_file = tmp_path / 'm.png', tmp_path / 't.png'
    annotations.write_files_atomically({mask_file: b'old mask', traces_file: b'old traces'})
    version = annotations.file_version(mask_file, traces_file)
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (100, hard))  # Python ignores SIGXFSZ
    try:
        with pytest.raises(OSError):
            annotations.write_files_atomically({mask_file: b'new mask',
                                                traces_file: b'x' * 1000})
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert mask_file.read_bytes() == b'old mask' and traces_file.read_bytes() == b'old traces'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['m.png', 't.png']
    assert annotations.file_version(mask_file, traces_file) == version
    annotations.write_files_atomically({mask_file: b'new mask', traces_file: None})
    assert annotations.file_version(mask_file, traces_file) != version
    assert traces_file.read_bytes() == b'old traces'


def test_set_aside_never_overwrites(tmp_path):
    path = tmp_path / 'a.png'
    for content in (b'one', b'two', b'three'):
        path.write_bytes(content)
        annotations.set_aside(path)
    assert (tmp_path / 'a.png.bak').read_bytes() == b'one'
    assert (tmp_path / 'a.png.bak2').read_bytes() == b'two'
    assert (tmp_path / 'a.png.bak3').read_bytes() == b'three'
