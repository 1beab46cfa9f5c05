"""Frame labeling speed: 1 h of 60-channel 200 Hz EEG with 20 Hz frames (~72,000 frames), Riemannian bundle.

Ours: :func:`bci_brake.label_frames` — clock fit, every frame's window from one filtering pass over the recording
(:class:`bci_brake.preprocessing.ContinuousWindows`), scores, quality flags and pedal labels.

Peers, in the same process on the same recording and bundle, given the clock fit and the frames' window ends
(their own work is only the scoring):

- *per-window score*: cut each frame's raw window and call :meth:`ModelBundle.score` in batches of 4096 — the
  one-pass API that returns what the labels hold (p, i_eeg, quality); every sample is filtered ~20 times;
- *per-window predict_proba*: the same windows through :meth:`ModelBundle.predict_proba`, the pipelines' fused
  fast path (the raw window is reduced to the Xdawn components before filtering): p only, no quality flags.

Wall and CPU time (all threads of this process) are reported, best of interleaved repeats: on a shared machine
CPU time is the steadier figure. The recording is one simulated subject (``bb.simulate``: EEG, events, pedal,
clock drift, frame log) read back from BIDS, so alignment and pedal labels run as on real data.
"""

from __future__ import annotations

import tempfile
import time

import numpy as np

from .common import row

#: Largest |Δp| between ours and the per-window peers before the run is refused (the labels' stated agreement
#: with per-window scoring; 3.5e-12 measured).
MAX_DP = 1e-9


def _simulated(minutes: float, subjects: int, seed: int):
    """Recordings of a simulated cohort (BIDS written to a temporary folder and read back)."""
    import bci_brake as bb

    with tempfile.TemporaryDirectory() as tmp:
        bb.simulate(f"{tmp}/ds", subjects=subjects, minutes=minutes, seed=seed, n_jobs=1, progress=False)
        return bb.read_dataset(f"{tmp}/ds")


def _bundle():
    """A riemann-xdawn-ts bundle trained on two simulated 3-minute subjects."""
    import bci_brake as bb

    ws = bb.extract_windows(_simulated(3.0, 2, seed=1), bb.WindowSpec())
    return bb.train(ws, pipeline="riemann-xdawn-ts", progress=False)


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def _per_window(bundle, data: np.ndarray, ends: np.ndarray, method: str, batch: int = 4096) -> np.ndarray:
    """The naive labeler: cut every frame's raw window and score it with `method`, in batches."""
    view = np.lib.stride_tricks.sliding_window_view(data, bundle.n_times, axis=1)
    p = []
    for lo in range(0, ends.size, batch):
        X = np.ascontiguousarray(view[:, ends[lo : lo + batch] - bundle.n_times + 1].transpose(1, 0, 2))
        p.append(bundle.score(X).p_brake if method == "score" else bundle.predict_proba(X))
    return np.concatenate(p)


def run(quick: bool = False) -> list[dict]:
    import bci_brake as bb

    bundle = _bundle()
    rec = _simulated(6.1 if quick else 60.1, 1, seed=2)[0]  # the frame log stops ~2-4 s before the EEG
    fit = bb.align(rec)
    t_eeg = fit.to_eeg(rec.frames["t_sim"].to_numpy())
    ends = np.floor(t_eeg * rec.sfreq + 1e-9).astype(np.int64)
    scored = (ends >= bundle.n_times - 1) & (ends < rec.raw.n_times)
    ends = ends[scored]
    data = rec.eeg_data(bundle.ch_names)
    bb.label_frames(rec, bundle, frames=rec.frames.iloc[:400], alignment=fit)  # warm-up: imports, caches
    runs: dict[str, list] = {"ours": [], "score": [], "fast": []}
    for _ in range(3 if quick else 2):  # interleaved repeats, best of each: a busy machine slows all alike
        labels, *t = _timed(lambda: bb.label_frames(rec, bundle))
        runs["ours"].append(t)
        p_score, *t = _timed(lambda: _per_window(bundle, data, ends, "score"))
        runs["score"].append(t)
        p_fast, *t = _timed(lambda: _per_window(bundle, data, ends, "predict_proba"))
        runs["fast"].append(t)
    (ours_wall, ours_cpu), (score_wall, score_cpu), (fast_wall, fast_cpu) = (
        np.min(runs[k], axis=0) for k in ("ours", "score", "fast")
    )
    p_ours = labels["p_eeg"].to_numpy()[scored]
    diff = float(max(np.abs(p_ours - p_score).max(), np.abs(p_ours - p_fast).max()))
    if not diff <= MAX_DP:  # NaN too: a labeler that scores other windows is not timed against the peers
        raise AssertionError(f"labels: peer and ours differ by {diff:.2g} in p (> {MAX_DP:g}): they must do the "
                             "same work")
    n_frames = len(labels)
    size = f"{n_frames:,} frames, {rec.duration_s / 60:.0f} min × 60 ch @ 200 Hz"
    return [
        row("labeling", f"wall time ({size}) vs per-window score", "s", ours_wall, score_wall, higher_is_better=False,
            note=f"goal ≤ 10 s for 72,000 frames on 2 cores; max |Δp| {diff:.1e}"),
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
