"""Property tests for portrait splitting and fusion (Algorithm 1 line 1, Eq. 1)."""

from flower_seg_ros.core.portraits import (
    fuse_portraits, iter_batches, keep_coverage, make_layout, portrait_stride, resize_image,
    resize_scores, scaled_shape, score_portraits, split_portraits)
import numpy as np
import pytest

SHAPES = [(1, 1), (15, 400), (16, 16), (320, 320), (321, 321), (322, 643), (17, 1000),
          (642, 321), (1520, 2704)]
OVERLAPS = [0.0, 0.05, 0.10, 0.25, 0.49]


def identity_scorer(portraits):
    """Score portraits with their own colour channels (an identity 'network')."""
    return np.ascontiguousarray(portraits.transpose(0, 3, 1, 2)).astype(np.float32)


def random_image(shape, seed=0, channels=3):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, size=shape + (channels,), dtype=np.uint8)


@pytest.mark.parametrize('shape', SHAPES)
@pytest.mark.parametrize('overlap', OVERLAPS)
@pytest.mark.parametrize('size', [16, 37, 321])
def test_identity_network_reproduces_image(shape, overlap, size):
    image = random_image(shape, seed=shape[0] * 7 + shape[1])
    portraits, layout = split_portraits(image, size=size, overlap=overlap)
    assert portraits.shape == (layout.count, size, size, 3)
    assert portraits.dtype == np.uint8
    fused = fuse_portraits(identity_scorer(portraits), layout)
    assert fused.shape == (3,) + shape
    assert fused.dtype == np.float32
    np.testing.assert_array_equal(fused, image.transpose(2, 0, 1).astype(np.float32))


@pytest.mark.parametrize('shape', SHAPES + [(2, 3), (33, 34), (100, 17)])
@pytest.mark.parametrize('size', [16, 37, 155, 321])
@pytest.mark.parametrize('overlap', OVERLAPS)
def test_each_pixel_covered_by_exactly_one_keep_box(shape, size, overlap):
    layout = make_layout(shape, size, overlap)
    cover = keep_coverage(layout)
    assert cover.shape == shape
    assert (cover == 1).all()
    # Keep boxes lie inside their own portrait and inside the image.
    oy, ox = layout.origins[:, 0], layout.origins[:, 1]
    y0, y1, x0, x1 = layout.keep.T
    assert (y0 >= oy).all() and (y1 <= oy + size).all()
    assert (x0 >= ox).all() and (x1 <= ox + size).all()
    assert (y0 < y1).all() and (x0 < x1).all()
    assert (y0 >= 0).all() and (x0 >= 0).all()
    assert (y1 <= shape[0]).all() and (x1 <= shape[1]).all()


@pytest.mark.parametrize('size,overlap', [(321, 0.10), (155, 0.10), (40, 0.25), (16, 0.0)])
def test_neighbours_share_the_overlap_fraction(size, overlap):
    layout = make_layout((3000, 3000), size, overlap)
    stride = size - int(round(overlap * size))
    assert layout.stride == stride == portrait_stride(size, overlap)
    rows, cols = layout.grid_shape
    oy = layout.origins[::cols, 0]
    np.testing.assert_array_equal(np.diff(oy), stride)
    assert oy[0] == 0
    # The last row of portraits reaches the image edge, and not by a whole stride more.
    assert oy[-1] + size >= 3000 > oy[-1] + size - stride


def test_keep_box_is_the_nearest_portrait_centre():
    size, overlap = 321, 0.10
    layout = make_layout((2000, 2000), size, overlap)
    rows, cols = layout.grid_shape
    centres = layout.origins[::cols, 0] + (size - 1) / 2.0
    keep_rows = layout.keep[::cols, :2]
    for pixel in range(2000):
        owner = int(np.searchsorted(keep_rows[:, 1], pixel, side='right'))
        dist = np.abs(centres - pixel)
        # The owner is one of the nearest centres (ties are split consistently).
        assert dist[owner] == dist.min()


def test_portrait_count_paper_layout():
    # 5184×3456 with r = 321, s = 10 %: stride 289 -> 18 columns, 12 rows.
    layout = make_layout((3456, 5184), 321, 0.10)
    assert layout.grid_shape == (12, 18)
    assert layout.count == 216
    # Image smaller than a portrait: one portrait, keep box = the whole image.
    small = make_layout((10, 20), 321, 0.10)
    assert small.count == 1
    np.testing.assert_array_equal(small.keep, [[0, 10, 0, 20]])


