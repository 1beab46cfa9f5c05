"""Frame labels: the continuous fast path, the per-frame rules, HTTP parity, files and resumable runs."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

import bci_brake as bb
from bci_brake.alignment import AlignmentFit
from bci_brake.bundle import CARD
from bci_brake.labeling import (
    LABEL_COLUMNS,
    PEDAL_THRESHOLD,
    LocalScorer,
    label_dataset,
    label_frames,
    read_labels,
)
from bci_brake.preprocessing import ContinuousWindows
from bci_brake.validation import DataFormatError, ModelError, ValidationError
from tests.helpers import LiveServer


@pytest.fixture(scope="module")
def recordings(sim_dataset):
    return bb.read_dataset(sim_dataset)


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory, riemann_bundle):
    """The shared Riemannian bundle (trained on sim_dataset), saved: the CLI and the server load it."""
    return riemann_bundle.save(tmp_path_factory.mktemp("bundle") / "riemann")


@pytest.fixture(scope="module")
def bundle(bundle_dir):
    return bb.load_model(bundle_dir)


def _cut(data: np.ndarray, ends: np.ndarray, n_times: int) -> np.ndarray:
    view = np.lib.stride_tricks.sliding_window_view(data, n_times, axis=1)
    return np.ascontiguousarray(view[:, ends - n_times + 1].transpose(1, 0, 2))


# -------------------------------------------------------------------------------------------- fast path
def test_continuous_windows_equal_per_window_preprocessing(bundle, recordings):
    data = recordings[0].eeg_data(bundle.ch_names)
    n = bundle.n_times
    rng = np.random.default_rng(0)
    ends = np.sort(np.r_[n - 1, n, n + 1, n + 1, rng.integers(n - 1, data.shape[1], 500), data.shape[1] - 1])
    cw = ContinuousWindows(bundle.preprocessor, data, ends, n, n_threads=2)
    got = np.concatenate([cw.windows(lo, lo + 128) for lo in range(0, len(cw), 128)])
    ref = bundle.preprocessor.transform(_cut(data, ends, n))
    # rounding only: the decomposition is exact, the volts are ~1e-5
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-15)


def test_continuous_scores_equal_score_on_cut_windows(bundle, recordings):
    """The tolerance of the filter-once path: |Δp| <= 1e-9 against ModelBundle.score of the cut windows; window
    quality identical; the same bytes whatever the thread count; the labeler's batches are the bundle's."""
    data = recordings[1].eeg_data(bundle.ch_names)
    ends = np.arange(bundle.n_times - 1, data.shape[1], 23)
    ref = bundle.score(_cut(data, ends, bundle.n_times))
    one = bundle.score_continuous(data, ends, n_threads=1)
    np.testing.assert_allclose(one.p_brake, ref.p_brake, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(one.quality, ref.quality)
    np.testing.assert_array_equal(one.i_eeg, (one.p_brake >= bundle.threshold).astype(np.int8))
    two = bundle.score_continuous(data, ends, n_threads=2)
    assert one.p_brake.tobytes() == two.p_brake.tobytes()
    out = list(LocalScorer(bundle, 2).score(data, ends, batch_size=600))
    assert [o[0] for o in out][:-1] == [512] * (len(out) - 1) and sum(o[0] for o in out) == ends.size
    assert np.concatenate([o[1] for o in out]).tobytes() == one.p_brake.tobytes()


# ------------------------------------------------------------------------------------------ frame labels
@pytest.fixture(scope="module")
def labels(recordings, bundle):
    return label_frames(recordings[0], bundle)


def test_schema_order_and_alignment(labels, recordings, bundle):
    rec = recordings[0]
    assert list(labels.columns) == list(LABEL_COLUMNS)
    assert len(labels) == len(rec.frames)
    np.testing.assert_array_equal(labels["frame"], np.sort(rec.frames["frame"]))
    assert labels["i_eeg"].dtype == np.int8 and labels["i_brake"].dtype == np.int8
    assert set(labels["model"]) == {bundle.key} and set(labels["subject"]) == {rec.subject}
    fit = bb.align(rec)
    np.testing.assert_allclose(labels["t_eeg"], fit.to_eeg(labels["t_sim"]), rtol=0, atol=1e-12)
    assert set(labels["quality"]) <= {"ok", "artifact"}  # the simulated logs lie inside their recordings
    ok = labels["quality"] == "ok"
    np.testing.assert_array_equal(labels.loc[ok, "i_eeg"], labels.loc[ok, "p_eeg"] >= bundle.threshold)


def test_scored_instant_is_the_last_sample_at_or_before_the_frame(labels, recordings, bundle):
    rec = recordings[0]
    data = rec.eeg_data(bundle.ch_names)
    pick = np.random.default_rng(1).choice(len(labels), 40, replace=False)
    t_eeg = labels["t_eeg"].to_numpy()[pick]
    ends = np.floor(t_eeg * rec.sfreq).astype(int)
    assert np.all(ends / rec.sfreq <= t_eeg) and np.all((ends + 1) / rec.sfreq > t_eeg)
    np.testing.assert_allclose(labels["p_eeg"].to_numpy()[pick], bundle.predict_proba(_cut(data, ends, bundle.n_times)),
                               rtol=0, atol=1e-9)  # fmt: skip


def test_labels_never_use_eeg_after_the_frame(recordings, bundle):
    rec = recordings[2]
    frames = rec.frames.iloc[2000:2400].reset_index(drop=True)
    fit = bb.align(rec)
    before = label_frames(rec, bundle, frames=frames, alignment=fit)
    cut = int(np.floor(before["t_eeg"].iloc[200] * rec.sfreq)) + 1
    changed = rec.raw.copy()
    picks = [changed.ch_names.index(c) for c in bundle.ch_names]
    changed._data[picks, cut:] *= -3.0  # rewrite the EEG after frame 200's scored instant
    after = label_frames(bb.recording.Recording(changed, rec.events, rec.frames, rec.subject), bundle, frames=frames,
                         alignment=fit)  # fmt: skip
    pd.testing.assert_series_equal(before["p_eeg"].iloc[:201], after["p_eeg"].iloc[:201])
    assert not np.allclose(before["p_eeg"].iloc[201:], after["p_eeg"].iloc[201:])


def test_quality_at_and_beyond_the_recording_edges(recordings, bundle):
    rec = recordings[0]
    dur = rec.duration_s
    t_sim = np.array([-2.0, 0.0, 0.5, bundle.n_times / rec.sfreq, 10.0, dur - 1e-3, dur, dur + 5.0])
    frames = pd.DataFrame({"frame": np.arange(t_sim.size), "t_sim": t_sim, "brake": 0.0, "throttle": 0.5,
                           "steer": 0.0, "speed": 27.0, "lead_brake_light": 0, "trigger": 0})  # fmt: skip
    identity = AlignmentFit(0.0, 0.0, 0.0, 0.0, 3, 3, 3, "triggers")
    out = label_frames(rec, bundle, frames=frames, alignment=identity)
    expected = ["outside_recording", "insufficient_context", "insufficient_context", "ok", "ok", "ok",
                "outside_recording", "outside_recording"]  # fmt: skip
    assert out["quality"].replace("artifact", "ok").tolist() == expected
    invalid = out["quality"].isin(["outside_recording", "insufficient_context"])
    assert out.loc[invalid, "p_eeg"].isna().all() and (out.loc[invalid, "i_eeg"] == 0).all()
    assert out.loc[~invalid, "p_eeg"].notna().all()


def test_a_stamp_far_beyond_the_recording_is_outside_it(recordings, bundle):
    rec = recordings[0]
    t_sim = np.array([-1e17, 10.0, 20.0, 1e9, 1e17])  # 1e17 s overflowed int64 samples and wrapped into the EEG
    frames = pd.DataFrame({"frame": np.arange(t_sim.size), "t_sim": t_sim, "brake": 0.0, "throttle": 0.5,
                           "steer": 0.0, "speed": 27.0, "lead_brake_light": 0, "trigger": 0})  # fmt: skip
    identity = AlignmentFit(0.0, 0.0, 0.0, 0.0, 3, 3, 3, "triggers")
    out = label_frames(rec, bundle, frames=frames, alignment=identity)
    assert out["quality"].replace("artifact", "ok").tolist() == ["outside_recording", "ok", "ok",
                                                                  "outside_recording", "outside_recording"]
    assert out["p_eeg"].iloc[[0, 3, 4]].isna().all() and out["p_eeg"].iloc[1:3].notna().all()


def test_i_brake_follows_the_pedal_log_or_the_eeg_pedal(labels, recordings, bundle):
    rec = recordings[0]
    frames = rec.frames.sort_values("frame")
    np.testing.assert_array_equal(labels["i_brake"], (frames["brake"].to_numpy() > PEDAL_THRESHOLD).astype(np.int8))
    assert labels["i_brake"].sum() > 50  # presses are long enough to cover many frames
    no_log = frames.assign(brake=np.nan)
    from_eeg = label_frames(rec, bundle, frames=no_log, alignment=bb.align(rec))
    ends = np.floor(from_eeg["t_eeg"].to_numpy() * rec.sfreq).astype(int)
    np.testing.assert_array_equal(from_eeg["i_brake"], (rec.aux("brake")[ends] > PEDAL_THRESHOLD).astype(np.int8))
    # the two pedal paths agree except within a frame of each crossing
    assert (from_eeg["i_brake"] != labels["i_brake"]).mean() < 0.01
    # beyond the recording the EEG pedal says nothing: a frame there needs the log's value
    late = pd.concat([frames, frames.tail(1).assign(frame=frames["frame"].max() + 1, t_sim=rec.duration_s + 60.0)])
    with pytest.raises(ValidationError, match="1 such frames without one"):
        label_frames(rec, bundle, frames=late.assign(brake=np.nan), alignment=bb.align(rec))
    assert label_frames(rec, bundle, frames=late, alignment=bb.align(rec))["i_brake"].iloc[-1] == 0


def test_refusals(recordings, bundle):
    rec = recordings[0]
    with pytest.raises(ValidationError, match="frame log"):
        label_frames(bb.recording.Recording(rec.raw, rec.events, None, rec.subject), bundle)
    resampled = rec.raw.copy().resample(100, verbose="error")
    with pytest.raises(ValidationError, match="expected 200 Hz, got 100 Hz"):
        label_frames(bb.recording.Recording(resampled, rec.events, rec.frames, rec.subject), bundle,
                     alignment=bb.align(rec))  # fmt: skip

    # a file in another channel order: a sample beyond 1 V is named by its channel, not the model's row
    reordered = rec.raw.copy().load_data().reorder_channels(rec.raw.ch_names[::-1])
    reordered._data[reordered.ch_names.index("O2"), 3000] = 5.0
    with pytest.raises(ValidationError, match=r"EEG: expected samples within ±1 V .*got 5 V at channel 'O2', "
                                              r"sample 3000$"):
        label_frames(bb.recording.Recording(reordered, rec.events, rec.frames, rec.subject), bundle,
                     alignment=bb.align(rec))  # fmt: skip


def test_a_fused_model_of_the_wrong_kind_is_refused_before_any_frame_is_scored(recordings, bundle, monkeypatch):
    """label_dataset and the CLI check it first; label_frames scored the whole recording with the EEG model."""
    import bci_brake.labeling

    def scored(*args, **kwargs):
        raise AssertionError("a frame was scored before the fused model was checked")

    monkeypatch.setattr(bci_brake.labeling, "_score_frames", scored)
    with pytest.raises(ValidationError, match=r"fused model: expected a model reading aux channels \(EMG\), got "):
        label_frames(recordings[0], bundle, fused_model=bundle)


def test_a_fused_models_missing_aux_channel_is_refused_before_any_frame_is_scored(recordings, bundle, monkeypatch):
    """Found by the fused model's scoring, after the EEG model had scored every frame of the recording."""
    import copy
    import dataclasses
    import re

    import bci_brake.labeling
    from bci_brake.validation import ChannelError

    def scored(*args, **kwargs):
        raise AssertionError("a frame was scored before the channels were checked")

    fused = copy.deepcopy(bundle)
    fused.card = dataclasses.replace(bundle.card, aux_ch_names=["EMG"])
    rec = recordings[0]
    monkeypatch.setattr(bci_brake.labeling, "_score_frames", scored)
    for dropped, message in (("EMG", f"{rec.key} aux: expected 1 channels, got 0: missing EMG"),
                             ("Cz", f"{rec.key}: expected 60 channels, got 59: missing Cz")):
        lacking = dataclasses.replace(rec, raw=rec.raw.copy().drop_channels([dropped]))
        with pytest.raises(ChannelError, match=re.escape(message)):
            label_frames(lacking, bundle, fused_model=fused)


