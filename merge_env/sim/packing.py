"""Packing for the kernels: the parameters of a :class:`merge_env.sim.scenario.SimParams` and a
driver state as the blocks :mod:`merge_env.sim.kernels` reads (rows in the order of its lists
``VEHICLE_PARAMS``, ``SCENARIO_PARAMS``, ``INDEX_PARAMS``, ``LANE_PARAMS``, ``STATE_*``), and back."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, replace
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from merge_env.sim.drivers import DriverParams
from merge_env.sim.kernels import (
    CONSTANTS,
    INDEX_PARAMS,
    LANE_PARAMS,
    LEADER_SEARCH,
    N_CONST,
    SCENARIO_PARAMS,
    STATE_FLOAT,
    STATE_INT,
    STATE_SMALL,
    VEHICLE_PARAMS,
    floor_bounds,
)
from merge_env.sim.scenario import (
    COOP_DECEL,
    INTRUDE,
    SIGNAL_SPEED,
    SIGNAL_TIME,
    SimParams,
    SimState,
)
from merge_env.sim.state import PACKED_KEY, DriverState, SceneState

__all__ = [
    "CONSTANT_SOURCES",
    "EXTRA_DRIVER_FIELDS",
    "ConstantSource",
    "attach_drivers",
    "attach_kernel_args",
    "attach_kinematics",
    "cached",
    "drivers_from_blocks",
    "frozen_from_fields",
    "joined_kernel_args",
    "kernel_args",
    "kernel_consts",
    "pack_constants",
    "packed_drivers",
    "packed_kernel_args",
    "packed_kinematics",
    "params_from_blocks",
    "scene_from_kernel",
    "state_blocks",
    "take_params",
]

_T = TypeVar("_T")

EXTRA_DRIVER_FIELDS = ("traffic_speed", "wave_period", "wave_phase", "lane_speed")
"""The :class:`merge_env.sim.drivers.DriverParams` fields the kernels do not read (or read
through a derived block): spliced field by field when rows of a batch are restarted
(:meth:`merge_env.sim.episodes.EpisodeBatch.restart`); ``traffic_speed``, ``wave_period``,
``wave_phase`` travel in the vector env's packed pool's ``ext_f`` columns (``lane_speed`` is in
``pl``)."""

# ---------------------------------------------------------------- caches of packed blocks
# A step's packed output blocks and a params object's packed kernel arguments are cached on the
# (frozen) objects themselves, so the next step reads them without re-stacking; these functions
# are the only readers and writers of those caches (the keys are this module's business).

DriverBlocks = tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int8]]
"""``(dflt, dint, dsmall)``: a driver state's packed rows (:func:`state_blocks`)."""

_KARGS, _KCONST = "_kargs", "_kconst"


def packed_kinematics(scene: SceneState) -> NDArray[np.float64] | None:
    """The ``(5, B, V)`` float64 block whose rows (:data:`merge_env.sim.kernels.KIN_FIELDS`)
    are ``scene``'s ``x, y, v, a, vy`` (the same memory), if a step attached one, else None."""
    return scene.__dict__.get(PACKED_KEY)


def attach_kinematics(scene: SceneState, kin: NDArray[np.float64]) -> None:
    """Record ``kin (5, B, V)`` as ``scene``'s packed kinematics (its fields must be its rows)."""
    object.__setattr__(scene, PACKED_KEY, kin)


def packed_drivers(ds: DriverState) -> DriverBlocks | None:
    """The packed blocks ``(dflt, dint, dsmall)`` behind ``ds``'s fields (views), if attached."""
    return ds.__dict__.get(PACKED_KEY)


def attach_drivers(ds: DriverState, blocks: DriverBlocks) -> None:
    """Record ``blocks`` as ``ds``'s packed driver state (its fields must be their rows)."""
    object.__setattr__(ds, PACKED_KEY, blocks)


