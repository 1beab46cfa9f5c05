"""Compiled scoring paths: what :class:`~bci_brake.bundle.ModelBundle` runs instead of the stock estimators.

- :mod:`.riemann` — the Riemannian pipelines (Xdawn covariances, tangent space or MDM, re-centering, Platt
  scaling) fused with the causal preprocessing into a few batched BLAS / LAPACK calls, equal to the stock
  path to rounding;
- :mod:`.cnn` — CNN inference under ``torch.inference_mode`` in cache-sized batches.

Both run on the thread policy of :mod:`bci_brake.threads`.
"""

from .cnn import BATCH_SIZE, cnn_predict_proba
from .riemann import CHUNK, FastClassifier, FastScorer, compile_fast_classifier, compile_fast_path

__all__ = ["BATCH_SIZE", "CHUNK", "FastClassifier", "FastScorer", "cnn_predict_proba", "compile_fast_classifier",
           "compile_fast_path"]
