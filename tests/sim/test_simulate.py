"""The simulated cohort: BIDS layout, events vs pedals, clocks, physiology, reproducibility, CLI and demo."""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bci_brake.channels import AUX_TYPES, EEG_60
from bci_brake.recording import FRAME_COLUMNS, TRIAL_TYPES
from bci_brake.sim import bids_writer, cohort, is_simulated_dataset, simulate
from bci_brake.sim.scenario import BRAKE_THRESHOLD, FRAME_RATE, simulate_scenario
from bci_brake.validation import ValidationError

SFREQ = 200.0
SUBJECTS = ("01", "02", "03")


# ------------------------------------------------------------------------------------------------ helpers
def _read_raw(root: Path, subject: str):
    import mne_bids

    bids_path = mne_bids.BIDSPath(subject=subject, task="drive", datatype="eeg", root=root)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # aux channels have no positions
        raw = mne_bids.read_raw_bids(bids_path, verbose="error")
    return raw.load_data(verbose="error")


def _events(root: Path, subject: str) -> pd.DataFrame:
    return pd.read_csv(root / f"sub-{subject}" / "eeg" / f"sub-{subject}_task-drive_events.tsv", sep="\t")


def _frames(root: Path, subject: str) -> pd.DataFrame:
    return pd.read_csv(root / f"sub-{subject}" / "beh" / f"sub-{subject}_task-drive_frames.tsv", sep="\t")


def _truth(root: Path) -> dict:
    return json.loads((root / "derivatives" / "simulation" / "truth.json").read_text())


def _onsets(ev: pd.DataFrame, kind: str) -> np.ndarray:
    return ev.loc[ev["trial_type"] == kind, "onset"].to_numpy()


def _rising_edges(x: np.ndarray, threshold: float) -> np.ndarray:
    """Sample indices of the first sample above `threshold` after one at or below it."""
    return np.flatnonzero((x[1:] > threshold) & (x[:-1] <= threshold)) + 1


def _file_hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}  # fmt: skip


def _epochs_uv(raw, onsets_s, tmin=-0.2, tmax=0.6, ch="Pz"):
    """Baseline-corrected single-channel epochs in µV, shape (n, n_times), and their times (s)."""
    x = raw.get_data(picks=[ch])[0] * 1e6
    sfreq = raw.info["sfreq"]
    offs = np.arange(int(round(tmin * sfreq)), int(round(tmax * sfreq)) + 1)
    idx = np.round(np.asarray(onsets_s) * sfreq).astype(int)[:, None] + offs
    ep = x[idx]
    return ep - ep[:, offs < 0].mean(axis=1, keepdims=True), offs / sfreq


def _normal_onsets(ev: pd.DataFrame, duration_s: float, margin_s: float = 3.0, step_s: float = 1.0) -> np.ndarray:
    """Normal-driving instants: a grid, every epoch at least `margin_s` from any event."""
    grid = np.arange(5.0, duration_s - 5.0, step_s)
    d = np.min(np.abs(grid[:, None] - ev["onset"].to_numpy()[None]), axis=1)
    return grid[d >= margin_s + 1.0]


# ------------------------------------------------------------------------------------------- BIDS layout
def test_bids_dataset_is_readable_with_60_positioned_eeg_channels(sim_dataset):
    paths = sorted(sim_dataset.glob("sub-*/eeg/*_eeg.vhdr"))
    assert [p.parent.parent.name for p in paths] == [f"sub-{s}" for s in SUBJECTS]
    truth = _truth(sim_dataset)
    for subject in SUBJECTS:
        raw = _read_raw(sim_dataset, subject)
        assert raw.info["sfreq"] == SFREQ
        assert raw.ch_names == [*EEG_60, *AUX_TYPES]
        types = dict(zip(raw.ch_names, raw.get_channel_types()))
        assert all(types[c] == "eeg" for c in EEG_60)
        assert {c: types[c] for c in AUX_TYPES} == AUX_TYPES
        pos = np.array([raw.info["chs"][raw.ch_names.index(c)]["loc"][:3] for c in EEG_60])
        assert np.isfinite(pos).all() and (np.linalg.norm(pos, axis=1) > 0.05).all()
        assert sorted(raw.info["bads"]) == sorted(truth[f"sub-{subject}"]["bad_channels"])
        assert 1 <= len(raw.info["bads"]) <= 2
        assert raw.n_times == int(3 * 60 * SFREQ)


def test_bad_channels_are_flat_or_noisy_as_marked(sim_dataset):
    truth = _truth(sim_dataset)
    for subject in SUBJECTS:
        raw = _read_raw(sim_dataset, subject)
        x = raw.get_data(picks=list(EEG_60))
        x = x - x.mean(axis=1, keepdims=True)
        sd = np.diff(x, axis=1).std(axis=1)  # sample-to-sample change: insensitive to slow drifts
        typical = np.median(sd)
        for ch, kind in truth[f"sub-{subject}"]["bad_channels"].items():
            ratio = sd[EEG_60.index(ch)] / typical
            assert ratio < 0.1 if kind == "flat" else ratio > 3, (subject, ch, kind, ratio)


def test_channels_tsv_marks_the_bad_channels(sim_dataset):
    truth = _truth(sim_dataset)
    for subject in SUBJECTS:
        ch = pd.read_csv(sim_dataset / f"sub-{subject}" / "eeg" / f"sub-{subject}_task-drive_channels.tsv", sep="\t")
        bad = sorted(ch.loc[ch["status"] == "bad", "name"])
        assert bad == sorted(truth[f"sub-{subject}"]["bad_channels"])


