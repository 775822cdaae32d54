"""Host planners for closed-loop testing: the interface, a registry and the baselines.

A planner is asked, at every decision instant, to choose one of ``K`` candidate host plans. It
sees a :class:`PlannerObservation` (a small state summary of host, target and front) and a
:class:`WhatIfAnswer` for its candidate plans: the probabilities ``P (K, M)`` of the ``M`` target
reaction patterns under each plan and their criticalities ``Cr (K, M)`` [1/s]. Plans are named
by their :class:`~merge_env.prediction.prototypes.PlanKind` (one enum for the whole package) and
the closed loop passes them in its order, **least to most progressive**
(:func:`merge_env.prediction.prototypes.make_host_plans`; the default set is
``abort < wait < merge_behind < merge_ahead``, :data:`PLAN_PROGRESSIVENESS`), so a planner
choosing a lower index than another made the *less aggressive* decision. The built-in planners
pick by kind and rank (:meth:`WhatIfAnswer.index_of`, :meth:`WhatIfAnswer.ranks`), and refuse
unnamed plans (``plan_0 ..``) rather than guess. Patterns are ordered from least to most
aggressive (``yield_strong .. pass_strong``).

Built-in planners (:func:`make`, :func:`available`; plug-ins come through the entry-point group
``mergebench.planners`` or as ``module:Class``, contract in ``docs/plugins.md``):

============  ==================================================================================
gap           :class:`GapAcceptancePlanner`: a gap-acceptance rule; ignores the predictions.
risk          :class:`RiskPlanner`: the most progressive plan whose expected criticality
              ``sum_j P_kj Cr_kj`` stays below a threshold.
risk_bounded  :class:`RiskBoundedPlanner` (the reference planner): the most progressive plan
              whose predicted probability of an unsafe outcome (criticality-weighted, all
              merge-lane traffic) stays below a bound, else the least progressive safe plan.
yield_gate    :class:`YieldGatePlanner`: merges ahead only when the target is predicted to
              yield (and the plan is clear of the traffic, the front vehicle and the road).
============  ==================================================================================

Every planner is a pure decision rule: the same observation and answer give the same index
(planners hold no random state; :meth:`Planner.reset` is called at each episode start for the
ones that keep memory, e.g. the RL policy adapter in :mod:`eval.rl`).
"""

from __future__ import annotations

import functools
import importlib
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from merge_env.config import Role
from merge_env.plugins import Registry, constructor_params

# the plan-level safety inputs live with the what-if query that computes them (one decision
# core); re-exported here, where planners have always found them
from merge_env.prediction.clearances import (
    front_clearance,
    merge_lane_overlap,
    ramp_margin,
    target_clearance,
    traffic_clearance,
)
from merge_env.prediction.host_plans import PlanKind, plan_order
from merge_env.road import RoadGeometry

__all__ = [
    "AHEAD_KINDS",
    "ENTRY_POINT_GROUP",
    "PLAN_PROGRESSIVENESS",
    "Decision",
    "GapAcceptancePlanner",
    "PlanKind",
    "Planner",
    "PlannerObservation",
    "RiskBoundedPlanner",
    "RiskPlanner",
    "TrustingPlanner",
    "WhatIfAnswer",
    "YieldGatePlanner",
    "available",
    "check_planner_class",
    "expected_criticality",
    "front_clearance",
    "get_factory",
    "make",
    "merge_lane_overlap",
    "oracle_probs",
    "order_plans",
    "ramp_margin",
    "register",
    "target_clearance",
    "traffic_clearance",
    "unregister",
    "yield_mask",
]


PLAN_PROGRESSIVENESS: dict[str, int] = {k.value: k.rank for k in PlanKind}
"""Rank of each plan kind, least to most progressive (aggressive toward the target), from the
declaration order of :class:`merge_env.prediction.prototypes.PlanKind`: braking back into the
ramp, keeping the ramp lane, slotting in behind the target, changing lane at the current speed,
accelerating to merge ahead of the target."""


def order_plans(names: Sequence[str]) -> NDArray[np.int64]:
    """Permutation sorting plan names from least to most progressive.

    The same order as :func:`merge_env.prediction.prototypes.plan_order` (which it calls).

    Args:
        names: ``K`` plan names, each a :class:`PlanKind` value.

    Returns:
        ``(K,)`` int64 indices ``idx`` such that ``names[idx]`` is ordered by
        :data:`PLAN_PROGRESSIVENESS` (stable).

    Raises:
        ValueError: unknown or duplicated plan names.
    """
    try:
        return plan_order(names)
    except ValueError as exc:
        raise ValueError(f"order_plans: {exc}") from None


def yield_mask(pattern_names: Sequence[str]) -> NDArray[np.bool_]:
    """``(M,)`` True for the patterns in which the target lets the host in (``yield*`` names)."""
    return np.array([str(p).startswith("yield") for p in pattern_names], dtype=bool)


_CLEARANCES = ("front_clearance", "target_clearance", "traffic_clearance", "ramp_margin")
"""The safety inputs of a :class:`WhatIfAnswer` (:class:`merge_env.prediction.clearances.PlanClearances`)."""


_SUM_TOL = 1e-6 + 1e-5
"""Tolerance of a :class:`WhatIfAnswer`'s row sums about 1 (``np.allclose``'s ``atol=1e-6`` and
default ``rtol=1e-5`` at 1, written out: the check runs twice per closed-loop decision)."""


