"""Faults a lab or a cluster meets: processes killed mid-run, tampered weights, clients that vanish, stop reading
or trickle their bodies, and disks that are full. Each test names what must survive.

Covered elsewhere: SIGKILL of ``bci-brake label`` then rerun → byte-identical labels
(``tests/test_labeling.py::test_cli_sigkill_then_rerun_gives_the_uninterrupted_file``); an evaluation interrupted
by a failing fold resumes to the uninterrupted result (``tests/evaluation/test_evaluate.py``).
"""

from __future__ import annotations

import contextlib
import errno
import gc
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import weakref
from pathlib import Path

import httpx
import numpy as np
import orjson
import pandas as pd
import pytest

from .conftest import files_under, flip_byte, free_port, live_server

ROOT = Path(__file__).resolve().parents[2]


def _cli_process(*args, **kw) -> subprocess.Popen:
    """``python -m bci_brake ARGS`` in its own process group (so a kill reaches its workers too)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONWARNINGS="ignore")
    return subprocess.Popen([sys.executable, "-m", "bci_brake", *map(str, args)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


def _wait_for(predicate, timeout_s: float, what: str, poll_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


# -- SIGKILL ----------------------------------------------------------------------------------------------------
TIMING_COLUMNS = ["fit_s", "score_s"]


@pytest.mark.slow
def test_sigkill_of_evaluate_then_rerun_gives_the_uninterrupted_results(tmp_path, sim_dataset):
    args = ["evaluate", sim_dataset, "--pipelines", "riemann-xdawn-ts", "--no-baseline", "--scheme", "cross",
            "--subjects", "01,02", "--n-jobs", "1", "--permutations", "20"]
    clean = _cli_process(*args, "--out", tmp_path / "clean")
    killed_out = tmp_path / "killed"
    p = _cli_process(*args, "--out", killed_out)

    def cached():
        return [f for f in killed_out.glob(".cache/*/*/cross/*.json") if not f.name.startswith(".")]

    def first_fold_cached():
        assert p.poll() is None, "evaluate finished before a fold was cached"
        return bool(cached())

    _wait_for(first_fold_cached, 600, "the first cached fold")
    os.killpg(p.pid, signal.SIGKILL)
    p.wait(30)
    n_cached = len(cached())
    assert n_cached == 1
    assert all(isinstance(orjson.loads(f.read_bytes()), dict) for f in cached())  # complete, not half-written
    assert not (killed_out / "results.csv").exists()

    rerun = _cli_process(*args, "--out", killed_out)
    out, err = rerun.communicate(timeout=600)
    assert rerun.returncode == 0, err
    assert f"({n_cached} of 2 from the cache)" in out
    assert clean.wait(600) == 0, clean.stderr.read()
    got = pd.read_csv(killed_out / "results.csv").drop(columns=TIMING_COLUMNS)
    expected = pd.read_csv(tmp_path / "clean" / "results.csv").drop(columns=TIMING_COLUMNS)
    pd.testing.assert_frame_equal(got, expected)
    assert not [f.name for f in killed_out.rglob("*.tmp-*")]  # the killed writer's temporaries were cleared


# -- tampered weights -------------------------------------------------------------------------------------------
@pytest.mark.integration
def test_server_started_with_tampered_weights_refuses_that_model_only(registry_copy, raw_windows):
    """The real ``bci-brake serve``: the tampered bundle is refused in /readyz and the log, the other is served."""
    flip_byte(registry_copy / "backup" / "1" / "model.skops", at=0.7)
    port = free_port()
    p = _cli_process("serve", "--registry", registry_copy, "--port", port)
    url = f"http://127.0.0.1:{port}"
    try:
        def up():
            assert p.poll() is None, p.stderr.read()
            try:
                return httpx.get(f"{url}/healthz", timeout=1).status_code == 200
            except httpx.TransportError:
                return False

        _wait_for(up, 120, "the server", poll_s=0.2)
        ready = httpx.get(f"{url}/readyz").json()
        assert ready["status"] == "ready" and ready["loaded"] == ["riemann@1"]
        assert [r["model"] for r in ready["refused"]] == ["backup@1"]
        assert "model.skops: sha256 mismatch" in ready["refused"][0]["reason"]
        npy = _npy(raw_windows[:2])
        ok = httpx.post(f"{url}/v1/models/riemann/score", content=npy, params={"sfreq": 200},
                        headers={"content-type": "application/x-npy"})
        assert ok.status_code == 200 and len(ok.json()["p_brake"]) == 2
        refused = httpx.post(f"{url}/v1/models/backup/score", content=npy, params={"sfreq": 200},
                             headers={"content-type": "application/x-npy"})
        assert refused.status_code == 404 and "expected one of riemann, got 'backup'" in refused.json()["detail"]
        models = [m["model"] for m in httpx.get(f"{url}/v1/models").json()["models"]]
        assert models == ["riemann@1"]
    finally:
        p.terminate()
        _, log = p.communicate(timeout=30)
    assert "refused model backup@1: model.skops: sha256 mismatch" in log


def _npy(X) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, np.asarray(X, dtype=np.float32))
    return buf.getvalue()


# -- WebSocket clients that vanish or stop reading --------------------------------------------------------------
@pytest.fixture
def sessions(monkeypatch):
    """Weak references to every StreamSession the server creates during the test."""
    from api.routes.stream import StreamSession

    refs = weakref.WeakSet()
    init = StreamSession.__init__

    def tracked(self, *args, **kwargs):
        init(self, *args, **kwargs)
        refs.add(self)

    monkeypatch.setattr(StreamSession, "__init__", tracked)
    return refs


def _alive(refs) -> int:
    gc.collect()
    return len(refs)


def _gauge(url: str) -> float:
    for line in httpx.get(f"{url}/metrics").text.splitlines():
        if line.startswith("bci_brake_stream_connections "):
            return float(line.split()[-1])
    raise AssertionError("no stream gauge")


@pytest.fixture
def stream_server(rel_registry):
    from api import create_app

    with live_server(create_app(registry=rel_registry)) as server:
        yield server


def _start_message(names, **fields) -> str:
    return orjson.dumps({"sfreq": 200, "ch_names": names, "units": "V", "dtype": "float32", **fields}).decode()


@pytest.mark.integration
@pytest.mark.parametrize("how", ["socket closed between frames", "socket closed inside a frame"])
def test_a_websocket_client_that_vanishes_frees_its_state(stream_server, sessions, rel_bundle, raw_windows, how):
    from websockets.sync.client import connect

    sock = socket.create_connection(("127.0.0.1", stream_server.port))
    ws = connect(f"{stream_server.ws_url}/v1/models/riemann/stream", sock=sock).__enter__()  # a bare one is deprecated
    ws.send(_start_message(rel_bundle.ch_names))
    assert orjson.loads(ws.recv())["type"] == "ready"
    ws.send(np.ascontiguousarray(np.hstack(list(raw_windows[:2]))).astype(np.float32).tobytes())
    assert orjson.loads(ws.recv())["type"] == "score"
    assert _gauge(stream_server.url) == 1 and _alive(sessions) == 1
    if how == "socket closed inside a frame":
        sock.sendall(b"\x82\x7e\x25\x80" + b"\0" * 100)  # a binary frame announcing 9600 bytes, cut short
    sock.shutdown(socket.SHUT_RDWR)  # no close frame: the client process died or lost its network
    sock.close()
    _wait_for(lambda: _gauge(stream_server.url) == 0, 30, "the server to notice the vanished client")
    _wait_for(lambda: _alive(sessions) == 0, 30, "the session to be freed")
    r = httpx.post(f"{stream_server.url}/v1/models/riemann/score", content=_npy(raw_windows[:1]),
                   params={"sfreq": 200}, headers={"content-type": "application/x-npy"})
    assert r.status_code == 200


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


@pytest.fixture(scope="module")
def served(rel_registry):
    """``bci-brake serve`` in a process of its own (its memory is measured): (process, base URL, port)."""
    port = free_port()
    p = _cli_process("serve", "--registry", rel_registry, "--port", port)
    url = f"http://127.0.0.1:{port}"

    def up():
        assert p.poll() is None, p.stderr.read()
        try:
            return httpx.get(f"{url}/readyz", timeout=1).status_code == 200
        except httpx.TransportError:
            return False

    _wait_for(up, 120, "the server", poll_s=0.2)
    yield p, url, port
    p.terminate()
    p.communicate(timeout=30)


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads process memory from /proc")
def test_a_websocket_client_that_stops_reading_is_held_back_not_buffered(served, rel_bundle):
    """The client sends chunks worth a score per sample and never reads: the server stops reading once its
    output backs up (TCP backpressure), its memory stays flat, and other requests are still answered."""
    from websockets.sync.client import connect

    p, url, port = served
    rss_before = _rss_mb(p.pid)
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a slow reader's small window
    sock.connect(("127.0.0.1", port))
    chunk = (np.random.default_rng(0).normal(size=(60, 10)) * 1e-5).astype(np.float32).tobytes()
    sent = [0]
    with connect(f"ws://127.0.0.1:{port}/v1/models/riemann/stream", sock=sock, max_queue=1) as ws:
        ws.send(_start_message(rel_bundle.ch_names, step_s=0.005))  # one score per sample
        assert orjson.loads(ws.recv())["type"] == "ready"

        def push():
            try:
                for _ in range(2_000_000):  # 4.8 GB of input if nothing held the client back
                    ws.send(chunk)
                    sent[0] += 1
            except Exception:  # the connection is closed when the test ends
                pass

        threading.Thread(target=push, daemon=True).start()
        last, still_since = -1, time.monotonic()
        deadline = time.monotonic() + 120
        while time.monotonic() - still_since < 3.0:  # until the sender has made no progress for 3 s
            assert time.monotonic() < deadline, f"the client was never held back ({sent[0]} chunks sent)"
            assert httpx.get(f"{url}/healthz", timeout=10).status_code == 200
            if sent[0] != last:
                last, still_since = sent[0], time.monotonic()
            time.sleep(0.25)
        grown = _rss_mb(p.pid) - rss_before
        assert sent[0] < 2_000_000
        assert grown < 100, f"server memory grew by {grown:.0f} MB"
        with contextlib.suppress(OSError):  # on a loaded machine the server may already have dropped the client
            ws.socket.shutdown(socket.SHUT_RDWR)
    _wait_for(lambda: _gauge(url) == 0, 30, "the connection to be released")


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads process memory from /proc")
def test_websocket_messages_are_bounded_before_they_are_buffered(served, rel_bundle):
    """While a connection's handler is busy, a client floods it with 15 MiB messages: the protocol layer must
    refuse them at the connection's message limit instead of queueing them (31 of them would be ~465 MB)."""
    from websockets.sync.client import connect

    p, url, port = served
    before = _rss_mb(p.pid)
    with connect(f"ws://127.0.0.1:{port}/v1/models/riemann/stream", max_size=None) as ws:
        ws.send(_start_message(rel_bundle.ch_names, step_s=0.005))
        ws.recv()
        ws.send((np.random.default_rng(0).normal(size=(60, 4000)) * 1e-5).astype(np.float32).tobytes())
        big = b"\0" * (15 * 1024 * 1024)  # the handler is busy scoring 4000 windows meanwhile

        def flood():
            try:
                for _ in range(31):
                    ws.send(big)
            except Exception:  # the server closes the connection: what it should do
                pass

        threading.Thread(target=flood, daemon=True).start()
        peak = before
        for _ in range(40):
            time.sleep(0.25)
            peak = max(peak, _rss_mb(p.pid))
    assert peak - before < 150, f"server memory grew by {peak - before:.0f} MB for one connection"
    assert httpx.get(f"{url}/healthz", timeout=10).status_code == 200
    # the handler finishes scoring its ~3,800 windows before it sees the close: seconds on an idle machine,
    # longer when the cores are shared
    _wait_for(lambda: _gauge(url) == 0, 120, "the connection to be released")


