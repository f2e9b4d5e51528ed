"""Noise fields and real photo textures carried by installed packages (nothing downloads).

Photo textures come from scikit-image's bundled sample images (``grass``, ``gravel``,
``coffee``) and scikit-learn's ``china.jpg`` / ``flower.jpg``. Only crops without man-made
objects or flowers are used: grass and gravel for the ground, the wooden table of ``coffee``
for bark, the trees of ``china`` and the defocused green foliage around the dahlia of
``flower`` for far, out-of-focus orchard rows, the sky of ``china`` for skies.
"""

import functools

import cv2
import numpy as np

# (source, (y0, y1, x0, x1)) crops in the source image.
_CROPS = {
    'grass': ('grass', None),
    'gravel': ('gravel', None),
    'bark': ('coffee', (0, 400, 0, 110)),
    'foliage': ('china', (180, 427, 540, 640)),
    'foliage2': ('china', (330, 427, 0, 200)),
    'bokeh': ('flower', (0, 427, 0, 150)),
    'bokeh2': ('flower', (0, 427, 480, 640)),
    'sky': ('china', (0, 110, 0, 640)),
}


@functools.lru_cache(maxsize=None)
def _source(name):
    if name in ('grass', 'gravel', 'coffee'):
        import skimage.data
        image = getattr(skimage.data, name)()
    else:
        from sklearn.datasets import load_sample_image
        image = load_sample_image(name + '.jpg')
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return image[..., :3]


@functools.lru_cache(maxsize=None)
def photo_texture(name):
    """Return the named photo crop as float32 H×W×3 in [0, 1] (read-only, cached)."""
    source, box = _CROPS[name]
    image = _source(source)
    if box is not None:
        y0, y1, x0, x1 = box
        image = image[y0:y1, x0:x1]
    out = image.astype(np.float32) / 255.0
    out.setflags(write=False)
    return out


def texture_patch(rng, name, shape, period):
    """Tile a photo texture over ``shape`` (H, W), one texture period spanning ``period`` px.

    A random flip and offset come from ``rng``; returns float32 H×W×3.
    """
    tex = photo_texture(name)
    if rng.random() < 0.5:
        tex = tex[:, ::-1]
    if rng.random() < 0.5:
        tex = tex[::-1]
    th, tw = tex.shape[:2]
    factor = max(period, 4.0) / max(th, tw)
    new_h = max(4, int(round(th * factor)))
    new_w = max(4, int(round(tw * factor)))
    interp = cv2.INTER_AREA if factor < 1 else cv2.INTER_LINEAR
    tile = cv2.resize(np.ascontiguousarray(tex), (new_w, new_h), interpolation=interp)
    oy = int(rng.integers(0, new_h))
    ox = int(rng.integers(0, new_w))
    # Mirror-tile so that seams do not show: gather rows and columns of the mirrored block.
    row = np.concatenate([tile, tile[:, ::-1]], axis=1)
    block = np.concatenate([row, row[::-1]], axis=0)
    rows = (oy + np.arange(shape[0])) % block.shape[0]
    cols = (ox + np.arange(shape[1])) % block.shape[1]
    return block[rows][:, cols]


def smooth_noise(rng, shape, cells, octaves=1, persistence=0.5):
    """Band-limited noise, zero mean and unit std, H×W float32.

    ``cells`` is the (rows, cols) grid of random values of the coarsest octave; the grid does
    not depend on ``shape``, so the same seed gives the same field at every resolution. The
    octaves are summed at a working size of ~4 px per finest cell, then resized once.
    """
    cy, cx = max(2, int(cells[0])), max(2, int(cells[1]))
    fy, fx = cy << (octaves - 1), cx << (octaves - 1)
    work = (min(shape[0], 4 * fy), min(shape[1], 4 * fx))
    out = np.zeros(work, np.float32)
    amp = 1.0
    for _ in range(octaves):
        grid = rng.standard_normal((cy, cx)).astype(np.float32)
        out += amp * cv2.resize(grid, (work[1], work[0]), interpolation=cv2.INTER_CUBIC)
        amp *= persistence
        cy, cx = cy * 2, cx * 2
    if work != tuple(shape):
        out = cv2.resize(out, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    std = float(out.std())
    if std > 0:
        out = (out - float(out.mean())) / std
    return out


def fine_noise(rng, shape, sigma_px):
    """White noise blurred by ``sigma_px`` (at the target resolution), unit std, float32."""
    noise = rng.standard_normal(shape).astype(np.float32)
    if sigma_px > 0.3:
        noise = cv2.GaussianBlur(noise, (0, 0), sigma_px)
        std = float(noise.std())
        if std > 0:
            noise /= std
    return noise
