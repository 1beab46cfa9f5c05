"""Lab Streaming Layer plumbing shared by ``replay`` and ``live``: stream look-up, units, clock offsets.

Everything LSL goes through ``mne_lsl.lsl`` (its wheel ships liblsl). Stream look-up by name fails with one
clear line after a bounded wait; channel units are read from the stream description (``volts``,
``microvolts``, … or MNE-LSL's power-of-ten integers).
"""

from __future__ import annotations

import ctypes
import re
import time

from ..validation import ValidationError

#: Longest single liblsl look-up (s) of a wait that a stop event can end (:func:`resolve`).
RESOLVE_SLICE_S = 1.0


class Stopped(Exception):
    """A stop (Ctrl-C, SIGTERM) came before a session started: while it waited for its streams or opened them."""

#: liblsl configuration that keeps discovery on this machine (tests, benchmarks, a replay on one computer).
LOOPBACK_CONFIG = "[multicast]\nResolveScope = machine\n[lab]\nKnownPeers = {127.0.0.1}\n"
#: Unit names found in LSL stream descriptions → volts per unit.
_VOLTS_PER_UNIT = {
    "v": 1.0, "volt": 1.0, "volts": 1.0,
    "mv": 1e-3, "millivolt": 1e-3, "millivolts": 1e-3,
    "uv": 1e-6, "µv": 1e-6, "\u03bcv": 1e-6, "microvolt": 1e-6, "microvolts": 1e-6,
    "nv": 1e-9, "nanovolt": 1e-9, "nanovolts": 1e-9,
}  # fmt: skip
_loopback_done = False


def use_loopback() -> None:
    """Restrict LSL discovery to this machine (loopback); call before any other LSL operation.

    liblsl reads its configuration once, at its first use in the process; later calls change nothing.
    """
    global _loopback_done
    if _loopback_done:
        return
    from mne_lsl.lsl import set_config_content

    set_config_content(LOOPBACK_CONFIG)
    _loopback_done = True


def volts_per_unit(unit: str | None, channel: str) -> float:
    """Volts per unit of one electrophysiological channel's LSL unit string.

    Raises
    ------
    ValidationError
        A unit that is not a voltage (named after the channel).
    """
    text = (unit or "").strip()
    # MNE-LSL writes FIFF unit multipliers as powers of ten: "-6" is µV (a sender's "--6", "400" or "²" are no unit)
    if re.fullmatch(r"-?[0-9]{1,2}", text):
        return 10.0 ** int(text)
    factor = _VOLTS_PER_UNIT.get(text.lower())
    if factor is None:
        raise ValidationError(f"{channel} unit: expected volts, millivolts or microvolts, got {unit!r}")
    return factor


class AnyOf:
    """A stop that is set when any of `events` (threading.Event or None) is: what :func:`resolve` reads."""

    def __init__(self, *events) -> None:
        self.events = [e for e in events if e is not None]

    def is_set(self) -> bool:
        return any(e.is_set() for e in self.events)


def resolve(name: str, timeout_s: float, what: str = "stream", stop=None):
    """The StreamInfo of the LSL stream called `name`, waiting up to `timeout_s`.

    Parameters
    ----------
    stop : threading.Event or AnyOf, optional
        Ends the wait early: it is checked every :data:`RESOLVE_SLICE_S` (one liblsl call blocks for its whole
        timeout, signals included).

    Raises
    ------
    ValidationError
        No such stream (the message lists the streams that were found), or several with that name.
    Stopped
        `stop` was set before the stream was found.
    """
    from mne_lsl.lsl import resolve_streams

    if stop is None:
        found = resolve_streams(timeout=float(timeout_s), name=name, minimum=1)
    else:
        deadline = time.monotonic() + float(timeout_s)
        while True:
            left = deadline - time.monotonic()
            found = resolve_streams(timeout=max(min(left, RESOLVE_SLICE_S), 1e-3), name=name, minimum=1)
            if found:
                break
            if stop.is_set():
                raise Stopped(f"{what}: stopped while waiting for the LSL stream {name!r}")
            if left <= RESOLVE_SLICE_S:
                break
    if not found:
        others = sorted({s.name for s in resolve_streams(timeout=0.5)})
        raise ValidationError(f"{what}: expected an LSL stream named {name!r}, got none within {timeout_s:g} s "
                              f"(streams seen: {', '.join(others) or 'none'})")  # fmt: skip
    if len({s.source_id for s in found}) > 1:
        raise ValidationError(f"{what}: expected one LSL stream named {name!r}, got {len(found)} "
                              f"(source ids {', '.join(sorted(s.source_id for s in found))})")  # fmt: skip
    return found[0]


def time_correction(inlet, timeout_s: float = 1.0) -> tuple[float, float]:
    """Clock offset of an inlet's sender and its uncertainty, s (``lsl_time_correction_ex``).

    The offset is added to the sender's timestamps to put them on this machine's ``local_clock``; the
    uncertainty is the round-trip half-width of the best clock probe (liblsl's estimate).
    """
    from mne_lsl.lsl.load_liblsl import lib

    fn = lib.lsl_time_correction_ex
    fn.restype = ctypes.c_double
    fn.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double),
                   ctypes.c_double, ctypes.POINTER(ctypes.c_int)]  # fmt: skip
    remote, uncertainty, err = ctypes.c_double(), ctypes.c_double(), ctypes.c_int()
    with inlet._lock:
        offset = fn(inlet._obj, ctypes.byref(remote), ctypes.byref(uncertainty), float(timeout_s),
                    ctypes.byref(err))  # fmt: skip
    if err.value:
        raise ValidationError(f"{inlet.name}: expected a clock offset from the sender, got LSL error {err.value} "
                              "(the stream is gone or does not answer)")  # fmt: skip
    return float(offset), float(uncertainty.value)


def desc_value(sinfo, key: str) -> str | None:
    """A value bci-brake stores under ``<desc><bci_brake>`` of a stream description, or None."""
    node = sinfo.desc.child("bci_brake")
    if node.empty():
        return None
    value = node.child_value(key)
    return value or None


def set_desc_values(sinfo, values: dict) -> None:
    """Store `values` (str → str) under ``<desc><bci_brake>``."""
    node = sinfo.desc.append_child("bci_brake")
    for key, value in values.items():
        node.append_child_value(key, str(value))
