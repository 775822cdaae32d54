"""``mergebench stats``: merge statistics of a case set, against a reference if given."""

from __future__ import annotations

import argparse
import json
import os

from eval.commands.options import check_out_file

HELP = "merge statistics of a case set (accepted gaps, speeds, positions, states) vs a reference"

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``mergebench stats``."""
    parser.add_argument("data", metavar="DIR",
                        help="directory (or file) of Parquet cases, a path or a URI (file://, "
                             "s3://, ...)")
    parser.add_argument("--out", default=None, metavar="STATS.json",
                        help="output JSON (default DIR/stats.json); the table (.md) and the plot "
                             "(.png) are written beside it")
    parser.add_argument("--reference", default=None, metavar="REF.json",
                        help="reference: a JSON file (a reference or another stats.json) or a "
                             "shipped name (ngsim_i80, ngsim_us101)")
    parser.add_argument("--road", default=None, choices=("i80", "us101", "free_flow"),
                        help="road geometry of every case, only for cases that name no preset "
                             "and carry no geometry (default: each case's own road; a "
                             "disagreeing one is an error)")
    parser.add_argument("--no-plots", action="store_true", help="do not draw the ECDF plot")


def run(args: argparse.Namespace) -> int:
    """Compute, write stats.json / .md / .png, print the table; exit code 0."""
    # imported when the command runs: `mergebench --help` loads none of this
    import numpy as np

    from merge_env.data import stats as st
    from merge_env.data.cases import read_cases
    from merge_env.io import atomic_path, atomic_write_text, location
    from merge_env.tracks import road_of_cases

    check_out_file("--out", args.out)
    cases = read_cases(args.data)
    if not cases:
        raise ValueError(f"{args.data}: no cases")
    # an explicit --road must agree with the cases' own road (road_of_cases checks it)
    road = road_of_cases(cases, args.road, source=str(args.data)) if args.road else None
    ref = st.load_reference(args.reference) if args.reference else None
    out = location(args.out) if args.out else location(args.data) / "stats.json"
    stem = os.path.splitext(out.name)[0]
    md, png = out.parent / f"{stem}.md", out.parent / f"{stem}.png"
    doc = st.stats_document(cases, str(args.data), ref, road)
    table = st.comparison_table(doc["quantities"], doc.get("comparison"), ref)
    atomic_write_text(out, json.dumps(doc, indent=1, allow_nan=False) + "\n")
    atomic_write_text(md, f"# merge statistics of {args.data}\n\n{table}")
    if not args.no_plots:
        # imported when the command runs: `mergebench --help` loads none of this
        from eval.plots import plot_merge_stats

        with atomic_path(png, suffix=".png") as tmp:
            plot_merge_stats({k: np.asarray(v) for k, v in doc["samples"].items()}, st.STAT_KEYS,
                             reference=ref, label=f"{len(cases)} cases", path=tmp)
    print(table)
    print(f"wrote {out}, {md}" + ("" if args.no_plots else f", {png}"))
    return 0
