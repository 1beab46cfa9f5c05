"""The driving scenario: stimuli, reaction times, pedals, the simulator frame log and its clock.

The driver follows a lead car at ~100 km/h (27.8 m/s). Every 20–50 s (mean ~31 s) the lead car's brake lights
come on: mostly a sudden braking (``lead_brake``, an emergency answered with a full pedal press), sometimes a
gentle slow-down (``lead_slow``, usually no press, now and then a late gentle one). Self-paced brakes
(``voluntary_brake``) fall in between. Numbers follow Haufe et al. (2011) and the public BNCI2016_002 events:
pedal reaction times P5/median/P95 ≈ 505/665/910 ms, collisions in ~17 % of emergencies.

Behaviour is described by continuous functions of EEG time (seconds from the first EEG sample), so the EEG
pedal channels (sampled at ``sfreq``) and the simulator's frames (sampled at :data:`FRAME_RATE` on its own,
drifting clock) read the same pedal at their own instants.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from ..validation import ValidationError, check_positive, shown

#: Simulator frame rate in Hz (frames are logged on the simulator clock).
FRAME_RATE = 20.0
#: Shortest drive in s (the cohort's bound too, ``cohort.MINUTES_RANGE``). A drive under about 25 s can end
#: before its first stimulus has the 6 s of frame log it needs (the stimulus comes 5–15 s in, the log starts up
#: to 3 s after the EEG and stops 1 s before its end); a minute holds one or two emergencies.
MIN_DURATION_S = 60.0
#: Pedal deflection (fraction of full travel) whose upward crossing defines ``brake_onset`` and the RT.
BRAKE_THRESHOLD = 0.05
#: Cruise speed in m/s (100 km/h).
CRUISE_SPEED = 100 / 3.6

#: Log-normal pedal RT model. Subject medians scatter around the cohort median; within a subject the log-RT
#: is split-normal (slightly longer right tail), which reproduces P5 ≈ 505 ms and P95 ≈ 910 ms when pooled.
RT_COHORT_MEDIAN_S = 0.665
RT_SUBJECT_LOG_SD = 0.08
RT_TRIAL_LOG_SD_LEFT = 0.145
RT_TRIAL_LOG_SD_RIGHT = 0.175
RT_RANGE_S = (0.38, 1.4)

#: Stimulus schedule: inter-stimulus interval 20 + 30·Beta(2, 3.45) s (range 20–50 s, mean ~31 s).
ISI_MIN_S, ISI_SPAN_S, ISI_BETA = 20.0, 30.0, (2.0, 3.45)
#: Share of stimuli that are gentle slow-downs (the rest are emergencies).
LEAD_SLOW_SHARE = 0.24
#: Probability that a lead_slow gets a (late, gentle) press.
LEAD_SLOW_PRESS_P = 0.25
#: Probability of one self-paced brake in each gap between stimuli (~19 % of all events).
VOLUNTARY_P = 0.27
#: Self-paced brakes keep this distance (s) from stimuli so that their potentials do not overlap.
VOLUNTARY_MARGIN_S = 8.0
#: Collision probability: logistic in the RT, centred at 0.82 s, 50 ms scale (~17 % of emergencies).
COLLISION_RT_S, COLLISION_SCALE_S = 0.82, 0.05
#: Throttle corrections while following (lift the foot by 10–50 % of the gas for 0.3–2 s): a per-driver rate
#: of 1–4 per minute, none within CORRECTION_MARGIN_S of a press.
CORRECTION_PER_MIN, CORRECTION_MARGIN_S = (1.0, 4.0), 1.5
#: Probability that a self-paced brake is preceded by coasting (the gas lifted 0.6–2 s before the brake).
COAST_P = 0.7

STIMULUS_TYPES = ("lead_brake", "lead_slow")


@dataclass(frozen=True)
class Clock:
    """Simulator clock relative to the EEG clock: ``t_eeg = t_sim·(1 + drift_ppm·1e-6) + offset_s``.

    ``jitter_ms`` is the SD of the error of each logged frame timestamp around its true instant.
    """

    offset_s: float
    drift_ppm: float
    jitter_ms: float

    def to_eeg(self, t_sim: np.ndarray) -> np.ndarray:
        """Map simulator times (s) to EEG times (s)."""
        return np.asarray(t_sim) * (1 + self.drift_ppm * 1e-6) + self.offset_s

    def to_sim(self, t_eeg: np.ndarray) -> np.ndarray:
        """Map EEG times (s) to simulator times (s)."""
        return (np.asarray(t_eeg) - self.offset_s) / (1 + self.drift_ppm * 1e-6)

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Clock:
        """Offset 0.5–3 s (EEG started first), drift ±50 ppm, frame jitter SD 0.7–1.3 ms."""
        return cls(
            offset_s=float(rng.uniform(0.5, 3.0)),
            drift_ppm=float(rng.uniform(-50, 50)),
            jitter_ms=float(rng.uniform(0.7, 1.3)),
        )


@dataclass
class Press:
    """One brake-pedal press, times in s on the EEG clock.

    The pedal moves from 0 to `depth` along a raised-cosine ramp of `ramp_s` starting at `t_move`, holds, and
    returns to 0 over `release_s` from `t_release`. `brake_onset_s` is the :data:`BRAKE_THRESHOLD` crossing.
    The foot leaves the gas at `emg_onset_s` and returns to it at `gas_back_s`.
    """

    kind: str
    brake_onset_s: float
    emg_onset_s: float
    depth: float
    ramp_s: float
    t_release: float
    release_s: float
    gas_back_s: float
    emg_gain: float

    @property
    def t_move(self) -> float:
        """When the pedal starts to move (s, EEG clock)."""
        return self.brake_onset_s - self.ramp_s * np.arccos(1 - 2 * BRAKE_THRESHOLD / self.depth) / np.pi

    @property
    def t_end(self) -> float:
        """When the pedal is back at 0 (s, EEG clock)."""
        return self.t_release + self.release_s

    @property
    def below_threshold_s(self) -> float:
        """When the pedal falls back below the threshold (s, EEG clock)."""
        frac = np.arccos(2 * BRAKE_THRESHOLD / self.depth - 1) / np.pi
        return self.t_release + self.release_s * frac


@dataclass
class Trial:
    """A stimulus (``lead_brake``/``lead_slow``) or a self-paced brake (``voluntary_brake``).

    ``onset_s`` is the EEG time of the stimulus marker (the trigger, on the nearest EEG sample) or, for
    voluntary brakes, of the brake onset. ``trigger_s`` is the exact EEG instant of the trigger frame and
    ``frame`` the simulator frame that raised it (stimuli only).
    """

    kind: str
    onset_s: float
    trigger_s: float | None = None
    frame: int | None = None
    light_off_s: float | None = None
    press: Press | None = None
    collision: bool = False

    @property
    def rt_s(self) -> float | None:
        """Stimulus-to-pedal reaction time (s); None for voluntary brakes and unanswered stimuli."""
        if self.press is None or self.kind == "voluntary_brake":
            return None
        return self.press.brake_onset_s - self.onset_s


@dataclass
class Scenario:
    """Everything the driver and the simulator did in one recording."""

    duration_s: float
    clock: Clock
    rt_median_s: float
    trials: list[Trial]
    n_frames: int
    gas_level: tuple[np.ndarray, np.ndarray, np.ndarray] = field(repr=False)
    #: Throttle lifts, shape (n_lifts, 5): onset (s, EEG clock), depth (fraction of the cruise level removed),
    #: lift, hold and return times (s); sorted by onset.
    gas_lifts: np.ndarray = field(repr=False, default_factory=lambda: np.empty((0, 5)))

    @property
    def presses(self) -> list[Press]:
        """All pedal presses in time order."""
        return sorted((t.press for t in self.trials if t.press is not None), key=lambda p: p.brake_onset_s)

    def stimuli(self, kind: str | None = None) -> list[Trial]:
        """Stimulus trials (of one `kind` when given), in time order."""
        kinds = STIMULUS_TYPES if kind is None else (kind,)
        return [t for t in self.trials if t.kind in kinds]

    def brake(self, t: np.ndarray) -> np.ndarray:
        """Brake-pedal position in [0, 1] at EEG times `t` (s, shape (n,), non-decreasing), shape (n,)."""
        t = _sorted_times(t)
        out = np.zeros_like(t)
        for p in self.presses:
            i0, i1 = np.searchsorted(t, [p.t_move, p.t_end])
            tt = t[i0:i1]
            up = np.clip((tt - p.t_move) / p.ramp_s, 0, 1)
            down = np.clip((tt - p.t_release) / p.release_s, 0, 1)
            out[i0:i1] = p.depth * (1 - np.cos(np.pi * up)) / 2 * (1 + np.cos(np.pi * down)) / 2
        return out

    def gas(self, t: np.ndarray) -> np.ndarray:
        """Gas-pedal position in [0, 1] at EEG times `t` (s): a slowly varying cruise level with the throttle
        lifts of :attr:`gas_lifts` (corrections, coasting, easing for slow-downs), released within 40 ms of
        EMG onset (the tibialis lifts the foot off it, before it reaches the brake) and pressed again after
        the brake is released. `t` has shape (n,), non-decreasing; so has the result."""
        t = _sorted_times(t)
        amp, freq, phase = self.gas_level
        level = 0.6 + (amp[:, None] * np.sin(2 * np.pi * freq[:, None] * t + phase[:, None])).sum(0)
        factor = np.ones_like(t)
        for p in self.presses:
            off = np.clip((t - p.emg_onset_s) / 0.04, 0, 1)
            on = np.clip((t - p.gas_back_s) / 0.5, 0, 1)
            factor *= 1 - off * (1 - on)
        for onset, depth, lift, hold, back in self.gas_lifts:
            i0, i1 = np.searchsorted(t, [onset, onset + lift + hold + back])
            tt = t[i0:i1] - onset
            down = np.clip(tt / lift, 0, 1)
            up = np.clip((tt - lift - hold) / back, 0, 1)
            factor[i0:i1] *= 1 - depth * (1 - np.cos(np.pi * down)) / 2 * (1 + np.cos(np.pi * up)) / 2
        return np.clip(level, 0, 1) * factor

    def lead_light(self, t: np.ndarray) -> np.ndarray:
        """Lead car's brake-light state (0/1) at EEG times `t` (s)."""
        t = np.asarray(t, dtype=float)
        out = np.zeros_like(t)
        for trial in self.stimuli():
            out[(t >= trial.trigger_s) & (t < trial.light_off_s)] = 1.0
        return out

    def frames(self, rng: np.random.Generator) -> pd.DataFrame:
        """The simulator's frame log, one row per frame at :data:`FRAME_RATE` on the simulator clock.

        Values are sampled at each frame's true instant; the logged ``t_sim`` carries the clock's jitter.

        Returns
        -------
        frames : pandas.DataFrame
            Columns ``frame`` (int), ``t_sim`` (s, simulator clock), ``brake``/``throttle`` ([0, 1]),
            ``steer`` ([-1, 1]), ``speed`` (m/s), ``lead_brake_light`` (0/1), ``trigger`` (1 on the frame that
            started a ``lead_brake``, else 0).
        """
        k = np.arange(self.n_frames)
        t_true = k / FRAME_RATE
        t_eeg = self.clock.to_eeg(t_true)
        brake = self.brake(t_eeg)
        # Speed deficit d' = 8 m/s² · brake − d / 3 s (the cruise controller of the follow task recovers speed).
        dt = 1 / FRAME_RATE
        deficit = lfilter([8.0 * dt], [1.0, -(1 - dt / 3.0)], brake)
        steer = lfilter([0.02], [1.0, -0.98], rng.normal(0, 0.1, self.n_frames))
        trigger = np.zeros(self.n_frames, dtype=np.int64)
        trigger[[t.frame for t in self.stimuli("lead_brake")]] = 1
        return pd.DataFrame(
            {
                "frame": k,
                "t_sim": np.round(t_true + rng.normal(0, self.clock.jitter_ms * 1e-3, self.n_frames), 6),
                "brake": np.round(brake, 6),
                "throttle": np.round(self.gas(t_eeg), 6),
                "steer": np.round(np.clip(steer, -1, 1), 6),
                "speed": np.round(np.maximum(CRUISE_SPEED - deficit, 0), 4),
                "lead_brake_light": self.lead_light(t_eeg).astype(np.int64),
                "trigger": trigger,
            }
        )


