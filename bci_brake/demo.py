"""``make demo`` / ``python -m bci_brake.demo``: simulate the default cohort and plot its braking ERPs.

Each step is a function so that later steps (training, serving) can be appended to :func:`run_demo`.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

from .channels import EEG_60

CONDITIONS = ("lead_brake", "lead_slow", "normal driving")
#: Epoch limits around each event (s) and the baseline interval.
TMIN_S, TMAX_S = -0.2, 0.8
#: Normal-driving epochs: every 2 s, at least 3 s from any event.
NORMAL_STEP_S, NORMAL_MARGIN_S = 2.0, 3.0


def ensure_dataset(data_dir: Path, subjects: int = 12, minutes: float = 10.0, seed: int = 0) -> Path:
    """Simulate the cohort into `data_dir` unless a complete simulated dataset is already there."""
    from .sim import is_simulated_dataset, simulate

    data_dir = Path(data_dir)
    if is_simulated_dataset(data_dir):
        print(f"using the simulated dataset in {data_dir}")
    else:
        simulate(data_dir, subjects=subjects, minutes=minutes, seed=seed)
    return data_dir


def subject_erps(vhdr: Path) -> tuple[dict[str, np.ndarray], np.ndarray, object]:
    """Average epochs of one recording per condition (0.5–15 Hz zero-phase, bad channels interpolated).

    Returns
    -------
    averages : dict of str to ndarray, shape (60, n_times)
        Volts, per condition of :data:`CONDITIONS`.
    times_s : ndarray, shape (n_times,)
    info : mne.Info
        Info of the 60 EEG channels (with positions).
    """
    import mne
    import mne_bids

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # aux channels have no positions; that is expected
        raw = mne_bids.read_raw_bids(mne_bids.get_bids_path_from_fname(vhdr), verbose="error")
    raw.load_data(verbose="error").pick(list(EEG_60))
    raw.interpolate_bads(reset_bads=True, verbose="error")
    raw.filter(0.5, 15.0, verbose="error")
    onsets = {c: raw.annotations.onset[raw.annotations.description == c] for c in CONDITIONS[:2]}
    onsets["normal driving"] = normal_driving_onsets(raw.annotations.onset, raw.times[-1])
    sfreq = raw.info["sfreq"]
    events = np.concatenate([
        np.column_stack([np.round(t * sfreq), np.zeros(len(t)), np.full(len(t), k + 1)])
        for k, t in enumerate(onsets[c] for c in CONDITIONS)
    ]).astype(int)  # fmt: skip
    present = {c: k + 1 for k, c in enumerate(CONDITIONS) if len(onsets[c])}
    epochs = mne.Epochs(raw, events[np.argsort(events[:, 0])], present, tmin=TMIN_S, tmax=TMAX_S,
                        baseline=(TMIN_S, 0.0), preload=True, verbose="error")  # fmt: skip
    averages = {c: epochs[c].get_data().mean(axis=0) for c in present if len(epochs[c])}
    return averages, epochs.times, raw.info


def normal_driving_onsets(event_onsets_s: np.ndarray, duration_s: float) -> np.ndarray:
    """Onsets (s) of normal-driving epochs: a grid every :data:`NORMAL_STEP_S`, epochs ≥3 s from any event."""
    grid = np.arange(NORMAL_MARGIN_S, duration_s - TMAX_S - NORMAL_MARGIN_S, NORMAL_STEP_S)
    ev = np.asarray(event_onsets_s)
    if ev.size == 0:
        return grid
    keep = [(np.abs(ev - t) >= NORMAL_MARGIN_S).all() and (np.abs(ev - t - TMAX_S) >= NORMAL_MARGIN_S).all()
            for t in grid]  # fmt: skip
    return grid[np.asarray(keep, dtype=bool)]


def cohort_erps(root: Path) -> tuple[dict[str, np.ndarray], np.ndarray, object]:
    """Per-subject averages of every recording under `root`.

    Returns
    -------
    data_by_condition : dict of str to ndarray, shape (n_subjects, 60, n_times)
        Volts.
    times_s : ndarray, shape (n_times,)
    info : mne.Info
    """
    from tqdm.auto import tqdm

    per_condition: dict[str, list[np.ndarray]] = {c: [] for c in CONDITIONS}
    times = info = None
    for vhdr in tqdm(sorted(Path(root).glob("sub-*/eeg/*_eeg.vhdr")), desc="averaging", unit="subject"):
        averages, times, info = subject_erps(vhdr)
        for c, avg in averages.items():
            per_condition[c].append(avg)
    return {c: np.stack(v) for c, v in per_condition.items() if v}, times, info


def plot_erps(data: dict[str, np.ndarray], times_s: np.ndarray, info, out_dir: Path) -> dict[str, Path]:
    """Save the grand-average ERP figure and the lead_brake topomaps; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    from .plots import erp_figure, topomap_figure

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n_sub = len(next(iter(data.values())))
    fig = erp_figure(data, times_s, info.ch_names,
                     title=f"Simulated cohort: grand average ± SEM over {n_sub} subjects")  # fmt: skip
    paths = {"erp": out_dir / "erp_pz_cz_oz.png"}
    fig.savefig(paths["erp"], dpi=120)
    map_times = (0.17, 0.40, 0.60)
    grand = data["lead_brake"].mean(axis=0) * 1e6
    cols = [int(np.argmin(np.abs(times_s - t))) for t in map_times]
    fig = topomap_figure(grand[:, cols], info, times_s=map_times, title="lead_brake grand average")
    paths["topomap"] = out_dir / "topomap_lead_brake.png"
    fig.savefig(paths["topomap"], dpi=120)
    return paths


def run_demo(out_dir: Path = Path("out/demo"), data_dir: Path = Path("data/sim"), subjects: int = 12,
             minutes: float = 10.0, seed: int = 0) -> dict[str, Path]:
    """Simulate (or reuse) the cohort in `data_dir`, plot its ERPs into `out_dir`; return the figure paths."""
    root = ensure_dataset(Path(data_dir), subjects=subjects, minutes=minutes, seed=seed)
    data, times, info = cohort_erps(root)
    return plot_erps(data, times, info, Path(out_dir))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/sim"), help="simulated BIDS dataset")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="where the figures go")
    args = parser.parse_args(argv)
    paths = run_demo(args.out, args.data)
    for name, path in paths.items():
        print(f"{name}: {path}")


if __name__ == "__main__":
    main()
