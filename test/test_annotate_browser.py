"""The annotation page in a real browser: Debian's chromium, headless, driven by Selenium.

A real ``flower-seg annotate`` process serves a folder of small photos (crops of the shipped
sample frames) and the shipped weights; the tests paint with pointer events, refine, toggle, undo,
save and reopen, then read the files the page saved. ``scripts/install_browser.sh`` (called
by ``scripts/test.sh``) installs the browser; without it these tests skip, saying why.
"""

import os
from pathlib import Path
import subprocess

from annotate_harness import AnnotateServer, make_folder, PHOTO_SIZE
import cv2
from flower_seg_ros.core import label_files
import numpy as np
import pytest
from time_limits import limit

CHROMIUM = '/usr/bin/chromium'
CHROMEDRIVER = '/usr/bin/chromedriver'
ROOT = Path(__file__).resolve().parents[1]
#: The page paints on a copy 200 px wide (the photos are 320 px): traces are scaled up.
DISPLAY_SIDE = 200
STEMS = ['a_draw', 'b_toggle', 'c_conflict', 'd_wrong_size', 'e_undo', 'f_draft']

pytestmark = pytest.mark.timing


def _browser_missing():
    if os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER):
        return None
    installer = ROOT / 'scripts' / 'install_browser.sh'
    result = subprocess.run(['bash', str(installer)], capture_output=True, text=True)
    if result.returncode == 0 and os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER):
        return None
    return ('chromium / chromedriver not installed and scripts/install_browser.sh could not '
            f'install them: {result.stderr.strip()[-300:]}')


@pytest.fixture(scope='module')
def folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp('photos')
    make_folder(folder, STEMS)
    (folder / 'broken.jpg').write_bytes(b'not a jpeg at all')
    (folder / label_files.MASKS_DIR).mkdir()
    cv2.imwrite(str(label_files.mask_path(folder, 'd_wrong_size')),
                np.full((10, 10), 255, np.uint8))
    return folder


@pytest.fixture(scope='module')
def server(folder, model_path):
    server = AnnotateServer(folder, model_path, '--display-side', str(DISPLAY_SIDE))
    yield server
    server.stop()


@pytest.fixture(scope='module')
def driver():
    reason = _browser_missing()
    if reason:
        pytest.skip(reason)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for argument in ('--headless=new', '--no-sandbox', '--disable-dev-shm-usage',
                     '--window-size=1200,800', '--disable-gpu'):
        options.add_argument(argument)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_script_timeout(limit(60))
    yield driver
    driver.quit()


# -- page helpers ------------------------------------------------------------------------------

def open_photo(driver, server, stem, reload=True):
    if reload:
        driver.get('about:blank')
    driver.get(f'{server.url}#{stem}')
    wait_idle(driver, stem)


def wait_idle(driver, stem=None, timeout=90):
    from selenium.webdriver.support.ui import WebDriverWait

    def ready(d):
        body = d.execute_script(
            'return [document.body.dataset.loaded, document.body.dataset.busy]')
        loaded_ok = bool(body[0]) if stem is None else body[0] in (stem, f'error:{stem}')
        return loaded_ok and body[1] == '0'
    WebDriverWait(driver, limit(timeout)).until(ready)


def message(driver):
    return driver.find_element('id', 'message').text


def press(driver, keys):
    from selenium.webdriver.common.action_chains import ActionChains

    ActionChains(driver).send_keys(keys).perform()


def press_ctrl(driver, key):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    ActionChains(driver).key_down(Keys.CONTROL).send_keys(key).key_up(Keys.CONTROL).perform()


def client_point(driver, x, y):
    """Viewport coordinates of display pixel ``(x, y)``."""
    cx, cy = driver.execute_script('return window.annotator.displayToClient(arguments[0], '
                                   'arguments[1])', x, y)
    return int(round(cx)), int(round(cy))


def stroke(driver, points):
    """Drag the mouse through display pixels ``points`` with the left button down."""
    from selenium.webdriver.common.actions import interaction
    from selenium.webdriver.common.actions.action_builder import ActionBuilder
    from selenium.webdriver.common.actions.pointer_input import PointerInput

    mouse = PointerInput(interaction.POINTER_MOUSE, 'mouse')
    actions = ActionBuilder(driver, mouse=mouse, duration=10)
    first = client_point(driver, *points[0])
    actions.pointer_action.move_to_location(*first).pointer_down()
    for x, y in points[1:]:
        actions.pointer_action.move_to_location(*client_point(driver, x, y))
    actions.pointer_action.pointer_up()
    actions.perform()


