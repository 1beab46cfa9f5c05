"""bci_brake.units: the one µV ↔ V conversion."""

from __future__ import annotations

import numpy as np
import pytest

from bci_brake.units import to_volts
from bci_brake.validation import ValidationError


@pytest.mark.parametrize(
    ("units", "factor"),
    [("V", 1.0), ("mV", 1e-3), ("uV", 1e-6), ("\u00b5V", 1e-6), ("\u03bcV", 1e-6), ("nV", 1e-9)],
)
def test_to_volts_scales_by_unit(units, factor):
    x = np.array([[1.5, -2.0], [0.25, 4.0]])
    np.testing.assert_allclose(to_volts(x, units), x * factor, rtol=1e-15)


def test_volts_pass_through_without_copy():
    x = np.random.default_rng(0).normal(size=(2, 3))
    assert to_volts(x, "V") is x


def test_integers_become_float64_and_float32_stays_float32():
    assert to_volts(np.array([1, 2]), "uV").dtype == np.float64
    assert to_volts(np.ones(3, dtype=np.float32), "uV").dtype == np.float32


@pytest.mark.parametrize("units", ["MV", "microvolts", "", None, "v"])
def test_unknown_units_name_the_accepted_ones(units):
    with pytest.raises(ValidationError, match=r"units: expected one of V, mV, uV, µV, nV, got"):
        to_volts(np.ones(2), units)


@pytest.mark.parametrize(("array", "dtype"), [(np.array(["a"]), "<U1"), (np.array([True, False]), "bool"),
                                              (np.array([1 + 2j]), "complex128")])
@pytest.mark.parametrize("units", ["uV", "V"])
def test_input_that_holds_no_amplitudes_is_refused(array, dtype, units):
    # booleans were scaled as 0/1 `units` (1 V each for "V")
    with pytest.raises(ValidationError, match=rf"chunk: expected real numbers \(integers or floats\), got {dtype}"):
        to_volts(array, units, name="chunk")


def test_float16_is_widened_before_scaling():
    x = np.full(3, 50.0, dtype=np.float16)
    out = to_volts(x, "uV")
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, 50e-6, rtol=1e-6)
