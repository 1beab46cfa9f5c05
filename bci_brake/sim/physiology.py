"""EEG physiology of the braking response: dipolar sources in each driver's spherical head, background EEG and
artifacts.

Every driver has a head of its own (:func:`draw_head`): a four-shell sphere (:func:`mne.make_sphere_model`)
scaled to the driver's head circumference, with drawn conductivities, the cap shifted and turned on it, each
electrode jittered, and the component dipoles scattered around their regions; one MNE forward solution per
driver (no download, ~0.15 s) gives the gains. A component's pattern is scaled to 1 µV at its reference
channel, so amplitudes below are in µV at that channel.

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
bursts, one or two bad channels per subject (flat or noisy), and the braking movement's muscle and motion
artefacts from each EMG onset. Trial-to-trial variability: amplitude and latency jitter per component, P300
habituation and attention lapses, alpha growing with time on task. The leg EMG works the gas pedal too.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import fft as sp_fft
from scipy.signal import butter, sosfilt

from ..channels import EEG_60
from .scenario import Scenario

#: Nominal dipole positions (m, relative to the sphere centre of the template head) and the channel their
#: pattern is scaled at. A driver's head scales them with its radius before the per-driver spread is added.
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
#: Per-driver anatomy and cap placement (ranges in the README's simulated-cohort section, with sources).
#: Head circumference (cm): adult mean ~56–57, SD ~1.7 (Bushby et al. 1992), clipped to 54–60.
HEAD_CIRCUMFERENCE_CM = (57.0, 1.7, (54.0, 60.0))
#: Brain-to-skull conductivity ratio, log-uniform: 15 (Oostendorp et al. 2000) to 80 (Rush & Driscoll 1968,
#: MNE's default 0.33/0.004).
SKULL_RATIO_RANGE = (15.0, 80.0)
#: Scalp and brain conductivity (S/m), uniform (Gonçalves et al. 2003; Geddes & Baker 1967: 0.2–0.45).
SCALP_SIGMA_RANGE = (0.22, 0.43)
BRAIN_SIGMA_RANGE = (0.25, 0.40)
#: Cap placement: shift along the scalp (mm, SD anterior–posterior / left–right), rotation about the vertical
#: axis (degrees, SD), and independent electrode jitter on the scalp (mm, SD per tangential axis). 10-20
#: placement by trained staff varies by ~5–10 mm between sessions (Atcherson et al. 2007; Vanrumste et al.
#: 2000 on the effect on source localisation).
CAP_SHIFT_SD_MM = (6.0, 4.0)
CAP_YAW_SD_DEG = 3.0
ELECTRODE_JITTER_SD_MM = 3.0
#: Cortical sources: position spread around each region (SD per axis, m; 7 mm per axis is ~1.2 cm in 3-D) and
#: orientation spread (SD of the tangential tilt per axis around the radial direction; 0.45 gives a median
#: tilt of ~27°), across drivers (inter-individual variability of sulcal anatomy, e.g. Thompson et al. 1996).
SOURCE_SD_M = 0.007
ORIENTATION_SD = 0.45
#: Share of a pattern's largest absolute value that its reference channel must see, and tries to get there.
REF_MIN_SHARE, MAX_ORIENTATION_DRAWS = 0.5, 50
#: Sources stay inside the brain sphere (fraction of the head radius; MNE's brain shell is 0.90).
MAX_SOURCE_RADIUS = 0.85
N_BACKGROUND, BACKGROUND_RADIUS = 400, 0.75
#: Bad channels are drawn from the non-midline channels, so the midline sites plots and checks use stay good.
MIDLINE = ("Fpz", "Fz", "FCz", "Cz", "CPz", "Pz", "POz", "Oz")
#: Channels of temporal-muscle bursts with their relative weights.
TEMPORAL_EMG = {"FT7": 1.0, "T7": 1.0, "TP7": 1.0, "F7": 0.4, "C5": 0.4, "P7": 0.4,
                "FT8": 1.0, "T8": 1.0, "TP8": 1.0, "F8": 0.4, "C6": 0.4, "P8": 0.4}  # fmt: skip
#: Muscles that brace during a brake and the channels they reach (relative weights): temporalis, neck
#: (splenius, trapezius: inferior posterior sites) and frontalis. Muscle artefacts are broadband above ~20 Hz
#: and largest at temporal, frontal and neck-adjacent sites (Goncharova et al. 2003).
BRACING_EMG = {
    "temporal_l": {"FT7": 1.0, "T7": 1.0, "TP7": 0.8, "F7": 0.5, "C5": 0.4},
    "temporal_r": {"FT8": 1.0, "T8": 1.0, "TP8": 0.8, "F8": 0.5, "C6": 0.4},
    "neck_l": {"TP7": 0.6, "P7": 0.7, "PO7": 0.7, "O1": 0.6, "P5": 0.3},
    "neck_r": {"TP8": 0.6, "P8": 0.7, "PO8": 0.7, "O2": 0.6, "P6": 0.3},
    "frontal": {"Fp1": 0.8, "Fpz": 0.8, "Fp2": 0.8, "AF3": 0.5, "AF4": 0.5, "F7": 0.3, "F8": 0.3},
}


@dataclass(frozen=True)
class HeadModel:
    """One driver's head: a four-shell sphere, the cap as it sits on it, and the gains of the driver's dipoles.

    Attributes
    ----------
    center : ndarray, shape (3,)
        Sphere centre in head coordinates (m).
    radius_m : float
        Scalp radius (m), from the head circumference.
    sigmas : tuple of float
        Conductivities (S/m) of brain, CSF, skull and scalp.
    electrodes : ndarray, shape (60, 3)
        True electrode positions (m, head coordinates), order of :data:`~bci_brake.channels.EEG_60`; the files
        carry the standard positions, as a lab's would.
    sources : dict of str to ndarray, shape (3,)
        Position of each component's dipole (m, head coordinates).
    gains : dict of str to ndarray, shape (60, 3)
        Potential in V per A·m of each component's dipole for x, y, z moments.
    background_gain : ndarray, shape (60, 3 * N_BACKGROUND)
        Gains of the random background dipoles (V per A·m).
    placement : dict
        Cap shift (``cap_shift_mm``: anterior, right), rotation (``cap_yaw_deg``) and electrode jitter SD
        (``electrode_jitter_mm``) as drawn.
    """

    center: np.ndarray
    radius_m: float
    sigmas: tuple
    electrodes: np.ndarray
    sources: dict
    gains: dict
    background_gain: np.ndarray
    placement: dict


#: SD (Hz) of the mains frequency's slow wander around its nominal value.
MAINS_WANDER_HZ = 0.02
#: Time constant (s) of the P300's habituation over the session.
P300_HABITUATION_S = 900.0
#: Movement artefacts of a press relative to an emergency's, by press kind.
MOVEMENT_SCALE = {"lead_brake": 1.0, "lead_slow": 0.5, "voluntary_brake": 0.6}


@functools.lru_cache(maxsize=1)
def template_head() -> tuple[np.ndarray, float, np.ndarray]:
    """The sphere fitted to the standard 10-05 positions: centre (m, shape (3,)), radius (m) and the unit
    directions of the 60 electrodes from the centre (shape (60, 3))."""
    import mne

    info = mne.create_info(list(EEG_60), 100.0, "eeg")
    info.set_montage("standard_1005", verbose="error")
    radius, center, _ = mne.bem.fit_sphere_to_headshape(info, dig_kinds=("eeg",), units="m", verbose="error")
    pos = np.array([ch["loc"][:3] for ch in info["chs"]]) - center
    return center, float(radius), pos / np.linalg.norm(pos, axis=1, keepdims=True)


def _rotation(ap_rad: float, lr_rad: float, yaw_rad: float) -> np.ndarray:
    """Rotation (3, 3) that moves the vertex forward by `ap_rad`, to the right by `lr_rad`, then turns the
    cap about the vertical axis by `yaw_rad` (head coordinates: x right, y anterior, z up)."""
    ca, sa = np.cos(ap_rad), np.sin(ap_rad)
    cl, sl = np.cos(lr_rad), np.sin(lr_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    pitch = np.array([[1, 0, 0], [0, ca, sa], [0, -sa, ca]])  # +z towards +y
    roll = np.array([[cl, 0, sl], [0, 1, 0], [-sl, 0, cl]])  # +z towards +x
    yaw = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return yaw @ roll @ pitch


def draw_head(rng: np.random.Generator) -> HeadModel:
    """Draw one driver's anatomy and cap placement and forward-model the driver's dipoles with MNE.

    The template sphere (fitted to the standard positions) is scaled to the driver's head circumference; the
    cap is shifted and turned on it, each electrode jittered on the scalp; the component dipoles scatter by
    :data:`SOURCE_SD_M` around their (scaled) regions and :data:`N_BACKGROUND` background dipoles fill the
    brain. One :func:`mne.make_forward_solution` (about 0.15 s) gives every gain.
    """
    import mne

    center, template_radius, directions = template_head()
    mean, sd, (lo, hi) = HEAD_CIRCUMFERENCE_CM
    circumference_cm = float(np.clip(rng.normal(mean, sd), lo, hi))
    radius = circumference_cm / 100 / (2 * np.pi)
    scale = radius / template_radius
    skull_ratio = float(np.exp(rng.uniform(*np.log(SKULL_RATIO_RANGE))))
    brain_sigma = float(rng.uniform(*BRAIN_SIGMA_RANGE))
    sigmas = (brain_sigma, 1.79, brain_sigma / skull_ratio, float(rng.uniform(*SCALP_SIGMA_RANGE)))
    shift_mm = rng.normal(0, CAP_SHIFT_SD_MM)
    yaw_deg = float(rng.normal(0, CAP_YAW_SD_DEG))
    rot = _rotation(shift_mm[0] * 1e-3 / radius, shift_mm[1] * 1e-3 / radius, np.deg2rad(yaw_deg))
    el = directions @ rot.T + rng.normal(0, ELECTRODE_JITTER_SD_MM * 1e-3 / radius, directions.shape)
    electrodes = center + radius * el / np.linalg.norm(el, axis=1, keepdims=True)
    sources = {}
    for name, (pos, _) in COMPONENTS.items():
        rel = scale * np.asarray(pos) + rng.normal(0, SOURCE_SD_M, 3)
        r = np.linalg.norm(rel)
        sources[name] = center + rel * min(1.0, MAX_SOURCE_RADIUS * radius / r)
    direction = rng.normal(size=(N_BACKGROUND, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    bg = center + direction * BACKGROUND_RADIUS * radius * rng.uniform(0, 1, (N_BACKGROUND, 1)) ** (1 / 3)
    rr = np.vstack([*sources.values(), bg])
    info = mne.create_info(list(EEG_60), 100.0, "eeg")
    info.set_montage(mne.channels.make_dig_montage(dict(zip(EEG_60, electrodes)), coord_frame="head"),
                     verbose="error")  # fmt: skip
    # MNE's shell radii (brain 0.90, CSF 0.92, skull 0.97 of the scalp radius); CSF at 1.79 S/m (Baumann 1997).
    sphere = mne.make_sphere_model(r0=center, head_radius=radius, relative_radii=(0.90, 0.92, 0.97, 1.0),
                                   sigmas=sigmas, verbose="error")  # fmt: skip
    src = mne.setup_volume_source_space(
        pos=dict(rr=rr, nn=np.tile([0.0, 0.0, 1.0], (len(rr), 1))), sphere=sphere, mindist=0.0, verbose="error"
    )
    fwd = mne.make_forward_solution(info, trans=None, src=src, bem=sphere, meg=False, eeg=True, verbose="error")
    gain = fwd["sol"]["data"].reshape(len(EEG_60), len(rr), 3)
    gains = {name: gain[:, i] for i, name in enumerate(COMPONENTS)}
    placement = {"head_circumference_cm": circumference_cm, "cap_shift_mm": [round(float(v), 6) for v in shift_mm],
                 "cap_yaw_deg": yaw_deg, "electrode_jitter_mm": ELECTRODE_JITTER_SD_MM}  # fmt: skip
    return HeadModel(center, radius, sigmas, electrodes, sources, gains,
                     gain[:, len(COMPONENTS):].reshape(len(EEG_60), -1), placement)  # fmt: skip


@dataclass
class Physiology:
    """One subject's true physiological parameters (amplitudes in µV at each component's reference channel,
    latencies in s, frequencies in Hz, rates per minute)."""

    hard: bool
    head: HeadModel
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
    p300_habituation: float  # fraction of the P300 lost over a long session (time constant P300_HABITUATION_S)
    lapse_p: float  # probability that a stimulus meets an inattentive driver (small, late P300)
    motor_uv: float
    alpha_hz: float
    alpha_uv: float
    alpha_fatigue: float  # relative alpha amplitude increase per 30 min of driving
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
    bracing_uv: float  # RMS of the muscle burst of an emergency brake at weight-1 channels
    motion_uv: float  # peak of the slow cable/motion artefact of an emergency brake
    leg_tonic_uv: float
    leg_correction_uv: float  # tibialis burst of a 0.2 gas lift-off in 0.3 s
    leg_spike_per_min: float
    leg_mains: float  # mains pick-up of the leg electrodes relative to the EEG's
    bad_channels: dict  # channel -> "flat" | "noisy"
    background_weights: np.ndarray
    motion_weights: np.ndarray  # (60,) how strongly each electrode's cable moves with the body

    def truth(self) -> dict:
        """JSON-ready summary of the parameters (what ``truth.json`` stores per subject)."""
        skip = {"head", "patterns", "background_weights", "motion_weights"}
        out = {k: v for k, v in vars(self).items() if k not in skip}
        out["dipoles"] = {k: {kk: np.round(vv, 6).tolist() for kk, vv in d.items()} for k, d in self.dipoles.items()}
        head = self.head
        sigmas = dict(zip(("brain", "csf", "skull", "scalp"), np.round(head.sigmas, 6).tolist()))
        out.update(head_radius_m=head.radius_m, head_center_m=np.round(head.center, 6).tolist(),
                   conductivities_s_per_m=sigmas, electrodes_m=np.round(head.electrodes, 6).tolist(),
                   **head.placement)  # fmt: skip
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in out.items()}


def draw_physiology(rng: np.random.Generator, hard: bool) -> Physiology:
    """Draw one subject's physiology; a `hard` subject has smaller ERPs and more noise and blinks.

    The head (anatomy, cap placement, source positions) comes first from `rng` (:func:`draw_head`); each
    component's orientation tilts from the radial direction by :data:`ORIENTATION_SD` per tangential axis.
    """
    head = draw_head(rng)
    patterns, dipoles = {}, {}
    for name, (_, ref) in COMPONENTS.items():
        pos = head.sources[name]
        radial = (pos - head.center) / np.linalg.norm(pos - head.center)
        # Amplitudes are given at the reference channel: an orientation that puts it near the pattern's zero
        # line would make them meaningless, so tilts are redrawn until it sees at least REF_MIN_SHARE of the
        # pattern's largest value (the radial orientation after MAX_ORIENTATION_DRAWS tries).
        for _ in range(MAX_ORIENTATION_DRAWS):
            ori = radial + rng.normal(0, ORIENTATION_SD, 3)
            g = head.gains[name] @ (ori / np.linalg.norm(ori))  # V per A·m
            if abs(g[EEG_60.index(ref)]) >= REF_MIN_SHARE * np.abs(g).max():
                break
        else:
            ori, g = radial, head.gains[name] @ radial
        ori = ori / np.linalg.norm(ori)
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
        head=head,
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
        p300_habituation=float(rng.uniform(0.15, 0.35)),
        lapse_p=float(rng.uniform(0.02, 0.08)),
        motor_uv=float(erp * rng.uniform(2.5, 5.0)),
        alpha_hz=alpha_hz,
        alpha_uv=float(rng.uniform(4.0, 10.0)),
        alpha_fatigue=float(rng.uniform(0.1, 0.4)),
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
        bracing_uv=float(rng.uniform(3.0, 8.0)),
        motion_uv=float(rng.uniform(3.0, 12.0)),
        leg_tonic_uv=float(rng.uniform(2.0, 5.0)),
        leg_correction_uv=float(rng.uniform(10.0, 25.0)),
        leg_spike_per_min=float(rng.uniform(0.2, 1.0)),
        leg_mains=float(rng.uniform(0.5, 3.0)),
        bad_channels=bad,
        background_weights=rng.gamma(2.0, 0.5, 3 * N_BACKGROUND),
        motion_weights=rng.uniform(0, 1, len(EEG_60)) ** 2,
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
    lapse : ndarray of bool, shape (n_stimuli,)
        Stimuli that met an inattentive driver (small, late P300).
    """

    eeg: np.ndarray
    veog: np.ndarray
    heog: np.ndarray
    emg: np.ndarray
    snr: float
    p300_latency_s: np.ndarray
    p300_uv: np.ndarray
    lapse: np.ndarray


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
    mixing = np.column_stack([*(phys.patterns[name] for name in names), *_eye_patterns(phys.head)])
    eeg = _background(phys, n, sfreq, rng)
    pz = EEG_60.index("Pz")
    rhythm_pz = sum(phys.patterns[name][pz] * course for name, course in rhythms.items())
    snr = phys.p300_uv / float(np.std(eeg[pz] + rhythm_pz))
    brain = eeg[[EEG_60.index("Fpz"), EEG_60.index("F7"), EEG_60.index("F8")]].copy()
    eeg += mixing @ np.vstack([sources, blink, saccade])
    eeg += _drifts(n, sfreq, rng)
    _muscle(phys, eeg, scen.duration_s, sfreq, rng)
    _movement(phys, scen.presses, eeg, sfreq, rng)
    mains = _mains(phys, n, sfreq, line_freq, len(EEG_60) + 3, rng)
    eeg += mains[: len(EEG_60)]
    _bad_channels(phys, eeg, mains[0], rng)
    veog = blink + 0.15 * saccade + 0.3 * brain[0] + mains[-3] + rng.normal(0, 2.0, n)
    heog = saccade + 0.05 * blink + 0.2 * (brain[2] - brain[1]) + mains[-2] + rng.normal(0, 2.0, n)
    emg = _leg_emg(phys, scen, n, sfreq, rng) + phys.leg_mains * mains[-1]
    return Signals(eeg * 1e-6, veog * 1e-6, heog * 1e-6, emg * 1e-6, snr, *p300)


