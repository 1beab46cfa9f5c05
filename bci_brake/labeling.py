"""Per-frame brake-intention labels for the driving trainer: I_EEG beside I_brake for every simulator frame.

For each frame of the simulator log:

1. ``t_eeg`` = the frame's ``t_sim`` mapped through the recording's clock fit (:func:`bci_brake.align`);
2. the **scored instant** is the last EEG sample at or before ``t_eeg`` (sample ``floor(t_eeg · sfreq)``): causal,
   a label never uses EEG recorded after its frame;
3. the raw window ending there (the bundle's ``context_s + window_s``) is scored by the model: ``p_eeg``, and
   ``i_eeg`` is the card's :class:`~bci_brake.detection.DetectionRule` evidence at that frame ``>= threshold``
   (with ``evidence_s = 0``: ``p_eeg >= threshold``). A model with a new-driver score calibration (trained with
   continuous recordings) is first calibrated to the recording's driver from its first ``calibration_s``
   seconds of unlabelled EEG (:meth:`ModelBundle.calibrate`): ``p_eeg`` is then a probability of brake
   intention at the frame rate of continuous driving, and the threshold keeps the card's false-alarm budget on
   this driver. The frames inside those seconds are labelled too, with statistics taken from the same
   seconds (unlabelled EEG only);
4. ``i_brake`` = the pedal: the frame log's ``brake > 0.1`` (the press threshold of
   :func:`bci_brake.events.pedal_onsets`), or the EEG's ``brake`` channel at the scored instant where the log
   has no pedal value;
5. ``quality``: ``outside_recording`` (``t_eeg`` before the first sample or at/after ``n_samples / sfreq``),
   ``insufficient_context`` (the window would start before the recording), ``artifact`` (the model's window
   check: :func:`~bci_brake.preprocessing.window_quality`), else ``ok``. Where no window exists ``p_eeg`` is NaN
   and ``i_eeg`` is 0 — the columns stay binary; validity is ``quality == "ok"`` (artifact windows keep their
   score), see :class:`bci_brake.trainer_dataset.FrameLabelDataset`.

Output schema (:data:`LABEL_COLUMNS`, DESIGN.md): subject, session, run (``""`` when absent), frame, t_sim, t_eeg
(s), p_eeg, i_eeg (int8), i_brake (int8), quality, model (``name@version``); one row per frame in frame order.

**Fast path.** Frames come every 50 ms and windows are 1 s long, so each EEG sample lies in ~20 windows. The
in-process scorer (:meth:`ModelBundle.iter_score_continuous`) filters each recording once: a causal filter's
output over a window equals the continuous
output plus the free response to the difference between the window's own initial state (steady state of its
first sample, what :meth:`Preprocessor.transform` uses) and the continuous state there. The continuous states
at all window starts come from the cascade's per-section signals (direct form II transposed) in a few vectorised
operations, instead of pausing the filter at every window start
(:class:`bci_brake.preprocessing.ContinuousWindows`). The preprocessed windows go to the pipelines' compiled
classifier (:func:`bci_brake.compiled.riemann.compile_fast_classifier`, the estimator itself where it does not
apply) and to the quality check, in chunks spread over threads. The result
equals :meth:`ModelBundle.predict_proba` on the cut windows to rounding (tests check 1e-9) and the quality
flags equal :meth:`ModelBundle.score`'s.

**Remote models.** ``model="http://HOST:PORT/v1/models/NAME[@VERSION]"`` scores through
:class:`bci_brake.client.BrakeClient`: windows are cut here and sent as float64 ``.npy`` in batches, so the
labels equal the in-process ones. A re-centred model is refused over HTTP (unless ``calibration_s=0``): the
server keeps its training subject's reference, where in process it is re-centred to each driver.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from .bundle import ModelCard
from .detection import step_samples
from .io.bids import natural_key
from .recording import checked_recording
from .threads import fixed_blas, usable_cores
from .validation import (
    DataFormatError,
    ModelError,
    SampleRangeError,
    ValidationError,
    check_count,
    check_flag,
    check_path,
    check_positive,
    check_recording,
    check_sfreq,
    check_window_ends,
    is_finite_number,
    is_real_number,
    shown,
)

#: Columns of a labels table, in order.
LABEL_COLUMNS = (
    "subject", "session", "run", "frame", "t_sim", "t_eeg", "p_eeg", "i_eeg", "i_brake", "quality", "model",
)  # fmt: skip
#: Columns a fused model adds (``label_frames(fused_model=...)``): its probability and decision — brake intention
#: read from EEG *and the leg EMG*, so movement too, not brain intention alone —, the quality of its window (one
#: of :data:`QUALITIES`: its window may need more context than the EEG model's) and its ``name@version``.
FUSED_COLUMNS = ("p_fused", "i_fused", "fused_quality", "fused_model")
#: Values of the ``quality`` column.
QUALITIES = ("ok", "artifact", "insufficient_context", "outside_recording")
#: Pedal position above which a frame counts as braking (the press threshold of ``events.pedal_onsets``).
PEDAL_THRESHOLD = 0.1
#: What scorers yield per batch: (n_windows, p_eeg (n,), quality (n,)).
Batch = tuple[int, np.ndarray, np.ndarray]
#: How a CSV may write a missing number: empty (pandas' default), ``NaN`` (``to_csv(na_rep="NaN")``), ``nan``.
NAN_TEXT = ("", "NaN", "nan")
#: Label-table format version, part of the resume digest: parts from another format are never reused.
FORMAT_VERSION = 1


def check_uncalibrated(card: ModelCard, name: str) -> None:
    """Refuse scoring a new driver without calibration with a model that needs the driver's reference (a
    re-centred model trained on several subjects, whose card's ``recentering.scoring_needs`` says so): it keeps
    no training reference to fall back on. A re-centred model of one subject keeps that subject's."""
    if card.recentering.get("scoring_needs", "none") != "none":
        raise ValidationError(f"{name}: expected calibration seconds for {card.name}, which re-centres to each "
                              "driver's own first seconds of EEG, got none (no calibration)")


