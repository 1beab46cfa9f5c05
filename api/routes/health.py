"""Liveness, readiness and Prometheus metrics (never behind the API key: probes and scrapers carry none).

The probes answer ``HEAD`` as they answer ``GET``, without the body: load balancers and orchestrators probe with
either. ``HEAD`` is left out of the OpenAPI document, which describes each operation once.
"""

from __future__ import annotations

import orjson
from fastapi import APIRouter, Request
from starlette.responses import Response

from ..schemas import HealthResponse, ReadyResponse

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=HealthResponse, summary="Liveness: the process answers")
async def healthz() -> Response:
    return Response(b'{"status":"ok"}', media_type="application/json")


router.add_api_route("/healthz", healthz, methods=["HEAD"], include_in_schema=False)


@router.get(
    "/readyz",
    response_model=ReadyResponse,
    summary="Readiness: at least one model is served",
    responses={503: {"model": ReadyResponse, "description": "No model is served (empty registry or all refused)."}},
)
async def readyz(request: Request) -> Response:
    reg = request.app.state.registry
    ready = bool(reg.models)
    body = {
        "status": "ready" if ready else "not ready",
        "loaded": reg.loaded,
        "refused": [{"model": r.model, "reason": r.reason} for r in reg.refused],
    }
    if not ready:
        body["reason"] = reg.reason
    return Response(orjson.dumps(body), status_code=200 if ready else 503, media_type="application/json")


router.add_api_route("/readyz", readyz, methods=["HEAD"], include_in_schema=False)


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text exposition format."}},
)
async def metrics(request: Request) -> Response:
    m = request.app.state.metrics
    return Response(m.render(), media_type=m.content_type)
