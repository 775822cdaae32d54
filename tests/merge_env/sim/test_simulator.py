from dataclasses import replace

import numpy as np
import pytest

from merge_env.config import Outcome
from merge_env.data.stats import merge_samples
from merge_env.sim.drivers import HostModel, get_preset
from merge_env.sim.dynamics import collision_matrix
from merge_env.sim.simulator import (
    N_VEHICLES,
    branch,
    sample_scenarios,
    sim_step,
    simulate_case,
    simulate_cases,
)
from merge_env.sim.state import HOST, HostMode


@pytest.fixture(scope="module")
def batch():
    return simulate_cases(range(200))


def test_outcome_proportions_and_rare_collisions(batch):
    cases, counts = batch
    n = sum(counts.values())
    assert n == 200
    assert counts["collision"] < 0.01 * n
    assert len(cases) >= 0.9 * n
    yields = np.mean([c.outcome is Outcome.YIELD for c in cases])
    assert 0.25 <= yields <= 0.75


@pytest.mark.parametrize("preset", ["i80_congested", "us101_moderate"])
def test_squeezing_merger_abandons_closing_lane_changes_and_does_not_collide(preset):
    """The calibrated hosts squeeze into short gaps; a lane change whose space closes before the
    host's reference point is over the line is abandoned (back to seeking), never later, and
    the scenes end without collisions."""
    n = 200
    sim, params, eps = sample_scenarios(range(n), preset, n_steps=400)
    edge = params.road.merge_edge
    changing, seek = int(HostMode.CHANGING), int(HostMode.SEEK)
    aborts, collided, done = 0, np.zeros(n, bool), np.zeros(n, bool)
    for k in range(400):
        prev = sim
        sim = sim_step(sim, params, eps[:, k])
        ab = (prev.drivers.host_mode == changing) & (sim.drivers.host_mode == seek) & ~done
        assert (prev.scene.y[ab, HOST] >= edge).all()  # still on the ramp side of the line
        aborts += int(ab.sum())
        col = collision_matrix(sim.scene).any(axis=(1, 2)) & ~done
        collided |= col
        ms = sim.drivers.merge_step
        done |= col | ((ms >= 0) & (sim.scene.t >= ms + 50))
    assert aborts >= 1 and done.mean() > 0.9
    assert collided.sum() < 0.01 * n
    _, counts = simulate_cases(range(n), preset)
    assert counts["collision"] < 0.01 * sum(counts.values())


def test_case_structure(batch):
    cases, _ = batch
    for c in cases[:50]:
        assert c.source == "simulator" and c.meta["preset"] == "i80_congested"
        assert len(c.others) == N_VEHICLES - 3
        assert c.interaction_start <= c.merge_frame
        assert (c.last_frame - c.merge_frame) * c.dt >= 3.5
        # merge frame: first frame the host's reference point is in lane 6
        assert c.host.lane[c.merge_frame] == 6
        assert (c.host.lane[: c.merge_frame] == 7).all()
        end_behind = c.target.x[-1] < c.host.x[-1]
        assert (c.outcome is Outcome.YIELD) == end_behind
        for key in ("seed", "standoff", "decision_changes", "forced_merge", "param_crit_lag"):
            assert key in c.meta
    # several seconds of interaction before the merge on average
    k0 = [max(c.interaction_start, c.first_frame + 10) for c in cases]
    assert np.mean([c.merge_frame - k for c, k in zip(cases, k0)]) > 30


def test_behaviour_variety(batch):
    cases, _ = batch
    assert any(c.meta["standoff"] for c in cases)
    assert any(c.meta["decision_changes"] > 0 for c in cases)
    assert any(c.meta["forced_merge"] for c in cases)
    # the targets ride with the main-lane traffic: inside the preset's bottleneck speed band
    _, _, lo, hi = get_preset("i80_congested").traffic_speed
    speeds = np.array([np.median(c.target.v) for c in cases])
    assert lo <= np.median(speeds) <= hi


def test_seeded_bit_identical_and_batch_independent(batch):
    cases, _ = batch
    by_seed = {c.meta["seed"]: c for c in cases}
    seed = next(iter(by_seed))
    one, reason = simulate_case(seed)
    assert reason == "ok"
    assert one.equals(by_seed[seed])  # atol = 0: bit-identical
    assert np.array_equal(one.target.x, by_seed[seed].target.x)