# ------------------------------------------------------------------------------------------------- scorers
class LocalScorer:
    """Scores windows of one recording in process, through :meth:`ModelBundle.iter_score_continuous`.

    Parameters
    ----------
    bundle : ModelBundle
    n_threads : int
        Threads working on chunks of windows at once.
    source : str or path-like, optional
        The bundle directory `bundle` was loaded from (:func:`as_scorer`): worker processes of
        :func:`label_dataset` load it from there. None for a bundle object.
    """

    def __init__(self, bundle, n_threads: int = 1, source=None):
        self.bundle = bundle
        self.source = source
        self.n_threads = check_count(n_threads, "n_threads")
        self.ch_names = bundle.input_ch_names
        self.sfreq = bundle.sfreq
        self.n_times = bundle.n_times
        self.threshold = bundle.threshold
        self.model = bundle.key

    def identity(self) -> str:
        """What the labels depend on: the card (weights' sha256 included once saved)."""
        return json.dumps(self.bundle.card.to_dict(), sort_keys=True, default=str)

    @property
    def card(self) -> ModelCard:
        return self.bundle.card

    def calibrate(self, data: np.ndarray, seconds: float | None, name: str = "data"):
        """Calibrate to the driver of `data` (see :meth:`ModelBundle.calibrate`); ``seconds=0``: the training
        drivers' statistics (refused for a re-centred model, which has no reference but the driver's own)."""
        if seconds == 0:
            check_uncalibrated(self.card, "calibration_s")
            self.bundle.driver = None
            return None
        return self.bundle.calibrate(data, seconds=seconds, name=name)

    def score(self, data: np.ndarray, ends: np.ndarray, batch_size: int, name: str = "data") -> Iterator[Batch]:
        """Yield ``(n_windows, p, quality)`` per batch of windows ending at `ends` (see
        :meth:`ModelBundle.iter_score_continuous` for the batch sizes).

        Parameters
        ----------
        data : ndarray, shape (n_channels, n_samples)
            Raw EEG in volts, channels in :attr:`ch_names` order.
        ends : ndarray of int, shape (n_windows,)
            Non-decreasing sample index of each window's last sample.
        batch_size : int
            Windows per yielded batch.
        name : str
            What `data` is, for error messages.
        """
        for r in self.bundle.iter_score_continuous(data, ends, int(batch_size), self.n_threads, name=name):
            yield r.p_brake.size, r.p_brake, r.quality


