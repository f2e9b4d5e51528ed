"""The tests' wait limits, scaled from outside with ``FLOWER_SEG_TEST_TIME_FACTOR``.

Every limit that a test or a harness waits under (a ROS process coming up, a service answering,
a message arriving, a subprocess ending, the browser or the annotation server getting ready,
an exit within 2 s) goes through :func:`limit`, which multiplies it by the factor (default 1),
so a loaded machine relaxes them all without an edit: ``FLOWER_SEG_TEST_TIME_FACTOR=3
./scripts/test.sh``. The tests whose pass/fail depends on such limits carry the ``timing``
marker (``-m 'not timing'`` deselects them). The harnesses (``ros_harness``,
``annotate_harness``) scale the ``timeout`` they are given themselves: pass them the written
figure, and wrap only the limits given to other code (``subprocess``, Selenium, a deadline of
the test's own) in :func:`limit`. Fixed durations that are no limit (a pause to let discovery
settle, a publisher's period) are not scaled.
"""

import math
import os

ENV = 'FLOWER_SEG_TEST_TIME_FACTOR'


def factor():
    """Return the factor from the environment (1 when unset or empty).

    Raises:
        ValueError naming the variable when it is not a finite number > 0.
    """
    text = os.environ.get(ENV, '').strip()
    if not text:
        return 1.0
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f'{ENV}={text!r}: expected a number > 0 that multiplies every wait '
                         f'limit of the tests (1 = the limits as written, 3 on a loaded '
                         f'machine)')
    return value


def limit(seconds):
    """Return the wait limit ``seconds`` scaled by the factor."""
    return seconds * factor()
