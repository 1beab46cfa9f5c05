"""Security: API-key enforcement (constant-time, every /v1 route, REST and WebSocket), refusal of a public bind
without a key, no unpickling anywhere a file or body is loaded, body and message limits enforced before data
is buffered, and no secret in logs, error bodies or client errors.

``tests/api/test_score.py`` and ``tests/api/test_stream.py`` check the basic key cases (none, wrong, Basic,
Bearer/X-API-Key/``?api_key=``); this module adds near-miss keys, the query-string rule for REST, the scans and
the crafted payloads.
"""

from __future__ import annotations

import ast
import hashlib
import io
import json
import os
import socket
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse

from bci_brake.validation import BciBrakeError, ModelError, ValidationError

from .conftest import SECRET, live_server

ROOT = Path(__file__).resolve().parents[2]
NPY = {"content-type": "application/x-npy"}


def _npy(X) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(X, dtype=np.float32))
    return buf.getvalue()


@pytest.fixture(scope="module")
def keyed(rel_registry):
    from api import create_app

    with TestClient(create_app(registry=rel_registry, api_key=SECRET)) as c:
        yield c


# -- API key ----------------------------------------------------------------------------------------------------
#: id → (headers, query) of a request that must be refused.
NEAR_MISSES = {
    "key with a trailing space": ({"X-API-Key": SECRET + " "}, {}),
    "key with one more character": ({"X-API-Key": SECRET + "x"}, {}),
    "key missing its last character": ({"X-API-Key": SECRET[:-1]}, {}),
    "key in upper case": ({"X-API-Key": SECRET.upper()}, {}),
    "empty X-API-Key": ({"X-API-Key": ""}, {}),
    "Bearer without a token": ({"Authorization": "Bearer"}, {}),
    "Bearer of a near-miss": ({"Authorization": f"Bearer {SECRET[:-1]}"}, {}),
    "Token scheme": ({"Authorization": f"Token {SECRET}"}, {}),
    "key as a cookie": ({"Cookie": f"api_key={SECRET}"}, {}),
    "key in the REST query string": ({}, {"api_key": SECRET}),
    "non-ASCII key": ({"X-API-Key": "schlüssel".encode()}, {}),
    "right key in the wrong header": ({"X-Api-Token": SECRET}, {}),
}
ROUTES = [("GET", "/v1/models"), ("GET", "/v1/models/riemann"), ("GET", "/v1/models/riemann@1"),
          ("POST", "/v1/models/riemann/score")]


@pytest.mark.parametrize("case", list(NEAR_MISSES))
def test_near_miss_keys_are_refused_on_every_route(keyed, raw_windows, case):
    headers, query = NEAR_MISSES[case]
    for method, path in ROUTES:
        r = keyed.request(method, path, headers={**headers, **NPY}, params={"sfreq": 200, **query},
                          content=_npy(raw_windows[:1]) if method == "POST" else None)
        assert r.status_code == 401, (method, path, r.text)
        assert r.json()["field"] == "authorization"
        assert SECRET not in r.text and SECRET[:-1] not in r.text


@pytest.mark.parametrize("case", ["no key", "key with one more character", "key in upper case", "Token scheme"])
def test_near_miss_keys_are_refused_on_websockets(keyed, case):
    headers, _ = NEAR_MISSES.get(case, ({}, {}))
    with pytest.raises(WebSocketDenialResponse) as denied:
        with keyed.websocket_connect("/v1/models/riemann/stream", headers=headers):
            pass
    assert denied.value.status_code == 401 and SECRET not in denied.value.text


def test_an_empty_x_api_key_defers_to_the_other_key_forms_on_rest_and_websockets(keyed):
    """An empty ``X-API-Key`` header is no key (FastAPI's header scheme reads it so), so a key sent beside it as a
    bearer token (or, on WebSockets, in the query) opens REST and WebSocket routes alike."""
    assert keyed.get("/v1/models", headers={"X-API-Key": "", "Authorization": f"Bearer {SECRET}"}).status_code == 200
    for url, headers in (("/v1/models/riemann/stream", {"X-API-Key": "", "Authorization": f"Bearer {SECRET}"}),
                         (f"/v1/models/riemann/stream?api_key={SECRET}", {"X-API-Key": ""})):
        with keyed.websocket_connect(url, headers=headers) as ws:
            ws.send_text('{"sfreq": 200}')  # any start message: the handshake itself was accepted
            assert ws.receive_json()["field"] == "ch_names"


