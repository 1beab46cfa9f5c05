"""Files MNE reads (FIF, BrainVision, EDF/BDF, EEGLAB, Neuroscan), and the channel and event conventions
every reader applies before it hands back a :class:`~bci_brake.recording.Recording`.

Channel conventions (:func:`standardize_raw`)
---------------------------------------------
- Names go through :func:`~bci_brake.channels.canonical_name` (``FPZ`` → ``Fpz``, ``HEO`` → ``hEOG``); other
  10-05 electrodes (``IZ``, ``AF7``) take the spelling of the standard 10-05 montage.
- GND, REF, CB1 and CB2 are dropped.
- Mastoids M1/M2 stay in the recording but are typed ``misc``: they are reference candidates, not scalp
  channels, so they must not count among the EEG channels (:attr:`Recording.eeg_names`) nor enter an
  average reference. To use a linked-mastoid reference, type them back first:
  ``raw.set_channel_types({"M1": "eeg", "M2": "eeg"})``.
- Aux channels get :data:`~bci_brake.channels.AUX_TYPES` (eog for vEOG/hEOG, emg for EMG, misc for the
  pedals); other EOG/EMG spellings become eog/emg.
- Pedals (``brake``, ``gas``, ``lead_brake``) that leave [0, 1] (recorded in volts, say) are rescaled to it by
  their min/max (:func:`recording_from_raw`), as BNCI2016_002 pedals are: press onsets are found at a share of
  the pedal's travel. The original ranges are kept in ``meta["pedal_ranges"]``.
- A channel a reader typed ``eeg`` whose name is no 10-05 electrode becomes ``misc``: readers of formats
  without channel types (BrainVision, EDF, EEGLAB) type everything ``eeg``, and an EEG channel without a
  scalp position cannot be used by the layout. Types other than ``eeg`` set by the reader (e.g. from a BIDS
  ``channels.tsv``) are kept.
- Positions come from the standard 10-05 montage where names match, replacing any the file carries, so
  every reader (and :func:`~bci_brake.channels.pick_layout`'s interpolation) places electrodes alike. Data
  stay float64 volts, preloaded.

Events
------
Annotations become events with ``onset`` in seconds from the first sample. A description that is a known
trial type, possibly behind a marker-type prefix (BrainVision writes ``Comment/lead_brake``), becomes that
trial type (so does a BIDS ``events.tsv`` ``trial_type``: mne-bids copies the descriptions of a converted file);
other descriptions are kept as they are, except BrainVision's ``New Segment/`` file-structure marker.
:func:`complete_events` derives ``brake_onset`` from the ``brake`` pedal and ``emg_onset`` from
``EMG`` when the markers lack them.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..channels import AUX_TYPES, MASTOIDS, canonical_name, is_dropped, is_eog, position_names, standard_montage
from ..recording import TRIAL_TYPES, Recording
from ..validation import (
    ChannelError,
    DataFormatError,
    ValidationError,
    check_unique,
    describe_exception,
    is_ascii_integer,
)

#: Extension → (MNE reader in :mod:`mne.io`, format name). Neuroscan ``.cnt`` cannot be written by MNE or
#: any package here, so its path is covered by a dispatch test only.
MNE_READERS: dict[str, tuple[str, str]] = {
    ".fif": ("read_raw_fif", "FIF"),
    ".fif.gz": ("read_raw_fif", "FIF"),
    ".vhdr": ("read_raw_brainvision", "BrainVision"),
    ".edf": ("read_raw_edf", "EDF"),
    ".bdf": ("read_raw_bdf", "BDF"),
    ".set": ("read_raw_eeglab", "EEGLAB"),
    ".cnt": ("read_raw_cnt", "Neuroscan CNT"),
}
#: Marker descriptions that only structure a file and are no events.
_STRUCTURE_MARKERS = ("New Segment/",)
#: Driving signals that hold pedal positions, rescaled to [0, 1] when outside it.
PEDAL_CHANNELS = ("brake", "gas", "lead_brake")
#: How far a pedal may leave [0, 1] and still count as inside: file formats that store samples with calibration
#: factors in single precision read a full press back as 1.0000000149.
_PEDAL_RANGE_TOL = 1e-6


def extension(path) -> str:
    """Lower-case extension of `path`, including ``.fif.gz``."""
    name = Path(path).name.lower()
    return ".fif.gz" if name.endswith(".fif.gz") else Path(name).suffix


def check_file(path: Path) -> None:
    """Raise :class:`DataFormatError` when `path` is missing, not a file, or empty."""
    if not path.exists():
        raise DataFormatError(f"{path}: recording not found")
    if not path.is_file():
        raise DataFormatError(f"{path}: expected a recording file, got a directory")
    if path.stat().st_size == 0:
        raise DataFormatError(f"{path}: expected a recording, got an empty file (0 bytes)")


def read_raw(path: Path):
    """Read `path` with the MNE reader of its extension, preloaded, as an :class:`mne.io.BaseRaw`.

    Raises
    ------
    DataFormatError
        Missing, empty, truncated or otherwise unreadable file, or an extension no MNE reader handles.
    """
    import mne

    ext = extension(path)
    if ext not in MNE_READERS:
        raise DataFormatError(f"{path}: expected one of {', '.join(MNE_READERS)}, got {ext or 'no extension'!r}")
    check_complete(path)
    if ext == ".vhdr":
        check_marker_file(path)
    reader, fmt = MNE_READERS[ext]
    try:
        # looked up at call time so tests can substitute a reader
        return getattr(mne.io, reader)(path, preload=True, verbose="error")
    except Exception as exc:  # MNE raises ValueError, OSError, RuntimeError, ... for broken files
        raise DataFormatError(f"{path}: cannot read as a {fmt} file ({describe_exception(exc)})") from None


def check_complete(path: Path) -> None:
    """Raise :class:`DataFormatError` when `path` is missing, empty, or shorter than its header promises.

    MNE reads a truncated EDF/BDF or BrainVision file without error (it infers a shorter recording), so every
    reader of these formats, BIDS included, runs this first.
    """
    check_file(path)
    ext = extension(path)
    if ext in (".edf", ".bdf"):
        _check_edf_size(path, bytes_per_sample=3 if ext == ".bdf" else 2)
    elif ext == ".vhdr":
        _check_brainvision_size(path)


def _check_edf_size(path: Path, bytes_per_sample: int) -> None:
    """Raise when the file is shorter than its header's record count promises."""
    size = path.stat().st_size
    try:
        with open(path, "rb") as f:
            head = f.read(256)
            header_bytes, n_records, n_signals = int(head[184:192]), int(head[236:244]), int(head[252:256])
            f.seek(256 + 216 * n_signals)  # per-signal "samples per record" fields, 8 ASCII bytes each
            per_record = sum(int(f.read(8)) for _ in range(n_signals))
    except ValueError:
        raise DataFormatError(f"{path}: expected an EDF/BDF header, got unreadable header fields") from None
    expected = header_bytes + n_records * per_record * bytes_per_sample
    if n_records > 0 and size < expected:  # -1 records = unknown length, allowed by the spec
        raise DataFormatError(
            f"{path}: truncated file: expected {expected} bytes for {n_records} data records, got {size}"
        )


