"""Scoring a continuous stream: a ring buffer of the last window and the schedule of windows due.

A stream's samples arrive in chunks of any size. :class:`StreamScorer` keeps the last ``n_times`` raw samples
(the bundle's window, context included), decides which windows are due — the first ends at stream sample
``n_times - 1``, then one every `step` samples — and scores each whole window on its own through
:meth:`ModelBundle.score`, whose causal preprocessing runs over it exactly as offline. So a streamed score equals
``bundle.score(window[None])`` on the same raw window, bit for bit, whatever the chunking. Memory is one buffer
plus one chunk: due windows are views into them, never stacked.

**Calibration phase.** With ``calibration_s > 0`` and a bundle that carries a new-driver score calibration, the
first ``calibration_s`` seconds of the stream are kept and not scored; once they are in, :meth:`StreamScorer.
calibrate` takes this driver's statistics from them (:meth:`ModelBundle.driver_state`, unlabelled EEG) and every
later score is this driver's (``bundle.score(window, driver=...)``: the bundle itself is shared by all streams
and never changed). Scoring resumes with the first scheduled window ending after the calibration span.

**Decisions.** ``i_eeg`` is the card's :class:`~bci_brake.detection.DetectionRule` state, as in ``label`` and a
live session's score stream: its accumulator (running mean or CUSUM, none by default) takes each score in turn, and ``i_eeg`` is 1
while the accumulated evidence ``>= threshold``. Without an accumulator that is ``p_brake >= threshold``.

The WebSocket route (``api.routes.stream``) only decodes its protocol into volts in the model's channel order
and turns the results into messages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .detection import DetectionRule, fitted_step_s
from .driver_calibration import check_calibration_seconds
from .validation import (
    SampleRangeError,
    StreamVoltsCheck,
    ValidationError,
    check_count,
    check_real_array,
    check_stream_calibration_s,
)


@dataclass(frozen=True)
class StreamScore:
    """One scored window of a stream.

    Attributes
    ----------
    sample : int
        Index of the window's last sample, counted from the first sample of the stream.
    p_brake : float
    i_eeg : int
        1 when the detection rule's evidence up to this window ``>= threshold`` (``p_brake >= threshold`` for a
        rule without an accumulator).
    quality : str
        ``"ok"`` or ``"artifact"``.
    """

    sample: int
    p_brake: float
    i_eeg: int
    quality: str


class StreamScorer:
    """The ring buffer and window schedule of one stream, scoring through its bundle.

    Parameters
    ----------
    bundle : ModelBundle
    step : int
        Samples between consecutive scored windows (at the bundle's rate), an integer of at least 1.
    calibration_s : float
        Seconds at the stream's start to calibrate to its driver on (see the module docstring); 0 = none. Ignored
        (0) for a bundle without a score calibration.

    Attributes
    ----------
    driver : DriverState or None
        This stream's driver statistics once calibrated.
    calibration_n : int
        Samples of the calibration span (0 without one).
    """

    def __init__(self, bundle, step: int, calibration_s: float = 0.0):
        # int() would take 1.9 as 1, True as 1 and "10" as 10; 10.0 is 10, as it always was
        step = check_count(step, "step", whole_floats=True)
        check_stream_calibration_s(calibration_s)
        self.bundle = bundle
        self.step = step
        rule = DetectionRule.from_threshold_rule(bundle.card.threshold_rule)
        rule.check_step(self.step / bundle.sfreq, fitted_step_s(bundle.card.threshold_rule), name="step_s",
                        sfreq=bundle.sfreq)
        self.evidence = rule.accumulator(self.step / bundle.sfreq)  # the rule's state across this stream's scores
        self.volts = StreamVoltsCheck("chunk")
        self.n_times = int(bundle.n_times)
        self.n_channels = len(bundle.input_ch_names)
        self.buffer = np.zeros((self.n_channels, self.n_times))  # last n_times samples, model order, volts
        self.received = 0  # samples received since the stream started
        self.next_end = self.n_times - 1  # last-sample index of the next window due
        self.driver = None
        cal = bundle.score_calibration
        n = int(round(calibration_s * bundle.sfreq)) if cal is not None else 0
        # the span calibrate() will take, checked as it will be (scores at the card's step, not the stream's); a
        # few ms that round to no sample are too short too, not "no calibration" (that is 0)
        if cal is not None and calibration_s > 0:
            check_calibration_seconds(n / bundle.sfreq, self.n_times, bundle.sfreq, cal.step_s, bundle.key)
        self.calibration_n = n
        self._span: list[np.ndarray] = []  # the calibration samples until calibrate()
        if n:
            self.next_end = self.n_times - 1 + -(-(n - self.n_times + 1) // self.step) * self.step

    @property
    def calibration_pending(self) -> bool:
        """True when the calibration span is complete and :meth:`calibrate` has not run yet."""
        return bool(self._span) and self.received >= self.calibration_n

    def calibrate(self):
        """Take this stream's driver statistics from its calibration span (call when
        :attr:`calibration_pending`); returns them.

        Raises
        ------
        SampleRangeError
            A sample beyond ±1 V; its ``index`` is (channel, sample counted from the stream's first sample).
        """
        span = np.concatenate(self._span, axis=1)[:, : self.calibration_n]
        self._span = []
        try:
            self.driver = self.bundle.driver_state(span, seconds=self.calibration_n / self.bundle.sfreq,
                                                   name="calibration")
        except SampleRangeError as exc:  # the span starts at the stream's first sample
            raise _in_stream(exc, 0) from None
        return self.driver

    def push(self, x: np.ndarray, *, finite: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Append raw samples; return what the windows now due are cut from.

        Parameters
        ----------
        x : ndarray, shape (n_channels, n_samples)
            Raw EEG in volts, the bundle's channel order.
        finite : bool
            True when the caller has refused NaN/Inf in `x` already (the WebSocket route checks every sent row
            and names it as sent), so the chunk is not scanned twice.

        Returns
        -------
        tail : ndarray, shape (n_channels, n_times + n_samples)
            The previous buffer followed by `x`.
        starts : ndarray of int, shape (n_due,)
            Column in `tail` of each due window's first sample.
        ends : ndarray of int, shape (n_due,)
            Index of each due window's last sample from the stream start.

        Raises
        ------
        ValidationError
            Wrong channel count, or NaN/Inf unless `finite` (refused before they enter the buffer, where they would
            spoil the next windows too).
        """
        x = np.asarray(check_real_array(x, "chunk"), dtype=np.float64)  # complex, masked: not read as floats
        if x.ndim != 2 or x.shape[0] != self.n_channels:
            raise ValidationError(f"chunk: expected shape ({self.n_channels}, n_samples), got {x.shape}")
        if not finite and not np.isfinite(x).all():  # named by its place in the stream, as a sample beyond 1 V is
            c, t = np.argwhere(~np.isfinite(x))[0]
            raise ValidationError(f"chunk: expected finite values, got NaN/Inf (first at channel {c}, sample "
                                  f"{self.received + t})")
        if self.received < self.calibration_n:
            self._span.append(x[:, : self.calibration_n - self.received].copy())  # the caller may reuse its array
        tail = np.concatenate([self.buffer, x], axis=1)  # stream sample j is column j - (received - n_times)
        ends = np.arange(self.next_end, self.received + x.shape[1], self.step)
        starts = ends - (self.received - self.n_times) - self.n_times + 1
        self.buffer = np.ascontiguousarray(tail[:, -self.n_times :])
        self.received += x.shape[1]
        if ends.size:
            self.next_end = int(ends[-1]) + self.step
        return tail, starts, ends

    def score(self, tail: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> list[StreamScore]:
        """Score the due windows of :meth:`push`, one at a time (as ``bundle.score(window[None])``), and take
        each score into the detection rule's evidence.

        Raises
        ------
        ValidationError
            Windows after the calibration span before :meth:`calibrate` ran.
        SampleRangeError
            A sample beyond ±1 V; its ``index`` is (channel, sample counted from the stream's first sample).
        """
        if self.calibration_pending:
            raise ValidationError("stream: expected calibrate() before scoring after the calibration span")
        out = []
        for start, end in zip(starts, ends):
            # finite: push, or its caller (finite=True), refused NaN/Inf
            window = tail[np.newaxis, :, start : start + self.n_times]
            self.volts.check(window)
            try:
                r = self.bundle.score(window, driver=self.driver, name="chunk", check_units=False)
            except SampleRangeError as exc:
                raise _in_stream(exc, int(end) - self.n_times + 1) from None
            p = float(r.p_brake[0])
            above = self.evidence.update(p) >= self.bundle.threshold
            out.append(StreamScore(int(end), p, int(above), str(r.quality[0])))
        return out


__all__ = ["StreamScore", "StreamScorer"]


def _in_stream(exc: SampleRangeError, first: int) -> SampleRangeError:
    """`exc` of a window or span (index (0, channel, sample)) starting at stream sample `first`, its sample named
    by its place in the stream, not in that window of one."""
    _, c, t = exc.index
    return SampleRangeError.at_sample(exc.name, exc.value, (c, first + t), f"channel {c}, sample {first + t}")
