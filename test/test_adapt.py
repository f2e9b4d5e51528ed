"""Zero-label adaptation: pseudo-labels on known maps, teacher views, runs, budget, the tool."""

import dataclasses
import json

import cv2
from flower_seg_ros.cli import build_parser, main
from flower_seg_ros.core import network, training
from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
from flower_seg_ros.core.training import adaptation
from flower_seg_ros.core.training import pseudo_labels as pseudo
import numpy as np
import pytest
import torch
from training_harness import photo, write

torch.set_num_threads(2)


def _scores(mean, low=None, high=None):
    mean = np.asarray(mean, np.float32)
    return pseudo.TeacherScores(mean=mean, low=mean if low is None else low,
                                high=mean if high is None else high)


def _flower_map(shape=(60, 60)):
    """Teacher scores: a sure blossom (0.9), an unsure one (0.4), sure background (0.01)."""
    fg = np.full(shape, 0.01, np.float32)
    fg[10:20, 10:20] = 0.9
    fg[40:50, 40:50] = 0.4
    return fg


def test_pseudo_labels_on_known_scores():
    params = pseudo.PseudoLabelParams(flower_keep=0.5, erode=1, margin=5)
    fg = _flower_map()
    scores = _scores(fg)
    threshold = pseudo.flower_threshold([scores], params)
    assert 0.4 < threshold <= 0.9                   # the sure half of the candidates
    image = np.zeros((60, 60, 3), np.uint8)
    labels = pseudo.pseudo_labels(image, scores, params, threshold)
    assert set(np.unique(labels)) == {0, 1, training.IGNORE}
    assert np.array_equal(labels[10:20, 10:20][1:-1, 1:-1], np.ones((8, 8)))  # eroded by 1
    assert (labels[10, 10:20] == training.IGNORE).all()       # the outline is left out
    assert (labels[40:50, 40:50] == training.IGNORE).all()    # unsure: neither class
    assert (labels[36:54, 40:50] != 0).all() and (labels[40:50, 36:54] != 0).all()  # margin
    assert (labels[0:4, 30:60] == 0).all() and labels[55, 5] == 0  # far, sure background
    # a pale pixel is never background: it may be a blossom the teacher misses
    pale = image.copy()
    pale[0:4, 30:40] = 240
    labels = pseudo.pseudo_labels(pale, scores, params, threshold)
    assert (labels[0:4, 30:40] == training.IGNORE).all() and (labels[0:4, 45:60] == 0).all()


def test_views_must_agree_for_a_label():
    params = pseudo.PseudoLabelParams(flower_keep=1.0, erode=0, margin=0)
    fg = _flower_map()
    low = fg.copy()
    low[10:15, 10:20] = 0.05                         # one view does not see that half
    high = fg.copy()
    high[0:5, 50:60] = 0.2                           # one view half-marks a corner
    labels = pseudo.pseudo_labels(np.zeros((60, 60, 3), np.uint8),
                                  _scores(fg, low, high), params, 0.35)
    assert (labels[15:20, 10:20] == 1).all() and (labels[10:15, 10:20] == training.IGNORE).all()
    assert (labels[0:5, 50:60] == training.IGNORE).all() and labels[30, 30] == 0


def test_class_balanced_threshold_follows_the_candidates():
    params = pseudo.PseudoLabelParams(flower_keep=0.25)
    ramp = np.linspace(0.0, 1.0, 101, dtype=np.float32)[None]
    threshold = pseudo.flower_threshold([_scores(ramp)], params)
    assert threshold == pytest.approx(0.825, abs=0.011)    # top quarter of 0.31..1.0
    assert pseudo.flower_threshold([_scores(np.zeros((4, 4)))], params) == 1.0
    with pytest.raises(ValueError, match='flower_keep'):
        pseudo.PseudoLabelParams(flower_keep=0.0)
    with pytest.raises(ValueError, match='background_below < near'):
        pseudo.PseudoLabelParams(background_below=0.2, near=0.1)


