"""Shared pytest fixtures: the simulated cohort and the synthetic set behind the API and reliability suites.

Factories that are plain functions (recordings, free ports, live servers) live in :mod:`tests.helpers`.
"""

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


@pytest.fixture(scope="session")
def synthetic_recordings():
    """Two synthetic subjects (150 s, 60 channels at 200 Hz, an 8 µV ERP after each emergency;
    :func:`tests.helpers.make_recording`): seconds to build, no simulator run."""
    from tests.helpers import make_recording

    return [make_recording(duration_s=150, seed=s, subject=f"0{s + 1}", erp_uv=8.0) for s in range(2)]


@pytest.fixture(scope="session")
def synthetic_windowset(synthetic_recordings):
    """Labelled raw windows (default :class:`~bci_brake.windows.WindowSpec`) of :func:`synthetic_recordings`."""
    import bci_brake as bb

    return bb.extract_windows(synthetic_recordings, bb.WindowSpec())


@pytest.fixture(scope="session")
def synthetic_riemann(synthetic_windowset):
    """A riemann-xdawn-ts ModelBundle trained on :func:`synthetic_windowset`, once per session."""
    import bci_brake as bb

    return bb.train(synthetic_windowset, pipeline="riemann-xdawn-ts", random_state=0, progress=False)


@pytest.fixture(scope="session")
def synthetic_calibrated(synthetic_recordings):
    """An lda-haufe ModelBundle with a new-driver score calibration (60 s), trained with the continuous drives of
    :func:`synthetic_recordings` and a third synthetic subject (subject folds need three), once per session."""
    import bci_brake as bb
    from bci_brake.driver_calibration import Drive
    from tests.helpers import make_recording

    recs = [*synthetic_recordings, make_recording(duration_s=150, seed=7, subject="03", erp_uv=8.0)]
    ws = bb.extract_windows(recs, bb.WindowSpec())
    drives = [Drive.from_recording(r, ws.ch_names) for r in recs]
    return bb.train(ws, pipeline="lda-haufe", progress=False, drives=drives, calibration_s=60.0)
