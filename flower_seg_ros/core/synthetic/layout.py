"""Flower layouts from real masks (the USDA AppleA training masks).

A real mask gives where flowers sit, how large they are and how they cluster. We turn it into
open flowers by greedy disc packing on its distance transform: the deepest remaining point of
the mask becomes a flower centre whose radius is the distance to the mask border there, the
disc is suppressed, and so on until only thin slivers are left. Connected components become
clusters. The mask is stretched over the target scene (any mask size, any scene size).
"""

import os
import pathlib

import cv2
import numpy as np

_REPO = pathlib.Path(__file__).resolve().parents[3]
_MASKS_SUBDIR = pathlib.Path('data', 'usda_masks', 'AppleA_train')
_WORK_SIDE = 800              # masks are analysed at this longer side (speed)


def default_masks_root():
    """Return the AppleA training-mask folder: ``$FLOWER_SEG_USDA_MASKS``, else ``shared/``.

    ``shared/`` is looked for inside the repository checkout, then next to it.
    """
    env = os.environ.get('FLOWER_SEG_USDA_MASKS')
    if env:
        return pathlib.Path(env)
    for base in (_REPO / 'shared', _REPO.parent / 'shared'):
        if (base / _MASKS_SUBDIR).is_dir():
            return base / _MASKS_SUBDIR
    return _REPO.parent / 'shared' / _MASKS_SUBDIR


def usda_mask_paths(root=None):
    """Return the sorted ``*.png`` mask files under ``root`` (default: the shared AppleA set).

    Raises ValueError naming ``root`` when it is not a folder or holds no PNG masks.
    """
    if root is None:
        root = default_masks_root()
    root = pathlib.Path(root)
    if not root.is_dir():
        raise ValueError(f'root: {root} is not a folder')
    paths = sorted(root.glob('*.png'), key=lambda p: (len(p.stem), p.stem))
    if not paths:
        raise ValueError(f'root: no *.png masks in {root}')
    return paths


def load_layout_mask(path):
    """Read a 0/255 mask PNG as a bool array (ValueError naming the file if unreadable)."""
    mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise ValueError(f'path: cannot read mask {path}')
    return mask > 127


def flowers_from_mask(rng, mask, native_shape, r_med, max_flowers=800):
    """Flower centres and radii (native px of the target scene) covering the mask.

    Returns ``(cx, cy, r, cluster)`` arrays; ``cluster`` is the mask component id.
    """
    mask = np.asarray(mask, bool)
    hm, wm = mask.shape
    f = min(1.0, _WORK_SIDE / max(hm, wm))
    if f < 1.0:
        size = (max(1, int(round(wm * f))), max(1, int(round(hm * f))))
        small = cv2.resize(mask.astype(np.uint8) * 255, size, interpolation=cv2.INTER_AREA) > 127
    else:
        small = mask
    hn, wn = native_shape
    hs, ws = small.shape
    kx, ky = wn / ws, hn / hs
    k = np.sqrt(kx * ky)
    if not small.any():
        z = np.zeros(0)
        return z, z, z, np.zeros(0, int)
    padded = np.pad(small.astype(np.uint8), 1)
    dt = cv2.distanceTransform(padded, cv2.DIST_L2, 5)[1:-1, 1:-1]
    _n, comp = cv2.connectedComponents(small.astype(np.uint8))
    min_r = max(1.0, 0.2 * r_med / k)
    yy, xx = np.mgrid[0:hs, 0:ws]
    cx, cy, rr, cl = [], [], [], []
    work = dt.copy()
    for _ in range(max_flowers):
        idx = int(np.argmax(work))
        y, x = divmod(idx, ws)
        d = float(work[y, x])
        if d < min_r:
            break
        r = d * rng.uniform(1.05, 1.3)
        cx.append((x + 0.5) * kx)
        cy.append((y + 0.5) * ky)
        rr.append(r * k)
        cl.append(int(comp[y, x]))
        rad = int(np.ceil(1.1 * d)) + 1
        y0, y1 = max(0, y - rad), min(hs, y + rad + 1)
        x0, x1 = max(0, x - rad), min(ws, x + rad + 1)
        disc = (yy[y0:y1, x0:x1] - y) ** 2 + (xx[y0:y1, x0:x1] - x) ** 2 <= (1.1 * d) ** 2
        work[y0:y1, x0:x1][disc] = 0.0
    return np.array(cx), np.array(cy), np.array(rr), np.array(cl, int)
