"""``mergebench extract``: NGSIM trajectory files / CommonRoad scenarios -> Parquet merge cases."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

HELP = "extract merge cases from NGSIM files (txt / csv / combined) or CommonRoad XML scenarios"

LOCATIONS = ("i-80", "us-101")
TOOL = "mergebench extract"
"""``tool`` entry of the _meta/summary.json an extract run writes (marks its output directory)."""


STATS_FILES = ("stats.json", "stats.md", "stats.png")
"""What ``mergebench stats DIR`` writes into a case directory by default (part of it)."""


def check_out_dir(out: Path) -> None:
    """Refuse an ``--out`` that exists and is neither empty nor an earlier extract output: a
    case directory (``tracks/``, ``cases.parquet``, ``_meta/`` with a ``summary.json`` written
    by ``extract``, and the ``stats.json`` / ``.md`` / ``.png`` that ``mergebench stats`` puts
    there by default) or the flat layout of earlier versions (``cases-*.parquet`` shards beside
    such a ``summary.json``), and nothing else.

    Raises:
        FileExistsError: naming the directory and what is in the way.
    """
    # imported when the command runs: `mergebench --help` loads none of this
    from merge_env.data.cases import CASE_TABLE, META_DIR, TRACKS_DIR

    if not out.exists():
        return
    if not out.is_dir():
        raise FileExistsError(f"--out {out}: exists and is not a directory")
    names = sorted(p.name for p in out.iterdir())
    if not names:
        return
    if META_DIR in names or TRACKS_DIR in names:
        summary = out / META_DIR / "summary.json"
        foreign = [n for n in names if n not in (META_DIR, TRACKS_DIR, CASE_TABLE, *STATS_FILES)]
    else:
        summary = out / "summary.json"
        foreign = [n for n in names if n != "summary.json"
                   and not (n.startswith("cases-") and n.endswith(".parquet"))]
    ours = False
    if summary.is_file():
        try:
            prev = json.loads(summary.read_text(encoding="utf-8"))
            # marked by ``tool``; outputs of earlier versions by their per-file summary
            ours = prev.get("tool") == TOOL or {"per_file", "by_outcome"} <= set(prev)
        except (OSError, ValueError, AttributeError, TypeError):
            ours = False
    if foreign or not ours:
        what = f"it holds {', '.join(foreign[:3])}" if foreign else "it is no extract output"
        raise FileExistsError(f"--out {out}: directory not empty and {what}; give a new or empty "
                              "directory (an earlier extract output there is replaced)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``mergebench extract``."""
    parser.add_argument("files", nargs="+", metavar="FILE",
                        help="NGSIM trajectory files (.txt / .csv) or CommonRoad scenarios (.xml)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output case directory (tracks/*.parquet, cases.parquet, "
                             "_meta/summary.json): new, empty, or an earlier extract output "
                             "(replaced as a whole)")
    parser.add_argument("--location", choices=LOCATIONS, default=None,
                        help="NGSIM location: filters the combined CSV and picks the road "
                             "(default: i-80 lanes; required for a combined file holding both)")
    parser.add_argument("--ramp-lanes", default=None, metavar="L[,L]",
                        help="lanes merged from (default: I-80 7; US-101 6,7)")
    parser.add_argument("--no-smoothing", action="store_true",
                        help="keep recorded positions, speeds and accelerations")
    parser.add_argument("--strict", action="store_true",
                        help="fail on a bad vehicle (or a CommonRoad scene without a ramp "
                             "merge) instead of skipping and counting it")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Read and extract every file first, then write one shard per file and the summary.

    Nothing is written if any file fails (the error names the file, line / vehicle and
    problem). The output directory is built beside ``--out`` and then takes its place, so it
    holds exactly one run: an earlier extract output there is replaced as a whole, any other
    non-empty directory is refused (:func:`check_out_dir`). Prints the JSON summary (cases by
    outcome, samples, skipped by reason with example hosts).
    """
    # imported when the command runs: `mergebench --help` loads none of this
    from tqdm import tqdm

    from merge_env.data.cases import META_DIR, TRACKS_DIR, write_case_dir
    from merge_env.data.extract import (
        ExtractConfig,
        drop_duplicate_merges,
        extract_cases,
        merge_summaries,
    )
    from merge_env.io import atomic_dir, atomic_write_json, is_uri, location, replaceable_dir
    from merge_env.road import RoadGeometry

    files = [Path(f) for f in args.files]
    for f in files:
        if f.is_dir():
            raise ValueError(f"{f}: is a directory, not a trajectory file; give the files in it "
                             f"(for example {f / '*.txt'})")
        if not f.is_file():
            raise FileNotFoundError(f"{f}: no such file")
    out = location(args.out).local if is_uri(args.out) else Path(args.out)  # file:// is local
    if out is None:
        raise ValueError(f"--out {args.out}: extract replaces its case directory as a whole by a "
                         "rename, so it must be on the local filesystem (or a shared mount)")
    out = replaceable_dir(out)  # `.`, `dir/..` and a symbolic link resolved before any check
    check_out_dir(out)
    us101 = args.location == "us-101"
    road = RoadGeometry.us101() if us101 else RoadGeometry.i80()
    ramp = None
    if args.ramp_lanes:
        try:
            ramp = tuple(int(v) for v in args.ramp_lanes.split(","))
        except ValueError as exc:
            raise ValueError(f"--ramp-lanes: expected lane numbers like 6,7, got "
                             f"{args.ramp_lanes!r}") from exc
    elif us101:
        ramp = (6, 7)
    cfg = ExtractConfig(ramp_lanes=ramp)
    results: list[tuple[Path, list[Any], dict[str, Any]]] = []
    for f in tqdm(files, desc="extract", unit="file", disable=args.no_progress):
        if f.suffix.lower() == ".xml":
            # imported when the command runs: `mergebench --help` loads none of this
            from merge_env.data.commonroad import extract_commonroad

            cases, summ = extract_commonroad(f, ExtractConfig(ramp_lanes=ramp) if ramp else None,
                                             strict=args.strict)
        else:
            # imported when the command runs: `mergebench --help` loads none of this
            from merge_env.data.ngsim import NO_SMOOTHING, Smoothing, read_ngsim

            data = read_ngsim(f, location=args.location, strict=args.strict,
                              smoothing=NO_SMOOTHING if args.no_smoothing else Smoothing())
            cases, summ = extract_cases(data, road, cfg)
            summ["problems"] = list(data.problems[:50])
        results.append((f, cases, summ))
    # one recorded merge repeated by several scenes / files is kept once (and counted)
    deduped = drop_duplicate_merges([(c, s) for _, c, s in results], cfg.time)
    results = [(f, c, s) for (f, _, _), (c, s) in zip(results, deduped)]
    per_file = []
    total = merge_summaries([s for _, _, s in results])
    total["tool"] = TOOL
    names = [f"cases-{i:03d}-{f.stem}.parquet" for i, (f, _, _) in enumerate(results)]
    with atomic_dir(out) as tmp:
        write_case_dir(tmp, [(name, cases) for name, (_, cases, _) in zip(names, results)])
        for name, (f, _, summ) in zip(names, results):
            per_file.append({"file": str(f), "shard": f"{TRACKS_DIR}/{name}", **{
                k: summ.get(k, {}) for k in ("hosts", "cases", "samples", "by_outcome",
                                             "skipped", "skip_examples", "read_skipped")},
                "problems": summ.get("problems", [])})
        total["per_file"] = per_file
        atomic_write_json(tmp / META_DIR / "summary.json", total, indent=1, sort_keys=True)
    print(json.dumps({k: v for k, v in total.items() if k != "per_file"}, indent=1,
                     sort_keys=True))
    if total["hosts"] == 0 and not any(f.suffix.lower() == ".xml" for f in files):
        ramp_lanes, merge_lane = cfg.lanes_for(road)
        lanes = ",".join(str(v) for v in ramp_lanes)
        site = "US-101" if us101 else "I-80"
        print(f"mergebench extract: warning: no merging vehicle found (none moves from ramp "
              f"lane(s) {lanes} into lane {merge_lane} within the {site} "
              "merge section); for US-101 recordings give --location us-101, for other lane "
              "numbers --ramp-lanes", file=sys.stderr)
    return 0
