"""The environment of a ROS process on a domain of its own, over loopback-only Fast DDS.

What ``bench-node``, ``bench-map-node`` and ``fuzz`` give the nodes they start as subprocesses
(and take for their own ROS node): ``ROS_DOMAIN_ID``, the loopback Fast DDS profile
(``config/fastdds_loopback.xml``, from the source tree or the installed package's share) unless
``FASTRTPS_DEFAULT_PROFILES_FILE`` names one, or a named profile of ``config/`` (the restart runs'
mappers take ``fastdds_loopback_udp.xml``), and ``AMENT_PREFIX_PATH``;
:func:`start_node_process` and :func:`stop_node_process`, a node run as ``python -m MODULE
--ros-args ...`` in that environment and stopped with SIGINT; :class:`RosClient`, the tool's
own ROS node on that domain (a context of its own, no signal
handlers: the tool stops the nodes it started); and :func:`rss_bytes`, such a process's
resident set size, which ``bench-node`` and ``bench-map-node`` sample.
"""

import os
import pathlib
import signal
import subprocess
import sys


def _loopback_profile(name='fastdds_loopback.xml'):
    here = pathlib.Path(__file__).resolve().parents[3] / 'config' / name
    if here.is_file():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory
        shared = pathlib.Path(get_package_share_directory('flower_seg_ros'))
        return shared / 'config' / name
    except (ImportError, LookupError):
        return None


def _ros_env(domain_id, profile=None):
    """Return the environment of a process on ``domain_id``.

    ``profile`` names a Fast DDS profile of ``config/`` that replaces any other (default: the
    caller's own profile, else the loopback one).
    """
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
    if profile is not None or not env.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
        path = _loopback_profile(profile or 'fastdds_loopback.xml')
        if path is not None:
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(path)
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    return env


def start_node_process(module, ros_args, domain_id, log_path, profile=None, append=False):
    """Start ``python -m MODULE --ros-args ROS_ARGS`` on ``domain_id``; return its ``Popen``.

    stdout and stderr go to ``log_path`` (``append``: after what is there): a pipe nobody
    reads would fill up and block the node over a long run. The node gets a session of its
    own, so a Ctrl-C at the tool's terminal reaches the tool, which stops the node.
    ``profile``: a Fast DDS profile of ``config/`` for this node (see :func:`_ros_env`).
    """
    command = [sys.executable, '-m', module, '--ros-args'] + [str(a) for a in ros_args]
    with open(log_path, 'a' if append else 'w') as log:
        return subprocess.Popen(command, env=_ros_env(domain_id, profile), stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)


def stop_node_process(process, timeout=15.0):
    """SIGINT ``process`` (the nodes save on the way out), kill it after ``timeout`` s.

    Returns:
        Its exit status.
    """
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    try:
        return process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        return process.wait()


class RosClient:
    """This process's ROS node ``name`` on ``domain_id``: :attr:`node`, :attr:`executor`.

    The process takes the loopback profile and ament path of :func:`_ros_env` (its own
    discovery range unset), so it sees the nodes it starts there and nothing else.
    """

    def __init__(self, domain_id, name):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        os.environ.update({k: v for k, v in _ros_env(domain_id).items()
                           if k in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'AMENT_PREFIX_PATH')})
        os.environ.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self):
        import rclpy
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)


def rss_bytes(pid):
    """Return the resident set size of process ``pid`` in bytes (Linux ``/proc``)."""
    with open(f'/proc/{pid}/status', encoding='ascii') as status:
        for line in status:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) * 1024
    raise ValueError(f'pid: no VmRSS for process {pid}')
