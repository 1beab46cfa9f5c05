"""CNN inference for scoring: ``torch.inference_mode``, cache-sized batches, the shared thread policy.

skorch's ``predict_proba`` (what braindecode's ``EEGClassifier`` runs) builds a ``Dataset`` and a
``DataLoader``, forwards batches of ``batch_size`` under ``torch.no_grad`` and converts every batch back to
NumPy. Scoring needs none of that: :func:`cnn_predict_proba` wraps the input array without a copy, forwards
cache-sized batches under :func:`torch.inference_mode` (no autograd bookkeeping at all), and runs inside
:func:`~bci_brake.threads.torch_threads`, so server workers keep their one thread while a batch
job uses ``min(2, cores)``. A network on a GPU gets its batches moved there and its softmax brought back;
the thread count then only bounds the host side.
"""

from __future__ import annotations

import numpy as np

from ..threads import torch_threads
from ..validation import ValidationError

#: Windows per forward pass and torch thread. Small batches keep each layer's activations in cache: on one thread
#: and 60 × 100 inputs EEGNet and EEGInceptionERP score ~1.5× faster per window with 32-64 windows than with
#: skorch's 128 or with 256-512; with more threads each one gets its own share, so parallel regions stay large.
BATCH_SIZE = 64


def cnn_predict_proba(module, X: np.ndarray, batch_size: int | None = None,
                      n_threads: int | None = None) -> np.ndarray:
    """Softmax outputs of a classification network for a batch of windows.

    Parameters
    ----------
    module : torch.nn.Module
        Network mapping float32 (batch, n_channels, n_times) to logits (batch, n_classes), on any device;
        put in eval mode here.
    X : ndarray, shape (n_windows, n_channels, n_times)
        Network input (already scaled as the network was trained).
    batch_size : int, optional
        Windows per forward pass (default :data:`BATCH_SIZE` per torch thread).
    n_threads : int, optional
        Torch intra-op threads (default: :func:`~bci_brake.threads.scoring_threads`, capped by
        torch's current setting).

    Returns
    -------
    proba : ndarray, shape (n_windows, n_classes), float64
        Row-wise softmax of the logits, as skorch's ``predict_proba`` with cross-entropy.
    """
    import torch

    X = np.ascontiguousarray(X, dtype=np.float32)
    if not X.flags.writeable:  # torch.from_numpy warns on read-only memory (e.g. a memory-mapped recording)
        X = X.copy()
    if X.ndim != 3 or X.shape[0] == 0:
        raise ValidationError(f"X: expected shape (n_windows >= 1, n_channels, n_times), got {X.shape}")
    if batch_size is not None and int(batch_size) < 1:
        raise ValidationError(f"batch_size: expected a positive integer, got {batch_size}")
    module.eval()
    device = next(module.parameters()).device
    Xt = torch.from_numpy(X)
    parts = []
    with torch_threads(n_threads) as n, torch.inference_mode():
        step = int(batch_size) if batch_size is not None else BATCH_SIZE * n
        if device.type != "cpu" and batch_size is None:
            step = 4096  # a GPU wants large batches; cache sizes are a CPU concern
        for lo in range(0, X.shape[0], step):
            xb = Xt[lo : lo + step].to(device, non_blocking=True)
            parts.append(torch.softmax(module(xb), dim=1).cpu().numpy())
    return np.concatenate(parts).astype(np.float64)
