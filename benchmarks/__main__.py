"""Run every benchmark module and print one table (``make bench``; ``--quick`` for small sizes)."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import traceback

import benchmarks
from bci_brake.parallel import sigterm_unwinds

from .common import format_table


def main(argv: list[str] | None = None) -> int:
    names = sorted(m.name for m in pkgutil.iter_modules(benchmarks.__path__) if m.name.startswith("bench_"))
    short = ", ".join(n.removeprefix("bench_") for n in names)
    # argparse, so that --help or a mistyped option is a usage line, not the hour-long full run
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("only", nargs="*", metavar="NAME",
                        help=f"run only the benchmarks whose module name contains NAME ({short})")
    parser.add_argument("--quick", action="store_true", help="small sizes")
    args = parser.parse_args(argv)
    # an empty NAME is a part of every name: it would start the full run (an unset shell variable, say)
    unknown = [o for o in args.only if not o.strip() or not any(o in name for name in names)]
    if unknown:
        parser.error(f"NAME: expected a part of one of {short}, got {', '.join(map(repr, unknown))}")
    quick, only = args.quick, args.only
    rows: list[dict] = []
    failed = []
    with sigterm_unwinds():
        for name in names:
            if only and not any(o in name for o in only):
                continue
            print(f"running {name} ...", file=sys.stderr, flush=True)
            try:
                rows.extend(importlib.import_module(f"benchmarks.{name}").run(quick=quick))
            except Exception:  # one broken benchmark must not hide the others' figures
                failed.append(name)
                traceback.print_exc()
    print(format_table(rows))
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
