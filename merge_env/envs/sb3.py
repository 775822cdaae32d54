"""stable-baselines3 ``VecEnv`` adapter over the natively batched :class:`RampMergeVectorEnv`.

PPO's ``n_steps`` counts steps *per sub-environment*: SB3's default 2048 with 64 envs collects
131,072 steps before the first update, so set it for the batch (the docs build runs this):

>>> from stable_baselines3 import PPO
>>> from merge_env.envs.vector_env import RampMergeVectorEnv
>>> from merge_env.sb3 import SB3VecEnv
>>> env = SB3VecEnv(RampMergeVectorEnv(8))
>>> model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, seed=0).learn(512)
>>> model.num_timesteps
512

SB3 drives ``num_envs`` sub-environments that all advance in one numpy / numba step. The
adapter switches the vector env to ``SAME_STEP`` autoreset (SB3's convention): a sub-environment
that ends returns its next episode's first observation, with the last one in
``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]`` set when the episode
was cut by the time limit rather than terminated. ``infos[i]["event"]`` names how an episode ended
(only on ending steps: per-env dicts cost more than the step itself); the batched infos of the
latest step (``event`` codes, ``reward_terms``) are in :attr:`SB3VecEnv.last_infos`.

Seeding: :meth:`SB3VecEnv.seed` (what ``PPO(..., seed=s)`` calls) sets the seed of the next
:meth:`reset`; the vector env takes one seed for all sub-environments (the first of SB3's
``seed + i``), and a reset without a seed continues from the vector env's ``np_random``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv

from merge_env.envs.vector_env import EVENTS, RampMergeVectorEnv

__all__ = ["SB3VecEnv"]


class SB3VecEnv(VecEnv):
    """A stable-baselines3 ``VecEnv`` of the sub-environments of ``venv`` (see the module
    docstring).

    Args:
        venv: the batched env, or a vector wrapper of it (e.g.
            :class:`merge_env.envs.wrappers.VectorWhatIfObservation`: the policy then sees the
            what-if probabilities); its autoreset mode is set to ``SAME_STEP``.
    """

    def __init__(self, venv: RampMergeVectorEnv | gymnasium.vector.VectorWrapper) -> None:
        if not isinstance(getattr(venv, "unwrapped", venv), RampMergeVectorEnv):
            raise ValueError(f"SB3VecEnv: expected a RampMergeVectorEnv or a wrapper of one, "
                             f"got {type(venv).__name__}")
        venv.autoreset_mode = AutoresetMode.SAME_STEP
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: NDArray[np.float64] | None = None
        self.last_infos: dict[str, Any] = {}

    def reset(self) -> NDArray[np.float32]:
        """Reset every sub-environment (with the seed set by :meth:`seed`, if any)."""
        obs, self.last_infos = self.venv.reset(seed=self._seeds[0])
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: NDArray[Any]) -> None:
        """Store the actions ``(num_envs, 2)`` of the next :meth:`step_wait`."""
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)

    def step_wait(self) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_], list[dict[str, Any]]]:
        """Step every sub-environment; returns ``(obs, rewards, dones, infos)`` (SB3 convention)."""
        if self._actions is None:
            raise RuntimeError("SB3VecEnv: step_wait() without step_async()")
        obs, reward, terminated, truncated, infos = self.venv.step(self._actions)
        self._actions = None
        self.last_infos = infos
        dones = terminated | truncated
        out: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        final = infos["final_obs"]
        for i in np.flatnonzero(dones).tolist():
            out[i] = {"terminal_observation": final[i], "event": EVENTS[int(infos["event"][i])],
                      "TimeLimit.truncated": bool(truncated[i] and not terminated[i])}
        return obs, reward.astype(np.float32), dones, out

    def close(self) -> None:
        """Close the vector env."""
        self.venv.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """The vector env's attribute ``attr_name``, once per index (the sub-environments share it)."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set an attribute of the vector env (shared by every sub-environment: ``indices`` must
        be all of them)."""
        if len(list(self._get_indices(indices))) != self.num_envs:
            raise ValueError("SB3VecEnv.set_attr: the sub-environments share one vector env; "
                             "set attributes on all of them (indices=None)")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None,
                   **method_kwargs: Any) -> list[Any]:
        """Not available: the sub-environments are rows of one batched env, not env objects."""
        raise NotImplementedError(
            f"SB3VecEnv.env_method({method_name!r}): the sub-environments are rows of one "
            "RampMergeVectorEnv; call its methods on SB3VecEnv.venv")

    def env_is_wrapped(self, wrapper_class: type[gymnasium.Wrapper], indices: Any = None) -> list[bool]:
        """No sub-environment is wrapped (they are rows of one batched env)."""
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[NDArray[np.uint8] | None]:
        """The batched env does not render."""
        return [None for _ in range(self.num_envs)]
