"""The seeding contract of the three envs (merge_env.envs.seeding), tried as Gymnasium, PettingZoo
and stable-baselines3 users meet it: envs made with ``gymnasium.make`` (spec set, so
``check_env`` runs its reset-determinism checks), the what-if wrapper, and PPO with a seed."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import merge_env
from merge_env.envs.parallel_env import RampMergeParallelEnv
from merge_env.envs.seeding import next_episode_seed
from merge_env.envs.vector_env import RampMergeVectorEnv
from merge_env.envs.wrappers import WhatIfObservation
from predictors.baselines import ConstantVelocityPredictor
from predictors.conformance import make_synthetic_samples

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version"),
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized space"),
]


def test_next_episode_seed_uses_the_given_seed_or_continues_the_generator():
    assert next_episode_seed(17, np.random.default_rng(0)) == 17
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    assert [next_episode_seed(None, a) for _ in range(3)] == [next_episode_seed(None, b) for _ in range(3)]
    with pytest.raises(ValueError, match="seed: must be a non-negative int"):
        next_episode_seed(-1, a)


def test_check_env_on_made_env_its_unwrapped_and_the_wrapper():
    env = gymnasium.make(merge_env.GYM_ENV_ID)
    assert env.spec is not None  # else check_env skips the reset-seed determinism checks
    check_env(env, skip_render_check=True)
    check_env(env.unwrapped, skip_render_check=True)
    pred = ConstantVelocityPredictor().fit(make_synthetic_samples(6, 4, seed=1))
    wrapped = WhatIfObservation(gymnasium.make(merge_env.GYM_ENV_ID), pred)
    assert wrapped.spec is not None
    check_env(wrapped, skip_render_check=True)


def _episode_starts(env, reset):
    """First observations of reset(seed=5) and two unseeded resets that follow."""
    return [reset(env, 5)] + [reset(env, None) for _ in range(2)]


@pytest.mark.parametrize("make, reset", [
    (lambda: gymnasium.make(merge_env.GYM_ENV_ID), lambda e, s: e.reset(seed=s)[0]),
    (RampMergeParallelEnv, lambda e, s: np.concatenate(list(e.reset(seed=s)[0].values()))),
    (lambda: RampMergeVectorEnv(3), lambda e, s: e.reset(seed=s)[0]),
], ids=["gym", "parallel", "vector"])
def test_unseeded_resets_continue_from_the_seeded_generator(make, reset):
    a = _episode_starts(make(), reset)
    b = _episode_starts(make(), reset)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    # the unseeded episodes are new episodes, not repeats of the seeded one
    assert not np.array_equal(a[0], a[1]) and not np.array_equal(a[1], a[2])
    # and never-seeded envs still draw fresh episodes
    e1, e2 = make(), make()
    assert not np.array_equal(reset(e1, None), reset(e2, None))


def test_sb3_ppo_with_the_same_seed_gives_identical_parameters(ppo_params):
    def run(seed):  # short episodes: several unseeded resets within the 1,024 steps
        return ppo_params(gymnasium.make(merge_env.GYM_ENV_ID, max_steps=40), seed, 256)

    a, b = run(0), run(0)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = run(1)
    assert any(not np.array_equal(x, y) for x, y in zip(a, c))
