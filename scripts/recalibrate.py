#!/usr/bin/env python3
"""Calibrate trained weights again for another share of flowerless pixels above τ0.

The recipe ends by adding the bias to the flower score that lets ``--calibrate-fp`` of the
flowerless training tiles' pixels pass τ0 = 0.3 (``calibrate_flower_bias``). This takes the
recipe's bias back out of ``WEIGHTS``, calibrates again for ``--calibrate-fp`` on the same tiles
(``real_negatives/train``) and writes ``OUT`` with both calibrations in its training record:

    python scripts/recalibrate.py runs/run7/flower_net.pt run7b.pt --calibrate-fp 0.002
"""

import argparse
from pathlib import Path

from flower_seg_ros.core import datasets
from flower_seg_ros.core import network as net_mod
from flower_seg_ros.core.training import calibrate_flower_bias, NegativeBank
import torch


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('weights', type=Path)
    parser.add_argument('out', type=Path)
    parser.add_argument('--calibrate-fp', type=float, required=True,
                        help='share of flowerless training pixels to pass τ0 (recipe: 0.004)')
    parser.add_argument('--negatives', type=Path, default=datasets.REAL_NEGATIVES / 'train')
    args = parser.parse_args()

    model = net_mod.load_flower_net(args.weights)
    info = dict(model.training_info)
    previous = info.get('calibration')
    if not previous:
        parser.error(f'{args.weights} carries no calibration to replace')
    with torch.no_grad():
        model.classifier.bias[1] -= previous['bias']
    bank = NegativeBank.load(args.negatives)
    calibration = calibrate_flower_bias(model, bank, args.calibrate_fp)
    info['calibration'] = {**calibration, 'replaces': previous,
                           'recalibrated_from': str(args.weights)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    net_mod.save_flower_net(model, args.out, training=info)
    print(f'{args.out}: flower bias {previous["bias"]:+.3f} -> {calibration["bias"]:+.3f}; '
          f'flowerless training pixels above τ0 {calibration["fp_before"]:.4f} -> '
          f'{calibration["fp_after"]:.4f} (target {args.calibrate_fp})')


if __name__ == '__main__':
    main()
