"""Event-level evaluation of score traces: detection before the pedal / EMG against false alarms over thresholds,
operating points, surrogate chance, other alarms, and their place in the online report."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from bci_brake.detection import DetectionRule, alarm_times
from bci_brake.evaluation.metrics import (
    EventCurve,
    EventTrace,
    _shifts,
    detection_at_budgets,
    event_curves,
    online_metrics,
    operating_index,
    operating_points,
    threshold_grid,
)
from bci_brake.evaluation.results import RecordingTruth, add_calibration, add_event_level, fold_rows
from bci_brake.evaluation.schemes import Fold
from bci_brake.events import LabelDefinition
from bci_brake.validation import ValidationError
from tests.evaluation.test_evaluate import FakeBundle, run

STEP = 0.05


def trace(duration_s=120.0, base=0.1, start_s=1.0):
    t = np.round(np.arange(start_s, duration_s, STEP), 6)
    return t, np.full(t.size, base)


def bump(t, p, start, stop, value):
    p = p.copy()
    p[(t >= start - 1e-9) & (t <= stop + 1e-9)] = value
    return p


def normal_far_from(t, busy, margin_s=3.0):
    busy = np.sort(np.asarray(busy, dtype=float))
    i = np.searchsorted(busy, t)
    before, after = busy[np.clip(i - 1, 0, busy.size - 1)], busy[np.clip(i, 0, busy.size - 1)]
    return np.minimum(np.abs(t - before), np.abs(after - t)) >= margin_s


@pytest.fixture
def known():
    """Three emergencies (EMG 100 ms before each press) and alarms of known heights."""
    t, p = trace()
    stim = np.array([20.0, 50.0, 80.0])
    pedal = stim + 0.7
    emg = pedal - 0.1
    p = bump(t, p, 20.3, 20.4, 0.9)     # emergency 1: before EMG (20.6) and pedal (20.7): lead 400 ms
    p = bump(t, p, 50.65, 50.7, 0.7)    # emergency 2: after its EMG (50.6), before its pedal (50.7): lead 50 ms
    p = bump(t, p, 80.75, 80.8, 0.95)   # emergency 3: after its pedal: detected late, never "before"
    p = bump(t, p, 5.0, 5.0, 0.6)       # normal driving
    p = bump(t, p, 100.0, 100.0, 0.8)   # normal driving
    p = bump(t, p, 83.0, 83.0, 0.97)    # 2.2 s after press 3: neither normal driving nor a detection window
    p = bump(t, p, 66.0, 66.0, 0.99)    # inside the hard negative [65.5, 66.7]: not an "other" alarm
    busy = np.r_[stim, pedal, emg, 65.5]
    normal = normal_far_from(t, busy)
    ev = EventTrace.build(t, p, 0.5, stim, pedal, emg, normal, np.array([[65.5, 66.7]]))
    return ev, np.array([0.5, 0.65, 0.75, 0.85, 0.92, 0.96, 0.98, 1.0])


def test_curve_known_detections_false_alarms_and_leads(known):
    ev, thr = known
    c, s = event_curves(ev, thr)
    assert c.n_before_pedal.tolist() == [2, 2, 1, 1, 0, 0, 0, 0]
    assert c.n_before_emg.tolist() == [1, 1, 1, 1, 0, 0, 0, 0]
    assert c.n_false_alarms.tolist() == [2, 1, 1, 0, 0, 0, 0, 0]
    assert c.n_other_alarms.tolist() == [1, 1, 1, 1, 1, 1, 0, 0]
    np.testing.assert_allclose(c.lead_ms[0], [400.0, 50.0, np.nan])
    np.testing.assert_allclose(c.lead_ms[2], [400.0, np.nan, np.nan])
    assert c.n_emergencies == c.n_with_emg == 3
    assert c.normal_minutes == pytest.approx(ev.normal.sum() * STEP / 60)
    np.testing.assert_allclose(c.false_alarms_per_min, c.n_false_alarms / c.normal_minutes)
    np.testing.assert_allclose(c.before_pedal_pct, 100 * c.n_before_pedal / 3)
    assert s.n_before_pedal.shape == (0, thr.size)  # no surrogates asked for
    # the per-fold metrics at one threshold agree with the curve there
    m = online_metrics(ev.t, ev.p, 0.5, ev.stim_s, ev.pedal_s, ev.normal, ev.hard_windows)
    assert m["n_before_pedal"] == c.n_before_pedal[0] and m["n_false_alarms"] == c.n_false_alarms[0]
    assert m["n_other_alarms"] == 1 and m["n_hard_negative_alarms"] == 1
    other = ~ev.normal & ~ev.in_window
    assert m["other_minutes"] == pytest.approx(other.sum() * STEP / 60) == pytest.approx(c.other_minutes)


def test_missing_emg_leaves_the_denominator(known):
    ev, thr = known
    ev2 = EventTrace.build(ev.t, ev.p, 0.5, ev.stim_s, ev.pedal_s, [np.nan, *ev.emg_s[1:]], ev.normal)
    c, _ = event_curves(ev2, thr)
    assert c.n_with_emg == 2 and c.n_before_emg[0] == 0  # emergency 1 no longer counts for EMG
    assert c.n_before_pedal[0] == 2


def test_calibrated_trace_counts_only_emergencies_it_scores():
    t, p = trace(start_s=120.0, duration_s=300.0)
    stim = np.array([60.0, 150.0, 250.0])  # the first lies in the unscored calibration period
    ev = EventTrace.build(t, p, 0.5, stim, stim + 0.6, None, np.ones(t.size, bool), np.array([[30.0, 31.2]]))
    assert ev.stim_s.tolist() == [150.0, 250.0] and ev.hard_windows.shape == (0, 2)
    assert event_curves(ev, [0.5])[0].n_emergencies == 2


def brute_force(ev, thresholds, rule, shift=0):
    """Counts by direct use of alarm_times, alarms moved `shift` steps round the trace."""
    n = ev.t.size
    pedal, emg, fa, lead = [], [], [], []
    for thr in thresholds:
        a = (np.searchsorted(ev.t, alarm_times(ev.t, ev.p, thr, rule)) + shift) % n
        at = np.sort(ev.t[a])
        inside = [(at >= s) & (at < q) for s, q in zip(ev.stim_s, ev.pedal_s)]
        pedal.append(sum(x.any() for x in inside))
        emg.append(sum(((at >= s) & (at < e)).any() for s, e in zip(ev.stim_s, ev.emg_s) if np.isfinite(e)))
        fa.append(int(ev.normal[a].sum()))
        lead.append([(q - at[x][0]) * 1000 if x.any() else np.nan for q, x in zip(ev.pedal_s, inside)])
    return np.array(pedal), np.array(emg), np.array(fa), np.array(lead)


@pytest.mark.parametrize("rule", [DetectionRule(), DetectionRule(k_consecutive=3, refractory_s=0.5),
                                  DetectionRule(evidence_s=0.2)])
def test_curve_and_surrogates_equal_a_brute_force_sweep(rule):
    rng = np.random.default_rng(3)
    t, _ = trace(duration_s=600.0)
    p = np.convolve(rng.normal(size=t.size), np.ones(8) / 8, mode="same")  # smooth: runs of several steps
    stim = np.sort(rng.choice(np.arange(15.0, 590.0, 6.0), 60, replace=False))
    pedal = stim + rng.uniform(0.4, 1.0, stim.size)
    emg = np.where(rng.random(stim.size) < 0.8, pedal - 0.08, np.nan)
    for s in stim:  # event-locked rises, so detections vary over thresholds
        p[(t > s + 0.2) & (t < s + 0.5)] += rng.uniform(0, 1.5)
    ev = EventTrace.build(t, p, 0.5, stim, pedal, emg, normal_far_from(t, np.r_[stim, pedal]))
    thr = threshold_grid(p, n_tail=40)
    c, sur = event_curves(ev, thr, rule, n_surrogates=4, random_state=11)
    ref_pedal, ref_emg, ref_fa, ref_lead = brute_force(ev, thr, rule)
    np.testing.assert_array_equal(c.n_before_pedal, ref_pedal)
    np.testing.assert_array_equal(c.n_before_emg, ref_emg)
    np.testing.assert_array_equal(c.n_false_alarms, ref_fa)
    np.testing.assert_allclose(c.lead_ms, ref_lead, atol=1e-3)  # µs resolution
    assert 0 < c.n_before_pedal[len(thr) // 2] < stim.size
    for r, shift in enumerate(_shifts(t.size, STEP, 4, 10.0, 11)):
        assert 200 <= shift <= t.size - 200  # at least 10 s either way round
        sp, se, sf, _ = brute_force(ev, thr, rule, shift)
        np.testing.assert_array_equal(sur.n_before_pedal[r], sp)
        np.testing.assert_array_equal(sur.n_before_emg[r], se)
        np.testing.assert_array_equal(sur.n_false_alarms[r], sf)


def make_curve(fa_per_min, before_pedal, lead_ms=None, minutes=10.0, n_em=10):
    fa = np.asarray(fa_per_min, float) * minutes
    n = len(fa)
    lead = np.full((n, n_em), np.nan) if lead_ms is None else np.asarray(lead_ms, float)
    z = np.zeros(n, int)
    return EventCurve(np.arange(n, dtype=float), n_em, n_em, minutes, 1.0, np.asarray(before_pedal), z,
                      np.round(fa).astype(int), z, lead)


def test_operating_point_is_the_lowest_threshold_within_the_budget_from_the_top():
    # threshold 0 is degenerate (always above: one alarm per trace), 1 is over every budget
    fa = [0.1, 5.0, 2.0, 1.0, 0.5, 0.2, 0.0]
    det = [0, 9, 8, 6, 4, 2, 0]
    lead = np.full((7, 10), np.nan)
    lead[3, :6] = [100, 200, 300, 400, 500, 600]
    c = make_curve(fa, det, lead)
    assert operating_index(c.false_alarms_per_min, 1.0) == 3
    assert operating_index(c.false_alarms_per_min, 0.25) == 5
    assert operating_index(c.false_alarms_per_min, 10.0) == 0
    assert operating_index(np.array([np.nan, 3.0]), 1.0) == -1
    pts = operating_points(c, (0.25, 0.5, 1.0, 2.0))
    assert [q["threshold"] for q in pts] == [5.0, 4.0, 3.0, 2.0]
    assert [q["before_pedal_pct"] for q in pts] == [20.0, 40.0, 60.0, 80.0]
    assert pts[2]["lead_ms_median"] == 350.0 and np.isnan(pts[0]["lead_ms_median"])
    assert pts[2]["false_alarms_per_min"] == pytest.approx(1.0)
    np.testing.assert_allclose(detection_at_budgets(c.false_alarms_per_min, c.before_pedal_pct, [0.2, 0.6, 100]),
                               [20.0, 40.0, 0.0])
    # nothing within budget: NaN, not a made-up point
    none = operating_points(make_curve([3.0, 2.0], [5, 1]), (1.0,))[0]
    assert np.isnan(none["threshold"]) and np.isnan(none["before_pedal_pct"])


def test_surrogate_chance_matches_a_trace_blind_to_the_events():
    """A random trace knows nothing of the events: the surrogates' median detection rate at a budget matches
    its rate within binomial spread, and their 95th percentile lies about 1.6 binomial sd above; an
    event-locked trace lies far above that."""
    rng = np.random.default_rng(5)
    t, _ = trace(duration_s=2 * 3600.0)
    stim = 20.0 + np.cumsum(rng.uniform(8.0, 16.0, 590))  # jittered: no shift realigns many trials at once
    pedal = stim + 0.7
    normal = normal_far_from(t, np.r_[stim, pedal])
    noise = np.convolve(rng.normal(size=t.size), np.ones(4) / 4, mode="same")
    blind = EventTrace.build(t, noise, 0.5, stim, pedal, pedal - 0.1, normal)
    thr = threshold_grid(noise)
    c, sur = event_curves(blind, thr, n_surrogates=100, random_state=1)
    budget = 6.0
    real = detection_at_budgets(c.false_alarms_per_min, c.before_pedal_pct, [budget])[0]
    null = detection_at_budgets(sur.false_alarms_per_min, sur.before_pedal_pct, [budget])[:, 0]
    assert 2.0 < real < 20.0  # a budget where chance detects a few percent
    sd = 100 * np.sqrt(real / 100 * (1 - real / 100) / stim.size)  # binomial spread of one trace's rate
    assert abs(np.median(null) - real) < 2.5 * sd
    point = operating_points(c, [budget], sur)[0]
    assert point["chance_before_pedal_pct"] == np.quantile(null, 0.95)
    assert 0.8 * sd < point["chance_before_pedal_pct"] - np.median(null) < 2.5 * sd
    # seeded: the same surrogates again; another seed, other shifts
    few = event_curves(blind, thr, n_surrogates=5, random_state=1)[1]
    np.testing.assert_array_equal(event_curves(blind, thr, n_surrogates=5, random_state=1)[1].n_false_alarms,
                                  few.n_false_alarms)
    assert not np.array_equal(event_curves(blind, thr, n_surrogates=5, random_state=2)[1].n_false_alarms,
                              few.n_false_alarms)
    locked = noise.copy()
    for s in stim:
        locked[(t >= s + 0.3) & (t <= s + 0.5)] += 3.0
    ev = EventTrace.build(t, locked, 0.5, stim, pedal, pedal - 0.1, normal)
    c2, sur2 = event_curves(ev, threshold_grid(locked), n_surrogates=100, random_state=1)
    q = operating_points(c2, [1.0], sur2)[0]
    assert q["before_pedal_pct"] > 80.0 > 4 * q["chance_before_pedal_pct"]
    assert q["lead_ms_median"] == pytest.approx(400.0, abs=100.0)


def test_short_trace_and_bad_grid_are_clear_errors():
    t, p = trace(duration_s=15.0)
    ev = EventTrace.build(t, p, 0.5, [], [], None, np.ones(t.size, bool))
    with pytest.raises(ValidationError, match="expected at least 20 s"):
        event_curves(ev, [0.5], n_surrogates=3)
    with pytest.raises(ValidationError, match="increasing grid"):
        event_curves(ev, [0.5, 0.4])
    with pytest.raises(ValidationError, match="same threshold grid"):
        event_curves(ev, [0.5])[0] + event_curves(ev, [0.6])[0]
    with pytest.raises(ValidationError, match="one pedal press"):
        EventTrace.build(t, p, 0.5, [5.0], [], None, np.ones(t.size, bool))


def test_threshold_grid_is_dense_in_the_tail_and_ends_above_every_score():
    p = np.random.default_rng(0).random(100_000)
    g = threshold_grid(p)
    assert np.all(np.diff(g) > 0) and g[-1] > p.max()
    assert (g > 0.999).sum() >= 40  # where false alarms become rare
    with pytest.raises(ValidationError, match="finite trace scores"):
        threshold_grid([np.nan])


# -- through the results layer ----------------------------------------------------------------------------------


def truth_of(stim, duration_s, subject="01"):
    pedal = stim + 0.6
    rows = [(s, "lead_brake") for s in stim] + [(q, "brake_onset") for q in pedal] + \
        [(q - 0.08, "emg_onset") for q in pedal] + [(duration_s - 30.0, "lead_slow")]
    events = pd.DataFrame(rows, columns=["onset", "trial_type"]).sort_values("onset", ignore_index=True)
    events["duration"] = 0.0
    slow = duration_s - 30.0
    return RecordingTruth(subject, events, stim, pedal, pedal - 0.08, np.array([[slow, slow + 1.2]]), duration_s,
                          200.0)


def fold_result(traces, thr=0.5):
    return {"threshold": thr, "n_train": 10, "n_train_targets": 2, "fit_s": 0.0, "score_s": 0.0,
            "test": {"subject": ["01", "01"], "t": [1.0, 2.0], "y": [0, 1], "p": [0.2, 0.8]}, "traces": traces}


def test_fold_rows_use_the_trace_threshold_and_count_other_alarms():
    stim = np.array([30.0, 140.0, 200.0, 260.0])
    truth = truth_of(stim, 300.0)
    t, p = trace(start_s=120.0, duration_s=300.0)  # calibrated: the first 120 s are not scored
    p = bump(t, p, 140.2, 140.3, 0.7)   # detects emergency 2 at the trace threshold 0.6, not at 0.8
    p = bump(t, p, 202.0, 202.0, 0.9)   # after press 3: an other alarm
    p = bump(t, p, 170.0, 170.0, 0.65)  # normal driving: a false alarm at 0.6
    res = fold_result([{"recording": 0, "t": t.tolist(), "p": p.tolist(), "threshold": 0.6}], thr=0.8)
    fold = Fold("online", "sub-01", np.arange(1), np.arange(2), ("01",))
    rows, details = fold_rows("online", "x", fold, res, [truth], LabelDefinition(), DetectionRule(), 20)
    r = rows[0]
    assert r["n_emergencies"] == 3  # the one at 30 s lies in the calibration period
    assert (r["n_detected"], r["n_before_pedal"], r["n_false_alarms"], r["n_other_alarms"]) == (1, 1, 1, 1)
    assert r["alarm_threshold"] == 0.6 and r["threshold"] == 0.8
    assert r["other_alarms_per_min"] == pytest.approx(1 / r["other_minutes"])
    # without a trace threshold the bundle's applies: 0.8 misses the emergency and the normal-driving alarm
    res["traces"][0].pop("threshold")
    r = fold_rows("online", "x", fold, res, [truth], LabelDefinition(), DetectionRule(), 20)[0][0]
    assert (r["n_detected"], r["n_false_alarms"], r["n_other_alarms"], r["alarm_threshold"]) == (0, 0, 1, 0.8)


def test_a_self_paced_brake_is_a_hard_negative_only_where_the_labels_make_it_one():
    events = pd.DataFrame({"onset": [30.0, 30.6, 60.0], "trial_type": ["lead_brake", "brake_onset",
                                                                       "voluntary_brake"]})
    rec = SimpleNamespace(subject="01", events=events, duration_s=120.0, sfreq=200.0)
    t, p = trace(duration_s=120.0)
    p = bump(t, p, 59.5, 59.5, 0.9)  # an alarm half a second before the self-paced press
    res = fold_result([{"recording": 0, "t": t.tolist(), "p": p.tolist()}])
    fold = Fold("online", "sub-01", np.arange(1), np.arange(2), ("01",))
    counts = {}
    for labels in (LabelDefinition(), LabelDefinition(intention="any")):
        truth = RecordingTruth.from_recording(rec, labels, DetectionRule())
        r = fold_rows("online", "x", fold, res, [truth], labels, DetectionRule(), 20)[0][0]
        counts[labels.intention] = (r["n_hard_negatives"], r["n_hard_negative_alarms"], r["n_other_alarms"])
    assert counts["emergency"] == (1, 1, 0)
    # intention="any" trains on that brake as a target: an alarm before it is no hard-negative alarm
    assert counts["any"] == (0, 0, 1)


def test_add_event_level_pools_subjects_on_one_grid():
    rng = np.random.default_rng(0)
    details, rows, truths = {"a": {}, "b": {}}, [], []
    for k, subject in enumerate(["01", "02", "03"]):
        stim = 20.0 + np.cumsum(rng.uniform(10.0, 20.0, 37))
        truths.append(truth_of(stim, 600.0, subject))
        t, _ = trace(duration_s=600.0)
        base = np.convolve(rng.normal(size=t.size), np.ones(4) / 4, mode="same")
        for name, gain in (("a", 2.0 + k), ("b", 0.0)):
            p = base.copy()
            for s in stim:
                p[(t >= s + 0.3) & (t <= s + 0.4)] += gain
            res = fold_result([{"recording": k, "t": t, "p": p}])
            fold = Fold("online", f"fold-{k // 2}", np.arange(1), np.arange(2), (subject,))
            r, d = fold_rows("online", name, fold, res, truths, LabelDefinition(), DetectionRule(), 20)
            rows += r
            details[name].update(d)
    results = pd.DataFrame(rows)
    summary = {"pipelines": {"a": {}, "b": {}}}
    add_event_level(summary, details, results, DetectionRule(), random_state=0, n_surrogates=20)
    ea, eb = summary["pipelines"]["a"]["event_level"], summary["pipelines"]["b"]["event_level"]
    assert [q["budget_per_min"] for q in ea["pooled"]] == [0.25, 0.5, 1.0, 2.0]
    assert set(ea["subjects"]) == {"01", "02", "03"}
    # pooled = totals over subjects at the pipeline's common thresholds
    curves = [details["a"][s]["event_curve"] for s in ("01", "02", "03")]
    np.testing.assert_array_equal(curves[0].thresholds, ea["curve"]["thresholds"])
    total = sum(c.n_before_pedal for c in curves)
    np.testing.assert_allclose(ea["curve"]["before_pedal_pct"], 100 * total / sum(c.n_emergencies for c in curves))
    minutes = sum(c.normal_minutes for c in curves)
    np.testing.assert_allclose(ea["curve"]["false_alarms_per_min"], sum(c.n_false_alarms for c in curves) / minutes)
    a1, b1 = ea["pooled"][2], eb["pooled"][2]
    assert a1["before_pedal_pct"] > 90 > 10 > b1["before_pedal_pct"]
    assert a1["chance_before_pedal_pct"] < 20 and b1["chance_before_pedal_pct"] < 20
    assert len(ea["budget_curve"]["before_pedal_pct"]) == len(ea["budget_curve"]["budgets_per_min"])
    assert details["a"]["01"]["event_budget_curve"].shape == (len(ea["budget_curve"]["budgets_per_min"]),)
    # fold-0 held out two subjects: the paired unit is the fold
    assert summary["event_level"]["stats_unit"] == "fold"
    assert summary["stats_event_level"][0]["n"] == 2
    # the same seed gives the same chance
    again = {"pipelines": {"a": {}, "b": {}}}
    add_event_level(again, details, results, DetectionRule(), random_state=0, n_surrogates=20)
    assert again["pipelines"]["a"]["event_level"]["pooled"] == ea["pooled"]


# -- in the report ----------------------------------------------------------------------------------------------

class CalibratingFake(FakeBundle):
    """:class:`tests.evaluation.test_evaluate.FakeBundle` with the new-driver calibration hooks the online runner calls:
    no score calibration, nothing to adapt (the runner then leaves the default calibration seconds unscored)."""

    score_calibration = None

    def calibrate(self, eeg, name=None):
        return None


@pytest.fixture
def fake_online_train(monkeypatch):
    import bci_brake.training

    monkeypatch.setattr(bci_brake.training, "train", lambda ws, **kw: CalibratingFake(ws))


@pytest.fixture(scope="module")
def recordings(sim_dataset):
    import bci_brake as bb

    return bb.read_dataset(sim_dataset)


@pytest.mark.usefixtures("fake_online_train")
def test_held_out_subjects_whose_calibration_found_no_evidence_are_named():
    """A fold whose calibration found no evidence gives about the base rate everywhere: its held-out subjects are
    listed (the report names them); folds that carry evidence, and old cached folds that do not say, are not."""
    rng = np.random.default_rng(0)
    y = (rng.random(2000) < 0.016).astype(int)
    p = 1 / (1 + np.exp(-(np.log(0.016 / 0.984) + 0.5 * rng.normal(size=2000))))
    details = {"m": {"01": {"p_trace": p, "intention": y, "calibration_carries_evidence": True},
                     "02": {"p_trace": p, "intention": y, "calibration_carries_evidence": False},
                     "03": {"p_trace": p, "intention": y, "calibration_carries_evidence": None},
                     "04": {"p_trace": p, "intention": y, "calibration_carries_evidence": None,
                            "calibration_missing": "two subjects"}}}
    summary = {"pipelines": {"m": {}}}
    add_calibration(summary, details)
    c = summary["pipelines"]["m"]["calibration"]
    assert c["no_evidence_subjects"] == ["02"] and 0 <= c["ece"] <= 1
    # a fold without any score calibration: its p is the training drivers' posterior (before, not said at all)
    assert c["uncalibrated"] == {"04": "two subjects"}


def test_online_report_shows_operating_points_and_the_event_curve(recordings, tmp_path):
    res = run(recordings, tmp_path, scheme="online", pipelines=["lda-haufe", "riemann-mdm"])
    # each fold trains on two subjects, too few for a score calibration: the summary and the report say so
    reason = "needs a continuous recording of every training subject, and three or more subjects"
    assert res.summary["pipelines"]["lda-haufe"]["calibration"]["uncalibrated"] == {
        r.subject: reason for r in recordings}
    assert "lda-haufe: held-out subject(s) 01, 02, 03 were scored without a new-driver score calibration" in (
        tmp_path / "report.html").read_text()
    e = res.summary["pipelines"]["lda-haufe"]["event_level"]
    assert [q["budget_per_min"] for q in e["pooled"]] == [0.25, 0.5, 1.0, 2.0]
    for q in e["pooled"]:
        assert {"before_pedal_pct", "before_emg_pct", "lead_ms_median", "chance_before_pedal_pct"} <= set(q)
        assert q["false_alarms_per_min"] <= q["budget_per_min"] + 1e-9
    assert set(e["subjects"]) == {r.subject for r in recordings}
    assert res.summary["stats_unit"] == "subject" and res.summary["event_level"]["stats_unit"] == "subject"
    assert {"n_other_alarms", "other_alarms_per_min"} <= set(res.results.columns)
    import json

    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert len(on_disk["pipelines"]["riemann-mdm"]["event_level"]["pooled"]) == 4
    html = (tmp_path / "report.html").read_text()
    assert "id='event-curve'" in html and (tmp_path / "fig-event-curve.png").stat().st_size > 10_000
    assert "Event-level operating points (pooled)" in html and "Per-subject operating points" in html
    assert "chance before pedal % (95th)" in html and "other alarms" in html
    assert "Unit of pairing: the subject" in html
    assert "Paired comparisons of detection before the pedal at 1 false alarm / min" in html
