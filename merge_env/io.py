"""Atomic file output: write to a temporary name beside the target, then rename.

Every file the package writes (cases, NGSIM files, model files, results, logs' final copies)
goes through :func:`atomic_path`, so an interrupted or failed write never leaves a half-written
file under the final name: either the old file (or none) is there, or the complete new one.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["atomic_dir", "atomic_path", "atomic_write_json", "atomic_write_text"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path in ``path``'s directory; on success it replaces ``path``.

    The parent directory is created if needed. The temporary file is hidden (a leading dot)
    and gets the usual permissions (``0666 & ~umask``) before the rename. On any exception the
    temporary file is removed and the exception propagates; ``path`` is untouched.

    Args:
        path: final path.
        suffix: suffix of the temporary name (some writers infer the format from it).

    Yields:
        The temporary path to write to (it exists, empty).
    """
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=suffix, dir=final.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def atomic_write_json(path: str | os.PathLike[str], obj: Any, **dump_kw: Any) -> Path:
    """Write ``obj`` as JSON (``indent=2`` unless given) plus a newline to ``path`` atomically."""
    dump_kw.setdefault("indent", 2)
    return atomic_write_text(path, json.dumps(obj, **dump_kw) + "\n")


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary directory beside ``path``; on success it takes ``path``'s place.

    A directory already at ``path`` is replaced as a whole (renamed aside, the new one renamed
    in, the old one deleted), so ``path`` never holds a mix of the old and the new contents;
    the caller decides beforehand whether replacing it is allowed. On any exception the
    temporary directory is removed and ``path`` is untouched.
    """
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        old = None
        if final.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".old", dir=final.parent))
            os.replace(final, old)
        os.replace(tmp, final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