_BV_SAMPLE_BYTES = {"INT_16": 2, "UINT_16": 2, "INT_32": 4, "IEEE_FLOAT_32": 4}


def _brainvision_header(path: Path) -> str:
    """The text of a BrainVision header: UTF-8, else Latin-1 (``Codepage=ANSI``, as MNE reads it)."""
    raw = path.read_bytes()
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def check_marker_file(path: Path, instead: str | None = None) -> None:
    """Raise when a BrainVision header names a marker file that is missing: MNE would read the recording
    without its events (a BIDS reader takes them from events.tsv instead, when there is one). A stale name (a file
    set renamed, the header left as it was) is no error when the header's own ``.vmrk`` is there: MNE reads that.

    Parameters
    ----------
    path : Path
        The ``.vhdr`` header.
    instead : str, optional
        What else would have given the events, for the message (the name of a BIDS ``events.tsv``).
    """
    text = _brainvision_header(path)
    # spaces, not line ends, around the value: an empty MarkerFile= names no file (MNE reads no markers), not the
    # next line
    marker = re.search(r"^\s*MarkerFile[^\S\n]*=[^\S\n]*(\S.*?)\s*$", text, re.M)
    # as MNE resolves it: relative to the header, else the header's own .vmrk
    if marker and not (path.parent / marker.group(1)).is_file() and not path.with_suffix(".vmrk").is_file():
        raise DataFormatError(f"{path}: marker file {marker.group(1)} not found: expected it beside the header"
                              + (f", or {instead} (without either" if instead else " (without it")
                              + " the recording has no events)")


