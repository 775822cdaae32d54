"""The numpy reference of the driver-model step (a test oracle, not production code).

:func:`sim_step` here is the vectorised numpy formulation of
:func:`merge_env.sim.simulator.sim_step`, which runs the scalar kernel
:func:`merge_env.sim.kernels.sim_step_kernel`. ``tests/merge_env/sim/test_kernels.py`` holds the
two equal bit for bit on every path (fixed and searched leaders, action / kinematic / presence
overrides, actuation noise); the formulas are written independently of the kernel's loops, so a
change of the model must be made in both (this file documents the model array by array).

The environments' outputs have numpy oracles here too, with the signatures of the kernels they
mirror (:func:`observe_kernel`, :func:`events_kernel`, :func:`roll_events_kernel`,
:func:`vector_outputs_kernel`): the observation and the event tests (body overlaps, off road,
ramp end) written array by array on a road rebuilt from the packed constants.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.sim import kernels as K
from merge_env.sim.drivers import idm_accel, lane_change_profile, target_utility, update_decision
from merge_env.sim.dynamics import host_target_ttc, step
from merge_env.sim.kernels import (
    aux_free_weight,
    event_codes,
    host_in_merge_lane,
    reward_rows,
    seek_headway_factor,
    target_inattentive,
)
from merge_env.sim.simulator import (
    COOP_DECEL,
    INTRUDE,
    SIGNAL_SPEED,
    SIGNAL_TIME,
    Override,
    SimParams,
    SimState,
    geometric_host_mode,
)
from merge_env.sim.state import (
    FRONT,
    HOST,
    TARGET,
    DriverState,
    HostMode,
    SceneState,
    TargetDecision,
)

# plain-int copies of the enums (comparing numpy arrays with IntEnum members is slow)
_APPROACH, _SEEK, _CHANGING, _MERGED = (int(m) for m in HostMode)
_UNDECIDED, _YIELD, _PASS = (int(m) for m in TargetDecision)


def _clip(a: Any, lo: Any, hi: Any) -> Any:
    """``np.clip`` without its dispatch overhead (hot path)."""
    return np.minimum(np.maximum(a, lo), hi)


def _follow_generic(
    sc: SceneState, params: SimParams, mode: NDArray[np.int8], vlx_all: NDArray[np.float64],
    vlv_all: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Leader gap and speed ``(B, V)`` by pairwise search (any lane layout; used in replay)."""
    road = params.road
    x, y, v, ln, pres = sc.x, sc.y, sc.v, sc.length, sc.present
    hw = 0.5 * sc.width
    w = road.lane_width
    B, V = x.shape
    follow = np.floor(y / w).astype(np.int64) + 1
    follow[:, HOST] = np.where(mode >= _CHANGING, road.merge_lane, road.ramp_lane)
    lo = (follow - 1) * w + INTRUDE
    hi = follow * w - INTRUDE
    occ = ((y + hw)[:, None, :] > lo[:, :, None]) & ((y - hw)[:, None, :] < hi[:, :, None])
    # the host is seen in the merge lane once its body is over the line, or while it changes
    # lanes toward it (host_in_merge_lane)
    over = host_in_merge_lane(y[:, HOST] - hw[:, HOST], sc.vy[:, HOST], road.merge_edge, SIGNAL_SPEED,
                              SIGNAL_TIME)
    occ[:, :, HOST] |= over[:, None] & (follow == road.merge_lane)
    cand = occ & (x[:, None, :] > x[:, :, None]) & pres[:, None, :]
    cand[:, np.arange(V), np.arange(V)] = False
    gapm = np.where(cand, (x - ln)[:, None, :] - x[:, :, None], np.inf)
    j = np.argmin(gapm, axis=2)
    ar = np.arange(B)[:, None]
    gap = gapm[ar, np.arange(V)[None, :], j]
    v_lead = v[ar, j]
    li = follow - road.main_lanes[0]
    in_main = (li >= 0) & (li < len(road.main_lanes))
    li_c = _clip(li, 0, len(road.main_lanes) - 1)
    g_vl = np.where(in_main, vlx_all[ar, li_c] - x, np.inf)
    use_vl = g_vl < gap
    return np.where(use_vl, g_vl, gap), np.where(use_vl, vlv_all[ar, li_c], v_lead)


