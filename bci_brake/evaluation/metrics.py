"""Offline and pseudo-online metrics: ROC-AUC, balanced accuracy, chance by circular shifts, and detections on score
traces.

Offline metrics score labelled windows. Online metrics score a *trace* — the bundle's probability every step
(50 ms) over a whole recording, as a live session sees it — against the recording's emergencies:

- an *alarm* fires when ``p >= threshold`` holds for ``k_consecutive`` steps in a row (at the k-th step), and
  no other alarm fires for ``refractory_s`` seconds after it (as a live brake assistant would hold off);
- an emergency is *detected* by the first alarm in ``[stimulus, stimulus + detect_window_s]``; its lead time is
  ``pedal - alarm`` (positive = before the foot reached the pedal);
- a *false alarm* is an alarm during normal driving (the caller's mask: ≥ 3 s from any stimulus or press, the
  Haufe 2011 non-target definition), counted per minute of normal driving;
- hard negatives (``lead_slow`` stimuli, self-paced ``voluntary_brake`` presses) are counted separately: the
  fraction of them with an alarm in their window;
- *other alarms* fall neither in normal driving nor in a detection window (an emergency's or a hard
  negative's), e.g. just after a press; they are counted, not hidden.

Event-level curves sweep the threshold: at each one, the fraction of emergencies with an alarm strictly before
the pedal press (``[stimulus, pedal)``) and strictly before the EMG onset, against false alarms per minute of
normal driving. *Operating points* take the lowest threshold whose false-alarm rate is within a budget (with
every higher threshold within it too, see :func:`operating_index`). Chance
comes from surrogates: each trace circularly shifted against its events (whole trials keep their timing) by a
random offset of at least :data:`MIN_SHIFT_S`, and the same curve recomputed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from ..detection import DetectionRule, alarm_times, median_step_s
from ..validation import ConfigError, ValidationError


def roc_auc(y: np.ndarray, p: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney form, ties count one half); NaN unless both classes occur.

    Parameters
    ----------
    y : ndarray of int, shape (n,)
        1 = target, 0 = non-target.
    p : ndarray of float, shape (n,)
        Scores; higher = more likely a target.
    """
    y, p = _check_pair(y, p)
    n1 = int(y.sum())
    n0 = y.size - n1
    if n1 == 0 or n0 == 0:
        return float("nan")
    ranks = stats.rankdata(p)
    return float((ranks[y == 1].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def balanced_accuracy(y: np.ndarray, p: np.ndarray, threshold: float) -> float:
    """Mean of sensitivity and specificity of ``p >= threshold``; NaN unless both classes occur."""
    y, p = _check_pair(y, p)
    pred = p >= threshold
    if y.all() or not y.any():
        return float("nan")
    return float((pred[y == 1].mean() + (~pred[y == 0]).mean()) / 2)


def shifted_aucs(y: np.ndarray, p: np.ndarray, t: np.ndarray, n_permutations: int = 200,
                 random_state: int = 0) -> np.ndarray:
    """AUCs under circular shifts of the labels along time: the null of a classifier that knows nothing.

    The windows are put in time order and the label sequence is rotated by a random offset (between a tenth and
    nine tenths of its length), scores fixed. The windows of one emergency and overlapping normal-driving
    windows move together, so the surrogates keep the correlation between neighbouring windows that a
    shuffle of single windows destroys (which makes a shuffled chance level too low).

    Parameters
    ----------
    y, p : ndarray, shape (n,)
        Test labels and scores.
    t : ndarray, shape (n,)
        Each window's time (s); ties keep their given order.
    n_permutations : int
        Surrogates.
    random_state : int
        Seed of the offsets.

    Returns
    -------
    aucs : ndarray, shape (n_permutations,)
        NaN when `y` has one class only.
    """
    y, p = _check_pair(y, p)
    t = np.asarray(t, dtype=float)
    if t.shape != y.shape:
        raise ValidationError(f"t: expected one time per label ({y.size}), got {t.size}")
    n1 = int(y.sum())
    n0 = y.size - n1
    if n1 == 0 or n0 == 0:
        return np.full(int(n_permutations), np.nan)
    order = np.argsort(t, kind="stable")
    ranks = stats.rankdata(p[order])
    n = y.size
    lo = max(1, n // 10)
    hi = max(lo, n - lo)  # a rotation by n would be no shift at all
    offsets = np.random.default_rng(random_state).integers(lo, hi, size=int(n_permutations), endpoint=True)
    # rank sum of the labels rotated by k = sum of the ranks rotated by -k at the fixed label positions
    pos = np.flatnonzero(y[order])
    sums = np.array([ranks[(pos + k) % n].sum() for k in offsets])
    return (sums - n1 * (n1 + 1) / 2) / (n1 * n0)


def roc_points(y: np.ndarray, p: np.ndarray, fpr_grid: np.ndarray) -> np.ndarray:
    """True-positive rate of the ROC curve interpolated at `fpr_grid` (for averaging curves), shape (n_grid,)."""
    from sklearn.metrics import roc_curve

    y, p = _check_pair(y, p)
    if y.all() or not y.any():
        return np.full(len(fpr_grid), np.nan)
    fpr, tpr, _ = roc_curve(y, p)
    return np.interp(fpr_grid, fpr, tpr)


def _check_pair(y, p) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y).astype(np.int64).ravel()
    p = np.asarray(p, dtype=float).ravel()
    if y.shape != p.shape:
        raise ValidationError(f"scores: expected one score per label ({y.size}), got {p.size}")
    return y, p


# -- pseudo-online ---------------------------------------------------------------------------------------------


def online_metrics(
    t: np.ndarray,
    p: np.ndarray,
    threshold: float,
    stim_s: np.ndarray,
    pedal_s: np.ndarray,
    normal: np.ndarray,
    hard_negative_windows: np.ndarray | None = None,
    rule: DetectionRule = DetectionRule(),
) -> dict:
    """Detections, lead times and false alarms of one score trace.

    Parameters
    ----------
    t, p : ndarray, shape (n,)
        Scored instants (s, increasing, evenly stepped) and scores.
    threshold : float
        The bundle's decision threshold.
    stim_s, pedal_s : ndarray, shape (n_emergencies,)
        Stimulus and pedal-press times (s) of the emergencies (targets).
    normal : ndarray of bool, shape (n,)
        True where the instant is normal driving (far from every stimulus and press).
    hard_negative_windows : ndarray, shape (n_hard, 2), optional
        ``[start, end]`` seconds of each hard negative (lead_slow, voluntary braking).
    rule : DetectionRule

    Returns
    -------
    metrics : dict
        ``n_emergencies``, ``n_detected``, ``n_before_pedal``, ``lead_ms`` (list, one per detected emergency,
        positive = before the pedal), ``detected`` (list of bool per emergency), ``n_false_alarms``,
        ``normal_minutes``, ``false_alarms_per_min``, ``n_hard_negatives``, ``n_hard_negative_alarms``,
        ``n_other_alarms`` (alarms neither in normal driving nor in a detection window) and ``other_minutes``
        (the time such alarms can fall in).
    """
    t = np.asarray(t, dtype=float)
    normal = np.asarray(normal, dtype=bool)
    if normal.shape != t.shape:
        raise ValidationError(f"normal: expected one flag per trace instant ({t.size}), got {normal.size}")
    stim_s = np.asarray(stim_s, dtype=float)
    pedal_s = np.asarray(pedal_s, dtype=float)
    if stim_s.shape != pedal_s.shape:
        raise ValidationError(f"pedal_s: expected one per stimulus ({stim_s.size}), got {pedal_s.size}")
    alarms = alarm_times(t, p, threshold, rule)
    detected, lead_ms = [], []
    for s, ped in zip(stim_s, pedal_s):
        hit = alarms[(alarms >= s) & (alarms <= s + rule.detect_window_s)]
        detected.append(bool(hit.size))
        if hit.size:
            lead_ms.append(round(float((ped - hit[0]) * 1000.0), 3))  # µs resolution hides float noise
    step = median_step_s(t)
    normal_minutes = normal.sum() * step / 60.0
    # an alarm lies in normal driving when the trace instant it fired at is flagged normal
    at = np.searchsorted(t, alarms)
    n_fa = int(normal[at].sum()) if alarms.size else 0
    hard = np.zeros((0, 2)) if hard_negative_windows is None else np.asarray(hard_negative_windows, float)
    hard = hard.reshape(-1, 2)
    n_hard_alarm = int(sum(bool(((alarms >= a) & (alarms <= b)).any()) for a, b in hard))
    other = ~normal & ~in_intervals(t, np.r_[np.c_[stim_s, stim_s + rule.detect_window_s], hard])
    lead = np.asarray(lead_ms)
    return {
        "n_emergencies": int(stim_s.size),
        "n_detected": int(sum(detected)),
        "n_before_pedal": int((lead > 0).sum()),
        "lead_ms": lead_ms,
        "detected": detected,
        "n_alarms": int(alarms.size),
        "n_false_alarms": n_fa,
        "normal_minutes": float(normal_minutes),
        "false_alarms_per_min": float(n_fa / normal_minutes) if normal_minutes > 0 else float("nan"),
        "n_hard_negatives": int(hard.shape[0]),
        "n_hard_negative_alarms": n_hard_alarm,
        "n_other_alarms": int(other[at].sum()) if alarms.size else 0,
        "other_minutes": float(other.sum() * step / 60.0),
    }


def in_intervals(t: np.ndarray, intervals: np.ndarray) -> np.ndarray:
    """True where `t` lies in at least one closed interval.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Instants, seconds.
    intervals : ndarray, shape (n_intervals, 2)
        ``[start, end]`` seconds each; may overlap.

    Returns
    -------
    inside : ndarray of bool, shape (n,)
    """
    t = np.asarray(t, dtype=float)
    iv = np.asarray(intervals, dtype=float).reshape(-1, 2)
    # intervals that started at or before t minus those that ended before t: > 0 inside one (overlaps included)
    started = np.searchsorted(np.sort(iv[:, 0]), t, side="right")
    ended = np.searchsorted(np.sort(iv[:, 1]), t, side="left")
    return started - ended > 0


def lead_summary(lead_ms) -> dict:
    """Median and inter-quartile range (ms) of lead times; NaN when there are none."""
    lead = np.asarray(lead_ms, dtype=float)
    if lead.size == 0:
        return {"lead_ms_median": float("nan"), "lead_ms_iqr_low": float("nan"), "lead_ms_iqr_high": float("nan")}
    q1, med, q3 = np.percentile(lead, [25, 50, 75])
    return {"lead_ms_median": float(med), "lead_ms_iqr_low": float(q1), "lead_ms_iqr_high": float(q3)}


def scores_at(t: np.ndarray, p: np.ndarray, instants: np.ndarray) -> np.ndarray:
    """Trace values at the trace instants nearest to `instants` (NaN farther than half a step or outside).

    Parameters
    ----------
    t, p : ndarray, shape (n,)
        Trace instants (s, increasing, evenly stepped) and scores.
    instants : ndarray, any shape
        Query times, seconds.

    Returns
    -------
    values : ndarray, shape of `instants`
    """
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float)
    q = np.asarray(instants, dtype=float)
    if t.size == 0:
        return np.full(q.shape, np.nan)
    half = median_step_s(t) / 2
    i = np.clip(np.searchsorted(t, q), 0, t.size - 1)
    before = np.clip(i - 1, 0, t.size - 1)
    i = np.where(np.abs(t[before] - q) <= np.abs(t[i] - q), before, i)
    return np.where(np.abs(t[i] - q) <= half + 1e-9, p[i], np.nan)


def auc_over_time(target_scores: np.ndarray, normal_scores: np.ndarray) -> np.ndarray:
    """AUC at each offset of the targets' scores against all normal-driving scores.

    Parameters
    ----------
    target_scores : ndarray, shape (n_offsets, n_targets)
        Score of each emergency at each offset from its stimulus (or pedal) (NaN = not scored there), e.g.
        ``scores_at(t, p, stim_s[None, :] + offsets_s[:, None])``.
    normal_scores : ndarray, shape (n_normal,)
        Scores of the trace during normal driving.

    Returns
    -------
    auc : ndarray, shape (n_offsets,)
        NaN where no target or no normal score exists.
    """
    pos_all = np.asarray(target_scores, dtype=float)
    neg = np.asarray(normal_scores, dtype=float).ravel()
    out = np.full(pos_all.shape[0], np.nan)
    for j, row in enumerate(pos_all):
        pos = row[np.isfinite(row)]
        if pos.size and neg.size:
            out[j] = roc_auc(np.r_[np.ones(pos.size), np.zeros(neg.size)], np.r_[pos, neg])
    return out


# -- event level: detections before the pedal / EMG against false alarms, over thresholds ----------------------

#: False alarms per minute of normal driving at which operating points are reported.
FA_BUDGETS_PER_MIN = (0.25, 0.5, 1.0, 2.0)
#: Circular shifts per trace behind the chance curve, and the smallest shift (s) either way round: longer than
#: a trial (stimulus to press plus the 3 s normal-driving margin), so no shifted alarm keeps its own trial.
N_SURROGATES = 100
MIN_SHIFT_S = 10.0


@dataclass(frozen=True)
class EventTrace:
    """One held-out recording's score trace and what the event-level metrics compare it with.

    Build it with :meth:`build`, which keeps only the emergencies and hard negatives that start inside the
    scored span (a calibrated trace starts after the calibration period).

    Attributes
    ----------
    t, p : ndarray, shape (n,)
        Scored instants (s, increasing, evenly stepped) and scores.
    threshold : float
        The trace's operating threshold (the bundle's, or the driver's after calibration).
    stim_s, pedal_s, emg_s : ndarray, shape (n_emergencies,)
        Stimulus, pedal-press and EMG-onset times (s) of the emergencies; ``emg_s`` is NaN where no EMG onset
        was found.
    normal : ndarray of bool, shape (n,)
        Normal-driving instants.
    hard_windows : ndarray, shape (n_hard, 2)
        ``[start, end]`` s of the hard negatives.
    in_window : ndarray of bool, shape (n,)
        Instants inside an emergency's detection window ``[stim, stim + detect_window_s]`` or a hard negative's.
    """

    t: np.ndarray
    p: np.ndarray
    threshold: float
    stim_s: np.ndarray
    pedal_s: np.ndarray
    emg_s: np.ndarray
    normal: np.ndarray
    hard_windows: np.ndarray
    in_window: np.ndarray

    @classmethod
    def build(cls, t, p, threshold, stim_s, pedal_s, emg_s, normal, hard_windows=None,
              rule: DetectionRule = DetectionRule()) -> EventTrace:
        """Validate a trace and its events and keep the events that start inside it (arguments as the
        attributes; `emg_s` may be None)."""
        t = np.asarray(t, dtype=float)
        p = np.asarray(p, dtype=float)
        if t.shape != p.shape or t.ndim != 1 or t.size == 0:
            raise ValidationError(f"trace: expected t and p of equal non-empty 1-D shape, got {t.shape} and {p.shape}")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise ValidationError("trace: expected increasing times")
        normal = np.asarray(normal, dtype=bool)
        if normal.shape != t.shape:
            raise ValidationError(f"normal: expected one flag per trace instant ({t.size}), got {normal.size}")
        stim_s = np.asarray(stim_s, dtype=float).ravel()
        pedal_s = np.asarray(pedal_s, dtype=float).ravel()
        emg_s = np.full(stim_s.shape, np.nan) if emg_s is None else np.asarray(emg_s, dtype=float).ravel()
        if not stim_s.shape == pedal_s.shape == emg_s.shape:
            raise ValidationError(f"events: expected one pedal press and one EMG onset per stimulus ({stim_s.size}), "
                                  f"got {pedal_s.size} and {emg_s.size}")
        hard = np.zeros((0, 2)) if hard_windows is None else np.asarray(hard_windows, dtype=float).reshape(-1, 2)
        keep = (stim_s >= t[0]) & (stim_s <= t[-1])
        hard = hard[(hard[:, 0] >= t[0]) & (hard[:, 0] <= t[-1])]
        stim_s, pedal_s, emg_s = stim_s[keep], pedal_s[keep], emg_s[keep]
        windows = np.r_[np.c_[stim_s, stim_s + rule.detect_window_s], hard]
        return cls(t, p, float(threshold), stim_s, pedal_s, emg_s, normal, hard, in_intervals(t, windows))

    @property
    def step_s(self) -> float:
        """The trace step, seconds (0 for a single instant)."""
        return median_step_s(self.t)


class _DetectionRates:
    """Rates of detection counts over a threshold grid, shape (n_thr,) — or (n_surrogates, n_thr) for
    surrogates: percent of emergencies detected before the pedal, percent of those with an EMG onset detected
    before it, and false alarms per minute of normal driving."""

    @property
    def before_pedal_pct(self) -> np.ndarray:
        return _pct(self.n_before_pedal, self.n_emergencies)

    @property
    def before_emg_pct(self) -> np.ndarray:
        return _pct(self.n_before_emg, self.n_with_emg)

    @property
    def false_alarms_per_min(self) -> np.ndarray:
        return _rate(self.n_false_alarms, self.normal_minutes)


@dataclass(frozen=True)
class EventCurve(_DetectionRates):
    """Event-level detection against false alarms of one trace or several pooled, at each threshold of a grid.

    Add two curves on the same grid with ``+``: counts and minutes add, emergencies concatenate.

    Attributes
    ----------
    thresholds : ndarray, shape (n_thr,)
        Increasing.
    n_emergencies, n_with_emg : int
        Emergencies, and those of them with an EMG onset (the denominator of "before EMG").
    normal_minutes, other_minutes : float
        Normal driving, and the time neither normal nor in a detection window (where other alarms fall).
    n_before_pedal, n_before_emg, n_false_alarms, n_other_alarms : ndarray of int, shape (n_thr,)
        Emergencies with an alarm in ``[stimulus, pedal)`` and in ``[stimulus, EMG onset)``; alarms in normal
        driving; alarms neither in normal driving nor in a detection window.
    lead_ms : ndarray, shape (n_thr, n_emergencies)
        Pedal minus the first alarm in ``[stimulus, pedal)``, ms; NaN where there is none.
    """

    thresholds: np.ndarray
    n_emergencies: int
    n_with_emg: int
    normal_minutes: float
    other_minutes: float
    n_before_pedal: np.ndarray
    n_before_emg: np.ndarray
    n_false_alarms: np.ndarray
    n_other_alarms: np.ndarray
    lead_ms: np.ndarray

    def __add__(self, other: EventCurve) -> EventCurve:
        _same_grid(self.thresholds, other.thresholds)
        return EventCurve(self.thresholds, self.n_emergencies + other.n_emergencies,
                          self.n_with_emg + other.n_with_emg, self.normal_minutes + other.normal_minutes,
                          self.other_minutes + other.other_minutes, self.n_before_pedal + other.n_before_pedal,
                          self.n_before_emg + other.n_before_emg, self.n_false_alarms + other.n_false_alarms,
                          self.n_other_alarms + other.n_other_alarms, np.hstack([self.lead_ms, other.lead_ms]))



@dataclass(frozen=True)
class SurrogateCurves(_DetectionRates):
    """:class:`EventCurve` counts of circularly shifted traces: one row per surrogate.

    Add two on the same grid with ``+`` (surrogate ``r`` of the sum shifts every trace by its own offset ``r``).

    Attributes
    ----------
    thresholds : ndarray, shape (n_thr,)
    n_emergencies, n_with_emg : int
    normal_minutes : float
    n_before_pedal, n_before_emg, n_false_alarms : ndarray of int, shape (n_surrogates, n_thr)
    """

    thresholds: np.ndarray
    n_emergencies: int
    n_with_emg: int
    normal_minutes: float
    n_before_pedal: np.ndarray
    n_before_emg: np.ndarray
    n_false_alarms: np.ndarray

    def __add__(self, other: SurrogateCurves) -> SurrogateCurves:
        _same_grid(self.thresholds, other.thresholds)
        if self.n_before_pedal.shape != other.n_before_pedal.shape:
            raise ValidationError(f"surrogates: expected equal counts, got {self.n_before_pedal.shape[0]} and "
                                  f"{other.n_before_pedal.shape[0]}")
        return SurrogateCurves(self.thresholds, self.n_emergencies + other.n_emergencies,
                               self.n_with_emg + other.n_with_emg, self.normal_minutes + other.normal_minutes,
                               self.n_before_pedal + other.n_before_pedal, self.n_before_emg + other.n_before_emg,
                               self.n_false_alarms + other.n_false_alarms)



def threshold_grid(scores, n_tail: int = 150, n_body: int = 10) -> np.ndarray:
    """Thresholds to sweep: quantiles of the scores, dense in the upper tail where false alarms become rare.

    Working from quantiles rather than fixed values keeps the grid fine whatever the scores' scale (raw or
    calibrated probabilities). The last threshold lies above every score, so each budget has an operating point.

    Parameters
    ----------
    scores : array-like, any shape
        All scores the curves will compare (e.g. every held-out trace of one pipeline).
    n_tail : int
        Quantile levels ``1 - q`` log-spaced from 0.5 down to one score.
    n_body : int
        Quantile levels evenly spaced in [0, 0.5].

    Returns
    -------
    thresholds : ndarray, shape (n_thr,)
        Increasing and distinct; ``n_thr <= n_body + n_tail + 2``.
    """
    p = np.asarray(scores, dtype=float).ravel()
    p = p[np.isfinite(p)]
    if p.size == 0:
        raise ValidationError("scores: expected finite trace scores to sweep thresholds over, got none")
    levels = np.r_[np.linspace(0.0, 0.5, n_body + 1), 1.0 - np.geomspace(0.5, 1.0 / max(p.size, 2), n_tail)]
    return np.unique(np.r_[np.quantile(p, levels), np.nextafter(p.max(), np.inf)])


def event_curves(
    trace: EventTrace,
    thresholds: np.ndarray,
    rule: DetectionRule = DetectionRule(),
    n_surrogates: int = 0,
    min_shift_s: float = MIN_SHIFT_S,
    random_state: int = 0,
) -> tuple[EventCurve, SurrogateCurves]:
    """The event-level curve of one trace over `thresholds`, and its circularly shifted surrogates.

    Alarms follow :func:`~bci_brake.detection.alarm_times` once per threshold. A surrogate moves the alarms by
    ``s`` steps round the trace (``(i + s) mod n``) while events and the normal-driving mask stay: every trial
    keeps its own timing and the alarms' own structure is unchanged, only their alignment to the events is
    broken. ``s`` is uniform in ``[min_shift_s, duration - min_shift_s]``.

    Parameters
    ----------
    trace : EventTrace
    thresholds : ndarray, shape (n_thr,)
        Increasing (e.g. :func:`threshold_grid`; shared by traces that will be pooled).
    rule : DetectionRule
    n_surrogates : int
        Shifted copies (0: none).
    min_shift_s : float
        Smallest shift either way round, seconds.
    random_state : int
        Seed of the shifts.

    Returns
    -------
    curve : EventCurve
    surrogates : SurrogateCurves
        ``n_surrogates`` rows.
    """
    thresholds = np.asarray(thresholds, dtype=float).ravel()
    if thresholds.size == 0 or np.any(np.diff(thresholds) <= 0):
        raise ValidationError("thresholds: expected a non-empty increasing grid")
    t, n, n_thr = trace.t, trace.t.size, thresholds.size
    step = trace.step_s
    # every alarm as one sorted integer key: threshold index * n + trace index, so that one searchsorted
    # answers "is there an alarm of threshold j in [lo, hi)" for all thresholds and events at once
    keys = np.concatenate([j * n + np.searchsorted(t, alarm_times(t, trace.p, thr, rule))
                           for j, thr in enumerate(thresholds)]).astype(np.int64)
    which, at = keys // n, keys % n
    base = (np.arange(n_thr, dtype=np.int64) * n)[:, None]
    lo = np.searchsorted(t, trace.stim_s, side="left")
    hi_pedal = np.maximum(np.searchsorted(t, trace.pedal_s, side="left"), lo)  # first instant not before it
    has_emg = np.isfinite(trace.emg_s)
    hi_emg = np.where(has_emg, np.searchsorted(t, np.where(has_emg, trace.emg_s, 0.0), side="left"), lo)
    hi_emg = np.maximum(hi_emg, lo)

    def count(a, b):  # alarms per threshold with trace index in [a, b), a <= b <= n
        return np.searchsorted(keys, base + b) - np.searchsorted(keys, base + a)

    def hit(hi, shift):  # (n_thr, n_emergencies): an alarm moved by `shift` steps lies in [lo, hi)
        start = (lo - shift) % n
        stop = start + (hi - lo)
        return (count(start, np.minimum(stop, n)) + count(0, np.maximum(stop - n, 0))) > 0

    def false_alarms(shift):
        return np.bincount(which, weights=trace.normal[(at + shift) % n], minlength=n_thr).astype(np.int64)

    first = np.searchsorted(keys, base + lo)
    first_at = keys[np.minimum(first, max(keys.size - 1, 0))] - base if keys.size else np.zeros_like(first)
    detected = (first < keys.size) & (first_at < hi_pedal) if keys.size else np.zeros(first.shape, bool)
    lead_ms = np.where(detected, np.round((trace.pedal_s - t[np.clip(first_at, 0, n - 1)]) * 1000.0, 3), np.nan)
    other = ~trace.normal & ~trace.in_window
    curve = EventCurve(
        thresholds, int(trace.stim_s.size), int(has_emg.sum()), float(trace.normal.sum() * step / 60.0),
        float(other.sum() * step / 60.0), detected.sum(axis=1), hit(hi_emg, 0).sum(axis=1), false_alarms(0),
        np.bincount(which, weights=other[at], minlength=n_thr).astype(np.int64), lead_ms.reshape(n_thr, -1),
    )
    shifts = _shifts(n, step, n_surrogates, min_shift_s, random_state)
    surrogates = SurrogateCurves(
        thresholds, curve.n_emergencies, curve.n_with_emg, curve.normal_minutes,
        np.array([hit(hi_pedal, s).sum(axis=1) for s in shifts], dtype=np.int64).reshape(-1, n_thr),
        np.array([hit(hi_emg, s).sum(axis=1) for s in shifts], dtype=np.int64).reshape(-1, n_thr),
        np.array([false_alarms(s) for s in shifts], dtype=np.int64).reshape(-1, n_thr),
    )
    return curve, surrogates


def _shifts(n: int, step_s: float, n_surrogates: int, min_shift_s: float, random_state: int) -> np.ndarray:
    if int(n_surrogates) != n_surrogates or n_surrogates < 0:
        raise ConfigError(f"n_surrogates: expected a non-negative integer, got {n_surrogates!r}")
    if n_surrogates == 0:
        return np.zeros(0, dtype=np.int64)
    m = max(1, int(np.ceil(min_shift_s / step_s - 1e-9))) if step_s > 0 else n
    if n - m < m:
        raise ValidationError(f"trace: expected at least {2 * min_shift_s:g} s to shift by {min_shift_s:g} s or "
                              f"more either way, got {n * step_s:.1f} s")
    return np.random.default_rng(random_state).integers(m, n - m + 1, size=int(n_surrogates))


def operating_index(false_alarms_per_min: np.ndarray, budget: float) -> np.ndarray:
    """Index of the lowest threshold whose false-alarm rate, and that of every higher one, is within `budget`.

    The sweep comes down from the highest threshold and stops before the first one over budget, as a threshold
    calibration would: a threshold so low that the score never falls back below it raises one alarm per trace
    and would look within any budget, yet nothing below an over-budget threshold is a usable operating point.

    Parameters
    ----------
    false_alarms_per_min : ndarray, shape (..., n_thr)
        Rates at increasing thresholds (NaN never qualifies).
    budget : float
        False alarms per minute of normal driving.

    Returns
    -------
    index : ndarray of int, shape (...)
        -1 where no threshold qualifies.
    """
    ok = np.asarray(false_alarms_per_min, dtype=float) <= budget * (1 + 1e-9)
    # within budget here and at every higher threshold (NaN counts as over)
    ok_above = np.flip(np.logical_and.accumulate(np.flip(ok, axis=-1), axis=-1), axis=-1)
    return np.where(ok_above.any(axis=-1), np.argmax(ok_above, axis=-1), -1)


def operating_points(
    curve: EventCurve,
    budgets=FA_BUDGETS_PER_MIN,
    surrogates: SurrogateCurves | None = None,
    quantile: float = 0.95,
) -> list[dict]:
    """The curve at each false-alarm budget: the lowest threshold within it and what it detects there.

    Parameters
    ----------
    curve : EventCurve
    budgets : sequence of float
        False alarms per minute of normal driving.
    surrogates : SurrogateCurves, optional
        Adds the `quantile` over surrogates of their detection rates at their own operating points (a chance
        detector held to the same budget).
    quantile : float
        In (0, 1).

    Returns
    -------
    points : list of dict
        Per budget: ``budget_per_min``, ``threshold``, ``false_alarms_per_min``, ``n_false_alarms``,
        ``n_emergencies``, ``n_before_pedal``, ``before_pedal_pct``, ``n_with_emg``, ``n_before_emg``,
        ``before_emg_pct``, ``lead_ms_median`` (over emergencies detected before the pedal),
        ``n_other_alarms``, and with surrogates ``chance_before_pedal_pct`` and ``chance_before_emg_pct``
        (NaN where nothing qualifies).
    """
    points = []
    for b in budgets:
        j = int(operating_index(curve.false_alarms_per_min, b))
        point = {"budget_per_min": float(b), "n_emergencies": curve.n_emergencies, "n_with_emg": curve.n_with_emg}
        if j < 0:
            point.update(dict.fromkeys(("threshold", "false_alarms_per_min", "n_false_alarms", "n_before_pedal",
                                        "before_pedal_pct", "n_before_emg", "before_emg_pct", "lead_ms_median",
                                        "n_other_alarms"), float("nan")))
        else:
            lead = curve.lead_ms[j][np.isfinite(curve.lead_ms[j])]
            point.update({
                "threshold": float(curve.thresholds[j]),
                "false_alarms_per_min": float(curve.false_alarms_per_min[j]),
                "n_false_alarms": int(curve.n_false_alarms[j]),
                "n_before_pedal": int(curve.n_before_pedal[j]),
                "before_pedal_pct": float(curve.before_pedal_pct[j]),
                "n_before_emg": int(curve.n_before_emg[j]),
                "before_emg_pct": float(curve.before_emg_pct[j]),
                "lead_ms_median": float(np.median(lead)) if lead.size else float("nan"),
                "n_other_alarms": int(curve.n_other_alarms[j]),
            })
        if surrogates is not None:
            point["chance_before_pedal_pct"] = _chance_at(surrogates, surrogates.before_pedal_pct, b, quantile)
            point["chance_before_emg_pct"] = _chance_at(surrogates, surrogates.before_emg_pct, b, quantile)
        points.append(point)
    return points


def detection_at_budgets(false_alarms_per_min: np.ndarray, detected_pct: np.ndarray, budgets) -> np.ndarray:
    """Detection rate at the operating point of each budget: the curve as a function of the budget.

    Parameters
    ----------
    false_alarms_per_min, detected_pct : ndarray, shape (..., n_thr)
        A curve (or one per surrogate) at increasing thresholds.
    budgets : array-like, shape (n_budgets,)
        False alarms per minute.

    Returns
    -------
    detected_pct : ndarray, shape (..., n_budgets)
        NaN where no threshold is within the budget.
    """
    fa = np.asarray(false_alarms_per_min, dtype=float)
    det = np.asarray(detected_pct, dtype=float)
    out = []
    for b in np.asarray(budgets, dtype=float).ravel():
        j = operating_index(fa, b)
        v = np.take_along_axis(det, np.maximum(j, 0)[..., None], axis=-1)[..., 0]
        out.append(np.where(j >= 0, v, np.nan))
    return np.stack(out, axis=-1) if out else np.zeros(det.shape[:-1] + (0,))


def _chance_at(surrogates: SurrogateCurves, detected_pct: np.ndarray, budget: float, quantile: float) -> float:
    v = detection_at_budgets(surrogates.false_alarms_per_min, detected_pct, [budget])[:, 0]
    v = v[np.isfinite(v)]
    return float(np.quantile(v, quantile)) if v.size else float("nan")


def _pct(n, total) -> np.ndarray:
    n = np.asarray(n, dtype=float)
    return 100.0 * n / total if total else np.full(n.shape, np.nan)


def _rate(n, minutes) -> np.ndarray:
    n = np.asarray(n, dtype=float)
    return n / minutes if minutes > 0 else np.full(n.shape, np.nan)


def _same_grid(a: np.ndarray, b: np.ndarray) -> None:
    if a.shape != b.shape or not np.array_equal(a, b):
        raise ValidationError("curves: expected the same threshold grid to pool them")


__all__ = [
    "FA_BUDGETS_PER_MIN",
    "MIN_SHIFT_S",
    "N_SURROGATES",
    "DetectionRule",
    "EventCurve",
    "EventTrace",
    "SurrogateCurves",
    "alarm_times",
    "auc_over_time",
    "balanced_accuracy",
    "shifted_aucs",
    "detection_at_budgets",
    "event_curves",
    "in_intervals",
    "lead_summary",
    "online_metrics",
    "operating_index",
    "operating_points",
    "roc_auc",
    "roc_points",
    "scores_at",
    "threshold_grid",
]
