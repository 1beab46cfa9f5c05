"""CNN training: braindecode's ``EEGClassifier`` (skorch) as ``CNNClassifier`` used it before, against
:meth:`CNNClassifier.fit <bci_brake.pipelines.cnn.CNNClassifier.fit>`, on the same preprocessed windows.

Data: the default simulated cohort (12 subjects × 10 min; ``--quick``: 4 × 3 min), preprocessed once with the
pipeline's :class:`~bci_brake.preprocessing.Preprocessor`; every fit trains on all subjects but the last three
(``--quick``: the last one) and is scored on those held-out subjects. Per network (the shipped ``eegnet`` and
``eeginception`` configurations) three fits, same seed, same validation split, same class weights:

- ``skorch`` (the peer): ``EEGClassifier`` with ``EarlyStopping(load_best=True)``, ``device="cpu"`` and
  ``min(4, cores)`` torch threads — the previous implementation without its progress bar;
- ``skorch, 1 thread``: the same at one torch thread, to separate the thread setting from the loop;
- ours: the plain torch loop at the training thread policy (:func:`~bci_brake.threads.training_threads`: one thread on
  a 2-core machine), EEGNet computed spatial filter first
  (:class:`~bci_brake.pipelines.eegnet_spatial_first.SpatialFirstEEGNet`).

Imports and the process's first training passes are paid before the first fit is timed (:func:`_import_once`,
:func:`_warm_up`), so every fit times training only, whichever runs first.

Rows: fit wall time of the peer and of ours (ratio = speed-up), the skorch-at-one-thread time as a note, and the
held-out ROC AUC of peer and ours (simulated data). Timings depend on what else runs on the cores; the load is
in the note.
"""

from __future__ import annotations

import os
import sys
import time
import warnings

import numpy as np

from .bench_riemann_scoring import machine_note
from .common import main_for, row

BENCH = "cnn training"
NETWORKS = ("eegnet", "eeginception")


def _skorch_fit(est, X, y, groups, times, n_threads: int):
    """Train `est`'s network as :class:`~bci_brake.pipelines.cnn.CNNClassifier` did through skorch; returns
    ``(module, n_epochs, input scale)``. Same split, scaling, class weights, seed and early-stopping rule as ours."""
    import torch
    from braindecode import EEGClassifier
    from skorch.callbacks import EarlyStopping
    from skorch.dataset import Dataset
    from skorch.helper import predefined_split

    from bci_brake.pipelines.splits import holdout_split

    X = np.asarray(X, dtype=np.float32)
    classes = np.unique(y)
    y01 = (y == classes[1]).astype(np.int64)
    train, valid = holdout_split(groups, times, est.valid_fraction, est.valid_gap_s, est.random_state)
    Xs = X * np.float32(1.0 / float(X[train].std()))
    counts = np.bincount(y01[train], minlength=2)
    weight = (counts.sum() / (2.0 * counts)).tolist()

    before = torch.get_num_threads()
    torch.set_num_threads(n_threads)
    try:
        torch.manual_seed(est.random_state)
        net = EEGClassifier(
            est._build_module(X.shape[1], X.shape[2]),
            criterion=torch.nn.CrossEntropyLoss,
            criterion__weight=torch.tensor(weight, dtype=torch.float32),
            optimizer=torch.optim.AdamW, optimizer__lr=est.lr, optimizer__weight_decay=est.weight_decay,
            batch_size=est.batch_size, max_epochs=est.max_epochs,
            train_split=predefined_split(Dataset(Xs[valid], y01[valid])),
            callbacks=[("early_stopping", EarlyStopping(monitor="valid_loss", patience=est.patience,
                                                         load_best=True))],
            classes=[0, 1], device="cpu", verbose=0,
        )
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*padding='same'.*")
            net.fit(Xs[train], y01[train])
    finally:
        torch.set_num_threads(before)
    return net.module_.eval(), len(net.history), 1.0 / float(X[train].std())


def _data(quick: bool, name: str):
    from bci_brake.pipelines.config import build_preprocessor, load_pipeline_config

    from .bench_training import _cohort

    ws, cohort = _cohort(quick)
    config = load_pipeline_config(name)
    pre = build_preprocessor(config, ws.sfreq, ws.spec.window_s)
    X = np.concatenate([pre.transform(ws.X[lo:lo + 4096]) for lo in range(0, len(ws), 4096)])
    subjects = np.asarray(ws.subject).astype(str)
    held_out = np.isin(subjects, ws.subjects[-(1 if quick else 3):])
    return config, pre.model_sfreq_, X, np.asarray(ws.y), subjects, np.asarray(ws.t, float), held_out, cohort