def test_padding_is_reflection():
    image = random_image((50, 70), seed=3)
    portraits, layout = split_portraits(image, size=64, overlap=0.25)
    padded = np.pad(image, ((0, 200), (0, 200), (0, 0)), mode='reflect')
    for i, (oy, ox) in enumerate(layout.origins.tolist()):
        np.testing.assert_array_equal(portraits[i], padded[oy:oy + 64, ox:ox + 64])


def test_tiny_image_reflection_repeats_content():
    image = random_image((1, 1), seed=5)
    portraits, layout = split_portraits(image, size=16, overlap=0.0)
    assert portraits.shape == (1, 16, 16, 3)
    assert (portraits == image[0, 0]).all()
    image = random_image((2, 3), seed=6)
    portraits, _ = split_portraits(image, size=16, overlap=0.0)
    padded = np.pad(image, ((0, 14), (0, 13), (0, 0)), mode='reflect')
    np.testing.assert_array_equal(portraits[0], padded[:16, :16])


def test_grayscale_and_float_inputs():
    rng = np.random.default_rng(1)
    image = rng.normal(size=(90, 130)).astype(np.float32)
    portraits, layout = split_portraits(image, size=32, overlap=0.1)
    assert portraits.shape == (layout.count, 32, 32)
    assert portraits.dtype == np.float32
    fused = fuse_portraits(portraits[:, None], layout)
    np.testing.assert_array_equal(fused[0], image)


def test_multichannel_scores_are_fused_channelwise():
    image = random_image((100, 150), seed=9)
    portraits, layout = split_portraits(image, size=40, overlap=0.2)
    scores = identity_scorer(portraits)[:, :2] * np.array([1.0, -2.0], np.float32)[:, None, None]
    fused = fuse_portraits(scores, layout)
    np.testing.assert_array_equal(fused[0], image[:, :, 0].astype(np.float32))
    np.testing.assert_array_equal(fused[1], -2.0 * image[:, :, 1].astype(np.float32))


def test_score_portraits_batches_in_order():
    image = random_image((200, 330), seed=11)
    portraits, layout = split_portraits(image, size=64, overlap=0.1)
    calls = []

    def scorer(batch):
        calls.append(batch.shape[0])
        return identity_scorer(batch)

    scores = score_portraits(portraits, scorer, batch_size=4)
    assert sum(calls) == layout.count
    assert max(calls) <= 4
    np.testing.assert_array_equal(scores, identity_scorer(portraits))
    fused = fuse_portraits(scores, layout)
    np.testing.assert_array_equal(fused, image.transpose(2, 0, 1))
    batches = list(iter_batches(portraits, 5))
    assert [b[0] for b in batches] == list(range(0, layout.count, 5))
    assert all(b[2].base is not None for b in batches)  # views, not copies


def test_score_portraits_rejects_bad_scorer_output():
    portraits, _ = split_portraits(random_image((64, 64)), size=32, overlap=0.0)
    with pytest.raises(ValueError, match='^scorer'):
        score_portraits(portraits, lambda b: np.zeros((b.shape[0], 2, 31, 32)), 2)
    with pytest.raises(ValueError, match='^scorer'):
        score_portraits(portraits, lambda b: np.zeros((1, 2, 32, 32)), 2)
    with pytest.raises(ValueError, match='^scorer'):
        score_portraits(portraits, 'not callable', 2)
    with pytest.raises(ValueError, match='^batch_size'):
        score_portraits(portraits, identity_scorer, 0)


@pytest.mark.parametrize('scale', [0.25, 0.5, 0.57, 1.0, 2.0])
def test_scale_round_trip(scale):
    image = random_image((152, 270), seed=2)
    small = resize_image(image, scale)
    assert small.shape[:2] == scaled_shape(image.shape, scale)
    assert small.dtype == np.uint8 and small.shape[2] == 3
    portraits, layout = split_portraits(small, size=32, overlap=0.1)
    fused = fuse_portraits(identity_scorer(portraits), layout)
    np.testing.assert_array_equal(fused, small.transpose(2, 0, 1))
    back = resize_scores(fused, image.shape[:2])
    assert back.shape == (3,) + image.shape[:2]
    assert back.dtype == np.float32
    if scale == 1.0:
        assert small is image
        np.testing.assert_array_equal(back, image.transpose(2, 0, 1))


