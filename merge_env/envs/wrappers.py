"""Gymnasium wrappers for RL agents.

:class:`WhatIfObservation` appends, to each observation of a host environment, the reaction
probabilities of the target under the host's candidate plans: the ``K`` plans of
:func:`merge_env.prediction.prototypes.make_host_plans` (kinds configurable) are scored with
:func:`merge_env.prediction.whatif.what_if` and the ``(K, M)`` probabilities are flattened (plan-major) and
appended, plans least to most progressive (:class:`merge_env.prediction.prototypes.PlanKind`
order, :attr:`WhatIfObservation.plan_kinds`). The wrapped environment must expose ``scene_history() -> (history (3, H1, 4),
dims (3, 2))``, ``road`` and ``time`` (on itself or on ``env.unwrapped``), as the mergebench
environments do. Nothing in the environment is advanced or mutated by the query.

:class:`VectorWhatIfObservation` does the same for every sub-environment of
:class:`merge_env.envs.vector_env.RampMergeVectorEnv` at once: it keeps each scenario's history
of host, target and front (restarted at autoresets, padded like the single env's
``scene_history()``), and answers all due scenarios with one
:func:`merge_env.prediction.whatif.what_if_batch` call: the plans of all scenarios in one batched
build, one batched prototype build and one ``predict_proba`` call. By default it solves no OSQP
problem (:attr:`merge_env.prediction.whatif.QuerySolver.CLOSED_FORM`; the single-env wrapper
defaults to the exact ``QP``, its values before the batched path). Both wrappers take
``refresh_every=N``: the probabilities are recomputed every ``N`` steps (a decision interval; a
scenario that starts an episode is answered at once) and repeated in between.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from merge_env.prediction.host_plans import DEFAULT_PLAN_KINDS, plan_order
from merge_env.prediction.whatif import (
    ProbabilisticPredictor,
    QuerySolver,
    WhatIfBatch,
    WhatIfResult,
    what_if_batch,
)

__all__ = ["DEFAULT_PLAN_KINDS", "VectorWhatIfObservation", "WhatIfObservation"]


_KEY = "what_if"


def _plan_kinds(plan_kinds: Sequence[str]) -> tuple[str, ...]:
    """The kinds' names, least to most progressive (at least one)."""
    kinds = tuple(str(getattr(k, "value", k)) for k in plan_kinds)
    out = tuple(kinds[i] for i in plan_order(kinds)) if kinds else ()
    if not out:
        raise ValueError("WhatIfObservation: needs at least one plan kind")
    return out


def _n_patterns(predictor: Any, n_patterns: int | None) -> int:
    """M: ``n_patterns``, else the length of the predictor's ``pattern_names_``, else 4."""
    return int(n_patterns if n_patterns is not None
               else len(getattr(predictor, "pattern_names_", ()) or ()) or 4)


def _refresh_steps(refresh_every: int) -> int:
    if isinstance(refresh_every, bool) or not isinstance(refresh_every, (int, np.integer)) or refresh_every < 1:
        raise ValueError(f"refresh_every: must be a positive int (steps), got {refresh_every!r}")
    return int(refresh_every)


def _check_answer(probs_shape: tuple[int, ...], k: int, m: int) -> None:
    if probs_shape[-2:] != (k, m):
        raise ValueError(f"WhatIfObservation: predictor answered {probs_shape[-2:]}, expected "
                         f"({k}, {m}); pass n_patterns")


def _box_with_probs(base: spaces.Box, extra: int) -> spaces.Box:
    """``base`` flattened with ``extra`` entries in ``[0, 1]`` appended."""
    low = np.concatenate([np.asarray(base.low, np.float64).ravel(), np.zeros(extra)])
    high = np.concatenate([np.asarray(base.high, np.float64).ravel(), np.ones(extra)])
    dtype = base.dtype if np.issubdtype(base.dtype, np.floating) else np.float32
    return spaces.Box(low.astype(dtype), high.astype(dtype), dtype=dtype)


def _scene_source(env: gym.Env) -> Any:
    for obj in (env, getattr(env, "unwrapped", None)):
        if obj is not None and callable(getattr(obj, "scene_history", None)):
            return obj
    raise ValueError(
        f"WhatIfObservation: {type(env).__name__} has no scene_history(); wrap a mergebench "
        "host environment"
    )


class WhatIfObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Append what-if reaction probabilities ``(K * M,)`` to the host's observation.

    For a :class:`gymnasium.spaces.Box` observation space the probabilities are concatenated to
    the flattened observation (the new space is a flat Box, bounds ``[0, 1]`` for the appended
    entries); for a :class:`gymnasium.spaces.Dict` space they are added under the key
    ``"what_if"`` as a ``(K, M)`` Box.

    Args:
        env: a host environment exposing ``scene_history()``, ``road`` and ``time``.
        predictor: a fitted predictor (``predict_proba``).
        plan_kinds: host plan kinds (:func:`merge_env.prediction.prototypes.make_host_plans`).
        n_patterns: M, the number of patterns the predictor answers (default: the length of
            the predictor's ``pattern_names_`` or 4).
        proto_cfg: prototype configuration passed to :func:`merge_env.prediction.whatif.what_if`.
        refresh_every: recompute the probabilities every this many steps (and at reset); the
            latest are repeated in between.
        solver: :class:`merge_env.prediction.whatif.QuerySolver` (default ``QP``: exact).

    Attributes:
        last_result: the latest :class:`merge_env.prediction.whatif.WhatIfResult` (``None`` before reset).
    """

    def __init__(
        self,
        env: gym.Env,
        predictor: ProbabilisticPredictor,
        plan_kinds: Sequence[str] = DEFAULT_PLAN_KINDS,
        n_patterns: int | None = None,
        proto_cfg: Any = None,
        refresh_every: int = 1,
        solver: QuerySolver | str = QuerySolver.QP,
    ) -> None:
        if isinstance(env, gym.vector.VectorEnv):
            raise ValueError(f"WhatIfObservation: {type(env).__name__} is a vector env; wrap it with "
                             "VectorWhatIfObservation")
        gym.utils.RecordConstructorArgs.__init__(self, predictor=predictor, plan_kinds=plan_kinds,
                                                 n_patterns=n_patterns, proto_cfg=proto_cfg,
                                                 refresh_every=refresh_every, solver=solver)
        gym.ObservationWrapper.__init__(self, env)
        self._source = _scene_source(env)
        self.predictor = predictor
        self.plan_kinds = _plan_kinds(plan_kinds)
        self.n_patterns = _n_patterns(predictor, n_patterns)
        self.proto_cfg = proto_cfg
        self.refresh_every = _refresh_steps(refresh_every)
        self.solver = QuerySolver(solver)
        self.last_result: WhatIfResult | None = None
        self._age = 0  # steps since the last query
        k = len(self.plan_kinds)
        base = env.observation_space
        if isinstance(base, spaces.Box):
            self.observation_space = _box_with_probs(base, k * self.n_patterns)
        elif isinstance(base, spaces.Dict):
            if _KEY in base.spaces:
                raise ValueError(f"WhatIfObservation: observation space already has key {_KEY!r}")
            self.observation_space = spaces.Dict(
                {**base.spaces, _KEY: spaces.Box(0.0, 1.0, (k, self.n_patterns), np.float32)}
            )
        else:
            raise ValueError(
                f"WhatIfObservation: supports Box and Dict observation spaces, got {type(base).__name__}"
            )

    def query(self) -> WhatIfResult:
        """Run the what-if query for the current scene (no environment state changes): the
        batched query of :func:`merge_env.prediction.whatif.what_if_batch` for one scene."""

        src = self._source
        history, dims = src.scene_history()
        answer = what_if_batch(np.asarray(history)[None], np.asarray(dims)[None], self.predictor,
                               src.road, self.plan_kinds, src.time, self.proto_cfg,
                               solver=self.solver)
        _check_answer(answer.probs.shape, len(self.plan_kinds), self.n_patterns)
        result = answer.scene(0)
        self.last_result = result
        return result

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env; the first observation is answered afresh."""
        self._age = self.refresh_every
        return super().reset(**kwargs)

    def observation(self, observation: Any) -> Any:
        """The observation with the what-if probabilities appended (recomputed every
        ``refresh_every`` steps)."""
        if self.last_result is None or self._age >= self.refresh_every:
            self.query()
            self._age = 0
        self._age += 1
        probs = self.last_result.probs
        if isinstance(self.observation_space, spaces.Dict):
            return {**observation, _KEY: probs.astype(np.float32)}
        dtype = self.observation_space.dtype
        flat = np.asarray(observation).ravel()
        return np.concatenate([flat, np.clip(probs.ravel(), 0.0, 1.0)]).astype(dtype)


class VectorWhatIfObservation(gym.vector.VectorWrapper):
    """Append what-if reaction probabilities ``(K * M,)`` to every sub-environment's observation
    of a :class:`merge_env.envs.vector_env.RampMergeVectorEnv` (module docstring).

    The observation of each sub-environment is its ``(35,)`` host observation followed by the
    ``(K, M)`` probabilities, plan-major, plans least to most progressive (the layout of
    :class:`WhatIfObservation`). With ``SAME_STEP`` autoreset, ``infos["final_obs"]`` of an
    ended sub-environment carries the probabilities of its last answer. ``stable-baselines3``:
    :class:`merge_env.envs.sb3.SB3VecEnv` takes this wrapper.

    Args:
        env: a ``RampMergeVectorEnv`` (or a wrapper of one).
        predictor: a fitted predictor (``predict_proba``), called once per answering step with
            the queries of every due sub-environment.
        plan_kinds: host plan kinds. n_patterns: M (default as :class:`WhatIfObservation`).
        proto_cfg: prototype configuration.
        refresh_every: recompute every this many steps (a decision interval; sub-environments
            that start an episode are answered at once).
        solver: :class:`merge_env.prediction.whatif.QuerySolver` (default ``CLOSED_FORM``: no
            OSQP call).

    Attributes:
        last_answer: the latest :class:`merge_env.prediction.whatif.WhatIfBatch` and the
            sub-environments it answered, ``(answer, rows)`` (``None`` before reset).
    """

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        predictor: ProbabilisticPredictor,
        plan_kinds: Sequence[str] = DEFAULT_PLAN_KINDS,
        n_patterns: int | None = None,
        proto_cfg: Any = None,
        refresh_every: int = 1,
        solver: QuerySolver | str = QuerySolver.CLOSED_FORM,
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not callable(getattr(base, "agent_kinematics", None)):
            raise ValueError(f"VectorWhatIfObservation: {type(base).__name__} has no agent_kinematics(); "
                             "wrap a mergebench RampMergeVectorEnv")
        self._base = base
        self.predictor = predictor
        self.plan_kinds = _plan_kinds(plan_kinds)
        self.n_patterns = _n_patterns(predictor, n_patterns)
        self.proto_cfg = proto_cfg
        self.refresh_every = _refresh_steps(refresh_every)
        self.solver = QuerySolver(solver)
        k, b = len(self.plan_kinds), self.num_envs
        self.single_observation_space = _box_with_probs(env.single_observation_space, k * self.n_patterns)
        self.observation_space = batch_space(self.single_observation_space, b)
        self.last_answer: tuple[WhatIfBatch, NDArray[np.int64]] | None = None
        h1 = base.time.history_steps + 1
        self._hist = np.zeros((b, 3, h1, 4))
        self._dims = np.zeros((b, 3, 2))
        self._probs = np.zeros((b, k, self.n_patterns))
        self._age = np.zeros(b, np.int64)
        self._ended = np.zeros(b, bool)

    @property
    def autoreset_mode(self) -> AutoresetMode:
        """The wrapped env's autoreset mode (settable: :class:`merge_env.envs.sb3.SB3VecEnv` sets
        ``SAME_STEP``)."""
        return self.env.autoreset_mode

    @autoreset_mode.setter
    def autoreset_mode(self, value: Any) -> None:
        self.env.autoreset_mode = value
        self._metadata = None  # follow the wrapped env's metadata

    def _answer(self, rows: NDArray[np.int64]) -> None:
        """Answer the what-if query of sub-environments ``rows`` (one batched call)."""
        ans = what_if_batch(self._hist[rows], self._dims[rows], self.predictor, self._base.road,
                            self.plan_kinds, self._base.time, self.proto_cfg, solver=self.solver)
        _check_answer(ans.probs.shape, len(self.plan_kinds), self.n_patterns)
        self._probs[rows] = ans.probs
        self._age[rows] = 0
        self.last_answer = (ans, rows)

    def _with_probs(self, obs: NDArray[np.float32], probs: NDArray[np.float64]) -> NDArray[np.float32]:
        flat = np.clip(probs.reshape(len(obs), -1), 0.0, 1.0)
        return np.concatenate([obs, flat], axis=1).astype(self.single_observation_space.dtype)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset every sub-environment and answer all of them."""
        obs, infos = self.env.reset(seed=seed, options=options)
        kin = self._base.agent_kinematics()
        self._hist[:] = kin[:, :, None, :]
        self._dims[:] = self._base.agent_dims()
        self._ended[:] = False
        self._answer(np.arange(self.num_envs))
        return self._with_probs(obs, self._probs), infos

    def step(self, actions: Any) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_],
                                         NDArray[np.bool_], dict[str, Any]]:
        """Step every sub-environment; append the (possibly refreshed) probabilities."""
        obs, reward, terminated, truncated, infos = self.env.step(actions)
        ended = terminated | truncated
        same_step = self.env.autoreset_mode is AutoresetMode.SAME_STEP
        fresh = ended if same_step else self._ended  # rows whose state starts an episode
        kin = self._base.agent_kinematics()
        hist = self._hist
        hist[:, :, :-1] = hist[:, :, 1:].copy()
        hist[:, :, -1] = kin
        if fresh.any():
            hist[fresh] = kin[fresh][:, :, None, :]
            self._dims[fresh] = self._base.agent_dims()[fresh]
        if same_step and "final_obs" in infos:
            infos["final_obs"] = self._with_probs(infos["final_obs"], self._probs)
        self._age += 1
        due = np.flatnonzero((self._age >= self.refresh_every) | fresh)
        if due.size:
            self._answer(due)
        self._ended = np.zeros_like(ended) if same_step else ended
        return self._with_probs(obs, self._probs), reward, terminated, truncated, infos
