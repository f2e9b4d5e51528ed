"""``flower-seg adapt INPUT... --out DIR``: adapt the network to an orchard with no labels.

INPUT are photographs or folders of them, or with ``--topic`` rosbag2 bags of a drive (their
camera frames, ``--max-photos`` of them evenly spread over each bag). The weights are
self-trained on them (:mod:`flower_seg_ros.core.training.adaptation`): the current weights'
sure flower and background pixels under mirrored and re-exposed views (``--views``) become
labels, the rest is ignored, and the recipe's rendered, flowerless and composite crops stay in
every batch. Writes ``DIR/flower_net.pt`` (the node loads it with ``model_path``, ``segment`` with
``--model``) and its model card ``DIR/flower_net.card.json`` / ``.md`` beside it.

Bad input -- nothing to read, unreadable files, a bag without the topic -- is reported with
its reason; no weights are written unless the adaptation ran to its end.
"""

import json
from pathlib import Path
import sys

from flower_seg_ros.core.defaults import (
    ADAPT_DEFAULT_VIEWS, ADAPT_MAX_GROWTH, ADAPT_MINUTES, ADAPT_ROUNDS, ADAPT_STEPS, ADAPT_VIEWS,
    DEFAULT_SCALE)
from flower_seg_ros.tools import options

HELP = ('Adapt the flower network to an orchard from its unlabelled photographs or bags '
        '(self-training, no labels); writes OUT/flower_net.pt and its model card.')


def add_arguments(parser):
    parser.add_argument('inputs', nargs='+', metavar='INPUT',
                        help='photographs and/or folders of them; with --topic, rosbag2 bags')
    parser.add_argument('--out', required=True, metavar='DIR',
                        help='run folder: labels, checkpoints, flower_net.pt and its card')
    options.add_scale_option(
        parser, text='image-to-network scale the photographs are labelled and trained at '
                     f"(default {DEFAULT_SCALE:g}, the pipeline's; rendered phone photos adapted "
                     'best at it even where segment chose a finer scale: '
                     'docs/fine-tuning.md)')
    parser.add_argument('--minutes', type=float, default=ADAPT_MINUTES, metavar='M',
                        help='budget of the whole run; steps are chosen to fit '
                             '(0: no budget, --steps per round; default: %(default)s)')
    parser.add_argument('--rounds', type=int, default=ADAPT_ROUNDS,
                        help='teacher -> student rounds (default: %(default)s)')
    parser.add_argument('--steps', type=int, default=ADAPT_STEPS,
                        help='at most this many optimiser steps per round (default: %(default)s)')
    options.add_model_option(parser, 'weights to adapt')
    parser.add_argument('--topic', default=None,
                        help='camera topic (sensor_msgs/Image or CompressedImage): INPUTs are '
                             'rosbag2 bags')
    parser.add_argument('--max-photos', type=int, default=60, metavar='N',
                        help='use at most N photographs or frames, evenly spread '
                             '(default: %(default)s)')
    parser.add_argument('--recursive', action='store_true', help='search folders recursively')
    parser.add_argument('--views', nargs='+', choices=ADAPT_VIEWS,
                        default=list(ADAPT_DEFAULT_VIEWS),
                        metavar='VIEW',
                        help="the teacher's views whose agreement makes a label: "
                             f"{', '.join(ADAPT_VIEWS)} (finer: 1.5x enlarged, about 2.25x a "
                             "view's time; default: " + ' '.join(ADAPT_DEFAULT_VIEWS) + ')')
    parser.add_argument('--max-growth', type=float, default=ADAPT_MAX_GROWTH, metavar='G',
                        help='the adapted weights may mark at most G times the share of the '
                             'photographs the base weights mark (the guard against '
                             "self-training's runaway; 0: no cap; default: %(default)s)")
    parser.add_argument('--cutouts', default='', metavar='DIR',
                        help='folder of VIA-labelled blossom photographs whose blossoms the '
                             'source mix pastes onto real tiles (default: FruitCount); none: '
                             'rendered blossoms only, e.g. to measure adapting to FruitCount')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--threads', type=int, default=0, help='torch threads (0: all CPUs)')
    parser.add_argument('--no-resume', action='store_true',
                        help='start over even if a run in --out could be resumed')
    parser.add_argument('--no-progress', action='store_true', help='no progress bars')


def _spread(items, n):
    """At most ``n`` of ``items``, evenly spread, in order."""
    if len(items) <= n:
        return list(items)
    import numpy as np
    return [items[int(k)] for k in np.linspace(0, len(items) - 1, n).round().astype(int)]


