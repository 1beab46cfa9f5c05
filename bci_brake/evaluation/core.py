""":func:`evaluate`: folds → (cached, parallel) training and scoring → results table, summary and report."""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from ..detection import step_samples
from ..driver_calibration import Drive, calibration_windows
from ..pipelines.config import pipeline_signals
from ..recording import Recording
from ..validation import ConfigError, ValidationError, check_count, check_flag, check_output_dir, check_seed, shown
from ..windows import WindowSet, WindowSpec, check_targets, window_parts
from .cache import FoldCache, config_digest, data_fingerprint, strict_json
from .metrics import MIN_SHIFT_S, DetectionRule
from .results import (
    COLUMNS,
    RecordingTruth,
    add_calibration,
    add_chance_of_mean,
    add_event_level,
    add_pooled_leads,
    fold_rows,
    summarize,
)
from .runner import CALIBRATION_S, CALIBRATION_STEP_S, EvalData, FoldTask, run_fold
from .schemes import EvaluationScheme, Fold, as_scheme, check_n_folds, train_test_distance_s
from .signals import signal_comparison

#: The literature baseline every comparison includes unless asked not to.
BASELINE = "lda-haufe"
#: Bumped when the content of a cached fold result changes meaning, or a fold computes it otherwise (2: training
#: drivers' calibration statistics from the first calibration_s of EEG, as a new driver's are read; 3: a
#: re-centred model trained on one subject is re-centred to each held-out subject too).
FOLD_FORMAT = 3


