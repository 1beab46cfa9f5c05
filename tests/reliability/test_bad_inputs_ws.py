"""Bad-input matrix of the streaming WebSocket: a bad start message closes with 1008, a bad chunk with 1007, an
oversized message with 1009, each with one error message naming the field and the expected value, sent after no
score, except a sample beyond ±1 V: the scores of the windows before it come first; a bad model name is refused at
the handshake (HTTP 404/422); flat and saturated channels are scored and flagged.

``tests/api/test_stream.py`` holds the protocol's happy paths and its first error cases (wrong sfreq, missing
channels, bad step/dtype/units, binary start, ragged and NaN chunks, µV declared as V, 1009, the key); this table
adds the remaining inputs of each category.
"""

from __future__ import annotations

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

URL = "/v1/models/riemann/stream"
LIMIT = 60 * 8 * 400  # 400 float64 samples of 60 channels


@pytest.fixture(scope="module")
def client(rel_registry):
    from api import create_app

    with TestClient(create_app(registry=rel_registry, max_chunk_bytes=LIMIT)) as c:
        yield c


@pytest.fixture(scope="module")
def names(rel_bundle):
    return list(rel_bundle.ch_names)


@pytest.fixture(scope="module")
def stream_data(raw_windows):
    """Four seconds of raw EEG in volts, card order, shape (60, 800)."""
    return np.concatenate(list(raw_windows), axis=1)


def _start(names, **fields):
    doc = {"sfreq": 200, "ch_names": names, "units": "V", "dtype": "float64"}
    doc.update(fields)
    return orjson.dumps({k: v for k, v in doc.items() if v is not ...}).decode()


def _closed_with(ws) -> tuple[dict, int, list[dict]]:
    """The error message the server sent, the close code that followed it, and the score messages it sent before
    the error (for the windows before a refused one)."""
    scores = []
    while (error := ws.receive_json())["type"] == "score":
        scores.append(error)
    with pytest.raises(WebSocketDisconnect) as closed:
        ws.receive_json()
    return error, closed.value.code, scores


def _renamed(names, i, new):
    names = list(names)
    names[i] = new
    return names


#: id → (start message text from the card's names, message fragment).
START_CASES = {
    "invalid JSON": (lambda n: "{sfreq: 200", "start: expected a JSON object, got invalid JSON"),
    "a JSON string": (lambda n: '"hello"', "start: expected a JSON object, got str"),
    "Cz twice under two spellings": (lambda n: _start(_renamed(n, 0, "CZ")),
                                     "expected unique names, got duplicates Cz"),
    "numbered electrodes": (lambda n: _start([f"E{i}" for i in range(60)]), "expected 60 channels, got 0: missing Fp1"),
    "channel names not strings": (lambda n: _start(list(range(60))),
                                  "ch_names: expected a list of channel names, got 0 (int) at position 0"),
    "no channel names": (lambda n: _start([]), "ch_names: expected 60 channels, got 0"),
    "200000 channel names": (lambda n: _start([*n, *(f"x{i}" for i in range(200_000))]),
                             "ch_names: expected at most 1024 channel names, got 200060"),
    "sfreq null": (lambda n: _start(n, sfreq=None), "sfreq: expected a positive finite number, got None"),
    "sfreq 0": (lambda n: _start(n, sfreq=0), "sfreq: expected a positive finite number, got 0"),
    "sfreq 199.9": (lambda n: _start(n, sfreq=199.9), "sfreq: expected 200 Hz, got 199.9 Hz"),
    "sfreq as text": (lambda n: _start(n, sfreq="fast"), "sfreq: expected a positive finite number, got 'fast'"),
    "step 0": (lambda n: _start(n, step_s=0), "step_s: expected a positive finite number, got 0"),
    "negative step": (lambda n: _start(n, step_s=-0.05), "step_s: expected a positive finite number"),
    "step as text": (lambda n: _start(n, step_s="often"), "step_s: expected a positive finite number, got 'often'"),
    "float16 chunks": (lambda n: _start(n, dtype="float16"), "dtype: expected one of float32, float64, got 'float16'"),
    "dtype as a list": (lambda n: _start(n, dtype=["float32"]),
                        "dtype: expected one of float32, float64, got ['float32']"),
    "step of 10^307 s": (lambda n: _start(n, step_s=1e307), "step_s: expected at most 60 s between scores, got 1e+307"),
    "dtype null": (lambda n: _start(n, dtype=None), "dtype: expected one of float32, float64, got None"),
    "units null": (lambda n: _start(n, units=None), "units: expected one of V, mV, uV"),
    "megavolts": (lambda n: _start(n, units="MV"), "units: expected one of V, mV, uV"),
    "missing sfreq": (lambda n: _start(n, sfreq=...), "sfreq: expected a value, got none (the field is required)"),
    **{f"{field} nested 1000 deep": (
        lambda n, field=field: _start(n, **{field: 0}).replace(f'"{field}":0', f'"{field}":{DEEP}'),
        f"{field}: expected {what}, got [[[[...]]]]")
       for field, what in (("sfreq", "a positive finite number"), ("units", "one of V, mV, uV, µV, nV"),
                           ("dtype", "one of float32, float64"), ("step_s", "a positive finite number"),
                           ("calibration_s", "0 to 600 s"))},
}
#: A JSON value nested 1000 levels deep: orjson reads it, Python's repr of it exceeds the recursion limit.
DEEP = "[" * 1000 + "1" + "]" * 1000