def test_dataset_says_it_is_simulated(sim_dataset):
    desc = json.loads((sim_dataset / "dataset_description.json").read_text())
    assert desc["Simulated"] is True
    assert desc["GeneratedBy"][0]["Name"] == "bci-brake simulate"
    assert "SIMULATED DATA" in (sim_dataset / "README").read_text()
    assert is_simulated_dataset(sim_dataset)
    sidecar = json.loads((sim_dataset / "sub-01" / "eeg" / "sub-01_task-drive_eeg.json").read_text())
    assert sidecar["PowerLineFrequency"] == 50


def test_written_signals_equal_the_simulated_ones(sim_dataset):
    """BrainVision keeps EEG to float32 precision and the pedal/light channels (unit n/a) exact to < 1e-3."""
    sub = cohort.simulate_subject(0, 0, 3.0, SFREQ, 50.0, 0 in cohort.hard_subjects(0, 3))
    raw = _read_raw(sim_dataset, "01")
    mem = sub.raw.get_data()
    disk = raw.get_data()
    for name in ("brake", "gas", "lead_brake"):
        i = raw.ch_names.index(name)
        assert np.max(np.abs(disk[i] - mem[i])) < 1e-3
        assert disk[i].min() >= 0 and disk[i].max() <= 1
    eeg = slice(0, len(EEG_60))
    np.testing.assert_allclose(disk[eeg], mem[eeg], rtol=1e-5, atol=1e-11)


# ----------------------------------------------------------------------------------------------- events
def test_events_have_the_five_trial_types_and_all_of_them_in_the_cohort(sim_dataset):
    seen = set()
    for subject in SUBJECTS:
        ev = _events(sim_dataset, subject)
        assert set(ev["trial_type"]) <= set(TRIAL_TYPES)
        assert (np.diff(ev["onset"].to_numpy()) >= 0).all()
        seen |= set(ev["trial_type"])
        assert (ev["trial_type"] == "lead_brake").sum() >= 2
    assert seen == set(TRIAL_TYPES)


def test_brake_onsets_are_where_the_pedal_crosses_its_threshold(sim_dataset):
    for subject in SUBJECTS:
        raw, ev = _read_raw(sim_dataset, subject), _events(sim_dataset, subject)
        brake = raw.get_data(picks=["brake"])[0]
        crossings = _rising_edges(brake, BRAKE_THRESHOLD) / SFREQ
        onsets = _onsets(ev, "brake_onset")
        assert len(crossings) == len(onsets) > 0
        np.testing.assert_allclose(onsets, crossings, atol=0.010)
        # every press has an EMG onset 50–100 ms earlier (± one sample of marker rounding)
        lead = onsets - _onsets(ev, "emg_onset")
        assert ((lead > 0.045) & (lead < 0.105)).all(), lead
        # voluntary brakes are presses of their own
        vol = _onsets(ev, "voluntary_brake")
        assert np.isin(np.round(vol * SFREQ), np.round(onsets * SFREQ)).all()


def test_lead_brake_light_turns_on_at_the_stimulus_markers(sim_dataset):
    for subject in SUBJECTS:
        raw, ev = _read_raw(sim_dataset, subject), _events(sim_dataset, subject)
        light = raw.get_data(picks=["lead_brake"])[0]
        assert set(np.unique(light)) <= {0.0, 1.0}
        stim = np.sort(np.r_[_onsets(ev, "lead_brake"), _onsets(ev, "lead_slow")])
        np.testing.assert_allclose(_rising_edges(light, 0.5) / SFREQ, stim, atol=1.01 / SFREQ)


def test_gas_is_released_before_braking(sim_dataset):
    for subject in SUBJECTS:
        raw, ev = _read_raw(sim_dataset, subject), _events(sim_dataset, subject)
        gas = raw.get_data(picks=["gas"])[0]
        at_brake = gas[np.round(_onsets(ev, "brake_onset") * SFREQ).astype(int)]
        assert (at_brake < 0.05).all()
        assert np.median(gas) > 0.4  # mostly on


# ------------------------------------------------------------------------------------------ frames, clock
def test_frames_log_columns_and_rate(sim_dataset):
    for subject in SUBJECTS:
        frames = _frames(sim_dataset, subject)
        assert list(frames.columns) == list(FRAME_COLUMNS)
        assert (frames["frame"].to_numpy() == np.arange(len(frames))).all()
        dt = np.diff(frames["t_sim"].to_numpy())
        assert (dt > 0).all() and abs(np.median(dt) - 1 / FRAME_RATE) < 1e-3
        assert set(frames["trigger"].unique()) <= {0, 1} and set(frames["lead_brake_light"].unique()) <= {0, 1}
        assert frames["speed"].max() == pytest.approx(100 / 3.6, abs=0.01)
        assert frames["speed"].min() > 5
        sidecar_path = sim_dataset / f"sub-{subject}" / "beh" / f"sub-{subject}_task-drive_frames.json"
        sidecar = json.loads(sidecar_path.read_text())
        assert set(FRAME_COLUMNS) <= set(sidecar) and sidecar["SamplingFrequency"] == FRAME_RATE


