"""flower-seg calibrate: the operating point by F1 on a realistic mix, or by flowerless share."""

import cv2
from flower_seg_ros.cli import main
from flower_seg_ros.core import network
from flower_seg_ros.core.training import operating_point as op
import numpy as np
import pytest


def _tiles(folder, side=64):
    rng = np.random.default_rng(3)
    (folder / 'orchard').mkdir(parents=True)
    for i in range(3):
        tile = rng.integers(0, 255, (side, side, 3), dtype=np.uint8)
        assert cv2.imwrite(str(folder / 'orchard' / f't{i}.png'), tile)


def test_recalibration_takes_the_old_bias_out_and_meets_the_new_target(tmp_path, model_path,
                                                                       capsys):
    _tiles(tmp_path / 'negatives')
    model = network.load_flower_net(model_path)
    info = dict(model.training_info)
    info['calibration'] = {'bias': 0.5, 'target_fp': 0.004}
    calibrated = network.save_flower_net(model, tmp_path / 'calibrated.pt', training=info)
    out = tmp_path / 'out' / 'flower_net.pt'
    assert main(['calibrate', str(calibrated), '-o', str(out), '--flowerless', '0.05',
                 '--negatives', str(tmp_path / 'negatives')]) == 0
    again = network.load_flower_net(out)
    record = again.training_info['calibration']
    assert record['target_fp'] == 0.05 and record['replaces']['bias'] == 0.5
    assert record['fp_after'] == pytest.approx(0.05, abs=0.01)
    expected = (model.classifier.bias[1].float() - 0.5 + record['bias']).item()
    assert again.classifier.bias[1].float().item() == pytest.approx(expected, abs=2e-2)


def test_bad_calibration_requests_are_refused_and_write_nothing(tmp_path, model_path, capsys):
    model = network.load_flower_net(model_path)
    info = {k: v for k, v in model.training_info.items() if k != 'calibration'}
    plain = network.save_flower_net(model, tmp_path / 'plain.pt', training=info)
    out = tmp_path / 'out.pt'
    assert main(['calibrate', str(plain), '-o', str(out), '--flowerless', '0.01']) == 2
    assert 'carries no calibration' in capsys.readouterr().err
    assert main(['calibrate', str(plain), '-o', str(out), '--flowerless', '1.5']) == 2
    assert '--flowerless' in capsys.readouterr().err
    assert main(['calibrate', str(tmp_path / 'none.pt'), '-o', str(out)]) == 2
    assert 'none.pt' in capsys.readouterr().err
    assert not out.exists()


def test_operating_points_on_known_margins():
    # four flower pixels with margins 1..4, four background ones with -4..-1, tau0 0.5
    mix = [np.array([[1.0, 2.0, 3.0, 4.0, -1.0, -2.0, -3.0, -4.0]], np.float32)]
    truth = [np.array([[1, 1, 1, 1, 0, 0, 0, 0]], bool)]
    flowerless = [np.array([-3.0, -1.5, -0.5, 0.5], np.float32)]
    rows = op.operating_points(mix, truth, flowerless, [0.0, 2.5, -2.5], tau0=0.5)
    assert rows[0] == {'bias': 0.0, 'precision': 1.0, 'recall': 1.0, 'f1': 1.0,
                       'flowerless': 0.25}
    assert rows[1]['recall'] == 1.0 and rows[1]['precision'] == pytest.approx(4 / 6)
    assert rows[1]['flowerless'] == 0.75
    assert rows[2]['recall'] == 0.5 and rows[2]['precision'] == 1.0
    assert rows[2]['flowerless'] == 0.0
    assert op.choose_operating_point(rows, max_flowerless=0.3)['bias'] == 0.0
    assert op.choose_operating_point(rows, max_flowerless=0.1)['bias'] == -2.5
    with pytest.raises(ValueError, match='max_flowerless'):
        op.choose_operating_point(rows[1:2], max_flowerless=0.5)


def test_shifted_scores_equal_a_shifted_classifier():
    from flower_seg_ros.core.normalization import softmax_scores
    from flower_seg_ros.core.pipeline import ScoreMaps

    m_b = np.zeros((4, 4), np.float32)
    m_f = np.linspace(-3, 3, 16, dtype=np.float32).reshape(4, 4)
    bg, fg = softmax_scores(m_b, m_f)
    shifted = op.shifted_scores(ScoreMaps(m_b=m_b, m_f=m_f, bg=bg, fg=fg), 1.0)
    np.testing.assert_allclose(shifted.fg, 1.0 / (1.0 + np.exp(-(m_f + 1.0))), rtol=1e-5)
    np.testing.assert_allclose(shifted.fg + shifted.bg, 1.0, rtol=1e-6)


def test_validation_mix_holds_a_realistic_blossom_share():
    from flower_seg_ros.core.training import Cutout
    rng = np.random.default_rng(0)
    tiles = [np.clip(rng.normal(80, 20, (200, 200, 3)), 0, 255).astype(np.uint8)
             for _ in range(3)]
    cut = Cutout(np.full((21, 21, 3), 240, np.uint8),
                 cv2.circle(np.zeros((21, 21), np.float32), (10, 10), 9, 1.0, -1))
    images, masks = op.validation_mix(tiles, [cut], seed=1, count=6)
    assert 0 < len(images) == len(masks) <= 6
    for image, mask in zip(images, masks):
        assert image.shape == (200, 200, 3) and mask.dtype == bool
        assert op.BLOSSOM_SHARE[0] <= mask.mean() <= op.BLOSSOM_SHARE[1]
    again, _ = op.validation_mix(tiles, [cut], seed=1, count=6)
    assert all(np.array_equal(a, b) for a, b in zip(images, again))   # same seed, same mix
    with pytest.raises(ValueError, match='cut-outs'):
        op.validation_mix(tiles, [], count=2)


def test_f1_choice_writes_the_chosen_bias_and_its_table(tmp_path, model_path, capsys):
    _tiles(tmp_path / 'negatives', side=400)
    out = tmp_path / 'out.pt'
    assert main(['calibrate', str(model_path), '-o', str(out), '--negatives',
                 str(tmp_path / 'negatives'), '--biases', '-1', '0', '1', '--mix-images', '4',
                 '--max-flowerless', '0.9']) == 0
    printed = capsys.readouterr().out
    assert 'chosen: bias' in printed and 'flowerless' in printed
    assert 'diameter (scored image px)' in printed          # where the chosen point misses
    record = network.load_flower_net(out).training_info['calibration']
    assert [r['bias'] for r in record['table']] == [-1.0, 0.0, 1.0]
    assert all(r['blossoms']['blossoms'] >= 4 for r in record['table'])   # one or more a mix
    best = max((r for r in record['table'] if r['flowerless'] <= 0.9),
               key=lambda r: (r['f1'], -r['flowerless']))
    assert record['added'] == best['bias'] and record['chosen_by'].startswith('pipeline F1')
    before = network.load_flower_net(model_path).classifier.bias[1].float().item()
    after = network.load_flower_net(out).classifier.bias[1].float().item()
    assert after - before == pytest.approx(record['added'], abs=2e-2)