# ----------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class PlannerObservation:
    """State summary a planner sees at a decision instant (SI units, road frame).

    Attributes:
        time: time since the episode start [s].
        host_x, host_y, host_v: host front-centre position [m] and speed [m/s].
        target_x, target_v: target front position [m] and speed [m/s].
        front_x, front_v: front vehicle's front position [m] and speed [m/s].
        host_length, target_length, front_length: body lengths [m].
        lag_gap: host rear minus target front [m] (> 0: the host is ahead of the target).
        lead_gap: front rear minus host front [m] (> 0: room ahead of the host).
        behind_gap: target rear minus host front [m] (> 0: the target is fully ahead).
        dist_to_ramp_end: remaining full-width ramp length ahead of the host [m].
        in_merge_lane: whether the host's front centre is in the merge lane.
    """

    time: float
    host_x: float
    host_y: float
    host_v: float
    target_x: float
    target_v: float
    front_x: float
    front_v: float
    host_length: float
    target_length: float
    front_length: float
    lag_gap: float
    lead_gap: float
    behind_gap: float
    dist_to_ramp_end: float
    in_merge_lane: bool

    @classmethod
    def from_scene(
        cls, history: ArrayLike, dims: ArrayLike, road: RoadGeometry, time: float = 0.0
    ) -> PlannerObservation:
        """Summarise a scene.

        Args:
            history: ``(3, H1, 4)`` host/target/front ``(x, y, v, a)``, current frame last.
            dims: ``(3, 2)`` body ``(length, width)`` of host, target, front [m].
            road: road geometry.
            time: time since the episode start [s].

        Raises:
            ValueError: wrong shapes or non-finite values.
        """
        h = np.asarray(history, dtype=np.float64)
        d = np.asarray(dims, dtype=np.float64)
        if h.ndim != 3 or h.shape[0] != 3 or h.shape[2] != 4 or h.shape[1] < 1:
            raise ValueError(f"PlannerObservation.history: expected (3, H1, 4), got {h.shape}")
        if d.shape != (3, 2):
            raise ValueError(f"PlannerObservation.dims: expected (3, 2), got {d.shape}")
        return cls.from_scenes(h[None], d[None], road, [time])[0]

    @classmethod
    def from_scenes(
        cls, histories: ArrayLike, dims: ArrayLike, road: RoadGeometry, times: Sequence[float]
    ) -> list[PlannerObservation]:
        """:meth:`from_scene` of ``N`` scenes at once (the road's lanes and ramp end looked up
        for all together; entry ``i`` equals ``from_scene(histories[i], dims[i], road, times[i])``).

        Args:
            histories: ``(N, 3, H1, 4)``. dims: ``(N, 3, 2)`` [m]. road: road geometry.
            times: ``N`` times since the episode starts [s].

        Raises:
            ValueError: wrong shapes or non-finite values.
        """
        h = np.asarray(histories, dtype=np.float64)
        d = np.asarray(dims, dtype=np.float64)
        if h.ndim != 4 or h.shape[1] != 3 or h.shape[3] != 4 or h.shape[2] < 1:
            raise ValueError(f"PlannerObservation.from_scenes: histories must be (N, 3, H1, 4), got {h.shape}")
        n = h.shape[0]
        if d.shape != (n, 3, 2) or len(times) != n:
            raise ValueError(f"PlannerObservation.from_scenes: dims {d.shape} and {len(times)} times "
                             f"for {n} scenes")
        if not (np.isfinite(h).all() and np.isfinite(d).all()):
            raise ValueError("PlannerObservation: history and dims must be finite")
        cur = h[:, :, -1]  # (N, 3, 4)
        host_x, host_y = cur[:, Role.HOST, 0], cur[:, Role.HOST, 1]
        dist = road.distance_to_ramp_end(host_x).tolist()
        in_lane = (road.lane_of(host_x, host_y) == road.merge_lane).tolist()
        rows, lengths = cur.tolist(), d[:, :, 0].tolist()
        out = []
        for i in range(n):
            row = rows[i]
            hx, hy, hv = row[Role.HOST][:3]
            tx, tv = row[Role.TARGET][0], row[Role.TARGET][2]
            fx, fv = row[Role.FRONT][0], row[Role.FRONT][2]
            lh, lt, lf = lengths[i]
            out.append(cls(
                time=float(times[i]),
                host_x=hx, host_y=hy, host_v=hv,
                target_x=tx, target_v=tv,
                front_x=fx, front_v=fv,
                host_length=lh, target_length=lt, front_length=lf,
                lag_gap=(hx - lh) - tx,
                lead_gap=(fx - lf) - hx,
                behind_gap=(tx - lt) - hx,
                dist_to_ramp_end=dist[i],
                in_merge_lane=bool(in_lane[i]),
            ))  # fmt: skip
        return out

    def as_dict(self) -> dict[str, float | bool]:
        """The fields by name, in order (``dataclasses.asdict`` of these scalar fields, without
        its deep copy: the decision record's ``state``)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def as_vector(self) -> NDArray[np.float32]:
        """``(8,)`` float32 features for learned policies: speeds and gaps, scaled to ~unit range."""
        return np.array(
            [
                self.host_v / 10.0, self.target_v / 10.0, self.front_v / 10.0,
                np.clip(self.lag_gap / 20.0, -5, 5), np.clip(self.lead_gap / 20.0, -5, 5),
                np.clip(self.behind_gap / 20.0, -5, 5), np.clip(self.dist_to_ramp_end / 100.0, -5, 5),
                float(self.in_merge_lane),
            ],
            dtype=np.float32,
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class WhatIfAnswer:
    """What a planner learns about its candidate plans.

    Attributes:
        probs: ``(K, M)`` predicted probability of each target pattern under each plan; rows
            non-negative and summing to 1.
        criticality: ``(K, M)`` Cr of each prototype under each plan [1/s].
        plan_names: the ``K`` plan names (:class:`PlanKind` values for the built-in planners,
            which pick plans by kind and rank them by :attr:`PlanKind.rank`, so the row order
            does not matter to them; other names are allowed, but asking for the kinds of such
            unnamed plans, :meth:`plan_kinds`, is an error).
        pattern_names: the ``M`` pattern names, least to most aggressive.
        front_clearance: optional ``(K,)`` smallest bumper gap [m] between the host's front and
            the rear of the target's front vehicle (extrapolated at constant velocity) while the
            host's body overlaps the merge lane along each plan (``inf`` if it never does): a
            kinematic check that does not depend on any prediction. ``None``: not known.
        target_clearance: optional ``(K, M)`` smallest bumper gap [m] between the host's and the
            target's bodies (either order) along each plan against each target prototype, over
            the steps at which the host's body overlaps the merge lane (``inf`` if it never
            does; negative: the bodies overlap longitudinally while the host is in the lane),
            :func:`target_clearance`. It reads the prototypes, not the probabilities.
        traffic_clearance: optional ``(K,)`` the same gap to every other vehicle in the merge
            lane but the target (the target's followers, its front), each extrapolated at
            constant speed, :func:`traffic_clearance`.
        ramp_margin: optional ``(K,)`` smallest room [m] left before the ramp end, after a stop
            at a firm deceleration, while the host's front centre is still outside the merge lane
            along each plan (:func:`ramp_margin`; ``inf`` once in the lane from the first step).
    """

    probs: NDArray[np.float64]
    criticality: NDArray[np.float64]
    plan_names: tuple[str, ...]
    pattern_names: tuple[str, ...]
    front_clearance: NDArray[np.float64] | None = None
    target_clearance: NDArray[np.float64] | None = None
    traffic_clearance: NDArray[np.float64] | None = None
    ramp_margin: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        p = np.array(self.probs, dtype=np.float64, copy=True)
        c = np.array(self.criticality, dtype=np.float64, copy=True)
        object.__setattr__(self, "plan_names", tuple(str(n) for n in self.plan_names))
        object.__setattr__(self, "pattern_names", tuple(str(n) for n in self.pattern_names))
        k, m = len(self.plan_names), len(self.pattern_names)
        if p.shape != (k, m):
            raise ValueError(f"WhatIfAnswer.probs: expected shape ({k}, {m}), got {p.shape}")
        if c.shape != (k, m):
            raise ValueError(f"WhatIfAnswer.criticality: expected shape ({k}, {m}), got {c.shape}")
        if k < 1 or m < 2:
            raise ValueError(f"WhatIfAnswer: needs K >= 1 plans and M >= 2 patterns, got {k}, {m}")
        if not (np.isfinite(p).all() and np.isfinite(c).all()):
            raise ValueError("WhatIfAnswer: probs and criticality must be finite")
        if np.any(p < -1e-12) or np.any(np.abs(p.sum(axis=1) - 1.0) > _SUM_TOL):
            raise ValueError("WhatIfAnswer.probs: rows must be non-negative and sum to 1")
        if np.any(c < 0):
            raise ValueError("WhatIfAnswer.criticality: must be non-negative [1/s]")
        p.setflags(write=False)
        c.setflags(write=False)
        object.__setattr__(self, "probs", p)
        object.__setattr__(self, "criticality", c)
        if self.front_clearance is not None:
            fc = np.array(self.front_clearance, dtype=np.float64, copy=True)
            if fc.shape != (k,) or np.isnan(fc).any():
                raise ValueError(f"WhatIfAnswer.front_clearance: expected ({k},) numbers, got {fc.shape}")
            fc.setflags(write=False)
            object.__setattr__(self, "front_clearance", fc)
        for name, shape in (("target_clearance", (k, m)), ("traffic_clearance", (k,)), ("ramp_margin", (k,))):
            val = getattr(self, name)
            if val is None:
                continue
            arr = np.array(val, dtype=np.float64, copy=True)
            if arr.shape != shape or np.isnan(arr).any():
                raise ValueError(f"WhatIfAnswer.{name}: expected {shape} numbers, got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def clear_of_front(self, min_gap: float) -> NDArray[np.bool_]:
        """``(K,)`` plans whose front clearance is at least ``min_gap`` [m] (all, if unknown)."""
        if self.front_clearance is None:
            return np.ones(self.n_plans, dtype=bool)
        return self.front_clearance >= min_gap

    def can_stop_before_ramp_end(self, min_margin: float = 0.0) -> NDArray[np.bool_]:
        """``(K,)`` plans whose ramp margin is at least ``min_margin`` [m] (all, if unknown)."""
        if self.ramp_margin is None:
            return np.ones(self.n_plans, dtype=bool)
        return self.ramp_margin >= min_margin

    def enters_merge_lane(self) -> NDArray[np.bool_]:
        """``(K,)`` plans along which the host's body enters the merge lane within the horizon
        (a finite :attr:`front_clearance`; all, if unknown). A merge plan whose lane change
        cannot start safely within the horizon stays in its lane and does not."""
        if self.front_clearance is None:
            return np.ones(self.n_plans, dtype=bool)
        return np.isfinite(self.front_clearance)

    def clear_of_traffic(self, min_gap: float) -> NDArray[np.bool_]:
        """``(K,)`` plans whose traffic clearance is at least ``min_gap`` [m] (all, if unknown)."""
        if self.traffic_clearance is None:
            return np.ones(self.n_plans, dtype=bool)
        return self.traffic_clearance >= min_gap

    def conflict_probability(self, min_gap: float) -> NDArray[np.float64]:
        """``(K,)`` predicted probability that the target's reaction leaves less than
        ``min_gap`` [m] between the bodies while the host is in the merge lane,
        ``sum_j P_kj [target_clearance_kj < min_gap]`` (zeros if the clearance is unknown)."""
        if self.target_clearance is None:
            return np.zeros(self.n_plans)
        return np.einsum("km,km->k", self.probs, (self.target_clearance < min_gap).astype(np.float64))

    @classmethod
    def from_result(cls, result: Any, **clearances: ArrayLike | None) -> WhatIfAnswer:
        """From any object with ``probs``, ``criticality``, ``plan_names``, ``pattern_names``
        (e.g. :class:`merge_env.prediction.whatif.WhatIfResult`), with the safety inputs it
        carries (its attributes ``front_clearance``, ``target_clearance``,
        ``traffic_clearance``, ``ramp_margin``, as :func:`merge_env.prediction.whatif.what_if`
        computes them); ``clearances`` given by name replace the result's."""
        carried = {name: getattr(result, name, None) for name in _CLEARANCES}
        carried.update(clearances)
        return cls(result.probs, result.criticality, tuple(result.plan_names),
                   tuple(result.pattern_names), **carried)

    @classmethod
    def of_checked(
        cls,
        probs: NDArray[np.float64],
        criticality: NDArray[np.float64],
        plan_names: tuple[str, ...],
        pattern_names: tuple[str, ...],
        **clearances: NDArray[np.float64] | None,
    ) -> WhatIfAnswer:
        """An answer from inputs that are already what the constructor would make of them:
        read-only ``float64`` arrays of the shapes of the attributes (``probs`` checked rows,
        e.g. a :class:`merge_env.prediction.whatif.WhatIfResult`'s, whose predictor output
        :func:`~merge_env.prediction.whatif.what_if` checked), names as tuples of ``str``;
        neither copied nor checked again (the closed loop builds two answers per decision).
        Anything else: use the constructor."""
        obj = object.__new__(cls)
        for name, val in (("probs", probs), ("criticality", criticality), ("plan_names", plan_names),
                          ("pattern_names", pattern_names)):
            object.__setattr__(obj, name, val)
        for name in _CLEARANCES:
            object.__setattr__(obj, name, clearances.pop(name, None))
        if clearances:
            raise TypeError(f"WhatIfAnswer.of_checked: unknown fields {sorted(clearances)}")
        return obj

    @classmethod
    def oracle(
        cls,
        truth: ArrayLike,
        criticality: ArrayLike,
        plan_names: Sequence[str],
        pattern_names: Sequence[str],
        **clearances: ArrayLike | None,
    ) -> WhatIfAnswer:
        """The answer of an oracle: probability 1 on the realised pattern of each plan.

        Args:
            truth: ``(K,)`` index of the pattern each plan really met (e.g. from branching the
                simulator for each plan).
            criticality: ``(K, M)`` [1/s].
            plan_names: as the attribute.
            pattern_names: as the attribute.
            clearances: any of the attributes ``front_clearance``, ``target_clearance``,
                ``traffic_clearance``, ``ramp_margin`` by name (as :meth:`from_result`).
        """
        g = np.asarray(truth, dtype=np.int64)
        m = len(pattern_names)
        if g.ndim != 1 or g.shape[0] != len(plan_names):
            raise ValueError(f"WhatIfAnswer.oracle: truth must have shape ({len(plan_names)},), got {g.shape}")
        if g.size and (g.min() < 0 or g.max() >= m):
            raise ValueError(f"WhatIfAnswer.oracle: pattern indices must lie in 0..{m - 1}")
        return cls(oracle_probs(g, m), np.asarray(criticality), tuple(plan_names),
                   tuple(pattern_names), **clearances)

    @property
    def n_plans(self) -> int:
        """Number of candidate plans K."""
        return len(self.plan_names)

    def plan_kinds(self) -> tuple[PlanKind, ...]:
        """The :class:`PlanKind` of each plan.

        Raises:
            ValueError: a plan name that is not a plan kind (e.g. the ``plan_0 ..`` of unnamed
                plans): a planner that picks by kind cannot guess which plan is which.
        """
        return _kinds_of(self.plan_names)

    def ranks(self) -> NDArray[np.int64]:
        """``(K,)`` :attr:`PlanKind.rank` of each plan (0: least progressive).

        Raises:
            ValueError: unnamed plans (see :meth:`plan_kinds`).
        """
        return _ranks_of(self.plan_names).copy()

    def index_of(self, kind: str | PlanKind) -> int | None:
        """Index of the plan of ``kind``, or ``None`` if it is not a candidate.

        Raises:
            ValueError: unnamed plans (see :meth:`plan_kinds`).
        """
        k = PlanKind(kind)
        kinds = self.plan_kinds()
        return kinds.index(k) if k in kinds else None


def oracle_probs(truth: NDArray[np.int64], n_patterns: int) -> NDArray[np.float64]:
    """``(K, n_patterns)`` read-only probabilities of an oracle: 1 on the pattern ``truth (K,)``
    each plan really met, 0 elsewhere (:meth:`WhatIfAnswer.oracle`; indices not checked)."""
    probs = np.zeros((truth.shape[0], n_patterns))
    probs[np.arange(truth.shape[0]), truth] = 1.0
    probs.setflags(write=False)
    return probs


@functools.lru_cache(maxsize=64)
def _kinds_of(names: tuple[str, ...]) -> tuple[PlanKind, ...]:
    """:meth:`WhatIfAnswer.plan_kinds` of the plan names ``names`` (once per set of names: a
    planner asks twice per closed-loop decision)."""
    bad = [n for n in names if n not in PLAN_PROGRESSIVENESS]
    if bad:
        raise ValueError(
            f"WhatIfAnswer: plan name(s) {bad} are not plan kinds {sorted(PLAN_PROGRESSIVENESS)}; "
            "a planner that picks by kind needs named plans: pass the HostPlans of "
            "make_host_plans to what_if (or plan_names=...)"
        )
    return tuple(PlanKind(n) for n in names)


@functools.lru_cache(maxsize=64)
def _ranks_of(names: tuple[str, ...]) -> NDArray[np.int64]:
    """``(K,)`` read-only :attr:`PlanKind.rank` of each of ``names`` (:meth:`WhatIfAnswer.ranks`)."""
    out = np.array([k.rank for k in _kinds_of(names)], dtype=np.int64)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=64)
