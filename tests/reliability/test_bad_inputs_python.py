"""Bad-input matrix of the Python API: every case raises a :mod:`bci_brake.validation` error whose message names
the problem and the expected value, or (flat / saturated channels) is scored and flagged ``artifact``.

Boundaries: :meth:`ModelBundle.predict_proba` and :meth:`ModelBundle.score` (the one scoring contract),
:meth:`ModelBundle.predict_proba_continuous`, :func:`bci_brake.extract_windows`, :class:`bci_brake.WindowSpec`,
:func:`bci_brake.train`, :func:`bci_brake.label_frames` and the simulator's
:func:`~bci_brake.sim.scenario.simulate_scenario`.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pandas as pd
import pytest

import bci_brake as bb
from bci_brake.alignment import AlignmentError
from bci_brake.validation import BciBrakeError, ChannelError, ConfigError, SampleRangeError, ValidationError


def _set(X, value, at=(0, 3, 17)):
    X = X.copy()
    X[at] = value
    return X


#: id → (make the input from four good windows (4, 60, 200) V, fragment of the message).
WINDOW_CASES = {
    "NaN sample": (lambda X: _set(X, np.nan), "expected finite values, got NaN/Inf (first at window 0, channel 3"),
    "+Inf sample": (lambda X: _set(X, np.inf), "expected finite values, got NaN/Inf"),
    "-Inf sample": (lambda X: _set(X, -np.inf), "expected finite values, got NaN/Inf"),
    "object dtype": (lambda X: X.astype(object), "expected real numbers (integers or floats), got object"),
    "strings": (lambda X: X.astype(str), "expected real numbers (integers or floats), got <U"),
    "complex": (lambda X: X.astype(complex), "expected real numbers (integers or floats), got complex128"),
    "booleans": (lambda X: X > 0, "expected real numbers (integers or floats), got bool"),
    "None": (lambda X: None, "expected real numbers (integers or floats), got object"),
    "ragged lists": (lambda X: [X[0].tolist(), X[1, :, :-1].tolist()],
                     "expected a rectangular array of numbers, got ragged lists"),
    "scalar": (lambda X: 1e-6, "expected shape (n_windows, 60, 200) or (60, 200), got ()"),
    "1-D": (lambda X: X[0, 0], "expected shape (n_windows, 60, 200) or (60, 200), got (200,)"),
    "4-D": (lambda X: X[np.newaxis], "got (1, 4, 60, 200)"),
    "empty batch": (lambda X: X[:0], "expected at least one window, got 0"),
    "59 channels": (lambda X: X[:, :59], "expected 60 channels, got 59"),
    "61 channels": (lambda X: np.concatenate([X, X[:, :1]], axis=1), "expected 60 channels, got 61"),
    "channels and samples swapped": (lambda X: X.transpose(0, 2, 1), "expected 60 channels, got 200"),
    "short window": (lambda X: X[:, :, 1:], "expected 200 samples per window, got 199"),
    "long window": (lambda X: np.concatenate([X, X[:, :, :1]], axis=2), "expected 200 samples per window, got 201"),
    "sampled at 250 Hz": (lambda X: np.repeat(X, 5, axis=2)[:, :, ::4], "expected 200 samples per window, got 250"),
    "µV passed as V": (lambda X: X * 1e6, "were microvolts passed as volts"),
    "integer ADC counts": (lambda X: np.round(X * 1e7).astype(np.int32), "were microvolts passed as volts"),
    "V passed as µV": (lambda X: X * 1e-6, "were volts passed as microvolts"),
    "all channels flat": (lambda X: np.zeros_like(X), "or are all channels flat"),
    # np.asarray drops the mask: the masked samples were scored as stored
    "masked array": (lambda X: np.ma.masked_greater(X, 0.0), "expected an array without masked samples, got a "
                     "masked array with"),
}


@pytest.mark.parametrize("method", ["predict_proba", "score"])
@pytest.mark.parametrize("case", list(WINDOW_CASES))
def test_scoring_refuses_bad_windows(rel_bundle, raw_windows, method, case):
    make, fragment = WINDOW_CASES[case]
    with pytest.raises(ValidationError) as err:
        getattr(rel_bundle, method)(make(raw_windows))
    assert fragment in str(err.value)
    assert str(err.value).startswith("windows: expected")


#: id → make the input; each is accepted, and the first window is flagged (or not) as given.
ACCEPTED_CASES = {
    "one flat channel": (lambda X: _set(X, 0.0, (0, 5)), "artifact"),
    "one channel saturated at the rail": (lambda X: _set(X, np.where(np.arange(200) % 40 < 20, 4e-3, -4e-3), (0, 5)),
                                          "artifact"),
    "blink-sized swing": (lambda X: _set(X, X[0, 0] + 150e-6 * np.hanning(200), (0, 0)), "ok"),
    "DC offset of 30 mV": (lambda X: X + np.linspace(-30e-3, 30e-3, 60)[None, :, None], "ok"),
}


@pytest.mark.parametrize("case", list(ACCEPTED_CASES))
def test_flat_saturated_and_offset_windows_are_scored_and_flagged(rel_bundle, raw_windows, case):
    make, quality = ACCEPTED_CASES[case]
    X = make(raw_windows)
    result = rel_bundle.score(X)
    assert np.isfinite(result.p_brake).all()
    assert result.quality[0] == quality
    assert list(result.quality[1:]) == list(rel_bundle.score(raw_windows[1:]).quality)  # reported, not dropped
    np.testing.assert_allclose(rel_bundle.predict_proba(X), result.p_brake, rtol=1e-6, atol=1e-9)


def test_a_dc_offset_does_not_change_the_score(rel_bundle, raw_windows):
    offset = np.linspace(-30e-3, 30e-3, 60)[None, :, None]
    np.testing.assert_allclose(rel_bundle.predict_proba(raw_windows + offset), rel_bundle.predict_proba(raw_windows),
                               atol=1e-6)


def test_float32_fortran_and_strided_inputs_score_like_float64(rel_bundle, raw_windows):
    p = rel_bundle.predict_proba(raw_windows)
    wide = np.repeat(raw_windows, 2, axis=2)[:, :, ::2]  # a strided view
    for X in (raw_windows.astype(np.float32), np.asfortranarray(raw_windows), wide, list(raw_windows),
              np.ma.masked_invalid(raw_windows)):  # a mask that masks nothing
        np.testing.assert_allclose(rel_bundle.predict_proba(X), p, atol=1e-5)
    np.testing.assert_allclose(rel_bundle.predict_proba(raw_windows[0]), p[:1])  # one 2-D window
    half = raw_windows.astype(np.float16)  # scored as the float32 it widens to exactly
    np.testing.assert_array_equal(rel_bundle.predict_proba(half), rel_bundle.predict_proba(half.astype(np.float32)))
    # scored as float64: the compiled scorer's longdouble scores differed from them in the last bits
    np.testing.assert_array_equal(rel_bundle.predict_proba(raw_windows.astype(np.longdouble)), p)


def test_torch_tensors_are_scored_as_their_values(rel_bundle, raw_windows, continuous):
    """np.asarray raised torch's own RuntimeError for a tensor that requires grad ("Can't call numpy() on Tensor
    that requires grad"), and numpy has no bfloat16."""
    torch = pytest.importorskip("torch")
    X = torch.tensor(raw_windows, requires_grad=True)
    np.testing.assert_array_equal(rel_bundle.predict_proba(X), rel_bundle.predict_proba(raw_windows))
    np.testing.assert_array_equal(rel_bundle.score(X).p_brake, rel_bundle.score(raw_windows).p_brake)
    data, ends = continuous
    np.testing.assert_array_equal(rel_bundle.predict_proba_continuous(torch.tensor(data, requires_grad=True), ends),
                                  rel_bundle.predict_proba_continuous(data, ends))
    half = torch.tensor(raw_windows).bfloat16()  # numpy has no bfloat16: read as the float32 it holds
    np.testing.assert_array_equal(rel_bundle.predict_proba(half), rel_bundle.predict_proba(half.float().numpy()))


# -- continuous scoring -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def continuous(synthetic_recordings, rel_bundle):
    """Ten seconds of the first recording in the bundle's channel order (V) and 20 window ends."""
    data = synthetic_recordings[0].eeg_data(rel_bundle.ch_names)[:, :2000]
    return data, np.arange(199, 2000, 90)


CONTINUOUS_CASES = {
    "1-D data": (lambda d, e: (d[0], e), ValidationError, "data: expected shape (n_channels, n_samples), got (2000,)"),
    "NaN in data": (lambda d, e: (_set(d, np.nan, (4, 700)), e), ValidationError,
                    "data: expected finite values, got NaN/Inf (first at channel 4, sample 700)"),  # not "window 0"
    "sample of 5 V": (lambda d, e: (_set(d, 5.0, (4, 700)), e), SampleRangeError,
                      "data: expected samples within ±1 V (beyond any EEG amplifier's range), got 5 V at channel 4, "
                      "sample 700"),
    # the range check negated int8's -128 in int8 (still -128) and let it through
    "int8 sample of -128 V": (lambda d, e: (_set(np.zeros(d.shape, np.int8), -128, (4, 700)), e), SampleRangeError,
                              "got -128 V at channel 4, sample 700"),
    "59 channels": (lambda d, e: (d[:59], e), ValidationError, "data: expected 60 channels, got 59"),
    "no samples": (lambda d, e: (d[:, :0], e[:0]), ValidationError,
                   "data: expected at least one sample of each channel, got shape (60, 0)"),
    "µV passed as V": (lambda d, e: (d * 1e6, e), ValidationError, "were microvolts passed as volts"),
    "float ends": (lambda d, e: (d, e + 0.5), ValidationError, "ends: expected a 1-D array of sample indices"),
    "2-D ends": (lambda d, e: (d, e[None]), ValidationError, "ends: expected a 1-D array of sample indices"),
    "end past the data": (lambda d, e: (d, np.append(e, 2000)), ValidationError,
                          "ends: expected windows inside the recording (ends 199..1999), got 199..2000"),
    "end before a full window": (lambda d, e: (d, np.insert(e, 0, 50)), ValidationError,
                                 "ends: expected windows inside the recording"),
    "decreasing ends": (lambda d, e: (d, e[::-1]), ValidationError,
                        "ends: expected non-decreasing window ends, got 1909 after 1999"),
    # cast to int64, a uint64 end past its range wrapped to a negative index: numpy's IndexError
    "uint64 end past int64": (lambda d, e: (d, np.append(e.astype(np.uint64), np.uint64(2**63 + 5))), ValidationError,
                              "ends: expected windows inside the recording (ends 199..1999), got "
                              "199..9223372036854775813"),
    # differences from int64's minimum wrapped around: named "non-decreasing ..., got 199 after -9223372036854775808"
    "int64 minimum end": (lambda d, e: (d, np.insert(e, 0, np.iinfo(np.int64).min)), ValidationError,
                          "ends: expected windows inside the recording (ends 199..1999), got "
                          "-9223372036854775808..1999"),
    "masked data": (lambda d, e: (np.ma.masked_invalid(_set(d, np.nan, (4, 700))), e), ValidationError,
                    "data: expected an array without masked samples, got a masked array with"),
    "ragged lists": (lambda d, e: ([d[0].tolist(), d[1, :-1].tolist()], e), ValidationError,  # numpy's ValueError
                     "data: expected a rectangular array of numbers, got ragged lists"),
}


