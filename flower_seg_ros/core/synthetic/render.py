"""Synthetic orchard scenes with exact per-pixel labels.

``render_scene`` wires the steps one way: :mod:`.describe` describes the scene in the species'
native pixel coordinates (no pixels yet), :mod:`.draw` rasterises it at the requested shape
(so a smaller shape renders the same scene with every size scaled) and :mod:`.camera` applies
the camera effects (defocus, motion blur, colour grading, sensor noise, JPEG round trip).
:mod:`.primitives` holds what these share (the classes, HSV -> RGB, blur, outline templates).
Everything is vectorised numpy / OpenCV; Python loops run over objects, never over pixels.

Ground truth: ``flower_mask`` holds the visible pixels of open flowers *and* buds (label
``flower`` or ``bud``). The paper's annotations count buds as flowers: it attributes most of
its Peach false negatives to buds, which only makes sense if buds are in the ground truth, and
it names AppleB's many buds as a difficulty of that set. ``labels`` keeps the two apart.
"""

from dataclasses import dataclass, field
import math

from flower_seg_ros.core.synthetic.camera import apply_camera, jpeg_params, jpeg_round_trip
from flower_seg_ros.core.synthetic.describe import describe_scene
from flower_seg_ros.core.synthetic.draw import (
    composite_front, draw_wires, render_background, render_objects)
from flower_seg_ros.core.synthetic.primitives import (
    BRANCH, BUD, FLOWER, FLOWER_MASK_CLASSES, gaussian_blur, GROUND, hsv_to_rgb, LEAF, PANEL,
    SCENE_CLASSES, SKY)
from flower_seg_ros.core.synthetic.profiles import (
    NATIVE_SHAPE, PROFILES, RENDER_PROFILES, scene_profile)
from flower_seg_ros.core.validation import check_binary_mask, check_int
import numpy as np

__all__ = [
    'BRANCH', 'BUD', 'FLOWER', 'FLOWER_MASK_CLASSES', 'gaussian_blur', 'GROUND', 'hsv_to_rgb',
    'jpeg_params', 'LEAF', 'PANEL', 'render_scene', 'Scene', 'SCENE_CLASSES', 'SKY',
]


@dataclass
class Scene:
    """One rendered scene: image, per-pixel class ids and the evaluation ground truth."""

    image: np.ndarray           # uint8 H×W×3 RGB
    labels: np.ndarray          # uint8 H×W, index into SCENE_CLASSES
    flower_mask: np.ndarray     # bool H×W, visible open flowers and buds
    # species, seed, jpeg_quality, object counts; 'blossoms': (n, 3) column, row, radius (px)
    meta: dict = field(default_factory=dict)


def render_scene(species, seed, shape=None, layout_mask=None, jpeg=True):
    """Render one synthetic orchard scene.

    Args:
        species: one of ``RENDER_PROFILES``: the paper's four ``SPECIES`` or a rendered-only
            look such as ``'YoungHD'`` (picks the profile: light, background, flower colours).
        seed: non-negative integer; the same (species, seed, layout) gives the same scene.
        shape: (H, W) of the output; ``None`` gives ``NATIVE_SHAPE[species]``. A smaller shape
            renders the same scene with every size scaled.
        layout_mask: optional 2-D bool (or 0/255) array of any size, e.g. a real USDA mask;
            flowers are placed where it is set (stretched over the image).
        jpeg: apply the JPEG round trip of the camera profile (default True).

    Returns:
        Scene with ``image`` (uint8 RGB), ``labels`` (SCENE_CLASSES ids) and ``flower_mask``.
    """
    if species not in PROFILES:
        raise ValueError(f'species: expected one of {RENDER_PROFILES}, got {species!r}')
    seed = check_int(seed, 'seed', 0)
    hn, wn = NATIVE_SHAPE[species]
    if shape is None:
        shape = (hn, wn)
    if len(tuple(shape)) != 2:
        raise ValueError(f'shape: expected (H, W), got {shape!r}')
    h = check_int(shape[0], 'shape', 16, 20000)
    w = check_int(shape[1], 'shape', 16, 20000)
    if layout_mask is not None:
        layout_mask = check_binary_mask(np.asarray(layout_mask), name='layout_mask')
    streams = np.random.SeedSequence([seed, RENDER_PROFILES.index(species), 7213]).spawn(3)
    rng_desc, rng_bg, rng_cam = (np.random.default_rng(x) for x in streams)
    # The scene's weather (sunny or overcast) where the profile has both.
    prof = scene_profile(rng_desc, PROFILES[species])
    desc = describe_scene(rng_desc, prof, hn, wn, layout_mask)
    sx, sy = w / wn, h / hn
    s = math.sqrt(sx * sy)
    image, labels = render_background(rng_bg, prof, desc, (h, w), s)
    canvas = np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
    draw_wires(canvas, labels, desc, (h, w), s)
    render_objects(canvas, labels, prof, desc, sx, sy, s, hn, wn)
    image = composite_front(canvas.astype(np.float32) / 255.0, labels, desc, sx, sy, s)
    image = apply_camera(rng_cam, prof, desc, image, labels, s)
    if jpeg:
        image = jpeg_round_trip(image, desc['jpeg'], s)
    flower_mask = np.isin(labels, FLOWER_MASK_CLASSES)
    flowers, buds = desc['flowers'], desc['buds']
    # Each open flower and bud as (column, row, radius) in output pixels, flowers first; a
    # bud's radius is its longer half-axis.
    blossoms = np.concatenate([
        np.stack([flowers['cx'] * sx, flowers['cy'] * sy, flowers['r'] * s], 1),
        np.stack([buds['cx'] * sx, buds['cy'] * sy,
                  buds['r'] * np.maximum(buds['elong'], 1.0) * s], 1)]).reshape(-1, 3)
    meta = {'species': species, 'seed': seed, 'jpeg_quality': desc['jpeg'],
            'jpeg_params': jpeg_params(desc['jpeg'], s), 'scale': s,
            'jpeg_applied': bool(jpeg), 'n_flowers': int(len(desc['flowers']['cx'])),
            'n_buds': int(len(desc['buds']['cx'])), 'n_leaves': int(len(desc['leaves']['cx'])),
            'layout': 'mask' if layout_mask is not None else 'procedural',
            'blossoms': blossoms}
    return Scene(image=image, labels=labels, flower_mask=flower_mask, meta=meta)
