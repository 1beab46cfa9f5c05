"""Load under adverse traffic: what ``bench_http``'s clean load run does not show.

``bench_http`` measures well-formed requests at concurrency 32 (throughput, p99, failed requests). This module
reuses its servers (``bci-brake serve`` and the naive FastAPI peer, each in its own process on 127.0.0.1) and its
raw keep-alive client, and adds:

- **mixed traffic**: the same number of JSON requests at concurrency 32, one in four a client mistake (a NaN
  sample, 59 channels, a short window, µV declared as V, an unknown field, malformed JSON). Reported: throughput
  and p99 of all requests, and server errors (5xx or a dropped connection), which should be 0;
- **beside slow clients**: the clean JSON load while 16 connections trickle their request bodies and (ours only)
  4 WebSocket streams run at real time (200 Hz in 50 ms chunks). Reported: throughput, p99 and failed requests of
  the load, and whether the slow uploads and the streams were all served.

Figures are printed, never asserted (``tests/reliability`` asserts the behaviour: 4xx never 5xx, slow clients
never block others).
"""

from __future__ import annotations

import asyncio
import tempfile
import time

import numpy as np
import orjson

from .bench_http import _ours_and_peer, _raw_request
from .common import row
from .naive_http import SFREQ, synthetic_windows

BENCH = "load"
CONCURRENCY = 32
N_SLOW = 16
N_STREAMS = 4
#: Seconds a request may wait for its response before it counts as dropped (a server that stalls a connection
#: must not stall the benchmark).
TIMEOUT_S = 5.0


def _json_requests(url: str) -> dict[str, bytes]:
    """Raw HTTP requests by kind: one valid window and the client mistakes of the mixed run."""
    from bci_brake.channels import EEG_60

    X, _ = synthetic_windows(1, seed=7)
    uv = np.round(X * 1e6, 3)
    names = list(EEG_60)

    def body(windows, **fields):
        return orjson.dumps({"windows": windows.tolist(), "sfreq": SFREQ, "ch_names": names, "units": "uV",
                             **fields})

    nan = uv.tolist()
    nan[0][3][17] = None
    bodies = {
        "valid": body(uv),
        "NaN sample": orjson.dumps({"windows": nan, "sfreq": SFREQ, "ch_names": names, "units": "uV"}),
        "59 channels": body(uv[:, :59], ch_names=names[:59]),
        "short window": body(uv[:, :, :150]),
        "µV declared as V": body(uv, units="V"),
        "unknown field": body(uv, subject="01"),
        "malformed JSON": body(uv)[:-7],
    }
    headers = {"content-type": "application/json"}
    return {kind: _raw_request(url, content, headers)[2] for kind, content in bodies.items()}


async def _exchange(reader, writer, request: bytes, timeout_s: float = TIMEOUT_S) -> int:
    """Send one request on a keep-alive connection and return its HTTP status.

    Raises OSError (or IncompleteReadError) when the connection fails or no response comes within `timeout_s`.
    """
    async def exchange():
        writer.write(request)
        head = await reader.readuntil(b"\r\n\r\n")
        length = [int(line.split(b":")[1]) for line in head.split(b"\r\n")
                  if line.lower().startswith(b"content-length:")]
        if not length:
            raise OSError("response without Content-Length")
        await reader.readexactly(length[0])
        return int(head[9:12])

    try:
        return await asyncio.wait_for(exchange(), timeout_s)
    except TimeoutError:
        raise OSError(f"no response within {timeout_s:g} s") from None


async def _load(host: str, port: int, requests: list[bytes]) -> tuple[float, float, dict[int, int]]:
    """Send `requests` in order over CONCURRENCY keep-alive connections.

    Returns
    -------
    throughput : float
        Requests per second.
    p99 : float
        99th percentile latency in ms.
    statuses : dict of int to int
        Responses per HTTP status; 0 counts dropped connections.
    """
    latencies: list[float] = []
    statuses: dict[int, int] = {}
    todo = iter(requests)

    async def worker():
        reader, writer = await asyncio.open_connection(host, port)
        try:
            for request in todo:
                t0 = time.perf_counter()
                try:
                    status = await _exchange(reader, writer, request)
                except (OSError, asyncio.IncompleteReadError, ValueError):
                    status = 0
                    writer.close()
                    reader, writer = await asyncio.open_connection(host, port)
                latencies.append((time.perf_counter() - t0) * 1e3)
                statuses[status] = statuses.get(status, 0) + 1
        finally:
            writer.close()

    t0 = time.perf_counter()
    await asyncio.gather(*(worker() for _ in range(CONCURRENCY)))
    wall = time.perf_counter() - t0
    return len(requests) / wall, float(np.percentile(latencies, 99)), statuses


async def _slow_upload(host: str, port: int, request: bytes, stop: asyncio.Event) -> bool:
    """Send all but the last 64 bytes, trickle them a byte every 50 ms and hold the very last one until `stop`;
    True when the request is then answered with a 200."""
    reader, writer = await asyncio.open_connection(host, port)
    try:
        writer.write(request[:-64])
        await writer.drain()
        sent = len(request) - 64
        while not stop.is_set():
            if sent < len(request) - 1:
                writer.write(request[sent : sent + 1])
                sent += 1
            await asyncio.sleep(0.05)
        return await _exchange(reader, writer, request[sent:], timeout_s=30.0) == 200
    except (OSError, asyncio.IncompleteReadError, ValueError):
        return False
    finally:
        writer.close()


