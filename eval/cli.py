"""The ``mergebench`` command-line entry point (docs/DESIGN.md section 8)."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

__all__ = ["COMMANDS", "build_parser", "main"]

COMMANDS: tuple[str, ...] = (
    "simulate",
    "extract",
    "train",
    "evaluate",
    "bench",
    "closed-loop",
    "render",
)
"""Subcommands, in the order ``--help`` lists them; each lives in ``eval.commands.<name>``."""


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("mergebench")
    except Exception:  # not installed (running from a source tree)
        from merge_env import __version__

        return __version__


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog="mergebench",
        description="Fatality-aware benchmark of probabilistic reaction prediction in ramp merges.",
    )
    parser.add_argument("--version", action="version", version=f"mergebench {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        modname = "eval.commands." + name.replace("-", "_")
        try:
            module = importlib.import_module(modname)
        except ModuleNotFoundError as exc:  # a subcommand not built yet
            if exc.name == modname:
                continue
            raise
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 0
    from merge_env.backends import BackendError

    try:
        return int(args._run(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError, BackendError) as exc:
        print(f"mergebench {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
