"""EEG physiology of the braking response: dipolar sources in a spherical head, background EEG and artifacts.

The head is a four-shell sphere (:func:`mne.make_sphere_model`) fitted to the standard 10-05 positions of the
60 channels; the forward solution for a fixed set of candidate dipoles is computed once per process (no
download, well under a second). A subject's components pick one candidate position each and a perturbed,
roughly radial orientation; their patterns are scaled to 1 µV at a reference channel, so amplitudes below are
in µV at that channel.

Components (Haufe et al. 2011 describe sensory registration, evaluation and motor preparation):

- ``visual_l``/``visual_r``: occipital P1 (~100 ms) and N1 (~170 ms) after any brake light;
- ``p300``: centro-parietal positivity, peak ~300–500 ms, latency coupled to the RT, much smaller for
  ``lead_slow``;
- ``motor``: foot-area negativity at Cz ramping over ~0.3 s (emergency) or ~1 s (self-paced) up to EMG onset,
  then a post-movement positivity;
- ``alpha_l``/``alpha_r``: occipito-parietal alpha at the subject's peak frequency, desynchronised after stimuli;
- ``mu_l``/``mu_r``: central mu and beta, desynchronised around presses, beta rebound after release.

Background: spatially correlated 1/f noise (many random dipoles; Gaussian, so mixing channel-wise white 1/f
series through the Cholesky factor of their sensor covariance is equivalent and cheap), sensor noise, mains,
slow electrode drifts. Artifacts: blinks and saccades (frontal channels and the EOG pair), temporal-muscle EMG
bursts, one or two bad channels per subject (flat or noisy).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import fft as sp_fft
from scipy.signal import butter, sosfilt

from ..channels import EEG_60
from .scenario import Scenario

#: Nominal dipole positions (m, relative to the sphere centre) and the channel their pattern is scaled at.
COMPONENTS: dict[str, tuple[tuple[float, float, float], str]] = {
    "visual_l": ((-0.025, -0.068, 0.0), "O1"),
    "visual_r": ((0.025, -0.068, 0.0), "O2"),
    "p300": ((0.0, -0.035, 0.055), "Pz"),
    "motor": ((0.0, 0.0, 0.065), "Cz"),
    "alpha_l": ((-0.02, -0.06, 0.03), "PO3"),
    "alpha_r": ((0.02, -0.06, 0.03), "PO4"),
    "mu_l": ((-0.045, 0.005, 0.05), "C3"),
    "mu_r": ((0.045, 0.005, 0.05), "C4"),
}
#: Candidate positions per component (jittered by 4 mm SD) and random background dipoles.
N_CANDIDATES, CANDIDATE_SD_M = 8, 0.004
N_BACKGROUND, BACKGROUND_RADIUS_M = 400, 0.07
#: Fixed seed of the head model's candidate positions: the same in every process, independent of the user seed.
HEAD_MODEL_SEED = 2011
#: Bad channels are drawn from the non-midline channels, so the midline sites plots and checks use stay good.
MIDLINE = ("Fpz", "Fz", "FCz", "Cz", "CPz", "Pz", "POz", "Oz")
#: Channels of temporal-muscle bursts with their relative weights.
TEMPORAL_EMG = {"FT7": 1.0, "T7": 1.0, "TP7": 1.0, "F7": 0.4, "C5": 0.4, "P7": 0.4,
                "FT8": 1.0, "T8": 1.0, "TP8": 1.0, "F8": 0.4, "C6": 0.4, "P8": 0.4}  # fmt: skip


@dataclass(frozen=True)
class HeadModel:
    """Electrode positions and gains of the candidate dipoles (free orientation).

    Attributes
    ----------
    center : ndarray, shape (3,)
        Sphere centre in head coordinates (m).
    electrodes : ndarray, shape (60, 3)
        Electrode positions in head coordinates (m), order of :data:`~bci_brake.channels.EEG_60`.
    candidates : dict of str to ndarray, shape (N_CANDIDATES, 3)
        Candidate positions per component (m, head coordinates).
    gains : dict of str to ndarray, shape (N_CANDIDATES, 60, 3)
        Potential in V per A·m of each candidate for x, y, z moments.
    background_gain : ndarray, shape (60, 3 * N_BACKGROUND)
        Gains of the random background dipoles (V per A·m).
    """

    center: np.ndarray
    electrodes: np.ndarray
    candidates: dict
    gains: dict
    background_gain: np.ndarray


#: SD (Hz) of the mains frequency's slow wander around its nominal value.
MAINS_WANDER_HZ = 0.02


@functools.lru_cache(maxsize=1)
def head_model() -> HeadModel:
    """Build (once per process) the sphere head model and the forward solution of all candidate dipoles."""
    import mne

    info = mne.create_info(list(EEG_60), 100.0, "eeg")
    info.set_montage("standard_1005", verbose="error")
    radius, center, _ = mne.bem.fit_sphere_to_headshape(info, dig_kinds=("eeg",), units="m", verbose="error")
    rng = np.random.default_rng(HEAD_MODEL_SEED)
    cand = {name: center + np.asarray(pos) + rng.normal(0, CANDIDATE_SD_M, (N_CANDIDATES, 3))
            for name, (pos, _) in COMPONENTS.items()}  # fmt: skip
    direction = rng.normal(size=(N_BACKGROUND, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    bg = center + direction * BACKGROUND_RADIUS_M * rng.uniform(0, 1, (N_BACKGROUND, 1)) ** (1 / 3)
    rr = np.vstack([*cand.values(), bg])
    sphere = mne.make_sphere_model(r0=center, head_radius=radius, verbose="error")
    src = mne.setup_volume_source_space(
        pos=dict(rr=rr, nn=np.tile([0.0, 0.0, 1.0], (len(rr), 1))), sphere=sphere, mindist=0.0, verbose="error"
    )
    fwd = mne.make_forward_solution(info, trans=None, src=src, bem=sphere, meg=False, eeg=True, verbose="error")
    gain = fwd["sol"]["data"].reshape(len(EEG_60), len(rr), 3)
    gains, start = {}, 0
    for name in COMPONENTS:
        gains[name] = gain[:, start : start + N_CANDIDATES].transpose(1, 0, 2)
        start += N_CANDIDATES
    electrodes = np.array([ch["loc"][:3] for ch in info["chs"]])
    return HeadModel(center, electrodes, cand, gains, gain[:, start:].reshape(len(EEG_60), -1))


@dataclass
class Physiology:
    """One subject's true physiological parameters (amplitudes in µV at each component's reference channel,
    latencies in s, frequencies in Hz)."""

    hard: bool
    patterns: dict  # component -> ndarray (60,), 1 at its reference channel
    dipoles: dict  # component -> {"pos_m", "ori", "moment_nAm_per_uV"}
    p1_uv: float
    n1_uv: float
    p1_latency_s: float
    n1_latency_s: float
    p300_uv: float
    p300_latency_s: float
    p300_width_s: float
    p300_slow_factor: float
    motor_uv: float
    alpha_hz: float
    alpha_uv: float
    mu_uv: float
    beta_hz: float
    beta_uv: float
    alpha_erd: float
    mu_erd: float
    noise_uv: float
    noise_exponent: float
    sensor_uv: float
    line_uv: float
    blink_per_min: float
    saccade_per_min: float
    muscle_per_min: float
    bad_channels: dict  # channel -> "flat" | "noisy"
    background_weights: np.ndarray

    def truth(self) -> dict:
        """JSON-ready summary of the parameters (what ``truth.json`` stores per subject)."""
        skip = {"patterns", "background_weights"}
        out = {k: v for k, v in vars(self).items() if k not in skip}
        out["dipoles"] = {k: {kk: np.round(vv, 6).tolist() for kk, vv in d.items()} for k, d in self.dipoles.items()}
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in out.items()}


def draw_physiology(rng: np.random.Generator, hard: bool) -> Physiology:
    """Draw one subject's physiology; a `hard` subject has smaller ERPs and more noise and blinks."""
    head = head_model()
    patterns, dipoles = {}, {}
    for name, (_, ref) in COMPONENTS.items():
        k = int(rng.integers(N_CANDIDATES))
        pos = head.candidates[name][k]
        radial = (pos - head.center) / np.linalg.norm(pos - head.center)
        ori = radial + rng.normal(0, 0.25, 3)
        ori /= np.linalg.norm(ori)
        g = head.gains[name][k] @ ori  # V per A·m
        g_ref = g[EEG_60.index(ref)]
        patterns[name] = g / g_ref
        dipoles[name] = {"pos_m": pos, "ori": ori * np.sign(g_ref), "moment_nAm_per_uV": 1e-6 / abs(g_ref) * 1e9}
    erp = 0.55 if hard else 1.0
    noise = 1.35 if hard else 1.0
    alpha_hz = float(np.clip(rng.normal(10.0, 0.8), 8.0, 12.0))
    n_bad = 1 + int(rng.random() < 0.3)
    candidates = [c for c in EEG_60 if c not in MIDLINE]
    bad = {str(c): ("flat" if rng.random() < 0.4 else "noisy") for c in rng.choice(candidates, n_bad, replace=False)}
    return Physiology(
        hard=hard,
        patterns=patterns,
        dipoles=dipoles,
        p1_uv=float(erp * rng.uniform(3.0, 5.5)),
        n1_uv=float(erp * rng.uniform(4.0, 7.0)),
        p1_latency_s=float(rng.normal(0.105, 0.008)),
        n1_latency_s=float(rng.normal(0.175, 0.01)),
        p300_uv=float(erp * rng.uniform(7.0, 13.0)),
        p300_latency_s=float(rng.normal(0.40, 0.025)),
        p300_width_s=float(rng.uniform(0.065, 0.085)),
        p300_slow_factor=float(rng.uniform(0.25, 0.45)),
        motor_uv=float(erp * rng.uniform(2.5, 5.0)),
        alpha_hz=alpha_hz,
        alpha_uv=float(rng.uniform(4.0, 10.0)),
        mu_uv=float(rng.uniform(2.0, 5.0)),
        beta_hz=float(rng.uniform(18.0, 24.0)),
        beta_uv=float(rng.uniform(1.0, 2.5)),
        alpha_erd=float(rng.uniform(0.3, 0.6)),
        mu_erd=float(rng.uniform(0.4, 0.7)),
        noise_uv=float(noise * rng.uniform(5.0, 8.0)),
        noise_exponent=float(rng.uniform(1.0, 1.6)),
        sensor_uv=float(noise * rng.uniform(1.0, 2.0)),
        line_uv=float(rng.uniform(1.0, 5.0)),
        blink_per_min=float((1.5 if hard else 1.0) * rng.uniform(8.0, 18.0)),
        saccade_per_min=float(rng.uniform(4.0, 10.0)),
        muscle_per_min=float(rng.uniform(0.5, 3.0)),
        bad_channels=bad,
        background_weights=rng.gamma(2.0, 0.5, 3 * N_BACKGROUND),
    )


