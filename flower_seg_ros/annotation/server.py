"""The annotation web server: standard-library HTTP on 127.0.0.1 over a :class:`Workspace`.

Routes (JSON unless said otherwise; errors are ``{"error": message}`` with a 4xx/5xx status):

- ``GET /`` the page; ``GET /static/<name>`` its script, style sheet and icons, all shipped
  in the package (``flower_seg_ros/annotation/static``);
- ``GET /api/images``: every photograph with its status (labelled, partly labelled,
  unlabelled, unreadable) and what is wrong with its label files, if anything;
- ``GET /api/images/<stem>``: sizes, display size, status and ``version``;
- ``GET /api/images/<stem>/photo.jpg``: the display copy;
- ``GET /api/images/<stem>/mask.png``: the saved mask (0/255, full size);
- ``GET /api/images/<stem>/traces.png``: the saved traces, display size, RGBA in the page's
  colours;
- ``POST /api/images/<stem>/refine`` ``{"traces": base64 gzip labels}``: the seeded RGR mask
  (``mask``: base64 PNG, full size) and its timings;
- ``POST /api/images/<stem>/toggle`` ``{"mask": base64 PNG, "x": int, "y": int}``;
- ``POST /api/images/<stem>/save`` ``{"mask": base64 PNG or null, "traces": ..., "version"}``:
  409 when ``version`` is not the one on disk (another tab saved), 507 when writing fails.

POST bodies must be ``application/json`` (a cross-site form cannot send that without the
browser asking first) and the ``Host`` header must name the loopback address, so that no
other web page the user has open can drive the server.
"""

import base64
import binascii
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
import json
from pathlib import Path
import re
from urllib.parse import unquote

from flower_seg_ros.annotation.workspace import AnnotationError

#: Folder of the page's files.
STATIC_DIR = Path(__file__).resolve().parent / 'static'
#: Largest request body accepted (a full-size mask PNG of a 50 MP photo stays well below).
MAX_BODY = 64 * 1024 * 1024
CONTENT_TYPES = {'.html': 'text/html; charset=utf-8', '.js': 'text/javascript; charset=utf-8',
                 '.css': 'text/css; charset=utf-8', '.svg': 'image/svg+xml',
                 '.png': 'image/png', '.ico': 'image/x-icon'}
_ROUTE = re.compile(r'^/api/images/(?P<stem>[^/]+)(?:/(?P<what>[a-z.]+))?$')


class AnnotationServer(ThreadingHTTPServer):
    """A threading HTTP server bound to ``127.0.0.1:port`` that serves ``workspace``."""

    daemon_threads = True
    allow_reuse_address = False  # a second server on the same port must fail, not share it

    def __init__(self, workspace, port, verbose=False):
        self.workspace = workspace
        self.verbose = verbose
        super().__init__(('127.0.0.1', port), AnnotationHandler)

    @property
    def url(self):
        """Return the page's address."""
        return f'http://127.0.0.1:{self.server_address[1]}/'


def _b64(value, name):
    if not isinstance(value, str):
        raise AnnotationError(400, f'{name}: expected base64 text')
    try:
        return base64.b64decode(value, validate=True)
    except (binascii.Error, ValueError):
        raise AnnotationError(400, f'{name}: not valid base64') from None


