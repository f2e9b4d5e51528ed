"""Training recipe of the flower network (Section III-A of the paper, on synthetic data).

The paper starts from DeepLab-ResNet-101 pretrained on COCO-Stuff, keeps the *leaf* and
*flower* classification branches (network surgery) as the (background, flower) head, and
fine-tunes on 100 AppleA images cut into 321×321 portraits at scales 0.5–1.5, mirroring the
portraits that contain flowers, with learning rate 1e-4·(1 − i/N)^0.9.

Here (see docs/MODEL_CARD.md):

1. **Pretrain** a multi-class :class:`~flower_seg_ros.core.network.FlowerNet` (the synthetic
   generator's ``SCENE_CLASSES``: sky, leaf, branch, ground, panel, flower, bud) on synthetic
   AppleA scenes with procedural flower layouts, starting from the ImageNet encoder. This
   stands in for the COCO-Stuff pretraining.
2. **Surgery**: keep the leaf and flower rows of the classifier as (background, flower).
3. **Fine-tune** on 100 synthetic AppleA scenes whose flower layouts are the 100 real USDA
   AppleA training masks, rendered at network resolution (0.25 × native = 864×1296), cut into
   321×321 portraits at the five scales, flower portraits mirrored horizontally and
   vertically, AdamW at 1e-4·(1 − i/N)^0.9 (the paper used SGD in Caffe).

Photometric augmentation (colour, hue, brightness, contrast, gamma, white balance, pink/cream
and dimmed flower tint, overcast look, blur, noise, JPEG) is applied on the fly. The stem and
the first three encoder blocks are frozen and all encoder batch-norm layers keep their ImageNet
statistics.

:func:`finetune_real` fine-tunes a two-branch network on a user's labelled photographs with the
same portrait recipe; ``RecipeConfig.init`` continues the synthetic fine-tuning from given
two-branch weights. Everything checkpoints so a run resumes where it stopped.
"""

from dataclasses import asdict, dataclass, field
import json
import math
import os
import pathlib
import time

import cv2
from flower_seg_ros.core import network as net_mod
from flower_seg_ros.core.portraits import fuse_portraits, split_portraits
from flower_seg_ros.core.validation import check_int
import numpy as np
import torch
import torch.nn.functional as F

SCALES = (0.5, 0.75, 1.0, 1.25, 1.5)
PORTRAIT_SIZE = 321
APPLEA_NET_SHAPE = (864, 1296)   # 0.25 × the 3456×5184 AppleA photographs
GOPRO_NET_SCALE = 0.5            # 2704×1520 frames (AppleB, Peach, Pear) at network resolution
MIN_FLOWER_PIXELS = 16           # a portrait "contains flowers" above this many flower pixels
SURGERY_KEEP = ('leaf', 'flower')

PRETRAIN_SEED_BASE = 20000
FINETUNE_SEED_BASE = 10000
VAL_SEED_BASE = 90000


@dataclass
class RecipeConfig:
    """Settings of :func:`run_recipe` (all step counts are optimiser steps)."""

    out_dir: str = 'runs/train'
    seed: int = 0
    batch_size: int = 8
    pretrain_scenes: int = 60
    pretrain_steps: int = 300
    pretrain_crop: int = 257
    pretrain_lr: float = 5e-4
    encoder_lr_factor: float = 0.2     # pretraining: encoder LR = factor × head LR
    classifier_lr_factor: float = 10.0  # fine-tuning: classifier LR = factor × LR
    finetune_scenes: int = 100
    finetune_steps: int = 1700
    finetune_lr: float = 1e-4
    power: float = 0.9
    weight_decay: float = 1e-4
    freeze_blocks: int = 3             # stem + blocks 0..freeze_blocks-1 stay fixed
    compare_steps: int = 50            # surgery vs fresh two-class head after this many steps
    val_scenes: int = 4                # per validation species (AppleA, Peach)
    eval_every: int = 250
    checkpoint_every: int = 50
    augment: bool = True
    scene_shape: tuple = APPLEA_NET_SHAPE
    portrait_size: int = PORTRAIT_SIZE
    val_shape: tuple = None            # None -> each species' network-resolution shape
    render_workers: int = 2
    usda_masks: str = ''               # '' -> the synthetic package's default folder
    threads: int = 0                   # 0 -> all CPUs available
    progress: bool = True
    deadline: float = 0.0              # time.time() by which the recipe must end (0: none)
    init: str = ''                     # two-branch weights to continue fine-tuning from
    extra: dict = field(default_factory=dict)


def poly_lr(base_lr, step, total, power=0.9):
    """Return the paper's polynomial learning rate ``base_lr·(1 − step/total)^power``."""
    if total <= 0:
        raise ValueError(f'total: must be positive, got {total}')
    return base_lr * max(0.0, 1.0 - step / total) ** power


# ----------------------------------------------------------------------------------------
# Scenes on disk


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


# ----------------------------------------------------------------------------------------
# Portraits (the fine-tuning set)


def _tile_origins(length, size):
    if length <= size:
        return [0]
    origins = list(range(0, length - size, size))
    return origins + [length - size]


