"""Request bodies straight to NumPy windows in a model's channel order, in volts.

The windows themselves (shape, finite samples, plausible amplitudes) are validated once, by the bundle that scores
them (:meth:`bci_brake.bundle.ModelBundle.score`, with the request's field name). JSON sample arrays are decoded
by simdjson straight into float64 (no Python float per sample, no pydantic objects); anything else, and any body
that is not a rectangular array of numbers, goes through orjson and one ``np.asarray``, whose checks name the
problem. ``.npy`` bodies are read with ``allow_pickle=False``. Every problem raises
:class:`~bci_brake.validation.ValidationError` naming the field and the expected value (HTTP 422).
"""

from __future__ import annotations

import functools
import io
import math
from collections.abc import Callable, Sequence

import numpy as np
import orjson
import simdjson

from bci_brake.channels import canonical_name, pick_indices
from bci_brake.units import to_volts, volts_per_unit
from bci_brake.validation import ValidationError, check_sfreq, check_unique, shown

#: Fields of a JSON score request.
JSON_FIELDS = ("windows", "window", "sfreq", "ch_names", "units")
#: Units of JSON bodies when none are given (people read µV); npy bodies default to volts (see the score route).
JSON_DEFAULT_UNITS = "uV"
NPY_DEFAULT_UNITS = "V"
#: Most channel names a request or stream may send, and their longest name: beyond any cap with its aux channels
#: and any label, and a bound on what the channel-order cache holds per entry (a refused request's list is cached
#: too, when its channels resolved).
MAX_CH_NAMES, MAX_CH_NAME_CHARS = 1024, 64


def channel_index(ch_names, model_ch_names: Sequence[str], n_rows: int | None = None) -> np.ndarray | None:
    """Rows of the sent channels that give the model's channels, in the model's order.

    Parameters
    ----------
    ch_names : list of str
        Channel of each sent row (any order, extra channels allowed, any cap spelling).
    model_ch_names : sequence of str
        The model card's channel order.
    n_rows : int, optional
        Number of rows sent, checked against ``len(ch_names)``.

    Returns
    -------
    index : ndarray of int, shape (n_model_channels,), or None
        None when the sent order already is the model's (no copy needed). Read-only (it is cached).
    """
    if not isinstance(ch_names, list) or not all(isinstance(n, str) for n in ch_names):
        got = type(ch_names).__name__
        if isinstance(ch_names, list):  # "got list" would name what was asked for: name the first non-string
            i, bad = next((i, n) for i, n in enumerate(ch_names) if not isinstance(n, str))
            got = f"{shown(bad)} ({type(bad).__name__}) at position {i}"
        raise ValidationError(f"ch_names: expected a list of channel names, got {got}")
    if len(ch_names) > MAX_CH_NAMES:
        raise ValidationError(f"ch_names: expected at most {MAX_CH_NAMES} channel names, got {len(ch_names)}")
    if (longest := max(map(len, ch_names), default=0)) > MAX_CH_NAME_CHARS:
        raise ValidationError(f"ch_names: expected names of at most {MAX_CH_NAME_CHARS} characters, got one of "
                              f"{longest}")
    if n_rows is not None and len(ch_names) != n_rows:
        raise ValidationError(f"ch_names: expected {n_rows} names (one per channel row sent), got {len(ch_names)}")
    return _cached_index(tuple(ch_names), tuple(model_ch_names))


@functools.lru_cache(maxsize=256)
def _cached_index(ch_names: tuple[str, ...], model_ch_names: tuple[str, ...]) -> np.ndarray | None:
    # A client sends the same channel list with every request: resolve it once, not 60 names per request.
    check_unique([canonical_name(n) for n in ch_names], what="ch_names")
    index = pick_indices(ch_names, model_ch_names, what="ch_names")
    if index.size == len(ch_names) and np.array_equal(index, np.arange(index.size)):
        return None
    index.flags.writeable = False
    return index


