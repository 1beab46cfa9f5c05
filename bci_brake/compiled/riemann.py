"""Fast scoring: the Riemannian pipelines compiled into a few batched BLAS / LAPACK calls.

:func:`compile_fast_path` turns a fitted :class:`~bci_brake.preprocessing.Preprocessor` and a fitted stock
pyRiemann pipeline into a :class:`FastScorer`, a function from raw windows to ``p_brake`` equal to
``estimator.predict_proba(preprocessor.transform(X))[:, 1]`` to rounding (~1e-15), at a fraction of the cost:

* **Fused linear front end.** Preprocessing is one per-channel matrix ``M`` (n_times, n_out) plus the common
  average reference ``R = I - 11ᵀ/n``; the Xdawn filters ``F`` are a spatial matrix. The filtered part of the
  super-trial is therefore ``(F R) X M``: each raw window is reduced to its few Xdawn components first
  (8×60 · 60×n_times) and only those are filtered (· n_times×n_out), instead of filtering all 60 channels. The
  covariance's centring over time is folded into ``M``.
* **Block covariances.** The prototype block of every super-trial covariance is a constant; only the
  prototype × signal and signal × signal blocks are computed. The shrinkage of ``oas`` / ``lwf`` is
  scikit-learn's formula evaluated for all windows at once.
* **Tangent space and linear model fused.** ``w · upper(log(Cref^-1/2 C Cref^-1/2))`` equals
  ``Σ_k log λ_k · v_kᵀ W v_k`` with ``(λ, V)`` the eigen-decomposition of ``Gᵀ C G`` and ``W`` the symmetric
  matrix of the upper-triangle weights (√2 off the diagonal), so one batched ``eigh`` replaces ``logm``,
  ``upper`` and the dot product. ``G`` folds the tangent-space reference with any congruence before it
  (per-subject re-centering, pyRiemann ``Whitening``); a ``StandardScaler`` before the classifier is folded
  into ``W`` and the intercept.
* **MDM** distances come from batched eigenvalues of ``H_kᵀ C H_k`` with ``H_k`` the inverse Cholesky factor
  of class mean k (precomputed), followed by pyRiemann's softmax of ``-d²``.
* **Many windows of one recording** (:meth:`FastScorer.continuous`): the Xdawn components of the whole
  recording are computed once (``A @ data``, a few rows instead of 60 channels), so overlapping windows share
  the spatial filtering and each window only costs its per-component preprocessing product.

Windows run in chunks of :data:`CHUNK`; every matrix product is per window (small enough for OpenBLAS to run
it on the calling thread) and chunks are spread over :func:`~bci_brake.threads.chunk_workers`
threads. Anything not recognised exactly (other covariance estimators or metrics, ``tsupdate``, extra keyword
options, unknown steps, subclasses that may override ``transform``) compiles to ``None`` and the caller keeps
the stock path.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.special import expit

from .. import threads
from ..preprocessing import Preprocessor, window_quality
from ..validation import ValidationError, check_window_ends

#: Windows per chunk: amortises the per-call overhead of the ~40 NumPy calls a chunk takes (throughput is flat
#: from 16 to 64 on 60×280 windows) while keeping a chunk's float64 temporaries at a few MB.
CHUNK = 32
#: Samples per block when a recording is reduced to its Xdawn components (bounds float64 temporaries).
_BLOCK = 1 << 16
#: Covariance estimators of pyRiemann's ``covariances`` reproduced exactly.
ESTIMATORS = ("scm", "cov", "oas", "lwf")

Back = Callable[[np.ndarray], np.ndarray]


def compile_fast_path(preprocessor, estimator, n_times: int) -> FastScorer | None:
    """Compile preprocessing plus a fitted Riemannian pipeline into one batched scoring function.

    Supported estimators (everything fitted): a :class:`sklearn.pipeline.Pipeline` of pyRiemann
    ``XdawnCovariances`` (estimator ``scm``, ``cov``, ``oas`` or ``lwf``, with or without ``applyfilters``), any
    number of pyRiemann ``Whitening`` steps, then either ``TangentSpace`` (``riemann`` map, no ``tsupdate``),
    optional ``StandardScaler`` steps and a binary ``LogisticRegression`` or ``LinearDiscriminantAnalysis``, or
    ``MDM`` (``riemann`` distance); the same steps split by a
    :class:`~bci_brake.pipelines.riemann.RecenteredClassifier` that has a reference; any of these inside a
    :class:`~bci_brake.pipelines.calibration.PlattCalibratedClassifier`.

    Parameters
    ----------
    preprocessor : Preprocessor
        The bundle's fitted preprocessor (raw windows → model input).
    estimator : sklearn estimator
        The fitted classifier that takes the preprocessed windows.
    n_times : int
        Raw window length in samples the scorer is compiled for.

    Returns
    -------
    scorer : FastScorer or None
        ``scorer(X)`` maps raw windows, ndarray (n_windows, n_channels, n_times) float32 or float64 in volts
        (already validated), to the probability of class ``classes_[1]``, ndarray (n_windows,) float64, equal
        to ``estimator.predict_proba(preprocessor.transform(X))[:, 1]`` within 1e-9. ``None`` when the
        estimator holds a step this module does not reproduce exactly; the caller then uses the stock path.
    """
    if type(preprocessor) is not Preprocessor or preprocessor.reference not in ("average", None):
        return None
    if int(n_times) < preprocessor.min_raw_samples():
        return None
    operator = preprocessor.linear_operator(int(n_times))
    parts = _compile(estimator, operator, preprocessor.reference == "average")
    return None if parts is None else FastScorer(*parts, preprocessor=preprocessor)


def compile_fast_classifier(estimator, n_out: int) -> FastClassifier | None:
    """The classifier part alone: preprocessed windows → probability, for callers that preprocess anyway.

    Parameters
    ----------
    estimator : sklearn estimator
        As for :func:`compile_fast_path`.
    n_out : int
        Samples per preprocessed window.

    Returns
    -------
    classifier : FastClassifier or None
        ``classifier(Xp)`` maps preprocessed windows (n, n_channels, n_out) to
        ``estimator.predict_proba(Xp)[:, 1]`` within 1e-9; ``None`` for unsupported estimators.
    """
    parts = _compile(estimator, None, False, n_out)
    return None if parts is None else FastClassifier(*parts)


class FastClassifier:
    """Compiled Riemannian classifier on preprocessed windows (n, n_channels, n_out) → ``p`` (n,).

    Built by :func:`compile_fast_classifier`; holds only precomputed arrays, so calls do no validation beyond
    the shape.
    """

    def __init__(self, front: _XdawnFront, back: Back):
        self.front = front
        self.back = back
        self.n_channels = front.A.shape[1]
        self.n_times = front.n_in

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Probability of brake intention.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_channels, n_times)
            Windows in volts, float32 or float64: raw for :class:`FastScorer`, preprocessed for
            :class:`FastClassifier`.

        Returns
        -------
        p : ndarray, shape (n_windows,), float64
        """
        self._check_shape(X)
        return _concat(self._chunks(X, self._proba_of(X, self.front.project)))

    def _check_shape(self, X: np.ndarray) -> None:
        if X.ndim != 3 or X.shape[1] != self.n_channels or X.shape[2] != self.n_times:
            raise ValidationError(
                f"windows: expected shape (n, {self.n_channels}, {self.n_times}), got {tuple(X.shape)}"
            )

    def _proba_of(self, X: np.ndarray, project: Callable[[np.ndarray], np.ndarray]) -> Callable[[int], np.ndarray]:
        """Chunk start → ``back(covariances(project(X[lo : lo + CHUNK])))``."""
        front, back = self.front, self.back
        return lambda lo: back(front.covariances(project(X[lo : lo + CHUNK])))

    @staticmethod
    def _chunks(X: np.ndarray, fn: Callable[[int], object]) -> list:
        """``fn`` of every chunk start of the first axis of `X`, in order, on the chunk workers."""
        n = X.shape[0]
        starts = range(0, n, CHUNK)
        workers = threads.chunk_workers() if n > CHUNK else 1
        if workers == 1:
            return [fn(lo) for lo in starts]
        return list(threads.executor(workers).map(fn, starts))


