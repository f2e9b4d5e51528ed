"""The trees of a block: the trees file, trees along a row line, landmarks to trees.

A trees file lists trunk positions in the map frame (metres), one tree per line or feature:

- CSV with a header holding at least ``tree_id``, ``row_id``, ``x``, ``y`` (more columns are
  kept as they are read, not interpreted);
- GeoJSON: a ``FeatureCollection`` of ``Point`` features, coordinates ``[x, y]`` in the map
  frame, with ``tree_id`` and ``row_id`` in their ``properties``.

:func:`write_trees` writes either (by the suffix), with the per-tree ``flowers`` count added.
A landmark belongs to the nearest trunk (x-y distance, the row's Voronoi cells), if that is
within ``max_distance``; else to no tree (counted apart as ``unassigned``).
"""

import csv
from dataclasses import dataclass
import json
import math
import os
from pathlib import Path

import numpy as np

#: The columns every trees CSV has (more may follow).
TREE_COLUMNS = ('tree_id', 'row_id', 'x', 'y')


class TreesFileError(ValueError):
    """A trees file that cannot be read; the message names the file and the line."""


@dataclass(frozen=True)
class Tree:
    """One tree: its ids and its trunk position (metres, map frame)."""

    tree_id: str
    row_id: str
    x: float
    y: float


def _finite(value, what, where):
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise TreesFileError(f'{where}: {what} {value!r} is not a number') from None
    if not math.isfinite(number):
        raise TreesFileError(f'{where}: {what} {value!r} is not finite')
    return number


def read_trees(path):
    """Read a trees file (CSV or GeoJSON, by content); return a list of :class:`Tree`.

    Raises:
        TreesFileError: the file is missing, empty, lacks a column or property, has a value
            that is not a number, or repeats a tree id; the message says where.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8-sig')   # a spreadsheet's BOM is no header
    except (OSError, UnicodeDecodeError) as error:
        raise TreesFileError(f'trees file {path}: cannot be read ({error})') from None
    if not text.strip():
        raise TreesFileError(f'trees file {path}: is empty')
    if text.lstrip().startswith('{'):
        trees = _read_geojson(path, text)
    else:
        trees = _read_csv(path, text)
    if not trees:
        raise TreesFileError(f'trees file {path}: holds no trees')
    seen = set()
    for tree in trees:
        if tree.tree_id in seen:
            raise TreesFileError(f'trees file {path}: tree_id {tree.tree_id!r} appears twice')
        seen.add(tree.tree_id)
    return trees


def _read_csv(path, text):
    reader = csv.DictReader(text.splitlines())
    missing = [c for c in TREE_COLUMNS if c not in (reader.fieldnames or ())]
    if missing:
        raise TreesFileError(f'trees file {path}: no column {", ".join(missing)} (a trees CSV '
                             f'has the columns {", ".join(TREE_COLUMNS)})')
    trees = []
    for line, row in enumerate(reader, start=2):
        where = f'trees file {path}, line {line}'
        if not row['tree_id']:
            raise TreesFileError(f'{where}: empty tree_id')
        trees.append(Tree(str(row['tree_id']), str(row['row_id'] or ''),
                          _finite(row['x'], 'x', where), _finite(row['y'], 'y', where)))
    return trees


def _read_geojson(path, text):
    try:
        collection = json.loads(text)
    except json.JSONDecodeError as error:
        raise TreesFileError(f'trees file {path}: not valid JSON ({error})') from None
    if collection.get('type') != 'FeatureCollection':
        raise TreesFileError(f'trees file {path}: a GeoJSON trees file is a FeatureCollection')
    trees = []
    for index, feature in enumerate(collection.get('features', [])):
        where = f'trees file {path}, feature {index}'
        geometry = feature.get('geometry') or {}
        properties = feature.get('properties') or {}
        if geometry.get('type') != 'Point' or len(geometry.get('coordinates', ())) < 2:
            raise TreesFileError(f'{where}: not a Point with [x, y] coordinates')
        if properties.get('tree_id') in (None, ''):
            raise TreesFileError(f'{where}: no tree_id property')
        x, y = geometry['coordinates'][:2]
        trees.append(Tree(str(properties['tree_id']), str(properties.get('row_id', '')),
                          _finite(x, 'x', where), _finite(y, 'y', where)))
    return trees


def trees_along_row(start, heading, spacing, count, row_id='1', first_id=1):
    """Return ``count`` trees ``spacing`` metres apart from ``start`` (x, y) along ``heading``.

    ``heading`` is the row's direction in radians from the map's x axis; tree ids count up from
    ``first_id``.
    """
    spacing, count = float(spacing), int(count)
    if not spacing > 0 or count < 1:
        raise ValueError(f'trees along a row: need spacing > 0 and count >= 1, got '
                         f'{spacing!r}, {count!r}')
    dx, dy = math.cos(heading), math.sin(heading)
    return [Tree(str(first_id + i), str(row_id), float(start[0] + i * spacing * dx),
                 float(start[1] + i * spacing * dy)) for i in range(count)]


def assign_to_trees(points, trees, max_distance=1.5):
    """Return each (n, 2+) point's nearest tree index, -1 beyond ``max_distance`` (x-y, m)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, np.shape(points)[-1] or 2)
    if len(points) == 0 or not trees:
        return np.full(len(points), -1, dtype=np.int64)
    trunks = np.array([(t.x, t.y) for t in trees])
    distance = np.linalg.norm(points[:, None, :2] - trunks[None], axis=2)
    nearest = distance.argmin(axis=1)
    nearest[distance[np.arange(len(points)), nearest] > max_distance] = -1
    return nearest


def write_trees(path, trees, counts=None):
    """Write ``trees`` as CSV, or GeoJSON for a ``.geojson``/``.json`` path.

    With ``counts`` each tree gets its ``flowers`` (a CSV column, a GeoJSON property).
    The file is written beside the target and renamed onto it, so a reader never sees half.
    """
    path = Path(path)
    tmp = path.with_name(path.name + '.tmp')
    extra = [] if counts is None else [int(n) for n in counts]
    if path.suffix.lower() in ('.geojson', '.json'):
        features = []
        for index, tree in enumerate(trees):
            properties = {'tree_id': tree.tree_id, 'row_id': tree.row_id}
            if extra:
                properties['flowers'] = extra[index]
            features.append({'type': 'Feature', 'properties': properties,
                             'geometry': {'type': 'Point', 'coordinates': [tree.x, tree.y]}})
        tmp.write_text(json.dumps({'type': 'FeatureCollection', 'features': features},
                                  indent=1) + '\n', encoding='utf-8')
    else:
        with open(tmp, 'w', newline='', encoding='utf-8') as handle:
            writer = csv.writer(handle)
            writer.writerow(TREE_COLUMNS + (('flowers',) if extra else ()))
            for index, tree in enumerate(trees):
                writer.writerow([tree.tree_id, tree.row_id, f'{tree.x:.4f}', f'{tree.y:.4f}']
                                + extra[index:index + 1])
    os.replace(tmp, path)
