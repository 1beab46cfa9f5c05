"""Normal-driving traces rebuilt from windows, and far thresholds measured on them as a live detector counts."""

from __future__ import annotations

import numpy as np
import pytest

from bci_brake.detection import DetectionRule
from bci_brake.pipelines.config import validate_threshold
from bci_brake.training.normal_traces import normal_runs
from bci_brake.training.thresholds import trace_far_per_min, trace_far_threshold
from bci_brake.validation import ConfigError, ValidationError

SFREQ = 100.0
N_TIMES = 100  # 1 s raw windows
STEP = 50  # cut every 0.5 s


def _cut(data: np.ndarray, ends: np.ndarray) -> np.ndarray:
    return np.stack([data[:, e - N_TIMES + 1 : e + 1] for e in ends]).astype(np.float32)


def test_runs_rebuild_the_continuous_signal_and_break_where_it_does():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((3, 3000)).astype(np.float32)
    b = rng.standard_normal((3, 3000)).astype(np.float32)
    ends_a = np.arange(N_TIMES - 1, 3000, STEP)  # 59 windows of recording a
    ends_b = np.arange(N_TIMES - 1, 1000, STEP)  # 19 of recording b, same subject, times restart
    X = np.concatenate([_cut(a, ends_a), _cut(b, ends_b)])
    t = np.r_[ends_a, ends_b] / SFREQ
    y = np.zeros(len(X), int)
    y[20] = 1  # a target breaks the first recording into two stretches
    subject = np.array(["01"] * len(X))
    runs = normal_runs(X, y, t, subject, SFREQ, step_s=STEP / SFREQ)
    assert [r.index.tolist() for r in runs] == [list(range(0, 20)), list(range(21, 59)), list(range(59, 78))]
    first = runs[0]
    np.testing.assert_array_equal(first.data, a[:, : ends_a[19] + 1])
    np.testing.assert_array_equal(runs[1].data, a[:, ends_a[21] - N_TIMES + 1 :])
    np.testing.assert_array_equal(runs[2].data, b[:, : ends_b[-1] + 1])
    # every 5 samples: the original windows sit every 10th scored instant
    ends = first.ends(N_TIMES, 5)
    assert ends[0] == N_TIMES - 1 and ends[-1] == first.data.shape[1] - 1
    np.testing.assert_array_equal(_cut(first.data, ends[::10]), X[:20])


def test_windows_that_do_not_overlap_or_differ_make_no_runs():
    rng = np.random.default_rng(1)
    X = rng.standard_normal((12, 2, N_TIMES)).astype(np.float32)  # independent windows on a 0.5 s grid
    t = np.arange(12) * 0.5 + 1.0
    y = np.zeros(12, int)
    assert normal_runs(X, y, t, np.array(["01"] * 12), SFREQ, 0.5) == []
    assert normal_runs(X, y, t, np.array(["01"] * 12), SFREQ, 2.0) == []  # spacing longer than a window


def _spiky_trace(heights, minutes: float = 10.0, step_s: float = 0.05) -> np.ndarray:
    p = np.zeros(int(minutes * 60 / step_s))
    at = np.linspace(0, p.size - 1, len(heights) + 2)[1:-1].astype(int)
    p[at] = heights
    return p


def test_trace_threshold_counts_alarms_like_the_live_detector():
    heights = np.linspace(0.5, 0.99, 30)  # 30 isolated excursions, 20 s apart, in 10 min
    p = _spiky_trace(heights)
    thr = trace_far_threshold([p], target_per_min=1.0, step_s=0.05)
    # 1/min × 10 min: the ten highest excursions alarm, the eleventh does not
    assert heights[-11] < thr <= heights[-10]
    assert trace_far_per_min([p], thr, 0.05) == pytest.approx(1.0)
    # a burst above threshold is one alarm, not one per step
    burst = p.copy()
    burst[100:110] = 0.999
    assert trace_far_per_min([burst], 0.995, 0.05) == pytest.approx(0.1)
    # k in a row: isolated one-step excursions never alarm
    assert trace_far_per_min([p], 0.1, 0.05, DetectionRule(k_consecutive=2)) == 0.0
    flat = np.zeros(100)  # 5 s always "above" any threshold <= 0: the threshold moves just above it
    assert trace_far_per_min([flat], trace_far_threshold([flat], 1.0, 0.05), 0.05) == 0.0
    with pytest.raises(ValidationError, match="traces: expected scores of normal driving"):
        trace_far_threshold([], 1.0, 0.05)


def test_far_rule_carries_the_detector_it_is_measured_with():
    assert validate_threshold("far") == {"method": "far", "far_per_min": 1.0, "step_s": 0.05,
                                         "refractory_s": 2.0, "k_consecutive": 1, "evidence_s": 0.0,
                                         "cusum_ref": 0.0}
    rule = validate_threshold({"method": "far", "far_per_min": 0.5, "step_s": 0.1, "k_consecutive": 2})
    assert rule["step_s"] == 0.1 and rule["k_consecutive"] == 2
    with pytest.raises(ConfigError, match="threshold: cusum_ref: expected a probability in \\[0, 1\\), got 1.0"):
        validate_threshold({"method": "far", "cusum_ref": 1})
    with pytest.raises(ConfigError, match="threshold: evidence_s and cusum_ref: expected at most one accumulator"):
        validate_threshold({"method": "far", "cusum_ref": 0.1, "evidence_s": 0.2})
    with pytest.raises(ConfigError, match="threshold: k_consecutive: expected a positive integer, got 1.5"):
        validate_threshold({"method": "far", "k_consecutive": 1.5})
    with pytest.raises(ConfigError, match="threshold: step_s: expected a positive finite number, got 0"):
        validate_threshold({"method": "far", "step_s": 0})
    with pytest.raises(ConfigError, match="threshold: refractory_s: expected a number >= 0, got nan"):
        validate_threshold({"method": "far", "refractory_s": float("nan")})
    # numbers read from arrays are numbers (a float32 probability was "expected a number ..., got float32")
    assert validate_threshold(np.float32(0.5)) == {"method": "fixed", "value": 0.5}
    assert validate_threshold({"method": "far", "far_per_min": np.float64(2), "k_consecutive": np.int64(2)}) == {
        **validate_threshold("far"), "far_per_min": 2.0, "k_consecutive": 2}
    with pytest.raises(ConfigError, match="threshold: expected a method name, a number or a mapping, got True"):
        validate_threshold(True)


def test_cusum_far_threshold_counts_alarms_above_every_raw_score():
    from bci_brake.detection import alarm_times

    # two minutes at 0.05 with short bursts at 0.3: the CUSUM score climbs well above 0.3 in each burst
    p = np.full(2400, 0.05)
    for start in range(100, 2400, 200):
        p[start : start + 6] = 0.3
    rule, step = DetectionRule(cusum_ref=0.1), 0.05
    real = alarm_times(np.arange(p.size) * step, p, 0.3, rule).size / 2.0
    assert real > 1.0  # at the highest raw score the rule still alarms in every burst
    assert trace_far_per_min([p], 0.3, step, rule) == pytest.approx(real)
    thr = trace_far_threshold([p], 1.0, step, rule)
    assert alarm_times(np.arange(p.size) * step, p, thr, rule).size / 2.0 <= 1.0
    assert thr > 0.3
