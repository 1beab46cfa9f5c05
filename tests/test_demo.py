"""`make demo`: the whole loop (simulate, train, report, serve, label over HTTP, a live LSL session) on a tiny
cohort, its summary, and its command line."""

import json

import pandas as pd
import pytest


@pytest.mark.slow
@pytest.mark.integration
def test_demo_runs_the_whole_loop_and_its_summary_matches_the_report(sim_dataset, tmp_path, capsys):
    import bci_brake.demo as demo

    tiny = demo.DemoSize(cnn_max_epochs=2, cnn_patience=1, inner_folds=2, report_folds=3)
    paths = demo.run_demo(out_dir=tmp_path / "out", data_dir=sim_dataset, registry=tmp_path / "registry", size=tiny)
    for key in ("erp", "topomap", "report", "labels", "summary", "server-log", "live-scores"):
        assert paths[key].is_file(), key
    assert (tmp_path / "registry" / "demo-riemann" / "1" / "card.json").is_file()
    card = json.loads((tmp_path / "registry" / "demo-eegnet" / "1" / "card.json").read_text())
    assert card["pipeline"]["training"]["max_epochs"] == 2 and card["pipeline"]["inner_cv"]["n_splits"] == 2
    assert card["cnn"]["device"] == "cpu" and len(card["cnn"]["history"]) <= 2
    labels = pd.read_parquet(paths["labels"])
    assert labels["model"].iloc[0] == "demo-riemann@1"
    assert labels["frame"].is_monotonic_increasing and len(labels) > 1000

    summary = json.loads(paths["summary"].read_text(), parse_constant=pytest.fail)  # strict JSON: no NaN tokens
    report = json.loads((paths["report"].parent / "summary.json").read_text())
    assert report["scheme"] == "online" and summary["report"]["n_folds"] == report["n_folds"] == 3
    assert set(report["pipelines"]) == {"lda-haufe", "riemann-xdawn-ts"}
    for name, entry in summary["report"]["pipelines"].items():
        for key in ("auc_mean", "before_pedal_pct", "detected_pct", "false_alarms_per_min"):
            assert entry[key] == pytest.approx(report["pipelines"][name][key], abs=1e-12)
    assert summary["held_out"]["labels"]["n_frames"] == len(labels)
    assert set(summary["models"]) == {"demo-riemann", "demo-eegnet"}
    assert all(0.0 <= m["held_out_auc"] <= 1.0 for m in summary["models"].values())

    out = capsys.readouterr().out
    assert "Summary (all numbers from simulated data" in out and str(paths["labels"]) in out
    assert "GET /readyz" not in out and "POST /v1/models" not in out
    assert "POST /v1/models/demo-riemann/score" not in paths["server-log"].read_text()  # no access log at all

    live = pd.read_parquet(paths["live-scores"])
    assert summary["live"]["n_scored"] == len(live) > 0 and summary["live"]["n_lost_samples"] == 0
    assert "live over LSL" in out


def test_label_summary_counts_emergencies_flagged_before_the_pedal():
    import numpy as np

    from bci_brake.demo import label_summary

    class Rec:  # two emergencies (stimulus 10 s / 40 s, pedal 10.7 s / 40.7 s)
        events = pd.DataFrame({"onset": [10.0, 10.7, 40.0, 40.7],
                               "trial_type": ["lead_brake", "brake_onset", "lead_brake", "brake_onset"]})

    t = np.arange(0.0, 60.0, 0.05)
    i_eeg = ((t >= 10.3) & (t <= 10.5)) | ((t >= 20.0) & (t < 21.0))  # first one flagged, one false stretch
    labels = pd.DataFrame({"t_eeg": t, "i_eeg": i_eeg.astype(int), "quality": "ok"})
    s = label_summary(labels, Rec())
    assert (s["n_emergencies"], s["n_flagged_before_pedal"], s["n_frames"]) == (2, 1, t.size)
    normal = np.abs(t[:, None] - np.array([10.0, 10.7, 40.0, 40.7])).min(axis=1) >= 3.0  # brute force
    assert s["normal_on_pct"] == pytest.approx(100.0 * i_eeg[normal].mean()) and s["normal_on_pct"] > 0