def test_trigger_frames_map_onto_the_lead_brake_markers_through_the_clock_model(sim_dataset):
    truth = _truth(sim_dataset)
    for subject in SUBJECTS:
        t = truth[f"sub-{subject}"]
        frames, ev = _frames(sim_dataset, subject), _events(sim_dataset, subject)
        assert 0.5 <= t["clock_offset_s"] <= 3.0 and abs(t["clock_drift_ppm"]) <= 50
        t_sim = frames.loc[frames["trigger"] == 1, "t_sim"].to_numpy()
        t_eeg = t_sim * (1 + t["clock_drift_ppm"] * 1e-6) + t["clock_offset_s"]
        err = t_eeg - _onsets(ev, "lead_brake")
        assert np.abs(err).max() < 0.008 and np.sqrt(np.mean(err**2)) < 0.004, err
        # the frame log lies inside the EEG recording
        all_eeg = frames["t_sim"].to_numpy() * (1 + t["clock_drift_ppm"] * 1e-6) + t["clock_offset_s"]
        assert all_eeg[0] > 0 and all_eeg[-1] < 3 * 60


def test_frame_pedal_agrees_with_the_eeg_pedal_channel(sim_dataset):
    truth = _truth(sim_dataset)
    for subject in SUBJECTS:
        t = truth[f"sub-{subject}"]
        raw, frames = _read_raw(sim_dataset, subject), _frames(sim_dataset, subject)
        t_eeg = frames["t_sim"].to_numpy() * (1 + t["clock_drift_ppm"] * 1e-6) + t["clock_offset_s"]
        for eeg_name, frame_name in (("brake", "brake"), ("gas", "throttle")):
            eeg = np.interp(t_eeg, raw.times, raw.get_data(picks=[eeg_name])[0])
            diff = np.abs(eeg - frames[frame_name].to_numpy())
            assert np.percentile(diff, 99.5) < 0.05 and diff.max() < 0.1, (subject, frame_name, diff.max())
        pressed = frames["brake"].to_numpy() > 0.5
        speed = frames["speed"].to_numpy()
        assert speed[pressed].mean() < speed[~pressed].mean() - 2  # braking slows the car


def test_truth_json_schema_and_consistency(sim_dataset):
    truth = _truth(sim_dataset)
    assert truth["seed"] == 0 and truth["sfreq"] == SFREQ and truth["line_freq"] == 50 and truth["minutes"] == 3
    assert truth["generator"].startswith("bci-brake simulate")
    required = {"clock_offset_s", "clock_drift_ppm", "frame_jitter_ms", "rt_median_s", "snr", "hard", "trials",
                "bad_channels", "dipoles", "p300_uv", "p300_latency_s", "p1_uv", "n1_uv", "motor_uv",
                "head_radius_m", "head_circumference_cm", "conductivities_s_per_m", "cap_shift_mm", "cap_yaw_deg",
                "electrodes_m", "head_center_m"}  # fmt: skip
    for subject in SUBJECTS:
        t = truth[f"sub-{subject}"]
        assert required <= set(t)
        assert set(t["dipoles"]) == {"visual_l", "visual_r", "p300", "motor", "alpha_l", "alpha_r", "mu_l", "mu_r"}
        ev = _events(sim_dataset, subject)
        trials = pd.DataFrame(t["trials"])
        for kind in ("lead_brake", "lead_slow"):
            np.testing.assert_allclose(trials.loc[trials["type"] == kind, "onset_s"], _onsets(ev, kind), atol=1e-6)
        answered = trials.dropna(subset=["rt_s"])
        np.testing.assert_allclose(answered["rt_s"], answered["brake_onset_s"] - answered["onset_s"], atol=1e-5)
        assert (trials.loc[trials["type"] == "lead_brake", "rt_s"].notna()).all()
        assert trials["collision"].dtype == bool
        stimuli = trials[trials["type"].isin(["lead_brake", "lead_slow"])]
        assert stimuli["lapse"].isin([True, False]).all()
        assert trials.loc[~trials.index.isin(stimuli.index), "lapse"].isna().all()


# ------------------------------------------------------------------------------------------- behaviour
def _default_cohort_rts() -> np.ndarray:
    """Emergency RTs of the default cohort (12 subjects × 10 min, seed 0), from the scenario streams alone."""
    rts = []
    for i in range(12):
        scen = simulate_scenario(cohort.subject_streams(0, i)[0], 600.0, SFREQ)
        rts += [t.rt_s for t in scen.stimuli("lead_brake")]
    return np.asarray(rts)


def test_default_cohort_reaction_times_match_haufe_2011():
    p5, p50, p95 = np.percentile(_default_cohort_rts(), [5, 50, 95]) * 1e3
    assert abs(p5 - 505) < 60 and abs(p50 - 665) < 60 and abs(p95 - 910) < 60, (p5, p50, p95)


