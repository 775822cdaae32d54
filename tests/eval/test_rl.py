"""RL: the decision-level env with the what-if observation wrapper, the policy adapter planner,
and the PPO example on a tiny budget."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch

import merge_env
from eval.closed_loop import ClosedLoopConfig, run_episode
from eval.planners import PlannerObservation, WhatIfAnswer
from eval.rl import N_BASE, PlanChoiceEnv, PlanChoiceVecEnv, PolicyPlanner, make_env, make_vec_env
from merge_env.samples import DEFAULT_PATTERNS
from predictors.conformance import make_synthetic_samples
from predictors.registry import make

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def uniform():
    return make("uniform").fit(make_synthetic_samples(3, 3))


class FixedPolicy:
    def __init__(self, action: int) -> None:
        self.action = action
        self.seen: list[np.ndarray] = []

    def predict(self, obs, deterministic=True):
        self.seen.append(np.asarray(obs))
        return np.array(self.action), None


def test_env_observation_is_state_plus_reaction_probabilities(uniform) -> None:
    env = make_env(uniform, render_mode="rgb_array")
    k, m = len(env.unwrapped.plan_kinds), len(DEFAULT_PATTERNS)
    assert env.unwrapped.plan_kinds == ("abort", "wait", "merge_behind", "merge_ahead")
    obs, info = env.reset(seed=3)
    assert obs.shape == (N_BASE + k * m,) and env.observation_space.contains(obs)
    np.testing.assert_allclose(obs[N_BASE:], 1.0 / m, atol=1e-6)  # the uniform predictor
    # the wrapper describes exactly the plans the action indexes
    res = env.last_result
    np.testing.assert_array_equal(res.queries.host_plan, env.unwrapped.plans()[0])
    # the policy adapter rebuilds the same observation from a closed-loop decision's inputs
    hist, dims = env.unwrapped.scene_history()
    o = PlannerObservation.from_scene(hist, dims, env.unwrapped.road, time=0.0)
    pol = FixedPolicy(1)
    assert PolicyPlanner(pol).choose(o, WhatIfAnswer.from_result(res)) == 1
    np.testing.assert_allclose(pol.seen[-1], obs, atol=1e-6)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    total = 0.0
    for _ in range(60):
        obs, r, term, trunc, info = env.step(3)  # merge ahead every time
        total += r
        if term or trunc:
            break
    assert term and (info["merged"] or info["end_reason"] == "collision")
    with pytest.raises(ValueError, match="outside"):
        env.step(7)


def test_same_seed_same_episode(uniform) -> None:
    a, b = PlanChoiceEnv(), PlanChoiceEnv()
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    np.testing.assert_array_equal(oa, ob)
    for act in (1, 1, 2, 0):
        ra = a.step(act)
        rb = b.step(act)
        np.testing.assert_allclose(ra[0], rb[0], atol=1e-6)
        assert ra[2:4] == rb[2:4]


def test_policy_planner_in_closed_loop(uniform) -> None:
    """The adapter runs in the closed-loop runner; a policy that ignores the probabilities picks
    the same plan with the oracle answer, so all its decisions are consistent."""
    res = run_episode(PolicyPlanner(FixedPolicy(3)), uniform, seed=6,
                      config=ClosedLoopConfig(decision_interval=0.5, max_time=6.0))
    assert res.n_decisions >= 1
    for d in res.decisions:
        assert d["chosen_name"] == "merge_ahead"
        assert d["truth_choice"] == 3 and d["label"] == "consistent"  # the policy ignores the truth


def test_ppo_example_tiny_budget(tmp_path) -> None:
    spec = importlib.util.spec_from_file_location("ppo_host", ROOT / "examples" / "ppo_host.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rc = mod.main(["--timesteps", "256", "--n-steps", "64", "--n-envs", "8", "--predictor", "uniform",
                   "--train-cases", "6", "--eval-episodes", "1", "--out", str(tmp_path),
                   "--no-progress"])
    assert rc == 0
    res = json.loads((tmp_path / "ppo_result.json").read_text())
    assert res["timesteps"] == 256 and res["train_wall_s"] > 0
    assert {"ppo/uniform", "gap/uniform", "risk/uniform"} <= set(res["summary"])
    assert (tmp_path / "ppo_host.zip").is_file()
    assert (tmp_path / "eval" / "decisions.jsonl").is_file()


def test_batched_vec_env_matches_single_envs(uniform) -> None:
    """The natively batched VecEnv gives the observations, rewards and episode ends of the
    single wrapped envs with the same seeds, across automatic resets.

    The candidate plans come from one batched solve in the VecEnv and one solve per env here:
    identical where the closed form solves a plan, within OSQP's tolerance (eps 1e-5, 1e-4 with
    slack) where it falls back to OSQP (make_host_plans_batch), which the congested scenes with
    a stopped host do; the states then agree to millimetres and the observations to 1e-3."""
    n = 3
    vec = make_vec_env(uniform, n_envs=n, max_time=8.0)
    vec.seed(5)
    obs_v = vec.reset()
    singles = [make_env(uniform, max_time=8.0) for _ in range(n)]
    obs_s = np.stack([e.reset(seed=5 + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_allclose(obs_v, obs_s, atol=1e-6)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(24):
        acts = rng.choice([0, 1, 1, 2, 3], n)
        vec.step_async(acts)
        obs_v, rew_v, done_v, info_v = vec.step_wait()
        for i, e in enumerate(singles):
            o, r, term, trunc, _ = e.step(int(acts[i]))
            assert bool(done_v[i]) == (term or trunc)
            assert rew_v[i] == pytest.approx(r, abs=1e-4)
            if term or trunc:
                np.testing.assert_allclose(info_v[i]["terminal_observation"], o, atol=1e-3)
                o, _ = e.reset()
                ended += 1
            np.testing.assert_allclose(obs_v[i], o, atol=1e-3)
    assert ended >= 3


def test_gymnasium_env_checker(uniform) -> None:
    from gymnasium.utils.env_checker import check_env

    check_env(PlanChoiceEnv(render_mode="rgb_array"))
    check_env(make_env(uniform), skip_render_check=True)


def test_plan_choice_vec_env_with_sb3_tools(uniform) -> None:
    """VecMonitor, VecNormalize, evaluate_policy and PPO on the batched plan-choice env."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    vec = PlanChoiceVecEnv(uniform, n_envs=4, max_time=4.0)
    assert isinstance(make_vec_env(uniform, n_envs=2), PlanChoiceVecEnv)
    vec.seed(0)
    env = VecNormalize(VecMonitor(vec))
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"net_arch": [16]})
    model.learn(total_timesteps=64)
    limit = round(4.0 / 0.5)  # decisions before the time limit
    lengths = [ep["l"] for ep in model.ep_info_buffer]
    assert lengths and all(1 <= n_dec <= limit for n_dec in lengths)
    mean, _ = evaluate_policy(model, env, n_eval_episodes=4)
    assert np.isfinite(mean)
    with pytest.raises(ValueError, match="n_envs"):
        PlanChoiceVecEnv(uniform, n_envs=0)


