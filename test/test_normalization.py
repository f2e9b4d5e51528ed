"""Tests for the two-class softmax of Eq. 2."""

from flower_seg_ros.core.normalization import softmax_scores
import numpy as np
import pytest


def reference_softmax(m_b, m_f):
    m_b = m_b.astype(np.float64)
    m_f = m_f.astype(np.float64)
    top = np.maximum(m_b, m_f)
    eb, ef = np.exp(m_b - top), np.exp(m_f - top)
    return eb / (eb + ef), ef / (eb + ef)


def test_matches_definition_on_moderate_scores():
    rng = np.random.default_rng(0)
    m_b = rng.normal(scale=5.0, size=(40, 60)).astype(np.float32)
    m_f = rng.normal(scale=5.0, size=(40, 60)).astype(np.float32)
    bg, fg = softmax_scores(m_b, m_f)
    ref_bg, ref_fg = reference_softmax(m_b, m_f)
    assert bg.dtype == np.float32 and fg.dtype == np.float32
    assert bg.shape == fg.shape == (40, 60)
    np.testing.assert_allclose(fg, ref_fg, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(bg, ref_bg, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(bg + fg, 1.0, atol=1e-6)


def test_hand_computed_values():
    m_b = np.array([[0.0, 1.0, 0.0]], np.float32)
    m_f = np.array([[0.0, 0.0, np.log(3.0)]], np.float32)
    bg, fg = softmax_scores(m_b, m_f)
    np.testing.assert_allclose(fg, [[0.5, 1.0 / (1.0 + np.e), 0.75]], rtol=1e-6)
    np.testing.assert_allclose(bg, [[0.5, np.e / (1.0 + np.e), 0.25]], rtol=1e-6)


def test_stable_for_huge_logits():
    m_b = np.array([[1e4, -1e4, 1e4, -1e4, 5e3]], np.float32)
    m_f = np.array([[-1e4, 1e4, 1e4, -1e4, 5e3 + 2.0]], np.float32)
    with np.errstate(all='raise'):
        bg, fg = softmax_scores(m_b, m_f)
    assert np.isfinite(bg).all() and np.isfinite(fg).all()
    np.testing.assert_array_equal(fg[0, :2], [0.0, 1.0])
    np.testing.assert_array_equal(bg[0, :2], [1.0, 0.0])
    np.testing.assert_allclose(fg[0, 2:4], 0.5)
    np.testing.assert_allclose(fg[0, 4], 1.0 / (1.0 + np.exp(-2.0)), rtol=1e-5)
    np.testing.assert_allclose(bg + fg, 1.0, atol=1e-6)


def test_small_probabilities_are_not_rounded_to_zero():
    m_b = np.zeros((1, 2), np.float32)
    m_f = np.array([[-50.0, 50.0]], np.float32)
    bg, fg = softmax_scores(m_b, m_f)
    np.testing.assert_allclose(fg[0, 0], np.exp(-50.0), rtol=1e-5)
    np.testing.assert_allclose(bg[0, 1], np.exp(-50.0), rtol=1e-5)


def test_float64_extremes_do_not_overflow():
    m_b = np.array([[-1e308, 1e308, 1e300]], np.float64)
    m_f = np.array([[1e308, -1e308, 1e300]], np.float64)
    bg, fg = softmax_scores(m_b, m_f)
    assert fg.dtype == np.float32
    np.testing.assert_array_equal(fg, [[1.0, 0.0, 0.5]])
    np.testing.assert_array_equal(bg, [[0.0, 1.0, 0.5]])


def test_monotonic_in_foreground_score():
    m_f = np.linspace(-30, 30, 601, dtype=np.float32)[None, :]
    _, fg = softmax_scores(np.zeros_like(m_f), m_f)
    assert (np.diff(fg[0]) >= 0).all()
    assert fg[0, 0] < 1e-12 and fg[0, -1] == pytest.approx(1.0)


@pytest.mark.parametrize('bad', [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize('which', ['m_b', 'm_f'])
def test_nan_and_inf_raise(bad, which):
    maps = {'m_b': np.zeros((4, 5), np.float32), 'm_f': np.zeros((4, 5), np.float32)}
    maps[which][2, 3] = bad
    with pytest.raises(ValueError, match=f'^{which}'):
        softmax_scores(maps['m_b'], maps['m_f'])


def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match='^m_f'):
        softmax_scores(np.zeros((4, 5), np.float32), np.zeros((5, 4), np.float32))


@pytest.mark.parametrize('bad', [np.zeros((4, 5), np.int32), np.zeros((2, 4, 5), np.float32),
                                 np.zeros((0, 5), np.float32), [[0.0, 1.0]]])
def test_bad_arrays_raise(bad):
    with pytest.raises(ValueError, match='^m_b'):
        softmax_scores(bad, np.zeros((4, 5), np.float32))


def test_large_and_strided_maps_match_the_definition():
    # Maps past the one-thread size are split by rows across the CPUs; views work as well.
    rng = np.random.default_rng(4)
    fused = rng.normal(scale=8.0, size=(2, 1100, 700)).astype(np.float32)
    m_b, m_f = fused[0], fused[1, :, ::-1]
    bg, fg = softmax_scores(m_b, m_f)
    ref_bg, ref_fg = reference_softmax(m_b, m_f)
    np.testing.assert_allclose(fg, ref_fg, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(bg, ref_bg, rtol=1e-5, atol=1e-7)
    half = softmax_scores(m_b.astype(np.float16), m_f.astype(np.float16))
    assert half[1].dtype == np.float32
    np.testing.assert_allclose(half[1], reference_softmax(m_b.astype(np.float16),
                                                          m_f.astype(np.float16))[1],
                               rtol=1e-5, atol=1e-7)
