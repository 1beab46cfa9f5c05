"""``bci-brake evaluate``: within-subject, cross-subject or pseudo-online comparison of pipelines, with a report."""

from __future__ import annotations

import shlex
import sys
import tempfile
from dataclasses import fields
from pathlib import Path

import typer

from . import app, as_option_error, warn_ignored_n_jobs

#: Options that one scheme or two take: parameter → (option, the scheme field it sets).
_SCHEME_OPTIONS = {
    "blocks": ("--blocks", "n_blocks"), "gap_s": ("--gap-s", "gap_s"), "folds": ("--folds", "n_folds"),
    "step_ms": ("--step-ms", "step_s"), "consecutive": ("--consecutive", "rule"),
    "refractory_s": ("--refractory-s", "rule"), "evidence_ms": ("--evidence-ms", "rule"),
    "cusum_ref": ("--cusum-ref", "rule"),
}


@app.command()
def evaluate(
    ctx: typer.Context,
    data: Path = typer.Argument(..., help="BIDS root, one recording file, or a folder of BNCI2016_002 .mat files."),
    pipelines: str = typer.Option(..., "--pipelines", help="Comma-separated pipeline names or YAML paths."),
    scheme: str = typer.Option("cross", help="within | cross | online."),
    out: Path = typer.Option(None, help="Output folder (default out/eval-<scheme>)."),
    scheduler: str = typer.Option(
        None, help="Run folds on dask.distributed: tcp://HOST:PORT of a running scheduler, or local:N workers."
    ),
    subjects: str = typer.Option(None, help="Comma-separated subjects to evaluate (default all)."),
    n_jobs: int = typer.Option(None, "--n-jobs", min=1, help="Local fold processes (default: CPU cores)."),
    seed: int = typer.Option(0, help="Random state of training and of the chance surrogates."),
    no_baseline: bool = typer.Option(False, "--no-baseline", help="Do not add the lda-haufe baseline."),
    blocks: int = typer.Option(5, min=2, help="within: chronological blocks per subject."),
    gap_s: float = typer.Option(None, "--gap-s", min=0.0, help="within: train/test gap in s (default window length)."),
    folds: int = typer.Option(None, min=2, help="cross/online: GroupKFold folds instead of leave-one-subject-out."),
    step_ms: float = typer.Option(50.0, "--step-ms", min=1.0, help="online: sliding step in ms."),
    consecutive: int = typer.Option(1, min=1, help="online: steps in a row above threshold before an alarm."),
    refractory_s: float = typer.Option(2.0, "--refractory-s", min=0.0, help="online: quiet seconds after an alarm."),
    evidence_ms: float = typer.Option(0.0, "--evidence-ms", min=0.0, max=5000.0,
                                      help="online: average the score over this many ms before thresholding."),
    cusum_ref: float = typer.Option(0.0, "--cusum-ref", min=0.0, max=0.999,
                                    help="online: accumulate the log-odds above this probability (Page's CUSUM) "
                                         "before thresholding; 0 = off."),
    permutations: int = typer.Option(200, min=1, help="Label surrogates (circular shifts in time) per fold for the "
                                                      "chance level."),
    device: str = typer.Option(
        None, help="CNN pipelines: auto (CUDA when available, else CPU), cpu or cuda for training and scoring."
    ),
) -> None:
    """Train and test pipelines fold by fold; write report.html, results.csv and summary.json.

    Folds run in parallel (joblib, or dask with --scheduler), cached in OUT/.cache: a rerun resumes.
    """
    from ..atomic import owned_prefix, remove_orphans
    from ..evaluation import DetectionRule, scheme_from_name
    from ..evaluation import evaluate as run
    from ..evaluation.core import check_fold_count
    from ..pipelines.cnn import with_device
    from ..pipelines.config import CNN_STEPS, load_pipeline_config
    from ..validation import BciBrakeError, ConfigError, check_positive, check_seed, parse_list

    check_seed(seed, "--seed")
    check_positive(step_ms, "--step-ms")  # inf passes the option's bound: named here, not as the scheme's step_s
    if evidence_ms > 0 and cusum_ref > 0:
        raise ConfigError(f"--evidence-ms and --cusum-ref: expected at most one accumulator, got --evidence-ms "
                          f"{evidence_ms:g} and --cusum-ref {cusum_ref:g}")
    # every option goes to the scheme; the named one takes those that are its own
    try:  # the checks name the scheme's and rule's fields; these four are options of the same name and units
        plan = scheme_from_name(scheme, n_blocks=blocks, gap_s=gap_s, n_folds=folds, step_s=step_ms / 1000.0,
                                rule=DetectionRule(k_consecutive=consecutive, refractory_s=refractory_s,
                                                   evidence_s=evidence_ms / 1000.0, cusum_ref=cusum_ref),
                                n_permutations=permutations)
    except BciBrakeError as exc:
        raise as_option_error(exc, ("scheme", "gap_s", "refractory_s", "cusum_ref")) from None
    # an option of another scheme would be dropped without a word (its help names the scheme that takes it)
    own = {f.name for f in fields(plan)}
    ignored = [opt for param, (opt, field) in _SCHEME_OPTIONS.items()
               if field not in own and getattr(ctx.get_parameter_source(param), "name", None) == "COMMANDLINE"]
    if ignored:
        typer.echo(f"warning: {', '.join(ignored)}: not used by --scheme {plan.name}, ignored", err=True)
    warn_ignored_n_jobs(n_jobs, scheduler)
    out = out or Path("out") / f"eval-{scheme}"
    names = parse_list(pipelines, "--pipelines")
    command = "bci-brake " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["evaluate"] else None
    # named for this process: the folder of a run killed by SIGKILL (no cleanup runs) goes with the next run
    remove_orphans(Path(tempfile.gettempdir()), "bci-brake-pipelines")
    with tempfile.TemporaryDirectory(prefix=owned_prefix("bci-brake-pipelines")) as tmp:
        if device is not None and names:
            # the folds take pipeline names or YAML files: each configuration, with its device, becomes a file
            # (the device is part of the configuration, so of every fold's cache key)
            configs = [load_pipeline_config(p) for p in names]
            names = [_yaml_file(with_device(c, device), Path(tmp) / f"{i}.yaml") for i, c in enumerate(configs)]
            if not any(c["steps"][0]["name"] in CNN_STEPS for c in configs):  # train refuses it; here a mix is fine
                typer.echo(f"warning: --device: no CNN pipeline among {', '.join(c['name'] for c in configs)}, "
                           "ignored", err=True)
        chosen = parse_list(subjects, "--subjects")
        check_fold_count(data, chosen, plan, "--folds")  # the run checks it too, naming its n_folds
        res = run(
            data,
            pipelines=names,
            scheme=plan,
            out=out,
            scheduler=scheduler,
            n_jobs=n_jobs,
            random_state=seed,
            command=command or _reconstructed(ctx),
            baseline=not no_baseline,
            subjects=chosen,
        )
    from ..evaluation.report import (
        card_rule_notes,
        no_evidence_notes,
        own_window_notes,
        shown_number,
        threshold_step_notes,
        uncalibrated_notes,
    )

    s = res.summary
    if s["simulated"]:
        typer.echo("SIMULATED DATA: these numbers describe the bci-brake simulator, not real drivers")
    # the cached count is over every pipeline's folds, so it says of how many
    typer.echo(f"{scheme}: {s['data']['n_subjects']} subjects, {s['n_folds']} folds per pipeline "
               f"({s['n_folds_cached']} of {s['n_folds_cached'] + s['n_folds_computed']} from the cache)")
    # a figure without data (no emergency after the calibration seconds, no subject with both classes) is NaN
    for name, e in s["pipelines"].items():
        line = (f"  {name:<20} AUC {shown_number(e['auc_mean'])} ± {shown_number(e['auc_sd'])}  (chance of the mean "
                f"{shown_number(e['chance_auc_95_of_mean'])}, of one subject {shown_number(e['chance_auc_95_mean'])})"
                f"  bal. acc. {shown_number(e['balanced_accuracy_mean'])}")
        if plan.scores_traces:
            line += (f"  before the pedal {shown_number(e['before_pedal_pct'], '{:.0f}%')} (an alarm in the detection "
                     f"window {shown_number(e['detected_pct'], '{:.0f}%')}, median lead "
                     f"{shown_number(e['lead_ms_median'], '{:.0f}')} ms)"
                     f"  FA {shown_number(e['false_alarms_per_min'], '{:.2f}')}/min")
        typer.echo(line)
        for op in (e.get("event_level") or {}).get("pooled", []):
            if op["budget_per_min"] == 1.0:
                typer.echo(f"  {'':<20} at ≤ 1 FA/min over thresholds: "
                           f"{shown_number(op['before_pedal_pct'], '{:.1f}%')} before the pedal (chance "
                           f"{shown_number(op['chance_before_pedal_pct'], '{:.1f}%')}), median lead "
                           f"{shown_number(op['lead_ms_median'], '{:.0f}')} ms")
    # the figures above at the stored threshold: of the card's rule, or of another step than it was fitted at, or
    # of subjects whose alarms do not follow the EEG, or whose p is not calibrated to them
    for note in card_rule_notes(s) + threshold_step_notes(s) + no_evidence_notes(s) + uncalibrated_notes(s):
        typer.echo(f"  note: {note}")
    # folds holding out several subjects are the units of the tests: the mean difference is over folds, not the
    # difference of the subject means above
    per_fold = s.get("stats_unit") == "fold"
    for st in s["stats"]:
        typer.echo(f"  {st['a']} vs {st['b']}: ΔAUC {shown_number(st['mean_diff'], '{:+.3f}')}"
                   + (f" (mean over {st['n']} folds of their subjects' mean)" if per_fold else "")
                   + f", p = {shown_number(st['p'], '{:.3g}')} ({st['test']})")
    for note in own_window_notes(s):  # after the lines it qualifies: the AUCs and their paired comparisons
        typer.echo(f"  note: {note}")
    typer.echo(f"report: {res.paths['report']}")


def _yaml_file(config: dict, path: Path) -> str:
    """Write a validated pipeline configuration (its ``name`` labels it) to `path`; return the path."""
    import yaml

    path.write_text(yaml.safe_dump(config, sort_keys=False), encoding="utf-8")
    return str(path)


def _reconstructed(ctx: typer.Context) -> str:
    """The running command as it could be typed again (when it was not typed: ``main([...])``, a wrapper): its
    arguments, then every option whose value is not its default."""
    words = ["bci-brake", ctx.info_name]
    for param in ctx.command.params:
        value = ctx.params.get(param.name)
        if param.param_type_name == "argument":
            words.append(str(value))
        elif value is not None and value != param.default:
            if getattr(param, "is_flag", False):
                words.append(param.opts[0] if value or not param.secondary_opts else param.secondary_opts[0])
            else:
                words += [param.opts[0], repr(value) if isinstance(value, float) else str(value)]  # all digits
    return shlex.join(words)
