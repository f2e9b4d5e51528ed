"""``flower-seg segment BAG... --topic TOPIC``: count flowers in recorded rosbag2 camera topics.

The frames of ``TOPIC`` (sensor_msgs/Image in any encoding the node accepts, or
sensor_msgs/CompressedImage with JPEG/PNG data) are cut into chunks of about
``--chunk-frames`` frames by recording time; each chunk is one unit of work, run here in this
process or, with ``--ray``, on the actors of a Ray cluster (:mod:`.ray_pool`): both run
:func:`.bag_chunks.process_chunk`. ``OUT/counts.csv`` gets one row per frame
(:data:`CSV_FIELDS`), appended and flushed as the chunks finish and sorted by bag and recording
time at the end; a rerun skips the frames it already holds (``ok`` and ``skipped`` rows;
``error`` rows are done again). ``--write-bag DIR`` writes a result bag per input bag
(:class:`.bag_io.ResultBagWriter`).

A bag that cannot be opened or lacks the topic is reported (naming bag and topic) and the
others still run; an undecodable frame becomes a ``skipped`` row with its reason; a bag that
stops reading part-way keeps the frames read before; a chunk that fails is retried
``--retries`` times and then reported. The exit code is 1 whenever anything was not segmented.
"""

import collections
import csv
import os
from pathlib import Path
import sys
import time

from flower_seg_ros.tools.lib import bag_io, ray_pool
from flower_seg_ros.tools.lib.bag_chunks import (
    ChunkResult, plan_chunks, process_chunk, split_done, unpack_mask)

CSV_FIELDS = ('bag', 'topic', 'log_time_ns', 'stamp', 'frame_id', 'flower_count',
              'flower_pixel_fraction', 'seconds', 'status', 'error')
#: Rows with these statuses count as done on a rerun.
DONE_STATUSES = ('ok', 'skipped')