class RemoteScorer:
    """Scores windows through a scoring server (:class:`bci_brake.client.BrakeClient`), in batches.

    Parameters
    ----------
    url : str
        ``http(s)://HOST:PORT/v1/models/NAME[@VERSION]`` (or the server's base URL when it serves one model).
    api_key : str, optional
    timeout_s : float
        Longest wait for each answer of the server, s.
    """

    def __init__(self, url: str, api_key: str | None = None, timeout_s: float = 60.0):
        from .client import BrakeClient

        self.url = url
        self.client = BrakeClient(url, api_key=api_key, timeout=check_positive(timeout_s, "timeout_s"))
        try:
            card = served_card(self.client, url)
        except BaseException:  # no scorer to close later: the client's connections would be left open
            self.client.close()
            raise
        self.card = card
        self.ch_names = card.input_ch_names
        self.sfreq = card.sfreq
        self.n_times = card.n_times
        self.threshold = card.threshold
        self.model = card.key
        from .driver_calibration import ScoreCalibration

        self._calibration = (ScoreCalibration.from_dict(card.driver_calibration) if card.driver_calibration
                             else None)
        self.driver = None

    def identity(self) -> str:
        return json.dumps(self.card.to_dict(), sort_keys=True, default=str)

    def calibrate(self, data: np.ndarray, seconds: float | None, name: str = "data"):
        """Calibrate to the driver of `data` here: the server's scores (under the training drivers' statistics)
        of the first `seconds` are mapped back to raw scores with the card's calibration, whose statistics then
        re-map every later score — the same numbers as :meth:`ModelBundle.calibrate` in process. A re-centred
        model is refused unless ``seconds=0``: the server cannot re-centre it to this driver."""
        from .driver_calibration import DriverState, check_calibration_seconds, check_calibration_span

        self.driver = None
        if seconds == 0:
            check_uncalibrated(self.card, "calibration_s")
            return None
        if self.card.recentering_method == "unsupervised":  # the server keeps the training subject's reference
            raise ModelError(f"{self.url}: expected a model the server scores as this process would, got a "
                             "re-centred one, which is re-centred to each driver in process: label with the "
                             "bundle's folder, or with calibration_s=0 to keep the training subject's reference")
        cal = self._calibration
        if cal is None:
            return None
        # refused as ModelBundle.calibrate refuses them (an inf or NaN would fail in int() below)
        seconds = check_calibration_seconds(check_positive(cal.calibration_s if seconds is None else seconds,
                                                           "calibration_s"), self.n_times, self.sfreq, cal.step_s,
                                            self.model)
        check_calibration_span(data.shape[1], seconds, self.sfreq, name)
        n = int(round(seconds * self.sfreq))
        ends = np.arange(self.n_times - 1, n, step_samples(cal.step_s, self.sfreq))
        # only the seconds read are checked, as in process: a NaN stretch later in the drive is no reason to refuse
        p = np.concatenate([b[1] for b in self.score(data[:, :n], ends, 4096, name=name)] or [np.empty(0)])
        self.driver = DriverState.from_logits(cal.raw_logit(p), cal.step_s)
        return self.driver

    def score(self, data: np.ndarray, ends: np.ndarray, batch_size: int, name: str = "data") -> Iterator[Batch]:
        """As :meth:`LocalScorer.score`; the recording is checked here, before any window is sent."""
        data = check_recording(data, len(self.ch_names), self.n_times, name=name)
        # checked as in process: an end before the first full window would index the view from its far end
        ends = check_window_ends(ends, self.n_times, data.shape[1])
        if not ends.size:  # nothing to cut (the view refuses a recording shorter than one window)
            return
        view = np.lib.stride_tricks.sliding_window_view(data, self.n_times, axis=1)  # (ch, n_starts, n_times)
        for lo in range(0, ends.size, batch_size):
            e = ends[lo : lo + batch_size]
            X = np.ascontiguousarray(view[:, e - self.n_times + 1].transpose(1, 0, 2), dtype=np.float64)
            # pinned to the version whose card was read (a URL without one names the latest, which a restarted
            # server may have moved on)
            scores = self.client.score(X, self.sfreq, model=self.model)
            if scores.model != self.model:
                raise ValidationError(f"{self.url}: expected scores from {self.model}, got {scores.model} "
                                      "(the server switched models during labeling)")  # fmt: skip
            p = np.asarray(scores.p_brake, dtype=np.float64)
            if self.driver is not None:  # the server's scores, re-mapped from its statistics to this driver's
                p = self._calibration.probability_of_logit(self._calibration.raw_logit(p), self.driver)
            yield len(e), p, np.asarray(scores.quality)

    def close(self) -> None:
        self.client.close()


def is_url(model) -> bool:
    """True for an ``http://`` or ``https://`` model reference."""
    return isinstance(model, str) and model.lower().startswith(("http://", "https://"))


def served_card(client, url: str) -> ModelCard:
    """The card of the model `client` (a :class:`~bci_brake.client.BrakeClient` on `url`) is served with."""
    return ModelCard.from_dict(client.model_card(), name=f"{url}: card", strict=False)


def as_scorer(model, api_key: str | None = None, n_threads: int = 1, timeout_s: float = 60.0):
    """A scorer for a ModelBundle, a bundle directory or a server URL (`n_threads` for in-process scoring,
    `timeout_s` the longest wait for each answer of a server).

    A ModelBundle object is copied: calibrating the scorer to a recording's driver leaves the caller's bundle as
    it was."""
    import copy

    from .bundle import ModelBundle, load_model

    if isinstance(model, LocalScorer | RemoteScorer):
        return model
    if isinstance(model, ModelBundle):
        return LocalScorer(copy.deepcopy(model), n_threads)
    if is_url(model):
        return RemoteScorer(model, api_key=api_key, timeout_s=timeout_s)
    if isinstance(model, str | os.PathLike):
        return LocalScorer(load_model(model), n_threads, source=model)
    raise ValidationError(f"model: expected a ModelBundle, a bundle directory or an http(s) URL, got {model!r}")


