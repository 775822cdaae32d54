"""Benchmark: prototypes + criticality for 10,000 queries (M = 4) vs a per-sample OSQP loop.

Run: ``.venv/bin/python benchmarks/bench_prototypes.py [--n 10000] [--baseline 200]``.
Prints the batched time (target: under 5 s), the per-sample OSQP baseline measured on a subset in
the same run, the extrapolated ratio, and quality figures (solver mix, infeasible flags, ordering).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from merge_env.prediction.criticality import criticality
from merge_env.prediction.prototypes import Solver, build_prototypes
from merge_env.prediction.queries import build_queries
from merge_env.prediction.scenes import close_slow_fronts, random_merge_scenes
from merge_env.road import RoadGeometry

ROAD = RoadGeometry.i80()
T, DT, H = 30, 0.1, 10


def random_scenes(n: int, seed: int = 0):
    return random_merge_scenes(n, seed, ROAD)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--baseline", type=int, default=200, help="samples in the OSQP-loop baseline")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sim-cases", type=int, default=200, help="simulated cases to label (0: skip)")
    ap.add_argument("--harsh", type=int, default=2000, help="harsh scenes (close, slower fronts)")
    args = ap.parse_args()
    hist, dims, plans = random_scenes(args.n)
    build_queries(hist[:10], dims[:10], plans[:10], ROAD)  # warm caches
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        q, p = build_queries(hist, dims, plans, ROAD, return_prototypes=True)
        times.append(time.perf_counter() - t0)
    t_batch = min(times)
    nb = args.baseline
    t0 = time.perf_counter()
    for i in range(nb):  # one sample at a time, every QP through OSQP
        pb = build_prototypes(
            hist[i : i + 1], dims[i : i + 1], plans[i : i + 1], ROAD, force_osqp=True
        )
        criticality(pb.x, pb.v, pb.merge_point, DT, x0=hist[i : i + 1, 1, -1, 0])
    t_loop = (time.perf_counter() - t0) / nb * args.n
    cr = q.criticality
    valid = hist[:, 1, -1, 0] < p.merge_point
    ordered = np.mean(np.all(np.diff(cr[valid], axis=1) >= 0, axis=1))
    unc = valid & np.all((cr > 0) & (cr < 10), axis=1)
    strict = np.mean(np.all(np.diff(cr[unc], axis=1) > 0, axis=1))
    mix = np.bincount(p.solver.ravel(), minlength=3) / p.solver.size
    print(f"prototypes + criticality, N = {args.n}, M = {q.n_patterns}, T = {T}")
    print(
        f"  batched (closed form + OSQP fallback): {t_batch:.3f} s  (best of {args.repeat}; target < 5 s)"
    )
    print(f"  per-sample OSQP loop baseline: {t_loop:.1f} s extrapolated from {nb} samples")
    print(f"  ratio baseline / batched: {t_loop / t_batch:.0f}x")
    print("  solver mix: " + ", ".join(f"{s.name.lower()} {mix[s]:.2%}" for s in Solver))
    print(
        "  infeasible (flagged) per pattern: "
        + ", ".join(f"{n} {f:.1%}" for n, f in zip(q.pattern_names, q.infeasible.mean(0)))
    )
    print(f"  ordered by criticality (non-decreasing) on {valid.sum()} valid states: {ordered:.4f}")
    print(f"  strictly ordered where 0 < Cr < cap ({unc.sum()} states): {strict:.4f}")
    if args.harsh:
        harsh_report(args.harsh)
    if args.sim_cases:
        sim_report(args.sim_cases)


def harsh_report(n: int) -> None:
    """Scenes built to stress the fallbacks: fronts 0.5-12 m ahead and up to 5 m/s slower."""
    hist, dims, plans = random_scenes(n, seed=9)
    close_slow_fronts(hist, dims, seed=3)
    t0 = time.perf_counter()
    _q, p = build_queries(hist, dims, plans, ROAD, return_prototypes=True)
    dt_ = time.perf_counter() - t0
    mix = np.bincount(p.solver.ravel(), minlength=3) / p.solver.size
    print(
        f"harsh scenes, N = {n}: {dt_:.2f} s; solver mix "
        + ", ".join(f"{s.name.lower()} {mix[s]:.2%}" for s in Solver)
        + f"; flagged {p.infeasible.mean():.1%}"
    )


def sim_report(n_cases: int) -> None:
    try:
        from merge_env.prediction.labelling import build_samples
        from merge_env.sim.simulator import simulate_cases
    except ImportError:  # pragma: no cover
        return
    cases, _ = simulate_cases(list(range(n_cases)))
    t0 = time.perf_counter()
    sb = build_samples(cases, ROAD)
    dt_ = time.perf_counter() - t0
    cr = sb.queries.criticality
    gt = np.bincount(sb.gt, minlength=sb.queries.n_patterns) / max(sb.n_samples, 1)
    print(
        f"simulated i80_congested cases (seeds 0..{n_cases - 1}): {len(cases)} cases, "
        f"{sb.n_samples} samples labelled in {dt_:.2f} s"
    )
    print("  gt distribution: " + ", ".join(f"{n} {f:.1%}" for n, f in zip(sb.pattern_names, gt)))
    print(
        f"  ordered by criticality: {np.mean(np.all(np.diff(cr, axis=1) >= 0, axis=1)):.4f}; "
        f"all patterns at the cap (target already past x_mp): {np.mean(np.all(cr == 10, axis=1)):.1%}"
    )
    print(
        "  infeasible per pattern: "
        + ", ".join(f"{n} {f:.1%}" for n, f in zip(sb.pattern_names, sb.queries.infeasible.mean(0)))
    )
    print(f"  median RMSE to nearest prototype: {np.median(sb.proto_rmse.min(axis=1)):.3f} m")


if __name__ == "__main__":
    main()
