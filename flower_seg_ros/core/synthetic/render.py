"""Synthetic orchard scenes with exact per-pixel labels.

A scene is first *described* in the species' native pixel coordinates from one random stream
(trees, leaves, flowers, buds, light), then *rasterised* at the requested shape with OpenCV
(anti-aliased polygons, sub-pixel coordinates), so a smaller shape renders the same scene with
every size scaled. Camera effects follow: defocus, motion blur, colour grading, sensor noise
and a JPEG round trip. Everything is vectorised numpy / OpenCV; Python loops run over objects
(a few thousand calls to ``cv2.fillPoly``), never over pixels.

Ground truth: ``flower_mask`` holds the visible pixels of open flowers *and* buds (label
``flower`` or ``bud``). The paper's annotations count buds as flowers: it attributes most of
its Peach false negatives to buds, which only makes sense if buds are in the ground truth, and
it names AppleB's many buds as a difficulty of that set. ``labels`` keeps the two apart.
"""

from dataclasses import dataclass, field
import math

import cv2
from flower_seg_ros.core.synthetic import layout as _layout
from flower_seg_ros.core.synthetic import textures as _tex
from flower_seg_ros.core.synthetic.profiles import NATIVE_SHAPE, PROFILES, SPECIES
from flower_seg_ros.core.validation import check_binary_mask, check_int
import numpy as np

SCENE_CLASSES = ('sky', 'leaf', 'branch', 'ground', 'panel', 'flower', 'bud')
SKY, LEAF, BRANCH, GROUND, PANEL, FLOWER, BUD = range(7)
FLOWER_MASK_CLASSES = (FLOWER, BUD)

_SHIFT = 3                      # sub-pixel bits for cv2 drawing
_ONE = 1 << _SHIFT


@dataclass
class Scene:
    """One rendered scene: image, per-pixel class ids and the evaluation ground truth."""

    image: np.ndarray           # uint8 H×W×3 RGB
    labels: np.ndarray          # uint8 H×W, index into SCENE_CLASSES
    flower_mask: np.ndarray     # bool H×W, visible open flowers and buds
    meta: dict = field(default_factory=dict)   # species, seed, jpeg_quality, object counts


# ----------------------------------------------------------------------------- colour helpers

def hsv_to_rgb(h, s, v):
    """Vectorised HSV -> RGB; hue in degrees, s and v in [0, 1]; returns (..., 3) float."""
    h = np.mod(np.asarray(h, np.float64), 360.0) / 60.0
    s = np.clip(np.asarray(s, np.float64), 0.0, 1.0)
    v = np.clip(np.asarray(v, np.float64), 0.0, 1.0)
    h, s, v = np.broadcast_arrays(h, s, v)
    i = np.floor(h).astype(int) % 6
    f = h - np.floor(h)
    p = v * (1 - s)
    q = v * (1 - s * f)
    t = v * (1 - s * (1 - f))
    r = np.choose(i, [v, q, p, p, t, v])
    g = np.choose(i, [t, v, v, q, p, p])
    b = np.choose(i, [p, p, t, v, v, q])
    return np.stack([r, g, b], axis=-1)


def _color255(rgb):
    return tuple(min(255.0, max(0.0, float(c) * 255.0)) for c in rgb)


def gaussian_blur(image, sigma):
    """Gaussian blur; large sigmas run on a downscaled copy (same look, a fraction of the cost)."""
    if sigma < 0.3:
        return image
    if sigma <= 4.0:
        return cv2.GaussianBlur(image, (0, 0), sigma)
    h, w = image.shape[:2]
    f = sigma / 2.0
    small = cv2.resize(image, (max(1, int(round(w / f))), max(1, int(round(h / f)))),
                       interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / f * 0.9)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _sample_mixture(rng, mixture, n):
    weights = np.array([m[0] for m in mixture], np.float64)
    comp = rng.choice(len(mixture), size=n, p=weights / weights.sum())
    centres = np.array([m[1] for m in mixture])[comp]
    spreads = np.array([m[2] for m in mixture])[comp]
    return np.mod(centres + spreads * rng.standard_normal(n), 360.0)