@pytest.mark.parametrize("case", list(CONTINUOUS_CASES))
def test_continuous_scoring_refuses_bad_input(rel_bundle, continuous, case):
    make, error, fragment = CONTINUOUS_CASES[case]
    with pytest.raises(error) as err:
        rel_bundle.predict_proba_continuous(*make(*continuous))
    assert fragment in str(err.value)


@pytest.mark.parametrize("case", list(CONTINUOUS_CASES))
def test_a_remote_scorer_refuses_bad_continuous_input_as_a_bundle_does(rel_bundle, continuous, case):
    """An end before the first full window was scored on a window from the recording's far end (a negative
    index) and decreasing ends were scored as given; an end past the data or float ends were raw IndexErrors."""
    import types

    from bci_brake.labeling import RemoteScorer

    class Server:  # scores as a server would, without one
        def score(self, X, sfreq, model):
            p = rel_bundle.predict_proba(X)
            return types.SimpleNamespace(p_brake=p, model=model, quality=np.full(p.shape, "ok"))

    remote = RemoteScorer.__new__(RemoteScorer)
    remote.url, remote.card, remote.model, remote.client = "http://127.0.0.1:9/v1/models/m", rel_bundle.card, \
        rel_bundle.key, Server()
    remote.ch_names, remote.sfreq, remote.n_times, remote.driver = rel_bundle.input_ch_names, rel_bundle.sfreq, \
        rel_bundle.n_times, None
    make, error, fragment = CONTINUOUS_CASES[case]
    with pytest.raises(error) as err:
        list(remote.score(*make(*continuous), 16))
    assert fragment in str(err.value)
    data, ends = continuous
    assert list(remote.score(data[:, :100], ends[:0], 16)) == []  # no window of a recording shorter than one


def test_calibration_refuses_masked_eeg(rel_bundle, continuous):
    data, _ = continuous
    masked = np.ma.masked_invalid(_set(data, np.nan, (4, 700)))  # the NaN hidden by the mask was read as data
    with pytest.raises(ValidationError, match="^eeg: expected an array without masked samples, got a masked array"):
        rel_bundle.calibrate(masked, seconds=5.0, name="eeg")


def test_continuous_scoring_refuses_a_bad_batch_or_thread_count(rel_bundle, continuous):
    for batch in (0, -1, 2.5, "64"):  # -1 returned no score for 20 windows on the stock path
        with pytest.raises(ValidationError, match="batch: expected a positive integer"):
            rel_bundle.predict_proba_continuous(*continuous, batch=batch)
    with pytest.raises(ValidationError, match="n_threads: expected a positive integer, got 'x'"):
        rel_bundle.score_continuous(*continuous, n_threads="x")


def test_an_empty_list_of_ends_scores_no_window_as_an_empty_integer_array_does(rel_bundle, continuous):
    data, ends = continuous
    for empty in ([], (), np.array([])):  # numpy reads `[]` as float64
        result = rel_bundle.score_continuous(data, empty)
        assert result.p_brake.shape == result.quality.shape == (0,)
        assert rel_bundle.predict_proba_continuous(data, empty).shape == (0,)


# -- windows ----------------------------------------------------------------------------------------------------
def _names(swap=None):
    from bci_brake.channels import EEG_60

    names = list(EEG_60)
    if swap:
        names[names.index(swap[0])] = swap[1]
    return names


def _short(rec):
    return dataclasses.replace(rec, raw=rec.raw.copy().crop(0, 0.5))


def _resampled(rec):
    return dataclasses.replace(rec, raw=rec.raw.copy().resample(250, verbose="error"))


def _with_nan(rec):
    raw = rec.raw.copy()
    raw._data[raw.ch_names.index("Pz"), 2001] = np.nan
    return dataclasses.replace(rec, raw=raw)


def _no_emergencies(rec):
    return dataclasses.replace(rec, events=rec.events[rec.events["trial_type"] != "lead_brake"])


EXTRACT_CASES = {
    "missing channel": (lambda r: ([r], _names(("Fpz", "Iz"))), ChannelError,
                        "expected 60 channels, got 59: missing Iz"),
    "channel requested twice": (lambda r: ([r], _names(("Fpz", "Cz"))), ChannelError,
                                "requested channels: expected unique names, got duplicates Cz"),
    "recordings at two rates": (lambda r: ([r, _resampled(r)], None), ValidationError,
                                "expected sfreq 200 Hz like the first recording, got 250"),
    "recording shorter than a window": (lambda r: ([_short(r)], None), ValidationError,
                                        "expected a recording of at least 1 s (context_s + window_s)"),
    "no emergency brakings": (lambda r: ([_no_emergencies(r)], None), ValidationError,
                              "expected emergency brakings (lead_brake followed by a pedal press"),
    "no recordings": (lambda r: ([], None), ValidationError, "recordings: expected at least one, got none"),
    "NaN in the EEG": (lambda r: ([_with_nan(r)], None), ValidationError,
                       "sub-01: expected finite EEG samples, got NaN/Inf in Pz at 10.005 s"),
    "no channels": (lambda r: ([r], []), ValidationError, "ch_names: expected at least one EEG or aux channel"),
    "one name, not a list": (lambda r: ([r], "Cz"), ValidationError,
                             "ch_names: expected a list of channel names, got 'Cz'"),
    "a path among the recordings": (lambda r: ([r, "sub-02.vhdr"], None), ValidationError,
                                    "recordings[1]: expected a Recording, got str"),
}


@pytest.mark.parametrize("case", list(EXTRACT_CASES))
def test_extract_windows_refuses_bad_recordings(synthetic_recordings, case):
    make, error, fragment = EXTRACT_CASES[case]
    recs, names = make(synthetic_recordings[0])
    with pytest.raises(error) as err:
        bb.extract_windows(recs, bb.WindowSpec(), ch_names=names)
    assert fragment in str(err.value)


def test_aux_channels_are_a_list_of_names(synthetic_recordings):
    # "EMG" was read as the channels E, M and G; None was a TypeError of len()
    rec = synthetic_recordings[0]
    for aux, shown in (("EMG", "'EMG'"), (None, "None")):
        message = f"aux_ch_names: expected a list of channel names, got {shown}"
        with pytest.raises(ValidationError, match=re.escape(message)):
            bb.extract_windows(rec, bb.WindowSpec(), aux_ch_names=aux)
        with pytest.raises(ValidationError, match=re.escape(message)):
            bb.sliding_windows(rec, bb.WindowSpec(), aux_ch_names=aux)


def test_a_recording_reads_its_channels_by_a_list_of_names(synthetic_recordings):
    # "Cz" was the channels C and z ("missing C, z"), "EMG" the channels E, M and G; 3 and None were TypeErrors;
    # the brake pedal was read as EEG (into a common-average reference), no name was MNE's "No appropriate channels"
    rec = synthetic_recordings[0]
    listed = "expected a list of channel names, got"
    for call, message in ((lambda: rec.eeg_data("Cz"), f"ch_names: {listed} 'Cz'"),
                          (lambda: rec.eeg_data(3), f"ch_names: {listed} 3"),
                          (lambda: rec.channel_data("Cz"), f"ch_names: {listed} 'Cz'"),
                          (lambda: rec.channel_data(None, "EMG"), f"aux_ch_names: {listed} 'EMG'"),
                          (lambda: rec.channel_data(["Cz"], None), f"aux_ch_names: {listed} None"),
                          (lambda: rec.eeg_data(["Cz", "BRAKE"]),
                           "sub-01 ch_names: expected EEG channels, got brake (misc): not EEG"),
                          (lambda: rec.eeg_data([]), "sub-01 ch_names: expected at least one EEG channel, got none")):
        with pytest.raises(ValidationError, match=re.escape(message)):
            call()
    np.testing.assert_array_equal(rec.channel_data(("Cz", "Pz")), rec.eeg_data(np.array(["Cz", "Pz"])))


def test_channel_order_and_cap_spelling_do_not_change_the_windows(synthetic_recordings):
    rec = synthetic_recordings[0]
    names = _names()
    ws = bb.extract_windows([rec], bb.WindowSpec(), ch_names=names)
    shuffled = list(np.random.default_rng(0).permutation(names))
    other = bb.extract_windows([rec], bb.WindowSpec(), ch_names=[n.upper() for n in shuffled])
    np.testing.assert_array_equal(other.X[:, [shuffled.index(n) for n in names]], ws.X)


def test_aux_channels_are_looked_up_in_any_spelling_as_channel_data_does():
    # rec.aux("emg") was None beside channel_data's EMG row: a case-sensitive name comparison
    from tests.helpers import make_recording

    rec = make_recording(duration_s=10.0)
    for name in ("BRAKE", "Brake", " brake"):
        np.testing.assert_array_equal(rec.aux(name), rec.channel_data([], [name])[0])
    assert rec.aux("EMG") is None  # absent: None, where channel_data raises
    for name in (None, 3, ["brake"]):  # None and 3 were AttributeErrors of str.strip
        with pytest.raises(ValidationError, match=re.escape(f"name: expected an aux channel name, got {name!r}")):
            rec.aux(name)


def test_events_of_a_recording_are_asked_for_by_name():
    from tests.helpers import make_recording

    rec = make_recording(duration_s=10.0)
    for trial_type in (3, None):  # an empty array without a word, as if the drive had no such events
        with pytest.raises(ValidationError, match=re.escape(f"trial_type: expected an event name such as "
                                                            f"'lead_brake', got {trial_type!r}")):
            rec.events_of(trial_type)
    assert rec.events_of("no_such_event").size == 0  # readers may add their own names