@pytest.mark.parametrize("case", list(START_CASES))
def test_bad_start_messages_close_1008(client, names, case):
    make, fragment = START_CASES[case]
    with client.websocket_connect(URL) as ws:
        ws.send_text(make(names))
        error, code, scores = _closed_with(ws)
    assert code == 1008 and scores == []
    assert error["type"] == "error" and fragment in error["detail"], error
    assert error["field"] == error["detail"].split(":")[0]


def _f32_chunk(x):
    return x.astype(np.float32).tobytes()


#: id → (start fields, chunk (bytes or text) from 2 s of raw data (60, 400) V, close code, message fragment).
CHUNK_CASES = {
    "float64 bytes sent as float32": ({"dtype": "float32"}, lambda x: x[:, :200].tobytes(), 1007, "chunk: expected"),
    "-Inf sample": ({}, lambda x: np.where(np.arange(400) == 3, -np.inf, x).tobytes(), 1007,
                    "chunk: expected finite values, got NaN/Inf"),
    "Infinity literal in JSON": ({}, lambda x: '{"chunk": [[Infinity]]}', 1007, "invalid JSON"),
    "text samples in JSON": ({}, lambda x: orjson.dumps({"chunk": [["a"] * 4] * 60}).decode(), 1007,
                             "chunk: expected JSON numbers, got strings"),
    "3-D JSON chunk": ({}, lambda x: orjson.dumps({"chunk": [x[:, :4].tolist()]}).decode(), 1007,
                       "chunk: expected shape (60, n_samples), got (1, 60, 4)"),
    "JSON chunk of 59 rows": ({}, lambda x: orjson.dumps({"chunk": x[:59, :4].tolist()}).decode(), 1007,
                              "chunk: expected shape (60, n_samples), got (59, 4)"),
    "a second start message": ({}, lambda x: _start(["Cz"]), 1007, 'chunk: expected a JSON object {"chunk"'),
    "volts declared µV": ({"units": "uV"}, lambda x: x.tobytes(), 1007, "were volts passed as microvolts"),
    "µV declared mV": ({"units": "mV"}, lambda x: (x * 1e6).tobytes(), 1007, "were microvolts passed as volts"),
    "all channels flat": ({}, lambda x: np.zeros_like(x).tobytes(), 1007, "or are all channels flat"),
    "one sample of 1e80 V": ({}, lambda x: np.where(np.arange(400) == 350, 1e80, x).tobytes(), 1007,
                             "chunk: expected samples within ±1 V (beyond any EEG amplifier's range), got 1e+80 V "
                             "at channel 'Fp1' (row 0 as sent), sample 350"),
    "JSON text above the limit": ({}, lambda x: " " * (LIMIT + 1), 1009, f"chunk: expected at most {LIMIT} bytes"),
    "binary above the limit": ({}, lambda x: b"\0" * (LIMIT + 480), 1009, f"expected at most {LIMIT} bytes"),
}


