"""``make demo`` / ``python -m bci_brake.demo``: the whole loop on the simulated cohort.

simulate → brain responses (ERPs, topomaps) → train a Riemannian and a CNN model on all subjects but one →
cross-subject and pseudo-online reports → serve the models over HTTP → label the held-out subject's simulator
frames through the server → stop it. Every step is a function; :func:`run_demo` chains them and returns where
everything is. All numbers it prints describe simulated data.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

#: Pipelines of the demo's reports (the Haufe LDA baseline is added by the evaluation itself).
REPORT_PIPELINES = ("riemann-xdawn-ts",)
#: Subject folds of the demo's reports: GroupKFold keeps the loop within minutes on two cores.
REPORT_FOLDS = 4


def ensure_dataset(data_dir: Path, subjects: int = 12, minutes: float = 10.0, seed: int = 0) -> Path:
    """Simulate the cohort into `data_dir` unless a complete simulated dataset is already there."""
    from .sim import is_simulated_dataset, simulate

    data_dir = Path(data_dir)
    if is_simulated_dataset(data_dir):
        print(f"using the simulated dataset in {data_dir}")
    else:
        simulate(data_dir, subjects=subjects, minutes=minutes, seed=seed)
    return data_dir


def plot_erps(recordings, out_dir: Path) -> dict[str, Path]:
    """Save the grand-average ERP figure (Pz, Cz, Oz) and emergency-braking topomaps; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    from .evaluation.erps import grand_average_erps
    from .plots import erp_figure, topomap_figure

    out_dir.mkdir(parents=True, exist_ok=True)
    ch_names = recordings[0].eeg_names
    erps, times = grand_average_erps(recordings, ch_names)
    n_sub = len(erps["emergency braking"])
    paths = {"erp": out_dir / "erp_pz_cz_oz.png", "topomap": out_dir / "topomap_emergency.png"}
    erp_figure(erps, times, ch_names, title=f"Simulated cohort: grand average ± SEM over {n_sub} subjects").savefig(
        paths["erp"], dpi=120
    )
    map_times = (0.17, 0.40, 0.60)
    grand = erps["emergency braking"].mean(axis=0) * 1e6
    cols = [int(np.argmin(np.abs(times - t))) for t in map_times]
    topomap_figure(grand[:, cols], ch_names, times_s=map_times, title="Emergency braking (simulated)").savefig(
        paths["topomap"], dpi=120
    )
    return paths


def train_models(recordings, registry: Path, held_out: str, cnn_epochs: int | None = None) -> dict[str, Path]:
    """Train ``demo-riemann`` (riemann-xdawn-ts) and ``demo-eegnet`` on every subject but `held_out`."""
    from .bundle import save_to_registry
    from .pipelines.registry import load_pipeline_config
    from .training import format_summary, train
    from .windows import WindowSpec, extract_windows

    ws = extract_windows([r for r in recordings if r.subject != held_out], WindowSpec())
    cnn = load_pipeline_config("eegnet")
    if cnn_epochs:
        cnn["training"]["max_epochs"] = cnn_epochs
    paths = {}
    for name, pipeline in (("demo-riemann", "riemann-xdawn-ts"), ("demo-eegnet", cnn)):
        bundle = train(ws, pipeline=pipeline, random_state=0, name=name)
        paths[name] = save_to_registry(bundle, registry, name=name)
        print(format_summary(bundle, where=paths[name]))
    return paths


