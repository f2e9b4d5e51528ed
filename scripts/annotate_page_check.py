#!/usr/bin/env python3
"""Drive the annotation page in headless chromium: docs/annotate.md screenshot, drawing smoothness.

    python scripts/annotate_page_check.py --screenshot docs/annotate_page.png
    python scripts/annotate_page_check.py --drawing 5184x3456

``--screenshot PNG``: serves four real FruitCount apple blossom photographs from shared/data
(else the shipped synthetic sample frames) with ``flower-seg annotate``, paints a flower and a
background stroke with pointer events, presses R (Refine) and saves the page as PNG.
``--drawing WxH``: serves the synthetic orchard frame of ``flower-seg bench`` at that size,
then paints a long stroke of mouse moves while the page records every animation frame,
and prints the frame intervals while drawing (median, 95th percentile, maximum, frames over
33 ms = at least one dropped at 60 Hz). Needs /usr/bin/chromium and /usr/bin/chromedriver
(scripts/install_browser.sh).
"""

import argparse
from pathlib import Path
import shutil
import statistics
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))

from annotate_harness import AnnotateServer, SAMPLES  # noqa: E402
from flower_seg_ros.core.network import default_model_path  # noqa: E402


def browser(width, height):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = '/usr/bin/chromium'
    for argument in ('--headless=new', '--no-sandbox', '--disable-dev-shm-usage',
                     f'--window-size={width},{height}', '--hide-scrollbars'):
        options.add_argument(argument)
    driver = webdriver.Chrome(service=Service('/usr/bin/chromedriver'), options=options)
    driver.set_script_timeout(120)
    return driver


def wait_loaded(driver, timeout=300):
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, timeout).until(lambda d: d.execute_script(
        'return Boolean(document.body.dataset.loaded) && document.body.dataset.busy === "0"'))


def drag(driver, points, duration=10):
    from selenium.webdriver.common.actions import interaction
    from selenium.webdriver.common.actions.action_builder import ActionBuilder
    from selenium.webdriver.common.actions.pointer_input import PointerInput

    def client(x, y):
        cx, cy = driver.execute_script(
            'return window.annotator.displayToClient(arguments[0], arguments[1])', x, y)
        return int(round(cx)), int(round(cy))

    mouse = PointerInput(interaction.POINTER_MOUSE, 'mouse')
    actions = ActionBuilder(driver, mouse=mouse, duration=duration)
    actions.pointer_action.move_to_location(*client(*points[0])).pointer_down()
    for point in points[1:]:
        actions.pointer_action.move_to_location(*client(*point))
    actions.pointer_action.pointer_up()
    actions.perform()


def press(driver, keys):
    from selenium.webdriver.common.action_chains import ActionChains

    ActionChains(driver).send_keys(keys).perform()


FIND_MASK = """
const c = document.getElementById('mask-layer');
const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
let best = null, bestDistance = Infinity;
for (let y = 0; y < c.height; y += 2) for (let x = 0; x < c.width; x += 2) {
  const distance = Math.hypot(x - c.width * 0.5, y - c.height * 0.45);
  if (d[(y * c.width + x) * 4 + 3] && distance < bestDistance) {
    best = [x, y]; bestDistance = distance; }
}
return best;
"""


