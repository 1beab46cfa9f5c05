"""Command-line mistakes caught before any work starts. Contract (DESIGN.md, CLI): "Errors print one clear line
and exit non-zero; no tracebacks for user mistakes."
"""

from __future__ import annotations

import re
import subprocess
import sys


def test_serve_with_an_impossible_port_is_one_line(rel_registry):
    """``--port 70000`` is refused before uvicorn would die on ``bind()`` with a traceback."""
    proc = subprocess.run([sys.executable, "-m", "bci_brake", "serve", "--registry", str(rel_registry), "--port",
                           "70000"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("error: --port: expected")


def test_simulate_below_a_file_names_the_problem(cli, tmp_path):
    """``simulate FILE/sub``: ``out: expected a writable directory, got a file FILE``."""
    (tmp_path / "afile").write_text("x")
    result = cli("simulate", tmp_path / "afile" / "sub")
    assert result.code == 2
    assert result.error_lines == [result.error_lines[0]]
    assert "expected" in result.error_lines[0] and "afile" in result.error_lines[0]



def test_ctrl_c_in_a_command_ends_in_one_line(cli, tmp_path, monkeypatch):
    """Ctrl-C: ``interrupted`` and status 130, no traceback (typer turns it into a silent exit)."""
    import os
    import signal

    import bci_brake.sim

    def interrupted(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # as Ctrl-C arrives

    monkeypatch.setattr(bci_brake.sim, "simulate", interrupted)
    result = cli("simulate", tmp_path / "x")
    assert (result.code, result.error_lines) == (130, ["interrupted"])


def test_sigterm_in_a_command_unwinds_like_ctrl_c(cli, tmp_path, monkeypatch):
    """SIGTERM (a supervisor, ``timeout``): ``terminated`` and status 143, after the command's ``finally`` ran."""
    import os
    import signal

    import bci_brake.sim

    cleaned = []

    def terminated(*args, **kwargs):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
        finally:
            cleaned.append(True)  # worker pools and temporaries are released here, as after Ctrl-C

    monkeypatch.setattr(bci_brake.sim, "simulate", terminated)
    result = cli("simulate", tmp_path / "x")
    assert (result.code, result.error_lines, cleaned) == (143, ["terminated"], [True])
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # restored for the caller


def test_evaluate_below_a_file_fails_before_any_fold(cli, sim_dataset, tmp_path, monkeypatch):
    """``evaluate --out FILE/x`` is refused before the windows are cut, not after the folds have run."""
    import bci_brake.evaluation.core as core

    def no_work(*args, **kwargs):
        raise AssertionError("windows were cut although --out cannot be written")

    monkeypatch.setattr(core, "_prepare", no_work)
    (tmp_path / "afile").write_text("x")
    result = cli("evaluate", sim_dataset, "--pipelines", "lda-haufe", "--out", tmp_path / "afile" / "x")
    assert result.code == 2
    assert result.error_lines == ["error: out: expected a writable directory, got a file " + str(tmp_path / "afile")]


def test_evaluate_of_more_folds_than_subjects_fails_before_any_recording_is_read(cli, sim_dataset, monkeypatch):
    """``evaluate --folds 1000`` was refused only after every recording was read and cut into windows."""
    import bci_brake.io

    def no_reading(*args, **kwargs):
        raise AssertionError("recordings were read although --folds exceeds the subjects")

    monkeypatch.setattr(bci_brake.io, "read_dataset", no_reading)
    for extra, n in (((), 3), (("--subjects", "01,02"), 2)):
        result = cli("evaluate", sim_dataset, "--pipelines", "lda-haufe", "--folds", "1000", *extra)
        assert result.code == 2
        assert result.error_lines == [f"error: --folds: expected an integer in 2..{n} (subjects), got 1000"]


def test_evaluate_and_label_on_a_scheduler_that_does_not_answer_fail_before_any_recording_is_read(cli, sim_dataset,
                                                                                                   monkeypatch):
    """A wrong ``--scheduler tcp://`` address was found only when the first task was sent, after the dataset was
    read (and, for ``evaluate``, cut into windows)."""
    import functools
    import socket

    import bci_brake.io
    import bci_brake.parallel

    def no_reading(*args, **kwargs):
        raise AssertionError("recordings were read although the scheduler does not answer")

    monkeypatch.setattr(bci_brake.io, "read_dataset", no_reading)
    # distributed retries a refused connection until its timeout (10 s by default): 1 s here
    monkeypatch.setattr(bci_brake.parallel, "check_scheduler",
                        functools.partial(bci_brake.parallel.check_scheduler, connect_timeout_s=1.0))
    with socket.socket() as s:  # a port nobody listens on: bind, read it, close
        s.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{s.getsockname()[1]}"
    for command in (("evaluate", sim_dataset, "--pipelines", "lda-haufe"),
                    ("label", sim_dataset, "--model", "m", "--out", "labels.parquet")):
        result = cli(*command, "--scheduler", address)
        assert result.code == 2
        assert len(result.error_lines) == 1 and result.error_lines[0].startswith(f"error: scheduler {address}: "
                                                                                 "could not connect")


def test_replay_of_several_runs_of_one_subject_points_to_their_files(cli, tmp_path):
    """Two runs of sub-01: ``--subjects 01`` cannot choose between them, so the error points to a file instead."""
    from tests.io.test_readers import _bids_runs

    _bids_runs(tmp_path / "ds", [{"run": 1}, {"run": 2}])
    for extra in ((), ("--subjects", "01")):
        result = cli("replay", tmp_path / "ds", *extra)
        assert result.code == 2
        assert result.error_lines == [result.error_lines[0]]
        assert "expected one recording to replay, got 2 (sub-01_run-1, sub-01_run-2)" in result.error_lines[0]
        assert "pass one recording's file as DATA (e.g. " in result.error_lines[0]
        assert "--subjects" not in result.error_lines[0]


def test_model_help_shows_the_optional_version(cli, monkeypatch):
    """``label --help`` and ``live --help`` show ``NAME[@VERSION]``: rich markup took ``[@VERSION]`` for a tag."""
    monkeypatch.setenv("COLUMNS", "400")  # the help text on one line, not wrapped inside the box
    for command in ("label", "live"):
        result = cli(command, "--help")
        assert result.code == 0
        assert "NAME[@VERSION]" in " ".join(result.stdout.split()), command


def test_live_help_says_score_calibrated_models_calibrate_too(cli, monkeypatch):
    """``live --help`` said only re-centred models calibrate on ``--calibration-s``, while a model with a new-driver
    score calibration (what ``bci-brake train`` gives with three or more drivers) takes that span's statistics too."""
    monkeypatch.setenv("COLUMNS", "400")
    result = cli("live", "--help")
    assert result.code == 0
    assert "models with a new-driver score calibration or re-centring calibrate" in " ".join(result.stdout.split())


def test_top_level_help_names_every_command(cli, monkeypatch):
    """``bci-brake --help`` named simulate, train, evaluate, label, align and serve only: replay, live and models
    were left out. It names the registered commands now."""
    from bci_brake.cli import app

    monkeypatch.setenv("COLUMNS", "400")
    result = cli("--help")
    assert result.code == 0
    names = [c.name or c.callback.__name__ for c in app.registered_commands] + [g.name for g in app.registered_groups]
    assert {"replay", "live", "models", "serve"} <= set(names)
    head = " ".join(result.stdout.split()).split("╭")[0]
    assert all(re.search(rf"\b{n}\b", head) for n in names), head
