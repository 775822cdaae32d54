"""Kendall's tau and its bootstrap (eval/validity.py), against scipy.stats.kendalltau."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import kendalltau

from eval.validity import bootstrap_tau, kendall_tau, member_draws, tau_difference


def test_matches_scipy_with_and_without_ties() -> None:
    rng = np.random.default_rng(0)
    for n in (2, 3, 7, 30):
        for ties in (False, True):
            x = rng.normal(size=n)
            y = 0.5 * x + rng.normal(size=n)
            if ties:
                x, y = np.round(x), np.round(y * 2) / 2
            if np.ptp(x) == 0 or np.ptp(y) == 0:
                continue
            assert kendall_tau(x, y) == pytest.approx(kendalltau(x, y).statistic, abs=1e-12)


def test_known_answers_and_batches() -> None:
    assert kendall_tau([1, 2, 3, 4], [10, 20, 30, 40]) == 1.0
    assert kendall_tau([1, 2, 3, 4], [4, 3, 2, 1]) == -1.0
    assert kendall_tau([1, 2, 3], [1, 3, 2]) == pytest.approx(1 / 3)
    assert np.isnan(kendall_tau([1, 1, 1], [1, 2, 3]))
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(50, 9)), rng.normal(size=(50, 9))
    got = kendall_tau(x, y)
    want = [kendalltau(a, b).statistic for a, b in zip(x, y)]
    np.testing.assert_allclose(got, want, atol=1e-12)
    with pytest.raises(ValueError, match="one shape"):
        kendall_tau([1, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="finite"):
        kendall_tau([1, np.nan], [1, 2])


def test_bootstrap_interval_and_paired_difference() -> None:
    rng = np.random.default_rng(2)
    n, r = 12, 400
    truth = np.arange(n, dtype=float)
    good = truth + rng.normal(0, 0.5, size=n)  # ranks members nearly as the outcome
    bad = rng.normal(size=n)  # unrelated
    reps = lambda v: v + rng.normal(0, 0.3, size=(r, n))  # noqa: E731
    online_reps = reps(truth)
    draws = member_draws(n, r, np.random.default_rng(3))
    a = bootstrap_tau(good, truth, reps(good), online_reps, draws)
    b = bootstrap_tau(bad, truth, reps(bad), online_reps, draws)
    assert a["tau"] == pytest.approx(kendalltau(good, truth).statistic)
    assert a["ci"][0] <= a["tau"] <= a["ci"][1] and a["ci"][0] > 0.5
    assert b["ci"][0] < 0 < b["ci"][1] or abs(b["tau"]) < 0.5
    d = tau_difference(a, b)
    assert d["diff"] == pytest.approx(a["tau"] - b["tau"]) and d["ci"][0] > 0 and d["p_greater"] > 0.95
