"""From fold outputs to the results table (one row per subject × pipeline × fold) and the summary.

Everything here is cheap and deterministic given the cached fold outputs, so a resumed evaluation computes
exactly the numbers an uninterrupted one does.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from ..events import LabelDefinition, normal_instants, trials
from ..recording import Recording
from .metrics import (
    DetectionRule,
    auc_over_time,
    balanced_accuracy,
    chance_auc,
    lead_summary,
    online_metrics,
    roc_auc,
    scores_at,
)
from .schemes import Fold
from .stats import pairwise_comparisons

#: Offsets (s) of the AUC-over-time curves relative to the stimulus and to the pedal press.
STIM_OFFSETS_S = np.round(np.arange(-0.2, 1.2001, 0.05), 3)
PEDAL_OFFSETS_S = np.round(np.arange(-1.2, 0.2001, 0.05), 3)

ONLINE_COLUMNS = (
    "n_emergencies", "n_detected", "detected_pct", "n_before_pedal", "lead_ms_median", "lead_ms_iqr_low",
    "lead_ms_iqr_high", "n_false_alarms", "normal_minutes", "false_alarms_per_min", "n_hard_negatives",
    "n_hard_negative_alarms",
)
COLUMNS = (
    "scheme", "pipeline", "subject", "fold", "n_train", "n_train_targets", "n_test", "n_test_targets", "auc",
    "balanced_accuracy", "threshold", "chance_auc_95", "fit_s", "score_s",
)


@dataclass(frozen=True)
class RecordingTruth:
    """What the online metrics need from one recording.

    Attributes
    ----------
    subject : str
    events : DataFrame
        The recording's events (for the normal-driving mask).
    stim_s, pedal_s : ndarray, shape (n_emergencies,)
        Targets: stimulus and pedal-press times, seconds.
    hard_windows : ndarray, shape (n_hard, 2)
        ``[start, end]`` s of hard negatives: ``lead_slow`` ``[stim, stim + detect_window_s]``, voluntary
        braking ``[press - detect_window_s, press]``.
    duration_s : float
    sfreq : float
    """

    subject: str
    events: pd.DataFrame
    stim_s: np.ndarray
    pedal_s: np.ndarray
    hard_windows: np.ndarray
    duration_s: float
    sfreq: float

    @classmethod
    def from_recording(cls, rec: Recording, labels: LabelDefinition, rule: DetectionRule) -> RecordingTruth:
        tr = trials(rec.events, labels)
        tgt = tr[tr["kind"] == "target"]
        slow = tr.loc[tr["kind"] == "lead_slow", "stim_s"].to_numpy(float)
        vol = tr.loc[tr["kind"] == "voluntary_brake", "pedal_s"].to_numpy(float)
        w = rule.detect_window_s
        hard = np.concatenate([np.c_[slow, slow + w], np.c_[vol - w, vol]]).reshape(-1, 2)
        return cls(rec.subject, rec.events, tgt["stim_s"].to_numpy(float), tgt["pedal_s"].to_numpy(float),
                   hard[np.argsort(hard[:, 0])], rec.duration_s, rec.sfreq)

    def normal_mask(self, t: np.ndarray, labels: LabelDefinition) -> np.ndarray:
        """True at trace instants `t` that are normal driving (Haufe's non-target definition)."""
        if t.size == 0:
            return np.zeros(0, bool)
        step = float(np.median(np.diff(t))) if t.size > 1 else labels.normal_step_s
        grid = normal_instants(self.events, self.duration_s, replace(labels, normal_step_s=step), start_s=t[0])
        return np.isin(np.round(t * self.sfreq), np.round(grid * self.sfreq))


def _seed(*parts) -> int:
    return zlib.crc32("|".join(map(str, parts)).encode())


def fold_rows(
    scheme: str,
    pipeline: str,
    fold: Fold,
    res: dict,
    truths: list[RecordingTruth] | None = None,
    labels: LabelDefinition = LabelDefinition(),
    rule: DetectionRule = DetectionRule(),
    n_permutations: int = 200,
    random_state: int = 0,
) -> tuple[list[dict], dict]:
    """Metrics of one fold's output, one row per test subject, and the per-subject data figures need.

    Returns
    -------
    rows : list of dict
        :data:`COLUMNS` (+ :data:`ONLINE_COLUMNS` for ``online``).
    details : dict
        ``{subject: {"y", "p", and for online "lead_ms", "auc_stim", "auc_pedal", "detected"}}``.
    """
    test = res["test"]
    subj = np.asarray(test["subject"], dtype=object)
    y_all = np.asarray(test["y"], dtype=int)
    p_all = np.asarray(test["p"], dtype=float)
    thr = float(res["threshold"])
    rows, details = [], {}
    for s in fold.test_subjects:
        m = subj == s
        y, p = y_all[m], p_all[m]
        row = {
            "scheme": scheme, "pipeline": pipeline, "subject": s, "fold": fold.name,
            "n_train": int(res["n_train"]), "n_train_targets": int(res["n_train_targets"]),
            "n_test": int(m.sum()), "n_test_targets": int(y.sum()), "auc": roc_auc(y, p),
            "balanced_accuracy": balanced_accuracy(y, p, thr), "threshold": thr,
            "chance_auc_95": chance_auc(y, p, n_permutations, random_state=_seed(random_state, pipeline, fold.name, s)),
            "fit_s": float(res["fit_s"]), "score_s": float(res["score_s"]),
        }
        detail = {"y": y, "p": p}
        if scheme == "online":
            online, extra = _online_subject(s, res["traces"], truths, labels, rule, thr)
            row.update(online)
            detail.update(extra)
        rows.append(row)
        details[s] = detail
    return rows, details


def _online_subject(subject, traces, truths, labels, rule, thr) -> tuple[dict, dict]:
    parts, pos_stim, pos_pedal, neg = [], [], [], []
    for tr in traces:
        truth = truths[tr["recording"]]
        if truth.subject != subject:
            continue
        t = np.asarray(tr["t"], dtype=float)
        p = np.asarray(tr["p"], dtype=float)
        normal = truth.normal_mask(t, labels)
        parts.append(online_metrics(t, p, thr, truth.stim_s, truth.pedal_s, normal, truth.hard_windows, rule))
        pos_stim.append(scores_at(t, p, truth.stim_s[None, :] + STIM_OFFSETS_S[:, None]))
        pos_pedal.append(scores_at(t, p, truth.pedal_s[None, :] + PEDAL_OFFSETS_S[:, None]))
        neg.append(p[normal])
    n_em = sum(q["n_emergencies"] for q in parts)
    n_det = sum(q["n_detected"] for q in parts)
    n_fa = sum(q["n_false_alarms"] for q in parts)
    minutes = sum(q["normal_minutes"] for q in parts)
    lead = [v for q in parts for v in q["lead_ms"]]
    row = {
        "n_emergencies": n_em,
        "n_detected": n_det,
        "detected_pct": 100.0 * n_det / n_em if n_em else float("nan"),
        "n_before_pedal": sum(q["n_before_pedal"] for q in parts),
        **lead_summary(lead),
        "n_false_alarms": n_fa,
        "normal_minutes": minutes,
        "false_alarms_per_min": n_fa / minutes if minutes > 0 else float("nan"),
        "n_hard_negatives": sum(q["n_hard_negatives"] for q in parts),
        "n_hard_negative_alarms": sum(q["n_hard_negative_alarms"] for q in parts),
    }
    negs = np.concatenate(neg) if neg else np.zeros(0)
    extra = {
        "lead_ms": lead,
        "detected": [d for q in parts for d in q["detected"]],
        "auc_stim": auc_over_time(np.concatenate(pos_stim, axis=1), negs) if parts else
        np.full(STIM_OFFSETS_S.size, np.nan),
        "auc_pedal": auc_over_time(np.concatenate(pos_pedal, axis=1), negs) if parts else
        np.full(PEDAL_OFFSETS_S.size, np.nan),
    }
    return row, extra


def subject_scores(results: pd.DataFrame, metric: str = "auc") -> pd.DataFrame:
    """Subject × pipeline table of `metric` averaged over each subject's folds (pipelines in result order)."""
    order = list(dict.fromkeys(results["pipeline"]))
    subjects = list(dict.fromkeys(results["subject"]))
    table = results.pivot_table(index="subject", columns="pipeline", values=metric, aggfunc="mean", dropna=False)
    return table.reindex(index=subjects, columns=order)


def summarize(results: pd.DataFrame, scheme: str) -> dict:
    """Per pipeline: mean ± sd over subjects of the metrics, pooled online figures, and paired statistics."""
    per_subject = {m: subject_scores(results, m) for m in ("auc", "balanced_accuracy", "chance_auc_95")}
    pipelines = {}
    for name in per_subject["auc"].columns:
        auc = per_subject["auc"][name]
        ba = per_subject["balanced_accuracy"][name]
        entry = {
            "n_subjects": int(auc.notna().sum()),
            "auc_mean": _mean(auc), "auc_sd": _sd(auc),
            "balanced_accuracy_mean": _mean(ba), "balanced_accuracy_sd": _sd(ba),
            "chance_auc_95_mean": _mean(per_subject["chance_auc_95"][name]),
            "chance_auc_theoretical": 0.5,
            "threshold_mean": _mean(results.loc[results["pipeline"] == name, "threshold"]),
            "fit_s_per_fold": _mean(results.loc[results["pipeline"] == name].groupby("fold")["fit_s"].first()),
        }
        if scheme == "online":
            r = results[results["pipeline"] == name]
            n_em, n_det = int(r["n_emergencies"].sum()), int(r["n_detected"].sum())
            minutes = float(r["normal_minutes"].sum())
            entry.update({
                "n_emergencies": n_em,
                "detected_pct": 100.0 * n_det / n_em if n_em else float("nan"),
                "detected_pct_subject_mean": _mean(r["detected_pct"]),
                "detected_pct_subject_sd": _sd(r["detected_pct"]),
                "false_alarms_per_min": float(r["n_false_alarms"].sum()) / minutes if minutes else float("nan"),
                "false_alarms_per_min_subject_mean": _mean(r["false_alarms_per_min"]),
                "false_alarms_per_min_subject_sd": _sd(r["false_alarms_per_min"]),
                "lead_ms_subject_median_mean": _mean(r["lead_ms_median"]),
                "hard_negative_alarm_pct": 100.0 * float(r["n_hard_negative_alarms"].sum())
                / max(1, int(r["n_hard_negatives"].sum())),
                "normal_minutes": minutes,
            })
        pipelines[name] = entry
    return {"pipelines": pipelines, "stats": pairwise_comparisons(per_subject["auc"]).to_dict(orient="records")}


def add_pooled_leads(summary: dict, details: dict) -> None:
    """Pooled lead-time median and IQR over all detected emergencies of each pipeline (online)."""
    for name, by_subject in details.items():
        lead = [v for d in by_subject.values() for v in d.get("lead_ms", [])]
        summary["pipelines"][name].update(lead_summary(lead))
        summary["pipelines"][name]["n_detected"] = len(lead)


def _mean(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.nanmean(x)) if np.isfinite(x).any() else float("nan")


def _sd(x) -> float:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(x.std(ddof=1)) if x.size > 1 else float("nan")


__all__ = [
    "COLUMNS",
    "ONLINE_COLUMNS",
    "PEDAL_OFFSETS_S",
    "STIM_OFFSETS_S",
    "RecordingTruth",
    "add_pooled_leads",
    "fold_rows",
    "subject_scores",
    "summarize",
]
