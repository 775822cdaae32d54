"""A small PPO comparison on the critical decision task: does a policy gain from predictions?

    python examples/ppo_critical.py --arms none uniform learned --seeds 0 1 --timesteps 10000

Each arm trains stable-baselines3 PPO (:func:`eval.rl.train_ppo`: 16 batched envs of
:class:`eval.rl.PlanChoiceVecEnv` on :data:`eval.rl.CRITICAL_PRESET`) for ``--timesteps``
decisions per seed, then evaluates the deterministic policy on ``--eval-episodes`` episodes
(rounded up to a multiple of 16: the first episodes of each of 16 envs seeded ``10_000 + seed``,
the same for every arm):

* ``none``: the 8 state features only (the probability columns dropped);
* ``uniform``: plus the ``uniform`` predictor's probabilities (no information);
* ``learned``: plus the probabilities of ``--predictor`` (default ``hmm``) trained on 20
  simulated merges of the critical preset.

The oracle arm of issue 23 is not here: the plan-choice envs take a fitted predictor, and the
oracle answers only inside the closed-loop runner. Prints, per arm, the merged-without-collision
rate of each seed and their mean with a 95 % t interval.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from scipy import stats
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from eval.closed_loop import train_predictor
from eval.rl import CRITICAL_PRESET, N_BASE, PlanChoiceVecEnv
from predictors.conformance import make_synthetic_samples
from predictors.registry import make

N_ENVS = 16


class StateOnly(VecEnvWrapper):
    """The plan-choice VecEnv without the probability columns (the ``none`` arm)."""

    def __init__(self, venv: VecEnv) -> None:
        low, high = venv.observation_space.low[:N_BASE], venv.observation_space.high[:N_BASE]
        super().__init__(venv, observation_space=type(venv.observation_space)(low, high, dtype=np.float32))

    def reset(self) -> np.ndarray:
        return self.venv.reset()[:, :N_BASE]

    def step_wait(self) -> tuple[Any, ...]:
        obs, rew, done, infos = self.venv.step_wait()
        for info in infos:
            if "terminal_observation" in info:
                info["terminal_observation"] = info["terminal_observation"][:N_BASE]
        return obs[:, :N_BASE], rew, done, infos


def make_env(arm: str, predictor: Any, seed: int) -> VecEnv:
    env = PlanChoiceVecEnv(predictor, N_ENVS, preset=CRITICAL_PRESET)
    env.seed(seed)
    return StateOnly(env) if arm == "none" else env


def success_rate(model: PPO, env: VecEnv, episodes: int) -> float:
    """Share of episodes that ended merged without collision: the first ``episodes / n_envs``
    episodes of every env (each env's episodes are fixed by its seed; counting the first
    episodes to finish instead would favour short ones, i.e. merges)."""
    per_env = -(-episodes // env.num_envs)
    done: list[list[bool]] = [[] for _ in range(env.num_envs)]
    obs = env.reset()
    while min(len(d) for d in done) < per_env:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, dones, infos = env.step(action)
        for i in np.flatnonzero(dones):
            done[i].append(infos[i]["event"] == "merged")
    return float(np.mean([d[:per_env] for d in done]))


def main(argv: Sequence[str] | None = None) -> int:
    torch.set_num_threads(1)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arms", nargs="*", default=["none", "uniform", "learned"])
    p.add_argument("--seeds", nargs="*", type=int, default=[0, 1])
    p.add_argument("--timesteps", type=int, default=10_000, help="PPO decisions per run")
    p.add_argument("--eval-episodes", type=int, default=200)
    p.add_argument("--predictor", default="hmm", help="the learned arm's predictor")
    a = p.parse_args(argv)
    uniform = make("uniform").fit(make_synthetic_samples(3, 3))
    for arm in a.arms:
        pred = uniform if arm != "learned" else train_predictor(a.predictor, n_cases=20,
                                                                 preset=CRITICAL_PRESET)
        rates = []
        for seed in a.seeds:
            env = make_env(arm, pred, seed)
            model = PPO("MlpPolicy", env, n_steps=256 // N_ENVS * 4, batch_size=64, n_epochs=4,
                        gamma=0.97, seed=seed, device="cpu", policy_kwargs={"net_arch": [64, 64]})
            model.learn(a.timesteps)
            rates.append(success_rate(model, make_env(arm, pred, 10_000 + seed), a.eval_episodes))
        mean = float(np.mean(rates))
        half = (float(stats.t.ppf(0.975, len(rates) - 1) * stats.sem(rates)) if len(rates) > 1
                else float("nan"))
        shown = " ".join(f"{r:.3f}" for r in rates)
        print(f"{arm:8s} merged without collision per seed: {shown}  mean {mean:.3f} +- {half:.3f}",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
