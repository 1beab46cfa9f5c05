"""Writing a simulated cohort as a BIDS dataset (mne-bids, BrainVision) plus frame logs and ground truth.

Layout::

    OUT/dataset_description.json      "GeneratedBy": [{"Name": "bci-brake simulate", ...}], "Simulated": true
    OUT/README, participants.tsv/json, .bidsignore
    OUT/sub-XX/eeg/sub-XX_task-drive_{eeg.vhdr,eeg.eeg,eeg.vmrk,eeg.json,channels.tsv,events.tsv,...}
    OUT/sub-XX/beh/sub-XX_task-drive_frames.{tsv,json}   simulator frame log, simulator clock
    OUT/derivatives/simulation/truth.json                 true parameters per subject

Everything is deterministic for a given seed: the measurement date is fixed and JSON is written with sorted
keys, so two runs give byte-identical files.
"""

from __future__ import annotations

import datetime
import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__

TASK = "drive"
#: Name in ``dataset_description.json`` ``GeneratedBy`` that marks a dataset as simulated by this package.
GENERATOR_NAME = "bci-brake simulate"
#: Fixed measurement date, so that sidecars and scans.tsv do not depend on when the data were generated.
MEAS_DATE = datetime.datetime(2000, 1, 1, tzinfo=datetime.UTC)
#: Event codes in the .vmrk markers and the ``value`` column of events.tsv.
EVENT_ID = {"lead_brake": 1, "lead_slow": 2, "brake_onset": 3, "emg_onset": 4, "voluntary_brake": 5}

#: Replaces what mne-bids assumes for a BrainVision file (manufacturer, reference) in ``*_eeg.json``.
EEG_SIDECAR = {
    "EEGReference": "none (reference-free simulation)",
    "Manufacturer": "n/a (simulated)",
    "SoftwareFilters": "n/a",
    "TaskDescription": "Follow a lead car at ~100 km/h within 20 m and brake when it brakes (simulated).",
}
FRAMES_SIDECAR = {
    "Description": "Driving-simulator frame log on the simulator's own clock. Map to EEG time with "
    "t_eeg = t_sim * (1 + drift_ppm * 1e-6) + offset_s (true values in derivatives/simulation/truth.json).",
    "SamplingFrequency": None,
    "frame": {"Description": "Frame index, from 0"},
    "t_sim": {"Description": "Logged frame time on the simulator clock (includes timestamp jitter)", "Units": "s"},
    "brake": {"Description": "Brake pedal position (0 released, 1 fully pressed)", "Units": "n/a"},
    "throttle": {"Description": "Gas pedal position (0 released, 1 fully pressed)", "Units": "n/a"},
    "steer": {"Description": "Steering wheel position (-1 full left, 1 full right)", "Units": "n/a"},
    "speed": {"Description": "Own car speed", "Units": "m/s"},
    "lead_brake_light": {"Description": "Lead car brake lights on (1) or off (0)"},
    "trigger": {"Description": "1 on the frame where a lead_brake (emergency) started; the same trigger is the "
                "lead_brake event in the EEG"},
}  # fmt: skip


def subject_label(index: int) -> str:
    """BIDS subject label of the 0-based subject `index` (``0`` → ``"01"``)."""
    return f"{index + 1:02d}"


def write_subject(root: Path, subject: str, raw, frames: pd.DataFrame, frame_rate: float) -> Path:
    """Write one subject's recording (BrainVision via mne-bids) and frame log under `root`.

    Parameters
    ----------
    root : Path
        BIDS root (a per-subject staging root when subjects are written in parallel).
    subject : str
        Subject label without ``sub-``.
    raw : mne.io.RawArray
        The recording, annotations = events, ``info["bads"]`` = bad channels.
    frames : pandas.DataFrame
        Frame log (:data:`~bci_brake.recording.FRAME_COLUMNS`).
    frame_rate : float
        Nominal frame rate in Hz (for the sidecar).

    Returns
    -------
    Path
        The written ``.vhdr`` file.
    """
    import mne_bids

    bids_path = mne_bids.BIDSPath(subject=subject, task=TASK, datatype="eeg", root=root)
    with warnings.catch_warnings():
        # pybv warns that BrainVision has no unit for the pedal channels; they keep their values (unit n/a).
        warnings.filterwarnings("ignore", message=".*non-voltage units.*")
        mne_bids.write_raw_bids(raw, bids_path, event_id=EVENT_ID, format="BrainVision", allow_preload=True,
                                overwrite=True, verbose=False)  # fmt: skip
    mne_bids.update_sidecar_json(bids_path.copy().update(suffix="eeg", extension=".json"), EEG_SIDECAR,
                                 verbose=False)  # fmt: skip
    beh = root / f"sub-{subject}" / "beh"
    beh.mkdir(parents=True, exist_ok=True)
    stem = f"sub-{subject}_task-{TASK}_frames"
    frames.to_csv(beh / f"{stem}.tsv", sep="\t", index=False, lineterminator="\n")
    _write_json(beh / f"{stem}.json", {**FRAMES_SIDECAR, "SamplingFrequency": frame_rate})
    return bids_path.fpath