def test_channels_are_checked_as_reading_them_would_without_reading_a_sample():
    """check_channels raises what channel_data raises, the bad channels' checks included (a bad channel without a
    position passed it, and the EEG model scored the recording before the fused model's read refused it)."""
    import mne

    from bci_brake.recording import Recording
    from bci_brake.validation import ChannelError

    names = ["Cz", "Pz", "Fz", "X1"]  # X1 is on no cap: no position to interpolate it at
    raw = mne.io.RawArray(np.random.default_rng(0).normal(size=(4, 1000)) * 1e-5,
                          mne.create_info(names, 200.0, "eeg"), verbose="error")
    raw.set_montage("standard_1005", on_missing="ignore", verbose="error")
    raw.info["bads"] = ["X1"]
    rec = Recording(raw=raw, events=pd.DataFrame(columns=["onset", "duration", "trial_type"]))
    message = "bad channels: expected a known position to interpolate them at, got X1 without one"
    for check in (rec.channel_data, rec.check_channels):
        with pytest.raises(ChannelError, match=message):
            check(["Cz", "X1"])
    rec.check_channels(["Cz", "Pz"])  # no bad channel asked for: nothing to interpolate


@pytest.mark.parametrize("sfreq", [200.0, 250.0, 256.0])
def test_a_cusum_labels_frames_every_50_ms_at_rates_where_50_ms_is_no_whole_sample(sfreq):
    from types import SimpleNamespace

    from bci_brake.detection import DetectionRule
    from bci_brake.labeling import _decisions

    rule = {"method": "far", "far_per_min": 1.0, "cusum_ref": 0.3, "step_s": 0.05}
    scorer = SimpleNamespace(card=SimpleNamespace(threshold_rule=rule), sfreq=sfreq, threshold=0.6)
    t = 10.0 + 0.05 * np.arange(400)  # at 250 Hz the scored samples step by 12 and 13
    end = np.floor(t * sfreq + 1e-9).astype(np.int64)
    p = np.random.default_rng(0).uniform(0.0, 0.7, t.size)
    expected = DetectionRule(cusum_ref=0.3).evidence(p, 0.05) >= 0.6
    np.testing.assert_array_equal(_decisions(p, end, t, scorer), expected)
    with pytest.raises(ValidationError, match="expected scores every 50 ms.*got 100 ms"):
        _decisions(p[::2], end[::2], t[::2], scorer)


