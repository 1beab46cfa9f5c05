""":func:`evaluate`: folds → (cached, parallel) training and scoring → results table, summary and report."""

from __future__ import annotations

import os
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..detection import SCORING_STEP_S
from ..driver_calibration import Drive
from ..pipelines.config import pipeline_signals
from ..recording import Recording
from ..validation import ConfigError, ValidationError, check_output_dir, check_positive
from ..windows import WindowSet, WindowSpec, extract_windows, sliding_windows
from .cache import FoldCache, config_digest, data_fingerprint, strict_json
from .metrics import DetectionRule
from .results import (
    COLUMNS,
    ONLINE_COLUMNS,
    RecordingTruth,
    add_calibration,
    add_event_level,
    add_pooled_leads,
    fold_rows,
    summarize,
)
from .runner import CALIBRATION_S, CALIBRATION_STEP_S, EvalData, FoldTask, run_fold
from .schemes import SCHEMES, Fold, cross_subject_folds, train_test_distance_s, within_subject_folds
from .signals import signal_comparison

#: The literature baseline every comparison includes unless asked not to.
BASELINE = "lda-haufe"
#: Bumped when the content of a cached fold result changes meaning.
FOLD_FORMAT = 1


@dataclass
class EvaluationResult:
    """What :func:`evaluate` returns.

    Attributes
    ----------
    results : DataFrame
        One row per subject × pipeline × fold (columns: see :data:`.results.COLUMNS`, plus
        :data:`.results.ONLINE_COLUMNS` for ``online``).
    summary : dict
        Per pipeline mean ± sd of the metrics, pairwise statistics, data source, settings, versions, command.
    paths : dict
        Written files (``report``, ``results``, ``summary``, ``fig-*``); empty without ``out``.
    details : dict
        ``{pipeline: {subject: {"y", "p", ...}}}``: test labels and scores (and online curves: AUC over time,
        event-level curves) behind the figures.
    """

    results: pd.DataFrame
    summary: dict
    paths: dict = field(default_factory=dict)
    details: dict = field(default_factory=dict)