async def _stream(ws_url: str, stop: asyncio.Event) -> tuple[int, int]:
    """A real-time stream (10 samples every 50 ms) until `stop`; returns (chunks sent, scores received)."""
    from websockets.asyncio.client import connect

    from bci_brake.channels import EEG_60

    data = (np.random.default_rng(3).normal(size=(60, 10)) * 10e-6).astype(np.float32).tobytes()
    sent = received = 0
    async with connect(ws_url) as ws:
        await ws.send(orjson.dumps({"sfreq": SFREQ, "ch_names": list(EEG_60), "units": "V"}).decode())
        await ws.recv()

        async def read():
            nonlocal received
            async for message in ws:
                if orjson.loads(message).get("type") == "score":
                    received += 1

        reading = asyncio.create_task(read())
        while not stop.is_set():
            await ws.send(data)
            sent += 1
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.5)  # the last scores
        reading.cancel()
    return sent, received


async def _beside_slow_clients(url: str, valid: bytes, n: int, ws_url: str | None):
    host, port = url.split("//")[1].split("/")[0].split(":")
    port = int(port)
    stop = asyncio.Event()
    slow = [asyncio.create_task(_slow_upload(host, port, valid, stop)) for _ in range(N_SLOW)]
    streams = [asyncio.create_task(_stream(ws_url, stop)) for _ in range(N_STREAMS)] if ws_url else []
    await asyncio.sleep(1.5)  # every slow client is connected and each stream is past its first full window
    t0 = time.perf_counter()
    result = await _load(host, port, [valid] * n)
    elapsed = time.perf_counter() - t0
    stop.set()
    uploads = await asyncio.gather(*slow)
    streamed = await asyncio.gather(*streams)
    return result, sum(uploads), streamed, elapsed


def _server_errors(statuses: dict[int, int]) -> int:
    return sum(c for s, c in statuses.items() if s == 0 or s >= 500)


def run(quick: bool = False) -> list[dict]:
    n = 300 if quick else 2000
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        with _ours_and_peer(tmp) as ((ours, _), (peer, _)):
            kinds = {"ours": _json_requests(f"{ours}/v1/models/riemann/score"),
                     "peer": _json_requests(f"{peer}/score")}
            mistakes = [k for k in kinds["ours"] if k != "valid"]
            # three valid requests, then one mistake, cycling through the mistakes
            order = ["valid" if i % 4 else mistakes[(i // 4) % len(mistakes)] for i in range(n)]
            # the clean phase first: the mixed phase may leave a server with stalled connections
            slow = {
                "ours": asyncio.run(_beside_slow_clients(ours, kinds["ours"]["valid"], n,
                                                         ours.replace("http", "ws") + "/v1/models/riemann/stream")),
                "peer": asyncio.run(_beside_slow_clients(peer, kinds["peer"]["valid"], n, None)),
            }
            mixed = {}
            for who, url in (("ours", ours), ("peer", peer)):
                host, port = url.split("//")[1].split(":")
                mixed[who] = asyncio.run(_load(host, int(port), [kinds[who][k] for k in order]))

    n_bad = sum(k != "valid" for k in order)
    mix = f"{n} JSON requests at concurrency {CONCURRENCY}, {n_bad} of them client mistakes ({', '.join(mistakes)})"

    def statuses(who):
        return ", ".join(f"{s or 'dropped'}: {c}" for s, c in sorted(mixed[who][2].items()))

    rows += [
        row(BENCH, "mixed traffic throughput", "req/s", mixed["ours"][0], mixed["peer"][0], True, mix),
        row(BENCH, "mixed traffic p99", "ms", mixed["ours"][1], mixed["peer"][1], False, mix),
        row(BENCH, "mixed traffic server errors", "count", float(_server_errors(mixed["ours"][2])),
            float(_server_errors(mixed["peer"][2])), False,
            f"5xx or dropped connections; expected 0; ours {{{statuses('ours')}}}, peer {{{statuses('peer')}}}"),
    ]
    (o_rate, o_p99, o_st), o_uploads, o_streams, _ = slow["ours"]
    (p_rate, p_p99, p_st), p_uploads, _, _ = slow["peer"]
    beside = (f"{n} valid JSON requests at concurrency {CONCURRENCY} while {N_SLOW} uploads trickle (slow uploads "
              f"served: ours {o_uploads}/{N_SLOW}, peer {p_uploads}/{N_SLOW})")

    def failed(st):
        return float(sum(c for s, c in st.items() if s != 200))

    sent = sum(s for s, _ in o_streams)
    scores = sum(r for _, r in o_streams)
    rows += [
        row(BENCH, "beside slow clients throughput", "req/s", o_rate, p_rate, True,
            beside + f"; ours also runs {N_STREAMS} WebSocket streams"),
        row(BENCH, "beside slow clients p99", "ms", o_p99, p_p99, False, beside),
        row(BENCH, "beside slow clients failed requests", "count", failed(o_st), failed(p_st), False,
            "non-200 or dropped; expected 0"),
        row(BENCH, "streams during load", "scores", float(scores), None, True,
            f"{N_STREAMS} real-time WebSocket streams sent {sent} chunks of 10 samples (one score each after the "
            "first second); peer has no streaming"),
    ]
    return rows


if __name__ == "__main__":
    from .common import main_for

    main_for(run)
