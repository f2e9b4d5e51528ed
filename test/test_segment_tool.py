"""`flower-seg segment` end to end: two tiny images, one corrupt file, masks + CSV."""

import argparse
import csv
import re

import cv2
from flower_seg_ros.tools import segment
import numpy as np
import pytest


def main(argv):
    """Run ``flower-seg segment`` (argv without the program name) and return its exit code."""
    assert argv[0] == 'segment'
    parser = argparse.ArgumentParser(prog='flower-seg segment')
    segment.add_arguments(parser)
    return segment.run(parser.parse_args(argv[1:]))


def _scene(h, w, seed):
    rng = np.random.default_rng(seed)
    image = np.zeros((h, w, 3), np.uint8)
    image[:] = (40, 110, 40)                               # leaf green
    image += rng.integers(0, 30, (h, w, 3), dtype=np.uint8)
    for _ in range(4):
        y, x = rng.integers(10, h - 10), rng.integers(10, w - 10)
        cv2.circle(image, (int(x), int(y)), 6, (250, 250, 245), -1)   # white blossoms
    return image


def test_segment_two_images_and_a_corrupt_file(tmp_path, model_path, capsys):
    inputs = tmp_path / 'in'
    inputs.mkdir()
    sizes = {'a': (70, 90), 'b': (53, 61)}
    for i, (stem, (h, w)) in enumerate(sizes.items()):
        cv2.imwrite(str(inputs / f'{stem}.png'), cv2.cvtColor(_scene(h, w, i), cv2.COLOR_RGB2BGR))
    (inputs / 'broken.jpg').write_bytes(b'\xff\xd8 not really a jpeg')
    out = tmp_path / 'out'
    rc = main(['segment', str(inputs), '-o', str(out), '--model', str(model_path),
               '--scale', '1.0', '--portrait-size', '32', '--sets', '2', '--overlay',
               '--no-progress'])
    captured = capsys.readouterr()
    assert rc == 1                                   # one file failed
    assert 'broken.jpg' in captured.err
    for stem, shape in sizes.items():
        mask = cv2.imread(str(out / f'{stem}_mask.png'), cv2.IMREAD_UNCHANGED)
        assert mask is not None and mask.shape == shape and mask.dtype == np.uint8
        assert set(np.unique(mask).tolist()) <= {0, 255}
        overlay = cv2.imread(str(out / f'{stem}_overlay.jpg'))
        assert overlay is not None and overlay.shape[:2] == shape
    assert not (out / 'broken_mask.png').exists()
    with open(out / 'counts.csv', newline='') as stream:
        rows = {row['file'].rsplit('/', 1)[-1]: row for row in csv.DictReader(stream)}
    assert set(rows) == {'a.png', 'b.png', 'broken.jpg'}
    assert rows['broken.jpg']['status'] == 'error'
    assert 'broken.jpg' in rows['broken.jpg']['error']
    for name in ('a.png', 'b.png'):
        row = rows[name]
        assert row['status'] == 'ok'
        assert int(row['flower_count']) >= 0
        fraction = float(row['flower_pixel_fraction'])
        assert 0.0 <= fraction <= 1.0
        stem = name[:-4]
        mask = cv2.imread(str(out / f'{stem}_mask.png'), cv2.IMREAD_UNCHANGED)
        assert fraction == pytest.approx((mask > 0).mean(), abs=1e-6)
        assert float(row['seconds']) > 0


def test_segment_reports_missing_input_and_bad_options(tmp_path, model_path, capsys):
    good = tmp_path / 'a.png'
    cv2.imwrite(str(good), _scene(40, 40, 3))
    out = tmp_path / 'out'
    rc = main(['segment', str(good), str(tmp_path / 'missing.png'), '-o', str(out),
               '--model', str(model_path), '--scale', '1.0', '--portrait-size', '32',
               '--sets', '1', '--no-progress'])
    assert rc == 1
    assert (out / 'a_mask.png').is_file()
    assert 'missing.png' in capsys.readouterr().err
    rc = main(['segment', str(good), '-o', str(out), '--model', str(model_path),
               '--tau0', '1.5'])
    assert rc == 2
    assert 'tau0' in capsys.readouterr().err
    rc = main(['segment', str(good), '-o', str(out), '--model', str(tmp_path / 'nope.pt')])
    assert rc == 2
    assert 'nope.pt' in capsys.readouterr().err


