"""Training: windows + a pipeline name → a :class:`~bci_brake.bundle.ModelBundle` with its model card.

    from bci_brake.training import train, training_data
    ws, drives = training_data(recordings, "riemann-xdawn-ts")
    bundle = train(ws, pipeline="riemann-xdawn-ts", drives=drives)

Modules: :mod:`.fit` (:func:`train`, :func:`training_data`, the card and its summary), :mod:`.thresholds`
(Youden and false-alarm-rate thresholds on out-of-fold scores) and :mod:`.normal_traces` (continuous normal
driving rebuilt from overlapping windows, for pseudo-online thresholds). The inner splits live with the
estimators that also use them (:mod:`bci_brake.pipelines.splits`: Platt calibration's inner folds, the CNNs'
early-stopping split), so ``pipelines`` never imports ``training``.
"""

from .fit import data_fingerprint, format_summary, library_versions, train, training_data

__all__ = ["data_fingerprint", "format_summary", "library_versions", "train", "training_data"]
