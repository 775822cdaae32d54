"""Closed-loop throughput of two checkouts, measured side by side over the same time window.

On a shared machine one configuration's rate moves by up to 1.6x between runs minutes apart, so
back-to-back runs of an old and a new tree give ratios anywhere from 6x to 15x. This script runs
both trees **at the same time**, each pinned to its own core (``os.sched_setaffinity``), so both
see the same machine:

* the *baseline* checkout runs the configuration's episodes once;
* the *candidate* checkout runs the same episodes again and again until the baseline is done
  (a run that ends after the baseline's is not counted);
* each side's rate is episodes per second of its own CPU time (wall rates are printed too).

Both sides train the predictor and run one warm-up episode (numba's cache, OSQP set-ups) before
either starts the clock. Each side is this script in ``--side`` mode, started with
``PYTHONPATH=<checkout>`` so it imports that tree's ``eval`` (a tree as old as 804dfde works).
Needs two free cores; other work on the machine makes both sides slower together.

Run: ``.venv/bin/python benchmarks/ab_closed_loop.py --baseline OLD_CHECKOUT [--candidate .]
[--episodes 1000] [--configs oracle/risk_bounded oracle/gap cv/risk_bounded cv/gap]
[--preset i80_congested] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEFAULT_CONFIGS = ("oracle/risk_bounded", "oracle/gap", "cv/risk_bounded", "cv/gap")


def side(args: argparse.Namespace) -> None:
    """One side: warm up, signal, wait for the other side, then run (once or until told)."""
    from eval import planners as planner_registry
    from eval.closed_loop import ORACLE, ClosedLoopConfig, run_closed_loop, train_predictor

    os.sched_setaffinity(0, {args.core})
    cfg = ClosedLoopConfig(preset=args.preset)
    predictor, planner = args.config.split("/")
    pred = ORACLE if predictor == ORACLE else train_predictor(predictor, n_cases=40, preset=args.preset)
    sync = Path(args.sync)
    with tempfile.TemporaryDirectory() as tmp:
        run_closed_loop([(planner, planner_registry.make(planner))], [(predictor, pred)], 1,
                        Path(tmp) / "warm", config=cfg, seed=7, progress=False)  # fmt: skip
        (sync / f"{args.role}.ready").touch()
        other = "candidate" if args.role == "baseline" else "baseline"
        while not (sync / f"{other}.ready").exists():
            time.sleep(0.05)
        runs: list[tuple[float, float]] = []
        while True:
            c0, w0 = time.process_time(), time.perf_counter()
            run_closed_loop([(planner, planner_registry.make(planner))], [(predictor, pred)],
                            args.episodes, Path(tmp) / f"r{len(runs)}", config=cfg, seed=args.seed,
                            progress=False)  # fmt: skip
            done = (time.process_time() - c0, time.perf_counter() - w0)
            if args.role == "baseline":
                runs.append(done)
                (sync / "baseline.done").touch()
                break
            if (sync / "baseline.done").exists():
                if not runs:  # slower than the baseline: its one run, a longer window
                    runs.append(done)
                break  # (a later run that ended after the baseline's: outside the window)
            runs.append(done)
    n = args.episodes * len(runs)
    print(json.dumps({"runs": len(runs), "episodes": n,
                      "cpu_rate": n / sum(r[0] for r in runs) if runs else float("nan"),
                      "wall_rate": n / sum(r[1] for r in runs) if runs else float("nan")}))  # fmt: skip


def run_pair(args: argparse.Namespace, config: str) -> dict[str, dict[str, float]]:
    """Both sides of one configuration at once; their JSON lines by role."""
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        raise SystemExit("ab_closed_loop: needs two cores")
    with tempfile.TemporaryDirectory() as sync:
        procs = {}
        for role, tree, core in (("baseline", args.baseline, cores[0]),
                                 ("candidate", args.candidate, cores[1])):  # fmt: skip
            env = {**os.environ, "PYTHONPATH": str(Path(tree).resolve()), "NUMBA_NUM_THREADS": "1",
                   "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}  # fmt: skip
            cmd = [sys.executable, str(Path(__file__).resolve()), "--side", "--role", role,
                   "--core", str(core), "--sync", sync, "--config", config, "--episodes",
                   str(args.episodes), "--preset", args.preset, "--seed", str(args.seed)]  # fmt: skip
            procs[role] = subprocess.Popen(cmd, cwd=Path(tree).resolve(), env=env,
                                           stdout=subprocess.PIPE, text=True)  # fmt: skip
        # a side that fails stops the other (which would wait for it forever)
        while any(p.poll() is None for p in procs.values()):
            failed = [r for r, p in procs.items() if p.returncode not in (None, 0)]
            if failed:
                for p in procs.values():
                    if p.poll() is None:
                        p.kill()
                for p in procs.values():
                    p.wait()
                raise SystemExit(f"ab_closed_loop: the {failed[0]} side failed "
                                 f"(exit {procs[failed[0]].returncode}) on {config}")
            time.sleep(0.2)
        out = {}
        for role, proc in procs.items():
            stdout = proc.stdout.read() if proc.stdout else ""
            if proc.returncode:
                raise SystemExit(f"ab_closed_loop: the {role} side failed (exit {proc.returncode}) on {config}")
            out[role] = json.loads(stdout.strip().splitlines()[-1])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", help="the older checkout (its root directory)")
    ap.add_argument("--candidate", default=".", help="the newer checkout (default: this one)")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--configs", nargs="+", default=list(DEFAULT_CONFIGS), metavar="PREDICTOR/PLANNER")
    ap.add_argument("--preset", default="i80_congested")
    ap.add_argument("--seed", type=int, default=0, help="run seed: which episodes (default 0)")
    ap.add_argument("--side", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--role", help=argparse.SUPPRESS)
    ap.add_argument("--core", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--sync", help=argparse.SUPPRESS)
    ap.add_argument("--config", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.side:
        side(args)
        return
    if not args.baseline:
        ap.error("--baseline: the older checkout is required")
    for flag, tree in (("--baseline", args.baseline), ("--candidate", args.candidate)):
        if not (Path(tree) / "eval" / "closed_loop.py").is_file():
            ap.error(f"{flag} {tree}: not a mergebench checkout (no eval/closed_loop.py)")
    if args.episodes < 1:
        ap.error(f"--episodes: must be at least 1, got {args.episodes}")
    for config in args.configs:
        if len(config.split("/")) != 2 or not all(config.split("/")):
            ap.error(f"--configs {config}: expected PREDICTOR/PLANNER, e.g. oracle/risk_bounded")
    print(f"closed loop side by side, preset {args.preset}, {args.episodes} episodes, seed {args.seed}; "
          f"baseline {args.baseline}, candidate {args.candidate}")
    print("| predictor / planner | baseline episodes/CPU s | candidate episodes/CPU s (runs) | ratio |")
    print("|---|---|---|---|")
    for config in args.configs:
        got = run_pair(args, config)
        b, c = got["baseline"], got["candidate"]
        print(f"| {config} | {b['cpu_rate']:.2f} | {c['cpu_rate']:.2f} ({c['runs']}) | "
              f"{c['cpu_rate'] / b['cpu_rate']:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
