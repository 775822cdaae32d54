"""examples/rllib_two_agent.py: RLlib PPO trains both agents of the PettingZoo ramp merge (tiny
budget; skipped without ``mergebench[rllib]``)."""

from __future__ import annotations

import importlib.util
import re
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


def test_one_iteration_trains_both_policies(monkeypatch, capsys) -> None:
    mod = _example()
    results: list[dict] = []

    def recording_train(*args, **kwargs):
        results.extend(real_train(*args, **kwargs))
        return results

    real_train = mod.train
    monkeypatch.setattr(mod, "train", recording_train)
    rc = mod.main(["--iterations", "1", "--train-batch", "64", "--minibatch", "32",
                   "--epochs", "1", "--env-runners", "0", "--max-steps", "40", "--num-cpus", "2"])
    assert rc == 0
    (result,) = results
    runners = result["env_runners"]
    assert runners["num_env_steps_sampled_lifetime"] >= 64
    # both agents act every step, so each module sampled (and trained on) as many steps
    for agent in ("host", "target"):
        assert runners["num_agent_steps_sampled_lifetime"][agent] >= 64
        stats = result["learners"][agent]
        assert stats["num_module_steps_trained"] > 0
        assert all(key in stats for key in ("policy_loss", "vf_loss", "entropy"))
    # 40-step episodes: at least one ended within 64 steps, so both agents have a return mean
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert re.fullmatch(r"iteration 1: env steps +\d+  episodes +[1-9]\d*  return mean: "
                        r"host +-?\d+\.\d{3}  target +-?\d+\.\d{3}", line), line
