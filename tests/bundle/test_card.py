"""ModelCard: card.json keys and values as training writes them, round trips, older cards, clear errors."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil

import numpy as np
import pytest

import bci_brake as bb
from bci_brake.bundle import CARD, ModelCard, input_ch_names, read_card
from bci_brake.bundle.card import REQUIRED_KEYS
from bci_brake.validation import ModelError, ValidationError
from tests.helpers import erp_windowset

#: The keys of an EEG scikit-learn model's card.json, in file order, as bb.train wrote them before the card was
#: typed (models with aux channels add ``aux_preprocessing`` after ``preprocessing``; CNNs add ``cnn`` last).
TRAINED_KEYS = ["format", "name", "version", "created", "pipeline", "ch_names", "aux_ch_names", "signals", "sfreq",
                "model_sfreq", "window_s", "context_s", "n_times", "window_spec", "preprocessing", "threshold",
                "threshold_method", "threshold_rule", "classes", "probability", "driver_calibration",
                "driver_calibration_missing", "subjects", "n_windows", "data_fingerprint", "metrics", "recentering",
                "calibration", "training", "libraries", "simulated", "files"]
#: Keys a card of an earlier version of the trainer may lack, with the value they then take.
OLDER_DEFAULTS = {"format": 1, "aux_ch_names": [], "signals": "eeg", "driver_calibration": None,
                  "driver_calibration_missing": None}


@pytest.fixture(scope="module")
def model():
    return bb.train(erp_windowset(n_subjects=3), pipeline="lda-haufe", progress=False)


@pytest.fixture
def saved(model, tmp_path):
    return model.save(tmp_path / "lda")


def _card(path) -> dict:
    return json.loads((path / CARD).read_text())


def test_trained_card_has_the_keys_and_values_training_wrote(model, saved):
    d = _card(saved)
    assert list(d) == TRAINED_KEYS
    assert (d["format"], d["version"], d["aux_ch_names"], d["signals"]) == (1, 1, [], "eeg")
    assert d["window_s"] == d["window_spec"]["window_s"] == 0.6 and d["context_s"] == d["window_spec"]["context_s"]
    assert d["sfreq"] == 200.0 and d["model_sfreq"] == 100.0 and d["n_times"] == 200
    assert d["threshold_method"] == d["threshold_rule"]["method"] == "far" and d["calibration"] == "none"
    assert d["driver_calibration"] is None
    assert d["driver_calibration_missing"] == "trained without continuous recordings"
    assert set(d["classes"]) == {"0", "1"} and d["probability"].startswith("posterior of class 1")
    assert d["recentering"] == {"method": "none", "scoring_needs": "none"}
    assert set(d["training"]) == {"random_state", "duration_s"} and d["simulated"] is True
    assert list(d["files"]) == ["model.skops"]
    assert model.card.files == d["files"]  # save gives the bundle the card it wrote
    assert [f.name for f in dataclasses.fields(ModelCard)] == [*TRAINED_KEYS[:15], "aux_preprocessing",
                                                                *TRAINED_KEYS[15:], "cnn"]


def test_round_trip_gives_the_stored_json_byte_for_byte(saved):
    text = (saved / CARD).read_text()
    card = ModelCard.from_dict(json.loads(text))
    assert card == read_card(saved)
    assert card.to_dict() == json.loads(text)
    assert json.dumps(card.to_dict(), indent=2) + "\n" == text
    assert "aux_preprocessing" not in card.to_dict() and "cnn" not in card.to_dict()


def test_card_of_an_older_version_loads_with_the_defaults(model, saved):
    d = _card(saved)
    for key in OLDER_DEFAULTS:
        del d[key]
    (saved / CARD).write_text(json.dumps(d))
    card = read_card(saved)
    assert {k: getattr(card, k) for k in OLDER_DEFAULTS} == OLDER_DEFAULTS
    assert card.input_ch_names == model.ch_names and card.recentering_method == "none"
    X = erp_windowset(n_subjects=1).X[:20]
    np.testing.assert_array_equal(bb.load_model(saved).predict_proba(X), model.predict_proba(X))
    # a card holding only the required keys: every other field takes its default
    minimal = ModelCard.from_dict({k: _card(saved)[k] for k in REQUIRED_KEYS})
    assert minimal.subjects == [] and minimal.metrics == {} and minimal.summary()["inner_cv_auc"] is None


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("ch_names"), "card: expected keys name, version, pipeline, ch_names, .*, got a card without "
                                  "ch_names"),
    (lambda d: [d.pop(k) for k in ("threshold", "files")], "got a card without threshold, files"),
    (lambda d: d.update(sfreq="200"), "card: expected sfreq as a number, got str '200'"),
    (lambda d: d.update(format=99, later_key=1), "card: expected format 1, got 99"),
    (lambda d: d.update(format=0), "card: expected format 1, got 0"),
    (lambda d: d.update(format="1"), "card: expected format 1, got '1'"),
    (lambda d: d.update(format=True), "card: expected format as an integer, got bool True"),
    (lambda d: d.update(version=True), "card: expected version as an integer, got bool True"),
    (lambda d: d.update(version=0), "card: expected version as a positive integer, got 0"),
    (lambda d: d.update(name="../up"), "card: expected name as a model name .*, got '../up'"),
    (lambda d: d.update(ch_names=["Fz", 3]), "card: expected ch_names as a list of strings"),
    (lambda d: d.update(files=["model.skops"]), "card: expected files as an object of strings, got list"),
    (lambda d: d.update(n_windows={"0": "many"}), "card: expected n_windows as an object of integers"),
    (lambda d: d.update(created=5), "card: expected created as a string, got int 5"),
    (lambda d: d.update(simulated="yes"), "card: expected simulated as true or false, got str 'yes'"),
    (lambda d: d.update(pipeline={"steps": []}), "card: expected pipeline as a configuration with a name"),
    (lambda d: d.update(window_s=0.5), "card: expected window_s equal to window_spec's 0.6, got 0.5"),
    (lambda d: d["window_spec"].pop("context_s"), "card: expected window_spec.context_s as a number, got NoneType"),
    (lambda d: d.update(quality_rule={}), "card: expected keys among format, name, .*, got unknown quality_rule"),
    (lambda d: d.update(n_times=300), r"card: expected n_times 200 \(\(context_s \+ window_s\) × sfreq\), got 300"),
    (lambda d: d.update(sfreq=0.0), "card: expected sfreq as a positive rate in Hz, got 0.0"),
    (lambda d: d.update(sfreq=10**400), "card: expected sfreq as a number within float range, got int 1000"),
    (lambda d: [d.update(window_s=np.nan), d["window_spec"].update(window_s=np.nan)],
     "card: expected window_spec.window_s as a positive finite number of seconds, got nan"),
    (lambda d: [d.pop("window_s"), d["window_spec"].update(window_s=0.0)],
     "card: expected window_spec.window_s as a positive finite number of seconds, got 0.0"),
    (lambda d: [d.pop("context_s"), d["window_spec"].update(context_s=np.inf)],
     "card: expected window_spec.context_s as a non-negative finite number of seconds, got inf"),
    (lambda d: [d.pop("context_s"), d["window_spec"].update(context_s=-0.1)],
     "card: expected window_spec.context_s as a non-negative finite number of seconds, got -0.1"),
    (lambda d: [d.update(context_s=1e308), d["window_spec"].update(context_s=1e308)],
     r"card: expected n_times \(\(context_s \+ window_s\) × sfreq\) as a finite number of samples, got inf"),
    (lambda d: d.update(threshold=7.0), r"card: expected threshold as a probability in \[0, 1\], got 7.0"),
    (lambda d: d.update(threshold=float("nan")), r"card: expected threshold as a probability in \[0, 1\], got nan"),
    (lambda d: d.update(ch_names=["Cz", *d["ch_names"][1:], "Cz"]), "card: expected distinct channel names, got Cz"),
    (lambda d: d.update(driver_calibration={"center": 0.0}), "card: driver_calibration: expected keys .*, got one "
                                                             "without"),
    (lambda d: d["threshold_rule"].update(step_s="x"), "card: threshold_rule: step_s: expected a positive "
                                                       "finite number, "
                                                       "got 'x'"),
    (lambda d: d["threshold_rule"].update(step_s=0.0), "card: threshold_rule: step_s: expected a positive "
                                                       "finite number"),
    # a card is JSON: no hint on how YAML reads an exponent
    (lambda d: d["threshold_rule"].update(far_per_min="1e-3"), "card: threshold_rule: far_per_min: expected a "
                                                               "positive finite number, got '1e-3'$"),
    (lambda d: d["metrics"].update(inner_cv_auc_mean="high"), "card: expected metrics.inner_cv_auc_mean as a "
                                                              "number, got str 'high'"),
    (lambda d: d["threshold_rule"].update(k_consecutive=0), "card: threshold_rule: k_consecutive: expected a "
                                                            "positive integer, got 0"),
    (lambda d: d["threshold_rule"].update(evidence_s=1.0, cusum_ref=0.2), "card: threshold_rule: evidence_s and "
                                                                          "cusum_ref: expected at most one"),
    # unknown keys were ignored: a misspelt refractory_s detected with the default 2 s
    (lambda d: d["threshold_rule"].update(refractory=10.0), r"card: threshold_rule: unknown keys \['refractory'\] for "
                                                            r"method 'far'; expected \["),
    (lambda d: d.update(threshold_rule={"method": "fixed", "value": 0.5, "k_consecutive": 3}),
     r"card: threshold_rule: unknown keys \['k_consecutive'\] for method 'fixed'; expected \['method', 'value'\]$"),
    # the detector keys of another method were read first: refused for their value, not as unknown keys
    (lambda d: d.update(threshold_rule={"method": "youden", "k_consecutive": 0}),
     r"card: threshold_rule: unknown keys \['k_consecutive'\] for method 'youden'; expected \['method'\]$"),
    (lambda d: d["threshold_rule"].update({5: 1}), r"card: threshold_rule: unknown keys \[5\] for method 'far'"),
    (lambda d: d["threshold_rule"].update(method="FAR"), "card: threshold_rule: method: expected one of far, youden, "
                                                         "fixed, got 'FAR'"),
    (lambda d: d["threshold_rule"].update(far_per_min=-1), "card: threshold_rule: far_per_min: expected a positive "
                                                           "finite number, got -1"),
    # a typo was read as none: a re-centred model was never re-centred to a new driver
    (lambda d: d["recentering"].update(method="unsupervized"), "card: recentering: expected method as one of none, "
                                                               "unsupervised, got 'unsupervized'"),
])
def test_bad_cards_name_the_key(saved, edit, message):
    d = _card(saved)
    edit(d)
    with pytest.raises(ModelError, match=message):
        ModelCard.from_dict(d)
    (saved / CARD).write_text(json.dumps(d))
    why = "written by another bci-brake version" if type(d["format"]) is int and d["format"] != 1 else "corrupt card"
    with pytest.raises(ModelError, match=rf"{CARD}: .*\({why}\)$"):  # the file's path, once, and why
        read_card(saved)


@pytest.fixture(scope="module")
def calibrated(synthetic_calibrated, tmp_path_factory):
    """The directory of a saved bundle with a new-driver score calibration."""
    return synthetic_calibrated.save(tmp_path_factory.mktemp("calibrated") / "lda")


@pytest.mark.parametrize("key, value, message", [
    ("slope", "x", "slope as a positive finite number, got 'x'"),
    ("slope", 0.0, "slope as a positive finite number, got 0.0"),
    ("scale", 0, "scale as a positive finite number, got 0"),
    ("step_s", -0.05, "step_s as a positive finite number, got -0.05"),
    ("calibration_s", float("inf"), "calibration_s as a positive finite number, got inf"),
    ("threshold", 1.5, r"threshold as a probability in \[0, 1\], got 1.5"),
    ("threshold", float("nan"), r"threshold as a probability in \[0, 1\], got nan"),
    ("center", float("nan"), "center as a finite number, got nan"),
    ("intercept", None, "intercept as a finite number, got None"),
    ("ece", True, "ece as a finite number, got True"),
    ("n_drivers", 0, "n_drivers as a positive integer, got 0"),
    ("n_drivers", 2.5, "n_drivers as a positive integer, got 2.5"),
])
def test_bad_driver_calibration_values_are_refused(calibrated, key, value, message):
    d = _card(calibrated)
    ModelCard.from_dict(d)  # as train wrote it
    d["driver_calibration"][key] = value
    with pytest.raises(ModelError, match=f"card: driver_calibration: expected {message}"):
        ModelCard.from_dict(d)


def test_a_card_with_a_bad_driver_calibration_does_not_load(calibrated, tmp_path):
    path = tmp_path / "lda"
    shutil.copytree(calibrated, path)
    d = _card(path)
    d["driver_calibration"]["scale"] = 0.0  # every p would be 1
    (path / CARD).write_text(json.dumps(d))
    with pytest.raises(ModelError, match=r"driver_calibration: expected scale as a positive finite number, got 0.0 "
                                         r"\(corrupt card\)"):
        bb.load_model(path)


@pytest.mark.parametrize("edit, message", [
    (lambda p: p.update(sfreq=250.0), "expected sfreq 200 .the card's sfreq., got a filter with sfreq 250"),
    (lambda p: p.update(window_s=0.8), "expected window_s 0.6 .the card's window_s., got a filter with window_s 0.8"),
    (lambda p: p.update(model_sfreq=50.0), "expected model_sfreq 100 .the card's model_sfreq., got a filter with"),
    (lambda p: p.pop("order"), "expected the keys .*, got a card without order"),
    (lambda p: p.update(order="4"), "order: expected a positive integer, got '4'"),
    (lambda p: p.update(l_freq=150.0), r"l_freq: expected 0 < l_freq < 100 Hz, got 150.0"),
    (lambda p: p.update(bogus=1), "expected a filter that can be built, got .*bogus"),
])
def test_a_card_whose_filter_makes_other_windows_is_refused_at_load(saved, edit, message):
    d = _card(saved)
    edit(d["preprocessing"]["params"])
    (saved / CARD).write_text(json.dumps(d))
    with pytest.raises(ModelError, match=rf"{re.escape(str(saved / CARD))}: preprocessing.params: {message}"):
        bb.load_model(saved)


def test_a_servers_card_may_carry_keys_of_a_later_version(saved):
    d = {**_card(saved), "added_later": {"x": 1}}
    with pytest.raises(ModelError, match="got unknown added_later"):
        ModelCard.from_dict(d)  # a card.json on disk: strict
    assert ModelCard.from_dict(d, strict=False) == ModelCard.from_dict(_card(saved))
    assert input_ch_names(d) == read_card(saved).input_ch_names


def test_not_an_object_is_refused():
    with pytest.raises(ModelError, match="card: expected a JSON object, got list"):
        ModelCard.from_dict([1, 2])


def test_summary_and_the_function_forms(model, saved):
    card = read_card(saved)
    s = card.summary(saved)
    assert s == {"name": "lda-haufe", "version": 1, "model": "lda-haufe@1", "pipeline": "lda-haufe",
                 "created": card.created, "n_channels": 20, "aux_ch_names": [], "sfreq": 200.0,
                 "threshold": card.threshold, "threshold_method": "far",
                 "inner_cv_auc": card.metrics["inner_cv_auc_mean"], "subjects": ["01", "02", "03"],
                 "simulated": True, "recentering": "none", "path": str(saved)}
    assert ModelCard.from_dict(_card(saved)).summary(saved) == s
    assert input_ch_names(_card(saved)) == card.input_ch_names == model.input_ch_names


def test_bundle_identity_changes_give_a_new_checked_card(model):
    bundle = bb.ModelBundle(model.preprocessor, model.estimator, model.window_spec, model.card)
    before = bundle.card
    bundle.name, bundle.version = "renamed", 7
    assert (bundle.card.key, bundle.key) == ("renamed@7", "renamed@7")
    assert (before.name, before.version) == ("lda-haufe", 1)  # cards are frozen: the old one is unchanged
    with pytest.raises(ValidationError, match="model name"):
        bundle.name = "../x"
    with pytest.raises(dataclasses.FrozenInstanceError):
        bundle.card.threshold = 0.1


def test_openapi_card_schema_has_every_card_key():
    from api import create_app

    schema = create_app(registry=None).openapi()["components"]["schemas"]["ModelCard"]
    assert list(schema["properties"]) == [f.name for f in dataclasses.fields(ModelCard)]
    assert set(schema["required"]) == {*REQUIRED_KEYS, "window_s", "context_s"}
    assert schema["properties"]["sfreq"] == {"type": "number", "title": "Sfreq",
                                             "description": "Rate of the raw windows the model takes, Hz."}
