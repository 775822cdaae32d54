"""Absolute outcomes: collision partners, TTC to any vehicle, safety, avoidability, progress."""

from __future__ import annotations

import numpy as np
import pytest

from eval.outcomes import (
    Safety,
    branch_progress,
    collision_partners,
    first_collision,
    is_avoidable,
    min_ttc_any,
    safety_of,
)
from merge_env.sim.drivers import get_preset

ROAD = get_preset("i80_congested").road
MAIN_Y = float(ROAD.lane_center(ROAD.merge_lane))  # 20.13 m
RAMP_Y = float(ROAD.lane_center(ROAD.ramp_lane))  # 23.79 m
V = 5
LENGTH = np.full(V, 4.5)
WIDTH = np.full(V, 1.8)


def _frame(**where: tuple[float, float, float]) -> np.ndarray:
    """``(V, 4)`` frame: every vehicle far apart in the merge lane; ``where`` moves slots
    (``s0`` = host, ``s1`` = target, ...) to ``(x, y, v)``."""
    kin = np.zeros((V, 4))
    kin[:, 0] = 1000.0 + 50.0 * np.arange(V)
    kin[:, 1] = MAIN_Y
    kin[:, 2] = 10.0
    kin[0] = (100.0, RAMP_Y, 10.0, 0.0)
    for key, (x, y, v) in where.items():
        kin[int(key[1:])] = (x, y, v, 0.0)
    return kin


def test_collision_partners_name_the_other_party() -> None:
    frames = np.stack([
        _frame(),  # nothing
        _frame(s0=(100.0, MAIN_Y, 10.0), s1=(98.0, MAIN_Y, 10.0)),  # host on the target's front
        _frame(s0=(100.0, MAIN_Y, 10.0), s2=(103.0, MAIN_Y, 10.0)),  # host into the front's rear
        _frame(s0=(100.0, MAIN_Y, 10.0), s4=(101.0, MAIN_Y, 10.0)),  # another vehicle
        _frame(s1=(500.0, MAIN_Y, 10.0), s2=(502.0, MAIN_Y, 10.0)),  # the target alone
        _frame(s0=(ROAD.taper_end - 5.0, RAMP_Y, 5.0)),  # out of ramp
        # half in the merge lane, hit by slot 3 from behind: the host, not the road
        _frame(s0=(100.0, MAIN_Y + 1.4, 0.0), s3=(96.0, MAIN_Y, 10.0)),
    ])
    assert collision_partners(frames, LENGTH, WIDTH, np.ones(V, bool), ROAD) == [
        None, "target", "front", "traffic:4", "target-front", "road", "traffic:3",
    ]
    absent = np.ones(V, bool)
    absent[4] = False  # an absent slot never collides
    assert collision_partners(frames[3:4], LENGTH, WIDTH, absent, ROAD) == [None]


def test_first_collision_of_rollouts() -> None:
    safe = np.stack([_frame(), _frame(), _frame()])
    crash = np.stack([_frame(), _frame(s0=(100.0, MAIN_Y, 10.0), s2=(103.0, MAIN_Y, 10.0)),
                      _frame(s0=(100.0, MAIN_Y, 10.0), s1=(99.0, MAIN_Y, 10.0))])
    partners, steps = first_collision(np.stack([safe, crash]), LENGTH, WIDTH, np.ones(V, bool), ROAD)
    assert partners == [None, "front"] and steps.tolist() == [-1, 1]