def _sorted_times(t) -> np.ndarray:
    """`t` as a float array when it is 1-D and non-decreasing, else raise :class:`ValidationError`: the pedals
    find each press's samples by bisection, so unsorted times read a pressed pedal as 0 without a word."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValidationError(f"t: expected a 1-D array of times (s), got shape {t.shape}")
    if np.any(np.diff(t) < 0):
        raise ValidationError("t: expected non-decreasing times (s), got an earlier time after a later one at "
                              f"index {int(np.flatnonzero(np.diff(t) < 0)[0]) + 1}")
    return t


def draw_rt_median(rng: np.random.Generator) -> float:
    """A subject's median pedal RT in s (log-normal around :data:`RT_COHORT_MEDIAN_S`)."""
    return float(RT_COHORT_MEDIAN_S * np.exp(rng.normal(0, RT_SUBJECT_LOG_SD)))


def draw_rts(rng: np.random.Generator, median_s: float, n: int) -> np.ndarray:
    """Emergency RTs in s, shape (n,): split-normal in log-RT around `median_s`, clipped to :data:`RT_RANGE_S`."""
    z = rng.standard_normal(n)
    log_rt = np.log(median_s) + z * np.where(z < 0, RT_TRIAL_LOG_SD_LEFT, RT_TRIAL_LOG_SD_RIGHT)
    return np.clip(np.exp(log_rt), *RT_RANGE_S)


