"""Image + mask datasets on disk: the USDA release as laid out, plain folders, annotations.

Three layouts are understood by :func:`find_dataset`:

* The USDA release (Dias, Tabb, Medeiros 2018; doi:10.15482/USDA.ADC/1423466) as it unpacks::

    ROOT/AppleA/FlowerImages/IMG_NNNN.JPG
    ROOT/AppleALabels_Train/Masks_Train/NNN.png     (AppleA training split)
    ROOT/AppleA_Labels/NNN.png                      (AppleA validation split)
    ROOT/AppleB/N.bmp            + ROOT/AppleB_Labels/N.png
    ROOT/Peach/PeachSelected/N.bmp + ROOT/PeachLabels/N.png
    ROOT/Pear/Pear/K_N.bmp       + ROOT/PearLabels/K_N.png

  AppleA photographs and masks are matched by number (``IMG_0251.JPG`` <-> ``251.png``); the
  other species by file stem. AppleB, Peach and Pear are evaluation sets only (split ``val``).
  Any subset of the species folders may be present.

* Plain folders: ``ROOT/images/*`` with ``ROOT/masks/*`` matched by file stem (the mask may
  have any image extension, for example ``a.jpg`` <-> ``a.png``), optionally split into
  ``ROOT/<split>/images`` + ``ROOT/<split>/masks``. Without ``masks/`` the samples carry
  ``mask_path=None``.

* The annotation layout that ``flower-seg annotate`` writes: the photographs directly in
  ``DIR`` and their labels in ``DIR/masks/``::

    DIR/<stem>.jpg                 (any image extension)
    DIR/masks/<stem>.png           the full mask, 0/255, image size: fully labelled
    DIR/masks/<stem>.traces.png    freehand traces, image size: 0 not traced,
                                   1 background trace, 2 flower trace

  A photograph with traces but no mask is partly labelled (its untraced pixels carry no
  label); one with neither is unlabelled (``mask_path`` and ``traces_path`` None).
  ``*.traces.png`` files are never taken for masks, in the plain layout either.

The files themselves (which are images, masks and traces, how they are read) are
:mod:`flower_seg_ros.core.label_files`.
"""

from dataclasses import dataclass
import json
import math
import os
from pathlib import Path
import re

import cv2
from flower_seg_ros.core.label_files import (
    images_by_stem, labels_by_stem, list_images, load_image, load_mask, MASKS_DIR)
import numpy as np

USDA_SPECIES = ('AppleA', 'AppleB', 'Peach', 'Pear')
SPLITS = ('train', 'val')
#: ``shared/data`` beside the repository: the real data the team may use (read-only).
SHARED_DATA = Path(__file__).resolve().parents[2] / '..' / 'shared' / 'data'
#: Flowerless real orchard tiles, ``train/`` and ``val/`` split by original photograph.
REAL_NEGATIVES = SHARED_DATA / 'real_negatives'
#: Real apple blossom photographs with sparse VIA polygon labels (FruitCount, MIT).
FRUITCOUNT = SHARED_DATA / 'real_photos' / 'fruitcount'
#: Traces of the FruitCount tiles made with ``flower-seg annotate`` (scripts/label_fruitcount.py):
#: the blossom polygons as flower, background cells picked by eye as background.
FRUITCOUNT_TRACES = Path(__file__).resolve().parents[2] / 'data' / 'fruitcount_traces' / 'masks'

# species -> list of (split, image folder, label folder) relative to the release root.
_USDA_LAYOUT = {
    'AppleA': [('train', 'AppleA/FlowerImages', 'AppleALabels_Train/Masks_Train'),
               ('val', 'AppleA/FlowerImages', 'AppleA_Labels')],
    'AppleB': [('val', 'AppleB', 'AppleB_Labels')],
    'Peach': [('val', 'Peach/PeachSelected', 'PeachLabels')],
    'Pear': [('val', 'Pear/Pear', 'PearLabels')],
}


