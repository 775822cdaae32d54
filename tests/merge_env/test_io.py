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
