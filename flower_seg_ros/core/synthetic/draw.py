"""Rasterising a scene description at the requested shape.

The background (sky, far orchard rows, ground, or the AppleB panel) is painted first, then the
wires, the z-sorted objects (branches, leaves, flowers, buds) and last the defocused leaves in
front of the lens. Drawing uses OpenCV (anti-aliased polygons, sub-pixel coordinates) and writes
the class ids into ``labels`` alongside the colours; Python loops run over objects (a few
thousand calls to ``cv2.fillPoly``), never over pixels.
"""

import math

import cv2
from flower_seg_ros.core.synthetic import textures as _tex
from flower_seg_ros.core.synthetic.primitives import (
    affine, BRANCH, BUD, CIRCLE, CIRCLE_SMALL, FLOWER, gaussian_blur, GROUND, HALF_LEAF_OUTLINE,
    hsv_to_rgb, LEAF, LEAF_OUTLINE, PANEL, SKY)
import numpy as np

_SHIFT = 3                      # sub-pixel bits for cv2 drawing
_ONE = 1 << _SHIFT


def _color255(rgb):
    return tuple(min(255.0, max(0.0, float(c) * 255.0)) for c in rgb)


def _field_at(grid, x, y, hn, wn):
    fh, fw = grid.shape
    iy = np.clip((np.asarray(y) / hn * fh).astype(int), 0, fh - 1)
    ix = np.clip((np.asarray(x) / wn * fw).astype(int), 0, fw - 1)
    return grid[iy, ix]


def _to_px(points, sx, sy):
    return np.round(points * np.array([sx, sy]) * _ONE).astype(np.int32)


# ------------------------------------------------------------------------------- background

