"""The scene description: everything a scene holds, before any pixel is drawn.

A scene is first *described* in the species' native pixel coordinates from one random stream
(trees, leaves, flowers, buds, light, camera settings), so that rasterising it at a smaller
shape gives the same scene with every size scaled. The description is a dict of plain values
and numpy arrays; :mod:`.draw` turns it into pixels and :mod:`.camera` applies its camera
settings.
"""

import math

import cv2
from flower_seg_ros.core.synthetic import layout as _layout
from flower_seg_ros.core.synthetic.primitives import hsv_to_rgb, LEAF_KINDS
import numpy as np


# ------------------------------------------------------------------------------- sampling

def _sample_mixture(rng, mixture, n):
    weights = np.array([m[0] for m in mixture], np.float64)
    comp = rng.choice(len(mixture), size=n, p=weights / weights.sum())
    centres = np.array([m[1] for m in mixture])[comp]
    spreads = np.array([m[2] for m in mixture])[comp]
    return np.mod(centres + spreads * rng.standard_normal(n), 360.0)


def _uniform(rng, lo_hi, n=None):
    return rng.uniform(lo_hi[0], lo_hi[1], n)


# ------------------------------------------------------------------------------- description

def _branch_polyline(rng, start, angle, length, width, wiggle, n=12):
    steps = length / n
    pts = [np.array(start, np.float64)]
    a = angle
    for _ in range(n):
        a += wiggle * rng.standard_normal()
        pts.append(pts[-1] + steps * np.array([math.cos(a), math.sin(a)]))
    pts = np.array(pts)
    widths = width * np.linspace(1.0, 0.45, n + 1)
    return pts, widths


def _describe_trees(rng, prof, hn, wn):
    """Trunk, branches and twigs: list of (points N×2 (x, y), widths N, colour rgb)."""
    branches = []
    bw = prof.branch_width

    def colour():
        hue = prof.branch_hue[0] + prof.branch_hue[1] * rng.standard_normal()
        return hsv_to_rgb(hue, _uniform(rng, prof.branch_sat), _uniform(rng, prof.branch_val))

    n_trunks = int(rng.integers(prof.trunk_count[0], prof.trunk_count[1] + 1))
    trunk_x = []
    for _ in range(n_trunks):
        x0 = rng.uniform(0.15, 0.85) * wn
        trunk_x.append(x0)
        pts, widths = _branch_polyline(rng, (x0, hn * 1.05), -math.pi / 2 + 0.1
                                       * rng.standard_normal(), hn * rng.uniform(0.7, 1.2),
                                       bw * rng.uniform(1.6, 2.6), 0.04)
        branches.append((pts, widths, colour(), 0))
    n_main = int(rng.integers(prof.branch_count[0], prof.branch_count[1] + 1))
    for _ in range(n_main):
        if trunk_x and rng.random() < 0.6:
            tr = branches[int(rng.integers(0, len(trunk_x)))][0]
            start = tr[int(rng.integers(1, len(tr) - 1))]
            side = rng.choice([-1.0, 1.0])
            angle = (0.0 if side > 0 else math.pi) + side * rng.uniform(-0.9, 0.5)
        else:
            edge = rng.integers(0, 4)
            if edge == 0:
                start, angle = (-0.02 * wn, rng.uniform(0, hn)), rng.uniform(-0.8, 0.8)
            elif edge == 1:
                start, angle = (1.02 * wn, rng.uniform(0, hn)), math.pi + rng.uniform(-0.8, 0.8)
            elif edge == 2:
                start, angle = (rng.uniform(0, wn), 1.02 * hn), -math.pi / 2 + rng.uniform(
                    -0.9, 0.9)
            else:
                start, angle = (rng.uniform(0, wn), -0.02 * hn), math.pi / 2 + rng.uniform(
                    -0.9, 0.9)
        length = rng.uniform(0.3, 0.9) * wn
        pts, widths = _branch_polyline(rng, start, angle, length, bw * rng.uniform(0.7, 1.3),
                                       0.12)
        branches.append((pts, widths, colour(), 1))
        n_twigs = int(rng.integers(prof.twig_count[0], prof.twig_count[1] + 1))
        for _ in range(n_twigs):
            i = int(rng.integers(1, len(pts) - 1))
            a = math.atan2(*(pts[i + 1] - pts[i])[::-1]) + rng.choice([-1, 1]) * rng.uniform(
                0.3, 1.2)
            tp, tw = _branch_polyline(rng, pts[i], a, rng.uniform(0.06, 0.25) * wn,
                                      widths[i] * rng.uniform(0.3, 0.55), 0.2, n=6)
            branches.append((tp, tw, colour(), 2))
    return branches