def click(driver, x, y):
    stroke(driver, [(x, y)])


def labels_at(driver, points):
    """Trace labels of the page's traces canvas at display pixels ``points``."""
    return driver.execute_script(
        'const labels = window.annotator.traceLabels();'
        'const w = document.getElementById("trace-layer").width;'
        'return arguments[0].map(([x, y]) => labels[y * w + x]);', points)


def line(x0, x1, y, step=4):
    return [(x, y) for x in range(x0, x1 + 1, step)]


def to_photo(x, y):
    """Display pixel -> photo pixel (the photos are 320 px wide, the display 200 px)."""
    scale = PHOTO_SIZE[1] / DISPLAY_SIDE
    return int(x * scale), int(y * scale)


# -- tests -------------------------------------------------------------------------------------

def test_list_shows_each_status_and_an_unreadable_photo_says_why(driver, server):
    open_photo(driver, server, 'broken')
    items = driver.find_elements('css selector', '#image-list li')
    statuses = {item.get_attribute('data-stem'): item.get_attribute('data-status')
                for item in items}
    assert statuses['broken'] == 'unreadable'
    assert statuses['a_draw'] in ('unlabelled', 'labelled')
    assert 'not a readable image' in message(driver)
    warned = driver.find_element('css selector', '#image-list li[data-stem="d_wrong_size"]')
    assert 'warn' in warned.get_attribute('class')
    assert '10x10' in warned.get_attribute('title')


def test_draw_refine_save_writes_the_label_files_and_the_page_resumes(driver, server, folder):
    open_photo(driver, server, 'a_draw')
    assert "the model's mask" in message(driver)
    flower_line, background_line = line(20, 70, 30), line(20, 70, 100)
    press(driver, 'f')
    stroke(driver, flower_line)
    press(driver, 'b')
    stroke(driver, background_line)
    assert labels_at(driver, flower_line[1:-1]) == [2] * (len(flower_line) - 2)
    assert labels_at(driver, background_line[1:-1]) == [1] * (len(background_line) - 2)
    press(driver, 'r')
    wait_idle(driver)
    assert 'Refined in' in message(driver)
    press(driver, 's')
    wait_idle(driver)
    assert 'Saved the mask and traces' in message(driver), message(driver)

    mask = cv2.imread(str(label_files.mask_path(folder, 'a_draw')), cv2.IMREAD_UNCHANGED)
    traces = cv2.imread(str(label_files.traces_path(folder, 'a_draw')), cv2.IMREAD_UNCHANGED)
    assert mask.shape == PHOTO_SIZE and mask.dtype == np.uint8
    assert set(np.unique(mask)) <= {0, 255}
    assert traces.shape == PHOTO_SIZE and set(np.unique(traces)) <= {0, 1, 2}
    for x, y in flower_line[1:-1]:
        px, py = to_photo(x, y)
        assert traces[py, px] == label_files.TRACE_FLOWER
        assert mask[py, px] == 255  # a traced flower pixel is flower, whatever the model said
    for x, y in background_line[1:-1]:
        px, py = to_photo(x, y)
        assert traces[py, px] == label_files.TRACE_BACKGROUND
        assert mask[py, px] == 0
    assert (traces == 0).mean() > 0.8  # only the strokes were traced
    item = driver.find_element('css selector', '#image-list li[data-stem="a_draw"]')
    assert item.get_attribute('data-status') == 'labelled'

    # Resume: a fresh page goes to a photo that still needs labels...
    driver.get('about:blank')
    driver.get(server.url)
    wait_idle(driver)
    current = driver.execute_script('return window.annotator.state.stem')
    assert current != 'a_draw'
    assert current in STEMS
    # ... and reopening the saved one shows its saved traces and mask.
    open_photo(driver, server, 'a_draw')
    assert 'the saved mask' in message(driver)
    assert labels_at(driver, flower_line[2:-2]) == [2] * (len(flower_line) - 4)
    assert labels_at(driver, background_line[2:-2]) == [1] * (len(background_line) - 4)


def _mask_pixel(driver):
    """Return a display pixel inside the mask drawn on the page, or None."""
    return driver.execute_script(
        'const c = document.getElementById("mask-layer");'
        'const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;'
        'let best = null;'
        'for (let y = 2; y < c.height - 2; y++) for (let x = 2; x < c.width - 2; x++) {'
        '  let all = true;'
        '  for (let dy = -2; dy <= 2 && all; dy++) for (let dx = -2; dx <= 2; dx++)'
        '    if (d[((y + dy) * c.width + x + dx) * 4 + 3] === 0) { all = false; break; }'
        '  if (all) return [x, y];'
        '}'
        'return best;')