def portrait_index(mask_list, scales=SCALES, size=PORTRAIT_SIZE, mirror=True,
                   min_flower_pixels=MIN_FLOWER_PIXELS):
    """Index of the fine-tuning portraits.

    Each image (given by its flower mask at network resolution) is resized by every scale in
    ``scales`` and cut into ``size×size`` tiles covering it (the last tile of a row or column
    is aligned to the border; images smaller than a tile are reflect-padded). Tiles whose mask
    holds more than ``min_flower_pixels`` flower pixels are also listed mirrored horizontally
    and vertically (Section III-A).

    Returns an int64 array (n, 6): image index, scale index, y, x (in the scaled image), flip
    (0 none, 1 horizontal, 2 vertical) and has-flowers (0/1).
    """
    rows = []
    for i, mask in enumerate(mask_list):
        h, w = mask.shape
        integral = cv2.integral(mask.astype(np.uint8))
        for si, s in enumerate(scales):
            hs, ws = max(1, int(round(h * s))), max(1, int(round(w * s)))
            for y in _tile_origins(hs, size):
                for x in _tile_origins(ws, size):
                    y0, x0 = min(h, int(y / s)), min(w, int(x / s))
                    y1, x1 = min(h, int(math.ceil((y + size) / s))), min(w, int(
                        math.ceil((x + size) / s)))
                    n_flower = (integral[y1, x1] - integral[y0, x1] - integral[y1, x0]
                                + integral[y0, x0])
                    has = int(n_flower * s * s > min_flower_pixels)
                    rows.append((i, si, y, x, 0, has))
                    if mirror and has:
                        rows.append((i, si, y, x, 1, has))
                        rows.append((i, si, y, x, 2, has))
    return np.asarray(rows, dtype=np.int64).reshape(-1, 6)


def _reflect_crop(array, y0, x0, h, w):
    """Crop ``array[y0:y0+h, x0:x0+w]``, reflect-padding whatever lies outside."""
    H, W = array.shape[:2]
    cy0, cx0 = max(0, y0), max(0, x0)
    cy1, cx1 = min(H, y0 + h), min(W, x0 + w)
    crop = array[cy0:cy1, cx0:cx1]
    pads = (cy0 - y0, y0 + h - cy1, cx0 - x0, x0 + w - cx1)
    if any(pads):
        border = cv2.BORDER_REFLECT_101 if min(H, W) > 1 else cv2.BORDER_REPLICATE
        crop = cv2.copyMakeBorder(np.ascontiguousarray(crop), *pads, border)
    return crop


def extract_portrait(image, target, scale, y, x, size=PORTRAIT_SIZE, flip=0):
    """Cut the ``size×size`` portrait at ``(y, x)`` of ``image`` resized by ``scale``.

    ``target`` (H×W uint8 labels) is resampled by nearest neighbour. ``flip`` 1 mirrors
    horizontally, 2 vertically. Returns ``(portrait uint8 size×size×3, target size×size)``.
    """
    n = int(round(size / scale))
    y0, x0 = int(round(y / scale)), int(round(x / scale))
    img = _reflect_crop(image, y0, x0, n, n)
    tgt = _reflect_crop(target, y0, x0, n, n)
    if n != size:
        interp = cv2.INTER_AREA if scale < 1.0 else cv2.INTER_LINEAR
        img = cv2.resize(img, (size, size), interpolation=interp)
        tgt = cv2.resize(tgt, (size, size), interpolation=cv2.INTER_NEAREST)
    if flip == 1:
        img, tgt = img[:, ::-1], tgt[:, ::-1]
    elif flip == 2:
        img, tgt = img[::-1], tgt[::-1]
    return np.ascontiguousarray(img), np.ascontiguousarray(tgt)


def random_crop(image, target, rng, size, scales=(0.5, 1.5), center=None):
    """Cut a random ``size×size`` crop at a random scale in the range ``scales``, mirrored.

    The crop covers ``size / scale`` source pixels (reflect-padded past the borders) resized
    to ``size``; ``target`` is resampled by nearest neighbour. ``center`` (y, x), if given,
    is a pixel the crop must contain.
    """
    s = float(rng.uniform(*scales))
    n = max(1, int(round(size / s)))
    h, w = image.shape[:2]
    lo_y, hi_y, lo_x, hi_x = 0, max(0, h - n), 0, max(0, w - n)
    if center is not None:
        cy, cx = int(center[0]), int(center[1])
        lo_y, hi_y = max(lo_y, min(hi_y, cy - n + 1)), max(0, min(hi_y, cy))
        lo_x, hi_x = max(lo_x, min(hi_x, cx - n + 1)), max(0, min(hi_x, cx))
    y0 = int(rng.integers(lo_y, hi_y + 1))
    x0 = int(rng.integers(lo_x, hi_x + 1))
    img = _reflect_crop(image, y0, x0, n, n)
    tgt = _reflect_crop(target, y0, x0, n, n)
    if n != size:
        interp = cv2.INTER_AREA if n > size else cv2.INTER_LINEAR
        img = cv2.resize(img, (size, size), interpolation=interp)
        tgt = cv2.resize(tgt, (size, size), interpolation=cv2.INTER_NEAREST)
    if rng.random() < 0.5:
        img, tgt = img[:, ::-1], tgt[:, ::-1]
    if rng.random() < 0.5:
        img, tgt = img[::-1], tgt[::-1]
    return np.ascontiguousarray(img), np.ascontiguousarray(tgt)


# ----------------------------------------------------------------------------------------
# Augmentation


