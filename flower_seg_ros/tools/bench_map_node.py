"""``flower-seg bench-map-node``: the bloom mapper's memory in a long replay, counts over SIGKILL.

Both nodes run as subprocesses (``python -m flower_seg_ros.segmenter_node``, ``python -m
flower_seg_ros.bloom_mapper_node``) on their own ROS domain with the loopback-only Fast DDS
profile, as ``flower-seg bench-node`` runs the segmenter; their logs go to files in the work
folder (``--workdir``, else a temporary one). The node processes and this process's ROS end
are :mod:`~flower_seg_ros.tools.lib.map_node_harness`'s.

1. ``replay`` (memory; :mod:`~flower_seg_ros.tools.lib.map_replay`): a simulated row
   (``--drive DIR`` from ``flower-seg simulate-row``, else one rendered here: ``--trees``
   trees, ``--width`` px JPEG frames at ``--rate`` Hz) is replayed in a loop for ``--minutes``
   into the segmenter and the mapper, re-stamped per pass; both processes' RSS is sampled
   every ``--sample-interval`` s, and after ``--warmup`` s its drift and the drift of its
   peaks are printed, target: the peaks grow by at most 5 %, with both nodes' frame counters
   from ``/diagnostics``. The samples go to ``replay_rss.csv`` in the work folder.
2. ``restart`` (SIGKILL; :mod:`~flower_seg_ros.tools.lib.map_restart`): a row of
   ``--restart-trees`` trees at ``--restart-width`` px, its ideal detections sent as the
   segmenter's at ``--restart-rate``, into one mapper over the whole row (*uninterrupted*),
   one killed with SIGKILL after the middle frame and restarted while the sender holds its
   frames and then resends the last ``--resend`` s (*hold*), and one killed while the sender
   goes on at the drive's rate (*drop*). Printed: the per-tree counts' largest difference to
   the uninterrupted run (target 1 %), the totals, the frames the restarted mapper reloaded
   (snapshot, journal) and got again; the mapper's CPU per frame of 200 detections with and
   without the journal.
3. ``mapper-soak`` (not part of ``both``; :mod:`~flower_seg_ros.tools.lib.map_restart`): the
   restart phase's row looped into one mapper at ``--soak-rate`` for ``--soak-minutes``,
   re-stamped per pass as the replay: the mapper's RSS, its frames (held and sealed) and
   flowers at the end of the warm-up and at the end.

Exit status 0 when the targets are met, 1 otherwise, 2 for bad options.
"""

import argparse
import contextlib
import pathlib
import sys
import tempfile

from flower_seg_ros.tools.lib.map_replay import replay_phase
from flower_seg_ros.tools.lib.map_restart import mapper_soak_phase, restart_phase

HELP = ('Benchmark the bloom_mapper node: RSS of segmenter + mapper over a looping replay, '
        'per-tree counts across a SIGKILL of the mapper.')