def test_label_summary_counts_emergencies_as_label_quality_does():
    import numpy as np

    from bci_brake.demo import label_summary
    from bci_brake.label_quality import label_quality
    from tests.helpers import make_recording

    rec = make_recording(duration_s=60, stim_every_s=10.0)  # emergencies every 10 s, pedal 0.7 s after
    stim, pedal = (rec.events.loc[rec.events["trial_type"] == k, "onset"].to_numpy()
                   for k in ("lead_brake", "brake_onset"))
    t = np.union1d(np.arange(0.0, 60.0, 0.05), pedal)
    t = t[~((t > stim[1] - 0.5) & (t < stim[1] + 1.5))]  # the second emergency falls in a gap of frames
    i_eeg = t == pedal[0]  # on at the first press's instant only: not before the pedal
    labels = pd.DataFrame({"t_eeg": t, "i_eeg": i_eeg.astype(int), "p_eeg": i_eeg.astype(float), "quality": "ok"})
    s, q = label_summary(labels, rec), label_quality(labels, rec)
    assert (s["n_emergencies"], s["n_flagged_before_pedal"]) == (q["n_emergencies"],
                                                                q["emergencies_flagged_before_pedal"])
    assert s["n_emergencies"] == int((rec.events["trial_type"] == "lead_brake").sum()) - 1


def test_a_lead_without_any_detection_is_printed_as_the_cli_prints_it():
    from bci_brake.evaluation.report import shown_number

    def ms(v):  # as the demo's summary prints a median lead
        return shown_number(v, "{:.0f} ms")

    assert (ms(float("nan")), ms(None), ms(224.6)) == ("—", "—", "225 ms")  # was "nan ms"


def test_demo_command_line_offers_the_full_loop(capsys, monkeypatch):
    import bci_brake.demo as demo

    with pytest.raises(SystemExit) as exc:
        demo.main(["--help"])
    assert exc.value.code == 0
    assert "--full" in capsys.readouterr().out
    calls = []
    monkeypatch.setattr(demo, "run_demo", lambda *a, **kw: calls.append(kw))
    demo.main(["--subjects", "4", "--minutes", "3", "--seed", "7"])  # the options its messages name
    assert (calls[0]["subjects"], calls[0]["minutes"], calls[0]["seed"]) == (4, 3.0, 7)


def test_demo_interrupted_by_ctrl_c_ends_in_one_line(capsys, monkeypatch):
    import bci_brake.demo as demo

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(demo, "run_demo", interrupted)
    with pytest.raises(SystemExit) as exc:
        demo.main([])
    assert exc.value.code == 130
    assert capsys.readouterr().err == "interrupted\n"


def test_demo_ignores_a_second_sigterm_while_the_first_unwinds(monkeypatch):
    """Before, a supervisor that resent SIGTERM cut the demo's clean-up short (its server child left running)."""
    import signal

    import bci_brake.demo as demo

    during = []

    def terminated(*args, **kwargs):
        try:
            signal.getsignal(signal.SIGTERM)(signal.SIGTERM, None)
        finally:
            during.append(signal.getsignal(signal.SIGTERM))

    previous = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(demo, "run_demo", terminated)
    with pytest.raises(SystemExit) as exc:
        demo.main([])
    assert exc.value.code == 128 + signal.SIGTERM and during == [signal.SIG_IGN]
    assert signal.getsignal(signal.SIGTERM) is previous


