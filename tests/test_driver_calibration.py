"""New-driver calibration: robust driver statistics, calibrated probabilities, a threshold that travels."""

import numpy as np
import pytest

from bci_brake.detection import Cusum, DetectionRule, alarm_times
from bci_brake.driver_calibration import (
    DriverState,
    ScoreCalibration,
    Trace,
    expected_calibration_error,
    fit_score_calibration,
    logit,
    normal_stretches,
    reliability_curve,
)
from bci_brake.training.thresholds import trace_far_per_min
from bci_brake.validation import ConfigError, ValidationError

STEP = 0.05


def _drive(rng, subject, center, scale, minutes=10.0, d=2.5, every_s=30.0):
    """A trace whose raw logits are N(center, scale) in normal driving and shifted by d*scale during the
    0.7 s of intention after each emergency (every `every_s` s)."""
    t = np.arange(int(minutes * 60 / STEP)) * STEP
    intention = np.zeros(t.size, bool)
    for s in np.arange(every_s / 2, t[-1] - 1, every_s):
        intention[(t >= s) & (t <= s + 0.7)] = True
    z = rng.standard_normal(t.size) + d * intention
    p_raw = 1 / (1 + np.exp(-(center + scale * z)))
    normal = np.ones(t.size, bool)
    for s in np.flatnonzero(np.diff(intention.astype(int)) == 1):
        normal[max(0, s - 60) : s + 75] = False  # 3 s around each emergency is not normal driving
    return Trace(subject, t, p_raw, intention, normal)


def test_driver_statistics_ignore_the_few_emergencies():
    rng = np.random.default_rng(0)
    tr = _drive(rng, "01", center=-1.5, scale=0.8, minutes=2.0)
    s = DriverState.from_scores(tr.p_raw, STEP)
    assert s.center == pytest.approx(-1.5, abs=0.1) and s.scale == pytest.approx(0.8, rel=0.1)
    assert s.seconds == pytest.approx(120.0) and s.seconds == s.n_scores * STEP  # their count times the step
    with pytest.raises(ValidationError, match="expected at least 100 scores"):
        DriverState.from_scores(tr.p_raw[:50], STEP)


def test_calibrated_probabilities_hold_the_base_rate_and_the_threshold_travels_to_a_new_driver():
    rng = np.random.default_rng(1)
    train = [_drive(rng, f"0{i}", center=c, scale=s) for i, (c, s) in enumerate([(-2, 1), (0, 0.5), (1, 2)])]
    rule = DetectionRule()
    cal = fit_score_calibration(train, far_per_min=1.0, rule=rule)
    assert cal.n_drivers == 3 and cal.slope > 0 and cal.carries_evidence
    assert cal.mean_p == pytest.approx(cal.intention_rate, rel=0.05)
    assert cal.ece < 0.02 and cal.far_per_min <= 1.0

    # a new driver sits far from every training driver: the raw scores' threshold would not hold, its own
    # statistics from the first 120 s (unlabelled) make it hold
    new = _drive(rng, "09", center=3.0, scale=1.5)
    calib = new.t < 120
    state = DriverState.from_scores(new.p_raw[calib], STEP)
    p_new = cal.probability(new.p_raw[~calib], state)
    normal, intention = new.normal[~calib], new.intention[~calib]
    runs = np.split(p_new, np.flatnonzero(np.diff(normal.astype(int))) + 1)
    flags = np.split(normal, np.flatnonzero(np.diff(normal.astype(int))) + 1)
    far = trace_far_per_min([r for r, f in zip(runs, flags) if f[0]], cal.threshold, STEP, rule)
    assert far < 2.0
    p_default = cal.probability(new.p_raw[~calib])  # the training drivers' statistics
    assert p_default[normal].mean() > 5 * p_new[normal].mean()
    assert p_new.mean() == pytest.approx(intention.mean(), rel=0.5)
    assert expected_calibration_error(intention, p_new) < 0.05
    # the inverse recovers the raw scores (what a remote labeler re-maps)
    np.testing.assert_allclose(cal.raw_logit(p_new, state), logit(new.p_raw[~calib]), atol=1e-6)
    assert ScoreCalibration.from_dict(cal.to_dict()) == cal


