"""BIDS EEG datasets via mne-bids: the simulated cohort (:func:`bci_brake.simulate`) and real BIDS data.

Per recording: the EEG file is read with :func:`mne_bids.read_raw_bids` (channel types and bad channels from
``channels.tsv``), events come from ``events.tsv`` (``trial_type``; onsets in BIDS are already seconds from
the first sample), and the simulator frame log from ``sub-XX[/ses-YY]/beh/*_frames.tsv`` (or a ``.csv`` or
``.parquet`` copy) with the same subject, session, task and run. Channel and event conventions:
:mod:`bci_brake.io.mne_formats`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd

from ..channels import canonical_name, position_names
from ..recording import Recording
from ..validation import DataFormatError, describe_exception, describe_missing, is_ascii_integer
from .frames import FRAME_EXTENSIONS, read_frames
from .mne_formats import (
    annotation_events,
    check_complete,
    check_marker_file,
    events_frame,
    extension,
    recording_from_raw,
    trial_type_of,
)

#: Extensions of BIDS EEG data files (BrainVision ``.vmrk``/``.eeg`` and EEGLAB ``.fdt`` are companions).
BIDS_EEG_EXTENSIONS = (".vhdr", ".edf", ".bdf", ".set", ".fif")
#: ``GeneratedBy[*].Name`` that marks a dataset written by the product's simulator.
SIMULATOR_NAME = "bci-brake simulate"


def find_bids_root(path) -> Path | None:
    """The BIDS root of a data file at ``ROOT/sub-XX[/ses-YY]/<datatype>/``, or None.

    Only the root the file's own location implies counts, and only when it holds ``dataset_description.json``:
    a BIDS-named file copied elsewhere is read as a plain file, even below some other dataset. Symbolic links
    are not followed (DataLad / git-annex datasets link each file to an object store outside the tree).
    """
    from mne_bids import get_entities_from_fname

    path = Path(os.path.abspath(path))
    ents = get_entities_from_fname(path.name, on_error="ignore")
    if not ents.get("subject"):
        return None
    levels = 3 if ents.get("session") else 2  # <datatype>/[ses-YY/]sub-XX/ above the file
    if len(path.parents) <= levels or path.parents[levels - 1].name != f"sub-{ents['subject']}":
        return None
    if ents.get("session") and path.parents[1].name != f"ses-{ents['session']}":
        return None
    root = path.parents[levels]
    return root if (root / "dataset_description.json").is_file() else None


def is_simulated(root) -> bool:
    """True when ``dataset_description.json`` has a ``GeneratedBy`` entry named :data:`SIMULATOR_NAME`."""
    path = Path(root) / "dataset_description.json"
    try:
        desc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DataFormatError(f"{path}: cannot read dataset description ({describe_exception(exc)})") from None
    if not isinstance(desc, dict):
        raise DataFormatError(f"{path}: expected a JSON object (BIDS dataset description), got a "
                              f"{type(desc).__name__}")
    generated = desc.get("GeneratedBy") or []
    if not isinstance(generated, list):  # BIDS asks for a list; anything else names no simulator
        return False
    return any(isinstance(g, dict) and str(g.get("Name", "")).strip() == SIMULATOR_NAME for g in generated)


def bids_subjects(root) -> list[str]:
    """Subject labels (without ``sub-``) of the BIDS dataset at `root`, sorted."""
    from mne_bids import get_entity_vals

    return sorted(get_entity_vals(root, "subject"), key=natural_key)


def natural_key(label) -> tuple:
    """Sort key of a BIDS label: numbers by value (run 2 before run 10), then other labels as text."""
    text = "" if label is None else str(label)
    return (0, int(text), text) if is_ascii_integer(text) else (1, 0, text)


def find_bids_recordings(root, subjects=None) -> list:
    """EEG recordings of `root` as :class:`mne_bids.BIDSPath` objects, in subject/session/task/run order.

    Parameters
    ----------
    root : str or Path
        BIDS root.
    subjects : list of str, optional
        Subject labels without ``sub-``; all when None.
    """
    from mne_bids import find_matching_paths

    paths = find_matching_paths(
        root,
        subjects=subjects,
        datatypes="eeg",
        suffixes="eeg",
        extensions=list(BIDS_EEG_EXTENSIONS),
        ignore_nosub=True,
    )
    _check_left_out(Path(root), bids_subjects(root) if subjects is None else subjects)
    # MNE reads a split FIF from its first part on through the others: each later part was read again as a
    # recording of its own (the tail of the first)
    first = {}
    for p in paths:
        whole = p.copy().update(split=None, check=False).fpath
        if whole not in first or natural_key(p.split) < natural_key(first[whole].split):
            first[whole] = p
    paths = list(first.values())
    # one recording in two formats (a conversion left beside its source) was read twice, as two recordings of one
    # key: a copy on both sides of a fold
    formats = {}
    for p in paths:
        whole = Path(p.copy().update(split=None, check=False).fpath)
        formats.setdefault(whole.with_suffix(""), []).append(whole.name)
    for stem, names in formats.items():
        if len(names) > 1:
            raise DataFormatError(f"{stem.parent}: expected one EEG data file per recording, got "
                                  f"{' and '.join(sorted(names))} (move all but one out of the dataset)")
    entities = ("subject", "session", "task", "acquisition", "run")
    return sorted(paths, key=lambda p: tuple(natural_key(getattr(p, e)) for e in entities))


#: Extensions of data files that are read through a header, and the header's extension.
_COMPANION_HEADERS = {".eeg": ".vhdr", ".vmrk": ".vhdr", ".fdt": ".set"}


def _check_left_out(root: Path, subjects) -> None:
    """Refuse an EEG file of `subjects` that the search for recordings passes over, which left its recording out
    of the dataset without a word: a data file without its header (only headers are found as recordings), or a
    recording whose extension is not spelled in lower case (BIDS names are case-sensitive: ``.EDF``)."""
    for subject in subjects:
        paths = [p for pattern in (f"sub-{subject}/eeg/*_eeg.*", f"sub-{subject}/ses-*/eeg/*_eeg.*")
                 for p in sorted(root.glob(pattern))]
        # the spelling first: a .VHDR beside its .EEG was blamed on a missing header
        for path in paths:
            if path.suffix.lower() in BIDS_EEG_EXTENSIONS and path.suffix not in BIDS_EEG_EXTENSIONS:
                raise DataFormatError(f"{path}: expected the extension {path.suffix.lower()}, as BIDS spells it, "
                                      f"got {path.suffix} (sub-{subject}'s recording would be left out)")
        for path in paths:
            header = _COMPANION_HEADERS.get(path.suffix.lower())
            # a recording converted to another format (an .edf beside the old .eeg) is read from that file
            if header and not any(path.with_suffix(e).exists() for e in BIDS_EEG_EXTENSIONS):
                head = path.with_suffix(header)  # a link to nothing: a file of a dataset not yet fetched
                got = "a broken link (not fetched?)" if head.is_symlink() else "none"
                raise DataFormatError(f"{path}: expected its header {head.name} beside it, got {got} "
                                      f"(sub-{subject}'s recording would be left out)")


def read_bids_file(path, root=None) -> Recording:
    """Read one EEG file of a BIDS dataset (e.g. ``sub-01/eeg/sub-01_task-drive_eeg.vhdr``).

    Parameters
    ----------
    path : str or Path
        The data file.
    root : str or Path, optional
        The BIDS root; by default the one the file's location implies (:func:`find_bids_root`).
    """
    from mne_bids import get_bids_path_from_fname

    # absolute, not resolved (links keep their dataset): mne-bids takes the datatype from the parent folder's name,
    # which a bare file name typed inside sub-01/eeg/ lacks (it looked for sub-01/<file>: "not found")
    path = Path(os.path.abspath(path))
    root = Path(root) if root is not None else find_bids_root(path)
    if root is None:
        raise DataFormatError(f"{path}: expected a file inside a BIDS dataset, got no dataset_description.json")
    bids_path = get_bids_path_from_fname(path, check=False)
    bids_path.update(root=root, check=False)
    return read_bids_recording(bids_path)


def read_bids_recording(bids_path, simulated: bool | None = None) -> Recording:
    """Read the recording at `bids_path` with its events and frame log.

    Parameters
    ----------
    bids_path : mne_bids.BIDSPath
        Path of the EEG data file, with ``root`` set.
    simulated : bool, optional
        Whether the dataset came from the simulator; read from ``dataset_description.json`` when None.

    Returns
    -------
    Recording
        ``subject``/``session``/``run`` from the BIDS entities; ``meta`` holds ``task`` and ``bids_root``.
    """
    from mne_bids import read_raw_bids

    fpath = Path(bids_path.fpath)
    if not fpath.is_file():
        raise DataFormatError(f"{fpath}: BIDS EEG file not found")
    if fpath.stat().st_size == 0:
        raise DataFormatError(f"{fpath}: expected a BIDS EEG file, got an empty file (0 bytes)")
    check_complete(fpath)
    if extension(fpath) == ".vhdr" and not _events_path(bids_path).is_file():
        # no events.tsv: the markers can only come from the marker file, which MNE does without in silence
        check_marker_file(fpath, instead=_events_path(bids_path).name)
    _check_key_columns(bids_path)
    try:
        raw = read_raw_bids(bids_path, verbose="error")
        raw.load_data(verbose="error")
    except Exception as exc:  # mne-bids and the MNE readers raise many types for broken sidecars/files
        _check_events_tsv(bids_path)  # run only here, so as not to change which message wins
        raise DataFormatError(f"{fpath}: cannot read BIDS recording ({describe_exception(exc)})") from None
    _check_channels_tsv(bids_path, raw)
    events = _read_events_tsv(bids_path)
    if events is None:
        events = annotation_events(raw)
    if simulated is None:
        simulated = is_simulated(bids_path.root)
    return recording_from_raw(
        raw,
        events,
        source=str(fpath),
        subject=bids_path.subject,
        session=bids_path.session,
        run=bids_path.run,
        frames=_read_frames_for(bids_path),
        simulated=simulated,
        meta={"task": bids_path.task, "bids_root": str(bids_path.root)},
    )


def _check_key_columns(bids_path) -> None:
    """Refuse a ``participants.tsv`` or ``scans.tsv`` without the column mne-bids finds the recording's row by
    (``participant_id``, ``filename``): its KeyError named neither the file nor the column."""
    from mne_bids import BIDSPath

    scans = BIDSPath(subject=bids_path.subject, session=bids_path.session, suffix="scans", extension=".tsv",
                     root=bids_path.root, check=False).fpath
    for path, column in ((Path(bids_path.root) / "participants.tsv", "participant_id"), (Path(scans), "filename")):
        if not path.is_file():
            continue
        columns = _read_sidecar_table(path, path.name, nrows=0, encoding="utf-8-sig").columns
        missing = describe_missing([column], columns)
        if missing:
            raise DataFormatError(f"{path}: expected a {column} column (the row of each "
                                  f"{'subject' if column == 'participant_id' else 'recording'}), got {missing}")


def _read_sidecar_table(path: Path, what: str, **kwargs) -> pd.DataFrame:
    """A ``.tsv`` sidecar read by :func:`pandas.read_csv` with `kwargs`; an empty file is a table without columns,
    and text that is no table is refused naming `what` it should hold."""
    try:
        return pd.read_csv(path, sep="\t", **kwargs)
    except pd.errors.EmptyDataError:  # an empty file: no column (the checks then name what is missing)
        return pd.DataFrame()
    except Exception as exc:  # pandas raises several types for malformed text
        raise DataFormatError(f"{path}: cannot read {what} ({describe_exception(exc)})") from None


def _check_channels_tsv(bids_path, raw) -> None:
    """Refuse a ``channels.tsv`` without a row for each recorded electrode (cut short, or stale): mne-bids
    applies the rows it finds and only warns, so a bad channel whose row is missing would be read as good."""
    path = bids_path.find_matching_sidecar(suffix="channels", extension=".tsv", on_error="ignore")
    if path is None:
        return
    table = _read_sidecar_table(path, "channels", dtype=str, keep_default_na=False)
    positions = position_names()
    electrodes = [n for n in raw.ch_names if canonical_name(n).lower() in positions]
    missing = describe_missing(electrodes, table["name"] if "name" in table.columns else [])
    if missing:
        raise DataFormatError(f"{path}: expected a row for every electrode of {Path(bids_path.fpath).name}, got "
                              f"{missing} (a truncated or stale channels.tsv: their bad-channel status is unknown)")


def _events_path(bids_path) -> Path:
    """The recording's ``events.tsv``."""
    # one events.tsv serves every part of a split recording
    return Path(bids_path.copy().update(suffix="events", extension=".tsv", split=None, check=False).fpath)


