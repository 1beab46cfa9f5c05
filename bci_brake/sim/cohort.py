"""Simulating a cohort: per-subject random streams, parallel generation, an atomic BIDS dataset."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from ..channels import AUX_TYPES, EEG_60
from ..threads import fixed_blas, usable_cores
from ..validation import ValidationError, check_flag, check_output_dir, check_path
from . import bids_writer
from .physiology import Physiology, Signals, draw_physiology, synthesize
from .scenario import FRAME_RATE, MIN_DURATION_S, Scenario, simulate_scenario

MAX_SUBJECTS = 99
MINUTES_RANGE = (MIN_DURATION_S / 60.0, 120.0)
SFREQ_RANGE = (100.0, 1000.0)
LINE_FREQS = (50.0, 60.0)
#: One subject in this many is a "hard" subject (low SNR); which ones depends on the seed only.
HARD_EVERY = 6


@dataclass
class SubjectData:
    """One simulated subject, ready to be written."""

    subject: str
    raw: object  # mne.io.RawArray
    frames: pd.DataFrame
    truth: dict


def check_params(subjects, minutes, sfreq, seed, line_freq, n_jobs) -> dict:
    """Validate :func:`simulate`'s parameters and return them normalised (ints and floats).

    Raises
    ------
    ValidationError
        With a message naming the parameter, the expected range and the value given.
    """

    def number(value, name, kind):
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise ValidationError(f"{name}: expected a number, got {value!r}")
        if isinstance(value, int | np.integer):  # any size: a seed may exceed 64 bits, range checks follow
            digits = sys.get_int_max_str_digits()
            if digits and abs(int(value)) >= 10**digits:  # unprintable: the messages below, README and truth.json
                raise ValidationError(f"{name}: expected a number of at most {digits} digits, got an integer of more")
            if kind is float and abs(value) > 1e300:
                raise ValidationError(f"{name}: expected a finite number, got {value!r}")
            return kind(value)
        if not np.isfinite(value) or (kind is int and float(value) != int(value)):
            raise ValidationError(f"{name}: expected {'an integer' if kind is int else 'a finite number'}, "
                                  f"got {value!r}")  # fmt: skip
        return kind(value)

    subjects = number(subjects, "subjects", int)
    if not 1 <= subjects <= MAX_SUBJECTS:
        raise ValidationError(f"subjects: expected 1 to {MAX_SUBJECTS}, got {subjects}")
    minutes = number(minutes, "minutes", float)
    if not MINUTES_RANGE[0] <= minutes <= MINUTES_RANGE[1]:
        # 1 min holds one or two emergencies, not "a few": the message names the stimulus rate instead
        raise ValidationError(f"minutes: expected {MINUTES_RANGE[0]:g} to {MINUTES_RANGE[1]:g} (a stimulus every "
                              f"~31 s), got {_exact(minutes)}")  # fmt: skip
    sfreq = number(sfreq, "sfreq", float)
    if not SFREQ_RANGE[0] <= sfreq <= SFREQ_RANGE[1]:
        raise ValidationError(f"sfreq: expected {SFREQ_RANGE[0]:g} to {SFREQ_RANGE[1]:g} Hz, got {_exact(sfreq)} Hz")
    seed = number(seed, "seed", int)
    if seed < 0:
        raise ValidationError(f"seed: expected a non-negative integer, got {seed}")
    line_freq = number(line_freq, "line_freq", float)
    if line_freq not in LINE_FREQS:
        raise ValidationError(f"line_freq: expected 50 or 60 Hz, got {_exact(line_freq)}")
    n_jobs = number(n_jobs, "n_jobs", int)
    if n_jobs < 1 and n_jobs != -1:
        raise ValidationError(f"n_jobs: expected a positive integer or -1 (all cores), got {n_jobs}")
    return dict(subjects=subjects, minutes=minutes, sfreq=sfreq, seed=seed, line_freq=line_freq, n_jobs=n_jobs)


def _exact(value: float) -> str:
    """`value` as ``:g`` writes it where that is exact, else in full: 0.9999999 is not "1", inside the range."""
    text = f"{value:g}"
    return text if float(text) == value else repr(value)


def subject_streams(seed: int, index: int) -> list[np.random.Generator]:
    """Independent generators (scenario, physiology, signals, frames) of the 0-based subject `index`.

    They depend on (`seed`, `index`) only, so a subject is the same whatever the cohort size or n_jobs.
    """
    children = np.random.SeedSequence(seed, spawn_key=(index,)).spawn(4)
    return [np.random.default_rng(c) for c in children]


def hard_subjects(seed: int, n_subjects: int) -> list[int]:
    """0-based indices of the low-SNR subjects: every :data:`HARD_EVERY`-th, at a seed-dependent phase."""
    phase = int(np.random.default_rng(np.random.SeedSequence(seed)).integers(HARD_EVERY))
    return [i for i in range(n_subjects) if i % HARD_EVERY == phase]


@fixed_blas()  # OpenBLAS's results depend on its thread count: the same bytes in any process
def simulate_subject(index: int, seed: int, minutes: float, sfreq: float, line_freq: float,
                     hard: bool) -> SubjectData:
    """Simulate one subject: scenario, physiology, signals, frame log and truth.

    Parameters
    ----------
    index : int
        0-based subject index (subject label ``index + 1``).
    seed : int
        Cohort seed.
    minutes : float
        Recording length.
    sfreq, line_freq : float
        EEG sampling rate and mains frequency (Hz).
    hard : bool
        Low-SNR subject.
    """
    rng_scen, rng_phys, rng_sig, rng_frames = subject_streams(seed, index)
    scen = simulate_scenario(rng_scen, minutes * 60.0, sfreq)
    phys = draw_physiology(rng_phys, hard)
    sig = synthesize(phys, scen, sfreq, line_freq, rng_sig)
    raw = _raw(scen, sig, phys, sfreq, line_freq)
    frames = scen.frames(rng_frames)
    return SubjectData(bids_writer.subject_label(index), raw, frames, _truth(scen, phys, sig))


def _raw(scen: Scenario, sig: Signals, phys: Physiology, sfreq: float, line_freq: float):
    """Assemble the MNE recording: 60 EEG + aux channels (volts; pedals and light in [0, 1]), events, bads."""
    import mne

    n = sig.eeg.shape[1]
    t = np.arange(n) / sfreq
    aux = {"vEOG": sig.veog, "hEOG": sig.heog, "EMG": sig.emg,
           "brake": scen.brake(t), "gas": scen.gas(t), "lead_brake": scen.lead_light(t)}  # fmt: skip
    data = np.vstack([sig.eeg, np.stack([aux[name] for name in AUX_TYPES])])
    info = mne.create_info([*EEG_60, *AUX_TYPES], sfreq, ["eeg"] * len(EEG_60) + list(AUX_TYPES.values()))
    raw = mne.io.RawArray(data, info, verbose="error")
    raw.set_montage("standard_1005", verbose="error")
    raw.set_meas_date(bids_writer.MEAS_DATE)
    raw.info["line_freq"] = line_freq
    raw.info["bads"] = sorted(phys.bad_channels)
    ev = events_table(scen, sfreq)
    raw.set_annotations(mne.Annotations(ev["onset"], ev["duration"], ev["trial_type"]))
    return raw


def events_table(scen: Scenario, sfreq: float) -> pd.DataFrame:
    """The recording's events on the EEG clock, onsets and durations on EEG samples.

    Returns
    -------
    pandas.DataFrame
        ``onset`` (s), ``duration`` (s; brake-light, pedal-press or EMG-burst length), ``trial_type``
        (:data:`~bci_brake.sim.bids_writer.EVENT_ID` keys), sorted by onset.
    """
    rows = []
    for trial in scen.trials:
        if trial.kind != "voluntary_brake":
            rows.append((trial.onset_s, trial.light_off_s - trial.trigger_s, trial.kind))
        p = trial.press
        if p is not None:
            press_s = p.below_threshold_s - p.brake_onset_s
            rows.append((p.brake_onset_s, press_s, "brake_onset"))
            rows.append((p.emg_onset_s, p.t_release + 0.2 - p.emg_onset_s, "emg_onset"))
            if trial.kind == "voluntary_brake":
                rows.append((p.brake_onset_s, press_s, "voluntary_brake"))
    ev = pd.DataFrame(rows, columns=["onset", "duration", "trial_type"])
    ev[["onset", "duration"]] = np.round(ev[["onset", "duration"]].to_numpy() * sfreq) / sfreq
    order = ev["trial_type"].map(list(bids_writer.EVENT_ID).index)
    return ev.assign(_order=order).sort_values(["onset", "_order"]).drop(columns="_order").reset_index(drop=True)


def _truth(scen: Scenario, phys: Physiology, sig: Signals) -> dict:
    """Per-subject ground truth (the ``sub-XX`` entry of truth.json)."""
    p300 = {id(t): (lat, amp, bool(lapse))
            for t, lat, amp, lapse in zip(scen.stimuli(), sig.p300_latency_s, sig.p300_uv, sig.lapse)}  # fmt: skip
    trials = []
    for t in scen.trials:
        p = t.press
        lat, amp, lapse = p300.get(id(t), (None, None, None))
        trials.append({
            "type": t.kind,
            "onset_s": round(t.onset_s, 6),
            "frame": t.frame,
            "rt_s": None if t.rt_s is None else round(t.rt_s, 6),
            "brake_onset_s": None if p is None else round(p.brake_onset_s, 6),
            "emg_onset_s": None if p is None else round(p.emg_onset_s, 6),
            "collision": t.collision,
            "p300_latency_s": None if lat is None else round(float(lat), 6),
            "p300_uv": None if amp is None else round(float(amp), 6),
            "lapse": lapse,
        })  # fmt: skip
    return {
        "clock_offset_s": round(scen.clock.offset_s, 9),
        "clock_drift_ppm": round(scen.clock.drift_ppm, 6),
        "frame_jitter_ms": round(scen.clock.jitter_ms, 6),
        "frame_rate_hz": FRAME_RATE,
        "n_frames": scen.n_frames,
        "rt_median_s": round(scen.rt_median_s, 6),
        "snr": round(sig.snr, 6),
        **phys.truth(),
        "trials": trials,
    }


def simulate(out, subjects: int = 12, minutes: float = 10.0, sfreq: float = 200.0, seed: int = 0,
             line_freq: float = 50.0, n_jobs: int = 2, progress: bool = True,
             overwrite: bool = False) -> list[Path]:
    """Simulate an emergency-braking cohort and write it as a BIDS dataset.

    Parameters
    ----------
    out : str or Path
        Dataset root to create. It must not exist (or be empty) unless `overwrite` is True and it holds a
        dataset written by this function.
    subjects : int
        Number of subjects, 1–99.
    minutes : float
        Recording length per subject, 1–120 min (a stimulus every ~31 s).
    sfreq : float
        EEG sampling rate, 100–1000 Hz.
    seed : int
        Non-negative seed; the same seed gives byte-identical files.
    line_freq : float
        Mains frequency, 50 or 60 Hz (omitted from the data when at or above 0.45·sfreq, as an
        anti-aliasing filter would remove it).
    n_jobs : int
        Subjects simulated in parallel (joblib processes); -1 for all cores. Does not change the data.
    progress : bool
        Show a progress bar over subjects.
    overwrite : bool
        Replace an existing simulated dataset at `out`.

    Returns
    -------
    list of Path
        The BrainVision header (``.vhdr``) of each subject, sorted by subject.

    Raises
    ------
    ValidationError
        Parameters out of range, or `out` exists and cannot be replaced.
    """
    from ..atomic import atomic_dir

    params = check_params(subjects, minutes, sfreq, seed, line_freq, n_jobs)
    check_flag(overwrite, "overwrite")  # "no" would be true: overwrite="no" replaced the dataset
    check_flag(progress, "progress")
    # "." or "x/..": the staging sibling must lie outside `out`; a link: the dataset goes where it points
    out = Path(os.path.realpath(check_path(out, "out")))
    _check_target(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    # A sibling of `out` (same file system), swapped in whole: an old dataset stays complete until the swap, and
    # temporaries of killed runs are cleared
    with atomic_dir(out) as staging:
        truth = _simulate_into(staging, params, progress)
        bids_writer.write_dataset_files(staging, _public_params(params), truth)
        _check_target(out, overwrite)  # again: a folder made at `out` during the run is not replaced unasked
    return sorted(out.glob(f"sub-*/eeg/sub-*_task-{bids_writer.TASK}_eeg.vhdr"))


def _public_params(params: dict) -> dict:
    return {k: params[k] for k in ("subjects", "minutes", "sfreq", "seed", "line_freq")}


def _simulate_into(root: Path, params: dict, progress: bool) -> dict:
    """Simulate every subject into `root` (one staging root per subject, merged here); return truth.json."""
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    n = params["subjects"]
    hard = set(hard_subjects(params["seed"], n))
    args = (params["seed"], params["minutes"], params["sfreq"], params["line_freq"])
    jobs = (delayed(_simulate_and_stage)(root / f".stage-{i:02d}", i, *args, i in hard) for i in range(n))
    n_jobs = min(params["n_jobs"] if params["n_jobs"] > 0 else usable_cores(), n)
    results = Parallel(n_jobs=n_jobs, return_as="generator")(jobs) if n_jobs > 1 else map(_call, jobs)
    truth = {"generator": f"{bids_writer.GENERATOR_NAME} {__version__}", **_public_params(params),
             "hard_subjects": [f"sub-{bids_writer.subject_label(i)}" for i in sorted(hard)]}  # fmt: skip
    for subject, subject_truth in tqdm(results, total=n, desc="simulating", unit="subject", disable=not progress):
        bids_writer.merge_staged_subject(root / f".stage-{int(subject) - 1:02d}", root, subject)
        truth[f"sub-{subject}"] = subject_truth
    return truth


def _call(job):
    fn, args, kwargs = job
    return fn(*args, **kwargs)


def _simulate_and_stage(stage: Path, index: int, seed: int, minutes: float, sfreq: float, line_freq: float,
                        hard: bool) -> tuple[str, dict]:
    sub = simulate_subject(index, seed, minutes, sfreq, line_freq, hard)
    bids_writer.write_subject(stage, sub.subject, sub.raw, sub.frames, FRAME_RATE)
    return sub.subject, sub.truth


def _check_target(out: Path, overwrite: bool) -> None:
    check_output_dir(out)
    cwd = Path.cwd()
    if cwd == out or out in cwd.parents:  # replaced as a whole: the shell would be left in a deleted folder
        raise ValidationError(f"out: expected a folder outside the current directory, got {out} (which holds it); "
                              "name a new folder, e.g. data/sim")
    if not out.exists():
        return
    if not any(out.iterdir()):
        return
    # first: for another folder, the advice to pass --overwrite led to this refusal
    if not bids_writer.is_simulated_dataset(out):
        raise ValidationError(f"out: refusing to replace {out}: it is not a dataset written by bci-brake simulate; "
                              "name a new or empty folder")
    if not overwrite:
        raise ValidationError(f"out: {out} already exists; pass overwrite=True (CLI: --overwrite) to replace it")
