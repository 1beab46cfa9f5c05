"""Fixtures of the API tests: a small registry of real bundles, apps over it, and a live uvicorn server."""

from __future__ import annotations

import shutil
import socket
import threading
import time

import numpy as np
import pytest

from tests.helpers import make_recording


@pytest.fixture(scope="session")
def api_windowset():
    """Labelled raw windows of two synthetic subjects with an ERP after each emergency."""
    import bci_brake as bb

    recs = [make_recording(duration_s=150, seed=s, subject=f"0{s + 1}", erp_uv=8.0) for s in range(2)]
    return bb.extract_windows(recs, bb.WindowSpec())


@pytest.fixture(scope="session")
def registry_dir(tmp_path_factory, api_windowset):
    """``riemann`` versions 1 and 2 (same weights, distinct cards) and ``lda`` version 1."""
    import bci_brake as bb
    from bci_brake.bundle import save_to_registry

    root = tmp_path_factory.mktemp("registry")
    riemann = bb.train(api_windowset, pipeline="riemann-xdawn-ts", random_state=0, progress=False)
    save_to_registry(riemann, root, "riemann")
    save_to_registry(riemann, root, "riemann")
    lda = bb.train(api_windowset, pipeline="lda-haufe", random_state=0, progress=False)
    save_to_registry(lda, root, "lda")
    return root


@pytest.fixture(scope="session")
def tampered_registry_dir(tmp_path_factory, registry_dir):
    """A copy of the registry whose ``riemann@2`` weights were modified after training."""
    root = tmp_path_factory.mktemp("tampered") / "registry"
    shutil.copytree(registry_dir, root)
    weights = root / "riemann" / "2" / "model.skops"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0xFF
    weights.write_bytes(bytes(data))
    return root


@pytest.fixture(scope="session")
def bundle(registry_dir):
    """The in-process twin of the served ``riemann`` model."""
    from bci_brake.bundle import load_model

    return load_model(registry_dir / "riemann" / "2")


@pytest.fixture(scope="session")
def windows(api_windowset) -> np.ndarray:
    """Six raw windows, float64 volts, card channel order, shape (6, 60, 200)."""
    return api_windowset.X[:6].astype(np.float64)


@pytest.fixture(scope="module")
def client(registry_dir):
    """TestClient of an app over the registry, without an API key."""
    from fastapi.testclient import TestClient

    from api import create_app

    with TestClient(create_app(registry=registry_dir, max_body_bytes=2 * 1024 * 1024)) as c:
        yield c


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveServer:
    """uvicorn serving an app on 127.0.0.1 in a background thread."""

    def __init__(self, app):
        import uvicorn

        self.app = app
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning", lifespan="on")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> LiveServer:
        self.thread.start()
        deadline = time.monotonic() + 60
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(30)


@pytest.fixture(scope="module")
def live_server(registry_dir):
    """A real uvicorn on a free loopback port with API key ``test-key``; stopped after the module."""
    from api import create_app

    with LiveServer(create_app(registry=registry_dir, api_key="test-key")) as server:
        yield server
