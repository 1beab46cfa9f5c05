"""One place for input checks, so every boundary (CLI, Python, HTTP, files) words its errors the same way.

Every message names what was wrong and what was expected, e.g.
``"expected 60 channels, got 59: missing CPz"``. :class:`BciBrakeError` subclasses let the CLI print one line
and the HTTP layer map errors to status codes without string matching.
"""

from __future__ import annotations

import math
import os
import reprlib
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

#: Largest plausible peak-to-peak amplitude in volts of one channel within a window. Scalp EEG rarely swings
#: more than a few hundred µV; swings above 10 mV are almost always µV passed where volts were expected (off by
#: 10^6). Peak-to-peak rather than |x|: DC-coupled amplifiers (BioSemi, actiCHamp) record offsets of tens of mV,
#: which the causal preprocessing removes exactly.
MAX_ABS_VOLTS = 1e-2
#: Smallest plausible peak-to-peak amplitude in volts for a whole window: below 1 nV the data are almost always
#: volts passed where µV were expected (off by 10^-6) or all channels are flat.
MIN_PTP_VOLTS = 1e-9
#: Largest |sample| in volts any window may hold: beyond the input range of EEG and EMG amplifiers (DC offsets
#: reach tens of mV, hundreds at most), and where a window's covariance would overflow float64.
MAX_SAMPLE_VOLTS = 1.0


class BciBrakeError(Exception):
    """Base class of the errors users can cause; the CLI prints them as one line, HTTP maps them to 4xx."""


class ValidationError(BciBrakeError, ValueError):
    """Input has the wrong shape, type, value or units."""


class TooFewTargetsError(ValidationError):
    """A step's own cross-validation left one class (too few targets for its folds); a training fold it
    happens in is skipped like a fold with one class."""


class SampleRangeError(ValidationError):
    """A sample beyond ±:data:`MAX_SAMPLE_VOLTS` (:meth:`at_sample` words it).

    Constructed from a message alone, as callers that prefix a message rebuild an error of the same type, it
    carries no sample (`name` and `value` None, `index` empty).

    Attributes
    ----------
    name : str or None
        Field name of the checked array.
    value : float or None
        The sample, in volts.
    index : tuple of int
        Its place in the checked windows, (window, channel, sample), so that a caller that reordered or cut them
        before the check can name the sample as its client sent it (:meth:`at`); a stream's scorer re-raises it
        with (channel, sample since the stream's first) (:class:`~bci_brake.streaming.StreamScorer`).
    """

    def __init__(self, message: str, name: str | None = None, value: float | None = None, index: tuple = ()):
        super().__init__(message)
        self.name, self.value, self.index = name, value, tuple(int(i) for i in index)

    @classmethod
    def at_sample(cls, name: str, value: float, index: tuple, where: str) -> SampleRangeError:
        """The error of sample `value` (V) of field `name` at `index`, named in the message by `where`."""
        return cls(f"{name}: expected samples within ±{MAX_SAMPLE_VOLTS:g} V (beyond any EEG amplifier's range), "
                   f"got {value:.3g} V at {where}", name, float(value), index)

    def __reduce__(self):  # raised in joblib workers too: rebuilt with its fields, not from the message alone
        return SampleRangeError, (str(self), self.name, self.value, self.index)

    def at(self, where: str, name: str | None = None) -> SampleRangeError:
        """The same error with the sample named by `where` (and the field by `name`, default the same)."""
        return SampleRangeError.at_sample(self.name if name is None else name, self.value, self.index, where)


class ChannelError(ValidationError):
    """Channels are missing, duplicated or unknown."""


class DataFormatError(BciBrakeError):
    """A file or folder cannot be read: unknown format, truncated, empty or corrupt."""


class ModelError(BciBrakeError):
    """A model bundle is missing, corrupt, tampered with or incompatible."""


class ConfigError(BciBrakeError, ValueError):
    """A pipeline configuration (YAML) or option is invalid."""


