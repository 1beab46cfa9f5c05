"""A small synthetic ERP cohort as a WindowSet: a P300-like centro-parietal positivity in target windows.

Built directly as raw windows (volts, 200 Hz, 1 s = 0.4 s context + 0.6 s classified), so pipeline tests need no
simulator run. Each subject has its own ERP amplitude and latency and its own channel gains (a different point on
the SPD manifold, what re-centering corrects); background noise is spatially mixed AR(1) noise.
"""

from __future__ import annotations

import numpy as np

from bci_brake.windows import WindowSet, WindowSpec

CHANNELS = ["Fz", "F3", "F4", "FC1", "FC2", "FCz", "C3", "Cz", "C4", "CP1", "CPz", "CP2",
            "P3", "P1", "Pz", "P2", "P4", "POz", "O1", "O2"]  # fmt: skip
#: Relative ERP amplitude per channel: positive centro-parietal, weakly negative frontal (survives the CAR).
PATTERN = {"Pz": 1.0, "P1": 0.85, "P2": 0.85, "CPz": 0.8, "POz": 0.7, "CP1": 0.65, "CP2": 0.65, "P3": 0.5,
           "P4": 0.5, "Cz": 0.4, "Fz": -0.3, "F3": -0.25, "F4": -0.25}  # fmt: skip


def erp_windowset(n_subjects: int = 4, n_targets: int = 40, n_nontargets: int = 120, amplitude_uv: float = 12.0,
                  noise_uv: float = 8.0, sfreq: float = 200.0, seed: int = 0) -> WindowSet:
    """Windows of `n_subjects` subjects, each with `n_targets` targets among `n_nontargets` non-targets.

    Windows of a subject are 2 s apart in time (no two share a sample) in random class order.
    """
    rng = np.random.default_rng(seed)
    spec = WindowSpec()
    n_times = spec.n_times(sfreq)
    n_ch = len(CHANNELS)
    pattern = np.array([PATTERN.get(c, 0.0) for c in CHANNELS])
    t_axis = np.arange(n_times) / sfreq
    mixing = np.eye(n_ch) + 0.3 * rng.normal(size=(n_ch, n_ch)) / np.sqrt(n_ch)
    X_parts, y_parts, t_parts, s_parts = [], [], [], []
    for k in range(n_subjects):
        n = n_targets + n_nontargets
        y = rng.permutation(np.r_[np.ones(n_targets, int), np.zeros(n_nontargets, int)])
        gains = np.exp(rng.normal(0, 0.3, n_ch))  # per-subject impedances / head geometry
        amp = amplitude_uv * rng.uniform(0.8, 1.2)
        latency = rng.uniform(0.78, 0.86)  # peak (s into the 1 s raw window), ~0.3-0.4 s after the stimulus
        white = rng.normal(size=(n, n_ch, n_times))
        noise = np.empty_like(white)
        noise[..., 0] = white[..., 0]
        for i in range(1, n_times):  # AR(1): low-frequency dominated background like EEG
            noise[..., i] = 0.9 * noise[..., i - 1] + np.sqrt(1 - 0.81) * white[..., i]
        X = noise_uv * np.einsum("ij,njt->nit", mixing, noise)
        for i in np.flatnonzero(y == 1):
            peak = latency + rng.normal(0, 0.015)
            bump = np.exp(-0.5 * ((t_axis - peak) / 0.05) ** 2)
            X[i] += amp * rng.lognormal(0, 0.2) * pattern[:, None] * bump[None, :]
        X *= gains[None, :, None]
        X_parts.append((X * 1e-6).astype(np.float32))
        y_parts.append(y)
        t_parts.append(5.0 + 2.0 * np.arange(n))
        s_parts.append(np.full(n, f"{k + 1:02d}", dtype=object))
    return WindowSet(
        X=np.concatenate(X_parts), y=np.concatenate(y_parts), t=np.concatenate(t_parts),
        subject=np.concatenate(s_parts), session=np.full(sum(map(len, y_parts)), "", dtype=object),
        ch_names=list(CHANNELS), sfreq=sfreq, spec=spec, simulated=True,
    )
