"""The operating point by F1: where the flower score is cut, chosen on blossoms and on none.

The pipeline cuts the flower probability at τ0 (0.3) and its refinements at thresholds tied
to it, so the operating point is one number: the bias ``b`` added to the flower score
``m_F`` (:func:`~flower_seg_ros.core.training.evaluation.calibrate_flower_bias` adds it to the
classifier), which moves every threshold together. Calibrating ``b`` for a share of false
pixels on flowerless tiles alone keeps precision but says nothing of the blossoms it loses.
Here ``b`` is chosen by the pixel F1 of ``S > τ0`` on a **validation mix** with a realistic
blossom share, under a ceiling on the share of flowerless pixels it marks:

* :func:`validation_mix`: blossoms never trained on (FruitCount's held-out tile,
  ``via_val.json``) pasted onto flowerless tiles never trained on (``real_negatives/val``),
  lit as the recipe lights them (diffuse, sunlit, backlit; some against the sky), 8-40
  network px across, each tile kept only when its blossoms cover a share of it that real
  orchard photographs show (:data:`BLOSSOM_SHARE`);
* :func:`~flower_seg_ros.core.training.evaluation.flower_margins` (the calibration's):
  ``d = m_F - m_B`` of every pixel, one network pass per image, so any ``b`` is scored
  without running the network again (``S > τ0`` iff ``d + b > logit τ0``);
* :func:`operating_points`: precision, recall and F1 of ``S > τ0`` on the mix and the marked
  share of the flowerless tiles, for each ``b``; :func:`pipeline_operating_points`: the same
  for the masks of the whole pipeline (refinement included, as the node and ``segment``
  run it), each image scored once and its scores shifted by each ``b``;
  :func:`choose_operating_point`: the best F1 among the ``b`` whose flowerless share stays
  within ``max_flowerless``.

The pipeline's masks are what a user gets, so :func:`pipeline_operating_points` is the one
to choose by: at ``S > τ0`` the blurred outline of every small blossom counts against
precision, and the refinement is what removes it.
"""

from flower_seg_ros.core.metrics import Confusion, segmentation_scores
import numpy as np

#: Share of a photograph's pixels its blossoms cover in real orchards (the held-out orchard
#: photographs: 0.2-3.6 %), for the validation mix's tiles.
BLOSSOM_SHARE = (0.002, 0.036)
#: The validation mix's blossom diameters at network resolution, px (the recipe's 8-60 px,
#: capped where the real photographs' blossoms end).
MIX_DIAMETER = (8.0, 40.0)
#: Ceiling on the flowerless pixels marked at τ0 of a chosen operating point.
MAX_FLOWERLESS = 0.005


def validation_mix(tiles, cutouts, seed=0, count=60, scale=0.5, attempts=8):
    """Return ``(images, masks)``: ``count`` composites with a realistic blossom share.

    ``tiles`` are uint8 RGB flowerless photographs, ``cutouts`` a list of
    :class:`~flower_seg_ros.core.training.sources.Cutout`; the diameters are drawn at network
    resolution (:data:`MIX_DIAMETER`) and pasted at ``1 / scale`` of it, so that the images are
    scored at ``scale``. A composite whose blossom share falls outside
    :data:`BLOSSOM_SHARE` is drawn again (up to ``attempts`` times, then the tile is
    skipped). The same ``seed`` gives the same mix.
    """
    from flower_seg_ros.core.training.compositing import composite_blossoms

    if not len(tiles) or not len(cutouts):
        raise ValueError('validation_mix: needs flowerless tiles and blossom cut-outs')
    rng = np.random.default_rng([int(seed), 23])
    diameter = (MIX_DIAMETER[0] / scale, MIX_DIAMETER[1] / scale)
    images, masks = [], []
    order = rng.permutation(len(tiles))
    for k in range(count):
        tile = tiles[int(order[k % len(order)])]
        for _ in range(attempts):
            image, mask = composite_blossoms(tile, cutouts, rng, clusters=(1, 4),
                                             per_cluster=(1, 10), diameter=diameter,
                                             looks=(0.5, 0.35, 0.15), sky_clusters=0.2)
            if BLOSSOM_SHARE[0] <= mask.mean() <= BLOSSOM_SHARE[1]:
                images.append(image)
                masks.append(mask.astype(bool))
                break
    if not images:
        raise ValueError('validation_mix: no composite reached a realistic blossom share')
    return images, masks


