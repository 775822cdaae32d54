"""Pure, vectorised vehicle dynamics and event detection.

Longitudinal motion is a double integrator whose acceleration is limited in value
(``a_min..a_max``) and rate (jerk ``jerk_max``); the speed never goes negative (a vehicle that would
reverse stops exactly). Lateral motion integrates a commanded lateral speed, limited in value
(``vy_max``) and rate (``ay_max``); drivers produce it from a smooth (quintic, minimum-jerk)
lane-change profile.

Per step of ``dt`` with the applied acceleration ``a'`` (the command after the limits)::

    x' = x + v dt + a' dt^2 / 2,   v' = v + a' dt,   y' = y + vy' dt

so a vehicle fed its own logged actions (``a'`` = the logged acceleration of the next frame,
``vy'`` = its logged lateral displacement / dt) reproduces its logged positions to rounding error.

Collisions are axis-aligned box overlaps of the bodies ``[x - length, x] x [y - w/2, y + w/2]``
(the road is straight in the road frame and heading angles in a merge are a few degrees).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from merge_env.road import RoadGeometry
from merge_env.sim.kernels import overlap_matrix, pair_ttc_rows, road_flag_rows
from merge_env.sim.state import HOST, TARGET, SceneState

__all__ = [
    "DynamicsParams",
    "collision_matrix",
    "collisions",
    "collisions_of",
    "host_end_reasons",
    "host_events",
    "host_target_ttc",
    "off_road",
    "ramp_end_reached",
    "road_events",
    "step",
]


@dataclass(frozen=True)
class DynamicsParams:
    """Physical limits of the vehicles (the same for every vehicle).

    Attributes:
        dt: time step [s].
        a_min: strongest braking [m/s^2] (negative; -8 is about a dry-road emergency stop).
        a_max: strongest acceleration [m/s^2].
        jerk_max: largest rate of change of acceleration [m/s^3] (both signs).
        vy_max: largest lateral speed [m/s].
        ay_max: largest rate of change of lateral speed [m/s^2].
        accel_noise: standard deviation of additive actuation noise on the acceleration of
            model-driven vehicles [m/s^2] (0 = deterministic dynamics, no draws).
    """

    dt: float = 0.1
    a_min: float = -8.0
    a_max: float = 4.0
    jerk_max: float = 15.0
    vy_max: float = 2.5
    ay_max: float = 4.0
    accel_noise: float = 0.0

    def __post_init__(self) -> None:
        for name in ("dt", "a_max", "jerk_max", "vy_max", "ay_max"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"DynamicsParams.{name}: must be a finite positive number, got {val!r}")
        if not (isinstance(self.a_min, (int, float)) and math.isfinite(self.a_min) and self.a_min < 0):
            raise ValueError(f"DynamicsParams.a_min: must be a finite negative number, got {self.a_min!r}")
        if not (math.isfinite(self.accel_noise) and self.accel_noise >= 0):
            raise ValueError(f"DynamicsParams.accel_noise: must be >= 0, got {self.accel_noise!r}")


def step(
    state: SceneState,
    actions: NDArray[np.float64],
    params: DynamicsParams,
    rng: np.random.Generator | None = None,
) -> SceneState:
    """Advance every scenario by one step ``dt``.

    Args:
        state: current scene, ``(B, V)`` arrays.
        actions: ``(B, V, 2)`` commanded ``(longitudinal acceleration [m/s^2], lateral speed
            [m/s])``; limited by ``params`` (acceleration and jerk, lateral speed and its rate).
            Absent vehicles are not moved.
        params: physical limits.
        rng: random generator, used only when ``params.accel_noise > 0``.

    Returns:
        The next state (new read-only arrays; ``t`` incremented).

    Raises:
        ValueError: if ``actions`` has the wrong shape or a non-finite entry, or noise is
            requested without a generator.
    """
    actions = np.asarray(actions, dtype=np.float64)
    if actions.shape != (*state.x.shape, 2):
        raise ValueError(f"step.actions: expected shape {(*state.x.shape, 2)}, got {actions.shape}")
    if not np.isfinite(actions).all():
        raise ValueError("step.actions: non-finite (NaN or inf) action")
    dt = params.dt
    acc = actions[..., 0]
    if params.accel_noise > 0:
        if rng is None:
            raise ValueError("step.rng: a Generator is required when accel_noise > 0")
        acc = acc + params.accel_noise * rng.standard_normal(acc.shape)
    dj = params.jerk_max * dt
    a_new = np.minimum(np.maximum(acc, state.a - dj), state.a + dj)
    a_new = np.minimum(np.maximum(a_new, params.a_min), params.a_max)
    dvy = params.ay_max * dt
    vy_new = np.minimum(np.maximum(actions[..., 1], state.vy - dvy), state.vy + dvy)
    vy_new = np.minimum(np.maximum(vy_new, -params.vy_max), params.vy_max)
    v = state.v
    v_new = v + a_new * dt
    x_new = state.x + v * dt + 0.5 * a_new * dt * dt
    stop = v_new < 0.0
    if stop.any():
        # decelerating through zero: stop exactly where v reaches 0 (x advances v^2 / (2|a|))
        x_stop = state.x + v * v / np.maximum(-2.0 * a_new, 1e-12)
        x_new = np.where(stop, x_stop, x_new)
        v_new = np.where(stop, 0.0, v_new)
    y_new = state.y + vy_new * dt
    pres = state.present
    if not pres.all():
        x_new = np.where(pres, x_new, state.x)
        y_new = np.where(pres, y_new, state.y)
        v_new = np.where(pres, v_new, state.v)
        a_new = np.where(pres, a_new, 0.0)
        vy_new = np.where(pres, vy_new, 0.0)
    for arr in (x_new, y_new, v_new, a_new, vy_new):
        arr.setflags(write=False)
    t_new = state.t + 1
    t_new.setflags(write=False)
    return SceneState(
        t=t_new, x=x_new, y=y_new, v=v_new, a=a_new, vy=vy_new,
        length=state.length, width=state.width, present=pres,
    )


def collision_matrix(state: SceneState) -> NDArray[np.bool_]:
    """``(B, V, V)`` symmetric bool: bodies ``i`` and ``j`` overlap (diagonal False;
    :func:`merge_env.sim.kernels.bodies_overlap`, the kernels' test).

    Touching edges do not count. Absent vehicles never collide.
    """
    return overlap_matrix(state.x, state.y, state.length, state.width, state.present)


def collisions_of(state: SceneState, slots: tuple[int, ...] | list[int]) -> NDArray[np.bool_]:
    """``(B, len(slots))`` bool: vehicle ``slots[k]`` overlaps any other present vehicle
    (the rows ``slots`` of :func:`collision_matrix`)."""
    return collision_matrix(state)[:, list(slots)].any(axis=2)


def collisions(state: SceneState) -> NDArray[np.bool_]:
    """``(B, V)`` bool: vehicle is in collision with any other."""
    return collision_matrix(state).any(axis=2)


def _road_flags(state: SceneState, road: RoadGeometry) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """``(off_road, ramp_end)`` ``(B, V)`` of :func:`merge_env.sim.kernels.road_flag_rows`."""
    return road_flag_rows(state.x, state.y, state.width, state.present, float(road.lane_width),
                          float(road.ramp_end), float(road.taper_end), float(road.merge_edge),
                          float(road.left_edge))


def road_events(state: SceneState, road: RoadGeometry) -> NDArray[np.bool_]:
    """``(B, V)`` bool: :func:`off_road` or :func:`ramp_end_reached`, from one pass of the kernel."""
    off, rend = _road_flags(state, road)
    return off | rend


def off_road(state: SceneState, road: RoadGeometry) -> NDArray[np.bool_]:
    """``(B, V)`` bool: a present vehicle's body is laterally outside the road at its front
    (:func:`merge_env.sim.kernels.road_flags`, the kernels' test; the taper narrows the ramp
    lane, as :meth:`merge_env.road.RoadGeometry.body_on_road`)."""
    return _road_flags(state, road)[0]


def ramp_end_reached(state: SceneState, road: RoadGeometry) -> NDArray[np.bool_]:
    """``(B, V)`` bool: the reference point is still in the ramp lane where the tapered ramp
    has become narrower than the vehicle (it ran out of acceleration lane without merging;
    :func:`merge_env.sim.kernels.road_flags`)."""
    return _road_flags(state, road)[1]


def host_events(state: SceneState, road: RoadGeometry) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    """``(collided (B, 2), off_road (B,), ramp_end (B,))``: the host / target body overlaps
    another present vehicle; the host is off the road; the host ran out of ramp."""
    off, rend = _road_flags(state, road)  # both flags from one kernel pass
    return collisions_of(state, (HOST, TARGET)), off[:, HOST], rend[:, HOST]


def host_end_reasons(state: SceneState, road: RoadGeometry) -> list[str | None]:
    """Per scenario, what ends a host-driven episode now: ``"collision"`` (host or target
    overlaps another present vehicle), ``"ramp_end"`` (the host is off the road or ran out of
    ramp) or ``None``."""
    cm, offr, rend = host_events(state, road)
    col = cm.any(axis=1)
    bad = offr | rend
    return ["collision" if c else ("ramp_end" if b else None) for c, b in zip(col.tolist(), bad.tolist())]


def host_target_ttc(state: SceneState) -> NDArray[np.float64]:
    """``(B,)`` host-target time to collision [s] (:func:`merge_env.sim.kernels.pair_ttc`)."""
    return ttc_of(state.x, state.y, state.v, state.length, state.width)


def ttc_of(x: NDArray[np.float64], y: NDArray[np.float64], v: NDArray[np.float64],
           length: NDArray[np.float64], width: NDArray[np.float64]) -> NDArray[np.float64]:
    """Host-target time to collision [s] of ``(..., V)`` positions, speeds and body sizes
    (broadcast against each other; slots :data:`~merge_env.sim.state.HOST` and
    :data:`~merge_env.sim.state.TARGET`), shape ``(...)``."""
    cols = np.broadcast_arrays(*(np.asarray(z, np.float64)[..., [HOST, TARGET]] for z in (x, y, v, length, width)))
    shape = cols[0].shape[:-1]
    flat = [np.ascontiguousarray(c[..., k].reshape(-1)) for k in (0, 1) for c in cols]
    # argument order of pair_ttc: host (x, y, v, length, width), then target
    return pair_ttc_rows(*flat).reshape(shape)
