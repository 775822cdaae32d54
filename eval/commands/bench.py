"""``mergebench bench``: the mini benchmark end to end (data -> train -> evaluate -> table)."""

from __future__ import annotations

import argparse

from eval.commands.options import (
    add_backend_arguments,
    backend_config,
    check_bound,
    check_out_dir,
)

HELP = "end to end: data -> train -> evaluate -> table (default: embedded synthetic I-80 data)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``mergebench bench``."""
    p.add_argument("--data", default=None, help="directory of Parquet cases (default: synthetic)")
    p.add_argument("--out", default="bench_out", help="output directory, a path or a URI (file://, s3://, ...; default: bench_out)")
    p.add_argument("--seed", type=int, default=0, help="seed of data, split, models, bootstrap")
    p.add_argument(
        "--predictors",
        nargs="+",
        default=None,
        metavar="NAME",
        help="registered predictors to score (default: uniform cv hmm mdn irl)",
    )
    p.add_argument(
        "--normalisation",
        choices=("global", "per_sample"),
        default="global",
        help="normalisation of the C and D weights (default: the paper's global S)",
    )
    p.add_argument(
        "--road", metavar="NAME", default=None,
        help="road preset of --data: i80, us101, free_flow (default: the road named in the cases' "
        "metadata; a different one is an error)",
    )
    p.add_argument("--samples", type=int, default=None, help="target sample count of default data")
    p.add_argument("--preset-file", default=None, metavar="PRESET.json",
                   help="calibrated preset (mergebench calibrate) for the default data")
    p.add_argument("--sample-stride", type=int, default=None, metavar="K",
                   help="frames between prediction instants of a case (default 10)")
    p.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples (default 1000)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    add_backend_arguments(p)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark (results.json, table.md, report.html, plots); exit code 0."""
    # imported when the command runs: `mergebench --help` loads none of this
    from eval.benchmark import DEFAULT_PREDICTORS, BenchConfig, run_benchmark

    check_bound("--seed", args.seed, hi=2**32 - 1)  # numpy seeds of the data, split and models
    check_bound("--bootstrap", args.bootstrap, lo=1)  # the report's intervals need resamples
    if args.samples is not None:
        check_bound("--samples", args.samples, lo=1)
    if args.sample_stride is not None:
        check_bound("--sample-stride", args.sample_stride, lo=1, hi=10_000)
    check_out_dir("--out", args.out)
    backend = backend_config(args)
    kw = {}
    if args.samples is not None:
        kw["target_samples"] = args.samples
    if args.sample_stride is not None:
        kw["sample_stride"] = args.sample_stride
    if args.preset_file is not None:
        # imported when the command runs: `mergebench --help` loads none of this
        from merge_env.sim.preset_files import load_preset

        load_preset(args.preset_file)  # a bad file fails here, before any work
        kw["preset_file"] = args.preset_file
    cfg = BenchConfig(
        seed=args.seed,
        predictors=tuple(args.predictors) if args.predictors else DEFAULT_PREDICTORS,
        normalisation=args.normalisation,
        n_bootstrap=args.bootstrap,
        **kw,
    )
    run_benchmark(args.out, data=args.data, config=cfg, progress=not args.no_progress, road=args.road,
                  backend=backend)
    return 0