def _bounded_repr():
    r = reprlib.Repr()
    r.maxlevel, r.maxstring, r.maxother = 3, 80, 80
    r.maxlist = r.maxtuple = r.maxdict = r.maxset = 6
    return r


_SHOWN = _bounded_repr()


def shown(value) -> str:
    """`value` as error messages quote it: its repr, bounded in depth and length, since a client may send a
    value nested 1000 levels deep (beyond ``repr``'s recursion limit) or megabytes long."""
    return _SHOWN.repr(value)


def describe_exception(exc: BaseException, limit: int = 200) -> str:
    """``"TypeName: message"`` of a third-party exception on one printable line of at most `limit` characters.

    Parsers quote the offending bytes and span several lines; the CLI prints errors as one line, so the
    message is collapsed and shortened here rather than at every call site.
    """
    text = " ".join(str(exc).split())
    text = "".join(c if c.isprintable() else "?" for c in text)
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def describe_missing(expected: Sequence[str], got: Iterable[str], limit: int = 8) -> str:
    """Return ``"missing A, B, ... (+k more)"`` for the names of `expected` absent from `got`."""
    got_set = set(got)
    missing = [name for name in expected if name not in got_set]
    if not missing:
        return ""
    shown = ", ".join(missing[:limit])
    more = f" (+{len(missing) - limit} more)" if len(missing) > limit else ""
    return f"missing {shown}{more}"


def check_unique(names: Sequence[str], what: str = "ch_names") -> None:
    """Raise :class:`ChannelError` when `names` holds duplicates."""
    seen: set[str] = set()
    dups = sorted({n for n in names if n in seen or seen.add(n)})
    if dups:
        raise ChannelError(f"{what}: expected unique names, got duplicates {', '.join(dups)}")


def check_names(value, name: str = "ch_names") -> list[str]:
    """`value` as a list of channel names, else raise :class:`ValidationError`: a single string (``list("Cz")``
    is ``["C", "z"]``), a mapping, a set (no order: its names would go to the rows in hash order) and anything else
    that is no collection of strings are refused."""
    listed = isinstance(value, Iterable) and not isinstance(value, str | bytes | Mapping | set | frozenset)
    names = list(value) if listed else None
    if names is None or not all(isinstance(n, str) for n in names):
        raise ValidationError(f"{name}: expected a list of channel names, got {shown(value)}")
    return names


