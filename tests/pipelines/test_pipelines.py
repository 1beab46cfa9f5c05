"""Pipelines: YAML registry and its errors, custom estimators (sklearn checks), held-out-subject separation,
re-centering, batched covariances and inner splits (thresholds: ``tests/training/test_thresholds.py``)."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
from sklearn.base import BaseEstimator, TransformerMixin, clone
from sklearn.metrics import roc_auc_score

import bci_brake as bb
from bci_brake.pipelines import build_estimator, build_preprocessor, list_pipelines, load_pipeline_config
from bci_brake.pipelines.config import PIPELINES_ENV, pipeline_dir
from bci_brake.validation import ConfigError, ModelError, ValidationError
from tests.helpers import erp_windowset, quick_cnn_config

SHIPPED = ["eeginception", "eegnet", "eegnet-ea", "emg-envelope", "fusion-eeg-emg", "lda-haufe", "riemann-mdm", "riemann-xdawn-ts"]


@pytest.fixture(scope="module")
def cohort():
    """Four synthetic subjects; subject 04 is held out."""
    ws = erp_windowset(n_subjects=4)
    return ws.subset(ws.subject != "04"), ws.subset(ws.subject == "04")


def _quick(name: str) -> dict:
    """A shipped config; CNNs get a short, fast schedule sized for the small test cohort."""
    config = load_pipeline_config(name)
    if "training" in config:
        config["training"].update(max_epochs=12, patience=12, batch_size=32, lr=0.005)
        config["inner_cv"]["n_splits"] = 2
    return config


# -- registry --------------------------------------------------------------------------------------------------
def test_the_shipped_pipelines_build():
    assert list_pipelines() == SHIPPED
    for name in SHIPPED:
        config = load_pipeline_config(name)
        assert config["name"] == name and config["threshold"]["method"] in ("far", "youden", "fixed")
        est = build_estimator(config, model_sfreq=100.0)
        assert hasattr(est, "fit") and hasattr(est, "predict_proba")
    assert load_pipeline_config("riemann-mdm")["calibration"] == "sigmoid"
    ts = load_pipeline_config("riemann-xdawn-ts")["steps"]
    assert [s["name"] for s in ts] == ["XdawnCovariances", "TangentSpace", "LogisticRegression"]
    assert ts[0]["parameters"]["nfilter"] == 4 and ts[0]["parameters"]["estimator"] == "oas"


def test_unknown_pipeline_lists_the_available_ones():
    with pytest.raises(ConfigError, match="expected one of eeginception, eegnet, eegnet-ea, emg-envelope, fusion-eeg-emg, lda-haufe"):
        load_pipeline_config("riemann-typo")


def test_pipeline_env_override_and_yaml_path(tmp_path, monkeypatch):
    text = (
        "name: tiny\nsteps:\n  - name: IntervalMeans\n    parameters: {n_intervals: 6}\n"
        "  - name: LinearDiscriminantAnalysis\n    parameters: {solver: lsqr, shrinkage: auto}\n"
        "threshold: youden\n"
    )
    (tmp_path / "tiny.yaml").write_text(text)
    monkeypatch.setenv(PIPELINES_ENV, str(tmp_path))
    assert list_pipelines() == ["tiny"]
    assert load_pipeline_config("tiny")["threshold"] == {"method": "youden"}
    monkeypatch.delenv(PIPELINES_ENV)
    by_path = load_pipeline_config(str(tmp_path / "tiny.yaml"))
    assert by_path["steps"][0]["parameters"] == {"n_intervals": 6}
    with pytest.raises(ConfigError, match=r"expected an existing YAML file, .* \(not found\)"):
        load_pipeline_config(str(tmp_path / "missing.yaml"))
    with pytest.raises(ConfigError, match=r"expected an existing YAML file, .* \(a folder\)"):
        load_pipeline_config(str(tmp_path) + "/")


@pytest.mark.parametrize("suffix", [".YAML", ".Yml"])
def test_a_pipeline_file_is_read_whatever_the_case_of_its_suffix(tmp_path, monkeypatch, suffix):
    # a bare file name (no separator) with an upper-case suffix was looked up as a shipped pipeline and refused
    monkeypatch.chdir(tmp_path)
    (tmp_path / f"Mine{suffix}").write_text((pipeline_dir() / "lda-haufe.yaml").read_text(encoding="utf-8"))
    assert load_pipeline_config(f"Mine{suffix}") == load_pipeline_config("lda-haufe")
    with pytest.raises(ConfigError, match=rf"^pipeline: expected an existing YAML file, got 'Missing\{suffix}' "
                                          r"\(not found\)$"):
        load_pipeline_config(f"Missing{suffix}")


def _base() -> dict:
    return copy.deepcopy(load_pipeline_config("riemann-xdawn-ts"))


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda c: c.update(colour="red"), r"unknown keys \['colour'\]"),
        (lambda c: c["steps"].__setitem__(1, {"name": "TangentSpaace"}), "step 2: expected one of XdawnCovariances"),
        (lambda c: c["steps"][0]["parameters"].update(nfilters=4), r"step 1 XdawnCovariances: unknown parameters "
                                                                    r"\['nfilters'\]"),
        (lambda c: c["steps"][0]["parameters"].update(nfilter="four"), "nfilter: expected int"),
        (lambda c: c["steps"][2]["parameters"].update(C="1.0"), "C: expected float"),
        (lambda c: c["steps"].reverse(), r"step 1 LogisticRegression: expected input feature vectors, got "
                                             r"preprocessed windows \(the pipeline's input\)"),
        (lambda c: c["steps"].pop(), "expected the last step to be a classifier"),
        (lambda c: c.update(recentering="yes"), "recentering: expected one of none, unsupervised"),
        (lambda c: c.update(threshold={"method": "far", "far_per_min": -1}), "far_per_min: expected a positive"),
        (lambda c: c.update(threshold={"method": "magic"}), "method: expected one of far, youden, fixed"),
        (lambda c: c.update(inner_cv={"n_splits": 1}), "n_splits: expected an integer from 2 to 20, got 1"),
        (lambda c: c.update(inner_cv={"n_splits": 500}), "n_splits: expected an integer from 2 to 20, got 500"),
        (lambda c: c.update(preprocessing={"h_freq": "15"}), "h_freq: expected float like the default 15.0, got '15'"),
        (lambda c: c.update(preprocessing={"notch": 50}), r"preprocessing: unknown parameters \['notch'\]"),
        (lambda c: c.update(preprocessing={"order": 0}), "preprocessing: order: expected at least 1, got 0"),
        (lambda c: c.update(threshold={"method": "far", "far_per_min": float("nan")}), "far_per_min: expected a"),
        (lambda c: c.update(threshold={"method": "far", "far_per_min": float("inf")}), "far_per_min: expected a"),
        # an integer past float range (YAML reads 1 and 400 zeros as one): float() raised OverflowError
        (lambda c: c.update(threshold={"method": "far", "far_per_min": 10**400}),
         r"far_per_min: expected a positive finite number, got 10+\.\.\.0+$"),
        (lambda c: c.update(preprocessing={"model_sfreq": 10**400}), r"model_sfreq: expected a positive finite number, "
                                                                         r"got 10+\.\.\.0+$"),
        (lambda c: c.update(training={"max_epochs": 3}), "training: expected only in CNN pipelines"),
        (lambda c: c.update(steps=[]), "steps: expected a non-empty list"),
        (lambda c: c["steps"][0].update(name=["XdawnCovariances"]), r"step 1: expected one of .*, got \['Xdawn"),
        (lambda c: c.update(aux_ch_names=[{"EMG": 1}]), "aux_ch_names: expected a list of distinct names"),
        (lambda c: c.update(windows={"offsets_s": [float("nan")]}), "offsets_s: expected a list of finite numbers"),
        (lambda c: c.update(windows={"offsets_s": [-0.2]}), "offsets_s: expected offsets >= 0 s after the stimulus"),
        # one offset without brackets: tuple() of it failed ("'float' object is not iterable") or split a text
        (lambda c: c.update(windows={"offsets_s": 0.5}), r"windows: offsets_s: expected a list .*, got 0.5$"),
        (lambda c: c.update(windows={"offsets_s": "0.5, 0.6"}), r"offsets_s: expected a list .*, got '0.5, 0.6'$"),
        (lambda c: c.update(windows={"context_s": float("nan")}), "context_s: expected a finite number >= 0"),
        (lambda c: c.update(windows={"labels": {"target_end": "brake"}}),
         "windows: labels: target_end: expected one of movement, pedal, got 'brake'"),
        # values a step would take silently: pyRiemann slices nfilter, so -1 kept all filters but one
        (lambda c: c["steps"][0]["parameters"].update(nfilter=-1), "XdawnCovariances: nfilter: expected at least 1"),
        (lambda c: c["steps"][0]["parameters"].update(nfilter=0), "XdawnCovariances: nfilter: expected at least 1"),
    ],
)
def test_config_errors_name_the_problem(mutate, message):
    config = _base()
    mutate(config)
    with pytest.raises(ConfigError, match=message):
        load_pipeline_config(config)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda c: c.update(aux_preprocessing={"order": 0}), "aux_preprocessing: order: expected at least 1, got 0"),
    (lambda c: c.update(aux_preprocessing={"envelope_order": -2}), "envelope_order: expected at least 1, got -2"),
    (lambda c: c.update(aux_preprocessing={"envelope_hz": float("nan")}), "envelope_hz: expected a positive "
                                                                          "finite number"),
    (lambda c: c["steps"][0]["parameters"].update(n_splits=1), "StackedEEGEMG: n_splits: expected from 2 to 20, got 1"),
    (lambda c: c["steps"][0]["parameters"].update(n_splits=99),
     "StackedEEGEMG: n_splits: expected from 2 to 20, got 99"),
    (lambda c: c["steps"][0]["parameters"].update(gap_s=float("nan")), "StackedEEGEMG: gap_s: expected a number >= 0"),
    (lambda c: c["steps"][0]["parameters"].update(emg_intervals=0), "emg_intervals: expected at least 1, got 0"),
    # the stacked fusion needs an EEG score: its fit refused 0, after the data were read
    (lambda c: c["steps"][0]["parameters"].update(eeg_intervals=0),
     "StackedEEGEMG: eeg_intervals: expected at least 1, got 0"),
    # no EEG rows: fit blamed n_aux, a setting the config makes, without naming the pipeline
    (lambda c: c.update(eeg_channels="none"), "eeg_channels: expected 'all' for a StackedEEGEMG step"),
])
def test_fusion_values_a_filter_or_fold_would_take_silently_are_refused(edit, message):
    config = copy.deepcopy(load_pipeline_config("fusion-eeg-emg"))
    edit(config)  # an order of 0 is an identity filter; a NaN gap dropped every training window
    with pytest.raises(ConfigError, match=message):
        load_pipeline_config(config)


def test_a_model_rate_leaving_windows_without_samples_is_refused():
    from bci_brake.preprocessing import Preprocessor

    with pytest.raises(ConfigError, match=r"model_sfreq: expected a rate giving at least 2 samples per 0.6 s window, "
                                          r"got 0.5 Hz \(0 samples\)"):
        Preprocessor(sfreq=200.0, window_s=0.6, model_sfreq=0.5).fit()


@pytest.mark.parametrize(("pipeline", "section", "settings", "message"), [
    ("lda-haufe", "preprocessing", {"h_freq": 120.0}, "h_freq: expected 0 < h_freq < 100 Hz, got 120.0"),
    ("emg-envelope", "aux_preprocessing", {"l_freq": 150.0}, "l_freq: expected 0 < l_freq < 100 Hz, got 150.0"),
])
def test_a_filter_edge_refused_at_the_recordings_rate_names_its_section(pipeline, section, settings, message):
    # both sections have an l_freq: the filter's own message did not say which one
    config = {**load_pipeline_config(pipeline), section: settings}
    with pytest.raises(ConfigError, match=f"^{pipeline}: {section}: {message}$"):
        build_preprocessor(load_pipeline_config(config), sfreq=200.0, window_s=0.6, n_eeg=60)


def test_null_preprocessing_edges_are_accepted():
    config = _base()
    config["preprocessing"] = {"h_freq": None, "baseline_s": None}
    assert load_pipeline_config(config)["preprocessing"] == {"h_freq": None, "baseline_s": None}


@pytest.mark.parametrize(("pipeline", "edit", "message"), [
    # pyRiemann slices filters[:None]: every filter kept (a 76 x 76 covariance for 20 channels instead of 16 x 16)
    ("riemann-xdawn-ts", lambda c: c["steps"][0]["parameters"].update(nfilter=None),
     "step 1 XdawnCovariances: nfilter: expected at least 1, got None"),
    ("eegnet", lambda c: c["training"].update(patience=None), "training: patience: expected at least 1, got None"),
    ("lda-haufe", lambda c: c.update(preprocessing={"order": None}), "preprocessing: order: expected at least 1"),
    ("fusion-eeg-emg", lambda c: c["steps"][0]["parameters"].update(gap_s=None), "gap_s: expected a number >= 0"),
    ("fusion-eeg-emg", lambda c: c.update(aux_preprocessing={"envelope_hz": None}),
     "aux_preprocessing: envelope_hz: expected a positive finite number, got None"),
])
def test_null_is_refused_where_a_setting_has_no_meaning_for_it(pipeline, edit, message):
    config = copy.deepcopy(load_pipeline_config(pipeline))
    edit(config)  # the steps took these silently (a patience of None never stopped) or raised a raw TypeError
    with pytest.raises(ConfigError, match=message):
        load_pipeline_config(config)


def test_numpy_numbers_in_a_config_mapping_are_taken_as_python_numbers():
    import json

    config = copy.deepcopy(load_pipeline_config("eegnet"))  # values a program took from arrays
    config["training"].update(batch_size=np.int64(32), valid_fraction=np.float32(0.25))
    config["steps"][0]["parameters"]["F1"] = np.arange(4, 5)[0]
    config["inner_cv"] = {"n_splits": np.int64(3)}
    got = load_pipeline_config(config)  # np.int64 was refused: "batch_size: expected int like the default 64"
    assert got["training"]["batch_size"] == 32 and type(got["training"]["batch_size"]) is int
    assert type(got["training"]["valid_fraction"]) is float and type(got["steps"][0]["parameters"]["F1"]) is int
    assert got["inner_cv"] == {"n_splits": 3} and json.loads(json.dumps(got)) == got
    config["inner_cv"] = {"n_splits": np.bool_(True)}
    with pytest.raises(ConfigError, match="n_splits: expected an integer from 2 to 20, got True"):
        load_pipeline_config(config)


def test_numpy_values_in_a_config_windows_mapping_are_taken_as_python_values():
    import json

    config = copy.deepcopy(load_pipeline_config("fusion-eeg-emg"))
    config["aux_ch_names"] = np.array(["EMG"])  # refused: "expected a list of distinct names among EMG"
    config["windows"] = {"window_s": np.float64(0.5), "offsets_s": np.array([0.45, 0.5]),
                         "labels": {"movement_margin_s": np.float32(0.25)}}
    got = load_pipeline_config(config)  # the windows kept the array and the numpy scalars: no JSON for the card
    assert got["aux_ch_names"] == ["EMG"] and json.loads(json.dumps(got)) == got
    assert got["windows"] == {"window_s": 0.5, "offsets_s": [0.45, 0.5], "labels": {"movement_margin_s": 0.25}}
    assert type(got["windows"]["window_s"]) is float


@pytest.mark.parametrize(("training", "message"), [
    ({"batch_size": 0}, "training: batch_size: expected at least 1, got 0"),
    ({"max_epochs": 0}, "training: max_epochs: expected at least 1"),
    ({"patience": 0}, "training: patience: expected at least 1"),
    ({"lr": -1.0}, "training: lr: expected a positive finite number, got -1.0"),
    ({"valid_fraction": 1.0}, r"training: valid_fraction: expected a fraction in \(0, 1\)"),
    # a device name was first checked by the fit, after the data were read, without naming its section
    ({"device": "gpu"}, r"training: device: expected one of auto, cpu, cuda \(or cuda:N\), got 'gpu'"),
])
def test_cnn_training_values_are_checked_when_the_config_loads(training, message):
    config = copy.deepcopy(load_pipeline_config("eegnet"))
    config["training"].update(training)
    with pytest.raises(ConfigError, match=message):
        load_pipeline_config(config)


def test_a_null_cnn_device_loads_for_the_command_line_to_give():
    from bci_brake.pipelines.cnn import with_device

    config = copy.deepcopy(load_pipeline_config("eegnet"))
    config["training"]["device"] = None  # `device: null`: no value, as for any setting
    assert with_device(load_pipeline_config(config), "cpu")["training"]["device"] == "cpu"  # train --device cpu


def test_a_step_that_refuses_its_parameters_at_fit_is_a_config_error():
    config = _base()
    config["steps"][0]["parameters"]["estimator"] = "magic"  # pyRiemann checks it only when fitting
    with pytest.raises(ConfigError, match="could not be fitted with its parameters .*check the step parameters"):
        bb.train(erp_windowset(n_subjects=3), pipeline=config, progress=False)


def test_a_pyriemann_metric_mapping_is_accepted_and_scored_by_the_compiled_path():
    config = load_pipeline_config("riemann-xdawn-ts")
    config["steps"][1]["parameters"]["metric"] = {"mean": "logeuclid", "map": "riemann"}
    model = bb.train(erp_windowset(n_subjects=3), pipeline=load_pipeline_config(config), progress=False)
    X = erp_windowset(n_subjects=1, seed=5).X[:20]
    assert model.estimator.steps[1][1].metric == {"mean": "logeuclid", "map": "riemann"} and model._fast is not None
    stock = model.estimator.predict_proba(model.preprocessor.transform(X))[:, 1]
    np.testing.assert_allclose(model.predict_proba(X), stock, rtol=0, atol=1e-9)
    config["steps"][1]["parameters"]["metric"] = {"centre": "riemann"}
    with pytest.raises(ConfigError, match=r"metric: expected a metric name like the default 'riemann' or a mapping "
                                          r"of mean and map to names, got \{'centre'"):
        load_pipeline_config(config)


@pytest.mark.parametrize(("pipeline", "step", "metric", "keys"), [
    # pyRiemann reads only its own keys: the distance of a TangentSpace and the map of an MDM changed nothing
    ("riemann-xdawn-ts", 1, {"mean": "riemann", "map": "riemann", "distance": "euclid"}, "mean and map"),
    ("riemann-mdm", 1, {"mean": "riemann", "distance": "riemann", "map": "euclid"}, "mean and distance"),
    ("riemann-mdm", 1, {"mean": "riemann", "map": "riemann"}, "mean and distance"),  # a KeyError only at fit
])
def test_a_metric_mapping_holds_exactly_the_keys_its_step_reads(pipeline, step, metric, keys):
    config = load_pipeline_config(pipeline)
    config["steps"][step]["parameters"]["metric"] = metric
    with pytest.raises(ConfigError, match=f"metric: expected a metric name like the default 'riemann' or a mapping "
                                          f"of {keys} to names"):
        load_pipeline_config(config)


def test_a_solver_without_shrinkage_is_a_config_error_at_fit():
    config = load_pipeline_config("lda-haufe")
    config["steps"][1]["parameters"]["solver"] = "svd"  # sklearn refuses shrinkage with it only in fit
    with pytest.raises(ConfigError, match=r"could not be fitted .*NotImplementedError: shrinkage not supported"):
        bb.train(erp_windowset(n_subjects=3), pipeline=config, progress=False)


def test_a_diverging_cnn_is_a_config_error_naming_the_learning_rate():
    from bci_brake.pipelines.cnn import CNNClassifier

    rng = np.random.default_rng(0)
    X = rng.standard_normal((64, 8, 30)).astype(np.float32) * 1e-5
    clf = CNNClassifier("EEGNet", {"F1": 4, "D": 2, "kernel_length": 9, "depthwise_kernel_length": 4,
                                   "pool1_kernel_size": 2, "pool2_kernel_size": 2}, sfreq=50.0,
                        max_epochs=2, patience=2, batch_size=16, lr=1e15)
    with pytest.raises(ConfigError, match=r"EEGNet: expected a finite validation loss at some epoch, got nan after 2 "
                                          r"epoch\(s\); is lr 1e\+15 too high\?"):
        clf.fit(X, np.tile([0, 1], 32), times=np.arange(64) * 2.0)


def test_sklearn_parameter_values_are_checked_before_fitting():
    config = _base()
    config["steps"][2]["parameters"]["class_weight"] = "heavy"
    with pytest.raises(ConfigError, match="step LogisticRegression: The 'class_weight' parameter"):
        build_estimator(load_pipeline_config(config), model_sfreq=100.0)


def test_yaml_syntax_and_shape_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nsteps: [\n  - name: MDM\n")
    with pytest.raises(ConfigError, match="bad.yaml: expected valid YAML, got a syntax error at line"):
        load_pipeline_config(str(bad))
    bad.write_text("- just\n- a list\n")
    with pytest.raises(ConfigError, match="expected a mapping of pipeline settings, got list"):
        load_pipeline_config(str(bad))


@pytest.mark.parametrize(("pipeline", "step", "key"), [
    ("lda-haufe", 1, "shrinkage"), ("lda-haufe", 1, "n_components"), ("eegnet", 0, "F2")])
def test_a_yaml_boolean_for_a_step_setting_without_a_typed_default_is_refused(pipeline, step, key):
    # yes reads as True, which sklearn's LDA took as shrinkage 1.0 (a diagonal covariance), not 'auto'
    config = copy.deepcopy(load_pipeline_config(pipeline))
    config["steps"][step]["parameters"][key] = True
    with pytest.raises(ConfigError, match=f"{key}: expected a number, a name or a list, got True \\(YAML reads yes"):
        load_pipeline_config(config)


def test_a_number_yaml_reads_as_text_is_refused_with_how_to_write_it(tmp_path):
    # PyYAML reads lr: 1e-3 as the text '1e-3', refused as no float without saying why
    path = tmp_path / "lr.yaml"
    path.write_text("name: lr\nsteps: [EEGNet]\ntraining: {lr: 1e-3}\n")
    hint = r" \(YAML reads a number with an exponent only with digits, a dot and a signed exponent, such as 1\.0e-3\)$"
    with pytest.raises(ConfigError, match=r"lr: expected float like the default 0\.001, got '1e-3'" + hint):
        load_pipeline_config(str(path))
    path.write_text("name: lr\nsteps: [EEGNet]\ntraining: {max_epochs: 1.0e2}\n")  # 1.0e+2 would be a float
    with pytest.raises(ConfigError, match=r"max_epochs: expected int like the default 30, got '1\.0e2' \(YAML reads "
                                          r"a number with an exponent as text or as a float: write the integer in "
                                          r"digits\)$"):
        load_pipeline_config(str(path))
    lr = load_pipeline_config({"name": "lr", "steps": ["EEGNet"], "training": {"lr": 1.0e-3}})["training"]["lr"]
    assert lr == 1e-3
    path.write_text("name: lr\nsteps: [EEGNet]\nthreshold: {method: far, far_per_min: 5e-1}\n")
    with pytest.raises(ConfigError, match=r"far_per_min: expected a positive finite number, got '5e-1'" + hint):
        load_pipeline_config(str(path))
    for text in ("fast", "'15'", "'1.0e-3'"):  # other text, a number quoted: no hint
        path.write_text(f"name: lr\nsteps: [EEGNet]\ntraining: {{lr: {text}}}\n")
        with pytest.raises(ConfigError, match=r"lr: expected float like the default 0\.001, got '(fast|15|1\.0e-3)'$"):
            load_pipeline_config(str(path))


@pytest.mark.parametrize(("text", "message"), [
    ("calibration: no\n", r"calibration: expected one of none, sigmoid, got False \(YAML reads yes, no, on and off "
                           r"as booleans\)$"),
    ("recentering: off\n", r"recentering: expected one of none, unsupervised, got False \(YAML reads yes"),
    ("calibration: sigmod\n", r"calibration: expected one of none, sigmoid, got 'sigmod'$"),
])
def test_a_yaml_boolean_for_a_named_choice_says_how_yaml_read_it(tmp_path, text, message):
    path = tmp_path / "choice.yaml"
    path.write_text("name: choice\nsteps: [XdawnCovariances, TangentSpace, LogisticRegression]\n" + text)
    with pytest.raises(ConfigError, match=message):
        load_pipeline_config(str(path))


def test_a_pipeline_file_that_is_not_utf8_is_a_config_error(tmp_path):
    # a file saved in Latin-1 raised UnicodeDecodeError, a traceback in the CLI
    latin = tmp_path / "latin.yaml"
    latin.write_bytes("name: latin\ndescription: Blänkertz\nsteps: [IntervalMeans, LinearDiscriminantAnalysis]\n"
                      .encode("latin-1"))
    with pytest.raises(ConfigError, match="latin.yaml: expected a UTF-8 text file, got byte 0xe4 at position 27"):
        load_pipeline_config(str(latin))


def test_a_key_given_twice_in_a_yaml_mapping_is_refused(tmp_path):
    # PyYAML's safe loader keeps the last value: the first preprocessing and the LDA's shrinkage were dropped
    dup = tmp_path / "dup.yaml"
    dup.write_text("name: dup\npreprocessing: {l_freq: 1.0}\nsteps:\n  - name: IntervalMeans\n"
                   "  - name: LinearDiscriminantAnalysis\n    parameters: {solver: lsqr, shrinkage: auto}\n"
                   "    parameters: {priors: [0.5, 0.5]}\n")
    with pytest.raises(ConfigError, match="dup.yaml: expected valid YAML, .* at line 7, column 5: found duplicate "
                                          "key 'parameters'"):
        load_pipeline_config(str(dup))
    dup.write_text("name: dup\nlda: &lda {solver: lsqr, shrinkage: auto}\nsteps:\n  - name: IntervalMeans\n"
                   "  - name: LinearDiscriminantAnalysis\n    parameters: {<<: *lda, shrinkage: 0.1}\n")
    with pytest.raises(ConfigError, match=r"unknown keys \['lda'\]"):  # a merge key may still be overridden
        load_pipeline_config(str(dup))
    # an anchored mapping that overrides what it merges, merged into a shallower mapping (read before it): its
    # entries then held both values of solver, and the mapping was refused as giving solver twice
    dup.write_text("name: dup\nbase:\n  lda: &lda {<<: {solver: svd}, solver: lsqr}\nother: {<<: *lda}\nsteps:\n"
                   "  - name: IntervalMeans\n  - name: LinearDiscriminantAnalysis\n")
    with pytest.raises(ConfigError, match=r"unknown keys \['base', 'other'\]"):
        load_pipeline_config(str(dup))


@pytest.mark.parametrize(("text", "message"), [
    ("on: 1\nfoo: 2\n", r"unknown keys \[True, 'foo'\]"),
    ("threshold: {method: far, 1: 2, foo: 3}\n", r"threshold: unknown keys \[1, 'foo'\]"),
    ("inner_cv: {n_splits: 3, null: 1, foo: 2}\n", r"inner_cv: unknown keys \[None, 'foo'\]"),
    ("preprocessing: {2: 3, foo: 1}\n", r"preprocessing: unknown parameters \[2, 'foo'\]"),
])
def test_unknown_keys_of_other_types_than_text_are_named(tmp_path, text, message):
    # YAML reads on, yes and numbers as keys of their own types: sorting them beside text keys raised TypeError
    path = tmp_path / "keys.yaml"
    path.write_text("name: keys\nsteps: [IntervalMeans, LinearDiscriminantAnalysis]\n" + text)
    with pytest.raises(ConfigError, match=message):
        load_pipeline_config(str(path))


def test_unknown_step_keys_of_other_types_than_text_are_named(tmp_path):
    step = tmp_path / "step.yaml"
    step.write_text("name: keys\nsteps:\n  - {name: IntervalMeans, 1: 2, foo: 3}\n  - LinearDiscriminantAnalysis\n")
    with pytest.raises(ConfigError, match=r"step 1: unknown keys \[1, 'foo'\]"):
        load_pipeline_config(str(step))


def test_cnn_and_recentering_constraints():
    cnn = copy.deepcopy(load_pipeline_config("eegnet"))
    cnn["calibration"] = "sigmoid"
    with pytest.raises(ConfigError, match="calibration: expected 'none' for CNN pipelines"):
        load_pipeline_config(cnn)
    cnn = copy.deepcopy(load_pipeline_config("eegnet"))
    cnn["steps"][0]["parameters"]["F1"] = 8.5
    with pytest.raises(ConfigError, match="F1: expected int"):
        load_pipeline_config(cnn)
    lda = copy.deepcopy(load_pipeline_config("lda-haufe"))
    lda["recentering"] = "unsupervised"
    with pytest.raises(ConfigError, match="recentering: expected 'none' for a pipeline without a covariance or CNN step"):
        load_pipeline_config(lda)


# -- custom estimators follow sklearn's rules --------------------------------------------------------------------
class _DiagExp(TransformerMixin, BaseEstimator):
    """2-D features → diagonal SPD matrices (lets check_estimator's 2-D data reach an SPD classifier)."""

    def fit(self, X, y=None):
        return self

    def transform(self, X):
        X = np.clip(np.asarray(X, dtype=float), -30, 30)
        return np.stack([np.diag(np.exp(row)) for row in X])


def _custom_estimators():
    from pyriemann.classification import MDM
    from sklearn.linear_model import LogisticRegression

    from bci_brake.pipelines.calibration import PlattCalibratedClassifier
    from bci_brake.pipelines.lda import IntervalMeans
    from bci_brake.pipelines.riemann import RecenteredClassifier

    return [IntervalMeans(n_intervals=1), PlattCalibratedClassifier(LogisticRegression(), n_splits=2),
            RecenteredClassifier(_DiagExp(), MDM())]


@pytest.mark.parametrize("estimator", _custom_estimators(), ids=lambda e: type(e).__name__)
def test_custom_estimators_pass_check_estimator(estimator):
    from sklearn.utils.estimator_checks import check_estimator

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = check_estimator(estimator, on_fail=None)
    failed = [(r["check_name"], str(r["exception"])[:200]) for r in results if r["status"] == "failed"]
    assert results and not failed


class _RecordsTimes(BaseEstimator):
    """Logistic regression that records the scored instants it is fitted on and the rows it scores (class
    attributes: clones share them)."""

    fitted: list = []
    scored: list = []

    def fit(self, X, y, times=None):
        from sklearn.linear_model import LogisticRegression

        type(self).fitted.append(np.asarray(times))
        self.lr_ = LogisticRegression().fit(X, y)
        self.classes_ = self.lr_.classes_
        return self

    def predict_proba(self, X):
        type(self).scored.append(np.asarray(X))
        return self.lr_.predict_proba(X)


def test_platt_time_blocks_keep_a_gap_between_training_and_held_out_windows():
    from bci_brake.pipelines.calibration import PlattCalibratedClassifier

    rng = np.random.default_rng(0)
    t = np.arange(400) * 0.05  # one subject, windows 50 ms apart
    y = (np.arange(400) // 10) % 4 == 0
    X = rng.normal(size=(400, 3)) + y[:, None]
    _RecordsTimes.fitted, _RecordsTimes.scored = [], []
    PlattCalibratedClassifier(_RecordsTimes(), n_splits=4, gap_s=1.0).fit(X, y, times=t)
    assert len(_RecordsTimes.fitted) == 5 and _RecordsTimes.fitted[-1].size == 400  # 4 folds, then all data
    for t_train, X_test in zip(_RecordsTimes.fitted[:-1], _RecordsTimes.scored):
        t_test = t[[np.flatnonzero((X == row).all(axis=1))[0] for row in X_test]]
        assert np.min(np.abs(t_train[:, None] - t_test[None, :])) >= 1.0 - 1e-9


def test_platt_folds_without_both_classes_are_a_data_error_not_a_parameter_error():
    from sklearn.linear_model import LogisticRegression

    from bci_brake.pipelines.calibration import PlattCalibratedClassifier
    from bci_brake.validation import TooFewTargetsError

    rng = np.random.default_rng(0)
    t = np.arange(200) * 0.05
    y = np.isin(np.arange(200), [100, 101])  # two targets 50 ms apart: every fold's gap takes the other
    X = rng.normal(size=(200, 3)) + y[:, None]
    with pytest.raises(TooFewTargetsError, match="more emergencies .or recordings. are needed") as err:
        PlattCalibratedClassifier(LogisticRegression(), n_splits=4, gap_s=1.0).fit(X, y, times=t)
    assert isinstance(err.value, ValueError)  # sklearn's convention for what fit cannot use


def test_a_training_fold_whose_calibration_lacks_targets_is_skipped(monkeypatch):
    import bci_brake.training.fit as fit
    from bci_brake.validation import TooFewTargetsError

    ws = erp_windowset(n_subjects=3)
    full = bb.train(ws, pipeline="lda-haufe", progress=False).card.metrics["inner_cv_fold_aucs"]
    real, calls = fit._fit, []

    def first_fold_lacks_targets(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise TooFewTargetsError("windows: expected both classes among the out-of-fold scores, got one")
        return real(*args, **kwargs)

    monkeypatch.setattr(fit, "_fit", first_fold_lacks_targets)
    skipped = bb.train(ws, pipeline="lda-haufe", progress=False).card.metrics["inner_cv_fold_aucs"]
    assert len(skipped) == len(full) - 1 and skipped == pytest.approx(full[1:])


def test_a_cnn_whose_early_stopping_split_leaves_no_target_to_train_on_is_a_data_error():
    from bci_brake.pipelines.cnn import CNNClassifier
    from bci_brake.validation import TooFewTargetsError

    ws = erp_windowset(n_subjects=1, n_targets=12, n_nontargets=60)
    order = np.argsort(ws.y, kind="stable")  # every target after every non-target: validation holds them all
    ws = bb.WindowSet(X=ws.X[order], y=ws.y[order], t=ws.t, subject=ws.subject, session=ws.session,
                      ch_names=ws.ch_names, sfreq=ws.sfreq, spec=ws.spec, simulated=True)
    X = bb.Preprocessor(sfreq=ws.sfreq, window_s=ws.spec.window_s, model_sfreq=50.0).fit().transform(ws.X)
    est = CNNClassifier(module_params={"F1": 4, "D": 2, "kernel_length": 12}, sfreq=50.0, max_epochs=1, device="cpu")
    with pytest.raises(TooFewTargetsError, match="expected both classes in the training part of the CNN's "
                                                  "early-stopping split, got one"):
        est.fit(X, ws.y, groups=ws.subject, times=ws.t)
    # the same data trains riemann-mdm, whose Platt folds skip such folds; the CNN said "check the step parameters"
    with pytest.raises(ValidationError, match="expected inner folds holding both classes") as raised:
        bb.train(ws, pipeline=quick_cnn_config("eegnet"), progress=False)
    assert not isinstance(raised.value, ConfigError)


def test_cnn_classifier_follows_the_parameter_rules():
    from bci_brake.pipelines.cnn import CNNClassifier

    est = CNNClassifier(architecture="EEGInceptionERP", module_params={"n_filters": 4}, max_epochs=2)
    twin = clone(est)
    assert twin.get_params() == est.get_params() and twin is not est
    with pytest.raises(ValueError, match="architecture: expected one of EEGNet, EEGInceptionERP"):
        CNNClassifier(architecture="ResNet").fit(np.zeros((8, 2, 32)), np.r_[np.zeros(4), np.ones(4)])


def _cnn_data(n_subjects: int = 3):
    """Preprocessed windows of a few synthetic subjects for short CNN fits: X (n, ch, t), y, groups, times."""
    ws = erp_windowset(n_subjects=n_subjects)
    X = bb.Preprocessor(sfreq=ws.sfreq, window_s=ws.spec.window_s, model_sfreq=50.0).fit().transform(ws.X)
    return X, np.asarray(ws.y), np.asarray(ws.subject).astype(str), np.asarray(ws.t, float)


def test_cnn_fit_is_braindecodes_eegclassifier_math(monkeypatch):
    """Same seed, batches, dropout draws and early-stopping rule as the skorch loop it replaces (EEGNet computed
    spatial filter first): the per-epoch training losses are equal and the weights agree to float32 rounding."""
    import torch
    from braindecode import EEGClassifier

    from bci_brake.pipelines.cnn import CNNClassifier
    from benchmarks.bench_cnn_training import _skorch_fit

    X, y, g, t = _cnn_data()
    est = CNNClassifier(module_params={"F1": 4, "D": 2, "kernel_length": 12}, sfreq=50.0, max_epochs=3,
                        patience=3, batch_size=32, lr=0.005, device="cpu", n_threads=1)
    seen = []
    fit = EEGClassifier.fit

    def spy(self, *args, **kwargs):
        out = fit(self, *args, **kwargs)
        seen.extend(h["train_loss"] for h in self.history)
        return out

    monkeypatch.setattr(EEGClassifier, "fit", spy)
    module, n_epochs, _ = _skorch_fit(est, X, y, g, t, n_threads=1)
    est.fit(X, y, groups=g, times=t)
    assert n_epochs == len(est.history_) == 3
    np.testing.assert_allclose([h["train_loss"] for h in est.history_], seen, rtol=1e-6)
    # bnorm_temporal's bias has a zero gradient (bnorm_1 removes any constant), so AdamW moves it by rounding
    # noise in either implementation, and bnorm_1's running mean follows it; the rest agrees to float32 rounding
    ref = module.state_dict()
    noise = {"bnorm_temporal.bias", "bnorm_1.running_mean"}
    for name, value in est.module_.state_dict().items():
        if name not in noise:
            torch.testing.assert_close(value, ref[name], rtol=1e-5, atol=1e-6)
    assert est.device_ == "cpu" and est.best_epoch_ in (1, 2, 3)


def test_cnn_training_threads_follow_the_policy_within_a_task_budget(monkeypatch):
    import torch

    from bci_brake import threads
    from bci_brake.pipelines import cnn

    before, asked = torch.get_num_threads(), []
    policy = cnn.torch_threads
    monkeypatch.setattr(cnn, "torch_threads", lambda n=None: asked.append(n) or policy(n))
    monkeypatch.setattr(cnn, "training_threads", lambda: 2)
    X, y, g, t = _cnn_data()
    params = {"module_params": {"F1": 4, "D": 2, "kernel_length": 12}, "sfreq": 50.0, "max_epochs": 1,
              "batch_size": 64, "device": "cpu"}
    with threads.task_threads(1):  # a parallel fold's budget
        cnn.CNNClassifier(**params).fit(X, y, groups=g, times=t)
    assert asked[0] == 1
    asked.clear()
    with threads.torch_threads(2):
        cnn.CNNClassifier(**params).fit(X, y, groups=g, times=t)
    assert asked[0] == 2
    asked.clear()
    cnn.CNNClassifier(**params, n_threads=1).fit(X, y, groups=g, times=t)
    assert asked[0] == 1 and torch.get_num_threads() == before  # every setting restored


def test_cnn_early_stopping_keeps_the_best_epoch(monkeypatch):
    from bci_brake.pipelines.cnn import CNNClassifier

    losses = iter([0.9, 0.5, 0.49999, 0.6, 0.7, 0.1])  # 0.49999 is within skorch's 1e-4 relative threshold
    monkeypatch.setattr(CNNClassifier, "_valid_loss", lambda self, *a: next(losses))
    X, y, g, t = _cnn_data()
    est = CNNClassifier(module_params={"F1": 4, "D": 2, "kernel_length": 12}, sfreq=50.0, max_epochs=6,
                        patience=3, batch_size=64, device="cpu").fit(X, y, groups=g, times=t)
    assert [h["epoch"] for h in est.history_] == [1, 2, 3, 4, 5] and est.best_epoch_ == 2


def test_cnn_device_choice_and_errors(tmp_path):
    import torch

    from bci_brake.pipelines.cnn import CNNClassifier, resolve_device, with_device, with_resolved_device

    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    for bad in ("gpu", "cpu:1", "cuda:x", "cuda:²"):  # "²" is a digit to str.isdigit, not to int()
        with pytest.raises(ConfigError, match="device: expected one of auto, cpu, cuda"):
            resolve_device(bad)
    assert with_device(load_pipeline_config("lda-haufe"), "cpu") == load_pipeline_config("lda-haufe")
    assert with_device(load_pipeline_config("eegnet"), "CPU")["training"]["device"] == "cpu"
    assert load_pipeline_config(with_device(load_pipeline_config("eegnet"), "cpu"))["training"]["device"] == "cpu"
    # evaluation's cache key names the device a CNN trains on, so "auto" folds are those of that device
    here = "cuda" if torch.cuda.is_available() else "cpu"
    assert "device" not in load_pipeline_config("eegnet")["training"]  # CNNClassifier's "auto"
    assert with_resolved_device(load_pipeline_config("eegnet")) == with_device(load_pipeline_config("eegnet"), here)
    assert with_resolved_device(load_pipeline_config("lda-haufe")) == load_pipeline_config("lda-haufe")
    if torch.cuda.is_available():
        return
    with pytest.raises(ConfigError, match="device: expected auto or cpu on this machine, got 'cuda'"):
        resolve_device("cuda")
    X, y, g, t = _cnn_data()
    with pytest.raises(ConfigError, match="sees no CUDA device"):
        CNNClassifier(sfreq=50.0, max_epochs=1, device="cuda").fit(X, y, groups=g, times=t)


@pytest.mark.parametrize("argv", [["train", "DATA", "--pipeline", "eegnet", "--out", "OUT", "--device", "tpu"],
                                  ["train", "DATA", "--pipeline", "lda-haufe", "--out", "OUT", "--device", "cpu"],
                                  ["evaluate", "DATA", "--pipelines", "eegnet", "--out", "OUT", "--device", "tpu"]])
def test_cli_device_mistakes_are_one_line(argv, tmp_path, capsys):
    from bci_brake.cli import main

    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / a) if a in ("DATA", "OUT") else a for a in argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")
    assert ("device: expected one of auto, cpu, cuda" in err[0] if "tpu" in argv
            else "--device: expected only with a CNN pipeline (eegnet, eegnet-ea, eeginception)" in err[0])


def test_cnn_weights_load_on_the_cpu_and_score_the_same():
    import torch

    from bci_brake.pipelines.cnn import DEVICE_ATOL, CNNClassifier

    X, y, g, t = _cnn_data()
    est = CNNClassifier(module_params={"F1": 4, "D": 2, "kernel_length": 12}, sfreq=50.0, max_epochs=2,
                        batch_size=64, device="auto").fit(X, y, groups=g, times=t)
    state, meta = est.fitted_state()
    assert meta["device"] == est.device_ and all(v.device.type == "cpu" for v in state.values())
    loaded = CNNClassifier.from_fitted(est.get_params(), meta, state)
    assert loaded.device_ == "cpu" and loaded.get_params()["device"] == "cpu"
    p = loaded.predict_proba(X)
    assert p.shape == (len(X), 2)
    np.testing.assert_allclose(p, est.predict_proba(X), atol=DEVICE_ATOL if est.device_ != "cpu" else 1e-6)
    if torch.cuda.is_available():  # the GPU path of the same weights, within the documented tolerance
        on_gpu = CNNClassifier.from_fitted(est.get_params(), meta, state, device="cuda")
        np.testing.assert_allclose(on_gpu.predict_proba(X), p, atol=DEVICE_ATOL)
    else:
        with pytest.raises(ConfigError, match="sees no CUDA device"):
            CNNClassifier.from_fitted(est.get_params(), meta, state, device="cuda")


def test_interval_means_are_the_interval_averages():
    from bci_brake.pipelines.lda import IntervalMeans

    X = np.arange(2 * 3 * 10, dtype=float).reshape(2, 3, 10)
    F = IntervalMeans(n_intervals=4).fit(X).transform(X)  # intervals of 3, 3, 2, 2 samples
    expected = np.stack([X[..., :3].mean(-1), X[..., 3:6].mean(-1), X[..., 6:8].mean(-1), X[..., 8:].mean(-1)], -1)
    np.testing.assert_allclose(F, expected.reshape(2, -1))
    with pytest.raises(ValueError, match="n_intervals: expected at most 10"):
        IntervalMeans(n_intervals=11).fit(X)


# -- batched Xdawn covariances equal pyRiemann's -----------------------------------------------------------------
def test_batched_covariances_equal_pyriemann_and_convert_back(cohort):
    from pyriemann.estimation import XdawnCovariances
    from sklearn.covariance import oas

    from bci_brake.pipelines.riemann import BatchedXdawnCovariances, as_pyriemann, oas_covariances

    rng = np.random.default_rng(1)
    X = rng.normal(size=(5, 6, 40))
    np.testing.assert_allclose(oas_covariances(X), np.stack([oas(x.T)[0] for x in X]), rtol=1e-12, atol=1e-15)

    train, _ = cohort
    Xp = bb.Preprocessor(sfreq=train.sfreq, window_s=train.spec.window_s).fit().transform(train.X[:200])
    Xp = Xp[:, 1:]  # all but one of the average-referenced channels: full rank
    y = train.y[:200]
    ours = BatchedXdawnCovariances(nfilter=4, estimator="oas", xdawn_estimator="oas").fit(Xp, y)
    stock = XdawnCovariances(nfilter=4, estimator="oas", xdawn_estimator="oas").fit(Xp, y)
    np.testing.assert_allclose(ours.transform(Xp), stock.transform(Xp), rtol=1e-10, atol=1e-30)
    converted = as_pyriemann(ours)
    assert type(converted) is XdawnCovariances
    np.testing.assert_array_equal(converted.transform(Xp), stock.transform(Xp))


@pytest.mark.parametrize("xdawn_estimator", ["scm", "oas"])
def test_xdawn_is_solved_where_average_referenced_data_live(cohort, xdawn_estimator):
    from pyriemann.estimation import XdawnCovariances

    from bci_brake.pipelines.riemann import BatchedXdawnCovariances, signal_subspace

    train, _ = cohort
    Xp = bb.Preprocessor(sfreq=train.sfreq, window_s=train.spec.window_s).fit().transform(train.X[:200])
    y = train.y[:200]
    n = Xp.shape[1]
    assert signal_subspace(Xp).shape == (n, n - 1)  # the common average reference removes one direction
    assert signal_subspace(Xp[:, 1:]) is None
    if xdawn_estimator == "scm":  # stock pyRiemann cannot solve the singular problem at all
        with pytest.raises(np.linalg.LinAlgError):
            XdawnCovariances(nfilter=4, xdawn_estimator="scm").fit(Xp, y)
    ours = BatchedXdawnCovariances(nfilter=4, estimator="oas", xdawn_estimator=xdawn_estimator).fit(Xp, y)
    filters = ours.Xd_.filters_
    assert filters.shape == (8, n)
    # no filter passes only the reference's null direction (the constant vector across channels)
    np.testing.assert_allclose(filters.sum(axis=1), 0.0, atol=1e-10 * np.abs(filters).max())
    if xdawn_estimator == "scm":  # basis-free: the same filtered prototypes as Xdawn on n - 1 channels, up to sign
        reduced = BatchedXdawnCovariances(nfilter=4, estimator="oas", xdawn_estimator="scm").fit(Xp[:, 1:], y)
        for a, b in zip(ours.P_, reduced.P_):
            assert abs(np.corrcoef(a, b)[0, 1]) > 0.999
    C = ours.transform(Xp)
    assert np.all(np.linalg.eigvalsh(C) > 0)


# -- each pipeline separates a held-out subject ------------------------------------------------------------------
@pytest.mark.parametrize(
    "name",
    ["riemann-xdawn-ts", "riemann-mdm", "lda-haufe",
     pytest.param("eegnet", marks=pytest.mark.slow), pytest.param("eeginception", marks=pytest.mark.slow)],
)
def test_each_pipeline_separates_a_held_out_subject(cohort, name):
    train, test = cohort
    model = bb.train(train, pipeline=_quick(name), progress=False)
    p = model.predict_proba(test.X)
    assert p.shape == (len(test),) and np.all((p >= 0) & (p <= 1))
    assert roc_auc_score(test.y, p) > 0.7
    assert model.card.metrics["inner_cv_auc_mean"] > 0.55


def test_unsupervised_recentering_needs_and_uses_the_scored_subjects_data(cohort):
    train, test = cohort
    config = _base()
    config["recentering"] = "unsupervised"
    model = bb.train(train, pipeline=config, progress=False)
    assert model.needs_reference
    assert model.card.recentering["method"] == "unsupervised"
    assert "unlabelled windows of the scored subject" in model.card.recentering["scoring_needs"]
    with pytest.raises(ModelError, match="call set_reference"):
        model.predict_proba(test.X[:5])
    model.set_reference(test.X)  # unlabelled: labels are never passed
    assert not model.needs_reference
    assert roc_auc_score(test.y, model.predict_proba(test.X)) > 0.7
    plain = bb.train(train, pipeline="riemann-xdawn-ts", progress=False)
    with pytest.raises(ModelError, match="expected a re-centred model"):
        plain.set_reference(test.X)


def test_recentred_fits_and_references_use_no_deprecated_pyriemann_function():
    """Before, the subject means came from pyriemann.utils.mean.mean_covariance and the re-centring from
    pyriemann.utils.base, both deprecated in pyRiemann 0.12 (removed in 0.13 and 0.14), whose warnings this suite
    ignores."""
    import warnings

    from pyriemann.estimation import Covariances
    from pyriemann.tangentspace import TangentSpace
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import Pipeline

    from bci_brake.pipelines.riemann import RecenteredClassifier

    rng = np.random.default_rng(0)
    X, y, groups = rng.normal(size=(40, 4, 50)), np.tile([0, 1], 20), np.repeat(["01", "02"], 20)
    clf = RecenteredClassifier(Pipeline([("cov", Covariances())]),
                               Pipeline([("ts", TangentSpace()), ("lr", LogisticRegression())]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clf.fit(X, y, groups=groups).set_reference(X[:10])
        clf.predict_proba(X[:5])
    assert [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)] == []


def test_recentering_maps_each_subjects_mean_to_identity():
    from pyriemann.geometry.mean import gmean

    from bci_brake.pipelines.riemann import recenter

    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 4))
    B = A + 0.3 * rng.normal(size=(30, 4, 4))
    C = B @ np.swapaxes(B, 1, 2) + np.eye(4)
    centred = recenter(C, gmean(C, metric="riemann"))
    np.testing.assert_allclose(gmean(centred, metric="riemann"), np.eye(4), atol=1e-6)


# -- inner splits ------------------------------------------------------------------------------------------------
def test_inner_splits_by_subject_or_by_time_with_a_gap():
    from bci_brake.pipelines.splits import holdout_split, inner_splits

    groups = np.repeat(["a", "b", "c", "d"], 50)
    for train, test in inner_splits(groups, n_splits=5):
        assert not set(groups[train]) & set(groups[test])
    assert len(inner_splits(groups, n_splits=5)) == 4  # at most one fold per subject

    groups = np.repeat(["a", "b"], 100)
    times = np.tile(np.arange(100) * 0.25, 2)  # windows 0.25 s apart overlap their 1 s neighbours
    splits = inner_splits(groups, times, n_splits=4, gap_s=1.0)
    assert len(splits) == 4
    for train, test in splits:
        assert set(groups[test]) == {"a", "b"}
        for g in "ab":
            tr, te = times[train][groups[train] == g], times[test][groups[test] == g]
            assert np.min(np.abs(tr[:, None] - te[None, :])) >= 1.0
    covered = np.sort(np.concatenate([te for _, te in splits]))
    np.testing.assert_array_equal(covered, np.arange(200))

    train, valid = holdout_split(groups, times, valid_fraction=0.2, gap_s=1.0)
    assert valid.size == 40 and times[valid].min() == pytest.approx(20.0)
    assert times[train].max() <= 20.0 - 1.0
    train, valid = holdout_split(np.repeat(list("abcde"), 10), valid_fraction=0.2, random_state=0)
    assert valid.size == 10 and train.size == 40
    train, valid = holdout_split(np.repeat(list("abc"), 10), valid_fraction=0.9)  # all three, before
    assert valid.size == 20 and train.size == 10


# -- calibration -------------------------------------------------------------------------------------------------
def test_platt_fit_recovers_a_known_sigmoid_under_balanced_priors():
    from scipy.special import expit

    from bci_brake.pipelines.calibration import fit_sigmoid

    rng = np.random.default_rng(0)
    s = rng.normal(size=20000)
    y = (rng.uniform(size=s.size) < expit(2.0 * s - 1.0)).astype(int)
    a, b = fit_sigmoid(s, y)
    # equal class weights move the intercept by the log prior odds of the sample
    assert a == pytest.approx(2.0, abs=0.1)
    assert b == pytest.approx(-1.0 - np.log(y.mean() / (1 - y.mean())), abs=0.1)
    a_sep, _ = fit_sigmoid(np.r_[-np.ones(20), np.ones(20)], np.r_[np.zeros(20), np.ones(20)])
    assert np.isfinite(a_sep) and 0 < a_sep < 20  # smoothed targets keep separable scores finite
    a_rev, _ = fit_sigmoid(s, 1 - y)  # scores ranking the classes backwards are not flipped
    assert a_rev == pytest.approx(1e-3)


def test_inner_splits_of_an_estimator_keep_the_raw_window_length_apart():
    mdm = build_estimator(load_pipeline_config("riemann-mdm"), 50.0, gap_s=1.6)
    assert mdm.gap_s == 1.6  # Platt calibration's time blocks
    cnn = build_estimator(load_pipeline_config("eegnet"), 50.0, gap_s=1.6)
    assert cnn.valid_gap_s == 1.6  # the validation split of early stopping
    assert build_estimator(load_pipeline_config("eegnet"), 50.0).valid_gap_s == 1.0
