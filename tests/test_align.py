"""Clock alignment: recovering the simulator's true offset and drift from triggers and the pedal."""

from __future__ import annotations

import json

import mne
import numpy as np
import pandas as pd
import pytest

import bci_brake as bb
from bci_brake.alignment import AlignmentError, AlignmentFit, frame_clock, match_events
from bci_brake.recording import Recording
from bci_brake.sim.scenario import FRAME_RATE, Clock, simulate_scenario
from bci_brake.validation import ValidationError

SFREQ = 200.0


def _session(seed: int, minutes: float = 10.0, pacing_ms: float = 0.0, drift_ppm: float | None = None):
    """A simulated drive without EEG synthesis: lead_brake markers, the EEG pedal channel and the frame log.

    `pacing_ms` > 0 makes the frame pacing irregular (each frame's true instant moves by up to ±pacing_ms), so
    the logged stamps cannot be replaced by a regular frame clock. `drift_ppm` replaces the drawn clock (at most
    ±50 ppm) by one with that drift, a 3 s offset and 1 ms frame jitter.
    """
    rng = np.random.default_rng(seed)
    with pytest.MonkeyPatch.context() as mp:
        if drift_ppm is not None:
            mp.setattr(Clock, "draw", classmethod(lambda cls, _: cls(offset_s=3.0, drift_ppm=drift_ppm, jitter_ms=1.0)))
        scen = simulate_scenario(rng, minutes * 60, SFREQ)
    frames = scen.frames(rng)
    clock = scen.clock
    if pacing_ms:
        t_true = frames["frame"].to_numpy() / FRAME_RATE + rng.uniform(-pacing_ms, pacing_ms, len(frames)) * 1e-3
        t_eeg = clock.to_eeg(t_true)
        frames["t_sim"] = t_true + rng.normal(0, clock.jitter_ms * 1e-3, len(frames))
        frames["brake"] = scen.brake(t_eeg)
    n = int(round(scen.duration_s * SFREQ))
    raw = mne.io.RawArray(
        np.vstack([rng.normal(0, 10e-6, n), scen.brake(np.arange(n) / SFREQ)]).astype(np.float32).astype(float),
        mne.create_info(["Cz", "brake"], SFREQ, ["eeg", "misc"]),
        verbose="error",
    )
    rows = []
    for trial in scen.trials:
        onset = trial.onset_s
        if pacing_ms and trial.kind != "voluntary_brake":  # the marker follows the frame's true instant
            onset = round(float(clock.to_eeg(t_true[trial.frame])) * SFREQ) / SFREQ
        rows.append((onset, 0.0, trial.kind))
    events = pd.DataFrame(rows, columns=["onset", "duration", "trial_type"]).sort_values("onset", ignore_index=True)
    return Recording(raw=raw, events=events, frames=frames, subject=f"{seed:02d}"), clock


def _errors(fit: AlignmentFit, offset_s: float, drift_ppm: float) -> tuple[float, float]:
    return abs(fit.offset_s - offset_s) * 1e3, abs(fit.drift_ppm - drift_ppm)


def _drop_triggers(rec: Recording, frac: float, seed: int) -> pd.DataFrame:
    """Frames with a share of trigger rows cleared, and the same share of other EEG markers removed."""
    rng = np.random.default_rng(seed)
    frames = rec.frames.copy()
    idx = np.flatnonzero(frames["trigger"].to_numpy() == 1)
    frames.loc[rng.choice(idx, int(frac * idx.size), replace=False), "trigger"] = 0
    ev = rec.events
    lb = np.flatnonzero(ev["trial_type"].to_numpy() == "lead_brake")
    rec.events = ev.drop(index=ev.index[rng.choice(lb, int(frac * lb.size), replace=False)]).reset_index(drop=True)
    return frames


