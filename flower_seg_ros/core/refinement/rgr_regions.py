"""RGR regions: thresholds, distance, far background, crops, skeletons and packing.

Everything here is defined on the foreground score ``S`` (see :func:`rgr_regions` and
:mod:`.rgr`). :func:`pack_crops` copies the crops around the non-far region into the flat
arrays that the growth kernel (:mod:`.rgr_growing`) works on.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
from flower_seg_ros.core.refinement.rgr_params import (
    _as_score, _BLOCKED, _check_params, _FREE, _Radii, RGRParams, RGRRegions)
from flower_seg_ros.core.validation import check_score_map
import numba
import numpy as np
from skimage.morphology import skeletonize

#: Side of the blocks that group the non-far region into crops.
_BLOCK = 8


def _far_background(fg_score, params, radii):
    """Return ``(dist, far)``: L1 distance to ``S > tau_b`` (float32) and far (uint8).

    ``dist > 10`` is the distance part of ``R_B``: an L1 (city block) distance above ``n``
    is exactly "not reached by ``n`` dilations with the 3x3 cross". ``None, None`` when no
    pixel has ``S > tau_b`` (everything is far background).
    """
    clear = (fg_score <= params.tau_b).astype(np.uint8)
    if clear.all():
        return None, None
    dist = cv2.distanceTransform(clear, cv2.DIST_L1, 3)
    rb_dist = (dist > radii.bg_dilation).astype(np.uint8)
    if radii.far_margin > 1:
        kernel = np.ones((radii.far_margin, radii.far_margin), np.uint8)
        far = cv2.erode(rb_dist, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=1)
    else:
        far = rb_dist
    return dist, far


def _non_far_components(far):
    """Group the non-far region into crops; return ``(block labels, boxes)``.

    The non-far mask is reduced to 8x8 blocks (a block is non-far if any pixel is) and the
    blocks' 8-connected components are labelled: each pixel-level component lies inside
    one block component, so growth never crosses from one crop to another. ``boxes`` rows
    are ``(y0, y1, x0, x1, label)`` in pixels.
    """
    h, w = far.shape
    hb, wb = -(-h // _BLOCK), -(-w // _BLOCK)
    non_far = cv2.copyMakeBorder((far == 0).astype(np.uint8) * 255, 0, hb * _BLOCK - h, 0,
                                 wb * _BLOCK - w, cv2.BORDER_CONSTANT, value=0)
    blocks = (cv2.resize(non_far, (wb, hb), interpolation=cv2.INTER_AREA) > 0).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(blocks, connectivity=8,
                                                           ltype=cv2.CV_32S)
    boxes = np.array([(y * _BLOCK, min(h, (y + bh) * _BLOCK), x * _BLOCK,
                       min(w, (x + bw) * _BLOCK), label)
                      for label, (x, y, bw, bh, _) in enumerate(stats[1:n], start=1)],
                     np.int64).reshape(-1, 5)
    return labels, boxes


def _crop_regions(fg_score, dist, box, params, radii):
    """Return ``(R_F thinned, band skeleton)`` as bool arrays on the crop ``box``.

    ``R_B`` on the crop is ``dist > radii.bg_dilation`` OR the band skeleton.
    """
    dtype = fg_score.dtype.type
    top, bottom, left, right = (int(v) for v in box[:4])
    rf, band, box = _box_masks(fg_score, dist, top, bottom, left, right,
                               dtype(params.tau_f_value), dtype(params.tau_b),
                               radii.bg_band)
    rf_thin = np.zeros(rf.shape, bool)
    y0, y1, x0, x1 = box
    if y1 > y0:
        # On the tight box of R_F (plus a ring of non-R_F pixels where the crop allows) the
        # erosion and the thinning are the same as on the whole crop. Erosion by the cross,
        # n times == L1 distance to the nearest non-R_F pixel above n (outside the image
        # counts as R_F, as for cv2.erode's default border).
        sub = np.ascontiguousarray(rf[y0:y1, x0:x1])
        rf_thin[y0:y1, x0:x1] = (cv2.distanceTransform(sub, cv2.DIST_L1, 3)
                                 > radii.fg_erosion)
        _add_skeleton(sub, rf_thin[y0:y1, x0:x1])
    return rf_thin, _thin(band)


def _add_skeleton(mask, out):
    """OR the skeleton of the uint8 ``mask`` into the bool array ``out`` (same shape).

    The skeleton is :func:`skimage.morphology.skeletonize`, run per 8-connected component on
    the component's box plus a one-pixel ring: it decides each pixel from its 3x3
    neighbourhood, which never holds pixels of another component, so this equals
    skeletonising the whole mask while thinning only where the components are.
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8,
                                                           ltype=cv2.CV_32S)
    h, w = mask.shape
    for i in range(1, n):
        x, y, bw, bh = (int(v) for v in stats[i, :4])
        y0, y1, x0, x1 = max(0, y - 1), min(h, y + bh + 1), max(0, x - 1), min(w, x + bw + 1)
        out[y0:y1, x0:x1] |= skeletonize(labels[y0:y1, x0:x1] == i)


