"""Tests of the training recipe: portraits, schedule, training steps, checkpoints, resume."""

import cv2
from flower_seg_ros.core import network, training
import numpy as np
import pytest
import torch
from training_harness import photo

torch.set_num_threads(2)


def _toy_scene(seed, shape=(90, 120)):
    """Return an image with four bright discs (flowers) on a green background, and its mask."""
    return photo(seed, shape, discs=4, radius=7)


def test_poly_lr_matches_paper_formula():
    assert training.poly_lr(1e-4, 0, 10000) == pytest.approx(1e-4)
    assert training.poly_lr(1e-4, 5000, 10000) == pytest.approx(1e-4 * 0.5 ** 0.9)
    assert training.poly_lr(1e-4, 10000, 10000) == 0.0
    with pytest.raises(ValueError, match='^total'):
        training.poly_lr(1e-4, 0, 0)


def test_portrait_index_tiles_scales_and_mirrors_flower_portraits():
    mask = np.zeros((400, 700), np.uint8)
    mask[10:30, 10:30] = 1          # flowers only in the top-left corner
    index = training.portrait_index([mask], scales=(0.5, 1.0), size=321)
    # scale 0.5: 200×350 -> 1×2 tiles; scale 1.0: 400×700 -> 2×3 tiles
    plain = index[index[:, 4] == 0]
    assert len(plain[plain[:, 1] == 0]) == 2 and len(plain[plain[:, 1] == 1]) == 6
    flower = plain[plain[:, 5] == 1]
    assert {(int(r[1]), int(r[2]), int(r[3])) for r in flower} == {(0, 0, 0), (1, 0, 0)}
    # each flower portrait is also listed mirrored horizontally and vertically
    assert len(index) == len(plain) + 2 * len(flower)
    assert sorted(index[index[:, 5] == 1][:, 4].tolist()) == [0, 0, 1, 1, 2, 2]
    assert plain[:, 2].max() == 400 - 321 and plain[:, 3].max() == 700 - 321


def test_extract_portrait_scale_flip_and_padding():
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (50, 60, 3), dtype=np.uint8)
    target = (rng.random((50, 60)) > 0.5).astype(np.uint8)
    img, tgt = training.extract_portrait(image, target, 1.0, 5, 7, size=20)
    np.testing.assert_array_equal(img, image[5:25, 7:27])
    np.testing.assert_array_equal(tgt, target[5:25, 7:27])
    img_h, _ = training.extract_portrait(image, target, 1.0, 5, 7, size=20, flip=1)
    np.testing.assert_array_equal(img_h, image[5:25, 7:27][:, ::-1])
    img_v, tgt_v = training.extract_portrait(image, target, 1.0, 5, 7, size=20, flip=2)
    np.testing.assert_array_equal(tgt_v, target[5:25, 7:27][::-1])
    big, big_t = training.extract_portrait(image, target, 1.5, 0, 0, size=101)
    assert big.shape == (101, 101, 3) and big_t.shape == (101, 101)
    assert set(np.unique(big_t).tolist()) <= {0, 1}
    small, _ = training.extract_portrait(image, target, 0.5, 0, 0, size=20)
    assert small.shape == (20, 20, 3)


def test_augmentation_keeps_shape_and_is_seeded():
    image, mask = _toy_scene(0)
    a = training.augment_photometric(image, mask > 0, np.random.default_rng(5))
    b = training.augment_photometric(image, mask > 0, np.random.default_rng(5))
    c = training.augment_photometric(image, mask > 0, np.random.default_rng(6))
    assert a.shape == image.shape and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def _tiny_setup(seed=0, steps=6):
    scenes = [_toy_scene(i) for i in range(3)]
    bank = training.SceneBank.from_arrays([s[0] for s in scenes], [s[1] for s in scenes])
    index = training.portrait_index(bank.flowers, scales=(1.0,), size=65)
    batch_fn = training.portrait_batches(bank, index, 4, seed, augment=False, scales=(1.0,),
                                         size=65)
    torch.manual_seed(seed)
    model = network.build_flower_net(num_classes=2)
    opt = training.make_optimizer(model, 1e-3, 0.0)
    return model, opt, batch_fn


def test_training_steps_reduce_loss_on_fixed_batch(tmp_path):
    model, opt, batch_fn = _tiny_setup()
    fixed = batch_fn(0)
    logger = training.Logger(tmp_path, echo=False)
    losses = training.run_phase('t', model, opt, lambda step: fixed, 12, 2e-3,
                                tmp_path / 'c.ckpt', logger, progress=False)
    assert len(losses) == 12
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:2])
    # frozen stem and blocks did not move; encoder BN statistics stay ImageNet's
    ref = network.build_flower_net(num_classes=2).state_dict()
    now = model.state_dict()
    assert torch.equal(now['encoder._conv_stem.weight'], ref['encoder._conv_stem.weight'])
    assert torch.equal(now['encoder._blocks.2._project_conv.weight'],
                       ref['encoder._blocks.2._project_conv.weight'])
    assert torch.equal(now['encoder._blocks.10._bn1.running_mean'],
                       ref['encoder._blocks.10._bn1.running_mean'])
    assert not torch.equal(now['encoder._blocks.10._project_conv.weight'],
                           ref['encoder._blocks.10._project_conv.weight'])


