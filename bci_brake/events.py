"""Brake events from markers, pedal and EMG, and the Haufe et al. (2011) label definitions.

A *trial* is one stimulus (``lead_brake``, ``lead_slow``) or one self-paced press (``voluntary_brake``) with the
driver's response. :func:`trials` pairs stimuli with the first pedal press after them; :func:`normal_instants`
returns the instants of normal driving far from anything. :mod:`bci_brake.windows` turns both into windows.
"""

from __future__ import annotations

import contextlib
from dataclasses import asdict, dataclass, replace

import numpy as np
import pandas as pd
from scipy import signal

from .detection import median_step_s
from .validation import (
    ConfigError,
    ValidationError,
    check_positive,
    check_real_array,
    check_seconds,
    describe_missing,
    is_finite_number,
    shown,
)

#: Cohort median reaction time (s) in Haufe et al. 2011, used where a recording has no responded emergencies.
MEDIAN_RT_S = 0.665
#: EMG-to-pedal delay (s) assumed where a recording has no EMG onsets at all: on the long side of the 50-100 ms
#: the leg needs from muscle onset to a press, so that targets stay before the movement.
EMG_TO_PEDAL_S = 0.1
#: Longest EMG-to-pedal delay looked for before a self-paced press, s (lifting the foot off the gas and onto the
#: brake takes a few hundred ms; a stimulus trial looks back to its stimulus instead).
EMG_SEARCH_S = 1.0
#: Events that end normal driving around them (see :func:`normal_instants`).
BUSY_EVENTS = ("lead_brake", "lead_slow", "brake_onset", "emg_onset", "voluntary_brake")
#: What counts as brake intention: emergencies only (Haufe 2011), or every brake including self-paced ones.
INTENTIONS = ("emergency", "any")
#: Smallest normal-driving grid step (s): one sample at 10 kHz, which bounds the grid's memory (windows are cut
#: on a recording's samples, so cutting them also asks for one sample period at the recording's rate).
MIN_NORMAL_STEP_S = 1e-4
#: Where a target's last scored instant lies: before the leg moves (intention), or up to the pedal press.
TARGET_ENDS = ("movement", "pedal")


