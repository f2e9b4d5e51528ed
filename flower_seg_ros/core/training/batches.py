"""Batch functions: ``batch_fn(step) -> (x, y)``, deterministic per (seed, phase, step).

A resumed run therefore sees exactly the batches the interrupted one would have seen.
"""

from flower_seg_ros.core.training.augmentation import augment_photometric
from flower_seg_ros.core.training.crops import (
    extract_portrait, PORTRAIT_SIZE, random_crop, SCALES)
from flower_seg_ros.core.training.loop import IGNORE, to_batch
import numpy as np


def _step_rng(seed, phase_id, step):
    return np.random.default_rng([int(seed), int(phase_id), int(step)])


def pretrain_batches(bank, batch_size, crop, seed, augment=True, flower_class=5,
                     flower_crop_fraction=0.5):
    """``batch_fn`` for pretraining: random multi-scale crops with multi-class labels.

    A ``flower_crop_fraction`` of the crops is centred on a random flower/bud pixel (flowers
    cover ~1 % of a scene), the rest anywhere.
    """
    flower_pixels = [np.flatnonzero(f) for f in bank.flowers]

    def batch_fn(step):
        rng = _step_rng(seed, 1, step)
        images, targets = [], []
        for _ in range(batch_size):
            i = int(rng.integers(0, len(bank)))
            center = None
            if len(flower_pixels[i]) and rng.random() < flower_crop_fraction:
                k = flower_pixels[i][int(rng.integers(0, len(flower_pixels[i])))]
                center = divmod(int(k), bank.flowers[i].shape[1])
            img, tgt = random_crop(bank.images[i], bank.labels[i], rng, crop, center=center)
            if augment:
                img = augment_photometric(img, tgt == flower_class, rng)
            images.append(img)
            targets.append(tgt)
        return to_batch(images, targets)
    return batch_fn


def portrait_batches(bank, index, batch_size, seed, augment=True, scales=SCALES,
                     size=PORTRAIT_SIZE, phase_id=2):
    """``batch_fn`` for fine-tuning: the portrait ``index`` in shuffled epochs (per seed).

    Rendered portraits only: :func:`mixed_batches` without real data.
    """
    return mixed_batches(bank, index, batch_size, seed, None, [], augment=augment,
                         scales=scales, size=size, phase_id=phase_id)


