"""Timing helpers shared by the benchmarks (wall-clock, warm-up, percentiles, one table format)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import numpy as np

from bci_brake.parallel import sigterm_unwinds


def time_calls(fn: Callable[[], object], n: int, warmup: int = 3) -> np.ndarray:
    """Call `fn` `warmup` times untimed, then `n` times; return the durations in seconds, shape (n,)."""
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


def best_of(fn: Callable[[], object], repeat: int = 3) -> float:
    """Smallest wall time in seconds over `repeat` calls of `fn` (the least noisy estimate)."""
    return float(min(time_calls(fn, repeat, warmup=0)))


def row(benchmark: str, metric: str, unit: str, ours: float, peer: float | None = None,
        higher_is_better: bool = True, note: str = "", ratio: bool = True) -> dict:
    """One result row; ``ratio`` is ours/peer for rates and peer/ours for times, so > 1 means ours is better.
    ``ratio=False`` shows the peer's figure beside ours without one (an AUC, where a quotient means nothing)."""
    show_ratio, ratio = ratio, None
    if show_ratio and peer is not None and ours > 0 and peer > 0:
        ratio = ours / peer if higher_is_better else peer / ours
    return {"benchmark": benchmark, "metric": metric, "unit": unit, "peer": peer, "ours": ours,
            "ratio": ratio, "note": note}


def format_table(rows: list[dict]) -> str:
    """Render rows as a Markdown table (the README pastes it as is)."""
    def fmt(v):
        if v is None:
            return "—"
        if isinstance(v, float):
            return f"{v:,.3g}" if abs(v) < 1000 else f"{v:,.0f}"
        return str(v)

    def text(s: str) -> str:  # a "|" in a cell (labeling's "max |Δp|") would end the cell and drop the rest
        return s.replace("|", "\\|")

    lines = ["| benchmark | metric | peer | ours | ratio | note |", "|---|---|---:|---:|---:|---|"]
    for r in rows:
        ratio = "—" if r["ratio"] is None else f"{r['ratio']:.1f}×"
        metric = text(f"{r['metric']} ({r['unit']})")
        lines.append(
            f"| {text(r['benchmark'])} | {metric} | {fmt(r['peer'])} | {fmt(r['ours'])} | {ratio} "
            f"| {text(r['note'])} |"
        )
    return "\n".join(lines)


def main_for(run: Callable[..., list[dict]], argv: list[str] | None = None) -> None:
    """``python -m benchmarks.bench_x [--quick]`` entry point for one module."""
    import argparse

    module = sys.modules[run.__module__]
    spec = getattr(module, "__spec__", None)
    # argparse, so that --help or a mistyped option is a usage line, not the full-size run
    parser = argparse.ArgumentParser(prog=f"python -m {spec.name}" if spec else None, description=module.__doc__)
    parser.add_argument("--quick", action="store_true", help="small sizes")
    quick = parser.parse_args(argv).quick
    with sigterm_unwinds():
        print(format_table(run(quick=quick)))
