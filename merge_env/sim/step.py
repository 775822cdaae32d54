"""The model-driven step of the whole scene (:func:`sim_step`, running the kernel
:func:`merge_env.sim.kernels.sim_step_kernel`) and the host phase of a policy-driven host
(:func:`geometric_host_mode`)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.road import RoadGeometry
from merge_env.sim.kernels import (
    MERGED_Y_TOL,
    KernelEpisode,
    KernelInputs,
    KernelOverrides,
    KernelState,
    libm_trig_is_numpy,
    sim_step_kernel,
    wave_inputs_kernel,
)
from merge_env.sim.packing import (
    drivers_from_blocks,
    frozen_from_fields,
    kernel_args,
    kernel_consts,
    packed_drivers,
    packed_kinematics,
    scene_from_kernel,
    state_blocks,
)
from merge_env.sim.scenario import INTRUDE, N_NOISE, Override, SimParams, SimState
from merge_env.sim.state import HOST, HostMode, SceneState

__all__ = [
    "check_applied_actions",
    "geometric_host_mode",
    "kernel_blocks",
    "sim_step",
]

# plain-int copies of the enums (comparing numpy arrays with IntEnum members is slow)
_APPROACH, _SEEK, _CHANGING, _MERGED = (int(m) for m in HostMode)


def geometric_host_mode(scene: SceneState, road: RoadGeometry, prev: NDArray[np.int8]) -> NDArray[np.int8]:
    """Host phase inferred from its position when a policy (not the model) drives it."""
    xh, yh, hwh = scene.x[:, HOST], scene.y[:, HOST], 0.5 * scene.width[:, HOST]
    c6 = float(road.lane_center(road.merge_lane))
    intr = yh - hwh < road.merge_edge - INTRUDE
    mode = np.where(xh < road.gore, _APPROACH, _SEEK)
    mode = np.where(intr, _CHANGING, mode)
    mode = np.where((np.abs(yh - c6) < MERGED_Y_TOL) | (prev == _MERGED) & (yh < road.merge_edge),
                    _MERGED, mode)
    return mode.astype(np.int8)


def _override_pair(mask: Any, values: Any, names: tuple[str, str], B: int, V: int, width: int
                   ) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """An override's mask ``(B, V)`` and values ``(B, V, width)`` as contiguous arrays, checked."""
    m = np.ascontiguousarray(mask, dtype=np.bool_)
    a = np.ascontiguousarray(values, dtype=np.float64)
    if m.shape != (B, V) or a.shape != (B, V, width):
        raise ValueError(f"sim_step.override: expected {names[0]} {(B, V)} and {names[1]} {(B, V, width)}, "
                         f"got {m.shape} and {a.shape}")
    return m, a


def kernel_blocks(sim: SimState, params: SimParams) -> tuple[KernelState, KernelEpisode]:
    """``sim`` and ``params`` as the step kernel's :data:`~merge_env.sim.kernels.KernelState` and
    :data:`~merge_env.sim.kernels.KernelEpisode` (what :func:`sim_step` passes
    :func:`~merge_env.sim.kernels.sim_step_kernel`; also the start of a fused roll-out): the
    packed blocks a kernel-made state carries, others packed here. The step counter is a
    writable copy, so a state the kernel makes (its own arrays) has the same argument types."""
    sc, ds = sim.scene, sim.drivers
    pf, pb, pi, pl, om, lanes, _ = kernel_args(params)
    kin = packed_kinematics(sc)
    if kin is None:
        kin = np.stack([sc.x, sc.y, sc.v, sc.a, sc.vy]).astype(np.float64, copy=False)
    dblk = packed_drivers(ds)
    if dblk is None:
        dblk = state_blocks(ds)
    st = KernelState(np.array(sc.t, np.int64), kin, dblk[0], dblk[1], dblk[2], np.asarray(ds.forced, np.bool_))
    return st, KernelEpisode(sc.length, sc.width, sc.present, pf, pb, pi, lanes, pl, om)


def check_applied_actions(bad: bool) -> None:
    """Raise for a step kernel's ``bad`` flag (an applied action was non-finite).

    Raises:
        ValueError: ``step.actions: non-finite (NaN or inf) action``.
    """
    if bad:
        raise ValueError("step.actions: non-finite (NaN or inf) action")