def test_other_presets_run():
    for name, lo, hi in (("us101_moderate", 12.0, 18.0), ("free_flow", 20.0, 32.0)):
        cases, counts = simulate_cases(range(10), preset=name)
        assert counts["collision"] == 0 and len(cases) >= 8
        assert lo - 2 <= np.median([np.median(c.front.v) for c in cases]) <= hi + 2


def test_bad_inputs():
    with pytest.raises(ValueError, match="preset"):
        simulate_case(0, preset="nope")
    with pytest.raises(ValueError, match="seeds"):
        sample_scenarios([-1])


def test_branch_shapes_determinism_and_no_mutation():
    sim, params, eps = sample_scenarios([7], n_steps=40)
    for k in range(40):
        sim = sim_step(sim, params, eps[:, k])
    x0 = sim.scene.x.copy()
    sc = sim.scene
    T, dt = 30, 0.1
    t = np.arange(1, T + 1) * dt
    xh, vh, yh = sc.x[0, 0], sc.v[0, 0], sc.y[0, 0]
    stay = np.stack([xh + vh * t, np.full(T, yh)], axis=-1)
    # plan 2: jump onto the target's lane right at its nose (its body overlaps the target's)
    ram = np.stack([sc.x[0, 1] + sc.v[0, 1] * t + 1.0, np.full(T, sc.y[0, 1])], axis=-1)
    plans = np.stack([stay, stay, ram])
    res = branch(sim, params, plans, rng=3)
    assert res.target.shape == (3, T, 4) and res.collision.shape == (3,) and res.min_ttc.shape == (3,)
    assert np.array_equal(res.target[0], res.target[1])  # same plan, same random stream
    assert res.collision.tolist()[2] is True
    assert np.array_equal(sim.scene.x, x0)
    again = branch(sim, params, plans, rng=3)
    assert np.array_equal(again.target, res.target)
    with pytest.raises(ValueError, match="host_plans"):
        branch(sim, params, plans[..., :1], rng=0)
    with pytest.raises(ValueError, match="non-finite"):
        branch(sim, params, np.full((1, 3, 2), np.nan), rng=0)


def _host_ahead_of_merge_lane_follower(gap: float):
    """Seed 5 of i80_congested with the host (1.44 m/s, on the ramp centre before the gore) ``gap``
    metres ahead of the front of merge-lane vehicle 5 (the target's follower, at 5.6 m/s), the
    target and its leaders moved 20 m ahead and vehicle 6 20 m behind vehicle 5."""
    from dataclasses import replace

    sim, params, _ = sample_scenarios([5], "i80_congested", n_steps=40)
    sc = sim.scene
    x, v = sc.x.copy(), sc.v.copy()
    x[0, 1:5] += 20.0
    x[0, 5] = x[0, HOST] - sc.length[0, HOST] - gap
    x[0, 6] = x[0, 5] - sc.length[0, 5] - 20.0
    v[0, 5] = v[0, 6] = 5.6
    return replace(sim, scene=replace(sc, x=x, v=v)), params


def test_merge_lane_follower_brakes_for_a_host_that_starts_its_lane_change_ahead():
    """A host slowly changing lanes 5 m ahead of a faster merge-lane vehicle (not the target):
    the follower sees the lane change from the host's lateral speed and brakes before the host's
    body is over the line, so the plan does not end in a collision (the old model reacted only once
    the body reached 0.3 m into the lane, too late: a rear-end crash)."""
    sim, params = _host_ahead_of_merge_lane_follower(5.0)
    sc, road = sim.scene, params.road
    T, dt = 30, params.time.dt
    t = np.arange(1, T + 1) * dt
    y0, y1 = sc.y[0, HOST], float(road.lane_center(road.merge_lane))
    tau = np.clip(t / 2.5, 0.0, 1.0)
    y = y0 + (y1 - y0) * tau**3 * (10 - 15 * tau + 6 * tau**2)
    change = np.stack([sc.x[0, HOST] + sc.v[0, HOST] * t, y], axis=-1)
    res = branch(sim, params, change[None], rng=0)
    assert not res.collision[0]
    # vehicle 5 braked behind the host's rear
    assert res.states[0, :, 5, 3].min() < -3.0
    assert (res.states[0, :, 5, 0] < res.states[0, :, HOST, 0] - sc.length[0, HOST]).all()