def test_scores_without_evidence_calibrate_to_the_base_rate_and_say_so():
    rng = np.random.default_rng(2)
    train = [_drive(rng, f"0{i}", center=c, scale=1.0, d=-2.5) for i, c in enumerate([-2, 0, 1])]  # reversed
    cal = fit_score_calibration(train, far_per_min=1.0)
    assert not cal.carries_evidence
    p = cal.probability(train[0].p_raw)
    assert p.max() - p.min() < 0.01 and p.mean() == pytest.approx(cal.intention_rate, rel=0.1)


def test_training_drivers_statistics_come_from_the_span_a_new_driver_gives():
    from bci_brake.driver_calibration import driver_states

    rng = np.random.default_rng(4)
    tr = _drive(rng, "01", center=-1.0, scale=1.0, minutes=4.0)
    tr = Trace(tr.subject, tr.t + 0.995, tr.p_raw, tr.intention, tr.normal)  # the first window ends at 0.995 s
    state = driver_states([tr], calibration_s=120.0, step_s=STEP)["01"]
    # what ModelBundle.driver_state reads of a new driver: the windows ending in its first 120 s of EEG
    assert state == DriverState.from_scores(tr.p_raw[tr.t < 120.0], STEP)


def test_a_driver_whose_first_trace_is_too_short_is_left_out_not_read_from_a_later_one():
    from bci_brake.driver_calibration import driver_states

    rng = np.random.default_rng(3)
    short, long = _drive(rng, "01", -1.0, 1.0, minutes=1.0), _drive(rng, "01", -1.0, 1.0, minutes=6.0)
    others = [_drive(rng, s, c, 1.0, minutes=6.0) for s, c in (("02", 0.0), ("03", 1.0))]
    assert sorted(driver_states([short, long, *others], calibration_s=120.0, step_s=STEP)) == ["02", "03"]
    # the later trace's first 120 s gave its statistics and were then fitted on too; the short trace, of which
    # nothing was left after those seconds, ended the fit with an IndexError
    cal = fit_score_calibration([short, long, *others], far_per_min=1.0, calibration_s=120.0)
    assert cal == fit_score_calibration(others, far_per_min=1.0, calibration_s=120.0) and cal.n_drivers == 2


def test_a_later_drive_shorter_than_one_window_adds_nothing_to_the_fit():
    rng = np.random.default_rng(5)
    drives = [_drive(rng, s, c, 1.0, minutes=6.0) for s, c in (("01", -1.0), ("02", 0.0), ("03", 1.0))]
    empty = Trace("01", np.empty(0), np.empty(0), np.empty(0, bool), np.empty(0, bool))  # no window fits in it
    assert normal_stretches(empty.p_raw, empty.normal) == []
    # it ended the fit with an IndexError
    assert fit_score_calibration([*drives, empty], far_per_min=1.0) == fit_score_calibration(drives, far_per_min=1.0)


def test_fit_refuses_traces_too_short_for_statistics():
    rng = np.random.default_rng(2)
    short = _drive(rng, "01", 0, 1, minutes=1.5)
    with pytest.raises(ValidationError, match="longer than calibration_s"):
        fit_score_calibration([short], far_per_min=1.0)


def test_reliability_curve_and_ece():
    rng = np.random.default_rng(3)
    p = rng.uniform(size=20000)
    y = rng.uniform(size=p.size) < p  # perfectly calibrated
    assert expected_calibration_error(y, p) < 0.02
    assert expected_calibration_error(y, np.clip(p + 0.2, 0, 1)) > 0.1
    curve = reliability_curve(y, p, n_bins=5)
    assert len(curve["p_mean"]) == 5 and sum(curve["n"]) == p.size
    np.testing.assert_allclose(curve["y_rate"], curve["p_mean"], atol=0.03)


def test_evidence_is_a_causal_running_mean_and_alarms_follow_it():
    rule = DetectionRule(evidence_s=0.15)  # three steps
    p = np.array([0.0, 0.9, 0.0, 0.9, 0.9, 0.9, 0.0, 0.0])
    np.testing.assert_allclose(rule.evidence(p, STEP), [0, 0.45, 0.3, 0.6, 0.6, 0.9, 0.6, 0.3])
    t = np.arange(p.size) * STEP
    np.testing.assert_allclose(alarm_times(t, p, 0.85, rule), [t[5]])  # the lone spike at t[1] is no alarm
    np.testing.assert_allclose(alarm_times(t, p, 0.85), [t[1]])  # first crossing fires on it
    assert DetectionRule.from_threshold_rule({"k_consecutive": 2, "evidence_s": 0.1}) == DetectionRule(
        k_consecutive=2, evidence_s=0.1)


