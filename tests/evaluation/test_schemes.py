"""Splitters: no subject leaks across cross-subject folds, no time leaks across within-subject blocks; the scheme
classes: their folds, settings, descriptions and checks, and evaluate() given a scheme object or its name."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from bci_brake.detection import DetectionRule
from bci_brake.evaluation import evaluate
from bci_brake.evaluation.cache import strict_json
from bci_brake.evaluation.results import COLUMNS, ONLINE_COLUMNS
from bci_brake.evaluation.schemes import (
    SCHEMES,
    CrossSubject,
    PseudoOnline,
    WithinSubject,
    as_scheme,
    cross_subject_folds,
    scheme_from_name,
    train_test_distance_s,
    within_subject_folds,
)
from bci_brake.validation import ConfigError, ValidationError
from bci_brake.windows import WindowSet, WindowSpec
from tests.evaluation.test_evaluate import fake_train, recordings  # noqa: F401  (fixtures)

SPEC = WindowSpec()


def synthetic_windows(n_subjects=3, n_recordings=2, n_emergencies=8, duration_s=300.0, seed=0):
    """Window times and labels laid out like extract_windows: 4 targets per emergency, normal every 0.5 s."""
    rng = np.random.default_rng(seed)
    t, y, subj, seg = [], [], [], []
    k = 0
    for s in range(n_subjects):
        for _ in range(n_recordings):
            stims = np.sort(rng.uniform(10, duration_s - 10, n_emergencies))
            tt = [stim + o for stim in stims for o in SPEC.offsets_s]
            normal = np.arange(SPEC.length_s, duration_s, 0.5)
            normal = normal[np.min(np.abs(normal[:, None] - stims[None, :]), axis=1) >= 3.0]
            t.append(np.r_[tt, normal])
            y.append(np.r_[np.ones(len(tt), int), np.zeros(normal.size, int)])
            subj.append(np.full(len(tt) + normal.size, f"{s + 1:02d}", dtype=object))
            seg.append(np.full(len(tt) + normal.size, k))
            k += 1
    t, y, subj, seg = map(np.concatenate, (t, y, subj, seg))
    order = rng.permutation(t.size)  # splitters must not rely on the input order
    t, y, subj, seg = t[order], y[order], subj[order], seg[order]
    n = t.size
    ws = WindowSet(X=np.zeros((n, 1, 1), np.float32), y=y, t=t, subject=subj, session=np.full(n, "", object),
                   ch_names=["Cz"], sfreq=200.0, spec=SPEC)
    return ws, seg


def assert_no_time_leak(ws, seg, fold, gap_s):
    """Every training window's raw extent lies at least gap_s from every test window's of the same recording."""
    L = ws.spec.length_s
    for r in np.unique(seg[fold.test]):
        tr = ws.t[fold.train][seg[fold.train] == r]
        te = ws.t[fold.test][seg[fold.test] == r]
        if tr.size == 0:
            continue
        # extents [t - L, t]; the distance between two of them is |Δt| - L (negative = overlap)
        dist = np.abs(tr[:, None] - te[None, :]) - L
        assert dist.min() >= gap_s - 1e-9


@pytest.mark.parametrize("gap_s", [None, 0.0, 2.5])
def test_within_blocks_have_no_time_leak(gap_s):
    ws, seg = synthetic_windows()
    folds = within_subject_folds(ws, seg, n_blocks=4, gap_s=gap_s)
    gap = SPEC.length_s if gap_s is None else gap_s
    assert len(folds) == 3 * 4
    for f in folds:
        assert np.intersect1d(f.train, f.test).size == 0
        (s,) = f.test_subjects
        assert set(ws.subject[f.train]) == {s} and set(ws.subject[f.test]) == {s}
        assert_no_time_leak(ws, seg, f, gap)
        assert train_test_distance_s(ws, seg, f) >= gap - 1e-9
        assert ws.y[f.test].sum() > 0 and (ws.y[f.test] == 0).any()


def test_within_blocks_are_chronological_and_cover_each_window_once():
    ws, seg = synthetic_windows()
    folds = within_subject_folds(ws, seg, n_blocks=4)
    for s in ws.subjects:
        mine = [f for f in folds if f.test_subjects == (s,)]
        tested = np.concatenate([f.test for f in mine])
        assert np.array_equal(np.sort(tested), np.flatnonzero(ws.subject == s))
        # each block is one contiguous stretch of (recording, time): blocks follow each other in order
        keys = [(seg[f.test].min(), ws.t[f.test][seg[f.test] == seg[f.test].min()].min()) for f in mine]
        assert keys == sorted(keys)
        for f in mine:
            for r in np.unique(seg[f.test]):
                te = ws.t[f.test][seg[f.test] == r]
                others = ws.t[(ws.subject == s) & (seg == r)]
                inside = others[(others >= te.min()) & (others <= te.max())]
                assert inside.size == te.size  # no window of another block inside a test stretch


def test_within_blocks_never_split_an_emergency():
    ws, seg = synthetic_windows(n_subjects=1, n_recordings=1, n_emergencies=7)
    for f in within_subject_folds(ws, seg, n_blocks=3):
        tt = np.sort(ws.t[f.test][ws.y[f.test] == 1])
        # the 4 windows of an emergency span 0.15 s; a complete set per emergency means none was cut
        groups = np.split(tt, np.flatnonzero(np.diff(tt) > SPEC.length_s) + 1)
        assert all(g.size == len(SPEC.offsets_s) for g in groups)


def test_gap_removes_training_windows_next_to_the_test_block():
    ws, seg = synthetic_windows(n_subjects=1, n_recordings=1)
    small = within_subject_folds(ws, seg, n_blocks=3, gap_s=0.0)
    large = within_subject_folds(ws, seg, n_blocks=3, gap_s=5.0)
    for a, b in zip(small, large):
        assert np.array_equal(a.test, b.test)
        assert set(b.train) < set(a.train)


def test_a_gap_that_leaves_no_training_window_is_named():
    ws, seg = synthetic_windows(n_subjects=1, n_recordings=1)
    with pytest.raises(ValidationError, match=r"block 0 training windows \(those more than 1000 s from the test "
                                              r"block\): expected targets and non-targets, got classes \[\]"):
        within_subject_folds(ws, seg, n_blocks=3, gap_s=1000.0)


def test_within_needs_enough_emergencies():
    ws, seg = synthetic_windows(n_subjects=1, n_recordings=1, n_emergencies=3)
    with pytest.raises(ValidationError, match="expected at least 4 emergencies for 4 within-subject blocks, got 3"):
        within_subject_folds(ws, seg, n_blocks=4)
    with pytest.raises(ConfigError, match="n_blocks"):
        within_subject_folds(ws, seg, n_blocks=1)


def test_leave_one_subject_out_has_no_subject_leak():
    ws, seg = synthetic_windows(n_subjects=4)
    folds = cross_subject_folds(ws)
    assert [f.test_subjects for f in folds] == [(s,) for s in ws.subjects]
    assert sorted(ws.subjects) == ["01", "02", "03", "04"]
    for f in folds:
        assert set(ws.subject[f.test]) == set(f.test_subjects)
        assert not set(ws.subject[f.train]) & set(f.test_subjects)
        assert f.train.size + f.test.size == len(ws)
        assert train_test_distance_s(ws, seg, f) == np.inf


def test_group_k_fold_holds_out_whole_subjects():
    ws, _ = synthetic_windows(n_subjects=5, n_recordings=1)
    folds = cross_subject_folds(ws, n_folds=2)
    assert len(folds) == 2
    held = [s for f in folds for s in f.test_subjects]
    assert sorted(held) == sorted(ws.subjects)  # every subject held out exactly once
    for f in folds:
        assert not set(ws.subject[f.train]) & set(ws.subject[f.test])
    with pytest.raises(ConfigError, match=r"n_folds: expected an integer in 2\.\.5"):
        cross_subject_folds(ws, n_folds=6)


def test_cross_needs_two_subjects():
    ws, _ = synthetic_windows(n_subjects=1)
    with pytest.raises(ValidationError, match="expected at least 2"):
        cross_subject_folds(ws)


# --- the scheme classes ------------------------------------------------------------------------------------------


def assert_same_folds(a, b):
    assert [(f.scheme, f.name, f.test_subjects) for f in a] == [(f.scheme, f.name, f.test_subjects) for f in b]
    for x, y in zip(a, b):
        assert np.array_equal(x.train, y.train) and np.array_equal(x.test, y.test)


@pytest.mark.parametrize("gap_s", [None, 2.5])
def test_within_subject_cuts_the_within_subject_folds(gap_s):
    ws, seg = synthetic_windows()
    folds = WithinSubject(n_blocks=4, gap_s=gap_s).folds(ws, seg)
    assert_same_folds(folds, within_subject_folds(ws, seg, n_blocks=4, gap_s=gap_s))
    assert {f.scheme for f in folds} == {"within"}


def test_cross_subject_and_pseudo_online_cut_the_subject_folds():
    ws, seg = synthetic_windows(n_subjects=4, n_recordings=1)
    assert_same_folds(CrossSubject().folds(ws, seg), cross_subject_folds(ws))
    assert_same_folds(CrossSubject(n_folds=2).folds(ws, seg), cross_subject_folds(ws, n_folds=2))
    online = PseudoOnline(n_folds=2).folds(ws, seg)
    assert_same_folds(online, cross_subject_folds(ws, n_folds=2, scheme="online"))
    assert {f.scheme for f in online} == {"online"}
    with pytest.raises(ConfigError, match=r"n_folds: expected an integer in 2\.\.4 \(subjects\), got 5"):
        CrossSubject(n_folds=5).folds(ws, seg)  # the upper bound needs the data


def test_folds_like_hold_out_the_same_data_in_another_window_set():
    ws, seg = synthetic_windows(n_subjects=3, n_recordings=1)
    order = np.argsort(ws.t, kind="stable")[::-1]  # another window set of the same subjects, in another order
    other, other_seg = ws.subset(order), seg[order]
    for scheme in (CrossSubject(), PseudoOnline()):
        mine = scheme.folds(ws, seg)
        like = scheme.folds_like(mine, other, other_seg)
        assert [(f.scheme, f.name, f.test_subjects) for f in like] == [(f.scheme, f.name, f.test_subjects)
                                                                     for f in mine]
        for f in like:
            assert set(other.subject[f.test]) == set(f.test_subjects)
            assert not set(other.subject[f.train]) & set(f.test_subjects)
            assert f.train.size + f.test.size == len(other)
    # within-subject blocks follow each window set's own emergencies
    within = WithinSubject(n_blocks=3)
    assert_same_folds(within.folds_like(within.folds(ws, seg), other, other_seg), within.folds(other, other_seg))


def test_what_each_scheme_scores_and_records():
    assert [scheme_from_name(n).name for n in SCHEMES] == ["within", "cross", "online"]
    assert not WithinSubject.scores_traces and not CrossSubject.scores_traces and PseudoOnline.scores_traces
    assert WithinSubject.result_columns == CrossSubject.result_columns == ()
    assert PseudoOnline.result_columns == ONLINE_COLUMNS and not set(ONLINE_COLUMNS) & set(COLUMNS)
    none = {"scheme": None, "n_blocks": None, "gap_s": None, "n_folds": None, "step_s": None}
    assert WithinSubject(n_blocks=3).fold_settings(SPEC) == {**none, "scheme": "within", "n_blocks": 3,
                                                             "gap_s": SPEC.length_s}
    assert WithinSubject(gap_s=0.25).fold_settings(SPEC)["gap_s"] == 0.25
    assert CrossSubject(n_folds=4).fold_settings(SPEC) == {**none, "scheme": "cross", "n_folds": 4}
    assert PseudoOnline(step_s=0.1).fold_settings(SPEC) == {**none, "scheme": "online", "step_s": 0.1}
    assert CrossSubject(n_permutations=9).scoring_settings() == {"detection_rule": None, "n_permutations": 9}
    rule = DetectionRule(k_consecutive=3)
    assert PseudoOnline(rule=rule).scoring_settings() == {"detection_rule": rule.to_dict(), "n_permutations": 200}
    assert PseudoOnline().rule == DetectionRule()  # None: the default rule
    with pytest.raises(dataclasses.FrozenInstanceError):
        CrossSubject().n_folds = 3


def test_descriptions_say_what_was_held_out_and_how():
    cross = CrossSubject().describe(SPEC, 3)
    # the text reports and summary.json carried before schemes were classes, word for word
    assert cross == (
        "Cross-subject: leave-one-subject-out; the held-out subject's data never touch training. 3 folds. Windows: "
        "0.4 s filter context + 0.6 s classified, scored 0.45, 0.5, 0.55 s after each stimulus (targets) and every "
        "0.5 s of normal driving at least 3 s from any stimulus or press (non-targets). Thresholds are chosen by "
        "each pipeline inside its training fold (inner cross-validation); test data never reach fitting or "
        "threshold selection. Re-centred pipelines receive the held-out subject's first 120 s of unlabelled EEG "
        "as reference, as a live session would calibrate; no labels.")
    assert "GroupKFold over subjects (2 folds)" in CrossSubject(n_folds=2).describe(SPEC, 2)
    within = WithinSubject(n_blocks=4, gap_s=2.5).describe(SPEC, 12)
    assert within.startswith("Within-subject: per subject 4 chronological blocks") and "gap of 2.5 s" in within
    assert "12 folds." in within and "raw window length" not in within
    # the subject's own first 120 s, not a held-out subject's
    assert within.endswith("Re-centred pipelines receive the subject's first 120 s of unlabelled EEG as reference in "
                           "every fold (EEG that the earliest blocks' folds test on); no labels.")
    assert f"gap of {SPEC.length_s:g} s (the raw window length)" in WithinSubject().describe(SPEC, 5)
    online = PseudoOnline(n_folds=2, step_s=0.1, rule=DetectionRule(k_consecutive=2, refractory_s=1.5))
    text = online.describe(SPEC, 2)
    assert text.startswith("Pseudo-online: trained as cross-subject (GroupKFold over subjects (2 folds)), then")
    assert "every 100 ms" in text and "for 2 consecutive step(s)" in text and "a 1.5 s refractory" in text
    assert text.endswith(cross[cross.index("Windows:"):])
    # the traces start after the held-out subject's calibration seconds, which the text must say
    assert "whole continuous recordings" not in text
    assert ("calibrated to the held-out subject on the first 120 s of its first recording (unlabelled EEG; those "
            "seconds are never scored in the traces, for any pipeline) and slides over the rest of its continuous "
            "recordings every 100 ms") in text


@pytest.mark.parametrize("make, message", [
    (lambda: WithinSubject(n_blocks=1), "n_blocks: expected an integer >= 2, got 1"),
    (lambda: WithinSubject(n_blocks=2.5), "n_blocks: expected an integer >= 2, got 2.5"),
    (lambda: WithinSubject(gap_s=-1.0), "gap_s: expected a finite number of seconds >= 0, got -1.0"),
    (lambda: WithinSubject(gap_s=float("inf")), "gap_s: expected a finite number of seconds >= 0, got inf"),
    (lambda: WithinSubject(gap_s="wide"), "gap_s: expected a finite number of seconds >= 0, got 'wide'"),
    (lambda: CrossSubject(n_folds=1), "n_folds: expected an integer >= 2, got 1"),
    (lambda: CrossSubject(n_folds=float("inf")), "n_folds: expected an integer >= 2, got inf"),
    (lambda: CrossSubject(n_permutations=True), "n_permutations: expected a positive integer, got True"),
    (lambda: PseudoOnline(step_s=0), "step_s: expected a positive finite number, got 0"),
    (lambda: PseudoOnline(rule={"k_consecutive": 2}), "rule: expected a DetectionRule, got dict"),
    (lambda: CrossSubject(n_permutations=0), "n_permutations: expected a positive integer, got 0"),
    (lambda: scheme_from_name("sideways"), "scheme: expected one of within, cross, online"),
    (lambda: scheme_from_name("cross", n_block=3), "scheme options: expected some of .*, got n_block"),
    (lambda: as_scheme(CrossSubject(n_folds=2), n_folds=2), r"n_folds: expected no n_folds beside a scheme object "
                                                            r"\(set it on the scheme object only\)"),
    (lambda: as_scheme(WithinSubject(), step_s=0.1), r"step_s: .*\(WithinSubject has no step_s\), got step_s=0\.1"),
])
def test_bad_scheme_settings_are_config_errors(make, message):
    with pytest.raises(ConfigError, match=message):
        make()


def test_scheme_from_name_takes_its_own_options_and_ignores_the_others():
    rule = DetectionRule(refractory_s=1.0)
    every = dict(n_blocks=3, gap_s=0.5, n_folds=2, step_s=0.1, rule=rule, n_permutations=7)
    assert scheme_from_name("within", **every) == WithinSubject(n_blocks=3, gap_s=0.5, n_permutations=7)
    assert scheme_from_name("cross", **every) == CrossSubject(n_folds=2, n_permutations=7)
    assert scheme_from_name("online", **every) == PseudoOnline(n_folds=2, step_s=0.1, rule=rule, n_permutations=7)
    scheme = PseudoOnline()
    assert as_scheme(scheme) is scheme and as_scheme("online") == scheme


def test_evaluate_refuses_options_beside_a_scheme_object_before_reading_data():
    with pytest.raises(ConfigError, match="n_blocks: expected no n_blocks beside a scheme object"):
        evaluate("/no/such/data", scheme=WithinSubject(n_blocks=3), n_blocks=3)


def _comparable(res):
    """Results and summary.json's text without wall-clock times and cache counts."""
    summary = {k: v for k, v in res.summary.items() if k not in ("runtime_s", "n_folds_computed", "n_folds_cached")}
    summary["pipelines"] = {n: {k: v for k, v in e.items() if k != "fit_s_per_fold"}
                            for n, e in summary["pipelines"].items()}
    return res.results.drop(columns=["fit_s", "score_s"]), json.dumps(strict_json(summary))


