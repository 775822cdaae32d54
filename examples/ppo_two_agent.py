"""Train both agents of the PettingZoo ramp merge (host and target) with stable-baselines3 PPO,
one independent policy each, from the README install (no extra).

    python examples/ppo_two_agent.py --rounds 4 --steps-per-round 8192 --eval-episodes 50

Independent PPO by alternating rounds: each round trains the host's PPO for ``--steps-per-round``
steps while the target acts by its current policy, then the target's PPO for as many steps against
the host's updated policy (each agent's env is :class:`merge_env.envs.agent_view.AgentView` of
its own :class:`merge_env.envs.parallel_env.RampMergeParallelEnv`; the other agent's policy
samples its actions, as in training). Both agents have their own rewards (the env card: the host
is paid for progress and merging, the target for progress, both penalised for collisions). After
the last round both policies act deterministically for ``--eval-episodes`` episodes (seeds
``1000 + i``); the script prints per round the mean training return of each agent and at the end
the outcomes (``info["event"]``) and mean returns of the evaluation.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor

from merge_env.envs.agent_view import AgentView
from merge_env.envs.parallel_env import AGENTS, RampMergeParallelEnv


def policy_of(model: PPO, deterministic: bool = False) -> Any:
    """The :data:`merge_env.envs.agent_view.Policy` of an SB3 model (its action for one
    observation, clipped to the action box by SB3)."""
    return lambda obs: model.predict(obs, deterministic=deterministic)[0]


def _idle(space: Any) -> Any:
    """A policy that always takes the zero action of ``space``."""
    return lambda obs: np.zeros(space.shape, space.dtype)


def train(rounds: int = 4, steps_per_round: int = 8192, *, n_steps: int = 1024, batch_size: int = 64,
          max_steps: int = 300, preset: str = "i80_congested", seed: int = 0
          ) -> tuple[dict[str, PPO], list[dict[str, float]]]:
    """Alternating independent PPO (module docstring); returns the two models and, per round,
    each agent's mean return over its training episodes of that round (NaN if none ended)."""
    envs = {}
    for a in AGENTS:
        par = RampMergeParallelEnv(max_cycles=max_steps, preset=preset)
        # placeholders until the models exist (replaced below, before any step)
        idle = {o: _idle(par.action_space(o)) for o in AGENTS if o != a}
        envs[a] = Monitor(AgentView(par, a, idle))
    models = {a: PPO("MlpPolicy", envs[a], n_steps=n_steps, batch_size=batch_size, seed=seed + i,
                     device="cpu", verbose=0)
              for i, a in enumerate(AGENTS)}
    for a in AGENTS:  # from now on each agent's view drives the other by its (current) PPO policy
        for o in AGENTS:
            if o != a:
                envs[a].env.set_policy(o, policy_of(models[o]))
    history = []
    for _ in range(rounds):
        row = {}
        for a in AGENTS:
            seen = len(envs[a].get_episode_rewards())
            models[a].learn(steps_per_round, reset_num_timesteps=False)
            returns = envs[a].get_episode_rewards()[seen:]
            row[a] = float(np.mean(returns)) if returns else float("nan")
        history.append(row)
    return models, history


def evaluate(models: dict[str, PPO], episodes: int, *, max_steps: int = 300,
             preset: str = "i80_congested") -> dict[str, Any]:
    """Both policies deterministic on episodes of seeds ``1000 + i``: outcome counts (the last
    step's ``info["event"]``, ``"timeout"`` when truncated) and mean return per agent."""
    env = RampMergeParallelEnv(max_cycles=max_steps, preset=preset)
    pol = {a: policy_of(m, deterministic=True) for a, m in models.items()}
    outcomes: Counter[str] = Counter()
    totals = {a: [] for a in AGENTS}
    for i in range(episodes):
        obs, _ = env.reset(seed=1000 + i)
        ret = dict.fromkeys(AGENTS, 0.0)
        while env.agents:
            obs, rew, _, _, infos = env.step({a: pol[a](obs[a]) for a in env.agents})
            for a in AGENTS:
                ret[a] += rew[a]
        outcomes[infos["host"]["event"] or "timeout"] += 1
        for a in AGENTS:
            totals[a].append(ret[a])
    return {"outcomes": dict(outcomes), "mean_return": {a: float(np.mean(v)) for a, v in totals.items()}}


def main(argv: Sequence[str] | None = None) -> int:
    torch.set_num_threads(1)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=4, help="alternating training rounds (default 4)")
    p.add_argument("--steps-per-round", type=int, default=8192, help="PPO steps per agent and round")
    p.add_argument("--n-steps", type=int, default=1024, help="PPO roll-out length")
    p.add_argument("--batch-size", type=int, default=64, help="PPO minibatch size")
    p.add_argument("--max-steps", type=int, default=300, help="episode limit [steps of 0.1 s]")
    p.add_argument("--preset", default="i80_congested", help="driver preset")
    p.add_argument("--eval-episodes", type=int, default=50, help="evaluation episodes (0: none)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    models, history = train(a.rounds, a.steps_per_round, n_steps=a.n_steps,
                            batch_size=min(a.batch_size, a.n_steps), max_steps=a.max_steps,
                            preset=a.preset, seed=a.seed)
    for i, row in enumerate(history, 1):
        print(f"round {i}: mean training return " + "  ".join(f"{k} {v:8.3f}" for k, v in row.items()))
    if a.eval_episodes:
        res = evaluate(models, a.eval_episodes, max_steps=a.max_steps, preset=a.preset)
        outcomes = ", ".join(f"{k} {v}" for k, v in sorted(res["outcomes"].items()))
        means = "  ".join(f"{k} {v:8.3f}" for k, v in res["mean_return"].items())
        print(f"evaluation, {a.eval_episodes} episodes: {outcomes}; mean return {means}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
