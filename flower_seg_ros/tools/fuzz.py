"""``flower-seg fuzz``: bad input into the running nodes and the bag tools, every bit counted.

Three targets, bounded by ``--count`` (messages into the nodes, all kinds together, half to
each node) and ``--minutes`` (the whole run, each target stopping at its share), drawn from
``--seed``:

1. **segmenter** (:mod:`~flower_seg_ros.tools.lib.fuzz_segmenter`): the segmenter node, run as
   a subprocess on its own ROS domain (``--domain-id``), gets random, truncated, bit-flipped,
   mislabelled and oddly sized ``image/compressed`` payloads with good frames in between; each
   is classified here with the node's own code, and its ``/diagnostics`` counters must
   reconcile with what was sent. A good frame sent last must come back as the ``mask`` and
   ``detections`` it gave before the fuzz.
2. **mapper** (:mod:`~flower_seg_ros.tools.lib.fuzz_mapper`; its messages
   :mod:`~flower_seg_ros.tools.lib.fuzz_mapper_messages`): the bloom mapper node gets
   ``Detection2DArray`` frames with bad boxes, frame ids and stamps, each with a good or bad
   ``CameraInfo``, and is started on a trees file and a state file that do not parse; a
   replica here predicts each frame's fate, and the node's counters must equal the prediction
   reason by reason. The last good frame must be mapped.
3. **bags** (:mod:`~flower_seg_ros.tools.lib.fuzz_bags`): damaged copies of a small simulated
   row drive, and a trees file that does not parse, through ``flower-seg segment`` and
   ``flower-seg map`` (``--bag-tools``) as subprocesses: each must end with exit status 0, 1 or
   2, never print a traceback, say why when it is not 0, and leave nothing half-written.

The checks, the node processes and this process's ROS node are
:mod:`~flower_seg_ros.tools.lib.fuzz_harness`'s.

Prints, per target, the messages sent by kind, what the node counted by reason, the
unaccounted (must be 0), whether the node is alive and the next good frame was processed, the
bag runs by exit status and the tracebacks seen (must be 0). Exit status 0 when every check
passes, 1 otherwise, 2 for bad options.
"""

import argparse
import pathlib
import shutil
import sys
import tempfile
import time

from flower_seg_ros.tools.lib.fuzz_bags import BagFuzz
from flower_seg_ros.tools.lib.fuzz_harness import Client, Report
from flower_seg_ros.tools.lib.fuzz_mapper import MapperFuzz
from flower_seg_ros.tools.lib.fuzz_segmenter import SegmenterFuzz

HELP = ('Fuzz the segmenter and bloom mapper nodes and the segment/map bag tools with bad '
        'input: every bad input counted, nodes alive, the next good frame processed.')


def add_arguments(parser):
    """Add the fuzz options to ``parser``."""
    parser.add_argument('--count', type=int, default=10_000,
                        help='messages into the two nodes, all kinds (default 10000; half to '
                             'each node)')
    parser.add_argument('--minutes', type=float, default=15.0,
                        help='time bound of the whole run; each target stops sending at its '
                             'share (default 15)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    parser.add_argument('--bag-runs', type=int, default=12,
                        help='corrupted bags, each through segment and map, besides the bag '
                             'without /tf and the bad trees file (default 12)')
    parser.add_argument('--bag-tools', default='segment,map',
                        help='the tools the bags go through (default segment,map)')
    parser.add_argument('--targets', default='segmenter,mapper,bags',
                        help='comma-separated: segmenter, mapper, bags (default all three)')
    parser.add_argument('--domain-id', type=int, default=89,
                        help='ROS_DOMAIN_ID of the nodes and this process (default 89)')
    parser.add_argument('--work', default=None, metavar='DIR',
                        help='keep the simulated bag, its corrupted copies and the outputs '
                             'here (default: a temporary folder, removed)')
    parser.add_argument('--startup-timeout', type=float, default=120.0,
                        help='seconds to wait for a node to come up (default 120)')


# ---------------------------------------------------------------------- main

def run(args):
    """Run the fuzz over ``--targets``; print the figures; return 0 when every check passed."""
    targets = [t.strip() for t in args.targets.split(',') if t.strip()]
    unknown = sorted(set(targets) - {'segmenter', 'mapper', 'bags'})
    if unknown or not targets:
        print(f'flower-seg fuzz: --targets: unknown {", ".join(unknown) or "(none)"} (choose '
              'from segmenter, mapper, bags)', file=sys.stderr)
        return 2
    if args.count < 20 or args.minutes <= 0 or args.bag_runs < 0:
        print('flower-seg fuzz: --count must be >= 20, --minutes > 0, --bag-runs >= 0',
              file=sys.stderr)
        return 2
    tools = {t.strip() for t in args.bag_tools.split(',') if t.strip()}
    if not tools or tools - {'segment', 'map'}:
        print(f'flower-seg fuzz: --bag-tools: {args.bag_tools!r} (choose from segment, map)',
              file=sys.stderr)
        return 2
    report = Report()
    started = time.monotonic()
    end = started + 60.0 * args.minutes
    nodes = [t for t in targets if t in ('segmenter', 'mapper')]
    # Time shares: the segmenter is slowest per message (good frames run the network).
    shares = {'segmenter': 0.45, 'mapper': 0.3, 'bags': 0.25}
    work = pathlib.Path(args.work or tempfile.mkdtemp(prefix='flower-seg-fuzz-'))
    work.mkdir(parents=True, exist_ok=True)
    print(f'flower-seg fuzz: seed {args.seed}, {args.count} messages into '
          f'{" and ".join(nodes) or "no node"}, {args.bag_runs} corrupted bags, at most '
          f'{args.minutes:g} min, ROS domain {args.domain_id}; work in {work}', flush=True)
    client = None
    try:
        if nodes:
            client = Client(args.domain_id)
        budget = {name: args.count // len(nodes) for name in nodes}
        if nodes:
            budget[nodes[-1]] += args.count - sum(budget.values())
        share_left = sum(shares[t] for t in targets)
        for target in targets:
            now = time.monotonic()
            deadline = now + (end - now) * shares[target] / share_left
            share_left -= shares[target]
            if target == 'segmenter':
                SegmenterFuzz(args, client, report, work, budget[target], deadline).run()
            elif target == 'mapper':
                MapperFuzz(args, client, report, work, budget[target], deadline).run()
            else:
                BagFuzz(args, report, work, end).run()
    finally:
        if client is not None:
            client.close()
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    elapsed = time.monotonic() - started
    if report.failed:
        print(f'\nfuzz: {len(report.failed)} check(s) FAILED in {elapsed:.0f} s: '
              + '; '.join(report.failed))
        return 1
    print(f'\nfuzz: all checks passed in {elapsed:.0f} s')
    return 0


def main(argv=None):
    """Run ``fuzz`` standalone (``python -m flower_seg_ros.tools.fuzz``)."""
    parser = argparse.ArgumentParser(description=HELP)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
