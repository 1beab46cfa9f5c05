"""Replay a recording in real time as LSL outlets: the stand-in for an amplifier, a marker box and a simulator.

Three outlets per recording (names ``<prefix>-eeg``, ``<prefix>-markers``, ``<prefix>-frames``):

- **EEG** (type ``EEG``, float64, the recording's rate): the EEG channels as the product reads them
  (:meth:`Recording.eeg_data`, bad channels interpolated, volts) followed by the aux channels (EOG, EMG in volts;
  pedals in ``none`` units), with names, types and units in the stream description. Sample ``i`` is stamped
  ``t0 + i / sfreq / speed`` on this machine's LSL clock.
- **Markers** (type ``Markers``, one string channel, irregular): each event's ``trial_type`` (``lead_brake``, …)
  stamped at its onset on the EEG's stamp scale.
- **Frames** (type ``Frames``, float64, 20 Hz nominal): the simulator frame log's columns
  (:data:`~bci_brake.recording.FRAME_COLUMNS`), pushed when the frame happens on the EEG clock but **stamped on
  the simulator's own clock** (``t0 + t_sim / speed``), so that a consumer has a real clock offset and drift to
  align.

``speed`` scales the pace and the stamps together; it is stored in each stream description
(``<desc><bci_brake><speed>``) so that ``bci-brake live`` maps stamps back to recording time.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from ..channels import pick_indices
from ..recording import FRAME_COLUMNS
from ..validation import ValidationError, check_positive
from .lsl import set_desc_values

#: Seconds of EEG pushed per chunk (an amplifier's block size: 2 samples at 200 Hz).
CHUNK_S = 0.01
#: Longest sleep between two looks at the stop event, s: at a slow pace one chunk lasts 0.01 s / speed.
STOP_POLL_S = 0.1
_UNITS = {"eeg": "volts", "eog": "volts", "emg": "volts", "ecg": "volts"}


class Replayer:
    """Real-time LSL replay of one :class:`~bci_brake.recording.Recording`.

    Parameters
    ----------
    recording : Recording
    name_prefix : str
        Stream names ``<prefix>-eeg``, ``<prefix>-markers``, ``<prefix>-frames`` (source ids likewise).
    speed : float
        Pace relative to real time (2.0 plays twice as fast; stamps follow the pace).
    chunk_s : float
        EEG block length, s.
    channels : sequence of str, optional
        EEG channels to send (default all the recording's EEG channels; aux channels always follow).

    Raises
    ------
    ValidationError
        A frame log whose ``t_sim`` is the same in every frame: the replay runs the simulator clock on across
        passes, so it needs one that runs.
    """

    def __init__(self, recording, name_prefix: str = "bci-brake", speed: float = 1.0, chunk_s: float = CHUNK_S,
                 channels=None):  # fmt: skip
        from mne_lsl.lsl import StreamInfo, StreamOutlet

        self.recording = recording
        self.speed = check_positive(speed, "speed")
        if recording.frames is not None:  # before any outlet: the replay runs the simulator clock on across passes
            from ..alignment import check_clock_runs

            check_clock_runs(recording.frames["t_sim"].to_numpy(dtype=np.float64), recording.key, ValidationError)
        self.prefix = str(name_prefix)
        if not self.prefix:
            raise ValidationError("name prefix: expected a non-empty string, got ''")
        self.sfreq = recording.sfreq
        eeg_names = list(recording.eeg_names)
        if channels is not None:  # in the file's spelling, which the types are keyed by
            eeg_names = [recording.raw.ch_names[i] for i in pick_indices(recording.raw.ch_names, list(channels))]
        aux = [n for n in recording.raw.ch_names if n not in set(recording.eeg_names)]
        types = dict(zip(recording.raw.ch_names, recording.raw.get_channel_types()))
        #: (n_samples, n_channels) float64, the samples in push order
        self.data = np.ascontiguousarray(np.vstack(
            [recording.eeg_data(eeg_names), recording.raw.get_data(picks=aux)] if aux
            else [recording.eeg_data(eeg_names)]).T, dtype=np.float64)  # fmt: skip
        self.ch_names = eeg_names + aux
        self.n_samples = self.data.shape[0]
        self.chunk = max(1, int(round(chunk_s * self.sfreq)))
        tag = {"speed": repr(self.speed), "subject": recording.subject, "session": recording.session or "",
               "run": recording.run or "", "recording": recording.key}

        info = StreamInfo(f"{self.prefix}-eeg", "EEG", len(self.ch_names), self.sfreq, "float64", f"{self.prefix}-eeg")
        info.set_channel_names(self.ch_names)
        info.set_channel_types([types[n] for n in self.ch_names])
        info.set_channel_units([_UNITS.get(types[n], "none") for n in self.ch_names])
        set_desc_values(info, tag)
        self.eeg = StreamOutlet(info, chunk_size=self.chunk)

        ev = recording.events.sort_values("onset", kind="stable")
        self.marker_t = ev["onset"].to_numpy(dtype=float)
        self.marker_text = ev["trial_type"].astype(str).tolist()
        info = StreamInfo(f"{self.prefix}-markers", "Markers", 1, 0.0, "string", f"{self.prefix}-markers")
        set_desc_values(info, tag)
        self.markers = StreamOutlet(info)

        self.frames = None
        if recording.frames is not None:
            from ..alignment import AlignmentError, align

            fr = recording.frames
            self.frame_values = fr[list(FRAME_COLUMNS)].to_numpy(dtype=np.float64)
            try:  # when the frames are pushed: their instant on the EEG clock (the clock the replay follows)
                fit = align(recording)
                self.frame_t_eeg, self._sim_scale = fit.to_eeg(self.frame_values[:, 1]), fit.scale
            except AlignmentError:
                self.frame_t_eeg, self._sim_scale = self.frame_values[:, 1].copy(), 1.0
            k, t = self.frame_values[:, 0], self.frame_values[:, 1]
            #: simulator seconds per frame number, which runs on across passes as the simulator clock does
            self._frame_period = float(np.polyfit(k, t, 1)[0]) if np.ptp(k) > 0 else 1.0
            info = StreamInfo(f"{self.prefix}-frames", "Frames", len(FRAME_COLUMNS), 20.0, "float64",
                              f"{self.prefix}-frames")  # fmt: skip
            info.set_channel_names(list(FRAME_COLUMNS))
            info.set_channel_types("misc")
            info.set_channel_units("none")
            set_desc_values(info, {**tag, "clock": "simulator"})
            self.frames = StreamOutlet(info, chunk_size=1)
        self.t0 = None
        self.sent = 0
        self._next_marker = 0
        self._next_frame = 0
        self._pass = 0

    @property
    def duration_s(self) -> float:
        """Length of one pass through the recording in recording seconds."""
        return self.n_samples / self.sfreq

    def start(self, t0: float | None = None) -> float:
        """Fix the LSL instant of sample 0 (default: now) and return it."""
        from mne_lsl.lsl import local_clock

        self.t0 = local_clock() if t0 is None else float(t0)
        return self.t0

    def stamp(self, t_rec) -> np.ndarray:
        """LSL stamps (s) of recording instants `t_rec` (s) on the current pass."""
        return self.t0 + (np.asarray(t_rec, dtype=float) + self._pass * self.duration_s) / self.speed

    def push_eeg(self, lo: int, hi: int) -> None:
        """Push samples ``[lo, hi)`` of the current pass as one chunk, stamped from their index."""
        if hi <= lo:
            return
        self.eeg.push_chunk(self.data[lo:hi], self.stamp(np.arange(lo, hi) / self.sfreq))

    def step(self, now: float) -> bool:
        """Push everything due at LSL time `now`: EEG blocks, markers and frames. False once a pass is over."""
        t_rec = (now - self.t0) * self.speed - self._pass * self.duration_s
        due = min(self.n_samples, int(np.floor(t_rec * self.sfreq)) + 1)
        due -= (due - self.sent) % self.chunk if due < self.n_samples else 0  # whole blocks, like an amplifier
        if due > self.sent:
            self.push_eeg(self.sent, due)
            self.sent = due
        while self._next_marker < self.marker_t.size and self.marker_t[self._next_marker] <= t_rec:
            i = self._next_marker
            self.markers.push_sample([self.marker_text[i]], float(self.stamp(self.marker_t[i])))
            self._next_marker += 1
        if self.frames is not None:
            while self._next_frame < self.frame_t_eeg.size and self.frame_t_eeg[self._next_frame] <= t_rec:
                row = self.frame_values[self._next_frame].copy()
                # the simulator clock runs on across passes, at its own rate, and its frame counter with it
                row[1] += self._pass * self.duration_s / self._sim_scale
                row[0] += round(self._pass * self.duration_s / self._sim_scale / self._frame_period)
                self.frames.push_sample(row, float(self.t0 + row[1] / self.speed))
                self._next_frame += 1
        return self.sent < self.n_samples

    def rewind(self) -> None:
        """Start the next pass (``--loop``): the stamps, the simulator clock and its frame numbers run on. Frames
        logged before the EEG began are sent on the first pass only: on later ones their instant lies in the pass
        before."""
        self._pass += 1
        self.sent = self._next_marker = 0
        self._next_frame = 0 if self.frames is None else int(np.searchsorted(self.frame_t_eeg, 0.0))

    def run(self, stop: threading.Event | None = None, loop: bool = False) -> int:
        """Play in real time until the end (or forever with `loop`) or until `stop` is set.

        Returns
        -------
        n_samples : int
            EEG samples pushed.
        """
        from mne_lsl.lsl import local_clock

        stop = stop or threading.Event()
        if self.t0 is None:
            self.start()
        total = 0
        period = self.chunk / self.sfreq / self.speed
        while not stop.is_set():
            before = self.sent
            more = self.step(local_clock())
            total += self.sent - before
            if not more:
                if not loop:
                    break
                self.rewind()
                continue
            next_due = self.stamp((self.sent + self.chunk - 1) / self.sfreq)
            time.sleep(min(max(next_due - local_clock(), 0.0), period, STOP_POLL_S))
        return total

    def close(self) -> None:
        """Destroy the outlets (consumers see the streams end)."""
        for outlet in (self.eeg, self.markers, self.frames):
            if outlet is not None:
                outlet._del()