@dataclass(frozen=True)
class LabelDefinition:
    """Which instants count as brake intention (target) and which as not (non-target).

    Defaults follow Haufe, Treder, Gugler, Sagebaum, Curio & Blankertz (2011), "EEG potentials predict upcoming
    emergency brakings during simulated driving", J Neural Eng 8:056001:

    - a *target* is a ``lead_brake`` stimulus followed by a pedal response ``target_rt_s[0]`` to
      ``target_rt_s[1]`` seconds later (300–1200 ms);
    - a *non-target* is normal driving at least ``normal_min_distance_s`` (3 s) away from any stimulus or
      pedal press, sampled every ``normal_step_s`` seconds.

    Hard negatives a real cohort has (``lead_slow``: brake lights without emergency; ``voluntary_brake``:
    self-paced braking) are kept as labelled non-targets when listed in ``hard_negatives``.

    Targets are intention, not movement: a target's scored instant lies at least ``movement_margin_s`` before the
    leg moves (the EMG onset; without one, the press minus the subject's median EMG-to-pedal delay, see
    :func:`trials`' ``move_s``), so no target window holds the movement itself. With ``intention="any"`` the
    pre-movement interval of self-paced (voluntary) brakes is a target too, for trainers that want every brake
    intention (then ``voluntary_brake`` is no hard negative).

    ``target_end="pedal"`` lets targets reach into the movement, up to the pedal press: the targets of detectors
    that read the leg EMG (Haufe 2011's EEG+EMG classifier used the time up to the pedal). Their scores are then
    no longer brain intention alone.

    Attributes
    ----------
    target_rt_s : (float, float)
        Accepted reaction-time range in seconds for a target.
    normal_min_distance_s : float
        Minimum distance in seconds of a normal-driving instant from every stimulus and pedal press.
    normal_step_s : float
        Spacing in seconds of normal-driving instants.
    hard_negatives : tuple of str
        Trial kinds kept as non-targets: any of ``"lead_slow"``, ``"voluntary_brake"``.
    movement_margin_s : float
        Seconds between a target's scored instant and the movement onset, at least.
    intention : {"emergency", "any"}
        ``emergency``: emergency brakes are targets (Haufe 2011); ``any``: self-paced brakes too.
    target_end : {"movement", "pedal"}
        ``movement``: target instants end `movement_margin_s` before the movement onset; ``pedal``: they end at
        the pedal press.
    """

    target_rt_s: tuple[float, float] = (0.3, 1.2)
    normal_min_distance_s: float = 3.0
    normal_step_s: float = 0.5
    hard_negatives: tuple[str, ...] = ("lead_slow", "voluntary_brake")
    movement_margin_s: float = 0.05
    intention: str = "emergency"
    target_end: str = "movement"

    def __post_init__(self):
        rt = tuple(self.target_rt_s) if isinstance(self.target_rt_s, tuple | list | np.ndarray) else ()
        if not (len(rt) == 2 and all(map(is_finite_number, rt)) and 0 <= rt[0] < rt[1]):
            raise ConfigError(f"target_rt_s: expected finite seconds [min, max], 0 <= min < max, got "
                              f"{shown(self.target_rt_s)}")
        object.__setattr__(self, "target_rt_s", (float(rt[0]), float(rt[1])))
        # NaN passes every `< 0` test: each field must be a finite number of seconds in its range
        for name, least in (("normal_min_distance_s", 0.0), ("normal_step_s", MIN_NORMAL_STEP_S),
                            ("movement_margin_s", 0.0)):
            value = getattr(self, name)
            if not (is_finite_number(value) and least <= value):
                raise ConfigError(f"{name}: expected finite seconds >= {least:g}, got {shown(value)}")
            object.__setattr__(self, name, float(value))
        if isinstance(self.hard_negatives, str):
            raise ConfigError(f"hard_negatives: expected a list of trial kinds, got the string "
                              f"{shown(self.hard_negatives)}")
        if not isinstance(self.hard_negatives, tuple | list) or not all(isinstance(h, str) for h in
                                                                         self.hard_negatives):
            raise ConfigError(f"hard_negatives: expected a list of trial kinds, got {shown(self.hard_negatives)}")
        unknown = set(self.hard_negatives) - {"lead_slow", "voluntary_brake"}
        if unknown:
            raise ConfigError(
                f"hard_negatives: expected a subset of lead_slow, voluntary_brake, got {sorted(unknown)}"
            )
        # a tuple, as from_dict makes it: a list would make the definition (and its WindowSpec) unhashable and
        # unequal to the same definition read back from a card
        object.__setattr__(self, "hard_negatives", tuple(self.hard_negatives))
        if self.intention not in INTENTIONS:
            raise ConfigError(f"intention: expected one of {', '.join(INTENTIONS)}, got {self.intention!r}")
        if self.target_end not in TARGET_ENDS:
            raise ConfigError(f"target_end: expected one of {', '.join(TARGET_ENDS)}, got {self.target_end!r}")
        if self.intention == "any" and "voluntary_brake" in self.hard_negatives:
            object.__setattr__(self, "hard_negatives", tuple(h for h in self.hard_negatives
                                                             if h != "voluntary_brake"))

    def to_dict(self) -> dict:
        """JSON-ready form (stored in model cards)."""
        d = asdict(self)
        d["target_rt_s"] = list(self.target_rt_s)
        d["hard_negatives"] = list(self.hard_negatives)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> LabelDefinition:
        """Inverse of :meth:`to_dict`; a missing key takes the class default."""
        if not isinstance(d, dict):
            raise ConfigError(f"labels: expected a mapping of label settings, got {type(d).__name__}")
        default = cls()
        return cls(
            target_rt_s=d.get("target_rt_s", default.target_rt_s),
            normal_min_distance_s=d.get("normal_min_distance_s", default.normal_min_distance_s),
            normal_step_s=d.get("normal_step_s", default.normal_step_s),
            hard_negatives=d.get("hard_negatives", default.hard_negatives),
            movement_margin_s=d.get("movement_margin_s", default.movement_margin_s),
            intention=str(d.get("intention", default.intention)),
            target_end=str(d.get("target_end", default.target_end)),
        )