# -------------------------------------------------------------------------------------------------- labels
@fixed_blas()
def label_frames(
    recording,
    model,
    frames: pd.DataFrame | None = None,
    alignment=None,
    batch_size: int = 4096,
    progress: bool = False,
    api_key: str | None = None,
    tolerance_ms: float = 5.0,
    n_threads: int | None = None,
    calibration_s: float | None = None,
    fused_model=None,
    timeout_s: float = 60.0,
) -> pd.DataFrame:
    """Label every simulator frame of one recording with I_EEG (model) and I_brake (pedal).

    ``p_eeg``/``i_eeg`` always come from an EEG-only `model` (brain intention); a model that reads aux channels
    (EMG) is refused there. `fused_model` (e.g. ``fusion-eeg-emg``) adds :data:`FUSED_COLUMNS` from the same
    windows, so a trainer can choose between brain intention and the earlier-but-movement-aware fused detector.

    Parameters
    ----------
    recording : Recording
        EEG (at the model's sampling rate, with the model's channels), events and frame log.
    model : ModelBundle, path-like or str
        A bundle, a bundle directory, or a scoring-server URL ``http(s)://HOST:PORT/v1/models/NAME[@VERSION]``.
        A bundle is calibrated to the driver as a copy; the one passed is left as it was.
    frames : DataFrame, optional
        Frame log (default ``recording.frames``); validated and put in frame order.
    alignment : AlignmentFit, optional
        The clock fit to use (default: :func:`bci_brake.align` of `recording` and `frames`).
    batch_size : int
        Windows scored at once (memory) or sent per request (HTTP).
    progress : bool
        Show a progress bar over the frames.
    api_key : str, optional
        For a server URL that requires one.
    tolerance_ms : float
        Alignment tolerance (see :func:`bci_brake.align`) when `alignment` is None.
    n_threads : int, optional
        Threads for in-process scoring (default: the CPUs this process may use).
    calibration_s : float, optional
        Seconds of the recording's EEG the model calibrates to its driver from (default: the card's, 120 s);
        0 = no calibration (the training drivers' statistics). Ignored by models without a score calibration
        (but for re-centring).
    fused_model : ModelBundle, path-like or str, optional
        A model reading EEG and EMG (or EMG alone); its scores go to ``p_fused``/``i_fused`` (``quality`` stays
        the EEG model's, ``fused_model`` names it). The recording must hold its aux channels.
    timeout_s : float
        Longest wait for each answer of a scoring server, s (one request: at most 1024 windows and 8 MiB, so
        fewer than `batch_size` windows of 60 channels × 200 samples).

    Returns
    -------
    labels : DataFrame, shape (n_frames, 11) or (n_frames, 15) with `fused_model`
        :data:`LABEL_COLUMNS` (then :data:`FUSED_COLUMNS`), one row per frame in frame order (see the module
        docstring).

    Raises
    ------
    ValidationError
        No frame log, a sampling rate other than the model's, missing channels (aux ones named), no pedal on
        either side, a `model` reading aux channels, a `fused_model` reading none.
    AlignmentError
        The clocks cannot be aligned within `tolerance_ms`.
    """

    from .alignment import AlignmentFit, align
    from .io.frames import validate_frames

    batch_size = check_count(batch_size, "batch_size")
    timeout_s = check_positive(timeout_s, "timeout_s")  # a bundle does not use it, but 0 is a mistake either way
    progress = check_flag(progress, "progress")
    _check_calibration_s(calibration_s)
    checked_recording(recording)
    frames = recording.frames if frames is None else frames
    if frames is None:
        raise ValidationError(f"{recording.key}: expected a simulator frame log to label, got none")
    frames = validate_frames(frames, what=f"{recording.key} frames")
    if alignment is not None and not isinstance(alignment, AlignmentFit):
        raise ValidationError(f"alignment: expected an AlignmentFit (bci_brake.align), got {type(alignment).__name__}")
    fit = alignment if alignment is not None else align(recording, frames, tolerance_ms=tolerance_ms)
    n_threads = usable_cores() if n_threads is None else n_threads
    t_sim = frames["t_sim"].to_numpy(dtype=np.float64)
    t_eeg = fit.to_eeg(t_sim)
    scorers = []
    try:
        scorer = as_scorer(model, api_key=api_key, n_threads=n_threads, timeout_s=timeout_s)
        scorers.append((scorer, model))
        _check_signals(scorer, fused=False)
        if fused_model is not None:  # checked before the EEG model scores the whole recording, as label_dataset does
            fused = as_scorer(fused_model, api_key=api_key, n_threads=n_threads, timeout_s=timeout_s)
            scorers.append((fused, fused_model))
            _check_signals(fused, fused=True)
        for sc, _ in scorers:  # a fused model's missing EMG was found once the EEG model had scored every frame
            recording.check_channels(sc.card.ch_names, sc.card.aux_ch_names)
        p_eeg, quality, end = _score_frames(recording, scorer, t_eeg, calibration_s, batch_size, progress)
        if fused_model is not None:
            p_fused, fused_quality, end_fused = _score_frames(recording, fused, t_eeg, calibration_s, batch_size,
                                                              progress)
    finally:
        for sc, given in scorers:
            if isinstance(sc, RemoteScorer) and sc is not given:
                sc.close()
    i_eeg = _decisions(p_eeg, end, t_eeg, scorer)
    extra = {} if fused_model is None else {"p_fused": p_fused, "i_fused": _decisions(p_fused, end_fused, t_eeg, fused),
                                            "fused_quality": fused_quality.astype(str), "fused_model": fused.model}
    return pd.DataFrame(
        {
            "subject": str(recording.subject),
            "session": str(recording.session or ""),
            "run": str(recording.run or ""),
            "frame": frames["frame"].to_numpy(dtype=np.int64),
            "t_sim": t_sim,
            "t_eeg": t_eeg,
            "p_eeg": p_eeg,
            "i_eeg": i_eeg,
            "i_brake": _i_brake(recording, frames, end),
            "quality": quality.astype(str),
            "model": scorer.model,
            **extra,
        },
        columns=list(LABEL_COLUMNS) + (list(FUSED_COLUMNS) if extra else []),
    )


