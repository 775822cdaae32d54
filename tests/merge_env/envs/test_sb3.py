"""The stable-baselines3 adapter over the batched env, used as SB3 users use a VecEnv."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from merge_env.envs.vector_env import RampMergeVectorEnv
from merge_env.sb3 import SB3VecEnv

N, LIMIT = 6, 12


def _actions(k: int) -> np.ndarray:
    return np.tile([0.5 * np.sin(k / 3.0), -0.3], (N, 1))


def test_autoreset_is_sb3s_and_matches_the_next_step_env():
    """Each done sub-env returns its next episode's first observation and the last one in
    terminal_observation: the same two observations the NEXT_STEP env shows one step apart."""
    ref = RampMergeVectorEnv(N, max_steps=LIMIT)
    ref_obs = [ref.reset(seed=4)[0]]
    for k in range(LIMIT + 1):
        ref_obs.append(ref.step(_actions(k))[0])
    env = SB3VecEnv(RampMergeVectorEnv(N, max_steps=LIMIT))
    env.seed(4)
    obs = env.reset()
    np.testing.assert_array_equal(obs, ref_obs[0])
    seen_done = False
    for k in range(LIMIT):
        env.step_async(_actions(k))
        obs, rew, dones, infos = env.step_wait()
        assert rew.shape == (N,) and dones.dtype == bool and len(infos) == N
        for i in range(N):
            if dones[i]:  # ended at step k + 1: the reference resets it on step k + 2
                seen_done = True
                np.testing.assert_array_equal(infos[i]["terminal_observation"], ref_obs[k + 1][i])
                np.testing.assert_array_equal(obs[i], ref_obs[k + 2][i])
                assert infos[i]["TimeLimit.truncated"] == (k + 1 == LIMIT and infos[i]["event"] == "")
            elif not seen_done:
                np.testing.assert_array_equal(obs[i], ref_obs[k + 1][i])
                assert infos[i] == {}
        if dones.any():
            break
    assert seen_done  # the time limit ends every episode by step LIMIT


def test_vec_monitor_vec_normalize_evaluate_policy_and_ppo():
    torch.set_num_threads(1)
    venv = VecMonitor(SB3VecEnv(RampMergeVectorEnv(N, max_steps=LIMIT)))
    env = VecNormalize(venv)
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"net_arch": [16]})
    model.learn(total_timesteps=N * 32)
    lengths = [ep["l"] for ep in model.ep_info_buffer]
    assert lengths and all(1 <= n <= LIMIT for n in lengths)  # VecMonitor saw whole episodes
    assert LIMIT in lengths  # time-limit endings counted at the limit, not one step later
    mean, std = evaluate_policy(model, env, n_eval_episodes=2 * N)
    assert np.isfinite(mean) and np.isfinite(std)
    assert env.get_attr("num_envs") == [N] * N and env.env_is_wrapped(VecMonitor) == [False] * N
    with pytest.raises(NotImplementedError, match="venv"):
        env.env_method("render")


def test_ppo_on_the_adapter_is_reproducible(ppo_params):
    def run(seed):
        return ppo_params(SB3VecEnv(RampMergeVectorEnv(4, max_steps=40)), seed, 64)

    a, b = run(0), run(0)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_rejects_other_envs():
    with pytest.raises(ValueError, match="RampMergeVectorEnv"):
        SB3VecEnv(object())  # type: ignore[arg-type]
