"""Merging point and Cr = 1/TTC: known answers."""

from __future__ import annotations

import numpy as np
import pytest

from merge_env.prediction.criticality import (
    criticality,
    merging_index,
    merging_point,
    time_to_reach,
)
from merge_env.road import RoadGeometry

ROAD = RoadGeometry.i80()
DT, T = 0.1, 30


def _plan(cross_step: int | None, x0: float = 100.0, v: float = 10.0) -> np.ndarray:
    steps = np.arange(1, T + 1)
    x = x0 + v * steps * DT
    y = np.full(T, ROAD.lane_center(7))
    if cross_step is not None:
        y[cross_step - 1 :] = ROAD.merge_edge + 0.5  # body (width 1.8) overlaps lane 6 from here
    return np.stack([x, y], -1)


def test_merging_point_first_overlap_and_fallback():
    plans = np.stack([_plan(12), _plan(None)])
    dims = np.array([[4.0, 1.8], [5.0, 1.8]])
    step, xmp = merging_index(plans, dims, ROAD)
    np.testing.assert_array_equal(step, [12, 30])
    np.testing.assert_allclose(xmp, [100 + 12 * 1.0 - 4.0, 100 + 30 * 1.0 - 5.0])
    np.testing.assert_allclose(merging_point(plans, dims, ROAD), xmp)


def test_merging_point_uses_body_not_reference_point():
    # reference point still in the ramp lane, but the left half of the body crosses the line
    plan = _plan(None)
    plan[5:, 1] = ROAD.merge_edge + 0.8  # half width 0.9 > 0.8 -> overlap
    step, _ = merging_index(plan[None], np.array([[4.0, 1.8]]), ROAD)
    assert step[0] == 6


def test_ttc_known_answers():
    steps = np.arange(1, T + 1) * DT
    x = np.stack(
        [
            80.0 + 10.0 * steps,  # reaches 100 at t = 2.0 s
            80.0 + 5.0 * steps,  # beyond horizon: 95 at 3 s, then 5 m at 5 m/s -> 4.0 s
            np.full(T, 80.0),  # stopped: never
            110.0 + 10.0 * steps,  # already past
        ]
    )[None]
    v = np.stack([np.full(T, 10.0), np.full(T, 5.0), np.zeros(T), np.full(T, 10.0)])[None]
    mp = np.array([100.0])
    ttc = time_to_reach(x, v, mp, DT, x0=np.array([80.0]))
    np.testing.assert_allclose(ttc[0, :2], [2.0, 4.0], atol=1e-9)
    assert np.isinf(ttc[0, 2])
    cr = criticality(x, v, mp, DT, x0=np.array([80.0]))
    np.testing.assert_allclose(cr[0], [0.5, 0.25, 0.0, 10.0])


def test_interpolation_between_steps_and_cap():
    steps = np.arange(1, T + 1) * DT
    x = (99.0 + 20.0 * steps)[None, None]  # reaches 100 at 0.05 s -> Cr capped at 10
    v = np.full((1, 1, T), 20.0)
    assert criticality(x, v, np.array([100.0]), DT, x0=np.array([99.0]))[0, 0] == 10.0
    assert criticality(x, v, np.array([100.0]), DT, cap=30.0, x0=np.array([99.0]))[
        0, 0
    ] == pytest.approx(20.0)
    x2 = (90.0 + 4.0 * steps)[None, None]  # reaches 100 at 2.5 s, between steps 24 and 25
    v2 = np.full((1, 1, T), 4.0)
    assert criticality(x2, v2, np.array([100.0]), DT)[0, 0] == pytest.approx(1 / 2.5)


def test_monotone_in_arrival():
    steps = np.arange(1, T + 1) * DT
    speeds = np.array([3.0, 6.0, 9.0, 12.0])
    x = 80.0 + speeds[:, None] * steps
    v = np.broadcast_to(speeds[:, None], x.shape)
    cr = criticality(x[None], v[None], np.array([100.0]), DT, x0=np.array([80.0]))
    assert np.all(np.diff(cr[0]) > 0)


def test_input_validation():
    with pytest.raises(ValueError, match="host_plan"):
        merging_index(np.zeros((2, 5)), np.ones((2, 2)), ROAD)
    with pytest.raises(ValueError, match="host_dims"):
        merging_index(np.zeros((2, 5, 2)), np.ones((3, 2)), ROAD)
    with pytest.raises(ValueError, match="merge_point"):
        criticality(np.zeros((2, 4, 5)), np.zeros((2, 4, 5)), np.zeros(3), DT)
    with pytest.raises(ValueError, match="cap"):
        criticality(np.zeros((2, 4, 5)), np.zeros((2, 4, 5)), np.zeros(2), DT, cap=0.0)