def test_scenario_statistics_on_a_large_pool():
    rts, collisions, kinds, isi = [], [], [], []
    for seed in range(150):
        scen = simulate_scenario(np.random.default_rng(seed), 600.0, SFREQ)
        lead = scen.stimuli("lead_brake")
        rts += [t.rt_s for t in lead]
        collisions += [t.collision for t in lead]
        kinds += [t.kind for t in scen.trials]
        isi += list(np.diff([t.onset_s for t in scen.stimuli()]))
    p5, p50, p95 = np.percentile(rts, [5, 50, 95]) * 1e3
    assert abs(p5 - 505) < 20 and abs(p50 - 665) < 20 and abs(p95 - 910) < 25, (p5, p50, p95)
    assert 0.13 < np.mean(collisions) < 0.21
    # collisions follow slow reactions
    assert np.mean(np.asarray(rts)[np.asarray(collisions)]) > np.mean(rts) + 0.1
    share = pd.Series(kinds).value_counts(normalize=True)
    assert 0.58 <= share["lead_brake"] <= 0.67 and 0.15 <= share["lead_slow"] <= 0.25
    assert 0.17 <= share["voluntary_brake"] <= 0.21  # ~19 % (scenario.VOLUNTARY_P, README)
    assert 19.9 <= min(isi) and max(isi) <= 50.1 and abs(np.mean(isi) - 31) < 2


def test_truth_trials_come_from_the_scenario_stream(sim_dataset):
    truth = _truth(sim_dataset)
    for i, subject in enumerate(SUBJECTS):
        scen = simulate_scenario(cohort.subject_streams(0, i)[0], 180.0, SFREQ)
        expected = [t.rt_s for t in scen.stimuli("lead_brake")]
        got = [t["rt_s"] for t in truth[f"sub-{subject}"]["trials"] if t["type"] == "lead_brake"]
        np.testing.assert_allclose(got, expected, atol=1e-6)


# ------------------------------------------------------------------------------------------- physiology
def test_p300_at_pz_after_emergencies_but_not_during_normal_driving(sim_dataset):
    brake, normal = [], []
    for subject in SUBJECTS:
        raw = _read_raw(sim_dataset, subject).filter(0.5, 15.0, picks="eeg", verbose="error")
        ev = _events(sim_dataset, subject)
        brake.append(_epochs_uv(raw, _onsets(ev, "lead_brake"))[0])
        ep, times = _epochs_uv(raw, _normal_onsets(ev, raw.times[-1]))
        normal.append(ep)
    win = (times >= 0.3) & (times <= 0.5)
    p300 = np.concatenate(brake)[:, win].mean()
    base = np.concatenate(normal)[:, win].mean()
    assert p300 > 4.0, p300
    assert abs(base) < 1.0, base


@pytest.fixture(scope="module")
def ten_minute_subjects():
    """Three default-length subjects (seed 1), in memory (:class:`~bci_brake.sim.cohort.SubjectData`)."""
    return [cohort.simulate_subject(i, 1, 10.0, SFREQ, 50.0, False) for i in range(3)]


@pytest.fixture(scope="module")
def ten_minute_raws(ten_minute_subjects):
    """The three ten-minute subjects as (raw, events) pairs."""
    return [(sub.raw, pd.DataFrame({"onset": sub.raw.annotations.onset, "trial_type": sub.raw.annotations.description}))
            for sub in ten_minute_subjects]  # fmt: skip


def test_gentle_slow_downs_evoke_the_visual_response_but_a_smaller_p300(ten_minute_raws):
    epochs: dict[tuple[str, str], list[np.ndarray]] = {}
    for raw, ev in ten_minute_raws:
        raw = raw.copy().pick(["Pz", "Oz"]).filter(0.5, 15.0, verbose="error")
        for kind in ("lead_brake", "lead_slow"):
            for ch in ("Pz", "Oz"):
                x, times = _epochs_uv(raw, _onsets(ev, kind), ch=ch)
                epochs.setdefault((kind, ch), []).append(x)

    def mean_uv(kind, ch, lo, hi):
        return np.concatenate(epochs[kind, ch])[:, (times >= lo) & (times <= hi)].mean()

    assert mean_uv("lead_brake", "Oz", 0.15, 0.2) < -1 and mean_uv("lead_slow", "Oz", 0.15, 0.2) < -1  # N1
    p300, p300_slow = mean_uv("lead_brake", "Pz", 0.3, 0.5), mean_uv("lead_slow", "Pz", 0.3, 0.5)
    assert p300 > 4.0 and p300_slow < 0.6 * p300, (p300, p300_slow)


def test_self_paced_brakes_are_preceded_by_a_central_negativity(ten_minute_raws):
    epochs = []
    for raw, ev in ten_minute_raws:
        cz = raw.copy().pick(["Cz"]).filter(0.1, 15.0, verbose="error")
        emg = _onsets(ev, "emg_onset")
        onsets = [emg[emg < t].max() for t in _onsets(ev, "voluntary_brake")]
        x, times = _epochs_uv(cz, onsets, tmin=-1.5, tmax=0.3, ch="Cz")
        epochs.append(x - x[:, times < -1.2].mean(axis=1, keepdims=True))
    pre = np.concatenate(epochs)[:, (times >= -0.2) & (times <= 0.0)].mean()
    assert pre < -1.5, pre


@pytest.mark.parametrize("line_freq", [50.0, 60.0])
def test_mains_peak_at_the_requested_frequency(tmp_path, line_freq):
    from scipy.signal import welch

    simulate(tmp_path / "ds", subjects=1, minutes=1, line_freq=line_freq, n_jobs=1, progress=False)
    raw = _read_raw(tmp_path / "ds", "01")
    f, p = welch(raw.get_data(picks=list(EEG_60)), fs=SFREQ, nperseg=int(4 * SFREQ))
    p = np.median(p, axis=0)
    other = 110 - line_freq
    floor = np.median(p[(f > 35) & (f < 75) & (np.abs(f - 50) > 3) & (np.abs(f - 60) > 3)])
    assert p[np.argmin(np.abs(f - line_freq))] > 10 * floor  # line_uv is drawn from 1–5 µV: 18× at 1 µV
    assert p[np.argmin(np.abs(f - other))] < 3 * floor
    sidecar = json.loads((tmp_path / "ds" / "sub-01" / "eeg" / "sub-01_task-drive_eeg.json").read_text())
    assert sidecar["PowerLineFrequency"] == line_freq


