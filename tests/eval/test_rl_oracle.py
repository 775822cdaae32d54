"""The oracle prediction source of the plan-choice vector env (``PlanChoiceVecEnv("oracle")``):
its one-hot probabilities are the pattern the target really takes when the host executes the
plan, checked by running each plan in an independent world and matching the realised target
path to the plan's prototypes."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from eval.rl import CRITICAL_PRESET, N_BASE, PlanChoiceEnv, PlanChoiceVecEnv
from eval.worlds import scene_history
from merge_env.prediction.prototypes import make_host_plans
from merge_env.prediction.queries import build_queries
from merge_env.samples import DEFAULT_PATTERNS
from merge_env.sim.state import HOST, TARGET

M = len(DEFAULT_PATTERNS)


def _realised_patterns(world: type, seed: int, cfg, pre_steps: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Run every candidate plan of the scene of episode ``seed`` (after the host followed
    ``pre_steps (S, 2)``) for the whole horizon in a fresh ``world`` (the reference world of
    tests/eval/reference_world.py: sim_step on one episode, not the engine); returns the index of the
    prototype nearest (RMSE of x) to the target's realised path per plan ``(K,)`` and the plans."""
    t_h, h = cfg.time.horizon_steps, cfg.time.history_steps

    def world_now() -> tuple[Any, list[np.ndarray]]:
        w = world(seed, cfg)
        log = [w.kinematics()]
        for xy in [] if pre_steps is None else pre_steps:
            w.step(xy)
            log.append(w.kinematics())
        return w, log

    w, log = world_now()
    hist = scene_history(log, h)
    dims = np.stack([w.length[:3], w.width[:3]], axis=-1)
    plans = make_host_plans(hist, dims, w.road, cfg.plan_kinds, cfg.time).plans
    assert plans.shape[1] == t_h  # each plan is run for the whole horizon
    q = build_queries(np.repeat(hist[None], len(plans), 0), np.repeat(dims[None], len(plans), 0),
                      plans, w.road, None, cfg.time)
    out = []
    for a, plan in enumerate(plans):
        w, _ = world_now()  # the same episode, from the same scene
        xs = []
        for xy in plan:
            w.step(xy)
            xs.append(w.kinematics()[TARGET, 0])
        rmse = np.sqrt(np.mean((q.prototypes[a] - np.asarray(xs)[None, :]) ** 2, axis=-1))
        out.append(int(np.argmin(rmse)))
    return np.array(out), plans


def test_oracle_probabilities_are_the_realised_pattern_of_each_plan(reference_world) -> None:
    n = 3
    env = PlanChoiceVecEnv("oracle", n, preset=CRITICAL_PRESET)
    env.seed(11)
    obs = env.reset()
    k_n = len(env.plan_kinds)
    assert env.observation_space.shape == (N_BASE + k_n * M,)
    seeds = [info["episode_seed"] for info in env.reset_infos]
    assert seeds == [int(np.random.default_rng(11 + i).integers(0, 2**31 - 1)) for i in range(n)]
    seen = set()
    wait = env.plan_kinds.index("wait")
    first_plans = []
    for i, s in enumerate(seeds):
        g, plans = _realised_patterns(reference_world, s, env.cfg, None)
        first_plans.append(plans)
        np.testing.assert_array_equal(obs[i, N_BASE:].reshape(k_n, M), np.eye(M)[g])
        seen.update(g.tolist())
    # one decision of `wait` later (the oracle branches from step 5 with the episode's own noise)
    obs, _, dones, _ = env.step(np.full(n, wait))
    assert not dones.any()
    for i, s in enumerate(seeds):
        pre = first_plans[i][wait][: env.cfg.decision_steps]
        g, _ = _realised_patterns(reference_world, s, env.cfg, pre)
        np.testing.assert_array_equal(obs[i, N_BASE:].reshape(k_n, M), np.eye(M)[g])
        seen.update(g.tolist())
    assert len(seen) >= 2  # the answers depend on the plan / scene: not one constant pattern


def test_oracle_sentinel_is_checked() -> None:
    with pytest.raises(ValueError, match="'oracle'"):
        PlanChoiceVecEnv("orcale", 2)
    with pytest.raises(ValueError, match="predict_proba"):
        PlanChoiceVecEnv(object(), 2)


def test_oracle_terminal_observation_is_branched_where_the_episode_ended(reference_world) -> None:
    """An env that ends inside a decision interval (it merges, collides or runs out of ramp at
    one of the interval's steps) is observed in the state it ended in: its terminal
    observation's oracle probabilities are the realised patterns of plans run from that state
    with the episode's own innovations (an independent world replaying the host's points), and
    its base features are the single env's."""
    n = 6
    env = PlanChoiceVecEnv("oracle", n, max_time=10.0)
    env.seed(3)
    env.reset()
    k_n = len(env.plan_kinds)
    singles = [PlanChoiceEnv(max_time=10.0) for _ in range(n)]
    seeds = [s.reset(seed=3 + i)[1]["episode_seed"] for i, s in enumerate(singles)]
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(20):
        acts = rng.integers(0, k_n, n)
        _, _, dones, infos = env.step(acts)
        for i, single in enumerate(singles):
            o, _, term, trunc, _ = single.step(int(acts[i]))
            assert bool(dones[i]) == (term or trunc)
            if term:
                final = infos[i]["terminal_observation"]
                np.testing.assert_allclose(final[:N_BASE], o, atol=1e-3)
                pre = np.array([k[HOST, :2] for k in single._log[1:]])
                g, _ = _realised_patterns(reference_world, seeds[i], env.cfg, pre)
                np.testing.assert_array_equal(final[N_BASE:].reshape(k_n, M), np.eye(M)[g])
                checked += 1
            if term or trunc:
                seeds[i] = single.reset()[1]["episode_seed"]
    assert checked >= 3
