"""Channel layout: canonical names, picking with clear errors, reordering and interpolation."""

import mne
import numpy as np
import pytest

from bci_brake.channels import (
    EEG_60,
    canonical_name,
    is_dropped,
    pick_indices,
    pick_layout,
    standard_montage,
)
from bci_brake.validation import ChannelError


@pytest.mark.parametrize(
    ("recorded", "canonical"),
    [
        ("FP1", "Fp1"),
        ("FPZ", "Fpz"),
        ("cpz", "CPz"),
        ("POZ", "POz"),
        (" Cz ", "Cz"),
        ("EEG Fz", "Fz"),
        ("HEO", "hEOG"),
        ("VEO", "vEOG"),
        ("EOGv", "vEOG"),
        ("emg", "EMG"),
        ("Brake", "brake"),
        ("T3", "T7"),
        ("t6", "P8"),
        ("m1", "M1"),
        ("Status ", "Status"),  # unknown names are only stripped
        ("IZ", "Iz"),  # 10-05 electrodes outside the layout, as the readers spell them
        ("p9", "P9"),
        ("EEG afp3h", "AFp3h"),
    ],
)
def test_canonical_name(recorded, canonical):
    assert canonical_name(recorded) == canonical


def test_layout_is_60_unique_10_05_names():
    assert len(EEG_60) == 60 == len(set(EEG_60))
    assert set(EEG_60) <= set(standard_montage().ch_names)


@pytest.mark.parametrize("name", ["CB1", "cb2", "GND", "Ref"])
def test_dropped_cap_channels(name):
    assert is_dropped(name)


@pytest.mark.parametrize("name", ["Cz", "M1", "HEO"])
def test_kept_channels_not_dropped(name):
    assert not is_dropped(name)


def test_pick_indices_reorders_across_spellings():
    rng = np.random.default_rng(0)
    recorded = [n.upper() for n in rng.permutation(EEG_60)] + ["HEO", "CB1"]
    idx = pick_indices(recorded, EEG_60)
    assert [canonical_name(recorded[i]) for i in idx] == list(EEG_60)


def test_pick_indices_names_missing_channel():
    available = [n for n in EEG_60 if n != "CPz"]
    with pytest.raises(ChannelError, match="expected 60 channels, got 59: missing CPz"):
        pick_indices(available, EEG_60)


def test_names_outside_the_layout_are_picked_in_any_case():
    assert pick_indices(["Cz", "Iz", "P9"], ["p9", "IZ"]).tolist() == [2, 1]


def test_pick_indices_rejects_duplicates_after_canonicalisation():
    with pytest.raises(ChannelError, match="duplicates Fp1"):
        pick_indices(["Fp1", "FP1", "Cz"], ["Cz"])


def _layout_raw(names, field_of_xyz, n_times=200):
    """RawArray whose channel values are a smooth function of electrode position (interpolable)."""
    pos = standard_montage().get_positions()["ch_pos"]
    t = np.sin(2 * np.pi * 3 * np.arange(n_times) / 100.0)
    data = np.array([field_of_xyz(pos[canonical_name(n)]) * t for n in names]) * 1e-5
    return mne.io.RawArray(data, mne.create_info(list(names), 100.0, "eeg"), verbose="error"), data


def test_pick_layout_reorders_and_ignores_extras():
    rng = np.random.default_rng(1)
    names = [n.upper() for n in rng.permutation(EEG_60)] + ["Iz"]
    raw, data = _layout_raw(names, lambda p: p[0] + 2 * p[1])
    out = pick_layout(raw, EEG_60)
    assert out.ch_names == list(EEG_60)
    expected = data[[names.index(n.upper()) for n in EEG_60]]
    np.testing.assert_array_equal(out.get_data(), expected)
    assert raw.ch_names == names  # input untouched


def test_pick_layout_missing_without_interpolation_raises():
    raw, _ = _layout_raw([n for n in EEG_60 if n not in ("CPz", "Oz")], lambda p: p[0])
    with pytest.raises(ChannelError, match="expected 60 channels, got 58: missing CPz, Oz"):
        pick_layout(raw, EEG_60)


def test_pick_layout_interpolates_missing_channel():
    def field(p):
        return 3 * p[0] - p[1] + 2 * p[2]

    raw, _ = _layout_raw([n for n in EEG_60 if n != "CPz"], field)
    out = pick_layout(raw, EEG_60, interpolate_missing=True)
    assert out.ch_names == list(EEG_60)
    assert "CPz" not in out.info["bads"]
    _, truth = _layout_raw(["CPz"], field)
    got = out.get_data(picks=["CPz"])[0]
    assert np.corrcoef(got, truth[0])[0, 1] > 0.99
    assert np.max(np.abs(got - truth[0])) < 0.2 * np.max(np.abs(truth[0]))


def test_pick_layout_interpolates_beside_unplaced_eeg_channels_and_names_an_unplaced_request():
    def field(p):
        return 3 * p[0] - p[1] + 2 * p[2]

    raw, _ = _layout_raw([n for n in EEG_60 if n != "CPz"], field)
    extra = mne.io.RawArray(np.ones((1, raw.n_times)) * 1e-5, mne.create_info(["HEO"], 100.0, "eeg"),
                            verbose="error")  # an EOG typed as EEG, no position: it must not feed the splines
    raw.add_channels([extra], force_update_info=True)
    out = pick_layout(raw, EEG_60, interpolate_missing=True)
    assert out.ch_names == list(EEG_60) and np.isfinite(out.get_data()).all()
    with pytest.raises(ChannelError, match="expected channels of the standard 10-05 cap to interpolate, got PO9x"):
        pick_layout(raw, [*EEG_60, "PO9x"], interpolate_missing=True)
