"""Command-line options shared by several subcommands (not a subcommand itself).

:func:`add_backend_arguments` adds ``--backend``, ``--ray-address`` and ``--workers`` to the long
commands (``simulate``, ``evaluate``, ``closed-loop``, ...); :func:`backend_config` turns them into
a :class:`merge_env.backends.BackendConfig`. :func:`add_preset_arguments` adds ``--preset`` and
``--preset-file`` to the commands that simulate (``simulate``, ``calibrate``, ``closed-loop``);
:func:`preset_of` turns them into a preset. :func:`check_out_file` and :func:`check_out_dir` check
an output path before any work, :func:`check_bound` a size-like value against its documented
upper bound (:data:`LIMITS`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
from typing import Any

from merge_env.backends import BackendConfig, BackendKind
from merge_env.config import LIMITS as BOUNDS
from merge_env.io import is_uri

__all__ = [
    "LIMITS",
    "add_backend_arguments",
    "add_preset_arguments",
    "backend_config",
    "check_bound",
    "check_finite",
    "check_out_dir",
    "check_out_file",
    "preset_of",
]

LIMITS: dict[str, int] = {
    "--cases": BOUNDS.cases,
    "--shard-size": BOUNDS.shard_size,
    "--workers": BOUNDS.workers,
    "--episodes": BOUNDS.episodes,
    "--trials": BOUNDS.trials,
    "--bootstrap": BOUNDS.bootstrap,
    "--seed": BOUNDS.seed,
    "--batch": BOUNDS.workers,
    "--samples": 10_000_000,
    "--fps": 100,
    "--step": 100_000,
}
"""Upper bound of each size-like flag (inclusive), checked before any work; the memory a run
takes grows with these (docs/cli.md lists them)."""

_NAME_MAX = 255
"""Longest file name (one path component) that the usual filesystems take, in bytes."""


def check_bound(flag: str, value: Any, lo: int = 0, hi: int | None = None) -> int:
    """``value`` as an int in ``[lo, hi]`` (``hi`` default :data:`LIMITS` ``[flag]``).

    Raises:
        ValueError: naming the flag and the bounds (``--cases: must be an integer in [0,
            10000000], got 1000000000000``).
    """
    top = LIMITS[flag] if hi is None else hi
    ok = isinstance(value, int) and not isinstance(value, bool) and lo <= value <= top
    if not ok:
        shown = repr(value) if not isinstance(value, int) or abs(value) < 10**30 else "a huge number"
        raise ValueError(f"{flag}: must be an integer in [{lo}, {top}], got {shown}")
    return value


def _check_path_names(flag: str, path: Path) -> None:
    for part in path.parts:
        if len(os.fsencode(part)) > _NAME_MAX:
            raise ValueError(f"{flag}: a file name in {str(path)[:80]!r}... is longer than "
                             f"{_NAME_MAX} bytes")
    for parent in path.absolute().parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"{flag} {path}: {parent} is a file, not a directory")


def _local_path(flag: str, target: Any) -> Path | None:
    """``target`` as a local path whose names are checked (:func:`_check_path_names`); ``None``
    for no target or a URI (checked when written)."""
    if target is None or is_uri(str(target)):
        return None
    path = Path(target)
    _check_path_names(flag, path)
    return path


def check_out_file(flag: str, target: Any) -> None:
    """Check an output file path before any work: not an existing directory, no too-long name,
    no file where a parent directory must be (URIs are checked when written).

    Raises:
        ValueError: one line naming the flag and the path.
    """
    path = _local_path(flag, target)
    if path is None:
        return
    if str(target).endswith(("/", os.sep)) or path.is_dir():
        raise ValueError(f"{flag} {target}: is a directory; give a file name")


def check_out_dir(flag: str, target: Any) -> None:
    """Check an output directory path before any work: not an existing file, no too-long name,
    no file where a parent directory must be (URIs are checked when written).

    Raises:
        ValueError: one line naming the flag and the path.
    """
    path = _local_path(flag, target)
    if path is None:
        return
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {target}: exists and is not a directory")


def check_finite(flag: str, value: float, lo: float, hi: float) -> float:
    """``value`` as a finite float in ``[lo, hi]``.

    Raises:
        ValueError: naming the flag and the bounds.
    """
    if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{flag}: must be a finite number in [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def add_backend_arguments(p: argparse.ArgumentParser, *, default_workers: int = 1) -> None:
    """Add the back-end switch: where this command's units of work run."""
    g = p.add_argument_group("back end (where the work runs; results do not depend on it)")
    g.add_argument(
        "--backend", choices=[k.value for k in BackendKind], default=BackendKind.LOCAL.value,
        help="local (this machine's process pool, default) or ray (a Ray cluster; needs the "
             "'ray' extra)",
    )  # fmt: skip
    g.add_argument(
        "--ray-address", default=None, metavar="ADDR",
        help="Ray cluster address (default: $RAY_ADDRESS, else a local Ray instance)",
    )  # fmt: skip
    g.add_argument(
        "--workers", type=int, default=default_workers, metavar="N",
        help=f"local worker processes, or CPUs of a local Ray instance (default {default_workers})",
    )  # fmt: skip


