"""``flower-seg segment IMAGE... -o OUT``: segment and count the flowers of image files.

Every image is one unit of work (:class:`ImageJob`), segmented by :func:`segment_file` here in
this process (the next image is decoded on a thread meanwhile) or, with ``--ray``, on the
actors of a Ray cluster (:mod:`.ray_pool`). Either way the driver writes
``OUT/<stem>_mask.png`` (0/255, the input's size), with ``--overlay`` ``OUT/<stem>_overlay.jpg``,
and ``OUT/counts.csv`` with one row per input in input order (:data:`CSV_FIELDS`), so both give
the same CSV. An unreadable or otherwise failing file gets an ``error`` row and is reported;
the others still run and the exit code is 1.
"""

from concurrent.futures import ThreadPoolExecutor
import csv
from dataclasses import dataclass
from pathlib import Path
import statistics
import sys
import time

from flower_seg_ros.tools.lib import ray_pool

CSV_FIELDS = ('file', 'flower_count', 'flower_pixel_fraction', 'seconds', 'status', 'error',
              'mask')

#: ``--timings`` groups: printed name -> the pipeline stages (``SegmentationResult.timings``)
#: it adds up.
TIMING_GROUPS = (
    ('network', ('resize', 'split', 'network')),
    ('fusion+softmax', ('fuse', 'resize_back', 'softmax')),
    ('refinement', ('refine',)),
    ('counting', ('count',)),
)


@dataclass(frozen=True)
class ImageJob:
    """Input ``index``: ``file`` as given, read from ``path``; outputs named after ``stem``."""

    index: int
    file: str
    path: str
    stem: str

    def describe(self):
        return self.file


@dataclass
class ImageResult:
    """The CSV row of one image and its encoded outputs (None where it failed)."""

    job: ImageJob
    row: dict
    mask_png: bytes = None
    overlay_jpg: bytes = None
    segmentation: object = None   # the SegmentationResult, kept in this process only
    read_s: float = 0.0
    encode_s: float = 0.0
    worker: str = ''


def collect_inputs(inputs, recursive=False):
    """Expand files and folders into a list of paths (folders: image files by extension).

    Explicit files are kept whatever their extension (a bad one is reported later); a missing
    path or a folder without images is returned as ``(path, reason)`` in the second list.
    """
    from flower_seg_ros.core.label_files import is_image_file

    files, problems = [], []
    for item in inputs:
        path = Path(item)
        if path.is_dir():
            pattern = '**/*' if recursive else '*'
            found = sorted(p for p in path.glob(pattern) if is_image_file(p))
            if not found:
                problems.append((path, 'folder holds no image files'))
            files.extend(found)
        elif path.is_file():
            files.append(path)
        else:
            problems.append((path, 'no such file or folder'))
    return files, problems


def output_stems(files):
    """Return a unique output stem per input file (``x``, ``x_2``, ... for repeated stems)."""
    used, stems = set(), []
    for path in files:
        stem, n = path.stem, 1
        while stem in used:
            n += 1
            stem = f'{path.stem}_{n}'
        used.add(stem)
        stems.append(stem)
    return stems


def plan_jobs(files):
    """Return the :class:`ImageJob` of each input file, in order."""
    return [ImageJob(index, str(path), str(Path(path).resolve()), stem)
            for index, (path, stem) in enumerate(zip(files, output_stems(files)))]


def read_image(path):
    """Return ``(RGB image, seconds)`` of an image file."""
    from flower_seg_ros.core.label_files import load_image

    start = time.perf_counter()
    return load_image(path), time.perf_counter() - start