def _mask_alpha(driver, x, y):
    return driver.execute_script(
        'const c = document.getElementById("mask-layer");'
        'return c.getContext("2d").getImageData(arguments[0], arguments[1], 1, 1).data[3];', x, y)


def test_a_click_toggles_a_blob_and_undo_brings_it_back(driver, server):
    open_photo(driver, server, 'b_toggle')
    point = _mask_pixel(driver)
    assert point is not None, 'the model marked no flower on a crop that holds blossoms'
    press(driver, 't')
    click(driver, *point)
    wait_idle(driver)
    assert 'Removed a blob' in message(driver), message(driver)
    assert _mask_alpha(driver, *point) == 0
    press(driver, 'f')
    press_ctrl(driver, 'z')
    wait_idle(driver)
    driver.execute_script('return new Promise((r) => setTimeout(r, 300))')
    assert _mask_alpha(driver, *point) == 255


def test_undo_and_redo_of_strokes(driver, server):
    open_photo(driver, server, 'e_undo')
    points = line(30, 90, 60)
    press(driver, 'f')
    stroke(driver, points)
    assert labels_at(driver, points[1:-1]) == [2] * (len(points) - 2)
    press_ctrl(driver, 'z')
    assert labels_at(driver, points) == [0] * len(points)
    press_ctrl(driver, 'y')
    assert labels_at(driver, points[1:-1]) == [2] * (len(points) - 2)
    press(driver, 'e')  # the eraser removes what it crosses
    stroke(driver, [(60, 40), (60, 80)])
    assert labels_at(driver, [(60, 60)]) == [0]
    assert labels_at(driver, [(34, 60)]) == [2]


def test_unsaved_strokes_survive_a_reload(driver, server):
    open_photo(driver, server, 'f_draft')
    points = line(40, 100, 120)
    press(driver, 'b')
    stroke(driver, points)
    driver.refresh()
    wait_idle(driver, 'f_draft')
    assert 'Restored 1 unsaved stroke' in message(driver)
    assert labels_at(driver, points[1:-1]) == [1] * (len(points) - 2)


def test_a_save_from_a_stale_tab_is_refused_and_keeps_the_other_save(driver, server, folder):
    open_photo(driver, server, 'c_conflict')
    press(driver, 'f')
    stroke(driver, line(20, 60, 50))
    # Another tab saves first (through the API, with the version this page opened).
    version = driver.execute_script('return window.annotator.state.version')
    labels = np.zeros((int(DISPLAY_SIDE * PHOTO_SIZE[0] / PHOTO_SIZE[1]), DISPLAY_SIDE),
                      np.uint8)
    labels[5:10, 5:50] = label_files.TRACE_BACKGROUND
    from annotate_harness import png_b64, traces_b64
    status, payload = server.post('/api/images/c_conflict/save', {
        'mask': png_b64(np.zeros(PHOTO_SIZE, bool)), 'traces': traces_b64(labels),
        'version': version})
    assert status == 200, payload
    other = label_files.mask_path(folder, 'c_conflict').read_bytes()
    press(driver, 's')
    wait_idle(driver)
    assert 'another tab' in message(driver)
    assert label_files.mask_path(folder, 'c_conflict').read_bytes() == other


def test_a_wrong_size_mask_is_reported_and_kept_aside_on_save(driver, server, folder):
    open_photo(driver, server, 'd_wrong_size')
    assert 'is 10x10 but the photo is 320x240' in message(driver)
    press(driver, 's')
    wait_idle(driver)
    assert 'd_wrong_size.png.bak' in message(driver), message(driver)
    kept = cv2.imread(str(folder / 'masks' / 'd_wrong_size.png.bak'), cv2.IMREAD_UNCHANGED)
    assert kept.shape == (10, 10)
    saved = cv2.imread(str(label_files.mask_path(folder, 'd_wrong_size')), cv2.IMREAD_UNCHANGED)
    assert saved.shape == PHOTO_SIZE


def test_the_page_loads_nothing_from_outside(driver, server):
    open_photo(driver, server, 'e_undo')
    urls = driver.execute_script(
        'return performance.getEntriesByType("resource").map((e) => e.name)')
    assert urls
    assert all(url.startswith(server.url) or url.startswith('data:') for url in urls), urls
