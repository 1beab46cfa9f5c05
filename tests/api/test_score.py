"""POST /v1/models/{name}/score: scores equal predict_proba; every client mistake is a 4xx naming the field."""

from __future__ import annotations

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from api import create_app
from bci_brake.units import to_volts

from .util import JSON, NPY, npy_bytes

URL = "/v1/models/riemann/score"


def post_json(client, body, url=URL):
    return client.post(url, content=orjson.dumps(body), headers=JSON)


def json_body(X, ch_names, **extra):
    return {"windows": (np.asarray(X) * 1e6).tolist(), "sfreq": 200, "ch_names": list(ch_names), **extra}


# -- scores ------------------------------------------------------------------------------------------------------
def test_json_scores_equal_predict_proba(client, bundle, windows):
    r = post_json(client, json_body(windows, bundle.ch_names))
    assert r.status_code == 200, r.text
    body = r.json()
    expected = bundle.predict_proba(to_volts(windows * 1e6, "uV"))
    np.testing.assert_array_equal(body["p_brake"], expected)
    assert body["model"] == "riemann@2"
    assert body["threshold"] == bundle.threshold
    assert body["i_eeg"] == (expected >= bundle.threshold).astype(int).tolist()
    assert body["quality"] == bundle.score(to_volts(windows * 1e6, "uV")).quality.tolist()


def test_json_channels_in_any_order_with_extras(client, bundle, windows):
    rng = np.random.default_rng(0)
    order = rng.permutation(len(bundle.ch_names))
    names = [bundle.ch_names[i] for i in order] + ["vEOG", "EMG"]
    sent = np.concatenate([windows[:, order], windows[:, :2] * 5], axis=1)
    r = post_json(client, json_body(sent, names))
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(r.json()["p_brake"], bundle.predict_proba(to_volts(windows * 1e6, "uV")))


def test_single_window_and_other_units(client, bundle, windows):
    body = {"window": (windows[0] * 1e3).tolist(), "sfreq": 200.0, "ch_names": bundle.ch_names, "units": "mV"}
    r = post_json(client, body)
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(r.json()["p_brake"], bundle.predict_proba(to_volts(windows[:1] * 1e3, "mV")))


def test_the_documented_request_model_as_dumped_is_scored(client, bundle, windows):
    # ScoreRequest's schema gives window and windows the default null: a client that writes the unused one as
    # null (as model_dump_json does) sends one field, not both
    from api.schemas import ScoreRequest

    body = ScoreRequest(window=(windows[0] * 1e6).tolist(), sfreq=200, ch_names=bundle.ch_names).model_dump_json()
    assert '"windows":null' in body
    r = client.post(URL, content=body, headers=JSON)
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(r.json()["p_brake"], bundle.predict_proba(to_volts(windows[:1] * 1e6, "uV")))
    r = post_json(client, {"windows": None, "window": None, "sfreq": 200, "ch_names": bundle.ch_names})
    assert r.status_code == 422 and "got neither" in r.json()["detail"]


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_npy_scores_equal_predict_proba_bit_for_bit(client, bundle, windows, dtype):
    X = windows.astype(dtype)
    r = client.post(URL, params={"sfreq": 200}, content=npy_bytes(X), headers=NPY)
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(r.json()["p_brake"], bundle.predict_proba(X))


def test_npy_2d_window_and_units_query(client, bundle, windows):
    r = client.post(URL, params={"sfreq": 200, "units": "uV"}, content=npy_bytes(windows[0] * 1e6), headers=NPY)
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(r.json()["p_brake"], bundle.predict_proba(to_volts(windows[:1] * 1e6, "uV")))


def test_pinned_version_and_other_model(client, windows):
    for ref in ("riemann@1", "lda"):
        r = client.post(f"/v1/models/{ref}/score", params={"sfreq": 200}, content=npy_bytes(windows), headers=NPY)
        assert r.status_code == 200 and r.json()["model"] == (ref if "@" in ref else "lda@1")


def test_large_bodies_are_scored_off_the_event_loop_identically(client, bundle, synthetic_windowset):
    X = synthetic_windowset.X[:20].astype(np.float64)  # 1.9 MB: above the inline limit, below the 2 MiB body limit
    r = client.post(URL, params={"sfreq": 200}, content=npy_bytes(X), headers=NPY)
    assert r.status_code == 200
    np.testing.assert_array_equal(r.json()["p_brake"], bundle.predict_proba(X))


