"""Packing for the kernels: the parameters of a :class:`merge_env.sim.scenario.SimParams` and a
driver state as the blocks :mod:`merge_env.sim.kernels` reads (rows in the order of its lists
``VEHICLE_PARAMS``, ``SCENARIO_PARAMS``, ``INDEX_PARAMS``, ``LANE_PARAMS``, ``STATE_*``), and back."""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.sim.drivers import DriverParams
from merge_env.sim.kernels import (
    INDEX_PARAMS,
    LANE_PARAMS,
    LEADER_SEARCH,
    SCENARIO_PARAMS,
    STATE_FLOAT,
    STATE_INT,
    STATE_SMALL,
    VEHICLE_PARAMS,
    pack_constants,
)
from merge_env.sim.scenario import COOP_DECEL, INTRUDE, SIGNAL_SPEED, SIGNAL_TIME, SimParams
from merge_env.sim.state import DriverState

__all__ = [
    "drivers_from_blocks",
    "kernel_args",
    "kernel_consts",
    "params_from_blocks",
    "state_blocks",
]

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
    cached = params.__dict__.get("_kargs")
    if cached is None:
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
        cached = (pf, pb, pi, pl, om, np.ascontiguousarray(params.lane_numbers, f64), kernel_consts(params))
        object.__setattr__(params, "_kargs", cached)
    return cached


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


def drivers_from_blocks(dflt: NDArray[np.float64], dint: NDArray[np.int64], dsmall: NDArray[np.int8],
                        forced: NDArray[np.bool_]) -> DriverState:
    """The :class:`DriverState` whose fields are the rows of the packed blocks (views)."""
    blocks = (dflt, dint, dsmall)
    return DriverState(forced=forced, **{n: blocks[j][k] for n, j, k in _STATE_ROWS})


def kernel_consts(params: SimParams) -> NDArray[np.float64]:
    """Packed scalar constants of ``params`` for :mod:`merge_env.sim.kernels` (cached on it)."""
    c = params.__dict__.get("_kconst")
    if c is None:
        c = pack_constants(params, INTRUDE, COOP_DECEL, SIGNAL_SPEED, SIGNAL_TIME)
        object.__setattr__(params, "_kconst", c)
    return c
