"""Offline metrics against sklearn, and online metrics on hand-made score traces with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import balanced_accuracy_score, roc_auc_score

from bci_brake.evaluation.metrics import (
    DetectionRule,
    alarm_times,
    auc_over_time,
    balanced_accuracy,
    lead_summary,
    online_metrics,
    roc_auc,
    scores_at,
    shifted_aucs,
)
from bci_brake.validation import ConfigError, ValidationError

STEP = 0.05


def test_auc_and_balanced_accuracy_match_sklearn():
    rng = np.random.default_rng(0)
    y = rng.integers(0, 2, 300)
    p = np.round(rng.random(300) + 0.3 * y, 2)  # rounding makes ties
    assert roc_auc(y, p) == pytest.approx(roc_auc_score(y, p), abs=1e-12)
    assert balanced_accuracy(y, p, 0.6) == pytest.approx(balanced_accuracy_score(y, p >= 0.6), abs=1e-12)


def test_metrics_are_nan_with_one_class():
    assert np.isnan(roc_auc([1, 1], [0.2, 0.4]))
    assert np.isnan(balanced_accuracy([0, 0], [0.2, 0.4], 0.5))
    assert np.isnan(shifted_aucs([0, 0, 0], [0.1, 0.2, 0.3], [0, 1, 2])).all()
    with pytest.raises(ValidationError, match="expected one score per label"):
        roc_auc([0, 1], [0.5])


def test_chance_surrogates_shift_whole_trials():
    """Windows of one trial are correlated: circular shifts keep that (a shuffle of single windows would not)."""
    rng = np.random.default_rng(1)
    per = 4
    t = np.arange(600) * 0.5
    y = np.zeros(t.size, int)
    starts = np.cumsum(rng.integers(10, 35, size=40))  # trials at irregular intervals, as emergencies come
    for s in starts[starts < t.size - per]:
        y[s : s + per] = 1

    def null_scores():  # a classifier that knows nothing, with scores correlated over neighbouring windows
        return np.convolve(rng.normal(size=t.size + 4), np.ones(5) / 5, mode="valid")

    p = null_scores()
    null = shifted_aucs(y, p, t, n_permutations=500, random_state=0)
    # each surrogate equals sklearn's AUC of the rotated labels (some rotation in the allowed range)
    rotations = {round(roc_auc_score(np.roll(y, k), p), 12) for k in range(60, 541)}
    assert {round(v, 12) for v in null} <= rotations
    # the true null's 95th percentile (independent classifiers), met by the shifts and missed by a shuffle
    true = np.quantile([roc_auc_score(y, null_scores()) for _ in range(1000)], 0.95)
    shuffled = np.quantile([roc_auc_score(rng.permutation(y), p) for _ in range(500)], 0.95)
    assert abs(np.quantile(null, 0.95) - true) < 0.015 and shuffled < true - 0.02
    np.testing.assert_array_equal(null, shifted_aucs(y, p, t, n_permutations=500, random_state=0))  # seeded
    # a short test set is shifted too, never rotated by its whole length (no shift at all)
    short = shifted_aucs([1, 0, 0, 0, 0], [0.9, 0.1, 0.2, 0.3, 0.4], np.arange(5.0), n_permutations=50)
    assert short.max() < 1.0
    order = rng.permutation(t.size)  # the windows' order does not matter, their times do
    np.testing.assert_allclose(shifted_aucs(y[order], p[order], t[order], 500, random_state=0), null)


def trace(duration_s=60.0, base=0.1):
    t = np.round(np.arange(1.0, duration_s, STEP), 6)
    return t, np.full(t.size, base)


def bump(t, p, start, stop, value=0.9):
    p = p.copy()
    p[(t >= start - 1e-9) & (t <= stop + 1e-9)] = value
    return p


def test_alarm_rule_first_crossing_consecutive_and_refractory():
    t, p = trace()
    p = bump(t, p, 10.0, 10.5)          # one run of 11 steps
    p = bump(t, p, 11.0, 11.0)          # a single step 0.5 s later (inside the 2 s refractory period)
    p = bump(t, p, 20.0, 20.05)         # two steps
    p = bump(t, p, 30.0, 30.0)          # one step
    assert alarm_times(t, p, 0.5).tolist() == pytest.approx([10.0, 20.0, 30.0])
    assert alarm_times(t, p, 0.5, DetectionRule(refractory_s=0.0)).tolist() == pytest.approx([10.0, 11.0, 20.0, 30.0])
    # three in a row: only the long run qualifies, firing at its third step
    assert alarm_times(t, p, 0.5, DetectionRule(k_consecutive=3)).tolist() == pytest.approx([10.1])
    assert alarm_times(t, p, 0.5, DetectionRule(k_consecutive=2)).tolist() == pytest.approx([10.05, 20.05])
    assert alarm_times(t, p, 0.95).size == 0


def test_online_metrics_known_answers():
    t, p = trace(duration_s=120.0)
    stim = np.array([20.0, 50.0, 80.0])
    pedal = stim + np.array([0.65, 0.70, 0.60])
    p = bump(t, p, 20.5, 20.8)      # emergency 1: alarm 150 ms before its pedal (20.65 - 20.5)
    p = bump(t, p, 50.8, 51.0)      # emergency 2: alarm 100 ms after its pedal (50.7 - 50.8 = -100 ms)
    p = bump(t, p, 81.5, 81.6)      # emergency 3: alarm 1.5 s after the stimulus: too late, missed
    p = bump(t, p, 5.0, 5.0)        # false alarm in normal driving
    p = bump(t, p, 100.0, 100.1)    # false alarm in normal driving
    p = bump(t, p, 65.0, 65.0)      # hard negative (lead_slow at 64.8)
    hard = np.array([[64.8, 66.0], [110.0, 111.2]])
    busy = np.r_[stim, pedal, 64.8]
    normal = np.min(np.abs(t[:, None] - busy[None, :]), axis=1) >= 3.0
    m = online_metrics(t, p, 0.5, stim, pedal, normal, hard)
    assert m["n_emergencies"] == 3
    assert m["detected"] == [True, True, False]
    assert m["lead_ms"] == pytest.approx([150.0, -100.0])
    assert m["n_before_pedal"] == 1
    assert m["n_false_alarms"] == 2
    assert m["normal_minutes"] == pytest.approx(normal.sum() * STEP / 60)
    assert m["false_alarms_per_min"] == pytest.approx(2 / m["normal_minutes"])
    assert m["n_hard_negatives"] == 2 and m["n_hard_negative_alarms"] == 1
    assert m["n_alarms"] == 6  # the alarm at 81.5 s is neither a detection nor a false alarm (near an event)


def test_alarm_before_the_stimulus_does_not_detect_it():
    t, p = trace()
    stim, pedal = np.array([30.0]), np.array([30.7])
    p = bump(t, p, 29.5, 30.5)  # already above threshold when the lead vehicle brakes: no new crossing
    m = online_metrics(t, p, 0.5, stim, pedal, np.ones(t.size, bool))
    assert m["detected"] == [False]
    # the refractory period after an earlier alarm also hides a crossing inside the window
    p2 = bump(t, trace()[1], 29.0, 29.0)
    p2 = bump(t, p2, 30.3, 30.4)
    assert online_metrics(t, p2, 0.5, stim, pedal, np.ones(t.size, bool))["detected"] == [False]
    assert online_metrics(t, p2, 0.5, stim, pedal, np.ones(t.size, bool),
                          rule=DetectionRule(refractory_s=0.5))["lead_ms"] == pytest.approx([400.0])


def test_lead_summary_median_and_iqr():
    s = lead_summary([100.0, 200.0, 300.0, 400.0, 500.0])
    assert (s["lead_ms_median"], s["lead_ms_iqr_low"], s["lead_ms_iqr_high"]) == (300.0, 200.0, 400.0)
    assert np.isnan(lead_summary([])["lead_ms_median"])


def test_auc_over_time_known_curve():
    t, p = trace(duration_s=200.0)
    stim = np.array([30.0, 70.0, 110.0, 150.0])
    for s in stim:  # scores rise from 0.3 s to 0.6 s after each stimulus, above every normal-driving score
        p = bump(t, p, s + 0.3, s + 0.6)
    rng = np.random.default_rng(0)
    p = p + rng.uniform(0, 0.05, p.size)  # no ties between the baseline values
    normal = np.min(np.abs(t[:, None] - stim[None, :]), axis=1) >= 3.0
    offsets = np.round(np.arange(-0.2, 1.2001, STEP), 3)
    curve = auc_over_time(scores_at(t, p, stim[None, :] + offsets[:, None]), p[normal])
    inside = (offsets >= 0.3) & (offsets <= 0.6)
    assert np.all(curve[inside] == 1.0)
    assert np.all((curve[~inside] > 0.0) & (curve[~inside] < 1.0))  # baseline scores: somewhere in between


def test_scores_at_is_nearest_within_half_a_step():
    t = np.array([1.0, 1.05, 1.10])
    p = np.array([0.1, 0.2, 0.3])
    out = scores_at(t, p, np.array([1.02, 1.03, 1.10, 1.2, 0.9]))
    assert out[:3].tolist() == [0.1, 0.2, 0.3]
    assert np.isnan(out[3]) and np.isnan(out[4])


def test_rule_and_trace_validation():
    with pytest.raises(ConfigError, match="k_consecutive"):
        DetectionRule(k_consecutive=0)
    for field, value in (("refractory_s", float("nan")), ("refractory_s", None), ("evidence_s", "0.1"),
                         ("detect_window_s", float("inf"))):  # NaN passed `< 0`; None and text were TypeErrors
        with pytest.raises(ConfigError, match=f"{field}: expected a finite number, got"):
            DetectionRule(**{field: value})
    with pytest.raises(ValidationError, match="increasing"):
        alarm_times(np.array([1.0, 0.5]), np.array([0.1, 0.2]), 0.5)