def _ahead_of(names: tuple[str, ...]) -> NDArray[np.bool_]:
    """``(K,)`` read-only: the plans of ``names`` whose kind is in :data:`AHEAD_KINDS`."""
    out = np.array([kind in AHEAD_KINDS for kind in _kinds_of(names)])
    out.setflags(write=False)
    return out


def expected_criticality(probs: ArrayLike, criticality: ArrayLike) -> NDArray[np.float64]:
    """Expected criticality ``sum_j P_kj Cr_kj`` of each plan, ``(K,)`` [1/s]."""
    p = np.asarray(probs, dtype=np.float64)
    c = np.asarray(criticality, dtype=np.float64)
    if p.shape != c.shape or p.ndim != 2:
        raise ValueError(f"expected_criticality: probs {p.shape} and criticality {c.shape} must be (K, M)")
    return np.einsum("km,km->k", p, c)


# ----------------------------------------------------------------------------- planners
@dataclass(frozen=True)
class Decision:
    """A planner's choice with an optional reason (written to the decision log).

    ``int(decision)`` (and ``operator.index``) is the chosen index, so code that expects
    :meth:`Planner.choose` to return an ``int`` keeps working.

    Attributes:
        index: index into ``answer.plan_names`` of the chosen plan.
        reason: a short human-readable reason, or ``None``.
    """

    index: int
    reason: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.index, bool) or not isinstance(self.index, (int, np.integer)):
            raise ValueError(f"Decision.index: must be an int, got {self.index!r}")
        object.__setattr__(self, "index", int(self.index))
        if self.reason is not None and not isinstance(self.reason, str):
            raise ValueError(f"Decision.reason: must be a string or None, got {type(self.reason).__name__}")

    def __int__(self) -> int:
        return self.index

    def __index__(self) -> int:
        return self.index


