"""``flower-seg annotate DIR``: label photographs in the browser (freehand traces + RGR).

Serves a page on ``http://127.0.0.1:PORT/`` (loopback only; every file of the page ships in the
package) that shows each photograph of ``DIR`` with the current model's mask, lets the user
paint flower and background traces, grows them into a mask with RGR (Refine), toggles blobs
and saves ``DIR/masks/<stem>.png`` and ``DIR/masks/<stem>.traces.png`` (see
:mod:`flower_seg_ros.core.annotations`). ``--port 0`` picks a free port. The address is
printed once the server listens; Ctrl+C stops it.
"""

import errno
from pathlib import Path
import sys
import threading

from flower_seg_ros.tools.options import add_model_option, add_scale_option

HELP = 'Label photos in the browser: traces + RGR into masks for fine-tuning (127.0.0.1 only).'
DEFAULT_PORT = 8765


def add_arguments(parser):
    parser.add_argument('folder', metavar='DIR', help='folder of photographs to label')
    parser.add_argument('--port', type=int, default=DEFAULT_PORT,
                        help=f'port on 127.0.0.1 (default {DEFAULT_PORT}; 0 = any free port)')
    add_model_option(parser, 'network weights whose mask is the starting point')
    add_scale_option(parser)
    parser.add_argument('--tau0', type=float, default=None,
                        help='RGR vote threshold tau0 in (0, 1) (default 0.3)')
    parser.add_argument('--display-side', type=int, default=None,
                        help='longest side of the copy the page paints on, in pixels '
                             '(default 2560)')
    parser.add_argument('--sets', type=int, default=None,
                        help='Monte Carlo sets of the RGR of Refine (default 4)')
    parser.add_argument('--work-megapixels', type=float, default=None,
                        help='Refine runs RGR on the photo resized to at most this many '
                             'megapixels (default 3; 5184x3456 runs at x0.41)')
    parser.add_argument('--device', default='cpu', help="torch device, e.g. 'cpu' or 'cuda'")
    parser.add_argument('--verbose', action='store_true', help='log every request')


def _fail(message, code=2):
    print(f'flower-seg annotate: {message}', file=sys.stderr)
    return code


def run(args):
    folder = Path(args.folder)
    if not folder.is_dir():
        return _fail(f'{folder}: no such folder')
    if not 0 <= args.port <= 65535:
        return _fail(f'--port: must lie in [0, 65535], got {args.port}')
    if args.display_side is not None and args.display_side < 64:
        return _fail(f'--display-side: must be at least 64, got {args.display_side}')
    if args.sets is not None and args.sets < 1:
        return _fail(f'--sets: must be at least 1, got {args.sets}')
    if args.work_megapixels is not None and not args.work_megapixels > 0:
        return _fail(f'--work-megapixels: must be positive, got {args.work_megapixels}')

    from flower_seg_ros.annotation.server import AnnotationServer
    from flower_seg_ros.annotation.workspace import DISPLAY_SIDE, Workspace
    from flower_seg_ros.core import label_files
    from flower_seg_ros.core.refinement.rgr import warm_up
    from flower_seg_ros.core.refinement.seeded import REFINE_SETS, WORK_PIXELS
    import numpy as np

    try:
        photos = label_files.images_by_stem(folder)
    except ValueError as error:
        return _fail(str(error).removeprefix('root: '))
    if not photos:
        return _fail(f'{folder} holds no photographs (looked for '
                     f'{", ".join(label_files.IMAGE_EXTENSIONS)})')
    try:
        # Bind before loading the model so that a taken port is reported at once.
        server = AnnotationServer(None, args.port, verbose=args.verbose)
    except OSError as error:
        if error.errno == errno.EADDRINUSE:
            return _fail(f'port {args.port} on 127.0.0.1 is already in use (another annotate '
                         'running?); stop it or choose another port with --port', 1)
        return _fail(f'cannot listen on 127.0.0.1:{args.port}: {error.strerror or error}', 1)
    try:
        segmenter = _segmenter(args)
    except ValueError as error:  # ModelFileError, bad --scale / --tau0
        server.server_close()
        return _fail(str(error))

    def warm_up_all():
        # Load (or compile) RGR's kernels, and freeze the CPU network for the portrait size,
        # while the user opens the page, so that the first photo is scored at full speed.
        warm_up()
        try:
            segmenter.score(np.zeros((64, 64, 3), np.uint8))
        except Exception:  # noqa: B902 - the first real photo reports any error itself
            pass

    threading.Thread(target=warm_up_all, name='warm-up', daemon=True).start()
    server.workspace = Workspace(
        folder, segmenter, display_side=args.display_side or DISPLAY_SIDE,
        work_pixels=WORK_PIXELS if args.work_megapixels is None else args.work_megapixels * 1e6,
        n_sets=args.sets or REFINE_SETS)
    print(f'flower-seg annotate: {len(photos)} photos in {folder.resolve()}; labels go to '
          f'{folder.resolve() / label_files.MASKS_DIR}', flush=True)
    print(f'flower-seg annotate: open {server.url} (Ctrl+C stops)', flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print('flower-seg annotate: stopped', file=sys.stderr)
    finally:
        server.workspace.close()
        server.server_close()
    return 0


def _segmenter(args):
    import dataclasses

    from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
    from flower_seg_ros.core.refinement import RGRParams

    rgr = RGRParams() if args.tau0 is None else RGRParams(tau0=args.tau0)
    config = PipelineConfig(rgr=rgr)
    if args.scale is not None:
        config = dataclasses.replace(config, scale=args.scale)
    return FlowerSegmenter.from_model_file(args.model, device=args.device, config=config)
