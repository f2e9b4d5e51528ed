"""Copy-paste compositing: blossoms on real backgrounds (Ghiasi et al., CVPR 2021).

:func:`composite_blossoms` pastes blossom :class:`~flower_seg_ros.core.training.sources.Cutout`
objects onto a real flowerless tile and returns the image and its flower mask. The blossoms
are made to belong to the tile rather than to our renderer:

* **where**: in clusters of 2-12 along a line (a branch) centred on canopy pixels (dense bloom
  is clusters that overlap); the
  placement map (:func:`placement_map`) excludes bright, blue or colourless sky, except for a
  few blossoms per tile that go anywhere (real blossoms do stand against sky gaps);
* **size**: one diameter per cluster drawn from ``diameter`` (8-60 network px: phone and
  vehicle cameras at 1-6 m), each blossom within ±20 % of it, at a random rotation;
* **light**: the blossom's bright part is set to the tile's white point, dimmed by the shade
  around it and at random; its white balance follows the tile's channel means, weakly
  (:func:`tile_statistics`). A share of the clusters is lit by the sun instead
  (:data:`LOOKS`): brighter than the tile's white point so that the highlights clip, warmer,
  often crossed by the hard edge of a leaf's shadow; another share is backlit: dim petals
  with a bright rim, as blossoms look against a bright sky;
* **against the sky**: a share of the clusters is centred on sky-like pixels
  (``sky_clusters``), because real blossoms stand in front of sky gaps, nets and rows behind;
* **camera**: blurred to the tile's sharpness, given the tile's noise level, soft alpha edges.

:func:`replace_background` puts real pixels into the sky and ground of a rendered portrait
(the real tiles hold the gravel, stones, nets, posts and sky gaps our renderer lacks).
"""

import cv2
import numpy as np

#: Fraction of the blossoms placed anywhere, sky included (the rest go onto canopy pixels).
ANYWHERE_FRACTION = 0.15
#: How a pasted blossom is lit: the tile's diffuse light, direct sun, or from behind.
LOOKS = ('diffuse', 'sunlit', 'backlit')


def tile_statistics(tile):
    """Return the light and camera figures of a uint8 RGB tile the pasted blossoms follow.

    ``luminance`` (mean Rec. 601 luma in [0, 1]), ``white_point`` (its 99th percentile),
    ``channel_gain`` (per-channel mean over the
    mean of the channels: the white balance), ``sharpness`` (variance of the Laplacian of the
    luma, in 8-bit units) and ``noise`` (robust sigma of the luma's high-pass, in [0, 1]).
    """
    tile = np.asarray(tile)
    luma = cv2.cvtColor(tile, cv2.COLOR_RGB2GRAY).astype(np.float32)
    means = tile.reshape(-1, 3).mean(axis=0).astype(np.float32)
    gain = means / max(float(means.mean()), 1.0)
    high = luma - cv2.GaussianBlur(luma, (0, 0), 1.0)
    noise = 1.4826 * float(np.median(np.abs(high - np.median(high)))) / 255.0
    return {'luminance': float(luma.mean()) / 255.0,
            'white_point': float(np.percentile(luma, 99)) / 255.0, 'channel_gain': gain,
            'sharpness': float(cv2.Laplacian(luma, cv2.CV_32F).var()), 'noise': noise}


def placement_map(tile):
    """Bool map of the canopy pixels of a uint8 RGB tile: everything but sky-like pixels.

    Sky-like: bright (HSV value > 0.7) and either colourless (saturation < 0.22) or blue (hue
    180-260°), judged on a slightly blurred copy so single bright leaves stay canopy.
    """
    hsv = cv2.cvtColor(cv2.GaussianBlur(tile, (5, 5), 0), cv2.COLOR_RGB2HSV_FULL)
    h = hsv[..., 0].astype(np.float32) * (360.0 / 256.0)
    s = hsv[..., 1].astype(np.float32) / 255.0
    v = hsv[..., 2].astype(np.float32) / 255.0
    sky = (v > 0.7) & ((s < 0.22) | ((h >= 180.0) & (h <= 260.0)))
    return ~sky


