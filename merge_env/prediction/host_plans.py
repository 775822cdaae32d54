"""Candidate host plans for what-if queries and planners: kinds in the package's plan order
(:class:`PlanKind`), the plans of one scene (:func:`make_host_plans`) and of many
(:func:`make_host_plans_batch`).

Longitudinal motion from the prototypes' QP machinery (:func:`merge_env.prediction.prototypes.solve_longitudinal`,
jerk-limited reachability), lateral motion a quintic lane change (:func:`lane_change_path`) timed
to keep safe gaps to the constant-speed target and front.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from merge_env.config import DEFAULT_TIME, Role, TimeConfig
from merge_env.prediction.prototypes import (
    PrototypeConfig,
    closed_form_band,
    extreme_profiles,
    solve_longitudinal,
)
from merge_env.road import RoadGeometry

__all__ = [
    "DEFAULT_HOST_PLAN_CONFIG",
    "DEFAULT_PLAN_KINDS",
    "HOST_PLAN_KINDS",
    "HostPlanBatch",
    "HostPlanConfig",
    "HostPlanKind",
    "HostPlans",
    "PlanKind",
    "lane_change_path",
    "make_host_plans",
    "make_host_plans_batch",
    "plan_order",
]


class PlanKind(str, enum.Enum):
    """Kinds of candidate host plans, **declared least to most progressive**.

    The declaration order is *the* plan order of the package (:attr:`rank`): braking back into
    the ramp, keeping the ramp lane, slotting in behind the target, changing lane at the current
    speed, accelerating to merge ahead of the target. :func:`make_host_plans` returns its plans
    in this order whatever order the kinds are asked in, and planners rank plans by it.
    """

    ABORT = "abort"
    """Brake firmly and steer back to the ramp-lane centre."""
    WAIT = "wait"
    """Keep the current speed and stay in the ramp lane."""
    MERGE_BEHIND = "merge_behind"
    """Slow down to fall in behind the target; change lane once the host's front is clear behind
    the target's rear (target at constant speed), else stay in the ramp lane."""
    KEEP = "keep"
    """Keep the current speed and change lane now."""
    MERGE_AHEAD = "merge_ahead"
    """Accelerate to get ahead of the target; change lane once the host's rear is clear ahead of
    the target's front (target at constant speed), else stay in the ramp lane."""

    @property
    def rank(self) -> int:
        """Position in the plan order, 0 (least progressive, ``abort``) .. 4 (``merge_ahead``)."""
        return _PLAN_RANK[self]


_PLAN_RANK: dict[PlanKind, int] = {k: i for i, k in enumerate(PlanKind)}

HostPlanKind = PlanKind
"""Former name of :class:`PlanKind` (the same enum)."""

HOST_PLAN_KINDS: tuple[str, ...] = tuple(k.value for k in PlanKind)
"""All plan kinds, least to most progressive."""

DEFAULT_PLAN_KINDS: tuple[str, ...] = (
    PlanKind.ABORT.value, PlanKind.WAIT.value, PlanKind.MERGE_BEHIND.value, PlanKind.MERGE_AHEAD.value,
)
"""The candidate plans used by default (what-if wrapper, closed loop, RL), least to most progressive."""


def plan_order(kinds: Sequence[str | PlanKind]) -> NDArray[np.int64]:
    """Permutation sorting plan kinds least to most progressive (:attr:`PlanKind.rank`).

    Args:
        kinds: ``K`` plan kinds or their names.

    Returns:
        ``(K,)`` int64 indices ``idx`` such that ``kinds[idx]`` is in :class:`PlanKind` order.

    Raises:
        ValueError: an unknown or a repeated kind.
    """
    names = [k.value if isinstance(k, PlanKind) else str(k) for k in kinds]
    unknown = [n for n in names if n not in PlanKind._value2member_map_]
    if unknown:
        raise ValueError(f"kinds: unknown plan kind(s) {unknown}; available: {HOST_PLAN_KINDS}")
    if len(set(names)) != len(names):
        raise ValueError(f"kinds: plan kinds must be unique, got {names}")
    ranks = np.array([PlanKind(n).rank for n in names], dtype=np.int64)
    return np.argsort(ranks, kind="stable").astype(np.int64)