class CountsCsv:
    """``counts.csv`` of a bag run: resumable, appended and flushed row by row.

    An existing file with these columns is read and kept: its ``ok`` and ``skipped`` frames are
    :meth:`done`. A file with other columns (e.g. from an image run) is refused rather than
    overwritten.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.rows = []
        self.appended = 0             # rows added by this run
        if self.path.is_file() and self.path.stat().st_size > 0:
            with open(self.path, newline='') as stream:
                reader = csv.DictReader(stream)
                if tuple(reader.fieldnames or ()) != CSV_FIELDS:
                    raise ValueError(
                        f'{self.path}: exists with other columns ({reader.fieldnames}); not a '
                        'counts.csv of a bag run, so it is not overwritten; choose another -o')
                # A row cut short by a crash has missing fields (None): done again.
                self.rows = [row for row in reader if None not in row.values()]
            # Rewritten without such a row before anything is appended after it.
            self._rewrite(self.rows)
        else:
            self._rewrite([])
        self._stream = open(self.path, 'a', newline='')
        self._writer = csv.DictWriter(self._stream, fieldnames=CSV_FIELDS, restval='')

    def _rewrite(self, rows):
        """Replace the file by ``rows`` through a temporary file (an interruption keeps it)."""
        temporary = self.path.with_name(self.path.name + '.tmp')
        with open(temporary, 'w', newline='') as stream:
            writer = csv.DictWriter(stream, fieldnames=CSV_FIELDS, restval='')
            writer.writeheader()
            writer.writerows(rows)
        os.replace(temporary, self.path)

    def done(self):
        """Return the set of :func:`.bag_chunks.frame_key` keys of the frames already done."""
        return {(r['bag'], r['topic'], r['log_time_ns'], r['stamp']) for r in self.rows
                if r['status'] in DONE_STATUSES}

    def append(self, rows):
        for row in rows:
            self._writer.writerow(row)
            self.rows.append(row)
            self.appended += 1
        self._stream.flush()

    def finish(self, bag_order):
        """Close the file and rewrite it sorted by bag (``bag_order``), topic and log time.

        An ``error`` row of a frame that has a done row as well (a rerun got it) is dropped.
        The rewrite goes through a temporary file, so an interruption keeps the old file.
        """
        self._stream.close()
        done = {(r['bag'], r['topic'], r['log_time_ns'], r['stamp']) for r in self.rows
                if r['status'] in DONE_STATUSES}
        seen, rows = set(), []
        for row in self.rows:
            key = (row['bag'], row['topic'], row['log_time_ns'], row['stamp'])
            if row['status'] not in DONE_STATUSES and key in done:
                continue
            if (key, row['status']) in seen:
                continue
            seen.add((key, row['status']))
            rows.append(row)
        rank = {bag: i for i, bag in enumerate(bag_order)}
        rows.sort(key=lambda r: (rank.get(r['bag'], len(rank)), r['bag'], r['topic'],
                                 int(r['log_time_ns'])))
        self._rewrite(rows)
        self.rows = rows
        return rows


class ResultBags:
    """The ``--write-bag`` outputs: one result bag per input bag, written in chunk order.

    Chunk results can finish out of order (Ray); they are held until every earlier chunk of
    the run is in, so each bag is written in recording order. A rerun adds a new bag
    (``NAME-2``, ...) beside the earlier ones rather than touching them.
    """

    def __init__(self, folder, storage, chunks):
        self.folder = Path(folder)
        self.storage = storage
        self._chunks = list(chunks)
        self._waiting = {}
        self._next = 0
        self._writers = {}
        self.paths = {}

    def add(self, result):
        self._waiting[result.chunk.index] = result
        while self._next < len(self._chunks) and self._next in self._waiting:
            self._write(self._waiting.pop(self._next))
            self._next += 1

    def skip(self, chunk):
        """Mark a chunk that failed as done, so the later ones are written."""
        self.add(ChunkResult(chunk))

    def _write(self, result):
        if not result.outputs:
            return
        chunk = result.chunk
        writer = self._writers.get(chunk.bag)
        if writer is None:
            writer = bag_io.ResultBagWriter(self._new_path(chunk.bag), chunk.topic,
                                            self.storage)
            self._writers[chunk.bag] = writer
            self.paths[chunk.bag] = writer.path
        for output in result.outputs:
            writer.write(output.log_time, output.stamp, output.frame_id,
                         unpack_mask(output.mask), output.instances, output.scores)

    def _new_path(self, bag):
        self.folder.mkdir(parents=True, exist_ok=True)
        name = bag_io.bag_name(bag)
        taken = {Path(p).name for p in self.paths.values()}
        path, n = self.folder / name, 1
        while path.exists() or path.name in taken:
            n += 1
            path = self.folder / f'{name}-{n}'
        return path

    @property
    def without_detections(self):
        """Return whether a result bag was written without ``detections`` (no vision_msgs)."""
        return any(w.detections_topic is None for w in self._writers.values())

    def close(self):
        for writer in self._writers.values():
            writer.close()


def collect_bags(inputs):
    """Return (bags, problems): inputs that are bags, and (input, reason) for the others."""
    bags, problems = [], []
    for item in inputs:
        path = Path(item)
        if bag_io.is_bag(path):
            bags.append(str(path.resolve()))
        elif not path.exists():
            problems.append((item, 'no such file or folder'))
        else:
            problems.append((item, 'not a rosbag2 bag (a folder with metadata.yaml, or a .db3 '
                                   'or .mcap file)'))
    return bags, problems


def run(args, config):
    """Run ``flower-seg segment BAG... --topic T``; return the exit code."""
    from tqdm import tqdm

    bags, problems = collect_bags(args.inputs)
    for item, reason in problems:
        print(f'flower-seg segment: skipping {item}: {reason}', file=sys.stderr)
    infos = []
    for bag in bags:
        try:
            info = bag_io.open_image_topic(bag, args.topic)
        except bag_io.BagInputError as error:
            problems.append((bag, str(error)))
            print(f'flower-seg segment: {error}', file=sys.stderr)
            continue
        if info.count == 0:
            reason = f'bag {bag}: topic {args.topic} holds no frames'
            problems.append((bag, reason))
            print(f'flower-seg segment: {reason}', file=sys.stderr)
            continue
        infos.append(info)
    out_dir = Path(args.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        chunks = plan_chunks(infos, args.chunk_frames)
        counts = CountsCsv(out_dir / 'counts.csv')
    except ValueError as error:
        print(f'flower-seg segment: {error}', file=sys.stderr)
        return 2
    done = counts.done()
    previously = sum(1 for key in done if key[0] in bags and key[1] == args.topic)
    remaining = max(0, sum(info.count for info in infos) - previously)
    if previously:
        print(f'flower-seg segment: resuming: {previously} frame(s) already in '
              f'{counts.path}', file=sys.stderr)
    results = ResultBags(args.write_bag, args.write_bag_storage, chunks) if (
        args.write_bag) else None
    bar = tqdm(total=remaining, desc='segment', unit='frame', file=sys.stderr,
               disable=args.no_progress, dynamic_ncols=True)
    failed_chunks = []
    started = time.perf_counter()
    try:
        if args.ray is not None:
            done_of = split_done(chunks, done)
            write_masks = results is not None
            failed_chunks = ray_pool.run_units(
                chunks, process_chunk, args, config,
                on_result=lambda result: _take(result, counts, results, bar),
                failed_result=lambda chunk, reason: ChunkResult(chunk, error=reason),
                task_args=lambda chunk: (done_of[chunk.index], write_masks, True),
                log=lambda text: tqdm.write(text, file=sys.stderr))
        else:
            failed_chunks = _run_here(chunks, done, args, config, counts, results, bar)
    except ValueError as error:          # model file, Ray address
        print(f'flower-seg segment: {error}', file=sys.stderr)
        return 2
    finally:
        bar.close()
        if results is not None:
            results.close()
        rows = counts.finish(bags)
    elapsed = time.perf_counter() - started
    return _summary(rows, bags, args.topic, problems, failed_chunks, results, counts.path,
                    counts.appended, elapsed)


def _run_here(chunks, done, args, config, counts, results, bar):
    """Run every chunk in this process, writing each frame's row as it is done."""
    from tqdm import tqdm

    from flower_seg_ros.core.pipeline import FlowerSegmenter

    segmenter = FlowerSegmenter.from_model_file(args.model, device=args.device, config=config)
    failed = []

    def on_frame(row, output):
        counts.append([row])
        bar.update(1)

    for chunk in chunks:
        # Masks packed as PNG (a few kB each) until the chunk is written to the result bag.
        result = process_chunk(segmenter, chunk, done, write_masks=results is not None,
                               pack_masks=True, on_frame=on_frame)
        if results is not None:
            results.add(result)
        if result.error:
            tqdm.write(f'flower-seg segment: {result.error}', file=sys.stderr)
            failed.append((chunk, result.error))
    return failed


