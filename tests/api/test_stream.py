"""WS /v1/models/{name}/stream with FastAPI's TestClient: protocol, equality with offline scoring, errors."""

from __future__ import annotations

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

from api import create_app
from bci_brake.units import to_volts

from .util import metric

URL = "/v1/models/riemann/stream"


@pytest.fixture(scope="module")
def recording(synthetic_windowset, bundle):
    """Four seconds of continuous raw EEG (volts, card order) cut from the training recording's windows."""
    X = synthetic_windowset.X[:4].astype(np.float64)
    return np.concatenate(list(X), axis=1)  # (60, 800): four windows back to back


def start(ws, **fields):
    ws.send_text(orjson.dumps(fields).decode())
    return ws.receive_json()


def expected_scores(bundle, data, n_times, step):
    ends = np.arange(n_times - 1, data.shape[1], step)
    return ends, np.array([bundle.predict_proba(data[None, :, e - n_times + 1 : e + 1])[0] for e in ends])


@pytest.mark.parametrize("chunk", [1, 7, 64, 800])
def test_binary_stream_scores_equal_offline_windows(client, bundle, recording, chunk):
    order = np.random.default_rng(chunk).permutation(60)
    names = [bundle.ch_names[i] for i in order] + ["EMG"]
    sent = np.vstack([recording[order], recording[:1]])  # any order, one extra channel
    with client.websocket_connect(URL) as ws:
        ready = start(ws, sfreq=200, ch_names=names, step_s=0.05, units="V", dtype="float64")
        assert ready["type"] == "ready" and ready["model"] == "riemann@2"
        assert ready["n_times"] == bundle.n_times and ready["ch_names"] == bundle.ch_names and ready["step"] == 10
        assert "causal preprocessing" in ready["preprocessing"]
        ends, expected = expected_scores(bundle, recording, bundle.n_times, 10)
        got = []
        for lo in range(0, sent.shape[1], chunk):
            ws.send_bytes(np.ascontiguousarray(sent[:, lo : lo + chunk]).tobytes())
        while len(got) < ends.size:
            got.append(ws.receive_json())
    assert [g["sample"] for g in got] == ends.tolist()
    assert [g["t"] for g in got] == pytest.approx((ends / 200).tolist())
    np.testing.assert_array_equal([g["p_brake"] for g in got], expected)
    assert [g["i_eeg"] for g in got] == (expected >= bundle.threshold).astype(int).tolist()
    assert {g["quality"] for g in got} <= {"ok", "artifact"}


def test_json_chunks_in_microvolts_and_float32(client, bundle, recording):
    uv = recording * 1e6
    with client.websocket_connect(URL) as ws:
        start(ws, sfreq=200, ch_names=bundle.ch_names, step_s=0.25)  # µV by default
        ws.send_text(orjson.dumps({"chunk": uv[:, :450].tolist()}).decode())
        first = [ws.receive_json() for _ in range(6)]  # ends 199, 249, ..., 449
        ws.send_bytes(uv[:, 450:].astype(np.float32).tobytes())  # default binary dtype: float32
        second = [ws.receive_json() for _ in range(7)]  # ends 499, ..., 799
    ends, _ = expected_scores(bundle, recording, bundle.n_times, 50)
    assert [m["sample"] for m in first + second] == ends.tolist()
    volts = to_volts(np.hstack([uv[:, :450], uv[:, 450:].astype(np.float32).astype(np.float64)]), "uV")
    np.testing.assert_array_equal(
        [m["p_brake"] for m in first], [bundle.predict_proba(volts[None, :, e - 199 : e + 1])[0] for e in ends[:6]]
    )


@pytest.mark.parametrize(("start_msg", "fragment"), [
    ({"sfreq": 250, "ch_names": []}, "sfreq: expected 200 Hz, got 250 Hz"),
    ({"sfreq": 200}, "ch_names: expected a value"),
    ({"sfreq": 200, "ch_names": ["Cz"]}, "ch_names: expected 60 channels, got 1: missing Fp1"),
    ({"sfreq": 200, "ch_names": "Cz", "step_s": 0.05}, "ch_names: expected a list"),
    ({"sfreq": 200, "ch_names": "ALL", "step_s": 0.001}, "step_s: expected at least one sample"),
    ({"sfreq": 200, "ch_names": "ALL", "dtype": "int16"}, "dtype: expected one of float32, float64"),
    ({"sfreq": 200, "ch_names": "ALL", "units": "volt"}, "units: expected one of"),
    ({"sfreq": 200, "ch_names": "ALL", "window": 3}, "window: expected only the fields"),
    ({"sfreq": "200", "ch_names": "ALL"}, "sfreq: expected a positive finite number, got '200'"),
    ({"sfreq": 200, "ch_names": "ALL", "step_s": True}, "step_s: expected a positive finite number, got True"),
    ([1, 2], "start: expected a JSON object"),
])
def test_invalid_start_message_closes_1008(client, bundle, start_msg, fragment):
    if isinstance(start_msg, dict) and start_msg.get("ch_names") == "ALL":
        start_msg = {**start_msg, "ch_names": bundle.ch_names}
    with client.websocket_connect(URL) as ws:
        ws.send_text(orjson.dumps(start_msg).decode())
        error = ws.receive_json()
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
    assert error["type"] == "error" and fragment in error["detail"]
    assert closed.value.code == 1008


