"""Splitters: no subject leaks across cross-subject folds, no time leaks across within-subject blocks."""

from __future__ import annotations

import numpy as np
import pytest

from bci_brake.evaluation.schemes import cross_subject_folds, train_test_distance_s, within_subject_folds
from bci_brake.validation import ConfigError, ValidationError
from bci_brake.windows import WindowSet, WindowSpec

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
