"""Offline and pseudo-online metrics: ROC-AUC, balanced accuracy, permutation chance, and detections on score traces.

Offline metrics score labelled windows. Online metrics score a *trace* — the bundle's probability every step
(50 ms) over a whole recording, as a live session sees it — against the recording's emergencies:

- an *alarm* fires when ``p >= threshold`` holds for ``k_consecutive`` steps in a row (at the k-th step), and
  no other alarm fires for ``refractory_s`` seconds after it (as a live brake assistant would hold off);
- an emergency is *detected* by the first alarm in ``[stimulus, stimulus + detect_window_s]``; its lead time is
  ``pedal - alarm`` (positive = before the foot reached the pedal);
- a *false alarm* is an alarm during normal driving (the caller's mask: ≥ 3 s from any stimulus or press, the
  Haufe 2011 non-target definition), counted per minute of normal driving;
- hard negatives (``lead_slow`` stimuli, self-paced ``voluntary_brake`` presses) are counted separately: the
  fraction of them with an alarm in their window.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from ..detection import DetectionRule, alarm_times
from ..validation import ValidationError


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


def chance_auc(
    y: np.ndarray, p: np.ndarray, n_permutations: int = 200, quantile: float = 0.95, random_state: int = 0
) -> float:
    """The `quantile` of the AUC under random relabelling of the test windows (scores fixed).

    An AUC above it is unlikely (p < 1 - quantile) for a classifier that knows nothing; with few targets it
    lies well above the theoretical 0.5.

    Parameters
    ----------
    y, p : ndarray, shape (n,)
        Test labels and scores.
    n_permutations : int
        Label permutations.
    quantile : float
        In (0, 1).
    random_state : int
        Seed of the permutations.
    """
    y, p = _check_pair(y, p)
    n1 = int(y.sum())
    n0 = y.size - n1
    if n1 == 0 or n0 == 0:
        return float("nan")
    rng = np.random.default_rng(random_state)
    ranks = stats.rankdata(p)
    # a permutation of the labels is a random choice of which n1 ranks belong to the "targets"
    perm = rng.permuted(np.tile(y.astype(bool), (n_permutations, 1)), axis=1)
    aucs = ((perm * ranks).sum(axis=1) - n1 * (n1 + 1) / 2) / (n1 * n0)
    return float(np.quantile(aucs, quantile))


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
        ``normal_minutes``, ``false_alarms_per_min``, ``n_hard_negatives``, ``n_hard_negative_alarms``.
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
    step = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    normal_minutes = normal.sum() * step / 60.0
    # an alarm lies in normal driving when the trace instant it fired at is flagged normal
    at = np.searchsorted(t, alarms)
    n_fa = int(normal[at].sum()) if alarms.size else 0
    hard = np.zeros((0, 2)) if hard_negative_windows is None else np.asarray(hard_negative_windows, float)
    hard = hard.reshape(-1, 2)
    n_hard_alarm = int(sum(bool(((alarms >= a) & (alarms <= b)).any()) for a, b in hard))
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
    }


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
    half = float(np.median(np.diff(t))) / 2 if t.size > 1 else 0.0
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


__all__ = [
    "DetectionRule",
    "alarm_times",
    "auc_over_time",
    "balanced_accuracy",
    "chance_auc",
    "lead_summary",
    "online_metrics",
    "roc_auc",
    "roc_points",
    "scores_at",
]
