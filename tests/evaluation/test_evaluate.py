"""evaluate(): orchestration, outputs, cache and resume, the CLI and the dask path on the simulated cohort.

Most tests replace :func:`bci_brake.training.train` by a fast deterministic stand-in (in-process, n_jobs=1) so
they check this module's logic — folds, caching, metrics, report — rather than classifier quality; the slow and
integration tests run real pipelines end to end.
"""

from __future__ import annotations

import json
import re
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

import bci_brake as bb
from bci_brake.driver_calibration import CALIBRATION_S
from bci_brake.evaluation import evaluate
from bci_brake.evaluation.report import SIMULATED_BANNER, ReportFigure, write_report
from bci_brake.evaluation.results import STIM_OFFSETS_S
from bci_brake.events import trials
from bci_brake.validation import ConfigError, ValidationError

PNG = 'src="data:image/png;base64,'


class FakeBundle:
    """Scores a window by the mean of its last 0.2 s at Pz (logistic in units of 5 µV): deterministic, and the
    same for cut windows and continuous traces."""

    name = "fake"
    threshold = 0.5
    needs_reference = recentres = False
    score_calibration = None  # scores are used as they are: nothing to calibrate to a new driver
    card = SimpleNamespace(driver_calibration_missing="a test double")

    def calibrate(self, eeg, name="data"):
        return None

    def __init__(self, ws):
        self.n_times = ws.X.shape[2]
        self.ch_names, self.aux_ch_names = list(ws.ch_names), []  # EEG only, the rows the runner hands it
        self.input_ch_names = self.ch_names
        self.pz = ws.ch_names.index("Pz")
        self.scale = 5e-6  # volts

    def predict_proba(self, X):
        z = np.asarray(X)[:, self.pz, -40:].mean(axis=1) / self.scale
        return 1.0 / (1.0 + np.exp(-z))

    def predict_proba_continuous(self, data, ends):
        c = np.r_[0.0, np.cumsum(np.asarray(data[self.pz], dtype=float))]
        z = (c[ends + 1] - c[ends + 1 - 40]) / 40 / self.scale
        return 1.0 / (1.0 + np.exp(-z))


@pytest.fixture
def fake_train(monkeypatch):
    """Replace bci_brake.training.train; returns the list of (pipeline, training subjects) calls."""
    calls = []
    state = {"fail_at": None}

    def train(ws, pipeline="riemann-xdawn-ts", random_state=0, progress=True, **kw):
        calls.append((pipeline, tuple(sorted(set(ws.subject.tolist()))), len(ws)))
        if state["fail_at"] is not None and len(calls) == state["fail_at"]:
            raise RuntimeError("worker lost")
        return FakeBundle(ws)

    import bci_brake.training

    monkeypatch.setattr(bci_brake.training, "train", train)
    train.calls = calls
    train.state = state
    return train


@pytest.fixture(scope="module")
def recordings(sim_dataset):
    return bb.read_dataset(sim_dataset)


def run(recordings, tmp_path, scheme="cross", **kw):
    kw.setdefault("pipelines", ["riemann-mdm"])
    return evaluate(recordings, scheme=scheme, out=tmp_path, n_jobs=1, progress=False, n_permutations=50, **kw)


@pytest.mark.parametrize("simulated", [True, False])
def test_report_figures_say_simulated(tmp_path, simulated):
    from matplotlib.figure import Figure

    fig = Figure()
    fig.subplots().plot([0, 1])
    for _ in range(2):  # a figure written twice is marked once
        write_report(tmp_path, "t", {}, simulated, [], [], [ReportFigure("roc", "ROC", "", fig)])
    # the mark travels with a PNG copied out of the report
    assert [t.get_text() for t in fig.texts] == (["simulated data"] if simulated else [])
    assert (tmp_path / "fig-roc.png").exists()