def test_no_calibration_is_refused_for_a_recentred_model(tmp_path, recordings, bundle):
    import copy
    import dataclasses

    recentred = copy.deepcopy(bundle)
    recentred.card = dataclasses.replace(bundle.card, recentering={
        "method": "unsupervised", "scoring_needs": "unlabelled windows of the scored subject"})  # as train writes
    with pytest.raises(ValidationError, match="calibration_s: expected calibration seconds for .* re-centres"):
        label_frames(recordings[0], recentred, alignment=bb.align(recordings[0]), calibration_s=0.0)
    own = copy.deepcopy(bundle)  # re-centred on its one training subject: it keeps that reference
    own.card = dataclasses.replace(bundle.card, recentering={"method": "unsupervised", "scoring_needs": "none"})
    assert label_frames(recordings[0], own, alignment=bb.align(recordings[0]), calibration_s=0.0)["p_eeg"].notna().any()
    # a server keeps the training subject's reference: labelling through it would not re-centre to the driver
    from bci_brake.labeling import RemoteScorer

    remote = RemoteScorer.__new__(RemoteScorer)  # the card a server would hand out, without the server
    remote.url, remote.card, remote._calibration = "http://127.0.0.1:9/v1/models/own", own.card, None
    data = recordings[0].eeg_data(bundle.input_ch_names)
    with pytest.raises(ModelError, match="own: expected a model the server scores as this process would, got a "
                                         "re-centred one"):
        remote.calibrate(data, None)
    assert remote.calibrate(data, 0) is None and remote.driver is None
    folder = copy.deepcopy(bundle).save(tmp_path / "recentred")  # saved as this estimator needs: none
    card = json.loads((folder / CARD).read_text())
    (folder / CARD).write_text(json.dumps({**card, "recentering": recentred.card.recentering}))
    p = _cli("label", tmp_path / "no-such-data", "--model", folder, "--out", tmp_path / "x.parquet",
             "--no-calibration", "--no-progress")
    assert p.wait(120) == 2
    err = p.stderr.read().strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --no-calibration: expected calibration seconds"), err


