"""Closed-loop planner testing: a planner acts on what-if predictions; every decision is logged.

docs/DESIGN.md section 10: a what-if answer is an *intervention*. At every decision instant (every
``decision_interval`` seconds while the host has not merged) the runner

1. builds the ``K`` candidate host plans (:func:`merge_env.prediction.prototypes.make_host_plans`:
   named :class:`~merge_env.prediction.prototypes.HostPlans`, least to most progressive);
2. asks the predictor what the target would do under each (:func:`merge_env.prediction.whatif.what_if`:
   probabilities ``(K, M)``, prototypes, criticalities);
3. in ``simulate`` mode, **branches** the simulator for every plan from the current state with the
   same random innovations the episode itself will use (same seeds, same target driver, the host
   following the plan kinematically), and labels the reaction each plan really met by the nearest
   prototype (RMSE of ``x``) -> an oracle answer (probability 1 on each branch's pattern);
4. takes the plan-level safety quantities that complement the criticality from the same what-if
   answer (:mod:`merge_env.prediction.clearances`, as ``env.what_if`` gives them): the
   kinematic clearance of each plan to the target's front vehicle,
   to the other merge-lane vehicles at constant speed (the target's followers), the host-target
   bumper gap along every prototype while the host is in the merge lane, and the room left
   before the ramp end;
5. lets the planner choose a plan from the prediction, and again from the oracle answer: the
   decision is *conservative* / *non-defensive* / *consistent*
   (:func:`eval.decision_log.label_decision`);
6. executes the chosen plan (the host follows it kinematically) until the next decision (a
   merge plan is followed to its end, see :attr:`ClosedLoopConfig.commit_merges`).

Once a decision's horizon has passed, its record is completed with the target's realised pattern
under the executed plan (nearest prototype to the target's real future), the per-decision C and D
of the prediction acted on (per-sample normalisation), the realised minimum TTC between host and
target over the horizon and any collision, and written to the log. In ``replay`` mode the target
and all other vehicles follow a recorded case; only the executed plan's outcome is known, so
decisions are labelled ``unknown`` with ``truth_source = "executed_only"``.

When the host's front centre has entered the merge lane, no more decisions are taken; the host's
driver model completes the lane change (simulate mode) or the host holds its speed and steers to
the lane centre (replay mode). An episode ends when the host has merged and the last decision's
horizon has passed, on a collision involving host or target, when the host runs out of ramp, or
at ``max_time``.

The predictor can be any fitted object with ``predict_proba`` or the string :data:`ORACLE`
(simulate mode only): the oracle acts on the branch truth, an upper bound for any predictor.

One episode's bookkeeping is :class:`EpisodeLoop`: :func:`run_episode` drives it on one world;
in simulate mode :func:`run_closed_loop` runs many episodes at once with :func:`run_episodes`
(one :class:`merge_env.sim.episodes.EpisodeBatch`: all live episodes stepped together, the plans
and what-if queries of every deciding episode built at once, their branches rolled out in one
batch, :func:`branch_outcomes` for all), with byte-identical logs.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import gc
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

from eval.decision_log import (
    DecisionLabel,
    DecisionLogWriter,
    LogContents,
    TruthSource,
    discard_unstarted_log,
    format_summary,
    label_decision,
    paired_outcomes,
    per_sample_cd,
    read_log,
    resume_log,
    summarise,
    write_parquet,
)
from eval.outcomes import (
    NEAR_MISS_TTC,
    Safety,
    branch_progress,
    collision_partners,
    first_collision,
    first_collision_of,
    is_avoidable,
    min_ttc_any,
    safety_of,
)
from eval.planners import (
    Planner,
    PlannerObservation,
    WhatIfAnswer,
    expected_criticality,
    oracle_probs,
    order_plans,
)
from eval.worlds import ReplayWorld, SimWorld, scene_history
from merge_env.backends import BackendConfig, BackendKind, fixed_torch_threads, run_tasks
from merge_env.config import DEFAULT_TIME, Mode, TimeConfig
from merge_env.data.cases import read_cases
from merge_env.io import WorkingCopy, atomic_write_json, atomic_write_text, make_dir, run_lock
from merge_env.prediction.labelling import build_samples
from merge_env.prediction.prototypes import DEFAULT_PLAN_KINDS, HostPlanBatch, make_host_plans_batch
from merge_env.prediction.whatif import what_if_scenes
from merge_env.road import RoadGeometry
from merge_env.sim.branching import BranchResult, join_rows
from merge_env.sim.cases import simulate_cases
from merge_env.sim.drivers import DriverPreset, get_preset
from merge_env.sim.dynamics import ttc_of
from merge_env.sim.episodes import EpisodeBatch
from merge_env.sim.kernels import pair_ttc_rows
from merge_env.sim.state import HOST, TARGET, SceneState
from merge_env.tracks import road_of_cases
from predictors.family import mix_truth, truth_free, truth_weight
from predictors.registry import make_seeded

__all__ = [
    "DEFAULT_BATCH",
    "DEFAULT_PLAN_KINDS",
    "LOG_UPLOAD_EVERY_S",
    "MERGE_PLANS",
    "ORACLE",
    "RUN_LOCK",
    "ClosedLoopConfig",
    "DecisionInputs",
    "EpisodeLoop",
    "EpisodeResult",
    "EpisodeTask",
    "EpisodeView",
    "branch_outcomes",
    "branch_patterns",
    "check_run_seed",
    "collector_frozen",
    "complete_decision",
    "complete_decisions",
    "decide",
    "finish_decision",
    "nearest_pattern",
    "prepare_decision",
    "prepare_decisions",
    "run_closed_loop",
    "run_episode",
    "run_episodes",
    "train_predictor",
]

ORACLE = "oracle"
"""Predictor name of the oracle: acts on the simulator's branch truth (simulate mode only)."""

LOG_UPLOAD_EVERY_S = 30.0
"""Least time between two uploads of the decision log when ``out_dir`` is on a filesystem
without appends (an object store) [s]; the log is also uploaded when the run ends or stops."""

RUN_LOCK = ".lock"
"""Lock file of a closed-loop run in its output directory (:func:`merge_env.io.run_lock`): a second
run or ``--resume`` into a directory a run is writing is refused."""

EPISODE_SEED_STRIDE = 100_000
"""Episode ``i`` of a run with seed ``S`` uses simulator seed ``EPISODE_SEED_STRIDE * S + i``."""

MERGE_PLANS = frozenset({"merge_ahead", "merge_behind", "keep"})
"""Plan kinds that change lane into the merge lane (followed to their end once begun, see
:attr:`ClosedLoopConfig.commit_merges`)."""


@dataclass(frozen=True)
class ClosedLoopConfig:
    """Configuration of closed-loop episodes.

    Attributes:
        mode: ``simulate`` (branch truth, labels) or ``replay`` (recorded traffic, executed-only).
        preset: simulator preset name or :class:`~merge_env.sim.drivers.DriverPreset` (e.g. a
            calibrated preset file's) (simulate mode, and cases simulated for replay).
        decision_interval: time between decisions while the host has not merged [s].
        plan_kinds: candidate plan kinds (the plans are taken least to most progressive,
            :class:`~merge_env.prediction.prototypes.PlanKind` order).
        max_time: episode time limit [s].
        fsync_every: log lines between ``fsync`` calls (a due one waits for an episode's end,
            at most one per :data:`eval.decision_log.SYNC_EVERY_S`).
        time: time discretisation (``dt``, horizon, history).
        commit_merges: a chosen merge plan (``merge_ahead``, ``merge_behind``, ``keep``) whose
            body enters the merge lane within the horizon is followed to its end (or until the
            host enters the merge lane) before the next decision: a lane change, once begun, is
            not re-planned every interval. A merge plan that stays out of the merge lane (its
            lane change could not start safely) is re-planned at the next interval like
            ``wait``.
        near_miss_ttc: a branch (or episode) whose minimum TTC to any vehicle is below this is
            a near miss [s] (:func:`eval.outcomes.safety_of`; default 1.5 s).
    """

    mode: Mode = Mode.SIMULATE
    preset: str | DriverPreset = "i80_congested"
    decision_interval: float = 1.0
    plan_kinds: tuple[str, ...] = DEFAULT_PLAN_KINDS
    max_time: float = 60.0
    fsync_every: int = 20
    time: TimeConfig = field(default_factory=lambda: DEFAULT_TIME)
    commit_merges: bool = True
    near_miss_ttc: float = NEAR_MISS_TTC

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", Mode(self.mode))
        get_preset(self.preset)  # an unknown name fails here, naming the known ones
        object.__setattr__(self, "plan_kinds", tuple(str(k) for k in self.plan_kinds))
        order_plans(self.plan_kinds)  # validates the names
        dt = self.time.dt
        steps = self.decision_interval / dt
        if not (self.decision_interval > 0 and abs(steps - round(steps)) < 1e-9):
            raise ValueError(
                f"ClosedLoopConfig.decision_interval: must be a positive multiple of dt={dt} s, "
                f"got {self.decision_interval}"
            )
        if round(steps) > self.time.horizon_steps:
            raise ValueError("ClosedLoopConfig.decision_interval: must not exceed the horizon")
        if not self.max_time > self.time.horizon:
            raise ValueError(f"ClosedLoopConfig.max_time: must exceed the horizon, got {self.max_time}")
        if self.fsync_every < 1:
            raise ValueError("ClosedLoopConfig.fsync_every: must be >= 1")
        if not (isinstance(self.near_miss_ttc, (int, float)) and 0 <= self.near_miss_ttc < float("inf")):
            raise ValueError(f"ClosedLoopConfig.near_miss_ttc: must be a finite number >= 0 [s], got {self.near_miss_ttc!r}")

    @property
    def decision_steps(self) -> int:
        """Steps between decisions."""
        return round(self.decision_interval / self.time.dt)

    def to_json(self) -> dict[str, Any]:
        """The configuration as a JSON-ready dict (enums as their values)."""
        d = asdict(self)
        d["mode"] = self.mode.value
        return d


