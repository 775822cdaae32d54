"""Brier score and the fatality-aware weighted Brier score (docs/DESIGN.md section 6, paper section V).

With ``P_j(k)`` the predicted probability of pattern ``j`` in sample ``k``, ``O_j(k)`` the one-hot
outcome of the ground truth ``g_k``, ``N`` (unmasked) samples and ``M`` patterns:

* ``B = 1/(N M) sum_k sum_j (P_j(k) - O_j(k))^2``
* ``G = 1/(N M) sum_k (P_{g_k}(k) - 1)^2``
* ``C = sum_k sum_{j: Cr_j > Cr_g} (Cr_j - Cr_g) / S * P_j^2``      (conservatism)
* ``D = sum_k sum_{j: Cr_j < Cr_g} (Cr_g - Cr_j) / S * P_j^2``      (non-defensiveness)
* ``B_c = D + G + C``

Normalisation (:class:`Normalisation`): ``"global"`` (the paper's) uses
``S = sum_k sum_{j != g_k} |Cr_j(k) - Cr_g(k)|``, so the C and D weights sum to 1 over the test
set; ``"per_sample"`` uses ``S_k = N * sum_{j != g_k} |Cr_j(k) - Cr_g(k)|`` for sample ``k``, so
each sample's weights sum to ``1/N`` (and again to 1 overall); a sample whose patterns all have
the ground truth's criticality has zero weight. Every report names the choice.

Per-sample contributions are designed to sum to the aggregates (masked-out samples contribute 0).
All functions are pure and vectorised; :data:`METRICS` is the registry of metric names.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from merge_env.config import PROB_SUM_TOL

__all__ = [
    "METRICS",
    "METRIC_NAMES",
    "Normalisation",
    "brier_components",
    "brier_decomposition",
    "brier_score",
    "conservatism",
    "fatality_aware_score",
    "ground_truth_score",
    "non_defensiveness",
    "per_sample_metrics",
    "validate_inputs",
]

METRIC_NAMES: tuple[str, ...] = ("B", "G", "C", "D", "Bc")
"""Aggregate keys of :func:`brier_decomposition`, in report order."""



class Normalisation(str, enum.Enum):
    """How the criticality weights of C and D are normalised."""

    GLOBAL = "global"
    """The paper's: one S over the whole test set."""
    PER_SAMPLE = "per_sample"
    """One S_k per sample (times N), so every sample carries the same total weight."""


def validate_inputs(
    probs: ArrayLike,
    gt: ArrayLike,
    criticality: ArrayLike,
    mask: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64], NDArray[np.bool_]]:
    """Check and convert metric inputs.

    Args:
        probs: ``(N, M)`` predicted probabilities, rows non-negative and summing to 1.
        gt: ``(N,)`` integer ground-truth pattern indices in ``0..M-1``.
        criticality: ``(N, M)`` finite, non-negative criticality of each pattern [1/s].
        mask: ``(N,)`` bool, True for samples to score (default: all).

    Returns:
        ``(probs, gt, criticality, mask)`` as float64 / int64 / float64 / bool arrays.

    Raises:
        ValueError: naming the argument, for wrong shapes, NaN / inf, negative probabilities or
            criticalities,
            rows not summing to 1, non-integer or out-of-range ``gt``.
    """
    p = np.asarray(probs, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 2:
        raise ValueError(f"probs: expected shape (N, M) with M >= 2, got {p.shape}")
    n, m = p.shape
    g_raw = np.asarray(gt)
    if g_raw.shape != (n,):
        raise ValueError(f"gt: expected shape ({n},), got {g_raw.shape}")
    cr = np.asarray(criticality, dtype=np.float64)
    if cr.shape != (n, m):
        raise ValueError(f"criticality: expected shape ({n}, {m}), got {cr.shape}")
    msk = np.ones(n, dtype=bool) if mask is None else np.asarray(mask)
    if msk.shape != (n,) or msk.dtype != np.bool_:
        raise ValueError(
            f"mask: expected a boolean array of shape ({n},), got {msk.dtype} {msk.shape}"
        )
    if not np.all(np.isfinite(p)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(p))[0])
        raise ValueError(f"probs: non-finite value at index {bad}")
    if not np.all(np.isfinite(cr)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(cr))[0])
        raise ValueError(f"criticality: non-finite value at index {bad}")
    if np.any(cr < 0):  # a rate [1/s]; a negative one would swap the roles of C and D
        bad = tuple(int(i) for i in np.argwhere(cr < 0)[0])
        raise ValueError(f"criticality: negative value {cr[bad]:.3g} at index {bad} (a rate "
                         "[1/s], >= 0)")
    if np.any(p < -PROB_SUM_TOL):
        bad = tuple(int(i) for i in np.argwhere(p < -PROB_SUM_TOL)[0])
        raise ValueError(f"probs: negative probability {p[bad]:.3g} at index {bad}")
    dev = np.abs(p.sum(axis=1) - 1.0)
    if np.any(dev > PROB_SUM_TOL):
        k = int(np.argmax(dev))
        raise ValueError(
            f"probs: row {k} sums to {p[k].sum():.9g}, not 1 (tolerance {PROB_SUM_TOL})"
        )
    if g_raw.dtype.kind == "f":
        if not np.all(np.isfinite(g_raw)) or np.any(g_raw != np.round(g_raw)):
            raise ValueError("gt: must hold integer pattern indices")
    elif g_raw.dtype.kind not in "iu":
        raise ValueError(f"gt: must hold integer pattern indices, got dtype {g_raw.dtype}")
    g = g_raw.astype(np.int64)
    if n and (g.min() < 0 or g.max() >= m):
        k = int(np.flatnonzero((g < 0) | (g >= m))[0])
        raise ValueError(f"gt: index {int(g[k])} at sample {k} outside 0..{m - 1}")
    return p, g, cr, msk


