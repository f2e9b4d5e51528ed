"""``flower-seg bench-bags``: frames/s of a bag run in one process and on Ray, and a season.

A bag of ``--frames`` frames (the bundled sample photographs, ``--width`` pixels wide, cycled)
is recorded in a temporary folder with ``rosbags``; then the same chunks are segmented

1. in this process (:func:`.bag_chunks.process_chunk`, as ``flower-seg segment BAG``),
2. on a new local Ray with 1 worker and with ``--workers`` workers (as ``--ray``).

Ray rows give the wall time with the actors already started (and, apart, the time to start
them: Ray, torch and the network in each worker); ``overhead/frame`` is the 1-worker Ray time
minus the one-process time, per frame: what scheduling, pickling and the object store add.
The season line divides ``--season-frames`` by (frames/s per worker × workers).
"""

import argparse
import sys
import tempfile
import time

from flower_seg_ros.tools.options import (
    add_model_option, add_refinement_options, add_scale_option)

HELP = 'Time a bag run in one process vs on a local Ray (1 and N workers); season on paper.'


def add_arguments(parser):
    parser.add_argument('--frames', type=int, default=8, help='frames in the bag (default 8)')
    parser.add_argument('--width', type=int, default=2704,
                        help='frame width in pixels; the samples are 2704x1520 (default)')
    parser.add_argument('--workers', type=int, default=2, help='Ray workers (default 2)')
    parser.add_argument('--chunk-frames', type=int, default=2,
                        help='frames per chunk (default 2)')
    parser.add_argument('--compressed', action='store_true',
                        help='record JPEG CompressedImage frames (default raw rgb8)')
    parser.add_argument('--season-frames', type=int, default=144_000,
                        help='frames of a season: 10 vehicles x 2 h x 2 Hz (default 144000)')
    # As segment's, which this run is made of.
    add_model_option(parser)
    add_scale_option(parser)
    add_refinement_options(parser, rgr_work_scale=False, crf_weights=False,
                           crf_work_scale=False)


def _segment_args(args):
    """Return the ``flower-seg segment`` arguments of the same run (config, Ray options)."""
    from flower_seg_ros.tools import segment
    parser = argparse.ArgumentParser()
    segment.add_arguments(parser)
    argv = ['bag', '-o', 'unused', '--topic', '/cam/image_raw', '--refinement',
            args.refinement, '--chunk-frames', str(args.chunk_frames), '--retries', '0']
    if args.scale is not None:
        argv += ['--scale', str(args.scale)]
    if args.model:
        argv += ['--model', args.model]
    return parser.parse_args(argv)


def _record(folder, args):
    import cv2
    from rosbags.rosbag2 import StoragePlugin, Writer

    from flower_seg_ros import image_codec
    from flower_seg_ros.tools.lib import bag_io
    from flower_seg_ros.core.network import default_model_path
    import numpy as np

    samples = sorted((default_model_path().parents[1] / 'data' / 'samples').glob(
        'appleb_sample_[0-9].jpg'))
    frames = []
    for path in samples:
        image = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        height = round(image.shape[0] * args.width / image.shape[1])
        frames.append(cv2.resize(image, (args.width, height), interpolation=cv2.INTER_AREA))
    store = bag_io.typestore()
    types = store.types
    msgtype = bag_io.COMPRESSED_TYPE if args.compressed else bag_io.IMAGE_TYPE
    path = folder / 'bench_bag'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/cam/image_raw', msgtype, typestore=store)
        for k in range(args.frames):
            image = frames[k % len(frames)]
            sec = 1_700_000_000 + k
            header = types['std_msgs/msg/Header'](
                stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=0),
                frame_id='camera')
            if args.compressed:
                fmt, data = image_codec.encode_compressed(image, 'jpeg')
                msg = types[msgtype](header=header, format=fmt,
                                     data=np.frombuffer(data, np.uint8))
            else:
                fields = image_codec.encode_rgb8(image)
                msg = types[msgtype](header=header, height=fields['height'],
                                     width=fields['width'], encoding='rgb8', is_bigendian=0,
                                     step=fields['step'],
                                     data=np.frombuffer(fields['data'], np.uint8))
            writer.write(connection, sec * 10**9, store.serialize_cdr(msg, msgtype))
    return path, frames[0].shape