# -- 422: what is wrong is named -----------------------------------------------------------------------------
def _json_case(name, bundle, windows):
    names = list(bundle.ch_names)
    uv = (windows[:2] * 1e6).tolist()
    cases = {
        "missing channels": ({"windows": np.asarray(uv)[:, 2:].tolist(), "sfreq": 200, "ch_names": names[2:]},
                             "ch_names", "missing Fp1, Fpz"),
        "duplicate channels": ({"windows": uv, "sfreq": 200, "ch_names": names[:-1] + ["Cz"]},
                               "ch_names", "duplicates Cz"),
        "wrong sfreq": ({"windows": uv, "sfreq": 250, "ch_names": names}, "sfreq", "expected 200 Hz, got 250 Hz"),
        "wrong length": ({"windows": np.asarray(uv)[:, :, :150].tolist(), "sfreq": 200, "ch_names": names},
                         "windows", "expected 200 samples per window, got 150"),
        "null sample": ({"windows": [[[None] + row[1:] for row in w] for w in uv], "sfreq": 200, "ch_names": names},
                        "windows", "NaN/Inf"),
        "volts sent as µV": ({"windows": (windows[:2]).tolist(), "sfreq": 200, "ch_names": names},
                             "windows", "were volts passed as microvolts"),
        "µV sent as V": ({"windows": uv, "sfreq": 200, "ch_names": names, "units": "V"},
                         "windows", "were microvolts passed as volts"),
        "ragged": ({"windows": [uv[0], uv[1][:-1]], "sfreq": 200, "ch_names": names},
                   "windows", "ragged"),
        "strings": ({"windows": "abc", "sfreq": 200, "ch_names": names}, "windows", "got strings"),
        "numeric strings": ({"windows": np.asarray(uv).astype(str).tolist(), "sfreq": 200, "ch_names": names},
                            "windows", "expected JSON numbers, got strings"),
        "booleans": ({"windows": (np.asarray(uv) > 0).tolist(), "sfreq": 200, "ch_names": names},
                     "windows", "expected JSON numbers, got booleans"),
        "objects": ({"windows": [[[{"v": 1}] * 200] * 60] * 2, "sfreq": 200, "ch_names": names},
                    "windows", "got non-numeric values"),
        "2-D windows": ({"windows": uv[0], "sfreq": 200, "ch_names": names}, "windows", "expected 3 dimensions"),
        "unknown field": ({"windows": uv, "sfreq": 200, "ch_names": names, "subject": "01"},
                          "subject", "expected only the fields"),
        "missing sfreq": ({"windows": uv, "ch_names": names}, "sfreq", "the field is required"),
        "missing ch_names": ({"windows": uv, "sfreq": 200}, "ch_names", "the field is required"),
        "both window and windows": ({"windows": uv, "window": uv[0], "sfreq": 200, "ch_names": names},
                                    "windows", "got both"),
        "no windows": ({"sfreq": 200, "ch_names": names}, "windows", "got neither"),
        "bad units": ({"windows": uv, "sfreq": 200, "ch_names": names, "units": "microvolt"},
                      "units", "expected one of"),
        "ch_names count": ({"windows": uv, "sfreq": 200, "ch_names": names + ["EMG"]}, "ch_names",
                           "expected 60 names (one per channel row sent), got 61"),
        "ch_names type": ({"windows": uv, "sfreq": 200, "ch_names": "Cz"}, "ch_names", "a list of channel names"),
        "sfreq type": ({"windows": uv, "sfreq": "fast", "ch_names": names}, "sfreq", "a positive finite number"),
        "sfreq numeric string": ({"windows": uv, "sfreq": "200", "ch_names": names}, "sfreq",
                                 "expected a positive finite number, got '200'"),
        "sfreq boolean": ({"windows": uv, "sfreq": True, "ch_names": names}, "sfreq",
                          "expected a positive finite number, got True"),
        "no windows in batch": ({"windows": [], "sfreq": 200, "ch_names": names}, "windows", "expected 3 dimensions"),
    }
    return cases[name]


@pytest.mark.parametrize("case", [
    "missing channels", "duplicate channels", "wrong sfreq", "wrong length", "null sample", "volts sent as µV",
    "µV sent as V", "ragged", "strings", "numeric strings", "booleans", "objects", "2-D windows", "unknown field",
    "missing sfreq", "missing ch_names",
    "both window and windows", "no windows", "bad units", "ch_names count", "ch_names type", "sfreq type",
    "sfreq numeric string", "sfreq boolean",
    "no windows in batch",
])
def test_json_errors_are_422_naming_the_field(client, bundle, windows, case):
    body, field, fragment = _json_case(case, bundle, windows)
    r = post_json(client, body)
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field
    assert fragment in r.json()["detail"]


