"""Decision thresholds chosen on out-of-fold training predictions.

Two rules:

- ``youden``: maximise sensitivity + specificity − 1 over the ROC curve (balanced accuracy);
- ``far``: the lowest threshold whose false alarms stay within a target rate per minute of normal driving.

The false-alarm rate is estimated from the non-target windows: normal-driving instants are spaced
``normal_step_s`` seconds apart (:class:`~bci_brake.events.LabelDefinition`, 0.5 s by default), so a fraction
``f`` of them above threshold corresponds to about ``f * 60 / normal_step_s`` alarms per minute. This is an
approximation: it counts every scored instant above threshold as one alarm (a detector scored every 50 ms
would merge neighbouring crossings into one alarm), and the few hard-negative windows (``lead_slow``,
``voluntary_brake``) count as normal driving. The pseudo-online evaluation measures the real rate.
"""

from __future__ import annotations

import numpy as np

from ..validation import ValidationError


def far_per_min(p_nontarget: np.ndarray, threshold: float, normal_step_s: float) -> float:
    """Estimated false alarms per minute of normal driving at `threshold` (see the module docstring).

    Parameters
    ----------
    p_nontarget : ndarray, shape (n,)
        Probabilities of the non-target windows.
    threshold : float
        A window alarms when ``p >= threshold``.
    normal_step_s : float
        Spacing of the normal-driving instants in seconds.
    """
    p = np.asarray(p_nontarget, dtype=float)
    return float(np.mean(p >= threshold) * 60.0 / normal_step_s) if p.size else 0.0


def far_threshold(y: np.ndarray, p: np.ndarray, target_per_min: float, normal_step_s: float) -> float:
    """Lowest threshold with at most ``target_per_min`` estimated false alarms per minute.

    Parameters
    ----------
    y : ndarray of int, shape (n,)
        1 target, 0 non-target.
    p : ndarray, shape (n,)
        Out-of-fold probabilities.
    target_per_min : float
        Allowed false alarms per minute of normal driving.
    normal_step_s : float
        Spacing of normal-driving instants (s).

    Returns
    -------
    threshold : float
        ``p >= threshold`` alarms; exceeding at most ``floor(target_per_min * normal_step_s / 60 * n0)`` of the
        ``n0`` non-target windows.
    """
    y, p = _check(y, p)
    p0 = np.sort(p[y == 0])[::-1]
    allowed = int(np.floor(target_per_min * normal_step_s / 60.0 * p0.size + 1e-9))
    if allowed >= p0.size:
        return float(p.min())
    # just above the (allowed+1)-th highest non-target: exactly `allowed` or fewer (ties) lie at or above it
    return float(np.nextafter(p0[allowed], np.inf))


def youden_threshold(y: np.ndarray, p: np.ndarray) -> float:
    """Threshold maximising Youden's J = TPR − FPR (first maximum, i.e. the highest such threshold)."""
    from sklearn.metrics import roc_curve

    y, p = _check(y, p)
    fpr, tpr, thr = roc_curve(y, p)
    finite = np.isfinite(thr)
    j = np.where(finite, tpr - fpr, -np.inf)
    return float(thr[int(np.argmax(j))])


def choose_threshold(y: np.ndarray, p: np.ndarray, rule: dict, normal_step_s: float) -> float:
    """Apply a validated rule (see :func:`bci_brake.pipelines.registry.validate_threshold`)."""
    method = rule["method"]
    if method == "fixed":
        return float(rule["value"])
    if method == "youden":
        return youden_threshold(y, p)
    return far_threshold(y, p, rule["far_per_min"], normal_step_s)


def _check(y, p):
    y = np.asarray(y).astype(int)
    p = np.asarray(p, dtype=float)
    if y.shape != p.shape or y.ndim != 1:
        raise ValidationError(f"y, p: expected two 1-D arrays of equal length, got {y.shape} and {p.shape}")
    if not ((y == 0).any() and (y == 1).any()):
        raise ValidationError("y: expected both targets and non-targets to choose a threshold, got one class")
    return y, p
