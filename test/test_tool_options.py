"""The option groups the ``flower-seg`` tools share (tools/options.py) and their defaults."""

import argparse
import dataclasses
import re
import subprocess
import sys

from flower_seg_ros import cli
from flower_seg_ros.core import defaults
from flower_seg_ros.core.pipeline import PipelineConfig
from flower_seg_ros.core.refinement import DenseCRFParams, METHODS
from flower_seg_ros.tools import options
import pytest


def _parser(module_name):
    import importlib

    parser = argparse.ArgumentParser()
    importlib.import_module('flower_seg_ros.tools.' + module_name).add_arguments(parser)
    return parser


def _actions(parser):
    return {option: action for action in parser._actions for option in action.option_strings}


def test_method_names_and_shipped_numbers_have_one_home():
    assert METHODS is defaults.METHODS
    shipped = PipelineConfig()
    assert shipped.refinement == defaults.DEFAULT_REFINEMENT in METHODS
    assert shipped.scale == defaults.DEFAULT_SCALE
    assert (shipped.rgr.work_scale, shipped.densecrf.work_scale) == \
        defaults.refinement_work_scales(defaults.DEFAULT_SCALE)


def test_crf_helps_name_the_densecrf_defaults():
    crf = DenseCRFParams()
    for suffix, (field, kind, text) in options.CRF_OPTIONS.items():
        default = re.search(r'\(default ([0-9.]+)\)', text).group(1)
        assert kind(default) == getattr(crf, field), suffix


@pytest.mark.parametrize('module_name', ['segment', 'evaluate', 'bench', 'bench_stream',
                                         'bench_bags', 'bench_annotate', 'annotate'])
def test_tools_declare_model_and_scale_through_the_shared_options(module_name):
    found = _actions(_parser(module_name))
    assert found['--model'].default is None and found['--model'].metavar == 'PATH'
    assert 'shipped in the package' in found['--model'].help
    # segment also takes 'auto' (its default for image files)
    assert found['--scale'].type is (options.scale_or_auto if module_name == 'segment'
                                     else float)


def test_refinement_options_take_the_shipped_defaults():
    for module_name in ('segment', 'bench_stream', 'bench_bags'):
        refinement = _actions(_parser(module_name))['--refinement']
        assert refinement.default == PipelineConfig().refinement, module_name
        assert tuple(refinement.choices) == METHODS, module_name
    stream = _parser('bench_stream').parse_args([])
    shipped = PipelineConfig()
    assert (stream.scale, stream.rgr_work_scale, stream.crf_work_scale) == (
        shipped.scale, shipped.rgr.work_scale, shipped.densecrf.work_scale)
    # segment's work scales follow --scale (None: refinement_work_scales of it)
    segment_args = _parser('segment').parse_args(['x.png', '-o', 'out'])
    assert segment_args.rgr_work_scale is None and segment_args.crf_work_scale is None
    # evaluate keeps the paper's comparisons: the CRF at the class's full resolution
    evaluate_args = _parser('evaluate').parse_args([])
    assert options.crf_params(evaluate_args, PipelineConfig.paper().densecrf) == DenseCRFParams()
    assert evaluate_args.refinements == ['rgr'] and not hasattr(evaluate_args, 'refinement')


def test_crf_params_name_the_option():
    args = _parser('segment').parse_args(['x.png', '-o', 'out', '--crf-work-scale', '2',
                                          '--crf-iterations', '7'])
    with pytest.raises(ValueError, match='^--crf-work-scale: '):
        options.crf_params(args)
    args.crf_work_scale = None
    assert options.crf_params(args).iterations == 7
    with pytest.raises(ValueError, match='work_scales'):
        options.add_refinement_options(argparse.ArgumentParser(), work_scales='half')


def test_segment_counts_unsplit_and_map_splits_by_default_both_take_the_split_depth():
    from flower_seg_ros.tools.segment import build_config
    for module_name, argv, default in (
            ('segment', ['x.png', '-o', 'out'], (False, defaults.DEFAULT_SPLIT_DEPTH)),
            ('map', ['row.bag', '--trees', 't.csv', '-o', 'out'],
             (defaults.BLOOM_MAP_SPLIT_TOUCHING, defaults.BLOOM_MAP_SPLIT_DEPTH))):
        parser = _parser(module_name)
        config = build_config(parser.parse_args(argv))
        assert (config.split_touching, config.split_depth) == default, module_name
        config = build_config(parser.parse_args(argv + ['--split-touching', '--split-depth',
                                                        '1.5']))
        assert (config.split_touching, config.split_depth) == (True, 1.5), module_name
        with pytest.raises(ValueError, match='^--split-depth: '):
            build_config(parser.parse_args(argv + ['--split-depth', '0']))
    assert defaults.BLOOM_MAP_SPLIT_TOUCHING
    args = _parser('map').parse_args(['row.bag', '--trees', 't.csv', '-o', 'o',
                                      '--no-split-touching'])
    assert not build_config(args).split_touching
    # a map refines as the node does, whatever --scale: its CRF keeps the node's width, with a
    # map's colour width unless one is given; segment keeps the pixels' colour width
    argv = ['row.bag', '--trees', 't.csv', '-o', 'o', '--scale', '1.5']
    node = PipelineConfig().densecrf
    assert defaults.BLOOM_MAP_CRF_BILATERAL_SRGB != node.bilateral_srgb
    assert build_config(_parser('map').parse_args(argv)).densecrf == dataclasses.replace(
        node, bilateral_srgb=defaults.BLOOM_MAP_CRF_BILATERAL_SRGB)
    given = build_config(_parser('map').parse_args(argv + ['--crf-bilateral-srgb', '8']))
    assert given.densecrf == dataclasses.replace(node, bilateral_srgb=8.0)
    assert build_config(_parser('segment').parse_args(['x.png', '-o', 'out'])).densecrf == node
    assert '(default 13 for a map)' in _actions(_parser('map'))['--crf-bilateral-srgb'].help
    bench = _parser('bench_map').parse_args([])
    assert (bench.split_touching, bench.split_depth) == (
        defaults.BLOOM_MAP_SPLIT_TOUCHING, defaults.BLOOM_MAP_SPLIT_DEPTH)


def test_building_the_command_line_imports_no_refinement_code():
    code = ('import sys; from flower_seg_ros import cli; cli.build_parser(); '
            "print(sorted(m for m in sys.modules if m.startswith(('torch', "
            "'flower_seg_ros.core.refinement', 'flower_seg_ros.core.pipeline'))))")
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == '[]', result.stdout
    assert cli.SUBCOMMANDS   # the parser above is the real one