def _describe_leaders(rng, prof, hn, wn):
    """Young high-density trees: leaders and laterals as (points, widths, colour, level) list.

    Slender near-vertical leaders span the frame, about evenly spaced, each with short
    laterals (and a few side shoots on them). The leaders bear spurs too (level 1), so
    blossoms sit along leader and laterals alike.
    """
    branches = []

    def colour():
        hue = prof.branch_hue[0] + prof.branch_hue[1] * rng.standard_normal()
        return hsv_to_rgb(hue, _uniform(rng, prof.branch_sat), _uniform(rng, prof.branch_val))

    n = int(rng.integers(prof.trunk_count[0], prof.trunk_count[1] + 1))
    for k in range(n):
        x0 = (k + rng.uniform(0.25, 0.75)) / n * wn
        lpts, lw = _branch_polyline(rng, (x0, hn * 1.05), -math.pi / 2 + 0.05
                                    * rng.standard_normal(), hn * rng.uniform(0.85, 1.25),
                                    prof.branch_width * rng.uniform(0.9, 1.4), 0.02, n=16)
        branches.append((lpts, lw, colour(), 1))
        for _ in range(int(rng.integers(prof.branch_count[0], prof.branch_count[1] + 1))):
            i = int(rng.integers(2, len(lpts) - 1))
            side = rng.choice([-1.0, 1.0])
            angle = -math.pi / 2 + side * rng.uniform(0.6, 1.75)
            pts, widths = _branch_polyline(rng, lpts[i], angle, rng.uniform(0.04, 0.16) * wn,
                                           lw[i] * rng.uniform(0.35, 0.55), 0.1, n=8)
            branches.append((pts, widths, colour(), 1))
            for _ in range(int(rng.integers(prof.twig_count[0], prof.twig_count[1] + 1))):
                j = int(rng.integers(1, len(pts) - 1))
                a = angle + rng.choice([-1, 1]) * rng.uniform(0.4, 1.0)
                tp, tw = _branch_polyline(rng, pts[j], a, rng.uniform(0.02, 0.05) * wn,
                                          widths[j] * rng.uniform(0.4, 0.6), 0.2, n=4)
                branches.append((tp, tw, colour(), 2))
    return branches


def _spur_points(rng, branches, spacing, hn, wn):
    pts = []
    for bpts, _widths, _c, level in branches:
        if level == 0:
            continue
        seg = np.diff(bpts, axis=0)
        seglen = np.hypot(seg[:, 0], seg[:, 1])
        total = seglen.sum()
        n = max(1, int(total / spacing))
        d = np.sort(rng.uniform(0, total, n))
        cum = np.concatenate([[0], np.cumsum(seglen)])
        idx = np.clip(np.searchsorted(cum, d) - 1, 0, len(seg) - 1)
        frac = (d - cum[idx]) / np.maximum(seglen[idx], 1e-6)
        p = bpts[idx] + seg[idx] * frac[:, None]
        pts.append(p)
    if not pts:
        return np.zeros((0, 2))
    pts = np.concatenate(pts)
    inside = (pts[:, 0] > -0.05 * wn) & (pts[:, 0] < 1.05 * wn) & (pts[:, 1] > -0.05 * hn) & (
        pts[:, 1] < 1.05 * hn)
    return pts[inside]


