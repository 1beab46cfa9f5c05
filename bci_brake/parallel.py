"""Run independent tasks (evaluation folds, per-recording labeling) locally or on a dask.distributed cluster.

One call, three engines:

- ``scheduler=None``: joblib's ``loky`` process pool on this machine (``n_jobs`` processes; 1 = in-process);
- ``scheduler="local:N"``: a throw-away :class:`distributed.LocalCluster` of N single-threaded worker
  processes on 127.0.0.1, closed when the call returns;
- ``scheduler="tcp://HOST:PORT"``: an existing dask scheduler (``dask scheduler`` + ``dask worker --nthreads 1``),
  the engine to adopt when one machine is not enough. Workers need ``bci-brake`` installed and read the data
  paths the tasks name, so use a shared file system or ship arrays in the tasks. Thread limits are per process,
  so each worker runs one task at a time (``--nthreads 1``).

Functions and tasks must be picklable: top-level functions and plain data. Data every task needs (a large
window set) goes in ``shared``: it is shipped once per call — a memory-mapped joblib file locally, a broadcast
``scatter`` on dask — instead of once per task. Each worker task runs with BLAS,
OpenMP and torch limited to one thread (``threads`` to change it), so N parallel tasks do not oversubscribe the
cores; an in-process run (``n_jobs=1``) keeps the library defaults.
"""

from __future__ import annotations

import contextlib
import re
import signal
import sys
import tempfile
import threading
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from .threads import usable_cores
from .validation import BciBrakeError, ValidationError, check_count

_LOCAL = re.compile(r"^local:(\d+)$")
_TCP = re.compile(r"^tcp://[^:/\s]+:\d+$")


class SchedulerError(BciBrakeError, ConnectionError):
    """A dask scheduler cannot be reached, or its connection was lost during a run."""


class WorkerLostError(BciBrakeError, RuntimeError):
    """A worker process died while running a task: killed for its memory, or crashed."""


_LOST = ("workers: expected every task to finish, got a worker process that died ({}): killed for memory or crashed; "
         "run fewer tasks at once (--n-jobs, fewer dask workers per machine) or give each more memory")


class Terminated(SystemExit):
    """The ``SystemExit(128 + 15)`` of a SIGTERM under :func:`sigterm_unwinds`, told apart from other exits so a
    caller can say what ended it, as it says so for Ctrl-C."""


@contextlib.contextmanager
def sigterm_unwinds() -> Iterator[None]:
    """SIGTERM (a supervisor, ``timeout``) unwinds like Ctrl-C while the block runs: :class:`Terminated`
    (``SystemExit(128 + 15)``), so the servers, worker pools and temporary folders a caller started are stopped and
    removed on the way out (by default the process ends at once and leaves its children running). The previous
    handler is restored on exit; call it in the main thread."""
    def unwind(signum, frame):  # later SIGTERMs (supervisors resend) are ignored: they would cut the clean-up short
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise Terminated(128 + signum)

    previous = signal.signal(signal.SIGTERM, unwind)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def parse_scheduler(scheduler: str | None) -> tuple[str, Any]:
    """Classify a scheduler address.

    Returns
    -------
    kind, value : ("joblib", None) | ("local", n_workers) | ("tcp", address)
    """
    if scheduler is None or scheduler == "":
        return "joblib", None
    s = str(scheduler).strip()
    m = _LOCAL.match(s)
    if m and int(m.group(1)) >= 1:
        return "local", int(m.group(1))
    if _TCP.match(s):
        return "tcp", s
    raise ValidationError(f"scheduler: expected tcp://HOST:PORT or local:N (N >= 1), got {scheduler!r}")


def check_scheduler(scheduler: str | None, connect_timeout_s: float = 10.0) -> None:
    """Refuse a scheduler address that :func:`run_tasks` would refuse, before any work (run_tasks finds out only
    when its tasks are ready, once the data are read): a typo, or a ``tcp://`` scheduler that does not answer
    within `connect_timeout_s` seconds.

    Raises
    ------
    ValidationError
        An address of neither form.
    SchedulerError
        No dask scheduler answers at the ``tcp://`` address.
    """
    kind, value = parse_scheduler(scheduler)
    if kind == "tcp":
        _check_scheduler(value, connect_timeout_s)