@dataclass(frozen=True)
class EpisodeResult:
    """Outcome of one closed-loop episode.

    Attributes:
        episode: index within the run. seed: simulator seed (or ``-1`` in replay).
        case_id: the replayed case (replay mode) or ``None``.
        merged: the host's front centre entered the merge lane and the episode had no collision
            (``collision_with`` is ``None``).
        time_to_merge: time from the episode start to the merge [s] (``None`` unless ``merged``).
        collision: the episode ended on a collision (``collision_with`` is not ``None``).
        end_reason: ``"merged"``, ``"collision"``, ``"ramp_end"``, ``"timeout"`` or ``"log_end"``.
        n_decisions: decisions taken. duration: simulated time [s].
        labels: count per :class:`DecisionLabel` value.
        decisions: the completed decision records.
        trajectory: ``(S, V, 4)`` kinematics of every vehicle over the episode.
        present: ``(S, V)`` which vehicle slots hold a vehicle at each step.
        length, width: ``(V,)`` vehicle bodies [m]. road: the episode's road (with
            ``present`` and the bodies: what :meth:`scenes` draws).
        collision_with: the host's collision partner (:func:`eval.outcomes.collision_partners`:
            ``"target"``, ``"front"``, ``"traffic:<slot>"``, ``"road"`` for a host that ran out of
            ramp, ``"target-<partner>"`` for a collision of the target alone) or ``None``.
        entered_merge_lane: the host's front centre entered the merge lane (collision or not).
        min_ttc: smallest TTC between the host and any vehicle over the episode [s] (``inf``:
            never closing in; :func:`eval.outcomes.min_ttc_any`).
        safety: :class:`eval.outcomes.Safety` of the episode (``min_ttc`` against
            :attr:`ClosedLoopConfig.near_miss_ttc`).
    """

    episode: int
    seed: int
    case_id: str | None
    merged: bool
    time_to_merge: float | None
    collision: bool
    end_reason: str
    n_decisions: int
    duration: float
    labels: dict[str, int]
    decisions: tuple[dict[str, Any], ...] = field(repr=False)
    trajectory: NDArray[np.float64] = field(repr=False)
    collision_with: str | None = None
    entered_merge_lane: bool = False
    min_ttc: float = float("inf")
    safety: str = Safety.SAFE.value
    present: NDArray[np.bool_] | None = field(default=None, repr=False)
    length: NDArray[np.float64] | None = field(default=None, repr=False)
    width: NDArray[np.float64] | None = field(default=None, repr=False)
    road: RoadGeometry | None = field(default=None, repr=False)

    def scenes(self) -> list[SceneState]:
        """The episode as one :class:`~merge_env.sim.state.SceneState` per step (a batch of one),
        e.g. for :func:`merge_env.envs.render.render_episode_gif`.

        Raises:
            ValueError: the result carries no bodies or presence (made by hand).
        """
        if self.present is None or self.length is None or self.width is None:
            raise ValueError("EpisodeResult.scenes: the result has no presence or vehicle bodies")
        out = []
        for k in range(self.trajectory.shape[0]):
            kin = self.trajectory[k]
            out.append(SceneState.create(x=kin[None, :, 0], y=kin[None, :, 1], v=kin[None, :, 2],
                                         length=self.length[None], width=self.width[None],
                                         present=self.present[k][None]))
        return out

    def record(self, planner: str, predictor: str, mode: Mode) -> dict[str, Any]:
        """The ``"episode"`` log record (``min_ttc`` ``null``: never closing in)."""
        return {
            "record": "episode", "planner": planner, "predictor": predictor, "mode": Mode(mode).value,
            "episode": self.episode, "episode_seed": self.seed, "case_id": self.case_id,
            "merged": self.merged, "time_to_merge": self.time_to_merge, "collision": self.collision,
            "collision_with": self.collision_with, "entered_merge_lane": self.entered_merge_lane,
            "min_ttc": self.min_ttc if np.isfinite(self.min_ttc) else None, "safety": self.safety,
            "end_reason": self.end_reason, "n_decisions": self.n_decisions,
            "duration": self.duration, "labels": self.labels,
        }  # fmt: skip


# ----------------------------------------------------------------------------- helpers
def nearest_pattern(target_x: NDArray[np.float64], prototypes_x: NDArray[np.float64]) -> NDArray[np.int64]:
    """Index of the prototype nearest to a realised target future, by RMSE of ``x``.

    Args:
        target_x: ``(..., T)`` realised target front positions [m].
        prototypes_x: ``(..., M, T)`` prototype positions [m].

    Returns:
        ``(...)`` int64 pattern indices (ties: the least aggressive).
    """
    tx = np.asarray(target_x, dtype=np.float64)
    px = np.asarray(prototypes_x, dtype=np.float64)
    if px.shape[:-2] != tx.shape[:-1] or px.shape[-1] != tx.shape[-1]:
        raise ValueError(f"nearest_pattern: target {tx.shape} and prototypes {px.shape} disagree")
    rmse = np.sqrt(np.mean((px - tx[..., None, :]) ** 2, axis=-1))
    return np.argmin(rmse, axis=-1).astype(np.int64)


def pair_ttc_log(kin: NDArray[np.float64], length: NDArray[np.float64], width: NDArray[np.float64]) -> NDArray[np.float64]:
    """TTC between host and target per step, ``(S,)`` [s], of a kinematics log ``kin (S, V, 4)``
    with body sizes ``(V,)`` (:func:`merge_env.sim.dynamics.ttc_of`, the definition of
    :attr:`merge_env.sim.simulator.BranchResult.min_ttc`)."""
    if kin.ndim == 3 and np.ndim(length) == 1 and np.ndim(width) == 1:
        # one log: the host and target columns straight to the kernel (ttc_of's broadcast, without it)
        n = kin.shape[0]
        h, t = kin[:, HOST], kin[:, TARGET]
        cols = [np.ascontiguousarray(c) for c in (h[:, 0], h[:, 1], h[:, 2])]
        cols += [np.full(n, float(length[HOST])), np.full(n, float(width[HOST]))]
        cols += [np.ascontiguousarray(c) for c in (t[:, 0], t[:, 1], t[:, 2])]
        cols += [np.full(n, float(length[TARGET])), np.full(n, float(width[TARGET]))]
        return pair_ttc_rows(*cols)
    return ttc_of(kin[..., 0], kin[..., 1], kin[..., 2], length, width)


class _Uniform:
    """Predictor stand-in used to build prototypes when the oracle decides."""

    rows_independent = True  # every row the same constant (merge_env.prediction.whatif.rows_independent)

    def predict_proba(self, queries: Any) -> NDArray[np.float64]:
        m = queries.n_patterns
        return np.full((queries.n_samples, m), 1.0 / m)


_UNIFORM = _Uniform()


# ----------------------------------------------------------------------------- episode
def _finite_or_none(values: Any) -> list[Any]:
    """A (nested) list of floats of an array with non-finite values as ``None`` (JSON)."""
    return _finite_list(np.asarray(values, dtype=np.float64).tolist())


def _finite_list(values: list[Any]) -> list[Any]:
    """:func:`_finite_or_none` of a (nested) list of Python floats."""
    if values and isinstance(values[0], list):
        return [_finite_list(v) for v in values]
    isfinite = math.isfinite
    return [x if isfinite(x) else None for x in values]