class AnnotationHandler(BaseHTTPRequestHandler):
    """Route the requests of the page to the server's workspace."""

    server_version = 'flower-seg-annotate'
    protocol_version = 'HTTP/1.1'

    def log_message(self, format, *args):  # noqa: A002 -- the base class's signature
        if self.server.verbose:
            super().log_message(format, *args)

    # -- plumbing --------------------------------------------------------------------------

    def _send(self, status, body, content_type, headers=()):
        self.send_response(status)
        self.send_header('Content-Type', content_type)
        self.send_header('Content-Length', str(len(body)))
        self.send_header('Cache-Control', 'no-store')
        self.send_header('X-Content-Type-Options', 'nosniff')
        for name, value in headers:
            self.send_header(name, value)
        self.end_headers()
        if self.command != 'HEAD':
            self.wfile.write(body)

    def _json(self, status, payload):
        self._send(status, json.dumps(payload).encode(), 'application/json')

    def _error(self, error):
        self._json(error.status, {'error': error.message})

    def _check_host(self):
        host = (self.headers.get('Host') or '').rsplit(':', 1)[0].strip('[]')
        if host not in ('127.0.0.1', 'localhost'):
            raise AnnotationError(403, f'Host {host!r} refused: open the page at '
                                       f'{self.server.url}')

    def _body(self):
        if (self.headers.get('Content-Type') or '').split(';')[0].strip() != 'application/json':
            raise AnnotationError(415, 'POST bodies must be application/json')
        try:
            length = int(self.headers.get('Content-Length') or 0)
        except ValueError:
            raise AnnotationError(400, 'bad Content-Length') from None
        if length > MAX_BODY:
            raise AnnotationError(413, f'request body over {MAX_BODY} bytes')
        try:
            payload = json.loads(self.rfile.read(length) or b'null')
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise AnnotationError(400, 'request body is not JSON') from None
        if not isinstance(payload, dict):
            raise AnnotationError(400, 'request body must be a JSON object')
        return payload

    def _handle(self, method):
        try:
            self._check_host()
            method()
        except AnnotationError as error:
            self._error(error)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the page went away; nothing to answer
        except Exception as error:  # noqa: B902 -- one bad request must not stop the server
            self.log_error('internal error on %s: %r', self.path, error)
            self._json(500, {'error': f'internal error: {type(error).__name__}: {error}'})

    def do_GET(self):
        self._handle(self._get)

    def do_HEAD(self):
        self._handle(self._get)

    def do_POST(self):
        self._handle(self._post)

    # -- routes ----------------------------------------------------------------------------

    def _get(self):
        path = self.path.split('?', 1)[0]
        workspace = self.server.workspace
        if path in ('/', '/index.html'):
            return self._static('index.html')
        if path.startswith('/static/'):
            return self._static(path[len('/static/'):])
        if path == '/api/images':
            images = [{'stem': s.stem, 'file': s.file, 'status': s.status,
                       'message': s.message, 'width': s.width, 'height': s.height}
                      for s in workspace.statuses()]
            return self._json(200, {'folder': str(workspace.folder), 'images': images})
        match = _ROUTE.match(path)
        if not match:
            raise AnnotationError(404, f'no such page: {path}')
        stem, what = unquote(match['stem']), match['what']
        if what is None:
            return self._json(200, workspace.info(stem))
        if what == 'photo.jpg':
            return self._send(200, workspace.photo_jpeg(stem), 'image/jpeg')
        if what == 'mask.png':
            return self._send(200, workspace.saved_mask_png(stem), 'image/png')
        if what == 'traces.png':
            return self._send(200, workspace.saved_traces_png(stem), 'image/png')
        raise AnnotationError(404, f'no such page: {path}')

    def _static(self, name):
        target = (STATIC_DIR / name).resolve()
        if (STATIC_DIR not in target.parents or not target.is_file()
                or target.suffix not in CONTENT_TYPES):
            raise AnnotationError(404, f'no such file: {name}')
        self._send(200, target.read_bytes(), CONTENT_TYPES[target.suffix])

    def _post(self):
        path = self.path.split('?', 1)[0]
        match = _ROUTE.match(path)
        if not match or match['what'] not in ('refine', 'toggle', 'save'):
            raise AnnotationError(404, f'no such action: {path}')
        stem, what = unquote(match['stem']), match['what']
        body = self._body()
        workspace = self.server.workspace
        if what == 'refine':
            png, details = workspace.refine(stem, _b64(body.get('traces'), 'traces'))
            return self._json(200, {'mask': base64.b64encode(png).decode(), **details})
        if what == 'toggle':
            x, y = body.get('x'), body.get('y')
            if not all(isinstance(v, (int, float)) for v in (x, y)):
                raise AnnotationError(400, 'x, y: expected numbers (image pixels)')
            png, details = workspace.toggle(stem, _b64(body.get('mask'), 'mask'), int(x), int(y))
            return self._json(200, {'mask': base64.b64encode(png).decode(), **details})
        mask = body.get('mask')
        version = body.get('version')
        if not isinstance(version, str):
            raise AnnotationError(400, 'version: expected the version the page opened')
        new_version, kept = workspace.save(
            stem, None if mask is None else _b64(mask, 'mask'),
            _b64(body.get('traces'), 'traces'), version)
        statuses = {s.stem: s for s in workspace.statuses()}
        status = statuses[stem] if stem in statuses else None
        self._json(200, {'version': new_version, 'set_aside': kept,
                         'status': status.status if status else '',
                         'message': status.message if status else ''})