@pytest.mark.parametrize(("call", "message"), [
    (lambda D: D.from_scores(["x"] * 200, 0.05), "p_raw: expected real numbers (integers or floats), got <U1"),
    (lambda D: D.from_logits(np.linspace(-1, 1, 200), float("nan")), "step_s: expected a positive finite "
                                                                     "number, got nan"),
    (lambda D: D.from_logits(np.linspace(-1, 1, 200), "0.05"), "step_s: expected a positive finite number, got '0.05'"),
])
def test_driver_statistics_are_taken_from_numbers_at_a_positive_step(call, message):
    # a text was logit's TypeError; a NaN step made a state of NaN seconds
    from bci_brake.driver_calibration import DriverState

    with pytest.raises(ValidationError, match=re.escape(message)):
        call(DriverState)


def test_a_bad_channel_without_a_position_is_named_and_an_unplaced_good_one_feeds_no_interpolation():
    # a bad X1 (off the 10-05 cap) came back NaN without a word; beside a good X1, a bad Cz was MNE's raw
    # "array must not contain infs or NaNs"
    import mne

    from bci_brake.channels import standard_montage
    from tests.helpers import make_recording

    rec = make_recording(duration_s=10.0)
    placed = rec.raw.copy().set_montage(standard_montage(), on_missing="ignore", verbose="error")
    extra = mne.io.RawArray(np.random.default_rng(1).normal(size=(1, placed.n_times)) * 1e-5,
                            mne.create_info(["X1"], placed.info["sfreq"], "eeg"), verbose="error")
    raw = placed.copy().add_channels([extra], force_update_info=True)
    raw.set_montage(standard_montage(), on_missing="ignore", verbose="error")
    raw.info["bads"] = ["X1"]
    with pytest.raises(ChannelError, match="sub-01 bad channels: expected a known position to interpolate them at, "
                                           "got X1 without one"):
        dataclasses.replace(rec, raw=raw).eeg_data()
    raw.info["bads"] = placed.info["bads"] = ["Cz"]
    got = dataclasses.replace(rec, raw=raw).eeg_data(["X1", "Cz", "Pz"])
    np.testing.assert_array_equal(got[0], extra.get_data()[0])  # as recorded
    np.testing.assert_array_equal(got[1:], dataclasses.replace(rec, raw=placed).eeg_data(["Cz", "Pz"]))


def test_every_eeg_channel_marked_bad_is_named():
    # MNE interpolated them from no channel as zeros, which train and label then refused as a µV/V mix-up
    from bci_brake.channels import standard_montage
    from tests.helpers import make_recording

    rec = make_recording(duration_s=10.0)
    rec.raw.set_montage(standard_montage(), verbose="error")
    rec.raw.info["bads"] = list(rec.eeg_names)
    with pytest.raises(ChannelError, match=r"sub-01 bad channels: expected a good EEG channel with a position to "
                                           r"interpolate from, got none \(60 of 60 marked bad\)"):
        rec.eeg_data(["Cz"])
    rec.raw.info["bads"] = rec.eeg_names[1:]
    assert rec.eeg_data(["Cz"]).std() > 0  # one good channel left: interpolated from it


SPEC_CASES = {
    "zero window": ({"window_s": 0}, ValidationError, "window_s: expected a positive finite number, got 0"),
    "NaN window": ({"window_s": float("nan")}, ValidationError, "window_s: expected a positive finite number, got nan"),
    "text window": ({"window_s": "long"}, ValidationError, "window_s: expected a positive finite number, got 'long'"),
    "negative context": ({"context_s": -0.1}, ConfigError, "context_s: expected a finite number >= 0, got -0.1"),
    "NaN context": ({"context_s": float("nan")}, ConfigError, "context_s: expected a finite number >= 0, got nan"),
    "NaN offset": ({"offsets_s": (float("nan"),)}, ConfigError, r"offsets_s: expected a list of finite numbers"),
    "unknown anchor": ({"anchor": "pedals"}, ConfigError, "anchor: expected one of stimulus, pedal, sliding"),
    "no offsets": ({"offsets_s": ()}, ConfigError, "offsets_s: expected at least one offset"),
    "zero step": ({"step_s": 0}, ValidationError, "step_s: expected a positive finite number, got 0"),
    "labels by name": ({"labels": "haufe"}, ConfigError, "labels: expected a LabelDefinition, got str"),
}


@pytest.mark.parametrize("case", list(SPEC_CASES))
def test_window_spec_refuses_bad_settings(case):
    kwargs, error, fragment = SPEC_CASES[case]
    with pytest.raises(error) as err:
        bb.WindowSpec(**kwargs)
    assert fragment in str(err.value)


PREPROCESSOR_CASES = {
    # a negative baseline sliced its samples off the classified part: 10 samples per 0.6 s window instead of 60
    "negative baseline": ({"baseline_s": -0.1}, "baseline_s: expected a positive finite number, got -0.1"),
    "NaN baseline": ({"baseline_s": float("nan")}, "baseline_s: expected a positive finite number, got nan"),
    "zero order": ({"order": 0}, "order: expected a positive integer, got 0"),  # scipy: a filter passing everything
    "fractional order": ({"order": 2.5}, "order: expected a positive integer, got 2.5"),  # was scipy's ValueError
}


@pytest.mark.parametrize("case", list(PREPROCESSOR_CASES))
def test_preprocessor_refuses_bad_settings(case):
    kwargs, fragment = PREPROCESSOR_CASES[case]
    with pytest.raises(ValidationError) as err:
        bb.Preprocessor(**kwargs).fit()
    assert fragment in str(err.value)


@pytest.mark.parametrize(("make", "dtype"), [(lambda X: X.astype(complex), "complex128"), (lambda X: X > 0, "bool"),
                                             (lambda X: X.astype(str), "<U")])
def test_preprocessor_refuses_windows_that_are_no_real_numbers(make, dtype):
    # complex windows were filtered on their real part with numpy's ComplexWarning only, booleans as 0/1 V
    from bci_brake.aux_preprocessing import EMGEnvelope, InputPreprocessor

    X = np.random.default_rng(0).normal(size=(2, 4, 200)) * 1e-5
    for step in (bb.Preprocessor().fit(), EMGEnvelope().fit()):
        with pytest.raises(ValidationError, match=re.escape(f"windows: expected real numbers (integers or floats), "
                                                            f"got {dtype}")):
            step.transform(make(X))
    data = np.random.default_rng(0).normal(size=(4, 2000)) * 1e-5
    eeg = bb.Preprocessor().fit()
    for pre in (eeg, InputPreprocessor(eeg, EMGEnvelope(), n_eeg=3)):  # the recording filtered once, likewise
        with pytest.raises(ValidationError, match=re.escape(f"data: expected real numbers (integers or floats), "
                                                            f"got {dtype}")):
            list(pre.iter_transform_continuous(make(data), np.arange(199, 2000, 50), 200))


@pytest.mark.parametrize("n_times", [float("nan"), 250.0, "200", None])
def test_the_preprocessor_operator_refuses_a_window_length_that_is_no_integer(n_times):
    # NaN and 250.0 were np.eye's TypeError, a text or None the comparison's
    pre = bb.Preprocessor().fit()
    with pytest.raises(ValidationError, match=re.escape(f"n_times: expected a positive integer, got {n_times!r}")):
        pre.linear_operator(n_times)
    assert pre.linear_operator(np.int64(200)).shape == (200, pre.n_out_)


#: id → (EEGEMGFeatures settings for windows (4, 5, 60) at 100 Hz, message). Each was a raw ValueError, and too
#: many EMG intervals were blamed on emg_s.
FUSION_FEATURE_CASES = {
    "more EMG intervals than samples": ({"emg_intervals": 20}, "emg_intervals: expected 1 to 10 (the samples of "
                                        "emg_s, 0.1 s), got 20"),
    "no EMG interval": ({"emg_intervals": 0}, "emg_intervals: expected a positive integer, got 0"),
    "EMG longer than the window": ({"emg_s": 1.0}, "emg_s: expected 1 to 60 samples, got 100 (1 s at 100 Hz)"),
    "EMG shorter than a sample": ({"emg_s": 0.001}, "emg_s: expected 1 to 60 samples, got 0 (0.001 s at 100 Hz)"),
    "more aux rows than rows": ({"n_aux": 9}, "n_aux: expected 1 to 5 aux rows, got 9"),
    # these were cut as 2 intervals, read by int(), TypeErrors of a comparison or int()'s "cannot convert float NaN"
    "fractional EEG intervals": ({"eeg_intervals": 2.5}, "eeg_intervals: expected an integer >= 0, got 2.5"),
    "EEG intervals as text": ({"eeg_intervals": "12"}, "eeg_intervals: expected an integer >= 0, got '12'"),
    "fractional EMG intervals": ({"emg_intervals": 2.5}, "emg_intervals: expected a positive integer, got 2.5"),
    "aux rows as text": ({"n_aux": "1"}, "n_aux: expected a positive integer, got '1'"),
    "NaN EMG seconds": ({"emg_s": float("nan")}, "emg_s: expected a positive finite number, got nan"),
    "rate as text": ({"sfreq": "100"}, "sfreq: expected a positive finite number, got '100'"),
}


@pytest.mark.parametrize("case", list(FUSION_FEATURE_CASES))
def test_eeg_emg_features_name_the_setting_that_does_not_fit_the_windows(case):
    from bci_brake.pipelines.fusion import EEGEMGFeatures

    kwargs, message = FUSION_FEATURE_CASES[case]
    with pytest.raises(ValidationError, match=re.escape(message)):
        EEGEMGFeatures(**kwargs).fit(np.random.default_rng(0).normal(size=(4, 5, 60)))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"eeg_intervals": 0}, "eeg_intervals: expected a positive integer, got 0"),
    ({"eeg_intervals": "12"}, "eeg_intervals: expected a positive integer, got '12'"),
    ({"n_aux": 5}, "n_aux: expected fewer aux rows than the 5 rows of X (EEG rows above them for a stacked fusion), "
                   "got 5"),
    ({"n_aux": "1"}, "n_aux: expected a positive integer, got '1'"),
])
def test_a_stacked_fusion_names_the_setting_that_leaves_it_no_eeg(kwargs, message):
    # a plain ValueError blaming eeg_intervals for too many aux rows too; a text was a TypeError
    from bci_brake.pipelines.fusion import StackedEEGEMG

    X = np.random.default_rng(0).normal(size=(40, 5, 60))
    with pytest.raises(ValidationError, match=re.escape(message)):
        StackedEEGEMG(**kwargs).fit(X, np.repeat([0, 1], 20))