@dataclass(frozen=True, eq=False)
class DecisionInputs:
    """What a decision at step ``k`` knows before any branch is simulated
    (:func:`prepare_decision`): the planner's observation, the candidate plans and the what-if
    answer with its safety inputs.

    Attributes:
        k: the step. obs: the planner's observation. host_plans: the ``K`` candidate plans,
        least to most progressive. res: the what-if result (:func:`merge_env.prediction.whatif.what_if`).
        w_truth: the weight the predictor mixes the branch truth in with (0: none).
    """

    k: int
    obs: PlannerObservation
    host_plans: Any
    res: Any
    w_truth: float

    @property
    def plans(self) -> NDArray[np.float64]:
        """``(K, T, 2)`` the candidate plans (what a branch rolls out)."""
        return self.host_plans.plans


def prepare_decision(
    world: SimWorld | ReplayWorld | EpisodeView, predictor: Any, log: list[NDArray[np.float64]] | NDArray[np.float64], k: int,
    cfg: ClosedLoopConfig, *, is_oracle: bool = False,
) -> DecisionInputs:
    """The first half of :func:`decide`: the candidate plans and the what-if answer at step ``k``
    (``log``: ``(V, 4)`` kinematics of every step so far, the last is now, as a list or one
    ``(S, V, 4)`` array)."""
    return prepare_decisions([(world, predictor, log, k, is_oracle)], cfg)[0]


def prepare_decisions(
    items: Sequence[tuple[SimWorld | ReplayWorld | EpisodeView, Any, list[NDArray[np.float64]] | NDArray[np.float64], int, bool]],
    cfg: ClosedLoopConfig,
) -> list[DecisionInputs]:
    """:func:`prepare_decision` for many episodes at once, ``items`` of ``(world, predictor, log,
    k, is_oracle)``: the candidate plans of all in one
    :func:`~merge_env.prediction.prototypes.make_host_plans_batch` call, the what-if answers of
    the episodes sharing a predictor in one :func:`~merge_env.prediction.whatif.what_if_scenes`
    call (the predictor asked per episode); entry ``i`` equals ``prepare_decision(*items[i])``."""
    time = cfg.time
    if not items:
        return []
    road = items[0][0].road
    dims = np.stack([np.stack([w.length[:3] for w, *_ in items]), np.stack([w.width[:3] for w, *_ in items])],
                    axis=-1)
    hist = np.stack([scene_history(log, time.history_steps) for _, _, log, _, _ in items])
    obs = PlannerObservation.from_scenes(hist, dims, road, [it[3] * time.dt for it in items])
    plans = make_host_plans_batch(hist, dims, road, cfg.plan_kinds, time)  # least to most progressive
    # a family member that mixes with the oracle predicts without it here; the truth is mixed in
    # below, once the branches are known (predictors.family)
    w_truth = [0.0 if it[4] else truth_weight(it[1]) for it in items]
    groups: dict[int, list[int]] = {}
    askers: dict[int, Any] = {}
    for i, (_, predictor, _, _, is_oracle) in enumerate(items):
        asker = _UNIFORM if is_oracle else truth_free(predictor)
        groups.setdefault(id(asker), []).append(i)
        askers[id(asker)] = asker
    res: list[Any] = [None] * len(items)
    for key, idx in groups.items():
        # the one decision core: plans, what-if and their safety inputs, as env.what_if answers
        sub = HostPlanBatch(plans.plans[idx], plans.kinds)
        got = what_if_scenes(hist[idx], dims[idx], sub, askers[key], road, time,
                             others=[items[i][0].merge_lane_others() for i in idx])
        for i, r in zip(idx, got):
            res[i] = r
    return [DecisionInputs(it[3], obs[i], plans.scene(i), res[i], w_truth[i]) for i, it in enumerate(items)]


def decide(
    world: SimWorld | ReplayWorld,
    planner: Planner,
    predictor: Any,
    log: list[NDArray[np.float64]] | NDArray[np.float64],
    k: int,
    cfg: ClosedLoopConfig,
    *,
    is_oracle: bool = False,
    names_in_record: tuple[str, str, int, int, int] = ("planner", "predictor", 0, 0, 0),
) -> dict[str, Any]:
    """One decision at step ``k``: candidate plans, what-if prediction, (simulate mode) branch
    truth, plan-level safety quantities and the planner's choice (:func:`prepare_decision`,
    the world's branch of the plans, :func:`finish_decision`).

    Args:
        world: the episode's world. planner: the planner. predictor: a fitted predictor
        (ignored when ``is_oracle``). log: ``(V, 4)`` kinematics of every step so far (the last
        is now; a list of frames or one ``(S, V, 4)`` array). k: the step. cfg: episode configuration.
        names_in_record: ``(planner_name, predictor_name, episode, episode_seed, decision)``.

    Returns:
        The decision record, with two private keys for :func:`complete_decision`: ``"_k"`` (the
        step) and ``"_protos_x"`` (the executed plan's prototypes, ``(M, T)``), and
        ``"_plan"`` (the chosen plan ``(T, 2)``).
    """
    inputs = prepare_decision(world, predictor, log, k, cfg, is_oracle=is_oracle)
    br = world.branch(inputs.plans) if cfg.mode is Mode.SIMULATE else None
    return finish_decision(world, planner, inputs, br, cfg, is_oracle=is_oracle,
                           names_in_record=names_in_record)


def finish_decision(
    world: SimWorld | ReplayWorld | EpisodeView, planner: Planner, inputs: DecisionInputs,
    br: BranchResult | None, cfg: ClosedLoopConfig, *, is_oracle: bool = False,
    names_in_record: tuple[str, str, int, int, int] = ("planner", "predictor", 0, 0, 0),
    outcomes: tuple[list[str | None], NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]] | None = None,
    branch_pattern: NDArray[np.int64] | None = None,
) -> dict[str, Any]:
    """The second half of :func:`decide`: from the decision's inputs and (simulate mode) the
    branch ``br`` of its plans, the branch truth, the planner's choices and the record
    (``outcomes``: :func:`branch_outcomes` of ``br`` when already known; ``branch_pattern``:
    ``(K,)`` :func:`nearest_pattern` of the branches' target futures to the prototypes, when
    already known)."""
    dt = cfg.time.dt
    simulate = cfg.mode is Mode.SIMULATE
    pname, prname, episode, seed, n_dec = names_in_record
    k, obs, res, w_truth = inputs.k, inputs.obs, inputs.res, inputs.w_truth
    plans, names = inputs.host_plans.plans, inputs.host_plans.names
    protos_x = np.asarray(res.prototypes[..., 0])
    cl = res.clearances()
    clearances = cl.as_dict()
    clearance, t_clear, f_clear, r_margin = cl.front_clearance, cl.target_clearance, cl.traffic_clearance, cl.ramp_margin
    # the what-if result's arrays are read-only and its probabilities checked (what_if_scenes):
    # the answers are made of them without copying and checking them again
    pattern_names = tuple(res.pattern_names)
    predicted = WhatIfAnswer.of_checked(res.probs, res.criticality, names, pattern_names, **clearances)
    truth_choice = None
    bpat = bcol = bttc = None
    out_fields: dict[str, Any] = {
        "branch_collision_with": None, "branch_min_ttc_any": None, "branch_safety": None,
        "branch_entered": None, "branch_x_end": None, "safety": None, "avoidable": None,
    }  # fmt: skip
    if simulate:
        if br is None:
            raise ValueError("finish_decision: simulate mode needs the branch of the plans")
        bpat = nearest_pattern(br.target[..., 0], protos_x) if branch_pattern is None else branch_pattern
        truth = WhatIfAnswer.of_checked(oracle_probs(bpat, res.probs.shape[1]), res.criticality, names,
                                        pattern_names, **clearances)
        if w_truth > 0:
            predicted = replace(predicted, probs=mix_truth(predicted.probs, bpat, w_truth))
        bcol, bttc = br.collision, br.min_ttc
        answer = truth if is_oracle else predicted
        decision = planner.decide(obs, answer)
        # a planner without memory is asked once when the truth's answer cannot change its
        # choice: the oracle's answer is the truth, and a planner that ignores the predictions
        # sees the same clearances and criticalities in both (Planner.stateless)
        same = is_oracle or not getattr(planner, "uses_predictions", True)
        if same and getattr(planner, "stateless", False) is True:
            truth_choice = decision.index
        else:
            truth_choice = planner.decide(obs, truth).index
        partners, ttc_any, entered, x_end = (outcomes if outcomes is not None
                                             else branch_outcomes([(world, br)])[0])
        safety = [safety_of(p, t, cfg.near_miss_ttc) for p, t in zip(partners, ttc_any)]
        chosen = decision.index
        label = label_decision(chosen, truth_choice, safety, entered, x_end)
        out_fields.update(
            branch_collision_with=partners, branch_min_ttc_any=_finite_or_none(ttc_any),
            branch_safety=[v.value for v in safety], branch_entered=entered.tolist(),
            branch_x_end=x_end.tolist(), safety=safety[chosen].value,
            avoidable=is_avoidable(safety, chosen),
        )  # fmt: skip
    else:
        answer = predicted
        decision = planner.decide(obs, answer)
        chosen = decision.index
        label = label_decision(chosen, None)
    return {
        "record": "decision", "planner": pname, "predictor": prname,
        "mode": cfg.mode.value, "episode": episode, "episode_seed": seed,
        "decision": n_dec, "step": k, "time": k * dt, "state": obs.as_dict(),
        "plan_names": list(names), "pattern_names": list(res.pattern_names),
        "probs": answer.probs.tolist(), "criticality": answer.criticality.tolist(),
        "expected_criticality": expected_criticality(answer.probs, answer.criticality).tolist(),
        "front_clearance": _finite_or_none(clearance),
        "target_clearance": _finite_or_none(t_clear),
        "traffic_clearance": _finite_or_none(f_clear),
        "ramp_margin": _finite_or_none(r_margin),
        "chosen": chosen, "chosen_name": names[chosen], "reason": decision.reason,
        "truth_source": (TruthSource.BRANCH if simulate else TruthSource.EXECUTED_ONLY).value,
        "branch_pattern": None if bpat is None else bpat.tolist(),
        "branch_collision": None if bcol is None else np.asarray(bcol).tolist(),
        "branch_min_ttc": None if bttc is None else _finite_or_none(bttc),
        **out_fields,
        "truth_choice": truth_choice,
        "truth_choice_name": None if truth_choice is None else names[truth_choice],
        "label": label.value,
        "_k": k, "_protos_x": protos_x[chosen], "_plan": plans[chosen],
        "_enters": bool(np.isfinite(clearance[chosen])),  # the plan's body enters the merge lane
    }  # fmt: skip


