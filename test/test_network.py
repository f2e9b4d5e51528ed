"""Tests of the flower network: ImageNet encoder, DeepLab-style head, surgery, weights files."""

from flower_seg_ros.core import network
from flower_seg_ros.core.network import (
    build_flower_net, count_flops, default_model_path, EfficientNetLite, EfficientNetLite0,
    EfficientNetLite2, ENCODERS, FlowerNet, load_flower_net, load_imagenet_encoder,
    ModelFileError, save_flower_net, stride4_end, surgery, TorchPortraitScorer)
import numpy as np
import pytest
from skimage import data
import torch
from torch import nn
import torch.nn.functional as F

torch.set_num_threads(2)


def _imagenet_input(image, size=224):
    """Resize the short side to ``size / 0.875`` (256 for 224) and centre-crop ``size``."""
    x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255.0
    h, w = x.shape[2:]
    s = round(size / 0.875) / min(h, w)
    x = F.interpolate(x, size=(round(h * s), round(w * s)), mode='bilinear',
                      antialias=True, align_corners=False)
    h, w = x.shape[2:]
    y0, x0 = (h - size) // 2, (w - size) // 2
    x = x[:, :, y0:y0 + size, x0:x0 + size]
    mean = torch.tensor(network.IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(network.IMAGENET_STD).view(1, 3, 1, 1)
    return (x - mean) / std


def test_imagenet_weights_load_strictly_and_classify_chelsea():
    model = EfficientNetLite0()
    load_imagenet_encoder(model)  # strict=True inside
    state = torch.load(network.imagenet_weights_path(), map_location='cpu', weights_only=True)
    assert set(state) == set(model.state_dict())
    model.eval()
    with torch.no_grad():
        logits = model(_imagenet_input(data.chelsea()))
    top3 = logits[0].topk(3).indices.tolist()
    assert any(281 <= c <= 285 for c in top3), top3
    assert 281 <= top3[0] <= 285


def test_lite2_imagenet_weights_load_strictly_and_classify_chelsea():
    model = EfficientNetLite2()
    assert isinstance(model, EfficientNetLite) and len(model._blocks) == 21
    load_imagenet_encoder(model)  # strict=True inside, the Lite2 package's file
    path = network.imagenet_weights_path('efficientnet-lite2')
    assert path != network.imagenet_weights_path()
    state = torch.load(path, map_location='cpu', weights_only=True)
    assert set(state) == set(model.state_dict())
    assert state['_conv_head.weight'].shape == (1280, 352, 1, 1)
    model.eval()
    size = ENCODERS['efficientnet-lite2']['resolution']
    assert size == 260
    with torch.no_grad():
        logits = model(_imagenet_input(data.chelsea(), size))
    top3 = logits[0].topk(3).indices.tolist()
    assert any(281 <= c <= 285 for c in top3), top3
    assert 281 <= top3[0] <= 285


def test_lite0_weights_do_not_fit_lite2():
    with pytest.raises(ModelFileError, match='does not fit EfficientNet-Lite2'):
        load_imagenet_encoder(EfficientNetLite2(), network.imagenet_weights_path())


@pytest.mark.parametrize('encoder', sorted(ENCODERS))
def test_flower_net_encoder_matches_imagenet_weights(encoder):
    net = build_flower_net(num_classes=7, encoder=encoder)
    assert net.arch['encoder'] == encoder
    state = torch.load(network.imagenet_weights_path(encoder), map_location='cpu',
                       weights_only=True)
    own = net.encoder.state_dict()
    assert set(own) == {k for k in state if not k.startswith(('_conv_head', '_bn1', '_fc'))}
    for k, v in own.items():
        assert torch.equal(v, state[k]), k


def test_lite2_flower_net_forward_and_output_stride_16():
    net = FlowerNet(num_classes=2, encoder='efficientnet-lite2').eval()
    # the low-level skip is the last stride-4 block (3 for Lite2), ASPP reads 352 channels
    assert net.low_level_block == 3 and net.arch['low_level_block'] == 3
    assert net.aspp.branches[0][0].in_channels == 352
    assert net.low_level[0].in_channels == 24
    blocks = net.encoder._blocks
    assert [b._depthwise_conv.stride[0] for b in blocks].count(2) == 3
    assert blocks[15]._depthwise_conv.stride == (1, 1)  # the first block of stage 6
    assert blocks[15]._depthwise_conv.dilation == (1, 1)
    assert all(b._depthwise_conv.dilation == (2, 2) for b in blocks[16:])
    x = torch.randn(1, 3, 65, 65)
    with torch.inference_mode():
        high, taps = net.encoder.forward_features(x, return_blocks=(3, 4))
        out = net(x)
    assert high.shape == (1, 352, 5, 5)  # ceil(65 / 16)
    assert taps[3].shape == (1, 24, 17, 17)  # ceil(65 / 4)
    assert taps[4].shape[2:] == (9, 9)  # block 4 starts stride 8
    assert out.shape == (1, 2, 65, 65) and torch.isfinite(out).all()


def test_encoder_defaults_and_freeze_points():
    assert FlowerNet().arch['low_level_block'] == 2
    assert stride4_end('efficientnet-lite0') == 3
    assert stride4_end('efficientnet-lite2') == 4
    net = FlowerNet(encoder='efficientnet-lite2', low_level_block=2)
    assert net.arch['low_level_block'] == 2
    with pytest.raises(ValueError, match='^low_level_block'):
        FlowerNet(low_level_block=16)


def test_unknown_encoder_is_refused(tmp_path):
    for make in (lambda: FlowerNet(encoder='efficientnet-lite7'),
                 lambda: build_flower_net(encoder='resnet101'),
                 lambda: EfficientNetLite('efficientnet-b0'),
                 lambda: network.imagenet_weights_path('efficientnet-lite1')):
        with pytest.raises(ValueError, match="^encoder: unknown encoder '.*'; expected one of "
                                             'efficientnet-lite0, efficientnet-lite2'):
            make()
    path = save_flower_net(build_flower_net(pretrained_encoder=False), tmp_path / 'x.pt')
    payload = torch.load(path, weights_only=True)
    payload['arch']['encoder'] = 'mobilenet'
    torch.save(payload, path)
    with pytest.raises(ModelFileError, match="x.pt.*bad metadata.*unknown encoder 'mobilenet'"):
        load_flower_net(path)


@pytest.mark.parametrize('shape', [(37, 50), (65, 33), (129, 97)])
def test_output_shape_matches_odd_inputs(shape):
    net = build_flower_net(num_classes=3, pretrained_encoder=False).eval()
    with torch.inference_mode():
        out = net(torch.randn(2, 3, *shape))
    assert out.shape == (2, 3) + shape
    assert torch.isfinite(out).all()


def test_output_stride_16_uses_dilation():
    net = FlowerNet(num_classes=2)
    blocks = net.encoder._blocks
    strides = [b._depthwise_conv.stride[0] for b in blocks]
    assert strides.count(2) == 3  # stem (2) x 3 blocks (8) -> 16
    assert blocks[12]._depthwise_conv.dilation == (2, 2)
    assert blocks[11]._depthwise_conv.dilation == (1, 1)


def test_surgery_keeps_exactly_the_leaf_and_flower_branches():
    names = ('sky', 'leaf', 'branch', 'ground', 'panel', 'flower', 'bud')
    net = build_flower_net(num_classes=7, class_names=names, pretrained_encoder=False)
    with torch.no_grad():
        net.classifier.weight.normal_()
        net.classifier.bias.normal_()
    two = surgery(net, ('leaf', 'flower'))
    assert two.num_classes == 2 and two.class_names == ('background', 'flower')
    assert torch.equal(two.classifier.weight[0], net.classifier.weight[1])
    assert torch.equal(two.classifier.weight[1], net.classifier.weight[5])
    assert torch.equal(two.classifier.bias, net.classifier.bias[[1, 5]])
    old = net.state_dict()
    for k, v in two.state_dict().items():
        if not k.startswith('classifier.'):
            assert torch.equal(v, old[k]), k
    net.eval()
    two.eval()
    x = torch.randn(1, 3, 41, 43)
    with torch.no_grad():
        assert torch.allclose(two(x), net(x)[:, [1, 5]], atol=1e-5)
    with pytest.raises(ValueError, match='^keep'):
        surgery(net, ('leaf', 'tulip'))


def test_save_and_load_round_trip(tmp_path):
    net = build_flower_net(pretrained_encoder=False).eval()
    path = save_flower_net(net, tmp_path / 'net.pt', training={'steps': 3})
    loaded = load_flower_net(path)
    assert loaded.arch == net.arch and loaded.class_names == ('background', 'flower')
    assert loaded.training_info == {'steps': 3}
    x = torch.randn(1, 3, 33, 35)
    with torch.no_grad():
        assert torch.allclose(loaded(x), net(x), atol=5e-2)
    assert path.stat().st_size < 10e6


def test_save_and_load_round_trip_keeps_lite2_encoder(tmp_path):
    net = build_flower_net(pretrained_encoder=False, encoder='efficientnet-lite2').eval()
    path = save_flower_net(net, tmp_path / 'lite2.pt')
    assert torch.load(path, weights_only=True)['arch']['encoder'] == 'efficientnet-lite2'
    loaded = load_flower_net(path)
    assert loaded.arch == net.arch and loaded.arch['encoder'] == 'efficientnet-lite2'
    assert len(loaded.encoder._blocks) == 21
    x = torch.randn(1, 3, 33, 35)
    with torch.no_grad():
        assert torch.allclose(loaded(x), net(x), atol=5e-2)


def test_missing_weights_file_names_path(tmp_path):
    path = tmp_path / 'nothing.pt'
    with pytest.raises(ModelFileError, match='nothing.pt.*not found') as info:
        load_flower_net(path)
    assert isinstance(info.value, ValueError)
    assert info.value.path == path


def test_corrupt_weights_file_names_path(tmp_path):
    path = tmp_path / 'corrupt.pt'
    path.write_bytes(b'this is not a torch file' * 10)
    with pytest.raises(ModelFileError, match='corrupt.pt.*cannot be read'):
        load_flower_net(path)
    good = save_flower_net(build_flower_net(pretrained_encoder=False), tmp_path / 'g.pt')
    truncated = tmp_path / 'truncated.pt'
    truncated.write_bytes(good.read_bytes()[:5000])
    with pytest.raises(ModelFileError, match='truncated.pt'):
        load_flower_net(truncated)


def test_incompatible_weights_file_names_path(tmp_path):
    net = build_flower_net(pretrained_encoder=False)
    path = save_flower_net(net, tmp_path / 'wrong.pt')
    payload = torch.load(path, weights_only=True)
    payload['arch']['aspp_channels'] = 64
    torch.save(payload, path)
    with pytest.raises(ModelFileError, match='wrong.pt.*do not fit'):
        load_flower_net(path)
    torch.save({'hello': torch.zeros(2)}, path)
    with pytest.raises(ModelFileError, match='wrong.pt.*no state_dict'):
        load_flower_net(path)


def test_imagenet_loader_reports_bad_file(tmp_path):
    path = tmp_path / 'imagenet.pth'
    torch.save({'_conv_stem.weight': torch.zeros(32, 3, 3, 3)}, path)
    with pytest.raises(ModelFileError, match='imagenet.pth.*does not fit'):
        load_imagenet_encoder(EfficientNetLite0(), path)


def test_scorer_shapes_and_channels():
    net = build_flower_net(pretrained_encoder=False).eval()
    scorer = TorchPortraitScorer(net, batch_size=2)
    rng = np.random.default_rng(0)
    portraits = rng.integers(0, 256, (3, 45, 45, 3), dtype=np.uint8)
    out = scorer(portraits)
    assert out.shape == (3, 2, 45, 45) and out.dtype == np.float32
    x = network.normalise_batch(portraits)
    with torch.no_grad():
        ref = net(x).numpy()
    np.testing.assert_allclose(out, ref, atol=1e-4)
    with pytest.raises(ValueError, match='^portraits'):
        scorer(portraits.astype(np.float32))
    with pytest.raises(ValueError, match='^portraits'):
        scorer(portraits[0])
    with pytest.raises(ValueError, match='^model'):
        TorchPortraitScorer(build_flower_net(num_classes=3, pretrained_encoder=False))
    with pytest.raises(ValueError, match='^batch_size'):
        TorchPortraitScorer(net, batch_size=0)


def test_device_path_scores_as_the_host_path():
    # The accelerator path (one upload, batches on the device, one download) run on the CPU:
    # same scores as the per-batch host path, whatever the batch split.
    torch.manual_seed(1)
    net = build_flower_net(pretrained_encoder=False).eval()
    rng = np.random.default_rng(1)
    portraits = rng.integers(0, 256, (5, 33, 33, 3), dtype=np.uint8)
    host = TorchPortraitScorer(net, batch_size=2, frozen=False)(portraits)
    device = TorchPortraitScorer(net, batch_size=2)._score_on_device(portraits)
    assert device.shape == (5, 2, 33, 33) and device.dtype == np.float32
    np.testing.assert_allclose(device, host, atol=1e-5)
    whole = TorchPortraitScorer(net, batch_size=8)._score_on_device(portraits)
    np.testing.assert_allclose(whole, host, atol=1e-4)
    tensor = network.normalise_batch(torch.from_numpy(portraits))
    np.testing.assert_allclose(tensor.numpy(), network.normalise_batch(portraits).numpy())


def test_frozen_cpu_network_scores_as_the_eager_one():
    # The CPU default is the frozen, batch-norm-folded copy: it must give the eager model's
    # scores (to float32 rounding) at every portrait size and batch split it meets.
    model = load_flower_net()
    rng = np.random.default_rng(2)
    frozen = TorchPortraitScorer(model, batch_size=8)
    eager = TorchPortraitScorer(model, batch_size=8, frozen=False)
    assert frozen.frozen and not eager.frozen
    for n, size in ((6, 65), (2, 97)):
        portraits = rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8)
        expected = eager(portraits)
        got = frozen(portraits)
        assert got.shape == (n, 2, size, size) and got.dtype == np.float32
        scale = np.abs(expected).max()
        np.testing.assert_allclose(got, expected, atol=1e-4 * scale)


