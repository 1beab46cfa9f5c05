"""run_tasks: joblib locally, dask.distributed with local:N and with a LocalCluster started here."""

from __future__ import annotations

import math
import operator
import os
import socket
import time

import numpy as np
import pytest

from bci_brake.parallel import SchedulerError, parse_scheduler, run_tasks, sigterm_unwinds
from bci_brake.validation import BciBrakeError, ValidationError

# Standard-library functions: picklable by reference in any worker process.
TASKS = [3, 1, 4, 1, 5, 9, 2, 6]
EXPECTED = [math.factorial(t) for t in TASKS]


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_joblib_results_in_task_order_and_callback_sees_each(n_jobs):
    seen = {}
    out = run_tasks(math.factorial, TASKS, n_jobs=n_jobs, progress=False, on_result=seen.__setitem__)
    assert out == EXPECTED
    assert seen == dict(enumerate(EXPECTED))


def test_empty_tasks_give_empty_list():
    assert run_tasks(math.factorial, [], progress=False) == []


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_task_exception_keeps_its_type(n_jobs):
    with pytest.raises(ValueError, match="math domain error"):
        run_tasks(math.sqrt, [4.0, -1.0, 9.0], n_jobs=n_jobs, progress=False)


def _refused(status):
    from bci_brake.client import BrakeClientError

    raise BrakeClientError(status, "window: expected 60 channels, got 59", field="window")


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_a_server_refusal_in_a_worker_keeps_its_type_and_fields(n_jobs):
    # labeling through a server in worker processes: the refusal was no picklable result, so the run ended in
    # loky's BrokenProcessPool ("A result has failed to un-serialize") and a traceback
    from bci_brake.client import BrakeClientError

    with pytest.raises(BrakeClientError, match="422: window: expected 60 channels") as info:
        run_tasks(_refused, [422, 422], n_jobs=n_jobs, progress=False)
    assert (info.value.status, info.value.message, info.value.field) == (
        422, "window: expected 60 channels, got 59", "window")


def _bar_then(delay_s):
    from tqdm.auto import tqdm

    tqdm(range(1), disable=True)  # as the training and labeling tasks' (silent) bars
    time.sleep(abs(delay_s))
    if delay_s < 0:
        raise ValueError("task failed")
    return delay_s


def test_a_failed_parallel_run_leaves_no_semaphore_behind():
    # joblib kills the workers when a task fails; the multiprocessing lock that a task's tqdm bar had created in
    # each of them was left to the resource tracker, which printed "There appear to be 2 leaked semaphore
    # objects" after the CLI's one error line
    import subprocess
    import sys
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[1])
    code = ("from bci_brake.parallel import run_tasks\nfrom tests.test_parallel import _bar_then\n"
            "try:\n    run_tasks(_bar_then, [30.0, -0.5], n_jobs=2, progress=False)\n"
            "except ValueError as exc:\n    print(exc)\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=root,
                          env=env)
    assert done.returncode == 0 and done.stdout == "task failed\n", done.stderr
    assert "leaked" not in done.stderr, done.stderr


def test_results_before_a_failure_reach_the_callback():
    seen = {}
    with pytest.raises(ValueError):
        run_tasks(math.sqrt, [4.0, 16.0, -1.0], n_jobs=1, progress=False, on_result=seen.__setitem__)
    assert seen == {0: 2.0, 1: 4.0}


@pytest.mark.parametrize(
    "value, expected",
    [(None, ("joblib", None)), ("local:3", ("local", 3)), ("tcp://127.0.0.1:8786", ("tcp", "tcp://127.0.0.1:8786"))],
)
def test_parse_scheduler(value, expected):
    assert parse_scheduler(value) == expected


@pytest.mark.parametrize("bad", ["local:0", "local:x", "127.0.0.1:8786", "http://h:1", "tcp://host"])
def test_bad_scheduler_is_a_validation_error(bad):
    with pytest.raises(ValidationError, match="scheduler: expected tcp://HOST:PORT or local:N"):
        run_tasks(math.factorial, TASKS, scheduler=bad, progress=False)


def test_bad_n_jobs_is_a_validation_error():
    with pytest.raises(ValidationError, match="n_jobs: expected a positive integer"):
        run_tasks(math.factorial, TASKS, n_jobs=0, progress=False)


@pytest.mark.integration
def test_local_n_scheduler():
    seen = {}
    out = run_tasks(math.factorial, TASKS, scheduler="local:2", progress=False, on_result=seen.__setitem__)
    assert out == EXPECTED
    assert seen == dict(enumerate(EXPECTED))


def _first_value_after(delay_s: float, shared: dict) -> float:
    time.sleep(delay_s)
    return float(shared["spec"][0])