def branch_outcomes(
    items: Sequence[tuple[SimWorld | ReplayWorld | EpisodeView, BranchResult]],
) -> list[tuple[list[str | None], NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]]:
    """What the branches of several decisions met, computed for all at once: per item
    ``(world, branch)`` the host's first collision partner of each plan
    (:func:`eval.outcomes.first_collision`; from the overlaps and road events the roll-out
    recorded, :func:`eval.outcomes.first_collision_of`, when it did), its minimum TTC to any vehicle
    (:func:`eval.outcomes.min_ttc_any`, [s]) and whether / how far it progressed
    (:func:`eval.outcomes.branch_progress`: entered ``(K,)``, front position at the end ``(K,)`` [m])."""
    if not items:
        return []
    road = items[0][0].road
    ks = [br.states.shape[0] for _, br in items]
    joined = join_rows([br for _, br in items])  # one block of a batched roll-out: no copy
    states = joined.states
    def rows(values: list[NDArray[Any]]) -> NDArray[Any]:  # (K_all, V) per roll-out
        return np.repeat(np.stack(values), ks, axis=0)

    length = rows([np.asarray(w.length) for w, _ in items])
    width = rows([np.asarray(w.width) for w, _ in items])
    present = rows([w.present() for w, _ in items])
    if all(br.host_overlaps is not None and br.target_overlaps is not None and br.host_road is not None
           for _, br in items):
        # the roll-outs recorded their collisions and road events: the same partners, not recomputed
        assert joined.host_overlaps is not None and joined.target_overlaps is not None
        assert joined.host_road is not None
        partners, _ = first_collision_of(joined.host_overlaps, joined.target_overlaps, joined.host_road)
    else:
        partners, _ = first_collision(states, length, width, present, road)
    ttc_any = min_ttc_any(states, length[:, None], width[:, None], present[:, None])
    entered, x_end = branch_progress(states[:, :, HOST], road)
    out = []
    lo = 0
    for k in ks:
        out.append((partners[lo: lo + k], ttc_any[lo: lo + k], entered[lo: lo + k], x_end[lo: lo + k]))
        lo += k
    return out


def branch_patterns(items: Sequence[tuple[DecisionInputs, BranchResult]]) -> list[NDArray[np.int64]]:
    """The branch truth of several decisions at once: per item ``(inputs, branch)`` the ``(K,)``
    :func:`nearest_pattern` of each plan's branch target future to that plan's prototypes
    (what :func:`finish_decision` computes for one)."""
    if not items:
        return []
    tx = np.concatenate([br.target[..., 0] for _, br in items])  # (K_all, T)
    px = np.concatenate([np.asarray(d.res.prototypes[..., 0]) for d, _ in items])  # (K_all, M, T)
    g = nearest_pattern(tx, px)
    out, lo = [], 0
    for _, br in items:
        k = br.target.shape[0]
        out.append(g[lo: lo + k])
        lo += k
    return out


def complete_decision(
    rec: dict[str, Any], log: list[NDArray[np.float64]] | NDArray[np.float64], length: NDArray[np.float64],
    width: NDArray[np.float64], horizon_steps: int, full: bool, collision_step: int = -1,
) -> dict[str, Any]:
    """Complete a decision record of :func:`decide` (in place; returned) once its horizon has
    passed (``full``) or the episode ended first: the target's realised pattern, C and D of the
    prediction acted on, the realised minimum TTC and whether a collision involving host or
    target happened within the horizon (``collision_step``: the step of the episode's
    collision, -1 none)."""
    return complete_decisions([(rec, log, length, width, full, collision_step)], horizon_steps)[0]


def complete_decisions(
    items: Sequence[tuple[dict[str, Any], list[NDArray[np.float64]] | NDArray[np.float64], NDArray[np.float64],
                          NDArray[np.float64], bool, int]],
    horizon_steps: int,
) -> list[dict[str, Any]]:
    """:func:`complete_decision` of many records at once, ``items`` of ``(rec, log, length,
    width, full, collision_step)`` (e.g. of several episodes whose decisions' horizons passed at
    the same step): the records with a complete horizon in one vectorised pass (the realised
    patterns, C and D, the TTCs), the others one by one; the same values as one at a time.
    Returns the records (completed in place)."""
    t_h = horizon_steps
    segs: list[NDArray[np.float64]] = []
    whole: list[int] = []
    for j, (rec, log, _, _, full, _) in enumerate(items):
        k0 = rec["_k"]
        if isinstance(log, np.ndarray):
            seg = log[k0 + 1 : k0 + t_h + 1]
        else:
            seg = np.stack(log[k0 + 1 : k0 + t_h + 1]) if len(log) > k0 + 1 else np.zeros((0, *log[0].shape))
        segs.append(seg)
        if full and seg.shape[0] == t_h:
            whole.append(j)
    ttc_rows: dict[int, NDArray[np.float64]] = {}
    if whole:
        recs = [items[j][0] for j in whole]
        seg_w = np.stack([segs[j] for j in whole])  # (R, T, V, 4)
        protos = np.stack([rec["_protos_x"] for rec in recs])  # (R, M, T)
        g = nearest_pattern(seg_w[:, :, TARGET, 0], protos)
        probs_exec = np.array([rec["probs"][rec["chosen"]] for rec in recs], dtype=np.float64)
        crit_exec = np.array([rec["criticality"][rec["chosen"]] for rec in recs], dtype=np.float64)
        c_val, d_val = per_sample_cd(probs_exec, g, crit_exec)
        for rec, gi, ci, di in zip(recs, g.tolist(), c_val.tolist(), d_val.tolist()):
            rec.update(realised_pattern=gi, realised_complete=True, C=ci, D=di)
        lengths = np.stack([items[j][2] for j in whole])[:, None, :]
        widths = np.stack([items[j][3] for j in whole])[:, None, :]
        ttc_w = ttc_of(seg_w[..., 0], seg_w[..., 1], seg_w[..., 2], lengths, widths)  # (R, T)
        ttc_rows = dict(zip(whole, ttc_w))
    out = []
    for j, (rec, _, length, width, _, collision_step) in enumerate(items):
        k0 = rec.pop("_k")
        for key in ("_protos_x", "_plan", "_enters"):
            rec.pop(key, None)
        seg = segs[j]
        if j in ttc_rows:
            ttc = ttc_rows[j]
        else:
            rec.update(realised_pattern=None, realised_complete=False, C=None, D=None)
            ttc = pair_ttc_log(seg, length, width) if seg.shape[0] else np.array([np.inf])
        mt = float(np.min(ttc))
        rec["min_ttc"] = mt if np.isfinite(mt) else None  # None: never closing in (inf)
        rec["collision"] = bool(np.any(ttc == 0.0)) or (collision_step >= 0 and k0 < collision_step <= k0 + t_h)
        out.append(rec)
    return out