def rgr_regions(fg_score, params=RGRParams()):
    """Compute the RGR regions of a foreground score map.

    Parameters
    ----------
    fg_score : (H, W) ndarray of float
        Normalised foreground score ``S``, finite, in [0, 1].
    params : RGRParams, optional
        Thresholds and far-background margin.

    Returns
    -------
    regions : RGRRegions
        Vote map, thinned ``R_F``, ``R_B``, far background and seed candidates.

    Raises
    ------
    ValueError
        If ``fg_score`` is not a finite 2-D float array in [0, 1] or ``params`` is not an
        :class:`RGRParams`.

    Notes
    -----
    The skeleton of ``R_F`` is :func:`skimage.morphology.skeletonize` on the box around
    ``R_F``; the skeleton of the background is a Zhang-Suen thinning (:func:`thin`), which
    only examines boundary pixels and so stays cheap on the large background band. For
    small flowers the skeleton is most of their seeds, so its exact form matters: it
    decides how many clusters a small flower starts with. The skeleton of ``S <= tau_b`` is
    computed on that set intersected with ``BG_SKELETON_BAND`` (30) cross dilations of
    ``S > tau_b``, and only inside the crops around the non-far region. This bounds the
    thinning to a few iterations; only the skeleton's part within
    ``BG_DILATION_ITERATIONS`` (10) of ``S > tau_b`` can change ``R_B``, and there the
    band's skeleton follows the full one (the medial lines of gaps narrower than about
    20 px between detections). The far background is the erosion of the distance part of
    ``R_B`` only: a skeleton pixel lies within 10 px of a pixel with ``S > tau_b``, so for
    ``far_margin > 21`` it could not change the erosion anyway.
    """
    check_score_map(fg_score, name='fg_score', unit_interval=True)
    _check_params(params)
    fg_score = _as_score(fg_score)
    shape = fg_score.shape
    foreground = np.zeros(shape, bool)
    radii = _Radii.scaled(params, 1.0)
    dist, far = _far_background(fg_score, params, radii)
    if dist is None:
        background = np.ones(shape, bool)
        return RGRRegions(vote=np.zeros(shape, bool), foreground=foreground,
                          background=background, far=background.copy(),
                          seeds=np.zeros(shape, bool))
    background = dist > radii.bg_dilation
    _, boxes = _non_far_components(far)
    for y0, y1, x0, x1, _ in boxes:
        rf_thin, band_skeleton = _crop_regions(fg_score, dist, (y0, y1, x0, x1), params,
                                               radii)
        foreground[y0:y1, x0:x1] |= rf_thin
        background[y0:y1, x0:x1] |= band_skeleton
    far = far > 0
    seeds = (background & ~far) | foreground
    return RGRRegions(vote=fg_score > params.tau0, foreground=foreground,
                      background=background, far=far, seeds=seeds)


def thin(mask):
    """Skeletonise a binary mask by Zhang-Suen thinning.

    Parameters
    ----------
    mask : (H, W) ndarray of bool or uint8
        The set to thin; pixels outside the array count as background.

    Returns
    -------
    skeleton : (H, W) ndarray of bool
        A one-pixel-wide, 8-connected subset of ``mask`` with the topology of ``mask``.

    Notes
    -----
    Zhang and Suen, "A fast parallel algorithm for thinning digital patterns", CACM 1984.
    Only pixels on the current boundary are examined in each sub-iteration, so the cost
    follows the area removed rather than ``H * W`` times the number of iterations.
    """
    return _thin(np.asarray(mask).astype(np.uint8))