def photos_from_files(inputs, max_photos, recursive=False):
    """``(names, images)`` of the photographs in ``inputs``; ValueError if none is readable.

    Unreadable photographs are reported on stderr and left out.
    """
    from flower_seg_ros.core.label_files import load_photo
    from flower_seg_ros.tools.lib.bag_io import is_bag
    from flower_seg_ros.tools.lib.segment_images import collect_inputs

    bags = [item for item in inputs if is_bag(item)]
    if bags:
        raise ValueError(f'{bags[0]} is a rosbag2 bag: name its camera topic with --topic')
    files, problems = collect_inputs(inputs, recursive)
    for path, reason in problems:
        print(f'flower-seg adapt: skipping {path}: {reason}', file=sys.stderr)
    names, images = [], []
    for path in _spread(files, max_photos):
        try:
            images.append(load_photo(path))
        except ValueError as error:
            print(f'flower-seg adapt: skipping {path}: {error}', file=sys.stderr)
            continue
        names.append(str(path))
    if not images:
        raise ValueError('no readable photograph in ' + ', '.join(map(str, inputs)))
    return names, images


def photos_from_bags(bags, topic, max_photos):
    """``(names, images)`` of up to ``max_photos`` frames of ``topic``, spread over the bags."""
    from flower_seg_ros.tools.lib.bag_io import format_stamp, open_image_topic, read_frames

    infos = [open_image_topic(bag, topic) for bag in bags]   # a clear error for a bad bag
    total = sum(info.count for info in infos)
    if not total:
        raise ValueError(f'topic {topic}: no frames in ' + ', '.join(map(str, bags)))
    names, images = [], []
    for bag, info in zip(bags, infos):
        share = max(1, round(max_photos * info.count / total))
        wanted = set(_spread(list(range(info.count)), share))
        seen = [-1]

        def skip(log_time, stamp, wanted=wanted, seen=seen):
            seen[0] += 1
            return seen[0] not in wanted

        for frame in read_frames(bag, topic, skip=skip):
            if frame.image is None:
                print(f'flower-seg adapt: skipping a frame of {bag} at '
                      f'{format_stamp(frame.stamp)}: {frame.error}', file=sys.stderr)
                continue
            names.append(f'{bag}@{format_stamp(frame.stamp)}')
            images.append(frame.image)
    if not images:
        raise ValueError(f'topic {topic}: no decodable frame in ' + ', '.join(map(str, bags)))
    return names, images


def _command():
    import shlex
    return 'flower-seg ' + ' '.join(shlex.quote(a) for a in sys.argv[1:])


def run(args):
    from flower_seg_ros.core import network, training
    from flower_seg_ros.core.training.adaptation import adapt_to_orchard, AdaptConfig
    from flower_seg_ros.tools.lib.bag_io import BagInputError

    try:
        if args.max_photos < 1:
            raise ValueError(f'--max-photos: must be at least 1, got {args.max_photos}')
        if args.max_growth < 0 or 0 < args.max_growth < 1:
            raise ValueError(f'--max-growth: must be 0 (no cap) or at least 1, '
                             f'got {args.max_growth}')
        if args.scale is None:
            args.scale = DEFAULT_SCALE
        if not 0.0 < args.scale <= 4.0:
            raise ValueError(f'--scale: must lie in (0, 4], got {args.scale}')
        if args.model is not None and not Path(args.model).is_file():
            raise ValueError(f'--model: no such file: {args.model}')
        if args.topic is not None:
            names, images = photos_from_bags(args.inputs, args.topic, args.max_photos)
        else:
            names, images = photos_from_files(args.inputs, args.max_photos, args.recursive)
        print(f'flower-seg adapt: {len(images)} photographs', file=sys.stderr)
        recipe = training.few_shot_config(
            out_dir=args.out, mix=training.ADAPT_MIX, seed=args.seed, threads=args.threads,
            progress=not args.no_progress, init=args.model or '', cutouts=args.cutouts)
        cfg = AdaptConfig(scale=args.scale, minutes=args.minutes, rounds=args.rounds,
                          steps=args.steps, max_growth=args.max_growth or None,
                          views=tuple(dict.fromkeys(args.views)))
        card = adapt_to_orchard(images, args.out, cfg, recipe, resume=not args.no_resume,
                                command=_command(), progress=not args.no_progress,
                                names=names)
    except (ValueError, BagInputError, network.ModelFileError) as error:
        print(f'flower-seg adapt: error: {error}', file=sys.stderr)
        return 2
    summary = {k: card[k] for k in ('minutes', 'marked_before', 'marked_after',
                                    'operating_point')}
    summary['rounds'] = [{k: r[k] for k in ('steps', 'steps_done')} for r in card['rounds']]
    summary['weights'] = str(Path(args.out) / 'flower_net.pt')
    print(json.dumps(summary, indent=1))
    return 0