def packed_kernel_args(params: SimParams) -> tuple[Any, ...] | None:
    """``params``' kernel arguments if :func:`kernel_args` or :func:`attach_kernel_args` has
    recorded them, else None (nothing is computed)."""
    return params.__dict__.get(_KARGS)


def attach_kernel_args(params: SimParams, kargs: tuple[Any, ...]) -> None:
    """Record ``kargs`` (the tuple :func:`kernel_args` returns, its last entry the packed
    constants) as ``params``' kernel arguments: for params built from spliced blocks
    (:func:`params_from_blocks`) whose fields are views of them."""
    object.__setattr__(params, _KARGS, kargs)
    object.__setattr__(params, _KCONST, kargs[-1])


def cached(params: SimParams, key: str, make: Callable[[], _T]) -> _T:
    """``make()`` computed once per ``params`` object and cached on it under ``key`` (a packing
    of the params a caller keeps, e.g. the vector env's pools; ``key`` names the caller's
    packing and must not start with ``_``)."""
    if key.startswith("_"):
        raise ValueError(f"packing.cached: key {key!r} must not start with '_'")
    name = f"_cache_{key}"
    val = params.__dict__.get(name)
    if val is None:
        val = make()
        object.__setattr__(params, name, val)
    return val


_DRIVER_FIELDS = frozenset(f.name for f in fields(DriverParams))
_PARAM_FIELDS = frozenset(f.name for f in fields(SimParams))


def _param_field(params: SimParams, name: str) -> Any:
    """Parameter ``name`` of ``params``: a :class:`DriverParams` field, else a :class:`SimParams`
    attribute."""
    return getattr(params.drivers, name) if name in _DRIVER_FIELDS else getattr(params, name)


def kernel_args(params: SimParams) -> tuple[Any, ...]:
    """The constant kernel arguments of ``params`` (``pf, pb, pi, pl, om, lanes, consts``, the
    rows in the order of :data:`merge_env.sim.kernels.VEHICLE_PARAMS`, ``SCENARIO_PARAMS``,
    ``INDEX_PARAMS``, ``LANE_PARAMS``; computed once per params object)."""
    kargs = params.__dict__.get(_KARGS)
    if kargs is None:
        B, V = params.home_center.shape
        L = len(params.road.main_lanes)
        f64 = np.float64
        pf = np.stack([np.broadcast_to(np.asarray(_param_field(params, n), f64), (B, V))
                       for n in VEHICLE_PARAMS])
        pb = np.stack([np.asarray(_param_field(params, n), f64).reshape(B) for n in SCENARIO_PARAMS])
        leader0 = np.full((B, V), LEADER_SEARCH) if params.leader0 is None else params.leader0
        index = {"leader0": np.asarray(leader0, np.int64).reshape(B, V),
                 "lane_idx": np.clip(params.lane_idx, 0, L - 1).astype(np.int64).reshape(B, V)}
        pi = np.stack([index[n] for n in INDEX_PARAMS])
        pl = np.stack([np.asarray(_param_field(params, n), f64).reshape(B, L) for n in LANE_PARAMS])
        om = np.ascontiguousarray(np.asarray(params.wave_omega, f64).reshape(B))
        kargs = (pf, pb, pi, pl, om, np.ascontiguousarray(params.lane_numbers, f64), kernel_consts(params))
        object.__setattr__(params, _KARGS, kargs)
    return kargs


def take_params(params: SimParams, idx: Any) -> SimParams:
    """``params.take(idx)`` (scenarios ``idx``: a sub-batch, a repeated or reordered batch), with
    its :func:`kernel_args` taken from ``params``' own when they are cached (the same values
    :func:`kernel_args` computes from the taken fields: every block row has the batch axis 1,
    the constants are the preset's), so a batch that changes its members every few steps (an
    episode engine's joins, leaves and branches) packs its parameters once."""
    idx = np.asarray(idx, np.int64)
    out = params.take(idx)
    kargs = packed_kernel_args(params)
    if kargs is not None:
        pf, pb, pi, pl, om, lanes, consts = kargs
        blocks = (np.take(b, idx, axis=1) for b in (pf, pb, pi, pl))  # C-contiguous, as packed
        attach_kernel_args(out, (*blocks, om[idx], lanes, consts))
    return out