# ---------------------------------------------------------------------------------------------------- HTTP
@pytest.mark.parametrize("open_scorer", ["RemoteScorer", "live session"])
def test_a_remote_scorer_that_cannot_read_the_card_closes_its_client(monkeypatch, open_scorer):
    from bci_brake import labeling
    from bci_brake.client import BrakeClient
    from bci_brake.live.session import _Scorer

    closed = []
    monkeypatch.setattr(BrakeClient, "close", lambda self: closed.append(self))

    def refuse(client, url):
        raise ModelError(f"{url}: expected a model card, got none")

    monkeypatch.setattr(labeling, "served_card", refuse)
    url = "http://127.0.0.1:9/v1/models/riemann"
    with pytest.raises(ModelError, match="expected a model card"):
        labeling.RemoteScorer(url) if open_scorer == "RemoteScorer" else _Scorer(url, None, None)
    assert len(closed) == 1  # its connection pool is not left open


def test_a_server_scorer_waits_as_long_as_asked(monkeypatch, bundle):
    """label's and live's server clients waited a fixed 60 s and 10 s, though their message said to pass a longer
    timeout."""
    from bci_brake import labeling
    from bci_brake.live.session import _Scorer

    monkeypatch.setattr(labeling, "served_card", lambda client, url: bundle.card)
    url = "http://127.0.0.1:9/v1/models/riemann"
    for kwargs, timeout in (({}, 60.0), ({"timeout_s": 300.0}, 300.0)):
        scorer = labeling.as_scorer(url, **kwargs)
        try:
            assert scorer.client.timeout == timeout
        finally:
            scorer.close()
    with pytest.raises(ValidationError, match="timeout_s: expected a positive finite number, got 0"):
        labeling.as_scorer(url, timeout_s=0)
    scorer = _Scorer(url, None, None, 30.0)
    scorer.close()
    scorer.reopen()  # a new client, with the same timeout
    assert scorer.client.timeout == 30.0


def test_label_dataset_leaves_a_remote_scorer_it_was_given_open(monkeypatch, tmp_path, recordings, bundle):
    """A RemoteScorer passed in stays the caller's: closing it made their next call fail with httpx's
    "Cannot send a request, as the client has been closed"."""
    from bci_brake import labeling, parallel

    remote = object.__new__(labeling.RemoteScorer)  # the card a server would hand out, without the server
    remote.url, remote.card, remote.model = "http://127.0.0.1:9/v1/models/riemann", bundle.card, bundle.card.key
    closed = []
    monkeypatch.setattr(labeling.RemoteScorer, "close", lambda self: closed.append(self))

    def stop(*args, **kwargs):
        raise RuntimeError("stopped")

    monkeypatch.setattr(parallel, "run_tasks", stop)
    with pytest.raises(RuntimeError, match="stopped"):
        label_dataset(recordings[:1], remote, tmp_path / "l.parquet", n_jobs=1, progress=False)
    assert closed == []


