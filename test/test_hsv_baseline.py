"""Tests for the HSV colour-threshold baseline (Hočevar et al. 2014) and its grid search."""

import cv2
from flower_seg_ros.core.hsv_baseline import (
    grid_search_hsv, hsv_search_space_size, HSVThresholds, rgb_to_hsv, segment_hsv,
    size_filter, threshold_hsv)
from flower_seg_ros.core.metrics import confusion, segmentation_scores
import numpy as np
import pytest


def disc_scene(seed, shape=(160, 240), n=6, radius=(7, 12)):
    """White discs on a textured green background, with green-leaf and sky distractors."""
    rng = np.random.default_rng(seed)
    noise = cv2.resize(rng.normal(size=(shape[0] // 8, shape[1] // 8, 3)).astype(np.float32),
                       (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    image = np.clip(np.array([55, 120, 40], np.float32) + 20.0 * noise, 0, 255)
    image = image.astype(np.uint8)
    cv2.rectangle(image, (0, 0), (40, 25), (150, 190, 235), -1)  # pale-blue sky patch
    truth = np.zeros(shape, np.uint8)
    for _ in range(n):
        r = int(rng.integers(*radius))
        c = (int(rng.integers(50, shape[1] - r)), int(rng.integers(30, shape[0] - r)))
        white = int(rng.integers(225, 250))
        cv2.circle(image, c, r, (white, white - 3, white - 10), -1)
        cv2.circle(truth, c, r, 1, -1)
    grain = rng.integers(-5, 6, size=image.shape)
    image = np.clip(image.astype(np.int16) + grain, 0, 255).astype(np.uint8)
    return image, truth.astype(bool)


def test_rgb_to_hsv_ranges_and_known_colours():
    image = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255],
                       [128, 128, 128], [255, 0, 255]]], np.uint8)
    hsv = rgb_to_hsv(image)
    np.testing.assert_allclose(hsv[0, :, 0], [0, 120, 240, 0, 0, 300], atol=0.01)
    np.testing.assert_allclose(hsv[0, :, 1], [1, 1, 1, 0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(hsv[0, :, 2], [1, 1, 1, 1, 128 / 255, 1], atol=1e-6)


def test_hue_wrap_around():
    # Hues 350, 10, 60 degrees at full saturation and value.
    colours = [cv2.cvtColor(np.array([[[h / 2, 255, 255]]], np.uint8), cv2.COLOR_HSV2RGB)
               for h in (350, 10, 60)]
    image = np.concatenate(colours, axis=1)
    wrap = HSVThresholds(hue_low=340, hue_high=20, sat_max=1.0, val_min=0.5)
    np.testing.assert_array_equal(segment_hsv(image, wrap)[0], [True, True, False])
    plain = HSVThresholds(hue_low=20, hue_high=340, sat_max=1.0, val_min=0.5)
    np.testing.assert_array_equal(segment_hsv(image, plain)[0], [False, False, True])
    full = HSVThresholds(hue_low=0, hue_high=360, sat_max=1.0, val_min=0.5)
    assert segment_hsv(image, full).all()


def test_saturation_and_value_limits():
    image = np.array([[[250, 250, 250], [250, 120, 120], [60, 60, 60]]], np.uint8)
    white = HSVThresholds(sat_max=0.2, val_min=0.7)
    np.testing.assert_array_equal(segment_hsv(image, white)[0], [True, False, False])
    dark_grey = HSVThresholds(sat_max=0.2, val_min=0.0, val_max=0.5)
    np.testing.assert_array_equal(segment_hsv(image, dark_grey)[0], [False, False, True])
    reddish = HSVThresholds(sat_min=0.3, sat_max=1.0, val_min=0.5)
    np.testing.assert_array_equal(segment_hsv(image, reddish)[0], [False, True, False])


def test_size_filter_removes_specks_and_big_blobs():
    mask = np.zeros((60, 60), bool)
    mask[5, 5] = True                 # 1 px speck
    mask[10:13, 40:43] = True         # 9 px
    mask[30:40, 30:40] = True         # 100 px
    mask[45:60, 0:30] = True          # 450 px
    assert size_filter(mask, 10).sum() == 550
    assert size_filter(mask, 9).sum() == 559
    assert size_filter(mask, 2, 200).sum() == 109
    assert size_filter(mask) is mask
    image = np.zeros((60, 60, 3), np.uint8)
    image[mask] = 255
    t = HSVThresholds(sat_max=0.1, val_min=0.9, min_area=10, max_area=200)
    np.testing.assert_array_equal(segment_hsv(image, t), mask & (size_filter(mask, 10, 200)))
    assert segment_hsv(image, t).sum() == 100


def test_grid_search_finds_white_discs():
    train = [disc_scene(seed) for seed in range(3)]
    # Specks of white noise that only the size filter can remove.
    rng = np.random.default_rng(7)
    for image, _ in train:
        ys, xs = rng.integers(0, 160, 40), rng.integers(0, 240, 40)
        image[ys, xs] = 245
    thresholds, f1 = grid_search_hsv([im for im, _ in train], [m for _, m in train])
    assert isinstance(thresholds, HSVThresholds)
    assert f1 > 0.9
    assert thresholds.min_area >= 10  # the specks are filtered
    test_image, test_truth = disc_scene(11)
    pred = segment_hsv(test_image, thresholds)
    assert segmentation_scores(confusion(pred, test_truth))['f1'] > 0.9
    # The reported F1 is the exact F1 of the returned thresholds on the training set.
    tp = fp = fn = 0
    for image, truth in train:
        c = confusion(segment_hsv(image, thresholds), truth)
        tp, fp, fn = tp + c.tp, fp + c.fp, fn + c.fn
    assert f1 == pytest.approx(2 * tp / (2 * tp + fp + fn))


def test_grid_search_finds_coloured_flowers_with_hue_wrap():
    # Pink-red "flowers" (hues 350 and 8 degrees) on green need a hue range across 0/360;
    # a yellow disc (hue 60) of the same saturation and value must stay out.
    rng = np.random.default_rng(3)
    images, masks = [], []
    for _ in range(2):
        image = np.zeros((80, 120, 3), np.uint8)
        image[:] = (50, 140, 60)
        mask = np.zeros((80, 120), np.uint8)
        for k in range(4):
            hue = 350 if k % 2 else 8
            rgb = cv2.cvtColor(np.array([[[hue / 2, 150, 230]]], np.uint8), cv2.COLOR_HSV2RGB)
            c = (int(rng.integers(15, 105)), int(rng.integers(15, 65)))
            cv2.circle(image, c, 8, tuple(int(v) for v in rgb[0, 0]), -1)
            cv2.circle(mask, c, 8, 1, -1)
        yellow = cv2.cvtColor(np.array([[[30, 150, 230]]], np.uint8), cv2.COLOR_HSV2RGB)
        cv2.circle(image, (60, 40), 8, tuple(int(v) for v in yellow[0, 0]), -1)
        cv2.circle(mask, (60, 40), 8, 0, -1)
        images.append(image)
        masks.append(mask.astype(bool))
    thresholds, f1 = grid_search_hsv(images, masks, search_sat_min=True)
    assert f1 > 0.9
    assert thresholds.hue_low > thresholds.hue_high  # a wrapped range
    assert not segment_hsv(images[0], thresholds)[40, 60]


def test_grid_search_accepts_a_single_image_or_a_stack():
    image, truth = disc_scene(4)
    single, f1_single = grid_search_hsv(image, truth, min_areas=(0, 30))
    stacked, f1_stacked = grid_search_hsv(image[None], truth[None], min_areas=(0, 30))
    assert single == stacked and f1_single == f1_stacked > 0.9


def test_search_space_size():
    assert hsv_search_space_size(36, 20, 20) == (36 * 35 + 1) * 20 * 20
    assert hsv_search_space_size(4, 3, 2, True, True) == (4 * 3 + 1) * 6 * 3


@pytest.mark.parametrize('kwargs,name', [
    ({'hue_low': -1}, 'hue_low'), ({'hue_high': 361}, 'hue_high'),
    ({'hue_low': 30, 'hue_high': 30}, 'hue_high'), ({'sat_max': 1.5}, 'sat_max'),
    ({'sat_min': 0.5, 'sat_max': 0.2}, 'sat_max'), ({'val_min': -0.1}, 'val_min'),
    ({'val_min': 0.8, 'val_max': 0.5}, 'val_max'), ({'min_area': -1}, 'min_area'),
    ({'min_area': 50, 'max_area': 10}, 'max_area'), ({'min_area': 2.5}, 'min_area')])
def test_bad_thresholds_raise(kwargs, name):
    with pytest.raises(ValueError, match=f'^{name}'):
        HSVThresholds(**kwargs)


def test_bad_inputs_raise():
    image, truth = disc_scene(0)
    with pytest.raises(ValueError, match='^image'):
        segment_hsv(image[:, :, 0], HSVThresholds())
    with pytest.raises(ValueError, match='^thresholds'):
        segment_hsv(image, {'sat_max': 0.2})
    with pytest.raises(ValueError, match='^images'):
        grid_search_hsv([], [])
    with pytest.raises(ValueError, match='^masks'):
        grid_search_hsv([image], [truth, truth])
    with pytest.raises(ValueError, match=r'^masks\[0\]'):
        grid_search_hsv([image], [truth[:-1]])
    with pytest.raises(ValueError, match='^hue_bins'):
        grid_search_hsv([image], [truth], hue_bins=1)
    assert threshold_hsv(rgb_to_hsv(image), HSVThresholds()).shape == truth.shape