#: Scores sent before the error: the windows ending at samples 199 to 349 hold no sample beyond ±1 V. Every other
#: case refuses the whole chunk (shape, NaN/Inf, JSON, size) or its units (mix-up, all flat) and sends none.
SCORED_BEFORE = {"one sample of 1e80 V": 16}


@pytest.mark.parametrize("case", list(CHUNK_CASES))
def test_bad_chunks_close_with_a_reason(client, names, stream_data, case):
    fields, make, code, fragment = CHUNK_CASES[case]
    with client.websocket_connect(URL) as ws:
        ws.send_text(_start(names, **fields))
        assert ws.receive_json()["type"] == "ready"
        chunk = make(stream_data[:, :400])
        ws.send_bytes(chunk) if isinstance(chunk, bytes) else ws.send_text(chunk)
        error, got, scores = _closed_with(ws)
    assert got == code
    assert error["type"] == "error" and fragment in error["detail"], error
    assert len(scores) == SCORED_BEFORE.get(case, 0), [s["sample"] for s in scores]


def test_an_out_of_range_sample_is_named_as_sent(client, names, stream_data):
    # rows reversed: the model's last channel (O2) is row 0; the sample is counted from the stream's start
    x = stream_data[::-1, :400].copy()
    x[0, 390] = 5.0
    with client.websocket_connect(URL) as ws:
        ws.send_text(_start(names[::-1]))
        assert ws.receive_json()["type"] == "ready"
        ws.send_bytes(x.tobytes())
        while (error := ws.receive_json())["type"] == "score":
            pass
    assert error["detail"].endswith("got 5 V at channel 'O2' (row 0 as sent), sample 390"), error


def test_the_windows_before_an_out_of_range_sample_are_scored_and_sent(client, rel_bundle, names, stream_data):
    # one chunk of 21 windows (one thread-pool slice) whose 21st holds the sample: the scores of the 20 before it
    # come before the error, each the offline score of its window, as a chunk split before sample 390 would send
    x = stream_data[:, :400].copy()
    x[3, 390] = 5.0
    with client.websocket_connect(URL) as ws:
        ws.send_text(_start(names))
        assert ws.receive_json()["type"] == "ready"
        ws.send_bytes(x.tobytes())
        scores = []
        while (message := ws.receive_json())["type"] == "score":
            scores.append(message)
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
    assert closed.value.code == 1007 and "got 5 V at channel" in message["detail"], message
    ends = np.arange(199, 390, 10)
    assert [s["sample"] for s in scores] == ends.tolist()
    offline = [rel_bundle.predict_proba(x[np.newaxis, :, e - 199 : e + 1])[0] for e in ends]  # each on its own
    assert [s["p_brake"] for s in scores] == offline


def test_a_nan_sample_is_named_as_sent_at_its_place_in_the_stream(client, names, stream_data):
    # the message gave no position; rows reversed (O2 first) and after a first chunk of 400 samples
    x = stream_data[::-1, :800].copy()
    x[0, 410] = np.nan
    with client.websocket_connect(URL) as ws:
        ws.send_text(_start(names[::-1]))
        assert ws.receive_json()["type"] == "ready"
        ws.send_bytes(x[:, :400].tobytes())
        ws.send_bytes(x[:, 400:].tobytes())
        while (error := ws.receive_json())["type"] == "score":
            pass
    assert error["detail"] == ("chunk: expected finite values, got NaN/Inf (first at channel 'O2' (row 0 as sent), "
                               "sample 410)"), error


def test_empty_chunks_are_harmless(client, rel_bundle, names, stream_data):
    with client.websocket_connect(URL) as ws:
        ws.send_text(_start(names, step_s=1.0))
        ws.receive_json()
        ws.send_bytes(b"")
        ws.send_text(orjson.dumps({"chunk": [[]] * 60}).decode())
        ws.send_bytes(stream_data[:, :200].tobytes())
        score = ws.receive_json()
    assert score["sample"] == 199
    assert score["p_brake"] == pytest.approx(rel_bundle.predict_proba(stream_data[:, :200])[0], abs=1e-12)