@pytest.mark.integration
def test_labels_over_http_equal_in_process(tmp_path, recordings, bundle_dir, labels):
    from api import create_app
    from bci_brake.bundle import save_to_registry

    registry = tmp_path / "registry"
    save_to_registry(bb.load_model(bundle_dir), registry, "riemann")
    rec = recordings[0]
    frames = rec.frames.iloc[::7].reset_index(drop=True)  # every 7th frame keeps the request count small
    local = labels.iloc[::7].reset_index(drop=True)
    with LiveServer(create_app(registry=registry, api_key="k")) as srv:
        url = f"http://127.0.0.1:{srv.port}/v1/models/riemann"
        remote = label_frames(rec, url, frames=frames, alignment=bb.align(rec), api_key="k", batch_size=500)
    assert (remote["model"] == "riemann@1").all()
    pd.testing.assert_frame_equal(remote.drop(columns=["p_eeg", "model"]), local.drop(columns=["p_eeg", "model"]))
    np.testing.assert_allclose(remote["p_eeg"], local["p_eeg"], rtol=0, atol=1e-9)


def test_labels_over_http_stay_at_the_version_whose_card_was_read(tmp_path, recordings, bundle_dir):
    from api import create_app
    from bci_brake.bundle import save_to_registry
    from bci_brake.labeling import RemoteScorer

    registry = tmp_path / "registry"
    save_to_registry(bb.load_model(bundle_dir), registry, "riemann")
    with LiveServer(create_app(registry=registry)) as first:
        scorer = RemoteScorer(f"http://127.0.0.1:{first.port}/v1/models/riemann")  # the latest: riemann@1
    save_to_registry(bb.load_model(bundle_dir), registry, "riemann")  # the server restarts with riemann@2 too
    data = recordings[0].eeg_data(scorer.ch_names)
    ends = np.arange(scorer.n_times - 1, scorer.n_times + 200, 50)
    try:
        with LiveServer(create_app(registry=registry), port=first.port):
            batches = list(scorer.score(data, ends, 2))  # "the server switched models" before
    finally:
        scorer.close()
    assert scorer.model == "riemann@1" and sum(b[0] for b in batches) == ends.size


