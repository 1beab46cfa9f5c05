"""Decision thresholds of training (:mod:`bci_brake.training.thresholds`): Youden's J, the false-alarm budget."""

from __future__ import annotations

import numpy as np
import pytest

from bci_brake.validation import ValidationError


def test_youden_threshold_on_known_scores():
    from bci_brake.training.thresholds import youden_threshold

    y = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    p = np.array([0.1, 0.2, 0.3, 0.6, 0.4, 0.7, 0.8, 0.9])
    # p >= 0.7: TPR 3/4, FPR 0 → J 0.75 (p >= 0.4: TPR 1, FPR 1/4 → J 0.75 too; the higher threshold wins)
    assert youden_threshold(y, p) == pytest.approx(0.7)
    p_sep = np.array([0.1, 0.2, 0.3, 0.35, 0.5, 0.7, 0.8, 0.9])
    assert youden_threshold(y, p_sep) == pytest.approx(0.5)


def test_far_threshold_keeps_the_false_alarm_budget():
    from bci_brake.training.thresholds import choose_threshold, far_per_min, far_threshold

    rng = np.random.default_rng(0)
    p0 = rng.uniform(0, 1, 1200)  # 1200 normal windows spaced 0.5 s = 10 min of driving
    p1 = rng.uniform(0.5, 1, 50)
    y = np.r_[np.zeros(p0.size, int), np.ones(p1.size, int)]
    p = np.r_[p0, p1]
    thr = far_threshold(y, p, target_per_min=1.0, normal_step_s=0.5)
    # 1/min × 10 min = 10 false alarms allowed among 1200 windows
    assert int((p0 >= thr).sum()) == 10
    assert far_per_min(p0, thr, 0.5) == pytest.approx(10 / 1200 * 120)
    assert far_per_min(p0, thr, 0.5) <= 1.0
    assert np.sort(p0)[-11] < thr <= np.sort(p0)[-10]
    assert choose_threshold(y, p, {"method": "fixed", "value": 0.3}, 0.5) == 0.3
    with pytest.raises(ValidationError, match="expected both targets and non-targets"):
        far_threshold(np.zeros(4, int), np.arange(4.0), 1.0, 0.5)


def test_a_nan_score_is_refused_not_counted_as_no_alarm():
    from bci_brake.training.thresholds import far_threshold, trace_far_per_min, trace_far_threshold, youden_threshold

    # a NaN compares below every threshold: its trace's alarms went uncounted, and the threshold fell to the floor
    p = np.random.default_rng(0).uniform(0, 1, 1200)
    p[600] = np.nan
    with pytest.raises(ValidationError, match=r"traces: expected finite scores, got NaN/Inf in trace 1 \(at step 600"):
        trace_far_threshold([p[:300], p], 1.0, 0.05)
    with pytest.raises(ValidationError, match="expected finite scores"):
        trace_far_per_min([p], 0.5, 0.05)
    y = (np.arange(p.size) % 2).astype(int)
    with pytest.raises(ValidationError, match="p: expected finite scores, got NaN/Inf at 600"):
        youden_threshold(y, p)
    with pytest.raises(ValidationError, match="p: expected finite scores, got NaN/Inf at 600"):
        far_threshold(y, np.where(np.isnan(p), np.inf, p), 1.0, 0.05)