def _check_brainvision_size(path: Path) -> None:
    """Raise when the binary data file ends inside a sample, or a vectorized one holds other than its header's
    ``DataPoints`` (multiplexed headers need not carry a length)."""
    text = _brainvision_header(path)
    fields = dict(re.findall(r"^\s*(DataFile|NumberOfChannels|BinaryFormat|DataOrientation|DataPoints)\s*=\s*(.+?)"
                             r"\s*$", text, re.M))
    nbytes = _BV_SAMPLE_BYTES.get(fields.get("BinaryFormat", "").upper())
    n_channels = fields.get("NumberOfChannels", "")
    if nbytes is None or not is_ascii_integer(n_channels) or "DataFile" not in fields:
        return  # ASCII or unusual header: leave the checks to MNE
    data = path.parent / fields["DataFile"]
    step = int(n_channels) * nbytes
    if not data.is_file():
        return
    size = data.stat().st_size
    if size % step:
        raise DataFormatError(f"{path}: truncated data file {data.name}: expected a multiple of {step} bytes, got "
                              f"{size}")
    n_points = fields.get("DataPoints", "")
    vectorized = fields.get("DataOrientation", "").upper() == "VECTORIZED"
    if vectorized and is_ascii_integer(n_points) and size != int(n_points) * step:
        # MNE takes the length from the file's size and seeks channel k at k times it: every channel after the
        # first would be read from another channel's samples
        raise DataFormatError(f"{path}: {'truncated' if size < int(n_points) * step else 'oversized'} data file "
                              f"{data.name}: expected {int(n_points) * step} bytes for DataPoints={n_points} of "
                              f"{n_channels} vectorized channels, got {size}")


def read_mne_file(path, **fields) -> Recording:
    """Read one FIF, BrainVision, EDF/BDF, EEGLAB or Neuroscan file into a :class:`Recording`.

    Parameters
    ----------
    path : str or Path
        The recording (for BrainVision the ``.vhdr`` header).
    **fields
        Recording fields (``subject``, ``session``, ``run``) for names that are not BIDS-like; by default
        they come from BIDS entities in the file name, else the subject is the file stem.

    Returns
    -------
    Recording
        Events from the file's annotations (see the module notes).
    """
    path = Path(path)
    raw = read_raw(path)
    ids = _ids_from_name(path)
    ids.update(fields)
    return recording_from_raw(raw, annotation_events(raw), source=str(path), **ids)


def _ids_from_name(path: Path) -> dict:
    from mne_bids import get_entities_from_fname

    ents = get_entities_from_fname(path.name, on_error="ignore")
    if ents.get("subject"):
        return {k: ents.get(k) for k in ("subject", "session", "run")}
    return {"subject": path.name[: -len(extension(path))] or path.name}


def recording_from_raw(raw, events: pd.DataFrame, source: str, **fields) -> Recording:
    """Apply the channel conventions to `raw`, complete `events`, and wrap both in a :class:`Recording`.

    Parameters
    ----------
    raw : mne.io.BaseRaw
        Preloaded; modified in place.
    events : DataFrame
        At least :data:`~bci_brake.recording.EVENT_COLUMNS`, onsets in seconds from the first sample.
    source : str
        Path used in messages and :attr:`Recording.source`.
    **fields
        Other :class:`Recording` fields (subject, session, run, frames, simulated, meta).
    """
    standardize_raw(raw, source)
    meta = dict(fields.pop("meta", None) or {})
    # in place on the preloaded float64 data, before presses are detected on the brake pedal
    ranges = rescale_pedals(raw._data, raw.ch_names)
    if any(_outside_unit(lo, hi) for lo, hi in ranges.values()):
        meta.setdefault("pedal_ranges", ranges)  # a reader that rescaled first (BNCI) keeps its file's ranges
    try:
        events, derived = complete_events(events, raw)
    except ValidationError as exc:  # the EMG of a file at too low a rate for its onsets: named with the file
        raise ValidationError(f"{source}: {exc}") from None
    meta["derived_events"] = derived
    return Recording(raw=raw, events=events, source=source, meta=meta, **fields)


