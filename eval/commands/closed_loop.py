"""``mergebench closed-loop``: run planners on reaction predictions and log every decision."""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from eval.commands.options import (
    add_backend_arguments,
    add_preset_arguments,
    backend_config,
    preset_of,
)

HELP = (
    "closed-loop planner testing: planners act on what-if predictions; every decision is logged "
    "as consistent, conservative or non-defensive"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the arguments of ``mergebench closed-loop``."""
    p.add_argument(
        "--planner", required=True, nargs="+", metavar="NAME_OR_MODULE:CLASS",
        help="planner(s): gap, risk, yield_gate, a plug-in of the entry-point group "
        "mergebench.planners, or module:Class (several run on the same episodes)",
    )  # fmt: skip
    p.add_argument(
        "--predictor", required=True, nargs="+", metavar="NAME_OR_MODEL",
        help="predictor name(s) (uniform, cv, hmm, mdn, irl, oracle, a plug-in) or saved .npz model(s)",
    )  # fmt: skip
    p.add_argument("--episodes", type=int, required=True, metavar="N", help="episodes per planner x predictor")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory, a path or a URI (file://, s3://, gs://, ...); "
                        "must not hold a log, unless --resume")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted run whose log is in --out (same arguments): its "
                        "completed episodes are kept, the rest are run")
    p.add_argument("--mode", choices=("simulate", "replay"), default="simulate", help="default simulate")
    p.add_argument("--seed", type=int, default=0, help="seed of episodes and training (default 0)")
    add_preset_arguments(p, file_help="a calibrated preset (mergebench calibrate --out) instead of --preset")
    p.add_argument("--data", metavar="DIR", help="replay mode: Parquet cases to replay (default: simulated)")
    p.add_argument("--decision-interval", type=float, default=1.0, metavar="S",
                   help="seconds between decisions (default 1.0)")
    p.add_argument("--train-cases", type=int, default=40, metavar="N",
                   help="simulated cases to train each named predictor on (default 40)")
    p.add_argument("--threshold", type=float, default=None, help="risk planner threshold [1/s]")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    add_backend_arguments(p)


def _predictor(spec: str, args: argparse.Namespace, preset: Any, log: Any) -> tuple[str, Any]:
    # imported when the command runs: `mergebench --help` loads none of this
    from eval.closed_loop import ORACLE, train_predictor
    from eval.commands.train import is_model_file

    if spec == ORACLE:
        return ORACLE, ORACLE
    if is_model_file(spec, (ORACLE,)):
        # imported when the command runs: `mergebench --help` loads none of this
        from predictors.registry import load_model

        return Path(spec).stem, load_model(spec)
    t0 = time.perf_counter()
    model = train_predictor(spec, n_cases=args.train_cases, seed=args.seed, preset=preset)
    log(f"trained {spec} on {args.train_cases} simulated cases in {time.perf_counter() - t0:.1f} s")
    return spec, model


def _file_digest(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def run(args: argparse.Namespace) -> int:
    """Run ``mergebench closed-loop``; returns the exit code. The run lock of ``--out`` is taken
    once the arguments are checked, so a run (or ``--resume``) beside a running one is refused
    before any training."""
    # imported when the command runs: `mergebench --help` loads none of this
    from eval.closed_loop import RUN_LOCK, check_run_seed
    from merge_env.io import run_lock

    try:  # checked before anything is created or trained
        check_run_seed(args.seed, args.episodes)
    except ValueError as exc:
        raise ValueError(f"--seed: {exc}") from None
    with contextlib.ExitStack() as stack:
        try:
            return _run(args, lambda: stack.enter_context(run_lock(args.out, RUN_LOCK, "closed-loop")))
        except (FileNotFoundError, FileExistsError):
            raise
        except OSError as exc:  # a full disk, a file size limit: one line, exit 2
            raise ValueError(f"{exc.filename or args.out}: {exc.strerror or exc}") from None


def _run(args: argparse.Namespace, lock: Callable[[], None]) -> int:
    """The body of :func:`run`; ``lock()`` takes the run lock (held until :func:`run` returns)."""
    # imported when the command runs: `mergebench --help` loads none of this
    from eval import planners as planner_registry
    from eval.closed_loop import ORACLE, ClosedLoopConfig, run_closed_loop
    from eval.commands.train import is_model_file
    from eval.decision_log import format_summary
    from merge_env.io import location

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    cfg = ClosedLoopConfig(mode=args.mode, preset=preset_of(args), decision_interval=args.decision_interval)
    planners = []
    for name in args.planner:
        kw = {"threshold": args.threshold} if (name == "risk" and args.threshold is not None) else {}
        planners.append((name, planner_registry.make(name, **kw)))
    log_path = location(args.out) / "decisions.jsonl"
    if log_path.exists() and not args.resume:  # before any training
        raise FileExistsError(f"{log_path} exists; continue that run with --resume, or choose a new --out directory")
    # every predictor is checked before any is trained; a resumed run verifies the model files
    files = {spec: _file_digest(spec) for spec in args.predictor if is_model_file(spec, (ORACLE,))}
    lock()  # before any training: a run beside a running one is refused at once
    predictors = [_predictor(spec, args, cfg.preset, print) for spec in args.predictor]
    t0 = time.perf_counter()
    run_info: dict[str, Any] = {"predictor_specs": list(args.predictor), "train_cases": args.train_cases}
    if files:
        run_info["model_sha256"] = files
    if args.data is not None:  # replayed cases: a resumed run must replay the same ones
        run_info["data"] = str(args.data)
    summary = run_closed_loop(
        planners, predictors, args.episodes, args.out, config=cfg, seed=args.seed,
        data=args.data, progress=not args.no_progress, run_info=run_info, resume=args.resume,
        backend=backend_config(args),
    )  # fmt: skip
    print(format_summary(summary))
    print(f"logs in {args.out}/ ({time.perf_counter() - t0:.0f} s)")
    return 0
