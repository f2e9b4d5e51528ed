#!/usr/bin/env python3
"""Label the FruitCount tiles with ``flower-seg annotate``, through its HTTP API.

The traces: FruitCount's blossom polygons (``via_train.json`` + ``via_val.json``) are the
flower traces; the background cells of ``data/fruitcount_traces/background_cells.json``
(picked by eye on a 12 x 16 grid over each tile, and a few rectangles drawn on zoomed crops)
are the background traces, less every cell that comes within ``--margin`` pixels of a polygon
(and the rectangles' pixels that do). The script starts the real annotation
server on a folder of links to the photographs, and for each tile opens it, runs Refine (the
seeded RGR; its time is printed) and saves the traces only. The refined mask is not saved:
outside the traces it is the model's own guess, and a label made of the model's guesses would
score the model against itself. So every tile is partly labelled (untraced pixels IGNORE) for
``flower-seg train --data`` and ``flower-seg evaluate --data``.

    python scripts/label_fruitcount.py runs/fruitcount_labelled            # label via the server
    python scripts/label_fruitcount.py runs/fruitcount_labelled --assemble  # links + saved traces

``--assemble`` only builds the folder (links to the photographs, the traces committed in
``data/fruitcount_traces/masks/``), e.g. for a leave-out run on another machine.
"""

import argparse
import json
from pathlib import Path
import re
import shutil
import sys

import cv2
from flower_seg_ros.core import datasets, label_files
from flower_seg_ros.core.network import default_model_path
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))

from annotate_harness import AnnotateServer, traces_b64  # noqa: E402, I100
LABELS = ROOT / 'data' / 'fruitcount_traces'
CELL = re.compile(r'^([A-Z])(\d+)$')


def parse_cells(spec, grid):
    """Return the (column, row) cells of ``'B3'`` or ``'A0-F3'`` (a rectangle of cells)."""
    corners = []
    for part in spec.split('-'):
        match = CELL.match(part)
        if not match:
            raise ValueError(f'cell {spec!r}: expected a letter and a row number, e.g. B3')
        column, row = ord(match[1]) - ord('A'), int(match[2])
        if not (0 <= column < grid[0] and 0 <= row < grid[1]):
            raise ValueError(f'cell {spec!r}: outside the {grid[0]} x {grid[1]} grid')
        corners.append((column, row))
    (c0, r0), (c1, r1) = corners[0], corners[-1]
    return [(c, r) for c in range(min(c0, c1), max(c0, c1) + 1)
            for r in range(min(r0, r1), max(r0, r1) + 1)]


def traces_for(shape, polygons, cells, grid, margin, rects=()):
    """Trace labels (0 none, 1 background, 2 flower) of one tile of ``shape``.

    ``cells`` near a polygon are dropped whole; ``rects`` ([x0, y0, x1, y1], end exclusive)
    lose only their pixels near a polygon.
    """
    height, width = shape
    flower = np.zeros(shape, bool)
    for polygon in polygons:
        flower |= datasets.shape_mask(polygon, shape).astype(bool)
    near = cv2.dilate(flower.astype(np.uint8), np.ones((2 * margin + 1,) * 2, np.uint8)) > 0
    traces = np.full(shape, label_files.TRACE_NONE, np.uint8)
    dropped = 0
    for column, row in cells:
        x0, x1 = round(column * width / grid[0]), round((column + 1) * width / grid[0])
        y0, y1 = round(row * height / grid[1]), round((row + 1) * height / grid[1])
        if near[y0:y1, x0:x1].any():
            dropped += 1
            continue
        traces[y0:y1, x0:x1] = label_files.TRACE_BACKGROUND
    for x0, y0, x1, y1 in rects:
        box = np.zeros(shape, bool)
        box[y0:y1, x0:x1] = True
        traces[box & ~near] = label_files.TRACE_BACKGROUND
    traces[flower] = label_files.TRACE_FLOWER
    return traces, dropped


def link_photos(folder, stems):
    folder.mkdir(parents=True, exist_ok=True)
    for stem in stems:
        link = folder / f'{stem}.png'
        if not link.exists():
            link.symlink_to(Path(datasets.FRUITCOUNT) / f'{stem}.png')


def label(folder, stems, all_traces):
    """Open, Refine and save (traces only) every tile through a real annotation server."""
    server = AnnotateServer(folder, default_model_path())
    try:
        for stem in stems:
            status, info = server.get(f'/api/images/{stem}')
            if status != 200:
                sys.exit(f'{stem}: {info}')
            size = (info['display_width'], info['display_height'])
            traces = traces_b64(cv2.resize(all_traces[stem], size,
                                           interpolation=cv2.INTER_NEAREST))
            _, refined = server.post(f'/api/images/{stem}/refine', {'traces': traces})
            status, saved = server.post(f'/api/images/{stem}/save',
                                        {'traces': traces, 'version': info['version']})
            if status != 200:
                sys.exit(f'{stem}: save refused ({status}): {saved}')
            print(f'{stem}: Refine {refined["seconds"]:.2f} s (mask '
                  f'{100 * refined["flower_fraction"]:.1f} % of the tile); saved traces, '
                  f'status {saved["status"]}')
    finally:
        server.stop()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('folder', type=Path, help='folder to build (links + masks/)')
    parser.add_argument('--assemble', action='store_true',
                        help='only link the photographs and copy the committed traces')
    parser.add_argument('--margin', type=int, default=6,
                        help='drop background cells this close to a polygon (pixels)')
    args = parser.parse_args()

    spec = json.loads((LABELS / 'background_cells.json').read_text())
    stems = sorted(spec['cells'])
    link_photos(args.folder, stems)
    if args.assemble:
        (args.folder / label_files.MASKS_DIR).mkdir(exist_ok=True)
        for stem in stems:
            name = f'{stem}{label_files.TRACES_SUFFIX}'
            shutil.copyfile(LABELS / label_files.MASKS_DIR / name,
                            args.folder / label_files.MASKS_DIR / name)
        print(f'{args.folder}: {len(stems)} photographs with their traces')
        return

    fruitcount = Path(datasets.FRUITCOUNT)
    polygons = datasets.parse_via([fruitcount / 'via_train.json', fruitcount / 'via_val.json'])
    grid = tuple(spec['grid'])
    all_traces = {}
    for stem in stems:
        image = label_files.load_photo(fruitcount / f'{stem}.png')
        cells = [cell for item in spec['cells'][stem] for cell in parse_cells(item, grid)]
        traces, dropped = traces_for(image.shape[:2], polygons.get(f'{stem}.png', []), cells,
                                     grid, args.margin, spec.get('rects', {}).get(stem, ()))
        all_traces[stem] = traces
        print(f'{stem}: {len(polygons.get(f"{stem}.png", []))} polygons, {len(cells)} cells '
              f'({dropped} dropped near a polygon); traced: flower '
              f'{100 * np.mean(traces == label_files.TRACE_FLOWER):.1f} %, background '
              f'{100 * np.mean(traces == label_files.TRACE_BACKGROUND):.1f} %')
    label(args.folder, stems, all_traces)
    (LABELS / label_files.MASKS_DIR).mkdir(exist_ok=True)
    for stem in stems:
        name = f'{stem}{label_files.TRACES_SUFFIX}'
        shutil.copyfile(args.folder / label_files.MASKS_DIR / name,
                        LABELS / label_files.MASKS_DIR / name)


if __name__ == '__main__':
    main()