def _progress(name: str, label: str, fit: tuple) -> None:
    """One line per finished fit on stderr (a full-size peer fit can take many minutes on a shared machine)."""
    print(f"  {name} {label}: fit {fit[0]:.1f} s, {fit[1]} epochs (load {os.getloadavg()[0]:.1f})",
          file=sys.stderr, flush=True)


def _import_once() -> None:
    """What the first fit of a process would otherwise pay, whichever runs first: importing braindecode's models
    and skorch (seconds), and the first torch optimizer's import of ``torch._dynamo`` (about 2 s)."""
    import torch
    from braindecode import EEGClassifier  # noqa: F401

    from bci_brake.pipelines.cnn import module_class

    module_class("EEGNet")
    torch.optim.AdamW([torch.zeros(1, requires_grad=True)])


def _warm_up(est, X: np.ndarray) -> None:
    """A few training steps of a throwaway network on a batch of `X`, stock and as ours computes it, so that the
    first timed fit does not also pay the process's first passes (allocator, oneDNN primitives)."""
    import torch

    from bci_brake.pipelines.eegnet_spatial_first import spatial_first

    net = est._build_module(X.shape[1], X.shape[2])
    xb = torch.from_numpy(np.asarray(X[: est.batch_size], dtype=np.float32) / float(X.std()))
    yb = torch.zeros(len(xb), dtype=torch.long)
    for forward in (net, spatial_first(net)):
        for _ in range(3):
            torch.nn.functional.cross_entropy(forward.train()(xb), yb).backward()


def run(quick: bool = False, networks=NETWORKS) -> list[dict]:
    """Rows for `networks` (pipeline names, default both shipped CNNs)."""
    from sklearn.metrics import roc_auc_score

    from bci_brake.compiled import cnn_predict_proba
    from bci_brake.pipelines.config import build_estimator

    _import_once()
    rows = []
    for name in networks:
        config, model_sfreq, X, y, g, t, test, cohort = _data(quick, name)
        if quick:
            config["training"]["max_epochs"] = 2
        est = build_estimator(config, model_sfreq, random_state=0).set_params(device="cpu")
        _warm_up(est, X)
        tr = ~test
        note = machine_note()
        fits = {}
        t0 = time.perf_counter()
        est.fit(X[tr], y[tr], groups=g[tr], times=t[tr])
        fits["ours"] = (time.perf_counter() - t0, len(est.history_), est.predict_proba(X[test])[:, 1])
        _progress(name, "ours", fits["ours"])
        for label, n_threads in (("skorch, 1 thread", 1), ("skorch", min(4, os.cpu_count() or 1))):
            t0 = time.perf_counter()
            module, n_epochs, scale = _skorch_fit(est, X[tr], y[tr], g[tr], t[tr], n_threads)
            fits[label] = (time.perf_counter() - t0, n_epochs,
                           cnn_predict_proba(module, (X[test] * scale).astype(np.float32))[:, 1])
            _progress(name, label, fits[label])
        auc = {k: float(roc_auc_score(y[test], v[2])) for k, v in fits.items()}
        peer_s, ours_s = fits["skorch"][0], fits["ours"][0]
        rows.append(row(BENCH, f"{name} fit", "s", ours_s, peer_s, higher_is_better=False,
                        note=f"{cohort}; epochs peer {fits['skorch'][1]}, ours {fits['ours'][1]}; peer "
                             f"{min(4, os.cpu_count() or 1)} torch thread(s), skorch at 1 thread "
                             f"{fits['skorch, 1 thread'][0]:.1f} s; {note}"))
        rows.append(row(BENCH, f"{name} held-out AUC", "AUC", auc["ours"], auc["skorch"], ratio=False,
                        note=f"simulated; subjects {', '.join(sorted(set(g[test])))} held out; skorch at 1 "
                             f"thread {auc['skorch, 1 thread']:.3f}"))
    return rows


if __name__ == "__main__":
    main_for(run)