@pytest.mark.parametrize(("raw", "fragment"), [
    (b'{"windows": [[[1e999]]], "sfreq": 200, "ch_names": ["Cz"]}', "infinity"),
    (b'{"windows": ', "invalid JSON"),
    (b"[1, 2]", "expected a JSON object, got list"),
])
def test_malformed_json_is_422(client, raw, fragment):
    r = client.post(URL, content=raw, headers=JSON)
    assert r.status_code == 422 and fragment in r.json()["detail"]


def test_query_parameters_are_refused_for_json(client, bundle, windows):
    r = client.post(URL, params={"sfreq": 200}, content=orjson.dumps(json_body(windows, bundle.ch_names)),
                    headers=JSON)
    assert r.status_code == 422 and r.json()["field"] == "sfreq"


@pytest.mark.parametrize(("make", "params", "field", "fragment"), [
    (lambda X: npy_bytes(X), {}, "sfreq", "?sfreq= query parameter"),
    (lambda X: npy_bytes(X), {"sfreq": 100}, "sfreq", "expected 200 Hz, got 100 Hz"),
    (lambda X: npy_bytes(X), {"sfreq": "abc"}, "sfreq", "valid number"),
    (lambda X: npy_bytes(X[:, :59]), {"sfreq": 200}, "windows", "expected 60 channels in the model card's order"),
    (lambda X: npy_bytes(X[:, :, :100]), {"sfreq": 200}, "windows", "expected 200 samples per window"),
    (lambda X: npy_bytes(X[0, 0]), {"sfreq": 200}, "windows", "expected shape"),
    (lambda X: npy_bytes(np.where(np.arange(200) == 7, np.nan, X)), {"sfreq": 200}, "windows", "NaN/Inf"),
    (lambda X: npy_bytes(np.where(np.arange(200) == 7, np.inf, X)), {"sfreq": 200}, "windows", "NaN/Inf"),
    (lambda X: npy_bytes(X * 1e6), {"sfreq": 200}, "windows", "were microvolts passed as volts"),
    (lambda X: npy_bytes((X * 1e6).astype(np.int16)), {"sfreq": 200}, "windows", "float32 or float64"),
    (lambda X: npy_bytes(X)[:-10], {"sfreq": 200}, "body", "truncated"),
    (lambda X: npy_bytes(X)[:-10] + b"\x00" * 1000, {"sfreq": 200}, "body", "bytes of array data"),
    (lambda X: b"\x93NUMPY garbage", {"sfreq": 200}, "body", "unreadable"),
    (lambda X: npy_bytes(np.array([{"a": 1}], dtype=object)), {"sfreq": 200}, "windows", "got object"),
    (lambda X: npy_bytes(np.zeros(3))[:8], {"sfreq": 200}, "body", "unreadable"),
    (lambda X: npy_bytes(X), {"sfreq": 200, "units": "volts"}, "units", "expected one of"),
])
def test_npy_errors_are_422_naming_the_field(client, windows, make, params, field, fragment):
    r = client.post(URL, params=params, content=make(windows[:2]), headers=NPY)
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field
    assert fragment in r.json()["detail"]


def test_unknown_model_is_404_and_bad_name_422(client, windows):
    r = client.post("/v1/models/nope/score", params={"sfreq": 200}, content=npy_bytes(windows), headers=NPY)
    assert r.status_code == 404 and "nope" in r.json()["detail"]
    r = client.post("/v1/models/.riemann/score", params={"sfreq": 200}, content=npy_bytes(windows), headers=NPY)
    assert r.status_code == 422 and r.json()["field"] == "model name"


@pytest.mark.parametrize("content_type", ["text/plain", "application/octet-stream", None])
def test_other_content_types_are_415(client, content_type):
    headers = {"content-type": content_type} if content_type else {}
    r = client.post(URL, content=b"x", headers=headers)
    assert r.status_code == 415 and "application/x-npy" in r.json()["detail"]


