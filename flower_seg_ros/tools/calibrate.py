"""``flower-seg calibrate WEIGHTS -o OUT``: choose the operating point of trained weights.

The flower score of the weights is shifted by one bias (every threshold of the pipeline
moves with it; :mod:`flower_seg_ros.core.training.operating_point`), chosen one of two ways:

* ``--by f1`` (default): the bias whose **pipeline masks** (the node's refinement, at
  ``--scale``) reach the best pixel F1 on a validation mix with a realistic blossom share --
  blossoms of FruitCount's held-out tile pasted onto the flowerless ``real_negatives/val``
  tiles, neither ever trained on -- among the biases that keep the share of flowerless
  pixels marked within ``--max-flowerless``. The precision-recall table is printed beside
  the flowerless figure of each bias.
* ``--flowerless F``: the recipe's calibration, for another share: the bias that lets ``F``
  of the flowerless *training* tiles' pixels pass τ0 (the recipe's own bias is taken out
  first).

``OUT`` gets the weights and, in their training record, the calibration (the table too).
"""

import json
from pathlib import Path
import sys

from flower_seg_ros.tools import options

HELP = ("Choose trained weights' operating point: best F1 on a realistic validation mix "
        'within a ceiling on flowerless pixels, or a share of flowerless pixels')


def add_arguments(parser):
    parser.add_argument('weights', metavar='WEIGHTS', help='two-branch weights to calibrate')
    parser.add_argument('-o', '--output', required=True, metavar='OUT',
                        help='where to write the calibrated weights')
    parser.add_argument('--flowerless', type=float, default=None, metavar='F',
                        help="instead of F1: the recipe's calibration, letting this share of "
                             'the flowerless training pixels pass tau0')
    parser.add_argument('--max-flowerless', type=float, default=None, metavar='F',
                        help='F1 choice: ceiling on the flowerless pixels the masks mark '
                             '(default 0.005)')
    parser.add_argument('--biases', type=float, nargs='+', default=None, metavar='B',
                        help='F1 choice: the biases to try, added to the current flower score '
                             '(default -1 ... 2 in steps of 0.5)')
    options.add_scale_option(parser, text='F1 choice: network scale of the mix (default: '
                                          "the pipeline's)")
    parser.add_argument('--mix-images', type=int, default=60, metavar='N',
                        help='F1 choice: composites in the validation mix (default: %(default)s)')
    parser.add_argument('--negatives', default=None, metavar='DIR',
                        help='flowerless tiles, one sub-folder per source (default: '
                             'real_negatives/val for the F1 choice, real_negatives/train for '
                             '--flowerless)')
    parser.add_argument('--photos', default=None, metavar='DIR',
                        help='F1 choice: folder with the held-out VIA polygons whose blossoms '
                             'are pasted (default: the FruitCount folder, via_val.json)')
    parser.add_argument('--seed', type=int, default=0)


def _flowerless(args, model, info):
    from flower_seg_ros.core import datasets
    from flower_seg_ros.core.training import calibrate_flower_bias, NegativeBank
    import torch

    previous = info.get('calibration')
    if not previous:
        raise ValueError(f'{args.weights} carries no calibration to replace')
    with torch.no_grad():
        model.classifier.bias[1] -= previous['bias']
    folder = Path(args.negatives) if args.negatives else datasets.REAL_NEGATIVES / 'train'
    calibration = calibrate_flower_bias(model, NegativeBank.load(folder), args.flowerless)
    print(f'flower bias {previous["bias"]:+.3f} -> {calibration["bias"]:+.3f}; flowerless '
          f'training pixels above τ0 {calibration["fp_before"]:.4f} -> '
          f'{calibration["fp_after"]:.4f} (target {args.flowerless})')
    return {**calibration, 'replaces': previous, 'recalibrated_from': str(args.weights)}