def add_arguments(parser):
    """Add the bench-map-node options to ``parser``."""
    parser.add_argument('--phase', choices=('replay', 'restart', 'both', 'mapper-soak'),
                        default='both',
                        help='what to run: both = replay then restart (default); '
                             'mapper-soak = the mapper alone fed the restart row in a loop')
    parser.add_argument('--minutes', type=float, default=10.0,
                        help='replay: minutes of looping replay, warm-up included (default 10)')
    parser.add_argument('--warmup', type=float, default=60.0,
                        help='replay: seconds before the RSS figures start (default 60)')
    parser.add_argument('--drive', default=None, metavar='DIR',
                        help='replay: a flower-seg simulate-row folder (DIR/bag, trees.csv); '
                             'default: render one')
    parser.add_argument('--trees', type=int, default=10,
                        help='replay: trees of the rendered row (default 10)')
    parser.add_argument('--width', type=int, default=1920,
                        help='replay: image width of the rendered row, px (default 1920, '
                             "height 3/4: simulate-row's default camera)")
    parser.add_argument('--rate', type=float, default=2.0,
                        help='replay: frames per second of the rendered row (default 2)')
    parser.add_argument('--seed', type=int, default=0, help="the rows' seed (default 0)")
    parser.add_argument('--sample-interval', type=float, default=1.0,
                        help='replay: seconds between RSS samples (default 1)')
    parser.add_argument('--segmenter-param', action='append', default=[],
                        metavar='NAME:=VALUE',
                        help='replay: extra segmenter parameter, e.g. scale:=0.5 (repeatable)')
    parser.add_argument('--mapper-param', action='append', default=[], metavar='NAME:=VALUE',
                        help='replay: extra bloom_mapper parameter, e.g. keep_frames:=20 '
                             '(repeatable)')
    parser.add_argument('--restart-trees', type=int, default=20,
                        help='restart: trees of the row (default 20)')
    parser.add_argument('--restart-width', type=int, default=1280,
                        help='restart: image width, px (default 1280, height 3/4)')
    parser.add_argument('--restart-rate', type=float, default=10.0,
                        help='restart: frames per second sent in the uninterrupted and hold '
                             "runs (default 10; the drop run sends at the drive's rate)")
    parser.add_argument('--resend', type=float, default=2.0,
                        help='restart, hold run: seconds of frames sent again after the '
                             'restart (default 2)')
    parser.add_argument('--soak-minutes', type=float, default=5.0,
                        help='mapper-soak: minutes (default 5)')
    parser.add_argument('--soak-rate', type=float, default=10.0,
                        help='mapper-soak: frames per second (default 10)')
    parser.add_argument('--domain-id', type=int, default=88,
                        help='ROS_DOMAIN_ID of the nodes and this process (default 88)')
    parser.add_argument('--workdir', default=None, metavar='DIR',
                        help='keep the rendered rows, state files and node logs here '
                             '(default: a temporary folder, removed)')
    parser.add_argument('--startup-timeout', type=float, default=120.0,
                        help='seconds to wait for a node to come up (default 120)')


def _render_row(out, trees, width, rate, seed):
    from flower_seg_ros.tools import simulate_row
    parser = argparse.ArgumentParser()
    simulate_row.add_arguments(parser)
    code = simulate_row.run(parser.parse_args(
        ['-o', str(out), '--trees', str(trees), '--width', str(width), '--rate', str(rate),
         '--seed', str(seed), '--no-progress']))
    if code != 0:
        raise RuntimeError(f'simulate-row failed (status {code})')


def _replay_drive(args, workdir):
    """Return the replay's drive folder: ``--drive``, else a row rendered into ``workdir``."""
    if args.drive:
        return pathlib.Path(args.drive)
    drive = workdir / 'replay_row'
    print(f'rendering a row of {args.trees} trees at {args.width} px, {args.rate:g} Hz '
          f'into {drive} ...')
    _render_row(drive, args.trees, args.width, args.rate, args.seed)
    return drive


# ----------------------------------------------------------------- main
def run(args):
    """Run the phases and print the figures; return 0 when the targets are met."""
    if args.minutes <= 0 or args.warmup < 0 or args.rate <= 0 or args.restart_rate <= 0:
        print('minutes, rate and restart-rate must be positive', file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        if args.workdir:
            workdir = pathlib.Path(args.workdir)
            workdir.mkdir(parents=True, exist_ok=True)
        else:
            workdir = pathlib.Path(stack.enter_context(
                tempfile.TemporaryDirectory(prefix='bench_map_node_')))
        ok = True
        if args.phase in ('replay', 'both'):
            ok = replay_phase(args, workdir, _replay_drive(args, workdir))['ok'] and ok
        if args.phase == 'mapper-soak':
            ok = mapper_soak_phase(args, workdir)['ok'] and ok
        if args.phase in ('restart', 'both'):
            ok = restart_phase(workdir, args.domain_id, trees=args.restart_trees,
                               width=args.restart_width, seed=args.seed,
                               rate=args.restart_rate, resend=args.resend,
                               startup_timeout=args.startup_timeout)['ok'] and ok
    return 0 if ok else 1


def main(argv=None):
    """Run ``bench-map-node`` standalone (``python -m flower_seg_ros.tools.bench_map_node``)."""
    parser = argparse.ArgumentParser(description=HELP)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
