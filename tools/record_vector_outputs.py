"""Record the vector env's outputs, for a before / after identity check of a change to its engine.

    python tools/record_vector_outputs.py OUT.npz            # record (run from a checkout's root)
    python tools/record_vector_outputs.py --compare A.npz B.npz

Records :class:`merge_env.envs.vector_env.RampMergeVectorEnv` on both of its step paths: the
batch-by-batch one (scenarios the fused step does not cover: actuation noise, a road with one
main lane, whose leaders are searched; and the default scenarios with the fused step switched
off) and the fused one (the default scenarios), each for ``num_envs`` 7 and 64, both autoreset
modes and several seeds x 500 steps of random actions (``max_steps`` 120, so episodes end and
restart): observations, rewards, terminations, truncations and infos (events, reward terms,
``final_obs``), and every 50 steps the :attr:`~RampMergeVectorEnv.sim` /
:attr:`~RampMergeVectorEnv.params` snapshots and :meth:`~RampMergeVectorEnv.agent_kinematics`.

``--compare`` is :func:`tools.record_env_outputs.compare` (its `main`) (exact equality, NaN equal to NaN).
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from record_env_outputs import Recorder, main

from merge_env.envs.vector_env import RampMergeVectorEnv
from merge_env.sim.drivers import get_preset
from merge_env.sim.dynamics import DynamicsParams

STEPS = 500
SEEDS = (0, 1, 2)
ACCESS_EVERY = 50


def _configs() -> dict[str, dict]:
    one_lane = replace(get_preset("us101_moderate").road, main_lanes=(5,), ramp_lane=6)
    return {
        "noise": {"dyn": DynamicsParams(accel_noise=0.5)},
        "one_lane": {"preset": "us101_moderate", "road": one_lane},
        "one_lane_noise": {"preset": "us101_moderate", "road": one_lane,
                           "dyn": DynamicsParams(accel_noise=0.3)},
        "plain": {},
    }


def run(rec: Recorder, key: str, env: RampMergeVectorEnv, seed: int) -> None:
    rng = np.random.default_rng(1000 + seed)
    obs, _ = env.reset(seed=seed)
    rec.put(f"{key}/obs0", obs)
    lo, hi = env.single_action_space.low, env.single_action_space.high
    cols = {n: [] for n in ("obs", "reward", "terminated", "truncated", "event")}
    terms: dict[str, list] = {}
    final: list = []
    for k in range(STEPS):
        act = rng.uniform(lo, hi, (env.num_envs, 2))
        obs, reward, term, trunc, info = env.step(act)
        for n, v in zip(cols, (obs, reward, term, trunc, info["event"])):
            cols[n].append(v)
        for n, v in info["reward_terms"].items():
            terms.setdefault(n, []).append(v)
        if "final_obs" in info:
            final.append(np.where(info["_final_obs"][:, None], info["final_obs"], 0.0))
        if k % ACCESS_EVERY == 0:
            rec.put_obj(f"{key}/sim{k}", env.sim)
            rec.put_obj(f"{key}/params{k}", env.params)
            rec.put(f"{key}/agents{k}", env.agent_kinematics())
            rec.put(f"{key}/dims{k}", env.agent_dims())
    for n, v in cols.items():
        rec.put(f"{key}/{n}", np.array(v))
    for n, v in terms.items():
        rec.put(f"{key}/terms/{n}", np.array(v))
    if final:
        rec.put(f"{key}/final_obs", np.array(final))


def record() -> dict[str, np.ndarray]:
    rec = Recorder()
    for name, kw in _configs().items():
        for paths in (("fused", "batch") if name == "plain" else ("batch",)):
            for B in (7, 64):
                for mode in ("next_step", "same_step"):
                    for seed in SEEDS:
                        env = RampMergeVectorEnv(B, max_steps=120, autoreset_mode=mode, **kw)
                        if paths == "batch":
                            env._init_buffers = lambda: None  # no fused step
                        run(rec, f"{name}/{paths}/{B}/{mode}/{seed}", env, seed)
    return rec.out


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:], record))
