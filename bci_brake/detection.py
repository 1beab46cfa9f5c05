"""How a live detector turns a score trace into alarms: the rule shared by thresholds and the online evaluation.

A trace is a bundle's probability every step (e.g. 50 ms) over a recording. The rule first accumulates the
evidence causally, in one of two ways (single 50 ms scores of a weak cross-subject model are noisy; several
steps together are less so):

- ``evidence_s > 0``: the score at each step is the mean of the trace over the last ``evidence_s`` seconds;
- ``cusum_ref > 0``: Page's CUSUM on the log-odds. Each step adds ``logit(p) - logit(cusum_ref)`` to a sum
  held at or above 0, and the step's score is ``sigmoid(logit(cusum_ref) + sum)`` while the sum is positive
  (``p`` itself otherwise). Steps scoring above ``cusum_ref`` therefore add up, and a single step scores its own
  ``p``. For calibrated probabilities, ``logit(p) - logit(base rate)`` is the step's log-likelihood ratio, so
  the sum is a likelihood-ratio accumulator; ``cusum_ref`` above the base rate is its drift, and it is needed
  because neighbouring 50 ms windows overlap and their evidence is not independent. The score is a monotone
  transform of the sum onto [0, 1), so thresholds stay probabilities, but it is not a probability itself.

An *alarm* fires when that score ``>= threshold`` holds for ``k_consecutive`` steps in a row
(at the k-th step), and no other alarm fires for ``refractory_s`` seconds after it, as a live brake assistant
would hold off. Thresholds (training) and the evaluation call :func:`alarm_times`, and live sessions follow it
one score at a time; frame labels (``i_eeg``) report the accumulated score ``>= threshold`` at each frame
(:meth:`DetectionRule.evidence`), the detector's state, not its alarms.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .log_odds import logit
from .validation import ConfigError, ValidationError, is_finite_number, shown

#: Seconds between scores of a trace: pseudo-online evaluation, the traces a ``far`` threshold is measured on,
#: and the default of live sessions.
SCORING_STEP_S = 0.05


def fitted_step_s(threshold_rule: dict) -> float:
    """Seconds between the scores a card's threshold was fitted on: the rule's ``step_s``, else
    :data:`SCORING_STEP_S`."""
    return float(threshold_rule.get("step_s", SCORING_STEP_S))


def median_step_s(t, default: float = 0.0) -> float:
    """Seconds between the increasing instants `t` (n,) (s): their median step; `default` for fewer than two."""
    t = np.asarray(t, dtype=float)
    return float(np.median(np.diff(t))) if t.size > 1 else float(default)


def step_samples(step_s: float, sfreq: float) -> int:
    """Whole samples between scores every `step_s` seconds at `sfreq` Hz, at least one: the step every scoring
    path cuts, so training, evaluation, labeling and streams step alike (50 ms at 250 Hz is 12 samples)."""
    return max(1, int(round(step_s * sfreq)))


def steps_differ(step_s: float, fitted_step_s: float, sfreq: float | None = None) -> bool:
    """Whether scores every `step_s` s are not those every `fitted_step_s` s: compared in whole samples at `sfreq`
    (both are cut every whole number of samples), else by more than 1 %."""
    if sfreq is not None:
        return step_samples(step_s, sfreq) != step_samples(fitted_step_s, sfreq)
    return abs(step_s - fitted_step_s) > 0.01 * fitted_step_s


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
    cusum_ref : float
        Reference probability of the CUSUM accumulator (see the module docstring); 0 = no CUSUM. At most one of
        `evidence_s` and `cusum_ref` is set.
    """

    k_consecutive: int = 1
    refractory_s: float = 2.0
    detect_window_s: float = 1.2
    evidence_s: float = 0.0
    cusum_ref: float = 0.0

    def __post_init__(self):
        # NaN passes every `< 0` test (a NaN refractory period fired one alarm per trace): numbers, finite
        for name in ("k_consecutive", "refractory_s", "detect_window_s", "evidence_s", "cusum_ref"):
            value = getattr(self, name)
            if not is_finite_number(value):
                raise ConfigError(f"{name}: expected a finite number, got {shown(value)}")
        if int(self.k_consecutive) != self.k_consecutive or self.k_consecutive < 1:
            raise ConfigError(f"k_consecutive: expected a positive integer, got {self.k_consecutive!r}")
        if self.refractory_s < 0:
            raise ConfigError(f"refractory_s: expected >= 0, got {self.refractory_s!r}")
        if self.detect_window_s <= 0:
            raise ConfigError(f"detect_window_s: expected > 0, got {self.detect_window_s!r}")
        if not 0 <= self.evidence_s <= 5:
            raise ConfigError(f"evidence_s: expected 0 to 5 s, got {self.evidence_s!r}")
        if not 0 <= self.cusum_ref < 1:
            raise ConfigError(f"cusum_ref: expected a probability in [0, 1), got {self.cusum_ref!r}")
        if self.evidence_s > 0 and self.cusum_ref > 0:
            raise ConfigError(f"evidence_s and cusum_ref: expected at most one accumulator, got evidence_s="
                              f"{self.evidence_s!r} and cusum_ref={self.cusum_ref!r}")

    @classmethod
    def from_threshold_rule(cls, rule: dict) -> DetectionRule:
        """The detector of a validated ``far`` threshold rule (its ``k_consecutive``, ``refractory_s``,
        ``evidence_s``, ``cusum_ref``; the defaults where absent)."""
        return cls(**{k: rule[k] for k in ("k_consecutive", "refractory_s", "evidence_s", "cusum_ref") if k in rule})

    def to_dict(self) -> dict:
        return {"k_consecutive": int(self.k_consecutive), "refractory_s": float(self.refractory_s),
                "detect_window_s": float(self.detect_window_s), "evidence_s": float(self.evidence_s),
                "cusum_ref": float(self.cusum_ref)}

    def accumulator(self, step_s: float) -> RunningMean | Cusum:
        """A fresh accumulator of this rule's evidence for scores every `step_s` seconds: a
        :class:`RunningMean` over ``evidence_s`` (one step when 0) or a :class:`Cusum` with ``cusum_ref``."""
        if self.cusum_ref > 0:
            return Cusum(self.cusum_ref)
        return RunningMean(evidence_steps(self.evidence_s, step_s))

    def check_step(self, step_s: float, fitted_step_s: float, name: str = "step", sfreq: float | None = None) -> None:
        """Refuse scores every `step_s` seconds for a CUSUM fitted on scores every `fitted_step_s`: its sum adds
        one increment per step, so its threshold holds only at the step it was fitted at (a running mean spans
        seconds and holds at any step).

        Parameters
        ----------
        sfreq : float, optional
            EEG rate of scores cut every whole number of samples: the steps then compare in samples (training
            and scoring both round 50 ms to 12 samples at 250 Hz).

        Raises
        ------
        ValidationError
            When the rule has a CUSUM and the two steps differ: in samples at `sfreq`, else by more than 1 %. It
            names the fitted step as cut at `sfreq` (50 ms is 48 ms at 250 Hz), as ``evaluate``'s step note does.
        """
        if self.cusum_ref > 0 and steps_differ(step_s, fitted_step_s, sfreq):
            fitted = fitted_step_s if sfreq is None else step_samples(fitted_step_s, sfreq) / sfreq  # as cut
            raise ValidationError(f"{name}: expected scores every {fitted * 1000:.4g} ms, the step the model's "
                                  f"CUSUM (cusum_ref {self.cusum_ref:g}) was fitted at, got {step_s * 1000:.4g} ms")

    def evidence(self, p: np.ndarray, step_s: float) -> np.ndarray:
        """The accumulated score at each step: the causal running mean of `p` over ``evidence_s`` seconds, or
        the CUSUM score with ``cusum_ref`` (see the module docstring).

        Parameters
        ----------
        p : ndarray, shape (n,)
            Scores every `step_s` seconds.

        Returns
        -------
        e : ndarray, shape (n,)
            `p` itself when ``evidence_s`` spans one step or less and there is no CUSUM; the first steps of a
            running mean average what exists, a CUSUM starts from 0.
        """
        return self.accumulator(step_s).scores(np.asarray(p, dtype=float))


