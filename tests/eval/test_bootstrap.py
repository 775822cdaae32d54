"""Case bootstrap: point estimates, determinism, resampling by case, agreement with a loop."""

from __future__ import annotations

import numpy as np
import pytest

from eval.bootstrap import bootstrap_metrics, case_multiplicities, metrics_from_case_sums
from eval.metrics import METRIC_NAMES, Normalisation, brier_decomposition


def _data(n=600, m=4, n_cases=30, seed=0):
    rng = np.random.default_rng(seed)
    probs = rng.dirichlet(np.ones(m), n)
    gt = rng.integers(0, m, n)
    cr = np.sort(rng.uniform(0, 2, (n, m)), axis=1)
    ids = np.array([f"case{i}" for i in rng.integers(0, n_cases, n)])
    return probs, gt, cr, ids


def test_point_estimates_and_ci_contain_them():
    probs, gt, cr, ids = _data()
    r = bootstrap_metrics(probs, gt, cr, ids, n_boot=300, seed=1)
    ref = brier_decomposition(probs, gt, cr)
    for k in METRIC_NAMES:
        assert r["point"][k] == ref[k]
        lo, hi = r["ci"][k]
        assert lo <= ref[k] <= hi and hi > lo
    assert r["n_cases"] == len(np.unique(ids)) and r["n_samples"] == len(gt)
    assert r["normalisation"] == "global"


def test_same_seed_same_intervals_and_different_seed_differs():
    probs, gt, cr, ids = _data()
    a = bootstrap_metrics(probs, gt, cr, ids, n_boot=200, seed=7)
    b = bootstrap_metrics(probs, gt, cr, ids, n_boot=200, seed=7)
    c = bootstrap_metrics(probs, gt, cr, ids, n_boot=200, seed=8)
    assert a["ci"] == b["ci"]
    assert a["ci"] != c["ci"]


def test_resamples_whole_cases():
    """With a single case every replicate is that case: the interval collapses to the point."""
    probs, gt, cr, _ = _data(n=100)
    r = bootstrap_metrics(probs, gt, cr, np.zeros(100, int), n_boot=50, seed=0)
    for k in METRIC_NAMES:
        assert r["ci"][k][0] == pytest.approx(r["point"][k], rel=1e-12)
        assert r["ci"][k][1] == pytest.approx(r["point"][k], rel=1e-12)


@pytest.mark.parametrize("norm", ["global", "per_sample"])
def test_matches_naive_loop(norm):
    probs, gt, cr, ids = _data(n=200, n_cases=12, seed=3)
    uniq, inv = np.unique(ids, return_inverse=True)
    w = case_multiplicities(len(uniq), 20, np.random.default_rng(5))
    assert np.all(w.sum(axis=1) == len(uniq))
    from eval.metrics import brier_components

    comp = brier_components(probs, gt, cr)
    s = comp["s"]
    cols = [comp[k] for k in ("b", "g", "c", "d", "s", "n")] + [comp["c"] / s, comp["d"] / s]
    sums = np.stack([np.bincount(inv, weights=c, minlength=len(uniq)) for c in cols], 1)
    fast = metrics_from_case_sums(sums, w, 4, Normalisation(norm))
    for r in range(w.shape[0]):
        idx = np.concatenate(
            [np.tile(np.flatnonzero(inv == c), int(w[r, c])) for c in range(len(uniq))]
        )
        ref = brier_decomposition(probs[idx], gt[idx], cr[idx], normalisation=norm)
        for k in METRIC_NAMES:
            assert fast[k][r] == pytest.approx(ref[k], rel=1e-10)


def test_validation():
    probs, gt, cr, ids = _data(n=20)
    with pytest.raises(ValueError, match="case_ids"):
        bootstrap_metrics(probs, gt, cr, ids[:5])
    with pytest.raises(ValueError, match="level"):
        bootstrap_metrics(probs, gt, cr, ids, level=1.5)
    with pytest.raises(ValueError, match="n_boot"):
        bootstrap_metrics(probs, gt, cr, ids, n_boot=0)
    with pytest.raises(ValueError, match="no"):
        bootstrap_metrics(probs, gt, cr, ids, mask=np.zeros(20, bool))


def test_bootstrap_ci_is_the_ci_part():
    from eval.bootstrap import bootstrap_ci

    probs, gt, cr, ids = _data(n=100)
    assert (
        bootstrap_ci(probs, gt, cr, ids, n_boot=50, seed=3)
        == bootstrap_metrics(probs, gt, cr, ids, n_boot=50, seed=3)["ci"]
    )


def test_paired_differences_known_answers():
    from eval.bootstrap import paired_differences

    probs, gt, cr, ids = _data()
    m = probs.shape[1]
    perfect = np.eye(m)[gt]
    uniform = np.full_like(probs, 1.0 / m)
    res = paired_differences({"u": uniform, "p": perfect, "r": probs}, gt, cr, ids, n_boot=200, seed=3)
    assert list(res) == ["u - p", "u - r", "p - r"]
    # per-sample Brier of a uniform forecast is the constant (M - 1) / M^2 above a perfect one, so
    # every weighted resample gives the same difference: a degenerate interval
    d = res["u - p"]["B"]
    assert d["diff"] == pytest.approx((m - 1) / m**2)
    assert d["ci"][0] == pytest.approx(d["ci"][1]) == pytest.approx(d["diff"])
    assert d["p_a_better"] == 0.0
    ref = brier_decomposition(probs, gt, cr)
    assert res["p - r"]["Bc"]["diff"] == pytest.approx(0.0 - ref["Bc"])
    assert res["p - r"]["B"]["p_a_better"] == 1.0


def test_paired_interval_narrower_than_separate_intervals_for_correlated_predictors():
    from eval.bootstrap import paired_differences

    probs, gt, cr, ids = _data(seed=4)
    rng = np.random.default_rng(5)
    other = probs + 0.02 * rng.dirichlet(np.ones(probs.shape[1]), probs.shape[0])
    other /= other.sum(axis=1, keepdims=True)
    pair = paired_differences({"a": probs, "b": other}, gt, cr, ids, n_boot=400, seed=1)["a - b"]["B"]
    sep_a = bootstrap_metrics(probs, gt, cr, ids, n_boot=400, seed=1)["ci"]["B"]
    sep_b = bootstrap_metrics(other, gt, cr, ids, n_boot=400, seed=1)["ci"]["B"]
    assert pair["ci"][1] - pair["ci"][0] < 0.2 * min(sep_a[1] - sep_a[0], sep_b[1] - sep_b[0])
    assert pair["ci"][0] <= pair["diff"] <= pair["ci"][1]


def test_paired_differences_needs_two():
    from eval.bootstrap import paired_differences

    probs, gt, cr, ids = _data()
    with pytest.raises(ValueError, match="two predictors"):
        paired_differences({"a": probs}, gt, cr, ids)