class Planner(ABC):
    """Chooses a candidate host plan at every decision instant (the plug-in contract).

    A planner (built in or a plug-in, see ``docs/plugins.md``) subclasses :class:`Planner` and

    * implements :meth:`choose` ``(obs, answer) -> int | Decision``: a deterministic function of
      its inputs (and the planner's own episode memory, cleared by :meth:`reset`); return a
      :class:`Decision` to log a reason with the choice;
    * stores each constructor argument under its own name (``self.threshold = threshold``), as
      scikit-learn estimators do: :meth:`get_params` reads them back from the ``__init__``
      signature and the closed loop logs them;
    * optionally sets a class attribute :attr:`name`, overrides :meth:`reset` and sets
      :attr:`uses_predictions` to ``False`` for a rule that ignores ``answer.probs``.
    """

    name: str = "planner"
    uses_predictions: bool = True
    """Whether :meth:`choose` reads ``answer.probs`` (a planner that does not is always
    *consistent*: the truth cannot change its decision)."""
    stateless: bool = False
    """``True`` promises that :meth:`choose` keeps no episode memory: its choice depends on
    ``(obs, answer)`` alone and calling it changes nothing. The closed loop then asks it once
    where the truth's answer is the prediction's (the oracle) or the planner ignores the
    predictions (:attr:`uses_predictions` ``False``), and takes that choice as the truth's
    (:func:`eval.closed_loop.finish_decision`). ``False`` (the default, e.g. a plug-in with a
    hold or a policy with memory) keeps both calls."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget episode memory (called at every episode start)."""

    @abstractmethod
    def choose(self, obs: PlannerObservation, answer: WhatIfAnswer) -> int | Decision:
        """Index (into ``answer.plan_names``) of the chosen plan, or a :class:`Decision`."""

    def decide(self, obs: PlannerObservation, answer: WhatIfAnswer) -> Decision:
        """:meth:`choose` as a :class:`Decision` (index checked against the K plans).

        Raises:
            ValueError: ``choose`` returned something else than an int or a Decision, or an
                index outside ``0..K-1``.
        """
        out = self.choose(obs, answer)
        dec = out if isinstance(out, Decision) else Decision(out)
        if not 0 <= dec.index < answer.n_plans:
            raise ValueError(
                f"planner {self.name!r} chose plan {dec.index}, valid 0..{answer.n_plans - 1}"
            )
        return dec

    def get_params(self) -> dict[str, Any]:
        """The constructor's arguments, read back from the attributes of the same names
        (scikit-learn's ``get_params``).

        Raises:
            ValueError: an ``__init__`` argument not stored under its own name.
        """
        out: dict[str, Any] = {}
        for key in constructor_params(type(self)):
            if not hasattr(self, key):
                raise ValueError(
                    f"{type(self).__name__}: constructor argument {key!r} is not stored as "
                    f"self.{key} (a planner keeps each __init__ argument under its own name, "
                    "so that its parameters can be logged; or override params())"
                )
            out[key] = getattr(self, key)
        return out

    def params(self) -> dict[str, Any]:
        """The planner's parameters (JSON-able), recorded in logs: :meth:`get_params`."""
        return self.get_params()

    @staticmethod
    def _target_resolved(obs: PlannerObservation, answer: WhatIfAnswer) -> int | None:
        """``merge_behind``'s index once the target is entirely ahead of the host (it has passed:
        its reaction no longer matters and every prototype's Cr is at the cap), else ``None``."""
        if obs.behind_gap > 0.0:
            return answer.index_of(PlanKind.MERGE_BEHIND)
        return None

    def _hold(self, answer: WhatIfAnswer) -> int:
        """``wait`` if it can still stop before the ramp end (:attr:`WhatIfAnswer.ramp_margin`),
        else ``abort`` (brake); without a ramp margin, ``wait``."""
        wait = answer.index_of(PlanKind.WAIT)
        if wait is not None and answer.can_stop_before_ramp_end()[wait]:
            return wait
        return self._fallback(answer, PlanKind.ABORT, PlanKind.WAIT)

    def _fallback(self, answer: WhatIfAnswer, *kinds: PlanKind) -> int:
        for kind in kinds:
            idx = answer.index_of(kind)
            if idx is not None:
                return idx
        return 0


