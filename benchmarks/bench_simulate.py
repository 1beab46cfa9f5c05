"""Simulation speed and memory: the default cohort (12 subjects × 10 min at 200 Hz) on two worker processes.

There is no stock peer for this: rows have ``peer=None``. The cohort runs in a fresh interpreter so that its
peak memory (the larger of its own ``VmHWM`` and its joblib workers' peak RSS from its ``RUSAGE_CHILDREN``) is
its own; one subject is also timed and traced (tracemalloc) in this process.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

from .common import row

_COHORT = """
import json, resource, sys, time
import bci_brake as bb
t0 = time.perf_counter()
bb.simulate(sys.argv[1], subjects=int(sys.argv[2]), minutes=float(sys.argv[3]), n_jobs=2, progress=False)
wall = time.perf_counter() - t0
from joblib.externals.loky import get_reusable_executor
get_reusable_executor().shutdown(wait=True)  # the workers reaped, so that RUSAGE_CHILDREN holds them
try:  # this process's own peak: its ru_maxrss starts at the RSS of the process that started it
    own = int(open("/proc/self/status").read().split("VmHWM:")[1].split()[0])
except (OSError, IndexError):
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"wall_s": wall, "rss_kib": max(own, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)}))
"""


def _cohort(subjects: int, minutes: float) -> tuple[float, float, float]:
    """Wall time (s) of ``simulate``, CPU time (s, all its processes incl. interpreter start) and the peak RSS
    (MiB) of the largest of them. CPU time is the figure to trust on a busy machine."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, "-c", _COHORT, str(Path(tmp) / "ds"), str(subjects), str(minutes)],
                              capture_output=True, text=True)  # fmt: skip
    if proc.returncode:
        raise RuntimeError(f"simulate exited with {proc.returncode}: {proc.stderr[-2000:]}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # the peak from the cohort process itself: this process's RUSAGE_CHILDREN peak would be that of its
    # largest child so far (another benchmark's server) or its own RSS when it started the cohort
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return out["wall_s"], cpu, out["rss_kib"] / 1024


def _one_subject(minutes: float) -> tuple[float, float, float]:
    """Synthesis time, BIDS write time (s) and traced peak memory (MiB) of one subject in this process."""
    from bci_brake.sim import bids_writer, cohort
    from bci_brake.sim.physiology import template_head
    from bci_brake.sim.scenario import FRAME_RATE

    template_head()  # the template sphere is fitted once per process; each subject's own forward model is timed
    tracemalloc.start()
    t0 = time.perf_counter()
    sub = cohort.simulate_subject(0, 0, minutes, 200.0, 50.0, False)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        bids_writer.write_subject(Path(tmp), sub.subject, sub.raw, sub.frames, FRAME_RATE)
    t2 = time.perf_counter()
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return t1 - t0, t2 - t1, peak


def run(quick: bool = False) -> list[dict]:
    subjects, minutes = (2, 2.0) if quick else (12, 10.0)
    size = f"{subjects} subjects × {minutes:g} min, 200 Hz, n_jobs=2"
    wall, cpu, rss = _cohort(subjects, minutes)
    synth, write, traced = _one_subject(minutes)
    return [
        row("simulate", f"cohort wall time ({size})", "s", wall, higher_is_better=False, note="goal ≤ 30 s"),
        row("simulate", "cohort CPU time, all processes", "s", cpu, higher_is_better=False,
            note="/2 = wall on 2 idle cores"),
        row("simulate", "recorded minutes per wall second", "min/s", subjects * minutes / wall),
        row("simulate", "peak RSS of one process", "MiB", rss, higher_is_better=False),
        row("simulate", f"one subject: synthesis ({minutes:g} min)", "s", synth, higher_is_better=False),
        row("simulate", "one subject: BIDS write", "s", write, higher_is_better=False),
        row("simulate", "one subject: traced peak memory", "MiB", traced, higher_is_better=False),
    ]


if __name__ == "__main__":
    from .common import main_for

    main_for(run)
