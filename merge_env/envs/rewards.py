"""Reward of the environments: the named per-step terms and their weights.

One formula (:func:`merge_env.sim.kernels.reward_row`) serves every environment and path (the
parallel / gym env's scalar step, the vector env's batch and fused steps, the tests' numpy oracle);
:class:`RewardWeights` holds its weights, settable by users through the environments'
``reward_weights`` argument (like highway-env's reward config keys). Terms, in order
(:data:`REWARD_TERMS`)::

    progress   w.progress * (distance travelled this step)              [m]
    comfort    w.comfort * a^2                                         [(m/s^2)^2]
    lateral    w.lateral * vy^2 (host)                                  [(m/s)^2]
    merge      w.merge on the step the host enters the merge lane (host)
    headway    w.headway while the host-target TTC is below w.headway_ttc [s]
    collision  w.collision if the agent's body overlaps another
    off_road   w.off_road if the host leaves the road or runs out of ramp (host)

The reward is their sum.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import numpy as np
from numpy.typing import NDArray

from merge_env.sim.kernels import N_REWARD_WEIGHTS, REWARD_TERMS

__all__ = ["DEFAULT_REWARD_WEIGHTS", "REWARD_TERMS", "RewardWeights"]


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (signed: a penalty has a negative weight).

    Attributes:
        progress: per metre travelled [1/m].
        comfort: per (m/s^2)^2 of acceleration squared.
        lateral: per (m/s)^2 of lateral speed squared (host).
        merge: once, on the step the host's reference point enters the merge lane (host).
        headway: per step while the host-target time to collision is below ``headway_ttc``.
        headway_ttc: time-to-collision threshold of the headway term [s].
        collision: once, on the step the agent's body overlaps another.
        off_road: once, on the step the host leaves the road or runs out of ramp (host).
    """

    progress: float = 0.01
    comfort: float = -0.005
    lateral: float = -0.01
    merge: float = 1.0
    headway: float = -0.1
    headway_ttc: float = 2.0
    collision: float = -10.0
    off_road: float = -10.0

    def __post_init__(self) -> None:
        for name, val in zip(self.__dataclass_fields__, astuple(self)):
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ValueError(f"RewardWeights.{name}: must be a finite number, got {val!r}")
            object.__setattr__(self, name, float(val))
        if self.headway_ttc < 0:
            raise ValueError(f"RewardWeights.headway_ttc: must be >= 0 s, got {self.headway_ttc}")

    def packed(self) -> NDArray[np.float64]:
        """``(8,)`` float64 in field order, for :func:`merge_env.sim.kernels.reward_row`."""
        arr = np.array(astuple(self), dtype=np.float64)
        assert arr.shape == (N_REWARD_WEIGHTS,)
        return arr

    @classmethod
    def coerce(cls, value: RewardWeights | dict[str, float] | None) -> RewardWeights:
        """``value`` as weights: an instance, a dict of field overrides, or ``None`` (defaults)."""
        if value is None:
            return DEFAULT_REWARD_WEIGHTS
        if isinstance(value, RewardWeights):
            return value
        if isinstance(value, dict):
            unknown = set(value) - set(cls.__dataclass_fields__)
            if unknown:
                raise ValueError(f"reward_weights: unknown key(s) {sorted(unknown)}; "
                                 f"keys are {list(cls.__dataclass_fields__)}")
            return cls(**value)
        raise ValueError(f"reward_weights: expected RewardWeights, a dict or None, got {type(value).__name__}")


DEFAULT_REWARD_WEIGHTS = RewardWeights()
"""The default weights (the env card's)."""
