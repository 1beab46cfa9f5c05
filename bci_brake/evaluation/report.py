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

from ..atomic import atomic_write_bytes, atomic_write_text

SIMULATED_BANNER = "SIMULATED DATA — these numbers describe the bci-brake simulator, not real drivers"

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


def table_html(df: pd.DataFrame, float_format: str = "{:.3f}", index: bool = False) -> str:
    """A DataFrame as an HTML table (floats formatted, NaN shown as —)."""
    def fmt(v):
        if isinstance(v, float):
            return "—" if v != v else float_format.format(v)
        return str(v)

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
    """Write ``report.html`` and one ``fig-<name>.png`` per figure into `out`, each atomically.

    Returns
    -------
    paths : dict
        ``{"report": Path, "fig-<name>": Path, ...}``.
    """
    out = Path(out)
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
    return paths


def _pm(mean, sd, fmt="{:.3f}") -> str:
    if mean is None or mean != mean:
        return "—"
    return fmt.format(mean) + ("" if sd is None or sd != sd else " ± " + fmt.format(sd))


def summary_table(summary: Mapping, scheme: str) -> pd.DataFrame:
    """One row per pipeline: AUC and balanced accuracy (mean ± sd over subjects), chance, online figures."""
    rows = []
    for name, e in summary["pipelines"].items():
        row = {
            "pipeline": name,
            "subjects": e["n_subjects"],
            "AUC (mean ± sd)": _pm(e["auc_mean"], e["auc_sd"]),
            "chance AUC (95th pct.)": _pm(e["chance_auc_95_mean"], None),
            "balanced accuracy": _pm(e["balanced_accuracy_mean"], e["balanced_accuracy_sd"]),
            "threshold (mean)": _pm(e["threshold_mean"], None),
            "fit s / fold": _pm(e["fit_s_per_fold"], None, "{:.1f}"),
        }
        if scheme == "online":
            iqr = (f" [{e['lead_ms_iqr_low']:.0f}, {e['lead_ms_iqr_high']:.0f}]"
                   if e.get("lead_ms_iqr_low") == e.get("lead_ms_iqr_low") else "")
            row.update({
                "detected %": _pm(e["detected_pct"], None, "{:.1f}") + f" of {e['n_emergencies']}",
                "median lead ms [IQR]": _pm(e["lead_ms_median"], None, "{:.0f}") + iqr,
                "false alarms / min": _pm(e["false_alarms_per_min"], None, "{:.2f}"),
                "hard-negative alarms %": _pm(e["hard_negative_alarm_pct"], None, "{:.1f}"),
            })
        rows.append(row)
    return pd.DataFrame(rows)


def write_evaluation_report(out, results: pd.DataFrame, summary: Mapping, details: Mapping, recordings,
                            ch_names, spec) -> dict[str, Path]:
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
    """
    from datetime import datetime

    from ..plots import erp_figure
    from . import figures as F
    from .erps import grand_average_erps
    from .results import PEDAL_OFFSETS_S, STIM_OFFSETS_S, subject_scores

    scheme = summary["scheme"]
    data = summary["data"]
    n_win = data["n_windows"]
    header = {
        "Data source": data["source"] + ("  (simulated)" if data["simulated"] else ""),
        "Subjects": f"{data['n_subjects']}: " + ", ".join(data["subjects"]),
        "Recordings": f"{data['n_recordings']} ({data['hours']:.2f} h)",
        "Windows": f"{n_win.get('1', n_win.get(1, 0))} targets, {n_win.get('0', n_win.get(0, 0))} non-targets",
        "Scheme": scheme,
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
    auc = subject_scores(results, "auc")
    chance = subject_scores(results, "chance_auc_95")
    stats = pd.DataFrame(summary["stats"])
    sections = [
        ("Scheme", f"<p>{html.escape(summary['scheme_description'])}</p>"),
        ("Summary", table_html(summary_table(summary, scheme))),
        ("Paired comparisons of per-subject AUC",
         "<p>Exact sign-flip permutation test for up to 13 subjects, Wilcoxon signed-rank above; mean_diff = a − b; "
         "effect sizes Cohen's d_z and matched-pairs rank-biserial r; p_holm adjusts for all pairs.</p>"
         + (table_html(stats) if len(stats) else "<p>One pipeline: nothing to compare.</p>")),
        ("Per-subject AUC", table_html(auc.reset_index().rename(columns={"subject": "subject"}))),
    ]
    figs = [
        ReportFigure("subject-auc", "Per-subject AUC per pipeline",
                     "Bars: ROC-AUC of the held-out windows per subject (mean over its folds). Black ticks: the "
                     "95th percentile of the AUC under label permutation (chance); dashed: 0.5.",
                     F.subject_auc_figure(auc, chance)),
        ReportFigure("roc", "ROC curves", "Per pipeline, mean ± sd over subjects of the test-window ROC curve.",
                     F.roc_figure(details)),
    ]
    if scheme == "online":
        online = {m: subject_scores(results, m) for m in ("detected_pct", "lead_ms_median", "false_alarms_per_min")}
        table = pd.concat(online, axis=1)
        table.columns = [f"{p} {m}" for m, p in table.columns]
        sections.append(("Per-subject online metrics", table_html(table.reset_index(), "{:.1f}")))
        figs += [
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
    title = f"bci-brake evaluation: {scheme}"
    return write_report(out, title, header, bool(summary["simulated"]), notes, sections, figs)


__all__ = [
    "SIMULATED_BANNER",
    "ReportFigure",
    "png_bytes",
    "render_html",
    "summary_table",
    "table_html",
    "write_evaluation_report",
    "write_report",
]