def test_eeg_emg_features_refuse_windows_of_another_shape_than_fitted():
    from bci_brake.pipelines.fusion import EEGEMGFeatures

    X = np.random.default_rng(0).normal(size=(4, 5, 60))
    with pytest.raises(ValidationError, match=re.escape("X: expected windows of shape (5, 60), got (5, 59)")):
        EEGEMGFeatures().fit(X).transform(X[:, :, 1:])


def test_preprocessor_refuses_band_edges_that_are_no_numbers():
    # True was taken as a 1 Hz low-pass, a text was the comparison's TypeError
    for kwargs, fragment in (({"h_freq": True}, "h_freq: expected 0 < h_freq < 100 Hz, got True"),
                             ({"l_freq": "0.5"}, "l_freq: expected 0 < l_freq < 100 Hz, got '0.5'")):
        with pytest.raises(ConfigError, match=re.escape(fragment)):
            bb.Preprocessor(**kwargs).fit()
    assert bb.Preprocessor(l_freq=np.float32(0.5), h_freq=15).fit().sos_.shape == (4, 6)  # NumPy numbers are numbers


def test_preprocessor_refuses_a_high_pass_above_the_anti_alias_edge():
    # the 40 Hz anti-alias low-pass of a 100 Hz model left no band: a 45 Hz high-pass passed a third at most
    with pytest.raises(ConfigError, match=re.escape("l_freq: expected below 40 Hz (0.4 x the model rate, where the "
                                                    "anti-alias low-pass starts), got 45")):
        bb.Preprocessor(l_freq=45, h_freq=None).fit()
    assert bb.Preprocessor(l_freq=45, h_freq=None, model_sfreq=200).fit().q_ == 1  # no decimation: no low-pass


def test_preprocessor_refuses_a_baseline_that_rounds_to_no_sample():
    # 4 ms at 100 Hz rounded to 0 samples: no baseline was removed while the card said baseline_s 0.004
    with pytest.raises(ConfigError, match=re.escape("baseline_s: expected 0 (none) or more than half a sample at "
                                                    "the model rate (0.005 s at 100 Hz), got 0.004")):
        bb.Preprocessor(baseline_s=0.004).fit()
    assert bb.Preprocessor(baseline_s=0.006).fit().n_baseline_ == 1
    assert bb.Preprocessor(baseline_s=0).fit().n_baseline_ == 0  # 0 and None: no baseline


def test_filter_once_preprocessing_refuses_a_nan_stretch():
    # the recording is filtered as a whole: a NaN stretch stayed in the filter state and every later window came
    # back NaN, without a word, where the same windows cut and transformed one by one were finite
    pre = bb.Preprocessor().fit()
    data = np.random.default_rng(0).normal(size=(4, 2000)) * 1e-5
    data[:, 500:520] = np.nan
    ends = np.array([300, 1500])  # neither window holds the stretch
    assert np.isfinite(pre.transform(np.stack([data[:, e - 199 : e + 1] for e in ends]))).all()
    for call in (lambda: pre.transform_continuous(data, ends, 200), lambda: pre.continuous(data, ends, 200)):
        with pytest.raises(ValidationError, match=re.escape("data: expected finite values, got NaN/Inf (first at "
                                                            "channel 0, sample 500)")):
            call()


@pytest.mark.parametrize("band", [(90.0, 20.0), (0.0, 90.0), (float("nan"), 90.0), [20.0, [90.0, 1.0]],
                                  np.array(5.0)])
def test_emg_onsets_name_a_band_that_is_no_band(band):
    from bci_brake.events import emg_onsets

    # an inverted band was blamed on the rate ("sfreq: expected above 200 Hz ... got 200 Hz"), a zero or NaN edge
    # was scipy's raw ValueError
    emg = np.random.default_rng(0).normal(size=2000) * 1e-5
    with pytest.raises(ValidationError, match=re.escape("band_hz: expected (low, high) in Hz with 0 < low < high, "
                                                        "got ")):
        emg_onsets(emg, 200.0, band_hz=band)


#: id → (pedal_onsets or emg_onsets, the signal, sfreq, message). Each was a raw error: an IndexError (an empty or
#: 0-d pedal), numpy's "truth value ... is ambiguous" (a 2-D pedal), a broadcast error (2-D EMG), scipy's "Wn[0]
#: must be less than Wn[1]" (EMG at NaN Hz); a pedal at NaN Hz gave an onset at NaN s.
ONSET_CASES = {
    "2-D pedal": ("pedal_onsets", np.zeros((2, 100)), 200.0,
                  "pedal: expected one channel's samples, shape (n_times,), got shape (2, 100)"),
    "pedal None": ("pedal_onsets", None, 200.0, "pedal: expected real numbers (integers or floats), got object"),
    "pedal at NaN Hz": ("pedal_onsets", np.r_[np.zeros(10), np.ones(10)], np.nan,
                        "sfreq: expected a positive finite number, got nan"),
    "2-D EMG": ("emg_onsets", np.ones((2, 2000)), 200.0,
                "emg: expected one channel's samples, shape (n_times,), got shape (2, 2000)"),
    "complex EMG": ("emg_onsets", np.ones(2000, complex), 200.0,
                    "emg: expected real numbers (integers or floats), got complex128"),
    "EMG at NaN Hz": ("emg_onsets", np.ones(2000), np.nan, "sfreq: expected a positive finite number, got nan"),
}


@pytest.mark.parametrize("case", list(ONSET_CASES))
def test_pedal_and_emg_onsets_refuse_what_is_no_channel(case):
    from bci_brake import events

    func, signal, sfreq, message = ONSET_CASES[case]
    with pytest.raises(ValidationError, match=re.escape(message)):
        getattr(events, func)(signal, sfreq)


def test_an_empty_pedal_or_emg_has_no_onsets_and_a_boolean_pedal_is_pressed_or_not():
    from bci_brake.events import emg_onsets, pedal_onsets

    for func in (pedal_onsets, emg_onsets):  # an empty pedal was an IndexError
        assert func(np.array([]), 200.0).shape == (0,)
    pressed = np.r_[np.zeros(100), np.ones(100), np.zeros(200), np.ones(50)]
    for trace in (pressed > 0, pd.Series(pressed > 0.5), list(pressed > 0.5),  # a Series, a list: as an array
                  pd.Series(pressed > 0.5, dtype="boolean")):
        np.testing.assert_array_equal(pedal_onsets(trace, 200.0), pedal_onsets(pressed, 200.0))


#: id → (pedal_onsets or emg_onsets, settings, message). A NaN gap merged every later press into the first, a NaN
#: k_mad found no burst and a negative one a burst at 0 s; the texts were TypeErrors, a NaN smoothing int()'s
#: ValueError.
ONSET_SETTING_CASES = {
    "NaN pedal gap": ("pedal_onsets", {"min_gap_s": np.nan}, "min_gap_s: expected a finite number of seconds >= 0, "
                      "got nan"),
    "text pedal gap": ("pedal_onsets", {"min_gap_s": "0.5"}, "min_gap_s: expected a finite number of seconds >= 0, "
                       "got '0.5'"),
    "text threshold": ("pedal_onsets", {"threshold": "0.1"}, "threshold: expected a finite pedal position, got '0.1'"),
    "None release": ("pedal_onsets", {"release": None}, "release: expected a finite pedal position, got None"),
    "NaN k_mad": ("emg_onsets", {"k_mad": np.nan}, "k_mad: expected a positive finite number, got nan"),
    "negative k_mad": ("emg_onsets", {"k_mad": -8.0}, "k_mad: expected a positive finite number, got -8.0"),
    "text k_mad": ("emg_onsets", {"k_mad": "8"}, "k_mad: expected a positive finite number, got '8'"),
    "NaN smoothing": ("emg_onsets", {"smooth_s": np.nan}, "smooth_s: expected a finite number of seconds >= 0, "
                      "got nan"),
    "negative smoothing": ("emg_onsets", {"smooth_s": -0.025}, "smooth_s: expected a finite number of seconds >= 0, "
                           "got -0.025"),
    "text smoothing": ("emg_onsets", {"smooth_s": "0.025"}, "smooth_s: expected a finite number of seconds >= 0, "
                       "got '0.025'"),
    "NaN EMG gap": ("emg_onsets", {"min_gap_s": np.nan}, "min_gap_s: expected a finite number of seconds >= 0, "
                    "got nan"),
}


@pytest.mark.parametrize("case", list(ONSET_SETTING_CASES))
def test_pedal_and_emg_onsets_refuse_settings_that_are_no_numbers_in_range(case):
    from bci_brake import events

    func, kwargs, message = ONSET_SETTING_CASES[case]
    signal = np.r_[np.zeros(400), np.ones(200), np.zeros(1000), np.ones(200), np.zeros(200)]
    with pytest.raises(ValidationError, match=re.escape(message)):
        getattr(events, func)(signal, 200.0, **kwargs)


def test_pedal_and_emg_onsets_take_numbers_of_any_kind_at_the_edges_of_their_ranges():
    from bci_brake import events

    signal = np.r_[np.zeros(400), np.ones(200), np.zeros(1000), np.ones(200), np.zeros(200)]
    assert events.pedal_onsets(signal, 200.0, threshold=np.float32(0.5), release=0.5, min_gap_s=0).size == 2
    assert events.emg_onsets(signal * 1e-5, 200.0, smooth_s=0, k_mad=np.int64(8), min_gap_s=0).size >= 1
    # checked, then used as given: a float32 0.0125 s is 2.5 samples at 200 Hz in NumPy 2's float32 (2 after
    # rounding), where read as a float it was 2.50000004 (3)
    emg = np.random.default_rng(0).normal(size=signal.size) * 1e-6 + signal * 2e-5
    n_smooth = round(np.float32(0.0125) * 200.0)
    np.testing.assert_array_equal(events.emg_onsets(emg, 200.0, smooth_s=np.float32(0.0125)),
                                  events.emg_onsets(emg, 200.0, smooth_s=n_smooth / 200.0))


