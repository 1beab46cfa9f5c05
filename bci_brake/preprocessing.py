"""Causal preprocessing shared by training, evaluation, labeling and serving.

A model never sees filtered data from elsewhere: it receives *raw* windows (the last ``context_s + window_s``
seconds of EEG before the scored instant) and :class:`Preprocessor` turns each into model input the same way
online and offline:

1. common-average re-reference (instantaneous, so it commutes with the filter);
2. a causal Butterworth band-pass (SOS; an anti-alias low-pass is added when the band's upper edge is too close
   to the model's Nyquist frequency), run forward over the window from the steady state of its first sample,
   so a DC offset causes no transient;
3. decimation to the model rate by keeping every q-th sample counted back from the scored instant;
4. optional baseline removal: the mean of the ``baseline_s`` before the classified part is subtracted.

:meth:`Preprocessor.transform_continuous` gives the *same* result for many overlapping windows of one recording
while filtering the recording once: the filter is linear, so a window's output equals the continuous output plus
the free response to the difference between the window's initial state and the continuous state at the window's
first sample. :class:`StreamingFilter` is the chunked form of continuous filtering with carried state.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from scipy import signal
from sklearn.base import BaseEstimator, TransformerMixin

from .validation import (
    ConfigError,
    ValidationError,
    check_channels_by_samples,
    check_count,
    check_finite,
    check_positive,
    check_window_ends,
    check_window_stack,
    is_real_number,
    shown,
)

#: Peak-to-peak limit (V) of a preprocessed window above which it is flagged ``artifact``.
PTP_LIMIT_V = 200e-6
#: Standard deviation (V) below which a raw channel counts as flat (before re-referencing, which would hide it).
FLAT_STD_V = 0.05e-6
#: Fewest samples a preprocessed window may have (``window_s · model_sfreq``): fewer hold no waveform.
MIN_MODEL_SAMPLES = 2
#: Channels filtered together by :class:`ContinuousWindows`: the temporaries of a block stay below glibc's dynamic
#: mmap threshold (32 MiB) for an hour at 200 Hz, so they are recycled instead of page-faulted in for every block.
_FILTER_CHANNELS = 4


class Preprocessor(TransformerMixin, BaseEstimator):
    """Causal band-pass, re-reference and decimation of raw EEG windows.

    Parameters
    ----------
    sfreq : float
        Sampling rate of the raw windows in Hz.
    l_freq, h_freq : float or None
        Pass band edges in Hz (None: no high-pass / no low-pass); when decimating, `l_freq` below the anti-alias
        edge ``0.4 · model_sfreq_``.
    order : int
        Butterworth order of each edge.
    reference : {"average", None}
        Common-average reference, or keep the recorded reference.
    model_sfreq : float
        Target rate in Hz; the decimation factor is ``ceil(sfreq / model_sfreq)`` so the actual rate
        :attr:`model_sfreq_` is ``sfreq / q`` (equal to `model_sfreq` when it divides `sfreq`).
    window_s : float
        Length in seconds of the classified part at the end of each raw window.
    baseline_s : float or None
        Length in seconds of the baseline interval just before the classified part (None: no baseline).

    Attributes
    ----------
    sos_ : ndarray, shape (n_sections, 6)
        The filter cascade.
    q_ : int
        Decimation factor.
    model_sfreq_ : float
        Rate of the output in Hz.
    n_out_ : int
        Samples per output window, ``round(window_s * model_sfreq_)``.
    n_baseline_ : int
        Samples of the baseline interval at the model rate.
    """

    def __init__(
        self,
        sfreq: float = 200.0,
        l_freq: float | None = 0.5,
        h_freq: float | None = 15.0,
        order: int = 4,
        reference: str | None = "average",
        model_sfreq: float = 100.0,
        window_s: float = 0.6,
        baseline_s: float | None = 0.1,
    ):
        self.sfreq = sfreq
        self.l_freq = l_freq
        self.h_freq = h_freq
        self.order = order
        self.reference = reference
        self.model_sfreq = model_sfreq
        self.window_s = window_s
        self.baseline_s = baseline_s

    # -- configuration ---------------------------------------------------------------------------------------
    def fit(self, X=None, y=None):
        """Design the filter and decimation; the data are not used (preprocessing is stateless)."""
        sfreq = check_positive(self.sfreq, "sfreq")
        model_sfreq = check_positive(self.model_sfreq, "model_sfreq")
        if self.reference not in ("average", None):
            raise ConfigError(f"reference: expected 'average' or None, got {self.reference!r}")
        self.q_ = max(1, int(np.ceil(sfreq / model_sfreq - 1e-9)))
        self.model_sfreq_ = sfreq / self.q_
        nyq = sfreq / 2
        l_freq, h_freq = self.l_freq, self.h_freq
        # by type first: True would be a 1 Hz edge, a text a TypeError of the comparison
        if l_freq is not None and not (is_real_number(l_freq) and 0 < l_freq < nyq):
            raise ConfigError(f"l_freq: expected 0 < l_freq < {nyq:g} Hz, got {shown(l_freq)}")
        if h_freq is not None and not (is_real_number(h_freq) and 0 < h_freq < nyq):
            raise ConfigError(f"h_freq: expected 0 < h_freq < {nyq:g} Hz, got {shown(h_freq)}")
        if l_freq is not None and h_freq is not None and l_freq >= h_freq:
            raise ConfigError(f"l_freq: expected l_freq < h_freq ({h_freq} Hz), got {l_freq}")
        check_count(self.order, "order")  # scipy takes 0 as a filter that passes everything
        alias_edge = 0.4 * self.model_sfreq_
        sections = []
        if l_freq is not None and h_freq is not None:
            sections.append(signal.butter(self.order, [l_freq, h_freq], "bandpass", fs=sfreq, output="sos"))
        elif l_freq is not None:
            sections.append(signal.butter(self.order, l_freq, "highpass", fs=sfreq, output="sos"))
        elif h_freq is not None:
            sections.append(signal.butter(self.order, h_freq, "lowpass", fs=sfreq, output="sos"))
        if self.q_ > 1 and (h_freq is None or h_freq > alias_edge):
            sections.append(signal.butter(8, alias_edge, "lowpass", fs=sfreq, output="sos"))
        if not sections:  # no filtering at all: an identity section keeps the code path uniform
            sections.append(np.array([[1.0, 0, 0, 1.0, 0, 0]]))
        self.sos_ = np.vstack(sections)
        self.zi_ = signal.sosfilt_zi(self.sos_)  # (n_sections, 2): steady state for a unit step
        self.n_out_ = int(round(check_positive(self.window_s, "window_s") * self.model_sfreq_))
        if self.n_out_ < MIN_MODEL_SAMPLES:  # zero or one sample per window: nothing any model can learn from
            raise ConfigError(f"model_sfreq: expected a rate giving at least {MIN_MODEL_SAMPLES} samples per "
                              f"{self.window_s:g} s window, got {self.model_sfreq:g} Hz ({self.n_out_} samples)")
        if self.q_ > 1 and l_freq is not None and l_freq >= alias_edge:  # the anti-alias low-pass leaves no band
            raise ConfigError(f"l_freq: expected below {alias_edge:g} Hz (0.4 x the model rate, where the anti-alias "
                              f"low-pass starts), got {shown(l_freq)}")
        # a negative baseline would slice its samples off the classified part
        baseline_s = check_positive(self.baseline_s, "baseline_s") if self.baseline_s else 0.0
        self.n_baseline_ = int(round(baseline_s * self.model_sfreq_))
        if baseline_s and not self.n_baseline_:  # rounding to no sample removed no baseline, while the card named one
            raise ConfigError(f"baseline_s: expected 0 (none) or more than half a sample at the model rate "
                              f"({0.5 / self.model_sfreq_:g} s at {self.model_sfreq_:g} Hz), got {baseline_s:g}")
        self._free_cache: dict[int, np.ndarray] = {}
        self._operator_cache: dict[int, np.ndarray] = {}
        return self

    def _check_fitted(self):
        if not hasattr(self, "sos_"):
            self.fit()

    def min_raw_samples(self) -> int:
        """Fewest raw samples a window needs: the classified part plus the baseline, at the raw rate."""
        self._check_fitted()
        return (self.n_out_ + self.n_baseline_ - 1) * self.q_ + 1

    def _check_n_times(self, n_times: int) -> None:
        """Refuse windows shorter than :meth:`min_raw_samples`: their kept samples would wrap around to the end."""
        if n_times < self.min_raw_samples():
            raise ValidationError(f"n_times: expected at least {self.min_raw_samples()}, got {n_times}")

    # -- windows ---------------------------------------------------------------------------------------------
    def transform(self, X: np.ndarray) -> np.ndarray:
        """Preprocess raw windows.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_channels, n_times)
            Raw EEG in volts; the last sample of each window is the scored instant.

        Returns
        -------
        Xp : ndarray, shape (n_windows, n_channels, n_out_), float64
            Filtered, re-referenced, decimated and baseline-corrected classified part, volts.
        """
        self._check_fitted()
        X = check_window_stack(X, min_samples=self.min_raw_samples())
        # The whole chain is linear in the window, so it is one (n_times, n_out) matrix applied with BLAS;
        # re-referencing mixes channels only and commutes with it, so it runs on the smaller output.
        Y = X @ self.linear_operator(X.shape[-1])
        return np.ascontiguousarray(self._rereference(Y, axis=1))

    def linear_operator(self, n_times: int) -> np.ndarray:
        """The per-channel map from a raw window to the classified part, shape (n_times, n_out_).

        Built by running the causal filter (steady-state start on the first sample), the decimation and the
        baseline removal over the identity, so ``X @ M`` equals filtering each window with
        :func:`scipy.signal.sosfilt`. Cached per window length; fewer than :meth:`min_raw_samples`, or an
        `n_times` that is no integer, raise :class:`~bci_brake.validation.ValidationError`.
        """
        self._check_fitted()
        n_times = check_count(n_times, "n_times")  # NaN or 250.0 was np.eye's TypeError, None a failed comparison
        if n_times not in self._operator_cache:
            self._check_n_times(n_times)
            eye = np.eye(n_times)
            zi = self.zi_[:, None, :] * eye[np.newaxis, :, 0:1]
            resp, _ = signal.sosfilt(self.sos_, eye, axis=-1, zi=zi)  # row i: response to a unit sample at i
            self._operator_cache[n_times] = self._finish(resp[:, self._kept_indices(n_times)])
        return self._operator_cache[n_times]

    def transform_continuous(self, data: np.ndarray, ends: np.ndarray, n_times: int) -> np.ndarray:
        """Windows of one recording, filtered once; equals ``transform`` of the extracted raw windows.

        Parameters
        ----------
        data : ndarray, shape (n_channels, n_samples)
            Raw EEG in volts, finite (see :class:`ContinuousWindows`).
        ends : ndarray of int, shape (n_windows,)
            Sample index of each window's last sample (the scored instant); ``ends - n_times + 1 >= 0``.
        n_times : int
            Raw window length in samples.

        Returns
        -------
        Xp : ndarray, shape (n_windows, n_channels, n_out_)
        """
        parts = list(self.iter_transform_continuous(data, ends, n_times))
        if not parts:  # no window ends: no windows, in the shape of any others
            return np.empty((0, np.shape(data)[0], self.n_out_))
        return np.concatenate(parts, axis=0)

    def iter_transform_continuous(
        self, data: np.ndarray, ends: np.ndarray, n_times: int, chunk: int = 2048
    ) -> Iterator[np.ndarray]:
        """Chunked :meth:`transform_continuous`: yields arrays of up to `chunk` windows, in `ends` order.

        The recording is filtered once and the preprocessed windows are made `chunk` at a time; what is held
        besides them grows with the recording: its filtered copy and ``2 · n_sections`` state values per window and
        channel (:class:`ContinuousWindows`).
        """
        chunk = check_count(chunk, "chunk")  # a negative one gave no chunks: every window lost without a word
        self._check_fitted()
        cw = ContinuousWindows(self, data, ends, n_times)
        for lo in range(0, len(cw), chunk):
            yield cw.windows(lo, lo + chunk)

    def continuous(self, data: np.ndarray, ends: np.ndarray, n_times: int, n_threads: int = 1) -> ContinuousWindows:
        """:class:`ContinuousWindows` of one recording with this preprocessor (the recording filtered once)."""
        self._check_fitted()
        return ContinuousWindows(self, data, ends, n_times, n_threads=n_threads)

    # -- continuous stream -----------------------------------------------------------------------------------
    def stream(self) -> StreamingFilter:
        """A :class:`StreamingFilter` with this preprocessor's filter, reference and decimation."""
        self._check_fitted()
        return StreamingFilter(self)

    def filter_continuous(self, data: np.ndarray) -> np.ndarray:
        """Filter, re-reference and decimate a whole buffer, shape (n_channels, n_samples) → (n_channels,
        n_decimated); the batch twin of :class:`StreamingFilter` (same samples for any chunking)."""
        return self.stream().push(data)

    # -- helpers ---------------------------------------------------------------------------------------------
    def _rereference(self, X: np.ndarray, axis: int) -> np.ndarray:
        if self.reference == "average":
            return X - X.mean(axis=axis, keepdims=True)
        return X

    def _kept_indices(self, n_times: int) -> np.ndarray:
        """Raw-sample indices kept by decimation: every q-th counted back from the last (scored) sample."""
        n_keep = self.n_out_ + self.n_baseline_
        return (n_times - 1) - self.q_ * np.arange(n_keep - 1, -1, -1)

    def _finish(self, Yd: np.ndarray) -> np.ndarray:
        if self.n_baseline_:
            Yd = Yd[..., self.n_baseline_ :] - Yd[..., : self.n_baseline_].mean(axis=-1, keepdims=True)
        return np.ascontiguousarray(Yd)

    def _free_response(self, n_times: int) -> np.ndarray:
        """Zero-input response of the cascade to each unit initial state, shape (2 * n_sections, n_times)."""
        if n_times not in self._free_cache:
            n_sec = self.sos_.shape[0]
            eye = np.eye(2 * n_sec).reshape(2 * n_sec, n_sec, 2).transpose(1, 0, 2)  # (n_sec, n_state, 2)
            resp, _ = signal.sosfilt(self.sos_, np.zeros((2 * n_sec, n_times)), axis=-1, zi=eye)
            self._free_cache[n_times] = resp
        return self._free_cache[n_times]

    def describe(self) -> dict:
        """JSON-ready description for model cards."""
        self._check_fitted()
        return {
            "filter": "causal Butterworth SOS, forward only, steady-state start",
            "l_freq": self.l_freq,
            "h_freq": self.h_freq,
            "order": self.order,
            "reference": self.reference,
            "decimation": self.q_,
            "model_sfreq": self.model_sfreq_,
            "baseline_s": self.baseline_s,
            "n_sections": int(self.sos_.shape[0]),
        }


