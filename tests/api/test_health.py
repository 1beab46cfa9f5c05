"""/healthz, /readyz, /metrics and registry loading (refusals, empty registries)."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from api import create_app

from .util import NPY, metric, npy_bytes


def test_healthz(client):
    r = client.get("/healthz")
    assert r.status_code == 200 and r.json() == {"status": "ok"}


def test_readyz_lists_loaded_models(client):
    r = client.get("/readyz")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ready"
    assert sorted(body["loaded"]) == ["lda@1", "riemann@1", "riemann@2"]
    assert body["refused"] == []


@pytest.mark.parametrize("make_root", [lambda tmp: tmp / "missing", lambda tmp: tmp])
def test_readyz_503_without_models(tmp_path, make_root):
    with TestClient(create_app(registry=make_root(tmp_path))) as c:
        assert c.get("/healthz").status_code == 200  # the server runs
        r = c.get("/readyz")
        assert r.status_code == 503
        assert r.json()["status"] == "not ready"
        assert r.json()["reason"].startswith("registry: expected")
        assert c.get("/v1/models").json() == {"models": []}


def test_tampered_bundle_is_refused_and_the_others_served(tampered_registry_dir, caplog, windows):
    with caplog.at_level("WARNING", logger="bci_brake.api"), TestClient(
        create_app(registry=tampered_registry_dir)
    ) as c:
        ready = c.get("/readyz").json()
        assert sorted(ready["loaded"]) == ["lda@1", "riemann@1"]
        [refusal] = ready["refused"]
        assert refusal["model"] == "riemann@2" and "sha256" in refusal["reason"]
        # the default version falls back to the highest one that loaded
        r = c.post("/v1/models/riemann/score?sfreq=200", content=npy_bytes(windows[:1]),
                   headers=NPY)
        assert r.status_code == 200 and r.json()["model"] == "riemann@1"
        assert c.get("/v1/models/riemann@2").status_code == 404
    assert any("refused model riemann@2" in rec.getMessage() for rec in caplog.records)


def test_metrics_count_requests_windows_and_models(client, windows):
    client.post("/v1/models/riemann/score?sfreq=200", content=npy_bytes(windows[:3]),
                headers=NPY)
    client.post("/v1/models/riemann/score", content=b"{}", headers={"content-type": "application/json"})
    client.get("/definitely/not/a/route")
    text = client.get("/metrics").text
    assert 'bci_brake_requests_total{method="POST",route="/v1/models/{name}/score",status="200"}' in text
    assert 'bci_brake_requests_total{method="POST",route="/v1/models/{name}/score",status="422"}' in text
    assert 'route="unmatched",status="404"' in text  # raw paths never become labels
    assert 'bci_brake_request_seconds_bucket{le="0.005",route="/v1/models/{name}/score"}' in text
    assert metric(text, 'bci_brake_windows_scored_total{model="riemann@2"}') >= 3
    assert metric(text, "bci_brake_models_loaded") == 3
    assert metric(text, "bci_brake_stream_connections") == 0


def test_each_app_has_its_own_metrics(registry_dir):
    with TestClient(create_app(registry=registry_dir)) as a, TestClient(create_app(registry=registry_dir)) as b:
        a.get("/healthz")
        assert 'route="/healthz"' in a.get("/metrics").text
        assert 'route="/healthz"' not in b.get("/metrics").text



def test_bundles_that_need_a_subject_reference_are_refused(registry_dir, monkeypatch):
    import api.registry
    from bci_brake.bundle import load_model

    def load_recentred_lda(path, identity=None):
        bundle = load_model(path, identity)
        if bundle.name == "lda":  # as a re-centred cross-subject model reports itself before set_reference
            bundle.estimator.needs_reference = True
        return bundle

    monkeypatch.setattr(api.registry, "load_model", load_recentred_lda)
    with TestClient(create_app(registry=registry_dir)) as c:
        ready = c.get("/readyz").json()
    assert sorted(ready["loaded"]) == ["riemann@1", "riemann@2"]
    assert ready["refused"][0]["model"] == "lda@1" and "set_reference" in ready["refused"][0]["reason"]


def test_probes_answer_head_as_get(client, tmp_path):
    """Load balancers and orchestrators probe with HEAD: the status of a GET, without its body."""
    for path in ("/healthz", "/readyz"):
        r = client.head(path)
        assert r.status_code == 200 and r.content == b""
    with TestClient(create_app(registry=tmp_path)) as c:
        assert c.head("/readyz").status_code == 503  # not ready: HEAD reports it as GET does
    assert not any("head" in ops for ops in client.get("/openapi.json").json()["paths"].values())
