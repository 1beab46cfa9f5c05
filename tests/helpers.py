"""Test factories (plain functions; the fixtures built from them are in ``tests/conftest.py``): synthetic
recordings with and without a leg EMG channel, a labelled synthetic ERP window set, all without a simulator run,
and a live uvicorn on loopback."""

from __future__ import annotations

import contextlib
import io
import logging
import socket
import threading
import time

import numpy as np
import pandas as pd

from bci_brake.channels import EEG_60
from bci_brake.recording import Recording
from bci_brake.windows import WindowSet, WindowSpec


def make_recording(
    duration_s: float = 120.0,
    sfreq: float = 200.0,
    stim_every_s: float = 10.0,
    rt_s: float = 0.7,
    n_channels: int = 60,
    seed: int = 0,
    subject: str = "01",
    erp_uv: float = 0.0,
) -> Recording:
    """A recording with Gaussian EEG, a lead_brake every `stim_every_s` answered `rt_s` later, one lead_slow
    and one voluntary brake; optionally a P300-like bump of `erp_uv` µV 0.3–0.5 s after each emergency."""
    import mne

    rng = np.random.default_rng(seed)
    n = int(duration_s * sfreq)
    names = list(EEG_60[:n_channels])
    eeg = rng.normal(size=(n_channels, n)) * 10e-6
    pedal = np.zeros(n)
    rows = []
    stims = np.arange(stim_every_s, duration_s - 5, stim_every_s)
    for t in stims:
        press = t + rt_s
        rows += [(t, 0.0, "lead_brake"), (press, 0.0, "brake_onset")]
        pedal[int(press * sfreq) : int((press + 1.0) * sfreq)] = 1.0
        if erp_uv:
            i0, i1 = int((t + 0.3) * sfreq), int((t + 0.5) * sfreq)
            eeg[:, i0:i1] += erp_uv * 1e-6 * np.hanning(i1 - i0)
    if stims.size:
        mid = stims[len(stims) // 2] + stim_every_s / 2
        rows += [(mid - 2.0, 0.0, "lead_slow"), (mid + 2.5, 0.0, "voluntary_brake"), (mid + 2.5, 0.0, "brake_onset")]
        pedal[int((mid + 2.5) * sfreq) : int((mid + 3.5) * sfreq)] = 1.0
    info = mne.create_info(names + ["brake"], sfreq, ["eeg"] * n_channels + ["misc"])
    raw = mne.io.RawArray(np.vstack([eeg, pedal]), info, verbose="error")
    events = pd.DataFrame(rows, columns=["onset", "duration", "trial_type"]).sort_values("onset")
    return Recording(raw=raw, events=events.reset_index(drop=True), subject=subject, source="synthetic")


# -- live server ------------------------------------------------------------------------------------------------
#: Seconds from the EMG onset to the pedal press in the synthetic recordings.
EMG_LEAD_S = 0.1


def make_emg_recording(seed: int, subject: str, duration_s: float = 150.0, emg: bool = True):
    """:func:`make_recording` (8 µV ERP) plus an ``EMG`` channel: 3 µV broadband noise and a
    60 µV burst from :data:`EMG_LEAD_S` before each press for 0.8 s, with ``emg_onset`` events; `emg=False`
    leaves the channel out."""
    import mne

    rec = make_recording(duration_s=duration_s, seed=seed, subject=subject, erp_uv=8.0)
    if not emg:
        return rec
    sfreq = rec.sfreq
    rng = np.random.default_rng(100 + seed)
    n = rec.raw.n_times
    x = rng.normal(size=n) * 3e-6
    presses = rec.events_of("brake_onset")
    for press in presses:
        i0, i1 = int((press - EMG_LEAD_S) * sfreq), int((press - EMG_LEAD_S + 0.8) * sfreq)
        x[i0:i1] += rng.normal(size=i1 - i0) * 60e-6
    info = mne.create_info(["EMG"], sfreq, ["emg"])
    raw = rec.raw.copy().add_channels([mne.io.RawArray(x[None], info, verbose="error")], force_update_info=True)
    onsets = pd.DataFrame({"onset": presses - EMG_LEAD_S, "duration": 0.0, "trial_type": "emg_onset"})
    events = pd.concat([rec.events, onsets]).sort_values("onset", kind="stable").reset_index(drop=True)
    return Recording(raw=raw, events=events, subject=subject, source="synthetic")


# -- labelled windows --------------------------------------------------------------------------------------------
# A small synthetic ERP cohort as a WindowSet: a P300-like centro-parietal positivity in target windows, built
# directly as raw windows (volts, 200 Hz, 1 s = 0.4 s context + 0.6 s classified), so pipeline tests need no
# simulator run. Each subject has its own ERP amplitude and latency and its own channel gains (a different point
# on the SPD manifold, what re-centering corrects); background noise is spatially mixed AR(1) noise.
ERP_CHANNELS = ["Fz", "F3", "F4", "FC1", "FC2", "FCz", "C3", "Cz", "C4", "CP1", "CPz", "CP2",
            "P3", "P1", "Pz", "P2", "P4", "POz", "O1", "O2"]  # fmt: skip
#: Relative ERP amplitude per channel: positive centro-parietal, weakly negative frontal (survives the CAR).
ERP_PATTERN = {"Pz": 1.0, "P1": 0.85, "P2": 0.85, "CPz": 0.8, "POz": 0.7, "CP1": 0.65, "CP2": 0.65, "P3": 0.5,
           "P4": 0.5, "Cz": 0.4, "Fz": -0.3, "F3": -0.25, "F4": -0.25}  # fmt: skip


def erp_windowset(n_subjects: int = 4, n_targets: int = 40, n_nontargets: int = 120, amplitude_uv: float = 12.0,
                  noise_uv: float = 8.0, sfreq: float = 200.0, seed: int = 0) -> WindowSet:
    """Windows of `n_subjects` subjects, each with `n_targets` targets among `n_nontargets` non-targets.

    Windows of a subject are 2 s apart in time (no two share a sample) in random class order.
    """
    rng = np.random.default_rng(seed)
    spec = WindowSpec()
    n_times = spec.n_times(sfreq)
    n_ch = len(ERP_CHANNELS)
    pattern = np.array([ERP_PATTERN.get(c, 0.0) for c in ERP_CHANNELS])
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
        ch_names=list(ERP_CHANNELS), sfreq=sfreq, spec=spec, simulated=True,
    )