def joined_kernel_args(parts: list[SimParams]) -> tuple[Any, ...] | None:
    """The :func:`kernel_args` of the batch that joins ``parts`` in order (``cat`` of their
    scenarios), concatenated from the parts' cached ones (every block row has the batch axis 1,
    ``om`` axis 0; the lanes and constants are the preset's); None unless every part has them
    and their constants agree."""
    kargs = [packed_kernel_args(p) for p in parts]
    if any(k is None for k in kargs) or not all(np.array_equal(k[-1], kargs[0][-1]) for k in kargs):
        return None
    pf, pb, pi, pl, om, lanes, consts = zip(*kargs)
    blocks = (np.concatenate(b, axis=1) for b in (pf, pb, pi, pl))
    return (*blocks, np.concatenate(om), lanes[0], consts[0])


def params_from_blocks(params: SimParams, pf: NDArray[np.float64], pb: NDArray[np.float64],
                       pl: NDArray[np.float64], pi: NDArray[np.int64], **extra: Any) -> SimParams:
    """``params`` with its kernel-read parameters taken from the packed blocks of
    :func:`kernel_args` (as views of them); ``extra``: further :class:`DriverParams` or
    :class:`SimParams` fields to set (they win). Derived fields are recomputed."""
    dkw: dict[str, Any] = {}
    pkw: dict[str, Any] = {}
    for names, blk in ((VEHICLE_PARAMS, pf), (SCENARIO_PARAMS, pb), (LANE_PARAMS, pl)):
        for k, name in enumerate(names):
            if name in _DRIVER_FIELDS:
                dkw[name] = blk[k]
            elif name in _PARAM_FIELDS:
                pkw[name] = blk[k]  # else derived (cos_phase0, idm_scale)
    if params.leader0 is not None:
        pkw["leader0"] = pi[INDEX_PARAMS.index("leader0")]
    for name, val in extra.items():
        (dkw if name in _DRIVER_FIELDS else pkw)[name] = val
    return replace(params, drivers=replace(params.drivers, **dkw), **pkw)


def state_blocks(ds: DriverState) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int8]]:
    """The driver state packed for the kernels: ``(dflt, dint, dsmall)`` with the rows of
    :data:`merge_env.sim.kernels.STATE_FLOAT`, ``STATE_INT``, ``STATE_SMALL``."""
    return (np.stack([getattr(ds, n) for n in STATE_FLOAT]).astype(np.float64, copy=False),
            np.stack([getattr(ds, n) for n in STATE_INT]).astype(np.int64, copy=False),
            np.stack([getattr(ds, n) for n in STATE_SMALL]).astype(np.int8, copy=False))


_STATE_ROWS = tuple((n, j, k) for j, names in enumerate((STATE_FLOAT, STATE_INT, STATE_SMALL))
                    for k, n in enumerate(names))
# every DriverState field in field order as (name, block, row) of (dflt, dint, dsmall, (forced,))
_DRIVER_ROWS = tuple(next(((n, j, k) for m, j, k in _STATE_ROWS if m == n), (n, 3, 0))
                     for n in (f.name for f in fields(DriverState)))
if [n for n, j, _ in _DRIVER_ROWS if j == 3] != ["forced"]:  # pragma: no cover
    raise ImportError("merge_env.sim.packing: every DriverState field but forced must be a packed row")


def frozen_from_fields(cls: type[_T], values: dict[str, Any]) -> _T:
    """The instance of frozen dataclass ``cls`` that ``cls(**values)`` builds (``values``: every
    field, in field order, then any non-field entries such as the packed blocks), without the
    generated ``__init__``'s per-field ``object.__setattr__`` (the step builds two states per
    call). Only for classes without ``__post_init__`` or slots."""
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    return obj