# --------------------------------------------------------------------------------------------- event matching
def test_match_events_finds_an_unknown_offset_with_extra_and_missing_events():
    rng = np.random.default_rng(0)
    t_sim = np.sort(rng.uniform(0, 3600, 100))
    t_eeg = t_sim * (1 + 37e-6) + 41.3 + rng.normal(0, 1e-3, t_sim.size)
    keep_sim = np.ones(100, bool)
    keep_sim[rng.choice(100, 10, replace=False)] = False
    keep_eeg = np.ones(100, bool)
    keep_eeg[rng.choice(100, 10, replace=False)] = False
    both = int((keep_sim & keep_eeg).sum())
    s = np.sort(np.r_[t_sim[keep_sim], rng.uniform(0, 3600, 8)])  # spurious simulator triggers
    e = np.sort(np.r_[t_eeg[keep_eeg], rng.uniform(0, 3700, 8)])  # spurious EEG markers
    (ps, pe), n_out = match_events(s, e, floor_s=0.005)
    assert both <= ps.size <= both + 1  # a spurious pair within a few ms of the line is possible, not likely
    slope = np.polyfit(ps, pe - ps, 1)
    assert abs(slope[0] * 1e6 - 37) < 0.2 and abs(slope[1] - 41.3) < 1e-3


def test_match_events_refuses_unrelated_trains():
    rng = np.random.default_rng(1)
    with pytest.raises(AlignmentError, match="consistent pairs"):
        match_events(np.sort(rng.uniform(0, 600, 15)), np.sort(rng.uniform(0, 600, 15)))


def test_fit_maps_both_ways():
    fit = AlignmentFit(1.5, 40.0, 0.1, 0.2, 10, 10, 10, "triggers")
    t = np.array([0.0, 10.0, 3600.0])
    np.testing.assert_allclose(fit.to_sim(fit.to_eeg(t)), t, atol=1e-12)
    np.testing.assert_allclose(fit.to_eeg(t), t * (1 + 40e-6) + 1.5)
    assert json.loads(json.dumps(fit.to_dict()))["frame_jitter_ms"] is None


# ----------------------------------------------------------------------------------- simulated drives (fast)
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_triggers_and_pedal_recover_the_clock(seed):
    rec, clock = _session(seed)
    fit = bb.align(rec)
    assert fit.method == "triggers+pedal"
    off_ms, drift = _errors(fit, clock.offset_s, clock.drift_ppm)
    assert off_ms <= 1.0 and drift <= 1.0, (off_ms, drift)
    assert fit.n_matched == fit.n_frame_triggers == fit.n_eeg_events
    assert fit.residual_ms < 2.0 and fit.frame_jitter_ms == pytest.approx(clock.jitter_ms, rel=0.1)


def test_triggers_alone_are_limited_by_marker_quantisation():
    """Markers sit on EEG samples (5 ms at 200 Hz): without the pedal the offset is good to about half a
    sample and the drift to a few ppm over 10 minutes — the reason the pedal refines the fit."""
    errs = []
    for seed in range(4):
        rec, clock = _session(seed)
        fit = bb.align(rec, use_pedal=False)
        assert fit.method == "triggers" and fit.n_pedal_segments == 0
        errs.append(_errors(fit, clock.offset_s, clock.drift_ppm))
    errs = np.array(errs)
    assert errs[:, 0].max() <= 1000 / SFREQ / 2 + 1.0 and errs[:, 1].max() <= 10.0


def test_dropped_triggers_on_both_sides():
    rec, clock = _session(4)
    frames = _drop_triggers(rec, 0.3, seed=4)
    fit = bb.align(rec, frames)
    n_common = fit.n_matched
    assert n_common < min(fit.n_frame_triggers, fit.n_eeg_events)
    off_ms, drift = _errors(fit, clock.offset_s, clock.drift_ppm)
    assert off_ms <= 1.0 and drift <= 1.0


