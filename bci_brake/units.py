"""The one place where EEG amplitudes change units.

Everything inside the package is in volts (MNE's convention). Microvolts appear only at boundaries where people
type or read numbers (HTTP JSON bodies, streaming); those boundaries call :func:`to_volts` and nothing else
multiplies by 1e-6.
"""

from __future__ import annotations

import numpy as np

from .validation import ValidationError, check_real_array, shown

#: Volts per unit. The micro sign (U+00B5), the Greek mu (U+03BC) and ASCII ``u`` all mean micro.
VOLTS_PER_UNIT: dict[str, float] = {
    "V": 1.0,
    "mV": 1e-3,
    "uV": 1e-6,
    "\u00b5V": 1e-6,
    "\u03bcV": 1e-6,
    "nV": 1e-9,
}

#: The accepted spellings, for messages and API docs.
UNITS: tuple[str, ...] = ("V", "mV", "uV", "\u00b5V", "nV")


def volts_per_unit(units: str) -> float:
    """Volts in one `units` (``"uV"`` → 1e-6).

    Raises
    ------
    ValidationError
        For anything but V, mV, uV/µV or nV (case matters: ``"MV"`` would be megavolts).
    """
    factor = VOLTS_PER_UNIT.get(units) if isinstance(units, str) else None
    if factor is None:
        raise ValidationError(f"units: expected one of {', '.join(UNITS)}, got {shown(units)}")
    return factor


def to_volts(array, units: str, name: str = "array") -> np.ndarray:
    """Return `array` in volts.

    Parameters
    ----------
    array : array-like of real numbers, any shape
        Amplitudes in `units` (integers or floats: booleans, complex numbers and strings are refused, see
        :func:`~bci_brake.validation.check_real_array`).
    units : {"V", "mV", "uV", "µV", "nV"}
        Units of `array`.
    name : str
        Field name used in error messages.

    Returns
    -------
    volts : ndarray, same shape
        A floating-point array; for ``"V"`` the input itself when it already is one (no copy), so volts pass
        through bit for bit.
    """
    factor = volts_per_unit(units)
    x = check_real_array(array, name)  # booleans too: no amplitudes, though numpy reads them as 0/1
    if x.dtype.kind != "f":
        x = x.astype(np.float64)
    elif x.dtype.itemsize < 4:  # float16 cannot hold 1e-6 accurately
        x = x.astype(np.float32)
    return x if factor == 1.0 else x * x.dtype.type(factor)
