"""Scoring portraits with the flower network: the thread policy, the frozen CPU copy, the scorer.

:class:`TorchPortraitScorer` is the pipeline's network stage (uint8 portraits in, raw
background / flower scores out); on the CPU it scores with a TorchScript copy of the model
frozen and optimised for inference (:func:`freeze_for_cpu`), with torch's threads set by
:func:`default_num_threads`.
"""

import os
import threading
import warnings

from flower_seg_ros.core.network.model import normalise_batch
from flower_seg_ros.core.network.weights import load_flower_net
import numpy as np
import torch


def default_num_threads():
    """Return the torch thread count to use: ``FLOWER_SEG_THREADS`` or the CPUs available."""
    env = os.environ.get('FLOWER_SEG_THREADS')
    if env:
        return max(1, int(env))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


#: Portraits per network call on the CPU with the frozen network: smaller batches keep the
#: activations in cache (the 15 portraits of a 2704x1520 frame took 0.61, 0.62, 0.70 and 0.76 s
#: in batches of 3, 4, 5 and 8 on 2 cores).
CPU_FROZEN_BATCH = 4


def freeze_for_cpu(model, portrait_shape):
    """Return a frozen TorchScript copy of ``model`` optimised for CPU inference.

    The copy is traced on one ImageNet-normalised portrait of ``portrait_shape`` (H, W),
    frozen (weights become constants) and passed through
    :func:`torch.jit.optimize_for_inference`, which folds every batch norm into its
    convolution and runs the convolutions with oneDNN kernels and fused activations. The
    scores differ from ``model``'s only by float32 rounding (the tests bound it). Later
    changes to ``model``'s weights do not reach the copy: freeze a trained model, not one in
    training. Any batch size works; other portrait sizes need their own copy.
    """
    height, width = (int(v) for v in portrait_shape)
    example = torch.zeros((1, 3, height, width), dtype=torch.float32)
    # TorchScript is deprecated in torch 2.13 (pinned) but works; its successor, torch.compile,
    # took 83 s per process on a 2-core CPU and then ran slower than this, so the deprecation
    # warnings are silenced here only.
    with torch.inference_mode(), warnings.catch_warnings():
        warnings.simplefilter('ignore', DeprecationWarning)
        traced = torch.jit.trace(model.eval(), example, check_trace=False)
        frozen = torch.jit.optimize_for_inference(torch.jit.freeze(traced))
        # The first calls of a frozen graph profile and specialise it for their batch size,
        # and oneDNN prepares its kernels per shape: make them here for every batch size the
        # scorer sends (a frame's last batch is smaller), so that no frame pays for them.
        for size in (CPU_FROZEN_BATCH,) + tuple(range(1, CPU_FROZEN_BATCH + 1)):
            frozen(example.expand(size, -1, -1, -1).contiguous())
    return frozen


