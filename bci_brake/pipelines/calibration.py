"""Platt scaling on inner folds, for classifiers whose scores are not probabilities.

MDM's ``predict_proba`` is a softmax of negative squared Riemannian distances to the class means: it ranks
windows well, but its scale depends on the matrix size and the spread of the data, so 0.5 means nothing in
particular. :class:`PlattCalibratedClassifier` fits ``p = sigmoid(a * logit(p_raw) + b)`` on out-of-fold scores
(Platt 1999: Newton's method on the cross-entropy against the smoothed targets ``(N+ + 1) / (N+ + 2)`` and
``1 / (N- + 2)``, which keeps the fit finite when the scores separate the classes), with class-balanced weights so
that calibrated probabilities share the meaning of the other
pipelines' (class-balanced LR, LDA with equal priors, class-weighted CNN loss): the posterior under equal class
priors. Unlike :class:`sklearn.calibration.CalibratedClassifierCV`, the folds follow subjects (``groups``) or
time, never a random shuffle of overlapping windows.
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.utils.metaestimators import available_if
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

from ..log_odds import logit
from .splits import fit_estimator, inner_splits, out_of_fold, predict_positive

_EPS = 1e-9
#: Smallest slope of the fitted sigmoid: calibration stays strictly increasing in the raw score.
MIN_SLOPE = 1e-3


def fit_sigmoid(score: np.ndarray, y: np.ndarray, max_iter: int = 100) -> tuple[float, float]:
    """Platt scaling: ``(a, b)`` minimising the class-balanced cross-entropy of ``sigmoid(a * score + b)``.

    Parameters
    ----------
    score : ndarray, shape (n,)
        Uncalibrated scores (here the logit of the raw probability).
    y : ndarray of {0, 1}, shape (n,)
        Both classes must occur.

    Returns
    -------
    a, b : float
        ``a >= MIN_SLOPE``: the calibration never reverses the ranking of the scores.
    """
    from scipy.special import expit

    score = np.asarray(score, dtype=float)
    y = np.asarray(y).astype(bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    target = np.where(y, (n_pos + 1.0) / (n_pos + 2.0), 1.0 / (n_neg + 2.0))
    w = np.where(y, 0.5 / n_pos, 0.5 / n_neg)  # each class weighs one half

    def loss(a, b):
        z = a * score + b
        return float(np.sum(w * (np.logaddexp(0, z) - target * z)))

    def newton(a, b, fit_slope):
        current = loss(a, b)
        for _ in range(max_iter):
            p = expit(a * score + b)
            r = w * (p - target)
            h = w * p * (1 - p)
            if fit_slope:
                grad = np.array([r @ score, r.sum()])
                hess = np.array([[h @ score**2, h @ score], [h @ score, h.sum()]]) + 1e-12 * np.eye(2)
                step = np.linalg.solve(hess, grad)
            else:
                step = np.array([0.0, r.sum() / (h.sum() + 1e-12)])
            lam = 1.0
            while lam > 1e-10 and loss(a - lam * step[0], b - lam * step[1]) > current:
                lam /= 2
            a, b = a - lam * step[0], b - lam * step[1]
            new = loss(a, b)
            if current - new < 1e-14:
                break
            current = new
        return a, b

    a, b = newton(0.0, 0.0, fit_slope=True)
    if a < MIN_SLOPE:
        # scores that rank held-out windows backwards carry no usable information: calibrate them to an almost
        # constant probability, but never reverse the classifier's ranking
        a, b = newton(MIN_SLOPE, b, fit_slope=False)
    return float(a), float(b)


def _base_has(name: str):
    return lambda self: hasattr(self.estimator_, name)


class PlattCalibratedClassifier(ClassifierMixin, BaseEstimator):
    """A binary classifier followed by a sigmoid fitted on its out-of-fold scores.

    Parameters
    ----------
    estimator : classifier
        Any binary classifier with ``predict_proba``; its ``fit`` / ``predict_proba`` may take ``groups``.
    n_splits : int
        Inner folds for the out-of-fold scores (subject-wise with at least three groups, else consecutive
        blocks; see :func:`~bci_brake.pipelines.splits.inner_splits`).
    gap_s : float
        With time blocks, training windows within `gap_s` (s) of a held-out window of their subject are left
        out of that fold (when ``fit`` gets ``times``), so overlapping windows cannot flatter the sigmoid.

    Attributes
    ----------
    estimator_ : classifier
        `estimator` refitted on all data.
    a_, b_ : float
        Slope and intercept of the sigmoid on the logit of the raw probability.
    classes_ : ndarray, shape (2,)
    n_features_in_ : int
    """

    def __init__(self, estimator=None, n_splits: int = 5, gap_s: float = 1.0):
        self.estimator = estimator
        self.n_splits = n_splits
        self.gap_s = gap_s

    def fit(self, X, y, groups=None, times=None):
        """Fit on out-of-fold scores, then refit `estimator` on everything.

        Parameters
        ----------
        X : ndarray, shape (n_windows, ...)
        y : ndarray, shape (n_windows,)
        groups : ndarray, shape (n_windows,), optional
            Subject of each window.
        times : ndarray, shape (n_windows,), optional
            Scored instant of each window (s), for the gap between time blocks.
        """
        X, y = validate_data(self, X, y, allow_nd=True)
        check_classification_targets(y)
        self.classes_ = np.unique(y)
        if self.classes_.size == 1:
            raise ValueError("y: expected 2 classes, got one class")
        if self.classes_.size > 2:
            raise ValueError(f"y: expected 2 classes, got {self.classes_.size}. Only binary classification is "
                             "supported.")
        if self.estimator is None:
            raise ValueError("estimator: expected a classifier, got None")
        y01 = (y == self.classes_[1]).astype(int)
        g = np.zeros(y.size) if groups is None else np.asarray(groups)
        t = None if times is None else np.asarray(times, dtype=float)

        def fit_score(train, test):
            est = fit_estimator(clone(self.estimator), X[train], y01[train], groups=g[train],
                                times=None if t is None else t[train])
            return predict_positive(est, X[test], groups=None if groups is None else g[test])

        oof = out_of_fold(inner_splits(g, t, n_splits=self.n_splits, gap_s=self.gap_s, y=y01), y01, fit_score,
                          "scores the Platt calibration")
        ok = ~np.isnan(oof)
        self.a_, self.b_ = fit_sigmoid(logit(oof[ok], _EPS), y01[ok])
        self.estimator_ = fit_estimator(clone(self.estimator), X, y01, groups=None if groups is None else g, times=t)
        return self

    def predict_proba(self, X, groups=None):
        """Calibrated probabilities, shape (n_windows, 2)."""
        check_is_fitted(self, "estimator_")
        X = validate_data(self, X, reset=False, allow_nd=True)
        z = self.a_ * logit(predict_positive(self.estimator_, X, groups), _EPS) + self.b_
        p1 = 1.0 / (1.0 + np.exp(-z))
        return np.column_stack([1 - p1, p1])

    def predict(self, X, groups=None):
        """Class labels, shape (n_windows,)."""
        p1 = self.predict_proba(X, groups)[:, 1]
        return self.classes_[(p1 >= 0.5).astype(int)]

    @available_if(_base_has("set_reference"))
    def set_reference(self, X):
        """Forward to the base estimator's ``set_reference`` (re-centered pipelines)."""
        self.estimator_.set_reference(X)
        return self

    @property
    def needs_reference(self) -> bool:
        """True when the base estimator needs :meth:`set_reference` before scoring."""
        check_is_fitted(self, "estimator_")
        return bool(getattr(self.estimator_, "needs_reference", False))

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.classifier_tags.multi_class = False
        tags.input_tags.three_d_array = True
        return tags
