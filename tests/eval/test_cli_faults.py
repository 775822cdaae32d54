"""Every command on a full disk and on a read-only target: one line naming the output, exit 2,
no traceback, nothing left behind (issue 25). The CLI runs in-process (``main``): a full disk
is a file-size limit (``RLIMIT_FSIZE``, so writes fail with EFBIG as on a full tmpfs; Python
ignores SIGXFSZ), a read-only target patches the writers' system calls to fail with EROFS (the
tests run as root, for whom ``chmod`` makes nothing read-only)."""

from __future__ import annotations

import builtins
import contextlib
import errno
import os
import pathlib
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

import merge_env.io as mio
from eval.cli import main
from merge_env.data.synthetic import generate

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def ngsim_file(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("ngsim")
    generate(2, 0, d, ngsim_format=True, workers=1, progress=False)
    return d / "trajectories-00000.txt"


def _commands(data: Path, ngsim: Path, out: Path) -> dict[str, list[str]]:
    d = str(data)
    return {
        "simulate": ["simulate", "--cases", "2", "--out", f"{out}/sim", "--workers", "1"],
        "extract": ["extract", str(ngsim), "--out", f"{out}/ex"],
        "train": ["train", "--predictor", "cv", "--data", d, "--out", f"{out}/m.npz"],
        "evaluate": ["evaluate", "--predictor", "uniform", "cv", "--data", d, "--out",
                     f"{out}/r.json", "--bootstrap", "0"],
        "bench": ["bench", "--data", d, "--predictors", "uniform", "--bootstrap", "10",
                  "--out", f"{out}/b"],
        "closed-loop": ["closed-loop", "--planner", "gap", "--predictor", "uniform",
                        "--episodes", "1", "--train-cases", "2", "--out", f"{out}/cl"],
        "render": ["render", f"{d}/cases.parquet", "--out", f"{out}/r.gif", "--step", "20"],
        "stats": ["stats", d, "--out", f"{out}/s.json", "--no-plots"],
        "calibrate": ["calibrate", "--targets", "ngsim_i80", "--trials", "1", "--cases", "10",
                      "--out", f"{out}/p.json"],
    }


NO_PROGRESS = {"render", "stats"}  # the commands without a progress bar
# what may stay: the lock of a resumable simulate run (a rerun resumes or starts over there)
ALLOWED = {"simulate": {"sim/_meta/.lock"}, "calibrate": {"p.db.lock"}, "closed-loop": {"cl/.lock"}}  # run locks


def _left(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


@contextlib.contextmanager
def full_disk(max_bytes: int = 200):
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (max_bytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))


def _run(argv: list[str], name: str) -> int:
    return main([*argv, *([] if name in NO_PROGRESS else ["--no-progress"])])


@pytest.mark.parametrize("name", list(_commands(Path(), Path(), Path())))
def test_full_disk_is_one_line_exit_2_and_nothing_left(name, data_dir, ngsim_file, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    argv = _commands(data_dir, ngsim_file, out)[name]
    with full_disk():
        rc = _run(argv, name)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert err and err[-1].startswith(f"mergebench {name}: error: ") and "Traceback" not in "\n".join(err)
    # names the output and the cause (SQLite reports a full disk as a "disk I/O error")
    cause = "cannot be written (disk I/O error)" if name == "calibrate" else "[EFBIG]"
    assert cause in err[-1] and str(out) in err[-1]
    assert _left(out) <= ALLOWED.get(name, set())  # no 0-byte p.db, decisions.jsonl, *.tmp.gif


@contextlib.contextmanager
def read_only(root: Path):
    """Writes under ``root`` fail as on a read-only mount (the Python-level system calls that
    create files and directories; what already exists stays readable)."""
    root_s = str(root)

    def inside(p) -> bool:
        return p is not None and os.path.abspath(os.fspath(p)).startswith(root_s)

    def erofs(p):
        return OSError(errno.EROFS, os.strerror(errno.EROFS), os.fspath(p))

    real = {"mkstemp": tempfile.mkstemp, "mkdtemp": tempfile.mkdtemp, "open": builtins.open,
            "mkdir": pathlib.Path.mkdir, "loc_mkdir": mio.Location.mkdir, "os_mkdir": os.mkdir}

    def mkstemp(*a, dir=None, **kw):
        if inside(dir):
            raise erofs(dir)
        return real["mkstemp"](*a, dir=dir, **kw)

    def mkdtemp(*a, dir=None, **kw):
        if inside(dir):
            raise erofs(dir)
        return real["mkdtemp"](*a, dir=dir, **kw)

    def open_(file, mode="r", *a, **kw):
        if isinstance(file, (str, os.PathLike)) and inside(file) and set(mode) & set("wax+"):
            raise erofs(file)
        return real["open"](file, mode, *a, **kw)

    def mkdir(self, *a, **kw):
        if inside(self) and not self.is_dir():
            raise erofs(self)
        return real["mkdir"](self, *a, **kw)

    def loc_mkdir(self):
        if self.local is not None and inside(self.local) and not self.local.is_dir():
            raise erofs(self.local)
        return real["loc_mkdir"](self)

    def os_mkdir(p, *a, **kw):
        if inside(p):
            raise erofs(p)
        return real["os_mkdir"](p, *a, **kw)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tempfile, "mkstemp", mkstemp)
        mp.setattr(tempfile, "mkdtemp", mkdtemp)
        mp.setattr(builtins, "open", open_)
        mp.setattr(pathlib.Path, "mkdir", mkdir)
        mp.setattr(mio.Location, "mkdir", loc_mkdir)
        mp.setattr(os, "mkdir", os_mkdir)
        yield


@pytest.mark.parametrize("name", list(_commands(Path(), Path(), Path())))
def test_read_only_target_is_one_line_exit_2_and_nothing_written(name, data_dir, ngsim_file, tmp_path, capsys):
    out = tmp_path / "ro"
    out.mkdir()
    argv = _commands(data_dir, ngsim_file, out)[name]
    if name == "calibrate":  # SQLite (C) creates its file unseen by the patch: keep it elsewhere
        argv += ["--storage", f"sqlite:///{tmp_path / 'study.db'}"]
    with read_only(out):
        rc = _run(argv, name)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert err[-1].startswith(f"mergebench {name}: error: ") and "Traceback" not in "\n".join(err)
    assert "read-only filesystem" in err[-1] and "[EROFS]" in err[-1] and str(out) in err[-1]
    assert _left(out) == set()


def test_stats_into_a_closed_pipe_is_quiet(data_dir, tmp_path):
    """``mergebench stats DIR | head``: the reader is gone before the table is printed. No
    BrokenPipeError traceback; the status of a tool that SIGPIPE ended (141)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "eval.cli", "stats", str(data_dir), "--out", str(tmp_path / "s.json"),
           "--no-plots"]  # fmt: skip
    r, w = os.pipe()
    os.close(r)  # the reader has gone: every write to stdout fails with EPIPE
    try:
        p = subprocess.run(cmd, stdout=w, stderr=subprocess.PIPE, env=env, timeout=300)
    finally:
        os.close(w)
    err = p.stderr.decode()
    assert "Traceback" not in err and "BrokenPipe" not in err and err.strip() == ""
    assert p.returncode == 141
    assert (tmp_path / "s.json").is_file()  # the work itself was done


def test_extract_out_on_a_symlink_dot_and_parent_forms(ngsim_file, tmp_path, monkeypatch, capsys):
    real = tmp_path / "cases"
    assert main(["extract", str(ngsim_file), "--out", str(real), "--no-progress"]) == 0
    # stats' default output inside the case directory does not stop a re-extract there
    assert main(["stats", str(real), "--no-plots"]) == 0 and (real / "stats.json").is_file()
    link = tmp_path / "link"
    link.symlink_to(real)
    assert main(["extract", str(ngsim_file), "--out", str(link), "--no-progress"]) == 0
    assert link.is_symlink() and (real / "cases.parquet").is_file()
    assert main(["extract", str(ngsim_file), "--out", str(real / "tracks" / ".."), "--no-progress"]) == 0
    monkeypatch.chdir(real)
    capsys.readouterr()
    assert main(["extract", str(ngsim_file), "--out", ".", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is the current directory or holds it" in err[0]
    strays = [p for p in tmp_path.rglob(".*") if p.name.endswith((".old", ".tmp"))]
    assert strays == []  # no .NAME.XXXX.old left anywhere (one was inside tracks/)
