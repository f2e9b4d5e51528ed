"""RGR growth: the compiled SNIC-style region growing of one Monte Carlo seed set.

:func:`_grow_set` grows every crop packed by :func:`~.rgr_regions.pack_crops` from one draw
of seeds (:func:`_draw_seeds`) and writes each pixel's cluster vote; :func:`grow_sets` runs
the sets on a thread pool.
"""

from concurrent.futures import ThreadPoolExecutor
import threading

from flower_seg_ros.core.refinement.rgr_params import _BLOCKED, _FREE
from llvmlite import ir
import numba
from numba.core import cgutils, types
from numba.cpython.unsafe.numbers import trailing_zeros
from numba.extending import intrinsic
import numpy as np

#: Queue entries this far ahead of the one being popped have their pixel's records
#: prefetched (the pops jump across the crop, so most records are not in cache).
_PREFETCH_AHEAD = 6


@intrinsic
def _prefetch(typingctx, array, index):
    """Hint the CPU to fetch ``array[index]`` (1-D, no bounds check) into its caches."""
    signature = types.void(array, index)

    def codegen(context, builder, sig, args):
        array_type = sig.args[0]
        ary = context.make_array(array_type)(context, builder, args[0])
        pointer = cgutils.get_item_pointer2(
            context, builder, data=ary.data, shape=cgutils.unpack_tuple(builder, ary.shape),
            strides=cgutils.unpack_tuple(builder, ary.strides), layout=array_type.layout,
            inds=[args[1]], wraparound=False, boundscheck=False)
        byte_pointer = ir.PointerType(ir.IntType(8))
        i32 = ir.IntType(32)
        function = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.VoidType(), [byte_pointer, i32, i32, i32]),
            'llvm.prefetch.p0')
        # Read access, high temporal locality, data cache.
        builder.call(function, [builder.bitcast(pointer, byte_pointer), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return signature, codegen


#: Bucket queue: a key ``d`` goes to bucket ``(bits(float32(d)) >> 16) - _BUCKET_BASE``,
#: i.e. buckets are 1/128 of an octave of ``d`` wide (0.8 %, 0.4 % in colour distance)
#: between ``2**-10`` and ``2**22``; smaller keys share bucket 0, larger the last one.
_N_BUCKETS = 32 * 128
_BUCKET_BASE = 117 << 7
_DY = (-1, -1, -1, 0, 0, 1, 1, 1)
_DX = (-1, 0, 1, -1, 1, -1, 0, 1)
#: OpenCV's 8-bit L is ``L * 255 / 100``; squared scale back to CIE units.
_L_SCALE2 = (100.0 / 255.0) ** 2


@numba.njit(cache=True, nogil=True)
def _draw_seeds(n_candidates, uniforms):
    """Partial Fisher-Yates: ``len(uniforms)`` distinct indices below ``n_candidates``."""
    k = uniforms.shape[0]
    perm = np.empty(n_candidates, np.int32)
    for i in range(n_candidates):
        perm[i] = i
    for i in range(k):
        j = i + int(uniforms[i] * (n_candidates - i))
        if j >= n_candidates:
            j = n_candidates - 1
        tmp = perm[i]
        perm[i] = perm[j]
        perm[j] = tmp
    return perm[:k].copy()


#: Queue entries (int32 pixel indices) live in chunks of this many; a bucket is a linked
#: list of chunks, filled at its tail and emptied from its head (first in, first out).
_CHUNK = 64


@numba.njit(cache=True, nogil=True, error_model='numpy')
def _grow_set(template, colour, crops, candidates, uniforms, spatial_weight, out, rec, pool,
              chunk_next):
    """Grow one Monte Carlo set and write each pixel's cluster vote into ``out``.

    ``template`` holds ``_BLOCKED`` (-2) for pixels that may not be grown into and
    ``_FREE`` (-1) for the others; ``colour`` packs the 8-bit Lab colour and the vote flag
    of each pixel as ``L | a << 8 | b << 16 | v << 24``; ``crops`` rows are
    ``(start, stop, row stride)`` of each crop in the packed arrays (a pixel's crop
    coordinates follow from its index and the stride). Pixels never reached get their own
    vote; a crop without a pixel of vote 1 is not grown (all its votes are 0 either way).
    ``rec`` ((P, 2) int32), ``pool`` (int32, ``_CHUNK`` per chunk) and ``chunk_next``
    (int32, one per chunk) are work buffers, reused across sets. Returns 0, or -1 when
    ``pool`` ran out of chunks (``out`` is then incomplete: retry with more chunks).

    Per pixel the set keeps ``state`` (``>= 0``: cluster label; -1: free; -2: blocked;
    ``-3 - k``: offered to cluster ``k``) and ``best`` (the smallest offer so far),
    interleaved in ``rec`` for locality. An offer is queued only when it beats ``best``, so
    the first time a pixel leaves the queue it carries its smallest offer and its cluster is
    the one in ``state``; later (stale) entries are skipped, as in SNIC. Distances are
    float32. The queue is a bucket queue with 0.8 % wide buckets in ``d`` (first in, first
    out within a bucket): it orders pixels as SNIC's exact queue except between offers that
    differ by less than a bucket width (0.4 % in colour distance, finer than the 8-bit Lab
    input); the tests compare it with an exact heapq SNIC. Crops do not touch (growth
    cannot leave a component), so they are grown one by one. No array is allocated or
    rebound inside the loop: rebinding an array variable there makes numba count
    references on every iteration, which cost half of the time of an earlier version.
    Pixel indices are unsigned (no negative-index wraparound code), ``rec`` is addressed
    flat, and crop rows come from a float reciprocal of the stride (no 64-bit division).
    Blocked, seed and labelled pixels have ``best = -inf``, so the single test
    ``d < best`` rejects them; the eight tests are made without branching and only the
    offers that pass take one. The records of the queue entry ``_PREFETCH_AHEAD`` behind
    the one popped are prefetched: pops jump across the crop, and waiting for memory was
    about half of the time on a large crop.
    """
    n_pix = template.shape[0]
    flat = rec.reshape(-1)
    recf = flat.view(np.float32)
    for i in range(n_pix):
        t = template[i]
        flat[2 * i] = t
        recf[2 * i + 1] = -np.inf if t == _BLOCKED else np.inf
    seeds = candidates[_draw_seeds(candidates.shape[0], uniforms)]
    k_seeds = seeds.shape[0]
    # Cluster record: L, a, b (8-bit Lab units), x, y (crop coordinates), count, votes.
    cent = np.zeros((k_seeds, 8), np.float32)
    # Mark the seeds; they are numbered in packed order when their crop starts, so that
    # the clusters of neighbouring pixels have neighbouring records in ``cent``.
    for s in range(k_seeds):
        flat[2 * seeds[s]] = 0
        recf[2 * seeds[s] + 1] = -np.inf
    next_label = 0
    key32 = np.zeros(1, np.float32)
    key_bits = key32.view(np.int32)
    w = np.float32(spatial_weight)
    ls2 = np.float32(_L_SCALE2)
    fdy = np.array(_DY, np.float32)
    fdx = np.array(_DX, np.float32)
    offsets = np.empty(8, np.int64)
    dist8 = np.empty(8, np.float32)
    # Per bucket: head chunk and read position, tail chunk and write position.
    head_chunk = np.full(_N_BUCKETS, -1, np.int32)
    head_pos = np.zeros(_N_BUCKETS, np.int32)
    tail_chunk = np.full(_N_BUCKETS, -1, np.int32)
    tail_pos = np.zeros(_N_BUCKETS, np.int32)
    nonempty = np.zeros(_N_BUCKETS // 64, np.uint64)
    one = np.uint64(1)
    all_bits = ~np.uint64(0)
    n_chunks = chunk_next.shape[0]
    for c in range(crops.shape[0]):
        start, stop, stride = crops[c, 0], crops[c, 1], crops[c, 2]
        has_vote = False
        for i in range(start, stop):
            if colour[i] >> 24:
                has_vote = True
                break
        if not has_vote:
            # No pixel of the crop has S > tau0: every cluster would vote 0 and so would
            # every pixel left unreached, so growth cannot change the crop's votes. Unmark
            # its seeds so that they too take their own (zero) vote.
            for i in range(start, stop):
                if flat[2 * i] == 0:
                    flat[2 * i] = _FREE
            continue
        for o in range(8):
            offsets[o] = _DY[o] * stride + _DX[o]
        inv_stride = 1.0 / stride
        n_alloc = 0
        free_chunk = -1
        live = 0
        cur = _N_BUCKETS
        # Seeds leave the queue first (key 0); then the queue holds the offers.
        first = True
        i = start
        while True:
            if first:
                while i < stop and flat[2 * i] < 0:
                    i += 1
                if i == stop:
                    first = False
                    continue
                k = next_label
                next_label += 1
                flat[2 * i] = k
                col = colour[i]
                loc = i - start
                yy = np.int64(np.float64(loc) * inv_stride)
                xx = loc - yy * stride
                if xx < 0:
                    yy -= 1
                    xx += stride
                elif xx >= stride:
                    yy += 1
                    xx -= stride
                cent[k, 0] = col & 255
                cent[k, 1] = (col >> 8) & 255
                cent[k, 2] = (col >> 16) & 255
                cent[k, 3] = xx
                cent[k, 4] = yy
                cent[k, 5] = 1.0
                cent[k, 6] = (col >> 24) & 255
                pix = np.uint64(i)
                i += 1
            else:
                if live == 0:
                    break
                word_index = cur >> 6
                word = nonempty[word_index] & (all_bits << np.uint64(cur & 63))
                while word == 0:
                    word_index += 1
                    word = nonempty[word_index]
                cur = (word_index << 6) + trailing_zeros(word)
                hc = head_chunk[cur]
                hp = head_pos[cur]
                pix = np.uint64(pool[hc * _CHUNK + hp])
                if hp + _PREFETCH_AHEAD < _CHUNK:
                    # Past the bucket's tail the slot holds an old entry or garbage: a
                    # prefetch never faults, so a wasted hint is all that costs.
                    ahead = np.int64(pool[hc * _CHUNK + hp + _PREFETCH_AHEAD])
                    _prefetch(flat, 2 * (ahead - stride))
                    _prefetch(flat, 2 * ahead)
                    _prefetch(flat, 2 * (ahead + stride))
                    _prefetch(colour, ahead - stride)
                    _prefetch(colour, ahead)
                    _prefetch(colour, ahead + stride)
                hp += 1
                if hc == tail_chunk[cur] and hp == tail_pos[cur]:
                    chunk_next[hc] = free_chunk
                    free_chunk = hc
                    head_chunk[cur] = -1
                    tail_chunk[cur] = -1
                    nonempty[word_index] &= ~(one << np.uint64(cur & 63))
                elif hp == _CHUNK:
                    head_chunk[cur] = chunk_next[hc]
                    head_pos[cur] = 0
                    chunk_next[hc] = free_chunk
                    free_chunk = hc
                else:
                    head_pos[cur] = hp
                live -= 1
                v = flat[2 * pix]
                if v >= 0:
                    continue
                k = -3 - v
                flat[2 * pix] = k
                recf[2 * pix + 1] = -np.inf
                col = colour[pix]
                loc = np.int64(pix) - start
                yy = np.int64(np.float64(loc) * inv_stride)
                xx = loc - yy * stride
                if xx < 0:
                    yy -= 1
                    xx += stride
                elif xx >= stride:
                    yy += 1
                    xx -= stride
                n = cent[k, 5] + np.float32(1.0)
                inv = np.float32(1.0) / n
                cent[k, 0] += (np.float32(col & 255) - cent[k, 0]) * inv
                cent[k, 1] += (np.float32((col >> 8) & 255) - cent[k, 1]) * inv
                cent[k, 2] += (np.float32((col >> 16) & 255) - cent[k, 2]) * inv
                cent[k, 3] += (np.float32(xx) - cent[k, 3]) * inv
                cent[k, 4] += (np.float32(yy) - cent[k, 4]) * inv
                cent[k, 5] = n
                cent[k, 6] += np.float32((col >> 24) & 255)
            c0 = cent[k, 0]
            c1 = cent[k, 1]
            c2 = cent[k, 2]
            py = np.float32(yy) - cent[k, 4]
            px = np.float32(xx) - cent[k, 3]
            # All eight distances first, then the offers that beat the neighbour's best, in
            # neighbour order: one data-dependent branch per offer, not per neighbour.
            for o in range(8):
                j = np.uint64(np.int64(pix) + offsets[o])
                col = colour[j]
                d0 = np.float32(col & 255) - c0
                d1 = np.float32((col >> 8) & 255) - c1
                d2 = np.float32((col >> 16) & 255) - c2
                dy = py + fdy[o]
                dx = px + fdx[o]
                dist8[o] = ls2 * d0 * d0 + d1 * d1 + d2 * d2 + w * (dx * dx + dy * dy)
            better = 0
            for o in range(8):
                j = np.uint64(np.int64(pix) + offsets[o])
                better |= np.int64(dist8[o] < recf[2 * j + 1]) << o
            while better != 0:
                o = trailing_zeros(better)
                better &= better - 1
                j = np.uint64(np.int64(pix) + offsets[o])
                d = dist8[o]
                recf[2 * j + 1] = d
                flat[2 * j] = -3 - k
                key32[0] = d
                b = (key_bits[0] >> 16) - _BUCKET_BASE
                if b < 0:
                    b = 0
                elif b >= _N_BUCKETS:
                    b = _N_BUCKETS - 1
                tc = tail_chunk[b]
                tp = tail_pos[b]
                if tc < 0 or tp == _CHUNK:
                    if free_chunk >= 0:
                        nc = free_chunk
                        free_chunk = chunk_next[nc]
                    elif n_alloc < n_chunks:
                        nc = n_alloc
                        n_alloc += 1
                    else:
                        return -1
                    chunk_next[nc] = -1
                    if tc < 0:
                        head_chunk[b] = nc
                        head_pos[b] = 0
                        nonempty[b >> 6] |= one << np.uint64(b & 63)
                    else:
                        chunk_next[tc] = nc
                    tc = nc
                    tp = 0
                    tail_chunk[b] = nc
                pool[tc * _CHUNK + tp] = np.int32(j)
                tail_pos[b] = tp + 1
                live += 1
                if b < cur:
                    cur = b
    frac = np.empty(k_seeds, np.float32)
    for s in range(k_seeds):
        frac[s] = cent[s, 6] / cent[s, 5]
    for i in range(n_pix):
        v = flat[2 * i]
        if v >= 0:
            out[i] = frac[v]
        elif v != _BLOCKED:
            out[i] = np.float32((colour[i] >> 24) & 255)
    return 0


def grow_sets(packed, uniforms, spatial_weight, n_threads):
    """Grow one set per entry of ``uniforms`` on ``n_threads`` threads; return the votes.

    ``packed`` is a :class:`~.rgr_regions.PackedCrops` with its colour; ``uniforms[s]`` are
    the uniform draws of set ``s`` (one per seed). Returns (sets, P) float32 votes.
    """
    n_pix = packed.size
    votes = np.empty((len(uniforms), n_pix), np.float32)
    buffers = threading.local()

    def grow(s):
        # Work buffers per thread, reused by the sets it runs (fresh pages cost faults).
        if not hasattr(buffers, 'rec'):
            buffers.rec = np.empty((n_pix, 2), np.int32)
            buffers.chunks = n_pix // _CHUNK + _N_BUCKETS
            buffers.pool = None
        while True:
            if buffers.pool is None or buffers.chunk_next.shape[0] < buffers.chunks:
                buffers.pool = np.empty(buffers.chunks * _CHUNK, np.int32)
                buffers.chunk_next = np.empty(buffers.chunks, np.int32)
            if _grow_set(packed.template, packed.colour, packed.crops, packed.candidates,
                         uniforms[s], spatial_weight, votes[s], buffers.rec, buffers.pool,
                         buffers.chunk_next) == 0:
                return
            buffers.chunks *= 2

    with ThreadPoolExecutor(n_threads) as pool:
        list(pool.map(grow, range(len(uniforms))))
    return votes
