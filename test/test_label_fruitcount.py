"""scripts/label_fruitcount.py: grid cells into traces, and the committed FruitCount traces."""

import importlib.util
import json
from pathlib import Path

from flower_seg_ros.core import datasets, label_files
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location('label_fruitcount',
                                              ROOT / 'scripts' / 'label_fruitcount.py')
label_fruitcount = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(label_fruitcount)


def test_cells_and_rectangles_of_cells():
    assert label_fruitcount.parse_cells('C2', (12, 16)) == [(2, 2)]
    assert sorted(label_fruitcount.parse_cells('B3-A2', (12, 16))) == [
        (0, 2), (0, 3), (1, 2), (1, 3)]
    for bad in ('M0', 'A16', 'a1', 'A-1', 'AA1'):
        with pytest.raises(ValueError, match='cell'):
            label_fruitcount.parse_cells(bad, (12, 16))


def test_background_cells_near_a_polygon_are_dropped():
    square = {'name': 'polygon', 'all_points_x': [2, 5, 5, 2], 'all_points_y': [2, 2, 5, 5]}
    # A 40 x 40 tile on a 4 x 4 grid: 10 px cells. The square lies in cell (0, 0).
    traces, dropped = label_fruitcount.traces_for(
        (40, 40), [square], [(0, 0), (1, 0), (3, 3)], (4, 4), margin=6)
    assert dropped == 2                               # (0, 0) holds it, (1, 0) is 5 px away
    assert np.all(traces[30:40, 30:40] == label_files.TRACE_BACKGROUND)
    assert np.count_nonzero(traces == label_files.TRACE_BACKGROUND) == 100
    assert np.count_nonzero(traces == label_files.TRACE_FLOWER) == 16
    # a rectangle loses only its pixels within the margin of the polygon
    traces, _ = label_fruitcount.traces_for((40, 40), [square], [], (4, 4), margin=6,
                                            rects=[[0, 0, 40, 20]])
    assert traces[0, 30] == label_files.TRACE_BACKGROUND and traces[0, 0] == label_files.TRACE_NONE
    assert traces[15, 12] == label_files.TRACE_BACKGROUND       # 7 px right of the square
    assert traces[3, 3] == label_files.TRACE_FLOWER and traces[30, 30] == label_files.TRACE_NONE


def test_committed_traces_fit_their_photographs():
    folder = ROOT / 'data' / 'fruitcount_traces'
    stems = sorted(json.loads((folder / 'background_cells.json').read_text())['cells'])
    assert len(stems) == 9
    for stem in stems:
        photo = Path(datasets.FRUITCOUNT) / f'{stem}.png'
        shape = (1151, 858)
        if photo.is_file():
            shape = label_files.load_photo(photo).shape[:2]
        traces = label_files.load_traces(
            folder / 'masks' / f'{stem}{label_files.TRACES_SUFFIX}', shape=shape)
        assert np.any(traces == label_files.TRACE_BACKGROUND), stem
