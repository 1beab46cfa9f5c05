"""``make demo`` / ``python -m bci_brake.demo``: the whole loop on the simulated cohort.

simulate → brain responses (ERPs, topomaps) → train a Riemannian and a CNN model on all subjects but one →
a cross-subject, pseudo-online report → serve the models over HTTP → label the held-out subject's simulator
frames through the server → stop it → replay the held-out driver over LSL into a live session → a summary of
what was trained, how it did on the held-out driver and
where everything is (also written to ``summary.json``). Every step is a function; :func:`run_demo` chains them
and returns where everything is. All numbers it prints describe simulated data.

Two sizes, the same steps and real models: :data:`QUICK` (the default, minutes on two cores) trains EEGNet with
its shipped epoch budget, chooses every threshold from 2 inner folds instead of 3-5, and reports on 3 subject
folds; ``--full`` (:data:`FULL`) runs the shipped pipeline configurations as they are and 4 report folds.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import socket
import subprocess
import sys
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

#: Pipelines of the demo's report beside the Haufe LDA baseline (:data:`BASELINE`, which the demo runs first).
REPORT_PIPELINES = ("riemann-xdawn-ts",)


@dataclass(frozen=True)
class DemoSize:
    """How much work the demo's models and report do (``None``: the shipped pipeline's own setting).

    Attributes
    ----------
    cnn_max_epochs, cnn_patience : int or None
        EEGNet's epoch budget and early-stopping patience.
    inner_folds : int or None
        Inner folds whose out-of-fold scores and 50 ms traces of the held-out drives calibrate each model and
        choose its threshold, in training and in every report fold; each inner fold fits the model once more.
    report_folds : int
        Subject folds (GroupKFold) of the cross-subject, pseudo-online report.
    """

    cnn_max_epochs: int | None
    cnn_patience: int | None
    inner_folds: int | None
    report_folds: int


#: ``make demo``: a threshold search and fold counts that keep the loop to minutes on two cores (EEGNet keeps its
#: shipped 20 epochs and patience 4: at 6 epochs it was at chance on the held-out driver).
QUICK = DemoSize(cnn_max_epochs=None, cnn_patience=None, inner_folds=2, report_folds=3)
#: ``--full``: the shipped configurations as they are (EEGNet: 20 epochs, patience 4; 3 inner folds for the CNN,
#: 5 for the others) and four report folds.
FULL = DemoSize(cnn_max_epochs=None, cnn_patience=None, inner_folds=None, report_folds=4)
#: The baseline every report compares with (the demo passes it reduced like the others, so none is added).
BASELINE = "lda-haufe"
#: Shortest drives of a new demo cohort (min): the pseudo-online report calibrates on each held-out driver's
#: first 120 s and needs 20 s of scored trace after them.
MIN_MINUTES = 3.0


def demo_config(pipeline: str, size: DemoSize) -> dict:
    """The shipped configuration of `pipeline` with `size`'s budget."""
    from .pipelines.config import load_pipeline_config

    config = load_pipeline_config(pipeline)
    if size.inner_folds is not None:
        config["inner_cv"]["n_splits"] = size.inner_folds
    if "training" in config:
        if size.cnn_max_epochs is not None:
            config["training"]["max_epochs"] = size.cnn_max_epochs
        if size.cnn_patience is not None:
            config["training"]["patience"] = size.cnn_patience
    return config


def check_demo(data_dir: Path, subjects: int, minutes: float, seed: int, size: DemoSize,
               out_dir: Path = Path("out/demo"), registry: Path = Path("models/registry")) -> None:
    """Refuse, before any work, a cohort the demo cannot run on (a new one: simulate's ranges, in a new or empty
    folder; new or reused: at least :data:`MIN_MINUTES` per driver, enough drivers for the report's subject folds)
    and output folders it cannot write."""
    from .sim import is_simulated_dataset
    from .sim.cohort import check_params
    from .validation import ValidationError, check_output_dir

    check_output_dir(out_dir, "out")
    check_output_dir(registry, "registry")
    if is_simulated_dataset(data_dir):  # used as it is (ensure_dataset): its own size must do
        subjects, minutes = _dataset_size(data_dir)[:2]
        where = f" (the dataset in {data_dir})"
    else:
        check_output_dir(data_dir, "data")
        if data_dir.is_dir() and any(data_dir.iterdir()):  # simulate would refuse it, naming flags the demo lacks
            raise ValidationError(f"data: expected a simulated dataset or a new folder, got {data_dir}, which holds "
                                  "other files; pass --data with a new folder")
        check_params(subjects, minutes, 200.0, seed, 50.0, 1)
        where = ""
    if minutes < MIN_MINUTES:
        raise ValidationError(f"minutes: expected at least {MIN_MINUTES:g} for the demo (its pseudo-online report "
                              f"calibrates on each held-out driver's first 120 s), got {minutes:g}{where}")
    if subjects < size.report_folds:
        raise ValidationError(f"subjects: expected at least {size.report_folds} for the demo's "
                              f"{size.report_folds} subject folds, got {subjects}{where}")


