import json
import os
import stat
import subprocess
import sys

import pytest

from merge_env.io import atomic_dir, atomic_path, atomic_write_json, atomic_write_text, run_lock


def test_atomic_write_text_and_json(tmp_path):
    p = atomic_write_text(tmp_path / "sub" / "a.txt", "hello")
    assert p.read_text() == "hello"
    atomic_write_json(tmp_path / "b.json", {"x": 1}, sort_keys=True)
    assert json.loads((tmp_path / "b.json").read_text()) == {"x": 1}
    mode = stat.S_IMODE(os.stat(p).st_mode)
    assert mode == 0o666 & ~_umask()
    assert sorted(f.name for f in tmp_path.iterdir()) == ["b.json", "sub"]


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m


def test_failure_leaves_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half-writ")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert [f.name for f in tmp_path.iterdir()] == ["out.txt"]


def test_unserialisable_json_writes_nothing(tmp_path):
    with pytest.raises(TypeError):
        atomic_write_json(tmp_path / "x.json", {"a": object()})
    assert list(tmp_path.iterdir()) == []


def test_atomic_dir_replaces_whole_directory_or_nothing(tmp_path):
    d = tmp_path / "out"
    d.mkdir()
    (d / "old.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_dir(d) as tmp:
        (tmp / "new.txt").write_text("new")
        raise RuntimeError("boom")
    assert [p.name for p in d.iterdir()] == ["old.txt"]
    with atomic_dir(d) as tmp:
        (tmp / "new.txt").write_text("new")
    assert [p.name for p in d.iterdir()] == ["new.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


# ----------------------------------------------------------------------------- other filesystems
fsspec = pytest.importorskip("fsspec", reason="fsspec (dev extra) is not installed")
pafs = pytest.importorskip("pyarrow.fs")

from fsspec.implementations.memory import MemoryFileSystem  # noqa: E402

from merge_env.io import Location, WorkingCopy, location, make_dir  # noqa: E402


class ObjectStoreFS(MemoryFileSystem):
    """An in-memory stand-in for an object store: no rename, and it records every upload."""

    protocol = ("s3",)
    root_marker = ""
    uploads: list[str] = []  # noqa: RUF012 (class-level record, as fsspec's store)

    def mv(self, *args, **kwargs):
        raise AssertionError("object stores have no rename; atomic writes must not use one")

    fail_writes = False

    def _open(self, path, mode="rb", **kwargs):
        f = super()._open(path, mode, **kwargs)
        if "w" in mode:
            type(self).uploads.append(path)
            if self.fail_writes:  # the network fails mid-upload; closing still commits (as S3)
                def broken(data):
                    raise OSError("connection reset")
                f.write = broken
        return f


@pytest.fixture
def store():
    fs = ObjectStoreFS(skip_instance_cache=True)
    fs.store = {}  # its own objects, not the shared memory store
    fs.pseudo_dirs = [""]
    ObjectStoreFS.uploads = []
    wrapped = pafs.PyFileSystem(pafs.FSSpecHandler(fs))
    return Location(wrapped, "bucket/run", "s3://bucket/run")


def test_object_store_gets_one_upload_under_the_final_name(store):
    root = store
    assert not root.renames
    out = atomic_write_json(root / "results.json", {"x": 1})
    assert isinstance(out, Location) and out.read_text() == '{\n  "x": 1\n}\n'
    assert [u.lstrip("/") for u in ObjectStoreFS.uploads] == ["bucket/run/results.json"]
    with pytest.raises(RuntimeError), atomic_path(root / "results.json") as tmp:
        tmp.write_text("half-writ")
        raise RuntimeError("boom")
    assert out.read_text() == '{\n  "x": 1\n}\n' and len(ObjectStoreFS.uploads) == 1
    assert [q.name for q in root.iterdir()] == ["results.json"]


def test_object_store_upload_failing_midway_leaves_no_partial_object(store, monkeypatch):
    root = store
    monkeypatch.setattr(ObjectStoreFS, "fail_writes", True)
    with pytest.raises(OSError, match="connection reset"):
        atomic_write_text(root / "results.json", "x" * 100)
    assert ObjectStoreFS.uploads and not (root / "results.json").exists()


def test_renaming_filesystem_stages_then_moves(tmp_path):
    sub = pafs.SubTreeFileSystem(str(tmp_path), pafs.LocalFileSystem())
    root = Location(sub, "out", "subtree://out")
    assert root.local is None and root.renames
    atomic_write_text(root / "a" / "b.txt", "hello")
    assert (tmp_path / "out/a/b.txt").read_text() == "hello"
    assert [q.name for q in (root / "a").iterdir()] == ["b.txt"]  # the staged copy is gone
    assert (root / "a" / "b.txt").size() == 5 and (root / "a").is_dir()
    (root / "a" / "b.txt").unlink()
    assert not (root / "a" / "b.txt").exists()


def test_locations_of_paths_and_uris(tmp_path):
    plain = location(tmp_path / "x")
    assert plain.local == tmp_path / "x" and plain.plain() == tmp_path / "x"
    assert str(plain / "a/b.txt") == str(tmp_path / "x" / "a" / "b.txt")
    uri = location((tmp_path / "x").as_uri())
    assert uri.local == tmp_path / "x" and uri.plain() is uri
    assert str(uri / "a") == (tmp_path / "x").as_uri() + "/a" and (uri / "a").parent == uri
    mem = location("memory://bucket/k?opt=1")
    assert mem.local is None and mem.uri == "memory://bucket/k?opt=1"
    assert (mem / "f").uri == "memory://bucket/k/f?opt=1"
    with pytest.raises(ValueError, match=r"nosuch://b: unknown filesystem scheme 'nosuch'"):
        location("nosuch://b")
    with pytest.raises(ValueError, match=r"^file://host/x: cannot open this location \(Unsup"):
        location("file://host/x")


def test_make_dir_maps_filesystem_errors(tmp_path):
    (tmp_path / "f").write_text("a file")
    with pytest.raises(ValueError, match=r"f/sub: cannot create or reach this directory"):
        make_dir(tmp_path / "f" / "sub")


def test_working_copy_uploads_on_exit_and_when_due(store):
    root = store
    target = root / "log.jsonl"
    with WorkingCopy(target, every_s=3600) as copy:
        assert copy.path.parent.exists() and copy.path != target
        copy.path.write_text("a\n")
        copy.push()  # not due yet
        assert not target.exists()
        copy.push(force=True)
        assert target.read_text() == "a\n"
        with open(copy.path, "a") as fh:
            fh.write("b\n")
    assert target.read_text() == "a\nb\n" and not copy.path.exists()
    with WorkingCopy(target) as again:  # an existing remote file is downloaded first
        assert again.path.read_text() == "a\nb\n"


def test_working_copy_of_a_local_file_is_the_file(tmp_path):
    with WorkingCopy(tmp_path / "log.jsonl") as copy:
        assert copy.path == tmp_path / "log.jsonl"


def test_atomic_dir_needs_the_local_filesystem(tmp_path):
    with atomic_dir((tmp_path / "d").as_uri()) as tmp:
        (tmp / "a.txt").write_text("a")
    assert [p.name for p in (tmp_path / "d").iterdir()] == ["a.txt"]
    with pytest.raises(ValueError, match="must be on the local filesystem"), \
            atomic_dir("memory://somewhere/d"):
        pass


# --- issue 25: OS errors worded once, directories replaced safely, remote calls interruptible


@pytest.mark.parametrize(("code", "words"), [
    (28, "no space left on the device"), (27, "file too large"), (30, "read-only filesystem"),
    (21, "is a directory"), (36, "file name too long"), (13, "permission denied"),
])  # fmt: skip
def test_describe_os_error_is_one_line_with_the_file_and_the_errno_name(code, words):
    import errno

    from merge_env.io import describe_os_error

    line = describe_os_error(OSError(code, os.strerror(code), "/out/x.parquet"))
    assert line.startswith("/out/x.parquet: ") and words in line
    assert line.endswith(f"[{errno.errorcode[code]}]") and "\n" not in line
    # pyarrow's C++ errors name the errno in their text only
    pa = OSError("Error writing bytes to file. Detail: [errno 28] No space left on device")
    assert describe_os_error(pa) == ("Error writing bytes to file: no space left on the device: "
                                     "free some space or write elsewhere [ENOSPC]")
    assert describe_os_error(FileNotFoundError("x.json: no such preset file")) == "x.json: no such preset file"


def test_atomic_dir_resolves_dot_parent_and_symlinks(tmp_path, monkeypatch):
    from merge_env.io import replaceable_dir

    real = tmp_path / "real"
    real.mkdir()
    (real / "old.txt").write_text("old")
    link = tmp_path / "link"
    link.symlink_to(real)
    with atomic_dir(link) as tmp:  # the directory it points to is replaced; the link stays
        (tmp / "new.txt").write_text("new")
    assert link.is_symlink() and sorted(p.name for p in real.iterdir()) == ["new.txt"]
    with atomic_dir(real / "sub" / "..") as tmp:  # `dir/..` is dir
        (tmp / "again.txt").write_text("x")
    assert sorted(p.name for p in real.iterdir()) == ["again.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]  # no .NAME.XXXX.old
    monkeypatch.chdir(real)
    for cwd_like in (".", "..", str(tmp_path)):
        with pytest.raises(ValueError, match="is the current directory or holds it"):
            replaceable_dir(cwd_like)
    with pytest.raises(ValueError, match="is the filesystem root"):
        replaceable_dir("/")


def test_atomic_dir_puts_the_old_directory_back_when_the_swap_fails(tmp_path, monkeypatch):
    import merge_env.io as mio

    final = tmp_path / "out"
    final.mkdir()
    (final / "keep.txt").write_text("old")
    real_replace = os.replace

    def failing(src, dst):
        if str(src).endswith(".tmp"):  # the new directory's rename fails (EBUSY, ENOSPC ...)
            raise OSError(16, "Device or resource busy", str(dst))
        return real_replace(src, dst)

    monkeypatch.setattr(mio.os, "replace", failing)
    with pytest.raises(OSError), atomic_dir(final) as tmp:
        (tmp / "new.txt").write_text("new")
    assert (final / "keep.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # nothing stray


def test_remote_mkdir_is_interruptible_and_gcs_gets_a_retry_limit():
    import signal
    import threading

    from merge_env.io import GCS_RETRY_LIMIT_S, interruptible, location

    gone = threading.Event()
    ran_in, finished = [], []

    def blocked():  # a call blocked in C++ (here: waiting up to 60 s)
        ran_in.append(threading.current_thread())
        gone.wait(60)
        finished.append(True)

    # Python's own Ctrl-C handler for the test: a run started in the background of a
    # non-interactive shell (``pytest &``) inherits SIGINT ignored, and the signal would be lost
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        threading.Timer(0.2, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
        with pytest.raises(KeyboardInterrupt):
            interruptible(blocked)
    finally:
        signal.signal(signal.SIGINT, old)
    assert not finished  # Ctrl-C came while the call still blocked: it was not waited for
    assert ran_in and ran_in[0] is not threading.main_thread()
    gone.set()
    fs = location("gs://bucket/run").fs
    assert fs.__reduce__()[1][0]["retry_time_limit"].total_seconds() == GCS_RETRY_LIMIT_S
    fs = location("gs://bucket/run?retry_limit_seconds=9").fs
    assert fs.__reduce__()[1][0]["retry_time_limit"].total_seconds() == 9
def test_run_lock_refuses_another_process_and_is_reentrant_in_its_own(tmp_path):
    pytest.importorskip("fcntl")
    out = tmp_path / "run"
    other = ("import sys; from merge_env.io import run_lock\n"
             "try:\n    run_lock(sys.argv[1], '.lock', 'test').__enter__()\n"
             "except ValueError as exc:\n    print(exc); sys.exit(3)\n")  # fmt: skip
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    with run_lock(out, ".lock", "test"):
        assert (out / ".lock").is_file()
        with run_lock(out, ".lock", "test"):  # the same process takes it again
            pass
        r = subprocess.run([sys.executable, "-c", other, str(out)], capture_output=True, text=True, env=env)
        assert r.returncode == 3 and r.stdout.strip() == (
            f"{out}: another test run (or its workers) is writing here; wait for it to end or use "
            "another --out directory")
    r = subprocess.run([sys.executable, "-c", other, str(out)], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stdout + r.stderr  # released on leaving the block
