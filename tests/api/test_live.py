"""Integration: a real uvicorn on 127.0.0.1, BrakeClient over HTTP and WebSocket, raw websocket clients."""

from __future__ import annotations

import contextlib
import logging
import re
import socket
import threading
import time
import warnings

import httpx
import numpy as np
import orjson
import pytest

from bci_brake.client import BrakeClient, BrakeClientError
from bci_brake.validation import ValidationError
from tests.helpers import free_port

from .util import metric

pytestmark = pytest.mark.integration
KEY = "test-key"


@pytest.fixture(scope="module")
def brake(live_server):
    with BrakeClient(f"{live_server.url}/v1/models/riemann", api_key=KEY) as c:
        yield c


def test_client_scores_equal_predict_proba_exactly(brake, bundle, windows):
    scores = brake.score(windows, sfreq=200, ch_names=bundle.ch_names)
    assert scores.model == "riemann@2" and len(scores) == len(windows)
    np.testing.assert_array_equal(scores.p_brake, bundle.predict_proba(windows))
    np.testing.assert_array_equal(scores.i_eeg, (scores.p_brake >= bundle.threshold).astype(int))
    assert scores.threshold == bundle.threshold
    assert scores.quality == bundle.score(windows).quality.tolist()


def test_a_stream_opens_without_a_deprecation_warning(brake, bundle, windows):
    """Before, websockets 17.1 and later warned on every stream that connect() must be used as a context manager
    (this suite ignores DeprecationWarning; a user's ``-W error`` made every stream fail)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with brake.stream(sfreq=200, ch_names=bundle.ch_names) as s:
            assert len(s.send(windows[0])) == 1
    assert [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)] == []


def test_client_sends_what_the_server_takes_and_refuses_what_is_no_sample(brake, bundle, windows):
    ref = brake.score(windows[:2].astype(np.float64), sfreq=200).p_brake
    np.testing.assert_array_equal(brake.score(windows[:2].astype(np.longdouble), sfreq=200).p_brake, ref)
    for bad in (windows[:2].astype(np.complex128), windows[:2] > 0):
        with pytest.raises(ValidationError, match=f"windows: expected real numbers .*, got {bad.dtype}"):
            brake.score(bad, sfreq=200)
    with pytest.raises(ValidationError, match="windows: expected a rectangular array of numbers, got ragged lists"):
        brake.score([[[0.0, 1e-6], [0.0]]], sfreq=200)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"url": None}, "url: expected http(s)://HOST:PORT[/v1/models/NAME], got NoneType"),
    # refused here, not by httpx (a raw InvalidURL) or websockets (a raw ValueError) at the first request
    ({"url": "http://127.0.0.1:abc/v1/models/m"}, "url: expected a port from 0 to 65535 in http(s)://HOST:PORT, got"),
    ({"url": "http://127.0.0.1:99999"}, "url: expected a port from 0 to 65535 in http(s)://HOST:PORT, got"),
    ({"url": "http://[::1/v1/models/m"}, "url: expected http(s)://HOST:PORT[/v1/models/NAME], got 'http://[::1/"),
    ({"url": "http://:8000/v1/models/m"}, "url: expected http(s)://HOST:PORT[/v1/models/NAME], got 'http://:8000/"),
    ({"retries": "x"}, "retries: expected an integer >= 0, got 'x'"),
    ({"retries": -1}, "retries: expected an integer >= 0, got -1"),
    ({"batch_size": 2.7}, "batch_size: expected a positive integer, got 2.7"),
    ({"api_key": 123}, "api_key: expected a string, got int"),
    ({"timeout": -1}, "timeout: expected a positive finite number, got -1"),
    ({"timeout": "x"}, "timeout: expected a positive finite number, got 'x'"),
    ({"model": "riemann?v=1"}, "model name: expected letters, digits, '.', '_' or '-'"),
    ({"model": "riemann@1/x"}, "model version: expected a positive integer of at most 18 digits, got '1/x'"),
])
def test_client_settings_are_checked_when_made(kwargs, message):
    with pytest.raises(ValidationError, match=re.escape(message)):
        BrakeClient(**{"url": "http://127.0.0.1:9", "model": "riemann", **kwargs})


def test_client_refuses_a_bad_rate_before_sending(brake, windows):
    for sfreq in ("abc", None, -200):
        with pytest.raises(ValidationError, match="sfreq: expected a positive finite number"):
            brake.score(windows, sfreq=sfreq)


def test_client_reorders_channels_and_drops_extras(brake, bundle, windows):
    order = np.random.default_rng(3).permutation(60)
    names = ["vEOG"] + [bundle.ch_names[i] for i in order]
    sent = np.concatenate([windows[:, :1] * 3, windows[:, order]], axis=1)
    scores = brake.score(sent, sfreq=200, ch_names=names)
    np.testing.assert_array_equal(scores.p_brake, bundle.predict_proba(windows))


def test_client_batches_large_arrays(live_server, bundle, windows):
    with BrakeClient(live_server.url, api_key=KEY, batch_size=4, model="riemann@1") as c:
        scores = c.score(windows, sfreq=200)
        with pytest.raises(ValidationError, match="n_windows >= 1"):
            c.score(windows[:0], sfreq=200)
    assert scores.model == "riemann@1"
    expected = np.concatenate([bundle.predict_proba(windows[:4]), bundle.predict_proba(windows[4:])])
    np.testing.assert_array_equal(scores.p_brake, expected)  # the same batches give the same bits
    np.testing.assert_allclose(scores.p_brake, bundle.predict_proba(windows), rtol=0, atol=1e-12)
    text = httpx.get(f"{live_server.url}/metrics").text
    assert metric(text, 'bci_brake_windows_scored_total{model="riemann@1"}') >= len(windows)


def test_client_errors_carry_the_server_message(brake, windows):
    with pytest.raises(BrakeClientError) as err:
        brake.score(windows, sfreq=250)
    assert err.value.status == 422 and err.value.field == "sfreq"
    assert err.value.message == "sfreq: expected 200 Hz, got 250 Hz"
    with pytest.raises(BrakeClientError) as err:
        brake.score(windows * 1e6, sfreq=200)  # µV passed as volts
    assert "were microvolts passed as volts" in err.value.message
    with pytest.raises(BrakeClientError) as err:
        brake.model_card("nope")
    assert err.value.status == 404


def test_http_errors_are_not_retried(live_server, windows):
    def count():
        text = httpx.get(f"{live_server.url}/metrics").text
        name = 'bci_brake_requests_total{method="POST",route="/v1/models/{name}/score",status="422"}'
        return metric(text, name, default=0.0)

    before = count()
    with BrakeClient(live_server.url, api_key=KEY, retries=3, model="riemann") as c:
        with pytest.raises(BrakeClientError):
            c.score(windows[:1], sfreq=100)
    assert count() == before + 1


def test_wrong_key_is_401(live_server, windows):
    with BrakeClient(live_server.url, api_key="wrong", model="riemann") as c:
        with pytest.raises(BrakeClientError) as err:
            c.models()
    assert err.value.status == 401


def test_connection_errors_are_retried_then_reported():
    port = free_port()  # nothing listens there
    with BrakeClient(f"http://127.0.0.1:{port}", retries=2, model="riemann", timeout=2) as c:
        assert c.health() is False
        t0 = time.monotonic()
        with pytest.raises(BrakeClientError) as err:
            c.models()
    assert err.value.status is None and "after 3 attempts" in err.value.message
    assert time.monotonic() - t0 >= 0.3  # back-off 0.1 s + 0.2 s between the three attempts


def test_a_server_that_never_answers_is_a_client_error():
    with socket.socket() as listener:  # accepts the connection, never answers
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        port = listener.getsockname()[1]
        with BrakeClient(f"http://127.0.0.1:{port}", retries=2, model="riemann", timeout=0.3) as c:
            t0 = time.monotonic()
            with pytest.raises(BrakeClientError, match=r"no answer within 0.3 s \(ReadTimeout\)") as err:
                c.models()
    assert err.value.status is None and time.monotonic() - t0 < 2  # not retried: the server had the request
    for timeout in (None, httpx.Timeout(1.0, read=5.0)):  # what httpx takes, the client takes
        BrakeClient("http://127.0.0.1:9", model="riemann", timeout=timeout).close()


def test_a_closed_client_refuses_requests_with_a_client_error(live_server, windows):
    c = BrakeClient(f"{live_server.url}/v1/models/riemann", api_key=KEY)
    assert c.health() is True
    c.close()
    for call in (c.health, c.models, c.model_card, lambda: c.score(windows[:1], sfreq=200),
                 lambda: c.stream(sfreq=200, ch_names=["Cz"])):  # the stream dialled the server
        with pytest.raises(BrakeClientError, match="expected an open client, got one closed by close") as err:
            call()  # was httpx's RuntimeError "Cannot send a request, as the client has been closed"
        assert err.value.status is None


@contextlib.contextmanager
def foreign_server(status: int, body: bytes, headers: dict | None = None):
    """Another HTTP server on a free loopback port (a proxy, a web server) answering every request alike; its URL."""
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    class Handler(BaseHTTPRequestHandler):
        def answer(self):
            self.rfile.read(int(self.headers.get("content-length") or 0))
            self.send_response(status)
            for name, value in {"content-type": "text/html", **(headers or {})}.items():
                self.send_header(name, value)
            self.send_header("content-length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        do_GET = do_POST = answer

        def log_message(self, *args):
            pass

    with ThreadingHTTPServer(("127.0.0.1", 0), Handler) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        yield f"http://127.0.0.1:{server.server_address[1]}"
        server.shutdown()
    thread.join(10)


def test_an_error_page_of_another_server_is_quoted_on_one_short_line(windows):
    page = b"<html>\n<head><title>502 Bad Gateway</title></head>\n<body>\n" + b"<p>nginx</p>\n" * 500 + b"</body>\n"
    with foreign_server(502, page) as url, BrakeClient(url, model="riemann") as c:
        with pytest.raises(BrakeClientError) as err:
            c.score(windows[:1], sfreq=200)
    assert err.value.status == 502 and err.value.field is None
    assert err.value.message.startswith("<html> <head><title>502 Bad Gateway</title></head> <body> <p>nginx</p>")
    assert "\n" not in str(err.value) and len(err.value.message) == 200 and err.value.message.endswith("...")


@pytest.mark.parametrize(("status", "body", "headers", "got"), [
    (200, b"<html><h1>Welcome to nginx!</h1></html>", None, "got text/html, 39 bytes"),
    (200, b'{"status": "ok"}', {"content-type": "application/json"}, "got application/json, 16 bytes"),
    (301, b"", {"location": "https://brake.example/v1/models"}, "a redirect to https://brake.example/v1/models"),
])
def test_answers_that_are_not_the_services_are_client_errors(windows, status, body, headers, got):
    with foreign_server(status, body, headers) as url, BrakeClient(url, model="riemann") as c:
        for call in (c.models, lambda: c.score(windows[:1], sfreq=200)):
            with pytest.raises(BrakeClientError, match="expected a bci-brake server's JSON answer, got ") as err:
                call()  # was orjson's or json's JSONDecodeError, or a KeyError
            assert err.value.status == status and got in err.value.message


@pytest.mark.parametrize("models", [b'[{"id": "m"}]', b'"m"', b"[1]", b"null"])
def test_a_models_listing_of_another_server_is_a_client_error(models):
    body = b'{"models": ' + models + b"}"
    with foreign_server(200, body, {"content-type": "application/json"}) as url, BrakeClient(url) as c:
        for call in (c.models, c.model_card):  # model_card() reads the names to pick the only model
            with pytest.raises(BrakeClientError, match=r"expected a bci-brake server's list of models \(each with a "
                                                       r"name\), got ") as err:
                call()  # was a KeyError or TypeError
            assert err.value.status == 200


def test_a_stream_follows_the_clients_retries_and_timeout():
    from websockets.sync.server import serve

    port = free_port()  # nothing listens there
    with BrakeClient(f"http://127.0.0.1:{port}", retries=2, model="riemann", timeout=2) as c:
        t0 = time.monotonic()
        with pytest.raises(BrakeClientError, match="could not connect after 3 attempts"):
            c.stream(sfreq=200.0, ch_names=["Cz"])
    assert time.monotonic() - t0 >= 0.3  # back-off 0.1 s + 0.2 s
    with socket.socket() as listener:  # takes the connection, never opens the WebSocket
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        with BrakeClient(f"http://127.0.0.1:{listener.getsockname()[1]}", model="riemann", timeout=0.3) as c:
            with pytest.raises(BrakeClientError, match="no answer to the connection within 0.3 s"):
                c.stream(sfreq=200.0, ch_names=["Cz"])
    with socket.socket() as listener:  # takes each connection and closes it before answering
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        accepted = []

        def hang_up():
            while len(accepted) < 3:
                conn, _ = listener.accept()
                accepted.append(conn)
                conn.close()

        closer = threading.Thread(target=hang_up, daemon=True)
        closer.start()
        with BrakeClient(f"http://127.0.0.1:{listener.getsockname()[1]}", retries=2, model="riemann", timeout=2) as c:
            with pytest.raises(BrakeClientError, match="could not connect after 3 attempts") as err:
                c.stream(sfreq=200.0, ch_names=["Cz"])
        closer.join(5)
    assert err.value.status is None and len(accepted) == 3  # retried like a REST call the server hung up on
    with serve(lambda ws: ws.recv() and time.sleep(3), "127.0.0.1", 0) as server:  # takes the start, never answers
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        with BrakeClient(f"http://127.0.0.1:{server.socket.getsockname()[1]}", model="riemann", timeout=0.3) as c:
            t0 = time.monotonic()
            with pytest.raises(BrakeClientError, match=r"no answer within 0.3 s") as err:
                c.stream(sfreq=200.0, ch_names=["Cz"])
        assert err.value.status is None and time.monotonic() - t0 < 2
        server.shutdown()
    thread.join(10)


def test_a_stream_that_timed_out_is_closed_not_left_out_of_step():
    from websockets.sync.server import serve

    def slow(ws):  # one window per sample; the first reply comes after the client's timeout
        ws.recv()
        ws.send(orjson.dumps({"type": "ready", "model": "m@1", "n_times": 1, "step": 1, "sfreq": 200.0}).decode())
        for sample, _ in enumerate(ws):
            time.sleep(0.6 if sample == 0 else 0)
            ws.send(orjson.dumps({"type": "score", "sample": sample, "p_brake": 0.5}).decode())

    with serve(slow, "127.0.0.1", 0) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        with BrakeClient(f"http://127.0.0.1:{server.socket.getsockname()[1]}", model="m", timeout=0.3) as c:
            with c.stream(sfreq=200.0, ch_names=["Cz"]) as s:
                with pytest.raises(BrakeClientError, match=r"no answer within 0.3 s"):
                    s.send(np.zeros((1, 1)))
                time.sleep(0.5)  # the late reply of sample 0 arrives; the next send took it as its own
                with pytest.raises(BrakeClientError, match="stream closed"):
                    s.send(np.zeros((1, 1)))
        server.shutdown()
    thread.join(10)


def test_a_stream_the_server_closes_right_after_the_handshake_is_a_client_error(monkeypatch):
    from websockets.protocol import State
    from websockets.sync import client as ws_client
    from websockets.sync.server import serve

    real_connect = ws_client.connect

    def connect_then_wait(*args, **kwargs):  # the start message goes out once the server's close has arrived
        ws = real_connect(*args, **kwargs)
        deadline = time.monotonic() + 10
        while ws.protocol.state is State.OPEN and time.monotonic() < deadline:
            time.sleep(0.01)
        return ws

    monkeypatch.setattr(ws_client, "connect", connect_then_wait)
    with serve(lambda ws: ws.close(code=1012), "127.0.0.1", 0) as server:  # a server restarting
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        with BrakeClient(f"http://127.0.0.1:{server.socket.getsockname()[1]}", model="m", retries=0) as c:
            with pytest.raises(BrakeClientError, match="stream closed") as err:
                c.stream(sfreq=200.0, ch_names=["Cz"])  # was websockets' ConnectionClosedError from the send
        assert err.value.status == 1012
        server.shutdown()
    thread.join(10)


@pytest.mark.parametrize(("answer", "got"), [
    ('{"type": "ready", "model": "m@1"}', "expected a bci-brake stream's ready message (n_times, step, sfreq), got "
                                          "{'model': 'm@1', 'type': 'ready'}"),  # was KeyError: 'n_times'
    ('{"type": "ready", "n_times": "x", "step": 1, "sfreq": 200}', "ready message"),  # int()'s ValueError
    ("hello", "expected a bci-brake stream's JSON message, got 'hello'"),  # orjson's JSONDecodeError
    ("[1, 2]", "expected a bci-brake stream's JSON message, got '[1, 2]'"),  # AttributeError: 'list' ... 'get'
    (b"\x00\x01", "expected a bci-brake stream's JSON message, got a binary message of 2 bytes"),
])
def test_a_websocket_server_of_another_kind_is_a_client_error_and_its_connection_closed(answer, got):
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.server import serve

    hung_up = threading.Event()

    def foreign(ws):  # answers the start message with something that is not this service's ready message
        ws.recv()
        ws.send(answer)
        with contextlib.suppress(TimeoutError):
            try:
                ws.recv(timeout=60)
            except ConnectionClosed:  # the client closed the connection it refused (not a timeout here)
                hung_up.set()

    with serve(foreign, "127.0.0.1", 0) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        with BrakeClient(f"http://127.0.0.1:{server.socket.getsockname()[1]}", model="m", timeout=2) as c:
            with pytest.raises(BrakeClientError, match=re.escape(got)) as err:
                c.stream(sfreq=200.0, ch_names=["Cz"])
        assert err.value.status is None and hung_up.wait(60)
        server.shutdown()
    thread.join(10)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"dtype": "nope"}, "dtype: expected one of float32, float64, got 'nope'"),
    ({"dtype": None}, "dtype: expected one of float32, float64, got None"),
    ({"sfreq": "abc"}, "sfreq: expected a positive finite number, got 'abc'"),
    ({"step_s": "x"}, "step_s: expected a positive finite number, got 'x'"),
    ({"calibration_s": "x"}, "calibration_s: expected 0 to 600 s, got 'x'"),
    ({"calibration_s": 601}, "calibration_s: expected 0 to 600 s, got 601"),  # the server's limit
    ({"ch_names": "Cz"}, "ch_names: expected a list of channel names, got 'Cz'"),  # list("Cz") is ["C", "z"]
    ({"ch_names": None}, "ch_names: expected a list of channel names, got None"),
    ({"ch_names": ["Cz", 3]}, "ch_names: expected a list of channel names, got ['Cz', 3]"),
    ({"units": None}, "units: expected one of V, mV, uV, µV, nV, got None"),
    ({"units": "MV"}, "units: expected one of V, mV, uV, µV, nV, got 'MV'"),
])
def test_stream_settings_are_checked_before_connecting(kwargs, message):
    port = free_port()  # nothing listens there: a connection attempt would be a BrakeClientError
    with BrakeClient(f"http://127.0.0.1:{port}", model="riemann", retries=0) as c:
        with pytest.raises(ValidationError, match=re.escape(message)):
            c.stream(**{"sfreq": 200, "ch_names": ["Cz"], **kwargs})


@pytest.mark.parametrize("model", ["riemann?v=1", "riemann#1", "riemann/1", "riemann@latest"])
def test_model_names_are_checked_as_the_server_checks_them_before_a_request(windows, model):
    # in the URL path they reached another route (405 Method Not Allowed, 404 Not Found, 403 at the WebSocket
    # handshake) or made no valid WebSocket URL (a raw InvalidURI)
    with BrakeClient(f"http://127.0.0.1:{free_port()}", retries=0) as c:  # nothing listens there
        for call in (lambda: c.score(windows[:1], sfreq=200, model=model), lambda: c.model_card(model),
                     lambda: c.stream(sfreq=200, ch_names=["Cz"], model=model)):
            with pytest.raises(ValidationError, match=r"model (name|version): expected "):
                call()


def test_score_refuses_a_single_string_as_channel_names():
    with BrakeClient(f"http://127.0.0.1:{free_port()}", model="riemann", retries=0) as c:
        with pytest.raises(ValidationError, match="ch_names: expected a list of channel names, got 'CzPz'"):
            c.score(np.zeros((1, 4, 200)), sfreq=200, ch_names="CzPz")


@pytest.mark.parametrize("units", [None, 3, "", "MV"])
def test_score_refuses_units_before_sending_as_a_stream_does(units):
    # None went as ?units= and came back as the server's "got ''" (a stream's start message says "got None")
    with BrakeClient(f"http://127.0.0.1:{free_port()}", model="riemann", retries=0) as c:
        message = f"units: expected one of V, mV, uV, µV, nV, got {units!r}"
        with pytest.raises(ValidationError, match=re.escape(message)):
            c.score(np.zeros((1, 4, 200)), sfreq=200, units=units)
        with pytest.raises(ValidationError, match=re.escape(message)):  # names given: before the card is asked for
            c.score(np.zeros((1, 4, 200)), sfreq=200, units=units, ch_names=["Cz", "Pz", "Fz", "Oz"])


def test_a_stream_without_a_timeout_reports_the_os_giving_up_on_the_connection(monkeypatch):
    import errno

    import websockets.sync.client

    attempts = []

    def unanswered(*args, **kwargs):  # what connecting raises when the OS stops resending an unanswered SYN
        attempts.append(kwargs["open_timeout"])
        raise TimeoutError(errno.ETIMEDOUT, "Connection timed out")

    monkeypatch.setattr(websockets.sync.client, "connect", unanswered)
    with BrakeClient("http://127.0.0.1:9", model="riemann", timeout=None, retries=1) as c:
        with pytest.raises(BrakeClientError, match=r"after 2 attempts \(\[Errno \d+\] Connection timed out\)"):
            c.stream(sfreq=200.0, ch_names=["Cz"])
    assert attempts == [None, None]  # retried as a refused connection is


def test_a_hang_up_seen_before_the_handshake_request_is_retried(monkeypatch):
    import websockets.sync.client
    from websockets.exceptions import ConnectionClosedError

    attempts = []

    def hung_up(*args, **kwargs):  # what connecting raises when the server's close is read before the request goes
        attempts.append(1)
        raise ConnectionClosedError(None, None)

    monkeypatch.setattr(websockets.sync.client, "connect", hung_up)
    with BrakeClient("http://127.0.0.1:9", model="riemann", retries=1) as c:
        with pytest.raises(BrakeClientError, match=r"could not connect after 2 attempts \(no close frame"):
            c.stream(sfreq=200.0, ch_names=["Cz"])
    assert len(attempts) == 2


def test_models_and_card(brake, bundle):
    assert brake.health() is True
    names = {m["name"] for m in brake.models()}
    assert names == {"riemann", "lda"}
    assert brake.model_card()["ch_names"] == bundle.ch_names
    assert brake.model_card("riemann@1")["version"] == 1


def test_client_without_a_model_needs_a_single_model(live_server):
    with BrakeClient(live_server.url, api_key=KEY) as c:
        with pytest.raises(ValidationError, match="expected a model name .* served: lda, riemann"):
            c.score(np.zeros((1, 60, 200)), sfreq=200)


@pytest.mark.parametrize("path", ["/v1/models", "/v1/models/"])
def test_the_listings_url_names_the_server_and_no_model(live_server, path):
    with BrakeClient(live_server.url + path, api_key=KEY) as c:  # its requests went to /v1/models/v1/models: 404
        assert c.base_url == live_server.url and c.model is None
        assert {m["name"] for m in c.models()} == {"lda", "riemann"}
        assert c.model_card("lda")["name"] == "lda"


def test_a_percent_encoded_model_url_names_the_decoded_model(live_server):
    from urllib.parse import quote

    with BrakeClient(live_server.url + "/v1/models/" + quote("riemann@1"), api_key=KEY) as c:  # riemann%401
        assert c.model == "riemann@1"
        assert c.model_card()["version"] == 1


def test_client_stream_scores_equal_offline_windows(brake, bundle, synthetic_windowset):
    data = np.concatenate(list(synthetic_windowset.X[:3].astype(np.float64)), axis=1)  # (60, 600)
    order = np.random.default_rng(5).permutation(60)
    names = [bundle.ch_names[i] for i in order]
    with brake.stream(sfreq=200, ch_names=names, step_s=0.1) as s:
        assert s.ready["model"] == "riemann@2"
        chunks = [data[order, lo : lo + 33] for lo in range(0, 600, 33)]
        messages = list(s.scores(chunks))
    ends = np.arange(199, 600, 20)
    assert [m["sample"] for m in messages] == ends.tolist()
    expected = [bundle.predict_proba(data[None, :, e - 199 : e + 1])[0] for e in ends]
    np.testing.assert_array_equal([m["p_brake"] for m in messages], expected)


def test_client_stream_errors(brake, bundle):
    with pytest.raises(BrakeClientError, match="sfreq: expected 200 Hz, got 100 Hz") as err:
        brake.stream(sfreq=100, ch_names=bundle.ch_names)
    assert err.value.status == 1008
    with pytest.raises(BrakeClientError) as err:
        brake.stream(sfreq=200, ch_names=bundle.ch_names, model="nope")
    assert err.value.status == 404


def test_client_stream_reports_a_refused_chunk_that_completed_no_window(brake, bundle):
    bad = np.zeros((60, 20))
    bad[3, 5] = np.nan
    with brake.stream(sfreq=200, ch_names=bundle.ch_names, units="V", dtype="float64") as s:
        with pytest.raises(BrakeClientError, match="chunk: expected finite values") as err:
            s.send(bad)  # completes no window: no score to wait for
            time.sleep(0.5)
            s.send(np.zeros((60, 20)))
    assert err.value.status == 1007


def test_a_refused_chunk_carries_the_scores_sent_before_its_error(brake, bundle, synthetic_windowset):
    # the window ending at 399 holds the sample beyond ±1 V: the 20 before it are scored and sent first
    data = np.concatenate(list(synthetic_windowset.X[:2].astype(np.float64)), axis=1)  # (60, 400)
    data[3, 390] = 5.0
    with brake.stream(sfreq=200, ch_names=bundle.ch_names, units="V", dtype="float64", step_s=0.05) as s:
        with pytest.raises(BrakeClientError, match="got 5 V at channel") as err:
            s.send(data)
    assert err.value.status == 1007
    ends = np.arange(199, 390, 10)
    assert [m["sample"] for m in err.value.scores] == ends.tolist()
    expected = [bundle.predict_proba(data[None, :, e - 199 : e + 1])[0] for e in ends]
    assert [m["p_brake"] for m in err.value.scores] == expected
    with brake.stream(sfreq=200, ch_names=bundle.ch_names, units="V", dtype="float64") as s:
        with pytest.raises(BrakeClientError, match="or are all channels flat") as err:
            s.send(np.zeros((60, 400)))  # a unit refusal: no score of the chunk is sent
    assert err.value.status == 1007 and err.value.scores == []
    # a long chunk is scored 128 windows at a time and each slice sent: a unit mix-up found in a later slice comes
    # after the earlier slices' scores
    long = np.concatenate(list(synthetic_windowset.X[:14].astype(np.float64)), axis=1)  # (60, 2800): 261 windows
    long[:, 1470:] *= 1e3
    with brake.stream(sfreq=200, ch_names=bundle.ch_names, units="V", dtype="float32", step_s=0.05) as s:  # 1 MiB
        with pytest.raises(BrakeClientError, match="were microvolts passed") as err:
            s.send(long)
    assert err.value.status == 1007 and [m["sample"] for m in err.value.scores] == list(range(199, 2750, 10))


def test_client_stream_refuses_chunks_that_are_no_samples(brake, bundle):
    with brake.stream(sfreq=200, ch_names=bundle.ch_names, units="V", dtype="float64") as s:
        for bad in (np.ones((60, 200), np.complex128), np.ones((60, 200), bool)):  # as score() refuses them
            with pytest.raises(ValidationError, match=f"chunk: expected real numbers .*, got {bad.dtype}"):
                s.send(bad)
        with pytest.raises(ValidationError, match="chunk: expected a rectangular array of numbers, got ragged"):
            s.send([[0.0, 1e-6], [0.0]])
        assert s.send(np.zeros((60, 20))) == []  # nothing was sent: the stream goes on


def _gauge(url) -> float:
    return metric(httpx.get(f"{url}/metrics").text, "bci_brake_stream_connections")


def test_state_is_freed_when_a_client_vanishes_mid_stream(live_server, bundle, synthetic_windowset):
    from websockets.sync.client import connect

    url = live_server.url.replace("http", "ws") + "/v1/models/riemann/stream?api_key=" + KEY
    ws = connect(url).__enter__()  # left without closing (a bare connect() is deprecated)
    ws.send(orjson.dumps({"sfreq": 200, "ch_names": bundle.ch_names, "units": "V", "dtype": "float64"}).decode())
    assert orjson.loads(ws.recv())["type"] == "ready"
    ws.send(synthetic_windowset.X[0].astype(np.float64)[:, :150].tobytes())
    assert _gauge(live_server.url) == 1
    ws.socket.shutdown(socket.SHUT_RDWR)  # gone without a close frame
    ws.socket.close()
    deadline = time.monotonic() + 10
    while _gauge(live_server.url) != 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _gauge(live_server.url) == 0


def test_secrets_stay_out_of_the_logs(live_server, bundle):
    from websockets.sync.client import connect

    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append
    loggers = [logging.getLogger(n) for n in ("uvicorn.error", "uvicorn.access")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.addHandler(handler)
        lg.setLevel(logging.INFO)
    try:
        url = live_server.url.replace("http", "ws") + "/v1/models/riemann/stream?api_key=" + KEY
        with connect(url) as ws:
            ws.send(orjson.dumps({"sfreq": 200, "ch_names": bundle.ch_names}).decode())
            ws.recv()
        httpx.get(f"{live_server.url}/healthz", params={"api_key": KEY})
    finally:
        for lg, level in zip(loggers, levels):
            lg.removeHandler(handler)
            lg.setLevel(level)
    text = "\n".join(r.getMessage() for r in records)
    assert "[accepted]" in text and "api_key=***" in text  # the paths were logged, masked
    assert KEY not in text


def test_a_client_that_hangs_up_mid_upload_is_not_a_server_error(live_server):
    def requests_with(status: str) -> float:
        return metric(httpx.get(f"{live_server.url}/metrics").text,
                      f'bci_brake_requests_total{{method="POST",route="/v1/models/{{name}}/score",status="{status}"}}',
                      default=0.0)

    before = requests_with("499"), requests_with("500")
    for _ in range(2):
        with socket.create_connection(("127.0.0.1", live_server.port)) as s:
            s.sendall(b"POST /v1/models/riemann/score?sfreq=200 HTTP/1.1\r\nHost: x\r\n"
                      b"Authorization: Bearer test-key\r\nContent-Type: application/x-npy\r\n"
                      b"Content-Length: 100000\r\n\r\n" + b"\0" * 1000)
    deadline = time.monotonic() + 10
    while requests_with("499") < before[0] + 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert requests_with("499") == before[0] + 2 and requests_with("500") == before[1]
    assert "internal error" not in live_server.logs.getvalue()
