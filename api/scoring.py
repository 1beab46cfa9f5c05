"""The one scoring call of the service, shared by REST and streaming.

``p_brake`` comes from :meth:`ModelBundle.predict_proba`, the product's single scoring contract (it may run the
bundle's compiled fast path, which :meth:`ModelBundle.score` does not), so a served score is bit-identical to
``predict_proba`` on the same batch. ``quality`` is the bundle's :func:`~bci_brake.preprocessing.window_quality`
of its own preprocessing, as in :meth:`ModelBundle.score`.
"""

from __future__ import annotations

import numpy as np

from bci_brake.bundle import ScoreResult
from bci_brake.preprocessing import window_quality


def score_windows(bundle, X: np.ndarray) -> ScoreResult:
    """Score validated raw windows.

    Parameters
    ----------
    bundle : ModelBundle
    X : ndarray, shape (n_windows, n_channels, n_times)
        Raw EEG in volts, the card's channel order (already checked by :func:`~bci_brake.validation.check_windows`).

    Returns
    -------
    ScoreResult
        ``p_brake`` (float64), ``i_eeg`` (``p_brake >= threshold``), ``quality`` (``"ok"``/``"artifact"``).
    """
    p = bundle.predict_proba(X)
    quality = window_quality(bundle.preprocessor.transform(X), X)
    return ScoreResult(p_brake=p, i_eeg=(p >= bundle.threshold).astype(np.int8), quality=quality)
