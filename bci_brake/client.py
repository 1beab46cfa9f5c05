"""HTTP and WebSocket client of the scoring service (``bci-brake serve``).

::

    client = bb.BrakeClient("http://127.0.0.1:8000/v1/models/riemann", api_key=None)
    scores = client.score(X_raw_volts, sfreq=200, ch_names=names)   # .p_brake: bundle.predict_proba(X) per batch
    with client.stream(sfreq=200, ch_names=names, step_s=0.05) as s:
        for chunk in chunks:                                          # (n_channels, n_samples), volts
            for msg in s.send(chunk):                                 # the scores this chunk completed
                print(msg["sample"], msg["p_brake"])

Windows travel as ``.npy`` in their own dtype (float64 stays float64), so the scores are bit-identical to scoring
the same batches in process. A request holds at most ``batch_size`` windows and 8 MiB (87 float64 windows of
60 × 200): a larger array is scored in several batches, which agree with one in-process call to rounding (about
1e-15), as batches of other sizes do in process. Connection failures are retried with back-off; HTTP errors never
are, and become :class:`BrakeClientError` carrying the server's message.
"""

from __future__ import annotations

import io
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from urllib.parse import unquote, urlsplit, urlunsplit

import httpx
import numpy as np
import orjson

from .bundle import input_ch_names, parse_ref
from .channels import pick_indices
from .units import volts_per_unit
from .validation import (
    BciBrakeError,
    ValidationError,
    check_api_key,
    check_count,
    check_names,
    check_positive,
    check_real_array,
    check_stream_calibration_s,
    is_finite_number,
    shown,
)

#: Connection-level failures worth another try (the request never reached the server, or the server closed an
#: idle keep-alive connection as it was reused). Timeouts reading a response are not among them.
RETRYABLE = (httpx.ConnectError, httpx.ConnectTimeout, httpx.RemoteProtocolError, httpx.ReadError, httpx.WriteError)
#: Largest request body the client sends; the server's default limit is 16 MiB.
MAX_REQUEST_BYTES = 8 * 1024 * 1024
#: Transport dtypes of stream chunks the server takes.
STREAM_DTYPES = ("float32", "float64")


class BrakeClientError(BciBrakeError):
    """The server refused a request, or could not be reached.

    Attributes
    ----------
    status : int or None
        HTTP status (or WebSocket close code); None when the server could not be reached.
    message : str
        The server's ``detail`` (or the connection error).
    field : str or None
        The request field the server named.
    scores : list of dict
        From :meth:`StreamConnection.send`: the score messages of the chunk read before the error, in order: the
        windows before a sample beyond ±1 V, or for a unit mix-up or all-flat refusal those of the chunk's
        earlier 128-window slices (the server scores and sends a long chunk a slice at a time); empty otherwise.
    """

    def __init__(self, status: int | None, message: str, field: str | None = None, scores: list | None = None):
        super().__init__(f"{status}: {message}" if status is not None else message)
        self.status = status
        self.message = message
        self.field = field
        self.scores = [] if scores is None else list(scores)

    def __reduce__(self):
        # pickled by its fields, not by the one formatted argument: a worker process's error (labeling through a
        # server with n_jobs > 1 or dask) then reaches the caller as raised, not as an unpicklable result
        return type(self), (self.status, self.message, self.field, self.scores)


@dataclass(frozen=True)
class Scores:
    """Scores of a batch of windows, in request order.

    Attributes
    ----------
    model : str
        ``name@version`` that scored.
    p_brake : ndarray of float, shape (n_windows,)
    i_eeg : ndarray of int, shape (n_windows,)
        1 where ``p_brake >= threshold``.
    quality : list of str
        ``"ok"`` or ``"artifact"`` per window.
    threshold : float
    """

    model: str
    p_brake: np.ndarray
    i_eeg: np.ndarray
    quality: list[str]
    threshold: float

    def __len__(self) -> int:
        return int(self.p_brake.shape[0])


