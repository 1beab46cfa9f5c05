"""Frame labeling speed: 1 h of 60-channel 200 Hz EEG with 20 Hz frames (72,000 frames), Riemannian bundle.

Ours: :func:`bci_brake.label_frames` — clock fit, every frame's window from one filtering pass over the recording
(:class:`bci_brake.labeling.ContinuousWindows`), scores, quality and pedal labels.

Peers, in the same process on the same recording and bundle, each given the same clock fit and frame ends:

- *per-window score*: cut each frame's raw window and call :meth:`ModelBundle.score` in batches of 4096 (the
  one-pass API that returns the same p, i_eeg and quality as the labels) — every sample is filtered ~20 times;
- *per-window predict_proba*: the same windows through :meth:`ModelBundle.predict_proba` (the pipelines' fused
  fast path; p only, no quality).

Wall and CPU time (all threads of this process) are both reported: on a shared machine CPU time is the steadier
figure. The recording is synthetic EEG (Gaussian, ~20 µV) under a simulated drive (events, pedal, clock, frame
log), so the alignment and the pedal labels run as on real data.
"""

from __future__ import annotations

import tempfile
import time

import numpy as np

from .common import row

FRAME_RATE = 20.0
SFREQ = 200.0


def _bundle():
    """A riemann-xdawn-ts bundle trained on a small simulated cohort."""
    import bci_brake as bb

    with tempfile.TemporaryDirectory() as tmp:
        bb.simulate(f"{tmp}/ds", subjects=2, minutes=3, seed=1, n_jobs=1, progress=False)
        ws = bb.extract_windows(bb.read_dataset(f"{tmp}/ds"), bb.WindowSpec())
    return bb.train(ws, pipeline="riemann-xdawn-ts", progress=False)


def _recording(ch_names: list[str], n_frames: int, seed: int = 0):
    """A drive of `n_frames` frames: simulated scenario, pedal and frame log, Gaussian EEG."""
    import mne

    from bci_brake.recording import Recording
    from bci_brake.sim.scenario import simulate_scenario

    rng = np.random.default_rng(seed)
    scen = simulate_scenario(rng, n_frames / FRAME_RATE + 5.0, SFREQ)
    frames = scen.frames(rng).iloc[:n_frames]
    n = int(round(scen.duration_s * SFREQ))
    eeg = rng.normal(0.0, 20e-6, (len(ch_names), n))
    raw = mne.io.RawArray(
        np.vstack([eeg, scen.brake(np.arange(n) / SFREQ)]),
        mne.create_info([*ch_names, "brake"], SFREQ, ["eeg"] * len(ch_names) + ["misc"]),
        verbose="error",
    )
    import pandas as pd

    events = pd.DataFrame([(t.onset_s, 0.0, t.kind) for t in scen.trials], columns=["onset", "duration", "trial_type"])
    return Recording(raw=raw, events=events, frames=frames, subject="01", simulated=True)


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def _per_window(bundle, rec, fit, method: str, batch: int = 4096) -> np.ndarray:
    """The naive labeler: cut every frame's window, score it with `method` in batches."""
    t_eeg = fit.to_eeg(rec.frames["t_sim"].to_numpy())
    ends = np.floor(t_eeg * SFREQ + 1e-9).astype(np.int64)
    data = rec.eeg_data(bundle.ch_names)
    view = np.lib.stride_tricks.sliding_window_view(data, bundle.n_times, axis=1)
    p = []
    for lo in range(0, ends.size, batch):
        X = np.ascontiguousarray(view[:, ends[lo : lo + batch] - bundle.n_times + 1].transpose(1, 0, 2))
        p.append(bundle.score(X).p_brake if method == "score" else bundle.predict_proba(X))
    return np.concatenate(p)


def run(quick: bool = False) -> list[dict]:
    import bci_brake as bb

    n_frames = 7_200 if quick else 72_000
    bundle = _bundle()
    rec = _recording(bundle.ch_names, n_frames)
    fit = bb.align(rec)
    label_frames = bb.label_frames
    label_frames(rec, bundle, frames=rec.frames.iloc[:400], alignment=fit)  # warm-up: imports, operator caches
    labels, ours_wall, ours_cpu = _timed(lambda: label_frames(rec, bundle))
    p_score, score_wall, score_cpu = _timed(lambda: _per_window(bundle, rec, fit, "score"))
    p_fast, fast_wall, fast_cpu = _timed(lambda: _per_window(bundle, rec, fit, "predict_proba"))
    ok = labels["p_eeg"].notna().to_numpy()
    diff = float(max(np.abs(labels["p_eeg"].to_numpy()[ok] - p_score[ok]).max(),
                     np.abs(labels["p_eeg"].to_numpy()[ok] - p_fast[ok]).max()))  # fmt: skip
    size = f"{n_frames:,} frames, {n_frames / FRAME_RATE / 60:g} min × 60 ch @ 200 Hz"
    return [
        row("labeling", f"wall time ({size}) vs per-window score", "s", ours_wall, score_wall, higher_is_better=False,
            note=f"goal ≤ 10 s for 72,000 frames; max |Δp| {diff:.1e}"),
        row("labeling", "CPU time vs per-window score", "s", ours_cpu, score_cpu, higher_is_better=False,
            note="all threads of the process"),
        row("labeling", "wall time vs per-window predict_proba (p only)", "s", ours_wall, fast_wall,
            higher_is_better=False, note="peer: fused fast path, no quality flags"),
        row("labeling", "CPU time vs per-window predict_proba (p only)", "s", ours_cpu, fast_cpu,
            higher_is_better=False),
        row("labeling", "frames per wall second vs per-window score", "frames/s", n_frames / ours_wall,
            n_frames / score_wall),
    ]


if __name__ == "__main__":
    from .common import main_for

    main_for(run)
