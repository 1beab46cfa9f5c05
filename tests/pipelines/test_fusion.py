"""Aux channels (leg EMG): windows, the causal EMG envelope, the emg-envelope and fusion-eeg-emg pipelines,
bundles, labels and the online comparison with the pedal."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import bci_brake as bb
from bci_brake.aux_preprocessing import EMGEnvelope
from bci_brake.pipelines.config import load_pipeline_config, pipeline_window_spec
from bci_brake.training import training_data
from bci_brake.validation import ChannelError, ConfigError, ModelError, ValidationError
from tests.helpers import make_emg_recording


@pytest.fixture(scope="module")
def emg_recordings():
    return [make_emg_recording(s, f"0{s + 1}") for s in range(3)]


@pytest.fixture(scope="module")
def fusion_bundle(emg_recordings):
    ws, drives = training_data(emg_recordings, "fusion-eeg-emg")
    return bb.train(ws, pipeline="fusion-eeg-emg", progress=False, drives=drives, calibration_s=60.0)


@pytest.fixture(scope="module")
def sim_recordings(sim_dataset):
    return bb.read_dataset(sim_dataset)


def test_emg_envelope_is_causal():
    rng = np.random.default_rng(0)
    env = EMGEnvelope(sfreq=200.0, model_sfreq=100.0, window_s=0.6).fit()
    X = rng.normal(size=(2, 1, 200)) * 20e-6
    later = X.copy()
    later[..., -5:] += rng.normal(size=5) * 500e-6  # the last 25 ms change: the kept samples 199, 197, 195
    a, b = env.transform(X), env.transform(later)
    np.testing.assert_array_equal(a[..., :-3], b[..., :-3])  # nothing before them moves
    assert np.all(np.abs(a[..., -1] - b[..., -1]) > 1e-7)


@pytest.mark.parametrize(("key", "value"), [("order", 0), ("order", 2.5), ("envelope_order", 0),
                                            ("envelope_order", "2")])
def test_emg_envelope_refuses_a_filter_order_that_is_no_positive_integer(key, value):
    # scipy designs order 0 as a filter that passes everything, and 2.5 is its bare ValueError
    with pytest.raises(ValidationError, match=f"{key}: expected a positive integer, got {value!r}"):
        EMGEnvelope(**{key: value}).fit()


def test_emg_envelope_follows_the_burst_and_ignores_offset():
    env = EMGEnvelope().fit()
    rng = np.random.default_rng(1)
    quiet = rng.normal(size=(1, 1, 200)) * 2e-6 + 5e-3  # a 5 mV electrode offset is removed by the high-pass
    burst = quiet.copy()
    burst[..., -40:] += rng.normal(size=40) * 80e-6
    a, b = env.transform(quiet)[0, 0], env.transform(burst)[0, 0]
    assert a.max() < 5e-6
    assert b[-5:].mean() > 10 * a[-5:].mean()


def test_windows_carry_aux_channels_after_the_eeg(emg_recordings):
    rec = emg_recordings[0]
    ws = bb.extract_windows(rec, bb.WindowSpec(), aux_ch_names=["EMG"])
    assert ws.input_ch_names == [*rec.eeg_names, "EMG"] and ws.X.shape[1] == 61
    end = int(round(ws.t[0] * rec.sfreq))
    np.testing.assert_allclose(ws.X[0, -1], rec.aux("EMG")[end - ws.X.shape[2] + 1 : end + 1].astype(np.float32))
    assert ws.select(rec.eeg_names).X.shape[1] == 60
    with pytest.raises(ChannelError, match="missing EMG"):
        bb.extract_windows(make_emg_recording(5, "09", emg=False), bb.WindowSpec(), aux_ch_names=["EMG"])


def test_pipeline_windows_reach_the_pedal_for_emg_pipelines_only(emg_recordings):
    eeg = pipeline_window_spec(load_pipeline_config("lda-haufe"))
    fused = pipeline_window_spec(load_pipeline_config("fusion-eeg-emg"))
    assert eeg == bb.WindowSpec() and fused.labels.target_end == "pedal"
    rec = emg_recordings[0]
    pedal = rec.events_of("brake_onset")
    for spec, last in ((eeg, -0.1 - 0.05), (fused, 0.0)):  # EMG onset 0.1 s before the press, margin 0.05 s
        ws = bb.extract_windows(rec, spec)
        t = ws.t[ws.y == 1]
        before = np.array([(pedal[pedal >= x - 1e-9] - x).min() for x in t])
        assert before.min() >= -last - 1e-6
    assert "aux_ch_names" not in load_pipeline_config("lda-haufe")  # EEG-only configs (and digests) unchanged


def test_pipeline_config_checks_aux_channels():
    base = {"name": "x", "steps": [{"name": "EEGEMGFeatures"}, {"name": "LinearDiscriminantAnalysis"}]}
    with pytest.raises(ConfigError, match="aux_ch_names"):
        load_pipeline_config(base)
    with pytest.raises(ConfigError, match="aux_ch_names"):
        load_pipeline_config({**base, "aux_ch_names": ["ECG"]})
    with pytest.raises(ConfigError, match="eeg_channels"):
        load_pipeline_config({"name": "y", "eeg_channels": "none", "steps": ["IntervalMeans",
                                                                             "LinearDiscriminantAnalysis"]})
    with pytest.raises(ConfigError, match="target_end"):
        load_pipeline_config({**base, "aux_ch_names": ["EMG"], "windows": {"labels": {"target_end": "later"}}})


def test_stacked_fusion_keeps_the_emg_weight_when_the_eeg_is_noise():
    from sklearn.base import clone

    from bci_brake.evaluation.metrics import roc_auc
    from bci_brake.pipelines.fusion import StackedEEGEMG

    rng = np.random.default_rng(0)
    n, y = 600, np.repeat([0, 1], 300)
    eeg = rng.normal(size=(n, 8, 60)) * 5e-6  # no class information at all
    emg = np.abs(rng.normal(size=(n, 1, 60))) * 3e-6
    emg[y == 1, :, -10:] += 20e-6  # the last 100 ms of targets hold a burst
    X = np.concatenate([eeg, emg], axis=1)
    groups = np.repeat(["a", "b", "c"], 200)[rng.permutation(n)]
    est = StackedEEGEMG(n_aux=1, sfreq=100.0)
    assert est.fit(X[::2], y[::2], groups=groups[::2]) is est
    assert roc_auc(y[1::2], est.predict_proba(X[1::2])[:, 1]) > 0.95
    assert clone(est).get_params() == est.get_params()
    with pytest.raises(ValueError, match="eeg_intervals"):
        StackedEEGEMG(eeg_intervals=0).fit(X, y)


def test_stacked_fusion_scores_eeg_out_of_fold_with_a_gap_between_time_blocks(monkeypatch):
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

    from bci_brake.pipelines.fusion import StackedEEGEMG

    rng = np.random.default_rng(1)
    n = 400
    y = (np.arange(n) // 10) % 4 == 0
    t = np.arange(n) * 0.05  # one subject, windows 50 ms apart: neighbours share samples
    X = np.concatenate([rng.normal(size=(n, 4, 60)) * 5e-6, np.abs(rng.normal(size=(n, 1, 60))) * 3e-6], axis=1)
    seen = []
    real = LinearDiscriminantAnalysis.fit

    def record(self, F, yy):
        seen.append(len(yy))
        return real(self, F, yy)

    monkeypatch.setattr(LinearDiscriminantAnalysis, "fit", record)
    est = StackedEEGEMG(n_aux=1, sfreq=100.0, n_splits=4, gap_s=1.0).fit(X, y.astype(int), times=t)
    # every fold trains on fewer than the 300 windows outside its block: those within 1 s of it are left out
    assert len(seen) == 5 and all(k < 300 for k in seen[:4]) and seen[-1] == n
    assert est.get_params()["gap_s"] == 1.0


def test_fusion_bundle_round_trips_and_every_path_agrees(fusion_bundle, emg_recordings, tmp_path):
    b = fusion_bundle
    assert b.card.ch_names == emg_recordings[0].eeg_names and b.card.aux_ch_names == ["EMG"]
    assert b.card.signals == "eeg+emg" and b.input_ch_names[-1] == "EMG"
    assert b.card.driver_calibration is not None
    loaded = bb.load_model(b.save(tmp_path / "fusion"))
    data = emg_recordings[2].channel_data(b.ch_names, b.aux_ch_names)
    ends = np.arange(b.n_times - 1, data.shape[1], 7)[:400]
    X = np.stack([data[:, e - b.n_times + 1 : e + 1] for e in ends])
    p = b.predict_proba(X)
    np.testing.assert_array_equal(loaded.predict_proba(X), p)
    np.testing.assert_allclose(loaded.predict_proba_continuous(data, ends), p, atol=1e-9, rtol=0)
    r, rc = loaded.score(X), loaded.score_continuous(data, ends)
    np.testing.assert_allclose(rc.p_brake, r.p_brake, atol=1e-9, rtol=0)
    np.testing.assert_array_equal(rc.quality, r.quality)
    with pytest.raises(ValidationError, match="61 channels"):
        b.predict_proba(X[:, :60])
    card = tmp_path / "fusion" / "card.json"  # an aux filter that cannot be built: refused as the EEG filter is
    d = json.loads(card.read_text())
    d["aux_preprocessing"]["params"]["order"] = 1.5
    card.write_text(json.dumps(d))
    with pytest.raises(ModelError, match=r"card.json: aux_preprocessing.params: order: expected a positive integer, "
                                         r"got 1.5"):
        bb.load_model(tmp_path / "fusion")
    d["aux_preprocessing"]["params"].update(order=4, notch_hz=50.0)
    card.write_text(json.dumps(d))
    with pytest.raises(ModelError, match=r"card.json: aux_preprocessing.params: expected a filter that can be built, "
                                         r"got .*notch_hz"):
        bb.load_model(tmp_path / "fusion")
    # no aux filter at all: a TypeError (null) or KeyError (no params) that named no key
    for edit, message in [(lambda c: c.update(aux_preprocessing=None), r"aux_preprocessing: .*, got None"),
                          (lambda c: c["aux_preprocessing"].pop("params"), r"aux_preprocessing.params: .*, got None"),
                          (lambda c: c["aux_preprocessing"].update(params="x"),
                           r"aux_preprocessing.params: expected the aux filter's settings \(a model with aux "
                           r"channels EMG\), got 'x'")]:
        edited = json.loads(json.dumps(d))
        edited["aux_preprocessing"]["params"].pop("notch_hz")
        edit(edited)
        card.write_text(json.dumps(edited))
        with pytest.raises(ModelError, match=r"card.json: " + message):
            bb.load_model(tmp_path / "fusion")
    # an aux filter for other raw windows: refused as the EEG filter's, not as a decimation naming no key
    for key, value in [("sfreq", 250.0), ("window_s", 0.3), ("model_sfreq", 50.0)]:
        edited = json.loads(json.dumps(d))
        edited["aux_preprocessing"]["params"].pop("notch_hz")
        edited["aux_preprocessing"]["params"][key] = value
        card.write_text(json.dumps(edited))
        with pytest.raises(ModelError, match=rf"card.json: aux_preprocessing.params: expected {key} {d[key]:g} "
                                             rf"\(the card's {key}\), got a filter with {key} {value:g}"):
            bb.load_model(tmp_path / "fusion")


def test_a_card_that_names_the_aux_rows_as_eeg_is_refused(fusion_bundle, tmp_path):
    # the row count still matches the estimator: the EMG was filtered and re-referenced as EEG and scored
    path = fusion_bundle.save(tmp_path / "fusion")
    d = json.loads((path / "card.json").read_text())
    d.update(ch_names=d["ch_names"] + d["aux_ch_names"], aux_ch_names=[])
    (path / "card.json").write_text(json.dumps(d))
    with pytest.raises(ModelError, match=r"model.skops: expected an estimator reading 0 aux channels \(the card's "
                                         r"aux_ch_names\), got one reading 1"):
        bb.load_model(path)


def test_emg_envelope_detects_simulated_emergencies(sim_recordings):
    train, test = sim_recordings[:2], sim_recordings[2]
    ws, _ = training_data(train, "emg-envelope")
    b = bb.train(ws, pipeline="emg-envelope", progress=False)
    assert b.ch_names == [] and b.aux_ch_names == ["EMG"] and b.card.signals == "emg"
    data = test.channel_data([], ["EMG"])
    from bci_brake.events import trials

    tr = trials(test.events)
    tr = tr[tr["kind"] == "target"]
    at_press = np.round((tr["pedal_s"].to_numpy() - 0.01) * test.sfreq).astype(int)  # 10 ms before each press
    far = np.arange(b.n_times, data.shape[1], 40)
    near = np.abs(far[:, None] / test.sfreq - tr["pedal_s"].to_numpy()[None]).min(axis=1) > 3.0
    p_press = b.predict_proba_continuous(data, np.sort(at_press))
    p_far = b.predict_proba_continuous(data, far[near])
    from bci_brake.evaluation.metrics import roc_auc

    assert roc_auc(np.r_[np.ones(p_press.size), np.zeros(p_far.size)], np.r_[p_press, p_far]) > 0.9


def test_label_frames_keeps_p_eeg_for_eeg_and_adds_fused_columns(sim_recordings, tmp_path):
    from bci_brake.labeling import FUSED_COLUMNS, LABEL_COLUMNS, label_frames

    train, rec = sim_recordings[:2], sim_recordings[2]
    eeg = bb.train(bb.extract_windows(train), pipeline="lda-haufe", progress=False)
    ws, _ = training_data(train, "emg-envelope")
    emg = bb.train(ws, pipeline="emg-envelope", progress=False)
    with pytest.raises(ValidationError, match="EEG-only model for p_eeg.*reads EMG"):
        label_frames(rec, emg)
    with pytest.raises(ValidationError, match="fused model: expected a model reading aux"):
        label_frames(rec, eeg, fused_model=eeg)
    labels = label_frames(rec, eeg, fused_model=emg)
    assert list(labels.columns) == [*LABEL_COLUMNS, *FUSED_COLUMNS]
    alone = label_frames(rec, eeg)
    np.testing.assert_array_equal(labels["p_eeg"].to_numpy(), alone["p_eeg"].to_numpy())
    assert (labels["fused_model"] == emg.key).all() and labels["p_fused"].notna().mean() > 0.9
    assert set(np.unique(labels["i_fused"])) <= {0, 1}
    assert set(labels["fused_quality"]) <= {"ok", "artifact", "insufficient_context", "outside_recording"}
    assert labels.loc[labels["fused_quality"].isin(["ok", "artifact"]), "p_fused"].notna().all()
    assert labels.loc[~labels["fused_quality"].isin(["ok", "artifact"]), "p_fused"].isna().all()
    # CSV holds the same table, fused columns included (an unscored frame's p_fused reads back as NaN)
    from bci_brake.labeling import read_labels, write_labels

    odd = labels.copy()
    odd.loc[:2, ["p_fused", "fused_quality"]] = [np.nan, "outside_recording"]
    back = read_labels(write_labels(odd, tmp_path / "fused.csv"))
    pd.testing.assert_frame_equal(back, read_labels(write_labels(odd, tmp_path / "fused.parquet")),
                                  check_dtype=False)
    assert back["p_fused"].dtype == np.float64 and back["i_fused"].dtype == np.int8


def test_label_cli_refuses_a_fusion_model_in_one_line(sim_recordings, tmp_path, capsys):
    from bci_brake.cli import main

    ws, _ = training_data(sim_recordings[:2], "emg-envelope")
    path = bb.train(ws, pipeline="emg-envelope", progress=False).save(tmp_path / "emg")
    capsys.readouterr()
    with pytest.raises(SystemExit) as exited:
        main(["label", str(sim_recordings[2].source), "--model", str(path), "--out", str(tmp_path / "l.parquet")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exited.value.code != 0 and len(err) == 1
    assert err[0].startswith("error: ") and "EEG-only model for p_eeg" in err[0] and "--fused-model" in err[0]


def test_label_cli_skips_a_recording_without_frame_log_and_emg(sim_recordings, tmp_path, capsys, monkeypatch):
    # --skip-missing-frames: a recording that is not labelled (a resting run without EMG, say) was still checked
    # for the fused model's EMG, and the run stopped on it
    import dataclasses

    import bci_brake.io
    from bci_brake.cli import main

    train, rec = sim_recordings[:2], sim_recordings[2]
    eeg = bb.train(bb.extract_windows(train), pipeline="lda-haufe", progress=False).save(tmp_path / "eeg")
    ws, _ = training_data(train, "emg-envelope")
    emg = bb.train(ws, pipeline="emg-envelope", progress=False).save(tmp_path / "emg")
    rest = dataclasses.replace(train[0], raw=train[0].raw.copy().drop_channels(["EMG"]), frames=None)
    monkeypatch.setattr(bci_brake.io, "read_dataset", lambda *args, **kwargs: [rest, rec])
    capsys.readouterr()
    main(["label", "data", "--model", str(eeg), "--fused-model", str(emg), "--skip-missing-frames",
          "--out", str(tmp_path / "l.parquet"), "--no-progress", "--n-jobs", "1"])
    err = capsys.readouterr().err
    assert f"warning: {rest.key}: no frame log, skipped" in err
    labels = pd.read_parquet(tmp_path / "l.parquet")
    assert set(labels["subject"]) == {rec.subject} and labels["p_fused"].notna().any()


def test_live_frame_labels_refuse_a_fusion_model_as_label_does(fusion_bundle, tmp_path):
    from bci_brake.live import LiveSession

    with pytest.raises(ValidationError, match=r"model: expected an EEG-only model for the labels' p_eeg .*reads EMG"):
        LiveSession(fusion_bundle, "x-eeg", "x-markers", "x-frames", calibration_s=0,
                    labels_out=tmp_path / "labels.parquet")
    assert LiveSession(fusion_bundle, "x-eeg", calibration_s=0).scorer.card.aux_ch_names == ["EMG"]  # scores live


@pytest.mark.slow
def test_online_report_holds_eeg_emg_fusion_and_pedal_rows(sim_recordings, tmp_path):
    from bci_brake.evaluation import evaluate

    res = evaluate(sim_recordings, pipelines=["lda-haufe", "emg-envelope", "fusion-eeg-emg"], scheme="online",
                   out=tmp_path, n_jobs=1, progress=False, n_permutations=20, baseline=False)
    comp = res.summary["signal_comparison"]
    assert comp["signals"] == {"lda-haufe": "eeg", "emg-envelope": "emg", "fusion-eeg-emg": "eeg+emg",
                               "pedal": "pedal"}
    assert comp["emg_pipeline"] == "emg-envelope"
    assert set(comp["pooled"]) == {"lda-haufe", "emg-envelope", "fusion-eeg-emg", "pedal"}
    pedal = {q["budget_per_min"]: q for q in comp["pooled"]["pedal"]}
    assert pedal[0.5]["before_pedal_pct"] == 0 and pedal[0.5]["gained_ms_median"] == 0
    emg_rows = comp["pooled"]["emg-envelope"]
    assert all(q["gain_over_emg_ms_median"] in (0.0,) or np.isnan(q["gain_over_emg_ms_median"]) for q in emg_rows)
    html = (tmp_path / "report.html").read_text()
    assert "EEG, EMG, EEG+EMG and the pedal" in html and (tmp_path / "fig-signal-gain.png").is_file()
    # every pipeline was scored on the same emergencies
    assert len({rows[0]["n_emergencies"] for rows in comp["pooled"].values()}) == 1