# --------------------------------------------------------------------------------------------------- kernels


def _gauss(tau: np.ndarray, mu, sd) -> np.ndarray:
    return np.exp(-0.5 * ((tau - mu) / sd) ** 2)


def _ramp(x: np.ndarray) -> np.ndarray:
    """Smooth 0→1 step over x in [0, 1] (raised cosine)."""
    return (1 - np.cos(np.pi * np.clip(x, 0, 1))) / 2


def _window(tau, rise0, rise1, fall0, fall1) -> np.ndarray:
    """Smooth plateau: 0 before `rise0`, 1 from `rise1` to `fall0`, 0 after `fall1`."""
    return _ramp((tau - rise0) / (rise1 - rise0)) * (1 - _ramp((tau - fall0) / (fall1 - fall0)))


def add_events(out: np.ndarray, sfreq: float, onsets_s, t_lo: float, t_hi: float, kernel) -> None:
    """Add ``kernel(tau)`` around each onset into `out` in place (vectorised over events).

    Parameters
    ----------
    out : ndarray, shape (n_times,)
        Time course sampled at `sfreq`, t = 0 at sample 0.
    onsets_s : array-like, shape (n_events,)
        Event times in s.
    t_lo, t_hi : float
        Support of the kernel relative to each onset (s).
    kernel : callable
        ``kernel(tau)`` with `tau` of shape (n_events, n_win) (s from each onset) returns the values, same
        shape; per-event parameters broadcast as (n_events, 1) columns.
    """
    onsets = np.asarray(onsets_s, dtype=float)
    if onsets.size == 0:
        return
    start = np.ceil((onsets + t_lo) * sfreq).astype(np.int64)
    idx = start[:, None] + np.arange(int(np.ceil((t_hi - t_lo) * sfreq)) + 1)
    values = kernel(idx / sfreq - onsets[:, None])
    ok = (idx >= 0) & (idx < out.shape[-1])
    np.add.at(out, idx[ok], values[ok])