def mixed_batches(bank, index, batch_size, seed, negatives, cutout_sets, miner=None,
                  mix=(0.5, 0.25, 0.25, 0.0), augment=True, scales=SCALES, size=PORTRAIT_SIZE,
                  phase_id=2, real_background=0.3, background_classes=(), crop_scales=(0.35, 1.6),
                  diameter=(8.0, 60.0), labelled=None, labelled_scales=(0.7, 1.4),
                  labelled_anywhere=0.0, distractors=0.0, looks=(1.0, 0.0, 0.0),
                  sky_clusters=0.0, sunlit=0.0):
    """``batch_fn`` mixing rendered portraits, real negatives, composites and real blossoms.

    Each batch holds, in proportions ``mix`` (four shares, rounded, rendered portraits taking
    what rounding leaves):

    * portraits of the rendered ``bank`` from the portrait ``index`` (shuffled epochs, as
      :func:`portrait_batches`); with probability ``real_background`` the pixels of the
      ``background_classes`` labels (sky, ground) are replaced by a real tile crop;
    * crops of real flowerless tiles (``negatives``, a NegativeBank) at a random scale in
      ``crop_scales``, all background, drawn by ``miner``'s weights when given (hard-negative
      mining), uniformly otherwise;
    * composites: a crop of a real tile with blossoms from one of ``cutout_sets`` (lists of
      Cutout; one set drawn per composite) pasted by :func:`composite_blossoms`;
    * crops of partly labelled real photographs (``labelled``, a SceneBank whose targets hold
      ``IGNORE`` where nobody labelled), centred on a labelled blossom pixel, at a random
      scale in ``labelled_scales``; a ``labelled_anywhere`` share of them is centred on any
      labelled pixel instead (blossom or background), so a fully labelled photograph's soil,
      sky and posts are seen too.

    The composites' clusters are lit as ``looks`` and put against the sky as ``sky_clusters``
    say (:func:`composite_blossoms`); with probability ``sunlit`` the flowers of a crop are lit
    by the sun in the photometric augmentation
    (:func:`~flower_seg_ros.core.training.augmentation.sunlit_flowers`).

    With probability ``distractors`` a rendered portrait, negative or composite also gets
    flower look-alikes of real orchards painted onto its background
    (:func:`~flower_seg_ros.core.training.distractors.add_distractors`: stones, sky gaps,
    hail nets, posts, buildings, weeds, pale fruit), textured from another real tile.
    """
    from flower_seg_ros.core.training.compositing import composite_blossoms, replace_background
    from flower_seg_ros.core.training.distractors import add_distractors

    if len(index) == 0:
        raise ValueError('index: no portraits to train on')
    if len(mix) != 4 or min(mix) < 0 or sum(mix) <= 0:
        raise ValueError(f'mix: expected four non-negative shares, got {mix}')
    if not 0.0 <= distractors <= 1.0:
        raise ValueError(f'distractors: expected a probability in [0, 1], got {distractors}')
    cutout_sets = [list(c) for c in cutout_sets if len(c)]
    shares = np.asarray(mix, np.float64) / float(sum(mix))
    n_neg = int(round(batch_size * shares[1]))
    n_comp = int(round(batch_size * shares[2])) if cutout_sets else 0
    n_lab = int(round(batch_size * shares[3])) if labelled is not None and len(labelled) else 0
    if negatives is None or not len(negatives):
        n_neg, n_comp = 0, 0
    n_syn = max(0, batch_size - n_neg - n_comp - n_lab)
    if not 0.0 <= labelled_anywhere <= 1.0:
        raise ValueError(f'labelled_anywhere: must lie in [0, 1], got {labelled_anywhere}')
    labelled_pixels = [] if not n_lab else [np.flatnonzero(t == 1) for t in labelled.flowers]
    known_pixels = [] if not (n_lab and labelled_anywhere) else [
        np.flatnonzero(t != IGNORE) for t in labelled.flowers]
    if not any(len(p) for p in labelled_pixels):
        if any(len(p) for p in known_pixels):
            labelled_anywhere = 1.0          # background traces only: centre on them
        elif n_lab:
            raise ValueError('labelled: no labelled blossom pixel to centre a crop on')
    n = len(index)
    perms = {}

    def order(epoch):
        if epoch not in perms:
            perms.clear()
            perms[epoch] = np.random.default_rng([int(seed), phase_id, 7, epoch]).permutation(n)
        return perms[epoch]

    def tile_crop(rng, weighted):
        i = miner.sample(rng) if (weighted and miner is not None) else int(
            rng.integers(len(negatives)))
        tile = negatives.images[i]
        empty = np.zeros(tile.shape[:2], np.uint8)
        return random_crop(tile, empty, rng, size, scales=crop_scales)

    def batch_fn(step):
        rng = _step_rng(seed, phase_id, step)
        images, targets = [], []
        for b in range(n_syn):
            k = step * n_syn + b
            i, si, y, x, flip, _ = index[order(k // n)[k % n]]
            img, tgt = extract_portrait(bank.images[i], bank.flowers[i], scales[si], y, x,
                                        size, flip)
            if (n_neg and background_classes and bank.labels[i] is not None
                    and rng.random() < real_background):
                _, labels = extract_portrait(bank.images[i], bank.labels[i], scales[si], y, x,
                                             size, flip)
                region = np.isin(labels, background_classes)
                if region.any():
                    img = replace_background(img, region, tile_crop(rng, False)[0])
            images.append(img)
            targets.append(tgt)
        for _ in range(n_neg):
            img, tgt = tile_crop(rng, True)
            images.append(img)
            targets.append(tgt)
        for _ in range(n_comp):
            tile, _ = tile_crop(rng, False)
            cutouts = cutout_sets[int(rng.integers(len(cutout_sets)))]
            img, tgt = composite_blossoms(tile, cutouts, rng, diameter=diameter, looks=looks,
                                          sky_clusters=sky_clusters)
            images.append(img)
            targets.append(tgt)
        for _ in range(n_lab):
            # the recipe's batches (labelled_anywhere 0) draw exactly what they drew before
            pool = (known_pixels if labelled_anywhere and (
                labelled_anywhere >= 1.0 or rng.random() < labelled_anywhere)
                else labelled_pixels)
            i = int(rng.choice([k for k, p in enumerate(pool) if len(p)]))
            k = pool[i][int(rng.integers(len(pool[i])))]
            center = divmod(int(k), labelled.flowers[i].shape[1])
            img, tgt = random_crop(labelled.images[i], labelled.flowers[i], rng, size,
                                   scales=labelled_scales, center=center)
            images.append(img)
            targets.append(tgt)
        if distractors > 0.0:
            # Labelled real photographs (the last n_lab) keep their own pixels.
            for b in range(len(images) - n_lab):
                if rng.random() < distractors:
                    texture = tile_crop(rng, False)[0] if n_neg else None
                    images[b] = add_distractors(images[b], targets[b], rng, texture=texture)
        if augment:
            images = [augment_photometric(img, tgt == 1, rng, sunlit_p=sunlit)
                      for img, tgt in zip(images, targets)]
        return to_batch(images, targets)
    return batch_fn
