"""The one thread policy of bci-brake: how many threads BLAS, OpenMP and torch use, and what stays reproducible.

**Reproducibility.** OpenBLAS picks its kernels and splits its reductions by the number of threads it runs, so
the same matrix product can differ in the last bit between a process with two BLAS threads and one with one
(a joblib worker, a process started with ``OPENBLAS_NUM_THREADS=1``). Every computation whose output the
project promises byte for byte — simulated signals, scores and frame labels, evaluation folds, fitted
scikit-learn models — therefore runs inside :func:`fixed_blas`: one BLAS thread, whatever the process was
given, restored on exit. Parallelism comes from our own threads and processes over independent chunks, whose
boundaries never depend on the thread count.

**Scoring threads.** Scoring runs in three settings: a batch job (labeling, evaluation) that owns the machine, a
server worker that shares it with other workers, and a :func:`~bci_brake.parallel.run_tasks` worker that was
given a thread budget. One rule serves all three: the scoring thread count is ``BCI_BRAKE_TORCH_THREADS``
(default ``min(2, cores)``), capped by the library's current setting. The server sets torch to one thread per
worker and :func:`task_threads` limits each task, so scoring inside them stays within those limits.

**Training threads.** CNN training takes :func:`training_threads`: ``BCI_BRAKE_TORCH_THREADS`` when set, else half
the cores (at most 2), capped by torch's current setting.

Small matrix products are slower with several OpenBLAS threads than with one, and oversubscribed cores make it
far worse; the Riemannian fast path therefore issues only per-window products and spreads chunks of windows
over its own worker threads (:func:`executor`).

Every function here that changes a setting restores it: nothing leaks into the caller's process.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

from .validation import ConfigError

#: Environment variable with the number of scoring threads (torch intra-op threads, Riemannian chunk workers).
ENV_THREADS = "BCI_BRAKE_TORCH_THREADS"


def usable_cores() -> int:
    """Cores this process may run on: its CPU affinity where the system has one (``taskset``, a container's CPU
    set), else every core of the machine (``os.cpu_count()``), at least 1."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def scoring_threads() -> int:
    """Upper bound on scoring threads: ``$BCI_BRAKE_TORCH_THREADS`` or ``min(2, usable_cores())``.

    Raises
    ------
    ConfigError
        When the variable is set to anything but a positive integer.
    """
    value = os.environ.get(ENV_THREADS, "").strip()
    if not value:
        return min(2, usable_cores())
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        raise ConfigError(f"{ENV_THREADS}: expected a positive integer, got {value!r}")
    return n


