"""``mergebench simulate``: synthetic interactive merges as Parquet cases or NGSIM files."""

from __future__ import annotations

import argparse
import json

from eval.commands.options import (
    add_backend_arguments,
    add_preset_arguments,
    backend_config,
    check_bound,
    check_out_dir,
    preset_of,
)
from merge_env.backends import default_workers

HELP = "simulate interactive ramp merges into Parquet case shards (or NGSIM-format files)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``mergebench simulate``."""
    parser.add_argument("--cases", type=int, required=True, metavar="N",
                        help="number of cases to generate (exact; at most 10,000,000)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="run seed (default 0)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output case directory (tracks/*.parquet, cases.parquet, _meta/), "
                             "a path or a URI (file://, s3://, gs://, ...); an interrupted run "
                             "there is verified and continued")
    parser.add_argument("--ngsim-format", action="store_true",
                        help="write NGSIM original-format .txt files instead of Parquet cases")
    parser.add_argument("--noise", action="store_true",
                        help="with --ngsim-format: add NGSIM-like measurement noise")
    add_preset_arguments(parser, file_help="a calibrated preset (mergebench calibrate --out) instead of --preset")
    parser.add_argument("--shard-size", type=int, default=None, metavar="K",
                        help="simulation attempts per shard (default: 250, fewer for small runs; at "
                             "most 10,000)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_backend_arguments(parser, default_workers=default_workers())


def run(args: argparse.Namespace) -> int:
    """Generate, print the JSON summary (also written to DIR/_meta/summary.json); exit code 0."""
    # imported when the command runs: `mergebench --help` loads none of this
    from merge_env.data import synthetic

    check_bound("--cases", args.cases)
    check_bound("--seed", args.seed)
    if args.shard_size is not None:
        check_bound("--shard-size", args.shard_size, lo=1)
    check_out_dir("--out", args.out)
    noise = None
    if args.noise:
        if not args.ngsim_format:
            raise ValueError("--noise applies to --ngsim-format output only")
        # imported when the command runs: `mergebench --help` loads none of this
        from merge_env.data.ngsim import NgsimNoise

        noise = NgsimNoise()
    summary = synthetic.generate(
        args.cases,
        args.seed,
        args.out,
        ngsim_format=args.ngsim_format,
        noise=noise,
        preset=preset_of(args),
        workers=args.workers,
        shard_size=args.shard_size,
        progress=not args.no_progress,
        backend=backend_config(args),
    )
    print(json.dumps(summary, indent=1, sort_keys=True))
    return 0
