"""One decision core: the closed loop, ``env.what_if`` answers and the RL plan-choice env hand
planners the same safety inputs (clearances, ramp margin) for the same scene."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import merge_env  # noqa: F401  (registers the env ids)
from eval import planners as P
from eval.closed_loop import ClosedLoopConfig, run_episode
from eval.rl import make_env
from eval.worlds import SimWorld, scene_history
from merge_env.envs.gym_env import ENV_ID
from merge_env.prediction.host_plans import DEFAULT_PLAN_KINDS, make_host_plans
from merge_env.prediction.whatif import what_if
from merge_env.road import merge_lane_others
from predictors.baselines import ConstantVelocityPredictor
from predictors.conformance import make_synthetic_samples

NAMES = ("front_clearance", "target_clearance", "traffic_clearance", "ramp_margin")


@pytest.fixture(scope="module")
def predictor():
    return ConstantVelocityPredictor(scale=1.0).fit(make_synthetic_samples(2, 2))


def test_env_what_if_answer_carries_every_safety_input(predictor) -> None:
    """``WhatIfAnswer.from_result(env.what_if(...))`` through ``gymnasium.make``: the four
    safety inputs are there and equal the clearance functions on the env's own scene."""
    env = gymnasium.make(ENV_ID)
    env.reset(seed=3)
    for _ in range(20):
        env.step(np.zeros(2, np.float32))
    base = env.unwrapped
    hist, dims = base.scene_history()
    plans = make_host_plans(hist, dims, base.road, DEFAULT_PLAN_KINDS, base.time)
    ans = P.WhatIfAnswer.from_result(base.what_if(plans, predictor))
    sc = base.sim_state.scene
    others = merge_lane_others(sc.kinematics()[0], sc.length[0], sc.present[0], base.road)
    assert others.shape[0] >= 1  # the scene has merge-lane traffic besides the target
    dt, hx = base.time.dt, float(hist[0, -1, 0])
    res = base.what_if(plans, predictor)
    want = {
        "front_clearance": P.front_clearance(plans.plans, hist, dims, base.road, dt),
        "target_clearance": P.target_clearance(plans.plans, res.prototypes[..., 0], dims, base.road),
        "traffic_clearance": P.traffic_clearance(plans.plans, others, dims[0], base.road, dt, host_x=hx),
        "ramp_margin": P.ramp_margin(plans.plans, hx, float(dims[0, 1]), base.road, dt),
    }
    for name in NAMES:
        got = getattr(ans, name)
        assert got is not None, name
        np.testing.assert_array_equal(got, want[name])
    # the checks read them: at least one plan stays out of the merge lane (inf clearances)
    assert not ans.enters_merge_lane().all()


def test_closed_loop_decisions_equal_the_public_what_if_answer(predictor) -> None:
    """The clearances a closed-loop decision logged are those of the public what-if path on the
    decision's scene (a fresh world of the same seed, replayed to the decision step)."""
    cfg = ClosedLoopConfig(max_time=6.0)
    res = run_episode(P.make("gap"), predictor, seed=4, config=cfg)
    world = SimWorld(4, cfg)
    d = res.decisions[0]
    assert d["step"] == 0
    log = [world.kinematics()]
    hist = scene_history(log, cfg.time.history_steps)
    dims = np.stack([world.length[:3], world.width[:3]], axis=-1)
    plans = make_host_plans(hist, dims, world.road, cfg.plan_kinds, cfg.time)
    ans = P.WhatIfAnswer.from_result(what_if(hist, dims, plans, predictor, world.road, None, cfg.time,
                                             others=world.merge_lane_others()))
    for name in NAMES:
        logged = np.array([np.inf if v is None else v for v in np.ravel(d[name])]).reshape(getattr(ans, name).shape)
        np.testing.assert_allclose(getattr(ans, name), logged, rtol=0, atol=0)


def test_rl_env_what_if_carries_the_traffic_clearance(predictor) -> None:
    env = make_env(predictor, decision_interval=1.0, max_time=20.0)
    env.reset(seed=0, options={"episode_seed": 7})
    ans = P.WhatIfAnswer.from_result(env.last_result)
    for name in NAMES:
        assert getattr(ans, name) is not None, name
    np.testing.assert_array_equal(
        ans.traffic_clearance,
        P.traffic_clearance(env.unwrapped.plans()[0], env.unwrapped.merge_lane_others(),
                            env.unwrapped.scene_history()[1][0], env.unwrapped.road,
                            env.unwrapped.time.dt, host_x=float(env.unwrapped.scene_history()[0][0, -1, 0])),
    )
