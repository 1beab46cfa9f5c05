"""The :class:`Recording` every reader returns and every later stage consumes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .channels import AUX_TYPES, EEG_60
from .threads import fixed_blas
from .validation import ChannelError, ValidationError, check_names, shown

#: Columns of :attr:`Recording.events`; readers may add more (e.g. ``rt_s``).
EVENT_COLUMNS = ("onset", "duration", "trial_type")
#: Trial types the product understands (BIDS ``events.tsv`` ``trial_type``).
TRIAL_TYPES = ("lead_brake", "lead_slow", "brake_onset", "emg_onset", "voluntary_brake")
#: Columns of a simulator frame log (:attr:`Recording.frames`), on the simulator clock.
FRAME_COLUMNS = ("frame", "t_sim", "brake", "throttle", "steer", "speed", "lead_brake_light", "trigger")


@dataclass
class Recording:
    """One continuous EEG recording with its events and (optionally) its simulator frame log.

    Attributes
    ----------
    raw : mne.io.BaseRaw
        EEG channels (type ``eeg``, volts, canonical names) plus aux channels: ``vEOG``/``hEOG`` (eog),
        ``EMG`` (emg), ``brake``/``gas``/``lead_brake`` (misc, pedal positions in [0, 1]).
    events : pandas.DataFrame
        One row per event: ``onset`` (s from the first sample, EEG clock), ``duration`` (s), ``trial_type``
        (one of :data:`TRIAL_TYPES`), in onset order.
    frames : pandas.DataFrame or None
        Simulator frame log with :data:`FRAME_COLUMNS`, ``t_sim`` on the simulator's own clock.
    subject, session, run : str or None
        Identifiers (BIDS entities without prefixes, e.g. ``"01"``).
    source : str
        Where the recording came from (path), for reports and error messages.
    simulated : bool
        True for data produced by :func:`bci_brake.simulate`; reports label such numbers as simulated.
    """

    raw: object
    events: pd.DataFrame
    frames: pd.DataFrame | None = None
    subject: str = "01"
    session: str | None = None
    run: str | None = None
    source: str = ""
    simulated: bool = False
    meta: dict = field(default_factory=dict)

    @property
    def sfreq(self) -> float:
        """Sampling rate of :attr:`raw` in Hz."""
        return float(self.raw.info["sfreq"])

    @property
    def eeg_names(self) -> list[str]:
        """EEG channel names in the order of :data:`~bci_brake.channels.EEG_60` where they belong to it."""
        picks = [self.raw.ch_names[i] for i in _eeg_picks(self.raw)]
        order = {n: i for i, n in enumerate(EEG_60)}
        return sorted(picks, key=lambda n: order.get(n, len(order)))

    @property
    def duration_s(self) -> float:
        """Length of the recording in seconds."""
        return self.raw.n_times / self.sfreq

    @property
    def key(self) -> str:
        """A readable identifier: ``sub-01_ses-1_run-1`` (absent entities omitted)."""
        parts = [f"sub-{self.subject}"]
        if self.session:
            parts.append(f"ses-{self.session}")
        if self.run:
            parts.append(f"run-{self.run}")
        return "_".join(parts)

    @fixed_blas()  # the interpolation is a large matrix product
    def eeg_data(self, ch_names=None, interpolate_bads: bool = True) -> np.ndarray:
        """EEG samples in volts, shape (n_channels, n_times), channels in `ch_names` order (default
        :attr:`eeg_names`).

        Channels marked bad (``raw.info["bads"]``, e.g. from BIDS ``channels.tsv``) are replaced by spherical-
        spline interpolation from all good EEG channels when positions are known, so a flat or noisy electrode
        does not spoil the common-average reference and its values do not depend on the other channels asked for.
        EEG channels without a position (off the 10-05 cap) do not feed the interpolation.

        Raises
        ------
        ChannelError
            A channel asked for is missing or is no EEG channel of the recording (:attr:`eeg_names`; ``EMG``, say,
            whose rows would enter a common-average reference), or is marked bad and has no position to interpolate
            it at, or no good EEG channel with a position is left to interpolate from.
        ValidationError
            `ch_names` is no list of names (:func:`~bci_brake.validation.check_names`) or an empty one.
        """
        from .channels import pick_indices

        raw = self.raw
        names = self.eeg_names if ch_names is None else check_names(ch_names)  # "Cz" was the channels C and z
        present = self._present_eeg(names)
        if interpolate_bads and self._interpolates(present):
            unplaced, good = self._interpolation_sources(present)
            aside = [n for n in present if n in unplaced]
            keep = good | set(present)
            raw = raw.copy().pick([n for n in raw.ch_names if n in keep])
            if aside:
                raw.set_channel_types(dict.fromkeys(aside, "misc"), verbose="error")
            raw.interpolate_bads(reset_bads=True, verbose="error")
        return raw.get_data(picks=pick_indices(raw.ch_names, present, what=self.key))

    def channel_data(self, ch_names=None, aux_ch_names=()) -> np.ndarray:
        """A model's input rows: EEG (:meth:`eeg_data`, bad channels interpolated) in `ch_names` order, then the
        aux channels `aux_ch_names` (e.g. ``EMG``), volts, shape (n_eeg + n_aux, n_times).

        Raises
        ------
        ChannelError
            An aux channel the recording lacks (the message names it).
        ValidationError
            `ch_names` or `aux_ch_names` is no list of names ("EMG" was the channels E, M and G).
        """
        ch_names, aux_idx = self._input_picks(ch_names, aux_ch_names)
        eeg = self.eeg_data(ch_names) if ch_names is None or len(ch_names) else np.empty((0, self.raw.n_times))
        if not len(aux_idx):
            return eeg
        return np.vstack([eeg, self.raw.get_data(picks=aux_idx)])

    def check_channels(self, ch_names=None, aux_ch_names=()) -> None:
        """Raise as :meth:`channel_data` would for these channels, without reading a sample (a model's input
        channels are checked before any model scores the recording).

        Raises
        ------
        ChannelError, ValidationError
            As :meth:`channel_data`.
        """
        self._input_picks(ch_names, aux_ch_names)

    def _input_picks(self, ch_names, aux_ch_names) -> tuple[list[str] | None, np.ndarray]:
        """``(ch_names, aux indices)`` of a model's input rows, once each name is found (:meth:`channel_data`)."""
        from .channels import pick_indices

        ch_names = None if ch_names is None else check_names(ch_names)
        aux_ch_names = check_names(aux_ch_names, "aux_ch_names")
        if ch_names is None or len(ch_names):
            present = self._present_eeg(self.eeg_names if ch_names is None else ch_names)
            if self._interpolates(present):  # the bad channels' checks of eeg_data, without interpolating
                self._interpolation_sources(present)
        if not len(aux_ch_names):
            return ch_names, np.empty(0, dtype=np.intp)
        return ch_names, pick_indices(self.raw.ch_names, list(aux_ch_names), what=f"{self.key} aux")

    def _interpolates(self, present: list[str]) -> bool:
        """Whether reading `present` interpolates bad channels among them (positions are known)."""
        return bool(set(self.raw.info["bads"]) & set(present)) and self.raw.get_montage() is not None

    def _interpolation_sources(self, present: list[str]) -> tuple[list[str], set[str]]:
        """``(unplaced, good)``: the EEG channels without a position, and the good ones with one that the bad
        channels among `present` are interpolated from; a ChannelError when that cannot be done."""
        raw = self.raw
        # a channel without a position can take no spline value (it came back NaN) and feed none (MNE's raw
        # "array must not contain infs or NaNs"): a bad one asked for is refused, a good one kept aside as misc
        chs = {ch["ch_name"]: ch for ch in raw.info["chs"]}
        unplaced = [n for n in self.eeg_names if not np.isfinite(chs[n]["loc"][:3]).all()]
        refused = [n for n in present if n in unplaced and n in raw.info["bads"]]
        if refused:
            raise ChannelError(f"{self.key} bad channels: expected a known position to interpolate them at, got "
                               f"{', '.join(refused)} without one")
        # from all good EEG channels, so a channel's values do not depend on which others were asked for
        good = set(self.eeg_names) - set(raw.info["bads"]) - set(unplaced)
        if not good:  # MNE interpolates from no channel as zeros, later read as a µV/V mix-up or flat EEG
            n_bad = len(set(self.eeg_names) & set(raw.info["bads"]))
            raise ChannelError(f"{self.key} bad channels: expected a good EEG channel with a position to "
                               f"interpolate from, got none ({n_bad} of {len(self.eeg_names)} marked bad)")
        return unplaced, good

    def _present_eeg(self, names: list[str]) -> list[str]:
        """`names` in the file's spelling, once each is found among :attr:`eeg_names` (see :meth:`eeg_data`)."""
        from .channels import pick_indices

        raw = self.raw
        if not names:  # MNE's "No appropriate channels found for the given picks"
            raise ValidationError(f"{self.key} ch_names: expected at least one EEG channel, got none")
        present = [raw.ch_names[i] for i in pick_indices(raw.ch_names, names, what=self.key)]  # the file's spelling
        eeg = set(self.eeg_names)
        if not eeg.issuperset(present):
            types = dict(zip(raw.ch_names, raw.get_channel_types()))
            other = ", ".join(f"{n} ({types[n]})" for n in present if n not in eeg)
            raise ChannelError(f"{self.key} ch_names: expected EEG channels, got {other}: not EEG")
        return present

    def aux(self, name: str) -> np.ndarray | None:
        """Samples of an aux channel (see :data:`~bci_brake.channels.AUX_TYPES`), or None when absent; names are
        compared as :meth:`channel_data` compares them (:func:`~bci_brake.channels.canonical_name`: ``"emg"`` is
        ``EMG``); a `name` that is no string raises :class:`ValidationError`."""
        from .channels import canonical_name, pick_indices

        if not isinstance(name, str):  # None or 3 was an AttributeError of canonical_name's strip
            raise ValidationError(f"name: expected an aux channel name, got {shown(name)}")
        if canonical_name(name) not in {canonical_name(n) for n in self.raw.ch_names}:
            return None
        return self.raw.get_data(picks=pick_indices(self.raw.ch_names, [name], what=f"{self.key} aux"))[0]

    def events_of(self, trial_type: str) -> np.ndarray:
        """Onsets in seconds (EEG clock) of the events of one `trial_type` (a name; readers may add their own)."""
        if not isinstance(trial_type, str):  # a number or None matched no event: an empty array without a word
            raise ValidationError(f"trial_type: expected an event name such as 'lead_brake', got {shown(trial_type)}")
        ev = self.events
        return ev.loc[ev["trial_type"] == trial_type, "onset"].to_numpy(dtype=float)


def checked_recording(value, name: str = "recording") -> Recording:
    """`value` when it is a :class:`Recording`, else raise :class:`ValidationError` naming the reader that makes
    one (a path given for it, say, would fail later as an AttributeError)."""
    if not isinstance(value, Recording):
        raise ValidationError(f"{name}: expected a Recording (bci_brake.read_recording), got {type(value).__name__}")
    return value


def _eeg_picks(raw) -> list[int]:
    types = raw.get_channel_types()
    return [i for i, t in enumerate(types) if t == "eeg" and raw.ch_names[i] not in AUX_TYPES]