def test_spurious_triggers_and_a_late_marker_are_rejected():
    rec, clock = _session(5)
    frames = rec.frames.copy()
    rng = np.random.default_rng(5)
    frames.loc[rng.choice(len(frames), 3, replace=False), "trigger"] = 1  # triggers with no EEG marker
    ev = rec.events.copy()
    lb = ev.index[ev["trial_type"] == "lead_brake"]
    ev.loc[lb[3], "onset"] += 0.040  # one marker 40 ms late: matched, then trimmed as an outlier
    extra = pd.DataFrame({"onset": [33.3, 222.2], "duration": 0.0, "trial_type": "lead_brake"})
    rec.events = pd.concat([ev, extra]).sort_values("onset", ignore_index=True)
    fit = bb.align(rec, frames, use_pedal=False)
    assert fit.outliers == 1 and fit.n_matched == lb.size - 1
    assert fit.max_residual_ms < 5.0
    fit = bb.align(rec, frames)
    off_ms, drift = _errors(fit, clock.offset_s, clock.drift_ppm)
    assert off_ms <= 1.0 and drift <= 1.0


def test_large_offset_is_found():
    rec, clock = _session(6)
    frames = rec.frames.copy()
    frames["t_sim"] -= 250.0  # the simulator clock started 250 s earlier
    fit = bb.align(rec, frames)
    off_ms, drift = _errors(fit, clock.offset_s + 250.0 * (1 + clock.drift_ppm * 1e-6), clock.drift_ppm)
    assert off_ms <= 1.0 and drift <= 1.0


def test_pedal_alone_when_there_are_no_triggers():
    rec, clock = _session(7)
    frames = rec.frames.assign(trigger=0)
    fit = bb.align(rec, frames)
    assert fit.method == "pedal-xcorr" and fit.n_matched == fit.n_pedal_segments >= 10
    off_ms, drift = _errors(fit, clock.offset_s, clock.drift_ppm)
    assert off_ms <= 1.0 and drift <= 1.0


@pytest.mark.parametrize(("minutes", "drift_ppm"), [(120, 100), (120, 150), (90, -200)])
def test_pedal_alone_follows_a_drift_past_the_search_range(minutes, drift_ppm):
    """Without triggers the per-press search starts from a zero-drift cross-correlation, off by up to
    drift · length / 2 at the ends (0.36–0.54 s here; each press is searched within ±0.25 s): the presses found
    near the middle give the line the search then follows outward. Before, the end presses were lost (120 min at
    100 ppm kept 175 of 253) or the fit failed."""
    rec, clock = _session(30, minutes=minutes, drift_ppm=drift_ppm)
    fit = bb.align(rec, rec.frames.assign(trigger=0))
    assert fit.method == "pedal-xcorr" and fit.outliers == 0
    assert fit.n_pedal_segments == bb.align(rec).n_pedal_segments  # every press the trigger line finds
    off_ms, drift = _errors(fit, clock.offset_s, clock.drift_ppm)
    assert off_ms <= 1.0 and drift <= 1.0, (off_ms, drift)


@pytest.mark.parametrize("seed", [20, 21])
def test_noisy_pedal_sensors(seed):
    """1 % sensor noise on both pedals, an 8-bit frame log and a 10-bit EEG channel (the simulator's pedals are
    noise-free). Each press then times to ~1 ms, so over 10 minutes the drift is good to a few ppm (16 sessions:
    worst 1.4 ms and 3.9 ppm); the bounds here are those with margin, with triggers and from the pedal alone."""
    rec, clock = _session(seed)
    rng = np.random.default_rng(seed)
    frames = rec.frames.copy()
    frames["brake"] = np.clip(np.round((frames["brake"] + rng.normal(0, 0.01, len(frames))) * 255) / 255, 0, 1)
    i = rec.raw.ch_names.index("brake")
    rec.raw._data[i] = np.round((rec.raw._data[i] + rng.normal(0, 0.01, rec.raw.n_times)) * 1023) / 1023
    for log in (frames, frames.assign(trigger=0)):
        fit = bb.align(rec, log)
        off_ms, drift = _errors(fit, clock.offset_s, clock.drift_ppm)
        assert off_ms <= 2.0 and drift <= 6.0, (fit.method, off_ms, drift)


