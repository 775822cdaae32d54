"""One agent's view of the PettingZoo ramp merge as a Gymnasium env, the other agents driven by
given policies: the piece that independent (single-agent) learners such as stable-baselines3 PPO
need to train the ``host`` and the ``target`` of
:class:`merge_env.envs.parallel_env.RampMergeParallelEnv`.

>>> from merge_env.envs.agent_view import AgentView
>>> from merge_env.envs.parallel_env import RampMergeParallelEnv
>>> host_env = AgentView(RampMergeParallelEnv(), "host", {"target": lambda obs: [0.0]})
>>> obs, info = host_env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = host_env.step([0.5, 0.0])
>>> obs.shape
(35,)

Train a host policy on ``host_env``, then drive the host with it in the target's view:
``AgentView(RampMergeParallelEnv(), "target", {"host": host_policy})``.

Each ``step(action)`` asks every other agent's policy for its action on that agent's latest
observation, steps the parallel env with all actions and returns the viewed agent's observation,
reward, termination, truncation and info (``info["event"]``, ``info["reward_terms"]``; the
episode ends for all agents together). :meth:`AgentView.set_policy` swaps a policy between
training rounds (``examples/ppo_two_agent.py`` alternates host and target rounds). Seeding is
the parallel env's: ``reset(seed=s)`` starts its episode of seed ``s``, ``reset()`` continues from
its generator.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import gymnasium
import numpy as np
from numpy.typing import NDArray

from merge_env.envs.parallel_env import RampMergeParallelEnv

__all__ = ["AgentView", "Policy"]

Policy = Callable[[NDArray[np.float32]], Any]
"""A policy: an agent's observation -> its action (in its action space)."""


class AgentView(gymnasium.Env):
    """The Gymnasium env of ``agent`` in ``env``, the other agents acting by ``policies``.

    Args:
        env: the parallel env (not shared with another view: each view steps its own env).
        agent: the agent the view controls (``"host"`` or ``"target"``).
        policies: a policy for every other agent (:data:`Policy`).

    Raises:
        ValueError: an unknown agent, or a policy missing for (or given for an unknown) agent.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, env: RampMergeParallelEnv, agent: str, policies: Mapping[str, Policy]) -> None:
        if agent not in env.possible_agents:
            raise ValueError(f"agent: unknown agent {agent!r}; agents are {env.possible_agents}")
        others = [a for a in env.possible_agents if a != agent]
        if set(policies) != set(others):
            raise ValueError(f"policies: expected one for each of {others}, got {sorted(policies)}")
        self.env = env
        self.agent = agent
        self.policies = dict(policies)
        self.observation_space = env.observation_space(agent)
        self.action_space = env.action_space(agent)
        self.render_mode = env.render_mode
        self._obs: dict[str, NDArray[np.float32]] = {}

    def set_policy(self, agent: str, policy: Policy) -> None:
        """Drive the other agent ``agent`` by ``policy`` from the next step on."""
        if agent not in self.policies:
            raise ValueError(f"set_policy: {agent!r} is not another agent of this view "
                             f"({sorted(self.policies)})")
        self.policies[agent] = policy

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset the parallel env; returns the viewed agent's observation and info."""
        super().reset(seed=seed)
        self._obs, infos = self.env.reset(seed=seed, options=options)
        return self._obs[self.agent], infos[self.agent]

    def step(self, action: Any) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Step the parallel env with ``action`` and the other agents' policies' actions."""
        if not self._obs:
            raise RuntimeError("step() called before reset()")
        actions = {a: policy(self._obs[a]) for a, policy in self.policies.items()}
        actions[self.agent] = action
        obs, rew, term, trunc, infos = self.env.step(actions)
        self._obs = obs
        a = self.agent
        return obs[a], float(rew[a]), bool(term[a]), bool(trunc[a]), infos[a]

    def render(self) -> NDArray[np.uint8] | None:
        """The parallel env's frame."""
        return self.env.render()

    def close(self) -> None:
        """Close the parallel env."""
        self.env.close()