def evaluate(
    data_or_recordings,
    pipelines: Sequence[str] = ("riemann-xdawn-ts",),
    scheme: str = "cross",
    out: str | os.PathLike | None = None,
    scheduler: str | None = None,
    n_jobs: int | None = None,
    spec: WindowSpec | None = None,
    random_state: int = 0,
    progress: bool = True,
    command: str | None = None,
    *,
    baseline: bool = True,
    subjects: Sequence[str] | None = None,
    n_blocks: int = 5,
    gap_s: float | None = None,
    n_folds: int | None = None,
    step_s: float = SCORING_STEP_S,
    rule: DetectionRule | None = None,
    n_permutations: int = 200,
    report: bool = True,
) -> EvaluationResult:
    """Evaluate pipelines within subjects, across subjects, or pseudo-online.

    Parameters
    ----------
    data_or_recordings : path-like or sequence of Recording
        A BIDS root, one recording file or a folder of BNCI2016_002 .mat files (read with
        :func:`bci_brake.read_dataset`), or recordings already read.
    pipelines : sequence of str
        Pipeline names (``bci_brake.pipelines.list_pipelines()``) or YAML paths.
    scheme : {"within", "cross", "online"}
        See :mod:`bci_brake.evaluation.schemes`; ``online`` trains as ``cross`` and slides the bundle over the
        held-out subject's continuous recordings every `step_s`.
    out : path-like, optional
        Folder for ``report.html``, ``results.csv``, ``summary.json``, the figure PNGs and the fold cache
        (``.cache/``); nothing is written without it.
    scheduler : str, optional
        ``"local:N"`` or ``"tcp://HOST:PORT"`` to run folds on dask.distributed (see
        :func:`bci_brake.parallel.run_tasks`); default joblib on this machine.
    n_jobs : int, optional
        Local fold processes (default: CPU cores, at most the number of folds).
    spec : WindowSpec, optional
        Training/test windows (default ``WindowSpec()``, the shipped pipelines' windows).
    random_state : int
        Seed of training and of the chance permutations.
    progress : bool
        Progress bars.
    command : str, optional
        The command line to print in the report (the CLI passes its own).
    baseline : bool
        Add :data:`BASELINE` (Haufe 2011 LDA) when absent.
    subjects : sequence of str, optional
        Evaluate only these subjects (with a path).
    n_blocks, gap_s : int, float
        ``within``: chronological blocks per subject and the train/test gap (default: the raw window length).
    n_folds : int, optional
        ``cross``/``online``: GroupKFold folds over subjects instead of leave-one-subject-out.
    step_s : float
        ``online``: trace step, seconds.
    rule : DetectionRule, optional
        ``online``: alarm and detection rule.
    n_permutations : int
        Label permutations per fold and subject for the chance level.
    report : bool
        Write ``report.html`` and the figures (with `out`).

    Returns
    -------
    EvaluationResult
    """
    t_start = time.perf_counter()
    if scheme not in SCHEMES:
        raise ConfigError(f"scheme: expected one of {', '.join(SCHEMES)}, got {scheme!r}")
    check_positive(step_s, "step_s")
    if int(n_permutations) != n_permutations or n_permutations < 1:
        raise ConfigError(f"n_permutations: expected a positive integer, got {n_permutations!r}")
    spec = spec or WindowSpec()
    if spec.anchor == "sliding":
        raise ConfigError("spec: expected event-locked training windows (anchor stimulus or pedal), got sliding")
    rule = rule or DetectionRule()
    from ..parallel import parse_scheduler, run_tasks

    parse_scheduler(scheduler)  # a typo fails now, not after the windows are cut
    if out is not None:
        out = check_output_dir(out)  # likewise an unwritable --out
    names, configs, added = _pipelines(pipelines, baseline)
    recs, source = _recordings(data_or_recordings, subjects)
    specs = _window_groups(configs, spec)
    aux = list(dict.fromkeys(a for c in configs.values() for a in c.get("aux_ch_names", [])))
    datas = _prepare_groups(recs, specs, scheme, progress, aux)
    data = datas[_spec_key(spec)]
    folds = _folds(data, scheme, n_blocks, gap_s, n_folds)
    group_folds = {key: folds if key == _spec_key(spec) else _same_folds(folds, d, scheme, n_blocks, gap_s, n_folds)
                   for key, d in datas.items()}

    settings = {"scheme": scheme, "n_blocks": n_blocks if scheme == "within" else None,
                "gap_s": (spec.length_s if gap_s is None else float(gap_s)) if scheme == "within" else None,
                "n_folds": n_folds, "step_s": float(step_s) if scheme == "online" else None,
                "calibration_s": CALIBRATION_S, "calibration_step_s": CALIBRATION_STEP_S}
    cache = None
    if out is not None:
        cache = FoldCache(out / ".cache", _fingerprint(datas, recs, spec, scheme))
    from .. import __version__

    key_of = {n: _spec_key(_pipeline_spec(configs[n], spec)) for n in names}
    digests = {n: config_digest({"pipeline": configs[n], "spec": datas[key_of[n]].ws.spec.to_dict(),
                                 "seed": int(random_state), "settings": settings, "format": FOLD_FORMAT,
                                 "bci_brake": __version__})
               for n in names}
    outputs, pending = {}, []
    for n in names:
        for f in group_folds[key_of[n]]:
            hit = cache.load(_safe(n), digests[n], scheme, f.name) if cache else None
            if hit is not None:
                outputs[(n, f.name)] = hit
            else:
                pending.append(FoldTask(pipeline=n, config=configs[n], fold=f, random_state=int(random_state),
                                        step_s=float(step_s), data_key=key_of[n]))

    def checkpoint(i: int, res: dict) -> None:
        task = pending[i]
        outputs[(task.pipeline, task.fold.name)] = res
        if cache:
            cache.save(_safe(task.pipeline), digests[task.pipeline], scheme, task.fold.name, res)

    run_tasks(run_fold, pending, scheduler=scheduler, n_jobs=n_jobs, progress=progress,
              desc=f"{scheme} folds", on_result=checkpoint, shared=datas)

    truths = [RecordingTruth.from_recording(r, spec.labels, rule) for r in recs] if scheme == "online" else None
    rows, details = [], {n: {} for n in names}
    for n in names:
        for f in group_folds[key_of[n]]:
            r, d = fold_rows(scheme, n, f, outputs[(n, f.name)], truths, spec.labels, rule, n_permutations,
                             random_state)
            rows.extend(r)
            for s, v in d.items():
                _pool(details[n], s, v)
    columns = list(COLUMNS) + (list(ONLINE_COLUMNS) if scheme == "online" else [])
    results = pd.DataFrame(rows, columns=columns)
    summary = summarize(results, scheme)
    if scheme == "online":
        add_pooled_leads(summary, details)
        add_event_level(summary, details, results, rule, random_state)
        summary["signal_comparison"] = signal_comparison(details, {n: pipeline_signals(configs[n]) for n in names})
        add_calibration(summary, details)
    min_gap = min((train_test_distance_s(data.ws, data.segment, f) for f in folds), default=np.inf)
    summary.update({
        "scheme": scheme,
        "scheme_description": describe_scheme(scheme, spec, settings, rule, len(folds)),
        "settings": {**settings, "detection_rule": rule.to_dict() if scheme == "online" else None,
                     "n_permutations": int(n_permutations), "random_state": int(random_state),
                     "window_spec": spec.to_dict(), "min_train_test_distance_s": min_gap,
                     "pipeline_window_specs": {n: datas[key_of[n]].ws.spec.to_dict() for n in names
                                               if key_of[n] != _spec_key(spec)}},
        "pipelines_evaluated": names,
        "baseline_added": added,
        "data": {"source": source, "n_subjects": len(data.ws.subjects), "subjects": data.ws.subjects,
                 "n_recordings": len(recs), "recordings": [r.source or r.key for r in recs],
                 "hours": sum(r.duration_s for r in recs) / 3600.0, "n_windows": data.ws.class_counts(),
                 "simulated": any(r.simulated for r in recs), "all_simulated": all(r.simulated for r in recs)},
        "simulated": any(r.simulated for r in recs),
        "n_folds": len(folds),
        "n_folds_computed": len(pending),
        "n_folds_cached": len(names) * len(folds) - len(pending),
        "libraries": _library_versions(),
        "command": command or _python_command(data_or_recordings, names, scheme),
        "runtime_s": time.perf_counter() - t_start,
    })
    paths = {}
    if out is not None:
        paths = _write_outputs(out, results, summary, details, recs, data.ws.ch_names, spec, report)
    return EvaluationResult(results=results, summary=summary, paths=paths, details=details)


