"""Riemannian pipeline parts: batched Xdawn covariances and per-subject re-centering for cross-subject use.

:class:`BatchedXdawnCovariances` is pyRiemann's ``XdawnCovariances`` with the OAS estimate computed for all
windows in one vectorised pass (pyRiemann calls scikit-learn's ``oas`` once per window, ~1 ms each, which made
inner cross-validation on a cohort take many minutes); the result equals pyRiemann's to rounding. Training fits
with it and :func:`as_pyriemann` hands the fitted state to pyRiemann's own class before a model is kept, so saved
models hold only pyRiemann types (and fused scoring, :mod:`bci_brake.compiled.riemann`, recognises them).


Covariance matrices of different people sit in different regions of the SPD manifold (head shape, impedances,
cap placement). Re-centering maps each subject's Riemannian mean to the identity,
``C -> M^{-1/2} C M^{-1/2}``, so that what remains is the within-subject variation the classifier can share
across people (Zanini, Congedo, Jutten, Said & Berthoumieu 2018, IEEE TBME 65:1107; pyRiemann's
``transfer.TLCenter``). The mean is *unsupervised*: it uses the subject's windows without their labels, so a new
subject needs only some unlabelled driving, never a calibration session with emergencies.
"""

from __future__ import annotations

import numpy as np
from pyriemann.estimation import XdawnCovariances
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

from ..validation import ModelError, ValidationError


def oas_covariances(X: np.ndarray) -> np.ndarray:
    """OAS-shrunk covariance of each window, as :func:`sklearn.covariance.oas` computes it.

    Parameters
    ----------
    X : ndarray, shape (n_windows, n_channels, n_times)

    Returns
    -------
    C : ndarray, shape (n_windows, n_channels, n_channels)
    """
    n_channels, n_times = X.shape[-2:]
    Xc = X - X.mean(axis=-1, keepdims=True)
    emp = Xc @ np.swapaxes(Xc, -1, -2) / n_times
    if n_channels == 1:
        return emp
    alpha = np.mean(emp**2, axis=(-2, -1))
    mu = np.trace(emp, axis1=-2, axis2=-1) / n_channels
    num = alpha + mu**2
    den = (n_times + 1) * (alpha - mu**2 / n_channels)
    with np.errstate(divide="ignore", invalid="ignore"):
        shrinkage = np.where(den == 0, 1.0, np.minimum(num / den, 1.0))
    out = (1.0 - shrinkage)[:, None, None] * emp
    idx = np.arange(n_channels)
    out[:, idx, idx] += (shrinkage * mu)[:, None]
    return out


def signal_subspace(X: np.ndarray, rtol: float = 1e-10) -> np.ndarray | None:
    """Orthonormal basis of the channel space the data actually span, or None when they span all of it.

    A common-average reference leaves ``n_channels`` signals of rank ``n - 1`` (their sum is zero), and a
    bipolar or linked reference does the same along other directions. Xdawn's generalised eigenproblem
    ``eigh(C_evoked, C_signal)`` is singular there (stock pyRiemann raises ``LinAlgError`` with a sample
    covariance), or, with a shrunk covariance, ranks the null direction highly and returns filters that only
    pass rounding noise.

    Parameters
    ----------
    X : ndarray, shape (n_windows, n_channels, n_times)
    rtol : float
        Directions whose variance is below ``rtol`` times the largest are treated as absent.

    Returns
    -------
    basis : ndarray, shape (n_channels, rank), or None
    """
    n_channels = X.shape[1]
    Xc = X - X.mean(axis=-1, keepdims=True)
    C = np.einsum("nct,ndt->cd", Xc, Xc)
    evals, evecs = np.linalg.eigh(C)
    keep = evals > rtol * max(float(evals[-1]), np.finfo(float).tiny)
    if not keep.any():
        raise ValidationError("X: expected windows with signal, got constant windows on every channel")
    if keep.sum() == n_channels:
        return None
    return evecs[:, keep]


