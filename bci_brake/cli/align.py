"""``bci-brake align``: fit the simulator → EEG clock model of one recording."""

from __future__ import annotations

from pathlib import Path

import typer

from . import app


@app.command()
def align(
    eeg_file: Path = typer.Argument(..., help="EEG recording (any format bci-brake reads, e.g. a BIDS .vhdr)."),
    frames_file: Path = typer.Argument(..., help="Simulator frame log (.tsv, .csv or .parquet)."),
    json_out: bool = typer.Option(False, "--json", help="Print the fit as one JSON object."),
    tolerance_ms: float = typer.Option(5.0, help="Refuse a fit whose RMS residual exceeds this (ms)."),
    no_pedal: bool = typer.Option(
        False, "--no-pedal", help="Use the triggers only, not the pedal recorded on both sides."
    ),
) -> None:
    """Fit t_eeg = t_sim·(1 + drift_ppm·1e-6) + offset_s from shared triggers (and the pedal).

    Exits with status 2 and one line when the clocks cannot be aligned within the tolerance.
    """
    import json

    from ..alignment import align as fit_clock
    from ..io import read_frames, read_recording
    from ..validation import check_positive

    check_positive(tolerance_ms, "--tolerance-ms")  # before the recording is read, as `label` does
    rec = read_recording(eeg_file)
    fit = fit_clock(rec, read_frames(frames_file), tolerance_ms=tolerance_ms, use_pedal=not no_pedal)
    if json_out:
        typer.echo(json.dumps({"recording": rec.key, **fit.to_dict()}, allow_nan=False))
        return
    typer.echo(f"{rec.key}: t_eeg = t_sim * (1 {fit.drift_ppm:+.3f} ppm) {fit.offset_s:+.6f} s  [{fit.method}]")
    typer.echo(f"  residual {fit.residual_ms:.3f} ms RMS, {fit.max_residual_ms:.3f} ms max")
    typer.echo(
        f"  triggers: {fit.n_matched if fit.method != 'pedal-xcorr' else 0} matched of {fit.n_frame_triggers} "
        f"frames / {fit.n_eeg_events} EEG markers; pedal presses: {fit.n_pedal_segments}; outliers: {fit.outliers}"
    )
    if fit.pedal_lag_ms:
        typer.echo(f"  pedal lag relative to the triggers: {fit.pedal_lag_ms:.2f} ms")
    if fit.frame_jitter_ms == fit.frame_jitter_ms:  # NaN when the frame pacing is irregular
        typer.echo(f"  frame stamps: {fit.frame_jitter_ms:.2f} ms RMS jitter around a regular frame clock")