def _pipelines(pipelines, baseline) -> tuple[list[str], dict, bool]:
    """Validated configs keyed by pipeline name (YAML paths become their ``name``), baseline first if added."""
    from ..pipelines.config import load_pipeline_config

    if isinstance(pipelines, str):
        pipelines = [p.strip() for p in pipelines.split(",") if p.strip()]
    if not pipelines:
        raise ConfigError("pipelines: expected at least one pipeline, got none")
    configs = {}
    for p in dict.fromkeys(pipelines):
        config = load_pipeline_config(p)
        if config["name"] in configs:
            raise ConfigError(f"pipelines: expected distinct names, got {config['name']!r} twice")
        configs[config["name"]] = config
    added = bool(baseline) and BASELINE not in configs
    if added:
        configs = {BASELINE: load_pipeline_config(BASELINE), **configs}
    return list(configs), configs, added


def _recordings(data, subjects) -> tuple[list[Recording], str]:
    if isinstance(data, (str, os.PathLike)):
        from ..io import read_dataset

        return read_dataset(data, subjects=subjects), str(data)
    recs = [data] if isinstance(data, Recording) else list(data)
    if not recs or not all(isinstance(r, Recording) for r in recs):
        raise ValidationError("data: expected a path or a non-empty sequence of Recording, got "
                              f"{type(data).__name__}")
    if subjects is not None:
        keep = {str(s) for s in subjects}
        recs = [r for r in recs if r.subject in keep]
        if not recs:
            raise ValidationError(f"subjects: expected some of the recordings' subjects, got {sorted(keep)}")
    sources = [str(Path(r.source).resolve()) for r in recs if r.source]
    if not sources:
        return recs, "in-memory recordings"
    return recs, os.path.commonpath(sources) if len(sources) > 1 else sources[0]


