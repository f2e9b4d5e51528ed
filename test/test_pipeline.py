"""Tests for the ROS-free pipeline with a deterministic colour-based test scorer."""

import cv2
from flower_seg_ros.core.metrics import confusion, segmentation_scores
from flower_seg_ros.core.pipeline import (
    FlowerSegmenter, PipelineConfig, refinement_work_scales, ScoreMaps, SegmentationResult)
from flower_seg_ros.core.refinement import DenseCRFParams, METHODS, RGRParams
import numpy as np
import pytest
from scipy import ndimage

DISCS = [(60, 80, 14), (70, 300, 12), (200, 150, 16), (250, 420, 13), (330, 60, 11),
         (150, 520, 15), (340, 300, 12)]


def whiteness_scorer(portraits):
    """Score portraits by whiteness: bright, unsaturated pixels get a high m_F."""
    p = portraits.astype(np.float32) / 255.0
    white = p.min(axis=3)
    m_f = 12.0 * (white - 0.55)
    m_b = np.zeros_like(m_f)
    return np.stack([m_b, m_f], axis=1)


def scene(shape=(400, 600), discs=DISCS, seed=0):
    """Render white discs on a textured green background; return (image, truth mask)."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(shape[0] // 8 + 1, shape[1] // 8 + 1, 3)).astype(np.float32)
    noise = cv2.resize(noise, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    image = np.empty(shape + (3,), np.float32)
    image[:] = (60, 120, 40)
    image += 18.0 * noise
    truth = np.zeros(shape, np.uint8)
    for r, c, rad in discs:
        cv2.circle(truth, (c, r), rad, 1, -1)
    flower = np.array([235, 232, 225], np.float32) + 8.0 * rng.normal(size=shape + (3,))
    image = np.where(truth[:, :, None] > 0, flower, image)
    return np.clip(image, 0, 255).astype(np.uint8), truth.astype(bool)


def small_config(**kw):
    """Return a small, fast pipeline: 64 px portraits, 3 RGR sets at full resolution.

    The refinement is the shipped default (``rgr+densecrf``) unless ``refinement`` says
    otherwise.
    """
    args = {'portrait_size': 64, 'overlap': 0.1, 'scale': 0.5, 'batch_size': 3,
            'rgr': RGRParams(n_sets=3, far_margin=20), 'min_flower_area': 30}
    args.update(kw)
    return PipelineConfig(**args)


def test_pipeline_finds_white_discs():
    image, truth = scene()
    # The paper's pipeline: plain RGR, 10 sets, full resolution.
    seg = FlowerSegmenter(whiteness_scorer, PipelineConfig.paper(
        portrait_size=64, batch_size=3, rgr=RGRParams()))
    result = seg.segment(image)
    assert isinstance(result, SegmentationResult) and result.refinement == 'rgr'
    assert result.mask.shape == truth.shape and result.mask.dtype == bool
    assert result.count.count == len(DISCS)
    scores = segmentation_scores(confusion(result.mask, truth))
    assert scores['iou'] > 0.85, scores
    found = sorted((round(i.centroid[0]), round(i.centroid[1])) for i in result.count.instances)
    for (r, c), (tr, tc, _) in zip(found, sorted((d[0], d[1], d[2]) for d in DISCS)):
        assert abs(r - tr) <= 2 and abs(c - tc) <= 2
    assert result.mean_vote.shape == truth.shape and result.spread.shape == truth.shape
    for stage in ('resize', 'split', 'network', 'fuse', 'resize_back', 'softmax', 'refine',
                  'count'):
        assert stage in result.timings and result.timings[stage] >= 0.0
    assert result.total_time == pytest.approx(sum(result.timings.values()))


def test_score_maps_are_normalised_and_image_sized():
    image, truth = scene()
    scores = FlowerSegmenter(whiteness_scorer, small_config()).score(image)
    assert isinstance(scores, ScoreMaps)
    for name in ('m_b', 'm_f', 'bg', 'fg'):
        arr = getattr(scores, name)
        assert arr.shape == truth.shape and arr.dtype == np.float32
    np.testing.assert_allclose(scores.bg + scores.fg, 1.0, atol=1e-6)
    assert scores.fg[truth].mean() > 0.9
    assert scores.fg[~truth].mean() < 0.1


def test_fusion_at_scale_one_equals_whole_image_scoring():
    # The test scorer is per-pixel, so portraits + fusion must equal scoring the whole image.
    image, _ = scene((123, 257))
    cfg = small_config(scale=1.0, portrait_size=40, overlap=0.25)
    scores = FlowerSegmenter(whiteness_scorer, cfg).score(image)
    whole = whiteness_scorer(image[None])[0]
    np.testing.assert_array_equal(scores.m_b, whole[0])
    np.testing.assert_array_equal(scores.m_f, whole[1])


def test_refine_with_other_rgr_params_reuses_scores():
    image, truth = scene()
    seg = FlowerSegmenter(whiteness_scorer, small_config(refinement='rgr'))
    scores = seg.score(image)
    a = seg.refine(image, scores)
    b = seg.refine(image, scores, rgr=RGRParams(tau0=0.6, n_sets=2, far_margin=20))
    assert a.scores is scores and b.scores is scores
    assert a.count.count == b.count.count == len(DISCS)
    again = seg.refine(image, scores)
    np.testing.assert_array_equal(a.mask, again.mask)  # deterministic for a seed


def test_extra_scales_average_the_raw_scores_of_every_scale():
    image, _ = scene()
    fused = FlowerSegmenter(whiteness_scorer, small_config(scale=0.5, extra_scales=(2.0,)))
    scores = fused.score(image)
    at_half = FlowerSegmenter(whiteness_scorer, small_config(scale=0.5)).score(image)
    at_one = FlowerSegmenter(whiteness_scorer, small_config(scale=1.0)).score(image)
    np.testing.assert_allclose(scores.m_f, (at_half.m_f + at_one.m_f) / 2, atol=1e-5)
    np.testing.assert_allclose(scores.m_b, (at_half.m_b + at_one.m_b) / 2, atol=1e-5)
    np.testing.assert_allclose(scores.bg + scores.fg, 1.0, atol=1e-6)
    # one timing per stage, the passes of both scales summed in it
    assert list(scores.timings) == ['resize', 'split', 'network', 'fuse', 'resize_back',
                                    'softmax']
    # the second frame reuses each scale's work arrays without touching the first result
    saved = scores.fg.copy()
    fused.score(scene(seed=3, discs=DISCS[:2])[0])
    np.testing.assert_array_equal(scores.fg, saved)


def thin_white_scorer(portraits):
    """Score white only where it is at least 7 px thick: smaller blossoms are not seen."""
    p = portraits.astype(np.float32) / 255.0
    white = np.stack([cv2.erode(w, np.ones((7, 7), np.uint8)) for w in p.min(axis=3)])
    m_f = 30.0 * (white - 0.3)
    return np.stack([np.zeros_like(m_f), m_f], axis=1)


def test_a_finer_extra_scale_finds_blossoms_too_small_for_the_scale():
    # Discs 13 px across are 6.5 network px at scale 0.5, too thin for the scorer; scored
    # also at twice the scale, the finer pass sees them and the mean keeps them.
    small = [(60, 80, 6), (70, 300, 6), (200, 150, 6), (250, 420, 6)]
    image, truth = scene(discs=small)
    config = small_config(scale=0.5, refinement='none', min_flower_area=5)
    alone = FlowerSegmenter(thin_white_scorer, config).segment(image)
    both = FlowerSegmenter(thin_white_scorer,
                           small_config(scale=0.5, refinement='none', min_flower_area=5,
                                        extra_scales=(2.0,))).segment(image)
    assert alone.count.count == 0
    assert both.count.count == len(small)
    assert segmentation_scores(confusion(both.mask, truth))['precision'] > 0.95


@pytest.mark.parametrize('scale', [0.5, 1.0])
def test_repeated_frames_do_not_overwrite_earlier_results(scale):
    # The segmenter reuses work arrays between same-sized frames; results must stay intact.
    first_image, _ = scene(seed=1)
    second_image, _ = scene(seed=2, discs=DISCS[:3])
    seg = FlowerSegmenter(whiteness_scorer, small_config(scale=scale))
    first = seg.score(first_image)
    saved = {name: getattr(first, name).copy() for name in ('m_b', 'm_f', 'bg', 'fg')}
    second = seg.score(second_image)
    for name, value in saved.items():
        np.testing.assert_array_equal(getattr(first, name), value)
    assert not np.array_equal(first.fg, second.fg)
    fresh = FlowerSegmenter(whiteness_scorer, small_config(scale=scale)).score(second_image)
    np.testing.assert_array_equal(second.fg, fresh.fg)


@pytest.mark.parametrize('scale', [0.5, 1.0])
def test_frames_of_different_sizes_in_one_stream(scale):
    # The bundled samples mix 2704x1520 vehicle frames and an 858x1151 photograph: the work
    # arrays follow each frame's size, and every result is the one of a fresh segmenter.
    landscape, _ = scene((400, 600), seed=1)
    portrait, _ = scene((500, 330), discs=[(100, 100, 14), (300, 200, 12)], seed=2)
    seg = FlowerSegmenter(whiteness_scorer, small_config(scale=scale, refinement='rgr'))
    results = [seg.segment(image) for image in (landscape, portrait, landscape)]
    for image, result in zip((landscape, portrait, landscape), results):
        fresh = FlowerSegmenter(whiteness_scorer, small_config(scale=scale, refinement='rgr'))
        expected = fresh.segment(image)
        assert result.mask.shape == image.shape[:2]
        np.testing.assert_array_equal(result.scores.fg, expected.scores.fg)
        np.testing.assert_array_equal(result.mask, expected.mask)
    assert [r.count.count for r in results] == [len(DISCS), 2, len(DISCS)]


def test_image_smaller_than_a_portrait():
    image, truth = scene((50, 70), discs=[(25, 35, 10)])
    result = FlowerSegmenter(whiteness_scorer, small_config(scale=1.0)).segment(image)
    assert result.mask.shape == (50, 70)
    assert result.count.count == 1


def test_split_touching_option_is_used():
    discs = [(100, 100, 18), (100, 134, 18)]
    image, _ = scene((200, 240), discs=discs)
    plain = FlowerSegmenter(whiteness_scorer, small_config(scale=1.0)).segment(image)
    split = FlowerSegmenter(whiteness_scorer,
                            small_config(scale=1.0, split_touching=True)).segment(image)
    assert plain.count.count == 1
    assert split.count.count == 2


def test_split_depth_is_passed_to_the_count():
    # A small blossom against a large one: in the refined mask its distance peak rises less
    # than 2 px above the saddle, so the default depth keeps them whole and 0.5 px splits them.
    image, _ = scene((120, 160), discs=[(60, 60, 20), (60, 86, 10)])
    counts = [FlowerSegmenter(whiteness_scorer, small_config(
        scale=1.0, split_touching=True, **depth)).segment(image).count.count
        for depth in ({}, {'split_depth': 0.5})]
    assert counts == [1, 2]


@pytest.mark.parametrize('image', [np.zeros((40, 40), np.uint8),
                                   np.zeros((40, 40, 3), np.float32),
                                   np.zeros((0, 40, 3), np.uint8),
                                   np.zeros((40, 40, 4), np.uint8), 'image.png'])
def test_bad_images_raise(image):
    seg = FlowerSegmenter(whiteness_scorer, small_config())
    with pytest.raises(ValueError, match='^image'):
        seg.segment(image)


def test_score_shape_mismatch_raises():
    image, _ = scene()
    seg = FlowerSegmenter(whiteness_scorer, small_config())
    scores = seg.score(image)
    with pytest.raises(ValueError, match='^scores'):
        seg.refine(image[:, :-1], scores)
    with pytest.raises(ValueError, match='^scores'):
        seg.refine(image, (scores.bg, scores.fg))
    bad = ScoreMaps(scores.m_b, scores.m_f, scores.bg, scores.fg * 2.0)
    with pytest.raises(ValueError, match='^scores'):
        seg.refine(image, bad)
    with pytest.raises(ValueError, match='^rgr'):
        seg.refine(image, scores, rgr={'tau0': 0.3})


def test_bad_scorer_output_raises():
    image, _ = scene((100, 100))
    one_channel = FlowerSegmenter(lambda p: whiteness_scorer(p)[:, 1:], small_config())
    with pytest.raises(ValueError, match='^scorer'):
        one_channel.score(image)

    def nan_scorer(p):
        out = whiteness_scorer(p)
        out[0, 1, 3, 3] = np.nan
        return out

    with pytest.raises(ValueError, match='^scorer'):
        FlowerSegmenter(nan_scorer, small_config()).score(image)
    wrong_size = FlowerSegmenter(lambda p: whiteness_scorer(p)[:, :, 1:], small_config())
    with pytest.raises(ValueError, match='^scorer'):
        wrong_size.score(image)
    with pytest.raises(ValueError, match='^scorer'):
        FlowerSegmenter(None)


@pytest.mark.parametrize('field,value', [
    ('portrait_size', 15), ('portrait_size', 64.0), ('overlap', 0.5), ('overlap', -0.1),
    ('scale', 0.0), ('scale', -1.0), ('batch_size', 0), ('rgr', None),
    ('min_flower_area', 0), ('split_touching', 1), ('split_depth', 0.0),
    ('split_depth', float('nan')), ('refinement', 'crf'),
    ('refinement', None), ('densecrf', None), ('densecrf', RGRParams()),
    ('extra_scales', 1.5), ('extra_scales', (0.0,)), ('extra_scales', (float('nan'),)),
    ('extra_scales', (9.0,))])
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=f'^{field}'):
        PipelineConfig(**{field: value})


def test_default_config_is_the_shipped_pipeline():
    cfg = PipelineConfig()
    assert (cfg.portrait_size, cfg.overlap, cfg.scale, cfg.batch_size) == (321, 0.10, 0.5, 8)
    assert cfg.min_flower_area == 30 and not cfg.split_touching and cfg.split_at_detections
    # RGR then the CRF on its vote, RGR at the network's resolution, the CRF at half of it.
    assert cfg.refinement == 'rgr+densecrf'
    assert cfg.rgr == RGRParams(work_scale=0.5)
    assert cfg.densecrf == DenseCRFParams(work_scale=0.25)
    assert refinement_work_scales(cfg.scale) == (0.5, 0.25)
    assert refinement_work_scales(0.25) == (0.25, 0.125)
    assert refinement_work_scales(1.5) == (1.0, 0.75)
    assert FlowerSegmenter(whiteness_scorer).config == cfg
    assert SegmentationResult.__dataclass_fields__['refinement'].default == cfg.refinement
    with pytest.raises(ValueError, match='^config'):
        FlowerSegmenter(whiteness_scorer, config={'scale': 0.5})


def test_paper_preset_is_plain_rgr_at_full_resolution():
    paper = PipelineConfig.paper()
    assert paper.refinement == 'rgr'
    assert paper.rgr == RGRParams() and paper.rgr.work_scale == 1.0
    assert paper.densecrf == DenseCRFParams() and paper.densecrf.work_scale == 1.0
    shipped = PipelineConfig()
    for name in ('portrait_size', 'overlap', 'scale', 'batch_size', 'min_flower_area'):
        assert getattr(paper, name) == getattr(shipped, name), name
    assert PipelineConfig.paper(scale=0.25, refinement='none').scale == 0.25
    with pytest.raises(ValueError, match='^scale'):
        PipelineConfig.paper(scale=0.0)


def test_from_model_file_missing_path_raises(tmp_path):
    pytest.importorskip('torch')
    missing = tmp_path / 'no_such_model.pt'
    with pytest.raises(ValueError, match='no_such_model'):
        FlowerSegmenter.from_model_file(missing)


@pytest.mark.parametrize('method', METHODS)
def test_every_refinement_segments_and_counts_the_discs(method):
    image, truth = scene()
    seg = FlowerSegmenter(whiteness_scorer, small_config(refinement=method))
    result = seg.segment(image)
    assert result.refinement == method
    assert result.count.count == len(DISCS)
    assert segmentation_scores(confusion(result.mask, truth))['iou'] > 0.8
    for name in ('mask', 'mean_vote', 'spread'):
        assert getattr(result, name).shape == truth.shape, name
    assert 'refine' in result.timings and 'count' in result.timings
    if method in ('densecrf', 'none'):
        assert not result.spread.any()
    if method == 'none':
        np.testing.assert_array_equal(result.mask, result.scores.fg > seg.config.rgr.tau0)


def _two_detections_one_region(refinement, split_at_detections):
    """Refine two touching white discs whose scores have a gap between them."""
    image, _ = scene((200, 240), discs=[(100, 100, 18), (100, 134, 18)])
    seg = FlowerSegmenter(whiteness_scorer, small_config(
        scale=1.0, refinement=refinement, split_at_detections=split_at_detections))
    scores = seg.score(image)
    fg = scores.fg.copy()
    fg[:, 115:120] = np.minimum(fg[:, 115:120], 0.2)      # two separate detections S > tau0
    gapped = ScoreMaps(m_b=scores.m_b, m_f=scores.m_f, bg=1.0 - fg, fg=fg)
    return seg.refine(image, gapped)


@pytest.mark.parametrize('method', METHODS)
def test_split_at_detections_with_every_refinement(method):
    result = _two_detections_one_region(method, True)
    assert result.count.count == 2
    if method != 'none':
        # The refinement joins the two discs (one colour region); the split makes it two.
        assert ndimage.label(result.mask)[1] == 1
        assert _two_detections_one_region(method, False).count.count == 1


def test_refine_overrides_the_refinement_and_crf_params():
    image, truth = scene()
    seg = FlowerSegmenter(whiteness_scorer, small_config(refinement='rgr'))
    scores = seg.score(image)
    plain = seg.refine(image, scores, refinement='none')
    assert plain.refinement == 'none'
    np.testing.assert_array_equal(plain.mask, scores.fg > seg.config.rgr.tau0)
    tighter = seg.refine(image, scores, rgr=RGRParams(tau0=0.6), refinement='none')
    np.testing.assert_array_equal(tighter.mask, scores.fg > 0.6)
    crf = seg.refine(image, scores, refinement='densecrf')
    off = seg.refine(image, scores, refinement='densecrf',
                     densecrf=DenseCRFParams(gaussian_compat=0.0, bilateral_compat=0.0))
    assert crf.refinement == off.refinement == 'densecrf'
    np.testing.assert_array_equal(off.mask, scores.fg > scores.bg)   # the unary alone
    assert seg.refine(image, scores).refinement == 'rgr'
    with pytest.raises(ValueError, match='^refinement'):
        seg.refine(image, scores, refinement='crf')
    with pytest.raises(ValueError, match='^densecrf'):
        seg.refine(image, scores, refinement='densecrf', densecrf=RGRParams())
