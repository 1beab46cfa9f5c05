"""Synthetic recordings with a leg EMG channel, for the aux-channel (EMG, EEG+EMG fusion) tests."""

from __future__ import annotations

import numpy as np
import pandas as pd

from tests.helpers import make_recording

#: Seconds from the EMG onset to the pedal press in the synthetic recordings.
EMG_LEAD_S = 0.1


def make_emg_recording(seed: int, subject: str, duration_s: float = 150.0, emg: bool = True):
    """:func:`tests.helpers.make_recording` (8 µV ERP) plus an ``EMG`` channel: 3 µV broadband noise and a
    60 µV burst from :data:`EMG_LEAD_S` before each press for 0.8 s, with ``emg_onset`` events; `emg=False`
    leaves the channel out."""
    import mne

    from bci_brake.recording import Recording

    rec = make_recording(duration_s=duration_s, seed=seed, subject=subject, erp_uv=8.0)
    if not emg:
        return rec
    sfreq = rec.sfreq
    rng = np.random.default_rng(100 + seed)
    n = rec.raw.n_times
    x = rng.normal(size=n) * 3e-6
    presses = rec.events_of("brake_onset")
    for press in presses:
        i0, i1 = int((press - EMG_LEAD_S) * sfreq), int((press - EMG_LEAD_S + 0.8) * sfreq)
        x[i0:i1] += rng.normal(size=i1 - i0) * 60e-6
    info = mne.create_info(["EMG"], sfreq, ["emg"])
    raw = rec.raw.copy().add_channels([mne.io.RawArray(x[None], info, verbose="error")], force_update_info=True)
    onsets = pd.DataFrame({"onset": presses - EMG_LEAD_S, "duration": 0.0, "trial_type": "emg_onset"})
    events = pd.concat([rec.events, onsets]).sort_values("onset", kind="stable").reset_index(drop=True)
    return Recording(raw=raw, events=events, subject=subject, source="synthetic")
