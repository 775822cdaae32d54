"""Analysis plots (matplotlib, object-oriented API, no pyplot state, Agg-rendered files).

* :func:`plot_xt`: x-t diagram of one sample: host plan and history, target history, the ``M``
  prototypes (optionally with a predictor's probabilities in the legend), the real target future
  and the merging point, like the seed paper's prototype figure.
* :func:`plot_probability_vs_criticality`: predicted probability against criticality around the
  ground truth for one sample and one or more predictors, shading the conservative (more
  critical) and non-defensive (less critical) sides, like the paper's illustration.
* :func:`plot_reliability`: reliability diagram over all (sample, pattern) pairs.

Every function takes arrays or a :class:`merge_env.samples.SampleBatch`, draws into ``ax`` if
given (else a new figure), saves to ``path`` if given, and returns the Figure.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from merge_env.config import Role
from merge_env.samples import SampleBatch

__all__ = ["plot_probability_vs_criticality", "plot_reliability", "plot_xt", "reliability_curve"]

_COLORS = ("#1b9e77", "#66a61e", "#e6ab02", "#d95f02", "#7570b3", "#e7298a", "#a6761d")


def _figure(ax: Axes | None, figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figsize, dpi=100)
    return fig, fig.add_subplot(1, 1, 1)


def _save(fig: Figure, path: str | Path | None) -> None:
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, bbox_inches="tight")


def plot_xt(
    samples: SampleBatch,
    index: int = 0,
    *,
    probs: ArrayLike | None = None,
    predictor_name: str | None = None,
    ax: Axes | None = None,
    path: str | Path | None = None,
) -> Figure:
    """x-t diagram of sample ``index``: time relative to the prediction instant (s) vs x (m).

    Args:
        samples: labelled samples.
        index: which sample.
        probs: optional ``(M,)`` predicted probabilities, shown in the legend.
        predictor_name: name shown in the title with the probabilities.
        ax: axes to draw into; path: file to save (PNG, SVG, ...).

    Returns:
        The Figure.
    """
    if not 0 <= index < samples.n_samples:
        raise ValueError(f"index: {index} outside 0..{samples.n_samples - 1}")
    q = samples.queries
    m, t = q.n_patterns, q.horizon_steps
    if probs is not None:
        probs = np.asarray(probs, dtype=np.float64)
        if probs.shape != (m,):
            raise ValueError(f"probs: expected shape ({m},), got {probs.shape}")
    dt = q.dt
    hist = q.history[index]
    h1 = hist.shape[1]
    th = np.arange(-(h1 - 1), 1) * dt
    tf = np.arange(1, t + 1) * dt
    fig, ax = _figure(ax, (7.0, 4.5))
    ax.plot(th, hist[Role.HOST, :, 0], color="0.2", lw=2, label="host history")
    ax.plot(tf, q.host_plan[index, :, 0], color="0.2", lw=2, ls=":", label="host plan")
    ax.plot(th, hist[Role.TARGET, :, 0], color="#1f78b4", lw=2, label="target history")
    gt = int(samples.gt[index])
    for j, name in enumerate(q.pattern_names):
        lab = f"{name} (Cr {q.criticality[index, j]:.2f})"
        if probs is not None:
            lab += f", P = {probs[j]:.2f}"
        if j == gt:
            lab += "  [gt]"
        ax.plot(
            tf, q.prototypes[index, j], color=_COLORS[j % len(_COLORS)],
            lw=2.5 if j == gt else 1.5, ls="--" if q.infeasible[index, j] else "-", label=lab,
        )  # fmt: skip
    ax.plot(tf, samples.target_future[index, :, 0], color="k", lw=1.2, ls="-.", label="target real future")
    ax.axhline(q.merge_point[index], color="#e31a1c", lw=0.8, ls=":", label="merging point")
    ax.axvline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel("time relative to prediction instant [s]")
    ax.set_ylabel("longitudinal position x [m]")
    title = f"{samples.case_id[index]} frame {int(samples.frame[index])}"
    if predictor_name:
        title += f" - {predictor_name}"
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left")
    _save(fig, path)
    return fig


def plot_probability_vs_criticality(
    probs: ArrayLike | Mapping[str, ArrayLike],
    criticality: ArrayLike,
    gt: int,
    *,
    pattern_names: Sequence[str] | None = None,
    ax: Axes | None = None,
    path: str | Path | None = None,
) -> Figure:
    """Predicted probability against criticality around the ground truth, for one sample.

    Args:
        probs: ``(M,)`` probabilities, ``(K, M)`` for K predictors, or ``{name: (M,)}``.
        criticality: ``(M,)`` criticality of the patterns [1/s].
        gt: ground-truth pattern index.
        pattern_names: optional ``M`` names annotated at the points.
        ax: axes; path: file to save.

    Returns:
        The Figure. Mass right of the ground truth is conservative, left of it non-defensive.
    """
    cr = np.asarray(criticality, dtype=np.float64)
    if cr.ndim != 1:
        raise ValueError(f"criticality: expected shape (M,), got {cr.shape}")
    m = cr.shape[0]
    if isinstance(probs, Mapping):
        names = list(probs)
        mat = np.stack([np.asarray(probs[k], dtype=np.float64) for k in names])
    else:
        mat = np.atleast_2d(np.asarray(probs, dtype=np.float64))
        names = [f"forecast {i + 1}" for i in range(mat.shape[0])]
    if mat.shape[1] != m:
        raise ValueError(f"probs: expected {m} patterns, got shape {mat.shape}")
    if not 0 <= gt < m:
        raise ValueError(f"gt: {gt} outside 0..{m - 1}")
    order = np.argsort(cr, kind="stable")
    fig, ax = _figure(ax, (6.0, 4.0))
    lo, hi = float(cr.min()), float(cr.max())
    pad = 0.05 * max(hi - lo, 1e-3)
    ax.axvspan(lo - pad, cr[gt], color="#fb9a99", alpha=0.25, label="non-defensive side")
    ax.axvspan(cr[gt], hi + pad, color="#a6cee3", alpha=0.25, label="conservative side")
    ax.axvline(cr[gt], color="k", lw=1.2, label="ground truth")
    for i, (name, row) in enumerate(zip(names, mat)):
        ax.plot(cr[order], row[order], marker="o", color=_COLORS[i % len(_COLORS)], label=name)
    if pattern_names is not None:
        for j, n in enumerate(pattern_names):
            ax.annotate(n, (cr[j], 0), textcoords="offset points", xytext=(0, -12),
                        ha="center", fontsize=7)  # fmt: skip
    ax.set_xlim(lo - pad, hi + pad)
    ax.set_ylim(-0.08, 1.02)
    ax.set_xlabel("criticality Cr = 1/TTC [1/s]")
    ax.set_ylabel("predicted probability")
    ax.legend(fontsize=7)
    _save(fig, path)
    return fig


def reliability_curve(
    probs: ArrayLike, gt: ArrayLike, n_bins: int = 10
) -> dict[str, Any]:
    """Binned predicted probability vs observed frequency over all (sample, pattern) pairs.

    Returns:
        ``{"edges" (n_bins+1,), "mean_pred" (n_bins,), "freq" (n_bins,), "count" (n_bins,)}``;
        empty bins hold NaN.
    """
    p = np.asarray(probs, dtype=np.float64)
    g = np.asarray(gt, dtype=np.int64)
    if p.ndim != 2 or g.shape != (p.shape[0],):
        raise ValueError(f"probs (N, M) and gt (N,) disagree: {p.shape}, {g.shape}")
    if n_bins < 1:
        raise ValueError(f"n_bins: must be >= 1, got {n_bins}")
    o = np.zeros_like(p)
    o[np.arange(p.shape[0]), g] = 1.0
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    b = np.clip(np.digitize(p.ravel(), edges[1:-1]), 0, n_bins - 1)
    cnt = np.bincount(b, minlength=n_bins).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mp = np.bincount(b, weights=p.ravel(), minlength=n_bins) / cnt
        fr = np.bincount(b, weights=o.ravel(), minlength=n_bins) / cnt
    return {"edges": edges, "mean_pred": mp, "freq": fr, "count": cnt}


def plot_reliability(
    probs: ArrayLike | Mapping[str, ArrayLike],
    gt: ArrayLike,
    *,
    n_bins: int = 10,
    ax: Axes | None = None,
    path: str | Path | None = None,
) -> Figure:
    """Reliability diagram: observed frequency vs mean predicted probability per bin.

    Args:
        probs: ``(N, M)`` probabilities, or ``{predictor name: (N, M)}``.
        gt: ``(N,)`` ground-truth indices.
        n_bins: number of equal-width probability bins.
        ax: axes; path: file to save.

    Returns:
        The Figure.
    """
    items = dict(probs) if isinstance(probs, Mapping) else {"forecast": probs}
    fig, ax = _figure(ax, (4.8, 4.5))
    ax.plot([0, 1], [0, 1], color="0.5", ls="--", lw=1, label="perfectly reliable")
    for i, (name, p) in enumerate(items.items()):
        rc = reliability_curve(p, gt, n_bins)
        ok = rc["count"] > 0
        ax.plot(rc["mean_pred"][ok], rc["freq"][ok], marker="o", color=_COLORS[i % len(_COLORS)], label=name)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("predicted probability")
    ax.set_ylabel("observed frequency")
    ax.legend(fontsize=7)
    _save(fig, path)
    return fig
