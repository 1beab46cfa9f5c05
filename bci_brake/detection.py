"""How a live detector turns a score trace into alarms: the rule shared by thresholds and the online evaluation.

A trace is a bundle's probability every step (e.g. 50 ms) over a recording. The rule first accumulates the
evidence causally: with ``evidence_s > 0`` the score at each step is the mean of the trace over the last
``evidence_s`` seconds (single 50 ms scores of a weak cross-subject model are noisy; their running mean over a
few steps is not). An *alarm* fires when that score ``>= threshold`` holds for ``k_consecutive`` steps in a row
(at the k-th step), and no other alarm fires for ``refractory_s`` seconds after it, as a live brake assistant
would hold off. Thresholds (training), labeling, live sessions and the evaluation all call :func:`alarm_times`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .validation import ConfigError, ValidationError

#: Seconds between scores of a trace: pseudo-online evaluation, the traces a ``far`` threshold is measured on,
#: and the default of live sessions.
SCORING_STEP_S = 0.05


@dataclass(frozen=True)
class DetectionRule:
    """How a score trace turns into alarms and detections.

    Attributes
    ----------
    k_consecutive : int
        Steps in a row with ``p >= threshold`` before an alarm fires (1 = first crossing).
    refractory_s : float
        Seconds after an alarm during which no other alarm fires.
    detect_window_s : float
        An emergency counts as detected by an alarm within this many seconds after its stimulus (1.2 s: the
        longest Haufe 2011 reaction time that still makes a target).
    evidence_s : float
        Seconds of trace averaged (causally) into each step's score; 0 = the step's own score.
    """

    k_consecutive: int = 1
    refractory_s: float = 2.0
    detect_window_s: float = 1.2
    evidence_s: float = 0.0

    def __post_init__(self):
        if int(self.k_consecutive) != self.k_consecutive or self.k_consecutive < 1:
            raise ConfigError(f"k_consecutive: expected a positive integer, got {self.k_consecutive!r}")
        if self.refractory_s < 0:
            raise ConfigError(f"refractory_s: expected >= 0, got {self.refractory_s!r}")
        if self.detect_window_s <= 0:
            raise ConfigError(f"detect_window_s: expected > 0, got {self.detect_window_s!r}")
        if not 0 <= self.evidence_s <= 5:
            raise ConfigError(f"evidence_s: expected 0 to 5 s, got {self.evidence_s!r}")

    @classmethod
    def from_threshold_rule(cls, rule: dict) -> DetectionRule:
        """The detector of a validated ``far`` threshold rule (its ``k_consecutive``, ``refractory_s``,
        ``evidence_s``; the defaults where absent)."""
        return cls(**{k: rule[k] for k in ("k_consecutive", "refractory_s", "evidence_s") if k in rule})

    def to_dict(self) -> dict:
        return {"k_consecutive": int(self.k_consecutive), "refractory_s": float(self.refractory_s),
                "detect_window_s": float(self.detect_window_s), "evidence_s": float(self.evidence_s)}

    def evidence(self, p: np.ndarray, step_s: float) -> np.ndarray:
        """The accumulated score at each step: the causal running mean of `p` over ``evidence_s`` seconds.

        Parameters
        ----------
        p : ndarray, shape (n,)
            Scores every `step_s` seconds.

        Returns
        -------
        e : ndarray, shape (n,)
            `p` itself when ``evidence_s`` spans one step or less; the first steps average what exists.
        """
        p = np.asarray(p, dtype=float)
        k = int(round(self.evidence_s / step_s)) if step_s > 0 else 1
        if k <= 1 or p.size == 0:
            return p
        c = np.concatenate([[0.0], np.cumsum(p)])
        i = np.arange(1, p.size + 1)
        lo = np.maximum(i - k, 0)
        return (c[i] - c[lo]) / (i - lo)


def alarm_times(t: np.ndarray, p: np.ndarray, threshold: float, rule: DetectionRule = DetectionRule()) -> np.ndarray:
    """Instants at which a live detector following `rule` would raise an alarm.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Scored instants in seconds, increasing.
    p : ndarray, shape (n,)
        Scores at `t`.
    threshold : float
        Alarm when ``p >= threshold``.

    Returns
    -------
    alarms : ndarray, shape (n_alarms,)
        Seconds, increasing.
    """
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float)
    if t.shape != p.shape or t.ndim != 1:
        raise ValidationError(f"trace: expected t and p of equal 1-D shape, got {t.shape} and {p.shape}")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise ValidationError("trace: expected increasing times")
    step_s = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    above = rule.evidence(p, step_s) >= threshold
    # length of the run of consecutive supra-threshold steps ending at each step
    idx = np.arange(above.size)
    last_below = np.maximum.accumulate(np.where(~above, idx, -1))
    run = idx - last_below
    candidates = t[run == rule.k_consecutive]
    alarms = []
    next_allowed = -np.inf
    for c in candidates:
        if c >= next_allowed:
            alarms.append(c)
            next_allowed = c + rule.refractory_s
    return np.asarray(alarms, dtype=float)


__all__ = ["DetectionRule", "alarm_times"]
