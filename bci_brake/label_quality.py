"""How good a labels table is against the recording's own truth: what the driving trainer gets from ``i_eeg``.

The truth of brake intention at a frame is :func:`bci_brake.windows.intention_mask` at its ``t_eeg`` (an
emergency's stimulus to the pedal press). For ``i_eeg`` the measures are the ones the trainer's loss feels:

- ``emergencies_flagged_before_pedal``: emergencies with an ``i_eeg == 1`` frame in [stimulus, pedal press), out of
  ``n_emergencies``: those between the first and the last counted frame with at least one counted frame in
  [stimulus, pedal press) (one inside a gap of the frame log, or inside a run of frames not ``ok``, can be neither
  flagged nor missed);
- ``false_onsets_per_min``: onsets of ``i_eeg`` (0 → 1) at frames of normal driving (Haufe's definition: at least
  3 s from every stimulus and press) per minute of normal driving;
- ``precision`` / ``recall`` of intention frames;
- for ``p_eeg``: its mean over normal-driving frames beside the true rate of intention frames, and the expected
  calibration error (:func:`~bci_brake.driver_calibration.expected_calibration_error`) over all frames.

Only frames with ``quality == "ok"`` and a finite ``p_eeg`` (the trainer's ``valid_eeg`` mask) after ``skip_s``
seconds count (0 by default: every frame; ``bci-brake label``'s check passes the calibration seconds).
"""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from .detection import median_step_s
from .events import BUSY_EVENTS, LabelDefinition, check_label_definition, trials
from .validation import (
    ValidationError,
    check_columns_once,
    check_rows,
    check_seconds,
    column_numbers,
    describe_missing,
)


def _far_from_events(events: pd.DataFrame, t: np.ndarray, distance_s: float) -> np.ndarray:
    """True at instants `t` at least `distance_s` from every stimulus, press and EMG onset (normal driving)."""
    busy = np.sort(events.loc[events["trial_type"].isin(BUSY_EVENTS), "onset"].to_numpy(float))
    if busy.size == 0:
        return np.ones(t.size, bool)
    pos = np.searchsorted(busy, t)
    left = np.abs(t - busy[np.clip(pos - 1, 0, busy.size - 1)])
    right = np.abs(busy[np.clip(pos, 0, busy.size - 1)] - t)
    return np.minimum(left, right) >= distance_s


#: Columns :func:`label_quality` reads.
QUALITY_COLUMNS = ("t_eeg", "p_eeg", "i_eeg", "quality")


def _recording_rows(labels, recording) -> pd.DataFrame:
    """The rows of `labels` (a table or a labels file) that label `recording`: a file of several recordings
    holds each one's frames; rows of another driver measured against this one's events would look plausible."""
    from .labeling import read_labels
    from .recording import checked_recording

    checked_recording(recording)
    if isinstance(labels, str | os.PathLike):
        labels = read_labels(labels)
    if not isinstance(labels, pd.DataFrame):
        raise ValidationError(f"labels: expected a labels table or file, got {type(labels).__name__}")
    missing = describe_missing(QUALITY_COLUMNS, labels.columns)
    if missing:
        raise ValidationError(f"labels: expected columns {', '.join(QUALITY_COLUMNS)}, got {missing}")
    check_columns_once(labels, (*QUALITY_COLUMNS, "frame", "subject", "session", "run"))
    key = {"subject": str(recording.subject), "session": str(recording.session or ""),
           "run": str(recording.run or "")}
    named = [c for c in key if c in labels.columns]
    if named and not labels.empty:  # else a table of one recording without its keys, or of no frame
        mine = np.logical_and.reduce([labels[c].astype(str).to_numpy() == key[c] for c in named])
        if not mine.any():
            held = [" ".join(f"{c} {v!r}" for c, v in row.items()) for row in
                    labels[named].astype(str).drop_duplicates().head(3).to_dict("records")]
            raise ValidationError(f"labels: expected rows of {recording.key}, got only rows of {'; '.join(held)}")
        labels = labels.loc[mine]
    # labels of two runs or models stacked counted every frame twice (and a zero frame step: NaN per minute)
    twice = labels["frame"].duplicated().to_numpy() if "frame" in labels.columns else np.zeros(len(labels), bool)
    if twice.any():
        raise ValidationError(f"labels: expected one row per frame of {recording.key}, got frame "
                              f"{labels['frame'].iloc[int(np.flatnonzero(twice)[0])]} more than once "
                              f"({int(twice.sum())} rows like it)")
    return labels


