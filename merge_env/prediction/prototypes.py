"""Prototype trajectories of the target's reaction patterns, and host plans for what-if queries.

docs/DESIGN.md section 5 and the seed paper's section III: for each prediction instant and host plan,
the target's ``M`` reaction patterns (default ``yield_strong``, ``yield_mild``, ``pass_mild``,
``pass_strong``, least to most aggressive) are represented by one prototype trajectory each.

Each prototype is the solution of a small quadratic programme over the target's longitudinal
positions ``x_1..x_T`` (frames ``k+1..k+T``). We work in deviations from the target's
constant-velocity (CV) extrapolation, ``xi_t = x_t - x_0 - v_0 t dt``, so speed, acceleration and
jerk are linear in ``xi`` (backward differences, the initial speed ``v_0`` and acceleration
``a_0`` fixed)::

    v = v_0 + D xi,   a = D^2 xi,   j = D^3 xi - (a_0 / dt) e_1
    D = backward difference / dt

    minimise   w_acc |a|^2 + w_jerk |j|^2 + w_speed |v - v_0|^2
    subject to x_{k_d} = b_j                               (the pattern's target, equality)
               v_min <= v <= v_max,  a_min <= a <= a_max,  |j| <= j_max       (bounds)
               x_t <= x_front(t) - L_front - min_front_gap                     (front gap)

where ``k_m`` is the host plan's merging step (first step its body overlaps the merge lane, or
the horizon end, :func:`merge_env.prediction.criticality.merging_index`), ``k_d = max(k_m, k_min)`` the
decision step (``k_min = min_decision_time / dt``, so a host already overlapping the lane still
gets distinct patterns), ``x_front`` the front vehicle extrapolated at constant velocity from its
current state (never read from the future), and the target ``b_j`` (see :class:`PatternSpec`):

* yield patterns: the target's front behind the host's rear by ``space_gap + time_gap * v_host``
  at ``k_d`` (at the merging point ``x_mp`` when ``k_d = k_m``);
* pass patterns: the target's rear ahead of the host's front by that gap;

each clipped into the pattern's band ``x_cv + accel_range * t_d^2 / 2`` around the CV position
(``pass_mild`` keeps its speed when that already passes; ``pass_strong`` accelerates at least
0.4 m/s^2-equivalently). Bands are disjoint, so the targets strictly increase with the pattern
index, and the prototypes are ordered by criticality (the closed form below is affine in the
target with a positive influence vector, so the ordering holds at every step).

Targets are then clipped (with a small ordered spacing) into (i) the kinematically reachable band
(jerk-limited full braking / acceleration, shrunk by ``reach_fraction``; the front gap) and (ii)
the exact interval of targets for which the closed-form solution violates no bound
(:func:`closed_form_band`); a clipped pattern is flagged ``infeasible`` (its target could not be
met within the bounds without activating one). Where even the hardest jerk-limited braking cannot
keep ``min_front_gap`` (front too close and slower), the front bound is relaxed to that braking
envelope plus ``front_relax_margin`` and all patterns of the sample are flagged. The initial
acceleration is clipped to what the bounds can absorb (:func:`initial_accel`; recorded data report
braking at standstill).

Solution: with all weights shared by the patterns, the equality-constrained QP has the exact
closed form ``xi = a_0 g + H^{-1} e_k (beta - a_0 g_k) / H^{-1}_{kk}`` (``H`` the cost Hessian,
``g`` the free response to ``a_0``), evaluated batched over all samples and patterns in numpy.
Rows whose closed-form solution still violates a bound (the interval (ii) is empty: the free
response itself violates one) are re-solved with OSQP on the state-space form (one set-up per
target step, reused through ``update``, warm-started from the row's closed form with zero duals
and OSQP's initial step size, so a solve does not depend on earlier ones). Rows OSQP finds infeasible are solved
again with slack on the target and every bound and flagged ``infeasible``: there are always
exactly ``M`` prototypes. Rows whose first step alone cannot keep the bounds
(:func:`first_step_violation`, e.g. a stopped vehicle still braking) go to the slack problem
directly: the hard one could only fail.

Host plans for what-if queries (:mod:`merge_env.prediction.host_plans`, re-exported here) use
the same QP machinery for the host's longitudinal motion and a smooth quintic lane-change profile
for its lateral motion.
"""

from __future__ import annotations

import enum
import itertools
import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from merge_env.config import DEFAULT_TIME, Outcome, Role, TimeConfig
from merge_env.prediction.criticality import merging_index
from merge_env.road import RoadGeometry
from merge_env.samples import DEFAULT_PATTERNS

__all__ = [
    "DEFAULT_PROTOTYPE_CONFIG",
    "PatternKind",
    "PatternSpec",
    "PrototypeConfig",
    "PrototypeSet",
    "Solver",
    "build_prototypes",
    "closed_form_band",
    "cv_front_bound",
    "decision_step",
    "extreme_profiles",
    "first_step_violation",
    "initial_accel",
    "kinematics",
    "pattern_targets",
    "solve_longitudinal",
]


PatternKind = Outcome
"""Whether a reaction pattern lets the host in first (``YIELD``) or passes the merging point
first (``PASS``): the :class:`merge_env.config.Outcome` the pattern leads to (the same enum)."""


class Solver(enum.IntEnum):
    """Which solver produced a prototype (codes in :attr:`PrototypeSet.solver`)."""

    CLOSED_FORM = 0
    """Exact batched solution of the equality-constrained QP (no inequality active)."""
    OSQP = 1
    """OSQP with the hard bounds."""
    OSQP_SLACK = 2
    """OSQP with slack on the target and every bound (hard problem infeasible)."""
    CLOSED_FORM_BOUND = 3
    """The closed form kept although it violates a bound (``use_osqp=False``: the fast path of
    batched what-if observations); the row is flagged ``infeasible``."""


