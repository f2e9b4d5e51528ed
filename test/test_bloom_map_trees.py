"""Trees files and the assignment of landmarks to trees, on known rows and files."""

import csv
import json
import math

from flower_seg_ros.core.bloom_map.trees import (assign_to_trees, read_trees, Tree,
                                                 trees_along_row, TreesFileError, write_trees)
import numpy as np
import pytest


def write_text(path, text):
    path.write_text(text, encoding='utf-8')
    return path


def test_read_trees_csv_and_geojson(tmp_path):
    expected = [Tree('t1', 'r1', 0.0, 1.5), Tree('t2', 'r1', 1.5, 1.5), Tree('7', '', -2.0, 3.25)]
    csv_path = write_text(tmp_path / 'trees.csv', 'tree_id,variety,row_id,x,y\n'
                          't1,Gala,r1,0,1.5\nt2,Gala,r1,1.5,1.5\n7,Fuji,,-2,3.25\n')
    assert read_trees(csv_path) == expected
    # A spreadsheet's UTF-8 byte order mark before the header.
    bom = tmp_path / 'bom.csv'
    bom.write_bytes(b'\xef\xbb\xbf' + csv_path.read_bytes())
    assert read_trees(bom) == expected
    features = [{'type': 'Feature', 'properties': {'tree_id': t.tree_id, 'row_id': t.row_id},
                 'geometry': {'type': 'Point', 'coordinates': [t.x, t.y]}} for t in expected]
    features[2]['properties'] = {'tree_id': 7}     # a number id, no row
    geojson = write_text(tmp_path / 'trees.geojson',
                         json.dumps({'type': 'FeatureCollection', 'features': features}))
    assert read_trees(geojson) == expected


@pytest.mark.parametrize('name, text, match', [
    ('empty.csv', '', 'empty'),
    ('blank.csv', '\n  \n', 'empty'),
    ('header.csv', 'tree_id,row_id,x,y\n', 'no trees'),
    ('no_y.csv', 'tree_id,row_id,x\n1,a,0\n', 'no column y'),
    ('text_x.csv', 'tree_id,row_id,x,y\n1,a,0,1\n2,a,two,1\n', r'line 3: x .two. is not a n'),
    ('inf_y.csv', 'tree_id,row_id,x,y\n1,a,0,inf\n', 'line 2: y .* not finite'),
    ('short.csv', 'tree_id,row_id,x,y\n1,a,0\n', 'line 2: y None is not a number'),
    ('no_id.csv', 'tree_id,row_id,x,y\n,a,0,1\n', 'line 2: empty tree_id'),
    ('twice.csv', 'tree_id,row_id,x,y\n1,a,0,1\n2,a,1,1\n1,b,2,1\n', "'1' appears twice"),
    ('bad.geojson', '{"type": "FeatureCollection", "features": [', 'not valid JSON'),
    ('kind.geojson', '{"type": "Feature"}', 'FeatureCollection'),
    ('none.geojson', '{"type": "FeatureCollection", "features": []}', 'no trees'),
    ('line.geojson', '{"type": "FeatureCollection", "features": [{"type": "Feature", '
     '"properties": {"tree_id": 1}, "geometry": {"type": "LineString", "coordinates": '
     '[[0, 0], [1, 1]]}}]}', 'feature 0: not a Point'),
    ('noid.geojson', '{"type": "FeatureCollection", "features": [{"type": "Feature", '
     '"properties": {}, "geometry": {"type": "Point", "coordinates": [0, 0]}}]}',
     'feature 0: no tree_id'),
    ('nan.geojson', '{"type": "FeatureCollection", "features": [{"type": "Feature", '
     '"properties": {"tree_id": 1}, "geometry": {"type": "Point", "coordinates": ["a", 0]}}]}',
     'feature 0: x .a. is not a number'),
])
def test_read_trees_errors_say_what_and_where(tmp_path, name, text, match):
    path = write_text(tmp_path / name, text)
    with pytest.raises(TreesFileError, match=match) as error:
        read_trees(path)
    assert str(path) in str(error.value)


def test_read_trees_missing_file(tmp_path):
    with pytest.raises(TreesFileError, match='cannot be read') as error:
        read_trees(tmp_path / 'nowhere.csv')
    assert 'nowhere.csv' in str(error.value)
    assert isinstance(error.value, ValueError)


def test_trees_along_row():
    trees = trees_along_row((1.0, 2.0), math.pi / 2, 1.5, 3, row_id=4, first_id=10)
    assert [t.tree_id for t in trees] == ['10', '11', '12']
    assert {t.row_id for t in trees} == {'4'}
    np.testing.assert_allclose([(t.x, t.y) for t in trees], [(1, 2), (1, 3.5), (1, 5)],
                               atol=1e-12)
    for spacing, count in ((0, 3), (-1, 3), (1.5, 0)):
        with pytest.raises(ValueError):
            trees_along_row((0, 0), 0.0, spacing, count)


def test_assign_to_trees_nearest_within_max_distance():
    trees = trees_along_row((0.0, 1.5), 0.0, 1.5, 3)
    points = np.array([[0.1, 1.5, 1.0], [0.74, 1.5, 2.0], [0.76, 1.4, 0.5], [3.2, 1.0, 1.0],
                       [5.0, 1.5, 1.0], [1.5, 4.0, 1.0]])
    np.testing.assert_array_equal(assign_to_trees(points, trees, max_distance=1.5),
                                  [0, 0, 1, 2, -1, -1])
    np.testing.assert_array_equal(assign_to_trees(points[:, :2], trees, max_distance=3.0),
                                  [0, 0, 1, 2, 2, 1])
    assert assign_to_trees(np.zeros((0, 3)), trees).shape == (0,)
    np.testing.assert_array_equal(assign_to_trees(points, []), [-1] * 6)


@pytest.mark.parametrize('suffix', ['.csv', '.geojson'])
def test_write_trees_and_read_back(tmp_path, suffix):
    trees = [Tree('a1', 'north', 0.12345, 1.5), Tree('a2', 'north', 1.5, 1.5),
             Tree('b1', 'south', 0.0, -3.0)]
    plain = tmp_path / f'plain{suffix}'
    write_trees(plain, trees)
    counted = tmp_path / f'counted{suffix}'
    write_trees(counted, trees, counts=np.array([3, 0, 12]))
    assert not list(tmp_path.glob('*.tmp'))
    for path in (plain, counted):
        back = read_trees(path)
        assert [(t.tree_id, t.row_id) for t in back] == [(t.tree_id, t.row_id) for t in trees]
        np.testing.assert_allclose([(t.x, t.y) for t in back], [(t.x, t.y) for t in trees],
                                   atol=1e-4)
    if suffix == '.csv':
        with open(plain, newline='') as handle:
            assert next(csv.reader(handle)) == ['tree_id', 'row_id', 'x', 'y']
        with open(counted, newline='') as handle:
            rows = list(csv.DictReader(handle))
        assert [int(r['flowers']) for r in rows] == [3, 0, 12]
    else:
        features = json.loads(plain.read_text())['features']
        assert all('flowers' not in f['properties'] for f in features)
        features = json.loads(counted.read_text())['features']
        assert [f['properties']['flowers'] for f in features] == [3, 0, 12]
    # Writing again replaces the file.
    write_trees(counted, trees[:1], counts=[5])
    assert [t.tree_id for t in read_trees(counted)] == ['a1']
