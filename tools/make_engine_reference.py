"""Write tests/merge_env/envs/data/merge_episode_reference.npz: trajectories of the single envs'
episode engine, for ``tests/merge_env/envs/test_engine_reference.py``.

Made with the engine before issue 27 moved it onto :class:`merge_env.sim.episodes.EpisodeBatch`
(``merge_env.envs.parallel_env.MergeEpisode`` stepping ``sim_step`` itself, commit d9ecca7):

    PYTHONPATH=OLD_CHECKOUT python tools/make_engine_reference.py OUT.npz

Runs (:func:`runs`, shared with the test): :class:`merge_env.RampMergeParallelEnv` from
``reset(seed=s)``, both agents given the actions of :func:`actions`; in simulate mode (with and
without actuation noise) and replaying a simulated case with the host and target braking hard
for 40 steps (the logged vehicles behind them hand over); and
:class:`merge_env.envs.gym_env.RampMergeEnv` (the host given the actions, the target driven by
its model, which reads the episode's innovations) simulating and replaying (``target="model"``).
Stored per run: the scene's ``(x, y, v, a)`` ``(S + 1, 4 V)`` after reset and every step, the
target model's noise state ``(S + 1,)`` (which the innovations drive), the host's observations
``(S + 1, 35)`` and, when replaying, the handed-over vehicles ``(V,)`` at the end.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

STEPS = 120


def runs() -> dict[str, dict[str, Any]]:
    """``{name: {"seed", "env" (keyword arguments), "case" (index or None), "brake"}}``."""
    from merge_env.sim.dynamics import DynamicsParams

    return {
        "sim_s3": {"seed": 3, "env": {}, "case": None, "brake": 0},
        "sim_noise_s5": {"seed": 5, "env": {"dyn": DynamicsParams(accel_noise=0.5)}, "case": None, "brake": 0},
        "replay_c0": {"seed": 0, "env": {}, "case": 0, "brake": 40},
        "replay_noise_c1": {"seed": 1, "env": {"dyn": DynamicsParams(accel_noise=0.5)}, "case": 1, "brake": 40},
        "gym_sim_s4": {"seed": 4, "env": {}, "case": None, "brake": 0, "gym": True},
        "gym_replay_c1": {"seed": 2, "env": {"target": "model"}, "case": 1, "brake": 20, "gym": True},
    }


def cases() -> list[Any]:
    """The replayed cases: the first two simulated merges of seeds 0.. (i80_congested)."""
    from merge_env.sim.cases import simulate_cases

    out, _ = simulate_cases(list(range(6)))
    return out[:2]


def actions(k: int, brake: int) -> dict[str, np.ndarray]:
    """Both agents' actions at step ``k``: hard braking for the first ``brake`` steps, then a
    smooth, deterministic pattern (accelerations [m/s^2], host lateral speed [m/s])."""
    if k < brake:
        return {"host": np.array([-8.0, 0.0], np.float32), "target": np.array([-8.0], np.float32)}
    return {"host": np.array([0.8 * np.sin(0.1 * k), -0.4 + 0.3 * np.cos(0.07 * k)], np.float32),
            "target": np.array([0.6 * np.cos(0.05 * k)], np.float32)}


def run(name: str, spec: dict[str, Any], case_list: list[Any]) -> dict[str, np.ndarray]:
    """One run's ``state``, ``noise``, ``obs`` (and ``released``) arrays: the parallel env's
    ``state()`` and host observations, or (``spec["gym"]``) the Gymnasium env's scene
    kinematics and observations with the host given the host's actions."""
    from merge_env import RampMergeParallelEnv
    from merge_env.envs.gym_env import RampMergeEnv

    gym = bool(spec.get("gym"))
    options = None if spec["case"] is None else {"case": case_list[spec["case"]]}
    if gym:
        env: Any = RampMergeEnv(max_steps=1000, **spec["env"])

        def state() -> np.ndarray:
            return env.sim_state.scene.kinematics()[0].ravel()
    else:
        env = RampMergeParallelEnv(max_cycles=1000, **spec["env"])
        state = env.state
    obs, _ = env.reset(seed=spec["seed"], options=options)
    states, noise, host_obs = [state()], [env.sim_state.drivers.noise[0]], [obs if gym else obs["host"]]
    for k in range(STEPS):
        act = actions(k, spec["brake"])
        obs, _, term, trunc, _ = env.step(act["host"] if gym else act)
        states.append(state())
        noise.append(env.sim_state.drivers.noise[0])
        host_obs.append(obs if gym else obs["host"])
        if (term or trunc) if gym else (term["host"] or trunc["host"]):
            break
    out = {f"{name}.state": np.stack(states), f"{name}.noise": np.array(noise), f"{name}.obs": np.stack(host_obs)}
    if options is not None:
        out[f"{name}.released"] = np.array(env._ep.released)
    return out


def main(path: str) -> None:
    case_list = cases()
    out: dict[str, np.ndarray] = {}
    for name, spec in runs().items():
        out.update(run(name, spec, case_list))
    np.savez_compressed(path, **out)
    print({k: v.shape for k, v in out.items()})


if __name__ == "__main__":
    main(sys.argv[1])
