"""Record the single envs' outputs, for a before / after identity check of a change to their engine.

    python tools/record_env_outputs.py OUT.npz            # record (run from a checkout's root)
    python tools/record_env_outputs.py --compare A.npz B.npz

Records, for ``gymnasium.make`` of every registered host env id (``mergebench/RampMerge-v1``,
``-v0``) and for :class:`merge_env.RampMergeParallelEnv`, under several configurations (the
defaults, meta actions, actuation noise, action clipping, ``end_on_merge``), several seeds x 300
steps of random actions (an episode that ends is followed by ``reset()`` without a seed, so the
env's own generator is read too): observations, rewards, terminations, truncations and infos
(reward terms, events), in simulate mode and in replay mode (``reset(options={"case": ...})`` on
simulated cases, with actions near the logged ones, random ones and hard braking, so logged
vehicles hand over). Every 25 steps the :class:`merge_env.envs.parallel_env.EnvExtras` accessors
are recorded too: ``state()`` / ``sim_state`` (scene and driver state), ``sim_params``'s arrays,
``scene_history()``, ``episode_frames`` (count, last frame), ``branch(plans, rng)`` and
``what_if(plans, predictor)`` (a deterministic predictor that also records its queries).

``--compare`` prints how many arrays and keys were compared and which differ (exact equality:
``np.array_equal``, NaN equal to NaN).
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

import merge_env
from merge_env import RampMergeParallelEnv
from merge_env.sim.cases import simulate_cases
from merge_env.sim.dynamics import DynamicsParams

STEPS = 300
SEEDS = (0, 1, 2, 3)
ACCESS_EVERY = 25


class Recorder:
    """Named arrays, in recording order."""

    def __init__(self) -> None:
        self.out: dict[str, np.ndarray] = {}

    def put(self, key: str, value: Any) -> None:
        if key in self.out:
            raise KeyError(f"duplicate key {key}")
        self.out[key] = np.asarray(value)

    def put_obj(self, key: str, obj: Any) -> None:
        """Every array field of a (nested) dataclass, or a plain array / scalar."""
        if obj is None:
            self.put(key, np.array("None"))
        elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            for f in dataclasses.fields(obj):
                v = getattr(obj, f.name)
                if isinstance(v, np.ndarray | int | float | bool | np.generic) or v is None or (
                        dataclasses.is_dataclass(v) and not isinstance(v, type)):
                    self.put_obj(f"{key}.{f.name}", v)
                elif isinstance(v, list | tuple) and all(isinstance(z, str | int | float) for z in v):
                    self.put(f"{key}.{f.name}", np.array(v))
        elif isinstance(obj, dict):
            for k, v in obj.items():
                self.put_obj(f"{key}.{k}", v)
        else:
            self.put(key, obj)


class QueryRecorder:
    """A deterministic stand-in predictor: probabilities from the queries' numbers (so a change
    in any query shows), the queries kept."""

    def __init__(self) -> None:
        self.queries: list[Any] = []

    def predict_proba(self, queries: Any) -> np.ndarray:
        self.queries.append(queries)
        h = np.asarray(queries.history, np.float64)
        p = np.asarray(queries.prototypes, np.float64)
        s = np.abs(h.reshape(h.shape[0], -1)).sum(axis=1)[:, None] + np.abs(p).sum(axis=-1)
        z = np.exp(-(s - s.min(axis=1, keepdims=True)) / (1.0 + s.std()))
        return z / z.sum(axis=1, keepdims=True)


def _plans(env: Any, k: int = 3) -> np.ndarray:
    """``(k, T, 2)`` host plans from the host's current state: keep speed, steer at three rates."""
    sc = env.sim_state.scene
    x, y, v = float(sc.x[0, 0]), float(sc.y[0, 0]), float(sc.v[0, 0])
    T, dt = env.time.horizon_steps, env.time.dt
    t = dt * np.arange(1, T + 1)
    return np.stack([np.stack([x + v * t, y - r * t], axis=-1) for r in (0.0, 0.5, 1.0)[:k]])


