"""`make demo`: the whole loop (simulate, train, report, serve, label over HTTP) on a tiny cohort."""

import pandas as pd
import pytest


@pytest.mark.slow
@pytest.mark.integration
def test_demo_runs_the_whole_loop(sim_dataset, tmp_path, monkeypatch):
    import bci_brake.demo as demo

    monkeypatch.setattr(demo, "REPORT_FOLDS", 3)
    paths = demo.run_demo(out_dir=tmp_path / "out", data_dir=sim_dataset, registry=tmp_path / "registry",
                          cnn_epochs=2)
    for key in ("erp", "topomap", "report-cross", "report-online", "labels"):
        assert paths[key].is_file(), key
    assert (tmp_path / "registry" / "demo-riemann" / "1" / "card.json").is_file()
    assert (tmp_path / "registry" / "demo-eegnet" / "1" / "card.json").is_file()
    labels = pd.read_parquet(paths["labels"])
    assert labels["model"].iloc[0] == "demo-riemann@1"
    assert labels["frame"].is_monotonic_increasing and len(labels) > 1000
