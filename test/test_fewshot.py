"""Few-shot fine-tuning on a user's photographs: layout, labels, ignore label, runs, budget."""

import json

import cv2
from flower_seg_ros.cli import main
from flower_seg_ros.core import datasets, label_files, network, training
from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
import numpy as np
import pytest
import torch
from training_harness import photo as _photo, write as _write

torch.set_num_threads(2)


def _traces_from(mask):
    """Traces of a careful annotator: strokes inside two blossoms and on some background."""
    traces = np.zeros(mask.shape, np.uint8)
    traces[:, :20][mask[:, :20] == 0] = label_files.TRACE_BACKGROUND
    eroded = cv2.erode(mask, np.ones((5, 5), np.uint8))
    traces[eroded > 0] = label_files.TRACE_FLOWER
    return traces


def _annotated(root, n_full=3, n_partly=1, n_unlabelled=1):
    """DIR/<stem>.png + DIR/masks/<stem>.png or <stem>.traces.png, as the annotate page."""
    for i in range(n_full + n_partly + n_unlabelled):
        image, mask = _photo(i)
        _write(root / f'p{i}.png', image)
        if i < n_full:
            _write(root / 'masks' / f'p{i}.png', mask * 255)
        elif i < n_full + n_partly:
            _write(root / 'masks' / f'p{i}.traces.png', _traces_from(mask))
    return root


def _config(tmp_path, init, **changes):
    base = {'out_dir': str(tmp_path / 'run'), 'init': str(init), 'batch_size': 4,
            'finetune_steps': 2, 'finetune_scenes': 2, 'scene_shape': (64, 96),
            'portrait_size': 65, 'render_workers': 1, 'threads': 2, 'progress': False,
            'checkpoint_every': 1, 'cutouts': 'none', 'negatives': 'none'}
    base.update(changes)
    return training.few_shot_config(**base)


def test_annotate_layout_is_found_and_traces_are_not_masks(tmp_path):
    root = _annotated(tmp_path / 'dir')
    assert datasets.dataset_layout(root) == 'annotate'
    samples = datasets.find_dataset(root)
    assert [s.name for s in samples] == ['p0', 'p1', 'p2', 'p3', 'p4']
    assert [s.status for s in samples] == ['labelled'] * 3 + ['partly labelled', 'unlabelled']
    assert samples[3].traces_path.name == 'p3.traces.png' and samples[3].mask_path is None
    assert samples[0].mask_path.name == 'p0.png' and samples[0].traces_path is None
    with pytest.raises(ValueError, match='^split'):
        datasets.find_dataset(root, split='train')
    # a label file whose photograph is gone is named
    _write(root / 'masks' / 'gone.traces.png', np.zeros((8, 8), np.uint8))
    with pytest.raises(ValueError, match='gone.traces.png'):
        datasets.find_dataset(root)
    # the plain layout keeps working and takes traces for traces, not for masks
    plain = tmp_path / 'plain'
    image, mask = _photo(0)
    _write(plain / 'images' / 'a.png', image)
    _write(plain / 'masks' / 'a.png', mask * 255)
    _write(plain / 'masks' / 'a.traces.png', _traces_from(mask))
    (sample,) = datasets.find_dataset(plain)
    assert datasets.dataset_layout(plain) == 'plain'
    assert sample.mask_path.name == 'a.png' and sample.traces_path.name == 'a.traces.png'


