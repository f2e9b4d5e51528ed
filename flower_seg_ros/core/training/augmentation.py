"""Photometric augmentation of training portraits (labels unchanged).

Two parts, applied in this order by :func:`augment_photometric`:

1. **Flower and sky looks** written here, because no library knows which pixels are flowers:
   a pink/cream (often dimmer) tint inside the flower mask, sunlit flowers (brighter than
   anything else, the highlights clipping to white, warmer) and an overcast look (colours
   washed out, blacks lifted); then a white balance that missed (:func:`white_balance`).
   The AppleA training scenes hold bright white flowers in sunlight; the tint and the
   overcast look show the network pink and dimmer flowers under a grey sky (Table 3 puts
   the peach blossoms at V 50 %, S 21 %).
2. **The camera**, from albumentations (:data:`CAMERA`): colour temperature, hue/saturation,
   brightness/contrast, gamma, a lower-resolution sensor or lens (downscale), defocus,
   Gaussian or motion blur, a phone's sharpening (unsharp mask), sensor noise and JPEG, so
   that phone and vehicle cameras at 1-6 m look like something the network has seen.

Every random choice comes from the ``numpy.random.Generator`` passed in (albumentations is
seeded from it per call), so a batch is the same whenever its step is replayed.
"""

import os

import cv2
import numpy as np

# albumentations asks PyPI for a newer version at import unless told not to; the machines
# this runs on have no network, and training must not wait on it.
os.environ.setdefault('NO_ALBUMENTATIONS_UPDATE', '1')
import albumentations as A  # noqa: E402, I100, I202 - must follow the environment setting

#: The camera and optics part of the augmentation (albumentations 2.x).
CAMERA = A.Compose([
    A.PlanckianJitter(mode='blackbody', temperature_limit=(3500, 9000), p=0.5),
    A.HueSaturationValue(hue_shift_limit=8, sat_shift_limit=30, val_shift_limit=0, p=0.8),
    A.RandomBrightnessContrast(brightness_limit=(-0.3, 0.3), contrast_limit=(-0.3, 0.3),
                               p=0.9),
    A.RandomGamma(gamma_limit=(75, 135), p=0.5),
    A.OneOf([
        A.Downscale(scale_range=(0.4, 0.8), p=1.0),
        A.Defocus(radius=(1, 3), alias_blur=(0.1, 0.3), p=1.0),
        A.GaussianBlur(sigma_limit=(0.4, 1.6), blur_limit=0, p=1.0),
        A.MotionBlur(blur_limit=(3, 7), p=1.0),
    ], p=0.4),
    # A phone sharpens every photograph; the halo it leaves around petals cost the weights
    # trained without it 13 points of recall on the labelled photographs (--real-looks).
    A.UnsharpMask(blur_limit=(7, 15), sigma_limit=(1.0, 2.5), alpha=(0.3, 0.9), threshold=5,
                  p=0.3),
    A.OneOf([
        A.GaussNoise(std_range=(0.004, 0.03), p=1.0),
        A.ISONoise(color_shift=(0.01, 0.04), intensity=(0.1, 0.4), p=1.0),
    ], p=0.5),
    A.ImageCompression(quality_range=(35, 95), p=0.4),
])


def tint_flowers(img, flower_mask, rng):
    """Tint the flowers of a float RGB image pink or cream, often dimmer (in place of copy)."""
    tint = np.array([1.0, rng.uniform(0.55, 0.95), rng.uniform(0.65, 1.0)], np.float32)
    if rng.random() < 0.3:  # cream / yellowish white instead of pink
        tint = np.array([1.0, rng.uniform(0.9, 1.0), rng.uniform(0.6, 0.9)], np.float32)
    if rng.random() < 0.5:  # dimmer petals (shade, overcast light, darker cultivars)
        tint *= rng.uniform(0.55, 1.0)
    alpha = cv2.GaussianBlur(flower_mask.astype(np.float32), (5, 5), 1.0)[..., None]
    alpha *= rng.uniform(0.4, 1.0)
    return img * (1.0 - alpha + alpha * tint)


def sunlit_flowers(img, flower_mask, rng):
    """Light the flowers of a float RGB image by the sun: 15-60 % brighter, warmer, clipped.

    The one real blossoming tree of the training data was photographed overcast; orchards in
    the sun show petals whose highlights clip to flat white.
    """
    gain = rng.uniform(1.15, 1.6) * np.array(
        [1.0, rng.uniform(0.96, 1.0), rng.uniform(0.85, 0.97)], np.float32)
    alpha = cv2.GaussianBlur(flower_mask.astype(np.float32), (5, 5), 1.0)[..., None]
    return np.minimum(img * (1.0 - alpha + alpha * gain), 1.0)


def overcast(img, rng):
    """Wash out the colours of a float RGB image and lift its blacks (a grey sky's light)."""
    grey = img.mean(axis=2, keepdims=True)
    img = grey + (img - grey) * rng.uniform(0.15, 0.6)
    lift = rng.uniform(0.0, 0.15)
    return lift + (1.0 - lift) * img


def white_balance(img, rng):
    """Apply a white balance that missed to a float RGB image: warm or cool channel gains.

    Red (up to 14 %) and blue (up to 20 %) move against each other: warm, red up and blue
    down, as under a low sun or from an auto white balance fooled by green leaves; or cool.
    Green moves by up to 3 % (a slight green/magenta tint). Petals turn cream or bluish; the
    labels stay what they were.
    """
    warmth = rng.uniform(-1.0, 1.0)
    gains = np.array([1.0 + 0.14 * warmth, rng.uniform(0.97, 1.03), 1.0 - 0.2 * warmth],
                     np.float32)
    return np.minimum(img * gains, 1.0)


def augment_photometric(image, flower_mask, rng, flower_tint=0.5, overcast_p=0.3,
                        sunlit_p=0.0, white_balance_p=0.3):
    """Return a photometrically augmented copy of a uint8 RGB portrait.

    ``flower_mask`` (bool, or None) marks the flower pixels the tint may change, with
    probability ``flower_tint``, and that the sun lights (:func:`sunlit_flowers`) with
    probability ``sunlit_p``; the overcast look applies with probability ``overcast_p``
    (never to a sunlit portrait), a missed white balance (:func:`white_balance`) with
    probability ``white_balance_p``; then :data:`CAMERA`. The labels of the portrait stay
    valid: nothing moves.
    """
    img = image.astype(np.float32) * (1.0 / 255.0)
    has_flowers = flower_mask is not None and flower_mask.any()
    if has_flowers and rng.random() < flower_tint:
        img = tint_flowers(img, flower_mask, rng)
    sunlit = has_flowers and sunlit_p > 0.0 and rng.random() < sunlit_p
    if sunlit:
        img = sunlit_flowers(img, flower_mask, rng)
    if not sunlit and rng.random() < overcast_p:
        img = overcast(img, rng)
    if rng.random() < white_balance_p:
        img = white_balance(img, rng)
    out = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    CAMERA.set_random_seed(int(rng.integers(0, 2 ** 31 - 1)))
    return np.ascontiguousarray(CAMERA(image=out)['image'])
