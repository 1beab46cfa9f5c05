"""Raw EEG windows: what to cut (:class:`WindowSpec`), the result (:class:`WindowSet`), and the cutters.

A window is the last ``context_s + window_s`` seconds of raw EEG ending at its *scored instant* ``t`` (seconds on
the EEG clock, the time of the window's last sample). The context lets each model's causal filter warm up; the
model classifies the last ``window_s``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from .detection import step_samples
from .events import MEDIAN_RT_S, LabelDefinition, check_label_definition, normal_instants, trials
from .recording import Recording
from .validation import ConfigError, ValidationError, check_input_names, check_names, check_positive, is_real_number

ANCHORS = ("stimulus", "pedal", "sliding")


@dataclass(frozen=True)
class WindowSpec:
    """Where windows are cut and how long they are.

    The defaults are the training windows of the shipped pipelines: 0.6 s classified after 0.4 s of filter
    context (1 s of raw EEG, 200 samples at 200 Hz), scored every 50 ms from 0.45 s after the lead vehicle
    braked up to 0.55 s, but never later than ``labels.movement_margin_s`` (50 ms) before the driver's leg
    moves (EMG onset): a target is intention, not movement, and a detector trained on them fires ahead of the
    pedal (median press 0.665 s after the stimulus, Haufe et al. 2011). Earlier instants carry little of the
    P300 yet: on the default simulated cohort (first 8 drivers, ``lda-haufe``, inner GroupKFold over drivers)
    targets from 0.30 s gave an AUC of 0.56, from 0.40 s 0.62, from 0.45 s 0.68.

    Attributes
    ----------
    window_s : float
        Classified part in seconds.
    context_s : float
        Raw EEG before the classified part, in seconds, for filter warm-up and baseline.
    anchor : {"stimulus", "pedal", "sliding"}
        ``stimulus``: scored instants at ``offsets_s`` after each stimulus (for voluntary braking, after the
        press minus the subject's median reaction time); ``pedal``: at ``offsets_s`` relative to each pedal
        press (for ``lead_slow`` without a press, the stimulus plus the median reaction time); ``sliding``:
        every ``step_s`` over the whole recording.
    offsets_s : tuple of float
        Scored instants relative to the anchor, seconds (several give several windows per trial). Target
        instants later than the movement onset minus ``labels.movement_margin_s`` are not cut (a trial whose
        movement comes before every offset gives no target window).
    step_s : float
        Spacing of sliding windows, seconds.
    labels : LabelDefinition
        Target / non-target definitions (Haufe 2011 by default).
    """

    window_s: float = 0.6
    context_s: float = 0.4
    anchor: str = "stimulus"
    offsets_s: tuple[float, ...] = (0.45, 0.50, 0.55)
    step_s: float = 0.05
    labels: LabelDefinition = field(default_factory=LabelDefinition)

    def __post_init__(self):
        check_positive(self.window_s, "window_s")
        if not is_real_number(self.context_s) or not 0 <= self.context_s < np.inf:
            raise ConfigError(f"context_s: expected a finite number >= 0, got {self.context_s!r}")
        if self.anchor not in ANCHORS:
            raise ConfigError(f"anchor: expected one of {', '.join(ANCHORS)}, got {self.anchor!r}")
        offsets = self.offsets_s
        if not isinstance(offsets, (tuple, list, np.ndarray)) or not all(is_real_number(o) and np.isfinite(o)
                                                                         for o in offsets):
            raise ConfigError(f"offsets_s: expected a list of finite numbers (s), got {offsets!r}")
        if self.anchor != "sliding" and not len(offsets):
            raise ConfigError("offsets_s: expected at least one offset for anchored windows")
        if self.anchor == "stimulus" and min(offsets, default=0.0) < 0:  # before the stimulus: nothing to see yet
            raise ConfigError(f"offsets_s: expected offsets >= 0 s after the stimulus, got {list(offsets)!r}")
        if len({float(o) for o in offsets}) < len(offsets):  # each would cut the same window again, a trial twice
            raise ConfigError(f"offsets_s: expected each offset once, got {[float(o) for o in offsets]!r}")
        check_positive(self.step_s, "step_s")
        check_label_definition(self.labels, error=ConfigError)
        object.__setattr__(self, "offsets_s", tuple(float(o) for o in offsets))

    @property
    def length_s(self) -> float:
        """Raw window length in seconds (context plus classified part)."""
        return self.context_s + self.window_s

    def n_times(self, sfreq: float) -> int:
        """Raw window length in samples at `sfreq` Hz (a positive number, else :class:`ValidationError`)."""
        return int(round(self.length_s * check_positive(sfreq, "sfreq")))  # NaN was int()'s raw ValueError

    def sliding(self, step_s: float | None = None) -> WindowSpec:
        """The same windows cut every `step_s` (default :attr:`step_s`) over whole recordings."""
        return replace(self, anchor="sliding", step_s=self.step_s if step_s is None else step_s)

    def to_dict(self) -> dict:
        """JSON-ready form (stored in model cards)."""
        return {
            "window_s": self.window_s,
            "context_s": self.context_s,
            "anchor": self.anchor,
            "offsets_s": list(self.offsets_s),
            "step_s": self.step_s,
            "labels": self.labels.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> WindowSpec:
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        known = {"window_s", "context_s", "anchor", "offsets_s", "step_s", "labels"}
        if not isinstance(d, dict):
            raise ConfigError(f"window spec: expected a mapping of window settings, got {type(d).__name__}")
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"window spec: unknown keys {sorted(unknown)}; expected a subset of {sorted(known)}")
        kwargs = dict(d)
        if isinstance(kwargs.get("offsets_s"), list):  # JSON's form; anything else is refused as it is given
            kwargs["offsets_s"] = tuple(kwargs["offsets_s"])
        if "labels" in kwargs:
            kwargs["labels"] = LabelDefinition.from_dict(kwargs["labels"])
        return cls(**kwargs)


@dataclass
class WindowSet:
    """Raw windows with labels.

    Attributes
    ----------
    X : ndarray, shape (n_windows, n_channels, n_times), float32
        Raw EEG in volts including the filter context; the last sample is the scored instant.
    y : ndarray of int, shape (n_windows,)
        1 = brake intention (target), 0 = not.
    t : ndarray of float, shape (n_windows,)
        Scored instant (window end) in seconds on the EEG clock of its recording.
    subject, session : ndarray of str, shape (n_windows,)
        Origin of each window (session ``""`` when the recording has none).
    ch_names : list of str
        EEG channels of `X`, its first rows.
    sfreq : float
        Sampling rate of `X` in Hz.
    spec : WindowSpec
        How the windows were cut.
    simulated : bool
        True when every window comes from simulated recordings.
    aux_ch_names : list of str
        Aux channels (e.g. ``EMG``) of `X`, its last rows after the EEG; empty for EEG-only windows.
    """

    X: np.ndarray
    y: np.ndarray
    t: np.ndarray
    subject: np.ndarray
    session: np.ndarray
    ch_names: list[str]
    sfreq: float
    spec: WindowSpec
    simulated: bool = False
    aux_ch_names: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.y.shape[0])

    @property
    def subjects(self) -> list[str]:
        """Distinct subjects in order of first appearance."""
        return list(dict.fromkeys(self.subject.tolist()))

    def subset(self, mask: np.ndarray) -> WindowSet:
        """Windows selected by a boolean mask or an index array (X is a view where NumPy allows).

        Parameters
        ----------
        mask : ndarray of bool, shape (n_windows,), or ndarray of int, shape (n_selected,)
            Which windows, or their indices (negative ones count from the end); a slice also selects.

        Raises
        ------
        ValidationError
            A mask of another length, indices out of range, or anything else (a scalar index selected the samples
            of one window as if they were windows).
        """
        if not isinstance(mask, slice):
            mask = np.asarray(mask)
            if mask.ndim == 1 and mask.size == 0 and mask.dtype != bool:  # `[]` is float64 to numpy: no window
                mask = mask.astype(np.intp)
            n = len(self)
            if mask.ndim != 1 or not (mask.dtype == bool and mask.size == n or mask.dtype.kind in "iu"):
                raise ValidationError(f"mask: expected a boolean mask of {n} windows or a 1-D array of window "
                                      f"indices, got {mask.dtype} of shape {mask.shape}")
            if mask.dtype.kind in "iu" and mask.size and not (-n <= mask.min() and mask.max() < n):
                raise ValidationError(f"mask: expected window indices from {-n} to {n - 1}, got "
                                      f"{mask.min()}..{mask.max()}")
        return replace(
            self, X=self.X[mask], y=self.y[mask], t=self.t[mask], subject=self.subject[mask],
            session=self.session[mask],
        )

    @property
    def input_ch_names(self) -> list[str]:
        """The rows of `X`: :attr:`ch_names` then :attr:`aux_ch_names`."""
        return [*self.ch_names, *self.aux_ch_names]

    def select(self, ch_names: Sequence[str], aux_ch_names: Sequence[str] = ()) -> WindowSet:
        """The same windows holding only the rows `ch_names` (EEG) and `aux_ch_names`, in that order.

        Raises
        ------
        ChannelError
            A requested channel the windows lack, named (``"windows: expected 1 channels, got 0: missing EMG"``).
        ValidationError
            Names that are no list of names (``"Cz"`` was read as the channels C and z).
        """
        from .channels import pick_indices

        ch_names, aux_ch_names = check_names(ch_names), check_names(aux_ch_names, "aux_ch_names")
        if list(ch_names) == self.ch_names and list(aux_ch_names) == self.aux_ch_names:
            return self
        eeg = pick_indices(self.ch_names, list(ch_names), what="windows") if len(ch_names) else []
        aux = pick_indices(self.aux_ch_names, list(aux_ch_names), what="windows") if len(aux_ch_names) else []
        rows = np.r_[np.asarray(eeg, np.intp), len(self.ch_names) + np.asarray(aux, np.intp)].astype(np.intp)
        return replace(self, X=self.X[:, rows], ch_names=list(ch_names), aux_ch_names=list(aux_ch_names))

    def class_counts(self) -> dict[int, int]:
        """Windows per class, e.g. ``{0: 812, 1: 96}``."""
        values, counts = np.unique(self.y, return_counts=True)
        return {int(v): int(c) for v, c in zip(values, counts)}

    @staticmethod
    def concatenate(sets: Iterable[WindowSet]) -> WindowSet:
        """Join window sets cut with the same spec, channels and rate; `sets` that are no list of
        :class:`WindowSet` raise :class:`ValidationError` (one set was a TypeError, a number in the list an
        AttributeError)."""
        if isinstance(sets, WindowSet) or not isinstance(sets, Iterable):
            raise ValidationError(f"window sets: expected a list of WindowSet, got {type(sets).__name__}")
        sets = list(sets)
        if not sets:
            raise ValidationError("window sets: expected at least one, got none")
        for i, s in enumerate(sets):
            if not isinstance(s, WindowSet):
                raise ValidationError(f"window sets[{i}]: expected a WindowSet (bci_brake.extract_windows), got "
                                      f"{type(s).__name__}")
        first = sets[0]
        for s in sets[1:]:
            if (s.ch_names != first.ch_names or s.aux_ch_names != first.aux_ch_names or s.sfreq != first.sfreq
                    or s.spec != first.spec):
                raise ValidationError("window sets: expected equal ch_names, aux_ch_names, sfreq and spec to "
                                      "concatenate")
        return WindowSet(
            X=np.concatenate([s.X for s in sets]),
            y=np.concatenate([s.y for s in sets]),
            t=np.concatenate([s.t for s in sets]),
            subject=np.concatenate([s.subject for s in sets]),
            session=np.concatenate([s.session for s in sets]),
            ch_names=list(first.ch_names),
            sfreq=first.sfreq,
            spec=first.spec,
            simulated=all(s.simulated for s in sets),
            aux_ch_names=list(first.aux_ch_names),
        )


def scored_instants(rec: Recording, spec: WindowSpec) -> tuple[np.ndarray, np.ndarray]:
    """Scored instants (s) and labels of one recording under `spec`, before bounds are checked.

    Returns
    -------
    t : ndarray, shape (n,)
        Seconds on the recording's EEG clock.
    y : ndarray of int, shape (n,)
        1 target, 0 non-target.
    """
    labels = spec.labels
    tr = trials(rec.events, labels)
    if spec.anchor == "sliding":
        step = step_samples(spec.step_s, rec.sfreq)
        t = np.arange(spec.n_times(rec.sfreq) - 1, rec.raw.n_times, step) / rec.sfreq
        return t, intention_mask(tr, t)
    # a finer grid cut each window several times (memory ran out); 1/sfreq itself may round to just below 1
    if labels.normal_step_s * rec.sfreq < 1 - 1e-9:
        raise ValidationError(f"normal_step_s: expected at least one sample ({1 / rec.sfreq:g} s at {rec.sfreq:g} "
                              f"Hz), got {labels.normal_step_s:g}")
    if not (tr["y"] == 1).any():
        also = " or self-paced brakes" if labels.intention == "any" else ""
        raise ValidationError(
            f"{rec.key}: expected emergency brakings (lead_brake followed by a pedal press "
            f"{labels.target_rt_s[0]:g}-{labels.target_rt_s[1]:g} s later){also}, got none"
        )
    targets = tr[tr["kind"] == "target"]  # none where intention="any" finds self-paced brakes only
    median_rt = float(np.median(targets["rt_s"])) if len(targets) else MEDIAN_RT_S
    offs = np.asarray(spec.offsets_s)
    t_parts, y_parts = [], []
    for row in tr[tr["y"] >= 0].itertuples():
        if spec.anchor == "stimulus":
            a = row.stim_s if not np.isnan(row.stim_s) else row.pedal_s - median_rt
        else:
            a = row.pedal_s if not np.isnan(row.pedal_s) else row.stim_s + median_rt
        t_row = a + offs
        if row.y == 1:  # intention, not movement: no target window reaches the movement onset (or the pedal)
            end = row.pedal_s if labels.target_end == "pedal" else row.move_s - labels.movement_margin_s
            # compared as the samples the windows will end on (events need not lie on the sample grid)
            t_row = t_row[_end_indices(t_row, rec.sfreq) <= np.floor(end * rec.sfreq + 1e-6)]
        t_parts.append(t_row)
        y_parts.append(np.full(t_row.size, row.y, dtype=np.int64))
    t_trials = np.concatenate(t_parts) if t_parts else np.empty(0)
    y_trials = np.concatenate(y_parts) if y_parts else np.empty(0, np.int64)
    t_normal = normal_instants(rec.events, rec.duration_s, labels, start_s=spec.length_s)
    t = np.concatenate([t_trials, t_normal])
    y = np.concatenate([y_trials, np.zeros(t_normal.size, dtype=np.int64)])
    order = np.argsort(t, kind="stable")
    return t[order], y[order]


def intention_intervals(tr: pd.DataFrame) -> np.ndarray:
    """``[start, end]`` seconds of every brake intention: an emergency's stimulus to its pedal press, and — for
    self-paced brakes that are targets (``intention="any"``) — the median emergency reaction time before the press.

    Parameters
    ----------
    tr : DataFrame
        :func:`bci_brake.events.trials` of the recording.

    Returns
    -------
    intervals : ndarray, shape (n_intentions, 2)
    """
    rows = tr[tr["y"] == 1]
    emergency = rows["kind"] == "target"
    rt = float(np.median(rows.loc[emergency, "rt_s"])) if emergency.any() else MEDIAN_RT_S
    start = np.where(emergency, rows["stim_s"], rows["pedal_s"] - rt)
    return np.c_[start, rows["pedal_s"].to_numpy(float)].reshape(-1, 2)


def intention_mask(tr: pd.DataFrame, t: np.ndarray) -> np.ndarray:
    """1 where an instant lies in a brake intention (:func:`intention_intervals`), else 0.

    This is the ground truth of brake intention for sliding windows (pseudo-online evaluation, frame labels).

    Parameters
    ----------
    tr : DataFrame
        :func:`bci_brake.events.trials` of the recording.
    t : ndarray, shape (n,)
        Instants in seconds.
    """
    y = np.zeros(np.shape(t), dtype=np.int64)
    for start, end in intention_intervals(tr):
        y[(t >= start) & (t <= end)] = 1
    return y


def _end_indices(t: np.ndarray, sfreq: float) -> np.ndarray:
    return np.round(np.asarray(t) * sfreq).astype(np.int64)


def recording_list(recordings) -> list[Recording]:
    """`recordings` (one :class:`~bci_brake.recording.Recording` or an iterable of them) as a non-empty list.

    Raises
    ------
    ValidationError
        Neither a Recording nor an iterable of them, or none at all.
    """
    listed = isinstance(recordings, Iterable) and not isinstance(recordings, str | bytes)
    recs = [recordings] if isinstance(recordings, Recording) else list(recordings) if listed else None
    if recs is None:
        raise ValidationError(f"recordings: expected a Recording or a list of them, got {type(recordings).__name__}")
    if not recs:
        raise ValidationError("recordings: expected at least one, got none")
    for i, r in enumerate(recs):
        if not isinstance(r, Recording):
            raise ValidationError(f"recordings[{i}]: expected a Recording, got {type(r).__name__}")
    return recs


def extract_windows(
    recordings: Recording | Sequence[Recording],
    spec: WindowSpec | None = None,
    ch_names: Sequence[str] | None = None,
    aux_ch_names: Sequence[str] = (),
) -> WindowSet:
    """Cut labelled raw windows from recordings.

    Parameters
    ----------
    recordings : Recording or sequence of Recording
        All at the same sampling rate. Bad EEG channels are interpolated (see
        :meth:`Recording.eeg_data`).
    spec : WindowSpec, optional
        Defaults to :class:`WindowSpec()`, the training windows of the shipped pipelines.
    ch_names : sequence of str, optional
        Channel order of the windows; default: the first recording's EEG channels. Recordings lacking some
        raise :class:`~bci_brake.validation.ChannelError` naming them.
    aux_ch_names : sequence of str
        Aux channels (e.g. ``["EMG"]``) appended after the EEG rows, raw volts; a recording lacking one raises
        :class:`~bci_brake.validation.ChannelError` naming it.

    Returns
    -------
    WindowSet
        Windows whose full raw extent lies inside their recording, float32.

    Raises
    ------
    ValidationError
        Recordings at different rates or too short, no target window, or a window holding NaN/Inf samples.
    """
    ws = WindowSet.concatenate(window_parts(recordings, spec, ch_names, aux_ch_names))
    check_targets(ws)
    return ws


def window_parts(
    recordings: Recording | Sequence[Recording],
    spec: WindowSpec | None = None,
    ch_names: Sequence[str] | None = None,
    aux_ch_names: Sequence[str] = (),
) -> list[WindowSet]:
    """The windows of :func:`extract_windows`, one WindowSet per recording.

    A part need not hold a target window: a recording whose emergencies all leave none (every leg moving within
    the first offset, say) still gives its normal driving. :func:`check_targets` asks for one of the whole set.

    Parameters
    ----------
    recordings, spec, ch_names, aux_ch_names
        As :func:`extract_windows`.

    Returns
    -------
    parts : list of WindowSet
        One per recording, in order.
    """
    spec = _checked_spec(spec)
    recs = recording_list(recordings)
    sfreq = recs[0].sfreq
    names = _checked_names(ch_names, aux_ch_names, recs[0])
    n_times = _checked_n_times(spec, sfreq)
    parts = []
    for rec in recs:
        if abs(rec.sfreq - sfreq) > 1e-6:
            raise ValidationError(f"{rec.key}: expected sfreq {sfreq:g} Hz like the first recording, got {rec.sfreq:g}")
        if rec.raw.n_times < n_times:  # in the samples a window is cut in, as sliding_windows compares
            raise ValidationError(
                f"{rec.key}: expected a recording of at least {spec.length_s:g} s (context_s + window_s), "
                f"got {rec.duration_s:.3g} s"
            )
        t, y = scored_instants(rec, spec)
        ends = _end_indices(t, sfreq)
        ok = (ends - n_times + 1 >= 0) & (ends < rec.raw.n_times)
        t, y, ends = ends[ok] / sfreq, y[ok], ends[ok]
        data = rec.channel_data(names, aux_ch_names).astype(np.float32)
        view = np.lib.stride_tricks.sliding_window_view(data, n_times, axis=1)  # (ch, n_starts, n_times)
        X = np.ascontiguousarray(view[:, ends - n_times + 1].transpose(1, 0, 2))
        _check_finite(X, rec, [*names, *aux_ch_names], ends, sfreq)
        parts.append(
            WindowSet(
                X=X, y=y, t=t, subject=np.full(y.size, rec.subject, dtype=object),
                session=np.full(y.size, rec.session or "", dtype=object), ch_names=names, sfreq=sfreq,
                spec=spec, simulated=rec.simulated, aux_ch_names=list(aux_ch_names),
            )
        )
    return parts


def check_targets(ws: WindowSet) -> None:
    """Refuse event-locked windows `ws` without a target window (a classifier needs both classes)."""
    if ws.spec.anchor != "sliding" and not (ws.y == 1).any():
        raise ValidationError("recordings: expected at least one target window, got none")


def _check_finite(X: np.ndarray, rec: Recording, names: Sequence[str], ends: np.ndarray, sfreq: float) -> None:
    """Refuse windows holding NaN/Inf samples, naming the first one's channel and time (s)."""
    if np.isfinite(X).all():
        return
    w, c, i = np.argwhere(~np.isfinite(X))[0]
    t = (ends[w] - X.shape[2] + 1 + i) / sfreq
    raise ValidationError(f"{rec.key}: expected finite EEG samples, got NaN/Inf in {names[c]} at {t:.3f} s")


def sliding_windows(rec: Recording, spec: WindowSpec, ch_names: Sequence[str] | None = None,
                    step_s: float | None = None, aux_ch_names: Sequence[str] = ()
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sliding raw windows over one whole recording as a zero-copy strided view.

    Parameters
    ----------
    rec : Recording
    spec : WindowSpec
        Window and context length (its anchor is ignored).
    ch_names : sequence of str, optional
        Channel order; default the recording's EEG channels.
    step_s : float, optional
        Spacing in seconds (default ``spec.step_s``).
    aux_ch_names : sequence of str
        Aux channels appended after the EEG rows (:meth:`Recording.channel_data`).

    Returns
    -------
    X : ndarray, shape (n_windows, n_channels, n_times)
        A read-only view into the recording's data (float64 volts), no copy.
    t : ndarray, shape (n_windows,)
        Scored instants in seconds.
    y : ndarray of int, shape (n_windows,)
        Brake-intention ground truth (:func:`intention_mask`).
    """
    if not isinstance(rec, Recording):
        raise ValidationError(f"rec: expected a Recording, got {type(rec).__name__}")
    sl = _checked_spec(spec).sliding(step_s)
    names = _checked_names(ch_names, aux_ch_names, rec)
    n_times = _checked_n_times(sl, rec.sfreq)
    if rec.raw.n_times < n_times:  # in the samples a window is cut in
        raise ValidationError(f"{rec.key}: expected a recording of at least {sl.length_s:g} s (context_s + "
                              f"window_s), got {rec.duration_s:.3g} s")
    t, y = scored_instants(rec, sl)
    step = step_samples(sl.step_s, rec.sfreq)
    data = rec.channel_data(names, aux_ch_names)
    view = np.lib.stride_tricks.sliding_window_view(data, n_times, axis=1).transpose(1, 0, 2)
    return view[::step], t, y


def _checked_spec(spec) -> WindowSpec:
    if spec is None:
        return WindowSpec()
    if not isinstance(spec, WindowSpec):
        raise ValidationError(f"spec: expected a WindowSpec, got {type(spec).__name__}")
    return spec


def _checked_names(ch_names, aux_ch_names, rec: Recording) -> list[str]:
    """The EEG rows asked for (default the recording's EEG); none is allowed beside aux rows (an EMG-only model),
    not alone: the windows would hold no channel."""
    if ch_names is None:
        check_names(aux_ch_names, "aux_ch_names")
        return list(rec.eeg_names)
    return check_input_names(ch_names, aux_ch_names)[0]


def _checked_n_times(spec: WindowSpec, sfreq: float) -> int:
    n_times = spec.n_times(sfreq)
    if n_times < 2:  # a window of one sample or none has no time course to filter or classify
        raise ValidationError(f"window_s + context_s: expected at least 2 samples at {sfreq:g} Hz, got "
                              f"{spec.length_s:g} s ({n_times} samples)")
    return n_times
