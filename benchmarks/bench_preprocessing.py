"""Window extraction + preprocessing throughput on one 10-minute recording (60 channels, 200 Hz).

Sliding raw windows of 1 s (0.4 s context + 0.6 s classified) every 50 ms — the labeling grid — are cut with
:func:`~bci_brake.windows.sliding_windows` and turned into model input (causal band-pass 0.5–15 Hz, average
reference, decimation to 100 Hz, baseline) three ways:

- peer: the same chain written naively, a loop with per window ``scipy.signal.sosfilt`` (steady-state start),
  average reference, every q-th sample counted back from the scored one, baseline removal. Its output equals
  ours (checked in the run), so both do the same work: no extra anti-alias filter on either side, because the
  band-pass already ends below 0.4 × the model rate (``scipy.signal.decimate`` would add an order-8 Chebyshev
  filter that ours does not run, and the ratio would flatter ours about 6×);
- ours, per window: :meth:`Preprocessor.transform` (the whole causal chain as one matrix, BLAS over chunks);
- ours, continuous: :meth:`Preprocessor.iter_transform_continuous` (the recording is filtered once; each window
  only adds the free response of its initial-state difference; its windows are checked equal to ``transform``'s).
"""

from __future__ import annotations

import numpy as np

from .bench_riemann_scoring import interleaved_best, machine_note
from .common import main_for, row

BENCH = "preprocessing"
SFREQ = 200.0
CHUNK = 2048


def _recording(minutes: float, seed: int = 0):
    import mne
    import pandas as pd

    from bci_brake.channels import EEG_60
    from bci_brake.recording import Recording

    rng = np.random.default_rng(seed)
    data = rng.standard_normal((len(EEG_60), int(minutes * 60 * SFREQ))) * 10e-6 + 5e-6
    raw = mne.io.RawArray(data, mne.create_info(list(EEG_60), SFREQ, "eeg"), verbose="error")
    events = pd.DataFrame({"onset": [], "duration": [], "trial_type": []})
    return Recording(raw=raw, events=events, subject="bench")


def run(quick: bool = False) -> list[dict]:
    from scipy import signal

    from bci_brake.preprocessing import Preprocessor
    from bci_brake.windows import WindowSpec, sliding_windows

    minutes = 0.25 if quick else 10
    rec = _recording(minutes)
    spec = WindowSpec()
    n_times = spec.n_times(SFREQ)
    pre = Preprocessor(sfreq=SFREQ, window_s=spec.window_s).fit()
    sos, zi, q = pre.sos_, pre.zi_, pre.q_
    X, _, _ = sliding_windows(rec, spec, step_s=0.05)
    n = X.shape[0]
    step = int(round(0.05 * SFREQ))
    ends = np.arange(n_times - 1, rec.raw.n_times, step)
    data = rec.eeg_data()
    repeat = 1 if quick else 3

    kept = (n_times - 1) - q * np.arange(pre.n_out_ + pre.n_baseline_ - 1, -1, -1)
    nb = pre.n_baseline_

    def naive():
        out = []
        for w in X:
            y = signal.sosfilt(sos, w, axis=-1, zi=zi[:, None, :] * w[None, :, :1])[0]
            y = (y - y.mean(axis=0))[:, kept]
            out.append(y[:, nb:] - y[:, :nb].mean(axis=-1, keepdims=True) if nb else y)
        return out

    def per_window():
        return [pre.transform(X[lo : lo + CHUNK]) for lo in range(0, n, CHUNK)]

    def continuous():
        return list(pre.iter_transform_continuous(data, ends, n_times, chunk=CHUNK))

    peer_out, ours_out = np.stack(naive()[:256]), pre.transform(X[:256])
    # the continuous row is timed against the same peer, so its windows must be the same work as well
    cont_out = next(pre.iter_transform_continuous(data, ends[:256], n_times))
    for what, out in (("peer", peer_out), ("transform_continuous", cont_out)):
        diff = float(np.max(np.abs(out - ours_out)) / np.max(np.abs(ours_out)))
        if not diff <= 1e-9:
            raise AssertionError(f"{what} and ours differ by {diff:.2g} (relative): they must do the same work")
    t_peer, t_window, t_cont = interleaved_best([naive, per_window, continuous], repeat)
    note = f"{minutes:g}-min recording, {n} windows of 60×{n_times}; output 60×{pre.n_out_}; {machine_note()}"
    rows = [
        row(BENCH, "per-window Preprocessor.transform", "windows/s", n / t_window, n / t_peer,
            note=f"peer: per-window sosfilt + reference + subsample + baseline, equal output; {note}"),
        row(BENCH, "Preprocessor.transform_continuous", "windows/s", n / t_cont, n / t_peer,
            note=f"recording filtered once; {note}"),
    ]
    return rows


if __name__ == "__main__":
    main_for(run)
