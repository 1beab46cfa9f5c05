"""One error body for every failure, ``{"detail": "message", "field": "name"}``, and the handlers mapping the
package's exceptions to status codes (client input never yields a 500).

Messages follow :mod:`bci_brake.validation` ("what: expected X, got Y"); ``field`` is the ``what`` part.
"""

from __future__ import annotations

import logging
import re

import orjson
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.responses import Response
from starlette.websockets import WebSocket

from bci_brake.validation import ValidationError, shown

from .registry import UnknownModel

log = logging.getLogger("bci_brake.api")

_FIELD_RE = re.compile(r"([A-Za-z_][A-Za-z0-9_. \-]{0,40}?): ")


class UnsupportedMediaType(Exception):
    """Request body in a content type the route does not take (HTTP 415)."""


def error_response(status: int, detail: str, field: str | None = None, headers: dict | None = None) -> Response:
    """A JSON error response with the uniform body."""
    body = {"detail": detail} if field is None else {"detail": detail, "field": field}
    return Response(orjson.dumps(body), status_code=status, media_type="application/json", headers=headers)


def field_of(message: str) -> str | None:
    """The field a uniform message names (``"sfreq: expected 200 Hz, got 250 Hz"`` → ``"sfreq"``)."""
    m = _FIELD_RE.match(message)
    return m.group(1) if m else None


#: Longest WebSocket close reason in UTF-8 bytes (RFC 6455: a control frame's 125 bytes less the 2-byte code).
MAX_CLOSE_REASON_BYTES = 123


async def deny_websocket(websocket: WebSocket, status: int, message: str) -> None:
    """Refuse a WebSocket handshake with the uniform HTTP error when the server supports it (denial responses),
    else close with 1008 and `message` as the reason, cut to :data:`MAX_CLOSE_REASON_BYTES` bytes of UTF-8 (a
    quoted non-ASCII value makes characters of several bytes; a character cut in two is dropped)."""
    if "websocket.http.response" in websocket.scope.get("extensions", {}):
        await websocket.send_denial_response(error_response(status, message, field_of(message)))
    else:
        reason = message.encode()[:MAX_CLOSE_REASON_BYTES].decode("utf-8", "ignore")
        await websocket.close(code=1008, reason=reason)


def install_handlers(app: FastAPI) -> None:
    """Register the exception handlers on `app`."""
    from .security import BodyTooLarge, Unauthorized

    def plain(status: int, headers: dict | None = None):
        async def handler(request: Request, exc: Exception) -> Response:
            message = str(exc)
            return error_response(status, message, field_of(message), headers)

        return handler

    app.add_exception_handler(ValidationError, plain(422))
    app.add_exception_handler(UnknownModel, plain(404))
    app.add_exception_handler(Unauthorized, plain(401, {"WWW-Authenticate": "Bearer"}))
    app.add_exception_handler(BodyTooLarge, plain(413))
    app.add_exception_handler(UnsupportedMediaType, plain(415))

    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        return error_response(exc.status_code, str(exc.detail), headers=getattr(exc, "headers", None))

    async def request_invalid(request: Request, exc: RequestValidationError) -> Response:
        first = exc.errors()[0] if exc.errors() else {}
        loc = [str(p) for p in first.get("loc", ()) if p not in ("query", "path", "body", "header")]
        field = ".".join(loc) or None
        expected = first.get("msg", "Input should be a valid value").replace("Input should be", "expected")
        message = f"{field or 'request'}: {expected}, got {shown(first.get('input'))}"
        return error_response(422, message, field)

    async def client_gone(request: Request, exc: ClientDisconnect) -> Response:
        # the client hung up mid-upload: nobody to answer, nothing wrong here (499, as proxies log it)
        return Response(status_code=499)

    async def server_error(request: Request, exc: Exception) -> Response:
        # The request body can hold subject data: log only where it happened and what went wrong.
        log.error("internal error on %s %s: %s", request.method, request.url.path, exc, exc_info=exc)
        return error_response(500, "internal server error")

    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(RequestValidationError, request_invalid)
    app.add_exception_handler(ClientDisconnect, client_gone)
    app.add_exception_handler(Exception, server_error)
