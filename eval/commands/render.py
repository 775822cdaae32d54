"""``mergebench render``: a recorded case (or the first of a directory) to an animated GIF."""

from __future__ import annotations

import argparse
from pathlib import Path

from eval.commands.options import check_bound, check_out_file

HELP = "render a case (Parquet file or directory of cases) to an animated GIF"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the arguments of ``mergebench render``."""
    p.add_argument("source", metavar="CASE_OR_DIR", help="Parquet case file or directory of them")
    p.add_argument("--out", required=True, metavar="FILE.gif", help="GIF to write")
    p.add_argument("--case-id", default=None, help="which case (default: the first one)")
    p.add_argument("--road", metavar="NAME", default=None,
                   help="road preset to draw: i80, us101, free_flow (default: the case's, from its metadata; "
                        "a different one is an error)")
    p.add_argument("--fps", type=int, default=10, help="frames per second (default 10 = real time)")
    p.add_argument("--step", type=int, default=1, help="keep every STEP-th frame (default 1)")


def run(args: argparse.Namespace) -> int:
    """Run ``mergebench render``; returns the exit code."""
    # imported when the command runs: `mergebench --help` loads none of this
    from merge_env.data.cases import read_cases
    from merge_env.envs.render import render_episode_gif
    from merge_env.tracks import road_of_cases

    if not str(args.out).lower().endswith(".gif"):
        raise ValueError(f"--out: expected a .gif path, got {args.out!r}")
    check_bound("--fps", args.fps, lo=1)
    check_bound("--step", args.step, lo=1)
    check_out_file("--out", args.out)
    cases = read_cases(args.source)
    if not cases:
        raise ValueError(f"{args.source}: holds no case")
    if args.case_id is None:
        case = cases[0]
    else:
        by_id = {c.case_id: c for c in cases}
        if args.case_id not in by_id:
            some = ", ".join(list(by_id)[:5])
            raise ValueError(f"{args.source}: no case {args.case_id!r} (have e.g. {some})")
        case = by_id[args.case_id]
    road = road_of_cases([case], args.road, source=f"{args.source} case {case.case_id}")
    path = render_episode_gif(case, Path(args.out), road=road, fps=args.fps, step=args.step)
    print(f"{case.case_id} ({case.outcome.value}, {case.n_frames} frames) -> {path}")
    return 0
