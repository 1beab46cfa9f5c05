"""Python-API contracts at the training, labeling and model-loading boundaries: each test states the input and
what the contract says.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import bci_brake as bb
from bci_brake.validation import BciBrakeError, ValidationError


@pytest.fixture(scope="module")
def labeled_recording(sim_dataset):
    return bb.read_dataset(sim_dataset, subjects="01")[0]


def _scaled_eeg(rec, factor):
    raw = rec.raw.copy()
    raw.apply_function(lambda x: x * factor, picks="eeg")
    return dataclasses.replace(rec, raw=raw)


def test_train_refuses_windows_in_microvolts(synthetic_windowset):
    """µV windows (×1e6) would train a model that cannot score its own training data: refused like scoring."""
    with pytest.raises(ValidationError, match="were microvolts passed as volts"):
        bb.train(dataclasses.replace(synthetic_windowset, X=synthetic_windowset.X * 1e6), progress=False)


def test_train_refuses_nan_windows_with_a_validation_error(synthetic_windowset):
    """A NaN sample is a ValidationError naming NaN/Inf, not pyriemann's "Matrices must be positive definite"."""
    X = synthetic_windowset.X.copy()
    X[3, 2, 5] = np.nan
    with pytest.raises(ValidationError, match="NaN/Inf"):
        bb.train(dataclasses.replace(synthetic_windowset, X=X), progress=False)


def test_train_refuses_windows_whose_channels_disagree_with_ch_names(synthetic_windowset):
    """59-channel X with 60 ``ch_names`` would promise 60 channels in the card: an error naming the count."""
    with pytest.raises(ValidationError, match="expected 60 channels, got 59"):
        bb.train(dataclasses.replace(synthetic_windowset, X=synthetic_windowset.X[:, :59]), progress=False)


def test_label_frames_refuses_eeg_in_microvolts(rel_bundle, labeled_recording):
    """EEG ×1e6 is refused rather than labelled (every frame 'artifact', p ~1e-16)."""
    with pytest.raises(ValidationError, match="were microvolts passed as volts"):
        bb.label_frames(_scaled_eeg(labeled_recording, 1e6), rel_bundle)


def test_label_frames_refuses_nan_eeg_with_a_validation_error(rel_bundle, labeled_recording):
    """A NaN sample is one clear error naming NaN/Inf, not sklearn's multi-line ``Input X contains NaN``."""
    raw = labeled_recording.raw.copy()
    raw._data[5, 3000:3010] = np.nan
    with pytest.raises(BciBrakeError, match="NaN/Inf"):
        bb.label_frames(dataclasses.replace(labeled_recording, raw=raw), rel_bundle)


def test_load_model_wraps_a_refused_torch_pickle_in_a_model_error(registry_copy, tmp_path):
    """A ``model.pt`` holding a pickled object (hash forged in the card) is refused by
    ``torch.load(weights_only=True)`` (nothing runs) and surfaces as a ``ModelError`` naming the file."""
    import hashlib
    import io
    import json

    import torch

    from bci_brake.bundle import load_model
    from bci_brake.pipelines.config import load_pipeline_config
    from bci_brake.validation import ModelError

    bundle = registry_copy / "riemann" / "1"
    card = json.loads((bundle / "card.json").read_text())
    card["pipeline"] = load_pipeline_config("eegnet")
    card["cnn"] = {}
    (bundle / "model.skops").unlink()
    buf = io.BytesIO()
    torch.save({"weight": _Evil(tmp_path / "pwned")}, buf)
    (bundle / "model.pt").write_bytes(buf.getvalue())
    card["files"] = {"model.pt": hashlib.sha256(buf.getvalue()).hexdigest()}
    (bundle / "card.json").write_text(json.dumps(card, default=str))
    with pytest.raises(ModelError, match="model.pt"):
        load_model(bundle)


class _Evil:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))
