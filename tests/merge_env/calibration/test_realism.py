"""Issue 24's realism tolerances (merge_env.calibration.realism) and the loss scaled by them."""

from __future__ import annotations

import math

import pytest

from merge_env.calibration.fit import DEFAULT_SPACE, LossScale, study_fingerprint, target_loss
from merge_env.calibration.realism import tolerance, within
from merge_env.sim.drivers import get_preset


@pytest.mark.parametrize(("key", "stat", "target", "tol"), [
    ("state_speed", "p50", 14.9, 1.0),  # speeds: 1 m/s whatever their size
    ("state_lag_dv", "p25", -4.2, 1.0),
    ("merger_speed", "p10", 10.0, 1.0),
    ("merger_minus_follower_speed", "p50", 1.01, 0.5),
    ("accepted_lead_gap_s", "p25", 0.88, 0.2),
    ("accepted_lead_gap_s", "p50", 1.35, 0.3375),  # 25 %
    ("state_lag_dx", "p90", -5.0, 1.25),
    ("let_by_share", "mean", 0.3, 0.1),
    ("accepted_lag_gap_s", "p50", 0.0, 0.1),  # a relative tolerance is floored
])
def test_tolerances(key, stat, target, tol):
    assert tolerance(key, stat, target) == pytest.approx(tol)


def test_within_needs_the_sign_of_a_speed_difference_and_a_value():
    assert within("leader_minus_merger_speed", "p50", -0.4, -0.8)
    assert not within("leader_minus_merger_speed", "p50", -0.4, 0.05)  # 0.45 off, wrong sign
    assert within("state_speed", "p10", 12.0, 11.0) and not within("state_speed", "p10", 12.0, 10.9)
    assert not within("state_speed", "p10", 12.0, math.nan)


def test_tolerance_loss_weighs_speeds_in_m_s():
    """Relative, a state speed 3 m/s off costs less than a speed difference 0.4 m/s off; by
    tolerance it costs 9 (three tolerances), the speed difference 0.64."""
    targets = {"quantities": {"state_speed": {"p50": 15.0}, "state_lag_dv": {"p50": -2.0}}}
    sim = {"state_speed": {"p50": 12.0}, "state_lag_dv": {"p50": -1.2}}
    assert target_loss(sim, targets) == pytest.approx(((3 / 15) ** 2 + (0.8 / 2) ** 2) / 2)
    assert target_loss(sim, targets, scale=LossScale.TOLERANCE) == pytest.approx((9 + 0.64) / 2)


def test_the_loss_scale_is_part_of_the_fingerprint_and_relative_keeps_the_old_one():
    base, targets = get_preset("i80_congested"), {"quantities": {"merger_speed": {"p50": 3.6}}}
    kw = dict(n_cases=20, seed=0, space=DEFAULT_SPACE)
    rel = study_fingerprint(base, targets, **kw)
    assert study_fingerprint(base, targets, **kw, loss_scale=LossScale.RELATIVE) == rel
    tol = study_fingerprint(base, targets, **kw, loss_scale=LossScale.TOLERANCE)
    assert [k for k in rel if rel[k] != tol[k]] == ["loss definition"]
    assert tol["loss definition"].endswith("/tolerance") and "/" in rel["loss definition"]
