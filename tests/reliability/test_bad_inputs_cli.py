"""Bad-input matrix of the command line: every user mistake exits non-zero with one ``error: ...`` line naming the
problem and the expected value, no traceback, and leaves nothing behind in the output location.

The commands run in-process through the console-script entry point (:func:`bci_brake.cli.main`), so a case
costs no interpreter start; :func:`test_console_script_prints_one_line` checks the installed script itself.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from .conftest import files_under, flip_byte

#: id → (arguments, with {sim} {reg} {bundle} {calibrated} {tampered} {file} {dir} placeholders; message fragment).
CASES = {
    # simulate
    "simulate: zero subjects": (["simulate", "{dir}/out", "--subjects", "0"], "--subjects: expected 1 to 99, got 0"),
    "simulate: negative minutes": (["simulate", "{dir}/out", "--minutes", "-1"], "--minutes: expected 1 to 120"),
    "simulate: 50 Hz EEG": (["simulate", "{dir}/out", "--sfreq", "50"], "--sfreq: expected 100 to 1000 Hz, got 50 Hz"),
    "simulate: 55 Hz mains": (["simulate", "{dir}/out", "--line-freq", "55"], "--line-freq: expected 50 or 60 Hz"),
    "simulate: OUT is a file": (["simulate", "{file}"], "out: expected a writable directory, got a file"),
    "simulate: OUT exists": (["simulate", "{sim}"], "already exists; pass overwrite=True (CLI: --overwrite)"),
    # train
    "train: missing dataset": (["train", "{dir}/nowhere", "-p", "riemann-xdawn-ts", "--out", "{dir}/m"],
                               "nowhere: dataset not found"),
    "train: a file of unknown format": (["train", "{file}", "-p", "riemann-xdawn-ts", "--out", "{dir}/m"],
                                        "expected a recording with extension .fif"),
    "train: unknown pipeline": (["train", "{sim}", "-p", "riemann-xdawn", "--out", "{dir}/m", "--subjects", "01"],
                                "pipeline: expected one of eeginception, eegnet, eegnet-ea, emg-envelope, fusion-eeg-emg, lda-haufe"),
    "train: both --out and --name": (["train", "{sim}", "-p", "lda-haufe", "--out", "{dir}/m", "--name", "x"],
                                     "expected exactly one of --out DIR or --name NAME, got both"),
    "train: neither --out nor --name": (["train", "{sim}", "-p", "lda-haufe"],
                                        "expected exactly one of --out DIR or --name NAME, got neither"),
    "train: name with a path separator": (["train", "{sim}", "-p", "lda-haufe", "--name", "../escape"],
                                          "model name: expected letters, digits"),
    "train: unknown subject": (["train", "{sim}", "-p", "lda-haufe", "--name", "x", "--subjects", "42"],
                               "subjects: expected some of 01, 02, 03, got unknown 42"),
    "train: unknown subject to leave out": (["train", "{sim}", "-p", "lda-haufe", "--name", "x", "--exclude-subjects",
                                             "09"], "error: exclude_subjects: expected some of 01, 02, 03, got "
                                                    "unknown 09"),
    "train: threshold above 1": (["train", "{sim}", "-p", "lda-haufe", "--name", "x", "--threshold", "1.5"],
                                 "--threshold: expected youden, far, far:RATE or a probability"),
    "train: threshold not a number": (["train", "{sim}", "-p", "lda-haufe", "--name", "x", "--threshold", "far:x"],
                                      "--threshold: expected far:RATE with a number"),
    "train: negative seed": (["train", "{sim}", "-p", "riemann-xdawn-ts", "--name", "x", "--seed", "-1"],
                             "--seed: expected an integer from 0 to 4294967295, got -1"),
    # evaluate
    "evaluate: seed beyond 32 bits": (["evaluate", "{sim}", "--pipelines", "lda-haufe", "--seed", "4294967296",
                                       "--out", "{dir}/ev"], "--seed: expected an integer from 0 to 4294967295"),
    "evaluate: unknown scheme": (["evaluate", "{sim}", "--pipelines", "lda-haufe", "--scheme", "loso", "--out",
                                  "{dir}/ev"], "--scheme: expected one of within, cross, online, got 'loso'"),
    # inf passes the options' bounds; the scheme and the detection rule refused it naming their fields
    "evaluate: gap of inf seconds": (["evaluate", "{sim}", "--pipelines", "lda-haufe", "--scheme", "within",
                                      "--gap-s", "inf", "--out", "{dir}/ev"],
                                     "--gap-s: expected a finite number of seconds >= 0, got inf"),
    "evaluate: refractory period of inf seconds": (["evaluate", "{sim}", "--pipelines", "lda-haufe", "--scheme",
                                                    "online", "--refractory-s", "inf", "--out", "{dir}/ev"],
                                                   "--refractory-s: expected a finite number, got inf"),
    "evaluate: unknown pipeline": (["evaluate", "{sim}", "--pipelines", "lda", "--scheme", "cross", "--out",
                                    "{dir}/ev"], "pipeline: expected one of"),
    "evaluate: empty pipeline list": (["evaluate", "{sim}", "--pipelines", ",", "--out", "{dir}/ev"],
                                      "--pipelines: expected a comma-separated list, got ','"),
    "evaluate: bad scheduler address": (["evaluate", "{sim}", "--pipelines", "lda-haufe", "--scheduler",
                                         "10.0.0.1:8786", "--out", "{dir}/ev"],
                                        "--scheduler: expected tcp://HOST:PORT or local:N"),
    "evaluate: two accumulators": (["evaluate", "{sim}", "--pipelines", "lda-haufe", "--scheme", "online",
                                    "--evidence-ms", "300", "--cusum-ref", "0.02", "--out", "{dir}/ev"],
                                   "--evidence-ms and --cusum-ref: expected at most one accumulator, got "
                                   "--evidence-ms 300 and --cusum-ref 0.02"),
    "evaluate: missing dataset": (["evaluate", "{dir}/nowhere", "--pipelines", "lda-haufe", "--out", "{dir}/ev"],
                                  "dataset not found"),
    "train: --out is a folder that is not a bundle": (["train", "{sim}", "-p", "lda-haufe", "--out", "{sim}"],
                                                      "expected a new or empty directory or a model bundle to "
                                                      "replace, got a non-empty directory"),
    "train: calibration too short to deploy": (["train", "{sim}", "-p", "lda-haufe", "--out", "{dir}/m",
                                                "--calibration-s", "5"],
                                               "calibration_s: expected at least 5.995 s (100 scores every 0.05 s"),
    "train: threshold far:nan": (["train", "{sim}", "-p", "lda-haufe", "--out", "{dir}/m", "--threshold", "far:nan"],
                                 "--threshold: far_per_min: expected a positive finite number, got nan"),
    "train: registry is a file": (["train", "{sim}", "-p", "lda-haufe", "--name", "x", "--registry", "{file}"],
                                  "registry: expected a writable directory, got a file"),
    # label
    "label: output below a file": (["label", "{sim}", "--model", "{bundle}", "--out", "{file}/l.parquet"],
                                   "--out folder: expected a writable directory, got a file"),
    "label: output of unknown format": (["label", "{sim}", "--model", "{bundle}", "--out", "{dir}/labels.txt"],
                                        "out: expected a .parquet or .csv file name, got 'labels.txt'"),
    "label: output is a directory": (["label", "{sim}", "--model", "{bundle}", "--out", "{dir}/made.parquet",
                                      "--subjects", "01"], "out: expected a labels file to write, got the directory"),
    # option mistakes refused before the dataset is read ({dir}/nowhere would say "dataset not found")
    "label: output is a directory, before reading": (["label", "{dir}/nowhere", "--model", "{bundle}", "--out",
                                                      "{dir}/made.parquet"],
                                                     "--out: expected a labels file to write, got the directory"),
    "label: bad scheduler address, before reading": (["label", "{dir}/nowhere", "--model", "{bundle}", "--out",
                                                      "{dir}/l.parquet", "--scheduler", "10.0.0.1:8786"],
                                                     "--scheduler: expected tcp://HOST:PORT or local:N"),
    "label: calibration seconds and none, before reading": (["label", "{dir}/nowhere", "--model", "{bundle}",
                                                             "--out", "{dir}/l.parquet", "--no-calibration",
                                                             "--calibration-s", "60"],
                                                            "--calibration-s: expected no value with "
                                                            "--no-calibration, got 60"),
    "label: calibration too short for the model, before reading": (["label", "{dir}/nowhere", "--model",
                                                                     "{calibrated}", "--out", "{dir}/l.parquet",
                                                                     "--calibration-s", "5"],
                                                                    "calibration_s: expected at least 5.995 s for "),
    "label: EEG-only fused model, before reading": (["label", "{dir}/nowhere", "--model", "{bundle}", "--out",
                                                     "{dir}/l.parquet", "--fused-model", "{bundle}"],
                                                    "--fused-model: expected a model reading aux channels (EMG), got "),
    "label: tampered model, before reading": (["label", "{dir}/nowhere", "--model", "{tampered}", "--out",
                                                "{dir}/l.parquet"], "model.skops: sha256 mismatch"),
    "label: missing model": (["label", "{sim}", "--model", "{dir}/nomodel", "--out", "{dir}/l.parquet"],
                             "nomodel: expected a model bundle directory, got nothing"),
    "label: model dir without a card": (["label", "{sim}", "--model", "{dir}", "--out", "{dir}/l.parquet"],
                                        "expected a model card, got none"),
    "label: a model's folder of versions, before reading": (["label", "{dir}/nowhere", "--model", "{reg}/riemann",
                                                             "--out", "{dir}/l.parquet"],
                                                            "riemann is a model's folder of versions 1; pass one "
                                                            "version's folder, such as "),
    "label: tampered model": (["label", "{sim}", "--model", "{tampered}", "--out", "{dir}/l.parquet", "--subjects",
                               "01", "--no-progress", "--n-jobs", "1"], "model.skops: sha256 mismatch"),
    "label: unknown subject": (["label", "{sim}", "--model", "{bundle}", "--out", "{dir}/l.parquet", "--subjects",
                                "7"], "subjects: expected some of 01, 02, 03, got unknown 7"),
    "label: server that is not there": (["label", "{sim}", "--model", "http://127.0.0.1:9/v1/models/riemann", "--out",
                                         "{dir}/l.parquet", "--subjects", "01", "--no-progress", "--n-jobs", "1"],
                                        "http://127.0.0.1:9: could not connect"),
    # align
    "align: missing recording": (["align", "{dir}/rec.vhdr", "{file}"], "rec.vhdr: recording not found"),
    "align: frames of another subject": (["align", "{sim}/sub-01/eeg/sub-01_task-drive_eeg.vhdr",
                                          "{sim}/sub-02/beh/sub-02_task-drive_frames.tsv"],
                                         "does the frame log belong to this recording?"),
    "align: a dataset folder as recording": (["align", "{sim}", "{sim}/sub-01/beh/sub-01_task-drive_frames.tsv"],
                                             "got a directory (name one recording file in it"),
    "align: frames not a frame log": (["align", "{sim}/sub-01/eeg/sub-01_task-drive_eeg.vhdr", "{file}"],
                                      "expected a frame log with extension .tsv, .csv, .parquet"),
    "align: negative tolerance": (["align", "{sim}/sub-01/eeg/sub-01_task-drive_eeg.vhdr",
                                   "{sim}/sub-01/beh/sub-01_task-drive_frames.tsv", "--tolerance-ms", "-1"],
                                  "--tolerance-ms: expected a positive finite number"),
    "align: tolerance of nan, before reading": (["align", "{dir}/rec.vhdr", "{file}", "--tolerance-ms", "nan"],
                                                "--tolerance-ms: expected a positive finite number, got nan"),
    # replay
    "replay: two subjects, before reading": (["replay", "{dir}/nowhere", "--subjects", "01,sub-02,02"],
                                             "subjects: expected one subject to replay, got 2 (01, 02)"),
    # serve (each refused before a server starts)
    "serve: public host without a key": (["serve", "--host", "0.0.0.0", "--registry", "{reg}"],
                                         "--host: expected a loopback address without --api-key, got 0.0.0.0"),
    "serve: LAN host without a key": (["serve", "--host", "192.168.1.20", "--registry", "{reg}"],
                                      "got 192.168.1.20 (give --api-key"),
    "serve: IPv6 any without a key": (["serve", "--host", "::", "--registry", "{reg}"], "got ::"),
    "serve: non-ASCII key for workers": (["serve", "--workers", "2", "--api-key", "clé", "--registry", "{reg}"],
                                         "--api-key: expected ASCII characters"),
    # models
    "models show: unknown model": (["models", "show", "nope", "--registry", "{reg}"],
                                   "model 'nope': expected one of the registry's models (backup, riemann)"),
    "models show: unknown version": (["models", "show", "riemann@3", "--registry", "{reg}"],
                                     "expected one of versions 1, got 3"),
    "models show: path separators": (["models", "show", "../riemann", "--registry", "{reg}"],
                                     "model name: expected letters, digits"),
    "models show: missing registry": (["models", "show", "riemann", "--registry", "{dir}/none"],
                                      "--registry: expected a registry folder (REGISTRY/<name>/<version>/), got no "
                                      "such folder"),
    "models: no subcommand": (["models"], "expected a command, got none (see "),
    # infinite numbers, which the options' bounds let through
    "train: calibration of inf seconds, before reading": (["train", "{dir}/nowhere", "-p", "lda-haufe", "--out",
                                                           "{dir}/m", "--calibration-s", "inf"],
                                                          "--calibration-s: expected a positive finite number, got inf"),
    "train: device with an empty index, before reading": (["train", "{dir}/nowhere", "-p", "eegnet", "--out",
                                                           "{dir}/m", "--device", "cpu:"],
                                                          "device: expected one of auto, cpu, cuda (or cuda:N), "
                                                          "got 'cpu:'"),
    "label: calibration of inf seconds": (["label", "{sim}", "--model", "{bundle}", "--out", "{dir}/l.parquet",
                                           "--subjects", "01", "--no-progress", "--n-jobs", "1",
                                           "--calibration-s", "inf"],
                                          "--calibration-s: expected a positive finite number, got inf"),
    "label: negative tolerance": (["label", "{sim}", "--model", "{bundle}", "--out", "{dir}/l.parquet",
                                   "--tolerance-ms", "-1"], "--tolerance-ms: expected a positive finite number, got -1"),
    "label: zero server timeout, before reading": (["label", "{dir}/nowhere", "--model", "{bundle}", "--out",
                                                    "{dir}/l.parquet", "--timeout-s", "0"],
                                                   "--timeout-s: expected a positive finite number, got 0"),
    # named as the option: it was the scheme's step_s, in seconds
    "evaluate: step of inf ms, before reading": (["evaluate", "{dir}/nowhere", "--pipelines", "lda-haufe", "--scheme",
                                                  "online", "--step-ms", "inf"],
                                                 "--step-ms: expected a positive finite number, got inf"),
    # a raw ValueError of the look-up's thread pool
    "live: empty EEG stream name": (["live", "--model", "{bundle}", "--eeg-stream", ""],
                                    "--eeg-stream: expected a stream name, got ''"),
    "live: zero server timeout": (["live", "--model", "{bundle}", "--eeg-stream", "x", "--timeout-s", "0"],
                                  "--timeout-s: expected a positive finite number, got 0"),
    "live: calibration of inf seconds": (["live", "--model", "{bundle}", "--eeg-stream", "x", "--calibration-s",
                                          "inf"], "--calibration-s: expected 0 to 600 s, got inf"),
    "live: buffer of inf seconds": (["live", "--model", "{bundle}", "--eeg-stream", "x", "--buffer-s", "inf"],
                                    "--buffer-s: expected a positive finite number, got inf"),
    "live: buffer of a day": (["live", "--model", "{bundle}", "--eeg-stream", "x", "--buffer-s", "86400"],
                              "--buffer-s: expected at most 900 s (held in memory), got 86400"),
    "live: --out is a directory": (["live", "--model", "{bundle}", "--eeg-stream", "x", "--out", "{dir}/made.parquet"],
                                   "--out: expected a scores file to write, got the directory"),
    "live: --labels-out is a directory": (["live", "--model", "{bundle}", "--eeg-stream", "x", "--marker-stream", "m",
                                           "--frames-stream", "f", "--labels-out", "{dir}/made.parquet"],
                                          "--labels-out: expected a labels file to write, got the directory"),
    "live: --labels-out of unknown format": (["live", "--model", "{bundle}", "--eeg-stream", "x", "--marker-stream",
                                              "m", "--frames-stream", "f", "--labels-out", "{dir}/labels.txt"],
                                             "error: --labels-out: expected a .parquet or .csv file name, got "
                                             "'labels.txt'"),
    "live: --out and --labels-out one file": (["live", "--model", "{bundle}", "--eeg-stream", "x", "--marker-stream",
                                               "m", "--frames-stream", "f", "--out", "{dir}/s.parquet",
                                               "--labels-out", "{dir}/s.parquet"],
                                              "--labels-out: expected another file than out, got"),
    "live: registry is missing": (["live", "--model", "riemann", "--eeg-stream", "x", "--registry", "{dir}/none"],
                                  "--registry: expected a directory of <name>/<version>/ bundles, got no such folder"),
    "live: registry is a file": (["live", "--model", "riemann", "--eeg-stream", "x", "--registry", "{file}"],
                                 "--registry: expected a directory of <name>/<version>/ bundles, got a file"),
    "live: --model a missing folder": (["live", "--model", "{dir}/none", "--eeg-stream", "x"],
                                       "--model: expected a registry name (NAME[@VERSION]), a bundle directory or a "
                                       "server URL, got no such folder"),
    "live: --model a model's folder of versions": (["live", "--model", "{reg}/riemann", "--eeg-stream", "x"],
                                                   "riemann is a model's folder of versions 1; pass one version's "
                                                   "folder, such as "),
    "live: --model a file": (["live", "--model", "{file}", "--eeg-stream", "x"],
                             "--model: expected a registry name (NAME[@VERSION]), a bundle directory or a server URL, "
                             "got a file"),
    "serve: body limit of inf MiB": (["serve", "--registry", "{reg}", "--max-body-mb", "inf"],
                                     "--max-body-mb: expected at most 1024 MiB, got inf"),
    "serve: registry is a file": (["serve", "--registry", "{file}", "--port", "0"],
                                  "--registry: expected a directory of <name>/<version>/ bundles, got a file"),
}


@pytest.fixture(scope="module")
def calibrated_bundle(tmp_path_factory, synthetic_calibrated):
    """The folder of a bundle with a new-driver score calibration (60 s)."""
    return synthetic_calibrated.save(tmp_path_factory.mktemp("calibrated") / "lda")


@pytest.fixture
def places(tmp_path, sim_dataset, rel_registry, calibrated_bundle):
    work = tmp_path / "work"
    work.mkdir()
    (work / "notes.txt").write_text("not a recording\n")
    (work / "made.parquet").mkdir()
    tampered = tmp_path / "tampered"
    import shutil

    shutil.copytree(rel_registry / "riemann" / "1", tampered)
    flip_byte(tampered / "model.skops")
    return {"sim": sim_dataset, "reg": rel_registry, "bundle": rel_registry / "riemann" / "1", "tampered": tampered,
            "file": work / "notes.txt", "dir": work, "calibrated": calibrated_bundle}


@pytest.mark.parametrize("case", list(CASES))
def test_user_mistakes_exit_2_with_one_line(cli, places, case):
    args, fragment = CASES[case]
    before = files_under(places["dir"])
    result = cli(*(a.format(**places) for a in args))
    assert result.code == 2, (result.stdout, result.stderr)
    assert len(result.error_lines) == 1, result.stderr
    line = result.error_lines[0]
    assert line.startswith("error: ") and fragment in line, line
    assert "Traceback" not in result.stderr
    assert files_under(places["dir"]) == before  # nothing half-written


#: id → (arguments, the option the usage error names).
USAGE_CASES = {
    "no command": (["nope"], "No such command 'nope'"),
    "integer option given text": (["simulate", "out", "--subjects", "many"], "'--subjects'"),
    "missing required option": (["train", "data"], "Missing option '--pipeline'"),
    "unknown option": (["label", "data", "--model", "m", "--output", "x"], "No such option: --output"),
    "serve with zero workers": (["serve", "--workers", "0"], "'--workers'"),
    "serve with a zero body limit": (["serve", "--max-body-mb", "0"], "'--max-body-mb'"),
    "label with a zero batch": (["label", "data", "--model", "m", "--batch-size", "0"], "'--batch-size'"),
}


@pytest.mark.parametrize("case", list(USAGE_CASES))
def test_usage_errors_exit_2_naming_the_option(cli, case):
    args, fragment = USAGE_CASES[case]
    result = cli(*args)
    assert result.code == 2
    assert len(result.error_lines) == 1, result.stderr
    assert result.error_lines[0].startswith("error: ") and fragment in result.error_lines[0], result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(("scheme", "options", "named"), [
    ("cross", ["--evidence-ms", "300", "--consecutive", "2", "--blocks", "3"],
     "--blocks, --consecutive, --evidence-ms"),
    ("within", ["--folds", "3", "--step-ms", "100"], "--folds, --step-ms"),
    ("online", ["--gap-s", "0"], "--gap-s"),
])
def test_evaluate_warns_of_options_its_scheme_does_not_use(cli, tmp_path, scheme, options, named):
    result = cli("evaluate", tmp_path / "nowhere", "--pipelines", "lda-haufe", "--scheme", scheme, *options)
    assert result.code == 2 and result.error_lines[-1].endswith("nowhere: dataset not found"), result.stderr
    assert result.error_lines[:-1] == [f"warning: {named}: not used by --scheme {scheme}, ignored"]
    # the options a scheme takes, given or not, say nothing
    result = cli("evaluate", tmp_path / "nowhere", "--pipelines", "lda-haufe", "--scheme", "online", "--folds", "3",
                 "--evidence-ms", "300", "--step-ms", "100")
    assert len(result.error_lines) == 1, result.stderr


def test_evaluate_warns_of_a_device_that_no_pipeline_uses(cli, tmp_path):
    result = cli("evaluate", tmp_path / "nowhere", "--pipelines", "lda-haufe,riemann-mdm", "--device", "cpu")
    assert result.code == 2 and result.error_lines[-1].endswith("nowhere: dataset not found"), result.stderr
    assert result.error_lines[:-1] == ["warning: --device: no CNN pipeline among lda-haufe, riemann-mdm, ignored"]
    for pipelines, device in (("lda-haufe,eegnet", "cpu"), ("lda-haufe", "tpu")):  # used; refused, not ignored
        result = cli("evaluate", tmp_path / "nowhere", "--pipelines", pipelines, "--device", device)
        assert len(result.error_lines) == 1, result.stderr


@pytest.mark.parametrize("command", [["evaluate", "--pipelines", "lda-haufe"], ["label", "--model", "{bundle}"]])
def test_n_jobs_beside_a_scheduler_is_said_to_be_ignored(cli, places, command):
    args = [command[0], places["dir"] / "nowhere", *(a.format(**places) for a in command[1:])]
    result = cli(*args, "--scheduler", "local:2", "--n-jobs", "2")
    assert result.code == 2 and result.error_lines[-1].endswith("nowhere: dataset not found"), result.stderr
    assert result.error_lines[:-1] == ["warning: --n-jobs: not used with --scheduler, ignored"]
    result = cli(*args, "--n-jobs", "2")
    assert len(result.error_lines) == 1, result.stderr


def test_label_of_a_recording_file_says_frame_logs_come_from_bids(cli, places, tmp_path):
    """A recording file carries no frame log (one put beside it is not read): the line says where logs are read,
    and offers no --skip-missing-frames when no recording would be left to label."""
    import shutil

    for part in (places["sim"] / "sub-01" / "eeg").glob("sub-01_task-drive_eeg.*"):
        shutil.copy(part, tmp_path)
    result = cli("label", tmp_path / "sub-01_task-drive_eeg.vhdr", "--model", places["bundle"], "--out",
                 tmp_path / "l.parquet", "--no-progress")
    assert result.code == 2 and len(result.error_lines) == 1, result.stderr
    line = result.error_lines[0]
    assert "read from a BIDS dataset's sub-XX/beh/*_frames.tsv only" in line and "skip-missing" not in line, line


def test_models_list_of_a_missing_registry_says_so(cli, tmp_path):
    result = cli("models", "list", "--registry", tmp_path / "none")
    assert result.code == 2 and "expected a registry folder" in result.stderr and "no such folder" in result.stderr
    (tmp_path / "empty").mkdir()
    result = cli("models", "list", "--registry", tmp_path / "empty")
    assert result.code == 0 and f"no models in {tmp_path / 'empty'}" in result.stdout


def test_models_list_of_a_model_or_bundle_folder_names_the_registry(cli, places, tmp_path):
    """``--registry REG/riemann`` (a model's folder) or ``REG/riemann/1`` (a bundle) said only "no models in …"."""
    reg = places["reg"]
    for folder, fragment in [(reg / "riemann", f"got {reg / 'riemann'}, the folder of model riemann"),
                             (reg / "riemann" / "1", f"got {reg / 'riemann' / '1'}, a bundle folder (riemann@1)")]:
        result = cli("models", "list", "--registry", folder)
        assert result.code == 2 and len(result.error_lines) == 1, result.stderr
        assert fragment in result.stderr and result.stderr.rstrip().endswith(f"; pass --registry {reg}"), result.stderr
        result = cli("models", "list", "--registry", folder, "--json")
        assert result.code == 2 and fragment in result.stderr and not result.stdout, result.stdout
    import shutil

    shutil.copytree(reg / "riemann" / "1", tmp_path / "bundle")  # a bundle saved with --out: no registry above it
    result = cli("models", "list", "--registry", tmp_path / "bundle")
    assert result.code == 2 and result.stderr.rstrip().endswith(f"got {tmp_path / 'bundle'}, a bundle folder")


def test_models_show_of_a_model_or_bundle_folder_names_the_registry(cli, places):
    """``models show riemann --registry REG/riemann`` said the registry holds no models ("none"), as list did."""
    reg = places["reg"]
    for folder, fragment in [(reg / "riemann", f"got {reg / 'riemann'}, the folder of model riemann"),
                             (reg / "riemann" / "1", f"got {reg / 'riemann' / '1'}, a bundle folder (riemann@1)")]:
        for ref in ("riemann", "riemann@1"):
            result = cli("models", "show", ref, "--registry", folder)
            assert result.code == 2 and len(result.error_lines) == 1, result.stderr
            assert fragment in result.stderr and result.stderr.rstrip().endswith(f"; pass --registry {reg}"), \
                result.stderr
    result = cli("models", "show", "nothing", "--registry", reg)  # a real registry: the unknown name, as before
    assert result.code == 2 and "expected one of the registry's models (" in result.stderr, result.stderr


def test_models_list_names_a_card_it_skips(cli, places, tmp_path):
    import shutil

    reg = tmp_path / "reg"
    shutil.copytree(places["reg"], reg)
    card = next(reg.glob("*/*/card.json"))
    card.write_text("{not json")
    result = cli("models", "list", "--registry", reg)
    assert result.code == 0 and "warning: skipped" in result.stderr and str(card.parent) in result.stderr


@pytest.mark.parametrize("auc, got", [("high", "got str 'high'"), (10**400, "within float range, got int 1000")])
def test_models_list_and_show_skip_a_card_whose_auc_is_no_float(cli, places, tmp_path, auc, got):
    import json
    import shutil

    reg = tmp_path / "reg"
    shutil.copytree(places["reg"], reg)
    card = next(reg.glob("*/*/card.json"))
    card.write_text(json.dumps({**json.loads(card.read_text()), "metrics": {"inner_cv_auc_mean": auc}}))
    result = cli("models", "list", "--registry", reg)
    assert result.code == 0 and "expected metrics.inner_cv_auc_mean as a number" in result.stderr
    result = cli("models", "show", card.parent.parent.name, "--registry", reg)
    assert result.code == 2 and len(result.error_lines) == 1 and got in result.error_lines[0]


def test_models_show_prints_a_null_auc_as_a_dash(cli, places, tmp_path):
    import json
    import shutil

    reg = tmp_path / "reg"
    shutil.copytree(places["reg"], reg)
    card = next(reg.glob("*/*/card.json"))
    d = json.loads(card.read_text())
    unknown = {k: v for k, v in d["metrics"].items() if k not in ("inner_cv_auc_mean", "inner_cv_auc_sd")}
    for metrics in ({**d["metrics"], "inner_cv_auc_mean": None, "inner_cv_auc_sd": None}, unknown):  # null, absent
        card.write_text(json.dumps({**d, "metrics": metrics}))
        result = cli("models", "show", card.parent.parent.name, "--registry", reg)
        assert result.code == 0 and "inner-CV AUC: — ± —" in result.stdout, result.stderr


def test_models_list_prints_a_nan_auc_as_a_dash(cli, places, tmp_path):
    import json
    import shutil

    reg = tmp_path / "reg"
    shutil.copytree(places["reg"], reg)
    card = reg / "riemann" / "1" / "card.json"
    d = json.loads(card.read_text())
    card.write_text(json.dumps({**d, "metrics": {**d["metrics"], "inner_cv_auc_mean": float("nan")}}))
    result = cli("models", "list", "--registry", reg)
    row = next(line for line in result.stdout.splitlines() if line.startswith("riemann@1 "))
    assert result.code == 0 and row.split()[2] == "—", result.stdout


def test_models_list_and_show_keep_a_threshold_below_1_apart_from_1(cli, places, tmp_path):
    import json
    import shutil

    reg = tmp_path / "reg"
    shutil.copytree(places["reg"], reg)
    card = reg / "riemann" / "1" / "card.json"
    card.write_text(json.dumps({**json.loads(card.read_text()), "threshold": 0.9999909138237945}))
    result = cli("models", "list", "--registry", reg)
    row = next(line for line in result.stdout.splitlines() if line.startswith("riemann@1 "))
    assert result.code == 0 and row.split()[3] == "0.99999", result.stdout
    result = cli("models", "show", "riemann", "--registry", reg)
    assert result.code == 0 and "threshold:    0.99999 (" in result.stdout, result.stdout


def test_models_show_names_no_model_rate_for_a_card_without_one(cli, places, tmp_path):
    import json
    import shutil

    reg = tmp_path / "reg"
    shutil.copytree(places["reg"], reg)
    card = reg / "riemann" / "1" / "card.json"
    card.write_text(json.dumps({**json.loads(card.read_text()), "model_sfreq": None}))
    result = cli("models", "show", "riemann", "--registry", reg)
    line = next(line for line in result.stdout.splitlines() if line.startswith("input:"))
    assert result.code == 0 and line.endswith("s window)") and "model rate" not in line, line


def test_models_show_says_an_emg_model_calibrates_on_emg(cli, places, tmp_path):
    import json
    import shutil

    from bci_brake.driver_calibration import ScoreCalibration

    reg = tmp_path / "reg"
    shutil.copytree(places["reg"], reg)
    card = reg / "riemann" / "1" / "card.json"
    cal = {k: 1 if k == "n_drivers" else 0.5 for k in ScoreCalibration.__dataclass_fields__}
    d = json.loads(card.read_text())
    emg_only = {**d["pipeline"], "eeg_channels": "none", "aux_ch_names": ["EMG"]}  # signals must match it
    for signals, read, pipeline in (("emg", "unlabelled EMG (", emg_only), ("eeg", "unlabelled EEG (", d["pipeline"])):
        card.write_text(json.dumps({**d, "signals": signals, "driver_calibration": cal, "pipeline": pipeline}))
        result = cli("models", "show", "riemann", "--registry", reg)
        assert result.code == 0 and read in result.stdout, result.stdout + result.stderr


def test_a_card_whose_signals_disagree_with_its_pipeline_is_refused(cli, places, tmp_path):
    """A fused model's card edited to say ``eeg`` loaded, and ``models show`` left out that its scores read the
    leg's movement; an EEG model's card saying ``eeg+emg`` loaded too."""
    import json
    import shutil

    reg = tmp_path / "reg"
    shutil.copytree(places["reg"], reg)
    card = reg / "riemann" / "1" / "card.json"
    d = json.loads(card.read_text())
    fused = {**d["pipeline"], "eeg_channels": "all", "aux_ch_names": ["EMG"]}
    for pipeline, signals, expected in ((fused, "eeg", "eeg+emg"), (d["pipeline"], "eeg+emg", "eeg")):
        card.write_text(json.dumps({**d, "signals": signals, "pipeline": pipeline}))
        result = cli("models", "show", "riemann", "--registry", reg)
        assert result.code == 2 and result.error_lines == [
            f"error: {card}: signals: expected {expected!r} (what pipeline {d['pipeline']['name']} reads), got "
            f"{signals!r}"], result.stderr
        from bci_brake import load_model
        from bci_brake.validation import ModelError

        with pytest.raises(ModelError, match="signals: expected"):
            load_model(card.parent)
    card.write_text(json.dumps({**d, "pipeline": {**d["pipeline"], "aux_ch_names": None}}))
    result = cli("models", "show", "riemann", "--registry", reg)
    assert result.code == 2 and "pipeline: expected aux_ch_names as a list of channel names, got None" in result.stderr


def test_models_list_and_show_json_are_strict_json_for_a_nan_in_a_card(cli, places, tmp_path):
    import json
    import shutil

    reg = tmp_path / "reg"
    shutil.copytree(places["reg"], reg)
    card = next(reg.glob("*/*/card.json"))
    d = json.loads(card.read_text())
    card.write_text(json.dumps({**d, "metrics": {**d["metrics"], "inner_cv_auc_mean": float("nan"),
                                                 "threshold_far_per_min": float("inf")}}))

    def refuse(constant):
        raise AssertionError(f"not JSON: {constant}")

    result = cli("models", "list", "--registry", reg, "--json")
    assert result.code == 0, result.stderr
    listed = json.loads(result.stdout, parse_constant=refuse)["models"]
    assert [m["inner_cv_auc"] for m in listed if m["path"] == str(card.parent)] == [None]
    result = cli("models", "show", f"{card.parent.parent.name}@{card.parent.name}", "--registry", reg, "--json")
    assert result.code == 0, result.stderr
    metrics = json.loads(result.stdout, parse_constant=refuse)["metrics"]
    assert metrics["inner_cv_auc_mean"] is None and metrics["threshold_far_per_min"] is None


def test_console_script_prints_one_line(places):
    """The installed entry point (python -m bci_brake) in a fresh interpreter: exit 2, one line, no traceback."""
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    proc = subprocess.run([sys.executable, "-m", "bci_brake", "models", "show", "../x", "--registry",
                           str(places["reg"])], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]
    assert proc.stderr.startswith("error: model name: expected")
