"""Request bodies straight to NumPy windows in a model's channel order, in volts.

The windows themselves (shape, finite samples, plausible amplitudes) are validated once, by the bundle that scores
them (:meth:`bci_brake.bundle.ModelBundle.score`, with the request's field name). JSON bodies are parsed with orjson
and converted with one ``np.asarray`` (no per-element pydantic objects; samples must be JSON numbers); ``.npy``
bodies are read with ``allow_pickle=False``. Every problem raises
:class:`~bci_brake.validation.ValidationError` naming the field and the expected value (HTTP 422).
"""

from __future__ import annotations

import functools
import io
import math
from collections.abc import Sequence

import numpy as np
import orjson

from bci_brake.channels import canonical_name, pick_indices
from bci_brake.units import to_volts, volts_per_unit
from bci_brake.validation import ValidationError, check_sfreq, check_unique

#: Fields of a JSON score request.
JSON_FIELDS = ("windows", "window", "sfreq", "ch_names", "units")
#: Units of JSON bodies when none are given (people read µV); npy bodies default to volts (see the score route).
JSON_DEFAULT_UNITS = "uV"
NPY_DEFAULT_UNITS = "V"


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
        raise ValidationError(f"ch_names: expected a list of channel names, got {type(ch_names).__name__}")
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


_KIND_NAMES = {"b": "booleans", "U": "strings", "S": "strings", "O": "non-numeric values"}


def json_samples(value, name: str, ndim: int) -> np.ndarray:
    """Parsed JSON samples as float64, refusing anything but numbers (and ``null``, which becomes NaN and is
    refused later as non-finite): numeric strings and booleans are not silently converted.

    Parameters
    ----------
    value : nested lists from the JSON document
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
        return X.astype(np.float64, copy=False)
    # object arrays come from nulls or integers beyond int64; bool is an int subclass, hence the exact types
    if X.dtype.kind == "O" and all(v is None or type(v) in (int, float) for v in X.flat):
        return X.astype(np.float64)
    raise ValidationError(f"{name}: expected JSON numbers, got {_KIND_NAMES.get(X.dtype.kind, str(X.dtype))}")


def windows_from_json(body: bytes, bundle) -> tuple[np.ndarray, str]:
    """Windows of a JSON score request (see :class:`api.schemas.ScoreRequest`).

    Returns
    -------
    X : ndarray, shape (n_windows, n_model_channels, n_samples), float64
        Volts, channels in the model card's order; not yet checked against the model's window length.
    field : str
        ``"windows"`` or ``"window"``: the field they came from, for the messages of later checks.
    """
    try:
        doc = orjson.loads(body)
    except orjson.JSONDecodeError as exc:
        raise ValidationError(f"body: expected a JSON object, got invalid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise ValidationError(f"body: expected a JSON object, got {type(doc).__name__}")
    unknown = [k for k in doc if k not in JSON_FIELDS]
    if unknown:
        raise ValidationError(f"{unknown[0]}: expected only the fields {', '.join(JSON_FIELDS)}, got {unknown[0]!r}")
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
        X = X[:, index]
    return to_volts(X, units, name=name), name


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
    if dtype.kind != "f":
        raise ValidationError(f"windows: expected float32 or float64 samples, got {dtype}")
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