#: id → (events, duration_s, message) given to normal_instants (and the events to trials). A table without
#: trial_type was pandas' KeyError, None a TypeError, a NaN or infinite duration arange's raw ValueError.
NORMAL_INSTANT_CASES = {
    "no trial_type": (pd.DataFrame({"onset": [1.0]}), 60.0,
                      "events: expected columns onset, trial_type, got missing trial_type"),
    "events None": (None, 60.0, "events: expected a DataFrame of events (onset, trial_type), got NoneType"),
    "NaN duration": (pd.DataFrame({"onset": [1.0], "trial_type": ["lead_brake"]}), np.nan,
                     "duration_s: expected a finite number of seconds, got nan"),
    "infinite duration": (pd.DataFrame({"onset": [1.0], "trial_type": ["lead_brake"]}), np.inf,
                          "duration_s: expected a finite number of seconds, got inf"),
}


@pytest.mark.parametrize("case", list(NORMAL_INSTANT_CASES))
def test_normal_instants_and_trials_refuse_a_table_that_is_no_events_table(case):
    from bci_brake.events import normal_instants, trials

    events, duration_s, message = NORMAL_INSTANT_CASES[case]
    with pytest.raises(ValidationError, match=re.escape(message)):
        normal_instants(events, duration_s)
    if message.startswith("events"):
        with pytest.raises(ValidationError, match=re.escape(message)):
            trials(events)


@pytest.mark.parametrize(("data", "n_times", "message"), [
    (np.zeros(2000), 200, "data: expected shape (n_channels, n_samples), got (2000,)"),
    (np.zeros((4, 2000)), float("nan"), "n_times: expected a positive integer, got nan"),
    (np.zeros((4, 2000)), "200", "n_times: expected a positive integer, got '200'"),
])
def test_filter_once_preprocessing_refuses_a_recording_that_is_no_channels_by_samples(data, n_times, message):
    from bci_brake.aux_preprocessing import EMGEnvelope, InputPreprocessor

    # a 1-D recording was an IndexError, a NaN n_times int()'s ValueError, a text one a TypeError
    eeg = bb.Preprocessor().fit()
    for pre in (eeg, InputPreprocessor(eeg, EMGEnvelope(), n_eeg=3)):
        with pytest.raises(ValidationError, match=re.escape(message)):
            list(pre.iter_transform_continuous(data, np.arange(199, 2000, 50), n_times))


@pytest.mark.parametrize("n_threads", ["2", None, 2.5])
def test_filter_once_preprocessing_refuses_a_thread_count_that_is_no_positive_integer(n_threads):
    from bci_brake.aux_preprocessing import EMGEnvelope, InputPreprocessor

    # a text or None was the comparison's TypeError, 2.5 ran 2 threads; the bundle's own check refused them
    data = np.random.default_rng(0).normal(size=(4, 2000)) * 1e-5
    eeg = bb.Preprocessor().fit()
    for pre in (eeg, InputPreprocessor(eeg, EMGEnvelope(), n_eeg=3), InputPreprocessor(eeg, EMGEnvelope(), n_eeg=0)):
        with pytest.raises(ValidationError, match=re.escape(f"n_threads: expected a positive integer, got "
                                                            f"{n_threads!r}")):
            pre.continuous(data, np.arange(199, 2000, 50), 200, n_threads=n_threads)


@pytest.mark.parametrize("chunk", [-5, 0, 2.5])
def test_filter_once_preprocessing_refuses_a_chunk_that_is_no_positive_count(chunk):
    from bci_brake.aux_preprocessing import EMGEnvelope, InputPreprocessor

    # -5 gave no chunks (every window lost without a word), 0 range()'s ValueError, 2.5 a TypeError
    data = np.random.default_rng(0).normal(size=(4, 2000)) * 1e-5
    eeg = bb.Preprocessor().fit()
    for pre in (eeg, InputPreprocessor(eeg, EMGEnvelope(), n_eeg=3)):
        with pytest.raises(ValidationError, match=re.escape(f"chunk: expected a positive integer, got {chunk}")):
            list(pre.iter_transform_continuous(data, np.arange(199, 2000, 50), 200, chunk=chunk))


LIVE_CASES = {
    # the CLI's types are checked by typer; through Python these were TypeError or ValueError, or 1.5 taken as 1
    "calibration as text": ({"calibration_s": "120"}, "calibration_s: expected 0 to 600 s, got '120'"),
    "fractional lag": ({"max_lag_steps": 1.5}, "max_lag_steps: expected a positive integer, got 1.5"),
    "timeout as text": ({"resolve_timeout_s": "x"}, "resolve_timeout_s: expected a positive finite number, got 'x'"),
    # liblsl's RuntimeError once the streams were open; the EEG stream's name was published a second time
    "empty outlet name": ({"outlet_name": ""}, "outlet_name: expected a non-empty name other than the input "
                          "streams' (x-eeg), got ''"),
    "outlet named as the input": ({"outlet_name": "x-eeg"}, "outlet_name: expected a non-empty name other than "
                                  "the input streams' (x-eeg), got 'x-eeg' (publishing x-eeg)"),
    "alarms outlet named as an input": ({"outlet_name": "x", "marker_stream": "x-alarms"}, "outlet_name: expected "
                                        "a non-empty name other than the input streams' (x-alarms, x-eeg), got 'x' "
                                        "(publishing x-alarms)"),
    # passed the labels' check, then never looked up (an empty EEG name failed in the look-up's thread pool)
    "empty marker stream name": ({"marker_stream": ""}, "marker_stream: expected a stream name, got ''"),
    "frames stream as a number": ({"frames_stream": 5}, "frames_stream: expected a stream name, got 5"),
}


@pytest.mark.parametrize("case", list(LIVE_CASES))
def test_live_session_refuses_bad_settings_before_loading_the_model(case):
    from bci_brake.live import LiveSession

    kwargs, fragment = LIVE_CASES[case]
    with pytest.raises(ValidationError) as err:  # the model is not looked at: the settings come first
        LiveSession("no-such-model", "x-eeg", **kwargs)
    assert fragment in str(err.value)


def test_live_session_refuses_a_step_its_ring_buffer_cannot_hold(rel_bundle):
    from bci_brake.live import LiveSession

    # the buffer holds a window and four steps: --step-s 1e7 was a 7 TiB allocation (a MemoryError traceback)
    # once the stream was found
    with pytest.raises(ValidationError, match=r"step_s: expected at most 224\.75 s \(the ring buffer holds a "
                                              r"window and four steps, at most 900 s\), got 1e\+07"):
        LiveSession(rel_bundle, "x-eeg", step_s=1e7, calibration_s=0)
    assert LiveSession(rel_bundle, "x-eeg", step_s=224.7, calibration_s=0).cap == 200 + 4 * 44940


STREAM_SCORER_CASES = {
    # int() took these: 1.9 scored every sample, True every sample, "10" every ten
    "fractional step": ({"step": 1.9}, "step: expected a positive integer, got 1.9"),
    "step as a bool": ({"step": True}, "step: expected a positive integer, got True"),
    "step as text": ({"step": "10"}, "step: expected a positive integer, got '10'"),
    "negative whole float step": ({"step": -10.0}, "step: expected a positive integer, got -10.0"),  # as given
    # a TypeError of the range comparison, as a live session's calibration_s is refused
    "calibration as text": ({"step": 10, "calibration_s": "5"}, "calibration_s: expected 0 to 600 s, got '5'"),
    "calibration as None": ({"step": 10, "calibration_s": None}, "calibration_s: expected 0 to 600 s, got None"),
    # whole numbers of any type are taken (None: no error), as int() took them: every ten samples
    "whole float step": ({"step": 10.0}, None),
    "whole NumPy float step": ({"step": np.float64(10)}, None),
    "NumPy integer step": ({"step": np.int64(10)}, None),
}


@pytest.mark.parametrize("case", list(STREAM_SCORER_CASES))
def test_stream_scorer_checks_its_settings(rel_bundle, case):
    from bci_brake.streaming import StreamScorer

    kwargs, fragment = STREAM_SCORER_CASES[case]
    if fragment is None:
        step = StreamScorer(rel_bundle, **kwargs).step
        assert step == 10 and type(step) is int
        return
    with pytest.raises(ValidationError, match=re.escape(fragment)):
        StreamScorer(rel_bundle, **kwargs)


@pytest.mark.parametrize(("kwargs", "fragment"), [
    ({"step_s": 0.001}, "step_s: expected at least one sample"),
    ({"step_s": 1e7}, "step_s: expected at most 224.75 s"),
])
def test_a_live_session_refused_after_reading_a_served_card_closes_its_client(monkeypatch, rel_bundle, kwargs,
                                                                             fragment):
    from bci_brake import labeling
    from bci_brake.client import BrakeClient
    from bci_brake.live import LiveSession

    closed = []
    monkeypatch.setattr(BrakeClient, "close", lambda self: closed.append(self))
    monkeypatch.setattr(labeling, "served_card", lambda client, url: rel_bundle.card)
    with pytest.raises(ValidationError, match=re.escape(fragment)):
        LiveSession("http://127.0.0.1:9/v1/models/riemann", "x-eeg", calibration_s=0, **kwargs)
    assert len(closed) == 1  # no session is handed out to close it: its connection pool was left open


def test_window_sets_are_concatenated_from_a_list_of_window_sets(synthetic_windowset):
    # one set was a TypeError ("not subscriptable"), a number in the list an AttributeError
    ws = synthetic_windowset
    for sets, message in ((ws, "window sets: expected a list of WindowSet, got WindowSet"),
                          (3, "window sets: expected a list of WindowSet, got int"),
                          (None, "window sets: expected a list of WindowSet, got NoneType"),
                          ([ws, 3], "window sets[1]: expected a WindowSet (bci_brake.extract_windows), got int"),
                          ([], "window sets: expected at least one, got none")):
        with pytest.raises(ValidationError, match=re.escape(message)):
            bb.WindowSet.concatenate(sets)
    assert len(bb.WindowSet.concatenate(s for s in (ws, ws))) == 2 * len(ws)  # any iterable of sets


def test_windows_of_no_samples_and_a_zero_step_are_refused(synthetic_recordings):
    rec = synthetic_recordings[0]
    with pytest.raises(ValidationError, match=r"window_s \+ context_s: expected at least 2 samples at 200 Hz, got "
                                              r"1e-06 s \(0 samples\)"):
        bb.extract_windows(rec, bb.WindowSpec(window_s=1e-6, context_s=0))
    # was the spec's step
    with pytest.raises(ValidationError, match="step_s: expected a positive finite number, got 0"):
        bb.sliding_windows(rec, bb.WindowSpec(), step_s=0)