@pytest.mark.parametrize('refinement', ['densecrf', 'none', 'rgr+densecrf'])
def test_segment_with_another_refinement(tmp_path, model_path, capsys, refinement):
    good = tmp_path / 'a.png'
    cv2.imwrite(str(good), _scene(48, 56, 4))
    out = tmp_path / 'out'
    rc = main(['segment', str(good), '-o', str(out), '--model', str(model_path),
               '--scale', '1.0', '--portrait-size', '32', '--sets', '1', '--no-progress',
               '--refinement', refinement, '--crf-bilateral-sxy', '20',
               '--crf-iterations', '3', '--crf-work-scale', '0.5'])
    assert rc == 0, capsys.readouterr().err
    mask = cv2.imread(str(out / 'a_mask.png'), cv2.IMREAD_UNCHANGED)
    assert mask.shape == (48, 56) and set(np.unique(mask).tolist()) <= {0, 255}


def test_segment_refinement_options_reach_the_config():
    parser = argparse.ArgumentParser()
    segment.add_arguments(parser)
    args = parser.parse_args(['x.png', '-o', 'out', '--refinement', 'densecrf',
                              '--crf-gaussian-sxy', '2', '--crf-gaussian-compat', '0',
                              '--crf-bilateral-sxy', '40', '--crf-bilateral-srgb', '20',
                              '--crf-bilateral-compat', '5', '--crf-iterations', '8',
                              '--crf-work-scale', '0.25'])
    config = segment.build_config(args)
    assert config.refinement == 'densecrf'
    crf = config.densecrf
    assert (crf.gaussian_sxy, crf.gaussian_compat) == (2.0, 0.0)
    assert (crf.bilateral_sxy, crf.bilateral_srgb, crf.bilateral_compat) == (40.0, 20.0, 5.0)
    assert (crf.iterations, crf.work_scale) == (8, 0.25)
    default = segment.build_config(parser.parse_args(['x.png', '-o', 'out']))
    assert default.refinement == 'rgr+densecrf' and default.densecrf.work_scale == 0.25
    assert default.rgr.work_scale == 0.5 and default.scale == 0.5      # the node's defaults
    # The refinement resolutions follow --scale unless given.
    photo = segment.build_config(parser.parse_args(['x.png', '-o', 'out', '--scale', '0.25']))
    assert (photo.scale, photo.rgr.work_scale, photo.densecrf.work_scale) == (0.25, 0.25, 0.125)
    big = segment.build_config(parser.parse_args(['x.png', '-o', 'out', '--scale', '2']))
    assert (big.rgr.work_scale, big.densecrf.work_scale) == (1.0, 1.0)
    given = segment.build_config(parser.parse_args(
        ['x.png', '-o', 'out', '--scale', '0.25', '--rgr-work-scale', '1', '--crf-work-scale',
         '0.5']))
    assert (given.rgr.work_scale, given.densecrf.work_scale) == (1.0, 0.5)
    # The CRF's appearance width follows --scale where its resolution does: 80 px at the
    # default scale, 80 / sqrt(2) at 1.0; a given width or CRF resolution keeps it as given.
    assert default.densecrf.bilateral_sxy == 80.0
    assert photo.densecrf.bilateral_sxy == pytest.approx(80.0 * np.sqrt(2.0))
    fine = segment.build_config(parser.parse_args(['x.png', '-o', 'out', '--scale', '1']))
    assert fine.densecrf.bilateral_sxy == pytest.approx(80.0 / np.sqrt(2.0))
    assert given.densecrf.bilateral_sxy == 80.0
    width = segment.build_config(parser.parse_args(
        ['x.png', '-o', 'out', '--scale', '1', '--crf-bilateral-sxy', '30']))
    assert width.densecrf.bilateral_sxy == 30.0
    assert default.extra_scales == ()
    fused = segment.build_config(parser.parse_args(
        ['x.png', '-o', 'out', '--scale', '0.75', '--extra-scales', '1.5', '2']))
    assert fused.scale == 0.75 and fused.extra_scales == (1.5, 2.0)