def pedal_onsets(
    pedal: np.ndarray,
    sfreq: float,
    threshold: float = 0.1,
    release: float = 0.05,
    min_gap_s: float = 0.5,
) -> np.ndarray:
    """Onsets of pedal presses: threshold crossings with hysteresis, debounced.

    A press starts where the pedal rises above `threshold` and ends where it falls below `release`; a press
    starting less than `min_gap_s` after the previous one ended is merged into it (pedal chatter).

    Parameters
    ----------
    pedal : ndarray, shape (n_times,)
        Pedal position, 0 = released, 1 = fully pressed (booleans: pressed or not); no samples, no presses.
    sfreq : float
        Sampling rate in Hz.
    threshold, release : float
        Pedal positions at which a press starts and ends.
    min_gap_s : float
        Shortest gap (s) between presses, >= 0.

    Returns
    -------
    onsets : ndarray, shape (n_presses,)
        Onset times in seconds from the first sample.

    Raises
    ------
    ValidationError
        A `pedal` that is no 1-D array of numbers, an `sfreq` that is no positive number, a `threshold` or
        `release` that is no finite number, or a `min_gap_s` that is no finite number >= 0.
    ConfigError
        A `release` outside ``(0, threshold]``.
    """
    for name, value in (("threshold", threshold), ("release", release)):
        if not is_finite_number(value):  # a text was the comparison's TypeError
            raise ValidationError(f"{name}: expected a finite pedal position, got {shown(value)}")
    check_seconds(min_gap_s, "min_gap_s")  # NaN merged every later press into the first
    if not 0 < release <= threshold:  # a pedal at rest reads 0, never below: release 0 would never end a press
        raise ConfigError(f"release: expected 0 < release <= threshold ({threshold}), got {release}")
    pedal = _pressed_or_position(pedal)
    pedal = _one_channel(pedal, "pedal")
    sfreq = check_positive(sfreq, "sfreq")  # NaN gave onsets at NaN s, 0 at inf s
    if pedal.size == 0:
        return np.empty(0)
    pressed = _hysteresis(pedal, threshold, release)
    return _debounced_onsets(pressed, sfreq, min_gap_s)


def _pressed_or_position(pedal) -> np.ndarray:
    """`pedal` as an array: booleans (an array, a Series, a list) are a pressed/released trace, not samples
    :func:`~bci_brake.validation.check_real_array` would refuse as such; anything else is read by it."""
    if not isinstance(pedal, np.ma.MaskedArray) and not hasattr(pedal, "detach"):  # masks, tensors: checked there
        with contextlib.suppress(TypeError, ValueError):  # ragged lists: named by check_real_array
            values = np.asarray(pedal)
            if values.dtype == bool:  # also pandas' nullable booleans without NA
                return values
    return check_real_array(pedal, "pedal")


