"""Real-orchard look-alikes painted into training crops (core/training/distractors.py)."""

import cv2
from flower_seg_ros.core import training
from flower_seg_ros.core.training import distractors
import numpy as np
import pytest
import torch


def _canopy(shape=(96, 128), seed=0):
    rng = np.random.default_rng(seed)
    tile = np.empty(shape + (3,), np.uint8)
    tile[:] = (40, 90, 35)
    tile += rng.integers(0, 25, shape + (1,), dtype=np.uint8)
    return tile


@pytest.mark.parametrize('kind', distractors.KINDS)
def test_each_kind_paints_background_and_never_a_labelled_pixel(kind):
    image = _canopy()
    target = np.zeros(image.shape[:2], np.uint8)
    target[40:56, 60:76] = 1                      # a flower
    target[5:15, 5:15] = training.IGNORE          # nobody labelled these
    rng = np.random.default_rng(3)
    out = distractors.add_distractors(image, target, rng, texture=_canopy(seed=1),
                                      count=(1, 1), kinds=[kind])
    assert out.shape == image.shape and out.dtype == np.uint8
    changed = np.any(out != image, axis=2)
    assert changed.sum() > 20, f'{kind} painted (almost) nothing'
    near_label = cv2.dilate((target != 0).astype(np.uint8),
                            np.ones((2 * distractors.MARGIN + 1,) * 2, np.uint8)) > 0
    assert not changed[near_label].any()
    assert np.array_equal(out[near_label], image[near_label])


def test_stones_and_weeds_are_the_colours_of_the_real_objects():
    image = _canopy((160, 160))
    target = np.zeros((160, 160), np.uint8)
    weeds = distractors.add_distractors(image, target, np.random.default_rng(5), count=(1, 1),
                                        kinds=['weeds'])
    hsv = cv2.cvtColor(weeds, cv2.COLOR_RGB2HSV_FULL).astype(np.float32)
    hue = hsv[..., 0] * 360.0 / 256.0
    yellow = (hue > 35) & (hue < 65) & (hsv[..., 1] > 150) & (hsv[..., 2] > 180)
    assert yellow.sum() > 10                      # dandelions
    stones = distractors.add_distractors(image, target, np.random.default_rng(6),
                                         count=(1, 1), kinds=['stones'])
    pale = (stones.min(axis=2) > 120) & (np.ptp(stones.astype(int), axis=2) < 60)
    assert pale.sum() > 10                        # pale, low-saturation stones
    assert (image.min(axis=2) > 120).sum() == 0   # none of them were there before


def test_distractors_replay_from_the_generator_and_refuse_bad_input():
    image, target = _canopy(), np.zeros((96, 128), np.uint8)
    a = distractors.add_distractors(image, target, np.random.default_rng(9))
    b = distractors.add_distractors(image, target, np.random.default_rng(9))
    assert np.array_equal(a, b)
    with pytest.raises(ValueError, match='label map'):
        distractors.add_distractors(image, target[:10], np.random.default_rng(0))
    with pytest.raises(ValueError, match='kinds'):
        distractors.add_distractors(image, target, np.random.default_rng(0), kinds=['cows'])


def test_mixed_batches_paint_distractors_but_keep_the_labels():
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (96, 128, 3), dtype=np.uint8) for _ in range(2)]
    flowers = [np.zeros((96, 128), np.uint8) for _ in range(2)]
    for f in flowers:
        f[30:50, 40:60] = 1
    bank = training.SceneBank.from_arrays(images, flowers)
    index = training.portrait_index(bank.flowers, size=48)
    negatives = training.NegativeBank(images=[_canopy(seed=s) for s in range(3)],
                                      sources=['a'] * 3, paths=['a', 'b', 'c'])
    plain = training.mixed_batches(bank, index, 6, 0, negatives, [], mix=(0.5, 0.5, 0, 0),
                                   size=48, augment=False)
    painted = training.mixed_batches(bank, index, 6, 0, negatives, [], mix=(0.5, 0.5, 0, 0),
                                     size=48, augment=False, distractors=1.0)
    x0, y0 = plain(2)
    x1, y1 = painted(2)
    assert torch.equal(y0, y1)
    assert not torch.equal(x0, x1)
    with pytest.raises(ValueError, match='distractors'):
        training.mixed_batches(bank, index, 6, 0, negatives, [], distractors=1.5)
