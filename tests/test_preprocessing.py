"""Causal preprocessing: the matrix form, the filter-once path and the stream all equal scipy's sosfilt."""

import numpy as np
import pytest
from scipy import signal

from bci_brake.preprocessing import Preprocessor, window_quality
from bci_brake.validation import ConfigError, ValidationError


def _reference(pre: Preprocessor, X: np.ndarray) -> np.ndarray:
    """Straightforward per-window reference: CAR, sosfilt from the steady state, decimate, baseline."""
    Xc = X - X.mean(axis=1, keepdims=True) if pre.reference == "average" else X
    zi = pre.zi_[:, None, None, :] * Xc[np.newaxis, :, :, :1]
    Y, _ = signal.sosfilt(pre.sos_, Xc, axis=-1, zi=zi)
    keep = np.arange(X.shape[-1] - 1, -1, -pre.q_)[: pre.n_out_ + pre.n_baseline_][::-1]
    Yd = Y[..., keep]
    if pre.n_baseline_:
        Yd = Yd[..., pre.n_baseline_ :] - Yd[..., : pre.n_baseline_].mean(-1, keepdims=True)
    return Yd


@pytest.fixture(scope="module")
def recording_data():
    rng = np.random.default_rng(0)
    # random walk (slow drift) + DC offset, the case a short-context high-pass must survive
    return np.cumsum(rng.normal(size=(8, 200 * 30)), axis=1) * 1e-6 + 2e-3


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"l_freq": None, "h_freq": 30.0, "baseline_s": None},
        {"l_freq": 1.0, "h_freq": None, "model_sfreq": 50.0},
        {"reference": None, "model_sfreq": 200.0},
        {"sfreq": 250.0, "model_sfreq": 100.0},
    ],
)
def test_transform_equals_sosfilt_reference(kwargs, recording_data):
    pre = Preprocessor(**kwargs).fit()
    n_times = 200
    X = np.stack([recording_data[:, s : s + n_times] for s in range(0, 3000, 97)])
    ref = _reference(pre, X)
    out = pre.transform(X)
    assert out.shape == (X.shape[0], X.shape[1], pre.n_out_)
    # float64 rounding relative to the input's magnitude (a 2 mV DC offset here)
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12 * np.abs(X).max())


def test_decimation_rate_and_lengths():
    pre = Preprocessor(sfreq=250.0, model_sfreq=100.0, window_s=0.6).fit()
    assert pre.q_ == 3 and pre.model_sfreq_ == pytest.approx(250 / 3)
    assert pre.n_out_ == round(0.6 * 250 / 3)
    assert Preprocessor(sfreq=200.0).fit().model_sfreq_ == 100.0


def test_dc_offset_causes_no_transient():
    pre = Preprocessor().fit()
    X = np.full((1, 4, 200), 5e-3)
    X[0, 1] = -3e-3
    assert np.abs(pre.transform(X)).max() < 1e-15


def test_causal_future_samples_do_not_matter(recording_data):
    """Changing samples after the scored instant cannot change a window's output (the window ends there)."""
    pre = Preprocessor().fit()
    ends = np.array([999, 1499])
    a = pre.transform_continuous(recording_data, ends, 200)
    changed = recording_data.copy()
    changed[:, 1500:] += 1e-3
    b = pre.transform_continuous(changed, ends, 200)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("chunk", [1, 7, 4096])
def test_filter_once_path_equals_per_window(recording_data, chunk):
    pre = Preprocessor().fit()
    n_times = 200
    ends = np.arange(n_times - 1, recording_data.shape[1], 10)
    ends = np.sort(np.concatenate([ends, ends[3:6]]))  # repeated instants too
    X = np.stack([recording_data[:, e - n_times + 1 : e + 1] for e in ends])
    per_window = pre.transform(X)
    once = np.concatenate(list(pre.iter_transform_continuous(recording_data, ends, n_times, chunk=chunk)))
    # stated tolerance: 1e-9 of the signal's peak (observed ~1e-12, float64 rounding only)
    np.testing.assert_allclose(once, per_window, rtol=0, atol=1e-9 * np.abs(per_window).max())