def _evoked(phys: Physiology, scen: Scenario, sfreq: float, out: dict,
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Add the event-related components (µV at their reference channels) into the source rows of `out`.

    Returns the single-trial P300 latencies (s), amplitudes (µV at Pz) and lapses (bool), each shape
    (n_stimuli,), in the order of ``scen.stimuli()``.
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
          rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The centro-parietal positivity.

    Latency follows half the RT's deviation from the subject's median (slower decisions, later P300: Kutas et
    al. 1977) plus 30 ms of trial jitter; for lead_slow it is later, more variable and scaled by
    p300_slow_factor. Amplitude varies log-normally from trial to trial (σ 0.4) and habituates over the
    session (Ravden & Polich 1998): ``1 − h·(1 − exp(−t / P300_HABITUATION_S))``. A lapse (probability
    ``lapse_p``) leaves a P300 of 10–40 % amplitude, 100–250 ms late.
    """
    stim = scen.stimuli()
    n = len(stim)
    slow = np.array([t.kind == "lead_slow" for t in stim], dtype=bool)
    rt = np.array([t.rt_s if t.kind == "lead_brake" else scen.rt_median_s for t in stim], dtype=float)
    lat = phys.p300_latency_s + 0.5 * (rt - scen.rt_median_s) + rng.normal(0, 0.03, n)
    lat = np.where(slow, phys.p300_latency_s + 0.08 + rng.normal(0, 0.04, n), lat)
    habituation = 1 - phys.p300_habituation * (1 - np.exp(-onsets / P300_HABITUATION_S))
    amp = phys.p300_uv * rng.lognormal(0, 0.4, n) * habituation * np.where(slow, phys.p300_slow_factor, 1.0)
    lapse = rng.random(n) < phys.lapse_p
    amp = np.where(lapse, amp * rng.uniform(0.1, 0.4, n), amp)
    lat = np.where(lapse, lat + rng.uniform(0.1, 0.25, n), lat)
    a, mu, sd = _col(amp), _col(lat), phys.p300_width_s
    add_events(out, sfreq, onsets, 0.0, 1.2, lambda tau: a * _gauss(tau, mu, sd))
    return lat, amp, lapse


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
    gain = phys.head.background_gain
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
    # Alpha grows with time on task (driver fatigue: Lal & Craig 2002; Borghini et al. 2014).
    fatigue = 1 + phys.alpha_fatigue * np.arange(n) / (sfreq * 1800.0)
    alpha = phys.alpha_uv * _narrowband(rng, 2, n, sfreq, phys.alpha_hz) * (alpha_gain * fatigue)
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


def _movement(phys: Physiology, presses: list, eeg: np.ndarray, sfreq: float, rng: np.random.Generator) -> None:
    """Add the EEG artefacts of the braking movement from each press's EMG onset, in place (µV).

    Bracing: the muscles of :data:`BRACING_EMG` fire broadband (20 Hz to 0.45·sfreq) 0–50 ms after the leg,
    for 0.3–1 s, each group at its own strength (``bracing_uv`` RMS at weight 1 for an emergency, scaled by
    :data:`MOVEMENT_SCALE`, log-normal σ 0.4 per press and group). Motion: the body and the cables move, a
    damped 1–3 Hz wave (``motion_uv`` peak, log-normal σ 0.4, random sign) that each electrode picks up by its
    ``motion_weights`` (walking and movement studies: Gwin et al. 2010; Kline et al. 2015).
    """
    if not presses:
        return
    n, n_p = eeg.shape[1], len(presses)
    onsets = [p.emg_onset_s for p in presses]
    scale = _col([MOVEMENT_SCALE[p.kind] for p in presses])
    delay, dur = _col(rng.uniform(0.0, 0.05, n_p)), _col(rng.uniform(0.3, 1.0, n_p))
    groups = list(BRACING_EMG)
    env = np.zeros((len(groups), n))
    for g in range(len(groups)):
        a = phys.bracing_uv * scale * _col(rng.lognormal(0, 0.4, n_p))
        add_events(env[g], sfreq, onsets, 0.0, 1.2,
                   lambda tau: a * _window(tau, delay, delay + 0.03, delay + dur - 0.1, delay + dur))
    noise = _highband(rng, len(groups), n, sfreq) * env
    weights = np.zeros((len(EEG_60), len(groups)))
    for g, name in enumerate(groups):
        for ch, w in BRACING_EMG[name].items():
            weights[EEG_60.index(ch), g] = w
    eeg += weights @ noise
    amp = phys.motion_uv * scale * _col(rng.lognormal(0, 0.4, n_p) * rng.choice([-1, 1], n_p))
    f, decay = _col(rng.uniform(1.0, 3.0, n_p)), _col(rng.uniform(0.3, 0.8, n_p))
    lag = _col(rng.uniform(0.05, 0.2, n_p))
    course = np.zeros(n)

    def wave(tau):
        x = np.clip(tau - lag, 0, None)
        return amp * np.sin(2 * np.pi * f * x) * np.exp(-x / decay)

    add_events(course, sfreq, onsets, 0.0, 3.0, wave)
    eeg += phys.motion_weights[:, None] * course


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


def _leg_emg(phys: Physiology, scen: Scenario, n: int, sfreq: float, rng: np.random.Generator) -> np.ndarray:
    """Right tibialis anterior EMG (µV), shape (n,), as in a car (Haufe et al. 2011 record it there).

    The tibialis lifts the foot: off the gas for every throttle lift in ``scen.gas_lifts`` (small corrections
    while following, coasting before self-paced brakes, easing for slow-downs: ``leg_correction_uv`` ×
    sqrt(depth / lift time), log-normal σ 0.3) and towards the brake at each press's EMG onset (40–80 µV ×
    the press's gain, to release). Tonic activity of the foot resting on the pedal (``leg_tonic_uv``, waxing
    and waning over seconds) and electrode-motion spikes (``leg_spike_per_min``, 30–150 µV, ~10 ms) come on
    top; mains pick-up is added by the caller.
    """
    slow = shaped_noise(rng, 1, n, sfreq, lambda f: np.exp(-0.5 * (f / 0.2) ** 2))[0]
    env = phys.leg_tonic_uv * np.exp(0.3 * slow)
    presses = scen.presses
    amp = _col([p.emg_gain for p in presses]) * _col(rng.uniform(40, 80, len(presses)))
    hold = _col([p.t_release + 0.1 - p.emg_onset_s for p in presses])
    add_events(env, sfreq, [p.emg_onset_s for p in presses], 0.0, 4.0,
               lambda tau: amp * _window(tau, 0.0, 0.02, hold, hold + 0.1))
    lifts = scen.gas_lifts
    if len(lifts):
        depth, lift_s = _col(lifts[:, 1]), _col(lifts[:, 2])
        a = phys.leg_correction_uv * np.sqrt(depth / lift_s) * _col(rng.lognormal(0, 0.3, len(lifts)))
        add_events(env, sfreq, lifts[:, 0], 0.0, 1.2, lambda tau: a * _window(tau, 0.0, 0.03, lift_s, lift_s + 0.1))
    emg = env * _highband(rng, 1, n, sfreq)[0]
    onsets = _poisson_onsets(rng, phys.leg_spike_per_min, scen.duration_s)
    size = _col(rng.choice([-1, 1], len(onsets)) * rng.uniform(30, 150, len(onsets)))
    add_events(emg, sfreq, onsets, 0.0, 0.1, lambda tau: size * (tau / 0.01) * np.exp(1 - tau / 0.01))
    return emg