def evidence_steps(evidence_s: float, step_s: float) -> int:
    """Scores a running mean over `evidence_s` seconds averages at scores every `step_s` (at least 1), halves
    rounded up. A step measured from float instants (the median of ``ends / sfreq``) is off by ulps from the
    nominal one, so both must give the same count: ``round`` of 2.4999999999999996 and of 2.5000000000001 did
    not, and a threshold fitted over 3 scores was deployed over 2."""
    if not step_s > 0:
        return 1
    return max(1, int(np.floor(evidence_s / step_s + 0.5 + 1e-9)))


class RunningMean:
    """The causal mean of the last `n` scores, whole traces or one step at a time; the first steps average what
    exists.

    Parameters
    ----------
    n : int
        Scores averaged (1 or less: each step's own score).
    """

    def __init__(self, n: int):
        self.n = max(1, int(n))
        self.reset()

    def reset(self) -> None:
        """Forget the scores so far (steps were skipped or lost)."""
        self.cum = deque([0.0], maxlen=self.n + 1)  # the running sum before each of the last n steps, and now

    def scores(self, p: np.ndarray) -> np.ndarray:
        """Scores (n_steps,) of a whole trace `p` (n_steps,)."""
        if self.n <= 1 or p.size == 0:
            return p
        c = np.concatenate([[0.0], np.cumsum(p)])
        i = np.arange(1, p.size + 1)
        lo = np.maximum(i - self.n, 0)
        return (c[i] - c[lo]) / (i - lo)

    def update(self, p: float) -> float:
        """The score after one more step `p`: the same arithmetic as :meth:`scores` (differences of one running
        sum), so live and offline evidence are equal to the last bit and meet a fitted threshold alike."""
        if self.n <= 1:
            return float(p)
        self.cum.append(self.cum[-1] + float(p))
        return (self.cum[-1] - self.cum[0]) / (len(self.cum) - 1)