@dataclass
class EvaluationResult:
    """What :func:`evaluate` returns.

    Attributes
    ----------
    results : DataFrame
        One row per subject × pipeline × fold (columns: see :data:`.results.COLUMNS`, plus the scheme's
        :attr:`~.schemes.EvaluationScheme.result_columns`).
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
    scheme: EvaluationScheme | str = "cross",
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
    n_blocks: int | None = None,
    gap_s: float | None = None,
    n_folds: int | None = None,
    step_s: float | None = None,
    rule: DetectionRule | None = None,
    n_permutations: int | None = None,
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
    scheme : EvaluationScheme or {"within", "cross", "online"}
        A :class:`~.schemes.WithinSubject`, :class:`~.schemes.CrossSubject` or :class:`~.schemes.PseudoOnline`
        (``online`` trains as ``cross`` and slides the bundle over the held-out subject's continuous recordings
        every ``step_s``), or its name, built with the scheme options below (:func:`~.schemes.scheme_from_name`).
    out : path-like, optional
        Folder for ``report.html``, ``results.csv``, ``summary.json``, the figure PNGs and the fold cache
        (``.cache/``); nothing is written without it.
    scheduler : str, optional
        ``"local:N"`` or ``"tcp://HOST:PORT"`` to run folds on dask.distributed (see
        :func:`bci_brake.parallel.run_tasks`); default joblib on this machine. A ``tcp://`` scheduler that does
        not answer is refused before the data are read, even if every fold is cached.
    n_jobs : int, optional
        Local fold processes (default: CPU cores, at most the number of folds).
    spec : WindowSpec, optional
        Training/test windows (default ``WindowSpec()``, the shipped pipelines' windows).
    random_state : int
        Seed of training and of the chance surrogates.
    progress : bool
        Progress bars.
    command : str, optional
        The command line to print in the report (the CLI passes its own).
    baseline : bool
        Add :data:`BASELINE` (Haufe 2011 LDA) when absent; a pipeline file of that name whose configuration is
        not the shipped one is then refused.
    subjects : sequence of str, optional
        Evaluate only these subjects (with a path).
    n_blocks, gap_s, n_folds, step_s, rule, n_permutations : optional
        Scheme options with a scheme *name* (see the scheme classes; None: the scheme's default; options of
        other schemes are ignored): ``within`` blocks per subject and train/test gap (s, default the raw window
        length); ``cross``/``online`` GroupKFold folds over subjects instead of leave-one-subject-out;
        ``online`` trace step (s) and alarm rule; label surrogates (circular shifts) per fold and subject for the
        chance level.
        A scheme object carries its own: any of these beside one is a :class:`~bci_brake.validation.ConfigError`.
    report : bool
        Write ``report.html`` and the figures (with `out`).

    Returns
    -------
    EvaluationResult
    """
    t_start = time.perf_counter()
    random_state = check_seed(random_state)
    # "no" would be true: a progress bar shown, a baseline added, a report written that were declined
    progress, baseline, report = (check_flag(v, n) for v, n in ((progress, "progress"), (baseline, "baseline"),
                                                                 (report, "report")))
    if n_jobs is not None:
        n_jobs = check_count(n_jobs, "n_jobs")
    if spec is not None and not isinstance(spec, WindowSpec):
        raise ValidationError(f"spec: expected a WindowSpec, got {type(spec).__name__}")
    options = {"n_blocks": n_blocks, "gap_s": gap_s, "n_folds": n_folds, "step_s": step_s, "rule": rule,
               "n_permutations": n_permutations}
    scheme = as_scheme(scheme, **{k: v for k, v in options.items() if v is not None})  # None: not given
    spec = spec or WindowSpec()
    if spec.anchor == "sliding":
        raise ConfigError("spec: expected event-locked training windows (anchor stimulus or pedal), got sliding")
    from ..parallel import check_scheduler

    check_scheduler(scheduler)  # a typo or a scheduler that does not answer fails now, not after the windows are cut
    if out is not None:
        out = check_output_dir(out)  # likewise an unwritable --out
    names, configs, added = _pipelines(pipelines, baseline)
    check_fold_count(data_or_recordings, subjects, scheme)
    recs, source = _recordings(data_or_recordings, subjects)
    if scheme.scores_traces:  # traces step by whole samples: the step recorded and described is the one run
        step = step_samples(scheme.step_s, recs[0].sfreq) / recs[0].sfreq
        if abs(step - scheme.step_s) > 1e-12:
            scheme = replace(scheme, step_s=step)
    if scheme.name == "online":
        _check_calibration_spans(recs, spec, scheme.step_s)
    card_rules = _card_rules(configs, scheme, recs[0].sfreq) if scheme.scores_traces else {}

    cut = _cut(recs, configs, spec, scheme, progress)
    settings = {**scheme.fold_settings(spec), "calibration_s": CALIBRATION_S, "calibration_step_s": CALIBRATION_STEP_S}
    cache = ({n: FoldCache(out / ".cache", f) for n, f in _fingerprints(cut, configs, recs, spec, scheme).items()}
             if out is not None else None)
    outputs, n_computed = _run_folds(cut, configs, settings, scheme, cache, scheduler, n_jobs, progress,
                                     random_state)
    results, details = _score(cut, outputs, recs, spec, scheme, card_rules, random_state)
    summary = _summary(cut, results, details, configs, settings, scheme, spec, random_state)
    if card_rules:
        summary["settings"]["card_detection_rules"] = {n: r.to_dict() for n, r in card_rules.items()}
        if fitted := _other_threshold_steps(configs, scheme, recs[0].sfreq):
            summary["settings"]["threshold_fitted_step_s"] = fitted

    ws = cut.main.ws
    summary.update({
        "pipelines_evaluated": names,
        "baseline_added": added,
        "data": {"source": source, "n_subjects": len(ws.subjects), "subjects": ws.subjects,
                 "n_recordings": len(recs), "recordings": [r.source or r.key for r in recs],
                 "hours": sum(r.duration_s for r in recs) / 3600.0, "n_windows": ws.class_counts(),
                 "simulated": any(r.simulated for r in recs), "all_simulated": all(r.simulated for r in recs)},
        "simulated": any(r.simulated for r in recs),
        "n_folds": cut.n_folds,
        "n_folds_computed": n_computed,
        "n_folds_cached": len(names) * cut.n_folds - n_computed,
        "libraries": _library_versions(),
        "command": command or _python_command(data_or_recordings, names, scheme),
        "runtime_s": time.perf_counter() - t_start,
    })
    paths = {}
    if out is not None:
        paths = _write_outputs(out, results, summary, details, recs, ws.ch_names, spec, scheme, report)
    return EvaluationResult(results=results, summary=summary, paths=paths, details=details)


