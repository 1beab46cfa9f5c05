"""API key, the ``Host`` check of a keyless loopback server, request body limit and secret redaction in logs.

With a key configured every ``/v1`` route needs ``Authorization: Bearer KEY`` or ``X-API-Key: KEY`` (WebSockets
may also pass ``?api_key=KEY``, since browsers cannot set headers on them). Keys are compared in constant time.
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import re
import urllib.parse

from fastapi import Request, Security
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from starlette.datastructures import Headers
from starlette.websockets import WebSocket

from bci_brake.validation import shown

from .errors import deny_websocket, error_response

#: Default request body limit: 16 MiB holds about 170 float64 (350 float32) .npy windows of 60 × 200 samples, or
#: about 70 JSON windows of full-precision numbers (some 19 characters a sample).
DEFAULT_MAX_BODY_BYTES = 16 * 1024 * 1024

_api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, description="API key")
_bearer = HTTPBearer(auto_error=False, description="API key as a bearer token")


class Unauthorized(Exception):
    """Missing or wrong API key (HTTP 401)."""


class BodyTooLarge(Exception):
    """Request body above the configured limit (HTTP 413)."""


def key_matches(provided: str | None, expected: str) -> bool:
    """Constant-time comparison of `provided` with `expected` (False for None)."""
    if provided is None:
        return False
    return hmac.compare_digest(provided.encode("utf-8"), expected.encode("utf-8"))


async def require_api_key(
    request: Request,
    x_api_key: str | None = Security(_api_key_header),
    bearer: HTTPAuthorizationCredentials | None = Security(_bearer),
) -> None:
    """FastAPI dependency of the ``/v1`` routers when the app has a key; raises :class:`Unauthorized`."""
    expected = request.app.state.api_key
    provided = x_api_key if x_api_key is not None else (bearer.credentials if bearer is not None else None)
    if provided is None:
        raise Unauthorized("authorization: expected 'Authorization: Bearer KEY' or 'X-API-Key: KEY', got none")
    if not key_matches(provided, expected):
        raise Unauthorized("authorization: expected a valid API key, got a wrong one")


#: Port of an Origin or Host that names none, by scheme.
_DEFAULT_PORTS = {"http": 80, "ws": 80, "https": 443, "wss": 443}


def foreign_origin(headers) -> str | None:
    """The ``Origin`` of a WebSocket handshake when it names another host or port than the ``Host`` it was sent
    to, else None. Browsers apply no same-origin rule to WebSockets, so any web page the operator opens could
    stream to a server on 127.0.0.1; programs send no ``Origin``."""
    origin = headers.get("origin")
    if origin is None:
        return None
    try:
        o = urllib.parse.urlsplit(origin)
        h = urllib.parse.urlsplit("//" + headers.get("host", ""))
        port = _DEFAULT_PORTS.get(o.scheme)
        same = o.hostname is not None and o.hostname == h.hostname and (o.port or port) == (h.port or port)
    except ValueError:  # a port that is not a number
        same = False
    return None if same else origin


def websocket_key(headers, query_params) -> str | None:
    """The key a WebSocket client sent: ``X-API-Key``, ``Authorization: Bearer`` or ``?api_key=``."""
    if headers.get("x-api-key"):  # an empty one counts as none, as REST's APIKeyHeader takes it
        return headers["x-api-key"]
    scheme, _, token = headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and token:
        return token.strip()
    return query_params.get("api_key")


def is_loopback(host: str) -> bool:
    """True for ``localhost`` (any case: host names are case-insensitive) and loopback addresses (127.0.0.0/8,
    ::1)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


#: A ``Host`` header: a name or address, or an IPv6 address in brackets, and an optional port (RFC 9110); no user,
#: path or fragment, which a URL parser would skip over.
_HOST_RE = re.compile(r"(\[[0-9A-Fa-f:.]+\]|[^:\[\]@/?#\\\s]+)(?::[0-9]*)?")


def foreign_host(headers) -> str | None:
    """The ``Host`` of a request when it names no loopback host (``localhost``, 127.0.0.0/8, ``[::1]``, any
    port), else None; None too without a ``Host`` (of any HTTP version: no browser sends such a request). Every ``Host``
    line counts: the application reads the first, a proxy may read another."""
    for host in headers.getlist("host"):
        m = _HOST_RE.fullmatch(host)
        if m is None or not is_loopback(m.group(1)):
            return host
    return None