def _finite_scale(cr: NDArray[np.float64], n: int, m: int) -> float:
    """A power of two (exact) to multiply ``cr`` by so that its differences and their sums over
    N samples and M patterns can neither overflow nor underflow: 1.0 unless ``cr`` is huge or
    tiny. C and D are ratios of
    criticality sums, so they do not depend on the scale."""
    big = float(np.max(np.abs(cr))) if cr.size else 0.0
    if _TINY_CR <= big <= np.finfo(np.float64).max / (4.0 * m * max(n, 1)) or big == 0.0:
        return 1.0
    # max |cr| in [0.5, 1) afterwards (at least 2**-75 for subnormal input, whose factor is
    # capped at 2**1000): huge values cannot overflow, tiny ones no longer make 1 / S infinite
    # (C = inf, D = NaN)
    return float(np.ldexp(1.0, min(-int(np.frexp(big)[1]), 1000)))  # 2**1000: still finite


_TINY_CR = 2.0**-200
"""Below this largest ``|Cr|`` the criticalities are rescaled (:func:`_finite_scale`)."""


def brier_components(
    probs: ArrayLike,
    gt: ArrayLike,
    criticality: ArrayLike,
    *,
    mask: ArrayLike | None = None,
    validate: bool = True,
) -> dict[str, NDArray[np.float64]]:
    """Un-normalised per-sample terms, the building blocks of every metric and the bootstrap.

    Returns:
        ``(N,)`` arrays (zero where masked out): ``b = sum_j (P_j - O_j)^2``,
        ``g = (P_g - 1)^2``, ``c = sum_{Cr_j > Cr_g} (Cr_j - Cr_g) P_j^2``,
        ``d = sum_{Cr_j < Cr_g} (Cr_g - Cr_j) P_j^2``, ``s = sum_{j != g} |Cr_j - Cr_g|`` and
        ``n = 1`` (the sample count), plus ``M`` as a 0-d array under ``m`` and the factor
        ``cr_scale`` (0-d) the criticalities were multiplied by: 1, unless they are so large
        that these sums could overflow (beyond about ``1e300 / (N M)``); then a power of two,
        which leaves every metric unchanged (``c``, ``d`` and ``s`` are in the scaled units).
    """
    if validate:
        p, g, cr, msk = validate_inputs(probs, gt, criticality, mask)
    else:
        p, g, cr = (np.asarray(a) for a in (probs, gt, criticality))
        msk = np.ones(p.shape[0], bool) if mask is None else np.asarray(mask, bool)
    n, m = p.shape
    cr_scale = _finite_scale(cr, n, m)
    if cr_scale != 1.0:
        cr = cr * cr_scale
    rows = np.arange(n)
    pg = p[rows, g]
    sq = p * p
    b = np.maximum(
        sq.sum(axis=1) - 2.0 * pg + 1.0, 0.0
    )  # sum_j P_j^2 - 2 P_g + 1 = sum_j (P_j - O_j)^2
    diff = cr - cr[rows, g][:, None]  # Cr_j - Cr_g (0 at j = g)
    pos = np.maximum(diff, 0.0)  # more critical than the truth
    neg = pos - diff  # less critical: max(Cr_g - Cr_j, 0)
    c = np.einsum("ij,ij->i", pos, sq)
    d = np.einsum("ij,ij->i", neg, sq)
    s = pos.sum(axis=1) + neg.sum(axis=1)
    w = msk.astype(np.float64)
    return {
        "b": b * w,
        "g": (pg - 1.0) ** 2 * w,
        "c": c * w,
        "d": d * w,
        "s": s * w,
        "n": w,
        "m": np.asarray(float(m)),
        "cr_scale": np.asarray(cr_scale),
    }


