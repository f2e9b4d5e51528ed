"""config/segmenter.yaml declares every node parameter with the node's own default."""

from pathlib import Path

from flower_seg_ros.segmenter_node import PARAMETERS
import pytest
import yaml

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'segmenter.yaml'


def test_params_file_matches_the_declared_defaults():
    values = yaml.safe_load(CONFIG.read_text())['/**']['ros__parameters']
    assert set(values) == set(PARAMETERS)
    for name, (default, _) in PARAMETERS.items():
        assert values[name] == pytest.approx(default), name


def test_every_parameter_has_a_description():
    for name, (_, descriptor) in PARAMETERS.items():
        assert len(descriptor['description']) > 20, name
