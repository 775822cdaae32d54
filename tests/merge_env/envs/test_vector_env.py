import numpy as np
import pytest

from merge_env.envs.vector_env import EVENTS, RampMergeVectorEnv


def _run(seed, n=40, B=16):
    env = RampMergeVectorEnv(B, max_steps=25)
    obs, _ = env.reset(seed=seed)
    acts = np.tile([0.8, 0.0], (B, 1))
    out = [obs]
    for _ in range(n):
        obs, _r, _term, _trunc, _info = env.step(acts)
        out.append(obs)
    return np.array(out), env


def test_shapes_spaces_and_determinism():
    a, env = _run(1)
    b, _ = _run(1)
    assert np.array_equal(a, b)
    assert a.shape == (41, 16, 35) and a.dtype == np.float32
    assert env.observation_space.contains(a[-1])
    assert env.single_action_space.shape == (2,)


def test_next_step_autoreset():
    env = RampMergeVectorEnv(4, max_steps=5)
    env.reset(seed=0)
    acts = np.zeros((4, 2))
    for _k in range(5):
        obs, r, term, trunc, info = env.step(acts)
    assert trunc.all() and not term.any()  # time limit after 5 steps
    obs, r, term, trunc, info = env.step(acts)  # autoreset step
    assert (r == 0).all() and not (term | trunc).any()
    assert (env.sim.scene.t == 0).all()
    assert (obs[:, 34] == 0).all()  # elapsed fraction restarts
    assert set(info["event"].tolist()) <= set(range(len(EVENTS)))


def test_matches_single_scenario_dynamics():
    """Sub-environments are independent: scenario b's trajectory does not depend on the batch."""
    env_a = RampMergeVectorEnv(3, max_steps=100)
    env_a.reset(seed=9)
    env_b = RampMergeVectorEnv(3, max_steps=100)
    env_b.reset(seed=9)
    acts_a = np.zeros((3, 2))
    acts_b = acts_a.copy()
    acts_b[2] = [2.0, 0.0]  # only scenario 2 differs
    for _ in range(20):
        oa, *_ = env_a.step(acts_a)
        ob, *_ = env_b.step(acts_b)
    assert np.array_equal(oa[:2], ob[:2]) and not np.array_equal(oa[2], ob[2])


def test_bad_actions_raise():
    env = RampMergeVectorEnv(2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(ValueError, match="outside"):
        env.step(np.array([[0.0, 0.0], [5.0, 0.0]]))
    with pytest.raises(ValueError, match="num_envs"):
        RampMergeVectorEnv(0)
