"""braindecode's EEGNet computed spatial filter first: the same function and gradients, a fraction of the work.

EEGNet's first block is a temporal convolution of every channel with ``F1`` kernels, a batch norm of the
``(batch, F1, n_chans, n_times)`` maps, and a depthwise spatial filter (``D`` per kernel) that sums the channels.
The temporal kernel is the same for every channel, so the convolution commutes with the channel sum, and batch
norm is one affine map per kernel: with ``s_j = w_jᵀ x`` (spatial filter ``j`` of kernel ``f``),

    z_j = a_f · (k_f ⋆ s_j  −  μ_f Σ_c w_jc) + β_f Σ_c w_jc,     a_f = γ_f / sqrt(σ_f² + eps),

where ``μ_f`` and ``σ_f²`` are the batch norm's statistics of ``k_f ⋆ x`` over batch, channels and time. Both are
quadratic forms of the kernel, ``μ_f = k_fᵀ m / N`` and ``E[(k_f ⋆ x)²] = k_fᵀ G k_f / N``, with ``m`` and the
lagged Gram matrix ``G`` (``n_taps × n_taps``) computed once per batch from the input alone. So the
``F1 × n_chans`` temporal maps (12 MB for a batch of 128 windows of 60 × 50) are never formed: on one CPU thread
an EEGNet training step of that batch falls from ~110 ms to ~15 ms. Training mode updates the running statistics
exactly as :class:`torch.nn.BatchNorm2d` does (momentum, unbiased variance, ``num_batches_tracked``); eval mode
uses them. Autograd differentiates the whole expression, the statistics included, so gradients are the network's
own; only float32 rounding differs (tests/pipelines/test_eegnet_spatial_first.py).

:func:`spatial_first` wraps a braindecode ``EEGNet`` whose first block has the stock layout and returns any other
network unchanged. The wrapper shares the network's parameters and buffers; the network itself is what is saved.
"""

from __future__ import annotations

import torch

#: The children of braindecode's EEGNet (a ``torch.nn.Sequential``) that the factored first block replaces.
FIRST_BLOCK = ("ensuredims", "dimshuffle", "conv_temporal", "bnorm_temporal", "conv_spatial")


def _factorable(net: torch.nn.Module) -> bool:
    """True when `net` is a Sequential whose first children are EEGNet's first block in the stock layout."""
    names = [name for name, _ in net.named_children()]
    if not isinstance(net, torch.nn.Sequential) or tuple(names[:len(FIRST_BLOCK)]) != FIRST_BLOCK:
        return False
    temporal, bnorm, spatial = net.conv_temporal, net.bnorm_temporal, net.conv_spatial
    # the stock forward passes (a subclass may compute something else) and no hooks (they would not fire)
    stock = (type(temporal).forward is torch.nn.Conv2d.forward and type(spatial).forward is torch.nn.Conv2d.forward
             and type(bnorm).forward is torch.nn.BatchNorm2d.forward
             and not any(m._forward_hooks or m._forward_pre_hooks for m in (temporal, bnorm, spatial)))
    return (stock and bnorm.affine and bnorm.track_running_stats
            and bnorm.momentum is not None
            and temporal.in_channels == 1 and temporal.groups == 1 and temporal.bias is None
            and temporal.kernel_size[0] == 1 and temporal.stride == (1, 1) and temporal.dilation == (1, 1)
            and temporal.padding_mode == "zeros" and isinstance(temporal.padding, tuple)
            and temporal.padding[0] == 0
            and spatial.groups == temporal.out_channels == spatial.in_channels and spatial.bias is None
            and spatial.kernel_size[1] == 1 and spatial.stride == (1, 1) and spatial.padding == (0, 0)
            and spatial.dilation == (1, 1))


def spatial_first(net: torch.nn.Module) -> torch.nn.Module:
    """`net` computed by :class:`SpatialFirstEEGNet` when it is an EEGNet of the stock layout, else `net`."""
    return SpatialFirstEEGNet(net) if _factorable(net) else net


