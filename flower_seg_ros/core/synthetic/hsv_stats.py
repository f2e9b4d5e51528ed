"""HSV statistics the way Tables 2 and 3 of the paper report them (and the way we measure them).

Hue is in degrees [0, 360), saturation and value in percent, computed with OpenCV's float HSV
conversion of the 8-bit RGB image (``V = max(R, G, B)``, ``S = (V - min) / V``, hue 0 where the
pixel is grey). The paper does not say how it averaged hue; its numbers (e.g. a mean hue of
136.6 with an IQR of 205.5 for white apple blossoms, which no circular statistic gives) match
plain linear statistics of the hue angle, so we use those: the arithmetic mean and the
interquartile range (75th minus 25th percentile) of the hue values, over all pixels of a set
pooled together (or over the flower pixels for the flower-level table).
"""

import cv2
import numpy as np

STAT_NAMES = ('mu_H', 'IQR_H', 'mu_S', 'IQR_S', 'mu_V', 'IQR_V')


def hsv_pixels(image, mask=None, max_pixels=None, rng=None):
    """Return the HSV values (N×3 float32: H deg, S %, V %) of ``image`` (under ``mask``)."""
    hsv = cv2.cvtColor(image.astype(np.float32) / 255.0, cv2.COLOR_RGB2HSV)
    pixels = hsv.reshape(-1, 3) if mask is None else hsv[mask]
    if max_pixels is not None and len(pixels) > max_pixels:
        rng = np.random.default_rng(0) if rng is None else rng
        pixels = pixels[rng.choice(len(pixels), max_pixels, replace=False)]
    pixels = pixels * np.array([1.0, 100.0, 100.0], np.float32)
    return pixels


def hsv_statistics(pixels):
    """Return ``(mu_H, IQR_H, mu_S, IQR_S, mu_V, IQR_V)`` of N×3 HSV pixels (see module doc)."""
    pixels = np.asarray(pixels, np.float64)
    if pixels.ndim != 2 or pixels.shape[1] != 3 or len(pixels) == 0:
        raise ValueError(f'pixels: expected a non-empty N×3 array, got shape {pixels.shape}')
    out = []
    for c in range(3):
        q25, q75 = np.percentile(pixels[:, c], [25, 75])
        out.extend([float(pixels[:, c].mean()), float(q75 - q25)])
    return tuple(out)


def set_statistics(scenes, max_pixels_per_image=200000):
    """Image-level and flower-level statistics of a list of ``Scene`` objects, pooled.

    Returns ``(image_stats, flower_stats)``, each a 6-tuple in ``STAT_NAMES`` order.
    """
    rng = np.random.default_rng(0)
    images, flowers = [], []
    for scene in scenes:
        images.append(hsv_pixels(scene.image, None, max_pixels_per_image, rng))
        if scene.flower_mask.any():
            flowers.append(hsv_pixels(scene.image, scene.flower_mask, max_pixels_per_image, rng))
    if not flowers:
        raise ValueError('scenes: no flower pixels in the set')
    return hsv_statistics(np.concatenate(images)), hsv_statistics(np.concatenate(flowers))
