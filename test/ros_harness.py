"""Helpers for the ROS tests.

Loopback-only DDS, a private domain per test file, a segmenter subprocess, a client node in
the test process and the parameter services used as ``ros2 param`` uses them.

Every ``timeout`` given to these helpers is a wait limit scaled by
``FLOWER_SEG_TEST_TIME_FACTOR`` (:mod:`time_limits`) here: pass the written figure.
"""

import array
import contextlib
import os
import pathlib
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time

from flower_seg_ros.tools.lib.ros_domain import RosClient
import numpy as np
import pytest
from time_limits import limit

ROOT = pathlib.Path(__file__).resolve().parents[1]
LOOPBACK_PROFILE = ROOT / 'config' / 'fastdds_loopback.xml'


def ros_env(domain_id, extra=None):
    """Environment for a ROS process of the tests: loopback DDS, ``domain_id``."""
    env = dict(os.environ)
    env.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
    env.pop('ROS_STATIC_PEERS', None)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(LOOPBACK_PROFILE)
    env['PYTHONUNBUFFERED'] = '1'
    venv = os.environ.get('VIRTUAL_ENV') or str(pathlib.Path(sys.executable).parents[1])
    env.setdefault('AMENT_PREFIX_PATH', venv)
    env['PATH'] = str(pathlib.Path(sys.executable).parent) + os.pathsep + env.get('PATH', '')
    if extra:
        env.update(extra)
    return env


def configure_this_process(domain_id):
    """Point this (test) process at the loopback profile; the domain goes to rclpy.init."""
    os.environ.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(LOOPBACK_PROFILE)