def test_keys_are_compared_in_constant_time():
    """Every comparison with the configured key goes through hmac.compare_digest (no ``==`` on the key)."""
    from api import security

    tree = ast.parse(Path(security.__file__).read_text())
    fn = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == "key_matches")
    calls = {ast.unparse(c.func) for c in ast.walk(fn) if isinstance(c, ast.Call)}
    assert "hmac.compare_digest" in calls
    for path in (ROOT / "api").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare) and any(isinstance(op, (ast.Eq, ast.NotEq)) for op in node.ops):
                operands = [ast.unparse(x) for x in (node.left, *node.comparators)]
                secret_like = [o for o in operands if "key" in o.lower() or o in ("provided", "credentials")]
                assert not secret_like or "None" in operands, f"{path.name}:{node.lineno}: {ast.unparse(node)}"
    assert security.key_matches(SECRET, SECRET) and not security.key_matches(None, SECRET)
    assert not security.key_matches("ü" * 3, SECRET)  # non-ASCII never raises


# -- binding ----------------------------------------------------------------------------------------------------
#: serve's port check binds the port it is given: 0 binds a free one, so a test passes while another process
#: listens on the default 8000.
ANY_PORT = ("--port", "0")


@pytest.fixture
def captured_run(monkeypatch):
    """``uvicorn.run`` replaced by a recorder: serve's checks run, no server starts. The variables serve sets for
    its workers are unset and restored after the test (set first, so that monkeypatch records them even when they
    were unset: a bare ``delenv(raising=False)`` of an unset one records nothing, and serve's value would stay)."""
    import uvicorn

    from api.app import ENV_API_KEY, ENV_HOST, ENV_MAX_BODY, ENV_REGISTRY

    calls = []
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: calls.append((app, kw)))
    for name in (ENV_API_KEY, ENV_HOST, ENV_MAX_BODY, ENV_REGISTRY):
        monkeypatch.setenv(name, "")
        monkeypatch.delenv(name)
    return calls


@pytest.mark.parametrize(("host", "args", "served"), [
    ("127.0.0.1", [], True),
    ("127.8.9.10", [], True),
    ("localhost", [], True),
    ("::1", [], True),
    ("0.0.0.0", [], False),
    ("::", [], False),
    ("10.0.0.5", [], False),
    ("localhost.example.com", [], False),
    ("127.0.0.1.nip.io", [], False),
    ("0.0.0.0", ["--api-key", SECRET], True),
    ("0.0.0.0", ["--insecure"], True),
])
def test_serve_refuses_a_public_bind_without_a_key(cli, captured_run, rel_registry, host, args, served):
    result = cli("serve", "--registry", rel_registry, "--host", host, "--port", "8123", *args)
    assert (result.code == 0) == served, result.stderr
    assert len(captured_run) == int(served)
    if served:
        app, options = captured_run[0]
        assert options["host"] == host and options["port"] == 8123
        assert app.state.api_key == (SECRET if "--api-key" in args else None)
    else:
        assert result.error_lines == [result.error_lines[0]] and "give --api-key" in result.error_lines[0]
    assert SECRET not in result.stdout + result.stderr


def test_the_key_can_come_from_the_environment(cli, captured_run, rel_registry, monkeypatch):
    monkeypatch.setenv("BCI_BRAKE_API_KEY", SECRET)
    result = cli("serve", "--registry", rel_registry, "--host", "0.0.0.0", *ANY_PORT)
    assert result.code == 0 and captured_run[0][0].state.api_key == SECRET


