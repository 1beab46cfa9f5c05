"""Causal preprocessing of auxiliary channels, and the preprocessor of models that read EEG and aux channels.

A model card lists its EEG channels (``ch_names``) and, separately, the aux channels it needs
(``aux_ch_names``, e.g. ``["EMG"]``). Its raw windows hold the EEG rows first, then the aux rows, all in volts.
:class:`InputPreprocessor` runs the EEG rows through the EEG :class:`~bci_brake.preprocessing.Preprocessor` and the
aux rows through :class:`EMGEnvelope`, and stacks both on the channel axis at the same model rate:

- leg EMG (Haufe et al. 2011 record the right tibialis anterior): a causal Butterworth high-pass (20 Hz, removes
  movement and cable drift), full-wave rectification, a causal low-pass of the rectified signal (the envelope,
  10 Hz), decimation by keeping every q-th sample counted back from the scored instant.

Rectification is not linear, so the envelope cannot use the EEG path's free-response trick; each window is
filtered forward from the steady state of its own first sample, in batch and continuous scoring alike (the same
function on the same samples), so offline and online agree to the last bit. A window's output depends on its own
samples only, and each output sample on the samples before it: the chain is causal.
"""

from __future__ import annotations

import numpy as np
from scipy import signal
from sklearn.base import BaseEstimator, TransformerMixin

from .preprocessing import ContinuousWindows, Preprocessor
from .validation import (
    ConfigError,
    check_channels_by_samples,
    check_count,
    check_positive,
    check_window_ends,
    check_window_stack,
)

#: Aux channels a model may read, and what their preprocessing is.
AUX_PREPROCESSING = {"EMG": "causal high-pass, full-wave rectification, causal low-pass envelope"}


