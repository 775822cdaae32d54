"""``mergebench train``: train a registered predictor on a directory of Parquet cases."""

from __future__ import annotations

import argparse
import time

from eval.commands.options import ROAD_HELP, check_bound, check_out_file, parse_params
from eval.training import load_samples, make_predictor

HELP = "train a predictor (hmm, mdn, irl, cv, uniform or a plug-in) on cases and save the model"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the arguments of ``mergebench train``."""
    p.add_argument("--predictor", required=True, metavar="NAME", help="registered predictor name")
    p.add_argument("--data", required=True, metavar="DIR", help="directory (or file) of Parquet cases")
    p.add_argument("--out", required=True, metavar="MODEL",
                   help="model file to write (an .npz archive, written to exactly this path)")
    p.add_argument(
        "--param", action="append", metavar="KEY=VALUE",
        help="hyperparameter (JSON value), repeatable, e.g. --param n_epochs=10",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="random_state of the predictor (default 0)")
    p.add_argument("--road", metavar="NAME", default=None, help=ROAD_HELP)
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")


def run(args: argparse.Namespace) -> int:
    """Run ``mergebench train``; returns the exit code."""
    # imported when the command runs: `mergebench --help` loads none of this
    from tqdm.auto import tqdm

    progress = not args.no_progress
    check_bound("--seed", args.seed, hi=2**32 - 1)  # the predictors' numpy / torch seeds
    check_out_file("--out", args.out)
    # the name and hyperparameters are checked before the (slow) labelling
    model = make_predictor(args.predictor, parse_params(args.param), args.seed)
    with tqdm(total=3, desc="train", disable=not progress) as bar:
        bar.set_postfix_str("samples")
        samples = load_samples(args.data, args.road, progress)
        bar.update()
        bar.set_postfix_str(f"fit {args.predictor}")
        t0 = time.perf_counter()
        model.fit(samples)
        fit_s = time.perf_counter() - t0
        bar.update()
        bar.set_postfix_str("save")
        path = model.save(args.out)
        bar.update()
    print(
        f"trained {args.predictor} on {len(samples)} samples "
        f"({len(set(samples.case_id.tolist()))} cases) in {fit_s:.1f} s -> {path}"
    )
    return 0