def _check_events_tsv(bids_path) -> None:
    """Refuse an ``events.tsv`` that mne-bids failed on, naming the table, its row and what was expected: a row
    of another field count than the header, or an onset or duration :func:`_event_seconds` refuses (mne-bids'
    own message named the recording, or was MNE's bare AssertionError). A table that cannot be read is left to
    the message of the reader that failed."""
    path = _events_path(bids_path)
    try:
        # by line ends only: splitlines() also splits at form feeds and other separators a text value may hold
        lines = path.read_text(encoding="utf-8-sig").replace("\r\n", "\n").split("\n")
    except (OSError, ValueError):  # no such file, or not text: nothing to name here
        return
    while lines and not lines[-1].strip():  # the file's last line end
        lines.pop()
    n_fields = lines[0].count("\t") + 1 if lines else 0
    for line, text in enumerate(lines[1:], start=2):
        got = text.count("\t") + 1
        if text.strip() and got != n_fields:  # pandas pads a short row with NaN; mne-bids' loadtxt refuses it
            # row K: the K-th line after the header, as _event_seconds counts rows of a table without blank lines
            where = "the last row (truncated file?)" if line == len(lines) else f"row {line - 1} (line {line})"
            raise DataFormatError(f"{path}: expected {n_fields} fields in every row, got {got} in {where}")
    try:
        df = pd.read_csv(path, sep="\t", na_values=["n/a"], keep_default_na=False)
    except Exception:  # no table: nothing to name here
        return
    _event_seconds(df, path)


