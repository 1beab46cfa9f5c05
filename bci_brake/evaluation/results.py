"""From fold outputs to the results table (one row per subject × pipeline × fold) and the summary.

Everything here is cheap and deterministic given the cached fold outputs, so a resumed evaluation computes
exactly the numbers an uninterrupted one does.
"""

from __future__ import annotations

import operator
import warnings
import zlib
from dataclasses import dataclass
from functools import reduce

import numpy as np
import pandas as pd

from ..driver_calibration import expected_calibration_error, reliability_curve
from ..events import LabelDefinition, normal_mask, trials
from ..recording import Recording
from ..windows import intention_mask
from .metrics import (
    FA_BUDGETS_PER_MIN,
    MIN_SHIFT_S,
    N_SURROGATES,
    DetectionRule,
    EventTrace,
    auc_over_time,
    balanced_accuracy,
    detection_at_budgets,
    event_curves,
    lead_summary,
    online_metrics,
    operating_points,
    roc_auc,
    scores_at,
    shifted_aucs,
    threshold_grid,
)
from .schemes import ONLINE_COLUMNS, EvaluationScheme, Fold, as_scheme
from .stats import pairing_units, pairwise_comparisons

#: Offsets (s) of the AUC-over-time curves relative to the stimulus and to the pedal press.
STIM_OFFSETS_S = np.round(np.arange(-0.2, 1.2001, 0.05), 3)
PEDAL_OFFSETS_S = np.round(np.arange(-1.2, 0.2001, 0.05), 3)
#: False-alarm budgets (per min) at which the event-level curves are drawn and their chance band computed.
CURVE_BUDGETS_PER_MIN = np.geomspace(0.02, 20.0, 61)
#: The budget (per min) whose detection rate before the pedal the paired event-level tests compare.
PAIRED_BUDGET_PER_MIN = 1.0

