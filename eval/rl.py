"""RL host agents that consume reaction predictions, and their closed-loop evaluation.

* :class:`PlanChoiceEnv` — a Gymnasium host environment at the **decision level**: every step the
  agent picks one of the ``K`` candidate host plans (``Discrete(K)``, least to most progressive,
  as the closed-loop planners do) and the host follows it for ``decision_interval`` seconds in the
  simulator, with the target driven by its interactive model (simulate mode). The base
  observation is :meth:`eval.planners.PlannerObservation.as_vector` (8 features); the env exposes
  ``scene_history()``, ``road`` and ``time``, so :class:`merge_env.wrappers.WhatIfObservation`
  appends the predicted reaction probabilities ``(K * M,)`` of the same plans.
  ``render_mode="rgb_array"`` draws with :func:`merge_env.render.render_frame`.
* :func:`make_env` — the env wrapped with the what-if observation wrapper.
* :func:`train_ppo` — stable-baselines3 PPO on it.
* :class:`PolicyPlanner` — a :class:`eval.planners.Planner` around a trained policy, so the same
  closed-loop runner and decision log (:func:`eval.closed_loop.run_closed_loop`) evaluate it; it
  reads the what-if probabilities from the answer, so re-deciding with the oracle answer labels
  its decisions conservative / non-defensive like any planner's.

Rewards per step (a modelling choice, documented in :data:`REWARDS`): ``progress`` +0.02 per
metre the host travels, ``time`` -0.05, ``merge`` +2 when the host's front centre enters the merge
lane (the episode then terminates), ``collision`` -5 and ``ramp_end`` -5 (terminate).

One env step is one decision (0.5 s = 5 simulator steps by default; a chosen merge plan is
followed to its end, up to the 3 s horizon, as the closed-loop runner does with
``commit_merges``), as one step of highway-env's ``merge-v0`` is one policy decision (1 s = 15
simulation steps there).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from eval.closed_loop import _MERGE_PLANS, DEFAULT_PLAN_KINDS, ClosedLoopConfig, _history, _SimWorld
from eval.planners import Planner, PlannerObservation, WhatIfAnswer, order_plans
from merge_env.config import DEFAULT_TIME, TimeConfig

__all__ = ["REWARDS", "PlanChoiceEnv", "PolicyPlanner", "make_env", "train_ppo"]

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


class PlanChoiceEnv(gym.Env):
    """Decision-level host env: choose a candidate plan, follow it for one decision interval.

    Args:
        preset: simulator preset.
        decision_interval: seconds per step (multiple of ``dt``, at most the horizon).
        plan_kinds: candidate plans (reordered least to most progressive).
        max_time: time limit [s] (truncation).
        time: time configuration.
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        preset: str = "i80_congested",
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
        self.cfg = ClosedLoopConfig(
            preset=preset, decision_interval=decision_interval, plan_kinds=self.plan_kinds,
            max_time=max_time, time=time,
        )  # fmt: skip
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(len(self.plan_kinds))
        self.observation_space = spaces.Box(-5.0, 5.0, (N_BASE,), np.float32)
        self._world: _SimWorld | None = None
        self._log: list[NDArray[np.float64]] = []
        self._seed_rng = np.random.default_rng()
        self._plans_key: tuple[int, int] | None = None
        self._n_resets = 0
        self._plans: tuple[NDArray[np.float64], tuple[str, ...]] = (np.zeros((0, 0, 2)), ())

    # ------------------------------------------------------------ mergebench env API
    @property
    def road(self) -> Any:
        if self._world is None:
            from merge_env.drivers import get_preset

            return get_preset(self.cfg.preset).road
        return self._world.road

    @property
    def time(self) -> TimeConfig:
        return self.cfg.time

    def scene_history(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(history (3, H1, 4), dims (3, 2))`` of host, target, front at the current step."""
        w = self._require()
        dims = np.stack([w.length[:3], w.width[:3]], axis=-1)
        return _history(self._log, self.cfg.time.history_steps), dims

    def _require(self) -> _SimWorld:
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
        self._world = _SimWorld(ep_seed, self.cfg)
        self._n_resets += 1
        self._log = [self._world.kinematics()]
        self._episode_seed = ep_seed
        return self._obs(), {"episode_seed": ep_seed}

    def plans(self) -> tuple[NDArray[np.float64], tuple[str, ...]]:
        """The current candidate plans ``(K, T, 2)`` and names (least to most progressive),
        built once per step (cached until the scene moves on)."""
        from merge_env.prototypes import make_host_plans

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
        plans, names = self.plans()
        plan = plans[a]
        x0 = float(w.kinematics()[0, 0])
        reason = None
        n = self.cfg.decision_steps
        if self.cfg.commit_merges and names[a] in _MERGE_PLANS:
            n = plan.shape[0]  # a lane change, once begun, is followed to its end
        for i in range(n):
            if w.merged():
                break
            w.step(plan[i])
            self._log.append(w.kinematics())
            reason = w.terminal()
            if reason is not None:
                break
        dx = float(w.kinematics()[0, 0]) - x0
        terms = {"progress": REWARDS["progress"] * dx, "time": REWARDS["time"]}
        terminated = False
        if reason is not None:
            terms[reason] = REWARDS[reason]
            terminated = True
        elif w.merged():
            terms["merge"] = REWARDS["merge"]
            terminated = True
        truncated = not terminated and w.k >= w.max_steps - self.cfg.decision_steps
        info = {"reward_terms": terms, "merged": w.merged(), "end_reason": reason,
                "episode_seed": self._episode_seed}
        return self._obs(), float(sum(terms.values())), terminated, truncated, info

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        from merge_env.render import render_frame

        w = self._require()
        return render_frame(w.sim.scene, w.road, t=w.k * self.cfg.time.dt)


def make_env(predictor: Any, **env_kwargs: Any) -> gym.Env:
    """:class:`PlanChoiceEnv` wrapped with :class:`merge_env.wrappers.WhatIfObservation`
    (observation: 8 state features + ``K * M`` reaction probabilities of the env's plans).

    The wrapper's query reuses the env's candidate plans of the current step (built once per
    step, :meth:`PlanChoiceEnv.plans`), so the plans the probabilities describe are exactly the
    plans the action indexes.
    """
    from merge_env.whatif import what_if
    from merge_env.wrappers import WhatIfObservation

    class _SharedPlansWhatIf(WhatIfObservation):
        def query(self) -> Any:
            base = self.env.unwrapped
            history, dims = base.scene_history()
            plans, names = base.plans()
            result = what_if(history, dims, plans, self.predictor, base.road, self.proto_cfg,
                             base.time, names)
            self.last_result = result
            return result

    env = PlanChoiceEnv(**env_kwargs)
    return _SharedPlansWhatIf(env, predictor, plan_kinds=env.plan_kinds)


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
) -> Any:
    """Train a stable-baselines3 PPO host agent on :func:`make_env` (seeded, CPU, 1 thread).

    Args:
        predictor: fitted reaction predictor for the observation wrapper.
        total_timesteps: environment steps (decisions) to train for.
        seed: seed of PPO and of the episodes.
        n_steps, batch_size: PPO roll-out length and minibatch size.

    Returns:
        The trained ``stable_baselines3.PPO`` model.
    """
    import torch
    from stable_baselines3 import PPO

    if total_timesteps < 1:
        raise ValueError(f"train_ppo: total_timesteps must be >= 1, got {total_timesteps}")
    torch.set_num_threads(1)
    env = make_env(predictor, **(env_kwargs or {}))
    env.reset(seed=seed)
    model = PPO(
        "MlpPolicy", env, n_steps=n_steps, batch_size=batch_size, n_epochs=4, gamma=0.97,
        learning_rate=3e-4, seed=seed, verbose=verbose, device="cpu",
        policy_kwargs={"net_arch": [64, 64]},
    )  # fmt: skip
    callback = _tqdm_callback(int(total_timesteps)) if progress else None
    model.learn(total_timesteps=int(total_timesteps), callback=callback)
    return model


def _tqdm_callback_class() -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class TqdmCallback(BaseCallback):
        """A tqdm bar over training steps (SB3's own bar needs ``rich``, not a dependency)."""

        def __init__(self, total: int) -> None:
            super().__init__()
            self.total = total
            self.bar: Any = None

        def _on_training_start(self) -> None:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, desc="PPO", unit="step")

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    return TqdmCallback


def _tqdm_callback(total: int) -> Any:
    return _tqdm_callback_class()(total)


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
    n_steps: int = 512,
    batch_size: int = 64,
    baselines: Sequence[str] = ("gap", "risk"),
    progress: bool = True,
    log: Any = print,
) -> dict[str, Any]:
    """Train a PPO host agent on the reaction-probability env, then evaluate it with the
    closed-loop runner beside the baseline planners on the same episodes.

    Writes in ``out_dir``: ``ppo_host.zip`` (the SB3 model), the closed-loop logs and summary of
    ``ppo`` and the baselines (``eval/``), and ``ppo_result.json`` (training wall time, steps per
    second, the summary rows).

    Returns:
        The mapping written to ``ppo_result.json``.
    """
    import json
    import time
    from pathlib import Path

    from eval import planners as planner_registry
    from eval.closed_loop import run_closed_loop, train_predictor

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    model_pred = train_predictor(predictor, n_cases=train_cases, seed=seed)
    t_pred = time.perf_counter() - t0
    log(f"trained predictor {predictor} on {train_cases} simulated cases in {t_pred:.1f} s")
    t1 = time.perf_counter()
    model = train_ppo(model_pred, timesteps, seed=seed, n_steps=n_steps, batch_size=batch_size,
                      progress=progress)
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
        "decision_interval_s": env.cfg.decision_interval,
    }  # fmt: skip
    (out / "ppo_result.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
