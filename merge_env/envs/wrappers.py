"""Gymnasium wrappers for RL agents.

:class:`WhatIfObservation` appends, to each observation of a host environment, the reaction
probabilities of the target under the host's candidate plans: the ``K`` plans of
:func:`merge_env.prediction.prototypes.make_host_plans` (kinds configurable) are scored with
:func:`merge_env.prediction.whatif.what_if` and the ``(K, M)`` probabilities are flattened (plan-major) and
appended, plans least to most progressive (:class:`merge_env.prediction.prototypes.PlanKind`
order, :attr:`WhatIfObservation.plan_kinds`). The wrapped environment must expose ``scene_history() -> (history (3, H1, 4),
dims (3, 2))``, ``road`` and ``time`` (on itself or on ``env.unwrapped``), as the mergebench
environments do. Nothing in the environment is advanced or mutated by the query.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from merge_env.prediction.prototypes import DEFAULT_PLAN_KINDS, make_host_plans, plan_order
from merge_env.prediction.whatif import ProbabilisticPredictor, WhatIfResult, what_if

__all__ = ["DEFAULT_PLAN_KINDS", "WhatIfObservation"]


_KEY = "what_if"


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
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, predictor=predictor, plan_kinds=plan_kinds,
                                                 n_patterns=n_patterns, proto_cfg=proto_cfg)
        gym.ObservationWrapper.__init__(self, env)
        self._source = _scene_source(env)
        self.predictor = predictor
        kinds = tuple(str(getattr(k, "value", k)) for k in plan_kinds)
        self.plan_kinds = tuple(kinds[i] for i in plan_order(kinds)) if kinds else ()
        if not self.plan_kinds:
            raise ValueError("WhatIfObservation: needs at least one plan kind")
        m = n_patterns if n_patterns is not None else len(getattr(predictor, "pattern_names_", ()) or ()) or 4
        self.n_patterns = int(m)
        self.proto_cfg = proto_cfg
        self.last_result: WhatIfResult | None = None
        k = len(self.plan_kinds)
        base = env.observation_space
        if isinstance(base, spaces.Box):
            extra = k * self.n_patterns
            low = np.concatenate([np.asarray(base.low, np.float64).ravel(), np.zeros(extra)])
            high = np.concatenate([np.asarray(base.high, np.float64).ravel(), np.ones(extra)])
            dtype = base.dtype if np.issubdtype(base.dtype, np.floating) else np.float32
            self.observation_space = spaces.Box(low.astype(dtype), high.astype(dtype), dtype=dtype)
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
        """Run the what-if query for the current scene (no environment state changes)."""

        src = self._source
        history, dims = src.scene_history()
        road, time = src.road, src.time
        plans = make_host_plans(history, dims, road, self.plan_kinds, time)
        result = what_if(history, dims, plans, self.predictor, road, self.proto_cfg, time)
        if result.probs.shape != (len(self.plan_kinds), self.n_patterns):
            raise ValueError(
                f"WhatIfObservation: predictor answered {result.probs.shape}, expected "
                f"({len(self.plan_kinds)}, {self.n_patterns}); pass n_patterns"
            )
        self.last_result = result
        return result

    def observation(self, observation: Any) -> Any:
        """The observation with the what-if probabilities appended."""
        probs = self.query().probs
        if isinstance(self.observation_space, spaces.Dict):
            return {**observation, _KEY: probs.astype(np.float32)}
        dtype = self.observation_space.dtype
        flat = np.asarray(observation).ravel()
        return np.concatenate([flat, np.clip(probs.ravel(), 0.0, 1.0)]).astype(dtype)
