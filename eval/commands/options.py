"""Command-line options shared by several subcommands (not a subcommand itself).

:func:`add_backend_arguments` adds ``--backend``, ``--ray-address`` and ``--workers`` to the long
commands (``simulate``, ``evaluate``, ``closed-loop``, ...); :func:`backend_config` turns them into
a :class:`merge_env.backends.BackendConfig`. :func:`add_preset_arguments` adds ``--preset`` and
``--preset-file`` to the commands that simulate (``simulate``, ``calibrate``, ``closed-loop``);
:func:`preset_of` turns them into a preset.
"""

from __future__ import annotations

import argparse
from typing import Any

from merge_env.backends import BackendConfig, BackendKind

__all__ = ["add_backend_arguments", "add_preset_arguments", "backend_config", "preset_of"]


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
                   help="simulator preset: i80_congested (default), us101_moderate or free_flow")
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
