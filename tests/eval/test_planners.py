"""Planners: ordering, the baselines' decision rules on planted answers, the registry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from eval import planners as P
from merge_env.road import RoadGeometry

PATTERNS = ("yield_strong", "yield_mild", "pass_mild", "pass_strong")
PLANS = ("abort", "wait", "merge_behind", "merge_ahead")


def _obs(**kw: float) -> P.PlannerObservation:
    base = dict(
        time=0.0, host_x=150.0, host_y=24.0, host_v=5.0, target_x=130.0, target_v=5.0,
        front_x=170.0, front_v=5.0, host_length=4.5, target_length=4.5, front_length=4.5,
        lag_gap=15.5, lead_gap=15.5, behind_gap=-24.5, dist_to_ramp_end=52.3, in_merge_lane=False,
    )  # fmt: skip
    base.update(kw)
    return P.PlannerObservation(**base)


def _answer(probs: np.ndarray, crit: np.ndarray) -> P.WhatIfAnswer:
    return P.WhatIfAnswer(probs, crit, PLANS, PATTERNS)


def test_order_plans_least_to_most_progressive() -> None:
    names = ("merge_ahead", "merge_behind", "wait", "abort")
    idx = P.order_plans(names)
    assert [names[i] for i in idx] == list(PLANS)
    with pytest.raises(ValueError, match="unknown plan"):
        P.order_plans(("merge_ahead", "fly"))
    with pytest.raises(ValueError, match="unique"):
        P.order_plans(("wait", "wait"))


def test_planners_pick_by_plan_kind_not_by_row_and_refuse_unnamed_plans() -> None:
    """The same answer with its rows reversed gives the same chosen plan kind; an answer whose
    plans are unnamed (plan_0..) is an error for every built-in planner."""
    rng = np.random.default_rng(0)
    probs = rng.dirichlet(np.ones(4), size=4)
    crit = np.array([[0.0] * 4, [0.1] * 4, [0.3] * 4, [0.45] * 4])
    fwd = P.WhatIfAnswer(probs, crit, PLANS, PATTERNS)
    rev = P.WhatIfAnswer(probs[::-1], crit[::-1], PLANS[::-1], PATTERNS)
    assert P.PlanKind is __import__("merge_env.prediction.prototypes", fromlist=["PlanKind"]).PlanKind
    assert fwd.ranks().tolist() == [0, 1, 2, 4] and rev.ranks().tolist() == [4, 2, 1, 0]
    unnamed = P.WhatIfAnswer(probs, crit, ("plan_0", "plan_1", "plan_2", "plan_3"), PATTERNS)
    for name in ("gap", "risk", "risk_bounded", "yield_gate"):
        planner = P.make(name)
        assert PLANS[planner.choose(_obs(), fwd)] == PLANS[::-1][planner.choose(_obs(), rev)]
        with pytest.raises(ValueError, match="not plan kinds"):
            planner.choose(_obs(), unnamed)
    assert PLANS[P.make("risk").choose(_obs(), fwd)] == "merge_ahead"


def test_observation_from_scene_gaps() -> None:
    road = RoadGeometry.i80()
    hist = np.zeros((3, 11, 4))
    hist[:, -1] = [[150.0, 24.0, 5.0, 0.0], [130.0, 20.13, 6.0, 0.0], [170.0, 20.13, 7.0, 0.0]]
    dims = np.array([[4.0, 1.8], [5.0, 1.8], [4.5, 1.8]])
    obs = P.PlannerObservation.from_scene(hist, dims, road, time=2.5)
    assert obs.lag_gap == pytest.approx(150 - 4 - 130)
    assert obs.lead_gap == pytest.approx(170 - 4.5 - 150)
    assert obs.behind_gap == pytest.approx(130 - 5 - 150)
    assert obs.dist_to_ramp_end == pytest.approx(202.3 - 150)
    assert not obs.in_merge_lane and obs.time == 2.5
    assert obs.as_vector().shape == (8,)
    assert obs.as_dict() == dataclasses.asdict(obs) and list(obs.as_dict())[:2] == ["time", "host_x"]
    assert obs.as_dict()["lead_gap"] == pytest.approx(170 - 4.5 - 150)
    with pytest.raises(ValueError, match="expected"):
        P.PlannerObservation.from_scene(hist[:2], dims, road)


def test_gap_planner_rules() -> None:
    gap = P.make("gap")
    ans = _answer(np.full((4, 4), 0.25), np.zeros((4, 4)))
    assert PLANS[gap.choose(_obs(), ans)] == "merge_ahead"  # both gaps fine
    assert PLANS[gap.choose(_obs(lag_gap=2.0), ans)] == "wait"  # target too close behind
    assert PLANS[gap.choose(_obs(lag_gap=-10.0, behind_gap=8.0), ans)] == "merge_behind"
    assert PLANS[gap.choose(_obs(lead_gap=1.0), ans)] == "wait"
    assert not gap.uses_predictions


def test_risk_planner_threshold_and_fallback() -> None:
    risk = P.make("risk", threshold=0.5)
    crit = np.tile(np.array([0.0, 0.2, 0.8, 1.0]), (4, 1))
    probs = np.zeros((4, 4))
    probs[:, 0] = 1.0
    probs[3] = [0.0, 0.0, 0.5, 0.5]  # merge_ahead: E[Cr] = 0.9
    probs[2] = [0.5, 0.5, 0.0, 0.0]  # merge_behind: E[Cr] = 0.1
    assert PLANS[risk.choose(_obs(), _answer(probs, crit))] == "merge_behind"
    np.testing.assert_allclose(P.expected_criticality(probs, crit), [0.0, 0.0, 0.1, 0.9])
    # nothing acceptable: the least progressive plan
    bad = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    assert risk.choose(_obs(), _answer(bad, crit)) == 0
    assert P.make("risk", threshold=1.0).choose(_obs(), _answer(bad, crit)) == 3


def test_yield_gate_planner() -> None:
    gate = P.make("yield_gate")
    crit = np.zeros((4, 4))
    yields = np.tile([0.6, 0.1, 0.2, 0.1], (4, 1))
    passes = np.tile([0.1, 0.1, 0.3, 0.5], (4, 1))
    assert PLANS[gate.choose(_obs(), _answer(yields, crit))] == "merge_ahead"
    assert PLANS[gate.choose(_obs(), _answer(passes, crit))] == "wait"
    # the target has passed (entirely ahead of the host): merge behind it
    assert PLANS[gate.choose(_obs(behind_gap=2.0), _answer(yields, crit))] == "merge_behind"
    assert PLANS[P.make("risk").choose(_obs(behind_gap=2.0), _answer(yields, crit + 10))] == "merge_behind"


def test_answer_validation_and_oracle() -> None:
    with pytest.raises(ValueError, match="sum to 1"):
        _answer(np.full((4, 4), 0.3), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="shape"):
        _answer(np.full((3, 4), 0.25), np.zeros((3, 4)))
    o = P.WhatIfAnswer.oracle([0, 3, 1, 2], np.ones((4, 4)), PLANS, PATTERNS)
    np.testing.assert_array_equal(o.probs.argmax(axis=1), [0, 3, 1, 2])
    assert o.probs.sum() == 4.0
    with pytest.raises(ValueError, match=r"0\.\.3"):
        P.WhatIfAnswer.oracle([0, 4, 1, 2], np.ones((4, 4)), PLANS, PATTERNS)


def test_registry() -> None:
    assert {"gap", "risk", "yield_gate"} <= set(P.available())
    with pytest.raises(ValueError, match="unknown planner"):
        P.make("nope")
    with pytest.raises(ValueError, match="threshold"):
        P.make("risk", threshold=-1.0)
    P.register("test_always_wait", lambda: P.YieldGatePlanner(p_min=1.0))
    try:
        with pytest.raises(ValueError, match="already"):
            P.register("test_always_wait", P.RiskPlanner)
        assert isinstance(P.make("test_always_wait"), P.YieldGatePlanner)
    finally:
        P.unregister("test_always_wait")


def test_front_clearance_known_values() -> None:
    road = RoadGeometry.i80()
    hist = np.zeros((3, 11, 4))
    hist[:, -1] = [[150.0, 23.79, 5.0, 0.0], [130.0, 20.13, 5.0, 0.0], [170.0, 20.13, 2.0, 0.0]]
    dims = np.array([[4.0, 1.8], [4.0, 1.8], [5.0, 1.8]])
    t = 0.1 * np.arange(1, 31)
    stay = np.stack([150 + 5 * t, np.full(30, 23.79)], axis=-1)  # never enters lane 6
    into = np.stack([150 + 5 * t, np.full(30, 20.13)], axis=-1)  # in lane 6 from step 1
    fc = P.front_clearance(np.stack([stay, into]), hist, dims, road, 0.1)
    assert fc[0] == np.inf
    # front rear 165 + 2 t, host front 150 + 5 t: the gap shrinks to 15 - 3 * 3.0 = 6 m
    assert fc[1] == pytest.approx(6.0)
    ans = P.WhatIfAnswer(np.full((2, 4), 0.25), np.zeros((2, 4)), ("wait", "merge_ahead"), PATTERNS, fc)
    np.testing.assert_array_equal(ans.clear_of_front(7.0), [True, False])
    assert P.make("risk", min_front_gap=7.0).choose(_obs(), ans) == 0
    assert P.make("risk", min_front_gap=5.0).choose(_obs(), ans) == 1


def test_target_clearance_known_values() -> None:
    """Host in lane 6 from step 1 at 5 m/s; a prototype alongside (conflict), one 10 m behind."""
    road = RoadGeometry.i80()
    dims = np.array([[4.0, 1.8], [5.0, 1.8], [4.5, 1.8]])
    t = 0.1 * np.arange(1, 31)
    into = np.stack([150 + 5 * t, np.full(30, 20.13)], axis=-1)
    stay = np.stack([150 + 5 * t, np.full(30, 23.79)], axis=-1)
    protos = np.stack([
        np.stack([150 + 5 * t, 150 - 4 - 10 + 5 * t]),  # alongside; 10 m behind the host's rear
        np.stack([150 + 5 * t, 150 - 4 - 10 + 5 * t]),
    ])  # fmt: skip
    tc = P.target_clearance(np.stack([into, stay]), protos, dims, road)
    # alongside: max(146 - 150, 145 - 150) = -4 (overlap); behind: host rear - target front = 10
    np.testing.assert_allclose(tc[0], [-4.0, 10.0])
    assert np.all(tc[1] == np.inf)  # never in the merge lane
    # a target ahead of the host: target rear - host front
    ahead = np.stack([150 + 5 + 5 + 7 * t, 150 + 5 + 5 + 7 * t])[None]
    assert P.target_clearance(into[None], ahead, dims, road)[0, 0] == pytest.approx(5.0 + 2 * 0.1)


def test_traffic_clearance_and_ramp_margin_known_values() -> None:
    road = RoadGeometry.i80()
    t = 0.1 * np.arange(1, 31)
    into = np.stack([150 + 5 * t, np.full(30, 20.13)], axis=-1)
    stay = np.stack([150 + 5 * t, np.full(30, 23.79)], axis=-1)
    plans = np.stack([into, stay])
    # a follower 3 m behind the host's rear (4 m long host) at 7 m/s: closes 2 m/s for 3 s, and
    # needs 0.5 s * 7 m/s on top
    fol = np.array([[150.0 - 4.0 - 3.0, 7.0, 4.5]])
    tr = P.traffic_clearance(plans, fol, [4.0, 1.8], road, 0.1, host_x=150.0)
    assert tr[0] == pytest.approx(3.0 - 2.0 * 3.0 - 0.5 * 7.0) and tr[1] == np.inf
    tr0 = P.traffic_clearance(plans, fol, [4.0, 1.8], road, 0.1, host_x=150.0, time_gap=0.0)
    assert tr0[0] == pytest.approx(3.0 - 2.0 * 3.0)
    # a follower queued at standstill 1 m behind: the host pulls away (1 + 0.5 m at step 1)
    queued = np.array([[150.0 - 4.0 - 1.0, 0.0, 4.5]])
    assert P.traffic_clearance(plans, queued, [4.0, 1.8], road, 0.1, host_x=150.0)[0] == pytest.approx(1.5)
    # a vehicle ahead at 4 m/s, its rear 6 m ahead of the host's front: the host is the rear one
    lead = np.array([[150.0 + 6.0 + 4.5, 4.0, 4.5]])
    assert P.traffic_clearance(plans, lead, [4.0, 1.8], road, 0.1, host_x=150.0)[0] == pytest.approx(
        6.0 - 1.0 * 3.0 - 0.5 * 5.0
    )
    assert np.all(P.traffic_clearance(plans, np.zeros((0, 3)), [4.0, 1.8], road, 0.1) == np.inf)
    # ramp: the stay plan ends at 165 m at 5 m/s: 202.3 - 165 - 25 / 6 m are left
    rm = P.ramp_margin(plans, 150.0, 1.8, road, 0.1)
    assert rm[1] == pytest.approx(202.3 - 165.0 - 25.0 / 6.0)
    x_lim = road.ramp_end + (road.taper_end - road.ramp_end) * (1 - 1.8 / road.lane_width)
    assert rm[0] == pytest.approx(x_lim - 150.5)  # in the merge lane at step 1
    fast = np.stack([195 + 10 * t, np.full(30, 23.79)], axis=-1)[None]
    assert P.ramp_margin(fast, 194.0, 1.8, road, 0.1)[0] < 0


def test_risk_planner_safety_check() -> None:
    """E[Cr] alone admits merge_ahead; a conflicting prototype carrying more than max_conflict,
    a follower too close, or running off the ramp each reject it."""
    risk = P.make("risk")  # threshold 0.5, min_gap 2 m, max_conflict 0.3, min_traffic_gap 2 m
    crit = np.zeros((4, 4))
    probs = np.full((4, 4), 0.25)
    inf = np.inf
    tc = np.array([[inf] * 4, [inf] * 4, [5.0, 5.0, 5.0, 5.0], [5.0, 5.0, -1.0, -3.0]])
    fc = np.array([inf, inf, 8.0, 8.0])
    ans = P.WhatIfAnswer(probs, crit, PLANS, PATTERNS, fc, tc)
    np.testing.assert_allclose(ans.conflict_probability(2.0), [0, 0, 0, 0.5])
    assert PLANS[risk.choose(_obs(), ans)] == "merge_behind"
    skew = np.tile([0.4, 0.4, 0.15, 0.05], (4, 1))  # conflict mass 0.2 <= 0.3
    assert PLANS[risk.choose(_obs(), P.WhatIfAnswer(skew, crit, PLANS, PATTERNS, fc, tc))] == "merge_ahead"
    # a follower too close along merge_behind (0.5 m < 1 m): wait
    tr = np.array([inf, inf, 0.5, 5.0])
    ans = P.WhatIfAnswer(skew, crit, PLANS, PATTERNS, fc, tc, tr)
    assert PLANS[risk.choose(_obs(), ans)] == "merge_ahead"
    ans = P.WhatIfAnswer(probs, crit, PLANS, PATTERNS, fc, tc, tr)
    assert PLANS[risk.choose(_obs(), ans)] == "wait"
    # a merge plan that cannot start its lane change (front clearance inf) ranks below one that does
    fc2 = np.array([inf, inf, 8.0, inf])
    ans = P.WhatIfAnswer(skew, crit, PLANS, PATTERNS, fc2, tc)
    assert PLANS[risk.choose(_obs(), ans)] == "merge_behind"
    # waiting would run off the ramp: abort
    rm = np.array([1.0, -2.0, 5.0, 5.0])
    ans = P.WhatIfAnswer(probs, crit, PLANS, PATTERNS, fc, tc, tr, rm)
    assert PLANS[risk.choose(_obs(), ans)] == "abort"
    # the target has passed but the follower is too close: wait, not merge_behind
    assert PLANS[risk.choose(_obs(behind_gap=2.0), P.WhatIfAnswer(probs, crit, PLANS, PATTERNS, fc, None, tr))] == "wait"


def test_gap_planner_checks_traffic_and_ramp() -> None:
    gap = P.make("gap")
    probs, crit = np.full((4, 4), 0.25), np.zeros((4, 4))
    obs = _obs(lag_gap=-10.0, behind_gap=8.0)
    tr = np.array([np.inf, np.inf, 0.5, 0.5])  # the target's follower too close along the merges
    assert PLANS[gap.choose(obs, P.WhatIfAnswer(probs, crit, PLANS, PATTERNS, traffic_clearance=tr))] == "wait"
    tr_ok = np.array([np.inf, np.inf, 4.0, 4.0])
    assert PLANS[gap.choose(obs, P.WhatIfAnswer(probs, crit, PLANS, PATTERNS, traffic_clearance=tr_ok))] == "merge_behind"
    rm = np.array([3.0, -1.0, 3.0, 3.0])  # waiting at speed would run off the ramp: brake
    ans = P.WhatIfAnswer(probs, crit, PLANS, PATTERNS, traffic_clearance=tr, ramp_margin=rm)
    assert PLANS[gap.choose(obs, ans)] == "abort"


INF = np.inf
SAFE_INPUTS = {
    "front_clearance": [INF, INF, 10.0, 10.0],  # the merge plans enter the lane, clear of the front
    "target_clearance": [[INF] * 4, [INF] * 4, [3.0] * 4, [5.0, 5.0, 1.0, -2.0]],  # passes conflict
    "traffic_clearance": [INF, INF, 5.0, 5.0],
    "ramp_margin": [30.0, 20.0, 40.0, 40.0],
}
CRIT = np.array([[0.0] * 4, [0.5] * 4, [10.0] * 4, [0.2, 0.2, 0.4, 1.0]])


def _bounded(probs, **inputs) -> tuple[str, np.ndarray]:
    ans = P.WhatIfAnswer(probs, CRIT, PLANS, PATTERNS, **{**SAFE_INPUTS, **inputs})
    planner = P.make("risk_bounded")
    return PLANS[planner.decide(_obs(), ans).index], planner.unsafe_probability(ans)


def test_risk_bounded_takes_the_most_progressive_plan_below_the_bound() -> None:
    yield_strong = np.tile([1.0, 0.0, 0.0, 0.0], (4, 1))
    uniform = np.full((4, 4), 0.25)
    # a strong yield: merge ahead, its risk is the criticality weight 0.2 / 2 = 0.1 <= 0.2
    plan, p = _bounded(yield_strong)
    assert plan == "merge_ahead" and p.tolist() == pytest.approx([0.0, 0.0, 0.0, 0.1])
    # uniform: the two passes conflict (1 each) and the yields weigh 0.1: 0.55 > 0.2; merging
    # behind has no conflict and its criticality (the target passes first) does not count
    plan, p = _bounded(uniform)
    assert plan == "merge_behind" and p[3] == pytest.approx(0.55) and p[2] == 0.0
    # a follower too close behind the merge-behind slot: unsafe whatever the prediction; wait
    plan, p = _bounded(uniform, traffic_clearance=[INF, INF, 0.5, 5.0])
    assert plan == "wait" and p[2] == 1.0
    # only braking can stop before the ramp end: no plan below the bound but abort
    plan, p = _bounded(uniform, ramp_margin=[5.0, -1.0, -1.0, -1.0])
    assert plan == "abort" and p.tolist() == [0.0, 1.0, 1.0, 1.0]
    # nothing is safe: the least progressive plan
    plan, _ = _bounded(uniform, ramp_margin=[-1.0] * 4)
    assert plan == "abort"
    with pytest.raises(ValueError, match="bound: must lie in"):
        P.make("risk_bounded", bound=1.5)
    assert "risk_bounded" in P.available()


def test_yield_gate_needs_a_yield_that_leaves_room_and_clear_traffic() -> None:
    mild = np.tile([0.0, 1.0, 0.0, 0.0], (4, 1))
    gate = P.make("yield_gate")
    ok = P.WhatIfAnswer(mild, CRIT, PLANS, PATTERNS, **SAFE_INPUTS)
    assert PLANS[gate.choose(_obs(), ok)] == "merge_ahead"
    # the mild yield leaves the target beside the host (clearance 1 m < 2 m): not a yield
    tc = [row[:] for row in SAFE_INPUTS["target_clearance"]]
    tc[3] = [5.0, 1.0, 1.0, -2.0]
    side = P.WhatIfAnswer(mild, CRIT, PLANS, PATTERNS, **{**SAFE_INPUTS, "target_clearance": tc})
    assert PLANS[gate.choose(_obs(), side)] == "wait"
    # a follower the yield says nothing about is too close
    close = P.WhatIfAnswer(mild, CRIT, PLANS, PATTERNS, **{**SAFE_INPUTS, "traffic_clearance": [INF, INF, 5.0, 0.0]})
    assert PLANS[gate.choose(_obs(), close)] == "wait"


def test_yield_gate_holds_by_abort_when_waiting_stays_in_the_front_vehicles_path() -> None:
    """Issue 21 (us101_moderate, oracle, episode 104): a committed merge_ahead left the host partly
    in the merge lane; the target no longer yields, and `wait` (holding there) closes on the front
    vehicle while `abort` steers back to the ramp. The gate held by `wait` and hit the front."""
    gate = P.make("yield_gate")
    inf = np.inf
    probs = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))  # the target passes under every plan
    crit = np.zeros((4, 4))
    tc = np.full((4, 4), 5.0)
    ramp = np.array([73.7, 49.0, 73.7, 73.6])
    # the logged decision: abort 9.7 m to the front but 0.0 m to the followers; wait -1.1 m / -11.2 m
    fc = np.array([9.74, -1.06, 3.73, 3.71])
    tr = np.array([0.0, -11.19, -4.79, -4.82])
    ans = P.WhatIfAnswer(probs, crit, PLANS, PATTERNS, fc, tc, tr, ramp)
    assert PLANS[gate.choose(_obs(), ans)] == "abort"
    # abort clear, wait not: abort
    ans = P.WhatIfAnswer(probs, crit, PLANS, PATTERNS, fc, tc, np.array([3.0, -11.19, -4.79, -4.82]), ramp)
    assert PLANS[gate.choose(_obs(), ans)] == "abort"
    # on the ramp (wait never in the merge lane, clear): wait, as before
    ans = P.WhatIfAnswer(probs, crit, PLANS, PATTERNS, np.array([inf, inf, 3.7, 3.7]), tc,
                         np.array([inf, inf, -4.8, -4.8]), ramp)
    assert PLANS[gate.choose(_obs(), ans)] == "wait"


def _trusting(probs, **inputs) -> tuple[str, np.ndarray]:
    ans = P.WhatIfAnswer(probs, CRIT, PLANS, PATTERNS, **{**SAFE_INPUTS, **inputs})
    planner = P.make("trusting")
    return PLANS[planner.decide(_obs(), ans).index], planner.predicted_risk(ans)


def test_trusting_planner_counts_only_the_predicted_conflicts() -> None:
    uniform = np.full((4, 4), 0.25)
    # uniform: the two passes conflict under merge_ahead: predicted risk 0.5 <= 0.5, taken (the
    # reference planner adds the yields' criticality weight, 0.55 > 0.2, and merges behind)
    plan, p = _trusting(uniform)
    assert plan == "merge_ahead" and p.tolist() == pytest.approx([0.0, 0.0, 0.0, 0.5])
    assert _bounded(uniform)[0] == "merge_behind"
    # a strong pass predicted under merge_ahead: risk 0.7 > 0.5, the next plan merges behind
    pass_heavy = np.tile([0.1, 0.2, 0.3, 0.4], (4, 1))
    plan, p = _trusting(pass_heavy)
    assert plan == "merge_behind" and p[3] == pytest.approx(0.7)
    # an under-estimating prediction (all mass on the strong yield) merges ahead whatever the
    # target's criticality: it trusts the prediction
    assert _trusting(np.tile([1.0, 0.0, 0.0, 0.0], (4, 1)))[0] == "merge_ahead"
    # what no prediction describes is still checked: a follower too close behind both merge slots
    plan, _ = _trusting(uniform, traffic_clearance=[INF, INF, 0.5, 0.0])
    assert plan == "wait"
    # only braking can stop before the ramp end
    assert _trusting(uniform, ramp_margin=[5.0, -1.0, -1.0, -1.0])[0] == "abort"
    # nothing is safe: the least progressive plan
    assert _trusting(uniform, ramp_margin=[-1.0] * 4)[0] == "abort"
    # the target has passed: merge behind it when clear
    ans = P.WhatIfAnswer(pass_heavy, CRIT, PLANS, PATTERNS, **SAFE_INPUTS)
    assert PLANS[P.make("trusting").decide(_obs(behind_gap=3.0), ans).index] == "merge_behind"
    with pytest.raises(ValueError, match="bound: must lie in"):
        P.make("trusting", bound=-0.1)
    assert "trusting" in P.available()
    assert P.make("trusting", bound=0.3).params()["bound"] == 0.3
