"""Atomic file output, on a local disk or any filesystem pyarrow reaches.

Every file the package writes (cases, NGSIM files, model files, results, logs' final copies)
goes through :func:`atomic_path`, so an interrupted or failed write never leaves a half-written
file under the final name: either the old file (or none) is there, or the complete new one.

**Where.** A target is a plain path or a URI, resolved by :func:`location` with
:mod:`pyarrow.fs`: a plain path or ``file://`` URI is the local filesystem (a shared mount is
local too); ``s3://``, ``gs://`` / ``gcs://``, ``hdfs://``, ``abfs://`` are pyarrow's own
filesystems (:meth:`pyarrow.fs.FileSystem.from_uri`, credentials from the usual environment);
any other scheme fsspec knows (``memory://``, ``az://``, ...) is wrapped as
``PyFileSystem(FSSpecHandler(...))`` when ``fsspec`` and its plug-in are installed. Every
write, read, listing and delete goes through the resulting :class:`Location`, the same code for
every filesystem.

**Guarantee per filesystem** (:func:`atomic_path`):

* local disk, ``file://``, a shared mount (NFS, Lustre, ...), HDFS, and fsspec filesystems
  that rename: the file is written under a hidden temporary name (``.NAME.XXXX.tmp``) in the
  destination directory, then moved onto the final name. A local rename is atomic (POSIX
  ``rename``), so readers see the old file or the complete new one; a killed writer leaves at
  most a hidden temporary file, which the next run removes where it matters (``simulate``).
* object stores (S3, GCS, Azure: no rename): the file is first written completely to a local
  temporary file, then uploaded in one request (or one multipart upload) under its final
  name; the store makes an object visible only when its upload completes, so readers see the
  old object or the complete new one, and a killed writer leaves nothing. Ctrl-C during the
  upload is held back until it has finished; an upload that fails midway (the network) is
  removed again, best effort, since closing a pyarrow stream completes it with what it holds:
  readers then find no object rather than part of one.
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import json
import os
import posixpath
import re
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "GCS_RETRY_LIMIT_S",
    "Location",
    "WorkingCopy",
    "atomic_dir",
    "atomic_path",
    "atomic_write_json",
    "atomic_write_text",
    "describe_os_error",
    "interruptible",
    "is_uri",
    "location",
    "make_dir",
    "os_error_code",
    "replaceable_dir",
    "run_lock",
]

_URI = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]+)://")
# pyarrow type names (or fsspec protocols) of stores without rename: write the final name once
_OBJECT_STORES = frozenset({"s3", "s3a", "gcs", "gs", "abfs", "abfss", "az", "adl", "oss"})


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def is_uri(target: Any) -> bool:
    """Whether ``target`` is a URI (``scheme://...``) rather than a plain local path."""
    return isinstance(target, Location) or (isinstance(target, str) and bool(_URI.match(target)))


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 300 else text[:297] + "..."


_OS_ERROR_HINTS: dict[int, str] = {
    errno.ENOSPC: "no space left on the device: free some space or write elsewhere",
    errno.EDQUOT: "disk quota exceeded: free some space or write elsewhere",
    errno.EFBIG: "file too large for this filesystem or the file-size limit (ulimit -f)",
    errno.EROFS: "read-only filesystem: write elsewhere",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EISDIR: "is a directory (a file name was expected)",
    errno.ENOTDIR: "a part of the path is a file, not a directory",
    errno.ENAMETOOLONG: "file name too long for this filesystem",
    errno.EEXIST: "already exists",
    errno.ENOENT: "no such file or directory",
    errno.ELOOP: "too many levels of symbolic links",
    errno.EMFILE: "too many open files (ulimit -n)",
    errno.EIO: "input/output error on the device",
    errno.EBUSY: "device or resource busy (a mount point?)",
    errno.EXDEV: "cannot move across filesystems",
}
"""The one wording of each OS error the commands report (:func:`describe_os_error`)."""


def os_error_code(exc: OSError) -> int | None:
    """The errno of an OS error: its own, or for pyarrow's C++ errors (which carry it in the
    text only, as ``[errno 28] No space left on device``) the one named there."""
    if exc.errno is not None:
        return int(exc.errno)
    m = re.search(r"\[errno (\d+)\]", str(exc), re.IGNORECASE)
    return int(m.group(1)) if m is not None and int(m.group(1)) in _OS_ERROR_HINTS else None


def describe_os_error(exc: OSError) -> str:
    """One line for an OS error: the file(s) it names, what went wrong and the errno name
    (``/out/x.parquet: no space left on the device: free some space or write elsewhere
    [ENOSPC]``); the line every command prints for it (``mergebench`` exits 2). An error
    raised with a message of ours (no errno) keeps its message."""
    code = os_error_code(exc)
    if code is None:
        return _one_line(exc)
    if exc.errno is None:  # pyarrow's wording, its errno replaced by ours
        text = re.sub(r"(?:\.?\s*Detail:)?\s*\[errno \d+\].*$", "", str(exc),
                      flags=re.IGNORECASE | re.DOTALL)
        return _one_line(f"{text.rstrip('.: ')}: {_OS_ERROR_HINTS[code]} [{errno.errorcode[code]}]")
    what = _OS_ERROR_HINTS.get(code) or (exc.strerror or os.strerror(code)).lower()
    name = errno.errorcode.get(code, str(code))
    files = [os.fsdecode(f) for f in (exc.filename, exc.filename2) if f is not None]
    where = " -> ".join(f if len(f) <= 200 else f[:97] + "..." + f[-100:] for f in files)
    return _one_line(f"{where + ': ' if where else ''}{what} [{name}]")


@dataclass(frozen=True)
class Location:
    """A file or directory on a :class:`pyarrow.fs.FileSystem`, with a path-like interface.

    Made by :func:`location`; ``loc / "name"`` is a child. Attributes: ``fs`` the filesystem,
    ``path`` the path on it (absolute for the local filesystem, ``bucket/key`` on object
    stores), ``display`` how messages name it (the path or URI as the user wrote it, plus the
    children's names) and ``query`` the URI's query string (options such as ``region``).
    """

    fs: Any
    path: str
    display: str
    query: str = ""

    # ------------------------------------------------------------------ names
    def __truediv__(self, rel: str | os.PathLike[str]) -> Location:
        rel = os.fspath(rel).replace("\\", "/").strip("/")
        if self._plain:
            return Location(self.fs, posixpath.join(self.path, rel),
                            str(Path(self.display) / rel), self.query)
        return Location(self.fs, posixpath.join(self.path, rel),
                        self.display.rstrip("/") + "/" + rel, self.query)

    def __str__(self) -> str:
        return self.display

    @property
    def name(self) -> str:
        """The last component of the path."""
        return posixpath.basename(self.path.rstrip("/"))

    @property
    def parent(self) -> Location:
        """The directory holding this location."""
        path = posixpath.dirname(self.path.rstrip("/"))
        if self._plain:
            return Location(self.fs, path, str(Path(self.display).parent), self.query)
        head = self.display.rstrip("/").rsplit("/", 1)[0]
        return Location(self.fs, path, head, self.query)

    @property
    def _plain(self) -> bool:
        """Whether this location was given as a plain local path (not a URI)."""
        return not _URI.match(self.display)

    def plain(self) -> Path | Location:
        """A :class:`~pathlib.Path` (as the user wrote it) for a location given as a plain
        path, else this location."""
        return Path(self.display) if self._plain else self

    @property
    def uri(self) -> str:
        """A string :func:`location` resolves to this place again (e.g. in a worker process):
        the absolute path on the local filesystem, else the URI with its query."""
        if self.local is not None:
            return self.path
        return self.display + (f"?{self.query}" if self.query else "")

    @property
    def local(self) -> Path | None:
        """The local path, or ``None`` on another filesystem."""
        # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
        import pyarrow.fs as pafs

        return Path(self.path) if isinstance(self.fs, pafs.LocalFileSystem) else None

    @property
    def renames(self) -> bool:
        """Whether the filesystem moves files by renaming (not an object store)."""
        fs = self.fs
        name = fs.type_name
        if name == "subtree":
            name = fs.base_fs.type_name
        if name.startswith("py::fsspec+"):  # fsspec's protocol, or a tuple of its names
            return not _OBJECT_STORES.intersection(re.findall(r"[a-z0-9]+", name[11:]))
        return name not in _OBJECT_STORES

    # ------------------------------------------------------------------ queries
    def _type(self) -> Any:
        return self.fs.get_file_info(self.path).type

    def exists(self) -> bool:
        """Whether a file or directory is there."""
        # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
        import pyarrow.fs as pafs

        return self._type() != pafs.FileType.NotFound

    def is_file(self) -> bool:
        """Whether a file is there."""
        # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
        import pyarrow.fs as pafs

        return self._type() == pafs.FileType.File

    def is_dir(self) -> bool:
        """Whether a directory is there (on object stores: any object below this prefix)."""
        # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
        import pyarrow.fs as pafs

        return self._type() == pafs.FileType.Directory

    def size(self) -> int:
        """Size of the file [bytes]; ``FileNotFoundError`` if there is none."""
        # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
        import pyarrow.fs as pafs

        info = self.fs.get_file_info(self.path)
        if info.type != pafs.FileType.File:
            raise FileNotFoundError(f"{self}: no such file")
        return int(info.size)

    def iterdir(self) -> list[Location]:
        """The entries of this directory (files and directories), sorted by name; none if it
        does not exist."""
        # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
        import pyarrow.fs as pafs

        if not self.is_dir():
            return []
        infos = self.fs.get_file_info(pafs.FileSelector(self.path, allow_not_found=True))
        return [self / posixpath.basename(i.path) for i in sorted(infos, key=lambda i: i.path)]

    def glob(self, pattern: str) -> list[Location]:
        """The entries of this directory whose name matches ``pattern`` (:mod:`fnmatch`)."""
        return [q for q in self.iterdir() if fnmatch.fnmatchcase(q.name, pattern)]

    # ------------------------------------------------------------------ reading
    def open_input(self) -> Any:
        """A seekable pyarrow input file (a context manager); ``FileNotFoundError`` if absent."""
        return self.fs.open_input_file(self.path)

    def read_bytes(self) -> bytes:
        """The file's contents."""
        with self.open_input() as fh:
            return fh.read()

    def read_text(self, encoding: str = "utf-8") -> str:
        """The file's contents, decoded."""
        return self.read_bytes().decode(encoding)

    # ------------------------------------------------------------------ changes
    def mkdir(self) -> None:
        """Create this directory and its parents (nothing if it exists). On a remote filesystem
        (the first request of a run, which may wait on the network) Ctrl-C works: see
        :func:`interruptible`."""
        if self.local is not None:
            self.fs.create_dir(self.path, recursive=True)
        else:
            interruptible(self.fs.create_dir, self.path, recursive=True)

    def unlink(self, missing_ok: bool = True) -> None:
        """Delete this file (``missing_ok``: no error if there is none)."""
        try:
            self.fs.delete_file(self.path)
        except FileNotFoundError:
            if not missing_ok:
                raise


def interruptible(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` in a helper thread, so that Ctrl-C in the main thread raises
    ``KeyboardInterrupt`` at once even while ``fn`` blocks in C++ (pyarrow's network clients
    check no signal). After Ctrl-C the helper thread is left to finish (a daemon: it does not
    keep the process alive). Returns ``fn``'s result or raises its exception."""
    if threading.current_thread() is not threading.main_thread():
        return fn(*args, **kwargs)
    box: dict[str, Any] = {}

    def call() -> None:
        try:
            box["result"] = fn(*args, **kwargs)
        except BaseException as exc:  # handed to the caller
            box["error"] = exc

    t = threading.Thread(target=call, name="mergebench-io", daemon=True)
    t.start()
    while t.is_alive():
        t.join(0.1)
    if "error" in box:
        raise box["error"]
    return box.get("result")


GCS_RETRY_LIMIT_S = 3
"""Retry limit [s] a ``gs://`` / ``gcs://`` location gets unless its URI sets
``retry_limit_seconds``: pyarrow's default retries for 15 minutes, so an unreachable store (no
network, no credentials) would hang a command instead of failing with one line."""


def _with_default_options(text: str, scheme: str) -> str:
    if scheme in ("gs", "gcs") and "retry_limit_seconds=" not in text:
        return f"{text}{'&' if '?' in text else '?'}retry_limit_seconds={GCS_RETRY_LIMIT_S}"
    return text


def location(target: str | os.PathLike[str] | Location) -> Location:
    """Resolve a plain path or a URI to a :class:`Location` (see the module docstring).

    Raises:
        ValueError: one line naming ``target``, for an unknown scheme, a malformed URI or a
            filesystem that cannot be opened (pyarrow's or fsspec's error included).
    """
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow.fs as pafs

    if isinstance(target, Location):
        return target
    text = os.fspath(target)
    m = _URI.match(text)
    if not m:
        return Location(pafs.LocalFileSystem(), os.path.abspath(text), text)
    scheme = m.group(1).lower()
    base, _, query = text.partition("?")
    try:
        fs, path = pafs.FileSystem.from_uri(_with_default_options(text, scheme))
    except (ValueError, OSError) as exc:
        if "Unrecognized filesystem type" not in str(exc):
            raise ValueError(f"{text}: cannot open this location ({_one_line(exc)})") from None
        fs, path = _fsspec_filesystem(text, scheme)
    return Location(fs, path, base, query)


def _fsspec_filesystem(text: str, scheme: str) -> tuple[Any, str]:
    """The fsspec filesystem of a scheme pyarrow lacks, wrapped for pyarrow, and the path."""
    known = "plain paths, file://, s3://, gs://, hdfs://, abfs://"
    try:
        # imported here: fsspec is optional: only for its URI schemes beyond pyarrow's
        import fsspec
    except ImportError:
        raise ValueError(f"{text}: unknown filesystem scheme {scheme!r} (pyarrow knows {known}; "
                         "install fsspec for more)") from None
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    from pyarrow.fs import FSSpecHandler, PyFileSystem

    try:
        fs, path = fsspec.core.url_to_fs(text)
    except ValueError:
        raise ValueError(f"{text}: unknown filesystem scheme {scheme!r} (neither pyarrow, which "
                         f"knows {known}, nor fsspec knows it)") from None
    except (ImportError, OSError) as exc:
        raise ValueError(f"{text}: cannot open this location ({_one_line(exc)})") from None
    return PyFileSystem(FSSpecHandler(fs)), path


def make_dir(target: str | os.PathLike[str] | Location) -> Location:
    """Create the directory ``target`` (a path or URI) and its parents; returns its location.

    Raises:
        ValueError: one line naming it, if it cannot be created (read-only, no space, a file in
            the way: worded as :func:`describe_os_error`) or the filesystem cannot be reached
            (an unreachable bucket or endpoint, missing credentials, no permission).
    """
    loc = location(target)
    try:
        loc.mkdir()
    except OSError as exc:
        code = os_error_code(exc)
        if loc.local is not None and code is not None:  # worded as every OS error is
            what = _OS_ERROR_HINTS.get(code) or os.strerror(code).lower()
            raise ValueError(f"{loc}: cannot create or reach this directory: {what} "
                             f"[{errno.errorcode.get(code, code)}]") from None
        raise ValueError(f"{loc}: cannot create or reach this directory ({_one_line(exc)})") \
            from None
    return loc


_HELD_LOCKS: dict[str, int] = {}
"""Lock files this process holds (:func:`run_lock`), by path, with how many ``with`` blocks
hold each."""


@contextlib.contextmanager
def run_lock(out: str | os.PathLike[str] | Location, name: str, command: str) -> Iterator[None]:
    """Hold an exclusive lock on the run directory ``out`` while a run writes into it: the lock
    file ``out / name`` (created with its folders) is ``flock``'d without waiting; a second
    process (or a run started beside it) is refused with a one-line :class:`ValueError` naming
    ``out`` and ``command``. Worker processes forked by the run inherit the lock. Re-entrant in
    the process that holds it (a command may take it before its long preparations, and the run
    function it calls takes it again). The local filesystem only (object stores have no locks:
    one run per prefix); without ``fcntl`` (not POSIX) no lock either.

    Raises:
        ValueError: another process holds the lock.
    """
    loc = location(out)
    try:
        # imported here: fcntl is POSIX-only: imported where the lock is taken
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    if loc.local is None:
        yield
        return
    path = loc.local / name
    key = os.path.realpath(path)
    if key in _HELD_LOCKS:
        _HELD_LOCKS[key] += 1
        try:
            yield
        finally:
            _HELD_LOCKS[key] -= 1
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(
                f"{loc}: another {command} run (or its workers) is writing here; wait for it "
                "to end or use another --out directory"
            ) from None
        _HELD_LOCKS[key] = 1
        try:
            yield
        finally:
            del _HELD_LOCKS[key]
    finally:
        os.close(fd)


@contextlib.contextmanager
def _sigint_held() -> Iterator[None]:
    """Hold Ctrl-C back until the block ends (main thread only), then raise it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[Any] = []
    previous = signal.signal(signal.SIGINT, lambda *a: got.append(a))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if got:
        raise KeyboardInterrupt


def _copy_up(src: Path, dest: Location) -> None:
    """Copy the local file ``src`` to ``dest`` in one stream, closed only when complete."""
    with _sigint_held(), open(src, "rb") as fh:
        stream = dest.fs.open_output_stream(dest.path)
        try:
            shutil.copyfileobj(fh, stream, 1 << 22)
        except BaseException:
            # pyarrow's streams have no abort: closing (or dropping) one completes the upload
            # with what it holds, so the object is removed again (best effort): none, not part
            with contextlib.suppress(Exception):
                stream.close()
            with contextlib.suppress(Exception):
                dest.unlink()
            raise
        stream.close()


def _commit(tmp: Path, final: Location) -> None:
    """Put the complete local file ``tmp`` under ``final`` (module docstring: how, per
    filesystem)."""
    if final.local is not None:  # tmp is beside final: a rename
        os.chmod(tmp, 0o666 & ~_umask())
        final.fs.move(str(tmp), final.path)
    elif final.renames:
        staged = final.parent / f".{final.name}.{os.urandom(6).hex()}.tmp"
        try:
            _copy_up(tmp, staged)
            final.fs.move(staged.path, final.path)
        except BaseException:
            with contextlib.suppress(Exception):
                staged.unlink()
            raise
    else:
        _copy_up(tmp, final)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str] | Location, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a local temporary path to write to; on success it replaces ``path``.

    ``path`` is a plain path, a URI or a :class:`Location`. For a local target the temporary
    file is hidden (a leading dot) in ``path``'s directory and gets the usual permissions
    (``0666 & ~umask``) before the rename; for another filesystem it is in the system's
    temporary directory and is then moved or uploaded as the module docstring says. The parent
    directory is created if needed. On any exception the temporary file is removed and the
    exception propagates; ``path`` is untouched.

    Args:
        path: final path or URI.
        suffix: suffix of the temporary name (some writers infer the format from it).

    Yields:
        The local temporary path to write to (it exists, empty).
    """
    final = location(path)
    make_dir(final.parent)
    local = final.local
    where = str(local.parent) if local is not None else None
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=suffix, dir=where)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        _commit(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_text(path: str | os.PathLike[str] | Location, text: str) -> Path | Location:
    """Write ``text`` (UTF-8) to ``path`` (a path or URI) atomically; returns it (a ``Path``
    for a plain path, else its :class:`Location`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return location(path).plain()


def atomic_write_json(path: str | os.PathLike[str] | Location, obj: Any,
                      **dump_kw: Any) -> Path | Location:
    """Write ``obj`` as JSON (``indent=2`` unless given) plus a newline to ``path`` atomically."""
    dump_kw.setdefault("indent", 2)
    return atomic_write_text(path, json.dumps(obj, **dump_kw) + "\n")


def replaceable_dir(path: str | os.PathLike[str]) -> Path:
    """The local directory that :func:`atomic_dir` replaces for ``path``: absolute, with ``.``
    and ``..`` resolved and a symbolic link followed (the directory it points to is replaced;
    the link stays).

    Raises:
        ValueError: one line, for the filesystem root, or the current directory or one above it
            (a directory being replaced cannot be the one the command runs in).
    """
    final = Path(os.path.realpath(os.fspath(path)))
    if final.parent == final:
        raise ValueError(f"{path}: is the filesystem root; give a new directory")
    cwd = Path(os.path.realpath(os.getcwd()))
    if final == cwd or final in cwd.parents:
        raise ValueError(f"{path}: is the current directory or holds it ({final}); it is replaced "
                         "as a whole, so give a new directory")
    return final


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike[str] | Location) -> Iterator[Path]:
    """Yield a temporary directory beside ``path``; on success it takes ``path``'s place.

    A directory already at ``path`` is replaced as a whole (renamed aside, the new one renamed
    in, the old one deleted), so ``path`` never holds a mix of the old and the new contents;
    the caller decides beforehand whether replacing it is allowed. ``path`` is resolved by
    :func:`replaceable_dir` (``.``, ``dir/..``, a symbolic link). On any exception the
    temporary directory is removed, an old directory already renamed aside is put back, and
    ``path`` is untouched.

    Raises:
        ValueError: if ``path`` is not on the local filesystem (a ``file://`` URI is): a
            directory cannot be swapped in whole on an object store; or as
            :func:`replaceable_dir`.
    """
    loc = location(path)
    if loc.local is None:
        raise ValueError(f"{path}: a directory is replaced as a whole by a rename, so it must be "
                         "on the local filesystem (or a shared mount); write it there and copy it")
    final = replaceable_dir(loc.local if is_uri(path) else os.fspath(path))  # type: ignore[arg-type]
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    old: Path | None = None
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        if final.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".old", dir=final.parent))
            try:
                os.replace(final, old)
            except BaseException:
                old.rmdir()
                old = None
                raise
        try:
            os.replace(tmp, final)
        except BaseException:
            if old is not None:  # put the old directory back
                os.replace(old, final)
                old = None
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


class WorkingCopy:
    """A file that is appended to in place (a log), on any filesystem.

    On the local filesystem :attr:`path` is the file itself and :meth:`push` does nothing
    (the writer's own flushes and ``fsync`` make it durable). Elsewhere (no appends on object
    stores) :attr:`path` is a local copy, downloaded first if the file exists, and
    :meth:`push` replaces the remote file with it atomically (:func:`atomic_path`): when
    asked with ``force``, or when ``every_s`` seconds have passed since the last push, and
    always on leaving the ``with`` block (also after an error or Ctrl-C). A killed process
    therefore loses at most ``every_s`` seconds of the remote log, never its consistency.

    Args:
        target: the file (path, URI or :class:`Location`).
        every_s: least time between two pushes that are not forced [s].
    """

    def __init__(self, target: str | os.PathLike[str] | Location, every_s: float = 30.0) -> None:
        self.target = location(target)
        self.every_s = float(every_s)
        self._tmpdir: str | None = None
        if self.target.local is not None:
            self.path = self.target.local
        else:
            self._tmpdir = tempfile.mkdtemp(prefix="mergebench-")
            self.path = Path(self._tmpdir) / self.target.name
            if self.target.is_file():
                self.path.write_bytes(self.target.read_bytes())
        self._last = time.monotonic()

    def push(self, force: bool = False) -> None:
        """Copy the local file to the target (if not local, and if due or ``force``)."""
        if self._tmpdir is None or not self.path.exists():
            return
        if not force and time.monotonic() - self._last < self.every_s:
            return
        with atomic_path(self.target) as tmp:
            shutil.copyfile(self.path, tmp)
        self._last = time.monotonic()

    def __enter__(self) -> WorkingCopy:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.push(force=True)
        finally:
            if self._tmpdir is not None:
                shutil.rmtree(self._tmpdir, ignore_errors=True)
