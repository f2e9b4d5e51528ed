"""Flower look-alikes of real orchards, painted into training crops as background.

On real orchard photographs the network's false flowers are soil and stones, pale gravel, sky
seen through small gaps in the canopy, hail nets and their highlights, white posts and tags,
bright roofs and walls, dandelions and other white or yellow weeds in the grass, and pale
fruit. Our renders hold none of these and the flowerless real tiles only some, so
:func:`add_distractors` paints one to three of them into a training crop. Every painted pixel
keeps its background label: they are hard negatives the network must learn to reject.

Each kind is drawn from simple shapes (ellipses, polygons, lines) coloured from the ranges
those objects take in photographs, shaded, and given the fine texture of a real flowerless
tile (its luma high-pass), so that they are not flat cartoons the network could tell apart by
their smoothness alone. Pixels labelled flower or ignore, and a margin around them, are never
painted, so a label never lies.
"""

import cv2
import numpy as np

#: The kinds of look-alike :func:`add_distractors` draws from.
KINDS = ('stones', 'sky_gaps', 'net', 'posts', 'building', 'weeds', 'pale_fruit')

#: Margin in pixels kept clear around flower and ignore pixels.
MARGIN = 3


def _hsv(h, s, v):
    """RGB float triple in [0, 1] of hue ``h`` (degrees), saturation ``s``, value ``v``."""
    pixel = np.array([[[h / 2.0, s * 255.0, v * 255.0]]], np.float32).astype(np.uint8)
    return cv2.cvtColor(pixel, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32) / 255.0