class Cusum:
    """Page's CUSUM on the log-odds above `ref`, whole traces or one step at a time (the same arithmetic).

    The sum ``S_t = max(0, S_{t-1} + x_t)`` equals ``C_t - min(0, C_1, ..., C_t)`` for the cumulative sum ``C``
    of the increments ``x``, so a trace is scored with two cumulative passes instead of a Python loop, and a live
    detector keeps ``C`` and its running minimum, which gives it the same floating-point result.

    Parameters
    ----------
    ref : float
        Reference probability in (0, 1).
    """

    #: Scores are clipped to this distance from 0 and 1 before the logit.
    EPS = 1e-9

    def __init__(self, ref: float):
        self.offset = float(np.log(ref) - np.log1p(-ref))
        self.reset()

    def reset(self) -> None:
        """Forget the evidence so far (steps were skipped or lost)."""
        self.total = 0.0
        self.low = 0.0

    def scores(self, p: np.ndarray) -> np.ndarray:
        """Scores (n,) of a whole trace `p` (n,), from a sum of 0."""
        c = np.cumsum(logit(p, self.EPS) - self.offset)
        s = c - np.minimum(np.minimum.accumulate(c), 0.0)
        return np.where(s > 0, 1 / (1 + np.exp(-(self.offset + s))), p)

    def update(self, p: float) -> float:
        """The score after one more step `p` (a probability)."""
        self.total += float(logit(p, self.EPS)) - self.offset
        self.low = min(self.low, self.total)
        s = self.total - self.low
        return 1 / (1 + float(np.exp(-(self.offset + s)))) if s > 0 else float(p)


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
    above = rule.evidence(p, median_step_s(t)) >= threshold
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


__all__ = ["Cusum", "DetectionRule", "RunningMean", "alarm_times", "fitted_step_s", "median_step_s"]
