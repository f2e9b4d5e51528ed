"""Overlay images for the tools: tinted detections with centroids, and paper-style error maps.

The error-map colours follow the paper's figures: true positives blue (cyan on the AppleB
images, whose background panel is blue, as in the paper's Fig. 7), false negatives red, false
positives magenta.
"""

from pathlib import Path

import cv2
import numpy as np

TP_COLOUR = (0, 0, 255)        # blue (RGB)
TP_COLOUR_ON_BLUE = (0, 255, 255)   # cyan, for images with a blue background
FN_COLOUR = (255, 0, 0)        # red
FP_COLOUR = (255, 0, 255)      # magenta
DETECTION_COLOUR = (255, 230, 0)
CENTROID_COLOUR = (0, 255, 255)
LABEL_COLOUR = (255, 255, 0)


def _blend(image, mask, colour, alpha):
    out = image
    if mask.any():
        colour = np.asarray(colour, np.float32)
        pixels = out[mask].astype(np.float32)
        out[mask] = np.round(pixels * (1.0 - alpha) + colour * alpha).astype(np.uint8)
    return out


def detection_overlay(image, mask, centroids=(), alpha=0.5, count=None):
    """Return a copy of RGB ``image`` with ``mask`` tinted, outlined and centroids marked.

    Args:
        image: uint8 H×W×3 RGB.
        mask: bool H×W detections.
        centroids: iterable of (row, col) instance centroids, drawn as crosses.
        alpha: tint opacity.
        count: optional number written in the top-left corner.
    """
    out = image.copy()
    _blend(out, mask, DETECTION_COLOUR, alpha)
    thickness = max(1, round(max(image.shape[:2]) / 800))
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, DETECTION_COLOUR, thickness)
    size = max(4, round(max(image.shape[:2]) / 150))
    for row, col in centroids:
        cv2.drawMarker(out, (int(round(col)), int(round(row))), CENTROID_COLOUR,
                       cv2.MARKER_CROSS, size, thickness + 1)
    if count is not None:
        _text(out, f'{count} flowers')
    return out


def error_overlay(image, pred, truth, alpha=0.6, darken=0.75, tp_colour=TP_COLOUR):
    """Return the paper-style error map: TP blue, FN red, FP magenta over a darkened image.

    ``tp_colour`` selects another true-positive colour (the paper uses cyan on AppleB).
    """
    out = np.round(image.astype(np.float32) * darken).astype(np.uint8)
    _blend(out, pred & truth, tp_colour, alpha)
    _blend(out, ~pred & truth, FN_COLOUR, alpha)
    _blend(out, pred & ~truth, FP_COLOUR, alpha)
    return out


def outline(image, mask, colour=LABEL_COLOUR, thickness=None):
    """Draw the outer contours of ``mask`` on RGB ``image`` in place and return it."""
    if thickness is None:
        thickness = max(1, round(max(image.shape[:2]) / 500))
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(image, contours, -1, colour, thickness)
    return image


def _text(image, text, origin=None):
    scale = max(0.5, max(image.shape[:2]) / 1500)
    thickness = max(1, round(scale * 2))
    origin = origin or (int(10 * scale), int(35 * scale))
    cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0),
                thickness + 2, cv2.LINE_AA)
    cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255),
                thickness, cv2.LINE_AA)


def add_caption(image, text):
    """Write ``text`` in the top-left corner of RGB ``image`` (in place) and return it."""
    _text(image, text)
    return image


def downscale(image, max_side):
    """Return ``image`` resized (area interpolation) so its longer side is at most ``max_side``."""
    h, w = image.shape[:2]
    factor = max_side / max(h, w)
    if factor >= 1.0:
        return image
    size = (max(1, round(w * factor)), max(1, round(h * factor)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def write_rgb(path, image):
    """Write an RGB uint8 image with OpenCV (PNG, JPEG, ... by extension); raise on failure."""
    path = Path(path)
    if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise ValueError(f'path: could not write {path}')
    return path


def write_small_png(path, image, max_side=900, max_bytes=300_000, colours=128):
    """Write a downscaled, palette-quantised PNG of at most ``max_bytes`` (shrinking further).

    Returns the path. Used for the overlays committed with the evaluation report.
    """
    from PIL import Image

    path = Path(path)
    side = max_side
    while True:
        small = downscale(image, side)
        quantised = Image.fromarray(small).quantize(colors=colours,
                                                    method=Image.Quantize.MEDIANCUT)
        quantised.save(path, optimize=True)
        if path.stat().st_size <= max_bytes or side <= 160:
            return path
        side = int(side * 0.8)