def segment_file(segmenter, job, overlay=False, image=None, read_s=0.0):
    """Segment the image of ``job`` (``image``: already read); return its :class:`ImageResult`.

    The mask comes back as PNG bytes and, with ``overlay``, the overlay as JPEG bytes, for
    :func:`save` to write; any failure becomes an ``error`` row naming the reason.
    """
    import cv2
    import numpy as np

    from flower_seg_ros.tools.lib.overlays import detection_overlay

    result = ImageResult(job, {'file': job.file}, read_s=read_s)
    try:
        if image is None:
            image, result.read_s = read_image(job.path)
        start = time.perf_counter()
        segmented = segmenter.segment(image)
        seconds = time.perf_counter() - start
        start = time.perf_counter()
        mask = np.asarray(segmented.mask, dtype=bool)
        if mask.shape != image.shape[:2]:
            raise RuntimeError(f'pipeline returned a {mask.shape} mask for a '
                               f'{image.shape[:2]} image')
        result.mask_png = _encode('.png', mask.astype(np.uint8) * 255)
        if overlay:
            centroids = [inst.centroid for inst in segmented.count.instances]
            tinted = detection_overlay(image, mask, centroids, count=segmented.count.count)
            result.overlay_jpg = _encode('.jpg', cv2.cvtColor(tinted, cv2.COLOR_RGB2BGR))
        result.encode_s = time.perf_counter() - start
        result.segmentation = segmented
        result.row.update(flower_count=segmented.count.count,
                          flower_pixel_fraction=f'{mask.mean():.6f}', seconds=f'{seconds:.3f}',
                          status='ok', error='')
    except Exception as error:  # noqa: B902 - report the file, finish the others
        result.row.update(status='error', error=str(error) or type(error).__name__)
    return result


def _encode(extension, pixels):
    import cv2

    ok, data = cv2.imencode(extension, pixels)
    if not ok:
        raise ValueError(f'could not encode the {extension[1:].upper()} output')
    return data.tobytes()


def _segment_remotely(segmenter, job, overlay):
    """Run :func:`segment_file` on a Ray actor: the segmentation stays there."""
    result = segment_file(segmenter, job, overlay)
    result.segmentation = None
    return result


def save(out_dir, result):
    """Write the mask (and overlay) of an ``ok`` result to ``out_dir``; complete its row."""
    if result.row['status'] != 'ok':
        return result.row
    mask_path = Path(out_dir) / f'{result.job.stem}_mask.png'
    try:
        _write(mask_path, result.mask_png)
        if result.overlay_jpg is not None:
            _write(Path(out_dir) / f'{result.job.stem}_overlay.jpg', result.overlay_jpg)
    except ValueError as error:
        result.row = {'file': result.job.file, 'status': 'error', 'error': str(error)}
        return result.row
    result.row['mask'] = str(mask_path)
    return result.row


def _write(path, data):
    try:
        path.write_bytes(data)
    except OSError:
        raise ValueError(f'path: could not write {path}') from None


def timing_line(name, result, read_s, write_s):
    """Return the ``--timings`` line of one image: seconds per stage group and sub-stage."""
    parts = []
    for group, stages in TIMING_GROUPS:
        seconds = sum(result.timings.get(stage, 0.0) for stage in stages)
        if group == 'network':
            detail = ', '.join(f'{stage} {result.timings.get(stage, 0.0):.2f}'
                               for stage in stages)
        elif group == 'refinement':
            detail = ', '.join(f'{stage} {value:.2f}'
                               for stage, value in result.refine_timings.items()
                               if stage != 'total')
        else:
            detail = ''
        parts.append(f'{group} {seconds:.2f} s' + (f' ({detail})' if detail else ''))
    return (f'timings {name}: ' + ' | '.join(parts)
            + f' | pipeline {result.total_time:.2f} s; read {read_s:.2f} s, '
            f'write {write_s:.2f} s')


def timing_groups(result, read_s, write_s):
    """Return ``{group: seconds}`` of one image for the ``--timings`` medians."""
    groups = {group: sum(result.timings.get(stage, 0.0) for stage in stages)
              for group, stages in TIMING_GROUPS}
    groups.update({'pipeline': result.total_time, 'read': read_s, 'write': write_s})
    return groups


