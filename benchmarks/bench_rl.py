"""SB3 PPO throughput on mergebench's envs against highway-env's ``merge-v0``, in one run; and
the env-step throughput of batched what-if observations.

    python benchmarks/bench_rl.py [--steps 2048] [--hw-steps 200] [--n-envs 64] [--json out.json]
    python benchmarks/bench_rl.py --only whatif [--whatif-steps 300] [--n-envs 64]

Trains stable-baselines3 PPO (MlpPolicy 64x64, CPU, 1 torch thread, 4 epochs, minibatch 64,
roll-outs of 1,024 steps over all envs; highway-env: 128) and times ``learn`` (after an untimed
warm-up that compiles the numba kernels) on:

* ``adapter``: :class:`merge_env.sb3.SB3VecEnv` over ``RampMergeVectorEnv(--n-envs)`` (the
  continuous host task, all envs in one batched step);
* ``sb3_make_vec_env``: SB3's own ``make_vec_env("mergebench/RampMerge-v1", n_envs=--n-envs)``
  (a ``DummyVecEnv`` of Gymnasium envs, the same task one env at a time);
* ``plan_choice``: :class:`eval.rl.PlanChoiceVecEnv` (``--n-envs`` decision-level episodes: pick
  a candidate plan, follow it 0.5 s; observation = 8 state features + the ``--predictor``'s
  reaction probabilities of every plan; batched plans and one what-if query per step);
* ``highway``: highway-env ``merge-v0`` (one step = one 1 s policy decision, 15 simulation
  steps; one env, as its simulation is per env anyway).

Prints steps/s of each and the ratios to highway-env measured in this run (the machine is shared:
compare ratios, not absolute rates); ``--json`` also writes them.

``whatif`` (no PPO) times ``step`` of ``RampMergeVectorEnv(--n-envs)`` plain and wrapped in
:class:`merge_env.envs.wrappers.VectorWhatIfObservation` with the ``cv`` and ``mdn`` predictors
(trained on 20 simulated cases), refreshing every step and every 5 steps (0.5 s), all in this
run, for ``--whatif-steps`` steps each after a 20-step warm-up, the host driven by
:func:`merge_env.envs.policies.first_safe_gap_action` (its time excluded); it prints env-steps/s
(sub-environment steps: ``n_envs`` per call) per wall-clock second and per CPU second of the
process (the machine's load inflates the first).
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers merge-v0)
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import merge_env
from eval.closed_loop import train_predictor
from eval.rl import PlanChoiceVecEnv
from merge_env.envs.policies import first_safe_gap_action
from merge_env.envs.vector_env import RampMergeVectorEnv
from merge_env.envs.wrappers import VectorWhatIfObservation
from merge_env.sb3 import SB3VecEnv

ROLLOUT = 1024


def _ppo_rate(env: Any, steps: int, rollout: int, seed: int) -> float:
    """PPO steps per second of ``learn(steps)`` on ``env`` (after a one-roll-out warm-up)."""
    n = getattr(env, "num_envs", 1)
    n_steps = max(1, rollout // n)
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=min(64, n_steps * n), n_epochs=4,
                seed=seed, device="cpu", verbose=0, policy_kwargs={"net_arch": [64, 64]})
    model.learn(total_timesteps=n_steps * n)  # warm-up: kernels compiled / loaded, caches filled
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=True)
    return steps / (time.perf_counter() - t0)


def _step_rate(env: Any, steps: int, seed: int) -> tuple[float, float]:
    """Sub-environment steps per second of ``env.step`` (the policy's time excluded): per
    wall-clock second and per CPU second of this process (``time.process_time``; on a shared,
    loaded machine the wall rate also counts the time other processes held the core)."""
    obs, _ = env.reset(seed=seed)
    wall = cpu = 0.0
    for k in range(20 + steps):
        act = first_safe_gap_action(obs[:, :35])
        t0, c0 = time.perf_counter(), time.process_time()
        obs, *_ = env.step(act)
        if k >= 20:
            wall += time.perf_counter() - t0
            cpu += time.process_time() - c0
    n = steps * env.num_envs
    return n / wall, n / cpu


def _whatif_rates(n_envs: int, steps: int, seed: int) -> dict[str, dict[str, float]]:
    """env-steps/s (wall and CPU) of the plain and the what-if-wrapped vector env (module
    docstring)."""
    envs: dict[str, Any] = {"plain": lambda: RampMergeVectorEnv(n_envs)}
    for name in ("cv", "mdn"):
        pred = train_predictor(name, n_cases=20, seed=seed)
        for every in (1, 5):
            envs[f"{name}_every{every}"] = (lambda p=pred, e=every: VectorWhatIfObservation(
                RampMergeVectorEnv(n_envs), p, refresh_every=e))
    rates = {}
    for key, make in envs.items():
        wall, cpu = _step_rate(make(), steps, seed)
        rates[key] = {"wall": wall, "cpu": cpu}
        print(f"{'whatif ' + key:24s} {wall:10.0f} env-steps/s wall {cpu:10.0f} per CPU s", flush=True)
    return rates


def main() -> None:
    torch.set_num_threads(1)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2048, help="timed PPO steps on each mergebench env")
    p.add_argument("--hw-steps", type=int, default=200, help="timed PPO steps on highway-env merge-v0")
    p.add_argument("--n-envs", type=int, default=64, help="envs per vector env")
    p.add_argument("--predictor", default="hmm", help="predictor of the plan-choice observations")
    p.add_argument("--only", nargs="*", default=None,
                   help="subset of: adapter sb3_make_vec_env plan_choice highway whatif")
    p.add_argument("--whatif-steps", type=int, default=300, help="timed steps per what-if arm")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write the figures to this JSON file")
    a = p.parse_args()
    which = a.only or ["adapter", "sb3_make_vec_env", "plan_choice", "highway"]
    rates: dict[str, float] = {}
    whatif: dict[str, dict[str, float]] = {}
    for name in which:
        if name == "whatif":
            whatif = _whatif_rates(a.n_envs, a.whatif_steps, a.seed)
            continue
        if name == "adapter":
            rates[name] = _ppo_rate(SB3VecEnv(RampMergeVectorEnv(a.n_envs)), a.steps, ROLLOUT, a.seed)
        elif name == "sb3_make_vec_env":
            env = make_vec_env(merge_env.GYM_ENV_ID, n_envs=a.n_envs, seed=a.seed)
            rates[name] = _ppo_rate(env, a.steps, ROLLOUT, a.seed)
        elif name == "plan_choice":
            pred = train_predictor(a.predictor, n_cases=20, seed=a.seed)
            env = PlanChoiceVecEnv(pred, a.n_envs)
            env.seed(a.seed)
            rates[name] = _ppo_rate(env, a.steps, ROLLOUT, a.seed)
        elif name == "highway":
            rates[name] = _ppo_rate(gym.make("merge-v0"), a.hw_steps, min(128, a.hw_steps), a.seed)
        else:
            raise SystemExit(f"--only: unknown {name!r}")
        print(f"{name:18s} {rates[name]:10.1f} PPO steps/s", flush=True)
    out: dict[str, Any] = {"n_envs": a.n_envs, "steps": a.steps, "hw_steps": a.hw_steps,
                           "predictor": a.predictor, "steps_per_s": rates}
    if whatif:
        out["whatif_env_steps_per_s"] = whatif
    if "highway" in rates:
        out["x_highway"] = {k: v / rates["highway"] for k, v in rates.items() if k != "highway"}
        for k, v in out["x_highway"].items():
            print(f"{k:18s} {v:8.1f}x highway-env merge-v0 per PPO step")
    if "adapter" in rates and "sb3_make_vec_env" in rates:
        out["adapter_x_sb3_make_vec_env"] = rates["adapter"] / rates["sb3_make_vec_env"]
        print(f"adapter / SB3 make_vec_env: {out['adapter_x_sb3_make_vec_env']:.1f}x")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()