def test_subject_alpha_peak_in_the_occipital_spectrum():
    from scipy.signal import welch

    sub = cohort.simulate_subject(1, 0, 2.0, SFREQ, 50.0, False)
    f, p = welch(sub.raw.get_data(picks=["O1", "O2", "PO3", "PO4"]).mean(axis=0), fs=SFREQ, nperseg=int(4 * SFREQ))
    band = (f >= 6) & (f <= 14)
    assert abs(f[band][np.argmax(p[band])] - sub.truth["alpha_hz"]) < 0.75


# ------------------------------------------------------------------------------------- reproducibility
def test_same_seed_gives_byte_identical_files_whatever_n_jobs(tmp_path):
    kwargs = dict(subjects=2, minutes=1, seed=5, progress=False)
    simulate(tmp_path / "a", n_jobs=1, **kwargs)
    simulate(tmp_path / "b", n_jobs=2, **kwargs)
    a, b = _file_hashes(tmp_path / "a"), _file_hashes(tmp_path / "b")
    assert a == b and any(k.endswith(".eeg") for k in a)
    simulate(tmp_path / "c", subjects=2, minutes=1, seed=6, n_jobs=1, progress=False)
    c = _file_hashes(tmp_path / "c")
    eeg = [k for k in a if k.endswith(".eeg")]
    assert all(a[k] != c[k] for k in eeg)


# ---------------------------------------------------------------------------------- validation, atomicity
@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(subjects=0), "subjects"), (dict(subjects=100), "subjects"), (dict(subjects=2.5), "subjects"),
        (dict(subjects="3"), "subjects"), (dict(subjects=True), "subjects"),
        (dict(minutes=0), "minutes"), (dict(minutes=0.5), "minutes"), (dict(minutes=float("nan")), "minutes"),
        (dict(minutes=1000), "minutes"), (dict(sfreq=99), "sfreq"), (dict(sfreq=5000), "sfreq"),
        (dict(line_freq=55), "line_freq"), (dict(seed=-1), "seed"), (dict(n_jobs=0), "n_jobs"),
        (dict(subjects=10**20), "subjects"), (dict(minutes=10**400), "minutes"), (dict(seed=-(2**70)), "seed"),
    ],
)  # fmt: skip
def test_bad_parameters_raise_validation_errors(tmp_path, kwargs, field):
    with pytest.raises(ValidationError, match=f"^{field}: expected"):
        simulate(tmp_path / "ds", progress=False, **kwargs)
    assert not (tmp_path / "ds").exists()


def test_seeds_beyond_64_bits_are_seeds():
    from bci_brake.sim.cohort import check_params

    assert check_params(1, 1, 200, 2**64, 50, 1)["seed"] == 2**64


@pytest.mark.parametrize("kwargs, got", [(dict(minutes=0.9999999), "got 0.9999999"), (dict(minutes=120.0000001),
                                          "got 120.0000001"), (dict(sfreq=99.9999999), "got 99.9999999 Hz"),
                                          (dict(line_freq=50.0000001), "got 50.0000001"),
                                          (dict(sfreq=50), "got 50 Hz")])  # fmt: skip
def test_values_just_outside_a_range_are_shown_as_given(tmp_path, kwargs, got):
    with pytest.raises(ValidationError, match=f"{got}$"):  # ":g" showed 0.9999999 as 1, inside the range it named
        simulate(tmp_path / "ds", progress=False, **kwargs)


def test_the_minutes_range_message_does_not_promise_more_emergencies_than_a_minute_holds(tmp_path):
    # it said "at least a few emergencies per subject"; 1 min holds one or two (one in 129 of 2000 drives)
    n = [len(simulate_scenario(np.random.default_rng(s), 60.0, SFREQ).stimuli("lead_brake")) for s in range(50)]
    assert set(n) <= {1, 2}
    with pytest.raises(ValidationError, match=r"^minutes: expected 1 to 120 \(a stimulus every ~31 s\), got 0.5$"):
        simulate(tmp_path / "ds", minutes=0.5, progress=False)


@pytest.mark.parametrize("field", ["subjects", "minutes", "seed", "n_jobs"])
def test_integers_too_long_to_write_are_refused_before_the_work(tmp_path, field):
    # Python cannot print an integer of over 4300 digits: such a seed failed in the README after every subject
    # was simulated, and the range messages of the others failed as a plain ValueError
    with pytest.raises(ValidationError, match=f"^{field}: expected a number of at most 4300 digits"):
        simulate(tmp_path / "ds", progress=False, **{**dict(subjects=1, minutes=1, n_jobs=1), field: 10**5000})
    assert not (tmp_path / "ds").exists()


