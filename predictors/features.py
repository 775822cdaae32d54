"""Feature maps shared by the predictors, vectorised over samples (and candidates).

All inputs come from a :class:`merge_env.samples.QueryBatch`; shapes use ``N`` queries, ``H1``
history frames, ``T`` future steps, ``C`` candidate target trajectories and ``M`` patterns.
Distances are in m, speeds in m/s, accelerations in m/s^2, times in s.

Gaps are bumper to bumper along ``x`` (reference points are front centres, rears are
``x - length``):

- host gap ``g_h = (x_host - len_host) - x_target`` (> 0: the target is behind the host's rear);
- front gap ``g_f = (x_front - len_front) - x_target`` (> 0: room ahead of the target).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from merge_env.config import Role
from merge_env.samples import QueryBatch

__all__ = [
    "IRL_FEATURES",
    "MDN_STATE_FEATURES",
    "OBSERVATION_FEATURES",
    "front_extrapolation",
    "host_kinematics",
    "host_lane_overlap",
    "joint_future_features",
    "observation_sequences",
    "state_features",
    "trajectory_features",
]

_H, _T, _F = int(Role.HOST), int(Role.TARGET), int(Role.FRONT)

OBSERVATION_FEATURES: tuple[str, ...] = (
    "host_gap", "front_gap", "v_host", "v_target", "v_front", "host_lateral",
)  # fmt: skip
"""Per-frame HMM observations: gaps [m], speeds [m/s], host ``y - merge_edge`` [m]."""

MDN_STATE_FEATURES: tuple[str, ...] = (
    "host_gap", "front_gap", "v_host", "v_target", "v_front", "host_lateral",
    "host_to_ramp_end", "a_host", "a_target",
)  # fmt: skip
"""State of the MDN at one step: gaps [m], speeds [m/s], host ``y - merge_edge`` [m], distance
of the host's front to the ramp end [m], current accelerations [m/s^2]."""

IRL_FEATURES: tuple[str, ...] = (
    "speed_deviation", "acceleration", "jerk", "front_headway", "host_headway",
    "merge_conflict", "merge_timing", "trend_deviation", "gap_response", "nudge_response",
)  # fmt: skip
"""IRL trajectory features (see :func:`trajectory_features`)."""


def observation_sequences(queries: QueryBatch) -> NDArray[np.float64]:
    """HMM observation sequences over the history window.

    Returns:
        ``(N, H1, 6)`` per frame: host gap, front gap [m], host, target, front speed [m/s] and
        the host's lateral position relative to the merge edge [m] (features
        :data:`OBSERVATION_FEATURES`).
    """
    h, d = queries.history, queries.dims
    host, tgt, front = h[:, _H], h[:, _T], h[:, _F]
    host_gap = host[..., 0] - d[:, None, _H, 0] - tgt[..., 0]
    front_gap = front[..., 0] - d[:, None, _F, 0] - tgt[..., 0]
    lateral = host[..., 1] - queries.merge_edge[:, None]
    return np.stack([host_gap, front_gap, host[..., 2], tgt[..., 2], front[..., 2], lateral], -1)


