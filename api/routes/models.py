"""Model listing and cards."""

from __future__ import annotations

import orjson
from fastapi import APIRouter, Path, Request
from starlette.responses import Response

from ..schemas import ErrorResponse, ModelCard, ModelList

router = APIRouter(prefix="/v1", tags=["models"])

_ERRORS = {
    401: {"model": ErrorResponse, "description": "Missing or wrong API key (when the server has one)."},
    404: {"model": ErrorResponse, "description": "No such model or version is served."},
    422: {"model": ErrorResponse, "description": "Invalid model name (path separators, '..')."},
}


def summary(served, versions: list[int]) -> dict:
    """The short card of a served bundle, as listed by ``GET /v1/models``."""
    bundle = served.bundle
    spec = bundle.window_spec
    return {
        **bundle.card.summary(),
        "name": served.name,
        "version": served.version,
        "model": served.ref,
        "versions": versions,
        "n_times": bundle.n_times,
        "window_s": spec.window_s,
        "context_s": spec.context_s,
    }


@router.get("/models", response_model=ModelList, summary="Served models (highest version of each)",
            responses={401: _ERRORS[401]})
async def list_models(request: Request) -> Response:
    reg = request.app.state.registry
    models = [summary(reg.get(name), reg.versions(name)) for name in reg.models]
    return Response(orjson.dumps({"models": models}), media_type="application/json")


@router.get("/models/{name}", response_model=ModelCard, summary="Full model card", responses=_ERRORS)
async def model_card(
    request: Request,
    name: str = Path(description="Model name, or name@version to pin a version (default: the highest)."),
) -> Response:
    served = request.app.state.registry.get(name)
    # the registry address is the identity clients use (it equals the card's when saved with save_to_registry)
    card = {**served.bundle.card.to_dict(), "name": served.name, "version": served.version}
    return Response(orjson.dumps(card, option=orjson.OPT_SERIALIZE_NUMPY), media_type="application/json")