def test_existing_targets_are_protected(tmp_path, sim_dataset):
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    # without --overwrite too: the advice to pass it led to the refusal
    for overwrite in (False, True):
        with pytest.raises(ValidationError, match="not a dataset written by bci-brake simulate; name a new or empty"):
            simulate(other, subjects=1, minutes=1, progress=False, overwrite=overwrite)
    with pytest.raises(ValidationError, match="already exists; pass overwrite=True"):  # a simulated one
        simulate(sim_dataset, subjects=1, minutes=1, progress=False)
    assert (other / "keep.txt").read_text() == "mine"
    for description in ("[]", '{"Simulated": true, "GeneratedBy": ["x"]}', '{"Simulated": true, "GeneratedBy": {}}'):
        (other / "dataset_description.json").write_text(description)  # foreign, not a traceback
        with pytest.raises(ValidationError, match="not a dataset written by bci-brake simulate"):
            simulate(other, subjects=1, minutes=1, progress=False, overwrite=True)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValidationError, match="expected a writable directory, got a file"):
        simulate(tmp_path / "file", subjects=1, minutes=1, progress=False)


def test_a_folder_made_at_out_during_the_run_is_not_replaced(tmp_path, monkeypatch):
    root, write = tmp_path / "ds", bids_writer.write_dataset_files

    def meanwhile(*args):  # another process creates the folder while the subjects are simulated
        root.mkdir()
        (root / "notes.txt").write_text("mine")
        write(*args)

    monkeypatch.setattr(bids_writer, "write_dataset_files", meanwhile)
    with pytest.raises(ValidationError, match="not a dataset written by bci-brake simulate; name a new or empty"):
        simulate(root, subjects=1, minutes=1, n_jobs=1, progress=False)
    assert (root / "notes.txt").read_text() == "mine" and [p.name for p in tmp_path.iterdir()] == ["ds"]


def test_flags_given_as_text_are_refused_before_a_dataset_is_replaced(tmp_path):
    root = tmp_path / "ds"
    simulate(root, subjects=1, minutes=1, seed=1, n_jobs=1, progress=False)
    before = _file_hashes(root)
    for kwargs in (dict(overwrite="no"), dict(overwrite=1), dict(progress="no", overwrite=True)):
        name = "progress" if "progress" in kwargs else "overwrite"
        with pytest.raises(ValidationError, match=f"^{name}: expected True or False, got "):
            simulate(root, subjects=1, minutes=1, seed=2, n_jobs=1, **{"progress": False, **kwargs})
    assert _file_hashes(root) == before  # "no" was true: the seed-1 dataset was replaced by seed 2


def test_the_current_directory_is_never_replaced(tmp_path, monkeypatch):
    root = tmp_path / "ds"
    simulate(root, subjects=1, minutes=1, n_jobs=1, progress=False)
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    monkeypatch.chdir(root)
    for target in (".", "sub-01/.."):
        with pytest.raises(ValidationError, match="expected a folder outside the current directory"):
            simulate(target, subjects=1, minutes=1, n_jobs=1, progress=False, overwrite=True)
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before
    monkeypatch.chdir(tmp_path)
    paths = simulate("ds", subjects=1, minutes=1, n_jobs=1, progress=False, overwrite=True)  # relative: fine
    assert paths == [root / "sub-01" / "eeg" / "sub-01_task-drive_eeg.vhdr"]


def test_overwrite_replaces_a_simulated_dataset(tmp_path):
    root = tmp_path / "ds"
    simulate(root, subjects=2, minutes=1, n_jobs=1, progress=False)
    paths = simulate(root, subjects=1, minutes=1, n_jobs=1, progress=False, overwrite=True)
    assert [p.name for p in paths] == ["sub-01_task-drive_eeg.vhdr"]
    assert not (root / "sub-02").exists()


def test_an_overwrite_interrupted_after_the_swap_leaves_the_new_dataset_whole(tmp_path, monkeypatch):
    from bci_brake import atomic

    root = tmp_path / "ds"
    simulate(root, subjects=2, minutes=1, n_jobs=1, progress=False)

    def interrupted(path):  # Ctrl-C while the old dataset is being deleted
        raise KeyboardInterrupt

    monkeypatch.setattr(atomic, "_remove", interrupted)
    with pytest.raises(KeyboardInterrupt):
        simulate(root, subjects=1, minutes=1, n_jobs=1, progress=False, overwrite=True)
    assert is_simulated_dataset(root) and _truth(root)["subjects"] == 1 and not (root / "sub-02").exists()


def test_a_link_is_written_through(tmp_path):
    (tmp_path / "target").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "target")
    simulate(tmp_path / "link", subjects=1, minutes=1, n_jobs=1, progress=False)
    assert (tmp_path / "link").is_symlink() and is_simulated_dataset(tmp_path / "target")


def test_interrupted_run_leaves_no_dataset(tmp_path, monkeypatch):
    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(bids_writer, "write_dataset_files", boom)
    with pytest.raises(KeyboardInterrupt):
        simulate(tmp_path / "ds", subjects=1, minutes=1, n_jobs=1, progress=False)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------------------- CLI
def test_cli_simulate_writes_a_dataset(tmp_path, capsys):
    from bci_brake.cli import main

    out = tmp_path / "cli"
    main(["simulate", str(out), "--subjects", "1", "--minutes", "1", "--line-freq", "60", "--n-jobs", "1"])
    assert str(out) in capsys.readouterr().out.strip().splitlines()[-1]
    assert _truth(out)["line_freq"] == 60 and is_simulated_dataset(out)


@pytest.mark.parametrize("args", [["--subjects", "0"], ["--line-freq", "55"], ["--minutes", "0.1"],
                                  ["--sfreq", "50"]])  # fmt: skip