def test_the_shared_logit_is_finite_on_float32_and_unchanged_on_float64():
    from bci_brake import log_odds

    p = np.random.default_rng(0).random(1000) ** 4
    p[:2] = 0.0, 1.0
    clipped = np.clip(p, 1e-9, 1 - 1e-9)
    np.testing.assert_array_equal(log_odds.logit(p, 1e-9), np.log(clipped) - np.log1p(-clipped))  # the same bits
    assert type(log_odds.logit(0.5, 1e-9)) is np.float64
    # in float32, 1 - 1e-9 rounds to 1: clipped there the log-odds of 1 were inf
    z = log_odds.logit(p.astype(np.float32), 1e-9)
    assert z.dtype == np.float32 and np.isfinite(z).all()
    np.testing.assert_allclose(z, log_odds.logit(p.astype(np.float32).astype(np.float64), 1e-9), rtol=1e-6)
    # a CUSUM fed float32 scores of 1 lets go once they fall (an inf sum stayed latched)
    e = Cusum(0.02).scores(np.r_[np.ones(3), np.zeros(20)].astype(np.float32))
    assert np.isfinite(e).all() and (e[:3] > 0.99).all() and (e[-10:] == 0).all()


def test_cusum_accumulates_log_odds_above_its_reference_like_pages_recursion():
    rng = np.random.default_rng(3)
    p = rng.random(3000) ** 4
    ref = 0.2
    lo = np.log(ref / (1 - ref))
    s, expected = 0.0, []
    for x in np.log(p / (1 - p)) - lo:  # Page's recursion, written out
        s = max(0.0, s + x)
        expected.append(1 / (1 + np.exp(-(lo + s))) if s > 0 else None)
    rule = DetectionRule(cusum_ref=ref)
    e = rule.evidence(p, STEP)
    np.testing.assert_allclose(e, [p[i] if v is None else v for i, v in enumerate(expected)], rtol=1e-9)
    assert np.all(e >= p - 1e-12)  # accumulated evidence never scores below the step itself
    live = Cusum(ref)
    np.testing.assert_array_equal([live.update(x) for x in p], e)  # one step at a time: the same numbers
    # one step above the reference scores its own p; two in a row score more than either
    np.testing.assert_allclose(rule.evidence([0.01, 0.5, 0.01], STEP), [0.01, 0.5, 0.01])
    two = rule.evidence([0.01, 0.5, 0.5], STEP)
    assert two[2] > 0.5
    np.testing.assert_allclose(two[2], 1 / (1 + np.exp(-(lo + 2 * (0 - lo)))))
    t = np.arange(3) * STEP
    np.testing.assert_allclose(alarm_times(t, np.array([0.01, 0.5, 0.5]), 0.6, rule), [t[2]])
    assert DetectionRule.from_threshold_rule({"cusum_ref": 0.1}) == DetectionRule(cusum_ref=0.1)
    # a CUSUM adds one increment per step: its threshold holds only at the step it was fitted at
    rule.check_step(0.0502, 0.05)
    with pytest.raises(ValidationError, match=r"frames: expected scores every 50 ms, the step the model's CUSUM "
                                              r"\(cusum_ref 0.02\) was fitted at, got 16.67 ms"):
        DetectionRule(cusum_ref=0.02).check_step(1 / 60, 0.05, name="frames")
    DetectionRule(cusum_ref=0.02).check_step(12 / 250, 0.05, sfreq=250.0)  # 50 ms is 12 samples at 250 Hz either way
    with pytest.raises(ValidationError, match="step: expected scores every 48 ms, .* got 52 ms"):  # 50 ms as cut
        DetectionRule(cusum_ref=0.02).check_step(13 / 250, 0.05, sfreq=250.0)
    DetectionRule(evidence_s=0.3).check_step(1 / 60, 0.05)  # a running mean spans seconds: any step
    with pytest.raises(ConfigError, match="evidence_s and cusum_ref: expected at most one accumulator"):
        DetectionRule(evidence_s=0.1, cusum_ref=0.1)


