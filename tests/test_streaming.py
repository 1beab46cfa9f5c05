"""bci_brake.streaming: a stream scored in chunks equals the bundle on the same raw windows, whatever the chunking."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from bci_brake.detection import DetectionRule
from bci_brake.streaming import StreamScorer
from bci_brake.validation import SampleRangeError, ValidationError


@pytest.fixture(scope="module")
def stream(synthetic_recordings, synthetic_riemann):
    return synthetic_recordings[0].eeg_data(synthetic_riemann.ch_names)[:, :1500]


def _run(bundle, data, chunks, step):
    scorer = StreamScorer(bundle, step)
    out, pos = [], 0
    for n in chunks:
        out += scorer.score(*scorer.push(data[:, pos : pos + n]))
        pos += n
    return out


def test_chunked_stream_equals_score_of_the_cut_windows(synthetic_riemann, stream):
    bundle, step = synthetic_riemann, 10
    whole = _run(bundle, stream, [stream.shape[1]], step)
    rng = np.random.default_rng(0)
    sizes = rng.integers(1, 120, 200)
    sizes = sizes[np.cumsum(sizes) <= stream.shape[1]]
    pieces = _run(bundle, stream, [*sizes, stream.shape[1] - int(sizes.sum())], step)
    assert whole == pieces  # bit for bit, whatever the chunking
    ends = np.arange(bundle.n_times - 1, stream.shape[1], step)
    assert [s.sample for s in whole] == ends.tolist()
    X = np.stack([stream[:, e - bundle.n_times + 1 : e + 1] for e in ends])
    ref = bundle.score(X)
    np.testing.assert_array_equal([s.p_brake for s in whole], [bundle.score(x[None]).p_brake[0] for x in X])
    np.testing.assert_allclose([s.p_brake for s in whole], ref.p_brake, rtol=0, atol=1e-12)
    assert [s.quality for s in whole] == ref.quality.tolist()


def test_bad_chunks_are_refused_before_they_enter_the_buffer(synthetic_riemann, stream):
    scorer = StreamScorer(synthetic_riemann, 10)
    bad = stream[:, :50].copy()
    bad[3, 7] = np.nan
    with pytest.raises(ValidationError, match=r"chunk: expected finite values, got NaN/Inf \(first at channel 3, "
                                              r"sample 7\)$"):
        scorer.push(bad)
    with pytest.raises(ValidationError, match=r"chunk: expected shape \(60, n_samples\)"):
        scorer.push(stream[:59, :50])
    with pytest.raises(ValidationError, match=r"chunk: expected real numbers \(integers or floats\), got complex"):
        scorer.push(stream[:, :50] + 1j * stream[:, :50])  # its imaginary part was dropped with a warning only
    assert scorer.received == 0 and not scorer.buffer.any()
    scorer.push(stream[:, :50])  # the sample is counted from the stream's start, as a sample beyond 1 V is
    with pytest.raises(ValidationError, match=r"\(first at channel 3, sample 57\)$"):
        scorer.push(bad)
    with pytest.raises(ValidationError, match="step: expected a positive integer, got 0"):
        StreamScorer(synthetic_riemann, 0)


def test_a_calibration_phase_scores_the_rest_as_this_driver(synthetic_calibrated, synthetic_recordings):
    bundle, step = synthetic_calibrated, 10
    data = synthetic_recordings[1].eeg_data(bundle.ch_names)
    scorer = StreamScorer(bundle, step, calibration_s=60.0)
    assert scorer.calibration_n == 12000
    out, pos, calibrated = [], 0, 0
    for n in [333] * (data.shape[1] // 333):
        tail, starts, ends = scorer.push(data[:, pos : pos + n])
        pos += n
        if scorer.calibration_pending:
            scorer.calibrate()
            calibrated += 1
        out += scorer.score(tail, starts, ends)
    assert calibrated == 1 and scorer.driver == bundle.driver_state(data[:, :12000], seconds=60.0)
    # nothing inside the calibration span is scored; then the schedule goes on from the first grid end after it
    ends = np.arange(bundle.n_times - 1, pos, step)
    ends = ends[ends >= 12000]
    assert [s.sample for s in out] == ends.tolist()
    X = np.stack([data[:, e - bundle.n_times + 1 : e + 1] for e in ends[:40]])
    np.testing.assert_allclose([s.p_brake for s in out[:40]], bundle.predict_proba(X, driver=scorer.driver),
                               rtol=0, atol=1e-12)
    assert bundle.driver is None  # the shared bundle is never changed by a stream


def test_a_chunk_array_the_caller_reuses_does_not_change_the_calibration(synthetic_calibrated,
                                                                          synthetic_recordings):
    bundle = synthetic_calibrated
    data = synthetic_recordings[1].eeg_data(bundle.ch_names)
    scorer, buf = StreamScorer(bundle, 10, calibration_s=60.0), np.empty((data.shape[0], 400))
    for pos in range(0, 12000, 400):  # an acquisition loop filling one buffer
        buf[:] = data[:, pos : pos + 400]
        scorer.push(buf)
    scorer.calibrate()
    assert scorer.driver == bundle.driver_state(data[:, :12000], seconds=60.0)


def test_calibration_phase_is_bounded_and_ignored_without_a_score_calibration(synthetic_riemann,
                                                                             synthetic_calibrated):
    assert StreamScorer(synthetic_riemann, 10, calibration_s=120.0).calibration_n == 0
    with pytest.raises(ValidationError, match="calibration_s: expected 0 to 600"):
        StreamScorer(synthetic_calibrated, 10, calibration_s=601.0)
    with pytest.raises(ValidationError, match=r"calibration_s: expected at least 5.995 s .*\(100 scores every 0.05 s"):
        StreamScorer(synthetic_calibrated, 10, calibration_s=2.0)
    with pytest.raises(ValidationError, match=r"calibration_s: expected at least 5.995 s"):  # the card's step counts
        StreamScorer(synthetic_calibrated, 2, calibration_s=3.0)
    with pytest.raises(ValidationError, match=r"calibration_s: expected at least 5.995 s"):  # no sample: not 0
        StreamScorer(synthetic_calibrated, 10, calibration_s=0.001)
    assert StreamScorer(synthetic_calibrated, 10, calibration_s=0).calibration_n == 0


def _with_rule(bundle, threshold: float, **rule):
    """A copy of `bundle` whose card says another threshold and detection rule."""
    other = copy.copy(bundle)
    other.card = dataclasses.replace(bundle.card, threshold=threshold,
                                     threshold_rule={**bundle.card.threshold_rule, **rule})
    return other


@pytest.mark.parametrize("accumulator", [{"evidence_s": 0.2}, {"cusum_ref": 0.3}])
def test_stream_decisions_follow_the_cards_detection_rule(synthetic_riemann, stream, accumulator):
    plain = _run(synthetic_riemann, stream, [97] * (stream.shape[1] // 97), 10)
    p = np.array([s.p_brake for s in plain])
    threshold = float(np.quantile(p, 0.7))
    bundle = _with_rule(synthetic_riemann, threshold, **accumulator)
    out = _run(bundle, stream, [97] * (stream.shape[1] // 97), 10)
    assert [s.p_brake for s in out] == p.tolist()  # the rule changes decisions, never scores
    expected = DetectionRule.from_threshold_rule(bundle.card.threshold_rule).evidence(p, 0.05) >= threshold
    np.testing.assert_array_equal([s.i_eeg for s in out], expected)
    assert (expected != (p >= threshold)).any()  # the accumulated evidence is not the single window's p


def test_a_cusum_card_is_streamed_only_at_the_step_it_was_fitted_at(synthetic_riemann):
    bundle = _with_rule(synthetic_riemann, 0.5, cusum_ref=0.3)
    with pytest.raises(ValidationError, match=r"step_s: expected scores every 50 ms, the step the model's CUSUM"):
        StreamScorer(bundle, 7)
    assert StreamScorer(_with_rule(synthetic_riemann, 0.5, evidence_s=0.2), 7).step == 7


def test_an_electrode_pop_does_not_end_a_stream(synthetic_riemann, stream):
    data = stream.copy()
    data[7, 600:] += 30e-3  # a lasting 30 mV offset step from sample 600: a few windows swing across it
    out = _run(synthetic_riemann, data, [50] * (data.shape[1] // 50), 10)
    assert len(out) == len(np.arange(synthetic_riemann.n_times - 1, data.shape[1] - data.shape[1] % 50, 10))
    across = [s for s in out if s.sample - synthetic_riemann.n_times + 1 < 600 <= s.sample]
    assert across and all(s.quality == "artifact" for s in across)
    with pytest.raises(ValidationError, match="chunk: expected volts"):
        _run(synthetic_riemann, stream * 1e6, [stream.shape[1]], 10)


def test_an_out_of_range_sample_is_named_by_its_place_in_the_stream(synthetic_riemann, stream):
    data = stream[:, :400].copy()
    data[3, 390] = 5.0  # first scored in the window ending at 399, as its sample 190
    with pytest.raises(SampleRangeError, match=r"got 5 V at channel 3, sample 390$") as info:
        _run(synthetic_riemann, data, [100] * 4, 10)
    assert info.value.index == (3, 390)