@dataclass
class _Cut:
    """The evaluation's windows and folds: one :class:`EvalData` and fold list per distinct training window spec.

    Attributes
    ----------
    datas : dict
        ``{spec key: EvalData}``, the evaluation's own windows under :attr:`key`.
    folds : dict
        ``{spec key: list of Fold}``: the same held-out subjects (and recordings) in every group, under the same
        fold names; within-subject blocks follow each group's own emergencies (:meth:`EvaluationScheme.folds_like`).
    key : str
        The group of the evaluation's own windows.
    key_of : dict
        ``{pipeline: spec key}``: the group of each pipeline's training windows.
    """

    datas: dict[str, EvalData]
    folds: dict[str, list[Fold]]
    key: str
    key_of: dict[str, str]

    @property
    def main(self) -> EvalData:
        return self.datas[self.key]

    @property
    def n_folds(self) -> int:
        """Folds per pipeline."""
        return len(self.folds[self.key])

    def min_distance_s(self) -> float:
        """Smallest distance (s) between the raw extents of a training and a test window over the folds."""
        return min((train_test_distance_s(self.main.ws, self.main.segment, f) for f in self.folds[self.key]),
                   default=np.inf)


def _cut(recs: list[Recording], configs: dict, spec: WindowSpec, scheme: EvaluationScheme, progress: bool) -> _Cut:
    """Windows of every training window group; the scheme's folds on `spec`'s windows, matching ones on the rest."""
    aux = list(dict.fromkeys(a for c in configs.values() for a in c.get("aux_ch_names", [])))
    key_of = {n: _spec_key(_pipeline_spec(c, spec)) for n, c in configs.items()}
    datas = _prepare_groups(recs, _window_groups(configs, spec), scheme.scores_traces, progress, aux, key_of)
    key = _spec_key(spec)
    folds = scheme.folds(datas[key].ws, datas[key].segment)
    group_folds = {k: folds if k == key else scheme.folds_like(folds, d.ws, d.segment) for k, d in datas.items()}
    return _Cut(datas, group_folds, key, key_of)


def _run_folds(cut: _Cut, configs: dict, settings: dict, scheme: EvaluationScheme,
               cache: dict[str, FoldCache] | None, scheduler, n_jobs, progress: bool,
               random_state: int) -> tuple[dict, int]:
    """Every (pipeline, fold) output, from the cache where it is (`cache`: each pipeline's), else run (and cached
    as each finishes).

    Returns
    -------
    outputs : dict
        ``{(pipeline, fold name): fold result}`` (:func:`~.runner.run_fold`).
    n_computed : int
        Folds run (not from the cache).
    """
    from ..parallel import parse_scheduler, run_tasks
    from ..pipelines.cnn import with_resolved_device

    # bci_brake's and the libraries' versions: the report names them as the ones that produced every fold
    libraries = _library_versions()
    # a CNN's "auto" is the device of this machine's workers; a remote cluster's are known only there
    here = parse_scheduler(scheduler)[0] != "tcp"
    digests = {n: config_digest({"pipeline": with_resolved_device(c) if here else c,
                                 "spec": cut.datas[cut.key_of[n]].ws.spec.to_dict(), "seed": random_state,
                                 "settings": settings, "format": FOLD_FORMAT, "libraries": libraries})
               for n, c in configs.items()}
    outputs, pending = {}, []
    for n, c in configs.items():
        for f in cut.folds[cut.key_of[n]]:
            hit = cache[n].load(_safe(n), digests[n], scheme.name, f.name) if cache else None
            if hit is not None:
                outputs[(n, f.name)] = hit
            else:
                pending.append(FoldTask(pipeline=n, config=c, fold=f, random_state=random_state, scheme=scheme,
                                        data_key=cut.key_of[n]))

    def checkpoint(i: int, res: dict) -> None:
        task = pending[i]
        outputs[(task.pipeline, task.fold.name)] = res
        if cache:
            cache[task.pipeline].save(_safe(task.pipeline), digests[task.pipeline], scheme.name, task.fold.name,
                                      res)

    run_tasks(run_fold, pending, scheduler=scheduler, n_jobs=n_jobs, progress=progress,
              desc=f"{scheme.name} folds", on_result=checkpoint, shared=cut.datas)
    return outputs, len(pending)


