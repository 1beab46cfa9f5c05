"""``bci-brake train``: read a dataset, cut the pipeline's training windows, train it, save the bundle."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from . import app


def parse_threshold(value: str | None, pipeline_rule: dict | None = None):
    """``youden``, ``far``, ``far:RATE`` (false alarms per minute) or a probability → a threshold rule.

    ``far`` and ``far:RATE`` keep the detector of `pipeline_rule` (the pipeline's validated rule) when it is a
    ``far`` rule, so a YAML's ``k_consecutive`` or accumulator stays: only the rate changes (``far`` alone: the
    default rate)."""
    from ..pipelines.config import FAR_DETECTOR, validate_threshold
    from ..validation import ConfigError

    if value is None:
        return None
    text = value.strip().lower()
    detector = {}
    if pipeline_rule is not None and pipeline_rule.get("method") == "far":
        detector = {k: pipeline_rule[k] for k in FAR_DETECTOR if k in pipeline_rule}
    if text.startswith("far:"):
        try:
            rate = float(text[4:])
        except ValueError:
            raise ConfigError(f"--threshold: expected far:RATE with a number, got {value!r}") from None
        return validate_threshold({"method": "far", "far_per_min": rate, **detector}, "--threshold")
    if text == "far":
        return validate_threshold({"method": "far", **detector}, "--threshold")
    if text == "youden":
        return validate_threshold(text, "--threshold")
    try:
        return validate_threshold(float(text), "--threshold")
    except ValueError:
        raise ConfigError(f"--threshold: expected youden, far, far:RATE or a probability, got {value!r}") from None


@app.command()
def train(
    data: Annotated[Path, typer.Argument(help="BIDS root, one recording file, or a folder of BNCI2016_002 .mat files.")],
    pipeline: Annotated[str, typer.Option("--pipeline", "-p", help="Pipeline name (models/pipelines) or YAML file.")],
    subjects: Annotated[str | None, typer.Option(help="Subjects to train on, comma-separated (01,02).")] = None,
    exclude_subjects: Annotated[str | None, typer.Option(help="Subjects to leave out, comma-separated.")] = None,
    out: Annotated[Path | None, typer.Option(help="Write the bundle to this directory.")] = None,
    name: Annotated[str | None, typer.Option(help="Save as the next version of NAME in the registry.")] = None,
    registry: Annotated[Path, typer.Option(help="Registry folder for --name.")] = Path("models/registry"),
    seed: Annotated[int, typer.Option(help="Random state of every randomised step.")] = 0,
    threshold: Annotated[str | None, typer.Option(
        help="Override the pipeline's threshold rule: youden, far, far:RATE (false alarms/min; the pipeline's "
             "far detector settings kept) or a probability."
    )] = None,
    device: Annotated[str | None, typer.Option(
        help="CNN pipelines: auto (CUDA when available, else CPU), cpu or cuda; recorded in the card."
    )] = None,
    calibration_s: Annotated[float, typer.Option(
        min=5.0, help="Seconds of a new driver's unlabelled EEG the model calibrates to it from."
    )] = 120.0,
    json_out: Annotated[bool, typer.Option("--json", help="Print the card summary as JSON.")] = False,
) -> None:
    """Train a brake-intention classifier and save it with its model card."""
    import json

    from ..bundle import check_model_name, save_to_registry
    from ..bundle.store import check_bundle_destination
    from ..io import read_dataset
    from ..pipelines.cnn import with_device
    from ..pipelines.config import CNN_STEPS, load_pipeline_config
    from ..training import format_summary, training_data
    from ..training import train as run_train
    from ..validation import ConfigError, ValidationError, check_output_dir, check_positive, check_seed

    check_seed(seed, "--seed")
    check_positive(calibration_s, "--calibration-s")  # inf passes the option's bound: refused before the reading
    if (out is None) == (name is None):
        raise ValidationError("--out / --name: expected exactly one of --out DIR or --name NAME, got "
                              + ("both" if out is not None else "neither"))
    if name is not None:
        check_model_name(name)
        check_output_dir(registry / name, "registry")
    else:  # before minutes of training, not after
        check_output_dir(check_bundle_destination(out).parent, "--out folder")
    config = load_pipeline_config(pipeline)  # a typo fails before minutes of reading
    if name is None:  # the bundle takes the pipeline's name, which train() would refuse only after the reading
        check_model_name(config["name"])
    rule = parse_threshold(threshold, config["threshold"])
    if device is not None and config["steps"][0]["name"] not in CNN_STEPS:
        raise ConfigError(f"--device: expected only with a CNN pipeline (eegnet, eegnet-ea, eeginception), got "
                          f"{config['name']}")
    config = with_device(config, device)
    recordings = read_dataset(data, subjects=subjects, exclude_subjects=exclude_subjects, progress=True)
    # the pipeline's own windows and channels (aux channels such as EMG included); the continuous recordings
    # give the new-driver score calibration (bci_brake.driver_calibration)
    windows, drives = training_data(recordings, config)
    bundle = run_train(windows, pipeline=config, random_state=seed, threshold=rule, progress=True, name=name,
                       drives=drives, calibration_s=calibration_s)
    path = save_to_registry(bundle, registry, name) if name is not None else bundle.save(out)
    if json_out:
        typer.echo(json.dumps(bundle.card.summary(path), indent=2))
    else:
        typer.echo(format_summary(bundle, where=path))
