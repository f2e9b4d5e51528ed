"""The optimisation loop: trainable parameters, AdamW groups, poly LR, checkpointed phases."""

import json
import os
import pathlib
import time

from flower_seg_ros.core import network as net_mod
import numpy as np
from scipy import ndimage
import torch
import torch.nn.functional as F

#: Target value left out of the loss (pixels of a partly labelled photograph nobody marked).
IGNORE = 255

#: Blossoms at least this many pixels across keep weight 1 in the size-balanced loss: about
#: the size the network segments best (blossoms ~40 network px, docs/evaluation.md).
SIZE_BALANCE_DIAMETER = 40.0


def poly_lr(base_lr, step, total, power=0.9):
    """Return the paper's polynomial learning rate ``base_lr·(1 − step/total)^power``."""
    if total <= 0:
        raise ValueError(f'total: must be positive, got {total}')
    return base_lr * max(0.0, 1.0 - step / total) ** power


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


def blossom_size_weights(targets, max_weight, diameter=SIZE_BALANCE_DIAMETER):
    """Per-pixel loss weights that give a small blossom a say by its diameter, not its area.

    Cross-entropy averaged over pixels gives a blossom a say in proportion to its area, so a
    10 px blossom weighs a sixteenth of a 40 px one and the network learns to let small ones
    go. Here every flower pixel (label 1) of a connected blossom of area ``A`` is weighted by
    ``sqrt(A_ref / A)``, ``A_ref`` the area of a disc ``diameter`` px across, clipped to
    ``[1, max_weight]``; every other pixel weighs 1. A blossom under ``diameter`` then weighs
    ``sqrt(A * A_ref)`` in all: a 10 px one a quarter of a 40 px one (at ``max_weight`` 4).
    ``targets`` is a ``(B, H, W)`` integer array or tensor (0 background, 1 flower,
    :data:`IGNORE`); returns float32 weights of the same shape (a tensor for a tensor).
    ``max_weight`` 1 gives all ones.
    """
    if not max_weight >= 1.0:
        raise ValueError(f'max_weight: expected a weight >= 1, got {max_weight}')
    is_tensor = torch.is_tensor(targets)
    y = targets.numpy() if is_tensor else np.asarray(targets)
    if y.ndim != 3:
        raise ValueError(f'targets: expected (B, H, W) labels, got shape {y.shape}')
    weights = np.ones(y.shape, np.float32)
    if max_weight > 1.0:
        reference = np.pi * (diameter / 2.0) ** 2
        for b in range(y.shape[0]):
            labels, n = ndimage.label(y[b] == 1)
            if not n:
                continue
            areas = np.bincount(labels.ravel())[1:].astype(np.float64)
            w = np.clip(np.sqrt(reference / areas), 1.0, max_weight).astype(np.float32)
            flower = labels > 0
            weights[b][flower] = w[labels[flower] - 1]
    return torch.from_numpy(weights) if is_tensor else weights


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
              class_weights=None, deadline=None, small_blossom_weight=1.0):
    """Train ``model`` for ``steps`` optimiser steps with the polynomial LR schedule.

    ``batch_fn(step)`` returns ``(x, y)`` for that step (deterministic per step, so a resumed
    run sees the same data). Checkpoints (model, optimiser, step, losses) go to ``ckpt_path``
    every ``checkpoint_every`` steps; ``resume`` continues from it. ``stop_at`` ends early
    (the schedule still runs to ``steps``). ``on_step(step, model)`` is called after each step
    (1-based), and on resuming once more for the step the checkpoint holds: a run stopped
    between a checkpoint and that step's ``on_step`` (a mining round, an evaluation) would
    otherwise skip it, so ``on_step`` must leave a step it has already done alone.
    ``deadline`` (a ``time.time()`` value) stops the phase after the step that passes it
    (``model.stopped_early`` is then the step). ``small_blossom_weight`` > 1 weighs the
    pixels of small blossoms up to that much (:func:`blossom_size_weights`). Returns the list
    of per-step losses.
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
        if on_step is not None and start:
            on_step(start, model)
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
        if small_blossom_weight != 1.0:     # blossom_size_weights refuses one below 1
            pixel_loss = F.cross_entropy(logits, y, ignore_index=IGNORE, reduction='none')
            w = blossom_size_weights(y, small_blossom_weight) * (y != IGNORE)
            if weight is not None:
                w = w * weight[y.clamp(max=len(weight) - 1)]
            loss = (pixel_loss * w).sum() / w.sum().clamp(min=1e-6)
        else:
            loss = F.cross_entropy(logits, y, weight=weight, ignore_index=IGNORE)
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