_FLAGS = {"kind": "--backend", "workers": "--workers", "address": "--ray-address"}
"""BackendConfig field -> the command-line flag that sets it."""


def backend_config(args: argparse.Namespace) -> BackendConfig:
    """The :class:`~merge_env.backends.BackendConfig` of parsed arguments.

    Raises:
        ValueError: :class:`~merge_env.backends.BackendConfig`'s own check, naming the flag
            (``--workers: must be a positive integer, got 0``).
    """
    check_bound("--workers", args.workers, lo=1)
    try:
        return BackendConfig(kind=BackendKind(args.backend), workers=args.workers,
                             address=args.ray_address)
    except ValueError as exc:
        field, sep, problem = str(exc).partition(": ")
        if not sep or field not in _FLAGS:
            raise
        raise ValueError(f"{_FLAGS[field]}: {problem}") from None


def add_preset_arguments(p: argparse.ArgumentParser, *, file_help: str) -> None:
    """Add ``--preset NAME`` and ``--preset-file PRESET.json`` (the file wins where both are given).

    A name is checked by the code that takes it (:func:`merge_env.sim.drivers.get_preset` names
    the known ones), so ``--help`` does not import the simulator.
    """
    p.add_argument("--preset", default="i80_congested", metavar="NAME",
                   help="simulator preset: i80_congested (default), us101_moderate, free_flow, "
                        "i80_critical (the critical plan-choice scenarios), i80_inattentive "
                        "(i80_critical with targets that do not brake for a cut-in), us101_critical / "
                        "us101_inattentive (the same two made from us101_moderate), or the candidate "
                        "refits i80_congested_aux / us101_moderate_aux / us101_moderate_r10 / "
                        "us101_moderate_r11 / us101_moderate_r13 / us101_moderate_r15 "
                        "(docs/calibration.md)")
    p.add_argument("--preset-file", default=None, metavar="PRESET.json", help=file_help)


def preset_of(args: argparse.Namespace) -> Any:
    """The preset that ``--preset`` / ``--preset-file`` name: the loaded
    :class:`~merge_env.sim.drivers.DriverPreset` of a file (a bad file raises ``ValueError``),
    named after the file (``cal/us101_v2.json`` -> ``us101_v2``: the file's name labels its
    cases, not the name of the preset it was calibrated from), else the name, checked where it
    is used (``generate``, ``calibrate``, ``ClosedLoopConfig``)."""
    if not args.preset_file:
        return args.preset
    # imported here: the simulator (numba) loads only for commands that run, not for --help
    from merge_env.sim.drivers import preset_from_file

    return preset_from_file(args.preset_file)


ROAD_HELP = (
    "road preset of the cases: i80, us101, free_flow (default: the road named in the cases' "
    "metadata; a different one is an error)"
)
"""Help of the ``--road`` flag of the commands that read cases."""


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


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``--scenarios {all,critical}``, ``--critical-gap M`` and ``--critical-ttc S`` (the
    episodes' scene selection, :mod:`eval.scenarios`; read back by :func:`scenario_selection`)."""
    p.add_argument("--scenarios", choices=("all", "critical"), default="all",
                   help="all: every sampled scene; critical: only scenes that start with a "
                        "host-target conflict (--critical-gap, --critical-ttc); simulate mode")
    p.add_argument("--critical-gap", type=float, default=None, metavar="M",
                   help="--scenarios critical: largest initial host-target bumper gap [m] (default 0)")
    p.add_argument("--critical-ttc", type=float, default=None, metavar="S",
                   help="--scenarios critical: largest initial longitudinal TTC [s] (default 1.5)")


def scenario_selection(args: argparse.Namespace) -> tuple[Any, Any]:
    """``(ScenarioSet, ScenarioFilter)`` of :func:`add_scenario_arguments`' flags.

    Raises:
        ValueError: ``--critical-gap`` / ``--critical-ttc`` without ``--scenarios critical``, or
            a value that is not a finite number (one line naming the flag).
    """
    # imported here: eval.scenarios loads the simulator (numba), not needed for --help
    from eval.scenarios import ScenarioFilter, ScenarioSet

    sset = ScenarioSet(args.scenarios)
    if (args.critical_gap is not None or args.critical_ttc is not None) and sset is not ScenarioSet.CRITICAL:
        raise ValueError("--critical-gap / --critical-ttc: only with --scenarios critical")
    for flag, v in (("--critical-gap", args.critical_gap), ("--critical-ttc", args.critical_ttc)):
        if v is not None and not math.isfinite(v):
            raise ValueError(f"{flag}: must be a finite number, got {v!r}")
    flt = ScenarioFilter(**{k: v for k, v in (("max_gap", args.critical_gap), ("max_ttc", args.critical_ttc))
                            if v is not None})
    return sset, flt