def run_tasks(
    fn: Callable[[Any], Any],
    tasks: Iterable[Any],
    scheduler: str | None = None,
    n_jobs: int | None = None,
    progress: bool = True,
    desc: str = "",
    on_result: Callable[[int, Any], None] | None = None,
    shared: Any = None,
    threads: int = 1,
    connect_timeout_s: float = 10.0,
) -> list:
    """Apply `fn` to every task, in parallel, and return the results in task order.

    Parameters
    ----------
    fn : callable
        ``fn(task) -> result``, or ``fn(task, shared) -> result`` when `shared` is given; a top-level
        (picklable) function.
    tasks : iterable
        One argument per call; each must be picklable.
    scheduler : str, optional
        None (joblib on this machine), ``"local:N"`` or ``"tcp://HOST:PORT"`` (dask.distributed).
    n_jobs : int, optional
        joblib processes (default ``min(usable cores, n_tasks)``, :func:`~bci_brake.threads.usable_cores`);
        ignored with a scheduler.
    progress : bool
        Show a tqdm bar that advances as tasks finish.
    desc : str
        Label of the progress bar.
    on_result : callable, optional
        ``on_result(index, result)`` called in *this* process as each task finishes (completion order), e.g.
        to checkpoint results so an interrupted run can resume. Results that finished before a failing task
        are passed to it before the failure is raised.
    shared : object, optional
        Read-only data passed to every call as the second argument, shipped once (NumPy arrays inside it
        arrive memory-mapped and read-only in local worker processes).
    threads : int
        Threads per worker task for BLAS, OpenMP and torch.
    connect_timeout_s : float
        How long to wait for a ``tcp://`` scheduler, seconds.

    Returns
    -------
    results : list
        ``[fn(task) for task in tasks]`` (or ``fn(task, shared)``).

    Raises
    ------
    SchedulerError
        The ``tcp://`` scheduler cannot be reached within `connect_timeout_s`, or the connection to a
        scheduler is lost during the run.
    WorkerLostError
        A worker process died while running a task (killed for memory, a crash).
    Exception
        The first exception a task raised, re-raised here with its original type.
    """
    kind, value = parse_scheduler(scheduler)
    tasks = list(tasks)
    if not tasks:
        return []
    if n_jobs is not None:
        n_jobs = check_count(n_jobs, "n_jobs")
    results: list = [None] * len(tasks)
    bar = _bar(len(tasks), desc, progress)

    def done(i: int, result: Any) -> None:
        results[i] = result
        if on_result is not None:
            on_result(i, result)
        bar.update(1)

    try:
        if kind == "joblib":
            _run_joblib(fn, tasks, n_jobs, threads, shared, done)
        else:
            _run_dask(fn, tasks, kind, value, threads, connect_timeout_s, shared, done)
    finally:
        bar.close()
    return results


def _bar(total: int, desc: str, progress: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc or "tasks", unit="task", disable=not progress, file=sys.stderr)


def _run_joblib(fn, tasks, n_jobs, threads, shared, done) -> None:
    n_jobs = min(usable_cores(), len(tasks)) if n_jobs is None else min(int(n_jobs), len(tasks))
    if n_jobs == 1:
        for i, task in enumerate(tasks):
            done(i, fn(task) if shared is None else fn(task, shared))
        return
    import joblib

    with tempfile.TemporaryDirectory(prefix=_shared_prefix()) as tmp:
        ref = None
        if shared is not None:
            ref = _SharedFile(str(Path(tmp) / "shared.joblib"))
            joblib.dump(shared, ref.path)
        gen = joblib.Parallel(n_jobs=n_jobs, backend="loky", return_as="generator_unordered")(
            joblib.delayed(_indexed_call)(fn, i, task, threads, ref) for i, task in enumerate(tasks)
        )
        with warnings.catch_warnings():
            # loky's leak check counts the touched pages of the memory-mapped shared data as leaked memory: the
            # worker leaves between two tasks and a fresh one takes the next, so nothing is lost but the warning
            warnings.filterwarnings("ignore", message="A worker stopped while some jobs were given to the executor",
                                    category=UserWarning)
            try:
                for i, result in gen:
                    done(i, result)
            except joblib.externals.loky.process_executor.TerminatedWorkerError as exc:
                codes = re.search(r"exit codes of the workers are \{([^}]*)\}", str(exc))
                why = f"exit codes {codes.group(1)}" if codes else "no exit code"
                raise WorkerLostError(_LOST.format(why)) from None


def _shared_prefix() -> str:
    """Name prefix of this call's folder for the shared data, with this host and process; the folders of this
    host's processes that no longer run are removed first: a run killed by SIGKILL or SIGTERM (no ``finally``
    runs) left its copy of the whole window set in the temporary folder."""
    from .atomic import owned_prefix, remove_orphans

    remove_orphans(Path(tempfile.gettempdir()), "bci-brake-shared")
    return owned_prefix("bci-brake-shared")


