"""A self-contained HTML report: figures embedded as base64 PNG, also saved as PNG files next to it.

The header says where the data came from and — prominently — when they are simulated, which libraries
produced the numbers, and the exact command, so a report can be judged without its author.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC
from pathlib import Path

import pandas as pd

from ..atomic import atomic_write_bytes, atomic_write_text, remove_orphans
from ..bundle.card import shown_threshold
from .schemes import EvaluationScheme, as_scheme

SIMULATED_BANNER = "SIMULATED DATA — these numbers describe the bci-brake simulator, not real drivers"
#: The corner mark of every report figure of simulated data.
SIMULATED_MARK = "simulated data"

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
color:#222;line-height:1.4;padding:0 1em}
h1{font-size:1.6em} h2{font-size:1.25em;border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;font-size:.85em;margin:.6em 0} th,td{border:1px solid #ccc;padding:.25em .5em;
text-align:right} th{background:#f3f3f3} td:first-child,th:first-child{text-align:left}
.banner{background:#b00020;color:#fff;font-weight:700;font-size:1.15em;padding:.8em 1em;border-radius:4px;
margin:1em 0;text-align:center}
.note{background:#fff7d6;border-left:4px solid #e0b400;padding:.5em .8em;margin:.8em 0}
figure{margin:1em 0} figcaption{font-size:.85em;color:#555} img{max-width:100%}
code,pre{background:#f6f6f6;padding:.1em .3em;border-radius:3px;font-size:.85em} pre{padding:.6em;overflow-x:auto;
white-space:pre-wrap}
"""


@dataclass
class ReportFigure:
    """A figure with its file stem and caption."""

    name: str
    title: str
    caption: str
    figure: object  # matplotlib.figure.Figure