def _event_seconds(df: pd.DataFrame, path: Path) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Onsets and durations of an ``events.tsv`` table read with ``n/a`` as missing, checked.

    Returns
    -------
    onset, duration : ndarray of float, shape (n_events,), or None
        Seconds; None for a column the table lacks. A duration of ``n/a`` is 0.

    Raises
    ------
    DataFormatError
        An onset that is not a finite number, or a duration that is not a finite non-negative number or n/a;
        the message names the first such row.
    """
    onset = duration = None
    if "onset" in df.columns:
        onset = pd.to_numeric(df["onset"], errors="coerce")
        bad = np.flatnonzero(~np.isfinite(onset.to_numpy(dtype=float)))
        if bad.size:
            raise DataFormatError(f"{path}: expected a number of seconds in every onset (BIDS requires it), got "
                                  f"{_as_written(path, 'onset', bad[0])!r} in row {bad[0] + 1} ({bad.size} such "
                                  f"rows)")
        onset = onset.to_numpy(dtype=float)
    if "duration" in df.columns:
        # text such as a decimal comma (2,875) passes mne-bids and was numpy's raw ValueError in events_frame
        duration = pd.to_numeric(df["duration"], errors="coerce")
        bad = np.flatnonzero(((duration.isna() & df["duration"].notna()) | np.isinf(duration)).to_numpy())
        if bad.size:
            raise DataFormatError(f"{path}: expected a number of seconds or n/a in every duration, got "
                                  f"{_as_written(path, 'duration', bad[0])!r} in row {bad[0] + 1} ({bad.size} such "
                                  "rows)")
        bad = np.flatnonzero((duration < 0).to_numpy())
        if bad.size:
            raise DataFormatError(f"{path}: expected a non-negative number of seconds or n/a in every duration, "
                                  f"got {_as_written(path, 'duration', bad[0])!r} in row {bad[0] + 1} ({bad.size} such "
                                  f"rows)")
        duration = duration.fillna(0.0).to_numpy(dtype=float)
    return onset, duration


def _as_written(path: Path, column: str, row: int) -> str:
    """The text of `column` in data row `row` (from 0) of the ``events.tsv`` at `path`, as the file spells it: a
    number pandas parsed loses its spelling (``-0.50`` reads -0.5, ``1e999`` inf), which a message should quote."""
    return pd.read_csv(path, sep="\t", dtype=str, keep_default_na=False)[column].iloc[row]


def _read_events_tsv(bids_path) -> pd.DataFrame | None:
    """Events from the recording's ``events.tsv``; None when it is absent or has no ``trial_type``."""
    path = _events_path(bids_path)
    if not path.is_file():
        return None
    try:
        df = pd.read_csv(path, sep="\t", na_values=["n/a"], keep_default_na=False)
    except Exception as exc:  # pandas raises several types for malformed text
        raise DataFormatError(f"{path}: cannot read events ({describe_exception(exc)})") from None
    if "trial_type" not in df.columns:
        return None
    if "onset" not in df.columns:
        raise DataFormatError(f"{path}: expected an onset column, got {', '.join(df.columns)}")
    onset, duration = _event_seconds(df, path)
    if duration is None:
        duration = np.zeros(len(df))
    df = df.assign(onset=onset)
    extra = {c: df[c].to_numpy() for c in df.columns if c not in ("onset", "duration", "trial_type")}
    # mne-bids copies a converted BrainVision file's marker types (Comment/lead_brake): named as that file reads
    trial_type = [trial_type_of(t) for t in df["trial_type"].astype(str)]
    return events_frame(df["onset"], duration, trial_type, **extra)