def run_reports(recordings, out_dir: Path) -> dict[str, Path]:
    """Cross-subject and pseudo-online reports of :data:`REPORT_PIPELINES` (+ the Haufe baseline)."""
    from .evaluation import evaluate

    paths = {}
    for scheme in ("cross", "online"):
        res = evaluate(recordings, pipelines=REPORT_PIPELINES, scheme=scheme, out=out_dir / f"eval-{scheme}",
                       n_folds=REPORT_FOLDS, command=f"python -m bci_brake.demo (scheme {scheme})")
        paths[f"report-{scheme}"] = res.paths["report"]
        for name, s in res.summary["pipelines"].items():
            line = f"  {scheme:6s} {name:18s} AUC {s['auc_mean']:.3f} ± {s['auc_sd']:.3f}"
            if scheme == "online":
                line += (f", {s['detected_pct']:.0f} % detected, median lead {s['lead_ms_median']:.0f} ms before the "
                         f"pedal, {s['false_alarms_per_min']:.2f} false alarms/min")
            print(line + "  (simulated)")
    return paths


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(registry: Path, port: int, timeout_s: float = 120.0) -> subprocess.Popen:
    """Run ``bci-brake serve`` on 127.0.0.1:`port` in a child process and wait until it is ready."""
    import httpx

    proc = subprocess.Popen(
        [sys.executable, "-m", "bci_brake", "serve", "--registry", str(registry), "--port", str(port)],
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the server exited with status {proc.returncode}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1.0).status_code == 200:
                return proc
        except httpx.TransportError:
            pass
        time.sleep(0.25)
    proc.terminate()
    raise RuntimeError(f"the server was not ready after {timeout_s:g} s")


def label_over_http(recording, url: str, out: Path) -> Path:
    """Label every frame of `recording` through the scoring server at `url`; write Parquet atomically."""
    from .labeling import label_frames, write_labels

    labels = label_frames(recording, url, progress=True)
    write_labels(labels, out)
    ok = labels["quality"].eq("ok")
    print(f"  {len(labels)} frames labelled, {ok.mean():.1%} ok; I_EEG on {labels['i_eeg'][ok].mean():.1%} of ok "
          f"frames, I_brake on {labels['i_brake'].mean():.1%} of frames")
    return out


def run_demo(out_dir: Path = Path("out/demo"), data_dir: Path = Path("data/sim"),
             registry: Path = Path("models/registry"), subjects: int = 12, minutes: float = 10.0, seed: int = 0,
             cnn_epochs: int | None = None) -> dict[str, Path]:
    """Run the whole loop; return the paths of what it wrote."""
    from .io import read_dataset

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    print("1/6 simulated cohort")
    recordings = read_dataset(ensure_dataset(Path(data_dir), subjects=subjects, minutes=minutes, seed=seed))
    held_out = recordings[-1].subject
    print("2/6 brain responses")
    paths = plot_erps(recordings, out_dir)
    print(f"3/6 training on {len(recordings) - 1} subjects (sub-{held_out} held out)")
    paths.update(train_models(recordings, Path(registry), held_out, cnn_epochs=cnn_epochs))
    print("4/6 cross-subject and pseudo-online reports")
    paths.update(run_reports(recordings, out_dir))
    port = _free_port()
    print(f"5/6 serving {registry} on http://127.0.0.1:{port}")
    server = start_server(Path(registry), port)
    try:
        print(f"6/6 labelling sub-{held_out}'s frames over HTTP")
        rec = next(r for r in recordings if r.subject == held_out)
        url = f"http://127.0.0.1:{port}/v1/models/demo-riemann"
        paths["labels"] = label_over_http(rec, url, out_dir / f"labels-sub-{held_out}.parquet")
    finally:
        server.terminate()
        server.wait(timeout=30)
    print(f"done in {time.perf_counter() - t0:.0f} s; all numbers above are from simulated data")
    return paths


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/sim"), help="simulated BIDS dataset")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="figures, reports and labels")
    parser.add_argument("--registry", type=Path, default=Path("models/registry"), help="where models are saved")
    parser.add_argument("--subjects", type=int, default=12)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--cnn-epochs", type=int, default=None, help="override the CNN's maximum epochs")
    args = parser.parse_args(argv)
    paths = run_demo(args.out, args.data, args.registry, subjects=args.subjects, minutes=args.minutes,
                     cnn_epochs=args.cnn_epochs)
    for name, path in paths.items():
        print(f"{name}: {path}")
    print("serve these models with `make serve`")


if __name__ == "__main__":
    main()
