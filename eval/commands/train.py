"""``mergebench train``: train a registered predictor on a directory of Parquet cases."""

from __future__ import annotations

import argparse
import inspect
import json
import os
import time
from pathlib import Path
from typing import Any

from eval.commands.options import check_bound, check_out_file

HELP = "train a predictor (hmm, mdn, irl, cv, uniform or a plug-in) on cases and save the model"

ROAD_HELP = (
    "road preset of the cases: i80, us101, free_flow (default: the road named in the cases' "
    "metadata; a different one is an error)"
)

RAW_DATA_SUFFIXES = (".txt", ".csv", ".xml")
"""Suffixes of raw trajectory data (NGSIM text/CSV, CommonRoad XML) that ``extract`` converts."""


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


def is_model_file(spec: str, extra_names: tuple[str, ...] = ()) -> bool:
    """Whether a ``--predictor`` value is a saved model file (True) or a predictor name (False).

    Args:
        spec: the value as typed.
        extra_names: names accepted besides the registered ones (e.g. ``oracle``).

    Raises:
        FileNotFoundError: it looks like a path (a directory part or ``.npz``) that does not exist.
        ValueError: neither a file nor a registered name (the message lists the names).
    """
    # imported when the command runs: `mergebench --help` loads none of this
    from predictors.family import is_member_spec
    from predictors.registry import available, get_factory

    if os.path.isfile(spec):
        return True
    if spec in extra_names or spec in available():
        return False
    if is_member_spec(spec) and not spec.endswith(".npz"):
        get_factory(spec)  # a family member (BASE+TRANSFORM): its base and transforms are checked
        return False
    if os.path.isdir(spec):
        raise ValueError(f"--predictor {spec!r} is a directory, not a model file")
    if os.sep in spec or spec.endswith(".npz"):
        raise FileNotFoundError(f"model file {spec!r} does not exist")
    names = ", ".join([*available(), *extra_names])
    raise ValueError(f"unknown predictor {spec!r}: not a model file, and not a predictor name ({names})")


def check_params(name: str, params: dict[str, Any]) -> None:
    """Check that predictor ``name`` takes every hyperparameter in ``params``.

    Raises:
        ValueError: unknown predictor, or a parameter it does not take (naming the valid ones).
    """
    # imported when the command runs: `mergebench --help` loads none of this
    from predictors.registry import get_factory

    factory = get_factory(name)
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):  # a factory without a signature: it checks its own
        return
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values()):
        return
    valid = [p.name for p in sig.parameters.values() if p.kind in kinds]
    for key in params:
        if key not in valid:
            raise ValueError(
                f"--param {key}: predictor {name!r} has no hyperparameter {key!r}; valid: {', '.join(valid)}"
            )


def make_predictor(name: str, params: dict[str, Any], seed: int | None) -> Any:
    """A registered predictor with ``params``; ``random_state=seed`` where it takes one.

    Raises:
        ValueError: unknown name or hyperparameter (see :func:`check_params`).
    """
    # imported when the command runs: `mergebench --help` loads none of this
    from predictors.registry import get_factory, make

    check_params(name, params)
    kw = dict(params)
    if seed is not None and "random_state" not in kw:
        try:
            if "random_state" in inspect.signature(get_factory(name)).parameters:
                kw["random_state"] = seed
        except (TypeError, ValueError):
            pass
    try:
        model = make(name, **kw)
    except TypeError as exc:
        raise ValueError(f"predictor {name!r}: {exc}") from exc
    validate = getattr(model, "validate_params", None)  # plug-ins need not have it
    if callable(validate):
        try:
            validate()  # bounds of size-like hyperparameters: before any data is loaded
        except ValueError as exc:
            raise ValueError(f"--param: {exc}") from None
    return model


def no_cases_error(data: str) -> ValueError:
    """The error for a ``--data`` without cases, hinting at ``extract`` where it holds raw data."""
    p = Path(data)
    raw = sorted(f.suffix for f in p.iterdir() if f.suffix.lower() in RAW_DATA_SUFFIXES) if p.is_dir() else []
    if p.is_file() and p.suffix.lower() in RAW_DATA_SUFFIXES:
        raw = [p.suffix]
    if raw:
        kinds = ", ".join(sorted(set(raw)))
        files = f"{str(p).rstrip(os.sep)}{os.sep}*{max(set(raw), key=raw.count)}" if p.is_dir() else data
        return ValueError(
            f"no cases found in {data!r}: it holds {len(raw)} raw data file(s) ({kinds}), not "
            f"Parquet cases; convert them first with `mergebench extract {files} --out CASES_DIR`"
        )
    return ValueError(f"no cases found in {data!r} (expected Parquet case shards, e.g. from "
                      "`mergebench simulate` or `mergebench extract`)")


def load_samples(data: str, road_name: str | None, progress: bool) -> Any:
    """Read Parquet cases from ``data`` and label them into a SampleBatch, each case on its road
    (:func:`merge_env.tracks.roads_of_cases`; ``road_name`` only for cases that name no preset
    and carry no geometry)."""
    # imported when the command runs: `mergebench --help` loads none of this
    from merge_env.data.cases import read_cases
    from merge_env.prediction.labelling import build_samples
    from merge_env.tracks import roads_of_cases

    cases = read_cases(data)
    if not cases:
        raise no_cases_error(data)
    roads = roads_of_cases(cases, road_name, source=data)  # CommonRoad scenes keep their own
    samples = build_samples(cases, roads, progress=progress)
    if len(samples) == 0:
        raise ValueError(f"the {len(cases)} cases in {data!r} give no prediction samples")
    return samples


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
