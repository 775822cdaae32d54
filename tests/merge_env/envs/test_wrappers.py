"""The what-if observation wrapper for RL agents."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3 import PPO

import merge_env
from merge_env import RampMergeVectorEnv
from merge_env.envs.gym_env import RampMergeEnv
from merge_env.envs.policies import first_safe_gap_action
from merge_env.envs.wrappers import DEFAULT_PLAN_KINDS, VectorWhatIfObservation, WhatIfObservation
from merge_env.sb3 import SB3VecEnv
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


class CountingPredictor:
    """A fitted predictor that counts its calls and the rows it is asked."""

    def __init__(self, inner):
        self.inner, self.calls, self.rows = inner, 0, []
        self.pattern_names_ = inner.pattern_names_

    def predict_proba(self, queries):
        self.calls += 1
        self.rows.append(len(queries))
        return self.inner.predict_proba(queries)


def test_vector_wrapper_of_one_env_equals_the_single_env_wrapper(predictor) -> None:
    # one seed, one scenario (same code for the single env): the same observations, exact QP
    for solver in ("qp", "closed_form"):
        single = WhatIfObservation(gym.make(merge_env.GYM_ENV_ID), predictor, solver=solver)
        vec = VectorWhatIfObservation(RampMergeVectorEnv(1), predictor, solver=solver)
        obs, _ = single.reset(seed=3)
        vobs, _ = vec.reset(seed=3)
        for _ in range(40):
            np.testing.assert_array_equal(obs, vobs[0])
            act = first_safe_gap_action(obs[:35])
            obs, *_ = single.step(act)
            vobs, *_ = vec.step(act[None])


def test_vector_wrapper_batches_refreshes_and_restarts_histories(predictor) -> None:
    pred = CountingPredictor(predictor)
    n, k, m = 6, len(DEFAULT_PLAN_KINDS), 4
    every1 = VectorWhatIfObservation(RampMergeVectorEnv(n, max_steps=8), predictor)
    every4 = VectorWhatIfObservation(RampMergeVectorEnv(n, max_steps=8), pred, refresh_every=4)
    assert every4.single_observation_space.shape == (35 + k * m,)
    a, _ = every1.reset(seed=2)
    b, _ = every4.reset(seed=2)
    assert pred.calls == 1 and pred.rows == [n * k]  # one call for every sub-environment's plans
    np.testing.assert_array_equal(a, b)
    tail = b[:, 35:]
    for step in range(1, 12):
        act = first_safe_gap_action(a[:, :35])
        a, _, term, trunc, _ = every1.step(act)
        b, *_ = every4.step(act)
        assert every4.observation_space.contains(b)
        np.testing.assert_array_equal(a[:, :35], b[:, :35])
        if step in (4, 8):  # refresh steps: the same answers as refreshing every step
            np.testing.assert_array_equal(a, b)
        elif step == 9:  # NEXT_STEP autoreset after the 8-step limit: answered at once
            np.testing.assert_array_equal(a, b)
        else:
            np.testing.assert_array_equal(b[:, 35:], tail)
        tail = b[:, 35:]
        if step == 8:
            assert (term | trunc).all()  # every episode ends at the limit
    assert pred.calls == 4  # reset, steps 4, 8 and 9 (the restarted episodes)
    with pytest.raises(ValueError, match="is a vector env; wrap it with VectorWhatIfObservation"):
        WhatIfObservation(RampMergeVectorEnv(2), predictor)
    with pytest.raises(ValueError, match="refresh_every: must be a positive int"):
        VectorWhatIfObservation(RampMergeVectorEnv(2), predictor, refresh_every=0)


def test_sb3_ppo_on_the_wrapped_vector_env(predictor) -> None:
    venv = SB3VecEnv(VectorWhatIfObservation(RampMergeVectorEnv(8, max_steps=20), predictor,
                                             refresh_every=5))
    assert venv.observation_space.shape == (35 + 4 * 4,)
    venv.reset()
    for _ in range(21):
        obs, _, dones, infos = venv.step(np.zeros((8, 2)))
    ended = [i for i, d in enumerate(dones) if d]
    assert obs.shape == (8, 51) and all(infos[i]["terminal_observation"].shape == (51,) for i in ended)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(128)
