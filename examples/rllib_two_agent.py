"""Train the two-agent ramp merge (host and target) with RLlib's PPO, one policy per agent.

    python examples/rllib_two_agent.py --iterations 3

The environment is :class:`merge_env.envs.parallel_env.RampMergeParallelEnv` (PettingZoo
``ParallelEnv``, agents ``host`` and ``target``, continuous actions) behind RLlib's
:class:`ray.rllib.env.wrappers.pettingzoo_env.ParallelPettingZooEnv`. Each agent has its own
RLModule (``policy_mapping_fn`` maps an agent id to the module of the same name); RLlib scales the
policies' actions from [-1, 1] to each agent's action box and clips them to it. Ray runs locally
on ``--num-cpus`` CPUs and is shut down at the end.

Needs the ``rllib`` extra in its own virtual environment, ``pip install -e ".[rllib]"``
(ray[rllib] >= 2.49 with dm-tree, the ``tree`` module ``import ray.rllib`` needs; checked with ray
2.61.0, gymnasium 1.2.2, dm-tree 0.1.10, protobuf 6.33.6), which cannot be installed beside the
``commonroad`` extra: Ray >= 2.49 needs protobuf >= 3.20.3 and commonroad-io pins 3.20.2 (or
3.20.1), while ray[rllib] <= 2.48 pins gymnasium 1.0.0, older than this package's gymnasium >= 1.1.
Without an extra, ``examples/ppo_two_agent.py`` trains both agents with stable-baselines3.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from merge_env.envs.parallel_env import AGENTS, RampMergeParallelEnv

ENV_NAME = "mergebench_ramp_merge_two_agent"


def make_env(env_config: dict[str, Any]) -> Any:
    """RLlib env creator: ``RampMergeParallelEnv(**env_config)`` wrapped as an RLlib multi-agent env."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    return ParallelPettingZooEnv(RampMergeParallelEnv(**env_config))


def policy_for(agent_id: str, *args: Any, **kwargs: Any) -> str:
    """RLlib ``policy_mapping_fn``: each agent trains the module named after it."""
    return agent_id


def build_config(
    *,
    train_batch: int = 400,
    minibatch: int = 100,
    epochs: int = 2,
    env_runners: int = 0,
    max_steps: int = 300,
    preset: str = "i80_congested",
    seed: int = 0,
) -> Any:
    """PPO config (RLlib's new API stack): one RLModule per agent, sampling ``train_batch`` env
    steps per iteration on ``env_runners`` remote runners (0: in the driver process)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_env)
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config={"max_steps": max_steps, "preset": preset})
        .env_runners(num_env_runners=env_runners, rollout_fragment_length="auto")
        .multi_agent(policies=set(AGENTS), policy_mapping_fn=policy_for)
        .rl_module(rl_module_spec=MultiRLModuleSpec(
            rl_module_specs={agent: RLModuleSpec() for agent in AGENTS}))
        .training(train_batch_size_per_learner=train_batch, minibatch_size=minibatch,
                  num_epochs=epochs)
        .debugging(seed=seed)
    )  # fmt: skip


def episode_returns(result: dict[str, Any]) -> dict[str, float | None]:
    """Mean episode return per agent in one ``Algorithm.train()`` result (RLlib averages over
    its metrics window, by default the last 100 episodes; None before an episode has ended)."""
    means = result.get("env_runners", {}).get("agent_episode_returns_mean", {})
    return {agent: (float(means[agent]) if agent in means else None) for agent in AGENTS}


def format_iteration(i: int, result: dict[str, Any]) -> str:
    """One line for iteration ``i``: env steps and episodes so far, return mean per agent."""
    runners = result.get("env_runners", {})
    steps = int(runners.get("num_env_steps_sampled_lifetime", 0))  # a float in Ray 2.61
    episodes = int(runners.get("num_episodes_lifetime", 0))
    shown = "  ".join(f"{agent} {'n/a' if r is None else f'{r:8.3f}'}"
                      for agent, r in episode_returns(result).items())
    return f"iteration {i}: env steps {steps:6d}  episodes {episodes:4d}  return mean: {shown}"


def train(iterations: int = 3, *, num_cpus: int = 2, **config: Any) -> list[dict[str, Any]]:
    """Start a local Ray on ``num_cpus`` CPUs, run ``iterations`` PPO iterations, shut Ray down;
    returns the ``Algorithm.train()`` result of every iteration."""
    import ray

    ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    try:
        algo = build_config(**config).build_algo()
        try:
            return [algo.train() for _ in range(iterations)]
        finally:
            algo.stop()
    finally:
        ray.shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=3, help="PPO iterations (default 3)")
    p.add_argument("--train-batch", type=int, default=400, help="env steps sampled per iteration")
    p.add_argument("--minibatch", type=int, default=100, help="PPO minibatch size [agent steps]")
    p.add_argument("--epochs", type=int, default=2, help="PPO epochs per iteration")
    p.add_argument("--env-runners", type=int, default=0,
                   help="remote env runners (default 0: sample in this process)")
    p.add_argument("--max-steps", type=int, default=300, help="episode limit [steps of 0.1 s]")
    p.add_argument("--preset", default="i80_congested", help="driver preset")
    p.add_argument("--num-cpus", type=int, default=2, help="CPUs of the local Ray instance")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    results = train(
        a.iterations, num_cpus=a.num_cpus, train_batch=a.train_batch,
        minibatch=min(a.minibatch, a.train_batch), epochs=a.epochs, env_runners=a.env_runners,
        max_steps=a.max_steps, preset=a.preset, seed=a.seed,
    )  # fmt: skip
    for i, result in enumerate(results, 1):
        print(format_iteration(i, result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
