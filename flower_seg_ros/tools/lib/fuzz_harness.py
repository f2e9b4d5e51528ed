"""``flower-seg fuzz``'s harness, shared by its targets: checks, node processes, a ROS client.

* :class:`Report`: each check printed as ``[ok]`` or ``[FAILED]``, the failed ones kept (the
  command's exit status);
* :class:`NodeProcess`: a node run as ``python -m MODULE --ros-args ...`` on the fuzz's own ROS
  domain with the loopback-only Fast DDS profile, its output to a log file, stopped by SIGINT
  (:func:`.ros_domain.start_node_process`, as ``bench-node`` and ``bench-map-node``);
* :class:`Client`: this process's ROS node on that domain, with a spin-until loop;
* :func:`_flip` (bits flipped in a payload or a file), :func:`_counts_text` (a counter in one
  line), :func:`_int_values` (diagnostics values as ints) and :data:`PROGRESS_EVERY`.
"""

import pathlib
import time

from flower_seg_ros.tools.lib.ros_domain import RosClient, start_node_process, stop_node_process

#: Messages between two progress lines.
PROGRESS_EVERY = 1000


# ---------------------------------------------------------------------- reporting

class Report:
    """Checks and the lines printed with them; :attr:`failed` is the failed checks' names."""

    def __init__(self):
        self.failed = []

    def check(self, name, ok, detail=''):
        """Print ``name`` as passed or FAILED (with ``detail``); remember a failure."""
        print(f'  [{"ok" if ok else "FAILED"}] {name}' + (f': {detail}' if detail else ''),
              flush=True)
        if not ok:
            self.failed.append(name)
        return ok


def _counts_text(counter, keys=None):
    keys = keys if keys is not None else sorted(counter)
    return ', '.join(f'{key} {counter[key]}' for key in keys if counter[key]) or 'none'


# ---------------------------------------------------------------------- node processes

class NodeProcess:
    """A node run as ``python -m MODULE --ros-args ARGS`` on the fuzz's domain, log to a file."""

    def __init__(self, module, ros_args, domain_id, log_path):
        self.log_path = pathlib.Path(log_path)
        self.process = start_node_process(module, ros_args, domain_id, self.log_path)

    def alive(self):
        return self.process.poll() is None

    def stop(self):
        """SIGINT, wait up to 15 s (then kill); return (exit status, log text)."""
        code = stop_node_process(self.process)
        return code, self.log_path.read_text(errors='replace')

    def stopped_cleanly(self, report, name):
        """Stop the node; check (in ``report``) that it exited 0 and logged no traceback."""
        code, log = self.stop()
        tracebacks = log.count('Traceback (most recent call last)')
        report.check(f'{name} stopped cleanly by SIGINT', code == 0, f'exit status {code}')
        report.check(f'no traceback in the {name} log', tracebacks == 0,
                     f'{tracebacks} (log {self.log_path})' if tracebacks else '0')


class Client(RosClient):
    """This process's ROS node: publishers, subscriptions and a spin-until loop."""

    def __init__(self, domain_id):
        super().__init__(domain_id, 'flower_seg_fuzz')

    def spin_until(self, predicate, timeout, process=None):
        """Spin until ``predicate()`` or ``timeout`` s; stop early if ``process`` died."""
        deadline = time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            if process is not None and not process.alive():
                break
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()


def _int_values(values):
    out = {}
    for key, value in values.items():
        try:
            out[key] = int(value)
        except ValueError:
            out[key] = value
    return out


def _flip(data, rng, flips):
    data = bytearray(data)
    for _ in range(flips):
        index = rng.randrange(len(data))
        data[index] ^= 1 << rng.randrange(8)
    return bytes(data)
