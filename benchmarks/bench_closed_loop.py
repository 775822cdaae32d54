"""Closed-loop throughput: episodes per second of ``mergebench closed-loop`` (issue 21).

Runs :func:`eval.closed_loop.run_closed_loop` (the command's own path: decisions, branch truth,
the log and its Parquet copies) in this process for each planner with one predictor over the
same episodes, into a temporary directory, and prints episodes per wall-clock second and per
second of this process's CPU time (less sensitive to other processes sharing the cores), with
the mean decisions per episode. The first episode of the first planner warms up (numba's cache,
OSQP set-ups) and is not counted.

Run: ``.venv/bin/python benchmarks/bench_closed_loop.py [--episodes 100] [--planner gap risk
yield_gate] [--predictor oracle] [--preset i80_congested] [--batch 32] [--seed 0]`` (``--batch``:
episodes run at once, as ``mergebench closed-loop --batch``; ``--seed``: the run seed, i.e. which
episodes). A ratio against another checkout is meaningful only when both run in one session on
the same machine: ``PYTHONPATH=OLD_CHECKOUT python benchmarks/bench_closed_loop.py ...`` runs
this script on an older tree (one without the batched engine ignores ``--batch``), and
``benchmarks/ab_closed_loop.py`` runs two checkouts side by side over the same time window (on a
shared machine, back-to-back runs moved by up to 1.6x).
"""

from __future__ import annotations

import argparse
import inspect
import tempfile
import time
from pathlib import Path

import eval.closed_loop as closed_loop
from eval import planners as planner_registry
from eval.closed_loop import ORACLE, ClosedLoopConfig, run_closed_loop, train_predictor

DEFAULT_BATCH = getattr(closed_loop, "DEFAULT_BATCH", 1)
HAS_BATCH = "batch" in inspect.signature(run_closed_loop).parameters  # older trees: one at a time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--planner", nargs="+", default=["gap", "risk", "yield_gate"])
    ap.add_argument("--predictor", default=ORACLE, help="oracle (default) or a predictor name")
    ap.add_argument("--preset", default="i80_congested")
    ap.add_argument("--batch", type=int, default=DEFAULT_BATCH, help=f"episodes at once (default {DEFAULT_BATCH})")
    ap.add_argument("--seed", type=int, default=0, help="run seed: which episodes (default 0)")
    args = ap.parse_args()
    cfg = ClosedLoopConfig(preset=args.preset)
    pred = ORACLE if args.predictor == ORACLE else train_predictor(args.predictor, n_cases=40, preset=args.preset)
    print(f"closed loop, preset {args.preset}, predictor {args.predictor}, {args.episodes} episodes each, "
          f"batch {args.batch if HAS_BATCH else 1}, seed {args.seed}")
    extra = {"batch": args.batch} if HAS_BATCH else {}
    print("| planner | episodes/s (wall) | episodes/s (CPU) | decisions/episode |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for k, name in enumerate(args.planner):
            planner = planner_registry.make(name)
            if k == 0:  # warm-up, not counted
                run_closed_loop([(name, planner)], [(args.predictor, pred)], 1, Path(tmp) / "warm",
                                config=cfg, seed=7, progress=False)  # fmt: skip
            t0, c0 = time.perf_counter(), time.process_time()
            s = run_closed_loop([(name, planner)], [(args.predictor, pred)], args.episodes,
                                Path(tmp) / name, config=cfg, seed=args.seed, progress=False,
                                **extra)  # fmt: skip
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            row = next(iter(s.values()))
            print(f"| {name} | {args.episodes / wall:.2f} | {args.episodes / cpu:.2f} | "
                  f"{row['n_decisions'] / args.episodes:.1f} |")


if __name__ == "__main__":
    main()
