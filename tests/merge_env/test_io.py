import json
import os
import stat

import pytest

from merge_env.io import atomic_dir, atomic_path, atomic_write_json, atomic_write_text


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