class GapAcceptancePlanner(Planner):
    """Gap-acceptance rule: merge when the gaps are acceptable, otherwise wait.

    * Merge ahead of the target (``merge_ahead``) when the host's rear is ahead of the target's
      front by ``max(min_space, lag_time * v_target)`` and the front vehicle's rear is ahead of
      the host's front by ``max(min_space, lead_time * v_host)``.
    * Merge behind the target (``merge_behind``) when the target is fully ahead of the host by
      ``max(min_space, lead_time * v_host)``.
    * Otherwise ``wait``.

    A merge plan is taken only if its kinematic clearance to the other merge-lane vehicles
    (:attr:`WhatIfAnswer.traffic_clearance`: the target's followers and front at constant speed,
    bumper gap less a 0.5 s time gap of the rear vehicle) is at least ``min_traffic_gap`` while
    the host's body is in the merge lane (the rule's gaps are
    measured now; a host slowing down behind the target can drift alongside its follower). The
    plans themselves time their lane change to keep a safe gap to the constant-speed target
    (:func:`merge_env.prediction.prototypes.make_host_plans`).

    No plan is taken that could not stop before the ramp end while the host is still outside
    the merge lane (:attr:`WhatIfAnswer.ramp_margin` >= 0, a firm 3 m/s^2 stop): when the host
    waits, it waits with ``wait`` while that plan can, else with ``abort``.

    The predictions are ignored (``uses_predictions = False``).

    Args:
        lag_time: critical lag time gap [s] (default 1.0 s).
        lead_time: critical lead time gap [s] (default 0.5 s).
        min_space: minimum accepted space gap [m] (default 3 m).
        min_traffic_gap: minimum traffic clearance of a merge plan [m] (default 1 m, the smallest
            jam distance of the simulator's drivers, on top of the time gap).
    """

    name = "gap"
    stateless = True  # no memory: choose reads only its arguments
    uses_predictions = False

    def __init__(
        self, lag_time: float = 1.0, lead_time: float = 0.5, min_space: float = 3.0, min_traffic_gap: float = 1.0
    ) -> None:
        for k, v in (("lag_time", lag_time), ("lead_time", lead_time), ("min_space", min_space),
                     ("min_traffic_gap", min_traffic_gap)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"GapAcceptancePlanner.{k}: must be a finite number >= 0, got {v!r}")
        self.lag_time = float(lag_time)
        self.lead_time = float(lead_time)
        self.min_space = float(min_space)
        self.min_traffic_gap = float(min_traffic_gap)

    def choose(self, obs: PlannerObservation, answer: WhatIfAnswer) -> int:
        need_lag = max(self.min_space, self.lag_time * max(obs.target_v, 0.0))
        need_lead = max(self.min_space, self.lead_time * max(obs.host_v, 0.0))
        ahead = answer.index_of(PlanKind.MERGE_AHEAD)
        behind = answer.index_of(PlanKind.MERGE_BEHIND)
        clear = answer.clear_of_traffic(self.min_traffic_gap) & answer.can_stop_before_ramp_end()
        if ahead is not None and obs.lag_gap >= need_lag and obs.lead_gap >= need_lead and clear[ahead]:
            return ahead
        if behind is not None and obs.behind_gap >= need_lead and clear[behind]:
            return behind
        return self._hold(answer)


class RiskPlanner(Planner):
    """Prediction-aware: the most progressive plan whose expected criticality is acceptable.

    Chooses the most progressive plan ``k`` (highest :attr:`PlanKind.rank`) with
    ``sum_j P_kj Cr_kj <= threshold``; when no plan qualifies, the least progressive plan
    (e.g. ``abort``). Once the target is entirely
    ahead of the host (``behind_gap > 0``: it has passed, its reaction no longer matters and
    every prototype's Cr sits at the cap), it takes ``merge_behind``.

    The criticality (the target's time to reach the plan's merging point) does not see a host
    that is still beside the target, or drops back beside it, while its body is already in the
    merge lane; a plan-level safety check complements it. A plan qualifies only if

    * its predicted **conflict probability** :meth:`WhatIfAnswer.conflict_probability`, the
      probability mass of the target prototypes that leave less than ``min_gap`` between the
      bodies while the host is in the merge lane (:attr:`WhatIfAnswer.target_clearance`), is at
      most ``max_conflict``;
    * its kinematic clearance to the target's front vehicle (:attr:`WhatIfAnswer.front_clearance`)
      is at least ``min_front_gap``, and to the other merge-lane vehicles at constant speed (the
      target's followers, :attr:`WhatIfAnswer.traffic_clearance`) at least ``min_traffic_gap``.

    * the host can still stop before the ramp end while it is outside the merge lane
      (:attr:`WhatIfAnswer.ramp_margin` >= 0; a plan that runs off the ramp is not a plan).

    Among the qualifying plans, those that really enter the merge lane within the horizon
    (:meth:`WhatIfAnswer.enters_merge_lane`) come first: a merge plan whose lane change cannot
    start safely stays in its lane and is no more progressive than ``wait``.

    Once the target has passed, ``merge_behind`` is taken when it is clear of the front vehicle and
    the traffic (the target's reaction no longer matters), else ``wait`` (``abort`` when waiting
    would run off the ramp).

    Modelling choices (defaults): ``min_gap = 2 m`` is about the mean jam distance of the
    simulator's drivers (IDM ``s0`` 2.02 +- 0.91 m); the prototypes end their decision step
    ``space_gap + time_gap * v`` clear of the host for a pattern that is reachable, so a smaller
    clearance flags a pattern the target cannot fulfil without a conflict (e.g. a strong pass
    while the host is already ahead of it in congestion). ``max_conflict = 0.3`` tolerates one
    conflicting pattern of the four under the uninformative uniform predictor (1/4 each) but not
    two, and rejects a plan whose conflicting patterns an informed predictor thinks likely; the
    merge plans themselves already keep ``2 m + 0.5 s`` to the constant-speed target
    (:func:`merge_env.prediction.prototypes.make_host_plans`), so the prototype check guards against the
    target's *reaction*. ``min_traffic_gap = 1 m`` on top of a 0.5 s time gap of the rear
    vehicle (:func:`traffic_clearance`): the smallest jam distance of the simulator's drivers,
    to followers that are assumed not to brake for the host (constant speed); a follower queued
    at standstill behind a host waiting at the ramp end lets it go. The ramp check stops at
    3 m/s^2.

    Args:
        threshold: largest acceptable expected criticality [1/s] (default 0.5 1/s, i.e. an
            expected time to reach the merging point of 2 s).
        min_front_gap: smallest acceptable clearance to the front vehicle [m] (default 2 m).
        min_gap: smallest acceptable host-target bumper gap along a prototype [m] (default 2 m).
        max_conflict: largest acceptable conflict probability (default 0.3).
        min_traffic_gap: smallest acceptable clearance to the other merge-lane vehicles, on top
            of their 0.5 s time gap [m] (default 1 m).
    """

    name = "risk"
    stateless = True  # no memory: choose reads only its arguments

    def __init__(
        self,
        threshold: float = 0.5,
        min_front_gap: float = 2.0,
        min_gap: float = 2.0,
        max_conflict: float = 0.3,
        min_traffic_gap: float = 1.0,
    ) -> None:
        if not (isinstance(threshold, (int, float)) and math.isfinite(threshold) and threshold >= 0):
            raise ValueError(f"RiskPlanner.threshold: must be a finite number >= 0, got {threshold!r}")
        for k, v in (("min_front_gap", min_front_gap), ("min_gap", min_gap), ("min_traffic_gap", min_traffic_gap)):
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"RiskPlanner.{k}: must be a finite number, got {v!r}")
        if not (isinstance(max_conflict, (int, float)) and 0.0 <= max_conflict <= 1.0):
            raise ValueError(f"RiskPlanner.max_conflict: must lie in [0, 1], got {max_conflict!r}")
        self.threshold = float(threshold)
        self.min_front_gap = float(min_front_gap)
        self.min_gap = float(min_gap)
        self.max_conflict = float(max_conflict)
        self.min_traffic_gap = float(min_traffic_gap)

    def kinematically_clear(self, answer: WhatIfAnswer) -> NDArray[np.bool_]:
        """``(K,)`` plans clear of the front vehicle and the other merge-lane traffic."""
        return answer.clear_of_front(self.min_front_gap) & answer.clear_of_traffic(self.min_traffic_gap)

    def admissible(self, answer: WhatIfAnswer) -> NDArray[np.bool_]:
        """``(K,)`` plans passing the safety check (kinematic clearances and conflict probability)."""
        conflict = answer.conflict_probability(self.min_gap)
        return self.kinematically_clear(answer) & (conflict <= self.max_conflict + 1e-12)

    def choose(self, obs: PlannerObservation, answer: WhatIfAnswer) -> int:
        resolved = self._target_resolved(obs, answer)
        if resolved is not None:
            if (self.kinematically_clear(answer) & answer.can_stop_before_ramp_end())[resolved]:
                return resolved
            return self._hold(answer)
        risk = expected_criticality(answer.probs, answer.criticality)
        good = (risk <= self.threshold + 1e-12) & self.admissible(answer) & answer.can_stop_before_ramp_end()
        ranks = answer.ranks()
        for cand in (good & answer.enters_merge_lane(), good):
            ok = np.flatnonzero(cand)
            if ok.size:
                return int(ok[np.argmax(ranks[ok])])
        return int(np.argmin(ranks))


