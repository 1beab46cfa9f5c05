"""Platt scaling on inner folds, for classifiers whose scores are not probabilities.

MDM's ``predict_proba`` is a softmax of negative squared Riemannian distances to the class means: it ranks
windows well, but its scale depends on the matrix size and the spread of the data, so 0.5 means nothing in
particular. :class:`PlattCalibratedClassifier` fits ``p = sigmoid(a * logit(p_raw) + b)`` on out-of-fold scores
(Platt 1999), with class-balanced weights so that calibrated probabilities share the meaning of the other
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

from .splits import fit_estimator, inner_splits, predict_positive

_EPS = 1e-9


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, _EPS, 1 - _EPS)
    return np.log(p) - np.log1p(-p)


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

    Attributes
    ----------
    estimator_ : classifier
        `estimator` refitted on all data.
    a_, b_ : float
        Slope and intercept of the sigmoid on the logit of the raw probability.
    classes_ : ndarray, shape (2,)
    n_features_in_ : int
    """

    def __init__(self, estimator=None, n_splits: int = 5):
        self.estimator = estimator
        self.n_splits = n_splits

    def fit(self, X, y, groups=None):
        """Fit on out-of-fold scores, then refit `estimator` on everything.

        Parameters
        ----------
        X : ndarray, shape (n_windows, ...)
        y : ndarray, shape (n_windows,)
        groups : ndarray, shape (n_windows,), optional
            Subject of each window.
        """
        from sklearn.linear_model import LogisticRegression

        X, y = validate_data(self, X, y, allow_nd=True)
        check_classification_targets(y)
        self.classes_ = np.unique(y)
        if self.classes_.size != 2:
            raise ValueError(f"y: expected 2 classes, got {self.classes_.size}")
        if self.estimator is None:
            raise ValueError("estimator: expected a classifier, got None")
        y01 = (y == self.classes_[1]).astype(int)
        g = np.zeros(y.size) if groups is None else np.asarray(groups)
        oof = np.full(y.size, np.nan)
        for train, test in inner_splits(g, n_splits=self.n_splits, gap_s=0.0):
            if np.unique(y01[train]).size < 2:
                continue
            est = fit_estimator(clone(self.estimator), X[train], y01[train], groups=g[train])
            oof[test] = predict_positive(est, X[test], groups=None if groups is None else g[test])
        ok = ~np.isnan(oof)
        if np.unique(y01[ok]).size < 2:
            raise ValueError("y: expected both classes among the out-of-fold predictions, got one")
        sigmoid = LogisticRegression(C=1e4, class_weight="balanced").fit(_logit(oof[ok])[:, None], y01[ok])
        self.a_ = float(sigmoid.coef_[0, 0])
        self.b_ = float(sigmoid.intercept_[0])
        self.estimator_ = fit_estimator(clone(self.estimator), X, y01, groups=None if groups is None else g)
        return self

    def predict_proba(self, X, groups=None):
        """Calibrated probabilities, shape (n_windows, 2)."""
        check_is_fitted(self, "estimator_")
        X = validate_data(self, X, reset=False, allow_nd=True)
        z = self.a_ * _logit(predict_positive(self.estimator_, X, groups)) + self.b_
        p1 = 1.0 / (1.0 + np.exp(-z))
        return np.column_stack([1 - p1, p1])

    def predict(self, X, groups=None):
        """Class labels, shape (n_windows,)."""
        return self.classes_[(self.predict_proba(X, groups)[:, 1] >= 0.5).astype(int)]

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
