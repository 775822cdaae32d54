"""Actuation noise (``DynamicsParams.accel_noise``) through every env as users make them: the
noise comes from the env's own seeded generator, so a seed still fixes the episode, and it acts."""

import gymnasium
import numpy as np
import pytest

import merge_env  # noqa: F401  (registers the Gymnasium id)
from merge_env import GYM_ENV_ID, RampMergeParallelEnv
from merge_env.envs.vector_env import RampMergeVectorEnv
from merge_env.sim.dynamics import DynamicsParams

NOISY = DynamicsParams(accel_noise=0.5)


def _gym_run(dyn, seed=3, steps=30):
    env = gymnasium.make(GYM_ENV_ID, dyn=dyn)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, _, term, trunc, _ = env.step(np.array([0.3, 0.0], dtype=np.float32))
        out.append(obs)
        if term or trunc:
            break
    env.close()
    return np.stack(out)


def test_gym_env_with_noise_is_seeded_and_noisy():
    a, b = _gym_run(NOISY), _gym_run(NOISY)
    assert np.array_equal(a, b)  # same seed, same episode
    quiet = _gym_run(None)
    n = min(len(a), len(quiet))
    assert not np.array_equal(a[:n], quiet[:n])  # the noise acts on the host's motion
    assert np.isfinite(a).all()


def _parallel_run(dyn, seed=1, steps=20):
    env = RampMergeParallelEnv(dyn=dyn)
    obs, _ = env.reset(seed=seed)
    out = [obs["host"]]
    for _ in range(steps):
        obs = env.step({a: np.zeros(env.action_space(a).shape, dtype=np.float32) for a in env.agents})[0]
        if "host" not in obs:
            break
        out.append(obs["host"])
    return np.stack(out)


def test_parallel_env_with_noise_is_seeded_and_noisy():
    a, b = _parallel_run(NOISY), _parallel_run(NOISY)
    assert np.array_equal(a, b)
    quiet = _parallel_run(None)
    n = min(len(a), len(quiet))
    assert not np.array_equal(a[:n], quiet[:n])


@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_vector_env_with_noise_is_seeded(mode):
    def run():
        env = RampMergeVectorEnv(8, dyn=NOISY, max_steps=40, autoreset_mode=mode)
        obs, _ = env.reset(seed=5)
        acts = np.zeros((8, 2), dtype=np.float32)
        out = [obs]
        for _ in range(60):  # past max_steps: autoresets too
            obs = env.step(acts)[0]
            out.append(obs)
        return np.stack(out)

    a, b = run(), run()
    assert np.array_equal(a, b)
    assert np.isfinite(a).all()