@dataclass(frozen=True)
class PatternSpec:
    """One target reaction pattern.

    The pattern's target position at the decision step (time ``t_d``) is the interaction target
    (yield: the target's front behind the host's rear by ``space_gap + time_gap * v_host``; pass:
    the target's rear ahead of the host's front by that gap), clipped into the band
    ``x_cv(t_d) + accel_range * t_d^2 / 2`` around the constant-velocity position ``x_cv``. The
    band makes each pattern's strength explicit (a yield decelerates at least ``accel_range[1]``
    and at most ``accel_range[0]`` equivalently) and keeps neighbouring patterns apart.

    Attributes:
        name: pattern name (e.g. ``"yield_mild"``).
        kind: :class:`PatternKind`: yield (behind the host's merging point) or pass (ahead).
        time_gap: time gap ``tau`` to the host at the decision step [s] (times the host's speed).
        space_gap: space gap ``s`` to the host at the decision step [m].
        accel_range: ``(lo, hi)`` equivalent constant accelerations bounding the target's
            displacement from the CV position [m/s^2], ``lo < hi``.
    """

    name: str
    kind: PatternKind
    time_gap: float
    space_gap: float
    accel_range: tuple[float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", PatternKind(self.kind))
        for f in ("time_gap", "space_gap"):
            v = getattr(self, f)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"PatternSpec.{f}: must be a finite number, got {v!r}")
            object.__setattr__(self, f, float(v))
        rng = tuple(float(v) for v in self.accel_range)
        if len(rng) != 2 or not all(math.isfinite(v) for v in rng) or not rng[0] < rng[1]:
            raise ValueError(
                f"PatternSpec({self.name!r}).accel_range: need finite (lo, hi) with lo < hi, "
                f"got {self.accel_range!r}"
            )
        object.__setattr__(self, "accel_range", rng)
        if self.time_gap < 0 or self.space_gap < 0:
            raise ValueError(f"PatternSpec({self.name!r}).time_gap/space_gap: must be >= 0")


DEFAULT_PATTERN_SPECS: tuple[PatternSpec, ...] = (
    PatternSpec("yield_strong", PatternKind.YIELD, 1.2, 3.0, accel_range=(-2.5, -0.9)),
    PatternSpec("yield_mild", PatternKind.YIELD, 0.2, 1.0, accel_range=(-0.6, -0.1)),
    PatternSpec("pass_mild", PatternKind.PASS, 0.0, 0.5, accel_range=(0.0, 0.25)),
    PatternSpec("pass_strong", PatternKind.PASS, 0.6, 2.0, accel_range=(0.4, 1.5)),
)
"""Default M = 4 patterns (names = :data:`merge_env.samples.DEFAULT_PATTERNS`). Modelling choices:
gaps and acceleration bands are tuned so the four prototypes are kinematically plausible, separated
in criticality (disjoint bands) and span the targets' real reactions. On 386 simulated I-80 cases
(seeds 0-399, 23,907 samples) the nearest-prototype ground truth splits 12 / 33 / 47 / 7.5 % over
``yield_strong / yield_mild / pass_mild / pass_strong`` (median RMSE to the nearest 0.35 m)."""