def test_blossom_size_weights_give_small_blossoms_a_share_by_diameter():
    y = np.zeros((2, 120, 120), np.int64)
    y[0, 10:20, 10:20] = 1       # 10 x 10 px: area 100
    y[0, 50:110, 50:110] = 1     # 60 x 60 px: larger than a 40 px disc
    y[0, 0, 119] = training.IGNORE
    y[1, 30:32, 30:32] = 1       # 4 px: the weight is clipped
    w = training.blossom_size_weights(y, 4.0)
    assert w.shape == y.shape and w.dtype == np.float32
    reference = np.pi * 20.0 ** 2
    np.testing.assert_allclose(w[0, 10:20, 10:20], np.sqrt(reference / 100.0), rtol=1e-6)
    assert (w[0, 50:110, 50:110] == 1).all()
    assert (w[1, 30:32, 30:32] == 4).all()
    # background and ignored pixels keep their weight
    assert w[0, 0, 0] == 1 and w[0, 0, 119] == 1 and w[1, 0, 0] == 1
    # the small blossom's share of the loss grows with its diameter, not its area
    assert w[0, 10:20, 10:20].sum() == pytest.approx(np.sqrt(100.0 * reference), rel=1e-6)
    assert (training.blossom_size_weights(y, 1.0) == 1).all()
    as_tensor = training.blossom_size_weights(torch.from_numpy(y), 4.0)
    assert torch.is_tensor(as_tensor) and np.array_equal(as_tensor.numpy(), w)
    with pytest.raises(ValueError, match='max_weight'):
        training.blossom_size_weights(y, 0.5)
    with pytest.raises(ValueError, match='targets'):
        training.blossom_size_weights(y[0], 4.0)


def test_size_balanced_loss_is_the_weighted_mean_of_the_pixel_losses(tmp_path):
    model, _, batch_fn = _tiny_setup()
    x, y = batch_fn(0)
    y = y.clone()
    y[:, :3] = training.IGNORE              # ignored pixels stay out of the loss
    training.train_mode(model)
    with torch.no_grad():
        pixel = torch.nn.functional.cross_entropy(model(x), y, ignore_index=training.IGNORE,
                                                  reduction='none')
    w = training.blossom_size_weights(y, 3.0) * (y != training.IGNORE)
    assert (w > 1).any()
    expected = float((pixel * w).sum() / w.sum())
    plain = float(pixel.sum() / (y != training.IGNORE).sum())
    opt = training.make_optimizer(model, 1e-3, 0.0)
    logger = training.Logger(tmp_path, echo=False)
    (loss,) = training.run_phase('w', model, opt, lambda step: (x, y), 1, 1e-3,
                                 tmp_path / 'w.ckpt', logger, progress=False,
                                 small_blossom_weight=3.0)
    assert loss == pytest.approx(expected, rel=1e-4)
    assert abs(loss - plain) > 1e-3 * plain
    with pytest.raises(ValueError, match='max_weight'):     # not silently off
        training.run_phase('v', model, opt, lambda step: (x, y), 1, 1e-3,
                           tmp_path / 'v.ckpt', logger, progress=False,
                           small_blossom_weight=0.5)


def test_checkpoint_and_resume_continue_the_schedule(tmp_path):
    logger = training.Logger(tmp_path, echo=False)
    model, opt, batch_fn = _tiny_setup()
    full = training.run_phase('p', model, opt, batch_fn, 4, 1e-3, tmp_path / 'full.ckpt',
                              logger, checkpoint_every=2, progress=False)
    model_a, opt_a, batch_fn = _tiny_setup()
    first = training.run_phase('p', model_a, opt_a, batch_fn, 4, 1e-3, tmp_path / 'r.ckpt',
                               logger, checkpoint_every=2, stop_at=2, progress=False)
    assert len(first) == 2
    ckpt = torch.load(tmp_path / 'r.ckpt', weights_only=True)
    assert ckpt['step'] == 2 and ckpt['steps'] == 4
    model_b, opt_b, batch_fn = _tiny_setup()   # a fresh process would start like this
    seen = []
    resumed = training.run_phase('p', model_b, opt_b, batch_fn, 4, 1e-3, tmp_path / 'r.ckpt',
                                 logger, checkpoint_every=2, progress=False,
                                 on_step=lambda step, m: seen.append(step))
    assert len(resumed) == 4
    # the checkpoint's step gets its on_step again (the stopped run may not have reached it)
    assert seen == [2, 3, 4]
    np.testing.assert_allclose(resumed, full, rtol=1e-4, atol=1e-5)
    # the learning rate continued the polynomial schedule (step 3 of 4)
    assert opt_b.param_groups[1]['lr'] == pytest.approx(training.poly_lr(1e-3, 3, 4))
    for k, v in model.state_dict().items():
        if v.is_floating_point():
            assert torch.allclose(v, model_b.state_dict()[k], atol=1e-5), k
    with pytest.raises(ValueError, match='^resume'):
        training.run_phase('other', model_b, opt_b, batch_fn, 4, 1e-3, tmp_path / 'r.ckpt',
                           logger, progress=False)


