"""RL host agents that consume reaction predictions, and their closed-loop evaluation.

* :class:`PlanChoiceEnv` — a Gymnasium host environment at the **decision level**: every step the
  agent picks one of the ``K`` candidate host plans (``Discrete(K)``, least to most progressive,
  as the closed-loop planners do) and the host follows it for ``decision_interval`` seconds in the
  simulator, with the target driven by its interactive model (simulate mode). The base
  observation is :meth:`eval.planners.PlannerObservation.as_vector` (8 features); the env exposes
  ``scene_history()``, ``road`` and ``time``, so :class:`merge_env.envs.wrappers.WhatIfObservation`
  appends the predicted reaction probabilities ``(K * M,)`` of the same plans.
  ``render_mode="rgb_array"`` draws with :func:`merge_env.envs.render.render_frame`.
* :func:`make_env` — the env wrapped with the what-if observation wrapper.
* :class:`PlanChoiceVecEnv` — the batched stable-baselines3 version; ``PlanChoiceVecEnv("oracle")``
  observes the oracle's probabilities (the closed-loop runner's oracle: the pattern the target
  truly takes under each plan), so every prediction arm of an experiment runs the same code.
* :func:`train_ppo` — stable-baselines3 PPO on it.
* :class:`PolicyPlanner` — a :class:`eval.planners.Planner` around a trained policy, so the same
  closed-loop runner and decision log (:func:`eval.closed_loop.run_closed_loop`) evaluate it; it
  reads the what-if probabilities from the answer, so re-deciding with the oracle answer labels
  its decisions (safety, avoidable, relative label) like any planner's.

Rewards per step (a modelling choice, documented in :data:`REWARDS`): ``progress`` +0.02 per
metre the host travels, ``time`` -0.05, ``merge`` +2 when the host's front centre enters the merge
lane (the episode then terminates), ``collision`` -5 and ``ramp_end`` -5 (terminate).

One env step is one decision (0.5 s = 5 simulator steps by default), as one step of
highway-env's ``merge-v0`` is one policy decision (1 s = 15 simulation steps there). A chosen
merge plan is followed to its end (``commit_merges``, as in the closed-loop runner): while the
host is committed, the agent's actions are ignored (``info["committed"]``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from numpy.typing import NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv
from tqdm.auto import tqdm

from eval import planners as planner_registry
from eval.closed_loop import (
    DEFAULT_PLAN_KINDS,
    MERGE_PLANS,
    ORACLE,
    ClosedLoopConfig,
    nearest_pattern,
    run_closed_loop,
    train_predictor,
)
from eval.planners import Planner, PlannerObservation, WhatIfAnswer, order_plans
from eval.worlds import SimWorld, scene_history
from merge_env.config import DEFAULT_TIME, TimeConfig
from merge_env.envs.render import render_frame
from merge_env.envs.wrappers import WhatIfObservation
from merge_env.prediction.host_plans import make_host_plans, make_host_plans_batch
from merge_env.prediction.queries import build_queries
from merge_env.prediction.whatif import what_if
from merge_env.samples import DEFAULT_PATTERNS
from merge_env.sim.drivers import DriverPreset, get_preset
from merge_env.sim.episodes import EpisodeBatch
from merge_env.sim.state import HOST

__all__ = [
    "CRITICAL_PRESET",
    "REWARDS",
    "PlanChoiceEnv",
    "PlanChoiceVecEnv",
    "PolicyPlanner",
    "make_critical_env",
    "make_env",
    "make_vec_env",
    "run_ppo_example",
    "step_event",
    "train_ppo",
]

REWARDS: dict[str, float] = {
    "progress": 0.02,
    "time": -0.05,
    "merge": 2.0,
    "collision": -5.0,
    "ramp_end": -5.0,
}
"""Reward coefficients: per metre, per step, on merge, on collision, on running out of ramp."""

N_BASE = 8
"""Length of the base observation (:meth:`PlannerObservation.as_vector`)."""


CRITICAL_PRESET = get_preset("i80_critical")
"""The critical scenarios of ``mergebench/PlanChoiceCritical-v0``: the registered preset
``i80_critical`` (:data:`merge_env.sim.drivers.PRESETS`, ``--preset i80_critical``; a modelling
choice, derived from ``i80_congested``): targets whose choice to yield or pass depends mostly on the driver
(``courtesy_sd`` 3.0 instead of 0.9, ``bias`` -2.0 instead of -1.07) and hardly on the host's
urgency, nudging or persistence (``c_urgency`` 0.5, ``c_nudge`` 0.5, ``c_standoff`` 0.1 instead
of 2.0, 1.5, 0.5), so they often refuse whatever the host does; a short ramp (35 m of
acceleration lane from the gore, then a 30 m taper, instead of 84.5 m and 73 m), so there is no
time to wait and see; and smaller
initial gaps (``gap_factor`` 0.6-1.1 of the IDM equilibrium instead of 1.13-2.01). A fixed plan
merges only when it guesses the target's choice; a planner that knows the reaction can pick the
right plan (docs/environments/plan-choice.md gives the measured rates)."""


def make_critical_env(**kwargs: Any) -> PlanChoiceEnv:
    """``mergebench/PlanChoiceCritical-v0``: :class:`PlanChoiceEnv` on :data:`CRITICAL_PRESET`
    (``kwargs``: the other arguments of :class:`PlanChoiceEnv`)."""
    if "preset" in kwargs:
        raise ValueError("make_critical_env: the preset is CRITICAL_PRESET; use PlanChoiceEnv for another")
    return PlanChoiceEnv(preset=CRITICAL_PRESET, **kwargs)


def _plan_point(plan: NDArray[np.float64], pos: int) -> NDArray[np.float64]:
    """Host ``(x, y)`` at plan step ``pos`` (0-based), extrapolated at the plan's final
    velocity past its end."""
    t = plan.shape[0]
    if pos < t:
        return plan[pos]
    return plan[-1] + (plan[-1] - plan[-2]) * (pos - t + 1)


def step_event(reason: str | None, merged: bool) -> str:
    """The ``info["event"]`` of a decision step (the names of :data:`merge_env.sim.kernels.EVENTS`):
    ``"collision"`` or ``"ramp_end"`` (``reason``), else ``"merged"`` on the step the host enters
    the merge lane, else ``""``."""
    if reason is not None:
        return reason
    return "merged" if merged else ""


def _step_outcome(
    dx: float, reason: str | None, merged: bool, k: int, max_steps: int, cfg: ClosedLoopConfig
) -> tuple[dict[str, float], bool, bool]:
    terms = {"progress": REWARDS["progress"] * dx, "time": REWARDS["time"]}
    terminated = False
    if reason is not None:
        terms[reason] = REWARDS[reason]
        terminated = True
    elif merged:
        terms["merge"] = REWARDS["merge"]
        terminated = True
    truncated = not terminated and k >= max_steps - cfg.decision_steps
    return terms, terminated, truncated


class PlanChoiceEnv(gym.Env):
    """Decision-level host env: choose a candidate plan, follow it for one decision interval.

    Args:
        preset: simulator preset (a name or a :class:`merge_env.sim.drivers.DriverPreset`).
        decision_interval: seconds per step (multiple of ``dt``, at most the horizon).
        plan_kinds: candidate plans (reordered least to most progressive).
        max_time: time limit [s] (truncation).
        time: time configuration.
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        preset: str | DriverPreset = "i80_congested",
        decision_interval: float = 0.5,
        plan_kinds: Sequence[str] = DEFAULT_PLAN_KINDS,
        max_time: float = 40.0,
        time: TimeConfig = DEFAULT_TIME,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"PlanChoiceEnv.render_mode: None or 'rgb_array', got {render_mode!r}")
        kinds = tuple(plan_kinds)
        self.plan_kinds = tuple(kinds[i] for i in order_plans(kinds))
        self.preset = get_preset(preset)  # resolved once; the config and the worlds take the object
        self.cfg = ClosedLoopConfig(
            preset=self.preset, decision_interval=decision_interval, plan_kinds=self.plan_kinds,
            max_time=max_time, time=time,
        )  # fmt: skip
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(len(self.plan_kinds))
        self.observation_space = spaces.Box(-5.0, 5.0, (N_BASE,), np.float32)
        self._world: SimWorld | None = None
        self._log: list[NDArray[np.float64]] = []
        self._seed_rng = np.random.default_rng()
        self._plans_key: tuple[int, int] | None = None
        self._n_resets = 0
        self._commit = None
        self._cur = (np.zeros((0, 2)), 0)
        self._plans: tuple[NDArray[np.float64], tuple[str, ...]] = (np.zeros((0, 0, 2)), ())

    # ------------------------------------------------------------ mergebench env API
    @property
    def road(self) -> Any:
        """The road geometry of the current episode."""
        if self._world is None:
            return self.preset.road
        return self._world.road

    @property
    def time(self) -> TimeConfig:
        """The time configuration (step, history, horizon) of the env."""
        return self.cfg.time

    def scene_history(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(history (3, H1, 4), dims (3, 2))`` of host, target, front at the current step."""
        w = self._require()
        dims = np.stack([w.length[:3], w.width[:3]], axis=-1)
        return scene_history(self._log, self.cfg.time.history_steps), dims

    def _require(self) -> SimWorld:
        if self._world is None:
            raise ValueError("PlanChoiceEnv: call reset() first")
        return self._world

    def _obs(self) -> NDArray[np.float32]:
        hist, dims = self.scene_history()
        w = self._require()
        return PlannerObservation.from_scene(hist, dims, w.road, time=w.k * self.cfg.time.dt).as_vector()

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self._seed_rng = np.random.default_rng(seed)
        ep_seed = int((options or {}).get("episode_seed", self._seed_rng.integers(0, 2**31 - 1)))
        self._world = SimWorld(ep_seed, self.cfg)
        self._n_resets += 1
        self._commit: str | None = None
        self._cur: tuple[NDArray[np.float64], int] = (np.zeros((0, 2)), 0)
        self._log = [self._world.kinematics()]
        self._episode_seed = ep_seed
        return self._obs(), {"episode_seed": ep_seed}

    def merge_lane_others(self) -> NDArray[np.float64]:
        """``(V', 3)`` the current merge-lane vehicles other than host and target, for the
        what-if answer's traffic clearance (:func:`merge_env.prediction.clearances.merge_lane_others`)."""
        return self._require().merge_lane_others()

    def plans(self) -> tuple[NDArray[np.float64], tuple[str, ...]]:
        """The current candidate plans ``(K, T, 2)`` and names (least to most progressive),
        built once per step (cached until the scene moves on)."""
        key = (self._n_resets, len(self._log))
        if self._plans_key != key:
            hist, dims = self.scene_history()
            plans, names = make_host_plans(hist, dims, self.road, self.plan_kinds, self.cfg.time)
            self._plans = (plans, tuple(names))
            self._plans_key = key
        return self._plans

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        w = self._require()
        a = int(np.asarray(action).reshape(-1)[0]) if np.ndim(action) else int(action)
        if not 0 <= a < self.action_space.n:
            raise ValueError(f"PlanChoiceEnv.step: action {a} outside 0..{self.action_space.n - 1}")
        committed = self._commit is not None
        if not committed:
            plans, names = self.plans()
            self._commit_plan(plans[a], names[a])
        plan, pos = self._cur
        x0 = float(w.kinematics()[0, 0])
        reason = None
        for _ in range(self.cfg.decision_steps):
            w.step(_plan_point(plan, pos))
            pos += 1
            self._log.append(w.kinematics())
            reason = w.terminal()
            if reason is not None or w.merged():
                break
        self._cur = (plan, pos)
        if self._commit is not None and pos >= plan.shape[0]:
            self._commit = None
        dx = float(w.kinematics()[0, 0]) - x0
        terms, terminated, truncated = _step_outcome(dx, reason, w.merged(), w.k, w.max_steps, self.cfg)
        info = {"reward_terms": terms, "event": step_event(reason, w.merged()), "merged": w.merged(),
                "end_reason": reason, "episode_seed": self._episode_seed, "committed": committed}
        return self._obs(), float(sum(terms.values())), terminated, truncated, info

    def _commit_plan(self, plan: NDArray[np.float64], name: str) -> None:
        self._cur = (plan, 0)
        self._commit = name if (self.cfg.commit_merges and name in MERGE_PLANS) else None

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        w = self._require()
        return render_frame(w.sim.scene, w.road, t=w.k * self.cfg.time.dt)


def make_env(predictor: Any, **env_kwargs: Any) -> gym.Env:
    """:class:`PlanChoiceEnv` wrapped with :class:`merge_env.envs.wrappers.WhatIfObservation`
    (observation: 8 state features + ``K * M`` reaction probabilities of the env's plans).

    The wrapper's query reuses the env's candidate plans of the current step (built once per
    step, :meth:`PlanChoiceEnv.plans`), so the plans the probabilities describe are exactly the
    plans the action indexes.
    """
    class _SharedPlansWhatIf(WhatIfObservation):
        def query(self) -> Any:
            base = self.env.unwrapped
            history, dims = base.scene_history()
            plans, names = base.plans()
            result = what_if(history, dims, plans, self.predictor, base.road, self.proto_cfg,
                             base.time, names, others=base.merge_lane_others())
            self.last_result = result
            return result

    env = PlanChoiceEnv(**env_kwargs)
    return _SharedPlansWhatIf(env, predictor, plan_kinds=env.plan_kinds)


class PlanChoiceVecEnv(VecEnv):
    """A stable-baselines3 ``VecEnv`` of ``n_envs`` plan-choice episodes, natively batched: one
    batched simulator step for all envs, the candidate plans of every env in one
    :func:`merge_env.prediction.prototypes.make_host_plans_batch` call and **one batched what-if
    query** per env step (``N * K`` queries through :func:`merge_env.prediction.queries.build_queries`,
    one ``predict_proba``). The episodes are those of one
    :class:`merge_env.sim.episodes.EpisodeBatch` (the closed loop's engine), env ``i`` its
    episode ``i``; an env that ends within a decision interval is observed where it ended
    (``info["terminal_observation"]``) and keeps its log, reward and step count from then on.

    Observations, rewards, terminations and episodes are those of :func:`make_env` with the
    same seeds (env ``i`` seeded ``seed + i``, episode seeds drawn as
    :meth:`PlanChoiceEnv.reset` draws them; ``reset_infos[i]["episode_seed"]`` is env ``i``'s
    current one); finished envs reset automatically (SB3 convention:
    ``info["terminal_observation"]``, ``info["TimeLimit.truncated"]``).

    With ``predictor="oracle"`` (:data:`eval.closed_loop.ORACLE`) the probabilities are the
    oracle's, as in the closed-loop runner: each plan's probability 1 on the pattern the target
    truly takes under it (the simulator branched for every candidate plan with the episode's own
    innovations, the branch's target path matched to the nearest prototype,
    :func:`eval.closed_loop.nearest_pattern`, one-hot as :meth:`eval.planners.WhatIfAnswer.oracle`);
    it costs one branch roll-out of ``K`` plans per env and step.

    Args:
        predictor: fitted reaction predictor (``predict_proba``; ``pattern_names_`` gives ``M``),
            or ``"oracle"``.
        n_envs: number of episodes ``N`` stepped together.
        **env_kwargs: :class:`PlanChoiceEnv` arguments (preset, decision interval, plan kinds,
            time limit, time).
    """

    def __init__(self, predictor: Any, n_envs: int = 16, **env_kwargs: Any) -> None:
        if not isinstance(n_envs, int) or n_envs < 1:
            raise ValueError(f"PlanChoiceVecEnv: n_envs must be an int >= 1, got {n_envs!r}")
        self.oracle = isinstance(predictor, str) and predictor == ORACLE
        if isinstance(predictor, str) and not self.oracle:
            raise ValueError(f"PlanChoiceVecEnv: predictor must be a fitted predictor or {ORACLE!r}, got {predictor!r}")
        if not self.oracle and not callable(getattr(predictor, "predict_proba", None)):
            raise ValueError("PlanChoiceVecEnv: predictor needs a predict_proba method (or use 'oracle')")
        proto = PlanChoiceEnv(**env_kwargs)
        self.predictor = predictor
        self.cfg, self.plan_kinds = proto.cfg, proto.plan_kinds
        k_n = len(self.plan_kinds)
        m = len(DEFAULT_PATTERNS) if self.oracle else len(getattr(predictor, "pattern_names_", ()) or ()) or 4
        low = np.concatenate([np.full(N_BASE, -5.0), np.zeros(k_n * m)]).astype(np.float32)
        high = np.concatenate([np.full(N_BASE, 5.0), np.ones(k_n * m)]).astype(np.float32)
        super().__init__(n_envs, spaces.Box(low, high, dtype=np.float32), proto.action_space)
        self._rngs = [np.random.default_rng() for _ in range(n_envs)]
        self._actions: NDArray[np.int64] | None = None
        self._merge_plan = np.array([k in MERGE_PLANS for k in self.plan_kinds])
        self.world: EpisodeBatch | None = None
        self._logs: list[list[NDArray[np.float64]]] = []
        self._k = np.zeros(n_envs, np.int64)  # steps of each env's episode up to its end

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Seed env ``i`` with ``seed + i`` (its episode seeds; ``None``: OS entropy)."""
        n = self.num_envs
        self._rngs = [np.random.default_rng(None if seed is None else seed + i) for i in range(n)]
        return [None if seed is None else seed + i for i in range(n)]

    def _draw(self, i: int) -> int:
        return int(self._rngs[i].integers(0, 2**31 - 1))

    def _observe(self, idx: Sequence[int]) -> NDArray[np.float32]:
        """Observations of envs ``idx``; also refreshes their candidate plans."""
        w = self.world
        assert w is not None
        cfg, h = self.cfg, self.cfg.time.history_steps
        idx = [int(i) for i in idx]
        hists = np.stack([scene_history(self._logs[i], h) for i in idx])
        dims = np.stack([np.stack([ln[:3], wd[:3]], axis=-1) for ln, wd in map(w.bodies, idx)])
        batch = make_host_plans_batch(hists, dims, w.road, self.plan_kinds, cfg.time)
        if batch.names != self.plan_kinds:  # pragma: no cover - both use the one plan order
            raise RuntimeError(f"PlanChoiceVecEnv: plans {batch.names} != actions {self.plan_kinds}")
        self._plans[idx] = batch.plans
        k_n = len(self.plan_kinds)
        base = [PlannerObservation.from_scene(hists[j], dims[j], w.road, time=int(self._k[i]) * cfg.time.dt)
                .as_vector() for j, i in enumerate(idx)]
        q = build_queries(
            np.repeat(hists, k_n, axis=0), np.repeat(dims, k_n, axis=0),
            batch.plans.reshape(-1, *batch.plans.shape[2:]), w.road, None, cfg.time,
        )  # fmt: skip
        if self.oracle:
            probs = self._oracle_probs(idx, batch.plans, q)
        else:
            probs = np.asarray(self.predictor.predict_proba(q), dtype=np.float64).reshape(len(idx), -1)
        return np.concatenate([np.stack(base), np.clip(probs, 0.0, 1.0)], axis=1).astype(np.float32)

    def _oracle_probs(self, idx: Sequence[int], plans: NDArray[np.float64], q: Any) -> NDArray[np.float64]:
        """``(len(idx), K M)`` the oracle's one-hot probabilities of envs ``idx`` for their plans
        ``(len(idx), K, T, 2)`` and queries ``q`` (prototypes ``(len(idx) K, M, T)``), as the
        closed-loop runner's oracle answer (:func:`eval.closed_loop.decide`)."""
        w = self.world
        assert w is not None
        k_n = len(self.plan_kinds)
        protos = np.asarray(q.prototypes).reshape(len(idx), k_n, *q.prototypes.shape[1:])
        crit = np.asarray(q.criticality).reshape(len(idx), k_n, -1)
        branches = w.branch({int(i): plans[j] for j, i in enumerate(idx)})  # one roll-out for all
        out = []
        for j, i in enumerate(idx):
            bpat = nearest_pattern(branches[int(i)].target[..., 0], protos[j])
            out.append(WhatIfAnswer.oracle(bpat, crit[j], self.plan_kinds, q.pattern_names).probs.ravel())
        return np.stack(out)

    def _start(self, seeds: dict[int, int]) -> None:
        """Start new episodes of envs ``{i: episode seed}`` in the engine (env ``i`` is its
        episode ``i``)."""
        w = self.world
        assert w is not None
        w.remove([i for i in seeds if i in w])
        w.reset(seeds)
        for i in seeds:
            self._logs[i] = [w.kinematics(i).copy()]
            self._k[i] = 0

    def reset(self) -> NDArray[np.float32]:
        """Start a new episode in every env (episode seeds drawn from the envs' generators)."""
        n, cfg = self.num_envs, self.cfg
        seeds = [self._draw(i) for i in range(n)]
        self.reset_infos = [{"episode_seed": s} for s in seeds]
        self.world = EpisodeBatch(cfg.preset, cfg.time, max_steps=round(cfg.max_time / cfg.time.dt),
                                  extra_steps=cfg.time.horizon_steps + 1)
        self._logs = [[] for _ in range(n)]
        self._start(dict(enumerate(seeds)))
        self._plans = np.zeros((n, len(self.plan_kinds), cfg.time.horizon_steps, 2))
        self._cur = [(np.zeros((0, 2)), 0)] * n
        self._commit = [False] * n
        self._obs = self._observe(range(n))
        return self._obs

    def step_async(self, actions: NDArray[Any]) -> None:
        """Store the plan indices ``(n_envs,)`` of the next :meth:`step_wait`."""
        self._actions = np.asarray(actions).reshape(self.num_envs).astype(np.int64)

    def step_wait(self) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_], list[dict]]:
        """Follow the chosen plans for one decision interval in every env (SB3 convention)."""
        w, cfg, n_envs = self.world, self.cfg, self.num_envs
        assert w is not None and self._actions is not None
        committed = list(self._commit)
        for i in range(n_envs):
            if not self._commit[i]:
                a = int(self._actions[i])
                self._cur[i] = (self._plans[i, a].copy(), 0)  # _observe overwrites _plans
                self._commit[i] = bool(cfg.commit_merges and self._merge_plan[a])
        x0 = np.array([w.kinematics(i)[HOST, 0] for i in range(n_envs)])
        x_end = x0.copy()
        active = np.ones(n_envs, bool)
        reasons: list[str | None] = [None] * n_envs
        merged_at = np.zeros(n_envs, bool)
        final: dict[int, NDArray[np.float32]] = {}  # oracle: observations where an env ended
        for _ in range(cfg.decision_steps):
            # an env that has ended keeps its last point (its rows are stepped with the batch,
            # not read: its log, step count and observation are those of its end)
            w.step({i: _plan_point(p, pos) for i, (p, pos) in enumerate(self._cur)})
            now = w.observations()
            ended = []
            for i in np.flatnonzero(active):
                kin, _, ms, term = now[int(i)]
                p, pos = self._cur[i]
                self._cur[i] = (p, pos + 1)
                self._logs[i].append(kin.copy())
                self._k[i] += 1
                x_end[i] = kin[HOST, 0]
                if term is not None or ms >= 0:
                    reasons[i], merged_at[i] = term, ms >= 0
                    active[i] = False
                    ended.append(int(i))
            if ended and self.oracle:  # branched from the state it ended in
                final.update(zip(ended, self._observe(ended)))
            if not active.any():
                break
        k_end = self._k.copy()
        rews, dones, infos = np.zeros(n_envs, np.float32), np.zeros(n_envs, bool), []
        for i in range(n_envs):
            p, pos = self._cur[i]
            if self._commit[i] and pos >= p.shape[0]:
                self._commit[i] = False
            terms, te, tr = _step_outcome(float(x_end[i] - x0[i]), reasons[i], bool(merged_at[i]),
                                          int(k_end[i]), w.max_steps, cfg)
            rews[i] = sum(terms.values())
            dones[i] = te or tr
            infos.append({"reward_terms": terms, "event": step_event(reasons[i], bool(merged_at[i])),
                          "merged": bool(merged_at[i]), "end_reason": reasons[i],
                          "committed": committed[i], "TimeLimit.truncated": bool(tr and not te)})
        obs = self._observe(range(n_envs))
        done_idx = np.flatnonzero(dones)
        if done_idx.size:
            seeds: dict[int, int] = {}
            for i in done_idx:
                infos[i]["terminal_observation"] = final.get(int(i), obs[i]).copy()
                seeds[int(i)] = self._draw(int(i))
                self.reset_infos[i] = {"episode_seed": seeds[int(i)]}
                self._commit[i] = False
                self._cur[i] = (np.zeros((0, 2)), 0)
            self._start(seeds)
            obs[done_idx] = self._observe(list(done_idx))
        return obs, rews, dones, infos

    def close(self) -> None:
        """Nothing to release."""

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """This env's attribute ``attr_name`` (``None`` if missing), once per index."""
        return [getattr(self, attr_name, None) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set an attribute (shared by every env)."""
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kw: Any) -> list[Any]:
        """Not available: the envs are rows of one batched simulation."""
        raise NotImplementedError("PlanChoiceVecEnv: env_method is not supported")

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        """No env is wrapped."""
        return [False for _ in self._get_indices(indices)]


def make_vec_env(predictor: Any, n_envs: int = 16, **env_kwargs: Any) -> PlanChoiceVecEnv:
    """``PlanChoiceVecEnv(predictor, n_envs, **env_kwargs)`` (see :class:`PlanChoiceVecEnv`)."""
    return PlanChoiceVecEnv(predictor, n_envs, **env_kwargs)


def train_ppo(
    predictor: Any,
    total_timesteps: int,
    *,
    seed: int = 0,
    n_steps: int = 256,
    batch_size: int = 64,
    verbose: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = False,
    n_envs: int = 1,
) -> Any:
    """Train a stable-baselines3 PPO host agent on :func:`make_env` (seeded, CPU, 1 thread).

    Args:
        predictor: fitted reaction predictor for the observation wrapper.
        total_timesteps: environment steps (decisions) to train for.
        seed: seed of PPO and of the episodes.
        n_steps, batch_size: PPO roll-out length (per env) and minibatch size.
        n_envs: ``1``: :func:`make_env` (the what-if wrapper); more: :func:`make_vec_env`
            (the same observations, predicted in one batched query per step).

    Returns:
        The trained ``stable_baselines3.PPO`` model.
    """
    if total_timesteps < 1:
        raise ValueError(f"train_ppo: total_timesteps must be >= 1, got {total_timesteps}")
    torch.set_num_threads(1)
    if n_envs > 1:
        env: Any = make_vec_env(predictor, n_envs, **(env_kwargs or {}))
        env.seed(seed)
    else:
        env = make_env(predictor, **(env_kwargs or {}))
        env.reset(seed=seed)
    model = PPO(
        "MlpPolicy", env, n_steps=n_steps, batch_size=batch_size, n_epochs=4, gamma=0.97,
        learning_rate=3e-4, seed=seed, verbose=verbose, device="cpu",
        policy_kwargs={"net_arch": [64, 64]},
    )  # fmt: skip
    callback = TqdmCallback(int(total_timesteps)) if progress else None
    model.learn(total_timesteps=int(total_timesteps), callback=callback)
    return model


class TqdmCallback(BaseCallback):
    """A tqdm bar over training steps (SB3's own bar needs ``rich``, not a dependency)."""

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = total
        self.bar: Any = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.total, desc="PPO", unit="step")

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


class PolicyPlanner(Planner):
    """A trained policy (anything with ``predict(obs, deterministic=True)``) as a planner.

    The observation is built as the RL env builds it: the state features of ``obs`` followed by
    the answer's probabilities ``(K * M,)``, plans least to most progressive.

    Args:
        policy: e.g. a stable-baselines3 model.
        name: planner name in logs.
    """

    uses_predictions = True

    def __init__(self, policy: Any, name: str = "ppo") -> None:
        if not callable(getattr(policy, "predict", None)):
            raise ValueError("PolicyPlanner: policy needs a predict(obs, deterministic=True) method")
        self.policy = policy
        self.name = name

    def choose(self, obs: PlannerObservation, answer: WhatIfAnswer) -> int:
        x = np.concatenate([obs.as_vector(), np.clip(answer.probs.ravel(), 0.0, 1.0)]).astype(np.float32)
        act, _ = self.policy.predict(x, deterministic=True)
        a = int(np.asarray(act).reshape(-1)[0])
        if not 0 <= a < answer.n_plans:
            raise ValueError(f"PolicyPlanner: policy chose {a}, valid 0..{answer.n_plans - 1}")
        return a

    def params(self) -> dict[str, Any]:
        return {"policy": type(self.policy).__name__}



def run_ppo_example(
    out_dir: str | Any,
    *,
    timesteps: int = 100_000,
    predictor: str = "hmm",
    train_cases: int = 40,
    eval_episodes: int = 50,
    seed: int = 0,
    n_steps: int = 1024,
    batch_size: int = 64,
    baselines: Sequence[str] = ("gap", "risk"),
    progress: bool = True,
    log: Any = print,
    n_envs: int = 64,
) -> dict[str, Any]:
    """Train a PPO host agent on the reaction-probability env, then evaluate it with the
    closed-loop runner beside the baseline planners on the same episodes.

    Writes in ``out_dir``: ``ppo_host.zip`` (the SB3 model), the closed-loop logs and summary of
    ``ppo`` and the baselines (``eval/``), and ``ppo_result.json`` (training wall time, steps per
    second, the summary rows).

    Returns:
        The mapping written to ``ppo_result.json``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    model_pred = train_predictor(predictor, n_cases=train_cases, seed=seed)
    t_pred = time.perf_counter() - t0
    log(f"trained predictor {predictor} on {train_cases} simulated cases in {t_pred:.1f} s")
    t1 = time.perf_counter()
    model = train_ppo(model_pred, timesteps, seed=seed, n_steps=max(1, n_steps // n_envs),
                      batch_size=batch_size, progress=progress, n_envs=n_envs)
    t_train = time.perf_counter() - t1
    model.save(str(out / "ppo_host.zip"))
    log(f"PPO: {timesteps} env steps in {t_train:.1f} s ({timesteps / t_train:.0f} steps/s)")
    env = PlanChoiceEnv()
    cfg = ClosedLoopConfig(decision_interval=env.cfg.decision_interval, plan_kinds=env.plan_kinds,
                           max_time=env.cfg.max_time)
    planners: list[tuple[str, Planner]] = [("ppo", PolicyPlanner(model, "ppo"))]
    planners += [(n, planner_registry.make(n)) for n in baselines]
    t2 = time.perf_counter()
    summary = run_closed_loop(planners, [(predictor, model_pred)], eval_episodes, out / "eval",
                              config=cfg, seed=seed + 1, progress=progress)
    result = {
        "timesteps": int(timesteps), "train_wall_s": t_train, "steps_per_s": timesteps / t_train,
        "extrapolated_100k_s": 100_000 * t_train / timesteps, "predictor": predictor,
        "predictor_train_s": t_pred, "eval_episodes": eval_episodes,
        "eval_wall_s": time.perf_counter() - t2, "summary": summary,
        "decision_interval_s": env.cfg.decision_interval, "n_envs": n_envs,
    }  # fmt: skip
    (out / "ppo_result.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
