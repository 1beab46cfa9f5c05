"""Live scoring over LSL: a naive pull-and-score loop with stock pyRiemann against ``LiveSession``, side by side.

The setting of the issue: one simulated driver (60 EEG channels + aux at 200 Hz), a ``riemann-xdawn-ts``
model trained on it, the recording replayed in real time on loopback by :class:`~bci_brake.live.Replayer`
(2-sample blocks, like an amplifier), one score every 50 ms.

- **peer**: the loop most LSL examples show: ``pull_chunk(timeout, max_samples=10)`` (blocks until a step's
  samples arrived), ``np.concatenate`` onto a buffer trimmed to one window, then the bundle's preprocessing
  (``Preprocessor.transform``) and its stock pyRiemann estimator (``estimator.predict_proba``), one push per
  score;
- **ours**: :class:`~bci_brake.live.LiveSession` (ring buffer, ``ModelBundle.score``, outlet, alarms, ledger).

Both measure the added latency the same way: from the return of the pull that delivered a window's last sample
to the return of the push of its score (``local_clock``). Then, ours only: the data age trend over a long
replay (``lag_trend_ms_per_min``; 10 min, 1 min with ``--quick``) and 4 sessions in 4 processes at once
(skipped steps, added latency). Timings depend on what else runs on the machine; the note says how busy it was.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import tempfile
import threading
import uuid
from pathlib import Path

import numpy as np

from .common import main_for, row

BENCH = "live LSL scoring"


def _setup(folder: Path, minutes: float) -> tuple[Path, Path]:
    """Simulate one driver and train riemann-xdawn-ts on it; returns (recording file, bundle dir)."""
    import bci_brake as bb

    paths = bb.simulate(folder / "sim", subjects=1, minutes=minutes, sfreq=200.0, seed=5, n_jobs=1, progress=False)
    rec = bb.read_recording(paths[0])
    model = bb.train(bb.extract_windows([rec], bb.WindowSpec()), pipeline="riemann-xdawn-ts", progress=False)
    return Path(paths[0]), model.save(folder / "model")


def _replay_thread(rec, prefix: str, stop: threading.Event):
    from bci_brake.live import Replayer

    player = Replayer(rec, name_prefix=prefix)
    thread = threading.Thread(target=player.run, kwargs={"stop": stop, "loop": True}, daemon=True)
    return player, thread


def _ours(rec_path: str, model_dir: str, seconds: float) -> dict:
    """One replay + LiveSession for `seconds` of EEG; returns the session summary (runs in its own process)."""
    from bci_brake.live import use_loopback

    use_loopback()
    import bci_brake as bb
    from bci_brake.live import LiveSession

    rec = bb.read_recording(rec_path)
    prefix = f"bench-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    stop = threading.Event()
    player, thread = _replay_thread(rec, prefix, stop)
    session = LiveSession(model_dir, f"{prefix}-eeg", calibration_s=0, outlet_name=f"{prefix}-intention",
                          log=lambda m: None).open()  # fmt: skip
    thread.start()
    try:
        return session.run(max_eeg_s=seconds)
    finally:
        stop.set()
        thread.join(5)
        player.close()


def _peer(rec_path: str, model_dir: str, seconds: float, clock=None) -> dict:
    """The naive loop (see the module docstring) for `seconds` of EEG; added latency quantiles in ms, read on
    `clock` (default LSL's ``local_clock``, s)."""
    from bci_brake.live import use_loopback

    use_loopback()
    from mne_lsl.lsl import StreamInfo, StreamInlet, StreamOutlet, local_clock

    local_clock = clock or local_clock

    import bci_brake as bb
    from bci_brake.live.lsl import resolve

    rec = bb.read_recording(rec_path)
    model = bb.load_model(model_dir)
    prefix = f"bench-peer-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    stop = threading.Event()
    player, thread = _replay_thread(rec, prefix, stop)
    inlet = StreamInlet(resolve(f"{prefix}-eeg", 10))
    inlet.open_stream(timeout=10)
    names = inlet.get_sinfo(timeout=10).get_channel_names()
    picks = [names.index(c) for c in model.ch_names]
    info = StreamInfo(f"{prefix}-intention", "Intention", 1, 20.0, "float64", f"{prefix}-intention")
    outlet = StreamOutlet(info)
    thread.start()
    buf = np.empty((0, len(picks)))
    added, compute, received = [], [], 0
    try:
        while received < seconds * model.sfreq:
            data, ts = inlet.pull_chunk(timeout=1.0, max_samples=10)
            arrival = local_clock()
            if not ts.size:
                continue
            received += ts.size
            buf = np.concatenate([buf, data[:, picks]])[-model.n_times :]
            if buf.shape[0] < model.n_times:
                continue
            t0 = local_clock()
            X = buf.T[None]
            p = model.estimator.predict_proba(model.preprocessor.transform(X))[:, 1]
            t1 = local_clock()  # compute ends before the push, as ours counts it (the push is publish_ms there)
            outlet.push_sample(np.array([p[0]]), float(ts[-1]))
            added.append((local_clock() - arrival) * 1e3)
            compute.append((t1 - t0) * 1e3)
    finally:
        stop.set()
        thread.join(5)
        player.close()
        outlet._del()
        inlet._del()
    a, c = np.asarray(added), np.asarray(compute)
    return {"added_ms_p50": float(np.median(a)), "added_ms_p99": float(np.quantile(a, 0.99)),
            "compute_ms_p50": float(np.median(c)), "n_scored": int(a.size)}  # fmt: skip


def _in_process(fn, *args):
    ctx = mp.get_context("spawn")  # a fresh process per measurement: its own liblsl, no shared GIL
    with ctx.Pool(1) as pool:
        return pool.apply(fn, args)


def _concurrent(rec_path: str, model_dir: str, seconds: float, n: int) -> list[dict]:
    ctx = mp.get_context("spawn")
    with ctx.Pool(n) as pool:
        return pool.starmap(_ours, [(rec_path, model_dir, seconds)] * n)


def run(quick: bool = False) -> list[dict]:
    seconds = 20.0 if quick else 60.0
    long_s = 60.0 if quick else 600.0
    with tempfile.TemporaryDirectory(prefix="bench-live-") as tmp:
        # 4 min of one driver hold enough emergencies for the model's inner folds (2 min may hold none)
        rec_path, model_dir = (str(p) for p in _setup(Path(tmp), minutes=4.0))
        load = os.getloadavg()[0]
        peer = _in_process(_peer, rec_path, model_dir, seconds)
        ours = _in_process(_ours, rec_path, model_dir, long_s)
        many = _concurrent(rec_path, model_dir, seconds, 4)
    note = f"{os.cpu_count()} cores, load {load:.1f} at start; peer {seconds:g} s, ours {long_s:g} s of replay"
    rows = [
        row(BENCH, "added latency p50 (last sample → score pushed)", "ms", ours["added_ms_p50"], peer["added_ms_p50"],
            higher_is_better=False, note=note),
        row(BENCH, "added latency p99", "ms", ours["added_ms_p99"], peer["added_ms_p99"], higher_is_better=False),
        row(BENCH, "compute per score p50", "ms", ours["compute_ms_p50"], peer["compute_ms_p50"],
            higher_is_better=False),
        row(BENCH, f"data age trend over {long_s / 60:g} min", "ms/min", ours["lag_trend_ms_per_min"],
            higher_is_better=False,
            note=f"age p50 {ours['age_ms_p50']:.2f} ms, p99 {ours['age_ms_p99']:.2f} ms; "
                 f"{ours['n_skipped']} steps skipped of {ours['n_scored'] + ours['n_skipped']}"),
        row(BENCH, "4 concurrent sessions: skipped steps", "steps", float(sum(m["n_skipped"] for m in many)),
            higher_is_better=False, note=f"of {sum(m['n_scored'] + m['n_skipped'] for m in many)} steps; added p99 "
                                         + ", ".join(f"{m['added_ms_p99']:.1f}" for m in many) + " ms"),
    ]
    return rows


if __name__ == "__main__":
    main_for(run)
