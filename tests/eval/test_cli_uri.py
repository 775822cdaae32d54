"""``--out`` (and ``--data``) as URIs: the long commands write through ``merge_env.io``'s
filesystem layer, with the same files as with plain paths (issue 15).

``file://`` URIs are the local filesystem reached through pyarrow's URI parsing; ``memory://``
(fsspec's in-process store wrapped as ``pyarrow.fs.PyFileSystem``) proves the code path is not
local-only: it has no local path, so every write, listing, read and resume goes through
``pyarrow.fs``.
"""

from __future__ import annotations

import json
import signal
import uuid
from pathlib import Path

import pytest

from eval.cli import main

REPO = Path(__file__).resolve().parents[2]
SIM = ["simulate", "--cases", "30", "--seed", "5", "--shard-size", "10", "--no-progress"]


def _files(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` but the timings and the lock, by relative path."""
    files = {p.relative_to(root).as_posix(): p for p in sorted(root.rglob("*")) if p.is_file()}
    return {rel: p.read_bytes() for rel, p in files.items()
            if rel != "_meta/summary.json" and p.name != ".lock"}


@pytest.fixture
def memfs():
    """fsspec's memory filesystem and a fresh root in it (removed after the test)."""
    fsspec = pytest.importorskip("fsspec", reason="fsspec (dev extra) is not installed")
    fs = fsspec.filesystem("memory")
    root = f"/mergebench-{uuid.uuid4().hex[:8]}"
    yield fs, root
    if fs.exists(root):
        fs.rm(root, recursive=True)


def _mem_files(fs, root: str) -> dict[str, bytes]:
    return {f[len(root) + 1:]: fs.cat_file(f) for f in sorted(fs.find(root))
            if not f.endswith("/_meta/summary.json") and not f.endswith("/.lock")}


@pytest.fixture(scope="module")
def plain_sim(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plain") / "sim"
    assert main([*SIM, "--out", str(out), "--workers", "1"]) == 0
    return out


def test_simulate_file_uri_gives_the_plain_path_files(plain_sim, tmp_path) -> None:
    out = tmp_path / "uri"
    assert main([*SIM, "--out", out.as_uri(), "--workers", "2"]) == 0
    ref = _files(plain_sim)
    assert len(ref) >= 5 and _files(out) == ref  # shards, case table, manifest, byte for byte
    assert not [p for p in out.rglob(".*") if p.name != ".lock"]  # no temporary file left


def test_simulate_on_a_non_local_filesystem(plain_sim, memfs) -> None:
    fs, root = memfs
    assert main([*SIM, "--out", f"memory://{root}/sim", "--workers", "1"]) == 0
    got = _mem_files(fs, f"{root}/sim")
    ref = _files(plain_sim)
    assert got == ref
    assert json.loads(fs.cat_file(f"{root}/sim/_meta/summary.json"))["cases"] == 30
    # the run there is complete: the same command verifies every shard and simulates none
    assert main([*SIM, "--out", f"memory://{root}/sim", "--workers", "1"]) == 0
    assert _mem_files(fs, f"{root}/sim") == ref


def test_simulate_resume_on_a_non_local_filesystem(plain_sim, memfs, capsys) -> None:
    fs, root = memfs
    d = f"{root}/sim"
    assert main([*SIM, "--out", f"memory://{d}", "--workers", "1"]) == 0
    # an interrupted run: the case table not yet written, one shard damaged, one missing
    fs.rm(f"{d}/cases.parquet")
    fs.pipe_file(f"{d}/tracks/cases-00001.parquet", b"garbage")
    fs.rm(f"{d}/tracks/cases-00002.parquet")
    for stale in ("_meta/.manifest.json.1a2b.tmp", ".cases.parquet.3c4d.tmp",
                  "tracks/.cases-00002.parquet.5e6f.tmp"):  # a killed run's temporaries
        fs.pipe_file(f"{d}/{stale}", b"half")
    capsys.readouterr()
    assert main([*SIM, "--out", f"memory://{d}", "--workers", "1"]) == 0
    err = capsys.readouterr().err
    assert "shard 1 (tracks/cases-00001.parquet) damaged" in err
    assert "shard 2 (tracks/cases-00002.parquet) missing" in err
    assert _mem_files(fs, d) == _files(plain_sim)  # the temporaries are gone too


def _shards_recorded(manifest: Path) -> int:
    try:
        return len(json.loads(manifest.read_text())["shards"])
    except (OSError, ValueError):
        return 0


@pytest.mark.hang_guard(300)
def test_simulate_killed_then_resumed_on_a_file_uri(tmp_path, kill_cli_when) -> None:
    args = ["simulate", "--cases", "300", "--seed", "2", "--shard-size", "10", "--workers", "1",
            "--no-progress"]
    ref, run = tmp_path / "ref", tmp_path / "run"
    assert main([*args, "--out", str(ref)]) == 0
    manifest = run / "_meta" / "manifest.json"
    rc = kill_cli_when([*args, "--out", run.as_uri()], lambda: _shards_recorded(manifest) >= 3)
    assert rc == -signal.SIGKILL
    done = _shards_recorded(manifest)
    assert 3 <= done < len(json.loads((ref / "_meta/manifest.json").read_text())["shards"])
    assert not (run / "cases.parquet").exists()
    assert main([*args, "--out", run.as_uri()]) == 0
    got, want = _files(run), _files(ref)
    assert sorted(got) == sorted(want)
    assert [k for k in want if got[k] != want[k]] == []


def test_evaluate_reads_and_writes_uris(plain_sim, tmp_path, memfs) -> None:
    fs, root = memfs
    common = ["evaluate", "--predictor", "uniform", "cv", "--bootstrap", "50", "--no-progress"]
    assert main([*common, "--data", str(plain_sim), "--out", str(tmp_path / "plain.json")]) == 0
    assert main([*common, "--data", plain_sim.as_uri(),
                 "--out", (tmp_path / "uri.json").as_uri()]) == 0
    plain = json.loads((tmp_path / "plain.json").read_text())
    uri = json.loads((tmp_path / "uri.json").read_text())
    assert uri["data"].pop("source") == plain_sim.as_uri()
    plain["data"].pop("source")
    assert uri == plain
    # cases copied to the memory filesystem are read back through it
    for rel, data in _files(plain_sim).items():
        fs.pipe_file(f"{root}/cases/{rel}", data)
    assert main([*common, "--data", f"memory://{root}/cases",
                 "--out", f"memory://{root}/results.json"]) == 0
    mem = json.loads(fs.cat_file(f"{root}/results.json"))
    mem["data"].pop("source")
    assert mem == plain


def test_closed_loop_on_a_non_local_filesystem_and_resume(tmp_path, memfs) -> None:
    fs, root = memfs
    common = ["closed-loop", "--planner", "gap", "--predictor", "uniform", "--seed", "2",
              "--no-progress"]
    assert main([*common, "--episodes", "3", "--out", str(tmp_path / "plain")]) == 0
    d = f"{root}/cl"
    assert main([*common, "--episodes", "3", "--out", f"memory://{d}"]) == 0
    for name in ("decisions.jsonl", "summary.json", "summary.md", "decisions.parquet",
                 "episodes.parquet"):
        assert fs.cat_file(f"{d}/{name}") == (tmp_path / "plain" / name).read_bytes(), name
    # a run stopped after its first episode (the uploaded log cut there) is resumed
    log = fs.cat_file(f"{d}/decisions.jsonl")
    first_end = log.index(b'"record":"episode"')
    fs.pipe_file(f"{d}/decisions.jsonl", log[:log.index(b"\n", first_end) + 1] + b'{"rec')
    fs.rm(f"{d}/summary.json")
    assert main([*common, "--episodes", "3", "--out", f"memory://{d}"]) == 2  # needs --resume
    assert main([*common, "--episodes", "3", "--out", f"memory://{d}", "--resume"]) == 0
    assert fs.cat_file(f"{d}/decisions.jsonl") == (tmp_path / "plain/decisions.jsonl").read_bytes()
    assert fs.cat_file(f"{d}/summary.json") == (tmp_path / "plain/summary.json").read_bytes()


def test_bench_writes_to_a_uri(plain_sim, tmp_path) -> None:
    common = ["bench", "--data", str(plain_sim), "--predictors", "uniform", "--bootstrap", "20",
              "--no-progress"]
    assert main([*common, "--out", str(tmp_path / "plain")]) == 0
    assert main([*common, "--out", (tmp_path / "uri").as_uri()]) == 0
    names = {p.name for p in (tmp_path / "plain").iterdir()}
    assert {"results.json", "table.md", "report.html", "stats.json"} <= names
    assert names == {p.name for p in (tmp_path / "uri").iterdir()}  # no temporary file left
    for name in names - {"timings.json"}:  # results, tables, plots, report.html
        assert (tmp_path / "uri" / name).read_bytes() == (tmp_path / "plain" / name).read_bytes()


def test_unknown_scheme_is_one_line_exit_2(tmp_path, capsys) -> None:
    assert main([*SIM, "--out", "nosuchfs://bucket/run"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "nosuchfs://bucket/run: unknown filesystem scheme 'nosuchfs'" in err


@pytest.mark.hang_guard(120)
def test_unreachable_bucket_is_one_line_exit_2(monkeypatch, capsys) -> None:
    pytest.importorskip("pyarrow.fs").S3FileSystem  # noqa: B018 (pyarrow built with S3)
    monkeypatch.setenv("AWS_EC2_METADATA_DISABLED", "true")
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", "test")
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "test")
    # nothing listens on port 9 of this machine: the bucket cannot be reached (no network used)
    uri = "s3://mergebench-test/run?endpoint_override=127.0.0.1:9&scheme=http&region=us-east-1"
    assert main([*SIM, "--out", uri]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err
    assert "s3://mergebench-test/run: cannot create or reach this directory" in err


def test_stats_of_a_case_directory_on_a_non_local_filesystem(plain_sim, tmp_path, memfs) -> None:
    fs, root = memfs
    for rel, data in _files(plain_sim).items():
        fs.pipe_file(f"{root}/cases/{rel}", data)
    assert main(["stats", str(plain_sim), "--out", str(tmp_path / "s.json"), "--no-plots"]) == 0
    assert main(["stats", f"memory://{root}/cases", "--no-plots"]) == 0  # DIR/stats.json
    plain = json.loads((tmp_path / "s.json").read_text())
    mem = json.loads(fs.cat_file(f"{root}/cases/stats.json"))
    assert mem["quantities"] == plain["quantities"] and mem["n_cases"] == 30
    assert fs.exists(f"{root}/cases/stats.md")


def test_calibrate_writes_its_preset_to_a_uri(tmp_path, memfs, capsys) -> None:
    fs, root = memfs
    targets = tmp_path / "t.json"
    targets.write_text(json.dumps({"source": "hand", "quantities": {"merger_speed": {"p50": 5.0}}}))
    args = ["calibrate", "--preset", "i80_congested", "--targets", str(targets), "--trials", "2",
            "--cases", "20", "--no-progress", "--out", f"memory://{root}/cal/p.json"]
    assert main(args) == 2  # the SQLite study cannot live in memory://
    assert "give --storage" in capsys.readouterr().err
    assert main([*args, "--storage", f"sqlite:///{tmp_path / 'study.db'}"]) == 0
    doc = json.loads(fs.cat_file(f"{root}/cal/p.json"))
    assert doc["calibration"]["trials"] == 2 and doc["calibration"]["targets"] == "hand"
    assert b"| merger_speed | p50 | 5 |" in fs.cat_file(f"{root}/cal/p.md")


def test_extract_needs_a_local_out(tmp_path, capsys) -> None:
    raw = tmp_path / "t.txt"
    raw.write_text("")
    assert main(["extract", str(raw), "--out", "memory://x/cases", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("must be on the local filesystem (or a shared mount)") and "\n" not in err
