"""Tests for flower counting on known instance layouts."""

from flower_seg_ros.core.counting import count_flowers, FlowerCount, instance_means, \
    pixel_box
import numpy as np
import pytest


def disc_mask(shape, discs):
    """Draw filled discs ``(row, col, radius)`` into a bool mask."""
    rows, cols = np.ogrid[:shape[0], :shape[1]]
    mask = np.zeros(shape, dtype=bool)
    for r, c, rad in discs:
        mask |= (rows - r) ** 2 + (cols - c) ** 2 <= rad ** 2
    return mask


def test_empty_mask_counts_zero():
    result = count_flowers(np.zeros((50, 60), bool))
    assert isinstance(result, FlowerCount)
    assert result.count == 0 and result.instances == ()
    assert result.labels.shape == (50, 60) and result.labels.dtype == np.int32
    assert not result.labels.any()


def test_n_separate_discs():
    discs = [(20, 20, 8), (20, 70, 10), (60, 30, 6), (70, 90, 12), (110, 50, 9)]
    mask = disc_mask((130, 120), discs)
    result = count_flowers(mask, min_area=30)
    assert result.count == 5
    assert result.labels.max() == 5
    found = sorted((round(i.centroid[0]), round(i.centroid[1])) for i in result.instances)
    assert found == sorted((r, c) for r, c, _ in discs)
    for inst in result.instances:
        r, c, rad = min(discs, key=lambda d: (d[0] - inst.centroid[0]) ** 2
                        + (d[1] - inst.centroid[1]) ** 2)
        assert inst.area == int(disc_mask((130, 120), [(r, c, rad)]).sum())
        assert inst.bbox == (r - rad, c - rad, r + rad + 1, c + rad + 1)
    np.testing.assert_array_equal(result.labels > 0, mask)


def test_labels_match_instances():
    mask = disc_mask((80, 80), [(20, 20, 7), (55, 55, 9)])
    result = count_flowers(mask, min_area=10)
    for i, inst in enumerate(result.instances, start=1):
        ys, xs = np.nonzero(result.labels == i)
        assert inst.area == ys.size
        assert inst.centroid == pytest.approx((ys.mean(), xs.mean()))
        assert inst.bbox == (ys.min(), xs.min(), ys.max() + 1, xs.max() + 1)
    np.testing.assert_array_equal(result.areas, [i.area for i in result.instances])
    assert result.centroids.shape == (2, 2)


def test_pixel_box_is_centred_on_the_pixels_it_covers():
    # A one-pixel flower at (row 3, col 5) is centred on that pixel, 1 x 1.
    assert pixel_box((3, 5, 4, 6)) == ((5.0, 3.0), (1.0, 1.0))
    # A 2-row x 3-column block at rows 0-1, columns 0-2: its centroid is the box centre.
    mask = np.zeros((6, 8), bool)
    mask[0:2, 0:3] = True
    (inst,) = count_flowers(mask, min_area=1).instances
    assert pixel_box(inst.bbox) == ((inst.centroid[1], inst.centroid[0]), (3.0, 2.0))


def test_hand_computed_small_components():
    mask = np.zeros((6, 8), bool)
    mask[0:2, 0:3] = True          # area 6, centroid (0.5, 1)
    mask[4, 6] = mask[5, 7] = True  # diagonal pair: one component under 8-connectivity
    result = count_flowers(mask, min_area=1)
    assert result.count == 2
    a, b = result.instances
    assert (a.area, a.centroid, a.bbox) == (6, (0.5, 1.0), (0, 0, 2, 3))
    assert (b.area, b.centroid, b.bbox) == (2, (4.5, 6.5), (4, 6, 6, 8))


def test_tiny_specks_are_filtered():
    mask = disc_mask((100, 100), [(30, 30, 10), (70, 70, 10)])
    mask[5, 90] = True
    mask[90, 5:8] = True
    mask[50:53, 90:93] = True  # 9 pixels
    result = count_flowers(mask, min_area=30)
    assert result.count == 2
    assert not result.labels[5, 90] and not result.labels[90, 5:8].any()
    assert not result.labels[50:53, 90:93].any()
    assert count_flowers(mask, min_area=9).count == 3
    assert count_flowers(mask, min_area=1).count == 5


def test_max_area_drops_large_blobs():
    mask = disc_mask((120, 120), [(30, 30, 8), (80, 80, 30)])
    assert count_flowers(mask, min_area=10, max_area=500).count == 1
    assert count_flowers(mask, min_area=10).count == 2


def test_two_touching_discs_split_only_when_asked():
    mask = disc_mask((80, 120), [(40, 40, 15), (40, 68, 15)])  # overlap of 2 px
    assert count_flowers(mask, min_area=30).count == 1
    result = count_flowers(mask, min_area=30, split_touching=True)
    assert result.count == 2
    cols = sorted(i.centroid[1] for i in result.instances)
    assert cols[0] == pytest.approx(40, abs=1.5) and cols[1] == pytest.approx(68, abs=1.5)
    np.testing.assert_array_equal(result.labels > 0, mask)


def test_cluster_of_three_touching_discs():
    mask = disc_mask((120, 120), [(40, 40, 14), (40, 66, 14), (63, 53, 14)])
    assert count_flowers(mask).count == 1
    assert count_flowers(mask, split_touching=True).count == 3