def test_a_window_subset_is_chosen_by_a_mask_of_its_windows_or_their_indices(synthetic_windowset):
    # a text was NumPy's IndexError, a short mask its "boolean index did not match"; a scalar index built a set
    # of one window's samples as if they were windows, failing later in len()
    ws = synthetic_windowset
    n = len(ws)
    for mask, message in (("x", "got <U1 of shape ()"), (3, "got int64 of shape ()"),
                          ([True], "got bool of shape (1,)"), (np.ones((n, 1), bool), f"got bool of shape ({n}, 1)"),
                          ([0.5], "got float64 of shape (1,)")):
        with pytest.raises(ValidationError, match=re.escape(f"mask: expected a boolean mask of {n} windows or a 1-D "
                                                            f"array of window indices, {message}")):
            ws.subset(mask)
    with pytest.raises(ValidationError, match=re.escape(f"mask: expected window indices from {-n} to {n - 1}, got "
                                                        f"0..{n}")):
        ws.subset([0, n])
    assert len(ws.subset([])) == 0 and len(ws.subset(slice(2, 5))) == 3
    assert np.array_equal(ws.subset([-1, 0]).t, ws.t[[-1, 0]])
    assert np.array_equal(ws.subset(ws.y == 1).X, ws.X[ws.y == 1])


@pytest.mark.parametrize("sfreq", [float("nan"), 0, -200.0, "200", None])
def test_window_spec_samples_at_a_rate_that_is_no_positive_number_are_refused(sfreq):
    # NaN was int()'s "cannot convert float NaN to integer", 0 a window of 0 samples, "200" a TypeError
    with pytest.raises(ValidationError, match=re.escape(f"sfreq: expected a positive finite number, got {sfreq!r}")):
        bb.WindowSpec().n_times(sfreq)
    assert bb.WindowSpec().n_times(np.float32(200)) == 200


def test_a_normal_driving_step_below_one_sample_is_refused(synthetic_recordings):
    # 1 ms at 200 Hz cut every normal-driving window five times (0.1 ms: 1.2 M windows of 2 minutes, out of memory)
    rec = synthetic_recordings[0]
    for step in (0.001, 0.0049):
        spec = bb.WindowSpec(labels=bb.LabelDefinition(normal_step_s=step))
        with pytest.raises(ValidationError, match=re.escape(f"normal_step_s: expected at least one sample (0.005 s at "
                                                            f"200 Hz), got {step:g}")):
            bb.extract_windows(rec, spec)
    for step in (0.005, 0.005 * (1 - 1e-12)):  # one sample period, also where 1/sfreq · sfreq rounds below 1
        ws = bb.extract_windows(rec, bb.WindowSpec(labels=bb.LabelDefinition(normal_step_s=step)))
        assert np.unique(np.round(ws.t * rec.sfreq)).size == len(ws)


def test_window_spec_from_a_card_with_extra_fields_is_refused():
    d = bb.WindowSpec().to_dict() | {"window_ms": 600}
    with pytest.raises(ConfigError, match=r"window spec: unknown keys \['window_ms'\]"):
        bb.WindowSpec.from_dict(d)


def test_window_spec_from_a_card_of_the_wrong_types_is_refused():
    """Each was a TypeError (a list taken for its keys, a number passed to tuple()), or through a bundle's card an
    AttributeError of a labels section that is no mapping."""
    cases = [
        ([["window_s", 0.6]], "window spec: expected a mapping of window settings, got list"),
        ({"offsets_s": 0.5}, "offsets_s: expected a list of finite numbers (s), got 0.5"),
        ({"labels": 5}, "labels: expected a mapping of label settings, got int"),
    ]
    for d, message in cases:
        with pytest.raises(ConfigError, match=re.escape(message)):
            bb.WindowSpec.from_dict(d)


# -- training ---------------------------------------------------------------------------------------------------
TRAIN_CASES = {
    "unknown pipeline": (lambda ws: ws, {"pipeline": "riemann-xdawn"}, ConfigError,
                         "pipeline: expected one of eeginception, eegnet, eegnet-ea, emg-envelope, fusion-eeg-emg, lda-haufe, "
                         "riemann-mdm, riemann-xdawn-ts"),
    "model name with a path separator": (lambda ws: ws, {"name": "../riemann"}, ValidationError,
                                         "model name: expected letters, digits"),
    "only non-targets": (lambda ws: ws.subset(ws.y == 0), {}, ValidationError,
                         "windows: expected targets (1) and non-targets (0), got classes [0]"),
    "no windows": (lambda ws: ws.subset(np.zeros(len(ws), bool)), {}, ValidationError,
                   "windows: expected at least one window, got 0"),
    "windows shorter than the spec": (lambda ws: dataclasses.replace(ws, X=ws.X[:, :, 50:]), {}, ValidationError,
                                      "windows: expected 200 samples per window, got 150"),
    "labels of another length than X": (lambda ws: dataclasses.replace(ws, y=ws.y[:-1]), {}, ValidationError,
                                        "windows.y: expected an array of shape ("),
    "window times as a list": (lambda ws: dataclasses.replace(ws, t=ws.t.tolist()), {}, ValidationError,
                               "windows.t: expected an array of shape ("),
    "arrays instead of a WindowSet": (lambda ws: (ws.X, ws.y), {}, ValidationError,
                                      "ws: expected a WindowSet (bci_brake.extract_windows), got tuple"),
    "pipeline neither name nor mapping": (lambda ws: ws, {"pipeline": 123}, ConfigError,
                                          "pipeline: expected a pipeline name, a YAML path or a mapping, got int"),
    "random_state None": (lambda ws: ws, {"random_state": None}, ValidationError,
                          "random_state: expected an integer from 0 to 4294967295, got None"),
    "random_state text": (lambda ws: ws, {"random_state": "7"}, ValidationError,
                          "random_state: expected an integer from 0 to 4294967295, got '7'"),
    "random_state negative": (lambda ws: ws, {"random_state": -1}, ValidationError,
                              "random_state: expected an integer from 0 to 4294967295, got -1"),
    "random_state fractional": (lambda ws: ws, {"random_state": 1.5}, ValidationError,
                                "random_state: expected an integer from 0 to 4294967295, got 1.5"),
    "calibration seconds as text": (lambda ws: ws, {"calibration_s": "60"}, ValidationError,
                                    "calibration_s: expected a positive finite number, got '60'"),
    # "no" is true: the progress bars were drawn
    "progress as text": (lambda ws: ws, {"progress": "no"}, ValidationError,
                         "progress: expected True or False, got 'no'"),
}


@pytest.mark.parametrize("case", list(TRAIN_CASES))
def test_train_refuses_bad_windows(synthetic_windowset, case):
    make, kwargs, error, fragment = TRAIN_CASES[case]
    with pytest.raises(error) as err:
        bb.train(make(synthetic_windowset), **{"progress": False, **kwargs})
    assert fragment in str(err.value)


def test_train_stores_a_numpy_float32_threshold_as_the_number_given(synthetic_windowset):
    # the card stored (and printed) 0.4000000059604645 for np.float32(0.4), a probability read from an array
    from bci_brake.pipelines.config import validate_threshold

    model = bb.train(synthetic_windowset, pipeline="lda-haufe", threshold=np.float32(0.4), progress=False)
    assert model.threshold == 0.4 and model.card.threshold_rule == {"method": "fixed", "value": 0.4}
    rule = validate_threshold({"method": "far", "far_per_min": np.float32(0.3), "step_s": np.float32(0.05)})
    assert (rule["far_per_min"], rule["step_s"]) == (0.3, 0.05)
    assert validate_threshold(np.float64(0.1) + np.float64(0.2))["value"] == 0.1 + 0.2  # float64: unchanged


def _nan_at(eeg):
    eeg = eeg.copy()
    eeg[3, 5000] = np.nan
    return eeg


def test_train_refuses_windows_the_pipeline_would_cut_otherwise(synthetic_windowset):
    """A pipeline with a windows section: bb.train on default windows gave another model than the CLI's."""
    from bci_brake.pipelines.config import load_pipeline_config

    config = {**load_pipeline_config("lda-haufe"), "name": "lda-late", "windows": {"offsets_s": [0.5, 0.6]}}
    with pytest.raises(ConfigError, match=re.escape("lda-late: expected windows cut with the pipeline's windows "
                                                    "section, got offsets_s [0.45, 0.5, 0.55] (expected [0.5, 0.6]);"
                                                    " cut them with bci_brake.training.training_data")):
        bb.train(synthetic_windowset, pipeline=config, progress=False)


#: id → (the recordings given to training_data, fragment of the message).
TRAINING_DATA_CASES = {
    "no recordings": (lambda recs: [], "recordings: expected at least one, got none"),
    "None": (lambda recs: None, "recordings: expected a Recording or a list of them, got NoneType"),
    "a path among the recordings": (lambda recs: [recs[0], "sub-02.vhdr"],
                                    "recordings[1]: expected a Recording, got str"),
}


@pytest.mark.parametrize("case", list(TRAINING_DATA_CASES))
def test_training_data_refuses_bad_recordings(synthetic_recordings, case):
    """training_data reads the first recording's channels before cutting windows: an empty list was an
    IndexError, None a TypeError."""
    from bci_brake.training import training_data

    make, fragment = TRAINING_DATA_CASES[case]
    with pytest.raises(ValidationError) as err:
        training_data(make(synthetic_recordings), "lda-haufe")
    assert fragment in str(err.value)


#: id → (make `drives` from the two good ones, fragment of the message).
DRIVE_CASES = {
    "µV drive": (lambda d: [dataclasses.replace(d[0], eeg=d[0].eeg * 1e6), d[1]],
                 "drives[0] (sub-01): expected volts"),
    "drive of a subject not trained on": (lambda d: [d[0], dataclasses.replace(d[1], subject="sub-02")],
                                          "drives[1] (sub-02): expected a drive of a training subject (01, 02), "
                                          "got subject 'sub-02'"),
    "drive at another rate": (lambda d: [dataclasses.replace(d[0], sfreq=100.0), d[1]],
                              "drives[0] (sub-01) sfreq: expected 200 Hz, got 100 Hz"),
    "NaN in a drive": (lambda d: [dataclasses.replace(d[0], eeg=_nan_at(d[0].eeg)), d[1]],
                       "drives[0] (sub-01): expected finite values"),
    "recordings instead of drives": (lambda d: ["recording", d[1]],
                                     "drives[0]: expected a Drive (Drive.from_recording), got str"),
    "one drive, not a list": (lambda d: d[0], "drives: expected a list of Drive, got Drive"),
}