# -- slow HTTP clients ------------------------------------------------------------------------------------------
@pytest.mark.integration
def test_clients_that_trickle_their_bodies_do_not_block_others(rel_registry, raw_windows):
    from api import create_app

    body = _npy(raw_windows[:2])
    with live_server(create_app(registry=rel_registry)) as server:
        slow = []
        for _ in range(8):  # eight uploads, each a few bytes at a time
            s = socket.create_connection(("127.0.0.1", server.port))
            s.sendall(b"POST /v1/models/riemann/score?sfreq=200 HTTP/1.1\r\nHost: x\r\n"
                      b"Content-Type: application/x-npy\r\nContent-Length: %d\r\n\r\n" % len(body) + body[:10])
            slow.append(s)
        with httpx.Client(base_url=server.url, timeout=10) as c:
            for i in range(20):
                for s in slow:
                    s.sendall(body[10 + i : 11 + i])
                assert c.get("/healthz").status_code == 200
                r = c.post("/v1/models/riemann/score", content=body, params={"sfreq": 200},
                           headers={"content-type": "application/x-npy"})
                assert r.status_code == 200
        for s in slow:  # the slow uploads still complete and are scored
            s.sendall(body[30:])
            s.settimeout(30)
            reply = b""
            while b"\r\n\r\n" not in reply:
                reply += s.recv(65536)
            assert reply.startswith(b"HTTP/1.1 200")
            s.close()