@dataclass(frozen=True, eq=False)
class HostPlans:
    """``K`` candidate host plans with their kinds, least to most progressive.

    Made by :func:`make_host_plans`; :func:`merge_env.prediction.whatif.what_if` (and the envs'
    ``what_if``) take the names from it. For the README's two-name habit it unpacks as
    ``plans, names = host_plans`` (and ``host_plans[0]`` / ``[1]`` are those two), and
    ``np.asarray(host_plans)`` is the ``(K, T, 2)`` array.

    Attributes:
        plans: ``(K, T, 2)`` host front ``(x, y)`` at frames ``k+1..k+T`` [m] (read-only).
        kinds: the ``K`` :class:`PlanKind` of the rows. Given in another order, rows and kinds
            are sorted into :class:`PlanKind` order.
    """

    plans: NDArray[np.float64]
    kinds: tuple[PlanKind, ...]

    def __post_init__(self) -> None:
        p = np.array(self.plans, dtype=np.float64, copy=True)
        kinds = tuple(self.kinds)
        if p.ndim != 3 or p.shape[2] != 2 or p.shape[0] < 1:
            raise ValueError(f"HostPlans.plans: expected (K, T, 2) with K >= 1, got {p.shape}")
        if len(kinds) != p.shape[0]:
            raise ValueError(f"HostPlans: {len(kinds)} kinds for {p.shape[0]} plans")
        order = plan_order(kinds)
        p = p[order]
        p.setflags(write=False)
        object.__setattr__(self, "plans", p)
        object.__setattr__(self, "kinds", tuple(PlanKind(kinds[i]) for i in order))

    @classmethod
    def of_checked(cls, plans: NDArray[np.float64], kinds: tuple[PlanKind, ...]) -> HostPlans:
        """Plans from inputs that are already what the constructor would make of them: a
        read-only ``float64`` array ``(K, T, 2)`` whose rows are in :class:`PlanKind` order and
        their kinds as a tuple of :class:`PlanKind`; neither copied, checked nor sorted again
        (a :class:`HostPlanBatch`'s scenes). Anything else: use the constructor."""
        out = object.__new__(cls)
        object.__setattr__(out, "plans", plans)
        object.__setattr__(out, "kinds", kinds)
        return out

    @property
    def names(self) -> tuple[str, ...]:
        """The plan names (the :class:`PlanKind` values), row order."""
        return tuple(k.value for k in self.kinds)

    @property
    def n_plans(self) -> int:
        """Number of plans ``K``."""
        return len(self.kinds)

    def index(self, kind: str | PlanKind) -> int:
        """Row of the plan of ``kind``.

        Raises:
            ValueError: not a plan kind, or not among these plans.
        """
        k = PlanKind(kind)
        if k not in self.kinds:
            raise ValueError(f"HostPlans: no {k.value!r} plan among {self.names}")
        return self.kinds.index(k)

    def __iter__(self):
        """``plans, names = host_plans``."""
        return iter((self.plans, self.names))

    def __getitem__(self, i: int):
        """``host_plans[0]`` is :attr:`plans`, ``host_plans[1]`` :attr:`names` (as the tuple)."""
        return (self.plans, self.names)[i]

    def __array__(self, dtype=None, copy=None):
        """The ``(K, T, 2)`` plans as an array."""
        return np.asarray(self.plans, dtype=dtype)

