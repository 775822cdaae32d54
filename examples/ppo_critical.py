"""A small PPO comparison on the critical decision task: does a policy gain from predictions?

    python examples/ppo_critical.py --arms none uniform learned oracle --seeds 0 1 2 3 4 \
        --timesteps 40000 --eval-episodes 192

Each arm trains stable-baselines3 PPO (16 batched envs of :class:`eval.rl.PlanChoiceVecEnv` on
:data:`eval.rl.CRITICAL_PRESET`, MLP 64x64, roll-outs of 1,024 decisions, 4 epochs, minibatch
64, gamma 0.97, CPU, 1 torch thread) for ``--timesteps``
decisions per seed, then evaluates the deterministic policy on ``--eval-episodes`` episodes
(rounded up to a multiple of 16: the first episodes of each of 16 envs seeded ``10_000 + seed``,
the same for every arm):

* ``none``: the 8 state features only (the probability columns dropped);
* ``uniform``: plus the ``uniform`` predictor's probabilities (no information);
* ``learned``: plus the probabilities of ``--predictor`` (default ``hmm``) trained on 20
  simulated merges of the critical preset;
* ``oracle``: plus the oracle's probabilities (``PlanChoiceVecEnv("oracle", ...)``: probability 1
  on the pattern the target truly takes under each plan, the closed-loop runner's oracle).

Every arm runs the same PPO code, the same seeds and the same number of decisions;
``--fixed-plans merge_ahead merge_behind`` adds always-the-same-plan policies on the same
evaluation episodes (no training) as a reference. Prints, per arm, the merged-without-collision
rate of each seed and their mean with a 95 % t interval, and the wall time of each run and of
the whole grid. Env ``i`` of seed ``s`` is seeded ``s + i``, so neighbouring seeds share 15 of
their 16 envs (training and evaluation episodes); the seeds differ mainly in PPO's own
randomness. The measured table and its reading are in docs/environments/plan-choice.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from scipy import stats
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from eval.closed_loop import ORACLE, train_predictor
from eval.rl import CRITICAL_PRESET, N_BASE, PlanChoiceVecEnv
from predictors.conformance import make_synthetic_samples
from predictors.registry import make

N_ENVS = 16
ARMS = ("none", "uniform", "learned", "oracle")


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


class FixedPlan:
    """A policy that always picks plan ``action`` (the fixed-plan reference rows)."""

    def __init__(self, action: int) -> None:
        self.action = action

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return np.full(len(obs), self.action), None


def train_and_evaluate(arm: str, pred: Any, seed: int, timesteps: int, eval_episodes: int) -> float:
    """One run: PPO on ``arm``'s env seeded ``seed`` for ``timesteps`` decisions, then the
    deterministic policy's merged-without-collision rate on the evaluation episodes of ``seed``
    (envs seeded ``10_000 + seed``: the same episodes for every arm)."""
    env = make_env(arm, pred, seed)
    model = PPO("MlpPolicy", env, n_steps=256 // N_ENVS * 4, batch_size=64, n_epochs=4,
                gamma=0.97, seed=seed, device="cpu", policy_kwargs={"net_arch": [64, 64]})
    model.learn(timesteps)
    return success_rate(model, make_env(arm, pred, 10_000 + seed), eval_episodes)


def mean_ci(rates: Sequence[float]) -> tuple[float, float]:
    """Mean and half-width of the 95 % t interval (``nan`` for a single rate)."""
    mean = float(np.mean(rates))
    if len(rates) < 2:
        return mean, float("nan")
    return mean, float(stats.t.ppf(0.975, len(rates) - 1) * stats.sem(rates))


def main(argv: Sequence[str] | None = None) -> int:
    torch.set_num_threads(1)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arms", nargs="*", default=list(ARMS), choices=ARMS)
    p.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--timesteps", type=int, default=40_000, help="PPO decisions per run")
    p.add_argument("--eval-episodes", type=int, default=192)
    p.add_argument("--predictor", default="hmm", help="the learned arm's predictor")
    p.add_argument("--fixed-plans", nargs="*", default=[], metavar="PLAN",
                   help="also evaluate these always-the-same-plan policies on the same episodes")
    a = p.parse_args(argv)
    t_grid = time.perf_counter()
    uniform = make("uniform").fit(make_synthetic_samples(3, 3))
    preds: dict[str, Any] = {"none": uniform, "uniform": uniform, "oracle": ORACLE}
    if "learned" in a.arms:
        preds["learned"] = train_predictor(a.predictor, n_cases=20, preset=CRITICAL_PRESET)
    rates: dict[str, list[float]] = {arm: [] for arm in a.arms}
    kinds = make_env("none", uniform, 0).venv.plan_kinds
    for plan in a.fixed_plans:
        if plan not in kinds:
            p.error(f"--fixed-plans: {plan!r} is not one of {', '.join(kinds)}")
        rates[f"always {plan}"] = [success_rate(FixedPlan(kinds.index(plan)),
                                                make_env("none", uniform, 10_000 + seed), a.eval_episodes)
                                   for seed in a.seeds]
    # seeds outer: an interrupted grid still has every arm for the seeds it finished
    for seed in a.seeds:
        for arm in a.arms:
            t_run = time.perf_counter()
            rates[arm].append(train_and_evaluate(arm, preds[arm], seed, a.timesteps, a.eval_episodes))
            print(f"{arm:8s} seed {seed}: {rates[arm][-1]:.3f} ({time.perf_counter() - t_run:.0f} s)",
                  flush=True)
    for arm in rates:
        mean, half = mean_ci(rates[arm])
        shown = " ".join(f"{r:.3f}" for r in rates[arm])
        print(f"{arm:8s} merged without collision per seed: {shown}  mean {mean:.3f} +- {half:.3f}",
              flush=True)
    print(f"grid wall time {time.perf_counter() - t_grid:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