@numba.njit(cache=True, nogil=True)
def _thin(mask):
    """Zhang-Suen thinning of a uint8 mask (outside is background); bool skeleton."""
    h, w = mask.shape
    wp = w + 2
    img = np.zeros((h + 2) * wp, np.uint8)
    n_set = 0
    for y in range(h):
        for x in range(w):
            if mask[y, x]:
                img[(y + 1) * wp + x + 1] = 1
                n_set += 1
    listed = np.zeros(img.shape[0], np.uint8)
    cand = np.empty(n_set, np.int64)
    n_cand = 0
    offs = np.array([-wp, -wp + 1, 1, wp + 1, wp, wp - 1, -1, -wp - 1])
    for p in range(img.shape[0]):
        if img[p]:
            for o in range(8):
                if not img[p + offs[o]]:
                    cand[n_cand] = p
                    n_cand += 1
                    listed[p] = 1
                    break
    delete = np.empty(n_set, np.int64)
    nb = np.empty(8, np.uint8)
    changed = True
    while changed:
        changed = False
        for step in range(2):
            n_del = 0
            for c in range(n_cand):
                p = cand[c]
                count = 0
                for o in range(8):
                    nb[o] = img[p + offs[o]]
                    count += nb[o]
                if count < 2 or count > 6:
                    continue
                transitions = 0
                for o in range(8):
                    if nb[o] == 0 and nb[(o + 1) % 8] == 1:
                        transitions += 1
                if transitions != 1:
                    continue
                # nb: 0 = P2 (north), 1 = P3, 2 = P4 (east), 3 = P5, 4 = P6 (south), 5 = P7,
                # 6 = P8 (west), 7 = P9.
                if step == 0:
                    if nb[0] * nb[2] * nb[4] or nb[2] * nb[4] * nb[6]:
                        continue
                else:
                    if nb[0] * nb[2] * nb[6] or nb[0] * nb[4] * nb[6]:
                        continue
                delete[n_del] = p
                n_del += 1
            if n_del == 0:
                continue
            changed = True
            for d in range(n_del):
                img[delete[d]] = 0
            # Keep the surviving candidates, then add the set neighbours of removed pixels.
            kept = 0
            for c in range(n_cand):
                if img[cand[c]]:
                    cand[kept] = cand[c]
                    kept += 1
            n_cand = kept
            for d in range(n_del):
                p = delete[d]
                for o in range(8):
                    q = p + offs[o]
                    if img[q] and not listed[q]:
                        listed[q] = 1
                        cand[n_cand] = q
                        n_cand += 1
    out = np.empty((h, w), np.bool_)
    for y in range(h):
        for x in range(w):
            out[y, x] = img[(y + 1) * wp + x + 1] != 0
    return out


@numba.njit(cache=True, nogil=True)
def _box_masks(score, dist, top, bottom, left, right, tau_f, tau_b, band_width):
    """Return the crop masks ``S > tau_f`` and ``S <= tau_b and dist <= band_width``.

    Both are uint8 arrays of the crop ``[top:bottom, left:right]``; the third output is the
    box ``(y0, y1, x0, x1)`` of the first mask grown by one pixel (empty when it is empty).
    """
    h, w = bottom - top, right - left
    rf = np.zeros((h, w), np.uint8)
    band = np.zeros((h, w), np.uint8)
    y0, y1, x0, x1 = h, -1, w, -1
    for y in range(h):
        for x in range(w):
            v = score[top + y, left + x]
            if v > tau_f:
                rf[y, x] = 1
                y0 = min(y0, y)
                y1 = max(y1, y)
                x0 = min(x0, x)
                x1 = max(x1, x)
            elif v <= tau_b and dist[top + y, left + x] <= band_width:
                band[y, x] = 1
    if y1 < 0:
        return rf, band, (0, 0, 0, 0)
    return rf, band, (max(0, y0 - 1), min(h, y1 + 2), max(0, x0 - 1), min(w, x1 + 2))


@numba.njit(cache=True, nogil=True)
def _pack_box(image, fg_score, tau0, dist, far, block_labels, label, rf_thin, band_skeleton,
              y0, x0, base, template, rgb, seed_flag, vflag, flat_index, bg_dilation):
    """Copy one crop into the packed arrays at ``base``, with a one-pixel blocked border.

    The crop starts at ``(y0, x0)`` of the full-size arrays and has the shape of
    ``rf_thin``. A pixel is free when it is not far and its 8x8 block has ``label``; it is
    a seed candidate when it is in ``R_F`` (thinned) or ``R_B``.
    """
    h, w = rf_thin.shape
    wp = w + 2
    width = image.shape[1]
    for yy in range(h + 2):
        for xx in range(wp):
            p = base + yy * wp + xx
            template[p] = _BLOCKED
    for y in range(h):
        gy = y0 + y
        by = gy >> 3
        row = base + (y + 1) * wp + 1
        for x in range(w):
            gx = x0 + x
            if far[gy, gx] or block_labels[by, gx >> 3] != label:
                continue
            p = row + x
            template[p] = _FREE
            rgb[p, 0] = image[gy, gx, 0]
            rgb[p, 1] = image[gy, gx, 1]
            rgb[p, 2] = image[gy, gx, 2]
            vflag[p] = fg_score[gy, gx] > tau0
            seed_flag[p] = (rf_thin[y, x] or band_skeleton[y, x]
                            or dist[gy, gx] > bg_dilation)
            flat_index[p] = gy * width + gx


