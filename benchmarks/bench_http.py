"""HTTP scoring latency and load: ``bci-brake serve`` against a naive FastAPI endpoint, side by side.

Both servers run in their own processes on 127.0.0.1 (so the client does not share their GIL) and score the
same 60 × 200 raw windows (1 s at 200 Hz, µV in JSON with three decimals, ~84 kB per request):

- peer: :mod:`benchmarks.naive_http` (pydantic ``list[list[list[float]]]`` body, per-window scipy filtering,
  stock pyRiemann ``XdawnCovariances(4, "oas") → TangentSpace → LogisticRegression``);
- ours: a trained ``riemann-xdawn-ts`` bundle behind ``bci-brake serve`` (simdjson → NumPy, ``ModelBundle.score``),
  with JSON and ``application/x-npy`` bodies.

Sequential requests on one keep-alive connection give p50 / p99 latency and the server's CPU time per request,
twice: from a plain socket that sends a prepared request and reads the response (the server's latency, as load
tools such as wrk measure it) and from an httpx client (what a Python caller sees: httpx itself adds ~0.5 ms
per request on this machine). A bounded load run (a fixed number of requests over 32 concurrent keep-alive
connections) gives throughput, p99 and the error count.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import io
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import orjson

from .common import row
from .naive_http import SFREQ, synthetic_windows

BENCH = "http"
ROOT = Path(__file__).resolve().parents[1]


def _free_ports(n: int) -> list[int]:
    """`n` distinct TCP ports on 127.0.0.1 that are free now: bound at once, as one after another the system may
    hand out a port again that was just closed."""
    with contextlib.ExitStack() as stack:
        socks = [stack.enter_context(socket.socket()) for _ in range(n)]
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]


def _free_port() -> int:
    return _free_ports(1)[0]


@contextlib.contextmanager
def _server(args: list[str], port: int, ready_path: str, timeout_s: float = 120.0):
    """Run a server process until the block ends; wait for `ready_path` to answer 200."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # a file, not a pipe nobody reads while the benchmark runs: a server's tracebacks (the peer's 500s under
    # mixed traffic) would fill a pipe's 64 KiB and stall the server in its next write
    log = tempfile.TemporaryFile()
    proc = subprocess.Popen([sys.executable, *args], cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=log)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            if proc.poll() is not None:
                log.seek(0)
                raise RuntimeError(f"server {args} exited: {log.read().decode(errors='replace')[-2000:]}")
            try:
                if httpx.get(f"http://127.0.0.1:{port}{ready_path}", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"server {args} not ready after {timeout_s:g} s")
            time.sleep(0.2)
        yield f"http://127.0.0.1:{port}", proc.pid
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def _train_registry(root: Path) -> Path:
    """A registry holding one riemann-xdawn-ts bundle trained on synthetic windows."""
    import bci_brake as bb
    from bci_brake.channels import EEG_60

    X, y = synthetic_windows(600, seed=1)
    n = len(y)
    ws = bb.WindowSet(
        X=X.astype(np.float32), y=y, t=np.arange(n) * 4.0 + 1.0,
        subject=np.array(["01", "02"] * (n // 2), dtype=object), session=np.full(n, "", dtype=object),
        ch_names=list(EEG_60), sfreq=SFREQ, spec=bb.WindowSpec(), simulated=True,
    )
    from bci_brake.bundle import save_to_registry

    bundle = bb.train(ws, pipeline="riemann-xdawn-ts", random_state=0, progress=False)
    save_to_registry(bundle, root, "riemann")
    return root


@contextlib.contextmanager
def _ours_and_peer(tmp: Path):
    """Our server (a registry with one riemann bundle, trained in `tmp`) and the naive peer, both running.

    Yields
    ------
    (ours_url, ours_pid), (peer_url, peer_pid)
    """
    registry = _train_registry(Path(tmp) / "registry")
    ours_port, peer_port = _free_ports(2)
    ours_args = ["-m", "bci_brake", "serve", "--registry", str(registry), "--port", str(ours_port)]
    with _server(ours_args, ours_port, "/readyz") as ours, \
            _server(["-m", "benchmarks.naive_http", str(peer_port)], peer_port, "/healthz") as peer:
        yield ours, peer


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process `pid` so far (Linux ``/proc``; None elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _SocketClient:
    """One blocking keep-alive HTTP/1.1 connection sending one prepared request again and again.

    Parameters
    ----------
    url : str
    content : bytes
        Request body.
    headers : dict
    params : dict, optional
        Query parameters.
    """

    def __init__(self, url: str, content: bytes, headers: dict, params: dict | None = None):
        self.host, self.port, self.request = _raw_request(url, content, headers, params)
        self._connect()

    def _connect(self) -> None:
        self.sock = socket.create_connection((self.host, self.port))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.reader = self.sock.makefile("rb")

    def __call__(self) -> tuple[int, bytes]:
        """Send the request; status code and body of the response."""
        try:
            self.sock.sendall(self.request)
            status_line = self.reader.readline()
        except OSError:
            status_line = b""
        if not status_line:  # the server closed the idle connection (keep-alive timeout): reconnect, as httpx does
            self.close()
            self._connect()
            self.sock.sendall(self.request)
            status_line = self.reader.readline()
        status = int(status_line.split()[1])
        length = None
        while (line := self.reader.readline()) not in (b"\r\n", b""):
            if line.lower().startswith(b"content-length:"):
                length = int(line.split(b":")[1])
        if length is None:  # both servers answer with a length; a chunked body would desynchronise the connection
            raise RuntimeError(f"{self.host}:{self.port}: expected a Content-Length response header, got none")
        return status, self.reader.read(length)

    def close(self) -> None:
        self.reader.close()
        self.sock.close()


def _httpx_sender(client: httpx.Client, url: str, **request):
    def send() -> tuple[int, bytes]:
        r = client.post(url, **request)
        return r.status_code, r.content
    return send


def _sequential(targets: list[tuple], n: int, blocks: int = 4) -> list[tuple[np.ndarray, float | None]]:
    """Sequential keep-alive requests to several targets, in alternating blocks so all see similar machine load.

    Requests are not interleaved one by one: on a busy machine waking an idle server process costs more than
    the request itself, so each block runs `n / blocks` consecutive requests (after 5 untimed ones).

    Parameters
    ----------
    targets : list of (send, server pid)
        `send()` makes one request and returns its status code and body.
    n : int
        Timed requests per target.

    Returns
    -------
    list of (latencies in ms, shape (n,), server CPU ms per timed request or None where unavailable)
    """
    lat = [[] for _ in targets]
    cpu = [0.0] * len(targets)
    per_block = -(-n // blocks)
    for block in range(blocks):
        for k, (send, pid) in enumerate(targets):
            todo = min(per_block, n - block * per_block)
            for i in range(-5, todo):
                if i == 0:
                    cpu0 = _cpu_s(pid)
                t0 = time.perf_counter()
                status, body = send()
                dt = time.perf_counter() - t0
                if status != 200:
                    raise RuntimeError(f"target {k}: {status} {body[:300]!r}")
                if i >= 0:
                    lat[k].append(dt * 1e3)
            cpu1 = _cpu_s(pid)
            cpu[k] = None if cpu[k] is None or cpu0 is None or cpu1 is None else cpu[k] + cpu1 - cpu0
    return [(np.asarray(t), None if c is None else c / n * 1e3) for t, c in zip(lat, cpu)]


def _raw_request(url: str, content: bytes, headers: dict, params: dict | None = None) -> tuple[str, int, bytes]:
    """Host, port and the bytes of one HTTP/1.1 keep-alive POST of `content` to `url`."""
    parts = httpx.URL(url, params=params)
    head = [f"POST {parts.raw_path.decode()} HTTP/1.1", f"Host: {parts.host}:{parts.port}",
            f"Content-Length: {len(content)}", *(f"{k}: {v}" for k, v in headers.items())]
    return parts.host, parts.port, ("\r\n".join(head) + "\r\n\r\n").encode() + content


async def _load(url: str, n: int, concurrency: int, content: bytes, headers: dict,
                params: dict | None = None) -> tuple[float, float, int]:
    """Throughput (requests/s), p99 latency (ms) and failed requests of `n` requests, `concurrency` at a time.

    Each of `concurrency` keep-alive connections sends a prepared request and reads the response with plain
    asyncio streams: an HTTP client library in the same process (httpx.AsyncClient spends ~3 ms of CPU per
    request at this concurrency) would measure itself instead of the servers sharing these two cores.
    """
    host, port, request = _raw_request(url, content, headers, params)
    latencies: list[float] = []
    errors = 0
    todo = iter(range(n))

    async def worker():
        nonlocal errors
        reader, writer = await asyncio.open_connection(host, port)
        try:
            for _ in todo:
                t0 = time.perf_counter()
                try:
                    writer.write(request)
                    head = await reader.readuntil(b"\r\n\r\n")
                    length = next(int(line.split(b":")[1]) for line in head.split(b"\r\n")
                                  if line.lower().startswith(b"content-length:"))
                    await reader.readexactly(length)
                    ok = head.startswith(b"HTTP/1.1 200")
                except (OSError, asyncio.IncompleteReadError, StopIteration):
                    ok = False
                    writer.close()
                    reader, writer = await asyncio.open_connection(host, port)
                latencies.append((time.perf_counter() - t0) * 1e3)
                errors += not ok
        finally:
            writer.close()

    t0 = time.perf_counter()
    await asyncio.gather(*(worker() for _ in range(concurrency)))
    wall = time.perf_counter() - t0
    return n / wall, float(np.percentile(latencies, 99)), errors


def run(quick: bool = False) -> list[dict]:
    from bci_brake.channels import EEG_60

    n_seq, n_load, concurrency = (200, 300, 32) if quick else (2000, 2000, 32)
    X, _ = synthetic_windows(1, seed=7)
    json_body = orjson.dumps({
        "windows": np.round(X * 1e6, 3).tolist(), "sfreq": SFREQ, "ch_names": list(EEG_60), "units": "uV",
    })
    buf = io.BytesIO()
    np.save(buf, X.astype(np.float32))
    npy_body = buf.getvalue()
    as_json = {"content": json_body, "headers": {"content-type": "application/json"}}
    as_npy = {"content": npy_body, "headers": {"content-type": "application/x-npy"}, "params": {"sfreq": SFREQ}}

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        with _ours_and_peer(tmp) as ((ours, ours_pid), (peer, peer_pid)):
            score_url = f"{ours}/v1/models/riemann/score"
            sockets = [_SocketClient(f"{peer}/score", **as_json), _SocketClient(score_url, **as_json),
                       _SocketClient(score_url, **as_npy)]
            with httpx.Client() as cp, httpx.Client() as co, httpx.Client() as cn:
                try:
                    (t_peer, cpu_peer), (t_json, cpu_json), (t_npy, cpu_npy), (h_peer, _), (h_json, _), (h_npy, _) = \
                        _sequential([(sockets[0], peer_pid), (sockets[1], ours_pid), (sockets[2], ours_pid),
                                     (_httpx_sender(cp, f"{peer}/score", **as_json), peer_pid),
                                     (_httpx_sender(co, score_url, **as_json), ours_pid),
                                     (_httpx_sender(cn, score_url, **as_npy), ours_pid)], n_seq)
                finally:
                    for client in sockets:
                        client.close()
            load_peer = asyncio.run(_load(f"{peer}/score", n_load, concurrency, **as_json))
            load_json = asyncio.run(_load(score_url, n_load, concurrency, **as_json))
            load_npy = asyncio.run(_load(score_url, n_load, concurrency, **as_npy))

    def pct(t, q):
        return float(np.percentile(t, q))

    http = "httptools" if importlib.util.find_spec("httptools") else "h11"
    seq = f"{n_seq} sequential keep-alive requests from a socket, 1 window 60×200, uvicorn {http}, alternating blocks"
    via_httpx = f"{n_seq} sequential requests from an httpx.Client (the client's own time included)"
    rows += [
        row(BENCH, "JSON p50", "ms", pct(t_json, 50), pct(t_peer, 50), False, f"{seq}; goal ≤ 1.5 ms, ≥ 3×"),
        row(BENCH, "JSON p99", "ms", pct(t_json, 99), pct(t_peer, 99), False, f"{seq}; goal ≤ 3 ms"),
        row(BENCH, "npy p50", "ms", pct(t_npy, 50), pct(t_peer, 50), False,
            "float32 .npy body; peer: its JSON endpoint (it has no binary one); goal ≤ 1 ms"),
        row(BENCH, "npy p99", "ms", pct(t_npy, 99), pct(t_peer, 99), False, "float32 .npy body"),
        row(BENCH, "JSON p50 via httpx", "ms", pct(h_json, 50), pct(h_peer, 50), False, via_httpx),
        row(BENCH, "JSON p99 via httpx", "ms", pct(h_json, 99), pct(h_peer, 99), False, via_httpx),
        row(BENCH, "npy p50 via httpx", "ms", pct(h_npy, 50), pct(h_peer, 50), False, f"{via_httpx}; peer: JSON"),
    ]
    if cpu_json is not None:
        cpu = "server process CPU time per request (user + system), robust to other load on the machine"
        rows += [
            row(BENCH, "JSON server CPU", "ms/request", cpu_json, cpu_peer, False, cpu),
            row(BENCH, "npy server CPU", "ms/request", cpu_npy, cpu_peer, False, f"{cpu}; peer: JSON"),
        ]
    load = f"{n_load} requests, concurrency {concurrency}; peer: its JSON endpoint"
    for name, (rate, p99, _) in (("JSON", load_json), ("npy", load_npy)):
        rows += [
            row(BENCH, f"load {name} throughput", "req/s", rate, load_peer[0], True, load),
            row(BENCH, f"load {name} p99", "ms", p99, load_peer[1], False, load),
        ]
    rows.append(row(BENCH, "load failed requests", "count", float(load_json[2] + load_npy[2]),
                    float(load_peer[2]), False, "non-200 or transport errors over both load runs; expected 0"))
    return rows


if __name__ == "__main__":
    from .common import main_for

    main_for(run)
