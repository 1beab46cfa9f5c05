"""Euclidean alignment of CNN inputs (He & Wu 2020): the reference, training per subject, scoring a new driver."""

from __future__ import annotations

import numpy as np
import pytest

from bci_brake.pipelines.cnn import CNNClassifier, alignment_matrix, mean_spatial_covariance
from bci_brake.validation import ConfigError, ModelError

EEGNET = {"F1": 4, "D": 2, "kernel_length": 25, "depthwise_kernel_length": 8, "pool1_kernel_size": 2,
          "pool2_kernel_size": 4, "drop_prob": 0.25}


def _subjects(seed=0, n=60, n_channels=8, n_times=30):
    """Two subjects with different channel mixings and amplitudes; class 1 carries a bump on a few channels."""
    rng = np.random.default_rng(seed)
    X, y, g = [], [], []
    for s, gain in enumerate((1.0, 4.0)):
        mix = np.eye(n_channels) + 0.5 * rng.standard_normal((n_channels, n_channels))
        labels = np.r_[np.zeros(n - n // 3, int), np.ones(n // 3, int)]
        data = rng.standard_normal((n, n_channels, n_times))
        data[labels == 1, :3, 10:20] += 1.5
        X.append(gain * 1e-5 * np.einsum("cd,ndt->nct", mix, data))
        y.append(labels)
        g.append(np.full(n, f"0{s + 1}"))
    return np.concatenate(X).astype(np.float32), np.concatenate(y), np.concatenate(g)


def _net(**kw):
    return CNNClassifier(module_params=EEGNET, sfreq=50.0, max_epochs=2, patience=2, batch_size=16,
                         alignment="euclidean", device="cpu", **kw)


def test_aligned_windows_have_the_identity_as_mean_covariance():
    X, _, g = _subjects()
    Xs = X[g == "02"].astype(np.float64)
    W = alignment_matrix(mean_spatial_covariance(Xs)).astype(np.float64)
    aligned = np.einsum("cd,ndt->nct", W, Xs)
    np.testing.assert_allclose(mean_spatial_covariance(aligned), np.eye(X.shape[1]), atol=1e-5)


def test_the_average_references_null_direction_is_left_out_not_amplified():
    X, _, _ = _subjects()
    car = X - X.mean(axis=1, keepdims=True)  # rank one short: the constant vector is in the null space
    R = mean_spatial_covariance(car)
    W = alignment_matrix(R).astype(np.float64)
    ones = np.ones(X.shape[1]) / np.sqrt(X.shape[1])
    smallest_kept = np.linalg.eigvalsh(R)[1]
    assert np.linalg.norm(W @ ones) < 1e-6 * np.linalg.norm(W, 2)
    assert np.linalg.norm(W, 2) <= 1.01 / np.sqrt(smallest_kept)  # no 1/sqrt(rounding) blow-up
    aligned = np.einsum("cd,ndt->nct", W, car.astype(np.float64))
    np.testing.assert_allclose(mean_spatial_covariance(aligned), np.eye(X.shape[1]) - np.outer(ones, ones),
                               atol=1e-5)


def test_a_model_of_several_subjects_needs_the_new_subjects_reference():
    X, y, g = _subjects()
    est = _net().fit(X, y, groups=g)
    assert est.needs_reference and not hasattr(est, "reference_")
    with pytest.raises(ModelError, match="set_reference"):
        est.predict_proba(X[:4])
    new = X[g == "02"]
    by_group = est.predict_proba(new, groups=np.full(len(new), "02"))
    est.set_reference(new)
    assert not est.needs_reference
    np.testing.assert_array_equal(est.predict_proba(new), by_group)


def test_alignment_makes_scores_independent_of_a_drivers_amplitude():
    X, y, g = _subjects()
    aligned, plain = _net().fit(X, y, groups=g), _net(random_state=0).set_params(alignment="none").fit(X, y, groups=g)
    new = X[g == "01"]
    groups = np.full(len(new), "01")
    np.testing.assert_allclose(aligned.predict_proba(3 * new, groups=groups), aligned.predict_proba(new, groups=groups),
                               atol=1e-5)
    assert np.abs(plain.predict_proba(3 * new) - plain.predict_proba(new)).max() > 1e-3


def test_one_subjects_reference_is_kept_and_saved_with_the_weights():
    X, y, g = _subjects()
    one = g == "01"
    est = _net().fit(X[one], y[one])
    assert not est.needs_reference and est.reference_.shape == (X.shape[1], X.shape[1])
    state, meta = est.fitted_state()
    back = CNNClassifier.from_fitted(est.get_params(), meta, state)
    np.testing.assert_array_equal(back.reference_, est.reference_)
    np.testing.assert_array_equal(back.predict_proba(X[one]), est.predict_proba(X[one]))
    plain_meta = _net().set_params(alignment="none").fit(X[one], y[one]).fitted_state()[1]
    assert "reference" not in plain_meta
    est.fit(X, y, groups=g)  # a refit on several subjects forgets the one subject's alignment
    assert est.needs_reference and not hasattr(est, "reference_") and not hasattr(est, "_align")


def test_bad_alignment_and_reference_on_an_unaligned_model_are_clear_errors():
    X, y, g = _subjects()
    with pytest.raises(ConfigError, match="alignment: expected one of none, euclidean, got 'whiten'"):
        _net().set_params(alignment="whiten").fit(X, y)
    plain = _net().set_params(alignment="none").fit(X, y, groups=g)
    with pytest.raises(ModelError, match="alignment 'euclidean'"):
        plain.set_reference(X)
    assert not plain.needs_reference


def test_cnn_pipelines_take_recentering_as_euclidean_alignment(tmp_path):
    from bci_brake.pipelines.config import build_estimator, load_pipeline_config

    config = load_pipeline_config("eegnet-ea")
    assert config["recentering"] == "unsupervised"
    assert build_estimator(config, model_sfreq=50.0).alignment == "euclidean"
    assert build_estimator(load_pipeline_config("eegnet"), model_sfreq=50.0).alignment == "none"
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nsteps:\n  - name: EEGNet\ntraining: {alignment: euclidean}\n")
    with pytest.raises(ConfigError, match="alignment"):
        load_pipeline_config(str(bad))


@pytest.mark.slow
def test_an_aligned_bundle_is_calibrated_to_a_new_driver_from_its_unlabelled_start(synthetic_windowset, tmp_path):
    import bci_brake as bb
    from bci_brake.driver_calibration import Drive
    from tests.helpers import make_recording, quick_cnn_config

    config = quick_cnn_config("eegnet-ea")
    model = bb.train(synthetic_windowset, pipeline=config, progress=False)
    assert model.needs_reference
    with pytest.raises(ModelError, match="set_reference"):
        model.predict_proba(synthetic_windowset.X[:2])
    new = Drive.from_recording(make_recording(duration_s=150, seed=11, subject="04", erp_uv=8.0), model.ch_names)
    model.calibrate(new.eeg, seconds=60.0)
    assert not model.needs_reference
    ends = new.ends(model.n_times, 0.05)[-50:]
    p = model.predict_proba_continuous(new.eeg, ends)
    assert p.shape == (50,) and np.isfinite(p).all()
    loaded = bb.load_model(model.save(tmp_path / "ea"))  # the new driver's reference travels with the weights
    np.testing.assert_allclose(loaded.predict_proba_continuous(new.eeg, ends), p, atol=1e-6)


def test_a_fit_seeds_its_own_generator_and_takes_no_seed_too():
    import torch

    X, y, g = _subjects()
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    _net(random_state=0).fit(X, y, groups=g)
    np.testing.assert_array_equal(torch.rand(3), expected)  # the caller's generator is left where it was
    a, b = (_net(random_state=None).set_params(alignment="none").fit(X, y, groups=g) for _ in range(2))
    assert a.predict_proba(X[:5]).shape == (5, 2) and not np.array_equal(a.predict_proba(X), b.predict_proba(X))
