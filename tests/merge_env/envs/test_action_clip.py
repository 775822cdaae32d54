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


def test_supersuit_padded_spaces_run_with_action_clip() -> None:
    """SuperSuit's pad_action_space_v0 gives both agents Box(-8, 4, (2,)), widening the host's
    lateral bound past its [-2.5, 2.5]: the env raises on such actions, and with action_clip=True
    clips them (skipped where supersuit is not installed: it is no dependency of the project)."""
    ss = pytest.importorskip("supersuit")
    strict = ss.pad_action_space_v0(RampMergeParallelEnv(max_cycles=30))
    padded = strict.action_space("host")
    assert padded.shape == (2,) and padded.high[1] == 4.0 and strict.action_space("target").shape == (2,)
    strict.reset(seed=0)
    with pytest.raises(ValueError, match="outside the action space"):
        strict.step({"host": np.array([0.0, 4.0], np.float32), "target": np.zeros(2, np.float32)})
    env = ss.pad_action_space_v0(RampMergeParallelEnv(max_cycles=30, action_clip=True))
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step({a: env.action_space(a).sample() for a in env.agents})
        steps += 1
    assert 1 <= steps <= 30
