"""``flower-seg bench-stream``: frames per second of the pipeline on a stream of frames.

The node's work without ROS: a stream of ``--frames`` synthetic 2704x1520 orchard frames
(the ``flower-seg bench`` scene, ``--scenes`` of them in turn) goes through
:class:`~flower_seg_ros.core.pipeline.FlowerSegmenter` on ``--device`` (``cpu`` or
``cuda``/``cuda:N``) with the node's defaults (scale 0.5, ``rgr+densecrf``, RGR at 0.5, the
CRF at 0.25; ``--refinement`` and the work-scale options change them). Three figures per
run, each the median over the timed frames after ``--warm-up`` untimed ones:

- ``network``: portraits -> raw scores (upload, CNN, download), what a GPU speeds up;
- ``scores``: the whole of :meth:`FlowerSegmenter.score` (resize, portraits, network,
  fusion, resize back, softmax);
- ``end to end``: :meth:`FlowerSegmenter.segment` (scores, refinement, counting), the
  node's processing time per frame without the ROS transport.

A CUDA device that torch cannot use is an error (exit status 2) naming the device and the
torch build, never a silent fall-back to the CPU. ``scripts/gpu_bench.sh`` runs this and
``flower-seg bench-node`` on a CUDA machine.
"""

import dataclasses
import statistics
import sys
import time

from flower_seg_ros.core.defaults import DEFAULT_SCALE
from flower_seg_ros.tools.options import (
    add_model_option, add_refinement_options, add_scale_option)

HELP = 'Frames per second of the pipeline on a stream of 2704x1520 frames (CPU or CUDA).'


def add_arguments(parser):
    parser.add_argument('--device', default='cpu',
                        help='torch device: cpu (default), cuda or cuda:N')
    parser.add_argument('--frames', type=int, default=10,
                        help='timed frames (default 10)')
    parser.add_argument('--warm-up', type=int, default=2,
                        help='untimed frames first (default 2: cuDNN picks its kernels)')
    parser.add_argument('--size', default='2704x1520', metavar='WIDTHxHEIGHT',
                        help='frame size (default 2704x1520)')
    parser.add_argument('--scenes', type=int, default=2,
                        help='distinct synthetic scenes the stream cycles through (default 2)')
    add_model_option(parser, 'network weights')
    add_scale_option(parser, default=DEFAULT_SCALE,
                     text=f'image-to-network scale (default {DEFAULT_SCALE:g}, the node default)')
    parser.add_argument('--batch-size', type=int, default=None,
                        help='portraits per network batch (default 8; a GPU likes all of a '
                             "frame's portraits at once, e.g. 16)")
    add_refinement_options(parser, crf_weights=False, work_scales='shipped')
    parser.add_argument('--sets', type=int, default=None,
                        help='RGR Monte Carlo sets (default 10)')


def check_device(device):
    """Return ``torch.device(device)`` when torch can run on it, else raise ValueError.

    A CUDA device needs a CUDA build of torch, a visible GPU and (for ``cuda:N``) that
    index; the message names what is missing.
    """
    import torch

    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f'device: {device!r} is not a torch device ({exc})') from None
    if parsed.type == 'cpu':
        return parsed
    if parsed.type != 'cuda':
        raise ValueError(f'device: {device!r}: only cpu and cuda devices are supported')
    if not torch.cuda.is_available():
        build = (f'CUDA {torch.version.cuda}' if torch.version.cuda
                 else 'a CPU-only build, see the README (GPU users)')
        raise ValueError(f'device: {device!r}: CUDA is not available (torch '
                         f'{torch.__version__}, {build}; no usable GPU or driver)')
    count = torch.cuda.device_count()
    if parsed.index is not None and parsed.index >= count:
        raise ValueError(f'device: {device!r}: only {count} CUDA device(s) visible')
    return parsed


def _parse_size(text):
    from flower_seg_ros.tools.bench import parse_sizes

    sizes = parse_sizes(text)
    if len(sizes) != 1:
        raise ValueError(f'size: expected one WIDTHxHEIGHT, got {text!r}')
    return sizes[0]


def _sync(device):
    import torch

    if device.type == 'cuda':
        torch.cuda.synchronize(device)


