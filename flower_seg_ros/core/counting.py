"""Flower counting (bloom intensity) from a refined flower mask.

Instances are the 8-connected components of the mask with at least ``min_area`` pixels.
Optionally, components made of several touching flowers are split: the Euclidean distance
transform of the component has one regional maximum per roughly round flower, and maxima
that stand out by at least ``split_depth`` pixels above the saddle that joins them seed a
watershed of the negated distance (Beucher's classic distance-transform watershed). A
split is accepted only if every piece keeps at least ``min_area`` pixels; otherwise the
component stays whole.

Alternatively (``markers``), components are divided among the seeds they contain: the
pipeline passes the CNN's own detections ``S > tau0``, so RGR decides each flower's extent
while the detections decide how many flowers a merged region holds. RGR grows regions along
colour, and two blossoms a few pixels apart often end up in one region.
"""

from dataclasses import dataclass

from flower_seg_ros.core.defaults import DEFAULT_SPLIT_DEPTH
from flower_seg_ros.core.validation import check_binary_mask, check_int, check_range
import numpy as np
from scipy import ndimage

_EIGHT = np.ones((3, 3), dtype=bool)


#: The class of every flower detection (``vision_msgs`` ``class_id``): the node's ``detections``
#: and those of ``flower-seg segment --write-bag``.
FLOWER_CLASS = 'flower'


@dataclass(frozen=True)
class FlowerInstance:
    """One counted flower."""

    area: int  # pixels
    centroid: tuple  # (row, col) float
    bbox: tuple  # (y0, x0, y1, x1), half-open


def pixel_box(bbox):
    """Return a flower's half-open ``bbox`` as ``((x, y) centre, (size_x, size_y))`` in pixels.

    ``bbox`` is a :class:`FlowerInstance`'s ``(y0, x0, y1, x1)``. Pixel-centre convention (x =
    column, y = row, pixel (r, c) centred at (c, r)): rows ``y0 .. y1 - 1`` and columns
    ``x0 .. x1 - 1`` have their edges at ``x0 - 0.5`` and ``x1 - 0.5`` (``y`` alike), so the
    centre is ``((x0 + x1) / 2 - 0.5, (y0 + y1) / 2 - 0.5)`` and the size
    ``(x1 - x0, y1 - y0)``. A one-pixel flower at (r, c): centre (c, r), size (1, 1).
    """
    y0, x0, y1, x1 = (int(v) for v in bbox)
    return ((x0 + x1) / 2.0 - 0.5, (y0 + y1) / 2.0 - 0.5), (float(x1 - x0), float(y1 - y0))


@dataclass(frozen=True)
class FlowerCount:
    """The flower instances found in a mask."""

    count: int
    instances: tuple  # of FlowerInstance, in label order (label i + 1 = instances[i])
    labels: np.ndarray  # int32 H×W, 0 = background, i + 1 = instances[i]

    @property
    def areas(self):
        """Return the instance areas as an int64 array."""
        return np.array([inst.area for inst in self.instances], dtype=np.int64)

    @property
    def centroids(self):
        """Return the instance centroids as an (n, 2) float64 array of (row, col)."""
        return np.array([inst.centroid for inst in self.instances],
                        dtype=np.float64).reshape(-1, 2)


def instance_means(count, values):
    """Return the mean of a score map over each counted flower's pixels.

    Args:
        count: :class:`FlowerCount` (its ``labels``: 0 = background, ``i + 1`` = the pixels of
            ``instances[i]``, each label non-empty).
        values: H×W score map of ``count.labels``' shape, e.g. the pipeline's softmax flower
            probability ``SegmentationResult.scores.fg`` (then every mean is in [0, 1]).

    Returns:
        float64 array of ``count.count`` entries, in the order of ``count.instances``: entry
        ``i`` = the sum of ``values`` over the pixels labelled ``i + 1`` divided by their
        number (``instances[i].area``). Empty for no instances.
    """
    values = np.asarray(values)
    labels = count.labels
    if values.shape != labels.shape:
        raise ValueError(f'values: expected shape {labels.shape}, got {values.shape}')
    n = int(count.count)
    if n == 0:
        return np.zeros(0, dtype=np.float64)
    flat = labels.reshape(-1)
    where = np.flatnonzero(flat)
    which = flat[where]
    sums = np.bincount(which, weights=values.reshape(-1)[where].astype(np.float64),
                       minlength=n + 1)
    areas = np.bincount(which, minlength=n + 1)
    return sums[1:n + 1] / areas[1:n + 1]