def load_json(body: bytes | str, sample_fields: dict[str, int]):
    """``orjson.loads(body)``, except that the sample field comes back as a float64 array when it holds a
    rectangular array of JSON numbers of the expected dimensions.

    simdjson copies the numbers of such an array straight into one buffer, ~3× faster than building one Python
    float per sample (0.27 against 0.69 ms for a 60 × 200 window) and bit-identical. The fast path proves the
    array rectangular before it trusts simdjson's flattening: every row has the same length, and the body holds no
    ``[`` beyond the arrays it has counted (so no row hides a nested array). Anything else (other types, nulls,
    ragged or empty arrays, duplicate keys, invalid JSON) is parsed by orjson, so the checks that follow see the
    document as it was sent and name what is wrong.

    Parameters
    ----------
    body : bytes or str
        The JSON text.
    sample_fields : dict of str to int
        Fields that may hold the samples, with their number of dimensions; the fast path applies when the
        document has exactly one of them.

    Raises
    ------
    orjson.JSONDecodeError
        The body is not valid JSON.
    """
    fast = _rectangular_samples(body, sample_fields)
    return fast if fast is not None else orjson.loads(body)


def _rectangular_samples(body: bytes | str, sample_fields: dict[str, int]) -> dict | None:
    if body[:3] == b"\xef\xbb\xbf" or body[:1] == "\ufeff":
        return None  # simdjson skips a byte order mark; orjson refuses it, as RFC 8259 lets a parser do
    try:
        doc = simdjson.Parser().parse(body)
        if not isinstance(doc, simdjson.Object):
            return None
        names = list(doc.keys())
        present = [k for k in names if k in sample_fields and doc[k] is not None]  # null: absent (ScoreRequest)
        if len(present) != 1 or len(set(names)) != len(names):
            return None
        sample_field = present[0]
        samples = doc[sample_field]
        shape, n_arrays = _shape_of(samples, sample_fields[sample_field])
        if shape is None:
            return None
        out = {}
        for name in names:
            if name != sample_field:
                value = doc[name]
                out[name] = value.as_list() if isinstance(value, simdjson.Array) else (
                    value.as_dict() if isinstance(value, simdjson.Object) else value)
                n_arrays += _count_lists(out[name])
        if body.count(b"[" if isinstance(body, bytes) else "[") != n_arrays:
            return None
        flat = np.frombuffer(samples.as_buffer(of_type="d"), dtype=np.float64)
    except (ValueError, TypeError, RuntimeError):  # simdjson's parse, type and depth errors: orjson names them
        return None
    if flat.size != math.prod(shape):
        return None
    out[sample_field] = flat.reshape(shape)
    return out


def _shape_of(samples, ndim: int) -> tuple[tuple[int, ...] | None, int]:
    """Shape of a simdjson array of `ndim` levels with equal lengths at each level (None otherwise), and the
    number of arrays it is made of."""
    level = [samples]
    shape = []
    n_arrays = 0
    for depth in range(ndim):
        if not all(isinstance(a, simdjson.Array) for a in level):
            return None, 0
        n = len(level[0])
        if n == 0 or any(len(a) != n for a in level):
            return None, 0
        shape.append(n)
        n_arrays += len(level)
        if depth < ndim - 1:
            level = [child for a in level for child in a]
    return tuple(shape), n_arrays


def _count_lists(value) -> int:
    """Number of lists in a parsed JSON value (each one a ``[`` in the text)."""
    if isinstance(value, list):
        return 1 + sum(_count_lists(v) for v in value)
    if isinstance(value, dict):
        return sum(_count_lists(v) for v in value.values())
    return 0


_KIND_NAMES = {"b": "booleans", "U": "strings", "S": "strings", "O": "non-numeric values"}


