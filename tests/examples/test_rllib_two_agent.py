"""examples/rllib_two_agent.py: RLlib PPO trains both agents of the PettingZoo ramp merge (tiny
budget; skipped without ``mergebench[rllib]``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("ray.rllib.algorithms.ppo", reason="needs the rllib extra (ray[rllib])")

ROOT = Path(__file__).resolve().parents[2]


def _example():
    spec = importlib.util.spec_from_file_location(
        "rllib_two_agent", ROOT / "examples" / "rllib_two_agent.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_one_iteration_trains_both_policies() -> None:
    mod = _example()
    (result,) = mod.train(1, num_cpus=2, train_batch=64, minibatch=32, epochs=1,
                          env_runners=0, max_steps=40, seed=0)
    runners = result["env_runners"]
    assert runners["num_env_steps_sampled_lifetime"] >= 64
    # both agents act every step, so each module sampled (and trained on) as many steps
    for agent in ("host", "target"):
        assert runners["num_agent_steps_sampled_lifetime"][agent] >= 64
        stats = result["learners"][agent]
        assert stats["num_module_steps_trained"] > 0
        assert all(key in stats for key in ("policy_loss", "vf_loss", "entropy"))
    # 40-step episodes: at least one ended within 64 steps, so both agents have a return mean
    returns = mod.episode_returns(result)
    assert set(returns) == {"host", "target"}
    assert all(r is not None for r in returns.values())
