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


def test_mean_and_95_percent_t_interval() -> None:
    mean, half = _example().mean_ci([0.5, 0.7])
    # t(0.975, 1 dof) = 12.7062, standard error 0.1
    assert mean == 0.6 and abs(half - 1.27062) < 1e-4


def test_four_arm_grid_runs_with_the_oracle_arm(capsys) -> None:
    mod = _example()
    oracle_env = mod.make_env("oracle", mod.ORACLE, 5)
    assert isinstance(oracle_env, PlanChoiceVecEnv) and oracle_env.oracle
    probs = oracle_env.reset()[:, N_BASE:].reshape(mod.N_ENVS, len(oracle_env.plan_kinds), -1)
    assert set(np.unique(probs)) == {0.0, 1.0} and (probs.sum(axis=-1) == 1.0).all()  # one-hot
    assert mod.main(["--arms", "none", "oracle", "--seeds", "0", "--timesteps", "16",
                     "--eval-episodes", "16", "--fixed-plans", "merge_ahead"]) == 0
    out = capsys.readouterr().out
    ahead = oracle_env.plan_kinds.index("merge_ahead")
    fixed = mod.success_rate(FixedModel(ahead), mod.make_env("none", make("uniform").fit(make_synthetic_samples(3, 3)), 10_000), 16)
    assert f"always merge_ahead merged without collision per seed: {fixed:.3f}" in out
    for arm in ("none", "oracle"):
        line = next(x for x in out.splitlines() if x.startswith(f"{arm} ") and "per seed" in x)
        rate = float(line.split("per seed:")[1].split()[0])
        assert 0.0 <= rate <= 1.0 and rate * 16 == round(rate * 16)  # a share of 16 episodes
    assert "grid wall time" in out
