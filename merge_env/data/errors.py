"""Helpers for the data readers' error messages (one line naming file and problem)."""

from __future__ import annotations

__all__ = ["one_line"]


def one_line(exc: BaseException, limit: int = 200) -> str:
    """A library's exception text as one line of at most ``limit`` characters, for quoting
    inside a reader's own message (parser messages can span lines or quote a whole row)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[:limit] + " ..."
