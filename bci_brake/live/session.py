"""Live scoring of an LSL EEG stream: ring buffer, causal scoring every step, an intention outlet, frame labels.

One :class:`LiveSession` per driver:

1. **Streams.** The EEG stream is resolved by name; its channel names, units and rate are checked against the
   model card (missing channels, non-voltage units and a wrong rate are one-line errors). Markers and simulator
   frames are optional streams.
2. **Ring buffer.** Every pull takes *all* samples the inlet holds (LSL returns the oldest first and buffers
   minutes, so a consumer that pulls less silently falls behind). Samples follow one another on the
   recording's sample grid unless their stamps say otherwise by more than ``stamp_jitter_s`` (senders that
   stamp each chunk when they push it jitter by milliseconds): a larger forward jump is lost samples, which
   become NaN (no window that holds one is scored); a larger backward jump is a sender restart. A shorter
   dropout is lost samples once the stamps after it stay late (:mod:`bci_brake.live.stamps`). A sample the
   sender sends as NaN/Inf is counted and treated as lost.
3. **Scoring.** Every ``step_s`` of EEG (window ends ``n_times - 1 + k·step``, the grid of the offline
   pseudo-online evaluation and of WebSocket streams) the last ``n_times`` samples ending there are cut from
   the buffer and scored by the
   same :meth:`ModelBundle.score` call as REST, labeling and evaluation (or the server, for a URL model). When
   more than ``max_lag_steps`` ends are waiting, the detector skips to the newest one and counts the skipped
   steps: the lag never grows.
4. **Outputs.** Each score is pushed to the outlet ``bci-brake-intention`` (``p_brake``, ``i_eeg``, quality
   code: 0 ok, 1 artifact), stamped with the EEG time of the window's last sample on this machine's clock
   (sender stamp + ``time_correction``); alarms of the card's detection rule go to a string marker outlet
   ``<outlet>-alarms``. The latency ledger (:mod:`bci_brake.live.ledger`) travels with every score.
5. **Calibration.** The first ``calibration_s`` seconds are buffered and neither scored nor published (the
   first score is the first window on the grid that ends after them, as offline). A
   model that adapts to a new driver (a new-driver score calibration, or ``recentering: unsupervised``) is then
   calibrated on that span with :meth:`ModelBundle.calibrate` — the call ``label`` and the ``online``
   evaluation scheme make — so ``p_brake`` and the threshold mean the same on this driver as on the training
   drivers. A model served over HTTP scores with the training drivers' statistics.
6. **Frame labels.** With a frames stream, the simulator → EEG clock is fitted online
   (:class:`~bci_brake.live.clock.OnlineClock`); each frame is labelled as ``bci-brake label`` does
   (scored instant = last EEG sample at or before its ``t_eeg``; same columns and qualities) as soon as its
   scored instant has arrived, and ``i_eeg`` is the card rule's evidence over the frames, as in ``label``. Edge
   effects: frames that arrive before the first clock fit wait for it, and
   get ``insufficient_context`` when their window has left the buffer (``buffer_s``) by then; frames after the
   last EEG sample received are ``outside_recording``; each frame uses the fit of the moment, which converges on
   the offline trigger fit as triggers accumulate.

Recording time: sample ``i`` of the session (counting from the first sample received, lost samples included)
is at ``t_eeg = i / sfreq``. For a replay that starts with the session this is the recording's own time.
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from ..detection import step_samples
from ..driver_calibration import CALIBRATION_STEP_S
from ..validation import (
    BciBrakeError,
    ModelError,
    SampleRangeError,
    StreamVoltsCheck,
    ValidationError,
    check_count,
    check_output_file,
    check_positive,
    check_sfreq,
    check_stream_calibration_s,
    check_volts,
    shown,
)
from .ledger import LEDGER_COLUMNS, lag_trend_ms_per_min, metrics_text, summarize

#: Name of the intention outlet (``--outlet-name`` changes it, e.g. for several sessions on one machine).
OUTLET_NAME = "bci-brake-intention"
#: Longest ring buffer a session may ask for (s of EEG, held in memory twice over: about 180 MB at 200 Hz and
#: 61 channels).
MAX_BUFFER_S = 900.0
#: Quality codes of the intention outlet's third channel.
QUALITY_CODES = {"ok": 0, "artifact": 1}
#: Key of the session summary in the scores file's Parquet metadata.
SUMMARY_KEY = b"bci_brake.live"
#: Most samples taken per pull call (pulls repeat until the inlet is empty).
_MAX_PULL = 4096
#: Most frames labelled per pass of the main loop (about a millisecond each): the thousands that wait for the first
#: clock fit are labelled over many passes, with the EEG scored between them, not in one pass of seconds.
_LABEL_SLICE = 32
#: Earlier windows sent beside a window a scoring server would refuse alone (an electrode pop): the server
#: judges units on a request's typical window (the lower median), so two of the five may hold artifacts.
_CONTEXT_WINDOWS = 4
#: Seconds one search for a restarted EEG outlet may take: liblsl answers within ~0.5 s on an idle machine,
#: and shorter searches found nothing for 30 s on a loaded one. It blocks only while no EEG arrives.
_RESOLVE_S = 1.0


class _Scorer:
    """A bundle (in process) or a scoring server (URL) behind one ``score(X) -> (p, quality)`` call."""

    def __init__(self, model, registry, api_key, timeout_s: float = 10.0):
        from ..bundle import ModelBundle, load_model, load_registered
        from ..labeling import is_url, served_card

        self.bundle = self.client = None
        if isinstance(model, ModelBundle):  # copied: calibrating to this driver leaves the caller's bundle as it was
            self.bundle = copy.deepcopy(model)
        elif is_url(model):
            from ..client import BrakeClient

            self._server = (model, api_key, timeout_s)  # a closed client is made anew by reopen()
            self.client = BrakeClient(model, api_key=api_key, timeout=timeout_s)
            try:
                card = served_card(self.client, model)
            except BaseException:  # no scorer to close later: the client's connections would be left open
                self.client.close()
                raise
        elif Path(model).is_dir():
            self.bundle = load_model(model)
        elif "/" in str(model) or os.sep in str(model):  # a path: registry names hold no separators
            raise ValidationError(f"model: expected a registry name (NAME[@VERSION]), a bundle directory or a server "
                                  f"URL, got {'a file' if Path(model).exists() else 'no such folder'} {model}")
        else:
            self.bundle = load_registered(registry, str(model))
        if self.bundle is not None:
            card = self.bundle.card
        self.card = card
        self.key = card.key
        self.ch_names = card.input_ch_names  # EEG, then the aux channels (EMG) the model reads
        self.sfreq = card.sfreq
        self.n_times = card.n_times
        self.threshold = card.threshold
        self.needs_reference = self.bundle is not None and self.bundle.needs_reference
        #: True when the bundle adapts to the driver from the calibration span (ModelBundle.calibrate): a
        #: re-centred model (also one of one training subject, which scores without it) or a score calibration.
        #: The bundle's new-driver score calibration (None without one, and for a URL model).
        self.score_calibration = self.bundle.score_calibration if self.bundle is not None else None
        self.calibrates = self.bundle is not None and (self.bundle.recentres or self.score_calibration is not None)
        self.volts = StreamVoltsCheck("EEG stream")

    def score(self, X: np.ndarray, context=None) -> tuple[np.ndarray, np.ndarray]:
        """p (n,) and quality (n,) of raw windows (n, channels, n_times) in volts.

        Units are judged over the session's recent windows, so an electrode pop does not end it. A server judges
        each request's typical window instead: windows it would refuse alone (a pop in the only window sent) are
        sent with `context`, a callable giving earlier windows (k, channels, n_times) of the stream, whose scores
        are dropped.
        """
        self.volts.check(X)
        if self.bundle is not None:
            r = self.bundle.score(X, check_units=False)
            return r.p_brake, r.quality
        n = len(X)
        if context is not None:
            try:
                check_volts(X)
            except ValidationError:
                X = np.concatenate([X, context()])
        # pinned to the version whose card was read: a server restarted on a newer one would score with it, under
        # this card's name and threshold
        s = self.client.score(X, self.sfreq, model=self.key)
        return np.asarray(s.p_brake, dtype=np.float64)[:n], np.asarray(s.quality)[:n]

    def close(self) -> None:
        if self.client is not None:
            self.client.close()

    def reopen(self) -> None:
        """A new server client after :meth:`close` (a session whose open() failed may be opened again)."""
        if self.client is not None and self.client.closed:
            from ..client import BrakeClient

            url, api_key, timeout_s = self._server
            self.client = BrakeClient(url, api_key=api_key, timeout=timeout_s)


class _Alarms:
    """The card's :class:`~bci_brake.detection.DetectionRule`, one score at a time (equal to ``alarm_times`` on
    the same trace: the rule's own accumulator, :meth:`~bci_brake.detection.DetectionRule.accumulator`, takes
    each score)."""

    def __init__(self, threshold_rule: dict, step_s: float, sfreq: float | None = None):
        from ..detection import DetectionRule, fitted_step_s

        self.rule = DetectionRule.from_threshold_rule(threshold_rule)
        self.rule.check_step(step_s, fitted_step_s(threshold_rule), name="step_s (the session's scoring step)",
                             sfreq=sfreq)
        self.evidence = self.rule.accumulator(step_s)
        self.run = 0
        self.next_allowed = -np.inf

    def update(self, t: float, p: float, threshold: float) -> tuple[bool, bool]:
        """Take the score `p` at `t` (s); return (evidence ``>= threshold``, alarm fired)."""
        above = self.evidence.update(p) >= threshold
        self.run = self.run + 1 if above else 0
        if self.run == self.rule.k_consecutive and t >= self.next_allowed:
            self.next_allowed = t + self.rule.refractory_s
            return above, True
        return above, False

    def interrupt(self) -> None:
        """Steps were skipped or lost: neither a run of supra-threshold steps nor the evidence continues across
        them."""
        self.run = 0
        self.evidence.reset()


class LiveSession:
    """Score one LSL EEG stream live with a brake-intention model.

    Parameters
    ----------
    model : ModelBundle, str or path-like
        A bundle, a bundle directory, a registry name (``name`` or ``name@version`` in `registry`), or a
        scoring-server URL ``http(s)://HOST:PORT/v1/models/NAME[@VERSION]``.
    eeg_stream : str
        Name of the EEG stream (e.g. ``bci-brake-eeg`` from ``bci-brake replay``).
    marker_stream, frames_stream : str, optional
        Names of the marker stream and of the simulator frame stream (frame labels need both).
    step_s : float
        Scoring period in EEG seconds; a whole number of samples.
    calibration_s : float
        EEG seconds buffered before the first score (see the module docstring); 0 scores from the first full
        window (a model with a score calibration then keeps its training drivers' statistics; a re-centred model
        needs at least one window).
    out : path-like, optional
        Scores and ledger (``.parquet``), written atomically when the session stops.
    labels_out : path-like, optional
        Frame labels (``.parquet`` or ``.csv``, the ``label`` schema; another file than `out`), written
        atomically when it stops. A session stopped before its first clock fit or before its calibration span
        was complete labels no frame: it writes `out`, leaves this file as it was, and raises
        (:class:`~bci_brake.alignment.AlignmentError` or :class:`~bci_brake.validation.ModelError`).
    registry : path-like
        Where registry names are looked up.
    api_key : str, optional
        For a scoring server that requires one.
    outlet_name : str
        Name of the intention outlet; alarms go to ``<outlet_name>-alarms``.
    buffer_s : float
        EEG seconds the ring buffer holds (at least one window; a re-centred model also needs the calibration).
    max_lag_steps : int
        Waiting window ends scored at once before the detector skips to the newest.
    resolve_timeout_s : float
        How long to look for each stream.
    timeout_s : float
        Longest wait for each answer of a scoring server (a URL `model`), s.
    stall_s : float
        EEG silence (s) after which the stream counts as stalled (a warning; the session waits for it).
    stamp_jitter_s : float
        Stamp jitter (s, sender clock) tolerated between consecutive samples; a gap up to this long is taken
        for jitter, unless the stamps after it stay late (then its samples are lost ones).
    log : callable, optional
        Receives one-line messages (default: standard error).
    """

    def __init__(self, model, eeg_stream: str, marker_stream: str | None = None, frames_stream: str | None = None,
                 step_s: float = 0.05, calibration_s: float = 120.0, out=None, labels_out=None,
                 registry="models/registry", api_key: str | None = None, outlet_name: str = OUTLET_NAME,
                 buffer_s: float = 120.0, max_lag_steps: int = 2, resolve_timeout_s: float = 10.0,
                 stall_s: float = 1.0, stamp_jitter_s: float = 0.02, timeout_s: float = 10.0,
                 log: Callable[[str], None] | None = None):  # fmt: skip
        from ..labeling import label_format

        # an empty name failed in the look-up's thread pool (a raw ValueError), and an empty marker or frames name
        # passed the labels' check below and was then never looked up
        for value, name in ((eeg_stream, "eeg_stream"), (marker_stream, "marker_stream"),
                            (frames_stream, "frames_stream")):
            if (value is not None or name == "eeg_stream") and not (isinstance(value, str) and value):
                raise ValidationError(f"{name}: expected a stream name, got {shown(value)}")
        self.out = None if out is None else Path(out)
        if self.out is not None:
            if self.out.suffix.lower() != ".parquet":
                raise ValidationError(f"out: expected a .parquet file name, got {self.out.name!r}")
            check_output_file(self.out, "out", "scores file")
        self.labels_out = None if labels_out is None else Path(labels_out)
        if self.labels_out is not None:
            label_format(self.labels_out, "labels_out")
            check_output_file(self.labels_out, "labels_out", "labels file")
            if self.out is not None and self.labels_out.resolve() == self.out.resolve():
                # written one after the other at the end: the labels would replace the scores
                raise ValidationError(f"labels_out: expected another file than out, got {self.labels_out} for both")
            if frames_stream is None or marker_stream is None:
                raise ValidationError("labels: expected --frames-stream and --marker-stream (the clock fit needs "
                                      "the simulator's triggers and the EEG markers), got "
                                      + ("neither" if frames_stream is None and marker_stream is None else
                                         "no --frames-stream" if frames_stream is None else "no --marker-stream"))
        self.step_s = check_positive(step_s, "step_s")
        # NaN and text too (the CLI's types are checked by typer, the Python API's here); the span is held in
        # the ring buffer
        check_stream_calibration_s(calibration_s)
        if not check_positive(buffer_s, "buffer_s") <= MAX_BUFFER_S:
            raise ValidationError(f"buffer_s: expected at most {MAX_BUFFER_S:g} s (held in memory), got {buffer_s!r}")
        self.calibration_s = float(calibration_s)
        self.max_lag_steps = check_count(max_lag_steps, "max_lag_steps")
        self.stall_s = check_positive(stall_s, "stall_s")
        self.stamp_jitter_s = check_positive(stamp_jitter_s, "stamp_jitter_s")
        self.resolve_timeout_s = check_positive(resolve_timeout_s, "resolve_timeout_s")
        # liblsl refuses an empty name only once the streams are open; an input's name would be published twice
        # (other consumers then find two streams, and a reconnect during a stall picks the session's own outlet)
        inputs = {eeg_stream, marker_stream, frames_stream} - {None}
        clash = {str(outlet_name), f"{outlet_name}-alarms"} & inputs
        if not str(outlet_name) or clash:
            raise ValidationError(f"outlet_name: expected a non-empty name other than the input streams' "
                                  f"({', '.join(sorted(inputs))}), got {str(outlet_name)!r}"
                                  + (f" (publishing {', '.join(sorted(clash))})" if clash else ""))  # fmt: skip
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.scorer = _Scorer(model, registry, api_key, check_positive(timeout_s, "timeout_s"))
        sc = self.scorer
        try:  # a refusal below leaves no session to close: the server client the card was read with is closed here
            # the label schema's p_eeg, as ``label`` refuses it
            if self.labels_out is not None and sc.card.aux_ch_names:
                raise ValidationError(f"model: expected an EEG-only model for the labels' p_eeg (brain intention), got "
                                      f"{sc.key} which reads {', '.join(sc.card.aux_ch_names)}; score it without "
                                      "--labels-out")
            self.sfreq = sc.sfreq
            # the whole samples every scoring path steps (50 ms at 250 Hz is 12 samples, as cards are fitted)
            if round(self.step_s * self.sfreq) < 1:
                raise ValidationError(f"step_s: expected at least one sample ({1 / self.sfreq:g} s), got {step_s:g}")
            self.step_n = step_samples(self.step_s, self.sfreq)
            self.step_s = self.step_n / self.sfreq
            self.calib_n = int(round(self.calibration_s * self.sfreq))
            # a re-centred model cannot score without the driver's reference; a score calibration may be skipped
            # (calibration_s=0: the training drivers' statistics, as label --no-calibration; a few ms that round to no
            # sample are a span too short, refused below, not a skip)
            self.calibrating = sc.needs_reference or (sc.calibrates and self.calibration_s > 0)
            if self.calibrating and self.calib_n < sc.n_times:
                raise ValidationError(f"calibration_s: expected at least {sc.n_times / self.sfreq:g} s for the model "
                                      f"{sc.key}, which calibrates to the driver's own EEG, got {calibration_s:g}")
            cal = sc.score_calibration
            if self.calibrating and cal is not None:  # its score statistics need more: refused now, not after the span
                from ..driver_calibration import check_calibration_seconds

                check_calibration_seconds(self.calib_n / self.sfreq, sc.n_times, self.sfreq, cal.step_s, sc.key)
            cap = max(int(round(buffer_s * self.sfreq)), sc.n_times + 4 * self.step_n)
            if cap > MAX_BUFFER_S * self.sfreq:  # the buffer holds four steps: a step of hours would not fit in memory
                raise ValidationError(f"step_s: expected at most {(MAX_BUFFER_S - sc.n_times / self.sfreq) / 4:g} s "
                                      f"(the ring buffer holds a window and four steps, at most {MAX_BUFFER_S:g} s), "
                                      f"got {step_s:g}")  # fmt: skip
            if self.calibrating:
                cap = max(cap, self.calib_n + sc.n_times)
            self.cap = cap
            self.names = {"eeg": eeg_stream, "markers": marker_stream, "frames": frames_stream}
            self.outlet_name = str(outlet_name)
            self.alarms = _Alarms(sc.card.threshold_rule, self.step_s, self.sfreq)
        except BaseException:
            sc.close()
            raise
        self._opened = False
        self._closed = False
        #: Output files this session wrote (when it stopped).
        self.written: list[Path] = []

    # ------------------------------------------------------------------------------------------ set-up
    def open(self, stop: threading.Event | None = None) -> LiveSession:
        """Resolve and check the streams, create the outlets. Raises ValidationError with one line on mismatch.

        `stop`, when set while a stream is still being looked for, ends the wait with
        :class:`~bci_brake.live.lsl.Stopped`; set by the time the streams are open (a stop while the model loaded),
        it raises it too, before any outlet is made. A failed open releases the inlets it opened and the scoring
        server's connections (a later open() connects again)."""
        self.eeg_inlet = self.marker_inlet = self.frames_inlet = None
        self.scorer.reopen()
        try:
            return self._open(stop)
        except BaseException:  # a stream that failed to resolve or match: the inlets opened so far are released
            for inlet in (self.eeg_inlet, self.marker_inlet, self.frames_inlet):
                if inlet is not None:
                    inlet._del()
            self.scorer.close()  # no session was opened for close() to release
            raise

    def _open(self, stop: threading.Event | None) -> LiveSession:
        from mne_lsl.lsl import StreamInfo, StreamOutlet, local_clock

        from ..channels import pick_indices
        from .lsl import Stopped, set_desc_values

        sc = self.scorer
        name = self.names["eeg"]
        with self._look_up(stop) as found:  # the marker and frame inlets open in their look-ups, the EEG's here
            self._connect_eeg(found["eeg"].result())
            self._rate = self.sfreq * self.speed  # samples per second of stamps
            self._read_eeg_offset()
            if "markers" in found:
                self.marker_inlet, _, self._tc_markers = found["markers"].result()
            if "frames" in found:
                from ..recording import FRAME_COLUMNS

                self.frames_inlet, sinfo, _ = found["frames"].result()
                fch = sinfo.get_channel_names() or []
                self._frame_cols = pick_indices(fch, FRAME_COLUMNS, what=self.names["frames"])
        if stop is not None and stop.is_set():  # a stop while the model loaded or the streams opened: no session
            # (run() would write an empty scores file, which reads as a session that scored nothing)
            raise Stopped(f"{name}: stopped before the session started")

        info = StreamInfo(self.outlet_name, "Intention", 3, 1.0 / self.step_s, "float64",
                          f"{self.outlet_name}-{name}")  # fmt: skip
        info.set_channel_names(["p_brake", "i_eeg", "quality"])
        info.set_channel_types("misc")
        info.set_channel_units("none")
        set_desc_values(info, {"model": sc.key, "threshold": repr(sc.threshold), "eeg_stream": name,
                               "quality_codes": json.dumps(QUALITY_CODES)})  # fmt: skip
        self.outlet = StreamOutlet(info, chunk_size=1)
        info = StreamInfo(f"{self.outlet_name}-alarms", "Markers", 1, 0.0, "string",
                          f"{self.outlet_name}-alarms-{name}")  # fmt: skip
        self.alarm_outlet = StreamOutlet(info)

        rows = self._n_model + self._has_brake
        self._buf = np.full((rows, 2 * self.cap), np.nan)
        self._stamp = np.zeros(self.cap)
        self._arrival = np.zeros(self.cap)
        self._next = 0  # index of the next sample
        self._stamp0 = None  # sender stamp of sample 0
        self._last_stamp = None
        self._valid_from = 0  # first sample after the last lost one
        from .stamps import StampSteps

        # a dropout within the jitter tolerance shows in the stamps of the next quarter second; a rate a little
        # off its nominal one drifts over tens of seconds
        self._steps = StampSteps(settle_n=round(0.25 * self.sfreq), tau_n=round(10.0 * self.sfreq))
        self._restarts: list[int] = []  # first samples after sender restarts still in the buffer
        self._last_end = -1
        self._calibrated = not self.calibrating
        self._calibration_windows = 0
        self._rows: list[tuple] = []
        self._labels: list[dict] = []
        self._pending_frames: list[np.ndarray] = []
        self._frame_evidence = None  # the card rule's accumulator over the labelled frames, made at their step
        self._labels_refused: BciBrakeError | OSError | None = None
        self._pending_markers: list[tuple[float, str]] = []
        self.markers: list[tuple[float, str]] = []
        from .clock import OnlineClock

        self.clock = OnlineClock(self.sfreq)
        self.counts = {"scored": 0, "skipped": 0, "lost_samples": 0, "gaps": 0, "nonfinite_samples": 0, "stalls": 0,
                       "restarts": 0, "alarms": 0, "frames": 0, "reconnects": 0}  # fmt: skip
        self._reconnect_at = -np.inf
        self._last_data = local_clock()
        self._stalled = False
        self._behind_logged = -np.inf
        self._opened = True
        return self

    @contextlib.contextmanager
    def _look_up(self, stop: threading.Event | None):
        """Look up every stream asked for at once; yields ``{"eeg": Future of its StreamInfo, "markers" |
        "frames": Future of (inlet, StreamInfo, clock offset or None)}``.

        An inlet gets only what is sent once it is open: opened one after another (0.5 s each, and the clock
        offsets), the marker and frame inlets missed about a second more than the EEG inlet of a replay that began
        pushing as the session looked for it (78 frames at speed 4). So each look-up opens its inlet as soon as its
        stream is found, while the EEG inlet is opened and checked against the card by the caller, whose errors
        come first. Look-ups still running when the block ends (a failure, a stop) end within a slice
        (:data:`~bci_brake.live.lsl.RESOLVE_SLICE_S`); after a failure, the inlets they opened are released.
        """
        from concurrent.futures import ThreadPoolExecutor

        from .lsl import AnyOf, resolve

        done = threading.Event()
        until = AnyOf(done, stop)
        wanted = {k: (self.names[k], what) for k, what in (("eeg", "eeg stream"), ("markers", "marker stream"),
                                                             ("frames", "frames stream")) if self.names[k]}
        found = {}
        try:
            with ThreadPoolExecutor(len(wanted), thread_name_prefix="lsl-resolve") as pool:
                try:
                    found.update({k: pool.submit(resolve, name, self.resolve_timeout_s, what, until) if k == "eeg"
                                  else pool.submit(self._open_inlet, k, name, what, until)
                                  for k, (name, what) in wanted.items()})  # fmt: skip
                    yield found
                finally:
                    done.set()
        except BaseException:  # every look-up has ended: release the inlets of those that opened one
            for key, future in found.items():
                if key != "eeg" and not future.cancelled() and future.exception() is None:
                    future.result()[0]._del()
            raise

    def _open_inlet(self, key: str, name: str, what: str, stop):
        """(inlet, StreamInfo, clock offset (s) or None) of the marker or frames stream `name`, once found."""
        from mne_lsl.lsl import StreamInlet

        from .lsl import resolve, time_correction

        inlet = StreamInlet(resolve(name, self.resolve_timeout_s, what, stop))
        try:
            inlet.open_stream(timeout=self.resolve_timeout_s)
            # liblsl fetches a string inlet's full info at its first pull, with no timeout: a sender gone by then
            # would block that pull (and every signal) for good; fetched now, with one, it is cached
            sinfo = inlet.get_sinfo(timeout=self.resolve_timeout_s)
            offset = time_correction(inlet, timeout_s=self.resolve_timeout_s)[0] if key == "markers" else None
        except BaseException:
            inlet._del()
            raise
        return inlet, sinfo, offset

    def _connect_eeg(self, found) -> None:
        """Open an inlet on the resolved EEG stream `found` and check it against the card (names, units, rate)."""
        from mne_lsl.lsl import StreamInlet

        from ..channels import canonical_name, pick_indices
        from .lsl import desc_value, volts_per_unit

        sc, name = self.scorer, self.names["eeg"]
        inlet = StreamInlet(found, recover=True)
        try:
            inlet.open_stream(timeout=self.resolve_timeout_s)
            sinfo = inlet.get_sinfo(timeout=self.resolve_timeout_s)
            ch = sinfo.get_channel_names()
            if not ch or any(c is None for c in ch):
                raise ValidationError(f"{name}: expected channel names in the stream description, got none")
            check_sfreq(sinfo.sfreq, sc.sfreq, name=f"{name} sampling rate (the model's)")
            picks = list(pick_indices(ch, sc.ch_names, what=name))
            units = sinfo.get_channel_units() or [None] * len(ch)
            scale = np.array([volts_per_unit(units[i], f"{name} channel {ch[i]}") for i in picks])
            brake = [i for i, c in enumerate(ch) if canonical_name(c) == "brake"]
            speed = float(desc_value(sinfo, "speed") or 1.0)
            if getattr(self, "speed", speed) != speed:
                raise ValidationError(f"{name}: expected the replay speed of the stream it replaces "
                                      f"({self.speed:g}), got {speed:g}")  # fmt: skip
            self._n_model = len(picks)
            self._picks = np.array(picks, dtype=np.intp)
            self._eeg_ch = list(ch)  # the stream's channel names, for messages that name a sample as sent
            self._scale = scale
            # the buffer's pedal row is fixed by the first stream; a restarted one without it leaves the row NaN
            self._has_brake = getattr(self, "_has_brake", bool(brake))
            self._brake_col = brake[0] if brake else None
            self.speed = speed
            # the label schema's identifiers, as the sender describes its recording
            self.ids = {k: desc_value(sinfo, k) or "" for k in ("subject", "session", "run")}
        except BaseException:  # a stream that does not match the card: its inlet is released
            inlet._del()
            raise
        self.eeg_inlet, self._eeg_uid = inlet, found.uid

    def _read_eeg_offset(self) -> None:
        """The EEG sender's clock offset and its uncertainty (s), waited for up to the look-up timeout."""
        from mne_lsl.lsl import local_clock

        from .lsl import time_correction

        self._tc = time_correction(self.eeg_inlet, timeout_s=self.resolve_timeout_s)
        self._tc_at = local_clock()

    def _reconnect(self) -> None:
        """During a stall, look for a new outlet of the same name (a restarted sender) and move to it.

        liblsl's own recovery (``recover=True``) does not always find a recreated outlet; a new stream of the same
        name, checked like the first, continues the session (its stamps place the samples, gaps are counted). An
        inlet that liblsl recovered meanwhile (samples waiting) is kept, so none of its samples are dropped.
        """
        from mne_lsl.lsl import local_clock, resolve_streams

        found = [s for s in resolve_streams(timeout=_RESOLVE_S, name=self.names["eeg"]) if s.uid != self._eeg_uid]
        self._reconnect_at = local_clock()
        if not found or self.eeg_inlet.samples_available:
            return
        old = self.eeg_inlet
        self._connect_eeg(found[0])
        self._read_eeg_offset()
        old._del()
        self.counts["reconnects"] += 1
        self.log(f"{self.names['eeg']}: connected to the restarted stream")

    # ------------------------------------------------------------------------------------------ main loop
    def run(self, stop: threading.Event | None = None, max_eeg_s: float | None = None,
            idle_timeout_s: float | None = None) -> dict:  # fmt: skip
        """Score until `stop` is set, `max_eeg_s` of EEG have arrived, or the stream is silent `idle_timeout_s`.

        Returns
        -------
        summary : dict
            :meth:`summary` (the outputs are written when it returns).
        """
        from mne_lsl.lsl import local_clock

        if not self._opened:
            self.open()
        stop = stop or threading.Event()
        try:
            while not stop.is_set():
                got = self._pull_eeg(wait_s=0.05)
                now = local_clock()
                if got:
                    if self._stalled:
                        self.log(f"{self.names['eeg']}: data again after {now - self._last_data:.1f} s")
                        self._stalled = False
                    self._last_data = now
                    self._score_due()
                elif not self._stalled and now - self._last_data > self.stall_s:
                    self._stalled = True
                    self.counts["stalls"] += 1
                    self.log(f"warning: {self.names['eeg']}: no EEG for {now - self._last_data:.1f} s; waiting")
                elif self._stalled and now - self._reconnect_at > 1.0:
                    self._reconnect()
                if idle_timeout_s is not None and now - self._last_data > idle_timeout_s:
                    break
                self._poll_markers()
                self._poll_frames()
                self._label_frames()
                if now - self._tc_at > 1.0:
                    self._refresh_clock(now)
                if max_eeg_s is not None and self._next >= max_eeg_s * self.sfreq:
                    break
        finally:
            self.close()
        return self.summary()

    def _refresh_clock(self, now: float) -> None:
        """Read liblsl's clock offset estimate (refreshed in the background); keep the last one while the sender
        does not answer (a stream that stopped)."""
        from .lsl import time_correction

        self._tc_at = now
        try:
            self._tc = time_correction(self.eeg_inlet, timeout_s=0.01)
            if self.marker_inlet is not None:
                self._tc_markers = time_correction(self.marker_inlet, timeout_s=0.01)[0]
        except ValidationError:
            pass

    def _pull_eeg(self, wait_s: float) -> int:
        """Take every sample the inlet holds (waiting up to `wait_s` for the first); returns how many."""
        from mne_lsl.lsl import local_clock

        first, ts = self.eeg_inlet.pull_sample(timeout=wait_s)
        if ts is None:
            return 0
        parts, stamps = [np.array(first, dtype=np.float64)[None]], [np.array([ts])]
        while True:
            data, tss = self.eeg_inlet.pull_chunk(timeout=0.0, max_samples=_MAX_PULL)
            if tss.size:
                parts.append(np.array(data, dtype=np.float64))
                stamps.append(tss.copy())
            if tss.size < _MAX_PULL:
                break
        arrival = local_clock()
        data, stamps = np.concatenate(parts), np.concatenate(stamps)
        self._ingest(data, stamps, arrival)
        return stamps.size

    def _ingest(self, data: np.ndarray, stamps: np.ndarray, arrival: float) -> None:
        """Place samples (n, stream channels) on the sample grid by their stamps; lost samples become NaN.

        A pull that holds a dropout, a restart or NaN/Inf samples is placed run by run, and the windows that end
        before each are scored first: they are whole, and the jump or the bad sample would otherwise end them
        unscored.
        """
        x = data[:, self._picks] * self._scale
        if self._has_brake:
            brake = data[:, self._brake_col] if self._brake_col is not None else np.full(len(data), np.nan)
            x = np.column_stack([x, brake])
        if self._stamp0 is None:
            self._stamp0 = float(stamps[0])
            late = np.r_[0.0, np.diff(stamps) * self._rate - 1]
        else:
            late = np.diff(np.r_[self._last_stamp, stamps]) * self._rate - 1  # samples beyond the next one
        tolerance = self.stamp_jitter_s * self._rate
        jumps = np.flatnonzero(np.abs(late) > tolerance)
        bad = ~np.isfinite(x[:, : self._n_model]).all(axis=1)  # NaN/Inf from the sender, in any model row
        at = np.flatnonzero(bad)
        bad_starts = at[np.r_[True, np.diff(at) > 1]] if at.size else at  # each stretch of bad samples
        cuts = np.union1d(jumps[jumps > 0], bad_starts[bad_starts > 0])
        for run in np.split(np.arange(late.size), cuts):
            if run[0] > 0:
                self._score_due()
            self._place_run(x[run], stamps[run], late[run], bad[run], tolerance, arrival)

    def _place_run(self, x: np.ndarray, stamps: np.ndarray, late: np.ndarray, bad: np.ndarray, tolerance: float,
                   arrival: float) -> None:
        """:meth:`_place` for a run of samples whose stamps only jump before the first one, with the samples a
        sender dropped in gaps its stamps show only within the jitter tolerance put back as lost samples once
        the stamps after them stay late (:class:`~bci_brake.live.stamps.StampSteps`); the windows before each are
        scored first."""
        if abs(late[0]) > tolerance:  # a gap or a restart the stamps showed: the line starts anew after it
            self._steps.reset()
        first = self._next + (int(np.rint(late[0])) if late[0] > tolerance else 0)  # x[0]'s place, none lost
        while True:
            j, k = self._steps.step(stamps * self._rate, first + np.arange(len(x)))
            if not k:
                self._place(x, stamps, late, bad, tolerance, arrival)
                return
            if j:
                self._place(x[:j], stamps[:j], late[:j], bad[:j], tolerance, arrival)
            self._score_due()
            self._lose(k)
            x, stamps, late, bad = x[j:], stamps[j:], late[j:], bad[j:]
            if not len(x):
                return
            first = self._next

    def _lose(self, k: int) -> None:
        """`k` lost samples at the next place: NaN, counted as one gap; no window or evidence spans them."""
        end = self._next + k
        pos = np.arange(max(self._next, end - self.cap), end) % self.cap
        self._buf[:, pos] = np.nan
        self._buf[:, pos + self.cap] = np.nan
        self.counts["lost_samples"] += k
        self.counts["gaps"] += 1
        self._next = self._valid_from = end  # the first sample after them
        self.alarms.interrupt()

    def _place(self, x: np.ndarray, stamps: np.ndarray, late: np.ndarray, bad: np.ndarray, tolerance: float,
               arrival: float) -> None:
        """Write samples `x` (n, picks) whose stamps only jump before the first one (`late`: samples beyond
        the next one, per sample; `bad`: samples holding NaN/Inf) into the ring buffer."""
        if not self._calibrated:
            # calibrate as soon as the span is complete (or a dropout ended it): the rest of a long pull would
            # overwrite its start first
            k = max(self.calib_n - (self._next + (int(np.rint(late[0])) if late[0] > tolerance else 0)), 1)
            if k < len(x):
                self._place(x[:k], stamps[:k], late[:k], bad[:k], tolerance, arrival)
                self._score_due()
                x, stamps, late, bad = x[k:], stamps[k:], late[k:], bad[k:]
        steps = np.where(late > tolerance, 1 + np.rint(late), 1.0)
        back = late < -tolerance
        if back.any():  # stamps that go back: the sender restarted its clock; start a new run of samples
            self.counts["restarts"] += int(back.sum())
            steps[back] = 1
            self._valid_from = max(self._valid_from, self._next + int(np.flatnonzero(back)[-1]))
            self.alarms.interrupt()  # as across lost samples: no run of steps or evidence spans a restart
        target = self._next - 1 + np.cumsum(steps).astype(np.int64)
        if back.any():  # no window may span it (lost samples are NaN; a restart leaves no trace in the data)
            self._restarts = [r for r in self._restarts if r > self._next - self.cap] + target[back].tolist()
        if (steps > 1).any():
            lost = steps[steps > 1] - 1
            self.counts["lost_samples"] += int(lost.sum())
            self.counts["gaps"] += int(lost.size)
            lo = max(self._next, int(target[-1]) + 1 - self.cap)
            pos = np.arange(lo, int(target[-1]) + 1) % self.cap
            self._buf[:, pos] = np.nan
            self._buf[:, pos + self.cap] = np.nan
            self._valid_from = max(self._valid_from, int(target[np.flatnonzero(steps > 1)[-1]]))
            self.alarms.interrupt()
        if bad.any():  # NaN/Inf from the sender: a lost sample in every row, so no window or calibration holds it
            self.counts["nonfinite_samples"] += int(bad.sum())
            x = x.copy()
            x[bad] = np.nan
            self._valid_from = max(self._valid_from, int(target[np.flatnonzero(bad)[-1]]) + 1)
            self.alarms.interrupt()
        keep = target >= int(target[-1]) + 1 - self.cap
        target, x, st = target[keep], x[keep], stamps[keep]
        pos = target % self.cap
        self._buf[:, pos] = x.T
        self._buf[:, pos + self.cap] = x.T
        self._stamp[pos] = st
        self._arrival[pos] = arrival
        self._next = int(target[-1]) + 1
        self._last_stamp = float(stamps[-1])

    def _window(self, end: int) -> np.ndarray:
        """Raw window (model channels, n_times) ending at sample `end` (a view into the buffer)."""
        s = (end - self.scorer.n_times + 1) % self.cap
        return self._buf[: self._n_model, s : s + self.scorer.n_times]

    def _context_windows(self, end: int) -> np.ndarray:
        """Up to :data:`_CONTEXT_WINDOWS` whole windows (k, model channels, n_times) that end a window length apart
        before the window ending at sample `end`, none overlapping it, as far back as the buffer holds: what a
        scoring server judges units on beside a window it would refuse alone."""
        n, oldest = self.scorer.n_times, max(self._next - self.cap, 0)
        ends = [e for e in range(end - n, end - n * (_CONTEXT_WINDOWS + 1), -n) if e - n + 1 >= oldest]
        windows = [w for w in (self._window(e) for e in ends) if np.isfinite(w).all()]
        return np.stack(windows) if windows else np.empty((0, self._n_model, n))

    def _as_sent(self, exc: SampleRangeError, start: int, name: str | None = None) -> SampleRangeError:
        """`exc`, found in buffer samples (model channels, times) from sample `start`, with its sample named as the
        sender sent it: its channel, its column in the stream and its sample since the session's first."""
        _, c, t = exc.index
        col = int(self._picks[c])
        return exc.at(f"channel {shown(self._eeg_ch[col])} (column {col} as sent), sample {start + t}", name=name)

    def _score_windows(self, X: np.ndarray, ends) -> tuple[np.ndarray, np.ndarray]:
        """``scorer.score(X)`` of buffer windows (n, model channels, n_times) ending at samples `ends` (n,). A model
        scored here names a sample beyond ±1 V as sent; a scoring server's refusal keeps the server's wording."""
        try:
            return self.scorer.score(X, context=lambda: self._context_windows(int(np.min(ends))))
        except SampleRangeError as exc:  # found in the model's channel order, within a window
            start = int(ends[exc.index[0]]) - self.scorer.n_times + 1
            raise self._as_sent(exc, start, name=self.names["eeg"]) from None

    def _score_due(self) -> None:
        newest = self._next - 1
        if not self._calibrated:
            if newest < self.calib_n - 1:
                return
            self._calibrate()
        g0 = self.scorer.n_times - 1  # the first end of the grid
        first = max(self.calib_n, self._valid_from + g0, self._last_end + 1)
        start = g0 + -(-(first - g0) // self.step_n) * self.step_n  # first grid end at or after `first`
        if start > newest:
            return
        oldest = self._next - self.cap + self.scorer.n_times - 1  # windows ending earlier have left the buffer
        if start < oldest:
            behind = -(-(oldest - start) // self.step_n)
            self.counts["skipped"] += behind
            self.alarms.interrupt()
            start += behind * self.step_n
            if start > newest:
                return
        due = range(start, newest + 1, self.step_n)
        if len(due) > self.max_lag_steps:
            self.counts["skipped"] += len(due) - 1
            self.alarms.interrupt()
            if self._last_data - self._behind_logged > 10.0:
                self.log(f"warning: scoring fell behind by {len(due)} steps; skipping to the newest data "
                         f"({self.counts['skipped']} steps skipped so far)")  # fmt: skip
                self._behind_logged = self._last_data
            due = due[-1:]
        for end in due:
            self._score_one(end, newest)
        self._last_end = due[-1]

    def _score_one(self, end: int, newest: int) -> None:
        from mne_lsl.lsl import local_clock

        t0 = local_clock()
        p, q = self._score_windows(self._window(end)[None], [end])
        t1 = local_clock()
        p, q = float(p[0]), str(q[0])
        t_eeg = end / self.sfreq
        above, alarm = self.alarms.update(t_eeg, p, self.scorer.threshold)
        i_eeg = int(above)
        pos = end % self.cap
        offset, uncertainty = self._tc
        stamp = float(self._stamp[pos]) + offset
        self.outlet.push_sample(np.array([p, i_eeg, QUALITY_CODES.get(q, 1)], dtype=np.float64), stamp)
        if alarm:
            self.alarm_outlet.push_sample(["alarm"], stamp)
            self.counts["alarms"] += 1
        t2 = local_clock()
        arrival = float(self._arrival[pos])
        self._rows.append((end, t_eeg, float(self._stamp[pos]), offset, uncertainty, arrival, (t1 - t0) * 1e3,
                           (t2 - t1) * 1e3, (t2 - arrival) * 1e3, (t2 - stamp) * 1e3, newest - end, p, i_eeg, q,
                           alarm))
        self.counts["scored"] += 1

    def _calibration_run(self) -> tuple[int, int]:
        """``[first, stop)``: the longest run of the calibration span without lost samples or a sender restart
        (the earliest of equal ones)."""
        lo, hi = max(self._next - self.cap, 0), self.calib_n
        if lo >= hi:  # the span has already left the buffer (a gap or backlog longer than its rest)
            return lo, lo
        s = lo % self.cap
        valid = ~np.isnan(self._buf[0, s : s + hi - lo])  # a lost sample is NaN in every row
        starts = np.r_[True, valid[1:] != valid[:-1]]
        for r in self._restarts:
            if lo < r < hi:
                starts[r - lo] = True
        first = np.flatnonzero(starts)
        stop = np.r_[first[1:], valid.size]
        runs = [(int(a), int(b)) for a, b in zip(first, stop) if valid[a]] or [(0, 0)]
        a, b = max(runs, key=lambda r: r[1] - r[0])
        return lo + a, lo + b

    def _calibrate(self) -> None:
        """Calibrate the bundle to this driver on the longest contiguous part of the calibration span."""
        from ..driver_calibration import min_calibration_s

        n = self.scorer.n_times
        first, stop = self._calibration_run()
        need = n + step_samples(CALIBRATION_STEP_S, self.sfreq)  # a re-centring reference; score statistics more
        cal = self.scorer.score_calibration
        if cal is not None:
            need = max(need, int(np.ceil(min_calibration_s(n, self.sfreq, cal.step_s) * self.sfreq - 1e-6)))
        if stop - first < need:
            raise ModelError(f"{self.scorer.key}: expected calibration EEG from the first {self.calibration_s:g} s, "
                             f"got at most {(stop - first) / self.sfreq:.1f} s without lost samples or a restart")
        s = first % self.cap
        span = np.ascontiguousarray(self._buf[: self._n_model, s : s + stop - first])
        try:
            state = self.scorer.bundle.calibrate(span, seconds=span.shape[1] / self.sfreq, name="calibration EEG")
        except SampleRangeError as exc:  # found in the model's channel order
            raise self._as_sent(exc, first) from None
        self._calibration_windows = int((span.shape[1] - n) // step_samples(CALIBRATION_STEP_S, self.sfreq) + 1)
        self._calibrated = True
        what = " and ".join(w for w, done in (("score statistics", state is not None),
                                              ("re-centring", self.scorer.bundle.recentres)) if done)
        self.log(f"{self.scorer.key}: calibrated ({what}) on {span.shape[1] / self.sfreq:.1f} s of EEG")

    # --------------------------------------------------------------------------------- markers and frames
    def _eeg_time(self, stamp: float, tc: float) -> float:
        """Recording time (s) of a stamp from another stream with clock offset `tc`."""
        return ((stamp + tc) - (self._stamp0 + self._tc[0])) * self.speed

    def _poll_markers(self) -> None:
        if self.marker_inlet is None:
            return
        values, stamps = self.marker_inlet.pull_chunk(timeout=0.0, max_samples=256)
        self._pending_markers.extend((float(t), str(v[0])) for v, t in zip(values, stamps))
        if self._stamp0 is None:
            return  # markers wait for the first EEG sample, which fixes recording time 0
        for stamp, text in self._pending_markers:
            t = self._eeg_time(stamp, self._tc_markers)
            self.markers.append((t, text))
            if text == "lead_brake":
                self.clock.add_eeg_marker(t)
        self._pending_markers.clear()

    def _poll_frames(self) -> None:
        if self.frames_inlet is None:
            return
        values, _ = self.frames_inlet.pull_chunk(timeout=0.0, max_samples=256)
        for row in np.asarray(values, dtype=np.float64)[:, self._frame_cols]:
            self._pending_frames.append(row)
            self.counts["frames"] += 1
            self.clock.add_frame(row[0], row[1], bool(row[7] >= 0.5))

    def _label_frames(self, final: bool = False) -> None:
        """Label the pending frames whose scored instant has arrived (all of them when `final`)."""
        from ..labeling import PEDAL_THRESHOLD

        fit = self.clock.fit
        if not self._pending_frames or fit is None or not self._calibrated or self._labels_refused is not None:
            return
        fr = np.asarray(self._pending_frames)
        t_eeg = fit.to_eeg(fr[:, 1])
        # last sample at or before t_eeg, held below int64's range first: a corrupt stamp far ahead (1e17 s) wrapped
        # round to a sample before the stream and was labelled as ready
        end = np.floor(np.clip(t_eeg * self.sfreq, -1.0, 2.0**62) + 1e-9).astype(np.int64)
        if self._frame_evidence is None:
            rule = self.alarms.rule
            if len(fr) < 2 and not final and (rule.evidence_s > 0 or rule.cusum_ref > 0):
                return  # an accumulator needs the frame step: wait for a second frame
            try:
                self._frame_evidence = self._frame_accumulator(t_eeg)
            except ValidationError as exc:
                self._labels_refused = exc
                self._pending_frames = []
                self.log(f"error: frame labels refused: {exc}")
                return
        newest = self._next - 1
        ready = (end <= newest) | final
        if not final:  # the oldest first; the rest wait for the next pass
            ready &= np.cumsum(ready) <= _LABEL_SLICE
        if not ready.any():
            return
        fr, t_eeg, end = fr[ready], t_eeg[ready], end[ready]
        self._pending_frames = [row for row, r in zip(self._pending_frames, ready) if not r]
        n = self.scorer.n_times
        inside = (t_eeg >= 0) & (end <= newest)
        lo = end - n + 1
        scored = inside & (lo >= 0) & (lo >= self._next - self.cap)
        idx = np.flatnonzero(scored)
        if idx.size:
            X = np.stack([self._window(int(e)) for e in end[idx]])
            finite = np.isfinite(X).all(axis=(1, 2))  # windows over lost samples are not scored
            for r in self._restarts:  # nor those across a sender restart
                finite &= ~((lo[idx] < r) & (r <= end[idx]))
            scored[idx[~finite]] = False
            idx = idx[finite]
        quality = np.where(~inside, "outside_recording", np.where(~scored, "insufficient_context", "ok")).astype(object)
        p = np.full(end.size, np.nan)
        if idx.size:
            p[idx], quality[idx] = self._score_windows(X[finite], end[idx])
        brake = fr[:, 2].copy()
        missing = ~np.isfinite(brake)
        if missing.any() and self._has_brake:
            e = np.clip(end[missing], self._next - self.cap, newest)
            brake[missing] = self._buf[-1, e % self.cap]
        i_eeg = np.zeros(p.size, dtype=np.int8)
        idx = np.flatnonzero(np.isfinite(p))
        idx = idx[np.argsort(end[idx], kind="stable")]
        i_eeg[idx] = [self._frame_evidence.update(v) >= self.scorer.threshold for v in p[idx]]
        self._labels.append({"frame": fr[:, 0].astype(np.int64), "t_sim": fr[:, 1], "t_eeg": t_eeg, "p_eeg": p,
                             "i_eeg": i_eeg, "i_brake": (np.nan_to_num(brake) > PEDAL_THRESHOLD).astype(np.int8),
                             "quality": quality.astype(str)})  # fmt: skip

    def _frame_accumulator(self, t_eeg: np.ndarray):
        """The card rule's accumulator over frames at EEG times `t_eeg` (n,) (s): ``i_eeg`` is its
        evidence ``>= threshold``, carried from batch to batch over the scored frames in time order, as
        ``bci-brake label`` decides over a whole log (a CUSUM holds only at the frame step it was fitted at)."""
        from ..detection import fitted_step_s, median_step_s
        from ..labeling import FRAME_STEP_NAME

        step_s = median_step_s(np.sort(t_eeg))
        if t_eeg.size > 1:
            self.alarms.rule.check_step(step_s, fitted_step_s(self.scorer.card.threshold_rule), name=FRAME_STEP_NAME)
        return self.alarms.rule.accumulator(step_s)

    # ------------------------------------------------------------------------------------------- results
    def scores(self) -> pd.DataFrame:
        """One row per score: ledger columns, then ``p_brake``, ``i_eeg``, ``quality``, ``alarm``, ``model``."""
        cols = list(LEDGER_COLUMNS) + ["p_brake", "i_eeg", "quality", "alarm"]
        df = pd.DataFrame(self._rows, columns=cols)
        # every other column is a float, also without rows (a session stopped in its calibration span), whose
        # columns would otherwise be untyped
        df = df.astype({**dict.fromkeys(cols, np.float64), "sample": np.int64, "behind_samples": np.int64,
                        "i_eeg": np.int8, "alarm": bool, "quality": str})
        df["model"] = self.scorer.key
        return df

    def labels(self) -> pd.DataFrame:
        """Frame labels so far in the ``label`` schema (:data:`~bci_brake.labeling.LABEL_COLUMNS`), frame order."""
        from ..labeling import LABEL_COLUMNS

        parts = {k: np.concatenate([b[k] for b in self._labels]) if self._labels else np.empty(0)
                 for k in ("frame", "t_sim", "t_eeg", "p_eeg", "i_eeg", "i_brake", "quality")}  # fmt: skip
        df = pd.DataFrame({**self.ids, **parts,
                           "model": self.scorer.key}, columns=list(LABEL_COLUMNS))  # fmt: skip
        df = df.astype({"frame": np.int64, "i_eeg": np.int8, "i_brake": np.int8, "quality": str,
                        "subject": str, "session": str, "run": str, "model": str})  # fmt: skip
        return df.sort_values("frame", kind="stable").reset_index(drop=True)

    def summary(self) -> dict:
        """Counts, clock, calibration and latency quantiles (``added_ms``, ``age_ms``, ``compute_ms``)."""
        df = self.scores()
        fit = self.clock.fit
        out = {"model": self.scorer.key, "eeg_stream": self.names["eeg"], "step_s": self.step_s,
               "eeg_s": self._next / self.sfreq, **{f"n_{k}": v for k, v in self.counts.items()},
               "calibration": ("none" if not self.calibrating else "pending" if not self._calibrated
                               else "driver" if self.scorer.bundle.driver else "recentering"),
               "calibration_s": self.calibration_s, "calibration_windows": self._calibration_windows,
               "clock_offset_s": self._tc[0], "clock_uncertainty_s": self._tc[1],
               "clock_fit": None if fit is None else fit.to_dict(),
               "lag_trend_ms_per_min": lag_trend_ms_per_min(df["t_eeg"], df["age_ms"])}  # fmt: skip
        for col in ("added_ms", "age_ms", "compute_ms", "publish_ms"):
            out.update(summarize(df[col], col))
        return out

    def metrics(self) -> str:
        """The summary as ``/metrics``-style text."""
        return metrics_text(self.summary())

    def close(self) -> None:
        """Label what is left, write the outputs atomically, and release the streams. Safe to call twice; a
        session never opened releases its scoring server's connections."""
        if self._closed or not self._opened:
            self.scorer.close()
            return
        self._closed = True
        try:
            failed = []  # one output that cannot be written does not cost the other
            try:  # the last frames are scored here: a server gone or a refused window must not cost the scores
                self._poll_markers()
                self._poll_frames()
                self._label_frames(final=True)
            except (OSError, BciBrakeError) as exc:  # raised after the writes, as a labels file refused is
                self._labels_refused = self._labels_refused or exc
                if self.labels_out is None:
                    failed.append(exc)
            if self.out is not None:
                try:
                    self._write_scores()
                    self.written.append(self.out)
                except (OSError, BciBrakeError) as exc:
                    failed.append(exc)
            if self.labels_out is not None:
                if self._labels_refused is not None:
                    failed.append(self._labels_refused)
                elif self.clock.fit is None:  # asked for and not written: an error, as a refused label is
                    from ..alignment import MIN_MATCHES, AlignmentError

                    failed.append(AlignmentError(
                        f"labels: expected a clock fit ({MIN_MATCHES} simulator triggers paired with lead_brake "
                        f"markers), got none (triggers: {len(self.clock.sim)}, markers: {len(self.clock.eeg)}); "
                        f"{len(self._pending_frames)} frames not labelled, {self.labels_out} not written"))  # fmt: skip
                elif not self._calibrated:  # no frame is labelled before the model is calibrated
                    failed.append(ModelError(
                        f"labels: expected a session past its calibration span ({self.calibration_s:g} s), got one "
                        f"stopped before; {len(self._pending_frames)} frames not labelled, {self.labels_out} not "
                        "written"))  # fmt: skip
                else:
                    from ..labeling import write_labels

                    try:
                        write_labels(self.labels(), self.labels_out)
                        self.written.append(self.labels_out)
                    except (OSError, BciBrakeError) as exc:
                        failed.append(exc)
            if failed:
                raise failed[0]
        finally:
            for obj in (self.outlet, self.alarm_outlet):
                obj._del()
            for inlet in (self.eeg_inlet, self.marker_inlet, self.frames_inlet):
                if inlet is not None:
                    inlet._del()
            self.scorer.close()

    def _write_scores(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        from ..atomic import atomic_path

        table = pa.Table.from_pandas(self.scores(), preserve_index=False)
        meta = dict(table.schema.metadata or {})
        meta[SUMMARY_KEY] = json.dumps(self.summary(), default=_json_default, allow_nan=True).encode()
        with atomic_path(self.out) as tmp:
            pq.write_table(table.replace_schema_metadata(meta), tmp, compression="zstd")


def read_summary(path) -> dict:
    """The session summary stored in a scores file written by :class:`LiveSession`.

    Raises
    ------
    DataFormatError
        A file that is not Parquet or is cut short, or a Parquet file without a session summary (e.g. a labels
        file).
    """
    import pyarrow.parquet as pq

    from ..validation import DataFormatError, describe_exception

    try:
        meta = pq.read_schema(path).metadata or {}
    except Exception as exc:  # pyarrow: ArrowInvalid for a foreign file, OSError for a cut-short one, ...
        raise DataFormatError(f"{path}: expected a live session's scores file, got an unreadable file "
                              f"({describe_exception(exc)})") from None
    if SUMMARY_KEY not in meta:
        raise DataFormatError(f"{path}: expected a live session's scores file (a session summary in its Parquet "
                              "metadata), got a Parquet file without one")
    return json.loads(meta[SUMMARY_KEY])


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
