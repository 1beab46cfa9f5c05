"""``train()``: windows + a pipeline name → a :class:`~bci_brake.bundle.ModelBundle` with its model card.

Steps: validate the windows; build the pipeline's causal :class:`~bci_brake.preprocessing.Preprocessor` and
preprocess once; run the inner cross-validation (subjects as folds with at least three subjects, else
consecutive time blocks with a gap, see :func:`~bci_brake.pipelines.splits.inner_splits`) to get out-of-fold
probabilities; report their ROC AUC per fold and choose the threshold on them only; refit on all windows; write
the card.
"""

from __future__ import annotations

import functools
import hashlib
import time
from collections.abc import Sequence
from datetime import UTC, datetime

import numpy as np

from ..detection import step_samples
from ..threads import fixed_blas
from ..validation import (
    BciBrakeError,
    ConfigError,
    TooFewTargetsError,
    ValidationError,
    check_flag,
    check_positive,
    check_recording,
    check_seed,
    check_sfreq,
    check_windows,
    shown,
)

#: Packages whose versions every card records.
LIBRARIES = ("numpy", "scipy", "scikit-learn", "pyriemann", "torch", "braindecode", "mne", "skops")

CLASSES = {
    "0": "no brake intention: normal driving at least 3 s from any stimulus or press, and hard negatives "
         "(lead vehicle slowing without emergency, self-paced braking)",
    "1": "brake intention: window scored between an emergency stimulus (lead vehicle braking) and the driver's "
         "pedal press",
}


def library_versions() -> dict[str, str]:
    """Installed versions of bci_brake and :data:`LIBRARIES` (``"not installed"`` where absent), a copy of those
    read once per process (eight package lookups, which `label` made once per recording)."""
    return dict(_installed_versions())


@functools.cache
def _installed_versions() -> dict[str, str]:
    from importlib import metadata

    from .. import __version__

    out = {"bci_brake": __version__}
    for name in LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def data_fingerprint(X: np.ndarray, y: np.ndarray, subject: np.ndarray) -> str:
    """sha256 over the raw window bytes (float32, C order), the labels (int64) and the subject ids."""
    h = hashlib.sha256()
    X = np.asarray(X, dtype=np.float32)
    for lo in range(0, len(X), 1024):
        h.update(np.ascontiguousarray(X[lo:lo + 1024]).tobytes())
    h.update(np.asarray(y, dtype=np.int64).tobytes())
    h.update("\x00".join(map(str, subject)).encode("utf-8"))
    return h.hexdigest()


def _check_windowset(ws) -> None:
    # the check every bundle applies to what it scores: a model must accept its own training windows
    check_windows(ws.X, len(ws.input_ch_names), ws.spec.n_times(ws.sfreq))
    n = len(ws.X)
    for name in ("y", "t", "subject", "session"):  # a hand-built set: one entry per window, or the folds mix them
        value = getattr(ws, name)
        if not isinstance(value, np.ndarray) or value.shape != (n,):
            got = f"shape {value.shape}" if isinstance(value, np.ndarray) else type(value).__name__
            raise ValidationError(f"windows.{name}: expected an array of shape ({n},), one entry per window of X, "
                                  f"got {got}")
    counts = ws.class_counts()
    if set(counts) != {0, 1}:
        raise ValidationError(f"windows: expected targets (1) and non-targets (0), got classes {sorted(counts)}")


def _check_training_windows(spec, wanted, pipeline: str) -> None:
    """Refuse windows cut otherwise than the pipeline's own ``windows`` section says: the same pipeline name would
    give another model here than through the CLI and evaluation, which cut them as the section says."""
    def flat(d):
        return {**{k: v for k, v in d.items() if k != "labels"}, **{f"labels.{k}": v for k, v in d["labels"].items()}}

    got, want = flat(spec.to_dict()), flat(wanted.to_dict())
    differ = [f"{k} {shown(got.get(k))} (expected {shown(want[k])})" for k in want if got.get(k) != want[k]]
    if differ:
        raise ConfigError(f"{pipeline}: expected windows cut with the pipeline's windows section, got "
                          f"{'; '.join(differ)}; cut them with bci_brake.training.training_data(recordings, pipeline)")


