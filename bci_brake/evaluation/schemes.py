"""Evaluation schemes: what is held out, what is scored, how it is described; leak-free train/test splits.

A scheme is an :class:`EvaluationScheme` object (MOABB's evaluations are the model): it cuts the folds, says
whether the folds also score continuous drives, which settings it records and the paragraph that describes it.
:func:`scheme_from_name` builds one from its command-line name.

``within`` (:class:`WithinSubject`)
    Per subject, the windows in recording order are cut into ``n_blocks`` contiguous blocks holding about the
    same number of emergencies (block boundaries fall midway between emergencies, never through one). Block
    *k* is the test set; the training set is every other block of that subject *minus a gap*: a training
    window is dropped when its raw extent ``[t - length_s, t]`` comes closer than ``gap_s`` to the extent of
    any test window of the same recording. The default gap is the raw window length (``spec.length_s`` =
    context + window, 1 s), so between train and test lies at least one window's worth of data neither sees:
    filter context, overlapping neighbour windows and the other windows of a split trial cannot leak.
``cross`` (:class:`CrossSubject`)
    Leave-one-subject-out (:class:`sklearn.model_selection.LeaveOneGroupOut` on subjects), or
    :class:`~sklearn.model_selection.GroupKFold` with ``n_folds`` folds. A held-out subject's windows never
    reach fitting or threshold selection (done inside the training fold); a re-centred model takes the first
    ``CALIBRATION_S`` of its unlabelled EEG as reference, as a live session calibrates.
``online`` (:class:`PseudoOnline`)
    The ``cross`` folds; the test side is also the held-out subject's continuous recordings, scored every
    ``step_s`` and turned into alarms by a :class:`~bci_brake.detection.DetectionRule`, after the bundle is
    calibrated to that subject on the first ``CALIBRATION_S`` of its first recording, which no trace scores.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field, fields
from typing import ClassVar

import numpy as np

from ..detection import SCORING_STEP_S, DetectionRule
from ..driver_calibration import CALIBRATION_S
from ..validation import ConfigError, ValidationError
from ..windows import WindowSet, WindowSpec

#: Results columns the ``online`` scheme adds to :data:`.results.COLUMNS` (its trace metrics per subject).
ONLINE_COLUMNS = (
    "n_emergencies", "n_detected", "detected_pct", "n_before_pedal", "before_pedal_pct", "lead_ms_median",
    "lead_ms_iqr_low", "lead_ms_iqr_high", "n_false_alarms", "normal_minutes", "false_alarms_per_min", "n_hard_negatives",
    "n_hard_negative_alarms", "n_other_alarms", "other_minutes", "other_alarms_per_min", "alarm_threshold",
    "intention_rate", "mean_p", "mean_p_normal", "ece",
)


@dataclass(frozen=True)
class Fold:
    """One train/test split of a window set.

    Attributes
    ----------
    scheme : str
        ``within``, ``cross`` or ``online`` (:attr:`EvaluationScheme.name`; it labels results rows).
    name : str
        Stable identifier (cache key), e.g. ``sub-01_block-2`` or ``sub-03``.
    train, test : ndarray of int
        Indices into the window set, increasing.
    test_subjects : tuple of str
        Subjects scored in this fold.
    """

    scheme: str
    name: str
    train: np.ndarray
    test: np.ndarray
    test_subjects: tuple[str, ...]


@dataclass(frozen=True)
class EvaluationScheme(ABC):
    """How an evaluation holds data out and what it scores; :func:`~bci_brake.evaluation.evaluate` takes one.

    Parameters
    ----------
    n_permutations : int
        Label surrogates (circular shifts in time) per fold and subject for the chance level of the test-window
        AUC (keyword only).

    Attributes
    ----------
    name : str
        The scheme's name on the command line and in results tables, fold caches and reports.
    scores_traces : bool
        Whether each fold also slides its bundle over the held-out subjects' continuous drives (online traces,
        alarms, event-level metrics). Such schemes have ``step_s`` (s) and ``rule``
        (:class:`~bci_brake.detection.DetectionRule`).
    result_columns : tuple of str
        Columns the scheme adds to :data:`.results.COLUMNS`.
    """

    n_permutations: int = field(default=200, kw_only=True)

    name: ClassVar[str]
    scores_traces: ClassVar[bool] = False
    result_columns: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self):
        # frozen: checked, normalised values (int, float) are set once, here, so equal settings hash alike
        object.__setattr__(self, "n_permutations", _integer(self.n_permutations, "n_permutations", 1))

    @abstractmethod
    def folds(self, ws: WindowSet, segment: np.ndarray) -> list[Fold]:
        """The scheme's folds of a window set.

        Parameters
        ----------
        ws : WindowSet
            Event-locked windows of every subject.
        segment : ndarray of int, shape (n_windows,)
            Recording of each window.

        Returns
        -------
        folds : list of Fold
        """

    @abstractmethod
    def folds_like(self, folds: list[Fold], ws: WindowSet, segment: np.ndarray) -> list[Fold]:
        """The folds of another window set of the same recordings that match `folds` (cut on the evaluation's
        windows): a pipeline with its own training windows is tested on the same held-out subjects (cross,
        online); within-subject blocks are cut again on its own windows' emergencies.

        Parameters
        ----------
        folds : list of Fold
            :meth:`folds` of the evaluation's windows.
        ws : WindowSet
            The other windows (same subjects and recordings).
        segment : ndarray of int, shape (n_windows,)
            Recording of each of its windows.

        Returns
        -------
        folds : list of Fold
        """

    def fold_settings(self, spec: WindowSpec) -> dict:
        """The settings that change what a fold computes: recorded in ``summary.json`` and hashed into every fold's
        cache key.

        Returns
        -------
        settings : dict
            ``scheme``, ``n_blocks``, ``gap_s`` (s), ``n_folds``, ``step_s`` (s): None where the scheme has none.
        """
        return {"scheme": self.name, "n_blocks": None, "gap_s": None, "n_folds": None, "step_s": None}

    def scoring_settings(self) -> dict:
        """The settings of scoring fold outputs (not in the cache key: cached folds are scored again).

        Returns
        -------
        settings : dict
            ``detection_rule`` (:meth:`DetectionRule.to_dict`, None without traces), ``n_permutations``.
        """
        return {"detection_rule": None, "n_permutations": self.n_permutations}

    @abstractmethod
    def describe(self, spec: WindowSpec, n_folds: int) -> str:
        """One paragraph saying what was held out and how, for the report and ``summary.json``.

        Parameters
        ----------
        spec : WindowSpec
            The evaluation's windows.
        n_folds : int
            Folds per pipeline.
        """


@dataclass(frozen=True)
class WithinSubject(EvaluationScheme):
    """``within``: chronological blocks per subject, a gap between training and test windows.

    Parameters
    ----------
    n_blocks : int
        Blocks (folds) per subject, at least 2.
    gap_s : float, optional
        Minimum distance in seconds between the raw extents of training and test windows of one recording;
        default the raw window length (``spec.length_s``).
    n_permutations : int
        See :class:`EvaluationScheme`.
    """

    n_blocks: int = 5
    gap_s: float | None = None

    name: ClassVar[str] = "within"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "n_blocks", _integer(self.n_blocks, "n_blocks", 2))
        object.__setattr__(self, "gap_s", None if self.gap_s is None else _gap_s(self.gap_s))

    def gap(self, spec: WindowSpec) -> float:
        """The train/test gap in seconds for windows `spec`."""
        return spec.length_s if self.gap_s is None else self.gap_s

    def folds(self, ws: WindowSet, segment: np.ndarray) -> list[Fold]:
        return within_subject_folds(ws, segment, n_blocks=self.n_blocks, gap_s=self.gap_s)

    def folds_like(self, folds: list[Fold], ws: WindowSet, segment: np.ndarray) -> list[Fold]:
        # blocks follow the emergencies of each window set: the other windows get their own blocks
        return self.folds(ws, segment)

    def fold_settings(self, spec: WindowSpec) -> dict:
        return {**super().fold_settings(spec), "n_blocks": self.n_blocks, "gap_s": self.gap(spec)}

    def describe(self, spec: WindowSpec, n_folds: int) -> str:
        return (f"Within-subject: per subject {self.n_blocks} chronological blocks with about equal "
                f"emergencies; each block is tested once with a model trained on the subject's other blocks, "
                f"minus a gap of {self.gap(spec):g} s"
                f"{' (the raw window length)' if self.gap_s is None else ''} between the raw extents of "
                f"training and test windows, so filter context and neighbouring windows cannot leak. "
                f"{n_folds} folds. " + _window_text(spec) + _WITHIN_RECENTRE_TEXT)


@dataclass(frozen=True)
class CrossSubject(EvaluationScheme):
    """``cross``: held-out subjects.

    Parameters
    ----------
    n_folds : int, optional
        None (default): leave one subject out. An integer k >= 2: :class:`~sklearn.model_selection.GroupKFold`
        with k folds over subjects (at most the number of subjects, checked when the folds are cut).
    n_permutations : int
        See :class:`EvaluationScheme`.
    """

    n_folds: int | None = None

    name: ClassVar[str] = "cross"

    def __post_init__(self):
        super().__post_init__()
        if self.n_folds is not None:
            object.__setattr__(self, "n_folds", _integer(self.n_folds, "n_folds", 2))

    def folds(self, ws: WindowSet, segment: np.ndarray) -> list[Fold]:
        return cross_subject_folds(ws, n_folds=self.n_folds, scheme=self.name)

    def folds_like(self, folds: list[Fold], ws: WindowSet, segment: np.ndarray) -> list[Fold]:
        # the same held-out subjects under the same fold names, so pipelines pair fold by fold
        out = []
        for f in folds:
            test = np.isin(ws.subject, list(f.test_subjects))
            out.append(Fold(f.scheme, f.name, np.flatnonzero(~test), np.flatnonzero(test), f.test_subjects))
        return out

    def fold_settings(self, spec: WindowSpec) -> dict:
        return {**super().fold_settings(spec), "n_folds": self.n_folds}

    def describe(self, spec: WindowSpec, n_folds: int) -> str:
        return (f"Cross-subject: {self._held_out()}; the held-out subject's data never touch training. {n_folds} "
                "folds. " + _window_text(spec) + _RECENTRE_TEXT)

    def _held_out(self) -> str:
        return ("leave-one-subject-out" if self.n_folds is None else
                f"GroupKFold over subjects ({self.n_folds} folds)")


@dataclass(frozen=True)
class PseudoOnline(CrossSubject):
    """``online``: the cross-subject folds; each also scores the held-out subjects' whole drives every `step_s`.

    Parameters
    ----------
    n_folds : int, optional
        See :class:`CrossSubject`.
    step_s : float
        Seconds between the scored instants of a trace (> 0).
    rule : DetectionRule, optional
        How a trace turns into alarms and detections (default ``DetectionRule()``).
    n_permutations : int
        See :class:`EvaluationScheme`.
    """

    step_s: float = SCORING_STEP_S
    rule: DetectionRule | None = None

    name: ClassVar[str] = "online"
    scores_traces: ClassVar[bool] = True
    result_columns: ClassVar[tuple[str, ...]] = ONLINE_COLUMNS

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "step_s", _positive(self.step_s, "step_s"))
        if self.rule is None:
            object.__setattr__(self, "rule", DetectionRule())
        elif not isinstance(self.rule, DetectionRule):
            raise ConfigError(f"rule: expected a DetectionRule, got {type(self.rule).__name__}")

    def fold_settings(self, spec: WindowSpec) -> dict:
        return {**super().fold_settings(spec), "step_s": self.step_s}

    def scoring_settings(self) -> dict:
        return {**super().scoring_settings(), "detection_rule": self.rule.to_dict()}

    def describe(self, spec: WindowSpec, n_folds: int) -> str:
        rule = self.rule
        # the runner skips the calibration seconds: "whole recordings" would claim traces it never scored
        return (f"Pseudo-online: trained as cross-subject ({self._held_out()}), then the bundle is calibrated to the "
                f"held-out subject on the first {CALIBRATION_S:g} s of its first recording (unlabelled EEG; those "
                f"seconds are never scored in the traces, for any pipeline) and slides over the rest of its "
                f"continuous recordings every {self.step_s * 1000:g} ms exactly as a live session scores "
                f"(ModelBundle.predict_proba_continuous). "
                f"An alarm fires when {_evidence_text(rule)} "
                f">= the threshold for {rule.k_consecutive} consecutive step(s), followed by a {rule.refractory_s:g} s "
                f"refractory period; an emergency is detected by the first alarm within "
                f"{rule.detect_window_s:g} s after the lead vehicle braked; lead time = pedal press - alarm "
                f"(positive = before the pedal). False alarms are alarms during normal driving (>= "
                f"{spec.labels.normal_min_distance_s:g} s from any stimulus or press) per minute of it; hard "
                f"negatives (lead vehicle slowing, self-paced braking) are counted separately. "
                + _window_text(spec) + _RECENTRE_TEXT)


def _evidence_text(rule: DetectionRule) -> str:
    if rule.cusum_ref > 0:
        return f"the CUSUM of the log-odds above {rule.cusum_ref:g} (as a probability)"
    if rule.evidence_s > 0:
        return f"the mean of p over the last {rule.evidence_s * 1000:g} ms"
    return "p"


_CLASSES: dict[str, type[EvaluationScheme]] = {c.name: c for c in (WithinSubject, CrossSubject, PseudoOnline)}
#: Scheme names, as the command line and :func:`scheme_from_name` take them.
SCHEMES = tuple(_CLASSES)


def scheme_from_name(name: str, **options) -> EvaluationScheme:
    """The scheme called `name`, built from those `options` it takes.

    Options of the other schemes are ignored, so a caller may pass every option it has (the command line does);
    a name that is no scheme's option is an error.

    Parameters
    ----------
    name : {"within", "cross", "online"}
    **options
        ``n_blocks``, ``gap_s`` (within), ``n_folds`` (cross, online), ``step_s``, ``rule`` (online),
        ``n_permutations`` (all).

    Returns
    -------
    scheme : EvaluationScheme

    Examples
    --------
    >>> scheme_from_name("online", n_folds=3, n_blocks=5)  # n_blocks is for "within"
    PseudoOnline(n_permutations=200, n_folds=3, step_s=0.05, rule=DetectionRule(k_consecutive=1, ...))
    """
    if not isinstance(name, str):
        raise ConfigError(f"scheme: expected one of {', '.join(SCHEMES)} or an EvaluationScheme, got "
                          f"{type(name).__name__}")
    if name not in _CLASSES:
        raise ConfigError(f"scheme: expected one of {', '.join(SCHEMES)}, got {name!r}")
    known = {f.name for c in _CLASSES.values() for f in fields(c)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ConfigError(f"scheme options: expected some of {', '.join(sorted(known))}, got {', '.join(unknown)}")
    cls = _CLASSES[name]
    own = {f.name for f in fields(cls)}
    return cls(**{k: v for k, v in options.items() if k in own})


def as_scheme(scheme: EvaluationScheme | str, **options) -> EvaluationScheme:
    """`scheme` itself, or the scheme its name names built with `options` (:func:`scheme_from_name`).

    Raises
    ------
    ConfigError
        An option beside a scheme object: the object carries its own settings, and two sources for one
        setting would be ambiguous.
    """
    if not isinstance(scheme, EvaluationScheme):
        return scheme_from_name(scheme, **options)
    for k, v in options.items():
        where = ("set it on the scheme object only" if k in {f.name for f in fields(scheme)}
                 else f"{type(scheme).__name__} has no {k}")
        raise ConfigError(f"{k}: expected no {k} beside a scheme object ({where}), got {k}={v!r} beside {scheme!r}")
    return scheme


def _window_text(spec: WindowSpec) -> str:
    return (f"Windows: {spec.context_s:g} s filter context + {spec.window_s:g} s classified, scored "
            f"{', '.join(f'{o:g}' for o in spec.offsets_s)} s after each {spec.anchor} (targets) and every "
            f"{spec.labels.normal_step_s:g} s of normal driving at least {spec.labels.normal_min_distance_s:g} s "
            "from any stimulus or press (non-targets). Thresholds are chosen by each pipeline inside its training "
            "fold (inner cross-validation); test data never reach fitting or threshold selection.")


_RECENTRE_TEXT = (f" Re-centred pipelines receive the held-out subject's first {CALIBRATION_S:g} s of unlabelled "
                  "EEG as reference, as a live session would calibrate; no labels.")
_WITHIN_RECENTRE_TEXT = (f" Re-centred pipelines receive the subject's first {CALIBRATION_S:g} s of unlabelled EEG as "
                         "reference in every fold (EEG that the earliest blocks' folds test on); no labels.")


def _integer(value, name: str, minimum: int) -> int:
    try:
        ok = not isinstance(value, bool) and int(value) == value and value >= minimum
    except (TypeError, ValueError, OverflowError):  # OverflowError: int(inf)
        ok = False
    if not ok:
        expected = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        raise ConfigError(f"{name}: expected {expected}, got {value!r}")
    return int(value)


def _gap_s(gap_s) -> float:
    try:
        gap = float(gap_s)
    except (TypeError, ValueError):
        gap = float("nan")
    if not 0 <= gap < np.inf:  # NaN included; an infinite gap leaves no training window, said as a class error
        raise ConfigError(f"gap_s: expected a finite number of seconds >= 0, got {gap_s!r}")
    return gap


def _positive(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not (np.isfinite(v) and v > 0):
        raise ConfigError(f"{name}: expected a positive finite number, got {value!r}")
    return v


def within_subject_folds(
    ws: WindowSet, segment: np.ndarray, n_blocks: int = 5, gap_s: float | None = None
) -> list[Fold]:
    """Chronological blocks per subject with a gap between training and test windows.

    Parameters
    ----------
    ws : WindowSet
        Event-locked windows of all subjects.
    segment : ndarray of int, shape (n_windows,)
        Recording of each window (windows of different recordings never overlap in time).
    n_blocks : int
        Blocks (folds) per subject, at least 2.
    gap_s : float, optional
        Minimum distance in seconds between the raw extents of training and test windows of the same recording;
        default ``ws.spec.length_s``.

    Returns
    -------
    folds : list of Fold
        ``n_blocks`` folds per subject, subjects in order of first appearance.
    """
    n_blocks = _integer(n_blocks, "n_blocks", 2)
    gap = ws.spec.length_s if gap_s is None else _gap_s(gap_s)
    segment = _check_segment(ws, segment)
    length = ws.spec.length_s
    folds = []
    for subject in ws.subjects:
        idx = np.flatnonzero(ws.subject == subject)
        idx = idx[np.lexsort((ws.t[idx], segment[idx]))]  # recording order, then time
        block = _blocks(ws.y[idx], ws.t[idx], segment[idx], n_blocks, length, subject)
        for k in range(n_blocks):
            test = idx[block == k]
            train = idx[block != k]
            for seg in np.unique(segment[test]):
                t_test = ws.t[test[segment[test] == seg]]
                lo, hi = t_test.min() - length, t_test.max()
                t_tr = ws.t[train]
                near = (segment[train] == seg) & (t_tr > lo - gap) & (t_tr - length < hi + gap)
                train = train[~near]
            # a gap as long as the drive leaves no training window: name it, it is the likely cause
            _require_classes(ws.y[train], f"sub-{subject} block {k} training windows (those more than {gap:g} s "
                             "from the test block)")
            folds.append(Fold("within", f"sub-{subject}_block-{k}", np.sort(train), np.sort(test), (subject,)))
    return folds


def _blocks(y, t, seg, n_blocks, length, subject) -> np.ndarray:
    """Block number of each window (already in recording order) so each block holds ~equal emergencies."""
    pos = np.flatnonzero(y == 1)
    # consecutive target windows closer than a window length belong to one emergency
    new_trial = np.r_[True, (np.diff(t[pos]) > length) | (np.diff(seg[pos]) != 0)]
    trial_id = np.cumsum(new_trial) - 1
    n_trials = int(trial_id[-1] + 1) if pos.size else 0
    if n_trials < n_blocks:
        raise ValidationError(
            f"sub-{subject}: expected at least {n_blocks} emergencies for {n_blocks} within-subject blocks, "
            f"got {n_trials}"
        )
    trial_block = (np.arange(n_trials) * n_blocks) // n_trials
    first = np.array([pos[trial_id == i][0] for i in range(n_trials)])
    last = np.array([pos[trial_id == i][-1] for i in range(n_trials)])
    # block b starts midway between the last window of block b-1's final trial and block b's first trial
    starts = [0]
    for b in range(1, n_blocks):
        i = int(np.flatnonzero(trial_block == b)[0])
        starts.append((last[i - 1] + first[i]) // 2 + 1)
    return np.searchsorted(np.asarray(starts), np.arange(y.size), side="right") - 1


def check_n_folds(n_folds, n_subjects: int, name: str = "n_folds") -> None:
    """Refuse a number of folds over subjects that is no integer in 2..`n_subjects` (named `name`)."""
    if int(n_folds) != n_folds or not 2 <= n_folds <= n_subjects:
        raise ConfigError(f"{name}: expected an integer in 2..{n_subjects} (subjects), got {n_folds!r}")


def cross_subject_folds(ws: WindowSet, n_folds: int | None = None, scheme: str = "cross") -> list[Fold]:
    """Held-out-subject folds.

    Parameters
    ----------
    ws : WindowSet
    n_folds : int, optional
        None (default): leave one subject out. An integer k: :class:`~sklearn.model_selection.GroupKFold`
        with k folds over subjects (2 <= k <= n_subjects).
    scheme : str
        Recorded in each fold (``cross`` or ``online``).

    Returns
    -------
    folds : list of Fold
    """
    from sklearn.model_selection import GroupKFold, LeaveOneGroupOut

    subjects = ws.subjects
    if len(subjects) < 2:
        raise ValidationError(f"subjects: expected at least 2 to hold one out ({scheme} scheme), got {len(subjects)}")
    if n_folds is None:
        splitter = LeaveOneGroupOut()
    else:
        check_n_folds(n_folds, len(subjects))
        splitter = GroupKFold(n_splits=int(n_folds))
    folds = []
    for train, test in splitter.split(ws.y, ws.y, groups=ws.subject):
        held = tuple(s for s in subjects if s in set(ws.subject[test]))
        _require_classes(ws.y[train], f"training windows without sub-{','.join(held)}")
        name = f"sub-{held[0]}" if len(held) == 1 else "sub-" + "+".join(held)
        folds.append(Fold(scheme, name, np.sort(train), np.sort(test), held))
    order = {s: i for i, s in enumerate(subjects)}
    return sorted(folds, key=lambda f: order[f.test_subjects[0]])


def train_test_distance_s(ws: WindowSet, segment: np.ndarray, fold: Fold) -> float:
    """Smallest distance in seconds between the raw extents of a training and a test window of one recording.

    ``inf`` when no recording contributes to both sides (e.g. held-out subjects); negative when some overlap.
    """
    segment = _check_segment(ws, segment)
    length = ws.spec.length_s
    best = np.inf
    for seg in np.intersect1d(segment[fold.train], segment[fold.test]):
        a = np.sort(ws.t[fold.train][segment[fold.train] == seg])
        b = np.sort(ws.t[fold.test][segment[fold.test] == seg])
        # nearest training end to each test end; extents [t - L, t] are L long, so distance = |Δt| - L
        i = np.searchsorted(a, b)
        after, before = a[np.minimum(i, a.size - 1)], a[np.maximum(i - 1, 0)]
        near = np.minimum(np.abs(after - b), np.abs(b - before))
        best = min(best, float(near.min() - length))
    return best


def _check_segment(ws: WindowSet, segment) -> np.ndarray:
    segment = np.asarray(segment)
    if segment.shape != (len(ws),):
        raise ValidationError(f"segment: expected one recording index per window ({len(ws)}), got {segment.shape}")
    return segment


def _require_classes(y: np.ndarray, what: str) -> None:
    if not ((y == 1).any() and (y == 0).any()):
        raise ValidationError(f"{what}: expected targets and non-targets, got classes {sorted(set(y.tolist()))}")


__all__ = [
    "ONLINE_COLUMNS",
    "SCHEMES",
    "CrossSubject",
    "EvaluationScheme",
    "Fold",
    "PseudoOnline",
    "WithinSubject",
    "as_scheme",
    "cross_subject_folds",
    "scheme_from_name",
    "train_test_distance_s",
    "within_subject_folds",
]