@dataclass(frozen=True)
class Sample:
    """One image of a dataset and its flower mask (``None`` when the image is unlabelled)."""

    name: str
    image_path: Path
    mask_path: Path | None
    species: str | None = None   # USDA species name; None for plain folders
    split: str | None = None     # 'train' / 'val' for the USDA layout or a split sub-folder
    traces_path: Path | None = None  # freehand traces (annotation layout), None if none

    @property
    def status(self):
        """``'labelled'`` (a mask), ``'partly labelled'`` (traces only) or ``'unlabelled'``."""
        if self.mask_path is not None:
            return 'labelled'
        return 'partly labelled' if self.traces_path is not None else 'unlabelled'


def is_usda_layout(root):
    """Return True if ``root`` holds at least one species folder pair of the USDA release."""
    root = Path(root)
    return any((root / img).is_dir() and (root / lab).is_dir()
               for entries in _USDA_LAYOUT.values() for _, img, lab in entries)


def dataset_layout(root):
    """Return the layout of ``root``: ``'usda'``, ``'plain'``, ``'splits'``, ``'annotate'``.

    ``'plain'``: ``ROOT/images`` (+ ``masks/``); ``'splits'``: ``ROOT/<split>/images``;
    ``'annotate'``: photographs directly in ``ROOT``. None when it is none of them.
    """
    root = Path(root)
    if not root.is_dir():
        return None
    if is_usda_layout(root):
        return 'usda'
    if (root / 'images').is_dir():
        return 'plain'
    if any((root / s / 'images').is_dir() for s in SPLITS):
        return 'splits'
    if list_images(root):
        return 'annotate'
    return None


def find_dataset(root, species=None, split=None):
    """List the samples of a dataset folder.

    Args:
        root: the USDA release root, or a folder with ``images/`` (+ ``masks/``), or a folder
            with ``<split>/images`` sub-folders, or photographs with their labels in
            ``masks/`` (the annotation layout, no splits).
        species: USDA only: one of ``USDA_SPECIES`` (or a sequence of them); None = all present.
        split: ``'train'`` or ``'val'``; None = all. USDA: AppleA has both, the other species
            only ``'val'``. Plain folders: selects ``ROOT/<split>/``.

    Returns:
        A list of :class:`Sample`, sorted by species, split and name.

    Raises:
        ValueError (message starting with the argument name) for a missing folder, an unknown
        layout, species or split, masks without a matching image (or images without a mask in
        a plain folder that has ``masks/``), or when nothing is found.
    """
    if split is not None and split not in SPLITS:
        raise ValueError(f'split: must be one of {SPLITS} or None, got {split!r}')
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f'root: {root} is not a folder')
    if is_usda_layout(root):
        samples = _find_usda(root, _species_list(species), split)
    elif (root / 'images').is_dir() or (split is not None and (root / split).is_dir()):
        if species is not None:
            raise ValueError(f'species: only the USDA layout has species; {root} holds plain '
                             f'images/ + masks/ folders')
        samples = _find_plain(root, split)
    elif any((root / s / 'images').is_dir() for s in SPLITS):
        if species is not None:
            raise ValueError(f'species: only the USDA layout has species; {root} holds plain '
                             f'<split>/images folders')
        samples = []
        for s in SPLITS:
            if (root / s / 'images').is_dir():
                samples += _find_plain(root, s)
    elif list_images(root):
        if species is not None or split is not None:
            raise ValueError(f'{"species" if species is not None else "split"}: {root} holds '
                             'photographs with their labels in masks/ (the annotation layout), '
                             'which has neither species nor splits')
        samples = _find_annotate(root)
    else:
        raise ValueError(
            f'root: {root} holds neither the USDA release layout (e.g. AppleA/FlowerImages + '
            f'AppleA_Labels, AppleB + AppleB_Labels, Peach/PeachSelected + PeachLabels, '
            f'Pear/Pear + PearLabels), an images/ (+ masks/) folder nor photographs (the '
            f'annotation layout: DIR/*.jpg + DIR/masks/)')
    if not samples:
        what = ', '.join(x for x in (
            f'species {species}' if species is not None else '',
            f'split {split!r}' if split is not None else '') if x)
        raise ValueError(f'root: no labelled images found in {root}' +
                         (f' for {what}' if what else ''))
    return samples


