"""Tests for ``mergebench simulate`` and ``mergebench extract``."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from eval.cli import main
from merge_env.config import Outcome
from merge_env.data.cases import read_cases
from merge_env.data.ngsim import write_ngsim

_spec = importlib.util.spec_from_file_location(
    "data_scenes", Path(__file__).parents[1] / "merge_env" / "data" / "fixtures" / "scenes.py")
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)


def _json_out(capsys):
    out = capsys.readouterr().out
    return json.loads(out[out.index("{"):])


def test_simulate_writes_cases_and_summary(tmp_path, capsys):
    pytest.importorskip("merge_env.sim.simulator")
    out = tmp_path / "sim"
    rc = main(["simulate", "--cases", "6", "--seed", "2", "--out", str(out), "--workers", "1",
               "--shard-size", "4", "--no-progress"])
    assert rc == 0
    summary = _json_out(capsys)
    assert summary["cases"] == 6 and sum(summary["by_outcome"].values()) == 6
    assert json.loads((out / "_meta" / "summary.json").read_text())["cases"] == 6
    cases = read_cases(out)
    assert len(cases) == 6 and all(c.source == "simulator" for c in cases)


def _read_both_ways(out):
    """The tracks table and the case table of a case directory, via pandas and pyarrow."""
    pd = pytest.importorskip("pandas")
    ds = pytest.importorskip("pyarrow.dataset")
    tracks = pd.read_parquet(out / "tracks")
    table = pd.read_parquet(out / "cases.parquet")
    assert ds.dataset(out / "tracks").count_rows() == len(tracks)
    assert ds.dataset(out / "cases.parquet").to_table().num_rows == len(table)
    return tracks, table


def test_simulate_directory_reads_with_pandas_and_pyarrow(tmp_path, capsys):
    pytest.importorskip("merge_env.sim.simulator")
    out = tmp_path / "sim"
    assert main(["simulate", "--cases", "20", "--out", str(out), "--no-progress"]) == 0
    summary = _json_out(capsys)
    tracks, table = _read_both_ways(out)
    cases = read_cases(out)
    assert len(table) == 20 == summary["cases"] and table.case_id.tolist() == [
        c.case_id for c in cases]
    assert (table.outcome == "yield").sum() == summary["by_outcome"]["yield"]
    assert table.merge_frame.tolist() == [c.merge_frame for c in cases]
    assert set(table.road) == {"i80"} and set(table.source) == {"simulator"}
    assert set(table.shard) == {f"tracks/{p.name}" for p in (out / "tracks").glob("*.parquet")}
    assert len(tracks) == sum(t.n_frames for c in cases for t in (*c.roles, *c.others))
    first = cases[0]
    rows = tracks[(tracks.case_id == first.case_id) & (tracks.role == "target")]
    assert rows.frame.tolist() == first.target.frames.tolist()
    assert rows.v.tolist() == first.target.v.tolist()


def test_simulate_resume_errors_are_one_line(tmp_path, capsys):
    pytest.importorskip("merge_env.sim.simulator")
    out = tmp_path / "sim"
    argv = ["simulate", "--cases", "3", "--out", str(out), "--workers", "1", "--no-progress"]
    assert main(argv) == 0
    capsys.readouterr()
    (out / "_meta" / "manifest.json").write_text("[]")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "manifest.json: malformed manifest: a JSON list" in err and "Traceback" not in err
    (out / "_meta" / "manifest.json").unlink()
    assert main(argv) == 0
    capsys.readouterr()
    shard = next((out / "tracks").glob("*.parquet"))
    shard.write_bytes(shard.read_bytes()[:100])
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert f"shard 0 (tracks/{shard.name}) damaged (100 bytes" in err
    assert len(read_cases(out)) == 3


def test_simulate_ngsim_then_extract(tmp_path, capsys):
    pytest.importorskip("merge_env.sim.simulator")
    sim = tmp_path / "ngsim"
    assert main(["simulate", "--cases", "5", "--seed", "2", "--out", str(sim), "--ngsim-format",
                 "--noise", "--workers", "1", "--no-progress"]) == 0
    capsys.readouterr()
    files = sorted(str(p) for p in sim.glob("trajectories-*.txt"))
    assert files
    ext = tmp_path / "cases"
    assert main(["extract", *files, "--out", str(ext), "--no-progress"]) == 0
    summary = _json_out(capsys)
    assert 4 <= summary["cases"] <= 5 and summary["samples"] > 0
    assert set(summary["by_outcome"]) == {"yield", "pass"}
    assert len(read_cases(ext)) == summary["cases"]
    on_disk = json.loads((ext / "_meta" / "summary.json").read_text())
    assert on_disk["per_file"][0]["file"] == files[0]
    tracks, table = _read_both_ways(ext)
    assert len(table) == summary["cases"] and set(table.road) == {"i80"}
    assert set(table.shard) == {p["shard"] for p in on_disk["per_file"]}
    assert set(tracks.case_id) == set(table.case_id)


def test_extract_of_another_site_without_location_warns(tmp_path, capsys):
    # US-101 recordings read with the default (I-80) lanes give no host: said, not silently empty
    sim = tmp_path / "ngsim"
    assert main(["simulate", "--preset", "us101_moderate", "--cases", "3", "--seed", "0", "--out",
                 str(sim), "--ngsim-format", "--workers", "1", "--no-progress"]) == 0  # fmt: skip
    capsys.readouterr()
    files = sorted(str(p) for p in sim.glob("trajectories-*.txt"))
    assert main(["extract", *files, "--out", str(tmp_path / "wrong"), "--no-progress"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["hosts"] == 0
    assert "no merging vehicle found" in err and "--location us-101" in err
    assert main(["extract", *files, "--location", "us-101", "--out", str(tmp_path / "right"),
                 "--no-progress"]) == 0  # fmt: skip
    out, err = capsys.readouterr()
    assert json.loads(out)["cases"] == 3 and "warning" not in err


def test_extract_handmade_forms(tmp_path, capsys):
    cases = [scenes.merge_case(Outcome.YIELD, i=0), scenes.merge_case(Outcome.PASS, i=1)]
    write_ngsim(cases, tmp_path / "a.txt")
    write_ngsim(cases, tmp_path / "b.csv", form="combined", location="i-80")
    out = tmp_path / "out"
    rc = main(["extract", str(tmp_path / "a.txt"), str(tmp_path / "b.csv"), "--location", "i-80",
               "--out", str(out), "--no-progress"])
    assert rc == 0
    summary = _json_out(capsys)
    # b.csv holds a.txt's recording again: its merges are duplicates, kept once (issue 24)
    assert summary["cases"] == 2 and summary["by_outcome"] == {"yield": 1, "pass": 1}
    assert summary["hosts"] == 4 and summary["skipped"] == {"duplicate_merge": 2}
    assert sorted(p.name for p in (out / "tracks").glob("*.parquet")) == [
        "cases-000-a.parquet", "cases-001-b.parquet"]
    assert len(read_cases(out)) == 2
    # an earlier flat (version-1) extract output is replaced by a case directory
    flat = tmp_path / "flat"
    flat.mkdir()
    (flat / "cases-000-a.parquet").write_bytes(b"old")
    (flat / "summary.json").write_text(json.dumps({"per_file": [], "by_outcome": {}}))
    assert main(["extract", str(tmp_path / "a.txt"), "--out", str(flat), "--no-progress"]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in flat.iterdir()) == ["_meta", "cases.parquet", "tracks"]
    assert len(read_cases(flat)) == 2


def test_extract_bad_file_writes_nothing(tmp_path, capsys):
    good = tmp_path / "good.txt"
    write_ngsim([scenes.merge_case(Outcome.YIELD)], good)
    bad = tmp_path / "bad.txt"
    bad.write_text("this is not a trajectory file\n")
    out = tmp_path / "out"
    rc = main(["extract", str(good), str(bad), "--out", str(out), "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "bad.txt: line 1: not an NGSIM" in err
    assert not out.exists()
    assert main(["extract", str(tmp_path / "nope.txt"), "--out", str(out)]) == 2
    assert "nope.txt: no such file" in capsys.readouterr().err


def test_extract_twice_into_one_out_keeps_only_the_second_run(tmp_path, capsys):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    write_ngsim([scenes.merge_case(Outcome.YIELD, i=i) for i in range(3)], a)
    write_ngsim([scenes.merge_case(Outcome.PASS)], b)
    out = tmp_path / "out"
    assert main(["extract", str(a), "--out", str(out), "--no-progress"]) == 0
    assert _json_out(capsys)["cases"] == 3
    assert main(["extract", str(b), "--out", str(out), "--no-progress"]) == 0
    assert _json_out(capsys)["cases"] == 1
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == [
        "_meta/summary.json", "cases.parquet", "tracks/cases-000-b.parquet"]
    got = read_cases(out)
    assert [c.outcome for c in got] == [Outcome.PASS]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]  # no leftovers


def test_extract_refuses_foreign_out_and_directory_file(tmp_path, capsys):
    a = tmp_path / "a.txt"
    write_ngsim([scenes.merge_case(Outcome.YIELD)], a)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.md").write_text("mine\n")
    assert main(["extract", str(a), "--out", str(busy), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"--out {busy}: directory not empty and it holds notes.md" in err
    assert [p.name for p in busy.iterdir()] == ["notes.md"]
    sim = tmp_path / "sim"  # a simulate output is no extract output
    (sim / "_meta").mkdir(parents=True)
    (sim / "_meta" / "summary.json").write_text('{"cases": 0, "format": "cases"}')
    assert main(["extract", str(a), "--out", str(sim), "--no-progress"]) == 2
    assert f"--out {sim}: directory not empty and it is no extract output" in \
        capsys.readouterr().err
    assert main(["extract", str(tmp_path), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path}: is a directory, not a trajectory file" in err
    assert "Traceback" not in err and not (tmp_path / "o").exists()


def test_extract_commonroad(tmp_path, capsys):
    pytest.importorskip("commonroad")
    from merge_env.data.commonroad import write_commonroad

    p = write_commonroad(scenes.merge_case(Outcome.PASS), tmp_path / "scene.xml")
    assert main(["extract", str(p), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    assert _json_out(capsys)["by_outcome"] == {"yield": 0, "pass": 1}


def test_noise_needs_ngsim_format(tmp_path, capsys):
    rc = main(["simulate", "--cases", "1", "--out", str(tmp_path), "--noise"])
    assert rc == 2 and "--noise applies to --ngsim-format" in capsys.readouterr().err