def _follow_fixed(
    sc: SceneState, params: SimParams, mode: NDArray[np.int8], vlx_all: NDArray[np.float64],
    vlv_all: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Leader gap and speed ``(B, V)`` for a lane-keeping scene of known order: each vehicle
    follows its fixed leader (``params.leader0``, -1 = the lane's virtual leader) or the host when
    the host's body reaches into its lane ahead of it. Host column: unused (the host's own
    leader is chosen in :func:`driver_actions`)."""
    road = params.road
    x, v, ln = sc.x, sc.v, sc.length
    shape = x.shape
    virt = params.virtual
    lf, vf = params.leader_flat, params.vl_flat
    gap = np.where(virt, vlx_all.take(vf).reshape(shape), (x - ln).take(lf).reshape(shape)) - x
    v_lead = np.where(virt, vlv_all.take(vf).reshape(shape), v.take(lf).reshape(shape))
    # the host as a leader where it reaches into a follower's lane band
    yh, hwh, xh = sc.y[:, HOST], 0.5 * sc.width[:, HOST], x[:, HOST]
    lanes = params.lane_numbers
    occ = ((yh + hwh)[:, None] > (lanes - 1) * road.lane_width + INTRUDE) & (
        (yh - hwh)[:, None] < lanes * road.lane_width - INTRUDE)
    # the host counts in the merge lane once its body is over the line, or while it changes
    # lanes toward it (host_in_merge_lane)
    occ[:, -1] |= host_in_merge_lane(yh - hwh, sc.vy[:, HOST], road.merge_edge, SIGNAL_SPEED, SIGNAL_TIME)
    seen = occ.take(vf).reshape(shape)
    # an inattentive target in the merge lane sees the host only once its whole body is over the
    # line (target_inattentive, issue 22)
    target = params.preset.target
    inatt = target_inattentive(params.drivers.courtesy, target.inattentive_share, target.inattentive_courtesy())
    in_merge = np.clip(params.lane_idx[:, TARGET], 0, len(lanes) - 1) == len(lanes) - 1
    seen[:, TARGET] = np.where(inatt & in_merge, yh + hwh < road.merge_edge, seen[:, TARGET])
    ahead = seen & (xh[:, None] > x)
    g_h = np.where(ahead, (xh - ln[:, HOST])[:, None] - x, np.inf)
    use_h = g_h < gap
    return np.where(use_h, g_h, gap), np.where(use_h, v[:, HOST:HOST + 1], v_lead)


def virtual_leaders(sim: SimState, params: SimParams) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Phase 0: positions [m] and speeds [m/s] ``(B, L)`` of the virtual leaders now (the
    downstream bottleneck's stop-and-go wave)."""
    d = params.drivers
    t_sec = sim.scene.t * params.time.dt
    om = params.wave_omega
    ph = om * t_sec[:, None] + d.wave_phase
    amp = params.preset.stop_and_go
    vlx_all = params.vl_x0 + d.lane_speed * (t_sec[:, None] + amp * (params.cos_phase0 - np.cos(ph)) / om)
    vlv_all = d.lane_speed * (1.0 + amp * np.sin(ph))
    return vlx_all, vlv_all


def leaders(sim: SimState, params: SimParams, vlx_all: NDArray[np.float64], vlv_all: NDArray[np.float64]
            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Phase 1: leader gap [m] and speed [m/s] ``(B, V)`` of every vehicle (host column unused)."""
    if params.leader0 is not None:
        return _follow_fixed(sim.scene, params, sim.drivers.host_mode, vlx_all, vlv_all)
    return _follow_generic(sim.scene, params, sim.drivers.host_mode, vlx_all, vlv_all)


def target_decision(sim: SimState, params: SimParams, eps: NDArray[np.float64], acc: NDArray[np.float64],
                    gap: NDArray[np.float64], dv: NDArray[np.float64]) -> tuple[NDArray[Any], ...]:
    """Phase 2, the interactive target: ``(decision, n_changes, noise, acc_t, since)`` ``(B,)``
    from its car following ``acc[:, TARGET]`` (leader gap ``gap``, approach rate ``dv``)."""
    sc, ds, road, d = sim.scene, sim.drivers, params.road, params.drivers
    tm, hm = params.preset.target, params.preset.host
    dt = params.time.dt
    x, v, ln, y = sc.x, sc.v, sc.length, sc.y
    mode = ds.host_mode
    xh, vh, lh, yh = x[:, HOST], v[:, HOST], ln[:, HOST], y[:, HOST]
    xt, vt, lt = x[:, TARGET], v[:, TARGET], ln[:, TARGET]
    # time gap of the host's rear ahead of the target's front [s] (speed floored at MIN_SPEED)
    tg = (xh - lh - xt) / np.maximum(vt, K.MIN_SPEED)
    d_end = road.ramp_end - xh
    # AR(1) utility noise
    noise = tm.noise_rho * ds.noise + params.noise_gain * eps[:, 0]
    u = target_utility(tm, tg, vh - vt, d_end, (params.ramp_center - yh) / road.lane_width, d.courtesy,
                       noise, ds.standoff_steps * dt)
    not_merged = mode != _MERGED
    passed = xh < xt - lt - K.PASS_MARGIN  # host entirely behind the target: resolved as pass
    active = (xh >= road.gore) & (np.abs(tg) < tm.interact_gap) & not_merged & ~passed
    dec = update_decision(tm, ds.decision, u, active)
    dec[passed & not_merged & (ds.decision != _UNDECIDED)] = _PASS
    dec[~not_merged & (xh - lh > xt)] = _YIELD
    und = _UNDECIDED
    n_changes = ds.n_changes + ((dec != ds.decision) & (ds.decision != und) & (dec != und))
    is_pass, is_yield = dec == _PASS, dec == _YIELD
    T1, a1, b1, s01, v01 = d.T[:, TARGET], d.a[:, TARGET], d.b[:, TARGET], d.s0[:, TARGET], d.v0[:, TARGET]
    acc_t = acc[:, TARGET]
    if is_pass.any():
        # a passing target closes up: shorter headway, more acceleration, at most
        # pass_accel_gain (default PASS_ACCEL_GAIN) above its own car following
        acc_pass = idm_accel(vt, gap[:, TARGET], dv[:, TARGET], v01, T1 * tm.pass_headway,
                             a1 * tm.pass_speed_gain, b1, s01, d.delta)
        gain = np.full(vt.shape, tm.pass_accel_gain)
        # issue 24 (TargetModel.pass_alongside_gain; 0 = off): alongside the host (its front
        # past the host's rear, its rear not yet past the host's front) it may accelerate that
        # much more (completing the pass)
        if tm.pass_alongside_gain > 0.0:
            along = not_merged & (xt > xh - lh) & (xt - lt < xh)
            gain = np.where(along, gain + tm.pass_alongside_gain, gain)
        acc_t = np.where(is_pass, np.minimum(acc_pass, acc_t + gain), acc_t)
    # time since the merge frame [s] (0 before): squeezed headways relax back over it
    since = np.where(ds.merge_step >= 0, (sc.t - ds.merge_step) * dt, 0.0)
    yielding = is_yield & not_merged
    # a target that yielded with a shorter headway (``yield_headway`` < 1) keeps following the
    # merged host's rear with it, relaxing back to its own (docs/DESIGN.md 4a), while the host
    # is its nearest leader (not when the host merged in front of the target's own leader)
    relaxing = (is_yield & ~not_merged & (xh - lh > xt) & (tm.yield_headway != 1.0)
                & (xh - lh - xt <= gap[:, TARGET]))
    if yielding.any() or relaxing.any():
        # a yielding target follows the host's rear (braking at most YIELD_DECEL)
        T_y = T1 * seek_headway_factor(tm.yield_headway, since, hm.relax_time)
        acc_y = idm_accel(vt, xh - lh - xt - tm.yield_gap, vt - vh, v01, T_y, a1, b1, s01, d.delta)
        acc_t = np.where(yielding, np.minimum(acc_t, np.maximum(acc_y, -K.YIELD_DECEL)), acc_t)
        acc_t = np.where(relaxing, np.maximum(acc_y, -K.YIELD_DECEL), acc_t)
    return dec, n_changes, noise, acc_t, since


def merge_lane_neighbours(sim: SimState, params: SimParams) -> tuple[NDArray[Any], ...]:
    """Phase 3a: the host's merge-lane neighbours by body centres, ``(lead, lead2, lag, lag2,
    d_lead, d_lead2, d_lag, d_lag2)`` ``(B,)``: slots (0 where none) and distances [m] (``inf``
    where none) of the nearest vehicle ahead / behind and of the nearest one that is not the
    target (``*2``)."""
    sc, road = sim.scene, params.road
    x, y, ln, pres = sc.x, sc.y, sc.length, sc.present
    ar = params.rows[:, 0]
    in6 = pres & (np.floor(y / road.lane_width) + 1 == road.merge_lane)
    in6[:, HOST] = False
    rel = (x - 0.5 * ln) - (x[:, HOST] - 0.5 * ln[:, HOST])[:, None]
    ahead_m = np.where(in6 & (rel > 0), rel, np.inf)
    behind_m = np.where(in6 & (rel <= 0), -rel, np.inf)
    out = []
    for m in (ahead_m, behind_m):
        j = np.argmin(m, axis=1)
        m2 = m.copy()
        m2[:, TARGET] = np.inf
        j2 = np.argmin(m2, axis=1)
        out.append((j, j2, m[ar, j], m2[ar, j2]))
    (lead, lead2, ba, ba2), (lag, lag2, bb, bb2) = out
    return lead, lead2, lag, lag2, ba, ba2, bb, bb2


def gap_acceptance(sim: SimState, params: SimParams, nb: tuple[NDArray[Any], ...], dec: NDArray[np.int8],
                   since: NDArray[np.float64], pass_steps: NDArray[np.int64]) -> tuple[NDArray[Any], ...]:
    """Phase 3b, the model-driven host: ``(acc_h, accept, abort, forced, lag, has_lag)`` ``(B,)``
    (longitudinal command [m/s^2], start / abandon a lane change, forced merge, its lag slot)."""
    sc, ds, road, d = sim.scene, sim.drivers, params.road, params.drivers
    hm = params.preset.host
    dt = params.time.dt
    x, v, ln = sc.x, sc.v, sc.length
    ar = params.rows[:, 0]
    mode = ds.host_mode
    seeking = mode == _SEEK
    xh, vh, lh, yh = x[:, HOST], v[:, HOST], ln[:, HOST], sc.y[:, HOST]
    d_end = road.ramp_end - xh
    is_pass, is_yield = dec == _PASS, dec == _YIELD
    lead, lead2, lag, lag2, ba, ba2, bb, bb2 = nb
    has_lead, has_lag = ba < np.inf, bb < np.inf
    hT, ha, hb, hs0 = d.T[:, HOST], d.a[:, HOST], d.b[:, HOST], d.s0[:, HOST]
    a_free = idm_accel(vh, np.inf, 0.0, d.host_desired, hT, ha, hb, hs0, d.delta)
    a_end = idm_accel(vh, params.stop_x - xh, vh, d.host_desired, hT, ha, hb, K.STOP_S0, d.delta)
    # a target that keeps refusing longer than the host's patience: aim behind it
    drop = has_lag & (lag == TARGET) & is_pass & (pass_steps * dt > d.patience)
    # issue 24 (HostModel.drop_reach; 0 = off): only once the target's front is within
    # drop_reach behind the host's rear (farther back it stays the lag the host seeks ahead of)
    if hm.drop_reach > 0.0:
        drop = drop & (xh - lh - x[:, TARGET] < hm.drop_reach)
    lead = np.where(drop, TARGET, lead)
    has_lead = has_lead | drop
    lag = np.where(drop, lag2, lag)
    has_lag = np.where(drop, bb2 < np.inf, has_lag)
    # a yielding target slightly ahead: aim in front of it (else both wait for the other)
    go = has_lead & (lead == TARGET) & is_yield
    lead = np.where(go, lead2, lead)
    has_lead = np.where(go, ba2 < np.inf, has_lead)
    lag = np.where(go, TARGET, lag)
    has_lag = has_lag | go
    lead_gap = np.where(has_lead, (x - ln)[ar, lead] - xh, np.inf)
    lag_gap = np.where(has_lag, xh - lh - x[ar, lag], np.inf)
    v_lag = np.where(has_lag, v[ar, lag], 0.0)
    v_ld = np.where(has_lead, v[ar, lead], vh)
    # a squeezing merger holds a shorter headway (``seek_headway``) until the merge frame,
    # then relaxes back to its own (docs/DESIGN.md 4a: time constant about 7.5 s)
    hTe = hT * seek_headway_factor(hm.seek_headway, since, hm.relax_time)
    # issue 24 (HostModel.seek_jam; 1 = off): the squeeze shortens the jam distance s0 as well
    # (at crawling speeds s0, not v T, sets the gap), relaxing back the same way
    hs0e = hs0 * seek_headway_factor(hm.seek_jam, since, hm.relax_time)
    a_idm = idm_accel(vh, lead_gap, vh - v_ld, d.host_desired, hTe, ha, hb, hs0e, d.delta)
    # seeking: hold station one desired gap behind the chosen lead at its speed plus
    # ``seek_speed_gain`` (a smooth proportional controller; a lead alongside is dropped
    # behind gently, not by hard braking)
    v_des = v_ld + hm.seek_speed_gain + K.SEEK_GAIN * _clip(lead_gap - (hs0e + vh * hTe), -K.SEEK_GAP_CLIP,
                                                            K.SEEK_GAP_CLIP)
    # issue 24 (HostModel.drop_speed; 0 = off): a host whose chosen lead is a passing target
    # still alongside drops behind it drop_speed below its speed, not by station keeping
    dropping = (hm.drop_speed > 0.0) & has_lead & (lead == TARGET) & is_pass & (lead_gap < 0.0)
    v_des = np.where(dropping, v_ld - hm.drop_speed, v_des)
    # issue 24 (HostModel.drop_floor; 0 = off): the drop aims no lower than that share of the
    # host's desired speed
    if hm.drop_floor > 0.0:
        v_des = np.where(dropping, np.maximum(v_des, hm.drop_floor * d.host_desired), v_des)
    a_ctrl = _clip(v_des - vh, -K.SEEK_DECEL, np.maximum(ha, K.SEEK_ACCEL))
    a_aim = np.where(lead_gap > 0.0, np.minimum(np.maximum(a_idm, -K.SEEK_IDM_DECEL), a_ctrl), a_ctrl)
    a_aim = np.where(has_lead, a_aim, a_free)
    forced = ds.forced | (seeking & (d_end < hm.forced_time * vh + hm.forced_margin))
    f = np.where(forced, hm.forced_factor, 1.0)
    # MOBIL-style safety: the new follower's IDM braking after the insertion stays bounded
    lg = np.where(has_lag, lag, 0)
    a_lag = idm_accel(v_lag, lag_gap, v_lag - vh, d.v0[ar, lg], d.T[ar, lg], d.a[ar, lg],
                      d.b[ar, lg], d.s0[ar, lg], d.delta)
    a_lag = np.where(has_lag, a_lag, 0.0)
    safe = -np.where(forced, hm.safe_decel_forced, hm.safe_decel)
    # space left to the chosen lead and, one second ahead, to the lag [m]
    lead_space = lead_gap
    lag_space = lag_gap + np.minimum(vh - v_lag, 0.0)
    accept = (
        seeking
        & (lead_gap >= np.maximum(d.crit_lead * np.maximum(vh, K.MIN_SPEED), hm.min_space) * f)
        & (lag_gap >= np.maximum(d.crit_lag * np.maximum(v_lag, K.MIN_SPEED), hm.min_space) * f)
        & (lag_space >= hm.min_space * f)
        & (a_lag >= safe)
        # and the host's own braking behind the lead it squeezes in front of stays bounded
        & (a_idm >= safe)
    )
    # a lane change whose space closes before the host's reference point is over the line
    # is abandoned: back to seeking (the lag sped up, or the host had to stop behind its lead
    # and a faster vehicle comes alongside)
    abort = (mode == _CHANGING) & (yh >= road.merge_edge) & (
        (lead_space < hm.min_space * f) | (lag_space < hm.min_space * f))
    acc_seek = np.minimum(np.minimum(a_free, a_end), a_aim)
    # issue 24, free auxiliary-lane driving (HostModel.sync_distance; 0 = off): beyond
    # sync_distance of the ramp end the seeking host drives aux_speed_gain above its chosen lead
    # (capped by its desired speed: a_free), handing over to the synchronising acceleration
    # above linearly over kernels.SYNC_BLEND metres
    if hm.sync_distance > 0.0:
        wf = np.where(dropping, 0.0, aux_free_weight(d_end, hm.sync_distance))
        # issue 24 (HostModel.aux_gain_spread; 0 = off): the gain spread by the host's
        # desired-speed draw (DriverPreset.aux_gain_slope, aux_desired_middle)
        gain = hm.aux_speed_gain
        slope = params.preset.aux_gain_slope()
        if slope != 0.0:
            gain = gain + slope * (d.host_desired - params.preset.aux_desired_middle())
        # issue 24 (HostModel.pass_gain_cut; 0 = off): eases off while the target behind it
        # has decided to pass
        if hm.pass_gain_cut > 0.0:
            gain = np.where(has_lag & (lag == TARGET) & is_pass, gain - hm.pass_gain_cut, gain)
        # issue 24 (HostModel.aux_speed_floor; 0 = off): not below a share of its desired speed
        if hm.aux_speed_floor > 0.0:
            dv_aim = np.maximum(v_ld + gain, hm.aux_speed_floor * d.host_desired) - vh
        else:
            dv_aim = v_ld + gain - vh
        a_rel = _clip(dv_aim, -K.SEEK_DECEL, np.maximum(ha, K.SEEK_ACCEL))
        acc_seek = (1.0 - wf) * acc_seek + wf * np.minimum(a_free, a_rel)
    acc_h = np.where(seeking, acc_seek, np.where(mode == _APPROACH, np.minimum(a_free, a_end), a_idm))
    return acc_h, accept, abort, forced, lag, has_lag


def lane_change(sim: SimState, params: SimParams, accept: NDArray[np.bool_], abort: NDArray[np.bool_],
                forced: NDArray[np.bool_]) -> tuple[NDArray[Any], ...]:
    """Phase 4, the model-driven host's lateral motion: ``(lc_t0, lc_y0, lc_dur, mode, vy)``
    ``(B,)``: nudge while seeking, quintic lane change once accepted, the phase transitions."""
    sc, ds, road, d = sim.scene, sim.drivers, params.road, params.drivers
    hm = params.preset.host
    dt = params.time.dt
    t_sec = sc.t * dt
    mode = ds.host_mode
    xh, vh, yh = sc.x[:, HOST], sc.v[:, HOST], sc.y[:, HOST]
    d_end = road.ramp_end - xh
    # a host placed in the merge lane by a policy or a log has no lane change on record: start
    # one from where it is, so its model can take over smoothly
    start = accept | ((mode == _CHANGING) & np.isnan(ds.lc_t0))
    lc_t0 = np.where(start, t_sec, ds.lc_t0)
    lc_y0 = np.where(start, yh, ds.lc_y0)
    # forced: shorter; never much longer than the time left to the ramp end; within 2-10 s
    dur = _clip(np.minimum(d.lc_dur * np.where(forced, K.FORCED_LC_FACTOR, 1.0),
                           K.LC_END_FACTOR * np.maximum(d_end, 0.0) / np.maximum(vh, K.MIN_SPEED)),
                K.LC_DUR_MIN, K.LC_DUR_MAX)
    lc_dur = np.where(start, dur, ds.lc_dur)
    new_mode = np.where(accept, _CHANGING, np.where(abort, _SEEK, mode))
    y_goal = params.merge_center
    tau_next = (t_sec + dt - lc_t0) / lc_dur
    vy_lc = (lc_y0 + (y_goal - lc_y0) * lane_change_profile(tau_next) - yh) / dt
    vy_nudge = _clip((params.ramp_center - d.nudge - yh) / dt, -hm.nudge_speed, hm.nudge_speed)
    changing = new_mode == _CHANGING
    vy_h = np.where(changing, vy_lc, np.where(new_mode == _SEEK, vy_nudge, 0.0))
    new_mode = np.where(changing & (tau_next >= 1.0), _MERGED, new_mode)
    new_mode = np.where((new_mode == _APPROACH) & (xh >= road.gore), _SEEK, new_mode)
    # a merged host settles on the merge lane's centre
    vy_h = np.where(mode == _MERGED, _clip((y_goal - yh) / dt, -K.KEEP_VY, K.KEEP_VY), vy_h)
    return lc_t0, lc_y0, lc_dur, new_mode, vy_h


def cooperation(sim: SimState, params: SimParams, lag: NDArray[np.int64], has_lag: NDArray[np.bool_],
                acc: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Phase 5, the other drivers' commands: ``(acc, vy)`` ``(B, V)`` with the cooperative lag's
    braking in ``acc`` (a copy; host and target columns as given) and the lane keeping's lateral
    speeds (host and target columns: lane keeping too, the caller sets the host's)."""
    sc, d = sim.scene, params.drivers
    dt = params.time.dt
    x, v, y = sc.x, sc.v, sc.y
    ar = params.rows[:, 0]
    xh, vh, lh = x[:, HOST], v[:, HOST], sc.length[:, HOST]
    seeking = sim.drivers.host_mode == _SEEK
    lg = np.where(has_lag, lag, 0)
    lag_gap = np.where(has_lag, xh - lh - x[ar, lag], np.inf)
    v_lag = np.where(has_lag, v[ar, lag], 0.0)
    acc = acc.copy()
    # other merge-lane vehicles are mildly cooperative: the host's lag (not the target) lets a
    # seeking host in by following its rear, braking at most ``COOP_DECEL``
    coop = seeking & has_lag & (lag != TARGET) & (lag_gap > 0.0)
    if coop.any():
        a_c = idm_accel(v_lag, lag_gap, v_lag - vh, d.v0[ar, lg], d.T[ar, lg], d.a[ar, lg],
                        d.b[ar, lg], d.s0[ar, lg], d.delta)
        cur = acc[ar, lg]
        acc[ar, lg] = np.where(coop, np.minimum(cur, np.maximum(a_c, -COOP_DECEL)), cur)
    # lane keeping for main-lane vehicles: steer back to the lane centre
    vy = np.zeros_like(acc)
    vy[:, 1:] = _clip((params.home_center[:, 1:] - y[:, 1:]) / dt, -K.KEEP_VY, K.KEEP_VY)
    return acc, vy


def driver_actions(
    sim: SimState, params: SimParams, eps: NDArray[np.float64], host_external: bool = False
) -> tuple[NDArray[np.float64], DriverState]:
    """Actions of every driver model and the updated driver state (phases 0-5).

    Args:
        sim: current state. params: episode constants.
        eps: ``(B, N_NOISE)`` standard-normal innovations for this step.
        host_external: every host is driven from outside (policy or log): skip the host model
            (its actions are returned as zeros and its phase left for the caller to set).

    Returns:
        ``(actions (B, V, 2), drivers)``: (acceleration [m/s^2], lateral speed [m/s]) per
        vehicle, and the driver state after this step's decisions.
    """
    sc, ds, d = sim.scene, sim.drivers, params.drivers
    B, V = sc.x.shape
    v = sc.v
    mode = ds.host_mode
    # ---- car following (IDM) behind the leader in each vehicle's lane
    vlx_all, vlv_all = virtual_leaders(sim, params)
    gap, v_lead = leaders(sim, params, vlx_all, vlv_all)
    dv = v - v_lead
    acc = idm_accel(v, gap, dv, d.v0, d.T, d.a, d.b, d.s0, d.delta)
    # ---- interactive target
    dec, n_changes, noise, acc_t, since = target_decision(sim, params, eps, acc, gap, dv)
    # ---- merging host
    nb = merge_lane_neighbours(sim, params)
    pass_steps = np.where(dec == _PASS, ds.pass_steps + 1, 0)
    if host_external:
        # a policy or a log drives the host: only what the other drivers react to is needed
        lag, has_lag = nb[2], nb[6] < np.inf
        acc_h = vy_h = np.zeros(B)
        lc_t0, lc_y0, lc_dur, new_mode, forced = ds.lc_t0, ds.lc_y0, ds.lc_dur, mode, ds.forced
    else:
        acc_h, accept, abort, forced, lag, has_lag = gap_acceptance(sim, params, nb, dec, since, pass_steps)
        lc_t0, lc_y0, lc_dur, new_mode, vy_h = lane_change(sim, params, accept, abort, forced)
    acc, vy = cooperation(sim, params, lag, has_lag, acc)
    acc[:, TARGET] = acc_t
    acc[:, HOST] = acc_h
    out = np.empty((B, V, 2))
    out[..., 0] = acc
    out[:, 1:, 1] = vy[:, 1:]
    out[:, HOST, 1] = vy_h
    drivers = DriverState(
        host_mode=new_mode.astype(np.int8), lc_t0=lc_t0, lc_y0=lc_y0, lc_dur=lc_dur,
        forced=forced, decision=dec, n_changes=n_changes, noise=noise,
        pass_steps=pass_steps, standoff_steps=ds.standoff_steps,
        interaction_step=ds.interaction_step, merge_step=ds.merge_step,
    )
    return out, drivers


def integrate(sim: SimState, actions: NDArray[np.float64], params: SimParams, override: Override | None,
              rng: np.random.Generator | None) -> SceneState:
    """Phase 6, overrides and dynamics: the actions (overriding ones where given) through
    :func:`merge_env.sim.dynamics.step`, then imposed kinematics and presence."""
    if override is not None and override.act_mask is not None:
        actions = np.where(override.act_mask[..., None], override.actions, actions)
    scene = step(sim.scene, actions, params.dyn, rng)
    if override is not None and override.kin_mask is not None:
        km, kin = override.kin_mask, override.kin
        pres = scene.present if override.present is None else override.present
        scene = scene.with_(
            x=np.where(km, kin[..., 0], scene.x), y=np.where(km, kin[..., 1], scene.y),
            v=np.where(km, kin[..., 2], scene.v), a=np.where(km, kin[..., 3], scene.a),
            vy=np.where(km, kin[..., 4], scene.vy), present=pres,
        )
    elif override is not None and override.present is not None:
        scene = scene.with_(present=override.present)
    return scene


def bookkeeping(sim: SimState, scene: SceneState, drivers: DriverState, params: SimParams,
                host_ext: NDArray[np.bool_] | None) -> DriverState:
    """Phase 7, bookkeeping on the new ``scene``: the host's phase from its position where a
    policy or a log drives it (``host_ext``), the merge and interaction steps, the side-by-side
    count (of the state before the step, ``sim``)."""
    road = params.road
    if host_ext is not None and host_ext.any():
        geo = geometric_host_mode(scene, road, drivers.host_mode)
        drivers = replace(drivers, host_mode=np.where(host_ext, geo, drivers.host_mode).astype(np.int8))
    sc = sim.scene
    xh, lh, xt, lt = sc.x[:, HOST], sc.length[:, HOST], sc.x[:, TARGET], sc.length[:, TARGET]
    # standoff bookkeeping: host seeking while its body overlaps the target's longitudinally
    side = (sim.drivers.host_mode == _SEEK) & (xh > xt - lt) & (xh - lh < xt)
    in_merge = scene.y[:, HOST] < road.merge_edge
    merge_step = np.where((drivers.merge_step < 0) & in_merge, scene.t, drivers.merge_step)
    tg = (scene.x[:, HOST] - scene.length[:, HOST] - scene.x[:, TARGET]) / np.maximum(scene.v[:, TARGET],
                                                                                     K.MIN_SPEED)
    inter = (scene.x[:, HOST] >= road.gore) & (np.abs(tg) < params.preset.target.interact_gap)
    inter_step = np.where((drivers.interaction_step < 0) & inter, scene.t, drivers.interaction_step)
    return replace(drivers, merge_step=merge_step, interaction_step=inter_step,
                   standoff_steps=sim.drivers.standoff_steps + side)


def sim_step(sim: SimState, params: SimParams, eps: NDArray[np.float64], override: Override | None = None,
             rng: np.random.Generator | None = None) -> SimState:
    """The numpy reference of :func:`merge_env.sim.simulator.sim_step` (same arguments): the
    phases in the kernel's order."""
    ext = False
    if override is not None:
        for m in (override.act_mask, override.kin_mask):
            ext = ext or (m is not None and bool(m[:, HOST].all()))
    actions, drivers = driver_actions(sim, params, eps, host_external=ext)
    scene = integrate(sim, actions, params, override, rng)
    host_ext = None
    if override is not None and override.act_mask is not None:
        host_ext = override.act_mask[:, HOST]
    if override is not None and override.kin_mask is not None:
        km = override.kin_mask[:, HOST]
        host_ext = km if host_ext is None else (host_ext | km)
    return SimState(scene, bookkeeping(sim, scene, drivers, params, host_ext))


# ----------------------------------------------------------------------------- env outputs
class ConstRoad:
    """The road geometry the output kernels read from the packed constants ``c``
    (:data:`merge_env.sim.kernels.CONSTANTS`), with :class:`merge_env.road.RoadGeometry`'s
    numpy methods (ramp width, right edge, body on the road)."""

    def __init__(self, c: NDArray[np.float64]) -> None:
        self.lane_width, self.gore, self.ramp_end = c[K.KC.w], c[K.KC.gore], c[K.KC.ramp_end]
        self.taper_end, self.merge_edge, self.left_edge = c[K.KC.taper_end], c[K.KC.merge_edge], c[K.KC.left_edge]

    def ramp_width(self, x: Any) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=np.float64)
        taper = max(self.taper_end - self.ramp_end, 1e-9)
        return self.lane_width * np.clip((self.taper_end - x) / taper, 0.0, 1.0)

    def body_on_road(self, x: Any, y: Any, length: Any, width: Any) -> NDArray[np.bool_]:
        half = np.asarray(width, dtype=np.float64) / 2.0
        right = np.maximum(self.merge_edge + self.ramp_width(x), self.merge_edge)
        return ((y - half) >= self.left_edge - 1e-9) & ((y + half) <= right + 1e-9)


