"""Score normalization (Eq. 2 of the paper): a two-class softmax of (M_B, M_F).

For two classes the softmax reduces to a logistic function of the score difference,
``M~_F = 1 / (1 + exp(M_B - M_F))`` and ``M~_B = 1 / (1 + exp(M_F - M_B))``. This form never
produces NaN or inf for finite scores: an overflowing ``exp`` only drives a probability to
its correct limit 0. Both maps are computed from the difference directly, so a tiny
probability is kept as such instead of being lost in ``1 - p``.
"""

from flower_seg_ros.core.validation import check_score_map
import numpy as np


def softmax_scores(m_b, m_f):
    """Normalize raw background/foreground score maps into probabilities (Eq. 2).

    Args:
        m_b: H×W float array, fused background scores M_B (finite).
        m_f: H×W float array, fused foreground scores M_F (finite, same shape).

    Returns:
        ``(bg, fg)`` float32 H×W arrays with ``bg + fg == 1`` (to float32 rounding) and
        values in [0, 1].

    Raises:
        ValueError: naming ``m_b`` or ``m_f`` if an input is not a finite 2-D float array or
            the shapes differ.
    """
    check_score_map(m_b, name='m_b')
    check_score_map(m_f, shape=m_b.shape, name='m_f')
    # The difference is taken in the inputs' own precision (float32 for network output). Two
    # finite inputs can only overflow to a correctly signed infinity, whose logistic is 0 or 1.
    dtype = np.result_type(m_b.dtype, m_f.dtype, np.float32)
    with np.errstate(over='ignore'):
        diff = np.subtract(m_f, m_b, dtype=dtype)
        if dtype != np.float32:
            diff = diff.astype(np.float32)
    return _logistic(-diff), _logistic(diff)


def _logistic(x):
    """Return float32 ``1 / (1 + exp(-x))`` for a float32 array ``x``.

    ``exp(-x)`` overflows to inf for very negative ``x``; ``1 / (1 + inf)`` is then the
    correct limit 0, so the overflow is harmless and silenced (as is underflow to 0).
    Several times faster than ``scipy.special.expit`` on float32 maps.
    """
    with np.errstate(over='ignore', under='ignore'):
        e = np.exp(-x)
    e += 1.0
    np.reciprocal(e, out=e)
    return e
