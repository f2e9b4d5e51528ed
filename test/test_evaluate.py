"""`flower-seg evaluate`: VIA polygon parsing, recall on sparse labels, metric plumbing."""

import argparse
import csv
import json

import cv2
from flower_seg_ros.core.datasets import parse_via, shape_mask
from flower_seg_ros.tools import evaluate
from flower_seg_ros.tools.lib import evaluate_real, evaluate_sets
from flower_seg_ros.tools.lib.evaluate_real import labelled_recall, traced_confusion
import numpy as np
import pytest


def _square(x0, y0, x1, y1):
    return {'name': 'polygon', 'all_points_x': [x0, x1, x1, x0],
            'all_points_y': [y0, y0, y1, y1]}


def _via_project(path, entries):
    metadata = {}
    for filename, regions in entries.items():
        metadata[filename + '123'] = {'filename': filename, 'size': 123, 'file_attributes': {},
                                      'regions': regions}
    path.write_text(json.dumps({'_via_settings': {}, '_via_img_metadata': metadata,
                                '_via_attributes': {'region': {}, 'file': {}}}))
    return path


def _region(shape, label='Blossom'):
    return {'shape_attributes': shape,
            'region_attributes': {'class': label} if label else {}}


def test_parse_via_project_and_export_formats(tmp_path):
    train = _via_project(tmp_path / 'via_train.json', {
        'a.png': [_region(_square(2, 2, 5, 5)), _region(_square(10, 10, 12, 12), label='Leaf'),
                  _region({'name': 'rect', 'x': 20, 'y': 1, 'width': 3, 'height': 2})],
        'b.png': [],
    })
    # VIA 1.x style export: no project wrapper, regions as a dict.
    exported = tmp_path / 'via_val.json'
    exported.write_text(json.dumps({'c.png9': {
        'filename': 'c.png', 'size': 9,
        'regions': {'0': {'shape_attributes': {'name': 'circle', 'cx': 5, 'cy': 5, 'r': 2},
                          'region_attributes': {'kind': {'Blossom': True, 'Bud': False}}}}}}))
    shapes = parse_via([train, exported])
    assert set(shapes) == {'a.png', 'b.png', 'c.png'}
    assert [s['name'] for s in shapes['a.png']] == ['polygon', 'rect']   # Leaf filtered out
    assert shapes['b.png'] == []
    assert len(shapes['c.png']) == 1
    assert len(parse_via(train, label_class=None)['a.png']) == 3
    square = shape_mask(shapes['a.png'][0], (8, 30))
    assert square.sum() == 16 and square[2:6, 2:6].all()         # inclusive 4×4 polygon
    rect = shape_mask(shapes['a.png'][1], (8, 30))
    assert rect.sum() == 6 and rect[1:3, 20:23].all()
    circle = shape_mask(shapes['c.png'][0], (12, 12))
    assert circle[5, 5] and circle[5, 7] and not circle[5, 8] and circle.sum() == 13


def test_parse_via_bad_files(tmp_path):
    bad = tmp_path / 'bad.json'
    bad.write_text('{not json')
    with pytest.raises(ValueError, match='^paths: .*bad.json'):
        parse_via(bad)
    odd = _via_project(tmp_path / 'odd.json', {
        'a.png': [_region({'name': 'polyline', 'all_points_x': [1, 2], 'all_points_y': [1, 2]})]})
    with pytest.raises(ValueError, match='polyline'):
        parse_via(odd)


def test_labelled_recall_hand_computed():
    first = np.zeros((10, 20), bool)
    first[0:4, 0:4] = True                          # 16 px
    second = np.zeros((10, 20), bool)
    second[5:9, 10:14] = True                       # 16 px
    pred = np.zeros((10, 20), bool)
    pred[0:2, 0:4] = True                           # 8 px of the first (50 %)
    pred[5, 10:12] = True                           # 2 px of the second (12.5 %)
    pred[9, 19] = True                              # outside every label: ignored (no precision)
    stats = labelled_recall(pred, [first, second], min_cover=0.3)
    assert stats['label_pixels'] == 32 and stats['hit_pixels'] == 10
    assert stats['pixel_recall'] == pytest.approx(10 / 32)
    assert stats['labelled'] == 2 and stats['detected'] == 1
    assert stats['detected_fraction'] == pytest.approx(0.5)
    assert labelled_recall(pred, [first, second], min_cover=0.1)['detected'] == 2
    assert 'precision' not in stats and 'iou' not in stats


