"""Side-by-side benchmarks: each ``bench_*.py`` module runs a peer and ours in one process and returns rows.

A module exposes ``run(quick: bool = False) -> list[dict]``; each row has ``benchmark``, ``metric``, ``unit``,
``peer`` (the stock implementation's figure, or None where there is no peer), ``ours``, ``ratio`` (how many times
better ours is, in the metric's direction) and ``note``. ``python -m benchmarks`` runs them all and prints one
table; ``python -m benchmarks.bench_NAME`` runs one.
"""