def test_bundle_calibrates_to_a_driver_and_stays_one_door(synthetic_calibrated, synthetic_windowset):
    import bci_brake as bb
    from bci_brake.driver_calibration import Drive
    from tests.helpers import make_recording

    model = synthetic_calibrated
    cal = model.score_calibration
    assert cal is not None and cal.n_drivers == 3 and cal.calibration_s == 60.0
    assert model.card.threshold == cal.threshold and "calibrated per driver" in \
        model.card.metrics["threshold_far_measured_on"]
    new = Drive.from_recording(make_recording(duration_s=150, seed=11, subject="04", erp_uv=8.0), model.ch_names)
    ends = new.ends(model.n_times, STEP)[-400:]
    before = model.predict_proba_continuous(new.eeg, ends)
    state = model.driver_state(new.eeg)
    assert model.driver is None  # driver_state leaves the bundle as it is
    assert model.calibrate(new.eeg) == state and model.driver == state
    assert state.seconds == pytest.approx(60.0 - (model.n_times - 1) / 200, abs=0.06)
    # seconds other than the card's are used as given, in both doors
    longer = model.driver_state(new.eeg, seconds=100.0)
    assert longer.seconds == pytest.approx(100.0 - (model.n_times - 1) / 200, abs=0.06)
    assert model.calibrate(new.eeg, seconds=100.0) == longer
    with pytest.raises(ValidationError, match=r"calibration_s: expected at least 5.995 s .*100 scores every 0.05 s "
                                              r"after its first 1 s window\), got 5"):
        model.driver_state(new.eeg, seconds=5.0)
    model.calibrate(new.eeg)
    after = model.predict_proba_continuous(new.eeg, ends)
    assert not np.allclose(before, after)
    # every door gives the calibrated numbers
    X = np.stack([new.eeg[:, e - model.n_times + 1 : e + 1] for e in ends[:50]])
    np.testing.assert_allclose(model.predict_proba(X), after[:50], atol=1e-9)
    np.testing.assert_allclose(model.score_continuous(new.eeg, ends).p_brake, after, atol=1e-9)
    model.driver = None
    np.testing.assert_allclose(model.predict_proba(X, driver=state), after[:50], atol=1e-9)
    np.testing.assert_allclose(model.score(X).p_brake, before[:50], atol=1e-9)
    # without drives there is nothing to calibrate, and the card says why
    plain = bb.train(synthetic_windowset, pipeline="lda-haufe", progress=False)
    assert plain.score_calibration is None and plain.calibrate(new.eeg) is None
    assert plain.card.driver_calibration_missing == "trained without continuous recordings"


def test_calibration_reads_only_its_seconds_of_the_drive(synthetic_calibrated):
    """A NaN stretch after the calibration seconds refused the calibration: the whole drive was checked."""
    import copy

    from bci_brake.driver_calibration import Drive
    from tests.helpers import make_recording

    model = copy.deepcopy(synthetic_calibrated)
    new = Drive.from_recording(make_recording(duration_s=150, seed=11, subject="04", erp_uv=8.0), model.ch_names)
    state = model.driver_state(new.eeg)
    gappy = new.eeg.copy()
    gappy[:, 90 * 200 : 95 * 200] = np.nan  # a dropout written as NaN, 30 s after the 60 s span
    assert model.driver_state(gappy) == state and model.calibrate(gappy) == state
    gappy[:, 30 * 200] = np.nan  # inside the span it is refused, naming its sample
    with pytest.raises(ValidationError, match="expected finite values, got NaN/Inf .*sample 6000"):
        model.calibrate(gappy)


def test_without_a_calibration_the_threshold_is_measured_on_the_drives_normal_driving(synthetic_recordings):
    import bci_brake as bb
    from bci_brake.driver_calibration import Drive
    from tests.helpers import make_recording

    recs = [*synthetic_recordings, make_recording(duration_s=150, seed=7, subject="03", erp_uv=8.0)]
    ws = bb.extract_windows(recs, bb.WindowSpec())
    drives = [Drive.from_recording(r, ws.ch_names) for r in recs]
    model = bb.train(ws, pipeline="lda-haufe", progress=False, drives=drives, calibration_s=1000.0)  # too long
    assert model.score_calibration is None and "longer than calibration_s" in model.card.driver_calibration_missing
    far = model.card.metrics
    assert far["threshold_far_measured_on"].startswith("out-of-fold traces of")
    assert far["threshold_far_per_min"] <= 1.0 + 1e-9 and np.isfinite(model.card.threshold)


