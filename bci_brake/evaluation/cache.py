"""Resumable per-fold results: ``<out>/.cache/<data fingerprint>/<pipeline>-<digest>/<scheme>/<fold>.json``.

A fold's entry is written atomically as soon as the fold finishes, so an interrupted evaluation (Ctrl-C, a
crashed worker, a lost cluster) resumes with only the missing folds. The keys make stale entries unreachable
rather than wrong:

- the *data fingerprint* (one per pipeline) hashes the samples the pipeline reads (its windows, and the
  continuous EEG for ``online``, on its own channels only) with their labels, times, subjects, channels, rate,
  window spec and folds — renamed or touched files still hit, and so do pipelines already evaluated when
  another joins the comparison; changed data never does;
- the *pipeline digest* hashes the validated pipeline configuration (a CNN's device resolved, except on a
  remote cluster, whose workers resolve it), the window spec, the seed, the scheme settings (blocks, gap, folds,
  scoring step) and the versions of bci_brake and the libraries the report names, so an upgrade recomputes the
  folds. The detection rule and the permutation count only score a fold's outputs, so they are not in the key:
  changing them rescores the cached folds.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from ..atomic import atomic_write_text

#: Hex digits kept from each digest in directory names.
DIGEST_CHARS = 16
#: Longest fold name (bytes) used as it is in a cache file name (file names are limited to 255 bytes, and an
#: atomic write's temporary adds about 60).
MAX_FOLD_CHARS = 120


def data_fingerprint(arrays: Iterable[np.ndarray], meta: Mapping) -> str:
    """Digest of array contents (dtype, shape and bytes, in order) and of JSON-ready `meta`."""
    h = hashlib.blake2b(digest_size=32)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(memoryview(a.reshape(-1).view(np.uint8)) if a.dtype != object else _text(a.tolist()))
    h.update(_text(meta))
    return h.hexdigest()[:DIGEST_CHARS]


def config_digest(config: Mapping) -> str:
    """sha256 of a JSON-ready mapping (canonical key order)."""
    return hashlib.sha256(_text(config)).hexdigest()[:DIGEST_CHARS]


def _text(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, default=str, separators=(",", ":")).encode()


class FoldCache:
    """Fold results on disk under `root` (``<out>/.cache``).

    Parameters
    ----------
    root : path-like
        Cache folder; created on first write.
    fingerprint : str
        The data fingerprint (:func:`data_fingerprint`).
    """

    def __init__(self, root: str | Path, fingerprint: str):
        self.root = Path(root)
        self.fingerprint = fingerprint

    def path(self, pipeline: str, digest: str, scheme: str, fold: str) -> Path:
        """File of one fold's result: the fold's name, shortened with its digest when long (a fold holding
        many subjects), so the name and its atomic-write temporary stay within file-name limits."""
        if len(fold.encode()) > MAX_FOLD_CHARS:  # the limit is in bytes (non-ASCII subject labels)
            head = fold.encode()[: MAX_FOLD_CHARS - DIGEST_CHARS - 1].decode(errors="ignore")
            fold = f"{head}-{config_digest({'fold': fold})}"
        return self.root / self.fingerprint / f"{pipeline}-{digest}" / scheme / f"{fold}.json"

    def load(self, pipeline: str, digest: str, scheme: str, fold: str) -> dict | None:
        """The stored result, or None when absent or unreadable (it is then recomputed)."""
        p = self.path(pipeline, digest, scheme, fold)
        try:
            return json.loads(p.read_text())
        except (OSError, ValueError):
            return None

    def save(self, pipeline: str, digest: str, scheme: str, fold: str, result: Mapping) -> Path:
        """Write `result` (JSON-ready; ndarrays become lists) atomically and return its path."""
        p = self.path(pipeline, digest, scheme, fold)
        atomic_write_text(p, json.dumps(to_jsonable(result)))
        return p


def to_jsonable(obj):
    """Nested dicts/lists with ndarrays and NumPy scalars turned into plain Python (NaN kept)."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def strict_json(obj):
    """:func:`to_jsonable` with NaN/Inf replaced by None, for files other programs read (summary.json)."""
    obj = to_jsonable(obj)
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [strict_json(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


__all__ = ["FoldCache", "config_digest", "data_fingerprint", "strict_json", "to_jsonable"]
