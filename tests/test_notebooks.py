"""The notebooks run top to bottom (small settings), so they cannot rot."""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def test_notebooks_exist():
    assert [p.name for p in NOTEBOOKS] == [
        "01_quickstart.ipynb",
        "02_cross_subject_report.ipynb",
        "03_trainer_integration.ipynb",
    ]


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, tmp_path, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "commit notebooks without outputs"
    # notebooks write under BCI_BRAKE_NOTEBOOK_OUT; the repo root stays importable for `api`
    monkeypatch.setenv("BCI_BRAKE_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors


def test_the_quickstart_quotes_the_default_training_windows():
    """Its text said 0.40–0.55 s while the windows are scored from 0.45 s."""
    from bci_brake.windows import WindowSpec

    nb = nbformat.read(ROOT / "notebooks" / "01_quickstart.ipynb", as_version=4)
    text = " ".join(c.source.replace("\n", " ") for c in nb.cells if c.cell_type == "markdown")
    spec = WindowSpec()
    assert f"scored {spec.offsets_s[0]:.2f}–{spec.offsets_s[-1]:.2f} s after the stimulus" in text
    assert f"{spec.context_s:g} s filter context + {spec.window_s:g} s classified" in text.replace("  ", " ")


def test_the_cross_subject_notebook_says_when_the_baseline_joins():
    """Its text said the baseline is always included, while ``evaluate(baseline=False)`` leaves it out."""
    nb = nbformat.read(ROOT / "notebooks" / "02_cross_subject_report.ipynb", as_version=4)
    text = " ".join(c.source.replace("\n", " ") for c in nb.cells if c.cell_type == "markdown")
    assert "always included" not in text and "included unless `baseline=False` is given" in text


def test_the_quickstart_quotes_the_shipped_eegnet_epochs():
    """Its text said the shipped YAML trains up to 30 epochs, while ``eegnet.yaml`` has ``max_epochs: 20``."""
    from bci_brake.pipelines.config import load_pipeline_config

    nb = nbformat.read(ROOT / "notebooks" / "01_quickstart.ipynb", as_version=4)
    text = " ".join(c.source.replace("\n", " ") for c in nb.cells if c.cell_type == "markdown")
    epochs = load_pipeline_config("eegnet")["training"]["max_epochs"]
    assert f"The shipped YAML trains up to {epochs} epochs" in text


def test_the_trainer_notebook_says_the_clock_fit_uses_the_pedal():
    """Its text said the fit is over the matched triggers, while ``bb.align`` refines it with the pedal by default
    (``method`` ``triggers+pedal`` on simulated drives)."""
    import inspect

    import bci_brake as bb

    nb = nbformat.read(ROOT / "notebooks" / "03_trainer_integration.ipynb", as_version=4)
    text = " ".join(c.source.replace("\n", " ") for c in nb.cells if c.cell_type == "markdown")
    assert inspect.signature(bb.align).parameters["use_pedal"].default is True
    assert "over the matched triggers, refined with the brake pedal that both sides record" in text
