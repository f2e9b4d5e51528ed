"""Building blocks shared by the scene description, the drawing and the camera.

The per-pixel classes of a scene (``SCENE_CLASSES`` and their ids), vectorised HSV -> RGB, a
Gaussian blur that stays cheap at large sigmas, and the outline templates objects are drawn
from (leaves of three kinds, full and half; ellipses) with the affine maps that place them.
"""

import cv2
import numpy as np

# Per-pixel classes of a scene; ``labels`` holds their index.
SCENE_CLASSES = ('sky', 'leaf', 'branch', 'ground', 'panel', 'flower', 'bud')
SKY, LEAF, BRANCH, GROUND, PANEL, FLOWER, BUD = range(7)
FLOWER_MASK_CLASSES = (FLOWER, BUD)


# ------------------------------------------------------------------------------- colour, blur

def hsv_to_rgb(h, s, v):
    """Vectorised HSV -> RGB; hue in degrees, s and v in [0, 1]; returns (..., 3) float."""
    h = np.mod(np.asarray(h, np.float64), 360.0) / 60.0
    s = np.clip(np.asarray(s, np.float64), 0.0, 1.0)
    v = np.clip(np.asarray(v, np.float64), 0.0, 1.0)
    h, s, v = np.broadcast_arrays(h, s, v)
    i = np.floor(h).astype(int) % 6
    f = h - np.floor(h)
    p = v * (1 - s)
    q = v * (1 - s * f)
    t = v * (1 - s * (1 - f))
    r = np.choose(i, [v, q, p, p, t, v])
    g = np.choose(i, [t, v, v, q, p, p])
    b = np.choose(i, [p, p, t, v, v, q])
    return np.stack([r, g, b], axis=-1)


def gaussian_blur(image, sigma):
    """Gaussian blur; large sigmas run on a downscaled copy (same look, a fraction of the cost)."""
    if sigma < 0.3:
        return image
    if sigma <= 4.0:
        return cv2.GaussianBlur(image, (0, 0), sigma)
    h, w = image.shape[:2]
    f = sigma / 2.0
    small = cv2.resize(image, (max(1, int(round(w / f))), max(1, int(round(h / f)))),
                       interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / f * 0.9)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


# ------------------------------------------------------------------------------- shapes

def _leaf_outline(t, tip, base):
    """Return a leaf outline (length 1 along x, tip at +x).

    ``tip`` sharpens the tip; ``base`` widens the base side (ovate) or, negative, the tip side.
    """
    x = np.cos(t)
    y = np.sin(t) * (1.0 - np.abs(x) ** 2) ** tip * (1.0 - base * x)
    return np.stack([x, y], axis=1) * 0.5


# Elliptic, ovate and lanceolate leaves: (tip sharpness, base width skew).
LEAF_KINDS = ((0.35, 0.3), (0.45, 0.45), (0.6, 0.1))


def _leaf_templates(k=18, half_k=10):
    full = np.stack([_leaf_outline(np.linspace(0, 2 * np.pi, k, endpoint=False), *kind)
                     for kind in LEAF_KINDS])
    half = np.stack([_leaf_outline(np.linspace(0, np.pi, half_k), *kind)
                     for kind in LEAF_KINDS])
    return full, half


def _ellipse_template(k=16):
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    return np.stack([np.cos(t), np.sin(t)], axis=1)


LEAF_OUTLINE, HALF_LEAF_OUTLINE = _leaf_templates()
CIRCLE = _ellipse_template(16)
CIRCLE_SMALL = _ellipse_template(10)


def affine(angle, sx, sy, squash, squash_axis):
    """2×2 matrices: scale (sx, sy), rotate by angle, then squash along squash_axis."""
    ca, sa = np.cos(angle), np.sin(angle)
    rot = np.stack([np.stack([ca, -sa], -1), np.stack([sa, ca], -1)], -2)
    scale = np.zeros(rot.shape)
    scale[..., 0, 0] = sx
    scale[..., 1, 1] = sy
    cb, sb = np.cos(squash_axis), np.sin(squash_axis)
    rb = np.stack([np.stack([cb, -sb], -1), np.stack([sb, cb], -1)], -2)
    sq = np.zeros(rot.shape)
    sq[..., 0, 0] = 1.0
    sq[..., 1, 1] = squash
    rbt = np.swapaxes(rb, -1, -2)
    return rb @ sq @ rbt @ rot @ scale
