"""ModelBundle: the causal preprocessor, the fitted estimator, the window spec and the model card, as one unit.

Everything that scores — training's inner folds aside — goes through :meth:`ModelBundle.predict_proba` (or
:meth:`ModelBundle.score`): raw windows in volts (the card's channel order, ``context_s + window_s`` long) in,
probability of brake intention out. Saving and loading are :mod:`.store`'s.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..detection import step_samples
from ..threads import fixed_blas
from ..validation import (
    ModelError,
    ValidationError,
    check_count,
    check_positive,
    check_real_array,
    check_recording,
    check_window_ends,
    check_windows,
    is_finite_number,
    shown,
)
from .card import ModelCard, check_model_name, shown_threshold

#: Windows preprocessed at once (bounds memory for large batches; results do not depend on it).
_CHUNK = 4096
#: Windows per work unit of continuous scoring: its float64 temporaries (~2 MB) stay in the CPU cache. Fixed, so
#: results never depend on the thread count.
CONTINUOUS_CHUNK = 256



@dataclass(frozen=True)
class ScoreResult:
    """Scores of a batch of raw windows.

    Attributes
    ----------
    p_brake : ndarray, shape (n,)
        Probability of brake intention.
    i_eeg : ndarray of int8, shape (n,)
        1 where ``p_brake >= threshold``.
    quality : ndarray of str, shape (n,)
        ``"ok"`` or ``"artifact"`` (:func:`~bci_brake.preprocessing.window_quality`).
    """

    p_brake: np.ndarray
    i_eeg: np.ndarray
    quality: np.ndarray


@fixed_blas()
def _compile_fast(preprocessor, estimator, n_times):
    try:
        from ..compiled import compile_fast_path
    except ImportError:
        return None
    return compile_fast_path(preprocessor, estimator, n_times)


class ModelBundle:
    """A trained brake-intention model.

    Parameters
    ----------
    preprocessor : Preprocessor
        Fitted causal preprocessing for raw windows at ``card.sfreq``.
    estimator : classifier
        Fitted; takes preprocessed windows (n, channels, n_out).
    window_spec : WindowSpec
        The windows it was trained on.
    card : ModelCard or dict
        The model card (see :func:`bci_brake.training.train`; a dict is read with :meth:`ModelCard.from_dict`);
        ``files`` is filled by :meth:`save`.
    """

    def __init__(self, preprocessor, estimator, window_spec, card: ModelCard | dict):
        self.preprocessor = preprocessor
        self.window_spec = window_spec
        self.card = card
        self._use_estimator(estimator)
        #: The driver the scores are calibrated to (:meth:`calibrate`); None: the training drivers' statistics.
        self.driver = None

    # -- identity and shape ----------------------------------------------------------------------------------
    @property
    def card(self) -> ModelCard:
        """The model card; assigning one (a ModelCard or its JSON object) also scores with its
        ``driver_calibration``."""
        return self._card

    @card.setter
    def card(self, card: ModelCard | dict) -> None:
        self._card = card if isinstance(card, ModelCard) else ModelCard.from_dict(card)
        self._calibration = self.score_calibration  # parsed once, not per score: it follows the card it is read from

    @property
    def name(self) -> str:
        """Model name (registry folder); validated on assignment."""
        return self.card.name

    @name.setter
    def name(self, value: str) -> None:
        self.card = replace(self.card, name=check_model_name(value))

    @property
    def version(self) -> int:
        """Positive integer version (registry sub-folder)."""
        return self.card.version

    @version.setter
    def version(self, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValidationError(f"version: expected a positive integer, got {value!r}")
        self.card = replace(self.card, version=int(value))

    @property
    def key(self) -> str:
        """``name@version``, as the HTTP API reports it."""
        return self.card.key

    @property
    def ch_names(self) -> list[str]:
        """EEG channels of the raw windows (their first rows)."""
        return list(self.card.ch_names)

    @property
    def aux_ch_names(self) -> list[str]:
        """Aux channels (e.g. ``EMG``) of the raw windows, after the EEG rows; empty for EEG-only models."""
        return list(self.card.aux_ch_names)

    @property
    def input_ch_names(self) -> list[str]:
        """Row order of the raw windows every scoring method takes: :attr:`ch_names`, then :attr:`aux_ch_names`."""
        return self.card.input_ch_names

    @property
    def sfreq(self) -> float:
        """Rate of the raw windows in Hz."""
        return self.card.sfreq

    @property
    def n_times(self) -> int:
        """Samples per raw window (``(context_s + window_s) * sfreq``)."""
        return self.card.n_times

    @property
    def threshold(self) -> float:
        """``p >= threshold`` counts as brake intention (``i_eeg = 1``)."""
        return self.card.threshold

    @property
    def score_calibration(self):
        """The card's :class:`~bci_brake.driver_calibration.ScoreCalibration`, or None (raw posteriors)."""
        from ..driver_calibration import ScoreCalibration

        d = self.card.driver_calibration
        return ScoreCalibration.from_dict(d) if d else None

    @property
    def needs_reference(self) -> bool:
        """True for re-centred models trained on several subjects until :meth:`set_reference` is called."""
        return bool(getattr(self.estimator, "needs_reference", False))

    @property
    def recentres(self) -> bool:
        """True for re-centred models (``recentering: unsupervised``), which :meth:`calibrate` re-centres to each
        new driver: also those of one training subject, which score without a new reference
        (:attr:`needs_reference` False) but would then be centred on that subject."""
        return self.card.recentering_method == "unsupervised" and hasattr(self.estimator, "set_reference")

    def __repr__(self) -> str:
        return (f"ModelBundle({self.key}, pipeline={self.card.pipeline['name']!r}, "
                f"channels={len(self.ch_names)}, sfreq={self.sfreq:g}, threshold={shown_threshold(self.threshold)})")

    # -- scoring ---------------------------------------------------------------------------------------------
    def _check(self, X_raw, name: str = "windows", check_units: bool = True) -> np.ndarray:
        return check_windows(X_raw, len(self.input_ch_names), self.n_times, name=name, check_units=check_units)

    def _eeg_rows(self, Xp: np.ndarray) -> np.ndarray:
        """The EEG rows of preprocessed windows (the artifact rule reads EEG amplitudes, not EMG envelopes)."""
        return Xp[:, : len(self.ch_names)]

    def _preprocess(self, X: np.ndarray) -> np.ndarray:
        return np.concatenate([self.preprocessor.transform(X[lo:lo + _CHUNK]) for lo in range(0, len(X), _CHUNK)])

    def _proba(self, Xp: np.ndarray) -> np.ndarray:
        return np.asarray(self.estimator.predict_proba(Xp), dtype=np.float64)[:, 1]

    @fixed_blas()
    def predict_proba(self, X_raw, driver=None) -> np.ndarray:
        """Probability of brake intention for raw windows.

        Parameters
        ----------
        X_raw : array-like, shape (n_windows, n_channels, n_times) or (n_channels, n_times)
            Raw EEG (and aux channels) in volts, rows in :attr:`input_ch_names` order, :attr:`n_times` samples
            at :attr:`sfreq` ending at the scored instants.
        driver : DriverState, optional
            The driver the windows come from (:meth:`driver_state`); default :attr:`driver`.

        Returns
        -------
        p : ndarray, shape (n_windows,), float64

        Raises
        ------
        ValidationError
            Wrong shape, NaN/Inf, or amplitudes that look like µV passed as volts.
        ModelError
            A re-centred cross-subject model without :meth:`set_reference`.
        """
        X = self._check(X_raw)
        if self._fast is not None:
            return self._deliver(np.asarray(self._fast(X), dtype=np.float64), driver)
        return self._deliver(np.concatenate([self._proba(self.preprocessor.transform(X[lo:lo + _CHUNK]))
                                             for lo in range(0, len(X), _CHUNK)]), driver)

    def _deliver(self, p_raw: np.ndarray, driver=None) -> np.ndarray:
        """The estimator's posterior as the bundle returns it: calibrated to the driver where the card says so."""
        if driver is not None:
            from ..driver_calibration import DriverState

            if not isinstance(driver, DriverState):
                raise ValidationError(f"driver: expected a DriverState (ModelBundle.driver_state), got "
                                      f"{type(driver).__name__}")
            # a state built by hand (e.g. read back from a file): a scale <= 0 reversed or zeroed every score
            if not (is_finite_number(driver.center) and is_finite_number(driver.scale) and driver.scale > 0):
                raise ValidationError(f"driver: expected a finite center and a scale > 0, got center "
                                      f"{shown(driver.center)}, scale {shown(driver.scale)}")
        if self._calibration is None:
            return p_raw
        return self._calibration.probability(p_raw, driver if driver is not None else self.driver)

    @fixed_blas()
    def score(self, X_raw, driver=None, name: str = "windows", check_units: bool = True) -> ScoreResult:
        """Probabilities, decisions and window quality of a batch in one call.

        The probabilities are exactly :meth:`predict_proba`'s; the quality flags come from the preprocessed
        windows (:func:`~bci_brake.preprocessing.window_quality`), in the same compiled pass where there is one
        (:meth:`~bci_brake.compiled.riemann.FastScorer.score`).

        Parameters
        ----------
        X_raw : array-like, shape (n_windows, n_channels, n_times) or (n_channels, n_times)
            As for :meth:`predict_proba`.
        driver : DriverState, optional
            As for :meth:`predict_proba`.
        name : str
            What `X_raw` is, for error messages (e.g. the request field it came from).
        check_units : bool
            Run the µV/V check on this batch; False where the caller judges units over a whole stream
            (:class:`~bci_brake.validation.StreamVoltsCheck`: streams and live sessions score one window at a
            time, and one electrode pop must not end them).
        """
        X = self._check(X_raw, name, check_units)
        if self._fast is not None:  # one compiled pass; its probabilities are predict_proba's to the last bit
            p_raw, quality = self._fast.score(X, len(self.ch_names))
        else:
            from ..preprocessing import window_quality

            Xp = self._preprocess(X)
            p_raw, quality = self._proba(Xp), window_quality(self._eeg_rows(Xp), X)
        p = self._deliver(p_raw, driver)
        return ScoreResult(p_brake=p, i_eeg=(p >= self.threshold).astype(np.int8), quality=quality)

    @fixed_blas()
    def predict_proba_continuous(self, data, ends, batch: int = 2048) -> np.ndarray:
        """Probabilities for many windows of one recording, filtering it once.

        Equal (to rounding) to :meth:`predict_proba` of the windows ``data[:, e - n_times + 1 : e + 1]``.

        Parameters
        ----------
        data : array-like, shape (n_channels, n_samples)
            Raw EEG (and aux channels) in volts at :attr:`sfreq`, rows in :attr:`input_ch_names` order.
        ends : array-like of int, shape (n_windows,)
            Non-decreasing sample index of each window's last sample (the scored instant).
        batch : int
            Windows per preprocessing chunk (bounds memory).

        Returns
        -------
        p : ndarray, shape (n_windows,)
        """
        return self._deliver(self._raw_continuous(data, ends, batch))

    def _raw_continuous(self, data, ends, batch: int = 2048) -> np.ndarray:
        batch = check_count(batch, "batch")
        data = check_recording(data, len(self.input_ch_names), self.n_times)
        ends = check_window_ends(ends, self.n_times, data.shape[1])
        if self._fast is not None:
            return np.asarray(self._fast.continuous(data, ends), dtype=np.float64)
        parts = [self._proba(Xp) for Xp in
                 self.preprocessor.iter_transform_continuous(data, ends, self.n_times, chunk=batch)]
        return np.concatenate(parts) if parts else np.empty(0)

    def score_continuous(self, data, ends, n_threads: int = 1, name: str = "data") -> ScoreResult:
        """Probabilities, decisions and window quality of many windows of one recording, filtering it once.

        Equal to :meth:`score` of the windows ``data[:, e - n_times + 1 : e + 1]`` (probabilities to rounding,
        tests check 1e-9; quality flags too, but for a channel whose standard deviation is within rounding of
        the flat limit).

        Parameters
        ----------
        data : array-like, shape (n_channels, n_samples)
            Raw EEG (and aux channels) in volts at :attr:`sfreq`, rows in :attr:`input_ch_names` order.
        ends : array-like of int, shape (n_windows,)
            Non-decreasing sample index of each window's last sample (the scored instant).
        n_threads : int
            Threads working on chunks of windows at once (results do not depend on it).
        name : str
            What `data` is, for error messages.
        """
        parts = list(self.iter_score_continuous(data, ends, n_threads=n_threads, name=name))
        if not parts:
            return ScoreResult(np.empty(0), np.empty(0, np.int8), np.empty(0, dtype="<U8"))
        return ScoreResult(*(np.concatenate([getattr(r, f) for r in parts]) for f in ("p_brake", "i_eeg", "quality")))

    def iter_score_continuous(self, data, ends, batch: int = 4096, n_threads: int = 1,
                              name: str = "data") -> Iterator[ScoreResult]:
        """:meth:`score_continuous` in batches of whole chunks of :data:`CONTINUOUS_CHUNK` windows, as many chunks as
        fit in `batch` and at least one (bounded memory, progress per batch).

        The recording is filtered once (:class:`~bci_brake.preprocessing.ContinuousWindows`); chunks of
        :data:`CONTINUOUS_CHUNK` preprocessed windows go to the compiled classifier
        (:func:`~bci_brake.compiled.riemann.compile_fast_classifier`, the estimator itself where it does not apply)
        and to the quality rule (:func:`~bci_brake.preprocessing.continuous_quality`) on `n_threads` threads.
        """
        from concurrent.futures import ThreadPoolExecutor

        from ..preprocessing import continuous_quality

        data = check_recording(data, len(self.input_ch_names), self.n_times, name=name)
        ends = check_window_ends(ends, self.n_times, data.shape[1])
        n_threads = check_count(n_threads, "n_threads")
        per_batch = max(1, check_count(batch, "batch") // CONTINUOUS_CHUNK)
        # BLAS runs one thread (reproducibly) while we compute, never while the caller holds a batch
        with fixed_blas():
            classify = self._preprocessed_classifier()
            cw = self.preprocessor.continuous(data, ends, self.n_times, n_threads=n_threads)

        def chunk(lo: int) -> tuple[np.ndarray, np.ndarray]:
            Xp = cw.windows(lo, lo + CONTINUOUS_CHUNK)
            return classify(Xp), continuous_quality(self._eeg_rows(Xp), data, ends[lo : lo + CONTINUOUS_CHUNK],
                                                    self.n_times)

        starts = list(range(0, len(cw), CONTINUOUS_CHUNK))
        with ThreadPoolExecutor(n_threads) as pool:  # our threads share the cores over fixed chunks
            for g in range(0, len(starts), per_batch):
                with fixed_blas():
                    done = list(pool.map(chunk, starts[g : g + per_batch]))
                p = self._deliver(np.concatenate([r[0] for r in done]))
                yield ScoreResult(p_brake=p, i_eeg=(p >= self.threshold).astype(np.int8),
                                  quality=np.concatenate([r[1] for r in done]))

    def _preprocessed_classifier(self) -> Callable[[np.ndarray], np.ndarray]:
        """Preprocessed windows → p: the compiled classifier where it covers the estimator (Riemannian
        pipelines; equal to the estimator within 1e-9), else the estimator itself. Built once per estimator."""
        if self._classify is None:
            from ..compiled import compile_fast_classifier

            fast = compile_fast_classifier(self.estimator, self.preprocessor.n_out_)
            self._classify = ((lambda Xp: np.asarray(fast(Xp), dtype=np.float64)) if fast is not None
                              else self._proba)  # fmt: skip
        return self._classify

    @fixed_blas()
    def set_reference(self, X_raw) -> ModelBundle:
        """Give a re-centred model unlabelled raw windows of the subject about to be scored.

        Parameters
        ----------
        X_raw : array-like, shape (n_windows, n_channels, n_times)
            Raw windows (volts) of that subject, any labels; a minute or more of driving gives a steady mean.
        """
        if not hasattr(self.estimator, "set_reference"):
            raise ModelError(f"{self.key}: expected a re-centred model (recentering: unsupervised), got "
                             f"recentering {self.card.recentering_method!r}")
        self.estimator.set_reference(self._preprocess(self._check(X_raw)))
        self._use_estimator(self.estimator)
        return self

    def _use_estimator(self, estimator) -> None:
        """Score with `estimator` (new, or changed in place): its compiled fast path follows it."""
        self.estimator = estimator
        self._fast = _compile_fast(self.preprocessor, estimator, self.n_times)
        self._classify = None

    @fixed_blas()
    def calibrate(self, eeg, seconds: float | None = None, name: str = "data"):
        """Adapt to a new driver from the start of that driver's unlabelled continuous EEG.

        From the first ``driver_calibration.calibration_s`` seconds (:data:`~bci_brake.driver_calibration.
        CALIBRATION_S` for models without a score calibration): a re-centred model (``recentering:
        unsupervised``) gets raw windows every second as its reference, and a bundle with a score calibration
        takes the driver's score statistics (:meth:`driver_state`) as :attr:`driver`. Later scores
        (:meth:`predict_proba`, :meth:`score`, the continuous methods) are then this driver's; calling it again
        re-calibrates to another driver. A bundle shared by several streams keeps one state per stream instead
        (:meth:`driver_state`, then ``score(X, driver=...)``).

        Parameters
        ----------
        eeg : array-like, shape (n_channels, n_samples)
            Raw EEG (and aux channels) in volts at :attr:`sfreq`, rows in :attr:`input_ch_names` order, from the
            driver's start; only the calibration seconds are read.
        seconds : float, optional
            Seconds to use instead of the card's.
        name : str
            What `eeg` is, for error messages.

        Returns
        -------
        driver : DriverState or None
            The driver's statistics (None without a score calibration).
        """
        from ..driver_calibration import CALIBRATION_S, calibration_windows, check_calibration_seconds

        cal = self._calibration
        if seconds is None:
            seconds = cal.calibration_s if cal is not None else CALIBRATION_S
        seconds = check_positive(seconds, "calibration_s")
        if cal is not None:  # refused before the reference changes
            check_calibration_seconds(seconds, self.n_times, self.sfreq, cal.step_s, self.key)
        span = check_recording(self._first_seconds(eeg, seconds, name, whole=self.recentres or cal is not None),
                               len(self.input_ch_names), self.n_times, name=name)
        before = self.estimator
        if self.recentres:
            import copy

            before = copy.deepcopy(self.estimator)  # the driver's statistics read the new reference's scores
            self.set_reference(calibration_windows(span, self.n_times, self.sfreq, seconds))
        try:
            self.driver = self.driver_state(span, seconds=seconds, name=name)
        except BaseException:
            if before is not self.estimator:  # a refusal leaves the bundle as it was
                self._use_estimator(before)
            raise
        return self.driver

    @fixed_blas()
    def driver_state(self, eeg, seconds: float | None = None, name: str = "data"):
        """A driver's score statistics from the start of its unlabelled EEG, without changing the bundle.

        Parameters
        ----------
        eeg : array-like, shape (n_channels, n_samples)
            As for :meth:`calibrate`.
        seconds : float, optional
            Seconds to use instead of the card's ``driver_calibration.calibration_s``.
        name : str
            What `eeg` is, for error messages.

        Returns
        -------
        driver : DriverState or None
            None for a bundle without a score calibration.
        """
        from ..driver_calibration import DriverState, check_calibration_seconds

        cal = self._calibration
        if cal is None:
            return None
        seconds = check_calibration_seconds(cal.calibration_s if seconds is None else seconds, self.n_times,
                                            self.sfreq, cal.step_s, self.key)
        span = check_recording(self._first_seconds(eeg, seconds, name, whole=True), len(self.input_ch_names),
                               self.n_times, name=name)
        ends = np.arange(self.n_times - 1, span.shape[1], step_samples(cal.step_s, self.sfreq))
        return DriverState.from_scores(self._raw_continuous(span, ends), cal.step_s)

    def _first_seconds(self, eeg, seconds: float, name: str = "data", whole: bool = False):
        """The first `seconds` of `eeg` (shape (n_channels, n_samples)), checked only as an array of numbers
        (:func:`~bci_brake.validation.check_real_array`, which refuses a mask slicing would keep): only they are
        read, so a NaN stretch later in the drive must not refuse its calibration. Other shapes are passed on for
        :func:`~bci_brake.validation.check_recording` to refuse. `whole`: `eeg` must hold all `seconds`
        (:func:`~bci_brake.driver_calibration.check_calibration_span`), as a calibration reads them."""
        from ..driver_calibration import check_calibration_span

        eeg = check_real_array(eeg, name)
        if eeg.ndim != 2:
            return eeg
        if whole:
            check_calibration_span(eeg.shape[1], seconds, self.sfreq, name)
        return eeg[:, : int(round(seconds * self.sfreq))]

    # -- persistence -----------------------------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write the bundle directory atomically: ``card.json`` plus ``model.skops`` or ``model.pt``.

        `path` must not exist, be empty, or hold a bundle (which is replaced). A re-centred model's reference
        (:meth:`set_reference`) is saved with its weights; a bundle whose scores :meth:`calibrate` mapped to one
        driver (:attr:`driver`) is refused, since a card holds no driver and it would load half calibrated.

        Returns
        -------
        path : Path
        """
        from .store import save_bundle

        self.card = save_bundle(self, path)
        return Path(path)