def test_resize_scores_of_constant_maps_stays_constant():
    maps = np.stack([np.full((10, 20), 3.5, np.float32), np.full((10, 20), -1.0, np.float32)])
    out = resize_scores(maps, (37, 81))
    assert out.shape == (2, 37, 81)
    np.testing.assert_allclose(out[0], 3.5)
    np.testing.assert_allclose(out[1], -1.0)


def test_tiny_image_scale_keeps_one_pixel():
    image = random_image((3, 3))
    assert resize_image(image, 0.1).shape == (1, 1, 3)


@pytest.mark.parametrize('size', [15, 0, -5, 16.0, True, '321'])
def test_bad_size_raises(size):
    with pytest.raises(ValueError, match='^size'):
        split_portraits(random_image((20, 20)), size=size)


@pytest.mark.parametrize('overlap', [0.5, -0.01, 0.75, float('nan'), None])
def test_bad_overlap_raises(overlap):
    with pytest.raises(ValueError, match='^overlap'):
        split_portraits(random_image((20, 20)), size=16, overlap=overlap)


@pytest.mark.parametrize('image', [np.zeros((0, 5, 3), np.uint8), np.zeros(5, np.uint8),
                                   np.zeros((2, 2, 2, 2), np.uint8), [[1, 2], [3, 4]]])
def test_bad_image_raises(image):
    with pytest.raises(ValueError, match='^image'):
        split_portraits(image, size=16)


def test_bad_fusion_inputs_raise():
    portraits, layout = split_portraits(random_image((50, 50)), size=32, overlap=0.1)
    scores = identity_scorer(portraits)
    with pytest.raises(ValueError, match='^scores'):
        fuse_portraits(scores[:-1], layout)
    with pytest.raises(ValueError, match='^scores'):
        fuse_portraits(scores[:, :, :-1], layout)
    with pytest.raises(ValueError, match='^scores'):
        fuse_portraits(portraits, layout)  # n×r×r×C instead of n×C×r×r
    with pytest.raises(ValueError, match='^scores'):
        fuse_portraits(scores.tolist(), layout)
    with pytest.raises(ValueError, match='^layout'):
        fuse_portraits(scores, (50, 50))


@pytest.mark.parametrize('scale', [0.0, -1.0, 5.0, float('inf')])
def test_bad_scale_raises(scale):
    with pytest.raises(ValueError, match='^scale'):
        resize_image(random_image((20, 20)), scale)


def test_bad_resize_scores_inputs_raise():
    with pytest.raises(ValueError, match='^maps'):
        resize_scores(np.zeros((5, 5), np.float32), (10, 10))
    with pytest.raises(ValueError, match='^shape'):
        resize_scores(np.zeros((2, 5, 5), np.float32), (0, 10))


def test_output_arrays_can_be_reused():
    image = random_image((100, 150), seed=12)
    portraits, layout = split_portraits(image, size=40, overlap=0.2)
    buf = np.full_like(portraits, 7)
    again, _ = split_portraits(image, size=40, overlap=0.2, out=buf)
    assert again is buf
    np.testing.assert_array_equal(buf, portraits)
    scores = identity_scorer(portraits)
    fused_buf = np.full((3, 100, 150), -1.0, np.float32)
    fused = fuse_portraits(scores, layout, out=fused_buf)
    assert fused is fused_buf
    np.testing.assert_array_equal(fused, image.transpose(2, 0, 1))
    raw_buf = np.zeros(scores.shape, np.float32)
    assert score_portraits(portraits, identity_scorer, 4, out=raw_buf) is raw_buf
    np.testing.assert_array_equal(raw_buf, scores)


def test_bad_output_arrays_raise():
    image = random_image((100, 150), seed=12)
    portraits, layout = split_portraits(image, size=40, overlap=0.2)
    with pytest.raises(ValueError, match='^out'):
        split_portraits(image, size=40, overlap=0.2, out=portraits[:-1])
    with pytest.raises(ValueError, match='^out'):
        split_portraits(image, size=40, overlap=0.2, out=portraits.astype(np.float32))
    with pytest.raises(ValueError, match='^out'):
        fuse_portraits(identity_scorer(portraits), layout, out=np.zeros((3, 150, 100)))
    strided = np.zeros((3, 100, 300), np.float32)[:, :, ::2]
    with pytest.raises(ValueError, match='^out'):
        fuse_portraits(identity_scorer(portraits), layout, out=strided)
    with pytest.raises(ValueError, match='^scorer'):
        score_portraits(portraits, identity_scorer, 4,
                        out=np.zeros((layout.count, 2, 40, 40), np.float32))
