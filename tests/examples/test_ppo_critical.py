"""examples/ppo_critical.py: the state-only arm's env and the evaluation's episode counting."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from eval.rl import N_BASE, PlanChoiceVecEnv
from predictors.conformance import make_synthetic_samples
from predictors.registry import make

ROOT = Path(__file__).resolve().parents[2]


def _example():
    spec = importlib.util.spec_from_file_location("ppo_critical", ROOT / "examples" / "ppo_critical.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class FixedModel:
    """A 'trained model' that always picks one plan."""

    def __init__(self, action: int) -> None:
        self.action = action

    def predict(self, obs, deterministic=True):
        return np.full(len(obs), self.action), None


def test_state_only_env_and_first_episodes_of_every_env() -> None:
    mod = _example()
    uniform = make("uniform").fit(make_synthetic_samples(3, 3))
    env = mod.make_env("none", uniform, 5)
    assert env.observation_space.shape == (N_BASE,) and env.reset().shape == (mod.N_ENVS, N_BASE)
    full = mod.make_env("uniform", uniform, 5)
    assert isinstance(full, PlanChoiceVecEnv) and full.observation_space.shape[0] > N_BASE
    ahead = full.plan_kinds.index("merge_ahead")
    rate = mod.success_rate(FixedModel(ahead), mod.make_env("none", uniform, 5), 16)
    # the same as stepping every env to the end of its first episode by hand
    venv = mod.make_env("uniform", uniform, 5)
    venv.reset()
    first: dict[int, bool] = {}
    while len(first) < mod.N_ENVS:
        _, _, dones, infos = venv.step(np.full(mod.N_ENVS, ahead))
        for i in np.flatnonzero(dones):
            first.setdefault(int(i), infos[i]["event"] == "merged")
    assert rate == np.mean(list(first.values()))
