"""``bci-brake serve``: refusal of unsafe hosts, and a real multi-worker server from the command line."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from api.security import is_loopback
from bci_brake.cli import main
from tests.helpers import free_port


def _wait_until_ready(url: str, proc: subprocess.Popen, log: Path, timeout_s: float = 120.0) -> None:
    """Poll ``/readyz`` of a ``bci-brake serve`` child until it answers 200; fail with its log if it exits or
    does not get there in `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if httpx.get(f"{url}/readyz", timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            pass
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < deadline, log.read_text()
        time.sleep(0.2)


@contextlib.contextmanager
def _serving(registry_dir: Path, tmp_path: Path, *flags: str):
    """``bci-brake serve`` of `registry_dir` on a free loopback port, ready; yields (process, URL, log file) and
    stops it after (when it still runs)."""
    port = free_port()
    log = tmp_path / "serve.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "bci_brake", "serve", "--registry", str(registry_dir),
                                 "--port", str(port), *flags], stdout=out, stderr=subprocess.STDOUT,
                                env=dict(os.environ, PYTHONPATH=str(Path.cwd())))  # fmt: skip
    try:
        _wait_until_ready(f"http://127.0.0.1:{port}", proc, log)
        yield proc, f"http://127.0.0.1:{port}", log
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(30)


@pytest.mark.parametrize(("host", "loopback"), [
    ("127.0.0.1", True), ("127.5.0.1", True), ("localhost", True), ("::1", True), ("[::1]", True),
    ("LOCALHOST", True),  # was refused without a key, and create_app(host="LOCALHOST") installed no Host check
    ("0.0.0.0", False), ("192.168.1.10", False), ("example.org", False), ("::", False),
])
def test_is_loopback(host, loopback):
    assert is_loopback(host) is loopback


def test_non_loopback_host_without_key_is_refused(capsys, monkeypatch):
    monkeypatch.delenv("BCI_BRAKE_API_KEY", raising=False)
    with pytest.raises(SystemExit) as exited:
        main(["serve", "--host", "0.0.0.0", "--registry", "nowhere"])
    assert exited.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("error: --host: expected a loopback address")


def test_a_port_in_use_is_one_line(capsys, tmp_path):
    import socket

    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        with pytest.raises(SystemExit) as exited:
            main(["serve", "--registry", str(tmp_path), "--port", str(port)])
    assert exited.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: --port: expected a free port on 127.0.0.1, got {port} (Address already in use)"


def test_a_host_of_another_machine_is_one_line_about_the_host(capsys, tmp_path, monkeypatch):
    import errno

    host = "192.0.2.1"  # TEST-NET-1 (RFC 5737): no interface of this machine has it
    if _binds(host):
        pytest.skip(f"this machine can bind {host}")
    monkeypatch.setenv("BCI_BRAKE_API_KEY", "abc")
    with pytest.raises(SystemExit) as exited:
        main(["serve", "--registry", str(tmp_path), "--host", host, "--port", "8123"])
    assert exited.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: --host: expected an address of this machine, got {host} ({os.strerror(errno.EADDRNOTAVAIL)})"


def _binds(host: str) -> bool:
    import socket

    with socket.socket() as s:
        try:
            s.bind((host, 0))
        except OSError:
            return False
    return True


def test_help_lists_the_options(capsys):
    main(["serve", "--help"])
    out = capsys.readouterr().out
    for option in ("--registry", "--host", "--port", "--api-key", "--workers", "--insecure", "--max-body-mb",
                   "--no-access-log"):
        assert option in out


@pytest.mark.slow
@pytest.mark.integration
def test_serve_runs_workers_with_the_key_from_the_environment(registry_dir, bundle, windows, tmp_path):
    from bci_brake.client import BrakeClient, BrakeClientError

    port = free_port()
    env = dict(os.environ, BCI_BRAKE_API_KEY="env-key", PYTHONPATH=str(Path.cwd()))
    log = tmp_path / "serve.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "bci_brake", "serve", "--registry", str(registry_dir), "--host", "0.0.0.0",
             "--port", str(port), "--workers", "2", "--max-body-mb", "1"],
            stdout=out, stderr=subprocess.STDOUT, env=env,
        )
    try:
        url = f"http://127.0.0.1:{port}"
        _wait_until_ready(url, proc, log)
        assert httpx.get(f"{url}/v1/models").status_code == 401
        with BrakeClient(f"{url}/v1/models/riemann", api_key="env-key") as c:
            np.testing.assert_array_equal(c.score(windows, sfreq=200).p_brake, bundle.predict_proba(windows))
            with pytest.raises(BrakeClientError) as err:  # --max-body-mb 1
                c._request("POST", "/v1/models/riemann/score", content=b"x" * (2 << 20),
                           headers={"content-type": "application/x-npy"}, params={"sfreq": 200})
            assert err.value.status == 413
        assert "server" not in httpx.get(f"{url}/healthz").headers  # no server banner
    finally:
        proc.terminate()
        proc.wait(30)
    assert "env-key" not in log.read_text()


@pytest.mark.integration
@pytest.mark.parametrize("flag", ["--access-log", "--no-access-log"])
def test_access_log_can_be_switched_off(registry_dir, tmp_path, flag):
    with _serving(registry_dir, tmp_path, flag) as (_, url, log):
        for _ in range(3):
            assert httpx.get(f"{url}/readyz", timeout=10).status_code == 200
    assert ("GET /readyz" in log.read_text()) is (flag == "--access-log")


@pytest.mark.integration
def test_sigterm_stops_the_server_by_the_signal(registry_dir, tmp_path):
    """uvicorn shuts down on SIGTERM and raises it again: the process ends by the signal, as supervisors expect,
    not with the CLI's status 143 of a command it interrupted."""
    import signal

    with _serving(registry_dir, tmp_path) as (proc, _, log):
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == -signal.SIGTERM, log.read_text()
    assert "Application shutdown complete" in log.read_text() and "terminated" not in log.read_text()