def test_traced_confusion_counts_only_traced_pixels():
    traces = np.zeros((6, 8), np.uint8)
    traces[0:2, 0:4] = 2                            # 8 flower pixels
    traces[4:6, 0:8] = 1                            # 16 background pixels
    pred = np.zeros((6, 8), bool)
    pred[0:2, 0:2] = True                           # 4 of the flower traces
    pred[4, 0:3] = True                             # 3 of the background traces
    pred[2:4, :] = True                             # untraced: counted nowhere
    conf = traced_confusion(pred, traces)
    assert (conf.tp, conf.fp, conf.fn, conf.tn) == (4, 3, 4, 13)


def _run(argv):
    parser = argparse.ArgumentParser(prog='flower-seg evaluate')
    evaluate.add_arguments(parser)
    return evaluate.run(parser.parse_args(argv))


def test_source_hash_follows_the_code(tmp_path):
    (tmp_path / 'a.py').write_text('x = 1\n')
    first = evaluate_sets.source_hash(tmp_path)
    assert evaluate_sets.source_hash(tmp_path) == first
    (tmp_path / 'a.py').write_text('x = 2\n')
    assert evaluate_sets.source_hash(tmp_path) != first


def test_evaluate_tiny_synthetic_set_plumbing(tmp_path, model_path, monkeypatch):
    # Pin the scene-code hash: other engineers may edit the synthetic package mid-test.
    monkeypatch.setattr(evaluate_sets, 'source_hash', lambda folder: 'pinned')
    photos = tmp_path / 'photos'
    photos.mkdir()
    image = np.full((40, 50, 3), (40, 120, 40), np.uint8)
    cv2.circle(image, (12, 12), 6, (250, 250, 250), -1)
    cv2.imwrite(str(photos / 'p.png'), image)
    _via_project(photos / 'via_val.json', {'p.png': [_region(_square(7, 7, 17, 17)),
                                                     _region(_square(30, 25, 38, 33))]})
    traces_dir = tmp_path / 'traces'
    traces_dir.mkdir()
    traces = np.zeros((40, 50), np.uint8)
    traces[0:6, 40:50] = 1                          # a background corner
    for square in (_square(7, 7, 17, 17), _square(30, 25, 38, 33)):
        traces[shape_mask(square, traces.shape) > 0] = 2
    cv2.imwrite(str(traces_dir / 'p.traces.png'), traces)
    out = tmp_path / 'eval'
    argv = ['--model', str(model_path), '--species', 'AppleB', 'Pear', '--images', '2',
            '--resolution-scale', '0.04', '--scale', '0.5', '--portrait-size', '32',
            '--sets', '2', '--sweep', '0.2', '0.4', '--sweep-images', '1',
            '--hsv-train-images', '1', '--overlays', '1', '--real-photos', str(photos),
            '--real-overlays', '1', '--no-progress', '--cache-dir', str(tmp_path / 'cache'),
            '--real-traces', str(traces_dir), '--real-looks', '--split-touching',
            '--split-depth', '0.5']
    assert _run(['-o', str(out), *argv]) == 0
    with open(out / 'per_image.csv', newline='') as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == 2 * 2 * 3                       # sets × images × methods
    for row in rows:
        assert sum(int(row[k]) for k in ('tp', 'fp', 'fn', 'tn')) == \
            int(row['height']) * int(row['width'])
    results = json.loads((out / 'results.json').read_text())
    for name in ('AppleB', 'Pear'):
        res = results['sets'][name]
        assert res['images'] == 2 and res['sweep_images'] == 1
        for method, m in res['methods'].items():
            mine = [r for r in rows if r['set'] == name and r['method'] == method]
            tp, fp, fn = (sum(int(r[k]) for r in mine) for k in ('tp', 'fp', 'fn'))
            assert (m['tp'], m['fp'], m['fn']) == (tp, fp, fn)          # summed counts
            if tp + fp + fn:
                assert m['f1'] == pytest.approx(2 * tp / (2 * tp + fp + fn))
                assert m['iou'] == pytest.approx(tp / (tp + fp + fn))
            counts = m['counts']
            errors = [abs(int(r['predicted_count']) - int(r['true_count'])) for r in mine]
            assert counts['mae'] == pytest.approx(np.mean(errors))
        assert set(res['sweep']['CNN + RGR']) == {'0.2', '0.4'}
    report = (out / 'report.md').read_text()
    assert 'summed over all pixels of all images' in report
    assert '| *AppleB* (2) | HSV-based |' in report
    assert 'resolution scale 0.04' in report
    real_section = report.split('## Real photographs')[1].split('## Time')[0]
    assert 'pixel recall' in real_section and '| Precision' not in real_section
    real = results['real_photos']['summary']['CNN + RGR']
    assert real['labelled'] == 2 and 0 <= real['detected'] <= 2
    # The flower traces are the polygons, so the traced recall is the polygons' pixel recall.
    traced = real['traced']
    assert traced['images'] == 1 and traced['flower_pixels'] == 11 * 11 + 9 * 9
    assert traced['background_pixels'] == 60 and 0 <= traced['background_marked'] <= 1
    assert traced['recall'] == pytest.approx(real['pixel_recall'])
    assert 'F1 on traced pixels' in real_section
    # How the counted flowers separate the two labelled blossoms, counted as asked.
    separation = results['real_photos']['separation']
    assert separation['split_touching'] and separation['split_depth'] == 0.5
    for group in ('all', 'held_out'):                   # p.png is in via_val.json
        tally = separation[group]
        assert tally['blossoms'] == 2 and sum(
            tally[k] for k in ('alone', 'merged', 'split', 'missed')) == 2
    assert 'touching flowers split at 0.5 px' in real_section
    assert f'| all | 2 | {separation["all"]["alone"]} |' in real_section
    assert (out / 'real_photos.csv').is_file() and (out / 'real_p.png').is_file()
    looks = results['real_photos']['looks']
    assert looks['refinement'] == 'rgr' and looks['scale'] == 0.5
    assert looks['looks']['as photographed']['labelled'] == 2
    assert looks['looks']['as photographed']['pixel_recall'] == pytest.approx(
        real['pixel_recall'])                            # the same photographs, the same net
    assert '| warm light | channel gains 1.12' in real_section
    assert (out / 'tau0_sweep.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    overlays = sorted(out.glob('overlay_*.png'))
    assert [p.name for p in overlays] == ['overlay_AppleB_00.png', 'overlay_Pear_00.png']
    assert all(p.stat().st_size < 300_000 for p in overlays)
    # A second run reads the cached scenes and network scores and gives identical results.
    again = tmp_path / 'again'
    assert _run(['-o', str(again), *argv]) == 0
    assert json.loads((again / 'results.json').read_text())['sets'] == results['sets']
    assert ': 9 hits, 0 misses' in (again / 'report.md').read_text()   # + 1 HSV scene
    # Scored at a second scale too, the same scenes are read but their scores are not.
    fused = tmp_path / 'fused'
    assert _run(['-o', str(fused), *argv, '--extra-scales', '2']) == 0
    report = (fused / 'report.md').read_text()
    assert ': 5 hits, 4 misses' in report
    assert 'also scored at 2 times its network scale' in report


def test_refinement_choices_follow_core_refinement():
    from flower_seg_ros.core.refinement import METHODS

    assert set(evaluate_real.REFINEMENTS) == set(METHODS)
    # 'none' is the thresholded CNN row; repeats collapse.
    assert evaluate_real.refinement_keys(['none', 'densecrf', 'rgr', 'densecrf']) == \
        ('densecrf', 'rgr')
    assert evaluate_real.method_keys(['none']) == ('hsv', 'cnn')
    assert evaluate_real.method_keys() == evaluate_real.METHODS
    assert evaluate_real.METHOD_NAMES['rgr+densecrf'] == 'CNN + RGR + DenseCRF'
    with pytest.raises(ValueError, match='^refinements'):
        evaluate_real.refinement_keys(['crf'])


def _csv_rows(path):
    with open(path, newline='') as stream:
        return list(csv.DictReader(stream))


def test_evaluate_several_refinements_and_crf_sweep(tmp_path, model_path, monkeypatch):
    monkeypatch.setattr(evaluate_sets, 'source_hash', lambda folder: 'pinned')
    rng = np.random.default_rng(3)
    negatives = tmp_path / 'negatives'
    for source in ('orchard_a', 'orchard_b'):
        (negatives / source).mkdir(parents=True)
        image = rng.integers(0, 255, (64, 72, 3), dtype=np.uint8)
        image[..., 1] = 150                                 # green-ish, flowerless
        cv2.imwrite(str(negatives / source / 'tile.png'), image)
    out = tmp_path / 'eval'
    rc = _run(['-o', str(out), '--model', str(model_path), '--species', 'AppleB',
               '--images', '2', '--resolution-scale', '0.04', '--scale', '0.5',
               '--portrait-size', '32', '--sets', '2', '--sweep', '0.2', '0.4',
               '--sweep-images', '1', '--hsv-train-images', '1', '--overlays', '1',
               '--refinements', 'rgr', 'densecrf', 'none', '--crf-iterations', '3',
               '--crf-sweep', '--real-negatives', str(negatives), '--no-progress',
               '--no-cache'])
    assert rc == 0
    names = ['HSV-based', 'CNN (fg > τ0)', 'CNN + RGR', 'CNN + DenseCRF']
    results = json.loads((out / 'results.json').read_text())
    assert results['info']['refinements'] == ['rgr', 'densecrf']
    assert results['info']['densecrf']['iterations'] == 3
    res = results['sets']['AppleB']
    assert list(res['methods']) == names                 # one row per refinement, no 'none'
    rows = _csv_rows(out / 'per_image.csv')
    assert len(rows) == 2 * len(names)                   # images × methods
    summary = _csv_rows(out / 'summary.csv')
    assert [r['method'] for r in summary] == names
    for row in summary:
        mine = [r for r in rows if r['method'] == row['method']]
        assert len(mine) == 2
        for r in mine:
            assert sum(int(r[k]) for k in ('tp', 'fp', 'fn', 'tn')) == \
                int(r['height']) * int(r['width'])
        tp, fp, fn = (sum(int(r[k]) for r in mine) for k in ('tp', 'fp', 'fn'))
        assert (int(row['tp']), int(row['fp']), int(row['fn'])) == (tp, fp, fn)
        m = res['methods'][row['method']]
        assert (m['tp'], m['fp'], m['fn']) == (tp, fp, fn)
        errors = [abs(int(r['predicted_count']) - int(r['true_count'])) for r in mine]
        assert float(row['count_mae']) == pytest.approx(np.mean(errors), abs=1e-3)
    # τ0 sweep: one curve per refinement; the CRF's mask does not depend on τ0.
    assert set(res['sweep']) == set(names[1:])
    assert all(set(curve) == {'0.2', '0.4'} for curve in res['sweep'].values())
    crf_curve = res['sweep']['CNN + DenseCRF']
    assert crf_curve['0.2'] == crf_curve['0.4']
    assert res['sweep_tau0_independent'] == ['CNN + DenseCRF']
    sweep_rows = _csv_rows(out / 'tau0_sweep.csv')
    assert {r['method'] for r in sweep_rows} == set(names[1:])
    # CRF sweep: srgb {5, 8, 30} × compat {5, 10} on the first image.
    crf_rows = _csv_rows(out / 'crf_sweep.csv')
    assert [(r['bilateral_srgb'], r['bilateral_compat']) for r in crf_rows] == [
        (s, c) for s in ('5', '8', '30') for c in ('5', '10')]
    first = next(r for r in rows if r['method'] == 'CNN + DenseCRF')
    for r in crf_rows:
        assert r['set'] == 'AppleB' and r['method'] == 'CNN + DenseCRF' and r['images'] == '1'
        assert int(r['tp']) + int(r['fp']) + int(r['fn']) <= \
            int(first['height']) * int(first['width'])
        assert int(r['tp']) + int(r['fn']) == int(first['tp']) + int(first['fn'])   # truth
        if (r['bilateral_srgb'], r['bilateral_compat']) == ('8', '10'):         # the defaults
            assert (r['tp'], r['fp'], r['fn']) == (first['tp'], first['fp'], first['fn'])
    # Real negatives: every source, one row per method.
    sources = results['real_negatives']['sources']
    assert set(sources) == {'orchard_a', 'orchard_b'}
    assert all(list(methods) == names for methods in sources.values())
    negative_rows = _csv_rows(out / 'real_negatives.csv')
    assert len(negative_rows) == 2 * len(names)
    report = (out / 'report.md').read_text()
    assert '## DenseCRF bilateral kernel sweep' in report
    assert 'CNN + DenseCRF (τ0-independent)' in report
    assert '| AppleB | CNN + DenseCRF |' in report         # targets, one row per refinement
    negatives_section = report.split('## Flowerless real photographs')[1].split('## Time')[0]
    for source in ('orchard_a', 'orchard_b'):
        for name in names:
            assert f'| {source} | {name} |' in negatives_section
    time_section = report.split('## Time')[1]
    for stage in ('RGR + counting', 'DenseCRF + counting', 'CRF sweep',
                  'real negatives: RGR + counting', 'real negatives: DenseCRF + counting'):
        assert f'| {stage} |' in time_section
    assert 'Q_fg > 0.5' in report and '`none`' in report
    assert [p.name for p in out.glob('overlay_*.png')] == ['overlay_AppleB_00.png']


def test_evaluate_bad_crf_values(tmp_path, model_path, capsys):
    base = ['-o', str(tmp_path), '--model', str(model_path)]
    for argv, option in ((['--crf-bilateral-srgb', '-1'], '--crf-bilateral-srgb'),
                         (['--crf-iterations', '0'], '--crf-iterations'),
                         (['--crf-work-scale', '1.5'], '--crf-work-scale'),
                         (['--crf-sweep', '--crf-sweep-compat', '-2'], '--crf-sweep-compat'),
                         (['--extra-scales', '0'], '--extra-scales')):
        assert _run(base + argv) == 2
        assert capsys.readouterr().err.startswith(f'flower-seg evaluate: {option}:')
    # AppleB's network scale 0.5 / resolution scale 0.1 = 5 is out of range: a clear error
    assert _run(base + ['--species', 'AppleB', '--images', '1', '--resolution-scale', '0.1',
                        '--cache-dir', str(tmp_path / 'cache')]) == 2
    assert 'AppleB: network scale 5' in capsys.readouterr().err
    # ... and so is an extra scale that takes a set's or the real photos' scale past 4
    assert _run(base + ['--species', 'AppleB', '--images', '1', '--resolution-scale', '0.2',
                        '--extra-scales', '2', '--cache-dir', str(tmp_path / 'cache')]) == 2
    assert capsys.readouterr().err.startswith(
        'flower-seg evaluate: --extra-scales: 2 x scale 2.5 = 5, above the largest scale 4 '
        "(at AppleB's network scale 2.5)")
    assert _run(base + ['--real-scale', '3', '--extra-scales', '2']) == 2
    assert '--extra-scales: 2 x scale 3 = 6' in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:            # argparse: unknown refinement
        _run(base + ['--refinements', 'crf'])
    assert exit_info.value.code == 2
    assert 'crf' in capsys.readouterr().err


def test_evaluate_real_dataset_in_usda_layout(tmp_path, model_path):
    from flower_seg_ros.core.synthetic import render_scene

    root = tmp_path / 'release'
    layout = {'Peach': ('Peach/PeachSelected', 'PeachLabels', ('3', '12')),
              'AppleA': ('AppleA/FlowerImages', 'AppleALabels_Train/Masks_Train', ('7',))}
    for species, (image_dir, label_dir, names) in layout.items():
        (root / image_dir).mkdir(parents=True)
        (root / label_dir).mkdir(parents=True)
        for k, name in enumerate(names):
            scene = render_scene(species, 500 + k, shape=(48, 80))
            image_name = f'IMG_{int(name):04d}.png' if species == 'AppleA' else f'{name}.bmp'
            cv2.imwrite(str(root / image_dir / image_name),
                        cv2.cvtColor(scene.image, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(root / label_dir / f'{name}.png'),
                        scene.flower_mask.astype(np.uint8) * 255)
    out = tmp_path / 'eval'
    rc = _run(['-o', str(out), '--model', str(model_path), '--data', str(root),
               '--species', 'Peach', '--scale', '0.5', '--portrait-size', '32', '--sets', '1',
               '--sweep', '--overlays', '0', '--no-cache', '--no-progress'])
    assert rc == 0
    results = json.loads((out / 'results.json').read_text())
    assert list(results['sets']) == ['Peach'] and results['sets']['Peach']['images'] == 2
    assert 'real AppleA training images' in results['info']['hsv_description']
    report = (out / 'report.md').read_text()
    assert 'real dataset' in report and '| | paper DeepLab+RGR | 59.0% |' in report
    assert not (out / 'tau0_sweep.png').exists()


def test_evaluate_bad_arguments(tmp_path, model_path, capsys):
    assert _run(['-o', str(tmp_path), '--model', str(model_path), '--tau0', '1.2']) == 2
    assert 'tau0' in capsys.readouterr().err
    assert _run(['-o', str(tmp_path), '--model', str(tmp_path / 'none.pt')]) == 2
    assert 'none.pt' in capsys.readouterr().err
    assert _run(['-o', str(tmp_path), '--model', str(model_path), '--data',
                 str(tmp_path / 'empty')]) == 2
    assert 'empty' in capsys.readouterr().err
    assert _run(['-o', str(tmp_path), '--model', str(model_path), '--real-looks']) == 2
    assert 'real_looks: needs --real-photos' in capsys.readouterr().err


def test_evaluation_seeds_are_not_training_seeds():
    from flower_seg_ros.core import training

    bases = [getattr(training, name) for name in dir(training) if name.endswith('_SEED_BASE')]
    assert bases, 'training seed constants not found'
    # Training scenes use base + 1000·seed + i with small i; ours lie far above all of them.
    lowest = min(evaluate_sets.VAL_SEED_BASE, evaluate_sets.HSV_TRAIN_SEED_BASE)
    assert all(lowest > base + 1_000_000 for base in bases)
    assert evaluate_sets.HSV_TRAIN_SEED_BASE - evaluate_sets.VAL_SEED_BASE > \
        1000 * len(evaluate_sets.SET_SIZES)


def test_evaluate_modules_import_one_way():
    import ast
    from pathlib import Path

    tools = Path(evaluate.__file__).parent / 'lib'
    helpers = ('evaluate_sets', 'evaluate_report', 'evaluate_real', 'evaluate_looks')
    for name in helpers:
        imported = set()
        for node in ast.walk(ast.parse((tools / f'{name}.py').read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                imported.add(node.module)
                imported.update(f'{node.module}.{a.name}' for a in node.names)
            elif isinstance(node, ast.Import):
                imported.update(a.name for a in node.names)
        assert 'flower_seg_ros.tools.evaluate' not in imported, name     # never back


def test_evaluate_measures_the_flowerless_photos_again_with_look_alikes(tmp_path, model_path,
                                                                        monkeypatch):
    monkeypatch.setattr(evaluate_sets, 'source_hash', lambda folder: 'pinned')
    negatives = tmp_path / 'negatives' / 'orchard'
    negatives.mkdir(parents=True)
    image = np.full((96, 96, 3), (40, 110, 40), np.uint8)
    cv2.imwrite(str(negatives / 'tile.png'), image)
    out = tmp_path / 'eval'
    rc = _run(['-o', str(out), '--model', str(model_path), '--species', 'AppleB',
               '--images', '1', '--resolution-scale', '0.04', '--scale', '0.5',
               '--portrait-size', '32', '--sets', '2', '--sweep', '0.3',
               '--sweep-images', '1', '--hsv-train-images', '1', '--overlays', '0',
               '--real-negatives', str(tmp_path / 'negatives'), '--negatives-look-alikes',
               '--no-progress', '--no-cache'])
    assert rc == 0
    sources = json.loads((out / 'results.json').read_text())['real_negatives']['sources']
    assert set(sources) == {'orchard', 'orchard + look-alikes'}
    rows = _csv_rows(out / 'real_negatives.csv')
    assert {r['source'] for r in rows} == {'orchard', 'orchard + look-alikes'}
    # The plain green tile holds nothing flower-like, even for the HSV baseline.
    hsv = {r['source']: float(r['marked_fraction']) for r in rows if r['method'] == 'HSV-based'}
    assert hsv['orchard'] == 0.0
    report = (out / 'report.md').read_text()
    assert '| orchard + look-alikes |' in report