@pytest.mark.integration
def test_calibrated_labels_over_http_equal_in_process(tmp_path, recordings):
    """A score-calibrated model: the remote labeler re-maps the server's scores to the driver as in process."""
    from api import create_app
    from bci_brake.bundle import save_to_registry
    from bci_brake.training import training_data

    ws, drives = training_data(recordings, "lda-haufe")
    model = bb.train(ws, pipeline="lda-haufe", progress=False, drives=drives, calibration_s=60.0)
    assert model.score_calibration is not None
    save_to_registry(model, tmp_path / "registry", "cal")
    rec = recordings[0]
    local = label_frames(rec, model, alignment=bb.align(rec))
    assert model.driver is None  # label calibrated its own copy: the caller's bundle is as it was
    longer = label_frames(rec, model, alignment=bb.align(rec), calibration_s=100.0)
    assert not np.allclose(local["p_eeg"], longer["p_eeg"], equal_nan=True)  # seconds beyond the card's count
    uncalibrated = label_frames(rec, model, alignment=bb.align(rec), calibration_s=0)
    assert not np.allclose(local["p_eeg"], uncalibrated["p_eeg"], equal_nan=True)
    with LiveServer(create_app(registry=tmp_path / "registry")) as srv:
        remote = label_frames(rec, f"http://127.0.0.1:{srv.port}/v1/models/cal", alignment=bb.align(rec),
                              batch_size=2000)
        remote_longer = label_frames(rec, f"http://127.0.0.1:{srv.port}/v1/models/cal", alignment=bb.align(rec),
                                     calibration_s=100.0)
        # more seconds than the drive holds: they were cut to the drive without a word, its whole EEG labelling
        # its first frames
        too_long = (f"{rec.key} EEG: expected at least the 1000 s (200000 samples) a driver is calibrated from, "
                    f"got {rec.raw.n_times / rec.sfreq:g} s ({rec.raw.n_times} samples)")
        for model_or_url in (model, f"http://127.0.0.1:{srv.port}/v1/models/cal"):
            with pytest.raises(ValidationError, match=re.escape(too_long)):
                label_frames(rec, model_or_url, alignment=bb.align(rec), calibration_s=1000.0)
    pd.testing.assert_frame_equal(remote.drop(columns=["p_eeg"]), local.drop(columns=["p_eeg"]))
    np.testing.assert_allclose(remote["p_eeg"], local["p_eeg"], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(remote_longer["p_eeg"], longer["p_eeg"], rtol=1e-6, atol=1e-9)


# ---------------------------------------------------------------------------------------- files and runs
def test_csv_and_parquet_hold_the_same_table(tmp_path, labels):
    from bci_brake.labeling import write_labels

    odd = labels.copy()
    odd.loc[:3, ["p_eeg", "quality"]] = [np.nan, "outside_recording"]
    write_labels(odd, tmp_path / "l.parquet")
    write_labels(odd, tmp_path / "l.csv")
    a, b = read_labels(tmp_path / "l.parquet"), read_labels(tmp_path / "l.csv")
    pd.testing.assert_frame_equal(a, b, check_dtype=False)
    assert a["p_eeg"].isna().sum() == b["p_eeg"].isna().sum() == 4
    assert b["i_eeg"].dtype == b["i_brake"].dtype == np.int8
    # a hand-edited CSV: an empty or foreign decision is named with its row, not pandas' int() message
    text = (tmp_path / "l.csv").read_text().splitlines()
    header = text[0].split(",")
    def edited(at, column, value):
        row = text[at + 1].split(",")
        row[header.index(column)] = value
        (tmp_path / "edited.csv").write_text("\n".join([*text[:at + 1], ",".join(row), *text[at + 2:]]) + "\n")
        return tmp_path / "edited.csv"

    for bad, shown in (("", "''"), ("yes", "'yes'"), ("2", "'2'")):  # row 5 is a frame of quality ok
        with pytest.raises(DataFormatError, match=rf"edited.csv: i_eeg: expected 0 or 1 in every row, got {shown} "
                                                  r"at row 5 \(1 rows like it\)"):
            read_labels(edited(5, "i_eeg", bad))
    # an empty decision where the EEG label is masked (row 2: outside the recording) reads as NaN, as the same
    # table does from Parquet and as FrameLabelDataset takes it; the pedal's decision has no mask
    masked = read_labels(edited(2, "i_eeg", ""))
    odd["i_eeg"] = odd["i_eeg"].astype(float).mask(odd.index == 2)
    write_labels(odd, tmp_path / "masked.parquet")
    pd.testing.assert_frame_equal(masked, read_labels(tmp_path / "masked.parquet"), check_dtype=False)
    assert masked["i_eeg"].isna().sum() == 1 and masked["i_brake"].dtype == np.int8
    with pytest.raises(DataFormatError, match=r"edited.csv: i_brake: expected 0 or 1 in every row, got '' at row 2"):
        read_labels(edited(2, "i_brake", ""))
    # NaN written as text (to_csv's na_rep, numpy's "nan") reads as a missing p_eeg and a masked i_eeg (p_eeg was
    # a column of text, the masked i_eeg refused)
    odd.to_csv(tmp_path / "nan.csv", index=False, na_rep="NaN")
    pd.testing.assert_frame_equal(read_labels(tmp_path / "nan.csv"), masked, check_dtype=False)
    assert read_labels(tmp_path / "nan.csv")["p_eeg"].dtype == np.float64
    assert read_labels(edited(2, "i_eeg", "nan"))["i_eeg"].isna().sum() == 1


def test_dataset_labels_in_order_and_resume_reuses_parts(tmp_path, recordings, bundle_dir):
    out = tmp_path / "labels.parquet"
    full = label_dataset(recordings, bundle_dir, out, n_jobs=1, progress=False)
    assert not (tmp_path / "labels.parquet.parts").exists()
    assert len(full) == sum(len(r.frames) for r in recordings)
    keys = full[["subject", "session", "run", "frame"]]
    assert keys.equals(keys.sort_values(["subject", "session", "run", "frame"], ignore_index=True))
    pd.testing.assert_frame_equal(read_labels(out), full)
    # a finished part is reused as is: plant a marked one where an interrupted run would have left it
    out2 = tmp_path / "again.parquet"
    from bci_brake.labeling import as_scorer, label_digest, write_labels

    digest = label_digest(as_scorer(str(bundle_dir)), recordings[1], 5.0)
    marked = full[full["subject"] == recordings[1].subject].reset_index(drop=True)
    marked.loc[0, "p_eeg"] = 0.123456
    write_labels(marked, tmp_path / "again.parquet.parts" / f"{recordings[1].key}-{digest}.parquet")
    again = label_dataset(recordings, bundle_dir, out2, n_jobs=2, progress=False)
    assert (again["p_eeg"] == 0.123456).sum() == 1
    pd.testing.assert_frame_equal(again.drop(columns="p_eeg"), full.drop(columns="p_eeg"))


def test_dataset_labels_put_runs_in_number_order(tmp_path, recordings, bundle_dir):
    import copy

    runs = []
    for run in ("10", "2"):
        rec = copy.copy(recordings[0])
        rec.run = run
        runs.append(rec)
    labels = label_dataset(runs, bundle_dir, tmp_path / "labels.parquet", n_jobs=1, progress=False)
    assert list(labels["run"].drop_duplicates()) == ["2", "10"]  # as read_dataset orders them, not as text


def test_resume_digest_follows_the_channels_the_labels_read(recordings, bundle_dir):
    import copy

    from bci_brake.labeling import as_scorer, label_digest

    scorer, rec = as_scorer(str(bundle_dir)), recordings[0]
    digest = label_digest(scorer, rec, 5.0)
    bad = copy.copy(rec)
    bad.raw = rec.raw.copy()
    bad.raw.info["bads"] = ["Cz"]  # interpolated when scored: same bytes, other labels
    assert label_digest(scorer, bad, 5.0) != digest
    moved = copy.copy(rec)
    moved.raw = rec.raw.copy()
    moved.raw.info["chs"][3]["loc"][:3] += 0.01
    assert label_digest(scorer, moved, 5.0) != digest
    assert label_digest(scorer, rec, 5.0) == digest


def test_resume_digest_follows_the_library_versions(recordings, bundle_dir, monkeypatch):
    # parts an older release wrote were joined with a newer one's after an upgrade
    from bci_brake import training
    from bci_brake.labeling import as_scorer, label_digest

    scorer, rec = as_scorer(str(bundle_dir)), recordings[0]
    digest, versions = label_digest(scorer, rec, 5.0), training.library_versions()
    monkeypatch.setattr(training, "library_versions", lambda: {**versions, "bci_brake": "0.0.1"})
    assert label_digest(scorer, rec, 5.0) != digest


def test_worker_reloads_a_model_replaced_in_its_folder(tmp_path, recordings, bundle_dir):
    """A worker process outlives a run: a bundle retrained into the same folder must not score with the old one."""
    import json
    import shutil

    from bci_brake.labeling import _WORKER_SCORERS, _identity_digest, _label_task, as_scorer
    from bci_brake.validation import ModelError

    path = tmp_path / "model"
    shutil.copytree(bundle_dir, path)
    rec = recordings[0]

    def task(identity):
        return (rec, str(path), None, 4096, 5.0, False, None, None, (identity, None), 60.0)

    first = _label_task(task(_identity_digest(as_scorer(str(path)))))
    card = json.loads((path / "card.json").read_text())
    card["threshold"] = 0.999999
    (path / "card.json").write_text(json.dumps(card))  # "retrained": another card in the same folder
    new_identity = _identity_digest(as_scorer(str(path)))
    second = _label_task(task(new_identity))
    assert first["i_eeg"].sum() > 0 and second["i_eeg"].sum() < first["i_eeg"].sum()
    _WORKER_SCORERS.clear()
    with pytest.raises(ModelError, match="stay the model this labeling run started with"):
        _label_task(task("0" * 64))


def test_a_task_run_in_this_process_leaves_no_scorer_behind(tmp_path, recordings, bundle_dir):
    """One recording left with n_jobs > 1 runs as a worker task in the caller's process: the scorers it loaded
    (a server's open connections, a whole model) are dropped when the run ends, not kept in a module cache."""
    import weakref

    from bci_brake import labeling

    remote = object.__new__(labeling.RemoteScorer)
    labeling._WORKER_SCORERS[("http://old", None, None, ())] = (remote, None)  # an earlier run's server
    label_dataset(recordings[:1], bundle_dir, tmp_path / "l.parquet", n_jobs=2, progress=False)
    assert labeling._WORKER_SCORERS == {}
    gone = weakref.ref(remote)
    del remote
    assert gone() is None  # nothing else holds it: its connections close with it


def test_workers_started_in_another_folder_find_a_relative_model(tmp_path, recordings, bundle_dir, monkeypatch):
    """``label --model models/x --scheduler tcp://...``: a worker started elsewhere gets the model's absolute path
    (it looked for models/x below its own folder: "expected a model bundle directory, got nothing")."""
    import shutil

    import bci_brake.parallel as parallel

    shutil.copytree(bundle_dir, tmp_path / "my model")
    (tmp_path / "worker").mkdir()
    monkeypatch.chdir(tmp_path)

    def remote(fn, tasks, on_result=None, **kwargs):  # each task runs in the folder its worker started in
        for i, task in enumerate(tasks):
            os.chdir(tmp_path / "worker")
            try:
                result = fn(task)
            finally:
                os.chdir(tmp_path)
            on_result(i, result)

    monkeypatch.setattr(parallel, "run_tasks", remote)
    labels = label_dataset(recordings[:1], "my model", "labels.parquet", n_jobs=2, progress=False)
    assert len(labels) == len(recordings[0].frames) and (tmp_path / "labels.parquet").is_file()


def _cli(*args, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "bci_brake", *map(str, args)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)  # fmt: skip


@pytest.mark.slow
def test_cli_sigkill_then_rerun_gives_the_uninterrupted_file(tmp_path, sim_dataset, recordings, bundle_dir):
    ref = tmp_path / "ref.parquet"
    label_dataset(recordings, bundle_dir, ref, n_jobs=1, progress=False)  # the uninterrupted run

    out = tmp_path / "out" / "labels.parquet"
    parts = out.with_name("labels.parquet.parts")
    p = _cli("label", sim_dataset, "--model", bundle_dir, "--out", out, "--n-jobs", 1, "--no-progress")
    deadline = time.monotonic() + 300
    while not (parts.is_dir() and any(f.suffix == ".parquet" and not f.name.startswith(".") for f in parts.iterdir())):
        assert p.poll() is None, "finished before a part was seen"
        assert time.monotonic() < deadline
        time.sleep(0.01)
    p.send_signal(signal.SIGKILL)
    p.wait(30)
    assert not out.exists()  # nothing at the destination: at most parts and hidden temporary files
    assert all(f.name.startswith(".") or f.name == parts.name for f in out.parent.iterdir())
    n_done = len([f for f in parts.iterdir() if not f.name.startswith(".")])
    assert 1 <= n_done < 3
    p = _cli("label", sim_dataset, "--model", bundle_dir, "--out", out, "--n-jobs", 1, "--no-progress")
    assert p.wait(300) == 0, p.stderr.read()
    assert "wrote" in p.stdout.read()
    assert out.read_bytes() == ref.read_bytes()
    assert not parts.exists()


def test_cli_label_csv_and_refusals(tmp_path, sim_dataset, bundle_dir):
    out = tmp_path / "labels.csv"
    p = _cli("label", sim_dataset, "--model", bundle_dir, "--out", out, "--subjects", "02", "--no-progress")
    assert p.wait(300) == 0, p.stderr.read()
    df = read_labels(out)
    assert set(df["subject"]) == {"02"} and list(df.columns) == list(LABEL_COLUMNS)
    p = _cli("label", sim_dataset, "--model", tmp_path / "nope", "--out", tmp_path / "x.parquet", "--no-progress")
    assert p.wait(120) == 2
    err = p.stderr.read().strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "nope" in err[0]
    p = _cli("label", sim_dataset, "--model", bundle_dir, "--out", tmp_path / "x.txt")
    assert p.wait(120) == 2 and ".parquet or .csv" in p.stderr.read()


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_cli_label_loads_the_model_once_in_this_process(tmp_path, monkeypatch, sim_dataset, bundle_dir, n_jobs):
    """The bundle checked before the data are read is the one labelled with (it was loaded again after); workers
    of a parallel run load it from its folder."""
    from typer.testing import CliRunner

    import bci_brake.bundle as bundle_module
    import bci_brake.parallel as parallel
    from bci_brake.cli import app

    loads, shipped, load = [], [], bundle_module.load_model
    monkeypatch.setattr(bundle_module, "load_model", lambda path: loads.append(path) or load(path))

    def here(fn, tasks, on_result=None, **kwargs):  # the workers' side, counted apart
        shipped.extend(task[1] for task in tasks)
        n = len(loads)
        for i, task in enumerate(tasks):
            on_result(i, fn(task))
        del loads[n:]

    monkeypatch.setattr(parallel, "run_tasks", here)
    result = CliRunner().invoke(app, ["label", str(sim_dataset), "--model", str(bundle_dir), "--out",
                                      str(tmp_path / "labels.parquet"), "--subjects", "02", "--n-jobs", str(n_jobs),
                                      "--no-progress"])
    assert result.exit_code == 0, result.output
    assert len(loads) == 1
    assert shipped and all(isinstance(m, LocalScorer) for m in shipped) if n_jobs == 1 else shipped == [os.path.abspath(
        bundle_dir)]


def test_cli_summary_judges_labels_by_the_models_own_targets(labels, recordings, bundle):
    import dataclasses

    from bci_brake.cli.label import _truth_summary
    from bci_brake.events import LabelDefinition
    from bci_brake.label_quality import label_quality

    rec = recordings[0]
    card = bundle.card
    spec = card.window_spec
    anyone = dataclasses.replace(card, window_spec={**spec, "labels": {**spec["labels"], "intention": "any"}})
    line = _truth_summary(labels, [rec], 0.0, anyone)
    rate = label_quality(labels, rec, definition=LabelDefinition(intention="any"))["intention_rate"]
    assert f"(true rate of intention frames {rate:.4f})" in line
    assert rate != label_quality(labels, rec)["intention_rate"]  # self-paced brakes count as intention too


def test_cli_summary_names_skipped_seconds_only_when_there_are_some(labels, recordings, bundle):
    from bci_brake.cli.label import _truth_summary

    assert _truth_summary(labels, recordings[:1], 0.0, bundle.card).startswith("against the events: i_eeg flags")
    assert _truth_summary(labels, recordings[:1], 30.0, bundle.card).startswith(
        "against the events (after the first 30 s): i_eeg flags")
    assert _truth_summary(labels[:0], recordings[:1], 0.0, bundle.card) == (
        "truth: no emergencies to check the labels against")
    assert _truth_summary(labels[:0], recordings[:1], 30.0, bundle.card) == (
        "truth: no emergencies after the first 30 s to check the labels against")
