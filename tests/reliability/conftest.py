"""Fixtures of the reliability suite: one small trained bundle, registries built from it (good, empty, corrupt,
tampered), raw windows, a live uvicorn with captured logs, and the CLI run in-process.

Everything is trained on synthetic recordings (:func:`tests.helpers.make_recording`), not on the simulator, so
the suite's fixtures cost a few seconds; the fault tests that need the simulated cohort use ``sim_dataset``.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import free_port
from tests.helpers import live_server as _live_server

#: API key of the keyed apps; tests assert it never appears in logs or bodies.
SECRET = "rel-7f3a9c2e-secret-key"


@pytest.fixture(scope="session")
def rel_registry(tmp_path_factory, synthetic_riemann):
    """A registry with ``riemann@1`` and ``backup@1`` (the same riemann-xdawn-ts weights under two names)."""
    from bci_brake.bundle import save_to_registry

    root = tmp_path_factory.mktemp("rel_registry") / "registry"
    save_to_registry(synthetic_riemann, root, "riemann")
    save_to_registry(synthetic_riemann, root, "backup")
    return root


@pytest.fixture(scope="session")
def rel_bundle(rel_registry):
    """The bundle served as ``riemann@1``, loaded from its directory."""
    from bci_brake.bundle import load_model

    return load_model(rel_registry / "riemann" / "1")


@pytest.fixture(scope="session")
def raw_windows(synthetic_windowset) -> np.ndarray:
    """Four raw windows, float64 volts, shape (4, 60, 200), the bundle's channel order."""
    return synthetic_windowset.X[:4].astype(np.float64)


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
def live_server(app, **config):
    """A live uvicorn (:class:`tests.helpers.LiveServer`) logging at INFO with access logs, so tests can read
    every record the service writes."""
    return _live_server(app, **{"log_level": "info", "access_log": True, **config})


__all__ = ["SECRET", "CliResult", "files_under", "flip_byte", "free_port", "live_server"]
