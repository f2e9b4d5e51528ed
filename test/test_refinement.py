"""Tests for RGR refinement (Step 3): synthetic blossoms, edge cases, confinement, errors."""

import math

import cv2
from flower_seg_ros.core.refinement import refine_rgr, rgr_regions, RGRParams, RGRResult, thin
import numpy as np
import pytest

#: Refinement must beat plain thresholding ``S > tau0`` by at least this much IoU.
IOU_MARGIN = 0.1


def iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def blossom_scene(shape=(160, 200), seed=0):
    """Bright discs and five-petal blossoms on a textured green background; (image, truth)."""
    rng = np.random.default_rng(seed)
    h, w = shape
    noise = cv2.resize(rng.normal(0, 1, (h // 6 + 1, w // 6 + 1, 3)).astype(np.float32), (w, h))
    green = np.stack([60 + 20 * noise[..., 0], 115 + 30 * noise[..., 1],
                      40 + 15 * noise[..., 2]], -1) + rng.normal(0, 6, (h, w, 3))
    image = np.clip(green, 0, 255).astype(np.uint8)
    truth = np.zeros(shape, np.uint8)
    cv2.circle(truth, (40, 40), 14, 1, -1)
    cv2.circle(truth, (150, 45), 8, 1, -1)
    cv2.circle(truth, (165, 120), 5, 1, -1)
    for cy, cx, r in ((110, 60, 18), (60, 105, 12)):
        cv2.circle(truth, (cx, cy), r // 3, 1, -1)
        for k in range(5):
            angle = 2 * math.pi * k / 5
            py, px = cy + 0.6 * r * math.sin(angle), cx + 0.6 * r * math.cos(angle)
            cv2.circle(truth, (int(round(px)), int(round(py))), int(0.45 * r), 1, -1)
    flower = truth.astype(bool)
    white = np.array([238, 232, 226], np.float32) + rng.normal(0, 8, (flower.sum(), 3))
    image[flower] = np.clip(white, 0, 255).astype(np.uint8)
    return image, flower


def coarse_score(truth, kind):
    """Return a coarse CNN-like score map of ``truth``."""
    t = truth.astype(np.float32)
    h, w = truth.shape
    if kind == 'blurred':
        s = cv2.GaussianBlur(t, (0, 0), 4)
    elif kind == 'down-up':
        s = cv2.resize(cv2.resize(t, (w // 8, h // 8), interpolation=cv2.INTER_AREA), (w, h))
        s = cv2.GaussianBlur(s, (0, 0), 2)
    elif kind == 'shifted':
        s = np.roll(cv2.GaussianBlur(t, (0, 0), 3), (3, -3), axis=(0, 1))
    else:
        raise AssertionError(kind)
    return np.clip(1.3 * s, 0, 1).astype(np.float32)


@pytest.mark.parametrize('kind', ['blurred', 'down-up', 'shifted'])
def test_refinement_beats_thresholding(kind):
    image, truth = blossom_scene()
    score = coarse_score(truth, kind)
    params = RGRParams()
    result = refine_rgr(image, score, params)
    baseline = iou(score > params.tau0, truth)
    refined = iou(result.mask, truth)
    assert refined >= baseline + IOU_MARGIN, (kind, baseline, refined)
    assert refined > 0.8


def test_result_types_and_consistency():
    image, truth = blossom_scene(seed=1)
    score = coarse_score(truth, 'blurred')
    result = refine_rgr(image, score)
    assert isinstance(result, RGRResult)
    assert result.mask.dtype == bool and result.mask.shape == truth.shape
    assert result.mean_vote.dtype == np.float32 and result.spread.dtype == np.float32
    np.testing.assert_array_equal(result.mask, result.mean_vote > 0.5)
    assert result.mean_vote.min() >= 0 and result.mean_vote.max() <= 1
    assert result.spread.min() >= 0 and result.spread.max() <= 0.5


def test_all_background_is_empty():
    image = np.full((120, 90, 3), 255, np.uint8)
    result = refine_rgr(image, np.zeros((120, 90), np.float32))
    assert not result.mask.any()
    assert not result.mean_vote.any() and not result.spread.any()


def test_all_flower_is_full():
    image, _ = blossom_scene((50, 70))
    result = refine_rgr(image, np.ones((50, 70), np.float64))
    assert result.mask.all()
    np.testing.assert_array_equal(result.mean_vote, 1.0)
    np.testing.assert_array_equal(result.spread, 0.0)


@pytest.mark.parametrize('value, expected', [(0.9, True), (0.35, True), (0.2, False),
                                             (0.0, False)])
def test_one_pixel(value, expected):
    # 0.35 and 0.2 are uncertain: no seed candidate, so the pixel falls back to S > tau0.
    result = refine_rgr(np.zeros((1, 1, 3), np.uint8), np.full((1, 1), value))
    assert result.mask.shape == (1, 1)
    assert bool(result.mask[0, 0]) is expected


def test_two_by_three():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (2, 3, 3), dtype=np.uint8)
    score = rng.random((2, 3))
    result = refine_rgr(image, score, RGRParams(n_sets=3))
    assert result.mask.shape == (2, 3)
    assert np.isfinite(result.mean_vote).all()


@pytest.mark.parametrize('columns, expected', [(5, 0.5), (6, 0.6), (4, 0.4)])
def test_single_cluster_votes_its_fraction(columns, expected):
    # Uniform colour, one seed (cell_size larger than R_H): one cluster covers the image and
    # every pixel takes the fraction of pixels with S > tau0.
    image = np.full((10, 10, 3), 200, np.uint8)
    score = np.full((10, 10), 0.2, np.float32)
    score[:, :columns] = 0.9
    result = refine_rgr(image, score, RGRParams(n_sets=2, cell_size=1000))
    np.testing.assert_allclose(result.mean_vote, expected, atol=1e-6)
    assert result.mask.all() == (expected > 0.5)
    assert not result.mask.any() or expected > 0.5


def test_deterministic_for_a_seed_and_sets_differ():
    image, truth = blossom_scene(seed=2)
    rng = np.random.default_rng(5)
    # An ambiguous input: a wide uncertain band and a noisy image.
    score = np.clip(cv2.GaussianBlur(truth.astype(np.float32), (0, 0), 7) * 1.1
                    + rng.normal(0, 0.05, truth.shape), 0, 1).astype(np.float32)
    noisy = np.clip(image + rng.normal(0, 25, image.shape), 0, 255).astype(np.uint8)
    a = refine_rgr(noisy, score, RGRParams(seed=7))
    b = refine_rgr(noisy, score, RGRParams(seed=7))
    c = refine_rgr(noisy, score, RGRParams(seed=8))
    np.testing.assert_array_equal(a.mean_vote, b.mean_vote)
    np.testing.assert_array_equal(a.spread, b.spread)
    assert (a.spread > 0).sum() > 50
    assert not np.array_equal(a.mean_vote, c.mean_vote)


def test_one_set_has_no_spread():
    image, truth = blossom_scene(seed=2)
    result = refine_rgr(image, coarse_score(truth, 'blurred'), RGRParams(n_sets=1))
    assert not result.spread.any()


def test_growth_confined_to_near_detections():
    # A flower-coloured patch far from every detection is never grown into.
    image, truth = blossom_scene((200, 320), seed=4)
    truth[:, 200:] = False
    image[:, 200:] = (60, 115, 40)
    image[60:140, 250:310] = (238, 232, 226)
    score = coarse_score(truth, 'blurred')
    regions = rgr_regions(score)
    assert regions.far[60:140, 250:310].all()
    result = refine_rgr(image, score)
    assert not result.mask[:, 200:].any()
    assert not result.mean_vote[regions.far].any()
    assert not result.spread[regions.far].any()


def test_weak_detection_votes_zero_beside_flowers():
    # A blob scored between tau_b and tau0 has no pixel that votes flower: all its clusters
    # vote 0 (the kernel skips growing such a crop, and its seeds must not take another
    # crop's votes) while the flowers beside it are refined as usual.
    image, truth = blossom_scene((200, 400), seed=7)
    truth[:, 230:] = False
    # A flower in the top-left corner makes the first cluster in packed order a flower one.
    corner = np.zeros_like(truth, np.uint8)
    cv2.circle(corner, (0, 0), 30, 1, -1)
    truth |= corner > 0
    image[truth] = (238, 232, 226)
    score = coarse_score(truth, 'blurred')
    cv2.circle(score, (330, 100), 25, 0.2, -1)
    image[75:126, 305:356] = (238, 232, 226)
    regions = rgr_regions(score)
    assert not regions.far[100, 330] and regions.seeds[:, 280:].any()
    result = refine_rgr(image, score, RGRParams(n_sets=3))
    assert not result.mean_vote[:, 260:].any() and not result.spread[:, 260:].any()
    assert iou(result.mask, truth) > iou(score > 0.3, truth)


def test_regions():
    _, truth = blossom_scene((200, 320), seed=5)
    truth[:, 200:] = False
    score = coarse_score(truth, 'down-up')
    params = RGRParams(tau0=0.4)
    regions = rgr_regions(score, params)
    assert params.tau_f_value == pytest.approx(0.5)
    np.testing.assert_array_equal(regions.vote, score > 0.4)
    assert not (regions.foreground & (score <= 0.5)).any()
    assert regions.foreground.any()
    assert not (regions.background & (score > 0.1)).any()
    assert not (regions.far & ~regions.background).any()
    assert not (regions.seeds & regions.far).any()
    np.testing.assert_array_equal(regions.seeds,
                                  regions.foreground | (regions.background & ~regions.far))
    # Far background lies at least far_margin / 2 from any detection.
    distance = cv2.distanceTransform((score <= 0.1).astype(np.uint8), cv2.DIST_C, 3)
    assert regions.far.any()
    assert distance[regions.far].min() >= 40


def test_far_margin_zero_makes_the_distance_part_far():
    # With no margin the far background is R_B's distance part: every pixel farther than
    # 10 cross dilations from S > tau_b. Background seeds remain only on the skeleton.
    image, truth = blossom_scene(seed=6)
    score = coarse_score(truth, 'blurred')
    regions = rgr_regions(score, RGRParams(far_margin=0))
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    near = cv2.dilate((score > 0.1).astype(np.uint8), cross, iterations=10) > 0
    np.testing.assert_array_equal(regions.far, ~near)
    assert not (regions.seeds & ~regions.foreground & ~near).any()
    result = refine_rgr(image, score, RGRParams(far_margin=0))
    assert not result.mask[regions.far].any()


def test_non_contiguous_inputs():
    image, truth = blossom_scene(seed=7)
    score = coarse_score(truth, 'blurred')
    a = refine_rgr(image, score)
    big_image = np.zeros((image.shape[0], image.shape[1] * 2, 3), np.uint8)
    big_image[:, ::2] = image
    big_score = np.zeros((score.shape[0], score.shape[1] * 2), np.float64)
    big_score[:, ::2] = score
    b = refine_rgr(big_image[:, ::2], big_score[:, ::2])
    np.testing.assert_array_equal(a.mean_vote, b.mean_vote)


@pytest.mark.parametrize('image, score, name', [
    (np.zeros((4, 4), np.uint8), np.zeros((4, 4)), 'image'),
    (np.zeros((4, 4, 3), np.float32), np.zeros((4, 4)), 'image'),
    (np.zeros((0, 4, 3), np.uint8), np.zeros((0, 4)), 'image'),
    ([[0]], np.zeros((1, 1)), 'image'),
    (np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5)), 'fg_score'),
    (np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint8), 'fg_score'),
    (np.zeros((4, 4, 3), np.uint8), np.full((4, 4), np.nan), 'fg_score'),
    (np.zeros((4, 4, 3), np.uint8), np.full((4, 4), np.inf), 'fg_score'),
    (np.zeros((4, 4, 3), np.uint8), np.full((4, 4), 1.5), 'fg_score'),
    (np.zeros((4, 4, 3), np.uint8), np.full((4, 4), -0.1), 'fg_score'),
])
def test_bad_inputs(image, score, name):
    with pytest.raises(ValueError, match=f'^{name}'):
        refine_rgr(image, score)


def test_bad_params_argument():
    with pytest.raises(ValueError, match='^params'):
        refine_rgr(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4)), params={'tau0': 0.3})


@pytest.mark.parametrize('field, value', [
    ('tau0', 0.0), ('tau0', 1.0), ('tau0', float('nan')), ('tau0', '0.3'),
    ('tau_b', 0.0), ('tau_b', 1.2), ('tau_f', float('inf')), ('tau_f', 0.0), ('n_sets', 0),
    ('n_sets', 2.5), ('cell_size', 0), ('compactness', -0.1), ('compactness', math.inf),
    ('far_margin', -1), ('seed', -1), ('seed', 1.0),
])
def test_bad_params(field, value):
    with pytest.raises(ValueError, match=f'^{field}'):
        RGRParams(**{field: value})


def test_tau_f_must_exceed_tau_b():
    with pytest.raises(ValueError, match='^tau_f'):
        RGRParams(tau_b=0.5, tau_f=0.4)
    with pytest.raises(ValueError, match='^tau_f'):
        RGRParams(tau0=0.2, tau_b=0.3)  # 1.25 * 0.2 = 0.25 <= tau_b
    assert RGRParams(tau0=0.9, tau_f=0.95).tau_f_value == 0.95
    assert RGRParams().tau_f_value == pytest.approx(0.375)


def test_high_tau0_leaves_no_sure_foreground_and_still_refines():
    # tau0 = 0.85 is inside (0, 1); the derived tau_F = 1.0625 exceeds every score, so R_F is
    # empty and clusters grown from the near background carry the votes.
    params = RGRParams(tau0=0.85)
    assert params.tau_f_value == pytest.approx(1.0625)
    image = np.full((60, 60, 3), (40, 120, 40), np.uint8)
    image[20:40, 20:40] = 250
    score = np.zeros((60, 60), np.float32)
    score[20:40, 20:40] = 0.95
    assert not rgr_regions(score, params).foreground.any()
    result = refine_rgr(image, score, params)
    assert result.mask[25:35, 25:35].all()
    assert not result.mask[:10].any()


def test_thin_keeps_topology_and_is_thin():
    mask = np.zeros((40, 60), bool)
    mask[5:15, 5:55] = True                    # a bar
    cv2.circle(mask.view(np.uint8), (30, 28), 9, 1, -1)   # a disc touching nothing
    ring = np.zeros((40, 60), np.uint8)
    cv2.circle(ring, (50, 30), 7, 1, 3)
    mask |= ring > 0
    skeleton = thin(mask)
    assert skeleton.dtype == bool and not (skeleton & ~mask).any()
    n_mask = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)[0]
    n_skel = cv2.connectedComponents(skeleton.astype(np.uint8), connectivity=8)[0]
    assert n_skel == n_mask
    # The bar thins to about one pixel per column; the ring keeps its hole.
    assert skeleton[:, 10:50][0:20].sum(axis=0).max() <= 2
    holes = cv2.connectedComponents((~skeleton[20:40, 40:60]).astype(np.uint8),
                                    connectivity=4)[0]
    assert holes >= 3
    assert not thin(np.zeros((3, 3), bool)).any()
    np.testing.assert_array_equal(thin(np.ones((1, 1), bool)), [[True]])