class LoopbackHostMiddleware:
    """Pure ASGI middleware of a keyless server on a loopback interface: HTTP requests and WebSocket handshakes
    whose ``Host`` names another host are refused (403).

    Browsers let any web page reach 127.0.0.1, and a page of a site whose name the attacker re-points to
    127.0.0.1 (DNS rebinding) counts as this server's own origin: its requests carry the attacker's name as
    ``Host``, where clients of this machine send ``localhost`` or the loopback address they connect to.
    """

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        host = foreign_host(Headers(scope=scope))
        if host is None:
            await self.app(scope, receive, send)
            return
        message = (f"host: expected localhost, 127.0.0.1 or [::1] on a server without a key, got {shown(host)} "
                   "(serve with --api-key behind a proxy or under another name)")
        if scope["type"] == "http":
            await error_response(403, message, "host")(scope, receive, send)
        else:
            await deny_websocket(WebSocket(scope, receive, send), 403, message)


class BodyLimitMiddleware:
    """Pure ASGI middleware refusing request bodies above `max_body_bytes` (HTTP 413 via :class:`BodyTooLarge`).

    A declared ``Content-Length`` above the limit is refused on the route's first read, before any of the body
    is received; a body without one (chunked transfer) is counted as it arrives and refused as soon as it
    passes the limit. The error is raised inside the route, so it is counted under the route's metrics label.
    """

    def __init__(self, app, max_body_bytes: int):
        self.app = app
        self.max_body_bytes = int(max_body_bytes)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.max_body_bytes
        declared = next((v for k, v in scope["headers"] if k == b"content-length"), b"")
        declared = int(declared) if declared.isdigit() else None
        received = 0

        async def counted():
            nonlocal received
            if declared is not None and declared > limit:
                raise BodyTooLarge(_too_large(limit, f"{declared} bytes"))
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(_too_large(limit, f"at least {received} bytes"))  # the rest is unread
            return message

        await self.app(scope, counted, send)


def _too_large(limit: int, got: str) -> str:
    return f"body: expected at most {limit} bytes ({limit / 2**20:g} MiB), got {got}"


#: A query parameter: its name (percent-encoded or not, as Starlette decodes it) and its value.
_PARAM_RE = re.compile(r"([?&;\s\"']|^)([^=&?;\s\"']+)=([^&?\s\"']*)")  # a value ends at the query's ?
#: A query string (from a path's first ? to the end of its token) and a parameter in it: there a value runs to the
#: next &, since a key may hold ? and ' (Starlette reads ``?api_key=a?b'c`` as the key ``a?b'c``).
_QUERY_RE = re.compile(r"\?[^\s\"]+")
_QUERY_PARAM_RE = re.compile(r"([?&])([^=&]+)=([^&]*)")
_SECRET_NAMES = {"api_key", "apikey", "token"}


class RedactSecrets(logging.Filter):
    """Log filter masking ``api_key=...`` in messages (uvicorn logs WebSocket paths with their query).

    The message and each string argument are redacted in place, so formatters that read the arguments
    themselves (uvicorn's access log unpacks five) still get them.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = _redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(_redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: _redact(v) if isinstance(v, str) else v for k, v in record.args.items()}
        return True


def _redact(text: str) -> str:
    def mask(m: re.Match) -> str:
        secret = urllib.parse.unquote_plus(m.group(2)).lower() in _SECRET_NAMES  # ?api%5Fkey= is ?api_key=
        return f"{m.group(1)}{m.group(2)}={'***' if secret else m.group(3)}"

    text = _QUERY_RE.sub(lambda q: _QUERY_PARAM_RE.sub(mask, q.group(0)), text)
    return _PARAM_RE.sub(mask, text)


def install_log_redaction() -> None:
    """Attach :class:`RedactSecrets` once to the uvicorn and service loggers."""
    for name in ("uvicorn.access", "uvicorn.error", "bci_brake.api"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactSecrets) for f in logger.filters):
            logger.addFilter(RedactSecrets())
