"""``POST /v1/models/{name}/score``: raw windows in (JSON or ``.npy``), scores equal to ``predict_proba`` out.

Decisions:

- JSON bodies carry µV by default (people read and type µV); ``.npy`` bodies default to volts, the unit of
  :meth:`ModelBundle.predict_proba` and of every array inside the package, so a client can send its arrays
  untouched and get bit-identical scores (``?units=`` overrides).
- Small bodies (one or a few windows) are decoded and scored on the event loop: that takes well under a
  millisecond, less than a hand-off to the thread pool costs. Larger bodies go to the thread pool so the
  server keeps answering probes and streams meanwhile.
"""

from __future__ import annotations

import numpy as np
import orjson
from fastapi import APIRouter, Path, Query, Request
from starlette.concurrency import run_in_threadpool
from starlette.responses import Response

from bci_brake.units import UNITS
from bci_brake.validation import SampleRangeError, ValidationError, shown

from ..decode import NPY_DEFAULT_UNITS, windows_from_json, windows_from_npy
from ..errors import UnsupportedMediaType, field_of
from ..schemas import ErrorResponse, ScoreRequest, ScoreResponse

router = APIRouter(prefix="/v1", tags=["scoring"])

JSON = "application/json"
NPY = "application/x-npy"
#: Query parameters the route reads; anything else is refused (a misspelt ``?unit=`` was ignored).
DOCUMENTED_PARAMS = ("sfreq", "units")
#: ... and those taken besides them: clients that open streams with ``?api_key=`` may send it here too (it is
#: no credential on REST routes, which read the key from the headers).
QUERY_PARAMS = (*DOCUMENTED_PARAMS, "api_key")
#: Bodies up to this size are scored inline on the event loop (a few windows of 60 × 200 samples: ~1 ms of work).
INLINE_MAX_BYTES = 256 * 1024

_REQUEST_BODY = {
    "required": True,
    "description": (
        "Raw EEG windows: the last (context_s + window_s) · sfreq samples before each scored instant, unfiltered "
        "(the model applies its own causal preprocessing).\n\n"
        "- `application/json`: see the schema; channels in any order named by `ch_names` (extras ignored), "
        "units µV unless `units` says otherwise.\n"
        "- `application/x-npy`: one array written by `numpy.save`, float32 or float64, shape "
        "(n_windows, n_channels, n_times) or (n_channels, n_times), channels in the model card's order, "
        "volts unless `?units=` says otherwise; `?sfreq=` is required."
    ),
    "content": {
        JSON: {
            "schema": ScoreRequest.model_json_schema(),
            "example": {"window": [[0.0] * 4] * 2, "sfreq": 200, "ch_names": ["Cz", "Pz"], "units": "uV"},
        },
        NPY: {"schema": {"type": "string", "format": "binary"}},
    },
}


def _error(description: str) -> dict:
    return {"model": ErrorResponse, "description": description}


_RESPONSES = {
    401: _error("Missing or wrong API key (when the server has one)."),
    404: _error("No such model or version is served."),
    413: _error("Body larger than the server's limit."),
    415: _error("Content type other than application/json or application/x-npy, or a compressed body "
                "(Content-Encoding other than identity, Transfer-Encoding other than chunked)."),
    422: _error("Invalid input: shape, channels (missing ones are named), sfreq, window length, NaN/Inf, units "
                "(amplitudes off by 10^6), malformed JSON or npy, unknown or missing fields, unknown query parameters, "
                "invalid model name."),
}


def _score(served, content_type: str, body: bytes, sfreq: float | None, units: str | None) -> tuple[bytes, int]:
    bundle = served.bundle
    if content_type == JSON:
        if sfreq is not None or units is not None:
            raise ValidationError(
                f"{'sfreq' if sfreq is not None else 'units'}: expected it in the JSON body for JSON requests, "
                "got a query parameter"
            )
        X, field, where = windows_from_json(body, bundle)
    else:
        X, field = windows_from_npy(body, sfreq, NPY_DEFAULT_UNITS if units is None else units, bundle), "windows"
        where = None
    try:
        result = bundle.score(X, name=field)
    except SampleRangeError as exc:  # found in the model's channel order: named as the client sent it
        if where is None:
            raise
        raise exc.at(where(*exc.index)) from None
    out = {
        "model": served.ref,
        "p_brake": np.ascontiguousarray(result.p_brake, dtype=np.float64),
        "i_eeg": np.ascontiguousarray(result.i_eeg, dtype=np.int64),
        "threshold": float(bundle.threshold),
        "quality": result.quality.tolist(),
    }
    return orjson.dumps(out, option=orjson.OPT_SERIALIZE_NUMPY), len(result.p_brake)


def _check_codings(request: Request, header: str, allowed: str) -> None:
    """Refuse a body sent in any coding of `header` but `allowed`; every coding counts, of a comma-separated
    list and of repeated header lines alike."""
    codings = ", ".join(v.strip() for v in request.headers.getlist(header)).lower()
    if any(c.strip() not in ("", allowed) for c in codings.split(",")):
        raise UnsupportedMediaType(f"{header}: expected {allowed} (an uncompressed body), got {shown(codings)}")


@router.post(
    "/models/{name}/score",
    summary="Score raw EEG windows",
    response_model=ScoreResponse,
    responses=_RESPONSES,
    openapi_extra={"requestBody": _REQUEST_BODY},
)
async def score(
    request: Request,
    name: str = Path(description="Model name, or name@version to pin a version (default: the highest)."),
    sfreq: float | None = Query(None, description="Sampling rate in Hz of an npy body (required for npy)."),
    units: str | None = Query(None, description=f"Units of an npy body, one of {', '.join(UNITS)} (default V). "
                              "JSON bodies give units in the body."),
) -> Response:
    # FastAPI ignores unknown parameters: ?unit=uV would score the windows in the default units
    unknown = [p for p in request.query_params if p not in QUERY_PARAMS]
    if unknown:
        # the field is the parameter's name when it reads as one: a long or odd name is quoted, bounded, only
        field = unknown[0] if field_of(f"{unknown[0]}: ") == unknown[0] else "query"
        raise ValidationError(f"{field}: expected only the query parameters {', '.join(DOCUMENTED_PARAMS)}, "
                              f"got {shown(unknown[0])}")
    # FastAPI reads the last of repeated parameters: ?units=uV&units=V would score the window as volts
    for param in ("sfreq", "units"):
        if len(values := request.query_params.getlist(param)) > 1:
            raise ValidationError(f"{param}: expected one query parameter, got {len(values)} "
                                  f"({', '.join(shown(v) for v in values)})")
    served = request.app.state.registry.get(name)
    content_type = request.headers.get("content-type", "").partition(";")[0].strip().lower()
    if content_type not in (JSON, NPY):
        raise UnsupportedMediaType(f"content-type: expected {JSON} or {NPY}, got {content_type or 'none'}")
    # the body is read as sent: a gzip body would be refused as malformed npy or JSON, which misleads; uvicorn
    # undoes a chunked transfer coding only, so the bytes of any other (gzip, chunked) reach the route as sent
    _check_codings(request, "content-encoding", "identity")
    _check_codings(request, "transfer-encoding", "chunked")
    body = await request.body()
    if len(body) <= INLINE_MAX_BYTES:
        payload, n = _score(served, content_type, body, sfreq, units)
    else:
        payload, n = await run_in_threadpool(_score, served, content_type, body, sfreq, units)
    request.app.state.metrics.windows_scored.labels(served.ref).inc(n)
    return Response(payload, media_type=JSON)
