"""``colcon build`` of the package, and the colcon-installed segmenter (ROS_DOMAIN_ID 63).

Builds into a temporary build/install/log base (the source tree gets no build/ install/ log/),
checks the installed executables, the share files and the ament index entry, then sources
``install/setup.bash`` as a user does and runs ``lib/flower_seg_ros/segmenter``: it must start
from the installed copy and answer on its parameter service.
"""

import os
import pathlib
import shlex
import signal
import subprocess
import sys

import pytest
import ros_harness as rh
from time_limits import limit

DOMAIN_ID = 63
ROOT = rh.ROOT

pytestmark = pytest.mark.timing


@pytest.fixture(scope='module')
def install(colcon_install):
    return colcon_install


def test_executables_share_files_and_ament_index(install):
    prefix = install / 'flower_seg_ros'
    for name in ('segmenter', 'image_player', 'flower-seg'):
        executable = prefix / 'lib' / 'flower_seg_ros' / name
        assert executable.is_file() and os.access(executable, os.X_OK), executable
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' /
            'flower_seg_ros').is_file()
    share = prefix / 'share' / 'flower_seg_ros'
    for name in ('package.xml', 'config/segmenter.yaml', 'launch/segmenter.launch.py'):
        assert (share / name).is_file(), name
    assert (install / 'setup.bash').is_file()
    site = list(prefix.glob('lib/python3*/site-packages/flower_seg_ros/segmenter_node.py'))
    assert site, 'package not installed into the prefix site-packages'


def test_annotation_page_assets_are_installed(install):
    static = list((install / 'flower_seg_ros').glob(
        'lib/python3*/site-packages/flower_seg_ros/annotation/static'))
    assert static, 'the annotation page is not installed'
    source = ROOT / 'flower_seg_ros' / 'annotation' / 'static'
    for name in ('index.html', 'annotate.js', 'annotate.css', 'icon.svg'):
        assert (static[0] / name).read_bytes() == (source / name).read_bytes(), name


def _sourced(install, command):
    """Bash command line: source install/setup.bash, then ``command``."""
    return f'source {shlex.quote(str(install / "setup.bash"))} && {command}'


def test_package_found_in_ament_index_after_sourcing(install):
    script = ('from ament_index_python.packages import get_package_share_directory as g; '
              'import flower_seg_ros; print(g("flower_seg_ros")); '
              'print(flower_seg_ros.__file__)')
    result = subprocess.run(
        ['bash', '-c', _sourced(install, f'{shlex.quote(sys.executable)} -c '
                                         f'{shlex.quote(script)}')],
        env=rh.ros_env(DOMAIN_ID), cwd=str(install), capture_output=True, text=True,
        timeout=limit(60))
    assert result.returncode == 0, result.stderr
    share, module = result.stdout.split()
    assert pathlib.Path(share) == install / 'flower_seg_ros' / 'share' / 'flower_seg_ros'
    assert pathlib.Path(module).is_relative_to(install)   # the installed copy, not the source


def test_installed_segmenter_starts_and_answers(install):
    executable = install / 'flower_seg_ros' / 'lib' / 'flower_seg_ros' / 'segmenter'
    params = install / 'flower_seg_ros' / 'share' / 'flower_seg_ros' / 'config' / 'segmenter.yaml'
    extra = ''
    if os.environ.get('FLOWER_SEG_TEST_MODEL'):
        extra = ' -p model_path:=' + shlex.quote(os.environ['FLOWER_SEG_TEST_MODEL'])
    command = _sourced(install, f'exec {shlex.quote(str(executable))} --ros-args '
                                f'--params-file {shlex.quote(str(params))}{extra}')
    process = subprocess.Popen(['bash', '-c', command], env=rh.ros_env(DOMAIN_ID),
                               cwd=str(install),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    client = rh.Client(DOMAIN_ID)
    names = []
    try:
        names = client.list_parameters('/segmenter', timeout=90.0)
        scale = client.get_parameter('/segmenter', 'scale')
    except AssertionError as error:
        failure = str(error)
    else:
        failure = None
    finally:
        client.close()
        elapsed, code, out, err = rh.stop_process(process, signal.SIGTERM)
    assert failure is None, f'{failure}\n{out}\n{err}'
    assert {'tau0', 'tau_b', 'mc_sets', 'scale', 'model_path', 'device'} <= set(names)
    assert scale == 0.5
    assert code == 0 and 'Traceback' not in out + err, out + err
