"""Helpers shared by the API tests."""

from __future__ import annotations

import io

import numpy as np

NPY = {"content-type": "application/x-npy"}
JSON = {"content-type": "application/json"}


def npy_bytes(X) -> bytes:
    """`X` as a .npy file's bytes."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(X))
    return buf.getvalue()


def metric(text: str, name: str, default: float | None = None) -> float:
    """The value of the sample `name` (with labels) in a Prometheus text exposition (`default` when absent)."""
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[-1])
    if default is None:
        raise AssertionError(f"{name} not in metrics")
    return default
