"""Synthetic scenes on disk and in memory: render cache, scene folders, :class:`SceneBank`.

A scene folder holds ``image.png`` (RGB), ``labels.png`` (the generator's ``SCENE_CLASSES``
indices) and ``flowers.png`` (0/255); ``image.png`` is written last, so its presence marks a
complete scene and an interrupted render resumes where it stopped.
"""

import os
import pathlib

import cv2
import numpy as np

APPLEA_NET_SHAPE = (864, 1296)   # 0.25 × the 3456×5184 AppleA photographs
GOPRO_NET_SCALE = 0.5            # 2704×1520 frames (AppleB, Peach, Pear) at network resolution


def _write_scene(folder, image, labels, flower_mask):
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / 'image.tmp.png'
    if not cv2.imwrite(str(folder / 'labels.png'), labels.astype(np.uint8)):
        raise OSError(f'cannot write {folder / "labels.png"}')
    cv2.imwrite(str(folder / 'flowers.png'), flower_mask.astype(np.uint8) * 255)
    cv2.imwrite(str(tmp), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    os.replace(tmp, folder / 'image.png')  # image.png last: its presence marks completion


def read_scene(folder):
    """Read a cached scene: ``(image uint8 H×W×3 RGB, labels uint8 H×W, flowers bool H×W)``."""
    folder = pathlib.Path(folder)
    image = cv2.imread(str(folder / 'image.png'), cv2.IMREAD_COLOR)
    labels = cv2.imread(str(folder / 'labels.png'), cv2.IMREAD_UNCHANGED)
    flowers = cv2.imread(str(folder / 'flowers.png'), cv2.IMREAD_UNCHANGED)
    if image is None or labels is None or flowers is None:
        raise ValueError(f'scene: {folder} is incomplete or unreadable')
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB), labels, flowers > 0


def _render_job(job):
    species, seed, shape, mask_path, folder = job
    folder = pathlib.Path(folder)
    if (folder / 'image.png').is_file():
        return str(folder)
    from flower_seg_ros.core.synthetic import render_scene
    layout = None
    if mask_path:
        layout = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
        if layout is None:
            raise ValueError(f'layout_mask: cannot read {mask_path}')
        layout = layout > 127
    scene = render_scene(species, seed, shape=shape, layout_mask=layout)
    _write_scene(folder, scene.image, scene.labels, scene.flower_mask)
    return str(folder)


def render_cache(jobs, workers=1, progress=True, desc='render'):
    """Render ``(species, seed, shape, mask_path_or_None, folder)`` jobs not yet on disk.

    Returns the list of scene folders (in job order). Uses ``workers`` processes.
    """
    from tqdm import tqdm
    todo = [j for j in jobs if not (pathlib.Path(j[4]) / 'image.png').is_file()]
    if todo:
        bar = tqdm(total=len(todo), desc=desc, disable=not progress, dynamic_ncols=True)
        if workers > 1 and len(todo) > 1:
            import multiprocessing as mp
            with mp.get_context('fork').Pool(workers) as pool:
                for _ in pool.imap_unordered(_render_job, todo):
                    bar.update()
        else:
            for job in todo:
                _render_job(job)
                bar.update()
        bar.close()
    return [pathlib.Path(j[4]) for j in jobs]


def scene_net_shape(species):
    """Network-resolution shape of a species' scenes (0.25 AppleA native, 0.5 the others)."""
    from flower_seg_ros.core.synthetic import NATIVE_SHAPE
    h, w = NATIVE_SHAPE[species]
    scale = 0.25 if species == 'AppleA' else GOPRO_NET_SCALE
    return (int(round(h * scale)), int(round(w * scale)))


class SceneBank:
    """Scenes held in memory: images (uint8 RGB), multi-class labels and flower masks."""

    def __init__(self, folders):
        self.folders = [pathlib.Path(f) for f in folders]
        self.images, self.labels, self.flowers = [], [], []
        for folder in self.folders:
            image, labels, flowers = read_scene(folder)
            self.images.append(image)
            self.labels.append(labels)
            self.flowers.append(flowers.astype(np.uint8))

    @classmethod
    def from_arrays(cls, images, flowers, labels=None):
        bank = cls([])
        bank.images = list(images)
        bank.flowers = [np.asarray(f).astype(np.uint8) for f in flowers]
        bank.labels = list(labels) if labels is not None else [None] * len(bank.images)
        return bank

    def __len__(self):
        return len(self.images)


def default_scale_for(shape):
    """Network scale for an image shape: 0.25 for AppleA-sized photos, else 0.5 (GoPro)."""
    return 0.25 if max(shape[:2]) >= 4000 else 0.5