def per_sample_metrics(
    comp: Mapping[str, NDArray[np.float64]], normalisation: Normalisation
) -> dict[str, NDArray[np.float64]]:
    """Per-sample contributions ``{B, G, C, D, Bc: (N,)}`` from :func:`brier_components` terms."""
    n_eff = comp["n"].sum()
    m = float(comp["m"])
    scale = 1.0 / (n_eff * m) if n_eff > 0 else 0.0
    out = {"B": comp["b"] * scale, "G": comp["g"] * scale}
    if normalisation is Normalisation.GLOBAL:
        s_tot = comp["s"].sum()
        inv = 1.0 / s_tot if s_tot > 0 else 0.0
        out["C"], out["D"] = comp["c"] * inv, comp["d"] * inv
    else:
        s = comp["s"]
        inv = np.divide(1.0, s * n_eff, out=np.zeros_like(s), where=(s > 0) & (n_eff > 0))
        out["C"], out["D"] = comp["c"] * inv, comp["d"] * inv
    out["Bc"] = out["G"] + out["C"] + out["D"]
    return out


def brier_decomposition(
    probs: ArrayLike,
    gt: ArrayLike,
    criticality: ArrayLike,
    *,
    normalisation: str | Normalisation = "global",
    mask: ArrayLike | None = None,
) -> dict[str, Any]:
    """All metrics: B, G, C, D, B_c (aggregates) plus per-sample contributions.

    Args:
        probs: ``(N, M)`` predicted probabilities (rows non-negative, summing to 1).
        gt: ``(N,)`` ground-truth pattern indices.
        criticality: ``(N, M)`` criticality Cr of every pattern [1/s].
        normalisation: ``"global"`` (the paper's S) or ``"per_sample"``.
        mask: ``(N,)`` bool, False for samples to leave out (invalid samples).

    Returns:
        A dict with float aggregates ``B, G, C, D, Bc``, ``n_samples`` (unmasked count),
        ``normalisation`` (its name), ``S`` (the global normaliser [1/s]; ``inf`` when it is
        beyond the float range, which leaves the other values finite), and ``per_sample``: a dict of
        ``(N,)`` arrays per metric that sum to the aggregates (0 where masked out).

    Raises:
        ValueError: on invalid inputs (see :func:`validate_inputs`) or normalisation, or when
            no sample is left to score (empty input, every sample masked out).
    """
    try:
        norm = Normalisation(normalisation)
    except ValueError:
        raise ValueError(
            f"normalisation: must be one of {[x.value for x in Normalisation]}, got {normalisation!r}"
        ) from None
    comp = brier_components(probs, gt, criticality, mask=mask)
    if not comp["n"].sum() > 0:
        raise ValueError(
            "brier_decomposition: no samples to score "
            + ("(every sample is masked out)" if comp["n"].size else "(empty input)")
        )
    per = per_sample_metrics(comp, norm)
    out: dict[str, Any] = {k: float(per[k].sum()) for k in METRIC_NAMES}
    with np.errstate(over="ignore"):  # S itself may lie beyond the float range
        s_total = float(comp["s"].sum() / comp["cr_scale"])
    out.update(
        n_samples=int(comp["n"].sum()),
        normalisation=norm.value,
        S=s_total,
        per_sample=per,
    )
    return out


def _metric(name: str) -> Callable[..., float]:
    def f(
        probs: ArrayLike,
        gt: ArrayLike,
        criticality: ArrayLike | None = None,
        *,
        normalisation: str | Normalisation = "global",
        mask: ArrayLike | None = None,
    ) -> float:
        p = np.asarray(probs, dtype=np.float64)
        cr = np.zeros_like(p) if criticality is None else criticality
        return float(brier_decomposition(p, gt, cr, normalisation=normalisation, mask=mask)[name])

    return f


brier_score = _metric("B")
brier_score.__doc__ = "Brier score B of ``probs (N, M)`` against ``gt (N,)`` (criticality unused)."
ground_truth_score = _metric("G")
ground_truth_score.__doc__ = "Ground-truth part G of the fatality-aware score."
conservatism = _metric("C")
conservatism.__doc__ = "Conservatism C: weighted squared probabilities of more critical patterns."
non_defensiveness = _metric("D")
non_defensiveness.__doc__ = (
    "Non-defensiveness D: weighted squared probabilities of less critical patterns."
)
fatality_aware_score = _metric("Bc")
fatality_aware_score.__doc__ = "Fatality-aware weighted Brier score B_c = G + C + D."

METRICS: dict[str, Callable[..., float]] = {
    "B": brier_score,
    "G": ground_truth_score,
    "C": conservatism,
    "D": non_defensiveness,
    "Bc": fatality_aware_score,
}
"""Registry: metric name -> ``f(probs, gt, criticality, *, normalisation, mask) -> float``."""