class EMGEnvelope(TransformerMixin, BaseEstimator):
    """Causal envelope of raw EMG windows: high-pass, rectify, low-pass, decimate.

    Parameters
    ----------
    sfreq : float
        Sampling rate of the raw windows in Hz.
    l_freq : float
        High-pass edge in Hz (below the Nyquist frequency).
    order : int
        Butterworth order of the high-pass.
    envelope_hz : float
        Low-pass edge of the rectified signal in Hz; at most 0.4 × the model rate (it is the anti-alias filter).
    envelope_order : int
        Butterworth order of the envelope low-pass.
    model_sfreq : float
        Target rate in Hz; the decimation factor is ``ceil(sfreq / model_sfreq)`` like the EEG preprocessor's.
    window_s : float
        Length in seconds of the classified part at the end of each raw window.

    Attributes
    ----------
    sos_hp_, sos_env_ : ndarray, shape (n_sections, 6)
        The high-pass and envelope cascades.
    q_ : int
        Decimation factor.
    model_sfreq_ : float
        Rate of the output in Hz.
    n_out_ : int
        Samples per output window.
    """

    def __init__(self, sfreq: float = 200.0, l_freq: float = 20.0, order: int = 4, envelope_hz: float = 10.0,
                 envelope_order: int = 2, model_sfreq: float = 100.0, window_s: float = 0.6):
        self.sfreq = sfreq
        self.l_freq = l_freq
        self.order = order
        self.envelope_hz = envelope_hz
        self.envelope_order = envelope_order
        self.model_sfreq = model_sfreq
        self.window_s = window_s

    def fit(self, X=None, y=None):
        """Design the filters and decimation; the data are not used."""
        sfreq = check_positive(self.sfreq, "sfreq")
        self.q_ = max(1, int(np.ceil(sfreq / check_positive(self.model_sfreq, "model_sfreq") - 1e-9)))
        self.model_sfreq_ = sfreq / self.q_
        if not 0 < check_positive(self.l_freq, "l_freq") < sfreq / 2:
            raise ConfigError(f"l_freq: expected 0 < l_freq < {sfreq / 2:g} Hz, got {self.l_freq}")
        if not check_positive(self.envelope_hz, "envelope_hz") <= 0.4 * self.model_sfreq_:
            raise ConfigError(f"envelope_hz: expected at most {0.4 * self.model_sfreq_:g} Hz (0.4 x the model rate), "
                              f"got {self.envelope_hz}")
        # as the EEG filter's (Preprocessor.fit): scipy takes 0 as a filter that passes everything
        check_count(self.order, "order")
        check_count(self.envelope_order, "envelope_order")
        self.sos_hp_ = signal.butter(self.order, self.l_freq, "highpass", fs=sfreq, output="sos")
        self.sos_env_ = signal.butter(self.envelope_order, self.envelope_hz, "lowpass", fs=sfreq, output="sos")
        self.zi_hp_ = signal.sosfilt_zi(self.sos_hp_)
        self.zi_env_ = signal.sosfilt_zi(self.sos_env_)
        self.n_out_ = int(round(check_positive(self.window_s, "window_s") * self.model_sfreq_))
        return self

    def min_raw_samples(self) -> int:
        """Fewest raw samples a window needs (the classified part at the raw rate)."""
        if not hasattr(self, "q_"):
            self.fit()
        return (self.n_out_ - 1) * self.q_ + 1

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Envelope of raw windows.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_aux, n_times)
            Raw EMG in volts; the last sample of each window is the scored instant.

        Returns
        -------
        env : ndarray, shape (n_windows, n_aux, n_out_), float64
            Rectified, low-passed, decimated classified part, volts (>= 0 up to the filter's small undershoot).
        """
        if not hasattr(self, "q_"):
            self.fit()
        X = check_window_stack(X, min_samples=self.min_raw_samples())
        zi = self.zi_hp_[:, None, None, :] * X[np.newaxis, ..., 0:1]
        hp, _ = signal.sosfilt(self.sos_hp_, X, axis=-1, zi=zi)
        rect = np.abs(hp)
        env, _ = signal.sosfilt(self.sos_env_, rect, axis=-1, zi=self.zi_env_[:, None, None, :] * rect[None, ..., 0:1])
        keep = (X.shape[-1] - 1) - self.q_ * np.arange(self.n_out_ - 1, -1, -1)
        return np.ascontiguousarray(env[..., keep])

    def describe(self) -> dict:
        """JSON-ready description for model cards."""
        if not hasattr(self, "q_"):
            self.fit()
        return {"filter": "causal Butterworth high-pass, full-wave rectification, causal Butterworth low-pass "
                          "envelope; each window forward from the steady state of its first sample",
                "l_freq": self.l_freq, "order": self.order, "envelope_hz": self.envelope_hz,
                "envelope_order": self.envelope_order, "decimation": self.q_, "model_sfreq": self.model_sfreq_}


class InputPreprocessor:
    """The preprocessor of a model reading EEG rows then aux rows: each block through its own causal chain.

    Parameters
    ----------
    eeg : Preprocessor
        Fitted EEG preprocessing (used when `n_eeg` > 0).
    aux : EMGEnvelope
        Fitted aux preprocessing, at the same model rate and classified length.
    n_eeg : int
        EEG rows at the top of every raw window (0 for aux-only models such as ``emg-envelope``).

    Attributes
    ----------
    model_sfreq_, n_out_, q_ : float, int, int
        As the EEG preprocessor's.
    """

    def __init__(self, eeg: Preprocessor, aux: EMGEnvelope, n_eeg: int):
        if not hasattr(eeg, "sos_"):
            eeg.fit()
        if not hasattr(aux, "q_"):
            aux.fit()
        if (aux.q_, aux.n_out_) != (eeg.q_, eeg.n_out_):
            raise ConfigError(f"aux preprocessing: expected the EEG's decimation {eeg.q_} and {eeg.n_out_} output "
                              f"samples, got {aux.q_} and {aux.n_out_}")
        self.eeg, self.aux, self.n_eeg = eeg, aux, int(n_eeg)
        self.model_sfreq_, self.n_out_, self.q_ = eeg.model_sfreq_, eeg.n_out_, eeg.q_

    def min_raw_samples(self) -> int:
        """Fewest raw samples a window needs."""
        return max(self.eeg.min_raw_samples() if self.n_eeg else 1, self.aux.min_raw_samples())

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Preprocess raw windows (n, n_eeg + n_aux, n_times) → (n, n_eeg + n_aux, n_out_), float64."""
        X = check_window_stack(X, dtype=None)
        aux = self.aux.transform(X[:, self.n_eeg :])
        if not self.n_eeg:
            return aux
        return np.concatenate([self.eeg.transform(X[:, : self.n_eeg]), aux], axis=1)

    def continuous(self, data: np.ndarray, ends: np.ndarray, n_times: int, n_threads: int = 1) -> _InputWindows:
        """Preprocessed windows of one recording (see :class:`~bci_brake.preprocessing.ContinuousWindows`)."""
        return _InputWindows(self, data, ends, n_times, n_threads)

    def iter_transform_continuous(self, data, ends, n_times: int, chunk: int = 2048):
        """Chunks of up to `chunk` preprocessed windows of one recording, in `ends` order."""
        chunk = check_count(chunk, "chunk")  # a negative one gave no chunks: every window lost without a word
        cw = self.continuous(data, ends, n_times)
        for lo in range(0, len(cw), chunk):
            yield cw.windows(lo, lo + chunk)

    def describe(self) -> dict:
        """JSON-ready description of the aux block for model cards (the EEG block is the card's
        ``preprocessing``)."""
        return {**self.aux.describe(), "params": self.aux.get_params()}


class _InputWindows:
    """Continuous windows of an :class:`InputPreprocessor`: EEG filtered once (:class:`ContinuousWindows`), aux
    rows cut from the recording and enveloped per window exactly as :meth:`EMGEnvelope.transform` does."""

    def __init__(self, pre: InputPreprocessor, data, ends, n_times: int, n_threads: int = 1):
        data = np.asarray(check_channels_by_samples(data), dtype=np.float64)  # a 1-D recording was an IndexError
        n_times, n_threads = check_count(n_times, "n_times"), check_count(n_threads, "n_threads")
        self.ends = check_window_ends(ends, n_times, data.shape[1])
        self.pre, self.n_times = pre, int(n_times)
        self.cw = ContinuousWindows(pre.eeg, data[: pre.n_eeg], self.ends, n_times, n_threads) if pre.n_eeg else None
        aux = data[pre.n_eeg :]
        if aux.shape[1] < self.n_times:  # no whole window (and no end to score): nothing to view
            aux = np.zeros((aux.shape[0], self.n_times))
        self.aux = np.lib.stride_tricks.sliding_window_view(aux, self.n_times, axis=1)

    def __len__(self) -> int:
        return int(self.ends.size)

    def windows(self, lo: int, hi: int) -> np.ndarray:
        """Model input of windows ``lo:hi``, shape (hi − lo, n_eeg + n_aux, n_out_), float64."""
        starts = self.ends[lo:hi] - self.n_times + 1
        aux = self.pre.aux.transform(self.aux[:, starts].transpose(1, 0, 2))
        if self.cw is None:
            return aux
        return np.concatenate([self.cw.windows(lo, hi), aux], axis=1)
