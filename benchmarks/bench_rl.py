"""PPO wall time: mergebench's reaction-probability host env vs highway-env's ``merge-v0``.

    python benchmarks/bench_rl.py [--steps 2048] [--hw-steps 200] [--predictor uniform]

Trains stable-baselines3 PPO (MlpPolicy 64x64, CPU, 1 thread, 4 epochs; minibatch 64 (or
``--batch-size``) on mergebench's roll-outs of 1,024 steps, 64 on highway-env's of 128) for ``--steps`` environment steps
on :func:`eval.rl.make_vec_env` (``--n-envs`` episodes batched: one simulator step and one
what-if query for all; ``--n-envs 1``: the single env :func:`eval.rl.make_env` with the what-if
observation wrapper; one step = one decision: pick a candidate plan, follow it 0.5 s;
observation = 8 state features + the predictor's reaction probabilities of every plan), and for
``--hw-steps`` steps on highway-env's ``merge-v0`` (one step = one 1 s policy decision, 15
simulation steps), in the same run. Prints both rates and the wall time for 100,000 steps,
**extrapolated** linearly from the measured steps unless ``--steps 100000`` is given (the
target is under 3 minutes; the issue quotes about 23 minutes for merge-v0 on this machine).
"""

from __future__ import annotations

import argparse
import json
import time


def _ppo_time(env, steps: int, n_steps: int, seed: int, batch_size: int = 64) -> float:
    from stable_baselines3 import PPO

    if hasattr(env, "num_envs"):
        env.seed(seed)
    else:
        env.reset(seed=seed)
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=batch_size, n_epochs=4,
                seed=seed, device="cpu", verbose=0, policy_kwargs={"net_arch": [64, 64]})
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    return time.perf_counter() - t0


def main() -> None:
    import torch

    torch.set_num_threads(1)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2048, help="PPO steps on the mergebench env")
    p.add_argument("--hw-steps", type=int, default=200, help="PPO steps on highway-env merge-v0 (0: skip)")
    p.add_argument("--predictor", default="hmm", help="predictor of the reaction probabilities")
    p.add_argument("--n-envs", type=int, default=64, help="batched envs (1: the single wrapped env)")
    p.add_argument("--batch-size", type=int, default=64, help="PPO minibatch size on mergebench")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write the figures to this JSON file")
    a = p.parse_args()

    from eval.closed_loop import train_predictor
    from eval.rl import make_env, make_vec_env

    pred = train_predictor(a.predictor, n_cases=20, seed=a.seed)
    env = make_env(pred) if a.n_envs == 1 else make_vec_env(pred, a.n_envs)
    n_steps = max(1, min(1024, a.steps) // a.n_envs)
    t_ours = _ppo_time(env, a.steps, n_steps, a.seed, min(a.batch_size, n_steps * a.n_envs))
    out = {"mergebench_steps": a.steps, "mergebench_wall_s": t_ours,
           "mergebench_steps_per_s": a.steps / t_ours,
           "mergebench_100k_s": 100_000 * t_ours / a.steps,
           "mergebench_100k_extrapolated": a.steps < 100_000, "predictor": a.predictor}
    kind = "PlanChoiceEnv+WhatIfObservation" if a.n_envs == 1 else f"PlanChoiceVecEnv x{a.n_envs}"
    out["n_envs"] = a.n_envs
    print(f"mergebench {kind} ({a.predictor}): {a.steps} PPO steps in "
          f"{t_ours:.1f} s = {a.steps / t_ours:.1f} steps/s -> 100,000 steps: "
          f"{out['mergebench_100k_s'] / 60:.1f} min" + (" (extrapolated)" if a.steps < 100_000 else ""))
    if a.hw_steps > 0:
        import gymnasium as gym
        import highway_env  # noqa: F401  (registers the envs)

        hw = gym.make("merge-v0")
        t_hw = _ppo_time(hw, a.hw_steps, min(128, a.hw_steps), a.seed, min(64, a.hw_steps))
        out.update(highway_steps=a.hw_steps, highway_wall_s=t_hw, highway_steps_per_s=a.hw_steps / t_hw,
                   highway_100k_s=100_000 * t_hw / a.hw_steps)
        print(f"highway-env merge-v0: {a.hw_steps} PPO steps in {t_hw:.1f} s = "
              f"{a.hw_steps / t_hw:.1f} steps/s -> 100,000 steps: {out['highway_100k_s'] / 60:.1f} min "
              "(extrapolated)")
        out["speedup_vs_highway"] = out["highway_100k_s"] / out["mergebench_100k_s"]
        print(f"ratio (highway-env time / mergebench time per step): {out['speedup_vs_highway']:.2f}x")
    target = 180.0
    print(f"target 100,000 steps < {target:.0f} s: "
          f"{'met' if out['mergebench_100k_s'] < target else 'MISSED'} ({out['mergebench_100k_s']:.0f} s)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()