def test_targets_from_masks_and_traces_and_bad_label_files(tmp_path):
    root = _annotated(tmp_path / 'dir', n_full=1, n_partly=1, n_unlabelled=1)
    full, partly, unlabelled = datasets.find_dataset(root)
    image, mask = _photo(0)
    target = training.load_target(full, image.shape)
    assert np.array_equal(target, mask)
    _, mask1 = _photo(1)
    target = training.load_target(partly, mask1.shape)
    traces = _traces_from(mask1)
    assert np.array_equal(target == 1, traces == label_files.TRACE_FLOWER)
    assert np.array_equal(target == 0, traces == label_files.TRACE_BACKGROUND)
    assert np.array_equal(target == training.IGNORE, traces == label_files.TRACE_NONE)
    with pytest.raises(ValueError, match='neither a mask nor traces'):
        training.load_target(unlabelled, image.shape)
    # a traces file of another size or with other values names the file (and the photo)
    _write(partly.traces_path, np.zeros((50, 60), np.uint8))
    with pytest.raises(ValueError, match=r'p1.traces.png is 60x50 .* image .*p1.png'):
        training.load_target(partly, mask1.shape)
    _write(partly.traces_path, np.full(mask1.shape, 7, np.uint8))
    with pytest.raises(ValueError, match='holds values'):
        training.load_target(partly, mask1.shape)


def test_bad_photographs_and_labels_are_skipped_with_the_reason(tmp_path):
    root = _annotated(tmp_path / 'dir', n_full=3, n_partly=0, n_unlabelled=1)
    _write(root / 'masks' / 'p1.png', np.zeros((40, 40), np.uint8))        # wrong size
    (root / 'p2.png').write_bytes(b'\x89PNG not really')                     # unreadable
    bank = training.load_labelled_bank(datasets.find_dataset(root), scale=1.0, progress=False)
    assert len(bank) == 1 and [s.name for s in bank.samples] == ['p0']
    reasons = dict(bank.skipped)
    assert '40x40' in reasons[str(root / 'p1.png')]
    assert 'not a readable image' in reasons[str(root / 'p2.png')]
    assert 'unlabelled' in reasons[str(root / 'p3.png')]
    (root / 'p0.png').write_bytes(b'')
    with pytest.raises(ValueError, match='no usable labelled photograph'):
        training.load_labelled_bank(datasets.find_dataset(root), scale=1.0, progress=False)


def test_untraced_pixels_are_left_out_of_the_loss(tmp_path):
    """The loss of a batch of traced crops is the loss over the traced pixels alone."""
    root = _annotated(tmp_path / 'dir', n_full=0, n_partly=2, n_unlabelled=0)
    bank = training.load_labelled_bank(datasets.find_dataset(root), scale=1.0, progress=False)
    scenes = training.SceneBank.from_arrays(*zip(_photo(9)))
    index = training.portrait_index(scenes.flowers, size=48)
    batch_fn = training.mixed_batches(scenes, index, 4, 0, None, [], mix=(0, 0, 0, 1),
                                      size=48, labelled=bank, labelled_anywhere=0.5,
                                      augment=False)
    x, y = batch_fn(0)
    assert set(torch.unique(y).tolist()) == {0, 1, training.IGNORE}
    torch.manual_seed(0)
    model = network.build_flower_net(pretrained_encoder=False)
    with torch.no_grad():
        logits = training.train_mode(model)(x)
    losses = training.run_phase('t', model, training.make_optimizer(model, 1e-3, 0.0),
                                lambda step: (x, y), 1, 1e-3, tmp_path / 'c.ckpt',
                                training.Logger(tmp_path, echo=False), progress=False)
    traced = y != training.IGNORE
    per_pixel = torch.nn.functional.cross_entropy(logits, torch.where(traced, y, 0),
                                                  reduction='none')
    assert losses[0] == pytest.approx(float(per_pixel[traced].mean()), rel=1e-4)
    # had the untraced pixels been called background, the loss would differ
    assert float(per_pixel.mean()) != pytest.approx(losses[0], rel=1e-3)