def json_samples(value, name: str, ndim: int) -> np.ndarray:
    """Parsed JSON samples as float64, refusing anything but numbers (and ``null``, which becomes NaN and is
    refused later as non-finite): numeric strings and booleans are not silently converted.

    Parameters
    ----------
    value : nested lists from the JSON document, or the float64 array :func:`load_json` made of them
    name : str
        Field name used in the messages.
    ndim : int
        Dimensions expected, for the messages.
    """
    try:
        X = np.asarray(value)
    except (ValueError, TypeError):
        raise ValidationError(f"{name}: expected a rectangular {ndim}-D array of numbers, got ragged lists") from None
    if X.dtype.kind in "iuf":
        # numpy turns booleans among numbers into 0/1; the fast path's arrays hold none (it refuses them)
        if not isinstance(value, np.ndarray) and any(type(v) is bool for v in np.asarray(value, dtype=object).flat):
            raise ValidationError(f"{name}: expected JSON numbers, got booleans among them")
        return X.astype(np.float64, copy=False)
    # object arrays come from nulls or integers beyond int64; bool is an int subclass, hence the exact types
    if X.dtype.kind == "O" and all(v is None or type(v) in (int, float) for v in X.flat):
        return X.astype(np.float64)
    raise ValidationError(f"{name}: expected JSON numbers, got {_KIND_NAMES.get(X.dtype.kind, str(X.dtype))}")


def as_sent(ch_names: Sequence[str], row: int) -> str:
    """A sent channel as messages name it: ``"channel 'O2' (row 0 as sent)"``, its name as the client spelled it."""
    return f"channel {shown(ch_names[row])} (row {row} as sent)"