def _outside_unit(lo: float, hi: float) -> bool:
    """True when a pedal ranging from `lo` to `hi` leaves [0, 1] by more than :data:`_PEDAL_RANGE_TOL`."""
    return lo < -_PEDAL_RANGE_TOL or hi > 1 + _PEDAL_RANGE_TOL


def rescale_pedals(x: np.ndarray, ch_names: list[str]) -> dict[str, tuple[float, float]]:
    """Min/max-rescale the rows of `x` named in :data:`PEDAL_CHANNELS` that leave [0, 1], in place.

    Parameters
    ----------
    x : ndarray, shape (n_channels, n_samples)
        Float data in file units.
    ch_names : list of str
        The rows' names.

    Returns
    -------
    ranges : dict
        Pedal name → ``(min, max)`` before rescaling, for each pedal present.
    """
    ranges = {}
    for name in PEDAL_CHANNELS:
        if name not in ch_names or not np.isfinite(x[ch_names.index(name)]).any():
            continue
        row = x[ch_names.index(name)]
        lo, hi = float(np.nanmin(row)), float(np.nanmax(row))
        ranges[name] = (lo, hi)
        if _outside_unit(lo, hi):
            row -= lo
            if hi > lo:
                row /= hi - lo
    return ranges


def _channel_type(name: str, current: str) -> str:
    if name in AUX_TYPES:
        return AUX_TYPES[name]
    if name in MASTOIDS:
        return "misc"
    if current != "eeg":
        return current
    if is_eog(name):
        return "eog"
    if "emg" in name.lower():
        return "emg"
    return "eeg" if name.lower() in position_names() else "misc"


def _repeated_labels(names: list[str]) -> list[str]:
    """Electrode and aux labels a file holds more than once: MNE's readers rename the repeats ``Fp1-0``,
    ``Fp1-1``, ..., which would then be typed misc and leave the EEG. Other repeats (two ``AUX1``) stay misc."""
    stems = {m.group(1) for n in names if (m := re.fullmatch(r"(.+)-0", n))}
    repeated = [s for s in stems if f"{s}-1" in names and s not in names]
    return sorted(s for s in repeated if (c := canonical_name(s)) in AUX_TYPES or c in MASTOIDS
                  or c.lower() in position_names())


def standardize_raw(raw, source: str = "recording"):
    """Drop, rename, type and position the channels of `raw` in place (see the module notes).

    Raises
    ------
    ChannelError
        Two channels share a name (a label repeated in the file) or a canonical name (``Fp1`` and ``FP1``), or
        no EEG channel is left.
    """
    repeated = _repeated_labels(raw.ch_names)
    if repeated:
        raise ChannelError(f"{source} channels: expected unique names, got duplicates {', '.join(repeated)} "
                           f"(read as {repeated[0]}-0, {repeated[0]}-1)")
    drop = [n for n in raw.ch_names if is_dropped(canonical_name(n))]
    if drop:
        raw.drop_channels(drop)
    names = [canonical_name(n) for n in raw.ch_names]
    check_unique(names, what=f"{source} channels")
    raw.rename_channels({old: new for old, new in zip(raw.ch_names, names) if old != new})
    old_types = dict(zip(raw.ch_names, raw.get_channel_types()))
    types = {n: _channel_type(n, t) for n, t in old_types.items()}
    changed = {n: t for n, t in types.items() if t != old_types[n]}
    if changed:
        raw.set_channel_types(changed, on_unit_change="ignore", verbose="error")
    if "eeg" not in types.values():
        # electrodes the file itself types otherwise (a channels.tsv, or units MNE does not read as volts, such as a
        # BrainVision "μV" with the Greek mu): their names are right, so the message must not blame them
        electrodes = [n for n, t in types.items() if n.lower() in position_names() and n not in MASTOIDS]
        if electrodes:
            raise ChannelError(
                f"{source}: expected EEG channels, got none: {len(electrodes)} channels with 10-05 names "
                f"({', '.join(electrodes[:3])}{', ...' if len(electrodes) > 3 else ''}) are typed "
                f"{types[electrodes[0]]} by the file (its channels.tsv, or units MNE does not read as volts)"
            )
        raise ChannelError(
            f"{source}: expected EEG channels with 10-05 names, got none (channels: {', '.join(raw.ch_names)})"
        )
    raw.set_montage(standard_montage(), on_missing="ignore", verbose="error")
    return raw