def _check_calibration_s(calibration_s) -> None:
    """Refuse a `calibration_s` that is neither None, 0 nor positive now: each scorer checks it only when a frame
    of the recording is scored."""
    if calibration_s is None or (is_real_number(calibration_s) and calibration_s == 0):
        return
    if not (is_finite_number(calibration_s) and calibration_s > 0):
        raise ValidationError(f"calibration_s: expected 0 (no calibration) or a positive finite number of seconds, got "
                              f"{shown(calibration_s)}")


def _check_signals(scorer, fused: bool) -> None:
    """``p_eeg`` comes from EEG alone; the fused columns from a model that reads aux channels."""
    aux = scorer.card.aux_ch_names
    if not fused and aux:
        raise ValidationError(f"model: expected an EEG-only model for p_eeg (brain intention), got {scorer.model} "
                              f"which reads {', '.join(aux)}; pass it as the fused model (--fused-model)")
    if fused and not aux:
        raise ValidationError(f"fused model: expected a model reading aux channels (EMG), got {scorer.model} "
                              "which reads EEG only; pass it as the model (--model)")


def _score_frames(recording, scorer, t_eeg: np.ndarray, calibration_s, batch_size: int, progress: bool):
    """``(p, quality, end)`` of every frame at EEG times `t_eeg` (s) under one scorer; `end` is each frame's
    scored sample (see the module docstring)."""
    from tqdm.auto import tqdm

    check_sfreq(recording.sfreq, scorer.sfreq, name=f"{recording.key} sfreq (the model's rate)")
    n_samples = int(recording.raw.n_times)
    # last sample at or before t_eeg; held within a sample of the recording first, as a stamp far beyond it (a
    # corrupt 1e17 s) overflowed int64 and wrapped round to a sample inside it
    end = np.floor(np.clip(t_eeg * scorer.sfreq, -1.0, n_samples) + 1e-9).astype(np.int64)
    inside = (t_eeg >= 0) & (end < n_samples)
    scored = inside & (end - scorer.n_times + 1 >= 0)
    quality = np.where(~inside, "outside_recording", np.where(~scored, "insufficient_context", "ok")).astype(object)
    p = np.full(t_eeg.size, np.nan)
    idx = np.flatnonzero(scored)
    if idx.size:
        idx = idx[np.argsort(end[idx], kind="stable")]  # windows in time order (t_sim may tie)
        # EEG then the model's aux channels; each scorer checks the data (NaN/Inf, µV) before scoring
        data = recording.channel_data(scorer.card.ch_names, scorer.card.aux_ch_names)
        try:
            scorer.calibrate(data, calibration_s, name=f"{recording.key} EEG")
            with tqdm(total=idx.size, desc=recording.key, unit="frame", disable=not progress, leave=False) as bar:
                pos = 0
                for n, p_b, q in scorer.score(data, end[idx], int(batch_size), name=f"{recording.key} EEG"):
                    sel = idx[pos : pos + n]
                    p[sel], quality[sel] = p_b, q
                    pos += n
                    bar.update(n)
        except SampleRangeError as exc:  # found in the model's channel order, not the file's: named by its name
            _, c, t = exc.index
            raise exc.at(f"channel {shown(scorer.card.input_ch_names[c])}, sample {t}") from None
    return p, quality, end


def _decisions(p_eeg: np.ndarray, end: np.ndarray, t_eeg: np.ndarray, scorer) -> np.ndarray:
    """``i_eeg`` per frame: the card's detection evidence ``>= threshold`` (int8, 0 where no score); `end` are
    the frames' scored samples, `t_eeg` their EEG times (s).

    The evidence accumulates over the scored frames in time order (a frame without a score adds none). This is
    the state a live session reports per step; ``k_consecutive`` and ``refractory_s`` shape *alarms* (events),
    not the state."""
    from .detection import DetectionRule, fitted_step_s, median_step_s

    rule = DetectionRule.from_threshold_rule(scorer.card.threshold_rule)
    ok = np.isfinite(p_eeg)
    out = np.zeros(p_eeg.size, dtype=np.int8)
    idx = np.flatnonzero(ok)
    if idx.size:
        idx = idx[np.argsort(end[idx], kind="stable")]
        step_s = median_step_s(t_eeg[idx])  # times, not samples: 50 ms is 12.5 samples at 250 Hz
        if idx.size > 1:
            rule.check_step(step_s, fitted_step_s(scorer.card.threshold_rule), name=FRAME_STEP_NAME)
        out[idx] = rule.evidence(p_eeg[idx], step_s) >= scorer.threshold
    return out


#: How a refused frame step is named (``label`` and live sessions).
FRAME_STEP_NAME = "frames (the frame log's step)"