def _take(result, counts, results, bar):
    """Record a chunk result that came back from a worker."""
    counts.append(result.rows)
    bar.update(len(result.rows))
    if results is not None:
        results.add(result)


def _summary(rows, bags, topic, problems, failed_chunks, results, csv_path, new_frames,
             elapsed):
    status = collections.Counter(row['status'] for row in rows
                                 if row['bag'] in bags and row['topic'] == topic)
    rate = f', {new_frames / elapsed:.3g} frames/s' if new_frames and elapsed > 0 else ''
    print(f'{status["ok"]} frame(s) segmented, {status["skipped"]} skipped, '
          f'{status["error"]} failed in {len(bags) - len(problems)} bag(s) ({new_frames} new '
          f'this run in {elapsed:.1f} s{rate}); wrote {csv_path}', file=sys.stderr)
    if results is not None:
        for bag, path in results.paths.items():
            print(f'  result bag for {bag}: {path}', file=sys.stderr)
        if results.without_detections:
            print('  the result bags have mask and flowers but no detections: vision_msgs '
                  '(its message definitions) is not installed', file=sys.stderr)
    for item, reason in problems:
        print(f'  failed: {item}: {reason}', file=sys.stderr)
    for chunk, reason in failed_chunks:
        print(f'  failed: {chunk.describe()}: {reason}', file=sys.stderr)
    bad = problems or failed_chunks or status['skipped'] or status['error']
    return 1 if bad else 0
