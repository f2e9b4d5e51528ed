"""Choosing the scale from the blossoms a first pass finds, with a size-selective test scorer."""

import dataclasses

import cv2
from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
from flower_seg_ros.core.refinement import RGRParams
from flower_seg_ros.core.scale_choice import choose_scale, scaled_config
import numpy as np
import pytest


def sized_scorer(portraits, low=12, high=70):
    """Score white blobs as flowers only when they are ``low``-``high`` network px across.

    Like the network, which finds blossoms of the sizes it was trained on and misses much
    smaller ones.
    """
    out = np.zeros((len(portraits), 2) + portraits.shape[1:3], np.float32)
    for i, portrait in enumerate(portraits):
        white = (portrait.min(axis=2) > 180).astype(np.uint8)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(white)
        keep = np.zeros(count, bool)
        diameter = 2.0 * np.sqrt(stats[:, cv2.CC_STAT_AREA] / np.pi)
        keep[1:] = (diameter[1:] >= low) & (diameter[1:] <= high)
        out[i, 1] = np.where(keep[labels], 6.0, -6.0)
    return out


def discs(diameter, shape=(480, 720), spacing=None):
    """Draw a grid of white discs ``diameter`` px across on a green image."""
    image = np.full(shape + (3,), (60, 120, 40), np.uint8)
    step = spacing or int(1.6 * diameter)
    for y in range(step // 2, shape[0] - diameter, step):
        for x in range(step // 2, shape[1] - diameter, step):
            cv2.circle(image, (x, y), diameter // 2, (240, 238, 230), -1)
    return image


def white_scorer(portraits):
    """Score white pixels as flowers at any size."""
    return sized_scorer(portraits, low=0, high=1e9)


def _segmenter(scorer=sized_scorer):
    return FlowerSegmenter(scorer, PipelineConfig(
        portrait_size=257, batch_size=4, rgr=RGRParams(n_sets=2), refinement='none',
        min_flower_area=10))


@pytest.mark.parametrize('diameter, trusted, expected', [
    (30, 1.0, 1.35), (60, 1.0, 0.65), (120, 0.5, 0.35), (240, 0.25, 0.25)])
def test_the_finest_probe_that_sees_the_blossoms_whole_sets_forty_network_pixels(
        diameter, trusted, expected):
    choice = choose_scale(_segmenter(white_scorer), [discs(diameter, shape=(1200, 1600))])
    assert choice.trusted == trusted
    assert choice.diameter == pytest.approx(diameter, rel=0.1)
    assert choice.scale == pytest.approx(expected, rel=0.1)     # 240 px: clipped to 0.25
    assert [p['scale'] for p in choice.probes] == [0.25, 0.5, 1.0]


def test_small_blossoms_missed_at_the_default_scale_are_found_by_the_fine_probe():
    choice = choose_scale(_segmenter(), [discs(16)])
    by_scale = {p['scale']: p for p in choice.probes}
    assert by_scale[0.25]['flowers'] == 0 and by_scale[0.5]['flowers'] == 0
    assert by_scale[1.0]['flowers'] > 20 and choice.trusted == 1.0
    assert choice.scale == 1.5                      # 40 / 16 clipped to the largest scale


def test_no_blossoms_means_no_choice():
    choice = choose_scale(_segmenter(), [np.full((200, 300, 3), 90, np.uint8)])
    assert choice.scale is None and all(p['flowers'] == 0 for p in choice.probes)
    with pytest.raises(ValueError, match='images'):
        choose_scale(_segmenter(), [])


def test_scaled_config_moves_the_refinement_resolutions_with_the_scale():
    config = scaled_config(PipelineConfig(), 1.0)
    assert config.scale == 1.0 and config.rgr.work_scale == 1.0
    assert config.densecrf.work_scale == 0.5
    # the CRF's appearance width narrows with the blossoms: 80 px / sqrt(2) at twice the scale
    assert config.densecrf.bilateral_sxy == pytest.approx(80.0 / np.sqrt(2.0))
    assert scaled_config(PipelineConfig(), 0.5) == PipelineConfig()
    # from the shipped width, whatever the config held: scaling twice is scaling once
    assert scaled_config(scaled_config(PipelineConfig(), 0.25), 1.0) == config


def test_probes_refine_at_following_resolutions_with_the_configured_crf_width(monkeypatch):
    # The blossom size is read with the CRF's own width (a narrower one reads clusters
    # thicker); only the resolutions follow each probe scale.
    seen = []
    segment = FlowerSegmenter.segment

    def recording(self, image):
        seen.append((self.config.scale, self.config.densecrf.work_scale,
                     self.config.densecrf.bilateral_sxy))
        return segment(self, image)

    monkeypatch.setattr(FlowerSegmenter, 'segment', recording)
    choose_scale(_segmenter(), [discs(30)])
    assert seen == [(0.25, 0.125, 80.0), (0.5, 0.25, 80.0), (1.0, 0.5, 80.0)]


def test_probes_read_the_blossoms_at_their_own_scale_alone(monkeypatch):
    # A segmenter with extra scales probes each scale in one pass: the reading is that scale's.
    seen = []
    segment = FlowerSegmenter.segment

    def recording(self, image):
        seen.append(self.config.extra_scales)
        return segment(self, image)

    monkeypatch.setattr(FlowerSegmenter, 'segment', recording)
    fused = FlowerSegmenter(_segmenter().scorer,
                            dataclasses.replace(_segmenter().config, extra_scales=(1.5,)))
    assert choose_scale(fused, [discs(30)]) == choose_scale(_segmenter(), [discs(30)])
    assert seen and set(seen) == {()}


def test_specks_and_clusters_keep_the_blossom_diameter():
    from flower_seg_ros.core.scale_choice import typical_diameter

    mask = np.zeros((400, 600), np.uint8)
    for x in range(60, 560, 120):
        cv2.circle(mask, (x, 100), 28, 1, -1)        # five blossoms 56 px across
    for x in range(100, 300, 56):
        cv2.circle(mask, (x, 300), 28, 1, -1)        # a cluster of four touching ones
    for x in range(320, 600, 14):
        mask[380:384, x:x + 4] = 1                   # specks
    assert typical_diameter([mask > 0]) == pytest.approx(56.0, rel=0.12)
    assert typical_diameter([np.zeros((5, 5), bool)]) is None


def test_scale_for_diameter_shows_blossoms_forty_network_pixels_across():
    from flower_seg_ros.core.scale_choice import scale_for_diameter

    assert scale_for_diameter(80) == 0.5
    assert scale_for_diameter(53) == 0.75            # 0.755 rounded to 0.05
    assert scale_for_diameter(10) == 1.5 and scale_for_diameter(400) == 0.25   # clipped
    with pytest.raises(ValueError, match='diameter'):
        scale_for_diameter(0)


def test_probe_indices_spread_over_the_inputs_with_first_and_last():
    from flower_seg_ros.core.scale_choice import probe_indices

    assert probe_indices(10) == [0, 4, 9]        # round(4.5) is 4: Python rounds to even
    assert probe_indices(2) == [0, 1] and probe_indices(1) == [0] and probe_indices(0) == []
