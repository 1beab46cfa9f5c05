"""Report figures (matplotlib ``Figure`` objects, no pyplot state, so any backend and any thread works).

Every function takes plain tables/arrays from :mod:`.results` and returns a :class:`matplotlib.figure.Figure`.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import numpy as np
import pandas as pd

#: Haufe et al. 2011: EEG+EMG detected emergency braking 130 ms before the pedal.
HAUFE_LEAD_MS = 130.0
FPR_GRID = np.linspace(0, 1, 101)


def _figure(width: float = 7.0, height: float = 3.6, ncols: int = 1):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    return fig, axes


def _auc_floor(values: np.ndarray) -> float:
    """Lower y-limit of an AUC axis: 0.3, or a step below the lowest AUC drawn, so that no bar or curve is cut."""
    values = np.asarray(values, dtype=float)
    low = np.nanmin(values) if np.isfinite(values).any() else 1.0
    return 0.3 if low >= 0.35 else max(0.0, float(np.floor((low - 0.05) * 10) / 10))


def _subject_bars(table: pd.DataFrame, height: float):
    """A figure of grouped bars, one group per subject (row) and one bar per pipeline (column).

    Returns the figure, its axes and the groups' x positions.
    """
    fig, (ax,) = _figure(max(7.0, 0.6 * len(table) + 2.5), height)
    width = 0.8 / max(table.shape[1], 1)
    x = np.arange(len(table))
    for j, name in enumerate(table.columns):
        ax.bar(x - 0.4 + width * (j + 0.5), table[name].to_numpy(float), width, label=name)
    ax.set_xticks(x, [f"sub-{s}" for s in table.index], rotation=45, ha="right")
    return fig, ax, x


def subject_auc_figure(auc: pd.DataFrame, chance: pd.DataFrame):
    """Grouped bars of per-subject AUC per pipeline, each with the pipeline's chance level for the subject.

    Parameters
    ----------
    auc, chance : DataFrame
        Subject × pipeline tables: AUC (:func:`.results.subject_scores`) and each subject's chance level
        (``chance_auc_95_subjects`` of the summary).
    """
    fig, ax, x = _subject_bars(auc, 3.8)
    width = 0.8 / max(auc.shape[1], 1)
    for j, name in enumerate(auc.columns):  # pipelines' chances differ (their own scores, or their own windows)
        left = x - 0.4 + width * j
        ax.hlines(chance[name].reindex(auc.index).to_numpy(float), left, left + width, colors="k", linestyles="-",
                  linewidth=1.5, label="chance (95th pct. of circularly shifted labels)" if j == 0 else None)
    ax.axhline(0.5, color="0.5", linestyle="--", linewidth=1, label="theoretical chance 0.5")
    ax.set_ylim(_auc_floor(auc.to_numpy(float)), 1.0)
    ax.set_ylabel("ROC-AUC")
    ax.set_title("Per-subject AUC")
    ax.legend(fontsize=7, ncols=2, loc="lower left")
    return fig


def roc_figure(details: Mapping[str, Mapping[str, Mapping]]):
    """Per pipeline: mean ± sd over subjects of the ROC curve of the test windows.

    Parameters
    ----------
    details : mapping
        ``{pipeline: {subject: {"y": labels, "p": scores}}}`` (pooled over each subject's folds).
    """
    from .metrics import roc_points

    fig, (ax,) = _figure(4.8, 4.4)
    for name, by_subject in details.items():
        curves = np.array([roc_points(d["y"], d["p"], FPR_GRID) for d in by_subject.values()])
        curves = curves[np.isfinite(curves).all(axis=1)]
        if not len(curves):
            continue
        mean, sd = curves.mean(axis=0), curves.std(axis=0)
        (line,) = ax.plot(FPR_GRID, mean, label=f"{name} (n={len(curves)})")
        ax.fill_between(FPR_GRID, np.clip(mean - sd, 0, 1), np.clip(mean + sd, 0, 1), color=line.get_color(),
                        alpha=0.15)
    ax.plot([0, 1], [0, 1], color="0.5", linestyle="--", linewidth=1)
    ax.set_xlabel("false-positive rate")
    ax.set_ylabel("true-positive rate")
    ax.set_title("ROC (mean ± sd over subjects)")
    ax.legend(fontsize=7, loc="lower right")
    return fig


def auc_time_figure(details: Mapping[str, Mapping[str, Mapping]], stim_offsets_s: np.ndarray,
                    pedal_offsets_s: np.ndarray):
    """Online AUC as a function of time relative to the stimulus (left) and to the pedal press (right).

    Parameters
    ----------
    details : mapping
        ``{pipeline: {subject: {"auc_stim": (n_stim_offsets,), "auc_pedal": (n_pedal_offsets,)}}}``.
    stim_offsets_s, pedal_offsets_s : ndarray
        The offsets of the curves, seconds.
    """
    fig, axes = _figure(9.0, 3.6, ncols=2)
    panels = (("auc_stim", stim_offsets_s, "time from lead-vehicle braking (s)"),
              ("auc_pedal", pedal_offsets_s, "time from pedal press (s)"))
    for ax, (key, offsets, xlabel) in zip(axes, panels):
        drawn = [np.ones(1)]
        for name, by_subject in details.items():
            curves = np.array([np.asarray(d[key], float) for d in by_subject.values()])
            if not curves.size:
                continue
            with warnings.catch_warnings():  # offsets no subject reached: NaN, not a warning
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, sd = np.nanmean(curves, axis=0), np.nanstd(curves, axis=0)
            (line,) = ax.plot(offsets, mean, label=name)
            drawn.append(mean - sd)  # the band's lower edge, not the mean alone, must stay above the floor
            ax.fill_between(offsets, mean - sd, mean + sd, color=line.get_color(), alpha=0.15)
        ax.axhline(0.5, color="0.5", linestyle="--", linewidth=1)
        ax.axvline(0.0, color="k", linewidth=0.8)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("AUC vs normal driving")
        ax.set_ylim(_auc_floor(np.concatenate(drawn)), 1.0)
    axes[0].set_title("Sliding-window AUC (mean ± sd over subjects)")
    axes[0].legend(fontsize=7, loc="upper left")
    return fig


def lead_time_figure(details: Mapping[str, Mapping[str, Mapping]]):
    """Histogram of detection lead times (pedal − alarm, ms; positive = before the pedal) per pipeline."""
    fig, (ax,) = _figure(6.0, 3.6)
    leads = {name: np.array([v for d in by.values() for v in d.get("lead_ms", [])]) for name, by in details.items()}
    values = np.concatenate([v for v in leads.values()] + [np.zeros(0)])
    lo, hi = (min(-200.0, values.min()), max(600.0, values.max())) if values.size else (-200.0, 600.0)
    bins = np.arange(np.floor(lo / 50) * 50, np.ceil(hi / 50) * 50 + 50, 50)
    for name, v in leads.items():
        label = f"{name}: median {np.median(v):.0f} ms (n={v.size})" if v.size else f"{name}: no detections"
        ax.hist(v, bins=bins, alpha=0.5, label=label)
    ax.axvline(0, color="k", linewidth=0.8)
    ax.axvline(HAUFE_LEAD_MS, color="tab:red", linestyle="--", linewidth=1,
               label="Haufe 2011 EEG+EMG: 130 ms before the pedal")
    ax.set_xlabel("lead time: pedal − detection (ms)")
    ax.set_ylabel("emergencies")
    ax.set_title("Detection lead time")
    ax.legend(fontsize=7)
    return fig


def false_alarm_figure(fa_per_min: pd.DataFrame):
    """Grouped bars of false alarms per minute of normal driving, per subject and pipeline.

    Parameters
    ----------
    fa_per_min : DataFrame
        Subject × pipeline table.
    """
    fig, ax, x = _subject_bars(fa_per_min, 3.6)
    ax.axhline(1.0, color="tab:red", linestyle="--", linewidth=1, label="1 per minute")
    ax.set_ylabel("false alarms / min of normal driving")
    ax.set_title("False alarms")
    ax.legend(fontsize=7)
    return fig


def reliability_figure(calibration: Mapping[str, Mapping]):
    """Reliability diagram: observed rate of intention against the mean predicted probability, per pipeline.

    Parameters
    ----------
    calibration : mapping
        ``{pipeline: {"reliability": {"p_mean", "y_rate"}, "ece", "mean_p", "intention_rate"}}`` (pooled over
        the held-out traces).
    """
    fig, (ax,) = _figure(5.2, 4.4)
    hi = 0.0
    for name, c in calibration.items():
        r = c["reliability"]
        ax.plot(r["p_mean"], r["y_rate"], marker="o", label=f"{name} (ECE {c['ece']:.3f}; mean p "
                                                          f"{c['mean_p']:.3f}, rate {c['intention_rate']:.3f})")
        hi = max(hi, max(r["p_mean"]), max(r["y_rate"]))
    hi = max(hi * 1.1, 1e-3)
    ax.plot([0, hi], [0, hi], color="0.5", linestyle="--", linewidth=1, label="perfect calibration")
    ax.set_xlim(0, hi)
    ax.set_ylim(0, hi)
    ax.set_xlabel("mean predicted probability (bin of equal count)")
    ax.set_ylabel("observed rate of intention instants")
    ax.set_title("Reliability of the held-out scores")
    ax.legend(fontsize=7)
    return fig


def event_curve_figure(event_level: Mapping[str, Mapping], details: Mapping[str, Mapping] | None = None,
                       budgets=(0.25, 0.5, 1.0, 2.0)):
    """Detection before the pedal against false alarms per minute of normal driving (log x), per pipeline.

    Each curve is the detection rate at each false-alarm budget's operating point (the report table's rule,
    :func:`.metrics.operating_index`), drawn as steps.

    Parameters
    ----------
    event_level : mapping
        ``{pipeline: summary["pipelines"][pipeline]["event_level"]}``; uses its ``budget_curve``
        (``budgets_per_min``, ``before_pedal_pct``, ``chance_before_pedal_pct_50``, ``chance_before_pedal_pct_95``;
        each shape (n_budgets,)).
    details : mapping, optional
        ``{pipeline: {subject: {"event_budget_curve": (n_budgets,)}}}``: one thin line per subject.
    budgets : sequence of float
        False alarms per minute marked by vertical lines (the table's operating points).
    """
    fig, (ax,) = _figure(6.6, 4.6)
    for name, e in event_level.items():
        bc = e["budget_curve"]
        x = np.asarray(bc["budgets_per_min"], dtype=float)
        (line,) = ax.plot(x, _values(bc["before_pedal_pct"]), linewidth=2, drawstyle="steps-post",
                          label=f"{name} (pooled, {e['n_emergencies']} emergencies)")
        color = line.get_color()
        thin = [d["event_budget_curve"] for d in (details or {}).get(name, {}).values() if "event_budget_curve" in d]
        for k, v in enumerate(thin):
            ax.plot(x, _values(v), color=color, linewidth=0.6, alpha=0.35, drawstyle="steps-post",
                    label=f"{name} per subject" if k == 0 else None)
        c50, c95 = _values(bc["chance_before_pedal_pct_50"]), _values(bc["chance_before_pedal_pct_95"])
        ax.fill_between(x, c50, c95, color=color, alpha=0.15, step="post", linewidth=0,
                        label=f"{name} chance: shifted traces, median to 95th pct.")
        ax.plot(x, c95, color=color, linestyle="--", linewidth=1, drawstyle="steps-post")
    for b in budgets:
        ax.axvline(b, color="0.55", linestyle=":", linewidth=1)
    ax.set_xscale("log")
    ax.set_ylim(0, 100)
    ax.set_xlabel("false-alarm budget / min of normal driving")
    ax.set_ylabel("emergencies detected before the pedal (%)")
    ax.set_title("Detection before the pedal vs false alarms")
    ax.legend(fontsize=7, loc="upper left")
    return fig


def signal_gain_figure(comparison: Mapping):
    """Haufe's figure: time gained over the pedal (left) and detection before it (right) against the false-alarm
    budget, one line per signal (EEG, EMG, EEG+EMG pipelines) and the pedal at 0.

    Parameters
    ----------
    comparison : mapping
        :func:`.signals.signal_comparison` output; uses ``figure`` (``budgets_per_min`` and per pipeline
        ``gained_ms_median``, ``before_pedal_pct``) and ``signals``.
    """
    fig, (left, right) = _figure(10.0, 4.2, ncols=2)
    fg = comparison["figure"]
    x = np.asarray(fg["budgets_per_min"], dtype=float)
    for name, signal in comparison["signals"].items():
        if name == "pedal":
            continue
        label = f"{name} ({signal.upper()})"
        left.plot(x, _values(fg[name]["gained_ms_median"]), linewidth=2, drawstyle="steps-post", label=label)
        right.plot(x, _values(fg[name]["before_pedal_pct"]), linewidth=2, drawstyle="steps-post", label=label)
    for ax in (left, right):
        ax.plot(x, np.zeros_like(x), color="k", linewidth=2, label="pedal (detects at the press)")
        ax.set_xscale("log")
        ax.set_xlabel("false-alarm budget / min of normal driving")
    left.axhline(HAUFE_LEAD_MS, color="tab:red", linestyle="--", linewidth=1, label="Haufe 2011 EEG+EMG: 130 ms")
    left.set_ylabel("median time gained over the pedal (ms)")
    left.set_title("Time gained over the pedal (misses gain 0)")
    right.set_ylim(0, 100)
    right.set_ylabel("emergencies detected before the pedal (%)")
    right.set_title("Detection before the pedal")
    left.legend(fontsize=7, loc="upper left")
    return fig


def _values(v) -> np.ndarray:
    """A JSON-read curve (None for missing) as floats with NaN."""
    return np.array([np.nan if x is None else x for x in np.ravel(np.asarray(v, dtype=object))], dtype=float)


__all__ = [
    "auc_time_figure",
    "event_curve_figure",
    "false_alarm_figure",
    "lead_time_figure",
    "roc_figure",
    "signal_gain_figure",
    "subject_auc_figure",
]