@pytest.mark.integration
def test_tcp_scheduler_of_a_local_cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        assert run_tasks(math.factorial, TASKS, scheduler=address, progress=False) == EXPECTED
        with pytest.raises(ValueError, match="math domain error"):
            run_tasks(math.sqrt, [1.0, -1.0], scheduler=address, progress=False)
        # the cluster stays usable after a failed call (the client cancelled and closed cleanly)
        assert run_tasks(math.factorial, [5], scheduler=address, progress=False) == [120]
        # two runs at once whose shared data have the same keys each read their own (scattered dicts were keyed
        # by their keys cluster-wide: the second run read the first one's)
        import threading

        first = {}
        slow = threading.Thread(target=lambda: first.setdefault("out", run_tasks(
            _first_value_after, [0.5] * 4, scheduler=address, shared={"spec": np.full(10, 1.0)}, progress=False)))
        slow.start()
        time.sleep(0.3)
        second = run_tasks(_first_value_after, [0.0] * 4, scheduler=address, shared={"spec": np.full(10, 2.0)},
                           progress=False)
        slow.join(60)
        assert first["out"] == [1.0] * 4 and second == [2.0] * 4


@pytest.mark.integration
def test_unreachable_scheduler_is_one_clear_error():
    with socket.socket() as s:  # a port nobody listens on: bind, read it, close
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(SchedulerError, match=rf"scheduler tcp://127.0.0.1:{port}: could not connect") as info:
        run_tasks(math.factorial, TASKS, scheduler=f"tcp://127.0.0.1:{port}", progress=False,
                  connect_timeout_s=2)
    assert isinstance(info.value, BciBrakeError)


@pytest.mark.parametrize(
    "scheduler, n_jobs, detail",
    [(None, 2, r"exit codes EXIT\(3\)(, EXIT\(3\))?"), pytest.param("local:2", None, "on 4 workers in turn",
                                                     marks=pytest.mark.integration)],
)
def test_a_worker_process_that_dies_is_one_clear_error(scheduler, n_jobs, detail):
    # a task that kills its process (the OS's OOM killer, a crash): loky's TerminatedWorkerError and dask's
    # KilledWorker reached the CLI as tracebacks
    from bci_brake.parallel import WorkerLostError

    with pytest.raises(WorkerLostError, match=rf"workers: expected every task to finish, got a worker process that "
                                              rf"died \({detail}\)") as info:
        run_tasks(os._exit, [3, 3], scheduler=scheduler, n_jobs=n_jobs, progress=False)
    assert isinstance(info.value, BciBrakeError)


@pytest.mark.integration
def test_a_scheduler_lost_mid_run_is_one_clear_error():
    # the futures were cancelled with "scheduler-connection-lost", a FutureCancelledError that the CLI printed as
    # a traceback
    import threading

    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=50)
    address = cluster.scheduler_address
    closing = []

    def close_after_the_first(i, result):  # mid-run by construction, however slow the machine
        if not closing:
            closing.append(threading.Thread(target=cluster.close))
            closing[0].start()

    try:
        with pytest.raises(SchedulerError, match=rf"scheduler {address}: expected its connection kept through the "
                                                 "run, got it lost"):
            run_tasks(time.sleep, [1.0] * 20, scheduler=address, progress=False, on_result=close_after_the_first)
    finally:
        for thread in closing:
            thread.join()
        cluster.close()


@pytest.mark.integration
@pytest.mark.parametrize("banner, expected", [
    (b"SSH-2.0-OpenSSH_9.6\r\n", "expected a dask scheduler, got a service of another kind"),
    (None, "could not connect \\(no dask handshake within 2 s\\)"),  # silent, as an HTTP server awaiting a request
])
def test_a_service_of_another_kind_is_one_clear_error(banner, expected):
    # distributed's timeout bounded the TCP connection only: a silent peer hung the client for good, and an SSH
    # banner read as a frame length raised a MemoryError
    import threading

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    port = server.getsockname()[1]
    accepted = []

    def serve():
        try:
            while True:
                conn, _ = server.accept()
                accepted.append(conn)
                if banner:
                    conn.sendall(banner)
        except OSError:  # the listening socket was closed
            pass

    threading.Thread(target=serve, daemon=True).start()
    try:
        with pytest.raises(SchedulerError, match=rf"scheduler tcp://127.0.0.1:{port}: {expected}"):
            run_tasks(math.factorial, TASKS, scheduler=f"tcp://127.0.0.1:{port}", progress=False,
                      connect_timeout_s=2)
    finally:
        server.close()
        for conn in accepted:
            conn.close()


@pytest.mark.parametrize("scheduler", [None, pytest.param("local:2", marks=pytest.mark.integration)])
def test_worker_tasks_run_single_threaded(scheduler):
    out = run_tasks(os.getenv, ["OMP_NUM_THREADS"] * 3, scheduler=scheduler, n_jobs=2, progress=False)
    assert out == ["1", "1", "1"]