def _dataset_size(data_dir: Path) -> tuple:
    """``(subjects, minutes, seed)`` of the simulated dataset in `data_dir` (its truth file)."""
    from .validation import DataFormatError, describe_exception, is_real_number

    path = data_dir / "derivatives" / "simulation" / "truth.json"
    try:
        truth = json.loads(path.read_text(encoding="utf-8"))
        size = truth["subjects"], truth["minutes"], truth["seed"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataFormatError(f"{path}: cannot read the simulated dataset's size ({describe_exception(exc)})") from None
    if not all(map(is_real_number, size)):
        raise DataFormatError(f"{path}: expected numbers for subjects, minutes and seed, got {size}")
    return size


def ensure_dataset(data_dir: Path, subjects: int = 12, minutes: float = 10.0, seed: int = 0) -> Path:
    """Simulate the cohort into `data_dir` unless a complete simulated dataset is already there (which is used as
    it is, saying so when its subjects, minutes or seed differ from those asked for)."""
    from .sim import is_simulated_dataset, simulate

    data_dir = Path(data_dir)
    if is_simulated_dataset(data_dir):
        have = _dataset_size(data_dir)
        print(f"using the simulated dataset in {data_dir} ({have[0]} drivers × {have[1]:g} min, seed {have[2]})")
        if have != (int(subjects), float(minutes), int(seed)):
            print(f"  not the {subjects} × {minutes:g} min, seed {seed} asked for: --subjects/--minutes/--seed only "
                  "apply to a new dataset (remove this one, or pass --data with a new folder)")
    else:
        simulate(data_dir, subjects=subjects, minutes=minutes, seed=seed)
    return data_dir


def plot_erps(recordings, out_dir: Path) -> dict[str, Path]:
    """Save the grand-average ERP figure (Pz, Cz, Oz) and emergency-braking topomaps; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .atomic import atomic_path
    from .evaluation.erps import grand_average_erps
    from .plots import erp_figure, topomap_figure

    out_dir.mkdir(parents=True, exist_ok=True)
    ch_names = recordings[0].eeg_names
    erps, times = grand_average_erps(recordings, ch_names)
    n_sub = len(erps["emergency braking"])
    paths = {"erp": out_dir / "erp_pz_cz_oz.png", "topomap": out_dir / "topomap_emergency.png"}
    map_times = (0.17, 0.40, 0.60)
    grand = erps["emergency braking"].mean(axis=0) * 1e6
    cols = [int(np.argmin(np.abs(times - t))) for t in map_times]
    figures = {"erp": erp_figure(erps, times, ch_names,
                                 title=f"Simulated cohort: grand average ± SEM over {n_sub} subjects"),
               "topomap": topomap_figure(grand[:, cols], ch_names, times_s=map_times,
                                         title="Emergency braking (simulated)")}
    for key, fig in figures.items():
        with atomic_path(paths[key]) as tmp:  # a stop mid-write leaves the last complete figure, never half a PNG
            fig.savefig(tmp, dpi=120)
        plt.close(fig)
    return paths


def train_models(recordings, registry: Path, held_out: str, size: DemoSize = QUICK) -> dict:
    """Train ``demo-riemann`` (riemann-xdawn-ts) and ``demo-eegnet`` on every subject but `held_out`; save them.

    Returns
    -------
    trained : dict
        Model name → ``(bundle, path)``.
    """
    from .bundle import save_to_registry
    from .driver_calibration import Drive
    from .training import train
    from .windows import WindowSpec, extract_windows

    training = [r for r in recordings if r.subject != held_out]
    ws = extract_windows(training, WindowSpec())
    drives = [Drive.from_recording(r, ws.ch_names) for r in training]  # for the new-driver calibration
    trained = {}
    for name, pipeline in (("demo-riemann", "riemann-xdawn-ts"), ("demo-eegnet", "eegnet")):
        bundle = train(ws, pipeline=demo_config(pipeline, size), random_state=0, name=name, drives=drives)
        trained[name] = (bundle, save_to_registry(bundle, registry, name=name))
        c = bundle.card
        print(f"  {name:13s} {c.pipeline['name']:17s} inner-CV AUC {c.metrics['inner_cv_auc_mean']:.3f}, "
              f"threshold {c.threshold:.3g}, {c.training['duration_s']:.0f} s")
    return trained


def held_out_auc(bundle, recording) -> float:
    """ROC AUC of `bundle` on the training windows of `recording` (a driver it has not seen)."""
    from .evaluation.metrics import roc_auc
    from .windows import extract_windows

    ws = extract_windows([recording], bundle.window_spec)
    return float(roc_auc(np.asarray(ws.y), bundle.predict_proba(ws.X)))


def run_report(recordings, out_dir: Path, size: DemoSize = QUICK) -> dict:
    """The cross-subject, pseudo-online report of :data:`REPORT_PIPELINES` and :data:`BASELINE` at `size`.

    One ``online`` evaluation over subject folds: each fold trains on the other drivers, calibrates to the held-out
    driver on its first 120 s and scores its windows (the cross-subject window AUC, its paired comparisons and
    per-subject table, as the ``cross`` scheme reports them) and its whole drive every 50 ms (detection before the
    pedal, false alarms, calibration). A ``cross`` run on the same folds would train the same models again and
    report the same window AUCs (a driver's calibration is monotone), so the demo runs this one.

    A reduced configuration is written to ``out_dir/pipelines/<name>.yaml`` (the report names the pipeline and
    that file holds what it ran); :data:`FULL` runs the shipped files.

    Returns
    -------
    report : dict
        ``{"report": path, "summary": path of summary.json, "n_folds": folds per pipeline, "pipelines": the
        summary's per-pipeline entries}``.
    """
    import yaml

    from .evaluation import PseudoOnline, evaluate

    pipelines = [BASELINE, *REPORT_PIPELINES]
    if size != FULL:
        (out_dir / "pipelines").mkdir(parents=True, exist_ok=True)
        for i, name in enumerate(pipelines):
            pipelines[i] = str(out_dir / "pipelines" / f"{name}.yaml")
            Path(pipelines[i]).write_text(yaml.safe_dump(demo_config(name, size), sort_keys=False), encoding="utf-8")
    # the baseline is in the list, reduced as the others are: nothing to add, and no shipped copy to hold it to
    res = evaluate(recordings, pipelines=pipelines, scheme=PseudoOnline(n_folds=size.report_folds), baseline=False,
                   out=out_dir / "eval-online", command="python -m bci_brake.demo")
    return {"report": res.paths["report"], "summary": res.paths["report"].parent / "summary.json",
            "n_folds": res.summary["n_folds"], "pipelines": res.summary["pipelines"]}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(registry: Path, port: int, log: Path, timeout_s: float = 300.0) -> subprocess.Popen:
    """Run ``bci-brake serve`` on 127.0.0.1:`port` in a child process and wait until it is ready.

    The server runs without its per-request access log, and its remaining output (startup lines, warnings) goes
    to `log`, not to the terminal, so the demo's own lines stay readable. A server that exits or is not ready
    within `timeout_s` raises :class:`~bci_brake.validation.BciBrakeError` (one line, with the log's last line).
    """
    import httpx

    from .validation import BciBrakeError

    def failed(got: str) -> BciBrakeError:  # the demo prints it as one line: the log's last line says why
        lines = log.read_text(encoding="utf-8", errors="replace").strip().splitlines() if log.is_file() else []
        why = f" ({lines[-1].strip()})" if lines else ""
        return BciBrakeError(f"server: expected it ready on 127.0.0.1:{port}, got {got}{why}; see {log}")

    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "wb") as sink:  # the child keeps its own descriptor
        proc = subprocess.Popen(
            [sys.executable, "-m", "bci_brake", "serve", "--registry", str(registry), "--port", str(port),
             "--no-access-log"],
            env={**os.environ, "PYTHONUNBUFFERED": "1"}, stdout=sink, stderr=subprocess.STDOUT,
        )
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise failed(f"exit status {proc.returncode}")
            try:
                if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1.0).status_code == 200:
                    return proc
            except httpx.TransportError:
                pass
            time.sleep(0.25)
        raise failed(f"no ready answer after {timeout_s:g} s")
    except BaseException:  # Ctrl-C or SIGTERM while waiting included: no server left behind
        stop_server(proc)
        raise


def stop_server(proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Stop the server child: SIGTERM, then SIGKILL if it has not exited after `timeout_s` (a server still
    starting up does not handle SIGTERM until its startup is done)."""
    proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def label_over_http(recording, url: str, out: Path):
    """Label every frame of `recording` through the scoring server at `url`; write Parquet atomically.

    Returns
    -------
    labels : DataFrame
        The frame labels (schema of :func:`~bci_brake.labeling.label_frames`).
    """
    from .labeling import label_frames, write_labels

    labels = label_frames(recording, url, progress=True)
    write_labels(labels, out)
    return labels


def label_summary(labels, recording) -> dict:
    """What the frame labels say about the driver's emergencies.

    Returns
    -------
    summary : dict
        ``n_frames``; ``ok_pct`` (frames of artifact-free EEG, %); ``n_emergencies`` (lead vehicle braking
        followed by a press, with an ok frame from the stimulus up to the press and both within the ok frames' span:
        :func:`~bci_brake.label_quality.flagged_emergencies`); ``n_flagged_before_pedal``
        (those with ``i_eeg = 1`` on such a frame: the rule of :func:`~bci_brake.label_quality.label_quality`);
        ``normal_on_pct`` (% of ok frames at least 3 s from every stimulus and press with ``i_eeg = 1``).
    """
    from .events import trials
    from .label_quality import flagged_emergencies

    t = labels["t_eeg"].to_numpy(float)
    on = labels["i_eeg"].to_numpy() == 1
    ok = labels["quality"].eq("ok").to_numpy()
    tr = trials(recording.events)
    order = np.flatnonzero(ok)[np.argsort(t[ok], kind="stable")]
    n_targets, flagged = flagged_emergencies(tr, t[order], on[order])
    marks = np.sort(np.r_[tr["stim_s"].dropna().to_numpy(), tr["pedal_s"].dropna().to_numpy()])
    if marks.size:
        pos = np.clip(np.searchsorted(marks, t), 1, marks.size) - 1
        near = np.minimum(np.abs(t - marks[pos]), np.abs(t - marks[np.minimum(pos + 1, marks.size - 1)])) < 3.0
    else:
        near = np.zeros(t.size, bool)
    normal = ok & ~near
    return {"n_frames": int(len(labels)), "ok_pct": float(100.0 * ok.mean()), "n_emergencies": n_targets,
            "n_flagged_before_pedal": flagged,
            "normal_on_pct": float(100.0 * on[normal].mean()) if normal.any() else float("nan")}


def format_summary(summary: dict) -> str:
    """The closing lines of the demo: what was trained, how it did on the held-out driver, where things are."""
    from .evaluation.report import shown_number

    h = summary["held_out"]
    lines = [f"Summary (all numbers from simulated data; {summary['size']} run, {summary['duration_s']:.0f} s)",
             f"  trained on {summary['n_train_subjects']} simulated drivers, tested on sub-{h['subject']}, "
             "a driver none of the models saw:"]
    for name, m in summary["models"].items():
        lines.append(f"    {name:13s} ({m['pipeline']}) held-out AUC {m['held_out_auc']:.3f}"
                     f"  (inner-CV {m['inner_cv_auc']:.3f}; 0.5 = chance, 1 = perfect)")
    lab = h["labels"]
    lines.append(f"    through the server, {h['model']} flagged brake intention before the pedal in "
                 f"{lab['n_flagged_before_pedal']} of {lab['n_emergencies']} emergencies and on "
                 f"{lab['normal_on_pct']:.1f} % of normal-driving frames")
    r = summary["report"]
    lines.append(f"  cross-subject, pseudo-online report ({r['n_folds']} subject folds; each driver scored by a "
                 "model trained on the others):")
    for name, e in r["pipelines"].items():
        lines.append(f"    {name:17s} window AUC {e['auc_mean']:.3f}, {e['before_pedal_pct']:.0f} % of emergencies "
                     f"detected before the pedal ({e['detected_pct']:.0f} % with an alarm ≤ 1.2 s after the "
                     f"stimulus, median lead {shown_number(e['lead_ms_median'], '{:.0f} ms')}), "
                     f"{e['false_alarms_per_min']:.2f} false alarms/min")
    lines.append(f"    {r['report']}")
    live = summary["live"]
    lines.append(f"  live over LSL: {live['n_scored']} scores, {live['n_skipped']} steps skipped, "
                 f"{live['n_lost_samples']} samples lost; added latency p50 {live['added_ms_p50']:.1f} ms, "
                 f"p99 {live['added_ms_p99']:.1f} ms ({live['scores']})")
    registry = Path(next(iter(summary["models"].values()))["path"]).parent.parent  # REGISTRY/<name>/<version>
    lines += [f"  frame labels: {h['labels_path']}",
              f"  models: {', '.join(str(m['path']) for m in summary['models'].values())}",
              f"  figures: {summary['figures']['erp']}, {summary['figures']['topomap']}",
              f"  this summary: {summary['path']}; serve the models with {serve_command(registry)}"]
    return "\n".join(lines)


def serve_command(registry) -> str:
    """The command that serves `registry`.

    Parameters
    ----------
    registry : path-like
        The demo's ``--registry`` folder.

    Returns
    -------
    command : str
        ``make serve`` for models/registry (the Makefile's default) in a folder with a Makefile (the project's
        root, where ``make demo`` runs); else the ``bci-brake serve --registry`` line for that folder.
    """
    registry = Path(registry)
    # `python -m bci_brake.demo` run elsewhere wrote ./models/registry, which `make serve` would not find
    if registry == Path("models/registry") and Path("Makefile").is_file():
        return "`make serve`"
    return f"`bci-brake serve --registry {shlex.quote(str(registry))}`"


def run_live(recording, model_path: Path, out_dir: Path, eeg_s: float = 60.0, speed: float = 8.0) -> dict:
    """Replay the first `eeg_s` seconds of `recording` over LSL (loopback only) at `speed` × real time into a live
    session of the model, as ``bci-brake replay`` and ``bci-brake live`` would in two shells.

    Returns
    -------
    summary : dict
        The session's summary (:meth:`bci_brake.live.LiveSession.summary`: counts and latency quantiles); its
        scores and ledger are in ``out_dir/live-scores.parquet``.
    """
    import threading

    from .live import LiveSession, Replayer, use_loopback

    use_loopback()
    prefix = f"bci-brake-demo-{os.getpid()}"  # not the default names, so a replay in another shell is untouched
    stop = threading.Event()
    player = sender = None
    try:
        player = Replayer(recording, name_prefix=prefix, speed=speed)
        session = LiveSession(model_path, f"{prefix}-eeg", f"{prefix}-markers", f"{prefix}-frames",
                              calibration_s=0, out=out_dir / "live-scores.parquet",
                              outlet_name=f"{prefix}-intention", log=lambda message: None)  # fmt: skip
        session.open()
        sender = threading.Thread(target=player.run, kwargs={"stop": stop}, daemon=True)
        player.start()
        sender.start()
        # a recording shorter than eeg_s ends the replay first: stop once the stream has been silent a while
        summary = session.run(max_eeg_s=min(eeg_s, player.duration_s), idle_timeout_s=5.0)
    finally:
        stop.set()
        if sender is not None:
            sender.join(10)
        if player is not None:
            player.close()
    return summary


def run_demo(out_dir: Path = Path("out/demo"), data_dir: Path = Path("data/sim"),
             registry: Path = Path("models/registry"), subjects: int = 12, minutes: float = 10.0, seed: int = 0,
             size: DemoSize = QUICK) -> dict[str, Path]:
    """Run the whole loop at `size`; print the summary; return the paths of what it wrote."""
    from .atomic import atomic_write_text
    from .evaluation.cache import strict_json
    from .io import read_dataset

    t0 = time.perf_counter()

    def step(k: int, what: str) -> None:  # progress, with the time spent so far
        print(f"{k}/7 [{time.perf_counter() - t0:4.0f} s] {what}", flush=True)

    out_dir = Path(out_dir)
    check_demo(Path(data_dir), subjects, minutes, seed, size, out_dir, Path(registry))
    step(1, "simulated cohort")
    recordings = read_dataset(ensure_dataset(Path(data_dir), subjects=subjects, minutes=minutes, seed=seed))
    held_out = recordings[-1].subject
    rec = next(r for r in recordings if r.subject == held_out)
    step(2, "brain responses")
    paths = plot_erps(recordings, out_dir)
    step(3, f"training on {len(recordings) - 1} subjects (sub-{held_out} held out)")
    trained = train_models(recordings, Path(registry), held_out, size=size)
    step(4, f"cross-subject, pseudo-online report ({size.report_folds} subject folds)")
    report = run_report(recordings, out_dir, size=size)
    port = _free_port()
    log = out_dir / "server.log"
    step(5, f"serving {registry} on http://127.0.0.1:{port} (server log: {log})")
    server = start_server(Path(registry), port, log)
    try:
        step(6, f"labelling sub-{held_out}'s frames over HTTP")
        url = f"http://127.0.0.1:{port}/v1/models/demo-riemann"
        labels_path = out_dir / f"labels-sub-{held_out}.parquet"
        labels = label_over_http(rec, url, labels_path)
    finally:
        stop_server(server)
    step(7, f"a live session over LSL: sub-{held_out}'s first 60 s replayed at 8x into demo-riemann")
    live = run_live(rec, trained["demo-riemann"][1], out_dir)
    summary = {
        "simulated": True,
        "size": "full" if size == FULL else "quick",
        "demo_size": asdict(size),
        "n_train_subjects": len(recordings) - 1,
        "models": {name: {"pipeline": b.card.pipeline["name"], "path": str(path),
                          "inner_cv_auc": b.card.metrics["inner_cv_auc_mean"],
                          "held_out_auc": held_out_auc(b, rec),
                          "training_s": b.card.training["duration_s"]}
                   for name, (b, path) in trained.items()},
        "held_out": {"subject": held_out, "model": labels["model"].iloc[0], "labels_path": str(labels_path),
                     "labels": label_summary(labels, rec)},
        "report": {"report": str(report["report"]), "summary": str(report["summary"]), "n_folds": report["n_folds"],
                   "pipelines": {n: {k: e[k] for k in ("auc_mean", "auc_sd", "before_pedal_pct", "detected_pct",
                                                       "lead_ms_median", "false_alarms_per_min") if k in e}
                                 for n, e in report["pipelines"].items()}},
        "live": {"scores": str(out_dir / "live-scores.parquet"),
                 **{k: live[k] for k in ("n_scored", "n_skipped", "n_lost_samples", "added_ms_p50", "added_ms_p99")}},
        "figures": {k: str(paths[k]) for k in ("erp", "topomap")},
        "path": str(out_dir / "summary.json"),
        "duration_s": time.perf_counter() - t0,
    }
    atomic_write_text(out_dir / "summary.json", json.dumps(strict_json(summary), indent=2, allow_nan=False) + "\n")
    print(format_summary(summary))
    paths.update({"demo-riemann": trained["demo-riemann"][1], "demo-eegnet": trained["demo-eegnet"][1],
                  "report": report["report"],
                  "labels": labels_path, "server-log": log, "live-scores": out_dir / "live-scores.parquet",
                  "summary": out_dir / "summary.json"})
    return paths


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/sim"), help="simulated BIDS dataset")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="figures, report, labels, summary")
    parser.add_argument("--registry", type=Path, default=Path("models/registry"), help="where models are saved")
    parser.add_argument("--subjects", type=int, default=12)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=0, help="seed of a new simulated dataset")
    parser.add_argument("--full", action="store_true",
                        help="the shipped pipeline configurations as they are (inner folds: 3 for EEGNet, 5 for "
                             "the others, where the default run uses 2) and 4 report folds (default 3)")
    args = parser.parse_args(argv)
    # joblib's process pool replaces a worker whose memory grew (the fold data it holds) and warns about it; the
    # folds still run, and the warning would be the only traceback-like text of a newcomer's terminal
    warnings.filterwarnings("ignore", message="A worker stopped while some jobs were given", category=UserWarning)
    from .parallel import Terminated, sigterm_unwinds
    from .validation import BciBrakeError

    # SIGTERM (a supervisor, `timeout`) unwinds like Ctrl-C, so the server child is stopped on the way out
    with sigterm_unwinds():
        try:
            run_demo(args.out, args.data, args.registry, subjects=args.subjects, minutes=args.minutes,
                     seed=args.seed, size=FULL if args.full else QUICK)
        except BciBrakeError as exc:  # a user mistake: one line, as the CLI prints it
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(2)
        except KeyboardInterrupt:  # Ctrl-C: one line and the shell's status, as the CLI ends (no traceback)
            print("interrupted", file=sys.stderr)
            sys.exit(130)
        except Terminated:  # SIGTERM: one line as well, as the CLI says it, and the status 143 it carries
            print("terminated", file=sys.stderr)
            raise


if __name__ == "__main__":
    main()
