"""Start-up and shutdown shared by the node executables (``segmenter``, ``image_player``).

* :func:`init_ros`: ``rclpy.init`` that reports ROS arguments it cannot use (a missing or
  malformed ``--params-file``, a bad ``-p`` or ``-r`` rule) as one error line, not a traceback.
* :class:`InterruptOnce`: SIGINT raises ``KeyboardInterrupt`` for the first Ctrl-C only. Under
  ``ros2 launch`` a Ctrl-C reaches every node twice (once from the terminal, to the whole
  process group, once from launch itself); a second ``KeyboardInterrupt`` raised inside
  ``destroy_node()`` used to end the node with a traceback and exit status -2.
* :func:`run_node`: the ``main()`` of every node executable (``segmenter``, ``image_player``,
  the demo's recorder): ``rclpy.init``, the node, spinning, one error line for bad start-up
  input, and the clean-up in order, whatever stops it.
* :func:`segmenter` and :func:`image_player`: the console scripts. They install
  :class:`InterruptOnce` before importing the node modules (rclpy, torch, OpenCV: seconds), so a
  Ctrl-C during those imports (launch stopping a player whose segmenter failed at once) ends
  the process with status 0 instead of a ``KeyboardInterrupt`` traceback, as does a Ctrl-C
  that arrives while the node is already stopping.

This module imports nothing heavy at the top.
"""

import importlib
import re
import signal
import sys
import threading

# rcl appends the C source location of each error layer: ", at /project/src/parse.c:782".
_SOURCE_LOCATION = re.compile(r', at \S+:\d+')


def init_ros(args, name):
    """Call ``rclpy.init(args=args)``; return True, or False after one error line on stderr.

    ``name`` prefixes the line, e.g. ``[segmenter] error: Couldn't parse params file: ...``.
    """
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    try:
        rclpy.init(args=args)
    except (_rclpy.RCLError, _rclpy.UnknownROSArgsError) as error:
        message = _SOURCE_LOCATION.sub('', str(error))
        message = message.removeprefix('failed to initialize rcl: ')
        print(f'[{name}] error: {message}', file=sys.stderr)
        return False
    return True


class InterruptOnce:
    """SIGINT handler: ``KeyboardInterrupt`` on the first signal, nothing on later ones.

    Install it before ``rclpy.init``: rclpy's own handler (which shuts the ROS context down,
    so ``spin`` returns) then calls this one after its work. After :meth:`closing` no SIGINT
    raises, so the clean-up (``destroy_node``, ``rclpy.try_shutdown``) runs to its end; call
    :meth:`done` after ``rclpy.try_shutdown``. Installed only when called from the main thread
    (Python's rule for signal handlers).
    """

    def __init__(self):
        self.interrupted = False
        self._closing = False
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._on_sigint)

    def closing(self):
        """Ignore every SIGINT from now on: the clean-up has started."""
        self._closing = True

    def done(self):
        """Ignore SIGINT for the rest of the process's life.

        While the interpreter finalises it puts back the default action for signals that had
        a Python handler, so a late second Ctrl-C would end the process with status -2.
        """
        self._closing = True
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)

    def _on_sigint(self, signum, frame):
        if self.interrupted or self._closing:
            return
        self.interrupted = True
        raise KeyboardInterrupt


def run_node(name, make_node, args=None, interrupts=None, spin=None, before_destroy=None,
             interrupted_status=0):
    """Run one node from ``rclpy.init`` to ``rclpy.try_shutdown``; return the exit status.

    ``make_node()`` builds the node once ROS is initialised; ``spin(node)`` runs it (default
    ``rclpy.spin``) and may return an exit status (None: 0). Ctrl-C and an external shutdown end
    it with ``interrupted_status``. Bad start-up input (ROS arguments, a parameters file, a
    parameter value or type: ``ValueError``, ``ParameterException``) prints one line
    ``[name] error: ...`` on stderr and gives 1. Then, whatever ended it: every later SIGINT
    is ignored, ``before_destroy(node)`` runs (e.g. stopping a worker thread), the node is
    destroyed and ROS shut down. ``interrupts`` is the process's :class:`InterruptOnce`
    (default: a new one).
    """
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException

    interrupts = interrupts or InterruptOnce()
    if not init_ros(args, name):
        return 1
    node = None
    code = 0
    try:
        node = make_node()
        code = (spin or rclpy.spin)(node) or 0
    except (KeyboardInterrupt, ExternalShutdownException):
        code = interrupted_status
    except (ValueError, ParameterException) as error:
        # Invalid start-up parameter or model file: one clear line, no traceback.
        if rclpy.ok():
            print(f'[{name}] error: {error}', file=sys.stderr)
            code = 1
    except Exception:
        # A stop while starting (launch stopping a node whose partner failed): the signal
        # shuts the ROS context down, and creating the node on it then fails. That is part of
        # stopping, not an error.
        if rclpy.ok():
            raise
    finally:
        interrupts.closing()
        if node is not None:
            if before_destroy is not None:
                before_destroy(node)
            node.destroy_node()
        rclpy.try_shutdown()
        interrupts.done()
    return code


def _run(module_name):
    interrupts = InterruptOnce()
    try:
        module = importlib.import_module(module_name)
    except KeyboardInterrupt:
        return 0   # stopped before it started: nothing to clean up
    try:
        return module.main(interrupts=interrupts)
    except KeyboardInterrupt:
        # The first Ctrl-C can reach Python after the node already stopped for another reason
        # (rclpy's own handler shut the context down first, and the start-up failed on it):
        # it then lands in the clean-up. The process is stopping either way: no traceback.
        return 0


def segmenter():
    """Console script ``segmenter`` (``ros2 run flower_seg_ros segmenter``)."""
    return _run('flower_seg_ros.segmenter_node')


def bloom_mapper():
    """Console script ``bloom_mapper`` (``ros2 run flower_seg_ros bloom_mapper``)."""
    return _run('flower_seg_ros.bloom_mapper_node')


def image_player():
    """Console script ``image_player`` (``ros2 run flower_seg_ros image_player``)."""
    return _run('flower_seg_ros.image_player')