@pytest.mark.parametrize("damage", ["flat", "saturated"])
def test_flat_and_saturated_channels_are_scored_and_flagged(client, rel_bundle, names, stream_data, damage):
    x = stream_data[:, :400].copy()
    x[7] = 0.0 if damage == "flat" else np.where(np.arange(400) % 40 < 20, 4e-3, -4e-3)
    with client.websocket_connect(URL) as ws:
        ws.send_text(_start(names, step_s=1.0))
        ws.receive_json()
        ws.send_bytes(x.tobytes())
        scores = [ws.receive_json() for _ in range(2)]  # ends 199 and 399
    assert [s["quality"] for s in scores] == ["artifact", "artifact"]
    expected = rel_bundle.predict_proba(np.stack([x[:, :200], x[:, 200:]]))
    np.testing.assert_allclose([s["p_brake"] for s in scores], expected, atol=1e-12)


def test_a_client_that_never_starts_is_closed(client, monkeypatch):
    from api.routes import stream

    monkeypatch.setattr(stream, "START_TIMEOUT_S", 0.2)
    with client.websocket_connect(URL) as ws:
        error, code, scores = _closed_with(ws)
    assert code == 1008 and scores == [] and "start: expected a start message within 0.2 s, got none" in error["detail"]


@pytest.mark.parametrize(("ref", "status", "fragment"), [
    ("%2E%2E", 422, "model name: expected letters, digits"),
    ("a%5Cb", 422, "model name: expected"),
    ("riemann%00", 422, "model name: expected"),
    ("riemann@0", 422, "model version: expected a positive integer of at most 18 digits"),
    ("riemann@2", 404, "version: expected one of 1 for riemann, got 2"),
    ("backup@x", 422, "model version: expected a positive integer of at most 18 digits, got 'x'"),
    ("riemann@²", 422, "model version: expected a positive integer of at most 18 digits, got '²'"),
    ("riemann@" + "1" * 5000, 422, "model version: expected a positive integer of at most 18 digits, got '111"),
])
def test_bad_model_names_are_refused_at_the_handshake(client, ref, status, fragment):
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect(f"/v1/models/{ref}/stream"):
            pass
    assert denied.value.status_code == status
    assert fragment in denied.value.json()["detail"]


def test_an_encoded_slash_in_the_name_reaches_no_route(client):
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect("/v1/models/..%2F..%2Fetc/stream"):
            pass
    assert denied.value.status_code == 404 and denied.value.json()["field"] == "path"


@pytest.mark.parametrize("path", ["/v1/models/riemann/stream/", "/v1/models/riemann/streams", "/v1/stream", "/"])
def test_paths_no_route_serves_are_a_uniform_404_at_the_handshake(client, path):
    """Not Starlette's bare 403, which reads like a refused key (REST answers such paths with 404 or a redirect)."""
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect(path):
            pass
    assert denied.value.status_code == 404
    assert denied.value.json() == {"detail": f"path: expected /v1/models/{{name}}/stream, got '{path}'",
                                   "field": "path"}


@pytest.mark.parametrize("origin", ["http://evil.example", "http://testserver.evil.example", "http://testserver:81",
                                    "null", "http://testserver:x"])
def test_web_pages_of_other_sites_are_refused_at_the_handshake(client, names, origin):
    """Browsers let any page open a WebSocket to 127.0.0.1; a server without a key refuses what only they send."""
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect(URL, headers={"origin": origin}):
            pass
    assert denied.value.status_code == 403
    assert denied.value.json() == {"detail": f"origin: expected no Origin header or this server's own, got "
                                             f"'{origin}' (a web page of another origin; browser clients need a server "
                                             "with --api-key)", "field": "origin"}


@pytest.mark.parametrize("origin", ["http://testserver", "HTTP://TestServer:80"])
def test_pages_of_this_server_may_stream(client, names, origin):
    with client.websocket_connect(URL, headers={"origin": origin}) as ws:
        ws.send_text(_start(names))
        assert ws.receive_json()["type"] == "ready"


def test_a_keyed_server_serves_browsers_of_any_site(rel_registry, names):
    from api import create_app

    with TestClient(create_app(registry=rel_registry, api_key="k")) as keyed:
        with keyed.websocket_connect(URL + "?api_key=k", headers={"origin": "http://dashboard.example"}) as ws:
            ws.send_text(_start(names))
            assert ws.receive_json()["type"] == "ready"