def windows_from_json(body: bytes, bundle) -> tuple[np.ndarray, str, Callable[[int, int, int], str] | None]:
    """Windows of a JSON score request (see :class:`api.schemas.ScoreRequest`).

    Returns
    -------
    X : ndarray, shape (n_windows, n_model_channels, n_samples), float64
        Volts, channels in the model card's order; not yet checked against the model's window length.
    field : str
        ``"windows"`` or ``"window"``: the field they came from, for the messages of later checks.
    where : callable or None
        ``where(window, channel, sample)`` of `X` (the model's order) as the messages of later checks name that
        sample: by the channel's name and row as sent. None when the rows were sent in the model's order.
    """
    try:
        doc = load_json(body, {"windows": 3, "window": 2})
    except orjson.JSONDecodeError as exc:
        raise ValidationError(f"body: expected a JSON object, got invalid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise ValidationError(f"body: expected a JSON object, got {type(doc).__name__}")
    unknown = [k for k in doc if k not in JSON_FIELDS]
    if unknown:
        raise ValidationError(f"{unknown[0]}: expected only the fields {', '.join(JSON_FIELDS)}, "
                              f"got {shown(unknown[0])}")
    # null is the documented default of both (ScoreRequest): a client writing the unused one as null sent one
    doc = {k: v for k, v in doc.items() if v is not None or k not in ("windows", "window")}
    if ("windows" in doc) == ("window" in doc):
        got = "both" if "windows" in doc else "neither"
        raise ValidationError(f"windows: expected exactly one of 'windows' (3-D) or 'window' (2-D), got {got}")
    for required in ("sfreq", "ch_names"):
        if required not in doc:
            raise ValidationError(f"{required}: expected a value, got none (the field is required)")
    check_sfreq(doc["sfreq"], bundle.sfreq)
    units = doc.get("units", JSON_DEFAULT_UNITS)
    volts_per_unit(units)
    name, ndim = ("windows", 3) if "windows" in doc else ("window", 2)
    X = json_samples(doc[name], name, ndim)
    if X.ndim != ndim:
        dims = "[n_windows][n_channels][n_times]" if ndim == 3 else "[n_channels][n_times]"
        raise ValidationError(f"{name}: expected {ndim} dimensions {dims}, got {X.ndim}")
    if ndim == 2:
        X = X[np.newaxis]
    index = channel_index(doc["ch_names"], bundle.input_ch_names, n_rows=X.shape[1])
    if index is not None:
        # checked as sent: every sent row (used or not, as the stream does), named as the client named it
        if not np.isfinite(X).all():
            w, c, t = np.argwhere(~np.isfinite(X))[0]
            raise ValidationError(f"{name}: expected finite values, got NaN/Inf (first at window {w}, "
                                  f"{as_sent(doc['ch_names'], c)}, sample {t})")
        X = X[:, index]
        sent = doc["ch_names"]

        def where(w: int, c: int, t: int) -> str:
            return f"window {w}, {as_sent(sent, int(index[c]))}, sample {t}"

        return to_volts(X, units, name=name), name, where
    return to_volts(X, units, name=name), name, None


_NPY_MAGIC = b"\x93NUMPY"


@functools.lru_cache(maxsize=64)
def _npy_header(header: bytes) -> tuple[tuple[int, ...], bool, np.dtype]:
    # numpy parses the header dict with ast.literal_eval (~0.1 ms); a client repeats the same header.
    from numpy.lib import format as npy_format

    fp = io.BytesIO(header)
    version = npy_format.read_magic(fp)
    read = npy_format.read_array_header_1_0 if version == (1, 0) else npy_format.read_array_header_2_0
    return read(fp)


def _read_npy(body: bytes) -> np.ndarray:
    """The array of a .npy body, read without pickles and without trusting the header's size.

    The header is parsed first and the declared shape must account for exactly the bytes that follow, so a
    forged header cannot make the server allocate more than the body holds. The result is a read-only view of
    `body` (no copy).
    """
    try:
        if body[:6] != _NPY_MAGIC or len(body) < 10:
            raise ValueError("no .npy magic string")
        size_end = 10 if body[6] == 1 else 12  # the header length takes 2 bytes in format 1.0, 4 after
        header_end = size_end + int.from_bytes(body[8:size_end], "little")
        shape, fortran_order, dtype = _npy_header(body[:header_end])
    except Exception as exc:  # numpy raises ValueError, EOFError or tokenizer errors on corrupt headers
        raise ValidationError(
            f"body: expected an array in .npy format (numpy.save), got unreadable data ({exc})"
        ) from None
    if dtype.kind != "f" or dtype.itemsize not in (4, 8):
        raise ValidationError(f"windows: expected float32 or float64 samples, got {dtype}")
    if not all(type(d) is int and d >= 0 for d in shape):  # numpy's header check lets True through as 1
        raise ValidationError(f"body: expected an array shape of non-negative integers, got {tuple(shape)}")
    # numpy cannot shape even an empty array whose other dimensions overflow
    if math.prod(d for d in shape if d) * dtype.itemsize > np.iinfo(np.intp).max:
        raise ValidationError(f"body: expected an array of fewer than 2**63 bytes, got shape {tuple(shape)}")
    expected = math.prod(shape) * dtype.itemsize
    got = len(body) - header_end
    if got != expected:
        raise ValidationError(
            f"body: expected {expected} bytes of array data for shape {tuple(shape)} {dtype}, got {got} (truncated?)"
        )
    X = np.frombuffer(body, dtype=dtype, offset=header_end) if expected else np.empty(0, dtype=dtype)
    return X.reshape(shape, order="F" if fortran_order else "C")


def windows_from_npy(body: bytes, sfreq: float | None, units: str, bundle) -> np.ndarray:
    """Windows of an ``application/x-npy`` body: shape (n, ch, t) or (ch, t), the model card's channel order.

    Returns
    -------
    X : ndarray, shape (n_windows, n_model_channels, n_samples) or (n_model_channels, n_samples), float
        Volts, the body's float dtype; not yet checked against the model's window length.
    """
    if sfreq is None:
        raise ValidationError("sfreq: expected the sampling rate as the ?sfreq= query parameter (Hz), got none")
    check_sfreq(sfreq, bundle.sfreq)
    volts_per_unit(units)
    X = _read_npy(body)
    n_ch = len(bundle.input_ch_names)
    if X.ndim in (2, 3) and X.shape[-2] != n_ch:
        raise ValidationError(
            f"windows: expected {n_ch} channels in the model card's order, got {X.shape[-2]} "
            "(send JSON with ch_names to have channels picked and reordered)"
        )
    return to_volts(X, units, name="windows")