class TorchPortraitScorer:
    """Callable scoring portraits with a two-branch FlowerNet.

    ``scorer(portraits)`` maps uint8 N×r×r×3 RGB portraits to float32 N×2×r×r raw scores,
    channel 0 = m_B (background), 1 = m_F (flower). Runs under ``torch.inference_mode`` in
    batches of ``batch_size``. On CPU, sets torch's intra-op threads to ``num_threads``
    (default: :func:`default_num_threads`) if torch uses more.

    ``frozen`` (default: on the CPU) scores with :func:`freeze_for_cpu` copies of the model,
    made on the first portraits of each size, in batches of at most
    :data:`CPU_FROZEN_BATCH`: about twice as fast on CPU as the eager model, same scores to
    float32 rounding. The copies hold the weights the model had then, so pass
    ``frozen=False`` for a model that is still being trained. On other devices the eager
    model runs (``frozen`` must be false there).
    """

    def __init__(self, model, device='cpu', batch_size=8, num_threads=None, frozen=None):
        if not isinstance(batch_size, int) or isinstance(batch_size, bool) or batch_size < 1:
            raise ValueError(f'batch_size: must be a positive integer, got {batch_size!r}')
        num_classes = getattr(model, 'num_classes', None)
        if num_classes != 2:
            raise ValueError(f'model: expected a two-branch network, got {num_classes} classes')
        self.device = torch.device(device)
        if frozen is None:
            frozen = self.device.type == 'cpu'
        if frozen and self.device.type != 'cpu':
            raise ValueError(f'frozen: the frozen network runs on the CPU only, not {device}')
        self.model = model.to(self.device).eval()
        self.batch_size = batch_size
        self.frozen = bool(frozen)
        self._frozen_models = {}
        self._freeze_lock = threading.Lock()
        if self.device.type == 'cuda':
            # Portraits are all the same size: let cuDNN pick its fastest kernels once.
            torch.backends.cudnn.benchmark = True
        if self.device.type == 'cpu':
            threads = num_threads if num_threads is not None else default_num_threads()
            if torch.get_num_threads() != threads:
                torch.set_num_threads(int(threads))

    @classmethod
    def from_model_file(cls, path=None, device='cpu', batch_size=8):
        """Load a weights file (default: the shipped one) and wrap it."""
        return cls(load_flower_net(path, device=device), device=device, batch_size=batch_size)

    def __call__(self, portraits):
        if not isinstance(portraits, np.ndarray):
            raise ValueError(f'portraits: expected a numpy array, got {type(portraits).__name__}')
        if portraits.dtype != np.uint8:
            raise ValueError(f'portraits: expected dtype uint8, got {portraits.dtype}')
        if portraits.ndim != 4 or portraits.shape[3] != 3 or min(portraits.shape[1:3]) < 1:
            raise ValueError(f'portraits: expected shape (N, r, r, 3), got {portraits.shape}')
        if self.device.type == 'cpu':
            return self._score_on_host(portraits)
        return self._score_on_device(portraits)

    def _frozen_model(self, portrait_shape):
        """Return the frozen copy for ``portrait_shape``, or None to run the eager model."""
        with self._freeze_lock:
            if not self.frozen:
                return None
            model = self._frozen_models.get(portrait_shape)
            if model is None:
                try:
                    model = freeze_for_cpu(self.model, portrait_shape)
                except Exception as exc:  # noqa: B902 - TorchScript raises many types
                    # A torch without a working TorchScript: score, slower, with the eager
                    # model rather than fail, and say so once.
                    self.frozen = False
                    warnings.warn(f'frozen network unavailable, using the eager model: '
                                  f'{type(exc).__name__}: {exc}', RuntimeWarning)
                    return None
                self._frozen_models[portrait_shape] = model
            return model

    def _score_on_host(self, portraits):
        n, h, w = portraits.shape[:3]
        out = np.empty((n, 2, h, w), dtype=np.float32)
        model, batch = self._frozen_model((h, w)), min(self.batch_size, CPU_FROZEN_BATCH)
        if model is None:
            model, batch = self.model, self.batch_size
        with torch.inference_mode():
            for start in range(0, n, batch):
                x = normalise_batch(portraits[start:start + batch], self.device)
                out[start:start + len(x)] = model(x).float().numpy()
        return out

    def _score_on_device(self, portraits):
        # One upload of the uint8 portraits, the batches queued without waiting, one
        # download at the end: a .cpu() per batch would wait for the device each time and
        # leave it idle while the next batch is prepared. (Runs on the CPU too: the tests.)
        n, h, w = portraits.shape[:3]
        with torch.inference_mode():
            uploaded = torch.from_numpy(np.ascontiguousarray(portraits)).to(self.device)
            scores = torch.empty((n, 2, h, w), dtype=torch.float32, device=self.device)
            for start in range(0, n, self.batch_size):
                x = normalise_batch(uploaded[start:start + self.batch_size], self.device)
                scores[start:start + len(x)] = self.model(x).float()
            return scores.cpu().numpy()