def render_background(rng, prof, desc, shape, s):
    """Sky, far orchard rows, ground (or the AppleB panel): float32 image and labels.

    The background is out of focus, so it is painted at a reduced size (factor ``f`` from its
    blur) and upsampled; the labels are computed at full size from the same curves.
    """
    h, w = shape
    sigma = desc['far_blur'] * s
    f = float(np.clip(sigma / 1.5, 1.0, 4.0))
    bh, bw = max(8, int(math.ceil(h / f))), max(8, int(math.ceil(w / f)))
    sb = s * bh / h
    yy = (np.arange(bh, dtype=np.float32) + 0.5) / bh
    # Sky: gradient and clouds.
    t = yy[:, None, None]
    sky = (desc['sky_top'][None, None] * (1 - t) + desc['sky_bottom'][None, None] * t).astype(
        np.float32)
    cloud = _tex.smooth_noise(rng, (bh, bw), (4, 6), octaves=4)
    amount = np.clip((cloud - (1.0 - 2.0 * desc['clouds'])) * 0.8, 0, 1)[..., None]
    white = desc['cloud_colour'].astype(np.float32)
    image = sky + (white - sky) * amount
    # Far orchard rows along the horizon (photo foliage texture, blossom speckles, trunks),
    # then the ground; all defocused together.
    horizon = desc['horizon'] + 0.03 * _tex.smooth_noise(rng, (1, bw), (1, 8), octaves=3)[0]
    wave = _tex.smooth_noise(rng, (1, bw), (1, 12), octaves=3)[0]
    centres, widths, depth = desc['far_crowns']
    xs = np.linspace(0, 1, bw)[:, None]
    crowns = np.exp(-0.5 * ((xs - centres[None]) / widths[None]) ** 2).max(axis=1)
    top = horizon - desc['far_band'] * (1 - depth + depth * crowns + 0.1 * wave)
    r0 = int(np.clip(np.floor(top.min() * bh), 0, bh))
    r1 = int(np.clip(np.ceil(horizon.max() * bh), 0, bh))
    if r1 > r0:
        far = _tex.texture_patch(rng, desc['far_texture'], (r1 - r0, bw),
                                 desc['far_period'] * sb)
        lum = far.mean(axis=2, keepdims=True)
        far = desc['far_colour'][None, None].astype(np.float32) * (
            0.35 + 0.65 * lum / max(float(lum.mean()), 1e-3))
        row = yy[r0:r1, None]
        far_mask = (row >= top[None, :]) & (row < horizon[None, :])
        image[r0:r1][far_mask] = far[far_mask]
    g0 = int(np.clip(np.floor(horizon.min() * bh), 0, bh))
    if g0 < bh:
        ground = _tex.texture_patch(rng, desc['ground_texture'], (bh - g0, bw),
                                    desc['ground_period'] * sb)
        glum = ground.mean(axis=2, keepdims=True)
        patches = _tex.smooth_noise(rng, (bh - g0, bw), (3, 8), octaves=3)
        mix = np.clip(0.5 + 1.5 * (patches + desc['ground_mix']), 0, 1)[..., None]
        colour = desc['ground_colour'][None, None] * (1 - mix) + desc['ground_colour2'][
            None, None] * mix
        ground = colour.astype(np.float32) * (0.45 + 0.55 * glum / max(float(glum.mean()), 1e-3))
        ground *= (0.8 + 0.35 * yy[g0:, None, None])
        ground_mask = yy[g0:, None] >= horizon[None, :]
        image[g0:][ground_mask] = ground[ground_mask]
    xs_b = np.linspace(0, 1, bw)
    for x, width, val in desc['far_trunks']:
        th = max(1, int(round(width * sb)))
        yt = int(np.interp(x, xs_b, top) * bh * _ONE)
        yb = int(np.interp(x, xs_b, horizon) * bh * _ONE)
        x0 = int(x * bw * _ONE)
        cv2.line(image, (x0, yt), (x0, yb), (val, val * 0.95, val * 0.9), th, cv2.LINE_8, _SHIFT)
    # Fallen petals on the ground (white specks that are not flowers).
    fallen = desc['fallen_petals']
    if len(fallen):
        fy = horizon.min() + fallen[:, 1] * (1.0 - horizon.min())
        rad = max(1.0, desc['petal_r'] * sb)
        col = tuple(float(c) for c in desc['petal_colour'])
        for x, y, a in zip(fallen[:, 0] * bw, fy * bh, fallen[:, 2]):
            cv2.ellipse(image, (int(x * _ONE), int(y * _ONE)),
                        (int(rad * _ONE), int(rad * 0.6 * _ONE)), float(a), 0, 360, col, -1,
                        cv2.LINE_AA, _SHIFT)
    if 'dandelions' in desc:
        _dandelions(image, desc, horizon, bw, bh, sb)
    sp = desc['far_specks']
    if len(sp):
        t0 = np.interp(sp[:, 0], xs_b, top)
        ys = (t0 + sp[:, 1] * (np.interp(sp[:, 0], xs_b, horizon) - t0)) * bh
        xs = sp[:, 0] * bw
        rad = max(1, int(round(desc['far_speck_r'] * sb)))
        col = tuple(float(c) for c in desc['far_speck_colour'])
        for x, y in zip(xs.astype(int), ys.astype(int)):
            cv2.circle(image, (int(x), int(y)), rad, col, -1, cv2.LINE_8)
    image = gaussian_blur(image, sigma * bh / h)
    if (bh, bw) != (h, w):
        image = cv2.resize(image, (w, h), interpolation=cv2.INTER_LINEAR)
    # Labels at full size from the same curves.
    xs_f = np.linspace(0, 1, w)
    top_f = np.interp(xs_f, xs_b, top).astype(np.float32)
    hor_f = np.interp(xs_f, xs_b, horizon).astype(np.float32)
    row = ((np.arange(h, dtype=np.float32) + 0.5) / h)[:, None]
    labels = np.full((h, w), SKY, np.uint8)
    labels[(row >= top_f[None, :]) & (row < hor_f[None, :])] = LEAF
    labels[row >= hor_f[None, :]] = GROUND
    if 'hail_net' in desc:
        image = _hail_net(image, labels == SKY, desc['hail_net'], top_f, s)
    if prof.panel:
        y0 = max(0, int(round(desc['panel_top'] * h)))
        y1 = min(h, int(round(desc['panel_bottom'] * h)))
        if y1 > y0:
            image[y0:y1] = _panel(rng, desc, (y1 - y0, w))
            labels[y0:y1] = PANEL
    return image, labels


