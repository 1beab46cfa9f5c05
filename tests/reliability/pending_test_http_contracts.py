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