class YieldGatePlanner(Planner):
    """Merges ahead of the target only when the target is predicted to yield, otherwise waits.

    Chooses ``merge_ahead`` when the predicted probability of the yield patterns under that plan
    is at least ``p_min``; otherwise it holds (``wait``, or ``abort`` when waiting could not stop
    before the ramp end). Once the target is entirely ahead of the host (it has passed),
    ``merge_behind``.

    A merge plan is taken only when it is safe for the vehicles the yield prediction says
    nothing about, and for the target's predicted yields themselves (an oracle-driven gate that
    trusted the yield alone crashed in about half its episodes, mostly into the target's
    followers, issue 21):

    * its kinematic clearance to the front vehicle is at least ``min_front_gap`` and to the other
      merge-lane vehicles at constant speed at least ``min_traffic_gap``
      (:attr:`WhatIfAnswer.front_clearance`, :attr:`WhatIfAnswer.traffic_clearance`);
    * the host could still stop before the ramp end (:attr:`WhatIfAnswer.ramp_margin` >= 0);
    * for ``merge_ahead``, the predicted yield probability counts only the yield reactions that
      leave at least ``min_gap`` between host and target (:attr:`WhatIfAnswer.target_clearance`):
      a mild yield that leaves the target beside the host is not a yield to merge into.

    Args:
        p_min: probability of yielding needed to merge ahead (default 0.5).
        min_front_gap: smallest acceptable clearance to the front vehicle [m] (default 2 m).
        min_traffic_gap: smallest acceptable clearance to the other merge-lane vehicles, on top
            of their 0.5 s time gap [m] (default 1 m, as :class:`RiskPlanner`).
        min_gap: smallest host-target bumper gap of a yield that counts [m] (default 2 m).
    """

    name = "yield_gate"
    stateless = True  # no memory: choose reads only its arguments

    def __init__(self, p_min: float = 0.5, min_front_gap: float = 2.0, min_traffic_gap: float = 1.0,
                 min_gap: float = 2.0) -> None:
        if not (isinstance(p_min, (int, float)) and 0.0 <= p_min <= 1.0):
            raise ValueError(f"YieldGatePlanner.p_min: must lie in [0, 1], got {p_min!r}")
        for k, v in (("min_front_gap", min_front_gap), ("min_traffic_gap", min_traffic_gap), ("min_gap", min_gap)):
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"YieldGatePlanner.{k}: must be a finite number [m], got {v!r}")
        self.p_min = float(p_min)
        self.min_front_gap = float(min_front_gap)
        self.min_traffic_gap = float(min_traffic_gap)
        self.min_gap = float(min_gap)

    def _clear(self, answer: WhatIfAnswer) -> NDArray[np.bool_]:
        return (answer.clear_of_front(self.min_front_gap) & answer.clear_of_traffic(self.min_traffic_gap)
                & answer.can_stop_before_ramp_end())

    def _hold(self, answer: WhatIfAnswer) -> int:
        """``wait`` when it is clear (front, traffic, ramp end), else ``abort`` when that is;
        when neither is, the one of them that can stop before the ramp end with the more room
        to the merge-lane vehicles (the smaller of its front and traffic clearances; ``wait`` on
        a tie), else the base rule (:meth:`Planner._hold`). A host whose committed merge left it
        partly in the merge lane and that waits there stays in the front vehicle's path: holding
        by ``wait`` whatever its clearances drove an oracle-driven gate into the front vehicle
        (2 of 300 ``us101_moderate`` episodes, issue 21); ``abort`` steers back to the ramp."""
        clear = self._clear(answer)
        holds = [i for i in (answer.index_of(PlanKind.WAIT), answer.index_of(PlanKind.ABORT)) if i is not None]
        for idx in holds:
            if clear[idx]:
                return idx
        stop = answer.can_stop_before_ramp_end()
        n = answer.n_plans
        room = np.minimum(np.inf if answer.front_clearance is None else answer.front_clearance,
                          np.inf if answer.traffic_clearance is None else answer.traffic_clearance)
        room = np.broadcast_to(room, (n,))
        ok = [i for i in holds if stop[i]]
        if ok:
            return max(ok, key=lambda i: (room[i], -ok.index(i)))
        return super()._hold(answer)

    def choose(self, obs: PlannerObservation, answer: WhatIfAnswer) -> int:
        clear = self._clear(answer)
        resolved = self._target_resolved(obs, answer)
        if resolved is not None:
            return resolved if clear[resolved] else self._hold(answer)
        ahead = answer.index_of(PlanKind.MERGE_AHEAD)
        if ahead is not None and clear[ahead]:
            yields = yield_mask(answer.pattern_names)
            if answer.target_clearance is not None:
                yields = yields & (answer.target_clearance[ahead] >= self.min_gap)
            p_yield = float(answer.probs[ahead, yields].sum())
            if p_yield >= self.p_min - 1e-12:
                return ahead
        return self._hold(answer)


AHEAD_KINDS = frozenset({PlanKind.MERGE_AHEAD, PlanKind.KEEP})
"""Plan kinds that may put the host into the merge lane ahead of the target: the criticality (the
target's time to reach the plan's merging point) is a threat only to them; a plan that slots in
behind the target wants the target past the merging point first."""