def run(args, config):
    """Run ``flower-seg segment IMAGE...`` (``--ray``: on Ray); return the exit code."""
    files, problems = collect_inputs(args.inputs, args.recursive)
    out_dir = Path(args.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = [{'file': str(path), 'status': 'error', 'error': reason} for path, reason in problems]
    for path, reason in problems:
        print(f'flower-seg segment: skipping {path}: {reason}', file=sys.stderr)
    jobs = plan_jobs(files)
    try:
        if not jobs:
            results = []
        elif args.ray is not None:
            results = _run_on_ray(jobs, args, config, out_dir)
        else:
            results = _run_here(jobs, args, config, out_dir)
    except ValueError as error:       # the model file (ModelFileError), the Ray address
        print(f'flower-seg segment: {error}', file=sys.stderr)
        return 2
    rows += [result.row for result in sorted(results, key=lambda r: r.job.index)]
    return _write_csv(out_dir / 'counts.csv', rows)


def _progress(args, total):
    from tqdm import tqdm

    return tqdm(total=total, desc='segment', unit='image', file=sys.stderr,
                disable=args.no_progress)


def _report_failure(result):
    from tqdm import tqdm

    if result.row['status'] != 'ok':
        tqdm.write(f'flower-seg segment: skipping {result.job.file}: {result.row["error"]}',
                   file=sys.stderr)


def _run_here(jobs, args, config, out_dir):
    """Segment ``jobs`` in this process, decoding the next image while this one runs."""
    from tqdm import tqdm

    from flower_seg_ros.core.pipeline import FlowerSegmenter

    segmenter = FlowerSegmenter.from_model_file(args.model, device=args.device, config=config)
    results, timed = [], []
    bar = _progress(args, len(jobs))
    # Decoding releases the GIL and fills the core the single-threaded stages (the CRF) leave
    # idle.
    reader = ThreadPoolExecutor(1)
    reads = [reader.submit(read_image, jobs[0].path)]
    loop_start = time.perf_counter()
    for job in jobs:
        if job.index + 1 < len(jobs):
            reads.append(reader.submit(read_image, jobs[job.index + 1].path))
        try:
            image, read_s = reads[job.index].result()
        except Exception as error:  # noqa: B902 - report the file, finish the others
            result = ImageResult(job, {'file': job.file, 'status': 'error',
                                       'error': str(error) or type(error).__name__})
        else:
            result = segment_file(segmenter, job, args.overlay, image, read_s)
        reads[job.index] = None
        start = time.perf_counter()
        save(out_dir, result)
        if args.timings and result.row['status'] == 'ok':
            write_s = result.encode_s + time.perf_counter() - start
            tqdm.write(timing_line(Path(job.file).name, result.segmentation, result.read_s,
                                   write_s), file=sys.stderr)
            timed.append(timing_groups(result.segmentation, result.read_s, write_s))
        result.segmentation = None
        _report_failure(result)
        results.append(result)
        bar.update(1)
    bar.close()
    reader.shutdown()
    if timed:
        medians = ', '.join(f'{group} {statistics.median(t[group] for t in timed):.2f} s'
                            for group in timed[0])
        print(f'median seconds over {len(timed)} image(s): {medians}', file=sys.stderr)
        wall = (time.perf_counter() - loop_start) / len(jobs)
        print(f'wall time per image: {wall:.2f} s over {len(jobs)} image(s) (reading the next '
              'image overlaps segmenting this one)', file=sys.stderr)
    return results


def _run_on_ray(jobs, args, config, out_dir):
    """Segment ``jobs`` on Ray actors; the driver writes every output as it comes back."""
    from tqdm import tqdm

    results = []
    bar = _progress(args, len(jobs))

    def take(result):
        save(out_dir, result)
        _report_failure(result)
        results.append(result)
        bar.update(1)

    def failed(job, reason):
        return ImageResult(job, {'file': job.file, 'status': 'error', 'error': reason})

    try:
        ray_pool.run_units(jobs, _segment_remotely, args, config, on_result=take,
                           failed_result=failed, task_args=lambda job: (args.overlay,),
                           log=lambda text: tqdm.write(text, file=sys.stderr), noun='image')
    finally:
        bar.close()
    return results


def _write_csv(csv_path, rows):
    """Write ``counts.csv`` and the summary; return the exit code (1 if any file failed)."""
    with open(csv_path, 'w', newline='') as stream:
        writer = csv.DictWriter(stream, fieldnames=CSV_FIELDS, restval='')
        writer.writeheader()
        writer.writerows(rows)
    failed = [row for row in rows if row['status'] != 'ok']
    done = len(rows) - len(failed)
    print(f'{done} image(s) segmented, {len(failed)} failed; wrote {csv_path}', file=sys.stderr)
    for row in failed:
        print(f'  failed: {row["file"]}: {row["error"]}', file=sys.stderr)
    return 1 if failed else 0
