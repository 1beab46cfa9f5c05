"""``bci-brake replay``: play a recording in real time as LSL streams (EEG, markers, simulator frames)."""

from __future__ import annotations

from pathlib import Path

import typer

from . import app


@app.command()
def replay(
    data: Path = typer.Argument(..., help="BIDS root, one recording file, or a folder of BNCI2016_002 .mat files."),
    subjects: str = typer.Option(None, help="The subject to replay (one; needed when DATA holds several)."),
    speed: float = typer.Option(1.0, help="Pace relative to real time; the stamps follow it."),
    loop: bool = typer.Option(False, "--loop", help="Start over at the end (stamps and simulator clock run on)."),
    name_prefix: str = typer.Option("bci-brake", help="Streams <prefix>-eeg, <prefix>-markers, <prefix>-frames."),
    local: bool = typer.Option(False, "--local", help="Keep LSL discovery on this machine (loopback)."),
) -> None:
    """Play one recording in real time as LSL streams (EEG, markers, simulator frames).

    EEG (+EOG/EMG/pedals, volts) at its rate with channel names, types and units; string markers at the event
    onsets; the simulator frames at 20 Hz stamped on the simulator's own clock. Ctrl-C or SIGTERM stops.
    """
    import signal
    import threading

    from ..io import parse_subjects, read_dataset
    from ..live.lsl import use_loopback
    from ..validation import ValidationError, check_positive

    stop, signals = threading.Event(), []
    for sig in (signal.SIGINT, signal.SIGTERM):  # from the start: a stop while reading still ends cleanly
        signal.signal(sig, lambda signum, _: (signals.append(signum), stop.set()))
    check_positive(speed, "--speed")
    chosen = list(dict.fromkeys(parse_subjects(subjects) or []))
    if len(chosen) > 1:  # refused before every one of them is read
        raise ValidationError(f"subjects: expected one subject to replay, got {len(chosen)} ({', '.join(chosen)})")
    recs = read_dataset(data, subjects=subjects, progress=False)
    # before the outlets (consumers must not see streams that end at once) and before refusing what was read
    if stop.is_set():
        typer.echo(f"replay: stopped while reading {data}; nothing sent", err=True)
        raise typer.Exit(128 + signals[0])
    if len(recs) != 1:
        # runs or sessions of one subject: --subjects cannot tell them apart, their files can
        hint = ("choose one with --subjects" if len({r.subject for r in recs}) == len(recs)
                else f"pass one recording's file as DATA (e.g. {recs[0].source})")
        raise ValidationError(f"{data}: expected one recording to replay, got {len(recs)} "
                              f"({', '.join(r.key for r in recs[:6])}{', …' if len(recs) > 6 else ''}); {hint}")
    if local:
        use_loopback()
    from ..live.replay import Replayer

    rec = recs[0]
    player = Replayer(rec, name_prefix=name_prefix, speed=speed)
    streams = [f"{name_prefix}-eeg", f"{name_prefix}-markers"] + ([f"{name_prefix}-frames"] if player.frames else [])
    typer.echo(f"replaying {rec.key}: {player.duration_s:.1f} s, {len(player.ch_names)} channels at "
               f"{player.sfreq:g} Hz, speed {speed:g}{', looping' if loop else ''}; streams {', '.join(streams)}; "
               "Ctrl-C stops", err=True)  # fmt: skip
    try:
        n = player.run(stop=stop, loop=loop)
    finally:
        player.close()
    typer.echo(f"sent {n} samples ({n / player.sfreq:.1f} s of EEG){' (stopped)' if stop.is_set() else ''}", err=True)
