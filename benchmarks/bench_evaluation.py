"""Evaluation fold throughput: folds in parallel (joblib, dask ``local:2``) against one after another.

The same cross-subject evaluation (``lda-haufe``, leave-one-subject-out on a small simulated cohort, no cache, no
report) runs three times in this process: sequentially in-process (the peer: what a plain loop over folds
does), with :func:`bci_brake.parallel.run_tasks` on joblib's loky pool, and on a throw-away dask
``LocalCluster``. The ratio is the speed-up in folds per minute; the fold AUCs are checked to agree (to rounding).
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from .common import row

BENCH = "evaluation"


def _evaluate(recordings, **kw):
    from bci_brake.evaluation import evaluate

    t0 = time.perf_counter()
    res = evaluate(recordings, pipelines=["lda-haufe"], scheme="cross", progress=False, n_permutations=20, **kw)
    return res, time.perf_counter() - t0


def run(quick: bool = False) -> list[dict]:
    import dask

    import bci_brake as bb

    n_subjects, minutes = (3, 2.0) if quick else (4, 4.0)
    n_workers = min(2, os.cpu_count() or 1)
    with tempfile.TemporaryDirectory() as tmp:
        bb.simulate(os.path.join(tmp, "sim"), subjects=n_subjects, minutes=minutes, seed=0, progress=False)
        recs = bb.read_dataset(os.path.join(tmp, "sim"))
    seq, t_seq = _evaluate(recs, n_jobs=1)
    par, t_par = _evaluate(recs, n_jobs=n_workers)
    # dask's scratch space (its lock files) in a folder of the run: by default it stays in the system's own
    with tempfile.TemporaryDirectory() as scratch, dask.config.set({"temporary-directory": scratch}):
        dsk, t_dask = _evaluate(recs, scheduler=f"local:{n_workers}")
    for other in (par, dsk):
        if not np.allclose(other.results["auc"], seq.results["auc"], equal_nan=True):
            raise AssertionError("parallel folds gave different AUCs than sequential folds")
    n = len(seq.results)
    note = f"lda-haufe LOSO, {n_subjects} subjects × {minutes:g} min, {n_workers} workers"
    return [
        row(BENCH, "folds per minute, joblib", "folds/min", 60 * n / t_par, 60 * n / t_seq, True, note),
        row(BENCH, "folds per minute, dask local cluster", "folds/min", 60 * n / t_dask, 60 * n / t_seq, True,
            note + " (incl. cluster start)"),
    ]


if __name__ == "__main__":
    from .common import main_for

    main_for(run)