def test_binary_start_message_closes_1008(client):
    with client.websocket_connect(URL) as ws:
        ws.send_bytes(b"\x00" * 8)
        assert "JSON text message" in ws.receive_json()["detail"]
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
    assert closed.value.code == 1008


@pytest.mark.parametrize(("chunk", "fragment"), [
    (np.zeros((60, 3), np.float32).tobytes()[:-2], "expected a multiple of 240 bytes"),
    (orjson.dumps({"chunk": [[1.0, 2.0]]}).decode(), "expected shape (60, n_samples)"),
    (orjson.dumps({"chunk": [[1.0], [2.0, 3.0]] * 30}).decode(), "ragged"),
    (orjson.dumps({"chunk": [["1.0"]] * 60}).decode(), "expected JSON numbers, got strings"),
    (orjson.dumps({"samples": []}).decode(), 'expected a JSON object {"chunk"'),
    ("not json", "invalid JSON"),
    (np.full((60, 4), np.nan, np.float32).tobytes(), "NaN/Inf"),
])
def test_invalid_chunk_closes_1007(client, bundle, chunk, fragment):
    with client.websocket_connect(URL) as ws:
        start(ws, sfreq=200, ch_names=bundle.ch_names)
        ws.send_bytes(chunk) if isinstance(chunk, bytes) else ws.send_text(chunk)
        error = ws.receive_json()
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
    assert error["type"] == "error" and fragment in error["detail"]
    assert closed.value.code == 1007


def test_a_chunk_is_scanned_for_nan_once(bundle, recording, monkeypatch):
    # the session checks every sent row, named as sent; the scorer takes its word rather than scanning again
    from api.routes.stream import StreamSession
    from bci_brake.streaming import StreamScorer

    session = StreamSession(bundle, {"sfreq": 200, "ch_names": [*bundle.ch_names, "EMG"], "units": "V"})
    chunk = np.vstack([recording[:, :400], recording[:1, :400]])
    told, push = [], StreamScorer.push
    monkeypatch.setattr(StreamScorer, "push",
                        lambda self, *a, **kw: told.append(kw.get("finite")) or push(self, *a, **kw))
    session.push(chunk)
    monkeypatch.undo()
    assert told == [True]
    chunk[60, 7] = np.inf  # a row the model does not use is still refused, at its place in the stream
    with pytest.raises(ValueError, match=r"first at channel 'EMG' \(row 60 as sent\), sample 407\)$"):
        session.push(chunk)


def test_microvolts_declared_as_volts_close_1007(client, bundle, recording):
    with client.websocket_connect(URL) as ws:
        start(ws, sfreq=200, ch_names=bundle.ch_names, units="V", dtype="float64")
        ws.send_bytes((recording[:, :200] * 1e6).tobytes())
        assert "were microvolts passed as volts" in ws.receive_json()["detail"]
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
    assert closed.value.code == 1007


def test_chunk_above_the_limit_closes_1009(registry_dir, bundle):
    with TestClient(create_app(registry=registry_dir, max_chunk_bytes=60 * 4 * 100)) as c:
        with c.websocket_connect(URL) as ws:
            start(ws, sfreq=200, ch_names=bundle.ch_names)
            ws.send_bytes(np.zeros((60, 100), np.float32).tobytes())  # at the limit: accepted
            ws.send_bytes(np.zeros((60, 101), np.float32).tobytes())
            error = ws.receive_json()
            with pytest.raises(WebSocketDisconnect) as closed:
                ws.receive_json()
        assert "expected at most 24000 bytes, got 24240" in error["detail"]
        assert closed.value.code == 1009
        assert metric(c.get("/metrics").text, "bci_brake_stream_connections") == 0


