"""Live sessions over Lab Streaming Layer: replay a recording in real time, score a stream live, label frames.

- :class:`~bci_brake.live.replay.Replayer` (``bci-brake replay``): a recording as EEG, marker and simulator-frame
  outlets, in real time;
- :class:`~bci_brake.live.session.LiveSession` (``bci-brake live``): a ring buffer over an EEG inlet, the
  bundle's scoring every step, the ``bci-brake-intention`` outlet, alarms, a latency ledger and live frame labels;
- :class:`~bci_brake.live.clock.OnlineClock`: the running simulator → EEG clock fit.
"""

from __future__ import annotations

from .clock import OnlineClock
from .ledger import LEDGER_COLUMNS
from .lsl import use_loopback
from .replay import Replayer
from .session import OUTLET_NAME, LiveSession, read_summary

__all__ = ["LEDGER_COLUMNS", "OUTLET_NAME", "LiveSession", "OnlineClock", "Replayer", "read_summary", "use_loopback"]