class FastScorer(FastClassifier):
    """Compiled scorer of one bundle: raw windows, or one recording and window ends, → ``p_brake``.

    Built by :func:`compile_fast_path`.
    """

    def __init__(self, front: _XdawnFront, back: Back, preprocessor: Preprocessor):
        super().__init__(front, back)
        self.preprocessor = preprocessor

    def score(self, X: np.ndarray, n_eeg: int) -> tuple[np.ndarray, np.ndarray]:
        """Probabilities and window quality of raw windows in one pass over them.

        Each chunk of windows is scored as by :meth:`__call__` (the same bits) and, while it is in cache,
        preprocessed on all channels with the preprocessor's own operator for the artifact rule
        (:func:`~bci_brake.preprocessing.window_quality`); no second preprocessing pass over the batch.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_channels, n_times)
            Raw windows in volts, float32 or float64 (already validated).
        n_eeg : int
            EEG rows (the first ones): the artifact rule reads EEG amplitudes only.

        Returns
        -------
        p : ndarray, shape (n_windows,), float64
        quality : ndarray of str, shape (n_windows,)
            ``"ok"`` or ``"artifact"``.
        """
        self._check_shape(X)
        proba = self._proba_of(X, self.front.project)
        pre = self.preprocessor

        def chunk(lo: int) -> tuple[np.ndarray, np.ndarray]:
            Xc = X[lo : lo + CHUNK]
            return proba(lo), window_quality(pre.transform(Xc)[:, :n_eeg], Xc)

        parts = self._chunks(X, chunk)
        return _concat([p for p, _ in parts]), _concat([q for _, q in parts])

    def continuous(self, data: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Probabilities for many windows of one recording; equal to calling the scorer on the cut windows.

        The recording is reduced to its few Xdawn components once (``A @ data``), so overlapping windows share
        that work; each window then only needs the per-component preprocessing operator.

        Parameters
        ----------
        data : ndarray, shape (n_channels, n_samples)
            Raw EEG in volts, float32 or float64.
        ends : ndarray of int, shape (n_windows,)
            Sample index of each window's last sample (the scored instant).

        Returns
        -------
        p : ndarray, shape (n_windows,), float64
        """
        if data.ndim != 2 or data.shape[0] != self.n_channels:
            raise ValidationError(
                f"data: expected shape ({self.n_channels}, n_samples), got {tuple(data.shape)}"
            )
        ends = check_window_ends(ends, self.n_times, data.shape[1])
        if ends.size == 0:
            return np.empty(0)
        starts = ends - (self.n_times - 1)
        Z = np.empty((self.front.f, data.shape[1]))
        for lo in range(0, data.shape[1], _BLOCK):  # bounded float64 temporaries for float32 recordings
            np.matmul(self.front.A, data[:, lo : lo + _BLOCK], out=Z[:, lo : lo + _BLOCK])
        # (n_starts, n_components, n_times) view; indexing it with a chunk of starts copies C-contiguously
        view = np.lib.stride_tricks.sliding_window_view(Z, self.n_times, axis=1).transpose(1, 0, 2)
        return _concat(self._chunks(starts, self._proba_of(starts, lambda s: self.front.filter(view[s]))))


def _concat(parts: list[np.ndarray]) -> np.ndarray:
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _compile(estimator, operator: np.ndarray | None, average_reference: bool, n_out: int | None = None):
    """``(front, back)`` of a supported estimator, or None.

    `operator` (n_times, n_out) is the preprocessing map of raw windows and `average_reference` its
    re-referencing; ``operator=None`` compiles for preprocessed windows of `n_out` samples.
    """
    flat = _flatten(estimator)
    if flat is None:
        return None
    steps, platt = flat
    if len(steps) < 2:
        return None
    front = _xdawn_front(steps[0], operator, average_reference, n_out)
    if front is None:
        return None
    G, rest = _congruences(steps[1:], front.p)
    if G is None or not rest:
        return None
    back = _ts_linear_back(rest, G) or _mdm_back(rest, G)
    if back is None:
        return None
    if platt is not None:
        back = _platt(back, *platt)
    return front, back


# -- estimator → flat list of steps ----------------------------------------------------------------------------
class _Recenter:
    """The congruence ``C → W C W`` of a fitted RecenteredClassifier (W = reference^-1/2)."""

    def __init__(self, reference: np.ndarray):
        from pyriemann.geometry.base import invsqrtm

        self.filters_ = invsqrtm(np.asarray(reference, dtype=np.float64))


def _flatten(estimator) -> tuple[list, tuple[float, float, float] | None] | None:
    """Steps of a fitted estimator, wrappers removed, and the Platt ``(a, b, clip)`` when calibrated."""
    from sklearn.pipeline import Pipeline

    from ..pipelines import calibration
    from ..pipelines.riemann import RecenteredClassifier

    platt = None
    if type(estimator) is calibration.PlattCalibratedClassifier:
        if not hasattr(estimator, "estimator_"):
            return None
        platt = (float(estimator.a_), float(estimator.b_), calibration._EPS)
        estimator = estimator.estimator_

    def steps_of(est):
        if type(est) is not Pipeline:
            return None
        return [s for _, s in est.steps if s not in (None, "passthrough")]

    if type(estimator) is RecenteredClassifier:
        if not hasattr(estimator, "classifier_") or not hasattr(estimator, "reference_"):
            return None  # no reference yet: the stock path raises the error that explains it
        head, tail = steps_of(estimator.covariances_), steps_of(estimator.classifier_)
        if head is None or tail is None:
            return None
        return [*head, _Recenter(estimator.reference_), *tail], platt
    steps = steps_of(estimator)
    return None if steps is None else (steps, platt)


# -- front end: raw windows → Xdawn super-trial covariances ---------------------------------------------------
class _XdawnFront:
    """Precomputed operators of XdawnCovariances after preprocessing, and the batched covariances.

    Parameters
    ----------
    A : ndarray, shape (n_components, n_channels)
        Spatial map of raw windows: the Xdawn filters after the reference (the reference alone without
        ``applyfilters``).
    M : ndarray, shape (n_times, n_out) or None
        Preprocessing operator with the covariance's centring over time folded in, times `scale`; None for
        preprocessed input (centred and scaled directly).
    P : ndarray, shape (n_proto, n_out)
        Centred prototypes times `scale`.
    scale : float
        ``1 / sqrt(denominator)`` of the covariance estimator, so that ``C = Z Zᵀ`` on scaled rows.
    estimator : {"scm", "cov", "oas", "lwf"}
    """

    def __init__(self, A, M, P, scale, estimator):
        self.A, self.M, self.P, self.scale = A, M, P, scale
        self.PT = np.ascontiguousarray(P.T)
        self.k, self.f = P.shape[0], A.shape[0]
        self.p = self.k + self.f
        self.n_out = P.shape[1]
        self.n_in = self.n_out if M is None else M.shape[0]
        self.Cpp = P @ P.T
        self.pcol2 = (P**2).sum(axis=0)  # prototype part of each time sample's squared norm, (n_out,)
        self.estimator = estimator
        self.diag = np.arange(self.p)

    def project(self, X: np.ndarray) -> np.ndarray:
        """Windows (n, n_channels, n_in) → centred, scaled components (n, n_components, n_out)."""
        # per-window products (stacked matmul): small enough for OpenBLAS to run them on the calling thread
        return self.filter(np.matmul(self.A, X))  # float64 even for float32 X (exact cast)

    def filter(self, Y: np.ndarray) -> np.ndarray:
        """Components of windows (n, n_components, n_in) → centred, scaled (n, n_components, n_out)."""
        if self.M is None:
            return (Y - Y.mean(axis=-1, keepdims=True)) * self.scale
        return np.matmul(Y, self.M)

    def covariances(self, Y: np.ndarray) -> np.ndarray:
        """Super-trial covariances (n, p, p) from centred, scaled components Y (n, n_components, n_out)."""
        n, k = Y.shape[0], self.k
        C = np.empty((n, self.p, self.p))
        C[:, :k, :k] = self.Cpp
        np.matmul(Y, Y.transpose(0, 2, 1), out=C[:, k:, k:])
        cross = np.matmul(Y, self.PT)  # (n, n_components, n_proto)
        C[:, k:, :k] = cross
        C[:, :k, k:] = cross.transpose(0, 2, 1)
        if self.estimator == "oas":
            self._oas(C)
        elif self.estimator == "lwf":
            self._lwf(C, Y)
        return C

    def _shrink(self, C, shrinkage, mu):
        C *= (1.0 - shrinkage)[:, None, None]
        C[:, self.diag, self.diag] += (shrinkage * mu)[:, None]

    def _oas(self, C):
        # sklearn.covariance.OAS: alpha = mean(S²), mu = tr(S)/p, s = min(num/den, 1), s = 1 where den == 0
        p, t = self.p, self.n_out
        mu = C[:, self.diag, self.diag].sum(axis=1) / p
        alpha = np.einsum("nij,nij->n", C, C) / p**2
        num = alpha + mu**2
        den = (t + 1) * (alpha - mu**2 / p)
        shrinkage = np.ones_like(den)
        ok = den != 0
        np.divide(num, den, out=shrinkage, where=ok)
        np.minimum(shrinkage, 1.0, out=shrinkage, where=ok)
        self._shrink(C, shrinkage, mu)

    def _lwf(self, C, Y):
        # sklearn.covariance.ledoit_wolf_shrinkage (one block: p < 1000). Rows are stored times 1/√t, so
        # sklearn's Σ_i X[t, i]² over the centred super-trial is t · (pcol2 + Σ_f Y²).
        p, t = self.p, self.n_out
        tr = C[:, self.diag, self.diag].sum(axis=1)
        mu = tr / p
        col2 = t * (self.pcol2 + np.einsum("nft,nft->nt", Y, Y))
        beta_ = np.einsum("nt,nt->n", col2, col2)
        delta_ = np.einsum("nij,nij->n", C, C)
        beta = (beta_ / t - delta_) / (p * t)
        delta = (delta_ - 2.0 * mu * tr + p * mu**2) / p
        beta = np.minimum(beta, delta)
        shrinkage = np.zeros_like(beta)
        np.divide(beta, delta, out=shrinkage, where=beta != 0)
        self._shrink(C, shrinkage, mu)


def _xdawn_front(step, operator, average_reference: bool, n_out: int | None) -> _XdawnFront | None:
    from pyriemann.estimation import XdawnCovariances

    if type(step) is not XdawnCovariances or step.estimator not in ESTIMATORS or step.kwds:
        return None
    if not hasattr(step, "P_") or not hasattr(step, "Xd_"):
        return None
    n_out = operator.shape[1] if operator is not None else int(n_out)
    P = np.asarray(step.P_, dtype=np.float64)
    filters = np.asarray(step.Xd_.filters_, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != n_out or filters.ndim != 2:
        return None
    n_channels = filters.shape[1]
    A = filters if step.applyfilters else np.eye(n_channels)
    if average_reference:  # F (I - 11ᵀ/n): re-referencing commutes with the per-channel filter
        A = A - A.sum(axis=1, keepdims=True) / n_channels
    scale = 1.0 / np.sqrt(n_out - 1 if step.estimator == "cov" else n_out)  # np.cov is unbiased
    M = None if operator is None else (operator - operator.mean(axis=1, keepdims=True)) * scale
    Pc = (P - P.mean(axis=1, keepdims=True)) * scale
    return _XdawnFront(np.ascontiguousarray(A), M, Pc, scale, step.estimator)


# -- congruences C → Fᵀ C F -------------------------------------------------------------------------------------
def _congruences(steps: list, p: int) -> tuple[np.ndarray | None, list]:
    """Fold leading congruences (re-centering, pyRiemann ``Whitening``) into one matrix G (p, p')."""
    from pyriemann.preprocessing import Whitening

    G = np.eye(p)
    i = 0
    while i < len(steps) and type(steps[i]) in (Whitening, _Recenter):
        filters = getattr(steps[i], "filters_", None)
        if filters is None or filters.shape[0] != G.shape[1]:
            return None, []
        G = G @ filters
        i += 1
    return G, steps[i:]


# -- back ends: covariances → probability -----------------------------------------------------------------------
def _ts_linear_back(steps: list, G: np.ndarray) -> Back | None:
    from pyriemann.geometry.base import invsqrtm
    from pyriemann.tangentspace import TangentSpace
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
    from sklearn.linear_model import LogisticRegression
    from sklearn.preprocessing import StandardScaler

    if len(steps) < 2:
        return None
    ts, *scalers, clf = steps
    if type(ts) is not TangentSpace or ts.tsupdate:
        return None
    if (ts.metric.get("map") if isinstance(ts.metric, dict) else ts.metric) != "riemann":
        return None
    if not hasattr(ts, "reference_") or ts.reference_.shape[0] != G.shape[1]:
        return None
    if type(clf) not in (LogisticRegression, LinearDiscriminantAnalysis) or len(getattr(clf, "classes_", ())) != 2:
        return None
    w = np.asarray(clf.coef_, dtype=np.float64).ravel()
    b = float(np.ravel(clf.intercept_)[0])
    for sc in reversed(scalers):  # w·((f - m)/s) + b = (w/s)·f + (b - (w/s)·m)
        if type(sc) is not StandardScaler or not hasattr(sc, "scale_"):
            return None
        if sc.with_std and sc.scale_ is not None:
            w = w / sc.scale_
        if sc.with_mean and sc.mean_ is not None:  # with_mean=False still stores mean_, but never subtracts it
            b -= float(w @ sc.mean_)
    p = G.shape[1]
    iu = np.triu_indices(p)
    if w.size != iu[0].size:
        return None
    W = np.zeros((p, p))
    W[iu] = np.where(iu[0] == iu[1], w, w / np.sqrt(2.0))  # √2·w on one side = w/√2 on each side
    W = W + np.triu(W, 1).T
    G = G @ invsqrtm(np.asarray(ts.reference_, dtype=np.float64))
    GT = np.ascontiguousarray(G.T)

    def back(C: np.ndarray) -> np.ndarray:
        lam, V = np.linalg.eigh(GT @ C @ G)
        q = np.einsum("nik,nik->nk", V, W @ V)  # v_kᵀ W v_k
        return expit(np.einsum("nk,nk->n", np.log(lam), q) + b)

    return back


def _mdm_back(steps: list, G: np.ndarray) -> Back | None:
    from pyriemann.classification import MDM

    if len(steps) != 1 or type(steps[0]) is not MDM:
        return None
    mdm = steps[0]
    metric = mdm.metric.get("distance") if isinstance(mdm.metric, dict) else mdm.metric
    if metric != "riemann" or not hasattr(mdm, "covmeans_") or len(mdm.classes_) < 2:
        return None
    means = np.asarray(mdm.covmeans_, dtype=np.float64)
    if means.shape[1] != G.shape[1]:
        return None
    # eigenvalues of the pencil (Gᵀ C G, L Lᵀ) are those of H_kᵀ C H_k with H_k = G L⁻ᵀ
    H = np.stack([G @ np.linalg.inv(np.linalg.cholesky(B)).T for B in means])  # (n_classes, p, p')
    HT = np.ascontiguousarray(H.transpose(0, 2, 1))

    def back(C: np.ndarray) -> np.ndarray:
        lam = np.linalg.eigvalsh(HT @ C[:, None] @ H)  # (n, n_classes, p')
        z = -(np.log(lam) ** 2).sum(axis=-1)
        z -= z.max(axis=1, keepdims=True)  # sklearn.utils.extmath.softmax, as MDM.predict_proba
        e = np.exp(z)
        return e[:, 1] / e.sum(axis=1)

    return back


def _platt(back: Back, a: float, b: float, eps: float) -> Back:
    """``sigmoid(a · logit(clip(p, eps, 1 - eps)) + b)``, as PlattCalibratedClassifier.predict_proba does."""

    def calibrated(C: np.ndarray) -> np.ndarray:
        p = np.clip(back(C), eps, 1 - eps)
        z = a * (np.log(p) - np.log1p(-p)) + b
        return 1.0 / (1.0 + np.exp(-z))

    return calibrated