def training_threads() -> int:
    """Torch threads for training a CNN: ``$BCI_BRAKE_TORCH_THREADS`` when set, else half the cores, at most 2.

    Training is the one long torch job that runs beside other work (the server, parallel folds, the rest of a
    shared machine), and OpenMP threads that must wait for busy cores cost far more than they give: on a 2-core
    machine, EEGNet trained 1.4× faster with two threads than with one while the machine was idle, but 2× slower
    beside one busy process and 3.8× slower beside two. Half the cores leaves that headroom; where the machine is
    known to be idle, the variable asks for more. The caller caps the count by torch's current setting
    (:meth:`~bci_brake.pipelines.cnn.CNNClassifier.fit` does), so a task's budget (:func:`task_threads`) holds.
    """
    if os.environ.get(ENV_THREADS, "").strip():
        return scoring_threads()
    return max(1, min(2, usable_cores() // 2))


_blas_libs: list | None = None
_pool: ThreadPoolExecutor | None = None
_pool_size = 0
_init_lock = threading.Lock()


def blas_threads() -> int:
    """BLAS threads this process may use: 1 inside a threadpoolctl ``threadpool_limits(1)`` block (a task's
    budget), but what it had before :func:`fixed_blas` inside that block (a reproducibility rule, not a budget)."""
    if _fixed_depth:
        return _fixed_budget
    return _current_blas_threads()


def _current_blas_threads() -> int:
    return min((lib.get_num_threads() or 1 for lib in _blas_controllers()), default=1)


def _blas_controllers() -> list:
    """threadpoolctl's controllers of the BLAS libraries of NumPy and SciPy (scanned once per process)."""
    global _blas_libs
    with _init_lock:
        if _blas_libs is None:
            import scipy.linalg  # noqa: F401  SciPy ships its own OpenBLAS, loaded with scipy.linalg: scan it too
            from threadpoolctl import ThreadpoolController

            _blas_libs = ThreadpoolController().select(user_api="blas").lib_controllers
    return _blas_libs


def chunk_workers() -> int:
    """Worker threads for chunks of one batch: :func:`scoring_threads` capped by the current BLAS setting."""
    return max(1, min(scoring_threads(), blas_threads()))


def _forget_pool() -> None:
    """In a forked child: the parent's pool threads, and any thread inside :func:`fixed_blas`, do not exist there,
    so start afresh (the child keeps the BLAS counts it inherited)."""
    global _pool, _pool_size, _init_lock, _fixed_lock, _fixed_depth, _fixed_saved
    _pool, _pool_size, _init_lock = None, 0, threading.Lock()
    _fixed_lock, _fixed_depth, _fixed_saved = threading.Lock(), 0, []


os.register_at_fork(after_in_child=_forget_pool)


def executor(n_workers: int) -> ThreadPoolExecutor:
    """The shared chunk pool, with at least `n_workers` threads."""
    global _pool, _pool_size
    with _init_lock:
        if _pool is None or _pool_size < n_workers:
            old, _pool = _pool, ThreadPoolExecutor(max_workers=n_workers, thread_name_prefix="bci-brake-score")
            _pool_size = n_workers
            if old is not None:
                old.shutdown(wait=False)  # chunks already submitted to it still finish
    return _pool


@contextlib.contextmanager
def torch_threads(n: int | None = None) -> Iterator[int]:
    """Run torch with `n` intra-op threads (default :func:`scoring_threads`, capped by torch's current count).

    Torch's setting belongs to the calling thread (OpenMP), so concurrent blocks in different threads do not
    interfere; the previous value is restored on exit.

    Yields
    ------
    n : int
        The thread count in effect inside the block.
    """
    import torch

    before = torch.get_num_threads()
    n = max(1, int(n) if n is not None else min(scoring_threads(), before))
    if n != before:
        torch.set_num_threads(n)
    try:
        yield n
    finally:
        if n != before:
            torch.set_num_threads(before)


@contextlib.contextmanager
def fixed_blas() -> Iterator[None]:
    """Run the block with one BLAS thread (OpenBLAS, MKL, BLIS), so its results do not depend on the thread
    count the process was started with; the previous counts are restored on exit.

    Nested blocks and blocks in concurrent threads are safe: a process-wide count is only ever set to 1 inside,
    and the last block to leave restores what was there before the first one; an OpenBLAS built on OpenMP keeps
    a count per thread, which each thread that enters sets and restores for itself. A ``threadpool_limits``
    block of another thread (scikit-learn opens some) that ends while a block here runs sets the process-wide
    count under it. It costs a few µs (direct calls into the libraries, not a new threadpoolctl scan), so
    scoring a single window can afford it.
    """
    global _fixed_depth, _fixed_saved, _fixed_budget
    libs = _blas_controllers()
    own = [(lib, n) for lib in libs if _per_thread(lib) and (n := lib.get_num_threads()) != 1]
    for lib, _ in own:
        lib.set_num_threads(1)
    with _fixed_lock:
        if _fixed_depth == 0:
            _fixed_saved = [(lib, lib.get_num_threads()) for lib in libs if not _per_thread(lib)]
            _fixed_budget = min((n or 1 for _, n in _fixed_saved + own), default=1)
            for lib, n in _fixed_saved:
                if n != 1:
                    _set_blas_threads(lib, 1)
        _fixed_depth += 1
    try:
        yield
    finally:
        with _fixed_lock:
            _fixed_depth -= 1
            if _fixed_depth == 0:
                for lib, n in _fixed_saved:
                    if n != 1:
                        _set_blas_threads(lib, n)
        for lib, n in own:
            lib.set_num_threads(n)


def _per_thread(lib) -> bool:
    """True for an OpenBLAS built on OpenMP: its count (``omp_set_num_threads``) belongs to the calling thread."""
    return getattr(lib, "internal_api", None) == "openblas" and getattr(lib, "threading_layer", None) == "openmp"


def _set_blas_threads(lib, n: int) -> None:
    """Set `lib`'s process-wide thread count from whichever thread calls: threadpoolctl (3.8) lets only the first
    thread that sets an OpenBLAS count change it and silently ignores every other thread, so a block in a worker
    thread ran with the process's BLAS threads, and a restore by one was lost. :func:`fixed_blas` serialises its
    own changes; a threadpoolctl without the direct setter is called as before (the worker-thread test then
    fails)."""
    getattr(lib, "_real_set_num_threads", lib.set_num_threads)(n)


_fixed_lock = threading.Lock()
_fixed_depth = 0
_fixed_saved: list = []  # (library controller, thread count before the outermost block)
_fixed_budget = 1


@contextlib.contextmanager
def task_threads(n: int) -> Iterator[None]:
    """Give one worker task `n` threads for BLAS, OpenMP and torch (so N parallel tasks do not oversubscribe
    the cores); every setting, ``OMP_NUM_THREADS`` included, is restored on exit.

    The settings are process-wide: a worker process runs one task at a time (joblib's processes; dask workers
    started with ``--nthreads 1``, as :func:`~bci_brake.parallel.run_tasks` documents). A torch first imported
    inside the task starts from ``OMP_NUM_THREADS`` and keeps that count afterwards; there was none to restore.
    """
    import sys

    from threadpoolctl import threadpool_limits

    n = max(1, int(n))
    env_before = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = str(n)  # read by torch when it is first imported inside the task
    torch = sys.modules.get("torch")
    torch_before = torch.get_num_threads() if torch is not None else None
    if torch is not None:
        torch.set_num_threads(n)
    try:
        with threadpool_limits(limits=n):
            yield
    finally:
        if env_before is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = env_before
        if torch_before is not None:
            torch.set_num_threads(torch_before)