def collision_probability(rt_s: np.ndarray) -> np.ndarray:
    """Probability of hitting the lead car given the RT (s); slower drivers collide more often."""
    return 1 / (1 + np.exp(-(np.asarray(rt_s) - COLLISION_RT_S) / COLLISION_SCALE_S))


def _stimulus_frames(rng: np.random.Generator, n_frames: int) -> np.ndarray:
    """Frame indices of the stimuli: first at 5–15 s, then every 20–50 s, none in the last 6 s."""
    t = [rng.uniform(5.0, 15.0)]
    while True:
        t.append(t[-1] + ISI_MIN_S + ISI_SPAN_S * rng.beta(*ISI_BETA))
        if t[-1] > n_frames / FRAME_RATE - 6.0:
            t.pop()
            break
    return np.round(np.asarray(t) * FRAME_RATE).astype(int)


def _press(rng: np.random.Generator, kind: str, brake_onset_s: float) -> Press:
    """Pedal kinematics of one press; emergencies are fast and deep, the others slower and shallower."""
    if kind == "lead_brake":
        depth, ramp, hold, emg_gain = rng.uniform(0.85, 1.0), rng.uniform(0.10, 0.20), rng.uniform(1.0, 2.0), 1.0
    elif kind == "lead_slow":
        depth, ramp, hold, emg_gain = rng.uniform(0.15, 0.35), rng.uniform(0.3, 0.5), rng.uniform(0.8, 1.5), 0.4
    else:
        depth, ramp, hold, emg_gain = rng.uniform(0.3, 0.6), rng.uniform(0.2, 0.4), rng.uniform(1.0, 2.0), 0.6
    p = Press(
        kind=kind,
        brake_onset_s=brake_onset_s,
        emg_onset_s=brake_onset_s - rng.uniform(0.05, 0.10),
        depth=float(depth),
        ramp_s=float(ramp),
        t_release=0.0,
        release_s=float(rng.uniform(0.2, 0.4)),
        gas_back_s=0.0,
        emg_gain=emg_gain,
    )
    p.t_release = float(p.t_move + ramp + hold)
    p.gas_back_s = float(p.t_end + rng.uniform(0.3, 0.8))
    return p


