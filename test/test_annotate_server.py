"""The annotation server's HTTP API and command line, on a real ``flower-seg annotate`` process.

Bad input included: an unreadable photo, a mask of the wrong size on disk, two saves from the
same version (two tabs), a write that fails (the server's file size limit lowered with
``prlimit``: the kernel refuses the write as it does on a full disk), a port already in use.
"""

import resource
import socket
import subprocess
import sys

from annotate_harness import (
    AnnotateServer, decode_png_b64, make_folder, PHOTO_SIZE, png_b64, traces_b64)
import cv2
from flower_seg_ros.annotation.server import STATIC_DIR
from flower_seg_ros.core import annotations, label_files
import numpy as np
import pytest
from time_limits import limit

STEMS = ['p1', 'p2', 'p3', 'p4', 'p5']

pytestmark = pytest.mark.timing


@pytest.fixture(scope='module')
def folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp('photos')
    make_folder(folder, STEMS)
    (folder / 'broken.jpg').write_bytes(b'\xff\xd8\xff\xe0 truncated')
    (folder / 'notes.txt').write_text('not a photo')
    whole = (folder / 'p1.jpg').read_bytes()
    (folder / 'trunc.jpg').write_bytes(whole[:len(whole) // 3])  # a header, a third of the data
    masks = folder / label_files.MASKS_DIR
    masks.mkdir()
    cv2.imwrite(str(label_files.mask_path(folder, 'p4')), np.zeros((7, 9), np.uint8))
    traces = np.zeros(PHOTO_SIZE, np.uint8)
    traces[10:20, 10:50] = label_files.TRACE_FLOWER
    cv2.imwrite(str(label_files.traces_path(folder, 'p5')), traces)
    return folder


@pytest.fixture(scope='module')
def server(folder, model_path):
    server = AnnotateServer(folder, model_path)
    yield server
    server.stop()


def _labels(value=0):
    return np.full(PHOTO_SIZE, value, np.uint8)  # display size == photo size here


def test_list_reports_each_status(server, folder):
    status, payload = server.get('/api/images')
    assert status == 200
    by_stem = {image['stem']: image for image in payload['images']}
    assert set(by_stem) == {*STEMS, 'broken', 'trunc'}  # notes.txt is no photo
    assert by_stem['broken']['status'] == annotations.UNREADABLE
    assert by_stem['p4']['status'] == annotations.UNLABELLED
    assert 'p4.png is 9x7 but the photo is 320x240' in by_stem['p4']['message']
    assert by_stem['p5']['status'] == annotations.PARTLY_LABELLED
    assert (by_stem['p1']['width'], by_stem['p1']['height']) == (320, 240)


def test_info_of_an_unreadable_photo_is_a_clear_error(server):
    status, payload = server.get('/api/images/broken')
    assert status == 422
    assert 'broken.jpg' in payload['error'] and 'not a readable image' in payload['error']
    status, payload = server.get('/api/images/nope')
    assert status == 404 and 'no photograph "nope"' in payload['error']


def test_a_photo_that_fails_to_decode_is_reported_and_listed_as_unreadable(server):
    status, info = server.get('/api/images/trunc')
    assert status == 200  # its header is fine
    labels = np.zeros((info['display_height'], info['display_width']), np.uint8)
    status, payload = server.post('/api/images/trunc/refine', {'traces': traces_b64(labels)})
    assert status == 422 and payload['error'] == 'trunc.jpg is not a readable image'
    _, listing = server.get('/api/images')
    trunc, = (image for image in listing['images'] if image['stem'] == 'trunc')
    assert trunc['status'] == annotations.UNREADABLE
    assert server.get('/api/images/trunc')[0] == 422


def test_refine_forces_the_traces_and_returns_a_full_size_mask(server):
    status, info = server.get('/api/images/p1')
    assert status == 200 and (info['display_width'], info['display_height']) == (320, 240)
    labels = _labels()
    labels[100:110, 20:120] = label_files.TRACE_FLOWER
    labels[200:210, 20:300] = label_files.TRACE_BACKGROUND
    status, payload = server.post('/api/images/p1/refine', {'traces': traces_b64(labels)})
    assert status == 200, payload
    mask = decode_png_b64(payload['mask'])
    assert mask.shape == PHOTO_SIZE and set(np.unique(mask)) <= {0, 255}
    assert (mask[labels == label_files.TRACE_FLOWER] == 255).all()
    assert (mask[labels == label_files.TRACE_BACKGROUND] == 0).all()
    assert payload['seconds'] >= 0 and payload['work_scale'] == 1.0


def test_refine_rejects_traces_of_the_wrong_size(server):
    status, payload = server.post('/api/images/p1/refine',
                                  {'traces': traces_b64(np.zeros((10, 10), np.uint8))})
    assert status == 400 and 'expected 320x240 labels' in payload['error']
    status, payload = server.post('/api/images/p1/refine', {'traces': 'not base64!'})
    assert status == 400 and 'base64' in payload['error']


def test_toggle_removes_the_clicked_blob(server):
    mask = np.zeros(PHOTO_SIZE, bool)
    mask[50:60, 50:60] = True
    mask[150:160, 150:170] = True
    status, payload = server.post('/api/images/p1/toggle',
                                  {'mask': png_b64(mask), 'x': 55, 'y': 52})
    assert status == 200, payload
    new = decode_png_b64(payload['mask']) > 127
    assert not new[50:60, 50:60].any() and new[150:160, 150:170].all()
    assert payload == {**payload, 'turned_on': False, 'changed': 100}
    status, payload = server.post('/api/images/p1/toggle',
                                  {'mask': png_b64(mask), 'x': 999, 'y': 5})
    assert status == 400 and 'outside' in payload['error']


def test_save_then_a_stale_save_is_refused(server, folder):
    _, info = server.get('/api/images/p2')
    mask = np.zeros(PHOTO_SIZE, bool)
    mask[30:80, 40:90] = True
    labels = _labels()
    labels[40:50, 50:80] = label_files.TRACE_FLOWER
    status, payload = server.post('/api/images/p2/save', {
        'mask': png_b64(mask), 'traces': traces_b64(labels), 'version': info['version']})
    assert status == 200, payload
    assert payload['status'] == annotations.LABELLED and payload['version'] != info['version']
    saved = cv2.imread(str(label_files.mask_path(folder, 'p2')), cv2.IMREAD_UNCHANGED)
    traces = cv2.imread(str(label_files.traces_path(folder, 'p2')), cv2.IMREAD_UNCHANGED)
    assert saved.dtype == np.uint8 and saved.shape == PHOTO_SIZE
    assert ((saved == 255) == mask).all() and set(np.unique(saved)) == {0, 255}
    assert (traces == labels).all()
    before = label_files.mask_path(folder, 'p2').read_bytes()
    status, stale = server.post('/api/images/p2/save', {
        'mask': png_b64(~mask), 'traces': traces_b64(labels), 'version': info['version']})
    assert status == 409 and 'another tab' in stale['error']
    assert label_files.mask_path(folder, 'p2').read_bytes() == before
    _, reopened = server.get('/api/images/p2')
    assert reopened['version'] == payload['version'] and reopened['has_mask']
    status, png = server.get('/api/images/p2/mask.png')
    assert status == 200
    assert ((cv2.imdecode(np.frombuffer(png, np.uint8), 0) == 255) == mask).all()


def test_traces_only_save_makes_a_partly_labelled_photo_and_keeps_the_old_mask(server, folder):
    _, info = server.get('/api/images/p3')
    first = np.zeros(PHOTO_SIZE, bool)
    first[:10] = True
    status, payload = server.post('/api/images/p3/save', {
        'mask': png_b64(first), 'traces': traces_b64(_labels()), 'version': info['version']})
    assert status == 200
    labels = _labels()
    labels[0:5, 0:5] = label_files.TRACE_BACKGROUND
    status, payload = server.post('/api/images/p3/save', {
        'mask': None, 'traces': traces_b64(labels), 'version': payload['version']})
    assert status == 200, payload
    assert payload['status'] == annotations.PARTLY_LABELLED
    assert payload['set_aside'] == ['p3.png.bak']
    assert not label_files.mask_path(folder, 'p3').exists()
    kept = cv2.imread(str(folder / 'masks' / 'p3.png.bak'), cv2.IMREAD_UNCHANGED)
    assert ((kept == 255) == first).all()


def test_a_wrong_size_mask_is_not_served_and_is_kept_aside_by_a_save(server, folder):
    status, info = server.get('/api/images/p4')
    assert status == 200 and not info['has_mask']
    assert '9x7' in info['message']
    status, payload = server.get('/api/images/p4/mask.png')
    assert status == 409 and 'belongs to another image size' in payload['error']
    status, payload = server.post('/api/images/p4/save', {
        'mask': png_b64(np.zeros(PHOTO_SIZE, bool)), 'traces': traces_b64(_labels()),
        'version': info['version']})
    assert status == 200, payload
    assert payload['set_aside'] == ['p4.png.bak'] and payload['message'] == ''
    assert cv2.imread(str(folder / 'masks' / 'p4.png.bak'), 0).shape == (7, 9)


def test_a_failed_write_keeps_the_saved_files_and_says_why(server, folder):
    _, info = server.get('/api/images/p5')
    labels = _labels()
    labels[0:50, 0:50] = label_files.TRACE_FLOWER
    mask = np.zeros(PHOTO_SIZE, bool)
    mask[0:50, 0:50] = True
    status, payload = server.post('/api/images/p5/save', {
        'mask': png_b64(mask), 'traces': traces_b64(labels), 'version': info['version']})
    assert status == 200
    version = payload['version']
    files = sorted((folder / 'masks').iterdir())
    contents = {path: path.read_bytes() for path in files}
    soft, hard = resource.prlimit(server.pid, resource.RLIMIT_FSIZE)
    resource.prlimit(server.pid, resource.RLIMIT_FSIZE, (64, hard))  # no file over 64 bytes
    try:
        status, failed = server.post('/api/images/p5/save', {
            'mask': png_b64(~mask), 'traces': traces_b64(labels), 'version': version})
    finally:
        resource.prlimit(server.pid, resource.RLIMIT_FSIZE, (soft, hard))
    assert status == 507
    assert 'Could not save p5: File too large' in failed['error']
    assert 'unchanged' in failed['error']
    assert sorted((folder / 'masks').iterdir()) == files  # no temporary file left behind
    assert {path: path.read_bytes() for path in files} == contents
    status, payload = server.post('/api/images/p5/save', {
        'mask': png_b64(~mask), 'traces': traces_b64(labels), 'version': version})
    assert status == 200, payload


def test_requests_from_other_pages_are_refused(server):
    status, payload = server.request('/api/images', headers={'Host': 'evil.example:80'})
    assert status == 403 and 'Host' in payload['error']
    status, payload = server.request('/api/images/p1/refine', raw=b'traces=x',
                                     headers={'Content-Type':
                                              'application/x-www-form-urlencoded'})
    assert status == 415
    status, payload = server.request('/api/images/p1/save', raw=b'{not json')
    assert status == 400 and 'not JSON' in payload['error']
    status, payload = server.get('/static/../server.py')
    assert status == 404


def test_the_page_and_its_assets_are_served_from_the_package(server):
    status, page = server.get('/')
    assert status == 200 and b'/static/annotate.js' in page
    for name in ('annotate.js', 'annotate.css', 'icon.svg'):
        status, body = server.get(f'/static/{name}')
        assert status == 200 and body == (STATIC_DIR / name).read_bytes()
    for path in STATIC_DIR.iterdir():  # no CDN: nothing refers to another host
        text = path.read_text()
        for marker in ('http://', 'https://', '//cdn', 'googleapis'):
            assert marker not in text.replace('http://www.w3.org/2000/svg', ''), (path, marker)


def test_a_port_in_use_is_a_clear_error(folder, model_path):
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = subprocess.run(
            [sys.executable, '-m', 'flower_seg_ros.cli', 'annotate', str(folder),
             '--port', str(port), '--model', str(model_path)],
            capture_output=True, text=True, timeout=limit(120))
    assert result.returncode == 1
    assert f'port {port} on 127.0.0.1 is already in use' in result.stderr
    assert '--port' in result.stderr


def test_a_missing_folder_or_an_empty_one_is_a_clear_error(tmp_path, model_path):
    for folder, expected in ((tmp_path / 'nope', 'no such folder'),
                             (tmp_path, 'holds no photographs')):
        result = subprocess.run(
            [sys.executable, '-m', 'flower_seg_ros.cli', 'annotate', str(folder),
             '--model', str(model_path)], capture_output=True, text=True, timeout=limit(120))
        assert result.returncode == 2 and expected in result.stderr


def test_a_bad_model_file_is_a_clear_error(folder, tmp_path):
    bad = tmp_path / 'bad.pt'
    bad.write_bytes(b'not weights')
    result = subprocess.run(
        [sys.executable, '-m', 'flower_seg_ros.cli', 'annotate', str(folder), '--port', '0',
         '--model', str(bad)], capture_output=True, text=True, timeout=limit(120))
    assert result.returncode == 2 and 'bad.pt' in result.stderr
