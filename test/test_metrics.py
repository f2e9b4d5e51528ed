"""Tests for the segmentation and count metrics against hand-computed cases."""

import math

from flower_seg_ros.core.metrics import (
    Confusion, confusion, count_errors, DATASET_METHOD, f1_score, segmentation_scores,
    SegmentationAccumulator)
import numpy as np
import pytest


def masks_3x4():
    pred = np.array([[1, 1, 0, 0],
                     [1, 0, 0, 1],
                     [0, 0, 0, 0]], bool)
    truth = np.array([[1, 0, 0, 0],
                      [1, 1, 0, 0],
                      [0, 0, 1, 0]], bool)
    return pred, truth


def test_confusion_hand_computed():
    pred, truth = masks_3x4()
    conf = confusion(pred, truth)
    # TP: (0,0), (1,0); FP: (0,1), (1,3); FN: (1,1), (2,2); TN: the other 6.
    assert conf == Confusion(tp=2, fp=2, fn=2, tn=6)
    assert conf.total == 12


def test_scores_hand_computed():
    scores = segmentation_scores(Confusion(tp=2, fp=2, fn=2, tn=6))
    assert scores['iou'] == pytest.approx(2 / 6)
    assert scores['f1'] == pytest.approx(4 / 8)
    assert scores['recall'] == pytest.approx(2 / 4)
    assert scores['precision'] == pytest.approx(2 / 4)
    scores = segmentation_scores(Confusion(tp=6, fp=2, fn=4, tn=100))
    assert scores['iou'] == pytest.approx(6 / 12)
    assert scores['f1'] == pytest.approx(12 / 18)
    assert scores['recall'] == pytest.approx(6 / 10)
    assert scores['precision'] == pytest.approx(6 / 8)
    # F1 is the harmonic mean of recall and precision.
    r, p = scores['recall'], scores['precision']
    assert scores['f1'] == pytest.approx(2 * r * p / (r + p))


def test_zero_denominators():
    perfect_empty = segmentation_scores(Confusion(tn=50))
    assert perfect_empty == {'iou': 1.0, 'f1': 1.0, 'recall': 1.0, 'precision': 1.0}
    missed = segmentation_scores(Confusion(fn=5, tn=45))  # nothing predicted, flowers missed
    assert missed == {'iou': 0.0, 'f1': 0.0, 'recall': 0.0, 'precision': 0.0}
    false_alarm = segmentation_scores(Confusion(fp=5, tn=45))  # no flowers, some predicted
    assert false_alarm == {'iou': 0.0, 'f1': 0.0, 'recall': 0.0, 'precision': 0.0}


def test_one_f1_for_numbers_and_arrays_with_the_same_zero_denominator():
    cases = [(2, 2, 2), (6, 2, 4), (0, 0, 0), (0, 5, 0), (0, 0, 5), (3, 0, 0)]
    for tp, fp, fn in cases:
        assert f1_score(tp, fp, fn) == segmentation_scores(Confusion(tp, fp, fn))['f1']
    tp, fp, fn = (np.array([[c[k] for c in cases]]) for k in range(3))
    assert f1_score(tp, fp, fn).tolist() == [[f1_score(*c) for c in cases]]
    assert f1_score(0, 0, 0) == 1.0                          # nothing to find, nothing found


def test_confusion_addition():
    a = Confusion(1, 2, 3, 4)
    b = Confusion(10, 20, 30, 40)
    assert a + b == Confusion(11, 22, 33, 44)
    assert sum([a, b]) == Confusion(11, 22, 33, 44)


def test_dataset_scores_use_summed_counts_not_mean():
    acc = SegmentationAccumulator()
    # Image A: small flower, perfectly found. Image B: large flower, half found.
    truth_a = np.zeros((10, 10), bool)
    truth_a[0, 0] = True
    acc.add(truth_a.copy(), truth_a, name='a')
    truth_b = np.zeros((10, 10), bool)
    truth_b[:4, :10] = True
    pred_b = np.zeros((10, 10), bool)
    pred_b[:2, :10] = True
    conf_b = acc.add(pred_b, truth_b, name='b')
    assert conf_b == Confusion(tp=20, fp=0, fn=20, tn=60)
    assert acc.total == Confusion(tp=21, fp=0, fn=20, tn=159)
    ds = acc.dataset_scores()
    assert ds['recall'] == pytest.approx(21 / 41)
    assert ds['iou'] == pytest.approx(21 / 41)
    assert ds['f1'] == pytest.approx(42 / 62)
    assert ds['precision'] == 1.0
    mean = acc.mean_image_scores()
    assert mean['recall'] == pytest.approx((1.0 + 0.5) / 2)
    summary = acc.summary()
    assert summary['dataset_method'] == DATASET_METHOD
    assert 'summed TP/FP/FN' in summary['dataset_method']
    assert summary['dataset_counts'] == {'tp': 21, 'fp': 0, 'fn': 20, 'tn': 159}
    assert [row['name'] for row in summary['per_image']] == ['a', 'b']
    assert summary['per_image'][1]['recall'] == pytest.approx(0.5)
    report = acc.format_report()
    assert 'summed TP/FP/FN' in report
    assert ' 51.2%' in report  # dataset recall 21/41


def test_accumulator_empty_raises():
    with pytest.raises(ValueError, match='^accumulator'):
        SegmentationAccumulator().dataset_scores()


def test_confusion_rejects_bad_inputs():
    pred, truth = masks_3x4()
    with pytest.raises(ValueError, match='^truth'):
        confusion(pred, truth[:2])
    with pytest.raises(ValueError, match='^pred'):
        confusion(np.full((3, 4), 7, np.uint8), truth)
    with pytest.raises(ValueError, match='^tp'):
        Confusion(tp=-1)
    with pytest.raises(ValueError, match='^conf'):
        segmentation_scores((1, 2, 3, 4))


def test_confusion_accepts_255_masks():
    pred, truth = masks_3x4()
    assert confusion(pred.astype(np.uint8) * 255, truth.astype(np.uint8)) == confusion(pred, truth)


def test_count_errors_hand_computed():
    errors = count_errors([12, 8, 5, 0], [10, 10, 5, 4])
    assert errors.abs_errors == (2, 2, 0, 4)
    assert errors.mae == pytest.approx(2.0)
    assert errors.mape == pytest.approx((20.0 + 20.0 + 0.0 + 100.0) / 4)
    assert errors.mape_images == 4 and errors.mape_excluded == 0


def test_mape_leaves_out_zero_true_counts():
    errors = count_errors([3, 11, 0], [0, 10, 0])
    assert errors.abs_errors == (3, 1, 0)
    assert errors.mae == pytest.approx(4 / 3)  # zero-count images still count in the MAE
    assert errors.mape == pytest.approx(10.0)
    assert errors.mape_images == 1 and errors.mape_excluded == 2
    all_zero = count_errors([1, 0], [0, 0])
    assert math.isnan(all_zero.mape)
    assert all_zero.mae == pytest.approx(0.5)


@pytest.mark.parametrize('predicted,true,name', [
    ([1, 2], [1], 'predicted'), ([1.5], [1], 'predicted'), ([1], [-1], 'true'),
    ([], [], 'true'), ('12', [1, 2], 'predicted'), (5, [5], 'predicted')])
def test_count_errors_bad_inputs(predicted, true, name):
    with pytest.raises(ValueError, match=f'^{name}'):
        count_errors(predicted, true)
