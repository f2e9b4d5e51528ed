"""`flower-seg evaluate --real-looks`: the camera looks and their recall table."""

import json
from types import SimpleNamespace

import cv2
from flower_seg_ros.tools.lib import evaluate_looks
from flower_seg_ros.tools.lib.evaluate_looks import LOOKS
import numpy as np
import pytest


def _photo():
    image = np.full((60, 80, 3), (60, 110, 50), np.uint8)       # leaves
    cv2.circle(image, (20, 20), 8, (235, 235, 235), -1)          # a white blossom
    cv2.circle(image, (60, 40), 8, (235, 235, 235), -1)
    return image


def test_looks_keep_every_pixel_in_place_except_half_size():
    photo = _photo()
    for name, (what, look) in LOOKS.items():
        out = look(photo.copy())
        assert out.dtype == np.uint8 and out.shape[2] == 3, name
        assert np.array_equal(out, look(photo.copy())), name                # fixed, no randomness
        if name == 'half size':
            assert out.shape[:2] == (30, 40)
        else:
            assert out.shape == photo.shape, name
        assert what
    assert np.array_equal(LOOKS['as photographed'][1](photo), photo)
    warm = LOOKS['warm light'][1](photo)
    assert tuple(warm[20, 20]) == (255, 235, 193)                            # 235 x 1.12 clips
    cool = LOOKS['cool light'][1](photo)
    assert cool[20, 20, 2] > cool[20, 20, 1] > cool[20, 20, 0]
    assert LOOKS['over-exposed'][1](photo)[20, 20].tolist() == [255, 255, 255]
    sharp = LOOKS['phone sharpening'][1](photo)
    # An unsharp mask leaves flat areas alone and puts a dark halo outside the blossom's edge.
    assert np.array_equal(sharp[20, 20], photo[20, 20])
    assert sharp[20, 30].mean() < photo[20, 30].mean()


class _WhiteFinder:
    """A stand-in segmenter that marks pixels bright in every channel, as a colour-bound net."""

    config = SimpleNamespace(scale=1.0)

    def score(self, image):
        return image

    def refine(self, image, scores, refinement=None):
        return SimpleNamespace(mask=(image >= 210).all(axis=2))


def _folder(tmp_path, with_traces=True):
    folder = tmp_path / 'photos'
    folder.mkdir()
    cv2.imwrite(str(folder / 'p.png'), cv2.cvtColor(_photo(), cv2.COLOR_RGB2BGR))
    regions = [{'shape_attributes': {'name': 'circle', 'cx': cx, 'cy': cy, 'r': 7},
                'region_attributes': {'class': 'Blossom'}} for cx, cy in ((20, 20), (60, 40))]
    (folder / 'via_val.json').write_text(json.dumps({'_via_img_metadata': {
        'p': {'filename': 'p.png', 'regions': regions}}}))
    traces = tmp_path / 'traces'
    traces.mkdir()
    trace = np.zeros((60, 80), np.uint8)
    trace[45:60, 0:20] = 1                                            # leaves, traced
    cv2.circle(trace, (20, 20), 6, 2, -1)                             # inside one blossom
    cv2.imwrite(str(traces / 'p.traces.png'), trace)
    return folder, traces


def test_a_colour_bound_detector_loses_its_blossoms_in_warm_light(tmp_path):
    folder, traces = _folder(tmp_path)
    result = evaluate_looks.evaluate_looks(folder, _WhiteFinder(), 'rgr', traces_dir=traces,
                                           progress=False)
    looks = result['looks']
    assert list(looks) == list(LOOKS) and result['images'] == ['p.png']
    assert result['traced_images'] == ['p.png'] and result['refinement'] == 'rgr'
    as_is, warm = looks['as photographed'], looks['warm light']
    assert as_is['labelled'] == 2 and as_is['detected'] == 2
    assert as_is['pixel_recall'] == pytest.approx(1.0)
    assert as_is['traced']['precision'] == pytest.approx(1.0)
    # Blue at 235 x 0.82 = 193 < 210: every blossom pixel is lost, nothing else is marked.
    assert warm['detected'] == 0 and warm['pixel_recall'] == 0.0
    assert warm['mean_marked_fraction'] == 0.0 and warm['traced']['recall'] == 0.0
    # Halved, the labels follow the image: the blossoms are still found.
    assert looks['half size']['detected'] == 2
    assert looks['half size']['pixel_recall'] > 0.9


def test_looks_by_name_and_bad_requests(tmp_path):
    folder, _ = _folder(tmp_path)
    result = evaluate_looks.evaluate_looks(folder, _WhiteFinder(), 'none',
                                           looks=['warm light'], progress=False)
    assert list(result['looks']) == ['warm light']
    assert result['looks']['warm light']['traced'] is None              # no traces given
    with pytest.raises(ValueError, match='unknown'):
        evaluate_looks.evaluate_looks(folder, _WhiteFinder(), 'none', looks=['moonlight'])
    with pytest.raises(ValueError, match='via_'):
        evaluate_looks.evaluate_looks(tmp_path / 'traces', _WhiteFinder(), 'none')