_REL = np.array([1.0, 1.0, 1.0, 0.0])  # which kinematic channels are made ego-relative
N_NEIGHBOURS = 4


def observe_kernel(x, y, v, a, vy, present, ego, other, frac, low, high, c):
    """Numpy oracle of :func:`merge_env.sim.kernels.observe_kernel` (``(B, 35)`` float32)."""
    road = ConstRoad(c)
    pres = present
    B, V = x.shape
    kin = np.stack([x, y, v, a], axis=-1)  # (B, V, 4)
    ego_k = kin[:, ego]
    rel = kin - ego_k[:, None, :] * _REL  # dx, dy, dv relative; a absolute
    blocks = rel[:, [other, FRONT]] * pres[:, [other, FRONT], None]
    blocks = np.concatenate([blocks, pres[:, [other, FRONT], None]], axis=-1).reshape(B, 10)
    nb = np.zeros((B, N_NEIGHBOURS, 4))
    if V > 3:
        n = min(N_NEIGHBOURS, V - 3)
        key = np.where(pres[:, 3:], np.abs(rel[:, 3:, 0]), np.inf)
        idx = np.argsort(key, axis=1, kind="stable")[:, :n]
        p = np.take_along_axis(pres[:, 3:], idx, axis=1)[..., None]
        nb[:, :n, :3] = np.take_along_axis(rel[:, 3:, :3], idx[..., None], axis=1) * p
        nb[:, :n, 3:] = p
    xe, ye = ego_k[:, 0], ego_k[:, 1]
    tail = np.stack([xe - road.gore, road.ramp_width(xe), ye < road.merge_edge, frac], axis=-1)
    head = np.stack([xe - road.ramp_end, ye - road.merge_edge, ego_k[:, 2], ego_k[:, 3], vy[:, ego]], axis=-1)
    out = np.concatenate([head, blocks, nb.reshape(B, 4 * N_NEIGHBOURS), tail], axis=1)
    return np.minimum(np.maximum(out, low), high).astype(np.float32)