@dataclass(frozen=True)
class HostPlanConfig:
    """How :func:`make_host_plans` / :func:`make_host_plans_batch` shape the candidate host plans.

    Attributes:
        lane_change_duration: duration of the quintic lane change [s].
        gap: bumper gap the merge plans aim for at the horizon end beyond the lane change's safe
            gap (``lc_gap + lc_time_gap * v``) to the target (and, ``merge_ahead``, to the
            front vehicle, both at constant speed) [m]. When the target-front gap cannot hold
            the host with both, ``merge_ahead`` aims at the middle of it.
        min_accel: ``merge_ahead`` / ``merge_behind`` speed up / slow down at least as much as
            this constant acceleration would over the horizon [m/s^2].
        qp: bounds and weights of the host QP (default: comfortable host limits, ``a`` in
            [-4, 2.5] m/s^2, jerk up to 5 m/s^3).
        lc_gap, lc_time_gap: safe longitudinal gap of the merge plans' lane change, ``lc_gap +
            lc_time_gap * v`` [m, s] with ``v`` the speed of the rear vehicle of the pair
            (modelling choice: 2 m + 0.5 s). ``merge_behind`` / ``merge_ahead`` start their lane
            change at the earliest step from which, at every step where the host's body overlaps
            the merge lane, the host's front stays that far behind the target's rear
            (``merge_behind``) or the host's rear that far ahead of the target's front
            (``merge_ahead``), with the target extrapolated at constant speed (the host's own
            longitudinal profile is known). If no start within the horizon keeps the gap, the
            plan stays in its lane (it slows down / speeds up there and a later decision
            re-plans). ``keep`` changes lane at once (no check).
    """

    lane_change_duration: float = 3.0
    gap: float = 2.0
    min_accel: float = 0.6
    qp: PrototypeConfig = PrototypeConfig(a_min=-4.0, a_max=2.5, j_max=5.0, w_speed=0.02)  # noqa: RUF009 - frozen, immutable
    lc_gap: float = 2.0
    lc_time_gap: float = 0.5


DEFAULT_HOST_PLAN_CONFIG = HostPlanConfig()
"""The host plans' default shape (:class:`HostPlanConfig`)."""


def lane_change_path(y0: Any, y1: Any, start: Any, duration: Any, steps: NDArray[np.float64]) -> NDArray[np.float64]:
    """Quintic (minimum-jerk) lateral profile of host plans from ``y0`` to ``y1`` [m] starting at
    ``start`` over ``duration`` [s], at times ``steps`` [s] (broadcasting).

    The polynomial is evaluated in power form (``10 s^3 - 15 s^4 + 6 s^5``), which rounds
    differently from the drivers' Horner form (:func:`merge_env.sim.kernels.quintic`); the plans
    and prototypes keep it so that their published values do not change."""
    s = np.clip((steps - start) / duration, 0.0, 1.0)
    return y0 + (y1 - y0) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def make_host_plans(
    history: ArrayLike,
    dims: ArrayLike,
    road: RoadGeometry,
    kinds: Sequence[str | PlanKind] = DEFAULT_PLAN_KINDS,
    time: TimeConfig = DEFAULT_TIME,
    config: HostPlanConfig = DEFAULT_HOST_PLAN_CONFIG,
) -> HostPlans:
    """Candidate host plans from the current scene, built with the prototypes' QP machinery.

    Args:
        history: ``(3, H1, 4)`` host/target/front states (current frame last).
        dims: ``(3, 2)`` body ``(length, width)`` of host, target, front [m].
        road: road geometry (merge-lane centre for the lane change).
        kinds: which plans (see :class:`PlanKind`; default :data:`DEFAULT_PLAN_KINDS`); the
            plans come out least to most progressive (:class:`PlanKind` order) whatever the
            order asked.
        time: time configuration (``dt``, ``T``).
        config: lane change, gaps and host QP of the plans (:class:`HostPlanConfig`).

    Returns:
        :class:`HostPlans`: ``plans (K, T, 2)``, host front ``(x, y)`` at frames ``k+1..k+T``
        [m], with their ``kinds`` / ``names``, least to most progressive (unpacks as
        ``plans, names``).

    Raises:
        ValueError: wrong shapes, an unknown or repeated kind, or no kind.
    """
    hist = np.asarray(history, dtype=np.float64)
    dims_a = np.asarray(dims, dtype=np.float64)
    if hist.ndim != 3 or hist.shape[0] != 3 or hist.shape[2] != 4:
        raise ValueError(f"history: expected shape (3, H1, 4), got {hist.shape}")
    if dims_a.shape != (3, 2):
        raise ValueError(f"dims: expected shape (3, 2), got {dims_a.shape}")
    return make_host_plans_batch(hist[None], dims_a[None], road, kinds, time, config).scene(0)