def quick_cnn_config(name: str) -> dict:
    """A shipped CNN pipeline's configuration with a two-epoch budget and two inner folds, for bundle tests."""
    from bci_brake.pipelines.config import load_pipeline_config

    config = load_pipeline_config(name)
    config["training"].update(max_epochs=2, patience=2, batch_size=32)
    config["inner_cv"]["n_splits"] = 2
    return config


# -- servers -----------------------------------------------------------------------------------------------------
def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveServer:
    """uvicorn serving `app` on 127.0.0.1 in a background thread, with every log record kept in :attr:`logs`.

    Parameters
    ----------
    app : ASGI app
    **config
        uvicorn.Config options (default ``log_level="warning"``, lifespan on).
    """

    _LOGGERS = ("uvicorn", "uvicorn.error", "uvicorn.access", "bci_brake.api")

    def __init__(self, app, **config):
        import uvicorn

        self.app = app
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}"
        self.logs = io.StringIO()
        self._handler = logging.StreamHandler(self.logs)
        self._handler.setFormatter(logging.Formatter("%(name)s %(levelname)s %(message)s"))
        options = dict(host="127.0.0.1", port=self.port, log_level="warning", lifespan="on")
        options.update(config)
        self.server = uvicorn.Server(uvicorn.Config(app, **options))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> LiveServer:
        for name in self._LOGGERS:
            logging.getLogger(name).addHandler(self._handler)
        self.thread.start()
        deadline = time.monotonic() + 60
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        return self

    def get_openapi(self) -> dict:
        import httpx

        return httpx.get(f"{self.url}/openapi.json", timeout=10).json()

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(30)
        for name in self._LOGGERS:
            logging.getLogger(name).removeHandler(self._handler)


@contextlib.contextmanager
def live_server(app, **config):
    """``with live_server(app) as server:`` — :class:`LiveServer` as a context manager."""
    with LiveServer(app, **config) as server:
        yield server
