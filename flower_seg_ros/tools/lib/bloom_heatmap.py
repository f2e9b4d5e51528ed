"""The heat map of a row: where on the canopy the flowers are, and how many each tree has.

One band per row of the trees file: the canopy seen from the drive (along the row, left to
right from its first tree; height up), the flowers' density in ``CELL`` cells on a colour
scale, a line at each trunk, and above each trunk its tree id and flower count.
"""

import cv2
import numpy as np

CELL = 0.05          # m per heat-map pixel before scaling
PIXELS_PER_CELL = 4
HEIGHT = 3.5         # m of canopy shown


def write_heatmap(path, trees, counts, positions):
    """Write the PNG of :func:`heatmap` to ``path``."""
    if not cv2.imwrite(str(path), heatmap(trees, counts, positions)):
        raise OSError(f'cannot write {path}')


def heatmap(trees, counts, positions):
    """Return the BGR heat map of ``positions`` ((n, 3) map metres) over the trees' rows."""
    rows = {}
    for tree, count in zip(trees, counts):
        rows.setdefault(tree.row_id, []).append((tree, int(count)))
    bands = [_row_band(members, positions) for members in rows.values()]
    if not bands:
        return np.zeros((40, 200, 3), np.uint8)
    width = max(b.shape[1] for b in bands)
    bands = [np.pad(b, ((0, 8), (0, width - b.shape[1]), (0, 0))) for b in bands]
    return np.concatenate(bands)


def _row_band(members, positions):
    xy = np.array([(t.x, t.y) for t, _ in members])
    origin = xy[0]
    direction = xy[-1] - origin
    length = float(np.linalg.norm(direction))
    direction = direction / length if length > 0 else np.array([1.0, 0.0])
    spacing = length / max(1, len(members) - 1) if len(members) > 1 else 1.5
    start = -spacing / 2
    cells = int(np.ceil((length + spacing) / CELL))
    tall = int(np.ceil(HEIGHT / CELL))
    grid = np.zeros((tall, cells), np.float32)
    if len(positions):
        offset = positions[:, :2] - origin
        along = offset @ direction
        across = np.abs(offset @ np.array([-direction[1], direction[0]]))
        near = across < spacing
        col = np.floor((along[near] - start) / CELL).astype(int)
        row = tall - 1 - np.floor(positions[near, 2] / CELL).astype(int)
        ok = (col >= 0) & (col < cells) & (row >= 0) & (row < tall)
        np.add.at(grid, (row[ok], col[ok]), 1.0)
    grid = cv2.GaussianBlur(grid, (0, 0), 1.5)
    scaled = np.clip(255 * grid / max(float(grid.max()), 1e-6), 0, 255).astype(np.uint8)
    band = cv2.applyColorMap(scaled, cv2.COLORMAP_INFERNO)
    band = cv2.resize(band, (cells * PIXELS_PER_CELL, tall * PIXELS_PER_CELL),
                      interpolation=cv2.INTER_NEAREST)
    band = np.pad(band, ((40, 0), (0, 0), (0, 0)))
    for tree, count in members:
        along = float((np.array([tree.x, tree.y]) - origin) @ direction)
        x = int(round((along - start) / CELL * PIXELS_PER_CELL))
        cv2.line(band, (x, 40), (x, band.shape[0] - 1), (200, 200, 200), 1)
        cv2.putText(band, f'{tree.tree_id}', (x - 12, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(band, f'{count}', (x - 12, 34), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (120, 220, 255), 1, cv2.LINE_AA)
    return band