@pytest.mark.parametrize(("rec", "ch_names", "message"), [
    (None, ["Cz"], "rec: expected a Recording (bci_brake.read_recording), got NoneType"),
    ("sub-01.vhdr", ["Cz"], "rec: expected a Recording (bci_brake.read_recording), got str"),
    (0, "Cz", "ch_names: expected a list of channel names, got 'Cz'"),
    (0, None, "ch_names: expected a list of channel names, got None"),
    (0, ["Cz", 3], "ch_names: expected a list of channel names, got ['Cz', 3]"),
    (0, [], "ch_names: expected at least one EEG or aux channel, got none"),  # was a drive of no rows
])
def test_a_drive_is_made_of_a_recording_and_a_list_of_names(synthetic_recordings, rec, ch_names, message):
    # None was an AttributeError or a TypeError, "Cz" the channels C and z ("missing C, z")
    rec = synthetic_recordings[rec] if isinstance(rec, int) else rec
    with pytest.raises(ValidationError, match=re.escape(message)):
        bb.Drive.from_recording(rec, ch_names)


def test_windows_and_drives_select_their_rows_by_a_list_of_names(synthetic_windowset, synthetic_recordings):
    # "Cz" was the channels C and z ("missing C, z"), None a TypeError
    ws = synthetic_windowset
    drive = bb.Drive.from_recording(synthetic_recordings[0], ws.ch_names)
    for call, name, value in ((lambda: ws.select("Cz"), "ch_names", "'Cz'"),
                              (lambda: ws.select(None), "ch_names", "None"),
                              (lambda: ws.select(["Cz"], "EMG"), "aux_ch_names", "'EMG'"),
                              (lambda: drive.select("Cz"), "names", "'Cz'"),
                              (lambda: drive.select(None), "names", "None")):
        with pytest.raises(ValidationError, match=re.escape(f"{name}: expected a list of channel names, got {value}")):
            call()
    rows = [ws.ch_names.index("Cz"), ws.ch_names.index("Pz")]
    np.testing.assert_array_equal(ws.select(("Cz", "Pz")).X, ws.X[:, rows])
    assert drive.select(("Cz",)).ch_names == ("Cz",)


def test_a_drive_steps_and_labels_its_instants_by_numbers_and_a_label_definition(synthetic_recordings):
    # a NaN window length was arange's ValueError, a text step a TypeError, labels None an AttributeError
    drive = bb.Drive.from_recording(synthetic_recordings[0], ["Cz"])
    for call, message in ((lambda: drive.ends(float("nan"), 0.05), "n_times: expected a positive integer, got nan"),
                          (lambda: drive.ends(200, "0.05"), "step_s: expected a positive finite number, got '0.05'"),
                          (lambda: drive.truth([1.0, 2.0], None), "labels: expected a LabelDefinition, got NoneType")):
        with pytest.raises(ValidationError, match=re.escape(message)):
            call()
    np.testing.assert_array_equal(drive.ends(np.int64(200), 0.05), np.arange(199, drive.eeg.shape[1], 10))


@pytest.mark.parametrize("case", list(DRIVE_CASES))
def test_train_refuses_bad_drives(synthetic_windowset, synthetic_recordings, case):
    """A drive calibrates the scores and sets the threshold: one of another driver, rate or unit would fit both
    to EEG the windows do not come from (a µV drive gave threshold 1.0; a renamed subject was dropped)."""
    make, fragment = DRIVE_CASES[case]
    drives = [bb.Drive.from_recording(r, synthetic_windowset.ch_names) for r in synthetic_recordings]
    with pytest.raises(ValidationError) as err:
        bb.train(synthetic_windowset, pipeline="lda-haufe", progress=False, drives=make(drives))
    assert fragment in str(err.value)


#: id → (keyword arguments of evaluate over the synthetic recordings, error, fragment of the message).
EVALUATE_CASES = {
    "random_state None": ({"random_state": None}, ValidationError,
                          "random_state: expected an integer from 0 to 4294967295, got None"),
    "n_jobs text": ({"n_jobs": "2"}, ValidationError, "n_jobs: expected a positive integer, got '2'"),
    "n_jobs fractional": ({"n_jobs": 1.5}, ValidationError, "n_jobs: expected a positive integer, got 1.5"),
    "pipelines not a list": ({"pipelines": 5}, ConfigError,
                             "pipelines: expected a list of pipeline names or YAML paths, got 5"),
    "pipeline None": ({"pipelines": [None]}, ConfigError,
                      "pipelines: expected a list of pipeline names or YAML paths, got [None]"),
    "pipeline twice": ({"pipelines": ["lda-haufe", "lda-haufe"]}, ConfigError,
                       "pipelines: expected distinct names, got 'lda-haufe' twice"),
    "spec not a WindowSpec": ({"spec": "default"}, ValidationError, "spec: expected a WindowSpec, got str"),
    "unknown subject": ({"subjects": ["01", "99"]}, ValidationError,
                        "subjects: expected some of 01, 02, got unknown 99"),
    "no recordings": ({"data_or_recordings": None}, ValidationError,
                      "data: expected a path or a non-empty sequence of Recording, got NoneType"),
    # "no" is true: a progress bar drawn, the baseline added, the report written
    "progress as text": ({"progress": "no"}, ValidationError, "progress: expected True or False, got 'no'"),
    "baseline as text": ({"baseline": "no"}, ValidationError, "baseline: expected True or False, got 'no'"),
    "report as text": ({"report": "no"}, ValidationError, "report: expected True or False, got 'no'"),
}


@pytest.mark.parametrize("case", list(EVALUATE_CASES))
def test_evaluate_refuses_bad_arguments(synthetic_recordings, case):
    kwargs, error, fragment = EVALUATE_CASES[case]
    kwargs = {"data_or_recordings": synthetic_recordings, "pipelines": ["lda-haufe"], **kwargs}
    with pytest.raises(error) as err:
        bb.evaluate(**{"progress": False, **kwargs})
    assert fragment in str(err.value)


def test_evaluate_picks_in_memory_subjects_as_a_path_does(synthetic_recordings, tmp_path):
    from bci_brake.evaluation.core import _recordings

    recs, _ = _recordings(synthetic_recordings, ["sub-02"])  # "sub-" optional, a string one name
    assert [r.subject for r in recs] == ["02"]
    assert [r.subject for r in _recordings(synthetic_recordings, "01")[0]] == ["01"]


def test_evaluate_refuses_a_recording_given_twice(synthetic_recordings):
    """Within-subject blocks keep their gap inside one recording: a second copy of it trained on the very windows
    tested (AUC 1.0). The same object twice, or two read from one file, are refused before any window is cut."""
    first = synthetic_recordings[0]
    read_twice = [dataclasses.replace(first, source="/data/sub-01_eeg.vhdr") for _ in range(2)]
    for recs, fragment in [([first, *synthetic_recordings], "got sub-01 twice"),
                           ([*read_twice, synthetic_recordings[1]], "got sub-01 twice (both /data/sub-01_eeg.vhdr)")]:
        with pytest.raises(ValidationError) as err:
            bb.evaluate(recs, pipelines=["lda-haufe"], scheme="within", progress=False)
        assert str(err.value).startswith("recordings: expected each recording once, ") and fragment in str(err.value)

def test_paths_flags_and_driver_states_of_the_python_api_are_checked(synthetic_recordings, rel_bundle, raw_windows):
    """Each was a raw TypeError/AttributeError, or ("no") taken as true."""
    from bci_brake.driver_calibration import DriverState
    from bci_brake.labeling import read_labels

    cases = [
        (lambda: bb.read_dataset(None), "data: expected a path, got NoneType"),
        (lambda: bb.read_recording(123), "path: expected a path, got int"),
        (lambda: bb.simulate(None), "out: expected a path, got NoneType"),
        (lambda: bb.load_model(None), "path: expected a path, got NoneType"),
        (lambda: bb.io.read_frames(None), "path: expected a path, got NoneType"),
        (lambda: read_labels(None), "path: expected a path, got NoneType"),
        (lambda: read_labels("l\0.csv"), "path: expected a path without NUL characters"),
        (lambda: rel_bundle.save(123), "path: expected a path, got int"),
        # NUL: "ValueError: embedded null byte" from the first file call
        (lambda: bb.simulate("sim\0x"), "out: expected a path without NUL characters, got 'sim\\x00x'"),
        (lambda: bb.read_dataset("ds\0x"), "data: expected a path without NUL characters"),
        (lambda: bb.read_dataset("x", subjects=1), "subjects: expected a comma-separated list or a list of names"),
        (lambda: bb.read_dataset("x", progress="no"), "progress: expected True or False, got 'no'"),
        (lambda: bb.align(synthetic_recordings[0], use_pedal="no"), "use_pedal: expected True or False, got 'no'"),
        (lambda: bb.align(synthetic_recordings[0], frames="frames.tsv"),
         "frames: expected a frame-log DataFrame (bci_brake.io.read_frames), got str"),
        (lambda: bb.align("eeg.vhdr"), "recording: expected a Recording (bci_brake.read_recording), got str"),
        (lambda: bb.label_frames(synthetic_recordings[0], rel_bundle, frames="frames.tsv"),
         "frames: expected a frame-log DataFrame (bci_brake.io.read_frames), got str"),
        (lambda: rel_bundle.predict_proba(raw_windows, driver="01"),
         "driver: expected a DriverState (ModelBundle.driver_state), got str"),
        # built by hand: a zero scale gave p 0 or 1, a negative one reversed the ranking, a NaN centre p NaN
        *[(lambda s=s: rel_bundle.predict_proba(raw_windows, driver=DriverState(*s, 100, 5.0)),
           f"driver: expected a finite center and a scale > 0, got center {s[0]!r}, scale {s[1]!r}")
          for s in ((0.0, 0.0), (0.0, -1.0), (float("nan"), 1.0), ("a", 1.0))],
    ]
    for call, message in cases:
        with pytest.raises(ValidationError, match=re.escape(message)):
            call()


