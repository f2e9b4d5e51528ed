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
# Visible share of a drawn flower's disc area (foreshortening, cluster overlap, occlusion),
# measured on rendered AppleA sets; turns a target coverage into a number of flowers.
_VISIBLE_FRACTION = 0.25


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
    return tuple(float(c) for c in np.clip(np.asarray(rgb) * 255.0, 0, 255))


def _sample_mixture(rng, mixture, n):
    weights = np.array([m[0] for m in mixture], np.float64)
    comp = rng.choice(len(mixture), size=n, p=weights / weights.sum())
    centres = np.array([m[1] for m in mixture])[comp]
    spreads = np.array([m[2] for m in mixture])[comp]
    return np.mod(centres + spreads * rng.standard_normal(n), 360.0)


def _uniform(rng, lo_hi, n=None):
    return rng.uniform(lo_hi[0], lo_hi[1], n)


# ------------------------------------------------------------------------------- shapes

def _leaf_template(k=18):
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    x = np.cos(t)
    # Pointed tip at +x, rounded base at -x.
    y = np.sin(t) * (1.0 - np.abs(x) ** 2) ** 0.35 * (1.0 - 0.3 * x)
    return np.stack([x, y], axis=1) * 0.5          # length 1, width ~1 before aspect


def _half_leaf_template(k=10):
    t = np.linspace(0, np.pi, k)
    x = np.cos(t)
    y = np.sin(t) * (1.0 - np.abs(x) ** 2) ** 0.35 * (1.0 - 0.3 * x)
    return np.stack([x, y], axis=1) * 0.5


def _ellipse_template(k=16):
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    return np.stack([np.cos(t), np.sin(t)], axis=1)