def test_min_ttc_to_any_vehicle() -> None:
    # host 10 m/s; slot 3 ahead in its lane, rear 15 m ahead, 5 m/s: 15 / 5 = 3 s
    f = _frame(s0=(100.0, MAIN_Y, 10.0), s3=(119.5, MAIN_Y, 5.0))
    assert float(min_ttc_any(f[None], LENGTH, WIDTH, np.ones(V, bool))) == pytest.approx(3.0)
    # over two steps the smaller counts; a laterally clear vehicle never does
    g = _frame(s0=(100.0, MAIN_Y, 10.0), s3=(110.5, MAIN_Y, 5.0), s4=(101.0, MAIN_Y - 3.66, 0.0))
    assert float(min_ttc_any(np.stack([f, g]), LENGTH, WIDTH, np.ones(V, bool))) == pytest.approx(6.0 / 5.0)
    pres = np.ones(V, bool)
    pres[3] = False
    assert np.isinf(min_ttc_any(np.stack([f, g]), LENGTH, WIDTH, pres))
    # a batch of roll-outs (K, T, V, 4) gives (K,)
    out = min_ttc_any(np.stack([np.stack([f]), np.stack([g])]), LENGTH, WIDTH, np.ones(V, bool))
    assert out.shape == (2,) and out[0] == pytest.approx(3.0) and out[1] == pytest.approx(1.2)


def test_safety_and_avoidable() -> None:
    assert safety_of("road", None) is Safety.UNSAFE
    assert safety_of(None, 1.49) is Safety.NEAR_MISS
    assert safety_of(None, 1.5) is Safety.SAFE and safety_of(None, None) is Safety.SAFE
    assert safety_of(None, 2.5, near_miss_ttc=3.0) is Safety.NEAR_MISS
    s = [Safety.SAFE, Safety.NEAR_MISS, Safety.UNSAFE]
    assert is_avoidable(s, 2) and is_avoidable(s, 1) and not is_avoidable(s, 0)
    assert not is_avoidable(["unsafe", "near_miss"], 0)  # nothing safe to choose instead


def test_branch_progress() -> None:
    h = np.zeros((2, 3, 4))
    h[0, :, 0], h[0, :, 1] = [100, 101, 102], RAMP_Y
    h[1, :, 0], h[1, :, 1] = [100, 102, 104], [RAMP_Y, 21.0, MAIN_Y]
    entered, x_end = branch_progress(h, ROAD)
    assert entered.tolist() == [False, True] and x_end.tolist() == [102.0, 104.0]


def test_min_ttc_any_is_the_least_pair_ttc_of_present_pairs() -> None:
    # every (host, other) pair with both present, through the scalar pair_ttc (the definition),
    # against the batched min_ttc_any: the same float, with presence per slot, per roll-out
    # and per step (absent slots are skipped, not computed and masked)
    from merge_env.sim.kernels import pair_ttc

    rng = np.random.default_rng(3)
    k_n, s_n, v_n = 4, 6, 7
    kin = np.zeros((k_n, s_n, v_n, 4))
    kin[..., 0] = rng.uniform(0.0, 60.0, (k_n, s_n, v_n))
    kin[..., 1] = rng.choice([MAIN_Y, MAIN_Y - 1.5, MAIN_Y - 3.66], (k_n, s_n, v_n))
    kin[..., 2] = rng.uniform(0.0, 20.0, (k_n, s_n, v_n))
    length, width = rng.uniform(3.5, 6.0, v_n), rng.uniform(1.6, 2.2, v_n)
    for pres in (rng.random(v_n) < 0.7, rng.random((k_n, 1, v_n)) < 0.6, rng.random((k_n, s_n, v_n)) < 0.5):
        p = np.broadcast_to(pres, (k_n, s_n, v_n))
        want = np.full(k_n, np.inf)
        for r in range(k_n):
            for s in range(s_n):
                h = kin[r, s, 0]
                for j in range(1, v_n):
                    if p[r, s, 0] and p[r, s, j]:
                        o = kin[r, s, j]
                        want[r] = min(want[r], pair_ttc(h[0], h[1], h[2], length[0], width[0],
                                                        o[0], o[1], o[2], length[j], width[j]))
        got = min_ttc_any(kin, length, width, pres)
        assert got.shape == (k_n,) and got.tobytes() == want.tobytes()
