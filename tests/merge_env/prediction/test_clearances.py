"""The plan-level safety inputs of many scenes at once equal one call per scene
(:func:`merge_env.prediction.clearances.plan_clearances_scenes`, the batched what-if's path)."""

from __future__ import annotations

import gymnasium
import numpy as np

import merge_env  # noqa: F401  (registers the env ids)
from merge_env.envs.gym_env import ENV_ID
from merge_env.prediction.clearances import plan_clearances, plan_clearances_scenes
from merge_env.prediction.host_plans import DEFAULT_PLAN_KINDS, make_host_plans
from merge_env.road import merge_lane_others

NAMES = ("front_clearance", "target_clearance", "traffic_clearance", "ramp_margin")


def _scenes():
    """Three real scenes (gymnasium.make, 20 steps in), their plans and merge-lane traffic."""
    env = gymnasium.make(ENV_ID)
    out = []
    for seed in (3, 4, 5):
        env.reset(seed=seed)
        for _ in range(20):
            env.step(np.zeros(2, np.float32))
        base = env.unwrapped
        hist, dims = base.scene_history()
        plans = make_host_plans(hist, dims, base.road, DEFAULT_PLAN_KINDS, base.time).plans
        sc = base.sim_state.scene
        others = merge_lane_others(sc.kinematics()[0], sc.length[0], sc.present[0], base.road)
        out.append((hist, dims, plans, others))
    return out, base.road, base.time.dt


def test_scenes_equal_one_call_per_scene() -> None:
    scenes, road, dt = _scenes()
    assert max(s[3].shape[0] for s in scenes) >= 2  # padding is exercised
    hist = np.stack([s[0] for s in scenes])
    dims = np.stack([s[1] for s in scenes])
    plans = np.stack([s[2] for s in scenes])
    n, k, t = plans.shape[:3]
    # target prototypes: the target holding its speed, then 2 m/s^2 slower / faster
    tx, tv = hist[:, 1, -1, 0], hist[:, 1, -1, 2]
    ts = dt * np.arange(1, t + 1)
    protos = np.stack([tx[:, None] + (tv[:, None] + a * ts) * ts for a in (-2.0, 0.0, 2.0)], axis=1)
    protos = np.broadcast_to(protos[:, None], (n, k, 3, t))
    # scene 0: its traffic; scene 1: none known; scene 2: an empty lane
    others = [scenes[0][3], None, np.zeros((0, 3))]
    got = plan_clearances_scenes(plans, hist, dims, protos, road, dt, others)
    for i in range(n):
        want = plan_clearances(plans[i], hist[i], dims[i], protos[i], road, dt, others[i])
        for name in NAMES:
            w, g = getattr(want, name), getattr(got[i], name)
            if w is None:
                assert g is None, (i, name)
            else:
                np.testing.assert_array_equal(g, w, err_msg=f"scene {i} {name}")
    assert got[1].traffic_clearance is None
    assert np.all(got[2].traffic_clearance == np.inf)
    # with every scene's traffic (different counts, padded): each scene as alone
    full = plan_clearances_scenes(plans, hist, dims, protos, road, dt, [s[3] for s in scenes])
    for i, s in enumerate(scenes):
        want = plan_clearances(plans[i], hist[i], dims[i], protos[i], road, dt, s[3])
        np.testing.assert_array_equal(full[i].traffic_clearance, want.traffic_clearance)