def trial_type_of(description: str) -> str:
    """The trial type a marker description names (``Comment/lead_brake`` → ``lead_brake``), else the description."""
    if description in TRIAL_TYPES:
        return description
    tail = description.rsplit("/", 1)[-1]
    return tail if tail in TRIAL_TYPES else description


def annotation_events(raw) -> pd.DataFrame:
    """Events from the annotations of `raw` (onset s from the first sample, duration s, trial_type)."""
    ann = raw.annotations
    keep = ~np.isin(ann.description, _STRUCTURE_MARKERS)
    return events_frame(
        # annotation onsets count from meas_date (or from sample 0 without one): both include first_time
        ann.onset[keep] - raw.first_time,
        ann.duration[keep],
        [trial_type_of(d) for d in ann.description[keep]],
    )


def events_frame(onset, duration, trial_type, **columns) -> pd.DataFrame:
    """An events table with :data:`~bci_brake.recording.EVENT_COLUMNS` first, sorted by onset (stable).

    Parameters
    ----------
    onset, duration : array-like of float, shape (n_events,)
        Seconds; onset from the first sample.
    trial_type : array-like of str, shape (n_events,)
    **columns
        Extra per-event columns (e.g. ``rt_s``).
    """
    df = pd.DataFrame(
        {
            "onset": np.asarray(onset, dtype=float),
            "duration": np.asarray(duration, dtype=float),
            "trial_type": np.asarray(trial_type, dtype=object),
            **columns,
        }
    )
    return df.sort_values("onset", kind="stable").reset_index(drop=True)


def complete_events(events: pd.DataFrame, raw) -> tuple[pd.DataFrame, list[str]]:
    """Add pedal- and EMG-derived onsets that the markers lack.

    ``brake_onset`` comes from the ``brake`` pedal (:func:`bci_brake.events.pedal_onsets`) when no
    ``brake_onset`` event exists; ``emg_onset`` from the ``EMG`` channel (:func:`bci_brake.events.emg_onsets`)
    likewise.

    Returns
    -------
    events : DataFrame
        Sorted by onset, fresh index.
    derived : list of str
        The trial types that were derived from signals.
    """
    from ..events import emg_onsets, pedal_onsets

    present = set(events["trial_type"].astype(str))
    sfreq = raw.info["sfreq"]
    parts, derived = [events], []
    for trial_type, channel, detect in (("brake_onset", "brake", pedal_onsets), ("emg_onset", "EMG", emg_onsets)):
        if trial_type in present or channel not in raw.ch_names:
            continue
        onsets = detect(raw.get_data(picks=[channel])[0], sfreq)
        parts.append(events_frame(onsets, np.zeros(len(onsets)), [trial_type] * len(onsets)))
        derived.append(trial_type)
    if derived:
        events = pd.concat(parts, ignore_index=True)
    events = events.astype({"onset": float, "duration": float})
    return events.sort_values("onset", kind="stable").reset_index(drop=True), derived


__all__ = [
    "MNE_READERS",
    "PEDAL_CHANNELS",
    "annotation_events",
    "complete_events",
    "events_frame",
    "read_mne_file",
    "read_raw",
    "recording_from_raw",
    "rescale_pedals",
    "standardize_raw",
]
