"""Where the segmentation misses: recall per blossom size and per blossom brightness.

Pixel recall over a whole set hides *which* blossoms are missed. Here every connected
component of the truth mask (8-connectivity: a blossom, or a cluster of touching blossoms) is
one *blossom*, described by

* its **diameter**: the diameter of the disc of the same area, ``2 * sqrt(area / pi)``, in the
  pixels of the image it was scored in (so a 20 px blossom at scale 0.5 is 40 px in the photo);
* its **brightness**: the mean HSV value, ``max(R, G, B)``, of its pixels (0-255); sunlit
  blossoms clip near 255, blossoms in shade or overcast light lie around 150-200.

A blossom is **found** when at least ``min_cover`` of its pixels are marked. The tables give,
per bin, the number of blossoms, the share found (object recall) and the share of their pixels
marked (pixel recall). Pixels outside ``valid`` (unlabelled) are left out of the area, the
brightness and the recall; a blossom with no valid pixel is skipped.

:func:`blossom_separation` asks the counting's question of the same labels: is each labelled
blossom a counted region of its own, or merged with a neighbour, or cut in pieces?
"""

from dataclasses import dataclass, field
import math

import cv2
from flower_seg_ros.core.validation import check_binary_mask
import numpy as np

# Bin edges (lower bound inclusive): diameters in image pixels, brightness as HSV value.
DIAMETER_EDGES = (0.0, 10.0, 20.0, 30.0, 50.0, math.inf)
BRIGHTNESS_EDGES = (0.0, 150.0, 200.0, 230.0, 256.0)
MIN_COVER = 0.5
#: A counted region *holds* a blossom when it covers this share of it (blossom_separation).
SEPARATION_MIN_COVER = 0.3


def describe_blossoms(truth, pred, image, valid=None):
    """Return one ``dict(diameter, brightness, pixels, marked)`` per truth blossom.

    Args:
        truth: boolean (or 0/1) mask of one image, its connected components the blossoms;
            or a list of such masks, one per labelled blossom (e.g. polygons, which may
            touch).
        pred: the predicted mask, same shape.
        image: uint8 RGB image of that shape, (H, W, 3).
        valid: optional boolean mask of the labelled pixels (None: all).
    """
    if isinstance(truth, (list, tuple)):
        if not truth:
            return []
        shape = np.asarray(truth[0]).shape
        objects = [check_binary_mask(np.asarray(t), shape, 'truth') for t in truth]
    else:
        shape = np.asarray(truth).shape
        count, labels = cv2.connectedComponents(
            check_binary_mask(truth, name='truth').astype(np.uint8), connectivity=8)
        objects = None
    pred = check_binary_mask(pred, shape, 'pred')
    image = np.asarray(image)
    if image.shape[:2] != shape or image.ndim != 3 or image.dtype != np.uint8:
        raise ValueError(f'image: expected uint8 (H, W, 3) of shape {shape}, '
                         f'got {image.dtype} {image.shape}')
    valid = (np.ones(shape, bool) if valid is None
             else check_binary_mask(valid, shape, 'valid'))
    value = image.max(axis=2).astype(np.float64)
    if objects is not None:
        stats = [(int((m & valid).sum()), int((m & valid & pred).sum()),
                  float(value[m & valid].sum())) for m in objects]
    else:
        index = np.where(valid, labels, 0).ravel()
        pixels = np.bincount(index, minlength=count)
        marked = np.bincount(index, weights=pred.ravel().astype(np.float64), minlength=count)
        light = np.bincount(index, weights=value.ravel(), minlength=count)
        stats = [(int(pixels[k]), int(marked[k]), float(light[k])) for k in range(1, count)]
    return [{'diameter': 2.0 * math.sqrt(n / math.pi), 'brightness': v / n,
             'pixels': n, 'marked': m} for n, m, v in stats if n]


def _bin_label(low, high, unit):
    if math.isinf(high):
        return f'>= {low:g}{unit}'
    return f'{low:g}-{high:g}{unit}'


