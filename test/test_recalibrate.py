"""scripts/recalibrate.py: the recipe's calibration replaced by one for another target."""

from pathlib import Path
import subprocess
import sys

import cv2
from flower_seg_ros.core import network
import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / 'scripts' / 'recalibrate.py'


def _tiles(folder):
    rng = np.random.default_rng(3)
    (folder / 'orchard').mkdir(parents=True)
    for i in range(3):
        tile = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
        assert cv2.imwrite(str(folder / 'orchard' / f't{i}.png'), tile)


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def test_recalibration_takes_the_old_bias_out_and_meets_the_new_target(tmp_path, model_path):
    _tiles(tmp_path / 'negatives')
    model = network.load_flower_net(model_path)
    info = dict(model.training_info)
    info['calibration'] = {'bias': 0.5, 'target_fp': 0.004}
    calibrated = network.save_flower_net(model, tmp_path / 'calibrated.pt', training=info)
    out = tmp_path / 'out' / 'flower_net.pt'
    result = _run(calibrated, out, '--calibrate-fp', '0.05', '--negatives',
                  tmp_path / 'negatives')
    assert result.returncode == 0, result.stderr
    again = network.load_flower_net(out)
    record = again.training_info['calibration']
    assert record['target_fp'] == 0.05 and record['replaces']['bias'] == 0.5
    assert record['fp_after'] == pytest.approx(0.05, abs=0.01)
    expected = (model.classifier.bias[1].float() - 0.5 + record['bias']).item()
    assert again.classifier.bias[1].float().item() == pytest.approx(expected, abs=2e-2)


def test_weights_without_a_calibration_are_refused(tmp_path, model_path):
    model = network.load_flower_net(model_path)
    info = {k: v for k, v in model.training_info.items() if k != 'calibration'}
    plain = network.save_flower_net(model, tmp_path / 'plain.pt', training=info)
    result = _run(plain, tmp_path / 'out.pt', '--calibrate-fp', '0.01')
    assert result.returncode == 2 and 'carries no calibration' in result.stderr
    assert not (tmp_path / 'out.pt').exists()
