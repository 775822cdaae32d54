"""Bootstrap confidence intervals of the metrics, resampled by **case** (never by frame).

Samples of one case are strongly correlated, so the bootstrap draws whole cases with replacement.
It is vectorised: the per-sample terms of :func:`eval.metrics.brier_components` are summed per
case with ``np.bincount``, each bootstrap replicate is a vector of case multiplicities (drawn in
one go with a seeded generator), and every metric of every replicate is a ratio of weighted sums
``W @ per_case_sums``. The same seed gives bit-identical intervals.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from statistics import NormalDist
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from eval.metrics import METRIC_NAMES, Normalisation, brier_components, per_sample_metrics

__all__ = [
    "bootstrap_ci",
    "bootstrap_metrics",
    "case_multiplicities",
    "case_sums",
    "metrics_from_case_sums",
    "paired_differences",
    "paired_ratio_bootstrap",
    "ratio_bootstrap",
    "weighted_median_bootstrap",
    "wilson_interval",
]


def case_multiplicities(
    n_cases: int, n_boot: int, rng: np.random.Generator, chunk: int = 256
) -> NDArray[np.float64]:
    """``(n_boot, n_cases)`` counts of each case in each bootstrap replicate (rows sum to n_cases)."""
    out = np.empty((n_boot, n_cases), dtype=np.float64)
    for lo in range(0, n_boot, chunk):
        hi = min(lo + chunk, n_boot)
        draws = rng.integers(0, n_cases, size=(hi - lo, n_cases))
        flat = draws + (np.arange(hi - lo) * n_cases)[:, None]
        out[lo:hi] = np.bincount(flat.ravel(), minlength=(hi - lo) * n_cases).reshape(
            hi - lo, n_cases
        )
    return out


def metrics_from_case_sums(
    sums: NDArray[np.float64], weights: NDArray[np.float64], m: int, normalisation: Normalisation
) -> dict[str, NDArray[np.float64]]:
    """Metrics of weighted case sets.

    Args:
        sums: ``(n_cases, 8)`` per-case sums of ``b, g, c, d, s, n, cq, dq`` where ``cq``, ``dq`` are the
            per-sample-normalised ``c/s`` and ``d/s`` (columns 6, 7).
        weights: ``(R, n_cases)`` case multiplicities.
        m: number of patterns.
        normalisation: global or per-sample.

    Returns:
        ``{metric: (R,)}`` for ``B, G, C, D, Bc``.
    """
    tot = weights @ sums  # (R, 8)
    n = tot[:, 5]
    with np.errstate(divide="ignore", invalid="ignore"):
        b = tot[:, 0] / (n * m)
        g = tot[:, 1] / (n * m)
        if normalisation is Normalisation.GLOBAL:
            s = tot[:, 4]
            c = np.where(s > 0, tot[:, 2] / s, 0.0)
            d = np.where(s > 0, tot[:, 3] / s, 0.0)
        else:
            c, d = tot[:, 6] / n, tot[:, 7] / n
    return {"B": b, "G": g, "C": c, "D": d, "Bc": g + c + d}


def case_sums(
    probs: ArrayLike, gt: ArrayLike, criticality: ArrayLike, case_ids: ArrayLike,
    mask: ArrayLike | None,
) -> tuple[dict[str, Any], NDArray[np.float64], int]:
    """Per-sample components, their ``(n_cases, 8)`` per-case sums (cases in sorted-id order) and
    the number of cases."""
    comp = brier_components(probs, gt, criticality, mask=mask)
    n = comp["n"].shape[0]
    ids = np.asarray(case_ids)
    if ids.shape != (n,):
        raise ValueError(f"case_ids: expected shape ({n},), got {ids.shape}")
    keep = comp["n"] > 0
    _, inv = np.unique(ids[keep], return_inverse=True)
    n_cases = int(inv.max()) + 1 if inv.size else 0
    if n_cases == 0:
        raise ValueError("bootstrap_metrics: no (unmasked) samples to resample")
    s = comp["s"][keep]
    with np.errstate(divide="ignore", invalid="ignore"):
        cq = np.where(s > 0, comp["c"][keep] / s, 0.0)
        dq = np.where(s > 0, comp["d"][keep] / s, 0.0)
    cols = [comp[k][keep] for k in ("b", "g", "c", "d", "s", "n")] + [cq, dq]
    sums = np.stack([np.bincount(inv, weights=c, minlength=n_cases) for c in cols], axis=1)
    return comp, sums, n_cases


def bootstrap_metrics(
    probs: ArrayLike,
    gt: ArrayLike,
    criticality: ArrayLike,
    case_ids: ArrayLike,
    *,
    n_boot: int = 1000,
    level: float = 0.95,
    seed: int | np.random.Generator = 0,
    normalisation: str | Normalisation = "global",
    mask: ArrayLike | None = None,
) -> dict[str, Any]:
    """Point estimates and percentile bootstrap confidence intervals, resampling cases.

    Args:
        probs: ``(N, M)`` predicted probabilities.
        gt: ``(N,)`` ground-truth pattern indices.
        criticality: ``(N, M)`` criticality [1/s].
        case_ids: ``(N,)`` case identifier of each sample (any hashable dtype: str, int).
        n_boot: number of bootstrap replicates (>= 1).
        level: confidence level of the two-sided percentile interval, in (0, 1).
        seed: seed or generator; the same seed gives the same intervals.
        normalisation: ``"global"`` or ``"per_sample"`` (see :mod:`eval.metrics`).
        mask: ``(N,)`` bool, False for samples to leave out.

    Returns:
        A dict with keys ``point`` (metric -> float), ``ci`` (metric -> ``(lo, hi)``), ``std``
        (metric -> float), ``n_boot``, ``level``, ``n_cases``, ``n_samples`` and
        ``normalisation``; the point estimates equal
        :func:`eval.metrics.brier_decomposition`'s.

    Raises:
        ValueError: on invalid inputs, ``n_boot < 1``, ``level`` outside (0, 1), or mismatching
            ``case_ids``.
    """
    if not isinstance(n_boot, (int, np.integer)) or n_boot < 1:
        raise ValueError(f"n_boot: must be a positive integer, got {n_boot!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: must lie in (0, 1), got {level}")
    norm = Normalisation(normalisation)
    comp, sums, n_cases = case_sums(probs, gt, criticality, case_ids, mask)
    m = int(comp["m"])
    rng = np.random.default_rng(seed)
    w = case_multiplicities(n_cases, int(n_boot), rng)
    reps = metrics_from_case_sums(sums, w, m, norm)
    per = per_sample_metrics(comp, norm)
    alpha = (1.0 - level) / 2.0
    ci, std = {}, {}
    for k in METRIC_NAMES:
        lo, hi = np.quantile(reps[k], [alpha, 1.0 - alpha])
        ci[k] = (float(lo), float(hi))
        std[k] = float(np.std(reps[k], ddof=1)) if n_boot > 1 else 0.0
    return {
        "point": {k: float(per[k].sum()) for k in METRIC_NAMES},
        "ci": ci,
        "std": std,
        "n_boot": int(n_boot),
        "level": float(level),
        "n_cases": n_cases,
        "n_samples": int(comp["n"].sum()),
        "normalisation": norm.value,
    }


def bootstrap_ci(
    probs: ArrayLike, gt: ArrayLike, criticality: ArrayLike, case_ids: ArrayLike, **kwargs: Any
) -> dict[str, tuple[float, float]]:
    """Only the intervals ``{metric: (lo, hi)}`` of :func:`bootstrap_metrics` (same arguments:
    ``n_boot``, ``level``, ``seed``, ``normalisation``, ``mask``)."""
    return bootstrap_metrics(probs, gt, criticality, case_ids, **kwargs)["ci"]


def paired_differences(
    probs: Mapping[str, ArrayLike],
    gt: ArrayLike,
    criticality: ArrayLike,
    case_ids: ArrayLike,
    *,
    metrics: Sequence[str] = ("B", "Bc"),
    n_boot: int = 1000,
    level: float = 0.95,
    seed: int | np.random.Generator = 0,
    normalisation: str | Normalisation = "global",
) -> dict[str, dict[str, dict[str, Any]]]:
    """Differences of metrics between every pair of predictors, with a **paired** bootstrap by case.

    All predictors are scored on the same samples; each replicate draws one case multiplicity
    vector and applies it to every predictor, so the interval of ``metric(a) - metric(b)`` keeps
    the correlation between the two (much narrower than comparing two separate intervals).

    Args:
        probs: ``{name: (N, M) probabilities}`` on the same samples, at least two.
        gt, criticality, case_ids: as for :func:`bootstrap_metrics`.
        metrics: metrics to difference (of ``B G C D Bc``).
        n_boot, level, seed, normalisation: as for :func:`bootstrap_metrics`.

    Returns:
        ``{"a - b": {metric: {"diff": float, "ci": (lo, hi), "p_a_better": float}}}`` for every
        pair ``a`` before ``b`` in ``probs`` order; ``p_a_better`` is the share of replicates in
        which ``a`` scores lower (better) than ``b``.
    """
    if len(probs) < 2:
        raise ValueError(f"paired_differences: needs at least two predictors, got {list(probs)}")
    norm = Normalisation(normalisation)
    names = list(probs)
    sums, m = {}, 0
    for name in names:
        comp, sums[name], n_cases = case_sums(probs[name], gt, criticality, case_ids, None)
        m = int(comp["m"])
    rng = np.random.default_rng(seed)
    w = np.concatenate([np.ones((1, n_cases)), case_multiplicities(n_cases, int(n_boot), rng)])
    reps = {name: metrics_from_case_sums(sums[name], w, m, norm) for name in names}
    alpha = (1.0 - level) / 2.0
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            row = {}
            for k in metrics:
                d = reps[a][k] - reps[b][k]
                lo, hi = np.quantile(d[1:], [alpha, 1.0 - alpha])
                row[k] = {"diff": float(d[0]), "ci": (float(lo), float(hi)),
                          "p_a_better": float(np.mean(d[1:] < 0))}
            out[f"{a} - {b}"] = row
    return out


# ----------------------------------------------------------------------------- rates and clusters
def wilson_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float] | None:
    """Wilson score interval of a binomial rate ``k / n`` (``None`` when ``n = 0``): it stays in
    ``[0, 1]`` and is not degenerate at 0 or ``n`` successes (0 of 1,000 gives ``(0, 0.0038)``)."""
    if n <= 0:
        return None
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval: need 0 <= k <= n, got k={k}, n={n}")
    z = NormalDist().inv_cdf(0.5 + level / 2.0)
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, float(mid - half)), min(1.0, float(mid + half)))


def _ratio(w: NDArray[np.float64], num: NDArray[np.float64], den: NDArray[np.float64]) -> NDArray[np.float64]:
    top, bot = w @ num, w @ den
    return np.divide(top, bot, out=np.full(top.shape, np.nan), where=bot > 0)


def _interval(reps: NDArray[np.float64], level: float) -> tuple[float, float] | None:
    r = reps[np.isfinite(reps)]
    if r.size == 0:
        return None
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(r, [alpha, 1.0 - alpha])
    return (float(lo), float(hi))


def ratio_bootstrap(
    num: ArrayLike, den: ArrayLike, *, n_boot: int = 1000, level: float = 0.95, seed: int = 0
) -> tuple[float | None, tuple[float, float] | None]:
    """A ratio of sums over clusters (e.g. episodes) with a bootstrap interval by cluster.

    Args:
        num, den: ``(C,)`` per-cluster sums, e.g. the avoidable decisions and all decisions of
            each episode (a decision rate), or ``time_to_merge * merged`` and ``merged`` (the
            mean time to merge).

    Returns:
        ``(sum(num) / sum(den), (lo, hi))``, ``(None, None)`` when ``sum(den) = 0``; replicates
        whose ``den`` sums to 0 are left out of the interval.
    """
    a, b = np.asarray(num, np.float64), np.asarray(den, np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"ratio_bootstrap: num {a.shape} and den {b.shape} must be the same (C,)")
    if a.size == 0 or b.sum() <= 0:
        return None, None
    w = case_multiplicities(a.size, int(n_boot), np.random.default_rng(seed))
    return float(a.sum() / b.sum()), _interval(_ratio(w, a, b), level)


def paired_ratio_bootstrap(
    num_a: ArrayLike, den_a: ArrayLike, num_b: ArrayLike, den_b: ArrayLike, *,
    n_boot: int = 1000, level: float = 0.95, seed: int = 0,
) -> dict[str, Any] | None:
    """The difference ``a - b`` of two ratios of sums over the **same** clusters (e.g. two
    predictors on shared episodes), with a paired bootstrap: each replicate draws one cluster
    multiplicity vector for both.

    Returns:
        ``{"diff", "ci", "p_a_lower", "n"}`` (``p_a_lower``: share of replicates with ``a < b``),
        or ``None`` when a ratio is undefined.
    """
    arrs = [np.asarray(x, np.float64) for x in (num_a, den_a, num_b, den_b)]
    if len({x.shape for x in arrs}) != 1 or arrs[0].ndim != 1:
        raise ValueError("paired_ratio_bootstrap: all four arrays must be the same (C,)")
    if arrs[0].size == 0 or arrs[1].sum() <= 0 or arrs[3].sum() <= 0:
        return None
    w = np.concatenate([np.ones((1, arrs[0].size)),
                        case_multiplicities(arrs[0].size, int(n_boot), np.random.default_rng(seed))])
    d = _ratio(w, arrs[0], arrs[1]) - _ratio(w, arrs[2], arrs[3])
    rest = d[1:][np.isfinite(d[1:])]
    return {"diff": float(d[0]), "ci": _interval(d[1:], level),
            "p_a_lower": float(np.mean(rest < 0)) if rest.size else None, "n": int(arrs[0].size)}


def weighted_median_bootstrap(
    values: ArrayLike, *, n_boot: int = 1000, level: float = 0.95, seed: int = 0
) -> tuple[float | None, tuple[float, float] | None]:
    """The median of one value per cluster with a bootstrap interval by cluster
    (``(None, None)`` for no values)."""
    v = np.sort(np.asarray(values, np.float64))
    if v.size == 0:
        return None, None
    w = case_multiplicities(v.size, int(n_boot), np.random.default_rng(seed))
    cum = np.cumsum(w, axis=1)
    idx = np.argmax(cum >= 0.5 * cum[:, -1:], axis=1)
    return float(np.median(v)), _interval(v[idx], level)