def label_quality(labels: pd.DataFrame, recording, skip_s: float = 0.0,
                  definition: LabelDefinition = LabelDefinition()) -> dict:
    """Frame-level quality of one recording's labels against its events.

    Parameters
    ----------
    labels : DataFrame or path
        :func:`bci_brake.label_frames` output for `recording`, or a labels file; of several recordings
        (:func:`~bci_brake.labeling.label_dataset`), the rows of `recording` are read. ``quality`` is one of
        :data:`~bci_brake.labeling.QUALITIES`.
    recording : Recording
        With its events (the truth).
    skip_s : float
        Frames with ``t_eeg`` before this (s) are left out (e.g. the calibration seconds).
    definition : LabelDefinition
        Targets and normal driving.

    Returns
    -------
    quality : dict
        ``n_frames``, ``n_emergencies``, ``emergencies_flagged_before_pedal``, ``normal_minutes``,
        ``false_onsets``, ``false_onsets_per_min``, ``precision``, ``recall``, ``intention_rate``,
        ``mean_p_normal``, ``mean_p``, ``ece``.
    """
    from .driver_calibration import expected_calibration_error
    from .labeling import check_qualities
    from .windows import intention_mask

    labels = _recording_rows(labels, recording)
    check_seconds(skip_s, "skip_s")
    check_label_definition(definition, "definition")
    t, i, p = (column_numbers(labels, c) for c in ("t_eeg", "i_eeg", "p_eeg"))
    # as text, as FrameLabelDataset reads it: a missing quality of a nullable column compared as pd.NA (TypeError)
    quality = labels["quality"].astype(str).to_numpy()
    # as FrameLabelDataset refuses them: a quality the labels never hold ("OK") left every frame uncounted
    check_qualities(quality, rows=labels.index)
    # the frames FrameLabelDataset marks valid: a p_eeg of ±inf it masks made the mean and the ECE inf here
    ok = (quality == "ok") & np.isfinite(p) & (t >= skip_s)
    # as FrameLabelDataset checks them: a NaN or a text "0" counted as an alarm, a percentage as a probability
    check_rows(ok & ~np.isin(i, (0.0, 1.0)), i, "i_eeg", "0/1 on frames of quality ok", rows=labels.index)
    check_rows(ok & ((p < 0) | (p > 1)), p, "p_eeg", "probabilities in [0, 1]", rows=labels.index)
    order = np.flatnonzero(ok)[np.argsort(t[ok], kind="stable")]
    t, i, p = t[order], i[order] == 1, p[order]
    tr = trials(recording.events, definition)
    truth = intention_mask(tr, t).astype(bool)
    step = median_step_s(t, definition.normal_step_s)
    normal = _far_from_events(recording.events, t, definition.normal_min_distance_s)
    onset = i & ~np.r_[False, i[:-1]]
    n_targets, flagged = flagged_emergencies(tr, t, i)
    minutes = normal.sum() * step / 60.0
    return {
        "n_frames": int(t.size),
        "n_emergencies": n_targets,
        "emergencies_flagged_before_pedal": int(flagged),
        "normal_minutes": float(minutes),
        "false_onsets": int((onset & normal).sum()),
        "false_onsets_per_min": float((onset & normal).sum() / minutes) if minutes > 0 else float("nan"),
        "precision": float((i & truth).sum() / i.sum()) if i.any() else float("nan"),
        "recall": float((i & truth).sum() / truth.sum()) if truth.any() else float("nan"),
        "intention_rate": float(truth.mean()) if t.size else float("nan"),
        "mean_p_normal": float(np.nanmean(p[normal])) if normal.any() else float("nan"),
        "mean_p": float(np.nanmean(p)) if t.size else float("nan"),
        "ece": expected_calibration_error(truth, p) if t.size else float("nan"),
    }


def flagged_emergencies(tr: pd.DataFrame, t: np.ndarray, i: np.ndarray) -> tuple[int, int]:
    """Emergencies the frames cover, and how many of them the labels flag before the pedal.

    Parameters
    ----------
    tr : DataFrame
        :func:`~bci_brake.events.trials` of the recording.
    t : ndarray of float, shape (n_frames,)
        ``t_eeg`` of the frames counted (s), sorted.
    i : ndarray of bool, shape (n_frames,)
        ``i_eeg`` of those frames.

    Returns
    -------
    n_emergencies : int
        Targets with a frame from their stimulus up to (not at) their press, within the frames' first and last.
    n_flagged : int
        Those with ``i`` on such a frame.
    """
    # only emergencies the labelled frames cover from stimulus to pedal can be flagged or missed; one inside a gap
    # of the frame log or a run of frames not ok (none of them counted here) has no frame to be flagged at
    stim, pedal = tr["stim_s"].to_numpy(float), tr["pedal_s"].to_numpy(float)
    held = np.searchsorted(t, pedal, side="left") > np.searchsorted(t, stim, side="left")  # a frame in [stim, pedal)
    covered = (stim >= t[0]) & (pedal <= t[-1]) & held if t.size else np.zeros(len(tr), bool)
    targets = tr[(tr["kind"] == "target") & covered]
    flagged = sum(bool(i[(t >= s) & (t < e)].any()) for s, e in zip(targets["stim_s"], targets["pedal_s"]))
    return int(len(targets)), int(flagged)


__all__ = ["flagged_emergencies", "label_quality"]
