"""Within-subject, cross-subject and pseudo-online evaluation of pipelines, with reports.

    from bci_brake.evaluation import evaluate
    res = evaluate("data/sim", pipelines=["riemann-xdawn-ts", "riemann-mdm"], scheme="cross", out="out/eval")
    res.results        # one row per subject × pipeline × fold
    res.summary        # mean ± sd per pipeline, paired statistics, data source, versions, command

Modules: :mod:`.schemes` (leak-free splits), :mod:`.metrics` (AUC, balanced accuracy, chance, online detection),
:mod:`.stats` (paired tests), :mod:`.runner` (one fold in a worker), :mod:`.results` (tables and summary),
:mod:`.cache` (resumable fold cache), :mod:`.figures`, :mod:`.erps` and :mod:`.report` (the HTML page).
"""

from .core import BASELINE, EvaluationResult, evaluate
from .metrics import DetectionRule
from .schemes import SCHEMES

__all__ = ["BASELINE", "SCHEMES", "DetectionRule", "EvaluationResult", "evaluate"]