@pytest.mark.parametrize("name, options, scheme", [
    ("within", dict(n_blocks=3, gap_s=0.5), WithinSubject(n_blocks=3, gap_s=0.5, n_permutations=30)),
    ("online", dict(n_folds=3, step_s=0.1, rule=DetectionRule(k_consecutive=2)),
     PseudoOnline(n_folds=3, step_s=0.1, rule=DetectionRule(k_consecutive=2), n_permutations=30)),
])
def test_a_name_with_options_and_the_scheme_object_evaluate_alike(recordings, tmp_path, fake_train,  # noqa: F811
                                                                   name, options, scheme):
    kw = dict(pipelines=["lda-haufe"], n_jobs=1, progress=False, report=False)
    by_name = evaluate(recordings, scheme=name, out=tmp_path / "a", n_permutations=30, **options, **kw)
    by_object = evaluate(recordings, scheme=scheme, out=tmp_path / "a", **kw)
    # the same fold cache keys: the second run computed nothing
    assert by_object.summary["n_folds_computed"] == 0
    assert by_object.summary["n_folds_cached"] == by_name.summary["n_folds_computed"] > 0
    fresh = evaluate(recordings, scheme=scheme, out=tmp_path / "b", **kw)
    for other in (by_object, fresh):
        a, b = _comparable(by_name), _comparable(other)
        pd.testing.assert_frame_equal(a[0], b[0])
        assert a[1] == b[1]
    assert list(fresh.results.columns) == [*COLUMNS, *scheme.result_columns]
    assert fresh.summary["scheme"] == name and set(fresh.results["scheme"]) == {name}


def test_a_fold_of_many_subjects_gets_a_cache_file_name_within_limits(tmp_path):
    from bci_brake.evaluation.cache import FoldCache

    cache = FoldCache(tmp_path, "f" * 16)
    fold = "sub-" + "+".join(f"{i:03d}" for i in range(60))  # GroupKFold over 240 subjects
    cache.save("lda-haufe", "d" * 16, "cross", fold, {"auc": 0.7})
    assert cache.load("lda-haufe", "d" * 16, "cross", fold) == {"auc": 0.7}
    assert len(cache.path("lda-haufe", "d" * 16, "cross", fold).name) <= 125
    other = fold[:-3] + "999"  # shortened names keep distinct folds apart
    assert cache.path("lda-haufe", "d" * 16, "cross", other) != cache.path("lda-haufe", "d" * 16, "cross", fold)
    assert cache.path("lda-haufe", "d" * 16, "cross", "sub-01").name == "sub-01.json"  # short names as they were
    wide = "sub-" + "+".join(f"fahrer-{i:02d}-ä" for i in range(20))  # non-ASCII labels: the limit is in bytes
    assert len(cache.path("lda-haufe", "d" * 16, "cross", wide).name.encode()) <= 125