def _by_f1(args, model, info):
    import numpy as np

    from flower_seg_ros.core import datasets
    from flower_seg_ros.core import network as net_mod
    from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
    from flower_seg_ros.core.training import fruitcount_cutouts, NegativeBank
    from flower_seg_ros.core.training import operating_point as op
    import torch

    config = PipelineConfig() if args.scale is None else PipelineConfig(scale=args.scale)
    max_flowerless = op.MAX_FLOWERLESS if args.max_flowerless is None else args.max_flowerless
    biases = args.biases or [float(b) for b in np.arange(-1.0, 2.01, 0.5)]
    folder = Path(args.negatives) if args.negatives else datasets.REAL_NEGATIVES / 'val'
    tiles = NegativeBank.load(folder)
    if not len(tiles):
        raise ValueError(f'--negatives: no flowerless tiles in {folder}')
    photos = Path(args.photos) if args.photos else datasets.FRUITCOUNT
    cutouts, _ = fruitcount_cutouts(photos, via_names=('via_val.json',))
    images, masks = op.validation_mix(tiles.images, cutouts, seed=args.seed,
                                      count=args.mix_images, scale=config.scale)
    scorer = net_mod.TorchPortraitScorer(model, batch_size=config.batch_size)
    rows = op.pipeline_operating_points(FlowerSegmenter(scorer, config), images, masks,
                                        tiles.images, biases)
    print(f'validation mix: {len(images)} composites (blossoms '
          f'{100 * float(np.mean([m.mean() for m in masks])):.2f} % of the pixels), '
          f'{len(tiles)} flowerless tiles; scale {config.scale:g}, {config.refinement}')
    print(' bias   precision  recall   F1      flowerless  flowers/tile')
    for r in rows:
        print(f'{r["bias"]:+5.2f}   {100 * r["precision"]:6.1f} %  {100 * r["recall"]:5.1f} %  '
              f'{100 * r["f1"]:5.1f} %  {100 * r["flowerless"]:6.3f} %   '
              f'{r["flowers_per_flowerless"]:.2f}')
    best = op.choose_operating_point(rows, max_flowerless)
    print(f'blossoms of the mix at the chosen bias {best["bias"]:+.2f}:')
    print(best['blossoms'].format_tables())
    for row in rows:
        row['blossoms'] = row['blossoms'].summary()
    with torch.no_grad():
        model.classifier.bias[1] += best['bias']
    print(f'chosen: bias {best["bias"]:+.2f} (F1 {100 * best["f1"]:.1f} %, flowerless '
          f'{100 * best["flowerless"]:.3f} % within {100 * max_flowerless:g} %)')
    # the share of flowerless training pixels the chosen point lets through, as the recipe's
    # calibration records it: what `flower-seg adapt` carries over to an orchard
    train = NegativeBank.load(datasets.REAL_NEGATIVES / 'train')
    target_fp = None
    if len(train):
        from flower_seg_ros.core.training import negative_scores
        fp = negative_scores(model, train)['fp_fraction']
        sizes = [im.shape[0] * im.shape[1] for im in train.images]
        target_fp = float(np.average(fp, weights=sizes))
        print(f'flowerless training pixels above τ0 at the chosen point: {100 * target_fp:.3f} %')
    previous = info.get('calibration')
    total = best['bias'] + (previous['bias'] if previous else 0.0)
    return {'bias': total, 'target_fp': target_fp,
            'chosen_by': 'pipeline F1 on the validation mix',
            'added': best['bias'], 'max_flowerless': max_flowerless, 'scale': config.scale,
            'refinement': config.refinement, 'tau0': config.rgr.tau0, 'table': rows,
            'mix_images': len(images), 'flowerless_tiles': len(tiles),
            'negatives': str(folder), 'photos': str(photos), 'replaces': previous,
            'recalibrated_from': str(args.weights)}


def run(args):
    from flower_seg_ros.core import network as net_mod

    try:
        if args.flowerless is not None and not 0.0 < args.flowerless < 1.0:
            raise ValueError(f'--flowerless: must lie in (0, 1), got {args.flowerless}')
        if args.max_flowerless is not None and not 0.0 < args.max_flowerless < 1.0:
            raise ValueError(f'--max-flowerless: must lie in (0, 1), got {args.max_flowerless}')
        if args.mix_images < 1:
            raise ValueError(f'--mix-images: must be at least 1, got {args.mix_images}')
        model = net_mod.load_flower_net(args.weights)
        info = dict(model.training_info)
        if args.flowerless is not None:
            calibration = _flowerless(args, model, info)
        else:
            calibration = _by_f1(args, model, info)
    except (ValueError, net_mod.ModelFileError) as error:
        print(f'flower-seg calibrate: error: {error}', file=sys.stderr)
        return 2
    info['calibration'] = calibration
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    net_mod.save_flower_net(model, out, training=info)
    print(json.dumps({'weights': str(out), 'bias': calibration['bias']}))
    return 0