def _checked_drives(drives, ws) -> list:
    """`drives` (:class:`~bci_brake.driver_calibration.Drive`) in the windows' input channels, each checked as
    scoring checks a recording: a drive of another subject, rate or unit would fit the calibration and the
    threshold to EEG the windows do not come from."""
    from ..driver_calibration import Drive

    if drives is None:
        return []
    if isinstance(drives, Drive) or not isinstance(drives, Sequence):
        raise ValidationError(f"drives: expected a list of Drive, got {type(drives).__name__}")
    subjects = set(np.asarray(ws.subject).astype(str))
    out = []
    for i, d in enumerate(drives):
        if not isinstance(d, Drive):
            raise ValidationError(f"drives[{i}]: expected a Drive (Drive.from_recording), got {type(d).__name__}")
        what = f"drives[{i}] ({d.subject if str(d.subject).startswith('sub-') else f'sub-{d.subject}'})"
        if d.subject not in subjects:
            raise ValidationError(f"{what}: expected a drive of a training subject "
                                  f"({', '.join(sorted(subjects))}), got subject {shown(d.subject)}")
        check_sfreq(d.sfreq, ws.sfreq, name=f"{what} sfreq")
        d = d.select(ws.input_ch_names)
        check_recording(d.eeg, len(ws.input_ch_names), ws.X.shape[2], name=what)
        out.append(d)
    return out


def _fit(config: dict, est, X, y, groups, times):
    """``fit_estimator``, with a step's refusal of its parameters (pyRiemann's, braindecode's and sklearn's
    ValueError, TypeError, ..., sklearn's NotImplementedError for a solver without shrinkage, torch's
    RuntimeError for pools longer than the window) reported as a ConfigError naming the pipeline."""
    from ..pipelines.splits import fit_estimator

    try:
        return fit_estimator(est, X, y, groups=groups, times=times)
    except (ValueError, TypeError, ZeroDivisionError, IndexError, KeyError, RuntimeError) as exc:
        if isinstance(exc, BciBrakeError) or type(exc).__name__ == "OutOfMemoryError":  # memory: no parameter's
            raise
        raise ConfigError(f"{config['name']}: the pipeline could not be fitted with its parameters "
                          f"({type(exc).__name__}: {exc}); check the step parameters") from exc


def _inner_cv_description(groups: np.ndarray, n_splits: int, gap_s: float) -> str:
    from ..pipelines.splits import MIN_GROUPS_FOR_SUBJECT_FOLDS

    n_groups = np.unique(groups).size
    if n_groups >= MIN_GROUPS_FOR_SUBJECT_FOLDS:
        return f"GroupKFold({min(n_splits, n_groups)}) over subjects"
    return (f"{n_splits} consecutive time blocks per subject and class, training windows within {gap_s:g} s of "
            f"held-out ones dropped")


def _trace_scorer(est, pre, n_times: int, sfreq: float, calibration_s: float, recenters: bool):
    """``score(data, ends)``: out-of-fold scores, shape (n_ends,), of the windows of `data` (channels,
    samples; raw, at `sfreq` Hz) ending at `ends`, under an inner fold's estimator.

    Where the compiled path covers the estimator (Riemannian pipelines, equal to the stock estimator within 1e-9)
    it scores the recording as serving does, about four times faster than filtering and classifying each window
    (a stock-pyRiemann copy is compiled; the fold's estimator is left as it is). A model that re-centres per
    subject (`recenters`, the pipeline's ``recentering: unsupervised``) is scored as
    :meth:`~bci_brake.bundle.ModelBundle.calibrate` prepares a deployed bundle: re-centred on raw windows of the
    first `calibration_s` of `data` (:func:`~bci_brake.driver_calibration.calibration_windows`; for a drive its
    start, for a stitched run of normal windows the run's own start), then every window scored."""
    import copy

    from ..compiled import compile_fast_path
    from ..driver_calibration import calibration_windows
    from ..pipelines.calibration import PlattCalibratedClassifier
    from ..pipelines.riemann import RecenteredClassifier, as_pyriemann
    from ..pipelines.splits import predict_positive

    inner = est.estimator_ if isinstance(est, PlattCalibratedClassifier) else est
    fast = (None if isinstance(inner, RecenteredClassifier)
            else compile_fast_path(pre, as_pyriemann(copy.deepcopy(est)), n_times))
    if fast is not None:
        return lambda data, ends: np.asarray(fast.continuous(data, ends), dtype=np.float64)
    recenters = recenters and hasattr(est, "set_reference")

    def score(data, ends):
        if len(ends) == 0:  # a drive shorter than one window: no score (and no seconds to re-centre on)
            return np.empty(0)
        if recenters:  # even a fold trained on one subject; the estimator is thrown away after its traces
            est.set_reference(pre.transform(calibration_windows(data, n_times, sfreq, calibration_s)))
        return np.concatenate([predict_positive(est, Xp)
                               for Xp in pre.iter_transform_continuous(data, ends, n_times, chunk=4096)])
    return score


