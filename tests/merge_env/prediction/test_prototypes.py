"""Prototype QPs: closed form == OSQP, feasibility, ordering by criticality, config, host plans."""

from __future__ import annotations

import numpy as np
import pytest

from merge_env.config import DEFAULT_TIME
from merge_env.prediction.criticality import criticality
from merge_env.prediction.host_plans import (
    DEFAULT_PLAN_KINDS,
    HOST_PLAN_KINDS,
    HostPlanBatch,
    HostPlans,
    PlanKind,
    make_host_plans,
    make_host_plans_batch,
)
from merge_env.prediction.prototypes import (
    DEFAULT_PROTOTYPE_CONFIG,
    PatternKind,
    PatternSpec,
    PrototypeConfig,
    Solver,
    build_prototypes,
    first_step_violation,
    initial_accel,
    kinematics,
    solve_longitudinal,
)
from merge_env.prediction.scenes import close_slow_fronts, random_merge_scenes
from merge_env.road import RoadGeometry
from merge_env.samples import DEFAULT_PATTERNS

ROAD = RoadGeometry.i80()
T, DT, H = 30, 0.1, 10


def random_states(n: int, seed: int = 0):
    return random_merge_scenes(n, seed, ROAD)


@pytest.fixture(scope="module")
def big():
    hist, dims, plans = random_states(4000, seed=1)
    return hist, dims, plans, build_prototypes(hist, dims, plans, ROAD)


def test_shapes_names_and_determinism(big):
    hist, dims, plans, p = big
    assert p.x.shape == p.v.shape == p.a.shape == (4000, 4, T)
    assert p.names == DEFAULT_PATTERNS
    assert p.infeasible.shape == (4000, 4)
    p2 = build_prototypes(hist[:50], dims[:50], plans[:50], ROAD)
    np.testing.assert_array_equal(p2.x, p.x[:50])


def test_closed_form_equals_osqp():
    hist, dims, plans = random_states(60, seed=2)
    cf = build_prototypes(hist, dims, plans, ROAD)
    rows = np.all(cf.solver == Solver.CLOSED_FORM, axis=1)
    assert rows.sum() > 40
    osqp_ = build_prototypes(hist, dims, plans, ROAD, force_osqp=True)
    assert np.all(osqp_.solver[rows] == Solver.OSQP)
    np.testing.assert_allclose(osqp_.x[rows], cf.x[rows], atol=2e-4, rtol=0)


def test_closed_form_matches_osqp_on_raw_problem():
    """solve_longitudinal: unconstrained-active problem, closed form vs OSQP directly."""
    cfg = DEFAULT_PROTOTYPE_CONFIG
    v0 = np.array([8.0, 5.0, 12.0])
    a0 = np.array([0.0, -0.5, 0.4])
    step = np.array([15, 20, 30])
    beta = np.array([-1.0, 0.5, 2.0])
    cf, s1 = solve_longitudinal(v0, a0, step, beta, None, cfg, T, DT)
    os_, s2 = solve_longitudinal(v0, a0, step, beta, None, cfg, T, DT, force_osqp=True)
    assert np.all(s1 == Solver.CLOSED_FORM) and np.all(s2 == Solver.OSQP)
    np.testing.assert_allclose(cf[np.arange(3), step - 1], beta, atol=1e-12)
    np.testing.assert_allclose(os_, cf, atol=1e-4)


def test_osqp_handles_active_bound():
    """A target beyond what the bounds allow without activating one goes to OSQP and is met."""
    cfg = DEFAULT_PROTOTYPE_CONFIG
    # strong braking at low speed: free closed form would reverse (v < 0) after the target step
    v0, a0 = np.array([3.0]), np.array([0.0])
    xi, solver = solve_longitudinal(v0, a0, np.array([15]), np.array([-2.0]), None, cfg, T, DT)
    v, a, j = kinematics(xi, v0, a0, DT)
    assert solver[0] in (Solver.OSQP, Solver.OSQP_SLACK)
    assert v.min() >= -1e-3 and a.min() >= cfg.a_min - 1e-3 and np.abs(j).max() <= cfg.j_max + 1e-2
    if solver[0] == Solver.OSQP:
        assert abs(xi[0, 14] + 2.0) < 1e-3