def _fine_texture(texture, shape, rng):
    """High-pass luma of the real ``texture`` tile (or noise), shape ``shape``, about ±0.05."""
    H, W = shape
    if texture is None:
        return cv2.GaussianBlur(rng.normal(0.0, 0.04, (H, W)).astype(np.float32), (0, 0), 0.7)
    luma = cv2.cvtColor(np.asarray(texture), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    luma = cv2.resize(luma, (W, H), interpolation=cv2.INTER_LINEAR)
    return 0.5 * np.clip(luma - cv2.GaussianBlur(luma, (0, 0), 1.5), -0.1, 0.1)


def _ground_texture(shape, rng, streaks=False):
    """Multi-scale noise in about [-0.5, 0.5]; ``streaks``: stretched upwards like grass."""
    H, W = shape
    out = np.zeros((H, W), np.float32)
    for sigma, weight in ((0.8, 0.5), (2.5, 0.3), (8.0, 0.2)):
        noise = rng.normal(0.0, 1.0, (H, W)).astype(np.float32)
        if streaks:
            noise = cv2.GaussianBlur(noise, (0, 0), sigmaX=sigma * 0.5, sigmaY=sigma * 2.5)
        else:
            noise = cv2.GaussianBlur(noise, (0, 0), sigma)
        out += weight * noise / max(float(noise.std()), 1e-6)
    return np.clip(out * 0.2, -0.5, 0.5)


def _fill(layer, alpha, region, colour, rng, streaks=False, strength=0.6):
    """Fill ``region`` of ``layer`` with ``colour`` modulated by ground texture."""
    shade = 1.0 + strength * _ground_texture(region.shape, rng, streaks)
    layer[region] = np.clip(colour[None, :] * shade[region][:, None], 0.0, 1.0)
    alpha[region] = 1.0


def _band(H, W, rng, low=0.3, high=0.8):
    """Bool mask of a ground band: everything below a gently sloped line."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    y0 = rng.uniform(low, high) * H
    slope = rng.uniform(-0.15, 0.15)
    return yy > y0 + slope * (xx - W / 2.0)


def _stones(layer, alpha, texture, rng):
    """Soil (sometimes) and gravel: pale grey-beige stones shaded from above."""
    H, W = alpha.shape
    band = _band(H, W, rng, 0.15, 0.75)
    bed = (_hsv(rng.uniform(20, 40), rng.uniform(0.15, 0.45), rng.uniform(0.3, 0.6))
           if rng.random() < 0.6 else
           _hsv(rng.uniform(20, 45), rng.uniform(0.0, 0.15), rng.uniform(0.45, 0.75)))
    _fill(layer, alpha, band, bed, rng)
    ys, xs = np.nonzero(band)
    if ys.size == 0:
        return
    for _ in range(int(rng.integers(20, 200))):
        k = int(rng.integers(ys.size))
        r = float(np.exp(rng.uniform(np.log(1.5), np.log(12.0))))
        axes = (max(1, int(r)), max(1, int(r * rng.uniform(0.5, 1.0))))
        angle = rng.uniform(0, 180)
        colour = _hsv(rng.uniform(15, 50), rng.uniform(0.02, 0.25), rng.uniform(0.55, 0.97))
        centre = (int(xs[k]), int(ys[k]))
        shadow = (centre[0], centre[1] + max(1, axes[1] // 3))
        cv2.ellipse(layer, shadow, axes, angle, 0, 360, (colour * 0.45).tolist(), -1)
        cv2.ellipse(alpha, shadow, axes, angle, 0, 360, 1.0, -1)
        cv2.ellipse(layer, centre, axes, angle, 0, 360, colour.tolist(), -1)
        cv2.ellipse(alpha, centre, axes, angle, 0, 360, 1.0, -1)
        top = (centre[0] - axes[0] // 4, centre[1] - axes[1] // 3)
        small = (max(1, axes[0] // 2), max(1, axes[1] // 2))
        cv2.ellipse(layer, top, small, angle, 0, 360, np.minimum(colour * 1.12, 1).tolist(),
                    -1)


def _sky_gaps(layer, alpha, texture, rng):
    """Small flat bright holes in the canopy: white, overcast or pale blue sky."""
    H, W = alpha.shape
    for _ in range(int(rng.integers(3, 25))):
        cy, cx = int(rng.integers(H)), int(rng.integers(W))
        v = rng.uniform(0.85, 1.0)
        colour = (_hsv(rng.uniform(195, 225), rng.uniform(0.1, 0.35), v)
                  if rng.random() < 0.4 else np.full(3, v, np.float32))
        for _ in range(int(rng.integers(1, 5))):
            r = int(np.exp(rng.uniform(np.log(2.0), np.log(12.0))))
            centre = (int(cx + rng.normal(0, r)), int(cy + rng.normal(0, r)))
            cv2.circle(layer, centre, r, colour.tolist(), -1)
            cv2.circle(alpha, centre, r, 1.0, -1)


def _net(layer, alpha, texture, rng):
    """Paint a hail net: a rotated grid of thin dark or pale lines with bright highlights."""
    H, W = alpha.shape
    spacing = rng.uniform(6.0, 30.0)
    theta = rng.uniform(0, np.pi / 2)
    v = rng.uniform(0.08, 0.3) if rng.random() < 0.5 else rng.uniform(0.7, 0.95)
    colour = np.full(3, v, np.float32)
    opacity = rng.uniform(0.35, 0.85)
    lines = np.zeros((2 * H, 2 * W), np.float32)  # drawn at 2x, then averaged: anti-aliased
    reach = 2.0 * np.hypot(H, W)
    for direction in (theta, theta + np.pi / 2 + rng.uniform(-0.2, 0.2)):
        d = np.array([np.cos(direction), np.sin(direction)])
        n = np.array([-d[1], d[0]])
        for t in np.arange(-reach, reach, 2 * spacing):
            p0 = (W, H) + t * n - reach * d
            p1 = (W, H) + t * n + reach * d
            cv2.line(lines, tuple(int(c) for c in p0), tuple(int(c) for c in p1), 1.0,
                     int(rng.integers(1, 3)))
    lines = cv2.resize(lines, (W, H), interpolation=cv2.INTER_AREA)
    part = _band(H, W, rng, -0.5, 0.5) if rng.random() < 0.5 else np.ones((H, W), bool)
    layer[:] = np.where(((lines > 0) & part)[..., None], colour, layer)
    alpha[:] = np.maximum(alpha, lines * opacity * part)
    on_line = np.flatnonzero((lines > 0.4) & part)
    for k in rng.choice(on_line, size=min(on_line.size, int(rng.integers(0, 40))),
                        replace=False) if on_line.size else ():
        y, x = divmod(int(k), W)
        cv2.circle(layer, (x, y), int(rng.integers(1, 3)), (1.0, 1.0, 1.0), -1)
        cv2.circle(alpha, (x, y), int(rng.integers(1, 3)), 1.0, -1)


def _posts(layer, alpha, texture, rng):
    """White or concrete posts (shaded like cylinders) and small white tags."""
    H, W = alpha.shape
    for _ in range(int(rng.integers(1, 4))):
        width = int(rng.integers(4, 30))
        x0 = int(rng.integers(-width // 2, W))
        top = int(rng.integers(0, H // 2)) if rng.random() < 0.5 else 0
        tilt = rng.uniform(-0.08, 0.08)
        v = rng.uniform(0.6, 0.97)
        for y in range(top, H):
            x = int(x0 + tilt * (y - top))
            lo, hi = max(0, x), min(W, x + width)
            if hi <= lo:
                continue
            across = (np.arange(lo, hi) - x + 0.5) / width
            shade = 0.7 + 0.3 * np.sin(np.pi * across)
            layer[y, lo:hi] = v * shade[:, None]
            alpha[y, lo:hi] = 1.0
    for _ in range(int(rng.integers(0, 5))):
        h, w = int(rng.integers(3, 13)), int(rng.integers(3, 13))
        y, x = int(rng.integers(H)), int(rng.integers(W))
        layer[y:y + h, x:x + w] = rng.uniform(0.85, 1.0)
        alpha[y:y + h, x:x + w] = 1.0


def _building(layer, alpha, texture, rng):
    """Paint a farm building behind the row: pale wall, bright roof, dark windows."""
    H, W = alpha.shape
    w = int(W * rng.uniform(0.3, 1.0))
    x0 = int(rng.integers(0, max(1, W - w + 1)))
    roof_y = int(H * rng.uniform(0.0, 0.35))
    wall_y = roof_y + int(H * rng.uniform(0.05, 0.2))
    bottom = min(H, wall_y + int(H * rng.uniform(0.15, 0.5)))
    roof = (_hsv(rng.uniform(0, 25), rng.uniform(0.3, 0.7), rng.uniform(0.5, 0.8))
            if rng.random() < 0.3 else np.full(3, rng.uniform(0.75, 1.0), np.float32))
    wall = _hsv(rng.uniform(20, 50), rng.uniform(0.0, 0.2), rng.uniform(0.6, 0.92))
    layer[roof_y:wall_y, x0:x0 + w] = roof
    layer[wall_y:bottom, x0:x0 + w] = wall
    alpha[roof_y:bottom, x0:x0 + w] = 1.0
    size = int(rng.integers(4, 16))
    for y in range(wall_y + size, bottom - size, 3 * size):
        for x in range(x0 + size, x0 + w - size, 3 * size):
            layer[y:y + size, x:x + size] = rng.uniform(0.05, 0.3)


def _weeds(layer, alpha, texture, rng):
    """Grass with dandelions, dandelion clocks and small white daisies."""
    H, W = alpha.shape
    band = _band(H, W, rng, 0.1, 0.7)
    grass = _hsv(rng.uniform(70, 110), rng.uniform(0.35, 0.7), rng.uniform(0.25, 0.55))
    _fill(layer, alpha, band, grass, rng, streaks=True, strength=0.9)
    ys, xs = np.nonzero(band)
    if ys.size == 0:
        return
    for _ in range(int(rng.integers(5, 60))):
        k = int(rng.integers(ys.size))
        centre = (int(xs[k]), int(ys[k]))
        r = int(rng.integers(2, 9))
        kind = rng.random()
        if kind < 0.45:      # dandelion: saturated yellow
            colour = _hsv(rng.uniform(42, 56), rng.uniform(0.75, 1.0), rng.uniform(0.8, 1.0))
            cv2.circle(layer, centre, r, colour.tolist(), -1)
        elif kind < 0.7:     # dandelion clock: a pale grey-white puff
            cv2.circle(layer, centre, r, np.full(3, rng.uniform(0.75, 0.95)).tolist(), -1)
        else:                # daisy: white petals round a yellow heart
            cv2.circle(layer, centre, r, np.full(3, rng.uniform(0.85, 1.0)).tolist(), -1)
            cv2.circle(layer, centre, max(1, r // 3), _hsv(48, 0.9, 0.9).tolist(), -1)


def _pale_fruit(layer, alpha, texture, rng):
    """Pale green or yellow fruit with a specular highlight."""
    H, W = alpha.shape
    for _ in range(int(rng.integers(1, 8))):
        r = int(rng.integers(5, 26))
        centre = (int(rng.integers(W)), int(rng.integers(H)))
        colour = _hsv(rng.uniform(50, 85), rng.uniform(0.25, 0.6), rng.uniform(0.6, 0.9))
        cv2.circle(layer, centre, r, (colour * 0.8).tolist(), -1)
        cv2.circle(layer, (centre[0] - r // 5, centre[1] - r // 5), max(1, int(r * 0.75)),
                   colour.tolist(), -1)
        cv2.circle(layer, (centre[0] - r // 3, centre[1] - r // 3), max(1, r // 6),
                   (1.0, 1.0, 1.0), -1)
        cv2.circle(alpha, centre, r, 1.0, -1)


_PAINTERS = {'stones': _stones, 'sky_gaps': _sky_gaps, 'net': _net, 'posts': _posts,
             'building': _building, 'weeds': _weeds, 'pale_fruit': _pale_fruit}


def add_distractors(image, target, rng, texture=None, count=(1, 3), kinds=KINDS):
    """Return ``image`` with ``count`` kinds of flower look-alike painted on its background.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        RGB training crop.
    target : (H, W) ndarray
        Its labels; only pixels labelled 0 (background) farther than :data:`MARGIN` px from
        any other label are painted, so the labels stay true unchanged.
    rng : numpy.random.Generator
        Every random choice comes from it.
    texture : (h, w, 3) uint8 ndarray, optional
        A real flowerless tile whose fine texture the painted objects take on.
    count : (int, int)
        Inclusive range of how many different kinds to paint.
    kinds : sequence of str
        The kinds to draw from (:data:`KINDS`).

    Returns
    -------
    (H, W, 3) uint8 ndarray
    """
    image = np.asarray(image)
    target = np.asarray(target)
    if image.ndim != 3 or image.shape[2] != 3 or target.shape != image.shape[:2]:
        raise ValueError(f'add_distractors: expected an RGB image and a label map of its '
                         f'size, got {image.shape} and {target.shape}')
    unknown = sorted(set(kinds) - set(KINDS))
    if unknown or not len(kinds):
        raise ValueError(f'kinds: expected some of {KINDS}, got {list(kinds)}')
    H, W = target.shape
    layer = image.astype(np.float32) / 255.0
    alpha = np.zeros((H, W), np.float32)
    n = int(rng.integers(count[0], count[1] + 1))
    for kind in rng.choice(list(kinds), size=min(n, len(kinds)), replace=False):
        _PAINTERS[str(kind)](layer, alpha, texture, rng)
    if not alpha.any():
        return image.copy()
    layer += (_fine_texture(texture, (H, W), rng) * (alpha > 0))[..., None]
    # Soft edges, then nothing at all on or near a flower (or ignored) pixel.
    alpha = cv2.GaussianBlur(alpha, (0, 0), rng.uniform(0.5, 1.2))
    protected = cv2.dilate((target != 0).astype(np.uint8),
                           np.ones((2 * MARGIN + 1, 2 * MARGIN + 1), np.uint8))
    alpha[protected > 0] = 0.0
    a = alpha[..., None]
    out = image.astype(np.float32) / 255.0 * (1.0 - a) + np.clip(layer, 0.0, 1.0) * a
    return np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)
