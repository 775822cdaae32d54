"""``mergebench render``: a recorded case (or the first of a directory), or an episode of a
``mergebench closed-loop`` run, to an animated GIF."""

from __future__ import annotations

import argparse
from pathlib import Path

from eval.commands.options import LIMITS, check_bound, check_out_file

HELP = "render a case (Parquet file or directory of cases) or a closed-loop episode to an animated GIF"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the arguments of ``mergebench render``."""
    p.add_argument("source", metavar="CASE_OR_DIR",
                   help="Parquet case file, directory of them, or a closed-loop run directory (with --episode)")
    p.add_argument("--out", required=True, metavar="FILE.gif", help="GIF to write")
    p.add_argument("--case-id", default=None, help="which case (default: the first one)")
    p.add_argument("--road", metavar="NAME", default=None,
                   help="road preset to draw: i80, us101, free_flow (default: the case's, from its metadata; "
                        "a different one is an error)")
    p.add_argument("--fps", type=int, default=10, help="frames per second (default 10 = real time)")
    p.add_argument("--step", type=int, default=1, help="keep every STEP-th frame (default 1)")
    p.add_argument("--episode", type=int, default=None, metavar="N",
                   help="closed-loop run: the episode to draw (re-simulated from its logged choices)")
    p.add_argument("--planner", default=None, help="closed-loop run: whose episode (default: the first planner)")
    p.add_argument("--predictor", default=None,
                   help="closed-loop run: whose episode (default: the first predictor)")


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
    if (Path(args.source) / "decisions.jsonl").is_file():
        return _render_closed_loop(args)
    if args.episode is not None or args.planner is not None or args.predictor is not None:
        raise ValueError(f"--episode / --planner / --predictor: {args.source} is not a closed-loop run "
                         "directory (no decisions.jsonl)")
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


def _render_closed_loop(args: argparse.Namespace) -> int:
    """Episode ``--episode`` of a closed-loop run, re-simulated from its logged choices (the
    simulator is deterministic per episode seed; a replay that does not reproduce the logged
    outcome is an error)."""
    # imported when the command runs: `mergebench --help` loads none of this
    from eval.closed_loop_report import replay_episode
    from eval.decision_log import read_log
    from merge_env.envs.render import render_episode_gif

    if args.episode is None:
        raise ValueError(f"--episode: {args.source} is a closed-loop run; say which episode to draw")
    check_bound("--episode", args.episode, lo=0, hi=LIMITS["--episodes"])
    if args.road is not None:
        raise ValueError("--road: a closed-loop episode is drawn on its run's road")
    log = read_log(Path(args.source))
    run = log.runs[0]
    planner = args.planner or next(iter(run["planners"]))
    predictor = args.predictor or run["predictors"][0]
    for flag, name, known in (("--planner", planner, list(run["planners"])),
                              ("--predictor", predictor, list(run["predictors"]))):
        if name not in known:
            raise ValueError(f"{flag}: {name!r} is not in the run ({', '.join(known)})")
    key = (planner, predictor, args.episode)
    episodes = {(e["planner"], e["predictor"], e["episode"]): e for e in log.episodes}
    if key not in episodes:
        done = sorted(e for (pl, pr, e) in episodes if (pl, pr) == key[:2])
        span = f"{done[0]}..{done[-1]}" if done else "none"
        raise ValueError(f"--episode: {args.source} has no finished episode {args.episode} of "
                         f"{planner} / {predictor} (finished: {span})")
    ds = [d for d in log.decisions if (d["planner"], d["predictor"], d["episode"]) == key]
    res = replay_episode(run, ds)
    if res is None:
        raise ValueError(f"{args.source}: episode {args.episode} cannot be re-simulated (a replayed-case "
                         "run or a preset file not at hand); render its case with `mergebench render CASES`")
    logged = episodes[key]
    if (res.collision_with, res.merged) != (logged.get("collision_with"), logged.get("merged")):
        raise ValueError(f"{args.source}: the re-simulated episode {args.episode} does not reproduce "
                         "its logged outcome (the code or preset changed since the run)")
    path = render_episode_gif(res.scenes(), Path(args.out), road=res.road, fps=args.fps, step=args.step)
    outcome = "merged" if res.merged else (f"collision with {res.collision_with}" if res.collision else res.end_reason)
    print(f"{planner} / {predictor} episode {args.episode} ({outcome}, {res.trajectory.shape[0]} frames) -> {path}")
    return 0
