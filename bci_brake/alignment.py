"""EEG ↔ simulator clock alignment: offset and drift from shared triggers, refined with the pedal.

Clock model (shared with the simulator, see DESIGN.md)::

    t_eeg = t_sim · (1 + drift_ppm · 1e-6) + offset_s

**Triggers.** The simulator raises a trigger on the frame where the lead car starts an emergency braking
(``frames.trigger == 1``); the amplifier records it as a ``lead_brake`` marker. Either side may miss one or hold a
spurious one, and the offset is unknown in advance (seconds). The matcher takes the mode of all pairwise
differences (with a window wide enough for any plausible drift), matches nearest neighbours one to one around
that offset, then alternates a least-squares fit with re-matching and trims pairs whose residual exceeds
``k · 1.4826 · MAD`` (never below one EEG sample, the markers' own quantisation).

**Pedal.** The brake pedal is recorded on both sides (the frame log's ``brake`` column, the EEG's ``brake``
channel). Each press is a sharp, distinctive waveform; for every press the local time shift that best maps the
logged samples onto the EEG channel (least squares with gain and offset free, sub-sample by cubic interpolation)
gives one more (t_sim, t_eeg) pair with its own standard error. With triggers present the pedal pairs refine the
*drift* (presses are frequent and precise) while the *offset* stays anchored to the triggers: the pedal paths may
have their own constant latency (USB polling on the simulator side), which is estimated as a separate nuisance
term and reported as ``pedal_lag_ms``. Without triggers the pedal alone gives both (``method='pedal-xcorr'``); its
coarse offset comes from a cross-correlation of the two pedal traces, which assumes no drift, so the per-press
search is repeated around the line fitted to the presses found so far until it reaches the ends of a long
drifting recording.

Why it matters: Duan et al. (BCIMM '24) name small human/machine timestamp shifts as a main reason their EEG
frame labels did not help; :func:`align` measures and removes them, and refuses a fit whose residual exceeds a
tolerance instead of labelling frames with a bad clock.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from .io.frames import validate_frames
from .recording import checked_recording
from .threads import fixed_blas
from .validation import BciBrakeError, ValidationError, check_flag, check_positive

#: Largest clock drift the matcher allows for, in ppm (crystal oscillators stay well inside ±100 ppm).
MAX_DRIFT_PPM = 200.0
#: Outlier threshold in robust standard deviations (1.4826 · MAD).
OUTLIER_K = 4.0
#: Fewest matched pairs a fit accepts (two define a line; a third checks it).
MIN_MATCHES = 3
#: A pedal lag smaller than this many standard errors is treated as zero (trigger and pedal pairs pooled).
LAG_Z = 3.0
#: Share of the smaller event train (or of the presses) that must match for a fit to count.
MIN_MATCHED_FRACTION = 0.5
#: Pedal position above which a frame belongs to a press (the press threshold of ``events.pedal_onsets``); well
#: above pedal sensor noise, so noise never makes a press. The padding around it holds the ramps.
PRESS_LEVEL = 0.1
#: Largest RMS scatter (ms) of logged frame stamps around a fixed-period frame clock that is still treated as
#: timestamp jitter (see :func:`frame_clock`).
REGULAR_FRAME_JITTER_MS = 5.0
#: Longest frame log, in multiples of the EEG recording's duration, a failed fit does not blame on its units.
MAX_LOG_TO_EEG_SPAN = 100.0
#: Largest error of the coarse model the per-press shift search corrects, in s.
PRESS_SEARCH_S = 0.25
#: Most per-press searches of a pedal-only fit, each around the line fitted to the presses the last one found.
PRESS_SEARCH_ROUNDS = 8


class AlignmentError(BciBrakeError):
    """The clocks cannot be aligned reliably (too few shared events, or a residual above tolerance)."""


@dataclass(frozen=True)
class AlignmentFit:
    """A fitted clock model with its diagnostics.

    Attributes
    ----------
    offset_s : float
        EEG time of simulator time 0, s.
    drift_ppm : float
        Rate difference of the simulator clock relative to the EEG clock, parts per million.
    residual_ms, max_residual_ms : float
        RMS and largest absolute timing residual of the pairs kept in the fit, ms.
    n_matched : int
        Pairs kept: matched triggers, or pedal presses for ``method='pedal-xcorr'``.
    n_eeg_events, n_frame_triggers : int
        ``lead_brake`` markers in the EEG and trigger frames in the log.
    method : {"triggers", "triggers+pedal", "pedal-xcorr"}
        Which evidence the fit used.
    outliers : int
        Candidate pairs rejected as outliers (triggers and presses).
    n_pedal_segments : int
        Pedal presses kept in the fit.
    pedal_lag_ms : float
        How much later the frame log shows a pedal movement than the EEG's pedal channel, beyond what the
        triggers imply, ms; 0 when it is not significant (both sources then share the offset) or when triggers
        or pedal are missing.
    frame_jitter_ms : float
        RMS scatter of the logged frame stamps around a regular frame clock, ms; NaN when the frame pacing is
        irregular and the stamps were used as logged (see :func:`frame_clock`).
    """

    offset_s: float
    drift_ppm: float
    residual_ms: float
    max_residual_ms: float
    n_matched: int
    n_eeg_events: int
    n_frame_triggers: int
    method: str
    outliers: int = 0
    n_pedal_segments: int = 0
    pedal_lag_ms: float = 0.0
    frame_jitter_ms: float = float("nan")

    @property
    def scale(self) -> float:
        """``1 + drift_ppm · 1e-6``."""
        return 1.0 + self.drift_ppm * 1e-6

    def to_eeg(self, t_sim) -> np.ndarray:
        """Simulator times (s) → EEG times (s), same shape."""
        return np.asarray(t_sim, dtype=float) * self.scale + self.offset_s

    def to_sim(self, t_eeg) -> np.ndarray:
        """EEG times (s) → simulator times (s), same shape."""
        return (np.asarray(t_eeg, dtype=float) - self.offset_s) / self.scale

    def to_dict(self) -> dict:
        """JSON-ready form (``bci-brake align --json``); NaN becomes None."""
        out = {}
        for key, value in asdict(self).items():
            if isinstance(value, float | np.floating):
                value = float(value) if np.isfinite(value) else None
            out[key] = value
        return out


# --------------------------------------------------------------------------------------------------- public API
@fixed_blas()
def align(
    recording, frames: pd.DataFrame | None = None, tolerance_ms: float = 5.0, use_pedal: bool = True
) -> AlignmentFit:
    """Fit the simulator → EEG clock model of one recording.

    Parameters
    ----------
    recording : Recording
        Its ``lead_brake`` events (s, EEG clock) and, for the pedal, its ``brake`` channel.
    frames : DataFrame, optional
        Frame log with ``t_sim`` (s), ``trigger`` and ``brake``; default ``recording.frames``.
    tolerance_ms : float
        Largest accepted RMS residual, ms.
    use_pedal : bool
        Use the pedal recorded on both sides (to refine the drift, or alone when there are no triggers).

    Returns
    -------
    AlignmentFit

    Raises
    ------
    AlignmentError
        Fewer than :data:`MIN_MATCHES` shared events, an RMS residual above `tolerance_ms`, or a frame log whose
        ``t_sim`` is the same in every frame.
    ValidationError
        No frame log, or a `recording` or `frames` of another type
        (e.g. a path).
    """
    checked_recording(recording)
    check_positive(tolerance_ms, "tolerance_ms")
    check_flag(use_pedal, "use_pedal")
    frames = recording.frames if frames is None else frames
    what = getattr(recording, "key", "recording")
    if frames is None:
        raise ValidationError(f"{what}: expected a simulator frame log to align, got none")
    frames = validate_frames(frames, what=f"{what} frames")
    check_clock_runs(frames["t_sim"].to_numpy(), what)
    sfreq = float(recording.sfreq)
    t_eeg_ev = np.sort(recording.events_of("lead_brake"))
    t_frames, jitter_ms = frame_clock(frames)
    # Fit on simulator times from the log's first frame: a log stamped on an epoch or uptime clock (1.7e9 s)
    # would otherwise lose the drift to rounding in every product with t_sim.
    t_ref = float(t_frames[0])
    t_frames = t_frames - t_ref
    t_sim_ev = np.sort(t_frames[trigger_onsets(frames["trigger"].to_numpy(dtype=float))])
    n_eeg_samples = int(recording.raw.n_times)

    trig_pairs, trig_outliers, trig_problem = None, 0, f"too few to match: at least {MIN_MATCHES} of each needed"
    if t_eeg_ev.size >= MIN_MATCHES and t_sim_ev.size >= MIN_MATCHES:
        try:
            trig_pairs, trig_outliers = match_events(t_sim_ev, t_eeg_ev, floor_s=1.0 / sfreq)
        except AlignmentError as exc:
            trig_problem = str(exc).removeprefix("events: ")

    pedal = _pedal_traces(recording, frames, t_frames) if use_pedal else None
    ped_pairs, ped_outliers = None, 0
    if pedal is not None:
        coarse = _line(*trig_pairs) if trig_pairs is not None else _pedal_coarse(*pedal, sfreq)
        if coarse is not None:
            # the trigger line already holds the drift; the pedal's own start assumes none (see _pedal_pairs)
            rounds = 1 if trig_pairs is not None else PRESS_SEARCH_ROUNDS
            ped_pairs, ped_outliers = _pedal_pairs(*pedal, sfreq, coarse, n_eeg_samples, rounds=rounds)

    if trig_pairs is None and ped_pairs is None:
        # a short drive (a 1-minute simulation) has too few presses to fit, which is no sign of another session's log
        n_presses = len(_press_segments(*pedal[:2])) if pedal is not None else 0
        few = pedal is not None and n_presses < MIN_MATCHES
        span_s, eeg_s = float(t_frames[-1]), n_eeg_samples / sfreq
        raise AlignmentError(
            f"{what}: expected triggers or pedal presses shared by the EEG and the frame log, got "
            f"{t_eeg_ev.size} lead_brake markers and {t_sim_ev.size} trigger frames ({trig_problem}) and "
            + (f"{n_presses} pedal presses in the frame log (too few: at least {MIN_MATCHES} needed)" if few
               else "pedal traces that do not match" if pedal is not None
               else "no pedal recorded on both sides" if use_pedal else "the pedal not used")
            # a log 1000 times the EEG's length is one stamped in milliseconds, which no offset or drift maps
            + (f"; expected t_sim in seconds, got a log of {span_s:g} s against {eeg_s:g} s of EEG (milliseconds?)"
               if span_s > MAX_LOG_TO_EEG_SPAN * eeg_s
               else "; is the drive long enough?" if few and min(t_eeg_ev.size, t_sim_ev.size) < MIN_MATCHES
               else "; does the frame log belong to this recording?")
        )
    fit = _combine(trig_pairs, ped_pairs, floor_s=1.0 / (sfreq * np.sqrt(12.0)))
    offset, scale, lag, resid = fit
    fit_obj = AlignmentFit(
        offset_s=float(offset - t_ref * scale),
        drift_ppm=float((scale - 1.0) * 1e6),
        residual_ms=float(np.sqrt(np.mean(resid**2)) * 1e3),
        max_residual_ms=float(np.max(np.abs(resid)) * 1e3),
        n_matched=int(trig_pairs[0].size if trig_pairs is not None else ped_pairs[0].size),
        n_eeg_events=int(t_eeg_ev.size),
        n_frame_triggers=int(t_sim_ev.size),
        method="pedal-xcorr" if trig_pairs is None else ("triggers+pedal" if ped_pairs is not None else "triggers"),
        outliers=int(trig_outliers + ped_outliers),
        n_pedal_segments=int(0 if ped_pairs is None else ped_pairs[0].size),
        pedal_lag_ms=float(-lag * 1e3) + 0.0,  # no "-0.0" in reports
        frame_jitter_ms=float(jitter_ms),
    )
    if fit_obj.residual_ms > tolerance_ms:
        raise AlignmentError(
            f"{what}: expected an alignment residual RMS <= {tolerance_ms:g} ms, got {fit_obj.residual_ms:.2f} ms "
            # the residuals are those of every pair in the fit: with the pedal, its presses beside the triggers
            f"(max {fit_obj.max_residual_ms:.2f} ms over {resid.size} pairs, method {fit_obj.method}); "
            "the trigger or pedal logs may belong to another session"
        )
    return fit_obj


def check_clock_runs(t_sim: np.ndarray, what: str, error: type[Exception] = AlignmentError) -> None:
    """Refuse a frame log whose simulator clock stands still: the same ``t_sim`` (s) in every one of its frames.

    A frame clock fitted to it would have a period of 0 s. `what` names the recording; `error` is the type raised
    (an :class:`AlignmentError` for :func:`align`, whose callers fall back on one).
    """
    if t_sim.size > 1 and np.ptp(t_sim) == 0:
        raise error(f"{what} frames: expected t_sim increasing over the log, got {t_sim[0]:g} s in all {t_sim.size} "
                    "frames")


def trigger_onsets(trigger: np.ndarray) -> np.ndarray:
    """Frames where a trigger starts (a rising edge above 0.5), shape (n_frames,) bool.

    A trigger held high for several frames is one event at its first frame, not one per frame (which would
    pull the matched offset by whole frames). NaN counts as low.

    Parameters
    ----------
    trigger : ndarray, shape (n_frames,)
        The frame log's ``trigger`` column, in frame order.
    """
    high = np.nan_to_num(np.asarray(trigger, dtype=float)) >= 0.5
    return high & ~np.r_[False, high[:-1]]


def match_events(
    t_sim: np.ndarray,
    t_eeg: np.ndarray,
    floor_s: float = 0.005,
    max_drift_ppm: float = MAX_DRIFT_PPM,
    k: float = OUTLIER_K,
    min_fraction: float = MIN_MATCHED_FRACTION,
) -> tuple[tuple[np.ndarray, np.ndarray], int]:
    """Match two event trains of unknown relative offset and fit them robustly.

    Parameters
    ----------
    t_sim : ndarray, shape (n_sim,)
        Event times on the simulator clock, s, sorted.
    t_eeg : ndarray, shape (n_eeg,)
        Event times on the EEG clock, s, sorted.
    floor_s : float
        Smallest outlier threshold, s (the timing resolution of the events, e.g. one EEG sample).
    max_drift_ppm : float
        Largest drift the first matching window allows for.
    k : float
        Outlier threshold in robust standard deviations.
    min_fraction : float
        Share of the smaller train that must match; a few chance coincidences of two unrelated logs never
        pass as an alignment.

    Returns
    -------
    pairs : (ndarray, ndarray)
        Matched ``(t_sim, t_eeg)`` inliers, shape (n_matched,) each, in time order.
    n_outliers : int
        Events that pair up within the first (drift-wide) matching window of the final line but lie beyond
        the outlier threshold.

    Raises
    ------
    AlignmentError
        Fewer than :data:`MIN_MATCHES` consistent pairs, or as many events agreeing at a second offset as at
        the best one (events at a fixed interval: the trains fit one another shifted by whole intervals).
    """
    t_sim = np.sort(np.asarray(t_sim, dtype=float))
    t_eeg = np.sort(np.asarray(t_eeg, dtype=float))
    if t_sim.size < MIN_MATCHES or t_eeg.size < MIN_MATCHES:
        raise AlignmentError(
            f"events: expected at least {MIN_MATCHES} on each clock, got {t_sim.size} simulator and "
            f"{t_eeg.size} EEG events"
        )
    span = max(t_sim[-1] - t_sim[0], t_eeg[-1] - t_eeg[0], 1.0)
    half = 0.02 + max_drift_ppm * 1e-6 * span
    # Mode of all pairwise differences: the offset where the most events agree within ±half.
    diffs = np.sort((t_eeg[:, None] - t_sim[None, :]).ravel())
    counts = np.searchsorted(diffs, diffs + 2 * half, side="right") - np.arange(diffs.size)
    best = int(np.argmax(counts))
    need = max(MIN_MATCHES, int(np.ceil(min_fraction * min(t_sim.size, t_eeg.size))))
    elsewhere = np.abs(diffs - diffs[best]) > 2 * half
    if counts[best] >= need and elsewhere.any() and counts[elsewhere].max() >= counts[best]:
        second = float(diffs[elsewhere][np.argmax(counts[elsewhere])])
        raise AlignmentError(
            f"events: expected one offset at which most events agree, got {counts[best]} at both "
            f"{diffs[best]:.3f} s and {second:.3f} s (events at a fixed interval leave the offset ambiguous)"
        )
    offset, scale = float(np.median(diffs[best : best + counts[best]])), 1.0
    window, previous = half, None
    inl = np.zeros(0, bool)
    for _ in range(20):  # re-match around the current line until the inlier set is stable
        i_sim, i_eeg = _nearest_one_to_one(t_sim * scale + offset, t_eeg, window)
        if i_sim.size < MIN_MATCHES:
            inl = np.zeros(i_sim.size, bool)
            break
        s, e = t_sim[i_sim], t_eeg[i_eeg]
        offset, scale, inl, thr = _trimmed_line(s, e, floor_s, k)
        current = (i_sim[inl].tobytes(), i_eeg[inl].tobytes())
        if current == previous:
            break
        previous = current
        window = max(2 * thr, 2 * floor_s)
    n_ok = int(min(i_sim.size, inl.sum()))
    if n_ok < need:
        raise AlignmentError(
            f"events: expected at least {need} consistent pairs ({min_fraction:.0%} of the smaller train), "
            f"got {n_ok} of {t_sim.size} simulator and {t_eeg.size} EEG events"
        )
    # outliers: events that pair up within the first matching window of the final line but were trimmed
    n_near = _nearest_one_to_one(t_sim * scale + offset, t_eeg, half)[0].size
    return (s[inl], e[inl]), max(n_near - n_ok, 0)


def _trimmed_line(s: np.ndarray, e: np.ndarray, floor_s: float, k: float):
    """Robust ``e ≈ offset + scale · s``: Theil–Sen start, then least squares on the pairs within
    ``max(k · robust SD, floor_s)``, repeated until the inlier set is stable.

    Returns (offset, scale, inlier mask, threshold in s).
    """
    from scipy.stats import theilslopes

    slope, icpt, *_ = theilslopes(e - s, s)
    offset, scale = float(icpt), 1.0 + float(slope)
    r = e - (s * scale + offset)
    thr = max(k * _robust_sd(r), floor_s)
    inl = np.abs(r) <= thr
    for _ in range(20):
        if inl.sum() < MIN_MATCHES:
            break
        offset, scale = _line(s[inl], e[inl])
        r = e - (s * scale + offset)
        thr = max(k * _robust_sd(r[inl]), floor_s)
        new = np.abs(r) <= thr
        if np.array_equal(new, inl):
            break
        inl = new
    return offset, scale, inl, thr


def frame_clock(frames: pd.DataFrame, max_jitter_ms: float = REGULAR_FRAME_JITTER_MS) -> tuple[np.ndarray, float]:
    """Frame times for the fit: the logged ``t_sim``, or a regular frame clock fitted to it.

    Simulators that step at a fixed period (e.g. CARLA's synchronous mode) sample the pedal and raise the trigger
    at regular instants; the logged timestamps then scatter around ``a + b · frame`` by the logger's jitter. When
    that scatter is small (RMS at most `max_jitter_ms`, outlying stamps trimmed) the fitted clock replaces the
    stamps, which removes the jitter from every timing the alignment uses; a log with irregular frame pacing
    keeps its own stamps.

    Parameters
    ----------
    frames : DataFrame
        ``frame`` (int) and ``t_sim`` (s).
    max_jitter_ms : float
        Largest RMS scatter (ms) that still counts as a regular frame clock.

    Returns
    -------
    t_sim : ndarray, shape (n_frames,)
        Frame times in s on the simulator clock, in the order of `frames`.
    jitter_ms : float
        RMS scatter of the logged stamps around the regular clock, ms (NaN when the log is not regular).
    """
    t = frames["t_sim"].to_numpy(dtype=float)
    k = frames["frame"].to_numpy(dtype=float)
    if t.size < 10:
        return t, float("nan")
    inl = np.ones(t.size, bool)
    for _ in range(5):
        kc = k[inl] - k[inl].mean()
        period = float(kc @ (t[inl] - t[inl].mean()) / (kc @ kc))
        t0 = float(t[inl].mean() - period * k[inl].mean())
        r = t - (t0 + period * k)
        new = np.abs(r) <= max(OUTLIER_K * _robust_sd(r[inl]), 1e-6)
        if np.array_equal(new, inl):
            break
        inl = new
    jitter = float(np.sqrt(np.mean(r[inl] ** 2))) * 1e3
    if inl.mean() < 0.99 or jitter > max_jitter_ms:
        return t, float("nan")
    return t0 + period * k, jitter


# ------------------------------------------------------------------------------------------------- trigger fit
def _nearest_one_to_one(pred: np.ndarray, target: np.ndarray, window: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices pairing each predicted time with its nearest target within ±window, one to one (closest wins)."""
    pos = np.clip(np.searchsorted(target, pred), 1, max(target.size - 1, 1))
    left = np.clip(pos - 1, 0, target.size - 1)
    right = np.clip(pos, 0, target.size - 1)
    j = np.where(np.abs(target[left] - pred) <= np.abs(target[right] - pred), left, right)
    d = np.abs(target[j] - pred)
    ok = d <= window
    i = np.flatnonzero(ok)
    j, d = j[ok], d[ok]
    order = np.lexsort((d, j))  # per target, the closest prediction first
    first = np.ones(order.size, bool)
    first[1:] = j[order][1:] != j[order][:-1]
    keep = np.sort(order[first])
    return i[keep], j[keep]


def _line(s: np.ndarray, e: np.ndarray, w: np.ndarray | None = None) -> tuple[float, float]:
    """Weighted least-squares ``e ≈ offset + scale · s``; returns (offset, scale)."""
    w = np.ones_like(s) if w is None else w
    sc = np.average(s, weights=w)
    ds = s - sc
    de = (e - s) - np.average(e - s, weights=w)  # centred too: e − s may be large (an offset of hours)
    denom = np.sum(w * ds * ds)
    slope_excess = np.sum(w * ds * de) / denom if denom > 0 else 0.0
    scale = 1.0 + slope_excess  # regress e − s on s: keeps precision when scale ≈ 1
    offset = np.average(e - s * scale, weights=w)
    return float(offset), float(scale)


def _robust_sd(r: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(r - np.median(r)))) if r.size else 0.0


