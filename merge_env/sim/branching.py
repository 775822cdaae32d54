"""Branching: counterfactual roll-outs of ``K`` host plans from one state (:func:`branch`),
the host moved kinematically (:func:`plan_kinematics`, :func:`host_override`), the others by
their models with shared innovations. :func:`roll_out_plans` is the roll-out itself, one plan
per scene of a batch (what :func:`branch` and
:meth:`merge_env.sim.episodes.EpisodeBatch.branch` both run)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.sim.dynamics import ttc_of
from merge_env.sim.kernels import (
    KernelState,
    bodies_overlap,
    libm_trig_is_numpy,
    road_flag_rows,
    roll_out_kernel,
    sim_step_kernel,
)
from merge_env.sim.packing import kernel_consts, packed_kinematics
from merge_env.sim.scenario import N_NOISE, Override, SimParams, SimState
from merge_env.sim.state import HOST, TARGET
from merge_env.sim.step import check_applied_actions, kernel_blocks, sim_step

__all__ = [
    "BranchResult",
    "branch",
    "host_override",
    "join_rows",
    "plan_kinematics",
    "roll_out_plans",
]

@dataclass(frozen=True, eq=False)
class BranchResult:
    """Counterfactual roll-outs of ``K`` host plans over ``T`` steps.

    Attributes:
        target: ``(K, T, 4)`` target ``(x, y, v, a)`` at steps 1..T.
        collision: ``(K,)`` bool, any collision involving the host or target.
        min_ttc: ``(K,)`` minimum time to collision between host and target [s] (``inf`` if
            they never close in on each other while laterally overlapping).
        states: ``(K, T, V, 4)`` kinematics of every vehicle.
        host_overlaps, target_overlaps: ``(K, T, V)`` bool, the rows of the host and of the
            target of :func:`merge_env.sim.dynamics.collision_matrix` at every step (which
            vehicle each body overlaps), or ``None`` (not recorded).
        host_road: ``(K, T)`` bool, the host off the road or out of ramp at each step
            (:func:`merge_env.sim.dynamics.off_road`, :func:`~merge_env.sim.dynamics.ramp_end_reached`),
            or ``None``. With the overlaps, what :func:`eval.outcomes.first_collision` reads
            without recomputing them from ``states``.
        source, start: where a result is roll-outs ``start ..`` of a batched roll-out
            ``source`` (set by :meth:`rows`; ``None``, 0: a roll-out of its own), so
            :func:`join_rows` can rejoin consecutive row blocks without a copy.
    """

    target: NDArray[np.float64]
    collision: NDArray[np.bool_]
    min_ttc: NDArray[np.float64]
    states: NDArray[np.float64]
    host_overlaps: NDArray[np.bool_] | None = None
    target_overlaps: NDArray[np.bool_] | None = None
    host_road: NDArray[np.bool_] | None = None
    source: BranchResult | None = field(default=None, repr=False)
    start: int = field(default=0, repr=False)

    def rows(self, lo: int, hi: int) -> BranchResult:
        """The roll-outs ``lo .. hi - 1`` (views of this result's arrays; Python slice rules),
        with their provenance: rows ``start ..`` of the batched roll-out ``source`` this result
        is or is a part of."""
        def cut(a: NDArray[Any] | None) -> NDArray[Any] | None:
            return None if a is None else a[lo:hi]

        first = range(self.states.shape[0])[lo:hi].start
        return BranchResult(self.target[lo:hi], self.collision[lo:hi], self.min_ttc[lo:hi],
                            self.states[lo:hi], cut(self.host_overlaps), cut(self.target_overlaps),
                            cut(self.host_road), source=self if self.source is None else self.source,
                            start=self.start + first)


def join_rows(parts: Sequence[BranchResult]) -> BranchResult:
    """The roll-outs of ``parts`` in order, as one result (``np.concatenate`` of each field
    along the roll-out axis; an optional field ``None`` where a part lacks it).

    Where the parts are consecutive row blocks of one batched roll-out (:meth:`BranchResult.rows`
    of one ``source``, each starting where the one before it ends: the per-episode results of
    :meth:`merge_env.sim.episodes.EpisodeBatch.branch`), that block of it: views, no copy, the
    same values (read-only use).
    """
    if len(parts) == 1:
        return parts[0]
    src = parts[0].source
    if src is not None and all(p.source is src for p in parts):
        at = parts[0].start
        for p in parts:
            if p.start != at:
                break
            at += p.states.shape[0]
        else:
            return src.rows(parts[0].start, at)

    def cat(name: str) -> NDArray[Any] | None:
        vals = [getattr(p, name) for p in parts]
        return None if any(v is None for v in vals) else np.concatenate(vals)

    return BranchResult(*(cat(n) for n in ("target", "collision", "min_ttc", "states", "host_overlaps",
                                           "target_overlaps", "host_road")))


def plan_kinematics(xy: NDArray[np.float64], x_prev: Any, v_prev: Any, y_prev: Any, dt: float) -> NDArray[np.float64]:
    """``(..., 5)`` kinematics ``x, y, v, a, vy`` of a host moved to the plan points ``xy
    (..., 2)`` [m] from ``x_prev, v_prev, y_prev`` by finite differences over ``dt`` [s] (the
    speed is clipped at 0)."""
    x, y = xy[..., 0], xy[..., 1]
    v = np.maximum((x - x_prev) / dt, 0.0)
    a = (v - v_prev) / dt
    return np.stack([x, y, v, a, (y - y_prev) / dt], axis=-1)


def host_override(host_kin: NDArray[np.float64], n_vehicles: int) -> Override:
    """Override placing the host of each scenario at ``host_kin (B, 5)`` (:func:`plan_kinematics`).

    The host's model actions are replaced by the implied (acceleration, lateral speed) too, so
    a host-model state that does not fit a plan-driven host (a lane change it never started)
    cannot produce invalid actions.
    """
    B = host_kin.shape[0]
    mask = np.zeros((B, n_vehicles), bool)
    mask[:, HOST] = True
    kin = np.zeros((B, n_vehicles, 5))
    kin[:, HOST] = host_kin
    return Override(act_mask=mask, actions=kin[..., [3, 4]], kin_mask=mask, kin=kin)


def branch(
    sim: SimState,
    params: SimParams,
    host_plans: NDArray[np.float64],
    rng: np.random.Generator | int | None = None,
    *,
    eps: NDArray[np.float64] | None = None,
) -> BranchResult:
    """Roll out ``K`` candidate host plans from one scene, the others driven by their models.

    The host follows each plan kinematically (speed and acceleration by finite differences);
    every other vehicle, the target included, is driven by its model with the **same** random
    innovations in every branch (drawn once from ``rng``), vectorised over ``K``. Nothing is
    mutated.

    Args:
        sim: a state with batch size 1. params: its constants (batch size 1).
        host_plans: ``(K, T, 2)`` host ``(x, y)`` at steps 1..T [m].
        rng: generator or seed for the innovations (ignored when ``eps`` is given).
        eps: ``(T, N_NOISE)`` the innovations to use, e.g. an episode's own next ``T`` draws,
            so that the branch of the plan the host then follows reproduces the episode.

    The host's model actions are replaced by the plan's implied (acceleration, lateral speed)
    as well as its position, so a host-model state that does not fit a plan-driven host (a
    lane change it never started) cannot produce invalid actions.

    Returns:
        :class:`BranchResult`.

    Raises:
        ValueError: for a batch size other than 1 or a malformed / non-finite plan array.
    """
    plans = np.asarray(host_plans, dtype=np.float64)
    if sim.scene.batch_size != 1:
        raise ValueError(f"branch.sim: expected a single scenario, got batch {sim.scene.batch_size}")
    if plans.ndim != 3 or plans.shape[2] != 2 or plans.shape[0] < 1 or plans.shape[1] < 1:
        raise ValueError(f"branch.host_plans: expected shape (K, T, 2), got {plans.shape}")
    if not np.isfinite(plans).all():
        raise ValueError("branch.host_plans: non-finite value")
    K, T, _ = plans.shape
    if eps is None:
        if rng is None:
            raise ValueError("branch: give rng (a generator or seed) or eps")
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        eps = gen.standard_normal((T, N_NOISE))
    else:
        eps = np.asarray(eps, dtype=np.float64)
        if eps.shape != (T, N_NOISE) or not np.isfinite(eps).all():
            raise ValueError(f"branch.eps: expected finite values of shape ({T}, {N_NOISE}), got {eps.shape}")
    rows = np.zeros(K, np.int64)
    return roll_out_plans(sim.take(rows), params.take(rows), plans, np.broadcast_to(eps, (K, T, N_NOISE)))


def roll_out_plans(
    sim: SimState, params: SimParams, host_plans: NDArray[np.float64], eps: NDArray[np.float64]
) -> BranchResult:
    """Roll out one host plan per scene of a batch: scene ``n`` of ``sim`` (batch ``N``) with
    its host following ``host_plans[n]`` kinematically, every other vehicle driven by its model
    with the innovations ``eps[n]`` (checked inputs; nothing is mutated).

    Args:
        sim, params: ``N`` scenes and their constants (e.g. one scene taken ``K`` times,
            :func:`branch`). host_plans: ``(N, T, 2)`` host ``(x, y)`` at steps 1..T [m].
        eps: ``(N, T, N_NOISE)`` innovations.

    Returns:
        :class:`BranchResult` with ``N`` roll-outs, with the host's and target's overlaps and
        the host's road events at every step.
    """
    n, T = host_plans.shape[:2]
    dt = params.time.dt
    sc0 = sim.scene
    # the host's kinematics along every plan, all steps at once: the override places the host
    # exactly at its plan point (and speed), so each step's previous point is the plan's own
    # (the values plan_kinematics gives step by step)
    xy = host_plans
    x_prev = np.concatenate([sc0.x[:, HOST, None], xy[:, :-1, 0]], axis=1)  # (n, T)
    y_prev = np.concatenate([sc0.y[:, HOST, None], xy[:, :-1, 1]], axis=1)
    v_plan = np.maximum((xy[..., 0] - x_prev) / dt, 0.0)
    v_prev = np.concatenate([sc0.v[:, HOST, None], v_plan[:, :-1]], axis=1)
    hk = plan_kinematics(xy, x_prev, v_prev, y_prev, dt)  # (n, T, 5)
    eps_t = np.ascontiguousarray(np.swapaxes(eps, 0, 1))  # (T, n, N_NOISE)
    # the fused kernel once sim_step_kernel is compiled (or loaded from numba's cache) in this
    # process: compiled first, it is linked into the roll-out kernel as it is (seconds); typed
    # from inside the roll-out kernel instead, LLVM optimises the two as one (minutes)
    if params.dyn.accel_noise == 0 and libm_trig_is_numpy() and sim_step_kernel.signatures:
        kin_t = _roll_out_fused(sim, params, eps_t, hk)
    else:  # numpy's trig, actuation noise (which sim_step refuses without a generator), or the
        # step kernel not yet compiled here (this roll-out compiles or loads it)
        kin_t = _roll_out_steps(sim, params, eps_t, hk)
    host_rows, target_rows, host_road = _host_target_events(kin_t, sc0.length, sc0.width, sc0.present, params.road)
    states = np.ascontiguousarray(kin_t[:, :4].transpose(2, 0, 3, 1))  # (n, T, V, 4)
    # host-target TTC of every step (merge_env.sim.dynamics.host_target_ttc of each), at once
    min_ttc = np.full(n, np.inf)
    if T:
        min_ttc = ttc_of(states[..., 0], states[..., 1], states[..., 2], sc0.length[:, None],
                         sc0.width[:, None]).min(axis=1)
    # any collision of host or target (merge_env.sim.dynamics.collisions_of of both) at any step
    collided = host_rows.any(axis=(1, 2)) | target_rows.any(axis=(1, 2))
    return BranchResult(states[:, :, TARGET].copy(), collided, min_ttc, states, host_rows, target_rows,
                        host_road)


def _roll_out_steps(sim: SimState, params: SimParams, eps_t: NDArray[np.float64],
                    hk: NDArray[np.float64]) -> NDArray[np.float64]:
    """The roll-out's kinematics ``(T, 5, n, V)``, one :func:`~merge_env.sim.step.sim_step` per
    step with :func:`host_override` of the host's plan kinematics ``hk (n, T, 5)``."""
    T, n = eps_t.shape[:2]
    V = sim.scene.n_vehicles
    # every step's override (host_override of that step's kinematics), in two buffers whose
    # host column is rewritten per step (the kernel copies what it reads)
    mask = np.zeros((n, V), bool)
    mask[:, HOST] = True
    kin_ov = np.zeros((n, V, 5))
    act_ov = np.zeros((n, V, 2))
    ov = Override(act_mask=mask, actions=act_ov, kin_mask=mask, kin=kin_ov)
    kin_t = np.empty((T, 5, n, V))  # x, y, v, a, vy of every step
    st = sim
    for k in range(T):
        kin_ov[:, HOST] = hk[:, k]
        act_ov[:, HOST] = hk[:, k, 3:5]
        st = sim_step(st, params, eps_t[k], ov)
        sc = st.scene
        blk = packed_kinematics(sc)
        kin_t[k] = blk if blk is not None else np.stack([sc.x, sc.y, sc.v, sc.a, sc.vy])
    return kin_t


def _roll_out_fused(sim: SimState, params: SimParams, eps_t: NDArray[np.float64],
                    hk: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`_roll_out_steps` in one kernel call (:func:`merge_env.sim.kernels.roll_out_kernel`:
    the same step kernel with the same inputs, the same values; a roll-out's ``T`` steps cost
    one Python call instead of ``T``)."""
    st, ep = kernel_blocks(sim, params)
    st = KernelState(*(np.array(a) for a in st))  # writable copies: the loop's states are the kernel's own arrays
    kin_t, bad = roll_out_kernel(st, ep, np.asarray(params.drivers.wave_phase, np.float64),
                                 float(params.time.dt), eps_t, np.ascontiguousarray(hk), HOST,
                                 kernel_consts(params))
    check_applied_actions(bad)
    return kin_t


def _host_target_events(
    kin_t: NDArray[np.float64], length: NDArray[np.float64], width: NDArray[np.float64],
    present: NDArray[np.bool_], road: Any,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    """The rows of the host and of the target of :func:`merge_env.sim.dynamics.collision_matrix`
    (``(n, T, V)`` each) and the host's :func:`~merge_env.sim.dynamics.road_events` (``(n, T)``)
    at every step of a roll-out, from its kinematics ``kin_t (T, 5, n, V)`` and the scenes' body
    sizes and presence ``(n, V)`` (a roll-out changes neither): the same tests
    (:func:`merge_env.sim.kernels.bodies_overlap` on arrays, :func:`~merge_env.sim.kernels.road_flag_rows`
    of the host's column) for all steps at once instead of the whole matrix step by step."""
    T, _, n, V = kin_t.shape
    x = kin_t[:, 0].transpose(1, 0, 2)  # (n, T, V)
    y = kin_t[:, 1].transpose(1, 0, 2)
    ln, wd = length[:, None, :], width[:, None, :]
    others = np.arange(V)

    def row(i: int) -> NDArray[np.bool_]:  # vehicle i's row: both present, i != j, bodies overlap
        pair = present[:, i, None] & present & (others != i)  # (n, V)
        hit = bodies_overlap.py_func(x[..., i, None], y[..., i, None], ln[..., i, None], wd[..., i, None],
                                     x, y, ln, wd)
        return hit & pair[:, None, :]

    # road_flag_rows of the host's column of every frame (read-only arrays, as a scene's)
    cols = [np.ascontiguousarray(a) for a in (x[..., HOST].reshape(-1, 1), y[..., HOST].reshape(-1, 1),
                                                np.repeat(width[:, HOST], T)[:, None],
                                                np.repeat(present[:, HOST], T)[:, None])]
    for a in cols:
        a.setflags(write=False)
    off, rend = road_flag_rows(*cols, float(road.lane_width), float(road.ramp_end), float(road.taper_end),
                               float(road.merge_edge), float(road.left_edge))
    return row(HOST), row(TARGET), (off | rend).reshape(n, T)
