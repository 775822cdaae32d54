"""``action_clip=True``: actions outside the box are clipped into it (for wrappers that pad or
rescale actions) in the three envs; without it they raise, and non-finite actions always do."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import merge_env
from merge_env import RampMergeParallelEnv, RampMergeVectorEnv

WIDE, CLIPPED = [9.0, -4.0], [4.0, -2.5]


def _gym_step(act, **kw):
    env = gymnasium.make(merge_env.GYM_ENV_ID, **kw)
    env.reset(seed=1)
    return env.step(np.asarray(act, np.float32))[0]


def test_gym_env_clips_or_raises() -> None:
    np.testing.assert_array_equal(_gym_step(WIDE, action_clip=True), _gym_step(CLIPPED))
    with pytest.raises(ValueError, match="outside the action space"):
        _gym_step(WIDE)
    with pytest.raises(ValueError, match="non-finite"):
        _gym_step([np.nan, 0.0], action_clip=True)


def test_parallel_env_clips_both_agents() -> None:
    def step(host, target, **kw):
        env = RampMergeParallelEnv(**kw)
        env.reset(seed=1)
        obs = env.step({"host": np.asarray(host, np.float32), "target": np.asarray(target, np.float32)})[0]
        return np.concatenate([obs["host"], obs["target"]])

    np.testing.assert_array_equal(step(WIDE, [-20.0], action_clip=True), step(CLIPPED, [-8.0]))
    with pytest.raises(ValueError, match="outside the action space"):
        step(CLIPPED, [-20.0])


def test_vector_env_clips_or_raises() -> None:
    def step(act, **kw):
        env = RampMergeVectorEnv(3, **kw)
        env.reset(seed=1)
        return env.step(np.tile(act, (3, 1)))[0]

    np.testing.assert_array_equal(step(WIDE, action_clip=True), step(CLIPPED))
    with pytest.raises(ValueError, match="outside the action space"):
        step(WIDE)
    with pytest.raises(ValueError, match="non-finite"):
        step([np.nan, 0.0], action_clip=True)
