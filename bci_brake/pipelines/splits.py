"""Inner splits of training data that respect subjects or time, and group-aware fit/predict calls.

Windows of one subject overlap in time (four scored instants 50 ms apart per emergency, 1 s raw windows), so a
random split would put near-copies of a window on both sides and inflate every inner score. With at least three
subjects the folds are whole subjects (what cross-subject use needs); otherwise each subject's windows are cut
into consecutive blocks and training windows closer than ``gap_s`` to any held-out window are dropped.
"""

from __future__ import annotations

import inspect

import numpy as np

from ..validation import TooFewTargetsError

#: Fewest subjects for subject-wise folds; with fewer, folds are consecutive blocks in time.
MIN_GROUPS_FOR_SUBJECT_FOLDS = 3


def _far_from(t_train: np.ndarray, t_test: np.ndarray, gap_s: float) -> np.ndarray:
    """Mask of `t_train` entries at least `gap_s` from every entry of `t_test`."""
    if gap_s <= 0 or t_test.size == 0:
        return np.ones(t_train.shape, bool)
    ts = np.sort(t_test)
    pos = np.searchsorted(ts, t_train)
    left = np.abs(t_train - ts[np.clip(pos - 1, 0, ts.size - 1)])
    right = np.abs(ts[np.clip(pos, 0, ts.size - 1)] - t_train)
    return np.minimum(left, right) >= gap_s


def _blocks(groups: np.ndarray, n_blocks: int, y: np.ndarray | None) -> np.ndarray:
    """Block number (0..n_blocks-1) of each window: consecutive runs of each group's windows in array (time)
    order, cut per class when `y` is given so that every block holds both classes."""
    block = np.empty(groups.size, dtype=np.int64)
    for g in dict.fromkeys(groups.tolist()):
        idx = np.flatnonzero(groups == g)
        parts = [idx] if y is None else [idx[y[idx] == c] for c in np.unique(y[idx])]
        for part in parts:
            for k, chunk in enumerate(np.array_split(part, n_blocks)):
                block[chunk] = k
    return block


def _without_overlap(train: np.ndarray, test: np.ndarray, groups, times, gap_s) -> np.ndarray:
    if times is None:
        return train
    keep = np.ones(train.size, bool)
    for g in np.unique(groups[test]):
        tr_g = groups[train] == g
        keep[tr_g] = _far_from(times[train][tr_g], times[test][groups[test] == g], gap_s)
    return train[keep]