def _score(cut: _Cut, outputs: dict, recs: list[Recording], spec: WindowSpec, scheme: EvaluationScheme,
           card_rules: dict, random_state: int) -> tuple[pd.DataFrame, dict]:
    """The results table (one row per subject × pipeline × fold) and ``{pipeline: {subject: details}}``.

    A pipeline's stored-threshold metrics follow its card's detection rule (`card_rules`, what a deployed bundle
    does); the event-level curves (:func:`_summary`) sweep thresholds under the scheme's rule."""
    truths = None
    if scheme.scores_traces:  # traces are scored against each recording's events
        truths = [RecordingTruth.from_recording(r, spec.labels, scheme.rule) for r in recs]
    rows, details = [], {n: {} for n in cut.key_of}
    for n, key in cut.key_of.items():
        for f in cut.folds[key]:
            r, d = fold_rows(scheme, n, f, outputs[(n, f.name)], truths, spec.labels,
                             card_rules.get(n, DetectionRule()), scheme.n_permutations, random_state)
            rows.extend(r)
            for s, v in d.items():
                _pool(details[n], s, v)
    return pd.DataFrame(rows, columns=[*COLUMNS, *scheme.result_columns]), details


def _summary(cut: _Cut, results: pd.DataFrame, details: dict, configs: dict, settings: dict,
             scheme: EvaluationScheme, spec: WindowSpec, random_state: int) -> dict:
    """:func:`~.results.summarize` plus the trace metrics (when scored), the scheme and its settings."""
    summary = summarize(results, scheme)
    add_chance_of_mean(summary, details)
    if scheme.scores_traces:
        add_pooled_leads(summary, details)
        add_event_level(summary, details, results, scheme.rule, random_state)
        summary["signal_comparison"] = signal_comparison(details, {n: pipeline_signals(c) for n, c in configs.items()})
        add_calibration(summary, details)
    summary.update({
        "scheme": scheme.name,
        "scheme_description": scheme.describe(spec, cut.n_folds),
        "settings": {**settings, **scheme.scoring_settings(), "random_state": random_state,
                     "window_spec": spec.to_dict(), "min_train_test_distance_s": cut.min_distance_s(),
                     "pipeline_window_specs": {n: cut.datas[k].ws.spec.to_dict() for n, k in cut.key_of.items()
                                               if k != cut.key}},
    })
    return summary


def _pipelines(pipelines, baseline) -> tuple[list[str], dict, bool]:
    """Validated configs keyed by pipeline name (YAML paths become their ``name``), baseline first if added."""
    from ..bundle.card import check_model_name
    from ..pipelines.config import load_pipeline_config

    if isinstance(pipelines, str):
        pipelines = [p.strip() for p in pipelines.split(",") if p.strip()]
    listed = list(pipelines) if isinstance(pipelines, Iterable) else None
    if listed is None or not all(isinstance(p, str | os.PathLike) for p in listed):
        raise ConfigError(f"pipelines: expected a list of pipeline names or YAML paths, got {shown(pipelines)}")
    pipelines = listed
    if not pipelines:
        raise ConfigError("pipelines: expected at least one pipeline, got none")
    configs = {}
    for p in pipelines:  # one named twice is refused, as two files of one name are (not run once without a word)
        config = load_pipeline_config(p)
        check_model_name(config["name"])  # each fold's bundle takes it: refused now, not in the first worker
        if config["name"] in configs:
            raise ConfigError(f"pipelines: expected distinct names, got {config['name']!r} twice")
        if baseline and config["name"] == BASELINE and config != load_pipeline_config(BASELINE):
            # the baseline would not be added, and the edited copy would be compared under the baseline's name
            raise ConfigError(f"pipelines: expected a name other than the baseline's for an edited {BASELINE} (or no "
                              f"added baseline: --no-baseline), got {os.fspath(p)} named {BASELINE!r}")
        configs[config["name"]] = config
    added = bool(baseline) and BASELINE not in configs
    if added:
        configs = {BASELINE: load_pipeline_config(BASELINE), **configs}
    return list(configs), configs, added


