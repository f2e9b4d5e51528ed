"""One reading of image and label files (core.label_files) for annotation, training, evaluation."""

import argparse

import cv2
from flower_seg_ros.annotation.workspace import AnnotationError, Workspace
from flower_seg_ros.core import datasets, label_files
from flower_seg_ros.image_player import list_images as player_images
from flower_seg_ros.tools import annotate
import numpy as np
import pytest


def _write(path, array):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), array)


def _mask(value):
    mask = np.zeros((30, 40), np.uint8)
    mask[5:15, 10:30] = value
    return mask


def test_a_0_1_mask_is_the_same_mask_as_0_255_for_the_page_and_for_training(tmp_path):
    for stem, value in (('one', 1), ('full', 255)):
        _write(tmp_path / f'{stem}.png', np.full((30, 40, 3), 90, np.uint8))
        _write(label_files.mask_path(tmp_path, stem), _mask(value))
    workspace = Workspace(tmp_path, segmenter=None)
    try:
        served = {stem: cv2.imdecode(np.frombuffer(workspace.saved_mask_png(stem), np.uint8),
                                     cv2.IMREAD_GRAYSCALE) for stem in ('one', 'full')}
    finally:
        workspace.close()
    assert np.count_nonzero(served['one']) == 200            # a 0/1 mask is not read as empty
    assert np.array_equal(served['one'], served['full'])
    for sample in datasets.find_dataset(tmp_path):            # training reads the same pixels
        assert np.array_equal(datasets.load_sample(sample)[1], _mask(1) > 0), sample.name


def test_photos_sharing_a_stem_are_refused_everywhere_naming_both(tmp_path, capsys):
    for name in ('a.jpg', 'a.png', 'b.png'):
        _write(tmp_path / name, np.full((30, 40, 3), 90, np.uint8))
    with pytest.raises(label_files.LabelFileError, match=r"share the stem 'a'.*a\.jpg.*a\.png"):
        label_files.images_by_stem(tmp_path)
    with pytest.raises(ValueError, match="share the stem 'a'"):
        datasets.find_dataset(tmp_path)                       # the training side
    workspace = Workspace(tmp_path, segmenter=None)
    try:
        with pytest.raises(AnnotationError, match="share the stem 'a'") as info:
            workspace.statuses()                              # the annotation page
        assert info.value.status == 409
    finally:
        workspace.close()
    parser = argparse.ArgumentParser()
    annotate.add_arguments(parser)
    assert annotate.run(parser.parse_args([str(tmp_path)])) == 2      # before any model loads
    assert "share the stem 'a'" in capsys.readouterr().err


def test_one_list_of_image_files_for_the_tools_the_player_and_the_datasets(tmp_path):
    for name in ('a.webp', 'b.ppm', 'c.JPG', '.hidden.png', 'notes.txt'):
        (tmp_path / name).write_bytes(b'x')
    (tmp_path / 'd.png').mkdir()                                # a folder, not an image
    expected = [tmp_path / 'a.webp', tmp_path / 'b.ppm', tmp_path / 'c.JPG']
    assert label_files.list_images(tmp_path) == expected
    assert player_images(tmp_path) == expected
    assert list(label_files.images_by_stem(tmp_path).values()) == expected


def test_load_photo_decodes_as_load_image(tmp_path):
    rng = np.random.default_rng(1)
    photo = rng.integers(0, 256, (70, 90, 3), np.uint8)
    _write(tmp_path / 'p.jpg', photo)
    assert np.array_equal(label_files.load_photo(tmp_path / 'p.jpg'),
                          label_files.load_image(tmp_path / 'p.jpg'))
