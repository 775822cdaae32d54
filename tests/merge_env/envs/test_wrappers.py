"""The what-if observation wrapper for RL agents."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from merge_env.envs.gym_env import RampMergeEnv
from merge_env.envs.wrappers import DEFAULT_PLAN_KINDS, WhatIfObservation
from predictors.baselines import ConstantVelocityPredictor
from predictors.conformance import make_synthetic_samples


@pytest.fixture(scope="module")
def predictor():
    return ConstantVelocityPredictor().fit(make_synthetic_samples(6, 4, seed=1))


@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
def test_wrapper_appends_probabilities_and_passes_check_env(predictor) -> None:
    base = RampMergeEnv()
    env = WhatIfObservation(base, predictor)
    k, m = len(DEFAULT_PLAN_KINDS), 4
    n0 = int(np.prod(base.observation_space.shape))
    assert env.observation_space.shape == (n0 + k * m,)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    raw, _ = base.reset(seed=0)
    np.testing.assert_array_equal(obs[:n0], np.asarray(raw).ravel())
    probs = obs[n0:].reshape(k, m)
    np.testing.assert_allclose(probs.sum(1), 1.0, atol=1e-5)
    np.testing.assert_allclose(probs, env.last_result.probs, atol=1e-6)
    obs2, *_ = env.step(env.action_space.sample() * 0)
    assert obs2.shape == obs.shape
    check_env(env, skip_render_check=True)


def test_wrapper_dict_space_and_errors(predictor) -> None:
    class DictObs(gym.ObservationWrapper):
        def __init__(self, env):
            super().__init__(env)
            self.observation_space = gym.spaces.Dict({"state": env.observation_space})

        def observation(self, observation):
            return {"state": observation}

    env = WhatIfObservation(DictObs(RampMergeEnv()), predictor, plan_kinds=("wait", "keep"))
    obs, _ = env.reset(seed=1)
    assert obs["what_if"].shape == (2, 4) and env.observation_space.contains(obs)

    class NoScene(gym.Env):
        observation_space = gym.spaces.Box(0, 1, (2,))
        action_space = gym.spaces.Discrete(2)

    with pytest.raises(ValueError, match="scene_history"):
        WhatIfObservation(NoScene(), predictor)
    with pytest.raises(ValueError, match="plan kind"):
        WhatIfObservation(RampMergeEnv(), predictor, plan_kinds=())