def _normal_trace(score, run, n_times: int, step: int) -> np.ndarray:
    """Out-of-fold scores of one stretch of normal driving every `step` samples, shape (n_scored,)."""
    return score(run.data, run.ends(n_times, step))


def _threshold(rule: dict, y: np.ndarray, p: np.ndarray, traces: list, step_s: float,
               normal_step_s: float) -> tuple[float, dict]:
    """The threshold and the card's false-alarm fields: measured on out-of-fold normal-driving traces (the
    training drives' normal stretches, or the windows stitched into runs; see
    :mod:`~bci_brake.training.thresholds`), else estimated from the windows."""
    from ..detection import DetectionRule
    from .thresholds import choose_threshold, far_per_min, trace_far_per_min, trace_far_threshold

    if rule["method"] == "far" and traces:
        detector = DetectionRule.from_threshold_rule(rule)
        thr = trace_far_threshold(traces, rule["far_per_min"], step_s, detector)
        minutes = sum(tr.size for tr in traces) * step_s / 60.0
        return thr, {"threshold_far_per_min": trace_far_per_min(traces, thr, step_s, detector),
                     "threshold_far_measured_on": f"out-of-fold traces of {minutes:.1f} min of normal driving "
                                                  f"scored every {step_s * 1000:g} ms"}
    thr = choose_threshold(y, p, rule, normal_step_s)
    why = " (the windows hold no continuous normal driving)" if rule["method"] == "far" else ""
    return thr, {"threshold_far_per_min": far_per_min(p[y == 0], thr, normal_step_s),
                 "threshold_far_measured_on": f"non-target windows every {normal_step_s:g} s{why}"}


def _drive_trace(score, drive, n_times: int, step_s: float, labels):
    """Out-of-fold raw scores of a whole training drive every `step_s`, with its truth."""
    from ..driver_calibration import Trace

    ends = drive.ends(n_times, step_s)
    p = score(drive.eeg, ends)
    t = ends / drive.sfreq
    intention, normal = drive.truth(t, labels)
    return Trace(drive.subject, t, p, intention, normal)


def _score_calibration(rule: dict, drive_traces: list, calibration_s: float, step_s: float):
    """The card's ``driver_calibration`` (see :mod:`~bci_brake.driver_calibration`), or None with the reason."""
    from ..detection import DetectionRule
    from ..driver_calibration import fit_score_calibration

    if rule["method"] != "far":
        return None, f"needs a far threshold rule, got {rule['method']}"
    if not drive_traces:
        return None, "needs a continuous recording of every training subject, and three or more subjects"
    detector = DetectionRule.from_threshold_rule(rule)
    try:
        return fit_score_calibration(drive_traces, rule["far_per_min"], detector, calibration_s, step_s), None
    except ValidationError as exc:
        return None, str(exc)