def _dandelions(image, desc, horizon, bw, bh, sb):
    """Yellow dandelion heads in the grass (in place), denser towards the camera."""
    dand = desc['dandelions']
    if not len(dand):
        return
    hor = np.interp(dand[:, 0], np.linspace(0, 1, bw), horizon)
    y = (hor + 0.01 + dand[:, 1] * (0.99 - hor)) * bh
    # Nearer the camera (lower in the frame) they are bigger.
    rad = desc['dandelion_r'] * sb * (0.5 + dand[:, 1])
    col = tuple(float(c) for c in desc['dandelion_colour'])
    for x, yy, r in zip(dand[:, 0] * bw, y, rad):
        cv2.circle(image, (int(x * _ONE), int(yy * _ONE)), int(max(0.7, r) * _ONE), col, -1,
                   cv2.LINE_AA, _SHIFT)


def _hail_net(image, sky, net, top_f, s):
    """Blend the dark hail-net mesh over the sky pixels (the labels stay sky).

    Two families of parallel lines at the net's angles, drawn at full size; lines thinner
    than a pixel are drawn one pixel wide and fainter, so the net darkens the sky alike at
    every scale.
    """
    h, w = sky.shape
    alpha = np.zeros((h, w), np.float32)
    spacing = max(2.0, net['spacing'] * s)
    width = net['width'] * s
    th = max(1, int(round(width)))
    diag = math.hypot(h, w)
    for angle, off in zip(net['angles'], net['offset']):
        d = np.array([math.cos(angle), math.sin(angle)])      # along the lines
        nrm = np.array([-d[1], d[0]])                          # across them
        centre = np.array([w / 2.0, h / 2.0])
        for k in np.arange(-diag / 2 - spacing * off, diag / 2, spacing):
            p = centre + nrm * k
            p0 = np.round((p - d * diag) * _ONE).astype(int)
            p1 = np.round((p + d * diag) * _ONE).astype(int)
            cv2.line(alpha, tuple(int(v) for v in p0), tuple(int(v) for v in p1), 1.0, th,
                     cv2.LINE_AA, _SHIFT)
    alpha = gaussian_blur(alpha, net['blur'] * s)
    alpha = np.minimum(alpha, 1.0) * np.float32(net['opacity'] * min(1.0, width / th))
    # The net ends somewhere over the sky (or covers all of it).
    edge = net['edge'] * float(top_f.max())
    alpha[int(np.clip(edge, 0, 1) * h):] = 0.0
    alpha *= sky
    colour = np.asarray(net['colour'], np.float32)
    return image * (1.0 - alpha[..., None]) + colour * alpha[..., None]