def test_merge_lane_follower_stops_behind_a_host_partly_in_its_lane():
    """A host stopped with its body 0.2 m over the merge line (less than the 0.3 m the old model
    needed before a follower saw it): the merge-lane vehicle behind stops behind it instead of
    driving alongside."""
    sim, params = _host_ahead_of_merge_lane_follower(15.0)
    sc, road = sim.scene, params.road
    T = 60
    y_stop = road.merge_edge - 0.2 + 0.5 * sc.width[0, HOST]
    stop = np.tile([sc.x[0, HOST], y_stop], (T, 1))
    res = branch(sim, params, stop[None], rng=0)
    assert not res.collision[0]
    assert (res.states[0, :, 5, 0] < sc.x[0, HOST] - sc.length[0, HOST]).all()
    assert res.states[0, -1, 5, 2] < 0.5  # stopped behind it


# ---------------------------------------------------------------- issue 24: aux-lane free driving
def _us101_round4():
    """``us101_moderate_aux`` as issue 24's round 4 shipped it (docs/calibration.md; the figures
    of these tests were measured on it): ``us101_moderate`` with the free auxiliary-lane driving
    fitted on (``sync_distance`` 128 m, ``aux_speed_gain`` 2.49 m/s, ``seek_speed_gain`` 1.3
    m/s). Round 6 refitted the candidate preset."""
    base = get_preset("us101_moderate")
    return replace(base, name="us101_round4", host=replace(base.host, sync_distance=128.0,
                                                           aux_speed_gain=2.49, seek_speed_gain=1.3))


def _us101_without_free_driving():
    base = _us101_round4()
    return replace(base, host=replace(base.host, sync_distance=0.0, aux_speed_gain=0.0))


def test_aux_speed_gain_alone_changes_nothing():
    """``sync_distance`` 0 (the default) switches the term off: ``aux_speed_gain`` then has no
    effect, so a preset without the parameters simulates as before."""
    base = _us101_without_free_driving()
    gain_only = replace(base, host=replace(base.host, aux_speed_gain=5.0))
    seeds = list(range(30))
    a, ca = simulate_cases(seeds, base)
    b, cb = simulate_cases(seeds, gain_only)
    assert ca == cb and len(a) == len(b) > 20
    for x, y in zip(a, b):
        assert x.host.equals(y.host) and x.target.equals(y.target)
    assert HostModel().sync_distance == 0.0 and HostModel().aux_speed_gain == 0.0


def test_aux_lane_free_driving_runs_faster_than_the_lane_and_still_merges():
    """Switched on (as in round 4's candidate fit ``us101_moderate_aux``), seeking hosts overtake the merge-lane
    traffic beside them on the auxiliary lane: the nearest merge-lane vehicles behind and ahead
    are slower relative to the host (``state_lag_dv``, ``state_lead_dv`` fall), the host runs
    faster, and every scenario still merges before the ramp end."""
    on = _us101_round4()
    assert on.host.sync_distance > 0.0 and on.host.aux_speed_gain > 0.0
    off = _us101_without_free_driving()
    seeds = list(range(120))
    off_cases, _ = simulate_cases(seeds, off)
    on_cases, on_counts = simulate_cases(seeds, on)
    s_off = merge_samples(off_cases, road=off.road)
    s_on = merge_samples(on_cases, road=on.road)
    assert np.median(s_on["state_lag_dv"]) < np.median(s_off["state_lag_dv"]) - 0.3
    assert np.quantile(s_on["state_lag_dv"], 0.25) < np.quantile(s_off["state_lag_dv"], 0.25) - 0.8
    assert np.median(s_on["state_lead_dv"]) < np.median(s_off["state_lead_dv"]) - 0.4
    assert np.median(s_on["state_speed"]) > np.median(s_off["state_speed"]) + 0.2
    assert on_counts["ok"] == len(seeds) and on_counts["ramp_end"] == 0