def _uniform(rng, lo_hi, n=None):
    return rng.uniform(lo_hi[0], lo_hi[1], n)


# ------------------------------------------------------------------------------- shapes

def _leaf_outline(t, tip, base):
    """Return a leaf outline (length 1 along x, tip at +x).

    ``tip`` sharpens the tip; ``base`` widens the base side (ovate) or, negative, the tip side.
    """
    x = np.cos(t)
    y = np.sin(t) * (1.0 - np.abs(x) ** 2) ** tip * (1.0 - base * x)
    return np.stack([x, y], axis=1) * 0.5


# Elliptic, ovate and lanceolate leaves: (tip sharpness, base width skew).
_LEAF_KINDS = ((0.35, 0.3), (0.45, 0.45), (0.6, 0.1))


def _leaf_templates(k=18, half_k=10):
    full = np.stack([_leaf_outline(np.linspace(0, 2 * np.pi, k, endpoint=False), *kind)
                     for kind in _LEAF_KINDS])
    half = np.stack([_leaf_outline(np.linspace(0, np.pi, half_k), *kind)
                     for kind in _LEAF_KINDS])
    return full, half


def _ellipse_template(k=16):
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    return np.stack([np.cos(t), np.sin(t)], axis=1)


_LEAF, _HALF_LEAF = _leaf_templates()
_CIRCLE = _ellipse_template(16)
_CIRCLE_SMALL = _ellipse_template(10)


def _affine(angle, sx, sy, squash, squash_axis):
    """2×2 matrices: scale (sx, sy), rotate by angle, then squash along squash_axis."""
    ca, sa = np.cos(angle), np.sin(angle)
    rot = np.stack([np.stack([ca, -sa], -1), np.stack([sa, ca], -1)], -2)
    scale = np.zeros(rot.shape)
    scale[..., 0, 0] = sx
    scale[..., 1, 1] = sy
    cb, sb = np.cos(squash_axis), np.sin(squash_axis)
    rb = np.stack([np.stack([cb, -sb], -1), np.stack([sb, cb], -1)], -2)
    sq = np.zeros(rot.shape)
    sq[..., 0, 0] = 1.0
    sq[..., 1, 1] = squash
    rbt = np.swapaxes(rb, -1, -2)
    return rb @ sq @ rbt @ rot @ scale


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
            if len(spurs) and rng.random() < 0.85:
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
        'z': z, 'kind': kind, 'shape': rng.integers(0, len(_LEAF_KINDS), n),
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
        'shape': rng.integers(0, len(_LEAF_KINDS), n),
        'rgb': hsv_to_rgb(_uniform(rng, prof.leaf_hue, n),
                          _uniform(rng, prof.leaf_sat, n), _uniform(rng, prof.leaf_val, n) * 0.7),
        'blur': rng.uniform(0.004, 0.012, n) * wn}


def _describe(rng, prof, hn, wn, layout_mask):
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
    desc['wires'] = [(rng.uniform(0.1, 0.9), rng.uniform(-0.03, 0.03), rng.uniform(2.0, 6.0),
                      rng.uniform(0.25, 0.9))
                     for _ in range(int(rng.integers(0, 3)) if prof.wires else 0)]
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


def _field_at(grid, x, y, hn, wn):
    fh, fw = grid.shape
    iy = np.clip((np.asarray(y) / hn * fh).astype(int), 0, fh - 1)
    ix = np.clip((np.asarray(x) / wn * fw).astype(int), 0, fw - 1)
    return grid[iy, ix]


# ------------------------------------------------------------------------------- rasterising

def _render_background(rng, prof, desc, shape, s):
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
    if prof.panel:
        y0 = max(0, int(round(desc['panel_top'] * h)))
        y1 = min(h, int(round(desc['panel_bottom'] * h)))
        if y1 > y0:
            image[y0:y1] = _panel(rng, desc, (y1 - y0, w))
            labels[y0:y1] = PANEL
    return image, labels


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


