"""New-driver calibration without labels: scores that mean the same on every driver.

A model trained on some drivers ranks a new driver's windows well enough, but its raw scores sit elsewhere on that
driver: a threshold learnt on the training drivers then lies above (or below) every score of the new one, and a
posterior under equal class priors says nothing about how rare intention is. So a bundle trained with continuous
recordings (``train(..., drives=...)``) carries a :class:`ScoreCalibration`, fitted on *out-of-fold* score traces
of its training drivers exactly as it is used on a new one:

1. **Driver statistics from unlabelled EEG.** The first ``calibration_s`` seconds (default 120 s) of a driver are
   scored every ``step_s`` (50 ms); the median of the scores' logits and their MAD times 1.4826 (a standard
   deviation for normal data) are that driver's centre and scale. Both are robust to the few emergencies inside
   those seconds (intention fills ~2 % of driving time), so no labels are needed.
2. **Standardised evidence.** ``z = (logit(p_raw) - centre) / scale``: the score in units of the driver's own
   normal-driving spread.
3. **Calibrated probability.** ``p = sigmoid(slope * z + intercept)``, fitted by maximum likelihood on the training
   drivers' standardised traces against the true intention frames (stimulus to pedal press), *without* class
   weights: ``p`` is the probability of intention at the frame rate of continuous driving.
4. **Decision threshold** on ``p``: the lowest that :func:`~bci_brake.training.thresholds.trace_far_threshold`'s
   search reaches at which the training drivers' out-of-fold traces of normal driving raise at most the
   false-alarm budget per minute under the card's :class:`~bci_brake.detection.DetectionRule`.
   Because ``p`` is standardised per driver, the same threshold keeps the budget on a new driver.

Seconds used for the statistics are never counted in the fit (neither in the probability nor in the false
alarms), as evaluation never scores them. Riemannian re-centering of the features (Zanini et al. 2018) is the
pipelines' ``recentering: unsupervised``; :meth:`bci_brake.bundle.ModelBundle.calibrate` applies it from the same
seconds. Until a bundle is calibrated to a driver it uses the training drivers' median centre and scale.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
import pandas as pd

from . import log_odds
from .detection import DetectionRule, step_samples
from .events import LabelDefinition, check_label_definition, normal_mask, trials
from .validation import (
    ValidationError,
    check_count,
    check_input_names,
    check_names,
    check_positive,
    check_real_array,
    is_finite_number,
    shown,
)

#: Seconds of a new driver's unlabelled EEG that calibration uses by default.
CALIBRATION_S = 120.0
#: Spacing (s) of the raw windows a re-centred model takes as its reference (:func:`calibration_windows`).
CALIBRATION_STEP_S = 1.0
#: Fewest scored instants that give steady driver statistics (5 s at 50 ms).
MIN_CALIBRATION_SCORES = 100
_EPS = 1e-12
#: Smallest calibration slope: the fit is held here when the training drivers' scores carry no evidence.
MIN_SLOPE = 1e-3
#: MAD of a normal distribution's samples times this is its standard deviation.
_MAD_TO_SD = 1.4826


def calibration_windows(eeg: np.ndarray, n_times: int, sfreq: float, seconds: float) -> np.ndarray:
    """Raw windows every :data:`CALIBRATION_STEP_S` of the first `seconds` of a drive: a re-centred model's
    reference.

    Parameters
    ----------
    eeg : ndarray, shape (n_channels, n_samples)
        The drive from its start, volts; at least `n_times` samples.
    n_times : int
        Samples per window.
    sfreq : float
        Rate of `eeg`, Hz.
    seconds : float
        Calibration seconds (a shorter drive gives what it has).

    Returns
    -------
    windows : ndarray, shape (n_windows, n_channels, n_times)

    Raises
    ------
    ValidationError
        When the first `seconds` of `eeg` hold no whole window.
    """
    span = min(eeg.shape[1], int(round(seconds * sfreq)))
    if span < n_times:
        raise ValidationError(f"calibration: expected at least one {n_times / sfreq:g} s window in the first "
                              f"{seconds:g} s of the recording, got {span / sfreq:g} s")
    ends = np.arange(n_times - 1, span, step_samples(CALIBRATION_STEP_S, sfreq))
    return np.stack([eeg[:, e - n_times + 1 : e + 1] for e in ends])


def min_calibration_s(n_times: int, sfreq: float, step_s: float) -> float:
    """Fewest seconds of EEG that hold :data:`MIN_CALIBRATION_SCORES` scores every `step_s` after the first raw
    window of `n_times` samples at `sfreq` Hz."""
    return (n_times - 1) / sfreq + MIN_CALIBRATION_SCORES * step_s


def check_calibration_seconds(seconds: float, n_times: int, sfreq: float, step_s: float, what: str = "") -> float:
    """Return `seconds` when they hold :data:`MIN_CALIBRATION_SCORES` scores every `step_s` after the first raw
    window of `n_times` samples at `sfreq` Hz, else raise :class:`ValidationError` naming the seconds needed
    (for `what`, e.g. a model's key)."""
    need = min_calibration_s(n_times, sfreq, step_s)
    if not is_finite_number(seconds):
        raise ValidationError(f"calibration_s: expected a finite number of seconds, got {shown(seconds)}")
    if seconds < need:
        raise ValidationError(f"calibration_s: expected at least {need:g} s{f' for {what}' if what else ''} "
                              f"({MIN_CALIBRATION_SCORES} scores every {step_s:g} s after its first "
                              f"{n_times / sfreq:g} s window), got {seconds:g}")
    return float(seconds)


def check_calibration_span(n_samples: int, seconds: float, sfreq: float, name: str = "data") -> None:
    """Refuse EEG of `n_samples` at `sfreq` Hz shorter than the `seconds` a driver is calibrated from: the span was
    cut to the recording without a word, and the statistics of a whole short drive then labelled its first frames
    as if from its first `seconds`."""
    need = int(round(seconds * sfreq))
    if n_samples < need:  # the samples too: in %g a drive one sample short reads as long as the span
        raise ValidationError(f"{name}: expected at least the {seconds:g} s ({need} samples) a driver is calibrated "
                              f"from, got {n_samples / sfreq:g} s ({n_samples} samples); calibrate on fewer seconds")


def logit(p: np.ndarray) -> np.ndarray:
    """``log(p / (1 - p))`` with `p` clipped into (1e-12, 1 - 1e-12)."""
    return log_odds.logit(np.asarray(p, dtype=np.float64), _EPS)


def _sigmoid(z: np.ndarray) -> np.ndarray:
    from scipy.special import expit

    return expit(z)


@dataclass(frozen=True)
class DriverState:
    """One driver's score statistics from unlabelled EEG.

    Attributes
    ----------
    center : float
        Median of the raw scores' logits.
    scale : float
        Their MAD times 1.4826 (a standard deviation for normal data), > 0.
    n_scores : int
        Scored instants the statistics come from.
    seconds : float
        ``n_scores`` times the step between them (s), not the seconds of EEG they were read from: 120 s of EEG
        scored in 1 s windows every 50 ms give 2381 scores and 119.05 s.
    """

    center: float
    scale: float
    n_scores: int
    seconds: float

    @classmethod
    def from_scores(cls, p_raw: np.ndarray, step_s: float) -> DriverState:
        """Statistics of raw scores ``p_raw`` (shape (n,)) taken every `step_s` seconds."""
        return cls.from_logits(logit(check_real_array(p_raw, "p_raw")), step_s)  # a text was logit's TypeError

    @classmethod
    def from_logits(cls, z: np.ndarray, step_s: float) -> DriverState:
        """Statistics of the raw scores' logits `z` (shape (n,)) taken every `step_s` seconds."""
        # a NaN step made a state of NaN seconds, a text z NumPy's raw error
        z = np.asarray(check_real_array(z, "z"), dtype=np.float64)
        check_positive(step_s, "step_s")
        if z.size < MIN_CALIBRATION_SCORES:
            raise ValidationError(f"calibration: expected at least {MIN_CALIBRATION_SCORES} scores "
                                  f"({MIN_CALIBRATION_SCORES * step_s:g} s of EEG), got {z.size}")
        if not np.isfinite(z).all():
            raise ValidationError(f"calibration: expected finite scores, got {int((~np.isfinite(z)).sum())} NaN/Inf "
                                  f"of {z.size}")
        if not np.ptp(z) > 0:
            raise ValidationError(f"calibration: expected scores that vary over the span, got {z.size} equal ones "
                                  "(flat EEG?)")
        center = float(np.median(z))
        scale = float(np.median(np.abs(z - center)) * _MAD_TO_SD)
        if not scale > 0:  # more than half of the scores tie (a model so sure of most of the span that their
            scale = float(np.std(z))  # logits clip to one value): no MAD to read, the spread of all instead
        return cls(center=center, scale=max(scale, 1e-6), n_scores=int(z.size), seconds=float(z.size * step_s))


@dataclass(frozen=True)
class ScoreCalibration:
    """How a bundle turns raw scores of a driver into calibrated probabilities (see the module docstring).

    Attributes
    ----------
    calibration_s : float
        Seconds of a new driver's EEG the statistics are taken from.
    step_s : float
        Step of the scores the statistics are taken from (s).
    center, scale : float
        Default driver statistics (median over the training drivers), used until a driver is calibrated.
    slope, intercept : float
        ``p = sigmoid(slope * z + intercept)``.
    threshold : float
        Alarm threshold on ``p``.
    far_per_min : float
        False alarms per minute of the training drivers' out-of-fold normal driving at `threshold`.
    intention_rate : float
        Fraction of the training drivers' scored instants inside a brake intention.
    mean_p : float
        Mean calibrated probability over those instants (equals `intention_rate` for a perfect fit).
    ece : float
        Expected calibration error of the out-of-fold traces (10 equal-count bins).
    n_drivers : int
        Training drivers the fit used.
    """

    calibration_s: float
    step_s: float
    center: float
    scale: float
    slope: float
    intercept: float
    threshold: float
    far_per_min: float
    intention_rate: float
    mean_p: float
    ece: float
    n_drivers: int

    @property
    def carries_evidence(self) -> bool:
        """False when the fit found no evidence in the training drivers' scores (slope held at
        :data:`MIN_SLOPE`): every probability is then about the base rate."""
        return self.slope > MIN_SLOPE

    def probability(self, p_raw: np.ndarray, driver: DriverState | None = None) -> np.ndarray:
        """Calibrated probabilities of raw scores (any shape) of `driver` (default: the training drivers')."""
        return self.probability_of_logit(logit(p_raw), driver)

    def probability_of_logit(self, z: np.ndarray, driver: DriverState | None = None) -> np.ndarray:
        """Calibrated probabilities of the raw scores' logits `z` (any shape) of `driver`."""
        center, scale = (driver.center, driver.scale) if driver is not None else (self.center, self.scale)
        return _sigmoid(self.slope * (np.asarray(z, dtype=np.float64) - center) / scale + self.intercept)

    def raw_logit(self, p: np.ndarray, driver: DriverState | None = None) -> np.ndarray:
        """Inverse of :meth:`probability`: the raw scores' logits behind calibrated probabilities `p` of
        `driver` (default: the training drivers' statistics), e.g. to re-calibrate a server's scores locally."""
        center, scale = (driver.center, driver.scale) if driver is not None else (self.center, self.scale)
        return (logit(p) - self.intercept) / self.slope * scale + center

    def to_dict(self) -> dict:
        """JSON-ready form (the card's ``driver_calibration``)."""
        return {k: (int(v) if k == "n_drivers" else float(v)) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> ScoreCalibration:
        """Inverse of :meth:`to_dict`."""
        return cls(**{k: d[k] for k in cls.__dataclass_fields__})


@dataclass(frozen=True)
class Drive:
    """One continuous recording of a driver, as calibration and pseudo-online scoring read it.

    Attributes
    ----------
    subject : str
    eeg : ndarray, shape (n_channels, n_samples)
        Raw EEG in volts, in the model's channel order, followed by the aux channels (e.g. ``EMG``) of models that
        read them.
    sfreq : float
        Sampling rate (Hz).
    events : DataFrame
        The recording's events (for the truth of intention and normal driving).
    ch_names : tuple of str
        Names of the rows of `eeg` (EEG then aux); empty when the rows are already in the model's order.
    """

    subject: str
    eeg: np.ndarray
    sfreq: float
    events: pd.DataFrame
    ch_names: tuple[str, ...] = ()

    @classmethod
    def from_recording(cls, rec, ch_names, aux_ch_names=()) -> Drive:
        """The recording's EEG in `ch_names` order (bad channels interpolated), then its `aux_ch_names`, and its
        events (:meth:`~bci_brake.recording.Recording.channel_data`); a `rec` that is no Recording or names that
        are no list of names raise :class:`ValidationError` ("Cz" was read as the channels C and z), and so do
        no names at all (an EMG-only model's drive has its aux channels)."""
        from .recording import checked_recording

        rec = checked_recording(rec, "rec")
        # no names at all: a drive of no rows, unnamed, which select() took as in the model's order
        ch_names, aux_ch_names = check_input_names(ch_names, aux_ch_names)
        return cls(str(rec.subject), rec.channel_data(ch_names, aux_ch_names), float(rec.sfreq),
                   rec.events, (*ch_names, *aux_ch_names))

    def select(self, names) -> Drive:
        """The drive with the rows `names` in that order (a model's ``input_ch_names``); itself when its rows
        are unnamed (already the model's).

        Raises
        ------
        ChannelError
            A channel the drive lacks, named.
        ValidationError
            `names` that are no list of names (``"Cz"`` was read as the channels C and z, None a TypeError).
        """
        from .channels import pick_indices

        names = tuple(check_names(names, "names"))
        if not self.ch_names or self.ch_names == names:
            return self
        idx = pick_indices(self.ch_names, names, what=f"sub-{self.subject} drive")
        return replace(self, eeg=self.eeg[idx], ch_names=names)

    @property
    def duration_s(self) -> float:
        return self.eeg.shape[1] / self.sfreq

    def ends(self, n_times: int, step_s: float) -> np.ndarray:
        """Sample index of the last sample of every window scored each `step_s` s, shape (n,); an `n_times` that is
        no positive integer or a `step_s` that is no positive number raises :class:`ValidationError`."""
        n_times = check_count(n_times, "n_times")  # NaN was arange's ValueError, a text step a TypeError
        step = step_samples(check_positive(step_s, "step_s"), self.sfreq)
        return np.arange(n_times - 1, self.eeg.shape[1], step)

    def truth(self, t: np.ndarray, labels: LabelDefinition) -> tuple[np.ndarray, np.ndarray]:
        """``(intention, normal)`` boolean masks at instants `t` (s, evenly stepped)."""
        from .windows import intention_mask

        check_label_definition(labels)
        t = np.asarray(t, dtype=float)
        intention = intention_mask(trials(self.events, labels), t).astype(bool)
        return intention, normal_mask(self.events, self.duration_s, self.sfreq, t, labels)


@dataclass(frozen=True)
class Trace:
    """Out-of-fold raw scores of one training drive with their truth.

    Attributes
    ----------
    subject : str
    t, p_raw : ndarray, shape (n,)
        Scored instants (window ends, s from the drive's first sample) and raw scores.
    intention, normal : ndarray of bool, shape (n,)
    """

    subject: str
    t: np.ndarray
    p_raw: np.ndarray
    intention: np.ndarray
    normal: np.ndarray


def expected_calibration_error(y: np.ndarray, p: np.ndarray, n_bins: int = 10) -> float:
    """Expected calibration error over `n_bins` bins of equal count.

    Parameters
    ----------
    y : ndarray of {0, 1}, shape (n,)
    p : ndarray, shape (n,)
        Predicted probabilities.

    Returns
    -------
    ece : float
        ``sum_b (n_b / n) * |mean(y_b) - mean(p_b)|``; NaN for no samples.
    """
    y = np.asarray(y, dtype=float)
    p = np.asarray(p, dtype=float)
    if p.size == 0:
        return float("nan")
    return float(sum(b.size * abs(y[b].mean() - p[b].mean()) for b in _equal_count_bins(p, n_bins)) / p.size)


def _equal_count_bins(p: np.ndarray, n_bins: int) -> list[np.ndarray]:
    """Indices of `p` in up to `n_bins` bins of about equal count, in increasing order of p; tied scores share a
    bin (splitting them by position would make the result depend on the order of the samples)."""
    order = np.argsort(p, kind="stable")
    ps = p[order]
    sizes = [b.size for b in np.array_split(order, min(n_bins, max(p.size, 1)))]
    cuts = np.cumsum(sizes)[:-1]
    cuts = np.unique(np.searchsorted(ps, ps[cuts], side="left"))  # a cut inside a tie moves to its start
    return [b for b in np.split(order, cuts) if b.size]


def reliability_curve(y: np.ndarray, p: np.ndarray, n_bins: int = 10) -> dict:
    """Mean predicted probability and observed frequency per bin of equal count (a reliability diagram).

    Returns
    -------
    curve : dict
        ``p_mean``, ``y_rate`` (lists of `n_bins` floats) and ``n`` (samples per bin).
    """
    y = np.asarray(y, dtype=float)
    p = np.asarray(p, dtype=float)
    bins = _equal_count_bins(p, n_bins)
    return {"p_mean": [float(p[b].mean()) for b in bins], "y_rate": [float(y[b].mean()) for b in bins],
            "n": [int(b.size) for b in bins]}


def normal_stretches(p: np.ndarray, normal: np.ndarray) -> list[np.ndarray]:
    """Contiguous stretches of `p` (n,) where `normal` (n,) holds; none for an empty trace (a drive shorter than
    one window)."""
    edges = np.flatnonzero(np.diff(normal.astype(np.int8))) + 1
    return [seg for seg, ok in zip(np.split(p, edges), np.split(normal, edges)) if seg.size and ok[0]]


def _fit_logistic(z: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Unweighted maximum-likelihood ``(slope, intercept)`` of ``P(y = 1 | z)``; the slope is kept > 0."""
    from sklearn.linear_model import LogisticRegression

    lr = LogisticRegression(C=1e6, max_iter=1000).fit(z[:, None], y.astype(int))
    slope, intercept = float(lr.coef_[0, 0]), float(lr.intercept_[0])
    if slope <= MIN_SLOPE:  # scores that carry no evidence: the base rate, never a reversed ranking
        rate = float(np.clip(y.mean(), _EPS, 1 - _EPS))
        slope, intercept = MIN_SLOPE, float(np.log(rate / (1 - rate)))
    return slope, intercept


def driver_states(traces: list[Trace], calibration_s: float = CALIBRATION_S,
                  step_s: float = 0.05) -> dict[str, DriverState]:
    """Each driver's statistics from the first `calibration_s` seconds of its first trace.

    Drivers whose first trace is not longer than `calibration_s` (or holds fewer than
    :data:`MIN_CALIBRATION_SCORES` scores in it) are left out.
    """
    states, seen = {}, set()
    for tr in traces:
        if tr.subject in seen:  # never a later trace for a short first one: the fit counts later traces whole
            continue
        seen.add(tr.subject)
        calib = tr.t < calibration_s  # t counts from the drive's first sample: the windows a new driver's span holds
        if calib.sum() >= MIN_CALIBRATION_SCORES and not calib.all():
            states[tr.subject] = DriverState.from_scores(tr.p_raw[calib], step_s)
    return states


def fit_score_calibration(traces: list[Trace], far_per_min: float, rule: DetectionRule = DetectionRule(),
                          calibration_s: float = CALIBRATION_S, step_s: float = 0.05) -> ScoreCalibration:
    """Fit a :class:`ScoreCalibration` on out-of-fold traces of training drivers.

    Parameters
    ----------
    traces : list of Trace
        One or more per driver; a driver's statistics come from the first `calibration_s` seconds of its first
        trace, and only the instants after them enter the fit.
    far_per_min : float
        False-alarm budget per minute of normal driving.
    rule : DetectionRule
        How crossings become alarms.
    calibration_s, step_s : float
        Seconds of statistics and the trace step (s).

    Raises
    ------
    ValidationError
        No trace long enough for the statistics and a fit, or no intention after the calibration seconds.
    """
    from .training.thresholds import trace_far_per_min, trace_far_threshold

    states = driver_states(traces, calibration_s, step_s)
    zs, ys, normals, seen = [], [], [], set()
    for tr in traces:
        if tr.subject not in states:
            continue
        keep = tr.t >= calibration_s if tr.subject not in seen else np.ones(tr.t.size, bool)  # as evaluation scores
        seen.add(tr.subject)
        s = states[tr.subject]
        zs.append((logit(tr.p_raw[keep]) - s.center) / s.scale)
        ys.append(tr.intention[keep])
        normals.append(tr.normal[keep])
    if not zs:
        raise ValidationError(f"calibration: expected training drives longer than calibration_s "
                              f"({calibration_s:g} s), got none")
    z, y = np.concatenate(zs), np.concatenate(ys)
    if not y.any() or y.all():
        raise ValidationError("calibration: expected both intention and normal driving after the calibration "
                              "seconds of the training drives, got one")
    slope, intercept = _fit_logistic(z, y)
    p_cal = [_sigmoid(slope * zi + intercept) for zi in zs]
    runs = [r for pi, ni in zip(p_cal, normals) for r in normal_stretches(pi, ni)]
    if not runs:
        raise ValidationError("calibration: expected normal driving after the calibration seconds, got none")
    threshold = trace_far_threshold(runs, far_per_min, step_s, rule)
    p_all = np.concatenate(p_cal)
    return ScoreCalibration(
        calibration_s=float(calibration_s), step_s=float(step_s),
        center=float(np.median([s.center for s in states.values()])),
        scale=float(np.median([s.scale for s in states.values()])),
        slope=slope, intercept=intercept, threshold=float(threshold),
        far_per_min=float(trace_far_per_min(runs, threshold, step_s, rule)),
        intention_rate=float(y.mean()), mean_p=float(p_all.mean()),
        ece=expected_calibration_error(y, p_all), n_drivers=len(states),
    )


__all__ = [
    "CALIBRATION_S",
    "Drive",
    "DriverState",
    "ScoreCalibration",
    "Trace",
    "check_calibration_seconds",
    "driver_states",
    "expected_calibration_error",
    "fit_score_calibration",
    "logit",
    "normal_stretches",
    "reliability_curve",
]