def test_tied_scores_share_a_calibration_bin_whatever_their_order():
    from bci_brake.driver_calibration import expected_calibration_error, reliability_curve

    p = np.full(1000, 0.05)  # a model without evidence: p is the base rate everywhere
    y = np.zeros(1000)
    y[:50] = 1  # the intention instants come first in time
    assert expected_calibration_error(y, p) == pytest.approx(0.0, abs=1e-12)
    assert reliability_curve(y, p) == {"p_mean": [pytest.approx(0.05)], "y_rate": [0.05], "n": [1000]}
    rng = np.random.default_rng(0)
    q = rng.random(1003)  # without ties: ten bins of equal count, as always
    z = (rng.random(1003) < q).astype(float)
    bins = np.array_split(np.argsort(q), 10)
    assert expected_calibration_error(z, q) == pytest.approx(sum(b.size * abs(z[b].mean() - q[b].mean())
                                                                 for b in bins) / q.size, rel=1e-12)


def test_driver_statistics_of_a_model_sure_of_most_of_the_span():
    from bci_brake.driver_calibration import DriverState
    from bci_brake.validation import ValidationError

    rng = np.random.default_rng(0)
    sure = rng.random(2400) < 0.6  # 60 % of the span scores below the logit clip: their logits tie
    p = np.where(sure, 1e-14, 1 / (1 + np.exp(-rng.normal(-20, 3, 2400))))
    state = DriverState.from_scores(p, 0.05)
    assert state.scale > 1.0  # the spread of all the scores, not the 1e-6 floor of a zero MAD
    with pytest.raises(ValidationError, match="calibration: expected scores that vary over the span, got 2400 equal"):
        DriverState.from_scores(np.full(2400, 0.3), 0.05)
    with pytest.raises(ValidationError, match="calibration: expected finite scores, got 1 NaN/Inf of 2400"):
        DriverState.from_scores(np.r_[np.full(2399, 0.1), np.nan], 0.05)


def test_a_running_mean_live_equals_it_offline_to_the_last_bit():
    from bci_brake.detection import RunningMean

    p = np.random.default_rng(0).random(5000) ** 3  # fitted thresholds sit one float step above an evidence value
    for n in (1, 2, 20):
        live = RunningMean(n)
        np.testing.assert_array_equal([live.update(x) for x in p], RunningMean(n).scores(p))


def test_a_running_mean_spans_the_same_scores_at_a_step_measured_from_float_instants():
    """The median step of ``ends / sfreq`` is off by ulps from ``step / sfreq``: at a half-integer ratio ``round``
    gave 3 scores on one and 2 on the other, so a threshold fitted and evaluated over 3 was deployed over 2."""
    from bci_brake.detection import evidence_steps, median_step_s

    measured = median_step_s(np.arange(199, 30000, 10) / 200.0, 0.05)
    assert measured != 0.05
    for evidence_s, n in ((0.125, 3), (0.075, 2), (0.15, 3), (0.3, 6), (0.01, 1), (0.0, 1)):
        rule = DetectionRule(evidence_s=evidence_s)
        assert rule.accumulator(0.05).n == rule.accumulator(measured).n == evidence_steps(evidence_s, 0.05) == n
    ends = np.arange(199, 30000, 10)
    p = np.random.default_rng(3).random(ends.size) ** 4
    rule = DetectionRule(evidence_s=0.125)
    live = rule.accumulator(10 / 200.0)
    stepwise = np.array([live.update(x) for x in p])
    np.testing.assert_allclose(rule.accumulator(measured).scores(p), stepwise, rtol=0, atol=1e-12)


def test_a_calibration_span_one_sample_short_is_refused_naming_the_samples():
    """At 2048 Hz a drive one sample short of 120 s reads as 120 s in %g: the samples say what is missing."""
    from bci_brake.driver_calibration import check_calibration_span

    check_calibration_span(245760, 120.0, 2048.0)  # exactly the span
    with pytest.raises(ValidationError, match=r"^rec: expected at least the 120 s \(245760 samples\) a driver is "
                                              r"calibrated from, got 120 s \(245759 samples\); calibrate on fewer"):
        check_calibration_span(245759, 120.0, 2048.0, "rec")