class ContinuousWindows:
    """Preprocessed windows of one recording, filtering it once; equal to :meth:`Preprocessor.transform` of the
    cut windows to rounding, at a fraction of the cost of filtering every window.

    Parameters
    ----------
    pre : Preprocessor
        Fitted.
    data : ndarray, shape (n_channels, n_samples)
        Raw EEG in volts; NaN/Inf anywhere raise :class:`~bci_brake.validation.ValidationError` (the recording is
        filtered as a whole, so one would reach every later window, while a cut window holds only its own).
    ends : ndarray of int, shape (n_windows,)
        Non-decreasing index of each window's last sample; ``ends - n_times + 1 >= 0``.
    n_times : int
        Raw window length in samples.
    n_threads : int
        Threads for the per-channel filtering (sosfilt releases the GIL).

    Notes
    -----
    The continuous cascade runs from the steady state of sample 0, one section at a time. In direct form II
    transposed the state after sample n is ``z1[n] = b2·u[n] − a2·v[n]`` and ``z0[n] = b1·u[n] − a1·v[n] +
    z1[n−1]`` (u, v: the section's input and output), so the state before every window start s is read off u and
    v at s−1 and s−2. A window's output is then the continuous output at its kept (decimated) samples plus the
    free response to ``init − state``, both through the baseline removal: a gather, a mean and one small
    matrix product (2 · n_sections columns) per window.
    """

    def __init__(self, pre, data: np.ndarray, ends: np.ndarray, n_times: int, n_threads: int = 1):
        if not isinstance(pre, Preprocessor):  # None or a text was an AttributeError of pre.fit
            raise ValidationError(f"pre: expected a Preprocessor, got {type(pre).__name__}")
        if not hasattr(pre, "sos_"):
            pre.fit()
        # a 1-D recording was an IndexError, a NaN or text n_times a raw ValueError/TypeError
        data = check_channels_by_samples(data)  # complex: not its real part alone
        n_times = check_count(n_times, "n_times")
        n_threads = check_count(n_threads, "n_threads")  # a text was the comparison's TypeError, as the bundle's
        ends = check_window_ends(ends, n_times, data.shape[1])
        starts = ends - (n_times - 1)
        pre._check_n_times(n_times)
        self.pre, self.n_times, self.starts = pre, int(n_times), starts
        self.keep = pre._kept_indices(n_times)
        # the free response to a unit state difference, through decimation and baseline removal
        self.free_out = pre._finish(pre._free_response(n_times)[:, self.keep])  # (2 n_sections, n_out)
        x = np.asarray(data, dtype=np.float64)
        if x.size:  # a NaN would stay in the recursive filter's state to the end of the recording
            check_finite(x, "data", ("channel", "sample"))
        x = pre._rereference(x, axis=0)
        n_ch = x.shape[0]
        self.y = np.empty_like(x)  # continuous output (n_ch, n_samples)
        self.delta = np.empty((n_ch, starts.size, 2 * pre.sos_.shape[0]))  # own minus continuous state

        def run(lo: int) -> None:
            self.y[lo : lo + _FILTER_CHANNELS], self.delta[lo : lo + _FILTER_CHANNELS] = self._filter(
                x[lo : lo + _FILTER_CHANNELS], starts
            )

        blocks = range(0, n_ch, _FILTER_CHANNELS)
        if n_threads <= 1:
            for lo in blocks:
                run(lo)
        else:  # sosfilt releases the GIL: channel blocks filter in parallel
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(int(n_threads)) as pool:
                list(pool.map(run, blocks))

    def _filter(self, x: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous output of channels `x`, shape (n_ch, n_samples), and per window its own initial state minus
        the continuous state at its start, shape (n_ch, n_windows, 2 n_sections)."""
        from scipy import signal

        sos, zi = self.pre.sos_, self.pre.zi_
        n_sec = sos.shape[0]
        delta = np.empty((x.shape[0], starts.size, n_sec, 2))
        first = x[:, starts]  # each window's first sample sets its own initial state
        before = np.stack([np.maximum(starts - 2, 0), np.maximum(starts - 1, 0)], axis=-1)  # samples s−2, s−1
        early, at0 = starts < 2, starts == 0
        u = x
        for j in range(n_sec):
            b1, b2, a1, a2 = sos[j, 1], sos[j, 2], sos[j, 4], sos[j, 5]
            z_init = x[:, 0:1] * zi[j]  # (n_ch, 2): steady state of sample 0
            v, _ = signal.sosfilt(sos[j : j + 1], u, axis=-1, zi=z_init[np.newaxis])
            ub, vb = u[:, before], v[:, before]  # (n_ch, n_windows, 2)
            z1_prev = b2 * ub[..., 0] - a2 * vb[..., 0]
            z1_prev[:, early] = z_init[:, 1:2]
            z0 = b1 * ub[..., 1] - a1 * vb[..., 1] + z1_prev
            z1 = b2 * ub[..., 1] - a2 * vb[..., 1]
            z0[:, at0], z1[:, at0] = z_init[:, 0:1], z_init[:, 1:2]
            delta[..., j, 0] = first * zi[j, 0] - z0
            delta[..., j, 1] = first * zi[j, 1] - z1
            u = v
        return u, delta.reshape(x.shape[0], starts.size, 2 * n_sec)

    def __len__(self) -> int:
        return int(self.starts.size)

    def windows(self, lo: int, hi: int) -> np.ndarray:
        """Model input of windows ``lo:hi``, shape (hi − lo, n_channels, n_out_), float64."""
        s = self.starts[lo:hi]
        kept = np.take(self.y, s[:, None] + self.keep[None, :], axis=1)  # (n_ch, n_win, n_keep)
        out = self.pre._finish(kept)
        out += self.delta[:, lo:hi] @ self.free_out
        return np.ascontiguousarray(out.transpose(1, 0, 2))


class StreamingFilter:
    """Continuous causal filtering with carried state: :meth:`push` chunks of any size.

    The output samples equal :meth:`Preprocessor.filter_continuous` on the concatenated input, whatever the
    chunking: the SOS state and the decimation phase are carried between calls.
    """

    def __init__(self, pre: Preprocessor):
        self.pre = pre
        self._state: np.ndarray | None = None
        self._phase = 0  # raw samples until the next kept sample

    def push(self, chunk: np.ndarray) -> np.ndarray:
        """Filter one chunk.

        Parameters
        ----------
        chunk : ndarray, shape (n_channels, n_samples)
            Raw EEG in volts.

        Returns
        -------
        out : ndarray, shape (n_channels, n_kept)
            Filtered, re-referenced samples at the model rate (kept samples are every q-th from the first).
        """
        x = np.asarray(check_channels_by_samples(chunk, "chunk"), dtype=np.float64)  # complex: not its real part
        if self._state is not None and x.shape[0] != self._state.shape[1]:
            raise ValidationError(f"chunk: expected {self._state.shape[1]} channels like the first chunk, got "
                                  f"{x.shape[0]}")
        if not np.isfinite(x).all():  # refused before it enters the filter state, where it would stay
            raise ValidationError("chunk: expected finite values, got NaN/Inf")
        # NumPy sums the channels of one column (or of a Fortran-ordered chunk) pairwise and of a C-ordered chunk
        # row by row: C order and a doubled single column give filter_continuous's bits for any chunking
        x, n = np.ascontiguousarray(x), x.shape[1]
        if n == 1:
            x = np.repeat(x, 2, axis=1)
        x = self.pre._rereference(x, axis=0)[:, :n]
        if n == 0:
            return np.empty((x.shape[0], 0))
        if self._state is None:
            self._state = self.pre.zi_[:, None, :] * x[np.newaxis, :, 0:1]
        y, self._state = signal.sosfilt(self.pre.sos_, x, axis=-1, zi=self._state)
        q = self.pre.q_
        out = y[:, self._phase :: q]
        self._phase = (self._phase - x.shape[1]) % q
        return out


def window_quality(
    Xp: np.ndarray, X_raw: np.ndarray, ptp_limit_v: float = PTP_LIMIT_V, flat_std_v: float = FLAT_STD_V
) -> np.ndarray:
    """Flag windows with artifacts: any preprocessed channel beyond `ptp_limit_v` peak-to-peak, or any raw
    channel flat (checked before re-referencing, which would hide it).

    Parameters
    ----------
    Xp : ndarray, shape (n_windows, n_channels, n_out)
        Preprocessed windows in volts.
    X_raw : ndarray, shape (n_windows, n_channels, n_times)
        The raw windows they came from, volts.

    Returns
    -------
    quality : ndarray of str, shape (n_windows,)
        ``"ok"`` or ``"artifact"``. Windows are reported, never dropped.
    """
    # in float64: a float32 std of a flat channel at a DC level of 0.3 V or more rounds above the flat limit
    return _quality(Xp, X_raw.std(axis=-1, dtype=np.float64), ptp_limit_v, flat_std_v)


def continuous_quality(
    Xp: np.ndarray, data: np.ndarray, ends: np.ndarray, n_times: int, ptp_limit_v: float = PTP_LIMIT_V,
    flat_std_v: float = FLAT_STD_V,
) -> np.ndarray:
    """:func:`window_quality` of windows cut from one recording, without cutting the raw windows.

    Parameters
    ----------
    Xp : ndarray, shape (n_windows, n_channels, n_out)
        Preprocessed windows in volts.
    data : ndarray, shape (n_channels, n_samples)
        The raw recording, volts.
    ends : ndarray of int, shape (n_windows,)
        Sample index of each window's last sample.
    n_times : int
        Raw window length in samples.

    Returns
    -------
    quality : ndarray of str, shape (n_windows,)
    """
    return _quality(Xp, rolling_std(data, ends, n_times).T, ptp_limit_v, flat_std_v)


def _quality(Xp: np.ndarray, raw_std: np.ndarray, ptp_limit_v: float, flat_std_v: float) -> np.ndarray:
    """The artifact rule: a preprocessed channel's peak-to-peak above the limit, or a flat raw channel
    (`raw_std`, shape (n_windows, n_channels))."""
    ptp = np.ptp(Xp, axis=-1).max(axis=-1) if Xp.shape[1] else np.zeros(len(Xp))  # aux-only models: no EEG
    flat = (raw_std < flat_std_v).any(axis=-1)
    return np.where((ptp > ptp_limit_v) | flat, "artifact", "ok")


def rolling_std(data: np.ndarray, ends: np.ndarray, n_times: int) -> np.ndarray:
    """Standard deviation of each channel over the raw windows ending at `ends`, shape (n_channels, n_windows).

    Running sums over the span the windows cover, centred on its mean first so that a DC offset costs no
    precision; equals ``windows.std(axis=-1)`` to rounding.
    """
    if not len(ends):  # no windows (as transform_continuous gives them): min() of nothing is a ValueError
        return np.empty((data.shape[0], 0))
    lo, hi = int(ends.min()) - n_times + 1, int(ends.max()) + 1
    seg = np.asarray(data[:, lo:hi], dtype=np.float64)
    seg = seg - seg.mean(axis=1, keepdims=True)
    c1 = np.zeros((seg.shape[0], seg.shape[1] + 1))
    c2 = np.zeros_like(c1)
    np.cumsum(seg, axis=1, out=c1[:, 1:])
    np.cumsum(seg * seg, axis=1, out=c2[:, 1:])
    b, a = ends - lo + 1, ends - lo + 1 - n_times
    mean = (c1[:, b] - c1[:, a]) / n_times
    var = (c2[:, b] - c2[:, a]) / n_times - mean * mean
    # the running sums round in proportion to the whole span's squares: beside a channel's stretch at a 0.4 V rail
    # a flat window reads tens of nV. Windows not far above that rounding are measured directly.
    tol = 4 * np.finfo(np.float64).eps * seg.shape[1] * c2[:, -1:] / n_times
    ch, w = np.nonzero(var < 1e3 * tol)
    if ch.size:
        var[ch, w] = seg[ch[:, None], a[w, None] + np.arange(n_times)].var(axis=-1)
    return np.sqrt(np.maximum(var, 0.0))