# ------------------------------------------------------------------------------------------------------ pedal
def _pedal_traces(recording, frames: pd.DataFrame, t: np.ndarray):
    """(t_sim, brake_log, brake_eeg) when both sides hold a moving pedal, else None."""
    if "brake" not in frames.columns:
        return None
    eeg = recording.aux("brake")
    if eeg is None:
        return None
    b = frames["brake"].to_numpy(dtype=float)
    ok = np.isfinite(t) & np.isfinite(b)
    t, b = t[ok], b[ok]
    eeg = np.asarray(eeg, dtype=float)
    # a gap (NaN) in the EEG pedal leaves out the presses it touches, not the pedal (see _pedal_pairs)
    finite = np.isfinite(eeg)
    if t.size < 10 or np.ptp(b) < 0.1 or not finite.any() or np.ptp(eeg[finite]) <= 0:
        return None
    return t, b, eeg


def _pedal_coarse(t_sim: np.ndarray, b_log: np.ndarray, b_eeg: np.ndarray, sfreq: float):
    """Offset (drift 0) maximising the cross-correlation of the two pedal traces, to one EEG sample."""
    from scipy import signal

    grid = t_sim[0] + np.arange(int((t_sim[-1] - t_sim[0]) * sfreq) + 1) / sfreq
    x = np.interp(grid, t_sim, b_log)
    finite = np.isfinite(b_eeg)
    y = np.where(finite, (b_eeg - np.median(b_eeg[finite])) / np.ptp(b_eeg[finite]), 0.0)  # gaps: no evidence
    x = x - np.median(x)
    corr = signal.correlate(y, x, mode="full", method="fft")
    lags = signal.correlation_lags(y.size, x.size, mode="full")
    k = int(np.argmax(corr))
    if corr[k] <= 0:
        return None
    return float(lags[k] / sfreq - t_sim[0]), 1.0


