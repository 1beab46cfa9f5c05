"""Log-odds of probabilities, the one logit that score calibration, Platt scaling and the CUSUM share."""

from __future__ import annotations

import numpy as np


def logit(p, eps: float):
    """``log(p / (1 - p))`` with `p` clipped into ``[eps, 1 - eps]``, computed in float64 (or wider).

    Parameters
    ----------
    p : float or ndarray, any shape
        Probabilities (the dtype is kept: float32 stays float32, its log-odds cast from float64 and finite).
    eps : float
        Distance from 0 and 1 that keeps the log-odds finite.

    Returns
    -------
    z : float or ndarray, the shape of `p`
    """
    p = np.asarray(p)
    # in float32, 1 - eps rounds to 1 for eps below 6e-8: the log-odds of 1 would be inf
    wide = np.clip(p.astype(np.promote_types(p.dtype, np.float64), copy=False), eps, 1 - eps)
    z = np.log(wide) - np.log1p(-wide)
    return z.astype(p.dtype) if p.dtype.kind == "f" and p.dtype.itemsize < 8 else z
