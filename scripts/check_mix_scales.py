#!/usr/bin/env python3
"""The validation mix scored at several network scales: how much the scale is worth.

Usage: ``python scripts/check_mix_scales.py [--follow] [--refinement METHOD] [--mix-scale M]
[WEIGHTS [SCALE ...]] [--extra-scales F ...]`` (default: the shipped weights, also for an empty
``WEIGHTS``, at 0.5 0.75 1.0 1.5; about 30 min for all four).
The mix is the one ``flower-seg calibrate`` chooses the operating point on: FruitCount's
held-out blossoms pasted on the flowerless ``real_negatives/val`` tiles, built for scale 0.5
(43 px blossoms typical), so the same composites at every scale; ``--mix-scale 1.0`` builds it
for scale 1.0 instead: blossoms half as large (29 px typical), as whole trees photographed from
a few metres show them. It is scored by the whole pipeline at each scale with
the node's other defaults (RGR and the CRF at their fixed work scales, the weights' own
operating point), beside the flowerless tiles at the same scale; with ``--follow`` the work
scales follow the scale as ``flower-seg segment --scale`` has them
(:func:`~flower_seg_ros.core.scale_choice.scaled_config`, the CRF's appearance width
included); ``--fixed-bilateral`` keeps
the CRF's appearance width at the default scale's; ``--refinement none`` scores the
network alone (``S > tau0``); ``--extra-scales`` scores each image at those multiples of the
scale too and averages the scores (multi-scale inference). It prints pixel precision,
recall and F1, the blossoms found per size and the flowerless pixels marked: the table of
``docs/evaluation.md#cameras-and-scale``.
"""

import argparse
from dataclasses import replace
import sys

from flower_seg_ros.core import datasets
from flower_seg_ros.core.defaults import DEFAULT_REFINEMENT, METHODS
from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
from flower_seg_ros.core.scale_choice import scaled_config, typical_diameter
from flower_seg_ros.core.training import fruitcount_cutouts, NegativeBank
from flower_seg_ros.core.training import operating_point as op
from flower_seg_ros.tools.options import add_extra_scales_option

MIX_SCALE = 0.5
SCALES = (0.5, 0.75, 1.0, 1.5)


def main(argv):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('weights', nargs='?', default='',
                        help='network weights (default, or empty: the shipped ones)')
    parser.add_argument('scales', nargs='*', type=float, default=list(SCALES),
                        help='network scales (default: %(default)s)')
    parser.add_argument('--follow', action='store_true',
                        help='work scales follow the scale, as flower-seg segment has them')
    parser.add_argument('--refinement', choices=METHODS, default=DEFAULT_REFINEMENT,
                        help='refinement (default %(default)s)')
    parser.add_argument('--fixed-bilateral', action='store_true',
                        help="with --follow, keep the CRF's appearance width at the default "
                             "scale's (as before it followed the scale)")
    add_extra_scales_option(parser)
    parser.add_argument('--mix-scale', type=float, default=MIX_SCALE,
                        help='the scale the mix is built for (default %(default)g; 1.0: '
                             'blossoms half as large)')
    args = parser.parse_args(argv[1:])
    tiles = NegativeBank.load(datasets.REAL_NEGATIVES / 'val')
    cutouts, _ = fruitcount_cutouts(datasets.FRUITCOUNT, via_names=('via_val.json',))
    images, masks = op.validation_mix(tiles.images, cutouts, scale=args.mix_scale)
    print(f'validation mix: {len(images)} composites, blossoms {typical_diameter(masks):.0f} px '
          f'typical; {len(tiles)} flowerless tiles')
    scorer = FlowerSegmenter.from_model_file(args.weights or None).scorer
    work = ('work scales follow the scale (as segment)' if args.follow
            else "work scales fixed (the node's defaults)")
    extra_scales = tuple(args.extra_scales or ())
    extra = (' and at ' + ', '.join(f'{f:g}' for f in extra_scales) + ' x the scale, '
             'scores averaged' if extra_scales else '')
    print(f'refinement {args.refinement}; {work}{extra}')
    print('scale  precision  recall   F1      found by diameter (image px)          '
          'flowerless  flowers/tile')
    for scale in args.scales:
        base = PipelineConfig(refinement=args.refinement, extra_scales=extra_scales)
        config = (scaled_config(base, scale, follow_width=not args.fixed_bilateral)
                  if args.follow else replace(base, scale=scale))
        segmenter = FlowerSegmenter(scorer, config)
        row, = op.pipeline_operating_points(segmenter, images, masks, tiles.images, [0.0])
        found = ' '.join(f'{r["bin"]}: {100 * r["object_recall"]:.0f} %'
                         for r in row['blossoms'].table('diameter') if r['blossoms'])
        print(f'{scale:5g}  {100 * row["precision"]:6.1f} %  {100 * row["recall"]:5.1f} %  '
              f'{100 * row["f1"]:5.1f} %  {found}  {100 * row["flowerless"]:.3f} %  '
              f'{row["flowers_per_flowerless"]:.2f}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
