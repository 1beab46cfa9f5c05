"""Thread policy of scoring: use the cores a batch job has, never more than the process already allows.

Scoring runs in three settings: a batch job (labeling, evaluation) that owns the machine, a server worker that
shares it with other workers, and a :func:`~bci_brake.parallel.run_tasks` worker that was given a thread budget.
One rule serves all three: the scoring thread count is ``BCI_BRAKE_TORCH_THREADS`` (default ``min(2, cores)``),
capped by the library's current setting. The server sets torch to one thread per worker and ``run_tasks``
limits BLAS with threadpoolctl, so scoring inside them stays within those limits instead of fighting them.

Small matrix products are slower with several OpenBLAS threads than with one, and oversubscribed cores make it
far worse; the Riemannian fast path therefore issues only per-window products (below OpenBLAS's threading
threshold, so each runs on the calling thread) and spreads chunks of windows over its own worker threads.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

from ..validation import ConfigError

#: Environment variable with the number of scoring threads (torch intra-op threads, Riemannian chunk workers).
ENV_THREADS = "BCI_BRAKE_TORCH_THREADS"


def scoring_threads() -> int:
    """Upper bound on scoring threads: ``$BCI_BRAKE_TORCH_THREADS`` or ``min(2, os.cpu_count())``.

    Raises
    ------
    ConfigError
        When the variable is set to anything but a positive integer.
    """
    value = os.environ.get(ENV_THREADS, "").strip()
    if not value:
        return max(1, min(2, os.cpu_count() or 1))
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        raise ConfigError(f"{ENV_THREADS}: expected a positive integer, got {value!r}")
    return n


_blas_libs: list | None = None
_pool: ThreadPoolExecutor | None = None
_pool_size = 0
_init_lock = threading.Lock()


def blas_threads() -> int:
    """Threads NumPy's BLAS currently uses (1 inside a threadpoolctl ``threadpool_limits(1)`` block)."""
    global _blas_libs
    with _init_lock:
        if _blas_libs is None:
            from threadpoolctl import ThreadpoolController

            _blas_libs = ThreadpoolController().select(user_api="blas").lib_controllers
    return min((lib.get_num_threads() or 1 for lib in _blas_libs), default=1)


def chunk_workers() -> int:
    """Worker threads for chunks of one batch: :func:`scoring_threads` capped by the current BLAS setting."""
    return max(1, min(scoring_threads(), blas_threads()))


def _forget_pool() -> None:
    """In a forked child: the parent's pool threads do not exist there, so start afresh."""
    global _pool, _pool_size, _init_lock
    _pool, _pool_size, _init_lock = None, 0, threading.Lock()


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
