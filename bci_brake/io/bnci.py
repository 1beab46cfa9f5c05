"""BNCI Horizon 2020 "Emergency braking during simulated driving" (MOABB ``BNCI2016_002``, Haufe et al. 2011).

One MATLAB v7.3 file (HDF5) per subject, ``VPae.mat`` ...; the subject id is the file stem. Layout as h5py
shows it (MATLAB writes arrays transposed, so MATLAB's ``n_samples × 69`` ``cnt.x`` is ``(69, n_samples)``):

- ``cnt/clab``: cell of 69 channel names (object references to uint16 char arrays), ``cnt/fs``: 200 Hz,
  ``cnt/x``: samples. Order: EOGv, Fp1, Fp2, AF3, AF4, EOGh, 55 further EEG channels ... O2, EMGf, lead_gas,
  lead_brake, dist_to_lead, wheel_X, wheel_Y, gas, brake.
- ``mrk/time``: marker times in ms from the first sample; ``mrk/y``: one-hot classes, ``(n_events, 5)``;
  ``mrk/className``: car_normal, car_brake, car_hold, car_collision, react_emg; ``mrk/event/react``: ms.
- ``mnt``: the study's 2-D/3-D electrode positions; not used, positions come from the standard 10-05 montage
  by name so that every reader places electrodes the same way.

Conversions (documented because they are choices):

- Biosignals (EEG, EOG, EMG) are stored in µV (BBCI toolbox convention, also assumed by MOABB's loader) and
  converted to volts; the driving signals are left in their units.
- Names: EOGv → vEOG, EOGh → hEOG (eog), EMGf → EMG (emg); all driving signals are misc. The pedals and the
  lead car's brake signal (``brake``, ``gas``, ``lead_brake``) are rescaled to [0, 1] by their min/max when
  they leave that range, as :class:`~bci_brake.recording.Recording` promises pedal positions in [0, 1]
  (the full-scale value is not documented, so this assumes each signal reaches its rest and full
  positions during a 45-min block); the original ranges are kept in ``meta["pedal_ranges"]``.
- Marker classes: car_brake → ``lead_brake``, react_emg → ``emg_onset``, car_collision → ``collision``,
  car_hold and car_normal keep their names; ``rt_s`` holds ``event.react`` in seconds. ``brake_onset`` is
  derived from the ``brake`` pedal (:func:`bci_brake.events.pedal_onsets`).
- The 59 EEG channels are not the product's 60-channel layout (no Fpz, PO5, PO6; extra P9, P10); use
  :func:`~bci_brake.channels.pick_layout` with ``interpolate_missing=True`` to map them onto it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..recording import Recording
from ..validation import DataFormatError, check_unique, describe_exception
from .mne_formats import events_frame, recording_from_raw, rescale_pedals

#: ``mrk.className`` → trial_type.
CLASS_TO_TRIAL_TYPE = {
    "car_brake": "lead_brake",
    "react_emg": "emg_onset",
    "car_collision": "collision",
    "car_hold": "car_hold",
    "car_normal": "car_normal",
}
#: File name → product name of the aux channels.
AUX_RENAME = {"EOGv": "vEOG", "EOGh": "hEOG", "EMGf": "EMG"}
#: Driving signals stored with the EEG (typed misc).
DRIVING_CHANNELS = ("lead_gas", "lead_brake", "dist_to_lead", "wheel_X", "wheel_Y", "gas", "brake")
_MAT5_MAGIC = b"MATLAB 5.0 MAT-file"


def find_bnci_files(folder) -> dict[str, Path]:
    """Subject id (file stem) → path of each ``*.mat`` file in `folder`, sorted by subject."""
    return {p.stem: p for p in sorted(Path(folder).iterdir()) if p.suffix.lower() == ".mat" and p.is_file()}


def read_bnci(path) -> Recording:
    """Read one BNCI2016_002 subject file.

    Parameters
    ----------
    path : str or Path
        ``VPxx.mat`` (MATLAB v7.3).

    Returns
    -------
    Recording
        59 EEG channels (V), vEOG/hEOG (V, eog), EMG (V, emg), the driving signals (misc), 200 Hz; events
        as in the module notes; ``subject`` is the file stem.

    Raises
    ------
    DataFormatError
        Missing, empty, truncated, non-HDF5 (including MATLAB v5) file, a layout other than the one above, a
        sampling rate that is not a positive number, a marker time that is not finite, or a
        ``mrk/event/react`` of another length than ``mrk/time``.
    ChannelError
        A channel label the file holds twice.
    """
    import mne

    path = Path(path)
    clab, sfreq, x, events = _read_mat(path)
    if not (np.isfinite(sfreq) and sfreq > 0):
        raise DataFormatError(f"{path}: expected a positive finite sampling rate in cnt/fs, got {sfreq:g}")
    check_unique(clab, what=f"{path} channels (cnt/clab)")  # RawArray would rename a repeat Fp1-0, Fp1-1
    ch_names = [AUX_RENAME.get(n, n) for n in clab]
    types = ["misc" if n in DRIVING_CHANNELS else "eog" if n.endswith("EOG") else "emg" if n == "EMG" else "eeg"
             for n in ch_names]  # fmt: skip
    scale = np.array([1.0 if t == "misc" else 1e-6 for t in types])  # µV → V for the biosignals
    np.multiply(x, scale[:, np.newaxis], out=x)  # in place: x is the file's full data
    ranges = rescale_pedals(x, ch_names)
    raw = mne.io.RawArray(x, mne.create_info(ch_names, sfreq, types), verbose="error")
    return recording_from_raw(
        raw,
        events,
        source=str(path),
        subject=path.stem,
        meta={"dataset": "BNCI2016_002", "pedal_ranges": ranges},
    )


def _read_mat(path: Path):
    """Channel names, sampling rate (Hz), data (n_channels, n_samples) in file units, and the events."""
    import h5py

    if not path.is_file():
        raise DataFormatError(f"{path}: BNCI file not found")
    if path.stat().st_size == 0:
        raise DataFormatError(f"{path}: expected a MATLAB v7.3 file, got an empty file (0 bytes)")
    if not h5py.is_hdf5(path):
        with open(path, "rb") as f:
            head = f.read(len(_MAT5_MAGIC))
        got = "a MATLAB v5/v7 MAT-file (re-save with save -v7.3)" if head == _MAT5_MAGIC else "a non-HDF5 file"
        raise DataFormatError(f"{path}: expected a MATLAB v7.3 (HDF5) BNCI2016_002 file, got {got}")
    try:
        with h5py.File(path, "r") as f:
            missing = [k for k in ("cnt/clab", "cnt/fs", "cnt/x", "mrk/time", "mrk/y", "mrk/className") if k not in f]
            if missing:
                raise DataFormatError(
                    f"{path}: expected the BNCI2016_002 layout (cnt, mrk), got no {', '.join(missing)}"
                )
            clab = _cellstr(f, f["cnt/clab"])
            sfreq = float(np.asarray(f["cnt/fs"]).ravel()[0])
            x = _channels_first(np.asarray(f["cnt/x"], dtype=np.float64), len(clab), path)
            events = _markers(f, path)
    except DataFormatError:
        raise
    except (OSError, KeyError, ValueError, TypeError, IndexError) as exc:  # truncated/corrupt HDF5
        raise DataFormatError(
            f"{path}: cannot read BNCI2016_002 file, truncated or corrupt? ({describe_exception(exc)})"
        ) from None
    return clab, sfreq, x, events


def _cellstr(f, dataset) -> list[str]:
    """A MATLAB cell array of char: object references to uint16 code-unit arrays."""
    return ["".join(map(chr, np.asarray(f[ref]).ravel())) for ref in np.asarray(dataset).ravel()]


def _channels_first(x: np.ndarray, n_channels: int, path: Path) -> np.ndarray:
    if x.ndim != 2 or n_channels not in x.shape:
        raise DataFormatError(f"{path}: expected cnt/x with {n_channels} channels, got shape {x.shape}")
    # h5py shows MATLAB's (n_samples, n_channels) as (n_channels, n_samples); accept either orientation
    return x if x.shape[0] == n_channels else np.ascontiguousarray(x.T)


def _markers(f, path: Path):
    classes = _cellstr(f, f["mrk/className"])
    time_ms = np.asarray(f["mrk/time"], dtype=float).ravel()
    y = np.asarray(f["mrk/y"], dtype=float)
    if y.ndim != 2 or len(classes) not in y.shape:
        raise DataFormatError(f"{path}: expected mrk/y with {len(classes)} classes, got shape {y.shape}")
    if y.shape[1] != len(classes):
        y = y.T
    if y.shape[0] != time_ms.size:
        raise DataFormatError(f"{path}: expected {time_ms.size} rows in mrk/y (one per marker), got {y.shape[0]}")
    has_class = y.max(axis=1) > 0
    bad = np.flatnonzero(has_class & ~np.isfinite(time_ms))
    if bad.size:  # as events.tsv onsets: a NaN stimulus left no normal driving after the last event
        raise DataFormatError(f"{path}: expected a finite time in ms for every marker in mrk/time, got "
                              f"{time_ms[bad[0]]:g} for marker {bad[0] + 1} ({bad.size} such markers)")
    names = np.array([CLASS_TO_TRIAL_TYPE.get(c, c) for c in classes], dtype=object)
    labels = names[np.argmax(y, axis=1)]
    react = None
    # MATLAB v7.3 writes an empty field as its two dimensions, flagged MATLAB_empty: no reaction times
    if "mrk/event/react" in f and not f["mrk/event/react"].attrs.get("MATLAB_empty", 0):
        react = np.asarray(f["mrk/event/react"], dtype=float).ravel()
    extra = {}
    if react is not None:
        if react.size != time_ms.size:  # which marker each value belongs to is unknown: rt_s was dropped
            raise DataFormatError(f"{path}: expected {time_ms.size} values in mrk/event/react (one per marker), got "
                                  f"{react.size}")
        extra["rt_s"] = react[has_class] / 1000.0
    onset = time_ms[has_class] / 1000.0
    return events_frame(onset, np.zeros(onset.size), labels[has_class], **extra)
