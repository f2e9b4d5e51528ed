"""FLOWER_SEG_TEST_TIME_FACTOR scales the harnesses' wait limits (test/time_limits.py).

Checked on a fake clock and fake processes, so these tests are no timing tests themselves.
"""

import subprocess
import types

import annotate_harness
import conftest
import pytest
import ros_harness as rh
import time_limits


@pytest.mark.parametrize('text,expected', [(None, 1.0), ('', 1.0), ('2', 2.0), (' 3.5 ', 3.5),
                                           ('0.5', 0.5)])
def test_the_factor_comes_from_the_environment(monkeypatch, text, expected):
    if text is None:
        monkeypatch.delenv(time_limits.ENV, raising=False)
    else:
        monkeypatch.setenv(time_limits.ENV, text)
    assert time_limits.factor() == expected
    assert time_limits.limit(10.0) == pytest.approx(10.0 * expected)


@pytest.mark.parametrize('text', ['0', '-1', 'three', 'inf', 'nan'])
def test_a_bad_factor_stops_the_session_before_any_test(monkeypatch, text):
    monkeypatch.setenv(time_limits.ENV, text)
    with pytest.raises(ValueError, match=time_limits.ENV):
        time_limits.factor()
    with pytest.raises(pytest.UsageError, match=f'{time_limits.ENV}=.*number > 0'):
        conftest.pytest_configure(None)


class _FakeClock:
    """``time.monotonic`` that moves only when the fake executor spins."""

    def __init__(self):
        self.now = 1000.0

    def monotonic(self):
        return self.now


class _FakeExecutor:
    def __init__(self, clock):
        self.clock, self.spins = clock, 0

    def spin_once(self, timeout_sec):
        self.clock.now += timeout_sec
        self.spins += 1


def _spin_until_never(monkeypatch, timeout):
    """Return the fake seconds ``Client.spin_until`` spun for a predicate that never holds."""
    clock = _FakeClock()
    monkeypatch.setattr(rh, 'time', types.SimpleNamespace(monotonic=clock.monotonic))
    client = object.__new__(rh.Client)   # no ROS context: only the executor is used
    client.executor = _FakeExecutor(clock)
    start = clock.now
    assert client.spin_until(lambda: False, timeout) is False
    return clock.now - start


@pytest.mark.parametrize('factor', [1, 2, 3])
def test_the_client_deadline_grows_with_the_factor(monkeypatch, factor):
    monkeypatch.setenv(time_limits.ENV, str(factor))
    spun = _spin_until_never(monkeypatch, 5.0)
    # The loop stops at the first spin past the deadline (spins of 0.02 s).
    assert 5.0 * factor <= spun < 5.0 * factor + 0.05


class _FakeProcess:
    """A process that records the limits it is waited under and exits at once."""

    def __init__(self):
        self.returncode, self.waits, self.signals = None, [], []

    def poll(self):
        return self.returncode

    def send_signal(self, sig):
        self.signals.append(sig)

    def communicate(self, timeout=None):
        self.waits.append(timeout)
        self.returncode = 0
        return 'out', 'err'

    def wait(self, timeout=None):
        self.waits.append(timeout)
        self.returncode = 0
        return 0


def test_stop_process_waits_under_the_scaled_default_and_given_limits(monkeypatch):
    monkeypatch.setenv(time_limits.ENV, '2')
    process = _FakeProcess()
    assert rh.stop_process(process)[1:] == (0, 'out', 'err')
    process.returncode = None
    rh.stop_process(process, timeout=1.5)
    assert process.waits == [20.0, 3.0]


def test_the_annotation_server_start_up_limit_is_scaled(monkeypatch):
    # A server that never prints its address: the harness gives up at the scaled deadline.
    clock = _FakeClock()
    monkeypatch.setattr(annotate_harness, 'time',
                        types.SimpleNamespace(monotonic=clock.monotonic))

    class Silent(_FakeProcess):
        def __init__(self):
            super().__init__()
            self.stdout = types.SimpleNamespace(readline=self.readline, read=lambda: '',
                                                close=lambda: None)
            self.lines = 0

        def readline(self):
            clock.now += 1.0
            self.lines += 1
            return 'loading\n'

        def terminate(self):
            self.returncode = 0

    started = []

    def popen(*args, **kwargs):
        started.append(Silent())
        return started[-1]
    monkeypatch.setattr(annotate_harness, 'subprocess', types.SimpleNamespace(
        Popen=popen, PIPE=subprocess.PIPE, STDOUT=subprocess.STDOUT,
        TimeoutExpired=subprocess.TimeoutExpired))
    monkeypatch.setenv(time_limits.ENV, '3')
    with pytest.raises(AssertionError, match='did not start'):
        annotate_harness.AnnotateServer('folder', 'model.pt', timeout=10)
    assert started[0].lines == 30
    assert started[0].waits == [30.0]      # and stopping it waits under limit(10) too
