"""Bad-input matrix of the REST API: every client mistake is a 4xx (never a 5xx) with the uniform body
``{"detail": "what: expected X, got Y", "field": "what"}``; flat and saturated windows are scored and flagged.

``tests/api/test_score.py`` holds the per-field JSON and npy error cases (missing/duplicate channels, wrong
sfreq/length, NaN, µV/V in both directions, ragged, unknown/missing fields, 413, 415, arbitrary bodies); this
table adds the remaining inputs of each category, model names that try to be paths, content-type spellings and
registries that are missing, empty, corrupt or tampered with.
"""

from __future__ import annotations

import gzip
import io
import json
import shutil

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient

from .conftest import flip_byte

URL = "/v1/models/riemann/score"
JSON = {"content-type": "application/json"}
NPY = {"content-type": "application/x-npy"}
LIMIT = 1024 * 1024


def npy(X, version=None) -> bytes:
    from numpy.lib import format as npy_format

    buf = io.BytesIO()
    npy_format.write_array(buf, np.asarray(X), version=version, allow_pickle=False)
    return buf.getvalue()


def forged_npy(header: str, data: bytes = b"") -> bytes:
    """A .npy v1.0 file with the literal `header` dict (padded as numpy pads it) and `data` after it."""
    text = header.encode("latin1")
    pad = 64 - (10 + len(text) + 1) % 64
    text += b" " * pad + b"\n"
    return b"\x93NUMPY\x01\x00" + len(text).to_bytes(2, "little") + text + data


@pytest.fixture(scope="module")
def client(rel_registry):
    from api import create_app

    with TestClient(create_app(registry=rel_registry, max_body_bytes=LIMIT)) as c:
        yield c


@pytest.fixture(scope="module")
def names(rel_bundle):
    return list(rel_bundle.ch_names)


@pytest.fixture(scope="module")
def uv(raw_windows):
    """Two windows in µV with three decimals, as a client types them, shape (2, 60, 200)."""
    return np.round(raw_windows[:2] * 1e6, 3)


def body(uv, names, **fields) -> bytes:
    doc = {"windows": np.asarray(uv).tolist(), "sfreq": 200, "ch_names": names, "units": "uV"}
    doc.update(fields)
    return orjson.dumps({k: v for k, v in doc.items() if v is not ...})


def _with_sample(uv, value):
    """`uv` (n, channels, times) with `value` (a JSON null, a boolean, a number) at window 0, row 0, sample 5."""
    out = np.asarray(uv).astype(object)
    out[0, 0, 5] = value
    return out


#: A JSON value nested 1000 levels deep: orjson reads it, Python's repr of it exceeds the recursion limit.
DEEP = b"[" * 1000 + b"1" + b"]" * 1000


def _rename(names, i, new):
    names = list(names)
    names[i] = new
    return names