def merge_staged_subject(stage: Path, root: Path, subject: str) -> None:
    """Move ``sub-XX`` from a staging root into `root` and append its participants row, then drop `stage`."""
    shutil.move(str(stage / f"sub-{subject}"), str(root / f"sub-{subject}"))
    rows = pd.read_csv(stage / "participants.tsv", sep="\t", dtype=str, keep_default_na=False)
    target = root / "participants.tsv"
    if target.exists():
        rows = pd.concat([pd.read_csv(target, sep="\t", dtype=str, keep_default_na=False), rows])
    else:
        shutil.copy(stage / "participants.json", root / "participants.json")
    rows.sort_values("participant_id").to_csv(target, sep="\t", index=False, lineterminator="\n")
    shutil.rmtree(stage)


def write_dataset_files(root: Path, params: dict, truth: dict) -> None:
    """Write README, .bidsignore, truth.json and, last, dataset_description.json (the completeness mark)."""
    (root / "README").write_text(_readme(params), encoding="utf-8")
    (root / ".bidsignore").write_text("*_frames.tsv\n*_frames.json\n", encoding="utf-8")
    deriv = root / "derivatives" / "simulation"
    deriv.mkdir(parents=True, exist_ok=True)
    _write_json(deriv / "dataset_description.json", _description(params, derivative=True))
    _write_json(deriv / "truth.json", truth)
    _write_json(root / "dataset_description.json", _description(params, derivative=False))


def is_simulated_dataset(root: Path) -> bool:
    """True when `root` holds a complete dataset written by :func:`bci_brake.simulate`."""
    desc = Path(root) / "dataset_description.json"
    try:
        meta = json.loads(desc.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if not isinstance(meta, dict) or not isinstance(meta.get("GeneratedBy"), list):  # a foreign description
        return False
    return bool(meta.get("Simulated")) and any(isinstance(g, dict) and g.get("Name") == GENERATOR_NAME
                                               for g in meta["GeneratedBy"])


def _description(params: dict, derivative: bool) -> dict:
    generator = {
        "Name": GENERATOR_NAME,
        "Version": __version__,
        "Description": "Simulated EEG, EOG, EMG, pedals and simulator frames of an emergency-braking driving "
        "task; parameters: " + ", ".join(f"{k}={v}" for k, v in params.items()),
    }
    return {
        "Name": "bci-brake simulated emergency-braking cohort" + (" (ground truth)" if derivative else ""),
        "BIDSVersion": "1.9.0",
        "DatasetType": "derivative" if derivative else "raw",
        "License": "CC0",
        "Authors": ["bci-brake"],
        "GeneratedBy": [generator],
        "Simulated": True,
    }


def _readme(params: dict) -> str:
    lines = [
        "bci-brake simulated emergency-braking cohort",
        "=============================================",
        "",
        "SIMULATED DATA: no human was recorded. Generated by `bci-brake simulate` "
        f"(bci-brake {__version__}) with " + ", ".join(f"{k}={v}" for k, v in params.items()) + ".",
        "",
        "Task: follow a lead car at ~100 km/h; it brakes suddenly (lead_brake), slows gently (lead_slow), and the",
        "driver sometimes brakes on their own (voluntary_brake). 60 EEG channels (10-05 names), vEOG, hEOG, leg EMG,",
        "brake and gas pedal positions and the lead car's brake light (0..1, unit n/a).",
        "",
        "sub-XX/beh/*_frames.tsv: simulator frame log on the simulator clock;",
        "t_eeg = t_sim * (1 + drift_ppm * 1e-6) + offset_s.",
        "derivatives/simulation/truth.json: true clock offsets/drifts, reaction times, component amplitudes and",
        "latencies, dipoles, bad channels and every trial.",
        "",
    ]
    return "\n".join(lines)


def _write_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n", encoding="utf-8")


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
