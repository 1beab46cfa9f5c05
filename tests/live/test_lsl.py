"""Live sessions over real LSL outlets and inlets on loopback: replay → live, offline equality, faults, the CLI.

Every stream name carries a per-test unique prefix, so parallel runs on one machine never see each other's
streams; discovery stays on this machine (``use_loopback`` before any other LSL call in the process).
"""

from __future__ import annotations

import concurrent.futures
import copy
import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bci_brake.live import use_loopback

use_loopback()

import bci_brake as bb  # noqa: E402
from bci_brake.detection import alarm_times  # noqa: E402
from bci_brake.labeling import LABEL_COLUMNS, read_labels  # noqa: E402
from bci_brake.live import LiveSession, OnlineClock, Replayer, read_summary  # noqa: E402
from bci_brake.live.session import _Alarms  # noqa: E402
from bci_brake.recording import FRAME_COLUMNS  # noqa: E402
from bci_brake.validation import BciBrakeError, ChannelError, ModelError, ValidationError  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]
#: Replay pace of the end-to-end tests: 3 minutes of EEG in ~25 s.
SPEED = 8.0


def _prefix(tag: str) -> str:
    return f"test-{tag}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


@pytest.fixture(scope="module")
def live_setup(tmp_path_factory):
    """(recording, model, bundle dir): one simulated driver (3 min) and a riemann-xdawn-ts model trained on it."""
    root = tmp_path_factory.mktemp("live") / "sim"
    bb.simulate(root, subjects=1, minutes=3.0, sfreq=200.0, seed=11, n_jobs=1, progress=False)
    rec = bb.read_dataset(root)[0]
    model = bb.train(bb.extract_windows([rec], bb.WindowSpec()), pipeline="riemann-xdawn-ts", progress=False)
    path = model.save(tmp_path_factory.mktemp("live-model") / "riemann")
    return rec, model, path


def _offline(rec, model, ends) -> np.ndarray:
    data = rec.eeg_data(model.ch_names)
    X = np.stack([data[:, e - model.n_times + 1 : e + 1] for e in ends])
    return model.predict_proba(X)


@pytest.fixture(scope="module")
def replayed(live_setup, tmp_path_factory):
    """A whole recording replayed (thread) into a live session with markers and frames, and what it wrote."""
    rec, model, _ = live_setup
    out = tmp_path_factory.mktemp("live-out")
    prefix = _prefix("e2e")
    player = Replayer(rec, name_prefix=prefix, speed=SPEED)
    session = LiveSession(model, f"{prefix}-eeg", f"{prefix}-markers", f"{prefix}-frames", calibration_s=0,
                          out=out / "scores.parquet", labels_out=out / "labels.parquet",
                          outlet_name=f"{prefix}-intention", resolve_timeout_s=10, log=lambda m: None)
    session.open()
    from mne_lsl.lsl import StreamInlet

    from bci_brake.live.lsl import resolve

    listener = StreamInlet(resolve(f"{prefix}-intention", 10))
    listener.open_stream(timeout=10)
    received = []
    stop = threading.Event()

    def listen():
        while not stop.is_set():
            data, ts = listener.pull_chunk(timeout=0.1, max_samples=1024)
            if ts.size:
                received.append((np.array(data), ts.copy()))

    threads = [threading.Thread(target=listen), threading.Thread(target=player.run)]
    player.start()
    for t in threads:
        t.start()
    summary = session.run(idle_timeout_s=2.0)
    stop.set()
    for t in threads:
        t.join(30)
    player.close()
    listener._del()
    got = (np.concatenate([d for d, _ in received]), np.concatenate([t for _, t in received])) if received else None
    return {"session": session, "summary": summary, "player": player, "out": out, "received": got}


def test_live_scores_equal_offline_windows(live_setup, replayed):
    rec, model, _ = live_setup
    scores = replayed["session"].scores()
    n_grid = rec.raw.n_times // 10 - model.n_times // 10 + 1
    assert 0.5 * n_grid < len(scores) <= n_grid  # every step at most once; skipped steps are counted, not lost
    assert replayed["summary"]["n_scored"] + replayed["summary"]["n_skipped"] == n_grid
    ends = scores["sample"].to_numpy()
    assert np.all((ends + 1) % 10 == 0) and np.all(np.diff(ends) > 0)
    np.testing.assert_allclose(scores["p_brake"], _offline(rec, model, ends), rtol=0, atol=1e-9)
    assert (scores["i_eeg"] == (scores["p_brake"] >= model.threshold)).all()
    assert set(scores["quality"]) <= {"ok", "artifact"}
    # the scored instant is the EEG time of the window's last sample, on the sender's stamp scale
    player = replayed["player"]
    np.testing.assert_allclose(scores["lsl_time"], player.stamp(ends / rec.sfreq), atol=1e-9)
    assert (scores["behind_samples"] <= 2 * 10).all()
    ledger = ["added_ms", "age_ms", "compute_ms", "clock_offset_s", "clock_uncertainty_s"]
    assert np.isfinite(scores[ledger].to_numpy()).all()


def test_intention_outlet_carries_the_scores(live_setup, replayed):
    scores = replayed["session"].scores()
    data, ts = replayed["received"]
    assert data.shape[1] == 3 and len(ts) == len(scores)  # p_brake, i_eeg, quality code; nothing lost on loopback
    np.testing.assert_array_equal(data[:, 0], scores["p_brake"].to_numpy())
    np.testing.assert_array_equal(data[:, 1], scores["i_eeg"].to_numpy())
    np.testing.assert_array_equal(data[:, 2], (scores["quality"] != "ok").to_numpy(dtype=float))
    np.testing.assert_allclose(ts, scores["lsl_time"] + scores["clock_offset_s"], atol=1e-6)


def test_alarms_follow_the_cards_detection_rule(live_setup, replayed):
    _, model, _ = live_setup
    session, scores = replayed["session"], replayed["session"].scores()
    if replayed["summary"]["n_skipped"] and session.alarms.rule.k_consecutive > 1:
        pytest.skip("steps were skipped on this busy machine: a run of k steps does not continue across them live")
    expected = alarm_times(scores["t_eeg"].to_numpy(), scores["p_brake"].to_numpy(), model.threshold,
                           session.alarms.rule)
    np.testing.assert_allclose(scores.loc[scores["alarm"], "t_eeg"].to_numpy(), expected)


@pytest.mark.parametrize("accumulator", [{}, {"evidence_s": 0.2}, {"cusum_ref": 0.3}])
def test_online_alarm_rule_equals_offline(accumulator):
    rng = np.random.default_rng(0)
    t = np.arange(2000) * 0.05
    p = rng.random(t.size) ** 3
    state = _Alarms({"k_consecutive": 2, "refractory_s": 1.0, **accumulator}, 0.05)
    steps = [state.update(ti, pi, 0.5) for ti, pi in zip(t, p)]
    live = [ti for ti, (_, alarm) in zip(t, steps) if alarm]
    expected = alarm_times(t, p, 0.5, state.rule)
    assert expected.size > 5
    np.testing.assert_allclose(live, expected)
    np.testing.assert_array_equal([above for above, _ in steps], state.rule.evidence(p, 0.05) >= 0.5)


def test_live_frame_labels_match_bci_brake_label(live_setup, replayed):
    rec, model, _ = live_setup
    live = read_labels(replayed["out"] / "labels.parquet")
    assert list(live.columns) == list(LABEL_COLUMNS)
    offline = bb.label_frames(rec, model)
    assert live["frame"].tolist() == offline["frame"].tolist()  # every frame once, in frame order
    for col in ("subject", "session", "run", "model"):
        assert (live[col] == offline[col]).all(), col
    np.testing.assert_array_equal(live["t_sim"], offline["t_sim"])
    np.testing.assert_array_equal(live["i_brake"], offline["i_brake"])
    fit = replayed["summary"]["clock_fit"]
    assert fit is not None and fit["n_matched"] >= 3
    # the running fit maps frames within two EEG samples of the offline fit (triggers only, fewer of them)
    assert np.max(np.abs(live["t_eeg"] - offline["t_eeg"])) < 2 / rec.sfreq
    same = (np.floor(live["t_eeg"] * rec.sfreq + 1e-9) == np.floor(offline["t_eeg"] * rec.sfreq + 1e-9)).to_numpy()
    assert same.mean() > 0.5
    both = same & (live["quality"] == "ok").to_numpy()
    np.testing.assert_allclose(live.loc[both, "p_eeg"], offline.loc[both, "p_eeg"], rtol=0, atol=1e-9)
    # edge effect at the start: frames that waited for the first clock fit longer than the buffer holds
    differ = same & (live["quality"] != offline["quality"]).to_numpy()
    assert (live.loc[differ, "quality"] == "insufficient_context").all()
    if differ.any():
        assert live.loc[differ, "t_eeg"].max() < live.loc[live["quality"] == "ok", "t_eeg"].min()
    scored = np.isfinite(live["p_eeg"])
    np.testing.assert_array_equal(live["i_eeg"], np.where(scored, live["p_eeg"] >= model.threshold, 0))