@dataclass(frozen=True)
class PrototypeConfig:
    """Configuration of the prototype QPs.

    Attributes:
        patterns: the ``M`` pattern specs, least to most aggressive: all yields first, then all
            passes; yields with non-increasing gaps, passes with non-decreasing gaps, and
            disjoint increasing ``accel_range`` bands (so the targets are strictly ordered).
        v_min, v_max: speed bounds [m/s].
        a_min, a_max: acceleration bounds [m/s^2].
        j_max: jerk bound ``|j| <= j_max`` [m/s^3].
        min_front_gap: minimum bumper gap to the (CV-extrapolated) front vehicle [m].
        w_acc, w_jerk, w_speed: cost weights on squared acceleration, jerk and speed change.
        reach_fraction: fraction of the extreme (jerk-limited full braking / acceleration)
            displacement a target may demand before it is clipped and flagged, in (0, 1].
        clip_spacing: separation kept between clipped targets of neighbouring patterns [m].
        slack_target_weight: quadratic penalty on missing the target in the slack problem.
        slack_bound_weight: linear (and 0.1x quadratic) penalty on bound violations in the
            slack problem.
        bound_tol: tolerance of the bound check that sends closed-form rows to OSQP.
        min_decision_time: earliest time at which a pattern's target is imposed [s]: the
            decision step is ``k_d = max(k_m, ceil(min_decision_time / dt))`` (capped at ``T``),
            so that a host already overlapping the merge lane still gets distinct patterns.
        front_relax_margin: where even the hardest jerk-limited braking cannot keep
            ``min_front_gap`` to the extrapolated front vehicle, the front bound is relaxed to that
            braking profile plus this margin [m], and all patterns are flagged ``infeasible``.
    """

    patterns: tuple[PatternSpec, ...] = DEFAULT_PATTERN_SPECS
    v_min: float = 0.0
    v_max: float = 40.0
    a_min: float = -6.0
    a_max: float = 3.5
    j_max: float = 12.0
    min_front_gap: float = 1.5
    w_acc: float = 1.0
    w_jerk: float = 1.0
    w_speed: float = 0.05
    reach_fraction: float = 0.75
    clip_spacing: float = 0.5
    slack_target_weight: float = 100.0
    slack_bound_weight: float = 1e4
    bound_tol: float = 1e-6
    min_decision_time: float = 1.5
    front_relax_margin: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "patterns", tuple(self.patterns))
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field if the configuration is unusable."""
        c = "PrototypeConfig"
        for f in (
            "v_min", "v_max", "a_min", "a_max", "j_max", "min_front_gap", "w_acc", "w_jerk",
            "w_speed", "reach_fraction", "clip_spacing", "slack_target_weight",
            "slack_bound_weight", "bound_tol", "min_decision_time", "front_relax_margin",
        ):  # fmt: skip
            v = getattr(self, f)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{c}.{f}: must be a finite number, got {v!r}")
        if len(self.patterns) < 2:
            raise ValueError(f"{c}.patterns: needs at least 2 patterns, got {len(self.patterns)}")
        if not all(isinstance(p, PatternSpec) for p in self.patterns):
            raise ValueError(f"{c}.patterns: every entry must be a PatternSpec")
        names = [p.name for p in self.patterns]
        if len(set(names)) != len(names):
            raise ValueError(f"{c}.patterns: names must be unique, got {names}")
        kinds = [p.kind for p in self.patterns]
        n_y = sum(k is PatternKind.YIELD for k in kinds)
        if kinds != [PatternKind.YIELD] * n_y + [PatternKind.PASS] * (len(kinds) - n_y):
            raise ValueError(f"{c}.patterns: all yield patterns must come before pass patterns")
        bands = [p.accel_range for p in self.patterns]
        if any(q[0] <= p[1] for p, q in itertools.pairwise(bands)):
            raise ValueError(
                f"{c}.patterns: accel_range bands must be disjoint and increasing, got {bands}"
            )
        for p, q in zip(self.patterns, self.patterns[1:]):
            if p.kind is q.kind is PatternKind.YIELD and (
                q.time_gap > p.time_gap or q.space_gap > p.space_gap
            ):
                raise ValueError(
                    f"{c}.patterns: yield gaps must not increase with aggressiveness "
                    f"({p.name} -> {q.name})"
                )
            if p.kind is q.kind is PatternKind.PASS and (
                q.time_gap < p.time_gap or q.space_gap < p.space_gap
            ):
                raise ValueError(
                    f"{c}.patterns: pass gaps must not decrease with aggressiveness "
                    f"({p.name} -> {q.name})"
                )
        if not self.v_min >= 0 or not self.v_max > self.v_min:
            raise ValueError(f"{c}.v_max: need 0 <= v_min < v_max, got {self.v_min}, {self.v_max}")
        if not self.a_min < 0 < self.a_max:
            raise ValueError(f"{c}.a_min: need a_min < 0 < a_max, got {self.a_min}, {self.a_max}")
        if self.j_max <= 0:
            raise ValueError(f"{c}.j_max: must be positive, got {self.j_max}")
        if self.min_front_gap < 0:
            raise ValueError(f"{c}.min_front_gap: must be >= 0, got {self.min_front_gap}")
        if self.w_acc < 0 or self.w_jerk < 0 or self.w_speed < 0:
            raise ValueError(f"{c}.w_acc: cost weights must be >= 0")
        if self.w_acc == 0 and self.w_speed == 0:
            raise ValueError(f"{c}.w_acc: w_acc or w_speed must be positive (positive definite)")
        if not 0 < self.reach_fraction <= 1:
            raise ValueError(f"{c}.reach_fraction: must lie in (0, 1], got {self.reach_fraction}")
        if self.min_decision_time < 0:
            raise ValueError(f"{c}.min_decision_time: must be >= 0, got {self.min_decision_time}")
        if self.clip_spacing < 0 or self.bound_tol <= 0:
            raise ValueError(f"{c}.clip_spacing: must be >= 0 (and bound_tol > 0)")

    @property
    def names(self) -> tuple[str, ...]:
        """Pattern names, least to most aggressive."""
        return tuple(p.name for p in self.patterns)

    @property
    def n_patterns(self) -> int:
        """Number of patterns M."""
        return len(self.patterns)


DEFAULT_PROTOTYPE_CONFIG = PrototypeConfig()
assert DEFAULT_PROTOTYPE_CONFIG.names == DEFAULT_PATTERNS


@dataclass(frozen=True, eq=False)
class PrototypeSet:
    """Prototypes of ``N`` queries and ``M`` patterns over ``T`` steps.

    Attributes:
        x: ``(N, M, T)`` target front position at frames ``k+1..k+T`` [m].
        v: ``(N, M, T)`` target speed [m/s].
        a: ``(N, M, T)`` target acceleration [m/s^2].
        infeasible: ``(N, M)`` True where the pattern's target was clipped or slack was needed.
        solver: ``(N, M)`` int8 :class:`Solver` code of each row.
        target: ``(N, M)`` the (clipped) target position at the merging step [m].
        merge_step: ``(N,)`` merging step ``k_m`` in ``1..T``.
        decision_step: ``(N,)`` step ``k_d`` at which the pattern targets are imposed.
        merge_point: ``(N,)`` merging point ``x_mp`` [m].
        names: pattern names.
    """

    x: NDArray[np.float64]
    v: NDArray[np.float64]
    a: NDArray[np.float64]
    infeasible: NDArray[np.bool_]
    solver: NDArray[np.int8]
    target: NDArray[np.float64]
    merge_step: NDArray[np.int64]
    decision_step: NDArray[np.int64]
    merge_point: NDArray[np.float64]
    names: tuple[str, ...] = field(default=DEFAULT_PATTERNS)


# --------------------------------------------------------------------------- QP algebra
@lru_cache(maxsize=32)
def _operators(
    t: int, dt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Backward-difference operators D, D^2, D^3 (``(T, T)``, units 1/s^n) on deviations."""
    d = (np.eye(t) - np.eye(t, k=-1)) / dt
    d2 = d @ d
    return d, d2, d2 @ d