def test_irregular_frame_pacing_keeps_the_logged_stamps():
    rec, clock = _session(8, pacing_ms=15.0)
    t, jitter = frame_clock(rec.frames)
    assert np.isnan(jitter) and np.array_equal(t, rec.frames["t_sim"].to_numpy())
    fit = bb.align(rec)
    assert np.isnan(fit.frame_jitter_ms) and fit.method == "triggers+pedal"
    off_ms, drift = _errors(fit, clock.offset_s, clock.drift_ppm)
    assert off_ms <= 1.0 and drift <= 2.0, (off_ms, drift)


def test_a_constant_pedal_lag_is_separated_from_the_trigger_offset():
    rec, clock = _session(9)
    frames = rec.frames.copy()
    lag = 0.012  # the logged pedal lags the EEG's by 12 ms (e.g. USB polling in the simulator)
    frames["brake"] = np.interp(frames["t_sim"] - lag, frames["t_sim"], frames["brake"])
    fit = bb.align(rec, frames)
    assert fit.pedal_lag_ms == pytest.approx(lag * 1e3, abs=1.5)
    off_ms, drift = _errors(fit, clock.offset_s, clock.drift_ppm)
    assert off_ms <= 2.5 and drift <= 1.0


# --------------------------------------------------------------------------------------------------- refusals
def test_refuses_without_shared_events():
    rec, _ = _session(10)
    with pytest.raises(AlignmentError, match="too few to match.*the pedal not used"):
        bb.align(rec, rec.frames.assign(trigger=0), use_pedal=False)


def test_a_drive_with_too_few_presses_is_refused_as_too_short_not_as_a_mismatch():
    rec, _ = _session(10, minutes=1.0)
    n_lead = rec.events_of("lead_brake").size
    assert n_lead < 3  # a 1-minute drive: too few triggers and presses to fit
    # it said "pedal traces that do not match; does the frame log belong to this recording?"
    with pytest.raises(AlignmentError, match=rf"got {n_lead} lead_brake markers and {n_lead} trigger frames \(too few "
                                             r"to match: at least 3 of each needed\) and \d pedal presses in the frame "
                                             r"log \(too few: at least 3 needed\); is the drive long enough\?$"):
        bb.align(rec)


def test_refuses_another_sessions_log():
    rec, _ = _session(11)
    other, _ = _session(12)
    with pytest.raises(AlignmentError):
        bb.align(rec, other.frames)


def test_refuses_a_residual_above_tolerance():
    rec, _ = _session(13, pacing_ms=15.0)
    rng = np.random.default_rng(13)
    frames = rec.frames.copy()
    # 25 ms stamp noise: far beyond the 5 ms tolerance even after the fit drops its outliers (12 ms was not,
    # for some drives: four of 14 triggers dropped left 4.3 ms)
    # sorted, so the stamps still grow frame by frame as a frame log must (align validates it)
    frames["t_sim"] = np.sort(frames["t_sim"] + rng.normal(0, 0.025, len(frames)))
    with pytest.raises(AlignmentError, match=r"expected an alignment residual RMS <= 5 ms, got"):
        bb.align(rec, frames, use_pedal=False)
    assert bb.align(rec, frames, use_pedal=False, tolerance_ms=50).residual_ms > 5


def test_residual_refusal_counts_the_pairs_it_measured():
    rec, _ = _session(13)
    fit = bb.align(rec)
    assert fit.method == "triggers+pedal" and fit.n_pedal_segments
    # the RMS is over the triggers and the presses; it said "over <triggers> pairs"
    with pytest.raises(AlignmentError, match=rf"over {fit.n_matched + fit.n_pedal_segments} pairs, method "
                                             r"triggers\+pedal"):
        bb.align(rec, tolerance_ms=fit.residual_ms / 2)