def _simulated_off_on(off, knob, off_value, on_value, seeds, *, min_ok):
    """The cases of ``seeds`` with the host-model knob ``knob`` off (its value in the preset
    ``off``, which must be ``off_value``, the model's default) and set to ``on_value``:
    ``{"off": (preset, cases), "on": ...}``, each run with no collision, no host at the ramp end
    and at least ``min_ok`` cases."""
    assert getattr(off.host, knob) == off_value == getattr(HostModel(), knob)
    on = replace(off, host=replace(off.host, **{knob: on_value}))
    out = {}
    for name, preset in (("off", off), ("on", on)):
        cases, counts = simulate_cases(seeds, preset)
        assert counts["collision"] == 0 and counts["ramp_end"] == 0 and counts["ok"] >= min_ok, counts
        out[name] = (preset, cases)
    return out


def test_dropping_behind_a_passing_target_merges_behind_it_earlier():
    """Issue 24's ``drop_speed``: a host whose passing target is still alongside drops behind it
    instead of riding beside it toward the ramp end, so in the cases the target passes the host
    merges earlier, faster and closer to its new leader's speed; every scenario still merges
    without a collision. Measured here (120 scenarios of round 4's ``us101_moderate_aux``): merge position
    median 0.96 -> 0.71, new leader - merger 6.5 -> 2.3 m/s, approach speed p10 8.8 -> 11.6 m/s."""
    seeds = list(range(120))
    got = {}
    runs = _simulated_off_on(_us101_round4(), "drop_speed", 0.0, 3.0, seeds, min_ok=len(seeds))
    for name, (preset, cases) in runs.items():
        passed = [c for c in cases if c.outcome is Outcome.PASS]
        assert len(passed) > 20
        got[name] = merge_samples(passed, road=preset.road)
    med = {k: {n: float(np.median(s[k])) for n, s in got.items()}
           for k in ("merge_position", "leader_minus_merger_speed")}
    assert med["merge_position"]["on"] < med["merge_position"]["off"] - 0.15
    assert med["leader_minus_merger_speed"]["on"] < med["leader_minus_merger_speed"]["off"] - 2.0
    assert np.quantile(got["on"]["state_speed"], 0.1) > np.quantile(got["off"]["state_speed"], 0.1) + 1.5


def test_drop_reach_keeps_the_host_ahead_of_a_far_passing_target():
    """Issue 24's ``drop_reach``: a host whose patience with a passing target has run out
    drops behind it only once the target is within ``drop_reach`` behind it; farther back it
    keeps seeking ahead of it, so fewer targets pass and fewer approach frames have a lag
    faster than the merger by more than 2.5 m/s (the host dropping ``drop_speed`` = 2.94 m/s
    below the target); no collision, no host at the ramp end. Measured here (300 scenarios
    of ``us101_moderate_aux``, seeds 100000-100299): passing targets 76 -> 67, frames with
    lag dv > 2.5 m/s 16.8 % -> 12.8 % at 6 m."""
    seeds = list(range(100000, 100300))
    got = {}
    runs = _simulated_off_on(get_preset("us101_moderate_aux"), "drop_reach", 0.0, 6.0, seeds, min_ok=281)
    for name, (preset, cases) in runs.items():
        lag_dv = merge_samples(cases, road=preset.road)["state_lag_dv"]
        got[name] = (sum(c.outcome is Outcome.PASS for c in cases), float(np.mean(lag_dv > 2.5)))
    assert got["on"][0] < got["off"][0] - 5, got
    assert got["on"][1] < got["off"][1] - 0.02, got


def test_aux_gain_spread_makes_faster_drivers_faster_than_their_lag():
    """Issue 24's ``aux_gain_spread``: the free auxiliary-lane speed gain spread by the host's
    desired-speed draw (no new draw: every scenario keeps its drivers and placement) makes the
    hosts who want to go faster run faster than the merge lane beside them, so the approach
    frames' lag dv separates by desired speed and its lower tail grows; no collision, no host at
    the ramp end. Measured here (300 scenarios of ``us101_moderate_aux``, seeds
    100000-100299, spread 0 -> 3 m/s): median lag dv of the hosts with a desired speed above
    the range's middle minus that of the others -0.13 -> -1.50 m/s, lag dv p10 -3.87 -> -4.43."""
    off = get_preset("us101_moderate_aux")
    seeds = list(range(100000, 100300))
    runs = _simulated_off_on(off, "aux_gain_spread", 0.0, 3.0, seeds, min_ok=280)
    mid = off.aux_desired_middle()
    got = {}
    for name, (preset, cases) in runs.items():
        fast = [c for c in cases if c.meta["param_host_desired"] > mid]
        slow = [c for c in cases if c.meta["param_host_desired"] <= mid]
        assert len(fast) > 100 and len(slow) > 100
        lag_dv = merge_samples(cases, road=preset.road)["state_lag_dv"]
        split = (np.median(merge_samples(fast, road=preset.road)["state_lag_dv"])
                 - np.median(merge_samples(slow, road=preset.road)["state_lag_dv"]))
        got[name] = (split, np.quantile(lag_dv, 0.1))
    assert got["on"][0] < got["off"][0] - 0.8, got
    assert got["on"][1] < got["off"][1] - 0.3, got


