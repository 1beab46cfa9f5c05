"""CNN scoring: braindecode's ``EEGClassifier.predict_proba`` against :func:`cnn_predict_proba`, same network.

Both score the same initialised braindecode network (the shipped ``eegnet`` and ``eeginception``
configurations, 60 × 100 model input) in the same process with the same torch thread count: the peer through
skorch (``Dataset`` + ``DataLoader``, ``torch.no_grad``, its default batch of 128), ours with
``torch.inference_mode``, batches of :data:`~bci_brake.compiled.cnn.BATCH_SIZE` per thread and the scoring
thread policy, EEGNet computed spatial filter first as :meth:`CNNClassifier.predict_proba
<bci_brake.pipelines.cnn.CNNClassifier.predict_proba>` scores it
(:func:`~bci_brake.pipelines.eegnet_spatial_first.spatial_first`; other networks are left as they are). Each
network runs at one torch thread (a server worker) and at the batch-job thread count. Before the timing, ours is
checked to give the peer's probabilities within 1e-5 (float32 networks).
"""

from __future__ import annotations

import warnings

import numpy as np

from .bench_riemann_scoring import check_same, interleaved_best, interleaved_calls, machine_note
from .common import main_for, row

BENCH = "cnn scoring"


def _networks():
    with warnings.catch_warnings():  # braindecode's import emits MNE montage deprecation warnings
        warnings.simplefilter("ignore")
        from braindecode.models import EEGInceptionERP, EEGNet
    shape = {"n_chans": 60, "n_outputs": 2, "n_times": 100, "sfreq": 100.0}
    return {
        "EEGNet": lambda: EEGNet(**shape, F1=8, D=2, kernel_length=50, drop_prob=0.25),
        "EEGInceptionERP": lambda: EEGInceptionERP(**shape, n_filters=8, drop_prob=0.5,
                                                   scales_samples_s=(0.5, 0.25, 0.125)),
    }


def run(quick: bool = False) -> list[dict]:
    import torch
    from braindecode import EEGClassifier

    from bci_brake.compiled import BATCH_SIZE, cnn_predict_proba
    from bci_brake.pipelines.eegnet_spatial_first import spatial_first
    from bci_brake.threads import scoring_threads, torch_threads

    n_batch, n_single, repeat = (16, 2, 1) if quick else (2048, 100, 3)
    X = np.random.default_rng(0).standard_normal((n_batch, 60, 100)).astype(np.float32)
    x1 = X[:1]
    # one thread is what a server worker gets; scoring_threads() what a batch job gets
    settings = sorted({1, scoring_threads()})
    rows = []
    for name, build in _networks().items():
        torch.manual_seed(0)
        clf = EEGClassifier(build(), device="cpu", train_split=None)
        clf.initialize()
        module = spatial_first(clf.module_.eval())
        check_same(clf.predict_proba(X[:256]), cnn_predict_proba(module, X[:256]), name, 1e-5)  # float32 networks
        for n_threads in settings:
            with torch_threads(n_threads):
                times = interleaved_best([lambda: clf.predict_proba(X), lambda: cnn_predict_proba(module, X)],
                                         repeat, warmup=True)
                t_peer, t_ours = interleaved_calls([lambda: clf.predict_proba(x1),
                                                    lambda: cnn_predict_proba(module, x1)], n_single)
            peer, ours = (n_batch / t for t in times)
            note = (f"torch {n_threads} thread(s) for both; peer batch 128 (skorch default), ours "
                    f"{BATCH_SIZE * n_threads}; {machine_note()}")
            rows.append(row(BENCH, f"{name} batch of {n_batch}, 60×100, {n_threads} thread(s)", "windows/s", ours,
                            peer, note=note))
            rows.append(row(BENCH, f"{name} single window, p50, {n_threads} thread(s)", "ms",
                            float(np.median(t_ours) * 1e3), float(np.median(t_peer) * 1e3),
                            higher_is_better=False, note=f"{n_single} calls in-process"))
    return rows


if __name__ == "__main__":
    main_for(run)