def count_flowers(mask, min_area=30, split_touching=False, split_depth=DEFAULT_SPLIT_DEPTH,
                  max_area=None,
                  markers=None):
    """Count flowers as connected components of ``mask``.

    Args:
        mask: H×W bool (or 0/1, 0/255) flower mask.
        min_area: smallest component (pixels) counted as a flower; smaller specks are
            removed from ``labels`` too.
        split_touching: split components of several touching flowers at the saddles of
            their distance transform (watershed).
        split_depth: how far (pixels of distance) a distance-transform maximum must rise
            above the saddle to its neighbour to seed its own flower; larger values split
            less, smaller ones split blossoms that overlap more (and, below about 1, a ragged
            single blossom now and then). Only used with ``split_touching``.
        max_area: optional largest component kept (pixels, before splitting); None keeps all.
        markers: optional H×W bool seeds of individual flowers. A component that holds two or
            more 8-connected marker regions of at least ``min_area`` pixels is divided among
            them by watershed of its distance transform; pieces keep at least ``min_area``
            pixels. Cannot be combined with ``split_touching``.

    Returns:
        :class:`FlowerCount` with the count, per-instance area, centroid and bounding box,
        and the int32 label image.
    """
    mask = check_binary_mask(mask, name='mask')
    min_area = check_int(min_area, 'min_area', 1)
    if max_area is not None:
        max_area = check_int(max_area, 'max_area', min_area)
    if not isinstance(split_touching, (bool, np.bool_)):
        raise ValueError(f'split_touching: expected a bool, got {split_touching!r}')
    split_depth = check_range(split_depth, 'split_depth', 0.0, np.inf, low_open=True)
    if markers is not None:
        markers = check_binary_mask(markers, shape=mask.shape, name='markers')
        if split_touching:
            raise ValueError('markers: cannot be combined with split_touching')

    labels, n = ndimage.label(mask, structure=_EIGHT)
    labels = labels.astype(np.int32, copy=False)
    if n == 0:
        return FlowerCount(0, (), labels)
    flat = labels.reshape(-1)
    where = np.flatnonzero(flat)  # flowers cover a few percent of the image: work on those
    areas = np.bincount(flat[where], minlength=n + 1)
    keep = areas >= min_area
    if max_area is not None:
        keep &= areas <= max_area
    keep[0] = False
    if not keep[1:].all():
        # Drop the rejected components and renumber the rest 1..k in order.
        lut = np.zeros(n + 1, dtype=np.int32)
        lut[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
        flat[where] = lut[flat[where]]
        where = where[flat[where] > 0]
    # Splitting relabels pixels but never changes which pixels are labelled: ``where`` holds.
    if split_touching:
        labels = _split_touching(labels, min_area, split_depth)
    elif markers is not None:
        labels = _split_at_markers(labels, markers, min_area)
    return describe_labels(labels, where)


def _split_at_markers(labels, markers, min_area):
    """Divide each labelled component among the marker regions (>= min_area) inside it."""
    from skimage.segmentation import watershed

    seeds, n_seeds = ndimage.label(markers & (labels > 0), structure=_EIGHT)
    if n_seeds < 2:
        return labels
    seed_area = np.bincount(seeds.ravel(), minlength=n_seeds + 1)
    big = np.flatnonzero(seed_area >= min_area)
    big = big[big > 0]
    if big.size < 2:
        return labels
    # The component each retained seed lies in (any of its pixels will do: seeds are inside).
    flat_seeds = seeds.ravel()
    seed_pixels = np.flatnonzero(flat_seeds)
    some_pixel = np.zeros(n_seeds + 1, dtype=np.int64)
    some_pixel[flat_seeds[seed_pixels]] = seed_pixels
    host = labels.ravel()[some_pixel[big]].astype(np.int64)
    per_host = np.bincount(host, minlength=int(labels.max()) + 1)
    out = labels.copy()
    next_label = int(labels.max()) + 1
    boxes = ndimage.find_objects(labels)
    for index in np.flatnonzero(per_host >= 2):
        box = boxes[index - 1]
        region = labels[box] == index
        local = np.zeros(region.shape, dtype=np.int32)
        for k, seed in enumerate(big[host == index], start=1):
            local[(seeds[box] == seed) & region] = k
        dist = ndimage.distance_transform_edt(np.pad(region, 1))[1:-1, 1:-1]
        pieces = watershed(-dist, local, mask=region)
        areas = np.bincount(pieces.ravel(), minlength=int(local.max()) + 1)[1:]
        if (areas < min_area).any() or (pieces[region] == 0).any():
            continue
        target = out[box]
        # Piece 1 keeps the component's label; the others get the next free ones. Every
        # piece is non-empty, so the labels stay 1..n without gaps, in label order.
        for k in range(2, int(pieces.max()) + 1):
            target[pieces == k] = next_label
            next_label += 1
    return out


def _split_touching(labels, min_area, depth):
    """Split each labelled component at the saddles of its distance transform."""
    from skimage.morphology import h_maxima
    from skimage.segmentation import watershed

    out = np.zeros_like(labels)
    next_label = 1
    for index, box in enumerate(ndimage.find_objects(labels), start=1):
        if box is None:
            continue
        # Pad by one pixel so the distance transform sees the background around the crop.
        y0, y1 = max(box[0].start - 1, 0), min(box[0].stop + 1, labels.shape[0])
        x0, x1 = max(box[1].start - 1, 0), min(box[1].stop + 1, labels.shape[1])
        region = labels[y0:y1, x0:x1] == index
        pieces = None
        if region.sum() >= 2 * min_area:
            dist = ndimage.distance_transform_edt(np.pad(region, 1))[1:-1, 1:-1]
            # h-maxima on a fixed-point copy: maxima rising more than ``depth`` pixels.
            quant = np.round(dist * 16.0).astype(np.int32)
            peaks = h_maxima(quant, max(int(round(depth * 16.0)), 1)).astype(bool) & region
            markers, n_peaks = ndimage.label(peaks, structure=_EIGHT)
            if n_peaks > 1:
                pieces = watershed(-dist, markers, mask=region)
                areas = np.bincount(pieces.ravel(), minlength=n_peaks + 1)[1:]
                if (areas < min_area).any() or (pieces[region] == 0).any():
                    pieces = None
        target = out[y0:y1, x0:x1]
        if pieces is None:
            target[region] = next_label
            next_label += 1
        else:
            target[region] = pieces[region] + (next_label - 1)
            next_label += int(pieces.max())
    return out


def describe_labels(labels, where=None):
    """Return the :class:`FlowerCount` of an int32 label image numbered 1..n without gaps.

    Every label ``1..n`` must have pixels (0 = background); instance ``i`` is label ``i + 1``.
    ``where``: the flat indices of the labelled pixels, when already known.
    """
    flat = labels.reshape(-1)
    if where is None:
        where = np.flatnonzero(flat)
    which = flat[where]
    n = int(which.max()) if which.size else 0
    if n == 0:
        return FlowerCount(0, (), labels)
    rows, cols = np.divmod(where, labels.shape[1])
    areas = np.bincount(which, minlength=n + 1)
    row_sum = np.bincount(which, weights=rows, minlength=n + 1)
    col_sum = np.bincount(which, weights=cols, minlength=n + 1)
    boxes = ndimage.find_objects(labels, max_label=n)
    instances = []
    for i in range(1, n + 1):
        box = boxes[i - 1]
        instances.append(FlowerInstance(
            area=int(areas[i]),
            centroid=(float(row_sum[i] / areas[i]), float(col_sum[i] / areas[i])),
            bbox=(box[0].start, box[1].start, box[0].stop, box[1].stop)))
    return FlowerCount(n, tuple(instances), labels)