@dataclass
class BlossomRecall:
    """Collects the blossoms of scored images; :meth:`table` bins them by size or brightness."""

    min_cover: float = MIN_COVER
    blossoms: list = field(default_factory=list)

    def add(self, truth, pred, image, valid=None):
        """Describe the blossoms of one image and remember them; return how many it had."""
        found = describe_blossoms(truth, pred, image, valid)
        self.blossoms.extend(found)
        return len(found)

    def __len__(self):
        return len(self.blossoms)

    def table(self, by='diameter', edges=None):
        """Return rows ``dict(bin, low, high, blossoms, found, object_recall, pixel_recall)``.

        ``by`` is ``'diameter'`` (edges :data:`DIAMETER_EDGES`, px) or ``'brightness'``
        (:data:`BRIGHTNESS_EDGES`, HSV value). The recalls of an empty bin are NaN.
        """
        if by not in ('diameter', 'brightness'):
            raise ValueError(f"by: expected 'diameter' or 'brightness', got {by!r}")
        if edges is None:
            edges = DIAMETER_EDGES if by == 'diameter' else BRIGHTNESS_EDGES
        unit = ' px' if by == 'diameter' else ''
        rows = []
        for low, high in zip(edges[:-1], edges[1:]):
            inside = [b for b in self.blossoms if low <= b[by] < high]
            pixels = sum(b['pixels'] for b in inside)
            found = sum(b['marked'] >= self.min_cover * b['pixels'] for b in inside)
            rows.append({
                'bin': _bin_label(low, high, unit), 'low': low, 'high': high,
                'blossoms': len(inside), 'found': int(found),
                'object_recall': found / len(inside) if inside else math.nan,
                'pixel_recall': (sum(b['marked'] for b in inside) / pixels
                                 if pixels else math.nan)})
        return rows

    def summary(self):
        """Return both tables and the criterion, for a JSON report."""
        return {'blossoms': len(self), 'min_cover': self.min_cover,
                'by_diameter': self.table('diameter'),
                'by_brightness': self.table('brightness')}

    def format_tables(self):
        """Return the two tables as text (diameter in the scored image's pixels)."""
        lines = []
        for by, title in (('diameter', 'diameter (scored image px)'),
                          ('brightness', 'brightness (HSV value)')):
            lines.append(f'{title:<28} {"blossoms":>8} {"found":>7} {"pixels":>7}')
            for row in self.table(by):
                if not row['blossoms']:
                    lines.append(f'{row["bin"]:<28} {0:>8}')
                    continue
                lines.append(f'{row["bin"]:<28} {row["blossoms"]:>8} '
                             f'{100 * row["object_recall"]:6.1f}% '
                             f'{100 * row["pixel_recall"]:6.1f}%')
        lines.append(f"found: at least {100 * self.min_cover:g} % of a blossom's pixels marked")
        return '\n'.join(lines)


def blossom_separation(labels, blossoms, min_cover=SEPARATION_MIN_COVER):
    """Tally how the counted regions ``labels`` separate the labelled ``blossoms``.

    A region *holds* a blossom when it covers at least ``min_cover`` of the blossom's pixels.
    Each blossom is then

    * **alone**: held by one region that holds no other labelled blossom;
    * **merged**: held by one region that holds another labelled blossom too (counted as one
      flower with it);
    * **split**: held by two or more regions (counted more than once);
    * **missed**: held by none (unmarked, or spread over regions that each cover too little).

    With sparse labels a region may also hold blossoms that carry no label, so *alone* is an
    upper bound of the blossoms counted as exactly one flower.

    Args:
        labels: int H×W label image of the counted flowers (0: none), e.g.
            :attr:`~flower_seg_ros.core.counting.FlowerCount.labels`.
        blossoms: list of bool H×W masks, one per labelled blossom (polygons may touch); or
            an int H×W instance image, each positive id one blossom (0: none).
        min_cover: the share in (0, 1] of a blossom a region must cover to hold it.

    Returns:
        dict with ``blossoms`` (how many were given), ``alone``, ``merged``, ``split`` and
        ``missed``, which add up to ``blossoms``.
    """
    labels = np.asarray(labels)
    if labels.ndim != 2 or not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f'labels: expected an integer H×W label image, got {labels.dtype} '
                         f'{labels.shape}')
    if not 0.0 < float(min_cover) <= 1.0:
        raise ValueError(f'min_cover: must be in (0, 1], got {min_cover!r}')
    if isinstance(blossoms, np.ndarray) and np.issubdtype(blossoms.dtype, np.integer):
        holders = _instance_holders(labels, blossoms, min_cover)
    else:
        holders = []
        for blossom in blossoms:
            blossom = check_binary_mask(blossom, labels.shape, 'blossoms')
            regions, pixels = np.unique(labels[blossom], return_counts=True)
            need = min_cover * int(blossom.sum())
            holders.append({int(r) for r, n in zip(regions, pixels) if r > 0 and n >= need})
    out = {'blossoms': len(holders), 'alone': 0, 'merged': 0, 'split': 0, 'missed': 0}
    held_by = {}
    for regions in holders:
        for region in regions:
            held_by[region] = held_by.get(region, 0) + 1
    for regions in holders:
        if not regions:
            out['missed'] += 1
        elif len(regions) > 1:
            out['split'] += 1
        elif held_by[next(iter(regions))] > 1:
            out['merged'] += 1
        else:
            out['alone'] += 1
    return out


def _instance_holders(labels, instances, min_cover):
    """Return the regions holding each blossom of an instance image, in blossom-id order."""
    if instances.shape != labels.shape:
        raise ValueError(f'blossoms: expected an instance image of shape {labels.shape}, got '
                         f'{instances.shape}')
    inside = instances > 0
    blossom = instances[inside].astype(np.int64)
    region = labels[inside].astype(np.int64)
    ids, size = np.unique(blossom, return_counts=True)
    # One key per (blossom, region) pair: the pixels each region covers of each blossom.
    base = int(region.max(initial=0)) + 1
    pairs, pixels = np.unique(blossom * base + region, return_counts=True)
    which = np.searchsorted(ids, pairs // base)
    regions = pairs % base
    holders = [set() for _ in ids]
    for k, r, n in zip(which, regions, pixels):
        if r > 0 and n >= min_cover * size[k]:
            holders[k].add(int(r))
    return holders