def test_body_limit_413_by_content_length_and_by_counting(client, windows):
    big = npy_bytes(np.zeros((24, 60, 200)))  # 2.3 MB > the fixture's 2 MiB limit
    r = client.post(URL, params={"sfreq": 200}, content=big, headers=NPY)
    assert r.status_code == 413 and "at most 2097152 bytes" in r.json()["detail"]

    def chunks():  # no Content-Length: the server counts as the body arrives
        for lo in range(0, len(big), 65536):
            yield big[lo : lo + 65536]

    r = client.post(URL, params={"sfreq": 200}, content=chunks(), headers=NPY)
    assert r.status_code == 413 and r.json()["field"] == "body"
    assert 'route="/v1/models/{name}/score",status="413"' in client.get("/metrics").text


def test_method_not_allowed_keeps_the_error_shape(client):
    r = client.get(URL)
    assert r.status_code == 405 and set(r.json()) == {"detail"}


# -- never a 500 for client input -------------------------------------------------------------------------------
_json_values = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=False, allow_infinity=False)
    | st.integers(-(2**63), 2**63 - 1) | st.text(max_size=5),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
)


@settings(max_examples=150, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.dictionaries(
    st.sampled_from(["windows", "window", "sfreq", "ch_names", "units", "other"]), _json_values, max_size=5,
))
def test_arbitrary_json_never_gives_a_server_error(client, body):
    r = client.post(URL, content=orjson.dumps(body), headers=JSON)
    assert r.status_code == 422, (body, r.text)
    assert isinstance(r.json()["detail"], str)


@settings(max_examples=60, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300), sfreq=st.one_of(st.none(), st.sampled_from(["200", "-1", "nan", "x"])))
def test_arbitrary_npy_bodies_never_give_a_server_error(client, data, sfreq):
    params = {} if sfreq is None else {"sfreq": sfreq}
    r = client.post(URL, params=params, content=b"\x93NUMPY" + data, headers=NPY)
    assert r.status_code == 422, r.text


# -- API key ----------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def keyed(registry_dir):
    with TestClient(create_app(registry=registry_dir, api_key="s3cret-key")) as c:
        yield c


@pytest.mark.parametrize("headers", [{}, {"X-API-Key": "wrong"}, {"Authorization": "Bearer wrong"},
                                     {"Authorization": "Basic s3cret-key"}])
def test_v1_routes_need_the_key(keyed, headers, windows):
    for method, path in (("GET", "/v1/models"), ("GET", "/v1/models/riemann"), ("POST", URL)):
        r = keyed.request(method, path, headers={**headers, **NPY}, params={"sfreq": 200},
                          content=npy_bytes(windows[:1]) if method == "POST" else None)
        assert r.status_code == 401, (method, path, r.text)
        assert r.headers["www-authenticate"] == "Bearer"
        assert "s3cret-key" not in r.text


@pytest.mark.parametrize("headers", [{"X-API-Key": "s3cret-key"}, {"Authorization": "Bearer s3cret-key"}])
def test_the_key_opens_v1_routes(keyed, headers, windows):
    assert keyed.get("/v1/models", headers=headers).status_code == 200
    r = keyed.post(URL, params={"sfreq": 200}, content=npy_bytes(windows[:1]), headers={**headers, **NPY})
    assert r.status_code == 200


def test_probes_and_metrics_need_no_key(keyed):
    for path in ("/healthz", "/readyz", "/metrics"):
        assert keyed.get(path).status_code == 200


def test_no_cors_headers_by_default(client):
    r = client.options(URL, headers={"Origin": "https://evil.example", "Access-Control-Request-Method": "POST"})
    assert "access-control-allow-origin" not in r.headers


def test_server_faults_are_a_plain_500_logged_without_the_body(registry_dir, windows, monkeypatch, caplog):
    from bci_brake.bundle import ModelBundle

    def broken(bundle, X, **kwargs):
        raise RuntimeError("scorer exploded")

    monkeypatch.setattr(ModelBundle, "score", broken)
    body = npy_bytes(windows[:1])
    with caplog.at_level("ERROR", logger="bci_brake.api"), TestClient(
        create_app(registry=registry_dir), raise_server_exceptions=False
    ) as c:
        r = c.post(URL, params={"sfreq": 200}, content=body, headers=NPY)
    assert r.status_code == 500 and r.json() == {"detail": "internal server error"}
    [record] = [rec for rec in caplog.records if rec.name == "bci_brake.api" and rec.levelname == "ERROR"]
    assert "POST /v1/models/riemann/score" in record.getMessage() and "scorer exploded" in record.getMessage()
    assert repr(body[:40]) not in caplog.text