class BatchedXdawnCovariances(XdawnCovariances):
    """pyRiemann's :class:`~pyriemann.estimation.XdawnCovariances`, aware of the reference, with a vectorised
    OAS estimate.

    Same parameters and, on data of full rank, the same fit and results. On rank-deficient data (the common
    average reference of :class:`~bci_brake.preprocessing.Preprocessor`) Xdawn is solved in the subspace the
    data span (:func:`signal_subspace`) and its filters and patterns are mapped back to the channels, so no
    filter lies along the reference's null direction; the fitted state is still a plain pyRiemann ``Xdawn``.
    ``transform`` with ``estimator="oas"`` (and no extra estimator keywords) is computed in one batch; other
    estimators use pyRiemann's code.
    """

    def fit(self, X, y):
        """Fit the Xdawn filters and prototype responses.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_channels, n_times)
        y : ndarray, shape (n_windows,)
        """
        X = np.asarray(X, dtype=np.float64)
        basis = signal_subspace(X) if self.baseline_cov is None else None
        if basis is None:
            return super().fit(X, y)
        super().fit(np.einsum("cr,nct->nrt", basis, X), y)
        self.Xd_.filters_ = self.Xd_.filters_ @ basis.T  # filters @ X == reduced filters @ (basis.T @ X)
        self.Xd_.patterns_ = self.Xd_.patterns_ @ basis.T
        return self

    def transform(self, X):
        """Xdawn covariance matrices, shape (n_windows, n_components, n_components)."""
        if self.estimator != "oas" or self.kwds:
            return super().transform(X)
        X = np.asarray(X, dtype=np.float64)
        if self.applyfilters:
            X = self.Xd_.transform(X)
        P = np.broadcast_to(self.P_, (X.shape[0], *self.P_.shape))
        return oas_covariances(np.concatenate([P, X], axis=1))