for _cls in (SceneState, DriverState, SimState):  # pragma: no cover - what frozen_from_fields relies on
    if hasattr(_cls, "__post_init__") or hasattr(_cls, "__slots__"):
        raise ImportError(f"merge_env.sim.packing: {_cls.__name__} gained __post_init__ or slots")


def drivers_from_blocks(dflt: NDArray[np.float64], dint: NDArray[np.int64], dsmall: NDArray[np.int8],
                        forced: NDArray[np.bool_], attach: bool = False) -> DriverState:
    """The :class:`DriverState` whose fields are the rows of the packed blocks (views);
    ``attach``: with the blocks recorded as its packed driver state (:func:`attach_drivers`)."""
    blocks = (dflt, dint, dsmall, (forced,))
    values: dict[str, Any] = {n: blocks[j][k] for n, j, k in _DRIVER_ROWS}
    if attach:
        values[PACKED_KEY] = (dflt, dint, dsmall)
    return frozen_from_fields(DriverState, values)


def scene_from_kernel(t: NDArray[np.int64], kin: NDArray[np.float64], length: NDArray[np.float64],
                      width: NDArray[np.float64], present: NDArray[np.bool_]) -> SceneState:
    """The :class:`SceneState` of a step's new ``t (B,)`` and ``kin (5, B, V)`` (rows
    :data:`merge_env.sim.kernels.KIN_FIELDS`, recorded as its packed kinematics, which stay
    writable) and the unchanged ``length, width, present``; ``t`` and the kinematic rows are
    made read-only (``t`` in place, the rows as views of one read-only view of ``kin``)."""
    t.setflags(write=False)
    ro = kin.view()
    ro.flags.writeable = False
    x, y, v, a, vy = ro
    return frozen_from_fields(SceneState, {"t": t, "x": x, "y": y, "v": v, "a": a, "vy": vy, "length": length,
                                           "width": width, "present": present, PACKED_KEY: kin})


def _merge_lane_bounds(params: SimParams) -> tuple[float, float]:
    """``(merge_y_lo, merge_y_hi)``: the merge lane by position (:func:`merge_env.sim.kernels.floor_bounds`)."""
    return floor_bounds(params.road.lane_width, params.road.merge_lane - 1)


ConstantSource = Callable[[SimParams], float]
"""Where one packed constant comes from: its value for a :class:`SimParams`."""