def _pipeline_spec(config: dict, spec: WindowSpec) -> WindowSpec:
    from ..pipelines.config import pipeline_window_spec

    return pipeline_window_spec(config, spec)


def _spec_key(spec: WindowSpec) -> str:
    import json

    return json.dumps(spec.to_dict(), sort_keys=True)


def _window_groups(configs: dict, spec: WindowSpec) -> dict[str, WindowSpec]:
    """The distinct training windows of the pipelines (their ``windows`` over `spec`), `spec`'s own first."""
    groups = {_spec_key(spec): spec}
    for config in configs.values():
        own = _pipeline_spec(config, spec)
        groups.setdefault(_spec_key(own), own)
    return groups


def _prepare_groups(recs: list[Recording], specs: dict, scheme: str, progress: bool, aux: list[str]) -> dict:
    """One :class:`EvalData` per distinct training window spec; all carry the EEG and the `aux` channels any
    pipeline reads (each bundle takes its own rows), and share one list of drives."""
    ch_names = recs[0].eeg_names
    drives = [Drive.from_recording(r, ch_names, aux) for r in recs] if scheme == "online" else None
    return {key: _prepare(recs, s, progress, ch_names, aux, drives) for key, s in specs.items()}


def _prepare(recs: list[Recording], spec: WindowSpec, progress: bool, ch_names, aux, drives) -> EvalData:
    from tqdm.auto import tqdm

    parts, reference = [], {}
    for rec in tqdm(recs, desc="windows", unit="recording", disable=not progress, leave=False):
        parts.append(extract_windows(rec, spec, ch_names, aux_ch_names=aux))
        if rec.subject not in reference:
            X, t, _ = sliding_windows(rec, spec, ch_names, step_s=CALIBRATION_STEP_S, aux_ch_names=aux)
            reference[rec.subject] = np.ascontiguousarray(X[t <= spec.length_s + CALIBRATION_S], dtype=np.float32)
    ws = WindowSet.concatenate(parts)
    segment = np.concatenate([np.full(len(p), i) for i, p in enumerate(parts)])
    return EvalData(ws=ws, segment=segment, drives=drives, rec_subject=[r.subject for r in recs],
                    reference=reference)


def _same_folds(folds: list[Fold], data: EvalData, scheme, n_blocks, gap_s, n_folds) -> list[Fold]:
    """`folds` (cut on the evaluation's windows) for another window group: the same held-out subjects and fold
    names across subjects; within subjects, the group's own chronological blocks."""
    if scheme == "within":
        return _folds(data, scheme, n_blocks, gap_s, n_folds)
    out = []
    for f in folds:
        test = np.isin(data.ws.subject, list(f.test_subjects))
        out.append(Fold(f.scheme, f.name, np.flatnonzero(~test), np.flatnonzero(test), f.test_subjects))
    return out


def _folds(data: EvalData, scheme, n_blocks, gap_s, n_folds) -> list[Fold]:
    if scheme == "within":
        return within_subject_folds(data.ws, data.segment, n_blocks=n_blocks, gap_s=gap_s)
    return cross_subject_folds(data.ws, n_folds=n_folds, scheme=scheme)


def _fingerprint(datas: dict, recs, spec, scheme) -> str:
    arrays, groups = [], []
    for data in datas.values():
        ws = data.ws
        arrays += [ws.X, ws.y, ws.t, ws.subject, data.segment, *data.reference.values()]
        groups.append(ws.spec.to_dict())
    first = next(iter(datas.values()))
    arrays += [d.eeg for d in first.drives or []]
    ws = first.ws
    meta = {"ch_names": ws.ch_names, "sfreq": ws.sfreq, "spec": spec.to_dict(), "scheme": scheme,
            **({"aux_ch_names": ws.aux_ch_names, "groups": groups} if len(datas) > 1 or ws.aux_ch_names else {}),
            "events": [r.events[["onset", "trial_type"]].to_numpy().tolist() for r in recs]
            if scheme == "online" else None}
    return data_fingerprint(arrays, meta)