#: id → (build (content, headers, params) from (uv, names, V windows), status, field, detail fragment).
CASES = {
    # JSON syntax
    "empty body": (lambda uv, n, X: (b"", JSON, {}), 422, "body", "invalid JSON"),
    "NaN literal": (lambda uv, n, X: (body(uv, n).replace(b"[", b"[NaN,", 1), JSON, {}), 422, "body", "invalid JSON"),
    "Infinity literal": (lambda uv, n, X: (body(uv, n).replace(b"]", b",Infinity]", 1), JSON, {}), 422, "body",
                         "invalid JSON"),
    "byte order mark": (lambda uv, n, X: (b"\xef\xbb\xbf" + body(uv, n), JSON, {}), 422, "body", "invalid JSON"),
    "nested 2000 deep": (lambda uv, n, X: (b'{"windows": ' + b"[" * 2000 + b"]" * 2000 + b"}", JSON, {}), 422, "body",
                         "invalid JSON"),
    "a JSON string": (lambda uv, n, X: (b'"windows"', JSON, {}), 422, "body", "expected a JSON object, got str"),
    "Latin-1 bytes": (lambda uv, n, X: (body(uv, n).replace(b'"Cz"', b'"C\xe9"'), JSON, {}), 422, "body",
                      "invalid JSON"),
    # JSON fields
    "sfreq nested 1000 deep": (lambda uv, n, X: (body(uv, n).replace(b'"sfreq":200', b'"sfreq":' + DEEP), JSON, {}),
                               422, "sfreq", "expected a positive finite number, got [[[[...]]]]"),
    "units nested 1000 deep": (lambda uv, n, X: (body(uv, n).replace(b'"units":"uV"', b'"units":' + DEEP), JSON,
                                                 {}), 422, "units", "expected one of V, mV, uV, µV, nV, got [[[["),
    "sfreq 800 kB long": (lambda uv, n, X: (body(uv, n, sfreq="9" * 800_000), JSON, {}), 422, "sfreq",
                              "expected a positive finite number, got '999999"),
    "windows as an object": (lambda uv, n, X: (body(uv, n, windows={"a": 1}), JSON, {}), 422, "windows",
                             "windows: expected"),
    "3-D array as window": (lambda uv, n, X: (body(uv, n, windows=..., window=uv.tolist()), JSON, {}), 422, "window",
                            "expected 2 dimensions [n_channels][n_times], got 3"),
    "numeric strings as samples": (lambda uv, n, X: (body(uv.astype(str), n), JSON, {}), 422, "windows",
                                   "expected JSON numbers, got strings"),
    "booleans as samples": (lambda uv, n, X: (body(uv > 0, n), JSON, {}), 422, "windows",
                            "expected JSON numbers, got booleans"),
    "a boolean among the samples": (lambda uv, n, X: (body(_with_sample(uv, True), n), JSON, {}), 422, "windows",
                                    "expected JSON numbers, got booleans among them"),
    "objects as samples": (lambda uv, n, X: (body(np.full((2, 60, 200), None), n).replace(b"null", b'{"v":1}'), JSON,
                                             {}), 422, "windows", "expected JSON numbers, got non-numeric values"),
    "sfreq 200.5": (lambda uv, n, X: (body(uv, n, sfreq=200.5), JSON, {}), 422, "sfreq",
                    "expected 200 Hz, got 200.5 Hz"),
    "sfreq 0": (lambda uv, n, X: (body(uv, n, sfreq=0), JSON, {}), 422, "sfreq", "expected a positive finite "
                                                                                 "number, got 0"),
    "sfreq negative": (lambda uv, n, X: (body(uv, n, sfreq=-200), JSON, {}), 422, "sfreq",
                       "expected a positive finite number"),
    "sfreq null": (lambda uv, n, X: (body(uv, n, sfreq=None), JSON, {}), 422, "sfreq",
                   "expected a positive finite number, got None"),
    "sfreq as a list": (lambda uv, n, X: (body(uv, n, sfreq=[200]), JSON, {}), 422, "sfreq", "expected a positive"),
    "sfreq true": (lambda uv, n, X: (body(uv, n, sfreq=True), JSON, {}), 422, "sfreq",
                   "expected a positive finite number, got True"),
    "sfreq numeric string": (lambda uv, n, X: (body(uv, n, sfreq="200"), JSON, {}), 422, "sfreq",
                             "expected a positive finite number, got '200'"),
    "units null": (lambda uv, n, X: (body(uv, n, units=None), JSON, {}), 422, "units", "expected one of V, mV, uV"),
    "units MV (megavolts)": (lambda uv, n, X: (body(uv, n, units="MV"), JSON, {}), 422, "units", "got 'MV'"),
    "µV values declared mV": (lambda uv, n, X: (body(uv, n, units="mV"), JSON, {}), 422, "windows",
                              "were microvolts passed as volts"),
    "nV values declared µV": (lambda uv, n, X: (body(uv * 1e3, n, units="uV"), JSON, {}), 422, "windows",
                              "were microvolts passed as volts"),
    # channels
    "NaN in a channel the model does not read": (
        lambda uv, n, X: (body(np.concatenate([uv, np.full((2, 1, 200), None)], 1), [*n, "X1"]), JSON, {}), 422,
        "windows", "expected finite values, got NaN/Inf (first at window 0, channel 'X1' (row 60 as sent), sample 0)"),
    "NaN named as sent, channels reversed": (
        lambda uv, n, X: (body(_with_sample(uv[:, ::-1], None), n[::-1]), JSON, {}), 422, "windows",
        "(first at window 0, channel 'O2' (row 0 as sent), sample 5)"),
    "5 V named as sent, channels reversed": (
        lambda uv, n, X: (body(_with_sample(uv[:, ::-1], 5e6), n[::-1]), JSON, {}), 422, "windows",
        "got 5 V at window 0, channel 'O2' (row 0 as sent), sample 5"),
    "Cz twice under two spellings": (lambda uv, n, X: (body(uv, _rename(n, 0, "CZ")), JSON, {}), 422, "ch_names",
                                     "expected unique names, got duplicates Cz"),
    "numbered electrodes": (lambda uv, n, X: (body(uv, [f"E{i}" for i in range(60)]), JSON, {}), 422, "ch_names",
                            "expected 60 channels, got 0: missing Fp1, Fpz, Fp2, AF3, AF4, F7, F5, F3 (+52 more)"),
    "another cap (Iz for Fpz)": (lambda uv, n, X: (body(uv, _rename(n, 1, "Iz")), JSON, {}), 422, "ch_names",
                                 "expected 60 channels, got 59: missing Fpz"),
    "50000 channel names": (lambda uv, n, X: (body(uv[:, :, :1], [*n, *(f"x{i}" for i in range(50_000))]), JSON, {}),
                            422, "ch_names", "ch_names: expected at most 1024 channel names, got 50060"),
    "a channel name of 100 kB": (lambda uv, n, X: (body(uv, _rename(n, 59, "x" * 100_000)), JSON, {}), 422,
                                 "ch_names", "ch_names: expected names of at most 64 characters, got one of 100000"),
    "channel names not strings": (lambda uv, n, X: (body(uv, list(range(60))), JSON, {}), 422, "ch_names",
                                  "expected a list of channel names, got 0 (int) at position 0"),
    "one channel name not a string": (lambda uv, n, X: (body(uv, [*n[:59], 7]), JSON, {}), 422, "ch_names",
                                      "expected a list of channel names, got 7 (int) at position 59"),
    "no channel names": (lambda uv, n, X: (body(uv, []), JSON, {}), 422, "ch_names",
                         "expected 60 names (one per channel row sent), got 0"),
    "channel names null": (lambda uv, n, X: (body(uv, None), JSON, {}), 422, "ch_names",
                           "expected a list of channel names, got NoneType"),
    # lengths and rates
    "window at 250 Hz": (lambda uv, n, X: (body(np.repeat(uv, 5, axis=2)[:, :, ::4], n, sfreq=250), JSON, {}), 422,
                         "sfreq", "expected 200 Hz, got 250 Hz"),
    "window one sample long": (lambda uv, n, X: (body(uv[:, :, :1], n), JSON, {}), 422, "windows",
                               "expected 200 samples per window, got 1"),
    "window one sample longer": (lambda uv, n, X: (body(np.concatenate([uv, uv[:, :, :1]], 2), n), JSON, {}), 422,
                                 "windows", "expected 200 samples per window, got 201"),
    # npy
    "npy structured dtype": (lambda uv, n, X: (npy(np.zeros((60, 200), dtype=[("a", "<f4")])), NPY, {"sfreq": 200}),
                             422, "windows", "expected float32 or float64 samples"),
    "npy complex": (lambda uv, n, X: (npy(X.astype(np.complex64)), NPY, {"sfreq": 200}), 422, "windows",
                    "expected float32 or float64 samples, got complex64"),
    "npy 0-d": (lambda uv, n, X: (npy(np.float32(1e-5)), NPY, {"sfreq": 200}), 422, "windows",
                "expected shape (n_windows, 60, 200) or (60, 200), got ()"),
    "npy no windows": (lambda uv, n, X: (npy(X[:0]), NPY, {"sfreq": 200}), 422, "windows",
                       "expected at least one window, got 0"),
    "npy channels last": (lambda uv, n, X: (npy(X.transpose(0, 2, 1)), NPY, {"sfreq": 200}), 422, "windows",
                          "expected 60 channels in the model card's order, got 200"),
    "npy forged 10^12-element shape": (lambda uv, n, X: (forged_npy("{'descr': '<f4', 'fortran_order': False, "
                                                                    "'shape': (10000, 10000, 10000), }", b"\0" * 64),
                                                         NPY, {"sfreq": 200}),
                                       422, "body", "expected 4000000000000 bytes of array data"),
    "npy negative dimensions": (lambda uv, n, X: (forged_npy("{'descr': '<f8', 'fortran_order': False, "
                                                            "'shape': (-2, -60, 200), }", X.astype("<f8").tobytes()),
                                                 NPY, {"sfreq": 200}),
                                422, "body", "expected an array shape of non-negative integers, got (-2, -60, 200)"),
    "npy empty shape with a 2**64 dimension": (lambda uv, n, X: (forged_npy(f"{{'descr': '<f8', 'fortran_order': "
                                                                         f"False, 'shape': (0, {2**64}), }}"),
                                                              NPY, {"sfreq": 200}),
                                               422, "body", "expected an array of fewer than 2**63 bytes"),
    "npy empty shape whose other dimensions overflow": (
        lambda uv, n, X: (forged_npy(f"{{'descr': '<f8', 'fortran_order': False, 'shape': (0, 60, {2**62}), }}"),
                          NPY, {"sfreq": 200}),
        422, "body", "expected an array of fewer than 2**63 bytes, got shape (0, 60, 4611686018427387904)"),
    "npy boolean dimension": (lambda uv, n, X: (forged_npy("{'descr': '<f8', 'fortran_order': False, "
                                                          "'shape': (True, 60, 200), }", X[:1].astype("<f8").tobytes()),
                                               NPY, {"sfreq": 200}),
                              422, "body", "expected an array shape of non-negative integers, got (True, 60, 200)"),
    "npy float16": (lambda uv, n, X: (npy(X.astype(np.float16)), NPY, {"sfreq": 200}), 422, "windows",
                    "expected float32 or float64 samples, got float16"),
    "npy header not a dict": (lambda uv, n, X: (forged_npy("[1, 2, 3]"), NPY, {"sfreq": 200}), 422, "body",
                              "expected an array in .npy format"),
    "npy plain bytes": (lambda uv, n, X: (b"\x00\x01" * 100, NPY, {"sfreq": 200}), 422, "body",
                        "expected an array in .npy format"),
    "npy in µV declared V": (lambda uv, n, X: (npy(uv), NPY, {"sfreq": 200}), 422, "windows",
                             "were microvolts passed as volts"),
    "npy with one sample of 1e80 V": (lambda uv, n, X: (npy(np.where((np.arange(X.size) == 9).reshape(X.shape), 1e80, X)), NPY,
                                                        {"sfreq": 200}),
                                      422, "windows", "expected samples within ±1 V (beyond any EEG amplifier's "
                                                      "range), got 1e+80 V at window 0, channel 0, sample 9"),
    "npy in V declared µV": (lambda uv, n, X: (npy(X), NPY, {"sfreq": 200, "units": "µV"}), 422, "windows",
                             "were volts passed as microvolts"),
    "npy sfreq nan": (lambda uv, n, X: (npy(X), NPY, {"sfreq": "nan"}), 422, "sfreq", "expected a positive "
                                                                                      "finite number"),
    "npy sfreq inf": (lambda uv, n, X: (npy(X), NPY, {"sfreq": "inf"}), 422, "sfreq", "expected a positive "
                                                                                      "finite number"),
    "npy sfreq 1e400": (lambda uv, n, X: (npy(X), NPY, {"sfreq": "1e400"}), 422, "sfreq", "expected a positive "
                                                                                          "finite number"),
    "npy sfreq 0": (lambda uv, n, X: (npy(X), NPY, {"sfreq": "0"}), 422, "sfreq", "expected a positive finite "
                                                                                  "number, got 0"),
    "npy units empty": (lambda uv, n, X: (npy(X), NPY, {"sfreq": 200, "units": ""}), 422, "units",
                        "expected one of V, mV, uV"),
    "npy units in the body's place": (lambda uv, n, X: (npy(X), NPY, {"sfreq": 200, "units": "counts"}), 422, "units",
                                      "expected one of V, mV, uV"),
    # repeated query parameters (the last was read: µV windows scored as volts)
    "npy units twice": (lambda uv, n, X: (npy(X), NPY, [("sfreq", 200), ("units", "uV"), ("units", "V")]), 422,
                        "units", "units: expected one query parameter, got 2 ('uV', 'V')"),
    "npy sfreq twice": (lambda uv, n, X: (npy(X), NPY, [("sfreq", 250), ("sfreq", 200)]), 422, "sfreq",
                        "sfreq: expected one query parameter, got 2 ('250', '200')"),
    # unknown query parameters (ignored: a misspelt ?unit=uV scored the windows in the default units)
    "npy units misspelt": (lambda uv, n, X: (npy(uv), NPY, {"sfreq": 200, "unit": "uV"}), 422, "unit",
                           "unit: expected only the query parameters sfreq, units, got 'unit'"),
    "JSON with a query parameter": (lambda uv, n, X: (body(uv, n), JSON, {"unit": "uV"}), 422, "unit",
                                    "unit: expected only the query parameters sfreq, units, got 'unit'"),
    "query parameter 5000 characters long": (lambda uv, n, X: (npy(X), NPY, {"sfreq": 200, "x" * 5000: "1"}), 422,
                                             "query", "query: expected only the query parameters sfreq, units, "
                                             "got 'xxxxxxxx"),
    # content types and sizes
    "form-encoded body": (lambda uv, n, X: (b"windows=1", {"content-type": "application/x-www-form-urlencoded"}, {}),
                          415, "content-type", "expected application/json or application/x-npy"),
    "multipart body": (lambda uv, n, X: (b"--x--", {"content-type": "multipart/form-data; boundary=x"}, {}), 415,
                       "content-type", "got multipart/form-data"),
    "gzip-compressed npy": (lambda uv, n, X: (gzip.compress(npy(X)), {**NPY, "content-encoding": "gzip"},
                                              {"sfreq": 200}), 415, "content-encoding", "expected identity"),
    "JSON in two encodings": (lambda uv, n, X: (body(uv, n), {**JSON, "content-encoding": "gzip, br"}, {}), 415,
                              "content-encoding", "got 'gzip, br'"),
    "gzip on a second header line": (lambda uv, n, X: (gzip.compress(body(uv, n)), [
        *JSON.items(), ("content-encoding", "identity"), ("content-encoding", "gzip")], {}), 415,
        "content-encoding", "got 'identity, gzip'"),
    "gzip transfer coding": (lambda uv, n, X: (gzip.compress(npy(X)), {**NPY, "transfer-encoding": "gzip, chunked"},
                                               {"sfreq": 200}), 415, "transfer-encoding", "got 'gzip, chunked'"),
    "JSON over the limit": (lambda uv, n, X: (b" " * (LIMIT + 1), JSON, {}), 413, "body",
                            "expected at most 1048576 bytes (1 MiB), got 1048577 bytes"),
    "JSON over the limit, chunked": (lambda uv, n, X: ((b" " * 65536 for _ in range(17)), JSON, {}), 413, "body",
                                     "expected at most 1048576 bytes (1 MiB), got at least 1114112 bytes"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_requests_are_4xx_naming_the_field(client, uv, names, raw_windows, case):
    make, status, field, fragment = CASES[case]
    content, headers, params = make(uv, names, raw_windows[:2])
    r = client.post(URL, content=content, headers=headers, params=params)
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/json"
    assert r.json() == {"detail": r.json()["detail"], "field": field}
    assert fragment in r.json()["detail"] and len(r.json()["detail"]) < 1000  # client values quoted short


def test_a_gzip_transfer_coding_is_refused_by_a_live_server(rel_registry, raw_windows):
    """uvicorn undoes the chunked coding only and hands the gzip bytes on: the route says why it cannot read them
    (not "unreadable data")."""
    import socket

    from api import create_app

    from .conftest import live_server

    data = gzip.compress(npy(raw_windows[:1]))
    with live_server(create_app(registry=rel_registry)) as srv, socket.create_connection(("127.0.0.1", srv.port),
                                                                                          timeout=10) as s:
        s.sendall(b"POST /v1/models/riemann/score?sfreq=200 HTTP/1.1\r\nHost: x\r\nContent-Type: application/x-npy\r\n"
                  b"Transfer-Encoding: gzip, chunked\r\nConnection: close\r\n\r\n%x\r\n" % len(data) + data
                  + b"\r\n0\r\n\r\n")
        head, _, payload = b"".join(iter(lambda: s.recv(65536), b"")).partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 415 ")
    assert orjson.loads(payload) == {"detail": "transfer-encoding: expected chunked (an uncompressed body), got "
                                               "'gzip, chunked'", "field": "transfer-encoding"}


#: id → build (content, headers, params); each is accepted and scores like the plain float32 npy body.
ACCEPTED = {
    "JSON with charset": lambda uv, n, X: (body(uv, n), {"content-type": "application/json; charset=utf-8"}, {}),
    "JSON content type in capitals": lambda uv, n, X: (body(uv, n), {"content-type": "Application/JSON"}, {}),
    "JSON channels reversed, in capitals": lambda uv, n, X: (
        body(uv[:, ::-1], [c.upper() for c in n[::-1]]), JSON, {}),
    "npy big-endian": lambda uv, n, X: (npy(X.astype(">f8")), NPY, {"sfreq": 200}),
    "npy Fortran order": lambda uv, n, X: (npy(np.asfortranarray(X)), NPY, {"sfreq": 200}),
    "npy format 2.0": lambda uv, n, X: (npy(X, version=(2, 0)), NPY, {"sfreq": 200}),
    "npy format 3.0": lambda uv, n, X: (npy(X, version=(3, 0)), NPY, {"sfreq": 200}),
    "npy in mV": lambda uv, n, X: (npy(X * 1e3), NPY, {"sfreq": 200, "units": "mV"}),
    "npy with ?api_key= (a stream's credential)": lambda uv, n, X: (npy(X), NPY, {"sfreq": 200, "api_key": "k"}),
    "JSON declared identity": lambda uv, n, X: (body(uv, n), {**JSON, "content-encoding": "Identity"}, {}),
    "JSON with an empty content-encoding": lambda uv, n, X: (body(uv, n), {**JSON, "content-encoding": ""}, {}),
}


@pytest.mark.parametrize("case", list(ACCEPTED))
def test_equivalent_encodings_score_alike(client, rel_bundle, uv, names, raw_windows, case):
    content, headers, params = ACCEPTED[case](uv, names, raw_windows[:2])
    r = client.post(URL, content=content, headers=headers, params=params)
    assert r.status_code == 200, r.text
    expected = rel_bundle.predict_proba(uv * 1e-6 if headers is not NPY else raw_windows[:2])
    np.testing.assert_allclose(r.json()["p_brake"], expected, rtol=1e-5, atol=1e-7)


def _flat(X):
    X = X.copy()
    X[0, 5] = 0.0
    return X


def _saturated(X):
    X = X.copy()
    X[0, 5] = np.where(np.arange(X.shape[-1]) % 40 < 20, 4e-3, -4e-3)
    return X


@pytest.mark.parametrize("kind", ["JSON", "npy"])
@pytest.mark.parametrize("damage", [_flat, _saturated], ids=["flat channel", "saturated channel"])
def test_flat_and_saturated_windows_are_scored_and_flagged(client, rel_bundle, names, raw_windows, kind, damage):
    X = damage(raw_windows[:3])
    if kind == "JSON":
        r = client.post(URL, content=body(X * 1e6, names), headers=JSON)
    else:
        r = client.post(URL, content=npy(X), headers=NPY, params={"sfreq": 200})
    assert r.status_code == 200, r.text
    assert r.json()["quality"] == ["artifact", "ok", "ok"]
    np.testing.assert_allclose(r.json()["p_brake"], rel_bundle.predict_proba(X), rtol=1e-5, atol=1e-7)


# -- model names ------------------------------------------------------------------------------------------------
#: path segment → (status, fragment). Encoded slashes never reach a handler (routing gives 404).
BAD_REFS = {
    "%2E%2E": (422, "model name: expected letters, digits"),
    "%2e%2e%5c%2e%2e": (422, "got '..\\\\..'"),
    "..%2F..%2Fetc%2Fpasswd": (404, "Not Found"),
    "%252e%252e": (422, "model name: expected letters"),  # TestClient decodes twice; uvicorn once
    "riemann%00": (422, "got 'riemann\\x00'"),
    "riemann%20": (422, "got 'riemann '"),
    ".riemann": (422, "got '.riemann'"),
    "r" * 65: (422, "at most 64"),
    "r" * 10_000: (422, "got 'rrrrr"),  # quoted short
    "riemann@": (422, "model version: expected a positive integer of at most 18 digits, got ''"),
    "riemann@..": (422, "model version: expected a positive integer of at most 18 digits, got '..'"),
    "riemann@1@1": (422, "model version: expected a positive integer of at most 18 digits, got '1@1'"),
    "riemann@-1": (422, "model version: expected a positive integer of at most 18 digits"),
    # a digit to str.isdigit
    "riemann@²": (422, "model version: expected a positive integer of at most 18 digits, got '²'"),
    # a positive integer all the same: the message named no bound
    "riemann@" + "9" * 19: (422, "model version: expected a positive integer of at most 18 digits, got '999"),
    # past int()'s 4300 digits
    "riemann@" + "1" * 5000: (422, "model version: expected a positive integer of at most 18 digits, got '111"),
    "riemann@2": (404, "version: expected one of 1 for riemann, got 2"),
    "nope": (404, "model: expected one of backup, riemann, got 'nope'"),
}


@pytest.mark.parametrize("route", ["card", "score"])
@pytest.mark.parametrize("ref", list(BAD_REFS))
def test_model_names_that_try_to_be_paths(client, raw_windows, ref, route):
    status, fragment = BAD_REFS[ref]
    if route == "card":
        r = client.get(f"/v1/models/{ref}")
    else:
        r = client.post(f"/v1/models/{ref}/score", content=npy(raw_windows[:1]), headers=NPY, params={"sfreq": 200})
    assert r.status_code == status, r.text
    assert fragment in r.json()["detail"] and len(r.json()["detail"]) < 1000


# -- registries -------------------------------------------------------------------------------------------------
def _emptied(root):
    for p in root.iterdir():
        shutil.rmtree(p)
    return root


def _only_corrupt(root):
    shutil.rmtree(root / "backup")
    (root / "riemann" / "1" / "card.json").write_text("{")


def _all_tampered(root):
    for bundle in root.glob("*/1"):
        flip_byte(bundle / "model.skops")


def _stray_files(root):
    (root / "README.txt").write_text("not a model")
    (root / "riemann" / "notes").mkdir()
    (root / "riemann" / "0").mkdir()
    (root / "riemann" / "²").mkdir()
    (root / "..hidden").mkdir()


#: id → (make the registry from a good copy, ready?, loaded, refused refs, fragment of each refusal reason).
REGISTRIES = {
    "missing": (lambda root: root / "nowhere", False, [], [], None),
    "empty": (_emptied, False, [], [], None),
    "only a corrupt bundle": (lambda root: _only_corrupt(root) or root, False, [], ["riemann@1"],
                              "card.json: expected valid JSON"),
    "every bundle tampered": (lambda root: _all_tampered(root) or root, False, [], ["backup@1", "riemann@1"],
                              "sha256 mismatch"),
    "one bundle tampered": (lambda root: flip_byte(root / "backup" / "1" / "model.skops") or root, True,
                            ["riemann@1"], ["backup@1"], "model.skops: sha256 mismatch"),
    "stray files beside the bundles": (lambda root: _stray_files(root) or root, True, ["backup@1", "riemann@1"], [],
                                       None),
}


@pytest.mark.parametrize("case", list(REGISTRIES))
def test_registries_missing_empty_corrupt_or_tampered(registry_copy, raw_windows, case):
    from api import create_app

    make, ready, loaded, refused, reason = REGISTRIES[case]
    with TestClient(create_app(registry=make(registry_copy))) as c:
        assert c.get("/healthz").status_code == 200
        r = c.get("/readyz")
        assert r.status_code == (200 if ready else 503)
        assert sorted(r.json()["loaded"]) == loaded
        assert sorted(x["model"] for x in r.json()["refused"]) == refused
        assert all(reason in x["reason"] for x in r.json()["refused"])
        if not ready:
            assert r.json()["reason"].startswith("registry: expected")
        s = c.post(URL, content=npy(raw_windows[:1]), headers=NPY, params={"sfreq": 200})
        assert s.status_code == (200 if "riemann@1" in loaded else 404)
        assert c.get("/v1/models").status_code == 200


def test_the_corrupt_card_is_reported_with_its_reason(registry_copy):
    from api import create_app

    (registry_copy / "backup" / "1" / "card.json").write_text(json.dumps({"name": "backup"}))
    with TestClient(create_app(registry=registry_copy)) as c:
        refused = c.get("/readyz").json()["refused"]
    assert refused == [{"model": "backup@1", "reason": refused[0]["reason"]}]
    assert "expected keys" in refused[0]["reason"] and "corrupt card" in refused[0]["reason"]


@pytest.mark.parametrize("where", ["iterdir", "is_dir"])
def test_an_unreadable_registry_starts_the_server_not_ready(registry_copy, monkeypatch, where):
    """As root, chmod does not stop reads, so the denial is made where the registry folder is listed, or where
    it is looked up under a folder that may not be searched (is_dir raises then)."""
    from pathlib import Path

    from api import create_app

    original = getattr(Path, where)

    def denied(self):
        if self == registry_copy:
            raise PermissionError(13, "Permission denied", str(self))
        return original(self)

    monkeypatch.setattr(Path, where, denied)
    with TestClient(create_app(registry=registry_copy)) as c:
        r = c.get("/readyz")
    assert r.status_code == 503 and r.json()["loaded"] == []
    assert r.json()["reason"] == (f"registry: expected a readable directory of <name>/<version>/ bundles, got "
                                  f"{registry_copy} (Permission denied)")


def test_unknown_paths_and_methods_keep_the_error_shape(client):
    for method, path, status in (("GET", "/v2/models", 404), ("DELETE", "/v1/models/riemann", 405),
                                 ("PUT", URL, 405), ("GET", "/v1/models/riemann/score/extra", 404)):
        r = client.request(method, path)
        assert r.status_code == status
        assert set(r.json()) == {"detail"}