def _col(values) -> np.ndarray:
    return np.asarray(values, dtype=float)[:, None]


# ----------------------------------------------------------------------------------------------- noise helpers


def shaped_noise(rng: np.random.Generator, n_series: int, n_times: int, sfreq: float, amplitude_fn) -> np.ndarray:
    """Zero-mean Gaussian noise with amplitude spectrum ``amplitude_fn(f)`` (FFT shaping), unit SD per series in
    expectation (the spectrum is normalised, so slow noise keeps its realistic run-to-run variance).

    Returns
    -------
    ndarray, shape (n_series, n_times), float32
    """
    f = sp_fft.rfftfreq(n_times, 1 / sfreq)
    amp = np.where(f > 0, amplitude_fn(f), 0.0)
    # E[x²] = mean of |A|² over the two-sided spectrum (white input of unit variance).
    power = (2 * np.sum(amp[1:] ** 2) - (amp[-1] ** 2 if n_times % 2 == 0 else 0.0)) / n_times
    amp = (amp / np.sqrt(power)).astype(np.float32)
    spec = sp_fft.rfft(rng.standard_normal((n_series, n_times), dtype=np.float32), axis=-1)
    spec *= amp
    return sp_fft.irfft(spec, n=n_times, axis=-1)


def _narrowband(rng: np.random.Generator, n_series: int, n_times: int, sfreq: float, f0: float,
                half_bw: float = 1.5) -> np.ndarray:
    """Band-limited Gaussian noise around `f0` Hz with slow (~0.3 Hz) waxing and waning, unit SD per series."""
    sos = butter(2, [f0 - half_bw, f0 + half_bw], btype="band", fs=sfreq, output="sos")
    x = sosfilt(sos, rng.standard_normal((n_series, n_times)), axis=-1)
    x *= np.exp(0.4 * shaped_noise(rng, n_series, n_times, sfreq, lambda f: np.exp(-0.5 * (f / 0.3) ** 2)))
    return x / x.std(axis=-1, keepdims=True)