def test_demo_stopped_by_sigterm_ends_in_one_line(tmp_path):
    """It ended with status 143 and said nothing, where Ctrl-C says "interrupted" (and the CLI "terminated")."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    import bci_brake

    root = str(Path(bci_brake.__file__).parent.parent)  # this checkout, not whichever the environment installed
    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
    args = ["--data", tmp_path / "sim", "--out", tmp_path / "out", "--registry", tmp_path / "registry",
            "--subjects", "4", "--minutes", "3"]
    p = subprocess.Popen([sys.executable, "-m", "bci_brake.demo", *map(str, args)], cwd=tmp_path, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().startswith("1/7 ")  # started: the first step under way
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 128 + signal.SIGTERM
    # the first step's progress bar may be drawn before the signal lands: the last line says what ended it
    assert err.splitlines()[-1] == "terminated" and "Traceback" not in err


def test_demo_says_when_the_dataset_there_is_another_cohort(tmp_path, capsys):
    from bci_brake.demo import ensure_dataset

    root = tmp_path / "sim"
    ensure_dataset(root, subjects=1, minutes=1.0, seed=3)
    ensure_dataset(root, subjects=1, minutes=1.0, seed=3)
    out = capsys.readouterr().out
    assert "using the simulated dataset" in out and "1 drivers × 1 min, seed 3" in out and "asked for" not in out
    ensure_dataset(root, subjects=2, minutes=1.0, seed=3)  # used as it is, and said so
    assert "not the 2 × 1 min, seed 3 asked for" in capsys.readouterr().out
    assert sorted(p.name for p in root.glob("sub-*")) == ["sub-01"]


@pytest.mark.parametrize(("args", "message"), [
    (["--subjects", "0"], "error: subjects: expected 1 to 99, got 0"),
    (["--minutes", "nan"], "error: minutes: expected a finite number, got nan"),
    (["--minutes", "2"], "error: minutes: expected at least 3 for the demo"),
    (["--subjects", "2"], "error: subjects: expected at least 3 for the demo's 3 subject folds, got 2"),
])
def test_demo_mistakes_are_one_line_before_any_work(tmp_path, capsys, args, message):
    import bci_brake.demo as demo

    with pytest.raises(SystemExit) as exc:
        demo.main(["--data", str(tmp_path / "sim"), "--out", str(tmp_path / "out"), *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(message) and "\n" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("flag", ["--data", "--out", "--registry"])
def test_demo_names_a_folder_flag_that_is_a_file(tmp_path, capsys, flag):
    import bci_brake.demo as demo

    taken = tmp_path / "file.txt"
    taken.write_text("not a folder")
    folders = {"--data": tmp_path / "sim", "--out": tmp_path / "out", "--registry": tmp_path / "registry"}
    args = [str(a) for f, d in {**folders, flag: taken}.items() for a in (f, d)]
    with pytest.raises(SystemExit) as exc:
        demo.main(args)
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip() == f"error: {flag[2:]}: expected a writable directory, got a file {taken}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


def test_demo_refuses_a_reused_dataset_too_small_before_any_work(tmp_path, capsys):
    import bci_brake.demo as demo

    demo.ensure_dataset(tmp_path / "sim", subjects=1, minutes=1.0, seed=3)
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        demo.main(["--data", str(tmp_path / "sim"), "--out", str(tmp_path / "out"),
                   "--registry", str(tmp_path / "registry")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: minutes: expected at least 3 for the demo (its pseudo-online report calibrates on each " \
                  f"held-out driver's first 120 s), got 1 (the dataset in {tmp_path / 'sim'})"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim"]


def test_a_server_that_is_not_ready_when_interrupted_is_stopped(tmp_path, monkeypatch):
    import subprocess
    import sys

    import httpx

    import bci_brake.demo as demo

    started, popen = [], subprocess.Popen

    def sleeper(*args, **kwargs):  # stands in for `bci-brake serve`
        started.append(popen([sys.executable, "-c", "import time; time.sleep(120)"]))
        return started[-1]

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(demo.subprocess, "Popen", sleeper)
    monkeypatch.setattr(httpx, "get", interrupted)
    with pytest.raises(KeyboardInterrupt):
        demo.start_server(tmp_path / "registry", 1, tmp_path / "server.log")
    assert started[0].poll() is not None  # stopped, not left running


@pytest.mark.parametrize("registry, command", [("models/registry", "`make serve`"),
                                               ("demo/registry", "`bci-brake serve --registry demo/registry`")])
def test_the_summary_names_the_command_that_serves_its_registry(registry, command):
    from bci_brake.demo import format_summary

    model = {"pipeline": "riemann-xdawn-ts", "path": f"{registry}/demo-riemann/1", "held_out_auc": 0.6,
             "inner_cv_auc": 0.6}
    summary = {"size": "quick", "duration_s": 1.0, "n_train_subjects": 3, "models": {"demo-riemann": model},
               "held_out": {"subject": "04", "model": "demo-riemann@1", "labels_path": "out/labels.parquet",
                            "labels": {"n_flagged_before_pedal": 0, "n_emergencies": 5, "normal_on_pct": 0.1}},
               "report": {"n_folds": 3, "pipelines": {}, "report": "out/report.html"},
               "live": {"n_scored": 1, "n_skipped": 0, "n_lost_samples": 0, "added_ms_p50": 1.0,
                        "added_ms_p99": 2.0, "scores": "out/live-scores.parquet"},
               "figures": {"erp": "out/erp.png", "topomap": "out/topomap.png"}, "path": "out/summary.json"}
    last = format_summary(summary).splitlines()[-1]
    assert last.endswith(f"serve the models with {command}")  # make serve serves models/registry only


def test_a_server_that_exits_at_start_up_ends_the_demo_in_one_line(tmp_path, capsys, monkeypatch):
    import subprocess
    import sys

    import bci_brake.demo as demo

    popen = subprocess.Popen
    fails = "import sys; print('error: --port: expected a free port on 127.0.0.1, got 1 (Address in use)'); sys.exit(2)"
    monkeypatch.setattr(demo.subprocess, "Popen", lambda *a, **kw: popen([sys.executable, "-c", fails], **kw))
    log = tmp_path / "server.log"
    monkeypatch.setattr(demo, "run_demo", lambda *a, **kw: demo.start_server(tmp_path / "registry", 1, log))
    with pytest.raises(SystemExit) as exc:
        demo.main([])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()  # was a RuntimeError traceback
    assert err == ("error: server: expected it ready on 127.0.0.1:1, got exit status 2 (error: --port: expected a "
                   f"free port on 127.0.0.1, got 1 (Address in use)); see {log}")


def test_demo_refuses_a_data_folder_of_other_files_before_any_work(tmp_path, capsys):
    import bci_brake.demo as demo

    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("not a dataset")
    with pytest.raises(SystemExit) as exc:
        demo.main(["--data", str(tmp_path / "mine"), "--out", str(tmp_path / "out"),
                   "--registry", str(tmp_path / "registry")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()  # was simulate's "out: … pass overwrite=True (CLI: --overwrite)", after 1/7
    assert err == (f"error: data: expected a simulated dataset or a new folder, got {tmp_path / 'mine'}, which holds "
                   "other files; pass --data with a new folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


def test_the_summary_run_outside_the_project_names_bci_brake_serve(tmp_path, monkeypatch):
    from bci_brake.demo import serve_command

    monkeypatch.chdir(tmp_path)  # `python -m bci_brake.demo` in a folder of one's own: no Makefile there
    assert serve_command("models/registry") == "`bci-brake serve --registry models/registry`"  # was `make serve`
    (tmp_path / "Makefile").write_text("serve:\n")
    assert serve_command("models/registry") == "`make serve`"


def test_demo_help_says_what_full_changes(capsys):
    import bci_brake.demo as demo

    with pytest.raises(SystemExit):
        demo.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name in ("eegnet", "riemann-xdawn-ts"):  # both run 20 epochs where they train any; folds are what differ
        quick, full = demo.demo_config(name, demo.QUICK), demo.demo_config(name, demo.FULL)
        assert quick.get("training") == full.get("training")
        assert (quick["inner_cv"]["n_splits"], full["inner_cv"]["n_splits"]) == (2, 3 if name == "eegnet" else 5)
    assert "20 epochs" not in text  # was "the shipped CNN configuration (20 epochs, 3 inner folds)"
    assert "inner folds: 3 for EEGNet, 5 for the others, where the default run uses 2" in text
    assert f"{demo.FULL.report_folds} report folds (default {demo.QUICK.report_folds})" in text
