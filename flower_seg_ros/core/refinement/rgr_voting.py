"""RGR voting: the mean and spread of the per-set cluster votes."""

from concurrent.futures import ThreadPoolExecutor
import math

from flower_seg_ros.core.refinement.rgr_params import _BLOCKED
import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _combine(votes, template, flat_index, mean_out, spread_out, start, stop):
    """Mean and std over sets for packed pixels ``start:stop``, scattered to the image."""
    n_sets = votes.shape[0]
    for i in range(start, stop):
        if template[i] == _BLOCKED:
            continue
        s1 = 0.0
        s2 = 0.0
        for s in range(n_sets):
            v = np.float64(votes[s, i])
            s1 += v
            s2 += v * v
        mean = s1 / n_sets
        var = s2 / n_sets - mean * mean
        if var < 0.0:
            var = 0.0
        g = flat_index[i]
        mean_out[g] = mean
        spread_out[g] = math.sqrt(var)


def combine_votes(votes, packed, mean_vote, spread, n_threads):
    """Write the mean and the spread of ``votes`` ((sets, P) float32) into the image maps.

    ``packed`` is the :class:`~.rgr_regions.PackedCrops` the votes belong to; ``mean_vote``
    and ``spread`` are (H, W) float32 arrays, left as they are outside the packed pixels.
    """
    mean_flat = mean_vote.reshape(-1)
    spread_flat = spread.reshape(-1)
    bounds = np.linspace(0, packed.size, n_threads + 1).astype(np.int64)

    def combine(t):
        _combine(votes, packed.template, packed.flat_index, mean_flat, spread_flat, bounds[t],
                 bounds[t + 1])

    with ThreadPoolExecutor(n_threads) as pool:
        list(pool.map(combine, range(n_threads)))