# -- simulator ----------------------------------------------------------------------------------------------------
#: id → (simulate_scenario arguments, message). Each was a raw error: an IndexError from frames() (10 s), numpy's
#: "lam < 0" (0 s, -5 s), a NaN/inf conversion, a ZeroDivisionError (0 Hz), an AttributeError (a seed for rng).
SCENARIO_CASES = {
    "10 s drive": ((np.random.default_rng(0), 10.0, 200.0), "duration_s: expected at least 60 s, got 10.0"),
    "zero duration": ((np.random.default_rng(0), 0.0, 200.0), "duration_s: expected a positive finite number, got 0.0"),
    "negative duration": ((np.random.default_rng(0), -5, 200.0), "duration_s: expected a positive finite "
                                                                 "number, got -5"),
    "NaN duration": ((np.random.default_rng(0), np.nan, 200.0), "duration_s: expected a positive finite number, "
                                                                "got nan"),
    "infinite duration": ((np.random.default_rng(0), np.inf, 200.0), "duration_s: expected a positive finite number"),
    "duration as text": ((np.random.default_rng(0), "600", 200.0), "duration_s: expected a positive finite number"),
    "zero rate": ((np.random.default_rng(0), 600.0, 0.0), "sfreq: expected a positive finite number, got 0.0"),
    "NaN rate": ((np.random.default_rng(0), 600.0, np.nan), "sfreq: expected a positive finite number, got nan"),
    "seed for rng": ((0, 600.0, 200.0), "rng: expected a numpy.random.Generator (numpy.random.default_rng(seed)), "
                                        "got int"),
}


@pytest.mark.parametrize("case", list(SCENARIO_CASES))
def test_simulate_scenario_refuses_bad_arguments(case):
    from bci_brake.sim.scenario import simulate_scenario

    args, message = SCENARIO_CASES[case]
    with pytest.raises(ValidationError, match=re.escape(message)):
        simulate_scenario(*args).frames(np.random.default_rng(1))


@pytest.mark.parametrize("pedal", ["brake", "gas"])
def test_scenario_pedals_refuse_times_they_cannot_bisect(pedal):
    """Each press is found by bisection: reversed times read the fully pressed brake as 0 without a word, and a
    2-D array raised numpy's "object too deep"."""
    from bci_brake.sim.scenario import simulate_scenario

    scen = simulate_scenario(np.random.default_rng(0), 600.0, 200.0)
    t = np.array([0.0, scen.presses[0].brake_onset_s + 0.3])
    assert getattr(scen, pedal)(t).shape == (2,)
    for bad, message in [(t[::-1], "t: expected non-decreasing times (s), got an earlier time after a later one at "
                                   "index 1"), (t[None], "t: expected a 1-D array of times (s), got shape (1, 2)")]:
        with pytest.raises(ValidationError, match=re.escape(message)):
            getattr(scen, pedal)(bad)


# -- frame labels -----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def labeled_recording(sim_dataset):
    """The first simulated subject: EEG on the model's 60 channels at 200 Hz with its frame log."""
    return bb.read_dataset(sim_dataset, subjects="01")[0]


def _without_frames(rec):
    return dataclasses.replace(rec, frames=None)


def _missing_cz(rec):
    return dataclasses.replace(rec, raw=rec.raw.copy().drop_channels(["Cz"]))


def _frames_changed(rec, **columns):
    return dataclasses.replace(rec, frames=rec.frames.assign(**columns))


LABEL_CASES = {
    "no frame log": (_without_frames, {}, ValidationError, "expected a simulator frame log to label, got none"),
    "EEG at 250 Hz": (_resampled, {}, ValidationError, "sfreq (the model's rate): expected 200 Hz, got 250 Hz"),
    "a model channel missing": (_missing_cz, {}, ChannelError, "missing Cz"),
    "pedal outside [0, 1]": (lambda r: _frames_changed(r, brake=2.0), {}, ValidationError, "expected brake in [0, 1]"),
    "t_sim going backwards": (lambda r: _frames_changed(r, t_sim=r.frames["t_sim"][::-1].to_numpy()), {},
                              ValidationError, "expected t_sim non-decreasing in frame order"),
    "duplicate frames": (lambda r: _frames_changed(r, frame=0), {}, ValidationError, "expected unique frame numbers"),
    # was fitted as a regular clock of period 0, then refused as triggers "at a fixed interval"
    "t_sim stopped": (lambda r: _frames_changed(r, t_sim=5.0), {}, AlignmentError,
                      "frames: expected t_sim increasing over the log, got 5 s in all"),
    # refused as any foreign log ("does the frame log belong to this recording?")
    "t_sim in milliseconds": (lambda r: _frames_changed(r, t_sim=r.frames["t_sim"] * 1e3), {}, AlignmentError,
                              "; expected t_sim in seconds, got a log of"),
    "zero batch size": (lambda r: r, {"batch_size": 0}, ValidationError, "batch_size: expected a positive integer"),
    # a bundle does not wait on a server, but 0 was taken without a word
    "zero server timeout": (lambda r: r, {"timeout_s": 0}, ValidationError, "timeout_s: expected a positive "
                                                                            "finite number"),
    # "no" is true to bool: bars were shown (align's use_pedal was checked)
    "progress as text": (lambda r: r, {"progress": "no"}, ValidationError,
                         "progress: expected True or False, got 'no'"),
    "model is a number": (lambda r: r, {"model": 3}, ValidationError,
                          "model: expected a ModelBundle, a bundle directory or an http(s) URL, got 3"),
}


def test_parallel_labeling_refuses_a_model_object(rel_bundle, labeled_recording, tmp_path):
    """Workers load the model by path or URL: a scorer object was taken for a path (a raw TypeError)."""
    from bci_brake.labeling import LocalScorer, label_dataset

    for model in (rel_bundle, LocalScorer(rel_bundle)):
        with pytest.raises(ValidationError, match=f"got a {type(model).__name__} object .save it, or use n_jobs=1"):
            label_dataset([labeled_recording], model, tmp_path / "l.parquet", n_jobs=2, progress=False)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("case", list(LABEL_CASES))
def test_label_frames_refuses_bad_input(rel_bundle, labeled_recording, case):
    make, kwargs, error, fragment = LABEL_CASES[case]
    kwargs = {"model": rel_bundle, **kwargs}
    with pytest.raises(error) as err:
        bb.label_frames(make(labeled_recording), **kwargs)
    assert fragment in str(err.value)
    assert isinstance(err.value, BciBrakeError)


def test_label_dataset_refuses_progress_as_text(rel_bundle, labeled_recording, tmp_path):
    from bci_brake.labeling import label_dataset

    with pytest.raises(ValidationError, match=re.escape("progress: expected True or False, got 'no'")):
        label_dataset([labeled_recording], rel_bundle, tmp_path / "l.parquet", n_jobs=1, progress="no")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("seconds", [-5.0, float("nan"), "120"])
def test_label_frames_refuses_bad_calibration_seconds_with_no_frame_scored(rel_bundle, labeled_recording, seconds):
    """A bad calibration_s was refused only when some frame of the recording was scored (here every frame lies
    after the EEG), so the same call passed or failed by the frame log."""
    fit = bb.align(labeled_recording)
    late = _frames_changed(labeled_recording, t_sim=labeled_recording.frames["t_sim"] + 1e4)
    assert set(bb.label_frames(late, rel_bundle, alignment=fit)["quality"]) == {"outside_recording"}
    expected = f"calibration_s: expected 0 (no calibration) or a positive finite number of seconds, got {seconds!r}"
    with pytest.raises(ValidationError, match=re.escape(expected)):
        bb.label_frames(late, rel_bundle, alignment=fit, calibration_s=seconds)


def test_label_frames_flags_a_flat_channel_as_artifact(rel_bundle, labeled_recording):
    good = bb.label_frames(labeled_recording, rel_bundle)
    raw = labeled_recording.raw.copy()
    raw._data[raw.ch_names.index("Pz"), 1000:1800] = 0.0  # 4 s of a disconnected electrode
    labels = bb.label_frames(dataclasses.replace(labeled_recording, raw=raw), rel_bundle)
    t_eeg = labels["t_eeg"].to_numpy()
    hit = (t_eeg >= 5.0 + 1.0) & (t_eeg < 9.0)  # windows (1 s) lying wholly in the flat stretch
    assert hit.any()
    assert set(labels["quality"][hit]) == {"artifact"}
    assert np.isfinite(labels["p_eeg"][hit]).all()  # reported, not dropped
    far = t_eeg > 12.0
    assert (labels["quality"][far] == good["quality"][far]).all()



def test_a_remote_scorer_refuses_calibration_seconds_as_a_bundle_does(synthetic_calibrated, synthetic_recordings):
    """An inf or NaN was a raw OverflowError/ValueError (a traceback from ``label --model URL --calibration-s
    inf``), a string was taken as a number, and too few seconds were refused with another message. Only the
    seconds read are checked, as in process."""
    import copy
    import types

    from bci_brake.labeling import RemoteScorer

    card = synthetic_calibrated.card
    remote = RemoteScorer.__new__(RemoteScorer)  # the card a server would hand out, without the server
    remote.url, remote.card, remote.model = "http://127.0.0.1:9/v1/models/cal", card, card.key
    remote.sfreq, remote.n_times, remote._calibration = card.sfreq, card.n_times, synthetic_calibrated.score_calibration
    data = synthetic_recordings[0].eeg_data(synthetic_calibrated.input_ch_names)
    for seconds in (float("inf"), float("nan"), -5.0, "60", 5.5):
        with pytest.raises(ValidationError) as remote_err:
            remote.calibrate(data, seconds)
        with pytest.raises(ValidationError) as local_err:
            copy.deepcopy(synthetic_calibrated).calibrate(data, seconds)
        assert str(remote_err.value) == str(local_err.value)
        assert str(remote_err.value).startswith("calibration_s: expected ")

    class Server:  # scores under the training drivers' statistics, as a server's are
        def score(self, X, sfreq, model):
            p = synthetic_calibrated.predict_proba(X)
            return types.SimpleNamespace(p_brake=p, model=model, quality=np.full(p.shape, "ok"))

    remote.client, remote.ch_names = Server(), card.input_ch_names
    later_nan = data.copy()
    later_nan[:, int(130 * card.sfreq)] = np.nan  # after the 120 s read: refused by neither, as in process
    state = remote.calibrate(later_nan, None)
    local = copy.deepcopy(synthetic_calibrated).calibrate(later_nan, None)
    assert state.center == pytest.approx(local.center, abs=1e-9) and state.scale == pytest.approx(local.scale)
