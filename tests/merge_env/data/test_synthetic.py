"""Tests for the synthetic generator (seeded, sharded, resumable)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time as _t
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("merge_env.sim.simulator")

from merge_env.data import synthetic
from merge_env.data.cases import read_cases, write_case_dir, write_cases
from merge_env.data.extract import extract_cases
from merge_env.data.ngsim import NgsimNoise, read_ngsim

N, SHARD = 12, 5


@pytest.fixture(scope="module")
def reference():
    return synthetic.generate_cases(N, seed=3, shard_size=SHARD)


def test_generate_cases_is_seeded(reference):
    again = synthetic.generate_cases(N, seed=3, shard_size=SHARD)
    assert len(reference) == N
    assert all(a.equals(b) for a, b in zip(reference, again))
    other = synthetic.generate_cases(3, seed=4, shard_size=SHARD)
    assert {c.case_id for c in other}.isdisjoint({c.case_id for c in reference})
    seeds = synthetic.scenario_seeds(3, 0, 2 * SHARD)
    assert np.all(seeds >= 0) and len(set(seeds.tolist())) == 2 * SHARD
    assert reference[0].meta["seed"] == int(seeds[0]) or reference[0].meta["seed"] in seeds


def test_generate_pool_matches_in_memory(tmp_path, reference):
    summary = synthetic.generate(N, 3, tmp_path, workers=2, shard_size=SHARD, progress=False)
    got = read_cases(tmp_path)
    assert len(got) == N
    assert all(a.equals(b) for a, b in zip(reference, got))
    assert summary["cases"] == N
    assert sum(summary["by_outcome"].values()) == N
    assert summary["by_outcome"] == {
        o: sum(c.outcome.value == o for c in reference) for o in ("yield", "pass")}
    on_disk = json.loads((tmp_path / synthetic.SUMMARY).read_text())
    assert on_disk["cases"] == N and on_disk["skipped"] == summary["skipped"]
    assert summary["attempts"] >= N
    names = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file())
    assert names == ["_meta/.lock", "_meta/manifest.json", "_meta/summary.json", "cases.parquet",
                     "tracks/cases-00000.parquet", "tracks/cases-00001.parquet",
                     "tracks/cases-00002.parquet"]


def test_resume_after_interruption(tmp_path, reference, monkeypatch):
    real = synthetic._shard_job
    calls = []
    interrupted = []

    def flaky(*args):
        shard = args[2]
        calls.append(shard)
        if shard == 2 and not interrupted:
            interrupted.append(shard)
            raise KeyboardInterrupt  # as if the user pressed Ctrl-C during shard 2
        return real(*args)

    monkeypatch.setattr(synthetic, "_shard_job", flaky)
    with pytest.raises(KeyboardInterrupt):
        synthetic.generate(N, 3, tmp_path, workers=1, shard_size=SHARD, progress=False)
    files = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file())
    assert files == ["_meta/.lock", "_meta/manifest.json", "tracks/cases-00000.parquet",
                     "tracks/cases-00001.parquet"]
    manifest = json.loads((tmp_path / synthetic.MANIFEST).read_text())
    assert sorted(manifest["shards"]) == ["0", "1"] and not manifest["complete"]
    with pytest.raises(FileNotFoundError, match="unfinished"):  # no case table yet
        read_cases(tmp_path)
    mtime = (tmp_path / "tracks" / "cases-00000.parquet").stat().st_mtime_ns
    kept = manifest["shards"]["0"]["cases"] + manifest["shards"]["1"]["cases"]
    calls.clear()
    summary = synthetic.generate(N, 3, tmp_path, workers=1, shard_size=SHARD, progress=False)
    assert 0 not in calls and 1 not in calls  # finished shards kept
    # the rate counts only what this run simulated (issue 24: a resume reported 81,225
    # cases/min for a run that simulated nothing)
    assert summary["cases"] == N and summary["cases_simulated"] == N - kept > 0
    again = synthetic.generate(N, 3, tmp_path, workers=1, shard_size=SHARD, progress=False)
    assert again["cases_simulated"] == 0 and again["cases_per_minute"] is None
    assert (tmp_path / "tracks" / "cases-00000.parquet").stat().st_mtime_ns == mtime
    got = read_cases(tmp_path)
    assert all(a.equals(b) for a, b in zip(reference, got)) and len(got) == N


def test_other_parameters_refused(tmp_path):
    synthetic.generate(2, 3, tmp_path, workers=1, shard_size=SHARD, progress=False)
    with pytest.raises(ValueError, match=r"other parameters.*seed"):
        synthetic.generate(2, 4, tmp_path, workers=1, shard_size=SHARD, progress=False)
    with pytest.raises(ValueError, match="n_cases"):
        synthetic.generate(-1, 3, tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match="unknown preset"):
        synthetic.generate(1, 3, tmp_path / "y", preset="nope", progress=False)


def test_ngsim_format_end_to_end(tmp_path, reference):
    summary = synthetic.generate(N, 3, tmp_path, ngsim_format=True, noise=NgsimNoise(0.1, 0.05),
                                 workers=1, shard_size=SHARD, progress=False)
    files = [tmp_path / f for f in summary["shards"]]
    assert all(f.suffix == ".txt" and f.exists() for f in files)
    got = []
    for f in files:
        cases, _ = extract_cases(read_ngsim(f))
        got.extend(cases)
    assert N - 2 <= len(got) <= N  # a well-posed simulator case is extracted again
    ref_out = {c.outcome for c in reference}
    assert {c.outcome for c in got} <= ref_out


# ----------------------------------------------------------------------------- determinism, resume
def _files(d):
    """``{relative path: bytes}`` of a run's files, without the summary (timings) and lock."""
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file() and p.name not in ("summary.json", ".lock")}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished run (3 shards) and its files."""
    d = tmp_path_factory.mktemp("finished")
    synthetic.generate(N, 3, d, workers=2, shard_size=SHARD, progress=False)
    return d, _files(d)


def test_same_command_same_bytes(tmp_path, finished):
    d, ref = finished
    synthetic.generate(N, 3, tmp_path, workers=2, shard_size=SHARD, progress=False)
    assert _files(tmp_path) == ref
    manifest = json.loads(ref["_meta/manifest.json"])
    assert "seconds" not in json.dumps(manifest) and manifest["complete"]
    rec = manifest["shards"]["1"]
    assert rec["file"] == "tracks/cases-00001.parquet"
    assert rec["bytes"] == len(ref[rec["file"]])
    assert rec["sha256"] == hashlib.sha256(ref[rec["file"]]).hexdigest()
    assert "seconds" in json.loads((d / synthetic.SUMMARY).read_text())


def _truncate(p):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _flip(p):
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0xFF
    p.write_bytes(bytes(b))


@pytest.mark.parametrize(("damage", "problem"), [
    (_truncate, r"damaged \(\d+ bytes, the manifest says \d+\)"),
    (_flip, r"damaged \(sha256 differs from the manifest\)"),
    (lambda p: p.unlink(), r"missing"),
])
def test_resume_regenerates_damaged_shards(tmp_path, finished, reference, damage, problem):
    src, ref = finished
    shutil.copytree(src, tmp_path / "run")
    run = tmp_path / "run"
    damage(run / "tracks" / "cases-00001.parquet")
    lines = []
    summary = synthetic.generate(N, 3, run, workers=1, shard_size=SHARD, progress=False,
                                 log=lines.append)
    assert len(lines) == 1
    assert re.fullmatch(r"simulate: shard 1 \(tracks/cases-00001\.parquet\) " + problem
                        + r"; simulating it again", lines[0])
    assert summary["cases"] == N and _files(run) == ref
    assert all(a.equals(b) for a, b in zip(reference, read_cases(run)))


def test_resume_removes_files_the_manifest_does_not_know(tmp_path, finished):
    src, ref = finished
    shutil.copytree(src, tmp_path / "run")
    run = tmp_path / "run"
    shutil.copy(run / "tracks" / "cases-00000.parquet", run / "tracks" / "cases-00007.parquet")
    (run / "tracks" / ".cases-00003.parquet.x1y2.tmp").write_bytes(b"half")
    synthetic.generate(N, 3, run, workers=1, shard_size=SHARD, progress=False)
    assert _files(run) == ref and len(read_cases(run)) == N


@pytest.mark.parametrize(("text", "message"), [
    ("[]", r"malformed manifest: a JSON list, not an object"),
    ('{"format": "mergebench-synthetic", "version": 2, "shards": {}, "complete": false}',
     r"malformed manifest: no 'params' object"),
    ("{not json", r"unreadable manifest \(Expecting property name"),
    ('{"format": "mergebench-synthetic", "version": 1}', r"malformed manifest: version 1"),
    ("SHARD_NO_SHA", r"malformed manifest: shards\['0'\]: missing or ill-typed sha256"),
    ("SHARD_ESCAPE", r"malformed manifest: shards\['0'\]\.file is '\.\./x\.parquet'"),
])
def test_malformed_manifest_is_a_clear_error(tmp_path, finished, text, message):
    src, _ = finished
    shutil.copytree(src, tmp_path / "run")
    mpath = tmp_path / "run" / synthetic.MANIFEST
    if text.startswith("SHARD_"):
        m = json.loads(mpath.read_text())
        if text == "SHARD_NO_SHA":
            del m["shards"]["0"]["sha256"]
        else:
            m["shards"]["0"]["file"] = "../x.parquet"
        text = json.dumps(m)
    mpath.write_text(text)
    with pytest.raises(ValueError, match=re.escape(str(mpath)) + ": " + message):
        synthetic.generate(N, 3, tmp_path / "run", workers=1, shard_size=SHARD, progress=False)


def test_version_1_run_and_locked_directory_refused(tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    (old / "manifest.json").write_text('{"format": "mergebench-synthetic", "version": 1}')
    with pytest.raises(ValueError, match=r"version-1 layout"):
        synthetic.generate(2, 3, old, workers=1, shard_size=SHARD, progress=False)
    fcntl = pytest.importorskip("fcntl")
    busy = tmp_path / "busy"
    (busy / "_meta").mkdir(parents=True)
    with open(busy / synthetic.LOCK, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        with pytest.raises(ValueError, match=r"another simulate run \(or its workers\)"):
            synthetic.generate(2, 3, busy, workers=1, shard_size=SHARD, progress=False)
    assert synthetic.generate(2, 3, busy, workers=1, shard_size=SHARD, progress=False)["cases"] == 2


def test_directory_of_other_shards_refused(tmp_path, reference):
    write_case_dir(tmp_path / "ext", {"cases-000-a.parquet": reference[:1]})
    write_cases(reference[:1], tmp_path / "flat" / "mine.parquet")
    for d, name in ((tmp_path / "ext", "tracks/cases-000-a.parquet"),
                    (tmp_path / "flat", "mine.parquet")):
        with pytest.raises(ValueError, match=rf"holds case shards of another kind of run \({name}"):
            synthetic.generate(2, 3, d, workers=1, shard_size=SHARD, progress=False)
    assert [c.case_id for c in read_cases(tmp_path / "ext")] == [reference[0].case_id]


# ----------------------------------------------------------------------------- kill -9
def _proc_stat(pid):
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()
    return fields[0], int(fields[1])  # state, ppid


def _children(pid):
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            st = _proc_stat(d.name)
            if st is not None and st[1] == pid:
                out.append(int(d.name))
    return out


def _running(pid):
    st = _proc_stat(pid)
    return st is not None and st[0] not in ("Z", "X")


def _snapshot(d):
    return {p.relative_to(d).as_posix(): p.stat().st_size for p in d.rglob("*") if p.is_file()}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_of_simulate_ends_its_workers(tmp_path):
    root = Path(__file__).resolve().parents[3]
    env = {**os.environ,
           "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "eval.cli", "simulate", "--cases", "100000", "--workers", "2",
         "--shard-size", "10", "--out", str(out), "--no-progress"],
        cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = _t.monotonic() + 120
        kids = []
        while _t.monotonic() < deadline and proc.poll() is None:
            kids = _children(proc.pid)
            if len(kids) >= 2 and list(out.glob("tracks/cases-*.parquet")):
                break
            _t.sleep(0.05)
        assert proc.poll() is None and len(kids) >= 2, "simulate did not start its workers"
    finally:
        proc.kill()  # SIGKILL: no clean-up in the parent
        proc.wait()
    deadline = _t.monotonic() + 10
    while any(_running(k) for k in kids) and _t.monotonic() < deadline:
        _t.sleep(0.05)
    alive = [k for k in kids if _running(k)]
    for k in alive:  # do not leave them behind if the test fails
        os.kill(k, signal.SIGKILL)
    assert alive == [], "workers outlived their parent"
    before = _snapshot(out)
    _t.sleep(1.5)
    assert _snapshot(out) == before


def test_an_unlucky_first_shard_asks_for_a_few_shards_not_a_billion(tmp_path):
    """Seed 5's first attempt is a rejected scenario (with the round-4 ``i80_congested``; seed 20's
    was before): a success rate of 0 after one shard made the run list ~1e9 shards (MemoryError;
    issue 25)."""
    s = synthetic.generate(1, 5, tmp_path / "run", shard_size=1, workers=1, progress=False)
    assert s["cases"] == 1 and s["attempts"] == 2 and s["skipped"] == {"ambiguous_target": 1}


def test_a_preset_that_never_gives_a_case_stops_after_the_no_case_limit(tmp_path, monkeypatch):
    import merge_env.sim.simulator as simulator

    calls: list[int] = []

    def nothing(seeds, **kw):
        calls.append(len(seeds))
        return [], {"no_merge": len(seeds)}

    monkeypatch.setattr(simulator, "simulate_cases", nothing)
    with pytest.raises(ValueError, match=r"no case in 40 attempts in a row \(skipped: no_merge 40\)"):
        synthetic.generate(5, 0, tmp_path / "run", shard_size=2, workers=1, progress=False)
    assert sum(calls) == synthetic.no_case_limit(2) == 40  # then it stops
    with pytest.raises(ValueError, match="no case in 20 attempts"):
        synthetic.generate_cases(5, 0, shard_size=1)


def test_workers_are_capped_at_the_shards_of_the_run(tmp_path, monkeypatch):
    """``--workers 1000`` for a one-shard job forked 1,001 processes (issue 25)."""
    seen = []
    real = synthetic.task_pool

    def spy(cfg, **kw):
        seen.append(cfg.workers)
        return real(cfg, **kw)

    monkeypatch.setattr(synthetic, "task_pool", spy)
    synthetic.generate(2, 0, tmp_path / "run", shard_size=10, workers=200, progress=False)
    assert seen == [1]  # one shard: in this process


def test_user_files_in_a_directory_without_a_manifest_are_never_touched(tmp_path):
    run = tmp_path / "mine"
    run.mkdir()
    (run / "trajectories-00007.txt").write_text("my recording\n")
    (run / ".trajectories-00001.txt.backup").write_text("my backup\n")
    with pytest.raises(ValueError, match=r"holds trajectories-00007.txt but is no simulate run \(no _meta/\)"):
        synthetic.generate(2, 0, run, ngsim_format=True, workers=1, progress=False)
    assert sorted(p.name for p in run.iterdir()) == [".trajectories-00001.txt.backup",
                                                     "trajectories-00007.txt"]
    # a backup beside a real run survives the run's clean-up too (only atomic_path's *.tmp go)
    other = tmp_path / "run"
    other.mkdir()
    (other / ".trajectories-00000.txt.backup").write_text("keep\n")
    synthetic.generate(2, 0, other, ngsim_format=True, workers=1, progress=False)
    assert (other / ".trajectories-00000.txt.backup").read_text() == "keep\n"


def test_an_unreachable_ray_cluster_fails_before_meta_is_made(tmp_path):
    from merge_env.backends import BackendConfig, BackendError

    out = tmp_path / "run"
    with pytest.raises(BackendError):  # Ray missing, or nothing answers on the address
        synthetic.generate(2, 0, out, workers=1, progress=False,
                           backend=BackendConfig(kind="ray", address="127.0.0.1:1"))
    assert not out.exists()
