"""How well a bloom map counts: per-tree errors, and landmarks scored by the true blossoms.

Used by ``flower-seg bench-map`` against the truth of a simulated row
(:mod:`flower_seg_ros.core.synthetic.row`).
"""

import numpy as np


def count_errors(counts, truth):
    """Return per-tree count errors of ``counts`` against ``truth`` (same tree order).

    ``mape``: mean of ``|count - truth| / truth`` over the trees with ``truth > 0``, percent;
    ``r2``: coefficient of determination of the counts as predictions of the truth (1 is
    perfect, 0 is no better than the mean; NaN when the truth does not vary);
    ``total``: sum of the counts over the sum of the truth, percent; ``sparse_error`` and
    ``dense_error``: the mean signed ``(count - truth) / truth``, percent, over the third of the
    trees with the least truth and over the third with the most (of those with ``truth > 0``;
    NaN with fewer than three): whether the counts lean with the trees' bloom.
    """
    counts = np.asarray(counts, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if counts.shape != truth.shape:
        raise ValueError(f'counts: {counts.shape} trees, truth {truth.shape}')
    some = truth > 0
    mape = float(np.mean(np.abs(counts[some] - truth[some]) / truth[some]) * 100) \
        if some.any() else float('nan')
    spread = float(np.sum((truth - truth.mean()) ** 2))
    r2 = 1.0 - float(np.sum((counts - truth) ** 2)) / spread if spread > 0 else float('nan')
    total = float(counts.sum() / truth.sum() * 100) if truth.sum() > 0 else float('nan')
    out = {'mape': mape, 'r2': r2, 'total': total, 'sparse_error': float('nan'),
           'dense_error': float('nan')}
    third = int(np.count_nonzero(some)) // 3
    if third:
        signed = (counts[some] - truth[some]) / truth[some] * 100
        order = np.argsort(truth[some], kind='stable')
        out['sparse_error'] = float(np.mean(signed[order[:third]]))
        out['dense_error'] = float(np.mean(signed[order[-third:]]))
    return out


def region_blossoms(labels, instances, min_pixels=30):
    """Return the true blossom each counted region shows, and how many blossoms it covers.

    ``labels``: int H×W, 0 = background, ``k`` = the pixels of counted region ``k`` (``1..n``,
    :func:`~flower_seg_ros.core.counting.count_flowers`' labels); ``instances``: int H×W truth
    of the same shape, 0 = no blossom, ``b + 1`` = blossom ``b`` (a simulated row's frame).
    Returns ``(blossom, covers)``, two (n,) int arrays: the blossom most of region ``k``'s
    pixels show (-1 where they show none), and the number of blossoms with at least
    ``min_pixels`` pixels in it (2 or more: touching blossoms counted as one).
    """
    labels = np.asarray(labels)
    instances = np.asarray(instances)
    if labels.shape != instances.shape:
        raise ValueError(f'labels: shape {labels.shape}, instances {instances.shape}')
    n = int(labels.max()) if labels.size else 0
    blossom = np.full(n, -1, dtype=np.int64)
    covers = np.zeros(n, dtype=np.int64)
    both = (labels > 0) & (instances > 0)
    if n == 0 or not both.any():
        return blossom, covers
    pairs, pixels = np.unique(np.stack([labels[both], instances[both]]).astype(np.int64),
                              axis=1, return_counts=True)
    region, shown = pairs[0] - 1, pairs[1] - 1
    np.add.at(covers, region[pixels >= min_pixels], 1)
    # The pair with the most pixels of each region last: its blossom is the region's.
    order = np.lexsort((pixels, region))
    last = np.r_[region[order][1:] != region[order][:-1], True]
    blossom[region[order][last]] = shown[order][last]
    return blossom, covers


def truth_split(mask, instances, keep, min_area=30):
    """Return the flowers of ``mask`` split by the truth, a ``FlowerCount``.

    What a perfect separation of touching flowers would make of a segmenter's mask
    (:class:`~flower_seg_ros.core.counting.FlowerCount`, as the counting returns it). Each
    8-connected region of ``mask`` that shows blossoms (``instances`` holds ``b + 1`` on the
    pixels of blossom ``b``) is divided among them, every pixel to the nearest blossom pixel
    of the region (a mask reaches a little past its blossoms); a blossom's part is one flower
    when ``keep[b]`` (e.g. the visible blossoms) and is left out when not. A region that
    shows no blossom stays whole, as the segmenter counts it. Parts of fewer than
    ``min_area`` pixels are left out, as the counting leaves them.
    """
    from flower_seg_ros.core.counting import describe_labels
    from scipy import ndimage

    mask = np.asarray(mask, dtype=bool)
    instances = np.asarray(instances)
    if mask.shape != instances.shape:
        raise ValueError(f'mask: shape {mask.shape}, instances {instances.shape}')
    keep = np.r_[False, np.asarray(keep, dtype=bool)]
    regions, _ = ndimage.label(mask, structure=np.ones((3, 3), bool))
    shown = mask & (instances > 0)
    labels = np.zeros(mask.shape, dtype=np.int64)
    if shown.any():
        # The nearest blossom pixel of the mask, taken where it lies in the same region.
        _, (rows, cols) = ndimage.distance_transform_edt(~shown, return_indices=True)
        same = mask & (regions[rows, cols] == regions)
        labels[same] = instances[rows[same], cols[same]]
        labels[~keep[labels]] = 0
        mask = mask & ~same
    # Regions (or what is left of them) that show no blossom: one flower each.
    labels = np.where(mask, regions + int(instances.max()) + 1, labels)
    values, dense = np.unique(labels, return_inverse=True)
    dense = dense.reshape(labels.shape) + (1 if values[0] != 0 else 0)
    areas = np.bincount(dense.ravel())
    big = areas >= min_area
    big[0] = False
    lut = np.zeros(len(areas), dtype=np.int32)
    lut[big] = np.arange(1, int(big.sum()) + 1, dtype=np.int32)
    return describe_labels(lut[dense])


def count_budget(observations, landmarks, weights, visible):
    """Return where a map's count comes from, as percentages of the visible truth.

    ``observations``: (landmark index, blossom id) of every detection the map took, the blossom
    -1 where the detection shows none (:func:`region_blossoms`); ``landmarks``: the counted
    landmarks' indices and ``weights`` their weights in the count, in the same order;
    ``visible``: bool per blossom. A landmark is the blossom most of its detections show (-1:
    none). Its weight goes to ``own`` when it is the heaviest landmark of a visible blossom (the
    first, in order, among equals), to ``second`` for a visible blossom's other landmarks, to
    ``hidden`` for a blossom that is not visible (too occluded to be in the truth), to
    ``empty`` for none. The four add up to the count (the sum of ``weights``); ``missed``: the
    visible blossoms with no landmark. All are percentages of the visible blossoms.
    """
    visible = np.asarray(visible, dtype=bool)
    weights = np.asarray(weights, dtype=np.float64)
    landmarks = [int(landmark) for landmark in landmarks]
    if len(weights) != len(landmarks):
        raise ValueError(f'weights: {len(weights)} for {len(landmarks)} landmarks')
    seen = {}
    for landmark, blossom in observations:
        seen.setdefault(int(landmark), []).append(int(blossom))
    budget = dict.fromkeys(('own', 'second', 'hidden', 'empty'), 0.0)
    heaviest = {}   # visible blossom -> the weight of its heaviest landmark
    for landmark, weight in zip(landmarks, weights):
        values, counts = np.unique(seen.get(landmark, [-1]), return_counts=True)
        blossom = int(values[counts.argmax()])
        if blossom < 0:
            budget['empty'] += weight
        elif not visible[blossom]:
            budget['hidden'] += weight
        else:
            budget['second'] += weight
            heaviest[blossom] = max(weight, heaviest.get(blossom, weight))
    own = sum(heaviest.values())
    budget['own'], budget['second'] = own, budget['second'] - own
    truth = max(1, int(np.count_nonzero(visible)))
    out = {key: 100.0 * value / truth for key, value in budget.items()}
    out['missed'] = 100.0 * (int(np.count_nonzero(visible)) - len(heaviest)) / truth
    return out


def identity_matches(observations, landmarks, landmark_tree, blossoms, blossom_tree,
                     visible=None):
    """Score a map whose detections' true blossoms are known.

    The detections are ideal ones, or the network's with each region's blossom
    (:func:`region_blossoms`).

    ``observations``: (landmark index, blossom id) of every detection the map took;
    ``landmarks``: index -> (3,) position and ``landmark_tree``: index -> tree, for the
    counted landmarks. A landmark *is* the blossom most of its detections came from. ``twice``:
    landmarks that are a blossom another landmark is already, percent of the blossoms that
    have a landmark (flowers counted twice); ``lost``: blossoms detected but no landmark's,
    percent of the blossoms detected (flowers merged into a neighbour's landmark);
    ``swapped``: detections that went to a landmark of another blossom, percent of all.
    ``right_tree``: of the blossoms with a landmark, the percentage whose (first) landmark is
    on their tree; ``median_error``: the median distance (m) from them to it. With
    ``visible`` (bool, one per blossom), ``found``: the percentage of the visible blossoms that
    have a landmark.
    """
    held = {}
    detected = set()
    for landmark, blossom in observations:
        detected.add(blossom)
        if landmark in landmarks:
            held.setdefault(landmark, []).append(blossom)
    out = {'claimed': 0, 'twice': float('nan'), 'lost': float('nan'),
           'swapped': float('nan'), 'right_tree': float('nan'), 'median_error': float('nan')}
    if visible is not None:
        out['found'] = 0.0
    if not held:
        return out
    own, swapped, total = {}, 0, 0
    for landmark, blossoms_seen in held.items():
        values, counts = np.unique(blossoms_seen, return_counts=True)
        blossom = int(values[counts.argmax()])
        own.setdefault(blossom, []).append(landmark)
        swapped += len(blossoms_seen) - int(counts.max())
        total += len(blossoms_seen)
    out['claimed'] = len(own)
    out['twice'] = 100.0 * sum(len(v) - 1 for v in own.values()) / len(own)
    out['lost'] = 100.0 * len(detected - set(own)) / max(1, len(detected))
    out['swapped'] = 100.0 * swapped / max(1, total)
    right, errors = [], []
    for blossom, its in own.items():
        first = its[0]
        right.append(landmark_tree[first] == blossom_tree[blossom])
        errors.append(float(np.linalg.norm(np.asarray(landmarks[first]) - blossoms[blossom])))
    out['right_tree'] = 100.0 * float(np.mean(right))
    out['median_error'] = float(np.median(errors))
    if visible is not None:
        visible = np.asarray(visible, dtype=bool)
        owned = np.fromiter(own, dtype=np.int64)
        out['found'] = 100.0 * int(np.count_nonzero(visible[owned])) / max(
            1, int(np.count_nonzero(visible)))
    return out