def _check_predictor(predictor: Any, simulate: bool, case: Any) -> bool:
    """Validate ``run_episode``'s predictor and mode; returns whether it is the oracle."""
    is_oracle = isinstance(predictor, str) and predictor == ORACLE
    if isinstance(predictor, str) and not is_oracle:
        raise ValueError(f"run_episode: predictor must be a fitted predictor or {ORACLE!r}, got {predictor!r}")
    if not is_oracle and not callable(getattr(predictor, "predict_proba", None)):
        raise ValueError(f"run_episode: predictor {type(predictor).__name__} has no predict_proba")
    if not simulate and truth_weight(predictor) > 0:
        raise ValueError("run_episode: a predictor that mixes with the oracle needs simulate mode")
    if not simulate and is_oracle:
        raise ValueError("run_episode: the oracle needs simulate mode (replay has no branch truth)")
    if not simulate and case is None:
        raise ValueError("run_episode: replay mode needs a case")
    return is_oracle


def _replay_road(case: Any) -> RoadGeometry:
    """The road a replayed case was recorded on (its ``meta["road"]``,
    :func:`merge_env.tracks.road_of_cases`; an error if it names no preset)."""
    return road_of_cases([case], source=f"case {case.case_id}")


class EpisodeView:
    """One live episode of an :class:`~merge_env.sim.episodes.EpisodeBatch` seen as a world
    (the interface of :class:`eval.worlds.SimWorld` that :class:`EpisodeLoop` reads; branching
    and stepping are done for the whole batch by :func:`run_episodes`)."""

    def __init__(self, engine: EpisodeBatch, episode: int, max_steps: int) -> None:
        self.engine, self.id, self.max_steps = engine, episode, max_steps
        self.road = engine.road
        self.length, self.width = engine.bodies(episode)

    @property
    def handed_over(self) -> bool:
        """Whether the host is driven by its model."""
        return self.engine.handed_over(self.id)

    def kinematics(self) -> NDArray[np.float64]:
        """``(V, 4)`` current ``(x, y, v, a)``."""
        return self.engine.kinematics(self.id)

    def present(self) -> NDArray[np.bool_]:
        """``(V,)`` which vehicle slots hold a vehicle now."""
        return self.engine.present(self.id)

    def merge_lane_others(self) -> NDArray[np.float64]:
        """``(V', 3)`` ``(x, v, length)`` of the merge-lane vehicles but host and target."""
        return self.engine.merge_lane_others(self.id)

    def merged(self) -> bool:
        """Whether the host's reference point has entered the merge lane."""
        return self.engine.merge_step(self.id) >= 0

    def merge_step(self) -> int:
        """The merge step (-1 before)."""
        return self.engine.merge_step(self.id)

    def hand_over(self) -> None:
        """The host's driver model takes over (:meth:`merge_env.sim.episodes.EpisodeBatch.hand_over`)."""
        self.engine.hand_over([self.id])

    def terminal(self) -> str | None:
        """What ends the episode now (``"collision"``, ``"ramp_end"`` or ``None``)."""
        return self.engine.terminal(self.id)


