"""The latency ledger: where every live score's time went, and its ``/metrics``-style summary.

Per score (all instants on this machine's LSL ``local_clock``, s; durations in ms):

- ``lsl_time``: the sender's stamp of the window's last sample; ``clock_offset_s`` and
  ``clock_uncertainty_s``: the inlet's ``time_correction`` and its uncertainty when it was scored;
- ``t_arrival``: when the pull that delivered that sample returned;
- ``compute_ms``: scoring the window; ``publish_ms``: pushing the score and (if any) the alarm;
- ``added_ms``: from arrival to published, what the detector adds to the amplifier → LSL path;
- ``age_ms``: from the sample's acquisition (``lsl_time + clock_offset_s``) to published;
- ``behind_samples``: samples already received after the window's last one when its scoring started (how far
  the detector runs behind the newest data; bounded by ``max_lag_steps`` steps).
"""

from __future__ import annotations

import numpy as np

#: Ledger columns, in order.
LEDGER_COLUMNS = ("sample", "t_eeg", "lsl_time", "clock_offset_s", "clock_uncertainty_s", "t_arrival",
                  "compute_ms", "publish_ms", "added_ms", "age_ms", "behind_samples")  # fmt: skip
_QUANTILES = (0.5, 0.9, 0.99)


def summarize(values, name: str) -> dict:
    """``{name_p50, name_p90, name_p99, name_max}`` of a 1-D array (NaN when empty)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    out = {f"{name}_p{int(q * 100)}": (float(np.quantile(v, q)) if v.size else float("nan")) for q in _QUANTILES}
    out[f"{name}_max"] = float(v.max()) if v.size else float("nan")
    return out


def metrics_text(summary: dict, prefix: str = "bci_brake_live") -> str:
    """Prometheus-style text lines (``name value``) of the numeric entries of a summary."""
    lines = []
    for key, value in summary.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        lines.append(f"{prefix}_{key} {value:.6g}")
    return "\n".join(lines) + "\n"


def lag_trend_ms_per_min(t_eeg, age_ms) -> float:
    """Slope of the data age over the session, ms per minute of EEG (0 when the lag does not grow)."""
    t = np.asarray(t_eeg, dtype=float)
    a = np.asarray(age_ms, dtype=float)
    ok = np.isfinite(t) & np.isfinite(a)
    if ok.sum() < 3 or np.ptp(t[ok]) <= 0:
        return float("nan")
    return float(np.polyfit(t[ok] / 60.0, a[ok], 1)[0])