def _press_segments(t: np.ndarray, b: np.ndarray, pad_s: float = 0.5) -> list[tuple[int, int]]:
    """Index ranges [lo, hi) of the frames around each press (pedal above :data:`PRESS_LEVEL`), merged."""
    active = b > PRESS_LEVEL
    edges = np.diff(active.astype(np.int8), prepend=np.int8(0), append=np.int8(0))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    segs: list[list[int]] = []
    for a, z in zip(starts, stops):
        lo = int(np.searchsorted(t, t[a] - pad_s))
        hi = int(np.searchsorted(t, t[z - 1] + pad_s, side="right"))
        if segs and lo <= segs[-1][1]:
            segs[-1][1] = hi
        else:
            segs.append([lo, hi])
    return [(lo, hi) for lo, hi in segs]


def _pedal_pairs(t_sim, b_log, b_eeg, sfreq, coarse, n_eeg_samples, k: float = OUTLIER_K, rounds: int = 1):
    """One (t_sim, t_eeg, sd) triple per press from the local shift of the logged pedal onto the EEG pedal.

    Each press is searched within ±:data:`PRESS_SEARCH_S` of the `coarse` line. A zero-drift start (the pedal
    alone) is that good only near the middle of a long drifting recording (drift · length / 2 off at its ends),
    and there presses land on the edge of the search range; the search is then repeated (`rounds` searches in all
    at most), each around the line fitted to the presses the last one kept, while that number grows.

    Returns ``((s, e, sd), n_outliers)`` with the presses kept after robust trimming, or ``(None, n)`` when fewer
    than :data:`MIN_MATCHES` presses fit.
    """
    from scipy.signal import savgol_filter

    # Sensor noise on the EEG pedal makes the misfit rough on the scale of one sample, and its minimum jumps
    # between samples; a zero-phase cubic Savitzky-Golay fit (~50 ms) removes the noise without moving or
    # reshaping the ramps (a cubic follows a 100 ms ramp closely).
    width = max(5, int(0.05 * sfreq) | 1)
    gap = ~np.isfinite(b_eeg)
    smooth = savgol_filter(np.where(gap, 0.0, b_eeg), width, 3)
    if gap.any():  # samples the smoother reached from a gap are unknown: presses over them are left out
        smooth[_smoother_reach(gap, width)] = np.nan
    line, best = coarse, None
    for _ in range(rounds):
        rows, n_presses, n_edge = _press_shifts(t_sim, b_log, smooth, sfreq, line, n_eeg_samples)
        if len(rows) < MIN_MATCHES:
            break
        s, e, sd = (np.asarray(c) for c in zip(*rows))
        inl, line = _trim_presses(s, e, sd, k)
        if best is not None and inl.sum() <= best[1].sum():
            break
        best = ((s, e, sd), inl, n_presses)
        if not n_edge:
            break
    if best is None:
        return None, 0
    (s, e, sd), inl, n_presses = best
    if inl.sum() < max(MIN_MATCHES, MIN_MATCHED_FRACTION * n_presses):
        return None, int(s.size)
    return (s[inl], e[inl], sd[inl]), int((~inl).sum())


