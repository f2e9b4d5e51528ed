"""Fixtures shared by the test files."""

import pathlib
import shutil
import subprocess
import sys

import cv2
from flower_seg_ros.core.network import default_model_path
import numpy as np
import pytest
import ros_harness as rh
import time_limits
from time_limits import limit
from training_harness import write


def pytest_configure(config):
    """Refuse a bad ``FLOWER_SEG_TEST_TIME_FACTOR`` before any test runs."""
    try:
        time_limits.factor()
    except ValueError as error:
        raise pytest.UsageError(str(error)) from None


def pytest_report_header(config):
    return (f'wait limits x{time_limits.factor():g} ({time_limits.ENV}; '
            f"-m 'not timing' deselects the tests that depend on them)")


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


@pytest.fixture(scope='session')
def colcon_install(tmp_path_factory):
    """``colcon build`` the package once into a temporary base; return its install folder.

    The source tree gets no build/ install/ log/. Every test that runs the package as a
    colcon-installed user has it (``source install/setup.bash``) uses this one install.
    """
    colcon = shutil.which('colcon') or str(pathlib.Path(sys.executable).parent / 'colcon')
    base = tmp_path_factory.mktemp('colcon')
    command = [colcon, '--log-base', str(base / 'log'), 'build', '--base-paths', str(rh.ROOT),
               '--build-base', str(base / 'build'), '--install-base', str(base / 'install')]
    result = subprocess.run(command, cwd=str(base), env=rh.ros_env(0), capture_output=True,
                            text=True, timeout=limit(300))
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'Summary: 1 package finished' in result.stdout
    return base / 'install'


@pytest.fixture(scope='module')
def ros2_install(colcon_install):
    """Return the colcon install for tests of the real ``ros2`` CLI (skip, saying why, without)."""
    rh.require_ros2()
    return colcon_install


@pytest.fixture(scope='module')
def ros2_daemon(request, ros2_install):
    """Start the ``ros2`` daemon of the module's ``DOMAIN_ID``; stop it after the module.

    ``ros2 param`` works without it too (it then talks to the node directly), so a daemon
    slow to start on a loaded machine is not an error.
    """
    domain_id = request.module.DOMAIN_ID
    rh.run_ros2(ros2_install, domain_id, ['daemon', 'start'])
    yield
    rh.run_ros2(ros2_install, domain_id, ['daemon', 'stop'])


# The training tests' small world: layout masks, flowerless tiles, starting weights.

@pytest.fixture()
def usda_masks(tmp_path, monkeypatch):
    """Point the rendered scenes at a few layout masks (the USDA AppleA masks stand-in)."""
    folder = tmp_path / 'usda'
    for i in range(2):
        mask = np.zeros((64, 96), np.uint8)
        cv2.circle(mask, (30 + 20 * i, 30), 10, 255, -1)
        write(folder / f'{i}.png', mask)
    monkeypatch.setenv('FLOWER_SEG_USDA_MASKS', str(folder))
    return folder


@pytest.fixture()
def negatives(tmp_path):
    """Three random flowerless tiles of one source, as ``real_negatives/train`` holds them."""
    rng = np.random.default_rng(5)
    for i in range(3):
        write(tmp_path / 'neg' / 'orchard' / f't{i}.png',
              rng.integers(0, 255, (80, 80, 3), dtype=np.uint8))
    return tmp_path / 'neg'


@pytest.fixture()
def init_weights(tmp_path):
    """Random two-branch weights saved as the package saves weights (the runs' start)."""
    import torch

    from flower_seg_ros.core import network
    torch.manual_seed(0)
    return network.save_flower_net(network.build_flower_net(pretrained_encoder=False),
                                   tmp_path / 'init.pt', training={'recipe': 'test start'})
