"""Same inputs, same bytes, whatever the BLAS threads, the worker processes or the state of the calling process.

OpenBLAS picks kernels and splits reductions by thread count, so results the README calls reproducible are
computed under :func:`bci_brake.threads.fixed_blas`. These tests prove it the way a second machine would: the
same work runs in fresh processes started with 1 and with 2 BLAS/OpenMP threads (and, inside each, with 1 and 2
worker processes), and every output is compared byte for byte with the others and with this process's own run.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest

import bci_brake as bb
from bci_brake import threads

#: Runs in a fresh interpreter: simulate, label, train and evaluate, then print the sha256 of every output.
PROBE = textwrap.dedent(
    """
    import hashlib, json, sys
    from pathlib import Path

    import pandas as pd

    import bci_brake as bb
    from bci_brake.labeling import label_dataset

    out, data, bundle_dir = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
    sha = lambda b: hashlib.sha256(b).hexdigest()
    tree = lambda root: {str(p.relative_to(root)): sha(p.read_bytes()) for p in sorted(root.rglob("*"))
                         if p.is_file()}
    from threadpoolctl import threadpool_info
    hashes = {"blas_threads": max([lib["num_threads"] for lib in threadpool_info()
                                   if lib["user_api"] == "blas"] or [1])}
    for n_jobs in (1, 2):
        root = out / f"sim-{n_jobs}"
        bb.simulate(root, subjects=2, minutes=1.0, seed=11, n_jobs=n_jobs, progress=False)
        hashes[f"simulate n_jobs={n_jobs}"] = tree(root)
    recs = bb.read_dataset(data)
    for n_jobs in (1, 2):
        path = out / f"labels-{n_jobs}.parquet"
        label_dataset(recs, bundle_dir, path, n_jobs=n_jobs, progress=False)
        hashes[f"labels n_jobs={n_jobs}"] = sha(path.read_bytes())
    ws = bb.extract_windows(recs, bb.WindowSpec())
    model = bb.train(ws, pipeline="riemann-xdawn-ts", progress=False)
    hashes["trained model: threshold and scores"] = sha(repr(model.threshold).encode() + model.predict_proba(ws.X).tobytes())
    untimed = lambda d: {k: v for k, v in d.items() if k not in ("fit_s", "score_s")}  # wall-clock columns
    for n_jobs in (1, 2):
        root = out / f"eval-{n_jobs}"
        bb.evaluate(recs, pipelines=["lda-haufe"], scheme="cross", out=root, n_jobs=n_jobs, progress=False,
                    report=False, n_permutations=20)
        folds = [untimed(json.loads(f.read_text())) for f in sorted((root / ".cache").rglob("*.json"))]
        table = pd.read_csv(root / "results.csv").drop(columns=["fit_s", "score_s"])
        hashes[f"evaluate n_jobs={n_jobs}"] = sha(json.dumps(folds).encode() + table.to_csv().encode())
    print(json.dumps(hashes))
    """
)


def _probe(tmp_path, sim_dataset, bundle_dir, blas_threads: int) -> dict:
    out = tmp_path / f"blas-{blas_threads}"
    out.mkdir()
    env = {**os.environ, "MPLBACKEND": "Agg"}
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = str(blas_threads)
    p = subprocess.run([sys.executable, "-c", PROBE, str(out), str(sim_dataset), str(bundle_dir)], env=env,
                       capture_output=True, text=True, timeout=900)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory, riemann_bundle):
    return riemann_bundle.save(tmp_path_factory.mktemp("determinism-bundle") / "riemann")


@pytest.mark.slow
def test_outputs_are_byte_identical_across_blas_threads_and_worker_processes(tmp_path, sim_dataset, bundle_dir):
    one = _probe(tmp_path, sim_dataset, bundle_dir, blas_threads=1)
    two = _probe(tmp_path, sim_dataset, bundle_dir, blas_threads=2)
    assert one.pop("blas_threads") == 1
    assert two.pop("blas_threads") == min(2, os.cpu_count() or 1)
    for what in one:
        assert one[what] == two[what], f"{what}: differs between 1 and 2 BLAS threads"
    for what in ("simulate", "labels", "evaluate"):
        assert one[f"{what} n_jobs=1"] == one[f"{what} n_jobs=2"], f"{what}: differs between 1 and 2 processes"
    assert any(k.endswith(".eeg") for k in one["simulate n_jobs=1"])

    # ...and equal to this process's own run, whatever earlier tests did to its thread settings
    path = tmp_path / "labels-here.parquet"
    from bci_brake.labeling import label_dataset

    label_dataset(bb.read_dataset(sim_dataset), bundle_dir, path, n_jobs=1, progress=False)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == one["labels n_jobs=1"]


def test_fixed_blas_runs_one_thread_and_restores_the_count():
    from threadpoolctl import threadpool_limits

    with threadpool_limits(2, user_api="blas"):
        before = threads._current_blas_threads()
        with threads.fixed_blas():
            assert threads._current_blas_threads() == 1
            assert threads.blas_threads() == before  # the budget chunk workers may use is unchanged
            with threads.fixed_blas():
                assert threads._current_blas_threads() == 1
            assert threads._current_blas_threads() == 1  # the inner block leaves the outer one's limit
        assert threads._current_blas_threads() == before


def test_fixed_blas_in_a_worker_thread_runs_one_thread_and_its_restore_holds():
    from threadpoolctl import threadpool_limits

    inside, entered, leave = [], threading.Event(), threading.Event()

    def worker():
        with threads.fixed_blas():
            inside.append(threads._current_blas_threads())
            entered.set()
            leave.wait(10)

    def in_worker(main_block: bool) -> None:
        entered.clear()
        leave.clear()
        t = threading.Thread(target=worker)
        with threads.fixed_blas() if main_block else contextlib.nullcontext():
            t.start()
            assert entered.wait(30)
        leave.set()  # the worker's block leaves last: it restores the count
        t.join()

    # threadpoolctl ignores OpenBLAS counts set by any thread but the one that set one first (here the main one)
    with threadpool_limits(2, user_api="blas"):
        before = threads._current_blas_threads()
        in_worker(main_block=False)
        assert inside == [1] and threads._current_blas_threads() == before
        in_worker(main_block=True)
        assert inside == [1, 1] and threads._current_blas_threads() == before


class _PerThreadOpenBLAS:
    """An OpenBLAS built on OpenMP, as threadpoolctl controls it: each thread has its own count (2 to start)."""

    internal_api, threading_layer = "openblas", "openmp"

    def __init__(self):
        self.local = threading.local()

    def get_num_threads(self):
        return getattr(self.local, "n", 2)

    def set_num_threads(self, n):
        self.local.n = n


def test_fixed_blas_sets_a_per_thread_count_in_each_thread_that_enters(monkeypatch):
    lib = _PerThreadOpenBLAS()
    monkeypatch.setattr(threads, "_blas_libs", [lib])
    inside = []

    def worker():  # enters while the main thread's block is open: a process-wide count would be set already
        with threads.fixed_blas():
            inside.append(lib.get_num_threads())
        inside.append(lib.get_num_threads())

    with threads.fixed_blas():
        assert lib.get_num_threads() == 1
        t = threading.Thread(target=worker)
        t.start()
        t.join(30)
    assert inside == [1, 2] and lib.get_num_threads() == 2


def test_fixed_blas_decorates_and_survives_errors():
    calls = []

    @threads.fixed_blas()
    def work():
        calls.append(threads._current_blas_threads())
        raise RuntimeError("boom")

    before = threads._current_blas_threads()
    with pytest.raises(RuntimeError):
        work()
    assert calls == [1] and threads._current_blas_threads() == before


def test_task_threads_restores_torch_and_environment(monkeypatch):
    torch = pytest.importorskip("torch")
    monkeypatch.setenv("OMP_NUM_THREADS", "7")
    before = torch.get_num_threads()
    with threads.task_threads(1):
        assert torch.get_num_threads() == 1 and os.environ["OMP_NUM_THREADS"] == "1"
        assert threads._current_blas_threads() == 1
    assert torch.get_num_threads() == before and os.environ["OMP_NUM_THREADS"] == "7"


def test_scoring_is_independent_of_the_callers_blas_threads(riemann_bundle, sim_dataset):
    from threadpoolctl import threadpool_limits

    ws = bb.extract_windows(bb.read_dataset(sim_dataset, subjects=["01"]), bb.WindowSpec())
    with threadpool_limits(1, user_api="blas"):
        single = riemann_bundle.predict_proba(ws.X)
    with threadpool_limits(2, user_api="blas"):
        double = riemann_bundle.predict_proba(ws.X)
    assert np.array_equal(single, double)


def test_fixed_blas_pins_every_blas_library_numpy_and_scipy_loaded():
    import scipy.linalg  # noqa: F401  SciPy's own OpenBLAS
    from threadpoolctl import threadpool_info

    with threads.fixed_blas():
        counts = {lib["filepath"]: lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}
    assert len(counts) >= 1 and set(counts.values()) == {1}, counts
