"""``flower-seg bench-annotate``: time the annotation page's Refine on a full-size photograph.

Refine is what the server does when the user presses R: decode the page's traces, run RGR
seeded by them on the cached scores and send the full-size mask back as PNG. The photograph
is ``--photo FILE`` scored once by the network (``--model``, ``--scale``), or by default the
deterministic synthetic orchard frame of ``flower-seg bench`` (``--size``, default 5184x3456)
with its network-like scores. The traces are ``--strokes`` flower strokes across flowers and
as many background strokes across the foliage, 12 display pixels wide, as a user paints
them. Printed: the median and maximum over ``--repeat`` runs of the server-side Refine and of
the whole HTTP request to a real server on 127.0.0.1 (what the page waits for, without the
browser's PNG decode), with the stage timings of the last run, the process CPU time of the
server-side Refine (all threads; on a busy machine the wall time is inflated, the CPU time
much less) and the load average.
"""

import os
import statistics
import sys
import time

from flower_seg_ros.tools.options import add_model_option, add_scale_option

HELP = "Time the annotation page's Refine (seeded RGR) on a full-size photograph."


def add_arguments(parser):
    parser.add_argument('--size', default='5184x3456', help='WxH of the synthetic frame')
    parser.add_argument('--photo', default=None, metavar='FILE',
                        help='time a real photograph instead (scored once by the network)')
    add_model_option(parser, 'network weights for --photo')
    add_scale_option(parser, default=0.25,
                     text='image-to-network scale for --photo (default 0.25, 5184x3456)')
    parser.add_argument('--strokes', type=int, default=20,
                        help='flower strokes and background strokes each (default 20)')
    parser.add_argument('--repeat', type=int, default=3, help='timed runs (default 3)')


def _traces(shape, truth, display, strokes, rng):
    """Return display-size trace labels: flower strokes on flowers, background off them."""
    import cv2
    import numpy as np

    from flower_seg_ros.core.label_files import TRACE_BACKGROUND, TRACE_FLOWER

    labels = np.zeros(display, np.uint8)
    fy, fx = display[0] / shape[0], display[1] / shape[1]
    ys, xs = np.nonzero(truth)
    bys, bxs = np.nonzero(~truth[::8, ::8])
    for _ in range(strokes):
        i = int(rng.integers(0, len(ys)))
        cx, cy = xs[i] * fx, ys[i] * fy
        cv2.line(labels, (int(cx - 15), int(cy - 5)), (int(cx + 15), int(cy + 5)),
                 TRACE_FLOWER, 12)
        j = int(rng.integers(0, len(bys)))
        bx, by = bxs[j] * 8 * fx, bys[j] * 8 * fy
        cv2.line(labels, (int(bx - 60), int(by)), (int(bx + 60), int(by + 30)),
                 TRACE_BACKGROUND, 12)
    return labels


def run(args):
    import base64
    import gzip
    import json
    from pathlib import Path
    import tempfile
    import threading
    import urllib.request

    import cv2
    import numpy as np

    from flower_seg_ros.annotation.server import AnnotationServer
    from flower_seg_ros.annotation.workspace import display_shape, Workspace
    from flower_seg_ros.core.label_files import load_image
    from flower_seg_ros.core.normalization import softmax_scores
    from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
    from flower_seg_ros.core.refinement.rgr import warm_up
    from flower_seg_ros.tools.bench import make_bench_input, parse_sizes

    rng = np.random.default_rng(0)
    warm_up()
    with tempfile.TemporaryDirectory() as folder:
        if args.photo:
            image = load_image(args.photo)
            segmenter = FlowerSegmenter.from_model_file(
                args.model, config=PipelineConfig(scale=args.scale))
            start = time.perf_counter()
            fg = segmenter.score(image).fg
            print(f'scored {args.photo} ({image.shape[1]}x{image.shape[0]}) in '
                  f'{time.perf_counter() - start:.2f} s (network at scale {args.scale})')
            truth = fg > segmenter.config.rgr.tau0
            if not truth.any():
                truth = fg >= fg.max()
        else:
            (height, width), = parse_sizes(args.size)
            image, truth, m_b, m_f = make_bench_input((height, width))
            fg = softmax_scores(m_b, m_f)[1]
            # Its network-like scores stand for the network's (Refine never runs the network).
            segmenter = FlowerSegmenter.from_model_file(args.model)
        stem = 'bench'
        cv2.imwrite(str(Path(folder) / f'{stem}.jpg'), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        workspace = Workspace(folder, segmenter)
        workspace.cache_scores(stem, image, fg)
        display = display_shape(image.shape, workspace.display_side)
        labels = _traces(image.shape[:2], truth, display, args.strokes, rng)
        traces_gz = gzip.compress(labels.tobytes())
        server = AnnotationServer(workspace, 0)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        body = json.dumps({'traces': base64.b64encode(traces_gz).decode()}).encode()
        local, cpu, remote, details = [], [], [], {}
        for _ in range(args.repeat):
            start, start_cpu = time.perf_counter(), time.process_time()
            _, details = workspace.refine(stem, traces_gz)
            local.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
            request = urllib.request.Request(
                f'{server.url}api/images/{stem}/refine', data=body,
                headers={'Content-Type': 'application/json'})
            start = time.perf_counter()
            with urllib.request.urlopen(request) as response:
                json.load(response)
            remote.append(time.perf_counter() - start)
        server.shutdown()
        server.server_close()
    height, width = image.shape[:2]
    print(f'Refine on {width}x{height}, {args.strokes}+{args.strokes} strokes, display '
          f'{display[1]}x{display[0]}, RGR at x{details["work_scale"]}, '
          f'{len(local)} runs:')
    print(f'  server-side refine: median {statistics.median(local):.2f} s, '
          f'max {max(local):.2f} s; CPU time (all threads) median '
          f'{statistics.median(cpu):.2f} s')
    print(f'  load average (1 min) at the end: {os.getloadavg()[0]:.1f} on '
          f'{os.cpu_count()} cores')
    print(f'  HTTP round trip:    median {statistics.median(remote):.2f} s, '
          f'max {max(remote):.2f} s')
    stages = ', '.join(f'{name} {seconds:.2f}' for name, seconds in details['stages'].items())
    print(f'  stages of the last run (s): {stages}')
    sys.stdout.flush()
    return 0
