"""``mergebench calibrate``: fit a preset's behaviour parameters to merge-statistics targets."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
from pathlib import Path

from eval.commands.options import (
    LIMITS,
    add_backend_arguments,
    add_preset_arguments,
    backend_config,
    check_bound,
    check_out_file,
    preset_of,
)

HELP = "fit a simulator preset to merge-statistics targets (optuna TPE, resumable SQLite study)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``mergebench calibrate``."""
    add_preset_arguments(parser, file_help="start from a preset file (e.g. an earlier calibration) instead of --preset")
    parser.add_argument("--targets", default=None, metavar="TARGETS.json",
                        help="target quantiles: a reference JSON, a stats.json or a shipped name "
                             "(ngsim_i80, ngsim_us101)")
    parser.add_argument("--data", default=None, metavar="REAL_CASES_DIR",
                        help="real cases whose stats are targets too (override --targets per key)")
    parser.add_argument("--trials", type=int, required=True, metavar="N",
                        help="trials in the study (a resumed study runs only the missing ones)")
    parser.add_argument("--out", required=True, metavar="PRESET.json",
                        help="calibrated preset file, a path or a URI (file://, s3://, ...; a "
                             "URI not on this machine needs --storage)")
    parser.add_argument("--storage", default=None, metavar="URL",
                        help="optuna storage (default sqlite:///PRESET.db beside --out)")
    parser.add_argument("--new-study", action="store_true",
                        help="replace the stored study, even one run with other targets, preset, "
                             "cases or seed (without it such a study is an error)")
    parser.add_argument("--params", default=None, metavar="PATH[,PATH...]",
                        help="fit only these parameters (comma-separated paths, e.g. "
                             "host.sync_distance,host.aux_speed_gain; the default space or the "
                             "optional round-10 terms such as host.aux_gain_spread); default: "
                             "the default space")
    parser.add_argument("--cases", type=int, default=300, metavar="K",
                        help="scenarios simulated per trial (default 300)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampler and scenarios")
    parser.add_argument("--loss", choices=("relative", "tolerance"), default="relative",
                        help="how the loss scales each quantile's error: relative to its size "
                             "(default) or by issue 24's realism tolerance (1 m/s for speeds, 25 %% "
                             "for gaps and distances, ...; docs/calibration.md)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--batch", type=int, default=None, metavar="K",
                        help="trials simulated in parallel, told back in trial order (default: "
                             "--workers; the study depends on K, not on the back end)")
    add_backend_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Calibrate, write PRESET.json and PRESET.md (targets before / after), print the report."""
    # imported when the command runs: `mergebench --help` loads none of this
    from merge_env.calibration.fit import (
        DEFAULT_SPACE,
        NAMED_SPACE,
        LossScale,
        calibrate,
        finite_targets,
        report_table,
    )
    from merge_env.data import stats as st
    from merge_env.io import atomic_write_text, location, make_dir
    from merge_env.sim.drivers import get_preset
    from merge_env.sim.preset_files import save_preset

    if args.targets is None and args.data is None:
        raise ValueError("calibrate: needs --targets and/or --data")
    check_bound("--trials", args.trials, lo=1)
    check_bound("--cases", args.cases, lo=10, hi=LIMITS["--shard-size"])  # one batch in memory
    check_bound("--seed", args.seed, hi=2**32 - 1)  # optuna's sampler seed
    if args.batch is not None:
        check_bound("--batch", args.batch, lo=1)
    check_out_file("--out", args.out)
    backend_config(args)
    space = DEFAULT_SPACE
    if args.params is not None:
        known = NAMED_SPACE
        names = [name.strip() for name in args.params.split(",")]
        bad = next((name for name in names if name not in known), None)
        if bad is not None or len(set(names)) != len(names):
            what = f"unknown parameter {bad!r}" if bad is not None else "a parameter named twice"
            raise ValueError(f"--params: {what}; known: {', '.join(known)}")
        space = tuple(known[name] for name in names)
    targets = st.load_reference(args.targets) if args.targets else {"source": "", "quantities": {}}
    if args.data:
        # imported when the command runs: `mergebench --help` loads none of this
        from merge_env.data.cases import read_cases

        real = st.summary(st.merge_samples(read_cases(args.data)))
        targets = {**targets, "source": f"{targets['source']} + stats of {args.data}".strip(" +"),
                   "quantities": {**targets["quantities"],
                                  **{k: v for k, v in real.items() if v["n"] > 0}}}
    targets, dropped = finite_targets(targets)
    if dropped:
        print(f"mergebench calibrate: targets without finite values left out: "
              f"{', '.join(dropped)}", file=sys.stderr)
    if not targets["quantities"]:
        raise ValueError("calibrate: no target quantity has a finite value (--targets / --data)")
    base = get_preset(preset_of(args))  # a bad name or file fails before anything is written
    out = location(args.out)  # a path or a URI; optuna's SQLite study needs a local file
    given = out.plain()
    db = (given if isinstance(given, Path) else out.local)
    if args.storage is None and db is None:
        raise ValueError(f"--out {args.out}: not on the local filesystem, so the study cannot be "
                         "beside it; give --storage (e.g. sqlite:///study.db or a database URL)")
    storage = args.storage or f"sqlite:///{db.with_suffix('.db')}"  # type: ignore[union-attr]
    make_dir(out.parent)
    backend = backend_config(args)
    batch = args.batch if args.batch is not None else backend.workers
    # SQLAlchemy logs (with a traceback) a connection it could not reset when Ctrl-C lands
    # inside a database call; the CLI reports the interruption in one line
    logging.getLogger("sqlalchemy").setLevel(logging.CRITICAL)
    new_db = db is not None and args.storage is None and not db.with_suffix(".db").exists()
    try:
        res = calibrate(base, targets, args.trials, storage=storage, space=space, n_cases=args.cases,
                        seed=args.seed, progress=not args.no_progress, backend=backend,
                        batch=batch, new_study=args.new_study, loss_scale=LossScale(args.loss))
    except BaseException:
        # a study that could not even be created (full disk, read-only) leaves no empty database
        if new_db and db.with_suffix(".db").is_file() and db.with_suffix(".db").stat().st_size == 0:  # type: ignore[union-attr]
            db.with_suffix(".db").unlink()  # type: ignore[union-attr]
        raise
    table = report_table(targets, res.before, res.after)
    provenance = {
        "targets": targets.get("source", ""), "base_preset": args.preset_file or args.preset, "trials": res.n_trials,
        "cases_per_trial": args.cases, "seed": args.seed, "study": res.study_name,
        "params": res.params, "loss": args.loss, "loss_before": res.loss_before,
        "loss_after": res.loss_after,
        "seconds_this_run": round(res.seconds, 1),
    }
    # the file's name is the calibrated preset's name (what its cases are labelled with)
    save_preset(dataclasses.replace(res.preset, name=Path(out.name).stem), args.out,
                calibration=provenance)
    report = (
        f"# calibration of {args.preset_file or args.preset}\n\nTargets: {targets.get('source', '')}\n\n"
        f"{res.n_trials} trials ({args.cases} scenarios each, seed {args.seed}, {args.loss} loss), study "
        f"`{res.study_name}` in `{storage}`; loss {res.loss_before:.4f} -> {res.loss_after:.4f}; "
        f"this run {res.seconds:.0f} s.\n\nParameters: "
        + ", ".join(f"`{k}` = {v:.4g}" for k, v in res.params.items()) + "\n\n" + table
    )
    atomic_write_text(out.parent / f"{os.path.splitext(out.name)[0]}.md", report)
    print(report)
    return 0
