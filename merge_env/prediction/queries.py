"""Build prediction queries: prototypes and criticalities for (state, host plan) pairs.

:func:`build_queries` is the one place that turns a scene (history of host, target and front)
and a host plan into a :class:`merge_env.samples.QueryBatch`: the ``M`` prototypes of the target
(:mod:`merge_env.prediction.prototypes`), the merging point and the criticality of each prototype
(:mod:`merge_env.prediction.criticality`). Only information available at prediction time is used: the
front vehicle is extrapolated at constant velocity from its current state, never read from the
future.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from merge_env.config import DEFAULT_TIME, Role, TimeConfig
from merge_env.prediction.criticality import DEFAULT_CAP, criticality
from merge_env.prediction.prototypes import (
    DEFAULT_PROTOTYPE_CONFIG,
    PrototypeConfig,
    PrototypeSet,
    build_prototypes,
)
from merge_env.road import RoadGeometry
from merge_env.samples import QueryBatch

__all__ = ["build_queries"]


def build_queries(
    history: ArrayLike,
    dims: ArrayLike,
    host_plans: ArrayLike,
    road: RoadGeometry,
    proto_cfg: PrototypeConfig | None = None,
    time: TimeConfig = DEFAULT_TIME,
    *,
    cap: float = DEFAULT_CAP,
    return_prototypes: bool = False,
    use_osqp: bool = True,
) -> QueryBatch | tuple[QueryBatch, PrototypeSet]:
    """Queries for ``N`` (scene, host plan) pairs.

    Args:
        history: ``(N, 3, H1, 4)`` host/target/front ``(x, y, v, a)`` at frames ``k-H..k``.
        dims: ``(N, 3, 2)`` body ``(length, width)`` of host, target, front [m].
        host_plans: ``(N, T, 2)`` host front ``(x, y)`` at frames ``k+1..k+T`` [m],
            ``T = time.horizon_steps``.
        road: road geometry.
        proto_cfg: prototype configuration (default: the four default patterns).
        time: time configuration.
        cap: criticality cap [1/s] (:func:`merge_env.prediction.criticality.criticality`).
        return_prototypes: also return the :class:`PrototypeSet` (solver codes etc.).
        use_osqp: :func:`merge_env.prediction.prototypes.build_prototypes`'s (False: closed
            form only, no OSQP call).

    Returns:
        A :class:`QueryBatch` with prototypes ``(N, M, T)``, criticality ``(N, M)`` [1/s],
        merging points ``(N,)`` [m] and the infeasibility flags; with ``return_prototypes``,
        ``(queries, prototypes)``.

    Raises:
        ValueError: on inconsistent shapes or non-finite inputs, naming the argument.
    """
    cfg = DEFAULT_PROTOTYPE_CONFIG if proto_cfg is None else proto_cfg
    hist = np.asarray(history, dtype=np.float64)
    plans = np.asarray(host_plans, dtype=np.float64)
    if plans.ndim == 3 and plans.shape[1] != time.horizon_steps:
        raise ValueError(
            f"host_plans: expected {time.horizon_steps} future steps (TimeConfig.horizon / dt), "
            f"got {plans.shape[1]}"
        )
    protos = build_prototypes(hist, dims, plans, road, cfg, time, use_osqp=use_osqp)
    n = hist.shape[0]
    cr = criticality(
        protos.x, protos.v, protos.merge_point, time.dt, cap, x0=hist[:, Role.TARGET, -1, 0]
    )
    q = QueryBatch(
        history=hist,
        dims=np.asarray(dims, dtype=np.float64),
        host_plan=plans,
        prototypes=protos.x,
        proto_v=protos.v,
        proto_a=protos.a,
        infeasible=protos.infeasible,
        criticality=cr,
        merge_point=protos.merge_point,
        ramp_end=np.full(n, road.ramp_end),
        merge_edge=np.full(n, road.merge_edge),
        pattern_names=cfg.names,
        dt=time.dt,
    )
    return (q, protos) if return_prototypes else q
