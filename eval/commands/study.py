"""``mergebench study``: does the fatality-aware score predict closed-loop outcomes?

A predictor family (:mod:`predictors.family`) scored offline (B, G, C, D, B_c) and run in closed
loop with each planner on the same scenarios; Kendall's tau of every offline metric with every
online outcome, with bootstrap intervals (:mod:`eval.study`, docs/study.md).
"""

from __future__ import annotations

import argparse
from typing import Any

from eval.commands.options import (
    add_backend_arguments,
    add_preset_arguments,
    add_scenario_arguments,
    backend_config,
    preset_of,
    scenario_selection,
)

HELP = (
    "metric validity: does B_c rank predictors by closed-loop safety better than B? (a predictor "
    "family, offline metrics, paired closed-loop episodes, Kendall's tau with bootstrap intervals)"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the arguments of ``mergebench study``."""
    add_preset_arguments(p, file_help="a calibrated preset (mergebench calibrate --out) instead of --preset")
    p.add_argument("--planners", nargs="+", default=None, metavar="NAME",
                   help="planners run with every member (default: risk_bounded risk)")
    p.add_argument(
        "--family", nargs="+", default=None, metavar="MEMBER_OR_BASE",
        help="family members BASE+KIND:VALUE (e.g. hmm+shift:-0.3, irl+temp:2), or bare base "
             "names, each expanded into the standard transforms (temp, shift, bias, mix_uniform, "
             "mix_oracle); default: cv hmm irl (33 members; --quick: 24 over cv and hmm)",
    )  # fmt: skip
    p.add_argument("--episodes", type=int, default=None, metavar="N",
                   help="closed-loop episodes per planner x member (default 300; --quick 40)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory; must not hold a study's closed-loop log, unless --resume")
    p.add_argument("--quick", action="store_true",
                   help="the quick size (24 members, 40 episodes, 80 + 40 cases, 500 bootstrap "
                        "replicates): under 15 minutes on 2 cores")
    p.add_argument("--train-cases", type=int, default=None, metavar="N",
                   help="simulated cases the base predictors train on (default 200; --quick 80)")
    p.add_argument("--test-cases", type=int, default=None, metavar="N",
                   help="held-out simulated cases of the offline metrics (default 100; --quick 40)")
    p.add_argument("--bootstrap", type=int, default=None, metavar="R",
                   help="bootstrap replicates (default 1000; --quick 500)")
    p.add_argument("--near-miss-ttc", type=float, default=None, metavar="S",
                   help="an episode whose minimum TTC between the host and any vehicle is below "
                        "this is a near miss [s] (default 1.5)")
    add_scenario_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="seed of data, models, episodes, bootstrap")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted study in --out (same arguments)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    add_backend_arguments(p)


def _members(specs: list[str]) -> tuple[str, ...]:
    # imported when the command runs: `mergebench --help` loads none of this
    from predictors.family import family_specs, is_member_spec

    out: list[str] = []
    for s in specs:
        out.extend([s] if is_member_spec(s) else family_specs([s]))
    return tuple(dict.fromkeys(out))


def run(args: argparse.Namespace) -> int:
    """Run ``mergebench study``; returns the exit code."""
    # imported when the command runs: `mergebench --help` loads none of this
    from eval.study import QUICK, StudyConfig, run_study

    kw: dict[str, Any] = dict(QUICK) if args.quick else {}
    for flag, key in (("episodes", "episodes"), ("train_cases", "train_cases"),
                      ("test_cases", "test_cases"), ("bootstrap", "n_bootstrap")):
        v = getattr(args, flag)
        if v is not None:
            if v < 1:
                raise ValueError(f"--{flag.replace('_', '-')}: must be >= 1, got {v}")
            kw[key] = v
    if args.family:
        kw["members"] = _members(args.family)
    if args.planners:
        kw["planners"] = tuple(args.planners)
    if args.near_miss_ttc is not None:  # else the closed loop's default (eval.outcomes.NEAR_MISS_TTC)
        if not args.near_miss_ttc > 0:
            raise ValueError(f"--near-miss-ttc: must be > 0, got {args.near_miss_ttc}")
        kw["near_miss_ttc"] = args.near_miss_ttc
    kw["scenarios"], kw["scenario_filter"] = scenario_selection(args)
    cfg = StudyConfig(preset=preset_of(args), seed=args.seed, **kw)
    run_study(args.out, cfg, progress=not args.no_progress, resume=args.resume,
              backend=backend_config(args))
    return 0
