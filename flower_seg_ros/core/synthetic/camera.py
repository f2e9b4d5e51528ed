"""The camera: class textures, colour grading, defocus, motion blur, noise and JPEG.

``apply_camera`` turns the drawn float image into the uint8 frame a camera would give (texture
and grain per class, vignetting, white balance and saturation, haze, defocus and motion blur,
shot-like sensor noise, a tone curve); ``jpeg_round_trip`` adds the JPEG compression of the
camera profile.
"""

import math

import cv2
from flower_seg_ros.core.synthetic import textures as _tex
from flower_seg_ros.core.synthetic.primitives import BRANCH, gaussian_blur
import numpy as np

# Per-class amplitude of the medium-scale texture and of the fine grain (multiplicative).
_TEXTURE_AMP = np.array([0.02, 0.10, 0.0, 0.08, 0.0, 0.0, 0.0], np.float32)
_GRAIN_AMP = np.array([0.0, 0.05, 0.03, 0.04, 0.01, 0.025, 0.025], np.float32)


def apply_camera(rng, prof, desc, image, labels, s):
    """Class textures, grading, blur, noise; float32 in, uint8 out (before JPEG)."""
    shape = labels.shape
    h, w = shape
    tex = _tex.smooth_noise(rng, shape, (60, 90), octaves=2)
    fine = _tex.fine_noise(rng, shape, 0.6)
    gain = 1.0 + _TEXTURE_AMP[labels] * tex + _GRAIN_AMP[labels] * fine
    br = labels == BRANCH
    if br.any():
        bark = _tex.texture_patch(rng, 'bark', shape, 300 * s).mean(axis=2)
        bark = bark / max(float(bark.mean()), 1e-3)
        gain = np.where(br, gain * (0.6 + 0.4 * bark), gain)
    # Vignetting, folded into the same gain map.
    yy = np.linspace(-1, 1, h, dtype=np.float32)[:, None] ** 2
    xx = np.linspace(-1, 1, w, dtype=np.float32)[None, :] ** 2
    gain *= 1.0 - desc['vignette'] * 0.5 * (xx + yy)
    image = image * gain[..., None]
    # White balance and saturation as one 3×3 colour matrix.
    k = float(desc['saturation_gain'])
    matrix = (k * np.eye(3) + (1 - k) / 3.0 * np.ones((3, 3))) @ np.diag(desc['white_balance'])
    image = cv2.transform(image, matrix.astype(np.float32))
    # Spatially varying saturation (materials, light, haze): widens the saturation spread the
    # way real frames have it.
    if prof.sat_variation > 0:
        field = _tex.smooth_noise(rng, shape, (5, 8), octaves=3)
        factor = np.exp(prof.sat_variation * field)
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)[..., None]
        image = grey + (image - grey) * factor[..., None]
    # Veiling glare / haze (phone cameras, backlight): lifts blacks, washes colours out.
    if desc['haze'] > 0:
        veil = np.float32(desc['haze']) * float(np.percentile(image[::7, ::7], 90))
        image = image * np.float32(1.0 - desc['haze']) + veil
    # Defocus and motion blur.
    image = gaussian_blur(image, desc['blur'] * s)
    length, angle = desc['motion']
    length *= s
    if length >= 1.5:
        n = int(math.ceil(length)) | 1
        kernel = np.zeros((n, n), np.float32)
        c = n // 2
        dx, dy = math.cos(angle) * length / 2, math.sin(angle) * length / 2
        cv2.line(kernel, (int(round((c - dx) * 16)), int(round((c - dy) * 16))),
                 (int(round((c + dx) * 16)), int(round((c + dy) * 16))), 1.0, 1, cv2.LINE_AA, 4)
        kernel /= kernel.sum()
        image = cv2.filter2D(image, -1, kernel)
    # Sensor noise (shot-noise-like: grows with brightness), scaled with resolution: averaging
    # s^-2 native pixels into one leaves ~s of the native noise; a floor keeps some grain.
    sig = prof.noise_sigma * max(s, 0.4)
    lum = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    amp = np.sqrt(np.clip(lum, 0.02, 1.0) * 2.0) * sig
    noise = rng.standard_normal(image.shape, dtype=np.float32)
    image += noise * amp[..., None]
    out = cv2.convertScaleAbs(np.clip(image, 0, 1), alpha=255.0)
    # Tone curve as a lookup table on 8-bit values.
    lut = np.clip(255.0 * (np.arange(256) / 255.0) ** desc['gamma'] + 0.5, 0, 255)
    return cv2.LUT(out, lut.astype(np.uint8))


def jpeg_params(quality, scale=1.0):
    """``cv2.imwrite`` parameters of the camera's JPEG at render ``scale`` (of native).

    Cameras subsample chroma 4:2:0 at native resolution; a frame rendered at half size or
    less stands for a native frame downscaled, where that chroma blur falls below a pixel, so
    it is encoded 4:4:4 (otherwise small flowers would lose their colour to the leaves).
    """
    sampling = (cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420 if scale > 0.75
                else cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444)
    return [cv2.IMWRITE_JPEG_QUALITY, int(quality), cv2.IMWRITE_JPEG_SAMPLING_FACTOR, sampling]


def jpeg_round_trip(image, quality, scale):
    """Encode ``image`` (uint8 RGB) as the camera's JPEG and decode it again."""
    ok, buf = cv2.imencode('.jpg', cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                           jpeg_params(quality, scale))
    if not ok:                               # pragma: no cover - OpenCV always encodes uint8
        raise RuntimeError('JPEG encoding failed')
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