def test_segment_bad_refinement_options_exit_2(tmp_path, model_path, capsys):
    good = tmp_path / 'a.png'
    cv2.imwrite(str(good), _scene(40, 40, 3))
    out = tmp_path / 'out'
    with pytest.raises(SystemExit) as stop:
        main(['segment', str(good), '-o', str(out), '--refinement', 'crf'])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert '--refinement' in err and "invalid choice: 'crf'" in err
    for option, value in (('--crf-work-scale', '0'), ('--crf-bilateral-sxy', '-1'),
                          ('--crf-iterations', '0'), ('--crf-bilateral-compat', '-2'),
                          ('--rgr-work-scale', '1.5'), ('--extra-scales', '0')):
        rc = main(['segment', str(good), '-o', str(out), '--model', str(model_path),
                   '--refinement', 'densecrf', option, value])
        assert rc == 2
        err = capsys.readouterr().err
        assert f'flower-seg segment: {option}: must' in err, err
    assert not (out / 'a_mask.png').exists()


def test_segment_timings_name_every_stage(tmp_path, model_path, capsys):
    image = tmp_path / 'a.png'
    cv2.imwrite(str(image), _scene(48, 64, 4))
    rc = main(['segment', str(image), '-o', str(tmp_path / 'out'), '--model', str(model_path),
               '--scale', '1.0', '--portrait-size', '32', '--sets', '2', '--no-progress',
               '--timings'])
    assert rc == 0
    err = capsys.readouterr().err
    line = next(text for text in err.splitlines() if text.startswith('timings a.png: '))
    for part in ('network ', 'resize ', 'split ', 'fusion+softmax ', 'refinement ', 'grow ',
                 'crf_', 'counting ', 'pipeline ', 'read ', 'write '):
        assert part in line, (part, line)
    medians = next(text for text in err.splitlines() if text.startswith('median seconds'))
    assert 'over 1 image(s)' in medians and 'refinement ' in medians
    assert re.search(r'^wall time per image: [0-9.]+ s over 1 image\(s\)', err, re.M), err
    # The groups add up to the pipeline's total.
    values = {name: float(value) for name, value in
              re.findall(r'(network|fusion\+softmax|refinement|counting|pipeline) '
                         r'([0-9.]+) s', line)}
    assert sum(values[k] for k in ('network', 'fusion+softmax', 'refinement', 'counting')) == \
        pytest.approx(values['pipeline'], abs=0.03)


def test_segment_scale_auto_probes_the_images_and_says_what_it_chose(tmp_path, capsys):
    """The shipped weights on the bundled vehicle frame, full size and halved."""
    from pathlib import Path

    import flower_seg_ros
    from flower_seg_ros.core.label_files import load_image

    sample = Path(flower_seg_ros.__file__).parent / 'data' / 'samples' / 'appleb_sample_0.jpg'
    half = tmp_path / 'half.png'
    image = load_image(sample)
    small = cv2.resize(image, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(half), cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
    chosen = {}
    for name, path in (('full', sample), ('half', half)):
        rc = main(['segment', str(path), '-o', str(tmp_path / name), '--scale', 'auto',
                   '--no-progress'])
        err = capsys.readouterr().err
        assert rc == 0, err
        found = re.search(r'--scale auto: ([0-9.]+) \(blossoms', err)
        assert found, err
        chosen[name] = float(found.group(1))
        assert (tmp_path / name / 'counts.csv').is_file()
    # the halved frame's blossoms are half as wide: about twice the scale
    assert chosen['half'] == pytest.approx(2 * chosen['full'], rel=0.3)


def test_segment_scale_refuses_what_is_no_scale(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(['segment', str(tmp_path), '-o', str(tmp_path / 'o'), '--scale', 'large'])
    assert "expected a number or 'auto'" in capsys.readouterr().err
