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
    time       w.time every step (host)
    no_merge   w.no_merge on the step the episode ends (terminated or truncated) if the host
               never entered the merge lane (host)

The reward is their sum.

Weight presets (:data:`REWARD_PRESETS`, by name wherever weights are accepted):

* ``"v1"`` (the default, :data:`DEFAULT_REWARD_WEIGHTS`; ``mergebench/RampMerge-v1``): a time
  cost of -0.01 per step (-0.1 per second, -3 over a 30 s episode) and -5 for ending without a
  merge, so returns track merge success. Mean returns on the 100 scenarios of seed 0: merged
  -0.78 (the scripted :func:`merge_env.envs.policies.first_safe_gap_action`; -5.25 under a
  random policy, whose accelerations cost comfort), timed out without merging -7.53 (the zero
  action: progress +0.47, time -3, no-merge -5), collided -13.92 and off the road -18.28
  (random policy: -10, and -5 when not merged). ``tests/merge_env/envs/test_rewards.py`` checks
  this order and that the never-merging policy scores well below the scripted one
  (docs/environments/gym.md has the table).
* ``"v0"`` (``mergebench/RampMerge-v0``, for results made before the change): no time cost and
  no no-merge penalty; a time-out without merging scored +0.47, more than the pooled mean of a
  merge.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, replace

import numpy as np
from numpy.typing import NDArray

from merge_env.sim.kernels import N_REWARD_WEIGHTS, REWARD_TERMS

__all__ = ["DEFAULT_REWARD_WEIGHTS", "REWARD_PRESETS", "REWARD_TERMS", "RewardWeights"]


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
        time: every step (host; a cost: negative).
        no_merge: once, on the step the episode ends (terminated or truncated) without the host
            ever having entered the merge lane (host).
    """

    progress: float = 0.01
    comfort: float = -0.005
    lateral: float = -0.01
    merge: float = 1.0
    headway: float = -0.1
    headway_ttc: float = 2.0
    collision: float = -10.0
    off_road: float = -10.0
    time: float = -0.01
    no_merge: float = -5.0

    def __post_init__(self) -> None:
        for name, val in zip(self.__dataclass_fields__, astuple(self)):
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ValueError(f"RewardWeights.{name}: must be a finite number, got {val!r}")
            object.__setattr__(self, name, float(val))
        if self.headway_ttc < 0:
            raise ValueError(f"RewardWeights.headway_ttc: must be >= 0 s, got {self.headway_ttc}")

    def packed(self) -> NDArray[np.float64]:
        """``(10,)`` float64 in field order, for :func:`merge_env.sim.kernels.reward_row`."""
        arr = np.array(astuple(self), dtype=np.float64)
        assert arr.shape == (N_REWARD_WEIGHTS,)
        return arr

    @classmethod
    def coerce(cls, value: RewardWeights | dict[str, float] | str | None,
               base: RewardWeights | None = None) -> RewardWeights:
        """``value`` as weights: an instance, a preset name (:data:`REWARD_PRESETS`), a dict of
        field overrides of ``base`` (default :data:`DEFAULT_REWARD_WEIGHTS`), or ``None``
        (``base``)."""
        base = DEFAULT_REWARD_WEIGHTS if base is None else base
        if value is None:
            return base
        if isinstance(value, RewardWeights):
            return value
        if isinstance(value, str):
            if value not in REWARD_PRESETS:
                raise ValueError(f"reward_weights: unknown preset {value!r}; presets are "
                                 f"{sorted(REWARD_PRESETS)}")
            return REWARD_PRESETS[value]
        if isinstance(value, dict):
            unknown = set(value) - set(cls.__dataclass_fields__)
            if unknown:
                raise ValueError(f"reward_weights: unknown key(s) {sorted(unknown)}; "
                                 f"keys are {list(cls.__dataclass_fields__)}")
            return replace(base, **value)
        raise ValueError("reward_weights: expected RewardWeights, a preset name, a dict or None, "
                         f"got {type(value).__name__}")


DEFAULT_REWARD_WEIGHTS = RewardWeights()
"""The default weights (the ``"v1"`` preset; the env card's)."""

REWARD_PRESETS: dict[str, RewardWeights] = {
    "v0": RewardWeights(time=0.0, no_merge=0.0),
    "v1": DEFAULT_REWARD_WEIGHTS,
}
"""Named weight presets: ``"v0"`` (``mergebench/RampMerge-v0``'s: no time cost, no no-merge
penalty) and ``"v1"`` (the default; see the module docstring)."""