def test_a_report_removes_the_figure_temporaries_of_a_killed_run(tmp_path):
    from matplotlib.figure import Figure

    from bci_brake.atomic import _host

    # a run killed while it wrote a figure this report does not draw (another scheme's)
    stale = tmp_path / f".fig-false-alarms.png.tmp-{_host()}-999999999-abc.png"
    stale.write_bytes(b"half a PNG")
    fig = Figure()
    fig.subplots().plot([0, 1])
    write_report(tmp_path, "t", {}, True, [], [], [ReportFigure("roc", "ROC", "", fig)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig-roc.png", "report.html"]


def test_cross_outputs_and_baseline(recordings, tmp_path, fake_train):
    (tmp_path / "fig-signal-gain.png").write_bytes(b"a figure of an earlier run this one does not draw")
    res = run(recordings, tmp_path)
    assert not (tmp_path / "fig-signal-gain.png").exists()
    subjects = sorted({r.subject for r in recordings})
    # lda-haufe joined the comparison on its own, first
    assert res.summary["pipelines_evaluated"] == ["lda-haufe", "riemann-mdm"]
    assert res.summary["baseline_added"] is True
    assert len(res.results) == 2 * len(subjects)
    assert set(res.results["subject"]) == set(subjects)
    # no held-out subject ever reached training
    for (_, trained_on, _), (_, row) in zip(fake_train.calls, res.results.iterrows()):
        assert row["subject"] not in trained_on
    assert res.results["auc"].between(0, 1).all()
    assert res.results["chance_auc_95"].gt(0.5).all()
    csv = pd.read_csv(tmp_path / "results.csv", dtype={"subject": str})
    assert list(csv.columns[:8]) == ["scheme", "pipeline", "subject", "fold", "n_train", "n_train_targets",
                                     "n_test", "n_test_targets"]
    np.testing.assert_allclose(csv["auc"], res.results["auc"], rtol=1e-5)
    summary = json.loads((tmp_path / "summary.json").read_text())  # strict JSON: no NaN
    assert summary["simulated"] is True and summary["data"]["n_subjects"] == len(subjects)
    assert summary["libraries"]["numpy"] == np.__version__
    assert set(summary["pipelines"]) == {"lda-haufe", "riemann-mdm"}
    assert summary["stats"][0]["test"] == "sign-flip exact"
    html = (tmp_path / "report.html").read_text()
    assert SIMULATED_BANNER in html
    assert html.count(PNG) >= 3  # per-subject AUC, ROC, ERPs
    for name in ("subject-auc", "roc", "erp"):
        assert (tmp_path / f"fig-{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"id='{name}'" in html
    assert "lda-haufe (the Haufe et al. 2011 LDA baseline) was added" in html
    assert "bci_brake.evaluation.evaluate(" in html  # the command that produced it
    assert "<th></th>" not in html  # no blank column left by a pivot's column-index name
    for name, e in res.summary["pipelines"].items():  # one fold per subject: the subject's chance is its fold's
        fold_chance = res.results[res.results["pipeline"] == name].set_index("subject")["chance_auc_95"]
        assert e["chance_auc_95_subjects"] == pytest.approx(fold_chance.to_dict())


def test_no_baseline_and_unknown_pipeline(recordings, tmp_path, fake_train):
    res = run(recordings, tmp_path, pipelines=["riemann-mdm"], baseline=False, report=False)
    assert res.summary["pipelines_evaluated"] == ["riemann-mdm"] and res.summary["stats"] == []
    assert not (tmp_path / "report.html").exists() and (tmp_path / "results.csv").exists()
    with pytest.raises(ConfigError, match="pipeline: expected one of"):
        run(recordings, tmp_path, pipelines=["no-such-pipeline"])
    with pytest.raises(ConfigError, match="scheme: expected one of within, cross, online"):
        run(recordings, tmp_path, scheme="sideways")


def test_a_pipeline_name_no_model_can_take_is_refused_before_any_fold(recordings, tmp_path, fake_train):
    from bci_brake.pipelines.config import pipeline_dir

    text = (pipeline_dir() / "lda-haufe.yaml").read_text().replace("name: lda-haufe", "name: my lda", 1)
    (tmp_path / "mine.yaml").write_text(text)
    with pytest.raises(ValidationError, match="model name: expected letters, digits"):
        run(recordings, tmp_path / "out", pipelines=[str(tmp_path / "mine.yaml")])
    assert not fake_train.calls


def test_yaml_pipeline_is_labelled_by_its_name(recordings, tmp_path, fake_train):
    from bci_brake.pipelines.config import pipeline_dir

    text = (pipeline_dir() / "lda-haufe.yaml").read_text().replace("name: lda-haufe", "name: my-lda", 1)
    (tmp_path / "mine.yaml").write_text(text)
    res = run(recordings, tmp_path / "out", pipelines=[str(tmp_path / "mine.yaml")], report=False)
    assert list(dict.fromkeys(res.results["pipeline"])) == ["lda-haufe", "my-lda"]
    assert any(p.name.startswith("my-lda-") for p in (tmp_path / "out" / ".cache").glob("*/*"))


def test_an_edited_copy_named_like_the_baseline_is_refused_while_the_baseline_is_added(recordings, tmp_path,
                                                                                       fake_train):
    from bci_brake.pipelines.config import pipeline_dir

    text = (pipeline_dir() / "lda-haufe.yaml").read_text()
    (tmp_path / "edited.yaml").write_text(text.replace("n_intervals: 12", "n_intervals: 6"))
    (tmp_path / "copy.yaml").write_text(text)
    # the baseline was left out, and the edited copy was reported as lda-haufe
    with pytest.raises(ConfigError, match=r"pipelines: expected a name other than the baseline's for an edited "
                                          r"lda-haufe \(or no added baseline: --no-baseline\), got .*edited.yaml"):
        run(recordings, tmp_path / "out", pipelines=[str(tmp_path / "edited.yaml")], report=False)
    assert not fake_train.calls
    res = run(recordings, tmp_path / "copy", pipelines=[str(tmp_path / "copy.yaml")], report=False)
    assert res.summary["pipelines_evaluated"] == ["lda-haufe"] and not res.summary["baseline_added"]
    res = run(recordings, tmp_path / "alone", pipelines=[str(tmp_path / "edited.yaml")], baseline=False, report=False)
    assert res.summary["pipelines_evaluated"] == ["lda-haufe"]


def test_a_rerun_stopped_while_writing_leaves_no_file_of_the_earlier_run(recordings, tmp_path, fake_train,
                                                                          monkeypatch):
    """Stopped between results.csv and its report, a rerun left the earlier run's summary, report and figures beside
    results they do not describe (until the next run)."""
    import bci_brake.evaluation.report as report

    run(recordings, tmp_path)
    assert (tmp_path / "report.html").exists() and list(tmp_path.glob("fig-*.png"))

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_evaluation_report", stopped)
    with pytest.raises(KeyboardInterrupt):
        run(recordings, tmp_path, random_state=1)
    assert json.loads((tmp_path / "summary.json").read_text())["settings"]["random_state"] == 1
    assert not (tmp_path / "report.html").exists() and not list(tmp_path.glob("fig-*.png"))


def test_rerun_uses_the_cache(recordings, tmp_path, fake_train, monkeypatch):
    first = run(recordings, tmp_path)
    n_calls = len(fake_train.calls)
    assert n_calls == 2 * 3 and first.summary["n_folds_cached"] == 0
    (tmp_path / "report.html").unlink()
    second = run(recordings, tmp_path)
    assert len(fake_train.calls) == n_calls  # no fold retrained
    assert second.summary["n_folds_cached"] == 6
    pd.testing.assert_frame_equal(first.results.drop(columns=["fit_s", "score_s"]),
                                  second.results.drop(columns=["fit_s", "score_s"]))
    assert (tmp_path / "report.html").exists()
    # another seed is another pipeline digest: everything is retrained; without a report, none is left behind
    run(recordings, tmp_path, random_state=1, report=False)
    assert len(fake_train.calls) == 2 * n_calls
    assert not (tmp_path / "report.html").exists() and not list(tmp_path.glob("fig-*.png"))
    # so is another library version: the report names the versions that produced the numbers
    import bci_brake.evaluation.core as core

    versions = core._library_versions()
    monkeypatch.setattr(core, "_library_versions", lambda: {**versions, "scikit-learn": "0.0-other"})
    assert run(recordings, tmp_path, random_state=1, report=False).summary["n_folds_cached"] == 0
    assert len(fake_train.calls) == 3 * n_calls


def test_cli_counts_cached_folds_over_every_pipeline(sim_dataset, tmp_path, fake_train, capsys):
    """Two pipelines of 3 folds: a rerun takes 6 folds from the cache, of 6 (not 6 of the 3 per pipeline)."""
    from bci_brake.cli import main

    args = ["evaluate", str(sim_dataset), "--pipelines", "riemann-mdm", "--out", str(tmp_path), "--n-jobs", "1",
            "--permutations", "20"]
    for cached in (0, 6):
        try:
            main(args)
        except SystemExit as exc:
            assert exc.code in (0, None)
        assert f"3 folds per pipeline ({cached} of 6 from the cache)" in capsys.readouterr().out


def test_a_pipeline_joining_the_comparison_leaves_the_others_folds_cached(recordings, tmp_path, fake_train):
    """emg-envelope reads EMG and has its own windows, so the evaluation's windows gain EMG rows and a second
    group: the pipelines already evaluated are still read from the cache, and only data a pipeline reads retrain
    it (the EMG: emg-envelope alone; an EEG channel: the two EEG pipelines)."""
    import copy

    run(recordings, tmp_path, report=False)
    n_calls = len(fake_train.calls)
    both = run(recordings, tmp_path, pipelines=["riemann-mdm", "emg-envelope"], report=False)
    assert both.summary["n_folds_cached"] == 2 * 3 and both.summary["n_folds_computed"] == 3
    assert {c[0]["name"] for c in fake_train.calls[n_calls:]} == {"emg-envelope"}
    assert run(recordings, tmp_path, report=False).summary["n_folds_cached"] == 2 * 3  # and when it leaves
    for channel, retrained in (("EMG", 3), ("Cz", 2 * 3)):
        changed = copy.deepcopy(recordings)
        changed[0].raw._data[changed[0].raw.ch_names.index(channel)] *= 1.5
        res = run(changed, tmp_path, pipelines=["riemann-mdm", "emg-envelope"], report=False)
        assert res.summary["n_folds_computed"] == retrained


def test_interrupted_run_resumes_to_the_uninterrupted_result(recordings, tmp_path, fake_train):
    fake_train.state["fail_at"] = 2
    with pytest.raises(RuntimeError, match="worker lost"):
        run(recordings, tmp_path / "a", report=False)
    cached = list((tmp_path / "a" / ".cache").rglob("*.json"))
    assert len(cached) == 1  # the fold finished before the failure was kept
    fake_train.state["fail_at"] = None
    before = len(fake_train.calls)
    resumed = run(recordings, tmp_path / "a", report=False)
    assert len(fake_train.calls) - before == 5 and resumed.summary["n_folds_cached"] == 1
    clean = run(recordings, tmp_path / "b", report=False)
    cols = ["pipeline", "subject", "fold", "auc", "balanced_accuracy", "chance_auc_95", "threshold", "n_train"]
    pd.testing.assert_frame_equal(resumed.results[cols], clean.results[cols])


def test_within_scheme_rows_and_gap(recordings, tmp_path, fake_train):
    res = run(recordings, tmp_path, scheme="within", n_blocks=3, baseline=False, report=False)
    n_sub = len({r.subject for r in recordings})
    assert len(res.results) == 3 * n_sub
    assert res.results.groupby("subject")["fold"].nunique().eq(3).all()
    for (_, trained_on, _), subject in zip(fake_train.calls, res.results["subject"]):
        assert trained_on == (subject,)  # within: only the subject's own other blocks
    assert res.summary["settings"]["gap_s"] == pytest.approx(1.0)
    assert res.summary["settings"]["min_train_test_distance_s"] >= 1.0 - 1e-9
    assert "gap of 1 s" in res.summary["scheme_description"]
    # a subject's AUC is the mean of its 3 blocks, so its chance is that of a mean of 3 surrogate AUCs, not the
    # mean of the blocks' own 95th percentiles (which overstated it)
    e = res.summary["pipelines"]["riemann-mdm"]
    for subject, d in res.details["riemann-mdm"].items():
        null = np.mean(d["null_auc"], axis=0)
        assert e["chance_auc_95_subjects"][subject] == pytest.approx(np.quantile(null, 0.95))
        fold_mean = res.results.loc[res.results["subject"] == subject, "chance_auc_95"].mean()
        assert e["chance_auc_95_subjects"][subject] < fold_mean
    assert e["chance_auc_95_mean"] == pytest.approx(np.mean(list(e["chance_auc_95_subjects"].values())))


def test_the_roc_caption_says_a_subjects_curve_pools_its_folds(recordings, tmp_path, fake_train):
    """Within: the tables average a subject's block AUCs while its ROC curve pools the blocks' windows, so the
    caption says which it draws; one fold per subject (cross) has nothing to pool."""
    pooled = "A subject&#x27;s curve pools the test windows of all its folds (one model each)"
    run(recordings, tmp_path / "w", scheme="within", n_blocks=3, baseline=False)
    caption = re.search(r"<figure id='roc'>.*?<figcaption>(.*?)</figcaption>", (tmp_path / "w" / "report.html")
                        .read_text(), re.S).group(1)
    assert pooled in caption
    run(recordings, tmp_path / "c", baseline=False)
    assert pooled not in (tmp_path / "c" / "report.html").read_text()


def test_online_scheme_metrics_and_figures(recordings, tmp_path, fake_train):
    res = run(recordings, tmp_path, scheme="online", pipelines=["lda-haufe"])
    r = res.results
    assert len(r) == len({x.subject for x in recordings})
    # the first CALIBRATION_S of each subject's first recording calibrate the model and are never scored
    firsts = {x.subject: x.key for x in reversed(recordings)}
    skip = {x.key: CALIBRATION_S if firsts[x.subject] == x.key else 0.0 for x in recordings}
    n_targets = sum(int(((tr["kind"] == "target") & (tr["stim_s"] >= skip[x.key])).sum())
                    for x in recordings for tr in [trials(x.events)])
    assert 0 < r["n_emergencies"].sum() == n_targets
    assert (r["n_before_pedal"] <= r["n_detected"]).all() and (r["n_detected"] <= r["n_emergencies"]).all()
    assert (r["false_alarms_per_min"] >= 0).all() and (r["normal_minutes"] > 0).all()
    assert r["normal_minutes"].sum() < sum(x.duration_s for x in recordings) / 60
    e = res.summary["pipelines"]["lda-haufe"]
    assert e["n_detected"] == int(r["n_detected"].sum())
    # at the stored threshold, only alarms strictly before the press count as detected before the pedal
    n_lead_positive = sum(v > 0 for d in res.details["lda-haufe"].values() for v in d["lead_ms"])
    assert e["n_before_pedal"] == int(r["n_before_pedal"].sum()) == n_lead_positive
    assert e["before_pedal_pct"] == pytest.approx(100.0 * n_lead_positive / e["n_emergencies"])
    for s, d in res.details["lda-haufe"].items():
        assert d["auc_stim"].shape == STIM_OFFSETS_S.shape
        assert len(d["lead_ms"]) == int(r.loc[r["subject"] == s, "n_detected"].iloc[0])
    html = (tmp_path / "report.html").read_text()
    for name in ("auc-time", "lead-time", "false-alarms", "reliability"):
        assert f"id='{name}'" in html
    # the scores' calibration against the intention instants (a logistic of Pz is no calibrated probability)
    c = res.summary["pipelines"]["lda-haufe"]["calibration"]
    assert 0 < c["intention_rate"] < 0.1 and c["mean_p"] > 0.3 and 0.2 < c["ece"] <= 1
    assert len(c["reliability"]["p_mean"]) == 10 and r["ece"].between(0, 1).all()
    assert "Calibration of p" in html
    assert html.count(PNG) >= 6
    assert re.search(r"every 50 ms", res.summary["scheme_description"])


def test_online_traces_are_the_bundle_sliding_over_each_recording(recordings, tmp_path, fake_train):
    """Trace i is the bundle's score of the raw window ending at t[i] of that recording, as serving scores it."""
    run(recordings, tmp_path, scheme="online", pipelines=["lda-haufe"], baseline=False, report=False)
    for fold in sorted((tmp_path / ".cache").rglob("*.json"))[:2]:
        out = json.loads(fold.read_text())
        for tr in out["traces"]:
            rec = recordings[tr["recording"]]
            assert rec.subject in fold.stem
            X, t, _ = bb.sliding_windows(rec, bb.WindowSpec(), recordings[0].eeg_names, step_s=0.05)
            first = next(r for r in recordings if r.subject == rec.subject) is rec
            kept = t >= (CALIBRATION_S if first else 0.0)  # the calibration seconds are not scored
            np.testing.assert_allclose(tr["t"], t[kept])
            bundle = FakeBundle(bb.extract_windows(rec, bb.WindowSpec(), recordings[0].eeg_names))
            np.testing.assert_allclose(tr["p"], bundle.predict_proba(X[kept].astype(np.float32)), rtol=1e-5)


@pytest.mark.slow
def test_cli_end_to_end_real_pipelines(sim_dataset, tmp_path, capsys):
    from bci_brake.cli import main

    out = tmp_path / "cross"
    try:  # success returns or exits with status 0, as a console script may
        main(["evaluate", str(sim_dataset), "--pipelines", "riemann-xdawn-ts", "--scheme", "cross",
              "--out", str(out), "--n-jobs", "2", "--permutations", "50", "--gap-s", "1.23456789"])
    except SystemExit as exc:
        assert exc.code in (0, None)
    captured = capsys.readouterr()
    printed = captured.out
    assert "SIMULATED DATA" in printed and "lda-haufe" in printed and "riemann-xdawn-ts" in printed
    assert f"report: {out / 'report.html'}" in printed
    assert "warning: --gap-s: not used by --scheme cross, ignored" in captured.err
    res = pd.read_csv(out / "results.csv", dtype={"subject": str})
    assert sorted(res["pipeline"].unique()) == ["lda-haufe", "riemann-xdawn-ts"]
    assert res["auc"].between(0, 1).all()
    html = (out / "report.html").read_text()
    assert html.count(PNG) >= 3 and SIMULATED_BANNER in html
    # run through main([...]), not typed: the command is rebuilt from every option not at its default (cross is)
    command = (f"bci-brake evaluate {sim_dataset} --pipelines riemann-xdawn-ts --out {out} --n-jobs 2 "
               "--gap-s 1.23456789 --permutations 50")  # every digit, as typed, although cross ignores the gap
    assert json.loads((out / "summary.json").read_text())["command"] == command and command in html


def test_cli_errors_are_one_line(sim_dataset, tmp_path, capsys):
    from bci_brake.cli import main

    for args, message in [
        (["--pipelines", "lda-haufe", "--scheme", "sideways"], "error: --scheme: expected one of within, cross, online"),
        (["--pipelines", "nope"], "error: pipeline: expected one of"),
        (["--pipelines", "lda-haufe", "--scheduler", "somewhere"], "error: --scheduler: expected tcp://HOST:PORT"),
    ]:
        with pytest.raises(SystemExit) as info:
            main(["evaluate", str(sim_dataset), "--out", str(tmp_path), *args])
        assert info.value.code == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(message) and "\n" not in err


def test_cli_removes_the_pipelines_folder_a_killed_run_left(tmp_path, monkeypatch, capsys):
    import tempfile

    from bci_brake.atomic import _host
    from bci_brake.cli import main

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    stale = tmp_path / f"bci-brake-pipelines-{_host()}-999999999-abc"  # no such process: a SIGKILL left it
    stale.mkdir()
    with pytest.raises(SystemExit) as info:
        main(["evaluate", str(tmp_path / "missing"), "--pipelines", "lda-haufe", "--out", str(tmp_path / "out")])
    assert info.value.code == 2 and "dataset not found" in capsys.readouterr().err
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith("bci-brake-pipelines")]


@pytest.mark.slow
@pytest.mark.integration
def test_dask_local_cluster_gives_the_joblib_result(recordings, tmp_path):
    distributed = pytest.importorskip("distributed")
    kw = dict(pipelines=["lda-haufe"], scheme="cross", progress=False, n_permutations=50)
    local = evaluate(recordings, out=tmp_path / "joblib", n_jobs=2, **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        remote = evaluate(recordings, out=tmp_path / "dask", scheduler=cluster.scheduler_address, **kw)
    cols = ["pipeline", "subject", "fold", "auc", "balanced_accuracy", "threshold", "n_train"]
    pd.testing.assert_frame_equal(local.results[cols], remote.results[cols])
    assert len(list((tmp_path / "dask" / ".cache").rglob("*.json"))) == len(remote.results)


def test_online_refuses_first_drives_within_the_calibration_seconds(recordings, tmp_path, fake_train):
    import dataclasses

    short = [dataclasses.replace(r, raw=r.raw.copy().crop(tmax=100.0)) if r.subject == "02" else r
             for r in recordings]
    with pytest.raises(ValidationError, match=r"sub-02.*expected a first recording longer than 121 s for "
                                                 r"--scheme online .*got 100\.\d+ s"):
        run(short, tmp_path, scheme="online", pipelines=["lda-haufe"], baseline=False, report=False)
    assert not (tmp_path / ".cache").exists()  # refused before any fold was trained
    # a first recording just past the calibration span leaves too short a trace to shift for the chance level
    brief = [dataclasses.replace(r, raw=r.raw.copy().crop(tmax=135.0)) if r.subject == "02" else r
             for r in recordings]
    with pytest.raises(ValidationError, match=r"sub-02.*expected at least 20 s of scored trace for --scheme online "
                                              r"\(its chance level shifts whole traces by 10 s or more\), got 14\.0"):
        run(brief, tmp_path, scheme="online", pipelines=["lda-haufe"], baseline=False, report=False)
    assert not (tmp_path / ".cache").exists()
    # a step so long that the scored instants of a drive span too little
    with pytest.raises(ValidationError, match=r"--step-ms: expected a step that leaves at least 20 s between the "
                                              r"first and last scored instants of sub-\d+ .*got 100000 ms"):
        run(recordings, tmp_path, scheme="online", pipelines=["lda-haufe"], step_s=100.0, baseline=False,
            report=False)
    assert not (tmp_path / ".cache").exists()


def test_a_trace_step_between_samples_is_recorded_as_the_whole_samples_it_runs(recordings, tmp_path, fake_train):
    res = run(recordings, tmp_path, scheme="online", pipelines=["lda-haufe"], step_s=0.033, baseline=False,
              report=False)
    assert res.summary["settings"]["step_s"] == pytest.approx(0.035)  # 7 samples at 200 Hz, as the traces step
    assert "every 35 ms" in res.summary["scheme_description"]


@pytest.mark.parametrize("as_path", [False, True])
def test_recordings_at_another_rate_are_named_before_any_window_is_cut(recordings, tmp_path, fake_train,
                                                                       monkeypatch, as_path):
    import dataclasses

    import bci_brake.io

    mixed = [dataclasses.replace(r, raw=r.raw.copy().resample(250.0)) if r.subject == "03" else r
             for r in recordings[:4]]
    bad = next(r for r in mixed if r.subject == "03")
    # a dataset folder read from disk is checked as recordings in memory are
    monkeypatch.setattr(bci_brake.io, "read_dataset", lambda data, subjects=None: mixed)
    with pytest.raises(ValidationError, match=rf"{bad.key}: expected sfreq 200 Hz like the first recording "
                                              rf"\({mixed[0].key}\), got 250"):
        run(str(tmp_path) if as_path else mixed, tmp_path / "out", baseline=False, report=False)


def _lda_with_rule(tmp_path, name: str, **rule) -> str:
    """lda-haufe as a YAML file named `name` whose far threshold carries detection-rule settings."""
    import yaml

    from bci_brake.pipelines.config import pipeline_dir

    config = yaml.safe_load((pipeline_dir() / "lda-haufe.yaml").read_text())
    config.update(name=name, threshold={"method": "far", "far_per_min": 1.0, **rule})
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(config))
    return str(path)


def test_online_stored_threshold_metrics_follow_the_cards_detection_rule(recordings, tmp_path, fake_train):
    from bci_brake.detection import DetectionRule

    k4 = _lda_with_rule(tmp_path, "lda-k4", k_consecutive=4)
    default = run(recordings, tmp_path / "a", scheme="online", pipelines=[k4])
    told = run(recordings, tmp_path / "b", scheme="online", pipelines=[k4], rule=DetectionRule(k_consecutive=4))
    rules = default.summary["settings"]["card_detection_rules"]
    assert rules["lda-k4"]["k_consecutive"] == 4 and rules["lda-haufe"]["k_consecutive"] == 1
    cols = ["n_false_alarms", "n_detected", "n_before_pedal"]
    a, b = (r.results.set_index(["pipeline", "subject"])[cols] for r in (default, told))
    pd.testing.assert_frame_equal(a, b)  # each pipeline's card rule, whatever the curves' rule
    # the same scores and threshold (the stand-in bundle's): four steps in a row raise fewer alarms than one
    fewer = a.loc["lda-k4", "n_false_alarms"] - a.loc["lda-haufe", "n_false_alarms"]
    assert (fewer <= 0).all() and (fewer < 0).any()
    assert told.summary["settings"]["detection_rule"]["k_consecutive"] == 4  # the curves' rule, as asked for
    html = (tmp_path / "a" / "report.html").read_text()
    assert "lda-k4: its stored-threshold metrics follow its card&#x27;s detection rule (each step&#x27;s p, 4 " in html
    with pytest.raises(ValidationError, match=r"lda-cusum: --step-ms: expected scores every 50 ms, the step the "
                                              r"model's CUSUM \(cusum_ref 0.1\) was fitted at, got 100 ms"):
        run(recordings, tmp_path / "c", scheme="online", pipelines=[_lda_with_rule(tmp_path, "lda-cusum",
                                                                                   cusum_ref=0.1)], step_s=0.1)


def test_the_command_notes_a_card_rule_other_than_the_curves(sim_dataset, tmp_path, fake_train, capsys):
    """--consecutive sets the event-level curves' rule; the stored-threshold figures the command prints follow
    each card's, and it says so, as the report does."""
    from bci_brake.cli import main

    try:
        main(["evaluate", str(sim_dataset), "--pipelines", "riemann-mdm", "--scheme", "online", "--consecutive", "4",
              "--out", str(tmp_path), "--n-jobs", "1", "--permutations", "20"])
    except SystemExit as exc:
        assert exc.code in (0, None)
    notes = [n for n in capsys.readouterr().out.splitlines() if n.startswith("  note: ")]
    assert notes == [f"  note: {n}: its stored-threshold metrics follow its card's detection rule (each step's p, 1 "
                     "step(s) in a row, 2 s refractory), what its bundle does when deployed; the event-level curves "
                     "use the evaluation's (each step's p, 4 step(s) in a row, 2 s refractory)."
                     for n in ("lda-haufe", "riemann-mdm")] + [
        f"  note: {n}: held-out subject(s) 01, 02, 03 were scored without a new-driver score calibration (a test "
        "double), so p there is the training drivers' posterior, not a probability at the rate of intention; the "
        "calibration table's mean p and ECE include those scores." for n in ("lda-haufe", "riemann-mdm")]


def test_a_stored_threshold_applied_at_another_step_is_noted(sim_dataset, recordings, tmp_path, fake_train,
                                                             capsys):
    """A far threshold is fitted on scores every 50 ms: at another --step-ms its false alarms and detections are
    those of a step it was not fitted for, which the report and the command say beside those figures."""
    from bci_brake.cli import main

    same = run(recordings, tmp_path / "a", scheme="online")
    assert "threshold_fitted_step_s" not in same.summary["settings"]
    assert "its stored threshold was fitted" not in (tmp_path / "a" / "report.html").read_text()
    try:
        main(["evaluate", str(sim_dataset), "--pipelines", "riemann-mdm", "--scheme", "online", "--step-ms", "100",
              "--out", str(tmp_path / "c"), "--n-jobs", "1", "--permutations", "20"])
    except SystemExit as exc:
        assert exc.code in (0, None)
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary["settings"]["threshold_fitted_step_s"] == {"lda-haufe": 0.05, "riemann-mdm": 0.05}
    note = ("riemann-mdm: its stored threshold was fitted on scores every 50 ms and is applied here to scores every "
            "100 ms, so its stored-threshold metrics (detections, lead, false alarms) are not what its bundle does "
            "at 50 ms; the event-level curves set their thresholds at 100 ms.")
    assert note in re.findall(r"<div class='note'>(.*?)</div>", (tmp_path / "c" / "report.html").read_text())
    assert f"  note: {note}" in capsys.readouterr().out.splitlines()


def test_the_fitted_step_a_step_note_names_is_the_step_as_cut():
    """Scores are cut every whole number of samples: at 250 Hz a threshold fitted at 50 ms was fitted on scores
    every 12 samples (48 ms), which the note names, and a scheme at 48 ms scores at that step (no note)."""
    from bci_brake.evaluation.core import _other_threshold_steps

    configs = {"lda-haufe": {"threshold": {"method": "far", "step_s": 0.05}},
               "riemann-mdm": {"threshold": {"method": "youden"}}}
    assert _other_threshold_steps(configs, SimpleNamespace(step_s=0.1), 250.0) == {"lda-haufe": 12 / 250}
    assert _other_threshold_steps(configs, SimpleNamespace(step_s=12 / 250), 250.0) == {}


def test_auc_figures_draw_every_auc_below_the_usual_floor():
    from bci_brake.evaluation.figures import auc_time_figure, subject_auc_figure

    auc = pd.DataFrame({"lda-haufe": [0.25, 0.8]}, index=["01", "02"])
    fig = subject_auc_figure(auc, pd.DataFrame({"lda-haufe": [0.7, 0.7]}, index=auc.index))
    assert fig.axes[0].get_ylim() == pytest.approx((0.2, 1.0))
    fig = subject_auc_figure(auc.clip(lower=0.6), pd.DataFrame({"lda-haufe": [0.7, 0.7]}, index=auc.index))
    assert fig.axes[0].get_ylim() == pytest.approx((0.3, 1.0))
    offsets = np.array([0.0, 0.5])
    details = {"lda-haufe": {"01": {"auc_stim": [0.5, 0.12], "auc_pedal": [0.6, 0.7]}}}
    fig = auc_time_figure(details, offsets, offsets)
    assert [ax.get_ylim()[0] for ax in fig.axes] == pytest.approx([0.0, 0.3])
    # the mean ± sd band too: two subjects at 0.4 and 0.1 draw a mean of 0.25 and a band down to 0.1
    details["lda-haufe"]["01"]["auc_stim"] = [0.5, 0.4]
    details["lda-haufe"]["02"] = {"auc_stim": [0.5, 0.1], "auc_pedal": [0.6, 0.7]}
    fig = auc_time_figure(details, offsets, offsets)
    assert [ax.get_ylim()[0] for ax in fig.axes] == pytest.approx([0.0, 0.3])


def test_subject_auc_figure_draws_each_pipelines_own_chance_over_its_bar():
    """Pipelines' chance levels differ (emg-envelope's own windows hold several times the targets): each bar gets
    its pipeline's, not the mean over the pipelines."""
    from matplotlib.collections import LineCollection

    from bci_brake.evaluation.figures import subject_auc_figure

    auc = pd.DataFrame({"lda-haufe": [0.78, 0.7], "emg-envelope": [0.54, 0.6]}, index=["01", "02"])
    chance = pd.DataFrame({"lda-haufe": [0.75, 0.62], "emg-envelope": [0.59, 0.54]}, index=auc.index)
    ax = subject_auc_figure(auc, chance).axes[0]
    segments = [seg for c in ax.collections if isinstance(c, LineCollection) for seg in c.get_segments()]
    drawn = {(round(seg[0][0], 6), round(seg[1][0], 6)): seg[0][1] for seg in segments}
    bars = {(round(b.get_x(), 6), round(b.get_x() + b.get_width(), 6)): b for b in ax.patches}
    assert drawn.keys() == bars.keys()
    for name, container in zip(auc.columns, ax.containers):
        for subject, bar in zip(auc.index, container):
            extent = (round(bar.get_x(), 6), round(bar.get_x() + bar.get_width(), 6))
            assert drawn[extent] == pytest.approx(chance.loc[subject, name])


def test_a_recentred_model_of_one_training_subject_is_recentred_to_the_held_out_one(recordings, tmp_path,
                                                                                     monkeypatch):
    import copy

    import yaml

    from bci_brake.bundle import ModelBundle
    from bci_brake.pipelines.config import load_pipeline_config

    config = copy.deepcopy(load_pipeline_config("riemann-xdawn-ts"))
    config.update(name="recentred-xdawn", recentering="unsupervised")
    (tmp_path / "recentred-xdawn.yaml").write_text(yaml.safe_dump(config))
    calls = []
    original = ModelBundle.set_reference
    monkeypatch.setattr(ModelBundle, "set_reference", lambda self, X: (calls.append(len(X)), original(self, X))[1])
    # two subjects, one out: each fold trains on one subject, whose model scores without a reference
    run(recordings[:2], tmp_path / "out", pipelines=[str(tmp_path / "recentred-xdawn.yaml")], baseline=False,
        report=False)
    assert len(calls) == 2 and all(n > 100 for n in calls)


def test_the_reference_of_a_recentred_model_is_the_calibration_span_a_live_driver_gives(synthetic_recordings):
    from bci_brake.driver_calibration import calibration_windows
    from bci_brake.evaluation.core import _prepare

    rec = synthetic_recordings[0]
    spec = bb.WindowSpec()
    data = _prepare([rec], spec, False, rec.eeg_names, [], None)
    ref = data.reference[rec.subject]
    # one window a second, every one ending inside the first CALIBRATION_S of EEG (120 here, not 121)
    assert len(ref) == int(CALIBRATION_S)
    expected = calibration_windows(rec.channel_data(rec.eeg_names, []), spec.n_times(rec.sfreq), rec.sfreq,
                                   CALIBRATION_S)
    np.testing.assert_array_equal(ref, expected.astype(np.float32))


def test_summary_table_reads_a_summary_json_without_detections():
    """summary.json writes NaN as null: a pipeline that detected nothing has no lead IQR there, shown as —."""
    from bci_brake.evaluation.cache import strict_json
    from bci_brake.evaluation.report import summary_table

    nan = float("nan")
    entry = {"n_subjects": 2, "auc_mean": 0.6, "auc_sd": 0.1, "chance_auc_95_of_mean": 0.55,
             "chance_auc_95_mean": 0.6, "balanced_accuracy_mean": 0.5, "balanced_accuracy_sd": 0.0,
             "threshold_mean": 0.5, "fit_s_per_fold": 1.0, "before_pedal_pct": 0.0, "n_emergencies": 3,
             "detected_pct": 0.0, "lead_ms_median": nan, "lead_ms_iqr_low": nan, "lead_ms_iqr_high": nan,
             "false_alarms_per_min": 0.5, "hard_negative_alarm_pct": nan, "other_alarms_per_min": 0.0,
             "n_other_alarms": 0}
    column = "median lead ms [IQR] (< 0: after the pedal)"
    for summary in ({"pipelines": {"lda-haufe": entry}}, json.loads(json.dumps(strict_json(
            {"pipelines": {"lda-haufe": entry}})))):
        assert summary_table(summary, "online")[column].tolist() == ["—"]
    detected = {**entry, "lead_ms_median": 120.0, "lead_ms_iqr_low": 80.0, "lead_ms_iqr_high": 150.0}
    assert summary_table({"pipelines": {"lda-haufe": detected}}, "online")[column].tolist() == ["120 [80, 150]"]


def test_report_tables_keep_a_threshold_below_1_apart_from_1():
    """Operating points high in the scores sit at thresholds such as 0.99999: shown as 1, they would read as a
    threshold only a score of exactly 1 reaches (as train and models show thresholds)."""
    from bci_brake.evaluation.report import operating_point_table, summary_table

    nan = float("nan")
    point = {"budget_per_min": 0.25, "threshold": 0.9999917, "false_alarms_per_min": 0.2, "n_before_pedal": 0,
             "n_emergencies": 3, "before_pedal_pct": 0.0, "n_before_emg": 0, "n_with_emg": 3, "before_emg_pct": 0.0,
             "lead_ms_median": nan, "n_other_alarms": 0}
    entry = {"n_subjects": 2, "auc_mean": 0.6, "auc_sd": 0.1, "chance_auc_95_of_mean": 0.55,
             "chance_auc_95_mean": 0.6, "balanced_accuracy_mean": 0.5, "balanced_accuracy_sd": 0.0,
             "threshold_mean": 0.99996, "fit_s_per_fold": 1.0, "event_level": {"pooled": [point]}}
    summary = {"pipelines": {"lda-haufe": entry}}
    assert operating_point_table(summary)["threshold"].tolist() == ["0.99999"]
    assert summary_table(summary, "cross")["threshold (mean)"].tolist() == ["0.99996"]
    # no operating point: summary.json writes its NaN counts as null, shown as — without a count
    entry["event_level"]["pooled"] = [{**point, "threshold": None, "n_before_pedal": None, "before_pedal_pct": None}]
    table = operating_point_table(summary)
    assert table["threshold"].tolist() == ["—"] and table["before pedal %"].tolist() == ["—"]


def test_report_shows_small_p_values_in_significant_digits():
    """12 subjects all one way round: the exact sign-flip p is 2 / 2**12, which three decimals would show as 0."""
    from bci_brake.evaluation.report import _tests_html
    from bci_brake.evaluation.stats import pairwise_comparisons

    scores = pd.DataFrame({"a": 0.7 + 0.01 * np.arange(12), "b": np.full(12, 0.6)})
    cells = re.findall(r"<td>([^<]*)</td>", _tests_html(pairwise_comparisons(scores)))
    assert cells[5] == cells[-1] == "0.000488"  # p and p_holm
    assert cells[3] == "0.155"  # other numbers as before


def test_pooled_calibration_compares_the_mean_p_of_every_scored_instant_with_the_rate_of_intention():
    """Mean p and the rate of intention are over the same instants (normal driving's mean p is mean_p_normal)."""
    from bci_brake.evaluation.results import add_calibration

    details = {"x": {"01": {"intention": np.array([0, 0, 1, 1]), "p_trace": np.array([0.1, 0.1, 0.8, 0.6])}}}
    summary = {"pipelines": {"x": {}}}
    add_calibration(summary, details)
    c = summary["pipelines"]["x"]["calibration"]
    assert c["mean_p"] == pytest.approx(0.4) and c["intention_rate"] == 0.5


def test_a_recording_without_target_windows_is_evaluated_as_train_takes_it(recordings, tmp_path, fake_train):
    """Every leg of the last subject moves 0.31 s after its stimulus, before any window could end: its recording
    gives normal driving only. train takes such a set (its windows need targets, not each recording's), so the
    evaluation does too: that subject's test windows have one class and no AUC; the others are scored."""
    import copy

    changed = copy.deepcopy(recordings)
    ev = changed[-1].events
    for onset in ev.loc[ev["trial_type"] == "lead_brake", "onset"]:
        emg = ev.index[(ev["trial_type"] == "emg_onset") & (ev["onset"] > onset)][0]
        ev.loc[emg, "onset"] = onset + 0.31
    ws = bb.extract_windows(changed, bb.WindowSpec())
    last = changed[-1].subject
    assert not ws.y[ws.subject == last].any() and ws.y.any()
    res = run(changed, tmp_path, baseline=False, report=False)
    row = res.results.set_index("subject").loc[last]
    assert row["n_test_targets"] == 0 and np.isnan(row["auc"]) and np.isnan(row["chance_auc_95"])
    assert res.results["auc"].notna().sum() == len(changed) - 1
    assert res.summary["pipelines"]["riemann-mdm"]["n_subjects"] == len(changed) - 1
    for rec in changed[:-1]:  # a set without any target window is refused still
        ev = rec.events
        for onset in ev.loc[ev["trial_type"] == "lead_brake", "onset"]:
            ev.loc[ev.index[(ev["trial_type"] == "emg_onset") & (ev["onset"] > onset)][0], "onset"] = onset + 0.31
    with pytest.raises(ValidationError, match="expected at least one target window"):
        run(changed, tmp_path, baseline=False, report=False)


def test_a_pipeline_whose_own_windows_hold_no_target_is_named(recordings, tmp_path, fake_train):
    """Offsets ending every target window after the leg moved leave that pipeline's own windows without a target:
    the refusal names the pipeline, not only the recordings."""
    import yaml

    from bci_brake.pipelines.config import load_pipeline_config

    late = tmp_path / "late-mdm.yaml"
    late.write_text(yaml.safe_dump({**load_pipeline_config("riemann-mdm"), "name": "late-mdm",
                                    "windows": {"offsets_s": [1.1, 1.15]}}))
    with pytest.raises(ValidationError, match=r"^late-mdm \(the pipeline's own windows\): recordings: expected at "
                                              "least one target window, got none"):
        run(recordings, tmp_path / "out", pipelines=["riemann-mdm", str(late)], baseline=False, report=False)


def test_cli_shows_a_dash_for_figures_without_data(sim_dataset, tmp_path, fake_train, capsys):
    """No emergency after the calibration seconds: no detection rate, before the pedal or at 1 FA/min; the
    command prints — there, as the report does, not ``nan%``."""
    import shutil

    from bci_brake.cli import main

    data = tmp_path / "bids"
    shutil.copytree(sim_dataset, data)
    for f in data.glob("sub-*/eeg/*_events.tsv"):
        ev = pd.read_csv(f, sep="\t")
        ev[~((ev["trial_type"] == "lead_brake") & (ev["onset"] > CALIBRATION_S - 10))].to_csv(f, sep="\t",
                                                                                             index=False)
    try:
        main(["evaluate", str(data), "--pipelines", "lda-haufe", "--scheme", "online", "--out", str(tmp_path / "ev"),
              "--n-jobs", "1", "--permutations", "20"])
    except SystemExit as exc:
        assert exc.code in (0, None)
    printed = capsys.readouterr().out
    assert json.loads((tmp_path / "ev" / "summary.json").read_text())["pipelines"]["lda-haufe"]["n_emergencies"] == 0
    assert "nan" not in printed
    assert "before the pedal — (an alarm in the detection window —" in printed
    assert "at ≤ 1 FA/min over thresholds: — before the pedal (chance —)" in printed


def test_a_fold_that_cannot_be_trained_is_named_in_the_error(recordings, tmp_path, monkeypatch):
    """Training says what is wrong with the windows it got, not which fold gave them: the evaluation adds the
    pipeline and the fold, so the user knows which subject to leave out."""
    import bci_brake.training

    second = sorted({r.subject for r in recordings})[1]

    def train(ws, pipeline="riemann-xdawn-ts", random_state=0, progress=True, **kw):
        if set(ws.subject.tolist()) == {second}:
            raise ValidationError("windows: expected inner folds holding both classes, got none")
        return FakeBundle(ws)

    monkeypatch.setattr(bci_brake.training, "train", train)
    with pytest.raises(ValidationError, match=rf"^riemann-mdm, fold sub-{second}_block-0: windows: expected inner "
                                              "folds holding both classes, got none$"):
        run(recordings, tmp_path, scheme="within", n_blocks=3, baseline=False, report=False)


def test_the_report_names_pipelines_tested_on_their_own_windows(recordings, tmp_path, fake_train):
    """The scheme paragraph describes the evaluation's windows; a pipeline with its own windows is tested on
    others, so the report says so beside its window AUC and the paired comparisons with it."""
    import yaml

    from bci_brake.pipelines.config import load_pipeline_config

    own = tmp_path / "pedal-mdm.yaml"
    own.write_text(yaml.safe_dump({**load_pipeline_config("riemann-mdm"), "name": "pedal-mdm",
                                   "windows": {"offsets_s": [0.3, 0.35], "labels": {"target_end": "pedal"}}}))
    run(recordings, tmp_path / "out", pipelines=["riemann-mdm", str(own)])
    notes = re.findall(r"<div class='note'>(.*?)</div>", (tmp_path / "out" / "report.html").read_text())
    mine = [n for n in notes if n.startswith("pedal-mdm: trained and tested on its own windows")]
    assert len(mine) == 1 and "scored 0.3, 0.35 s after each stimulus, targets up to the pedal press" in mine[0]
    assert not any(n.startswith(("riemann-mdm:", "lda-haufe:")) for n in notes)  # the evaluation's own windows


def test_an_own_window_note_names_the_label_settings_that_differ():
    """Before, a pipeline whose windows differed only in their labels (intention: any) got a note describing the
    scheme's own windows word for word, without the setting that made its targets others."""
    import bci_brake as bb
    from bci_brake.evaluation.report import own_window_notes

    scheme = bb.WindowSpec().to_dict()
    mine = {**scheme, "labels": {**scheme["labels"], "intention": "any", "hard_negatives": []}}
    (note,) = own_window_notes({"settings": {"window_spec": scheme, "pipeline_window_specs": {"lda-any": mine}}})
    assert note.startswith("lda-any: trained and tested on its own windows (0.4 s filter context + 0.6 s classified, "
                           "scored 0.45, 0.5, 0.55 s after each stimulus, targets up to the movement onset; "
                           "hard_negatives none (the scheme's: lead_slow, voluntary_brake); intention any (the "
                           "scheme's: emergency)), not those the scheme describes")


def test_the_command_names_pipelines_tested_on_their_own_windows(sim_dataset, tmp_path, fake_train, capsys):
    """The command's ΔAUC line compares a pipeline tested on its own windows: it says so, as the report does."""
    import html

    import yaml

    from bci_brake.cli import main
    from bci_brake.pipelines.config import load_pipeline_config

    own = tmp_path / "pedal-mdm.yaml"
    own.write_text(yaml.safe_dump({**load_pipeline_config("riemann-mdm"), "name": "pedal-mdm",
                                   "windows": {"offsets_s": [0.3, 0.35], "labels": {"target_end": "pedal"}}}))
    try:
        main(["evaluate", str(sim_dataset), "--pipelines", f"riemann-mdm,{own}", "--out", str(tmp_path / "out"),
              "--n-jobs", "1", "--permutations", "20"])
    except SystemExit as exc:
        assert exc.code in (0, None)
    printed = capsys.readouterr().out.splitlines()
    notes = re.findall(r"<div class='note'>(.*?)</div>", (tmp_path / "out" / "report.html").read_text())
    mine = [n for n in notes if n.startswith("pedal-mdm: trained and tested on its own windows")]
    assert len(mine) == 1 and f"  note: {html.unescape(mine[0])}" in printed
    assert not any(line.startswith("  note: riemann-mdm") for line in printed)


def test_the_command_says_a_paired_difference_over_folds_is_one(sim_dataset, tmp_path, fake_train, capsys):
    """Folds holding out several subjects are the paired tests' units: the ΔAUC printed is the mean over folds of
    their subjects' mean, not the difference of the subject means the AUC lines show, and it says so."""
    from bci_brake.cli import main

    try:
        main(["evaluate", str(sim_dataset), "--pipelines", "riemann-mdm", "--folds", "2", "--out", str(tmp_path),
              "--n-jobs", "1", "--permutations", "20"])
    except SystemExit as exc:
        assert exc.code in (0, None)
    (st,) = json.loads((tmp_path / "summary.json").read_text())["stats"]
    line = (f"  lda-haufe vs riemann-mdm: ΔAUC {st['mean_diff']:+.3f} (mean over 2 folds of their subjects' mean), "
            f"p = {st['p']:.3g} (sign-flip exact)")
    assert line in capsys.readouterr().out.splitlines()


def test_the_command_names_subjects_whose_calibration_found_no_evidence(sim_dataset, tmp_path, monkeypatch,
                                                                         capsys):
    """A fold whose score calibration found no evidence gives about the base rate: the command's stored-threshold
    figures include those subjects, so it names them, as the report does."""
    import bci_brake.training
    from bci_brake.cli import main

    class NoEvidence(FakeBundle):
        score_calibration = SimpleNamespace(calibration_s=CALIBRATION_S, carries_evidence=False)

    monkeypatch.setattr(bci_brake.training, "train", lambda ws, **kw: NoEvidence(ws))
    try:
        main(["evaluate", str(sim_dataset), "--pipelines", "riemann-mdm", "--scheme", "online", "--no-baseline",
              "--out", str(tmp_path), "--n-jobs", "1", "--permutations", "20"])
    except SystemExit as exc:
        assert exc.code in (0, None)
    notes = [n for n in capsys.readouterr().out.splitlines() if n.startswith("  note: ")]
    assert notes == ["  note: riemann-mdm: for held-out subject(s) 01, 02, 03 the fold's calibration found no evidence "
                     "in its training drivers' out-of-fold scores, so p is about the base rate there and alarms do "
                     "not follow the EEG."]
    assert "riemann-mdm: for held-out subject(s) 01, 02, 03 the fold" in (tmp_path / "report.html").read_text()