def _highband(rng: np.random.Generator, n_series: int, n_times: int, sfreq: float) -> np.ndarray:
    """Muscle-like noise, 20 Hz up to 0.45·sfreq, unit SD per series."""
    sos = butter(4, [20.0, 0.45 * sfreq], btype="band", fs=sfreq, output="sos")
    x = sosfilt(sos, rng.standard_normal((n_series, n_times)), axis=-1)
    return x / x.std(axis=-1, keepdims=True)


def _poisson_onsets(rng: np.random.Generator, per_min: float, duration_s: float) -> np.ndarray:
    n = rng.poisson(per_min * duration_s / 60)
    return np.sort(rng.uniform(0, duration_s, n))


# --------------------------------------------------------------------------------------------------- signals


@dataclass
class Signals:
    """Synthesised biopotentials in volts.

    Attributes
    ----------
    eeg : ndarray, shape (60, n_times)
    veog, heog, emg : ndarray, shape (n_times,)
    snr : float
        P300 amplitude at Pz over the SD of the background EEG (brain noise, rhythms, sensor noise) at Pz.
    p300_latency_s, p300_uv : ndarray, shape (n_stimuli,)
        Single-trial P300 peak latency (s after the trigger) and amplitude (µV at Pz), order of
        ``Scenario.stimuli()``.
    """

    eeg: np.ndarray
    veog: np.ndarray
    heog: np.ndarray
    emg: np.ndarray
    snr: float
    p300_latency_s: np.ndarray
    p300_uv: np.ndarray