def check_fold_count(data, subjects, scheme: EvaluationScheme, name: str = "n_folds") -> None:
    """Refuse more folds over subjects than the dataset at path `data` holds, before any recording is read (the
    folds count the subjects that keep windows, at most these), naming the count `name`. With fewer than two
    subjects the folds' own check, after the read, names what is missing."""
    n_folds = getattr(scheme, "n_folds", None)
    if n_folds is None or not isinstance(data, (str, os.PathLike)) or not Path(data).exists():
        return
    from ..io import dataset_subjects

    chosen = dataset_subjects(data, subjects)
    if chosen is not None and len(chosen) >= 2:  # fewer (or one file): the folds' own check names what is missing
        check_n_folds(n_folds, len(chosen), name)


def _recordings(data, subjects) -> tuple[list[Recording], str]:
    from_path = isinstance(data, (str, os.PathLike))
    if from_path:
        from ..io import read_dataset

        recs = read_dataset(data, subjects=subjects)
    else:
        recs = [data] if isinstance(data, Recording) else list(data) if isinstance(data, Iterable) else []
        if not recs or not all(isinstance(r, Recording) for r in recs):
            raise ValidationError("data: expected a path or a non-empty sequence of Recording, got "
                                  f"{type(data).__name__}")
        if subjects is not None:  # as a path's subjects are chosen: "sub-" optional, an unknown one named
            from ..io import _select

            keep = set(_select(list(dict.fromkeys(r.subject for r in recs)), subjects, None, Path("recordings")))
            recs = [r for r in recs if r.subject in keep]
        # a recording given twice sits on both sides of a fold: within-subject blocks keep a gap only inside one
        # recording, so its copy trains on the very windows tested (AUC 1.0)
        seen = set()
        for rec in recs:  # the same object, or one file read twice (a source may label several made in memory)
            same = {id(rec), *([(str(Path(rec.source).resolve()), rec.key)] if rec.source else [])}
            if same & seen:
                raise ValidationError(f"recordings: expected each recording once, got {rec.key} twice"
                                      + (f" (both {rec.source})" if rec.source else ""))
            seen |= same
    for rec in recs[1:]:  # checked before any window is cut (recordings are cut one at a time), read or given
        if abs(rec.sfreq - recs[0].sfreq) > 1e-6:
            raise ValidationError(f"{rec.key}: expected sfreq {recs[0].sfreq:g} Hz like the first recording "
                                  f"({recs[0].key}), got {rec.sfreq:g}")
    if from_path:
        return recs, str(data)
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


def _check_calibration_spans(recs: list[Recording], spec: WindowSpec, step_s: float) -> None:
    """Refuse, before any training, a subject whose first recording ends within the online scheme's unscored
    calibration seconds (its trace would be empty), and a recording whose trace, scored every `step_s` seconds,
    spans too little for the chance level's surrogates."""
    first = {}
    for rec in recs:
        first.setdefault(rec.subject, rec)
    need = CALIBRATION_S + spec.length_s
    short = [r for r in first.values() if r.duration_s <= need]
    if short:
        r = short[0]
        more = f" ({len(short)} subjects this short)" if len(short) > 1 else ""
        raise ValidationError(f"{r.key}: expected a first recording longer than {need:g} s for --scheme online (its "
                              f"first {CALIBRATION_S:g} s calibrate the held-out driver and are not scored), got "
                              f"{r.duration_s:g} s{more}")
    for rec in recs:  # the chance curve shifts each whole trace by MIN_SHIFT_S or more either way
        skip_s = CALIBRATION_S if first[rec.subject] is rec else 0.0
        scored = rec.duration_s - spec.length_s - skip_s
        if scored < 2 * MIN_SHIFT_S:
            raise ValidationError(f"{rec.key}: expected at least {2 * MIN_SHIFT_S:g} s of scored trace for --scheme "
                                  f"online (its chance level shifts whole traces by {MIN_SHIFT_S:g} s or more), got "
                                  f"{scored:.1f} s")
        # the instants the runner scores: window ends every step, the calibration seconds left out
        n_times = int(round(spec.length_s * rec.sfreq))
        t = np.arange(n_times - 1, rec.raw.n_times, step_samples(step_s, rec.sfreq)) / rec.sfreq
        t = t[t >= skip_s]
        spanned = t[-1] - t[0] if t.size else 0.0
        if spanned < 2 * MIN_SHIFT_S:
            raise ValidationError(f"--step-ms: expected a step that leaves at least {2 * MIN_SHIFT_S:g} s between "
                                  f"the first and last scored instants of {rec.key} ({scored:.1f} s scored), got "
                                  f"{step_s * 1000:g} ms")


