"""Brier / fatality-aware metrics: known answers, normalisation, masks, validation, properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eval.metrics import (
    METRIC_NAMES,
    METRICS,
    brier_components,
    brier_decomposition,
    brier_score,
)

CR = np.array([[0.2, 0.5, 0.9, 1.4], [0.1, 0.3, 0.35, 2.0], [0.0, 0.4, 0.6, 0.8]])


def test_perfect_forecast_is_zero():
    gt = np.array([0, 2, 3])
    r = brier_decomposition(np.eye(4)[gt], gt, CR)
    for k in METRIC_NAMES:
        assert r[k] == 0.0


@pytest.mark.parametrize("m", [2, 3, 4, 6])
def test_uniform_forecast(m):
    rng = np.random.default_rng(m)
    gt = rng.integers(0, m, 50)
    cr = np.sort(rng.uniform(0, 2, (50, m)), axis=1)
    r = brier_decomposition(np.full((50, m), 1.0 / m), gt, cr)
    assert r["B"] == pytest.approx((m - 1) / m**2)
    assert r["G"] == pytest.approx((1 - 1 / m) ** 2 / m)
    # every pattern has P^2 = 1/m^2 and the weights sum to 1
    assert r["C"] + r["D"] == pytest.approx(1 / m**2)
    assert r["Bc"] == pytest.approx(r["G"] + r["C"] + r["D"])


def test_uniform_m4_is_0_1875():
    assert brier_score(np.full((7, 4), 0.25), np.arange(7) % 4) == pytest.approx(0.1875)


def test_mass_on_more_critical_is_conservative_and_mirror_non_defensive():
    gt = np.array([1, 1, 0])
    cons = np.eye(4)[[3, 2, 2]]  # more critical than truth
    r = brier_decomposition(cons, gt, CR)
    assert r["D"] == 0.0 and r["C"] > 0
    gt2 = np.array([3, 2, 3])
    nond = np.eye(4)[[0, 1, 1]]  # less critical than truth
    r2 = brier_decomposition(nond, gt2, CR)
    assert r2["C"] == 0.0 and r2["D"] > 0


def test_hand_computed_example():
    probs = np.array([[0.1, 0.6, 0.2, 0.1], [0.5, 0.2, 0.2, 0.1]])
    gt = np.array([1, 3])
    cr = CR[:2]
    # sample 0: Cr_g = 0.5; diffs -0.3, 0, 0.4, 0.9 -> s = 1.6
    # sample 1: Cr_g = 2.0; diffs -1.9, -1.7, -1.65, 0 -> s = 5.25
    s = 1.6 + 5.25
    c = (0.4 * 0.04 + 0.9 * 0.01) / s
    d = (0.3 * 0.01 + 1.9 * 0.25 + 1.7 * 0.04 + 1.65 * 0.04) / s
    b = ((0.01 + 0.16 + 0.04 + 0.01) + (0.25 + 0.04 + 0.04 + 0.81)) / 8
    g = (0.16 + 0.81) / 8
    r = brier_decomposition(probs, gt, cr)
    assert r["B"] == pytest.approx(b) and r["G"] == pytest.approx(g)
    assert r["C"] == pytest.approx(c) and r["D"] == pytest.approx(d)
    assert r["S"] == pytest.approx(s) and r["n_samples"] == 2 and r["normalisation"] == "global"
    rp = brier_decomposition(probs, gt, cr, normalisation="per_sample")
    assert rp["C"] == pytest.approx((0.4 * 0.04 + 0.9 * 0.01) / (1.6 * 2))
    assert rp["D"] == pytest.approx(
        (0.3 * 0.01) / (1.6 * 2) + (1.9 * 0.25 + 1.7 * 0.04 + 1.65 * 0.04) / (5.25 * 2)
    )
    assert rp["normalisation"] == "per_sample"


def test_weights_sum_to_one_for_both_normalisations():
    rng = np.random.default_rng(0)
    n, m = 40, 4
    gt = rng.integers(0, m, n)
    cr = rng.uniform(0, 3, (n, m))
    comp = brier_components(np.ones((n, m)), gt, cr, validate=False)  # P_j^2 = 1: weights only
    assert (comp["c"].sum() + comp["d"].sum()) / comp["s"].sum() == pytest.approx(1.0)
    per = (comp["c"] + comp["d"]) / (comp["s"] * n)
    assert per.sum() == pytest.approx(1.0)


def test_per_sample_contributions_sum_to_aggregates_and_masks():
    rng = np.random.default_rng(1)
    n, m = 200, 4
    probs = rng.dirichlet(np.ones(m), n)
    gt = rng.integers(0, m, n)
    cr = rng.uniform(0, 2, (n, m))
    mask = rng.random(n) > 0.3
    for norm in ("global", "per_sample"):
        r = brier_decomposition(probs, gt, cr, normalisation=norm, mask=mask)
        for k in METRIC_NAMES:
            assert r["per_sample"][k].sum() == pytest.approx(r[k], rel=1e-12, abs=1e-15)
            assert np.all(r["per_sample"][k][~mask] == 0)
        sub = brier_decomposition(probs[mask], gt[mask], cr[mask], normalisation=norm)
        for k in METRIC_NAMES:
            assert r[k] == pytest.approx(sub[k], rel=1e-12)
        assert r["n_samples"] == mask.sum()


def test_equal_criticality_has_no_c_or_d():
    probs = np.full((3, 4), 0.25)
    r = brier_decomposition(probs, np.array([0, 1, 2]), np.full((3, 4), 10.0))
    assert r["C"] == r["D"] == 0.0 and r["Bc"] == r["G"]


@pytest.mark.parametrize(
    ("probs", "gt", "cr", "match"),
    [
        (np.full((3, 4), 0.25), np.zeros(2, int), CR, "gt"),
        (np.full((3, 4), 0.25), np.zeros(3, int), CR[:2], "criticality"),
        (np.full((3, 4), 0.3), np.zeros(3, int), CR, "sums to"),
        (np.array([[1.2, -0.2, 0, 0]] * 3), np.zeros(3, int), CR, "negative"),
        (np.array([[np.nan, 0.5, 0.5, 0]] * 3), np.zeros(3, int), CR, "non-finite"),
        (np.full((3, 4), 0.25), np.array([0, 4, 1]), CR, "outside"),
        (np.full((3, 4), 0.25), np.array([0, -1, 1]), CR, "outside"),
        (np.full((3, 4), 0.25), np.array([0.5, 1, 1]), CR, "integer"),
        (np.full(4, 0.25), np.zeros(3, int), CR, "probs"),
    ],
)
def test_validation(probs, gt, cr, match):
    with pytest.raises(ValueError, match=match):
        brier_decomposition(probs, gt, cr)


def test_bad_normalisation_and_mask():
    with pytest.raises(ValueError, match="normalisation"):
        brier_decomposition(np.full((3, 4), 0.25), np.zeros(3, int), CR, normalisation="x")
    with pytest.raises(ValueError, match="mask"):
        brier_decomposition(np.full((3, 4), 0.25), np.zeros(3, int), CR, mask=np.ones(3))


def test_registry():
    assert set(METRICS) == set(METRIC_NAMES)
    probs = np.array([[0.1, 0.6, 0.2, 0.1], [0.5, 0.2, 0.2, 0.1]])
    r = brier_decomposition(probs, np.array([1, 3]), CR[:2])
    for k, f in METRICS.items():
        assert f(probs, np.array([1, 3]), CR[:2]) == pytest.approx(r[k])


@st.composite
def _inputs(draw):
    n = draw(st.integers(1, 30))
    m = draw(st.integers(2, 6))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    alpha = draw(st.sampled_from([0.05, 1.0, 20.0]))
    probs = rng.dirichlet(np.full(m, alpha), n)
    probs /= probs.sum(axis=1, keepdims=True)
    gt = rng.integers(0, m, n)
    cr = rng.uniform(0, 10, (n, m)) * (rng.random((n, m)) > 0.2)
    return probs, gt, cr


@settings(max_examples=150, deadline=None)
@given(_inputs(), st.sampled_from(["global", "per_sample"]))
def test_property_bounds(inp, norm):
    probs, gt, cr = inp
    m = probs.shape[1]
    r = brier_decomposition(probs, gt, cr, normalisation=norm)
    eps = 1e-12
    assert -eps <= r["G"] <= r["B"] + eps <= 2.0 / m + 2 * eps
    assert r["G"] <= 1.0 / m + eps
    assert -eps <= r["C"] <= 1 + eps and -eps <= r["D"] <= 1 + eps
    assert r["Bc"] == pytest.approx(r["G"] + r["C"] + r["D"], abs=1e-12)
    # C + D never exceeds the largest squared non-truth probability (weights sum to <= 1)
    pj = probs.copy()
    pj[np.arange(len(gt)), gt] = 0
    assert r["C"] + r["D"] <= (pj**2).max() + 1e-12


def test_no_samples_is_an_error_not_zeros():
    with pytest.raises(ValueError, match=r"no samples to score \(empty input\)"):
        brier_decomposition(np.zeros((0, 4)), np.zeros(0, int), np.zeros((0, 4)))
    with pytest.raises(ValueError, match=r"every sample is masked out"):
        brier_decomposition(np.full((3, 4), 0.25), np.zeros(3, int), CR, mask=np.zeros(3, bool))


@pytest.mark.parametrize("norm", ["global", "per_sample"])
def test_huge_criticalities_stay_finite_without_warnings(norm):
    import warnings

    probs = np.array([[0.1, 0.6, 0.2, 0.1], [0.5, 0.2, 0.2, 0.1]])
    gt = np.array([1, 3])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warnings either
        huge = brier_decomposition(probs, gt, CR[:2] / CR[:2].max() * 1e308, normalisation=norm)
        ref = brier_decomposition(probs, gt, CR[:2], normalisation=norm)
        # criticality is a rate in [0, cap]: negative values are refused (issue 25)
        mixed = brier_decomposition(probs, gt, np.array([[0, 1e308, 1e308, 5e307], [1e308, 0, 1e308, 1]]),
                                    normalisation=norm)  # fmt: skip
    for k in METRIC_NAMES:
        # C and D are ratios of criticality differences: scaling every Cr leaves them unchanged
        assert np.isfinite(huge[k]) and huge[k] == pytest.approx(ref[k], rel=1e-12)
        assert np.isfinite(mixed[k])
    assert mixed["Bc"] == pytest.approx(mixed["G"] + mixed["C"] + mixed["D"])
    # sample 1 of `mixed`: truth 3 (Cr 1), P^2 mass on patterns 0 (Cr 1e308) and 1 (Cr 0)
    assert mixed["C"] > 0 and mixed["D"] > 0
    assert np.isinf(mixed["S"])  # the normaliser itself lies beyond the float range


def test_negative_criticality_is_refused_naming_the_index():
    probs = np.array([[0.7, 0.3], [0.4, 0.6]])
    with pytest.raises(ValueError, match=r"criticality: negative value -2 at index \(1, 0\)"):
        brier_decomposition(probs, np.array([0, 1]), np.array([[1.0, 0.0], [-2.0, 3.0]]))


@pytest.mark.parametrize("norm", ["global", "per_sample"])
def test_subnormal_criticality_gives_the_same_metrics_as_scaled(norm):
    probs = np.array([[0.1, 0.6, 0.2, 0.1], [0.5, 0.2, 0.2, 0.1]])
    gt = np.array([1, 3])
    steps = np.array([[1.0, 3.0, 5.0, 7.0], [2.0, 0.0, 4.0, 9.0]])
    tiny = brier_decomposition(probs, gt, steps * 5e-324, normalisation=norm)  # exact subnormals
    ref = brier_decomposition(probs, gt, steps, normalisation=norm)
    for k in METRIC_NAMES:  # C and D no longer inf / NaN: they are ratios, scale-free
        assert np.isfinite(tiny[k]) and tiny[k] == pytest.approx(ref[k], rel=1e-9), k
