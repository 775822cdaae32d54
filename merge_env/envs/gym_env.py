"""Gymnasium single-agent environment of the ramp merge: the policy drives the ``host``.

Registered as ``mergebench/RampMerge-v1`` on ``import merge_env`` (``gymnasium.make_vec`` of the
id gives the native :class:`merge_env.envs.vector_env.RampMergeVectorEnv`: :func:`make_vector`):

>>> import gymnasium, merge_env
>>> env = gymnasium.make("mergebench/RampMerge-v1")
>>> env.reset(seed=0)[0].shape
(35,)

``mergebench/RampMerge-v0`` (:class:`RampMergeEnvV0`) is the env before the v1 rewards: the
``"v0"`` reward weights (no time cost, no no-merge penalty; a dict of ``reward_weights`` overrides
applies to them) and the earlier scenario of each seed; kept for results made with it (it has no
vector entry point: ``gymnasium.make_vec`` of it is Gymnasium's ``SyncVectorEnv``, as before).

Everything else follows the env card of :mod:`merge_env.envs.parallel_env`, seen from the host: the
observation is the host's ``(35,)`` float32 vector, the action the host's ``(2,)`` Box
(acceleration [m/s^2] in [-8, 4], lateral speed [m/s] in [-2.5, 2.5]) or, with
``meta_actions=True``, ``Discrete(5)``; the reward is the host's (named terms in
``info["reward_terms"]``); termination and truncation as there.

The target is driven by its interactive driver model (``"simulate"`` mode), or, when replaying a
case (``reset(options={"case": case})``), by its log (``target="log"``, default) with handover to
the model if the log would run into the host, or by the model from reset (``target="model"``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import numpy as np
from numpy.typing import NDArray

from merge_env import GYM_ENV_ID, GYM_ENV_ID_V0
from merge_env.config import Mode
from merge_env.envs.parallel_env import (
    REWARD_TERMS,
    EnvConfig,
    EnvExtras,
    action_space,
    check_action,
    observation_space,
)
from merge_env.envs.rewards import REWARD_PRESETS
from merge_env.envs.seeding import check_options, check_seed, next_episode_seed
from merge_env.envs.vector_env import RampMergeVectorEnv
from merge_env.sim.state import TARGET

__all__ = ["ENV_ID", "ENV_ID_V0", "RampMergeEnv", "RampMergeEnvV0", "make_vector"]

ENV_ID = GYM_ENV_ID
"""The Gymnasium id (registered by ``import merge_env``)."""

ENV_ID_V0 = GYM_ENV_ID_V0
"""The id of the env before the v1 rewards (:class:`RampMergeEnvV0`)."""


class RampMergeEnv(EnvExtras, gymnasium.Env):
    """Single-agent (host) Gymnasium env; see the module docstring. Every argument is keyword-only.

    Args:
        config: the :class:`merge_env.envs.parallel_env.EnvConfig` fields shared with the
            PettingZoo env (``mode``, ``preset``, ``road``, ``time``, ``render_mode``,
            ``meta_actions``, ``case``, ``dyn``, ``end_on_merge``, ``reward_weights``), whole.
        options: the same fields one by one, as keywords (they override ``config``'s).
        max_steps: episode length in steps (truncation; default 300 = 30 s).
        target: how a replayed case drives the target: ``"log"`` (default) or ``"model"``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array", "human"], "render_fps": 10}
    reward_preset: ClassVar[str] = "v1"
    """The version's default weights (:data:`merge_env.envs.rewards.REWARD_PRESETS`)."""
    legacy_seeds: ClassVar[bool] = False
    """The version's scenario of a seed: v0's (:func:`merge_env.envs.seeding.legacy_scenario_seed`)."""

    def __init__(
        self,
        *,
        config: EnvConfig | None = None,
        max_steps: int = 300,
        target: str = "log",
        **options: Any,
    ) -> None:
        cfg = EnvConfig.of(config, **options)
        if target not in ("log", "model"):
            raise ValueError(f"target: must be 'log' or 'model', got {target!r}")
        self.target_mode = target
        self._setup(cfg, ("host",), max_steps, REWARD_PRESETS[self.reward_preset], self.legacy_seeds)
        self.observation_space = observation_space()
        self.action_space = action_space("host", self._ep.dyn, self.meta_actions)
        self._done = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode; ``options={"case": case}`` replays a case (else simulate mode).

        ``seed`` re-seeds :attr:`np_random` and starts the episode of that seed; without it the
        episode seed is drawn from :attr:`np_random` (:mod:`merge_env.envs.seeding`).
        """
        check_seed(seed)
        super().reset(seed=seed)
        options = check_options(options)
        case = options.get("case", self.default_case if self.mode is Mode.REPLAY else None)
        self._ep.reset(next_episode_seed(seed, self.np_random), case)
        if case is not None and self.target_mode == "model":
            self._ep.release([TARGET])
        self._done = False
        return self._ep.observe("host"), {"reward_terms": dict.fromkeys(REWARD_TERMS, 0.0), "event": ""}

    def step(self, action: Any) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Advance one step with the host's action (validated; out-of-space raises, or is
        clipped with ``action_clip=True``)."""
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset()")
        cmd = check_action("host", action, self.action_space, self.meta_actions, self.action_clip)
        ev = self._ep.step({"host": cmd})
        rew, terms = self._ep.rewards("host", ev)
        self._done = ev["terminated"] or ev["truncated"]
        info = {"reward_terms": terms, "event": ev["event"]}
        return self._ep.observe("host"), rew, ev["terminated"], ev["truncated"], info



class RampMergeEnvV0(RampMergeEnv):
    """``mergebench/RampMerge-v0``: :class:`RampMergeEnv` with the ``"v0"`` reward weights (no
    time cost, no no-merge penalty; ``reward_weights`` dict overrides apply to them) and the
    scenario of each seed as before v1 (:func:`merge_env.envs.seeding.legacy_scenario_seed`)."""

    reward_preset: ClassVar[str] = "v0"
    legacy_seeds: ClassVar[bool] = True


_VECTOR_KWARGS = ("preset", "road", "time", "dyn", "reward_weights", "action_clip", "autoreset_mode")


def make_vector(num_envs: int = 1, *, max_steps: int = 300, max_episode_steps: int | None = None,
                **kwargs: Any) -> RampMergeVectorEnv:
    """``gymnasium.make_vec(ENV_ID, num_envs)``'s vector entry point: the native
    :class:`merge_env.envs.vector_env.RampMergeVectorEnv` (simulate mode; its keyword arguments:
    ``preset``, ``road``, ``time``, ``dyn``, ``reward_weights``, ``action_clip``,
    ``autoreset_mode``, ``max_steps``; ``max_episode_steps``, when given, is ``max_steps``).

    Raises:
        ValueError: an argument of the single env that the vector env does not take.
    """
    unknown = sorted(set(kwargs) - set(_VECTOR_KWARGS))
    if unknown:
        raise ValueError(f"make_vec({ENV_ID!r}): argument(s) {unknown} not supported by the vector env; "
                         f"it takes {[*_VECTOR_KWARGS, 'max_steps']}")
    steps = max_steps if max_episode_steps is None else max_episode_steps
    return RampMergeVectorEnv(num_envs, max_steps=steps, **kwargs)