def is_real_number(value) -> bool:
    """A real number: not a bool or a string, which ``float`` would also take."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def check_input_names(ch_names, aux_ch_names) -> tuple[list[str], list[str]]:
    """``(ch_names, aux_ch_names)`` as lists of names (:func:`check_names`); no EEG names are allowed beside aux
    ones (an EMG-only model), not alone: the input would hold no channel."""
    aux_ch_names = check_names(aux_ch_names, "aux_ch_names")  # "EMG" would be read as the channels E, M and G
    ch_names = check_names(ch_names)
    if not ch_names and not aux_ch_names:
        raise ValidationError("ch_names: expected at least one EEG or aux channel, got none")
    return ch_names, aux_ch_names


def is_ascii_integer(text: str, max_digits: int = 18) -> bool:
    """True when `text` is a whole number in at most `max_digits` ASCII digits, which ``int`` reads without
    overflow or its digit limit ("²" and "٣" are digits to ``str.isdigit``; the first is int()'s ValueError)."""
    return text.isascii() and text.isdigit() and len(text) <= max_digits


def is_finite_number(value) -> bool:
    """A real number (:func:`is_real_number`) that is finite; an integer beyond float range is not."""
    if not is_real_number(value):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def as_float(value) -> float:
    """The real number `value` (:func:`is_real_number`) as the float its shortest decimal reads: a NumPy float32
    0.4 is 0.4, not 0.4000000059604645, which a card would store and print (float64 and Python numbers are
    unchanged)."""
    return float(str(value)) if isinstance(value, np.floating) else float(value)


def check_positive(value: float, name: str) -> float:
    """Return `value` as float when finite and > 0, else raise :class:`ValidationError`.

    Strings and booleans are refused although ``float`` would take them: ``"200"`` or ``true`` sent as a rate is
    a client mistake, not a number.
    """
    if isinstance(value, (str, bytes, bool, np.bool_)):
        raise ValidationError(f"{name}: expected a positive finite number, got {shown(value)}")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: a JSON or YAML integer past float range
        raise ValidationError(f"{name}: expected a positive finite number, got {shown(value)}") from None
    if not np.isfinite(v) or v <= 0:
        raise ValidationError(f"{name}: expected a positive finite number, got {shown(value)}")
    return v


def check_seconds(value, name: str) -> None:
    """Raise :class:`ValidationError` unless `value` is a finite number >= 0 (a span or gap in seconds, 0
    allowed); callers keep `value` as given (a float32 converted to float rounds its samples otherwise)."""
    if not is_finite_number(value) or value < 0:
        raise ValidationError(f"{name}: expected a finite number of seconds >= 0, got {shown(value)}")


#: Largest seed: scikit-learn's estimators take seeds from 0 to 2**32 - 1.
MAX_SEED = 2**32 - 1


def check_seed(value, name: str = "random_state") -> int:
    """Return `value` as int when it is an integer from 0 to :data:`MAX_SEED`, else raise :class:`ValidationError`
    (a bool, a float such as 1.5 or None is not a seed: ``int`` would take most of them without a word)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or not 0 <= value <= MAX_SEED:
        raise ValidationError(f"{name}: expected an integer from 0 to {MAX_SEED}, got {shown(value)}")
    return int(value)


def check_count(value, name: str, minimum: int = 1, *, whole_floats: bool = False) -> int:
    """Return `value` as int when it is an integer of at least `minimum`, else raise :class:`ValidationError`.

    With `whole_floats`, a float that holds a whole number (10.0, ``np.float64(10)``) counts as that integer too;
    a fractional, infinite or NaN one is refused all the same.
    """
    number = value
    if whole_floats and isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer():
        number = int(value)
    if isinstance(number, (bool, np.bool_)) or not isinstance(number, (int, np.integer)) or number < minimum:
        wanted = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        raise ValidationError(f"{name}: expected {wanted}, got {shown(value)}")  # as given: -10.0, not -10
    return int(number)


#: Longest calibration span a stream or live session may ask for (s): it is held in memory until calibrated.
MAX_CALIBRATION_S = 600.0


def check_stream_calibration_s(value) -> None:
    """Raise :class:`ValidationError` unless `value` is a number from 0 to :data:`MAX_CALIBRATION_S` (a stream's or
    live session's calibration span, held in memory); text, None and NaN too, not a TypeError of the comparison.
    Here rather than in :mod:`bci_brake.streaming`, so that the client checks it without loading what scores."""
    if not (is_real_number(value) and 0 <= value <= MAX_CALIBRATION_S):
        raise ValidationError(f"calibration_s: expected 0 to {MAX_CALIBRATION_S:g} s, got {shown(value)}")


def check_flag(value, name: str) -> bool:
    """Return `value` as bool when it is True or False, else raise :class:`ValidationError` (a text such as "no"
    is true to ``bool``)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValidationError(f"{name}: expected True or False, got {shown(value)}")
    return bool(value)


def check_path(value, name: str = "path") -> Path:
    """`value` as a Path when it is a str or os.PathLike (not bytes), else raise :class:`ValidationError`."""
    if not isinstance(value, str | os.PathLike):
        raise ValidationError(f"{name}: expected a path, got {type(value).__name__}")
    text = os.fspath(value)
    if isinstance(text, str) and "\0" in text:  # no OS path holds one: file calls raised "embedded null byte"
        raise ValidationError(f"{name}: expected a path without NUL characters, got {shown(text)}")
    return Path(value)


def check_output_dir(path: str | os.PathLike, name: str = "out") -> Path:
    """Return `path` as a Path when it is, or can become, a writable directory; nothing is created.

    Checks the nearest existing ancestor, so ``FILE/sub`` is refused before any work is done rather than when
    the first result is written.
    """
    path = Path(path)
    existing = next((p for p in (path, *path.parents) if p.exists()), None)
    if existing is None:
        return path
    if not existing.is_dir():
        raise ValidationError(f"{name}: expected a writable directory, got a file {existing}")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValidationError(f"{name}: expected a writable directory, got permission denied on {existing}")
    return path


def check_output_file(path: str | os.PathLike, name: str = "out", what: str = "file") -> Path:
    """Return `path` as a Path when a file can be written there: its folder is, or can become, a writable
    directory (:func:`check_output_dir`, named ``"<name> folder"``) and `path` is no directory; checked before the
    work whose result it holds, not when that is written."""
    path = Path(path)
    check_output_dir(path.parent, f"{name} folder")
    if path.is_dir():
        raise ValidationError(f"{name}: expected a {what} to write, got the directory {path}")
    return path


def check_api_key(key: str | None) -> str | None:
    """Return `key` unless it has non-ASCII characters, control characters other than an inner tab, or
    whitespace at its ends: HTTP headers carry latin-1 bytes, cannot carry control characters (a tab between
    other characters they can) and lose the whitespace at their ends, so such a key could never match between
    client and server (a key read from a file with its newline, say)."""
    if key is not None and not isinstance(key, str):
        raise ValidationError(f"api_key: expected a string, got {type(key).__name__}")
    if key and not key.isascii():
        raise ValidationError("api_key: expected ASCII characters, got a key with non-ASCII characters")
    if key and (not key.replace("\t", " ").isprintable() or key != key.strip()):
        raise ValidationError("api_key: expected printable characters without spaces at its ends, got a key with "
                              "control characters or spaces at its ends")
    return key


def check_sfreq(sfreq: float, expected: float, name: str = "sfreq") -> float:
    """Raise unless `sfreq` equals `expected` (Hz) within 1e-6 relative tolerance."""
    v = check_positive(sfreq, name)
    if abs(v - expected) > 1e-6 * expected:
        raise ValidationError(f"{name}: expected {expected:g} Hz, got {v:g} Hz")
    return v


def check_real_array(value, name: str = "windows") -> np.ndarray:
    """`value` as an array of real numbers (integers or floats), else raise :class:`ValidationError`: ragged
    nested lists, complex numbers (they would lose their imaginary part), booleans (no samples: sent as 0/1 V, a
    model would score them), objects and strings are refused, and so are masked arrays with a masked sample
    (``np.asarray`` drops the mask: the masked samples would be scored as they are stored). A torch tensor is
    read detached, on the CPU (bfloat16, which numpy lacks, as float32)."""
    if isinstance(value, np.ma.MaskedArray):
        if n_masked := int(np.ma.count_masked(value)):
            raise ValidationError(f"{name}: expected an array without masked samples, got a masked array with "
                                  f"{n_masked} masked samples (read as stored); fill or drop them first")
        value = np.ma.getdata(value)
    torch = sys.modules.get("torch")  # imported by whoever made a tensor; not imported here
    if torch is not None and isinstance(value, torch.Tensor):
        value = value.detach().cpu()  # np.asarray raised torch's RuntimeError for a tensor that requires grad
        if value.dtype == torch.bfloat16:
            value = value.float()  # exact: every bfloat16 is a float32
    try:
        X = np.asarray(value)
    except (TypeError, ValueError):  # ragged nested lists
        raise ValidationError(f"{name}: expected a rectangular array of numbers, got ragged lists") from None
    if X.dtype.kind not in "iuf":
        raise ValidationError(f"{name}: expected real numbers (integers or floats), got {X.dtype}")
    return X


def check_windows(
    X: np.ndarray,
    n_channels: int,
    n_times: int,
    name: str = "windows",
    check_units: bool = True,
    check_range: bool = True,
) -> np.ndarray:
    """Validate raw windows and return them as C-contiguous float arrays of shape (n, n_channels, n_times).

    Parameters
    ----------
    X : array-like, shape (n, n_channels, n_times) or (n_channels, n_times)
        Raw EEG in volts; a single 2-D window is promoted to a batch of one.
    n_channels, n_times : int
        The shape a model expects per window.
    name : str
        Field name used in the messages.
    check_units : bool
        Refuse amplitudes that look like µV given as volts (or volts as µV).
    check_range : bool
        Refuse samples beyond ±:data:`MAX_SAMPLE_VOLTS` (after the units check).

    Returns
    -------
    X : ndarray, shape (n, n_channels, n_times), float32 or float64
        Integers become float64, float16 becomes float32 (every float16 is a float32) and floats wider than
        64 bits (``np.longdouble``) become float64, what the models compute in.
    """
    X = check_real_array(X, name)
    if X.ndim == 2:
        X = X[np.newaxis]
    if X.ndim != 3:
        raise ValidationError(
            f"{name}: expected shape (n_windows, {n_channels}, {n_times}) or ({n_channels}, {n_times}), "
            f"got {tuple(X.shape)}"
        )
    if X.shape[0] == 0:
        raise ValidationError(f"{name}: expected at least one window, got 0")
    if X.shape[1] != n_channels:
        raise ValidationError(f"{name}: expected {n_channels} channels, got {X.shape[1]}")
    if X.shape[2] != n_times:
        raise ValidationError(f"{name}: expected {n_times} samples per window, got {X.shape[2]}")
    if X.size == 0:  # a recording of no samples (check_recording) or no channels: min() of nothing is a ValueError
        raise ValidationError(f"{name}: expected at least one sample of each channel, got shape {X.shape[1:]}")
    if not np.issubdtype(X.dtype, np.floating):
        X = X.astype(np.float64)
    elif X.dtype.itemsize < 4:  # float16, as to_volts widens it and check_real_array a bfloat16 tensor
        X = X.astype(np.float32)
    lo, hi = check_finite(X, name, ("window", "channel", "sample"))
    if check_units:
        check_volts(X, name)  # first: a unit mix-up is named as one
    if check_range:
        _check_sample_range(X, lo, hi, name)
    if X.dtype.itemsize > 8:  # after the checks, which name a sample beyond float64's range as it was sent
        X = X.astype(np.float64)
    return np.ascontiguousarray(X)


def check_finite(X: np.ndarray, name: str, axes: tuple[str, ...]) -> tuple[float, float]:
    """Refuse NaN/Inf in a non-empty real array `X`, naming the first by its index along each of `axes` (one
    name per dimension, e.g. ``("channel", "sample")``).

    Returns
    -------
    lo, hi : float
        The smallest and largest value (NaN propagates through them: one pass each, no mask).
    """
    lo, hi = X.min(), X.max()
    if not (np.isfinite(lo) and np.isfinite(hi)):
        bad = np.argwhere(~np.isfinite(X))[0]
        where = ", ".join(f"{axis} {i}" for axis, i in zip(axes, bad, strict=True))
        raise ValidationError(f"{name}: expected finite values, got NaN/Inf (first at {where})")
    return lo, hi


def _check_sample_range(X: np.ndarray, lo: float, hi: float, name: str) -> None:
    """Refuse windows `X` (n, channels, times) whose smallest and largest samples `lo`, `hi` go beyond
    ±:data:`MAX_SAMPLE_VOLTS`, naming the first such sample (:class:`SampleRangeError`)."""
    if max(-float(lo), float(hi)) > MAX_SAMPLE_VOLTS:  # in floats: an int8's -128 has no negation in int8
        bad = np.argwhere(np.abs(X) > MAX_SAMPLE_VOLTS)[0]
        raise SampleRangeError.at_sample(name, X[tuple(bad)], tuple(bad),
                                         f"window {bad[0]}, channel {bad[1]}, sample {bad[2]}")


def check_window_stack(X, name: str = "windows", min_samples: int | None = None, dtype=np.float64) -> np.ndarray:
    """A stack of windows as an array of shape (n_windows, n_channels, n_times), for the steps inside a model.

    :func:`check_windows` checks what users send against a model's shape; this checks what the stages of a model
    pass on, whatever their channel count.

    Parameters
    ----------
    X : array-like, shape (n_windows, n_channels, n_times)
    name : str
        Field name used in the messages.
    min_samples : int, optional
        Fewest samples per window the step needs.
    dtype : numpy dtype
        The dtype returned.

    Returns
    -------
    X : ndarray, shape (n_windows, n_channels, n_times), `dtype`

    Raises
    ------
    ValidationError
        Anything but real numbers (:func:`check_real_array`: complex windows lost their imaginary part with
        numpy's warning only), another number of dimensions or too few samples.
    """
    X = np.asarray(check_real_array(X, name), dtype=dtype)
    if X.ndim != 3:
        raise ValidationError(f"{name}: expected 3 dimensions (n_windows, n_channels, n_times), got shape {X.shape}")
    if min_samples is not None and X.shape[-1] < min_samples:
        raise ValidationError(f"{name}: expected at least {min_samples} samples, got {X.shape[-1]}")
    return X


def check_channels_by_samples(data, name: str = "data") -> np.ndarray:
    """`data` as an array of real numbers (:func:`check_real_array`) of shape (n_channels, n_samples), else raise
    :class:`ValidationError` naming `name` and the shape."""
    data = check_real_array(data, name)
    if data.ndim != 2:
        raise ValidationError(f"{name}: expected shape (n_channels, n_samples), got {data.shape}")
    return data


def check_recording(data, n_channels: int, n_times: int, name: str = "data") -> np.ndarray:
    """Validate continuous raw EEG the way :func:`check_windows` validates windows cut from it.

    Parameters
    ----------
    data : array-like, shape (n_channels, n_samples)
        Raw EEG in volts.
    n_channels : int
    n_times : int
        Window length in samples: the µV/V check looks at consecutive blocks of this length, as it would at the
        windows, so a slow DC drift over a long recording is not mistaken for µV.

    Returns
    -------
    data : ndarray, shape (n_channels, n_samples), float32 or float64, C-contiguous
    """
    data = check_channels_by_samples(data, name)
    if data.shape[0] == n_channels and data.size:  # one recording, not a window of one: no "window 0" in messages
        lo, hi = check_finite(data, name, ("channel", "sample"))
    data = check_windows(data, n_channels, data.shape[1], name=name, check_units=False, check_range=False)[0]
    n_blocks = data.shape[1] // max(1, int(n_times))
    if n_blocks:
        check_volts(data[:, : n_blocks * n_times].reshape(n_channels, n_blocks, n_times).transpose(1, 0, 2), name)
    else:
        check_volts(data, name)
    try:
        _check_sample_range(data[np.newaxis], lo, hi, name)  # after the units: a mix-up is named so
    except SampleRangeError as exc:  # its index stays (0, channel, sample) for callers that rename the sample
        raise exc.at(f"channel {exc.index[1]}, sample {exc.index[2]}") from None
    return data


def check_window_ends(ends, n_times: int, n_samples: int) -> np.ndarray:
    """Validate the last-sample indices of windows cut from a recording of `n_samples` samples.

    Returns
    -------
    ends : ndarray of int64, shape (n_windows,)
        Non-decreasing, each window ``[e - n_times + 1, e]`` inside the recording.
    """
    ends = np.asarray(ends)
    if ends.ndim == 1 and ends.size == 0:  # no windows: `[]` is float64 to numpy but holds no non-integer index
        ends = ends.astype(np.int64)
    if ends.ndim != 1 or not np.issubdtype(ends.dtype, np.integer):
        raise ValidationError(f"ends: expected a 1-D array of sample indices, got {ends.dtype} {ends.shape}")
    # compared as given, before the cast and the differences: a uint64 end past int64's range wrapped to a negative
    # one, and a difference from int64's minimum to a large one (numpy's IndexError, or a pair named decreasing)
    if ends.size and (ends.min() < n_times - 1 or ends.max() >= n_samples):
        raise ValidationError(f"ends: expected windows inside the recording (ends {n_times - 1}..{n_samples - 1}), "
                              f"got {ends.min()}..{ends.max()}")
    ends = ends.astype(np.int64, copy=False)
    if ends.size > 1 and np.any(np.diff(ends) < 0):
        i = int(np.flatnonzero(np.diff(ends) < 0)[0])
        raise ValidationError(f"ends: expected non-decreasing window ends, got {ends[i + 1]} after {ends[i]}")
    return ends


def window_swings(X: np.ndarray) -> np.ndarray:
    """Largest peak-to-peak amplitude over the channels of each window, shape (n_windows,) (the statistic of the
    µV/V check, :func:`check_swings`).

    Parameters
    ----------
    X : ndarray, shape (n_windows, n_channels, n_times) or (n_channels, n_times)
    """
    X = np.asarray(X)
    return np.ptp(X.reshape(-1, *X.shape[-2:]), axis=-1).max(axis=-1)


def check_volts(X: np.ndarray, name: str = "windows") -> None:
    """Refuse arrays whose amplitudes show a µV/V mix-up (see :data:`MAX_ABS_VOLTS`, :data:`MIN_PTP_VOLTS`).

    Parameters
    ----------
    X : ndarray, shape (n_windows, n_channels, n_times) or (n_channels, n_times)
        Samples in volts; peak-to-peak is taken along the last axis (per channel and window), so a DC offset
        does not count. The check reads the typical window (:func:`check_swings`), so an electrode pop in a few
        windows leaves them to the artifact flag instead of refusing the batch.
    """
    if not X.size or X.shape[-1] == 0:
        return
    check_swings(window_swings(X), name)


def check_swings(swings: np.ndarray, name: str = "windows", max_swing: float = MAX_ABS_VOLTS) -> None:
    """The µV/V check on the per-window swings (:func:`window_swings`) of a batch, a recording or a stream so far.

    A unit mix-up scales every window alike, by 10^±3 or 10^±6; an electrode pop or a lost contact swings a few
    windows by tens of mV. So "too large" reads the lower median of the swings: one window decides alone, and
    artifacts in fewer than half of the windows do not refuse the rest (the quality flags mark them). "Too
    small" reads the largest swing: flat windows (a dropout, an amplifier connected late) beside real EEG are
    no unit mix-up. `max_swing` (V) is the "too large" limit.
    """
    swings = np.asarray(swings, dtype=float).ravel()
    if not swings.size:
        return
    swing = float(np.quantile(swings, 0.5, method="lower"))
    if swing > max_swing:
        raise ValidationError(
            f"{name}: expected volts (a typical window's peak-to-peak <= {max_swing:g} V per channel), got "
            f"{swing:.3g}; were microvolts passed as volts?"
        )
    swing = float(swings.max())
    if swing < MIN_PTP_VOLTS:
        raise ValidationError(
            f"{name}: expected EEG amplitudes in volts (peak-to-peak >= {MIN_PTP_VOLTS:g} V), got {swing:.3g}; "
            "were volts passed as microvolts, or are all channels flat?"
        )


class StreamVoltsCheck:
    """The µV/V check of a stream scored one window at a time: each window is judged with the stream's recent
    windows (:func:`check_swings` over the last `n_recent` swings), so an electrode pop does not end a session,
    while a unit mix-up is refused within its first `n_judge` windows.

    Exactly flat windows (a dropout, an amplifier not yet on) say nothing about units and are not remembered, so
    a long dropout cannot leave only flat windows in the memory; a stream that has sent `n_judge` windows, all
    flat, is refused as all flat. Until `n_judge` windows that are not flat have come, a pop in one of them would
    look like a 10^3 mix-up, so "too large" is judged at :data:`MAX_SAMPLE_VOLTS` (a 10^6 mix-up) only.

    Parameters
    ----------
    name : str
        What the samples are, for the messages.
    n_recent : int
        Windows remembered.
    n_judge : int
        Windows before the full check (20: 1 s at the default 50 ms step).
    """

    def __init__(self, name: str = "chunk", n_recent: int = 256, n_judge: int = 20):
        from collections import deque

        self.name = name
        self.n_judge = int(n_judge)
        self.n_live = 0  # windows that were not exactly flat
        self.n_flat = 0
        self.recent: deque[float] = deque(maxlen=int(n_recent))

    def check(self, X: np.ndarray) -> None:
        """Take the windows `X` (n_windows, n_channels, n_times) or (n_channels, n_times), volts; raise
        :class:`ValidationError` when the stream's typical window shows a unit mix-up."""
        swings = window_swings(X)
        live = swings[swings > 0]
        self.n_live += live.size
        self.n_flat += swings.size - live.size
        self.recent.extend(live.tolist())
        if not self.recent:  # nothing but flat windows so far
            if self.n_flat >= self.n_judge:
                check_swings(swings, self.name)  # all channels flat
            return
        max_swing = MAX_ABS_VOLTS if self.n_live >= self.n_judge else MAX_SAMPLE_VOLTS
        check_swings(np.fromiter(self.recent, float), self.name, max_swing)


def column_numbers(table, column: str) -> np.ndarray:
    """Column `column` of the DataFrame `table` as float64 (missing values NaN; numbers written as text read as
    numbers), or a ValidationError naming the column."""
    try:
        return table[column].to_numpy(dtype=np.float64, na_value=np.nan)
    except (TypeError, ValueError):
        raise ValidationError(f"{column}: expected numbers, got {table[column].dtype} values") from None


def check_columns_once(table, columns: Sequence[str], what: str = "labels") -> None:
    """Raise a ValidationError when the DataFrame `table` holds one of `columns` more than once (pandas would
    hand out a frame of both for it)."""
    repeated = [c for c in columns if (table.columns == c).sum() > 1]
    if repeated:
        raise ValidationError(f"{what}: expected each column once, got {repeated[0]} more than once")


def check_rows(bad: np.ndarray, values: np.ndarray, column: str, expected: str, rows=None) -> None:
    """Raise a ValidationError naming the first row of `column` where `bad` is true, its value and how many such
    rows there are.

    Parameters
    ----------
    bad : ndarray of bool, shape (n_rows,)
    values : ndarray of float, shape (n_rows,)
        The column's values, as :func:`column_numbers` reads them.
    column, expected : str
        For the message: ``"column: expected EXPECTED, got VALUE at row ROW (N rows like it)"``.
    rows : sequence, optional
        Row labels to name (a table's index: a file's row numbers); default the positions.
    """
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        value = f"{values[i]:g}"
        if float(value) != values[i] and np.isfinite(values[i]):  # ":g" named 1.0000001 "1", in [0, 1]
            value = repr(float(values[i]))
        raise ValidationError(f"{column}: expected {expected}, got {value} at row "
                              f"{i if rows is None else rows[i]} ({int(bad.sum())} rows like it)")


def parse_list(value: str | Sequence[str] | None, name: str) -> list[str] | None:
    """Split a comma-separated option (``"01,02"``) into a list; ``None`` stays ``None``."""
    if value is None:
        return None
    if not isinstance(value, str) and not (isinstance(value, Iterable) and not isinstance(value, bytes)):
        raise ValidationError(f"{name}: expected a comma-separated list or a list of names, got {shown(value)}")
    items = value.split(",") if isinstance(value, str) else list(value)
    items = [str(v).strip() for v in items if str(v).strip()]
    if not items:
        raise ValidationError(f"{name}: expected a comma-separated list, got {shown(value)}")
    return items