class RiskBoundedPlanner(Planner):
    """The reference planner: the most progressive plan whose predicted probability of an unsafe
    outcome stays below a bound, else the least progressive safe plan (docs/DESIGN.md 10a).

    For each plan ``k`` the probability of an unsafe outcome is

    * 1 when a vehicle that has no predicted reaction makes it unsafe: the other merge-lane traffic
      (:attr:`WhatIfAnswer.traffic_clearance` below ``min_traffic_gap``, the followers at constant
      speed: they are not assumed to brake for the host), the target's front vehicle
      (:attr:`WhatIfAnswer.front_clearance` below ``min_front_gap``) or the road (the host could
      not stop before the ramp end, :attr:`WhatIfAnswer.ramp_margin` < 0);
    * else, for a plan whose body enters the merge lane, the **criticality-weighted** predicted
      probability of an unsafe reaction of the target,
      ``sum_j P_kj u_kj`` with ``u_kj = 1`` for a reaction that leaves less than ``min_gap``
      between the bodies while the host is in the lane (:attr:`WhatIfAnswer.target_clearance`)
      and otherwise ``u_kj = min(1, Cr_kj / cr_max)`` for the plans that merge ahead of the target
      (:data:`AHEAD_KINDS`; a reaction that reaches the merging point within ``1 / cr_max``
      seconds counts fully, a slower one in proportion), 0 for a plan that merges behind it;
    * 0 for a plan that stays in the ramp lane (no conflict with merge-lane traffic is possible).

    The most progressive plan (:attr:`PlanKind.rank`) with a probability at most ``bound`` is
    taken, the plans that really enter the merge lane first (a merge plan whose lane change
    cannot start is no more progressive than ``wait``); if none qualifies, the least progressive
    plan that is kinematically safe (clear of the traffic, the front vehicle and the road), else
    the least progressive plan.

    With the oracle the probabilities are the branch truth, so this planner is safe as far as the
    prototypes and the constant-speed traffic describe the branches; with an uninformative
    predictor a plan passes only when every reaction is harmless, so it is slower; it reads
    ``answer.probs``, so better predictions make it faster (prediction-sensitive).

    Args:
        bound: largest acceptable probability of an unsafe outcome (default 0.2).
        min_gap: smallest acceptable host-target bumper gap along a reaction [m] (default 2 m,
            about the simulator drivers' mean jam distance, as :class:`RiskPlanner`).
        cr_max: criticality that counts as unsafe in full [1/s] (default 2 1/s: the target
            reaches the merging point within 0.5 s).
        min_front_gap: smallest acceptable clearance to the front vehicle [m] (default 2 m).
        min_traffic_gap: smallest acceptable clearance to the other merge-lane vehicles, on top
            of their 0.5 s time gap [m] (default 1 m).
    """

    name = "risk_bounded"
    stateless = True  # no memory: choose reads only its arguments

    def __init__(
        self,
        bound: float = 0.2,
        min_gap: float = 2.0,
        cr_max: float = 2.0,
        min_front_gap: float = 2.0,
        min_traffic_gap: float = 1.0,
    ) -> None:
        if not (isinstance(bound, (int, float)) and 0.0 <= bound <= 1.0):
            raise ValueError(f"RiskBoundedPlanner.bound: must lie in [0, 1], got {bound!r}")
        if not (isinstance(cr_max, (int, float)) and math.isfinite(cr_max) and cr_max > 0):
            raise ValueError(f"RiskBoundedPlanner.cr_max: must be a finite number > 0 [1/s], got {cr_max!r}")
        for k, v in (("min_gap", min_gap), ("min_front_gap", min_front_gap), ("min_traffic_gap", min_traffic_gap)):
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"RiskBoundedPlanner.{k}: must be a finite number [m], got {v!r}")
        self.bound = float(bound)
        self.min_gap = float(min_gap)
        self.cr_max = float(cr_max)
        self.min_front_gap = float(min_front_gap)
        self.min_traffic_gap = float(min_traffic_gap)

    def kinematically_safe(self, answer: WhatIfAnswer) -> NDArray[np.bool_]:
        """``(K,)`` plans clear of the other merge-lane traffic, the front vehicle and the road."""
        return (answer.clear_of_traffic(self.min_traffic_gap) & answer.clear_of_front(self.min_front_gap)
                & answer.can_stop_before_ramp_end())

    def unsafe_probability(self, answer: WhatIfAnswer) -> NDArray[np.float64]:
        """``(K,)`` predicted probability of an unsafe outcome of each plan (class docstring)."""
        k_n, m = answer.probs.shape
        if answer.target_clearance is None:
            conflict = np.zeros((k_n, m), dtype=bool)
        else:
            conflict = answer.target_clearance < self.min_gap
        ahead = _ahead_of(answer.plan_names)
        weight = np.where(ahead[:, None], np.minimum(1.0, answer.criticality / self.cr_max), 0.0)
        u = np.where(conflict, 1.0, weight)
        p = np.where(answer.enters_merge_lane(), np.einsum("km,km->k", answer.probs, u), 0.0)
        return np.where(self.kinematically_safe(answer), np.clip(p, 0.0, 1.0), 1.0)

    def choose(self, obs: PlannerObservation, answer: WhatIfAnswer) -> Decision:
        p = self.unsafe_probability(answer)
        enters = answer.enters_merge_lane()
        ranks = answer.ranks()
        good = p <= self.bound + 1e-12
        for cand in (good & enters, good):
            ok = np.flatnonzero(cand)
            if ok.size:
                i = int(ok[np.argmax(ranks[ok])])
                return Decision(i, f"p_unsafe {p[i]:.2f} <= {self.bound:g}")
        safe = np.flatnonzero(self.kinematically_safe(answer))
        pool = safe if safe.size else np.arange(answer.n_plans)
        i = int(pool[np.argmin(ranks[pool])])
        return Decision(i, f"no plan below {self.bound:g}: least progressive {'safe ' if safe.size else ''}plan")