def _to_px(points, sx, sy):
    return np.round(points * np.array([sx, sy]) * _ONE).astype(np.int32)


def _render_objects(canvas, labels, prof, desc, sx, sy, s, hn, wn):
    leaves, flowers, buds = desc['leaves'], desc['flowers'], desc['buds']
    light = desc['light']
    sunny = prof.sunny
    # ---- leaves: polygons and colours, vectorised.
    lm = _affine(leaves['angle'], leaves['length'], leaves['length'] * leaves['aspect'],
                 leaves['squash'], leaves['squash_axis'])
    centres = np.stack([leaves['cx'], leaves['cy']], 1)
    shape_kind = leaves['shape']
    leaf_poly = _to_px(np.einsum('nkj,nij->nki', _LEAF[shape_kind], lm) + centres[:, None],
                       sx, sy)
    half_poly = _to_px(np.einsum('nkj,nij->nki', _HALF_LEAF[shape_kind], lm)
                       + centres[:, None], sx, sy)
    spec_tpl = _HALF_LEAF[shape_kind] * np.array([0.7, 0.55]) + np.array([0.08, 0.03])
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
    fm = _affine(np.zeros(nf), np.ones(nf), np.ones(nf), flowers['tilt'], flowers['tilt_axis'])
    fc = np.stack([flowers['cx'], flowers['cy']], 1)
    ang = flowers['rot'][:, None] + np.arange(5)[None] * (2 * np.pi / 5) + flowers['petal_jitter']
    sc = flowers['r'][:, None] * flowers['petal_scale']                       # (n, 5)
    ca, sa = np.cos(ang), np.sin(ang)
    tx = _CIRCLE[:, 0][None, None] * rpet + rpet                              # radial axis
    ty = _CIRCLE[:, 1][None, None] * tpet
    px = sc[..., None] * (tx * ca[..., None] - ty * sa[..., None])
    py = sc[..., None] * (tx * sa[..., None] + ty * ca[..., None])
    local = np.stack([px, py], -1)                                            # (n, 5, K, 2)
    petal = np.einsum('npkj,nij->npki', local, fm) + fc[:, None, None]
    inner = np.einsum('npkj,nij->npki', local * 0.5, fm) + fc[:, None, None]
    petal_px = _to_px(petal, sx, sy)
    inner_px = _to_px(inner, sx, sy)
    cen = np.einsum('kj,nij->nki', _CIRCLE_SMALL, fm) * (flowers['r'] * flowers['centre_scale'])[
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
    bm = _affine(buds['angle'], buds['r'] * buds['elong'], buds['r'], np.ones(nb), np.zeros(nb))
    bc = np.stack([buds['cx'], buds['cy']], 1)
    bud_poly = _to_px(np.einsum('kj,nij->nki', _CIRCLE, bm) + bc[:, None], sx, sy)
    calyx = _to_px(np.einsum('kj,nij->nki', _CIRCLE_SMALL * np.array([0.4, 0.6])
                             + np.array([-0.8, 0.0]), bm) + bc[:, None], sx, sy)
    hl = _to_px(np.einsum('kj,nij->nki', _CIRCLE_SMALL * 0.35 + np.array([0.25, -0.3]), bm)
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


def _composite_front(image, labels, desc, sx, sy, s):
    """Blend the defocused lens-side leaves over the float image (in place on labels)."""
    front = desc['front']
    n = len(front['cx'])
    if n == 0:
        return image
    h, w = labels.shape
    premult = np.zeros((h, w, 3), np.float32)
    alpha = np.zeros((h, w), np.float32)
    lm = _affine(front['angle'], front['length'], front['length'] * front['aspect'],
                 np.ones(n), np.zeros(n))
    centres = np.stack([front['cx'], front['cy']], 1)
    polys = _to_px(np.einsum('nkj,nij->nki', _LEAF[front['shape']], lm) + centres[:, None],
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


def _draw_wires(canvas, labels, desc, shape, s):
    h, w = shape
    for y, slope, width, val in desc['wires']:
        y0 = int((y - slope / 2) * h * _ONE)
        y1 = int((y + slope / 2) * h * _ONE)
        th = max(1, int(round(width * s)))
        col = _color255(np.full(3, val))
        cv2.line(canvas, (0, y0), ((w - 1) * _ONE, y1), col, th, cv2.LINE_AA, _SHIFT)
        cv2.line(labels, (0, y0), ((w - 1) * _ONE, y1), BRANCH, th, cv2.LINE_8, _SHIFT)


# Per-class amplitude of the medium-scale texture and of the fine grain (multiplicative).
_TEXTURE_AMP = np.array([0.02, 0.10, 0.0, 0.08, 0.0, 0.0, 0.0], np.float32)
_GRAIN_AMP = np.array([0.0, 0.05, 0.03, 0.04, 0.01, 0.025, 0.025], np.float32)


def _camera(rng, prof, desc, image, labels, s):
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


def _jpeg(image, quality, scale):
    ok, buf = cv2.imencode('.jpg', cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                           jpeg_params(quality, scale))
    if not ok:                               # pragma: no cover - OpenCV always encodes uint8
        raise RuntimeError('JPEG encoding failed')
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def render_scene(species, seed, shape=None, layout_mask=None, jpeg=True):
    """Render one synthetic orchard scene.

    Args:
        species: one of ``SPECIES`` (picks the profile: light, background, flower colours).
        seed: non-negative integer; the same (species, seed, layout) gives the same scene.
        shape: (H, W) of the output; ``None`` gives ``NATIVE_SHAPE[species]``. A smaller shape
            renders the same scene with every size scaled.
        layout_mask: optional 2-D bool (or 0/255) array of any size, e.g. a real USDA mask;
            flowers are placed where it is set (stretched over the image).
        jpeg: apply the JPEG round trip of the camera profile (default True).

    Returns:
        Scene with ``image`` (uint8 RGB), ``labels`` (SCENE_CLASSES ids) and ``flower_mask``.
    """
    if species not in PROFILES:
        raise ValueError(f'species: expected one of {SPECIES}, got {species!r}')
    seed = check_int(seed, 'seed', 0)
    hn, wn = NATIVE_SHAPE[species]
    if shape is None:
        shape = (hn, wn)
    if len(tuple(shape)) != 2:
        raise ValueError(f'shape: expected (H, W), got {shape!r}')
    h = check_int(shape[0], 'shape', 16, 20000)
    w = check_int(shape[1], 'shape', 16, 20000)
    if layout_mask is not None:
        layout_mask = check_binary_mask(np.asarray(layout_mask), name='layout_mask')
    prof = PROFILES[species]
    streams = np.random.SeedSequence([seed, SPECIES.index(species), 7213]).spawn(3)
    rng_desc, rng_bg, rng_cam = (np.random.default_rng(x) for x in streams)
    desc = _describe(rng_desc, prof, hn, wn, layout_mask)
    sx, sy = w / wn, h / hn
    s = math.sqrt(sx * sy)
    image, labels = _render_background(rng_bg, prof, desc, (h, w), s)
    canvas = np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
    _draw_wires(canvas, labels, desc, (h, w), s)
    _render_objects(canvas, labels, prof, desc, sx, sy, s, hn, wn)
    image = _composite_front(canvas.astype(np.float32) / 255.0, labels, desc, sx, sy, s)
    image = _camera(rng_cam, prof, desc, image, labels, s)
    if jpeg:
        image = _jpeg(image, desc['jpeg'], s)
    flower_mask = np.isin(labels, FLOWER_MASK_CLASSES)
    meta = {'species': species, 'seed': seed, 'jpeg_quality': desc['jpeg'],
            'jpeg_params': jpeg_params(desc['jpeg'], s), 'scale': s,
            'jpeg_applied': bool(jpeg), 'n_flowers': int(len(desc['flowers']['cx'])),
            'n_buds': int(len(desc['buds']['cx'])), 'n_leaves': int(len(desc['leaves']['cx'])),
            'layout': 'mask' if layout_mask is not None else 'procedural'}
    return Scene(image=image, labels=labels, flower_mask=flower_mask, meta=meta)