def png_bytes(fig, dpi: int = 110) -> bytes:
    """The figure rendered as PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def render_html(
    title: str,
    header: Mapping[str, str],
    simulated: bool,
    notes: list[str],
    sections: list[tuple[str, str]],
    figures: list[ReportFigure],
    png: Mapping[str, bytes],
) -> str:
    """The report page.

    Parameters
    ----------
    title : str
    header : mapping
        Label → text rows of the header table (data source, subjects, command, versions, …).
    simulated : bool
        Show :data:`SIMULATED_BANNER`.
    notes : list of str
        Plain-text remarks shown highlighted under the header (e.g. "lda-haufe was added as the baseline").
    sections : list of (heading, html)
        Table sections (already HTML), shown before the figures.
    figures : list of ReportFigure
    png : mapping
        ``figure name → PNG bytes``.
    """
    esc = html.escape
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{esc(title)}</title>",
             f"<style>{_CSS}</style></head><body>", f"<h1>{esc(title)}</h1>"]
    if simulated:
        parts.append(f"<div class='banner'>{esc(SIMULATED_BANNER)}</div>")
    parts.append("<table>")
    for k, v in header.items():
        parts.append(f"<tr><th>{esc(k)}</th><td style='text-align:left'><code>{esc(str(v))}</code></td></tr>")
    parts.append("</table>")
    parts.extend(f"<div class='note'>{esc(n)}</div>" for n in notes)
    for heading, body in sections:
        parts.append(f"<h2>{esc(heading)}</h2>{body}")
    if figures:
        parts.append("<h2>Figures</h2>")
    for f in figures:
        data = base64.b64encode(png[f.name]).decode("ascii")
        parts.append(
            f"<figure id='{esc(f.name)}'><h3>{esc(f.title)}</h3><img alt='{esc(f.title)}' "
            f"src=\"data:image/png;base64,{data}\"><figcaption>{esc(f.caption)}</figcaption></figure>"
        )
    parts.append("</body></html>")
    return "\n".join(parts)


def _missing(value) -> bool:
    """No number: None (a null of ``summary.json`` read back) or NaN (of the summary in memory)."""
    return value is None or value != value


def shown_number(value, fmt: str = "{:.3f}") -> str:
    """`value` formatted with `fmt`, or ``—`` where there is none (None or NaN), as the report's tables, the
    evaluate command and the demo show numbers."""
    return "—" if _missing(value) else fmt.format(value)


def table_html(df: pd.DataFrame, float_format: str = "{:.3f}", index: bool = False) -> str:
    """A DataFrame as an HTML table (floats formatted, NaN shown as —)."""
    def fmt(v):
        return shown_number(v, float_format) if isinstance(v, float) else str(v)

    return df.to_html(index=index, escape=True, formatters={c: fmt for c in df.columns}, border=0, na_rep="—")


def write_report(
    out: str | Path,
    title: str,
    header: Mapping[str, str],
    simulated: bool,
    notes: list[str],
    sections: list[tuple[str, str]],
    figures: list[ReportFigure],
) -> dict[str, Path]:
    """Write ``report.html`` and one ``fig-<name>.png`` per figure into `out`, each atomically; ``fig-*.png``
    files of an earlier report in `out` that this one does not have are removed, so no figure outlives its run.
    When `simulated`, each figure says so in its top right corner.

    Returns
    -------
    paths : dict
        ``{"report": Path, "fig-<name>": Path, ...}``.
    """
    out = Path(out)
    if simulated:  # a figure copied out of the report must still say where its numbers come from
        for f in figures:
            if SIMULATED_MARK not in [t.get_text() for t in f.figure.texts]:  # once, if written twice
                f.figure.text(0.995, 0.995, SIMULATED_MARK, ha="right", va="top", fontsize=7, color="0.35")
    png = {f.name: png_bytes(f.figure) for f in figures}
    paths = {}
    for name, data in png.items():
        paths[f"fig-{name}"] = out / f"fig-{name}.png"
        atomic_write_bytes(paths[f"fig-{name}"], data)
    import matplotlib.pyplot as plt

    for f in figures:  # free the figures' memory (a no-op for figures pyplot does not manage)
        plt.close(f.figure)
    paths["report"] = out / "report.html"
    atomic_write_text(paths["report"], render_html(title, header, simulated, notes, sections, figures, png))
    for stale in set(out.glob("fig-*.png")) - set(paths.values()):
        stale.unlink(missing_ok=True)
    # a killed run's half-written figure is cleared by the next write of that figure, which this run may not make
    remove_orphans(out, r"\.fig-.+\.png\.tmp")
    return paths


def _pm(mean, sd, fmt="{:.3f}") -> str:
    if _missing(mean):
        return "—"
    return fmt.format(mean) + ("" if _missing(sd) else " ± " + fmt.format(sd))


def summary_table(summary: Mapping, scheme: EvaluationScheme | str) -> pd.DataFrame:
    """One row per pipeline: AUC and balanced accuracy (mean ± sd over subjects), chance, and the online figures
    of a `scheme` (object or name) that scores traces."""
    traces = as_scheme(scheme).scores_traces
    rows = []
    for name, e in summary["pipelines"].items():
        row = {
            "pipeline": name,
            "subjects": e["n_subjects"],
            "AUC (mean ± sd)": _pm(e["auc_mean"], e["auc_sd"]),
            "chance of the mean AUC (95th pct.)": _pm(e.get("chance_auc_95_of_mean"), None),
            "chance AUC of one subject (mean of 95th pct.)": _pm(e["chance_auc_95_mean"], None),
            "balanced accuracy": _pm(e["balanced_accuracy_mean"], e["balanced_accuracy_sd"]),
            "threshold (mean)": shown_threshold(e["threshold_mean"]),
            "fit s / fold": _pm(e["fit_s_per_fold"], None, "{:.1f}"),
        }
        if traces:
            # no detection: no lead IQR
            iqr = (f" [{e['lead_ms_iqr_low']:.0f}, {e['lead_ms_iqr_high']:.0f}]"
                   if not _missing(e.get("lead_ms_iqr_low")) else "")
            row.update({
                "before the pedal %": _pm(e["before_pedal_pct"], None, "{:.1f}") + f" of {e['n_emergencies']}",
                "alarm in the detection window %": _pm(e["detected_pct"], None, "{:.1f}"),
                "median lead ms [IQR] (< 0: after the pedal)": _pm(e["lead_ms_median"], None, "{:.0f}") + iqr,
                "false alarms / min": _pm(e["false_alarms_per_min"], None, "{:.2f}"),
                "hard-negative alarms %": _pm(e["hard_negative_alarm_pct"], None, "{:.1f}"),
                "other alarms / min": _pm(e.get("other_alarms_per_min"), None, "{:.2f}")
                + f" ({e.get('n_other_alarms', 0)})",
            })
        rows.append(row)
    return pd.DataFrame(rows)


def _of(n, total) -> str:
    return f" ({n}/{total})" if not _missing(n) and total else ""  # None: summary.json's null


def operating_point_table(summary: Mapping) -> pd.DataFrame:
    """One row per pipeline × false-alarm budget: the pooled event-level operating point and its chance."""
    rows = []
    for name, e in summary["pipelines"].items():
        for q in e.get("event_level", {}).get("pooled", []):
            rows.append({
                "pipeline": name,
                "FA budget / min": f"{q['budget_per_min']:g}",
                "threshold": shown_threshold(q["threshold"]),
                "FA / min": _pm(q["false_alarms_per_min"], None, "{:.2f}"),
                "before pedal %": _pm(q["before_pedal_pct"], None, "{:.1f}")
                + _of(q["n_before_pedal"], q["n_emergencies"]),
                "chance before pedal % (95th)": _pm(q.get("chance_before_pedal_pct"), None, "{:.1f}"),
                "before EMG %": _pm(q["before_emg_pct"], None, "{:.1f}") + _of(q["n_before_emg"], q["n_with_emg"]),
                "chance before EMG % (95th)": _pm(q.get("chance_before_emg_pct"), None, "{:.1f}"),
                "median lead ms": _pm(q["lead_ms_median"], None, "{:.0f}"),
                "other alarms": _pm(q["n_other_alarms"], None, "{:.0f}"),
            })
    return pd.DataFrame(rows)


def signal_table(comparison: Mapping, per_subject: bool = False) -> pd.DataFrame:
    """Rows per signal (pipelines and the pedal; per subject with `per_subject`) × false-alarm budget: detection
    before the pedal, median lead, median time gained over the pedal and over EMG."""
    rows = []
    for name, signal in comparison["signals"].items():
        by = comparison["subjects"].get(name, {}) if per_subject else {"pooled": comparison["pooled"].get(name, [])}
        for subject, points in by.items():
            for q in points:
                rows.append({
                    "signal": signal.upper() if name != "pedal" else "pedal", "pipeline": name, "subject": subject,
                    "FA budget / min": f"{q['budget_per_min']:g}",
                    "FA / min": _pm(q["false_alarms_per_min"], None, "{:.2f}"),
                    "before pedal %": _pm(q["before_pedal_pct"], None, "{:.1f}"),
                    "median lead ms (detected)": _pm(q["lead_ms_median"], None, "{:.0f}"),
                    "median gained over pedal ms": _pm(q["gained_ms_median"], None, "{:.0f}"),
                    "mean gained over pedal ms": _pm(q["gained_ms_mean"], None, "{:.0f}"),
                    "median gain over EMG ms": _pm(q["gain_over_emg_ms_median"], None, "{:.0f}"),
                })
    return pd.DataFrame(rows)


def subject_operating_table(summary: Mapping) -> pd.DataFrame:
    """One row per pipeline × subject: before-pedal %, before-EMG % and median lead (ms) at each budget."""
    rows = []
    for name, e in summary["pipelines"].items():
        for s, points in e.get("event_level", {}).get("subjects", {}).items():
            row = {"pipeline": name, "subject": s}
            for q in points:
                b = f"{q['budget_per_min']:g}/min"
                row[f"{b} pedal %"] = _pm(q["before_pedal_pct"], None, "{:.0f}")
                row[f"{b} EMG %"] = _pm(q["before_emg_pct"], None, "{:.0f}")
                row[f"{b} lead ms"] = _pm(q["lead_ms_median"], None, "{:.0f}")
                row[f"{b} other"] = _pm(q["n_other_alarms"], None, "{:.0f}")
            rows.append(row)
    return pd.DataFrame(rows)


def _pairing_text(unit: str, what: str) -> str:
    if unit == "fold":
        return (f"Unit of pairing: the fold. GroupKFold held out several subjects per fold and scored them with one "
                f"model, so their {what} are not independent; each fold contributes the mean over its subjects.")
    return (f"Unit of pairing: the subject (each held-out subject has its own model(s): leave-one-subject-out or "
            f"within-subject folds), one {what} value per subject.")


def write_evaluation_report(out, results: pd.DataFrame, summary: Mapping, details: Mapping, recordings,
                            ch_names, spec, scheme: EvaluationScheme) -> dict[str, Path]:
    """Assemble and write the evaluation report (tables, figures, header) into `out`.

    Parameters
    ----------
    out : path-like
    results : DataFrame
        :attr:`EvaluationResult.results`.
    summary : mapping
        :attr:`EvaluationResult.summary` (JSON-ready).
    details : mapping
        :attr:`EvaluationResult.details`.
    recordings : sequence of Recording
        The evaluated recordings (for the grand-average ERPs).
    ch_names : sequence of str
        EEG channels of the evaluation.
    spec : WindowSpec
    scheme : EvaluationScheme
        The evaluation's scheme (the online sections and figures are those of a scheme that scores traces).
    """
    from datetime import datetime

    from ..plots import erp_figure
    from . import figures as F
    from .erps import grand_average_erps
    from .results import PEDAL_OFFSETS_S, STIM_OFFSETS_S, subject_scores

    data = summary["data"]
    n_win = data["n_windows"]
    header = {
        "Data source": data["source"] + ("  (simulated)" if data["simulated"] else ""),
        "Subjects": f"{data['n_subjects']}: " + ", ".join(data["subjects"]),
        "Recordings": f"{data['n_recordings']} ({data['hours']:.2f} h)",
        "Windows": f"{n_win.get('1', n_win.get(1, 0))} targets, {n_win.get('0', n_win.get(0, 0))} non-targets",
        "Scheme": scheme.name,
        "Pipelines": ", ".join(summary["pipelines_evaluated"]),
        "Command": summary["command"],
        "Libraries": ", ".join(f"{k} {v}" for k, v in summary["libraries"].items()),
        "Generated": datetime.now(UTC).isoformat(timespec="seconds"),
        "Folds": f"{summary['n_folds']} per pipeline; {summary['n_folds_computed']} computed, "
                 f"{summary['n_folds_cached']} from the cache; {summary['runtime_s']:.0f} s",
    }
    notes = []
    if summary["baseline_added"]:
        notes.append("lda-haufe (the Haufe et al. 2011 LDA baseline) was added to the comparison automatically.")
    notes += own_window_notes(summary)
    auc = subject_scores(results, "auc")
    chance = pd.DataFrame({n: e["chance_auc_95_subjects"] for n, e in summary["pipelines"].items()},
                          index=auc.index, columns=auc.columns, dtype=float)
    stats = pd.DataFrame(summary["stats"])
    sections = [
        ("Scheme", f"<p>{html.escape(summary['scheme_description'])}</p>"),
        ("Summary", table_html(summary_table(summary, scheme))),
        ("Paired comparisons of AUC",
         "<p>Exact sign-flip permutation test for up to 13 pairs, Wilcoxon signed-rank above; mean_diff = a − b; "
         "effect sizes Cohen's d_z and matched-pairs rank-biserial r; p_holm adjusts for all pairs. "
         + html.escape(_pairing_text(summary.get("stats_unit", "subject"), "AUC")) + "</p>"
         + (_tests_html(stats) if len(stats) else "<p>One pipeline: nothing to compare.</p>")),
        ("Per-subject AUC", table_html(auc.rename_axis(columns=None).reset_index())),
    ]
    figs = [
        ReportFigure("subject-auc", "Per-subject AUC per pipeline",
                     "Bars: ROC-AUC of the held-out windows per subject (mean over its folds). Black tick on each "
                     "bar: that pipeline's 95th percentile of the AUC with the labels circularly shifted in time "
                     "(chance); dashed: 0.5.",
                     F.subject_auc_figure(auc, chance)),
        ReportFigure("roc", "ROC curves", "Per pipeline, mean ± sd over subjects of the test-window ROC curve."
                     + (" A subject's curve pools the test windows of all its folds (one model each), so its area "
                        "is not the subject's AUC in the tables, the mean of its folds' AUCs."
                        if results.groupby(["pipeline", "subject"])["fold"].nunique().max() > 1 else ""),
                     F.roc_figure(details)),
    ]
    if scheme.scores_traces:
        online = {m: subject_scores(results, m) for m in ("detected_pct", "lead_ms_median", "false_alarms_per_min",
                                                          "n_other_alarms", "other_alarms_per_min")}
        table = pd.concat(online, axis=1)
        table.columns = [f"{p} {m}" for m, p in table.columns]
        sections.append(("Per-subject online metrics",
                         "<p>At each trace's operating threshold. Other alarms: neither in normal driving nor in a "
                         "detection window of an emergency or hard negative (e.g. just after a press or an "
                         "unanswered emergency); per minute of the time outside both.</p>"
                         + table_html(table.reset_index(), "{:.1f}")))
        if "event_level" in summary:
            sections += _event_level_sections(summary)
        notes += card_rule_notes(summary)
        notes += threshold_step_notes(summary)
        calibration = {n: e["calibration"] for n, e in summary["pipelines"].items() if "calibration" in e}
        notes += no_evidence_notes(summary)
        notes += uncalibrated_notes(summary)
        if calibration:
            sections.append(("Calibration of p", table_html(pd.DataFrame(
                [{"pipeline": n, "mean p": c["mean_p"], "true rate of intention": c["intention_rate"],
                  "mean p / rate": c["mean_p"] / c["intention_rate"] if c["intention_rate"] else float("nan"),
                  "ECE": c["ece"]} for n, c in calibration.items()]), "{:.4f}")))
        comparison = summary.get("signal_comparison")
        if comparison and comparison.get("pooled"):
            sections += _signal_sections(comparison)
            figs.append(ReportFigure(
                "signal-gain", "EEG, EMG, EEG+EMG and the pedal (Haufe 2011)",
                "Per pipeline at each false-alarm budget's operating point: the median over all emergencies of "
                "the time gained over the pedal, max(pedal − first alarm, 0), a miss gaining 0 because the pedal "
                "still brakes (left), and the fraction detected strictly before the pedal (right). The pedal "
                "detects every emergency at the press by definition: 0 ms, 0 % before itself. Red: Haufe 2011's "
                "EEG+EMG, 130 ms.", F.signal_gain_figure(comparison)))
        figs += [
            ReportFigure("event-curve", "Detection before the pedal vs false alarms",
                         "Per pipeline, the pooled fraction of emergencies with an alarm strictly before the pedal "
                         "press at each false-alarm budget's operating point (the table's rule; thick), per subject "
                         "(thin); shaded: median to 95th percentile of the same curve on circularly time-shifted "
                         "traces (chance), dashed its 95th percentile; dotted: the table's budgets.",
                         F.event_curve_figure({n: e["event_level"] for n, e in summary["pipelines"].items()
                                               if "event_level" in e}, details,
                                              summary.get("event_level", {}).get("budgets_per_min", ()))),
            *([ReportFigure("reliability", "Calibration of the scores",
                            "Held-out traces pooled over subjects (after each driver's calibration seconds): the "
                            "rate of instants inside a brake intention (stimulus to pedal press) against the mean "
                            "score, in 10 bins of equal count; dashed: a calibrated probability. Scores of bundles "
                            "without a new-driver calibration are posteriors under equal class priors and lie far "
                            "right of the line by design.",
                            F.reliability_figure(calibration))] if calibration else []),
            ReportFigure("auc-time", "AUC over time",
                         "Sliding-window scores at each time relative to the lead vehicle braking (left) and to "
                         "the pedal press (right), against all normal-driving scores; mean ± sd over subjects.",
                         F.auc_time_figure(details, STIM_OFFSETS_S, PEDAL_OFFSETS_S)),
            ReportFigure("lead-time", "Detection lead time",
                         "Pedal press minus the detecting alarm for every detected emergency (positive = before "
                         "the pedal). Red: Haufe 2011, EEG+EMG 130 ms before the pedal.",
                         F.lead_time_figure(details)),
            ReportFigure("false-alarms", "False alarms",
                         "Alarms during normal driving per minute of it, per subject.",
                         F.false_alarm_figure(online["false_alarms_per_min"])),
        ]
    erps, times = grand_average_erps(recordings, ch_names, spec.labels)
    picks = [c for c in ("Pz", "Cz", "Oz") if c in ch_names] or list(ch_names[:3])
    if erps:
        figs.append(ReportFigure("erp", "Grand-average ERPs",
                                 "Evaluated recordings, zero-phase 0.5-15 Hz (display only), common average "
                                 "reference, baseline -0.2-0 s; mean ± standard error over subjects of each "
                                 "subject's average.", erp_figure(erps, times, ch_names, picks=picks)))
    sections.append(("Files", "<p><code>results.csv</code> (one row per subject × pipeline × fold), "
                              "<code>summary.json</code>, and one PNG per figure next to this page.</p>"))
    title = f"bci-brake evaluation: {scheme.name}"
    return write_report(out, title, header, bool(summary["simulated"]), notes, sections, figs)


def own_window_notes(summary: Mapping) -> list[str]:
    """One note per pipeline trained and tested on its own windows (``pipeline_window_specs``): the scheme
    paragraph describes the evaluation's windows, so its AUC and the paired AUC comparisons with it rest on other
    target windows. The report and the evaluate command show them."""
    notes = []
    scheme_labels = (summary["settings"].get("window_spec") or {}).get("labels") or {}
    for n, w in (summary["settings"].get("pipeline_window_specs") or {}).items():
        end = "pedal press" if w["labels"]["target_end"] == "pedal" else "movement onset"
        # label settings change which windows are targets where the windows themselves may read the same
        labels = "".join(f"; {k} {_setting_text(v)} (the scheme's: {_setting_text(scheme_labels[k])})"
                         for k, v in w["labels"].items() if k != "target_end" and k in scheme_labels
                         and v != scheme_labels[k])
        notes.append(f"{n}: trained and tested on its own windows ({w['context_s']:g} s filter context + "
                     f"{w['window_s']:g} s classified, scored {', '.join(f'{o:g}' for o in w['offsets_s'])} s after "
                     f"each {w['anchor']}, targets up to the {end}{labels}), not those the scheme describes: its "
                     "window AUC, and the paired AUC comparisons with it, rest on other target windows than the other "
                     "pipelines'.")
    return notes


def _setting_text(value) -> str:
    """A label setting as the notes print it: numbers in %g, lists joined by commas."""
    if isinstance(value, list | tuple):
        return ", ".join(map(_setting_text, value)) or "none"
    return f"{value:g}" if isinstance(value, float) else str(value)


def card_rule_notes(summary: Mapping) -> list[str]:
    """One note per pipeline whose card's detection rule, which its stored-threshold metrics follow, is not the
    evaluation's (``card_detection_rules`` against ``detection_rule``), which the event-level curves use. The
    report and the evaluate command show them."""
    curves = summary["settings"].get("detection_rule") or {}
    return [f"{n}: its stored-threshold metrics follow its card's detection rule ({_rule_text(card)}), what its "
            f"bundle does when deployed; the event-level curves use the evaluation's ({_rule_text(curves)})."
            for n, card in summary["settings"].get("card_detection_rules", {}).items() if card != curves]


def no_evidence_notes(summary: Mapping) -> list[str]:
    """One note per pipeline with held-out subjects whose fold's score calibration found no evidence in its
    training drivers' scores (``calibration.no_evidence_subjects``): their p is about the base rate, so their
    alarms do not follow the EEG. The report and the evaluate command show them."""
    return [f"{n}: for held-out subject(s) {', '.join(c['no_evidence_subjects'])} the fold's calibration found no "
            f"evidence in its training drivers' out-of-fold scores, so p is about the base rate there and alarms do "
            f"not follow the EEG." for n, e in summary["pipelines"].items()
            if (c := e.get("calibration") or {}).get("no_evidence_subjects")]


def uncalibrated_notes(summary: Mapping) -> list[str]:
    """One note per pipeline with held-out subjects whose fold's bundle has no new-driver score calibration
    (``calibration.uncalibrated``, with the card's reason: a fold of two training subjects, say): their p is the
    training drivers' posterior, not a probability at the rate of intention, which the calibration table's mean p
    and ECE then show. The report and the evaluate command show them."""
    notes = []
    for n, e in summary["pipelines"].items():
        if uncalibrated := (e.get("calibration") or {}).get("uncalibrated"):
            reasons = "; ".join(sorted(set(uncalibrated.values())))
            notes.append(f"{n}: held-out subject(s) {', '.join(uncalibrated)} were scored without a new-driver score "
                         f"calibration ({reasons}), so p there is the training drivers' posterior, not a probability "
                         f"at the rate of intention; the calibration table's mean p and ECE include those scores.")
    return notes


def threshold_step_notes(summary: Mapping) -> list[str]:
    """One note per pipeline whose stored threshold was fitted on scores at another step than the traces'
    (``threshold_fitted_step_s``): its stored-threshold metrics are not those of the step it was fitted for. The
    report and the evaluate command show them."""
    fitted = summary["settings"].get("threshold_fitted_step_s") or {}
    step_ms = summary["settings"]["step_s"] * 1000 if fitted else None  # only trace schemes have either
    return [f"{n}: its stored threshold was fitted on scores every {s * 1000:g} ms and is applied here to scores "
            f"every {step_ms:g} ms, so its stored-threshold metrics (detections, lead, false alarms) "
            f"are not what its bundle does at {s * 1000:g} ms; the event-level curves set their thresholds at "
            f"{step_ms:g} ms." for n, s in fitted.items()]


def _signal_sections(comparison: Mapping) -> list[tuple[str, str]]:
    esc = html.escape
    emg = comparison.get("emg_pipeline")
    text = ("Haufe et al. 2011 compared EEG, EMG, EEG+EMG and the pedal at matched false-alarm rates. One row per "
            "signal and false-alarm budget (operating points as in the event-level table). Median lead: over the "
            "emergencies detected before the pedal; time gained over the pedal: over all emergencies, a miss "
            "before the pedal gaining 0 (the pedal still brakes); gain over EMG: per emergency, time gained minus "
            + (f"that of {emg} (EMG alone) at the same budget, median" if emg else "EMG alone's (no EMG pipeline "
               "was evaluated)")
            + ". The pedal detects every emergency at the press: 0 ms by definition. Pipelines reading the leg "
            "EMG see the movement itself: their detections are not brain intention alone.")
    sections = [("EEG, EMG, EEG+EMG and the pedal (pooled)", f"<p>{esc(text)}</p>"
                 + table_html(signal_table(comparison).drop(columns="subject")))]
    subj = signal_table(comparison, per_subject=True)
    if len(subj):
        sections.append(("EEG, EMG, EEG+EMG and the pedal per subject", table_html(subj)))
    return sections


def _rule_text(rule: Mapping) -> str:
    """A detection rule's settings in a few words."""
    evidence = (f"CUSUM above {rule['cusum_ref']:g}" if rule.get("cusum_ref") else
                f"mean over {rule['evidence_s'] * 1000:g} ms" if rule.get("evidence_s") else "each step's p")
    return (f"{evidence}, {rule.get('k_consecutive', 1)} step(s) in a row, {rule.get('refractory_s', 2.0):g} s "
            "refractory")


def _event_level_sections(summary: Mapping) -> list[tuple[str, str]]:
    ev = summary["event_level"]
    esc = html.escape
    method = (
        "Thresholds swept over quantiles of each pipeline's held-out scores (one grid per pipeline, so subjects "
        "pool: total detections / total emergencies against total false alarms / total minutes of normal driving "
        "at each threshold). An emergency counts as detected before the pedal when an alarm (the same detection "
        "rule) falls in [lead-vehicle braking, pedal press), before EMG when in [lead-vehicle braking, EMG onset) "
        "(emergencies with an EMG onset only). Each operating point is the lowest threshold whose false alarms "
        "per minute, and those of every higher threshold, are within the budget (sweeping down from the top: "
        "a threshold the score never falls back below raises one alarm per trace and is no operating point); "
        "median lead = pedal − first alarm over the emergencies detected before "
        f"the pedal there. Chance: {ev['n_surrogates']} surrogates, each held-out trace circularly shifted against "
        f"its events by a random offset of at least {ev['min_shift_s']:g} s (whole trials keep their timing), "
        "same curve and operating-point rule; the table gives the 95th percentile of the surrogate detection "
        "rate. The thresholds are set on the held-out traces themselves, so an operating point is the best a "
        "threshold chosen for that budget could do on these drivers; what the stored threshold does is in the "
        "summary table (before the pedal %). Other alarms: neither in normal driving nor in a detection window.")
    sections = [("Event-level operating points (pooled)", f"<p>{esc(method)}</p>"
                 + table_html(operating_point_table(summary)))]
    subj = subject_operating_table(summary)
    if len(subj):
        sections.append(("Per-subject operating points",
                         "<p>Before-pedal %, before-EMG %, median lead (ms) and other alarms at each subject's "
                         "own operating points (its own curve, same rule).</p>"
                         + table_html(subj)))
    stats = pd.DataFrame(summary.get("stats_event_level", []))
    if len(stats):
        b = ev["paired_budget_per_min"]
        sections.append((f"Paired comparisons of detection before the pedal at {b:g} false alarm / min",
                         "<p>Same tests as for AUC. " + esc(_pairing_text(ev.get("stats_unit", "subject"),
                                                                          "detection rate")) + "</p>"
                         + _tests_html(stats)))
    return sections


def _tests_html(stats: pd.DataFrame) -> str:
    """Paired tests as a table, p values in 3 significant digits as the evaluate command prints them: an exact
    test's smallest p (2 / 2**n) would read 0.000 in 3 decimals."""
    return table_html(stats.assign(**{c: [shown_number(v, "{:.3g}") for v in stats[c]] for c in ("p", "p_holm")}))


__all__ = [
    "SIMULATED_BANNER",
    "ReportFigure",
    "card_rule_notes",
    "no_evidence_notes",
    "uncalibrated_notes",
    "png_bytes",
    "operating_point_table",
    "own_window_notes",
    "render_html",
    "subject_operating_table",
    "summary_table",
    "table_html",
    "threshold_step_notes",
    "write_evaluation_report",
    "write_report",
]
