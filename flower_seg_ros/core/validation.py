"""Argument checks shared by the pipeline steps.

Every check raises ``ValueError`` whose message starts with the argument's name, so a user
sees which input was wrong. Nothing is clipped or coerced silently.
"""

import math

import numpy as np


def check_rgb_image(image, name='image'):
    """Return ``image`` if it is a non-empty H×W×3 ``uint8`` array, else raise ValueError."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f'{name}: expected a numpy array, got {type(image).__name__}')
    if image.dtype != np.uint8:
        raise ValueError(f'{name}: expected dtype uint8, got {image.dtype}')
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f'{name}: expected shape (H, W, 3), got {image.shape}')
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f'{name}: image is empty, shape {image.shape}')
    return image


def check_score_map(scores, shape=None, name='scores', unit_interval=False):
    """Return ``scores`` if it is a finite 2-D float array (of ``shape`` when given)."""
    if not isinstance(scores, np.ndarray):
        raise ValueError(f'{name}: expected a numpy array, got {type(scores).__name__}')
    if scores.ndim != 2 or scores.size == 0:
        raise ValueError(f'{name}: expected a non-empty 2-D array, got shape {scores.shape}')
    if not np.issubdtype(scores.dtype, np.floating):
        raise ValueError(f'{name}: expected a floating-point array, got {scores.dtype}')
    if shape is not None and tuple(scores.shape) != tuple(shape[:2]):
        raise ValueError(
            f'{name}: shape {scores.shape} differs from the image shape {tuple(shape[:2])}')
    if not np.isfinite(scores).all():
        raise ValueError(f'{name}: contains NaN or inf values')
    if unit_interval and (scores.min() < 0.0 or scores.max() > 1.0):
        raise ValueError(f'{name}: values must lie in [0, 1], got [{scores.min()}, '
                         f'{scores.max()}]')
    return scores


def check_binary_mask(mask, shape=None, name='mask'):
    """Return ``mask`` as a bool array if it is 2-D and holds only two values (0/1 or 0/255)."""
    if not isinstance(mask, np.ndarray):
        raise ValueError(f'{name}: expected a numpy array, got {type(mask).__name__}')
    if mask.ndim != 2 or mask.size == 0:
        raise ValueError(f'{name}: expected a non-empty 2-D array, got shape {mask.shape}')
    if shape is not None and tuple(mask.shape) != tuple(shape[:2]):
        raise ValueError(f'{name}: shape {mask.shape} differs from {tuple(shape[:2])}')
    if mask.dtype == bool:
        return mask
    values = np.unique(mask)
    if not (set(values.tolist()) <= {0, 1} or set(values.tolist()) <= {0, 255}):
        raise ValueError(f'{name}: not binary, holds values {values[:8].tolist()}')
    return mask > 0


def check_open_interval(value, name, low=0.0, high=1.0):
    """Return ``value`` as float if ``low < value < high``."""
    value = _as_finite_float(value, name)
    if not low < value < high:
        raise ValueError(f'{name}: must lie in ({low}, {high}), got {value}')
    return value


def check_range(value, name, low, high, low_open=False, high_open=False):
    """Return ``value`` as float if it lies in the interval [low, high] (ends as given)."""
    value = _as_finite_float(value, name)
    above = value > low if low_open else value >= low
    below = value < high if high_open else value <= high
    if not (above and below):
        interval = ('(' if low_open else '[') + f'{low}, {high}' + (')' if high_open else ']')
        raise ValueError(f'{name}: must lie in {interval}, got {value}')
    return value


def check_int(value, name, minimum, maximum=None):
    """Return ``value`` if it is an integer in [minimum, maximum]."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f'{name}: expected an integer, got {value!r}')
    if value < minimum or (maximum is not None and value > maximum):
        upper = '' if maximum is None else f', at most {maximum}'
        raise ValueError(f'{name}: must be at least {minimum}{upper}, got {value}')
    return int(value)


def _as_finite_float(value, name):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f'{name}: expected a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name}: must be finite, got {value}')
    return value
