"""Subcommands of the ``mergebench`` CLI, one module each.

Each module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.
Module-level imports stay light (argparse, pathlib): heavy imports go inside ``run`` so that
``mergebench --help`` stays fast.
"""