def _describe_flowers(rng, prof, hn, wn, spurs, layout_mask):
    """Open flowers (dict of arrays) and bud positions."""
    r_med = prof.flower_radius
    if layout_mask is not None:
        cx, cy, r, cluster = _layout.flowers_from_mask(rng, layout_mask, (hn, wn), r_med)
    else:
        # Log-uniform: most frames near the dataset mean, a tail of dense bloom.
        lo, hi = prof.coverage
        target = math.exp(rng.uniform(math.log(lo), math.log(hi))) * hn * wn
        # Visible area per flower is ~ pi r^2 * mean foreshortening (0.75) * unoccluded (0.8).
        xs, ys, rs, cl = [], [], [], []
        area = 0.0
        k = 0
        while area < target and k < 2000:
            if len(spurs) and rng.random() < prof.spur_share:
                c = spurs[int(rng.integers(0, len(spurs)))] + rng.normal(0, r_med, 2)
            else:
                c = np.array([rng.uniform(0, wn), rng.uniform(0, hn)])
            rc = r_med * math.exp(prof.flower_radius_sigma * rng.standard_normal())
            n = int(rng.integers(prof.cluster_size[0], prof.cluster_size[1] + 1))
            ang = rng.uniform(0, 2 * np.pi, n)
            dist = rc * rng.uniform(0.6, 1.7, n)
            dist[0] = 0.0
            rr = rc * np.exp(0.12 * rng.standard_normal(n))
            xs.append(c[0] + dist * np.cos(ang))
            ys.append(c[1] + dist * np.sin(ang))
            rs.append(rr)
            cl.append(np.full(n, k))
            area += float(np.sum(np.pi * rr ** 2)) * prof.visible_fraction
            k += 1
        cx = np.concatenate(xs) if xs else np.zeros(0)
        cy = np.concatenate(ys) if ys else np.zeros(0)
        r = np.concatenate(rs) if rs else np.zeros(0)
        cluster = np.concatenate(cl) if cl else np.zeros(0, int)
    n = len(cx)
    flowers = {
        'cx': cx, 'cy': cy, 'r': r, 'cluster': cluster,
        'rot': rng.uniform(0, 2 * np.pi, n),
        'tilt': np.clip(np.sqrt(rng.uniform(0.05, 1.0, n)), 0.25, 1.0),
        'tilt_axis': rng.uniform(0, np.pi, n),
        'hue': _sample_mixture(rng, prof.petal_hues, n),
        # Skewed towards the low end: most petals near white, a tail of tinted ones.
        'sat': prof.petal_sat[0] + (prof.petal_sat[1] - prof.petal_sat[0]) * rng.random(n) ** 2,
        'val': _uniform(rng, prof.petal_val, n),
        'z': rng.uniform(0.55, 1.0, n),
        'petal_jitter': rng.normal(0, 0.12, (n, 5)),
        'petal_scale': np.exp(rng.normal(0, 0.08, (n, 5))),
        'petal_val': rng.normal(0, 0.03, (n, 5)),
        'centre_scale': _uniform(rng, prof.centre_scale, n),
        'aged': rng.random(n) < prof.aged_fraction,
        'pinkness': np.where(rng.random(n) < prof.pink_prob, _uniform(rng, prof.pink_amount, n),
                             0.0),
        'stamen_seed': rng.integers(0, 2 ** 31, n),
    }
    # Buds near the flower clusters (and some on their own on spurs).
    n_buds = int(round(prof.bud_fraction * max(n, 1) * rng.uniform(0.6, 1.4)))
    if n_buds and (n or len(spurs)):
        if n:
            anchor = rng.integers(0, n, n_buds)
            bx, by = cx[anchor], cy[anchor]
        else:
            sp = spurs[rng.integers(0, len(spurs), n_buds)]
            bx, by = sp[:, 0], sp[:, 1]
        rbase = r_med * np.exp(prof.flower_radius_sigma * rng.standard_normal(n_buds))
        ang = rng.uniform(0, 2 * np.pi, n_buds)
        dist = rbase * rng.uniform(1.0, 2.2, n_buds)
        buds = {
            'cx': bx + dist * np.cos(ang), 'cy': by + dist * np.sin(ang),
            'r': rbase * rng.uniform(0.28, 0.45, n_buds),
            'elong': rng.uniform(1.0, 1.5, n_buds), 'angle': rng.uniform(0, 2 * np.pi, n_buds),
            'hue': np.mod(prof.bud_hue[0] + prof.bud_hue[1] * rng.standard_normal(n_buds), 360),
            'sat': _uniform(rng, prof.bud_sat, n_buds), 'val': _uniform(rng, prof.bud_val, n_buds),
            'z': rng.uniform(0.5, 1.0, n_buds)}
    else:
        keys = ('cx', 'cy', 'r', 'elong', 'angle', 'hue', 'sat', 'val', 'z')
        buds = {k: np.zeros(0) for k in keys}
    return flowers, buds