class SpatialFirstEEGNet(torch.nn.Module):
    """The forward pass of a braindecode ``EEGNet`` with its first block factored (see the module notes).

    Parameters
    ----------
    net : braindecode.models.EEGNet
        The network; its parameters and buffers are used (and, in training mode, updated) in place.
    """

    def __init__(self, net: torch.nn.Module):
        super().__init__()
        if not _factorable(net):
            raise ValueError("net: expected a braindecode EEGNet with the stock first block "
                             f"({', '.join(FIRST_BLOCK)}), got {type(net).__name__}")
        self.net = net
        self._rest = [child for name, child in net.named_children() if name not in FIRST_BLOCK]
        self._bands = {}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits of `x`, shape (batch, n_outputs), for `x` of shape (batch, n_chans, n_times)."""
        z = self._first_block(x)
        for child in self._rest:
            z = child(z)
        return z

    def _first_block(self, x: torch.Tensor) -> torch.Tensor:
        """The batch-normed spatial maps, shape (batch, F1·D, 1, n_times_out), as conv_spatial returns them."""
        net = self.net
        temporal, bnorm = net.conv_temporal, net.bnorm_temporal
        if x.ndim == 4 and x.shape[-1] == 1:  # braindecode's Ensure4d input
            x = x[..., 0]
        n_batch, n_chans, n_times = x.shape
        kernels = temporal.weight[:, 0, 0, :]  # (F1, n_taps)
        n_kernels, n_taps = kernels.shape
        pad = temporal.padding[1]
        spatial = net.conv_spatial.weight[:, 0, :, 0]  # (F1·D, n_chans), max-norm parametrisation applied
        depth = spatial.shape[0] // n_kernels
        n_out = n_times + 2 * pad - n_taps + 1
        # channels lead (one copy of the input), so the spatial filters are one matrix product whose gradient is
        # another, and their output comes out grouped by kernel: (F1, D·batch, n_times) as a view
        s = (spatial @ x.transpose(0, 1).reshape(n_chans, -1)).view(n_kernels, -1, n_times)
        # the zero-padded convolution as one banded (n_times, n_out) matrix per kernel: a batched product is
        # several times faster on the CPU than a depthwise convolution of these sizes
        taps, band = self._band(n_times, pad, n_taps, n_out, kernels)
        toeplitz = kernels[:, taps] * band  # (F1, n_times, n_out)
        u = torch.matmul(s, toeplitz).view(n_kernels * depth, n_batch, n_out)
        if bnorm.training:
            mean, var = self._kernel_statistics(x, kernels, pad, n_out)
            with torch.no_grad():
                n = n_batch * n_chans * n_out
                bnorm.num_batches_tracked.add_(1)
                bnorm.running_mean.mul_(1 - bnorm.momentum).add_(mean.detach(), alpha=bnorm.momentum)
                bnorm.running_var.mul_(1 - bnorm.momentum).add_(var.detach() * (n / max(n - 1, 1)),
                                                                alpha=bnorm.momentum)
        else:
            mean, var = bnorm.running_mean, bnorm.running_var
        gain = (bnorm.weight / torch.sqrt(var + bnorm.eps)).repeat_interleave(depth)  # a_f per spatial filter
        shift = (bnorm.bias - gain[::depth] * mean).repeat_interleave(depth)
        total = spatial.sum(dim=1)  # Σ_c w_jc
        z = gain[:, None, None] * u + (shift * total)[:, None, None]
        return z.transpose(0, 1).contiguous().unsqueeze(2)

    def _band(self, n_times: int, pad: int, n_taps: int, n_out: int, kernels) -> tuple[torch.Tensor, torch.Tensor]:
        """Tap index and band mask of the banded convolution matrix, (n_times, n_out) each, cached per shape, device
        and dtype; built outside inference mode, so a wrapper that scored first can still train."""
        key = (n_times, pad, n_taps, str(kernels.device), kernels.dtype)
        if key not in self._bands:
            with torch.inference_mode(False):
                lag = (torch.arange(n_times, device=kernels.device)[:, None] + pad
                       - torch.arange(n_out, device=kernels.device))
                band = ((lag >= 0) & (lag < n_taps)).to(kernels.dtype)
                self._bands[key] = lag.clamp(0, n_taps - 1), band
        return self._bands[key]

    @staticmethod
    def _kernel_statistics(x, kernels, pad: int, n_out: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Batch mean and biased variance of ``k_f ⋆ x`` over batch, channels and output times, per kernel.

        From the input's column sums ``m`` and lagged Gram matrix ``G`` of the zero-padded time axis (summed in the
        input's dtype, then float64; no gradient: they depend on the input only), as quadratic forms of the kernels
        in float64 (with gradient).
        """
        with torch.no_grad():
            rows = x.reshape(-1, x.shape[-1])  # (batch·n_chans, n_times)
            n = rows.shape[0] * n_out
            # output time t of tap k reads padded position t + k: windows of n_out positions, as views
            m = torch.nn.functional.pad(rows.sum(dim=0).double(), (pad, pad)).unfold(0, n_out, 1).sum(dim=1)
            gram = torch.nn.functional.pad((rows.T @ rows).double(), (pad, pad, pad, pad))
            # G[k, l] = Σ_t gram[t + k, t + l]: the diagonal of each (n_out × n_out) window of the Gram matrix
            lagged = gram.unfold(0, n_out, 1).unfold(1, n_out, 1).diagonal(dim1=2, dim2=3).sum(dim=-1)
        k64 = kernels.double()
        mean = (k64 @ m) / n
        second = ((k64 @ lagged) * k64).sum(dim=1) / n
        return mean.to(kernels.dtype), (second - mean * mean).to(kernels.dtype)
