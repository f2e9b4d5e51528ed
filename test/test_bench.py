"""Tests for the ``flower-seg bench`` command (small sizes; no timing asserts)."""

import argparse

from flower_seg_ros.tools import bench
import numpy as np
import pytest


def parse(argv):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    return parser.parse_args(argv)


def test_parse_sizes():
    assert bench.parse_sizes('2704x1520,5184x3456') == [(1520, 2704), (3456, 5184)]
    assert bench.parse_sizes(' 64X32 ') == [(32, 64)]
    for bad in ['', '2704', '27x15x3', 'axb', '8x8']:
        with pytest.raises(ValueError, match='^sizes'):
            bench.parse_sizes(bad)


def test_bench_input_is_deterministic_with_realistic_coverage():
    image, truth, m_b, m_f = bench.make_bench_input((380, 676), seed=3)
    again = bench.make_bench_input((380, 676), seed=3)
    np.testing.assert_array_equal(image, again[0])
    np.testing.assert_array_equal(m_f, again[3])
    assert image.shape == (380, 676, 3) and image.dtype == np.uint8
    assert truth.shape == (380, 676) and truth.dtype == bool
    assert m_b.dtype == np.float32 and m_f.shape == truth.shape
    assert 0.02 <= truth.mean() <= 0.05
    # Flowers are white-ish, the scores are higher on flowers, with an uncertain band.
    assert image[truth].mean() > 180 > image[~truth].mean()
    fg = 1.0 / (1.0 + np.exp(m_b - m_f))
    assert fg[truth].mean() > 0.6 and fg[~truth].mean() < 0.15
    band = (fg > 0.1) & (fg <= 0.375)
    assert 0.005 < band.mean() < 0.2


def test_bench_runs_and_prints_every_stage(capsys):
    rc = bench.run(parse(['--sizes', '400x240', '--repeat', '1', '--sets', '2',
                          '--no-network']))
    assert rc == 0
    out = capsys.readouterr().out
    for stage in ('split', 'fuse', 'split+fuse', 'resize', 'resize_back', 'softmax',
                  'rgr (2 sets, x1)', 'rgr (2 sets, x0.5)', 'none (S > tau0)', 'densecrf (x1)',
                  'densecrf (x0.5)', 'rgr+densecrf (x1)', 'rgr+densecrf (x0.5)', 'count',
                  'count (split touching)'):
        assert f'400x240    {stage} ' in out
    assert 'peak RSS' in out and 'MP/s' in out
    assert 'network: not timed' in out
    assert 'DenseCRF x0.5' in out and 'RGR+DenseCRF x1' in out   # IoU of each choice


def test_bench_times_the_frozen_network_beside_the_eager_one(capsys):
    rc = bench.run(parse(['--sizes', '400x240', '--repeat', '1', '--sets', '1', '--no-crf']))
    assert rc == 0
    out = capsys.readouterr().out
    assert '400x240    network ' in out and 'frozen (CPU default)' in out
    assert '400x240    network (eager) ' in out


def test_bench_crf_rows_follow_the_options(capsys):
    rc = bench.run(parse(['--sizes', '200x120', '--repeat', '1', '--sets', '1',
                          '--no-network', '--crf-work-scales', '0.25']))
    assert rc == 0
    out = capsys.readouterr().out
    assert 'densecrf (x0.25)' in out and 'rgr+densecrf (x0.25)' in out
    assert 'densecrf (x1)' not in out
    assert bench.run(parse(['--sizes', '200x120', '--repeat', '1', '--sets', '1',
                            '--no-network', '--no-crf'])) == 0
    out = capsys.readouterr().out
    assert 'densecrf' not in out and 'none (S > tau0)' in out


def test_bench_rejects_bad_arguments(capsys):
    assert bench.run(parse(['--sizes', 'big'])) == 2
    assert bench.run(parse(['--repeat', '0'])) == 2
    assert bench.run(parse(['--scale', '0'])) == 2
    assert bench.run(parse(['--rgr-work-scales', '1.5'])) == 2
    assert bench.run(parse(['--crf-work-scales', '0'])) == 2
    assert bench.run(parse(['--sizes', '64x64', '--model', '/nonexistent/flower_net.pt'])) == 1
    err = capsys.readouterr().err
    assert 'sizes' in err and 'repeat' in err and 'scale' in err and 'rgr-work-scales' in err
    assert 'crf-work-scales' in err


def run_stream(argv):
    from flower_seg_ros.tools import bench_stream

    parser = argparse.ArgumentParser()
    bench_stream.add_arguments(parser)
    return bench_stream.run(parser.parse_args(argv))


def test_bench_stream_on_cpu_prints_frames_per_second(model_path, capsys):
    rc = run_stream(['--model', str(model_path), '--size', '240x160', '--scale', '1.0',
                     '--frames', '1', '--warm-up', '0', '--sets', '2', '--scenes', '1'])
    assert rc == 0
    out = capsys.readouterr().out
    assert out.startswith('device cpu (CPU')
    for row in ('network', 'scores', 'end to end'):
        line = next(text for text in out.splitlines() if text.startswith(row))
        median, best, fps = (float(v) for v in line[len(row):].split()[:3])
        assert 0 < best <= median and fps == pytest.approx(1 / median, rel=0.01, abs=0.006)
    assert 'end-to-end stages (median s): resize ' in out and 'refine ' in out


def test_bench_stream_without_cuda_fails_clearly(capsys):
    import torch

    from flower_seg_ros.tools import bench_stream

    if torch.cuda.is_available():
        pytest.skip('this machine has CUDA')
    assert run_stream(['--device', 'cuda:0']) == 2
    err = capsys.readouterr().err
    assert err.startswith("flower-seg bench-stream: device: 'cuda:0': CUDA is not available")
    assert torch.__version__ in err
    for bad, why in (('tpu', 'not a torch device'), ('meta', 'only cpu and cuda')):
        with pytest.raises(ValueError, match=why):
            bench_stream.check_device(bad)
    assert bench_stream.check_device('cpu').type == 'cpu'
    assert run_stream(['--frames', '0']) == 2
