#!/usr/bin/env python3
"""What ``--scale auto`` chooses on the bundled frames (full size and halved), and F1 there.

Usage: ``python scripts/check_scale_choice.py [WEIGHTS]`` (default: the shipped weights). For
each of the two sizes it prints the probes, the chosen scale and the pixel F1 of the shipped
pipeline against the samples' ``_mask.png`` at the default scale and at the chosen one. The
figures of ``docs/evaluation.md#--scale-auto-flower-seg-segments-default-on-image-files``.
"""

from pathlib import Path
import sys

import cv2
from flower_seg_ros.core.label_files import load_image
from flower_seg_ros.core.metrics import Confusion, confusion, segmentation_scores
from flower_seg_ros.core.pipeline import FlowerSegmenter, PipelineConfig
from flower_seg_ros.core.scale_choice import choose_scale, scaled_config
import numpy as np

SAMPLES = Path(__file__).resolve().parents[1] / 'flower_seg_ros' / 'data' / 'samples'


def _resized(image, mask, factor):
    if factor == 1.0:
        return image, mask
    small = cv2.resize(image, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA)
    size = (small.shape[1], small.shape[0])
    return small, cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0


def main(argv):
    segmenter = FlowerSegmenter.from_model_file(argv[1] if len(argv) > 1 else None)
    frames = sorted(SAMPLES.glob('appleb_sample_?.jpg'))
    truth = [cv2.imread(str(f.with_name(f.stem + '_mask.png')), cv2.IMREAD_GRAYSCALE) > 0
             for f in frames]
    for factor in (1.0, 0.5):
        pairs = [_resized(load_image(f), t, factor) for f, t in zip(frames, truth)]
        choice = choose_scale(segmenter, [image for image, _ in pairs])
        height, width = pairs[0][0].shape[:2]
        print(f'{len(pairs)} frames at {width}x{height}: scale {choice.scale} (blossoms '
              f'{choice.diameter:.0f} px at probe {choice.trusted:g}); probes '
              + ', '.join(f'{p["scale"]:g}: {p["flowers"]} flowers'
                          + (f' {p["diameter"]:.0f} px' if p['flowers'] else '')
                          for p in choice.probes))
        for scale in sorted({PipelineConfig().scale, choice.scale or PipelineConfig().scale}):
            at = FlowerSegmenter(segmenter.scorer, scaled_config(PipelineConfig(), scale))
            total = sum((confusion(np.asarray(at.segment(image).mask, bool), mask)
                         for image, mask in pairs), Confusion())
            scores = segmentation_scores(total)
            print(f'  scale {scale:g}: F1 {100 * scores["f1"]:.1f} % (precision '
                  f'{100 * scores["precision"]:.1f} %, recall {100 * scores["recall"]:.1f} %)')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