def test_few_shot_run_writes_weights_the_pipeline_loads_and_a_model_card(
        tmp_path, usda_masks, negatives, init_weights):
    root = _annotated(tmp_path / 'dir', n_full=3, n_partly=1, n_unlabelled=1)
    cfg = _config(tmp_path, init_weights, negatives=str(negatives))
    card = training.finetune_few_shot(datasets.find_dataset(root), cfg, scale=1.0,
                                      check_runs=2, holdout=1,
                                      final_path=tmp_path / 'out' / 'orchard.pt')
    assert card['steps'] == 2 and card['steps_done'] == 2
    assert [p['status'] for p in card['photos']] == ['labelled'] * 3 + ['partly labelled']
    assert card['skipped'][0]['path'].endswith('p4.png')
    assert card['base_weights']['path'] == str(init_weights)
    assert card['base_weights']['recipe'] == 'test start'
    # two leave-one-out runs held out the two first fully labelled photographs
    assert [c['held_out'] for c in card['checks']] == [['p0'], ['p1']]
    for key in ('f1_before', 'f1_after'):
        assert set(card['check'][key]) == {'cnn', 'rgr'}
        assert all(0.0 <= v <= 1.0 for v in card['check'][key].values())
    assert card['calibration']['images'] == 3             # the real tiles, as in the recipe
    for weights in (tmp_path / 'run' / 'flower_net.pt', tmp_path / 'out' / 'orchard.pt'):
        json_card, md_card = training.card_paths(weights)
        assert json.loads(json_card.read_text())['weights_sha256'] == card['weights_sha256']
        assert 'Held-out check' in md_card.read_text()
        model = network.load_flower_net(weights)
        assert model.training_info['few_shot']['steps_done'] == 2
        segmenter = FlowerSegmenter.from_model_file(weights, config=PipelineConfig(scale=1.0))
        result = segmenter.segment(_photo(0)[0])
        assert result.mask.shape == (96, 128)
    # fine-tuning moved the weights away from the start
    start = network.load_flower_net(init_weights).state_dict()
    moved = network.load_flower_net(tmp_path / 'out' / 'orchard.pt').state_dict()
    assert any(not torch.allclose(moved[k].float(), start[k].float()) for k in start
               if start[k].is_floating_point() and k.startswith('classifier'))


def test_minutes_budget_stops_cleanly_and_still_writes_weights(
        tmp_path, usda_masks, init_weights):
    root = _annotated(tmp_path / 'dir', n_full=2, n_partly=0, n_unlabelled=0)
    cfg = _config(tmp_path, init_weights, finetune_steps=500)
    card = training.finetune_few_shot(datasets.find_dataset(root), cfg, scale=1.0,
                                      minutes=0.01, check_runs=1)
    assert card['steps'] == 100                 # the floor of a budgeted schedule
    assert 1 <= card['steps_done'] < 100 and card['stopped_early'] == card['steps_done']
    assert card['minutes_budget'] == 0.01 and len(card['checks']) == 1
    assert network.load_flower_net(tmp_path / 'run' / 'flower_net.pt').training_info[
        'few_shot']['stopped_early'] == card['steps_done']


def test_holdout_folds():
    assert training.holdout_folds([3, 1, 2], 1, 1) == [[3]]
    assert training.holdout_folds(list(range(5)), 9, 2) == [[0, 1], [2, 3]]
    assert training.holdout_folds([0], 1, 1) == [] and training.holdout_folds([0, 1], 0, 1) == []
    with pytest.raises(ValueError, match='holdout'):
        training.holdout_folds([0, 1], 1, 0)