@numba.njit(cache=True, nogil=True)
def _pack_colour(lab, vflag, template, colour):
    for p in range(colour.shape[0]):
        if template[p] == _FREE:
            colour[p] = (np.int32(lab[p, 0]) | (np.int32(lab[p, 1]) << 8)
                         | (np.int32(lab[p, 2]) << 16) | (np.int32(vflag[p]) << 24))


@dataclass
class PackedCrops:
    """The crops around the non-far region, flattened for the growth kernel.

    Each crop is stored row by row with a one-pixel blocked border; ``crops`` rows are
    ``(start, stop, row stride)`` into the flat arrays.

    Attributes
    ----------
    template : ndarray of int32
        ``_FREE`` for a pixel growth may enter, ``_BLOCKED`` for the others.
    rgb : (P, 3) ndarray of uint8
        The image's colour of each free pixel.
    vflag : ndarray of uint8
        The vote flag ``S > tau0`` of each free pixel.
    flat_index : ndarray of int64
        The pixel's index in the flattened full-size image.
    candidates : ndarray of int32
        Flat indices of the seed candidates ``R_H``.
    crops : (C, 3) ndarray of int64
        ``(start, stop, stride)`` per crop.
    colour : ndarray of int32 or None
        ``L | a << 8 | b << 16 | v << 24`` (8-bit Lab and the vote flag) once
        :meth:`add_colour` has run.
    """

    template: np.ndarray
    rgb: np.ndarray
    vflag: np.ndarray
    flat_index: np.ndarray
    candidates: np.ndarray
    crops: np.ndarray
    colour: np.ndarray = None

    @property
    def size(self):
        """Number of packed pixels (free and blocked)."""
        return self.template.shape[0]

    def add_colour(self):
        """Convert the packed RGB to 8-bit CIELAB and pack it with the vote flags."""
        lab = cv2.cvtColor(self.rgb.reshape(-1, 1, 3), cv2.COLOR_RGB2LAB).reshape(-1, 3)
        self.colour = np.zeros(self.size, np.int32)
        _pack_colour(lab, self.vflag, self.template, self.colour)


def pack_crops(image, fg_score, dist, far, params, radii, n_threads):
    """Compute the regions crop by crop and pack the crops; return :class:`PackedCrops`.

    ``dist`` and ``far`` come from :func:`_far_background`; the crops are packed on
    ``n_threads`` threads, largest first so that the threads finish together.
    """
    block_labels, boxes = _non_far_components(far)
    sizes = (boxes[:, 1] - boxes[:, 0] + 2) * (boxes[:, 3] - boxes[:, 2] + 2)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    n_pix = int(offsets[-1])
    template = np.empty(n_pix, np.int32)
    rgb = np.zeros((n_pix, 3), np.uint8)
    seed_flag = np.zeros(n_pix, np.uint8)
    vflag = np.zeros(n_pix, np.uint8)
    flat_index = np.zeros(n_pix, np.int64)
    tau0 = fg_score.dtype.type(params.tau0)

    def pack(c):
        y0, y1, x0, x1, label = boxes[c]
        rf_thin, band_skeleton = _crop_regions(fg_score, dist, (y0, y1, x0, x1), params,
                                               radii)
        _pack_box(image, fg_score, tau0, dist, far, block_labels, label, rf_thin,
                  band_skeleton, y0, x0, offsets[c], template, rgb, seed_flag, vflag,
                  flat_index, radii.bg_dilation)

    with ThreadPoolExecutor(n_threads) as pool:
        list(pool.map(pack, np.argsort(-sizes, kind='stable')))
    crops = np.stack([offsets[:-1], offsets[1:], boxes[:, 3] - boxes[:, 2] + 2], 1)
    return PackedCrops(template=template, rgb=rgb, vflag=vflag, flat_index=flat_index,
                       candidates=np.flatnonzero(seed_flag).astype(np.int32), crops=crops)