def _i_brake(recording, frames: pd.DataFrame, end: np.ndarray) -> np.ndarray:
    """Pedal state per frame: the log's brake value, else the EEG pedal channel at the scored sample `end`."""
    brake = frames["brake"].to_numpy(dtype=np.float64)
    missing = ~np.isfinite(brake)
    if missing.any():
        eeg = recording.aux("brake")
        if eeg is None:
            raise ValidationError(
                f"{recording.key}: expected a brake pedal in the frame log or an EEG brake channel, got neither "
                f"for {int(missing.sum())} frames"
            )
        eeg = np.asarray(eeg, dtype=np.float64)
        outside = missing & ((end < 0) | (end >= eeg.size))
        if outside.any():
            raise ValidationError(
                f"{recording.key}: expected a brake value in the frame log for frames outside the EEG recording, "
                f"got {int(outside.sum())} such frames without one (the EEG brake channel cannot say what the "
                "pedal did there)"
            )
        brake = np.where(missing, eeg[np.clip(end, 0, eeg.size - 1)], brake)
    return (brake > PEDAL_THRESHOLD).astype(np.int8)


# ------------------------------------------------------------------------------------------- label files
def write_labels(df: pd.DataFrame, path) -> Path:
    """Write a labels table atomically; the format follows the suffix (``.parquet`` or ``.csv``)."""
    from .atomic import atomic_path

    path = Path(path)
    fmt = label_format(path)
    with atomic_path(path) as tmp:
        if fmt == "csv":
            df.to_csv(tmp, index=False, lineterminator="\n")
        else:
            df.to_parquet(tmp, index=False, engine="pyarrow", compression="zstd")
    return path


def label_format(path, name: str = "out") -> str:
    """``"parquet"`` or ``"csv"`` from a file name; anything else is a ValidationError naming `name`."""
    suffix = Path(path).suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise ValidationError(f"{name}: expected a .parquet or .csv file name, got {Path(path).name!r}")
    return suffix[1:]


def read_labels(path) -> pd.DataFrame:
    """Read a labels file written by :func:`write_labels` (``.parquet`` or ``.csv``) with the schema's dtypes.

    A CSV from another tool may leave ``i_eeg`` (``i_fused``) empty (or write NaN as ``NaN`` or ``nan``, as it may
    a missing ``p_eeg``) where the frame's EEG (fused) label is masked
    — quality not ``"ok"`` or no probability, as :class:`~bci_brake.trainer_dataset.FrameLabelDataset` masks it —
    which reads as NaN (a float column), as the same table does from Parquet.
    """
    path = check_path(path)  # None or a number: a raw TypeError from Path
    fmt = label_format(path, "labels file")
    if path.is_dir():  # e.g. a Parquet dataset of part files, as Spark or dask write one
        raise DataFormatError(f"{path}: expected a labels file, got a folder (a dataset of part files? read it "
                              "with pandas.read_parquet and pass the table)")
    if not path.is_file():
        raise DataFormatError(f"{path}: labels file not found")
    try:
        if fmt == "csv":
            text = {c: str for c in ("subject", "session", "run", "quality", "model", "fused_quality", "fused_model")}
            # no default NA spellings: a subject "NA" stays text; a probability's NaN may be written "NaN" or "nan"
            # (to_csv's na_rep, numpy), which read as a column of text
            df = pd.read_csv(path, dtype=text, keep_default_na=False,
                             na_values={"p_eeg": list(NAN_TEXT), "p_fused": list(NAN_TEXT)})
        else:
            return pd.read_parquet(path)
    except (ValueError, OSError, KeyError) as exc:  # pyarrow and pandas errors for corrupt or foreign files
        raise DataFormatError(f"{path}: cannot read labels ({exc})") from None
    for c, p, q in (("i_eeg", "p_eeg", "quality"), ("i_brake", None, None), ("i_fused", "p_fused", "fused_quality")):
        if c in df.columns:
            # an empty decision is allowed where the label is masked anyway (i_brake has no mask)
            masked = np.zeros(len(df), bool)
            if p in df.columns:
                masked |= df[p].isna().to_numpy()
            if q in df.columns:
                masked |= df[q].to_numpy() != "ok"
            df[c] = _csv_decisions(df[c], f"{path}: {c}", masked)
    return df


def _csv_decisions(column: pd.Series, what: str, masked: np.ndarray) -> pd.Series:
    """A CSV column of 0/1 decisions as int8 (float64 with NaN where an empty cell, or one of :data:`NAN_TEXT`, sits
    on a `masked` row); another empty cell or another value is named with its row."""
    values = pd.to_numeric(column, errors="coerce")
    empty = column.isin(NAN_TEXT).to_numpy() & masked
    bad = ~values.isin((0, 1)).to_numpy() & ~empty
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataFormatError(f"{what}: expected 0 or 1 in every row, got {shown(str(column.iloc[i]))} at row {i} "
                              f"({int(bad.sum())} rows like it)")
    return values.astype(np.float64) if empty.any() else values.astype(np.int8)


def check_qualities(quality: np.ndarray, rows=None) -> None:
    """Raise a ValidationError naming the first value of the ``quality`` column that is not one of
    :data:`QUALITIES`, its row and how many such rows there are.

    Parameters
    ----------
    quality : ndarray of str, shape (n_rows,)
        The column as text (``df["quality"].astype(str)``).
    rows : sequence, optional
        Row labels to name (a table's index); default the positions.
    """
    unknown = ~np.isin(quality, QUALITIES)
    if unknown.any():
        i = int(np.flatnonzero(unknown)[0])
        raise ValidationError(f"quality: expected one of {', '.join(QUALITIES)}, got {shown(quality[i])} at row "
                              f"{i if rows is None else rows[i]} ({int(unknown.sum())} rows like it)")


