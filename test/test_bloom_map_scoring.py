"""Scoring a bloom map against the simulator's truth, on known squares and landmarks."""

import numpy as np
import pytest


def test_region_blossoms_majority_and_merges_on_known_squares():
    from flower_seg_ros.core.bloom_map.scoring import region_blossoms
    instances = np.zeros((40, 40), np.int32)
    instances[0:10, 0:10] = 1      # blossom 0, 100 px
    instances[0:10, 10:20] = 2     # blossom 1, 100 px
    instances[20:30, 0:10] = 3     # blossom 2, 100 px
    labels = np.zeros_like(instances)
    labels[0:10, 0:14] = 1         # all of blossom 0 and 40 px of blossom 1: merged
    labels[0:10, 14:20] = 2        # the other 60 px of blossom 1
    labels[30:40, 30:40] = 3       # no blossom
    labels[20:22, 0:10] = 4        # 20 px of blossom 2: below min_pixels
    blossom, covers = region_blossoms(labels, instances, min_pixels=30)
    assert blossom.tolist() == [0, 1, -1, 2]
    assert covers.tolist() == [2, 1, 0, 0]
    empty, none = region_blossoms(np.zeros((5, 5), int), np.ones((5, 5), int))
    assert empty.shape == none.shape == (0,)
    with pytest.raises(ValueError, match='^labels'):
        region_blossoms(labels, instances[:10])


def test_truth_split_gives_one_region_per_kept_blossom():
    from flower_seg_ros.core.bloom_map.scoring import truth_split
    instances = np.zeros((40, 60), np.int32)
    instances[0:10, 0:10] = 1      # blossom 0
    instances[0:10, 10:20] = 2     # blossom 1, touching 0: one region in the mask
    instances[20:30, 0:10] = 3     # blossom 2: not kept (occluded)
    instances[20:30, 30:40] = 4    # blossom 3, cut in two by a leaf (column 35)
    mask = instances > 0
    mask[10, 0:20] = True          # a halo under blossoms 0 and 1: 10 px to each
    mask[30, 0:10] = True          # ... and under blossom 2: left out with it
    mask[:, 35] = False
    mask[30:40, 50:60] = True      # 100 px on no blossom: a region of its own
    mask[0:3, 40:45] = True        # 15 px on no blossom: below min_area
    count = truth_split(mask, instances, [True, True, False, True], min_area=30)
    assert count.count == 4
    # Blossoms 0 and 1 with their halves of the halo; both halves of 3, one flower; the stray
    # region.
    assert sorted(count.areas.tolist()) == [90, 100, 110, 110]
    assert (count.labels[20:31, 0:10] == 0).all()
    assert len(np.unique(count.labels[0:11, 0:10])) == 1
    assert count.labels.dtype == np.int32 and count.labels.max() == 4
    none = truth_split(np.zeros((5, 5), bool), np.zeros((5, 5), np.int32), [])
    assert none.count == 0
    with pytest.raises(ValueError, match='^mask'):
        truth_split(mask[:10], instances, [True] * 4)


def test_count_errors_sparse_and_dense_thirds():
    from flower_seg_ros.core.bloom_map.scoring import count_errors
    truth = [10, 20, 30, 40, 50, 60, 0]
    # The two sparsest trees counted 50 % over, the two densest 10 % under; the empty tree
    # is in neither third.
    counts = [15, 30, 30, 40, 45, 54, 3]
    out = count_errors(counts, truth)
    assert out['sparse_error'] == pytest.approx(50.0)
    assert out['dense_error'] == pytest.approx(-10.0)
    assert out['total'] == pytest.approx(100 * 217 / 210)
    assert np.isnan(count_errors([1, 2], [1, 2])['sparse_error'])


def test_count_budget_adds_up_to_the_count():
    from flower_seg_ros.core.bloom_map.scoring import count_budget
    visible = [True, True, True, False]
    # Landmark 0 and 1 are blossom 0 (1 the lighter: a second), 2 is blossom 3 (not visible:
    # hidden), 3 shows none (empty); blossoms 1 and 2 have no landmark (missed).
    observations = [(0, 0), (0, 0), (1, 0), (1, -1), (1, 0), (2, 3), (3, -1), (3, -1), (3, 2)]
    landmarks, weights = [0, 1, 2, 3], [1.0, 0.5, 1.0, 0.25]
    out = count_budget(observations, landmarks, weights, visible)
    assert out['own'] == pytest.approx(100 / 3)
    assert out['second'] == pytest.approx(50 / 3)
    assert out['hidden'] == pytest.approx(100 / 3)
    assert out['empty'] == pytest.approx(25 / 3)
    assert out['missed'] == pytest.approx(200 / 3)
    assert sum(out[k] for k in ('own', 'second', 'hidden', 'empty')) == pytest.approx(
        100 * sum(weights) / 3)
    # The heavier landmark of a blossom is its own, whichever came first.
    swapped = count_budget(observations, landmarks, [0.5, 1.0, 1.0, 0.25], visible)
    assert swapped['own'] == pytest.approx(100 / 3) and swapped['second'] == pytest.approx(
        50 / 3)
    with pytest.raises(ValueError, match='^weights'):
        count_budget(observations, landmarks, weights[:2], visible)


def test_identity_matches_twice_lost_and_found():
    from flower_seg_ros.core.bloom_map.scoring import identity_matches
    blossoms = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [2.0, 0.0, 1.0], [3.0, 0.0, 1.0]])
    blossom_tree = np.array([0, 0, 1, 1])
    # Blossom 0 has two landmarks (0 and 1); blossom 2 one (2), on the wrong tree; blossom 3
    # was detected once, into blossom 2's landmark, so it has none.
    observations = [(0, 0), (0, 0), (1, 0), (2, 2), (2, 2), (2, 3)]
    landmarks = {0: blossoms[0] + [0.01, 0, 0], 1: blossoms[0] - 0.03, 2: blossoms[2]}
    landmark_tree = {0: 0, 1: 0, 2: 0}
    out = identity_matches(observations, landmarks, landmark_tree, blossoms, blossom_tree,
                           visible=[True, True, True, False])
    assert out['claimed'] == 2
    assert out['twice'] == pytest.approx(50.0)
    assert out['lost'] == pytest.approx(100 / 3)      # 3 of the detected 0, 2, 3
    assert out['swapped'] == pytest.approx(100 / 6)
    assert out['right_tree'] == pytest.approx(50.0)
    assert out['median_error'] == pytest.approx(0.005)
    assert out['found'] == pytest.approx(200 / 3)     # 0 and 2 of the visible 0, 1, 2
    assert 'found' not in identity_matches(observations, landmarks, landmark_tree, blossoms,
                                           blossom_tree)