def run(args):
    import ray

    from flower_seg_ros.core.network import default_model_path
    from flower_seg_ros.core.pipeline import FlowerSegmenter
    from flower_seg_ros.tools import segment
    from flower_seg_ros.tools.lib import bag_io, ray_pool
    from flower_seg_ros.tools.lib.bag_chunks import ChunkResult, plan_chunks, process_chunk

    seg_args = _segment_args(args)
    config = segment.build_config(seg_args)
    with tempfile.TemporaryDirectory() as folder:
        import pathlib
        bag, shape = _record(pathlib.Path(folder), args)
        chunks = plan_chunks([bag_io.open_image_topic(bag, '/cam/image_raw')],
                             args.chunk_frames)
        print(f'bag: {args.frames} frames {shape[1]}x{shape[0]} '
              f'{"JPEG" if args.compressed else "rgb8"}, {len(chunks)} chunks of '
              f'{args.chunk_frames}; refinement {args.refinement}, scale {config.scale}')
        segmenter = FlowerSegmenter.from_model_file(args.model, config=config)
        process_chunk(segmenter, chunks[0])       # warm-up (numba, torch)
        tic = time.perf_counter()
        frames = sum(len(process_chunk(segmenter, c).rows) for c in chunks)
        local = time.perf_counter() - tic
        rows = [('one process', 1, local, frames, '')]
        print(f'one process: {frames} frames in {local:.1f} s', flush=True)
        with open(args.model or default_model_path(), 'rb') as stream:
            model_bytes = stream.read()
        for workers in sorted({1, args.workers}):
            ray.init(address='local', num_cpus=workers, include_dashboard=False,
                     log_to_driver=False)
            try:
                tic = time.perf_counter()
                actors, _ = ray_pool.start_workers(ray, seg_args, config, model_bytes,
                                                   workers)
                ray.get([actor.where.remote() for actor in actors])
                ray.get([actor.process.remote(process_chunk, chunks[0], (), False)
                         for actor in actors])
                startup = time.perf_counter() - tic
                results = []
                tic = time.perf_counter()
                failed = ray_pool.dispatch(
                    ray, actors, chunks, process_chunk, results.append,
                    failed_result=lambda chunk, reason: ChunkResult(chunk, error=reason),
                    task_args=lambda chunk: ((), False, True), retries=seg_args.retries,
                    log=lambda _: None)
                wall = time.perf_counter() - tic
                done = sum(len(r.rows) for r in results)
                rows.append((f'Ray, {workers} worker(s)', workers, wall, done,
                             f'actors started + warmed in {startup:.1f} s'
                             + (f'; {len(failed)} chunk(s) failed' if failed else '')))
                print(f'Ray, {workers} worker(s): {done} frames in {wall:.1f} s', flush=True)
            finally:
                ray.shutdown()
    print(f'{"run":<20} {"workers":>7} {"frames":>6} {"wall s":>8} {"frames/s":>9} '
          f'{"per worker":>10}')
    for name, workers, wall, done, note in rows:
        print(f'{name:<20} {workers:>7} {done:>6} {wall:>8.2f} {done / wall:>9.3f} '
              f'{done / wall / workers:>10.3f}  {note}')
    one_ray = next(r for r in rows if r[0] == 'Ray, 1 worker(s)')
    print(f'Ray overhead/frame (1 worker vs one process): '
          f'{(one_ray[2] - local) / frames * 1000:+.0f} ms '
          f'({(one_ray[2] / local - 1) * 100:+.1f} %)')
    best = rows[-1]
    per_worker = best[3] / best[2] / best[1]
    print(f'season on paper: {args.season_frames} frames / ({per_worker:.3f} frames/s per '
          f'worker x N workers), measured here with {best[1]} worker(s) on '
          f'{shape[1]}x{shape[0]}:')
    for workers in (1, 2, 16, 64, 256):
        hours = args.season_frames / (per_worker * workers) / 3600
        print(f'  {workers:>4} workers: {hours:8.1f} h')
    sys.stdout.flush()
    return 0
