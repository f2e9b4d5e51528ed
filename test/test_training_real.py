"""Real data in the training recipe: loading, cut-outs, compositing, mixed batches, mining."""

import json

import cv2
from flower_seg_ros.core import label_files, network, training
from flower_seg_ros.core.training import compositing
import numpy as np
from PIL import Image
import pytest
import torch


def _write_rgb(path, image):
    assert cv2.imwrite(str(path), np.ascontiguousarray(image[..., ::-1]))
    return path


def _canopy_and_sky(shape=(120, 160)):
    """Left half dark green canopy with texture, right half bright blue sky."""
    rng = np.random.default_rng(1)
    tile = np.empty(shape + (3,), np.uint8)
    h, w = shape
    tile[:, :w // 2] = (40, 90, 35)
    tile[:, :w // 2] += rng.integers(0, 25, (h, w // 2, 1), dtype=np.uint8)
    tile[:, w // 2:] = (140, 190, 250)
    return tile


def _bad_files(folder):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / 'corrupt.jpg').write_bytes(b'\xff\xd8\xff\xe0 not really a jpeg')
    Image.fromarray(np.full((80, 80), 128, np.uint8), 'L').save(folder / 'grey.png')
    Image.new('CMYK', (80, 80), (10, 20, 30, 0)).save(folder / 'cmyk.jpg')
    _write_rgb(folder / 'tiny.png', np.zeros((20, 30, 3), np.uint8))
    good = _write_rgb(folder / 'good.png', np.full((70, 90, 3), 90, np.uint8))
    data = (folder / 'good.png').read_bytes()
    (folder / 'truncated.png').write_bytes(data[:len(data) // 2])
    return good


def test_load_photo_refuses_what_cannot_serve_with_the_reason(tmp_path):
    good = _bad_files(tmp_path)
    assert label_files.load_photo(good).shape == (70, 90, 3)
    for name, reason in (('corrupt.jpg', 'not a readable image'), ('grey.png', 'grey-scale'),
                         ('cmyk.jpg', 'CMYK'), ('tiny.png', 'smaller than 64'),
                         ('truncated.png', 'not a readable image')):
        with pytest.raises(ValueError, match=reason) as info:
            label_files.load_photo(tmp_path / name)
        assert name in str(info.value)


def test_negative_bank_loads_sources_and_lists_skipped_files(tmp_path):
    root = tmp_path / 'negatives'
    _bad_files(root / 'pear')
    (root / 'apple').mkdir()
    for i in range(3):
        _write_rgb(root / 'apple' / f'a{i}.png', np.full((64, 64, 3), 30 * i, np.uint8))
    bank = training.NegativeBank.load(root)
    assert len(bank) == 4 and bank.source_names() == ['apple', 'pear']
    assert bank.sources.count('pear') == 1
    skipped = {p.split('/')[-1] for p, _ in bank.skipped}
    assert skipped == {'corrupt.jpg', 'grey.png', 'cmyk.jpg', 'tiny.png', 'truncated.png'}
    first = training.NegativeBank.load(root, limit=1)     # the first file of each source
    assert first.sources == ['apple'] and first.skipped[0][0].endswith('cmyk.jpg')
    with pytest.raises(ValueError, match='not a folder'):
        training.NegativeBank.load(tmp_path / 'missing')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(ValueError, match='no images'):
        training.NegativeBank.load(tmp_path / 'empty')


def _via(path, regions):
    meta = {}
    for name, polys in regions.items():
        meta[name] = {'filename': name, 'size': 1, 'regions': [
            {'shape_attributes': {'name': 'polygon', 'all_points_x': [p[0] for p in poly],
                                  'all_points_y': [p[1] for p in poly]},
             'region_attributes': {'type': 'Blossom'}} for poly in polys]}
    path.write_text(json.dumps({'_via_img_metadata': meta}))


def test_fruitcount_cutouts_follow_the_polygons_of_the_training_file_only(tmp_path):
    image = np.full((100, 100, 3), (40, 100, 40), np.uint8)
    image[20:40, 30:50] = 250
    _write_rgb(tmp_path / 'a.png', image)
    _write_rgb(tmp_path / 'b.png', image)
    square = [(30, 20), (49, 20), (49, 39), (30, 39)]
    _via(tmp_path / 'via_train.json', {'a.png': [square]})
    _via(tmp_path / 'via_val.json', {'b.png': [square, square]})
    cutouts, skipped = training.fruitcount_cutouts(tmp_path)
    assert len(cutouts) == 1 and not skipped and cutouts[0].origin == 'a.png#0'
    cut = cutouts[0]
    assert cut.rgb.shape[:2] == cut.alpha.shape
    assert cut.diameter == pytest.approx(2 * np.sqrt(400 / np.pi), rel=0.1)
    assert cut.rgb[cut.alpha > 0.9].min() == 250          # the opaque part is the blossom
    with pytest.raises(ValueError, match='not found'):
        training.fruitcount_cutouts(tmp_path, via_names=('via_missing.json',))


def test_synthetic_cutouts_take_the_flower_components():
    image = np.zeros((60, 60, 3), np.uint8)
    mask = np.zeros((60, 60), np.uint8)
    mask[5:15, 5:15] = 1           # a blossom
    mask[40, 40] = 1               # below min_area: not a blossom
    cuts = training.synthetic_cutouts([image], [mask], np.random.default_rng(0))
    assert len(cuts) == 1 and (cuts[0].alpha > 0.5).sum() == pytest.approx(100, abs=12)


def test_tile_statistics_on_known_tiles():
    flat = np.full((50, 50, 3), (100, 100, 100), np.uint8)
    stats = compositing.tile_statistics(flat)
    assert stats['luminance'] == pytest.approx(100 / 255, abs=1e-3)
    assert stats['noise'] == 0.0 and stats['sharpness'] == 0.0
    np.testing.assert_allclose(stats['channel_gain'], 1.0, atol=1e-5)
    warm = compositing.tile_statistics(np.full((50, 50, 3), (150, 100, 50), np.uint8))
    assert warm['channel_gain'][0] > 1.0 > warm['channel_gain'][2]
    noisy = np.clip(100 + np.random.default_rng(0).normal(0, 10, (200, 200, 3)), 0, 255)
    assert compositing.tile_statistics(noisy.astype(np.uint8))['noise'] > 0.02


def test_placement_map_excludes_the_sky():
    canopy = compositing.placement_map(_canopy_and_sky())
    assert canopy[:, :70].all() and not canopy[:, 90:].any()


def test_composites_go_onto_the_canopy_and_leave_the_rest_untouched():
    tile = _canopy_and_sky()
    cut = training.Cutout(np.full((21, 21, 3), 245, np.uint8),
                          cv2.GaussianBlur(cv2.circle(np.zeros((21, 21), np.float32), (10, 10),
                                                      8, 1.0, -1), (0, 0), 0.8))
    in_canopy = total = 0
    for seed in range(20):
        image, mask = training.composite_blossoms(tile, [cut], np.random.default_rng(seed),
                                                  diameter=(8.0, 16.0))
        assert image.shape == tile.shape and image.dtype == np.uint8
        assert set(np.unique(mask)) <= {0, 1}
        in_canopy += int(mask[:, :80].sum())
        total += int(mask.sum())
        near = cv2.dilate(mask, np.ones((25, 25), np.uint8)) > 0
        assert np.array_equal(image[~near], tile[~near])       # nothing else changes
        assert image[mask > 0].mean() > tile[mask > 0].mean()  # bright petals were pasted
    assert total > 0 and in_canopy / total > 0.75
    with pytest.raises(ValueError, match='at least one'):
        training.composite_blossoms(tile, [], np.random.default_rng(0))


def test_pasted_blossoms_follow_the_light_of_the_tile():
    cut = training.Cutout(np.full((15, 15, 3), 240, np.uint8), np.ones((15, 15), np.float32))
    means = []
    for level in (60, 230):
        tile = np.full((80, 80, 3), level, np.uint8)
        canvas = tile.astype(np.float32) / 255.0
        mask = np.zeros((80, 80), np.uint8)
        assert compositing.paste(canvas, mask, cut, (40, 40), 15.0, 0.0,
                                 compositing.tile_statistics(tile), np.random.default_rng(3))
        means.append(canvas[mask > 0].mean())
    assert means[0] < 0.8 * means[1]                # a dim tile gets a dimmer blossom


def _pasted_means(look, seeds=range(6)):
    cut = training.Cutout(np.full((15, 15, 3), 230, np.uint8), np.ones((15, 15), np.float32))
    tile = np.full((80, 80, 3), 120, np.uint8)
    means, clipped = [], []
    for seed in seeds:
        canvas = tile.astype(np.float32) / 255.0
        mask = np.zeros((80, 80), np.uint8)
        assert compositing.paste(canvas, mask, cut, (40, 40), 15.0, 0.0,
                                 compositing.tile_statistics(tile), np.random.default_rng(seed),
                                 look=look)
        means.append(canvas[mask > 0].mean())
        clipped.append(np.mean(canvas[mask > 0] >= 0.999))
    return float(np.mean(means)), float(np.mean(clipped))


def test_sunlit_blossoms_are_brighter_and_clip_backlit_ones_are_dimmer():
    diffuse, diffuse_clipped = _pasted_means('diffuse')
    sunlit, sunlit_clipped = _pasted_means('sunlit')
    backlit, _ = _pasted_means('backlit')
    assert backlit < diffuse < sunlit
    assert diffuse_clipped < 0.05 < sunlit_clipped        # the sun's highlights clip to white
    with pytest.raises(ValueError, match='look'):
        _pasted_means('noon')


def test_sky_clusters_put_blossoms_in_front_of_the_sky():
    tile = _canopy_and_sky()
    cut = training.Cutout(np.full((21, 21, 3), 245, np.uint8), np.ones((21, 21), np.float32))
    in_sky = total = 0
    for seed in range(20):
        _, mask = training.composite_blossoms(tile, [cut], np.random.default_rng(seed),
                                              diameter=(8.0, 12.0), sky_clusters=1.0,
                                              looks=(0.0, 1.0, 0.0))
        in_sky += int(mask[:, 90:].sum())
        total += int(mask.sum())
    assert total > 0 and in_sky / total > 0.6
    with pytest.raises(ValueError, match='looks'):
        training.composite_blossoms(tile, [cut], np.random.default_rng(0), looks=(1.0, 0.0))
    with pytest.raises(ValueError, match='sky_clusters'):
        training.composite_blossoms(tile, [cut], np.random.default_rng(0), sky_clusters=2.0)


def test_sunlit_flowers_brighten_only_the_flowers_and_never_overflow():
    from flower_seg_ros.core.training.augmentation import sunlit_flowers
    img = np.full((40, 40, 3), 0.7, np.float32)
    mask = np.zeros((40, 40), bool)
    mask[10:30, 10:30] = True
    out = sunlit_flowers(img, mask, np.random.default_rng(0))
    assert out.max() <= 1.0
    assert out[15:25, 15:25, 0].min() > 0.79                 # the petals, brighter
    np.testing.assert_array_equal(out[:5], img[:5])         # the rest untouched


def test_white_balance_turns_grey_warm_or_cool_and_never_overflows():
    from flower_seg_ros.core.training.augmentation import white_balance
    grey = np.full((8, 8, 3), 0.5, np.float32)
    warm = cool = 0
    for seed in range(40):
        out = white_balance(grey, np.random.default_rng(seed))
        red, green, blue = out[0, 0]
        assert (out == out[0, 0]).all()                     # one gain per channel
        assert 0.97 * 0.5 <= green <= 1.03 * 0.5
        assert (red - 0.5) * (blue - 0.5) <= 0              # red and blue move apart
        assert 0.43 <= red <= 0.57 and 0.4 <= blue <= 0.6  # by at most 14 and 20 %
        warm += red > blue
        cool += red < blue
    assert warm > 10 and cool > 10
    white = np.ones((4, 4, 3), np.float32)
    assert white_balance(white, np.random.default_rng(1)).max() <= 1.0


def test_replace_background_takes_the_region_from_the_real_tile():
    image = np.zeros((40, 40, 3), np.uint8)
    background = np.full((40, 40, 3), 200, np.uint8)
    region = np.zeros((40, 40), bool)
    region[:, 20:] = True
    out = compositing.replace_background(image, region, background, feather=1.0)
    assert (out[:, 25:] == 200).all() and (out[:, :15] == 0).all()
    with pytest.raises(ValueError, match='shapes differ'):
        compositing.replace_background(image, region[:10], background)


class BrightIsFlower(torch.nn.Module):
    """A stand-in network: flower where the normalised input is bright (known scores)."""

    num_classes = 2

    def forward(self, x):
        brightness = x.mean(dim=1, keepdim=True)
        return torch.cat([torch.zeros_like(brightness), 8.0 * brightness], dim=1)


def _bank(values):
    return training.NegativeBank(images=[np.full((64, 64, 3), v, np.uint8) for v in values],
                                 sources=['a', 'a', 'b', 'b'][:len(values)],
                                 paths=[f't{i}.png' for i in range(len(values))])


def test_miner_oversamples_the_tiles_the_network_marks():
    bank = _bank([20, 250, 30, 240])
    miner = training.HardNegativeMiner(bank, threshold=0.5, hard=0.5)
    record = miner.mine(BrightIsFlower(), step=0)
    assert record['fp_fraction'] == pytest.approx(0.5) and record['tiles_with_fp'] == 2
    assert record['by_source'] == {'a': pytest.approx(0.5), 'b': pytest.approx(0.5)}
    # half uniform (1/8 each), half by false positives (1/4 each for the two bright tiles)
    np.testing.assert_allclose(miner.weights, [0.125, 0.375, 0.125, 0.375])
    draws = [miner.sample(np.random.default_rng(i)) for i in range(400)]
    assert 0.65 < np.mean([d in (1, 3) for d in draws]) < 0.85
    clean = training.HardNegativeMiner(_bank([10, 20]), threshold=0.5)
    clean.mine(BrightIsFlower(), step=0)
    np.testing.assert_allclose(clean.weights, 0.5)         # nothing marked: uniform
    with pytest.raises(ValueError, match='hard'):
        training.HardNegativeMiner(bank, hard=1.5)
    restored = training.HardNegativeMiner(bank)
    restored.load_state(json.loads(json.dumps(miner.state())))
    np.testing.assert_allclose(restored.weights, miner.weights)
    assert restored.history == json.loads(json.dumps(miner.history))
    with pytest.raises(ValueError, match='weights'):
        training.HardNegativeMiner(_bank([1, 2])).load_state(miner.state())


class BrightnessClassifier(torch.nn.Module):
    """m_B = 0, m_F = (mean normalised input) + bias: a known, monotone flower score."""

    num_classes = 2

    def __init__(self):
        super().__init__()
        self.classifier = torch.nn.Conv2d(1, 2, 1)
        with torch.no_grad():
            self.classifier.weight[:] = torch.tensor([0.0, 1.0]).view(2, 1, 1, 1)
            self.classifier.bias[:] = 0.0

    def forward(self, x):
        return self.classifier(x.mean(dim=1, keepdim=True))


def test_calibration_lets_the_target_fraction_of_flowerless_pixels_pass_tau0():
    ramp = np.tile(np.linspace(0, 255, 64, dtype=np.float32), (64, 1))
    bank = training.NegativeBank(images=[np.repeat(ramp[..., None], 3, 2).astype(np.uint8)] * 2,
                                 sources=['a', 'b'], paths=['r0.png', 'r1.png'])
    model = BrightnessClassifier()
    result = training.calibrate_flower_bias(model, bank, target_fp=0.1, tau0=0.3, stride=1)
    assert result['fp_before'] > 0.3                      # brighter half of the ramp passes
    assert result['fp_after'] == pytest.approx(0.1, abs=0.03)
    assert result['bias'] < 0 and float(model.classifier.bias[1].detach()) == pytest.approx(
        result['bias'])
    fg = training.network_segmenter(model, scale=0.5).score(bank.images[0]).fg
    assert np.mean(fg > 0.3) == pytest.approx(0.1, abs=0.04)   # the pipeline sees it too
    with pytest.raises(ValueError, match='target_fp'):
        training.calibrate_flower_bias(model, bank, target_fp=0.0)


def test_mixed_batches_hold_rendered_negative_and_composite_portraits():
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (96, 128, 3), dtype=np.uint8) for _ in range(2)]
    flowers = [np.zeros((96, 128), np.uint8) for _ in range(2)]
    for f in flowers:
        f[30:50, 40:60] = 1
    labels = [np.where(f > 0, 5, 0).astype(np.uint8) for f in flowers]   # 0 = sky
    bank = training.SceneBank.from_arrays(images, flowers, labels)
    index = training.portrait_index(bank.flowers, size=48)
    negatives = _bank([60, 90, 120, 150])
    cut = training.Cutout(np.full((11, 11, 3), 250, np.uint8), np.ones((11, 11), np.float32))
    photo = np.full((80, 80, 3), 90, np.uint8)
    partial = np.full((80, 80), training.IGNORE, np.uint8)
    partial[30:40, 30:40] = 1
    labelled = training.SceneBank.from_arrays([photo], [partial])
    batch_fn = training.mixed_batches(bank, index, 8, 0, negatives, [[cut]],
                                      miner=training.HardNegativeMiner(negatives),
                                      mix=(0.25, 0.25, 0.25, 0.25), size=48,
                                      real_background=1.0, background_classes=[0],
                                      diameter=(6.0, 10.0), labelled=labelled,
                                      labelled_scales=(1.0, 1.0))
    x, y = batch_fn(3)
    assert tuple(x.shape) == (8, 3, 48, 48) and tuple(y.shape) == (8, 48, 48)
    assert (y[2:4] == 0).all()                        # the two real negatives
    assert all(y[k].sum() > 0 for k in (4, 5))        # blossoms pasted on real tiles
    for k in (6, 7):                                  # partly labelled: polygon or ignored
        assert set(torch.unique(y[k]).tolist()) == {1, training.IGNORE}
        assert 0 < (y[k] == 1).sum() <= 100           # the crop holds its centre pixel
    x2, y2 = batch_fn(3)
    assert torch.equal(x, x2) and torch.equal(y, y2)  # replayable per step
    only = training.mixed_batches(bank, index, 4, 0, None, [], size=48)
    assert tuple(only(0)[0].shape) == (4, 3, 48, 48)
    with pytest.raises(ValueError, match='mix'):
        training.mixed_batches(bank, index, 8, 0, negatives, [[cut]], mix=(1, -1, 0, 0))
    with pytest.raises(ValueError, match='mix'):
        training.mixed_batches(bank, index, 8, 0, negatives, [[cut]], mix=(1, 1, 0))


def test_ignored_pixels_do_not_count_in_the_loss(tmp_path):
    import copy
    torch.manual_seed(0)
    model = network.build_flower_net(pretrained_encoder=False)
    before = training.train_mode(copy.deepcopy(model))
    opt = training.make_optimizer(model, 1e-3, 0.0)
    x = torch.rand(2, 3, 33, 33)
    y = torch.full((2, 33, 33), training.IGNORE, dtype=torch.int64)
    y[:, 10:20, 10:20] = 1
    losses = training.run_phase('t', model, opt, lambda step: (x, y), 1, 1e-3,
                                tmp_path / 'c.ckpt', training.Logger(tmp_path, echo=False),
                                progress=False)
    with torch.no_grad():
        logits = before(x)
    labelled_only = torch.nn.functional.cross_entropy(logits[:, :, 10:20, 10:20],
                                                      y[:, 10:20, 10:20])
    assert losses[0] == pytest.approx(float(labelled_only), rel=1e-4)


def test_partial_label_bank_marks_polygons_sure_background_and_ignores_the_rest(tmp_path):
    image = np.full((100, 100, 3), (40, 100, 40), np.uint8)
    image[80:, :] = 20                                   # dark: never a petal
    _write_rgb(tmp_path / 'a.png', image)
    _via(tmp_path / 'via_train.json', {'a.png': [[(30, 20), (49, 20), (49, 39), (30, 39)]]})
    bank = training.partial_label_bank(tmp_path, scale=0.5)
    assert len(bank) == 1 and bank.images[0].shape == (50, 50, 3)
    target = bank.flowers[0]
    assert (target == 1).sum() == pytest.approx(100, abs=15)
    assert (target[41:] == 0).all() and (target[:38] != 0).all()   # only the dark rows
    # a teacher's confident background counts too, but never near a polygon
    left_is_background = lambda small: np.where(np.arange(50) < 10, 0.0, 0.9)[None].repeat(50, 0)  # noqa: E731, E501
    taught = training.partial_label_bank(tmp_path, scale=0.5, teacher=left_is_background)
    target = taught.flowers[0]
    assert (target[30:38, :10] == 0).all() and (target[30:38, 10:] != 0).all()
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (13, 13))       # within 6 px
    near = cv2.dilate((target == 1).astype(np.uint8), disc) > 0
    assert not (near & (target == 0)).any()


def test_partial_label_bank_takes_background_traces_and_keeps_held_out_photos_out(tmp_path):
    image = np.full((100, 100, 3), (150, 150, 150), np.uint8)   # no pixel dark
    for name in ('a.png', 'soil.png', 'held.png', 'unlabelled.png'):
        _write_rgb(tmp_path / name, image)
    square = [(30, 20), (49, 20), (49, 39), (30, 39)]
    _via(tmp_path / 'via_train.json', {'a.png': [square]})
    _via(tmp_path / 'via_val.json', {'held.png': [square]})
    traces_dir = tmp_path / 'traces'
    traces_dir.mkdir()
    traces = np.zeros((100, 100), np.uint8)
    traces[0:20, :] = 1                              # background, touching the polygon's top
    traces[60:70, 60:70] = 2                         # a flower stroke
    for stem in ('a', 'soil', 'held'):
        assert cv2.imwrite(str(traces_dir / f'{stem}.traces.png'), traces)
    bank = training.partial_label_bank(tmp_path, scale=0.5, traces_dir=traces_dir)
    assert bank.names == ['a.png', 'soil.png']       # held.png is via_val's; unlabelled untraced
    target, soil = bank.flowers
    assert (target[:10] == 0).all() and (target[10:20, 15:25] == 1).all()
    assert (target[30:35, 30:35] == 1).all() and (target[40:50, :30] == training.IGNORE).all()
    assert (soil[:10] == 0).all() and (soil[30:35, 30:35] == 1).all()
    assert (soil[10:30] == training.IGNORE).all()    # no polygon on the traced-only photo
    without = training.partial_label_bank(tmp_path, scale=0.5)
    assert without.names == ['a.png'] and not (without.flowers[0] == 0).any()
    # a traces file of another size is skipped with its path, the rest goes on
    assert cv2.imwrite(str(traces_dir / 'a.traces.png'), np.zeros((50, 50), np.uint8))
    bank = training.partial_label_bank(tmp_path, scale=0.5, traces_dir=traces_dir)
    assert bank.names == ['a.png', 'soil.png']
    assert [p for p, _ in bank.skipped] == [str(traces_dir / 'a.traces.png')]


def test_recipe_mixes_real_tiles_and_reports_mining_rounds(tmp_path):
    root = tmp_path / 'neg'
    val = tmp_path / 'neg_val'
    rng = np.random.default_rng(0)
    for folder, n in ((root / 'orchard', 4), (val / 'orchard', 2)):
        folder.mkdir(parents=True)
        for i in range(n):
            _write_rgb(folder / f't{i}.png', rng.integers(0, 255, (80, 80, 3), dtype=np.uint8))
    (root / 'orchard' / 'broken.jpg').write_bytes(b'nope')
    image = np.full((100, 100, 3), (40, 100, 40), np.uint8)
    image[20:40, 30:50] = 250
    cuts = tmp_path / 'cuts'
    cuts.mkdir()
    _write_rgb(cuts / 'a.png', image)
    _via(cuts / 'via_train.json', {'a.png': [[(30, 20), (49, 20), (49, 39), (30, 39)]]})
    init = network.save_flower_net(network.build_flower_net(), tmp_path / 'init.pt')
    cfg = training.RecipeConfig(
        out_dir=str(tmp_path / 'run'), batch_size=4, finetune_scenes=2, finetune_steps=4,
        compare_steps=0, val_scenes=1, eval_every=100, checkpoint_every=2, mine_every=2,
        scene_shape=(64, 96), portrait_size=65, val_shape=(64, 96), render_workers=1,
        threads=2, progress=False, init=str(init), negatives=str(root),
        negatives_val=str(val), cutouts=str(cuts))
    report = training.run_recipe(cfg)
    real = report['real_data']
    assert real['negatives']['tiles'] == 4 and len(real['negatives']['skipped']) == 1
    assert real['real_cutouts']['count'] == 1 and real['labelled_photos']['photos'] == 1
    assert [r['step'] for r in report['mining']] == [0, 2]
    assert all('val_fp_fraction' in r for r in report['mining'])
    assert 'fp_fraction' in report['final_negatives_val']
    assert report['calibration']['images'] == 4 and 'bias' in report['calibration']
    info = network.load_flower_net(tmp_path / 'run' / 'flower_net.pt').training_info
    assert 'real flowerless tiles' in info['recipe'] and info['real_data']['negatives']
    assert info['calibration'] == report['calibration']
    again = training.run_recipe(cfg)                      # resumed: calibrated once only
    assert again['calibration'] == report['calibration']
    assert network.load_flower_net(tmp_path / 'run' / 'flower_net.pt').training_info[
        'calibration'] == report['calibration']
    bad = training.RecipeConfig(**{**cfg.__dict__, 'out_dir': str(tmp_path / 'r2'),
                                   'negatives_val': str(root)})
    with pytest.raises(ValueError, match='training folder itself'):
        training.run_recipe(bad)