def collision_matrix(state: SceneState) -> NDArray[np.bool_]:
    """Numpy oracle of :func:`merge_env.sim.dynamics.collision_matrix` (``(B, V, V)``)."""
    x, y, ln, hw = state.x, state.y, state.length, 0.5 * state.width
    ov_x = (x[:, :, None] > (x - ln)[:, None, :]) & ((x - ln)[:, :, None] < x[:, None, :])
    ov_y = np.abs(y[:, :, None] - y[:, None, :]) < (hw[:, :, None] + hw[:, None, :])
    m = ov_x & ov_y & state.present[:, :, None] & state.present[:, None, :]
    v = state.n_vehicles
    m[:, np.arange(v), np.arange(v)] = False
    return m


def collisions_of(state: SceneState, slots: tuple[int, ...]) -> NDArray[np.bool_]:
    """Numpy oracle of :func:`merge_env.sim.dynamics.collisions_of`."""
    return collision_matrix(state)[:, list(slots)].any(axis=2)


def off_road(state: SceneState, road: ConstRoad) -> NDArray[np.bool_]:
    """Numpy oracle of :func:`merge_env.sim.dynamics.off_road`."""
    return state.present & ~road.body_on_road(state.x, state.y, state.length, state.width)


def ramp_end_reached(state: SceneState, road: ConstRoad) -> NDArray[np.bool_]:
    """Numpy oracle of :func:`merge_env.sim.dynamics.ramp_end_reached`."""
    return state.present & (state.y >= road.merge_edge) & (road.ramp_width(state.x) < state.width)


