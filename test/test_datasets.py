"""Dataset discovery and loading: USDA release layout, plain folders, bad input."""

from pathlib import Path

import cv2
from flower_seg_ros.core.datasets import find_dataset, load_sample
from flower_seg_ros.core.label_files import load_image, load_mask
import numpy as np
import pytest


def _image(h=12, w=16, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _mask(h=12, w=16, value=255):
    mask = np.zeros((h, w), np.uint8)
    mask[2:6, 3:9] = value
    return mask


def _write(path, array):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), array)
    return path


@pytest.fixture
def usda_root(tmp_path):
    root = tmp_path / 'release'
    for n in (251, 253, 300, 301, 999):          # 999: an unlabelled photograph
        _write(root / 'AppleA/FlowerImages' / f'IMG_{n:04d}.JPG', _image(seed=n))
    for n in (251, 253):
        _write(root / 'AppleALabels_Train/Masks_Train' / f'{n}.png', _mask())
    for n in (300, 301):
        _write(root / 'AppleA_Labels' / f'{n}.png', _mask())
    for n in (1, 2, 10):
        _write(root / 'AppleB' / f'{n}.bmp', _image(seed=n))
        _write(root / 'AppleB_Labels' / f'{n}.png', _mask())
    _write(root / 'Peach/PeachSelected/4.bmp', _image())
    _write(root / 'PeachLabels/4.png', _mask())
    for name in ('1_12', '3_7'):
        _write(root / 'Pear/Pear' / f'{name}.bmp', _image())
        _write(root / 'PearLabels' / f'{name}.png', _mask())
    return root


def test_usda_layout_all_species(usda_root):
    samples = find_dataset(usda_root)
    assert [(s.species, s.split) for s in samples] == (
        [('AppleA', 'train')] * 2 + [('AppleA', 'val')] * 2 + [('AppleB', 'val')] * 3
        + [('Peach', 'val')] + [('Pear', 'val')] * 2)
    first = samples[0]
    assert first.image_path.name == 'IMG_0251.JPG' and first.mask_path.name == '251.png'
    # AppleB sorted naturally: 1, 2, 10
    assert [s.mask_path.stem for s in samples if s.species == 'AppleB'] == ['1', '2', '10']
    pear = [s for s in samples if s.species == 'Pear']
    assert [(s.image_path.name, s.mask_path.name) for s in pear] == [
        ('1_12.bmp', '1_12.png'), ('3_7.bmp', '3_7.png')]
    assert len({s.name for s in samples}) == len(samples)


def test_usda_species_and_split_filters(usda_root):
    train = find_dataset(usda_root, species='AppleA', split='train')
    assert [s.image_path.name for s in train] == ['IMG_0251.JPG', 'IMG_0253.JPG']
    val = find_dataset(usda_root, species='AppleA', split='val')
    assert [s.mask_path.parent.name for s in val] == ['AppleA_Labels'] * 2
    assert len(find_dataset(usda_root, split='val')) == 8
    assert [s.species for s in find_dataset(usda_root, species=['Peach', 'Pear'])] == [
        'Peach', 'Pear', 'Pear']
    with pytest.raises(ValueError, match='^root: no labelled images'):
        find_dataset(usda_root, species='AppleB', split='train')
    with pytest.raises(ValueError, match='^species'):
        find_dataset(usda_root, species='Cherry')
    with pytest.raises(ValueError, match='^split'):
        find_dataset(usda_root, split='test')


def test_usda_mask_without_image_is_an_error(usda_root):
    _write(usda_root / 'PeachLabels/77.png', _mask())
    with pytest.raises(ValueError, match='77.png'):
        find_dataset(usda_root, species='Peach')


def test_plain_layout_matches_by_stem(tmp_path):
    _write(tmp_path / 'images/b.jpg', _image())
    _write(tmp_path / 'images/a.png', _image())
    _write(tmp_path / 'masks/a.png', _mask())
    _write(tmp_path / 'masks/b.png', _mask(value=1))
    samples = find_dataset(tmp_path)
    assert [(s.name, s.image_path.name, s.mask_path.name) for s in samples] == [
        ('a', 'a.png', 'a.png'), ('b', 'b.jpg', 'b.png')]
    image, mask = load_sample(samples[1])
    assert image.shape == (12, 16, 3) and mask.dtype == bool and mask.sum() == 24
    with pytest.raises(ValueError, match='^species'):
        find_dataset(tmp_path, species='AppleA')


