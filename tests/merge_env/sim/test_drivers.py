import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from merge_env.sim.drivers import (
    PRESETS,
    TargetModel,
    get_preset,
    idm_accel,
    lane_change_profile,
    preset_from_file,
    preset_label,
    sample_driver_params,
    update_decision,
)
from merge_env.sim.dynamics import DynamicsParams, step
from merge_env.sim.preset_files import save_preset
from merge_env.sim.simulator import simulate_cases
from merge_env.sim.state import SceneState, TargetDecision

IDM = dict(v0=30.0, T=1.5, a=1.0, b=1.5, s0=2.0)


def _run_follower(leader_x, leader_v, v_init, n):
    """Simulate one IDM follower behind a (constant-speed) leader with the real dynamics."""
    dyn = DynamicsParams()
    sc = SceneState.create(x=[[0.0]], y=[[0.0]], v=[[v_init]], length=4.5, width=1.8)
    for k in range(n):
        lx = leader_x + leader_v * k * dyn.dt
        gap = np.array([[lx - 4.5 - sc.x[0, 0]]]) if np.isfinite(leader_x) else np.array([[np.inf]])
        acc = idm_accel(sc.v, gap, sc.v - leader_v, **IDM)
        sc = step(sc, np.stack([acc, np.zeros_like(acc)], axis=-1), dyn)
    return sc


def test_follower_stops_at_jam_distance_behind_stopped_leader():
    sc = _run_follower(leader_x=60.0, leader_v=0.0, v_init=10.0, n=1500)
    gap = 60.0 - 4.5 - sc.x[0, 0]
    assert sc.v[0, 0] < 1e-3
    assert gap == pytest.approx(IDM["s0"], abs=0.05)


def test_free_vehicle_converges_to_desired_speed():
    sc = _run_follower(leader_x=np.inf, leader_v=0.0, v_init=5.0, n=3000)
    # IDM free road: v -> v0 (delta = 4 approaches slowly at the end)
    assert sc.v[0, 0] == pytest.approx(IDM["v0"], rel=0.02)


def test_idm_equilibrium_has_zero_acceleration():
    v = 10.0
    s_eq = (IDM["s0"] + v * IDM["T"]) / np.sqrt(1 - (v / IDM["v0"]) ** 4)
    assert idm_accel(np.array(v), np.array(s_eq), np.array(0.0), **IDM) == pytest.approx(0.0, abs=1e-12)


def test_lane_change_profile_endpoints_and_symmetry():
    s = lane_change_profile(np.array([-1.0, 0.0, 0.5, 1.0, 2.0]))
    assert s.tolist() == [0.0, 0.0, 0.5, 1.0, 1.0]


def test_hysteresis_rule():
    m = TargetModel(enter=0.4, switch=1.0)
    U, Y, P = (int(TargetDecision.UNDECIDED), int(TargetDecision.YIELD), int(TargetDecision.PASS))
    dec = np.array([U, U, U, Y, Y, P, P, U], np.int8)
    u = np.array([0.5, -0.5, 0.2, -0.8, -1.2, 0.8, 1.2, 5.0])
    active = np.array([True] * 7 + [False])
    assert update_decision(m, dec, u, active).tolist() == [Y, P, U, Y, P, P, Y, U]


def test_presets_and_their_speed_ranges():
    assert set(PRESETS) == {"i80_congested", "us101_moderate", "free_flow", "i80_critical", "i80_inattentive",
                            "us101_critical", "us101_inattentive", "i80_congested_aux",
                            "us101_moderate_aux", "us101_moderate_r10", "us101_moderate_r11",
                            "us101_moderate_r13", "us101_moderate_r15"}
    lo = {k: p.traffic_speed[2] for k, p in PRESETS.items()}
    hi = {k: p.traffic_speed[3] for k, p in PRESETS.items()}
    # the mergers ride with the traffic: each site's band holds the NGSIM mergers' speeds
    # (I-80 median about 3.6 m/s; US-101: merge-area speeds 7.7-11.9, up to 18 m/s downstream)
    assert lo["i80_congested"] < 3.6 < hi["i80_congested"] < 7.7
    assert lo["us101_moderate"] < 14.0 < hi["us101_moderate"] <= 19.0
    assert hi["i80_congested"] < lo["us101_moderate"] and hi["us101_moderate"] < lo["free_flow"]
    with pytest.raises(ValueError, match="unknown preset"):
        get_preset("nope")


def test_sampling_is_seeded_and_heterogeneous():
    p = get_preset("i80_congested")
    a = sample_driver_params(p, np.random.default_rng(3), 4, 13, 2)
    b = sample_driver_params(p, np.random.default_rng(3), 4, 13, 2)
    assert np.array_equal(a.T, b.T) and np.array_equal(a.crit_lag, b.crit_lag)
    assert np.std(a.T) > 0.05
    # log-normal critical gaps with the preset's medians and log-sd (here the literature's I-80
    # medians, 0.24 s lead and 0.34 s lag, log-sd 1.1: the quartiles lie at exp(+-0.674 * 1.1))
    host = dataclasses.replace(p.host, crit_lead_median=0.24, crit_lag_median=0.34, crit_log_sd=1.1)
    big = sample_driver_params(dataclasses.replace(p, host=host), np.random.default_rng(0), 20000, 1, 2)
    assert np.median(big.crit_lead) == pytest.approx(0.24, rel=0.05)
    assert np.median(big.crit_lag) == pytest.approx(0.34, rel=0.05)
    q25, q75 = np.quantile(big.crit_lag, [0.25, 0.75])
    assert (q25, q75) == pytest.approx((0.34 * math.exp(-0.674 * 1.1), 0.34 * math.exp(0.674 * 1.1)), rel=0.06)


def test_invalid_model_config_raises():
    with pytest.raises(ValueError, match=r"TargetModel\.switch"):
        TargetModel(enter=1.0, switch=0.5)
    with pytest.raises(ValueError, match=r"TargetModel\.bias"):
        TargetModel(bias=float("nan"))


def test_presets_that_differ_never_share_case_ids(tmp_path):
    """Issue 24: a calibrated preset file that kept the name us101_moderate gave case ids equal
    to the shipped preset's run, with other trajectories."""
    shipped = get_preset("us101_moderate")
    changed = dataclasses.replace(shipped, stop_and_go=shipped.stop_and_go + 0.05)
    assert preset_label(shipped) == "us101_moderate"
    assert re.fullmatch(r"us101_moderate-[0-9a-f]{8}", preset_label(changed))
    assert preset_label(changed) == preset_label(dataclasses.replace(shipped, stop_and_go=(
        shipped.stop_and_go + 0.05)))
    a, _ = simulate_cases(range(3), shipped)
    b, _ = simulate_cases(range(3), changed)
    assert [c.case_id for c in a][:1] == [f"sim/us101_moderate/s{a[0].meta['seed']}"]
    assert not {c.case_id for c in a} & {c.case_id for c in b}
    # a preset file is named after the file; the shipped calibration file is the shipped preset
    save_preset(changed, tmp_path / "us101_v2.json")
    assert preset_from_file(tmp_path / "us101_v2.json").name == "us101_v2"
    assert preset_from_file(
        Path(__file__).parents[3] / "merge_env" / "sim" / "calibrations" / "us101_moderate.json") == shipped
