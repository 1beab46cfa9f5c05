"""Within-subject, cross-subject and pseudo-online evaluation of pipelines, with reports.

    from bci_brake.evaluation import evaluate
    res = evaluate("data/sim", pipelines=["riemann-xdawn-ts", "riemann-mdm"], scheme="cross", out="out/eval")
    res.results        # one row per subject × pipeline × fold
    res.summary        # mean ± sd per pipeline, paired statistics, data source, versions, command
    evaluate("data/sim", pipelines=["lda-haufe"], scheme=PseudoOnline(n_folds=4, step_s=0.1))  # a scheme object

Modules: :mod:`.schemes` (the schemes: folds, what is scored, descriptions; leak-free splits), :mod:`.metrics` (AUC, balanced accuracy, chance, online detection),
:mod:`.stats` (paired tests), :mod:`.runner` (one fold in a worker), :mod:`.results` (tables and summary),
:mod:`.cache` (resumable fold cache), :mod:`.figures`, :mod:`.erps` and :mod:`.report` (the HTML page).
"""

from .core import BASELINE, EvaluationResult, evaluate
from .metrics import DetectionRule
from .schemes import SCHEMES, CrossSubject, EvaluationScheme, PseudoOnline, WithinSubject, scheme_from_name

__all__ = [
    "BASELINE",
    "SCHEMES",
    "CrossSubject",
    "DetectionRule",
    "EvaluationResult",
    "EvaluationScheme",
    "PseudoOnline",
    "WithinSubject",
    "evaluate",
    "scheme_from_name",
]