def test_feasible_within_bounds_and_front_gap(big):
    hist, dims, _plans, p = big
    cfg = DEFAULT_PROTOTYPE_CONFIG
    ok = ~(p.solver == Solver.OSQP_SLACK)  # slack rows are documented exceptions
    assert ok.mean() > 0.99
    a0 = np.clip(hist[:, 1, -1, 3], cfg.a_min, cfg.a_max)
    j = np.diff(p.a, axis=-1, prepend=np.broadcast_to(a0[:, None, None], (len(a0), 4, 1))) / DT
    tol = 1e-3
    assert np.all(p.v[ok] >= cfg.v_min - tol) and np.all(p.v[ok] <= cfg.v_max + tol)
    assert np.all(p.a[ok] >= cfg.a_min - tol) and np.all(p.a[ok] <= cfg.a_max + tol)
    assert np.all(np.abs(j[ok]) <= cfg.j_max + tol)
    steps = np.arange(1, T + 1) * DT
    front_rear = hist[:, 2, -1, 0, None] + hist[:, 2, -1, 2, None] * steps - dims[:, 2, 0, None]
    gap = front_rear[:, None, :] - p.x
    assert np.all(gap[ok] >= cfg.min_front_gap - tol)


def test_ordered_by_criticality(big):
    hist, _dims, _plans, p = big
    cr = criticality(p.x, p.v, p.merge_point, DT, x0=hist[:, 1, -1, 0])
    valid = hist[:, 1, -1, 0] < p.merge_point  # target not yet at the merging point
    frac = np.mean(np.all(np.diff(cr[valid], axis=1) >= 0, axis=1))
    assert frac >= 0.99, frac
    uncapped = valid & np.all((cr > 0) & (cr < 10), axis=1)
    strict = np.mean(np.all(np.diff(cr[uncapped], axis=1) > 0, axis=1))
    assert strict >= 0.99, strict
    # positions at the horizon end are ordered too
    assert np.mean(np.all(np.diff(p.x[:, :, -1], axis=1) >= -1e-9, axis=1)) >= 0.99


def test_patterns_are_distinct_in_criticality(big):
    hist, _dims, _plans, p = big
    cr = criticality(p.x, p.v, p.merge_point, DT, x0=hist[:, 1, -1, 0])
    valid = np.all((cr > 0) & (cr < 10), axis=1)
    med = np.median(cr[valid], axis=0)
    assert np.all(np.diff(med) > 0.02), med
    # yield prototypes end behind the pass ones by metres, not centimetres
    assert np.median(p.x[:, 2, -1] - p.x[:, 1, -1]) > 1.0


def _scene(target_offset: float):
    """Host (front at 150 m) and target at 8 m/s; the host crosses into lane 6 at 2 s."""
    hist, dims, plans = random_states(1, seed=0)
    ts = np.arange(-H, 1) * DT
    for r, x in enumerate((150.0, 150.0 + target_offset, 200.0)):
        hist[:, r, :, 0] = x + 8.0 * ts
    hist[:, :, :, 2] = 8.0
    hist[:, :, :, 3] = 0.0
    steps = np.arange(1, T + 1) * DT
    plans[0, :, 0] = 150.0 + 8.0 * steps
    plans[0, :, 1] = np.where(steps < 2.0, ROAD.lane_center(7), ROAD.lane_center(6))
    return hist, dims, plans, build_prototypes(hist, dims, plans, ROAD)


def test_yield_prototypes_stay_behind_host_rear():
    _hist, dims, plans, p = _scene(-6.0)  # target front 6 m behind the host's front
    k = p.decision_step[0] - 1
    assert k == 19  # first overlap at 2.0 s
    host_rear = plans[0, k, 0] - dims[0, 0, 0]
    assert p.x[0, 0, k] < p.x[0, 1, k] < host_rear
    assert not p.infeasible[0, 1]


def test_pass_prototypes_get_ahead_of_host_front():
    _hist, dims, plans, p = _scene(10.0)  # target 10 m ahead: keeping its speed passes
    k = p.decision_step[0] - 1
    assert p.x[0, 3, k] > p.x[0, 2, k] > plans[0, k, 0] + dims[0, 1, 0]
    # pass_mild keeps its speed (CV), pass_strong accelerates
    cv = 160.0 + 8.0 * np.arange(1, T + 1) * DT
    np.testing.assert_allclose(p.x[0, 2], cv, atol=1e-9)
    assert np.all(p.a[0, 3, :5] > 0)


