"""braindecode's EEGNet computed spatial filter first: the same function and gradients, a fraction of the work.

EEGNet's first block is a temporal convolution of every channel with ``F1`` kernels, a batch norm of the
``(batch, F1, n_chans, n_times)`` maps, and a depthwise spatial filter (``D`` per kernel) that sums the channels.
The temporal kernel is the same for every channel, so the convolution commutes with the channel sum, and batch
norm is one affine map per kernel: with ``s_j = w_jᵀ x`` (spatial filter ``j`` of kernel ``f``),

    z_j = a_f · (k_f ⋆ s_j  −  μ_f Σ_c w_jc) + β_f Σ_c w_jc,     a_f = γ_f / sqrt(σ_f² + eps),

where ``μ_f`` and ``σ_f²`` are the batch norm's statistics of ``k_f ⋆ x`` over batch, channels and time. Both are
quadratic forms of the kernel, ``μ_f = k_fᵀ m / N`` and ``E[(k_f ⋆ x)²] = k_fᵀ G k_f / N``, with ``m`` and the
lagged Gram matrix ``G`` (``n_taps × n_taps``) computed once per batch from the input alone. So the
``F1 × n_chans`` temporal maps (12 MB for a batch of 128 windows of 60 × 50) are never formed. Training mode
updates the running statistics exactly as :class:`torch.nn.BatchNorm2d` does (momentum, unbiased variance,
``num_batches_tracked``); eval mode uses them.

The rest of a stock EEGNet stays channel first, ``(F1·D, batch, time)``, where its small layers are cheap
products instead of CPU convolutions and pools of a few dozen samples (:meth:`SpatialFirstEEGNet._rest_as_products`):
batch norms as the network's modules on a view, average pools as means of reshaped time, the depthwise
convolution as banded matrices, the pointwise convolution and the classifier as matrix products; ELU and dropout
are the network's modules, dropout on the stock memory order, so it draws the same masks. A training step of
128 windows of 60 × 30 on one CPU thread: ~110 ms stock, ~7.3 ms with the first block factored, ~5.9 ms with
the rest as products.

Autograd differentiates the whole expression, the statistics included, so gradients are the network's own; only
float32 rounding differs (tests/pipelines/test_eegnet_spatial_first.py). :func:`spatial_first` wraps a braindecode
``EEGNet`` whose first block has the stock layout (the rest is computed by its own modules unless it has the stock
layout too) and returns any other network unchanged. The wrapper shares the network's parameters and buffers; the
network itself is what is saved.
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


#: The children after the first block, in braindecode's order, that :meth:`SpatialFirstEEGNet._rest_as_products`
#: computes for the stock layout (any other layout runs these modules themselves).
REST = ("bnorm_1", "elu_1", "pool_1", "drop_1", "conv_separable_depth", "conv_separable_point", "bnorm_2", "elu_2",
        "pool_2", "drop_2", "final_layer")


def _stock_rest(net: torch.nn.Module) -> bool:
    """True when the children after the first block are EEGNet's in the stock layout, with stock forwards."""
    names = [name for name, _ in net.named_children()]
    if tuple(names[len(FIRST_BLOCK):]) != REST:
        return False
    head = net.final_layer
    if not (isinstance(head, torch.nn.Sequential)
            and [n for n, _ in head.named_children()] == ["conv_classifier", "permute_back", "squeeze"]):
        return False
    modules = [getattr(net, name) for name in REST[:-1]] + [head, *head.children()]
    if any(m._forward_hooks or m._forward_pre_hooks for m in modules):
        return False
    # the products assume element-wise activations, plain dropout and braindecode's head (permute, squeeze)
    if not (all(type(m) is torch.nn.ELU for m in (net.elu_1, net.elu_2))
            and all(type(m) is torch.nn.Dropout for m in (net.drop_1, net.drop_2))
            and getattr(head.permute_back, "pattern", None) == "batch x y z -> batch x z y"
            and type(head.squeeze).__name__ == "SqueezeFinalOutput"
            and getattr(getattr(head.squeeze, "squeeze", None), "pattern", None) == "b c t 1 -> b c t"):
        return False
    bnorms, pools = (net.bnorm_1, net.bnorm_2), (net.pool_1, net.pool_2)
    depthwise, pointwise, classifier = net.conv_separable_depth, net.conv_separable_point, head.conv_classifier
    convs = (depthwise, pointwise, classifier)
    return (all(type(b).forward is torch.nn.BatchNorm2d.forward and b.affine and b.track_running_stats
                and b.momentum is not None for b in bnorms)
            and all(type(m).forward is torch.nn.AvgPool2d.forward and _pair(m.kernel_size)[0] == 1
                    and _pair(m.stride) == _pair(m.kernel_size) and _pair(m.padding) == (0, 0) and not m.ceil_mode
                    and m.divisor_override is None for m in pools)
            and all(type(m).forward is torch.nn.Conv2d.forward and m.kernel_size[0] == 1 and m.stride == (1, 1)
                    and m.dilation == (1, 1) and m.padding_mode == "zeros" and isinstance(m.padding, tuple)
                    and m.padding[0] == 0 for m in convs)
            and depthwise.groups == depthwise.in_channels == depthwise.out_channels == net.bnorm_1.num_features
            and depthwise.bias is None
            and pointwise.kernel_size == (1, 1) and pointwise.groups == 1 and pointwise.bias is None
            and pointwise.padding == (0, 0)
            and classifier.groups == 1 and classifier.padding == (0, 0))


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
        self._stock_rest = _stock_rest(net)
        self._bands = {}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits of `x`, shape (batch, n_outputs), for `x` of shape (batch, n_chans, n_times)."""
        u, gain, shift = self._spatial_maps(x)
        if self._stock_rest:
            return self._rest_as_products(u, gain, shift)
        z = gain[:, None, None] * u + shift[:, None, None]
        z = z.transpose(0, 1).contiguous().unsqueeze(2)  # (batch, F1·D, 1, n_times_out), as conv_spatial returns
        for child in self._rest:
            z = child(z)
        return z

    def _spatial_maps(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The spatial maps before batch norm, shape (F1·D, batch, n_times_out), and the affine map per spatial
        filter, ``gain`` and ``shift`` (F1·D,), that makes them the output of bnorm_temporal then conv_spatial."""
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
            _update_running(bnorm, mean, var, n_batch * n_chans * n_out)
        else:
            mean, var = bnorm.running_mean, bnorm.running_var
        gain = (bnorm.weight / torch.sqrt(var + bnorm.eps)).repeat_interleave(depth)  # a_f per spatial filter
        shift = (bnorm.bias - gain[::depth] * mean).repeat_interleave(depth) * spatial.sum(dim=1)
        return u, gain, shift

    def _rest_as_products(self, u: torch.Tensor, gain: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        """EEGNet after conv_spatial, for the stock layout, on maps kept channel first, (F1·D, batch, time).

        The batch norms are the network's modules on a (1, F1·D, batch·time, 1) view (the same statistics over
        batch and time, the same running-statistics update), the average pools are means of reshaped time, the
        depthwise convolution is one banded matrix per map (a batched product), the pointwise convolution and
        the classifier are matrix products. ELU and dropout are the network's modules; dropout sees its input in
        the stock (batch, F1·D, time) memory order, so it draws the same masks.
        """
        net = self.net
        n_maps, n_batch, _ = u.shape
        z = net.bnorm_1((gain[:, None, None] * u + shift[:, None, None]).view(1, n_maps, -1, 1))
        z = _mean_pool(net.elu_1(z.view(n_maps, n_batch, -1)), net.pool_1)
        z = net.drop_1(z.transpose(0, 1).contiguous()).transpose(0, 1)  # dropout in the stock memory order
        depthwise, pointwise = net.conv_separable_depth, net.conv_separable_point
        kernels = depthwise.weight[:, 0, 0, :]  # (F1·D, n_taps)
        n_in, n_taps, pad = z.shape[-1], kernels.shape[1], depthwise.padding[1]
        taps, band = self._band(n_in, pad, n_taps, n_in + 2 * pad - n_taps + 1, kernels)
        h = torch.matmul(z, kernels[:, taps] * band)  # (F1·D, batch, n_out)
        h = pointwise.weight[:, :, 0, 0] @ h.reshape(n_maps, -1)  # (F2, batch·n_out)
        h = net.bnorm_2(h.view(1, h.shape[0], -1, 1)).view(h.shape[0], n_batch, -1)
        h = _mean_pool(net.elu_2(h), net.pool_2)
        h = net.drop_2(h.transpose(0, 1).contiguous())  # (batch, F2, n_times_2): the stock order
        classifier = net.final_layer.conv_classifier
        if classifier.kernel_size[1] != h.shape[-1]:  # more than one output time: braindecode's own head
            return net.final_layer(h.unsqueeze(2))
        out = h.reshape(n_batch, -1) @ classifier.weight.reshape(classifier.out_channels, -1).T  # input order
        return out if classifier.bias is None else out + classifier.bias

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


def _update_running(bnorm: torch.nn.BatchNorm2d, mean: torch.Tensor, var: torch.Tensor, n: int) -> None:
    """Update `bnorm`'s running statistics from batch `mean` and biased `var` over `n` values, as BatchNorm2d
    does in training mode (momentum, unbiased variance, ``num_batches_tracked``)."""
    with torch.no_grad():
        bnorm.num_batches_tracked.add_(1)
        bnorm.running_mean.mul_(1 - bnorm.momentum).add_(mean.detach(), alpha=bnorm.momentum)
        bnorm.running_var.mul_(1 - bnorm.momentum).add_(var.detach() * (n / max(n - 1, 1)), alpha=bnorm.momentum)


def _mean_pool(z: torch.Tensor, pool: torch.nn.AvgPool2d) -> torch.Tensor:
    """`pool` (a non-overlapping average along time, no padding) of `z` (..., n_times), remainder dropped."""
    k = _pair(pool.kernel_size)[1]
    n = z.shape[-1] // k
    return z[..., :n * k].reshape(*z.shape[:-1], n, k).mean(dim=-1)


def _pair(value) -> tuple:
    return tuple(value) if isinstance(value, (tuple, list)) else (value, value)
