"""The peer of ``bench_http``: a scoring endpoint written the straightforward FastAPI way.

A pydantic body (``windows: list[list[list[float]]]``) and a stock pyRiemann pipeline
``make_pipeline(XdawnCovariances(4, "oas"), TangentSpace(), LogisticRegression())`` after per-window scipy
filtering (common average reference with one channel dropped, causal Butterworth band-pass 0.5–15 Hz,
decimation to 100 Hz). It is fitted at start-up on synthetic
windows, so the benchmark measures serving, not accuracy.

Run as ``python -m benchmarks.naive_http PORT``; it serves until killed.
"""

from __future__ import annotations

import sys

import numpy as np
from fastapi import FastAPI
from pydantic import BaseModel
from scipy import signal

SFREQ = 200.0
N_CHANNELS, N_TIMES = 60, 200


class Body(BaseModel):
    windows: list[list[list[float]]]
    sfreq: float
    ch_names: list[str]
    units: str = "uV"


def synthetic_windows(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Raw windows (n, 60, 200) in volts with a P300-like bump on half of them, and their labels."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, N_CHANNELS, N_TIMES)) * 10e-6
    y = np.arange(n) % 2
    bump = np.zeros(N_TIMES)
    bump[120:160] = np.hanning(40) * 8e-6
    X[y == 1] += bump * np.linspace(0.2, 1.0, N_CHANNELS)[:, None]
    return X, y


def build_app() -> FastAPI:
    from pyriemann.estimation import XdawnCovariances
    from pyriemann.tangentspace import TangentSpace
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline

    sos = signal.butter(4, [0.5, 15.0], "bandpass", fs=SFREQ, output="sos")

    def preprocess(X: np.ndarray) -> np.ndarray:
        out = []
        for w in X:  # one window at a time, as a hand-written endpoint does
            # the average reference leaves rank n - 1, which stock Xdawn's SCM fit cannot invert: drop a channel
            w = (w - w.mean(axis=0, keepdims=True))[:-1]
            zi = signal.sosfilt_zi(sos)[:, None, :] * w[None, :, :1]
            y, _ = signal.sosfilt(sos, w, axis=-1, zi=zi)
            out.append(y[:, -120::2])
        return np.asarray(out)

    X, y = synthetic_windows(400)
    clf = make_pipeline(XdawnCovariances(4, estimator="oas"), TangentSpace(), LogisticRegression())
    clf.fit(preprocess(X), y)
    app = FastAPI()

    @app.post("/score")
    def score(body: Body) -> dict:
        Xw = np.asarray(body.windows) * 1e-6
        p = clf.predict_proba(preprocess(Xw))[:, 1]
        return {"p_brake": p.tolist(), "i_eeg": (p >= 0.5).astype(int).tolist()}

    @app.get("/healthz")
    def healthz() -> dict:
        return {"status": "ok"}

    return app


if __name__ == "__main__":
    import uvicorn

    uvicorn.run(build_app(), host="127.0.0.1", port=int(sys.argv[1]), log_level="warning")