@dataclass(frozen=True, eq=False)
class HostPlanBatch:
    """The candidate host plans of ``N`` scenes at once (:func:`make_host_plans_batch`).

    Attributes:
        plans: ``(N, K, T, 2)`` host front ``(x, y)`` at frames ``k+1..k+T`` of each scene [m].
        kinds: the ``K`` :class:`PlanKind` of the plan axis, least to most progressive.
    """

    plans: NDArray[np.float64]
    kinds: tuple[PlanKind, ...]

    def __post_init__(self) -> None:
        p = np.asarray(self.plans, dtype=np.float64)
        if p.ndim != 4 or p.shape[3] != 2 or p.shape[1] != len(self.kinds):
            raise ValueError(f"HostPlanBatch.plans: expected (N, {len(self.kinds)}, T, 2), got {p.shape}")
        if [self.kinds[i] for i in plan_order(self.kinds)] != list(self.kinds):
            raise ValueError(f"HostPlanBatch.kinds: must be least to most progressive, got {self.kinds}")
        object.__setattr__(self, "plans", p)

    @property
    def names(self) -> tuple[str, ...]:
        """The plan names (the :class:`PlanKind` values) along the plan axis."""
        return tuple(k.value for k in self.kinds)

    def __len__(self) -> int:
        return self.plans.shape[0]

    def scene(self, i: int) -> HostPlans:
        """The plans of scene ``i`` as :class:`HostPlans` (a read-only copy; the batch's kinds are
        checked and ordered already, so it is made without sorting them again)."""
        p = np.array(self.plans[i], dtype=np.float64)
        p.setflags(write=False)
        return HostPlans.of_checked(p, tuple(PlanKind(k) for k in self.kinds))