def test_live_frame_labels_follow_the_cards_detection_rule(live_setup, tmp_path):
    rec, model, _ = live_setup
    p_offline = bb.label_frames(rec, model)["p_eeg"].to_numpy()
    threshold = float(np.nanquantile(p_offline, 0.8))
    other = copy.copy(model)  # the same scores, decided on their running mean over 200 ms
    other.card = dataclasses.replace(model.card, threshold=threshold,
                                     threshold_rule={**model.card.threshold_rule, "evidence_s": 0.2})
    prefix = _prefix("rule")
    player = Replayer(rec, name_prefix=prefix, speed=SPEED)
    session = LiveSession(other, f"{prefix}-eeg", f"{prefix}-markers", f"{prefix}-frames", calibration_s=0,
                          labels_out=tmp_path / "labels.parquet", outlet_name=f"{prefix}-intention",
                          resolve_timeout_s=10, log=lambda m: None).open()
    thread = threading.Thread(target=player.run)
    player.start()
    thread.start()
    session.run(idle_timeout_s=2.0)
    thread.join(30)
    player.close()
    live = read_labels(tmp_path / "labels.parquet")
    scored = np.isfinite(live["p_eeg"]).to_numpy()
    order = np.argsort(live["t_eeg"].to_numpy()[scored], kind="stable")
    p = live["p_eeg"].to_numpy()[scored][order]
    expected = np.zeros(len(live), dtype=np.int8)  # the evidence over the scored frames in time order, as in label
    expected[np.flatnonzero(scored)[order]] = session.alarms.rule.evidence(p, 0.05) >= threshold
    np.testing.assert_array_equal(live["i_eeg"], expected)
    assert (live["i_eeg"].to_numpy()[scored] != (live["p_eeg"].to_numpy()[scored] >= threshold)).any()


def test_frame_labels_a_cusum_was_not_fitted_for_are_refused_and_the_scores_kept(live_setup, tmp_path):
    rec, model, _ = live_setup
    other = copy.copy(model)  # a CUSUM fitted on scores every 100 ms; the frames come every 50 ms
    other.card = dataclasses.replace(model.card, threshold_rule={**model.card.threshold_rule, "cusum_ref": 0.3,
                                                                 "step_s": 0.1})
    prefix = _prefix("cusum")
    player = Replayer(rec, name_prefix=prefix, speed=SPEED)
    logged = []
    session = LiveSession(other, f"{prefix}-eeg", f"{prefix}-markers", f"{prefix}-frames", step_s=0.1,
                          calibration_s=0, out=tmp_path / "scores.parquet", labels_out=tmp_path / "labels.parquet",
                          outlet_name=f"{prefix}-intention", resolve_timeout_s=10, log=logged.append).open()
    thread = threading.Thread(target=player.run)
    player.start()
    thread.start()
    with pytest.raises(ValidationError, match=r"frames \(the frame log's step\): expected scores every 100 ms"):
        session.run(idle_timeout_s=2.0)
    thread.join(30)
    player.close()
    assert session.written == [tmp_path / "scores.parquet"] and not (tmp_path / "labels.parquet").exists()
    assert len(pd.read_parquet(tmp_path / "scores.parquet")) == session.counts["scored"] > 0
    assert sum("frame labels refused" in m for m in logged) == 1


def test_scores_file_holds_the_ledger_and_summary(replayed):
    scores = pd.read_parquet(replayed["out"] / "scores.parquet")
    assert len(scores) == replayed["summary"]["n_scored"]
    summary = read_summary(replayed["out"] / "scores.parquet")
    for key in ("added_ms_p50", "added_ms_p99", "age_ms_p99", "compute_ms_p50", "n_skipped", "n_lost_samples",
                "clock_offset_s", "clock_uncertainty_s", "lag_trend_ms_per_min"):
        assert key in summary
    assert summary["n_lost_samples"] == 0 and summary["n_gaps"] == 0
    assert replayed["session"].written == [replayed["out"] / "scores.parquet", replayed["out"] / "labels.parquet"]
    assert not list(replayed["out"].glob(".*tmp*"))  # atomic writes leave no temporaries


def _manual(rec, prefix, speed=1.0, **kw):
    """A replayer driven sample range by sample range (no pacing), for fault injection."""
    player = Replayer(rec, name_prefix=prefix, speed=speed, **kw)
    player.start()
    return player


def _manual_session(rec, model, tag: str, **options):
    """A manual replayer of `rec` and a session opened on its EEG stream: no calibration, no skipped steps and no
    messages unless `options` say otherwise. Returns (player, session, prefix)."""
    prefix = _prefix(tag)
    player = _manual(rec, prefix)
    options = {"calibration_s": 0, "max_lag_steps": 10**6, "outlet_name": f"{prefix}-intention",
               "log": lambda m: None, **options}
    return player, LiveSession(model, f"{prefix}-eeg", **options).open(), prefix


def test_windows_that_left_the_buffer_are_skipped_not_scored_from_overwritten_samples(live_setup):
    rec, model, _ = live_setup
    player, session, _ = _manual_session(rec, model, "cap", buffer_s=5.0)  # 1000 samples; no lag limit
    player.push_eeg(0, 6000)  # 30 s in one burst: most of its windows are gone from the buffer when it is read
    summary = session.run(idle_timeout_s=0.5)
    player.close()
    ends = session.scores()["sample"].to_numpy()
    assert summary["n_skipped"] > 0 and summary["n_scored"] == ends.size  # however the burst was pulled
    np.testing.assert_allclose(session.scores()["p_brake"], _offline(rec, model, ends), rtol=0, atol=1e-9)


def test_scores_are_written_when_the_last_frames_cannot_be_labelled(live_setup, tmp_path):
    rec, model, _ = live_setup
    player, session, _ = _manual_session(rec, model, "close", out=tmp_path / "scores.parquet")

    def server_gone(final=False):  # the last frames are scored at close: the server may be gone by then
        if final:
            raise BciBrakeError("scoring server: expected an answer, got connection refused")

    session._label_frames = server_gone
    player.push_eeg(0, 2000)
    with pytest.raises(BciBrakeError, match="connection refused"):
        session.run(idle_timeout_s=0.5)
    player.close()
    assert session.written == [tmp_path / "scores.parquet"] and read_summary(tmp_path / "scores.parquet")["n_scored"]


def test_a_step_of_fractional_samples_is_the_whole_samples_every_path_steps():
    from tests.helpers import erp_windowset

    model = bb.train(erp_windowset(n_subjects=2, sfreq=250.0), pipeline="lda-haufe", progress=False)
    session = LiveSession(model, "x-eeg", calibration_s=0, log=lambda m: None)  # 50 ms at 250 Hz: 12.5 samples
    assert session.step_n == 12 and session.step_s == pytest.approx(0.048)
    with pytest.raises(ValidationError, match=r"step_s: expected at least one sample \(0.004 s\), got 0.001"):
        LiveSession(model, "x-eeg", step_s=0.001, calibration_s=0)  # as the WebSocket stream refuses it


def test_a_nan_sample_from_the_sender_is_skipped_like_a_lost_one(live_setup):
    rec, model, _ = live_setup
    player, session, _ = _manual_session(rec, model, "nan")
    player.data = player.data.copy()
    player.data[1000, 3] = np.nan  # one channel of one sample: the session used to stop at the next window
    player.push_eeg(0, 3000)
    summary = session.run(idle_timeout_s=0.5)
    player.close()
    ends = session.scores()["sample"].to_numpy()
    assert summary["n_nonfinite_samples"] == 1 and ends.max() == 2999
    assert not np.any((ends - model.n_times + 1 <= 1000) & (ends >= 1000))
    # the windows that end before it are whole: scored, however the pull that brought the NaN was cut
    before = np.arange(model.n_times - 1, 1000, session.step_n)
    assert np.isin(before, ends).all(), sorted(set(before) - set(ends))
    np.testing.assert_allclose(session.scores()["p_brake"], _offline(rec, model, ends), rtol=0, atol=1e-9)


def _reversed_with_a_5_v_sample(model, calibration_s: float) -> LiveSession:
    """A session whose buffer holds what a sender with the model's channels reversed sent (what open() and the
    pulls set up), with 5 V at sample 1000 of the model's last channel: column 0 of the stream."""
    session = LiveSession(model, "eeg", calibration_s=calibration_s, log=lambda m: None)
    n_ch = len(model.input_ch_names)
    session._eeg_ch, session._picks, session._n_model = model.input_ch_names[::-1], np.arange(n_ch)[::-1], n_ch
    session._buf = np.random.default_rng(0).normal(0, 10e-6, (n_ch, 2 * session.cap))
    session._buf[n_ch - 1, 1000] = 5.0
    return session


