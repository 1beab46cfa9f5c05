"""Paired comparison of pipelines across subjects, as MOABB's meta-analysis does.

Each subject contributes one score per pipeline (e.g. its AUC). For two pipelines the per-subject differences
``d = a - b`` are tested against "no difference":

- up to :data:`EXACT_MAX_SUBJECTS` subjects: an exact sign-flip permutation test — under the null each ``d_i``
  is as likely positive as negative, so all ``2**n`` sign patterns are enumerated and the two-sided p is the
  fraction whose ``|mean|`` reaches the observed one (equal to :func:`scipy.stats.permutation_test` with
  ``permutation_type="samples"``);
- above: the Wilcoxon signed-rank test (:func:`scipy.stats.wilcoxon`).

Effect sizes: Cohen's ``d_z = mean(d) / sd(d)`` and the matched-pairs rank-biserial correlation
``r = (W+ - W-) / (W+ + W-)``. p values of all pairs are also Holm-adjusted.

The tests assume independent pairs. Subjects held out together in one fold (GroupKFold over subjects) were
scored by one model, so their differences share that model's luck; :func:`pairing_units` then makes the fold
the unit (its subjects' mean). With leave-one-subject-out, or within-subject folds, the unit is the subject.
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
from scipy import stats

from ..validation import ValidationError

#: Largest subject count tested by full enumeration of sign flips (2**13 = 8192 patterns).
EXACT_MAX_SUBJECTS = 13


def sign_flip_test(d: np.ndarray) -> float:
    """Exact two-sided p of the mean of paired differences `d`, shape (n,), by enumerating all sign flips."""
    d = np.asarray(d, dtype=float)
    n = d.size
    if n == 0:
        return float("nan")
    signs = 1 - 2 * ((np.arange(2**n)[:, None] >> np.arange(n)) & 1)  # (2**n, n) of ±1
    null = np.abs(signs @ d) / n
    observed = abs(d.mean())
    # relative tolerance: sums over different orders differ by rounding, ties must count as "as extreme"
    return float(np.mean(null >= observed * (1 - 1e-12) - 1e-15))


def rank_biserial(d: np.ndarray) -> float:
    """Matched-pairs rank-biserial correlation of differences `d` (zeros dropped), in [-1, 1]."""
    d = np.asarray(d, dtype=float)
    d = d[d != 0]
    if d.size == 0:
        return 0.0
    r = stats.rankdata(np.abs(d))
    w_pos, w_neg = r[d > 0].sum(), r[d < 0].sum()
    return float((w_pos - w_neg) / (w_pos + w_neg))


def cohens_dz(d: np.ndarray) -> float:
    """Mean over standard deviation (ddof=1) of paired differences; NaN with fewer than 2 or zero spread."""
    d = np.asarray(d, dtype=float)
    if d.size < 2:
        return float("nan")
    sd = d.std(ddof=1)
    return float(d.mean() / sd) if sd > 0 else float("nan")


def paired_test(a: np.ndarray, b: np.ndarray) -> dict:
    """Compare paired per-subject scores `a` and `b`, shape (n_subjects,).

    Returns
    -------
    result : dict
        ``n``, ``mean_diff`` (a - b), ``test`` (``"sign-flip exact"`` or ``"wilcoxon"``), ``p`` (two-sided),
        ``cohens_dz``, ``rank_biserial``.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValidationError(f"paired scores: expected two 1-D arrays of equal length, got {a.shape} and {b.shape}")
    keep = np.isfinite(a) & np.isfinite(b)
    d = a[keep] - b[keep]
    n = int(d.size)
    if n == 0:
        p, test = float("nan"), "none"
    elif n <= EXACT_MAX_SUBJECTS:
        p, test = sign_flip_test(d), "sign-flip exact"
    elif np.all(d == 0):
        p, test = 1.0, "wilcoxon"
    else:
        p, test = float(stats.wilcoxon(d).pvalue), "wilcoxon"
    return {
        "n": n,
        "mean_diff": float(d.mean()) if n else float("nan"),
        "test": test,
        "p": p,
        "cohens_dz": cohens_dz(d),
        "rank_biserial": rank_biserial(d) if n else float("nan"),
    }


def holm(p: np.ndarray) -> np.ndarray:
    """Holm-Bonferroni adjusted p values (NaN stays NaN), same shape as `p`."""
    p = np.asarray(p, dtype=float)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    if ok.size == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    m = order.size
    adj = np.maximum.accumulate((m - np.arange(m)) * p[order])
    out[order] = np.minimum(adj, 1.0)
    return out


def pairwise_comparisons(scores: pd.DataFrame) -> pd.DataFrame:
    """All pairs of pipelines compared across subjects.

    Parameters
    ----------
    scores : DataFrame
        Index: subjects; columns: pipelines; values: one score per subject (e.g. mean AUC over folds).

    Returns
    -------
    table : DataFrame
        One row per pair ``(a, b)`` (a before b in column order) with the :func:`paired_test` fields and
        ``p_holm``.
    """
    rows = []
    for a, b in itertools.combinations(scores.columns, 2):
        rows.append({"a": a, "b": b, **paired_test(scores[a].to_numpy(), scores[b].to_numpy())})
    table = pd.DataFrame(rows, columns=["a", "b", "n", "mean_diff", "test", "p", "cohens_dz", "rank_biserial"])
    table["p_holm"] = holm(table["p"].to_numpy()) if len(table) else []
    return table


def pairing_units(scores: pd.DataFrame, folds: pd.DataFrame) -> tuple[pd.DataFrame, str]:
    """Per-subject scores regrouped into the units a paired test may treat as independent.

    Parameters
    ----------
    scores : DataFrame
        Index: subjects; columns: pipelines; one score per subject.
    folds : DataFrame
        Columns ``subject`` and ``fold``: which fold held out which subject (e.g. the results table).

    Returns
    -------
    units : DataFrame
        `scores` itself when every fold held out one subject; else one row per fold (index: fold names, in
        order of appearance) holding the mean of its subjects' scores, NaN for a pipeline that lacks a score of
        any of them (so that two pipelines' units always average the same subjects).
    unit : {"subject", "fold"}
    """
    pairs = folds[["subject", "fold"]].drop_duplicates()
    per_fold = pairs.groupby("fold", sort=False)["subject"].nunique()
    if (per_fold <= 1).all():
        return scores, "subject"
    if pairs["subject"].duplicated().any():
        raise ValidationError("folds: expected each subject held out by one fold when folds hold out several "
                              "subjects, got a subject in several folds")
    fold_of = pairs.set_index("subject")["fold"]
    grouped = scores.groupby(fold_of.reindex(scores.index).to_numpy(), sort=False)
    units = grouped.mean().where(grouped.count().eq(grouped.size(), axis=0))
    return units.reindex(index=[f for f in per_fold.index if f in units.index]), "fold"


__all__ = [
    "EXACT_MAX_SUBJECTS",
    "cohens_dz",
    "holm",
    "paired_test",
    "pairing_units",
    "pairwise_comparisons",
    "rank_biserial",
    "sign_flip_test",
]
