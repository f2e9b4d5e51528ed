"""CompressedImage decoding of the ROS-free codec (JPEG/PNG, format strings, bad data)."""

from flower_seg_ros import image_codec
from flower_seg_ros.image_codec import (check_compressed, compressed_codec,
                                        decode_compressed_rgb, encode_compressed,
                                        ImageFormatError)
import numpy as np
import pytest


def _image(height=30, width=40):
    yy, xx = np.mgrid[0:height, 0:width]
    return np.dstack([xx * 6, yy * 8, (xx + yy) * 3]).astype(np.uint8)


@pytest.mark.parametrize('text,codec', [
    ('jpeg', 'jpeg'), ('JPG', 'jpeg'), ('png', 'png'), ('bgr8; jpeg compressed bgr8', 'jpeg'),
    ('rgb8; png compressed bgr8', 'png'),
])
def test_format_strings(text, codec):
    assert compressed_codec(text) == codec


@pytest.mark.parametrize('text', ['', 'tiff', '16UC1; compressedDepth png', 'theora'])
def test_unsupported_formats_refused(text):
    with pytest.raises(ImageFormatError) as caught:
        compressed_codec(text)
    assert caught.value.reason == 'unknown_format' and 'format' in str(caught.value)


def test_png_round_trip_is_exact_and_jpeg_close():
    image = _image()
    fmt, data = encode_compressed(image, 'png')
    np.testing.assert_array_equal(decode_compressed_rgb(fmt, data), image)
    fmt, data = encode_compressed(image, 'jpeg', quality=95)
    decoded = decode_compressed_rgb(fmt, data)
    assert decoded.shape == image.shape and decoded.dtype == np.uint8
    assert np.abs(decoded.astype(int) - image).mean() < 3


def test_grey_and_16bit_png_become_8bit_rgb():
    import cv2
    grey = _image()[:, :, 0]
    ok, data = cv2.imencode('.png', grey.astype(np.uint16) * 257)
    decoded = decode_compressed_rgb('png', data.tobytes())
    for channel in range(3):
        np.testing.assert_array_equal(decoded[:, :, channel], grey)


@pytest.mark.parametrize('codec', ['jpeg', 'png'])
def test_truncated_and_foreign_data_refused_with_reason(codec):
    fmt, data = encode_compressed(_image(), codec)
    for bad in (data[:len(data) // 2], b'', b'GIF89a' + bytes(100)):
        with pytest.raises(ImageFormatError) as caught:
            decode_compressed_rgb(fmt, bad)
        assert caught.value.reason == 'corrupt_compressed'


def test_header_size_checked_against_the_cap_before_decoding():
    fmt, data = encode_compressed(_image(30, 40), 'jpeg')
    assert image_codec.compressed_size(fmt, data) == ('jpeg', 30, 40)
    assert check_compressed(fmt, data, max_pixels=1200) == 'jpeg'
    with pytest.raises(ImageFormatError) as caught:
        check_compressed(fmt, data, max_pixels=1199)
    assert caught.value.reason == 'too_large'
