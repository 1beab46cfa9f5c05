"""``bci-brake models list|show``: what the model registry holds."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from . import app

models_app = typer.Typer(help="List and inspect trained models in a registry.", no_args_is_help=True)
app.add_typer(models_app, name="models")

RegistryOption = Annotated[Path, typer.Option(help="Registry folder (REGISTRY/<name>/<version>/).")]


def _check_registry(registry: Path) -> None:
    from ..validation import ValidationError

    if not registry.is_dir():
        got = "a file" if registry.exists() else "no such folder"
        raise ValidationError(f"--registry: expected a registry folder (REGISTRY/<name>/<version>/), got {got} "
                              f"{registry} (bci-brake train --name NAME creates it)")


def _check_not_a_model(registry: Path) -> None:
    """An empty listing of a model's folder (REGISTRY/<name>) or of a bundle folder is a --registry one level too
    deep: say so, and name the registry to pass."""
    from ..bundle.store import CARD, held_versions
    from ..validation import ValidationError

    wanted = "--registry: expected a registry folder (REGISTRY/<name>/<version>/), got "
    here = Path(os.path.abspath(registry))  # "." and ".." named as folders
    if held_versions(here):
        raise ValidationError(f"{wanted}{registry}, the folder of model {here.name}; pass --registry {here.parent}")
    if (here / CARD).is_file():
        model = here.parent
        to_pass = f" ({model.name}@{here.name}); pass --registry {model.parent}" if held_versions(model) else ""
        raise ValidationError(f"{wanted}{registry}, a bundle folder{to_pass}")


@models_app.command("list")
def list_(
    registry: RegistryOption = Path("models/registry"),
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """One line per model version: name@version, pipeline, inner-CV AUC, threshold, subjects, created."""
    import json

    from ..bundle import list_models
    from ..bundle.card import shown_threshold
    from ..evaluation.cache import strict_json
    from ..evaluation.report import shown_number

    _check_registry(registry)
    models = list_models(registry, on_error=lambda msg: typer.echo(f"warning: skipped {msg}", err=True))
    if not models:
        _check_not_a_model(registry)
    if json_out:  # a NaN or inf a card holds as null, as the server lists it: NaN is no JSON
        typer.echo(json.dumps(strict_json({"models": models}), indent=2, allow_nan=False))
        return
    if not models:
        typer.echo(f"no models in {registry}")
        return
    header = f"{'model':<28} {'pipeline':<18} {'AUC':>6} {'threshold':>9} {'subjects':>8}  created"
    typer.echo(header)
    for m in models:
        auc = shown_number(m["inner_cv_auc"])  # None and a hand-edited NaN as show prints them
        sim = " (simulated)" if m["simulated"] else ""
        typer.echo(f"{m['model']:<28} {m['pipeline']:<18} {auc:>6} {shown_threshold(m['threshold']):>9} "
                   f"{len(m['subjects']):>8}  {m['created']}{sim}")


@models_app.command("show")
def show(
    model: Annotated[str, typer.Argument(help="NAME (highest version) or NAME@VERSION.")],
    registry: RegistryOption = Path("models/registry"),
    json_out: Annotated[bool, typer.Option("--json", help="Print the full card as JSON.")] = False,
) -> None:
    """Show a model's card."""
    import json

    from ..bundle import read_card, registry_identity, resolve
    from ..bundle.card import shown_threshold
    from ..evaluation.cache import strict_json
    from ..evaluation.report import shown_number
    from ..validation import ModelError

    _check_registry(registry)
    try:
        path = resolve(registry, model)
    except ModelError:  # not found in a --registry one level too deep: name the registry to pass, as list does
        _check_not_a_model(registry)
        raise
    card = read_card(path, registry_identity(path))
    if json_out:
        # a CNN's history holds NaN losses of epochs after its best one: null, as the server sends the card
        typer.echo(json.dumps(strict_json(card.to_dict()), indent=2, allow_nan=False))
        return
    m = card.metrics
    rule = card.threshold_rule
    lines = [
        f"model:        {card.key}  ({path})",
        f"pipeline:     {card.pipeline['name']} — {card.pipeline.get('description', '')}",
        f"created:      {card.created}",
        f"input:        {len(card.ch_names)} EEG channels"
        + "".join(f" + {a}" for a in card.aux_ch_names)
        + (" (scores read the leg's movement: not brain intention alone)" if "emg" in card.signals else "")
        + f" at {card.sfreq:g} Hz, {card.n_times} samples "
        f"({card.context_s:g} s context + {card.window_s:g} s window)"
        + ("" if card.model_sfreq is None else f"; model rate {card.model_sfreq:g} Hz"),  # a card may hold none
        f"trained on:   {len(card.subjects)} subjects ({', '.join(card.subjects)})"
        f"{', simulated data' if card.simulated else ''}; windows: "
        f"{card.n_windows.get('0', 0)} non-target, {card.n_windows.get('1', 0)} target",
        f"inner-CV AUC: {shown_number(m.get('inner_cv_auc_mean'))} ± {shown_number(m.get('inner_cv_auc_sd'))}"
        f" ({m.get('inner_cv', '')})",
        f"threshold:    {shown_threshold(card.threshold)} ({json.dumps(rule)})",
        f"recentering:  {card.recentering_method}; scoring needs "
        f"{card.recentering.get('scoring_needs', 'none')}",
        "new driver:   " + (f"calibrates from its first {cal['calibration_s']:g} s of unlabelled "
                            f"{card.signals_read} (p: probability of intention at the frame rate; out-of-fold "
                            f"ECE {cal['ece']:.4f} over {cal['n_drivers']} drivers)"
                            if (cal := card.driver_calibration) else
                            f"no calibration ({card.driver_calibration_missing or 'trained before it existed'})"),
        f"files:        {', '.join(f'{k} sha256 {v[:12]}…' for k, v in card.files.items())}",
    ]
    typer.echo("\n".join(lines))