def make_host_plans_batch(
    histories: ArrayLike,
    dims: ArrayLike,
    road: RoadGeometry,
    kinds: Sequence[str | PlanKind] = DEFAULT_PLAN_KINDS,
    time: TimeConfig = DEFAULT_TIME,
    config: HostPlanConfig = DEFAULT_HOST_PLAN_CONFIG,
    *,
    use_osqp: bool = True,
) -> HostPlanBatch:
    """:func:`make_host_plans` for ``N`` scenes at once (vectorised over the scenes; one batched
    longitudinal solve for all ``N K`` plans). Scene ``i`` gets the plans that
    :func:`make_host_plans` gives for ``histories[i], dims[i]`` (identical where the closed form
    solves the plan; where it falls back to OSQP, each row is solved afresh, whatever was solved
    before it).

    Args:
        histories: ``(N, 3, H1, 4)`` host/target/front states of each scene (current frame last).
        dims: ``(N, 3, 2)`` body ``(length, width)`` of host, target, front [m].
        road, kinds, time, config: as for :func:`make_host_plans`.
        use_osqp: re-solve longitudinal profiles whose closed form violates a bound of
            ``config.qp`` with OSQP (default); False: keep the closed form (no OSQP call; the
            fast path of :class:`merge_env.envs.wrappers.VectorWhatIfObservation`).

    Returns:
        :class:`HostPlanBatch`: plans ``(N, K, T, 2)`` and their kinds (least to most progressive).

    Raises:
        ValueError: wrong shapes, an unknown or repeated kind, or no kind.
    """
    cfg = config.qp
    lane_change_duration, gap, min_accel = config.lane_change_duration, config.gap, config.min_accel
    lc_gap, lc_time_gap = config.lc_gap, config.lc_time_gap
    hist = np.asarray(histories, dtype=np.float64)
    dims_a = np.asarray(dims, dtype=np.float64)
    if hist.ndim != 4 or hist.shape[1] != 3 or hist.shape[3] != 4:
        raise ValueError(f"histories: expected shape (N, 3, H1, 4), got {hist.shape}")
    n = hist.shape[0]
    if dims_a.shape != (n, 3, 2):
        raise ValueError(f"dims: expected shape ({n}, 3, 2), got {dims_a.shape}")
    kinds = list(kinds)
    if not kinds:
        raise ValueError("kinds: needs at least one plan kind")
    kinds_e = [PlanKind(kinds[i]) for i in plan_order(kinds)]
    t, dt = time.horizon_steps, float(time.dt)
    steps = np.arange(1, t + 1) * dt
    now = hist[:, :, -1]  # (N, 3, 4)
    hx, hy, hv, ha = (now[:, Role.HOST, j] for j in range(4))
    tx, tv = now[:, Role.TARGET, 0], now[:, Role.TARGET, 2]
    fx, fv = now[:, Role.FRONT, 0], np.maximum(now[:, Role.FRONT, 2], 0.0)
    hv = np.clip(hv, cfg.v_min, cfg.v_max)
    lh, lt, lf = dims_a[:, Role.HOST, 0], dims_a[:, Role.TARGET, 0], dims_a[:, Role.FRONT, 0]
    th = t * dt
    tx_end = tx + tv * th  # target extrapolated at CV
    fx_end = fx + fv * th  # front extrapolated at CV
    tv_c = np.maximum(tv, 0.0)
    y_merge = float(road.lane_center(road.merge_lane))
    y_ramp = float(road.lane_center(road.ramp_lane))
    k_n = len(kinds_e)
    beta = np.zeros((n, k_n))
    ys = np.empty((n, k_n, t))
    cv_end = hx + hv * th
    for i, kind in enumerate(kinds_e):
        if kind is PlanKind.MERGE_AHEAD:
            # ahead of the target (its safe gap + gap), behind the front (the same); if the
            # target-front gap cannot hold both, the middle of it
            want = np.maximum(tx_end + lh + gap + lc_gap + lc_time_gap * tv_c - cv_end,
                              0.5 * min_accel * th**2)
            cap = fx_end - lf - gap - lc_gap - lc_time_gap * fv - cv_end
            beta[:, i] = np.where(want <= cap, want, 0.5 * (want + cap))
            # (the lateral profile is timed below)
        elif kind is PlanKind.MERGE_BEHIND:
            # behind the target (slowing down by min_accel unless it is already clear ahead)
            # (with the target already clear ahead: follow it, speeding up by up to min_accel)
            aim = gap + lc_gap + lc_time_gap * tv_c
            clear = (tx - lt) - hx >= aim
            bound = 0.5 * min_accel * th**2
            beta[:, i] = np.minimum(tx_end - lt - aim - cv_end, np.where(clear, bound, -bound))
        elif kind is PlanKind.WAIT:
            ys[:, i] = hy[:, None]
        elif kind is PlanKind.ABORT:
            beta[:, i] = -np.inf  # replaced by the reachable minimum below
            ys[:, i] = lane_change_path(hy[:, None], np.maximum(hy, y_ramp)[:, None], 0.0,
                                    lane_change_duration, steps)
        else:  # KEEP
            ys[:, i] = lane_change_path(hy[:, None], y_merge, 0.0, lane_change_duration, steps)
    v0 = np.repeat(hv, k_n)
    a0 = np.repeat(np.clip(ha, cfg.a_min, cfg.a_max), k_n)
    beta = beta.reshape(-1)
    xi_lo, xi_hi = extreme_profiles(v0, a0, cfg, t, dt)
    beta = np.clip(beta, cfg.reach_fraction * xi_lo[:, -1], cfg.reach_fraction * xi_hi[:, -1])
    k_end = np.full(n * k_n, t)
    b_lo, b_hi, b_ok = closed_form_band(v0, a0, k_end, np.full((n * k_n, t), np.inf), cfg, t, dt)
    beta = np.where(b_ok, np.clip(beta, b_lo, np.maximum(b_hi, b_lo)), beta)
    # (the plans keep no solver codes: no bound check on the closed-form path)
    xi, _ = solve_longitudinal(v0, a0, k_end, beta, None, cfg, t, dt, use_osqp=use_osqp,
                               flag_bounds=False)
    xs = hx[:, None, None] + hv[:, None, None] * steps + xi.reshape(n, k_n, t)
    for i, kind in enumerate(kinds_e):
        if kind in (PlanKind.MERGE_AHEAD, PlanKind.MERGE_BEHIND):
            ys[:, i] = _timed_lane_change(
                xs[:, i], hx, hy, y_merge, tx, tv_c, fx, fv, lh, lt, lf, dims_a[:, Role.HOST, 1],
                road=road, ahead=kind is PlanKind.MERGE_AHEAD, duration=lane_change_duration,
                steps=steps, lc_gap=lc_gap, lc_time_gap=lc_time_gap,
            )  # fmt: skip
    return HostPlanBatch(np.stack([xs, ys], axis=-1), tuple(kinds_e))