def _species_list(species):
    if species is None:
        return list(USDA_SPECIES)
    names = [species] if isinstance(species, str) else list(species)
    for name in names:
        if name not in USDA_SPECIES:
            raise ValueError(f'species: must be one of {USDA_SPECIES}, got {name!r}')
    return names


def _number(stem):
    """Return the last run of digits in ``stem`` as int (``IMG_0251`` -> 251), or None."""
    found = re.findall(r'\d+', stem)
    return int(found[-1]) if found else None


def _find_usda(root, species_names, split):
    samples = []
    for species in species_names:
        for entry_split, image_dir, label_dir in _USDA_LAYOUT[species]:
            if split is not None and entry_split != split:
                continue
            image_dir, label_dir = root / image_dir, root / label_dir
            if not label_dir.is_dir():
                continue
            if not image_dir.is_dir():
                raise ValueError(f'root: {label_dir} exists but its image folder {image_dir} '
                                 f'does not')
            images = list_images(image_dir)
            if species == 'AppleA':
                # Photographs IMG_NNNN.JPG, masks NNN.png: match by number.
                key = _number
            else:
                def key(stem):
                    return stem
            by_key = {}
            for path in images:
                by_key.setdefault(key(path.stem), path)
            orphans = []
            for mask_path in list_images(label_dir):
                image_path = by_key.get(key(mask_path.stem))
                if image_path is None:
                    orphans.append(mask_path)
                    continue
                samples.append(Sample(name=f'{species}_{entry_split}_{mask_path.stem}',
                                      image_path=image_path, mask_path=mask_path,
                                      species=species, split=entry_split))
            if orphans:
                shown = ', '.join(str(p) for p in orphans[:5])
                more = f' (and {len(orphans) - 5} more)' if len(orphans) > 5 else ''
                raise ValueError(f'root: {len(orphans)} mask(s) in {label_dir} have no image '
                                 f'in {image_dir}: {shown}{more}')
    samples.sort(key=lambda s: (USDA_SPECIES.index(s.species), SPLITS.index(s.split),
                                _natural_key(s.mask_path.stem)))
    return samples


def _natural_key(text):
    return [int(part) if part.isdigit() else part for part in re.split(r'(\d+)', text)]


def _find_plain(root, split):
    base = root if split is None else root / split
    image_dir, mask_dir = base / 'images', base / 'masks'
    if not image_dir.is_dir():
        raise ValueError(f'root: {image_dir} does not exist (plain layout: images/ + masks/'
                         + ('' if split is None else f', split {split!r} -> {split}/images/')
                         + ')')
    stems = images_by_stem(image_dir)
    if not stems:
        raise ValueError(f'root: no images found in {image_dir}')
    masks, traces = labels_by_stem(mask_dir)
    if mask_dir.is_dir():
        no_image = sorted((set(masks) | set(traces)) - set(stems))
        no_mask = sorted(set(stems) - set(masks) - set(traces))
        if no_image:
            raise ValueError(f'root: mask(s) without an image in {image_dir}: '
                             + ', '.join(str(masks.get(s) or traces[s]) for s in no_image[:5]))
        if no_mask:
            raise ValueError(f'root: image(s) without a mask in {mask_dir}: '
                             + ', '.join(str(stems[s]) for s in no_mask[:5]))
    return [Sample(name=stem, image_path=stems[stem], mask_path=masks.get(stem),
                   species=None, split=split, traces_path=traces.get(stem))
            for stem in sorted(stems, key=_natural_key)]


def _find_annotate(root):
    stems = images_by_stem(root)
    masks, traces = labels_by_stem(root / MASKS_DIR)
    orphans = sorted(set(masks) - set(stems)) + sorted(set(traces) - set(stems))
    if orphans:
        paths = [str(masks.get(s) or traces[s]) for s in orphans[:5]]
        raise ValueError(f'root: label file(s) in {root / "masks"} without a photograph in '
                         f'{root}: ' + ', '.join(paths) + ' (move them out of masks/)')
    return [Sample(name=stem, image_path=stems[stem], mask_path=masks.get(stem),
                   traces_path=traces.get(stem))
            for stem in sorted(stems, key=_natural_key)]