def emg_onsets(
    emg: np.ndarray,
    sfreq: float,
    band_hz: tuple[float, float] = (20.0, 90.0),
    smooth_s: float = 0.025,
    k_mad: float = 8.0,
    min_gap_s: float = 0.5,
) -> np.ndarray:
    """Onsets of EMG bursts from the rectified, smoothed envelope.

    The envelope's baseline and spread are the median and MAD over the whole recording (bursts are brief), so
    the threshold ``median + k_mad * MAD`` adapts to each electrode. The band-pass runs forward only: a zero-phase
    filter's pre-ringing would put onsets tens of milliseconds before the burst.

    Parameters
    ----------
    emg : ndarray, shape (n_times,)
        EMG in volts; NaN/Inf samples (gaps) hold no onset and do not count in the baseline.
    sfreq : float
        Sampling rate in Hz; the band's upper edge is clipped below Nyquist (to ``0.45 · sfreq``).
    band_hz : (float, float)
        Band-pass edges ``(low, high)`` in Hz.
    smooth_s : float
        Length (s) of the envelope's moving average, >= 0 (0 or less than a sample: no smoothing).
    k_mad : float
        The onset threshold's MADs above the median, > 0.
    min_gap_s : float
        Shortest gap (s) between bursts, >= 0.

    Returns
    -------
    onsets : ndarray, shape (n_bursts,)
        Onset times in seconds from the first sample.

    Raises
    ------
    ValidationError
        An `emg` that is no 1-D array of real numbers, an `sfreq` that is no positive number, a band that is no
        ``(low, high)`` pair of finite edges with ``0 < low < high``, a rate at which the clipped band is empty
        (44.44 Hz or less for the default band), a `smooth_s` or `min_gap_s` that is no finite number >= 0, or a
        `k_mad` that is no positive number.
    """
    # before the rate: an inverted band was blamed on the rate, a zero or NaN edge was scipy's raw error
    if not ((isinstance(band_hz, (tuple, list)) or (isinstance(band_hz, np.ndarray) and band_hz.ndim == 1))
            and len(band_hz) == 2
            and all(map(is_finite_number, band_hz)) and 0 < band_hz[0] < band_hz[1]):
        raise ValidationError(f"band_hz: expected (low, high) in Hz with 0 < low < high, got {shown(band_hz)}")
    # a 2-D array was broadcast against the filter state, a NaN rate was blamed on the band
    emg = _one_channel(check_real_array(emg, "emg"), "emg")
    sfreq = check_positive(sfreq, "sfreq")
    # NaN smoothing was int()'s ValueError; a NaN k_mad found no onset, a negative one an onset at 0 s
    check_seconds(smooth_s, "smooth_s")
    k_mad = check_positive(k_mad, "k_mad")
    check_seconds(min_gap_s, "min_gap_s")
    finite = np.isfinite(emg)
    if not finite.any():
        return np.empty(0)
    hi = min(band_hz[1], 0.45 * sfreq)
    if hi <= band_hz[0]:  # no band left to look for bursts in: scipy's "Wn[0] must be less than Wn[1]"
        raise ValidationError(f"sfreq: expected above {band_hz[0] / 0.45:.4g} Hz for EMG onsets in the "
                              f"{band_hz[0]:g}-{band_hz[1]:g} Hz band, got {sfreq:g} Hz")
    if not finite.all():
        # one NaN would run through the recursive filter to the end and leave no baseline (no onset at all): the
        # gaps are filled with the median, no step to ring on, and no onset is looked for inside them
        emg = np.where(finite, emg, np.median(emg[finite]))
    sos = signal.butter(4, [band_hz[0], hi], btype="bandpass", fs=sfreq, output="sos")
    # started in the steady state of the first sample: from rest, a DC offset (DC-coupled amplifiers record tens
    # of mV) is a step the band-pass rings on, read as a burst at 0 s
    env = np.abs(signal.sosfilt(sos, emg, zi=signal.sosfilt_zi(sos) * emg[0])[0])
    # no longer than the recording: np.convolve's "same" output has the longer input's length
    n_smooth = max(1, min(int(round(smooth_s * sfreq)), emg.size))
    env = np.convolve(env, np.ones(n_smooth) / n_smooth, mode="same")
    if not finite.all():
        env[~finite] = np.nan  # undecided: the hysteresis keeps the state from before the gap
    med = np.median(env[finite])
    mad = np.median(np.abs(env[finite] - med)) or np.finfo(float).tiny
    on = med + k_mad * mad
    pressed = _hysteresis(env, on, med + 0.5 * k_mad * mad)
    return _debounced_onsets(pressed, sfreq, min_gap_s)


def _one_channel(x: np.ndarray, name: str) -> np.ndarray:
    """The numbers `x` as a float array of one channel's samples, shape (n_times,), else raise
    :class:`ValidationError`."""
    if x.ndim != 1:
        raise ValidationError(f"{name}: expected one channel's samples, shape (n_times,), got shape {x.shape}")
    return x.astype(float, copy=False)


def _hysteresis(x: np.ndarray, on: float, off: float) -> np.ndarray:
    """Boolean state that turns on above `on` and off below `off`, vectorised."""
    state = np.full(x.shape, np.nan)
    state[x > on] = 1.0
    state[x < off] = 0.0
    state[0] = 0.0 if np.isnan(state[0]) else state[0]
    # forward-fill the undecided samples (between off and on) with the last decided state
    idx = np.where(~np.isnan(state), np.arange(x.size), 0)
    np.maximum.accumulate(idx, out=idx)
    return state[idx].astype(bool)