@lru_cache(maxsize=32)
def _hessian(
    t: int, dt: float, w_acc: float, w_jerk: float, w_speed: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(H, H^{-1}, g)``: cost Hessian (cost = xi'H xi - 2 a0 r'xi), its inverse, free response."""
    d, d2, d3 = _operators(t, dt)
    h = w_acc * d2.T @ d2 + w_jerk * d3.T @ d3 + w_speed * d.T @ d
    hinv = np.linalg.inv(h)
    hinv = 0.5 * (hinv + hinv.T)
    r = (w_jerk / dt) * d3[0]  # linear term: -2 a0 r' xi, r = (w_jerk/dt) D3' e1
    g = hinv @ r
    for arr in (h, hinv, g):
        arr.setflags(write=False)
    return h, hinv, g


def kinematics(
    xi: NDArray[np.float64], v0: NDArray[np.float64], a0: NDArray[np.float64], dt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Speed, acceleration and jerk of deviation trajectories.

    Args:
        xi: ``(..., T)`` deviations from the CV extrapolation [m].
        v0: ``(...)`` initial speed [m/s]; a0: ``(...)`` initial acceleration [m/s^2].
        dt: step [s].

    Returns:
        ``(v, a, j)`` each ``(..., T)`` in m/s, m/s^2, m/s^3 (backward differences).
    """
    xi = np.asarray(xi, dtype=np.float64)
    dxi = _diff_from(xi, 0.0) / dt
    v = np.asarray(v0)[..., None] + dxi
    a = _diff_from(dxi, 0.0) / dt
    j = _diff_from(a, np.asarray(a0, dtype=np.float64)[..., None]) / dt
    return v, a, j


def _diff_from(x: NDArray[np.float64], first: Any) -> NDArray[np.float64]:
    """``np.diff(x, axis=-1, prepend=first)`` without building the prepended array (the same
    element-wise differences): ``(..., T)``, ``first`` a number or ``(..., 1)``."""
    out = np.empty(x.shape)
    np.subtract(x[..., :1], first, out=out[..., :1])
    np.subtract(x[..., 1:], x[..., :-1], out=out[..., 1:])
    return out


def _violation(
    xi: NDArray[np.float64],
    v0: NDArray[np.float64],
    a0: NDArray[np.float64],
    ub: NDArray[np.float64],
    cfg: PrototypeConfig,
    dt: float,
) -> NDArray[np.float64]:
    """Largest bound violation per row (``(R,)``, >= 0; units mixed m/s, m/s^2, m/s^3, m)."""
    v, a, j = kinematics(xi, v0, a0, dt)
    viol = np.maximum.reduce(
        [
            np.max(cfg.v_min - v, axis=-1),
            np.max(v - cfg.v_max, axis=-1),
            np.max(cfg.a_min - a, axis=-1),
            np.max(a - cfg.a_max, axis=-1),
            np.max(np.abs(j) - cfg.j_max, axis=-1),
            np.max(xi - ub, axis=-1),
        ]
    )
    return np.maximum(viol, 0.0)


_ACCEPT_TOL = 1e-3
"""Largest bound violation [mixed units, as :func:`_violation`] and target miss [m] of an OSQP
solution of the hard QP that is accepted (else the slack QP solves the row)."""


def first_step_violation(v0: float, a0: float, cfg: PrototypeConfig, dt: float) -> float:
    """A lower bound on :func:`_violation` of *every* trajectory from ``v0``, ``a0``: the first
    step's speed and jerk bounds alone.

    With backward differences the first step has ``v_1 = v_0 + a_1 dt`` and
    ``j_1 = (a_1 - a_0) / dt``. Braking (``a_0 < 0``) near ``v_min``, keeping ``v_1 >= v_min``
    needs ``a_1 >= (v_min - v_0) / dt`` while the jerk bound allows ``a_1 <= a_0 + j_max dt``; the
    smallest largest violation of the two is where they are equal,
    ``a_1* = (v_min - v_0 + a_0 / dt + j_max) / (dt + 1 / dt)``, and it is
    ``v_min - v_0 - a_1* dt`` (the same, mirrored, at ``v_max``). 0 where the first step can
    meet both bounds. Example: ``v_0 = 0``, ``a_0 = -3``, ``j_max = 12``, ``dt = 0.1`` give
    ``a_1* = -1.78`` and 0.178 (a stopped vehicle cannot keep braking).
    """
    k = dt + 1.0 / dt
    a_lo = (cfg.v_min - v0 + a0 / dt + cfg.j_max) / k
    a_hi = (cfg.v_max - v0 + a0 / dt - cfg.j_max) / k
    return max(0.0, cfg.v_min - v0 - a_lo * dt, v0 + a_hi * dt - cfg.v_max)


_RHO0 = 0.1
"""OSQP's initial ADMM step size (its default), restored before every solve."""


_SOLVED_MAX = 4096
"""Solves an :class:`_OsqpTemplates` keeps by their inputs (then it starts afresh)."""


def _restart(prob: Any, x: NDArray[np.float64], m: int) -> None:
    """Start a cached OSQP problem from ``x`` with zero duals and the initial step size, so that
    a solve depends on its own inputs only, not on the problems solved before it (the adaptive
    step size and the duals would carry over: a run resumed in a new process, or episodes in
    another order, gave other plans within OSQP's tolerance)."""
    prob.update_settings(rho=_RHO0)
    prob.warm_start(x=x, y=np.zeros(m))


class _OsqpTemplates:
    """OSQP problems for one (T, dt, weights, bounds) set-up, one per target step, cached.

    OSQP works on the well-conditioned state-space form (the usual MPC layout): variables
    ``w = [xi, dv, a, j]`` (each ``(T,)``; ``dv = v - v_0``), linked by the backward-difference
    dynamics as equality rows, with the bounds as boxes on the variables. It is the same QP as
    the closed form's (same cost, same constraints), only laid out for ADMM.
    """

    def __init__(self, t: int, dt: float, cfg: PrototypeConfig) -> None:
        import osqp  # noqa: F401  (fail early if missing)

        self.t, self.dt, self.cfg = t, dt, cfg
        eye = sp.eye(t, format="csc")
        sub = sp.eye(t, k=-1, format="csc")
        zero = sp.csc_matrix((t, t))
        # dynamics: xi_t - xi_{t-1} - dt dv_t = 0; dv_t - dv_{t-1} - dt a_t = 0;
        #           a_t - a_{t-1} - dt j_t = a0 [t = 1]
        self.dyn = sp.vstack(
            [
                sp.hstack([eye - sub, -dt * eye, zero, zero]),
                sp.hstack([zero, eye - sub, -dt * eye, zero]),
                sp.hstack([zero, zero, eye - sub, -dt * eye]),
            ]
        ).tocsc()
        self.nv = 4 * t
        self.p_diag = 2.0 * np.concatenate(
            [np.zeros(t), np.full(t, cfg.w_speed), np.full(t, cfg.w_acc), np.full(t, cfg.w_jerk)]
        )
        self._hard: dict[int, object] = {}
        self._slack: dict[int, object] = {}
        # solves by their inputs: a solve depends on its own inputs only (_restart), and the
        # plans and prototypes of one decision repeat some (a quarter of a closed loop's solves)
        self._solved: dict[tuple[Any, ...], tuple[NDArray[np.float64], Solver]] = {}
        self.settings = dict(
            verbose=False, polishing=True, eps_abs=1e-5, eps_rel=1e-5, max_iter=600,
            warm_starting=True, polish_refine_iter=5, rho=_RHO0,
        )  # fmt: skip

    def _rows(self, k: int) -> sp.csc_matrix:
        e = sp.csc_matrix(([1.0], ([0], [k - 1])), shape=(1, self.nv))
        return sp.vstack([e, self.dyn]).tocsc()

    def _box(self, v0: float, ub: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        cfg, t = self.cfg, self.t
        lo = np.concatenate(
            [np.full(t, -np.inf), np.full(t, cfg.v_min - v0), np.full(t, cfg.a_min),
             np.full(t, -cfg.j_max)]
        )  # fmt: skip
        hi = np.concatenate(
            [ub, np.full(t, cfg.v_max - v0), np.full(t, cfg.a_max), np.full(t, cfg.j_max)]
        )
        return lo, hi

    def _eq(self, beta: float, a0: float) -> NDArray[np.float64]:
        b = np.zeros(1 + 3 * self.t)
        b[0] = beta
        b[1 + 2 * self.t] = a0
        return b

    def hard(self, k: int):
        # imported here: osqp loads only when a plan needs its QP
        import osqp

        if k not in self._hard:
            nv = self.nv
            a = sp.vstack([self._rows(k), sp.eye(nv, format="csc")]).tocsc()
            n_c = a.shape[0]
            prob = osqp.OSQP()
            prob.setup(
                sp.diags(self.p_diag, format="csc"), np.zeros(nv), a,
                np.full(n_c, -1e30), np.full(n_c, 1e30), **self.settings,
            )  # fmt: skip
            self._hard[k] = prob
        return self._hard[k]

    def slack(self, k: int):
        # imported here: osqp loads only when a plan needs its QP
        import osqp

        if k not in self._slack:
            nv, cfg = self.nv, self.cfg
            # z = [w (nv), sigma (1), s (nv)]: target row xi_k - sigma = beta, boxes softened
            rows = self._rows(k)
            top = sp.hstack(
                [rows, sp.csc_matrix(([-1.0], ([0], [0])), shape=(rows.shape[0], 1)),
                 sp.csc_matrix((rows.shape[0], nv))]
            )  # fmt: skip
            eye = sp.eye(nv, format="csc")
            col0 = sp.csc_matrix((nv, 1))
            a = sp.vstack(
                [
                    top,
                    sp.hstack([eye, col0, eye]),
                    sp.hstack([eye, col0, -eye]),
                    sp.hstack([sp.csc_matrix((nv, nv)), col0, eye]),
                ]
            ).tocsc()
            pd = np.concatenate(
                [
                    self.p_diag,
                    [2.0 * cfg.slack_target_weight],
                    np.full(nv, 0.2 * cfg.slack_bound_weight),
                ]
            )
            n_c = a.shape[0]
            prob = osqp.OSQP()
            prob.setup(
                sp.diags(pd, format="csc"), np.zeros(2 * nv + 1), a,
                np.full(n_c, -1e30), np.full(n_c, 1e30), **{**self.settings, "eps_abs": 1e-4, "eps_rel": 1e-4, "max_iter": 800},
            )  # fmt: skip
            self._slack[k] = prob
        return self._slack[k]

    def solve(
        self, k: int, beta: float, v0: float, a0: float, ub: NDArray[np.float64],
        xi_init: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], Solver]:  # fmt: skip
        """The QP of target step ``k`` (``xi_k = beta``) from ``v0``, ``a0`` under the upper
        bounds ``ub (T,)``, started from ``xi_init (T,)``: ``(xi (T,), solver)`` (the same
        inputs again: the result kept from the first solve, a copy)."""
        key = (k, beta, v0, a0, ub.tobytes(), xi_init.tobytes())
        got = self._solved.get(key)
        if got is None:
            if len(self._solved) >= _SOLVED_MAX:
                self._solved.clear()
            got = self._solved[key] = self._solve(k, beta, v0, a0, ub, xi_init)
        return got[0].copy(), got[1]

    def _solve(
        self, k: int, beta: float, v0: float, a0: float, ub: NDArray[np.float64],
        xi_init: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], Solver]:  # fmt: skip
        # imported here: osqp loads only when a plan needs its QP
        import osqp

        t, cfg, nv = self.t, self.cfg, self.nv
        lo, hi = self._box(v0, ub)
        eq = self._eq(beta, a0)
        # the hard QP's answer is kept only within _ACCEPT_TOL of every bound: where no
        # trajectory can be (twice the tolerance, against rounding), it is not solved at all
        # (the same result: the slack QP below does not depend on it)
        if first_step_violation(v0, a0, cfg, self.dt) <= 2.0 * _ACCEPT_TOL:
            prob = self.hard(k)
            prob.update(l=np.concatenate([eq, lo]), u=np.concatenate([eq, hi]))
            dv_i, a_i, j_i = (
                arr[0] for arr in kinematics(xi_init[None], np.zeros(1), np.array([a0]), self.dt)
            )
            _restart(prob, np.concatenate([xi_init, dv_i, a_i, j_i]), prob.m)
            res = prob.solve(raise_error=False)
            ok = res.info.status_val in (
                osqp.SolverStatus.OSQP_SOLVED,
                osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
            )
            if ok and res.x is not None and np.all(np.isfinite(res.x)):
                xi = np.asarray(res.x[:t], dtype=np.float64)
                viol = _violation(xi[None], np.array([v0]), np.array([a0]), ub[None], cfg,
                                  self.dt)[0]  # fmt: skip
                if viol < _ACCEPT_TOL and abs(xi[k - 1] - beta) < _ACCEPT_TOL:
                    return xi, Solver.OSQP
        prob = self.slack(k)
        big = np.full(nv, 1e30)
        qs = np.concatenate([np.zeros(nv), [0.0], np.full(nv, cfg.slack_bound_weight)])
        ls = np.concatenate([eq, lo, -big, np.zeros(nv)])
        us = np.concatenate([eq, big, hi, big])
        prob.update(q=qs, l=ls, u=us)
        _restart(prob, np.zeros(prob.n), prob.m)
        res = prob.solve(raise_error=False)
        if res.x is None or not np.all(np.isfinite(res.x[:t])):  # pragma: no cover - defensive
            return xi_init, Solver.OSQP_SLACK
        return np.asarray(res.x[:t], dtype=np.float64), Solver.OSQP_SLACK


