"""Unit tests of the ROS-free image message codec (no DDS involved)."""

import array

from flower_seg_ros import image_codec
from flower_seg_ros.image_codec import decode_rgb, encode_array, ImageFormatError
import numpy as np
import pytest


def _rgb(height=6, width=8, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def _decode(fields, **kwargs):
    return decode_rgb(fields['encoding'], fields['height'], fields['width'], fields['step'],
                      fields['data'], is_bigendian=fields['is_bigendian'], **kwargs)


@pytest.mark.parametrize('encoding,convert', [
    ('rgb8', lambda im: im),
    ('bgr8', lambda im: im[:, :, ::-1]),
    ('rgba8', lambda im: np.dstack([im, np.full(im.shape[:2], 7, np.uint8)])),
    ('bgra8', lambda im: np.dstack([im[:, :, ::-1], np.full(im.shape[:2], 9, np.uint8)])),
])
def test_colour_encodings_round_trip(encoding, convert):
    image = _rgb()
    decoded = _decode(encode_array(encoding, np.ascontiguousarray(convert(image))))
    assert decoded.dtype == np.uint8 and decoded.flags['C_CONTIGUOUS']
    np.testing.assert_array_equal(decoded, image)


def test_mono8_replicated_to_three_channels():
    gray = _rgb()[:, :, 0]
    decoded = _decode(encode_array('mono8', gray))
    assert decoded.shape == gray.shape + (3,)
    for channel in range(3):
        np.testing.assert_array_equal(decoded[:, :, channel], gray)


@pytest.mark.parametrize('big_endian', [False, True])
def test_mono16_scaled_to_8_bits_both_byte_orders(big_endian):
    values = np.array([[0, 257, 65535], [128, 32896, 1000]], dtype=np.uint16)
    decoded = _decode(encode_array('mono16', values, is_bigendian=big_endian))
    expected = np.array([[0, 1, 255], [0, 128, 4]], dtype=np.uint8)   # round(v / 257)
    np.testing.assert_array_equal(decoded[:, :, 1], expected)


def test_mono16_byte_order_matters():
    values = np.array([[256]], dtype=np.uint16)   # little-endian bytes 00 01
    fields = encode_array('mono16', values)
    as_big = decode_rgb('mono16', 1, 1, 2, fields['data'], is_bigendian=True)
    as_little = decode_rgb('mono16', 1, 1, 2, fields['data'], is_bigendian=False)
    assert as_little[0, 0, 0] == 1 and as_big[0, 0, 0] == 0   # 256/257 -> 1, 1/257 -> 0


def _mosaic(image, pattern):
    """Sample an RGB image with a 2×2 Bayer pattern like 'rggb' (top-left cell, row-major)."""
    channel = {'r': 0, 'g': 1, 'b': 2}
    mosaic = np.zeros(image.shape[:2], dtype=image.dtype)
    for index, colour in enumerate(pattern):
        dy, dx = divmod(index, 2)
        mosaic[dy::2, dx::2] = image[dy::2, dx::2, channel[colour]]
    return mosaic


@pytest.mark.parametrize('pattern', ['rggb', 'bggr', 'gbrg', 'grbg'])
def test_bayer8_debayers_a_flat_colour(pattern):
    colour = np.array([200, 90, 30], dtype=np.uint8)
    image = np.broadcast_to(colour, (16, 20, 3)).copy()
    decoded = _decode(encode_array('bayer_' + pattern + '8', _mosaic(image, pattern)))
    assert decoded.shape == image.shape
    # Away from the border every pixel gets its colour back (bilinear on a flat field).
    np.testing.assert_array_equal(decoded[2:-2, 2:-2], image[2:-2, 2:-2])


@pytest.mark.parametrize('pattern', ['rggb', 'gbrg'])
def test_bayer_pattern_is_not_confused(pattern):
    colour = np.array([250, 10, 10], dtype=np.uint8)   # red
    image = np.broadcast_to(colour, (8, 8, 3)).copy()
    mosaic = _mosaic(image, pattern)
    other = {'rggb': 'bggr', 'gbrg': 'grbg'}[pattern]
    wrong = _decode(encode_array('bayer_' + other + '8', mosaic))
    right = _decode(encode_array('bayer_' + pattern + '8', mosaic))
    assert right[4, 4, 0] == 250 and wrong[4, 4, 0] != 250


def test_bayer16_scaled_and_debayered():
    colour = np.array([65535, 257 * 100, 0], dtype=np.uint16)
    image = np.broadcast_to(colour, (8, 10, 3)).copy()
    decoded = _decode(encode_array('bayer_rggb16', _mosaic(image, 'rggb')))
    np.testing.assert_array_equal(decoded[3, 4], [255, 100, 0])


def test_row_padding_is_removed():
    image = _rgb(height=3, width=5)
    step = 5 * 3 + 7
    padded = np.zeros((3, step), dtype=np.uint8)
    padded[:, :15] = image.reshape(3, 15)
    padded[:, 15:] = 99
    decoded = decode_rgb('rgb8', 3, 5, step, padded.tobytes())
    np.testing.assert_array_equal(decoded, image)


def test_accepts_array_array_data_as_in_messages():
    image = _rgb()
    data = array.array('B', image.tobytes())
    np.testing.assert_array_equal(decode_rgb('rgb8', 6, 8, 24, data), image)


@pytest.mark.parametrize('args,reason,field', [
    (('yuv422', 4, 4, 8, 32), 'unknown_encoding', 'encoding'),
    (('rgb8', 0, 4, 12, 0), 'zero_size', 'height/width'),
    (('rgb8', 4, 0, 0, 0), 'zero_size', 'height/width'),
    (('rgb8', 4, 4, 11, 44), 'bad_step', 'step'),
    (('rgb8', 4, 4, 12, 47), 'bad_data_length', 'data'),
    (('mono16', 4, 4, 4, 16), 'bad_step', 'step'),
])
def test_bad_layouts_raise_with_reason(args, reason, field):
    with pytest.raises(ImageFormatError, match='^' + field) as info:
        image_codec.check_layout(*args)
    assert info.value.reason == reason
    assert isinstance(info.value, ValueError)


def test_pixel_cap():
    image_codec.check_layout('rgb8', 10, 10, 30, 300, max_pixels=100)
    with pytest.raises(ImageFormatError, match='exceeds the cap') as info:
        image_codec.check_layout('rgb8', 10, 11, 33, 330, max_pixels=100)
    assert info.value.reason == 'too_large'


def test_tiny_bayer_refused():
    with pytest.raises(ImageFormatError):
        decode_rgb('bayer_rggb8', 1, 4, 4, bytes(4))


def test_mono8_mask_encoding_is_0_255():
    mask = np.array([[True, False], [False, True]])
    fields = image_codec.encode_mono8(mask)
    assert fields['encoding'] == 'mono8' and fields['step'] == 2
    assert fields['data'] == bytes([255, 0, 0, 255])


def test_32fc1_encoding_little_endian():
    values = np.array([[0.0, 0.25], [0.5, 0.125]], dtype=np.float32)
    fields = image_codec.encode_32fc1(values)
    assert fields['encoding'] == '32FC1' and fields['step'] == 8 and not fields['is_bigendian']
    np.testing.assert_array_equal(np.frombuffer(fields['data'], '<f4').reshape(2, 2), values)


def test_rgb8_encoding_and_bad_input():
    image = _rgb()
    fields = image_codec.encode_rgb8(image)
    np.testing.assert_array_equal(_decode(fields), image)
    with pytest.raises(ValueError, match='^image'):
        image_codec.encode_rgb8(image[:, :, 0])


def test_overlay_tints_only_the_mask():
    image = np.full((10, 10, 3), 100, dtype=np.uint8)
    mask = np.zeros((10, 10), dtype=bool)
    mask[3:7, 3:7] = True
    overlay = image_codec.overlay_rgb(image, mask, color=(255, 0, 255), alpha=0.5)
    np.testing.assert_array_equal(overlay[~mask], image[~mask])
    assert (overlay[5, 5] == [178, 50, 178]).all()   # interior: blend
    assert (overlay[3, 3] == [255, 0, 255]).all()    # outline
    np.testing.assert_array_equal(image, 100)         # input untouched


# ----------------------------------------------------------------- depth images

def test_decode_depth_32fc1_metres_both_byte_orders_and_padding():
    values = np.array([[1.25, np.nan, 0.0], [np.inf, 2.5, 0.75]], dtype=np.float32)
    fields = image_codec.encode_32fc1(values)
    decoded = image_codec.decode_depth('32FC1', 2, 3, fields['step'], fields['data'])
    assert decoded.dtype == np.float32 and decoded.flags['C_CONTIGUOUS']
    np.testing.assert_array_equal(decoded, values)   # NaN, 0 and inf as they are
    big = values.astype('>f4')
    padded = np.concatenate([big.view(np.uint8), np.zeros((2, 4), np.uint8)], axis=1)
    decoded = image_codec.decode_depth('32FC1', 2, 3, 16, padded.tobytes(), is_bigendian=True)
    np.testing.assert_array_equal(decoded, values)


@pytest.mark.parametrize('big_endian', [False, True])
def test_decode_depth_16uc1_millimetres_zero_is_no_depth(big_endian):
    millimetres = np.array([[1200, 0, 65535], [1, 500, 1500]], dtype=np.uint16)
    data = millimetres.astype('>u2' if big_endian else '<u2').tobytes()
    decoded = image_codec.decode_depth('16UC1', 2, 3, 6, array.array('B', data),
                                       is_bigendian=big_endian)
    assert decoded.dtype == np.float32 and decoded.shape == (2, 3)
    assert np.isnan(decoded[0, 1])
    np.testing.assert_allclose(decoded[[0, 0, 1, 1, 1], [0, 2, 0, 1, 2]],
                               [1.2, 65.535, 0.001, 0.5, 1.5], rtol=1e-6)


@pytest.mark.parametrize('encoding, step, length, reason, field', [
    ('mono16', 6, 12, 'unknown_encoding', 'encoding'),
    ('rgb8', 9, 18, 'unknown_encoding', 'encoding'),
    ('16UC1', 4, 8, 'bad_step', 'step'),
    ('32FC1', 12, 20, 'bad_data_length', 'data'),
])
def test_decode_depth_bad_fields_raise_with_reason(encoding, step, length, reason, field):
    with pytest.raises(ImageFormatError, match='^' + field) as info:
        image_codec.decode_depth(encoding, 2, 3, step, bytes(length))
    assert info.value.reason == reason
    if reason == 'unknown_encoding':
        assert '16UC1' in str(info.value) and '32FC1' in str(info.value)
    # The colour decoders do not take depth encodings.
    with pytest.raises(ImageFormatError, match='^encoding'):
        decode_rgb('16UC1', 2, 3, 6, bytes(12))
