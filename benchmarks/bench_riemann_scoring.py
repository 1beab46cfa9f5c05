"""Riemannian scoring: stock pyRiemann pipelines against the compiled fast path, side by side.

The setting of the issue: 60 channels, 1 s classified at the 100 Hz model rate (60 × 100 model input), raw
windows of 1.4 s at 200 Hz (60 × 280, 0.4 s filter context), Xdawn(4) with OAS covariances → tangent space →
logistic regression (and → MDM), fitted on synthetic windows with an evoked response. Xdawn's own channel
covariance is OAS-shrunk because the average reference leaves the channels rank-deficient (as in the shipped
``riemann-xdawn-ts`` pipeline).

- classifier: ``pipeline.predict_proba`` vs :func:`~bci_brake.compiled.riemann.compile_fast_classifier` on the
  same preprocessed windows (the fair comparison of the classifiers);
- raw → p: ``Preprocessor.transform`` + ``pipeline.predict_proba`` vs
  :func:`~bci_brake.compiled.riemann.compile_fast_path` (what ``ModelBundle.predict_proba`` runs);
- recording: sliding windows every 50 ms over one recording, ``Preprocessor.iter_transform_continuous`` +
  ``pipeline.predict_proba`` (the stock labeling path) vs :meth:`FastScorer.continuous`.

Before each comparison is timed, ours is checked to give the peer's probabilities within 1e-9.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable

import numpy as np

from .common import main_for, row

BENCH = "riemann scoring"
SFREQ = 200.0


def machine_note() -> str:
    """Cores and 1-minute load average when the benchmark starts (peers and ours share whatever is free)."""
    return f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}"


def interleaved_best(fns: list[Callable[[], object]], repeat: int, warmup: bool = False) -> list[float]:
    """Best wall time (s) of each function over `repeat` rounds that call them in turn (after an untimed round
    with `warmup`): a busy machine slows peer and ours alike instead of whichever ran during a spike."""
    best = [np.inf] * len(fns)
    for r in range(repeat + int(warmup)):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            if r >= int(warmup):
                best[i] = min(best[i], time.perf_counter() - t0)
    return best


def interleaved_calls(fns: list[Callable[[], object]], n: int, warmup: int = 3) -> list[np.ndarray]:
    """Durations (s) of `n` calls of each function, alternating call by call, after `warmup` untimed rounds."""
    out = [np.empty(n) for _ in fns]
    for r in range(warmup + n):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            if r >= warmup:
                out[i][r - warmup] = time.perf_counter() - t0
    return out


def check_same(peer, ours, what: str, atol: float) -> None:
    """Raise unless `ours` gives the peer's answers within `atol`: a path that computes something else must not be
    timed as the same work."""
    diff = float(np.max(np.abs(np.asarray(peer, dtype=float) - np.asarray(ours, dtype=float))))
    if not diff <= atol:
        raise AssertionError(f"{what}: peer and ours differ by {diff:.2g} (> {atol:g}): they must do the same work")


def _training_set(rng, n: int, n_channels: int, n_times: int):
    y = np.tile([0, 1], n // 2)
    X = rng.standard_normal((n, n_channels, n_times)).astype(np.float32) * np.float32(10e-6)
    erp = 3e-6 * np.outer(rng.standard_normal(n_channels), np.hanning(100))
    X[y == 1, :, -100:] += erp.astype(np.float32)
    return X, y


def _models(pre, Xp, y):
    from pyriemann.classification import MDM
    from pyriemann.estimation import XdawnCovariances
    from pyriemann.tangentspace import TangentSpace
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline

    def xdawn():
        return XdawnCovariances(4, estimator="oas", xdawn_estimator="oas")

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ts = make_pipeline(xdawn(), TangentSpace(), LogisticRegression()).fit(Xp, y)
        mdm = make_pipeline(xdawn(), MDM()).fit(Xp, y)
    return {"Xdawn+TS+LR": ts, "Xdawn+MDM": mdm}


def _ms(seconds: np.ndarray, q: float) -> float:
    return float(np.percentile(seconds, q) * 1e3)


def run(quick: bool = False) -> list[dict]:
    from bci_brake import threads as fast_threads
    from bci_brake.compiled import compile_fast_classifier, compile_fast_path
    from bci_brake.preprocessing import Preprocessor

    rng = np.random.default_rng(0)
    n_channels, n_batch = 60, 64 if quick else 4096
    n_single, repeat = (5, 1) if quick else (300, 3)
    pre = Preprocessor(sfreq=SFREQ, window_s=1.0).fit()
    n_times = int(round(1.4 * SFREQ))
    X_train, y = _training_set(rng, 60 if quick else 600, n_channels, n_times)
    models = _models(pre, pre.transform(X_train), y)
    X = _training_set(rng, n_batch, n_channels, n_times)[0]
    Xp = pre.transform(X)
    threads = (f"BLAS {fast_threads.blas_threads()} threads for both; fast path: single-threaded products, "
               f"{fast_threads.chunk_workers()} chunk workers; {machine_note()}")
    rows = []
    for name, est in models.items():
        clf = compile_fast_classifier(est, Xp.shape[-1])
        check_same(est.predict_proba(Xp[:256])[:, 1], clf(Xp[:256]), name, 1e-9)
        peer, ours = (n_batch / t for t in interleaved_best([lambda: est.predict_proba(Xp), lambda: clf(Xp)],
                                                           repeat))
        rows.append(row(BENCH, f"{name} batch of {n_batch}, 60×100 preprocessed", "windows/s", ours, peer,
                        note=f"stock pyRiemann predict_proba vs compile_fast_classifier; {threads}"))
        if name != "Xdawn+TS+LR":
            continue
        x1 = Xp[:1]
        t_peer, t_ours = interleaved_calls([lambda: est.predict_proba(x1), lambda: clf(x1)], n_single)
        for q in (50, 99):
            rows.append(row(BENCH, f"{name} single window, 60×100 preprocessed, p{q}", "ms", _ms(t_ours, q),
                            _ms(t_peer, q), higher_is_better=False, note=f"{n_single} calls in-process"))

        scorer = compile_fast_path(pre, est, n_times)
        check_same(est.predict_proba(pre.transform(X[:256]))[:, 1], scorer(X[:256]), f"{name} raw", 1e-9)
        peer, ours = (n_batch / t for t in interleaved_best([lambda: est.predict_proba(pre.transform(X)),
                                                            lambda: scorer(X)], repeat))
        rows.append(row(BENCH, f"{name} batch of {n_batch}, raw 60×280 → p", "windows/s", ours, peer,
                        note="Preprocessor.transform + stock vs compile_fast_path (ModelBundle.predict_proba)"))
        x1 = X[:1]
        t_peer, t_ours = interleaved_calls([lambda: est.predict_proba(pre.transform(x1)), lambda: scorer(x1)],
                                           n_single)
        for q in (50, 99):
            rows.append(row(BENCH, f"{name} single raw window → p, p{q}", "ms", _ms(t_ours, q), _ms(t_peer, q),
                            higher_is_better=False, note=f"{n_single} calls in-process"))

        minutes = 0.2 if quick else 10
        data = rng.standard_normal((n_channels, int(minutes * 60 * SFREQ))) * 10e-6
        ends = np.arange(n_times - 1, data.shape[1], int(0.05 * SFREQ))

        def stock_recording():
            return np.concatenate([est.predict_proba(Xw)[:, 1]
                                   for Xw in pre.iter_transform_continuous(data, ends, n_times)])

        head = ends[:256]
        stock_head = [est.predict_proba(Xw)[:, 1] for Xw in pre.iter_transform_continuous(data, head, n_times)]
        check_same(np.concatenate(stock_head), scorer.continuous(data, head), f"{name} recording", 1e-9)
        peer, ours = (ends.size / t for t in interleaved_best([stock_recording,
                                                              lambda: scorer.continuous(data, ends)], 1))
        rows.append(row(BENCH, f"{name} {minutes:g}-min recording, 50 ms step ({ends.size} windows)", "windows/s",
                        ours, peer, note="iter_transform_continuous + stock vs FastScorer.continuous (labeling)"))
    return rows


if __name__ == "__main__":
    main_for(run)
