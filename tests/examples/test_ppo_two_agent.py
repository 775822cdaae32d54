"""examples/ppo_two_agent.py: independent stable-baselines3 PPO trains the host and the target of
the PettingZoo ramp merge from the README install (tiny budget)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3 import PPO

from merge_env.envs.agent_view import AgentView
from merge_env.envs.parallel_env import RampMergeParallelEnv

ROOT = Path(__file__).resolve().parents[2]


def _example():
    spec = importlib.util.spec_from_file_location("ppo_two_agent", ROOT / "examples" / "ppo_two_agent.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
def test_agent_view_is_a_gymnasium_env_of_one_agent() -> None:
    view = AgentView(RampMergeParallelEnv(max_cycles=30), "target",
                     {"host": lambda obs: np.zeros(2, np.float32)})
    assert view.action_space.shape == (1,) and view.observation_space.shape == (35,)
    check_env(view, skip_render_check=True)
    # the host's policy is asked on the host's observation, every step
    seen = []
    view.set_policy("host", lambda obs: seen.append(obs.copy()) or np.array([0.5, 0.0], np.float32))
    obs, _ = view.reset(seed=4)
    par = RampMergeParallelEnv(max_cycles=30)
    pobs, _ = par.reset(seed=4)
    np.testing.assert_array_equal(obs, pobs["target"])
    for _ in range(5):
        obs, r, *_ = view.step(np.array([-1.0], np.float32))
        np.testing.assert_array_equal(seen[-1], pobs["host"])
        pobs, prew, *_ = par.step({"host": np.array([0.5, 0.0], np.float32),
                                   "target": np.array([-1.0], np.float32)})
        np.testing.assert_array_equal(obs, pobs["target"])
        assert r == prew["target"]
    with pytest.raises(ValueError, match="policies: expected one for each of"):
        AgentView(RampMergeParallelEnv(), "host", {})


def test_both_policies_train_and_the_example_reports(capsys) -> None:
    mod = _example()
    torch.set_num_threads(1)
    models, history = mod.train(1, 64, n_steps=32, batch_size=32, max_steps=20)
    assert set(models) == {"host", "target"} and len(history) == 1
    for i, (agent, model) in enumerate(models.items()):
        assert model.num_timesteps == 64
        assert model.action_space.shape == ((2,) if agent == "host" else (1,))
        assert np.isfinite(history[0][agent])  # 20-step episodes ended within 64 steps
        # trained: its weights left the initial ones (the same seed initialises them alike)
        other = "target" if agent == "host" else "host"
        fresh = PPO("MlpPolicy", AgentView(RampMergeParallelEnv(), agent, {other: lambda obs: None}),
                    n_steps=32, batch_size=32, seed=i, device="cpu")
        before = list(fresh.policy.parameters())
        after = list(model.policy.parameters())
        assert [b.shape for b in before] == [a.shape for a in after]
        assert any(not torch.equal(b, a) for b, a in zip(before, after))
    res = mod.evaluate(models, 2, max_steps=20)
    assert sum(res["outcomes"].values()) == 2
    assert mod.main(["--rounds", "1", "--steps-per-round", "32", "--n-steps", "32",
                     "--eval-episodes", "1", "--max-steps", "20"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert re.fullmatch(r"round 1: mean training return host +-?\d+\.\d{3}  target +-?\d+\.\d{3}", out[0])
    assert re.fullmatch(r"evaluation, 1 episodes: \w+ 1; mean return host +-?\d+\.\d{3}  "
                        r"target +-?\d+\.\d{3}", out[1])