def test_config_validation():
    with pytest.raises(ValueError, match="patterns"):
        PrototypeConfig(patterns=DEFAULT_PROTOTYPE_CONFIG.patterns[::-1])
    with pytest.raises(ValueError, match="a_min"):
        PrototypeConfig(a_min=1.0)
    with pytest.raises(ValueError, match="accel_range"):
        PatternSpec("x", PatternKind.YIELD, 0.1, 1.0, accel_range=(1.0, -1.0))
    with pytest.raises(ValueError, match="unique"):
        p = DEFAULT_PROTOTYPE_CONFIG.patterns
        PrototypeConfig(patterns=(p[0], p[0]))


def test_configurable_number_of_patterns():
    pats = (
        PatternSpec("yield", PatternKind.YIELD, 0.5, 2.0, accel_range=(-2.0, -0.3)),
        PatternSpec("keep", PatternKind.PASS, 0.0, 0.5, accel_range=(0.0, 0.4)),
        PatternSpec("push", PatternKind.PASS, 0.5, 1.0, accel_range=(0.6, 2.0)),
    )
    cfg = PrototypeConfig(patterns=pats)
    hist, dims, plans = random_states(200, seed=3)
    p = build_prototypes(hist, dims, plans, ROAD, cfg)
    assert p.x.shape == (200, 3, T) and p.names == ("yield", "keep", "push")


def test_bad_inputs():
    hist, dims, plans = random_states(3)
    with pytest.raises(ValueError, match="dims"):
        build_prototypes(hist, dims[:2], plans, ROAD)
    bad = plans.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="host_plans"):
        build_prototypes(hist, dims, bad, ROAD)


def test_make_host_plans():
    hist, dims, _ = random_states(1, seed=4)
    hist[0, 2, :, 0] += 200.0  # the front far ahead: merge_ahead is free to speed up
    plans, names = make_host_plans(hist[0], dims[0], ROAD, kinds=HOST_PLAN_KINDS)
    assert plans.shape == (len(HOST_PLAN_KINDS), DEFAULT_TIME.horizon_steps, 2)
    assert names == HOST_PLAN_KINDS
    i = {n: k for k, n in enumerate(names)}
    assert (
        plans[i["merge_ahead"], -1, 0] > plans[i["keep"], -1, 0] >= plans[i["merge_behind"], -1, 0]
    )
    assert plans[i["abort"], -1, 0] < plans[i["wait"], -1, 0]
    assert np.allclose(plans[i["wait"], :, 1], hist[0, 0, -1, 1])
    # lane change ends on the merge-lane centre; speeds stay non-negative
    assert abs(plans[i["merge_ahead"], -1, 1] - ROAD.lane_center(6)) < 1e-9
    x_all = np.concatenate([hist[0, 0, -1:, 0].repeat(len(names))[:, None], plans[..., 0]], 1)
    assert np.all(np.diff(x_all, axis=1) >= -1e-6)
    with pytest.raises(ValueError, match="kinds"):
        make_host_plans(hist[0], dims[0], ROAD, kinds=("fly",))


def test_host_plans_carry_their_names_in_one_order():
    """Whatever order the kinds are asked in, the plans come out least to most progressive
    (abort, wait, merge_behind, keep, merge_ahead), each row the plan of its name."""
    hist, dims, _ = random_states(1, seed=4)
    hist[0, 2, :, 0] += 200.0
    asked = ("merge_ahead", "abort", "keep", "wait", "merge_behind")
    hp = make_host_plans(hist[0], dims[0], ROAD, kinds=asked)
    assert isinstance(hp, HostPlans)
    assert hp.names == ("abort", "wait", "merge_behind", "keep", "merge_ahead")
    assert hp.kinds == tuple(PlanKind) and [k.rank for k in hp.kinds] == [0, 1, 2, 3, 4]
    for kind in asked:  # each row is the plan built alone for that kind
        alone = make_host_plans(hist[0], dims[0], ROAD, kinds=(kind,)).plans[0]
        np.testing.assert_allclose(hp.plans[hp.index(kind)], alone, rtol=0, atol=1e-9)
    plans, names = hp  # the README's unpacking
    assert plans is hp.plans and names == hp.names and np.asarray(hp).shape == plans.shape
    assert make_host_plans(hist[0], dims[0], ROAD).names == DEFAULT_PLAN_KINDS
    assert DEFAULT_PLAN_KINDS == ("abort", "wait", "merge_behind", "merge_ahead")
    with pytest.raises(ValueError, match="unique"):
        make_host_plans(hist[0], dims[0], ROAD, kinds=("wait", "wait"))
    with pytest.raises(ValueError, match="no 'keep' plan"):
        make_host_plans(hist[0], dims[0], ROAD).index("keep")
    assert not hp.plans.flags.writeable


