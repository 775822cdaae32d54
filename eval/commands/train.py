"""``mergebench train``: train a registered predictor on a directory of Parquet cases."""

from __future__ import annotations

import argparse
import json
from typing import Any

HELP = "train a predictor (hmm, mdn, irl, cv, uniform or a plug-in) on cases and save the model"

ROAD_HELP = (
    "road preset of the cases: i80, us101, free_flow (default: the road named in the cases' "
    "metadata; a different one is an error)"
)


def parse_params(items: list[str] | None) -> dict[str, Any]:
    """``KEY=VALUE`` strings -> hyperparameters (values parsed as JSON, else kept as strings)."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--param expects KEY=VALUE, got {item!r}")
        try:
            val: Any = json.loads(raw)
        except json.JSONDecodeError:
            val = raw
        out[key.strip()] = tuple(val) if isinstance(val, list) else val
    return out


def make_predictor(name: str, params: dict[str, Any], seed: int | None) -> Any:
    """A registered predictor with ``params``; ``random_state=seed`` where it takes one."""
    import inspect

    from predictors.registry import get_factory, make

    kw = dict(params)
    if seed is not None and "random_state" not in kw:
        try:
            if "random_state" in inspect.signature(get_factory(name)).parameters:
                kw["random_state"] = seed
        except (TypeError, ValueError):
            pass
    return make(name, **kw)


def load_samples(data: str, road_name: str | None, progress: bool) -> Any:
    """Read Parquet cases from ``data`` and label them into a SampleBatch on the cases' road
    (:func:`merge_env.tracks.road_of_cases`; ``road_name`` only for cases that name no preset)."""
    from merge_env.data.cases import read_cases
    from merge_env.prediction.labelling import build_samples
    from merge_env.tracks import road_of_cases

    cases = read_cases(data)
    if not cases:
        raise ValueError(f"no cases found in {data!r}")
    road = road_of_cases(cases, road_name, source=data)
    samples = build_samples(cases, road, progress=progress)
    if len(samples) == 0:
        raise ValueError(f"the {len(cases)} cases in {data!r} give no prediction samples")
    return samples


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--predictor", required=True, metavar="NAME", help="registered predictor name")
    p.add_argument("--data", required=True, metavar="DIR", help="directory (or file) of Parquet cases")
    p.add_argument("--out", required=True, metavar="MODEL", help="model file to write (.npz)")
    p.add_argument(
        "--param", action="append", metavar="KEY=VALUE",
        help="hyperparameter (JSON value), repeatable, e.g. --param n_epochs=10",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="random_state of the predictor (default 0)")
    p.add_argument("--road", metavar="NAME", default=None, help=ROAD_HELP)
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")


def run(args: argparse.Namespace) -> int:
    import time

    from tqdm.auto import tqdm

    progress = not args.no_progress
    with tqdm(total=3, desc="train", disable=not progress) as bar:
        bar.set_postfix_str("samples")
        samples = load_samples(args.data, args.road, progress)
        bar.update()
        bar.set_postfix_str(f"fit {args.predictor}")
        model = make_predictor(args.predictor, parse_params(args.param), args.seed)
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
