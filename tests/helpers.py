"""Test factories: small synthetic recordings that need no simulator run, and a live uvicorn on loopback."""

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
