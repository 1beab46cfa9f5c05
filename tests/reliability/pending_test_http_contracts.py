"""Contract violations of the HTTP API still open in modules owned by others (not collected: no ``test_``
prefix). Contract (DESIGN.md, HTTP; the OpenAPI schema of ScoreRequest): samples are JSON numbers; a wrong dtype
is a 422 naming the field.
"""

from __future__ import annotations

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient

URL = "/v1/models/riemann/score"


@pytest.fixture(scope="module")
def client(rel_registry):
    from api import create_app

    with TestClient(create_app(registry=rel_registry)) as c:
        yield c


@pytest.mark.parametrize("convert", [lambda uv: uv.astype(str), lambda uv: uv > 0], ids=["strings", "booleans"])
def test_json_samples_that_are_not_numbers_are_422(client, rel_bundle, raw_windows, convert):
    """api/decode.py ``windows_from_json``: ``np.asarray(doc["windows"], dtype=np.float64)`` converts numeric
    strings ("12.345") and booleans (true → 1.0 µV) to samples, so such bodies are scored (200)."""
    uv = np.round(raw_windows[:2] * 1e6, 3)
    doc = {"windows": convert(uv).tolist(), "sfreq": 200, "ch_names": rel_bundle.ch_names, "units": "uV"}
    r = client.post(URL, content=orjson.dumps(doc), headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert r.json()["field"] == "windows"


def test_websocket_messages_are_bounded_before_they_are_buffered(rel_registry, rel_bundle):
    """bci_brake/cli/serve.py: uvicorn runs with its WebSocket defaults (``ws_max_size`` 16 MiB, ``ws_max_queue``
    32), so while a connection's handler is busy the protocol layer buffers up to 32 messages of 16 MiB each,
    long before the app's 1 MiB ``max_chunk_bytes`` refuses them: one client grew the server by ~420 MB (745 →
    1166 MB RSS). Contract (api/routes/stream.py): "Memory per connection is that buffer plus one chunk (at most
    max_chunk_bytes)". Expected: serve passes ``ws_max_size`` ≈ max_chunk_bytes and a small ``ws_max_queue``."""
    import subprocess
    import sys
    import threading
    import time
    from pathlib import Path

    import httpx
    from websockets.sync.client import connect

    from .conftest import free_port

    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "bci_brake", "serve", "--registry", str(rel_registry), "--port",
                          str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def rss_mb():
        line = next(ln for ln in Path(f"/proc/{p.pid}/status").read_text().splitlines() if ln.startswith("VmRSS"))
        return int(line.split()[1]) / 1024

    try:
        for _ in range(600):
            try:
                if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.2)
        before = rss_mb()
        with connect(f"ws://127.0.0.1:{port}/v1/models/riemann/stream", max_size=None) as ws:
            ws.send(orjson.dumps({"sfreq": 200, "ch_names": rel_bundle.ch_names, "units": "V", "dtype": "float32",
                                  "step_s": 0.005}).decode())
            ws.recv()
            ws.send((np.random.default_rng(0).normal(size=(60, 4000)) * 1e-5).astype(np.float32).tobytes())
            big = b"\0" * (15 * 1024 * 1024)  # the handler is busy scoring 4000 windows meanwhile

            def flood():
                try:
                    for _ in range(31):
                        ws.send(big)
                except Exception:
                    pass

            threading.Thread(target=flood, daemon=True).start()
            peak = before
            for _ in range(40):
                time.sleep(0.25)
                peak = max(peak, rss_mb())
        assert peak - before < 150, f"server memory grew by {peak - before:.0f} MB for one connection"
    finally:
        p.terminate()
        p.wait(30)