def test_fresh_head_differs_only_in_classifier():
    names = ('sky', 'leaf', 'branch', 'ground', 'panel', 'flower', 'bud')
    net = network.build_flower_net(7, class_names=names, pretrained_encoder=False)
    two = network.surgery(net, training.SURGERY_KEEP)
    fresh = training.fresh_head(two, 0)
    a, b = two.state_dict(), fresh.state_dict()
    for k in a:
        assert torch.equal(a[k], b[k]) == (not k.startswith('classifier.')), k


def test_few_shot_on_plain_folders(tmp_path):
    """The images/ + masks/ layout still trains (now through the few-shot machinery)."""
    root = tmp_path / 'data'
    (root / 'images').mkdir(parents=True)
    (root / 'masks').mkdir()
    (tmp_path / 'usda').mkdir()
    for i in range(2):
        image, mask = _toy_scene(10 + i)
        cv2.imwrite(str(root / 'images' / f'im{i}.png'), image[..., ::-1])
        cv2.imwrite(str(root / 'masks' / f'im{i}.png'), mask * 255)
        cv2.imwrite(str(tmp_path / 'usda' / f'{i}.png'), cv2.resize(mask * 255, (96, 64)))
    init = network.save_flower_net(network.build_flower_net(), tmp_path / 'init.pt')
    from flower_seg_ros.core.datasets import find_dataset
    samples = find_dataset(root)
    cfg = training.few_shot_config(
        out_dir=str(tmp_path / 'run'), init=str(init), finetune_steps=2, batch_size=2,
        finetune_scenes=1, scene_shape=(64, 96), portrait_size=65, render_workers=1,
        usda_masks=str(tmp_path / 'usda'), negatives='none', cutouts='none', progress=False)
    card = training.finetune_few_shot(samples, cfg, scale=1.0, check_runs=0)
    assert len(card['photos']) == 2 and card['steps_done'] == 2
    model = network.load_flower_net(tmp_path / 'run' / 'flower_net.pt')
    assert model.training_info['few_shot']['steps'] == 2
    bad = training.few_shot_config(**{**cfg.__dict__, 'out_dir': str(tmp_path / 'run2'),
                                      'init': str(tmp_path / 'missing.pt')})
    with pytest.raises(network.ModelFileError, match='missing.pt'):
        training.finetune_few_shot(samples, bad, scale=1.0)


def test_recipe_end_to_end_tiny(tmp_path):
    """Pretrain -> surgery -> fine-tune -> fresh-head comparison on tiny synthetic scenes."""
    cfg = training.RecipeConfig(
        out_dir=str(tmp_path / 'run'), batch_size=2, pretrain_scenes=2, pretrain_steps=2,
        pretrain_crop=65, finetune_scenes=2, finetune_steps=3, compare_steps=2, val_scenes=1,
        eval_every=100, checkpoint_every=1, scene_shape=(64, 96), portrait_size=65,
        val_shape=(64, 96), render_workers=1, threads=2, progress=False, negatives='none')
    report = training.run_recipe(cfg, final_path=tmp_path / 'final.pt')
    model = network.load_flower_net(tmp_path / 'final.pt')
    assert model.num_classes == 2
    assert model.training_info['finetune_steps'] == 3
    pre = network.load_flower_net(tmp_path / 'run' / 'pretrain.pt')
    from flower_seg_ros.core.synthetic import SCENE_CLASSES
    assert pre.class_names == tuple(SCENE_CLASSES)
    assert len(report['pretrain']['losses_every_10']) == 1
    assert set(report['final_eval']) == {'AppleA', 'Peach'}
    assert report['compare']['steps'] == 2
    assert 'eval' in report['compare']['surgery'] and 'eval' in report['compare']['fresh']
    # a second call resumes from the finished files without training again
    again = training.run_recipe(cfg)
    assert again['finetune'] == report['finetune']


