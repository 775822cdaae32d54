"""build_samples on hand-made cases: frames, ground truth of yielding / passing targets."""

from __future__ import annotations

import numpy as np
import pytest

from merge_env.config import DEFAULT_TIME, Outcome, TimeConfig
from merge_env.prediction.labelling import build_samples, nearest_prototype, sample_frames
from merge_env.road import RoadGeometry
from merge_env.sim.simulator import simulate_case, simulate_cases
from merge_env.tracks import Case, Track

ROAD = RoadGeometry.i80()
DT = 0.1
F = 120  # frames


def _track(vid: int, x: np.ndarray, y: np.ndarray, length: float = 4.5) -> Track:
    v = np.gradient(x, DT)
    a = np.gradient(v, DT)
    return Track(vid, np.arange(F), x, y, np.maximum(v, 0), a, ROAD.lane_of(x, y), length, 1.8)


def _integrate(v0: float, acc: np.ndarray, x0: float, v_floor: float = 0.0) -> np.ndarray:
    v = np.maximum(v0 + np.cumsum(acc) * DT, v_floor)
    return x0 + np.concatenate([[0.0], np.cumsum(v[1:] * DT)])


def make_case(kind: str, case_id: str = "c") -> Case:
    t = np.arange(F) * DT
    # host at 8 m/s on the ramp, lane change (quintic) from 5.0 s to 9.0 s
    xh = 130.0 + 8.0 * t
    s = np.clip((t - 5.0) / 4.0, 0, 1)
    yh = ROAD.lane_center(7) + (ROAD.lane_center(6) - ROAD.lane_center(7)) * (
        10 * s**3 - 15 * s**4 + 6 * s**5
    )
    acc = np.zeros(F)
    if kind == "yield":  # target starts 6 m behind the host's front and brakes from 3 s
        acc[t >= 3.0] = -1.5
        xt = _integrate(8.0, acc, 124.0, v_floor=3.0)
        outcome = Outcome.YIELD
    else:  # target 1 m behind and accelerates hard from 2 s, passing before the host merges
        acc[(t >= 2.0) & (t < 6.0)] = 1.5
        xt = _integrate(8.0, acc, 129.0)
        outcome = Outcome.PASS
    yt = np.full(F, ROAD.lane_center(6))
    xf = xt[0] + 60.0 + 14.0 * t
    merge = int(np.argmax(ROAD.lane_of(xh, yh) == 6))
    return Case(
        case_id, _track(1, xh, yh), _track(2, xt, yt), _track(3, xf, yt), merge, 15, outcome
    )


def test_sample_frames_window():
    c = make_case("yield")
    ks = sample_frames(c)
    h, t = DEFAULT_TIME.history_steps, DEFAULT_TIME.horizon_steps
    assert ks[0] == max(c.interaction_start, c.first_frame + h)
    assert ks[-1] == min(c.merge_frame - 1, c.last_frame - t)
    assert np.all(np.diff(ks) == 1)


def test_yield_and_pass_ground_truth():
    cy, cp = make_case("yield", "y"), make_case("pass", "p")
    sb = build_samples([cy, cp], ROAD)
    assert sb.n_samples == sample_frames(cy).size + sample_frames(cp).size
    y, p = sb.case_id == "y", sb.case_id == "p"
    assert np.all(sb.outcome[y] == 0) and np.all(sb.outcome[p] == 1)
    # once the target brakes (frames >= 30, with the reaction inside the horizon), it yields
    brake = y & (sb.frame >= 30)
    assert brake.sum() > 5 and np.mean(sb.gt[brake] <= 1) > 0.9
    acc = p & (sb.frame >= 20) & (sb.frame <= 40)
    assert acc.sum() > 5 and np.mean(sb.gt[acc] >= 2) > 0.9
    # the kept distance is the RMSE of x, and gt is its argmin
    np.testing.assert_array_equal(sb.gt, np.argmin(sb.proto_rmse, axis=1))
    i = int(np.flatnonzero(brake)[0])
    d = np.sqrt(np.mean((sb.queries.prototypes[i] - sb.target_future[i, :, 0]) ** 2, axis=1))
    np.testing.assert_allclose(sb.proto_rmse[i], d)
    # host plan is the logged host future
    k = int(sb.frame[i])
    np.testing.assert_array_equal(sb.queries.host_plan[i, :, 0], cy.host.x[k + 1 : k + 31])


def test_nearest_prototype_known_answer():
    protos = np.array([[[0.0, 0.0], [1.0, 1.0], [3.0, 3.0]]])
    gt, rmse = nearest_prototype(protos, np.array([[1.2, 0.9]]))
    assert gt[0] == 1
    np.testing.assert_allclose(
        rmse[0], [np.sqrt((1.44 + 0.81) / 2), np.sqrt(0.05 / 2), np.sqrt((3.24 + 4.41) / 2)]
    )


def test_empty_and_dt_mismatch():
    sb = build_samples([], ROAD)
    assert sb.n_samples == 0 and sb.queries.prototypes.shape == (0, 4, 30)
    with pytest.raises(ValueError, match="dt"):
        build_samples([make_case("yield")], ROAD, time=TimeConfig(dt=0.2, horizon=3.0, history=1.0))


def test_simulated_cases_if_available():
    sim = pytest.importorskip("merge_env.sim.simulator")
    cases, _ = sim.simulate_cases(list(range(12)))
    sb = build_samples(cases, ROAD)
    assert sb.n_samples > 100
    cr = sb.queries.criticality
    assert np.mean(np.all(np.diff(cr, axis=1) >= 0, axis=1)) >= 0.99
    assert len(np.unique(sb.gt)) >= 3


def test_sample_frames_stride_spaces_the_instants():
    case, _ = simulate_case(3)
    every = sample_frames(case)
    spaced = sample_frames(case, stride=10)
    assert np.array_equal(spaced, every[::10])
    with pytest.raises(ValueError, match="stride"):
        sample_frames(case, stride=0)


def test_samples_of_cases_on_different_roads_keep_each_road_in_case_order():
    cases, _ = simulate_cases(range(3), preset="i80_congested")
    near = RoadGeometry(gore=100.0, ramp_end=190.0, taper_end=260.0, name="scene")
    roads = [RoadGeometry.i80(), near, RoadGeometry.i80()][: len(cases)]
    got = build_samples(cases, roads)
    one = [build_samples([c], r) for c, r in zip(cases, roads)]
    assert got.case_id.tolist() == [cid for b in one for cid in b.case_id.tolist()]
    assert got.queries.ramp_end.tolist() == [v for b in one for v in b.queries.ramp_end.tolist()]
    assert set(got.queries.ramp_end.tolist()) == {190.0, RoadGeometry.i80().ramp_end}
    assert np.array_equal(got.gt, np.concatenate([b.gt for b in one]))
