"""train(): inner CV, thresholds, card metrics, reproducibility, summary; bci-brake train and models CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

import bci_brake as bb
from bci_brake.cli import main
from bci_brake.pipelines.config import FAR_DETECTOR
from bci_brake.training import data_fingerprint, format_summary
from bci_brake.training.thresholds import far_per_min
from bci_brake.validation import ConfigError, ValidationError
from tests.helpers import erp_windowset


@pytest.fixture(scope="module")
def windows():
    return erp_windowset(n_subjects=3)


@pytest.fixture(scope="module")
def lda(windows):
    return bb.train(windows, pipeline="lda-haufe", progress=False)


def test_inner_cv_is_subject_wise_with_three_subjects(lda):
    m = lda.card.metrics
    assert m["inner_cv"] == "GroupKFold(3) over subjects"
    assert len(m["inner_cv_fold_aucs"]) == 3
    assert m["inner_cv_auc_mean"] == pytest.approx(np.mean(m["inner_cv_fold_aucs"]))
    assert m["inner_cv_auc_sd"] == pytest.approx(np.std(m["inner_cv_fold_aucs"], ddof=1))
    assert m["inner_cv_auc_mean"] > 0.7


def test_far_threshold_holds_its_budget_on_out_of_fold_scores(lda):
    m = lda.card.metrics
    assert lda.card.threshold_method == "far" and lda.card.threshold_rule["far_per_min"] == 1.0
    # the budget is met on the out-of-fold predictions the threshold was chosen on
    assert m["threshold_far_per_min"] <= 1.0
    assert 0.0 <= m["threshold_sensitivity"] <= 1.0


def test_one_subject_uses_time_blocks_with_a_gap(windows):
    one = windows.subset(windows.subject == "01")
    model = bb.train(one, pipeline="lda-haufe", threshold="youden", progress=False)
    m = model.card.metrics
    assert m["inner_cv"].startswith("5 consecutive time blocks per subject and class")
    assert "within 1 s of held-out ones dropped" in m["inner_cv"]
    assert len(m["inner_cv_fold_aucs"]) == 5
    assert model.card.threshold_method == "youden"
    assert model.card.subjects == ["01"]


def test_threshold_overrides(windows):
    sub = windows.subset(windows.subject != "03")
    fixed = bb.train(sub, pipeline="lda-haufe", threshold=0.42, progress=False)
    assert fixed.threshold == 0.42 and fixed.card.threshold_rule == {"method": "fixed", "value": 0.42}
    strict = bb.train(sub, pipeline="lda-haufe", threshold={"method": "far", "far_per_min": 0.2}, progress=False)
    loose = bb.train(sub, pipeline="lda-haufe", threshold={"method": "far", "far_per_min": 5.0}, progress=False)
    assert strict.threshold > loose.threshold
    with pytest.raises(ConfigError, match="threshold: method: expected one of far, youden, fixed"):
        bb.train(sub, pipeline="lda-haufe", threshold="median", progress=False)


def test_training_is_reproducible_and_fingerprinted(windows, lda):
    again = bb.train(windows, pipeline="lda-haufe", progress=False)
    np.testing.assert_array_equal(again.predict_proba(windows.X), lda.predict_proba(windows.X))
    assert again.card.data_fingerprint == lda.card.data_fingerprint
    flipped = windows.y.copy()
    flipped[0] = 1 - flipped[0]
    assert data_fingerprint(windows.X, flipped, windows.subject) != lda.card.data_fingerprint


def test_windows_are_checked(windows):
    with pytest.raises(ValidationError, match="expected targets \\(1\\) and non-targets \\(0\\), got classes \\[0\\]"):
        bb.train(windows.subset(windows.y == 0), pipeline="lda-haufe", progress=False)
    short = windows.subset(np.arange(len(windows)))
    short.X = short.X[..., 1:]
    with pytest.raises(ValidationError, match="windows: expected 200 samples per window, got 199"):
        bb.train(short, pipeline="lda-haufe", progress=False)
    with pytest.raises(ValidationError, match="model name"):
        bb.train(windows, pipeline="lda-haufe", name="../escape", progress=False)


def test_a_baseline_longer_than_the_windows_context_names_the_setting(windows):
    # the preprocessor's own check said "windows: expected at least 219 samples, got 200"
    config = {**bb.pipelines.load_pipeline_config("lda-haufe"), "preprocessing": {"baseline_s": 0.5}}
    with pytest.raises(ConfigError, match=r"lda-haufe: preprocessing: baseline_s: expected at most the windows' "
                                          r"context_s \(0.4 s\), got 0.5 s"):
        bb.train(windows, pipeline=config, progress=False)


def test_summary_reports_what_was_trained(lda):
    text = format_summary(lda, where="models/registry/x/1")
    for part in ("lda-haufe@1", "subjects:   3 (01, 02, 03)", "non-target 360, target 120", "inner-CV:   AUC",
                 "threshold:", "far 1/min", "duration:", "saved:      models/registry/x/1"):
        assert part in text


def test_summary_says_when_the_new_driver_calibration_carries_no_evidence(lda):
    import copy
    import dataclasses

    from bci_brake.driver_calibration import MIN_SLOPE, ScoreCalibration

    cal = ScoreCalibration(calibration_s=120.0, step_s=0.05, center=-4.0, scale=1.0, slope=0.8, intercept=-4.1,
                           threshold=0.05, far_per_min=1.0, intention_rate=0.016, mean_p=0.016, ece=0.002,
                           n_drivers=3).to_dict()
    with_cal = copy.copy(lda)
    for slope, says in ((0.8, False), (MIN_SLOPE, True)):
        with_cal.card = dataclasses.replace(lda.card, driver_calibration={**cal, "slope": slope})
        text = format_summary(with_cal)
        assert "new driver: calibrates from its first 120 s" in text
        assert ("carry no evidence of intention: p is about the base rate" in text) is says
    with_cal.card = dataclasses.replace(with_cal.card, signals="emg")  # an EMG model calibrates on no EEG
    assert "first 120 s of unlabelled EMG (" in format_summary(with_cal)


def test_summary_keeps_a_threshold_below_1_apart_from_1(lda):
    import copy
    import dataclasses

    near_one = copy.copy(lda)
    near_one.card = dataclasses.replace(lda.card, threshold=0.9999909)
    assert "threshold:  0.99999 (" in format_summary(near_one)


def test_far_per_min_formula():
    assert far_per_min(np.array([0.1, 0.6, 0.7, 0.2]), 0.5, normal_step_s=0.5) == pytest.approx(0.5 * 120)


# -- simulated cohort and command line --------------------------------------------------------------------------
def test_riemann_bundle_on_the_simulated_cohort(riemann_bundle, sim_dataset):
    card = riemann_bundle.card
    assert card.simulated is True and card.subjects == ["01", "02", "03"]
    assert card.sfreq == 200.0 and len(card.ch_names) == 60
    ws = bb.extract_windows(bb.read_dataset(sim_dataset, subjects="02"), riemann_bundle.window_spec,
                            ch_names=riemann_bundle.ch_names)
    p = riemann_bundle.predict_proba(ws.X)
    assert p.shape == (len(ws),) and np.isfinite(p).all()
    assert roc_auc_score(ws.y, p) > 0.6  # training data: the model must at least fit what it saw


def test_cli_train_out_and_registry(sim_dataset, tmp_path, capsys):
    out = tmp_path / "lda"
    _run(["train", str(sim_dataset), "--pipeline", "lda-haufe", "--subjects", "01", "--out", str(out)])
    text = capsys.readouterr().out
    assert "subjects:   1 (01)" in text and f"saved:      {out}" in text
    assert bb.load_model(out).card.subjects == ["01"]

    reg = tmp_path / "registry"
    for _ in range(2):
        capsys.readouterr()
        _run(["train", str(sim_dataset), "--pipeline", "lda-haufe", "--subjects", "02", "--name", "haufe",
              "--registry", str(reg), "--threshold", "far:2", "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert summary["model"] == "haufe@2" and summary["subjects"] == ["02"]
    assert bb.load_model(reg / "haufe" / "2").card.threshold_rule == {"method": "far", "far_per_min": 2.0,
                                                                         **FAR_DETECTOR}

    _run(["models", "list", "--registry", str(reg), "--json"])
    listed = json.loads(capsys.readouterr().out)
    assert [m["model"] for m in listed["models"]] == ["haufe@1", "haufe@2"]
    _run(["models", "list", "--registry", str(reg)])
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("model") and lines[1].startswith("haufe@1") and "lda-haufe" in lines[2]
    _run(["models", "show", "haufe@1", "--registry", str(reg), "--json"])
    assert json.loads(capsys.readouterr().out)["version"] == 1
    _run(["models", "show", "haufe", "--registry", str(reg)])
    shown = capsys.readouterr().out
    assert "model:        haufe@2" in shown
    # one training driver: no subject folds, so no new-driver calibration, and the card says why
    assert ("new driver:   no calibration (needs a continuous recording of every training subject, and three or "
            "more subjects") in shown


def test_threshold_option_keeps_the_pipelines_detector():
    from bci_brake.cli.train import parse_threshold
    from bci_brake.pipelines.config import validate_threshold

    yaml_rule = validate_threshold({"method": "far", "far_per_min": 0.5, "k_consecutive": 3, "refractory_s": 4.0})
    assert parse_threshold("far:2", yaml_rule) == {**yaml_rule, "far_per_min": 2.0}
    assert parse_threshold("FAR", yaml_rule) == {**yaml_rule, "far_per_min": 1.0}
    assert parse_threshold("far:2", validate_threshold("youden")) == {"method": "far", "far_per_min": 2.0,
                                                                      **FAR_DETECTOR}
    assert parse_threshold("youden", yaml_rule) == {"method": "youden"}
    assert parse_threshold("0.7", yaml_rule) == {"method": "fixed", "value": 0.7}
    assert parse_threshold(None, yaml_rule) is None


@pytest.mark.parametrize(
    "args, message",
    [
        (["--pipeline", "lda-haufe"], "expected exactly one of --out DIR or --name NAME, got neither"),
        (["--pipeline", "no-such", "--out", "x"], "pipeline: expected one of eeginception, eegnet"),
        (["--pipeline", "lda-haufe", "--name", "a/b"], "model name: expected letters"),
        (["--pipeline", "lda-haufe", "--out", "x", "--threshold", "far:lots"], "--threshold: expected far:RATE"),
        (["--pipeline", "lda-haufe", "--out", "x", "--subjects", "09"], "09"),
    ],
)
def test_cli_train_errors_are_one_line(sim_dataset, tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", str(sim_dataset), *[a if a != "x" else str(tmp_path / "x") for a in args]])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("error: ") and message in err


def test_cli_models_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["models", "show", "ghost", "--registry", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "error: model 'ghost': expected one of the registry's models (none)" in capsys.readouterr().err
    _run(["models", "list", "--registry", str(tmp_path)])
    assert "no models in" in capsys.readouterr().out


def _run(argv):
    try:
        main(argv)
    except SystemExit as exc:  # typer exits 0 after a command in standalone mode
        assert exc.code in (0, None), f"{argv} exited {exc.code}"


@pytest.mark.parametrize("pipeline", ["riemann-xdawn-ts", "riemann-mdm"])
def test_inner_fold_traces_on_the_compiled_path_equal_the_stock_estimator(synthetic_recordings, pipeline):
    import copy

    from bci_brake.compiled import compile_fast_path
    from bci_brake.driver_calibration import Drive
    from bci_brake.pipelines.config import build_estimator, build_preprocessor, load_pipeline_config
    from bci_brake.pipelines.riemann import as_pyriemann
    from bci_brake.pipelines.splits import fit_estimator, predict_positive
    from bci_brake.training.fit import _trace_scorer

    ws = bb.extract_windows(synthetic_recordings[:1], bb.WindowSpec())
    config = load_pipeline_config(pipeline)
    pre = build_preprocessor(config, ws.sfreq, ws.spec.window_s, n_eeg=len(ws.ch_names))
    est = fit_estimator(build_estimator(config, pre.model_sfreq_, random_state=0), pre.transform(ws.X),
                        np.asarray(ws.y), groups=np.asarray(ws.subject), times=np.asarray(ws.t))
    n = ws.X.shape[2]
    assert compile_fast_path(pre, as_pyriemann(copy.deepcopy(est)), n) is not None  # the compiled path is taken
    before = repr(est)
    drive = Drive.from_recording(synthetic_recordings[1], ws.ch_names)
    ends = drive.ends(n, 0.05)[::4]
    X = np.stack([drive.eeg[:, e - n + 1 : e + 1] for e in ends])
    expected = predict_positive(est, pre.transform(X))
    got = _trace_scorer(est, pre, n, ws.sfreq, 120.0, False)(drive.eeg, ends)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    assert repr(est) == before  # the fold's own estimator is left as it was


def test_inner_fold_traces_of_a_drive_shorter_than_one_window_are_empty(synthetic_recordings):
    """The stock path (no compiled one for lda-haufe) concatenated no chunk: a ValueError ended the training."""
    from bci_brake.driver_calibration import Drive
    from bci_brake.pipelines.config import build_estimator, build_preprocessor, load_pipeline_config
    from bci_brake.pipelines.splits import fit_estimator
    from bci_brake.training.fit import _trace_scorer

    ws = bb.extract_windows(synthetic_recordings[:1], bb.WindowSpec())
    config = load_pipeline_config("lda-haufe")
    pre = build_preprocessor(config, ws.sfreq, ws.spec.window_s, n_eeg=len(ws.ch_names))
    est = fit_estimator(build_estimator(config, pre.model_sfreq_, random_state=0), pre.transform(ws.X),
                        np.asarray(ws.y), groups=np.asarray(ws.subject), times=np.asarray(ws.t))
    drive = Drive.from_recording(synthetic_recordings[1], ws.ch_names)
    short = drive.eeg[:, : ws.X.shape[2] - 1]
    ends = np.empty(0, dtype=np.intp)
    for recenters in (False, True):
        assert _trace_scorer(est, pre, ws.X.shape[2], ws.sfreq, 120.0, recenters)(short, ends).shape == (0,)


def test_inner_fold_traces_of_a_recentred_model_use_the_drivers_first_seconds(synthetic_recordings):
    """As a deployed bundle calibrated to the driver: one reference from the first calibration seconds, not one
    per chunk of scored windows."""
    from bci_brake.driver_calibration import Drive, calibration_windows
    from bci_brake.pipelines.config import build_estimator, build_preprocessor, load_pipeline_config
    from bci_brake.pipelines.splits import fit_estimator, predict_positive
    from bci_brake.training.fit import _trace_scorer
    from bci_brake.validation import ValidationError

    ws = bb.extract_windows(synthetic_recordings, bb.WindowSpec())
    config = {**load_pipeline_config("riemann-xdawn-ts"), "recentering": "unsupervised"}
    pre = build_preprocessor(config, ws.sfreq, ws.spec.window_s, n_eeg=len(ws.ch_names))
    est = fit_estimator(build_estimator(config, pre.model_sfreq_, random_state=0), pre.transform(ws.X),
                        np.asarray(ws.y), groups=np.asarray(ws.subject), times=np.asarray(ws.t))
    assert est.needs_reference
    n = ws.X.shape[2]
    drive = Drive.from_recording(synthetic_recordings[1], ws.ch_names)
    ends = drive.ends(n, 0.05)
    got = _trace_scorer(est, pre, n, ws.sfreq, 30.0, True)(drive.eeg, ends)
    est.set_reference(pre.transform(calibration_windows(drive.eeg, n, ws.sfreq, 30.0)))
    X = np.stack([drive.eeg[:, e - n + 1 : e + 1] for e in ends])
    np.testing.assert_allclose(got, predict_positive(est, pre.transform(X)), rtol=0, atol=1e-12)
    assert n == ws.sfreq and calibration_windows(drive.eeg, n, ws.sfreq, 30.0).shape == (30, len(ws.ch_names), n)
    # a fold trained on one subject holds that subject's reference, and is re-centred on the scored driver all the same
    one = np.asarray(ws.subject) == "01"
    est = fit_estimator(build_estimator(config, pre.model_sfreq_, random_state=0), pre.transform(ws.X[one]),
                        np.asarray(ws.y)[one], groups=np.asarray(ws.subject)[one], times=np.asarray(ws.t)[one])
    assert not est.needs_reference
    got = _trace_scorer(est, pre, n, ws.sfreq, 30.0, True)(drive.eeg, ends)
    est.set_reference(pre.transform(calibration_windows(drive.eeg, n, ws.sfreq, 30.0)))
    np.testing.assert_allclose(got, predict_positive(est, pre.transform(X)), rtol=0, atol=1e-12)
    with pytest.raises(ValidationError, match="calibration: expected at least one 1 s window in the first 0.5 s"):
        calibration_windows(drive.eeg, n, ws.sfreq, 0.5)


def test_training_data_takes_one_recording_as_extract_windows_does(synthetic_recordings):
    """A single Recording (as extract_windows takes it) was a TypeError: its channels were read as recordings[0]."""
    from bci_brake.training import training_data

    ws, drives = training_data(synthetic_recordings[0], "lda-haufe")
    listed, _ = training_data(synthetic_recordings[:1], "lda-haufe")
    assert np.array_equal(ws.X, listed.X) and [d.subject for d in drives] == ["01"]


def test_cli_train_refuses_a_pipeline_name_that_is_no_model_name_before_reading(tmp_path, capsys):
    """With --out the bundle takes the pipeline's name; train() refused it only after the dataset was read."""
    from bci_brake.pipelines.config import load_pipeline_config

    yaml_path = tmp_path / "mine.yaml"
    yaml_path.write_text(json.dumps({**load_pipeline_config("lda-haufe"), "name": "my lda v2"}))
    with pytest.raises(SystemExit) as exit_info:  # no dataset there: the name is refused before any reading
        main(["train", str(tmp_path / "nowhere"), "--pipeline", str(yaml_path), "--out", str(tmp_path / "m")])
    assert exit_info.value.code == 2
    assert "error: model name: expected letters, digits" in capsys.readouterr().err
