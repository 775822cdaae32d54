"""Measure the critical decision task ``mergebench/PlanChoiceCritical-v0``: every fixed plan
against the ``risk`` planner with the oracle's reaction answers, on the same episodes.

    python examples/critical_plan_choice.py --episodes 1000 --out runs/critical

* fixed plans: ``gymnasium.make("mergebench/PlanChoiceCritical-v0")`` stepped with one action for
  the whole episode, ``reset(seed=i)`` for ``i < --episodes``; an episode counts as merged
  without collision when it ends with ``info["event"] == "merged"`` (the env terminates when the
  host enters the merge lane, so a collision ends it first);
* reference: :func:`eval.closed_loop.run_closed_loop` with
  :class:`eval.planners.RiskPlanner` and the oracle (the simulator's branch truth) on
  :data:`eval.rl.CRITICAL_PRESET`, ``--episodes`` episodes (seeds ``100_000 * seed + i``); merged
  without collision = ``merged and not collision`` in its ``episodes.parquet``.

Prints one line per arm (merged without collision, and the episode outcomes) and writes the
closed-loop run into ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import gymnasium
import pandas as pd

import merge_env
from eval.closed_loop import ORACLE, ClosedLoopConfig, run_closed_loop
from eval.planners import RiskPlanner
from eval.rl import CRITICAL_PRESET


def fixed_plan_outcomes(plan: str, episodes: int) -> Counter[str]:
    """Outcome counts (``info["event"]``, ``"timeout"`` when truncated) of always choosing ``plan``."""
    env = gymnasium.make(merge_env.PLAN_CHOICE_CRITICAL_ENV_ID)
    action = env.unwrapped.plan_kinds.index(plan)
    out: Counter[str] = Counter()
    for seed in range(episodes):
        env.reset(seed=seed)
        while True:
            _, _, term, trunc, info = env.step(action)
            if term or trunc:
                break
        out[info["event"] or "timeout"] += 1
    return out


def oracle_rate(episodes: int, out_dir: str | Path, seed: int = 0) -> float:
    """Share of the ``risk`` planner's closed-loop episodes with the oracle that merged without a
    collision."""
    run_closed_loop([("risk", RiskPlanner())], [(ORACLE, ORACLE)], episodes, out_dir,
                    config=ClosedLoopConfig(preset=CRITICAL_PRESET), seed=seed, progress=False)
    ep = pd.read_parquet(Path(out_dir) / "episodes.parquet")
    return float((ep["merged"] & ~ep["collision"]).mean())


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=1000, help="episodes per arm (default 1000)")
    p.add_argument("--plans", nargs="*", default=["abort", "wait", "merge_behind", "merge_ahead"])
    p.add_argument("--out", default="runs/critical_plan_choice", help="closed-loop output directory")
    p.add_argument("--seed", type=int, default=0, help="closed-loop run seed")
    a = p.parse_args(argv)
    for plan in a.plans:
        out = fixed_plan_outcomes(plan, a.episodes)
        shown = ", ".join(f"{k} {v}" for k, v in sorted(out.items()))
        print(f"fixed {plan:13s} merged without collision {out['merged'] / a.episodes:6.1%}  ({shown})")
    rate = oracle_rate(a.episodes, a.out, a.seed)
    print(f"risk + oracle       merged without collision {rate:6.1%}  ({a.episodes} episodes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
