"""``bci-brake label``: per-frame I_EEG / I_brake labels of a whole dataset for the driving trainer."""

from __future__ import annotations

from pathlib import Path

import typer

from . import app, warn_ignored_n_jobs


@app.command()
def label(
    data: Path = typer.Argument(..., help="BIDS root, one recording file, or a folder of BNCI2016_002 .mat files."),
    # help text is rich markup: an unescaped [@VERSION] is a tag and vanishes from --help
    model: str = typer.Option(..., "--model", help="Model bundle directory, or a server URL "
                              "http://HOST:PORT/v1/models/NAME\\[@VERSION]."),  # fmt: skip
    out: Path = typer.Option(Path("labels.parquet"), help="Output file, .parquet or .csv."),
    subjects: str = typer.Option(None, help="Subjects to label, comma-separated (default: all)."),
    exclude_subjects: str = typer.Option(None, help="Subjects to leave out, comma-separated."),
    api_key: str = typer.Option(None, envvar="BCI_BRAKE_API_KEY", help="API key of the scoring server."),
    scheduler: str = typer.Option(None, help="dask.distributed scheduler: local:N or tcp://HOST:PORT."),
    n_jobs: int = typer.Option(None, min=1, help="Local worker processes (default: one per CPU)."),
    batch_size: int = typer.Option(4096, min=1, help="Windows scored at once (or sent per request)."),
    timeout_s: float = typer.Option(60.0, help="Longest wait for each answer of a scoring server (s)."),
    tolerance_ms: float = typer.Option(5.0, help="Refuse a recording whose clock-fit residual exceeds this (ms)."),
    skip_missing_frames: bool = typer.Option(
        False, "--skip-missing-frames", help="Skip recordings without a frame log instead of failing."
    ),
    calibration_s: float = typer.Option(None, "--calibration-s", min=5.0, help="Seconds of each recording's "
                                        "unlabelled EEG the model calibrates to its driver from (default: the "
                                        "model card's, 120 s)."),  # fmt: skip
    no_calibration: bool = typer.Option(False, "--no-calibration", help="Score with the training drivers' "
                                        "statistics, without calibrating to each driver."),  # fmt: skip
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Progress bars."),
    fused_model: str = typer.Option(None, "--fused-model", help="A model reading EEG and leg EMG (e.g. "
                                    "fusion-eeg-emg; directory or URL): adds p_fused, i_fused, fused_quality, "
                                    "fused_model — earlier than p_eeg but movement too, not brain intention alone."),  # fmt: skip
) -> None:
    """Label every simulator frame with p_eeg, i_eeg (EEG) and i_brake (pedal), aligned on the EEG clock.

    --model must be EEG-only (p_eeg is brain intention); --fused-model adds the EEG+EMG detector's columns.

    An interrupted run resumes on rerun: finished recordings are kept in OUT.parts/ and not recomputed.
    """
    from ..channels import pick_indices
    from ..driver_calibration import check_calibration_seconds
    from ..io import read_dataset
    from ..labeling import check_uncalibrated, label_dataset, label_format
    from ..parallel import check_scheduler
    from ..validation import ValidationError, check_output_file, check_positive

    # option mistakes fail here, not after the whole dataset is read
    label_format(out)
    check_positive(tolerance_ms, "--tolerance-ms")
    check_positive(timeout_s, "--timeout-s")
    check_output_file(out, "--out", "labels file")
    warn_ignored_n_jobs(n_jobs, scheduler)
    check_scheduler(scheduler)  # a scheduler that does not answer, before the dataset is read
    if no_calibration and calibration_s is not None:
        raise ValidationError("--calibration-s: expected no value with --no-calibration, got "
                              f"{calibration_s:g}")
    # a wrong model or an unreachable server fails before the data are read
    models = {"--model": _open(model, api_key, timeout_s),
              "--fused-model": None if fused_model is None else _open(fused_model, api_key, timeout_s)}
    cards = {k: None if m is None else m[1] for k, m in models.items()}
    if no_calibration:
        for card in filter(None, cards.values()):
            check_uncalibrated(card, "--no-calibration")
    elif calibration_s is not None:  # too few seconds for a model's calibration: refused as it would be per recording
        check_positive(calibration_s, "--calibration-s")
        for card in filter(None, cards.values()):
            if card.driver_calibration:
                check_calibration_seconds(calibration_s, card.n_times, card.sfreq, card.driver_calibration["step_s"],
                                          card.key)
    if cards["--model"] is not None and cards["--model"].aux_ch_names:
        raise ValidationError(f"--model: expected an EEG-only model for p_eeg, got {model} which reads "
                              f"{', '.join(cards['--model'].aux_ch_names)}; pass it as --fused-model")
    if cards["--fused-model"] is not None and not cards["--fused-model"].aux_ch_names:  # else refused per recording
        raise ValidationError(f"--fused-model: expected a model reading aux channels (EMG), got {fused_model} which "
                              "reads EEG only; pass it as --model")
    recs = read_dataset(data, subjects=subjects, exclude_subjects=exclude_subjects, progress=progress)
    missing = [r.key for r in recs if r.frames is None]
    if missing and not skip_missing_frames:
        # only a BIDS dataset carries frame logs: a log put beside a recording file or a BNCI folder is not read
        bids = all("bids_root" in r.meta for r in recs if r.frames is None)
        raise ValidationError(
            f"{', '.join(missing)}: expected a simulator frame log ("
            + ("beh/*_frames.tsv" if bids else "read from a BIDS dataset's sub-XX/beh/*_frames.tsv only; a "
               "recording file or a BNCI2016_002 folder carries none")
            + "), got none" + ("; --skip-missing-frames labels the other recordings" if len(missing) < len(recs)
                               else "")
        )
    for key in missing:
        typer.echo(f"warning: {key}: no frame log, skipped", err=True)
    recs = [r for r in recs if r.frames is not None]
    if not recs:
        raise ValidationError(f"{data}: expected recordings with a frame log, got none")
    for card in filter(None, cards.values()):
        for rec in recs:  # an aux channel the model reads and a recording to label lacks: one line naming it
            pick_indices(rec.raw.ch_names, card.aux_ch_names, what=f"{rec.key} ({card.name})")
    labels = label_dataset(recs, models["--model"][0], out, api_key=api_key, scheduler=scheduler, n_jobs=n_jobs,
                           batch_size=batch_size, tolerance_ms=tolerance_ms, progress=progress,
                           calibration_s=0.0 if no_calibration else calibration_s,
                           fused_model=None if fused_model is None else models["--fused-model"][0],
                           timeout_s=timeout_s)  # fmt: skip
    ok = float((labels["quality"] == "ok").mean()) if len(labels) else 0.0
    typer.echo(f"wrote {len(labels)} frames of {len(recs)} recordings to {out} ({ok:.1%} with a valid EEG label)")
    typer.echo(_truth_summary(labels, recs, 0.0 if no_calibration else calibration_s, cards["--model"]))