def simulate_scenario(rng: np.random.Generator, duration_s: float, sfreq: float) -> Scenario:
    """Draw one subject's drive: clock, stimuli, reaction times, presses and collisions.

    Parameters
    ----------
    rng : numpy.random.Generator
        The subject's scenario stream.
    duration_s : float
        EEG recording length in s, at least :data:`MIN_DURATION_S`.
    sfreq : float
        EEG sampling rate in Hz; trigger onsets are placed on the nearest EEG sample, as an amplifier would
        record them.

    Returns
    -------
    Scenario

    Raises
    ------
    ValidationError
        `rng` is no Generator, `duration_s` is shorter than :data:`MIN_DURATION_S` or `sfreq` is no positive
        number.
    """
    if not isinstance(rng, np.random.Generator):  # a seed would fail at the first draw with an AttributeError
        raise ValidationError(f"rng: expected a numpy.random.Generator (numpy.random.default_rng(seed)), "
                              f"got {type(rng).__name__}")  # fmt: skip
    # shorter drives had no frame log (negative frame count) or a stimulus past its end (IndexError in frames())
    duration_s = check_positive(duration_s, "duration_s")
    if duration_s < MIN_DURATION_S:
        raise ValidationError(f"duration_s: expected at least {MIN_DURATION_S:g} s, got {shown(duration_s)}")
    sfreq = check_positive(sfreq, "sfreq")
    clock = Clock.draw(rng)
    # The frame log starts offset_s after the EEG and stops 1 s before its end.
    n_frames = int((duration_s - clock.offset_s - 1.0) / (1 + clock.drift_ppm * 1e-6) * FRAME_RATE)
    rt_median = draw_rt_median(rng)
    frames = _stimulus_frames(rng, n_frames)
    n_slow = int(round(LEAD_SLOW_SHARE * len(frames)))
    kinds = rng.permutation(["lead_slow"] * n_slow + ["lead_brake"] * (len(frames) - n_slow))
    rts = draw_rts(rng, rt_median, len(frames))
    trials = []
    for frame, kind, rt in zip(frames, kinds, rts):
        t_trigger = float(clock.to_eeg(frame / FRAME_RATE))
        trial = Trial(
            kind=str(kind),
            onset_s=round(t_trigger * sfreq) / sfreq,
            trigger_s=t_trigger,
            frame=int(frame),
            light_off_s=t_trigger + rng.uniform(2.0, 3.0),
        )
        if kind == "lead_brake":
            trial.press = _press(rng, kind, t_trigger + rt)
            trial.collision = bool(rng.random() < collision_probability(rt))
        elif rng.random() < LEAD_SLOW_PRESS_P:
            trial.press = _press(rng, kind, t_trigger + rt * rng.uniform(1.4, 2.2))
        trials.append(trial)
    trials += _voluntary_trials(rng, [t.onset_s for t in trials], clock.to_eeg(n_frames / FRAME_RATE))
    trials.sort(key=lambda t: t.onset_s)
    gas_level = (rng.uniform(0.02, 0.08, 3), rng.uniform(0.005, 0.05, 3), rng.uniform(0, 2 * np.pi, 3))
    lifts = _gas_lifts(rng, trials, float(clock.to_eeg(n_frames / FRAME_RATE)))
    return Scenario(duration_s, clock, rt_median, trials, n_frames, gas_level, lifts)


