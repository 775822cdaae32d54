"""Plan-level safety inputs of a decision: the kinematic clearances and the ramp margin of each
candidate host plan (the one decision core every caller uses: the closed loop, the envs'
``what_if``, the RL plan-choice env; :func:`merge_env.prediction.whatif.what_if` returns them with
the predicted probabilities, and :meth:`eval.planners.WhatIfAnswer.from_result` hands them to
planners).

* :func:`front_clearance`: the gap to the target's front vehicle (at constant speed);
* :func:`target_clearance`: the host-target bumper gap along every target prototype;
* :func:`traffic_clearance`: the gap to the other merge-lane vehicles (at constant speed),
  :func:`merge_lane_others` picks them from a scene;
* :func:`ramp_margin`: the room left before the ramp runs out;
* :func:`plan_clearances`: all four at once (:class:`PlanClearances`);
  :func:`plan_clearances_scenes` for ``N`` scenes in one vectorised pass.

All are pure functions of the current scene and the plans; nothing from the future is read.
Each function also takes leading batch axes ``(..., K, T, 2)`` of plans with the matching
leading axes of the scene inputs (``(N, K, T, 2)`` plans, ``(N, 3, H1, 4)`` histories, ...),
element by element the same values as one call per scene.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from merge_env.config import Role
from merge_env.road import RoadGeometry, merge_lane_others

__all__ = [
    "PlanClearances",
    "front_clearance",
    "merge_lane_others",
    "merge_lane_overlap",
    "plan_clearances",
    "plan_clearances_scenes",
    "ramp_margin",
    "target_clearance",
    "traffic_clearance",
]


@dataclass(frozen=True, eq=False)
class PlanClearances:
    """The safety inputs of ``K`` candidate plans (the attributes of the same names of
    :class:`eval.planners.WhatIfAnswer`).

    Attributes:
        front_clearance: ``(K,)`` [m], :func:`front_clearance`.
        target_clearance: ``(K, M)`` [m], :func:`target_clearance`.
        traffic_clearance: ``(K,)`` [m], :func:`traffic_clearance`; ``None`` when the other
            merge-lane vehicles were not given.
        ramp_margin: ``(K,)`` [m], :func:`ramp_margin`.
    """

    front_clearance: NDArray[np.float64]
    target_clearance: NDArray[np.float64]
    traffic_clearance: NDArray[np.float64] | None
    ramp_margin: NDArray[np.float64]

    def as_dict(self) -> dict[str, NDArray[np.float64] | None]:
        """The four arrays by name (keyword arguments of :class:`eval.planners.WhatIfAnswer`)."""
        return {"front_clearance": self.front_clearance, "target_clearance": self.target_clearance,
                "traffic_clearance": self.traffic_clearance, "ramp_margin": self.ramp_margin}


def plan_clearances(
    plans: ArrayLike,
    history: ArrayLike,
    dims: ArrayLike,
    prototypes_x: ArrayLike,
    road: RoadGeometry,
    dt: float,
    others: ArrayLike | None = None,
) -> PlanClearances:
    """All safety inputs of ``K`` plans.

    Args:
        plans: ``(K, T, 2)`` host front ``(x, y)`` at steps ``1..T`` [m].
        history: ``(3, H1, 4)`` host/target/front states, current frame last.
        dims: ``(3, 2)`` body ``(length, width)`` [m].
        prototypes_x: ``(K, M, T)`` target front ``x`` of each prototype under each plan [m].
        road: geometry. dt: step [s].
        others: ``(V', 3)`` the other merge-lane vehicles (:func:`merge_lane_others`), or
            ``None`` (the traffic clearance is then unknown).
    """
    h = np.asarray(history, dtype=np.float64)
    d = np.asarray(dims, dtype=np.float64)
    host_x = float(h[Role.HOST, -1, 0])
    return PlanClearances(
        front_clearance=front_clearance(plans, h, d, road, dt),
        target_clearance=target_clearance(plans, prototypes_x, d, road),
        traffic_clearance=None if others is None else traffic_clearance(plans, others, d[Role.HOST], road, dt,
                                                                        host_x=host_x),
        ramp_margin=ramp_margin(plans, host_x, float(d[Role.HOST, 1]), road, dt),
    )


_NO_VEHICLE = (np.inf, 0.0, 0.0)
"""``(x, v, length)`` padding a scene's other merge-lane vehicles in :func:`plan_clearances_scenes`:
a vehicle infinitely far ahead, whose gap to the host is ``inf`` (it changes no minimum)."""


def plan_clearances_scenes(
    plans: ArrayLike,
    histories: ArrayLike,
    dims: ArrayLike,
    prototypes_x: ArrayLike,
    road: RoadGeometry,
    dt: float,
    others: Sequence[ArrayLike | None],
) -> list[PlanClearances]:
    """:func:`plan_clearances` of ``N`` scenes in one vectorised pass: entry ``i`` equals
    ``plan_clearances(plans[i], histories[i], dims[i], prototypes_x[i], road, dt, others[i])``
    (the same values; the batched what-if, :func:`merge_env.prediction.whatif.what_if_scenes`).

    Args:
        plans: ``(N, K, T, 2)``; histories: ``(N, 3, H1, 4)``; dims: ``(N, 3, 2)``;
        prototypes_x: ``(N, K, M, T)`` [m]; others: per scene ``(V_i, 3)`` or ``None``
        (padded to the largest ``V_i`` with vehicles that change no gap).
    """
    p = np.asarray(plans, dtype=np.float64)
    h = np.asarray(histories, dtype=np.float64)
    d = np.asarray(dims, dtype=np.float64)
    n = p.shape[0]
    if p.ndim != 4 or h.shape[:2] != (n, 3) or d.shape != (n, 3, 2) or len(others) != n:
        raise ValueError(f"plan_clearances_scenes: plans {p.shape}, histories {h.shape}, dims {d.shape} "
                         f"and {len(others)} others do not fit N scenes")
    host_x = h[:, Role.HOST, -1, 0]
    fc = front_clearance(p, h, d, road, dt)
    tc = target_clearance(p, prototypes_x, d, road)
    rm = ramp_margin(p, host_x, d[:, Role.HOST, 1], road, dt)
    given = [np.asarray(o, dtype=np.float64).reshape(-1, 3) for o in others if o is not None]
    tr: NDArray[np.float64] | None = None
    if given:
        v_max = max(o.shape[0] for o in given)
        pad = np.tile(np.asarray(_NO_VEHICLE), (n, v_max, 1))
        for i, o in enumerate(others):
            if o is not None:
                oi = np.asarray(o, dtype=np.float64).reshape(-1, 3)
                pad[i, : oi.shape[0]] = oi
        tr = traffic_clearance(p, pad, d[:, Role.HOST], road, dt, host_x=host_x)
    return [PlanClearances(front_clearance=fc[i], target_clearance=tc[i],
                           traffic_clearance=None if tr is None or others[i] is None else tr[i],
                           ramp_margin=rm[i]) for i in range(n)]


def front_clearance(
    plans: ArrayLike, history: ArrayLike, dims: ArrayLike, road: RoadGeometry, dt: float
) -> NDArray[np.float64]:
    """Kinematic clearance of each host plan to the target's front vehicle.

    The front vehicle is extrapolated at its current speed (nothing from the future is read).

    Args:
        plans: ``(K, T, 2)`` host front ``(x, y)`` at steps ``1..T`` [m].
        history: ``(3, H1, 4)`` host/target/front states, current frame last.
        dims: ``(3, 2)`` body ``(length, width)`` [m].
        road: geometry (the merge lane).
        dt: step [s].

    Returns:
        ``(K,)`` smallest ``front rear - host front`` [m] over the steps at which the host's body
        overlaps the merge lane; ``inf`` for a plan that never enters it.
    """
    p = np.asarray(plans, dtype=np.float64)
    h = np.asarray(history, dtype=np.float64)
    d = np.asarray(dims, dtype=np.float64)
    if p.ndim < 3 or p.shape[-1] != 2:
        raise ValueError(f"front_clearance: plans must be (K, T, 2), got {p.shape}")
    t = dt * np.arange(1, p.shape[-2] + 1)
    fx0, fv0 = h[..., Role.FRONT, -1, 0, None], np.maximum(h[..., Role.FRONT, -1, 2, None], 0.0)
    rear = fx0 + fv0 * t - d[..., Role.FRONT, 0, None]  # (..., T)
    over = merge_lane_overlap(p, d[..., Role.HOST, :], road)
    gap = np.where(over, rear[..., None, :] - p[..., 0], np.inf)
    return gap.min(axis=-1)


def merge_lane_overlap(plans: ArrayLike, host_dims: ArrayLike, road: RoadGeometry) -> NDArray[np.bool_]:
    """``(K, T)`` whether the host's body overlaps the merge lane at each plan step.

    Args:
        plans: ``(K, T, 2)`` host front ``(x, y)`` [m].
        host_dims: host ``(length, width)`` [m].
        road: geometry (the merge lane).
    """
    p = np.asarray(plans, dtype=np.float64)
    d = np.asarray(host_dims, dtype=np.float64)
    if p.ndim < 3 or p.shape[-1] != 2:
        raise ValueError(f"merge_lane_overlap: plans must be (K, T, 2), got {p.shape}")
    return road.body_overlaps_lane(p[..., 0], p[..., 1], d[..., 0, None, None], d[..., 1, None, None],
                                   road.merge_lane)


def _bumper_gap(host_front: NDArray[np.float64], host_length: float, other_front: NDArray[np.float64],
                other_length: ArrayLike) -> NDArray[np.float64]:
    """Longitudinal bumper gap between two bodies in either order [m] (negative: they overlap)."""
    return np.maximum((host_front - host_length) - other_front, (other_front - other_length) - host_front)


def target_clearance(
    plans: ArrayLike, prototypes_x: ArrayLike, dims: ArrayLike, road: RoadGeometry
) -> NDArray[np.float64]:
    """Smallest bumper gap between host and target along each plan, against each prototype.

    Args:
        plans: ``(K, T, 2)`` host front ``(x, y)`` at steps ``1..T`` [m].
        prototypes_x: ``(K, M, T)`` target front ``x`` of each prototype under each plan [m].
        dims: ``(3, 2)`` body ``(length, width)`` of host, target, front [m].
        road: geometry (the merge lane, which is the target's lane).

    Returns:
        ``(K, M)``: ``min_t max(host rear - target front, target rear - host front)`` [m] over
        the steps at which the host's body overlaps the merge lane (``inf`` if it never does);
        negative when the bodies overlap longitudinally there, i.e. a side-by-side conflict that
        the criticality (time for the target's front to reach the merging point) does not see.
    """
    p = np.asarray(plans, dtype=np.float64)
    px = np.asarray(prototypes_x, dtype=np.float64)
    d = np.asarray(dims, dtype=np.float64)
    if px.ndim != p.ndim or px.shape[-3] != p.shape[-3] or px.shape[-1] != p.shape[-2]:
        raise ValueError(f"target_clearance: prototypes {px.shape} do not match plans {p.shape}")
    over = merge_lane_overlap(p, d[..., Role.HOST, :], road)
    one = (..., None, None, None)  # a scene's body lengths against its (K, M, T)
    gap = _bumper_gap(p[..., :, None, :, 0], d[..., Role.HOST, 0][one], px, d[..., Role.TARGET, 0][one])
    return np.where(over[..., :, None, :], gap, np.inf).min(axis=-1)


def traffic_clearance(
    plans: ArrayLike,
    others: ArrayLike,
    host_dims: ArrayLike,
    road: RoadGeometry,
    dt: float,
    *,
    host_x: float | None = None,
    time_gap: float = 0.5,
) -> NDArray[np.float64]:
    """Smallest time-gap-corrected bumper gap between the host and the other merge-lane vehicles.

    The other vehicles are extrapolated at their current speed (a follower that does not brake
    for the host: the no-reaction case; nothing from the future is read).

    Args:
        plans: ``(K, T, 2)`` host front ``(x, y)`` at steps ``1..T`` [m].
        others: ``(V, 3)`` current ``(x, v, length)`` of the merge-lane vehicles other than the
            target (e.g. its follower and its front) [m, m/s, m]; ``V`` may be 0.
        host_dims: host ``(length, width)`` [m].
        road: geometry (the merge lane).
        dt: step [s].
        host_x: current host front position [m] (the host's speed at step 1; default: that of
            step 2).
        time_gap: time gap [s] kept on top of the bumper gap by the rear vehicle of each pair
            (modelling choice: 0.5 s; a follower queued at standstill behind the host needs only
            the bumper gap, a moving one needs more).

    Returns:
        ``(K,)`` ``min`` over vehicles and over the steps at which the host's body overlaps the
        merge lane of ``bumper gap (either order) - time_gap * v_rear`` [m], ``v_rear`` the speed
        of whichever of the two is behind (``inf`` if the host never overlaps the lane).
    """
    p = np.asarray(plans, dtype=np.float64)
    o = np.asarray(others, dtype=np.float64)
    o = o.reshape(-1, 3) if p.ndim == 3 else o.reshape(*p.shape[:-3], -1, 3)  # (..., V, 3)
    d = np.asarray(host_dims, dtype=np.float64)
    t_n = p.shape[-2]
    if o.shape[-2] == 0:
        return np.full(p.shape[:-2], np.inf)
    t = dt * np.arange(1, t_n + 1)
    vo = np.maximum(o[..., 1:2], 0.0)
    ox = o[..., 0:1] + vo * t  # (..., V, T)
    o_len = o[..., None, :, 2:3]  # (..., 1, V, 1)
    hx = p[..., 0]
    if host_x is None:
        x0 = (2 * hx[..., 0] - hx[..., 1]) if t_n > 1 else np.broadcast_to(hx[..., :1, 0], hx.shape[:-1])
    else:
        x0 = np.broadcast_to(np.asarray(host_x, dtype=np.float64)[..., None], hx.shape[:-1])
    vh = np.maximum(np.diff(np.concatenate([x0[..., None], hx], axis=-1), axis=-1) / dt, 0.0)  # (..., K, T)
    over = merge_lane_overlap(p, d, road)
    h_len = d[..., 0, None, None, None]
    hxv, oxv = hx[..., :, None, :], ox[..., None, :, :]  # (..., K, 1, T), (..., 1, V, T)
    host_ahead = (hxv - h_len) - oxv > (oxv - o_len) - hxv
    gap = _bumper_gap(hxv, h_len, oxv, o_len)  # (..., K, V, T)
    v_rear = np.where(host_ahead, vo[..., None, :, :], vh[..., :, None, :])
    return np.where(over[..., :, None, :], gap - time_gap * v_rear, np.inf).min(axis=(-2, -1))


def ramp_margin(
    plans: ArrayLike, host_x: float, host_width: float, road: RoadGeometry, dt: float, decel: float = 3.0
) -> NDArray[np.float64]:
    """Room left before the ramp runs out along each plan [m].

    Args:
        plans: ``(K, T, 2)`` host front ``(x, y)`` at steps ``1..T`` [m].
        host_x: current host front position [m] (for the speed at step 1).
        host_width: host body width [m].
        road: geometry (``ramp_end``, the taper, the merge lane).
        dt: step [s].
        decel: deceleration of a stop [m/s^2] (default 3 m/s^2, firm but not an emergency).

    Returns:
        ``(K,)``: for a plan along which the host's front centre reaches the merge lane, the
        distance from that point to where the tapered ramp becomes narrower than the host (where
        the simulator ends an episode that has not merged); for a plan that stays on the ramp,
        ``min_t (ramp_end - x_t - v_t^2 / (2 decel))``, the room left before the full-width ramp
        ends after a stop. Negative: the plan runs off the ramp (or cannot stop before its end).
    """
    p = np.asarray(plans, dtype=np.float64)
    x = p[..., 0]
    x_start = np.asarray(host_x, dtype=np.float64)[..., None, None]
    x_prev = np.concatenate([np.broadcast_to(x_start, (*x.shape[:-1], 1)), x[..., :-1]], axis=-1)
    v = np.maximum((x - x_prev) / dt, 0.0)
    in_lane = road.lane_of(x, p[..., 1]) == road.merge_lane
    enters = in_lane.any(axis=-1)
    taper = road.taper_end - road.ramp_end
    x_lim = road.ramp_end + taper * np.maximum(0.0, 1.0 - np.asarray(host_width, dtype=np.float64) / road.lane_width)
    x_in = np.take_along_axis(x, np.argmax(in_lane, axis=-1)[..., None], axis=-1)[..., 0]
    stop = (road.ramp_end - x - v**2 / (2.0 * decel)).min(axis=-1)
    return np.where(enters, x_lim[..., None] - x_in, stop)