def test_a_sample_beyond_1_v_is_named_as_the_sender_sent_it(synthetic_riemann):
    session = _reversed_with_a_5_v_sample(synthetic_riemann, 0)
    ends = list(range(300, 500, 10))  # windows before it: units are judged on the typical window (it is a pop)
    session._score_windows(np.stack([session._window(e) for e in ends]), ends)
    with pytest.raises(ValidationError, match=r"^eeg: expected samples within ±1 V .*got 5 V at channel 'O2' "
                                              r"\(column 0 as sent\), sample 1000$"):
        session._score_one(1009, 1009)
    with pytest.raises(ValidationError, match=r"got 5 V at channel 'O2' \(column 0 as sent\), sample 1000$"):
        session._score_windows(np.stack([session._window(e) for e in (900, 1100)]), [900, 1100])


def test_a_sample_beyond_1_v_in_the_calibration_span_is_named_as_the_sender_sent_it(synthetic_calibrated):
    session = _reversed_with_a_5_v_sample(synthetic_calibrated, 60)
    session._next, session._restarts = session.calib_n, []
    with pytest.raises(ValidationError, match=r"^calibration EEG: expected samples within ±1 V .*got 5 V at channel "
                                              r"'O2' \(column 0 as sent\), sample 1000$"):
        session._calibrate()


def test_a_stream_that_fails_to_resolve_releases_the_inlets_already_open(live_setup):
    rec, model, _ = live_setup
    prefix = _prefix("leak")
    player = _manual(rec, prefix)
    session = LiveSession(model, f"{prefix}-eeg", f"{prefix}-no-markers", f"{prefix}-frames", calibration_s=0,
                          outlet_name=f"{prefix}-intention", resolve_timeout_s=1.0, log=lambda m: None)
    with pytest.raises(ValidationError, match="marker stream: expected an LSL stream named"):
        session.open()
    deadline = time.monotonic() + 10
    # the EEG inlet, and the frames inlet its look-up opened, are let go
    while (player.eeg.has_consumers or player.frames.has_consumers) and time.monotonic() < deadline:
        player.push_eeg(0, 10)  # liblsl notices a consumer gone when it next sends
        player.frames.push_sample(rec.frames[list(FRAME_COLUMNS)].to_numpy(np.float64)[0])
        time.sleep(0.25)
    released = not (player.eeg.has_consumers or player.frames.has_consumers)
    player.close()
    assert released


def test_a_session_waiting_for_a_replay_gets_its_first_frames_and_markers(live_setup):
    """Started before the replay, which pushes as soon as its outlets exist: the marker and frame inlets open
    as their streams are found, not one after another behind the EEG's."""
    rec, model, _ = live_setup
    prefix = _prefix("first")
    session = LiveSession(model, f"{prefix}-eeg", f"{prefix}-markers", f"{prefix}-frames", calibration_s=0,
                          outlet_name=f"{prefix}-intention", resolve_timeout_s=20, log=lambda m: None)
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        opened = pool.submit(session.open)
        time.sleep(1.0)  # the session is looking for its streams
        player = Replayer(rec, name_prefix=prefix, speed=SPEED)
        player.start()
        stop = threading.Event()
        pushing = threading.Thread(target=player.run, kwargs={"stop": stop})
        pushing.start()
        try:
            opened.result(20)
            session.run(max_eeg_s=135.0)  # three lead_brake triggers by 131 s: a clock fit labels the frames
        finally:
            stop.set()
            pushing.join(30)
            session.close()
            player.close()
    labels = session.labels()
    # what a late inlet misses is lost for good: the EEG inlet, opened at once, misses about 3 s at this speed;
    # frame and marker inlets opened one after another behind it missed 6 s more
    first_eeg_s = (session._stamp0 - player.t0) * SPEED  # recording time of the first EEG sample received
    assert labels["t_sim"].iloc[0] < first_eeg_s + 2.0
    assert (np.diff(labels["frame"]) == 1).all()
    events = rec.events[rec.events["onset"].between(first_eeg_s, 130.0)]
    onsets = events["trial_type"].tolist()
    assert [m for _, m in session.markers][: len(onsets)] == onsets


def test_lost_samples_are_counted_and_never_scored_across(live_setup):
    rec, model, _ = live_setup
    player, session, _ = _manual_session(rec, model, "lost")
    a, b, c = 2000, 2137, 5000
    player.push_eeg(0, a)
    player.push_eeg(b, c)  # samples [a, b) never sent: an amplifier dropout
    summary = session.run(idle_timeout_s=0.5)
    player.close()
    assert summary["n_lost_samples"] == b - a and summary["n_gaps"] == 1
    ends = session.scores()["sample"].to_numpy()
    starts = ends - model.n_times + 1
    assert not np.any((starts < b) & (ends >= a))  # no scored window holds a lost sample
    # every window before the dropout is scored, even those pulled together with samples after it
    np.testing.assert_array_equal(ends[ends < a], np.arange(model.n_times - 1, a, 10))
    assert ends.max() == c - 1 - (c % 10)  # scoring resumed after the gap, on the same grid
    assert np.any(starts >= b)
    np.testing.assert_allclose(session.scores()["p_brake"], _offline(rec, model, ends), rtol=0, atol=1e-9)