def test_aux_speed_floor_keeps_the_host_faster_than_a_slow_lane():
    """Issue 24's ``aux_speed_floor``: a host driving free on the auxiliary lane aims at least
    that share of its desired speed, so where the lane beside it is slow it is faster than its
    lag by more; no collision, no host at the ramp end. Measured here (300 scenarios of
    ``us101_moderate_aux``, seeds 100000-100299, floor 0 -> 0.6): lag dv median -0.86 -> -1.18
    m/s, frames with lag dv below -4 m/s 9.4 % -> 11.5 %, approach speed median 15.57 -> 15.89."""
    off = get_preset("us101_moderate_aux")
    seeds = list(range(100000, 100300))
    runs = _simulated_off_on(off, "aux_speed_floor", 0.0, 0.6, seeds, min_ok=280)
    got = {}
    for name, (preset, cases) in runs.items():
        s = merge_samples(cases, road=preset.road)
        got[name] = (np.median(s["state_lag_dv"]), np.mean(s["state_lag_dv"] < -4.0),
                     np.median(s["state_speed"]))
    assert got["on"][0] < got["off"][0] - 0.15, got
    assert got["on"][1] > got["off"][1] + 0.01, got
    assert got["on"][2] > got["off"][2] + 0.15, got


def test_pass_gain_cut_lets_a_passing_target_by_sooner():
    """Issue 24's ``pass_gain_cut``: a host that eases off while the target behind it passes
    is passed sooner, so the passing cases merge earlier after fewer approach frames; the same
    scenarios merge, no collision, no host at the ramp end. Measured here (300 scenarios of
    ``us101_moderate_aux``, seeds 100000-100299, cut 0 -> 3 m/s): 76 passing cases either
    way, approach frames per passing case 132.5 -> 125.2, their merge position median 0.83 ->
    0.75."""
    off = get_preset("us101_moderate_aux")
    seeds = list(range(100000, 100300))
    runs = _simulated_off_on(off, "pass_gain_cut", 0.0, 3.0, seeds, min_ok=280)
    got = {}
    for name, (preset, cases) in runs.items():
        passed = [c for c in cases if c.outcome is Outcome.PASS]
        s = merge_samples(passed, road=preset.road)
        got[name] = (len(passed), s["state_speed"].size / len(passed), np.median(s["merge_position"]))
    assert abs(got["on"][0] - got["off"][0]) <= 5, got
    assert got["on"][1] < got["off"][1] - 4.0, got
    assert got["on"][2] < got["off"][2] - 0.04, got


def test_squeezed_jam_distance_shortens_the_short_accepted_lead_gaps():
    """Issue 24's ``seek_jam``: on I-80 (about 4 m/s) the squeezing host's desired gap is mostly
    its jam distance, so shortening it while the host seeks and changes lane makes the short
    accepted lead time gaps shorter (the lower quartile that ``seek_headway`` could not reach);
    every scenario still merges or is rejected without a collision. Measured here (120
    scenarios of ``i80_congested``, seeds 100000-100119): p25 1.14 -> 0.82 s at 0.3."""
    seeds = list(range(100000, 100120))
    p25 = {}
    runs = _simulated_off_on(get_preset("i80_congested"), "seek_jam", 1.0, 0.3, seeds, min_ok=111)
    for name, (preset, cases) in runs.items():
        p25[name] = float(np.quantile(merge_samples(cases, road=preset.road)["accepted_lead_gap_s"], 0.25))
    assert p25["on"] < p25["off"] - 0.2, p25
