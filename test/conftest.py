"""Fixtures shared by the test files."""

from flower_seg_ros.core.network import default_model_path
import pytest


@pytest.fixture(scope='session')
def model_path(tmp_path_factory):
    """Return the shipped weights once present, else a random FlowerNet saved the same way."""
    shipped = default_model_path()
    if shipped.is_file():
        return shipped
    import torch

    from flower_seg_ros.core.network import build_flower_net, save_flower_net
    torch.manual_seed(0)
    return save_flower_net(build_flower_net(pretrained_encoder=False),
                           tmp_path_factory.mktemp('model') / 'random.pt',
                           training={'note': 'random weights for the tool tests'})
