"""Choosing ``scale`` (image -> network pixels) from the blossoms a first pass finds.

The network segments blossoms best when they are about :data:`TARGET_DIAMETER` network pixels
across (the README's rule ``scale ~ 40 / d`` for blossoms ``d`` image pixels across). The
right scale therefore depends on the camera's distance and lens, not on the image size, and
is found by looking:

1. each probe image is segmented at the :data:`PROBE_SCALES` (a coarse, a middle and a fine
   one; the coarse probes cost 1/16 and 1/4 of the fine one);
2. at every probe, ``d`` is the blossoms' typical diameter in image pixels, read from the
   mask's thickness: ``6 x`` the mean distance of the flower pixels to the nearest
   background pixel (a disc of diameter ``D`` has mean distance ``D / 6``). Unlike a count
   of regions it is not pulled down by the many small specks and fragments a pass marks (they
   hold few pixels) nor pulled up by clusters of touching blossoms (a cluster is as thick as
   its blossoms); a blossom shows ``d * probe`` network pixels there;
3. the finest probe is trusted whose blossoms show at most :data:`MAX_TRUSTED` network px
   (a fine probe measures small blossoms best; one that saw them larger may have found only
   fragments of them), the coarsest probe when none does; the scale is
   ``TARGET_DIAMETER / d`` of that probe, clipped to :data:`SCALE_RANGE` and rounded to 0.05.

What it chose on the bundled samples and the FruitCount tiles, full size and halved:
``docs/evaluation.md#cameras-and-scale``.

A probe counts only when it finds at least ``min_flowers`` flowers over the probe images;
when none does, :func:`choose_scale` says so (``scale`` None) and the caller keeps its own.
"""

from dataclasses import dataclass, replace

import cv2
from flower_seg_ros.core.defaults import following_bilateral_sxy, refinement_work_scales
from flower_seg_ros.core.refinement.densecrf import DenseCRFParams
import numpy as np

TARGET_DIAMETER = 40.0
MAX_TRUSTED = 80.0
PROBE_SCALES = (0.25, 0.5, 1.0)
SCALE_RANGE = (0.25, 1.5)
MIN_FLOWERS = 5
#: Images a tool probes: spread over its inputs, the first and the last included.
PROBE_IMAGES = 3


@dataclass(frozen=True)
class ScaleChoice:
    """What :func:`choose_scale` saw and chose.

    ``probes``: one ``dict(scale, flowers, diameter)`` per probe scale (the typical
    blossom diameter in image pixels, :func:`typical_diameter`; None without flowers);
    ``trusted``: the probe scale the choice rests on;
    ``scale``: the chosen scale (None: no probe found ``min_flowers`` flowers).
    """

    scale: float
    trusted: float
    diameter: float
    probes: tuple


def scaled_config(config, scale, follow_width=True):
    """Return ``config`` at ``scale``, its refinement following it.

    As ``flower-seg segment --scale`` does: the resolutions of
    :func:`~flower_seg_ros.core.defaults.refinement_work_scales` and, with ``follow_width``, the
    CRF's appearance width of :func:`~flower_seg_ros.core.defaults.following_bilateral_sxy`,
    from the shipped one; without, the width stays the one ``config`` has.
    """
    rgr_work, crf_work = refinement_work_scales(scale)
    bilateral = (following_bilateral_sxy(DenseCRFParams().bilateral_sxy, scale) if follow_width
                 else config.densecrf.bilateral_sxy)
    return replace(config, scale=scale, rgr=replace(config.rgr, work_scale=rgr_work),
                   densecrf=replace(config.densecrf, work_scale=crf_work,
                                    bilateral_sxy=bilateral))


def typical_diameter(masks):
    """Return the typical blossom diameter (px) of boolean flower ``masks``; None if empty.

    ``6 x`` the mean distance of the flower pixels to the background (exact for discs).
    """
    total, pixels = 0.0, 0
    for mask in masks:
        mask = np.asarray(mask, bool)
        if mask.any():
            # pad so that a flower touching the border is measured to the image's edge
            padded = np.pad(mask, 1).astype(np.uint8)
            distance = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            total += float(distance[padded > 0].sum())
            pixels += int(mask.sum())
    return 6.0 * total / pixels if pixels else None


def scale_for_diameter(diameter, target=TARGET_DIAMETER, scale_range=SCALE_RANGE):
    """Return the scale showing blossoms ``diameter`` image px across at ``target`` network px.

    Clipped to ``scale_range`` and rounded to 0.05: ``scale_for_diameter(80) == 0.5``.
    """
    if not diameter > 0:
        raise ValueError(f'diameter: must be positive, got {diameter}')
    scale = float(np.clip(target / diameter, *scale_range))
    return round(round(scale / 0.05) * 0.05, 2)


def probe_indices(count, probes=PROBE_IMAGES):
    """Return up to ``probes`` indices of ``count`` images, evenly spread, first and last."""
    n = min(probes, count)
    return sorted({round(i * (count - 1) / max(1, n - 1)) for i in range(n)})


def choose_scale(segmenter, images, probe_scales=PROBE_SCALES, min_flowers=MIN_FLOWERS,
                 target=TARGET_DIAMETER, scale_range=SCALE_RANGE):
    """Return the :class:`ScaleChoice` for ``images`` (uint8 RGB), probing with ``segmenter``.

    ``segmenter`` is a :class:`~flower_seg_ros.core.pipeline.FlowerSegmenter`; its scorer and
    configuration are reused at each probe scale (:func:`scaled_config`), the CRF's appearance
    width kept as the configuration has it: the narrower width of a fine scale fattens
    clusters of blossoms, and the reading with it drifts from the truth (the FruitCount tiles
    ``a``, ``e``, ``i``: 63 px against 52 px with the 80 px width, their polygons 47 px).
    """
    from flower_seg_ros.core.pipeline import FlowerSegmenter

    images = list(images)
    if not images:
        raise ValueError('images: no probe images')
    if not probe_scales:
        raise ValueError('probe_scales: no probe scales')
    probes = []
    for probe in probe_scales:
        # A probe reads the blossoms' size at its own scale: one pass, no extra scales.
        single = replace(segmenter.config, extra_scales=())
        at_probe = FlowerSegmenter(segmenter.scorer,
                                   scaled_config(single, probe, follow_width=False))
        results = [at_probe.segment(image) for image in images]
        probes.append({'scale': float(probe),
                       'flowers': sum(r.count.count for r in results),
                       'diameter': typical_diameter(
                           [r.count.labels > 0 for r in results])})
    usable = [p for p in probes if p['flowers'] >= min_flowers]
    if not usable:
        return ScaleChoice(None, None, None, tuple(probes))
    fitting = [p for p in usable if p['diameter'] * p['scale'] <= MAX_TRUSTED]
    trusted = (max(fitting, key=lambda p: p['scale']) if fitting
               else min(usable, key=lambda p: p['scale']))
    scale = scale_for_diameter(trusted['diameter'], target, scale_range)
    return ScaleChoice(scale, trusted['scale'], trusted['diameter'], tuple(probes))