def training_data(recordings, pipeline, spec=None):
    """A pipeline's training windows and drives from recordings: its window spec
    (:func:`~bci_brake.pipelines.config.pipeline_window_spec` over `spec`) and its channels (the first
    recording's EEG unless ``eeg_channels: none``, then its ``aux_ch_names``).

    Parameters
    ----------
    recordings : Recording or sequence of Recording
    pipeline : str, path or dict
        As for :func:`train`.
    spec : WindowSpec, optional
        Windows the pipeline's ``windows`` section overrides (default ``WindowSpec()``).

    Returns
    -------
    ws : WindowSet
    drives : list of Drive
        Each recording's continuous input channels, for :func:`train`'s new-driver calibration.

    Raises
    ------
    ValidationError
        `recordings` neither a Recording nor a non-empty sequence of them.
    ChannelError
        A recording lacking an aux channel the pipeline reads (named).
    """
    from ..driver_calibration import Drive
    from ..pipelines.config import input_channels, load_pipeline_config, pipeline_window_spec
    from ..windows import extract_windows, recording_list

    config = load_pipeline_config(pipeline)
    recordings = recording_list(recordings)  # the first one's channels are read before extract_windows checks
    eeg, aux = input_channels(config, recordings[0].eeg_names)
    ws = extract_windows(recordings, pipeline_window_spec(config, spec), eeg, aux_ch_names=aux)
    return ws, [Drive.from_recording(r, eeg, aux) for r in recordings]


