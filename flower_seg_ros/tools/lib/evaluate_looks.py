"""Real photographs under camera looks in ``flower-seg evaluate --real-looks``.

The one real blossoming tree the network learned from was photographed overcast, by one
camera. Orchards it has not seen differ first in the light and in what the camera does to the
picture. :data:`LOOKS` re-photographs the labelled real photographs the way such orchards and
cameras would (warm and cool light, over-exposure, hard sun, a phone's sharpening and tone
mapping, strong JPEG, blossoms half as wide) and :func:`evaluate_looks` scores every look with
the same network and refinement: pixel recall in the polygons, blossoms found, F1 and precision
on the traced pixels and the share of the image marked. A look whose recall falls far below
the photographs' own is a look the network has not learned; the table says which.

The looks are fixed (no randomness), so two weights files are compared on the same pixels.
"""

import sys

import cv2
from flower_seg_ros.tools.lib.evaluate_real import (
    background_marked, labelled_recall, LabelledPhotos, traced_confusion)
import numpy as np


def _clip(image):
    return np.clip(image + 0.5, 0, 255).astype(np.uint8)


def _gains(red, green, blue):
    def look(image):
        return _clip(image.astype(np.float32) * np.array([red, green, blue], np.float32))
    return look


def _sunlit(image):
    """Light by a hard sun: more contrast, brighter mid-tones, warmer, highlights clipped."""
    x = image.astype(np.float32) / 255.0
    x = np.clip((x - 0.5) * 1.35 + 0.5, 0.0, 1.0) ** 0.8 * 1.25
    return _clip(x * 255.0 * np.array([1.06, 1.0, 0.9], np.float32))


def _sharpened(image):
    """Sharpen as a phone does: an unsharp mask of amount 0.8 at sigma 2 px."""
    blur = cv2.GaussianBlur(image, (0, 0), 2.0).astype(np.float32)
    return _clip(image.astype(np.float32) * 1.8 - blur * 0.8)


def _tone_mapped(image):
    """Tone-map as a phone does: CLAHE on the lightness (shadows lifted, local contrast)."""
    lab = cv2.cvtColor(image, cv2.COLOR_RGB2LAB)
    lab[..., 0] = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(
        np.ascontiguousarray(lab[..., 0]))
    return cv2.cvtColor(lab, cv2.COLOR_LAB2RGB)


def _jpeg(image):
    ok, data = cv2.imencode('.jpg', cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, 50])
    return cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def _half_size(image):
    return cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2),
                      interpolation=cv2.INTER_AREA)


#: name -> (what it shows, RGB uint8 -> RGB uint8). ``half size`` alone changes the image size
#: (the labels and traces follow it); the others keep every pixel where it is.
LOOKS = {
    'as photographed': ('the photographs themselves', lambda image: image),
    'warm light': ('channel gains 1.12 / 1.0 / 0.82 (low sun, a warm white balance)',
                   _gains(1.12, 1.0, 0.82)),
    'cool light': ('channel gains 0.88 / 1.0 / 1.12 (shade, a cool white balance)',
                   _gains(0.88, 1.0, 1.12)),
    'over-exposed': ('x1.4, highlights clipped', _gains(1.4, 1.4, 1.4)),
    'hard sun': ('contrast x1.35, gamma 0.8, x1.25, warmer; highlights clipped', _sunlit),
    'phone sharpening': ('unsharp mask, amount 0.8 at sigma 2 px', _sharpened),
    'phone tone mapping': ('CLAHE on the lightness, clip 3, 8x8 tiles', _tone_mapped),
    'JPEG q50': ('saved as JPEG at quality 50', _jpeg),
    'half size': ('the photograph halved: blossoms half as wide at the same scale',
                  _half_size),
}


def _resized_labels(masks, traces, shape):
    """Return the blossom masks and traces resized (nearest) to ``shape``."""
    size = (shape[1], shape[0])
    masks = [cv2.resize(m.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
             for m in masks]
    if traces is not None:
        traces = cv2.resize(traces, size, interpolation=cv2.INTER_NEAREST)
    return masks, traces


def evaluate_looks(folder, segmenter, refinement, traces_dir=None, looks=None,
                   progress=True):
    """Score the labelled photographs of ``folder`` under each look; return the summary.

    Args:
        folder: a folder with VIA files (``via_*.json``) and their photographs, as
            ``--real-photos`` takes.
        segmenter: the :class:`~flower_seg_ros.core.pipeline.FlowerSegmenter` (its scale).
        refinement: the refinement of the masks scored (a ``refinement`` name).
        traces_dir: optional folder of ``<stem>.traces.png`` for the traced F1 and precision.
        looks: names of :data:`LOOKS` to score (default all, in their order).

    Returns:
        ``{'refinement', 'scale', 'images', 'traced_images', 'looks': {name: {'what',
        'pixel_recall', 'labelled', 'detected', 'mean_marked_fraction', 'traced': {...} or
        None}}}``.

    Raises:
        ValueError: no annotation files in ``folder``, ``traces_dir`` is no folder, or an
            unknown look.
    """
    from tqdm import tqdm

    from flower_seg_ros.core.metrics import Confusion, segmentation_scores

    looks = list(LOOKS) if looks is None else list(looks)
    unknown = [name for name in looks if name not in LOOKS]
    if unknown:
        raise ValueError(f'looks: unknown {unknown}; expected some of {list(LOOKS)}')
    photos = LabelledPhotos(folder, traces_dir)
    totals = {name: {'label_pixels': 0, 'hit_pixels': 0, 'labelled': 0, 'detected': 0,
                     'marked': [], 'traced': Confusion()} for name in looks}
    for name in tqdm(photos.names, desc='real photos, looks', disable=not progress,
                     file=sys.stderr):
        photo, labels0, traces0 = photos.load(name)
        for look in looks:
            image = np.ascontiguousarray(LOOKS[look][1](photo))
            labels, traces = labels0, traces0
            if image.shape[:2] != photo.shape[:2]:
                labels, traces = _resized_labels(labels0, traces0, image.shape[:2])
            mask = np.asarray(segmenter.refine(image, segmenter.score(image),
                                               refinement=refinement).mask, bool)
            stats = labelled_recall(mask, labels)
            total = totals[look]
            for key in ('label_pixels', 'hit_pixels', 'labelled', 'detected'):
                total[key] += stats[key]
            total['marked'].append(float(mask.mean()))
            if traces is not None:
                total['traced'] += traced_confusion(mask, traces)
    summary = {}
    for look, t in totals.items():
        entry = {'what': LOOKS[look][0],
                 'pixel_recall': t['hit_pixels'] / t['label_pixels'] if t['label_pixels']
                 else None,
                 'labelled': t['labelled'], 'detected': t['detected'],
                 'mean_marked_fraction': float(np.mean(t['marked'])) if t['marked'] else None,
                 'traced': None}
        if photos.traced:
            scores = segmentation_scores(t['traced'])
            entry['traced'] = {'precision': scores['precision'], 'recall': scores['recall'],
                               'f1': scores['f1'],
                               'background_marked': background_marked(t['traced'])}
        summary[look] = entry
    return {'refinement': refinement, 'scale': segmenter.config.scale, 'images': photos.names,
            'traced_images': sorted(photos.traced), 'looks': summary}