def _split_url(url: str) -> tuple[str, str | None]:
    """Base URL and the model named by a ``.../v1/models/NAME`` URL (None when it names none)."""
    if not isinstance(url, str):
        raise ValidationError(f"url: expected http(s)://HOST:PORT[/v1/models/NAME], got {type(url).__name__}")
    try:
        parts = urlsplit(url.rstrip("/"))
    except ValueError:  # an unclosed IPv6 bracket ("http://[::1/...")
        raise ValidationError(f"url: expected http(s)://HOST:PORT[/v1/models/NAME], got {url!r}") from None
    # a netloc without a host (":8000") reads as no host to websockets (a raw InvalidURI) and as a DNS failure to httpx
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValidationError(f"url: expected http(s)://HOST:PORT[/v1/models/NAME], got {url!r}")
    try:
        parts.port  # noqa: B018 - raises on a port that is not 0-65535 (httpx and websockets raise their own)
    except ValueError:
        raise ValidationError(f"url: expected a port from 0 to 65535 in http(s)://HOST:PORT, got {url!r}") from None
    path, model = parts.path, None
    marker = "/v1/models/"
    if marker in path + "/":  # the listing's URL, .../v1/models, names the server and no model
        path, _, model = (path + "/").partition(marker)
        # percent-decoded as the server decodes its path (urllib.parse.quote writes name@2 as name%402)
        model = unquote(model.split("/")[0]) or None
    return urlunsplit((parts.scheme, parts.netloc, path, "", "")), model


#: Longest stretch of an error body that is not the service's JSON (a proxy's HTML page) quoted in a message.
MAX_FOREIGN_DETAIL = 200


def _detail(content: bytes, fallback: str) -> tuple[str, str | None]:
    """The ``detail`` and ``field`` of an error body (`fallback` when the body is not the service's JSON)."""
    try:
        body = orjson.loads(content)
    except orjson.JSONDecodeError:
        body = None
    if not isinstance(body, dict) or "detail" not in body:
        # another server's page (a proxy's 502, a web server's 404) spans lines and kilobytes: the CLI prints
        # errors as one line, so it is quoted collapsed and shortened
        text = " ".join(content.decode("utf-8", "replace").split())
        if len(text) > MAX_FOREIGN_DETAIL:
            text = text[: MAX_FOREIGN_DETAIL - 3] + "..."
        return text or fallback, None
    return str(body["detail"]), body.get("field")


def _answer(response: httpx.Response, keys: tuple[str, ...] = ()) -> dict:
    """The JSON object of a successful answer, holding `keys`; :class:`BrakeClientError` for anything else (another
    server on that port, a redirect, which the client does not follow), rather than a bare JSON or key error."""
    try:
        body = orjson.loads(response.content)
    except orjson.JSONDecodeError:
        body = None
    if isinstance(body, dict) and all(k in body for k in keys):
        return body
    got = f"{response.headers.get('content-type') or 'no content type'}, {len(response.content)} bytes"
    if response.is_redirect:
        got += f", a redirect to {response.headers.get('location')}, which the client does not follow"
    url = response.url.copy_with(query=None)
    raise BrakeClientError(response.status_code, f"{url}: expected a bci-brake server's JSON answer, got {got}")


def _attempts(n: int) -> str:
    return f"{n} attempt" if n == 1 else f"{n} attempts"


