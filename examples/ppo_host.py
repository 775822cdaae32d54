"""Train a stable-baselines3 PPO host agent that consumes reaction predictions, then evaluate it
with the closed-loop runner and decision log beside the ``gap`` and ``risk`` planners.

    python examples/ppo_host.py --timesteps 100000 --predictor hmm --eval-episodes 50 --out runs/ppo

The environment is :class:`eval.rl.PlanChoiceEnv` (one step = one decision: choose one of the
candidate host plans, least to most progressive, followed for 0.5 s) with the target driven by
its interactive model, wrapped with :class:`merge_env.envs.wrappers.WhatIfObservation` (8 state
features + the predicted reaction probabilities of every plan). See :func:`eval.rl.run_ppo_example`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    import torch

    from eval.decision_log import format_summary
    from eval.rl import run_ppo_example

    torch.set_num_threads(1)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--timesteps", type=int, default=100_000, help="PPO env steps (default 100000)")
    p.add_argument("--predictor", default="hmm", help="reaction predictor for the observations")
    p.add_argument("--train-cases", type=int, default=40, help="simulated cases to train it on")
    p.add_argument("--eval-episodes", type=int, default=50, help="closed-loop evaluation episodes")
    p.add_argument("--n-steps", type=int, default=1024, help="PPO roll-out length (all envs together)")
    p.add_argument("--n-envs", type=int, default=64, help="envs batched (one sim step, one what-if query)")
    p.add_argument("--batch-size", type=int, default=64,
                   help="PPO minibatch size (256: about 25%% faster, but a weaker agent at 100k steps)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/ppo_host", help="output directory")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    res = run_ppo_example(
        a.out, timesteps=a.timesteps, predictor=a.predictor, train_cases=a.train_cases,
        eval_episodes=a.eval_episodes, seed=a.seed, n_steps=a.n_steps,
        batch_size=min(a.batch_size, a.n_steps), progress=not a.no_progress, n_envs=a.n_envs,
    )  # fmt: skip
    print(format_summary(res["summary"]))
    note = "" if res["timesteps"] >= 100_000 else f" (100,000 steps extrapolated: {res['extrapolated_100k_s']:.0f} s)"
    print(f"PPO training: {res['timesteps']} steps in {res['train_wall_s']:.1f} s{note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