def synthesize(phys: Physiology, scen: Scenario, sfreq: float, line_freq: float,
               rng: np.random.Generator) -> Signals:
    """Synthesise one subject's EEG, EOG and leg EMG for scenario `scen`.

    Parameters
    ----------
    phys : Physiology
    scen : Scenario
    sfreq : float
        Sampling rate in Hz.
    line_freq : float
        Mains frequency in Hz (50 or 60).
    rng : numpy.random.Generator
        The subject's physiology stream.

    Returns
    -------
    Signals
    """
    n = int(round(scen.duration_s * sfreq))
    names = list(COMPONENTS)
    sources = np.zeros((len(names), n))
    p300 = _evoked(phys, scen, sfreq, {name: sources[i] for i, name in enumerate(names)}, rng)
    rhythms = _rhythms(phys, scen, n, sfreq, rng)
    for name, course in rhythms.items():
        sources[names.index(name)] += course
    blink, saccade = _eye_movements(phys, scen.duration_s, n, sfreq, rng)
    mixing = np.column_stack([*(phys.patterns[name] for name in names), *_eye_patterns(head_model())])
    eeg = _background(phys, n, sfreq, rng)
    pz = EEG_60.index("Pz")
    rhythm_pz = sum(phys.patterns[name][pz] * course for name, course in rhythms.items())
    snr = phys.p300_uv / float(np.std(eeg[pz] + rhythm_pz))
    brain = eeg[[EEG_60.index("Fpz"), EEG_60.index("F7"), EEG_60.index("F8")]].copy()
    eeg += mixing @ np.vstack([sources, blink, saccade])
    eeg += _drifts(n, sfreq, rng)
    _muscle(phys, eeg, scen.duration_s, sfreq, rng)
    mains = _mains(phys, n, sfreq, line_freq, len(EEG_60) + 3, rng)
    eeg += mains[: len(EEG_60)]
    _bad_channels(phys, eeg, mains[0], rng)
    veog = blink + 0.15 * saccade + 0.3 * brain[0] + mains[-3] + rng.normal(0, 2.0, n)
    heog = saccade + 0.05 * blink + 0.2 * (brain[2] - brain[1]) + mains[-2] + rng.normal(0, 2.0, n)
    emg = _leg_emg(scen, n, sfreq, rng) + mains[-1] * 0.5
    return Signals(eeg * 1e-6, veog * 1e-6, heog * 1e-6, emg * 1e-6, snr, *p300)