def _describe_leaves(rng, prof, hn, wn, spurs, flowers, density):
    """Leaves: dict of arrays (native coordinates)."""
    length_med = prof.leaf_length
    mean_area = 0.25 * np.pi * length_med ** 2 * 0.42 * 1.1
    n_total = int(prof.leaf_cover * hn * wn / mean_area * rng.uniform(0.8, 1.2))
    # Where the leaves sit: around the flower clusters (pointing outwards, mostly behind the
    # flowers), in rosettes at the spurs, and the rest following the canopy density field.
    nf = len(flowers['cx'])
    pos, zs, angles = [], [], []
    n_attached = int(round(n_total * (1.0 - prof.free_leaves)))
    n_fl = min(n_attached // 2, 3 * nf)
    if n_fl:
        idx = rng.integers(0, nf, n_fl)
        a = rng.uniform(0, 2 * np.pi, n_fl)
        d = flowers['r'][idx] + rng.uniform(0.15, 0.6, n_fl) * length_med
        pos.append(np.stack([flowers['cx'][idx] + d * np.cos(a),
                             flowers['cy'][idx] + d * np.sin(a)], 1))
        behind = rng.random(n_fl) < 0.9
        zs.append(np.where(behind, flowers['z'][idx] - rng.uniform(0.05, 0.5, n_fl),
                           flowers['z'][idx] + rng.uniform(0.0, 0.1, n_fl)))
        angles.append(a + rng.normal(0, 0.5, n_fl))
    n_sp = n_attached - n_fl if len(spurs) else 0
    if n_sp:
        base = spurs[rng.integers(0, len(spurs), n_sp)]
        # Leaves radiate from the spur: centre half a leaf length out along the leaf axis.
        a = rng.uniform(0, 2 * np.pi, n_sp)
        d = rng.uniform(0.3, 0.7, n_sp) * length_med
        pos.append(base + np.stack([d * np.cos(a), d * np.sin(a)], 1))
        zs.append(rng.random(n_sp) ** 3.5)
        angles.append(a + rng.normal(0, 0.3, n_sp))
    n_free = n_total - sum(len(p) for p in pos)
    if n_free > 0:
        # Rejection-sample the density field (shape-independent grid).
        dh, dw = density.shape
        cand = np.stack([rng.uniform(0, wn, 3 * n_free), rng.uniform(0, hn, 3 * n_free)], 1)
        iy = np.clip((cand[:, 1] / hn * dh).astype(int), 0, dh - 1)
        ix = np.clip((cand[:, 0] / wn * dw).astype(int), 0, dw - 1)
        keep = rng.random(len(cand)) < density[iy, ix]
        free = cand[keep][:n_free]
        pos.append(free)
        zs.append(rng.random(len(free)) ** 3.5)
        angles.append(rng.uniform(0, 2 * np.pi, len(free)))
    pos = np.concatenate(pos) if pos else np.zeros((0, 2))
    z = np.clip(np.concatenate(zs), 0.0, 1.0) if zs else np.zeros(0)
    angle = np.concatenate(angles) if angles else np.zeros(0)
    n = len(pos)
    length = length_med * np.exp(0.3 * rng.standard_normal(n))
    hue = _uniform(rng, prof.leaf_hue, n)
    kind = np.zeros(n, int)              # 0 lit, 1 shadow, 2 specular
    u = rng.random(n)
    kind[u < prof.shadow_fraction] = 1
    kind[(u >= prof.shadow_fraction) & (u < prof.shadow_fraction + prof.specular_fraction)] = 2
    return {
        'cx': pos[:, 0], 'cy': pos[:, 1], 'length': length,
        'aspect': rng.uniform(0.38, 0.6, n), 'angle': angle,
        'squash': np.clip(np.sqrt(rng.uniform(0.05, 1.0, n)), 0.2, 1.0),
        'squash_axis': rng.uniform(0, np.pi, n), 'hue': hue,
        'sat': _uniform(rng, prof.leaf_sat, n), 'val': _uniform(rng, prof.leaf_val, n),
        'z': z, 'kind': kind, 'shape': rng.integers(0, len(LEAF_KINDS), n),
        'half_gain': rng.uniform(0.75, 1.1, n),
        'spec_strength': rng.uniform(0.45, 0.9, n), 'spec_hue': rng.normal(170, 30, n)}


def _describe_front_leaves(rng, prof, hn, wn):
    """Big, defocused leaves right in front of the lens (hand-held shots)."""
    n = int(rng.poisson(prof.front_leaves))
    side = rng.integers(0, 4, n)
    u = rng.random(n)
    x = np.where(side == 0, 0.0, np.where(side == 1, 1.0, u)) * wn
    y = np.where(side == 2, 0.0, np.where(side == 3, 1.0, u)) * hn
    x += rng.normal(0, 0.08, n) * wn
    y += rng.normal(0, 0.08, n) * hn
    return {
        'cx': x, 'cy': y, 'length': prof.leaf_length * rng.uniform(2.5, 6.0, n),
        'aspect': rng.uniform(0.4, 0.6, n), 'angle': rng.uniform(0, 2 * np.pi, n),
        'shape': rng.integers(0, len(LEAF_KINDS), n),
        'rgb': hsv_to_rgb(_uniform(rng, prof.leaf_hue, n),
                          _uniform(rng, prof.leaf_sat, n), _uniform(rng, prof.leaf_val, n) * 0.7),
        'blur': rng.uniform(0.004, 0.012, n) * wn}


def _describe_posts(rng, prof, wn):
    """Trellis posts: (x fraction, width native px, lean, top fraction, colour, highlight)."""
    posts = []
    for _ in range(int(rng.integers(prof.posts[0], prof.posts[1] + 1))):
        if rng.random() < 0.5:       # weathered wood
            rgb = hsv_to_rgb(rng.uniform(25.0, 38.0), rng.uniform(0.2, 0.4),
                             rng.uniform(0.3, 0.5))
        else:                        # concrete or galvanised steel
            rgb = hsv_to_rgb(rng.uniform(30.0, 220.0), rng.uniform(0.0, 0.06),
                             rng.uniform(0.45, 0.7))
        posts.append((rng.uniform(0.05, 0.95), prof.post_width * rng.uniform(0.5, 1.5),
                      rng.normal(0.0, 0.01), rng.uniform(-0.2, 0.15), rgb,
                      rng.uniform(1.1, 1.4)))
    return posts


def _describe_hail_net(rng, prof, hn):
    """Describe the hail net overhead: a dark mesh of two line families over the sky."""
    theta = rng.uniform(0.0, np.pi / 2)
    square = rng.random() < 0.5
    # A square grid or a diamond (diagonal) mesh; the second family at 90° or 50-80°.
    second = theta + (np.pi / 2 if square else rng.uniform(0.9, 1.4))
    return {
        'angles': (theta, second), 'spacing': _uniform(rng, prof.hail_net_spacing),
        'width': rng.uniform(1.5, 3.5), 'opacity': prof.hail_net * rng.uniform(0.6, 1.0),
        'colour': hsv_to_rgb(rng.uniform(0, 360), rng.uniform(0.0, 0.1), rng.uniform(0.05, 0.2)),
        'edge': rng.uniform(0.6, 1.3), 'blur': rng.uniform(0.3, 1.0),
        'offset': rng.random(2)}


def describe_scene(rng, prof, hn, wn, layout_mask):
    """Describe the whole scene in native coordinates (no pixels yet)."""
    desc = {}
    desc['horizon'] = _uniform(rng, prof.horizon)
    desc['sky_top'] = hsv_to_rgb(prof.sky_hue + 4 * rng.standard_normal(),
                                 _uniform(rng, prof.sky_sat), _uniform(rng, prof.sky_val))
    desc['sky_bottom'] = hsv_to_rgb(prof.sky_hue - 8 + 4 * rng.standard_normal(),
                                    _uniform(rng, prof.sky_sat) * 0.6,
                                    min(1.0, _uniform(rng, prof.sky_val) * 1.05))
    desc['clouds'] = _uniform(rng, prof.clouds)
    desc['cloud_colour'] = hsv_to_rgb(prof.sky_hue, rng.uniform(0.0, 0.05),
                                      min(1.0, prof.sky_val[1] * rng.uniform(0.95, 1.05)))
    desc['far_band'] = _uniform(rng, prof.far_band)
    n_crowns = int(rng.integers(4, 14))
    desc['far_crowns'] = (rng.uniform(-0.05, 1.05, n_crowns), rng.uniform(0.03, 0.12, n_crowns),
                          rng.uniform(0.1, 0.4))
    desc['far_colour'] = hsv_to_rgb(rng.normal(prof.far_hue[0], prof.far_hue[1]),
                                    _uniform(rng, prof.far_sat), _uniform(rng, prof.far_val))
    desc['far_texture'] = str(rng.choice(['foliage', 'foliage2', 'bokeh', 'bokeh2']))
    desc['far_period'] = rng.uniform(0.1, 0.3) * wn
    desc['far_blur'] = rng.uniform(3.0, 10.0) * wn / 5184 * 2
    n_trunks = int(rng.integers(0, 8))
    desc['far_trunks'] = [(rng.uniform(0, 1), rng.uniform(0.004, 0.01) * wn,
                           rng.uniform(0.1, 0.3)) for _ in range(n_trunks)]
    n_specks = int(rng.integers(0, 400)) if prof.far_blossoms else 0
    desc['far_specks'] = rng.random((n_specks, 2))
    desc['far_speck_r'] = prof.flower_radius * rng.uniform(0.15, 0.35)
    desc['far_speck_colour'] = hsv_to_rgb(rng.uniform(0, 360), rng.uniform(0.0, 0.1),
                                          rng.uniform(0.6, 0.9))
    n_fallen = int(rng.integers(0, prof.fallen_petals + 1))
    desc['fallen_petals'] = np.stack([rng.random(n_fallen), rng.random(n_fallen),
                                      rng.uniform(0, 180, n_fallen)], 1)
    desc['petal_r'] = prof.flower_radius * rng.uniform(0.2, 0.35)
    desc['petal_colour'] = hsv_to_rgb(rng.uniform(20, 60), rng.uniform(0.02, 0.1),
                                      rng.uniform(0.7, 0.9))
    desc['ground_texture'] = str(rng.choice(['grass', 'grass', 'grass', 'gravel']))
    desc['ground_period'] = rng.uniform(0.08, 0.2) * wn
    desc['ground_colour'] = hsv_to_rgb(_sample_mixture(rng, prof.ground_hues, 1)[0],
                                       _uniform(rng, prof.ground_sat),
                                       _uniform(rng, prof.ground_val))
    # Second ground cover (grass patches on soil, or the reverse) and how much of it.
    desc['ground_colour2'] = hsv_to_rgb(_sample_mixture(rng, prof.ground2_hues, 1)[0],
                                        _uniform(rng, prof.ground2_sat),
                                        _uniform(rng, prof.ground_val))
    desc['ground_mix'] = _uniform(rng, prof.ground_mix)
    desc['panel_top'] = _uniform(rng, prof.panel_cover[:2])
    desc['panel_bottom'] = _uniform(rng, prof.panel_cover[2:])
    desc['panel_hsv'] = (prof.panel_hue + 3 * rng.standard_normal(),
                         _uniform(rng, prof.panel_sat), _uniform(rng, prof.panel_val))
    desc['panel_hue_spread'] = _uniform(rng, prof.panel_hue_spread)
    desc['panel_sat_spread'] = _uniform(rng, prof.panel_sat_spread)
    desc['panel_folds'] = rng.uniform(0.05, 0.15)
    desc['panel_gradient'] = rng.uniform(-1, 1, 2) * prof.panel_gradient
    lo, hi = prof.wire_count
    desc['wires'] = [(rng.uniform(0.1, 0.9), rng.uniform(-0.03, 0.03), rng.uniform(2.0, 6.0),
                      rng.uniform(0.25, 0.9))
                     for _ in range(int(rng.integers(lo, hi + 1)) if prof.wires else 0)]
    # What the paper's four profiles lack (posts, dandelions, the hail net) draws from the
    # stream only where a profile asks for it, so their scenes stay as they were.
    if prof.posts[1] > 0:
        desc['posts'] = _describe_posts(rng, prof, wn)
    if prof.dandelions > 0:
        n_dand = int(rng.integers(0, prof.dandelions + 1))
        desc['dandelions'] = np.stack([rng.random(n_dand), rng.random(n_dand) ** 0.7], 1)
        desc['dandelion_r'] = prof.flower_radius * rng.uniform(0.35, 0.6)
        desc['dandelion_colour'] = hsv_to_rgb(rng.uniform(48.0, 56.0), rng.uniform(0.8, 0.95),
                                              rng.uniform(0.85, 1.0))
    if prof.hail_net > 0:
        desc['hail_net'] = _describe_hail_net(rng, prof, hn)
    if prof.tree_form == 'leader':
        desc['branches'] = _describe_leaders(rng, prof, hn, wn)
    else:
        desc['branches'] = _describe_trees(rng, prof, hn, wn)
    desc['branch_z'] = rng.uniform(0.2, 0.55, len(desc['branches']))
    spurs = _spur_points(rng, desc['branches'], prof.leaf_length * 1.2, hn, wn)
    desc['flowers'], desc['buds'] = _describe_flowers(rng, prof, hn, wn, spurs, layout_mask)
    nf = len(desc['flowers']['cx'])
    k = prof.stamen_count
    desc['stamens'] = np.stack([rng.uniform(0, 2 * np.pi, (nf, k)),
                                rng.uniform(0.08, 0.26, (nf, k))], -1)
    # Canopy density and light fields on fixed grids (resolution independent).
    dens = rng.standard_normal((6, 9))
    dens = cv2.resize(dens, (36, 24), interpolation=cv2.INTER_CUBIC)
    # Per-scene openness of the canopy: some frames are a wall of leaves, some show sky.
    openness = rng.uniform(-0.6, 0.6)
    desc['density'] = 1.0 / (1.0 + np.exp(-2.0 * (dens + prof.canopy_bias + openness)))
    desc['leaves'] = _describe_leaves(rng, prof, hn, wn, spurs, desc['flowers'],
                                      desc['density'])
    light = cv2.resize(rng.standard_normal((5, 7)), (28, 20), interpolation=cv2.INTER_CUBIC)
    desc['light'] = 1.0 / (1.0 + np.exp(-3.0 * (light + 0.4))) if prof.sunny else \
        0.8 + 0.2 / (1.0 + np.exp(-light))
    desc['light_dir'] = rng.uniform(0, 2 * np.pi)
    desc['back_layer'] = (rng.uniform(0.1, 0.4), rng.uniform(0.0, 0.004) * wn)
    desc['front'] = _describe_front_leaves(rng, prof, hn, wn)
    desc['saturation_gain'] = _uniform(rng, prof.saturation_gain)
    desc['gamma'] = _uniform(rng, prof.gamma)
    desc['white_balance'] = np.array(prof.cast) * np.exp(rng.normal(0, 0.006, 3))
    desc['vignette'] = rng.uniform(0.0, 0.25)
    desc['haze'] = _uniform(rng, prof.haze)
    desc['blur'] = _uniform(rng, prof.blur_sigma)
    desc['motion'] = (_uniform(rng, prof.motion_blur), rng.uniform(0, np.pi))
    desc['jpeg'] = int(rng.integers(prof.jpeg_quality[0], prof.jpeg_quality[1] + 1))
    return desc