def _gas_lifts(rng: np.random.Generator, trials: list[Trial], t_end: float) -> np.ndarray:
    """Throttle lifts of one drive, shape (n, 5) (see :attr:`Scenario.gas_lifts`).

    Drawn after everything else, so the stimuli, RTs and presses of a seed do not depend on them.

    - Corrections: Poisson at a per-driver rate in :data:`CORRECTION_PER_MIN`, depth 10–50 %, lift 0.15–0.5 s,
      hold 0.3–2 s, return 0.3–1 s; none within :data:`CORRECTION_MARGIN_S` of a press.
    - Coasting before a self-paced brake (probability :data:`COAST_P`): from 0.6–2 s before its EMG onset,
      depth 50–90 %, lift 0.2–0.5 s, held until the gas comes back after the brake.
    - Easing for an unanswered slow-down: half the gas from 0.6 s after the light, for 0.9 s (as before).
    """
    presses = [t.press for t in trials if t.press is not None]
    rate = rng.uniform(*CORRECTION_PER_MIN)
    n = rng.poisson(rate * t_end / 60)
    onset = np.sort(rng.uniform(0, t_end - 4.0, n))
    rows = np.column_stack([onset, rng.uniform(0.1, 0.5, n), rng.uniform(0.15, 0.5, n), rng.uniform(0.3, 2.0, n),
                            rng.uniform(0.3, 1.0, n)])  # fmt: skip
    busy = np.array([(p.t_move - CORRECTION_MARGIN_S, p.gas_back_s + CORRECTION_MARGIN_S) for p in presses])
    end = rows[:, 0] + rows[:, 2:].sum(axis=1)
    if len(busy):
        clash = (rows[:, 0, None] < busy[None, :, 1]) & (end[:, None] > busy[None, :, 0])
        rows = rows[~clash.any(axis=1)]
    extra = []
    for trial in trials:
        p = trial.press
        if trial.kind == "voluntary_brake" and rng.random() < COAST_P:
            lead, lift = rng.uniform(0.6, 2.0), rng.uniform(0.2, 0.5)
            start = p.emg_onset_s - lead
            extra.append((start, rng.uniform(0.5, 0.9), lift, p.gas_back_s - start - lift, 0.5))
        elif trial.kind == "lead_slow" and p is None:
            extra.append((trial.onset_s + 0.6, 0.5, 0.3, 0.9, 0.6))
    rows = np.vstack([rows, np.asarray(extra, dtype=float).reshape(-1, 5)])
    return rows[np.argsort(rows[:, 0], kind="stable")]


def _voluntary_trials(rng: np.random.Generator, stim_onsets: list[float], t_end: float) -> list[Trial]:
    """Self-paced brakes: at most one per gap between stimuli, kept :data:`VOLUNTARY_MARGIN_S` from them."""
    bounds = [*stim_onsets, float(t_end) - 3.0]
    trials = []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        lo, hi = lo + VOLUNTARY_MARGIN_S, hi - VOLUNTARY_MARGIN_S
        if hi > lo and rng.random() < VOLUNTARY_P:
            press = _press(rng, "voluntary_brake", float(rng.uniform(lo, hi)))
            trials.append(Trial(kind="voluntary_brake", onset_s=press.brake_onset_s, press=press))
    return trials
