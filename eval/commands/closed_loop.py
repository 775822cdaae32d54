"""``mergebench closed-loop``: run planners on reaction predictions and log every decision."""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import inspect
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from eval.commands.options import (
    LIMITS,
    add_backend_arguments,
    add_preset_arguments,
    add_scenario_arguments,
    backend_config,
    check_bound,
    check_finite,
    check_out_dir,
    preset_of,
    scenario_selection,
)

HELP = (
    "closed-loop planner testing: planners act on what-if predictions; every decision is judged by "
    "its branch's outcome (safe, near miss, unsafe with the collision partner; avoidable) and "
    "labelled non-defensive, planner defect, conservative or consistent"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the arguments of ``mergebench closed-loop``."""
    p.add_argument(
        "--planner", required=True, nargs="+", metavar="NAME_OR_MODULE:CLASS",
        help="planner(s): gap, risk, risk_bounded, trusting, yield_gate, a plug-in of the entry-point group "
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
    p.add_argument("--threshold", type=float, default=None,
                   help="the threshold parameter of every chosen planner that has one (risk: the "
                        "expected criticality bound [1/s]); an error if none has (see --planner-param)")
    p.add_argument("--planner-param", action="append", default=[], metavar="NAME.KEY=VALUE",
                   help="a constructor parameter of planner NAME (as given to --planner, or its "
                        "name), e.g. risk_bounded.bound=0.1; VALUE is read as JSON, else as a "
                        "string; repeatable; checked against the planner's parameters and logged")
    p.add_argument("--plan-kinds", nargs="+", default=None, metavar="KIND",
                   help="candidate plans (abort wait merge_behind keep merge_ahead; default "
                        "abort wait merge_behind merge_ahead)")
    p.add_argument("--max-time", type=float, default=None, metavar="S",
                   help="episode time limit in seconds (default 60)")
    p.add_argument("--near-miss-ttc", type=float, default=None, metavar="S",
                   help="a minimum TTC to any vehicle below this is a near miss (default 1.5 s)")
    add_scenario_arguments(p)
    p.add_argument("--batch", type=int, default=None, metavar="N",
                   help="simulate mode: episodes each process runs at once in one batched engine "
                        "(default 64; 1: one after the other); never changes the outputs")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    add_backend_arguments(p)


def _predictor(spec: str, args: argparse.Namespace, preset: Any, log: Any) -> tuple[str, Any]:
    # imported when the command runs: `mergebench --help` loads none of this
    from eval.closed_loop import ORACLE, train_predictor
    from eval.training import is_model_file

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


def _parse_planner_params(items: list[str]) -> dict[str, dict[str, Any]]:
    """``--planner-param NAME.KEY=VALUE`` items as ``{NAME: {KEY: VALUE}}`` (VALUE as JSON, else
    the string)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        lhs, eq, raw = item.partition("=")
        name, dot, key = lhs.rpartition(".")
        if not eq or not dot or not name or not key:
            raise ValueError(f"--planner-param: expected NAME.KEY=VALUE, got {item!r}")
        try:
            value: Any = json.loads(raw)
        except ValueError:
            value = raw
        out.setdefault(name, {})[key] = value
    return out


def _planner_kwargs(spec: str, factory: Any, given: dict[str, Any], threshold: float | None) -> dict[str, Any]:
    """The keyword arguments of planner ``spec``, each checked against its constructor."""
    # imported when the command runs: `mergebench --help` loads none of this
    from merge_env.plugins import constructor_params

    try:
        known = constructor_params(factory) if isinstance(factory, type) else [
            n for n, p in inspect.signature(factory).parameters.items()
            if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]
    except (TypeError, ValueError):
        known = list(given)
    kw = dict(given)
    bad = sorted(set(kw) - set(known))
    if bad:
        raise ValueError(f"--planner-param: planner {spec!r} has no parameter {', '.join(map(repr, bad))}; "
                         f"its parameters: {', '.join(known) or 'none'}")
    if threshold is not None and "threshold" in known:
        kw.setdefault("threshold", threshold)
    return kw


def _config(args: argparse.Namespace) -> Any:
    """The :class:`~eval.closed_loop.ClosedLoopConfig` of the flags (errors name the flag)."""
    # imported when the command runs: `mergebench --help` loads none of this
    from eval.closed_loop import ClosedLoopConfig

    kw: dict[str, Any] = {"mode": args.mode, "preset": preset_of(args), "decision_interval": args.decision_interval}
    for flag, key in (("--plan-kinds", "plan_kinds"), ("--max-time", "max_time"), ("--near-miss-ttc", "near_miss_ttc")):
        val = getattr(args, key)
        if val is None:
            continue
        try:
            ClosedLoopConfig(**{**kw, key: val})
        except ValueError as exc:
            raise ValueError(f"{flag}: {exc}") from None
        kw[key] = val
    return ClosedLoopConfig(**kw)


def run(args: argparse.Namespace) -> int:
    """Run ``mergebench closed-loop``; returns the exit code. The run lock of ``--out`` is taken
    once the arguments are checked, so a run (or ``--resume``) beside a running one is refused
    before any training."""
    # imported when the command runs: `mergebench --help` loads none of this
    from eval.closed_loop import RUN_LOCK
    from merge_env.io import run_lock

    # checked before anything is created or trained (the episodes' numpy seeds; within it every
    # episode seed of run_closed_loop's check_run_seed fits too)
    check_bound("--seed", args.seed, hi=2**32 - 1)
    with contextlib.ExitStack() as stack:  # OS errors: one line from eval.cli, as every command
        return _run(args, lambda: stack.enter_context(run_lock(args.out, RUN_LOCK, "closed-loop")))


def _run(args: argparse.Namespace, lock: Callable[[], None]) -> int:
    """The body of :func:`run`; ``lock()`` takes the run lock (held until :func:`run` returns)."""
    # imported when the command runs: `mergebench --help` loads none of this
    from eval import planners as planner_registry
    from eval.closed_loop import DEFAULT_BATCH, ORACLE, run_closed_loop
    from eval.closed_loop_report import write_closed_loop_report
    from eval.decision_log import format_summary, read_log
    from eval.scenarios import ScenarioSet, episode_seeds
    from eval.training import is_model_file
    from merge_env.io import location

    check_bound("--episodes", args.episodes, lo=1)
    if args.batch is not None:
        check_bound("--batch", args.batch, lo=1)
    check_bound("--train-cases", args.train_cases, lo=1, hi=LIMITS["--shard-size"])
    check_finite("--decision-interval", args.decision_interval, 0.0, 60.0)
    if args.decision_interval <= 0:
        raise ValueError(f"--decision-interval: must be > 0, got {args.decision_interval!r}")
    if args.threshold is not None:
        check_finite("--threshold", args.threshold, 0.0, 1e6)
    check_out_dir("--out", args.out)
    backend_config(args)
    cfg = _config(args)
    given = _parse_planner_params(args.planner_param)
    planners: list[tuple[str, Any]] = []
    specs: dict[str, str] = {}
    used: set[str] = set()
    takes_threshold = False
    for spec in args.planner:
        factory = planner_registry.get_factory(spec)
        cls_name = getattr(factory, "name", None)
        # a plug-in named by module:Class is logged by its registered name (its `name`)
        name = cls_name if (":" in spec and isinstance(cls_name, str) and cls_name != "planner") else spec
        if name in specs:
            raise ValueError(f"--planner: two planners named {name!r} ({specs[name]!r} and {spec!r})")
        params = {**given.get(name, {}), **given.get(spec, {})}
        used |= {k for k in (name, spec) if k in given}
        kw = _planner_kwargs(spec, factory, params, args.threshold)
        takes_threshold |= args.threshold is not None and "threshold" in kw
        specs[name] = spec
        planners.append((name, planner_registry.make(spec, **kw)))
    unknown = sorted(set(given) - used)
    if unknown:
        raise ValueError(f"--planner-param: {', '.join(map(repr, unknown))} is not a chosen planner "
                         f"({', '.join(specs)})")
    if args.threshold is not None and not takes_threshold:
        raise ValueError(f"--threshold: none of the planners {', '.join(specs)} has a threshold parameter "
                         "(set a planner's own parameters with --planner-param NAME.KEY=VALUE)")
    sset, flt = scenario_selection(args)
    if sset is ScenarioSet.CRITICAL and args.mode != "simulate":
        raise ValueError("--scenarios critical: needs --mode simulate")
    log_path = location(args.out) / "decisions.jsonl"
    if log_path.exists() and not args.resume:  # before any training
        raise FileExistsError(f"{log_path} exists; continue that run with --resume, or choose a new --out directory")
    # every predictor is checked before any is trained; a resumed run verifies the model files
    files = {spec: _file_digest(spec) for spec in args.predictor if is_model_file(spec, (ORACLE,))}
    seeds = None
    if sset is ScenarioSet.CRITICAL:
        seeds = episode_seeds(args.episodes, args.seed, cfg.preset, sset, flt, cfg.time)
    lock()  # before any training: a run beside a running one is refused at once
    predictors = [_predictor(spec, args, cfg.preset, print) for spec in args.predictor]
    t0 = time.perf_counter()
    run_info: dict[str, Any] = {"predictor_specs": list(args.predictor), "train_cases": args.train_cases,
                                "planner_specs": specs, "planner_params": given,
                                "scenarios": sset.value}
    if sset is ScenarioSet.CRITICAL:
        run_info["scenario_filter"] = flt.to_json()
    if files:
        run_info["model_sha256"] = files
    if args.data is not None:  # replayed cases: a resumed run must replay the same ones
        run_info["data"] = str(args.data)
    # a failed start leaves no log without a finished episode (run_closed_loop discards it)
    summary = run_closed_loop(
        planners, predictors, args.episodes, args.out, config=cfg, seed=args.seed,
        data=args.data, progress=not args.no_progress, run_info=run_info, resume=args.resume,
        backend=backend_config(args), episode_seeds=seeds,
        batch=DEFAULT_BATCH if args.batch is None else args.batch,
    )  # fmt: skip
    local = location(args.out).local
    if local is not None and args.mode == "simulate" and isinstance(cfg.preset, str):
        # report.html: the table, the paired differences, the worst decisions re-simulated
        paired = json.loads((local / "paired.json").read_text())
        write_closed_loop_report(local / "report.html", read_log(local), summary, paired)
    print(format_summary(summary))
    print(f"logs in {args.out}/ ({time.perf_counter() - t0:.0f} s)")
    return 0