def test_train_cli_on_an_annotated_folder_and_bad_input(tmp_path, usda_masks, init_weights,
                                                        capsys):
    root = _annotated(tmp_path / 'dir', n_full=2, n_partly=0, n_unlabelled=0)
    common = ['train', '--data', str(root), '--init', str(init_weights), '--steps', '1',
              '--batch-size', '2', '--finetune-scenes', '1', '--scene-size', '64', '96',
              '--scale', '1.0', '--negatives', 'none', '--cutouts', 'none', '--threads', '2',
              '--no-progress', '--check-runs', '0']
    assert main(common + ['--out', str(tmp_path / 'run'), '--small-blossom-weight', '3',
                          '--output', str(tmp_path / 'w.pt')]) == 0
    out = capsys.readouterr().out                  # the log lines, then the summary
    printed = json.loads(out[out.index('\n{\n') + 1:])
    assert 'wrote' in out
    assert printed['steps_done'] == 1 and printed['check'] is None
    tuned = network.load_flower_net(tmp_path / 'w.pt')
    assert tuned.num_classes == 2
    assert tuned.training_info['few_shot']['small_blossom_weight'] == 3.0
    assert training.card_paths(tmp_path / 'w.pt')[0].is_file()
    for i in range(2):                                      # nothing usable left
        _write(root / 'masks' / f'p{i}.png', np.zeros((10, 10), np.uint8))
    assert main(common + ['--out', str(tmp_path / 'run2')]) == 2
    err = capsys.readouterr().err
    assert 'no usable labelled photograph' in err and '10x10' in err


def test_evaluate_before_after_on_the_labelled_photographs(tmp_path, usda_masks, init_weights,
                                                           capsys):
    root = _annotated(tmp_path / 'dir', n_full=2, n_partly=1, n_unlabelled=1)
    cfg = _config(tmp_path, init_weights, finetune_steps=3)
    training.finetune_few_shot(datasets.find_dataset(root), cfg, scale=1.0, check_runs=0,
                               final_path=tmp_path / 'tuned.pt')
    out = tmp_path / 'eval'
    common = ['evaluate', '--data', str(root), '--scale', '1.0', '--no-progress',
              '--sweep', '0.2', '0.5', '-o', str(out)]
    assert main(common + ['--model', str(tmp_path / 'tuned.pt')]) == 0
    table = capsys.readouterr().out
    assert 'CNN + RGR: before' in table and 'CNN + RGR: after' in table
    results = json.loads((out / 'results.json').read_text())
    # the baseline is the weights the model was fine-tuned from (its model card)
    assert results['weights'] == {'before': str(init_weights), 'after': str(tmp_path / 'tuned.pt')}
    assert results['taus'] == [0.2, 0.3, 0.5]
    for name in ('before', 'after'):
        photos = results['models'][name]['photos']
        assert [p['name'] for p in photos] == ['p0', 'p1', 'p2']     # p3 is unlabelled
        assert photos[2]['status'] == 'partly labelled' and photos[2]['labelled_fraction'] < 1
        for key in ('cnn', 'rgr'):
            assert set(results['models'][name][key]) == {'0.2', '0.3', '0.5'}
    # the sums of the per-photograph confusions are the table's figures
    tp = sum(p['rgr@0.3']['tp'] for p in results['models']['after']['photos'])
    fp = sum(p['rgr@0.3']['fp'] for p in results['models']['after']['photos'])
    fn = sum(p['rgr@0.3']['fn'] for p in results['models']['after']['photos'])
    f1 = results['models']['after']['rgr']['0.3']['f1']
    assert f1 == pytest.approx(2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 1.0)
    assert results['trained_on_scored'] == ['p0', 'p1', 'p2']
    report = (out / 'report.md').read_text()
    assert 'not held-out' in report and 'Best τ0' in report
    assert (out / 'tau0_sweep.csv').read_text().count('\n') == 1 + 2 * 2 * 3
    # an explicit baseline; bad input gets a clear message and exit status 2
    assert main(common + ['--model', str(tmp_path / 'tuned.pt'), '--baseline',
                          str(tmp_path / 'tuned.pt')]) == 0
    assert list(json.loads((out / 'results.json').read_text())['models']) == ['model']
    capsys.readouterr()
    assert main(common + ['--model', str(tmp_path / 'missing.pt')]) == 2
    assert 'missing.pt' in capsys.readouterr().err
    assert main(['evaluate', '--baseline', str(init_weights), '-o', str(out)]) == 2
    assert '--data' in capsys.readouterr().err
