"""Tests for the refinement choices (issue 12): DenseCRF, RGR + DenseCRF, none, one entry point.

Known shapes (a disc, a square, a triangle and a ring, drawn with scikit-image) in white on a
textured green background; the network-like score maps are blurred or coarse versions of
their truth, so thresholding them misses the sharp outlines a colour-aware refinement can
recover.
"""

import dataclasses

import cv2
from flower_seg_ros.core.refinement import (
    DenseCRFParams, METHODS, PARAMS_TYPES, refine, refine_densecrf, refine_rgr,
    refine_rgr_densecrf, refine_threshold, RefinementResult, RGRDenseCRFParams, RGRParams,
    ThresholdParams)
import numpy as np
import pytest
from skimage.draw import disk, polygon, rectangle

#: A refinement must beat plain thresholding ``S > tau0`` by at least this much IoU.
IOU_MARGIN = 0.1


def iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def shapes_scene(shape=(160, 200), seed=0):
    """Return ``(image, truth)``: white known shapes on a textured green background."""
    rng = np.random.default_rng(seed)
    h, w = shape
    noise = cv2.resize(rng.normal(0, 1, (h // 6 + 1, w // 6 + 1, 3)).astype(np.float32), (w, h))
    green = np.stack([60 + 20 * noise[..., 0], 115 + 30 * noise[..., 1],
                      40 + 15 * noise[..., 2]], -1) + rng.normal(0, 6, (h, w, 3))
    image = np.clip(green, 0, 255).astype(np.uint8)
    truth = np.zeros(shape, bool)
    truth[disk((40, 45), 16, shape=shape)] = True
    truth[rectangle((95, 25), extent=(30, 30), shape=shape)] = True
    truth[polygon(np.array([30, 70, 70]), np.array([140, 115, 165]), shape=shape)] = True
    ring = np.zeros(shape, bool)
    ring[disk((120, 140), 20, shape=shape)] = True
    ring[disk((120, 140), 9, shape=shape)] = False
    truth |= ring
    white = np.array([238, 232, 226], np.float32) + rng.normal(0, 8, (truth.sum(), 3))
    image[truth] = np.clip(white, 0, 255).astype(np.uint8)
    return image, truth


def coarse_score(truth, kind):
    """Return a coarse, CNN-like score map in [0, 1] of ``truth``."""
    t = truth.astype(np.float32)
    h, w = truth.shape
    if kind == 'blurred':
        s = cv2.GaussianBlur(t, (0, 0), 4)
    elif kind == 'down-up':
        s = cv2.resize(cv2.resize(t, (w // 8, h // 8), interpolation=cv2.INTER_AREA), (w, h))
        s = cv2.GaussianBlur(s, (0, 0), 2)
    else:
        raise AssertionError(kind)
    return np.clip(1.3 * s, 0, 1).astype(np.float32)


@pytest.fixture(scope='module')
def scene():
    return shapes_scene()


@pytest.mark.parametrize('kind', ['blurred', 'down-up'])
@pytest.mark.parametrize('work_scale', [1.0, 0.5])
def test_densecrf_recovers_sharp_shapes_better_than_thresholding(scene, kind, work_scale):
    image, truth = scene
    score = coarse_score(truth, kind)
    result = refine_densecrf(image, score, DenseCRFParams(work_scale=work_scale))
    baseline = iou(score > ThresholdParams().tau0, truth)
    refined = iou(result.mask, truth)
    assert refined >= baseline + IOU_MARGIN, (kind, work_scale, baseline, refined)
    assert refined > 0.85, refined
    assert result.method == 'densecrf'


def test_densecrf_result_is_the_marginal_and_has_no_spread(scene):
    image, truth = scene
    score = coarse_score(truth, 'blurred')
    result = refine_densecrf(image, score, bg_score=1.0 - score)
    assert isinstance(result, RefinementResult)
    assert result.mask.dtype == bool and result.mask.shape == truth.shape
    assert result.mean_vote.dtype == np.float32 and result.mean_vote.shape == truth.shape
    assert 0.0 <= result.mean_vote.min() and result.mean_vote.max() <= 1.0
    np.testing.assert_array_equal(result.mask, result.mean_vote > 0.5)
    assert result.spread.dtype == np.float32 and not result.spread.any()
    again = refine_densecrf(image, score)
    np.testing.assert_array_equal(again.mean_vote, result.mean_vote)   # deterministic
    frozen = image.copy()
    frozen.flags.writeable = False       # e.g. an image decoded into a read-only buffer
    np.testing.assert_array_equal(refine_densecrf(frozen, score).mean_vote, result.mean_vote)


def test_densecrf_without_pairwise_terms_is_the_unary_arg_max(scene):
    # No kernels: Q is the normalised clipped softmax, so the mask is fg > bg. A unary built
    # in the wrong label order ([fg, bg]) would give the complement.
    image, truth = scene
    score = coarse_score(truth, 'blurred')
    bare = DenseCRFParams(gaussian_compat=0.0, bilateral_compat=0.0)
    result = refine_densecrf(image, score, bare)
    decided = np.abs(score - 0.5) > 1e-3
    np.testing.assert_array_equal(result.mask[decided], (score > 0.5)[decided])
    np.testing.assert_allclose(result.mean_vote, np.clip(score, 1e-5, 1.0 - 1e-5), atol=1e-4)


def test_densecrf_appearance_kernel_does_the_work(scene):
    # The colour-aware kernel recovers the outlines; the smoothness kernel alone cannot.
    image, truth = scene
    score = coarse_score(truth, 'blurred')
    smooth_only = refine_densecrf(image, score, DenseCRFParams(bilateral_compat=0.0))
    full = refine_densecrf(image, score)
    assert iou(full.mask, truth) >= iou(smooth_only.mask, truth) + 0.05


def blossom_on_sky(sky, radius):
    """Return a pale blossom of ``radius`` px on a uniform grey ``sky``, voted 0.8 (sky 0.02)."""
    image = np.full((320, 320, 3), sky, np.uint8)
    blossom = np.zeros((320, 320), bool)
    blossom[disk((160, 160), radius)] = True
    image[blossom] = (250, 248, 245)
    vote = np.where(blossom, 0.8, 0.02).astype(np.float32)
    return image, blossom, vote


def test_narrower_appearance_kernel_keeps_a_small_blossom_against_a_bright_sky():
    # A 13 px blossom on an overcast sky inside the colour width of 13 (25 units darker than
    # its petals): the 80 px kernel gathers so much similar sky that it outvotes the blossom;
    # the width the refinement has at scale 1.5 (following_bilateral_sxy, 46 px) keeps it.
    from flower_seg_ros.core.defaults import following_bilateral_sxy

    image, blossom, vote = blossom_on_sky(225, 6.5)
    at_scale_1_5 = DenseCRFParams(work_scale=0.75, bilateral_srgb=13.0)

    def kept(bilateral_sxy):
        params = dataclasses.replace(at_scale_1_5, bilateral_sxy=bilateral_sxy)
        return refine_densecrf(image, vote, params, bg_score=1.0 - vote).mask[blossom].mean()

    assert kept(80.0) < 0.1
    assert kept(following_bilateral_sxy(80.0, 1.5)) > 0.5


@pytest.mark.parametrize('sky', [230, 235])
def test_default_colour_width_keeps_a_blossom_on_a_pale_sky(sky):
    # A 20 px blossom 15-20 RGB units brighter than a pale sky, refined as the node does at
    # scale 0.5 (80 px kernel at 0.25 of the image): with a colour width of 13 the sky counts
    # as like the petals and outvotes the blossom; the default 8 keeps the two apart.
    def kept(sky, srgb):
        image, blossom, vote = blossom_on_sky(sky, 10)
        params = DenseCRFParams(work_scale=0.25, bilateral_srgb=srgb)
        return refine_densecrf(image, vote, params, bg_score=1.0 - vote).mask[blossom].mean()

    assert kept(sky, 13.0) < 0.1
    assert kept(sky, DenseCRFParams().bilateral_srgb) > 0.5
    # Where the sky is far from the petals in colour (a darker one), both widths keep it.
    assert kept(150, 13.0) > 0.5
    assert kept(150, DenseCRFParams().bilateral_srgb) > 0.5


def test_densecrf_on_empty_scores_finds_nothing(scene):
    image, _ = scene
    result = refine_densecrf(image, np.zeros(image.shape[:2], np.float32))
    assert not result.mask.any()


def test_work_scale_keeps_the_image_size(scene):
    image, truth = scene
    score = coarse_score(truth, 'down-up')
    result = refine_densecrf(image[:157, :191], score[:157, :191], DenseCRFParams(work_scale=0.3))
    assert result.mask.shape == result.mean_vote.shape == result.spread.shape == (157, 191)


@pytest.mark.parametrize('tau0', [0.05, 0.3, 0.5, 0.9])
def test_none_is_exactly_thresholding(scene, tau0):
    image, truth = scene
    score = coarse_score(truth, 'down-up').astype(np.float64)
    result = refine(image, score, 'none', ThresholdParams(tau0=tau0))
    np.testing.assert_array_equal(result.mask, score > tau0)
    np.testing.assert_array_equal(result.mean_vote, score.astype(np.float32))
    assert result.mean_vote.dtype == np.float32 and not result.spread.any()
    assert result.method == 'none'
    np.testing.assert_array_equal(refine_threshold(image, score, ThresholdParams(tau0)).mask,
                                  result.mask)


def test_rgr_through_refine_equals_refine_rgr(scene):
    image, truth = scene
    score = coarse_score(truth, 'blurred')
    params = RGRParams(n_sets=3)
    direct = refine_rgr(image, score, params)
    result = refine(image, score, 'rgr', params)
    assert result.method == 'rgr'
    np.testing.assert_array_equal(result.mask, direct.mask)
    np.testing.assert_array_equal(result.mean_vote, direct.mean_vote)
    np.testing.assert_array_equal(result.spread, direct.spread)
    np.testing.assert_array_equal(refine(image, score).mask, refine_rgr(image, score).mask)


def test_rgr_then_densecrf_runs_on_the_rgr_vote(scene):
    image, truth = scene
    score = coarse_score(truth, 'blurred')
    params = RGRDenseCRFParams(rgr=RGRParams(n_sets=3))
    timings = {}
    result = refine(image, score, 'rgr+densecrf', params, timings=timings)
    voted = refine_rgr(image, score, params.rgr)
    assert result.method == 'rgr+densecrf'
    np.testing.assert_array_equal(result.spread, voted.spread)
    np.testing.assert_array_equal(result.mask, result.mean_vote > 0.5)
    assert iou(result.mask, truth) >= iou(score > 0.3, truth) + IOU_MARGIN
    # The CRF starts from the vote, not from the scores: without kernels it returns the vote.
    bare = dataclasses.replace(params, densecrf=DenseCRFParams(gaussian_compat=0.0,
                                                               bilateral_compat=0.0))
    plain = refine_rgr_densecrf(image, score, bare)
    np.testing.assert_allclose(plain.mean_vote, np.clip(voted.mean_vote, 1e-5, 1 - 1e-5),
                               atol=1e-4)
    for stage in ('grow', 'crf_unary', 'crf_pairwise', 'crf_inference', 'total'):
        assert timings[stage] >= 0.0, stage


@pytest.mark.parametrize('method', METHODS)
def test_every_method_gives_a_full_result(scene, method):
    image, truth = scene
    score = coarse_score(truth, 'down-up')
    timings = {}
    result = refine(image, score, method, timings=timings)
    assert isinstance(result, RefinementResult) and result.method == method
    for name in ('mask', 'mean_vote', 'spread'):
        assert getattr(result, name).shape == truth.shape, name
    assert result.mask.dtype == bool
    assert result.mean_vote.dtype == result.spread.dtype == np.float32
    assert timings['total'] > 0.0
    assert isinstance(PARAMS_TYPES[method](), PARAMS_TYPES[method])


@pytest.mark.parametrize('field,value', [
    ('gaussian_sxy', 0.0), ('gaussian_sxy', -1.0), ('gaussian_sxy', float('inf')),
    ('gaussian_compat', -0.5), ('bilateral_sxy', 0.0), ('bilateral_srgb', 0.0),
    ('bilateral_srgb', float('nan')), ('bilateral_compat', -1.0), ('iterations', 0),
    ('iterations', 101), ('iterations', 5.0), ('threshold', 0.0), ('threshold', 1.0),
    ('clip', 0.0), ('clip', 0.5), ('work_scale', 0.0), ('work_scale', 1.5),
    ('bilateral_sxy', 'wide'), ('gaussian_compat', True)])
def test_densecrf_params_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=f'^{field}'):
        DenseCRFParams(**{field: value})


def test_densecrf_params_defaults_are_the_issue_settings():
    p = DenseCRFParams()
    assert (p.gaussian_sxy, p.gaussian_compat) == (3.0, 3.0)
    assert (p.bilateral_sxy, p.bilateral_srgb, p.bilateral_compat) == (80.0, 8.0, 10.0)
    assert (p.iterations, p.threshold, p.work_scale) == (5, 0.5, 1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.iterations = 3


@pytest.mark.parametrize('value', [0.0, 1.0, -0.1, 'low', None])
def test_threshold_params_validation(value):
    with pytest.raises(ValueError, match='^tau0'):
        ThresholdParams(tau0=value)


def test_combination_params_validation():
    with pytest.raises(ValueError, match='^rgr'):
        RGRDenseCRFParams(rgr=DenseCRFParams())
    with pytest.raises(ValueError, match='^densecrf'):
        RGRDenseCRFParams(densecrf=RGRParams())


def test_refine_errors_name_the_argument(scene):
    image, truth = scene
    score = coarse_score(truth, 'blurred')
    with pytest.raises(ValueError, match="^method: expected one of 'rgr', 'densecrf'"):
        refine(image, score, 'crf')
    with pytest.raises(ValueError, match='^method'):
        refine(image, score, None)
    with pytest.raises(ValueError, match="^params: method 'densecrf' takes DenseCRFParams"):
        refine(image, score, 'densecrf', RGRParams())
    with pytest.raises(ValueError, match='^params'):
        refine(image, score, 'none', DenseCRFParams())
    with pytest.raises(ValueError, match='^params'):
        refine_densecrf(image, score, ThresholdParams())
    for method in METHODS:
        with pytest.raises(ValueError, match='^image'):
            refine(image.astype(np.float32), score, method)
        with pytest.raises(ValueError, match='^fg_score'):
            refine(image, score[:-1], method)
        with pytest.raises(ValueError, match='^fg_score'):
            refine(image, score * 2.0, method)
    with pytest.raises(ValueError, match='^bg_score'):
        refine(image, score, 'densecrf', bg_score=np.full_like(score, np.nan))
