"""``WS /v1/models/{name}/stream``: raw chunks in, a score every ``step_s`` out.

Protocol (all JSON text messages except binary chunks):

1. client → ``{"sfreq": 200, "ch_names": [...], "step_s": 0.05, "units": "uV", "dtype": "float32",
   "calibration_s": 120}`` (``step_s`` defaults to the model's, ``units`` to µV, ``dtype`` of binary chunks to
   float32, ``calibration_s`` to the card's new-driver calibration seconds — 0 for a model without one or to
   skip it);
2. server → ``{"type": "ready", "model": "name@version", "n_times": 200, "ch_names": [card order], "step": 10,
   "step_s": 0.05, "sfreq": 200, "calibration_s": 120, "preprocessing": "..."}``; with a calibration phase, the
   first ``calibration_s`` seconds are not scored, and once they are in the server sends
   ``{"type": "calibrated", "seconds": ..., "center": ..., "scale": ...}`` (this driver's score statistics,
   :class:`bci_brake.streaming.StreamScorer`) before the first score;
3. client → chunks: binary, C-order (n_channels sent, n_samples) in the start message's channel order and
   dtype, or JSON ``{"chunk": [[...], ...]}``;
4. server → for every window due: ``{"type": "score", "sample": i, "t": i / sfreq, "p_brake": p, "i_eeg": 0|1,
   "quality": "ok"|"artifact"}``, where ``i`` is the index of the window's last sample counted from the first
   sample of the stream. The first window ends at sample ``n_times - 1``, then one every ``step`` samples.
   ``i_eeg`` is the card's detection rule over this stream's scores so far (its accumulator, if any, takes each
   score in turn); a CUSUM card is refused at another step than the one its threshold was fitted at.

Each connection decodes its chunks into volts in the model's channel order and hands them to a
:class:`bci_brake.streaming.StreamScorer`, which keeps the ring buffer of the last ``n_times`` raw samples and
the schedule, and scores every due window whole, on its own, through the bundle, whose causal preprocessing runs
over it exactly as offline: a streamed score equals ``predict_proba(window[None])`` on the same raw window, bit
for bit. Memory per connection is that buffer plus one chunk (at most ``max_chunk_bytes``; characters for JSON
chunks). Errors
send ``{"type": "error", "detail": ..., "field": ...}`` and close: 1008 for an invalid or late start message,
1009 for a chunk above the limit, 1007 for an invalid chunk. State is dropped when the client disconnects; a long
chunk is scored in slices of :data:`SLICE_WINDOWS` windows with their scores sent after each, so a client that
leaves mid-chunk stops its scoring within a slice. A window refused for a sample beyond ±1 V comes after the scores
of the windows before it (they are valid); a unit mix-up or all-flat refusal (or any other) sends none of its
slice's scores, only those of earlier slices already sent.
"""

from __future__ import annotations

import logging

import anyio
import numpy as np
import orjson
from fastapi import APIRouter, WebSocket
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocketDisconnect

from bci_brake.streaming import StreamScorer
from bci_brake.units import to_volts, volts_per_unit
from bci_brake.validation import BciBrakeError, SampleRangeError, ValidationError, check_positive, check_sfreq, shown

from ..decode import JSON_DEFAULT_UNITS, as_sent, channel_index, json_samples, load_json
from ..errors import deny_websocket, field_of
from ..registry import UnknownModel
from ..security import foreign_origin, key_matches, websocket_key

log = logging.getLogger("bci_brake.api")
router = APIRouter(prefix="/v1", tags=["streaming"])

START_FIELDS = ("sfreq", "ch_names", "step_s", "units", "dtype", "calibration_s")
DTYPES = {"float32": np.float32, "float64": np.float64}
#: Longest scoring step a stream may ask for (s): one score a minute.
MAX_STEP_S = 60.0
#: Seconds a client has to send its start message.
START_TIMEOUT_S = 10.0
#: More windows than this due in one chunk are scored in the thread pool, not on the event loop.
INLINE_MAX_WINDOWS = 4
#: Windows of a long chunk scored per thread-pool call: their scores go out before the next slice is scored, so
#: a client that left is noticed (the send fails) within one slice's work, not after the whole chunk's.
SLICE_WINDOWS = 128

