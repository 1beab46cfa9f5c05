"""``bci-brake live``: score an LSL EEG stream live, publish I_EEG, label simulator frames, keep a latency ledger."""

from __future__ import annotations

from pathlib import Path

import typer

from . import app


@app.command()
def live(
    # help text is rich markup: an unescaped [@VERSION] is a tag and vanishes from --help
    model: str = typer.Option(..., "--model", help="Registry name (NAME\\[@VERSION]), bundle directory, or server URL "
                              "http://HOST:PORT/v1/models/NAME\\[@VERSION]."),  # fmt: skip
    eeg_stream: str = typer.Option(..., help="Name of the LSL EEG stream (e.g. bci-brake-eeg)."),
    marker_stream: str = typer.Option(None, help="Name of the LSL marker stream (lead_brake, …)."),
    frames_stream: str = typer.Option(None, help="Name of the LSL simulator frame stream (frame labels)."),
    step_s: float = typer.Option(0.05, help="Scoring period in EEG seconds (rounded to whole samples)."),
    calibration_s: float = typer.Option(120.0, min=0.0, help="EEG seconds buffered before the first score; "
                                        "models with a new-driver score calibration or re-centring calibrate "
                                        "to the driver on them."),  # fmt: skip
    out: Path = typer.Option(None, help="Scores and latency ledger (.parquet), written when the session stops."),
    labels_out: Path = typer.Option(None, help="Frame labels (.parquet or .csv, the label schema); needs "
                                    "--frames-stream and --marker-stream."),  # fmt: skip
    registry: Path = typer.Option(Path("models/registry"), help="Registry for model names."),
    api_key: str = typer.Option(None, envvar="BCI_BRAKE_API_KEY", help="API key of the scoring server."),
    outlet_name: str = typer.Option("bci-brake-intention", help="Name of the intention outlet (alarms: "
                                    "<name>-alarms)."),  # fmt: skip
    buffer_s: float = typer.Option(120.0, min=1.0, help="EEG seconds the ring buffer holds."),
    resolve_timeout_s: float = typer.Option(10.0, min=0.1, help="How long to look for each stream."),
    timeout_s: float = typer.Option(10.0, help="Longest wait for each answer of a scoring server --model (s)."),
    stamp_jitter_s: float = typer.Option(0.02, min=0.0001, help="Stamp jitter tolerated between samples (s); "
                                         "longer stamp gaps are lost samples."),  # fmt: skip
    max_s: float = typer.Option(None, min=0.0, help="Stop after this many seconds of EEG (default: until stopped)."),
    json_out: bool = typer.Option(False, "--json", help="Print the session summary as one JSON object."),
    local: bool = typer.Option(False, "--local", help="Keep LSL discovery on this machine (loopback)."),
) -> None:
    """Score an LSL EEG stream live and publish I_EEG, with a latency ledger.

    Every STEP_S of EEG the window ending on the step grid goes through the model's causal preprocessing (with
    more than two steps waiting, the newest);
    the outlet bci-brake-intention carries p_brake, i_eeg and a quality code (0 ok, 1 artifact), stamped with
    the EEG time of the window's last sample, and <outlet>-alarms the alarms of the card's detection rule.
    Ctrl-C or SIGTERM stops; the files are written then (atomically). A second one quits without waiting for
    the files not yet written.
    """
    import json
    import signal
    import threading

    from ..live.lsl import use_loopback
    from ..validation import BciBrakeError
    from . import _interrupt, as_option_error

    stop, signals = threading.Event(), []

    def on_signal(signum, frame) -> None:
        if stop.is_set():  # a second Ctrl-C or SIGTERM quits now, without waiting for the session to end
            _interrupt(signum, frame)
        signals.append(signum)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):  # from the start: a stop while loading still ends cleanly
        signal.signal(sig, on_signal)
    if local:
        use_loopback()
    from ..live.ledger import metrics_text
    from ..live.lsl import Stopped
    from ..live.session import LiveSession

    options = {"model": model, "eeg_stream": eeg_stream, "marker_stream": marker_stream,
               "frames_stream": frames_stream, "step_s": step_s, "calibration_s": calibration_s, "out": out,
               "labels_out": labels_out, "registry": registry, "api_key": api_key, "outlet_name": outlet_name,
               "buffer_s": buffer_s, "resolve_timeout_s": resolve_timeout_s, "stamp_jitter_s": stamp_jitter_s,
               "timeout_s": timeout_s}  # fmt: skip
    try:  # the session's checks name its parameters: these options
        session = LiveSession(**options, log=lambda m: typer.echo(m, err=True))
    except BciBrakeError as exc:
        raise as_option_error(exc, options) from None
    try:
        session.open(stop)  # a stop while the streams are looked for ends the wait, not after --resolve-timeout-s
    except Stopped as exc:
        typer.echo(f"{exc}; nothing scored or written", err=True)
        raise typer.Exit(128 + signals[0]) from None
    typer.echo(f"scoring {eeg_stream} with {session.scorer.key} every {session.step_s:g} s"
               + (f" after {calibration_s:g} s of calibration" if calibration_s else "")
               + f"; publishing {outlet_name}; Ctrl-C stops", err=True)  # fmt: skip
    try:
        summary = session.run(stop=stop, max_eeg_s=max_s)
        if json_out:
            from ..evaluation.cache import strict_json

            typer.echo(json.dumps(strict_json(summary), allow_nan=False))  # undefined figures as null, as align writes
        else:
            typer.echo(metrics_text(summary), nl=False)
    finally:  # a session stopped by an error has written its outputs too
        if session.written:
            typer.echo(f"wrote {', '.join(map(str, session.written))}", err=True)
