"""The running (causal) version of ``bci-brake align``: a simulator → EEG clock fit from the triggers seen so far.

:func:`bci_brake.alignment.align` fits the whole recording at once, from triggers and pedal presses. Live, only
the past exists: every new simulator trigger (``frames.trigger == 1``) or ``lead_brake`` marker re-runs the
same trigger matcher (:func:`~bci_brake.alignment.match_events`: mode of pairwise differences, one-to-one
nearest matching, MAD trimming) on everything received so far and refits the line; as offline, the trigger
frames are timed by the regular frame clock fitted to all frames so far (:func:`~bci_brake.alignment.frame_clock`),
which removes the logger's stamp jitter. The fit exists once
:data:`~bci_brake.alignment.MIN_MATCHES` triggers pair up; frames before that wait (see
:class:`~bci_brake.live.session.LiveSession`). The pedal refinement of the offline fit is not used live, so
the live offset has the trigger fit's precision (the marker quantisation of one EEG sample, averaged over the
pairs).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..alignment import MIN_MATCHES, AlignmentError, AlignmentFit, _line, frame_clock, match_events


class OnlineClock:
    """Simulator → EEG clock model refitted as triggers arrive.

    Parameters
    ----------
    sfreq : float
        EEG rate (the markers' quantisation, the matcher's outlier floor).
    """

    def __init__(self, sfreq: float):
        self.sfreq = float(sfreq)
        self.frames: list[tuple[float, float]] = []
        self.triggers: list[int] = []  # frames where a trigger starts (a trigger held high is one event)
        self._high = False
        self.eeg: list[float] = []
        self.fit: AlignmentFit | None = None
        self.n_refits = 0

    @property
    def sim(self) -> list[float]:
        """Logged simulator times (s) of the trigger frames so far."""
        return [self.frames[i][1] for i in self.triggers]

    def add_frame(self, frame: float, t_sim: float, trigger: bool) -> None:
        """One simulator frame: its number, its time `t_sim` (s, simulator clock), whether it holds a trigger."""
        self.frames.append((float(frame), float(t_sim)))
        rising, self._high = trigger and not self._high, bool(trigger)
        if rising:
            self.triggers.append(len(self.frames) - 1)
            self._refit()

    def add_eeg_marker(self, t_eeg: float) -> None:
        """A ``lead_brake`` marker at `t_eeg` (s, EEG recording time)."""
        self.eeg.append(float(t_eeg))
        self._refit()

    def _refit(self) -> None:
        if len(self.triggers) < MIN_MATCHES or len(self.eeg) < MIN_MATCHES:
            return
        t_frames, _ = frame_clock(pd.DataFrame(self.frames, columns=["frame", "t_sim"]))
        t_ref = float(t_frames[0])  # as offline: fit from the first frame, whatever the log's clock origin
        try:
            (s, e), outliers = match_events(np.sort(t_frames[self.triggers] - t_ref), np.sort(self.eeg),
                                            floor_s=1.0 / self.sfreq)
        except AlignmentError:
            return  # keep the previous fit until the trains agree again
        offset, scale = _line(s, e)
        r = e - (s * scale + offset)
        self.fit = AlignmentFit(offset_s=offset - t_ref * scale, drift_ppm=(scale - 1.0) * 1e6,
                                residual_ms=float(np.sqrt(np.mean(r**2)) * 1e3),
                                max_residual_ms=float(np.max(np.abs(r)) * 1e3), n_matched=int(s.size),
                                n_eeg_events=len(self.eeg), n_frame_triggers=len(self.triggers), method="triggers",
                                outliers=int(outliers))  # fmt: skip
        self.n_refits += 1
