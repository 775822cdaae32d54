"""The ``mergebench`` command-line entry point (docs/DESIGN.md section 8)."""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from importlib.metadata import version
from typing import Any

__all__ = ["COMMANDS", "EXIT_BROKEN_PIPE", "EXIT_INTERRUPTED", "RESUME_HINTS", "build_parser", "interrupt_handler", "main"]

COMMANDS: tuple[str, ...] = (
    "simulate",
    "extract",
    "train",
    "evaluate",
    "bench",
    "closed-loop",
    "study",
    "render",
    "stats",
    "calibrate",
)
"""Subcommands, in the order ``--help`` lists them; each lives in ``eval.commands.<name>``."""

EXIT_INTERRUPTED = 130
"""Exit code after Ctrl-C (SIGINT), as shells report ``128 + SIGINT``."""

EXIT_BROKEN_PIPE = 141
"""Exit code when stdout's reader has gone (``mergebench stats DIR | head``), as shells report
``128 + SIGPIPE`` for a tool that the signal ended; nothing is printed."""

WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS})
"""Errors only a write raises: one without a file name is about the command's ``--out``."""

RESUME_HINTS: dict[str, str] = {
    "simulate": "run the same command to resume",
    "calibrate": "run the same command to resume",
    "closed-loop": "run the same command with --resume to resume",
    "study": "run the same command with --resume to resume",
}
"""What to do after an interrupted, resumable subcommand (the others leave nothing behind)."""


def _version() -> str:
    try:
        return version("mergebench")
    except Exception:  # not installed (running from a source tree)
        # imported here: only a source tree without package metadata needs it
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


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is in ``exc``'s chain of causes and contexts."""
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return True
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return False


def interrupt_handler(signum: int, frame: Any) -> None:
    """SIGINT as ``KeyboardInterrupt``, like Python's default handler, except where CPython would
    lose it: raised inside the weakref callback of an import's module lock (a lazy import that is
    finishing), the exception is printed as "Exception ignored in ... _get_module_lock ... cb" and
    the command runs on. There the signal is sent again 50 ms later, once the callback is done."""
    f = frame
    while f is not None:
        if f.f_code.co_name == "cb" and "importlib._bootstrap" in f.f_code.co_filename:
            threading.Timer(0.05, lambda: os.kill(os.getpid(), signum)).start()
            return
        f = f.f_back
    raise KeyboardInterrupt


def resend_lost_interrupts(previous: Callable[[Any], None]) -> Callable[[Any], None]:
    """A ``sys.unraisablehook`` that sends SIGINT again (50 ms later) when a ``KeyboardInterrupt``
    is dropped by CPython, and passes everything else to ``previous``.

    CPython cannot raise out of a finaliser or a weakref callback: an exception there is reported
    to ``sys.unraisablehook`` and lost, and the command would run on. SQLAlchemy's connection
    pool, for one, re-raises a Ctrl-C that lands while it resets a connection it finalises
    (``calibrate``'s optuna study)."""

    def hook(unraisable: Any) -> None:
        exc_type = getattr(unraisable, "exc_type", None)
        if isinstance(exc_type, type) and issubclass(exc_type, KeyboardInterrupt):
            timer = threading.Timer(0.05, lambda: os.kill(os.getpid(), signal.SIGINT))
            timer.daemon = True
            timer.start()
            return
        previous(unraisable)

    return hook


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the process exit code (2 for usage and input errors, 130 after
    Ctrl-C, with one line and no traceback)."""
    previous = signal.getsignal(signal.SIGINT)
    previous_hook = sys.unraisablehook
    if previous is signal.default_int_handler:  # not where SIGINT is ignored (``cmd &``) or taken
        signal.signal(signal.SIGINT, interrupt_handler)
        sys.unraisablehook = resend_lost_interrupts(previous_hook)
    try:
        return _main(argv)
    finally:
        signal.signal(signal.SIGINT, previous)
        sys.unraisablehook = previous_hook


def _main(argv: Sequence[str] | None) -> int:
    # imported here: `mergebench --help` loads no package module (each command imports its own)
    from merge_env.backends import BackendError
    from merge_env.io import describe_os_error, os_error_code

    command = None
    args = None
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        command = getattr(args, "command", None)
        if not getattr(args, "_run", None):
            parser.print_usage(sys.stderr)
            print("mergebench: error: a COMMAND is required (see mergebench --help)", file=sys.stderr)
            return 2
        code = int(args._run(args) or 0)
        sys.stdout.flush()  # a closed pipe (`mergebench stats ... | head`) is seen here
        return code
    except KeyboardInterrupt:
        pass  # reported below, once the traceback's frames are gone (progress bars closed)
    except SystemError as exc:  # Ctrl-C inside compiled code (numba) surfaces wrapped in one
        if not _caused_by_interrupt(exc):
            raise
    except (ValueError, BackendError) as exc:
        print(f"mergebench {command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of stdout went away (`| head`): quiet, as `cat` is
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # Python's own flush at exit must not fail again
            os.close(devnull)
        except (AttributeError, OSError, ValueError):  # a stdout without a file descriptor
            pass
        return EXIT_BROKEN_PIPE
    except OSError as exc:  # every OS error of every command: one line (merge_env.io wording)
        line = describe_os_error(exc)
        out = getattr(args, "out", None) if args is not None else None
        if exc.filename is None and out is not None and os_error_code(exc) in WRITE_ERRNOS:
            line = f"--out {out}: {line}"  # pyarrow / PIL name no file: the output it was
        print(f"mergebench {command}: error: {line}", file=sys.stderr)
        return 2
    except RecursionError:  # a deeply nested JSON input (the readers name the file where they can)
        print(f"mergebench {command}: error: an input nests too deeply (JSON nesting depth)",
              file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C while exiting changes nothing
    # CPython marks a KeyboardInterrupt that passed out of an exec() of source text (numba's first
    # compilation generates code that way) as unhandled, though it was caught here; under
    # ``python -m eval.cli`` that mark ends the process by SIGINT (-2) instead of our exit code.
    # Evaluating any source text clears the mark.
    exec("pass")
    hint = RESUME_HINTS.get(command or "")
    name = f"mergebench {command}" if command else "mergebench"
    print(f"{name}: interrupted" + (f"; {hint}" if hint else ""), file=sys.stderr)
    return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
