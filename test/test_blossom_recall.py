"""Recall per blossom size and brightness, on known shapes."""

import math

import cv2
from flower_seg_ros.core.blossom_recall import BlossomRecall, describe_blossoms
import numpy as np
import pytest


def _scene():
    """Three discs on a dark image: small and dim, middle and bright, large and sunlit."""
    image = np.full((120, 200, 3), 40, np.uint8)
    truth = np.zeros((120, 200), np.uint8)
    for (x, y), r, v in (((20, 20), 3, 140), ((70, 60), 8, 210), ((150, 60), 20, 250)):
        cv2.circle(truth, (x, y), r, 1, -1)
        cv2.circle(image, (x, y), r, (v, v, v - 20), -1)
    return image, truth.astype(bool)


def test_each_disc_is_one_blossom_with_its_diameter_and_brightness():
    image, truth = _scene()
    blossoms = sorted(describe_blossoms(truth, np.zeros_like(truth), image),
                      key=lambda b: b['pixels'])
    assert [round(b['brightness']) for b in blossoms] == [140, 210, 250]
    for b, radius in zip(blossoms, (3, 8, 20)):
        assert b['diameter'] == pytest.approx(2 * radius, rel=0.12)
        assert b['marked'] == 0


def test_a_half_marked_blossom_is_found_and_a_missed_one_is_not():
    image, truth = _scene()
    pred = truth.copy()
    pred[:, :70] = False          # the small disc missed, the middle one half marked
    recall = BlossomRecall()
    assert recall.add(truth, pred, image) == 3
    rows = {row['bin']: row for row in recall.table('diameter')}
    assert rows['0-10 px']['blossoms'] == 1 and rows['0-10 px']['found'] == 0
    assert rows['10-20 px']['found'] == 1                  # half of it: >= min_cover 0.5
    assert rows['10-20 px']['pixel_recall'] == pytest.approx(0.5, abs=0.07)
    assert rows['30-50 px']['object_recall'] == 1.0
    assert math.isnan(rows['20-30 px']['object_recall'])   # empty bin
    by_light = {row['bin']: row for row in recall.table('brightness')}
    assert by_light['0-150']['found'] == 0 and by_light['230-256']['found'] == 1
    text = recall.format_tables()
    assert '0-10 px' in text and 'found: at least 50 %' in text


def test_unlabelled_pixels_are_left_out():
    image, truth = _scene()
    valid = np.ones_like(truth)
    valid[:, 100:] = False        # the large disc is unlabelled
    blossoms = describe_blossoms(truth, truth, image, valid)
    assert len(blossoms) == 2 and max(b['diameter'] for b in blossoms) < 20


def test_bad_input_is_refused_with_the_name():
    image, truth = _scene()
    with pytest.raises(ValueError, match='pred'):
        describe_blossoms(truth, truth[:10], image)
    with pytest.raises(ValueError, match='image'):
        describe_blossoms(truth, truth, image[..., 0])
    with pytest.raises(ValueError, match='by'):
        BlossomRecall().table('colour')


def test_labelled_polygons_that_touch_stay_separate_blossoms():
    image, truth = _scene()
    left, right = np.zeros_like(truth), np.zeros_like(truth)
    left[50:70, 130:150] = True
    right[50:70, 150:170] = True          # touching squares: one component, two labels
    blossoms = describe_blossoms([left, right], left, image)
    assert [b['marked'] for b in blossoms] == [400, 0]
    assert describe_blossoms([], left, image) == []


def square(top, left, size=10, shape=(40, 60)):
    mask = np.zeros(shape, bool)
    mask[top:top + size, left:left + size] = True
    return mask


def test_blossom_separation_on_known_squares():
    from flower_seg_ros.core.blossom_recall import blossom_separation
    blossoms = [square(0, 0), square(0, 10),      # two touching blossoms, counted as one
                square(20, 0),                    # alone
                square(20, 20),                   # cut in half by the counting
                square(20, 40),                   # a region covers 20 % of it: missed
                square(0, 40)]                    # not marked at all
    labels = np.zeros((40, 60), np.int32)
    labels[0:10, 0:20] = 1
    labels[20:30, 0:10] = 2
    labels[20:30, 20:25] = 3
    labels[20:30, 25:30] = 4
    labels[20:22, 40:50] = 5
    assert blossom_separation(labels, blossoms) == {
        'blossoms': 6, 'alone': 1, 'merged': 2, 'split': 1, 'missed': 2}
    # A region must cover min_cover of a blossom to hold it: at 0.6 the halves hold nothing.
    assert blossom_separation(labels, blossoms, min_cover=0.6)['missed'] == 3
    # An unlabelled neighbour in the same region does not make a labelled blossom merged.
    assert blossom_separation(labels, blossoms[:1])['alone'] == 1
    # The same blossoms as an instance image (they do not overlap): the same tally.
    instances = np.zeros((40, 60), np.int32)
    for k, blossom in enumerate(blossoms, start=1):
        instances[blossom] = 7 * k                    # ids need not be consecutive
    assert blossom_separation(labels, instances) == blossom_separation(labels, blossoms)
    assert blossom_separation(labels, np.zeros_like(instances))['blossoms'] == 0
    with pytest.raises(ValueError, match='^blossoms'):
        blossom_separation(labels, instances[:10])
    assert blossom_separation(labels, []) == {
        'blossoms': 0, 'alone': 0, 'merged': 0, 'split': 0, 'missed': 0}
    with pytest.raises(ValueError, match='^labels'):
        blossom_separation(labels > 0, blossoms)
    with pytest.raises(ValueError, match='^min_cover'):
        blossom_separation(labels, blossoms, min_cover=0)
    with pytest.raises(ValueError, match='^blossoms'):
        blossom_separation(labels, [square(0, 0, shape=(10, 10))])