def record_accessors(rec: Recorder, key: str, env: Any) -> None:
    """The EnvExtras accessors now."""
    base = env.unwrapped
    rec.put(f"{key}.state", base.state() if hasattr(base, "state") and callable(base.state)
            else base.sim_state.scene.kinematics()[0].ravel())
    rec.put_obj(f"{key}.sim_state", base.sim_state)
    hist, dims = base.scene_history()
    rec.put(f"{key}.hist", hist)
    rec.put(f"{key}.dims", dims)
    frames = base.episode_frames
    rec.put(f"{key}.n_frames", len(frames))
    rec.put_obj(f"{key}.frame_last", frames[-1])
    plans = _plans(base)
    try:
        rec.put_obj(f"{key}.branch", base.branch(plans, rng=7))
    except ValueError as e:  # e.g. actuation noise: branch has no generator for it
        rec.put(f"{key}.branch.error", np.array(str(e)))
    pred = QueryRecorder()
    rec.put_obj(f"{key}.what_if", base.what_if(plans, pred))
    for i, q in enumerate(pred.queries):
        rec.put_obj(f"{key}.what_if.q{i}", q)


def _random_action(space: gymnasium.spaces.Space, rng: np.random.Generator, style: str) -> Any:
    if isinstance(space, gymnasium.spaces.Discrete):
        return int(rng.integers(space.n))
    lo, hi = space.low.astype(np.float64), space.high.astype(np.float64)
    if style == "wide":  # a little outside the box: for action_clip
        return rng.uniform(lo - 0.5, hi + 0.5).astype(np.float32)
    if style == "mild":  # mostly drivable: long episodes
        mid = np.where(np.arange(lo.size) == 0, 0.0, -0.3)
        return np.clip(mid + rng.normal(0.0, 0.6, lo.size), lo, hi).astype(np.float32)
    return rng.uniform(lo, hi).astype(np.float32)


def _infos(rec: Recorder, key: str, info: dict[str, Any]) -> None:
    rec.put(f"{key}.event", np.array(info["event"]))
    rec.put(f"{key}.terms", np.array(list(info["reward_terms"].values()), np.float64))
    rec.put(f"{key}.term_names", np.array(list(info["reward_terms"])))


def run_gym(rec: Recorder, key: str, env: Any, seed: int, style: str, options: dict | None = None
            ) -> None:
    rng = np.random.default_rng(1000 + seed)
    obs, info = env.reset(seed=seed, options=options)
    rec.put(f"{key}.r0.obs", obs)
    _infos(rec, f"{key}.r0", info)
    n_reset = 0
    for t in range(STEPS):
        act = _random_action(env.action_space, rng, style)
        obs, r, term, trunc, info = env.step(act)
        k = f"{key}.{t}"
        rec.put(f"{k}.obs", obs)
        rec.put(f"{k}.rew", np.float64(r))
        rec.put(f"{k}.done", np.array([term, trunc]))
        _infos(rec, k, info)
        if t % ACCESS_EVERY == 0:
            record_accessors(rec, k, env)
        if term or trunc:
            n_reset += 1
            obs, info = env.reset(options=options)
            rec.put(f"{k}.reset.obs", obs)
    rec.put(f"{key}.n_reset", n_reset)


