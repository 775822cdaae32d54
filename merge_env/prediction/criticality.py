"""Merging point and criticality Cr = 1/TTC (docs/DESIGN.md section 6, the seed paper's section V).

Merging point ``x_mp``: the longitudinal position of the host's rear end (``x - length``) at the
first instant its body overlaps the target's lane (the merge lane) along the host plan; if it
never does within the horizon, the host's rear at the horizon end.

Criticality of prototype ``j``: ``Cr_j = 1 / TTC_j``, with ``TTC_j`` the time for the target's
front to reach ``x_mp`` along the prototype (linear interpolation between steps, extrapolated at
the final speed past the horizon; ``Cr_j = 0`` if it never reaches it, ``Cr_j = cap`` if it is
already there), capped at ``cap`` (10 1/s by default). Everything is vectorised over samples and
patterns.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from merge_env.road import RoadGeometry

__all__ = ["DEFAULT_CAP", "criticality", "merging_index", "merging_point", "time_to_reach"]

DEFAULT_CAP = 10.0
"""Cap on Cr [1/s] (TTC below 0.1 s counts as 0.1 s)."""


def merging_index(
    host_plan: ArrayLike, host_dims: ArrayLike, road: RoadGeometry
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Merging step and merging point of host plans.

    Args:
        host_plan: ``(N, T, 2)`` host front ``(x, y)`` at frames ``k+1..k+T`` [m].
        host_dims: ``(N, 2)`` host ``(length, width)`` [m].
        road: geometry; the body is tested against ``road.merge_lane``.

    Returns:
        ``(step (N,) int64 in 1..T, x_mp (N,) [m])``: the first plan step (1-based) at which the
        host's body overlaps the merge lane (``T`` if never), and the host's rear there.
    """
    plan = np.asarray(host_plan, dtype=np.float64)
    dims = np.asarray(host_dims, dtype=np.float64)
    if plan.ndim != 3 or plan.shape[2] != 2 or plan.shape[1] < 1:
        raise ValueError(f"host_plan: expected shape (N, T, 2), got {plan.shape}")
    n, t = plan.shape[:2]
    if dims.shape != (n, 2):
        raise ValueError(f"host_dims: expected shape ({n}, 2), got {dims.shape}")
    if np.any(dims <= 0) or not np.all(np.isfinite(dims)):
        raise ValueError("host_dims: lengths and widths must be positive and finite")
    if not np.all(np.isfinite(plan)):
        raise ValueError("host_plan: contains non-finite values")
    length, width = dims[:, 0:1], dims[:, 1:2]
    over = road.body_overlaps_lane(plan[..., 0], plan[..., 1], length, width, road.merge_lane)
    any_over = over.any(axis=1)
    idx = np.where(any_over, np.argmax(over, axis=1), t - 1)
    x_mp = plan[np.arange(n), idx, 0] - dims[:, 0]
    return (idx + 1).astype(np.int64), x_mp


def merging_point(
    host_plan: ArrayLike, host_dims: ArrayLike, road: RoadGeometry
) -> NDArray[np.float64]:
    """Merging point ``x_mp (N,)`` [m] of host plans ``(N, T, 2)`` (see :func:`merging_index`)."""
    return merging_index(host_plan, host_dims, road)[1]


def time_to_reach(
    target_x: ArrayLike,
    target_v: ArrayLike,
    merge_point: ArrayLike,
    dt: float,
    x0: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Time for the target's front to reach the merging point along each trajectory.

    Args:
        target_x: ``(N, M, T)`` target front position at frames ``k+1..k+T`` [m].
        target_v: ``(N, M, T)`` target speed [m/s] (the final one extrapolates past the horizon).
        merge_point: ``(N,)`` merging point [m].
        dt: step [s].
        x0: ``(N,)`` current target position [m]; default: back-extrapolated from step 1 with
            its speed (``x_1 - v_1 dt``).

    Returns:
        ``(N, M)`` TTC [s]: 0 if already at or past ``x_mp``, ``inf`` if never reached.
    """
    x = np.asarray(target_x, dtype=np.float64)
    v = np.asarray(target_v, dtype=np.float64)
    mp = np.asarray(merge_point, dtype=np.float64)
    if x.ndim != 3 or v.shape != x.shape:
        raise ValueError(
            f"target_x/target_v: expected equal shapes (N, M, T), got {x.shape}, {v.shape}"
        )
    n, m, t = x.shape
    if mp.shape != (n,):
        raise ValueError(f"merge_point: expected shape ({n},), got {mp.shape}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a positive number of seconds, got {dt}")
    if x0 is None:
        start = x[:, :, 0] - v[:, :, 0] * dt
    else:
        x0 = np.asarray(x0, dtype=np.float64)
        if x0.shape != (n,):
            raise ValueError(f"x0: expected shape ({n},), got {x0.shape}")
        start = np.broadcast_to(x0[:, None], (n, m))
    full = np.concatenate([start[..., None], x], axis=-1)  # (N, M, T+1), times 0..T*dt
    reached = full >= mp[:, None, None]
    ever = reached.any(axis=-1)
    first = np.argmax(reached, axis=-1)  # index of first reach (0 = already there)
    prev = np.maximum(first - 1, 0)
    x_prev = np.take_along_axis(full, prev[..., None], axis=-1)[..., 0]
    x_at = np.take_along_axis(full, first[..., None], axis=-1)[..., 0]
    dx = x_at - x_prev
    frac = np.where(dx > 0, (mp[:, None] - x_prev) / np.where(dx > 0, dx, 1.0), 1.0)
    ttc_in = np.where(first == 0, 0.0, (prev + np.clip(frac, 0.0, 1.0)) * dt)
    v_end = v[:, :, -1]
    gap_end = mp[:, None] - full[:, :, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc_out = np.where(v_end > 0, t * dt + gap_end / v_end, np.inf)
    return np.where(ever, ttc_in, ttc_out)


def criticality(
    target_x: ArrayLike,
    target_v: ArrayLike,
    merge_point: ArrayLike,
    dt: float,
    cap: float = DEFAULT_CAP,
    *,
    x0: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Criticality ``Cr = min(1 / TTC, cap)`` of every trajectory, ``(N, M)`` [1/s].

    Args:
        target_x: ``(N, M, T)`` target front position at frames ``k+1..k+T`` [m].
        target_v: ``(N, M, T)`` target speed [m/s].
        merge_point: ``(N,)`` merging point ``x_mp`` [m] (:func:`merging_point`).
        dt: step [s].
        cap: upper cap on Cr [1/s] (positive).
        x0: ``(N,)`` current target position [m] (see :func:`time_to_reach`).

    Returns:
        ``(N, M)`` Cr in ``[0, cap]``: 0 when the target never reaches ``x_mp``.
    """
    if not (np.isfinite(cap) and cap > 0):
        raise ValueError(f"cap: must be a positive finite number, got {cap}")
    ttc = time_to_reach(target_x, target_v, merge_point, dt, x0=x0)
    with np.errstate(divide="ignore"):
        cr = np.where(np.isinf(ttc), 0.0, 1.0 / np.maximum(ttc, 1.0 / cap))
    return np.minimum(cr, cap)
