"""Shared helpers of the env tests."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest


@pytest.fixture
def ppo_params() -> Callable[..., list[np.ndarray]]:
    """``ppo_params(env, seed, n_steps)``: the policy parameters after SB3 PPO (16-unit MLP, one
    epoch, CPU, 1 thread) learned 1,024 steps on ``env``."""
    import torch
    from stable_baselines3 import PPO

    def run(env: Any, seed: int, n_steps: int) -> list[np.ndarray]:
        torch.set_num_threads(1)
        model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=64, n_epochs=1, seed=seed,
                    device="cpu", policy_kwargs={"net_arch": [16]})
        model.learn(total_timesteps=1024)
        return [p.detach().numpy().copy() for p in model.policy.parameters()]

    return run