_TEMPLATE_CACHE: dict[tuple, _OsqpTemplates] = {}


def _templates(t: int, dt: float, cfg: PrototypeConfig) -> _OsqpTemplates:
    key = (t, round(dt, 12), cfg)
    if key not in _TEMPLATE_CACHE:
        if len(_TEMPLATE_CACHE) > 8:
            _TEMPLATE_CACHE.clear()
        _TEMPLATE_CACHE[key] = _OsqpTemplates(t, dt, cfg)
    return _TEMPLATE_CACHE[key]


def solve_longitudinal(
    v0: ArrayLike,
    a0: ArrayLike,
    step: ArrayLike,
    beta: ArrayLike,
    upper: ArrayLike | None,
    cfg: PrototypeConfig,
    horizon_steps: int,
    dt: float,
    *,
    use_osqp: bool = True,
    force_osqp: bool = False,
    flag_bounds: bool = True,
) -> tuple[NDArray[np.float64], NDArray[np.int8]]:
    """Solve ``R`` longitudinal QPs (one equality target each), batched.

    Args:
        v0: ``(R,)`` initial speeds [m/s]; a0: ``(R,)`` initial accelerations [m/s^2] (clipped
            into ``[a_min, a_max]``).
        step: ``(R,)`` int step ``k`` in ``1..T`` of the equality target.
        beta: ``(R,)`` target deviation ``xi_k`` from the CV extrapolation at step ``k`` [m].
        upper: ``(R, T)`` upper bounds on ``xi`` (front gap) [m], or None for none.
        cfg: bounds and weights.
        horizon_steps: ``T``.
        dt: step [s].
        use_osqp: re-solve rows violating a bound with OSQP (False: closed form only; rows
            whose closed form violates a bound get :attr:`Solver.CLOSED_FORM_BOUND`).
        force_osqp: solve every row with OSQP (the per-row baseline of the benchmarks).
        flag_bounds: with ``use_osqp=False``, check the bounds to set
            :attr:`Solver.CLOSED_FORM_BOUND` (False: skip the check, every code 0).

    Returns:
        ``(xi (R, T), solver (R,) int8 Solver codes)``.
    """
    t = int(horizon_steps)
    v0 = np.asarray(v0, dtype=np.float64).reshape(-1)
    r = v0.shape[0]
    a0 = np.clip(np.asarray(a0, dtype=np.float64).reshape(-1), cfg.a_min, cfg.a_max)
    step = np.asarray(step, dtype=np.int64).reshape(-1)
    beta = np.asarray(beta, dtype=np.float64).reshape(-1)
    if a0.shape[0] != r or step.shape[0] != r or beta.shape[0] != r:
        raise ValueError("solve_longitudinal: v0, a0, step and beta must all have shape (R,)")
    if r and (step.min() < 1 or step.max() > t):
        raise ValueError(f"solve_longitudinal.step: must lie in 1..{t}")
    ub = np.full((r, t), np.inf) if upper is None else np.asarray(upper, dtype=np.float64)
    if ub.shape != (r, t):
        raise ValueError(f"solve_longitudinal.upper: expected shape ({r}, {t}), got {ub.shape}")
    _, hinv, g = _hessian(t, float(dt), cfg.w_acc, cfg.w_jerk, cfg.w_speed)
    kk = step - 1
    base = a0[:, None] * g[None, :]
    col = hinv[:, kk].T / hinv[kk, kk][:, None]
    xi = base + col * (beta - base[np.arange(r), kk])[:, None]
    solver = np.zeros(r, dtype=np.int8)
    if r == 0:
        return xi, solver
    if not (use_osqp or force_osqp):
        if flag_bounds:
            solver[_violation(xi, v0, a0, ub, cfg, dt) > cfg.bound_tol] = Solver.CLOSED_FORM_BOUND
        return xi, solver
    if force_osqp:
        bad = np.arange(r)
    else:
        bad = np.flatnonzero(_violation(xi, v0, a0, ub, cfg, dt) > cfg.bound_tol)
    if bad.size:
        tpl = _templates(t, float(dt), cfg)
        for i in bad[np.argsort(step[bad], kind="stable")]:
            xi[i], solver[i] = tpl.solve(int(step[i]), float(beta[i]), float(v0[i]),
                                         float(a0[i]), ub[i], xi[i])  # fmt: skip
    return xi, solver