def _card_rules(configs: dict, scheme: EvaluationScheme, sfreq: float) -> dict[str, DetectionRule]:
    """Per pipeline, the detection rule its bundle will carry (its threshold's ``k_consecutive``,
    ``refractory_s``, ``evidence_s``, ``cusum_ref``) with the scheme's detection window.

    Raises
    ------
    ValidationError
        A pipeline whose threshold is fitted under a CUSUM at another step than the scheme's (``--step-ms``):
        its stored threshold would not hold on these traces.
    """
    from ..detection import fitted_step_s

    rules = {}
    for name, config in configs.items():
        rule = replace(DetectionRule.from_threshold_rule(config["threshold"]),
                       detect_window_s=scheme.rule.detect_window_s)
        rule.check_step(scheme.step_s, fitted_step_s(config["threshold"]), name=f"{name}: --step-ms", sfreq=sfreq)
        rules[name] = rule
    return rules


def _other_threshold_steps(configs: dict, scheme: EvaluationScheme, sfreq: float) -> dict[str, float]:
    """Per pipeline whose ``far`` threshold was fitted on scores at another step than the scheme's (compared in
    whole samples at `sfreq`, as both are cut): that step as cut, s. Its stored threshold is applied at the scheme's
    step all the same (a CUSUM's is refused, :func:`_card_rules`), where more or fewer scores a minute may cross
    it."""
    from ..detection import fitted_step_s, steps_differ

    steps = {n: fitted_step_s(c["threshold"]) for n, c in configs.items() if c["threshold"]["method"] == "far"}
    return {n: step_samples(s, sfreq) / sfreq for n, s in steps.items() if steps_differ(scheme.step_s, s, sfreq)}


def _window_groups(configs: dict, spec: WindowSpec) -> dict[str, WindowSpec]:
    """The distinct training windows of the pipelines (their ``windows`` over `spec`), `spec`'s own first."""
    groups = {_spec_key(spec): spec}
    for config in configs.values():
        own = _pipeline_spec(config, spec)
        groups.setdefault(_spec_key(own), own)
    return groups


def _prepare_groups(recs: list[Recording], specs: dict, drives: bool, progress: bool, aux: list[str],
                    key_of: dict) -> dict:
    """One :class:`EvalData` per distinct training window spec; all carry the EEG and the `aux` channels any
    pipeline reads (each bundle takes its own rows), and share one list of drives (when `drives`). A refusal of
    a pipeline's own windows (`key_of`: ``{pipeline: spec key}``) names the pipelines that asked for them."""
    ch_names = recs[0].eeg_names
    drives = [Drive.from_recording(r, ch_names, aux) for r in recs] if drives else None
    datas = {}
    for i, (key, s) in enumerate(specs.items()):
        try:
            datas[key] = _prepare(recs, s, progress, ch_names, aux, drives)
        except ValidationError as exc:
            if i == 0:  # the evaluation's own windows: the message stands alone
                raise
            owners = ", ".join(n for n, k in key_of.items() if k == key)
            raise type(exc)(f"{owners} (the pipeline's own windows): {exc}") from exc
    return datas


def _prepare(recs: list[Recording], spec: WindowSpec, progress: bool, ch_names, aux, drives) -> EvalData:
    from tqdm.auto import tqdm

    parts, reference = [], {}
    for rec in tqdm(recs, desc="windows", unit="recording", disable=not progress, leave=False):
        # a recording without target windows is kept (as train keeps it): the set needs some, not each
        parts.extend(window_parts(rec, spec, ch_names, aux_ch_names=aux))
        if rec.subject not in reference:  # the windows ModelBundle.calibrate re-centres on: ending in the first
            # CALIBRATION_S of EEG (a window ending up to one window length later read EEG a driver had not given)
            data = rec.channel_data(list(ch_names), list(aux))
            X = calibration_windows(data, spec.n_times(rec.sfreq), rec.sfreq, CALIBRATION_S)
            reference[rec.subject] = np.ascontiguousarray(X, dtype=np.float32)
    ws = WindowSet.concatenate(parts)
    check_targets(ws)
    segment = np.concatenate([np.full(len(p), i) for i, p in enumerate(parts)])
    return EvalData(ws=ws, segment=segment, drives=drives, rec_subject=[r.subject for r in recs],
                    reference=reference)