class EpisodeLoop:
    """The bookkeeping of one closed-loop episode, step by step: when to decide, which plan
    point the host follows, the log, the completion of decisions and the result. Shared by
    :func:`run_episode` (one world stepped alone) and :func:`run_episodes` (many episodes in one
    :class:`~merge_env.sim.episodes.EpisodeBatch`), so both take the same decisions.

    Per step: :meth:`wants_decision` (then :func:`prepare_decision`, the branch,
    :meth:`decide`), :meth:`command` (the host point to step the world with, ``None``: the
    host model drives), the world's step, :meth:`observe` (True once the episode is over), and
    at the end :meth:`result`.
    """

    def __init__(self, world: SimWorld | ReplayWorld | EpisodeView, planner: Planner, predictor: Any,
                 cfg: ClosedLoopConfig, *, is_oracle: bool, seed: int, case: Any, episode: int,
                 planner_name: str, predictor_name: str,
                 on_decision: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.world, self.planner, self.predictor, self.cfg = world, planner, predictor, cfg
        self.is_oracle, self.seed, self.case, self.episode = is_oracle, seed, case, episode
        self.names = (planner_name, predictor_name)
        self.on_decision = on_decision
        planner.reset()
        kin0 = world.kinematics()
        # the episode's kinematics and presence, one row per step so far (at most max_steps + 1)
        self._kin = np.empty((world.max_steps + 1, *kin0.shape))
        self._pres = np.empty((world.max_steps + 1, kin0.shape[0]), bool)
        self._kin[0], self._pres[0] = kin0, world.present()
        self._n = 1
        # the world's merge step, read once per step (it changes only when the world steps)
        self._merge_step = world.merge_step()
        self._t_h = cfg.time.horizon_steps
        self.partner: str | None = None
        self.pending: list[dict[str, Any]] = []
        self.due: list[dict[str, Any]] = []  # horizon passed, left by observe(defer=True)
        self.done_records: list[dict[str, Any]] = []
        self.labels = {lab.value: 0 for lab in DecisionLabel}
        self.plan: NDArray[np.float64] | None = None
        self.plan_pos = 0
        self.plan_name = ""
        self.plan_enters = False
        self.n_dec = 0
        self.last_dec_step = -1
        self.end_reason = "timeout"
        self.collision_step = -1
        self.k = 0

    def wants_decision(self) -> bool:
        """Whether a decision is due now (not merged, no committed merge plan running, the
        decision interval passed)."""
        cfg, k = self.cfg, self.k
        committed = (
            cfg.commit_merges and self.plan is not None and self.plan_pos < self.plan.shape[0]
            and self.plan_name in MERGE_PLANS and self.plan_enters
        )  # fmt: skip
        return (self._merge_step < 0 and not committed
                and (self.last_dec_step < 0 or k - self.last_dec_step >= cfg.decision_steps))

    def prepare(self) -> DecisionInputs:
        """:func:`prepare_decision` now."""
        return prepare_decisions([self.inputs_args()], self.cfg)[0]

    @property
    def log(self) -> NDArray[np.float64]:
        """``(S, V, 4)`` kinematics of every step so far (the last is now; a view)."""
        return self._kin[: self._n]

    def inputs_args(self) -> tuple[Any, Any, NDArray[np.float64], int, bool]:
        """The ``(world, predictor, log, k, is_oracle)`` item of :func:`prepare_decisions` now."""
        return (self.world, self.predictor, self._kin[: self._n], self.k, self.is_oracle)

    def decide(self, inputs: DecisionInputs, br: BranchResult | None, outcomes: Any = None,
               branch_pattern: NDArray[np.int64] | None = None) -> None:
        """:func:`finish_decision` with the branch ``br`` (and its :func:`branch_outcomes`, when
        known); the chosen plan is executed from now."""
        rec = finish_decision(self.world, self.planner, inputs, br, self.cfg, is_oracle=self.is_oracle,
                              names_in_record=(*self.names, self.episode, self.seed, self.n_dec),
                              outcomes=outcomes, branch_pattern=branch_pattern)
        self.plan, self.plan_pos = rec["_plan"], 0
        self.plan_name, self.plan_enters = rec["chosen_name"], rec["_enters"]
        self.pending.append(rec)
        self.n_dec += 1
        self.last_dec_step = self.k

    def command(self) -> NDArray[np.float64] | None:
        """The host's next plan point ``(2,)`` [m], or ``None`` (handed over to its model; a
        merged host is handed over here, an episode of the batched engine by its next step with
        every other host given None)."""
        w = self.world
        if self._merge_step >= 0 and not w.handed_over:
            if not isinstance(w, EpisodeView):  # the engine's step hands all merged hosts over at once
                w.hand_over()
            return None
        if self.plan is not None and self.plan_pos < self.plan.shape[0] and not w.handed_over:
            self.plan_pos += 1
            return self.plan[self.plan_pos - 1]
        return None

    def _complete(self, rec: dict[str, Any], full: bool) -> None:
        w = self.world
        complete_decision(rec, self._kin[: self._n], w.length, w.width, self.cfg.time.horizon_steps,
                          full, self.collision_step)
        self.completed(rec)

    def completed(self, rec: dict[str, Any]) -> None:
        """Take a record of :attr:`due` completed (:func:`complete_decisions`): counted, kept and
        handed to ``on_decision``."""
        self.done_records.append(rec)
        self.labels[rec["label"]] += 1
        if self.on_decision is not None:
            self.on_decision(rec)

    def due_items(self) -> list[tuple[dict[str, Any], NDArray[np.float64], NDArray[np.float64],
                                      NDArray[np.float64], bool, int]]:
        """The :func:`complete_decisions` items of the records :meth:`observe` found due
        (``observe(defer=True)``), taken out of :attr:`due`; hand each completed record to
        :meth:`completed`, in order, before the next step or :meth:`result`."""
        w, log = self.world, self._kin[: self._n]
        items = [(rec, log, w.length, w.width, True, self.collision_step) for rec in self.due]
        self.due = []
        return items

    def observe(self, defer: bool = False,
                seen: tuple[NDArray[np.float64], NDArray[np.bool_], int, str | None] | None = None) -> bool:
        """Record the world after its step; True when the episode is over. The decisions whose
        horizon has passed are completed now, or with ``defer`` left in :attr:`due` for the
        caller to complete (:meth:`due_items`; the batched engine completes every episode's at
        once). ``seen``: the world's ``(kinematics, present, merge_step, terminal)`` now when the
        caller has them (:meth:`merge_env.sim.episodes.EpisodeBatch.observations`, read for all
        episodes at once), else they are read from the world."""
        w, k, t_h = self.world, self.k, self._t_h
        self.k += 1
        n = self._n
        if seen is None:
            seen = (w.kinematics(), w.present(), w.merge_step(), w.terminal())
        self._kin[n], self._pres[n], self._merge_step, reason = seen
        self._n = n + 1
        if reason is not None:
            self.partner = collision_partners(self._kin[n][None], w.length, w.width, self._pres[n], w.road)[0]
        if reason == "collision":
            self.collision_step = k + 1
        while self.pending and self.pending[0]["_k"] + t_h <= k + 1:
            if defer:
                self.due.append(self.pending.pop(0))
            else:
                self._complete(self.pending.pop(0), True)
        if reason is not None:
            self.end_reason = reason
            return True
        if self._merge_step >= 0 and (self.last_dec_step < 0 or k + 1 >= self.last_dec_step + t_h):
            self.end_reason = "merged"
            return True
        if self.k >= w.max_steps:
            self.end_reason = "timeout" if self.cfg.mode is Mode.SIMULATE else "log_end"
            return True
        return False

    def result(self) -> EpisodeResult:
        """The :class:`EpisodeResult` (the decisions still open are completed, short)."""
        w, dt = self.world, self.cfg.time.dt
        while self.pending:
            self._complete(self.pending.pop(0), False)
        ms = w.merge_step()
        partner = self.partner
        merged = ms >= 0 and partner is None
        traj, pres = self._kin[: self._n].copy(), self._pres[: self._n].copy()
        ttc = float(min_ttc_any(traj, w.length, w.width, pres))
        case = self.case
        return EpisodeResult(
            episode=self.episode, seed=int(self.seed), case_id=None if case is None else str(case.case_id),
            merged=merged, time_to_merge=float(ms * dt) if merged else None,
            collision=partner is not None, end_reason=self.end_reason, n_decisions=self.n_dec,
            duration=(self._n - 1) * dt, labels=self.labels, decisions=tuple(self.done_records),
            trajectory=traj, collision_with=partner, entered_merge_lane=ms >= 0, min_ttc=ttc,
            safety=safety_of(partner, ttc, self.cfg.near_miss_ttc).value, present=pres,
            length=np.array(w.length), width=np.array(w.width), road=w.road,
        )  # fmt: skip


def run_episode(
    planner: Planner,
    predictor: Any,
    *,
    seed: int = 0,
    case: Any = None,
    config: ClosedLoopConfig | None = None,
    episode: int = 0,
    planner_name: str | None = None,
    predictor_name: str = "predictor",
    on_decision: Callable[[dict[str, Any]], None] | None = None,
) -> EpisodeResult:
    """Run one closed-loop episode: the loop of :func:`decide`, executing the chosen plan, and
    :func:`complete_decision` (:class:`EpisodeLoop` on one world).

    Args:
        planner: the planner (its :meth:`~eval.planners.Planner.reset` is called first).
        predictor: a fitted predictor (``predict_proba``) or :data:`ORACLE` (simulate mode).
        seed: simulator seed (simulate mode).
        case: the recorded case to replay (replay mode).
        config: episode configuration.
        episode: episode index written in the records.
        planner_name, predictor_name: names written in the records.
        on_decision: called with each completed decision record, in order (e.g. a log writer).

    Returns:
        The :class:`EpisodeResult`.

    Raises:
        ValueError: the oracle in replay mode, a missing case in replay mode, or bad inputs.
    """
    cfg = config or ClosedLoopConfig()
    simulate = cfg.mode is Mode.SIMULATE
    is_oracle = _check_predictor(predictor, simulate, case)
    if simulate:
        world: SimWorld | ReplayWorld = SimWorld(seed, cfg)
    else:
        world = ReplayWorld(case, cfg, _replay_road(case))
        seed = -1
    loop = EpisodeLoop(world, planner, predictor, cfg, is_oracle=is_oracle, seed=seed, case=case,
                       episode=episode, planner_name=planner_name or planner.name,
                       predictor_name=predictor_name, on_decision=on_decision)
    if world.max_steps > 0:
        while True:
            if loop.wants_decision():
                loop.decide(*_with_branch(loop.prepare(), world, cfg))
            world.step(loop.command())
            if loop.observe():
                break
    return loop.result()


def _with_branch(inputs: DecisionInputs, world: SimWorld | ReplayWorld, cfg: ClosedLoopConfig
                 ) -> tuple[DecisionInputs, BranchResult | None]:
    return inputs, (world.branch(inputs.plans) if cfg.mode is Mode.SIMULATE else None)


@dataclass(frozen=True)
class EpisodeTask:
    """One episode of a run for :func:`run_episodes`: its index, simulator seed and the planner
    and predictor (by name and object) that drive it."""

    episode: int
    seed: int
    planner_name: str
    planner: Planner
    predictor_name: str
    predictor: Any


DEFAULT_BATCH = 64
"""Episodes a batched closed loop keeps live at once (:func:`run_episodes`; ``mergebench
closed-loop --batch``). Measured (docs/closed-loop.md): 300 episodes of ``risk_bounded`` with
``cv`` ran at 51, 56, 56 and 54 episodes per CPU second with 32, 64, 128 and 256."""


def run_episodes(
    tasks: Sequence[EpisodeTask],
    config: ClosedLoopConfig,
    *,
    on_record: Callable[[dict[str, Any]], None],
    on_episode: Callable[[], None] | None = None,
    batch: int = DEFAULT_BATCH,
) -> None:
    """Run simulate-mode episodes ``batch`` at a time in one :class:`~merge_env.sim.episodes.EpisodeBatch`
    (all live episodes stepped together, the candidate plans of every deciding episode branched
    in one roll-out; a finished episode's slot takes the next task), each episode exactly as
    :func:`run_episode` runs it alone.

    Records go to ``on_record`` in task order (each episode's decisions, then its ``episode``
    record, as :func:`run_episode_block` writes them); the first unfinished task's decisions are
    handed over as they complete, later tasks' once it is done. ``on_episode`` is called after
    each episode record. Each live episode gets its own copy of its planner (planners may keep
    state within an episode; a planner that cannot be copied drives one live episode at a time);
    predictors are shared.
    """
    cfg = config
    if cfg.mode is not Mode.SIMULATE:
        raise ValueError("run_episodes: batched episodes need simulate mode")
    if batch < 1:
        raise ValueError(f"run_episodes: batch must be >= 1, got {batch}")
    for t in tasks:
        _check_predictor(t.predictor, True, None)
    max_steps = round(cfg.max_time / cfg.time.dt)
    engine = EpisodeBatch(cfg.preset, cfg.time, max_steps=max_steps, extra_steps=cfg.time.horizon_steps + 1)
    free: dict[int, list[Planner]] = {}  # spare planner copies per task planner object
    live: dict[int, EpisodeLoop] = {}
    held: dict[int, Planner] = {}
    buffered: dict[int, list[dict[str, Any]]] = {}
    finished: dict[int, dict[str, Any]] = {}
    head = 0

    def sink(j: int) -> Callable[[dict[str, Any]], None]:
        def put(rec: dict[str, Any]) -> None:
            if j == head:
                on_record(rec)
            else:
                buffered.setdefault(j, []).append(rec)
        return put

    def flush() -> None:
        nonlocal head
        while head in finished:
            on_record(finished.pop(head))
            if on_episode is not None:
                on_episode()
            head += 1
            for rec in buffered.pop(head, []):
                on_record(rec)

    shared: set[int] = set()  # planners that cannot be copied: one live episode each, the object itself
    waiting = list(range(len(tasks)))

    def planner_for(t: EpisodeTask) -> Planner | None:
        key = id(t.planner)
        pool = free.setdefault(key, [])
        if pool:
            return pool.pop()
        if key not in shared:
            try:
                return copy.deepcopy(t.planner)
            except Exception:  # e.g. a torch policy with non-leaf tensors
                shared.add(key)
                pool.append(t.planner)
                return planner_for(t)
        return None  # its only instance drives a live episode

    while waiting or live:
        start: list[int] = []
        for j in waiting[: 4 * batch]:  # the next tasks (a busy uncopyable planner's wait)
            if len(live) + len(start) >= batch:
                break
            pl = planner_for(tasks[j])
            if pl is not None:
                held[j] = pl
                start.append(j)
        if start:
            taken = set(start)
            waiting = [j for j in waiting if j not in taken]
            engine.reset({j: tasks[j].seed for j in start})
            for j in start:
                t = tasks[j]
                pl = held[j]
                live[j] = EpisodeLoop(
                    EpisodeView(engine, j, max_steps), pl, t.predictor, cfg,
                    is_oracle=isinstance(t.predictor, str), seed=t.seed, case=None,
                    episode=t.episode, planner_name=t.planner_name, predictor_name=t.predictor_name,
                    on_decision=sink(j),
                )  # fmt: skip
        due = [j for j, lp in live.items() if lp.wants_decision()]
        deciding = dict(zip(due, prepare_decisions([live[j].inputs_args() for j in due], cfg)))
        branches = engine.branch({j: d.plans for j, d in deciding.items()})
        met = branch_outcomes([(live[j].world, branches[j]) for j in deciding])
        pats = branch_patterns([(d, branches[j]) for j, d in deciding.items()])
        for (j, d), o, g in zip(deciding.items(), met, pats):
            live[j].decide(d, branches[j], o, g)
        engine.step({j: lp.command() for j, lp in live.items()})
        seen = engine.observations()
        over = [j for j, lp in live.items() if lp.observe(defer=True, seen=seen[j])]
        # the decisions of every episode whose horizon passed now, completed in one pass
        owners = [(lp, item) for lp in live.values() if lp.due for item in lp.due_items()]
        for (lp, _), rec in zip(owners, complete_decisions([item for _, item in owners], cfg.time.horizon_steps)):
            lp.completed(rec)
        for j in over:
            t = tasks[j]
            res = live.pop(j).result()
            finished[j] = res.record(t.planner_name, t.predictor_name, cfg.mode)
            free[id(t.planner)].append(held.pop(j))
        engine.remove(over)
        flush()


# ----------------------------------------------------------------------------- training
def train_predictor(
    name: str,
    *,
    n_cases: int = 40,
    seed: int = 0,
    preset: str | DriverPreset = "i80_congested",
    params: dict[str, Any] | None = None,
    time: TimeConfig = DEFAULT_TIME,
) -> Any:
    """Train a registered predictor on ``n_cases`` simulated merges (seeded).

    Training cases use seeds ``10_000_000 + 10_000 * seed + i``, disjoint from the episode seeds
    of :func:`run_closed_loop` (``100_000 * seed + i``) for ``seed < 100``.

    Returns:
        The fitted predictor.

    Raises:
        ValueError: unknown predictor, or the simulated cases give no samples.
    """
    model = make_seeded(name, seed, **dict(params or {}))
    resolved = get_preset(preset)  # once: a preset file is read here, not again per use
    seeds = 10_000_000 + 10_000 * int(seed) + np.arange(int(n_cases))
    cases, _ = simulate_cases(seeds, resolved, None, time)
    if len(cases) < 2:
        raise ValueError(f"train_predictor: only {len(cases)} of {n_cases} simulated cases succeeded")
    samples = build_samples(cases, resolved.road, time=time)
    if len(samples) == 0:
        raise ValueError("train_predictor: the simulated cases give no prediction samples")
    return model.fit(samples)


# ----------------------------------------------------------------------------- runs
def check_run_seed(seed: int, n_episodes: int) -> None:
    """Refuse a run ``seed`` whose episode seeds (``EPISODE_SEED_STRIDE * seed + i`` for ``i <
    n_episodes``, and the training seeds of :func:`train_predictor`) are not valid simulator seeds
    (non-negative 64-bit integers), before anything is written.

    Raises:
        ValueError: naming the seed and the valid range.
    """
    top = (2**63 - 1 - max(int(n_episodes), 1)) // EPISODE_SEED_STRIDE
    if not (isinstance(seed, (int, np.integer)) and 0 <= int(seed) <= top):
        raise ValueError(f"seed must be an integer in [0, {top}] (episode seeds "
                         f"{EPISODE_SEED_STRIDE} * seed + episode), got {seed!r}")


@contextlib.contextmanager
def collector_frozen() -> Iterator[None]:
    """While a run lasts, the objects that existed before it (the imported modules, torch, the
    trained predictors: hundreds of thousands) sit in the garbage collector's permanent
    generation (:func:`gc.freeze`), so its full collections scan only what the run made; they
    are handed back (:func:`gc.unfreeze`) when it ends. Nothing is collected differently: the
    frozen objects were alive. A process that froze objects itself is left as it is. (Measured
    on 300 closed-loop episodes, ``cv``, ``risk_bounded``: about 15 % of the run's CPU time was
    full collections rescanning those objects.) Nested uses inside a freeze of this function's
    own do nothing and ask the collector nothing: :func:`gc.get_freeze_count` walks the whole
    permanent generation (about 30 ms per call once it holds a run's imports)."""
    global _FROZEN_DEPTH
    if _FROZEN_DEPTH:  # inside our own freeze: nothing to do, and no O(n) count
        _FROZEN_DEPTH += 1
        try:
            yield
        finally:
            _FROZEN_DEPTH -= 1
        return
    if gc.get_freeze_count():
        yield
        return
    gc.freeze()
    _FROZEN_DEPTH = 1
    try:
        yield
    finally:
        _FROZEN_DEPTH = 0
        gc.unfreeze()


_FROZEN_DEPTH = 0
"""Depth of :func:`collector_frozen` blocks inside one that froze the collector (0: none)."""


def _episode_cases(n: int, seed: int, cfg: ClosedLoopConfig, data: str | os.PathLike[str] | None) -> list[Any]:
    if data is not None:
        cases = read_cases(data)
        if not cases:
            raise ValueError(f"no cases found in {str(data)!r}")
        return [cases[i % len(cases)] for i in range(n)]
    cases, _ = simulate_cases(100_000 * int(seed) + np.arange(n), cfg.preset, None, cfg.time)
    if not cases:
        raise ValueError("replay: no simulated case succeeded")
    return [cases[i % len(cases)] for i in range(n)]


def episode_blocks(first: int, stop: int, backend: BackendConfig) -> list[tuple[int, int]]:
    """The episodes from ``first`` to ``stop - 1`` cut into contiguous blocks, the closed loop's units of work
    (about four per worker, so the workers stay busy; the blocks never change the results)."""
    n = stop - first
    size = max(1, -(-n // (4 * max(1, backend.workers))))
    return [(a, min(a + size, stop)) for a in range(first, stop, size)]


def run_episode_block(
    block: tuple[int, int],
    *,
    planners: Sequence[tuple[str, Planner]],
    predictors: Sequence[tuple[str, Any]],
    config: ClosedLoopConfig,
    seed: int,
    cases: Sequence[Any] | None,
    done: frozenset[tuple[int, str, str]] = frozenset(),
    on_record: Callable[[dict[str, Any]], None] | None = None,
    on_episode: Callable[[], None] | None = None,
    seeds: Sequence[int] | None = None,
    batch: int = DEFAULT_BATCH,
) -> list[dict[str, Any]]:
    """One unit of the closed loop: the episodes from ``block[0]`` to ``block[1] - 1`` for every planner x
    predictor pair (episode-major), skipping the ``(episode, planner, predictor)`` in ``done``.
    Episode ``i`` uses simulator seed ``seeds[i]`` (default ``100_000 * seed + i``,
    :func:`eval.scenarios.episode_seeds`).

    In simulate mode the block's episodes run ``batch`` at a time in one batched engine
    (:func:`run_episodes`; ``batch = 1``: one after the other, :func:`run_episode`); the
    records are the same either way.

    Returns the decision and episode records in log order; with ``on_record`` each record is
    handed over as soon as it exists instead (the first unfinished episode's; later ones' once
    it is done) and the returned list is empty. Runs torch on one thread, so the records do not
    depend on the process or back end.
    """
    out: list[dict[str, Any]] = []
    emit = on_record or out.append
    def seed_of(i: int) -> int:
        return EPISODE_SEED_STRIDE * int(seed) + i if seeds is None else int(seeds[i])

    with fixed_torch_threads(1), collector_frozen():
        if config.mode is Mode.SIMULATE and batch > 1:
            tasks = [EpisodeTask(i, seed_of(i), pl_name, planner, pr_name, predictor)
                     for i in range(*block) for pl_name, planner in planners
                     for pr_name, predictor in predictors if (i, pl_name, pr_name) not in done]
            run_episodes(tasks, config, on_record=emit, on_episode=on_episode, batch=batch)
            return out
        for i in range(*block):
            for pl_name, planner in planners:
                for pr_name, predictor in predictors:
                    if (i, pl_name, pr_name) in done:
                        continue
                    res = run_episode(
                        planner, predictor, seed=seed_of(i),
                        case=None if cases is None else cases[i], config=config, episode=i,
                        planner_name=pl_name, predictor_name=pr_name, on_decision=emit,
                    )  # fmt: skip
                    emit(res.record(pl_name, pr_name, config.mode))
                    if on_episode is not None:
                        on_episode()
    return out


def run_closed_loop(
    planners: Sequence[tuple[str, Planner]],
    predictors: Sequence[tuple[str, Any]],
    episodes: int,
    out_dir: str | os.PathLike[str],
    *,
    config: ClosedLoopConfig | None = None,
    seed: int = 0,
    data: str | os.PathLike[str] | None = None,
    progress: bool = True,
    run_info: dict[str, Any] | None = None,
    first_episode: int = 0,
    resume: bool = False,
    backend: BackendConfig | None = None,
    episode_seeds: Sequence[int] | None = None,
    batch: int = DEFAULT_BATCH,
) -> dict[str, Any]:
    """Run every planner x predictor pair over the same episodes and write the logs.

    Episodes run in episode-major order (episode 0 for every pair, then episode 1, ...), so
    the log of a run stopped early covers every pair about equally.

    Episode ``i`` (``first_episode <= i < first_episode + episodes``) uses simulator seed
    ``100_000 * seed + i`` (simulate mode), or the ``i``-th case (replay mode: cases from
    ``data``, else simulated with those seeds), for every pair; ``episode_seeds`` (one per
    episode index ``0 .. first_episode + episodes - 1``, e.g. the critical scenes of
    :func:`eval.scenarios.episode_seeds`) replaces those seeds in simulate mode.

    Outputs in ``out_dir`` (a path or a URI, :mod:`merge_env.io`): ``decisions.jsonl`` (run,
    decision and episode records, written as they complete), ``decisions.parquet``,
    ``episodes.parquet``, ``summary.json`` (:func:`eval.decision_log.summarise`), ``paired.json``
    (:func:`eval.decision_log.paired_outcomes`) and ``summary.md``. On a filesystem without appends
    (object stores) the log is written to a local working copy and uploaded atomically every
    ``LOG_UPLOAD_EVERY_S`` seconds at an episode's end, and when the run ends or stops
    (:class:`merge_env.io.WorkingCopy`); ``resume`` continues from the uploaded log.

    With ``resume``, an existing log in ``out_dir`` of a run with the same arguments is
    continued (:func:`eval.decision_log.resume_log`): its completed episodes are kept, the rest
    are run, and the outputs equal an uninterrupted run's.

    ``backend`` (:mod:`merge_env.backends`) says where episodes run: by default in this process,
    each record written as it completes; with more local workers or on Ray, blocks of episodes
    (:func:`episode_blocks`) run in parallel and their records are written in episode order, so
    the logs and the summary are identical. In simulate mode each process runs ``batch`` episodes
    at a time in one batched engine (:func:`run_episodes`); ``batch`` never changes the outputs
    (``1``: one episode after the other).

    Returns:
        The summary (see :func:`eval.decision_log.summarise`).
    """
    cfg = config or ClosedLoopConfig()
    if episodes < 1:
        raise ValueError(f"run_closed_loop: episodes must be >= 1, got {episodes}")
    if not planners or not predictors:
        raise ValueError("run_closed_loop: needs at least one planner and one predictor")
    if first_episode < 0:
        raise ValueError(f"run_closed_loop: first_episode must be >= 0, got {first_episode}")
    n_all = first_episode + episodes
    if episode_seeds is not None and (cfg.mode is Mode.REPLAY or len(episode_seeds) < n_all):
        raise ValueError(f"run_closed_loop: episode_seeds need simulate mode and {n_all} seeds, "
                         f"got {len(episode_seeds)} in {cfg.mode.value} mode")
    check_run_seed(seed, n_all)
    out = make_dir(out_dir)
    with run_lock(out, RUN_LOCK, "closed-loop"), collector_frozen():  # held until the outputs are written
        log_loc = out / "decisions.jsonl"
        if log_loc.exists() and not resume:
            raise FileExistsError(f"{log_loc} exists; continue that run with --resume, or choose a new --out directory")
        cases = _episode_cases(n_all, seed, cfg, data) if cfg.mode is Mode.REPLAY else None
        run_record = {
            "record": "run", "config": cfg.to_json(), "seed": seed, "episodes": episodes,
            "planners": {n: p.params() for n, p in planners},
            "predictors": [n for n, _ in predictors], **(run_info or {}),
        }  # fmt: skip
        with WorkingCopy(log_loc, every_s=LOG_UPLOAD_EVERY_S) as copy:
            fresh = not (resume and copy.path.exists())
            try:
                kept = _write_log(copy, run_record, resume, planners, predictors, first_episode, n_all,
                                  cfg, seed, cases, progress, backend, episode_seeds, batch)
            except BaseException:
                if fresh:  # a failed start (full disk, a back end that does not start, Ctrl-C)
                    discard_unstarted_log(copy.path)  # leaves no log to block a rerun or --resume
                raise
            # a fresh log's records are at hand; a continued one's first part is only in the file
            contents = kept if kept is not None else read_log(copy.path)
        write_parquet(contents.decisions, out / "decisions.parquet", plain=True)
        write_parquet(contents.episodes, out / "episodes.parquet", plain=True)
        summary = summarise(contents.decisions, contents.episodes)
        paired = paired_outcomes(contents.episodes)
        atomic_write_json(out / "summary.json", summary)
        atomic_write_json(out / "paired.json", paired)
        atomic_write_text(out / "summary.md", format_summary(summary, paired))
    return summary


def _write_log(
    copy: WorkingCopy, run_record: dict[str, Any], resume: bool,
    planners: Sequence[tuple[str, Planner]], predictors: Sequence[tuple[str, Any]],
    first_episode: int, n_all: int, cfg: ClosedLoopConfig, seed: int, cases: Any,
    progress: bool, backend: BackendConfig | None, episode_seeds: Sequence[int] | None = None,
    batch: int = DEFAULT_BATCH,
) -> LogContents | None:
    """The episodes of :func:`run_closed_loop` into the log ``copy.path`` (continued if
    ``resume``); ``copy`` is pushed at episode ends when due. Returns the records written
    (what :func:`eval.decision_log.read_log` would read) when the log was started here, ``None``
    when an existing log was continued."""
    log_path = copy.path
    episodes = n_all - first_episode
    appending = resume and log_path.exists()
    def seed_of(i: int) -> int:  # the simulator seed of episode i (-1: a replayed case)
        if cfg.mode is not Mode.SIMULATE:
            return -1
        return EPISODE_SEED_STRIDE * int(seed) + i if episode_seeds is None else int(episode_seeds[i])

    order = [(i, pl, pr, seed_of(i))
             for i in range(first_episode, n_all) for pl, _ in planners for pr, _ in predictors]
    done = resume_log(log_path, run_record, order) if appending else set()
    with DecisionLogWriter(log_path, fsync_every=cfg.fsync_every, keep=not appending,
                           at_episodes=True) as writer:
        if not appending:
            writer.write(run_record)
            writer.sync()
        total = len(planners) * len(predictors) * episodes
        unit = functools.partial(
            run_episode_block, planners=tuple(planners), predictors=tuple(predictors), config=cfg,
            seed=seed, cases=cases, done=frozenset(done),
            seeds=None if episode_seeds is None else tuple(int(x) for x in episode_seeds), batch=batch,
        )  # fmt: skip
        be = backend or BackendConfig()
        if be.kind is BackendKind.LOCAL and be.workers == 1:
            # in this process: every record is written (and flushed) as soon as it exists
            bar = tqdm(total=total, initial=len(done), desc="closed-loop", disable=not progress,
                       unit="ep")
            def episode_done() -> None:
                bar.update(1)
                copy.push()

            # the episodes' records are JSON values already (finish_decision, complete_decisions,
            # EpisodeResult.record; tests/eval/test_closed_loop_records.py)
            unit((first_episode, n_all), on_record=functools.partial(writer.write, is_json=True),
                 on_episode=episode_done)
            bar.close()
        else:
            # blocks of episodes as units of work; written in episode order as they complete,
            # so the log is the same as the in-process one
            blocks = episode_blocks(first_episode, n_all, be)
            pending: dict[int, list[dict[str, Any]]] = {}
            nxt = 0
            for k, records in run_tasks(unit, blocks, be, desc="closed-loop", progress=progress,
                                        unit="block"):
                pending[k] = records
                while nxt in pending:
                    for rec in pending.pop(nxt):
                        writer.write(rec, is_json=True)
                    nxt += 1
                copy.push()
    return writer.contents