def test_make_host_plans_batch_equals_one_scene_at_a_time():
    """Each scene of a batch gets the plans it gets alone, whatever the other scenes are (a
    merge-ahead scene with the front far ahead, a crowded one, random ones)."""
    hist, dims, _ = random_states(12, seed=7)
    hist[0, 2, :, 0] += 200.0
    hist[1, 1, :, 0] = hist[1, 0, :, 0] + 1.0  # target beside the host
    batch = make_host_plans_batch(hist, dims, ROAD, kinds=("merge_ahead", "wait", "abort", "keep",
                                                            "merge_behind"))
    assert isinstance(batch, HostPlanBatch) and len(batch) == 12
    assert batch.names == ("abort", "wait", "merge_behind", "keep", "merge_ahead")
    assert batch.plans.shape == (12, 5, DEFAULT_TIME.horizon_steps, 2)
    for i in range(12):
        alone = make_host_plans(hist[i], dims[i], ROAD, kinds=HOST_PLAN_KINDS)
        np.testing.assert_array_equal(batch.plans[i], alone.plans)
        assert batch.scene(i).names == alone.names
    rev = make_host_plans_batch(hist[::-1], dims[::-1], ROAD, kinds=HOST_PLAN_KINDS)
    np.testing.assert_array_equal(rev.plans, batch.plans[::-1])
    with pytest.raises(ValueError, match="histories"):
        make_host_plans_batch(hist[0], dims[0], ROAD)
    with pytest.raises(ValueError, match="dims"):
        make_host_plans_batch(hist, dims[:3], ROAD)
    with pytest.raises(ValueError, match="least to most progressive"):
        HostPlanBatch(batch.plans[:, ::-1], tuple(reversed(batch.kinds)))


def _plan_scene(host_x, host_v, target_x, target_v, front_x, front_v):
    """``(3, H+1, 4)`` constant-speed history: host on the ramp-lane centre, target and front on
    the merge-lane centre; bodies 4.5 / 4.8 / 4.2 m long."""
    hist = np.zeros((3, H + 1, 4))
    ts = np.arange(-H, 1) * DT
    for r, (x, v, lane) in enumerate(
        [(host_x, host_v, 7), (target_x, target_v, 6), (front_x, front_v, 6)]
    ):
        hist[r, :, 0] = x + v * ts
        hist[r, :, 1] = ROAD.lane_center(lane)
        hist[r, :, 2] = v
    dims = np.array([[4.5, 1.8], [4.8, 1.9], [4.2, 1.8]])
    return hist, dims


def _overlap(plan, dims):
    return ROAD.body_overlaps_lane(plan[:, 0], plan[:, 1], dims[0, 0], dims[0, 1], ROAD.merge_lane)


def test_merge_behind_does_not_cut_in_beside_the_target():
    """Target alongside at the host's speed: merge_behind brakes and its body enters the merge
    lane only at the end of the horizon, once its front is 2 m + 0.5 s behind the target's rear
    (the old plan changed lane after 1 s, beside the target)."""
    hist, dims = _plan_scene(150.0, 5.0, 150.0, 5.0, 300.0, 5.0)
    hp = make_host_plans(hist, dims, ROAD, kinds=("merge_behind", "wait"))
    mb, wait = hp.plans[hp.index("merge_behind")], hp.plans[hp.index("wait")]
    over = _overlap(mb, dims)
    assert not over[:25].any()
    v = np.diff(np.concatenate([[150.0], mb[:, 0]])) / DT
    t_rear = 150.0 + 5.0 * np.arange(1, T + 1) * DT - 4.8
    assert np.all((t_rear - mb[:, 0])[over] >= 2.0 + 0.5 * v[over] - 1e-9)
    assert mb[-1, 0] < wait[-1, 0] - 2.0  # it slows down (min_accel 0.6 m/s^2: 2.7 m)


