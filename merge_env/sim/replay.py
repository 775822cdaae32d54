"""Replay: a recorded :class:`merge_env.tracks.Case` as a scenario of the simulator.

Every vehicle of a replayed case follows its log (a kinematics override of the step,
:func:`replay_override`) until it hands over to its driver model (:func:`handover_rule`): when
its log would run into a vehicle that deviates from its own log (a policy-driven agent, or a
vehicle already handed over). :func:`replay_scenario` builds the scene, its constants and the
log; :func:`replay_step` is the step of a replayed scene (what
:meth:`merge_env.sim.episodes.EpisodeBatch.step` runs for an episode started with a log, the
engine of the envs' replay mode).

Units: positions [m], speeds [m/s], accelerations [m/s^2], time steps of ``time.dt`` [s].
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from merge_env.config import TimeConfig
from merge_env.road import RoadGeometry
from merge_env.sim.drivers import DriverParams, DriverPreset, idm_accel, sample_driver_params
from merge_env.sim.dynamics import DynamicsParams, collision_matrix
from merge_env.sim.sampling import bind_desired_speed
from merge_env.sim.scenario import Override, SimParams, SimState
from merge_env.sim.state import DriverState, SceneState
from merge_env.sim.step import geometric_host_mode, sim_step
from merge_env.tracks import Case

__all__ = ["ReplayLog", "handover_rule", "replay_override", "replay_scenario", "replay_step"]

DEVIATION = 0.1
"""How far [m] (in ``x`` or ``y``) a vehicle may be off its own log and still count as on it."""


@dataclass(frozen=True, eq=False)
class ReplayLog:
    """A case's log, frame by frame, as kinematics overrides.

    Attributes:
        kin: ``(F, V, 5)`` logged ``(x, y, v, a, vy)`` of every vehicle slot at every frame
            (``vy`` by finite differences of ``y``; zeros where a vehicle is not recorded).
        present: ``(F, V)`` bool, which vehicles are recorded at each frame.
    """

    kin: NDArray[np.float64]
    present: NDArray[np.bool_]

    @property
    def n_frames(self) -> int:
        """``F``, the frames of the log (an episode can take ``F - 1`` steps)."""
        return int(self.kin.shape[0])


def _case_log(case: Case, vy_max: float, where: str) -> tuple[NDArray[np.float64], NDArray[np.bool_],
                                                              NDArray[np.float64]]:
    """``(log (F, V, 5), present (F, V), dims (V, 2) length, width)`` of ``case``.

    Raises:
        ValueError: a vehicle that moves laterally faster than ``vy_max`` [m/s].
    """
    kin4, pres = case.scene_log()
    F, V = pres.shape
    log = np.zeros((F, V, 5))
    log[..., :4] = kin4
    dims = np.zeros((V, 2))
    for i, tr in enumerate(case.vehicles):
        sl = slice(tr.first_frame - case.first_frame, tr.last_frame - case.first_frame + 1)
        vy = np.zeros(tr.n_frames)
        if tr.n_frames > 1:
            vy[1:] = np.diff(tr.y) / case.dt
            vy[0] = vy[1]
        log[sl, i, 4] = vy
        dims[i] = tr.length, tr.width
        if not (np.abs(vy) <= vy_max + 1e-6).all():
            raise ValueError(f"{where}: vehicle {tr.vehicle_id} moves laterally faster "
                             f"than vy_max={vy_max} m/s (inconsistent track)")
    return log, pres, dims


def replay_scenario(
    case: Case, preset: DriverPreset, road: RoadGeometry, time: TimeConfig, dyn: DynamicsParams,
    rng: np.random.Generator, *, where: str = "case",
) -> tuple[SimState, SimParams, ReplayLog]:
    """The scene of ``case`` at its first frame (batch 1, ``V`` = the case's vehicles), its
    constants and its log.

    Absent vehicles are parked far behind the road (``x`` < -10,000 m, never interacting);
    every vehicle's driver model (used once it hands over) is drawn from ``preset`` with
    ``rng``, its desired speed bound to the target's median logged speed; the main lanes have
    no virtual leader (the nearest leader is searched each step, ``leader0`` None).

    Args:
        case: a validated case with the time step ``time.dt``. preset: driver models. road:
        geometry. time: time configuration. dyn: dynamics limits. rng: the generator of the
        driver models and of the target's initial noise state. where: the name errors give.

    Raises:
        ValueError: a vehicle that moves laterally faster than ``dyn.vy_max``.
    """
    log, pres, dims = _case_log(case, dyn.vy_max, where)
    V = pres.shape[1]
    far = -1e4 - 100.0 * np.arange(V)  # parking spots of absent vehicles (never interact)
    x0 = np.where(pres[0], log[0, :, 0], far)
    L = len(road.main_lanes)
    dp = sample_driver_params(preset, rng, 1, V, L)
    vt = float(np.median(case.target.v))
    dp = replace(dp, v0=bind_desired_speed(dp.v0, max(vt, 1.0)),
                 traffic_speed=np.array([vt]), lane_speed=np.full((1, L), vt))
    lanes = np.clip(np.floor(log[np.argmax(pres, axis=0), np.arange(V), 1] / road.lane_width) + 1,
                    road.main_lanes[0], road.merge_lane)
    scene = SceneState.create(x=x0[None], y=log[0, :, 1][None], v=log[0, :, 2][None],
                              length=dims[:, 0][None], width=dims[:, 1][None],
                              a=log[0, :, 3][None], vy=log[0, :, 4][None], present=pres[0][None])
    params = SimParams(
        preset=preset, road=road, dyn=dyn, time=time, drivers=dp,
        vl_x0=np.full((1, L), 1e6), seeds=np.array([-1]),
        home_center=road.lane_center(lanes)[None],
        lane_idx=np.full((1, V), L - 1), leader0=None,
    )
    drv = DriverState.initial(1)
    drv = replace(drv, host_mode=geometric_host_mode(scene, road, drv.host_mode),
                  noise=preset.target.noise_sd * rng.standard_normal(1))
    return SimState(scene, drv), params, ReplayLog(log, pres)


def handover_rule(
    scene: SceneState, logged: NDArray[np.bool_], log_kin: NDArray[np.float64],
    log_present: NDArray[np.bool_], drivers: DriverParams,
) -> NDArray[np.bool_]:
    """``(V,)`` the logged vehicles of a one-scene ``scene`` whose log runs into a deviating
    vehicle at the frame of ``log_kin (V, 5)`` / ``log_present (V,)`` (the log's frame of the
    scene's step).

    A vehicle deviates when it is not ``logged`` (``(V,)``: driven by the log this step), is
    present, and is off its own log by more than :data:`DEVIATION` (or has no log there). A
    logged vehicle hands over when its logged position overlaps a deviating vehicle, or follows
    one (lateral overlap, ahead) closer than the log did and so closely that its IDM driver
    model (``drivers``, batch 1) would brake harder than its comfortable deceleration ``b``.
    """
    x, y, v = scene.x[0], scene.y[0], scene.v[0]
    ln, w, pres = scene.length[0], scene.width[0], scene.present[0]
    d = drivers
    off = ~log_present | (np.abs(x - log_kin[:, 0]) > DEVIATION) | (np.abs(y - log_kin[:, 1]) > DEVIATION)
    dev = ~logged & pres & off
    if not dev.any():
        return np.zeros_like(logged)
    lat = np.abs(y[:, None] - y[None, :]) < 0.5 * (w[:, None] + w[None, :])
    ahead = (x[None, :] > x[:, None]) & lat & dev[None, :]
    np.fill_diagonal(ahead, False)
    gap = np.where(ahead, (x - ln)[None, :] - x[:, None], np.inf)
    gap_log = (log_kin[:, 0] - ln)[None, :] - log_kin[:, 0][:, None]
    gap = np.where(gap < gap_log - DEVIATION, gap, np.inf)
    j = np.argmin(gap, axis=1)
    g = gap[np.arange(len(x)), j]
    a = idm_accel(v, g, np.where(np.isfinite(g), v - v[j], 0.0), d.v0[0], d.T[0], d.a[0],
                  d.b[0], d.s0[0], d.delta)
    cm = collision_matrix(scene)[0] & dev[None, :]
    return logged & pres & (cm.any(axis=1) | (a < -d.b[0]))


def replay_override(
    act: Override, logged: NDArray[np.bool_], log: ReplayLog, k: int, present_now: NDArray[np.bool_],
) -> Override:
    """The override of a one-scene step to log frame ``k``: the actions of ``act``
    (``act_mask (1, V)``, ``actions (1, V, 2)``), the ``logged (V,)`` vehicles placed at their
    logged kinematics where recorded, and presence from the log for logged vehicles, else
    ``present_now (V,)``."""
    lp = log.present[k]
    return Override(act_mask=act.act_mask, actions=act.actions, kin_mask=(logged & lp)[None],
                    kin=log.kin[k][None], present=np.where(logged, lp, present_now)[None])


def replay_step(
    sim: SimState, params: SimParams, eps: NDArray[np.float64], act: Override, *, log: ReplayLog,
    frame: int, released: NDArray[np.bool_], rng: np.random.Generator | None,
) -> SimState:
    """One step of a replayed scene (batch 1) to its log frame ``frame`` (the steps taken so
    far plus one).

    Vehicles neither given actions by ``act`` nor ``released`` follow the log; where that
    would run into a deviating vehicle (:func:`handover_rule`) they are released (``released
    (V,)`` is updated in place: they are driven by their models from now on) and the step is
    taken again without them (with fresh actuation noise from ``rng``, as a new step).

    Args:
        sim, params: the scene (batch 1) and its constants. eps: ``(1, N_NOISE)`` innovations.
        act: the actions of the policy-driven vehicles (``act_mask (1, V)``, ``actions (1, V, 2)``).
        log: the case's log. frame: the log frame the step reaches. released: ``(V,)`` vehicles handed over to their models.
        rng: the actuation noise's generator (:func:`merge_env.sim.step.sim_step`).

    Returns:
        The next state.
    """
    k = frame
    present_now = sim.scene.present[0]
    logged = ~released & ~act.act_mask[0]
    nxt = sim_step(sim, params, eps, replay_override(act, logged, log, k, present_now), rng)
    hit = handover_rule(nxt.scene, logged, log.kin[k], log.present[k], params.drivers)
    if hit.any():
        released |= hit
        logged = logged & ~hit
        nxt = sim_step(sim, params, eps, replay_override(act, logged, log, k, present_now | hit), rng)
    return nxt