def test_recipe_continues_from_two_branch_weights(tmp_path):
    """--init: fine-tuning continues from given weights; no pretraining, no comparison."""
    init = network.save_flower_net(network.build_flower_net(), tmp_path / 'init.pt',
                                   training={'recipe': 'earlier run'})
    start = network.load_flower_net(init).state_dict()
    cfg = training.RecipeConfig(
        out_dir=str(tmp_path / 'run'), batch_size=2, finetune_scenes=2, finetune_steps=2,
        compare_steps=1, val_scenes=1, eval_every=100, checkpoint_every=1,
        scene_shape=(64, 96), portrait_size=65, val_shape=(64, 96), render_workers=1,
        threads=2, progress=False, init=str(init), negatives='none', small_blossom_weight=3.0)
    report = training.run_recipe(cfg)
    run = tmp_path / 'run'
    assert not (run / 'pretrain.pt').exists() and not (run / 'cache' / 'pretrain').exists()
    assert 'fresh' not in report['compare'] and 'pretrain' not in report
    model = network.load_flower_net(run / 'flower_net.pt')
    info = model.training_info
    assert info['continued_from']['training'] == {'recipe': 'earlier run'}
    assert info['finetune_steps_done'] == 2
    assert info['small_blossom_weight'] == 3.0     # the weights say how they were trained
    changed = [k for k, v in model.state_dict().items()
               if v.is_floating_point() and not torch.allclose(v.float(), start[k].float())]
    assert any(k.startswith('classifier') for k in changed)


def test_train_refuses_a_small_blossom_weight_below_one(tmp_path, capsys):
    from flower_seg_ros.cli import main
    assert main(['train', '--out', str(tmp_path / 'run'), '--small-blossom-weight', '0.5']) == 2
    assert '--small-blossom-weight: must be >= 1, got 0.5' in capsys.readouterr().err
    assert not (tmp_path / 'run').exists()


def test_recipe_refuses_multi_class_init(tmp_path):
    init = network.save_flower_net(network.build_flower_net(num_classes=7), tmp_path / 'm.pt')
    cfg = training.RecipeConfig(out_dir=str(tmp_path / 'run'), finetune_scenes=1,
                                val_scenes=1, scene_shape=(64, 96), val_shape=(64, 96),
                                render_workers=1, progress=False, init=str(init))
    with pytest.raises(ValueError, match='two-branch'):
        training.run_recipe(cfg)


def test_finetune_length_fits_the_deadline(tmp_path):
    """N comes from a timed probe: a near deadline gives the floor, a far one the cap."""
    import time
    model, _, batch_fn = _tiny_setup()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    logger = training.Logger(tmp_path, echo=False)
    cfg = training.RecipeConfig(finetune_steps=400, compare_steps=0, batch_size=4)
    val = {'AppleA': [tmp_path / 'v0']}
    steps = training._finetune_steps(cfg, tmp_path / 'none.ckpt', model, batch_fn, val,
                                     time.time() + 1.0, logger, resume=True)
    assert steps == 100
    steps = training._finetune_steps(cfg, tmp_path / 'none.ckpt', model, batch_fn, val,
                                     time.time() + 10 * 86400, logger, resume=True)
    assert steps == 400
    assert training._finetune_steps(cfg, tmp_path / 'none.ckpt', model, batch_fn, val,
                                    None, logger, resume=True) == 400
    # the probe trains a copy: the model itself is unchanged
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_random_crop_contains_the_requested_pixel():
    image = np.zeros((100, 150, 3), np.uint8)
    target = np.zeros((100, 150), np.uint8)
    target[88:93, 138:143] = 5
    rng = np.random.default_rng(0)
    for _ in range(50):
        img, tgt = training.random_crop(image, target, rng, 40, center=(90, 140))
        assert img.shape == (40, 40, 3) and tgt.shape == (40, 40)
        assert (tgt == 5).any()


def test_a_mining_round_done_before_a_stop_is_not_repeated_on_resume(tmp_path):
    """The recipe's mining hook leaves a step it has mined alone (run_phase calls it again)."""
    from types import SimpleNamespace

    from flower_seg_ros.core.training.recipe import _miner_rounds

    class Miner:
        calls, bank = [], ['tile']

        def mine(self, model, step):
            self.calls.append(step)
            return {'step': step, 'fp_fraction': 0.0, 'tiles_with_fp': 0}

        def state(self):
            return {}

    run = SimpleNamespace(report={}, out=tmp_path, resume=False, save=lambda: None,
                          logger=training.Logger(tmp_path, echo=False))
    mine = _miner_rounds(run, Miner(), None)
    mine(300, None)
    mine(300, None)                     # the resumed run's call for the checkpoint's step
    mine(600, None)
    assert Miner.calls == [300, 600] and [r['step'] for r in run.report['mining']] == [300, 600]