def test_plain_layout_split_folders_and_unlabelled(tmp_path):
    _write(tmp_path / 'train/images/x.png', _image())
    _write(tmp_path / 'train/masks/x.png', _mask())
    _write(tmp_path / 'val/images/y.png', _image())
    _write(tmp_path / 'val/masks/y.png', _mask())
    assert [s.name for s in find_dataset(tmp_path, split='val')] == ['y']
    assert [(s.name, s.split) for s in find_dataset(tmp_path)] == [('x', 'train'), ('y', 'val')]
    only = tmp_path / 'only_images'
    _write(only / 'images/z.png', _image())
    assert find_dataset(only)[0].mask_path is None


def test_plain_layout_unmatched_files(tmp_path):
    _write(tmp_path / 'images/a.png', _image())
    _write(tmp_path / 'masks/a.png', _mask())
    _write(tmp_path / 'masks/ghost.png', _mask())
    with pytest.raises(ValueError, match='ghost.png'):
        find_dataset(tmp_path)
    (tmp_path / 'masks/ghost.png').unlink()
    _write(tmp_path / 'images/lonely.png', _image())
    with pytest.raises(ValueError, match='lonely.png'):
        find_dataset(tmp_path)


def test_empty_and_unknown_folders(tmp_path):
    (tmp_path / 'images').mkdir()
    (tmp_path / 'masks').mkdir()
    with pytest.raises(ValueError, match='^root: no images found in .*images'):
        find_dataset(tmp_path)
    other = tmp_path / 'other'
    other.mkdir()
    with pytest.raises(ValueError, match='^root: .*neither the USDA'):
        find_dataset(other)
    with pytest.raises(ValueError, match='^root: .*not a folder'):
        find_dataset(tmp_path / 'missing')


def test_load_image_channels(tmp_path):
    rgb = _image()
    _write(tmp_path / 'c.png', cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    np.testing.assert_array_equal(load_image(tmp_path / 'c.png'), rgb)
    bgra = np.dstack([cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), np.full(rgb.shape[:2], 7, np.uint8)])
    _write(tmp_path / 'rgba.png', bgra)
    np.testing.assert_array_equal(load_image(tmp_path / 'rgba.png'), rgb)
    grey = rgb[:, :, 0]
    _write(tmp_path / 'g.png', grey)
    loaded = load_image(tmp_path / 'g.png')
    assert loaded.shape == (12, 16, 3) and loaded.dtype == np.uint8
    np.testing.assert_array_equal(loaded[:, :, 2], grey)


def test_load_image_unreadable(tmp_path):
    bad = tmp_path / 'broken.jpg'
    bad.write_bytes(b'this is not a jpeg')
    with pytest.raises(ValueError, match='^path: .*broken.jpg'):
        load_image(bad)
    (tmp_path / 'empty.png').write_bytes(b'')
    with pytest.raises(ValueError, match='empty.png'):
        load_image(tmp_path / 'empty.png')
    with pytest.raises(ValueError, match='nothere.png'):
        load_image(tmp_path / 'nothere.png')


def test_load_mask_binary_check(tmp_path):
    _write(tmp_path / 'm01.png', _mask(value=1))
    _write(tmp_path / 'm255.png', _mask())
    np.testing.assert_array_equal(load_mask(tmp_path / 'm01.png'),
                                  load_mask(tmp_path / 'm255.png'))
    grey = _mask()
    grey[0, 0] = 128
    _write(tmp_path / 'grey.png', grey)
    with pytest.raises(ValueError, match=r'^path: mask .*grey.png is not binary.*128'):
        load_mask(tmp_path / 'grey.png')
    mixed = _mask(value=1)
    mixed[0, 0] = 255                            # 0/1/255: neither convention
    _write(tmp_path / 'mixed.png', mixed)
    with pytest.raises(ValueError, match='mixed.png'):
        load_mask(tmp_path / 'mixed.png')
    colour = np.dstack([_mask(), _mask(), np.zeros((12, 16), np.uint8)])
    _write(tmp_path / 'colour.png', colour)
    with pytest.raises(ValueError, match='colour.png is a colour image'):
        load_mask(tmp_path / 'colour.png')
    same = np.dstack([_mask()] * 3)
    _write(tmp_path / 'three.png', same)
    assert load_mask(tmp_path / 'three.png').sum() == 24


def test_load_mask_size_mismatch_names_both(tmp_path):
    _write(tmp_path / 'images/a.png', _image(12, 16))
    _write(tmp_path / 'masks/a.png', _mask(10, 16))
    sample = find_dataset(tmp_path)[0]
    with pytest.raises(ValueError, match=r'masks/a.png is 16x10.*images/a.png is 16x12'):
        load_sample(sample)
    with pytest.raises(ValueError, match='^path: mask'):
        load_mask(tmp_path / 'masks/a.png', shape=(12, 16, 3))