@pytest.mark.parametrize("host", ["127.0.0.1", "0.0.0.0"])
def test_an_empty_api_key_is_refused_in_one_line(cli, captured_run, rel_registry, host):
    """``--api-key "$KEY"`` with KEY unset gives an empty key: refused, not served without one (an empty
    ``BCI_BRAKE_API_KEY`` is no key, as click reads empty variables)."""
    result = cli("serve", "--registry", rel_registry, "--host", host, "--api-key", "")
    assert result.code != 0 and not captured_run
    assert result.error_lines == ["error: --api-key: expected a non-empty key, got an empty one (leave --api-key out "
                                  "to serve without a key)"]


#: ``Host`` header → answered by a keyless server on a loopback interface. A DNS-rebinding page sends its own
#: site's name, which now resolves to 127.0.0.1; browsers also reach 127.0.0.1 as 0.0.0.0. (httpx lowercases the
#: host of its URL: an upper-case ``Host`` is checked by test_every_host_line_is_checked_whole.)
HOSTS = {
    "localhost": True, "localhost:8000": True, "127.0.0.1:8000": True, "127.8.9.10": True, "[::1]:8000": True,
    "evil.example": False, "evil.example:8000": False, "localhost.evil.example": False,
    "127.0.0.1.nip.io:8000": False, "[::2]": False, "0.0.0.0:8000": False,
}


def _host_refused(app, host) -> bool:
    """Whether `app` refuses REST routes and WebSocket handshakes sent with ``Host: host`` (the same for all)."""
    with TestClient(app, base_url=f"http://{host}") as c:
        answers = [c.get(path) for path in ("/healthz", "/metrics", "/v1/models", "/v1/models/riemann")]
        answers.append(c.post("/v1/models/riemann/score", params={"sfreq": 200}, headers=NPY, content=b""))
        try:
            with c.websocket_connect(f"ws://{host}/v1/models/riemann/stream"):  # a path would go to testserver
                pass
        except WebSocketDenialResponse as denied:
            answers.append(denied)  # the HTTP response refusing the handshake
    refused = [r.status_code == 403 for r in answers]
    assert len(set(refused)) == 1, [r.status_code for r in answers]
    if refused[0]:
        assert all(r.json() == {"detail": f"host: expected localhost, 127.0.0.1 or [::1] on a server without a key, "
                                          f"got '{host}' (serve with --api-key behind a proxy or under another name)",
                                "field": "host"} for r in answers)
    return refused[0] and len(answers) == 6


@pytest.mark.parametrize("host", list(HOSTS))
def test_a_keyless_loopback_server_answers_loopback_host_names_only(cli, captured_run, rel_registry, host):
    assert cli("serve", "--registry", rel_registry, "--host", "127.0.0.1", *ANY_PORT).code == 0
    assert _host_refused(captured_run[0][0], host) is not HOSTS[host]


@pytest.mark.parametrize("args", [["--api-key", SECRET], ["--host", "0.0.0.0", "--insecure"]])
def test_a_keyed_or_public_server_answers_any_host(cli, captured_run, rel_registry, args):
    assert cli("serve", "--registry", rel_registry, *args, *ANY_PORT).code == 0
    app = captured_run[0][0]
    with TestClient(app, base_url="http://evil.example", headers={"X-API-Key": SECRET}) as c:
        assert c.get("/v1/models").status_code == 200


def test_workers_refuse_foreign_hosts_as_one_server_does(cli, captured_run, rel_registry):
    from api.app import create_app_from_env

    # serve sets the workers' variables in os.environ: captured_run restores them after the test
    assert cli("serve", "--registry", rel_registry, "--workers", "2", *ANY_PORT).code == 0
    assert captured_run[0][0] == "api.app:create_app_from_env"
    assert _host_refused(create_app_from_env(), "evil.example") and not _host_refused(create_app_from_env(),
                                                                                        "localhost:8000")


def test_every_host_line_is_checked_whole():
    from starlette.datastructures import Headers

    from api.security import foreign_host

    assert foreign_host(Headers(raw=[(b"host", b"127.0.0.1:8000"), (b"host", b"evil.example")])) == "evil.example"
    assert foreign_host(Headers(raw=[])) is None  # HTTP/1.0 without a Host: no browser
    for host in ("LOCALHOST:8000", "LocalHost"):  # names are case-insensitive (RFC 9110), as the check reads them
        assert foreign_host(Headers(raw=[(b"host", host.encode())])) is None
    assert foreign_host(Headers(raw=[(b"host", b"EVIL.example")])) == "EVIL.example"
    for host in ("evil@127.0.0.1", "127.0.0.1/evil", "localhost#x", "[::1]x", "localhost:port"):  # a URL parser's
        assert foreign_host(Headers(raw=[(b"host", host.encode())])) == host                   # loopback names