def sim_step(
    sim: SimState,
    params: SimParams,
    eps: NDArray[np.float64],
    override: Override | None = None,
    rng: np.random.Generator | None = None,
) -> SimState:
    """One step of the whole scene: driver models, overrides, dynamics, bookkeeping.

    Runs the kernel :func:`merge_env.sim.kernels.sim_step_kernel` (every layout: fixed leaders of
    sampled scenes or, with ``params.leader0`` None, the nearest leader searched each step;
    action and kinematic overrides; actuation noise, drawn here from ``rng`` as
    :func:`merge_env.sim.dynamics.step` draws it).

    Args:
        sim: current state. params: episode constants.
        eps: ``(B, N_NOISE)`` standard-normal innovations for this step.
        override: actions for policy-controlled vehicles and/or kinematics of logged vehicles.
        rng: source of the actuation noise (needed only when ``params.dyn.accel_noise > 0``).

    Returns:
        The next :class:`SimState`.

    Raises:
        ValueError: wrongly shaped ``eps`` or override arrays, a non-finite applied action, or
            actuation noise without ``rng``.
    """
    sc = sim.scene
    B, V = sc.x.shape
    eps = np.asarray(eps, dtype=np.float64)
    if eps.ndim != 2 or eps.shape[0] != B or eps.shape[1] < 1:
        raise ValueError(f"sim_step.eps: expected shape ({B}, {N_NOISE}), got {eps.shape}")
    st, ep = kernel_blocks(sim, params)
    const = kernel_consts(params)
    if override is not None and override.act_mask is not None:
        mask, act = _override_pair(override.act_mask, override.actions, ("act_mask", "actions"), B, V, 2)
        use, ext = True, bool(mask[:, HOST].all())
    else:
        mask, act, use, ext = _NO_MASK, _NO_ACT, False, False
    if override is not None and override.kin_mask is not None:
        kmask, kin_o = _override_pair(override.kin_mask, override.kin, ("kin_mask", "kin"), B, V, 5)
        use_kin = True
        ext = ext or bool(kmask[:, HOST].all())
    else:
        kmask, kin_o, use_kin = _NO_MASK, _NO_KIN, False
    noise_sd = params.dyn.accel_noise
    if noise_sd > 0:
        if rng is None:
            raise ValueError("step.rng: a Generator is required when accel_noise > 0")
        noise_a, use_noise = noise_sd * rng.standard_normal((B, V)), True
    else:
        noise_a, use_noise = _NO_NOISE, False
    # phase of the virtual leaders' stop-and-go wave and numpy's cos / sin of it (see
    # merge_env.sim.kernels): the kernel's libm values where they equal numpy's, else numpy's
    trig = libm_trig_is_numpy()
    ph, cph, sph = wave_inputs_kernel(sc.t, ep.om, params.drivers.wave_phase, params.time.dt, trig)
    if not trig:
        cph, sph = np.cos(ph), np.sin(ph)
    t_n, kin_n, dflt, dint, dsm, forced, bad = sim_step_kernel(
        st, ep, KernelInputs(cph, sph, np.ascontiguousarray(eps[:, 0])),
        KernelOverrides(act_mask=mask, act=act, use_act=use, kin_mask=kmask, kin=kin_o, use_kin=use_kin,
                        noise_a=noise_a, use_noise=use_noise, host_external=ext),
        const,
    )
    check_applied_actions(bad)
    present = sc.present
    if override is not None and override.present is not None:
        present = np.array(override.present, dtype=np.bool_)
        present.setflags(write=False)
    scene = scene_from_kernel(t_n, kin_n, sc.length, sc.width, present)
    drivers = drivers_from_blocks(dflt, dint, dsm, forced, attach=True)
    return frozen_from_fields(SimState, {"scene": scene, "drivers": drivers})


_NO_MASK = np.zeros((1, 1), np.bool_)
_NO_ACT = np.zeros((1, 1, 2))
_NO_KIN = np.zeros((1, 1, 5))
_NO_NOISE = np.zeros((1, 1))