def _evoked(phys: Physiology, scen: Scenario, sfreq: float, out: dict,
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Add the event-related components (µV at their reference channels) into the source rows of `out`.

    Returns the single-trial P300 latencies (s) and amplitudes (µV at Pz), each shape (n_stimuli,), in the
    order of ``scen.stimuli()``.
    """
    stim = scen.stimuli()
    onsets = np.array([t.trigger_s for t in stim])
    _visual(phys, onsets, sfreq, (out["visual_l"], out["visual_r"]), rng)
    p300 = _p300(phys, scen, onsets, sfreq, out["p300"], rng)
    _motor(phys, scen.presses, sfreq, out["motor"], rng)
    return p300


def _visual(phys: Physiology, onsets: np.ndarray, sfreq: float, outs, rng: np.random.Generator) -> None:
    """P1/N1 after every brake light, the same single-trial scaling in both hemispheres."""
    amp = rng.lognormal(0, 0.3, len(onsets))
    lat = rng.normal(0, 0.01, len(onsets))
    p1, n1 = _col(phys.p1_uv * amp), _col(phys.n1_uv * amp)
    l1, l2 = _col(phys.p1_latency_s + lat), _col(phys.n1_latency_s + lat)
    for out in outs:
        add_events(out, sfreq, onsets, 0.0, 0.4, lambda tau: p1 * _gauss(tau, l1, 0.015) - n1 * _gauss(tau, l2, 0.025))


def _p300(phys: Physiology, scen: Scenario, onsets: np.ndarray, sfreq: float, out: np.ndarray,
          rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The centro-parietal positivity: latency follows half the RT's deviation from the subject's median
    (slower decisions, later P300); for lead_slow it is later, more variable and scaled by p300_slow_factor."""
    stim = scen.stimuli()
    slow = np.array([t.kind == "lead_slow" for t in stim], dtype=bool)
    rt = np.array([t.rt_s if t.kind == "lead_brake" else scen.rt_median_s for t in stim], dtype=float)
    lat = phys.p300_latency_s + 0.5 * (rt - scen.rt_median_s) + rng.normal(0, 0.025, len(stim))
    lat = np.where(slow, phys.p300_latency_s + 0.08 + rng.normal(0, 0.04, len(stim)), lat)
    amp = phys.p300_uv * rng.lognormal(0, 0.3, len(stim)) * np.where(slow, phys.p300_slow_factor, 1.0)
    a, mu, sd = _col(amp), _col(lat), phys.p300_width_s
    add_events(out, sfreq, onsets, 0.0, 1.0, lambda tau: a * _gauss(tau, mu, sd))
    return lat, amp


def _motor(phys: Physiology, presses: list, sfreq: float, out: np.ndarray, rng: np.random.Generator) -> None:
    """Foot-area negativity rising (quadratically) to EMG onset over 0.3 s (emergency), 0.4 s (late gentle
    press) or 1 s (self-paced: a readiness potential), then decaying into a post-movement positivity."""
    prep = _col([{"lead_brake": 0.3, "lead_slow": 0.4}.get(p.kind, 1.0) for p in presses])
    size = _col([phys.motor_uv * {"lead_brake": 1.0, "lead_slow": 0.5}.get(p.kind, 0.8) for p in presses])
    size = size * _col(rng.lognormal(0, 0.25, len(presses)))

    def motor(tau):
        ramp = np.clip(1 + tau / prep, 0, 1) ** 2 * (tau < 0)
        after = np.exp(-np.clip(tau, 0, None) / 0.12) * (tau >= 0)
        return size * (-ramp - after + 0.6 * _gauss(tau, 0.35, 0.12))

    add_events(out, sfreq, [p.emg_onset_s for p in presses], -1.0, 1.0, motor)


def _background(phys: Physiology, n: int, sfreq: float, rng: np.random.Generator) -> np.ndarray:
    """Spatially correlated 1/f brain noise plus sensor noise (µV), shape (60, n)."""
    gain = head_model().background_gain
    cov = (gain * phys.background_weights) @ gain.T
    cov /= np.mean(np.diag(cov))
    chol = np.linalg.cholesky(cov + 1e-6 * np.eye(len(cov)))
    beta = phys.noise_exponent
    pink = shaped_noise(rng, len(cov), n, sfreq, lambda f: np.maximum(f, 0.5) ** (-beta / 2) * (f > 0.05))
    sensor = phys.sensor_uv * rng.lognormal(0, 0.3, (len(cov), 1))
    out = (phys.noise_uv * chol).astype(np.float32) @ pink
    out += rng.standard_normal(out.shape, dtype=np.float32) * sensor.astype(np.float32)
    return out.astype(np.float64)


def _rhythms(phys: Physiology, scen: Scenario, n: int, sfreq: float, rng: np.random.Generator) -> dict:
    """Alpha, mu and beta source time courses (µV at reference), with stimulus- and movement-related ERD."""
    alpha_env = np.zeros(n)
    onsets = [t.trigger_s for t in scen.stimuli()]
    add_events(alpha_env, sfreq, onsets, 0.0, 3.0, lambda tau: phys.alpha_erd * _window(tau, 0.2, 0.5, 1.5, 2.5))
    mu_env = np.zeros(n)
    presses = scen.presses
    hold = _col([p.t_release - p.emg_onset_s for p in presses])
    add_events(mu_env, sfreq, [p.emg_onset_s for p in presses], -0.8, 5.0,
               lambda tau: phys.mu_erd * (_window(tau, -0.6, -0.1, hold, hold + 0.5)
                                          - 0.8 * _window(tau, hold + 0.5, hold + 0.8, hold + 1.5, hold + 2.5)))
    alpha_gain = np.clip(1 - alpha_env, 0.1, None)
    mu_gain = np.clip(1 - mu_env, 0.1, None)
    alpha = phys.alpha_uv * _narrowband(rng, 2, n, sfreq, phys.alpha_hz) * alpha_gain
    mu = phys.mu_uv * _narrowband(rng, 2, n, sfreq, phys.alpha_hz + 1.0) * mu_gain
    mu += phys.beta_uv * _narrowband(rng, 2, n, sfreq, phys.beta_hz, 3.0) * mu_gain
    return {"alpha_l": alpha[0], "alpha_r": alpha[1], "mu_l": mu[0], "mu_r": mu[1]}


def _eye_movements(phys: Physiology, duration_s: float, n: int, sfreq: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Blink and horizontal-saccade time courses as seen by vEOG and hEOG (µV), each shape (n,)."""
    blink = np.zeros(n)
    onsets = _poisson_onsets(rng, phys.blink_per_min, duration_s)
    amp = _col(rng.uniform(120, 250, len(onsets)))
    add_events(blink, sfreq, onsets, 0.0, 0.6, lambda tau: amp * (tau / 0.1) ** 3 * np.exp(3 * (1 - tau / 0.1)))
    saccade = np.zeros(n)
    onsets = _poisson_onsets(rng, phys.saccade_per_min, duration_s)
    size = _col(rng.choice([-1, 1], len(onsets)) * rng.uniform(20, 60, len(onsets)))
    dwell = _col(rng.uniform(0.3, 1.5, len(onsets)))
    add_events(saccade, sfreq, onsets, 0.0, 1.7, lambda tau: size * _window(tau, 0.0, 0.03, dwell, dwell + 0.03))
    return blink, saccade


def _eye_patterns(head: HeadModel) -> tuple[np.ndarray, np.ndarray]:
    """Scalp spread of blinks and saccades, shape (60,) each, relative to the EOG amplitude."""
    eyes = head.center + np.array([0.0, 0.085, -0.06])
    dist = np.linalg.norm(head.electrodes - eyes, axis=1)
    blink = 0.8 * np.exp(-(dist - dist.min()) / 0.035)
    lateral = (head.electrodes[:, 0] - head.center[0]) / 0.07
    saccade = 0.5 * lateral * np.exp(-(dist - dist.min()) / 0.05)
    return blink, saccade


def _drifts(n: int, sfreq: float, rng: np.random.Generator) -> np.ndarray:
    """Slow electrode drifts below ~0.3 Hz (µV), shape (60, n), 5–30 µV SD per channel."""
    slow = shaped_noise(rng, len(EEG_60), n, sfreq, lambda f: 1 / np.maximum(f, 0.01) * (f < 0.3))
    return slow * rng.uniform(5, 30, (len(EEG_60), 1)).astype(np.float32)


def _muscle(phys: Physiology, eeg: np.ndarray, duration_s: float, sfreq: float, rng: np.random.Generator) -> None:
    """Add temporal-muscle bursts (jaw, 0.3–1.5 s, 5–20 µV RMS) on the left, right or both sides, in place."""
    n = eeg.shape[1]
    onsets = _poisson_onsets(rng, phys.muscle_per_min, duration_s)
    side = rng.integers(0, 3, len(onsets))  # 0 left, 1 right, 2 both
    dur = _col(rng.uniform(0.3, 1.5, len(onsets)))
    amp = _col(rng.uniform(5, 20, len(onsets)))
    env = np.zeros((2, n))
    for s in (0, 1):
        pick = (side == s) | (side == 2)
        a, d = amp[pick], dur[pick]
        add_events(env[s], sfreq, onsets[pick], 0.0, 1.6, lambda tau: a * _window(tau, 0, 0.05, d - 0.05, d))
    chans = list(TEMPORAL_EMG)
    noise = _highband(rng, len(chans), n, sfreq)
    for i, ch in enumerate(chans):
        right = int(ch[-1]) % 2 == 0  # 10-20 convention: odd numbers left, even right
        eeg[EEG_60.index(ch)] += TEMPORAL_EMG[ch] * env[int(right)] * noise[i]


def _mains(phys: Physiology, n: int, sfreq: float, line_freq: float, n_channels: int,
           rng: np.random.Generator) -> np.ndarray:
    """Mains pickup at `line_freq` (µV), shape (n_channels, n): one phase, channel-specific amplitudes.

    The grid frequency wanders by ~:data:`MAINS_WANDER_HZ` over tens of seconds, as real grids do; a perfectly
    steady 50 Hz would sit at the same phase in every window cut on a 0.5 s grid (25 cycles) and hand a classifier
    a phase cue that no recording has. Zero when `line_freq` is at or above 0.45·sfreq: an amplifier's
    anti-aliasing filter removes it there.
    """
    if line_freq >= 0.45 * sfreq:
        return np.zeros((n_channels, n))
    wander = MAINS_WANDER_HZ * shaped_noise(rng, 1, n, sfreq, lambda f: np.exp(-0.5 * (f / 0.05) ** 2))[0]
    phase_t = 2 * np.pi * np.cumsum(line_freq + wander.astype(np.float64)) / sfreq
    amp = phys.line_uv * rng.lognormal(0, 0.5, n_channels)
    phase = rng.uniform(0, 2 * np.pi) + rng.normal(0, 0.3, n_channels)
    # a·sin(θ + φ) = a·cos φ·sin θ + a·sin φ·cos θ: one small matrix product instead of n_channels sines.
    weights = np.column_stack([amp * np.cos(phase), amp * np.sin(phase)])
    return weights @ np.vstack([np.sin(phase_t), np.cos(phase_t)])


def _bad_channels(phys: Physiology, eeg: np.ndarray, mains: np.ndarray, rng: np.random.Generator) -> None:
    """Make the subject's bad channels flat (disconnected: ~0.1 µV noise) or noisy (40 µV white + mains)."""
    n = eeg.shape[1]
    for ch, kind in phys.bad_channels.items():
        i = EEG_60.index(ch)
        if kind == "flat":
            eeg[i] = rng.normal(0, 0.1, n)
        else:
            eeg[i] += rng.normal(0, 40.0, n) + 5 * mains


def _leg_emg(scen: Scenario, n: int, sfreq: float, rng: np.random.Generator) -> np.ndarray:
    """Tibialis anterior EMG (µV), shape (n,): 1.5 µV floor, a burst from each press's EMG onset to release."""
    env = np.full(n, 1.5)
    presses = scen.presses
    amp = _col([p.emg_gain for p in presses]) * _col(rng.uniform(40, 80, len(presses)))
    hold = _col([p.t_release + 0.1 - p.emg_onset_s for p in presses])
    add_events(env, sfreq, [p.emg_onset_s for p in presses], 0.0, 4.0,
               lambda tau: amp * _window(tau, 0.0, 0.02, hold, hold + 0.1))
    return env * _highband(rng, 1, n, sfreq)[0]