def test_a_handshake_refused_without_denial_responses_closes_with_a_reason_of_at_most_123_bytes():
    import anyio

    from api.errors import deny_websocket

    class Handshake:  # a server without the websocket.http.response extension: the refusal is a 1008 close
        scope: dict = {"extensions": {}}
        closed: list = []

        async def close(self, code, reason):
            self.closed.append((code, reason))

    ws = Handshake()
    prefix = "host: expected localhost, 127.0.0.1 or [::1] on a server without a key, got 'x"
    message = prefix + "é" * 200
    assert (123 - len(prefix)) % 2 == 1  # byte 123 is the first half of an é
    anyio.run(deny_websocket, ws, 403, message)
    ((code, reason),) = ws.closed
    # cut by bytes: the é cut in two is dropped, no more
    assert code == 1008 and len(reason.encode()) == 122 and message.startswith(reason)


# -- no pickle --------------------------------------------------------------------------------------------------
#: Modules that load files or request bodies. Not listed: bci_brake/parallel.py, whose joblib.load reads back the
#: dump it wrote itself a moment earlier in a private (0700) temporary directory, to hand data to its workers.
LOADING_CODE = ["bci_brake/bundle", "bci_brake/io", "bci_brake/labeling.py", "bci_brake/client.py",
                "bci_brake/evaluation/cache.py", "bci_brake/pipelines", "bci_brake/trainer_dataset.py", "api"]


def _calls(paths):
    for rel in paths:
        p = ROOT / rel
        for f in ([p] if p.is_file() else sorted(p.rglob("*.py"))):
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, ast.Call):
                    yield f.relative_to(ROOT), node


def _kw(node, name):
    return next((k.value for k in node.keywords if k.arg == name), None)


def test_no_pickle_in_loading_paths():
    offending = []
    for where, node in _calls(LOADING_CODE):
        fn = ast.unparse(node.func)
        text = f"{where}:{node.lineno}: {ast.unparse(node)[:120]}"
        if fn in ("pickle.load", "pickle.loads", "cPickle.load", "joblib.load", "dill.load", "cloudpickle.load",
                  "pd.read_pickle", "pandas.read_pickle", "yaml.unsafe_load", "yaml.full_load", "marshal.loads"):
            offending.append(text)
        elif fn.endswith("torch.load"):
            w = _kw(node, "weights_only")
            if not (isinstance(w, ast.Constant) and w.value is True):
                offending.append(text)
        elif fn in ("np.load", "numpy.load"):
            a = _kw(node, "allow_pickle")
            if a is not None and not (isinstance(a, ast.Constant) and a.value is False):
                offending.append(text)
        elif fn == "yaml.load":
            loader = _kw(node, "Loader")
            if loader is None or "Safe" not in ast.unparse(loader):
                offending.append(text)
        elif fn.endswith(("sio.load", "sio.loads", "skops.io.load", "skops.io.loads")):
            trusted = _kw(node, "trusted")
            if isinstance(trusted, ast.Constant) and trusted.value is True:
                offending.append(text)
    assert offending == []


def test_the_scan_sees_the_loaders_it_checks():
    names = {ast.unparse(n.func) for _, n in _calls(LOADING_CODE)}
    assert {"torch.load", "sio.loads", "sio.get_untrusted_types"} <= names  # the scan reads the real code


def _forge_hashes(bundle: Path) -> None:
    card = json.loads((bundle / "card.json").read_text())
    card["files"] = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in bundle.iterdir()
                     if p.name in ("model.skops", "model.pt")}
    (bundle / "card.json").write_text(json.dumps(card))