def test_timings_are_reported():
    image, truth = blossom_scene(seed=8)
    timings = {}
    refine_rgr(image, coarse_score(truth, 'blurred'), RGRParams(n_sets=2), timings=timings)
    assert set(timings) == {'regions', 'lab', 'grow', 'combine'}
    assert all(v >= 0 for v in timings.values())


@pytest.mark.parametrize('value', [0.0, -0.5, 1.01, float('nan'), math.inf, '0.5'])
def test_bad_work_scale(value):
    with pytest.raises(ValueError, match='^work_scale'):
        RGRParams(work_scale=value)


#: IoU with the truth at work_scale 0.5 may trail full resolution by at most this much.
WORK_SCALE_IOU_TOLERANCE = 0.05


@pytest.mark.parametrize('kind', ['blurred', 'down-up', 'shifted'])
def test_work_scale_half(kind):
    # 2x the blossom scene, so that the working image at 0.5 has the usual flower sizes.
    image, truth = blossom_scene()
    image = cv2.resize(image, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    truth = cv2.resize(truth.astype(np.uint8), None, fx=2, fy=2,
                       interpolation=cv2.INTER_NEAREST) > 0
    score = cv2.resize(coarse_score(truth[::2, ::2], kind), None, fx=2, fy=2,
                       interpolation=cv2.INTER_LINEAR)
    full = refine_rgr(image, score, RGRParams())
    timings = {}
    half = refine_rgr(image, score, RGRParams(work_scale=0.5), timings=timings)
    assert half.mask.shape == truth.shape and half.mean_vote.shape == truth.shape
    assert half.spread.shape == truth.shape
    assert half.mean_vote.dtype == np.float32 and half.spread.dtype == np.float32
    np.testing.assert_array_equal(half.mask, half.mean_vote > 0.5)
    assert half.mean_vote.min() >= 0 and half.mean_vote.max() <= 1
    assert 'resize' in timings
    baseline = iou(score > 0.3, truth)
    assert iou(half.mask, truth) >= iou(full.mask, truth) - WORK_SCALE_IOU_TOLERANCE
    assert iou(half.mask, truth) >= baseline + IOU_MARGIN, (kind, baseline)


def test_work_scale_edge_cases():
    # Uniform inputs and a size that rounds to one working pixel.
    image, _ = blossom_scene((50, 70))
    result = refine_rgr(image, np.ones((50, 70)), RGRParams(work_scale=0.3))
    assert result.mask.all()
    result = refine_rgr(np.full((40, 30, 3), 255, np.uint8), np.zeros((40, 30)),
                        RGRParams(work_scale=0.5))
    assert not result.mask.any() and not result.spread.any()
    result = refine_rgr(np.zeros((3, 1, 3), np.uint8), np.full((3, 1), 0.9),
                        RGRParams(work_scale=0.1))
    assert result.mask.shape == (3, 1) and result.mask.all()


def _heap_snic_votes(lab, vflag, seeds, spatial_weight, jitter=0.0):
    """Exact SNIC with a binary heap (float64); per-pixel cluster vote of an (h, w) crop.

    ``jitter`` > 0 multiplies every key by ``1 + jitter * u``, ``u`` uniform in [-1, 1]
    (fixed seed): SNIC's sensitivity to key perturbations of that size.
    """
    import heapq

    noise = np.random.default_rng(99)

    h, w = vflag.shape
    labels = np.full((h, w), -1, np.int64)
    cent = []
    heap = []
    order = 0
    # Seeds in raster order, all at distance 0: they leave the heap first, in that order.
    for y, x in sorted((int(p) // w, int(p) % w) for p in seeds):
        labels[y, x] = len(cent)
        cent.append([*lab[y, x].astype(np.float64), float(x), float(y), 1.0,
                     float(vflag[y, x])])
        heap.append((0.0, order, y, x, -1 - labels[y, x]))   # negative: a seed
        order += 1
    scale = np.array([(100 / 255) ** 2, 1.0, 1.0])
    while heap:
        _, _, y, x, k = heapq.heappop(heap)
        if k < 0:
            k = -1 - k
        elif labels[y, x] >= 0:
            continue
        else:
            labels[y, x] = k
            c = cent[k]
            n = c[5] + 1
            for i, v in enumerate((*lab[y, x].astype(np.float64), x, y)):
                c[i] += (v - c[i]) / n
            c[5] = n
            c[6] += vflag[y, x]
        c = cent[k]
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                yy, xx = y + dy, x + dx
                if (dy or dx) and 0 <= yy < h and 0 <= xx < w and labels[yy, xx] < 0:
                    dc = lab[yy, xx] - np.array(c[:3])
                    d = float((scale * dc * dc).sum()
                              + spatial_weight * ((xx - c[3]) ** 2 + (yy - c[4]) ** 2))
                    if jitter:
                        d *= 1.0 + jitter * noise.uniform(-1.0, 1.0)
                    heapq.heappush(heap, (d, order, yy, xx, k))
                    order += 1
    votes = np.array([c[6] / c[5] for c in cent])
    return votes[labels]


@pytest.mark.parametrize('seed', [0, 1, 2, 3])
def test_kernel_matches_exact_heap_snic(seed):
    # The bucket queue (0.8 % wide buckets, float32 distances) against an exact heapq SNIC
    # on a small textured crop: the same seeds give nearly the same clusters.
    from flower_seg_ros.core.refinement import rgr

    rng = np.random.default_rng(seed)
    image, truth = blossom_scene((48, 64), seed=seed)
    image = np.clip(image + rng.normal(0, 10, image.shape), 0, 255).astype(np.uint8)
    lab = cv2.cvtColor(image, cv2.COLOR_RGB2LAB)
    vflag = (rng.random(truth.shape) < 0.5).astype(np.uint8)   # votes tell clusters apart
    h, w = truth.shape
    wp = w + 2
    template = np.full((h + 2) * wp, rgr._BLOCKED, np.int32)
    colour = np.zeros_like(template)
    inner = (np.arange(1, h + 1)[:, None] * wp + np.arange(1, w + 1)[None, :]).ravel()
    template[inner] = rgr._FREE
    colour[inner] = (lab[..., 0].astype(np.int32) | (lab[..., 1].astype(np.int32) << 8)
                     | (lab[..., 2].astype(np.int32) << 16)
                     | (vflag.astype(np.int32) << 24)).ravel()
    candidates = inner.astype(np.int32)
    uniforms = rng.random(h * w // 20)
    spatial_weight = 0.1 ** 2 * uniforms.size / (h * w)
    out = np.zeros(template.size, np.float32)
    rec = np.empty((template.size, 2), np.int32)
    pool = np.empty(8 * rgr._CHUNK, np.int32)     # tiny: exercises the retry path too
    chunk_next = np.empty(8, np.int32)
    crops = np.array([[0, template.size, wp]], np.int64)
    args = (template, colour, crops, candidates, uniforms, spatial_weight, out, rec)
    assert rgr._grow_set(*args, pool, chunk_next) == -1
    n_chunks = template.size // rgr._CHUNK + rgr._N_BUCKETS
    assert rgr._grow_set(*args, np.empty(n_chunks * rgr._CHUNK, np.int32),
                         np.empty(n_chunks, np.int32)) == 0
    picked = candidates[rgr._draw_seeds(candidates.size, uniforms)]
    seeds = [(p // wp - 1) * w + p % wp - 1 for p in picked]
    lab = lab.astype(np.float64)
    reference = _heap_snic_votes(lab, vflag, seeds, spatial_weight)
    got = out[inner].reshape(h, w)
    agree = np.isclose(got, reference, atol=1e-5).mean()
    # SNIC is chaotic in near-ties: the exact heap with its keys perturbed by half a bucket
    # width (0.4 %) is the yardstick for the bucket queue (same seeds, same clusters).
    perturbed = _heap_snic_votes(lab, vflag, seeds, spatial_weight, jitter=0.004)
    yardstick = np.isclose(perturbed, reference, atol=1e-5).mean()
    assert agree > 0.8 and agree >= yardstick - 0.05, (agree, yardstick)
