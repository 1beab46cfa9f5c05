"""``bci-brake simulate``: write a simulated emergency-braking cohort as a BIDS dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from . import app


@app.command()
def simulate(
    out: Annotated[Path, typer.Argument(help="Dataset root to create (BIDS).")],
    subjects: Annotated[int, typer.Option(help="Number of subjects (1-99).")] = 12,
    minutes: Annotated[float, typer.Option(help="Recording length per subject in minutes (1-120; align and "
                                                "label need three emergencies, which 3 minutes or more hold).")
                       ] = 10.0,
    sfreq: Annotated[float, typer.Option(help="EEG sampling rate in Hz (100-1000).")] = 200.0,
    seed: Annotated[int, typer.Option(help="Random seed; the same seed gives byte-identical files.")] = 0,
    line_freq: Annotated[float, typer.Option(help="Mains frequency in Hz (50 or 60).")] = 50.0,
    n_jobs: Annotated[int, typer.Option(help="Subjects simulated in parallel (-1: all cores).")] = 2,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing simulated dataset at OUT.")] = False,
) -> None:
    """Simulate EEG, EOG, EMG, pedals and simulator frames of an emergency-braking cohort."""
    from ..sim import simulate as run
    from ..validation import BciBrakeError
    from . import as_option_error

    try:  # the simulator's checks name its parameters, which are these options
        paths = run(out, subjects=subjects, minutes=minutes, sfreq=sfreq, seed=seed, line_freq=line_freq,
                    n_jobs=n_jobs, progress=True, overwrite=overwrite)  # fmt: skip
    except BciBrakeError as exc:
        raise as_option_error(exc, ("subjects", "minutes", "sfreq", "seed", "line_freq", "n_jobs")) from None
    typer.echo(f"simulated dataset ({len(paths)} subjects, {minutes:g} min each) written to {out}")