def _smoother_reach(gap: np.ndarray, width: int) -> np.ndarray:
    """The samples whose value a `width`-sample Savitzky-Golay fit (scipy's default ``mode="interp"``) takes in
    part from the samples `gap`: those within half a window of one, and the whole first (last) half window when
    one lies in the first (last) window, to which the edge polynomial is fitted."""
    half = width // 2
    reach = np.convolve(gap, np.ones(width), "same") > 0
    if gap[:width].any():
        reach[:half] = True
    if gap[-width:].any():
        reach[-half:] = True
    return reach


def _press_shifts(t_sim, b_log, smooth, sfreq, line, n_eeg_samples):
    """The per-press search of :func:`_pedal_pairs` around ``line = (offset, scale)`` on the smoothed EEG pedal.

    Returns ``(rows, n_presses, n_edge)``: one ``(t_sim, t_eeg, sd)`` per press that fits, how many presses the
    EEG covers (those outside it are no evidence either way), and how many of those had their best shift on the
    edge of the search range.
    """
    from scipy.interpolate import CubicSpline
    from scipy.optimize import minimize_scalar

    offset, scale = line
    steps = np.arange(-PRESS_SEARCH_S, PRESS_SEARCH_S + 1e-12, 1.0 / sfreq)
    rows = []
    n_presses = n_edge = 0
    for lo, hi in _press_segments(t_sim, b_log):
        ts, bs = t_sim[lo:hi], b_log[lo:hi]
        if hi - lo < 6 or np.ptp(bs) < 0.1:
            continue
        te = ts * scale + offset
        a = int(np.floor((te[0] - PRESS_SEARCH_S) * sfreq)) - 3
        z = int(np.ceil((te[-1] + PRESS_SEARCH_S) * sfreq)) + 4
        if a < 0 or z > n_eeg_samples or not np.isfinite(smooth[a:z]).all():  # outside the EEG or over a gap
            continue
        n_presses += 1
        spline = CubicSpline(np.arange(a, z) / sfreq, smooth[a:z])
        # search on the EEG sample grid, then the sub-sample minimum of the gain/offset-free misfit
        sse = _misfit(spline(te[None, :] + steps[:, None]), bs)[0]
        j = int(np.argmin(sse))
        if j in (0, steps.size - 1):  # the press lies beyond the search range (or matches nothing in it)
            n_edge += 1
            continue
        res = minimize_scalar(
            lambda d: float(_misfit(spline(te + d), bs)[0]),
            bounds=(steps[j - 1], steps[j + 1]),
            method="bounded",
            options={"xatol": 1e-7},
        )
        d = float(res.x)
        sse_d, gain = _misfit(spline(te + d), bs)
        sse_d, gain = float(sse_d), float(gain)
        slope = gain * spline(te + d, 1)  # slope of the fitted EEG pedal at each frame, pedal units / s
        info = float(np.sum(slope**2))
        if info <= 0 or gain <= 0:
            continue
        sd_amp2 = sse_d / max(hi - lo - 3, 1)
        if np.sqrt(sd_amp2) > 0.1 * np.ptp(bs):  # the two traces do not show the same press
            continue
        w = slope**2
        tc = float(np.sum(w * ts) / np.sum(w))
        rows.append((tc, tc * scale + offset + d, np.sqrt(sd_amp2 / info)))
    return rows, n_presses, n_edge


