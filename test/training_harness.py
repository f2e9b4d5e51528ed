"""Small photographs and files for the training tests (few-shot, adaptation)."""

import cv2
import numpy as np


def photo(seed, shape=(96, 128), discs=3, radius=8):
    """Return a green photograph with ``discs`` bright discs (blossoms) and its 0/1 mask."""
    rng = np.random.default_rng(seed)
    image = np.clip(np.full(shape + (3,), (40, 110, 40), np.float64)
                    + rng.normal(0, 12, shape + (3,)), 0, 255).astype(np.uint8)
    mask = np.zeros(shape, np.uint8)
    margin = radius + 4
    for _ in range(discs):
        c = (int(rng.integers(margin, shape[1] - margin)),
             int(rng.integers(margin, shape[0] - margin)))
        cv2.circle(image, c, radius, (245, 240, 235), -1)
        cv2.circle(mask, c, radius, 1, -1)
    return image, mask


def write(path, array):
    path.parent.mkdir(parents=True, exist_ok=True)
    data = array[..., ::-1] if array.ndim == 3 else array
    assert cv2.imwrite(str(path), np.ascontiguousarray(data))
    return path