def test_continuous_refuses_windows_outside(recording_data):
    pre = Preprocessor().fit()
    with pytest.raises(ValidationError, match="inside the recording"):
        pre.transform_continuous(recording_data, np.array([10]), 200)
    with pytest.raises(ValidationError, match="non-decreasing"):
        pre.transform_continuous(recording_data, np.array([900, 500]), 200)
    # wrapped around in int64 (a uint64 end to a negative index, int64's minimum minus n_times to a large one):
    # numpy's IndexError
    for ends, shown in ((np.array([2**63 + 5], dtype=np.uint64), "9223372036854775813"),
                        (np.array([-(2**63)]), "-9223372036854775808")):
        with pytest.raises(ValidationError, match=rf"ends: expected windows inside the recording \(ends 199\.\.5999\), "
                                                  rf"got {shown}\.\.{shown}"):
            pre.transform_continuous(recording_data, ends, 200)


@pytest.mark.parametrize("pre", [None, "average", {"sfreq": 200.0}])
def test_continuous_windows_refuse_what_is_no_preprocessor(recording_data, pre):
    from bci_brake.preprocessing import ContinuousWindows

    # was an AttributeError of pre.fit
    with pytest.raises(ValidationError, match=f"^pre: expected a Preprocessor, got {type(pre).__name__}$"):
        ContinuousWindows(pre, recording_data, np.array([199, 500]), 200)


def test_stream_equals_batch_for_any_chunking(recording_data):
    pre = Preprocessor().fit()
    batch = pre.filter_continuous(recording_data)
    rng = np.random.default_rng(1)
    for _ in range(3):
        stream, parts, i = pre.stream(), [], 0
        while i < recording_data.shape[1]:
            n = int(rng.integers(1, 60))
            parts.append(stream.push(recording_data[:, i : i + n]))
            i += n
        np.testing.assert_array_equal(np.concatenate(parts, axis=1), batch)
    # one-sample chunks, and chunks stored in Fortran order: NumPy's channel sum for the average reference ran in
    # another order (1e-18 V apart)
    stream = pre.stream()
    parts = [stream.push(recording_data[:, i : i + 1]) for i in range(300)]
    parts += [stream.push(np.asfortranarray(recording_data[:, i : i + 7])) for i in range(300, 650, 7)]
    np.testing.assert_array_equal(np.concatenate(parts, axis=1), pre.filter_continuous(recording_data[:, :650]))


def test_a_stream_refuses_chunks_that_would_spoil_its_state(recording_data):
    from bci_brake.validation import ValidationError

    stream = Preprocessor().fit().stream()
    stream.push(recording_data[:, :50])
    with pytest.raises(ValidationError, match="chunk: expected 8 channels like the first chunk, got 7"):
        stream.push(recording_data[:7, 50:100])
    bad = recording_data[:, 50:100].copy()
    bad[3, 7] = np.nan
    with pytest.raises(ValidationError, match="chunk: expected finite values"):
        stream.push(bad)
    assert np.isfinite(stream.push(recording_data[:, 50:100])).all()  # the state was not touched


def test_no_window_ends_give_no_windows(recording_data):
    pre = Preprocessor().fit()
    out = pre.transform_continuous(recording_data, np.zeros(0, dtype=np.int64), 200)
    assert out.shape == (0, recording_data.shape[0], pre.n_out_)
    from bci_brake.preprocessing import continuous_quality

    # and no quality flags (min() of no ends was a ValueError)
    assert continuous_quality(out, recording_data, np.zeros(0, dtype=np.int64), 200).shape == (0,)


def test_stream_matches_scipy_continuous(recording_data):
    pre = Preprocessor(reference=None).fit()
    zi = pre.zi_[:, None, :] * recording_data[np.newaxis, :, :1]
    ref, _ = signal.sosfilt(pre.sos_, recording_data, axis=-1, zi=zi)
    np.testing.assert_allclose(pre.filter_continuous(recording_data), ref[:, :: pre.q_], atol=1e-14 * 2e-3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"l_freq": 20.0, "h_freq": 10.0}, "l_freq"),
        ({"h_freq": 150.0}, "h_freq"),
        ({"reference": "mastoids"}, "reference"),
        ({"sfreq": -1}, "sfreq"),
        ({"window_s": 0}, "window_s"),
    ],
)
def test_bad_configuration(kwargs, match):
    with pytest.raises((ConfigError, ValidationError), match=match):
        Preprocessor(**kwargs).fit()


def test_too_short_windows_refused():
    pre = Preprocessor().fit()
    with pytest.raises(ValidationError, match="at least"):
        pre.transform(np.zeros((1, 4, 50)))
    # the operator itself: 130 samples took the first baseline samples from the window's end (negative indices)
    for n_times in (50, 130, 138):
        with pytest.raises(ValidationError, match=f"n_times: expected at least 139, got {n_times}"):
            pre.linear_operator(n_times)
    assert pre.linear_operator(139).shape == (139, pre.n_out_)


