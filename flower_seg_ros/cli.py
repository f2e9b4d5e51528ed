"""The ``flower-seg`` command line: offline tools over the ROS-free pipeline.

Each sub-command lives in its own module under :mod:`flower_seg_ros.tools` and exposes
``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``. Tool modules import
heavy dependencies (torch) inside ``run`` so that ``flower-seg --help`` stays fast.
"""

import argparse
import importlib
import sys

# Sub-command name -> module under flower_seg_ros.tools.
SUBCOMMANDS = {
    'segment': 'segment',
    'evaluate': 'evaluate',
    'train': 'train',
    'adapt': 'adapt',
    'calibrate': 'calibrate',
    'bench': 'bench',
    'bench-node': 'bench_node',
    'bench-stream': 'bench_stream',
    'bench-bags': 'bench_bags',
    'bench-map': 'bench_map',
    'bench-map-node': 'bench_map_node',
    'synth': 'synth',
    'simulate-row': 'simulate_row',
    'map': 'map',
    'annotate': 'annotate',
    'bench-annotate': 'bench_annotate',
    'fuzz': 'fuzz',
}


def build_parser():
    parser = argparse.ArgumentParser(
        prog='flower-seg',
        description='Fruit-tree flower segmentation (CNN + RGR refinement) and bloom counting.')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for name, module_name in SUBCOMMANDS.items():
        module = importlib.import_module('flower_seg_ros.tools.' + module_name)
        sub = subparsers.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(sub)
        sub.set_defaults(run=module.run)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