class BrakeClient:
    """Client of a bci-brake scoring server.

    Parameters
    ----------
    url : str
        ``http://HOST:PORT`` or ``http://HOST:PORT/v1/models/NAME[@VERSION]`` (the latter picks the model).
    api_key : str, optional
        Sent as ``Authorization: Bearer KEY``.
    timeout : float or httpx.Timeout, optional
        Seconds per request (None: no limit).
    retries : int
        Extra attempts after a connection failure (exponential back-off from 0.1 s). HTTP errors are never
        retried.
    batch_size : int
        Most windows per request; fewer when a request would exceed 8 MiB.
    model : str, optional
        Model name (``name`` or ``name@version``) when the URL names none. Without either, the server's only
        model is used.
    """

    def __init__(self, url: str, api_key: str | None = None, timeout: float = 10.0, retries: int = 3,
                 batch_size: int = 1024, model: str | None = None):
        self.base_url, url_model = _split_url(url)
        self.model = model or url_model
        if self.model is not None:
            parse_ref(self.model)
        self.api_key = check_api_key(api_key)
        self.retries = check_count(retries, "retries", minimum=0)
        # seconds, or what httpx takes as well (None: no limit; an httpx.Timeout)
        if timeout is not None and not isinstance(timeout, httpx.Timeout):
            timeout = check_positive(timeout, "timeout")
        self.timeout = timeout
        self.batch_size = check_count(batch_size, "batch_size")
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self._http = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout)
        self._cards: dict[str, dict] = {}

    # -- plumbing --------------------------------------------------------------------------------------------
    def _request(self, method: str, path: str, **kwargs) -> httpx.Response:
        self._check_open()
        for attempt in range(self.retries + 1):
            try:
                response = self._http.request(method, path, **kwargs)
                break
            except RETRYABLE as exc:
                if attempt == self.retries:
                    raise BrakeClientError(
                        None, f"{self.base_url}: could not connect after {_attempts(attempt + 1)} ({exc})"
                    ) from None
                time.sleep(0.1 * 2**attempt)
            except httpx.TimeoutException as exc:  # the server took the request: another try could repeat it
                waited = f"{self.timeout:g} s" if isinstance(self.timeout, int | float) else "the timeout"
                raise BrakeClientError(None, f"{self.base_url}: no answer within {waited} ({type(exc).__name__}); "
                                             "pass a longer timeout= (bci-brake label and live: --timeout-s) for "
                                             "large batches or a busy server") from None
            except httpx.HTTPError as exc:
                raise BrakeClientError(None, f"{self.base_url}: request failed ({type(exc).__name__}: {exc})") from None
        if response.status_code >= 400:
            message, field = _detail(response.content, response.reason_phrase)
            raise BrakeClientError(response.status_code, message, field)
        return response

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._http.is_closed

    def _check_open(self) -> None:
        """Refuse a request once :meth:`close` has run (httpx would raise a bare RuntimeError)."""
        if self.closed:
            raise BrakeClientError(None, f"{self.base_url}: expected an open client, got one closed by close()")

    def _model(self, model: str | None) -> str:
        model = model or self.model
        if model:
            # checked as the server checks it: a '?', '#' or '/' would take the request to another route (405, 404,
            # or no valid WebSocket URL) before the server could name the model
            parse_ref(model)
            return model
        names = [m["name"] for m in self.models()]
        if len(names) != 1:
            raise ValidationError(
                f"model: expected a model name (URL .../v1/models/NAME or model=) when the server holds "
                f"{len(names)} models, got none; served: {', '.join(names) or 'none'}"
            )
        self.model = names[0]
        return self.model

    def close(self) -> None:
        """Close the keep-alive connections."""
        self._http.close()

    def __enter__(self) -> BrakeClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- REST ------------------------------------------------------------------------------------------------
    def health(self) -> bool:
        """True when the server reports ready (at least one model loaded); False when it is not, or cannot be
        reached.

        Raises
        ------
        BrakeClientError
            The client was closed (:meth:`close`).
        """
        self._check_open()
        try:
            return self._http.get("/readyz").status_code == 200
        except httpx.TransportError:
            return False

    def models(self) -> list[dict]:
        """Card summaries of the served models (``GET /v1/models``)."""
        response = self._request("GET", "/v1/models")
        models = _answer(response, ("models",))["models"]
        # another server's "models" (a list of ids, null) would be a bare KeyError or TypeError where names are read
        if not isinstance(models, list) or not all(isinstance(m, dict) and isinstance(m.get("name"), str)
                                                   for m in models):
            url = response.url.copy_with(query=None)
            raise BrakeClientError(response.status_code, f"{url}: expected a bci-brake server's list of models (each "
                                                         f"with a name), got {shown(models)}")
        return models

    def model_card(self, model: str | None = None) -> dict:
        """The full card of `model` (default: the client's model), cached."""
        model = self._model(model)
        if model not in self._cards:
            self._cards[model] = _answer(self._request("GET", f"/v1/models/{model}"))
        return self._cards[model]

    def score(self, windows, sfreq: float, ch_names: Sequence[str] | None = None, units: str = "V",
              model: str | None = None) -> Scores:
        """Score raw windows on the server.

        Parameters
        ----------
        windows : array-like, shape (n_windows, n_channels, n_times) or (n_channels, n_times)
            Raw EEG in `units`. Sent in its own float dtype (float64 keeps scores bit-identical to in-process
            ``ModelBundle.predict_proba`` of the same batches: see the module docstring).
        sfreq : float
            Sampling rate in Hz.
        ch_names : sequence of str, optional
            Channel of each row; reordered (and extras dropped) here to the model card's order. None: the rows
            already are in the card's order.
        units : str
            Units of `windows` (V by default, the package's unit); converted on the server.
        model : str, optional
            ``name`` or ``name@version`` (default: the client's model).

        Returns
        -------
        Scores
        """
        model = self._model(model)
        X = check_real_array(windows, "windows")
        if X.dtype not in (np.float32, np.float64):  # the server takes these two (float16, longdouble, integers)
            X = X.astype(np.float64)
        if X.ndim == 2:
            X = X[np.newaxis]
        if X.ndim != 3 or X.shape[0] == 0:
            raise ValidationError(f"windows: expected shape (n_windows >= 1, n_channels, n_times), got {X.shape}")
        volts_per_unit(units)  # before any request, as the stream checks it (None went as ?units= and read as '')
        if ch_names is not None:
            ch_names = check_names(ch_names)
            card_names = input_ch_names(self.model_card(model))
            if len(ch_names) != X.shape[1]:
                raise ValidationError(f"ch_names: expected {X.shape[1]} names (one per row), got {len(ch_names)}")
            if list(ch_names) != list(card_names):
                X = X[:, pick_indices(ch_names, card_names, what="ch_names")]
        step = max(1, min(self.batch_size, MAX_REQUEST_BYTES // max(1, X[0].nbytes)))
        params = {"sfreq": check_positive(sfreq, "sfreq"), "units": units}
        headers = {"content-type": "application/x-npy"}
        parts = []
        for lo in range(0, X.shape[0], step):
            buf = io.BytesIO()
            np.save(buf, np.ascontiguousarray(X[lo : lo + step]), allow_pickle=False)
            r = self._request("POST", f"/v1/models/{model}/score", content=buf.getvalue(), params=params,
                              headers=headers)
            parts.append(_answer(r, ("model", "p_brake", "i_eeg", "quality", "threshold")))
            model = parts[0]["model"]  # later batches pin the version that scored the first
        return Scores(
            model=parts[0]["model"],
            p_brake=np.concatenate([np.asarray(p["p_brake"], dtype=np.float64) for p in parts]),
            i_eeg=np.concatenate([np.asarray(p["i_eeg"], dtype=np.int64) for p in parts]),
            quality=[q for p in parts for q in p["quality"]],
            threshold=float(parts[0]["threshold"]),
        )

    # -- streaming -------------------------------------------------------------------------------------------
    def stream(self, sfreq: float, ch_names: Sequence[str], step_s: float | None = None, units: str = "V",
               dtype: str = "float64", model: str | None = None,
               calibration_s: float | None = None) -> StreamConnection:
        """Open a streaming connection (use as a context manager).

        Parameters
        ----------
        sfreq : float
            Sampling rate in Hz.
        ch_names : sequence of str
            Channel of each row of the chunks you will send (any order; extras ignored by the server).
        step_s : float, optional
            Seconds between scores (default: the model's).
        units : str
            Units of the chunks (V by default).
        dtype : {"float64", "float32"}
            Transport dtype of the chunks.
        model : str, optional
            ``name`` or ``name@version``.
        calibration_s : float, optional
            Seconds at the start the server calibrates the model to this driver on, unscored (default: the
            card's new-driver calibration; 0 = none; at most 600). See :attr:`StreamConnection.calibration`.
        """
        # checked before a connection opens, so a mistake is named here and leaves no connection behind
        self._check_open()
        if dtype not in STREAM_DTYPES:
            raise ValidationError(f"dtype: expected one of {', '.join(STREAM_DTYPES)}, got {shown(dtype)}")
        if calibration_s is not None:  # the server's check, before connecting
            check_stream_calibration_s(calibration_s)
        volts_per_unit(units)
        start = {"sfreq": check_positive(sfreq, "sfreq"), "ch_names": check_names(ch_names), "units": units,
                 "dtype": dtype}
        if step_s is not None:
            start["step_s"] = check_positive(step_s, "step_s")
        if calibration_s is not None:
            start["calibration_s"] = float(calibration_s)
        model = self._model(model)
        parts = urlsplit(self.base_url)
        scheme = "wss" if parts.scheme == "https" else "ws"
        url = urlunsplit((scheme, parts.netloc, f"{parts.path}/v1/models/{model}/stream", "", ""))
        return StreamConnection(url, start, self.api_key, timeout=self.timeout, retries=self.retries)


class StreamConnection:
    """One streaming session: :meth:`send` a chunk, get the scores it completed.

    Parameters
    ----------
    url : str
        ``ws://`` or ``wss://`` URL of the model's stream.
    start : dict
        The start message (sfreq, ch_names, units, dtype, optional step_s and calibration_s).
    api_key : str, optional
    timeout : float or httpx.Timeout, optional
        Seconds to wait for the connection (its handshake included) and for each reply the stream owes (None: no
        limit). Of an httpx.Timeout, its read timeout bounds both: ``read=None`` waits on a server that takes the
        connection and never answers, as a REST request with it does.
    retries : int
        Extra connection attempts after a refused connection (exponential back-off from 0.1 s).

    Attributes
    ----------
    ready : dict
        The server's start reply (model, n_times, ch_names in the model's order, step, step_s, calibration_s).
    calibration : dict or None
        The server's ``{"type": "calibrated", "seconds", "center", "scale"}`` once the calibration span is in.
    """

    def __init__(self, url: str, start: dict, api_key: str | None, timeout=10.0, retries: int = 0):
        from websockets.exceptions import ConnectionClosed, InvalidMessage, InvalidStatus
        from websockets.sync.client import connect

        headers = {"Authorization": f"Bearer {api_key}"} if api_key else None
        self._url = url
        self._dtype = np.dtype(start["dtype"])  # before connecting: a bad one must not leave a connection open
        self._n_rows = len(start["ch_names"])
        # the client's timeout (a number, or an httpx.Timeout: its read timeout) bounds every wait for a reply
        self._timeout = getattr(timeout, "read", timeout)
        for attempt in range(int(retries) + 1):
            try:
                # entered as the context manager websockets 17.1 asks for (a bare connect() warns, and later
                # versions return a reconnecting iterator); close() closes it
                self._ws = connect(url, additional_headers=headers, max_size=None,
                                   open_timeout=self._timeout).__enter__()
                break
            except InvalidStatus as exc:
                message, field = _detail(exc.response.body or b"", exc.response.reason_phrase)
                raise BrakeClientError(exc.response.status_code, message, field) from None
            except TimeoutError as exc:
                # with a timeout of ours, the server took the connection and did not answer (another try would wait
                # again); without one, the OS gave up connecting (ETIMEDOUT), a failure like a refused connection
                if self._timeout is not None:
                    raise BrakeClientError(None, f"{url}: no answer to the connection within {self._timeout:g} s") \
                        from None
                error = exc
            # closed before the handshake's answer (REST calls retry httpx's RemoteProtocolError): InvalidMessage,
            # or ConnectionClosed when the hang-up is seen before the request is sent
            except (OSError, InvalidMessage, ConnectionClosed) as exc:
                error = exc
            if attempt == int(retries):
                raise BrakeClientError(None, f"{url}: could not connect after {_attempts(attempt + 1)} ({error})") \
                    from None
            time.sleep(0.1 * 2**attempt)
        self._early: list[dict] = []  # messages read while looking for an error, in arrival order
        try:
            try:
                self._ws.send(orjson.dumps(start).decode())
            except ConnectionClosed as exc:  # closed by the server right after the handshake (a restart: 1012)
                raise self._closed(exc) from None
            self.ready = self._receive()
            # another kind of server's answer would be a KeyError or ValueError below, with the connection open
            if self.ready.get("type") != "ready" or not all(is_finite_number(self.ready.get(k))
                                                            for k in ("n_times", "step", "sfreq")):
                raise BrakeClientError(None, f"{url}: expected a bci-brake stream's ready message (n_times, step, "
                                             f"sfreq), got {shown(self.ready)}")
        except BaseException:  # refused, or no answer: the connection is not handed out, so close it here
            self._ws.close()
            raise
        self._n_times, self._step = int(self.ready["n_times"]), int(self.ready["step"])
        self._received = 0
        self._next_end = self._n_times - 1
        # the calibration span is not scored: the first window ends on the grid at or after its end
        self._calib_n = int(round(float(self.ready.get("calibration_s", 0.0)) * float(self.ready["sfreq"])))
        if self._calib_n:
            self._next_end += -(-(self._calib_n - self._n_times + 1) // self._step) * self._step
        self.calibration = None

    def _receive(self, timeout: float | None = None) -> dict:
        """The next server message; an error message, a closed connection or no message within the client's
        timeout raises :class:`BrakeClientError` (with the server's detail when it sent one before closing). An
        explicit `timeout` raises TimeoutError instead."""
        from websockets.exceptions import ConnectionClosed

        if self._early:
            return self._early.pop(0)
        try:
            raw = self._ws.recv(timeout=self._timeout if timeout is None else timeout)
            message = orjson.loads(raw)
        except ConnectionClosed as exc:
            raise self._closed(exc) from None
        except orjson.JSONDecodeError:
            message = None
        except TimeoutError:
            if timeout is not None:
                raise
            # the late replies would be taken as the next chunk's: closed, so a later send fails rather than
            # returning the scores of earlier windows
            self._ws.close()
            raise BrakeClientError(None, f"{self._url}: no answer within {self._timeout:g} s (stream closed); pass a "
                                         "longer timeout= for a busy server") from None
        if not isinstance(message, dict):  # another kind of WebSocket server (an echo, a chat): nothing to wait for
            self._ws.close()
            got = f"a binary message of {len(raw)} bytes" if isinstance(raw, bytes) else shown(raw)
            raise BrakeClientError(None, f"{self._url}: expected a bci-brake stream's JSON message, got {got}")
        if message.get("type") == "error":
            raise BrakeClientError(self._close_code(), message.get("detail", "stream error"), message.get("field"))
        return message

    def _close_code(self) -> int | None:
        """The close code the server sends after an error message (None if it does not close within 1 s)."""
        from websockets.exceptions import ConnectionClosed

        try:
            self._ws.recv(timeout=1.0)
        except ConnectionClosed as exc:
            return exc.rcvd.code if exc.rcvd is not None else None
        except TimeoutError:
            pass
        return None

    def _closed(self, exc) -> BrakeClientError:
        """The error to raise for a connection the server closed: its last error message when one is queued."""
        from websockets.exceptions import ConnectionClosed

        code = exc.rcvd.code if exc.rcvd is not None else None
        try:
            while True:
                message = orjson.loads(self._ws.recv(timeout=0))
                if isinstance(message, dict) and message.get("type") == "error":
                    return BrakeClientError(code, message.get("detail", "stream error"), message.get("field"))
        except (ConnectionClosed, TimeoutError, orjson.JSONDecodeError):
            return BrakeClientError(code, f"stream closed ({exc})")

    def _check_for_error(self) -> None:
        """Raise the server's error for the chunks sent so far, when it has already arrived (a chunk that
        completes no window gets no reply unless it was refused)."""
        try:
            self._early.append(self._receive(timeout=0))
        except TimeoutError:
            pass

    def send(self, chunk) -> list[dict]:
        """Send one chunk and return the score messages of the windows it completed.

        Parameters
        ----------
        chunk : array-like, shape (n_channels, n_samples)
            Raw samples, rows in the start message's channel order, in its units; at most the server's chunk
            limit (1 MiB by default: about 2180 samples of 60 float64 channels), above which it closes the stream.

        Returns
        -------
        scores : list of dict
            ``{"type": "score", "sample", "t", "p_brake", "i_eeg", "quality"}`` per completed window.

        Raises
        ------
        BrakeClientError
            The server refused a chunk (e.g. NaN) and closed the stream: its detail and the close code, from
            this call or, when the refusal had not arrived yet, the next. Or no reply came within the client's
            timeout; the stream is then closed, as its later replies would not match the chunks sent. Its
            ``scores`` are the score messages this call read before the error (see
            :class:`BrakeClientError`).
        """
        x = np.ascontiguousarray(check_real_array(chunk, "chunk"), dtype=self._dtype)
        if x.ndim != 2 or x.shape[0] != self._n_rows:
            raise ValidationError(f"chunk: expected shape ({self._n_rows}, n_samples), got {x.shape}")
        from websockets.exceptions import ConnectionClosed

        try:
            self._ws.send(x.tobytes())
        except ConnectionClosed as exc:
            raise self._closed(exc) from None
        self._received += x.shape[1]
        if self._calib_n and self.calibration is None and self._received >= self._calib_n:
            self.calibration = self._receive()  # the server calibrates before it scores
        due = 0 if self._received <= self._next_end else (self._received - 1 - self._next_end) // self._step + 1
        self._next_end += due * self._step
        if not due:
            self._check_for_error()
        scores: list[dict] = []
        try:
            for _ in range(due):
                scores.append(self._receive())
        except BrakeClientError as exc:  # the scores sent before the refusal are the client's, not lost with it
            exc.scores = scores
            raise
        return scores

    def scores(self, chunks: Iterable) -> Iterator[dict]:
        """Send every chunk of `chunks`, yielding score messages as they arrive."""
        for chunk in chunks:
            yield from self.send(chunk)

    def close(self) -> None:
        """Close the connection (the server frees its state)."""
        self._ws.close()

    def __enter__(self) -> StreamConnection:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
