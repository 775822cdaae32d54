"""What-if queries: "what if I (the host) take this plan?" for K candidate plans at once.

:func:`what_if` takes the current scene (history of host, target and front), ``K`` candidate host
plans and any fitted reaction predictor, builds the ``K`` queries with
:func:`merge_env.prediction.queries.build_queries` (the one history broadcast over the plans) and returns
the predicted pattern probabilities with the prototypes and their criticalities. It is a pure
function: it reads arrays, never an environment, so nothing is advanced or mutated. With the
probabilities it returns the plans' safety inputs (kinematic clearances and ramp margin,
:mod:`merge_env.prediction.clearances`), so every caller (the closed loop, the envs, the RL
plan-choice env) hands planners the same answer. The environments' ``what_if(host_plans,
predictor)`` methods call it with their ``scene_history()`` and the other merge-lane vehicles.

Nothing here imports :mod:`predictors`: the predictor is any object with
``predict_proba(QueryBatch) -> (N, M)``.

:func:`what_if_batch` answers the query for ``N`` scenes at once (the batched what-if
observations of the vector env, :class:`merge_env.envs.wrappers.VectorWhatIfObservation`, and of
the single env): the candidate plans of all scenes in one
:func:`merge_env.prediction.prototypes.make_host_plans_batch` call, the ``N K`` queries in one
:func:`merge_env.prediction.queries.build_queries` call and one ``predict_proba`` call. With
:attr:`QuerySolver.CLOSED_FORM` no OSQP problem is solved: host plans and prototypes keep the
closed-form QP solution, and prototypes whose closed form violates a bound are flagged
``infeasible`` (with :attr:`QuerySolver.QP` such rows are re-solved with OSQP, one call each, as
:func:`what_if` does).
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from merge_env.config import DEFAULT_TIME, PROB_SUM_TOL, Role, TimeConfig
from merge_env.prediction.clearances import PlanClearances, plan_clearances_scenes
from merge_env.prediction.criticality import DEFAULT_CAP
from merge_env.prediction.host_plans import (
    DEFAULT_HOST_PLAN_CONFIG,
    DEFAULT_PLAN_KINDS,
    HostPlanBatch,
    HostPlanConfig,
    HostPlans,
    PlanKind,
    make_host_plans_batch,
)
from merge_env.prediction.queries import build_queries
from merge_env.road import RoadGeometry
from merge_env.samples import QueryBatch

__all__ = ["ProbabilisticPredictor", "QuerySolver", "WhatIfBatch", "WhatIfResult", "plans_off_road",
           "rows_independent", "what_if", "what_if_batch", "what_if_scenes"]


class QuerySolver(str, enum.Enum):
    """How :func:`what_if_batch` solves the QPs of host plans and prototypes."""

    QP = "qp"
    """Closed form, and OSQP for every row whose closed form violates a bound (exact; the
    values of :func:`what_if`)."""
    CLOSED_FORM = "closed_form"
    """Closed form only: no OSQP call; bound-violating prototypes are flagged ``infeasible``
    (:attr:`merge_env.prediction.prototypes.Solver.CLOSED_FORM_BOUND`)."""



class ProbabilisticPredictor(Protocol):
    """Anything with ``predict_proba(queries) -> (N, M)`` (e.g. a fitted ReactionPredictor)."""

    def predict_proba(self, queries: QueryBatch) -> NDArray[np.float64]:
        """Probabilities ``(N, M)`` of the ``M`` reaction patterns; rows sum to 1."""
        ...


@dataclass(frozen=True, eq=False)
class WhatIfResult:
    """Answer to a what-if query over K candidate host plans.

    Attributes:
        probs: ``(K, M)`` probability of each target reaction pattern under each plan.
        prototypes: ``(K, M, T, 2)`` prototype trajectories of the target, ``(x, y)`` of its
            front centre [m] at frames ``k+1..k+T`` (prototypes are longitudinal; ``y`` is the
            target's current lateral position).
        criticality: ``(K, M)`` Cr_j = 1/TTC to the plan's merging point [1/s], capped; the cap
            for every pattern of a plan that leaves the road (:func:`plans_off_road`), so it
            never looks safest.
        infeasible: ``(K, M)`` True where a prototype's QP needed slack.
        pattern_names: the M pattern names, least to most aggressive.
        plan_names: the K plan names.
        queries: the :class:`QueryBatch` given to the predictor (one query per plan).
        front_clearance, target_clearance, traffic_clearance, ramp_margin: the plans' safety
            inputs (:func:`merge_env.prediction.clearances.plan_clearances`: ``(K,)``,
            ``(K, M)``, ``(K,)`` or ``None`` when the other merge-lane vehicles were not given,
            ``(K,)`` [m]), which :meth:`eval.planners.WhatIfAnswer.from_result` hands to planners.
    """

    probs: NDArray[np.float64]
    prototypes: NDArray[np.float64]
    criticality: NDArray[np.float64]
    infeasible: NDArray[np.bool_]
    pattern_names: tuple[str, ...]
    plan_names: tuple[str, ...]
    queries: QueryBatch
    front_clearance: NDArray[np.float64] | None = None
    target_clearance: NDArray[np.float64] | None = None
    traffic_clearance: NDArray[np.float64] | None = None
    ramp_margin: NDArray[np.float64] | None = None

    def clearances(self) -> PlanClearances:
        """The safety inputs as a :class:`~merge_env.prediction.clearances.PlanClearances`."""
        if self.front_clearance is None or self.target_clearance is None or self.ramp_margin is None:
            raise ValueError("WhatIfResult: built without its clearances (use what_if)")
        return PlanClearances(self.front_clearance, self.target_clearance, self.traffic_clearance,
                              self.ramp_margin)

    @property
    def n_plans(self) -> int:
        """Number of plans K."""
        return int(self.probs.shape[0])

    def expected_criticality(self) -> NDArray[np.float64]:
        """``(K,)`` probability-weighted criticality of each plan [1/s]."""
        return np.sum(self.probs * self.criticality, axis=1)

    def most_likely(self) -> tuple[str, ...]:
        """The most likely pattern name under each plan."""
        return tuple(self.pattern_names[j] for j in np.argmax(self.probs, axis=1))


def plans_off_road(plans: ArrayLike, dims: ArrayLike, road: RoadGeometry) -> NDArray[np.bool_]:
    """``(K,)`` True for host plans whose body leaves the road laterally at some step (past the
    left edge, or beyond the ramp's outer edge, which tapers to the merge line after
    ``ramp_end``: :meth:`~merge_env.road.RoadGeometry.body_on_road`).

    Args:
        plans: ``(K, T, 2)`` host front ``(x, y)`` [m]. dims: ``(3, 2)`` body sizes [m] (row 0
            the host's). road: geometry. Leading batch axes (``(N, K, T, 2)`` plans with
            ``(N, 3, 2)`` dims: ``(N, K)``) give one scene's answer per row.
    """
    p = np.asarray(plans, dtype=np.float64)
    host = np.asarray(dims, dtype=np.float64)[..., Role.HOST, :]
    length, width = host[..., 0, None, None], host[..., 1, None, None]
    return ~np.all(road.body_on_road(p[..., 0], p[..., 1], length, width), axis=-1)


def what_if(
    history: ArrayLike,
    dims: ArrayLike,
    host_plans: HostPlans | ArrayLike,
    predictor: ProbabilisticPredictor,
    road: RoadGeometry,
    proto_cfg: Any = None,
    time: TimeConfig = DEFAULT_TIME,
    plan_names: Sequence[str] | None = None,
    *,
    others: ArrayLike | None = None,
) -> WhatIfResult:
    """Predict the target's reaction to each of K candidate host plans from the current scene.

    Args:
        history: ``(3, H1, 4)`` states ``(x, y, v, a)`` of host, target, front at frames
            ``k-H..k`` (current frame last).
        dims: ``(3, 2)`` body ``(length, width)`` of host, target, front [m].
        host_plans: the :class:`~merge_env.prediction.prototypes.HostPlans` of
            :func:`~merge_env.prediction.prototypes.make_host_plans` (the answer keeps their
            names and order), or bare ``(K, T, 2)`` host front ``(x, y)`` at frames
            ``k+1..k+T`` [m] (a single ``(T, 2)`` plan is taken as K = 1).
        predictor: a fitted predictor (``predict_proba(QueryBatch) -> (K, M)``).
        road: road geometry.
        proto_cfg: :class:`merge_env.prediction.prototypes.PrototypeConfig` (default: the default patterns).
        time: time configuration (``T`` must match the plans).
        plan_names: K names of bare plans (default ``plan_0 .. plan_{K-1}``: unnamed plans,
            which a planner that picks by plan kind refuses); for :class:`HostPlans` their
            names (a different list is an error).
        others: ``(V', 3)`` ``(x, v, length)`` of the merge-lane vehicles other than host and
            target (:func:`merge_env.prediction.clearances.merge_lane_others`; the envs'
            ``what_if`` pass their scene's) for the traffic clearance; ``None``: not known.

    Returns:
        A :class:`WhatIfResult` with the plans' clearances and ramp margin.

    Raises:
        ValueError: inconsistent shapes, non-finite values, or a predictor output that is not
            ``(K, M)`` probabilities.
    """

    hist = np.asarray(history, dtype=np.float64)
    dims_a = np.asarray(dims, dtype=np.float64)
    if isinstance(host_plans, HostPlans):
        if plan_names is not None and tuple(map(str, plan_names)) != host_plans.names:
            raise ValueError(
                f"what_if: plan_names {list(plan_names)} differ from the plans' own names "
                f"{list(host_plans.names)}"
            )
        plan_names = host_plans.names
        plans = host_plans.plans
    else:
        plans = np.asarray(host_plans, dtype=np.float64)
    if hist.ndim != 3 or hist.shape[0] != 3 or hist.shape[2] != 4:
        raise ValueError(f"what_if: history must be (3, H1, 4), got {hist.shape}")
    if dims_a.shape != (3, 2):
        raise ValueError(f"what_if: dims must be (3, 2), got {dims_a.shape}")
    if plans.ndim == 2:
        plans = plans[None]
    if plans.ndim != 3 or plans.shape[2] != 2 or plans.shape[0] < 1:
        raise ValueError(f"what_if: host_plans must be (K, T, 2) with K >= 1, got {plans.shape}")
    if plans.shape[1] != time.horizon_steps:
        raise ValueError(
            f"what_if: host_plans have {plans.shape[1]} steps, the horizon has {time.horizon_steps}"
        )
    for name, arr in (("history", hist), ("dims", dims_a), ("host_plans", plans)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"what_if: {name} contains non-finite values")
    if not callable(getattr(predictor, "predict_proba", None)):
        raise ValueError(f"what_if: predictor {type(predictor).__name__} has no predict_proba")
    k = plans.shape[0]
    names = tuple(f"plan_{i}" for i in range(k)) if plan_names is None else tuple(map(str, plan_names))
    if len(names) != k:
        raise ValueError(f"what_if: {len(names)} plan names for {k} plans")

    return _scene_answers(hist[None], dims_a[None], plans[None], names, predictor, road, proto_cfg,
                          time, [others])[0]


def what_if_scenes(
    histories: ArrayLike,
    dims: ArrayLike,
    host_plans: HostPlanBatch,
    predictor: ProbabilisticPredictor,
    road: RoadGeometry,
    time: TimeConfig = DEFAULT_TIME,
    *,
    others: Sequence[ArrayLike | None],
) -> list[WhatIfResult]:
    """:func:`what_if` for ``N`` scenes at once: entry ``i`` equals ``what_if(histories[i],
    dims[i], host_plans.scene(i), predictor, road, None, time, others=others[i])``, with its
    clearances (the batched closed loop, :func:`eval.closed_loop.run_episodes`).

    The ``N K`` queries are built in one :func:`merge_env.prediction.queries.build_queries` call
    (row by row the same values); the predictor is asked once per scene, with that scene's ``K``
    queries, so its answer is the one :func:`what_if` gets whatever the other scenes are; a
    predictor that keeps the batch contract (:func:`rows_independent`: its rows do not depend
    on their batch) is asked once for all ``N K`` queries, which gives the same answers.

    Args:
        histories: ``(N, 3, H1, 4)``; dims: ``(N, 3, 2)``; host_plans: the scenes' plans
            (:func:`merge_env.prediction.prototypes.make_host_plans_batch`); others: per scene
            ``(V', 3)`` or ``None`` (see :func:`what_if`).

    Raises:
        ValueError: as :func:`what_if`.
    """
    hist = np.asarray(histories, dtype=np.float64)
    dims_a = np.asarray(dims, dtype=np.float64)
    plans = host_plans.plans
    n = plans.shape[0]
    if hist.shape[:2] != (n, 3) or hist.ndim != 4 or dims_a.shape != (n, 3, 2) or len(others) != n:
        raise ValueError(f"what_if_scenes: histories {hist.shape}, dims {dims_a.shape} and "
                         f"{len(others)} others do not fit {n} scenes")
    if plans.shape[2] != time.horizon_steps:
        raise ValueError(f"what_if_scenes: host_plans have {plans.shape[2]} steps, the horizon has {time.horizon_steps}")
    for name, arr in (("histories", hist), ("dims", dims_a), ("host_plans", plans)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"what_if_scenes: {name} contains non-finite values")
    if not callable(getattr(predictor, "predict_proba", None)):
        raise ValueError(f"what_if_scenes: predictor {type(predictor).__name__} has no predict_proba")
    return _scene_answers(hist, dims_a, plans, host_plans.names, predictor, road, None, time, others)


def _scene_answers(hist: NDArray[np.float64], dims_a: NDArray[np.float64], plans: NDArray[np.float64],
                   names: tuple[str, ...], predictor: ProbabilisticPredictor, road: RoadGeometry,
                   proto_cfg: Any, time: TimeConfig, others: Sequence[ArrayLike | None]) -> list[WhatIfResult]:
    """The answers of ``N`` scenes ``hist (N, 3, H1, 4)``, ``dims_a (N, 3, 2)``, ``plans (N, K,
    T, 2)``: the queries of all scenes built at once, the predictor asked per scene, clearances
    and the off-road criticality cap per scene (checked inputs)."""
    n, k = plans.shape[:2]
    queries = build_queries(
        np.repeat(hist, k, axis=0) if n > 1 else np.broadcast_to(hist[0], (k, *hist.shape[1:])),
        np.repeat(dims_a, k, axis=0) if n > 1 else np.broadcast_to(dims_a[0], (k, 3, 2)),
        plans.reshape(n * k, *plans.shape[2:]),
        road,
        proto_cfg,
        time,
    )
    protos_x = queries.prototypes.reshape(n, k, *queries.prototypes.shape[1:])
    cls = plan_clearances_scenes(plans, hist, dims_a, protos_x, road, time.dt, others)
    off_road = plans_off_road(plans, dims_a, road)  # (N, K)
    if n == 1:
        probs = _checked_probs(predictor, queries, "what_if", names)
        crit = np.array(queries.criticality)
        crit[off_road[0]] = DEFAULT_CAP  # leaving the road is never safe
        return [_result(probs, queries, hist[0, Role.TARGET, -1, 1], names, crit, cls[0])]
    # the read-only arrays of every scene's result made at once, each result holding its rows
    crit_all = np.array(queries.criticality)
    crit_all[off_road.reshape(-1)] = DEFAULT_CAP  # leaving the road is never safe
    protos_all = _with_target_y(queries.prototypes, np.repeat(hist[:, Role.TARGET, -1, 1], k))
    infeasible_all = np.array(queries.infeasible)
    for arr in (crit_all, protos_all, infeasible_all):
        arr.setflags(write=False)
    probs_all = _rows_independent_probs(predictor, queries)
    out = []
    for i in range(n):
        rows = slice(i * k, (i + 1) * k)
        q = queries.subset(rows)
        probs = probs_all[rows] if probs_all is not None else _checked_probs(predictor, q, "what_if", names)
        out.append(_result(probs, q, 0.0, names, crit_all[rows], cls[i], prototypes=protos_all[rows],
                           infeasible=infeasible_all[rows]))
    return out


def _with_target_y(prototypes_x: NDArray[np.float64], target_y: Any) -> NDArray[np.float64]:
    """``(..., M, T, 2)`` prototypes ``(x, y)`` of ``prototypes_x (..., M, T)`` [m], the target
    keeping its lateral position ``target_y`` (a number, or one per leading row) [m]."""
    y = np.asarray(target_y, dtype=np.float64)
    y = np.broadcast_to(y.reshape(y.shape + (1,) * (prototypes_x.ndim - y.ndim)), prototypes_x.shape)
    return np.stack([prototypes_x, y], axis=-1)


def rows_independent(predictor: Any) -> bool:
    """Whether ``predictor`` keeps the batch contract of
    :attr:`predictors.base.ReactionPredictor.rows_independent` (each row of its answer depends
    on that row's query alone): its class attribute ``rows_independent`` is ``True``."""
    return getattr(type(predictor), "rows_independent", False) is True


def _rows_independent_probs(predictor: ProbabilisticPredictor, queries: QueryBatch) -> NDArray[np.float64] | None:
    """The probabilities of every scene's queries from one ``predict_proba`` call, when the
    predictor's rows do not depend on their batch (:func:`rows_independent`) and the answer
    is valid; ``None`` otherwise (the caller asks per scene, which also names a bad row)."""
    if not rows_independent(predictor):
        return None
    probs = np.asarray(predictor.predict_proba(queries), dtype=np.float64)
    try:  # the one check of a predictor's answer; the per-scene path raises its error again
        return _check_probs(probs, queries, "what_if")
    except ValueError:
        return None


def _checked_probs(predictor: ProbabilisticPredictor, queries: QueryBatch, who: str,
                   names: Sequence[str] | None = None) -> NDArray[np.float64]:
    """``predictor.predict_proba(queries)``, checked to be ``(N, M)`` probabilities whose rows
    sum to 1 (within ``PROB_SUM_TOL``; ``names`` name the rows in the error)."""
    return _check_probs(np.asarray(predictor.predict_proba(queries), dtype=np.float64), queries, who, names)


def _check_probs(probs: NDArray[np.float64], queries: QueryBatch, who: str,
                 names: Sequence[str] | None = None) -> NDArray[np.float64]:
    """``probs``, checked to be ``(N, M)`` probabilities of ``queries`` (see :func:`_checked_probs`)."""
    n, m = len(queries), queries.n_patterns
    if probs.shape != (n, m) or not np.all(np.isfinite(probs)) or np.any(probs < 0):
        raise ValueError(f"{who}: predictor returned {probs.shape} values, expected ({n}, {m}) probabilities")
    dev = np.abs(probs.sum(axis=1) - 1.0)
    if np.any(dev > PROB_SUM_TOL):
        row = int(np.argmax(dev))
        plan = f" (plan {names[row]!r})" if names is not None else ""
        raise ValueError(f"{who}: predictor's row {row}{plan} sums to "
                         f"{probs[row].sum():.6g}, not 1 (tolerance {PROB_SUM_TOL})")
    return probs


def _result(probs: NDArray[np.float64], queries: QueryBatch, target_y: float,
            names: tuple[str, ...], criticality: NDArray[np.float64] | None = None,
            clearances: PlanClearances | None = None, *, prototypes: NDArray[np.float64] | None = None,
            infeasible: NDArray[np.bool_] | None = None) -> WhatIfResult:
    """The read-only :class:`WhatIfResult` of one scene's ``K`` queries and their probabilities;
    ``criticality`` replaces the queries' own (:func:`what_if`: off-road plans capped),
    ``clearances`` are the plans' safety inputs (a :class:`WhatIfBatch` scene has none).
    ``prototypes`` (with ``target_y`` then unused) and ``infeasible``, when given, are read-only
    arrays of this scene made already (rows of the batch's, :func:`what_if_scenes`), taken as
    they are, with ``criticality``."""
    if prototypes is None:
        protos = _with_target_y(queries.prototypes, target_y)
        crit = np.array(queries.criticality if criticality is None else criticality)
        infeasible = np.array(queries.infeasible)
    else:
        protos, crit = prototypes, criticality
        assert crit is not None and infeasible is not None
    out = [np.array(probs), protos, crit, infeasible]
    cl = clearances
    safety = [None] * 4 if cl is None else [cl.front_clearance, cl.target_clearance,
                                            cl.traffic_clearance, cl.ramp_margin]
    for arr in (*out, *safety):
        if arr is not None and arr.flags.writeable:
            arr.setflags(write=False)
    return WhatIfResult(
        probs=out[0],
        prototypes=out[1],
        criticality=out[2],
        infeasible=out[3],
        pattern_names=tuple(queries.pattern_names),
        plan_names=names,
        queries=queries,
        front_clearance=safety[0],
        target_clearance=safety[1],
        traffic_clearance=safety[2],
        ramp_margin=safety[3],
    )


@dataclass(frozen=True, eq=False)
class WhatIfBatch:
    """Answers of :func:`what_if_batch` for ``N`` scenes and the same ``K`` plan kinds.

    Attributes:
        probs: ``(N, K, M)`` probability of each target reaction pattern under each plan.
        plans: the candidate host plans (``plans.plans``: ``(N, K, T, 2)``).
        queries: the ``N K`` queries given to the predictor (scene-major: row ``i K + k`` is
            plan ``k`` of scene ``i``).
    """

    probs: NDArray[np.float64]
    plans: HostPlanBatch
    queries: QueryBatch

    def scene(self, i: int) -> WhatIfResult:
        """Scene ``i``'s answer as a :class:`WhatIfResult` (what :func:`what_if` returns)."""
        k = self.probs.shape[1]
        q = self.queries.subset(slice(i * k, (i + 1) * k))
        return _result(self.probs[i], q, float(q.history[0, Role.TARGET, -1, 1]), self.plans.names)


def what_if_batch(
    histories: ArrayLike,
    dims: ArrayLike,
    predictor: ProbabilisticPredictor,
    road: RoadGeometry,
    kinds: Sequence[str | PlanKind] = DEFAULT_PLAN_KINDS,
    time: TimeConfig = DEFAULT_TIME,
    proto_cfg: Any = None,
    plan_config: HostPlanConfig = DEFAULT_HOST_PLAN_CONFIG,
    solver: QuerySolver | str = QuerySolver.CLOSED_FORM,
) -> WhatIfBatch:
    """What-if answers for ``N`` scenes at once: each scene's candidate plans of ``kinds``
    (:func:`merge_env.prediction.prototypes.make_host_plans_batch`), their queries and one
    batched ``predict_proba`` call (module docstring).

    Args:
        histories: ``(N, 3, H1, 4)`` states ``(x, y, v, a)`` of host, target, front at frames
            ``k-H..k`` of each scene (current frame last).
        dims: ``(N, 3, 2)`` body ``(length, width)`` of host, target, front [m].
        predictor: a fitted predictor (``predict_proba(QueryBatch) -> (N K, M)``).
        road: road geometry. kinds: plan kinds (they come out least to most progressive).
        time: time configuration. proto_cfg: prototype configuration (default patterns).
        plan_config: shape of the host plans.
        solver: :class:`QuerySolver` (default ``CLOSED_FORM``: no OSQP call).

    Returns:
        A :class:`WhatIfBatch`.

    Raises:
        ValueError: inconsistent shapes, an unknown solver, or a predictor output that is not
            ``(N K, M)`` probabilities.
    """
    try:
        mode = QuerySolver(solver)
    except ValueError:
        raise ValueError(f"what_if_batch.solver: must be one of {[s.value for s in QuerySolver]}, "
                         f"got {solver!r}") from None
    use_osqp = mode is QuerySolver.QP
    hist = np.asarray(histories, dtype=np.float64)
    dims_a = np.asarray(dims, dtype=np.float64)
    plans = make_host_plans_batch(hist, dims_a, road, kinds, time, plan_config, use_osqp=use_osqp)
    n, k = plans.plans.shape[:2]
    queries = build_queries(np.repeat(hist, k, axis=0), np.repeat(dims_a, k, axis=0),
                            plans.plans.reshape(n * k, *plans.plans.shape[2:]), road, proto_cfg, time,
                            use_osqp=use_osqp)
    probs = _checked_probs(predictor, queries, "what_if_batch")
    return WhatIfBatch(probs.reshape(n, k, -1), plans, queries)