def test_window_quality_flags_artifacts_and_flat_channels():
    rng = np.random.default_rng(0)
    raw = rng.normal(size=(3, 4, 200)) * 10e-6
    raw[1, 2] = 1e-3  # flat (constant) channel
    pre = Preprocessor().fit()
    Xp = pre.transform(raw)
    Xp[2, 0, 10] += 500e-6  # a spike beyond the peak-to-peak limit
    assert window_quality(Xp, raw).tolist() == ["ok", "artifact", "artifact"]
    raw32 = raw.astype(np.float32)
    raw32[0, 1] = np.float32(0.4)  # flat at a 0.4 V DC level: a float32 std rounds to 6e-8, above the limit
    assert window_quality(Xp, raw32).tolist() == ["artifact", "artifact", "artifact"]


def test_sklearn_conventions():
    pre = Preprocessor(l_freq=1.0)
    assert pre.get_params()["l_freq"] == 1.0
    assert pre.fit() is pre
    assert pre.describe()["model_sfreq"] == 100.0


def test_rolling_std_matches_numpy():
    from bci_brake.preprocessing import rolling_std

    rng = np.random.default_rng(3)
    data = rng.normal(0, 20e-6, (5, 4000)) + 0.01  # a 10 mV DC offset must not cost precision
    ends = np.arange(199, 4000, 13)
    windows = np.lib.stride_tricks.sliding_window_view(data, 200, axis=1)[:, ends - 199]
    np.testing.assert_allclose(rolling_std(data, ends, 200), windows.std(axis=-1), rtol=1e-7)


def test_continuous_quality_equals_window_quality():
    from bci_brake.preprocessing import continuous_quality

    rng = np.random.default_rng(4)
    data = rng.normal(0, 10e-6, (4, 3000))
    data[2, 1000:1400] = 0.0  # a channel that goes flat
    data[1, 2000] += 1e-3  # a spike
    ends = np.arange(199, 3000, 50)
    X = np.ascontiguousarray(np.lib.stride_tricks.sliding_window_view(data, 200, axis=1)[:, ends - 199]
                             .transpose(1, 0, 2))  # fmt: skip
    Xp = X - X.mean(axis=-1, keepdims=True)
    expected = window_quality(Xp, X)
    assert {"ok", "artifact"} <= set(expected)
    np.testing.assert_array_equal(continuous_quality(Xp, data, ends, 200), expected)


def test_a_channel_at_an_amplifier_rail_is_flat_in_continuous_quality_too():
    from bci_brake.preprocessing import continuous_quality, rolling_std

    rng = np.random.default_rng(5)
    data = rng.normal(0, 10e-6, (2, 6000)) + 5e-3
    data[1, 3077:4077] = 0.4  # saturated: the running sums read tens of nV in some of its flat windows
    ends = np.arange(199, 6000, 10)
    X = np.ascontiguousarray(np.lib.stride_tricks.sliding_window_view(data, 200, axis=1)[:, ends - 199]
                             .transpose(1, 0, 2))  # fmt: skip
    Xp = X - X.mean(axis=-1, keepdims=True)
    expected = window_quality(Xp, X)
    assert (expected == "artifact").sum() == 120  # 80 flat, 40 holding an edge of the stretch
    for lo in range(0, ends.size, 256):  # the chunks ModelBundle.iter_score_continuous judges
        part = slice(lo, lo + 256)
        np.testing.assert_array_equal(continuous_quality(Xp[part], data, ends[part], 200), expected[part])
    np.testing.assert_allclose(rolling_std(data, ends, 200), X.std(axis=-1).T, rtol=1e-7, atol=1e-12)


def test_an_emg_model_on_a_recording_shorter_than_a_window_scores_nothing():
    from bci_brake.aux_preprocessing import EMGEnvelope, InputPreprocessor

    eeg = Preprocessor(sfreq=200.0, window_s=0.6).fit()
    aux = EMGEnvelope(sfreq=200.0, window_s=0.6, model_sfreq=eeg.model_sfreq).fit()
    data = np.random.default_rng(0).normal(size=(3, 150)) * 1e-5  # 0.75 s: no whole 1 s window
    for n_eeg in (2, 0):  # EEG + EMG, EMG alone: as the EEG-only path, no windows instead of a numpy error
        assert len(InputPreprocessor(eeg, aux, n_eeg).continuous(data[-1 - n_eeg :], np.empty(0, int), 200)) == 0
