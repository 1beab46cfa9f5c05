"""The OpenAPI document describes both request bodies, the responses and the errors."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def spec(client):
    return client.get("/openapi.json").json()


def test_routes_are_documented(spec):
    paths = spec["paths"]
    for path in ("/healthz", "/readyz", "/metrics", "/v1/models", "/v1/models/{name}", "/v1/models/{name}/score"):
        assert path in paths


def test_score_request_body_has_both_content_types(spec):
    body = spec["paths"]["/v1/models/{name}/score"]["post"]["requestBody"]
    assert body["required"] is True
    json_schema = body["content"]["application/json"]["schema"]
    assert {"windows", "window", "sfreq", "ch_names", "units"} <= set(json_schema["properties"])
    assert json_schema["properties"]["units"]["default"] == "uV"
    assert body["content"]["application/x-npy"]["schema"] == {"type": "string", "format": "binary"}
    assert "?sfreq=" in body["description"]


def test_score_responses_and_errors(spec):
    op = spec["paths"]["/v1/models/{name}/score"]["post"]
    assert set(op["responses"]) >= {"200", "401", "404", "413", "415", "422"}
    ok = op["responses"]["200"]["content"]["application/json"]["schema"]["$ref"]
    assert ok.endswith("/ScoreResponse")
    props = spec["components"]["schemas"]["ScoreResponse"]["properties"]
    assert set(props) == {"model", "p_brake", "i_eeg", "threshold", "quality"}
    err = op["responses"]["422"]["content"]["application/json"]["schema"]["$ref"]
    assert err.endswith("/ErrorResponse")
    params = {p["name"]: p for p in op["parameters"]}
    assert {"name", "sfreq", "units"} <= set(params)


def test_readyz_documents_503(spec):
    assert "503" in spec["paths"]["/readyz"]["get"]["responses"]


def test_security_schemes_only_with_a_key(registry_dir, client):
    from fastapi.testclient import TestClient

    from api import create_app

    assert "securitySchemes" not in client.get("/openapi.json").json().get("components", {})
    with TestClient(create_app(registry=registry_dir, api_key="k")) as keyed:
        spec = keyed.get("/openapi.json").json()
    schemes = spec["components"]["securitySchemes"]
    assert {s["type"] for s in schemes.values()} == {"apiKey", "http"}
    assert spec["paths"]["/v1/models/{name}/score"]["post"]["security"]
    assert "security" not in spec["paths"]["/healthz"]["get"]
