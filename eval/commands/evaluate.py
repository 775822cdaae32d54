"""``mergebench evaluate``: score predictors (names or saved models) on cases.

Each ``--predictor`` is a saved model file (scored as is) or a registered name (trained first).
By default the data are split by case (``--test-fraction``); names are trained on the training
part and every predictor is scored on the test part. With ``--train-data`` names are trained on
those cases instead and every predictor is scored on all of ``--data``; with ``--no-split``
(model files only) all of ``--data`` is scored.

The JSON written to ``--out`` has, per predictor, ``B G C D Bc n_samples normalisation`` and
bootstrap confidence intervals over cases (``ci``), plus the data summary; ``--per-sample``
adds the per-sample metric contributions, probabilities, ground truths and case ids for plots.
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path
from typing import Any

from eval.commands.options import (
    ROAD_HELP,
    add_backend_arguments,
    backend_config,
    check_bound,
    check_finite,
    check_out_file,
    parse_params,
)
from eval.training import is_model_file, load_samples, make_predictor

HELP = "score predictors (names or saved models) with B, G, C, D, B_c and bootstrap CIs"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the arguments of ``mergebench evaluate``."""
    p.add_argument(
        "--predictor", required=True, nargs="+", metavar="NAME_OR_MODEL",
        help="registered predictor names and/or saved model files",
    )  # fmt: skip
    p.add_argument("--data", required=True, metavar="DIR", help="directory (or file) of Parquet cases")
    p.add_argument("--out", required=True, metavar="RESULTS", help="results JSON to write (a path or a URI: file://, s3://, gs://, ...)")
    p.add_argument("--train-data", default=None, metavar="DIR", help="cases to train names on")
    p.add_argument(
        "--test-fraction", type=float, default=0.0907,
        help="fraction of cases held out for scoring when no --train-data (default 0.0907)",
    )  # fmt: skip
    p.add_argument("--no-split", action="store_true", help="score on all of --data (model files only)")
    p.add_argument(
        "--param", action="append", metavar="KEY=VALUE",
        help="hyperparameter for predictors trained by name (JSON value), repeatable",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the split, models and bootstrap (0 to 2**32 - 1)")
    p.add_argument(
        "--normalisation", choices=("global", "per_sample"), default="global",
        help="normalisation of the C and D weights (default: the paper's global S)",
    )  # fmt: skip
    p.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples (default 1000; 0 to 100,000)")
    p.add_argument("--ci-level", type=float, default=0.95, help="confidence level (default 0.95)")
    p.add_argument("--road", metavar="NAME", default=None, help=ROAD_HELP)
    p.add_argument("--per-sample", action="store_true", help="include per-sample values")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    add_backend_arguments(p)


def score_predictor(
    spec: str, *, models: dict[str, Any], train: Any, test: Any, params: dict[str, Any], seed: int,
    normalisation: str, n_boot: int, level: float, per_sample: bool,
) -> tuple[str, dict[str, Any], Any]:
    """One unit of ``evaluate``: take the loaded model file ``models[spec]``, or train the
    registered name ``spec``; predict ``test`` and score it. Returns ``(label, scores, probs)``.

    Runs torch on one thread (:func:`merge_env.backends.fixed_torch_threads`), so the result does
    not depend on the process or back end it runs in.
    """
    # imported when the command runs: `mergebench --help` loads none of this
    from eval.scoring import fit_and_score

    if spec in models:
        model, label, origin, fit_on = models[spec], Path(spec).stem, "model file", None
    else:
        model, label, origin, fit_on = make_predictor(spec, params, seed), spec, f"trained on {len(train)} samples", train
    res, probs, _ = fit_and_score(model, train=fit_on, test=test, normalisation=normalisation, n_boot=n_boot,
                                  level=level, seed=seed, per_sample=per_sample)
    res["predictor"] = spec
    res["kind"] = getattr(model, "kind", type(model).__name__)
    res["origin"] = origin
    return label, res, probs


def run(args: argparse.Namespace) -> int:
    """Run ``mergebench evaluate``; returns the exit code."""
    # imported when the command runs: `mergebench --help` loads none of this
    import numpy as np

    from merge_env.backends import map_tasks
    from merge_env.io import atomic_write_json
    from merge_env.samples import split_by_case
    from predictors.registry import load_model

    progress = not args.no_progress
    specs = list(args.predictor)
    # flags first: a bad one fails before any work, not after the run
    check_bound("--bootstrap", args.bootstrap)
    check_bound("--seed", args.seed, hi=2**32 - 1)  # the split's and bootstrap's numpy seeds
    check_finite("--ci-level", args.ci_level, 0.0, 1.0)
    if not 0.0 < args.ci_level < 1.0:
        raise ValueError(f"--ci-level: must be in (0, 1), got {args.ci_level!r}")
    check_finite("--test-fraction", args.test_fraction, 0.0, 1.0)
    check_out_file("--out", args.out)
    backend_config(args)
    # names, hyperparameters and model files are checked before the (slow) labelling
    params = parse_params(args.param)
    models = {s: load_model(s) for s in specs if is_model_file(s)}
    names = [s for s in specs if s not in models]
    for name in names:
        make_predictor(name, params, args.seed)
    if args.no_split and names and args.train_data is None:
        raise ValueError(
            f"--no-split scores all of --data, so {names} cannot be trained on it; pass model "
            "files or --train-data"
        )
    data = load_samples(args.data, args.road, progress)
    if args.train_data is not None:
        train, test = (load_samples(args.train_data, args.road, progress) if names else None), data
        split = "train-data"
    elif args.no_split:
        train, test, split = None, data, "none"
    else:
        tr, te = split_by_case(data.case_id, args.test_fraction, args.seed)
        train, test, split = data.subset(tr), data.subset(te), f"by case, test fraction {args.test_fraction}"

    results: dict[str, Any] = {}
    per_sample: dict[str, Any] = {}
    unit = functools.partial(
        score_predictor, models=models, train=train, test=test, params=params, seed=args.seed,
        normalisation=args.normalisation, n_boot=args.bootstrap, level=args.ci_level,
        per_sample=args.per_sample,
    )  # fmt: skip
    # one unit of work per predictor; results are kept in the order the user named them
    scored = map_tasks(unit, specs, backend_config(args), desc="evaluate", progress=progress,
                       unit="predictor")
    for spec, (label, res, probs) in zip(specs, scored):
        if label in results:
            label = spec
        results[label] = res
        if args.per_sample:
            per_sample[label] = np.round(probs, 8).tolist()

    out: dict[str, Any] = {
        "data": {
            "source": str(args.data),
            "split": split,
            "n_test": len(test),
            "n_test_cases": int(np.unique(test.case_id).size),
            "n_train": None if train is None else len(train),
            "patterns": list(test.pattern_names),
        },
        "seed": args.seed,
        "n_bootstrap": args.bootstrap,
        "predictors": results,
    }
    if args.per_sample:
        out["per_sample"] = {
            "case_id": test.case_id.tolist(),
            "frame": test.frame.tolist(),
            "gt": test.gt.tolist(),
            "probs": per_sample,
        }
    atomic_write_json(args.out, out)
    print(f"{'predictor':<20} {'B':>7} {'G':>7} {'C':>7} {'D':>7} {'Bc':>7}  N={len(test)}")
    for label, r in results.items():
        print(f"{label:<20} {r['B']:7.4f} {r['G']:7.4f} {r['C']:7.4f} {r['D']:7.4f} {r['Bc']:7.4f}")
    print(f"normalisation: {args.normalisation}; results -> {args.out}")
    return 0
