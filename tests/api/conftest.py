"""Fixtures of the API tests: a small registry of real bundles, apps over it, and a live uvicorn server."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from tests.helpers import LiveServer


@pytest.fixture(scope="session")
def registry_dir(tmp_path_factory, synthetic_windowset, synthetic_riemann):
    """``riemann`` versions 1 and 2 (same weights, distinct cards) and ``lda`` version 1."""
    import bci_brake as bb
    from bci_brake.bundle import save_to_registry

    root = tmp_path_factory.mktemp("registry")
    save_to_registry(synthetic_riemann, root, "riemann")
    save_to_registry(synthetic_riemann, root, "riemann")
    lda = bb.train(synthetic_windowset, pipeline="lda-haufe", random_state=0, progress=False)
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
def windows(synthetic_windowset) -> np.ndarray:
    """Six raw windows, float64 volts, card channel order, shape (6, 60, 200)."""
    return synthetic_windowset.X[:6].astype(np.float64)


@pytest.fixture(scope="module")
def client(registry_dir):
    """TestClient of an app over the registry, without an API key."""
    from fastapi.testclient import TestClient

    from api import create_app

    with TestClient(create_app(registry=registry_dir, max_body_bytes=2 * 1024 * 1024)) as c:
        yield c


@pytest.fixture(scope="module")
def live_server(registry_dir):
    """A real uvicorn on a free loopback port with API key ``test-key``; stopped after the module."""
    from api import create_app

    with LiveServer(create_app(registry=registry_dir, api_key="test-key")) as server:
        yield server
