import numpy as np
import pytest

from merge_env.road import RoadGeometry
from merge_env.sim.dynamics import (
    DynamicsParams,
    collision_matrix,
    collisions,
    collisions_of,
    off_road,
    ramp_end_reached,
    step,
)
from merge_env.sim.state import SceneState

P = DynamicsParams()


def _one(x=0.0, y=20.13, v=10.0, a=0.0, vy=0.0):
    return SceneState.create(x=[[x]], y=[[y]], v=[[v]], length=4.5, width=1.8, a=[[a]], vy=[[vy]])


def test_double_integrator_known_answer():
    nxt = step(_one(v=10.0), np.array([[[1.0, 0.0]]]), P)
    assert nxt.x[0, 0] == pytest.approx(10.0 * 0.1 + 0.5 * 1.0 * 0.01)
    assert nxt.v[0, 0] == pytest.approx(10.1)
    assert nxt.t[0] == 1


def test_jerk_and_accel_limits():
    nxt = step(_one(a=0.0), np.array([[[4.0, 0.0]]]), P)
    assert nxt.a[0, 0] == pytest.approx(P.jerk_max * P.dt)  # 1.5 m/s^2 after one step
    sc = _one(a=-7.9)
    for _ in range(3):
        sc = step(sc, np.array([[[-100.0, 0.0]]]), P)
    assert sc.a[0, 0] == pytest.approx(P.a_min)


def test_lateral_rate_limit():
    nxt = step(_one(), np.array([[[0.0, 2.5]]]), P)
    assert nxt.vy[0, 0] == pytest.approx(P.ay_max * P.dt)
    assert nxt.y[0, 0] == pytest.approx(20.13 + 0.4 * 0.1)


def test_stops_exactly_without_reversing():
    sc = _one(v=0.3, a=-8.0)
    nxt = step(sc, np.array([[[-8.0, 0.0]]]), P)
    assert nxt.v[0, 0] == 0.0
    assert nxt.x[0, 0] == pytest.approx(0.3**2 / 16.0)


def test_nonfinite_action_raises():
    with pytest.raises(ValueError, match="non-finite"):
        step(_one(), np.array([[[np.nan, 0.0]]]), P)
    with pytest.raises(ValueError, match="shape"):
        step(_one(), np.zeros((1, 2)), P)


def test_planted_overlap_is_a_collision():
    # B=2: scenario 0 has overlapping bodies, scenario 1 touching bumpers (not a collision)
    x = [[10.0, 12.0, 50.0], [10.0, 14.5, 50.0]]
    y = [[20.0, 21.0, 20.0], [20.0, 20.0, 20.0]]
    sc = SceneState.create(x=x, y=y, v=np.zeros((2, 3)), length=4.5, width=1.8)
    cm = collision_matrix(sc)
    assert cm[0, 0, 1] and cm[0, 1, 0] and not cm[0].diagonal().any()
    assert not cm[1].any()
    assert collisions(sc).tolist() == [[True, True, False], [False, False, False]]
    absent = SceneState.create(x=x, y=y, v=np.zeros((2, 3)), length=4.5, width=1.8,
                               present=[[True, False, True], [True, True, True]])
    assert not collision_matrix(absent)[0].any()


def test_off_road_and_ramp_end():
    road = RoadGeometry.i80()
    ramp_c = float(road.lane_center(7))
    sc = SceneState.create(x=[[150.0, 230.0, 150.0, 260.0]], y=[[ramp_c, ramp_c, 14.0, ramp_c]],
                           v=np.zeros((1, 4)), length=4.5, width=1.8)
    assert off_road(sc, road).tolist() == [[False, True, True, True]]
    assert ramp_end_reached(sc, road).tolist() == [[False, False, False, True]]


def test_collisions_of_matches_full_matrix():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 30, (50, 6))
    y = rng.choice([18.3, 20.13, 21.5, 23.8], (50, 6))
    pres = rng.random((50, 6)) > 0.2
    sc = SceneState.create(x=x, y=y, v=np.zeros((50, 6)), length=4.5, width=1.8, present=pres)
    full = collision_matrix(sc).any(axis=2)
    assert full.any() and not full.all()
    assert np.array_equal(collisions_of(sc, (0, 1, 4)), full[:, [0, 1, 4]])