def _open(model: str, api_key: str | None, timeout_s: float = 60.0):
    """The model as :func:`~bci_brake.labeling.label_dataset` takes it, and its card: a bundle directory loaded
    whole, once, as a scorer, so that its weights and filters are checked before the data are read (worker
    processes load it again from its folder), or a served model's URL and the card it is served with."""
    from ..client import BrakeClient
    from ..labeling import as_scorer, is_url, served_card
    from ..threads import usable_cores

    if not is_url(model):
        # the threads label_dataset gives a scorer it scores with in this process; workers make their own
        scorer = as_scorer(model, n_threads=usable_cores())
        return scorer, scorer.card
    with BrakeClient(model, api_key=api_key, timeout=timeout_s) as client:
        return model, served_card(client, model)


def _truth_summary(labels, recs, calibration_s, card) -> str:
    """One line on the labels against the recordings' own events (after the calibration seconds)."""
    import numpy as np

    from ..label_quality import label_quality
    from ..windows import WindowSpec

    if calibration_s is None:
        cal = card.driver_calibration
        calibration_s = cal["calibration_s"] if cal else 0.0
    definition = WindowSpec.from_dict(card.window_spec).labels  # the model's own targets (e.g. intention="any")
    rows = []
    for rec in recs:
        mine = labels[(labels["subject"] == str(rec.subject)) & (labels["session"] == str(rec.session or ""))
                      & (labels["run"] == str(rec.run or ""))]
        rows.append(label_quality(mine, rec, skip_s=calibration_s, definition=definition))
    rows = [r for r in rows if r["n_frames"]]  # recordings no longer than the calibration seconds: nothing to check
    n = sum(r["n_emergencies"] for r in rows)
    after = f"after the first {calibration_s:g} s" if calibration_s else ""  # no calibration: nothing is skipped
    if n == 0:
        return f"truth: no emergencies {after + ' ' if after else ''}to check the labels against"
    flagged = sum(r["emergencies_flagged_before_pedal"] for r in rows)
    minutes = sum(r["normal_minutes"] for r in rows)
    onsets = sum(r["false_onsets"] for r in rows)
    normal = [r for r in rows if r["normal_minutes"]]  # a recording without normal driving has no mean there
    mean_p = (np.average([r["mean_p_normal"] for r in normal], weights=[r["normal_minutes"] for r in normal])
              if normal else float("nan"))
    rate = np.average([r["intention_rate"] for r in rows], weights=[r["n_frames"] or 1e-9 for r in rows])
    return (f"against the events{f' ({after})' if after else ''}: i_eeg flags {flagged}/{n} emergencies "
            f"before the pedal, {onsets / minutes if minutes else float('nan'):.2f} false onsets per minute of "
            f"normal driving; mean p_eeg in normal driving {mean_p:.4f} (true rate of intention frames "
            f"{rate:.4f})")