def _pool(by_subject: dict, subject: str, d: dict) -> None:
    """Merge a subject's test scores over its folds (within: one entry per block)."""
    if subject not in by_subject:
        by_subject[subject] = dict(d)
        return
    cur = by_subject[subject]
    cur["y"] = np.concatenate([cur["y"], d["y"]])
    cur["p"] = np.concatenate([cur["p"], d["p"]])


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _library_versions() -> dict:
    from ..training import library_versions

    return library_versions()


def _python_command(data, names, scheme) -> str:
    where = str(data) if isinstance(data, (str, os.PathLike)) else "<recordings>"
    return f"bci_brake.evaluation.evaluate({where!r}, pipelines={names!r}, scheme={scheme!r})"


def describe_scheme(scheme: str, spec: WindowSpec, settings: dict, rule: DetectionRule, n_folds: int) -> str:
    """One paragraph saying what was held out and how, for the report and summary.json."""
    win = (f"Windows: {spec.context_s:g} s filter context + {spec.window_s:g} s classified, scored "
           f"{', '.join(f'{o:g}' for o in spec.offsets_s)} s after each {spec.anchor} (targets) and every "
           f"{spec.labels.normal_step_s:g} s of normal driving at least {spec.labels.normal_min_distance_s:g} s "
           "from any stimulus or press (non-targets). Thresholds are chosen by each pipeline inside its training "
           "fold (inner cross-validation); test data never reach fitting or threshold selection.")
    recentre = (f" Re-centred pipelines receive the held-out subject's first {CALIBRATION_S:g} s of unlabelled "
                "EEG as reference, as a live session would calibrate; no labels.")
    if scheme == "within":
        return (f"Within-subject: per subject {settings['n_blocks']} chronological blocks with about equal "
                f"emergencies; each block is tested once with a model trained on the subject's other blocks, "
                f"minus a gap of {settings['gap_s']:g} s (the raw window length) between the raw extents of "
                f"training and test windows, so filter context and neighbouring windows cannot leak. "
                f"{n_folds} folds. " + win)
    held = ("leave-one-subject-out" if settings["n_folds"] is None else
            f"GroupKFold over subjects ({settings['n_folds']} folds)")
    text = (f"Cross-subject: {held}; the held-out subject's data never touch training. {n_folds} folds. " + win
            + recentre)
    if scheme == "online":
        text = (f"Pseudo-online: trained as cross-subject ({held}), then the bundle slides over the held-out "
                f"subject's whole continuous recordings every {settings['step_s'] * 1000:g} ms exactly as a live "
                f"session scores (ModelBundle.predict_proba_continuous). An alarm fires when p >= the bundle's "
                f"threshold for {rule.k_consecutive} consecutive step(s), followed by a {rule.refractory_s:g} s "
                f"refractory period; an emergency is detected by the first alarm within "
                f"{rule.detect_window_s:g} s after the lead vehicle braked; lead time = pedal press - alarm "
                f"(positive = before the pedal). False alarms are alarms during normal driving (>= "
                f"{spec.labels.normal_min_distance_s:g} s from any stimulus or press) per minute of it; hard "
                f"negatives (lead vehicle slowing, self-paced braking) are counted separately. " + win + recentre)
    return text


def _write_outputs(out: Path, results, summary, details, recs, ch_names, spec, report: bool) -> dict:
    import json

    from ..atomic import atomic_write_text
    from .cache import to_jsonable

    paths = {"results": out / "results.csv", "summary": out / "summary.json"}
    atomic_write_text(paths["results"], results.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(paths["summary"], json.dumps(strict_json(summary), indent=2))
    if report:
        from .report import write_evaluation_report

        paths.update(write_evaluation_report(out, results, to_jsonable(summary), details, recs, ch_names, spec))
    return paths
