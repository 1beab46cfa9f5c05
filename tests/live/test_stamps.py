"""Dropouts within the jitter tolerance found from the stamps (no LSL: stamps made up sample by sample)."""

from __future__ import annotations

import numpy as np
import pytest

from bci_brake.live.stamps import StampSteps

SFREQ = 200.0


def _place(n, drops=(), jitter=0.0, ppm=0.0, pull=10, seed=0):
    """Samples 0..n-1 less `drops` ((start, count) pairs) sent in blocks of 10 with block jitter uniform in
    [0, `jitter`) samples and a rate `ppm` off the nominal one, pulled `pull` at a time and placed one after another
    but for the lost samples StampSteps finds. Returns (true index, place) of each sample sent and the gaps found."""
    keep = np.ones(n, bool)
    for a, k in drops:
        keep[a : a + k] = False
    idx = np.flatnonzero(keep)
    blocks = np.random.default_rng(seed).uniform(0, jitter, n // 10 + 1)
    u = idx * (1 + ppm * 1e-6) + blocks[idx // 10]
    steps = StampSteps(settle_n=round(0.25 * SFREQ), tau_n=round(10 * SFREQ))
    placed, gaps, nxt, i = np.empty(idx.size, np.int64), [], 0, 0
    while i < idx.size:
        hi = min(i + pull, idx.size)
        while i < hi:
            positions = nxt + np.arange(hi - i)
            j, k = steps.step(u[i:hi], positions)
            placed[i : i + j] = positions[:j]
            nxt, i = nxt + j, i + j
            if k:
                gaps.append((nxt, k))
                nxt += k
    return idx, placed, gaps


@pytest.mark.parametrize("pull", [10, 10**5])
def test_dropouts_without_jitter_are_found_where_they_happened(pull):
    drops = [(a, 3) for a in range(1000, 6000, 500)]
    idx, placed, gaps = _place(6400, drops, pull=pull)
    assert len(gaps) == 10 and sum(k for _, k in gaps) == 30
    err = placed - idx
    assert err[-1] == 0
    # pulled in one go, each at its place; pulled in real time, the samples pulled before a step is sure (a
    # quarter second) keep their places, 3 early, and the rest are placed right
    assert np.abs(err).max() == (0 if pull > 6400 else 3)
    if pull > 6400:
        assert [a for a, _ in gaps] == [a for a, _ in drops]


def test_jitter_alone_is_no_dropout_and_neither_is_a_rate_a_little_off():
    for kw in ({"n": 120_000, "jitter": 1.6}, {"n": 720_000, "ppm": 100.0}, {"n": 720_000, "ppm": -100.0}):
        idx, placed, gaps = _place(**kw)
        assert gaps == [] and (placed == idx).all(), kw


def test_dropouts_beside_jitter_leave_no_drift():
    # 3 samples every 15 s, with blocks 0-8 ms late: each dropout is measured to within the jitter, and the error
    # never adds up
    drops = [(a, 3) for a in range(1000, 118_000, 3000)]
    idx, placed, gaps = _place(120_000, drops, jitter=1.6)
    assert len(gaps) >= 0.9 * len(drops) and abs(sum(k for _, k in gaps) - 3 * len(drops)) <= 3
    assert np.abs(placed - idx).max() <= 5