def _trim_presses(s, e, sd, k):
    """Robust weighted line through the press pairs; returns (inlier mask, (offset, scale) of the last fit)."""
    inl = np.ones(s.size, bool)
    for _ in range(10):
        off, sc = _line(s[inl], e[inl], 1 / sd[inl] ** 2)
        z = (e - (s * sc + off)) / sd
        new = np.abs(z) <= max(k * _robust_sd(z[inl]), k)
        if np.array_equal(new, inl) or new.sum() < MIN_MATCHES:
            break
        inl = new
    return inl, (off, sc)


def _misfit(model: np.ndarray, data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residual sum of squares of ``data ≈ a + g · model`` and the gain g, over the last axis.

    Parameters
    ----------
    model : ndarray, shape (..., n)
        Candidate traces.
    data : ndarray, shape (n,)

    Returns
    -------
    sse, gain : ndarray, shape (...)
    """
    mc = model - model.mean(axis=-1, keepdims=True)
    dc = data - data.mean()
    denom = np.einsum("...i,...i->...", mc, mc)
    g = np.where(denom > 0, (mc @ dc) / np.where(denom > 0, denom, 1.0), 0.0)
    r = dc - g[..., None] * mc
    return np.einsum("...i,...i->...", r, r), g


# ---------------------------------------------------------------------------------------------- combination
def _combine(trig, ped, floor_s: float):
    """Weighted least squares of all pairs: ``e = offset + scale·s (+ lag for pedal pairs)``.

    Trigger pairs get the variance of their own residuals (at least the EEG marker quantisation `floor_s`²);
    pedal pairs their per-press standard errors, rescaled by the pedal group's reduced chi².

    Returns (offset, scale, lag, residuals) with residuals in s for every pair kept (triggers first).
    """
    if ped is None:
        s, e = trig
        off, sc = _line(s, e)
        return off, sc, 0.0, e - (s * sc + off)
    ps, pe, psd = ped
    if trig is None:
        off, sc = _line(ps, pe, 1 / psd**2)
        return off, sc, 0.0, pe - (ps * sc + off)
    ts, te = trig
    off, sc = _line(ts, te)
    var_t = max(float(np.mean((te - (ts * sc + off)) ** 2)), floor_s**2)
    chi = 1.0
    for _ in range(5):  # variance components: re-estimate each group's scale from its residuals
        s = np.concatenate([ts, ps])
        e = np.concatenate([te, pe])
        is_ped = np.r_[np.zeros(ts.size), np.ones(ps.size)]
        w = np.r_[np.full(ts.size, 1 / var_t), 1 / (chi * psd**2)]
        t0 = np.average(s, weights=w)
        A = np.column_stack([np.ones_like(s), s - t0, is_ped])
        Aw = A * w[:, None]
        beta = np.linalg.solve(A.T @ Aw, Aw.T @ (e - s))
        r = (e - s) - A @ beta
        var_t = max(float(np.mean(r[: ts.size] ** 2)) * ts.size / max(ts.size - 1, 1), floor_s**2)
        chi = max(float(np.mean((r[ts.size :] / psd) ** 2)), 1e-6)
    cov = np.linalg.inv(A.T @ Aw)
    # Marker quantisation does not average out: frames and EEG samples are often commensurate (20 Hz vs 200 Hz),
    # so every trigger lands at the same sample phase and the trigger offset keeps a ±half-sample error.
    if abs(beta[2]) <= LAG_Z * np.sqrt(cov[2, 2] + floor_s**2):  # no significant pedal lag: pool both sources
        w = np.r_[np.full(ts.size, 1 / var_t), 1 / (chi * psd**2)]
        off, sc = _line(s, e, w)
        return off, sc, 0.0, e - (s * sc + off)
    scale = 1.0 + beta[1]
    offset = beta[0] - beta[1] * t0
    return float(offset), float(scale), float(beta[2]), r
