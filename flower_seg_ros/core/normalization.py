"""Score normalization (Eq. 2 of the paper): a two-class softmax of (M_B, M_F).

For two classes the softmax reduces to a logistic function of the score difference,
``M~_F = 1 / (1 + exp(M_B - M_F))`` and ``M~_B = 1 / (1 + exp(M_F - M_B))``. This form never
produces NaN or inf for finite scores: an overflowing ``exp`` only drives a probability to
its correct limit 0. Both maps are computed from the difference directly, so a tiny
probability is kept as such instead of being lost in ``1 - p``. The maps are computed by one
compiled pass (numba, one ``exp`` per pixel) split across the CPUs: full-resolution maps of a
5184×3456 photo are 18 megapixels.
"""

from concurrent.futures import ThreadPoolExecutor
import os

from flower_seg_ros.core.validation import check_score_map
import numba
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
    if m_b.dtype not in (np.float32, np.float64) or m_f.dtype != m_b.dtype:
        dtype = np.result_type(m_b.dtype, m_f.dtype, np.float32)
        m_b, m_f = m_b.astype(dtype, copy=False), m_f.astype(dtype, copy=False)
    bg = np.empty(m_b.shape, np.float32)
    fg = np.empty(m_b.shape, np.float32)
    height = m_b.shape[0]
    chunks = min(os.cpu_count() or 1, max(1, m_b.size // _PIXELS_PER_THREAD))
    if chunks == 1:
        _softmax_rows(m_b, m_f, bg, fg, 0, height)
    else:
        bounds = np.linspace(0, height, chunks + 1).astype(np.int64)
        with ThreadPoolExecutor(chunks) as pool:
            list(pool.map(lambda c: _softmax_rows(m_b, m_f, bg, fg, bounds[c], bounds[c + 1]),
                          range(chunks)))
    return bg, fg


#: Below this many pixels per thread the maps are normalised on the calling thread. As
#: RGR's sets, the rows are split over ``os.cpu_count()`` threads at most.
_PIXELS_PER_THREAD = 1 << 18


@numba.njit(cache=True, nogil=True, fastmath={'nsz', 'arcp', 'contract'})
def _softmax_rows(m_b, m_f, bg, fg, start, stop):
    """Write the two-class softmax of rows ``start:stop`` into ``bg`` and ``fg`` (float32).

    With ``d = m_f - m_b``: for ``d >= 0``, ``e = exp(-d)`` (at most 1, never overflows),
    ``fg = 1 / (1 + e)`` and ``bg = e * fg``; for ``d < 0`` the same with the roles swapped.
    One ``exp`` per pixel, and the smaller probability is a product, not ``1 - p``, so a
    tiny probability stays as it is.
    """
    one = np.float32(1.0)
    for y in range(start, stop):
        for x in range(m_b.shape[1]):
            d = np.float32(m_f[y, x] - m_b[y, x])
            if d >= 0:
                e = np.exp(-d)
                big = one / (one + e)
                fg[y, x] = big
                bg[y, x] = e * big
            else:
                e = np.exp(d)
                big = one / (one + e)
                bg[y, x] = big
                fg[y, x] = e * big
