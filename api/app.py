"""The FastAPI application: :func:`create_app` wires registry, security, metrics and routers.

The registry is loaded once, in the lifespan, before the first request. No CORS middleware is installed: the
service is called by programs, and a browser front end must be allowed explicitly by whoever deploys it.
WebSockets, which browsers open across sites, refuse an ``Origin`` other than the ``Host`` on a server without a key;
a keyless app built for a loopback interface (``host=``, as ``bci-brake serve`` builds it) also refuses a ``Host``
other than a loopback name, which is what a DNS-rebinding page sends.
"""

from __future__ import annotations

import os
import sys
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import Depends, FastAPI

from bci_brake import __version__
from bci_brake.validation import check_api_key, check_count

from .errors import install_handlers
from .metrics import Metrics, MetricsMiddleware
from .registry import ModelRegistry
from .routes import health, models, score, stream
from .security import (
    DEFAULT_MAX_BODY_BYTES,
    BodyLimitMiddleware,
    LoopbackHostMiddleware,
    install_log_redaction,
    is_loopback,
    require_api_key,
)

#: Default limit of one streaming chunk message: about 4 s of 60 float32 channels at 1 kHz.
DEFAULT_MAX_CHUNK_BYTES = 1024 * 1024
#: Environment variables read by :func:`create_app_from_env` (used by ``bci-brake serve --workers N``).
ENV_REGISTRY = "BCI_BRAKE_REGISTRY"
ENV_API_KEY = "BCI_BRAKE_API_KEY"
ENV_MAX_BODY = "BCI_BRAKE_MAX_BODY_BYTES"
ENV_HOST = "BCI_BRAKE_HOST"

DESCRIPTION = """Brake-intention scores (I_EEG) from raw EEG windows.

Every route under `/v1` needs `Authorization: Bearer KEY` or `X-API-Key: KEY` when the server has a key.
Errors share one body, `{"detail": "what: expected X, got Y", "field": "what"}`.
Streaming (`WS /v1/models/{name}/stream`) is described in the README: JSON start message, binary or JSON
chunks, one score message per step."""


def _limit_torch_threads() -> None:
    """One torch intra-op thread per worker for CNN bundles (``BCI_BRAKE_TORCH_THREADS`` overrides): requests
    are already concurrent, and oversubscribed cores only add latency. The bundles' scoring helpers cap their
    threads by this setting (:mod:`bci_brake.threads`)."""
    if "torch" in sys.modules:
        from bci_brake.threads import ENV_THREADS, scoring_threads

        sys.modules["torch"].set_num_threads(scoring_threads() if os.environ.get(ENV_THREADS) else 1)


def create_app(
    registry: str | os.PathLike | ModelRegistry | None = "models/registry",
    api_key: str | None = None,
    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
    max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES,
    host: str | None = None,
) -> FastAPI:
    """Build the scoring service.

    Parameters
    ----------
    registry : path-like or ModelRegistry or None
        Directory of ``<name>/<version>/`` bundles, loaded at start-up, or a registry already loaded. A missing,
        empty or unreadable one still starts the server; ``/readyz`` then answers 503 with the reason.
    api_key : str, optional
        When set, every ``/v1`` route (REST and WebSocket) requires it.
    max_body_bytes : int
        Largest request body in bytes (larger → 413); a positive whole number (``1024.0`` counts as 1024).
    max_chunk_bytes : int
        Largest streaming message in bytes (larger → close 1009); a positive whole number.
    host : str, optional
        The interface the app is served on (``bci-brake serve --host``). Without `api_key` on a loopback one,
        every request and WebSocket handshake whose ``Host`` header is not a loopback name (``localhost``,
        127.0.0.0/8, ``[::1]``, any port) is refused with 403. None (an app served otherwise, a test client)
        checks no ``Host``.

    Returns
    -------
    FastAPI
    """
    # whole numbers of bytes, checked here: int() would raise on NaN and inf, and cut 1.5 to 1 without a word
    max_body_bytes = check_count(max_body_bytes, "max_body_bytes", whole_floats=True)
    max_chunk_bytes = check_count(max_chunk_bytes, "max_chunk_bytes", whole_floats=True)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        install_log_redaction()
        reg = registry if isinstance(registry, ModelRegistry) else ModelRegistry.load(registry)
        _limit_torch_threads()
        app.state.registry = reg
        app.state.metrics.models_loaded.set(len(reg.loaded))
        yield

    check_api_key(api_key)
    app = FastAPI(
        title="bci-brake scoring service",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
    )
    app.state.api_key = api_key or None
    app.state.max_chunk_bytes = max_chunk_bytes
    app.state.metrics = Metrics()
    app.state.registry = ModelRegistry(reason="registry: not loaded yet (server starting)")
    install_handlers(app)
    protected = [Depends(require_api_key)] if app.state.api_key else []
    app.include_router(health.router)
    app.include_router(models.router, dependencies=protected)
    app.include_router(score.router, dependencies=protected)
    app.include_router(stream.router)  # checks the key itself: WebSockets may pass it as ?api_key=
    app.add_api_websocket_route("/{path:path}", stream.unknown_path)  # last: WebSockets to no route above
    if app.state.api_key is None and host is not None and is_loopback(host):
        app.add_middleware(LoopbackHostMiddleware)  # innermost: its 403s are counted in the metrics
    app.add_middleware(BodyLimitMiddleware, max_body_bytes=max_body_bytes)
    app.add_middleware(MetricsMiddleware, metrics=app.state.metrics)
    return app


def create_app_from_env() -> FastAPI:
    """App factory for ``uvicorn --factory`` (several workers): settings from ``BCI_BRAKE_*`` variables."""
    return create_app(
        registry=Path(os.environ.get(ENV_REGISTRY, "models/registry")),
        api_key=os.environ.get(ENV_API_KEY) or None,
        max_body_bytes=int(os.environ.get(ENV_MAX_BODY, DEFAULT_MAX_BODY_BYTES)),
        host=os.environ.get(ENV_HOST) or None,
    )
