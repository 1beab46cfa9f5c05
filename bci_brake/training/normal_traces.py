"""Continuous normal-driving EEG rebuilt from overlapping training windows, for pseudo-online thresholds.

Normal-driving windows are cut every ``normal_step_s`` (0.5 s) and each holds ``context_s + window_s`` (1 s) of raw
EEG, so consecutive ones overlap and together tile the recording sample for sample. Stitching them back gives
stretches of continuous normal driving that can be scored every 50 ms exactly as a live session scores them —
which is what a false-alarm rate per minute has to be measured on: a detector scored every 50 ms sees every brief
excursion above threshold that a 0.5 s grid of windows steps over.

Two windows are joined only when their shared samples are bit-identical, so windows of different recordings,
sessions or hard negatives never merge, whatever their metadata say.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Shortest stretch (s of scored instants) worth a trace: shorter ones add boundary effects and no alarms.
MIN_RUN_S = 2.0


@dataclass(frozen=True)
class NormalRun:
    """One stretch of continuous normal driving rebuilt from windows.

    Attributes
    ----------
    index : ndarray of int, shape (n_windows,)
        Windows (rows of the window set) it was rebuilt from, consecutive in time.
    data : ndarray, shape (n_channels, n_samples)
        Raw EEG (volts): the first window followed by the new samples of each next one.
    subject : str
    """

    index: np.ndarray
    data: np.ndarray
    subject: str

    def ends(self, n_times: int, step: int) -> np.ndarray:
        """Sample index of the last sample of every window scored each `step` samples, shape (n_scored,)."""
        return np.arange(n_times - 1, self.data.shape[1], step)


def normal_runs(X: np.ndarray, y: np.ndarray, t: np.ndarray, subject: np.ndarray, sfreq: float,
                step_s: float) -> list[NormalRun]:
    """Stretches of continuous normal driving in a window set.

    Parameters
    ----------
    X : ndarray, shape (n_windows, n_channels, n_times)
        Raw windows (volts), in recording order.
    y : ndarray of int, shape (n_windows,)
        Labels; only non-targets (0) are joined.
    t : ndarray, shape (n_windows,)
        Scored instants (s).
    subject : ndarray of str, shape (n_windows,)
    sfreq : float
        Sampling rate (Hz).
    step_s : float
        Spacing of the normal-driving windows (s).

    Returns
    -------
    runs : list of NormalRun
        Runs of at least :data:`MIN_RUN_S` seconds; empty when the windows do not overlap (shorter than
        `step_s`) or are not on a regular grid.
    """
    shift = int(round(step_s * sfreq))
    n_times = X.shape[2]
    if shift < 1 or shift >= n_times or not np.isclose(shift, step_s * sfreq):
        return []
    joins = ((y[1:] == 0) & (y[:-1] == 0) & (subject[1:] == subject[:-1])
             & np.isclose(np.diff(t), shift / sfreq, atol=0.25 / sfreq))
    candidates = np.flatnonzero(joins)
    same = [bool(np.array_equal(X[i, :, shift:], X[i + 1, :, :-shift])) for i in candidates]
    joined = np.zeros(len(y) - 1 if len(y) else 0, dtype=bool)
    joined[candidates[np.asarray(same, dtype=bool)]] = True
    runs = []
    start = 0
    min_windows = int(np.ceil(MIN_RUN_S / step_s)) + 1
    for i in range(len(y)):
        if i < len(joined) and joined[i]:
            continue
        index = np.arange(start, i + 1)
        if index.size >= min_windows and y[start] == 0:
            data = np.concatenate([X[start], *(X[j, :, -shift:] for j in index[1:])], axis=1)
            runs.append(NormalRun(index=index, data=data, subject=str(subject[start])))
        start = i + 1
    return runs


__all__ = ["MIN_RUN_S", "NormalRun", "normal_runs"]