def _debounced_onsets(pressed: np.ndarray, sfreq: float, min_gap_s: float) -> np.ndarray:
    edges = np.diff(pressed.astype(np.int8), prepend=np.int8(0))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    if starts.size == 0:
        return np.empty(0)
    # each later start's gap to the last end before it, all at once: a loop over the ends per start took minutes
    # on a noisy pedal channel (a press every few samples)
    prev_end = ends[np.searchsorted(ends, starts[1:]) - 1]  # a press ends before the next one starts
    keep = np.r_[starts[0], starts[1:][(starts[1:] - prev_end) / sfreq >= min_gap_s]]
    return keep.astype(float) / sfreq


def check_label_definition(value, name: str = "labels", error: type[Exception] = ValidationError) -> LabelDefinition:
    """`value` when it is a :class:`LabelDefinition`, else raise `error` naming `name` (None was an AttributeError
    inside :func:`trials`): :class:`ValidationError`, or :class:`ConfigError` for a
    :class:`~bci_brake.windows.WindowSpec` setting."""
    if not isinstance(value, LabelDefinition):
        raise error(f"{name}: expected a LabelDefinition, got {type(value).__name__}")
    return value


def trials(events: pd.DataFrame, labels: LabelDefinition = LabelDefinition()) -> pd.DataFrame:
    """One row per stimulus or voluntary press, with the response and its label.

    Parameters
    ----------
    events : DataFrame
        A recording's events (``onset`` s, ``trial_type``); pedal presses are ``brake_onset``, EMG onsets
        ``emg_onset``.

    Returns
    -------
    trials : DataFrame
        Columns ``kind`` (``target``, ``lead_brake_unresponsive`` (no press in the RT range), ``lead_slow``,
        ``voluntary_brake``), ``stim_s`` (NaN for voluntary), ``pedal_s`` (NaN without a press), ``emg_s``
        (the EMG onset of the press: the last one between the stimulus, or :data:`EMG_SEARCH_S` before a
        self-paced press, and the press; NaN without one), ``move_s`` (movement onset: ``emg_s``, else the press
        minus the recording's median EMG-to-pedal delay, else minus :data:`EMG_TO_PEDAL_S`), ``rt_s``
        (pedal − stimulus), ``y`` (1 for targets — and for voluntary brakes with ``intention="any"`` — 0 for
        hard negatives listed in `labels`, -1 for trials that are neither), sorted by time.
    """
    _check_events(events)
    onset = events["onset"].to_numpy(dtype=float)
    kind = events["trial_type"].astype(str).to_numpy()
    presses = np.sort(onset[kind == "brake_onset"])
    emg = np.sort(onset[kind == "emg_onset"])
    voluntary = np.sort(onset[kind == "voluntary_brake"])
    lo, hi = labels.target_rt_s
    rows = []
    stim_types = ("lead_brake", "lead_slow")
    for t, k in sorted(zip(onset[np.isin(kind, stim_types)], kind[np.isin(kind, stim_types)])):
        after = presses[(presses > t) & (presses <= t + hi)]
        pedal = after[0] if after.size else np.nan
        if k == "lead_brake":
            k = "target" if after.size and pedal - t >= lo else "lead_brake_unresponsive"
        rows.append((k, t, pedal, _last_emg(emg, t, pedal), pedal - t))
    for p in voluntary:
        rows.append(("voluntary_brake", np.nan, p, _last_emg(emg, p - EMG_SEARCH_S, p), np.nan))
    df = pd.DataFrame(rows, columns=["kind", "stim_s", "pedal_s", "emg_s", "rt_s"])
    delay = (df["pedal_s"] - df["emg_s"]).dropna()
    df.insert(4, "move_s", df["emg_s"].fillna(df["pedal_s"] - (float(delay.median()) if delay.size else EMG_TO_PEDAL_S)))
    intended = (df["kind"] == "target") | ((df["kind"] == "voluntary_brake") & (labels.intention == "any"))
    df["y"] = np.where(intended, 1, np.where(df["kind"].isin(labels.hard_negatives), 0, -1))
    order = np.where(df["stim_s"].notna(), df["stim_s"], df["pedal_s"])
    return df.iloc[np.argsort(order, kind="stable")].reset_index(drop=True)


