"""Training time per pipeline on the default simulated cohort (12 subjects × 10 min; ``--quick``: 4 × 3 min).

Two kinds of rows, all from one process run:

- ``final fit``: the estimator ``riemann-xdawn-ts`` builds, fitted once on the preprocessed windows, against the
  peer — stock pyRiemann ``make_pipeline(XdawnCovariances(4, "oas", "oas"), TangentSpace(), LogisticRegression)``
  fitted on the same windows (probabilities checked equal to the solvers' tolerance, 1e-6). Both are given the
  windows in the subspace they span: the common average reference leaves 60 channels of rank 59, where
  riemann-xdawn-ts solves Xdawn in that subspace by design and stock pyRiemann's would sit on the singular edge,
  so on the raw channels they solve different problems. The difference is the batched OAS estimate.
- ``train()``: the whole :func:`bci_brake.train` per pipeline (preprocessing, inner cross-validation, threshold,
  final fit); no peer exists for that, so the column stays empty.

The numbers depend on the cores available; pass ``OMP_NUM_THREADS`` / use ``taskset`` to pin them.
"""

from __future__ import annotations

import functools
import os
import tempfile
import time

import numpy as np

from .common import best_of, row

BENCH = "training"
PIPELINES = ("riemann-xdawn-ts", "riemann-mdm", "lda-haufe", "eegnet", "eeginception")


def _stock(random_state: int = 0):
    from pyriemann.estimation import XdawnCovariances
    from pyriemann.tangentspace import TangentSpace
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline

    return make_pipeline(XdawnCovariances(nfilter=4, estimator="oas", xdawn_estimator="oas"),
                         TangentSpace(metric="riemann"),
                         LogisticRegression(C=1.0, class_weight="balanced", max_iter=1000, random_state=random_state))


@functools.lru_cache(maxsize=2)
def _cohort(quick: bool):
    """Training windows of the simulated cohort and a description (simulated once per process and size)."""
    import bci_brake as bb

    n_subjects, minutes = (4, 3.0) if quick else (12, 10.0)
    with tempfile.TemporaryDirectory() as tmp:
        bb.simulate(os.path.join(tmp, "sim"), subjects=n_subjects, minutes=minutes, seed=0, progress=False)
        ws = bb.extract_windows(bb.read_dataset(os.path.join(tmp, "sim")), bb.WindowSpec())
    return ws, f"{n_subjects} simulated subjects × {minutes:g} min, {len(ws)} windows ({ws.class_counts()[1]} targets)"


def run(quick: bool = False, pipelines=PIPELINES, compare_fit: bool = True) -> list[dict]:
    """Rows for `pipelines` (default all five); `compare_fit` adds the final-fit row against stock pyRiemann."""
    import bci_brake as bb

    ws, cohort = _cohort(quick)
    rows = _final_fit_rows(ws, cohort) if compare_fit else []
    for name in pipelines:
        t0 = time.perf_counter()
        model = bb.train(ws, pipeline=name, progress=False)
        seconds = time.perf_counter() - t0
        metrics = model.card.metrics
        rows.append(row(BENCH, f"train() {name}", "s", seconds, None, False,
                        f"{metrics['inner_cv']}, inner-CV AUC {metrics['inner_cv_auc_mean']:.3f}; {cohort}"))
    return rows


def _final_fit_rows(ws, cohort: str) -> list[dict]:
    from bci_brake.pipelines import build_estimator, build_preprocessor, load_pipeline_config
    from bci_brake.pipelines.riemann import signal_subspace

    config = load_pipeline_config("riemann-xdawn-ts")
    pre = build_preprocessor(config, ws.sfreq, ws.spec.window_s)
    Xp = pre.transform(ws.X)
    basis = signal_subspace(Xp)
    if basis is not None:  # full rank in the subspace: the same problem for both
        Xp = np.einsum("cr,nct->nrt", basis, Xp)
    ours_model = build_estimator(config, pre.model_sfreq_)
    stock_model = _stock()
    t_ours = best_of(lambda: ours_model.fit(Xp, ws.y), repeat=2)
    t_stock = best_of(lambda: stock_model.fit(Xp, ws.y), repeat=2)
    probe = Xp[:500]
    # two fits: the tangent vectors agree to ~1e-14, the logistic regressions to their lbfgs tolerance (~1e-8)
    if not np.allclose(ours_model.predict_proba(probe), stock_model.predict_proba(probe), rtol=0, atol=1e-6):
        raise AssertionError("riemann-xdawn-ts and stock pyRiemann disagree on the same data")
    return [row(BENCH, "riemann-xdawn-ts final fit", "s", t_ours, t_stock, False,
                f"stock pyRiemann pipeline as peer; {cohort}")]


if __name__ == "__main__":
    from .common import main_for

    main_for(run)