def label_digest(scorer, recording, tolerance_ms: float, calibration_s: float | None = None, fused=None) -> str:
    """A digest of everything a recording's labels depend on: model (and fused model), EEG data, channels (names,
    types, bad channels, which are interpolated from the positions), events, frame log, settings, and the versions
    of bci_brake and the libraries installed here (parts of an older release are not joined with a newer one's; a
    served model scores with the server's, which its identity does not name)."""
    from .training import library_versions

    raw = recording.raw
    h = hashlib.sha256()
    h.update(json.dumps({"format": FORMAT_VERSION, "versions": library_versions(), "tolerance_ms": float(tolerance_ms),
                         "key": recording.key,
                         "model": scorer.identity(), "calibration_s": calibration_s,
                         "channels": raw.ch_names, "types": raw.get_channel_types(), "bads": raw.info["bads"],
                         **({"fused_model": fused.identity()} if fused is not None else {})}, sort_keys=True).encode())
    h.update(np.ascontiguousarray([ch["loc"][:3] for ch in raw.info["chs"]], dtype=np.float64).view(np.uint8))
    h.update(np.ascontiguousarray(raw.get_data()).view(np.uint8))
    for table in (recording.events, recording.frames):
        if table is not None:
            h.update(pd.util.hash_pandas_object(table, index=False).to_numpy().tobytes())
            h.update(",".join(map(str, table.columns)).encode())
    return h.hexdigest()[:16]


# ---------------------------------------------------------------------------------------- whole datasets
def label_dataset(
    recordings,
    model,
    out,
    api_key: str | None = None,
    scheduler: str | None = None,
    n_jobs: int | None = None,
    batch_size: int = 4096,
    tolerance_ms: float = 5.0,
    progress: bool = True,
    calibration_s: float | None = None,
    fused_model=None,
    timeout_s: float = 60.0,
) -> pd.DataFrame:
    """Label every frame of several recordings into one file, resumably.

    Each finished recording is checkpointed as ``<out>.parts/<recording key>-<digest>.parquet`` (written
    atomically; the digest covers the model, the recording's EEG, events and frame log, the settings and the
    library versions). A rerun after an interruption — even SIGKILL — reuses the finished parts and computes only
    the others. When all are done the parts are joined in (subject, session, run, frame) order (numbers by
    value: run 2 before run 10), the result is written to `out` atomically (temporary sibling, then rename) and
    the parts folder is removed; `out` never holds a partial table.

    Parameters
    ----------
    recordings : sequence of Recording
        Each with a frame log; unique (subject, session, run).
    model : str or path-like
        Bundle directory or scoring-server URL (:func:`label_frames`), or the scorer :func:`as_scorer` loaded
        from a bundle directory (workers load it again from there). A :class:`ModelBundle` object works for
        in-process runs (one job, no scheduler).
    out : str or path-like
        ``.parquet`` or ``.csv`` destination.
    api_key : str, optional
        For a server that requires one.
    scheduler : str, optional
        ``local:N`` or ``tcp://HOST:PORT`` for dask.distributed (:func:`bci_brake.parallel.run_tasks`).
    n_jobs : int, optional
        Local worker processes (default: one per CPU, at most one per recording).
    batch_size : int
        Windows scored at once.
    tolerance_ms : float
        Alignment tolerance per recording.
    progress : bool
        Progress bars over recordings (and over frames when labeling in this process).
    calibration_s : float, optional
        New-driver calibration seconds per recording (:func:`label_frames`; 0 = none).
    fused_model : str or path-like, optional
        A model reading EEG and EMG whose scores add :data:`FUSED_COLUMNS` (:func:`label_frames`).
    timeout_s : float
        Longest wait for each answer of a scoring server, s.

    Returns
    -------
    labels : DataFrame
        The table written to `out`.
    """
    import shutil

    from .bundle import ModelBundle
    from .parallel import parse_scheduler, run_tasks

    out = Path(out)
    label_format(out)
    check_positive(tolerance_ms, "tolerance_ms")  # here, before the workers: each would refuse it alone
    batch_size = check_count(batch_size, "batch_size")
    progress = check_flag(progress, "progress")
    timeout_s = check_positive(timeout_s, "timeout_s")
    _check_calibration_s(calibration_s)
    if out.is_dir():
        raise ValidationError(f"out: expected a labels file to write, got the directory {out}")
    recordings = list(recordings)
    if not recordings:
        raise ValidationError("recordings: expected at least one, got none")
    keys = [r.key for r in recordings]
    dups = sorted({k for k in keys if keys.count(k) > 1})
    if dups:
        raise ValidationError(f"recordings: expected unique subject/session/run, got {', '.join(dups)} more than once")
    for rec in recordings:
        if rec.frames is None:
            raise ValidationError(f"{rec.key}: expected a simulator frame log to label, got none")
    in_process = parse_scheduler(scheduler)[0] == "joblib" and (
        n_jobs == 1 or (n_jobs is None and min(usable_cores(), len(recordings)) == 1)
    )
    # workers load the models by path or URL: an object has none (a bundle, a server's scorer, or a bundle's scorer
    # not loaded from a folder)
    objects = [m for m in (model, fused_model) if isinstance(m, ModelBundle | RemoteScorer)
               or isinstance(m, LocalScorer) and m.source is None]  # fmt: skip
    if objects and not in_process:
        raise ValidationError("model: expected a bundle directory or URL for parallel labeling, got a "
                              f"{type(objects[0]).__name__} object (save it, or use n_jobs=1)")  # fmt: skip
    scorer = as_scorer(model, api_key=api_key, n_threads=usable_cores() if in_process else 1, timeout_s=timeout_s)
    fused = None if fused_model is None else as_scorer(fused_model, api_key=api_key,
                                                       n_threads=usable_cores() if in_process else 1,
                                                       timeout_s=timeout_s)
    _check_signals(scorer, fused=False)  # before any recording is labelled
    if fused is not None:
        _check_signals(fused, fused=True)
    parts_dir = out.with_name(out.name + ".parts")
    parts = [parts_dir / f"{rec.key}-{label_digest(scorer, rec, tolerance_ms, calibration_s, fused)}.parquet"
             for rec in recordings]
    todo = [i for i, part in enumerate(parts) if not part.is_file()]

    def shipped(m, sc):  # a path absolute: a dask worker resolves a relative one from the folder it started in
        if in_process or sc is None:
            return sc
        m = m.source if isinstance(m, LocalScorer) else m
        return os.path.abspath(m) if not is_url(m) else m

    # workers load the models by path or URL; the identities make sure they score with what the digests name
    identities = tuple(None if sc is None else _identity_digest(sc) for sc in (scorer, fused))
    tasks = [(recordings[i], shipped(model, scorer), api_key, batch_size, float(tolerance_ms),
              in_process and progress, calibration_s, shipped(fused_model, fused), identities, timeout_s)
             for i in todo]  # fmt: skip

    def checkpoint(j: int, labels: pd.DataFrame) -> None:
        write_labels(labels, parts[todo[j]])

    try:
        run_tasks(_label_task, tasks, scheduler=scheduler, n_jobs=1 if in_process else n_jobs, progress=progress,
                  desc="labeling", on_result=checkpoint)  # fmt: skip
    finally:
        for sc, given in ((scorer, model), (fused, fused_model)):
            if isinstance(sc, RemoteScorer) and sc is not given:  # a scorer the caller passed stays theirs, open
                sc.close()
        # a single task left runs in this process: its scorers (a whole model, a server's connections) must not
        # outlive the run. Dropped, not closed: a run in another thread of this process may still be using them
        _WORKER_SCORERS.clear()
    # numbers by value, as read_dataset orders recordings (as text, run 10 came before run 2)
    order = sorted(range(len(recordings)), key=lambda i: tuple(natural_key(getattr(recordings[i], e))
                                                               for e in ("subject", "session", "run")))
    labels = pd.concat([pd.read_parquet(parts[i]) for i in order], ignore_index=True)
    write_labels(labels, out)
    shutil.rmtree(parts_dir, ignore_errors=True)
    return labels


