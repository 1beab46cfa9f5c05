"""Fixtures of the reliability suite: one small trained bundle, registries built from it (good, empty, corrupt,
tampered), raw windows, a live uvicorn with captured logs, and the CLI run in-process.

Everything is trained on synthetic recordings (:func:`tests.helpers.make_recording`), not on the simulator, so
the suite's fixtures cost a few seconds; the fault tests that need the simulated cohort use ``sim_dataset``.
"""

from __future__ import annotations

import contextlib
import io
import logging
import shutil
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import make_recording

#: API key of the keyed apps; tests assert it never appears in logs or bodies.
SECRET = "rel-7f3a9c2e-secret-key"


@pytest.fixture(scope="session")
def rel_recordings():
    """Two synthetic subjects (150 s, 60 channels at 200 Hz, an 8 µV ERP after each emergency)."""
    return [make_recording(duration_s=150, seed=s, subject=f"0{s + 1}", erp_uv=8.0) for s in range(2)]


@pytest.fixture(scope="session")
def rel_windowset(rel_recordings):
    import bci_brake as bb

    return bb.extract_windows(rel_recordings, bb.WindowSpec())


@pytest.fixture(scope="session")
def rel_registry(tmp_path_factory, rel_windowset):
    """A registry with ``riemann@1`` and ``backup@1`` (the same riemann-xdawn-ts weights under two names)."""
    import bci_brake as bb
    from bci_brake.bundle import save_to_registry

    root = tmp_path_factory.mktemp("rel_registry") / "registry"
    bundle = bb.train(rel_windowset, pipeline="riemann-xdawn-ts", random_state=0, progress=False)
    save_to_registry(bundle, root, "riemann")
    save_to_registry(bundle, root, "backup")
    return root


@pytest.fixture(scope="session")
def rel_bundle(rel_registry):
    """The bundle served as ``riemann@1``, loaded from its directory."""
    from bci_brake.bundle import load_model

    return load_model(rel_registry / "riemann" / "1")


@pytest.fixture(scope="session")
def raw_windows(rel_windowset) -> np.ndarray:
    """Four raw windows, float64 volts, shape (4, 60, 200), the bundle's channel order."""
    return rel_windowset.X[:4].astype(np.float64)


@pytest.fixture
def registry_copy(tmp_path, rel_registry):
    """A fresh copy of :func:`rel_registry` a test may damage."""
    root = tmp_path / "registry"
    shutil.copytree(rel_registry, root)
    return root


def flip_byte(path: Path, at: float = 0.5) -> None:
    """Invert one byte of `path` (at the fraction `at` of its length), keeping its size."""
    data = bytearray(path.read_bytes())
    data[int(len(data) * at)] ^= 0xFF
    path.write_bytes(bytes(data))


def files_under(root: Path) -> dict[str, bytes]:
    """Relative path → content of every file below `root` (for "nothing half-written" checks)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# -- CLI --------------------------------------------------------------------------------------------------------
@dataclass
class CliResult:
    code: int
    stdout: str
    stderr: str

    @property
    def error_lines(self) -> list[str]:
        """Non-empty stderr lines that are not progress bars (tqdm draws with carriage returns)."""
        return [ln for ln in self.stderr.replace("\r", "\n").splitlines() if ln.strip() and "it/s" not in ln
                and "%|" not in ln]


@pytest.fixture
def cli(capsys, monkeypatch, tmp_path):
    """Run ``bci-brake ARGS`` in-process through the console-script entry point, from `tmp_path`."""
    from bci_brake.cli import main

    monkeypatch.chdir(tmp_path)

    def run(*args: str) -> CliResult:
        capsys.readouterr()
        try:
            main([str(a) for a in args])
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        out = capsys.readouterr()
        return CliResult(code, out.out, out.err)

    return run


# -- live server ------------------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveServer:
    """uvicorn serving `app` on 127.0.0.1 in a background thread, with every log record kept in :attr:`logs`."""

    def __init__(self, app, **config):
        import uvicorn

        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}"
        self.logs = io.StringIO()
        self._handler = logging.StreamHandler(self.logs)
        self._handler.setFormatter(logging.Formatter("%(name)s %(levelname)s %(message)s"))
        options = dict(host="127.0.0.1", port=self.port, log_level="info", lifespan="on", access_log=True)
        options.update(config)
        self.server = uvicorn.Server(uvicorn.Config(app, **options))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> LiveServer:
        for name in ("uvicorn", "uvicorn.error", "uvicorn.access", "bci_brake.api"):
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
        for name in ("uvicorn", "uvicorn.error", "uvicorn.access", "bci_brake.api"):
            logging.getLogger(name).removeHandler(self._handler)


@contextlib.contextmanager
def live_server(app, **config):
    with LiveServer(app, **config) as server:
        yield server