def operating_points(mix_margins, mix_masks, flowerless_margins, biases, tau0=0.3):
    """Score each bias of ``biases``: a list of dicts, one per bias, in order.

    Each holds ``bias``, the mix's pixel ``precision``, ``recall`` and ``f1`` of
    ``d + bias > logit(tau0)`` (TP/FP/FN summed over the mix) and ``flowerless``, the share of
    the flowerless pixels it marks.
    """
    edge = float(np.log(tau0 / (1.0 - tau0)))
    d_mix = np.concatenate([m.ravel() for m in mix_margins])
    truth = np.concatenate([m.ravel() for m in mix_masks])
    if d_mix.shape != truth.shape:
        raise ValueError('operating_points: each mask must have the shape of its margins')
    d_neg = np.concatenate([m.ravel() for m in flowerless_margins])
    # sorted margins answer "how many pixels pass" for every bias at once
    pos = np.sort(d_mix[truth])
    neg_mix = np.sort(d_mix[~truth])
    neg = np.sort(d_neg)
    rows = []
    for bias in biases:
        cut = edge - float(bias)
        tp = pos.size - np.searchsorted(pos, cut, side='right')
        fp = neg_mix.size - np.searchsorted(neg_mix, cut, side='right')
        scores = segmentation_scores(Confusion(tp=int(tp), fp=int(fp), fn=int(pos.size - tp)))
        flowerless = (neg.size - np.searchsorted(neg, cut, side='right')) / max(neg.size, 1)
        rows.append({'bias': float(bias), 'precision': float(scores['precision']),
                     'recall': float(scores['recall']), 'f1': float(scores['f1']),
                     'flowerless': float(flowerless)})
    return rows


def shifted_scores(scores, bias):
    """Return :class:`~flower_seg_ros.core.pipeline.ScoreMaps` with ``m_F`` raised by ``bias``.

    The same maps the pipeline would give after ``bias`` were added to the classifier's flower
    row (Eq. 2 depends on ``m_F - m_B`` only).
    """
    from flower_seg_ros.core.normalization import softmax_scores
    from flower_seg_ros.core.pipeline import ScoreMaps

    m_f = (scores.m_f + np.float32(bias)).astype(np.float32)
    bg, fg = softmax_scores(scores.m_b, m_f)
    return ScoreMaps(m_b=scores.m_b, m_f=m_f, bg=bg, fg=fg, timings=dict(scores.timings))


def pipeline_operating_points(segmenter, mix_images, mix_masks, flowerless_images, biases):
    """Like :func:`operating_points`, for the masks of ``segmenter``'s whole pipeline.

    ``segmenter`` is a :class:`~flower_seg_ros.core.pipeline.FlowerSegmenter` (its scale,
    refinement and τ0); every image is scored once, its scores shifted by each bias
    (:func:`shifted_scores`) and refined. Rows also hold ``flowers_per_flowerless``: the
    flowers counted per flowerless image, and ``blossoms``: the
    :class:`~flower_seg_ros.core.blossom_recall.BlossomRecall` of the mix's blossoms.
    """
    from flower_seg_ros.core.blossom_recall import BlossomRecall
    from flower_seg_ros.core.metrics import confusion

    biases = [float(b) for b in biases]
    conf = {b: [] for b in biases}
    blossoms = {b: BlossomRecall() for b in biases}
    marked = dict.fromkeys(biases, 0)
    flowers = dict.fromkeys(biases, 0)
    for image, mask in zip(mix_images, mix_masks):
        scores = segmenter.score(image)
        for b in biases:
            pred = segmenter.refine(image, shifted_scores(scores, b)).mask
            conf[b].append(confusion(np.asarray(pred, bool), mask))
            blossoms[b].add(mask, pred, image)
    pixels = 0
    for image in flowerless_images:
        scores = segmenter.score(image)
        pixels += image.shape[0] * image.shape[1]
        for b in biases:
            result = segmenter.refine(image, shifted_scores(scores, b))
            marked[b] += int(np.count_nonzero(result.mask))
            flowers[b] += result.count.count
    rows = []
    for b in biases:
        scores = segmentation_scores(sum(conf[b]))
        rows.append({'bias': b, 'precision': float(scores['precision']),
                     'recall': float(scores['recall']), 'f1': float(scores['f1']),
                     'flowerless': marked[b] / max(pixels, 1),
                     'flowers_per_flowerless': flowers[b] / max(len(flowerless_images), 1),
                     'blossoms': blossoms[b]})
    return rows


def choose_operating_point(rows, max_flowerless=MAX_FLOWERLESS):
    """Return the row of :func:`operating_points` with the best F1 within the ceiling.

    ValueError when no bias keeps the flowerless share within ``max_flowerless``.
    """
    allowed = [r for r in rows if r['flowerless'] <= max_flowerless]
    if not allowed:
        raise ValueError(f'max_flowerless: no bias keeps the flowerless pixels within '
                         f'{max_flowerless:g} (lowest {min(r["flowerless"] for r in rows):.4f})')
    return max(allowed, key=lambda r: (r['f1'], -r['flowerless']))
