"""EEG + EMG features of Haufe et al. (2011): ERP interval means of the EEG and the leg-EMG envelope just before
the scored instant, one feature vector for a regularised linear classifier.

Haufe, Treder, Gugler, Sagebaum, Curio & Blankertz (2011), J Neural Eng 8:056001, combined EEG and EMG features
in one shrinkage LDA and detected emergency braking 130 ms before the pedal (:class:`EEGEMGFeatures` + LDA);
:class:`StackedEEGEMG` fuses at the score level instead. The preprocessed windows hold the EEG
rows first and the aux rows (the EMG envelope, :class:`~bci_brake.aux_preprocessing.EMGEnvelope`) last; `n_aux`
says how many rows are aux (the pipeline config sets it from the pipeline's ``aux_ch_names``).
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, TransformerMixin, clone
from sklearn.utils.validation import check_is_fitted

from ..validation import ValidationError, check_count, check_positive, check_window_stack

#: Envelope floor (V) before the logarithm: 0.1 µV, below any recorded EMG.
ENVELOPE_FLOOR_V = 1e-7


class EEGEMGFeatures(TransformerMixin, BaseEstimator):
    """EEG interval means and log EMG-envelope interval means of the last `emg_s` seconds.

    Parameters
    ----------
    n_aux : int
        Aux (EMG envelope) rows at the bottom of each window; the rows above are EEG.
    sfreq : float
        Rate of the preprocessed windows in Hz (set by the pipeline config from the model rate).
    eeg_intervals : int
        Consecutive equal intervals of the EEG rows (12 × 50 ms for 0.6 s at 100 Hz, Haufe 2011); 0 drops the EEG
        (EMG alone).
    emg_intervals : int
        Intervals of the last `emg_s` of each EMG envelope row.
    emg_s : float
        Seconds of EMG envelope before the scored instant that the features read (~100 ms: the leg moves
        50-100 ms before the pedal).

    Attributes
    ----------
    n_times_ : int
        Samples per preprocessed window seen in :meth:`fit`.
    n_channels_ : int
        Rows per window seen in :meth:`fit`.
    """

    def __init__(self, n_aux: int = 1, sfreq: float = 100.0, eeg_intervals: int = 12, emg_intervals: int = 5,
                 emg_s: float = 0.1):
        self.n_aux = n_aux
        self.sfreq = sfreq
        self.eeg_intervals = eeg_intervals
        self.emg_intervals = emg_intervals
        self.emg_s = emg_s

    def fit(self, X, y=None):
        """Check the shapes and parameters.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_eeg + n_aux, n_times)
            Preprocessed windows: EEG volts, then EMG envelope volts.
        y : ignored
        """
        X = check_window_stack(X, name="X")
        # integers and numbers first: 2.5 intervals were cut as 2, a text count was read by int() or a TypeError,
        # a NaN emg_s int()'s ValueError
        n_aux, eeg_intervals = check_count(self.n_aux, "n_aux"), check_count(self.eeg_intervals, "eeg_intervals", 0)
        check_count(self.emg_intervals, "emg_intervals")
        check_positive(self.emg_s, "emg_s")
        check_positive(self.sfreq, "sfreq")
        if n_aux > X.shape[1]:
            raise ValidationError(f"n_aux: expected 1 to {X.shape[1]} aux rows, got {self.n_aux}")
        n_emg = int(round(self.emg_s * self.sfreq))
        if not 1 <= n_emg <= X.shape[2]:
            raise ValidationError(f"emg_s: expected 1 to {X.shape[2]} samples, got {n_emg} ({self.emg_s:g} s at "
                                  f"{self.sfreq:g} Hz)")
        if self.emg_intervals > n_emg:  # its own name: too many intervals were blamed on emg_s
            raise ValidationError(f"emg_intervals: expected 1 to {n_emg} (the samples of emg_s, {self.emg_s:g} s), "
                                  f"got {self.emg_intervals}")
        if not eeg_intervals <= X.shape[2]:
            raise ValidationError(f"eeg_intervals: expected 0 to {X.shape[2]}, got {self.eeg_intervals}")
        self.n_times_, self.n_channels_ = X.shape[2], X.shape[1]
        return self

    def transform(self, X) -> np.ndarray:
        """Feature vectors.

        Returns
        -------
        F : ndarray, shape (n_windows, n_eeg * eeg_intervals + n_aux * emg_intervals)
            EEG interval means (volts, channel-major), then ``log10`` of the EMG envelope's interval means
            (volts, floored at :data:`ENVELOPE_FLOOR_V`).
        """
        check_is_fitted(self, "n_times_")
        X = check_window_stack(X, name="X")
        if X.shape[1:] != (self.n_channels_, self.n_times_):
            raise ValidationError(f"X: expected windows of shape ({self.n_channels_}, {self.n_times_}), got "
                                  f"{X.shape[1:]}")
        n_eeg = X.shape[1] - int(self.n_aux)
        parts = []
        if self.eeg_intervals and n_eeg:
            parts.append(_interval_means(X[:, :n_eeg], self.eeg_intervals))
        emg = X[:, n_eeg:, -int(round(self.emg_s * self.sfreq)) :]
        parts.append(np.log10(np.maximum(_interval_means(emg, self.emg_intervals), ENVELOPE_FLOOR_V)))
        return np.concatenate(parts, axis=1)

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.three_d_array = True
        return tags


def _interval_means(X: np.ndarray, n_intervals: int) -> np.ndarray:
    """Means of `n_intervals` consecutive intervals of each row, shape (n, n_rows * n_intervals)."""
    edges = np.cumsum([0] + [len(a) for a in np.array_split(np.arange(X.shape[2]), n_intervals)])
    return (np.add.reduceat(X, edges[:-1], axis=2) / np.diff(edges)).reshape(X.shape[0], -1)


class StackedEEGEMG(ClassifierMixin, BaseEstimator):
    """Score-level EEG+EMG fusion: a shrinkage LDA of the EEG interval means gives one EEG score, which a
    logistic regression combines with the EMG envelope features (:class:`EEGEMGFeatures`).

    The second stage learns on *out-of-fold* EEG scores — subject folds (GroupKFold) when `fit` gets the
    windows' subjects and there are three or more, else `n_splits` contiguous blocks of the training windows
    (they come in recording order) — so it weighs the EEG as it scores a driver it never saw, not as it fits its
    own training data. With hundreds of EEG features in one joint
    LDA, the few EMG features are diluted; here each signal keeps its own weight.

    Parameters
    ----------
    n_aux, sfreq, eeg_intervals, emg_intervals, emg_s
        As for :class:`EEGEMGFeatures` (`eeg_intervals` >= 1).
    n_splits : int
        Folds of the out-of-fold EEG scores (:func:`~.splits.inner_splits`: subject folds, or time blocks with
        fewer than three subjects).
    gap_s : float
        Time blocks: training windows of a subject within `gap_s` (s) of a held-out one are left out, so that
        no two windows on different sides share a sample (the raw window length, set by
        :func:`~.config.build_estimator`).
    C : float
        Inverse L2 regularisation of the logistic regression (on standardised inputs).

    Attributes
    ----------
    features_ : EEGEMGFeatures
    eeg_ : LinearDiscriminantAnalysis
        Fitted on all training windows' EEG features.
    combiner_ : Pipeline
        StandardScaler and class-balanced LogisticRegression on ``[EEG score, EMG features]``.
    classes_ : ndarray, shape (2,)
    """

    def __init__(self, n_aux: int = 1, sfreq: float = 100.0, eeg_intervals: int = 12, emg_intervals: int = 5,
                 emg_s: float = 0.1, n_splits: int = 5, gap_s: float = 1.0, C: float = 1.0):
        self.n_aux = n_aux
        self.sfreq = sfreq
        self.eeg_intervals = eeg_intervals
        self.emg_intervals = emg_intervals
        self.emg_s = emg_s
        self.n_splits = n_splits
        self.gap_s = gap_s
        self.C = C

    def _split(self, X):
        F = self.features_.transform(X)
        n_eeg = (X.shape[1] - int(self.n_aux)) * int(self.eeg_intervals)
        return F[:, :n_eeg], F[:, n_eeg:]

    def fit(self, X, y, groups=None, times=None):
        """Fit the EEG LDA, its out-of-fold scores and the combiner.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_eeg + n_aux, n_times)
            Preprocessed windows (EEG volts, then EMG envelope volts).
        y : ndarray of int, shape (n_windows,)
        groups : ndarray of str, shape (n_windows,), optional
            Subject of each window (subject folds for the out-of-fold EEG scores).
        times : ndarray, shape (n_windows,), optional
            Scored instant of each window (s), for the gap between time blocks.
        """
        from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
        from sklearn.linear_model import LogisticRegression
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        from .splits import inner_splits, out_of_fold

        X = check_window_stack(X, name="X")
        check_count(self.eeg_intervals, "eeg_intervals")  # 0 (EMG alone) would leave the EEG LDA no features
        if X.shape[1] <= check_count(self.n_aux, "n_aux"):
            raise ValidationError(f"n_aux: expected fewer aux rows than the {X.shape[1]} rows of X (EEG rows above "
                                  f"them for a stacked fusion), got {self.n_aux}")
        y = np.asarray(y)
        self.classes_ = np.unique(y)
        self.features_ = EEGEMGFeatures(self.n_aux, self.sfreq, self.eeg_intervals, self.emg_intervals,
                                        self.emg_s).fit(X)
        F_eeg, F_emg = self._split(X)
        lda = LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto", priors=[0.5, 0.5])
        g = np.zeros(y.size) if groups is None else np.asarray(groups)
        oof = out_of_fold(inner_splits(g, times, int(self.n_splits), float(self.gap_s), y), y,
                          lambda train, test: clone(lda).fit(F_eeg[train], y[train]).decision_function(F_eeg[test]),
                          "EEG scores the fusion combiner")
        scored = np.isfinite(oof)
        self.eeg_ = lda.fit(F_eeg, y)
        self.combiner_ = make_pipeline(StandardScaler(), LogisticRegression(C=self.C, class_weight="balanced",
                                                                            max_iter=1000))
        self.combiner_.fit(np.c_[oof, F_emg][scored], y[scored])
        return self

    def predict_proba(self, X) -> np.ndarray:
        """Probabilities, shape (n_windows, 2)."""
        check_is_fitted(self, "combiner_")
        F_eeg, F_emg = self._split(np.asarray(X, dtype=np.float64))
        return self.combiner_.predict_proba(np.c_[self.eeg_.decision_function(F_eeg), F_emg])

    def predict(self, X) -> np.ndarray:
        """Class labels, shape (n_windows,)."""
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.three_d_array = True
        return tags
