"""How well a bloom map counts: per-tree errors and landmark-to-blossom matches.

Used by ``flower-seg bench-map`` against the truth of a simulated row
(:mod:`flower_seg_ros.core.synthetic.row`).
"""

import numpy as np
from scipy.spatial import cKDTree


def count_errors(counts, truth):
    """Return per-tree count errors of ``counts`` against ``truth`` (same tree order).

    ``mape``: mean of ``|count - truth| / truth`` over the trees with ``truth > 0``, percent;
    ``r2``: coefficient of determination of the counts as predictions of the truth (1 is
    perfect, 0 is no better than the mean; NaN when the truth does not vary);
    ``total``: sum of the counts over the sum of the truth, percent.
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
    return {'mape': mape, 'r2': r2, 'total': total}


def landmark_matches(landmarks, landmark_tree, blossoms, blossom_tree, radius=0.1):
    """Match landmarks to the true blossoms; return the rates a user cares about.

    Each landmark goes to its nearest blossom within ``radius`` metres. ``duplicates``: the
    landmarks that claim a blossom another landmark (nearer to it) claims already, as a
    percentage of the blossoms claimed: flowers counted twice. ``unmatched``: landmarks near
    no blossom (percent of the landmarks). ``right_tree``: of the claimed blossoms, the
    percentage whose landmark is on the blossom's tree. ``median_error``: the median distance
    (m) from a claimed blossom to its nearest landmark.
    """
    landmarks = np.asarray(landmarks, dtype=np.float64).reshape(-1, 3)
    blossoms = np.asarray(blossoms, dtype=np.float64).reshape(-1, 3)
    out = {'landmarks': len(landmarks), 'claimed': 0, 'duplicates': float('nan'),
           'unmatched': float('nan'), 'right_tree': float('nan'),
           'median_error': float('nan')}
    if len(landmarks) == 0 or len(blossoms) == 0:
        return out
    distance, nearest = cKDTree(blossoms).query(landmarks, distance_upper_bound=radius)
    near = np.isfinite(distance)
    claims = nearest[near]
    order = np.argsort(distance[near], kind='stable')
    claimed, first = np.unique(claims[order], return_index=True)
    best = np.flatnonzero(near)[order[first]]        # the nearest landmark of each blossom
    out['claimed'] = int(len(claimed))
    out['duplicates'] = 100.0 * (int(near.sum()) - len(claimed)) / max(1, len(claimed))
    out['unmatched'] = 100.0 * int((~near).sum()) / len(landmarks)
    out['right_tree'] = 100.0 * float(np.mean(np.asarray(landmark_tree)[best]
                                              == np.asarray(blossom_tree)[claimed]))
    out['median_error'] = float(np.median(distance[best]))
    return out


def identity_matches(observations, landmarks, landmark_tree, blossoms, blossom_tree):
    """Score a map whose detections' true blossoms are known (ideal detections).

    ``observations``: (landmark index, blossom id) of every detection the map took;
    ``landmarks``: index -> (3,) position and ``landmark_tree``: index -> tree, for the
    counted landmarks. A landmark *is* the blossom most of its detections came from. ``twice``:
    landmarks that are a blossom another landmark is already, percent of the blossoms that
    have a landmark (flowers counted twice); ``lost``: blossoms detected but no landmark's,
    percent of the blossoms detected (flowers merged into a neighbour's landmark);
    ``swapped``: detections that went to a landmark of another blossom, percent of all.
    ``right_tree``: of the blossoms with a landmark, the percentage whose (first) landmark is
    on their tree; ``median_error``: the median distance (m) from them to it.
    """
    held = {}
    detected = set()
    for landmark, blossom in observations:
        detected.add(blossom)
        if landmark in landmarks:
            held.setdefault(landmark, []).append(blossom)
    out = {'claimed': 0, 'twice': float('nan'), 'lost': float('nan'),
           'swapped': float('nan'), 'right_tree': float('nan'), 'median_error': float('nan')}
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
    return out
