"""Benchmark: all metrics + case bootstrap over 1,000,000 samples vs a naive loop baseline.

Run: ``.venv/bin/python benchmarks/bench_metrics.py [--n 1000000] [--n-boot 1000]``.
Prints the vectorised time (target: under 5 s for metrics + 1,000-replicate bootstrap), and a
naive Python-loop baseline (per-sample metric loop; bootstrap by re-indexing samples per
replicate) measured on a subset in the same run, extrapolated to the full size.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from eval.bootstrap import bootstrap_metrics
from eval.metrics import brier_decomposition


def naive_metrics(probs, gt, cr):
    """Textbook double loop over samples and patterns (global normalisation)."""
    n, m = probs.shape
    b = g = c = d = s = 0.0
    for k in range(n):
        for j in range(m):
            o = 1.0 if j == gt[k] else 0.0
            b += (probs[k, j] - o) ** 2
            diff = cr[k, j] - cr[k, gt[k]]
            if j == gt[k]:
                g += (probs[k, j] - 1.0) ** 2
            elif diff > 0:
                c += diff * probs[k, j] ** 2
            elif diff < 0:
                d += -diff * probs[k, j] ** 2
            if j != gt[k]:
                s += abs(diff)
    return {"B": b / (n * m), "G": g / (n * m), "C": c / s, "D": d / s}


def naive_bootstrap(probs, gt, cr, ids, n_boot, rng):
    """Re-index the samples of the drawn cases and recompute every metric, per replicate."""
    uniq = np.unique(ids)
    members = {u: np.flatnonzero(ids == u) for u in uniq}
    out = []
    for _ in range(n_boot):
        drawn = rng.choice(uniq, size=uniq.size, replace=True)
        idx = np.concatenate([members[u] for u in drawn])
        out.append(brier_decomposition(probs[idx], gt[idx], cr[idx])["Bc"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--cases", type=int, default=20_000)
    ap.add_argument("--n-boot", type=int, default=1000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n, m = args.n, 4
    probs = rng.dirichlet(np.ones(m), n)
    gt = rng.integers(0, m, n)
    cr = np.sort(rng.uniform(0, 2, (n, m)), axis=1)
    ids = np.sort(rng.integers(0, args.cases, n))

    t0 = time.perf_counter()
    r = brier_decomposition(probs, gt, cr)
    t_metrics = time.perf_counter() - t0
    t0 = time.perf_counter()
    bs = bootstrap_metrics(probs, gt, cr, ids, n_boot=args.n_boot, seed=0)
    t_boot = time.perf_counter() - t0
    print(f"metrics over N = {n:,} samples, M = {m}, {args.cases:,} cases")
    print(f"  brier_decomposition: {t_metrics:.3f} s")
    print(f"  bootstrap_metrics ({args.n_boot} replicates, by case, incl. metrics): {t_boot:.3f} s")
    print(f"  total: {t_metrics + t_boot:.3f} s (target < 5 s)")
    print(
        "  "
        + ", ".join(
            f"{k} {r[k]:.4f} [{bs['ci'][k][0]:.4f}, {bs['ci'][k][1]:.4f}]"
            for k in ("B", "G", "C", "D", "Bc")
        )
    )

    sub = 20_000
    t0 = time.perf_counter()
    ref = naive_metrics(probs[:sub], gt[:sub], cr[:sub])
    t_naive = (time.perf_counter() - t0) * n / sub
    fast_sub = brier_decomposition(probs[:sub], gt[:sub], cr[:sub])
    assert all(abs(ref[k] - fast_sub[k]) < 1e-9 for k in ref)
    nb_naive = 5
    ids_sub = ids[: 20 * sub]
    t0 = time.perf_counter()
    naive_bootstrap(probs[: 20 * sub], gt[: 20 * sub], cr[: 20 * sub], ids_sub, nb_naive, rng)
    t_nb = (time.perf_counter() - t0) / nb_naive * args.n_boot * n / (20 * sub)
    print(
        f"  naive metric loop: {t_naive:.1f} s extrapolated from {sub:,} samples "
        f"(ratio {t_naive / t_metrics:.0f}x)"
    )
    print(
        f"  naive bootstrap (re-index per replicate): {t_nb:.0f} s extrapolated from {nb_naive} "
        f"replicates on {20 * sub:,} samples (ratio {t_nb / t_boot:.0f}x)"
    )


if __name__ == "__main__":
    main()