def flower_frame(height=240, width=320, n_flowers=9, radius=12, seed=3):
    """Return an RGB frame with white five-petal blossoms (yellow centres) on a leafy background.

    Blossoms are about ``2 * radius`` pixels across, the size the network sees at its scale.
    """
    import cv2
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, 1.0, (height // 8 + 2, width // 8 + 2, 3))
    noise = cv2.resize(noise, (width, height), interpolation=cv2.INTER_CUBIC)
    base = np.array([60.0, 110.0, 45.0]) + 25.0 * noise
    base += rng.normal(0.0, 6.0, base.shape)
    image = np.clip(base, 0, 255).astype(np.uint8)
    for _ in range(n_flowers):
        cy = int(rng.integers(radius * 2, height - radius * 2))
        cx = int(rng.integers(radius * 2, width - radius * 2))
        turn = rng.uniform(0, 2 * np.pi)
        for k in range(5):
            angle = turn + 2 * np.pi * k / 5
            py = int(cy + 0.55 * radius * np.sin(angle))
            px = int(cx + 0.55 * radius * np.cos(angle))
            cv2.circle(image, (px, py), int(radius * 0.55), (245, 240, 245), -1)
        cv2.circle(image, (cx, cy), max(2, radius // 4), (230, 200, 40), -1)
    return image


def orchard_frame(index=0):
    """Return a 320×240 RGB crop of a shipped sample frame (a rendered AppleB scene) with blossoms.

    The crops of ``annotate_harness.real_crops``, at the samples' own resolution: the node at
    its default scale finds blossoms there as in a real frame (the drawn discs of
    :func:`flower_frame` are no flowers to the network).
    """
    from annotate_harness import real_crops
    return real_crops(index + 1)[index][0]


def image_msg(image, stamp_ns=0, frame_id='camera', encoding='rgb8'):
    """Return a sensor_msgs/Image holding an RGB (or other, already laid out) uint8 array."""
    from sensor_msgs.msg import Image
    msg = Image()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 10**9)
    msg.height, msg.width = int(image.shape[0]), int(image.shape[1])
    msg.encoding = encoding
    channels = 1 if image.ndim == 2 else image.shape[2]
    msg.step = msg.width * channels * image.dtype.itemsize
    msg.data = array.array('B', np.ascontiguousarray(image).tobytes())
    return msg


def mask_array(msg):
    """Return the pixels of a mono8 mask message as an H×W uint8 array."""
    return np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)[:, :msg.width]


def stamp_ns(header):
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def start_segmenter(domain_id, ros_args=(), executable=None, env_extra=None):
    """Start the segmenter as a subprocess (``python -m`` unless ``executable`` is given)."""
    command = [str(executable)] if executable else [
        sys.executable, '-m', 'flower_seg_ros.segmenter_node']
    command += ['--ros-args', '--params-file', str(ROOT / 'config' / 'segmenter.yaml')]
    # FLOWER_SEG_TEST_MODEL: another weights file for the ROS tests (default: shipped one).
    if os.environ.get('FLOWER_SEG_TEST_MODEL'):
        command += ['-p', 'model_path:=' + os.environ['FLOWER_SEG_TEST_MODEL']]
    command += list(ros_args)
    return subprocess.Popen(command, env=ros_env(domain_id, env_extra), cwd=str(ROOT),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def stop_process(process, sig=signal.SIGTERM, timeout=10.0):
    """Send ``sig``, wait; return (seconds to exit, returncode, stdout, stderr).

    A process still running after ``timeout`` (scaled) is killed and reported with infinite
    seconds.
    """
    started = time.monotonic()
    if process.poll() is None:
        process.send_signal(sig)
    try:
        out, err = process.communicate(timeout=limit(timeout))
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        return float('inf'), process.returncode, out, err
    return time.monotonic() - started, process.returncode, out, err


class Client(RosClient):
    """A node in the test process with an executor spun on demand (the tools' RosClient)."""

    def __init__(self, domain_id, name='test_client'):
        configure_this_process(domain_id)    # the loopback profile, whatever the shell set
        super().__init__(domain_id, name)

    def spin_until(self, predicate, timeout):
        """Spin until ``predicate()`` is true or ``timeout`` (scaled); return its final value."""
        deadline = time.monotonic() + limit(timeout)
        while not predicate() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
        return predicate()

    def spin_for(self, seconds):
        """Spin for ``seconds`` (a pause, not a limit: not scaled)."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def call(self, client, request, timeout=10.0):
        future = client.call_async(request)
        self.spin_until(future.done, timeout)
        assert future.done(), \
            f'service {client.srv_name} did not answer in {limit(timeout):g} s'
        return future.result()

    def set_parameter(self, node_name, name, value, timeout=10.0):
        """Set one parameter through ``<node>/set_parameters``, as ``ros2 param set`` does.

        That is one SetParameters request carrying a typed ParameterValue.
        """
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        client = self._client(SetParameters, f'{node_name}/set_parameters', timeout)
        request = SetParameters.Request()
        request.parameters = [Parameter(name, value=value).to_parameter_msg()]
        return self.call(client, request, timeout).results[0]

    def get_parameter(self, node_name, name, timeout=10.0):
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        client = self._client(GetParameters, f'{node_name}/get_parameters', timeout)
        request = GetParameters.Request(names=[name])
        return parameter_value_to_python(self.call(client, request, timeout).values[0])

    def list_parameters(self, node_name, timeout=10.0):
        from rcl_interfaces.srv import ListParameters
        client = self._client(ListParameters, f'{node_name}/list_parameters', timeout)
        return list(self.call(client, ListParameters.Request(), timeout).result.names)

    def describe_parameter(self, node_name, name, timeout=10.0):
        from rcl_interfaces.srv import DescribeParameters
        client = self._client(DescribeParameters, f'{node_name}/describe_parameters',
                              timeout)
        request = DescribeParameters.Request(names=[name])
        return self.call(client, request, timeout).descriptors[0]

    def _client(self, srv_type, name, timeout):
        client = self.node.create_client(srv_type, name)
        if not client.wait_for_service(timeout_sec=limit(timeout)):
            raise AssertionError(f'service {name} not available after {limit(timeout):g} s')
        return client

    def close(self):
        import rclpy
        with contextlib.suppress(Exception):
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


class Outputs:
    """Subscriptions to the segmenter outputs, collecting every message."""

    def __init__(self, client, prefix='', overlay=False, uncertainty=False,
                 node_name='/segmenter'):
        from diagnostic_msgs.msg import DiagnosticArray
        from flower_seg_ros import diagnostics
        from geometry_msgs.msg import PoseArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image
        from std_msgs.msg import UInt32
        from vision_msgs.msg import Detection2DArray
        node = client.node
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.node_name = node_name
        self.masks, self.counts, self.flowers, self.diagnostics = [], [], [], []
        self.overlays, self.uncertainty, self.detections = [], [], []
        self.subs = [
            node.create_subscription(Image, prefix + 'mask', self.masks.append, reliable),
            node.create_subscription(UInt32, prefix + 'bloom_count', self.counts.append,
                                     reliable),
            node.create_subscription(PoseArray, prefix + 'flowers', self.flowers.append,
                                     reliable),
            node.create_subscription(Detection2DArray, prefix + 'detections',
                                     self.detections.append, reliable),
            # /diagnostics is absolute and shared: only the statuses of node_name count.
            node.create_subscription(DiagnosticArray, diagnostics.TOPIC,
                                     self._on_diagnostics, reliable),
        ]
        if overlay:
            self.subs.append(node.create_subscription(Image, prefix + 'overlay',
                                                      self.overlays.append, reliable))
        if uncertainty:
            self.subs.append(node.create_subscription(Image, prefix + 'uncertainty',
                                                      self.uncertainty.append, reliable))

    def _on_diagnostics(self, msg):
        from flower_seg_ros import diagnostics
        self.diagnostics.extend(diagnostics.segmenter_values(msg, node_name=self.node_name))

    def last_diagnostics(self):
        return self.diagnostics[-1] if self.diagnostics else {}

    def clear(self):
        for collected in (self.masks, self.counts, self.flowers, self.diagnostics,
                          self.overlays, self.uncertainty, self.detections):
            collected.clear()


# ----------------------------------------------------------------- the real ros2 CLI
NO_ROS2_REASON = ('no ros2 CLI: neither shared/ros/ros2cli-jazzy installed into the venv '
                  '(scripts/env.sh requirements-dev.txt does it) nor a system ROS 2 on PATH')


def require_ros2():
    """Return the path of the real ``ros2`` command (the venv's, else PATH's); else skip.

    The launch tests need ``launch``, ``launch_ros`` and ``launch_testing`` importable too.
    """
    venv_bin = str(pathlib.Path(sys.executable).parent)
    ros2 = shutil.which('ros2', path=venv_bin + os.pathsep + os.environ.get('PATH', ''))
    if ros2 is None:
        pytest.skip(NO_ROS2_REASON)
    for module in ('launch', 'launch_ros', 'launch_testing', 'ros2launch', 'ros2param'):
        pytest.importorskip(module, reason=NO_ROS2_REASON)
    return ros2


def sourced(install, command):
    """Bash command line: source the colcon ``install/setup.bash`` as a user does, then run."""
    return f'source {shlex.quote(str(install / "setup.bash"))} && {command}'


class UserProcess:
    """A command run as a user runs it: from a shell that sourced the colcon install.

    It has its own process group (as a terminal's foreground job), so :meth:`interrupt`
    reaches it and its children the way Ctrl-C does. stdout and stderr go to one log file
    (a pipe nobody reads would block a chatty process).
    """

    def __init__(self, install, domain_id, command, log_path, env_extra=None):
        self.log_path = pathlib.Path(log_path)
        self._log = open(self.log_path, 'w')
        self.process = subprocess.Popen(
            ['bash', '-c', sourced(install, 'exec ' + command)],
            env=ros_env(domain_id, env_extra), cwd=str(install), stdout=self._log,
            stderr=subprocess.STDOUT, text=True, start_new_session=True)

    def output(self):
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def wait_for_output(self, pattern, timeout):
        """Wait until the output matches the regular expression; return the match or None.

        It waits at most ``timeout`` (scaled), and not after the process ended.
        """
        deadline = time.monotonic() + limit(timeout)
        while True:
            found = re.search(pattern, self.output())
            if found or time.monotonic() > deadline or self.process.poll() is not None:
                return found or re.search(pattern, self.output())
            time.sleep(0.2)

    def interrupt(self, times=2, gap=0.05):
        """Ctrl-C: SIGINT to the whole process group ``times`` times, as under ros2 launch."""
        for _ in range(times):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGINT)
            time.sleep(gap)

    def stop(self, how='interrupt', timeout=10.0):
        """Stop it and wait; return (seconds to exit, returncode, output).

        ``how``: ``'interrupt'`` Ctrl-C twice; ``'sigterm'`` SIGTERM to the process (e.g.
        ``ros2 launch``); ``'sigterm_child'`` SIGTERM to the processes it started (the node
        under ``ros2 run``, which does not pass SIGTERM on), as a supervisor stops a node. A
        process still running after ``timeout`` (scaled) is killed and reported with infinite
        seconds.
        """
        started = time.monotonic()
        if self.process.poll() is None:
            if how == 'interrupt':
                self.interrupt()
            else:
                pids = child_pids(self.process.pid) if how == 'sigterm_child' else []
                for pid in pids or [self.process.pid]:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, signal.SIGTERM)
        try:
            self.process.wait(timeout=limit(timeout))
            elapsed = time.monotonic() - started
        except subprocess.TimeoutExpired:
            self.kill()
            elapsed = float('inf')
        self._log.close()
        return elapsed, self.process.returncode, self.log_path.read_text(errors='replace')

    def kill(self):
        """SIGKILL the whole process group (clean-up after a failed test)."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=limit(10.0))


def child_pids(pid):
    """Return the ids of the direct children of process ``pid`` (Linux /proc)."""
    children = pathlib.Path(f'/proc/{pid}/task/{pid}/children')
    with contextlib.suppress(OSError):
        return [int(child) for child in children.read_text().split()]
    return []


def run_ros2(install, domain_id, args, timeout=60.0, env_extra=None):
    """Run ``ros2 ARGS`` after sourcing the install; return the CompletedProcess (text).

    ``timeout`` (scaled) is ``subprocess.run``'s.
    """
    command = sourced(install, 'ros2 ' + ' '.join(shlex.quote(str(a)) for a in args))
    return subprocess.run(['bash', '-c', command], env=ros_env(domain_id, env_extra),
                          cwd=str(install), capture_output=True, text=True,
                          timeout=limit(timeout))