def host_kinematics(
    queries: QueryBatch,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Host ``x, y, v, a`` along its plan, each ``(N, T)`` (frames ``k+1..k+T``).

    Speeds and accelerations are backward differences of the planned positions, starting from
    the current position and speed.
    """
    dt = queries.dt
    cur = queries.history[:, _H, -1]
    x = queries.host_plan[..., 0]
    y = queries.host_plan[..., 1]
    v = np.diff(np.concatenate([cur[:, None, 0], x], axis=1), axis=1) / dt
    a = np.diff(np.concatenate([cur[:, None, 2], v], axis=1), axis=1) / dt
    return x, y, v, a


def front_extrapolation(queries: QueryBatch) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Front vehicle ``x, v`` over the horizon, ``(N, T)``, at constant speed (never the future)."""
    cur = queries.history[:, _F, -1]
    t = queries.dt * np.arange(1, queries.horizon_steps + 1)
    x = cur[:, None, 0] + cur[:, None, 2] * t
    return x, np.broadcast_to(cur[:, None, 2], x.shape).copy()


def host_lane_overlap(queries: QueryBatch) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Whether the host's body overlaps the merge lane at each future step, and when it first does.

    Returns:
        ``overlap (N, T)`` and ``t_host (N,)``: time of the first overlap [s] after now
        (``T * dt`` when it never overlaps within the horizon; 0 when it already does).
    """
    half_w = queries.dims[:, _H, 1] / 2.0
    overlap = (queries.host_plan[..., 1] - half_w[:, None]) < queries.merge_edge[:, None]
    now = (queries.history[:, _H, -1, 1] - half_w) < queries.merge_edge
    any_ = overlap.any(axis=1)
    first = np.where(any_, overlap.argmax(axis=1) + 1, queries.horizon_steps).astype(np.float64)
    return overlap, np.where(now, 0.0, first * queries.dt)


def state_features(
    host: NDArray[np.float64],
    target: NDArray[np.float64],
    front: NDArray[np.float64],
    dims: NDArray[np.float64],
    merge_edge: NDArray[np.float64],
    ramp_end: NDArray[np.float64],
) -> NDArray[np.float64]:
    """MDN state features (:data:`MDN_STATE_FEATURES`) for any broadcastable leading shape.

    Args:
        host, target, front: ``(..., 4)`` states ``(x, y, v, a)``.
        dims: ``(..., 3, 2)`` body lengths and widths of host, target, front [m].
        merge_edge, ramp_end: ``(...)`` lateral merge line and ramp end [m].

    Returns:
        ``(..., 9)`` features.
    """
    host_gap = host[..., 0] - dims[..., _H, 0] - target[..., 0]
    front_gap = front[..., 0] - dims[..., _F, 0] - target[..., 0]
    arrs = np.broadcast_arrays(
        host_gap, front_gap, host[..., 2], target[..., 2], front[..., 2],
        host[..., 1] - merge_edge, ramp_end - host[..., 0], host[..., 3], target[..., 3],
    )  # fmt: skip
    return np.stack(arrs, axis=-1)


def trajectory_features(
    queries: QueryBatch,
    x: NDArray[np.float64],
    v: NDArray[np.float64],
    a: NDArray[np.float64],
    *,
    headway_scale: float = 5.0,
    timing_scale: float = 1.0,
) -> NDArray[np.float64]:
    """IRL features of ``C`` candidate target trajectories per query.

    Features (:data:`IRL_FEATURES`), averaged over the ``T`` horizon steps:

    1. ``speed_deviation``: mean ``(v_t - v_now)^2`` [m^2/s^2], deviation from the current speed;
    2. ``acceleration``: mean ``a_t^2`` [m^2/s^4];
    3. ``jerk``: mean ``((a_t - a_{t-1}) / dt)^2`` with ``a_0`` the current acceleration
       [m^2/s^6];
    4. ``front_headway``: mean ``exp(-max(g_f, 0) / headway_scale)`` with the front vehicle
       extrapolated at constant speed (1 = bumper contact);
    5. ``host_headway``: mean over steps of ``overlap_t * exp(-c_t / headway_scale)``, where
       ``overlap_t`` says the host's body overlaps the merge lane and ``c_t >= 0`` is the
       longitudinal clearance between the two bodies (0 when they overlap along ``x``);
    6. ``merge_conflict``: ``exp(-dT^2 / (2 timing_scale^2))`` with ``dT`` the target's arrival
       time at the merging point minus the host's (time of its first lane overlap);
    7. ``merge_timing``: ``clip(dT, -5, 5)`` [s] (> 0: the target arrives after the host).
    8. ``trend_deviation``: mean ``(v_t - v_trend,t)^2`` [m^2/s^2], deviation from the speed
       extrapolated with the target's mean acceleration over the history window (its
       reaction so far: a target already braking is likely to go on yielding).
    9. ``gap_response``: ``tanh(g_h / 5 m) * (x_T - x_cv,T) / 10 m``: the target's final
       displacement from constant speed, signed by the current host gap ``g_h`` (falling back
       when the host is already ahead of it is "consistent", pushing on is not);
    10. ``nudge_response``: ``n * (x_T - x_cv,T) / 10 m`` with the host's lateral nudge
        ``n = clip(1 - (y_host - merge_edge) / 3 m, 0, 1)`` (1 when the host's reference point
        is at the merge line).

    Args:
        queries: the N queries.
        x, v, a: ``(N, C, T)`` candidate target positions [m], speeds [m/s], accelerations.
        headway_scale: distance scale of the headway features [m].
        timing_scale: time scale of the conflict feature [s].

    Returns:
        ``(N, C, 10)`` features.
    """
    dt = queries.dt
    n, c, t = x.shape
    cur = queries.history[:, _T, -1]
    v_now, a_now = cur[:, None, None, 2], cur[:, None, None, 3]
    f_speed = np.mean((v - v_now) ** 2, axis=-1)
    f_acc = np.mean(a**2, axis=-1)
    a_prev = np.concatenate([np.broadcast_to(a_now, (n, c, 1)), a[..., :-1]], axis=-1)
    f_jerk = np.mean(((a - a_prev) / dt) ** 2, axis=-1)

    fx, _ = front_extrapolation(queries)
    g_f = (fx - queries.dims[:, _F, 0, None])[:, None, :] - x
    f_front = np.mean(np.exp(-np.maximum(g_f, 0.0) / headway_scale), axis=-1)

    overlap, t_host = host_lane_overlap(queries)
    hx = queries.host_plan[..., 0]
    behind = (hx - queries.dims[:, _H, 0, None])[:, None, :] - x  # target behind host's rear
    ahead = (x - queries.dims[:, _T, 0, None, None]) - hx[:, None, :]  # target rear ahead of host
    clearance = np.maximum(np.maximum(behind, ahead), 0.0)
    f_host = np.mean(overlap[:, None, :] * np.exp(-clearance / headway_scale), axis=-1)

    xmp = queries.merge_point[:, None]
    reached = x >= xmp[..., None]
    x0 = cur[:, None, 0]
    t_idx = np.arange(1, t + 1) * dt
    first = np.where(reached.any(-1), t_idx[reached.argmax(-1)], np.inf)
    v_end = np.maximum(v[..., -1], 0.1)
    beyond = t * dt + np.maximum(xmp - x[..., -1], 0.0) / v_end
    t_tgt = np.where(np.isfinite(first), first, beyond)
    already = x0 >= xmp
    t_tgt = np.where(already, -(x0 - xmp) / np.maximum(cur[:, None, 2], 0.5), t_tgt)
    dtm = np.clip(t_tgt - t_host[:, None], -5.0, 5.0)
    f_conflict = np.exp(-(dtm**2) / (2.0 * timing_scale**2))
    a_hist = queries.history[:, _T, :, 3].mean(axis=1)
    tau = dt * np.arange(1, t + 1)
    v_trend = np.maximum(cur[:, None, 2] + a_hist[:, None] * tau, 0.0)[:, None, :]
    f_trend = np.mean((v - v_trend) ** 2, axis=-1)
    cur_h = queries.history[:, _H, -1]
    g_h = cur_h[:, 0] - queries.dims[:, _H, 0] - cur[:, 0]
    disp = (x[..., -1] - (cur[:, None, 0] + cur[:, None, 2] * t * dt)) / 10.0
    f_gap = np.tanh(g_h / 5.0)[:, None] * disp
    nudge = np.clip(1.0 - (cur_h[:, 1] - queries.merge_edge) / 3.0, 0.0, 1.0)
    f_nudge = nudge[:, None] * disp
    return np.stack(
        [f_speed, f_acc, f_jerk, f_front, f_host, f_conflict, dtm, f_trend, f_gap, f_nudge], axis=-1
    )


def joint_future_features(
    queries: QueryBatch,
    target_x: NDArray[np.float64],
    steps: tuple[int, ...] = (10, 20, 30),
) -> NDArray[np.float64]:
    """Joint host-target future features for the HMM's per-situation GMMs.

    For each ``s`` in ``steps`` (clipped to the horizon): the target's and the host's
    longitudinal displacement from a constant-speed extrapolation of their current state [m];
    plus the current context: host gap [m], target speed [m/s], host minus target speed
    [m/s] and target acceleration [m/s^2].

    Args:
        queries: the N queries.
        target_x: ``(N, C, T)`` target positions of C candidate futures.
        steps: horizon steps (1-based) at which displacements are taken.

    Returns:
        ``(N, C, 2 * len(steps) + 4)`` features.
    """
    n, c, t = target_x.shape
    idx = np.clip(np.asarray(steps, dtype=np.int64), 1, t) - 1
    tt = (idx + 1) * queries.dt
    cur_t = queries.history[:, _T, -1]
    cur_h = queries.history[:, _H, -1]
    tgt_dev = target_x[..., idx] - (cur_t[:, None, None, 0] + cur_t[:, None, None, 2] * tt)
    host_dev = queries.host_plan[:, idx, 0] - (cur_h[:, None, 0] + cur_h[:, None, 2] * tt)
    ctx = np.stack(
        [
            cur_h[:, 0] - queries.dims[:, _H, 0] - cur_t[:, 0],
            cur_t[:, 2],
            cur_h[:, 2] - cur_t[:, 2],
            cur_t[:, 3],
        ],
        axis=-1,
    )
    host_ctx = np.concatenate([host_dev, ctx], axis=-1)
    return np.concatenate([tgt_dev, np.broadcast_to(host_ctx[:, None, :], (n, c, host_ctx.shape[1]))], -1)