@fixed_blas()
def train(ws, pipeline="riemann-xdawn-ts", random_state: int = 0, threshold=None, progress: bool = True,
          name: str | None = None, drives=None, calibration_s: float | None = None):
    """Train a brake-intention model.

    Parameters
    ----------
    ws : WindowSet
        Labelled raw windows (volts); the bundle takes windows cut the same way. The pipeline's channels are
        taken from them: all EEG channels (none for ``eeg_channels: none``) and its ``aux_ch_names``, which the
        windows must carry (:func:`~bci_brake.windows.extract_windows` ``aux_ch_names``). The windows must be
        cut with the pipeline's training windows (:func:`~bci_brake.pipelines.config.pipeline_window_spec`;
        :func:`training_data` cuts them), else a :class:`~bci_brake.validation.ConfigError` names what differs.
    pipeline : str, path or dict
        A pipeline in ``models/pipelines`` (see :func:`bci_brake.pipelines.list_pipelines`), a YAML file, or a
        config mapping.
    random_state : int
        Seed of every randomised step.
    threshold : str, float or dict, optional
        Threshold rule overriding the pipeline's: ``"youden"``, ``"far"``, ``{"method": "far", "far_per_min": 0.5}``
        or a fixed probability.
    progress : bool
        Progress bars (inner folds, CNN epochs).
    name : str, optional
        Model name (default: the pipeline's name).
    drives : sequence of Drive, optional
        Continuous recordings of the training subjects (:class:`~bci_brake.driver_calibration.Drive`, with the
        windows' aux channels too). With a drive for every training subject, a ``far`` rule and subject folds
        (three or more subjects), the inner folds score every held-out drive every ``step_s`` of the rule
        (50 ms by default) instead of the normal-driving windows stitched into runs, and the bundle gets a
        new-driver score calibration fitted on those out-of-fold traces: calibrated ``p`` and a threshold that
        keeps the false-alarm budget on a driver it never saw (see :mod:`~bci_brake.driver_calibration`); should
        the calibration not fit, the threshold is measured on the drives' normal stretches. Without drives the
        scores are posteriors under equal priors.
    calibration_s : float, optional
        Seconds of a new driver's unlabelled EEG the calibration uses
        (default :data:`~bci_brake.driver_calibration.CALIBRATION_S`).

    Returns
    -------
    ModelBundle
        Refitted on all windows; ``card.metrics`` holds the inner-CV AUCs, ``card.threshold`` the threshold
        chosen on out-of-fold predictions.
    """
    from sklearn.metrics import roc_auc_score
    from tqdm.auto import tqdm

    from ..bundle import ModelBundle, ModelCard, check_model_name
    from ..bundle.card import CARD_FORMAT, scoring_needs
    from ..detection import fitted_step_s
    from ..driver_calibration import CALIBRATION_S, check_calibration_seconds
    from ..pipelines.config import (
        build_estimator,
        build_preprocessor,
        input_channels,
        load_pipeline_config,
        pipeline_signals,
        pipeline_window_spec,
        validate_threshold,
    )
    from ..pipelines.riemann import as_pyriemann
    from ..pipelines.splits import MIN_GROUPS_FOR_SUBJECT_FOLDS, inner_splits, predict_positive
    from ..windows import WindowSet
    from .normal_traces import normal_runs

    t0 = time.perf_counter()
    if not isinstance(ws, WindowSet):
        raise ValidationError(f"ws: expected a WindowSet (bci_brake.extract_windows), got {type(ws).__name__}")
    random_state = check_seed(random_state)
    progress = check_flag(progress, "progress")  # "no" is true to tqdm's disable=not progress
    config = load_pipeline_config(pipeline)
    name = check_model_name(name or config["name"])
    rule = config["threshold"] if threshold is None else validate_threshold(threshold)
    _check_training_windows(ws.spec, pipeline_window_spec(config, ws.spec), config["name"])
    ws = ws.select(*input_channels(config, ws.ch_names))
    _check_windowset(ws)
    spec = ws.spec
    y = np.asarray(ws.y).astype(np.int64)
    groups = np.asarray(ws.subject).astype(str)
    times = np.asarray(ws.t, dtype=float)

    pre = build_preprocessor(config, ws.sfreq, spec.window_s, n_eeg=len(ws.ch_names))
    eeg_pre = pre.eeg if ws.aux_ch_names else pre
    if pre.min_raw_samples() > ws.X.shape[2]:  # only the EEG baseline reaches before the classified part
        raise ConfigError(f"{config['name']}: preprocessing: baseline_s: expected at most the windows' context_s "
                          f"({spec.context_s:g} s), got {eeg_pre.baseline_s:g} s")
    Xp = np.concatenate([pre.transform(ws.X[lo:lo + 4096]) for lo in
                         tqdm(range(0, len(ws), 4096), desc="preprocessing", unit="chunk", disable=not progress,
                              leave=False)])

    n_splits = config["inner_cv"]["n_splits"]
    gap_s = spec.length_s
    splits = inner_splits(groups, times, n_splits=n_splits, gap_s=gap_s, y=y)
    trace_step = step_samples(fitted_step_s(rule), ws.sfreq)
    calibration_s = CALIBRATION_S if calibration_s is None else calibration_s
    drives = _checked_drives(drives, ws)
    if drives:  # refused now, not by every new driver the bundle meets
        calibration_s = check_calibration_seconds(calibration_s, ws.X.shape[2], ws.sfreq, trace_step / ws.sfreq)
    else:
        calibration_s = check_positive(calibration_s, "calibration_s")
    # whole training drives scored out of fold calibrate the scores and hold the normal driving the threshold is
    # measured on, so the stitched normal windows are not scored a second time
    scores_drives = (rule["method"] == "far" and {d.subject for d in drives} >= set(groups)
                     and np.unique(groups).size >= MIN_GROUPS_FOR_SUBJECT_FOLDS)
    runs = (normal_runs(ws.X, y, times, groups, ws.sfreq, spec.labels.normal_step_s)
            if rule["method"] == "far" and not scores_drives else [])
    oof = np.full(y.size, np.nan)
    traces, drive_traces = [], []
    fold_aucs = []
    for train_idx, test_idx in tqdm(splits, desc=f"inner CV {config['name']}", unit="fold", disable=not progress):
        if np.unique(y[train_idx]).size < 2:
            continue
        est = build_estimator(config, pre.model_sfreq_, random_state=random_state, progress=progress,
                              gap_s=gap_s)
        try:
            _fit(config, est, Xp[train_idx], y[train_idx], groups=groups[train_idx], times=times[train_idx])
        except TooFewTargetsError:  # as a fold with one class; the final fit on all windows says it if it fails
            continue
        oof[test_idx] = predict_positive(est, Xp[test_idx], groups=groups[test_idx])
        held_out = np.zeros(y.size, bool)
        held_out[test_idx] = True
        score = (_trace_scorer(est, pre, ws.X.shape[2], ws.sfreq, calibration_s,
                               config["recentering"] == "unsupervised") if scores_drives or runs else None)
        if scores_drives:
            trained_on = set(groups[train_idx])
            drive_traces.extend(_drive_trace(score, d, ws.X.shape[2], trace_step / ws.sfreq, spec.labels)
                                for d in drives if d.subject not in trained_on)
        else:  # subject folds hold whole runs; a time block may split one, which then stays out of the traces
            traces.extend(_normal_trace(score, run, ws.X.shape[2], trace_step) for run in runs
                          if held_out[run.index].all())
        if np.unique(y[test_idx]).size == 2:
            fold_aucs.append(float(roc_auc_score(y[test_idx], oof[test_idx])))
    scored = ~np.isnan(oof)
    if not fold_aucs or np.unique(y[scored]).size < 2:
        raise ValidationError("windows: expected inner folds holding both classes, got none; "
                              "more recordings or emergencies are needed")
    calibration, no_calibration = (_score_calibration(rule, drive_traces, calibration_s, trace_step / ws.sfreq)
                                   if drives else (None, "trained without continuous recordings"))
    if calibration is None:
        from ..driver_calibration import normal_stretches

        # the threshold's traces: the normal driving of the drives scored out of fold (or the stitched windows)
        traces = traces or [r for tr in drive_traces for r in normal_stretches(tr.p_raw, tr.normal)]
        thr, far = _threshold(rule, y[scored], oof[scored], traces, trace_step / ws.sfreq,
                              spec.labels.normal_step_s)
    else:
        thr = calibration.threshold
        minutes = sum(int(tr.normal.sum()) for tr in drive_traces) * calibration.step_s / 60.0
        far = {"threshold_far_per_min": calibration.far_per_min,
               "threshold_far_measured_on": f"out-of-fold continuous traces of {calibration.n_drivers} training "
                                            f"drivers (≤ {minutes:.1f} min of normal driving after their first "
                                            f"{calibration_s:g} s), scored every {calibration.step_s * 1000:g} ms "
                                            "and calibrated per driver"}

    final = build_estimator(config, pre.model_sfreq_, random_state=random_state, progress=progress, gap_s=gap_s)
    final = _fit(config, final, Xp, y, groups=groups, times=times)
    final = as_pyriemann(final)  # saved models hold only stock pyRiemann types (a no-op for other pipelines)
    needs_reference = bool(getattr(final, "needs_reference", False))

    p_oof, y_oof = oof[scored], y[scored]
    if calibration is not None:  # the windows' scores as a bundle calibrated to each driver delivers them
        from ..driver_calibration import driver_states

        states = driver_states(drive_traces, calibration_s, calibration.step_s)
        p_oof = np.concatenate([calibration.probability(p_oof[m], states.get(s_)) for s_ in np.unique(groups)
                                for m in [groups[scored] == s_]])
        y_oof = np.concatenate([y_oof[groups[scored] == s_] for s_ in np.unique(groups)])
    counts = ws.class_counts()
    card = ModelCard(
        format=CARD_FORMAT,
        name=name,
        version=1,
        created=datetime.now(UTC).isoformat(timespec="seconds"),
        pipeline=config,
        ch_names=list(ws.ch_names),
        aux_ch_names=list(ws.aux_ch_names),
        signals=pipeline_signals(config),
        sfreq=float(ws.sfreq),
        model_sfreq=float(pre.model_sfreq_),
        n_times=int(spec.n_times(ws.sfreq)),
        window_spec=spec.to_dict(),
        preprocessing={**eeg_pre.describe(), "params": eeg_pre.get_params()},
        aux_preprocessing=pre.describe() if ws.aux_ch_names else None,
        threshold=float(thr),
        threshold_method=rule["method"],
        threshold_rule=rule,
        classes=CLASSES,
        probability=("probability of brake intention at the frame rate of continuous driving, calibrated to "
                        "each driver from its first unlabelled seconds (ModelBundle.calibrate)"
                        if calibration is not None else
                        "posterior of class 1 under equal class priors (class-balanced training"
                        + (", Platt-calibrated on inner folds)" if config["calibration"] == "sigmoid" else ")")),
        driver_calibration=calibration.to_dict() if calibration is not None else None,
        driver_calibration_missing=no_calibration,
        subjects=ws.subjects,
        n_windows={str(k): int(v) for k, v in counts.items()},
        data_fingerprint=data_fingerprint(ws.X, y, groups),
        metrics={
            "inner_cv": _inner_cv_description(groups, n_splits, gap_s),
            "inner_cv_auc_mean": float(np.mean(fold_aucs)),
            "inner_cv_auc_sd": float(np.std(fold_aucs, ddof=1)) if len(fold_aucs) > 1 else 0.0,
            "inner_cv_fold_aucs": fold_aucs,
            "threshold_sensitivity": float(np.mean(p_oof[y_oof == 1] >= thr)),
            **far,
        },
        recentering={"method": config["recentering"], "scoring_needs": scoring_needs(needs_reference)},
        calibration=config["calibration"],
        training={"random_state": random_state, "duration_s": round(time.perf_counter() - t0, 3)},
        libraries=library_versions(),
        simulated=bool(ws.simulated),
        files={},
    )
    return ModelBundle(pre, final, spec, card)