def _identity_digest(scorer) -> str:
    return hashlib.sha256(scorer.identity().encode()).hexdigest()


_WORKER_SCORERS: dict = {}


def _label_task(task) -> pd.DataFrame:
    """Worker side of :func:`label_dataset`: label one recording (the models are loaded once per process, and
    again when the run's models are others, e.g. a bundle retrained into the same folder)."""
    rec, model, api_key, batch_size, tolerance_ms, progress, calibration_s, fused, identities, timeout_s = task
    if isinstance(model, str) or isinstance(fused, str):
        key = (model if isinstance(model, str) else None, fused if isinstance(fused, str) else None, api_key,
               identities, timeout_s)
        if key not in _WORKER_SCORERS:
            _WORKER_SCORERS.clear()
            loaded = tuple(as_scorer(m, api_key=api_key, timeout_s=timeout_s) if isinstance(m, str) else m
                           for m in (model, fused))
            for given, sc, want in zip((model, fused), loaded, identities):
                if isinstance(given, str) and _identity_digest(sc) != want:
                    for opened in loaded:
                        if isinstance(opened, RemoteScorer):
                            opened.close()
                    raise ModelError(f"model: expected {given} to stay the model this labeling run started "
                                     "with, got another (was it replaced during the run?); label again")
            _WORKER_SCORERS[key] = loaded
        model, fused = _WORKER_SCORERS[key]
    return label_frames(rec, model, batch_size=batch_size, tolerance_ms=tolerance_ms, progress=progress,
                        calibration_s=calibration_s, fused_model=fused)


__all__ = [
    "FUSED_COLUMNS",
    "LABEL_COLUMNS",
    "PEDAL_THRESHOLD",
    "QUALITIES",
    "label_dataset",
    "label_frames",
    "read_labels",
    "write_labels",
]
