"""Helpers of the annotation tests: a folder of small photos and a real server process.

The server's waits (start-up, HTTP requests, stopping) are limits scaled by
``FLOWER_SEG_TEST_TIME_FACTOR`` (:mod:`time_limits`).
"""

import base64
import gzip
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request

import cv2
import numpy as np
from time_limits import limit

SAMPLES = Path(__file__).resolve().parents[1] / 'flower_seg_ros' / 'data' / 'samples'
#: Size of the test photos: small, so that scoring and RGR take well under a second.
PHOTO_SIZE = (240, 320)  # height, width
#: Seconds an HTTP request to the server may take (scaled).
REQUEST_TIMEOUT = 120


def real_crops(count, size=PHOTO_SIZE):
    """Return ``count`` crops ``(rgb, truth mask)`` of the shipped sample frames.

    The samples are rendered AppleB-like orchard frames with their masks; the crops are
    chosen where 5-35 % of the pixels are flower so that each holds flowers and background.
    """
    crops = []
    for index in range(3):
        image = cv2.cvtColor(cv2.imread(str(SAMPLES / f'appleb_sample_{index}.jpg')),
                             cv2.COLOR_BGR2RGB)
        truth = cv2.imread(str(SAMPLES / f'appleb_sample_{index}_mask.png'), 0) > 127
        height, width = size
        for y in range(0, image.shape[0] - height, height):
            for x in range(0, image.shape[1] - width, width):
                fraction = truth[y:y + height, x:x + width].mean()
                if 0.05 <= fraction <= 0.35:
                    crops.append((image[y:y + height, x:x + width].copy(),
                                  truth[y:y + height, x:x + width].copy()))
                if len(crops) == count:
                    return crops
    raise AssertionError(f'only {len(crops)} suitable crops in the samples')


def make_folder(folder, stems):
    """Write one crop per stem as ``folder/<stem>.jpg``; return ``{stem: truth}``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    truths = {}
    for stem, (rgb, truth) in zip(stems, real_crops(len(stems))):
        cv2.imwrite(str(folder / f'{stem}.jpg'), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 95])
        truths[stem] = truth
    return truths


class AnnotateServer:
    """``flower-seg annotate FOLDER --port 0`` in a subprocess; ``url`` once it listens.

    ``timeout``: seconds (scaled) the server may take to print its address.
    """

    def __init__(self, folder, model_path, *extra, port=0, timeout=120):
        self.command = [sys.executable, '-m', 'flower_seg_ros.cli', 'annotate', str(folder),
                        '--port', str(port), '--model', str(model_path), *extra]
        self.process = subprocess.Popen(self.command, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, text=True,
                                        env={**os.environ, 'PYTHONUNBUFFERED': '1'})
        self.output = []
        self.url = None
        deadline = time.monotonic() + limit(timeout)
        while time.monotonic() < deadline:
            line = self.process.stdout.readline()
            if not line:
                break
            self.output.append(line)
            match = re.search(r'open (http://127\.0\.0\.1:\d+/)', line)
            if match:
                self.url = match.group(1)
                return
        self.stop()
        raise AssertionError('the server did not start:\n' + ''.join(self.output))

    @property
    def pid(self):
        return self.process.pid

    def stop(self):
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(limit(10))
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        rest = self.process.stdout.read() if self.process.stdout else ''
        self.output.append(rest or '')
        if self.process.stdout:
            self.process.stdout.close()

    # -- HTTP ------------------------------------------------------------------------------

    def request(self, path, body=None, headers=None, raw=None):
        """Return ``(status, payload)``: JSON decoded, other content as bytes."""
        data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
        all_headers = {'Content-Type': 'application/json'} if data is not None else {}
        all_headers.update(headers or {})
        request = urllib.request.Request(self.url.rstrip('/') + path, data=data,
                                         headers=all_headers)
        try:
            with urllib.request.urlopen(request, timeout=limit(REQUEST_TIMEOUT)) as response:
                return response.status, _decode(response)
        except urllib.error.HTTPError as error:
            return error.code, _decode(error)

    def get(self, path):
        return self.request(path)

    def post(self, path, body):
        return self.request(path, body)


def _decode(response):
    content = response.read()
    if (response.headers.get('Content-Type') or '').startswith('application/json'):
        return json.loads(content)
    return content


def traces_b64(labels):
    """Encode display-size trace labels as the page does (gzip of the raw bytes, base64)."""
    return base64.b64encode(gzip.compress(np.ascontiguousarray(labels, np.uint8).tobytes())
                            ).decode()


def png_b64(mask):
    """Encode a bool mask as a 0/255 PNG in base64."""
    ok, data = cv2.imencode('.png', mask.astype(np.uint8) * 255)
    assert ok
    return base64.b64encode(data.tobytes()).decode()


def decode_png_b64(text):
    return cv2.imdecode(np.frombuffer(base64.b64decode(text), np.uint8), cv2.IMREAD_UNCHANGED)