def load_sample(sample):
    """Load ``(image, mask)`` of a :class:`Sample`; ``mask`` is None for unlabelled samples.

    A mask whose size differs from the image raises ValueError naming both files.
    """
    image = load_image(sample.image_path)
    if sample.mask_path is None:
        return image, None
    mask = load_mask(sample.mask_path, shape=image.shape, image_path=sample.image_path)
    return image, mask


# ------------------------------------------------------------------------------------------
# VGG Image Annotator (VIA) polygons: sparse blossom labels of real photographs

def parse_via(paths, label_class='Blossom'):
    """Read VGG Image Annotator files (project or exported annotations) into shapes per image.

    Args:
        paths: one path or a sequence of paths to VIA JSON files; later files add regions.
        label_class: keep only regions whose region attributes name this class (as a value,
            or as a key of a checkbox dict set true, case-insensitive); None keeps all.

    Returns:
        ``{filename: [shape, ...]}`` where a shape is a dict with ``name`` ('polygon', 'rect',
        'circle' or 'ellipse') and its VIA attributes. Images without kept regions map to [].

    Raises:
        ValueError naming the file for unreadable JSON or an unexpected structure.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    result = {}
    for path in paths:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f'paths: cannot read VIA file {path}: {error}') from None
        if not isinstance(data, dict):
            raise ValueError(f'paths: {path} is not a VIA project (expected a JSON object)')
        metadata = data.get('_via_img_metadata', data)
        if not isinstance(metadata, dict):
            raise ValueError(f'paths: {path}: _via_img_metadata is not an object')
        for key, entry in metadata.items():
            if not isinstance(entry, dict) or 'filename' not in entry:
                raise ValueError(f'paths: {path}: entry {key!r} has no filename')
            regions = entry.get('regions', [])
            if isinstance(regions, dict):            # VIA 1.x stores regions as a dict
                regions = list(regions.values())
            shapes = result.setdefault(entry['filename'], [])
            for region in regions:
                attributes = region.get('region_attributes', {}) or {}
                if label_class is not None and not _has_class(attributes, label_class):
                    continue
                shape = dict(region.get('shape_attributes', {}))
                if shape.get('name') not in ('polygon', 'rect', 'circle', 'ellipse'):
                    raise ValueError(f'paths: {path}: {entry["filename"]}: unsupported region '
                                     f'shape {shape.get("name")!r}')
                shapes.append(shape)
    return result


def _has_class(attributes, label_class):
    wanted = label_class.lower()
    for value in attributes.values():
        if isinstance(value, str) and value.lower() == wanted:
            return True
        if isinstance(value, dict) and any(k.lower() == wanted and v for k, v in value.items()):
            return True
    return False


def shape_mask(shape, image_shape):
    """Rasterise one VIA shape into a bool mask of ``image_shape`` (H, W)."""
    mask = np.zeros(image_shape[:2], np.uint8)
    name = shape['name']
    if name == 'polygon':
        points = np.stack([np.asarray(shape['all_points_x'], np.float64),
                           np.asarray(shape['all_points_y'], np.float64)], axis=1)
        if len(points) >= 3:
            cv2.fillPoly(mask, [np.round(points).astype(np.int32)], 1)
    elif name == 'rect':
        x, y = int(round(shape['x'])), int(round(shape['y']))
        w, h = int(round(shape['width'])), int(round(shape['height']))
        cv2.rectangle(mask, (x, y), (x + w - 1, y + h - 1), 1, thickness=-1)
    elif name == 'circle':
        cv2.circle(mask, (int(round(shape['cx'])), int(round(shape['cy']))),
                   int(round(shape['r'])), 1, thickness=-1)
    elif name == 'ellipse':
        cv2.ellipse(mask, (int(round(shape['cx'])), int(round(shape['cy']))),
                    (int(round(shape['rx'])), int(round(shape['ry']))),
                    math.degrees(float(shape.get('theta', 0.0))), 0, 360, 1, thickness=-1)
    return mask.astype(bool)