def _fingerprints(cut: _Cut, configs: dict, recs, spec, scheme: EvaluationScheme) -> dict[str, str]:
    """Per pipeline, the data fingerprint of what its folds read: its group of training windows and its folds,
    with only the rows of its own channels. The windows carry the channels of every pipeline evaluated, so a
    pipeline reading EMG, or one with its own windows, joining or leaving the comparison must not make the other
    pipelines' cached folds unreachable."""
    from ..pipelines.config import input_channels

    memo, out = {}, {}
    for n, config in configs.items():
        key = cut.key_of[n]
        names = [c for part in input_channels(config, cut.datas[key].ws.ch_names) for c in part]
        if (key, *names) not in memo:
            memo[(key, *names)] = _fingerprint(cut.datas[key], cut.folds[key], names, recs, spec, scheme)
        out[n] = memo[(key, *names)]
    return out


def _fingerprint(data: EvalData, folds: list[Fold], names: list[str], recs, spec, scheme: EvaluationScheme) -> str:
    """:func:`~.cache.data_fingerprint` of `data`'s rows `names` (windows in chunks, calibration windows and
    drives), labels, times, subjects and `folds`."""
    from .runner import _rows

    ws = data.ws
    rows = _rows(ws.input_ch_names, names)

    def arrays():  # one chunk of windows at a time: a copy of the rows of all of them could fill the memory
        for lo in range(0, len(ws), 1024):
            yield ws.X[lo:lo + 1024][:, rows]
        yield from (ws.y, ws.t, ws.subject, data.segment, *(x[:, rows] for x in data.reference.values()))
        for f in folds:
            yield from (f.train, f.test)
        for d in data.drives or []:
            yield from ([d.eeg[r] for r in _rows(list(d.ch_names), names)] if d.ch_names else [d.eeg])

    meta = {"ch_names": names, "sfreq": ws.sfreq, "spec": spec.to_dict(), "windows": ws.spec.to_dict(),
            "scheme": scheme.name, "recordings": data.rec_subject,
            "folds": [[f.name, list(f.test_subjects)] for f in folds],
            # traces are scored against the events, so they are part of the data
            "events": [r.events[["onset", "trial_type"]].to_numpy().tolist() for r in recs]
            if scheme.scores_traces else None}
    return data_fingerprint(arrays(), meta)


def _pool(by_subject: dict, subject: str, d: dict) -> None:
    """Merge a subject's test scores over its folds (within: one entry per block)."""
    if subject not in by_subject:
        by_subject[subject] = dict(d)
        return
    cur = by_subject[subject]
    cur["y"] = np.concatenate([cur["y"], d["y"]])
    cur["p"] = np.concatenate([cur["p"], d["p"]])
    cur["null_auc"] = cur["null_auc"] + d["null_auc"]


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _library_versions() -> dict:
    from ..training import library_versions

    return library_versions()


def _python_command(data, names, scheme) -> str:
    where = str(data) if isinstance(data, (str, os.PathLike)) else "<recordings>"
    return f"bci_brake.evaluation.evaluate({where!r}, pipelines={names!r}, scheme={scheme!r})"


def _write_outputs(out: Path, results, summary, details, recs, ch_names, spec, scheme, report: bool) -> dict:
    import json

    from ..atomic import atomic_write_text
    from .cache import to_jsonable

    paths = {"results": out / "results.csv", "summary": out / "summary.json"}
    # an earlier run's summary and report would sit beside results they do not describe, also when this run is
    # stopped between its files: those written are then this run's, the rest missing
    for stale in [paths["summary"], out / "report.html", *out.glob("fig-*.png")]:
        stale.unlink(missing_ok=True)
    atomic_write_text(paths["results"], results.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(paths["summary"], json.dumps(strict_json(summary), indent=2))
    if report:
        from .report import write_evaluation_report

        paths.update(write_evaluation_report(out, results, to_jsonable(summary), details, recs, ch_names, spec,
                                             scheme))
    return paths
