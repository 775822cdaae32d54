"""``mergebench extract``: NGSIM trajectory files / CommonRoad scenarios -> Parquet merge cases."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

HELP = "extract merge cases from NGSIM files (txt / csv / combined) or CommonRoad XML scenarios"

LOCATIONS = ("i-80", "us-101")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``mergebench extract``."""
    parser.add_argument("files", nargs="+", metavar="FILE",
                        help="NGSIM trajectory files (.txt / .csv) or CommonRoad scenarios (.xml)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output directory for the case shards and summary.json")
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
    problem). Prints the JSON summary (cases by outcome, samples, skipped by reason).
    """
    from tqdm import tqdm

    from merge_env.data.cases import write_cases
    from merge_env.data.extract import ExtractConfig, extract_cases, merge_summaries
    from merge_env.io import atomic_write_json
    from merge_env.road import RoadGeometry

    files = [Path(f) for f in args.files]
    for f in files:
        if not f.is_file():
            raise FileNotFoundError(f"{f}: no such file")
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
            from merge_env.data.commonroad import extract_commonroad

            cases, summ = extract_commonroad(f, ExtractConfig(ramp_lanes=ramp) if ramp else None,
                                             strict=args.strict)
        else:
            from merge_env.data.ngsim import NO_SMOOTHING, Smoothing, read_ngsim

            data = read_ngsim(f, location=args.location, strict=args.strict,
                              smoothing=NO_SMOOTHING if args.no_smoothing else Smoothing())
            cases, summ = extract_cases(data, road, cfg)
            summ["problems"] = list(data.problems[:50])
        results.append((f, cases, summ))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    per_file = []
    for i, (f, cases, summ) in enumerate(results):
        name = f"cases-{i:03d}-{f.stem}.parquet"
        write_cases(cases, out / name)
        per_file.append({"file": str(f), "shard": name, **{k: summ[k] for k in (
            "hosts", "cases", "samples", "by_outcome", "skipped", "read_skipped")},
            "problems": summ.get("problems", [])})
    total = merge_summaries([s for _, _, s in results])
    total["per_file"] = per_file
    atomic_write_json(out / "summary.json", total, indent=1, sort_keys=True)
    print(json.dumps({k: v for k, v in total.items() if k != "per_file"}, indent=1,
                     sort_keys=True))
    return 0