@pytest.mark.parametrize(("change", "message"), [
    (lambda f: f.drop(columns=["trigger"]), "expected frame-log columns.*missing trigger"),
    (lambda f: f.assign(t_sim=f["t_sim"].to_numpy()[::-1]), "t_sim non-decreasing"),
])
def test_frames_passed_in_are_validated(change, message):
    rec, _ = _session(15, minutes=2)
    with pytest.raises(ValidationError, match=message):
        bb.align(rec, change(rec.frames))
    shuffled = rec.frames.sample(frac=1.0, random_state=0)  # row order does not matter, frame numbers do
    assert bb.align(rec, shuffled).offset_s == pytest.approx(bb.align(rec).offset_s)


def test_refuses_a_recording_without_frames():
    rec, _ = _session(14, minutes=2)
    rec.frames = None
    with pytest.raises(ValidationError, match="frame log"):
        bb.align(rec)


# ------------------------------------------------------------------------------- written simulated datasets
@pytest.fixture(scope="module")
def sim_10min(tmp_path_factory):
    """Three 10-minute subjects written by the simulator (the default session length)."""
    root = tmp_path_factory.mktemp("sim10") / "bids"
    bb.simulate(root, subjects=3, minutes=10, seed=3, progress=False)
    return root


@pytest.mark.slow
def test_recovers_truth_json_of_simulated_sessions(sim_10min):
    truth = json.loads((sim_10min / "derivatives" / "simulation" / "truth.json").read_text())
    recs = bb.read_dataset(sim_10min)
    assert len(recs) == 3
    for rec in recs:
        t = truth[f"sub-{rec.subject}"]
        fit = bb.align(rec)
        off_ms, drift = _errors(fit, t["clock_offset_s"], t["clock_drift_ppm"])
        assert fit.method == "triggers+pedal"
        assert off_ms <= 1.0 and drift <= 1.0, (rec.key, off_ms, drift)


# ------------------------------------------------------------------------------------------------------- CLI
def _cli(*args):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "bci_brake", "align", *map(str, args)], capture_output=True,
                          text=True, timeout=300)  # fmt: skip


def test_cli_align_prints_the_fit_and_refuses_a_foreign_log(sim_dataset):
    from typer.testing import CliRunner

    from bci_brake.cli import app

    eeg = sim_dataset / "sub-01" / "eeg" / "sub-01_task-drive_eeg.vhdr"
    frames = sim_dataset / "sub-01" / "beh" / "sub-01_task-drive_frames.tsv"
    truth = json.loads((sim_dataset / "derivatives" / "simulation" / "truth.json").read_text())["sub-01"]
    out = CliRunner().invoke(app, ["align", str(eeg), str(frames), "--json"])
    assert out.exit_code == 0, out.output
    fit = json.loads(out.stdout)
    assert {"offset_s", "drift_ppm", "residual_ms", "max_residual_ms", "n_matched", "method"} <= set(fit)
    assert abs(fit["offset_s"] - truth["clock_offset_s"]) < 1e-3
    assert abs(fit["drift_ppm"] - truth["clock_drift_ppm"]) < 1
    human = CliRunner().invoke(app, ["align", str(eeg), str(frames)])
    assert human.exit_code == 0 and "t_eeg = t_sim" in human.stdout and "residual" in human.stdout
    foreign = _cli(eeg, sim_dataset / "sub-02" / "beh" / "sub-02_task-drive_frames.tsv")  # the real entry point
    assert foreign.returncode == 2
    lines = foreign.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: sub-01: expected triggers or pedal presses")


# ------------------------------------------------------------------------------- what real frame logs look like
def test_a_log_stamped_on_an_epoch_clock_fits_as_well_as_one_from_zero():
    rec, clock = _session(1)
    truth = clock.to_eeg(rec.frames["t_sim"].to_numpy())
    for use_pedal in (False, True):
        errors = []
        for origin in (0.0, 1.7e9):  # UNIX time: the drift would be lost to rounding in t_sim products
            frames = rec.frames.assign(t_sim=rec.frames["t_sim"] + origin)
            fit = bb.align(rec, frames, use_pedal=use_pedal)
            errors.append(np.abs(fit.to_eeg(frames["t_sim"].to_numpy()) - truth).max())
        assert errors[1] < errors[0] + 1e-6 and errors[1] < 1e-3, (use_pedal, errors)