@pytest.mark.parametrize(
    "scheduler, n_jobs", [(None, 1), (None, 2), pytest.param("local:2", None, marks=pytest.mark.integration)]
)
def test_shared_data_reaches_every_task(scheduler, n_jobs):
    shared = np.arange(300_000, dtype=np.float64)  # 2.4 MB: above joblib's memmapping threshold
    out = run_tasks(operator.mul, [1.0, 2.0, 3.0], scheduler=scheduler, n_jobs=n_jobs, shared=shared,
                    progress=False)
    for k, arr in zip([1.0, 2.0, 3.0], out):
        np.testing.assert_array_equal(arr, k * shared)


def test_shared_data_folders_of_killed_runs_are_removed(tmp_path, monkeypatch):
    """A run killed by SIGKILL left its shared data in the temporary folder: the next call removes it, and keeps
    the folders of processes that still run and of other programs."""
    import subprocess
    import sys
    import tempfile

    from bci_brake.atomic import _host

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = tmp_path / f"bci-brake-shared-{_host()}-{int(gone.stdout)}-abc123"
    alive = tmp_path / f"bci-brake-shared-{_host()}-{os.getppid()}-def456"
    other = tmp_path / "bci-brake-shared-elsewhere-1-x"
    for folder in (dead, alive, other):
        folder.mkdir()
        (folder / "shared.joblib").write_bytes(b"windows")
    out = run_tasks(operator.mul, [1.0, 2.0], n_jobs=2, shared=np.arange(3.0), progress=False)
    np.testing.assert_array_equal(out[1], 2.0 * np.arange(3.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([alive.name, other.name])  # and none of this run


def test_without_a_process_probe_no_folder_is_taken_for_an_orphan(tmp_path, monkeypatch):
    """On Windows os.kill(pid, 0) is no probe (it sends Ctrl-C to, or terminates, that process): nothing is
    removed, and no other process is signalled."""
    import subprocess
    import sys

    from bci_brake import atomic

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = tmp_path / f"bci-brake-shared-{atomic._host()}-{int(gone.stdout)}-abc123"
    dead.mkdir()

    def kill(*args):
        raise AssertionError(f"os.kill{args}")

    monkeypatch.setattr(atomic.sys, "platform", "win32")
    monkeypatch.setattr(atomic.os, "kill", kill)
    atomic.remove_orphans(tmp_path, "bci-brake-shared")
    assert dead.is_dir()


def test_orphans_of_another_user_in_a_shared_folder_or_that_cannot_be_removed_are_left(tmp_path, monkeypatch):
    """A sticky folder (/tmp) holds other users' entries too: theirs are left there (elsewhere they are removed),
    and one that cannot be removed (sticky /tmp refuses another user's file) does not stop the caller."""
    import stat
    import subprocess
    import sys

    from bci_brake import atomic

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)

    def orphans():
        dead = [tmp_path / f"bci-brake-shared-{atomic._host()}-{int(gone.stdout)}-{tag}" for tag in ("dir", "file")]
        dead[0].mkdir(exist_ok=True)
        dead[1].write_text("x")
        return dead

    dead = orphans()
    monkeypatch.setattr(atomic.os, "getuid", lambda: os.stat(tmp_path).st_uid + 1)  # someone else's entries
    atomic.remove_orphans(tmp_path, "bci-brake-shared")
    assert not any(p.exists() for p in dead)  # not a shared folder: a killed run's leftovers, whoever made them
    dead = orphans()
    tmp_path.chmod(tmp_path.stat().st_mode | stat.S_ISVTX)
    if not tmp_path.stat().st_mode & stat.S_ISVTX:
        pytest.skip("a file system that ignores the sticky bit")
    atomic.remove_orphans(tmp_path, "bci-brake-shared")
    assert all(p.exists() for p in dead)
    monkeypatch.undo()

    def refused(path):
        raise PermissionError(1, "Operation not permitted", str(path))

    monkeypatch.setattr(atomic, "_remove", refused)
    atomic.remove_orphans(tmp_path, "bci-brake-shared")
    assert all(p.exists() for p in dead)
    monkeypatch.undo()
    atomic.remove_orphans(tmp_path, "bci-brake-shared")  # this user's, also in a shared folder
    assert not any(p.exists() for p in dead)


def test_a_second_sigterm_is_ignored_while_the_first_unwinds():
    """A supervisor that resent SIGTERM cut the clean-up of the first short (a server left in its wait)."""
    import signal

    previous = signal.getsignal(signal.SIGTERM)
    with pytest.raises(SystemExit) as stopped, sigterm_unwinds():
        try:
            signal.getsignal(signal.SIGTERM)(signal.SIGTERM, None)
        finally:
            during = signal.getsignal(signal.SIGTERM)
    assert stopped.value.code == 128 + signal.SIGTERM and during is signal.SIG_IGN
    assert signal.getsignal(signal.SIGTERM) is previous  # restored after the block, as before it
