"""Haufe et al. (2011) spatio-temporal features: mean amplitudes in consecutive intervals, all channels.

With shrinkage LDA (``LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto")``, Ledoit–Wolf shrinkage)
this is the classifier of Haufe, Treder, Gugler, Sagebaum, Curio & Blankertz (2011), J Neural Eng 8:056001, and of
Blankertz, Lemm, Treder, Haufe & Müller (2011), "Single-trial analysis and classification of ERP components — a
tutorial", NeuroImage 56:814 — the literature baseline for emergency-braking detection.
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from ..validation import check_window_stack


class IntervalMeans(TransformerMixin, BaseEstimator):
    """Mean amplitude of every channel in `n_intervals` consecutive, equal-length time intervals.

    At the default model rate (100 Hz) a 0.6 s window has 60 samples; ``n_intervals=12`` gives 50 ms intervals,
    i.e. 12 × 60 = 720 features.

    Parameters
    ----------
    n_intervals : int
        Number of intervals the time axis is cut into; must not exceed the samples per window. When the samples
        do not divide evenly, the first intervals are one sample longer (:func:`numpy.array_split`).

    Attributes
    ----------
    n_features_in_ : int
        Channels per window (1 for 2-D input).
    n_times_ : int
        Samples per window seen in :meth:`fit`.
    """

    def __init__(self, n_intervals: int = 12):
        self.n_intervals = n_intervals

    def _as_3d(self, X, reset: bool):
        X = validate_data(self, X, reset=reset, allow_nd=True, dtype=[np.float64, np.float32])
        if X.ndim == 2:  # (n_windows, n_times): one channel
            X = X[:, np.newaxis, :]
        return check_window_stack(X, name="X", dtype=None)

    def fit(self, X, y=None):
        """Check the input and remember the window length.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_channels, n_times) or (n_windows, n_times)
            Preprocessed windows, volts.
        y : ignored
        """
        X = self._as_3d(X, reset=True)
        n = self.n_intervals
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n_intervals: expected a positive integer, got {n!r}")
        if n > X.shape[2]:
            raise ValueError(f"n_intervals: expected at most {X.shape[2]} (samples per window), "
                             f"got {self.n_intervals}")
        self.n_times_ = X.shape[2]
        return self

    def transform(self, X):
        """Interval means, channel-major.

        Returns
        -------
        F : ndarray, shape (n_windows, n_channels * n_intervals)
            ``F[:, c * n_intervals + k]`` is the mean of channel ``c`` in interval ``k``, volts.
        """
        check_is_fitted(self, "n_times_")
        X = self._as_3d(X, reset=False)
        if X.shape[2] != self.n_times_:
            raise ValueError(f"X: expected {self.n_times_} samples per window, got {X.shape[2]}")
        edges = np.cumsum([0] + [len(a) for a in np.array_split(np.arange(self.n_times_), self.n_intervals)])
        sums = np.add.reduceat(X, edges[:-1], axis=2)
        return (sums / np.diff(edges)).reshape(X.shape[0], -1)

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.three_d_array = True
        return tags
