"""Train/test splits that cannot leak: chronological blocks within a subject, held-out subjects across them.

``within``
    Per subject, the windows in recording order are cut into ``n_blocks`` contiguous blocks holding about the
    same number of emergencies (block boundaries fall midway between emergencies, never through one). Block
    *k* is the test set; the training set is every other block of that subject *minus a gap*: a training
    window is dropped when its raw extent ``[t - length_s, t]`` comes closer than ``gap_s`` to the extent of
    any test window of the same recording. The default gap is the raw window length (``spec.length_s`` =
    context + window, 1 s), so between train and test lies at least one window's worth of data neither sees:
    filter context, overlapping neighbour windows and the other windows of a split trial cannot leak.
``cross``
    Leave-one-subject-out (:class:`sklearn.model_selection.LeaveOneGroupOut` on subjects), or
    :class:`~sklearn.model_selection.GroupKFold` with ``n_folds`` folds. A held-out subject's windows never
    reach fitting, threshold selection (done inside the training fold) or any re-centering.
``online``
    The ``cross`` folds; the test side is the held-out subject's whole continuous recordings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..validation import ConfigError, ValidationError
from ..windows import WindowSet

SCHEMES = ("within", "cross", "online")


@dataclass(frozen=True)
class Fold:
    """One train/test split of a window set.

    Attributes
    ----------
    scheme : str
        ``within``, ``cross`` or ``online``.
    name : str
        Stable identifier (cache key), e.g. ``sub-01_block-2`` or ``sub-03``.
    train, test : ndarray of int
        Indices into the window set, increasing.
    test_subjects : tuple of str
        Subjects scored in this fold.
    """

    scheme: str
    name: str
    train: np.ndarray
    test: np.ndarray
    test_subjects: tuple[str, ...]


def within_subject_folds(
    ws: WindowSet, segment: np.ndarray, n_blocks: int = 5, gap_s: float | None = None
) -> list[Fold]:
    """Chronological blocks per subject with a gap between training and test windows.

    Parameters
    ----------
    ws : WindowSet
        Event-locked windows of all subjects.
    segment : ndarray of int, shape (n_windows,)
        Recording of each window (windows of different recordings never overlap in time).
    n_blocks : int
        Blocks (folds) per subject, at least 2.
    gap_s : float, optional
        Minimum distance in seconds between the raw extents of training and test windows of the same recording;
        default ``ws.spec.length_s``.

    Returns
    -------
    folds : list of Fold
        ``n_blocks`` folds per subject, subjects in order of first appearance.
    """
    if int(n_blocks) != n_blocks or n_blocks < 2:
        raise ConfigError(f"n_blocks: expected an integer >= 2, got {n_blocks!r}")
    gap = ws.spec.length_s if gap_s is None else float(gap_s)
    if gap < 0:
        raise ConfigError(f"gap_s: expected >= 0, got {gap_s!r}")
    segment = _check_segment(ws, segment)
    length = ws.spec.length_s
    folds = []
    for subject in ws.subjects:
        idx = np.flatnonzero(ws.subject == subject)
        idx = idx[np.lexsort((ws.t[idx], segment[idx]))]  # recording order, then time
        block = _blocks(ws.y[idx], ws.t[idx], segment[idx], n_blocks, length, subject)
        for k in range(n_blocks):
            test = idx[block == k]
            train = idx[block != k]
            for seg in np.unique(segment[test]):
                t_test = ws.t[test[segment[test] == seg]]
                lo, hi = t_test.min() - length, t_test.max()
                t_tr = ws.t[train]
                near = (segment[train] == seg) & (t_tr > lo - gap) & (t_tr - length < hi + gap)
                train = train[~near]
            _require_classes(ws.y[train], f"sub-{subject} block {k} training windows")
            folds.append(Fold("within", f"sub-{subject}_block-{k}", np.sort(train), np.sort(test), (subject,)))
    return folds


def _blocks(y, t, seg, n_blocks, length, subject) -> np.ndarray:
    """Block number of each window (already in recording order) so each block holds ~equal emergencies."""
    pos = np.flatnonzero(y == 1)
    # consecutive target windows closer than a window length belong to one emergency
    new_trial = np.r_[True, (np.diff(t[pos]) > length) | (np.diff(seg[pos]) != 0)]
    trial_id = np.cumsum(new_trial) - 1
    n_trials = int(trial_id[-1] + 1) if pos.size else 0
    if n_trials < n_blocks:
        raise ValidationError(
            f"sub-{subject}: expected at least {n_blocks} emergencies for {n_blocks} within-subject blocks, "
            f"got {n_trials}"
        )
    trial_block = (np.arange(n_trials) * n_blocks) // n_trials
    first = np.array([pos[trial_id == i][0] for i in range(n_trials)])
    last = np.array([pos[trial_id == i][-1] for i in range(n_trials)])
    # block b starts midway between the last window of block b-1's final trial and block b's first trial
    starts = [0]
    for b in range(1, n_blocks):
        i = int(np.flatnonzero(trial_block == b)[0])
        starts.append((last[i - 1] + first[i]) // 2 + 1)
    return np.searchsorted(np.asarray(starts), np.arange(y.size), side="right") - 1


def cross_subject_folds(ws: WindowSet, n_folds: int | None = None, scheme: str = "cross") -> list[Fold]:
    """Held-out-subject folds.

    Parameters
    ----------
    ws : WindowSet
    n_folds : int, optional
        None (default): leave one subject out. An integer k: :class:`~sklearn.model_selection.GroupKFold`
        with k folds over subjects (2 <= k <= n_subjects).
    scheme : str
        Recorded in each fold (``cross`` or ``online``).

    Returns
    -------
    folds : list of Fold
    """
    from sklearn.model_selection import GroupKFold, LeaveOneGroupOut

    subjects = ws.subjects
    if len(subjects) < 2:
        raise ValidationError(f"subjects: expected at least 2 for a {scheme}-subject evaluation, got {len(subjects)}")
    if n_folds is None:
        splitter = LeaveOneGroupOut()
    elif int(n_folds) != n_folds or not 2 <= n_folds <= len(subjects):
        raise ConfigError(f"n_folds: expected an integer in 2..{len(subjects)} (subjects), got {n_folds!r}")
    else:
        splitter = GroupKFold(n_splits=int(n_folds))
    folds = []
    for train, test in splitter.split(ws.y, ws.y, groups=ws.subject):
        held = tuple(s for s in subjects if s in set(ws.subject[test]))
        _require_classes(ws.y[train], f"training windows without sub-{','.join(held)}")
        name = f"sub-{held[0]}" if len(held) == 1 else "sub-" + "+".join(held)
        folds.append(Fold(scheme, name, np.sort(train), np.sort(test), held))
    order = {s: i for i, s in enumerate(subjects)}
    return sorted(folds, key=lambda f: order[f.test_subjects[0]])


def train_test_distance_s(ws: WindowSet, segment: np.ndarray, fold: Fold) -> float:
    """Smallest distance in seconds between the raw extents of a training and a test window of one recording.

    ``inf`` when no recording contributes to both sides (e.g. held-out subjects); negative when some overlap.
    """
    segment = _check_segment(ws, segment)
    length = ws.spec.length_s
    best = np.inf
    for seg in np.intersect1d(segment[fold.train], segment[fold.test]):
        a = np.sort(ws.t[fold.train][segment[fold.train] == seg])
        b = np.sort(ws.t[fold.test][segment[fold.test] == seg])
        # nearest training end to each test end; extents [t - L, t] are L long, so distance = |Δt| - L
        i = np.searchsorted(a, b)
        after, before = a[np.minimum(i, a.size - 1)], a[np.maximum(i - 1, 0)]
        near = np.minimum(np.abs(after - b), np.abs(b - before))
        best = min(best, float(near.min() - length))
    return best


def _check_segment(ws: WindowSet, segment) -> np.ndarray:
    segment = np.asarray(segment)
    if segment.shape != (len(ws),):
        raise ValidationError(f"segment: expected one recording index per window ({len(ws)}), got {segment.shape}")
    return segment


def _require_classes(y: np.ndarray, what: str) -> None:
    if not ((y == 1).any() and (y == 0).any()):
        raise ValidationError(f"{what}: expected targets and non-targets, got classes {sorted(set(y.tolist()))}")


__all__ = ["SCHEMES", "Fold", "cross_subject_folds", "train_test_distance_s", "within_subject_folds"]