class _MarkBright:
    """Stand-in segmenter: flower probability = brightness of the left half's red channel."""

    def score(self, image):
        fg = image[..., 0].astype(np.float32) / 255.0
        fg[:, image.shape[1] // 2:] = 0.0

        class Maps:
            pass
        maps = Maps()
        maps.fg = fg
        return maps


def test_teacher_views_mirror_back_and_change_the_exposure():
    image = np.zeros((8, 10, 3), np.uint8)
    image[:, 1] = 200                              # bright column in the left half
    image[:, 8] = 200                              # and its mirror in the right half
    scores = pseudo.teacher_views(_MarkBright(), image, ('identity', 'mirror'))
    # the mirrored view sees column 8 in its left half; mirrored back it marks column 8
    assert scores.high[0, 1] == pytest.approx(200 / 255) and scores.high[0, 8] > 0.7
    assert scores.low[0, 1] == 0.0 and scores.mean[0, 1] == pytest.approx(100 / 255)
    dark = pseudo.teacher_views(_MarkBright(), image, ('exposure',))
    assert 0.0 < dark.mean[0, 1] < 200 / 255       # a darker copy scores lower here
    with pytest.raises(ValueError, match='views'):
        pseudo.teacher_views(_MarkBright(), image, ('sideways',))


class _MarkWide:
    """Stand-in segmenter: marks bright pixels of regions at least 5 px wide (an opening)."""

    def score(self, image):
        bright = (image[..., 0] > 100).astype(np.uint8)
        wide = cv2.dilate(cv2.erode(bright, np.ones((5, 5), np.uint8)), np.ones((5, 5), np.uint8))

        class Maps:
            pass
        maps = Maps()
        maps.fg = wide.astype(np.float32)
        return maps


def test_the_finer_view_sees_what_is_too_thin_at_the_photographs_scale():
    image = np.zeros((40, 40, 3), np.uint8)
    image[:, 10:14] = 200                          # 4 px wide: gone under a 5 px opening
    image[:, 24:34] = 200                          # 10 px wide: seen at any scale
    plain = pseudo.teacher_views(_MarkWide(), image, ('identity',))
    assert plain.high[:, 10:14].max() == 0.0 and plain.high[20, 26:32].min() == 1.0
    finer = pseudo.teacher_views(_MarkWide(), image, ('identity', 'finer'))
    assert finer.mean.shape == image.shape[:2]     # mapped back to the photograph's pixels
    assert finer.high[20, 11:13].min() > 0.9       # 6 px wide when enlarged 1.5 times
    assert finer.low[20, 11:13].max() == 0.0       # the plain view still disagrees there
    assert finer.mean[20, 26:32].min() == pytest.approx(1.0)
    assert pseudo.DEFAULT_VIEWS == ('identity', 'mirror', 'exposure')


def _recipe(tmp_path, init, negatives, **changes):
    base = {'out_dir': str(tmp_path / 'run'), 'init': str(init), 'batch_size': 4,
            'finetune_scenes': 2, 'scene_shape': (64, 96), 'portrait_size': 65,
            'render_workers': 1, 'threads': 2, 'progress': False, 'checkpoint_every': 1,
            'cutouts': 'none', 'negatives': str(negatives), 'mix': training.ADAPT_MIX}
    base.update(changes)
    return training.few_shot_config(**base)


def test_adaptation_writes_weights_the_pipeline_loads_and_a_card_and_resumes(
        tmp_path, usda_masks, negatives, init_weights):
    photos = [photo(seed)[0] for seed in range(3)]
    cfg = training.AdaptConfig(scale=1.0, minutes=0, rounds=2, steps=2,
                               labels=training.PseudoLabelParams(background_below=0.3,
                                                                 near=0.4, tau0=0.45))
    recipe = _recipe(tmp_path, init_weights, negatives)
    card = training.adapt_to_orchard(photos, tmp_path / 'run', cfg, recipe,
                                     final_path=tmp_path / 'out' / 'orchard.pt',
                                     names=['a', 'b', 'c'])
    assert card['photos'] == ['a', 'b', 'c'] and len(card['rounds']) == 2
    assert [r['steps_done'] for r in card['rounds']] == [2, 2]
    assert card['rounds'][1]['teacher'].endswith('round_0/flower_net.pt')
    assert card['base_weights']['path'] == str(init_weights)
    assert card['operating_point']['flowerless_fp_target'] == recipe.calibrate_fp
    assert card['composite_blossoms'] == 'rendered only'       # cutouts='none'
    assert 0.0 <= card['marked_before'] <= 1.0 and 0.0 <= card['marked_after'] <= 1.0
    for r in card['rounds']:
        lab = r['labels']
        assert lab['flower_fraction'] + lab['background_fraction'] + lab[
            'ignored_fraction'] == pytest.approx(1.0)
        assert r['calibration']['images'] == 3
    for weights in (tmp_path / 'run' / 'flower_net.pt', tmp_path / 'out' / 'orchard.pt'):
        json_card, md_card = training.card_paths(weights)
        assert json.loads(json_card.read_text())['weights_sha256'] == card['weights_sha256']
        assert 'Operating point' in md_card.read_text()
        model = network.load_flower_net(weights)
        assert model.training_info['adaptation']['rounds'][0]['steps_done'] == 2
        segmenter = FlowerSegmenter.from_model_file(weights, config=PipelineConfig(scale=1.0))
        assert segmenter.segment(photos[0]).mask.shape == photos[0].shape[:2]
    # a second call resumes: the labels and both rounds are reused, not redone
    log = (tmp_path / 'run' / 'train.log').read_text()
    again = training.adapt_to_orchard(photos, tmp_path / 'run', cfg, recipe)
    new_log = (tmp_path / 'run' / 'train.log').read_text()[len(log):]
    assert 'labels: reusing' in new_log and 'round_1: reusing' in new_log
    assert [r['calibration'] for r in again['rounds']] == [
        r['calibration'] for r in card['rounds']]
    # resumed with other teacher views, the first round labels the photographs again
    other = dataclasses.replace(cfg, views=('identity',), rounds=1)
    log = (tmp_path / 'run' / 'train.log').read_text()
    relabelled = training.adapt_to_orchard(photos, tmp_path / 'run', other, recipe)
    new_log = (tmp_path / 'run' / 'train.log').read_text()[len(log):]
    assert 'labels: reusing' not in new_log
    assert relabelled['rounds'][0]['labels']['views'] == ['identity']
    # the labels name the teacher that made them: round 0's is the base weights
    assert relabelled['rounds'][0]['labels']['teacher_sha256'] == network.model_file_sha256(
        init_weights)


def test_a_teacher_sure_of_nothing_trains_on_the_source_mix_alone(
        tmp_path, usda_masks, negatives, init_weights):
    labels = training.PseudoLabelParams(tau0=0.999, near=0.99, background_below=1e-9)
    cfg = training.AdaptConfig(scale=1.0, minutes=0, rounds=1, steps=1, labels=labels)
    card = training.adapt_to_orchard([photo(0)[0]], tmp_path / 'run', cfg,
                                     _recipe(tmp_path, init_weights, negatives))
    assert card['rounds'][0]['labels']['ignored_fraction'] == 1.0
    assert card['rounds'][0]['steps_done'] == 1
    assert 'sure of no pixel' in (tmp_path / 'run' / 'train.log').read_text()


def test_adaptation_refuses_no_photographs_and_a_budget_too_short(
        tmp_path, usda_masks, negatives, init_weights):
    recipe = _recipe(tmp_path, init_weights, negatives)
    with pytest.raises(ValueError, match='no photograph'):
        training.adapt_to_orchard([], tmp_path / 'run', training.AdaptConfig(), recipe)
    with pytest.raises(ValueError, match='too short'):
        training.adapt_to_orchard([photo(0)[0]], tmp_path / 'run',
                                  training.AdaptConfig(scale=1.0, minutes=0.001), recipe)
    assert not (tmp_path / 'run' / 'flower_net.pt').exists()


def test_adapt_cli_bad_input_is_named_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / 'out'
    empty = tmp_path / 'empty'
    empty.mkdir()
    assert main(['adapt', str(empty), '--out', str(out), '--no-progress']) == 2
    assert 'no readable photograph' in capsys.readouterr().err
    broken = write(tmp_path / 'photos' / 'ok.png', photo(0)[0]).with_name('broken.jpg')
    broken.write_bytes(b'not a jpeg')
    (tmp_path / 'photos' / 'ok.png').unlink()
    assert main(['adapt', str(tmp_path / 'photos'), '--out', str(out), '--no-progress']) == 2
    err = capsys.readouterr().err
    assert 'broken.jpg' in err and 'no readable photograph' in err
    assert main(['adapt', str(empty), '--out', str(out), '--max-photos', '0']) == 2
    assert '--max-photos' in capsys.readouterr().err
    assert main(['adapt', str(empty), '--out', str(out), '--max-growth', '0.5']) == 2
    assert '--max-growth' in capsys.readouterr().err
    assert main(['adapt', str(empty), '--out', str(out), '--model', str(tmp_path / 'no.pt')]) == 2
    assert 'no such file' in capsys.readouterr().err
    with pytest.raises(SystemExit) as exited:
        main(['adapt', str(empty), '--out', str(out), '--views', 'identity', 'sideways'])
    assert exited.value.code == 2 and '--views' in capsys.readouterr().err
    assert not (out / 'flower_net.pt').exists()


def test_adapt_cli_runs_the_core_defaults():
    # `flower-seg adapt` with no options is AdaptConfig(): budget, rounds, steps, views, cap
    args = build_parser().parse_args(['adapt', 'photos', '--out', 'run'])
    cfg = training.AdaptConfig()
    assert (args.minutes, args.rounds, args.steps, args.max_growth, args.scale) == (
        cfg.minutes, cfg.rounds, cfg.steps, cfg.max_growth, None)
    assert tuple(args.views) == cfg.views


def test_adapt_cli_on_a_bag_needs_its_camera_topic(tmp_path, capsys):
    import bag_harness

    bag = bag_harness.record(tmp_path / 'drive', [photo(0)[0], photo(1)[0]])
    assert main(['adapt', str(bag), '--out', str(tmp_path / 'out')]) == 2
    assert '--topic' in capsys.readouterr().err
    assert main(['adapt', str(bag), '--out', str(tmp_path / 'out'), '--topic', '/nothing',
                 '--no-progress']) == 2
    assert '/nothing' in capsys.readouterr().err
    from flower_seg_ros.tools.adapt import photos_from_bags
    names, images = photos_from_bags([bag], bag_harness.TOPIC, 1)
    assert len(images) == 1 and images[0].shape == (96, 128, 3) and '@' in names[0]
    names, images = photos_from_bags([bag], bag_harness.TOPIC, 5)
    assert len(images) == 2
    assert not (tmp_path / 'out' / 'flower_net.pt').exists()


def test_the_marked_share_is_capped_by_lowering_the_flower_bias(init_weights):
    model = network.load_flower_net(init_weights)
    images = [photo(seed)[0] for seed in range(2)]
    free = adaptation.cap_marked_share(model, images, 1.0, 0.3)      # no cap: nothing moves
    assert free['shift'] == 0.0 and free['after'] == free['before']
    if free['before'] == 0.0:
        pytest.skip('the initial weights mark nothing here')
    bias = float(model.classifier.bias[1].detach())
    capped = adaptation.cap_marked_share(model, images, free['before'] / 2, 0.3)
    assert capped['shift'] < 0.0
    after = float(model.classifier.bias[1].detach())
    assert after == pytest.approx(bias + capped['shift'], abs=1e-2)
    assert capped['after'] <= free['before'] / 2 + 1e-3
    assert adaptation._marked_fraction(model, images, 0.3) == pytest.approx(
        capped['after'], abs=0.02)


def test_the_user_is_told_when_the_cap_held_a_student_back():
    held = {'share': 0.10, 'before': 0.25, 'after': 0.10, 'shift': -1.7}
    note = adaptation.cap_note(held, 5.0)
    assert '25.00 %' in note and '10.00 %' in note and '-1.70' in note and '5 x' in note
    assert '--max-growth' in note
    assert adaptation.cap_note({'share': 0.10, 'before': 0.05, 'after': 0.05, 'shift': 0.0},
                               5.0) == ''
