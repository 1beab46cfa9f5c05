"""ModelBundle: scoring contract, save → load, hash and type checks, card, registry helpers."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

import bci_brake as bb
from bci_brake.atomic import OutputError
from bci_brake.bundle import (
    CARD,
    SKOPS_FILE,
    TORCH_FILE,
    ModelBundle,
    check_model_name,
    list_models,
    next_version,
    parse_ref,
    registry_versions,
    resolve,
    save_to_registry,
)  # fmt: skip
from bci_brake.pipelines import load_pipeline_config
from bci_brake.validation import ModelError, ValidationError
from tests.helpers import erp_windowset, quick_cnn_config

#: Card fields DESIGN.md names.
CARD_FIELDS = ("name", "version", "created", "pipeline", "ch_names", "sfreq", "model_sfreq", "window_s", "context_s",
               "n_times", "window_spec", "preprocessing", "threshold", "threshold_method", "classes", "subjects",
               "n_windows", "data_fingerprint", "metrics", "recentering", "libraries", "simulated", "files")


@pytest.fixture(scope="module")
def windows():
    return erp_windowset(n_subjects=3)


@pytest.fixture(scope="module")
def bundles(windows):
    """One trained bundle per scikit-learn pipeline kind."""
    return {name: bb.train(windows, pipeline=name, progress=False)
            for name in ("riemann-xdawn-ts", "riemann-mdm", "lda-haufe")}


@pytest.fixture(scope="module")
def recentred(windows):
    """riemann-xdawn-ts re-centred to each subject (recentering: unsupervised), of three subjects."""
    return bb.train(windows, pipeline={**load_pipeline_config("riemann-xdawn-ts"), "recentering": "unsupervised"},
                    progress=False)


@pytest.fixture
def saved(bundles, tmp_path):
    return bundles["riemann-xdawn-ts"].save(tmp_path / "model")


# -- scoring ---------------------------------------------------------------------------------------------------
def test_bundle_shape_and_identity(bundles, windows):
    model = bundles["riemann-xdawn-ts"]
    assert model.ch_names == windows.ch_names
    assert model.sfreq == 200.0 and model.n_times == 200 and model.window_spec == windows.spec
    assert model.name == "riemann-xdawn-ts" and model.version == 1 and model.key == "riemann-xdawn-ts@1"
    assert 0.0 <= model.threshold <= 1.0
    assert "riemann-xdawn-ts@1" in repr(model)


def test_repr_keeps_a_threshold_below_1_apart_from_1(bundles):
    import copy
    import dataclasses

    near_one = copy.copy(bundles["lda-haufe"])
    near_one.card = dataclasses.replace(near_one.card, threshold=0.9999909)
    assert repr(near_one).endswith("threshold=0.99999)")


def test_a_replaced_card_scores_with_its_own_driver_calibration(synthetic_calibrated, synthetic_windowset):
    """The score calibration was read from the card at construction only: a card without one kept scoring
    calibrated, and one given a calibration kept scoring raw."""
    import copy
    import dataclasses

    X = synthetic_windowset.X[:50]
    calibrated = synthetic_calibrated.predict_proba(X)
    raw = copy.copy(synthetic_calibrated)
    raw.card = dataclasses.replace(raw.card, driver_calibration=None, driver_calibration_missing="removed")
    stock = raw.estimator.predict_proba(raw.preprocessor.transform(X))[:, 1]
    np.testing.assert_allclose(raw.predict_proba(X), stock, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(raw.score(X).p_brake, raw.predict_proba(X))
    assert raw.score_calibration is None and raw.driver_state(np.zeros((60, 10))) is None
    raw.card = synthetic_calibrated.card.to_dict()  # a JSON object, as the constructor takes
    np.testing.assert_array_equal(raw.predict_proba(X), calibrated)
    np.testing.assert_array_equal(synthetic_calibrated.predict_proba(X), calibrated)  # the original is untouched


@pytest.mark.parametrize("name", ["riemann-xdawn-ts", "riemann-mdm", "lda-haufe"])
def test_predict_proba_is_the_stock_path(bundles, windows, name):
    """Whatever fused scoring the bundle compiled, it must equal preprocessing + estimator."""
    model = bundles[name]
    X = windows.X[:300]
    stock = model.estimator.predict_proba(model.preprocessor.transform(X))[:, 1]
    np.testing.assert_allclose(model.predict_proba(X), stock, rtol=0, atol=1e-9)
    np.testing.assert_allclose(model.predict_proba(X[0]), stock[:1], rtol=0, atol=1e-9)  # one 2-D window


def test_predict_proba_refuses_bad_windows(bundles, windows):
    model = bundles["riemann-xdawn-ts"]
    X = windows.X[:4].astype(np.float64)
    with pytest.raises(ValidationError, match="expected 20 channels, got 19"):
        model.predict_proba(X[:, 1:])
    with pytest.raises(ValidationError, match="expected 200 samples per window, got 199"):
        model.predict_proba(X[..., 1:])
    bad = X.copy()
    bad[1, 2, 3] = np.nan
    with pytest.raises(ValidationError, match="got NaN/Inf"):
        model.predict_proba(bad)
    with pytest.raises(ValidationError, match="were microvolts passed as volts"):
        model.predict_proba(X * 1e6)


def test_score_gives_decisions_and_quality_from_one_pass(bundles, windows):
    model = bundles["riemann-xdawn-ts"]
    X = windows.X[:50].astype(np.float64)
    X[7, 3, 150:160] += 400e-6  # a 400 µV electrode pop
    result = model.score(X)
    np.testing.assert_allclose(result.p_brake, model.predict_proba(X), atol=1e-9)
    np.testing.assert_array_equal(result.i_eeg, (result.p_brake >= model.threshold).astype(np.int8))
    assert result.quality[7] == "artifact"
    assert (result.quality[np.arange(50) != 7] == "ok").all()


def test_continuous_scoring_equals_cut_windows(bundles):
    model = bundles["riemann-mdm"]
    rng = np.random.default_rng(5)
    data = np.cumsum(rng.normal(size=(20, 3000)), axis=1) * 1e-6 * 0.3 + rng.normal(size=(20, 3000)) * 5e-6
    ends = np.arange(model.n_times - 1, data.shape[1], 37)
    cut = np.stack([data[:, e - model.n_times + 1:e + 1] for e in ends])
    np.testing.assert_allclose(model.predict_proba_continuous(data, ends, batch=16), model.predict_proba(cut),
                               rtol=0, atol=1e-9)
    with pytest.raises(ValidationError, match="expected 20 channels"):
        model.predict_proba_continuous(data[:19], ends)
    with pytest.raises(ValidationError, match="expected windows inside the recording"):
        model.predict_proba_continuous(data, np.array([10]))


# -- save / load -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["riemann-xdawn-ts", "riemann-mdm", "lda-haufe"])
def test_save_load_gives_identical_probabilities(bundles, windows, tmp_path, name):
    model = bundles[name]
    path = model.save(tmp_path / name)
    assert sorted(p.name for p in path.iterdir()) == [CARD, SKOPS_FILE]
    loaded = bb.load_model(path)
    np.testing.assert_array_equal(loaded.predict_proba(windows.X), model.predict_proba(windows.X))
    assert loaded.card.to_dict() == json.loads((path / CARD).read_text())
    assert loaded.threshold == model.threshold and loaded.window_spec == model.window_spec


def test_card_holds_the_design_fields(saved, windows):
    card = json.loads((saved / CARD).read_text())
    assert all(field in card for field in CARD_FIELDS)
    assert card["subjects"] == ["01", "02", "03"] and card["simulated"] is True
    assert card["n_windows"] == {str(k): v for k, v in windows.class_counts().items()}
    assert card["window_spec"] == windows.spec.to_dict() and card["n_times"] == 200
    assert card["preprocessing"]["params"]["sfreq"] == 200.0 and card["model_sfreq"] == 100.0
    assert card["pipeline"] == load_pipeline_config("riemann-xdawn-ts")
    assert set(card["libraries"]) >= {"bci_brake", "numpy", "scipy", "scikit-learn", "pyriemann", "torch",
                                      "braindecode", "mne"}
    assert len(card["data_fingerprint"]) == 64 and len(card["files"][SKOPS_FILE]) == 64
    assert card["recentering"] == {"method": "none", "scoring_needs": "none"}
    assert len(card["metrics"]["inner_cv_fold_aucs"]) == 3  # three subjects: one fold each


def test_a_tampered_weight_file_is_refused(saved):
    blob = bytearray((saved / SKOPS_FILE).read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    (saved / SKOPS_FILE).write_bytes(bytes(blob))
    with pytest.raises(ModelError, match=r"model.skops: sha256 mismatch, expected [0-9a-f]{64}, got [0-9a-f]{64} — "
                                         r"the file was modified after training"):
        bb.load_model(saved)


def test_untrusted_types_are_refused_even_with_a_matching_hash(saved):
    import hashlib
    from collections import Counter

    import skops.io as sio

    blob = sio.dumps({"payload": Counter("abc")})  # collections.Counter is not on the allowlist
    (saved / SKOPS_FILE).write_bytes(blob)
    card = json.loads((saved / CARD).read_text())
    card["files"][SKOPS_FILE] = hashlib.sha256(blob).hexdigest()
    (saved / CARD).write_text(json.dumps(card))
    with pytest.raises(ModelError, match="expected only trusted types, got collections.Counter; refusing to load"):
        bb.load_model(saved)


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda p: (p / CARD).unlink(), "expected a model card, got none"),
        (lambda p: (p / CARD).write_text("{not json"), "card.json: expected valid JSON"),
        (lambda p: (p / CARD).write_text("[1, 2]"), "expected a JSON object, got list"),
        (lambda p: (p / CARD).write_text(json.dumps({"name": "x"})), "corrupt card"),
        (lambda p: (p / SKOPS_FILE).unlink(), "expected the weight file listed in the card, got none"),
        (lambda p: _edit_card(p, lambda c: c["files"].update({"../evil.skops": "0" * 64})),
         r"files: expected model.skops or model.pt, got '../evil.skops'"),
        (lambda p: _edit_card(p, lambda c: c["window_spec"].update(anchor="nowhere")),
         "expected a complete, valid card, got ConfigError"),
    ],
)
def test_missing_or_corrupt_bundles_are_model_errors(saved, damage, message):
    damage(saved)
    with pytest.raises(ModelError, match=message):
        bb.load_model(saved)


def _edit_card(path, edit):
    card = json.loads((path / CARD).read_text())
    edit(card)
    (path / CARD).write_text(json.dumps(card))


def _replace_weights(path, name, blob):
    """Put `blob` in the bundle as its only weight file `name`, with a matching hash in the card."""
    import hashlib

    for old in (SKOPS_FILE, TORCH_FILE):
        (path / old).unlink(missing_ok=True)
    (path / name).write_bytes(blob)
    _edit_card(path, lambda c: c.update(files={name: hashlib.sha256(blob).hexdigest()}))


def test_every_shipped_scikit_learn_kind_loads_with_its_channels_known(bundles, recentred, windows, tmp_path):
    from bci_brake.bundle.store import _input_rows
    from bci_brake.training import training_data
    from tests.helpers import make_emg_recording

    models = {**bundles, "riemann-xdawn-ts-recentred": recentred}
    recordings = [make_emg_recording(s, f"0{s + 1}") for s in range(3)]
    for name in ("emg-envelope", "fusion-eeg-emg"):
        models[name] = bb.train(training_data(recordings, name)[0], pipeline=name, progress=False)
    config = {**load_pipeline_config("riemann-mdm"), "recentering": "unsupervised"}  # Platt's wrapper around it
    models["riemann-mdm-recentred"] = bb.train(windows, pipeline=config, progress=False)
    for key, model in models.items():
        loaded = bb.load_model(model.save(tmp_path / key))
        assert _input_rows(loaded.estimator) == len(loaded.input_ch_names), key  # the channel check applied
        if not loaded.needs_reference:
            X = np.random.default_rng(0).normal(size=(5, len(loaded.input_ch_names), loaded.n_times)) * 10e-6
            np.testing.assert_array_equal(loaded.predict_proba(X), model.predict_proba(X))


def test_weights_that_are_no_binary_classifier_are_refused(saved):
    import skops.io as sio
    from sklearn.preprocessing import StandardScaler

    _replace_weights(saved, SKOPS_FILE, sio.dumps(StandardScaler().fit(np.eye(3))))  # a type skops trusts
    with pytest.raises(ModelError, match=r"model.skops: expected a fitted binary classifier \(predict_proba and two "
                                         r"classes_\), got StandardScaler"):
        bb.load_model(saved)


@pytest.mark.parametrize("name", ["riemann-xdawn-ts", "riemann-mdm", "lda-haufe"])
def test_a_card_with_other_channels_than_its_estimator_is_refused(bundles, tmp_path, name):
    path = bundles[name].save(tmp_path / name)
    _edit_card(path, lambda c: c.update(ch_names=c["ch_names"][1:]))
    with pytest.raises(ModelError, match=r"model.skops: expected an estimator fitted on 19 channels \(the card's "
                                         r"input_ch_names\), got one fitted on 20"):
        bb.load_model(path)


def test_the_weight_file_must_be_the_pipelines_kind(saved):
    skops_blob = (saved / SKOPS_FILE).read_bytes()
    _edit_card(saved, lambda c: c.update(pipeline=load_pipeline_config("eegnet")))
    with pytest.raises(ModelError, match=r"card.json: files: expected model.pt \(a CNN pipeline, eegnet\), got "
                                         r"'model.skops'"):
        bb.load_model(saved)
    _edit_card(saved, lambda c: c.update(pipeline=load_pipeline_config("riemann-xdawn-ts")))
    _replace_weights(saved, TORCH_FILE, skops_blob)
    with pytest.raises(ModelError, match=r"card.json: files: expected model.skops \(a scikit-learn pipeline, "
                                         r"riemann-xdawn-ts\), got 'model.pt'"):
        bb.load_model(saved)


def test_not_a_bundle_directory(tmp_path):
    with pytest.raises(ModelError, match="expected a model bundle directory, got nothing"):
        bb.load_model(tmp_path / "absent")


def test_save_never_clobbers_a_folder_that_is_not_a_bundle(bundles, tmp_path):
    (tmp_path / "notes.txt").write_text("keep me")
    with pytest.raises(ValidationError, match="expected a new or empty directory or a model bundle to replace"):
        bundles["lda-haufe"].save(tmp_path)
    assert (tmp_path / "notes.txt").read_text() == "keep me"
    path = bundles["lda-haufe"].save(tmp_path / "m")
    bundles["riemann-xdawn-ts"].save(path)  # an existing bundle is replaced as a whole
    assert bb.load_model(path).card.pipeline["name"] == "riemann-xdawn-ts"


def test_the_current_folder_is_no_bundle_destination(bundles, tmp_path, monkeypatch):
    (tmp_path / "here").mkdir()
    monkeypatch.chdir(tmp_path / "here")  # empty, but replaced as a whole it would leave the shell nowhere
    for dest in (".", "..", "../here"):
        with pytest.raises(ValidationError, match=f"out: expected a folder outside the current directory, got {dest} "):
            bundles["lda-haufe"].save(dest)


def test_a_saved_card_says_what_scoring_needs_after_set_reference(recentred, windows, tmp_path):
    import copy

    from bci_brake.labeling import check_uncalibrated

    model = copy.deepcopy(recentred)
    assert model.needs_reference
    before = json.loads((model.save(tmp_path / "before") / CARD).read_text())["recentering"]
    assert before == recentred.card.recentering  # as train wrote it
    assert before["scoring_needs"].startswith("unlabelled windows of the scored subject: call ModelBundle.set_refe")
    model.set_reference(windows.X[windows.subject == "01"])
    path = model.save(tmp_path / "after")
    assert json.loads((path / CARD).read_text())["recentering"] == {"method": "unsupervised", "scoring_needs": "none"}
    loaded = bb.load_model(path)
    assert not loaded.needs_reference and loaded.card == model.card
    check_uncalibrated(loaded.card, "calibration_s")  # scores a new driver with the reference it was saved with
    np.testing.assert_array_equal(loaded.predict_proba(windows.X[:50]), model.predict_proba(windows.X[:50]))


def test_a_re_centred_model_refuses_eeg_shorter_than_its_calibration_seconds(recentred):
    """Before, the span was cut to the EEG given: a 10 s drive set the reference asked of 20 s without a word."""
    import copy

    model = copy.deepcopy(recentred)
    eeg = np.random.default_rng(0).normal(0, 1e-5, (len(model.input_ch_names), int(10 * model.sfreq)))
    n = eeg.shape[1]
    with pytest.raises(ValidationError, match=rf"data: expected at least the 20 s \({2 * n} samples\) a driver is "
                                              rf"calibrated from, got 10 s \({n} samples\)"):
        model.calibrate(eeg, seconds=20)
    model.calibrate(eeg, seconds=10)  # exactly the span: taken
    assert not model.needs_reference


# -- registry --------------------------------------------------------------------------------------------------
def test_registry_versions_resolve_and_listing(bundles, tmp_path):
    reg = tmp_path / "registry"
    assert next_version(reg, "riemann") == 1 and registry_versions(reg, "riemann") == []
    p1 = save_to_registry(bundles["riemann-xdawn-ts"], reg, "riemann")
    p2 = save_to_registry(bundles["riemann-mdm"], reg, "riemann")
    save_to_registry(bundles["lda-haufe"], reg, "haufe")
    assert (p1, p2) == (reg / "riemann" / "1", reg / "riemann" / "2")
    assert registry_versions(reg, "riemann") == [1, 2] and next_version(reg, "riemann") == 3
    assert resolve(reg, "riemann") == p2 and resolve(reg, "riemann@1") == p1
    assert bb.load_model(resolve(reg, "riemann@1")).card.pipeline["name"] == "riemann-xdawn-ts"
    assert bb.load_model(p2).key == "riemann@2"
    with pytest.raises(ModelError, match=r"model riemann@7: expected one of versions 1, 2, got 7"):
        resolve(reg, "riemann@7")
    with pytest.raises(ModelError, match=r"model 'nope': expected one of the registry's models \(haufe, riemann\)"):
        resolve(reg, "nope")
    (reg / "riemann" / "3").mkdir()  # a reserved or half-written version without a card is not served
    assert registry_versions(reg, "riemann") == [1, 2] and next_version(reg, "riemann") == 4
    (reg / "riemann" / "4").write_text("not a bundle")  # a file holding the next version's name is passed over
    (reg / "riemann" / "5").symlink_to(tmp_path / "nowhere")
    assert save_to_registry(bundles["lda-haufe"], reg, "riemann") == reg / "riemann" / "6"
    shutil.rmtree(reg / "riemann" / "6")
    listing = list_models(reg)
    assert [m["model"] for m in listing] == ["haufe@1", "riemann@1", "riemann@2"]
    assert listing[1]["pipeline"] == "riemann-xdawn-ts" and listing[1]["path"] == str(p1)
    assert listing[0]["inner_cv_auc"] == pytest.approx(bundles["lda-haufe"].card.metrics["inner_cv_auc_mean"])
    (tmp_path / "afile").write_text("x")  # a file where the registry goes: one line, not an OSError
    with pytest.raises(OutputError, match="registry: expected a writable directory, got Not a directory on"):
        save_to_registry(bundles["lda-haufe"], tmp_path / "afile", "haufe")


def test_a_save_after_a_hand_made_version_of_the_most_digits_is_refused(bundles, tmp_path):
    # the next save wrote a 19-digit version that listings, resolve and the server never saw
    folder = tmp_path / "registry" / "lda"
    (folder / ("9" * 18)).mkdir(parents=True)
    message = r"model lda: expected a next version of at most 18 digits, got 1000000000000000000 \(after a version"
    with pytest.raises(ModelError, match=message):
        save_to_registry(bundles["lda-haufe"], folder.parent, "lda")
    (folder / ("9" * 18)).rename(folder / ("9" * 17 + "8"))
    (folder / ("9" * 18)).write_text("not a bundle")  # the next version is taken by a file: the one after is refused
    with pytest.raises(ModelError, match=message):
        save_to_registry(bundles["lda-haufe"], folder.parent, "lda")
    assert sorted(p.name for p in folder.iterdir()) == ["9" * 17 + "8", "9" * 18]  # nothing reserved


def test_a_registry_that_links_to_a_folder_not_made_yet_is_saved_where_it_points(bundles, tmp_path):
    reg = tmp_path / "registry"
    reg.symlink_to(tmp_path / "shared" / "registry")  # e.g. a shared disk's folder, before the first model
    assert save_to_registry(bundles["lda-haufe"], reg, "haufe") == reg / "haufe" / "1"
    assert (tmp_path / "shared" / "registry" / "haufe" / "1" / CARD).is_file() and reg.is_symlink()
    assert [m["model"] for m in list_models(reg)] == ["haufe@1"]


def test_a_listing_skips_a_version_whose_window_is_not_finite(bundles, tmp_path):
    reg = tmp_path / "registry"
    save_to_registry(bundles["lda-haufe"], reg, "haufe")
    bad = save_to_registry(bundles["lda-haufe"], reg, "haufe")
    _edit_card(bad, lambda c: [c.update(window_s=float("nan")), c["window_spec"].update(window_s=float("nan"))])
    errors = []
    assert [m["model"] for m in list_models(reg, on_error=errors.append)] == ["haufe@1"]
    assert len(errors) == 1 and "expected window_spec.window_s as a positive finite number" in errors[0]
    assert errors[0].endswith("(corrupt card)")
    with pytest.raises(ModelError, match=r"window_spec.window_s .*, got nan \(corrupt card\)"):
        bb.load_model(bad)


def test_an_unreadable_model_folder_or_card_refuses_that_model_only(bundles, tmp_path, monkeypatch):
    """As root, chmod does not stop reads, so the denial is made where the folder and the card are read."""
    from pathlib import Path

    from api.registry import ModelRegistry

    reg = tmp_path / "registry"
    save_to_registry(bundles["lda-haufe"], reg, "haufe")
    save_to_registry(bundles["lda-haufe"], reg, "locked")
    save_to_registry(bundles["lda-haufe"], reg, "sealed")
    iterdir, read_text = Path.iterdir, Path.read_text

    def denied_iterdir(self):
        if self.name == "locked":
            raise PermissionError(13, "Permission denied", str(self))
        return iterdir(self)

    def denied_read_text(self, *args, **kwargs):
        if self.parent.parent.name == "sealed":
            raise PermissionError(13, "Permission denied", str(self))
        return read_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "iterdir", denied_iterdir)
    monkeypatch.setattr(Path, "read_text", denied_read_text)
    errors = []
    assert [m["model"] for m in list_models(reg, on_error=errors.append)] == ["haufe@1"]
    assert errors[0].endswith("locked: expected a readable model folder, got Permission denied")
    assert errors[1].endswith("card.json: expected a readable model card, got Permission denied")
    served = ModelRegistry.load(reg)
    assert served.loaded == ["haufe@1"] and [r.model for r in served.refused] == ["locked", "sealed@1"]


def test_an_unreadable_version_folder_refuses_that_version_only(bundles, tmp_path, monkeypatch):
    """A version folder that may not be searched: stat of its card raises EACCES (made here, as root reads all)."""
    from pathlib import Path

    from api.registry import ModelRegistry

    reg = tmp_path / "registry"
    save_to_registry(bundles["lda-haufe"], reg, "haufe")
    locked = save_to_registry(bundles["lda-haufe"], reg, "split")
    save_to_registry(bundles["lda-haufe"], reg, "split")
    is_file = Path.is_file

    def denied_is_file(self):
        if self.parent == locked:
            raise PermissionError(13, "Permission denied", str(self))
        return is_file(self)

    monkeypatch.setattr(Path, "is_file", denied_is_file)
    errors = []
    assert [m["model"] for m in list_models(reg, on_error=errors.append)] == ["haufe@1", "split@2"]
    assert errors == [f"{locked / CARD}: expected a readable model card, got Permission denied"]
    assert resolve(reg, "split@2") == reg / "split" / "2"
    with pytest.raises(ModelError, match="expected a readable model card, got Permission denied"):
        bb.load_model(locked)
    served = ModelRegistry.load(reg)
    assert served.loaded == ["haufe@1", "split@2"] and [r.model for r in served.refused] == ["split@1"]


@pytest.mark.parametrize("bad", ["", "../up", "a/b", ".hidden", "-dash", "x" * 65, "sp ace", "a@1", 3, "demo\n"])
def test_model_names_are_validated(bad):
    with pytest.raises(ValidationError, match="model name: expected letters, digits"):
        check_model_name(bad)


def test_a_bundle_in_a_registry_is_named_by_its_folders(bundles, tmp_path):
    import copy
    import shutil

    from bci_brake.bundle import load_registered

    reg = tmp_path / "registry"
    model = copy.deepcopy(bundles["riemann-xdawn-ts"])
    model.name = "trained-as"
    model.save(reg / "riemann" / "1")  # saved by hand: the card says trained-as@...
    assert bb.load_model(reg / "riemann" / "1").name == "trained-as"
    assert [m["model"] for m in list_models(reg)] == ["riemann@1"]
    assert load_registered(reg, "riemann").key == "riemann@1"
    with pytest.raises(ModelError, match=r"expected one of the registry's models \(riemann\), got an unknown name"):
        resolve(reg, "trained-as")

    shutil.copytree(reg / "riemann" / "1", reg / "riemann" / "03")  # not how versions are written: not one
    assert registry_versions(reg, "riemann") == [1] and next_version(reg, "riemann") == 2
    assert parse_ref("riemann@01") == ("riemann", 1)  # asking with a leading zero is fine


def test_refs_parse():
    assert parse_ref("riemann") == ("riemann", None)
    assert parse_ref("riemann-v2.1_x@12") == ("riemann-v2.1_x", 12)
    with pytest.raises(ValidationError, match="model version: expected a positive integer of at most 18 digits, "
                       "got '0'"):
        parse_ref("riemann@0")
    assert parse_ref("riemann@" + "9" * 18) == ("riemann", 10**18 - 1)
    with pytest.raises(ValidationError, match=r"expected a positive integer of at most 18 digits, got '1{20,}\.\.\.1+'$"):
        parse_ref("riemann@" + "1" * 5000)  # beyond int()'s 4300 digits: refused, not a ValueError


# -- CNN weights -----------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_cnn_bundle_round_trip_and_tampering(windows, tmp_path):
    config = quick_cnn_config("eegnet")
    model = bb.train(windows, pipeline=config, progress=False)
    path = model.save(tmp_path / "eegnet")
    card = json.loads((path / CARD).read_text())
    assert sorted(card["files"]) == [TORCH_FILE] and card["cnn"]["scale"] > 0
    assert len(card["cnn"]["history"]) >= 1
    loaded = bb.load_model(path)
    np.testing.assert_array_equal(loaded.predict_proba(windows.X), model.predict_proba(windows.X))

    shutil.copytree(path, tmp_path / "copy")
    shutil.copytree(path, tmp_path / "seed")
    _edit_card(tmp_path / "seed", lambda c: c["training"].update(random_state="x"))  # the network is rebuilt from it
    with pytest.raises(ModelError, match=r"card.json: expected a complete, valid card, got ValidationError: "
                                         r"training.random_state: expected an integer from 0 to \d+, got 'x'"):
        bb.load_model(tmp_path / "seed")
    n_out, n_chans = card["cnn"]["n_times"], card["cnn"]["n_chans"]
    # the card's input scale and channel count, edited by hand: NaN p for every window, a raw ZeroDivisionError
    for key, value, message in [("scale", float("nan"), "cnn.scale: expected a positive finite number, got nan"),
                                ("scale", 0, "cnn.scale: expected a positive finite number, got 0"),
                                # finite as a float, inf or 0 as the float32 that multiplies the windows
                                *[("scale", v, rf"cnn.scale: expected a positive number within float32 range "
                                  rf"\(1.18e-38 to 3.4e\+38\), got {got}")
                                  for v, got in ((1e308, r"1e\+308"), (1e-300, "1e-300"))],
                                ("n_chans", 0, "cnn.n_chans: expected a positive integer, got 0"),
                                # another count than the weights': torch's size message named tensors, not the key
                                *[("n_chans", n, rf"cnn.n_chans: expected {n_chans} \(the card's input_ch_names\), "
                                  rf"got {n}$") for n in (n_chans - 1, n_chans + 1)],
                                # int() took text as a ValueError naming no key, and 1.5 as 1
                                ("n_times", "30", "cnn.n_times: expected a positive integer, got '30'"),
                                ("n_times", None, "cnn.n_times: expected a positive integer, got None"),
                                # another length: braindecode's "Output size is too small", torch's mismatch, or
                                # a network that loaded and failed every score (an HTTP 500 in the server)
                                *[("n_times", n, rf"cnn.n_times: expected {n_out} \(the samples of a preprocessed "
                                  rf"window, window_s × model_sfreq\), got {n}") for n in (2, n_out - 1, n_out + 1)],
                                ("best_epoch", 1.5, r"cnn.best_epoch: expected an integer >= 0, got 1.5"),
                                # Euclidean alignment's reference: another shape failed every score, NaN gave NaN p
                                *[("reference", r, rf"cnn.reference: expected a {n_chans} × {n_chans} matrix of "
                                  rf"finite numbers \(cnn.n_chans rows\), got \[\[") for r in
                                  ([[1.0]], [[float("nan")] * n_chans] * n_chans)],
                                # zeros (or negative definite) aligned every window to zeros, one p for all; the
                                # alignment read an asymmetric one's lower triangle
                                *[("reference", r.tolist(), r"cnn.reference: expected a mean spatial covariance "
                                  rf"\(symmetric, positive semi-definite, not 0\), got {got}") for r, got in
                                  ((np.zeros((n_chans, n_chans)), "a matrix of zeros"),
                                   (np.eye(n_chans) + np.eye(n_chans, k=1), "an asymmetric matrix"),
                                   (-np.eye(n_chans), r"one with eigenvalue -1 \(largest -1\)"))],
                                # refused after loading as no binary classifier, naming no key
                                ("classes", [0, 1, 2],
                                 r"cnn.classes: expected two distinct class labels, got \[0, 1, 2\]"),
                                ("classes", [1, 1], r"cnn.classes: expected two distinct class labels, got \[1, 1\]"),
                                ("classes", [float("nan")] * 2,
                                 r"cnn.classes: expected two distinct class labels, got \[nan, nan\]"),
                                # metadata: list() raised a TypeError naming no key, and took text as letters
                                ("class_weight", None, "cnn.class_weight: expected a list of numbers, got None"),
                                ("class_weight", "ab", "cnn.class_weight: expected a list of numbers, got 'ab'"),
                                ("history", 5, r"cnn.history: expected a list of epochs \(objects\), got 5"),
                                # the network's rate: float(None) raised a TypeError naming no key
                                ("model_sfreq", None, "model_sfreq: expected a positive finite number, got None")]:
        edited = tmp_path / f"{key}-{value}"[:60]  # a 20 × 20 reference is no file name
        shutil.copytree(path, edited)
        _edit_card(edited, lambda c, key=key, value=value: (c if key == "model_sfreq" else c["cnn"]).update(
            {key: value}))
        with pytest.raises(ModelError, match=f"card.json: expected a complete, valid card, got ValidationError: "
                                             f"{message}"):
            bb.load_model(edited)
    edited = tmp_path / "model_sfreq-nan"  # blamed on the filter, which makes another rate
    shutil.copytree(path, edited)
    _edit_card(edited, lambda c: c.update(model_sfreq=float("nan")))
    with pytest.raises(ModelError, match=r"card.json: model_sfreq: expected a positive finite number, got nan$"):
        bb.load_model(edited)
    blob = bytearray((path / TORCH_FILE).read_bytes())
    blob[-20] ^= 0x01
    (path / TORCH_FILE).write_bytes(bytes(blob))
    with pytest.raises(ModelError, match="model.pt: sha256 mismatch"):
        bb.load_model(path)

    other = tmp_path / "copy"  # weights of another architecture behind a matching hash
    shutil.copytree(other, tmp_path / "fewer")
    card = json.loads((other / CARD).read_text())
    card["pipeline"]["steps"][0]["parameters"]["F1"] = 4
    (other / CARD).write_text(json.dumps(card))
    with pytest.raises(ModelError, match="model.pt: expected weights of the card's network") as err:
        bb.load_model(other)
    assert "\n" not in str(err.value)  # torch's message lists each mismatched tensor on a line of its own
    _edit_card(tmp_path / "fewer", lambda c: c.update(ch_names=c["ch_names"][1:]))  # the network's n_chans stays
    with pytest.raises(ModelError, match=r"model.pt: expected an estimator fitted on 19 channels \(the card's "
                                         r"input_ch_names\), got one fitted on 20"):
        bb.load_model(tmp_path / "fewer")


def test_bundle_requires_the_card_keys(bundles):
    model = bundles["lda-haufe"]
    with pytest.raises(ModelError, match="card: expected keys"):
        ModelBundle(model.preprocessor, model.estimator, model.window_spec, {"name": "x"})


def test_a_bundle_calibrated_to_a_driver_is_not_saved_half_calibrated(tmp_path, synthetic_calibrated,
                                                                      synthetic_recordings):
    import copy

    from bci_brake.validation import ValidationError

    model = copy.deepcopy(synthetic_calibrated)
    model.save(tmp_path / "as-trained")  # before adapting: fine
    model.calibrate(synthetic_recordings[0].eeg_data(model.ch_names))
    with pytest.raises(ValidationError, match="expected a bundle without a driver's score calibration"):
        model.save(tmp_path / "adapted")
    assert not (tmp_path / "adapted").exists()
    assert bb.load_model(tmp_path / "as-trained").driver is None
    key = model.key
    with pytest.raises(ValidationError, match="expected a bundle without a driver's score calibration"):
        save_to_registry(model, tmp_path / "registry", "other")
    assert model.key == key and registry_versions(tmp_path / "registry", "other") == []  # not named other@1


def test_a_refused_calibration_leaves_a_recentred_bundle_as_it_was(synthetic_recordings):
    from bci_brake.driver_calibration import Drive
    from bci_brake.pipelines.config import load_pipeline_config
    from bci_brake.validation import ValidationError
    from tests.helpers import make_recording

    recs = [*synthetic_recordings, make_recording(duration_s=150, seed=7, subject="03", erp_uv=8.0)]
    ws = bb.extract_windows(recs, bb.WindowSpec())
    config = {**load_pipeline_config("riemann-xdawn-ts"), "recentering": "unsupervised"}
    model = bb.train(ws, pipeline=config, progress=False, calibration_s=60.0,
                     drives=[Drive.from_recording(r, ws.ch_names) for r in recs])
    model.calibrate(recs[0].eeg_data(model.ch_names))
    driver, p = model.driver, model.predict_proba(ws.X[:10])
    with pytest.raises(ValidationError, match="calibration_s: expected at least"):
        model.calibrate(recs[1].eeg_data(model.ch_names), seconds=3.0)  # too short for the score statistics
    assert model.driver == driver
    np.testing.assert_array_equal(model.predict_proba(ws.X[:10]), p)  # the reference did not move either
    import bci_brake.driver_calibration as dc

    def refuse(*args, **kwargs):
        raise ValidationError("calibration: expected scores that vary over the span, got 2381 equal ones")

    with pytest.MonkeyPatch.context() as mp:  # refused after the new reference was set: it is put back
        mp.setattr(dc.DriverState, "from_scores", classmethod(refuse))
        with pytest.raises(ValidationError, match="expected scores that vary"):
            model.calibrate(recs[1].eeg_data(model.ch_names))
    assert model.driver == driver
    np.testing.assert_array_equal(model.predict_proba(ws.X[:10]), p)


def test_a_models_folder_of_versions_is_told_apart_whatever_its_spelling(tmp_path, monkeypatch):
    """"." inside REGISTRY/lda/ is that model's folder, as its absolute path is: it was refused as no bundle only."""
    from bci_brake.bundle.store import held_versions, read_card

    for version in (1, 2):
        (tmp_path / "reg" / "lda" / str(version)).mkdir(parents=True)
        (tmp_path / "reg" / "lda" / str(version) / "card.json").write_text("{}")
    monkeypatch.chdir(tmp_path / "reg" / "lda")
    assert held_versions(".") == held_versions("1/..") == held_versions(tmp_path / "reg" / "lda") == [1, 2]
    assert held_versions("1") == held_versions("..") == []
    with pytest.raises(ModelError, match=r"\. is a model's folder of versions 1, 2; pass one version's folder, such "
                                         r"as 2$"):
        read_card(".")