def screenshot(target, fruitcount):
    """Label a real photo (FruitCount, when shared/data has it) and save the page as PNG."""
    real = sorted(Path(fruitcount).glob('Tree_9_East_*.png'))[:4]
    photos = real or [SAMPLES / f'appleb_sample_{index}.jpg' for index in range(3)]
    scale = ['--scale', '0.75'] if real else []  # FruitCount: phone photos (docs/evaluation.md)
    with tempfile.TemporaryDirectory() as folder:
        for photo in photos:
            shutil.copy(photo, folder)
        server = AnnotateServer(folder, default_model_path(), *scale, timeout=300)
        driver = browser(1400, 900)
        try:
            driver.get(f'{server.url}#{photos[0].stem}')
            wait_loaded(driver)
            viewport = driver.execute_script(
                'const v = document.getElementById("viewport");'
                'return [v.clientWidth, v.clientHeight]')
            driver.execute_script('window.annotator.zoomAt(1.7, arguments[0], arguments[1])',
                                  viewport[0] * 0.5, viewport[1] * 0.45)
            x, y = driver.execute_script(FIND_MASK)
            press(driver, 'f')
            drag(driver, [(x - 30 + 6 * i, y + 3) for i in range(10)])
            press(driver, 'b')
            drag(driver, [(x - 60 + 8 * i, y + 70 + 2 * i) for i in range(14)])
            press(driver, 'r')
            time.sleep(0.5)
            wait_loaded(driver)
            time.sleep(0.5)
            driver.save_screenshot(str(target))
            print(f'wrote {target} ({photos[0].name}); page message: '
                  f'{driver.find_element("id", "message").text}')
        finally:
            driver.quit()
            server.stop()


RECORD_FRAMES = """
window.__generation = (window.__generation || 0) + 1;
const generation = window.__generation;
window.__frames = [];
const tick = (t) => {
  if (generation !== window.__generation) return;  // a newer recorder took over
  window.__frames.push(t);
  requestAnimationFrame(tick);
};
requestAnimationFrame(tick);
"""


def drawing(size):
    import cv2

    from flower_seg_ros.tools.bench import make_bench_input, parse_sizes

    (height, width), = parse_sizes(size)
    image, _, _, _ = make_bench_input((height, width))
    with tempfile.TemporaryDirectory() as folder:
        cv2.imwrite(str(Path(folder) / 'frame.jpg'), cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 92])
        server = AnnotateServer(folder, default_model_path(), '--scale', '0.25', timeout=300)
        driver = browser(1400, 900)
        try:
            driver.get(server.url)
            wait_loaded(driver)
            info = driver.execute_script('return window.annotator.state.info')
            w, h = info['display_width'], info['display_height']
            press(driver, '++')  # zoomed in: every layer is scaled by the compositor
            press(driver, 'f')
            points = [(w * (0.3 + 0.4 * i / 600), h * (0.4 + 0.1 * (i % 50) / 50))
                      for i in range(600)]
            # The same page left alone first: drops that happen anyway (a loaded machine).
            driver.execute_script(RECORD_FRAMES)
            time.sleep(10)
            idle = driver.execute_script('return window.__frames')
            driver.execute_script(RECORD_FRAMES)
            start = time.perf_counter()
            drag(driver, points, duration=16)
            seconds = time.perf_counter() - start
            frames = driver.execute_script('return window.__frames')
        finally:
            driver.quit()
            server.stop()
    print(f'drawing on {width}x{height} (display {w}x{h}, zoomed): {len(points)} pointer '
          f'moves in {seconds:.1f} s')
    for name, times in (('idle page, 10 s', idle), ('while drawing', frames)):
        intervals = sorted(b - a for a, b in zip(times, times[1:]))
        print(f'  {name}: {len(times)} frames, interval median '
              f'{statistics.median(intervals):.1f} ms, '
              f'p95 {intervals[int(0.95 * (len(intervals) - 1))]:.1f} ms, '
              f'max {intervals[-1]:.1f} ms; over 33 ms: '
              f'{sum(1 for i in intervals if i > 33.4)} of {len(intervals)}')


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--screenshot', type=Path,
                        help='write the docs/annotate.md screenshot here')
    parser.add_argument('--fruitcount', type=Path, default=None,
                        help='folder of the FruitCount photographs (default: shared/data)')
    parser.add_argument('--drawing', metavar='WxH', help='measure frames while drawing')
    args = parser.parse_args()
    if args.screenshot:
        from flower_seg_ros.core.datasets import FRUITCOUNT

        screenshot(args.screenshot, args.fruitcount or FRUITCOUNT)
    if args.drawing:
        drawing(args.drawing)
    return 0


if __name__ == '__main__':
    sys.exit(main())