# -- disk full and unwritable output ----------------------------------------------------------------------------
def _enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("fault", ["fsync", "rename"])
def test_label_on_a_full_disk_is_one_line_and_leaves_no_file(cli, monkeypatch, tmp_path, sim_dataset, rel_registry,
                                                            fault):
    import bci_brake.atomic as atomic

    out = tmp_path / "out"
    out.mkdir()
    if fault == "fsync":
        monkeypatch.setattr(atomic, "_fsync", _enospc)
    else:
        monkeypatch.setattr(atomic.os, "replace", _enospc)
    result = cli("label", sim_dataset, "--model", rel_registry / "riemann" / "1", "--out", out / "labels.parquet",
                 "--subjects", "01", "--n-jobs", "1", "--no-progress")
    assert result.code == 2, result.stderr
    assert len(result.error_lines) == 1
    assert result.error_lines[0].startswith("error: ") and "No space left on device" in result.error_lines[0]
    assert "labels.parquet" in result.error_lines[0]
    assert not [f for f in out.rglob("*") if f.is_file()]  # no partial part, no partial labels file


def test_train_on_a_full_disk_is_one_line_and_leaves_no_bundle(cli, monkeypatch, tmp_path, sim_dataset):
    import bci_brake.atomic as atomic

    real_replace = os.replace

    def replace(src, dst):  # the bundle directory's final rename fails, as on a full or read-only disk
        if Path(dst).name == "model":
            _enospc()
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace)
    result = cli("train", sim_dataset, "-p", "riemann-xdawn-ts", "--subjects", "01,02", "--out", tmp_path / "model")
    assert result.code == 2, result.stderr
    assert len(result.error_lines) == 1, result.stderr
    assert "model: could not write (No space left on device)" in result.error_lines[0]
    assert not (tmp_path / "model").exists()
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".model")]  # no staging directory left