def run(args):
    try:
        if args.frames < 1 or args.warm_up < 0 or args.scenes < 1:
            raise ValueError('frames and scenes must be at least 1, warm-up at least 0')
        shape = _parse_size(args.size)
        device = check_device(args.device)
    except ValueError as exc:
        print(f'flower-seg bench-stream: {exc}', file=sys.stderr)
        return 2

    import torch

    from flower_seg_ros.core.network import TorchPortraitScorer
    from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
    from flower_seg_ros.core.portraits import make_layout, resize_image, split_portraits
    from flower_seg_ros.core.refinement import warm_up
    from flower_seg_ros.tools.bench import make_bench_input

    try:
        # The shipped pipeline, with what the options change.
        shipped = PipelineConfig()
        config = dataclasses.replace(
            shipped, scale=args.scale, refinement=args.refinement,
            batch_size=shipped.batch_size if args.batch_size is None else args.batch_size,
            rgr=dataclasses.replace(
                shipped.rgr, work_scale=args.rgr_work_scale,
                n_sets=shipped.rgr.n_sets if args.sets is None else args.sets),
            densecrf=dataclasses.replace(shipped.densecrf, work_scale=args.crf_work_scale))
        segmenter = FlowerSegmenter.from_model_file(args.model, device=str(device),
                                                    config=config)
    except ValueError as exc:
        print(f'flower-seg bench-stream: {exc}', file=sys.stderr)
        return 2
    name = torch.cuda.get_device_name(device) if device.type == 'cuda' else 'CPU'
    threads = f', {torch.get_num_threads()} torch threads' if device.type == 'cpu' else ''
    print(f'device {device} ({name}{threads}), torch {torch.__version__}; '
          f'{shape[1]}x{shape[0]} frames, scale {config.scale:g}, batch {config.batch_size}, '
          f'refinement {config.refinement} (RGR x{config.rgr.work_scale:g}, '
          f'CRF x{config.densecrf.work_scale:g})', flush=True)
    frames = [make_bench_input(shape, seed=seed)[0] for seed in range(args.scenes)]
    warm_up()
    scaled = [resize_image(frame, config.scale) for frame in frames]
    layout = make_layout(scaled[0].shape, config.portrait_size, config.overlap)
    portraits = [split_portraits(s, layout.size, config.overlap)[0] for s in scaled]
    scorer = segmenter.scorer
    assert isinstance(scorer, TorchPortraitScorer)

    def timed(fn):
        seconds = []
        for i in range(args.warm_up + args.frames):
            _sync(device)
            start = time.perf_counter()
            result = fn(i % args.scenes)
            _sync(device)
            if i >= args.warm_up:
                seconds.append(time.perf_counter() - start)
        return seconds, result

    rows = []
    net_s, _ = timed(lambda i: scorer(portraits[i]))
    rows.append(('network', net_s, f'{layout.count} portraits of {layout.size}x{layout.size}'))
    score_s, _ = timed(lambda i: segmenter.score(frames[i]))
    rows.append(('scores', score_s, 'resize, portraits, network, fusion, resize back, softmax'))
    stages = []

    def segment(i):
        result = segmenter.segment(frames[i])
        stages.append(result.timings)
        return result

    e2e_s, result = timed(segment)
    rows.append(('end to end', e2e_s, f'+ {config.refinement} and counting '
                 f'({result.count.count} flowers)'))
    print(f'{"":<11} {"median s":>9} {"min s":>8} {"frames/s":>9}  note')
    for label, seconds, note in rows:
        median = statistics.median(seconds)
        print(f'{label:<11} {median:9.4f} {min(seconds):8.4f} {1.0 / median:9.2f}  {note}')
    timed_stages = stages[args.warm_up:]
    print('end-to-end stages (median s): ' + ', '.join(
        f'{stage} {statistics.median(t[stage] for t in timed_stages):.4f}'
        for stage in timed_stages[0]))
    if device.type == 'cuda':
        peak = torch.cuda.max_memory_allocated(device) / 2 ** 20
        print(f'peak CUDA memory allocated: {peak:.0f} MiB')
    return 0