def _timed_lane_change(
    xs: NDArray[np.float64],
    hx: NDArray[np.float64],
    hy: NDArray[np.float64],
    y_merge: float,
    tx: NDArray[np.float64],
    tv_c: NDArray[np.float64],
    fx: NDArray[np.float64],
    fv: NDArray[np.float64],
    lh: NDArray[np.float64],
    lt: NDArray[np.float64],
    lf: NDArray[np.float64],
    wh: NDArray[np.float64],
    *,
    road: RoadGeometry,
    ahead: bool,
    duration: float,
    steps: NDArray[np.float64],
    lc_gap: float,
    lc_time_gap: float,
) -> NDArray[np.float64]:
    """Lateral profiles ``(N, T)`` of ``N`` scenes' merge plans ``xs (N, T)``: each lane change
    starts at the earliest step that keeps the safe gaps to the constant-speed target (speed
    ``tv_c >= 0``; and, merging ahead of it, to the constant-speed front vehicle) while the body
    overlaps the merge lane (see :func:`make_host_plans`); constant ``hy`` if no start within
    the horizon does. The other arguments are ``(N,)`` per scene."""
    dt = float(steps[0])
    starts = np.concatenate([[0.0], steps])  # candidate start times (S,)
    y = lane_change_path(hy[:, None, None], y_merge, starts[None, :, None], duration,
                     steps[None, None, :])  # (N, S, T)
    over = road.body_overlaps_lane(xs[:, None, :], y, lh[:, None, None], wh[:, None, None],
                                   road.merge_lane)
    t_front = tx[:, None] + tv_c[:, None] * steps
    vh = np.diff(np.concatenate([hx[:, None], xs], axis=1), axis=1) / dt
    need_h = lc_gap + lc_time_gap * np.maximum(vh, 0.0)  # the host is the rear vehicle
    if ahead:  # host rear ahead of the target's front, host front behind the front's rear
        f_rear = fx[:, None] + fv[:, None] * steps - lf[:, None]
        short = (((xs - lh[:, None]) - t_front < lc_gap + lc_time_gap * tv_c[:, None])
                 | (f_rear - xs < need_h))
    else:  # host front behind the target's rear
        short = (t_front - lt[:, None]) - xs < need_h
    ok = ~(over & short[:, None, :]).any(axis=2)  # (N, S)
    first = y[np.arange(y.shape[0]), np.argmax(ok, axis=1)]
    return np.where(ok.any(axis=1)[:, None], first, hy[:, None])
