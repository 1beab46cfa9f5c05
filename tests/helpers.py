"""Small synthetic recordings for unit tests that need no simulator run."""

from __future__ import annotations

import numpy as np
import pandas as pd

from bci_brake.channels import EEG_60
from bci_brake.recording import Recording


def make_recording(
    duration_s: float = 120.0,
    sfreq: float = 200.0,
    stim_every_s: float = 10.0,
    rt_s: float = 0.6,
    n_channels: int = 60,
    seed: int = 0,
    subject: str = "01",
    erp_uv: float = 0.0,
) -> Recording:
    """A recording with Gaussian EEG, a lead_brake every `stim_every_s` answered `rt_s` later, one lead_slow
    and one voluntary brake; optionally a P300-like bump of `erp_uv` µV 0.3–0.5 s after each emergency."""
    import mne

    rng = np.random.default_rng(seed)
    n = int(duration_s * sfreq)
    names = list(EEG_60[:n_channels])
    eeg = rng.normal(size=(n_channels, n)) * 10e-6
    pedal = np.zeros(n)
    rows = []
    stims = np.arange(stim_every_s, duration_s - 5, stim_every_s)
    for t in stims:
        press = t + rt_s
        rows += [(t, 0.0, "lead_brake"), (press, 0.0, "brake_onset")]
        pedal[int(press * sfreq) : int((press + 1.0) * sfreq)] = 1.0
        if erp_uv:
            i0, i1 = int((t + 0.3) * sfreq), int((t + 0.5) * sfreq)
            eeg[:, i0:i1] += erp_uv * 1e-6 * np.hanning(i1 - i0)
    if stims.size:
        mid = stims[len(stims) // 2] + stim_every_s / 2
        rows += [(mid - 2.0, 0.0, "lead_slow"), (mid + 2.5, 0.0, "voluntary_brake"), (mid + 2.5, 0.0, "brake_onset")]
        pedal[int((mid + 2.5) * sfreq) : int((mid + 3.5) * sfreq)] = 1.0
    info = mne.create_info(names + ["brake"], sfreq, ["eeg"] * n_channels + ["misc"])
    raw = mne.io.RawArray(np.vstack([eeg, pedal]), info, verbose="error")
    events = pd.DataFrame(rows, columns=["onset", "duration", "trial_type"]).sort_values("onset")
    return Recording(raw=raw, events=events.reset_index(drop=True), subject=subject, source="synthetic")
