"""Paired statistics against scipy on known inputs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from bci_brake.evaluation.stats import (
    EXACT_MAX_SUBJECTS,
    cohens_dz,
    holm,
    paired_test,
    pairing_units,
    pairwise_comparisons,
    rank_biserial,
    sign_flip_test,
)
from bci_brake.validation import ValidationError


def scipy_sign_flip(a, b):
    res = stats.permutation_test(
        (a, b), lambda x, y, axis: np.mean(x - y, axis=axis), permutation_type="samples",
        n_resamples=np.inf, vectorized=True, alternative="two-sided",
    )
    return res.pvalue


@pytest.mark.parametrize("n", [3, 6, 9, 12, 13])
def test_exact_sign_flip_equals_scipy_permutation_test(n):
    rng = np.random.default_rng(n)
    b = rng.uniform(0.6, 0.8, n)
    a = b + rng.normal(0.03, 0.04, n)
    res = paired_test(a, b)
    assert res["test"] == "sign-flip exact"
    assert res["p"] == pytest.approx(scipy_sign_flip(a, b), rel=1e-12)


def test_sign_flip_with_ties_and_known_value():
    d = np.array([0.1, 0.1, -0.1, 0.2])
    # sums over 16 sign patterns: |mean| >= 0.075 happens for 6 of them (exact enumeration by hand)
    signs = np.array([[1 - 2 * ((k >> i) & 1) for i in range(4)] for k in range(16)])
    expected = np.mean(np.abs(signs @ d) / 4 >= 0.075 - 1e-15)
    assert sign_flip_test(d) == pytest.approx(expected)
    assert sign_flip_test(d) == pytest.approx(scipy_sign_flip(d, np.zeros(4)))
    assert sign_flip_test(np.zeros(5)) == 1.0


def test_wilcoxon_above_thirteen_subjects():
    rng = np.random.default_rng(3)
    n = EXACT_MAX_SUBJECTS + 5
    b = rng.uniform(0.6, 0.8, n)
    a = b + rng.normal(0.02, 0.03, n)
    res = paired_test(a, b)
    assert res["test"] == "wilcoxon"
    assert res["p"] == pytest.approx(stats.wilcoxon(a, b).pvalue, rel=1e-12)
    assert res["n"] == n and res["mean_diff"] == pytest.approx(np.mean(a - b))


def test_effect_sizes_on_known_inputs():
    d = np.array([0.1, 0.2, 0.3, -0.05])
    assert cohens_dz(d) == pytest.approx(d.mean() / d.std(ddof=1))
    # ranks of |d|: 0.05→1, 0.1→2, 0.2→3, 0.3→4; W+ = 9, W- = 1 → r = 8/10
    assert rank_biserial(d) == pytest.approx(0.8)
    # rank-biserial agrees with scipy's Wilcoxon statistic: r = (W+ - W-) / total, W- = scipy's min statistic
    w = stats.wilcoxon(d).statistic
    total = d.size * (d.size + 1) / 2
    assert rank_biserial(d) == pytest.approx((total - 2 * w) / total)


def test_missing_subjects_are_dropped_pairwise():
    a = np.array([0.8, np.nan, 0.7, 0.75])
    b = np.array([0.7, 0.6, 0.65, np.nan])
    res = paired_test(a, b)
    assert res["n"] == 2
    assert res["mean_diff"] == pytest.approx(0.075)


def test_holm_matches_the_textbook_procedure():
    p = np.array([0.01, 0.04, 0.03, np.nan, 0.5])
    # sorted 0.01, 0.03, 0.04, 0.5 (m = 4) → 0.04, 0.09, 0.09 (monotone), 0.5
    np.testing.assert_allclose(holm(p), [0.04, 0.09, 0.09, np.nan, 0.5])


def test_pairwise_comparisons_table():
    rng = np.random.default_rng(0)
    scores = pd.DataFrame(rng.uniform(0.6, 0.9, (8, 3)), columns=["lda-haufe", "riemann-mdm", "riemann-xdawn-ts"],
                          index=[f"{i:02d}" for i in range(1, 9)])
    table = pairwise_comparisons(scores)
    assert list(zip(table["a"], table["b"])) == [("lda-haufe", "riemann-mdm"), ("lda-haufe", "riemann-xdawn-ts"),
                                                 ("riemann-mdm", "riemann-xdawn-ts")]
    row = table.iloc[1]
    assert row["p"] == pytest.approx(scipy_sign_flip(scores["lda-haufe"].to_numpy(),
                                                     scores["riemann-xdawn-ts"].to_numpy()))
    assert (table["p_holm"] >= table["p"]).all()


def test_pairing_units_are_folds_only_when_folds_share_subjects():
    scores = pd.DataFrame({"a": [0.9, 0.7, 0.8, 0.6], "b": [0.5, 0.6, 0.7, 0.65]}, index=["01", "02", "03", "04"])
    loso = pd.DataFrame({"subject": ["01", "02", "03", "04"], "fold": ["sub-01", "sub-02", "sub-03", "sub-04"]})
    units, unit = pairing_units(scores, loso)
    assert unit == "subject" and units.equals(scores)
    # within-subject blocks: several folds per subject, one subject per fold: still the subject
    blocks = pd.DataFrame({"subject": ["01", "01", "02", "02"], "fold": ["01-b1", "01-b2", "02-b1", "02-b2"]})
    assert pairing_units(scores.loc[["01", "02"]], blocks)[1] == "subject"
    # GroupKFold: 01 and 03 shared one model, 02 and 04 another: two units, each its subjects' mean
    grouped = pd.DataFrame({"subject": ["01", "02", "03", "04"] * 2, "fold": ["f0", "f1", "f0", "f1"] * 2})
    units, unit = pairing_units(scores, grouped)
    assert unit == "fold" and units.index.tolist() == ["f0", "f1"]
    np.testing.assert_allclose(units["a"], [0.85, 0.65])
    np.testing.assert_allclose(units["b"], [0.6, 0.625])
    assert pairwise_comparisons(units)["n"].iloc[0] == 2
    # a fold where one pipeline lacks a subject's score is no unit for that pipeline (not a mean of fewer)
    gappy = scores.assign(b=[np.nan, 0.6, 0.7, 0.65])
    units, _ = pairing_units(gappy, grouped)
    np.testing.assert_allclose(units["a"], [0.85, 0.65])
    assert np.isnan(units.loc["f0", "b"]) and units.loc["f1", "b"] == pytest.approx(0.625)
    assert pairwise_comparisons(units)["n"].iloc[0] == 1
    with pytest.raises(ValidationError, match="held out by one fold"):
        pairing_units(scores, pd.DataFrame({"subject": ["01", "01", "02"], "fold": ["f0", "f1", "f0"]}))