def _run_dask(fn, tasks, kind, value, threads, connect_timeout_s, shared, done) -> None:
    import distributed

    cluster = None
    if kind == "local":
        cluster = distributed.LocalCluster(
            n_workers=value, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
            silence_logs=50,  # a task's error reaches the caller, who reports it in one line; no worker traceback
        )
        address = cluster
    else:
        address = value
        _check_scheduler(value, connect_timeout_s)
    try:
        try:
            client = distributed.Client(address, timeout=connect_timeout_s, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise SchedulerError(f"scheduler {value}: could not connect ({exc})") from None
        try:
            n = len(tasks)
            # in a list: a dict scattered alone is keyed by its own keys cluster-wide, so two runs at once that
            # share a key (every evaluation's default window spec) would read each other's data
            ref = None if shared is None else client.scatter([shared], broadcast=True, hash=False)[0]
            futures = client.map(_indexed_call, [fn] * n, range(n), tasks, [threads] * n, [ref] * n, pure=False)
            try:
                for fut in distributed.as_completed(futures, loop=client.loop):
                    try:
                        i, result = fut.result()
                    except distributed.scheduler.KilledWorker as exc:  # dask retried it on other workers first
                        raise WorkerLostError(_LOST.format(f"on {exc.allowed_failures + 1} workers in turn")) from None
                    except distributed.client.FutureCancelledError as exc:
                        if exc.reason != "scheduler-connection-lost":
                            raise
                        # the scheduler stopped or the network failed: finished tasks were passed to `done`
                        raise SchedulerError(f"scheduler {value if kind == 'tcp' else f'local:{value}'}: expected "
                                             "its connection kept through the run, got it lost") from None
                    done(i, result)
            except BaseException:
                client.cancel(futures)
                raise
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _check_scheduler(address: str, timeout_s: float) -> None:
    """Refuse `address` unless a dask peer completes the handshake within `timeout_s` seconds.

    distributed bounds the TCP connection by its timeout but not the handshake read after it: a service of
    another kind on the port hung the client for good (an HTTP server, such as the dashboard's port) or had it
    read its banner as a frame length (an SSH server: a MemoryError). The probe runs in a thread of its own, so
    a caller inside a running event loop (a notebook) can use it.
    """
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from distributed.comm import connect

    async def handshake() -> None:
        comm = await connect(address, timeout=timeout_s)
        await comm.close()

    with ThreadPoolExecutor(1) as pool:
        try:
            pool.submit(asyncio.run, asyncio.wait_for(handshake(), timeout_s)).result()
        except (OSError, TimeoutError) as exc:
            why = str(exc) or f"no dask handshake within {timeout_s:g} s"  # wait_for's TimeoutError says nothing
            raise SchedulerError(f"scheduler {address}: could not connect ({why})") from None
        except Exception as exc:  # an answer that is no dask message
            raise SchedulerError(f"scheduler {address}: expected a dask scheduler, got a service of "
                                 f"another kind ({type(exc).__name__})") from None


class _SharedFile:
    """A joblib dump of the shared data; each worker process loads it once, memory-mapped."""

    _loaded: dict[str, Any] = {}

    def __init__(self, path: str):
        self.path = path

    def load(self) -> Any:
        if self.path not in self._loaded:
            import joblib

            self._loaded.clear()  # one call's data at a time per worker process
            self._loaded[self.path] = joblib.load(self.path, mmap_mode="r")
        return self._loaded[self.path]


def _indexed_call(fn, i: int, task, threads: int, shared=None):
    """Worker side: run one task with limited threads; return ``(i, result)``."""
    from tqdm import tqdm

    from .threads import task_threads

    if not hasattr(tqdm, "_lock"):
        # a task's bar (even a disabled one) would create tqdm's multiprocessing lock, a named semaphore: a worker
        # killed when another task fails or on Ctrl-C leaves it to the resource tracker, which then warns of leaked
        # semaphores after the run's one error line. A worker's lock guards this process's bars only anyway.
        tqdm.set_lock(threading.RLock())
    if isinstance(shared, _SharedFile):
        shared = shared.load()
    with task_threads(threads):
        return i, (fn(task) if shared is None else fn(task, shared))


__all__ = ["SchedulerError", "Terminated", "WorkerLostError", "check_scheduler", "parse_scheduler", "run_tasks",
           "sigterm_unwinds"]