def _scene(x, y, v, length, width, present, a=0.0, vy=0.0) -> SceneState:
    return SceneState.create(x=x, y=y, v=v, length=length, width=width, a=a, vy=vy, present=present)


def events_kernel(x, y, v, length, width, present, c):
    """Numpy oracle of :func:`merge_env.sim.kernels.events_kernel`."""
    sc, road = _scene(x, y, v, length, width, present), ConstRoad(c)
    cm = collisions_of(sc, (HOST, TARGET))
    return (cm[:, 0], cm[:, 1], off_road(sc, road)[:, HOST], ramp_end_reached(sc, road)[:, HOST],
            host_target_ttc(sc))


def roll_events_kernel(x, y, length, width, present, c):
    """Numpy oracle of :func:`merge_env.sim.kernels.roll_events_kernel`."""
    sc, road = _scene(x, y, np.zeros_like(x), length, width, present), ConstRoad(c)
    return (collision_matrix(sc).any(axis=(1, 2)),
            (off_road(sc, road) | ramp_end_reached(sc, road))[:, HOST])


def vector_outputs_kernel(px, kin, length, width, present, t, merge_step, max_steps, c, rw):
    """Numpy oracle of :func:`merge_env.sim.kernels.vector_outputs_kernel`."""
    x, y, v, a, vy = kin
    col_h, col_t, offr, rend, ttc = events_kernel(x, y, v, length, width, present, c)
    merged = (merge_step >= 0) & (t >= merge_step + c[K.KC.horizon])
    event = event_codes(col_h | col_t, offr, rend, merged)
    dx = np.ascontiguousarray(x[:, HOST] - px[:, HOST])
    terminated = event > 0
    truncated = ~terminated & (t >= max_steps)
    unmerged_end = (terminated | truncated) & (merge_step < 0)
    terms, _ = reward_rows(dx, np.ascontiguousarray(a[:, HOST]), np.ascontiguousarray(vy[:, HOST]),
                           merge_step == t, ttc, col_h, offr | rend, unmerged_end, is_host=True, w=rw)
    reward = sum(terms)  # the numpy path's sum of the named terms, from 0
    return terms, reward, event, terminated, truncated