def test_registered_id_with_time_limit_and_event() -> None:
    env = gymnasium.make(merge_env.PLAN_CHOICE_ENV_ID)
    assert isinstance(env.unwrapped, PlanChoiceEnv) and env.spec.max_episode_steps == 80
    events = []
    for action in (0, 2):  # "abort" never merges (times out); "merge_behind" at once collides here
        env.reset(seed=10)
        n = 0
        while True:
            _, _, term, trunc, info = env.step(action)
            n += 1
            if term or trunc:
                break
        events.append((n, term, info["event"]))
    assert events == [(79, False, ""), (21, True, "collision")]


def test_critical_id_is_the_plan_choice_env_on_critical_scenarios() -> None:
    env = gymnasium.make(merge_env.PLAN_CHOICE_CRITICAL_ENV_ID)
    base = env.unwrapped
    assert isinstance(base, PlanChoiceEnv) and env.spec.max_episode_steps == 80
    assert base.road.ramp_end - base.road.gore == pytest.approx(35.0)
    # no fixed merge plan always works there (targets that refuse, a short ramp)
    for plan in ("merge_behind", "merge_ahead"):
        a = base.plan_kinds.index(plan)
        events = []
        for seed in range(20):
            env.reset(seed=seed)
            while True:
                _, _, term, trunc, info = env.step(a)
                if term or trunc:
                    break
            events.append(info["event"])
        assert 2 <= sum(e != "merged" for e in events) <= 18, (plan, events)
    with pytest.raises(ValueError, match="the preset is CRITICAL_PRESET"):
        gymnasium.make(merge_env.PLAN_CHOICE_CRITICAL_ENV_ID, preset="i80_congested")