def test_unknown_model_and_bad_name_are_refused_at_the_handshake(client):
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect("/v1/models/nope/stream"):
            pass
    assert denied.value.status_code == 404 and "nope" in denied.value.json()["detail"]
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect("/v1/models/.x/stream"):
            pass
    assert denied.value.status_code == 422


def test_api_key_on_websockets(registry_dir, bundle):
    with TestClient(create_app(registry=registry_dir, api_key="k3y")) as c:
        for url, headers in ((URL, {}), (URL, {"X-API-Key": "nope"}), (URL + "?api_key=nope", {})):
            with pytest.raises(WebSocketDenialResponse) as denied:
                with c.websocket_connect(url, headers=headers):
                    pass
            assert denied.value.status_code == 401 and "k3y" not in denied.value.text
        for url, headers in ((URL + "?api_key=k3y", {}), (URL, {"X-API-Key": "k3y"}),
                             (URL, {"Authorization": "Bearer k3y"})):
            with c.websocket_connect(url, headers=headers) as ws:
                assert start(ws, sfreq=200, ch_names=bundle.ch_names)["type"] == "ready"


def test_connection_gauge_and_windows_counter(client, bundle, recording):
    before = metric(client.get("/metrics").text, 'bci_brake_windows_scored_total{model="riemann@2"}')
    with client.websocket_connect(URL) as ws:
        start(ws, sfreq=200, ch_names=bundle.ch_names, units="V", dtype="float64", step_s=0.5)
        assert metric(client.get("/metrics").text, "bci_brake_stream_connections") == 1
        ws.send_bytes(recording[:, :400].tobytes())
        [ws.receive_json() for _ in range(3)]  # ends 199, 299, 399
    text = client.get("/metrics").text
    assert metric(text, "bci_brake_stream_connections") == 0
    assert metric(text, 'bci_brake_windows_scored_total{model="riemann@2"}') == before + 3


def test_a_client_that_leaves_mid_chunk_stops_its_scoring(registry_dir, bundle, recording):
    """A long chunk is scored in slices with their scores sent between them: once the client has gone a send
    fails and the rest of the chunk goes unscored (a real server: TestClient's sends never fail)."""
    import time

    import httpx
    from websockets.sync.client import connect

    from api.routes.stream import SLICE_WINDOWS
    from tests.helpers import LiveServer

    data = np.tile(recording, 3)  # 2400 samples, a window at each sample from 199 on
    n_windows = data.shape[1] - bundle.n_times + 1
    start_msg = {"sfreq": 200, "ch_names": bundle.ch_names, "units": "V", "dtype": "float32", "step_s": 0.005}
    with LiveServer(create_app(registry=registry_dir)) as server:
        with connect(server.ws_url + URL) as ws:
            ws.send(orjson.dumps(start_msg).decode())
            assert orjson.loads(ws.recv())["type"] == "ready"
            ws.send(data.astype(np.float32).tobytes())
            assert orjson.loads(ws.recv())["type"] == "score"  # the chunk is being scored; the client leaves
        deadline = time.monotonic() + 120.0
        while (metric(httpx.get(server.url + "/metrics").text, "bci_brake_stream_connections")
               and time.monotonic() < deadline):
            time.sleep(0.05)
        text = httpx.get(server.url + "/metrics").text
    assert metric(text, "bci_brake_stream_connections") == 0
    assert 3 * SLICE_WINDOWS < n_windows  # the slice in flight when the client left, and the one after it at most
    assert metric(text, 'bci_brake_windows_scored_total{model="riemann@2"}') <= 3 * SLICE_WINDOWS