_LEAF = _leaf_template()
_HALF_LEAF = _half_leaf_template()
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
        hue = prof.branch_hue + 10 * rng.standard_normal()
        return hsv_to_rgb(hue, _uniform(rng, prof.branch_sat), _uniform(rng, prof.branch_val))

    n_trunks = int(rng.integers(1, 3)) if prof.name in ('AppleA', 'AppleB') else int(
        rng.integers(0, 2))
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
        target = _uniform(rng, prof.coverage) * hn * wn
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
            area += float(np.sum(np.pi * rr ** 2)) * _VISIBLE_FRACTION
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
        'sat': _uniform(rng, prof.petal_sat, n),
        'val': _uniform(rng, prof.petal_val, n),
        'z': rng.uniform(0.55, 1.0, n),
        'petal_jitter': rng.normal(0, 0.12, (n, 5)),
        'petal_scale': np.exp(rng.normal(0, 0.08, (n, 5))),
        'petal_val': rng.normal(0, 0.03, (n, 5)),
        'centre_scale': rng.uniform(0.18, 0.28, n),
        'aged': rng.random(n) < (0.15 if prof.name.startswith('Apple') else 0.05),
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
    n_fl = min(n_total // 3, 3 * nf)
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
    n_sp = min(n_total // 3, 5 * len(spurs))
    if n_sp:
        base = spurs[rng.integers(0, len(spurs), n_sp)]
        pos.append(base + rng.normal(0, 0.45 * length_med, base.shape))
        zs.append(rng.random(n_sp) ** 3.5)
        angles.append(rng.uniform(0, 2 * np.pi, n_sp))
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
    hue = np.mod(prof.leaf_hue[0] + prof.leaf_hue[1] * rng.standard_normal(n), 360)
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
        'z': z, 'kind': kind, 'half_gain': rng.uniform(0.75, 1.1, n),
        'spec_strength': rng.uniform(0.45, 0.9, n), 'spec_hue': rng.normal(170, 30, n)}


def _describe(rng, prof, hn, wn, layout_mask):
    """Describe the whole scene in native coordinates (no pixels yet)."""
    desc = {}
    desc['horizon'] = _uniform(rng, prof.horizon)
    desc['sky_top'] = hsv_to_rgb(prof.sky_hue + 4 * rng.standard_normal(),
                                 _uniform(rng, prof.sky_sat), _uniform(rng, prof.sky_val))
    desc['sky_bottom'] = hsv_to_rgb(prof.sky_hue - 8 + 4 * rng.standard_normal(),
                                    _uniform(rng, prof.sky_sat) * 0.6,
                                    min(1.0, _uniform(rng, prof.sky_val) * 1.05))
    desc['clouds'] = rng.uniform(0.0, 0.7) if prof.sunny else rng.uniform(0.0, 0.25)
    desc['far_band'] = rng.uniform(0.08, 0.3)
    desc['far_colour'] = hsv_to_rgb(rng.normal(prof.leaf_hue[0], 8), rng.uniform(0.25, 0.55),
                                    _uniform(rng, prof.far_val))
    desc['far_texture'] = str(rng.choice(['foliage', 'foliage2', 'bokeh', 'bokeh2']))
    desc['far_blur'] = rng.uniform(4.0, 14.0)
    desc['ground_texture'] = str(rng.choice(['grass', 'gravel']))
    desc['ground_colour'] = hsv_to_rgb(prof.ground_hue + 12 * rng.standard_normal(),
                                       _uniform(rng, prof.ground_sat),
                                       _uniform(rng, prof.ground_val))
    desc['panel_top'] = rng.uniform(-0.05, 0.06)
    desc['panel_bottom'] = rng.uniform(0.9, 1.08)
    desc['panel_colour'] = hsv_to_rgb(prof.panel_hue + 2 * rng.standard_normal(),
                                      _uniform(rng, prof.panel_sat), _uniform(rng, prof.panel_val))
    desc['panel_gradient'] = rng.uniform(-0.12, 0.12, 2)
    desc['wires'] = [(rng.uniform(0.1, 0.9), rng.uniform(-0.03, 0.03), rng.uniform(2.0, 6.0),
                      rng.uniform(0.25, 0.9))
                     for _ in range(int(rng.integers(0, 3)) if prof.name != 'Peach' else 0)]
    desc['branches'] = _describe_trees(rng, prof, hn, wn)
    desc['branch_z'] = rng.uniform(0.2, 0.55, len(desc['branches']))
    spurs = _spur_points(rng, desc['branches'], prof.leaf_length * 1.2, hn, wn)
    desc['flowers'], desc['buds'] = _describe_flowers(rng, prof, hn, wn, spurs, layout_mask)
    nf = len(desc['flowers']['cx'])
    desc['stamens'] = np.stack([rng.uniform(0, 2 * np.pi, (nf, 12)),
                                rng.uniform(0.1, 0.32, (nf, 12))], -1)
    # Canopy density and light fields on fixed grids (resolution independent).
    bias = {'AppleA': 0.6, 'AppleB': -0.5, 'Peach': -1.0, 'Pear': 0.0}[prof.name]
    dens = rng.standard_normal((6, 9))
    dens = cv2.resize(dens, (36, 24), interpolation=cv2.INTER_CUBIC)
    desc['density'] = 1.0 / (1.0 + np.exp(-2.0 * (dens + bias)))
    desc['leaves'] = _describe_leaves(rng, prof, hn, wn, spurs, desc['flowers'],
                                      desc['density'])
    light = cv2.resize(rng.standard_normal((5, 7)), (28, 20), interpolation=cv2.INTER_CUBIC)
    desc['light'] = 1.0 / (1.0 + np.exp(-3.0 * (light + 0.4))) if prof.sunny else \
        0.8 + 0.2 / (1.0 + np.exp(-light))
    desc['saturation_gain'] = _uniform(rng, prof.saturation_gain)
    desc['gamma'] = _uniform(rng, prof.gamma)
    desc['white_balance'] = np.exp(rng.normal(0, 0.025, 3))
    desc['vignette'] = rng.uniform(0.0, 0.25)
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

def _render_background(rng, prof, desc, shape, sx, sy, s):
    h, w = shape
    yy = (np.arange(h, dtype=np.float32) + 0.5) / h
    image = np.empty((h, w, 3), np.float32)
    labels = np.empty((h, w), np.uint8)
    # Sky: gradient and clouds.
    t = yy[:, None, None]
    sky = desc['sky_top'][None, None] * (1 - t) + desc['sky_bottom'][None, None] * t
    sky = np.broadcast_to(sky, (h, w, 3)).astype(np.float32)
    cloud = _tex.smooth_noise(rng, shape, (4, 6), octaves=4)
    amount = np.clip((cloud - (1.0 - 2.0 * desc['clouds'])) * 0.8, 0, 1)[..., None]
    white = np.array([0.93, 0.94, 0.96], np.float32)
    sky = sky * (1 - amount) + white * amount * float(desc['sky_bottom'].max())
    image[:] = sky
    labels[:] = SKY
    # Far orchard rows along the horizon, then the ground.
    horizon = desc['horizon'] + 0.03 * _tex.smooth_noise(rng, (1, w), (1, 8), octaves=3)[0]
    wave = _tex.smooth_noise(rng, (1, w), (1, 12), octaves=3)[0]
    top = horizon - desc['far_band'] * (1 + 0.5 * wave)
    far = _tex.texture_patch(rng, desc['far_texture'], shape, 420 * s)
    lum = far.mean(axis=2, keepdims=True)
    far = desc['far_colour'][None, None].astype(np.float32) * (0.4 + 1.2 * lum / max(
        float(lum.mean()), 1e-3))
    ground = _tex.texture_patch(rng, desc['ground_texture'], shape, 700 * s)
    glum = ground.mean(axis=2, keepdims=True)
    ground = desc['ground_colour'][None, None].astype(np.float32) * (
        0.5 + glum / max(float(glum.mean()), 1e-3) * 0.5)
    ground *= (0.85 + 0.3 * yy[:, None, None])
    row = yy[:, None]
    far_mask = (row >= top[None, :]) & (row < horizon[None, :])
    ground_mask = row >= horizon[None, :]
    image[far_mask] = far[far_mask]
    labels[far_mask] = LEAF
    image[ground_mask] = ground[ground_mask]
    labels[ground_mask] = GROUND
    sigma = desc['far_blur'] * s
    if sigma > 0.5:
        image = cv2.GaussianBlur(image, (0, 0), sigma)
    if prof.panel:
        top_p = int(round(desc['panel_top'] * h))
        bot_p = int(round(desc['panel_bottom'] * h))
        y0, y1 = max(0, top_p), min(h, bot_p)
        if y1 > y0:
            gx, gy = desc['panel_gradient']
            xx = np.linspace(-1, 1, w, dtype=np.float32)[None, :]
            yp = np.linspace(-1, 1, y1 - y0, dtype=np.float32)[:, None]
            shade = 1.0 + gx * xx + gy * yp
            shade = shade + 0.03 * _tex.smooth_noise(rng, (y1 - y0, w), (3, 20), octaves=2)
            image[y0:y1] = desc['panel_colour'][None, None].astype(np.float32) * shade[..., None]
            labels[y0:y1] = PANEL
    return image, labels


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
    leaf_poly = _to_px(np.einsum('kj,nij->nki', _LEAF, lm) + centres[:, None], sx, sy)
    half_poly = _to_px(np.einsum('kj,nij->nki', _HALF_LEAF, lm) + centres[:, None], sx, sy)
    spec_tpl = _HALF_LEAF * np.array([0.7, 0.55]) + np.array([0.08, 0.03])
    spec_poly = _to_px(np.einsum('kj,nij->nki', spec_tpl, lm) + centres[:, None], sx, sy)
    rib = _to_px(np.einsum('kj,nij->nki', np.array([[0.5, 0.0], [-0.5, 0.0]]), lm)
                 + centres[:, None], sx, sy)
    lit = _field_at(light, leaves['cx'], leaves['cy'], hn, wn)
    depth = 0.55 + 0.45 * leaves['z'] if sunny else 0.75 + 0.25 * leaves['z']
    val = leaves['val'] * depth * ((0.35 + 0.65 * lit) if sunny else lit)
    hue = leaves['hue'].copy()
    shadow = leaves['kind'] == 1
    val[shadow] *= 0.45
    hue[shadow] += 8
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
    fval = flowers['val'] * ((0.6 + 0.4 * flit) if sunny else flit)
    fhue = flowers['hue'].copy()
    fsat = flowers['sat'].copy()
    aged = flowers['aged']
    fr_px = flowers['r'] * s
    # ---- buds
    nb = len(buds['cx'])
    bm = _affine(buds['angle'], buds['r'] * buds['elong'], buds['r'], np.ones(nb), np.zeros(nb))
    bc = np.stack([buds['cx'], buds['cy']], 1)
    bud_poly = _to_px(np.einsum('kj,nij->nki', _CIRCLE, bm) + bc[:, None], sx, sy)
    calyx = _to_px(np.einsum('kj,nij->nki', _CIRCLE_SMALL * np.array([0.55, 0.8])
                             + np.array([-0.75, 0.0]), bm) + bc[:, None], sx, sy)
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
    for _z, kind, i in items:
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
            _draw_flower(canvas, labels, i, prof, petal_px, inner_px, cen_px, st_px, fhue, fsat,
                         fval, aged, fr_px)
        elif kind == 3:
            cv2.fillPoly(canvas, [calyx[i]], _color255(calyx_rgb[i]), aa, _SHIFT)
            cv2.fillPoly(labels, [calyx[i]], LEAF, cv2.LINE_8, _SHIFT)
            cv2.fillPoly(canvas, [bud_poly[i]], _color255(bud_rgb[i]), aa, _SHIFT)
            cv2.fillPoly(labels, [bud_poly[i]], BUD, cv2.LINE_8, _SHIFT)
            cv2.fillPoly(canvas, [hl[i]], _color255(bud_hl[i]), aa, _SHIFT)
        else:
            pts, widths, rgb, _level = branches[i]
            _draw_branch(canvas, labels, pts, widths, rgb, sx, sy, s, sunny, light, hn, wn)


def _draw_flower(canvas, labels, i, prof, petal_px, inner_px, cen_px, st_px, fhue, fsat, fval,
                 aged, fr_px):
    aa = cv2.LINE_AA
    base = hsv_to_rgb(fhue[i], fsat[i], fval[i])
    if aged[i]:
        brown = hsv_to_rgb(32.0, 0.35, fval[i] * 0.85)
    for p in range(5):
        col = base * (1.0 + 0.04 * (p - 2))
        if aged[i] and p % 2 == 0:
            col = brown
        cv2.fillPoly(canvas, [petal_px[i, p]], _color255(col), aa, _SHIFT)
        cv2.fillPoly(labels, [petal_px[i, p]], FLOWER, cv2.LINE_8, _SHIFT)
        if fr_px[i] > 7:
            cv2.polylines(canvas, [petal_px[i, p]], True, _color255(col * 0.82), 1, aa, _SHIFT)
    inner_col = hsv_to_rgb(prof.centre_hue, min(1.0, fsat[i] + 0.08), fval[i] * 0.97)
    for p in range(5):
        cv2.fillPoly(canvas, [inner_px[i, p]], _color255(base * 0.55 + inner_col * 0.45), aa,
                     _SHIFT)
    centre = hsv_to_rgb(prof.centre_hue, 0.55, fval[i] * 0.75)
    cv2.fillPoly(canvas, [cen_px[i]], _color255(centre), aa, _SHIFT)
    st_col = _color255(hsv_to_rgb(50.0, 0.75, min(1.0, fval[i] * 1.05)) if not aged[i]
                       else hsv_to_rgb(28.0, 0.6, fval[i] * 0.55))
    if fr_px[i] > 9:
        rad = max(1, int(round(fr_px[i] * 0.05)))
        for m in range(st_px.shape[1]):
            cv2.circle(canvas, tuple(st_px[i, m]), rad << _SHIFT, st_col, -1, aa, _SHIFT)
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


def _draw_wires(canvas, labels, desc, shape, s):
    h, w = shape
    for y, slope, width, val in desc['wires']:
        y0 = int((y - slope / 2) * h * _ONE)
        y1 = int((y + slope / 2) * h * _ONE)
        th = max(1, int(round(width * s)))
        col = _color255(np.full(3, val))
        cv2.line(canvas, (0, y0), ((w - 1) * _ONE, y1), col, th, cv2.LINE_AA, _SHIFT)
        cv2.line(labels, (0, y0), ((w - 1) * _ONE, y1), BRANCH, th, cv2.LINE_8, _SHIFT)


def _camera(rng, prof, desc, image, labels, s):
    """Class textures, grading, blur, noise; float32 in, uint8 out (before JPEG)."""
    shape = labels.shape
    tex = _tex.smooth_noise(rng, shape, (60, 90), octaves=2)
    fine = _tex.fine_noise(rng, shape, 0.6)
    gain = np.ones(shape, np.float32)
    leaf = labels == LEAF
    gain[leaf] += 0.10 * tex[leaf] + 0.05 * fine[leaf]
    br = labels == BRANCH
    if br.any():
        bark = _tex.texture_patch(rng, 'bark', shape, 300 * s).mean(axis=2)
        bark = bark / max(float(bark.mean()), 1e-3)
        gain[br] *= 0.6 + 0.4 * bark[br]
    fl = (labels == FLOWER) | (labels == BUD)
    gain[fl] += 0.025 * fine[fl]
    gr = labels == GROUND
    gain[gr] += 0.08 * tex[gr]
    image = image * gain[..., None]
    # Vignetting.
    h, w = shape
    yy = np.linspace(-1, 1, h, dtype=np.float32)[:, None]
    xx = np.linspace(-1, 1, w, dtype=np.float32)[None, :]
    image *= (1.0 - desc['vignette'] * 0.5 * (xx ** 2 + yy ** 2))[..., None]
    # White balance, saturation, tone curve.
    image *= desc['white_balance'].astype(np.float32)[None, None]
    grey = image.mean(axis=2, keepdims=True)
    image = grey + (image - grey) * desc['saturation_gain']
    image = np.clip(image, 0, 1) ** desc['gamma']
    # Defocus and motion blur.
    sigma = desc['blur'] * s
    if sigma > 0.3:
        image = cv2.GaussianBlur(image, (0, 0), sigma)
    length, angle = desc['motion']
    length *= s
    if length >= 1.5:
        k = int(math.ceil(length)) | 1
        kernel = np.zeros((k, k), np.float32)
        c = k // 2
        dx, dy = math.cos(angle) * length / 2, math.sin(angle) * length / 2
        cv2.line(kernel, (int(round((c - dx) * 16)), int(round((c - dy) * 16))),
                 (int(round((c + dx) * 16)), int(round((c + dy) * 16))), 1.0, 1, cv2.LINE_AA, 4)
        kernel /= kernel.sum()
        image = cv2.filter2D(image, -1, kernel)
    # Sensor noise (signal dependent), scaled with resolution: averaging s^-2 native pixels
    # into one leaves ~s of the native noise; a floor keeps some grain at small shapes.
    sig = prof.noise_sigma * max(s, 0.4)
    noise = rng.standard_normal(image.shape).astype(np.float32)
    image = image + noise * sig * np.sqrt(np.clip(image, 0.02, 1.0) / 0.5)
    return np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _jpeg(image, quality):
    ok, buf = cv2.imencode('.jpg', cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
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
    image, labels = _render_background(rng_bg, prof, desc, (h, w), sx, sy, s)
    canvas = np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
    _draw_wires(canvas, labels, desc, (h, w), s)
    _render_objects(canvas, labels, prof, desc, sx, sy, s, hn, wn)
    image = _camera(rng_cam, prof, desc, canvas.astype(np.float32) / 255.0, labels, s)
    if jpeg:
        image = _jpeg(image, desc['jpeg'])
    flower_mask = np.isin(labels, FLOWER_MASK_CLASSES)
    meta = {'species': species, 'seed': seed, 'jpeg_quality': desc['jpeg'],
            'jpeg_applied': bool(jpeg), 'n_flowers': int(len(desc['flowers']['cx'])),
            'n_buds': int(len(desc['buds']['cx'])), 'n_leaves': int(len(desc['leaves']['cx'])),
            'layout': 'mask' if layout_mask is not None else 'procedural'}
    return Scene(image=image, labels=labels, flower_mask=flower_mask, meta=meta)
