"""Analysis plots (matplotlib, object-oriented API, no pyplot state, Agg-rendered files).

* :func:`plot_xt`: x-t diagram of one sample: host plan and history, target history, the ``M``
  prototypes (optionally with a predictor's probabilities in the legend), the real target future
  and the merging point, like the seed paper's prototype figure.
* :func:`plot_probability_vs_criticality`: predicted probability against criticality around the
  ground truth for one sample and one or more predictors, shading the conservative (more
  critical) and non-defensive (less critical) sides, like the paper's illustration.
* :func:`plot_reliability`: reliability diagram over all (sample, pattern) pairs.
* :func:`plot_metric_vs_outcome`: the metric-validity grid of a study (:mod:`eval.study`): one
  panel per offline metric x online outcome, one point per predictor with both intervals, and
  Kendall's tau in the panel title.
* :func:`plot_merge_stats`: ECDFs of merge statistics (:mod:`merge_env.data.stats`) against a
  reference's samples or quantiles.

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
from merge_env.data.stats import QUANTILES
from merge_env.envs.render import role_color_hex
from merge_env.samples import SampleBatch

__all__ = [
    "plot_merge_stats",
    "plot_metric_vs_outcome",
    "plot_probability_vs_criticality",
    "plot_reliability",
    "plot_xt",
    "plot_xt_sample",
    "reliability_curve",
]

_COLORS = ("#1b9e77", "#66a61e", "#e6ab02", "#d95f02", "#7570b3", "#e7298a", "#a6761d")


def _figure(ax: Axes | None, figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figsize, dpi=100)
    return fig, fig.add_subplot(1, 1, 1)


def _finish(fig: Figure, ax: Any, title: str | None, path: str | Path | None) -> Figure:
    """Title (if any), a small legend, save (if ``path``); returns ``fig``."""
    if title:
        ax.set_title(title)
    ax.legend(fontsize=7)
    _save(fig, path)
    return fig


def _save(fig: Figure, path: str | Path | None) -> None:
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, bbox_inches="tight")


def plot_xt(
    samples: SampleBatch,
    index: int = 0,
    *,
    probs: ArrayLike | Mapping[str, ArrayLike] | None = None,
    predictor_name: str | None = None,
    title: str | None = None,
    ax: Axes | None = None,
    path: str | Path | None = None,
) -> Figure:
    """x-t diagram of sample ``index``: time relative to the prediction instant (s) vs x (m).

    Args:
        samples: labelled samples.
        index: which sample.
        probs: optional ``(M,)`` predicted probabilities, or ``{predictor: (M,)}``, shown in the
            legend (``P = p1 / p2 / ...`` in the mapping's order).
        title: optional title (default: case id and frame).
        predictor_name: name shown in the title with the probabilities.
        ax: axes to draw into; path: file to save (PNG, SVG, ...).

    Returns:
        The Figure.
    """
    if not 0 <= index < samples.n_samples:
        raise ValueError(f"index: {index} outside 0..{samples.n_samples - 1}")
    q = samples.queries
    m, t = q.n_patterns, q.horizon_steps
    pmat, pnames = None, []
    if probs is not None:
        if isinstance(probs, Mapping):
            pnames = list(probs)
            pmat = np.stack([np.asarray(probs[k], dtype=np.float64).reshape(-1) for k in pnames])
        else:
            pmat = np.asarray(probs, dtype=np.float64).reshape(1, -1)
        if pmat.shape[1] != m:
            raise ValueError(
                f"probs: expected {m} probabilities per predictor, got {pmat.shape[1]}"
            )
    dt = q.dt
    hist = q.history[index]
    h1 = hist.shape[1]
    th = np.arange(-(h1 - 1), 1) * dt
    tf = np.arange(1, t + 1) * dt
    fig, ax = _figure(ax, (7.0, 4.5))
    host, target = role_color_hex("host"), role_color_hex("target")
    ax.plot(th, hist[Role.HOST, :, 0], color=host, lw=2, label="host history")
    ax.plot(tf, q.host_plan[index, :, 0], color=host, lw=2, ls=":", label="host plan")
    ax.plot(th, hist[Role.TARGET, :, 0], color=target, lw=2, label="target history")
    gt = int(samples.gt[index])
    for j, name in enumerate(q.pattern_names):
        lab = f"{name} (Cr {q.criticality[index, j]:.2f})"
        if pmat is not None:
            lab += ", P = " + " / ".join(f"{v:.2f}" for v in pmat[:, j])
        if j == gt:
            lab += "  [gt]"
        ax.plot(
            tf, q.prototypes[index, j], color=_COLORS[j % len(_COLORS)],
            lw=2.5 if j == gt else 1.5, ls="--" if q.infeasible[index, j] else "-", label=lab,
        )  # fmt: skip
    ax.plot(
        tf,
        samples.target_future[index, :, 0],
        color="k",
        lw=1.2,
        ls="-.",
        label="target real future",
    )
    ax.axhline(q.merge_point[index], color="0.3", lw=0.8, ls=":", label="merging point")
    ax.axvline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel("time relative to prediction instant [s]")
    ax.set_ylabel("longitudinal position x [m]")
    if title is None:
        title = f"{samples.case_id[index]} frame {int(samples.frame[index])}"
        if predictor_name or pnames:  # on its own line: case id and names overflowed the axes
            title += "\nP: " + (predictor_name or " / ".join(pnames))
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    _save(fig, path)
    return fig


def plot_probability_vs_criticality(
    probs: ArrayLike | Mapping[str, ArrayLike],
    gt: ArrayLike,
    criticality: ArrayLike,
    *,
    pattern_names: Sequence[str] | None = None,
    title: str | None = None,
    n_bins: int = 8,
    ax: Axes | None = None,
    path: str | Path | None = None,
) -> Figure:
    """Predicted probability against criticality around the ground truth.

    One sample (``criticality (M,)``, ``gt`` an int): ``probs`` is ``(M,)``, ``(K, M)`` for K
    forecasts, or ``{name: (M,)}``; each forecast is drawn as P_j against Cr_j.

    A test set (``criticality (N, M)``, ``gt (N,)``): ``probs`` is ``(N, M)`` or ``{name: (N, M)}``;
    every non-truth pair is placed at ``Cr_j - Cr_g`` and the mean probability is drawn per
    quantile bin on each side (the ground truth's mean ``P_g`` at 0). Mass right of the ground
    truth is conservative (C), left of it non-defensive (D).

    Args:
        probs: see above. gt: see above. criticality: ``(M,)`` or ``(N, M)`` [1/s].
        pattern_names: names annotated at the points (one-sample form).
        title: axes title. n_bins: bins per side (test-set form).
        ax: axes; path: file to save.

    Returns:
        The Figure.
    """
    cr = np.asarray(criticality, dtype=np.float64)
    if cr.ndim not in (1, 2):
        raise ValueError(f"criticality: expected shape (M,) or (N, M), got {cr.shape}")
    m = cr.shape[-1]
    if isinstance(probs, Mapping):
        names = [str(k) for k in probs]
        mats = [np.asarray(probs[k], dtype=np.float64) for k in probs]
    else:
        arr = np.asarray(probs, dtype=np.float64)
        if cr.ndim == 1:
            arr = np.atleast_2d(arr)
            names, mats = [f"forecast {i + 1}" for i in range(arr.shape[0])], list(arr)
        else:
            names, mats = ["forecast"], [arr]
    for mat in mats:
        want = (m,) if cr.ndim == 1 else cr.shape
        if mat.shape != want:
            raise ValueError(f"probs: expected shape {want}, got {mat.shape}")
    fig, ax = _figure(ax, (6.0, 4.0))
    if cr.ndim == 1:
        g = int(np.asarray(gt))
        if not 0 <= g < m:
            raise ValueError(f"gt: {g} outside 0..{m - 1}")
        order = np.argsort(cr, kind="stable")
        lo, hi, center = float(cr.min()), float(cr.max()), float(cr[g])
        for i, (name, row) in enumerate(zip(names, mats)):
            ax.plot(cr[order], row[order], marker="o", color=_COLORS[i % len(_COLORS)], label=name)
        if pattern_names is not None:
            for j, n in enumerate(pattern_names):
                ax.annotate(n, (cr[j], 0), textcoords="offset points", xytext=(0, -12),
                            ha="center", fontsize=7)  # fmt: skip
        ax.set_xlabel("criticality Cr = 1/TTC [1/s]")
    else:
        g = np.asarray(gt).astype(np.int64)
        if g.shape != (cr.shape[0],) or (g.size and (g.min() < 0 or g.max() >= m)):
            raise ValueError(f"gt: expected ({cr.shape[0]},) indices in 0..{m - 1}")
        rows = np.arange(cr.shape[0])
        diff = cr - cr[rows, g][:, None]
        other = np.ones_like(diff, dtype=bool)
        other[rows, g] = False
        dx = diff[other]
        lo, hi, center = (
            float(min(dx.min(initial=0.0), 0.0)),
            float(max(dx.max(initial=0.0), 0.0)),
            0.0,
        )
        for i, (name, mat) in enumerate(zip(names, mats)):
            py = mat[other]
            xs, ys = [], []
            for side in (dx < 0, dx > 0):
                if not side.any():
                    continue
                q = np.quantile(dx[side], np.linspace(0, 1, n_bins + 1))
                b = np.clip(np.searchsorted(q, dx[side], side="right") - 1, 0, n_bins - 1)
                cnt = np.bincount(b, minlength=n_bins)
                ok = cnt > 0
                xs.append(np.bincount(b, dx[side], n_bins)[ok] / cnt[ok])
                ys.append(np.bincount(b, py[side], n_bins)[ok] / cnt[ok])
            xs.append(np.array([0.0]))
            ys.append(np.array([mat[rows, g].mean() if g.size else np.nan]))
            x, y = np.concatenate(xs), np.concatenate(ys)
            o = np.argsort(x, kind="stable")
            ax.plot(x[o], y[o], marker="o", color=_COLORS[i % len(_COLORS)], label=name)
        ax.set_xlabel("Cr_j - Cr_g [1/s] (0 = ground truth)")
    pad = 0.05 * max(hi - lo, 1e-3)
    ax.axvspan(lo - pad, center, color="#fb9a99", alpha=0.25, label="non-defensive side")
    ax.axvspan(center, hi + pad, color="#a6cee3", alpha=0.25, label="conservative side")
    ax.axvline(center, color="k", lw=1.2, label="ground truth")
    ax.set_xlim(lo - pad, hi + pad)
    ax.set_ylim(-0.08, 1.02)
    ax.set_ylabel("predicted probability")
    return _finish(fig, ax, title, path)


def reliability_curve(probs: ArrayLike, gt: ArrayLike, n_bins: int = 10) -> dict[str, Any]:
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
    title: str | None = None,
    ax: Axes | None = None,
    path: str | Path | None = None,
) -> Figure:
    """Reliability diagram: observed frequency vs mean predicted probability per bin.

    Args:
        probs: ``(N, M)`` probabilities, or ``{predictor name: (N, M)}``.
        gt: ``(N,)`` ground-truth indices.
        n_bins: number of equal-width probability bins.
        title: axes title.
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
        ax.plot(
            rc["mean_pred"][ok],
            rc["freq"][ok],
            marker="o",
            color=_COLORS[i % len(_COLORS)],
            label=name,
        )
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("predicted probability")
    ax.set_ylabel("observed frequency")
    return _finish(fig, ax, title, path)


plot_xt_sample = plot_xt
"""Alias of :func:`plot_xt` (name used by :mod:`eval.benchmark`)."""


def plot_merge_stats(
    samples: Mapping[str, ArrayLike],
    keys: Sequence[str],
    *,
    reference: Mapping[str, Any] | None = None,
    label: str = "cases",
    ncols: int = 4,
    path: str | Path | None = None,
) -> Figure:
    """A grid of ECDFs, one panel per quantity, with the reference drawn over it.

    Args:
        samples: ``{key: values}`` (as from :func:`merge_env.data.stats.merge_samples`).
        keys: quantities to draw, one panel each.
        reference: a reference (:func:`merge_env.data.stats.load_reference`): its samples as a
            second ECDF where it has them, else its quantiles as markers.
        label: legend label of ``samples``.
        ncols: panels per row.
        path: where to save the figure.
    """

    keys = list(keys)
    nrows = max(1, -(-len(keys) // ncols))
    fig = Figure(figsize=(3.2 * ncols, 2.6 * nrows), dpi=100)
    ref_q = (reference or {}).get("quantities", {})
    ref_s = (reference or {}).get("samples", {})
    for i, key in enumerate(keys):
        ax = fig.add_subplot(nrows, ncols, i + 1)
        vals = np.sort(np.asarray(samples.get(key, []), dtype=np.float64))
        vals = vals[np.isfinite(vals)]
        if vals.size:
            ax.step(vals, np.arange(1, vals.size + 1) / vals.size, where="post", color=_COLORS[0],
                    label=label)
        if key in ref_s and len(ref_s[key]):
            r = np.sort(np.asarray(ref_s[key], dtype=np.float64))
            ax.step(r, np.arange(1, r.size + 1) / r.size, where="post", color=_COLORS[3],
                    label="reference")
        elif key in ref_q:
            pts = [(ref_q[key][n], q) for n, q in QUANTILES if n in ref_q[key]]
            if pts:
                ax.plot(*zip(*pts), "D", color=_COLORS[3], label="reference")
        ax.set_title(key, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_ylim(0, 1)
        if i == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path)
    return fig


def plot_metric_vs_outcome(
    offline: Mapping[str, ArrayLike],
    offline_ci: Mapping[str, ArrayLike],
    online: Mapping[str, ArrayLike],
    online_ci: Mapping[str, ArrayLike],
    taus: Mapping[str, Mapping[str, float | None]] | None = None,
    *,
    title: str | None = None,
    path: str | Path | None = None,
) -> Figure:
    """A grid with one panel per offline metric (rows) x online outcome (columns): one point per
    predictor (family member) at (offline value, online value), with both intervals as error bars.

    Args:
        offline: ``{metric: (n,)}`` offline values per member.
        offline_ci: ``{metric: (n, 2)}`` their intervals.
        online: ``{outcome: (n,)}`` online values per member (rates, or seconds for a delay).
        online_ci: ``{outcome: (n, 2)}`` their intervals.
        taus: ``{metric: {outcome: tau}}`` shown in the panel titles (None / NaN: "—").
        title: figure title. path: file to save.

    Returns:
        The Figure.
    """
    metrics, outcomes = list(offline), list(online)
    fig = Figure(figsize=(2.9 * len(outcomes), 2.5 * len(metrics)), dpi=100)
    for r, k in enumerate(metrics):
        x = np.asarray(offline[k], dtype=np.float64)
        xci = np.asarray(offline_ci[k], dtype=np.float64).reshape(-1, 2)
        for c, o in enumerate(outcomes):
            ax = fig.add_subplot(len(metrics), len(outcomes), r * len(outcomes) + c + 1)
            y = np.asarray(online[o], dtype=np.float64)
            yci = np.asarray(online_ci[o], dtype=np.float64).reshape(-1, 2)
            xerr = np.abs(np.stack([x - xci[:, 0], xci[:, 1] - x]))
            yerr = np.abs(np.stack([y - yci[:, 0], yci[:, 1] - y]))
            ax.errorbar(x, y, xerr=np.nan_to_num(xerr), yerr=np.nan_to_num(yerr), fmt="o", ms=3,
                        color=_COLORS[r % len(_COLORS)], ecolor="0.7", elinewidth=0.8)
            t = None if taus is None else taus.get(k, {}).get(o)
            t_txt = "—" if t is None or not np.isfinite(t) else f"{t:+.2f}"
            ax.set_title(f"tau = {t_txt}", fontsize=8)
            ax.tick_params(labelsize=6)
            ax.set_xlabel(k, fontsize=7)
            ax.set_ylabel(o, fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    return fig