def test_merge_behind_changes_lane_once_clear_behind_the_target():
    """Target 10 m ahead (rear to front) at the host's speed: clear by 2 + 0.5 * 5 m at once, the
    lane change starts now and ends on the merge-lane centre. Target rear level with the host's
    front but 1.5 m/s faster: the body enters the merge lane later than a lane change begun now
    (``keep``) would, and only where the gap holds."""
    hist, dims = _plan_scene(150.0, 5.0, 150.0 + 4.8 + 10.0, 5.0, 300.0, 5.0)
    mb = make_host_plans(hist, dims, ROAD, kinds=("merge_behind",))[0][0]
    assert mb[0, 1] < ROAD.lane_center(7) and abs(mb[-1, 1] - ROAD.lane_center(6)) < 1e-9
    hist, dims = _plan_scene(150.0, 5.0, 150.0 + 4.8, 6.5, 300.0, 6.5)
    hp = make_host_plans(hist, dims, ROAD, kinds=("merge_behind", "keep"))
    mb, keep = hp.plans[hp.index("merge_behind")], hp.plans[hp.index("keep")]
    steps = np.arange(1, T + 1) * DT
    t_rear = 150.0 + 6.5 * steps
    v = np.diff(np.concatenate([[150.0], mb[:, 0]])) / DT
    over, over_keep = _overlap(mb, dims), _overlap(keep, dims)
    assert over.any() and np.argmax(over) > np.argmax(over_keep)
    assert np.all((t_rear - mb[:, 0])[over] >= 2.0 + 0.5 * v[over] - 1e-9)
    # the keep plan (no check) would have entered with less than that
    vk = np.diff(np.concatenate([[150.0], keep[:, 0]])) / DT
    assert np.any((t_rear - keep[:, 0])[over_keep] < 2.0 + 0.5 * vk[over_keep])


def test_merge_ahead_keeps_clear_of_target_and_front():
    """Room between target and front: merge_ahead changes lane with the host's rear 2 m + 0.5 s
    ahead of the target's front and its front 2 m + 0.5 s behind the front's rear (both at
    constant speed). A gap too short for the host: its body stays out of the merge lane."""
    steps = np.arange(1, T + 1) * DT
    hist, dims = _plan_scene(150.0, 5.0, 140.0, 5.0, 175.0, 5.0)
    ma = make_host_plans(hist, dims, ROAD, kinds=("merge_ahead",))[0][0]
    v = np.diff(np.concatenate([[150.0], ma[:, 0]])) / DT
    over = _overlap(ma, dims)
    assert over.any()
    assert np.all(((ma[:, 0] - 4.5) - (140.0 + 5.0 * steps))[over] >= 2.0 + 0.5 * 5.0 - 1e-9)
    assert np.all(((175.0 + 5.0 * steps - 4.2) - ma[:, 0])[over] >= 2.0 + 0.5 * v[over] - 1e-9)
    hist, dims = _plan_scene(150.0, 5.0, 145.0, 5.0, 160.0, 5.0)  # 10.8 m between them
    ma = make_host_plans(hist, dims, ROAD, kinds=("merge_ahead",))[0][0]
    assert not _overlap(ma, dims).any()


def test_harsh_states_fall_back_and_flag():
    """Close, slower fronts: OSQP / slack rows appear, are flagged, and unflagged rows are feasible."""
    n = 300
    hist, dims, plans = random_states(n, seed=9)
    close_slow_fronts(hist, dims, seed=3)
    p = build_prototypes(hist, dims, plans, ROAD)
    assert np.any(p.solver == Solver.OSQP) and np.any(p.solver == Solver.OSQP_SLACK)
    assert np.all(p.infeasible[p.solver == Solver.OSQP_SLACK])
    assert np.all(np.isfinite(p.x)) and p.x.shape == (n, 4, T)
    cfg = DEFAULT_PROTOTYPE_CONFIG
    a0 = initial_accel(hist[:, 1, -1, 3], hist[:, 1, -1, 2], cfg)
    j = np.diff(p.a, axis=-1, prepend=np.broadcast_to(a0[:, None, None], (n, 4, 1))) / DT
    steps = np.arange(1, T + 1) * DT
    rear = hist[:, 2, -1, 0, None] + hist[:, 2, -1, 2, None] * steps - dims[:, 2, 0, None]
    ok = ~p.infeasible
    tol = 1e-3
    assert ok.sum() > 50
    assert np.all(p.v[ok] >= -tol) and np.all(p.a[ok] >= cfg.a_min - tol)
    assert np.all(p.a[ok] <= cfg.a_max + tol) and np.all(np.abs(j[ok]) <= cfg.j_max + tol)
    assert np.all((rear[:, None, :] - p.x)[ok] >= cfg.min_front_gap - tol)


