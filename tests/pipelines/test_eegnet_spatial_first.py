"""EEGNet computed spatial filter first is braindecode's EEGNet: outputs, gradients and running statistics."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from bci_brake.pipelines.eegnet_spatial_first import SpatialFirstEEGNet, spatial_first  # noqa: E402

SHIPPED = {"F1": 8, "D": 2, "kernel_length": 25, "depthwise_kernel_length": 8, "pool1_kernel_size": 2,
           "pool2_kernel_size": 4, "drop_prob": 0.25}


def _eegnet(n_chans: int, n_times: int, sfreq: float, **params):
    from braindecode.models import EEGNet

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = EEGNet(n_chans=n_chans, n_outputs=2, n_times=n_times, sfreq=sfreq, **params)
    with torch.no_grad():  # away from the initial values, where batch-norm terms vanish
        for p in net.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return net


@pytest.mark.parametrize("shape, params", [
    ((60, 50, 50.0), SHIPPED),  # the shipped eegnet at 50 Hz (odd kernel: as many outputs as inputs)
    ((16, 64, 128.0), {"F1": 4, "D": 3, "kernel_length": 16}),  # even kernel: one output more than inputs
])
def test_same_outputs_gradients_and_running_statistics(shape, params):
    torch.manual_seed(0)
    net = _eegnet(*shape, **params)
    twin = copy.deepcopy(net)
    fast = spatial_first(twin)
    assert isinstance(fast, SpatialFirstEEGNet) and fast._stock_rest  # the whole network as products
    x = torch.randn(32, shape[0], shape[1]) + 0.5  # a mean the batch norm has to remove
    y = torch.randint(0, 2, (32,))
    for step in range(2):  # the second step runs on updated running statistics
        net.train(), fast.train()
        torch.manual_seed(step)
        expected = net(x)
        torch.manual_seed(step)
        got = fast(x)
        torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-5)
        net.zero_grad(), twin.zero_grad()
        torch.nn.functional.cross_entropy(expected, y).backward()
        torch.nn.functional.cross_entropy(got, y).backward()
        for (name, p), q in zip(net.named_parameters(), twin.parameters()):
            if name == "bnorm_temporal.bias":  # bnorm_1 removes any constant: zero up to rounding in both
                assert p.grad.abs().max() < 1e-6 and q.grad.abs().max() < 1e-6
            else:
                torch.testing.assert_close(q.grad, p.grad, rtol=1e-4, atol=1e-6, msg=name)
        for (name, b), c in zip(net.named_buffers(), twin.buffers()):
            torch.testing.assert_close(c, b, rtol=1e-5, atol=1e-7, msg=name)
    net.eval(), fast.eval()
    with torch.inference_mode():
        torch.testing.assert_close(fast(x), net(x), rtol=1e-4, atol=1e-5)


def test_a_wrapper_that_scored_first_can_still_train():
    torch.manual_seed(0)
    fast = spatial_first(_eegnet(60, 50, 50.0, **SHIPPED))
    x = torch.randn(8, 60, 50)
    with torch.inference_mode():
        fast.eval()(x)
    fast.train()
    torch.nn.functional.cross_entropy(fast(x), torch.zeros(8, dtype=torch.long)).backward()
    assert fast.net.conv_temporal.weight.grad is not None


def test_a_network_with_hooks_or_another_first_block_forward_is_left_as_it_is():
    torch.manual_seed(0)
    hooked = _eegnet(60, 50, 50.0, **SHIPPED)
    hooked.conv_temporal.register_forward_hook(lambda module, args, out: out * 2)
    assert spatial_first(hooked) is hooked

    class Renormed(torch.nn.BatchNorm2d):
        def forward(self, x):
            return super().forward(x) * 2

    other = _eegnet(60, 50, 50.0, **SHIPPED)
    other.bnorm_temporal = Renormed(8, eps=1e-3, momentum=0.01)
    assert spatial_first(other) is other


@pytest.mark.parametrize("swap", [
    lambda net: setattr(net, "elu_1", torch.nn.Softmax(dim=1)),
    lambda net: setattr(net, "drop_2", torch.nn.Dropout1d()),
    lambda net: setattr(net.final_layer, "permute_back", torch.nn.Softmax(dim=1)),
    lambda net: setattr(net, "pool_2", torch.nn.AvgPool2d((1, 4), stride=(1, 2))),
])
def test_a_network_whose_later_layers_differ_runs_them_as_modules(swap):
    torch.manual_seed(0)
    net = _eegnet(60, 50, 50.0, **SHIPPED)
    swap(net)
    fast = spatial_first(net)
    assert isinstance(fast, SpatialFirstEEGNet) and not fast._stock_rest  # first block factored, rest as is
    x = torch.randn(8, 60, 50)
    net.eval(), fast.eval()
    with torch.inference_mode():
        try:
            expected = net(x)
        except RuntimeError:  # a swap the stock network cannot run: neither can the wrapper
            with pytest.raises(RuntimeError):
                fast(x)
        else:
            torch.testing.assert_close(fast(x), expected, rtol=1e-4, atol=1e-5)


def test_other_networks_are_left_as_they_are():
    from braindecode.models import EEGInceptionERP

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        inception = EEGInceptionERP(n_chans=8, n_outputs=2, n_times=64, sfreq=64.0)
    assert spatial_first(inception) is inception
    with pytest.raises(ValueError, match="net: expected a braindecode EEGNet"):
        SpatialFirstEEGNet(inception)


def test_cnn_classifier_scores_with_the_factored_network():
    from bci_brake.compiled import cnn_predict_proba
    from bci_brake.pipelines.cnn import CNNClassifier

    rng = np.random.default_rng(0)
    X = rng.standard_normal((96, 6, 50)).astype(np.float32) * 1e-5
    y = np.r_[np.zeros(64), np.ones(32)]
    X[y == 1, :, 20:30] += 2e-5
    est = CNNClassifier(module_params={"F1": 4, "D": 2, "kernel_length": 12}, sfreq=50.0, max_epochs=2,
                        batch_size=32, device="cpu", n_threads=1).fit(X, y)
    stock = cnn_predict_proba(est.module_, X * np.float32(est.scale_), n_threads=1)
    np.testing.assert_allclose(est.predict_proba(X), stock, rtol=1e-5, atol=1e-6)
