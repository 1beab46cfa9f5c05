"""Shared pytest fixtures."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def sim_dataset(tmp_path_factory):
    """BIDS root (Path) of a small simulated cohort: 3 subjects × 3 min, seed 0, 200 Hz, simulated once per session."""
    from bci_brake.sim import simulate

    root = tmp_path_factory.mktemp("sim_dataset") / "bids"
    simulate(root, subjects=3, minutes=3.0, sfreq=200.0, seed=0, n_jobs=1, progress=False)
    return root


@pytest.fixture(scope="session")
def riemann_bundle(sim_dataset):
    """A riemann-xdawn-ts ModelBundle trained on all of sim_dataset (default WindowSpec), once per session."""
    import bci_brake as bb

    windows = bb.extract_windows(bb.read_dataset(sim_dataset), bb.WindowSpec())
    return bb.train(windows, pipeline="riemann-xdawn-ts", progress=False)