def test_cli_bad_options_print_one_error_line(tmp_path, capsys, args):
    from bci_brake.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["simulate", str(tmp_path / "x"), *args])
    assert exc.value.code != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err


# ------------------------------------------------------------------------------------------ figures, demo
def test_erp_and_topomap_figures():
    import matplotlib

    matplotlib.use("Agg")
    from bci_brake.plots import erp_figure, topomap_figure

    rng = np.random.default_rng(0)
    times = np.linspace(-0.2, 0.8, 201)
    data = {"a": rng.normal(0, 1e-6, (5, 60, 201)), "b": rng.normal(0, 1e-6, (4, 60, 201))}
    fig = erp_figure(data, times, list(EEG_60))
    assert [ax.get_title() for ax in fig.axes] == ["Pz", "Cz", "Oz"]
    assert len(fig.axes[0].lines) == 2 + 2  # two conditions plus the zero lines
    fig = topomap_figure(rng.normal(0, 1, (60, 3)), list(EEG_60), times_s=[0.1, 0.2, 0.4])
    assert [ax.get_title() for ax in fig.axes[:3]] == ["100 ms", "200 ms", "400 ms"]
    assert len(topomap_figure(rng.normal(0, 1, 60), list(EEG_60)).axes) == 2  # map and colour bar


def test_demo_plots_the_dataset(sim_dataset, tmp_path):
    from bci_brake.demo import plot_erps
    from bci_brake.io import read_dataset

    paths = plot_erps(read_dataset(sim_dataset), tmp_path / "demo")
    assert set(paths) == {"erp", "topomap"}
    for path in paths.values():
        assert path.is_file() and path.stat().st_size > 10_000


# ------------------------------------------------------------------------------------------ calibration
def haufe_lda_auc(raw, events: pd.DataFrame, target: str = "lead_brake") -> float:
    """Within-subject AUC of a Haufe-style shrinkage LDA, 5-fold chronological CV.

    Causal 0.5–15 Hz band-pass; windows of 0.6 s ending 0.5 s after each `target` event against normal-driving
    windows ≥3 s from any event; features: mean amplitude in six 100 ms intervals of every good EEG channel.
    """
    from scipy.signal import butter, sosfilt
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
    from sklearn.metrics import roc_auc_score
    from sklearn.model_selection import KFold

    sfreq = raw.info["sfreq"]
    good = [c for c in EEG_60 if c not in raw.info["bads"]]
    x = sosfilt(butter(2, [0.5, 15.0], btype="band", fs=sfreq, output="sos"), raw.get_data(picks=good), axis=-1)
    pos, neg = _onsets(events, target), _normal_onsets(events, raw.times[-1], step_s=0.5)
    ends, y = np.r_[pos, neg] + 0.5, np.r_[np.ones(len(pos)), np.zeros(len(neg))]
    order = np.argsort(ends)
    ends, y = ends[order], y[order]
    n_win, n_int = int(round(0.6 * sfreq)), 6
    idx = np.round(ends * sfreq).astype(int)[:, None] + np.arange(-n_win, 0)
    X = x[:, idx].transpose(1, 0, 2).reshape(len(y), len(good), n_int, -1).mean(-1).reshape(len(y), -1)
    scores = np.empty(len(y))
    for train, test in KFold(5).split(X):
        lda = LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto").fit(X[train], y[train])
        scores[test] = lda.decision_function(X[test])
    return float(roc_auc_score(y, scores))


@pytest.mark.slow
def test_default_cohort_is_realistically_hard_for_a_haufe_lda(tmp_path):
    root = tmp_path / "ds"
    simulate(root, subjects=4, minutes=10, seed=0, progress=False)
    aucs = [haufe_lda_auc(_read_raw(root, s), _events(root, s)) for s in ("01", "02", "03", "04")]
    # 0.74 (0.69–0.80) since drivers vary from trial to trial (README, "Difficulty"); 0.83 before
    assert 0.65 <= np.median(aucs) <= 0.90, aucs


# ------------------------------------------------------------------------------- drivers differ like real ones
FAMILIES = {"p300": ("p300",), "visual": ("visual_l", "visual_r"), "motor": ("motor",)}


def _default_cohort_physiology():
    from bci_brake.sim.physiology import draw_physiology

    hard = set(cohort.hard_subjects(0, 12))
    return [draw_physiology(cohort.subject_streams(0, i)[1], i in hard) for i in range(12)]


def test_drivers_scalp_patterns_differ_between_drivers():
    """Per-driver anatomy, cap placement and source spread: each family's forward-modelled patterns correlate
    ≤ 0.85 on average over the pairs of the default cohort's 12 drivers (one shared head gave 0.83–0.94)."""
    phys = _default_cohort_physiology()
    for family, names in FAMILIES.items():
        for name in names:
            corr = np.corrcoef(np.array([p.patterns[name] for p in phys]))
            mean = corr[np.triu_indices(len(phys), 1)].mean()
            assert 0.3 < mean <= 0.85, (family, name, mean)
    radius = np.array([p.head.radius_m for p in phys])
    assert np.all((radius > 0.54 / (2 * np.pi) - 1e-9) & (radius < 0.60 / (2 * np.pi) + 1e-9)) and radius.std() > 0.002
    shift = np.array([p.head.placement["cap_shift_mm"] for p in phys])
    assert 2 < np.sqrt(np.mean(shift**2)) < 12
    skull = np.array([p.head.sigmas[0] / p.head.sigmas[2] for p in phys])
    assert skull.min() >= 15 and skull.max() <= 80 and skull.std() > 5