def test_split_depth_decides_whether_a_small_blossom_on_a_large_one_is_its_own():
    # The small disc's distance peak rises about 1.5 px above the saddle to the large one.
    mask = disc_mask((60, 80), [(30, 25, 10), (30, 39, 5)])
    counts = [count_flowers(mask, min_area=10, split_touching=True, split_depth=depth).count
              for depth in (2.0, 1.0, 0.5)]
    assert counts == [1, 2, 2]
    assert count_flowers(mask, min_area=10, split_touching=True).count == 1   # default 2 px


def test_split_does_not_cut_single_round_or_elongated_flowers():
    rows, cols = np.ogrid[:100, :160]
    ellipse = ((rows - 50) / 15.0) ** 2 + ((cols - 80) / 40.0) ** 2 <= 1.0
    mask = ellipse | disc_mask((100, 160), [(20, 20, 10)])
    result = count_flowers(mask, min_area=30, split_touching=True)
    assert result.count == 2


def test_split_keeps_separate_discs_and_filters_specks():
    mask = disc_mask((100, 200), [(50, 30, 12), (50, 100, 12), (50, 124, 12)])
    mask[5, 5] = True
    result = count_flowers(mask, min_area=30, split_touching=True)
    assert result.count == 3
    one = int(disc_mask((100, 200), [(50, 30, 12)]).sum())
    assert np.all(np.abs(result.areas - one) <= 0.1 * one)
    assert result.labels.max() == 3 and not result.labels[5, 5]


def test_zero_one_and_uint8_masks_accepted():
    mask = disc_mask((40, 40), [(20, 20, 8)])
    assert count_flowers(mask.astype(np.uint8)).count == 1
    assert count_flowers(mask.astype(np.uint8) * 255).count == 1


@pytest.mark.parametrize('kwargs,name', [
    ({'min_area': 0}, 'min_area'), ({'min_area': 2.5}, 'min_area'),
    ({'max_area': 5, 'min_area': 10}, 'max_area'), ({'split_touching': 'yes'}, 'split_touching'),
    ({'split_depth': 0.0}, 'split_depth')])
def test_bad_parameters_raise(kwargs, name):
    with pytest.raises(ValueError, match=f'^{name}'):
        count_flowers(np.zeros((10, 10), bool), **kwargs)


@pytest.mark.parametrize('mask', [np.zeros((0, 4), bool), np.zeros((3, 4, 2), bool),
                                  np.full((4, 4), 3, np.uint8), 'mask'])
def test_bad_masks_raise(mask):
    with pytest.raises(ValueError, match='^mask'):
        count_flowers(mask)


def test_markers_divide_a_merged_region_among_the_flowers_it_holds():
    # Two discs joined by a bridge form one component; markers on each disc split it in two.
    yy, xx = np.mgrid[0:60, 0:120]
    left = (yy - 30) ** 2 + (xx - 30) ** 2 < 15 ** 2
    right = (yy - 30) ** 2 + (xx - 90) ** 2 < 15 ** 2
    bridge = (np.abs(yy - 30) <= 3) & (xx >= 30) & (xx <= 90)
    mask = left | right | bridge
    assert count_flowers(mask).count == 1
    markers = (((yy - 30) ** 2 + (xx - 30) ** 2 < 8 ** 2)
               | ((yy - 30) ** 2 + (xx - 90) ** 2 < 8 ** 2))
    result = count_flowers(mask, markers=markers)
    assert result.count == 2
    assert result.labels[30, 30] != result.labels[30, 90]
    assert (result.labels[mask] > 0).all() and (result.labels[~mask] == 0).all()
    assert sum(result.areas) == mask.sum()


def test_markers_smaller_than_min_area_or_single_do_not_split():
    yy, xx = np.mgrid[0:60, 0:120]
    mask = (np.abs(yy - 30) <= 12) & (xx >= 10) & (xx <= 110)
    one = (yy - 30) ** 2 + (xx - 30) ** 2 < 6 ** 2
    speck = (yy == 30) & (xx == 90)
    assert count_flowers(mask, markers=one | speck).count == 1
    # Components without any marker are still counted.
    other = (yy < 5) & (xx < 10)
    assert count_flowers(mask | other, markers=one).count == 2


def test_markers_argument_checks():
    mask = np.zeros((8, 8), bool)
    with pytest.raises(ValueError, match='^markers'):
        count_flowers(mask, markers=np.zeros((4, 4), bool))
    with pytest.raises(ValueError, match='^markers'):
        count_flowers(mask, markers=np.zeros((8, 8), bool), split_touching=True)


def test_instance_means_average_the_scores_of_each_instance():
    # Two discs of known size; the scores are 0.9 on the first, 0.2 or 0.6 (half each) on the
    # second, and 1 on the background (which must not count).
    mask = disc_mask((60, 80), [(20, 20, 6), (40, 60, 8)])
    result = count_flowers(mask, min_area=10)
    assert result.count == 2
    scores = np.ones((60, 80), np.float32)
    scores[result.labels == 1] = 0.9
    second = np.flatnonzero(result.labels.ravel() == 2)
    scores.ravel()[second[::2]] = 0.2
    scores.ravel()[second[1::2]] = 0.6
    expected_second = (0.2 * second[::2].size + 0.6 * second[1::2].size) / second.size
    means = instance_means(result, scores)
    assert means.dtype == np.float64 and means.shape == (2,)
    np.testing.assert_allclose(means, [0.9, expected_second], rtol=1e-6)
    assert instance_means(count_flowers(np.zeros((5, 5), bool)), np.ones((5, 5))).shape == (0,)
    with pytest.raises(ValueError, match='values'):
        instance_means(result, scores[:-1])
