"""What training a predictor takes, shared by the commands (``train``, ``evaluate``,
``closed-loop``): a ``--predictor`` value resolved to a model file or a name
(:func:`is_model_file`), a predictor made with its hyperparameters and seed
(:func:`make_predictor`), and cases read into prediction samples (:func:`load_samples`)."""

from __future__ import annotations

import inspect
import os
from pathlib import Path
from typing import Any

RAW_DATA_SUFFIXES = (".txt", ".csv", ".xml")
"""Suffixes of raw trajectory data (NGSIM text/CSV, CommonRoad XML) that ``extract`` converts."""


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
    from predictors.registry import make_seeded

    check_params(name, params)
    try:
        model = make_seeded(name, seed, **params)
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