class TrustingPlanner(Planner):
    """A prediction-trusting planner: the most progressive plan whose *predicted* probability of
    a conflicting reaction of the target is at most a bound, with no margin of its own for the
    target (docs/closed-loop.md; the contrast to :class:`RiskBoundedPlanner` in the validity
    study, docs/study.md).

    For each plan ``k`` that enters the merge lane (:meth:`WhatIfAnswer.enters_merge_lane`), the
    predicted risk is ``sum_j P_kj c_kj`` with ``c_kj = 1`` for a reaction ``j`` that leaves less
    than ``min_gap`` between the bodies while the host is in the lane
    (:attr:`WhatIfAnswer.target_clearance`), else 0; a plan that stays in the ramp lane has risk
    0. Unlike :class:`RiskBoundedPlanner` it adds no worst-case margin for the target: no
    criticality-weighted risk for the reactions that do not conflict, and a larger default bound
    (the predictor's majority view is trusted). So a prediction that under-estimates the target's
    threat (mass on the yields when the target passes) leads it into the branches that
    prediction says are harmless, while with the oracle the risks are the branch truth.

    What no prediction describes is checked kinematically, as in :class:`RiskBoundedPlanner`: a
    plan too close to the other merge-lane traffic (``min_traffic_gap``) or the front vehicle
    (``min_front_gap``), or that could not stop before the ramp end, is never taken. The plans
    that really enter the merge lane come first; once the target has passed (``behind_gap >
    0``), ``merge_behind`` when it is clear; if no plan qualifies, the least progressive plan
    that is kinematically safe, else the least progressive plan.

    Args:
        bound: largest acceptable predicted probability of a conflicting reaction (default 0.5).
        min_gap: smallest host-target bumper gap along a reaction that is no conflict [m]
            (default 2 m, as :class:`RiskBoundedPlanner`).
        min_front_gap: smallest acceptable clearance to the front vehicle [m] (default 2 m).
        min_traffic_gap: smallest acceptable clearance to the other merge-lane vehicles, on top
            of their 0.5 s time gap [m] (default 1 m).
    """

    name = "trusting"
    stateless = True  # no memory: choose reads only its arguments

    def __init__(
        self,
        bound: float = 0.5,
        min_gap: float = 2.0,
        min_front_gap: float = 2.0,
        min_traffic_gap: float = 1.0,
    ) -> None:
        if not (isinstance(bound, (int, float)) and 0.0 <= bound <= 1.0):
            raise ValueError(f"TrustingPlanner.bound: must lie in [0, 1], got {bound!r}")
        for k, v in (("min_gap", min_gap), ("min_front_gap", min_front_gap), ("min_traffic_gap", min_traffic_gap)):
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"TrustingPlanner.{k}: must be a finite number [m], got {v!r}")
        self.bound = float(bound)
        self.min_gap = float(min_gap)
        self.min_front_gap = float(min_front_gap)
        self.min_traffic_gap = float(min_traffic_gap)

    def kinematically_safe(self, answer: WhatIfAnswer) -> NDArray[np.bool_]:
        """``(K,)`` plans clear of the other merge-lane traffic, the front vehicle and the road."""
        return (answer.clear_of_traffic(self.min_traffic_gap) & answer.clear_of_front(self.min_front_gap)
                & answer.can_stop_before_ramp_end())

    def predicted_risk(self, answer: WhatIfAnswer) -> NDArray[np.float64]:
        """``(K,)`` predicted probability of a conflicting reaction of the target (class
        docstring); 0 for the plans that stay in the ramp lane."""
        if answer.target_clearance is None:
            return np.zeros(answer.n_plans)
        conflict = (answer.target_clearance < self.min_gap).astype(np.float64)
        p = np.einsum("km,km->k", answer.probs, conflict)
        return np.where(answer.enters_merge_lane(), np.clip(p, 0.0, 1.0), 0.0)

    def choose(self, obs: PlannerObservation, answer: WhatIfAnswer) -> Decision:
        safe = self.kinematically_safe(answer)
        ranks = answer.ranks()
        resolved = self._target_resolved(obs, answer)
        if resolved is not None and safe[resolved]:
            return Decision(resolved, "target passed")
        p = self.predicted_risk(answer)
        good = safe & (p <= self.bound + 1e-12)
        for cand in (good & answer.enters_merge_lane(), good):
            ok = np.flatnonzero(cand)
            if ok.size:
                i = int(ok[np.argmax(ranks[ok])])
                return Decision(i, f"predicted risk {p[i]:.2f} <= {self.bound:g}")
        pool = np.flatnonzero(safe)
        pool = pool if pool.size else np.arange(answer.n_plans)
        i = int(pool[np.argmin(ranks[pool])])
        return Decision(i, f"no plan below {self.bound:g}: least progressive {'safe ' if safe.any() else ''}plan")

# ----------------------------------------------------------------------------- registry
ENTRY_POINT_GROUP = "mergebench.planners"
"""Entry-point group through which installed packages add planners (``name = "module:Class"``)."""

PlannerFactory = Callable[..., Planner]

_REGISTRY: Registry[Planner] = Registry("planner", ENTRY_POINT_GROUP, {
    "gap": GapAcceptancePlanner,
    "risk": RiskPlanner,
    "risk_bounded": RiskBoundedPlanner,
    "trusting": TrustingPlanner,
    "yield_gate": YieldGatePlanner,
})

register = _REGISTRY.register
unregister = _REGISTRY.unregister
available = _REGISTRY.available


def _import_target(spec: str) -> Any:
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise ValueError(f"planner {spec!r}: expected a name or 'module:Class'")
    try:
        obj: Any = importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(f"planner {spec!r}: cannot import module {module!r}: {exc}") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"planner {spec!r}: module {module!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def check_planner_class(cls: Any, spec: str = "") -> None:
    """Raise a clear ``ValueError`` if ``cls`` is not a usable :class:`Planner` subclass.

    Args:
        cls: the class to check.
        spec: how the user named it (for the message).

    Raises:
        ValueError: not a class, not a subclass of :class:`Planner`, or abstract methods left
            unimplemented (the message names them).
    """
    who = f"planner {spec or getattr(cls, '__name__', cls)!r}"
    if not isinstance(cls, type) or not issubclass(cls, Planner):
        raise ValueError(
            f"{who}: {getattr(cls, '__name__', cls)!r} is not a subclass of eval.planners.Planner "
            "(a plug-in planner subclasses Planner and implements choose(obs, answer); see docs/plugins.md)"
        )
    missing = sorted(getattr(cls, "__abstractmethods__", ()))
    if missing:
        raise ValueError(
            f"{who}: {cls.__name__} does not implement {', '.join(m + '(obs, answer)' if m == 'choose' else m for m in missing)} "
            "(see docs/plugins.md)"
        )


def get_factory(spec: str) -> PlannerFactory:
    """The factory behind a planner name (built-in, registered, entry point) or ``module:Class``.

    Raises:
        ValueError: unknown name (the message lists the available ones), an entry point or a
            ``module:Class`` that cannot be loaded, or a class that misses part of the
            :class:`Planner` contract.
    """
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"planner: expected a name or 'module:Class', got {spec!r}")
    factory = _REGISTRY.lookup(spec)
    if factory is None and ":" in spec:
        factory = _import_target(spec)
        if not isinstance(factory, type):  # `os:system` is no planner and must not be called
            raise ValueError(f"planner {spec!r}: {type(factory).__name__} "
                             f"{getattr(factory, '__name__', '')!s} is not a class; "
                             "'module:Class' names a Planner subclass")
    elif factory is None:
        raise ValueError(
            f"unknown planner {spec!r}; available: {', '.join(available())} (or 'module:Class')"
        )
    if isinstance(factory, type):
        check_planner_class(factory, spec)
    elif not callable(factory):
        raise ValueError(f"planner {spec!r}: {factory!r} is not callable")
    return factory


def make(spec: str, **kwargs: Any) -> Planner:
    """A new planner from a name or ``module:Class``, with parameters ``kwargs``.

    Raises:
        ValueError: unknown name (the message lists the registered ones), a plug-in that misses
            part of the contract, or bad parameters.
    """
    factory = get_factory(spec)
    try:
        obj = factory(**kwargs)
    except TypeError as exc:  # a factory that does not take these parameters
        raise ValueError(f"planner {spec!r}: {exc}") from None
    if not isinstance(obj, Planner):
        raise ValueError(f"planner {spec!r}: factory returned {type(obj).__name__}, not a Planner")
    check_planner_class(type(obj), spec)
    obj.params()  # a parameter not kept under its own name fails here, not in the log
    return obj