def test_a_trigger_held_for_several_frames_is_one_event_at_its_first_frame():
    rec, clock = _session(2)
    frames = rec.frames.copy()
    on = np.flatnonzero(frames["trigger"].to_numpy() == 1)
    frames.loc[np.r_[on + 1, on + 2], "trigger"] = 1  # a 3-frame pulse
    fit = bb.align(rec, frames, use_pedal=False)
    assert fit.n_frame_triggers == on.size
    assert abs(fit.offset_s - bb.align(rec, use_pedal=False).offset_s) < 1e-9


def test_triggers_at_a_fixed_interval_are_refused_as_ambiguous():
    t_sim = np.arange(10.0, 101.0, 10.0)
    t_eeg = (t_sim * (1 + 30e-6) + 2.0)[:-1]  # the EEG stopped before the last trigger: -8 s fits as well as 2 s
    with pytest.raises(AlignmentError, match=r"events: expected one offset at which most events agree, got 9 at "
                                             r"both .* \(events at a fixed interval leave the offset ambiguous\)"):
        match_events(t_sim, t_eeg)


def test_presses_after_the_eeg_ended_do_not_count_against_the_pedal():
    rec, clock = _session(1)
    end = 0.2 * rec.duration_s  # the amplifier stopped early; the frame log goes on
    short = Recording(raw=rec.raw.copy().crop(0, end), events=rec.events[rec.events["onset"] < end],
                      frames=rec.frames, subject=rec.subject)
    fit = bb.align(short)
    assert fit.method == "triggers+pedal" and fit.n_pedal_segments >= 3
    assert _errors(fit, clock.offset_s, clock.drift_ppm)[1] < 5


def test_a_gap_in_the_eeg_pedal_leaves_out_only_the_presses_it_touches():
    rec, clock = _session(7)
    data = rec.raw.get_data()
    brake = data[1]
    onset = int(np.flatnonzero(brake > 0.5)[0])
    data[1, :3] = np.nan  # a gap at the start, where the smoother's edge fit would meet it
    data[1, onset - 20 : onset + 20] = np.nan  # and one across a press
    gapped = Recording(raw=mne.io.RawArray(data, rec.raw.info, verbose="error"), events=rec.events,
                       frames=rec.frames, subject=rec.subject)
    whole = bb.align(rec, rec.frames.assign(trigger=0))
    fit = bb.align(gapped, rec.frames.assign(trigger=0))  # the pedal alone: before, "no pedal recorded"
    assert fit.method == "pedal-xcorr" and fit.n_pedal_segments == whole.n_pedal_segments - 1
    off_ms, drift = _errors(fit, clock.offset_s, clock.drift_ppm)
    assert off_ms <= 1.0 and drift <= 1.0
    assert bb.align(gapped).method == "triggers+pedal"


@pytest.mark.parametrize("width", [5, 11])
def test_the_smoothers_reach_from_a_gap_covers_every_sample_it_changes(width):
    """At the edges the Savitzky-Golay fit evaluates one polynomial over the first (last) window: a gap anywhere
    in it changes the whole edge, not only the samples within half a window of it."""
    from scipy.signal import savgol_filter

    from bci_brake.alignment import _smoother_reach

    x = np.random.default_rng(3).normal(size=60)
    for g in range(x.size):
        gap = np.zeros(x.size, bool)
        gap[g] = True
        a, b = (savgol_filter(np.where(gap, v, x), width, 3) for v in (0.0, 1.0))
        changed = ~np.isclose(a, b, rtol=0, atol=1e-12)
        assert not (changed & ~_smoother_reach(gap, width)).any(), g