def augment_photometric(image, flower_mask, rng):
    """Random photometric changes of a uint8 RGB portrait (labels unchanged).

    Flower tint (pink/cream, often darker, inside ``flower_mask``), overcast look (colour
    washed out, contrast compressed), hue shift, saturation, brightness, contrast, gamma,
    white balance, Gaussian or motion blur, sensor noise and JPEG.

    The AppleA training scenes hold bright white flowers in sunlight; the tint and the
    overcast look show the network pink and dimmer flowers under a grey sky (Table 3 puts the
    peach blossoms at V 50 %, S 21 %) without training on any other species' scenes.
    """
    img = image.astype(np.float32) * (1.0 / 255.0)
    if flower_mask is not None and rng.random() < 0.5 and flower_mask.any():
        tint = np.array([1.0, rng.uniform(0.55, 0.95), rng.uniform(0.65, 1.0)], np.float32)
        if rng.random() < 0.3:  # cream / yellowish white instead of pink
            tint = np.array([1.0, rng.uniform(0.9, 1.0), rng.uniform(0.6, 0.9)], np.float32)
        if rng.random() < 0.5:  # dimmer petals (shade, overcast light, darker cultivars)
            tint *= rng.uniform(0.55, 1.0)
        alpha = cv2.GaussianBlur(flower_mask.astype(np.float32), (5, 5), 1.0)[..., None]
        alpha *= rng.uniform(0.4, 1.0)
        img = img * (1.0 - alpha + alpha * tint)
    if rng.random() < 0.3:  # overcast: washed-out colours, compressed contrast, lifted blacks
        grey = img.mean(axis=2, keepdims=True)
        img = grey + (img - grey) * rng.uniform(0.15, 0.6)
        lift = rng.uniform(0.0, 0.15)
        img = lift + (1.0 - lift) * img
    if rng.random() < 0.8:
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)  # H in degrees for float images
        hsv[..., 0] = (hsv[..., 0] + rng.uniform(-12.0, 12.0)) % 360.0
        hsv[..., 1] = np.clip(hsv[..., 1] * rng.uniform(0.6, 1.4), 0.0, 1.0)
        img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    img = img * rng.uniform(0.9, 1.1, size=3).astype(np.float32)       # white balance
    mean = img.mean()
    img = (img - mean) * rng.uniform(0.7, 1.3) + mean                  # contrast
    img = img * rng.uniform(0.65, 1.35)                                # brightness
    img = np.clip(img, 0.0, 1.0) ** rng.uniform(0.75, 1.35)            # gamma
    r = rng.random()
    if r < 0.25:
        sigma = rng.uniform(0.4, 1.6)
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    elif r < 0.35:
        k = int(rng.integers(3, 8))
        kernel = np.zeros((k, k), np.float32)
        kernel[k // 2] = 1.0 / k
        rot = cv2.getRotationMatrix2D(((k - 1) / 2, (k - 1) / 2), rng.uniform(0, 180), 1.0)
        kernel = cv2.warpAffine(kernel, rot, (k, k))
        img = cv2.filter2D(img, -1, kernel / max(kernel.sum(), 1e-6))
    if rng.random() < 0.5:
        img = img + rng.normal(0.0, rng.uniform(0.004, 0.03), img.shape).astype(np.float32)
    out = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < 0.4:
        quality = int(rng.integers(35, 96))
        ok, buf = cv2.imencode('.jpg', out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1]
    return np.ascontiguousarray(out)


# ----------------------------------------------------------------------------------------
# Model set-up


def set_trainable(model, freeze_blocks):
    """Freeze the stem and blocks ``< freeze_blocks``; return the trainable parameters."""
    enc = model.encoder
    frozen = [enc._conv_stem, enc._bn0] + list(enc._blocks[:freeze_blocks])
    for module in frozen:
        for p in module.parameters():
            p.requires_grad_(False)
    return [p for p in model.parameters() if p.requires_grad]


def train_mode(model):
    """Training mode with the encoder's batch-norm statistics fixed (ImageNet statistics)."""
    model.train()
    for m in model.encoder.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.eval()
    return model


def make_optimizer(model, lr, weight_decay, encoder_lr_factor=1.0, freeze_blocks=3,
                   classifier_lr_factor=1.0):
    """Return AdamW over the trainable parameters in three groups with LR factors.

    Encoder (``encoder_lr_factor``), ASPP/decoder (1), final 1×1 classifier
    (``classifier_lr_factor``; DeepLab's Caffe models train their classifier at 10×).
    """
    set_trainable(model, freeze_blocks)
    enc = [p for p in model.encoder.parameters() if p.requires_grad]
    cls = [p for p in model.classifier.parameters() if p.requires_grad]
    taken = {id(p) for p in enc + cls}
    head = [p for p in model.parameters() if p.requires_grad and id(p) not in taken]
    groups = [{'params': enc, 'lr_factor': encoder_lr_factor},
              {'params': head, 'lr_factor': 1.0},
              {'params': cls, 'lr_factor': classifier_lr_factor}]
    return torch.optim.AdamW(groups, lr=lr, weight_decay=weight_decay)


def _set_lr(opt, lr):
    for g in opt.param_groups:
        g['lr'] = lr * g.get('lr_factor', 1.0)


def to_batch(images, targets):
    """Stack uint8 portraits and integer targets into normalised input and int64 tensors."""
    x = net_mod.normalise_batch(np.stack(images))
    y = torch.from_numpy(np.stack(targets).astype(np.int64))
    return x, y


# ----------------------------------------------------------------------------------------
# The training loop with checkpoints


class Logger:
    """Append lines to a log file (and print them) and JSON records to a metrics file."""

    def __init__(self, folder, echo=True):
        self.folder = pathlib.Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.echo = echo

    def line(self, text):
        stamp = time.strftime('%H:%M:%S')
        with open(self.folder / 'train.log', 'a') as f:
            f.write(f'{stamp} {text}\n')
        if self.echo:
            print(f'{stamp} {text}', flush=True)

    def record(self, **values):
        values.setdefault('time', time.time())
        with open(self.folder / 'metrics.jsonl', 'a') as f:
            f.write(json.dumps(values) + '\n')


def run_phase(name, model, opt, batch_fn, steps, base_lr, ckpt_path, logger, power=0.9,
              checkpoint_every=50, resume=True, stop_at=None, on_step=None, progress=True,
              class_weights=None, deadline=None):
    """Train ``model`` for ``steps`` optimiser steps with the polynomial LR schedule.

    ``batch_fn(step)`` returns ``(x, y)`` for that step (deterministic per step, so a resumed
    run sees the same data). Checkpoints (model, optimiser, step, losses) go to ``ckpt_path``
    every ``checkpoint_every`` steps; ``resume`` continues from it. ``stop_at`` ends early
    (the schedule still runs to ``steps``). ``on_step(step, model)`` is called after each step
    (1-based). ``deadline`` (a ``time.time()`` value) stops the phase after the step that
    passes it (``model.stopped_early`` is then the step). Returns the list of per-step losses.
    """
    from tqdm import tqdm
    ckpt_path = pathlib.Path(ckpt_path)
    start, losses, elapsed = 0, [], 0.0
    if resume and ckpt_path.is_file():
        ckpt = torch.load(ckpt_path, map_location='cpu', weights_only=True)
        if ckpt.get('phase') != name or ckpt.get('steps') != steps:
            raise ValueError(f'resume: {ckpt_path} is for phase {ckpt.get("phase")} with '
                             f'{ckpt.get("steps")} steps, not {name} with {steps}')
        model.load_state_dict(ckpt['model'])
        opt.load_state_dict(ckpt['optimizer'])
        start, losses, elapsed = int(ckpt['step']), list(ckpt['losses']), ckpt['elapsed']
        logger.line(f'{name}: resumed at step {start}/{steps}')
    end = steps if stop_at is None else min(steps, stop_at)

    def save(step):
        tmp = ckpt_path.with_name(ckpt_path.name + '.tmp')
        torch.save({'phase': name, 'steps': steps, 'step': step, 'model': model.state_dict(),
                    'optimizer': opt.state_dict(), 'losses': losses, 'elapsed': elapsed}, tmp)
        os.replace(tmp, ckpt_path)

    weight = None if class_weights is None else torch.tensor(class_weights, dtype=torch.float32)
    bar = tqdm(total=end, initial=start, desc=name, disable=not progress, dynamic_ncols=True)
    model.stopped_early = None
    t_last = time.time()
    for step in range(start, end):
        train_mode(model)
        lr = poly_lr(base_lr, step, steps, power)
        _set_lr(opt, lr)
        x, y = batch_fn(step)
        logits = model(x)
        loss = F.cross_entropy(logits, y, weight=weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        now = time.time()
        elapsed += now - t_last
        t_last = now
        bar.update()
        if (step + 1) % 10 == 0:
            recent = float(np.mean(losses[-10:]))
            bar.set_postfix(loss=f'{recent:.4f}', lr=f'{lr:.2e}')
            logger.record(phase=name, step=step + 1, loss=recent, lr=lr, elapsed=elapsed)
        if (step + 1) % 50 == 0:
            logger.line(f'{name}: step {step + 1}/{steps} loss(50) '
                        f'{np.mean(losses[-50:]):.4f} lr {lr:.2e} elapsed {elapsed:.0f}s')
        if (step + 1) % checkpoint_every == 0 or step + 1 == end:
            save(step + 1)
        if on_step is not None:
            on_step(step + 1, model)
        if deadline is not None and time.time() > deadline and step + 1 < end:
            save(step + 1)
            model.stopped_early = step + 1
            logger.line(f'{name}: deadline reached, stopped at step {step + 1}/{steps}')
            break
    bar.close()
    model.phase_elapsed = elapsed
    return losses


# ----------------------------------------------------------------------------------------
# Evaluation (sanity metric)


def score_image(model, image, size=PORTRAIT_SIZE, overlap=0.10, batch_size=8):
    """Foreground probability H×W (softmax of m_F vs m_B) of an image at network resolution."""
    scorer = net_mod.TorchPortraitScorer(model, batch_size=batch_size,
                                         num_threads=torch.get_num_threads())
    portraits, layout = split_portraits(image, size, overlap)
    scores = fuse_portraits(scorer(portraits), layout)
    return 1.0 / (1.0 + np.exp(np.clip(scores[0] - scores[1], -60, 60)))


def pixel_f1(pred, truth):
    """Return pixel F1 (and precision, recall) of boolean masks as a dict of fractions."""
    tp = int(np.count_nonzero(pred & truth))
    fp = int(np.count_nonzero(pred & ~truth))
    fn = int(np.count_nonzero(~pred & truth))
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 1.0
    return {'f1': f1, 'precision': precision, 'recall': recall, 'tp': tp, 'fp': fp, 'fn': fn}


def evaluate_sets(model, val_sets, thresholds=(0.3, 0.5)):
    """Pixel F1 of thresholded foreground scores, summed over each set's scenes.

    ``val_sets`` maps a name to a list of scene folders. Returns
    ``{name: {threshold: {f1, precision, recall}}}``.
    """
    was_training = model.training
    model.eval()
    out = {}
    for name, folders in val_sets.items():
        sums = {t: np.zeros(3, np.int64) for t in thresholds}
        for folder in folders:
            image, _, truth = read_scene(folder)
            fg = score_image(model, image)
            for t in thresholds:
                s = pixel_f1(fg > t, truth)
                sums[t] += (s['tp'], s['fp'], s['fn'])
        out[name] = {}
        for t in thresholds:
            tp, fp, fn = (int(v) for v in sums[t])
            out[name][str(t)] = {
                'f1': 2 * tp / max(1, 2 * tp + fp + fn),
                'precision': tp / max(1, tp + fp), 'recall': tp / max(1, tp + fn)}
    model.train(was_training)
    return out


# ----------------------------------------------------------------------------------------
# Data feeding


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


def _step_rng(seed, phase_id, step):
    return np.random.default_rng([int(seed), int(phase_id), int(step)])


def pretrain_batches(bank, batch_size, crop, seed, augment=True, flower_class=5,
                     flower_crop_fraction=0.5):
    """``batch_fn`` for pretraining: random multi-scale crops with multi-class labels.

    A ``flower_crop_fraction`` of the crops is centred on a random flower/bud pixel (flowers
    cover ~1 % of a scene), the rest anywhere.
    """
    flower_pixels = [np.flatnonzero(f) for f in bank.flowers]

    def batch_fn(step):
        rng = _step_rng(seed, 1, step)
        images, targets = [], []
        for _ in range(batch_size):
            i = int(rng.integers(0, len(bank)))
            center = None
            if len(flower_pixels[i]) and rng.random() < flower_crop_fraction:
                k = flower_pixels[i][int(rng.integers(0, len(flower_pixels[i])))]
                center = divmod(int(k), bank.flowers[i].shape[1])
            img, tgt = random_crop(bank.images[i], bank.labels[i], rng, crop, center=center)
            if augment:
                img = augment_photometric(img, tgt == flower_class, rng)
            images.append(img)
            targets.append(tgt)
        return to_batch(images, targets)
    return batch_fn


def portrait_batches(bank, index, batch_size, seed, augment=True, scales=SCALES,
                     size=PORTRAIT_SIZE, phase_id=2):
    """``batch_fn`` for fine-tuning: the portrait ``index`` in shuffled epochs (per seed)."""
    n = len(index)
    if n == 0:
        raise ValueError('index: no portraits to train on')
    perms = {}

    def order(epoch):
        if epoch not in perms:
            perms.clear()
            perms[epoch] = np.random.default_rng([int(seed), phase_id, 7, epoch]).permutation(n)
        return perms[epoch]

    def batch_fn(step):
        rng = _step_rng(seed, phase_id, step)
        images, targets = [], []
        for b in range(batch_size):
            k = step * batch_size + b
            i, si, y, x, flip, _ = index[order(k // n)[k % n]]
            img, tgt = extract_portrait(bank.images[i], bank.flowers[i], scales[si], y, x,
                                        size, flip)
            if augment:
                img = augment_photometric(img, tgt > 0, rng)
            images.append(img)
            targets.append(tgt)
        return to_batch(images, targets)
    return batch_fn


# ----------------------------------------------------------------------------------------
# The full recipe


def _scene_jobs(cfg, root):
    from flower_seg_ros.core.synthetic import usda_mask_paths
    shape = tuple(cfg.scene_shape)
    masks = usda_mask_paths(cfg.usda_masks) if cfg.usda_masks else usda_mask_paths()
    masks = sorted(masks)[:cfg.finetune_scenes]
    if len(masks) < cfg.finetune_scenes:
        raise ValueError(f'finetune_scenes: {cfg.finetune_scenes} requested, only '
                         f'{len(masks)} USDA masks found')
    seed = cfg.seed * 1000
    pre = [('AppleA', PRETRAIN_SEED_BASE + seed + i, shape, None,
            root / 'pretrain' / f'{i:04d}') for i in range(cfg.pretrain_scenes)]
    fine = [('AppleA', FINETUNE_SEED_BASE + seed + i, shape, str(m),
             root / 'finetune' / f'{i:04d}_{pathlib.Path(m).stem}') for i, m in enumerate(masks)]
    val = {}
    for species in ('AppleA', 'Peach'):
        val[species] = [(species, VAL_SEED_BASE + seed + 100 * len(val) + i,
                         tuple(cfg.val_shape) if cfg.val_shape else scene_net_shape(species),
                         None, root / 'val' / f'{species}_{i:02d}')
                        for i in range(cfg.val_scenes)]
    return pre, fine, val


def fresh_head(model, seed):
    """Copy of ``model`` (two classes) with the classifier re-initialised (no surgery)."""
    new = net_mod.FlowerNet(num_classes=2, **model.arch)
    new.load_state_dict(model.state_dict())
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        fan_in = new.classifier.weight.shape[1]
        bound = 1.0 / math.sqrt(fan_in)
        new.classifier.weight.uniform_(-bound, bound, generator=gen)
        new.classifier.bias.uniform_(-bound, bound, generator=gen)
    return new


def run_recipe(cfg, resume=True, final_path=None, logger=None):
    """Run (or resume) pretraining, surgery, fine-tuning and the surgery-vs-fresh comparison.

    Writes into ``cfg.out_dir``: scene caches, checkpoints, ``pretrain.pt`` (7 classes),
    ``flower_net.pt`` (the two-branch result, also copied to ``final_path`` if given),
    ``report.json`` with losses, timings and sanity F1s. Returns the report dict.
    """
    out = pathlib.Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    logger = logger or Logger(out, echo=not cfg.progress)
    threads = cfg.threads or net_mod.default_num_threads()
    torch.set_num_threads(threads)
    cv2.setNumThreads(1)
    torch.manual_seed(cfg.seed)
    from flower_seg_ros.core.synthetic import SCENE_CLASSES
    report_path = out / 'report.json'
    report = json.loads(report_path.read_text()) if resume and report_path.is_file() else {}
    report['config'] = {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in asdict(cfg).items()}
    report.setdefault('timings', {})

    def save_report():
        report_path.write_text(json.dumps(report, indent=1))

    t0 = time.time()
    pre_jobs, fine_jobs, val_jobs = _scene_jobs(cfg, out / 'cache')
    if cfg.init:
        pre_jobs = []
    all_jobs = pre_jobs + fine_jobs + [j for v in val_jobs.values() for j in v]
    logger.line(f'rendering {len(all_jobs)} scenes (cached ones are skipped)')
    render_cache(all_jobs, workers=cfg.render_workers, progress=cfg.progress)
    report['timings'].setdefault('render_s', time.time() - t0)
    val_sets = {k: [pathlib.Path(j[4]) for j in v] for k, v in val_jobs.items()}
    save_report()

    # (a) pretraining on multi-class synthetic scenes (skipped when continuing from cfg.init)
    init_model = None
    if cfg.init:
        init_model = net_mod.load_flower_net(cfg.init)
        if init_model.num_classes != 2:
            raise ValueError(f'init: {cfg.init} has {init_model.num_classes} classes; '
                             'continuing the fine-tuning needs a two-branch network')
        pre_model = None
    else:
        pre_path = out / 'pretrain.pt'
        if pre_path.is_file() and resume:
            pre_model = net_mod.load_flower_net(pre_path)
        else:
            bank = SceneBank([j[4] for j in pre_jobs])
            pre_model = net_mod.build_flower_net(num_classes=len(SCENE_CLASSES),
                                                 class_names=SCENE_CLASSES)
            opt = make_optimizer(pre_model, cfg.pretrain_lr, cfg.weight_decay,
                                 cfg.encoder_lr_factor, cfg.freeze_blocks)
            t = time.time()
            losses = run_phase('pretrain', pre_model, opt,
                               pretrain_batches(bank, cfg.batch_size, cfg.pretrain_crop, cfg.seed,
                                                cfg.augment, SCENE_CLASSES.index('flower')),
                               cfg.pretrain_steps, cfg.pretrain_lr, out / 'pretrain.ckpt', logger,
                               cfg.power, cfg.checkpoint_every, resume, progress=cfg.progress)
            report['pretrain'] = {'losses_every_10': _every(losses, 10),
                                  'first50': float(np.mean(losses[:50])),
                                  'last50': float(np.mean(losses[-50:])),
                                  'elapsed_s': pre_model.phase_elapsed, 'wall_s': time.time() - t}
            net_mod.save_flower_net(pre_model, pre_path, half=False,
                                    training={'phase': 'pretrain', 'steps': cfg.pretrain_steps})
            del bank
            save_report()
        pre_model.eval()
        with torch.no_grad():
            report['pretrain_flower_leaf_activation'] = _mean_activations(pre_model, val_sets)

    # (b) surgery, (c) fine-tuning
    fine_bank = SceneBank([j[4] for j in fine_jobs])
    index = portrait_index(fine_bank.flowers, size=cfg.portrait_size)
    report['finetune_portraits'] = {'total': int(len(index)),
                                    'with_flowers': int(index[:, 5].sum()),
                                    'mirrored': int((index[:, 4] > 0).sum())}
    batch_fn = portrait_batches(fine_bank, index, cfg.batch_size, cfg.seed, cfg.augment,
                                size=cfg.portrait_size)
    final_run = out / 'flower_net.pt'
    compare = report.setdefault('compare', {})
    deadline = cfg.deadline or None
    if not (final_run.is_file() and resume):
        if init_model is not None:
            model = init_model
        else:
            model = net_mod.surgery(pre_model, SURGERY_KEEP)
        opt = make_optimizer(model, cfg.finetune_lr, cfg.weight_decay, 1.0, cfg.freeze_blocks,
                             cfg.classifier_lr_factor)
        evals = report.setdefault('finetune_evals', {})
        steps = _finetune_steps(cfg, out / 'finetune.ckpt', model, batch_fn, val_sets,
                                deadline, logger, resume)
        report['finetune_steps'] = steps

        def on_step(step, m):
            if step == cfg.compare_steps and 'surgery' not in compare:
                compare['surgery'] = {'eval': evaluate_sets(m, val_sets)}
                save_report()
            if step % cfg.eval_every == 0 and str(step) not in evals:
                evals[str(step)] = evaluate_sets(m, val_sets)
                logger.line(f'finetune eval step {step}: {_f1_summary(evals[str(step)])}')
                save_report()
        t = time.time()
        losses = run_phase('finetune', model, opt, batch_fn, steps,
                           cfg.finetune_lr, out / 'finetune.ckpt', logger, cfg.power,
                           cfg.checkpoint_every, resume, on_step=on_step,
                           progress=cfg.progress, deadline=deadline)
        m_steps = min(cfg.compare_steps, len(losses))
        if m_steps and 'surgery' in compare:
            compare['surgery']['losses_every_10'] = _every(losses[:m_steps], 10)
            compare['surgery']['first10'] = float(np.mean(losses[:10]))
            compare['surgery']['last20'] = float(np.mean(losses[max(0, m_steps - 20):m_steps]))
        report['finetune'] = {'losses_every_10': _every(losses, 10),
                              'first50': float(np.mean(losses[:50])),
                              'last50': float(np.mean(losses[-50:])),
                              'steps_done': len(losses), 'stopped_early': model.stopped_early,
                              'elapsed_s': model.phase_elapsed, 'wall_s': time.time() - t}
        training = {'recipe': 'synthetic pretrain (7 classes) -> surgery (leaf, flower) -> '
                              'fine-tune on synthetic AppleA portraits',
                    'pretrain_steps': cfg.pretrain_steps, 'finetune_steps': steps,
                    'finetune_steps_done': len(losses),
                    'batch_size': cfg.batch_size, 'seed': cfg.seed,
                    'finetune_portraits': report['finetune_portraits'],
                    'optimizer': 'AdamW', 'lr': f'{cfg.finetune_lr}*(1-i/N)^{cfg.power}',
                    'date': time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}
        if init_model is not None:
            training['recipe'] = 'continued fine-tuning on synthetic AppleA portraits'
            training['continued_from'] = {'path': str(cfg.init),
                                          'training': init_model.training_info}
            training.pop('pretrain_steps')
        net_mod.save_flower_net(model, final_run, training=training)
        save_report()
    model = net_mod.load_flower_net(final_run)
    report['final_eval'] = evaluate_sets(model, val_sets)
    logger.line(f'final eval: {_f1_summary(report["final_eval"])}')
    save_report()

    # surgery vs fresh two-class head, same data and schedule, compare_steps steps
    steps = int(report.get('finetune_steps', cfg.finetune_steps))
    late = deadline is not None and time.time() > deadline
    if late and 'fresh' not in compare:
        compare['skipped'] = 'deadline reached before the fresh-head comparison'
        logger.line('fresh-head comparison skipped: deadline reached')
    if pre_model is not None and cfg.compare_steps > 0 and 'fresh' not in compare \
            and not late and 'surgery' in compare:
        fresh = fresh_head(net_mod.surgery(pre_model, SURGERY_KEEP), cfg.seed)
        opt = make_optimizer(fresh, cfg.finetune_lr, cfg.weight_decay, 1.0, cfg.freeze_blocks,
                             cfg.classifier_lr_factor)
        losses = run_phase('fresh-head', fresh, opt, batch_fn, steps,
                           cfg.finetune_lr, out / 'fresh.ckpt', logger, cfg.power,
                           cfg.checkpoint_every, resume, stop_at=cfg.compare_steps,
                           progress=cfg.progress)
        compare['fresh'] = {'losses_every_10': _every(losses, 10),
                            'first10': float(np.mean(losses[:10])),
                            'last20': float(np.mean(losses[-20:])),
                            'eval': evaluate_sets(fresh, val_sets)}
        compare['steps'] = cfg.compare_steps
        save_report()
    report['timings']['total_s'] = report['timings'].get('total_s', 0.0) + time.time() - t0
    save_report()
    if final_path is not None:
        final_path = pathlib.Path(final_path)
        final_path.parent.mkdir(parents=True, exist_ok=True)
        final_path.write_bytes(final_run.read_bytes())
        logger.line(f'installed {final_path} ({final_path.stat().st_size / 1e6:.1f} MB)')
    return report


def _finetune_steps(cfg, ckpt_path, model, batch_fn, val_sets, deadline, logger, resume):
    """Fine-tuning schedule length N: the configured one, or what fits before ``deadline``.

    With a deadline, six probe steps on a copy of ``model`` time one step (the median of the
    last three: the first steps are 2-3x slower while torch warms up); N is chosen so
    that fine-tuning, the fresh-head comparison and the evaluations end before the deadline
    (at least 100 steps, at most ``cfg.finetune_steps``). A resumed run keeps its N.
    """
    ckpt_path = pathlib.Path(ckpt_path)
    if resume and ckpt_path.is_file():
        return int(torch.load(ckpt_path, map_location='cpu', weights_only=True)['steps'])
    if deadline is None:
        return cfg.finetune_steps
    import copy
    probe = copy.deepcopy(model)
    opt = make_optimizer(probe, cfg.finetune_lr, cfg.weight_decay, 1.0, cfg.freeze_blocks)
    times = []
    for step in range(6):
        t = time.time()
        train_mode(probe)
        x, y = batch_fn(step)
        loss = F.cross_entropy(probe(x), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        times.append(time.time() - t)
    del probe, opt
    t_step = float(np.median(times[3:])) * 1.1
    n_val = sum(len(v) for v in val_sets.values())
    # one evaluation scores ~15 portraits per scene; inference ≈ 1/2.5 of a training step
    per_eval = n_val * 15 * t_step / cfg.batch_size / 2.5
    compare_steps = 0 if cfg.init else cfg.compare_steps  # a continued run has no comparison
    left = deadline - time.time() - compare_steps * t_step - 3 * per_eval - 60.0
    steps = left / (t_step + per_eval / cfg.eval_every)
    steps = int(max(min(100, cfg.finetune_steps), min(cfg.finetune_steps, steps)))
    logger.line(f'finetune: {t_step:.2f} s/step measured, {left / 60:.1f} min left for '
                f'fine-tuning -> N = {steps} steps')
    return steps


def _every(values, k):
    return [round(float(np.mean(values[i:i + k])), 5) for i in range(0, len(values), k)]


def _f1_summary(evals):
    return ', '.join(f'{name} F1@{t} {v["f1"]:.3f}' for name, ts in evals.items()
                     for t, v in ts.items())


def _mean_activations(model, val_sets):
    """Mean logit of each class of ``model`` over the first AppleA validation scene."""
    folders = val_sets.get('AppleA') or next(iter(val_sets.values()))
    image, _, _ = read_scene(folders[0])
    x = net_mod.normalise_batch(image[None, :PORTRAIT_SIZE, :PORTRAIT_SIZE])
    logits = model(x)[0]
    return {name: float(logits[i].mean()) for i, name in enumerate(model.class_names)}


# ----------------------------------------------------------------------------------------
# Fine-tuning on a user's labelled photographs


def default_scale_for(shape):
    """Network scale for an image shape: 0.25 for AppleA-sized photos, else 0.5 (GoPro)."""
    return 0.25 if max(shape[:2]) >= 4000 else 0.5


def load_real_bank(samples, scale=None, progress=True):
    """Load labelled samples (``datasets.Sample``) resized to network resolution."""
    from tqdm import tqdm

    from flower_seg_ros.core.datasets import load_image, load_mask
    from flower_seg_ros.core.portraits import resize_image
    images, masks = [], []
    for sample in tqdm(samples, desc='load', disable=not progress, dynamic_ncols=True):
        if sample.mask_path is None:
            raise ValueError(f'data: {sample.image_path} has no mask')
        image = load_image(sample.image_path)
        mask = load_mask(sample.mask_path, shape=image.shape[:2])
        s = scale if scale is not None else default_scale_for(image.shape)
        image = resize_image(image, s)
        mask = cv2.resize(mask.astype(np.uint8), (image.shape[1], image.shape[0]),
                          interpolation=cv2.INTER_NEAREST)
        images.append(image)
        masks.append(mask)
    return SceneBank.from_arrays(images, masks)


def finetune_real(samples, out_dir, init=None, steps=500, batch_size=8, lr=1e-4, power=0.9,
                  seed=0, scale=None, augment=True, freeze_blocks=3, checkpoint_every=50,
                  resume=True, progress=True, final_path=None, weight_decay=1e-4,
                  classifier_lr_factor=10.0):
    """Fine-tune a two-branch network (``init``: a weights file, default the shipped one).

    Uses the portrait recipe (five scales, mirrored flower portraits, polynomial LR) on the
    given labelled samples. Returns a report dict; the result is ``out_dir/flower_net.pt``.
    """
    steps = check_int(steps, 'steps', 1)
    batch_size = check_int(batch_size, 'batch_size', 1)
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    logger = Logger(out, echo=not progress)
    torch.manual_seed(seed)
    model = net_mod.load_flower_net(init)
    bank = load_real_bank(samples, scale, progress)
    index = portrait_index(bank.flowers)
    opt = make_optimizer(model, lr, weight_decay, 1.0, freeze_blocks, classifier_lr_factor)
    t = time.time()
    losses = run_phase('finetune-real', model, opt,
                       portrait_batches(bank, index, batch_size, seed, augment),
                       steps, lr, out / 'finetune_real.ckpt', logger, power, checkpoint_every,
                       resume, progress=progress)
    result = out / 'flower_net.pt'
    info = dict(getattr(model, 'training_info', {}) or {})
    info['real_finetune'] = {'images': len(samples), 'steps': steps, 'batch_size': batch_size,
                             'portraits': int(len(index)), 'seed': seed,
                             'date': time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}
    net_mod.save_flower_net(model, result, training=info)
    if final_path is not None:
        pathlib.Path(final_path).write_bytes(result.read_bytes())
    report = {'images': len(samples), 'portraits': int(len(index)), 'steps': steps,
              'first10': float(np.mean(losses[:10])), 'last10': float(np.mean(losses[-10:])),
              'wall_s': time.time() - t, 'weights': str(result)}
    (out / 'report_real.json').write_text(json.dumps(report, indent=1))
    return report