def inner_splits(groups, times=None, n_splits: int = 5, gap_s: float = 1.0,
                 y=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Folds for inner cross-validation.

    Parameters
    ----------
    groups : ndarray, shape (n_windows,)
        Subject of each window. With at least :data:`MIN_GROUPS_FOR_SUBJECT_FOLDS` subjects the folds are
        :class:`~sklearn.model_selection.GroupKFold` over subjects (``min(n_splits, n_subjects)`` folds).
    times : ndarray, shape (n_windows,), optional
        Scored instants (s); with fewer subjects, training windows of a subject within `gap_s` of one of its
        held-out windows are dropped from that fold's training part.
    n_splits : int
        Folds.
    gap_s : float
        Minimum distance (s) between training and held-out windows of a subject; at least the raw window length
        so that no two windows on different sides share a sample.
    y : ndarray, shape (n_windows,), optional
        Labels: time blocks are then cut per class (the k-th block of targets with the k-th block of
        non-targets), so every fold can be scored.

    Returns
    -------
    splits : list of (train_idx, test_idx)
    """
    groups = np.asarray(groups)
    times = None if times is None else np.asarray(times, dtype=float)
    n_groups = np.unique(groups).size
    if n_groups >= MIN_GROUPS_FOR_SUBJECT_FOLDS:
        from sklearn.model_selection import GroupKFold

        cv = GroupKFold(n_splits=min(n_splits, n_groups))
        return list(cv.split(np.zeros(groups.size), groups=groups))
    block = _blocks(groups, n_splits, None if y is None else np.asarray(y))
    out = []
    for k in range(n_splits):
        test = np.flatnonzero(block == k)
        train = _without_overlap(np.flatnonzero(block != k), test, groups, times, gap_s)
        out.append((train, test))
    return out


def out_of_fold(splits, y: np.ndarray, fit_score, what: str) -> np.ndarray:
    """Scores of every window from the fold that held it out: ``fit_score(train, test)`` returns the scores of
    ``test`` from a model fitted on ``train``.

    A fold whose training part holds one class stays unscored (NaN). Raises
    :class:`~bci_brake.validation.TooFewTargetsError` when the scored windows hold one class; `what` names the
    scores and the fit that needed them (e.g. "scores the Platt calibration").

    Parameters
    ----------
    splits : list of (train_idx, test_idx)
        :func:`inner_splits`.
    y : ndarray of int, shape (n_windows,)
    fit_score : callable

    Returns
    -------
    scores : ndarray, shape (n_windows,)
    """
    scores = np.full(y.size, np.nan)
    for train, test in splits:
        if np.unique(y[train]).size == 2:
            scores[test] = fit_score(train, test)
    if np.unique(y[np.isfinite(scores)]).size < 2:
        raise TooFewTargetsError(f"windows: expected both classes among the out-of-fold {what} fits on, "
                                 "got one; more emergencies (or recordings) are needed")
    return scores


def holdout_split(groups, times=None, valid_fraction: float = 0.2, gap_s: float = 1.0, random_state: int = 0):
    """One training / validation split (early stopping) by the rule of :func:`inner_splits`.

    With enough subjects, ``round(valid_fraction * n_subjects)`` randomly drawn subjects are held out (at least
    one, at most all but one); otherwise the last `valid_fraction` of each subject's windows, minus the training
    windows within `gap_s` of them.

    Returns
    -------
    train_idx, valid_idx : ndarray of int
    """
    groups = np.asarray(groups)
    uniq = np.array(list(dict.fromkeys(groups.tolist())), dtype=object)
    if uniq.size >= MIN_GROUPS_FOR_SUBJECT_FOLDS:
        rng = np.random.default_rng(random_state)
        n_valid = min(max(1, int(round(valid_fraction * uniq.size))), uniq.size - 1)  # one subject trains, at least
        held = rng.choice(uniq.size, size=n_valid, replace=False)
        valid_mask = np.isin(groups, uniq[held])
        return np.flatnonzero(~valid_mask), np.flatnonzero(valid_mask)
    valid_mask = np.zeros(groups.size, bool)
    for g in uniq:
        idx = np.flatnonzero(groups == g)
        n_valid = min(max(1, int(round(valid_fraction * idx.size))), max(idx.size - 1, 1))
        valid_mask[idx[-n_valid:]] = True
    times = None if times is None else np.asarray(times, dtype=float)
    valid = np.flatnonzero(valid_mask)
    return _without_overlap(np.flatnonzero(~valid_mask), valid, groups, times, gap_s), valid


def _accepts(method, name: str) -> bool:
    return name in inspect.signature(method).parameters


def fit_estimator(estimator, X, y, groups=None, times=None):
    """``estimator.fit(X, y)``, passing `groups` / `times` where its ``fit`` takes them."""
    kwargs = {}
    if groups is not None and _accepts(estimator.fit, "groups"):
        kwargs["groups"] = groups
    if times is not None and _accepts(estimator.fit, "times"):
        kwargs["times"] = times
    return estimator.fit(X, y, **kwargs)


def takes_groups(estimator) -> bool:
    """True when the estimator's ``predict_proba`` takes ``groups`` (per-subject re-centering)."""
    return _accepts(estimator.predict_proba, "groups")


def predict_positive(estimator, X, groups=None) -> np.ndarray:
    """Probability of class 1, shape (n,), passing `groups` where ``predict_proba`` takes them (per-subject
    re-centering of held-out subjects)."""
    if groups is not None and takes_groups(estimator):
        return estimator.predict_proba(X, groups=groups)[:, 1]
    return estimator.predict_proba(X)[:, 1]
