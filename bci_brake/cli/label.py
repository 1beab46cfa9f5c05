"""``bci-brake label``: per-frame I_EEG / I_brake labels of a whole dataset for the driving trainer."""

from __future__ import annotations

from pathlib import Path

import typer

from . import app


@app.command()
def label(
    data: Path = typer.Argument(..., help="BIDS root, one recording file, or a folder of BNCI2016_002 .mat files."),
    model: str = typer.Option(..., "--model", help="Model bundle directory, or a server URL "
                              "http://HOST:PORT/v1/models/NAME[@VERSION]."),  # fmt: skip
    out: Path = typer.Option(Path("labels.parquet"), help="Output file, .parquet or .csv."),
    subjects: str = typer.Option(None, help="Subjects to label, comma-separated (default: all)."),
    exclude_subjects: str = typer.Option(None, help="Subjects to leave out, comma-separated."),
    api_key: str = typer.Option(None, envvar="BCI_BRAKE_API_KEY", help="API key of the scoring server."),
    scheduler: str = typer.Option(None, help="dask.distributed scheduler: local:N or tcp://HOST:PORT."),
    n_jobs: int = typer.Option(None, min=1, help="Local worker processes (default: one per CPU)."),
    batch_size: int = typer.Option(4096, min=1, help="Windows scored at once (or sent per request)."),
    tolerance_ms: float = typer.Option(5.0, help="Refuse a recording whose clock-fit residual exceeds this (ms)."),
    skip_missing_frames: bool = typer.Option(
        False, "--skip-missing-frames", help="Skip recordings without a frame log instead of failing."
    ),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Progress bars."),
) -> None:
    """Label every simulator frame with p_eeg, i_eeg (EEG) and i_brake (pedal), aligned on the EEG clock.

    An interrupted run resumes on rerun: finished recordings are kept in OUT.parts/ and not recomputed.
    """
    from ..bundle import read_card
    from ..io import read_dataset
    from ..labeling import is_url, label_dataset, label_format
    from ..validation import ValidationError

    label_format(out)
    if not is_url(model):
        read_card(model)  # a wrong --model fails before the dataset is read
    recs = read_dataset(data, subjects=subjects, exclude_subjects=exclude_subjects, progress=progress)
    missing = [r.key for r in recs if r.frames is None]
    if missing and not skip_missing_frames:
        raise ValidationError(
            f"{', '.join(missing)}: expected a simulator frame log (beh/*_frames.tsv), got none; "
            "--skip-missing-frames labels the other recordings"
        )
    for key in missing:
        typer.echo(f"warning: {key}: no frame log, skipped", err=True)
    recs = [r for r in recs if r.frames is not None]
    if not recs:
        raise ValidationError(f"{data}: expected recordings with a frame log, got none")
    labels = label_dataset(recs, model, out, api_key=api_key, scheduler=scheduler, n_jobs=n_jobs,
                           batch_size=batch_size, tolerance_ms=tolerance_ms, progress=progress)  # fmt: skip
    ok = float((labels["quality"] == "ok").mean()) if len(labels) else 0.0
    typer.echo(f"wrote {len(labels)} frames of {len(recs)} recordings to {out} ({ok:.1%} with a valid EEG label)")
