"""Grand-average ERPs of the evaluated recordings, for the report (zero-phase filtering: plots only)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..events import LabelDefinition, normal_instants, trials
from ..recording import Recording

#: Every how many normal-driving instants one is epoched (they come every 0.5 s; a few hundred suffice).
NORMAL_EVERY = 4


def grand_average_erps(
    recordings: Sequence[Recording],
    ch_names: Sequence[str],
    labels: LabelDefinition = LabelDefinition(),
    tmin_s: float = -0.2,
    tmax_s: float = 1.0,
    band_hz: tuple[float, float] = (0.5, 15.0),
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per-subject average ERPs per condition (for a grand average with a standard error across subjects).

    Conditions: ``emergency braking`` (target stimuli), ``lead vehicle slowing`` (``lead_slow`` stimuli, when
    present) and ``normal driving`` (Haufe's non-target instants). The data are band-passed with a zero-phase
    FIR filter, common-average referenced and baseline-corrected on ``[tmin_s, 0]``.

    Returns
    -------
    erps : dict
        ``{condition: ndarray (n_subjects, n_channels, n_times)}`` in volts, one average per subject having
        such epochs; conditions without epochs are left out.
    times_s : ndarray, shape (n_times,)
    """
    import mne

    sfreq = recordings[0].sfreq
    lo, hi = int(round(tmin_s * sfreq)), int(round(tmax_s * sfreq))
    times = np.arange(lo, hi + 1) / sfreq
    by_subject: dict[str, dict[str, list[np.ndarray]]] = {}
    for rec in recordings:
        data = mne.filter.filter_data(rec.eeg_data(ch_names), sfreq, band_hz[0], band_hz[1], verbose="error")
        data -= data.mean(axis=0, keepdims=True)
        tr = trials(rec.events, labels)
        onsets = {
            "emergency braking": tr.loc[tr["kind"] == "target", "stim_s"].to_numpy(float),
            "lead vehicle slowing": tr.loc[tr["kind"] == "lead_slow", "stim_s"].to_numpy(float),
            "normal driving": normal_instants(rec.events, rec.duration_s, labels, start_s=-tmin_s)[::NORMAL_EVERY],
        }
        sums = by_subject.setdefault(rec.subject, {})
        for cond, t in onsets.items():
            c = np.round(t * sfreq).astype(int)
            c = c[(c + lo >= 0) & (c + hi < data.shape[1])]
            if not c.size:
                continue
            ep = data[:, c[:, None] + np.arange(lo, hi + 1)].transpose(1, 0, 2)  # (n_epochs, ch, times)
            ep -= ep[:, :, : -lo + 1].mean(axis=2, keepdims=True)
            sums.setdefault(cond, []).append(ep)
    erps = {}
    for cond in ("emergency braking", "lead vehicle slowing", "normal driving"):
        means = [np.concatenate(d[cond]).mean(axis=0) for d in by_subject.values() if cond in d]
        if means:
            erps[cond] = np.stack(means)
    return erps, times


__all__ = ["grand_average_erps"]
