"""The shipped defaults have one home, ``PipelineConfig()``: the node, its yaml and segment agree.

``config/segmenter.yaml`` declares every node parameter with the node's own default (ROS reads
the yaml, so it repeats the values), the node's defaults are read from ``PipelineConfig()``,
and ``flower-seg segment`` without options builds that same config.
"""

import argparse
import dataclasses
from pathlib import Path

from flower_seg_ros.core.pipeline import PipelineConfig
from flower_seg_ros.segmenter_node import parameter_defaults, PARAMETERS, SegmenterNode
from flower_seg_ros.tools import segment
import pytest
import yaml

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'segmenter.yaml'


def _yaml_values():
    return yaml.safe_load(CONFIG.read_text())['/**']['ros__parameters']


def _resolved(config):
    """Return ``config`` with RGR's ``tau_f`` spelled out (the node sets factor * tau0)."""
    return dataclasses.replace(
        config, rgr=dataclasses.replace(config.rgr, tau_f=config.rgr.tau_f_value))


def test_params_file_matches_the_declared_defaults():
    values = _yaml_values()
    assert set(values) == set(PARAMETERS)
    for name, (default, _) in PARAMETERS.items():
        assert values[name] == pytest.approx(default), name
        # ROS refuses a yaml value of another type than the declared default's (3 for 3.0).
        assert type(values[name]) is type(default), name


def test_node_yaml_segment_and_the_core_agree_on_the_defaults():
    shipped = PipelineConfig()
    defaults = {name: default for name, (default, _) in PARAMETERS.items()}
    assert defaults == parameter_defaults(shipped)
    assert _resolved(SegmenterNode._make_config(defaults)) == _resolved(shipped)
    assert _resolved(SegmenterNode._make_config(_yaml_values())) == _resolved(shipped)
    parser = argparse.ArgumentParser()
    segment.add_arguments(parser)
    assert segment.build_config(parser.parse_args(['frame.jpg', '-o', 'out'])) == shipped


def test_node_defaults_are_read_from_the_config():
    paper = parameter_defaults(PipelineConfig.paper())
    assert paper['refinement'] == 'rgr'
    assert paper['rgr_work_scale'] == paper['crf_work_scale'] == 1.0
    assert paper['tau_f_factor'] == 1.25
    changed = PipelineConfig(scale=0.25, min_flower_area=12)
    assert parameter_defaults(changed)['scale'] == 0.25
    assert parameter_defaults(changed)['min_flower_area'] == 12


def test_every_parameter_has_a_description():
    for name, (_, descriptor) in PARAMETERS.items():
        assert len(descriptor['description']) > 20, name