PREPROCESSING_NOTE = (
    "each score runs the model's own causal preprocessing over the whole raw window (the last n_times samples), "
    "so it equals offline ModelBundle.predict_proba on the same window"
)


class StreamClosed(Exception):
    """Ends a connection with a WebSocket close code after an error message."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


class StreamSession:
    """Protocol state of one streaming connection: units, dtype and channel mapping, around its
    :class:`~bci_brake.streaming.StreamScorer` (:attr:`scorer`).

    Parameters
    ----------
    bundle : ModelBundle
        The model scoring the windows.
    start : dict
        The client's start message (see the module docstring).
    """

    def __init__(self, bundle, start):
        if not isinstance(start, dict):
            raise ValidationError(f"start: expected a JSON object, got {type(start).__name__}")
        unknown = [k for k in start if k not in START_FIELDS]
        if unknown:
            fields = ", ".join(START_FIELDS)
            raise ValidationError(f"{unknown[0]}: expected only the fields {fields}, got {shown(unknown[0])}")
        for required in ("sfreq", "ch_names"):
            if required not in start:
                raise ValidationError(f"{required}: expected a value, got none (the field is required)")
        self.bundle = bundle
        self.sfreq = check_sfreq(start["sfreq"], bundle.sfreq)
        self.n_sent = len(start["ch_names"]) if isinstance(start["ch_names"], list) else 0
        self.index = channel_index(start["ch_names"], bundle.input_ch_names)
        self.ch_names = start["ch_names"]
        self.units = start.get("units", JSON_DEFAULT_UNITS)
        volts_per_unit(self.units)
        dtype = start.get("dtype", "float32")
        if not isinstance(dtype, str) or dtype not in DTYPES:
            raise ValidationError(f"dtype: expected one of {', '.join(DTYPES)}, got {shown(dtype)}")
        self.dtype = np.dtype(DTYPES[dtype])
        step_s = check_positive(start.get("step_s", bundle.window_spec.step_s), "step_s")
        if step_s > MAX_STEP_S:
            raise ValidationError(f"step_s: expected at most {MAX_STEP_S:g} s between scores, got {step_s:g}")
        step = int(round(step_s * self.sfreq))
        if step < 1:
            raise ValidationError(f"step_s: expected at least one sample ({1 / self.sfreq:g} s), got {step_s:g}")
        cal = bundle.score_calibration
        default = cal.calibration_s if cal is not None else 0.0
        self.scorer = StreamScorer(bundle, step, start.get("calibration_s", default))  # it checks calibration_s

    def ready_message(self, ref: str) -> dict:
        """The server's reply to the start message."""
        return {
            "type": "ready", "model": ref, "n_times": self.scorer.n_times, "ch_names": list(self.bundle.input_ch_names),
            "sfreq": self.sfreq, "step": self.scorer.step, "step_s": self.scorer.step / self.sfreq,
            "calibration_s": self.scorer.calibration_n / self.sfreq, "preprocessing": PREPROCESSING_NOTE,
        }

    def decode(self, message: dict) -> np.ndarray:
        """A chunk message as (n_channels sent, n_samples) in its own units."""
        data = message.get("bytes")
        if data is not None:
            row = self.n_sent * self.dtype.itemsize
            if len(data) % row:
                raise ValidationError(
                    f"chunk: expected a multiple of {row} bytes ({self.n_sent} channels × {self.dtype}), got "
                    f"{len(data)}"
                )
            return np.frombuffer(data, dtype=self.dtype).reshape(self.n_sent, -1)
        try:
            doc = load_json(message.get("text") or "", {"chunk": 2})
        except orjson.JSONDecodeError as exc:
            raise ValidationError(f"chunk: expected JSON or binary, got invalid JSON ({exc})") from None
        if not isinstance(doc, dict) or set(doc) != {"chunk"}:
            raise ValidationError('chunk: expected a JSON object {"chunk": [[...], ...]}, got other fields')
        chunk = json_samples(doc["chunk"], "chunk", 2)
        if chunk.ndim != 2 or chunk.shape[0] != self.n_sent:
            raise ValidationError(f"chunk: expected shape ({self.n_sent}, n_samples), got {chunk.shape}")
        return chunk

    def push(self, chunk: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Append a chunk (shape (n_channels sent, n_samples), the start message's units and channel order);
        return what the due windows are cut from (:meth:`bci_brake.streaming.StreamScorer.push`)."""
        x = to_volts(chunk, self.units, name="chunk")
        # channels the model does not use are refused too, as over REST; named as sent, at its place in the stream
        if not np.isfinite(x).all():
            c, t = np.argwhere(~np.isfinite(x))[0]
            raise ValidationError(f"chunk: expected finite values, got NaN/Inf (first at {as_sent(self.ch_names, c)}, "
                                  f"sample {self.scorer.received + t})")
        if self.index is not None:
            x = x[self.index]
        return self.scorer.push(x, finite=True)

    def _as_sent(self, exc: SampleRangeError) -> SampleRangeError:
        """`exc`, found in the model's channel order, with its channel named as the client sent it."""
        c, i = exc.index
        return exc.at(f"{as_sent(self.ch_names, c if self.index is None else int(self.index[c]))}, sample {i}")

    def calibrate(self):
        """The scorer's :meth:`~bci_brake.streaming.StreamScorer.calibrate`, its errors named as sent."""
        try:
            return self.scorer.calibrate()
        except SampleRangeError as exc:
            raise self._as_sent(exc) from None

    def score(self, tail: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple[list[bytes], BciBrakeError | None]:
        """Score the due windows in turn, up to the first one refused.

        Returns
        -------
        messages : list of bytes
            One JSON score message per window scored, in order.
        error : BciBrakeError or None
            Why a window was refused, None when all were scored. For a sample beyond ±1 V (named as sent) the
            messages are the windows' before it, which are valid, as they would have been had the chunk been
            split before the refused window; for a unit mix-up, all-flat windows or any other refusal they are
            none: the windows before it are suspect too.
        """
        sfreq, messages = self.sfreq, []
        for i in range(ends.size):
            try:
                (s,) = self.scorer.score(tail, starts[i : i + 1], ends[i : i + 1])
            except SampleRangeError as exc:
                return messages, self._as_sent(exc)
            except BciBrakeError as exc:
                return [], exc
            messages.append(orjson.dumps({"type": "score", "sample": s.sample, "t": s.sample / sfreq,
                                          "p_brake": s.p_brake, "i_eeg": s.i_eeg, "quality": s.quality}))
        return messages, None


async def _send_error(websocket: WebSocket, exc: Exception) -> None:
    message = str(exc)
    await websocket.send_text(orjson.dumps({"type": "error", "detail": message, "field": field_of(message)}).decode())


async def _start(websocket: WebSocket, bundle) -> StreamSession:
    """Read and validate the start message; :class:`StreamClosed` (1008) when it is late or invalid."""
    try:
        with anyio.fail_after(START_TIMEOUT_S):
            first = await websocket.receive()
    except TimeoutError:
        raise StreamClosed(1008, f"start: expected a start message within {START_TIMEOUT_S:g} s, got none") from None
    if first["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(first.get("code", 1000))
    try:
        if first.get("text") is None:
            raise ValidationError("start: expected a JSON text message, got binary")
        try:
            start = orjson.loads(first["text"])
        except orjson.JSONDecodeError as exc:
            raise ValidationError(f"start: expected a JSON object, got invalid JSON ({exc})") from None
        return StreamSession(bundle, start)
    except BciBrakeError as exc:
        raise StreamClosed(1008, str(exc)) from None


async def _serve(websocket: WebSocket, session: StreamSession, limit: int, scored) -> None:
    """Answer chunks with scores until the client leaves; :class:`StreamClosed` on a bad chunk."""
    while True:
        message = await websocket.receive()
        if message["type"] == "websocket.disconnect":
            return
        size = len(message.get("bytes") or message.get("text") or "")
        if size > limit:
            raise StreamClosed(1009, f"chunk: expected at most {limit} bytes, got {size}")
        try:
            tail, starts, ends = session.push(session.decode(message))
            if session.scorer.calibration_pending:
                state = await run_in_threadpool(session.calibrate)
                await websocket.send_text(orjson.dumps({"type": "calibrated", "seconds": state.seconds,
                                                        "center": state.center, "scale": state.scale}).decode())
        except BciBrakeError as exc:
            raise StreamClosed(1007, str(exc)) from None
        for lo in range(0, ends.size, SLICE_WINDOWS):
            due = slice(lo, lo + SLICE_WINDOWS)
            if ends.size > INLINE_MAX_WINDOWS:
                replies, error = await run_in_threadpool(session.score, tail, starts[due], ends[due])
            else:
                replies, error = session.score(tail, starts[due], ends[due])
            scored.inc(len(replies))
            for reply in replies:
                await websocket.send_text(reply.decode())
            if error is not None:
                raise StreamClosed(1007, str(error))
        # receive() and send_text() return without suspending while chunks are queued and the socket is writable,
        # so a busy stream would score chunk after chunk and keep probes, pings and other connections off the loop
        await anyio.lowlevel.checkpoint()


@router.websocket("/models/{name}/stream")
async def stream(websocket: WebSocket, name: str) -> None:
    app = websocket.app
    expected = app.state.api_key
    if expected is not None and not key_matches(websocket_key(websocket.headers, websocket.query_params), expected):
        await deny_websocket(websocket, 401, "authorization: expected a valid API key (header or ?api_key=), got "
                                             "none or a wrong one")
        return
    if expected is None and (origin := foreign_origin(websocket.headers)) is not None:
        # no key to tell a browser page elsewhere from the operator's own programs: refuse what only browsers send
        await deny_websocket(websocket, 403, f"origin: expected no Origin header or this server's own, got "
                                             f"{shown(origin)} (a web page of another origin; browser clients need a "
                                             "server with --api-key)")
        return
    try:
        served = app.state.registry.get(name)
    except UnknownModel as exc:
        await deny_websocket(websocket, 404, str(exc))
        return
    except ValidationError as exc:
        await deny_websocket(websocket, 422, str(exc))
        return
    await websocket.accept()
    gauge = app.state.metrics.stream_connections
    gauge.inc()
    try:
        session = await _start(websocket, served.bundle)
        await websocket.send_text(orjson.dumps(session.ready_message(served.ref)).decode())
        await _serve(websocket, session, app.state.max_chunk_bytes, app.state.metrics.windows_scored.labels(served.ref))
    except StreamClosed as exc:
        try:
            await _send_error(websocket, exc)
            await websocket.close(code=exc.code)
        except (WebSocketDisconnect, RuntimeError):  # the client left before hearing why
            pass
    except WebSocketDisconnect:
        pass  # the client went away; its session goes with this frame
    except Exception:  # a bug, not the client's doing: say so (1011) rather than drop the connection
        log.exception("stream %s failed", served.ref)
        try:
            await _send_error(websocket, RuntimeError("internal server error"))
            await websocket.close(code=1011)
        except (WebSocketDisconnect, RuntimeError):
            pass
    finally:
        gauge.dec()


async def unknown_path(websocket: WebSocket, path: str) -> None:
    """A WebSocket to a path no route serves (a trailing slash, a typo): the uniform 404, where Starlette would
    answer a bare 403 that reads like a refused key. Registered after every other route (:func:`api.create_app`)."""
    await deny_websocket(websocket, 404, f"path: expected /v1/models/{{name}}/stream, got {shown('/' + path)}")
