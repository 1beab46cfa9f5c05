"""Haufe et al. (2011)'s comparison of signals: EEG, EMG, EEG+EMG and the pedal at matched false-alarm rates.

Each evaluated pipeline is one *signal* (``eeg``, ``emg`` or ``eeg+emg``, from its inputs); the pedal is one more
row that detects every emergency at the press by definition (lead 0, no false alarms). At each false-alarm budget
a pipeline's operating point (:func:`~.metrics.operating_index`, the event-level table's rule) gives

- the fraction of emergencies detected strictly before the pedal and the median lead over those;
- the **time gained over the pedal**: per emergency ``max(lead, 0)``, where an emergency the detector misses
  before the pedal gains 0 (the pedal still stops the car); median and mean over all emergencies — Haufe's
  figure of merit (130 ms for EEG+EMG);
- the **gain over EMG** at the same budget: per emergency, this signal's time gained minus the EMG pipeline's
  (the same emergencies, paired), median — positive when it is ahead of EMG alone.

Per subject and pooled over subjects.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .metrics import FA_BUDGETS_PER_MIN, EventCurve, operating_index

#: Budgets (false alarms per minute) of the comparison figure's x axis.
FIGURE_BUDGETS_PER_MIN = np.geomspace(0.05, 5.0, 41)
#: The pedal's own row: every emergency detected at the press.
PEDAL = "pedal"


def gained_ms(curve: EventCurve, budget: float) -> np.ndarray:
    """Time gained over the pedal per emergency (ms, >= 0) at the operating point of `budget`; NaN for all when
    no threshold is within it.

    Returns
    -------
    gained : ndarray, shape (n_emergencies,)
    """
    j = int(operating_index(curve.false_alarms_per_min, budget))
    if j < 0:
        return np.full(curve.n_emergencies, np.nan)
    return np.nan_to_num(np.maximum(curve.lead_ms[j], 0.0), nan=0.0)


def signal_row(curve: EventCurve, budget: float, emg: EventCurve | None) -> dict:
    """One signal at one budget: detection before the pedal, leads, time gained over the pedal and over EMG."""
    j = int(operating_index(curve.false_alarms_per_min, budget))
    gained = gained_ms(curve, budget)
    row = {"budget_per_min": float(budget), "n_emergencies": curve.n_emergencies,
           "false_alarms_per_min": float(curve.false_alarms_per_min[j]) if j >= 0 else float("nan"),
           "before_pedal_pct": float(curve.before_pedal_pct[j]) if j >= 0 else float("nan")}
    lead = curve.lead_ms[j][np.isfinite(curve.lead_ms[j])] if j >= 0 else np.empty(0)
    row["lead_ms_median"] = float(np.median(lead)) if lead.size else float("nan")
    row["gained_ms_median"] = float(np.median(gained)) if j >= 0 and gained.size else float("nan")
    row["gained_ms_mean"] = float(np.mean(gained)) if j >= 0 and gained.size else float("nan")
    row["gain_over_emg_ms_median"] = float("nan")
    if emg is not None and emg.n_emergencies == curve.n_emergencies and j >= 0:
        other = gained_ms(emg, budget)
        if np.isfinite(other).all():
            row["gain_over_emg_ms_median"] = float(np.median(gained - other))
    return row


def pedal_row(n_emergencies: int, budget: float) -> dict:
    """The pedal at any budget: nothing before itself, every emergency at the press, no false alarms."""
    return {"budget_per_min": float(budget), "n_emergencies": int(n_emergencies), "false_alarms_per_min": 0.0,
            "before_pedal_pct": 0.0, "lead_ms_median": 0.0, "gained_ms_median": 0.0, "gained_ms_mean": 0.0,
            "gain_over_emg_ms_median": float("nan")}


def signal_comparison(details: Mapping, signals: Mapping[str, str], budgets=FA_BUDGETS_PER_MIN) -> dict:
    """The comparison of every pipeline and the pedal, pooled and per subject.

    Parameters
    ----------
    details : mapping
        ``{pipeline: {subject: {"event_curve": EventCurve}}}`` (from
        :func:`~.results.add_event_level`).
    signals : mapping
        ``{pipeline: "eeg" | "emg" | "eeg+emg"}``; the first ``emg`` pipeline is the reference of the gain over
        EMG.
    budgets : sequence of float
        False alarms per minute.

    Returns
    -------
    comparison : dict
        ``signals`` (pipeline → signal, ``pedal`` → ``pedal``), ``emg_pipeline`` (or None), ``pooled``
        (``{name: [row per budget]}``, :func:`signal_row`), ``subjects`` (``{name: {subject: [rows]}}``),
        ``figure`` (``budgets_per_min`` and per name the pooled ``gained_ms_median`` and ``before_pedal_pct`` at
        :data:`FIGURE_BUDGETS_PER_MIN`).
    """
    curves = {n: {s: d["event_curve"] for s, d in by_s.items() if "event_curve" in d} for n, by_s in details.items()}
    curves = {n: c for n, c in curves.items() if c}
    emg_name = next((n for n in curves if signals.get(n) == "emg"), None)

    def pooled(by_subject: Mapping) -> EventCurve:
        subjects = sorted(by_subject)
        total = by_subject[subjects[0]]
        for s in subjects[1:]:
            total = total + by_subject[s]
        return total

    pooled_curves = {n: pooled(c) for n, c in curves.items()}
    emg_pooled = pooled_curves.get(emg_name)
    out = {"signals": {**{n: signals.get(n, "eeg") for n in curves}, PEDAL: PEDAL}, "emg_pipeline": emg_name,
           "pooled": {}, "subjects": {}, "figure": {"budgets_per_min": FIGURE_BUDGETS_PER_MIN.tolist()}}
    for n, curve in pooled_curves.items():
        out["pooled"][n] = [signal_row(curve, b, emg_pooled) for b in budgets]
        out["subjects"][n] = {s: [signal_row(c, b, curves[emg_name].get(s) if emg_name else None) for b in budgets]
                              for s, c in curves[n].items()}
        rows = [signal_row(curve, b, None) for b in FIGURE_BUDGETS_PER_MIN]
        out["figure"][n] = {k: [r[k] for r in rows] for k in ("gained_ms_median", "gained_ms_mean",
                                                              "before_pedal_pct")}
    if pooled_curves:
        n_em = next(iter(pooled_curves.values())).n_emergencies
        out["pooled"][PEDAL] = [pedal_row(n_em, b) for b in budgets]
        some = next(iter(curves.values()))
        out["subjects"][PEDAL] = {s: [pedal_row(c.n_emergencies, b) for b in budgets] for s, c in some.items()}
    return out
