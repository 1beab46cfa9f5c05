"""Contract violations of the command line still open in modules owned by others (not collected: no ``test_``
prefix). Contract (DESIGN.md, CLI): "Errors print one clear line and exit non-zero; no tracebacks for user
mistakes."
"""

from __future__ import annotations

import subprocess
import sys


def test_serve_with_an_impossible_port_is_one_line(rel_registry):
    """bci_brake/cli/serve.py: ``--port 70000`` reaches uvicorn, which dies with ``OverflowError: bind(): port must
    be 0-65535`` and a traceback (exit 1). Expected: ``error: port: expected 0 to 65535, got 70000``, exit 2."""
    proc = subprocess.run([sys.executable, "-m", "bci_brake", "serve", "--registry", str(rel_registry), "--port",
                           "70000"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("error: port: expected")


def test_simulate_below_a_file_names_the_problem(cli, tmp_path):
    """bci_brake/sim: ``simulate FILE/sub`` prints ``error: File exists: FILE`` (an OSError caught by the CLI's
    last-resort handler). Expected: ``out: expected a writable directory, got a file FILE``."""
    (tmp_path / "afile").write_text("x")
    result = cli("simulate", tmp_path / "afile" / "sub")
    assert result.code == 2
    assert result.error_lines == [result.error_lines[0]]
    assert "expected" in result.error_lines[0] and "afile" in result.error_lines[0]


def test_usage_errors_are_one_line(cli):
    """bci_brake/cli/__init__.py: click usage errors print four lines (``Usage: ...``, ``Try ... --help``, a blank
    line, ``Error: ...``). Expected: one line, e.g. ``error: --subjects: expected an integer, got 'many'``."""
    result = cli("simulate", "out", "--subjects", "many")
    assert result.code == 2
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
