"""bci-brake: EEG brake-intention detection for driving research.

The public API is imported lazily, so ``import bci_brake`` is cheap and the CLI starts fast::

    import bci_brake as bb
    paths = bb.simulate("data/sim", subjects=12, minutes=10)
    rec = bb.read_recording(paths[0])
    ws = bb.extract_windows([rec], bb.WindowSpec())
    model = bb.train(ws, pipeline="riemann-xdawn-ts")
    p = model.predict_proba(ws.X)
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "simulate": "bci_brake.sim",
    "read_recording": "bci_brake.io",
    "read_dataset": "bci_brake.io",
    "Recording": "bci_brake.recording",
    "LabelDefinition": "bci_brake.events",
    "Preprocessor": "bci_brake.preprocessing",
    "WindowSpec": "bci_brake.windows",
    "WindowSet": "bci_brake.windows",
    "extract_windows": "bci_brake.windows",
    "sliding_windows": "bci_brake.windows",
    "train": "bci_brake.training",
    "Drive": "bci_brake.driver_calibration",
    "label_quality": "bci_brake.label_quality",
    "ModelBundle": "bci_brake.bundle",
    "load_model": "bci_brake.bundle",
    "evaluate": "bci_brake.evaluation",
    "label_frames": "bci_brake.labeling",
    "align": "bci_brake.alignment",
    "BrakeClient": "bci_brake.client",
    "human_brake_loss": "bci_brake.trainer_dataset",
    "FrameLabelDataset": "bci_brake.trainer_dataset",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'bci_brake' has no attribute {name!r}")


def __dir__():
    return __all__