CONSTANT_SOURCES: dict[str, ConstantSource] = {
    "dt": lambda p: p.time.dt,
    "ddt": lambda p: p.dyn.dt,
    "w": lambda p: p.road.lane_width,
    "merge": lambda p: p.road.merge_lane,
    "gore": lambda p: p.road.gore,
    "ramp_end": lambda p: p.road.ramp_end,
    "stop_x": lambda p: p.stop_x,
    "ramp_c": lambda p: p.ramp_center,
    "merge_c": lambda p: p.merge_center,
    "merge_edge": lambda p: p.road.merge_edge,
    "noise_gain": lambda p: p.noise_gain,
    "delta": lambda p: p.drivers.delta,
    "bias": lambda p: p.preset.target.bias,
    "cgap": lambda p: p.preset.target.c_gap,
    "cdv": lambda p: p.preset.target.c_dv,
    "curg": lambda p: p.preset.target.c_urgency,
    "cnudge": lambda p: p.preset.target.c_nudge,
    "cstand": lambda p: p.preset.target.c_standoff,
    "rho": lambda p: p.preset.target.noise_rho,
    "enter": lambda p: p.preset.target.enter,
    "switch": lambda p: p.preset.target.switch,
    "urange": lambda p: p.preset.target.urgency_range,
    "igap": lambda p: p.preset.target.interact_gap,
    "phead": lambda p: p.preset.target.pass_headway,
    "pgain": lambda p: p.preset.target.pass_speed_gain,
    "ygap": lambda p: p.preset.target.yield_gap,
    "minsp": lambda p: p.preset.host.min_space,
    "nspeed": lambda p: p.preset.host.nudge_speed,
    "ftime": lambda p: p.preset.host.forced_time,
    "fmargin": lambda p: p.preset.host.forced_margin,
    "ffactor": lambda p: p.preset.host.forced_factor,
    "sdec": lambda p: p.preset.host.safe_decel,
    "sdecf": lambda p: p.preset.host.safe_decel_forced,
    "amin": lambda p: p.dyn.a_min,
    "amax": lambda p: p.dyn.a_max,
    "jerk": lambda p: p.dyn.jerk_max,
    "vymax": lambda p: p.dyn.vy_max,
    "aymax": lambda p: p.dyn.ay_max,
    "intrude": lambda p: INTRUDE,
    "coop": lambda p: COOP_DECEL,
    "taper_end": lambda p: p.road.taper_end,
    "left_edge": lambda p: p.road.left_edge,
    "horizon": lambda p: p.time.horizon_steps,
    "amp": lambda p: p.preset.stop_and_go,
    "seek_head": lambda p: p.preset.host.seek_headway,
    "seek_dv": lambda p: p.preset.host.seek_speed_gain,
    "relax": lambda p: p.preset.host.relax_time,
    "yhead": lambda p: p.preset.target.yield_headway,
    "merge_y_lo": lambda p: _merge_lane_bounds(p)[0],
    "merge_y_hi": lambda p: _merge_lane_bounds(p)[1],
    "sig_v": lambda p: SIGNAL_SPEED,
    "sig_t": lambda p: SIGNAL_TIME,
    "sync_dist": lambda p: p.preset.host.sync_distance,
    "aux_dv": lambda p: p.preset.host.aux_speed_gain,
    "drop_dv": lambda p: p.preset.host.drop_speed,
    "seek_jam": lambda p: p.preset.host.seek_jam,
    "drop_reach": lambda p: p.preset.host.drop_reach,
    "aux_spread": lambda p: p.preset.aux_gain_slope(),
    "aux_vmid": lambda p: p.preset.aux_desired_middle(),
    "aux_floor": lambda p: p.preset.host.aux_speed_floor,
    "pass_cut": lambda p: p.preset.host.pass_gain_cut,
    "inatt": lambda p: p.preset.target.inattentive_share,
    "inatt_c": lambda p: p.preset.target.inattentive_courtesy(),
    "drop_floor": lambda p: p.preset.host.drop_floor,
    "pacc": lambda p: p.preset.target.pass_accel_gain,
    "palong": lambda p: p.preset.target.pass_alongside_gain,
}
"""The source of each packed constant of :data:`merge_env.sim.kernels.CONSTANTS`, by name: an
attribute of :class:`SimParams` (a preset, road, dynamics or time field, or one it derives), a
model constant of :mod:`merge_env.sim.scenario` or the merge lane's bounds. Plain attribute
reads, so a reader, an IDE or a type checker follows each one to its field (the calibration's
user-facing paths such as ``host.seek_headway`` are those of :mod:`merge_env.calibration`)."""

if tuple(CONSTANT_SOURCES) != CONSTANTS:  # pragma: no cover
    raise ImportError("merge_env.sim.packing: CONSTANT_SOURCES must name kernels.CONSTANTS in order")


def pack_constants(params: SimParams) -> NDArray[np.float64]:
    """``(N_CONST,)`` float64 scalars of ``params`` for the kernels, in the order of
    :data:`merge_env.sim.kernels.CONSTANTS` (each from :data:`CONSTANT_SOURCES`; not cached,
    see :func:`kernel_consts`)."""
    c = np.zeros(N_CONST)
    for k, source in enumerate(CONSTANT_SOURCES.values()):
        c[k] = source(params)
    return c


def kernel_consts(params: SimParams) -> NDArray[np.float64]:
    """Packed scalar constants of ``params`` for :mod:`merge_env.sim.kernels` (cached on it)."""
    c = params.__dict__.get(_KCONST)
    if c is None:
        c = pack_constants(params)
        object.__setattr__(params, _KCONST, c)
    return c