def _check_events(events) -> None:
    """Raise :class:`ValidationError` unless `events` is a DataFrame with ``onset`` and ``trial_type`` columns (a
    missing one was pandas' raw KeyError)."""
    if not isinstance(events, pd.DataFrame):
        raise ValidationError(f"events: expected a DataFrame of events (onset, trial_type), got "
                              f"{type(events).__name__}")
    missing = describe_missing(("onset", "trial_type"), events.columns)
    if missing:
        raise ValidationError(f"events: expected columns onset, trial_type, got {missing}")


def _last_emg(emg: np.ndarray, after: float, press: float) -> float:
    """The EMG onset of a press: the last one in ``(after, press]`` (NaN without a press or an onset there)."""
    if np.isnan(press):
        return np.nan
    cand = emg[(emg <= press) & (emg > after)]
    return float(cand[-1]) if cand.size else np.nan


def reaction_times(events: pd.DataFrame, labels: LabelDefinition = LabelDefinition()) -> np.ndarray:
    """Reaction times in seconds of the target emergencies (pedal − ``lead_brake``), shape (n_targets,)."""
    t = trials(events, labels)
    return t.loc[t["kind"] == "target", "rt_s"].to_numpy()


def normal_instants(
    events: pd.DataFrame,
    duration_s: float,
    labels: LabelDefinition = LabelDefinition(),
    start_s: float = 0.0,
) -> np.ndarray:
    """Instants of normal driving: a grid every ``normal_step_s`` seconds kept only where no stimulus, pedal
    press or EMG onset lies within ``normal_min_distance_s``.

    Parameters
    ----------
    events : DataFrame
        The recording's events.
    duration_s : float
        Recording length in seconds.
    start_s : float
        First admissible instant (e.g. the filter context of a window).

    Returns
    -------
    instants : ndarray, shape (n,)
        Times in seconds from the first sample.
    """
    _check_events(events)
    for name, value in (("duration_s", duration_s), ("start_s", start_s)):  # NaN or inf: arange's raw ValueError
        if not is_finite_number(value):
            raise ValidationError(f"{name}: expected a finite number of seconds, got {shown(value)}")
    grid = np.arange(start_s, duration_s, labels.normal_step_s)
    busy = np.sort(events.loc[events["trial_type"].isin(BUSY_EVENTS), "onset"].to_numpy(dtype=float))
    if busy.size == 0:
        return grid
    # distance of each grid point to the nearest busy event, via searchsorted on the sorted events
    pos = np.searchsorted(busy, grid)
    left = np.abs(grid - busy[np.clip(pos - 1, 0, busy.size - 1)])
    right = np.abs(busy[np.clip(pos, 0, busy.size - 1)] - grid)
    return grid[np.minimum(left, right) >= labels.normal_min_distance_s]


def normal_mask(events: pd.DataFrame, duration_s: float, sfreq: float, t: np.ndarray,
                labels: LabelDefinition = LabelDefinition()) -> np.ndarray:
    """True at the evenly stepped instants `t` (n,) (s from the first sample) that are normal driving: those on
    the :func:`normal_instants` grid laid from ``t[0]`` at the step of `t`, compared in whole samples of
    `sfreq` Hz so that float steps cannot miss the grid."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return np.zeros(0, bool)
    step = median_step_s(t, labels.normal_step_s)
    grid = normal_instants(events, duration_s, replace(labels, normal_step_s=step), start_s=t[0])
    return np.isin(np.round(t * sfreq), np.round(grid * sfreq))


def require_events(events: pd.DataFrame, trial_type: str, where: str) -> None:
    """Raise :class:`ValidationError` when `events` holds no `trial_type` events."""
    if not (events["trial_type"] == trial_type).any():
        present = sorted(events["trial_type"].astype(str).unique())
        raise ValidationError(
            f"{where}: expected {trial_type} events, got none (event types present: "
            f"{', '.join(present) if present else 'none'})"
        )


__all__ = [
    "BUSY_EVENTS",
    "EMG_SEARCH_S",
    "EMG_TO_PEDAL_S",
    "INTENTIONS",
    "LabelDefinition",
    "MEDIAN_RT_S",
    "emg_onsets",
    "normal_instants",
    "normal_mask",
    "pedal_onsets",
    "reaction_times",
    "require_events",
    "trials",
]

