"""/v1/models and /v1/models/{name}[@version]."""

from __future__ import annotations

import pytest


def test_list_models_gives_highest_version_and_all_versions(client, bundle):
    models = {m["name"]: m for m in client.get("/v1/models").json()["models"]}
    assert set(models) == {"riemann", "lda"}
    riemann = models["riemann"]
    assert riemann["version"] == 2 and riemann["versions"] == [1, 2] and riemann["model"] == "riemann@2"
    assert riemann["pipeline"] == "riemann-xdawn-ts"
    assert riemann["n_channels"] == 60 and riemann["sfreq"] == 200 and riemann["n_times"] == bundle.n_times
    assert riemann["window_s"] == pytest.approx(0.6) and riemann["context_s"] == pytest.approx(0.4)
    assert riemann["threshold"] == pytest.approx(bundle.threshold)


def test_model_card_is_the_full_card(client, bundle):
    card = client.get("/v1/models/riemann").json()
    assert card["ch_names"] == bundle.ch_names
    assert card["version"] == 2
    for key in ("pipeline", "sfreq", "model_sfreq", "window_spec", "preprocessing", "threshold", "files"):
        assert key in card


def test_version_pin(client):
    assert client.get("/v1/models/riemann@1").json()["version"] == 1
    assert client.get("/v1/models/lda@1").json()["name"] == "lda"


@pytest.mark.parametrize(
    ("path", "status", "fragment"),
    [
        ("/v1/models/nope", 404, "expected one of lda, riemann, got 'nope'"),
        ("/v1/models/riemann@9", 404, "expected one of 1, 2"),
        ("/v1/models/%2E%2E", 422, "model name: expected letters, digits"),
        ("/v1/models/..%2F..%2Fetc", 404, "Not Found"),  # an encoded slash never reaches a handler
        ("/v1/models/a%5Cb", 422, "got 'a\\\\b'"),
        ("/v1/models/riemann@x", 422, "model version: expected a positive integer"),
        ("/v1/models/riemann@0", 422, "model version: expected a positive integer"),
    ],
)
def test_bad_model_references(client, path, status, fragment):
    r = client.get(path)
    assert r.status_code == status, r.text
    assert fragment in r.json()["detail"]


def test_a_bundle_is_addressed_by_its_registry_directory(registry_dir, tmp_path):
    import shutil

    from fastapi.testclient import TestClient

    from api import create_app

    shutil.copytree(registry_dir / "riemann" / "1", tmp_path / "alias" / "3")  # the card still says riemann@1
    with TestClient(create_app(registry=tmp_path)) as c:
        card = c.get("/v1/models/alias").json()
        assert (card["name"], card["version"]) == ("alias", 3)
        assert c.get("/v1/models").json()["models"][0]["model"] == "alias@3"


def test_a_card_with_an_integer_past_64_bits_is_refused_and_the_others_listed(registry_dir, tmp_path):
    import json
    import shutil

    from fastapi.testclient import TestClient

    from api import create_app

    shutil.copytree(registry_dir, tmp_path, dirs_exist_ok=True)
    card = tmp_path / "lda" / "1" / "card.json"
    d = json.loads(card.read_text())
    card.write_text(json.dumps({**d, "training": {**d["training"], "duration_s": 10**20}}))  # JSON has no bound
    with TestClient(create_app(registry=tmp_path), raise_server_exceptions=False) as c:
        listed = c.get("/v1/models")
        assert listed.status_code == 200 and [m["model"] for m in listed.json()["models"]] == ["riemann@2"]
        assert c.get("/v1/models/lda").status_code == 404  # was a 500: the full card could not be written
        refused = c.get("/readyz").json()["refused"]
        assert [r["model"] for r in refused] == ["lda@1"]
        assert refused[0]["reason"] == (f"{card}: expected values JSON can carry (integers within 64 bits), got "
                                        "Integer exceeds 64-bit range")


def test_the_registry_is_read_once_at_start_up(tmp_path, synthetic_riemann):
    """As the README says: a version saved while the server runs is served after a restart, and one deleted
    meanwhile is served until then."""
    import shutil

    from fastapi.testclient import TestClient

    from api import create_app
    from bci_brake.bundle import save_to_registry

    save_to_registry(synthetic_riemann, tmp_path, "riemann")
    with TestClient(create_app(registry=tmp_path)) as c:
        save_to_registry(synthetic_riemann, tmp_path, "riemann")
        assert c.get("/v1/models/riemann").json()["version"] == 1
        assert c.get("/v1/models/riemann@2").status_code == 404
        shutil.rmtree(tmp_path / "riemann" / "1")
        assert c.get("/v1/models/riemann@1").json()["version"] == 1
    with TestClient(create_app(registry=tmp_path)) as c:
        assert c.get("/v1/models/riemann").json()["version"] == 2
        assert c.get("/v1/models/riemann@1").status_code == 404
