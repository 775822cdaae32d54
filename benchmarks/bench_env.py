"""Environment throughput: mergebench envs vs highway-env's ``merge-v0``, in one run.

Same 10 Hz scenario size for all: 13 vehicles (host, target, front and 10 others; highway-env's
merge-v0 gets 8 extra IDM vehicles on top of its 5 so it also has 13). Measures:

* highway-env ``merge-v0`` (simulation_frequency = policy_frequency = 10) env steps/s,
* :class:`merge_env.RampMergeParallelEnv` env steps/s (both agents act),
* :class:`merge_env.envs.gym_env.RampMergeEnv` env steps/s,
* :class:`merge_env.envs.vector_env.RampMergeVectorEnv` scenario-steps/s at 1,000 scenarios,
* a bare batched numpy IDM step of the same batch (``--scenarios`` x 10 vehicles, no
  observations, events or rewards), the ceiling of a numpy step, and the vector env's ratio to it
  (and the same step with 13 vehicles a scenario, the vector env's slot count, for reference),
* :func:`merge_env.sim.simulator.simulate_cases` cases per minute,

and prints ratios to highway-env (targets: single env >= 50x, vector env >= 1,000,000
scenario-steps/s) and the peak traced memory (tracemalloc) of each, plus the process peak RSS.

Run: ``.venv/bin/python benchmarks/bench_env.py [--seconds 3]``. Other processes sharing the
CPU make absolute numbers noisy; ratios within one run are the meaningful figures.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
import tracemalloc
import warnings
from collections.abc import Callable

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
warnings.filterwarnings("ignore")


def _rate(step: Callable[[], int], seconds: float) -> tuple[float, float]:
    """Calls ``step`` (returning units done) for ``seconds`` of wall time; returns units per
    wall-clock second and per second of this process's CPU time (less sensitive to other
    processes sharing the cores)."""
    step()  # warm-up
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        n += step()
    return n / (time.perf_counter() - t0), n / max(time.process_time() - c0, 1e-9)


def _peak_mb(make: Callable[[], Callable[[], int]], n: int = 50) -> float:
    tracemalloc.start()
    step = make()
    for _ in range(n):
        step()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def make_highway(extra: int = 8) -> Callable[[], int]:
    import gymnasium
    import highway_env  # noqa: F401
    from highway_env import utils

    env = gymnasium.make("merge-v0", config={"simulation_frequency": 10, "policy_frequency": 10})
    rng = np.random.default_rng(0)

    def reset() -> None:
        env.reset(seed=int(rng.integers(1 << 30)))
        base = env.unwrapped
        road = base.road
        cls = utils.class_from_path(base.config["other_vehicles_type"])
        for k in range(extra):
            lane = road.network.get_lane(("a", "b", k % 2))
            road.vehicles.append(cls(road, lane.position(130.0 + 25.0 * k, 0.0), speed=29.0))
        assert len(road.vehicles) == 5 + extra

    reset()

    def step() -> int:
        _, _, term, trunc, _ = env.step(1)
        if term or trunc:
            reset()
        return 1

    return step


def make_parallel() -> Callable[[], int]:
    from merge_env import RampMergeParallelEnv

    env = RampMergeParallelEnv()
    env.reset(seed=0)
    acts = {"host": np.array([0.3, 0.0], np.float32), "target": np.array([0.0], np.float32)}

    def step() -> int:
        env.step(acts)
        if not env.agents:
            env.reset()
        return 1

    return step


def make_gym() -> Callable[[], int]:
    from merge_env.envs.gym_env import RampMergeEnv

    env = RampMergeEnv()
    env.reset(seed=0)
    act = np.array([0.3, 0.0], np.float32)

    def step() -> int:
        _, _, term, trunc, _ = env.step(act)
        if term or trunc:
            env.reset()
        return 1

    return step


def make_vector(n: int = 1000) -> Callable[[], int]:
    from merge_env.envs.vector_env import RampMergeVectorEnv

    env = RampMergeVectorEnv(n)
    env.reset(seed=0)
    acts = np.tile(np.array([0.3, 0.0]), (n, 1))

    def step() -> int:
        env.step(acts)
        return n

    return step


def make_numpy_idm(n: int = 1000, n_vehicles: int = 10, dt: float = 0.1) -> Callable[[], int]:
    """A bare batched numpy IDM step of ``n`` single-lane platoons of ``n_vehicles`` (leader
    gaps, IDM accelerations, Euler update; no observations, events or rewards): the ceiling a
    numpy step of the same batch could reach."""
    rng = np.random.default_rng(0)
    length, v0, T, a, b, s0 = 4.5, 30.0, 1.5, 1.5, 2.0, 2.0
    x0 = np.cumsum(rng.uniform(15.0, 40.0, (n, n_vehicles)), axis=1)[:, ::-1].copy()  # column 0 leads
    v_init = rng.uniform(5.0, 25.0, (n, n_vehicles))
    x, v = x0.copy(), v_init.copy()
    sq = 2.0 * np.sqrt(a * b)

    def step() -> int:
        nonlocal x, v
        gap = np.empty_like(x)
        dv = np.empty_like(v)
        gap[:, 0] = np.inf
        dv[:, 0] = 0.0
        gap[:, 1:] = x[:, :-1] - length - x[:, 1:]
        dv[:, 1:] = v[:, 1:] - v[:, :-1]
        s_star = s0 + np.maximum(0.0, v * T + v * dv / sq)
        acc = a * (1.0 - (v / v0) ** 4 - (s_star / np.maximum(gap, 0.1)) ** 2)
        acc = np.clip(acc, -8.0, 4.0)
        x = x + v * dt + 0.5 * acc * dt * dt
        v = np.maximum(v + acc * dt, 0.0)
        if not np.isfinite(x).all() or (gap[:, 1:] < -50).any():  # keep the state bounded
            x, v = x0.copy(), v_init.copy()
        return n

    return step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="measuring time per env [s]")
    ap.add_argument("--scenarios", type=int, default=1000, help="vector env batch size")
    args = ap.parse_args()
    # numba kernels: compiled on the first run (cache=True), loaded from the on-disk cache after
    t0 = time.perf_counter()
    from merge_env.sim.simulator import simulate_cases

    simulate_cases([0])
    make_gym()()
    make_vector(4)()
    jit_s = time.perf_counter() - t0
    cache_state = "compiled or loaded from cache, see merge_env/__pycache__/kernels.*.nbi"
    rows = []
    hw, hw_c = _rate(make_highway(), args.seconds)
    rows.append(("highway-env merge-v0 (13 veh)", hw, hw_c, "steps/s", _peak_mb(make_highway, 20)))
    hw5, hw5_c = _rate(make_highway(extra=0), args.seconds)
    rows.append(("highway-env merge-v0 (5 veh, default)", hw5, hw5_c, "steps/s", float("nan")))
    par, par_c = _rate(make_parallel(), args.seconds)
    rows.append(("RampMergeParallelEnv", par, par_c, "steps/s", _peak_mb(make_parallel)))
    gym, gym_c = _rate(make_gym(), args.seconds)
    rows.append(("RampMergeEnv (gymnasium)", gym, gym_c, "steps/s", _peak_mb(make_gym)))
    vec, vec_c = _rate(make_vector(args.scenarios), args.seconds)
    rows.append((f"RampMergeVectorEnv ({args.scenarios})", vec, vec_c, "scenario-steps/s",
                 _peak_mb(lambda: make_vector(args.scenarios), 10)))
    idm, idm_c = _rate(make_numpy_idm(args.scenarios), args.seconds)
    rows.append((f"bare numpy IDM step ({args.scenarios} x 10)", idm, idm_c, "scenario-steps/s", float("nan")))
    # the same ceiling with as many vehicles as the vector env's scenes hold (13 slots, all
    # stepped): the baseline is the 10-vehicle one above, this row is for reference
    idm13, idm13_c = _rate(make_numpy_idm(args.scenarios, n_vehicles=13), args.seconds)
    rows.append((f"bare numpy IDM step ({args.scenarios} x 13)", idm13, idm13_c, "scenario-steps/s",
                 float("nan")))
    t0, c0 = time.perf_counter(), time.process_time()
    simulate_cases(range(256))
    cpm = 256 / (time.perf_counter() - t0) * 60.0
    cpm_c = 256 / (time.process_time() - c0) * 60.0
    rows.append(("simulate_cases (256 seeds)", cpm, cpm_c, "cases/min", float("nan")))
    print(f"{'env':40s} {'wall rate':>14s} {'CPU rate':>14s} {'unit':18s} {'x hw wall':>9s} "
          f"{'x hw CPU':>9s} {'peak MiB':>9s}")
    for name, rate, rate_c, unit, mem in rows:
        r1 = rate / hw if unit != "cases/min" else float("nan")
        r2 = rate_c / hw_c if unit != "cases/min" else float("nan")
        print(f"{name:40s} {rate:14,.0f} {rate_c:14,.0f} {unit:18s} {r1:9.1f} {r2:9.1f} {mem:9.1f}")
    print(f"targets: single env >= 50x highway-env -> parallel {par / hw:.1f}x (CPU {par_c / hw_c:.1f}x), "
          f"gym {gym / hw:.1f}x (CPU {gym_c / hw_c:.1f}x); vector >= 1,000,000 scenario-steps/s -> "
          f"{vec:,.0f} wall, {vec_c:,.0f} per CPU-second")
    print(f"vector env / bare numpy IDM step of the same batch: {vec / idm:.2f}x wall "
          f"({vec_c / idm_c:.2f}x CPU); against 13 vehicles a scenario (the env's slot count): "
          f"{vec / idm13:.2f}x wall ({vec_c / idm13_c:.2f}x CPU)")
    print(f"kernel start-up (numba import + compile or cache load + first steps): {jit_s:.1f} s; {cache_state}")
    print(f"process peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