def test_truth_json_records_the_head_each_pattern_comes_from(sim_dataset):
    """The drawn anatomy in truth.json (electrodes, sphere, conductivities, dipoles) reproduces the subject's
    scalp patterns through MNE's forward model."""
    import mne

    from bci_brake.sim.physiology import COMPONENTS, draw_physiology

    t = _truth(sim_dataset)["sub-01"]
    phys = draw_physiology(cohort.subject_streams(0, 0)[1], 0 in cohort.hard_subjects(0, 3))
    info = mne.create_info(list(EEG_60), 100.0, "eeg")
    info.set_montage(mne.channels.make_dig_montage(dict(zip(EEG_60, np.array(t["electrodes_m"]))),
                                                   coord_frame="head"), verbose="error")  # fmt: skip
    sigma = t["conductivities_s_per_m"]
    sphere = mne.make_sphere_model(r0=t["head_center_m"], head_radius=t["head_radius_m"],
                                   relative_radii=(0.90, 0.92, 0.97, 1.0),
                                   sigmas=[sigma[k] for k in ("brain", "csf", "skull", "scalp")], verbose="error")
    rr = np.array([t["dipoles"][name]["pos_m"] for name in COMPONENTS])
    src = mne.setup_volume_source_space(pos=dict(rr=rr, nn=np.tile([0.0, 0.0, 1.0], (len(rr), 1))),
                                        sphere=sphere, mindist=0.0, verbose="error")  # fmt: skip
    fwd = mne.make_forward_solution(info, trans=None, src=src, bem=sphere, meg=False, eeg=True, verbose="error")
    gain = fwd["sol"]["data"].reshape(len(EEG_60), len(rr), 3)
    for k, (name, (_, ref)) in enumerate(COMPONENTS.items()):
        g = gain[:, k] @ np.array(t["dipoles"][name]["ori"])
        np.testing.assert_allclose(g / g[EEG_60.index(ref)], phys.patterns[name], atol=2e-3)
    assert t["head_circumference_cm"] == pytest.approx(200 * np.pi * t["head_radius_m"], abs=1e-3)


def test_p300_varies_from_trial_to_trial_with_the_reaction_time(ten_minute_subjects):
    """truth.json's single-trial P300 (the dicts written there): amplitude CV ≥ 0.3 within each driver, and
    latency tied to the RT."""
    for sub in ten_minute_subjects:
        trials = pd.DataFrame(sub.truth["trials"])
        lead = trials[trials["type"] == "lead_brake"]
        amp = lead["p300_uv"].to_numpy()
        assert amp.std() / amp.mean() >= 0.3, amp.std() / amp.mean()
        assert np.corrcoef(lead["rt_s"], lead["p300_latency_s"])[0, 1] > 0.3


def _far_from(times: np.ndarray, events: np.ndarray, margin_s: float) -> np.ndarray:
    if len(events) == 0:
        return np.ones(len(times), dtype=bool)
    return np.min(np.abs(times[:, None] - events[None]), axis=1) > margin_s


def test_leg_emg_works_the_gas_too(ten_minute_raws):
    """An envelope EMG detector finds the emergencies' EMG onsets but also bursts in normal driving (throttle
    corrections, electrode spikes): ≥ 0.2 per minute more than 3 s from any stimulus or pedal press."""
    from bci_brake.events import emg_onsets

    away, minutes, found = 0, 0.0, []
    for raw, ev in ten_minute_raws:
        onsets = emg_onsets(raw.get_data(picks=["EMG"])[0], SFREQ)
        busy = ev.loc[ev["trial_type"].isin(["lead_brake", "lead_slow", "brake_onset"]), "onset"].to_numpy()
        away += int(_far_from(onsets, busy, 3.0).sum())
        minutes += raw.times[-1] / 60
        emergency = _onsets(ev, "emg_onset")[~_far_from(_onsets(ev, "emg_onset"), _onsets(ev, "lead_brake"), 1.5)]
        found += [np.min(np.abs(onsets - t)) < 0.05 for t in emergency]
    assert away / minutes >= 0.2, away / minutes
    assert np.mean(found) >= 0.9, np.mean(found)


def test_braking_movement_leaves_muscle_artefacts_in_the_eeg(ten_minute_raws):
    """20–45 Hz power at T7/T8/FT7/FT8 (the good ones) in the 0.4 s after EMG onset is ≥ 1.3× the 0.4 s
    before, averaged over every press."""
    from scipy.signal import butter, sosfiltfilt

    pre, post = [], []
    n = int(0.4 * SFREQ)
    for raw, ev in ten_minute_raws:
        x = raw.get_data(picks=[ch for ch in ("T7", "T8", "FT7", "FT8") if ch not in raw.info["bads"]])
        x = sosfiltfilt(butter(4, [20.0, 45.0], btype="band", fs=SFREQ, output="sos"), x, axis=-1)
        for k in np.round(_onsets(ev, "emg_onset") * SFREQ).astype(int):
            pre.append(np.mean(x[:, k - n : k] ** 2))
            post.append(np.mean(x[:, k : k + n] ** 2))
    assert np.mean(post) >= 1.3 * np.mean(pre), np.mean(post) / np.mean(pre)