@pytest.mark.parametrize("where", ["parent is a file", "grandparent is a file"])
def test_bundle_save_to_an_unwritable_place_is_an_output_error(rel_bundle, tmp_path, where):
    from bci_brake.atomic import OutputError

    (tmp_path / "afile").write_text("x")
    target = tmp_path / "afile" / "model" if where == "parent is a file" else tmp_path / "afile" / "a" / "b"
    before = files_under(tmp_path)
    with pytest.raises(OutputError) as err:
        rel_bundle.save(target)
    assert "expected a writable directory" in str(err.value) and "\n" not in str(err.value)
    assert files_under(tmp_path) == before


def test_labels_written_on_a_full_disk_leave_the_old_file_intact(monkeypatch, tmp_path):
    import bci_brake.atomic as atomic
    from bci_brake.atomic import OutputError
    from bci_brake.labeling import write_labels

    out = tmp_path / "labels.csv"
    old = pd.DataFrame({"frame": [1, 2], "p_eeg": [0.1, 0.2]})
    write_labels(old, out)
    before = out.read_bytes()
    monkeypatch.setattr(atomic, "_fsync", _enospc)
    with pytest.raises(OutputError, match=r"labels.csv: could not write \(No space left on device\)"):
        write_labels(pd.DataFrame({"frame": [3], "p_eeg": [0.9]}), out)
    assert out.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["labels.csv"]
    pd.testing.assert_frame_equal(pd.read_csv(out), old)


def test_simulate_on_a_full_disk_is_one_line_and_leaves_no_dataset(cli, monkeypatch, tmp_path):
    real_to_csv = pd.DataFrame.to_csv

    def to_csv(self, path=None, *args, **kwargs):
        if path is not None and str(path).endswith("_frames.tsv"):
            _enospc()
        return real_to_csv(self, path, *args, **kwargs)

    monkeypatch.setattr(pd.DataFrame, "to_csv", to_csv)
    result = cli("simulate", tmp_path / "sim", "--subjects", "1", "--minutes", "1", "--n-jobs", "1")
    assert result.code == 2, result.stderr
    assert len(result.error_lines) == 1 and "No space left on device" in result.error_lines[0]
    import bci_brake as bb
    from bci_brake.validation import DataFormatError

    with pytest.raises(DataFormatError):  # no dataset_description.json: never mistaken for a complete dataset
        bb.read_dataset(tmp_path / "sim")