class _Evil:
    """Unpickling this runs ``open(path, "w")``: a visible side effect if anything ever unpickles it."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_skops_file_with_an_untrusted_type_is_refused(registry_copy, tmp_path):
    import skops.io as sio
    from sklearn.preprocessing import FunctionTransformer

    from bci_brake.bundle import load_model

    bundle = registry_copy / "riemann" / "1"
    (bundle / "model.skops").write_bytes(sio.dumps(FunctionTransformer(func=os.system, kw_args={"command": "id"})))
    _forge_hashes(bundle)
    with pytest.raises(ModelError) as err:
        load_model(bundle)
    assert "model.skops: expected only trusted types, got" in str(err.value)
    assert "system" in str(err.value) and "refusing to load" in str(err.value)


def test_a_torch_file_holding_a_pickled_object_is_refused_without_running_it(registry_copy, tmp_path):
    import torch

    from api.registry import ModelRegistry
    from bci_brake.bundle import TORCH_FILE, load_model
    from bci_brake.pipelines.config import load_pipeline_config

    bundle = registry_copy / "riemann" / "1"
    card = json.loads((bundle / "card.json").read_text())
    card["pipeline"] = load_pipeline_config("eegnet")
    card["cnn"] = {}
    (bundle / "card.json").write_text(json.dumps(card, default=str))
    (bundle / "model.skops").unlink()
    marker = tmp_path / "pwned"
    buf = io.BytesIO()
    torch.save({"weight": _Evil(marker)}, buf)
    (bundle / TORCH_FILE).write_bytes(buf.getvalue())
    _forge_hashes(bundle)
    with pytest.raises(Exception) as err:
        load_model(bundle)
    assert "Weights only load failed" in str(err.value) or "expected weights" in str(err.value)
    reg = ModelRegistry.load(registry_copy)  # the server refuses it and serves the rest
    assert [r.model for r in reg.refused] == ["riemann@1"] and reg.loaded == ["backup@1"]
    assert not marker.exists()


def test_npy_bodies_holding_pickles_or_code_are_refused_without_running_them(keyed, tmp_path):
    marker = tmp_path / "pwned"
    buf = io.BytesIO()
    np.save(buf, np.array([_Evil(marker)], dtype=object), allow_pickle=True)
    header = f"{{'descr': __import__('builtins').open({str(marker)!r}, 'w'), 'fortran_order': False, 'shape': (1,), }}"
    forged = b"\x93NUMPY\x01\x00" + len(header.encode() + b"\n").to_bytes(2, "little") + header.encode() + b"\n"
    for body in (buf.getvalue(), forged):
        r = keyed.post("/v1/models/riemann/score", content=body, params={"sfreq": 200},
                       headers={**NPY, "X-API-Key": SECRET})
        assert r.status_code == 422, r.text
    assert not marker.exists()


# -- limits -----------------------------------------------------------------------------------------------------
def _http_exchange(port: int, head: bytes, body_chunks=(), timeout_s: float = 30) -> tuple[bytes, int]:
    """Send `head` then `body_chunks` until the server answers; return (response head, body bytes sent)."""
    s = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
    s.sendall(head)
    sent = 0
    s.setblocking(False)
    reply = b""
    try:
        for chunk in body_chunks:
            try:
                reply += s.recv(65536)
            except BlockingIOError:
                pass
            if reply:
                break
            try:
                s.sendall(chunk)
            except (BlockingIOError, BrokenPipeError, ConnectionResetError):
                break
            sent += len(chunk)
        s.settimeout(timeout_s)
        while b"\r\n\r\n" not in reply:
            data = s.recv(65536)
            if not data:
                break
            reply += data
    finally:
        s.close()
    return reply, sent


@pytest.mark.integration
def test_body_limits_hold_before_the_body_is_read(rel_registry):
    from api import create_app

    limit = 256 * 1024
    with live_server(create_app(registry=rel_registry, max_body_bytes=limit)) as server:
        url = b"/v1/models/riemann/score?sfreq=200"
        # a declared 10 GB body is refused from its headers alone
        reply, _ = _http_exchange(server.port, b"POST " + url + b" HTTP/1.1\r\nHost: x\r\nContent-Type: "
                                  b"application/x-npy\r\nContent-Length: 10737418240\r\n\r\n")
        assert reply.startswith(b"HTTP/1.1 413")
        # an endless chunked body is refused soon after it passes the limit
        chunk = b"10000\r\n" + b"\0" * 65536 + b"\r\n"
        reply, sent = _http_exchange(server.port, b"POST " + url + b" HTTP/1.1\r\nHost: x\r\nContent-Type: "
                                     b"application/x-npy\r\nTransfer-Encoding: chunked\r\n\r\n", [chunk] * 20000)
        assert reply.startswith(b"HTTP/1.1 413")
        assert sent < 64 * limit  # the server stopped reading long before the 1.3 GB the client had
        assert httpx.get(f"{server.url}/healthz").status_code == 200


def test_default_limits_are_set(rel_registry):
    from api import create_app
    from api.security import BodyLimitMiddleware

    app = create_app(registry=rel_registry)
    limits = [m.kwargs["max_body_bytes"] for m in app.user_middleware if m.cls is BodyLimitMiddleware]
    assert limits == [16 * 1024 * 1024]
    assert app.state.max_chunk_bytes == 1024 * 1024


@pytest.mark.parametrize("name", ["max_body_bytes", "max_chunk_bytes"])
@pytest.mark.parametrize("value", [float("nan"), float("inf"), 0, -1, 1.5, True, "1024"])
def test_bad_limits_are_refused_by_name(name, value):
    from api import create_app

    with pytest.raises(ValidationError) as refused:
        create_app(registry=None, **{name: value})
    assert str(refused.value) == f"{name}: expected a positive integer, got {value!r}"


# -- secrets ----------------------------------------------------------------------------------------------------
@pytest.mark.integration
def test_no_secret_in_logs_error_bodies_or_client_errors(rel_registry, rel_bundle, raw_windows):
    from websockets.sync.client import connect

    from api import create_app
    from bci_brake.client import BrakeClient

    bodies = []
    with live_server(create_app(registry=rel_registry, api_key=SECRET)) as server:
        with httpx.Client(base_url=server.url) as c:
            for headers, params in [({"X-API-Key": "guess"}, {}), ({"Authorization": "Bearer " + SECRET[:-1]}, {}),
                                    ({}, {"api_key": SECRET}), ({"X-API-Key": SECRET}, {"api_key": SECRET})]:
                r = c.post("/v1/models/riemann/score", params={"sfreq": 200, **params},
                           headers={**NPY, **headers}, content=_npy(raw_windows[:1]))
                bodies.append(r.text)
            assert r.status_code == 200  # the right header key works even with a key in the query
            bodies.append(c.get("/v1/models", headers={"X-API-Key": SECRET}).text)
        start = json.dumps({"sfreq": 200, "ch_names": rel_bundle.ch_names, "units": "V"})
        with connect(f"{server.ws_url}/v1/models/riemann/stream?api_key={SECRET}") as ws:  # browsers' way
            ws.send(start)
            bodies.append(ws.recv())
        with pytest.raises(Exception) as denied:
            with connect(f"{server.ws_url}/v1/models/riemann/stream?api_key={SECRET[:-1]}"):
                pass
        bodies.append(str(denied.value))
        for key in ("wrong-key", None):
            with pytest.raises(BciBrakeError) as err:
                with BrakeClient(f"{server.url}/v1/models/riemann", api_key=key, retries=0) as client:
                    client.score(raw_windows[:1], sfreq=200)
            bodies.append(str(err.value))
            assert "401" in str(err.value) or "API key" in str(err.value)
        logs = server.logs.getvalue()
    assert "api_key=***" in logs  # the WebSocket handshake and the REST query were logged, redacted
    for text in [logs, *bodies]:
        assert SECRET not in text and SECRET[:-1] not in text


def test_a_client_holding_the_key_does_not_show_it(rel_registry):
    from bci_brake.client import BrakeClient

    client = BrakeClient("http://127.0.0.1:9/v1/models/riemann", api_key=SECRET, retries=0)
    assert SECRET not in repr(client) and SECRET not in str(client)
    with pytest.raises(BciBrakeError) as err:
        client.score(np.zeros((1, 60, 200)) + 1e-6, sfreq=200)
    assert SECRET not in str(err.value)


def test_redaction_keeps_the_arguments_uvicorns_access_log_reads():
    import logging

    from uvicorn.logging import AccessFormatter

    from api.security import RedactSecrets

    record = logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d',
                               ("127.0.0.1:5000", "GET", f"/v1/models?api_key={SECRET}", "1.1", 401), None)
    assert RedactSecrets().filter(record)
    line = AccessFormatter('%(client_addr)s - "%(request_line)s" %(status_code)s', use_colors=False).format(record)
    assert line == '127.0.0.1:5000 - "GET /v1/models?api_key=*** HTTP/1.1" 401 Unauthorized'


@pytest.mark.parametrize("query", ["api_key", "api%5Fkey", "API%5fKEY", "%61pi_key", "token"])
def test_a_key_in_a_query_is_masked_however_its_name_is_spelled(query):
    from api.security import _redact

    # Starlette decodes the names, so each of these spellings is accepted as the key: none may reach a log
    line = _redact(f'"WebSocket /v1/models/m/stream?units=V&{query}={SECRET}&x=1" [accepted]')
    assert SECRET not in line and line == f'"WebSocket /v1/models/m/stream?units=V&{query}=***&x=1" [accepted]'
    for path in ("/v1/models/x=y", "/v1/models/a;b=c/score"):  # a `=` in the path must not hide the query
        assert _redact(f'"GET {path}?{query}={SECRET} HTTP/1.1" 401') == f'"GET {path}?{query}=*** HTTP/1.1" 401'


@pytest.mark.parametrize("key", [f"{SECRET[:4]}?{SECRET[4:]}", f"{SECRET[:4]}'{SECRET[4:]}", f"{SECRET[:4]}?a=b"])
def test_a_key_holding_a_question_mark_or_quote_is_masked_whole(key):
    from api.security import _redact

    # Starlette reads all of ?api_key=a?b'c as the key, so no part of it may reach a log
    line = _redact(f'"WebSocket /v1/models/m/stream?units=V&api_key={key}&x=1" [accepted]')
    assert line == '"WebSocket /v1/models/m/stream?units=V&api_key=***&x=1" [accepted]'
    assert _redact(f"/v1/models/m/stream?api_key={key}") == "/v1/models/m/stream?api_key=***"


def test_a_non_ascii_api_key_is_refused_where_it_is_given(rel_registry):
    from api import create_app
    from bci_brake.client import BrakeClient

    with pytest.raises(ValidationError, match="api_key: expected ASCII characters"):
        create_app(registry=rel_registry, api_key="clé")
    with pytest.raises(ValidationError, match="api_key: expected ASCII characters"):
        BrakeClient("http://127.0.0.1:9/v1/models/riemann", api_key="clé")


@pytest.mark.parametrize("key", [f"{SECRET}\n", f" {SECRET}", f"{SECRET}\t", f"{SECRET[:4]}\r\n{SECRET[4:]}"])
def test_a_key_no_header_can_carry_is_refused_where_it_is_given(rel_registry, key):
    from api import create_app
    from bci_brake.client import BrakeClient

    # HTTP strips a header value's ends and cannot send control characters: such a server key opens nothing
    for make in (lambda: create_app(registry=rel_registry, api_key=key),
                 lambda: BrakeClient("http://127.0.0.1:9/v1/models/riemann", api_key=key)):
        with pytest.raises(ValidationError, match="api_key: expected printable characters") as refused:
            make()
        assert SECRET not in str(refused.value)


def test_a_key_with_a_tab_inside_opens_the_server_over_http(rel_registry):
    """A field value may hold a tab between other characters: such a key was served before the control-character
    check and still is, by header and by the client's Bearer token."""
    from api import create_app
    from bci_brake.client import BrakeClient

    key = f"{SECRET[:4]}\t{SECRET[4:]}"
    with live_server(create_app(registry=rel_registry, api_key=key)) as server:
        with httpx.Client(base_url=server.url) as c:
            assert c.get("/v1/models", headers={"X-API-Key": key}).status_code == 200
            assert c.get("/v1/models", headers={"X-API-Key": SECRET}).status_code == 401
        assert BrakeClient(f"{server.url}/v1/models/riemann", api_key=key).models()
