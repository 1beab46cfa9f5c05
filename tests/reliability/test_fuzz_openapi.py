"""Property-based fuzzing of the live API from its own OpenAPI document (schemathesis), bounded: valid and
invalid requests for every operation against a real uvicorn on 127.0.0.1, with and without the API key, never
answered with a server error. The WebSocket route is not in OpenAPI; its matrix is ``test_bad_inputs_ws.py``.
"""

from __future__ import annotations

import collections
import io

import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from .conftest import SECRET, live_server

#: Examples per operation and phase; 7 operations keep the whole module well under a minute.
MAX_EXAMPLES = 30

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def fuzz_server(rel_registry):
    from api import create_app

    with live_server(create_app(registry=rel_registry, api_key=SECRET, max_body_bytes=256 * 1024)) as server:
        served = server.get_openapi()
        assert served == _openapi()  # the fuzzed document is the one the live server publishes
        yield server


def _openapi() -> dict:
    """The keyed service's OpenAPI document (with its security schemes); it does not depend on the registry or
    on the key's value, so no server is needed to collect the tests."""
    from api import create_app

    return create_app(registry=None, api_key="placeholder").openapi()


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


_WINDOWS = np.random.default_rng(0).normal(size=(3, 60, 200)) * 10e-6
#: ``application/x-npy`` bodies (the document only says "binary"): good windows, the same cut short or padded,
#: small arrays of any dtype and shape, and noise behind the npy magic.
NPY_BODIES = st.one_of(
    st.builds(lambda n, dtype: _npy(_WINDOWS[:n].astype(dtype)), st.integers(1, 3),
              st.sampled_from([np.float32, np.float64])),
    st.builds(lambda cut, pad: _npy(_WINDOWS[:1].astype(np.float32))[:cut] + pad, st.integers(0, 48100),
              st.binary(max_size=16)),
    st.builds(_npy, hnp.arrays(st.sampled_from([np.float32, np.float64, np.int16, np.complex64, np.bool_]),
                               hnp.array_shapes(min_dims=0, max_dims=3, max_side=8))),
    st.builds(lambda tail: b"\x93NUMPY" + tail, st.binary(max_size=300)),
)
schemathesis.openapi.media_type("application/x-npy", NPY_BODIES)
schema = schemathesis.openapi.from_dict(_openapi())


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large])
def test_no_server_errors_with_the_key(case, fuzz_server):
    response = case.call(base_url=fuzz_server.url, headers={"X-API-Key": SECRET}, timeout=30)
    assert response.status_code < 500, (case.as_curl_command(), response.text[:500])
    if response.status_code >= 400:
        assert "detail" in response.json()


@schema.parametrize()
@settings(max_examples=10, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large])
def test_no_server_errors_and_no_secret_without_the_key(case, fuzz_server):
    response = case.call(base_url=fuzz_server.url, timeout=30)
    assert response.status_code < 500, (case.as_curl_command(), response.text[:500])
    if case.path.startswith("/v1"):  # 401, or routing's 404/405 for a path or method no route has
        assert response.status_code in (401, 404, 405), response.text[:300]
    assert SECRET not in response.text


def test_the_fuzzer_left_no_secret_in_the_server_logs(fuzz_server):
    logs = fuzz_server.logs.getvalue()
    requests = [ln for ln in logs.splitlines() if ln.startswith("uvicorn.access")]
    statuses = collections.Counter(ln.rsplit(" ", 1)[-1] for ln in requests)
    print(f"{len(requests)} fuzzed requests, by status: {dict(sorted(statuses.items()))}")
    assert len(requests) >= 7 * 10  # every operation was exercised
    assert SECRET not in logs
