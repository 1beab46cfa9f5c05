"""Brake-intention classifiers: YAML configs in ``models/pipelines/`` built into sklearn estimators.

- :mod:`.config` — read and validate pipeline files, build the preprocessor and the estimator;
- :mod:`.riemann` — per-subject re-centering of covariances (cross-subject option);
- :mod:`.lda` — Haufe et al. (2011) interval-mean features for shrinkage LDA;
- :mod:`.cnn` — braindecode EEGNet / EEGInceptionERP as a scikit-learn classifier;
- :mod:`.fusion` — EEG + EMG features and score-level stacking;
- :mod:`.calibration` — Platt scaling on subject- or time-wise inner folds;
- :mod:`.splits` — inner splits that respect subjects or time (Platt scaling, the CNNs' early stopping and
  :func:`bci_brake.training.train`'s inner cross-validation).

Estimators take *preprocessed* windows (n, channels, n_out); :class:`bci_brake.ModelBundle` adds the causal
preprocessing that turns raw windows into them. Training (thresholds, the card) is :mod:`bci_brake.training`;
the compiled scoring paths are :mod:`bci_brake.compiled`.
"""

from .config import build_estimator, build_preprocessor, list_pipelines, load_pipeline_config, pipeline_dir

__all__ = ["build_estimator", "build_preprocessor", "list_pipelines", "load_pipeline_config", "pipeline_dir"]
