"""Recordings in: one file with :func:`read_recording`, a whole dataset with :func:`read_dataset`.

Formats: FIF, BrainVision (``.vhdr``), EDF/BDF, EEGLAB (``.set``), Neuroscan (``.cnt``) through MNE
(:mod:`~bci_brake.io.mne_formats`); BIDS datasets through mne-bids (:mod:`~bci_brake.io.bids`); BNCI2016_002
MATLAB v7.3 files through h5py (:mod:`~bci_brake.io.bnci`); simulator frame logs (:mod:`~bci_brake.io.frames`).
Every reader returns a :class:`~bci_brake.recording.Recording` with the same channel and event conventions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path

from ..recording import Recording
from ..validation import DataFormatError, ValidationError, check_flag, check_path, parse_list
from .bids import bids_subjects, find_bids_recordings, find_bids_root, is_simulated, read_bids_file, read_bids_recording
from .bnci import find_bnci_files, read_bnci
from .frames import read_frames, validate_frames
from .mne_formats import MNE_READERS, extension, read_mne_file

#: Extensions :func:`read_recording` accepts.
SUPPORTED_EXTENSIONS = (*MNE_READERS, ".mat")


def read_recording(path) -> Recording:
    """Read one recording file.

    Parameters
    ----------
    path : str or Path
        ``.fif``/``.fif.gz``, ``.vhdr``, ``.edf``, ``.bdf``, ``.set``, ``.cnt`` (read by MNE) or a BNCI2016_002
        ``.mat``. A BIDS data file in its dataset (``ROOT/sub-01/eeg/sub-01_task-drive_eeg.vhdr`` with
        ``ROOT/dataset_description.json``) is read through mne-bids, so its ``events.tsv``, ``channels.tsv``
        and frame log are used.

    Returns
    -------
    Recording
        EEG channels typed ``eeg`` with canonical names, in volts; aux channels typed eog/emg/misc; events
        sorted by onset (s from the first sample), ``brake_onset`` derived from the brake pedal when the
        markers lack it.

    Raises
    ------
    DataFormatError
        Missing, empty, truncated or corrupt file, a directory, or an unsupported extension.
    ChannelError
        No EEG channel, or two channels with the same canonical name.
    """
    path = check_path(path)
    if not path.exists():
        raise DataFormatError(f"{path}: recording not found")
    if path.is_dir():
        raise DataFormatError(
            f"{path}: expected a recording file, got a directory (name one recording file in it; read_dataset "
            "reads BIDS roots and BNCI folders whole)"
        )
    ext = extension(path)
    if ext not in SUPPORTED_EXTENSIONS:
        raise DataFormatError(
            f"{path}: expected a recording with extension {', '.join(SUPPORTED_EXTENSIONS)}, got {ext or 'none'!r}"
        )
    if ext == ".mat":
        return read_bnci(path)
    root = find_bids_root(path) if path.name[: -len(ext)].endswith("_eeg") else None
    if root is not None:
        return read_bids_file(path, root)
    return read_mne_file(path)


def read_dataset(
    data,
    subjects: str | Sequence[str] | None = None,
    exclude_subjects: str | Sequence[str] | None = None,
    progress: bool = False,
) -> list[Recording]:
    """Read every recording of a dataset.

    Parameters
    ----------
    data : str or Path
        A BIDS root (folder with ``dataset_description.json``), one recording file, or a folder of
        BNCI2016_002 ``.mat`` files (subject = file stem, e.g. ``VPae``).
    subjects, exclude_subjects : str or sequence of str, optional
        Subjects to read / to leave out, as ``"01"`` or ``"sub-01"``, or comma-separated (``"01,02"``).
        Unknown names in either raise, so a typo never silently changes the cohort.
    progress : bool
        Show a progress bar over the recordings.

    Returns
    -------
    recordings : list of Recording
        In subject, session, task, run order.

    Raises
    ------
    DataFormatError
        `data` is missing, holds no recordings (none of a subject named in `subjects`), or is a folder of another
        kind.
    ValidationError
        Unknown subjects requested, or none left after the filters.
    """
    from tqdm.auto import tqdm

    data = check_path(data, "data")
    progress = check_flag(progress, "progress")  # "no" is true to tqdm's disable=not progress
    for value, name in ((subjects, "subjects"), (exclude_subjects, "exclude_subjects")):
        parse_list(value, name)  # a bad filter is refused before any file is read
    readers: list[Callable[[], Recording]]
    if not data.exists():
        raise DataFormatError(f"{data}: dataset not found")
    if data.is_file():
        rec = read_recording(data)
        _select([rec.subject], subjects, exclude_subjects, data)
        return [rec]
    found = _folder_subjects(data)
    if found is None:
        raise DataFormatError(
            f"{data}: expected a BIDS root (dataset_description.json), a recording file or a folder of "
            "BNCI2016_002 .mat files, got a folder with none of these"
        )
    available, bnci_files = found
    chosen = _select(available, subjects, exclude_subjects, data)
    if bnci_files is None:
        simulated = is_simulated(data)
        paths = find_bids_recordings(data, chosen)
        # a subject asked for by name whose folder holds no EEG (only beh/, say) would leave the cohort unsaid
        lacking = [s for s in chosen if s not in {p.subject for p in paths}] if subjects is not None else []
        if paths and lacking:
            raise DataFormatError(f"{data}: expected EEG recordings for every subject asked for, got none for "
                                  f"{', '.join(lacking)}")
        readers = [partial(read_bids_recording, p, simulated=simulated) for p in paths]
    else:
        readers = [partial(read_bnci, bnci_files[s]) for s in chosen]
    if not readers:
        raise DataFormatError(f"{data}: expected EEG recordings for subjects {', '.join(chosen)}, got none")
    return [read() for read in tqdm(readers, desc="reading", unit="recording", disable=not progress)]


def dataset_subjects(data, subjects=None, exclude_subjects=None) -> list[str] | None:
    """The subjects :func:`read_dataset` reads from a BIDS root or a folder of BNCI files, found without reading a
    recording; None for a recording file or a folder of neither kind.

    Raises
    ------
    DataFormatError, ValidationError
        As :func:`read_dataset` for a folder without subjects and for the `subjects` filters.
    """
    data = Path(data)
    found = None if data.is_file() else _folder_subjects(data)
    return None if found is None else _select(found[0], subjects, exclude_subjects, data)


def _folder_subjects(data: Path) -> tuple[list[str], dict | None] | None:
    """A dataset folder's subjects and, for BNCI files, the file of each (None for a BIDS root); None for a folder
    of neither kind."""
    if (data / "dataset_description.json").is_file():
        return bids_subjects(data), None
    if files := find_bnci_files(data):
        return list(files), files
    return None


def _select(available: list[str], subjects, exclude, where: Path) -> list[str]:
    """The subjects of `available` to read after the `subjects` and `exclude` filters."""
    if not available:
        raise DataFormatError(f"{where}: expected at least one subject, got none")
    want = parse_subjects(subjects, "subjects") or []
    drop = parse_subjects(exclude, "exclude_subjects") or []
    for names, option in ((want, "subjects"), (drop, "exclude_subjects")):  # the message names the filter
        unknown = [s for s in names if s not in available]
        if unknown:
            raise ValidationError(
                f"{option}: expected some of {', '.join(available)}, got unknown {', '.join(dict.fromkeys(unknown))}"
            )
    chosen = [s for s in available if (not want or s in want) and s not in drop]  # in the dataset's order
    if not chosen:
        raise ValidationError(
            f"subjects: expected at least one subject left, got none after excluding {', '.join(drop)}"
        )
    return chosen


def parse_subjects(value, name: str = "subjects") -> list[str] | None:
    """Subject labels of a filter (``"01,sub-02"`` or a sequence) without their ``sub-`` prefix; None for None."""
    labels = parse_list(value, name)
    return None if labels is None else [s[4:] if s.startswith("sub-") else s for s in labels]


__all__ = [
    "SUPPORTED_EXTENSIONS",
    "dataset_subjects",
    "parse_subjects",
    "read_bids_file",
    "read_bnci",
    "read_dataset",
    "read_frames",
    "read_mne_file",
    "read_recording",
    "validate_frames",
]