def _read_frames_for(bids_path) -> pd.DataFrame | None:
    """The ``beh/*_frames.tsv`` log of the same subject, session, task, acquisition and run, or None.

    A log without an acquisition or run entity serves every recording of its subject, session and task;
    a log that names them serves only the recording that has the same. A ``.csv`` or ``.parquet`` copy
    (:func:`~bci_brake.io.read_frames` reads both) is used where no ``.tsv`` matches as well."""
    from mne_bids import get_entities_from_fname

    beh = Path(bids_path.root, f"sub-{bids_path.subject}")
    if bids_path.session:
        beh = beh / f"ses-{bids_path.session}"
    beh = beh / "beh"
    want = {"subject": bids_path.subject, "session": bids_path.session, "task": bids_path.task}
    optional = {"acquisition": bids_path.acquisition, "run": bids_path.run}
    candidates = []
    for path in sorted(p for p in beh.glob("*_frames.*") if p.suffix.lower() in FRAME_EXTENSIONS):
        ents = get_entities_from_fname(path.name, on_error="ignore")
        run, mine = str(ents.get("run") or ""), str(optional["run"] or "")
        if is_ascii_integer(run) and is_ascii_integer(mine) and int(run) == int(mine):  # an index: run-01 is run-1
            ents["run"] = optional["run"]
        if any(ents.get(k) != v for k, v in want.items() if v is not None):
            continue
        if any(ents.get(k) not in (None, v) for k, v in optional.items()):
            continue
        # exact matches win over a log without the entity, then the BIDS .tsv over a copy
        rank = FRAME_EXTENSIONS.index(path.suffix.lower())
        candidates.append((sum(ents.get(k) != v for k, v in optional.items()), rank, path))
    # a folder named like a log (a Parquet dataset as Spark writes it) or a broken link loses to a file; alone,
    # it is read, and refused with the reader's message
    files = [c for c in candidates if c[-1].is_file()]
    return read_frames(min(files or candidates)[-1]) if candidates else None