def _panel(rng, desc, shape):
    """Paint the AppleB background unit: a blue, unevenly lit cloth panel with soft folds."""
    h, w = shape
    ph, pw = max(8, h // 4), max(8, w // 4)           # smooth: paint at 1/4 size
    gx, gy = desc['panel_gradient']
    xx = np.linspace(-1, 1, pw, dtype=np.float32)[None, :]
    yp = np.linspace(-1, 1, ph, dtype=np.float32)[:, None]
    shade = 1.0 + gx * xx + gy * yp
    folds = _tex.smooth_noise(rng, (ph, pw), (2, 14), octaves=2)
    shade = shade + desc['panel_folds'] * folds
    sat_field = _tex.smooth_noise(rng, (ph, pw), (3, 6), octaves=2)
    hue_field = _tex.smooth_noise(rng, (ph, pw), (3, 6), octaves=2)
    hue, sat, val = desc['panel_hsv']
    hsv = np.empty((ph, pw, 3), np.float32)
    hsv[..., 0] = np.mod(hue + desc['panel_hue_spread'] * hue_field, 360.0)
    # Heavy-tailed: most of the cloth saturates, some patches (sheen, folds) are much paler.
    hsv[..., 1] = np.clip(sat + desc['panel_sat_spread'] * sat_field * np.abs(sat_field), 0.4,
                          1)
    hsv[..., 2] = np.clip(val * shade, 0, 1)
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return cv2.resize(rgb, (w, h), interpolation=cv2.INTER_LINEAR)


def draw_wires(canvas, labels, desc, shape, s):
    """Draw the trellis posts and wires across the frame (in place on canvas and labels)."""
    h, w = shape
    for x, width, lean, top, rgb, shine in desc.get('posts', ()):
        th = max(1, int(round(width * s)))
        p0 = (int(x * w * _ONE), int(1.05 * h * _ONE))
        p1 = (int((x + lean) * w * _ONE), int(top * h * _ONE))
        cv2.line(canvas, p0, p1, _color255(rgb), th, cv2.LINE_AA, _SHIFT)
        cv2.line(labels, p0, p1, BRANCH, th, cv2.LINE_8, _SHIFT)
        if th >= 4:      # the lit side of the post
            off = (th * _ONE) // 4
            cv2.line(canvas, (p0[0] - off, p0[1]), (p1[0] - off, p1[1]),
                     _color255(np.clip(rgb * shine, 0, 1)), max(1, th // 3), cv2.LINE_AA,
                     _SHIFT)
    for y, slope, width, val in desc['wires']:
        y0 = int((y - slope / 2) * h * _ONE)
        y1 = int((y + slope / 2) * h * _ONE)
        th = max(1, int(round(width * s)))
        col = _color255(np.full(3, val))
        cv2.line(canvas, (0, y0), ((w - 1) * _ONE, y1), col, th, cv2.LINE_AA, _SHIFT)
        cv2.line(labels, (0, y0), ((w - 1) * _ONE, y1), BRANCH, th, cv2.LINE_8, _SHIFT)


# ------------------------------------------------------------------------------- objects

def render_objects(canvas, labels, prof, desc, sx, sy, s, hn, wn):
    """Draw branches, leaves, flowers and buds back to front (in place on canvas, labels)."""
    leaves, flowers, buds = desc['leaves'], desc['flowers'], desc['buds']
    light = desc['light']
    sunny = prof.sunny
    # ---- leaves: polygons and colours, vectorised.
    lm = affine(leaves['angle'], leaves['length'], leaves['length'] * leaves['aspect'],
                leaves['squash'], leaves['squash_axis'])
    centres = np.stack([leaves['cx'], leaves['cy']], 1)
    shape_kind = leaves['shape']
    leaf_poly = _to_px(np.einsum('nkj,nij->nki', LEAF_OUTLINE[shape_kind], lm) + centres[:, None],
                       sx, sy)
    half_poly = _to_px(np.einsum('nkj,nij->nki', HALF_LEAF_OUTLINE[shape_kind], lm)
                       + centres[:, None], sx, sy)
    spec_tpl = HALF_LEAF_OUTLINE[shape_kind] * np.array([0.7, 0.55]) + np.array([0.08, 0.03])
    spec_poly = _to_px(np.einsum('nkj,nij->nki', spec_tpl, lm) + centres[:, None], sx, sy)
    rib = _to_px(np.einsum('kj,nij->nki', np.array([[0.5, 0.0], [-0.5, 0.0]]), lm)
                 + centres[:, None], sx, sy)
    lit = _field_at(light, leaves['cx'], leaves['cy'], hn, wn)
    depth = 0.8 + 0.2 * leaves['z'] if sunny else 0.85 + 0.15 * leaves['z']
    val = leaves['val'] * depth * ((0.55 + 0.45 * lit) if sunny else lit)
    hue = leaves['hue'].copy()
    shadow = leaves['kind'] == 1
    val[shadow] *= prof.shadow_gain
    hue[shadow] += prof.shadow_hue
    leaf_rgb = hsv_to_rgb(hue, leaves['sat'], val)
    half_rgb = leaf_rgb * leaves['half_gain'][:, None]
    spec_rgb = hsv_to_rgb(leaves['spec_hue'], 0.12, 0.97)
    k = leaves['spec_strength'][:, None] * (lit[:, None] if sunny else 0.3)
    spec_rgb = leaf_rgb * (1 - k) + spec_rgb * k
    rib_rgb = np.clip(leaf_rgb * 1.25 + 0.03, 0, 1)
    leaf_px = leaves['length'] * s
    # ---- flowers
    nf = len(flowers['cx'])
    rpet, tpet = prof.petal_shape
    fm = affine(np.zeros(nf), np.ones(nf), np.ones(nf), flowers['tilt'], flowers['tilt_axis'])
    fc = np.stack([flowers['cx'], flowers['cy']], 1)
    ang = flowers['rot'][:, None] + np.arange(5)[None] * (2 * np.pi / 5) + flowers['petal_jitter']
    sc = flowers['r'][:, None] * flowers['petal_scale']                       # (n, 5)
    ca, sa = np.cos(ang), np.sin(ang)
    tx = CIRCLE[:, 0][None, None] * rpet + rpet                              # radial axis
    ty = CIRCLE[:, 1][None, None] * tpet
    px = sc[..., None] * (tx * ca[..., None] - ty * sa[..., None])
    py = sc[..., None] * (tx * sa[..., None] + ty * ca[..., None])
    local = np.stack([px, py], -1)                                            # (n, 5, K, 2)
    petal = np.einsum('npkj,nij->npki', local, fm) + fc[:, None, None]
    inner = np.einsum('npkj,nij->npki', local * 0.5, fm) + fc[:, None, None]
    petal_px = _to_px(petal, sx, sy)
    inner_px = _to_px(inner, sx, sy)
    cen = np.einsum('kj,nij->nki', CIRCLE_SMALL, fm) * (flowers['r'] * flowers['centre_scale'])[
        :, None, None] + fc[:, None]
    cen_px = _to_px(cen, sx, sy)
    st = desc['stamens']
    st_local = np.stack([np.cos(st[..., 0]), np.sin(st[..., 0])], -1) * (
        st[..., 1] * flowers['r'][:, None])[..., None]
    st_xy = np.einsum('nmj,nij->nmi', st_local, fm) + fc[:, None]
    st_px = _to_px(st_xy, sx, sy)
    flit = _field_at(light, flowers['cx'], flowers['cy'], hn, wn)
    lo = prof.flower_light
    fval = flowers['val'] * (lo + (1 - lo) * flit)
    base = hsv_to_rgb(flowers['hue'], flowers['sat'], fval)
    if sunny and prof.shade_tint > 0:
        a = (np.clip(1.0 - 1.6 * flit, 0, 1) * prof.shade_tint)[:, None]
        base = base * (1 - a) + hsv_to_rgb(215.0, 0.14, fval) * a
    pink = hsv_to_rgb(345.0, 0.25, fval)
    pk = flowers['pinkness'][:, None]
    edge = base * (1 - pk) + pink * pk
    shade_p = 1.0 + prof.petal_shading * np.cos(ang - desc['light_dir']) \
        + flowers['petal_val']
    petal_rgb = edge[:, None, :] * shade_p[..., None]                         # (n, 5, 3)
    aged = flowers['aged']
    brown = hsv_to_rgb(32.0, 0.35, fval * 0.85)
    petal_rgb[aged, ::2] = brown[aged, None]
    tint = prof.inner_tint
    inner_rgb = base * (1 - tint) + hsv_to_rgb(prof.centre_hue, np.minimum(
        1, flowers['sat'] + 0.1), fval) * tint
    centre_rgb = hsv_to_rgb(prof.centre_hue, prof.centre_sat, fval * 0.75)
    stamen_rgb = hsv_to_rgb(prof.stamen_hue, prof.stamen_sat, np.minimum(1.0, fval * 1.02))
    stamen_rgb[aged] = hsv_to_rgb(28.0, 0.6, fval * 0.55)[aged]
    fr_px = flowers['r'] * s
    flower_colours = (petal_rgb, inner_rgb, centre_rgb, stamen_rgb)
    # ---- buds
    nb = len(buds['cx'])
    bm = affine(buds['angle'], buds['r'] * buds['elong'], buds['r'], np.ones(nb), np.zeros(nb))
    bc = np.stack([buds['cx'], buds['cy']], 1)
    bud_poly = _to_px(np.einsum('kj,nij->nki', CIRCLE, bm) + bc[:, None], sx, sy)
    calyx = _to_px(np.einsum('kj,nij->nki', CIRCLE_SMALL * np.array([0.4, 0.6])
                             + np.array([-0.8, 0.0]), bm) + bc[:, None], sx, sy)
    hl = _to_px(np.einsum('kj,nij->nki', CIRCLE_SMALL * 0.35 + np.array([0.25, -0.3]), bm)
                + bc[:, None], sx, sy)
    blit = _field_at(light, buds['cx'], buds['cy'], hn, wn)
    bval = buds['val'] * ((0.6 + 0.4 * blit) if sunny else blit)
    bud_rgb = hsv_to_rgb(buds['hue'], buds['sat'], bval)
    bud_hl = np.clip(bud_rgb * 0.6 + 0.4 * bval[:, None], 0, 1)
    calyx_rgb = hsv_to_rgb(np.full(nb, 95.0), 0.55, 0.35 * bval)
    # ---- z-sorted drawing
    branches = desc['branches']
    items = ([(z, 0, i) for i, z in enumerate(desc['branch_z'])]
             + [(z, 1, i) for i, z in enumerate(leaves['z'])]
             + [(z, 2, i) for i, z in enumerate(flowers['z'])]
             + [(z, 3, i) for i, z in enumerate(buds['z'])])
    items.sort()
    aa = cv2.LINE_AA
    back_z, back_sigma = desc['back_layer']
    blurred = back_sigma * s < 0.5
    for z, kind, i in items:
        if not blurred and z >= back_z:
            # Depth of field: everything behind back_z is out of focus.
            canvas[:] = gaussian_blur(canvas, back_sigma * s)
            blurred = True
        if kind == 1:
            col = _color255(leaf_rgb[i])
            cv2.fillPoly(canvas, [leaf_poly[i]], col, aa, _SHIFT)
            cv2.fillPoly(labels, [leaf_poly[i]], LEAF, cv2.LINE_8, _SHIFT)
            cv2.fillPoly(canvas, [half_poly[i]], _color255(half_rgb[i]), aa, _SHIFT)
            if leaves['kind'][i] == 2:
                cv2.fillPoly(canvas, [spec_poly[i]], _color255(spec_rgb[i]), aa, _SHIFT)
            if leaf_px[i] > 14:
                cv2.line(canvas, tuple(rib[i, 0]), tuple(rib[i, 1]), _color255(rib_rgb[i]),
                         max(1, int(leaf_px[i] * 0.015)), aa, _SHIFT)
        elif kind == 2:
            _draw_flower(canvas, labels, i, petal_px, inner_px, cen_px, st_px, flower_colours,
                         fr_px)
        elif kind == 3:
            cv2.fillPoly(canvas, [calyx[i]], _color255(calyx_rgb[i]), aa, _SHIFT)
            cv2.fillPoly(labels, [calyx[i]], LEAF, cv2.LINE_8, _SHIFT)
            cv2.fillPoly(canvas, [bud_poly[i]], _color255(bud_rgb[i]), aa, _SHIFT)
            cv2.fillPoly(labels, [bud_poly[i]], BUD, cv2.LINE_8, _SHIFT)
            cv2.fillPoly(canvas, [hl[i]], _color255(bud_hl[i]), aa, _SHIFT)
        else:
            pts, widths, rgb, _level = branches[i]
            _draw_branch(canvas, labels, pts, widths, rgb, sx, sy, s, sunny, light, hn, wn)


def _draw_flower(canvas, labels, i, petal_px, inner_px, cen_px, st_px, colours, fr_px):
    aa = cv2.LINE_AA
    petal_rgb, inner_rgb, centre_rgb, stamen_rgb = colours
    for p in range(5):
        col = petal_rgb[i, p]
        cv2.fillPoly(canvas, [petal_px[i, p]], _color255(col), aa, _SHIFT)
        cv2.fillPoly(labels, [petal_px[i, p]], FLOWER, cv2.LINE_8, _SHIFT)
        if fr_px[i] > 7:
            cv2.polylines(canvas, [petal_px[i, p]], True, _color255(col * 0.85), 1, aa, _SHIFT)
    if fr_px[i] > 4:
        inner = _color255(inner_rgb[i])
        for p in range(5):
            cv2.fillPoly(canvas, [inner_px[i, p]], inner, aa, _SHIFT)
    st_col = _color255(stamen_rgb[i])
    if fr_px[i] > 9:
        cv2.fillPoly(canvas, [cen_px[i]], _color255(centre_rgb[i]), aa, _SHIFT)
        rad = int(round(max(0.6, fr_px[i] * 0.04) * _ONE))
        for m in range(st_px.shape[1]):
            cv2.circle(canvas, tuple(st_px[i, m]), rad, st_col, -1, aa, _SHIFT)
    elif fr_px[i] > 3:
        cv2.fillPoly(canvas, [cen_px[i]], st_col, aa, _SHIFT)


def _draw_branch(canvas, labels, pts, widths, rgb, sx, sy, s, sunny, light, hn, wn):
    aa = cv2.LINE_AA
    px = _to_px(pts, sx, sy)
    lit = _field_at(light, pts[:, 0], pts[:, 1], hn, wn)
    for j in range(len(px) - 1):
        th = max(1, int(round(widths[j] * s)))
        g = (0.55 + 0.45 * lit[j]) if sunny else float(lit[j])
        col = rgb * g
        p0, p1 = tuple(px[j]), tuple(px[j + 1])
        cv2.line(canvas, p0, p1, _color255(col), th, aa, _SHIFT)
        cv2.line(labels, p0, p1, BRANCH, th, cv2.LINE_8, _SHIFT)
        if th >= 4:
            off = np.array([0, -(th * _ONE) // 4], np.int32)
            cv2.line(canvas, tuple(px[j] + off), tuple(px[j + 1] + off),
                     _color255(np.clip(col * (1.5 if sunny else 1.2), 0, 1)),
                     max(1, th // 3), aa, _SHIFT)


# ------------------------------------------------------------------------------- front leaves

def composite_front(image, labels, desc, sx, sy, s):
    """Blend the defocused lens-side leaves over the float image (in place on labels)."""
    front = desc['front']
    n = len(front['cx'])
    if n == 0:
        return image
    h, w = labels.shape
    premult = np.zeros((h, w, 3), np.float32)
    alpha = np.zeros((h, w), np.float32)
    lm = affine(front['angle'], front['length'], front['length'] * front['aspect'],
                np.ones(n), np.zeros(n))
    centres = np.stack([front['cx'], front['cy']], 1)
    polys = _to_px(np.einsum('nkj,nij->nki', LEAF_OUTLINE[front['shape']], lm) + centres[:, None],
                   sx, sy)
    for i in range(n):
        cv2.fillPoly(premult, [polys[i]], tuple(float(c) for c in front['rgb'][i]), cv2.LINE_8,
                     _SHIFT)
        cv2.fillPoly(alpha, [polys[i]], 1.0, cv2.LINE_8, _SHIFT)
    sigma = float(front['blur'].max()) * s
    premult = gaussian_blur(premult, sigma)
    alpha = gaussian_blur(alpha, sigma)
    labels[alpha > 0.5] = LEAF
    return image * (1.0 - alpha[..., None]) + premult
