"""Time an older RGR module against the current one in one process, and check the votes match.

Usage (from the repository root, in the venv)::

    git show 451081c:flower_seg_ros/core/refinement/rgr.py > /tmp/rgr_old.py
    python scripts/compare_rgr.py /tmp/rgr_old.py [--work-scale 1.0] [--repeat 3]
    git show 451081c:flower_seg_ros/core/counting.py > /tmp/counting_old.py
    python scripts/compare_rgr.py /tmp/rgr_old.py --counting /tmp/counting_old.py

The older module must be self-contained (one file, as ``rgr.py`` was before it was split).
Both run in turn on the ``flower-seg bench`` 2704x1520 frame (``make_bench_input``, seed 0,
softmax of its scores) with 10 Monte Carlo sets; the medians of wall and CPU seconds (all
threads) are printed, and the run stops with an error if the mean vote or the spread of
any run differ. Old and new alternate, so a busy machine slows both alike. With
``--counting`` an older ``counting.py`` is timed the same way against the current one on the
masks RGR made (with the CNN detections ``S > tau0`` as markers, as the pipeline counts, and
with ``split_touching``); counts, label images and instances must be identical.
"""

import argparse
import importlib
import pathlib
import statistics
import sys
import time


def load_module(path):
    """Import the file at ``path`` by its stem (numba's cache needs an importable name)."""
    path = pathlib.Path(path).resolve()
    sys.path.insert(0, str(path.parent))
    return importlib.import_module(path.stem)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('old', help='path of the older rgr.py')
    parser.add_argument('--work-scale', type=float, default=1.0)
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--sets', type=int, default=10)
    parser.add_argument('--counting', default=None, metavar='OLD_COUNTING_PY',
                        help='also compare an older counting.py')
    args = parser.parse_args(argv)

    import numpy as np

    from flower_seg_ros.core.normalization import softmax_scores
    from flower_seg_ros.core.refinement import rgr as new
    from flower_seg_ros.tools.bench import make_bench_input

    old = load_module(args.old)
    image, _, m_b, m_f = make_bench_input((1520, 2704), seed=0)
    fg = softmax_scores(m_b, m_f)[1]
    old.warm_up()
    new.warm_up()
    seconds = {'old': [], 'new': []}
    for _ in range(args.repeat):
        results = {}
        for name, module in (('old', old), ('new', new)):
            params = module.RGRParams(n_sets=args.sets, work_scale=args.work_scale)
            timings = {}
            wall, cpu = time.perf_counter(), time.process_time()
            results[name] = module.refine_rgr(image, fg, params, timings=timings)
            seconds[name].append((time.perf_counter() - wall, time.process_time() - cpu,
                                  timings))
        if not (np.array_equal(results['old'].mean_vote, results['new'].mean_vote)
                and np.array_equal(results['old'].spread, results['new'].spread)):
            print('compare_rgr: the votes differ', file=sys.stderr)
            return 1
    for name, rows in seconds.items():
        stages = ', '.join(f'{stage} {value:.3f}' for stage, value in rows[-1][2].items())
        print(f'{name}: wall median {statistics.median(r[0] for r in rows):.3f} s, CPU median '
              f'{statistics.median(r[1] for r in rows):.3f} s (last run: {stages})')
    print(f'votes and spread identical in all {args.repeat} runs '
          f'({args.sets} sets, work_scale {args.work_scale:g})')
    if args.counting:
        return compare_counting(load_module(args.counting),
                                results['new'].mask, fg > 0.3, args.repeat)
    return 0


def compare_counting(old, mask, markers, repeat):
    """Time old and new ``count_flowers`` on ``mask``; 1 if any output differs."""
    from flower_seg_ros.core import counting as new

    def summary(count):
        return (count.count, count.labels.tobytes(),
                [(i.area, i.centroid, i.bbox) for i in count.instances])

    for options in ({'markers': markers}, {'split_touching': True}, {}):
        cpu = {'old': [], 'new': []}
        for _ in range(repeat):
            outputs = {}
            for name, module in (('old', old), ('new', new)):
                start = time.process_time()
                outputs[name] = summary(module.count_flowers(mask, **options))
                cpu[name].append(time.process_time() - start)
            if outputs['old'] != outputs['new']:
                print(f'compare_rgr: counting differs with {sorted(options)}', file=sys.stderr)
                return 1
        print(f'count_flowers {sorted(options)}: {outputs["new"][0]} flowers, CPU median old '
              f'{statistics.median(cpu["old"]):.3f} s, new {statistics.median(cpu["new"]):.3f} '
              's, identical')
    return 0


if __name__ == '__main__':
    sys.exit(main())