def format_summary(bundle, where=None) -> str:
    """Human-readable training summary: subjects, windows per class, inner-CV AUC, threshold, duration."""
    from ..bundle.card import shown_threshold
    from ..driver_calibration import ScoreCalibration

    c = bundle.card
    m = c.metrics
    rule = c.threshold_rule
    how = {"far": f"far {rule.get('far_per_min', 0):g}/min", "youden": "Youden", "fixed": "fixed"}[rule["method"]]
    subjects = c.subjects
    shown = ", ".join(subjects[:12]) + (f", … (+{len(subjects) - 12})" if len(subjects) > 12 else "")
    lines = [
        f"model:      {bundle.key} (pipeline {c.pipeline['name']}{', simulated data' if c.simulated else ''})",
        f"subjects:   {len(subjects)} ({shown})",
        f"inputs:     {len(c.ch_names)} EEG" + "".join(f" + {a}" for a in c.aux_ch_names)
        + (" (scores read the leg's movement: not brain intention alone)" if "emg" in c.signals else ""),
        f"windows:    {sum(c.n_windows.values())} (non-target {c.n_windows.get('0', 0)}, "
        f"target {c.n_windows.get('1', 0)})",
        f"inner-CV:   AUC {m['inner_cv_auc_mean']:.3f} ± {m['inner_cv_auc_sd']:.3f} ({m['inner_cv']})",
        f"threshold:  {shown_threshold(c.threshold)} ({how}; inner-CV sensitivity {m['threshold_sensitivity']:.2f}, "
        f"≈{m['threshold_far_per_min']:.2f} false alarms/min)",
        f"duration:   {c.training['duration_s']:.1f} s",
    ]
    cal = c.driver_calibration
    if cal:
        lines.append(f"new driver: calibrates from its first {cal['calibration_s']:g} s of unlabelled "
                     f"{c.signals_read} (out-of-fold: mean p {cal['mean_p']:.4f} vs intention rate "
                     f"{cal['intention_rate']:.4f}, ECE {cal['ece']:.4f}, {cal['n_drivers']} drivers)")
        if not ScoreCalibration.from_dict(cal).carries_evidence:
            lines.append("            but the training drivers' out-of-fold scores carry no evidence of intention: "
                         "p is about the base rate, whatever the EEG")
    elif c.driver_calibration_missing:
        lines.append(f"new driver: no score calibration ({c.driver_calibration_missing})")
    if c.recentering["scoring_needs"] != "none":
        lines.append(f"scoring:    needs {c.recentering['scoring_needs']}")
    if where is not None:
        lines.append(f"saved:      {where}")
    return "\n".join(lines)