def test_a_busy_stream_lets_probes_through(registry_dir, bundle, recording, monkeypatch):
    """Chunks queued on one stream are scored one per turn of the event loop: a /healthz sent while they wait is
    answered before the last of them, not after (a real server: its receive() does not suspend while chunks are
    queued)."""
    import threading
    import time

    import httpx
    from websockets.sync.client import connect

    from api.routes.stream import StreamSession
    from tests.helpers import LiveServer

    n_chunks = 200  # one window each, scored inline; together well inside one socket read
    queued, calls, at_probe = threading.Event(), [], []
    score = StreamSession.score

    def slow_score(self, tail, starts, ends):
        calls.append(ends.size)
        if len(calls) <= 2:  # hold the loop while the chunks arrive (1st call), then while the probe does (2nd)
            if len(calls) == 2:
                queued.set()
            time.sleep(1.0)
        return score(self, tail, starts, ends)

    monkeypatch.setattr(StreamSession, "score", slow_score)
    app = create_app(registry=registry_dir)

    async def counting(scope, receive, send):
        if scope["type"] == "http" and scope["path"] == "/healthz":
            at_probe.append(len(calls))
        await app(scope, receive, send)

    data = recording.astype(np.float32)
    start_msg = {"sfreq": 200, "ch_names": bundle.ch_names, "units": "V", "dtype": "float32", "step_s": 0.005}
    with LiveServer(counting) as server, connect(server.ws_url + URL) as ws:
        ws.send(orjson.dumps(start_msg).decode())
        assert orjson.loads(ws.recv())["type"] == "ready"
        ws.send(np.ascontiguousarray(data[:, :200]).tobytes())  # the first window: its scoring holds the loop
        for i in range(200, 200 + n_chunks):
            ws.send(np.ascontiguousarray(data[:, i : i + 1]).tobytes())
        assert queued.wait(30)
        assert httpx.get(server.url + "/healthz", timeout=60).status_code == 200
        got = [orjson.loads(ws.recv()) for _ in range(n_chunks + 1)]
    assert [g["sample"] for g in got] == list(range(199, 200 + n_chunks))  # every score, in order
    assert at_probe and at_probe[0] < n_chunks + 1  # answered while chunks were still queued


def test_due_windows_are_cut_from_one_buffer_plus_one_chunk(bundle, recording):
    from api.routes.stream import StreamSession

    session = StreamSession(bundle, {"sfreq": 200, "ch_names": bundle.ch_names, "units": "V", "step_s": 0.005})
    tail, starts, ends = session.push(recording[:, :800])  # a window at every sample from 199 on
    assert tail.shape == (60, bundle.n_times + 800)  # nothing proportional to the number of windows
    assert ends.tolist() == list(range(199, 800)) and starts.size == ends.size
    np.testing.assert_array_equal(tail[:, starts[0] : starts[0] + 200], recording[:, :200])
    assert session.scorer.buffer.shape == (60, bundle.n_times)


def test_a_calibrated_model_calibrates_each_stream_to_its_driver(tmp_path, synthetic_calibrated, synthetic_recordings):
    """A real server and the client: the first 60 s are the calibration span, then scores are this driver's."""
    from bci_brake.bundle import save_to_registry
    from bci_brake.client import BrakeClient
    from tests.helpers import LiveServer

    save_to_registry(synthetic_calibrated, tmp_path, "cal")
    model = synthetic_calibrated
    data = synthetic_recordings[1].eeg_data(model.ch_names)[:, :13000]
    with LiveServer(create_app(registry=tmp_path)) as server, BrakeClient(server.url) as client:
        with client.stream(sfreq=200, ch_names=model.ch_names, step_s=0.05, model="cal") as s:
            assert s.ready["calibration_s"] == 60.0
            got = [m for lo in range(0, data.shape[1], 500) for m in s.send(data[:, lo : lo + 500])]
            calibrated = s.calibration
        with client.stream(sfreq=200, ch_names=model.ch_names, model="cal", calibration_s=0) as s:
            uncalibrated = s.send(data[:, :400])
    assert calibrated["type"] == "calibrated" and calibrated["seconds"] == pytest.approx(59.05)
    state = model.driver_state(data[:, :12000], seconds=60.0)
    assert calibrated["center"] == pytest.approx(state.center) and calibrated["scale"] == pytest.approx(state.scale)
    ends = np.arange(model.n_times - 1, data.shape[1], 10)
    ends = ends[ends >= 12000]
    assert [g["sample"] for g in got] == ends.tolist()  # nothing scored inside the calibration span
    X = np.stack([data[:, e - model.n_times + 1 : e + 1] for e in ends])
    np.testing.assert_allclose([g["p_brake"] for g in got], model.predict_proba(X, driver=state), rtol=1e-12)
    assert [g["sample"] for g in uncalibrated] == list(range(199, 400, 10))  # calibration_s=0: scores at once


def test_an_out_of_range_sample_in_the_calibration_span_is_named_as_sent(synthetic_calibrated, synthetic_recordings):
    from api.routes.stream import StreamSession
    from bci_brake.validation import SampleRangeError

    model = synthetic_calibrated
    sent = model.ch_names[::-1]  # row 0 is the model's last channel
    data = synthetic_recordings[1].eeg_data(sent)[:, :12000].copy()
    data[0, 5000] = 5.0
    session = StreamSession(model, {"sfreq": 200, "ch_names": sent, "units": "V"})
    session.push(data)
    assert session.scorer.calibration_pending
    with pytest.raises(SampleRangeError, match=rf"got 5 V at channel '{sent[0]}' \(row 0 as sent\), sample 5000$"):
        session.calibrate()