def run_parallel(rec: Recorder, key: str, env: RampMergeParallelEnv, seed: int, style: str,
                 options: dict | None = None, brake_steps: int = 0) -> None:
    rng = np.random.default_rng(2000 + seed)
    obs, infos = env.reset(seed=seed, options=options)
    for a in env.possible_agents:
        rec.put(f"{key}.r0.{a}.obs", obs[a])
    n_reset = 0
    for t in range(STEPS):
        if t < brake_steps:
            acts = {"host": np.array([-8.0, 0.0], np.float32), "target": np.array([-8.0], np.float32)}
            acts = {a: acts[a] for a in env.agents}
            if env.meta_actions:
                acts = {a: 2 for a in env.agents}
        else:
            acts = {a: _random_action(env.action_space(a), rng, style) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        k = f"{key}.{t}"
        for a in env.possible_agents:
            rec.put(f"{k}.{a}.obs", obs[a])
            rec.put(f"{k}.{a}.rew", np.float64(rew[a]))
            rec.put(f"{k}.{a}.done", np.array([term[a], trunc[a]]))
            _infos(rec, f"{k}.{a}", infos[a])
        if t % ACCESS_EVERY == 0:
            record_accessors(rec, k, env)
        if not env.agents:
            n_reset += 1
            obs, _ = env.reset(options=options)
            rec.put(f"{k}.reset.host.obs", obs["host"])
    rec.put(f"{key}.n_reset", n_reset)


def record() -> dict[str, np.ndarray]:
    rec = Recorder()
    cases, _ = simulate_cases(list(range(8)), "i80_congested")
    cases2, _ = simulate_cases(list(range(4)), "us101_moderate")
    cases = [c for c in cases if c.n_frames >= 2][:3] + [c for c in cases2 if c.n_frames >= 2][:1]
    noisy = DynamicsParams(accel_noise=0.5)
    gym_cfgs = {
        "default": {}, "meta": {"meta_actions": True}, "noise": {"dyn": noisy},
        "clip": {"action_clip": True}, "us101": {"preset": "us101_moderate"},
        "eom": {"end_on_merge": False},
    }
    styles = {"clip": "wide"}
    for env_id in (merge_env.GYM_ENV_ID, merge_env.GYM_ENV_ID_V0):
        for name, kw in gym_cfgs.items():
            env = gymnasium.make(env_id, **kw)
            for seed in SEEDS:
                style = styles.get(name, "mild" if seed % 2 == 0 else "uniform")
                run_gym(rec, f"gym.{env_id}.{name}.s{seed}", env, seed, style)
            env.close()
        for target in ("log", "model"):
            for noise in (False, True):
                env = gymnasium.make(env_id, target=target, **({"dyn": noisy} if noise else {}))
                for ci, case in enumerate(cases):
                    style = "mild" if ci % 2 == 0 else "uniform"
                    run_gym(rec, f"gym.{env_id}.replay.{target}.n{int(noise)}.c{ci}", env, ci, style,
                            options={"case": case})
                env.close()
    par_cfgs = dict(gym_cfgs)
    for name, kw in par_cfgs.items():
        env = RampMergeParallelEnv(**kw)
        for seed in SEEDS:
            style = styles.get(name, "mild" if seed % 2 == 0 else "uniform")
            run_parallel(rec, f"par.{name}.s{seed}", env, seed, style)
    for name, kw in (("default", {}), ("noise", {"dyn": noisy}), ("meta", {"meta_actions": True})):
        env = RampMergeParallelEnv(**kw)
        for ci, case in enumerate(cases):
            for brake in (0, 40):
                style = "mild" if ci % 2 == 0 else "uniform"
                run_parallel(rec, f"par.replay.{name}.c{ci}.b{brake}", env, ci, style,
                             options={"case": case}, brake_steps=brake)
                rec.put(f"par.replay.{name}.c{ci}.b{brake}.released", env._ep.released)
    env = RampMergeParallelEnv(mode="replay", case=cases[0], max_cycles=1000)
    run_parallel(rec, "par.replay_mode.c0", env, 5, "mild")
    return rec.out


def compare(a: Path, b: Path) -> int:
    A, B = np.load(a, allow_pickle=False), np.load(b, allow_pickle=False)
    ka, kb = set(A.files), set(B.files)
    only = sorted(ka ^ kb)
    bad = []
    for k in sorted(ka & kb):
        x, y = A[k], B[k]
        nan = x.dtype.kind in "fc" and y.dtype.kind in "fc"
        if x.dtype != y.dtype or not np.array_equal(x, y, equal_nan=nan):
            bad.append(k)
    n_val = sum(A[k].size for k in ka & kb)
    print(f"{len(ka & kb)} arrays compared ({n_val} values), {len(bad)} differ, "
          f"{len(only)} keys in one file only")
    for k in (bad + only)[:40]:
        print("  ", k)
    return 1 if bad or only else 0


def main(argv: list[str], record: Callable[[], dict[str, np.ndarray]] = record) -> int:
    """``OUT.npz``: ``record()``'s arrays saved there; ``--compare A.npz B.npz``: exit 1 unless
    they are equal (the command line of this tool and of ``record_vector_outputs.py``)."""
    if argv and argv[0] == "--compare":
        return compare(Path(argv[1]), Path(argv[2]))
    out = record()
    np.savez_compressed(argv[0], **out)
    print(f"{len(out)} arrays recorded to {argv[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