# --------------------------------------------------------------------------- reachability
def extreme_profiles(
    v0: NDArray[np.float64], a0: NDArray[np.float64], cfg: PrototypeConfig, t: int, dt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Deviation ``xi`` of the hardest jerk-limited braking and acceleration, ``(R, T)`` each."""
    steps = np.arange(1, t + 1) * dt
    a0 = np.clip(a0, cfg.a_min, cfg.a_max)
    a_lo = np.maximum(a0[:, None] - cfg.j_max * steps, cfg.a_min)
    a_hi = np.minimum(a0[:, None] + cfg.j_max * steps, cfg.a_max)
    v_lo = np.maximum(v0[:, None] + np.cumsum(a_lo, axis=1) * dt, cfg.v_min)
    v_hi = np.minimum(v0[:, None] + np.cumsum(a_hi, axis=1) * dt, cfg.v_max)
    cv = v0[:, None] * steps
    return np.cumsum(v_lo, axis=1) * dt - cv, np.cumsum(v_hi, axis=1) * dt - cv


def cv_front_bound(
    target_x0: ArrayLike,
    target_v0: ArrayLike,
    front_x0: ArrayLike,
    front_v0: ArrayLike,
    front_length: ArrayLike,
    min_gap: float,
    horizon_steps: int,
    dt: float,
) -> NDArray[np.float64]:
    """Upper bound on the target's deviation ``xi`` from CV that keeps the front gap.

    The front vehicle is extrapolated at constant velocity from its current state.

    Returns:
        ``(N, T)``: ``x_front(t) - L_front - min_gap - (x_0 + v_0 t)`` [m].
    """
    steps = np.arange(1, horizon_steps + 1) * dt
    xf = (
        np.asarray(front_x0, np.float64)[:, None]
        + np.asarray(front_v0, np.float64)[:, None] * steps
    )
    cv = (
        np.asarray(target_x0, np.float64)[:, None]
        + np.asarray(target_v0, np.float64)[:, None] * steps
    )
    return xf - np.asarray(front_length, np.float64)[:, None] - min_gap - cv


def initial_accel(a0: ArrayLike, v0: ArrayLike, cfg: PrototypeConfig) -> NDArray[np.float64]:
    """Initial acceleration the bounds can absorb [m/s^2].

    Clipped into ``[a_min, a_max]`` and, for braking, to ``a0 >= -sqrt(2 j_max v0)`` (0.9 of it): a
    vehicle braking harder than that would reverse before the jerk limit lets it release the
    brake (recorded data report braking at standstill, e.g. ``v = 0, a = -3.5``).
    """
    a0 = np.clip(np.asarray(a0, dtype=np.float64), cfg.a_min, cfg.a_max)
    floor = -0.9 * np.sqrt(2.0 * cfg.j_max * np.maximum(np.asarray(v0, dtype=np.float64), 0.0))
    return np.maximum(a0, floor)


def decision_step(
    merge_step: NDArray[np.int64], cfg: PrototypeConfig, t: int, dt: float
) -> NDArray[np.int64]:
    """Step ``k_d = min(max(k_m, ceil(min_decision_time / dt)), T)`` of the pattern targets."""
    k_min = math.ceil(cfg.min_decision_time / dt - 1e-9)
    return np.minimum(np.maximum(merge_step, k_min), t).astype(np.int64)


def pattern_targets(
    cfg: PrototypeConfig,
    x0: NDArray[np.float64],
    v0: NDArray[np.float64],
    a0: NDArray[np.float64],
    target_length: NDArray[np.float64],
    host_length: NDArray[np.float64],
    host_x: NDArray[np.float64],
    host_speed: NDArray[np.float64],
    step: NDArray[np.int64],
    front_ub: NDArray[np.float64],
    dt: float,
    band: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Target deviations ``beta (N, M)`` from CV at the decision step, and whether each was clipped.

    Args:
        cfg: the pattern specs and bounds.
        x0, v0, a0: ``(N,)`` target's current position [m], speed [m/s], acceleration [m/s^2].
        target_length, host_length: ``(N,)`` body lengths [m].
        host_x, host_speed: ``(N,)`` host front position [m] and speed [m/s] at the decision step.
        step: ``(N,)`` decision step ``k_d`` in ``1..T``.
        front_ub: ``(N, T)`` front-gap upper bound on the deviation (:func:`cv_front_bound`).
        dt: step [s].
        band: optional ``(lo, hi, ok)`` from :func:`closed_form_band`: where ``ok``, targets are
            also clipped into it so the closed form needs no active bound.

    Returns:
        ``(beta (N, M) [m], clipped (N, M) bool)``; ``beta`` strictly increases with the pattern
        index whenever the reachable band is not empty.
    """
    n, t = front_ub.shape
    m = cfg.n_patterns
    td = step * dt
    kk = step - 1
    cv = x0 + v0 * td
    host_rear = host_x - host_length
    raw = np.empty((n, m))
    for j, p in enumerate(cfg.patterns):
        gap = p.space_gap + p.time_gap * host_speed
        inter = host_rear - gap if p.kind is PatternKind.YIELD else host_x + target_length + gap
        raw[:, j] = np.clip(inter, cv + 0.5 * p.accel_range[0] * td**2,
                            cv + 0.5 * p.accel_range[1] * td**2)  # fmt: skip
    raw -= cv[:, None]
    xi_lo, xi_hi = extreme_profiles(v0, a0, cfg, t, dt)
    rows = np.arange(n)
    lo = cfg.reach_fraction * xi_lo[rows, kk]
    hi = np.minimum(cfg.reach_fraction * xi_hi[rows, kk], front_ub[rows, kk] - cfg.clip_spacing)
    if band is not None:
        b_lo, b_hi, b_ok = band
        lo = np.where(b_ok, np.maximum(lo, b_lo), lo)
        hi = np.where(b_ok, np.minimum(hi, b_hi), hi)
    # the front gap wins over the reach fraction (down to the hardest braking)
    lo = np.minimum(lo, np.maximum(hi, xi_lo[rows, kk] + 0.5 * cfg.front_relax_margin))
    hi = np.maximum(hi, lo)
    spacing = np.minimum(cfg.clip_spacing, (hi - lo) / (2 * max(m - 1, 1)))
    offs = np.arange(m)[None, :] * spacing[:, None]
    beta = np.clip(raw, lo[:, None] + offs, hi[:, None] - offs[:, ::-1])
    return beta, np.abs(beta - raw) > 1e-9


def closed_form_band(
    v0: NDArray[np.float64],
    a0: NDArray[np.float64],
    step: NDArray[np.int64],
    upper: NDArray[np.float64],
    cfg: PrototypeConfig,
    horizon_steps: int,
    dt: float,
    margin: float = 1e-7,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Exact interval of targets ``beta`` whose closed-form solution violates no bound.

    The closed-form solution is affine in its target, ``xi(beta) = base + h (beta - base_k)``,
    so every bound row (speed, acceleration, jerk, front gap) is a linear inequality in ``beta``;
    their intersection is an interval, computed here batched over rows.

    Args:
        v0, a0: ``(R,)`` initial speed [m/s] and acceleration [m/s^2] (``a0`` clipped).
        step: ``(R,)`` target step ``k`` in ``1..T``.
        upper: ``(R, T)`` front-gap upper bound on ``xi`` [m] (``inf`` for none).
        cfg: bounds and weights; horizon_steps: ``T``; dt: step [s].
        margin: interval shrink kept on both sides [m].

    Returns:
        ``(lo (R,), hi (R,), ok (R,))``: the interval in deviation at step ``k`` [m]; ``ok`` is
        False where it is empty (the free response itself violates a bound).
    """
    t = int(horizon_steps)
    a0 = np.clip(a0, cfg.a_min, cfg.a_max)
    _, hinv, g = _hessian(t, float(dt), cfg.w_acc, cfg.w_jerk, cfg.w_speed)
    kk = step - 1
    r = v0.shape[0]
    base = a0[:, None] * g[None, :]
    h = hinv[:, kk].T / hinv[kk, kk][:, None]
    b_k = base[np.arange(r), kk]
    # rows: G xi in [l, u] with G xi = G base + (G h) gamma, gamma = beta - base_k
    vb, ab, jb = kinematics(base, v0, a0, dt)
    vh, ah, jh = kinematics(h, np.zeros(r), np.zeros(r), dt)
    gb = np.concatenate([vb, ab, jb, base], axis=1)
    gh = np.concatenate([vh, ah, jh, h], axis=1)
    ones = np.ones((r, t))
    lo_b = np.concatenate(
        [cfg.v_min * ones, cfg.a_min * ones, -cfg.j_max * ones, -np.inf * ones], 1
    )
    hi_b = np.concatenate([cfg.v_max * ones, cfg.a_max * ones, cfg.j_max * ones, upper], 1)
    pos, neg = gh > 1e-12, gh < -1e-12
    safe = np.where(pos | neg, gh, 1.0)
    with np.errstate(invalid="ignore"):
        up = (hi_b - gb) / safe
        dn = (lo_b - gb) / safe
    lo_g = np.max(np.where(pos, dn, np.where(neg, up, -np.inf)), axis=1)
    hi_g = np.min(np.where(pos, up, np.where(neg, dn, np.inf)), axis=1)
    flat_ok = np.all(pos | neg | ((gb >= lo_b - 1e-9) & (gb <= hi_b + 1e-9)), axis=1)
    lo_g, hi_g = lo_g + margin, hi_g - margin
    ok = flat_ok & (hi_g >= lo_g)
    return lo_g + b_k, hi_g + b_k, ok


def build_prototypes(
    history: ArrayLike,
    dims: ArrayLike,
    host_plans: ArrayLike,
    road: RoadGeometry,
    cfg: PrototypeConfig | None = None,
    time: TimeConfig = DEFAULT_TIME,
    *,
    use_osqp: bool = True,
    force_osqp: bool = False,
) -> PrototypeSet:
    """The ``M`` prototype trajectories of the target for ``N`` (state, host plan) queries.

    Args:
        history: ``(N, 3, H1, 4)`` host/target/front ``(x, y, v, a)`` at frames ``k-H..k``; only
            the current frame (last) is used.
        dims: ``(N, 3, 2)`` body ``(length, width)`` of host, target, front [m].
        host_plans: ``(N, T, 2)`` host ``(x, y)`` at frames ``k+1..k+T`` [m].
        road: road geometry (merge lane for the merging point).
        cfg: prototype configuration (default :data:`DEFAULT_PROTOTYPE_CONFIG`).
        time: time configuration (``dt``; ``T`` is taken from ``host_plans``).
        use_osqp: re-solve bound-violating rows with OSQP (False: closed form only, no OSQP
            call: bound-violating rows keep the closed form, :attr:`Solver.CLOSED_FORM_BOUND`,
            and are flagged ``infeasible``).
        force_osqp: solve every row with OSQP (benchmark baseline).

    Returns:
        A :class:`PrototypeSet` with ``x, v, a (N, M, T)``.

    Raises:
        ValueError: on inconsistent shapes or non-finite inputs (naming the argument).
    """

    cfg = DEFAULT_PROTOTYPE_CONFIG if cfg is None else cfg
    hist, dims_a, plans = _check_inputs(history, dims, host_plans)
    n, t = plans.shape[0], plans.shape[1]
    m = cfg.n_patterns
    dt = float(time.dt)
    cur = hist[:, :, -1, :]
    host, tgt, front = cur[:, Role.HOST], cur[:, Role.TARGET], cur[:, Role.FRONT]
    x0, v0 = tgt[:, 0], np.clip(tgt[:, 2], cfg.v_min, cfg.v_max)
    a0 = initial_accel(tgt[:, 3], v0, cfg)
    k_m, x_mp = merging_index(plans, dims_a[:, Role.HOST], road)
    step = decision_step(k_m, cfg, t, dt)
    rows = np.arange(n)
    prev = np.where(step > 1, plans[rows, np.maximum(step - 2, 0), 0], host[:, 0])
    v_host = np.maximum((plans[rows, step - 1, 0] - prev) / dt, 0.0)
    ub = cv_front_bound(
        x0, v0, front[:, 0], np.maximum(front[:, 2], 0.0), dims_a[:, Role.FRONT, 0],
        cfg.min_front_gap, t, dt,
    )  # fmt: skip
    # where even the hardest jerk-limited braking cannot keep the gap, relax the front bound to
    # that braking envelope (plus a margin) and flag every pattern of the sample
    brake, _ = extreme_profiles(v0, a0, cfg, t, dt)
    envelope = brake + cfg.front_relax_margin
    front_infeasible = np.any(ub < envelope, axis=1)
    ub = np.where(front_infeasible[:, None], np.maximum(ub, envelope), ub)
    beta, clipped = pattern_targets(
        cfg, x0, v0, a0, dims_a[:, Role.TARGET, 0], dims_a[:, Role.HOST, 0],
        plans[rows, step - 1, 0], v_host, step, ub, dt,
        band=closed_form_band(v0, a0, step, ub, cfg, t, dt),
    )  # fmt: skip
    rep = lambda arr: np.repeat(arr, m, axis=0)  # noqa: E731
    xi, solver = solve_longitudinal(
        rep(v0), rep(a0), rep(step), beta.reshape(-1), rep(ub), cfg, t, dt,
        use_osqp=use_osqp, force_osqp=force_osqp,
    )  # fmt: skip
    v, a, _ = kinematics(xi, rep(v0), rep(a0), dt)
    steps = np.arange(1, t + 1) * dt
    x = rep(x0)[:, None] + rep(v0)[:, None] * steps + xi
    solver = solver.reshape(n, m)
    return PrototypeSet(
        x=x.reshape(n, m, t),
        v=v.reshape(n, m, t),
        a=a.reshape(n, m, t),
        infeasible=(clipped | (solver == Solver.OSQP_SLACK) | (solver == Solver.CLOSED_FORM_BOUND)
                    | front_infeasible[:, None]),
        solver=solver,
        target=beta + (x0 + v0 * step * dt)[:, None],
        merge_step=k_m,
        decision_step=step,
        merge_point=x_mp,
        names=cfg.names,
    )


def _check_inputs(
    history: ArrayLike, dims: ArrayLike, host_plans: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    hist = np.asarray(history, dtype=np.float64)
    dims_a = np.asarray(dims, dtype=np.float64)
    plans = np.asarray(host_plans, dtype=np.float64)
    if hist.ndim != 4 or hist.shape[1] != 3 or hist.shape[3] != 4 or hist.shape[2] < 1:
        raise ValueError(f"history: expected shape (N, 3, H1, 4), got {hist.shape}")
    n = hist.shape[0]
    if dims_a.shape != (n, 3, 2):
        raise ValueError(f"dims: expected shape ({n}, 3, 2), got {dims_a.shape}")
    if plans.ndim != 3 or plans.shape[0] != n or plans.shape[2] != 2 or plans.shape[1] < 1:
        raise ValueError(f"host_plans: expected shape ({n}, T, 2), got {plans.shape}")
    for name, arr in (("history", hist), ("dims", dims_a), ("host_plans", plans)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: contains non-finite values")
    if np.any(dims_a <= 0):
        raise ValueError("dims: vehicle lengths and widths must be positive")
    return hist, dims_a, plans


# The host plans live in merge_env.prediction.host_plans, which builds on the QP machinery above:
# their names stay importable from here for users, lazily (an import at the top would be
# circular); the project imports them from their home.


def __getattr__(name: str) -> Any:
    from merge_env.prediction import host_plans  # circular at import time, see above

    if name in host_plans.__all__:
        return getattr(host_plans, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