def recenter(C: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Re-centre SPD matrices at `reference`: ``R^{-1/2} C R^{-1/2}``.

    Parameters
    ----------
    C : ndarray, shape (n_matrices, n, n)
    reference : ndarray, shape (n, n)
        SPD matrix mapped to the identity.

    Returns
    -------
    ndarray, shape (n_matrices, n, n)
    """
    from pyriemann.geometry.base import invsqrtm

    W = invsqrtm(reference)
    return W @ C @ W


def as_pyriemann(estimator):
    """Replace every :class:`BatchedXdawnCovariances` inside `estimator` by pyRiemann's ``XdawnCovariances``
    holding the same parameters and fitted state; containers are updated in place.

    Parameters
    ----------
    estimator : estimator
        A step, a :class:`~sklearn.pipeline.Pipeline`, or a meta-estimator of this package (its ``estimator``,
        ``covariances`` and ``classifier`` parameters and fitted counterparts are converted).

    Returns
    -------
    estimator : the converted estimator (a new object only when `estimator` itself was converted).
    """
    from sklearn.pipeline import Pipeline

    if type(estimator) is BatchedXdawnCovariances:
        stock = XdawnCovariances.__new__(XdawnCovariances)
        stock.__dict__.update(estimator.__dict__)
        return stock
    if isinstance(estimator, Pipeline):
        estimator.steps = [(name, as_pyriemann(step)) for name, step in estimator.steps]
        return estimator
    for attr in ("estimator", "estimator_", "covariances", "covariances_", "classifier", "classifier_"):
        if getattr(estimator, attr, None) is not None:
            setattr(estimator, attr, as_pyriemann(getattr(estimator, attr)))
    return estimator


class RecenteredClassifier(ClassifierMixin, BaseEstimator):
    """Covariances → per-subject re-centering → classifier.

    Parameters
    ----------
    covariances : transformer
        Maps windows to SPD matrices, e.g. ``Pipeline([("xdawncovariances", XdawnCovariances(4))])``; fitted
        (supervised) on all training windows.
    classifier : classifier
        Takes re-centred SPD matrices (e.g. ``TangentSpace`` + ``LogisticRegression``, or ``MDM``).
    metric : str
        Metric of the subject means (pyRiemann ``gmean``).

    Attributes
    ----------
    covariances_, classifier_ : fitted clones
    classes_ : ndarray, shape (2,)
    n_features_in_ : int
        Channels (or features) per window.
    reference_ : ndarray, shape (n, n)
        Mean covariance used to re-centre windows scored without `groups`: the training data's own mean when
        they came from one subject (or no `groups` were given), else set by :meth:`set_reference`. Absent
        until then.

    Notes
    -----
    Scoring a new subject needs that subject's unlabelled windows: call :meth:`set_reference` with them (a few
    minutes of driving) before :meth:`predict_proba`, or pass ``groups`` so that every group is re-centred at
    its own mean (what the inner cross-validation does with held-out subjects).
    """

    def __init__(self, covariances=None, classifier=None, metric: str = "riemann"):
        self.covariances = covariances
        self.classifier = classifier
        self.metric = metric

    def fit(self, X, y, groups=None):
        """Fit the covariance step on all windows, re-centre each group at its own mean, fit the classifier.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_channels, n_times)
            Preprocessed windows (or whatever `covariances` takes).
        y : ndarray, shape (n_windows,)
        groups : ndarray, shape (n_windows,), optional
            Subject of each window; None = one subject.
        """
        X, y = validate_data(self, X, y, allow_nd=True)
        check_classification_targets(y)
        if self.covariances is None or self.classifier is None:
            raise ValueError("covariances and classifier: expected estimators, got None")
        groups = np.zeros(len(y)) if groups is None else np.asarray(groups)
        self.covariances_ = clone(self.covariances).fit(X, y)
        C, means = self._recenter_groups(self.covariances_.transform(X), groups)
        self.classifier_ = clone(self.classifier).fit(C, y)
        self.classes_ = self.classifier_.classes_
        if hasattr(self, "reference_"):
            del self.reference_
        if len(means) == 1:  # one subject: the model is for that subject and scores it without more data
            self.reference_ = next(iter(means.values()))
        return self

    def _recenter_groups(self, C, groups):
        """Re-centre each group at its own mean; returns the matrices and ``{group: mean}``."""
        from pyriemann.geometry.mean import gmean

        out = np.empty_like(C)
        means = {}
        for g in np.unique(groups):
            m = groups == g
            means[g] = gmean(C[m], metric=self.metric)
            out[m] = recenter(C[m], means[g])
        return out, means

    @property
    def needs_reference(self) -> bool:
        """True when scoring without `groups` needs :meth:`set_reference` first."""
        check_is_fitted(self, "classifier_")
        return not hasattr(self, "reference_")

    def set_reference(self, X):
        """Use the mean covariance of `X` (unlabelled windows of the subject to be scored) from now on.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_channels, n_times)
            Preprocessed windows; more windows give a steadier mean (a minute of driving is plenty).
        """
        from pyriemann.geometry.mean import gmean

        check_is_fitted(self, "classifier_")
        X = validate_data(self, X, reset=False, allow_nd=True)
        self.reference_ = gmean(self.covariances_.transform(X), metric=self.metric)
        return self

    def _transform(self, X, groups):
        check_is_fitted(self, "classifier_")
        X = validate_data(self, X, reset=False, allow_nd=True)
        C = self.covariances_.transform(X)
        if groups is not None:
            return self._recenter_groups(C, np.asarray(groups))[0]
        if not hasattr(self, "reference_"):
            raise ModelError(
                "recentered model: expected a reference of the scored subject, got none; call "
                "set_reference(unlabelled windows of that subject) before scoring"
            )
        return recenter(C, self.reference_)

    def predict_proba(self, X, groups=None):
        """Probabilities, shape (n_windows, 2); `groups` re-centres each group at its own mean."""
        C = self._transform(X, groups)
        return self.classifier_.predict_proba(C)

    def predict(self, X, groups=None):
        """Class labels, shape (n_windows,)."""
        proba = self.predict_proba(X, groups)
        return self.classes_[np.argmax(proba, axis=1)]

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.three_d_array = True
        return tags
