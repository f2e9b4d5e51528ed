"""Synthetic orchard scenes with exact labels, calibrated to the paper's datasets.

``render_scene(species, seed, shape=None, layout_mask=None)`` returns a :class:`Scene` (image,
per-pixel class ids over ``SCENE_CLASSES``, and the evaluation ``flower_mask``). See
:mod:`.render` for how a scene is built (:mod:`.describe`, :mod:`.draw` and :mod:`.camera` are
its steps, :mod:`.primitives` what they share), :mod:`.profiles` for the species calibration
(Tables 2 and 3; ``RENDER_PROFILES`` adds rendered-only looks such as ``'YoungHD'``),
:mod:`.layout` for layouts taken from real masks and :mod:`.hsv_stats` for how the HSV
statistics are measured.
"""

from flower_seg_ros.core.synthetic.layout import load_layout_mask, usda_mask_paths
from flower_seg_ros.core.synthetic.profiles import (
    NATIVE_SHAPE, PROFILES, RENDER_PROFILES, SPECIES)
from flower_seg_ros.core.synthetic.render import (
    FLOWER_MASK_CLASSES, render_scene, Scene, SCENE_CLASSES)

__all__ = [
    'FLOWER_MASK_CLASSES', 'load_layout_mask', 'NATIVE_SHAPE', 'PROFILES', 'render_scene',
    'RENDER_PROFILES', 'Scene', 'SCENE_CLASSES', 'SPECIES', 'usda_mask_paths',
]