def test_frozen_network_is_refused_off_the_cpu():
    net = build_flower_net(pretrained_encoder=False).eval()
    with pytest.raises(ValueError, match='^frozen.*CPU only'):
        TorchPortraitScorer(net, device='cuda:0', frozen=True)


def test_count_flops_on_known_layers():
    model = nn.Sequential(nn.Conv2d(3, 8, 3, padding=1), nn.Conv2d(8, 8, 3, padding=1,
                                                                   groups=8))
    macs, per = count_flops(model, (1, 3, 10, 10))
    assert per['0'] == 8 * 100 * 3 * 9
    assert per['1'] == 8 * 100 * 9
    assert macs == per['0'] + per['1']


def test_count_flops_lite2_exceeds_lite0():
    macs = {e: count_flops(FlowerNet(encoder=e), (1, 3, 321, 321))[0] for e in ENCODERS}
    lite0, lite2 = macs['efficientnet-lite0'], macs['efficientnet-lite2']
    assert 1.0e9 < lite0 < lite2 < 2 * lite0


def test_shipped_weights_load_and_score():
    path = default_model_path()
    assert path.is_file(), f'shipped weights missing: {path}'
    assert path.stat().st_size < 20e6
    model = load_flower_net()
    assert model.num_classes == 2 and model.class_names == ('background', 'flower')
    assert model.arch['encoder'] in ENCODERS
    out = TorchPortraitScorer(model)(np.zeros((1, 65, 65, 3), dtype=np.uint8))
    assert out.shape == (1, 2, 65, 65) and np.isfinite(out).all()


def test_train_cli_offers_every_encoder():
    from flower_seg_ros.tools import train
    assert train.ENCODER_CHOICES == tuple(ENCODERS)


def test_scorer_falls_back_to_the_eager_model_when_freezing_fails(monkeypatch):
    net = build_flower_net(pretrained_encoder=False).eval()

    def broken(model, shape):
        raise RuntimeError('no TorchScript here')

    monkeypatch.setattr(network.scorer, 'freeze_for_cpu', broken)
    scorer = TorchPortraitScorer(net, batch_size=2)
    portraits = np.random.default_rng(3).integers(0, 256, (3, 33, 33, 3), dtype=np.uint8)
    with pytest.warns(RuntimeWarning, match='eager model: RuntimeError: no TorchScript here'):
        out = scorer(portraits)
    assert not scorer.frozen
    eager = TorchPortraitScorer(net, batch_size=2, frozen=False)(portraits)
    np.testing.assert_array_equal(out, eager)