def _fit_cutout(cutout, diameter, angle):
    """Resize ``cutout`` so its opaque part is ``diameter`` px across, rotated by ``angle``."""
    factor = diameter / max(cutout.diameter, 1.0)
    h, w = cutout.alpha.shape
    size = (max(1, int(round(w * factor))), max(1, int(round(h * factor))))
    interp = cv2.INTER_AREA if factor < 1.0 else cv2.INTER_LINEAR
    rgb = cv2.resize(cutout.rgb, size, interpolation=interp).astype(np.float32) / 255.0
    alpha = cv2.resize(cutout.alpha, size, interpolation=interp)
    side = int(np.ceil(np.hypot(*size))) + 2
    rot = cv2.getRotationMatrix2D((size[0] / 2.0, size[1] / 2.0), angle, 1.0)
    rot[:, 2] += ((side - size[0]) / 2.0, (side - size[1]) / 2.0)
    rgb = cv2.warpAffine(rgb, rot, (side, side), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    alpha = cv2.warpAffine(alpha, rot, (side, side), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return rgb, np.clip(alpha, 0.0, 1.0)


def paste(canvas, mask, cutout, center, diameter, angle, light, rng, look='diffuse'):
    """Paste ``cutout`` into the float RGB ``canvas`` at ``center`` (y, x); mark ``mask``.

    ``light`` is :func:`tile_statistics` of the background; with the ``'diffuse'`` look the
    blossom's brightness follows the background's mean luma around ``center``; ``'sunlit'``
    sets its bright part at or above full scale (the highlights clip), warms it
    and, half the time, darkens one side of a straight shadow edge across it; ``'backlit'``
    dims it to 35-60 % and brightens its rim. Pixels where the pasted alpha exceeds 0.5
    become flower in ``mask`` (uint8). Returns False when nothing landed inside the canvas.
    """
    if look not in LOOKS:
        raise ValueError(f'look: expected one of {LOOKS}, got {look!r}')
    rgb, alpha = _fit_cutout(cutout, diameter, angle)
    side = alpha.shape[0]
    H, W = mask.shape
    y0, x0 = int(center[0]) - side // 2, int(center[1]) - side // 2
    cy0, cx0, cy1, cx1 = max(0, y0), max(0, x0), min(H, y0 + side), min(W, x0 + side)
    if cy1 <= cy0 or cx1 <= cx0:
        return False
    rgb = rgb[cy0 - y0:cy1 - y0, cx0 - x0:cx1 - x0]
    alpha = alpha[cy0 - y0:cy1 - y0, cx0 - x0:cx1 - x0]
    # Light: a blossom in a shaded part of the canopy is darker than one in the sun.
    # The tile's white point (its brightest pixels) stands for the illumination, the mean
    # around the blossom for shade; the grey-world gain is applied weakly, because a tile's
    # mean colour is mostly its content (green leaves), not its light.
    r = max(8, int(1.5 * diameter))
    around = canvas[max(0, cy0 - r):cy1 + r, max(0, cx0 - r):cx1 + r]
    local = float(around.mean()) if around.size else light['luminance']
    # Petals are among the brightest things in an orchard photograph: the blossom's bright
    # part (90th percentile of its luma) is set to the tile's exposure, dimmed at random.
    shade = np.clip((local / 0.45) ** 0.3, 0.8, 1.05)
    exposure = np.clip((light['white_point'] / 0.9) ** 0.5, 0.65, 1.05)
    opaque = alpha > 0.5
    luma = rgb @ np.array([0.299, 0.587, 0.114], np.float32)
    bright = float(np.percentile(luma[opaque], 90)) if opaque.any() else 0.9
    if look == 'sunlit':
        # in direct sun white petals are the brightest thing in view: they reach the
        # sensor's ceiling whatever the exposure of the rest
        target = rng.uniform(1.0, 1.35)
    elif look == 'backlit':
        target = 0.92 * exposure * rng.uniform(0.35, 0.6)
    else:
        target = 0.92 * exposure * shade * rng.uniform(0.6, 1.05)
    brightness = np.clip(target / max(bright, 1e-3), 0.3, 3.0)
    gain = np.clip(light['channel_gain'] ** 0.15, 0.93, 1.07)
    rgb = rgb * (brightness * gain)
    if look == 'sunlit':
        # sunlight is warmer than the sky's light; a leaf's shadow has a hard edge
        rgb = rgb * np.array([1.0, rng.uniform(0.95, 1.0), rng.uniform(0.82, 0.96)], np.float32)
        if rng.random() < 0.5:
            rgb = rgb * _shadow_edge(rgb.shape[:2], rng)[..., None]
    elif look == 'backlit':
        rim = np.clip(alpha - cv2.erode(alpha, np.ones((3, 3), np.uint8)), 0.0, 1.0)
        rgb = rgb + rng.uniform(0.2, 0.5) * rim[..., None]
    # Camera: the tile's sharpness and noise.
    sigma = rng.uniform(0.3, 0.9) * (1.6 if light['sharpness'] < 60.0 else 1.0)
    rgb = cv2.GaussianBlur(rgb, (0, 0), sigma)
    alpha = cv2.GaussianBlur(alpha, (0, 0), 0.5 + 0.5 * sigma)
    rgb = rgb + rng.normal(0.0, light['noise'], rgb.shape).astype(np.float32)
    a = alpha[..., None]
    region = canvas[cy0:cy1, cx0:cx1]
    region *= 1.0 - a
    region += a * np.clip(rgb, 0.0, 1.0)
    landed = alpha > 0.5
    mask[cy0:cy1, cx0:cx1][landed] = 1
    return bool(landed.any())


def _shadow_edge(shape, rng):
    """Float map of ``shape``: 1 on one side of a random straight edge, 0.45-0.75 beyond."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    theta = rng.uniform(0.0, 2.0 * np.pi)
    offset = rng.uniform(-0.3, 0.3) * max(h, w)
    d = (yy - h / 2.0) * np.sin(theta) + (xx - w / 2.0) * np.cos(theta) - offset
    dark = rng.uniform(0.45, 0.75)
    return dark + (1.0 - dark) * np.clip(d + 0.5, 0.0, 1.0)


def composite_blossoms(tile, cutouts, rng, clusters=(1, 5), per_cluster=(2, 12),
                       diameter=(8.0, 60.0), looks=(1.0, 0.0, 0.0), sky_clusters=0.0):
    """Paste clusters of blossoms onto a uint8 RGB ``tile``; return ``(image, mask uint8)``.

    ``clusters`` and ``per_cluster`` are inclusive integer ranges, ``diameter`` the range of
    the cluster diameters in pixels (drawn log-uniformly, so small blossoms are as common as
    large ones). ``cutouts`` is a non-empty sequence of :class:`Cutout`. Each cluster is lit
    one of the :data:`LOOKS` ways, drawn with the probabilities ``looks``; with probability
    ``sky_clusters`` a cluster is centred on a sky-like pixel (when the tile has any).
    """
    if not len(cutouts):
        raise ValueError('cutouts: at least one blossom cut-out is needed')
    looks = np.asarray(looks, np.float64)
    if looks.shape != (len(LOOKS),) or looks.min() < 0 or not looks.sum() > 0:
        raise ValueError(f'looks: expected {len(LOOKS)} non-negative probabilities, got '
                         f'{tuple(looks)}')
    if not 0.0 <= sky_clusters <= 1.0:
        raise ValueError(f'sky_clusters: expected a probability in [0, 1], got {sky_clusters}')
    looks = looks / looks.sum()
    tile = np.asarray(tile)
    H, W = tile.shape[:2]
    light = tile_statistics(tile)
    canopy = placement_map(tile)
    canopy_idx = np.flatnonzero(canopy)
    sky_idx = np.flatnonzero(~canopy)
    canvas = tile.astype(np.float32) / 255.0
    mask = np.zeros((H, W), np.uint8)
    for _ in range(int(rng.integers(clusters[0], clusters[1] + 1))):
        d0 = float(np.exp(rng.uniform(np.log(diameter[0]), np.log(diameter[1]))))
        look = LOOKS[int(rng.choice(len(LOOKS), p=looks))]
        against_sky = bool(sky_clusters) and sky_idx.size and rng.random() < sky_clusters
        if against_sky:
            cy, cx = divmod(int(sky_idx[rng.integers(sky_idx.size)]), W)
        elif canopy_idx.size and rng.random() > ANYWHERE_FRACTION:
            cy, cx = divmod(int(canopy_idx[rng.integers(canopy_idx.size)]), W)
        else:
            cy, cx = int(rng.integers(H)), int(rng.integers(W))
        theta = rng.uniform(0.0, np.pi)
        direction = np.array([np.sin(theta), np.cos(theta)])
        normal = np.array([direction[1], -direction[0]])
        length = d0 * rng.uniform(1.5, 5.0)
        for _ in range(int(rng.integers(per_cluster[0], per_cluster[1] + 1))):
            anywhere = against_sky or rng.random() < ANYWHERE_FRACTION
            for _attempt in range(4):
                t = rng.uniform(-1.0, 1.0) * length
                y, x = np.array([cy, cx]) + t * direction + rng.normal(0, 0.3 * d0) * normal
                y, x = int(np.clip(y, 0, H - 1)), int(np.clip(x, 0, W - 1))
                if anywhere or canopy[y, x]:
                    break
            else:
                continue
            cut = cutouts[int(rng.integers(len(cutouts)))]
            paste(canvas, mask, cut, (y, x), d0 * rng.uniform(0.8, 1.2),
                  rng.uniform(0.0, 360.0), light, rng, look=look)
    image = np.clip(canvas * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return image, mask


def replace_background(image, region, background, feather=1.5):
    """Return ``image`` with the pixels of ``region`` (bool) taken from ``background``.

    Both images are uint8 RGB of the same shape; the seam is feathered by a Gaussian of
    ``feather`` px so no hard outline gives the replacement away.
    """
    if image.shape != background.shape or region.shape != image.shape[:2]:
        raise ValueError(f'replace_background: shapes differ: image {image.shape}, region '
                         f'{region.shape}, background {background.shape}')
    alpha = cv2.GaussianBlur(region.astype(np.float32), (0, 0), feather)[..., None]
    out = image.astype(np.float32) * (1.0 - alpha) + background.astype(np.float32) * alpha
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)
