"""The layering DESIGN.md asks for, read from the code: ``api`` imports ``bci_brake``, never the reverse."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import bci_brake

PACKAGE = Path(bci_brake.__file__).parent


def _loaded_after(code: str) -> str:
    """What `code`, run by a fresh interpreter on this checkout (not on whichever one the environment installed),
    prints."""
    root = str(PACKAGE.parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True,
                         cwd=root, env=env)
    return out.stdout.strip()


def _imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def test_no_module_of_bci_brake_imports_the_service():
    offenders = sorted(
        f"{path.relative_to(PACKAGE.parent)} imports {name}"
        for path in PACKAGE.rglob("*.py")
        for name in _imported_modules(path)
        if name == "api" or name.startswith("api.")
    )
    assert not offenders, offenders


def test_serve_is_registered_from_the_service_package():
    from typer.main import get_command

    from bci_brake.cli import app

    command = get_command(app).commands["serve"]
    assert command.callback.__module__ == "api.cli"


def test_the_command_line_loads_no_service_or_model_library_until_a_command_runs():
    """``bci-brake --help`` and every command's start-up import the commands, not the service or what it scores
    with (a Ctrl-C in a seconds-long import printed Python's traceback)."""
    code = ("import sys, bci_brake.cli; "
            "print(sorted(m for m in ('api.app', 'scipy.signal', 'sklearn', 'torch', 'mne') if m in sys.modules))")
    assert _loaded_after(code) == "[]"


def test_the_client_loads_no_scoring_library():
    """``import bci_brake.client`` (a trainer's HTTP client) loads what it sends with, not what scores: checking a
    stream's calibration_s through bci_brake.streaming loaded pandas and scipy (1.5 s instead of 0.35 s)."""
    code = ("import sys, bci_brake.client; print(sorted(m for m in ('pandas', 'scipy', 'sklearn', 'torch', 'mne') "
            "if m in sys.modules))")
    assert _loaded_after(code) == "[]"


def test_the_service_loads_no_command_line():
    """``import api.app`` (each worker of ``serve --workers``) loads neither ``serve``'s module nor typer and click."""
    code = "import sys, api.app; print(sorted(m for m in ('api.cli', 'typer', 'click') if m in sys.modules))"
    assert _loaded_after(code) == "[]"


def _absolute_imports(path: Path) -> set[str]:
    """Every module `path` imports, relative imports resolved (``from ..training import x`` → bci_brake.training)."""
    package = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts[:-1])
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            module = ".".join(part for part in (base, node.module or "") if part)
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)
    return names


def test_estimators_never_import_training():
    """Training uses the estimators (and their inner splits), not the other way round."""
    offenders = sorted(
        f"{path.relative_to(PACKAGE.parent)} imports {name}"
        for sub in ("pipelines", "compiled")
        for path in (PACKAGE / sub).rglob("*.py")
        for name in _absolute_imports(path)
        if name == "bci_brake.training" or name.startswith("bci_brake.training.")
    )
    assert not offenders, offenders