#: Columns of every results table; a scheme adds its :attr:`~.schemes.EvaluationScheme.result_columns`
#: (:data:`ONLINE_COLUMNS` for ``online``).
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
    stim_s, pedal_s, emg_s : ndarray, shape (n_emergencies,)
        Targets: stimulus, pedal-press and EMG-onset times, seconds (``emg_s`` NaN where no EMG onset precedes
        the press, see :func:`bci_brake.events.trials`).
    hard_windows : ndarray, shape (n_hard, 2)
        ``[start, end]`` s of the hard negatives the label definition lists (``hard_negatives``; a self-paced
        brake that ``intention="any"`` makes a target is none): ``lead_slow`` ``[stim, stim + detect_window_s]``,
        voluntary braking ``[press - detect_window_s, press]``.
    duration_s : float
    sfreq : float
    """

    subject: str
    events: pd.DataFrame
    stim_s: np.ndarray
    pedal_s: np.ndarray
    emg_s: np.ndarray
    hard_windows: np.ndarray
    duration_s: float
    sfreq: float

    @classmethod
    def from_recording(cls, rec: Recording, labels: LabelDefinition, rule: DetectionRule) -> RecordingTruth:
        tr = trials(rec.events, labels)
        tgt = tr[tr["kind"] == "target"]
        # the hard negatives `labels` lists (y 0): with intention="any" a self-paced brake is a target, and an
        # alarm before it no hard-negative alarm
        neg = tr["y"] == 0
        slow = tr.loc[neg & (tr["kind"] == "lead_slow"), "stim_s"].to_numpy(float)
        vol = tr.loc[neg & (tr["kind"] == "voluntary_brake"), "pedal_s"].to_numpy(float)
        w = rule.detect_window_s
        hard = np.concatenate([np.c_[slow, slow + w], np.c_[vol - w, vol]]).reshape(-1, 2)
        return cls(rec.subject, rec.events, tgt["stim_s"].to_numpy(float), tgt["pedal_s"].to_numpy(float),
                   tgt["emg_s"].to_numpy(float), hard[np.argsort(hard[:, 0])], rec.duration_s, rec.sfreq)

    def normal_mask(self, t: np.ndarray, labels: LabelDefinition) -> np.ndarray:
        """True at trace instants `t` that are normal driving (Haufe's non-target definition)."""
        return normal_mask(self.events, self.duration_s, self.sfreq, t, labels)

    def event_trace(self, t: np.ndarray, p: np.ndarray, threshold: float, labels: LabelDefinition,
                    rule: DetectionRule) -> EventTrace:
        """A score trace of this recording with its emergencies, normal driving and hard negatives.

        Parameters
        ----------
        t, p : ndarray, shape (n,)
            Scored instants (s; may start after a calibration period) and scores.
        threshold : float
            The trace's operating threshold.
        """
        t = np.asarray(t, dtype=float)
        return EventTrace.build(t, p, threshold, self.stim_s, self.pedal_s, self.emg_s, self.normal_mask(t, labels),
                                self.hard_windows, rule)


def _seed(*parts) -> int:
    return zlib.crc32("|".join(map(str, parts)).encode())


def fold_rows(
    scheme: EvaluationScheme | str,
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

    Parameters
    ----------
    scheme : EvaluationScheme or str
        The scheme (or its name) that cut `fold`: it names the rows, and one that scores traces adds the trace
        metrics of `res` (with `truths` and `rule`).
    pipeline : str
    fold : Fold
    res : dict
        The fold's output (:func:`~.runner.run_fold`).
    truths : list of RecordingTruth, optional
        Per recording (trace-scoring schemes).
    labels : LabelDefinition
    rule : DetectionRule
        Alarm rule of the traces at the stored threshold: the pipeline card's.
    n_permutations : int
        Label surrogates (circular shifts) for the chance AUC.
    random_state : int

    Returns
    -------
    rows : list of dict
        :data:`COLUMNS` (+ the scheme's ``result_columns``).
    details : dict
        ``{subject: {"y", "p", and for online "lead_ms", "auc_stim", "auc_pedal", "detected", "event_traces",
        "calibration_carries_evidence", "calibration_missing"}}`` (``event_traces``: one
        :class:`~.metrics.EventTrace` per held-out recording, for :func:`add_event_level`).
    """
    scheme = as_scheme(scheme)
    test = res["test"]
    subj = np.asarray(test["subject"], dtype=object)
    y_all = np.asarray(test["y"], dtype=int)
    p_all = np.asarray(test["p"], dtype=float)
    t_all = np.asarray(test["t"], dtype=float)
    thr = float(res["threshold"])
    rows, details = [], {}
    for s in fold.test_subjects:
        m = subj == s
        y, p = y_all[m], p_all[m]
        null = shifted_aucs(y, p, t_all[m], n_permutations, random_state=_seed(random_state, pipeline, fold.name, s))
        row = {
            "scheme": scheme.name, "pipeline": pipeline, "subject": s, "fold": fold.name,
            "n_train": int(res["n_train"]), "n_train_targets": int(res["n_train_targets"]),
            "n_test": int(m.sum()), "n_test_targets": int(y.sum()), "auc": roc_auc(y, p),
            "balanced_accuracy": balanced_accuracy(y, p, thr), "threshold": thr,
            "chance_auc_95": float(np.quantile(null, 0.95)) if np.isfinite(null).all() else float("nan"),
            "fit_s": float(res["fit_s"]), "score_s": float(res["score_s"]),
        }
        detail = {"y": y, "p": p, "null_auc": [null]}
        if scheme.scores_traces:
            detail["calibration_carries_evidence"] = res.get("calibration_carries_evidence")  # absent in old caches
            detail["calibration_missing"] = res.get("calibration_missing")
            online, extra = _online_subject(s, res["traces"], truths, labels, rule, thr)
            row.update(online)
            detail.update(extra)
        rows.append(row)
        details[s] = detail
    return rows, details


def _online_subject(subject, traces, truths, labels, rule, thr) -> tuple[dict, dict]:
    parts, pos_stim, pos_pedal, neg, events, intent, p_all = [], [], [], [], [], [], []
    for tr in traces:
        truth = truths[tr["recording"]]
        if truth.subject != subject:
            continue
        # a driver-calibrated trace carries its own operating threshold
        ev = truth.event_trace(tr["t"], tr["p"], float(tr.get("threshold", thr)), labels, rule)
        t, p = ev.t, ev.p
        parts.append(online_metrics(t, p, ev.threshold, ev.stim_s, ev.pedal_s, ev.normal, ev.hard_windows, rule))
        pos_stim.append(scores_at(t, p, ev.stim_s[None, :] + STIM_OFFSETS_S[:, None]))
        pos_pedal.append(scores_at(t, p, ev.pedal_s[None, :] + PEDAL_OFFSETS_S[:, None]))
        neg.append(p[ev.normal])
        events.append(ev)
        intent.append(intention_mask(trials(truth.events, labels), t))
        p_all.append(p)
    n_em = sum(q["n_emergencies"] for q in parts)
    n_det = sum(q["n_detected"] for q in parts)
    n_before = sum(q["n_before_pedal"] for q in parts)
    n_fa = sum(q["n_false_alarms"] for q in parts)
    minutes = sum(q["normal_minutes"] for q in parts)
    lead = [v for q in parts for v in q["lead_ms"]]
    n_other = sum(q["n_other_alarms"] for q in parts)
    other_min = sum(q["other_minutes"] for q in parts)
    row = {
        "n_emergencies": n_em,
        "n_detected": n_det,
        "detected_pct": 100.0 * n_det / n_em if n_em else float("nan"),
        "n_before_pedal": n_before,
        "before_pedal_pct": 100.0 * n_before / n_em if n_em else float("nan"),
        **lead_summary(lead),
        "n_false_alarms": n_fa,
        "normal_minutes": minutes,
        "false_alarms_per_min": n_fa / minutes if minutes > 0 else float("nan"),
        "n_hard_negatives": sum(q["n_hard_negatives"] for q in parts),
        "n_hard_negative_alarms": sum(q["n_hard_negative_alarms"] for q in parts),
        "n_other_alarms": n_other,
        "other_minutes": other_min,
        "other_alarms_per_min": n_other / other_min if other_min > 0 else float("nan"),
        "alarm_threshold": float(np.mean([ev.threshold for ev in events])) if events else float("nan"),
    }
    negs = np.concatenate(neg) if neg else np.zeros(0)
    y_int = np.concatenate(intent) if intent else np.zeros(0, int)
    p_cat = np.concatenate(p_all) if p_all else np.zeros(0)
    # how well the scores work as probabilities of intention at the frame rate (calibrated bundles)
    row.update({"intention_rate": float(y_int.mean()) if y_int.size else float("nan"),
                "mean_p": float(p_cat.mean()) if p_cat.size else float("nan"),
                "mean_p_normal": float(negs.mean()) if negs.size else float("nan"),
                "ece": expected_calibration_error(y_int, p_cat)})
    extra = {
        "lead_ms": lead,
        "detected": [d for q in parts for d in q["detected"]],
        "auc_stim": auc_over_time(np.concatenate(pos_stim, axis=1), negs) if parts else
        np.full(STIM_OFFSETS_S.size, np.nan),
        "auc_pedal": auc_over_time(np.concatenate(pos_pedal, axis=1), negs) if parts else
        np.full(PEDAL_OFFSETS_S.size, np.nan),
        "event_traces": events,
        "intention": y_int,
        "p_trace": p_cat,
    }
    return row, extra


def subject_scores(results: pd.DataFrame, metric: str = "auc") -> pd.DataFrame:
    """Subject × pipeline table of `metric` averaged over each subject's folds (pipelines in result order)."""
    order = list(dict.fromkeys(results["pipeline"]))
    subjects = list(dict.fromkeys(results["subject"]))
    table = results.pivot_table(index="subject", columns="pipeline", values=metric, aggfunc="mean", dropna=False)
    return table.reindex(index=subjects, columns=order)


def summarize(results: pd.DataFrame, scheme: EvaluationScheme | str) -> dict:
    """Per pipeline: mean ± sd over subjects of the metrics, pooled online figures, and paired statistics.

    The online figures are those of a `scheme` (object or name) that scores traces.

    The paired tests of AUC run on :func:`~.stats.pairing_units` (subjects, or folds where a fold held out
    several subjects); ``stats_unit`` names the unit.
    """
    scheme = as_scheme(scheme)
    per_subject = {m: subject_scores(results, m) for m in ("auc", "balanced_accuracy")}
    pipelines = {}
    for name in per_subject["auc"].columns:
        auc = per_subject["auc"][name]
        ba = per_subject["balanced_accuracy"][name]
        entry = {
            "n_subjects": int(auc.notna().sum()),
            "auc_mean": _mean(auc), "auc_sd": _sd(auc),
            "balanced_accuracy_mean": _mean(ba), "balanced_accuracy_sd": _sd(ba),
            "chance_auc_theoretical": 0.5,
            "threshold_mean": _mean(results.loc[results["pipeline"] == name, "threshold"]),
            "fit_s_per_fold": _mean(results.loc[results["pipeline"] == name].groupby("fold")["fit_s"].first()),
        }
        if scheme.scores_traces:
            r = results[results["pipeline"] == name]
            n_em, n_det = int(r["n_emergencies"].sum()), int(r["n_detected"].sum())
            n_before = int(r["n_before_pedal"].sum())
            minutes = float(r["normal_minutes"].sum())
            other_min = float(r["other_minutes"].sum())
            entry.update({
                "n_emergencies": n_em,
                "detected_pct": 100.0 * n_det / n_em if n_em else float("nan"),
                "detected_pct_subject_mean": _mean(r["detected_pct"]),
                "detected_pct_subject_sd": _sd(r["detected_pct"]),
                "n_before_pedal": n_before,
                "before_pedal_pct": 100.0 * n_before / n_em if n_em else float("nan"),
                "false_alarms_per_min": float(r["n_false_alarms"].sum()) / minutes if minutes else float("nan"),
                "false_alarms_per_min_subject_mean": _mean(r["false_alarms_per_min"]),
                "false_alarms_per_min_subject_sd": _sd(r["false_alarms_per_min"]),
                "lead_ms_subject_median_mean": _mean(r["lead_ms_median"]),
                "hard_negative_alarm_pct": 100.0 * float(r["n_hard_negative_alarms"].sum()) / n_hard
                if (n_hard := int(r["n_hard_negatives"].sum())) else float("nan"),  # none: no rate, not 0 %
                "normal_minutes": minutes,
                "n_other_alarms": int(r["n_other_alarms"].sum()),
                "other_alarms_per_min": float(r["n_other_alarms"].sum()) / other_min if other_min else float("nan"),
            })
        pipelines[name] = entry
    units, unit = pairing_units(per_subject["auc"], results[["subject", "fold"]])
    return {"pipelines": pipelines, "stats": pairwise_comparisons(units).to_dict(orient="records"),
            "stats_unit": unit}


def add_chance_of_mean(summary: dict, details: dict, quantile: float = 0.95) -> None:
    """Each pipeline's chance levels from the surrogate AUCs (:func:`~.metrics.shifted_aucs`) of its folds.

    A subject's null is the mean over its folds of the folds' surrogate AUCs, surrogate by surrogate, as its AUC
    is the mean of its folds' AUCs. Its `quantile` is the subject's chance (``chance_auc_95_subjects``; their mean
    is ``chance_auc_95_mean``). The mean of the subjects' nulls is the null of the mean AUC over subjects
    (``chance_auc_95_of_mean``), far narrower. A subject with one fold (cross, online) keeps its fold's chance;
    under ``within`` a fold's own 95th percentile would overstate the chance of a mean of several folds.
    """
    for name, by_subject in details.items():
        # a fold with one class has no AUC (and an all-NaN null): the subject's AUC averages the others
        nulls = {s: np.mean(f, axis=0) for s, d in by_subject.items()
                 if (f := [v for v in d["null_auc"] if np.isfinite(v).all()])}
        chance = {s: float(np.quantile(v, quantile)) for s, v in nulls.items()}
        summary["pipelines"][name].update({
            "chance_auc_95_subjects": chance,
            "chance_auc_95_mean": _mean(list(chance.values())),
            "chance_auc_95_of_mean": (float(np.quantile(np.mean(list(nulls.values()), axis=0), quantile))
                                      if nulls else float("nan")),
        })


def add_pooled_leads(summary: dict, details: dict) -> None:
    """Pooled lead-time median and IQR over all detected emergencies of each pipeline (online)."""
    for name, by_subject in details.items():
        lead = [v for d in by_subject.values() for v in d.get("lead_ms", [])]
        summary["pipelines"][name].update(lead_summary(lead))
        summary["pipelines"][name]["n_detected"] = len(lead)


def add_calibration(summary: dict, details: dict) -> None:
    """Pooled calibration of each pipeline's held-out traces (online): mean p over all scored instants beside the
    true rate of intention instants, the expected calibration error, the reliability curve (10 equal-count bins) and
    the held-out subjects whose fold's calibration found no evidence in its training drivers' scores (their p is
    about the base rate everywhere, so their alarms do not follow the EEG), and those whose fold's bundle has no
    score calibration (``uncalibrated``: subject → the card's reason; their p is the training drivers' posterior)."""
    for name, by_subject in details.items():
        y = np.concatenate([d["intention"] for d in by_subject.values() if "intention" in d] or [np.zeros(0)])
        p = np.concatenate([d["p_trace"] for d in by_subject.values() if "p_trace" in d] or [np.zeros(0)])
        if not p.size:
            continue
        summary["pipelines"][name]["calibration"] = {
            "intention_rate": float(y.mean()), "mean_p": float(p.mean()),
            "ece": expected_calibration_error(y, p), "reliability": reliability_curve(y, p),
            "no_evidence_subjects": [s for s, d in by_subject.items() if d.get("calibration_carries_evidence") is False],
            "uncalibrated": {s: d["calibration_missing"] for s, d in by_subject.items()
                             if d.get("calibration_missing")},
        }


def add_event_level(
    summary: dict,
    details: dict,
    results: pd.DataFrame,
    rule: DetectionRule = DetectionRule(),
    random_state: int = 0,
    n_surrogates: int = N_SURROGATES,
    budgets=FA_BUDGETS_PER_MIN,
) -> None:
    """Event-level curves of each pipeline (online): per subject and pooled, operating points, chance, tests.

    Thresholds are one grid per pipeline (:func:`~.metrics.threshold_grid` of all its held-out scores after
    the rule's evidence accumulation, :meth:`~bci_brake.detection.DetectionRule.evidence`), so the
    pooled curve is total detections / total emergencies against total false alarms / total normal-driving
    minutes at each common threshold. Surrogate ``r`` shifts every trace by its own random offset; the offsets
    depend on the seed, subject and recording only, so all pipelines are shifted alike.

    Parameters
    ----------
    summary : dict
        :func:`summarize` output; gains ``summary["pipelines"][name]["event_level"]`` with ``pooled`` (operating
        points with chance, :func:`~.metrics.operating_points`), ``subjects`` (``{subject: operating points}``),
        ``curve`` (pooled ``thresholds``, ``false_alarms_per_min``, ``before_pedal_pct``, ``before_emg_pct`` over
        the grid), ``budget_curve`` (``budgets_per_min`` = :data:`CURVE_BUDGETS_PER_MIN`, pooled
        ``before_pedal_pct`` at each, and the surrogates' median and 95th percentile there); ``event_level``
        (settings) and ``stats_event_level`` (paired tests of detection before the pedal at
        :data:`PAIRED_BUDGET_PER_MIN`, on the units :func:`~.stats.pairing_units` picks).
    details : dict
        ``{pipeline: {subject: {"event_traces": [...], ...}}}`` from :func:`fold_rows`; each subject gains
        ``event_curve`` (:class:`~.metrics.EventCurve`) and ``event_budget_curve`` (before-pedal % at
        :data:`CURVE_BUDGETS_PER_MIN`, shape (n_budgets,)).
    results : DataFrame
        The results table (its ``subject`` and ``fold`` columns give the pairing units).
    rule : DetectionRule
    random_state : int
        Seed of the surrogate shifts.
    n_surrogates : int
    budgets : sequence of float
        False alarms per minute of the operating points.
    """
    at_budget = {}
    for name, by_subject in details.items():
        traces = {s: d["event_traces"] for s, d in by_subject.items() if d.get("event_traces")}
        if not traces:
            continue
        # alarms threshold the rule's accumulated evidence, so its values set the grid
        grid = threshold_grid(np.concatenate([rule.evidence(ev.p, ev.step_s) for evs in traces.values() for ev in evs]))
        curves, surrogates = {}, {}
        for s, evs in traces.items():
            parts = [event_curves(ev, grid, rule, n_surrogates, MIN_SHIFT_S, _seed(random_state, s, i, "surrogates"))
                     for i, ev in enumerate(evs)]
            curves[s] = reduce(operator.add, (c for c, _ in parts))
            surrogates[s] = reduce(operator.add, (c for _, c in parts))
            by_subject[s]["event_curve"] = curves[s]
            by_subject[s]["event_budget_curve"] = detection_at_budgets(
                curves[s].false_alarms_per_min, curves[s].before_pedal_pct, CURVE_BUDGETS_PER_MIN)
        pooled = reduce(operator.add, curves.values())
        pooled_chance = reduce(operator.add, surrogates.values())
        chance = detection_at_budgets(pooled_chance.false_alarms_per_min, pooled_chance.before_pedal_pct,
                                      CURVE_BUDGETS_PER_MIN)
        subjects = {s: operating_points(c, budgets, surrogates[s]) for s, c in curves.items()}
        summary["pipelines"][name]["event_level"] = {
            "pooled": operating_points(pooled, budgets, pooled_chance),
            "subjects": subjects,
            "curve": {"thresholds": grid, "false_alarms_per_min": pooled.false_alarms_per_min,
                      "before_pedal_pct": pooled.before_pedal_pct, "before_emg_pct": pooled.before_emg_pct},
            "budget_curve": {
                "budgets_per_min": CURVE_BUDGETS_PER_MIN,
                "before_pedal_pct": detection_at_budgets(pooled.false_alarms_per_min, pooled.before_pedal_pct,
                                                         CURVE_BUDGETS_PER_MIN),
                "chance_before_pedal_pct_50": _nanquantile(chance, 0.5),
                "chance_before_pedal_pct_95": _nanquantile(chance, 0.95),
            },
            "n_emergencies": pooled.n_emergencies,
            "n_with_emg": pooled.n_with_emg,
            "normal_minutes": pooled.normal_minutes,
        }
        at_budget[name] = {s: operating_points(c, [PAIRED_BUDGET_PER_MIN])[0]["before_pedal_pct"]
                           for s, c in curves.items()}
    summary["event_level"] = {"budgets_per_min": [float(b) for b in budgets], "n_surrogates": int(n_surrogates),
                              "min_shift_s": MIN_SHIFT_S, "chance_quantile": 0.95,
                              "paired_budget_per_min": PAIRED_BUDGET_PER_MIN}
    scores = pd.DataFrame(at_budget).reindex(columns=[n for n in details if n in at_budget])
    if scores.shape[1] > 1:
        units, unit = pairing_units(scores, results[["subject", "fold"]])
        summary["stats_event_level"] = pairwise_comparisons(units).to_dict(orient="records")
        summary["event_level"]["stats_unit"] = unit
    else:
        summary["stats_event_level"] = []


def _nanquantile(x: np.ndarray, q: float) -> np.ndarray:
    """Quantile over axis 0 ignoring NaN (budgets no surrogate reached stay NaN, silently)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanquantile(x, q, axis=0)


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
    "CURVE_BUDGETS_PER_MIN",
    "PAIRED_BUDGET_PER_MIN",
    "PEDAL_OFFSETS_S",
    "STIM_OFFSETS_S",
    "RecordingTruth",
    "add_chance_of_mean",
    "add_event_level",
    "add_pooled_leads",
    "fold_rows",
    "subject_scores",
    "summarize",
]