def test_closed_form_only_path_calls_no_osqp_and_keeps_the_documented_properties(monkeypatch):
    """use_osqp=False (the batched what-if observations' path): rows the QP path solves in
    closed form are identical; rows it sends to OSQP are flagged; unflagged rows meet their
    pattern targets and every bound, and the prototypes stay ordered."""
    n = 300
    hist, dims, plans = random_states(n, seed=9)
    close_slow_fronts(hist, dims, seed=3)
    qp = build_prototypes(hist, dims, plans, ROAD)
    host_qp = make_host_plans_batch(hist, dims, ROAD)

    def no_osqp(*args, **kwargs):
        raise AssertionError("OSQP called on the closed-form path")

    monkeypatch.setattr("merge_env.prediction.prototypes._templates", no_osqp)
    cf = build_prototypes(hist, dims, plans, ROAD, use_osqp=False)
    host_cf = make_host_plans_batch(hist, dims, ROAD, use_osqp=False)
    same = qp.solver == Solver.CLOSED_FORM
    assert same.mean() > 0.5 and (~same).sum() > 10
    np.testing.assert_array_equal(cf.x[same], qp.x[same])
    assert np.all(cf.solver[~same] == Solver.CLOSED_FORM_BOUND) and np.all(cf.infeasible[~same])
    ok = ~cf.infeasible
    cfg = DEFAULT_PROTOTYPE_CONFIG
    rows = np.arange(n)[:, None]
    k_d = np.broadcast_to(cf.decision_step[:, None], (n, 4))
    np.testing.assert_allclose(cf.x[rows, np.arange(4), k_d - 1][ok], cf.target[ok], atol=1e-6)
    a0 = initial_accel(hist[:, 1, -1, 3], hist[:, 1, -1, 2], cfg)
    j = np.diff(cf.a, axis=-1, prepend=np.broadcast_to(a0[:, None, None], (n, 4, 1))) / DT
    tol = 1e-3
    assert np.all(cf.v[ok] >= cfg.v_min - tol) and np.all(np.abs(j[ok]) <= cfg.j_max + tol)
    assert np.all(cf.a[ok] >= cfg.a_min - tol) and np.all(cf.a[ok] <= cfg.a_max + tol)
    assert np.mean(np.all(np.diff(cf.x[:, :, -1], axis=1) >= -1e-9, axis=1)) >= 0.99
    # host plans: identical wherever the QP path kept its closed form
    equal = np.all(host_cf.plans == host_qp.plans, axis=(2, 3))
    assert equal.mean() > 0.9 and np.all(np.isfinite(host_cf.plans))


def test_host_plans_live_in_their_module_and_stay_importable_from_prototypes():
    from merge_env.prediction import host_plans, prototypes

    assert prototypes.make_host_plans is host_plans.make_host_plans
    assert prototypes.PlanKind is host_plans.PlanKind and "make_host_plans" not in prototypes.__all__
    with pytest.raises(AttributeError, match="no attribute 'make_host_plan'"):
        prototypes.make_host_plan  # noqa: B018 - the attribute access is the test


def test_kinematics_are_backward_differences() -> None:
    # the same floats as numpy's diff with the initial values prepended (speed from 0, acceleration
    # from 0, jerk from a0), for one row and a batch
    rng = np.random.default_rng(5)
    for shape in [(30,), (4, 30), (2, 3, 30)]:
        xi = rng.normal(size=shape) * 3.0
        v0, a0 = rng.normal(size=shape[:-1]), rng.normal(size=shape[:-1])
        dxi = np.diff(xi, axis=-1, prepend=0.0) / DT
        a = np.diff(dxi, axis=-1, prepend=0.0) / DT
        j = np.diff(a, axis=-1, prepend=np.asarray(a0)[..., None]) / DT
        for got, want in zip(kinematics(xi, v0, a0, DT), (np.asarray(v0)[..., None] + dxi, a, j)):
            assert got.shape == want.shape and got.tobytes() == want.tobytes()