def test_chunks_stamped_when_pushed_are_not_lost_samples(live_setup):
    # an amplifier that stamps each 10-sample block when it pushes it: every block 0-8 ms late
    rec, model, _ = live_setup
    player, session, _ = _manual_session(rec, model, "jitter")
    a, b = 1500, 1537
    late = np.repeat(np.random.default_rng(0).uniform(0, 0.008, a // 10), 10)
    # one push (a burst of 150 small pushes before the session pulls can break liblsl's transmission)
    player.eeg.push_chunk(player.data[:a], player.stamp(np.arange(a) / rec.sfreq) + late)
    player.push_eeg(b, 2500)  # and a real dropout
    summary = session.run(idle_timeout_s=0.5)
    player.close()
    # the dropout is measured from jittered stamps: to within the jitter (8 ms, 1.6 samples)
    assert summary["n_restarts"] == 0 and summary["n_gaps"] == 1 and abs(summary["n_lost_samples"] - (b - a)) <= 2
    scores = session.scores()
    ends = scores["sample"].to_numpy()
    before = ends < a
    np.testing.assert_array_equal(ends[before], np.arange(model.n_times - 1, a, 10))  # every block, none lost
    np.testing.assert_allclose(scores["p_brake"][before], _offline(rec, model, ends[before]), rtol=0, atol=1e-9)
    assert np.all(ends[~before] - model.n_times + 1 >= b - 2)  # nothing scored across the dropout


def test_dropouts_within_the_stamp_jitter_tolerance_are_lost_samples_not_a_drift(live_setup):
    """Ten 3-sample dropouts, each within the 20 ms the stamps may jitter: they were taken for jitter, and the
    samples after them sat 3 places earlier each time (150 ms early at the end, before the markers and frames)."""
    rec, model, _ = live_setup
    player, session, _ = _manual_session(rec, model, "short-drops")
    keep = np.ones(6400, bool)
    for a in range(1000, 6000, 500):
        keep[a : a + 3] = False
    sent = np.flatnonzero(keep)
    player.eeg.push_chunk(player.data[sent], player.stamp(sent / rec.sfreq))
    summary = session.run(idle_timeout_s=0.5)
    player.close()
    assert summary["n_lost_samples"] == 30 and summary["n_gaps"] == 10 and summary["n_restarts"] == 0
    scores = session.scores()
    ends = scores["sample"].to_numpy()
    np.testing.assert_allclose(scores["lsl_time"], player.stamp(ends / rec.sfreq), atol=1e-9)  # each in its place
    starts = ends - model.n_times + 1
    assert not any(((starts < a + 3) & (ends >= a)).any() for a in range(1000, 6000, 500))
    np.testing.assert_allclose(scores["p_brake"], _offline(rec, model, ends), rtol=0, atol=1e-9)


def _calibrated_replay(rec, model, tag: str):
    """A session that calibrates on the first 10 s, run over the first 15 s of `rec`: (session, summary, prefix)."""
    player, session, prefix = _manual_session(rec, model, tag, calibration_s=10.0)
    player.push_eeg(0, 3000)
    summary = session.run(idle_timeout_s=0.5)
    player.close()
    return session, summary, prefix


def test_calibration_span_is_not_scored(live_setup):
    rec, model, _ = live_setup
    session, _, _ = _calibrated_replay(rec, model, "calib")
    ends = session.scores()["sample"].to_numpy()
    # the first score is the first window on the grid 199 + 10 k after the 2000 calibration samples, as the
    # online evaluation and WebSocket streams schedule it
    assert ends.min() == 2009 and ends.size == (2999 - 2009) // 10 + 1


def test_live_grid_is_the_offline_grid_for_any_step(live_setup):
    rec, model, _ = live_setup
    player, session, _ = _manual_session(rec, model, "grid", step_s=0.03)
    player.push_eeg(0, 600)
    session.run(idle_timeout_s=0.5)
    player.close()
    np.testing.assert_array_equal(session.scores()["sample"], np.arange(model.n_times - 1, 600, 6))


def test_session_stopped_before_its_calibration_says_so(live_setup, synthetic_calibrated, tmp_path):
    import pyarrow.parquet as pq

    rec, _, _ = live_setup
    player, session, _ = _manual_session(rec, synthetic_calibrated, "pending", calibration_s=10.0,
                                         out=tmp_path / "scores.parquet")
    player.push_eeg(0, 1000)
    summary = session.run(idle_timeout_s=0.5)
    player.close()
    assert summary["calibration"] == "pending" and summary["n_scored"] == 0
    # no rows, the scores file's schema all the same (its float columns were untyped)
    types = {f.name: str(f.type) for f in pq.read_schema(tmp_path / "scores.parquet")}
    assert types["t_eeg"] == types["p_brake"] == types["age_ms"] == "double" and types["sample"] == "int64"


def test_frame_labels_of_a_session_stopped_before_its_calibration_are_not_written(live_setup, synthetic_calibrated,
                                                                                  tmp_path):
    # the clock fit exists (three triggers by 131 s), the frames cannot be scored yet: no labels file, rather than
    # an empty one that says nothing of the frames received (and replaces an earlier session's labels), and an
    # error after the scores are written, as for any labels file asked for and not written
    rec, _, _ = live_setup
    prefix = _prefix("pending-labels")
    player = _manual(rec, prefix)
    out = tmp_path / "labels.parquet"
    out.write_bytes(b"an earlier session's labels")
    session = LiveSession(synthetic_calibrated, f"{prefix}-eeg", f"{prefix}-markers", f"{prefix}-frames",
                          calibration_s=175.0, out=tmp_path / "scores.parquet", labels_out=out,
                          outlet_name=f"{prefix}-intention", log=lambda m: None).open()
    player.step(player.t0 + 170.0)  # 170 s of EEG with its markers and frames, at once
    with pytest.raises(ModelError, match=r"^labels: expected a session past its calibration span \(175 s\), got "
                                         r"one stopped before; \d+ frames not labelled, .*labels.parquet not written$"):
        session.run(idle_timeout_s=2.0)
    player.close()
    summary = session.summary()
    assert summary["calibration"] == "pending" and summary["n_frames"] > 0 and session.clock.fit is not None
    assert session.written == [tmp_path / "scores.parquet"] and out.read_bytes() == b"an earlier session's labels"


def test_frame_labels_of_a_session_stopped_before_its_clock_fit_are_not_written(live_setup, tmp_path):
    from bci_brake.alignment import AlignmentError

    rec, model, _ = live_setup
    prefix = _prefix("no-fit-labels")
    player = _manual(rec, prefix)
    out = tmp_path / "labels.parquet"
    session = LiveSession(model, f"{prefix}-eeg", f"{prefix}-markers", f"{prefix}-frames", calibration_s=0,
                          out=tmp_path / "scores.parquet", labels_out=out, outlet_name=f"{prefix}-intention",
                          log=lambda m: None).open()
    player.step(player.t0 + 60.0)  # two lead_brake triggers (13 s, 57 s): no clock fit
    with pytest.raises(AlignmentError, match=r"^labels: expected a clock fit \(3 simulator triggers paired with "
                                             r"lead_brake markers\), got none \(triggers: 2, markers: 2\); \d+ "
                                             r"frames not labelled, .*labels.parquet not written$"):
        session.run(idle_timeout_s=2.0)
    player.close()
    assert session.written == [tmp_path / "scores.parquet"] and not out.exists()
    assert session.summary()["n_scored"] > 0


def test_frames_that_waited_for_the_clock_fit_are_labelled_a_slice_per_pass(live_setup):
    # the first fit comes with the third trigger (131 s): ~2600 frames wait for it, which one pass labelled at once
    # (1.7 s at 2x replay speed: 67 steps of EEG skipped, 0.45 GB more memory)
    from bci_brake.live.session import _LABEL_SLICE

    rec, model, _ = live_setup
    prefix = _prefix("backlog")
    player = _manual(rec, prefix)
    session = LiveSession(model, f"{prefix}-eeg", f"{prefix}-markers", f"{prefix}-frames", calibration_s=0,
                          outlet_name=f"{prefix}-intention", log=lambda m: None).open()
    label, per_pass = session._label_frames, []

    def counted(final=False):
        before = sum(len(b["frame"]) for b in session._labels)
        label(final)
        if not final:
            per_pass.append(sum(len(b["frame"]) for b in session._labels) - before)

    session._label_frames = counted
    player.step(player.t0 + 140.0)
    session.run(idle_timeout_s=2.0)
    player.close()
    assert max(per_pass) == _LABEL_SLICE and per_pass.count(_LABEL_SLICE) > 10
    assert len(session.labels()) == session.counts["frames"]  # the rest at the end: every frame received


def test_a_calibration_too_short_for_the_score_statistics_is_refused_up_front(synthetic_calibrated):
    # 2 s hold a window and its re-centring second, not the 100 scores the score statistics need
    with pytest.raises(ValidationError, match=r"calibration_s: expected at least .* s for .*\(100 scores every"):
        LiveSession(synthetic_calibrated, "no-such-stream", calibration_s=2.0)
    with pytest.raises(ValidationError, match=r"calibration_s: expected at least .* got 0.001$"):  # no sample, no skip
        LiveSession(synthetic_calibrated, "no-such-stream", calibration_s=0.001)


def test_unwritable_outputs_are_refused_before_the_session(live_setup, tmp_path):
    _, model, _ = live_setup
    (tmp_path / "afile").write_text("")
    for kw in ({"out": tmp_path / "afile" / "scores.parquet"}, {"labels_out": tmp_path / "afile" / "labels.csv",
                                                                "marker_stream": "m", "frames_stream": "f"}):
        with pytest.raises(ValidationError, match="expected a writable directory, got a file"):
            LiveSession(model, "no-such-stream", **kw)


@pytest.fixture(scope="module")
def recentred_model():
    from bci_brake.pipelines.config import load_pipeline_config
    from tests.helpers import erp_windowset

    config = copy.deepcopy(load_pipeline_config("riemann-xdawn-ts"))
    config["recentering"] = "unsupervised"
    model = bb.train(erp_windowset(n_subjects=2), pipeline=config, progress=False)  # a subset of the cap
    assert model.needs_reference
    return model


def test_recentred_model_calibrates_on_the_first_seconds(live_setup, recentred_model):
    rec, _, _ = live_setup
    model = copy.deepcopy(recentred_model)
    offline = copy.deepcopy(model)
    session, summary, _ = _calibrated_replay(rec, model, "recentre")
    assert summary["calibration"] == "recentering" and summary["calibration_windows"] == 10
    data = rec.eeg_data(model.ch_names)
    calib_ends = np.arange(model.n_times - 1, 2000, 200)  # one window per second of the first 10 s
    offline.set_reference(np.stack([data[:, e - model.n_times + 1 : e + 1] for e in calib_ends]))
    ends = session.scores()["sample"].to_numpy()
    assert ends.min() == 2009
    np.testing.assert_allclose(session.scores()["p_brake"], _offline(rec, offline, ends), rtol=0, atol=1e-9)


def test_a_dropout_late_in_the_calibration_span_calibrates_on_the_eeg_before_it(live_setup, recentred_model):
    rec, _, _ = live_setup
    model = copy.deepcopy(recentred_model)
    player, session, _ = _manual_session(rec, model, "calib-gap", calibration_s=10.0)
    player.push_eeg(0, 1990)  # 9.95 s of the 10 s span, a 0.1 s dropout, then 10 s more
    player.push_eeg(2010, 4000)
    summary = session.run(idle_timeout_s=0.5)
    player.close()
    assert summary["calibration"] == "recentering" and summary["calibration_windows"] == 9  # ends 199 … 1799
    offline = copy.deepcopy(recentred_model)
    data = rec.eeg_data(model.ch_names)
    offline.set_reference(np.stack([data[:, e - model.n_times + 1 : e + 1] for e in range(199, 1990, 200)]))
    ends = session.scores()["sample"].to_numpy()
    assert ends.min() >= 2010 + model.n_times - 1
    np.testing.assert_allclose(session.scores()["p_brake"], _offline(rec, offline, ends), rtol=0, atol=1e-9)


@pytest.mark.parametrize("dropout", [0, 20])
def test_a_pull_past_the_calibration_span_calibrates_on_the_whole_span(live_setup, recentred_model, dropout):
    # the buffer holds the span and one window (as the defaults, 120 s each): a pull that runs more than a window
    # past the span's end (or past a dropout that ends it) overwrote its first seconds before the model was
    # calibrated on it
    rec, _, _ = live_setup
    model = copy.deepcopy(recentred_model)
    player, session, _ = _manual_session(rec, model, "calib-burst", calibration_s=10.0, buffer_s=5.0)
    assert session.cap == 2000 + model.n_times
    player.push_eeg(0, 2000 - dropout)
    player.push_eeg(2000, 3200)
    time.sleep(1.0)  # the inlet holds it all: one pull
    summary = session.run(idle_timeout_s=0.5)
    player.close()
    assert summary["calibration_windows"] == 10 - (dropout > 0)
    offline = copy.deepcopy(recentred_model)
    data = rec.eeg_data(model.ch_names)
    offline.set_reference(np.stack([data[:, e - model.n_times + 1 : e + 1]
                                    for e in range(199, 2000 - dropout, 200)]))  # fmt: skip
    ends = session.scores()["sample"].to_numpy()
    assert ends.min() == (2009 if not dropout else 2000 + model.n_times - 1)
    np.testing.assert_allclose(session.scores()["p_brake"], _offline(rec, offline, ends), rtol=0, atol=1e-9)


def test_a_gap_that_outruns_the_calibration_span_is_one_clear_error():
    import types

    session = object.__new__(LiveSession)  # the buffer alone: 5 s at 200 Hz, a 3 s span, 1 s windows
    session.cap, session.calib_n, session.sfreq, session.calibration_s = 1000, 600, 200.0, 3.0
    session._n_model, session._next, session._last_stamp, session._valid_from, session._restarts = 2, 0, None, 0, []
    session._calibrated = False
    session._buf, session._stamp, session._arrival = np.full((2, 2000), np.nan), np.zeros(1000), np.zeros(1000)
    session.counts = {"restarts": 0, "lost_samples": 0, "gaps": 0}
    session.alarms = types.SimpleNamespace(interrupt=lambda: None)
    session.scorer = types.SimpleNamespace(n_times=200, key="m", needs_reference=True, bundle=None,
                                           score_calibration=None)
    session._place(np.ones((500, 2)), np.arange(500.0), np.zeros(500), np.zeros(500, bool), 0.5, 0.0)  # 2.5 s
    late = np.r_[1500, np.zeros(899)]  # then a 7.5 s dropout: the span left the buffer, calibrated on as it ends
    with pytest.raises(ModelError, match=r"m: expected calibration EEG from the first 3 s, got at most 0.0 s"):
        session._place(np.ones((900, 2)), np.arange(900.0), late, np.zeros(900, bool), 0.5, 0.0)
    assert session._calibration_run()[1] - session._calibration_run()[0] == 0


def _restarted_session(rec, model, tag: str):
    """A session over 2000 samples, a sender restart (stamps 5 s back), then 2000 more: (session, summary)."""
    player, session, _ = _manual_session(rec, model, tag)
    stamps = player.stamp(np.arange(4000) / rec.sfreq)
    player.eeg.push_chunk(player.data[:2000], stamps[:2000])
    time.sleep(0.3)
    player.eeg.push_chunk(player.data[2000:4000], stamps[2000:4000] - 5.0)
    summary = session.run(idle_timeout_s=0.5)
    player.close()
    return session, summary


def test_a_sender_restart_interrupts_the_detection_rule(live_setup):
    rec, model, _ = live_setup
    always = copy.copy(model)  # every step is above threshold; an alarm takes 3 steps in a row
    always.card = dataclasses.replace(model.card, threshold=0.0, threshold_rule={
        **model.card.threshold_rule, "k_consecutive": 3, "refractory_s": 0.0})
    session, summary = _restarted_session(rec, always, "restart-rule")
    assert summary["n_restarts"] == 1
    scores = session.scores()
    # the windows across the restart are not scored, and the run of steps starts again after it
    assert scores.loc[scores["alarm"], "sample"].tolist() == [219, 2219]


def test_frame_windows_across_a_sender_restart_are_not_scored(live_setup):
    from bci_brake.alignment import AlignmentFit

    rec, model, _ = live_setup
    session, _ = _restarted_session(rec, model, "restart-frames")
    # two frames labelled by hand, on the identity clock
    session.clock.fit = AlignmentFit(0.0, 0.0, 0.0, 0.0, 3, 3, 3, "triggers")
    session._pending_frames = [np.array([1, 10.25, 0, 0, 0, 0, 0, 0.0]), np.array([2, 11.5, 0, 0, 0, 0, 0, 0.0])]
    session._label_frames()
    labels = session.labels()
    assert labels["quality"].tolist() == ["insufficient_context", "ok"]  # samples 1851..2050 span the restart
    assert np.isnan(labels["p_eeg"].iloc[0]) and np.isfinite(labels["p_eeg"].iloc[1])


def test_a_frame_stamped_far_beyond_the_stream_is_outside_it(live_setup):
    from bci_brake.alignment import AlignmentFit

    rec, model, _ = live_setup
    session, _ = _restarted_session(rec, model, "far-frames")
    session.clock.fit = AlignmentFit(0.0, 0.0, 0.0, 0.0, 3, 3, 3, "triggers")
    # 1e17 s overflowed int64 samples and wrapped round to a sample before the stream
    session._pending_frames = [np.array([1, 1e17, 0, 0, 0, 0, 0, 0.0]), np.array([2, 11.5, 0, 0, 0, 0, 0, 0.0])]
    session._label_frames()
    assert session.labels()["quality"].tolist() == ["ok"]  # the far frame waits: its sample has not arrived
    session._label_frames(final=True)
    labels = session.labels()
    assert labels["quality"].tolist() == ["outside_recording", "ok"] and np.isnan(labels["p_eeg"].iloc[0])


def test_score_calibrated_model_calibrates_to_the_live_driver(live_setup, synthetic_calibrated):
    import copy

    rec, _, _ = live_setup
    model = synthetic_calibrated
    session, summary, prefix = _calibrated_replay(rec, model, "drivercal")
    assert summary["calibration"] == "driver"
    data = rec.eeg_data(model.ch_names)
    state = synthetic_calibrated.driver_state(data[:, :2000], seconds=10.0)  # what label and online compute
    assert session.scorer.bundle.driver == state
    assert model.driver is None  # the session calibrated its own copy: the next session starts afresh
    scores = session.scores()
    ends = scores["sample"].to_numpy()
    assert ends.min() == 2009
    X = np.stack([data[:, e - model.n_times + 1 : e + 1] for e in ends])
    np.testing.assert_allclose(scores["p_brake"], synthetic_calibrated.predict_proba(X, driver=state), rtol=0,
                               atol=1e-9)
    # calibration_s=0: scored from the first window with the training drivers' statistics
    fresh = copy.deepcopy(synthetic_calibrated)
    session = LiveSession(fresh, f"{prefix}-eeg", calibration_s=0, max_lag_steps=10**6,
                          outlet_name=f"{prefix}-intention2", log=lambda m: None)
    assert not session.calibrating and fresh.driver is None


def test_stream_that_stops_and_returns(live_setup):
    rec, model, _ = live_setup
    messages = []
    player, session, _ = _manual_session(rec, model, "stall", stall_s=0.2, log=messages.append)
    stop = threading.Event()
    result = {}
    worker = threading.Thread(target=lambda: result.update(session.run(stop=stop)))
    worker.start()
    player.push_eeg(0, 400)
    time.sleep(1.5)  # the stream goes silent
    player.push_eeg(400, 2000)  # and comes back where it stopped
    deadline = time.monotonic() + 10
    while session._next < 2000 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.2)
    stop.set()
    worker.join(10)
    player.close()
    assert result["n_stalls"] >= 1 and result["n_lost_samples"] == 0
    assert any("no EEG" in m for m in messages) and any("data again" in m for m in messages)
    assert session.scores()["sample"].max() == 1999


def _stop_when_received(session, n: int, stop: threading.Event, worker: threading.Thread) -> None:
    """Wait (30 s at most) until `session` holds `n` samples, then stop its run in `worker`."""
    deadline = time.monotonic() + 30
    while session._next < n and time.monotonic() < deadline:
        time.sleep(0.1)
    stop.set()
    worker.join(10)


def test_outlet_that_is_recreated_is_recovered(live_setup):
    rec, model, _ = live_setup
    player, session, prefix = _manual_session(rec, model, "recover")
    stop = threading.Event()
    result = {}
    worker = threading.Thread(target=lambda: result.update(session.run(stop=stop)))
    worker.start()
    player.push_eeg(0, 1000)
    time.sleep(0.3)
    t0 = player.t0
    player.close()  # the amplifier software restarts: same source id, new outlet
    again = Replayer(rec, name_prefix=prefix)
    again.start(t0)
    # sent once the session listens again (liblsl's recovery or the session's own search; 60 s for loaded machines)
    assert again.eeg.wait_for_consumers(60), "the session did not connect to the recreated outlet within 60 s"
    again.push_eeg(1400, 3000)
    _stop_when_received(session, 3000, stop, worker)
    again.close()
    assert session._next == 3000, f"expected the samples up to 3000 after the restart, got {session._next}: {result}"
    assert result["n_gaps"] >= 1 and result["n_lost_samples"] >= 400
    ends = session.scores()["sample"].to_numpy()
    np.testing.assert_allclose(session.scores()["p_brake"], _offline(rec, model, ends), rtol=0, atol=1e-9)


def test_a_restarted_sender_with_a_pedal_channel_is_scored_on(live_setup):
    from mne_lsl.lsl import StreamInfo, StreamOutlet, local_clock

    rec, model, _ = live_setup
    name = f"{_prefix('pedal')}-eeg"
    data = rec.eeg_data(model.ch_names)

    def outlet(extra):
        info = StreamInfo(name, "EEG", len(model.ch_names) + len(extra), rec.sfreq, "float64", name)
        info.set_channel_names(list(model.ch_names) + extra)
        info.set_channel_units("volts")
        return StreamOutlet(info, chunk_size=10)

    first = outlet([])
    session = LiveSession(model, name, calibration_s=0, max_lag_steps=10**6, outlet_name=f"{name}-i", stall_s=0.2,
                          log=lambda m: None).open()
    stop, result = threading.Event(), {}
    worker = threading.Thread(target=lambda: result.update(session.run(stop=stop)))
    worker.start()
    t0 = local_clock()
    first.push_chunk(np.ascontiguousarray(data[:, :1000].T), t0 + np.arange(1000) / rec.sfreq)
    time.sleep(0.5)
    first._del()
    again = outlet(["brake"])  # the sender restarts, now sending its pedal too
    assert again.wait_for_consumers(60), "the session did not connect to the restarted sender within 60 s"
    again.push_chunk(np.ascontiguousarray(np.vstack([data[:, 1400:3000], np.zeros((1, 1600))]).T),
                     t0 + np.arange(1400, 3000) / rec.sfreq)
    _stop_when_received(session, 3000, stop, worker)
    again._del()
    assert session._next == 3000 and result["n_reconnects"] >= 1, result
    ends = session.scores()["sample"].to_numpy()
    assert ends.max() >= 2900
    np.testing.assert_allclose(session.scores()["p_brake"], _offline(rec, model, ends), rtol=0, atol=1e-9)


def test_stalled_consumer_skips_to_the_newest_data(live_setup):
    rec, model, _ = live_setup
    prefix = _prefix("slow")
    player = Replayer(rec, name_prefix=prefix, speed=2.0)
    session = LiveSession(model, f"{prefix}-eeg", calibration_s=0, outlet_name=f"{prefix}-intention",
                          log=lambda m: None).open()
    score = session.scorer.score

    def slow(X, **kwargs):  # a scorer three steps slower than the stream
        time.sleep(0.08)
        return score(X, **kwargs)

    session.scorer.score = slow
    stop = threading.Event()
    worker = threading.Thread(target=player.run, kwargs={"stop": stop})
    player.start()
    worker.start()
    summary = session.run(max_eeg_s=20.0)
    stop.set()
    worker.join(10)
    player.close()
    scores = session.scores()
    assert summary["n_skipped"] > 0
    assert (scores["behind_samples"] <= session.max_lag_steps * session.step_n).all()
    assert summary["n_scored"] + summary["n_skipped"] >= (20.0 * rec.sfreq - model.n_times) // 10 - 2


def test_replay_loop_sends_frames_before_the_eeg_once(live_setup):
    """Frames logged before the EEG began belong to the first pass: on the next one the simulator clock of the
    frames stream would step back. Channels are taken in any spelling, sent in the file's."""
    rec, _, _ = live_setup
    player = Replayer(rec, name_prefix=_prefix("loop"), channels=[n.upper() for n in rec.eeg_names[:3]])
    player.close()
    assert player.ch_names[:3] == rec.eeg_names[:3]

    class Recorder:
        def __init__(self):
            self.stamps, self.frames = [], []

        def push_chunk(self, data, stamps):
            self.stamps.extend(stamps)

        def push_sample(self, row, stamp):
            self.stamps.append(stamp)
            self.frames.append(row[0])

    player.eeg, player.markers, player.frames = Recorder(), Recorder(), Recorder()
    player.frame_t_eeg = player.frame_t_eeg - 4.0  # the log began 4 s before the EEG
    early = int((player.frame_t_eeg < 0).sum())
    player.start(0.0)
    per_pass = []
    for now in np.arange(0.0, 3 * player.duration_s, 0.5):
        if not player.step(now):
            per_pass.append(len(player.frames.stamps) - sum(per_pass))
            if len(per_pass) == 2:
                break
            player.rewind()
    assert early > 0 and per_pass[1] == per_pass[0] - early
    assert (np.diff(player.frames.stamps) > 0).all()  # the simulator clock runs on across passes
    # and so do its frame numbers, on the frame clock: one row per frame in live labels, a regular clock to fit
    frames = np.array(player.frames.frames)
    assert (np.diff(frames) > 0).all()
    first = rec.frames["frame"].to_numpy()[early : early + per_pass[1]]
    np.testing.assert_array_equal(frames[per_pass[0]:], first + round(player.duration_s / 0.05))


def test_replay_refuses_a_stopped_frame_clock_before_any_outlet(live_setup, monkeypatch):
    """A frame log whose t_sim stands still has no clock to run on across passes: the replay took a frame period of
    about 1e-18 s from it and sent frame numbers of -6e19 on the second pass of --loop. Refused, with no stream."""
    import mne_lsl.lsl

    rec, _, _ = live_setup
    outlets = []
    monkeypatch.setattr(mne_lsl.lsl, "StreamOutlet", lambda *a, **k: outlets.append(a))
    stopped = dataclasses.replace(rec, frames=rec.frames.assign(t_sim=5.0))
    with pytest.raises(ValidationError, match=rf"^{rec.key} frames: expected t_sim increasing over the log, got 5 s "
                                              rf"in all {len(rec.frames)} frames$"):
        Replayer(stopped, name_prefix=_prefix("stopped"))
    assert outlets == []


def test_a_slow_replay_sees_a_stop_within_a_fraction_of_a_second(live_setup):
    """At speed 1e-6 one 10 ms chunk lasts almost three hours: the wait for it must not hide a stop."""
    rec, _, _ = live_setup
    player = Replayer(rec, name_prefix=_prefix("slow"), speed=1e-6)
    stop = threading.Event()
    thread = threading.Thread(target=player.run, kwargs={"stop": stop}, daemon=True)
    try:
        thread.start()
        time.sleep(0.5)
        stop.set()
        thread.join(5.0)
        assert not thread.is_alive()
    finally:
        player.close() if not thread.is_alive() else None


def test_wrong_channel_set_is_one_clear_error(live_setup):
    rec, model, _ = live_setup
    prefix = _prefix("chan")
    player = Replayer(rec, name_prefix=prefix, channels=rec.eeg_names[:-1])
    try:
        with pytest.raises(ChannelError, match=rf"{rec.eeg_names[-1]}"):
            LiveSession(model, f"{prefix}-eeg", calibration_s=0, outlet_name=f"{prefix}-intention").open()
    finally:
        player.close()


def test_an_eeg_stream_that_does_not_match_is_reported_before_a_missing_marker_stream(live_setup):
    """The streams are looked up together; the EEG stream's mismatch is still the error, not the marker stream
    that was never found (which took the whole look-up timeout to report)."""
    rec, model, _ = live_setup
    prefix = _prefix("chan-first")
    player = Replayer(rec, name_prefix=prefix, channels=rec.eeg_names[:-1])
    try:
        with pytest.raises(ChannelError, match=rf"{rec.eeg_names[-1]}"):
            LiveSession(model, f"{prefix}-eeg", f"{prefix}-no-markers", calibration_s=0, resolve_timeout_s=60,
                        outlet_name=f"{prefix}-intention", log=lambda m: None).open()
    finally:
        player.close()


@pytest.mark.parametrize("case", ["units", "rate"])
def test_wrong_units_or_rate_is_one_clear_error(live_setup, case):
    from mne_lsl.lsl import StreamInfo, StreamOutlet

    _, model, _ = live_setup
    prefix = _prefix(case)
    info = StreamInfo(f"{prefix}-eeg", "EEG", len(model.ch_names), 100.0 if case == "rate" else model.sfreq,
                      "float64", f"{prefix}-eeg")
    info.set_channel_names(model.ch_names)
    info.set_channel_units("none" if case == "units" else "volts")
    outlet = StreamOutlet(info)
    try:
        match = "unit: expected volts" if case == "units" else "sampling rate"
        with pytest.raises(ValidationError, match=match):
            LiveSession(model, f"{prefix}-eeg", calibration_s=0, outlet_name=f"{prefix}-intention").open()
    finally:
        outlet._del()


def test_microvolt_stream_is_scaled_to_volts(live_setup):
    from mne_lsl.lsl import StreamInfo, StreamOutlet

    rec, model, _ = live_setup
    prefix = _prefix("uv")
    info = StreamInfo(f"{prefix}-eeg", "EEG", len(model.ch_names), model.sfreq, "float64", f"{prefix}-eeg")
    info.set_channel_names(model.ch_names)
    info.set_channel_units("microvolts")
    outlet = StreamOutlet(info, chunk_size=10)
    session = LiveSession(model, f"{prefix}-eeg", calibration_s=0, max_lag_steps=10**6,
                          outlet_name=f"{prefix}-intention", log=lambda m: None).open()
    from mne_lsl.lsl import local_clock

    data = rec.eeg_data(model.ch_names)[:, :1000]
    outlet.push_chunk(np.ascontiguousarray(data.T * 1e6), local_clock() + np.arange(1000) / model.sfreq)
    session.run(idle_timeout_s=0.5)
    outlet._del()
    ends = session.scores()["sample"].to_numpy()
    assert ends.size == (1000 - model.n_times) // 10 + 1
    np.testing.assert_allclose(session.scores()["p_brake"], _offline(rec, model, ends), rtol=0, atol=1e-9)


def test_online_clock_converges_on_the_true_line():
    rng = np.random.default_rng(1)
    offset, drift = 2.5, 40.0
    clock = OnlineClock(200.0)
    frames = np.arange(0, 20 * 300)
    t_sim = frames * 0.05 + rng.normal(0, 0.0005, frames.size)
    trig = set(rng.choice(frames[100:], 12, replace=False))
    for f, t in zip(frames, t_sim):
        clock.add_frame(f, t, f in trig)
        if f in trig:
            clock.add_eeg_marker(np.floor((f * 0.05 * (1 + drift * 1e-6) + offset) * 200) / 200)  # sample-quantised
    assert clock.fit is not None and clock.fit.n_matched == 12
    assert abs(clock.fit.offset_s - offset) < 0.005 and abs(clock.fit.drift_ppm - drift) < 100


def test_cli_errors_are_one_line(live_setup, capsys):
    from bci_brake.cli import main

    _, _, path = live_setup
    with pytest.raises(SystemExit) as exc:
        main(["live", "--model", str(path), "--eeg-stream", _prefix("none"), "--resolve-timeout-s", "0.3"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: eeg stream: expected an LSL stream named")
    with pytest.raises(SystemExit) as exc:
        main(["live", "--model", str(path), "--eeg-stream", "x", "--labels-out", "l.parquet"])
    assert exc.value.code == 2 and "expected --frames-stream and --marker-stream" in capsys.readouterr().err


def test_cli_live_stopped_by_an_error_says_what_it_wrote(monkeypatch, tmp_path, capsys):
    """The session writes its outputs when it stops, on an error too: the command names them before the error."""
    import types

    from bci_brake.cli import main

    class Failing:
        def __init__(self, *args, out=None, **kwargs):
            self.out, self.written = out, []
            self.scorer, self.step_s = types.SimpleNamespace(key="m@1"), 0.05

        def open(self, stop):
            pass

        def run(self, stop, max_eeg_s):
            self.written.append(self.out)  # as close() does before the error is raised
            raise ModelError("m@1: expected a window in volts, got a pop")

    monkeypatch.setattr("bci_brake.live.session.LiveSession", Failing)
    with pytest.raises(SystemExit) as exc:
        main(["live", "--model", "m", "--eeg-stream", "x", "--out", str(tmp_path / "s.parquet")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and err[-2:] == [f"wrote {tmp_path / 's.parquet'}",
                                                "error: m@1: expected a window in volts, got a pop"]


def test_cli_live_quits_on_a_second_signal_while_the_session_still_ends(monkeypatch, capsys):
    """A session slow to end after the first Ctrl-C (a stalled server, a slow disk): the second one quits at once;
    it was only remembered, and the command went on waiting."""
    import types

    from bci_brake.cli import main

    class Stuck:
        def __init__(self, *args, **kwargs):
            self.written, self.scorer, self.step_s = [], types.SimpleNamespace(key="m@1"), 0.05

        def open(self, stop):
            pass

        def run(self, stop, max_eeg_s):
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.wait(10)
            os.kill(os.getpid(), signal.SIGINT)
            deadline = time.monotonic() + 10  # ends by itself, bounded, if the second signal is not taken
            while time.monotonic() < deadline:
                time.sleep(0.05)
            return {}

    monkeypatch.setattr("bci_brake.live.session.LiveSession", Stuck)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with pytest.raises(SystemExit) as exc:
            main(["live", "--model", "m", "--eeg-stream", "x"])
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    assert exc.value.code == 130 and capsys.readouterr().err.strip().splitlines()[-1] == "interrupted"


def test_a_stop_ends_the_wait_for_a_stream_before_its_timeout():
    from bci_brake.live.lsl import Stopped, resolve

    stop = threading.Event()
    threading.Timer(0.5, stop.set).start()
    t0 = time.monotonic()
    with pytest.raises(Stopped, match="eeg stream: stopped while waiting for the LSL stream"):
        resolve(_prefix("absent"), 60.0, "eeg stream", stop)
    assert time.monotonic() - t0 < 10.0
    with pytest.raises(ValidationError, match="got none within 0.3 s"):  # no stop: the timeout's one-line error
        resolve(_prefix("absent"), 0.3, "eeg stream", threading.Event())


def test_a_stop_while_the_model_loads_ends_the_open_without_outlets_or_files(live_setup, tmp_path):
    """Ctrl-C while the model loads, the stream already there: no session (it wrote a 0-row scores file)."""
    from mne_lsl.lsl import resolve_streams

    from bci_brake.live.lsl import Stopped

    rec, model, _ = live_setup
    prefix = _prefix("stop-loading")
    player = _manual(rec, prefix)
    stop = threading.Event()
    session = LiveSession(model, f"{prefix}-eeg", calibration_s=0, out=tmp_path / "scores.parquet",
                          outlet_name=f"{prefix}-intention", log=lambda m: None)
    read_offset = session._read_eeg_offset

    def stopped_once_found():  # the stop comes once the stream is open, so the look-up itself is not cut short
        read_offset()
        stop.set()

    session._read_eeg_offset = stopped_once_found
    try:
        with pytest.raises(Stopped, match=f"{prefix}-eeg: stopped before the session started"):
            session.open(stop)
        session.close()
        assert session.written == [] and not (tmp_path / "scores.parquet").exists()
        assert resolve_streams(timeout=0.5, name=f"{prefix}-intention") == []
    finally:
        player.close()


def test_cli_live_stopped_while_it_waits_for_the_stream_ends_at_once(live_setup):
    """SIGTERM (or Ctrl-C) during the stream look-up: the command ends now, not after --resolve-timeout-s with a
    "stream not found" error."""
    _, _, path = live_setup
    live = subprocess.Popen([sys.executable, "-m", "bci_brake", "live", "--model", str(path), "--eeg-stream",
                             _prefix("absent"), "--resolve-timeout-s", "120", "--local"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # liblsl is loaded by --local, after the imports (a fixed sleep raced them on a loaded machine) and before
        # the model is loaded and the look-up starts
        maps, deadline = Path(f"/proc/{live.pid}/maps"), time.monotonic() + 120
        while maps.exists() and "liblsl" not in maps.read_text() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(3.0 if maps.exists() else 8.0)
        live.send_signal(signal.SIGTERM)
        stdout, stderr = live.communicate(timeout=30)
    finally:
        live.kill() if live.poll() is None else None
    assert live.returncode == 128 + signal.SIGTERM
    lines = [ln for ln in stderr.splitlines() if " INFO| " not in ln]  # liblsl's own log lines
    assert len(lines) == 1 and lines[0].startswith("eeg stream: stopped while waiting for the LSL stream 'test-")
    assert lines[0].endswith("; nothing scored or written")
    assert stdout == ""


def test_cli_replay_stopped_while_reading_creates_no_outlets(live_setup, monkeypatch, capsys):
    """Ctrl-C while the recording is read: the command ends without making its outlets (a consumer saw the streams
    appear and end at once, and the replay said "sent 0 samples")."""
    from bci_brake.cli import main

    rec, _, _ = live_setup

    def read_then_interrupted(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # the command's own handler takes it
        return [rec]

    def no_outlets(*args, **kwargs):
        raise AssertionError("outlets made after a stop")

    monkeypatch.setattr("bci_brake.io.read_dataset", read_then_interrupted)
    monkeypatch.setattr("bci_brake.live.replay.Replayer", no_outlets)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with pytest.raises(SystemExit) as exc:
            main(["replay", str(rec.source), "--name-prefix", _prefix("stop-reading")])
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 128 + signal.SIGINT
    assert err == [f"replay: stopped while reading {rec.source}; nothing sent"]


def test_cli_replay_and_live_stop_cleanly_on_sigterm(live_setup, tmp_path):
    rec, _, path = live_setup
    prefix = _prefix("cli")
    cli = [sys.executable, "-m", "bci_brake"]
    replay = subprocess.Popen(cli + ["replay", rec.source, "--speed", "4", "--name-prefix", prefix, "--local"],
                              stderr=subprocess.PIPE, text=True)
    for line in replay.stderr:  # wait until it plays
        if line.startswith("replaying"):
            break
    out = tmp_path / "scores.parquet"
    live = subprocess.Popen(cli + ["live", "--model", str(path), "--eeg-stream", f"{prefix}-eeg", "--calibration-s",
                                   "0", "--out", str(out), "--outlet-name", f"{prefix}-intention", "--local",
                                   "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        for line in live.stderr:  # wait until it scores
            if line.startswith("scoring") or time.monotonic() > deadline:
                break
        time.sleep(3.0)
        live.send_signal(signal.SIGTERM)
        stdout, stderr = live.communicate(timeout=30)
        assert live.returncode == 0, stderr
        assert json.loads(stdout, parse_constant=pytest.fail)["n_scored"] > 0  # strict JSON: null, never NaN
        summary = read_summary(out)
        assert summary["n_scored"] > 0 and len(pd.read_parquet(out)) == summary["n_scored"]
    finally:
        replay.send_signal(signal.SIGTERM)
        replay.communicate(timeout=30)
        live.kill() if live.poll() is None else None
    assert replay.returncode == 0


def test_a_served_model_is_scored_at_the_version_whose_card_the_session_read(live_setup, tmp_path):
    from api import create_app
    from bci_brake.bundle import save_to_registry
    from bci_brake.live.session import _Scorer
    from tests.helpers import LiveServer

    rec, model, _ = live_setup
    save_to_registry(model, tmp_path, "m")
    data = rec.eeg_data(model.ch_names)
    X = np.stack([data[:, e - model.n_times + 1 : e + 1] for e in range(5000, 6000, 100)])
    with LiveServer(create_app(registry=tmp_path)) as first:
        scorer = _Scorer(f"{first.url}/v1/models/m", tmp_path, None)  # the latest version: m@1
        assert scorer.key == "m@1"
        before, _ = scorer.score(X)
    # the server restarts on a registry with a newer model of that name: the session keeps scoring m@1, whose name
    # and threshold it publishes (it scored with m@2 under m@1's name)
    other = bb.train(bb.extract_windows([rec], bb.WindowSpec()), pipeline="lda-haufe", progress=False)
    save_to_registry(other, tmp_path, "m")
    try:
        with LiveServer(create_app(registry=tmp_path), port=first.port):
            after, _ = scorer.score(X)
    finally:
        scorer.close()
    np.testing.assert_array_equal(after, before)
    assert not np.allclose(after, other.predict_proba(X))


def test_a_served_session_scores_through_an_electrode_pop(live_setup, tmp_path):
    """A server judges units on a request's typical window: a pop in the one window a live session sends looked
    like a µV/V mix-up (422), and ended the session, where a bundle in process flags it ``artifact``. The window
    goes with earlier ones of the stream, and its score is the bundle's."""
    from api import create_app
    from bci_brake.bundle import save_to_registry
    from tests.helpers import LiveServer

    rec, model, _ = live_setup
    save_to_registry(model, tmp_path, "m")
    prefix = _prefix("served-pop")
    player = _manual(rec, prefix)
    player.data = player.data.copy()
    player.data[2000:2030, 3] += 0.05  # 50 mV for 150 ms on one channel
    with LiveServer(create_app(registry=tmp_path)) as server:
        session = LiveSession(f"{server.url}/v1/models/m", f"{prefix}-eeg", calibration_s=0, max_lag_steps=10**6,
                              outlet_name=f"{prefix}-intention", log=lambda m: None).open()
        player.push_eeg(0, 4000)
        summary = session.run(idle_timeout_s=0.5)
    player.close()
    scores = session.scores()
    ends = scores["sample"].to_numpy()
    np.testing.assert_array_equal(ends, np.arange(model.n_times - 1, 4000, 10))
    assert summary["n_scored"] == ends.size
    holds_pop = (ends >= 2000) & (ends - model.n_times + 1 < 2030)
    assert (scores["quality"][holds_pop] == "artifact").all() and (scores["quality"][~holds_pop] == "ok").all()
    picks = [player.ch_names.index(c) for c in model.ch_names]
    X = np.stack([player.data[e - model.n_times + 1 : e + 1, picks].T for e in ends])
    np.testing.assert_allclose(scores["p_brake"], model.predict_proba(X), rtol=0, atol=1e-9)


def test_a_served_session_whose_open_fails_releases_its_client_and_may_open_again(live_setup, tmp_path):
    from api import create_app
    from bci_brake.bundle import save_to_registry
    from tests.helpers import LiveServer

    rec, model, _ = live_setup
    save_to_registry(model, tmp_path, "m")
    prefix = _prefix("reopen")
    with LiveServer(create_app(registry=tmp_path)) as server:
        session = LiveSession(f"{server.url}/v1/models/m", f"{prefix}-eeg", calibration_s=0, resolve_timeout_s=0.5,
                              outlet_name=f"{prefix}-intention", log=lambda m: None)
        with pytest.raises(ValidationError, match="eeg stream: expected an LSL stream named"):
            session.open()
        assert session.scorer.client._http.is_closed  # was held until garbage collection: no session to close
        player = _manual(rec, prefix)
        session.resolve_timeout_s = 10.0
        session.open()  # a retry connects to the server again
        player.push_eeg(0, 400)
        summary = session.run(idle_timeout_s=0.5)
        player.close()
        session.close()
        unopened = LiveSession(f"{server.url}/v1/models/m", f"{prefix}-eeg", calibration_s=0, log=lambda m: None)
        unopened.close()  # acted only after open()
    ends = session.scores()["sample"].to_numpy()
    assert summary["n_scored"] == ends.size > 0
    np.testing.assert_allclose(session.scores()["p_brake"], _offline(rec, model, ends), rtol=0, atol=1e-9)
    assert session.scorer.client._http.is_closed and unopened.scorer.client._http.is_closed


def test_a_marker_sender_gone_right_after_the_open_does_not_block_the_session(live_setup):
    """liblsl fetches a string inlet's full stream info at its first pull, without a timeout: a marker sender that
    went away between the session's open and that pull blocked the pull, Ctrl-C and SIGTERM included, for good."""
    rec, model, _ = live_setup
    player = _manual(rec, _prefix("gone"))
    session = LiveSession(model, f"{player.prefix}-eeg", f"{player.prefix}-markers", calibration_s=0,
                          outlet_name=f"{player.prefix}-intention", log=lambda m: None).open()
    player.close()  # the senders go before the session's first pull
    closing = threading.Thread(target=session.close, daemon=True)
    closing.start()
    closing.join(timeout=20)
    assert not closing.is_alive()


def test_every_inlet_opens_before_the_clock_offsets_are_read(live_setup, monkeypatch):
    """An inlet gets only what is sent once it is open: reading each stream's clock offset (about 0.6 s) before
    opening the next opened the frames 2.5 s after the EEG, and at replay speed 4 a drive's first trigger was lost."""
    import mne_lsl.lsl

    from bci_brake.live import lsl

    rec, model, _ = live_setup
    player = _manual(rec, _prefix("order"))
    calls = []
    open_stream, time_correction = mne_lsl.lsl.StreamInlet.open_stream, lsl.time_correction
    monkeypatch.setattr(mne_lsl.lsl.StreamInlet, "open_stream",
                        lambda inlet, *a, **kw: calls.append("open") or open_stream(inlet, *a, **kw))
    monkeypatch.setattr(lsl, "time_correction", lambda *a, **kw: calls.append("offset") or time_correction(*a, **kw))
    session = LiveSession(model, f"{player.prefix}-eeg", f"{player.prefix}-markers", f"{player.prefix}-frames",
                          calibration_s=0, outlet_name=f"{player.prefix}-intention", log=lambda m: None).open()
    session.close()
    player.close()
    assert calls[:5] == ["open", "open", "open", "offset", "offset"]


def test_live_benchmark_peer_counts_its_push_in_added_latency_not_in_compute(live_setup, monkeypatch):
    """Before, the naive loop's "compute per score" ran to the return of its push, while LiveSession's
    ``compute_ms`` (the benchmark's other column) ends before the push (``publish_ms``)."""
    from mne_lsl.lsl import StreamOutlet

    from benchmarks import bench_live

    rec, _, path = live_setup
    push, ticks = StreamOutlet.push_sample, [0.0]

    def clock():  # one second per reading, and 1000 s per push of the intention: no wall time read
        ticks[0] += 1.0
        return ticks[0]

    def long_push(self, *args, **kwargs):
        if self.get_sinfo().name.endswith("-intention"):
            ticks[0] += 1000.0
        return push(self, *args, **kwargs)

    monkeypatch.setattr(bb, "read_recording", lambda _: rec)
    monkeypatch.setattr(StreamOutlet, "push_sample", long_push)
    out = bench_live._peer("replayed", str(path), 2.0, clock=clock)
    # compute: the readings before and after the model (1 s); added: arrival to after the push (3 s + the push)
    assert out["n_scored"] > 0 and out["compute_ms_p50"] == 1e3 and out["added_ms_p50"] == 1003e3, out


def test_a_unit_of_digits_other_than_ascii_is_no_power_of_ten():
    from bci_brake.live.lsl import volts_per_unit

    assert volts_per_unit("-6", "Cz") == 1e-6
    for unit in ("²", "--6", "400", "9" * 5000):  # int()'s ValueError or digit limit, 10.0 ** 400's OverflowError
        with pytest.raises(ValidationError, match="Cz unit: expected volts"):
            volts_per_unit(unit, "Cz")
