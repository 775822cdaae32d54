"""Metric validity (docs/DESIGN.md section 10b): rank agreement between offline metrics and
online outcomes across predictors, with bootstrap intervals.

:func:`kendall_tau` is Kendall's tau-b (the tie-corrected one, as ``scipy.stats.kendalltau``'s
default), vectorised over any leading axes so that thousands of bootstrap replicates are one
call. :func:`bootstrap_tau` takes the replicates of both sides: the study recomputes every
member's offline metric on resampled test cases and its online outcome on resampled scenarios,
then resamples the members themselves; tau of each replicate gives the interval, and the same
replicates give paired differences of two taus (:func:`tau_difference`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["bootstrap_tau", "kendall_tau", "member_draws", "percentile_interval", "tau_difference"]


def kendall_tau(x: ArrayLike, y: ArrayLike) -> NDArray[np.float64] | float:
    """Kendall's tau-b of ``x`` and ``y`` along the last axis.

    ``tau_b = S / sqrt((n0 - n1) (n0 - n2))`` with ``S`` the concordant minus discordant pairs,
    ``n0 = n (n - 1) / 2`` and ``n1``, ``n2`` the pairs tied in ``x`` and in ``y``.

    Args:
        x, y: ``(..., n)`` arrays of the same shape (``n >= 2``), finite.

    Returns:
        ``(...)`` taus (a float for 1-d input); NaN where either side is constant.

    Raises:
        ValueError: shapes differ, fewer than 2 values, or non-finite values.
    """
    a = np.asarray(x, dtype=np.float64)
    b = np.asarray(y, dtype=np.float64)
    if a.shape != b.shape or a.ndim < 1 or a.shape[-1] < 2:
        raise ValueError(f"kendall_tau: need two (..., n >= 2) arrays of one shape, got {a.shape}, {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("kendall_tau: values must be finite")
    i, j = np.triu_indices(a.shape[-1], k=1)
    sa = np.sign(a[..., i] - a[..., j])
    sb = np.sign(b[..., i] - b[..., j])
    s = np.sum(sa * sb, axis=-1)
    den = np.sqrt(np.sum(sa * sa, axis=-1) * np.sum(sb * sb, axis=-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        tau = np.where(den > 0, s / np.where(den > 0, den, 1.0), np.nan)
    return float(tau) if tau.ndim == 0 else tau


def member_draws(n_members: int, n_boot: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """``(n_boot, n_members)`` member indices drawn with replacement (one row per replicate)."""
    return rng.integers(0, n_members, size=(n_boot, n_members))


def percentile_interval(values: ArrayLike, level: float = 0.95) -> tuple[float, float]:
    """The central ``level`` percentile interval of bootstrap values (NaN ones left out; NaN
    bounds when none is left)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (float("nan"), float("nan"))
    lo, hi = np.quantile(v, [(1 - level) / 2, (1 + level) / 2])
    return (float(lo), float(hi))


def bootstrap_tau(
    offline: ArrayLike, online: ArrayLike, offline_reps: ArrayLike, online_reps: ArrayLike,
    draws: ArrayLike, *, level: float = 0.95,
) -> dict[str, Any]:
    """Kendall's tau between one offline metric and one online outcome across members, with a
    bootstrap interval.

    Args:
        offline, online: ``(n,)`` point values per member.
        offline_reps, online_reps: ``(R, n)`` the same on each bootstrap replicate of the test
            cases and of the scenarios (rows: replicates).
        draws: ``(R, n)`` member indices of each replicate (:func:`member_draws`).
        level: confidence level.

    Returns:
        ``{"tau": point tau, "ci": [lo, hi], "replicates": (R,) taus}`` (NaN replicates, where a
        resampled side is constant, are left out of the interval).
    """
    d = np.asarray(draws, dtype=np.int64)
    xr = np.take_along_axis(np.asarray(offline_reps, dtype=np.float64), d, axis=1)
    yr = np.take_along_axis(np.asarray(online_reps, dtype=np.float64), d, axis=1)
    reps = np.asarray(kendall_tau(xr, yr), dtype=np.float64)
    return {"tau": kendall_tau(offline, online), "ci": list(percentile_interval(reps, level)),
            "replicates": reps}


def tau_difference(a: dict[str, Any], b: dict[str, Any], *, level: float = 0.95) -> dict[str, Any]:
    """``tau_a - tau_b`` of two :func:`bootstrap_tau` results computed on the same replicates
    (paired), with its interval and the share of replicates in which ``tau_a > tau_b``."""
    diff = np.asarray(a["replicates"]) - np.asarray(b["replicates"])
    ok = np.isfinite(diff)
    return {
        "diff": float(a["tau"] - b["tau"]),
        "ci": list(percentile_interval(diff, level)),
        "p_greater": float(np.mean(diff[ok] > 0)) if ok.any() else float("nan"),
    }