def test_first_step_violation_known_answer_and_lower_bound() -> None:
    """A stopped vehicle braking at -3 m/s^2 misses a bound by 0.178 on its first step whatever it
    does; no first step of any trajectory does better than the bound."""
    cfg = DEFAULT_PROTOTYPE_CONFIG  # j_max = 12, v_min = 0
    assert first_step_violation(0.0, -3.0, cfg, DT) == pytest.approx(1.8 / 10.1, rel=1e-12)
    assert first_step_violation(0.0, -1.0, cfg, DT) == 0.0  # one jerk-limited step releases it
    assert first_step_violation(10.0, -6.0, cfg, DT) == 0.0
    assert first_step_violation(cfg.v_max, 3.0, cfg, DT) > 0.0  # the same at the top speed
    rng = np.random.default_rng(0)
    for _ in range(200):
        v0, a0 = rng.uniform(0.0, 3.0), rng.uniform(cfg.a_min, cfg.a_max)
        bound = first_step_violation(v0, a0, cfg, DT)
        # first-step accelerations around what the jerk bound allows (xi_1 = a_1 dt^2)
        a1 = rng.uniform(a0 - 2 * cfg.j_max * DT, a0 + 2 * cfg.j_max * DT, size=500)
        xi = np.concatenate([a1[:, None] * DT**2, rng.normal(0.0, 0.05, size=(500, T - 1))], 1)
        v, a, j = kinematics(np.cumsum(xi, axis=1), np.full(500, v0), np.full(500, a0), DT)
        np.testing.assert_allclose(a[:, 0], a1)
        worst = np.maximum.reduce([cfg.v_min - v[:, 0], v[:, 0] - cfg.v_max,
                                   np.abs(j[:, 0]) - cfg.j_max, np.zeros(500)])  # fmt: skip
        assert np.all(worst >= bound - 1e-12)
        if bound > 0:
            assert worst.min() < bound + 0.02  # and it is tight


def test_rows_no_trajectory_can_keep_skip_the_hard_qp_with_the_same_result(monkeypatch) -> None:
    """A stopped host still braking: the hard QP cannot be met, so it is not solved, and the plans
    are bit for bit those of solving it first (its answer was always rejected)."""
    import merge_env.prediction.prototypes as prototypes

    cfg = DEFAULT_PROTOTYPE_CONFIG
    r = 6
    v0 = np.array([0.0, 0.0, 0.2, 0.0, 5.0, 0.0])
    a0 = np.array([-3.0, -2.0, -4.0, -3.5, -1.0, -0.5])
    beta = np.array([-0.5, 0.0, 0.3, -2.0, 1.0, 0.2])
    step = np.array([30, 20, 30, 10, 30, 30])
    assert [first_step_violation(v, a, cfg, DT) > 2e-3 for v, a in zip(v0, a0)] == [
        True, True, True, True, False, False]  # fmt: skip
    calls = []
    real = prototypes.first_step_violation

    def spy(*args):
        calls.append(real(*args))
        return real(*args)

    monkeypatch.setattr(prototypes, "first_step_violation", spy)
    monkeypatch.setattr(prototypes, "_TEMPLATE_CACHE", {})
    xi_skip, s_skip = solve_longitudinal(v0, a0, step, beta, None, cfg, T, DT, force_osqp=True)
    assert len(calls) == r and sum(c > 2e-3 for c in calls) == 4
    monkeypatch.setattr(prototypes, "first_step_violation", lambda *args: 0.0)
    monkeypatch.setattr(prototypes, "_TEMPLATE_CACHE", {})
    xi_hard, s_hard = solve_longitudinal(v0, a0, step, beta, None, cfg, T, DT, force_osqp=True)
    np.testing.assert_array_equal(s_skip, s_hard)
    np.testing.assert_array_equal(xi_skip, xi_hard)
    assert np.all(s_skip[:4] == Solver.OSQP_SLACK)
