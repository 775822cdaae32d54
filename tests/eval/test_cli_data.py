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
    assert json.loads((out / "summary.json").read_text())["cases"] == 6
    cases = read_cases(out)
    assert len(cases) == 6 and all(c.source == "simulator" for c in cases)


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
    on_disk = json.loads((ext / "summary.json").read_text())
    assert on_disk["per_file"][0]["file"] == files[0]


def test_extract_handmade_forms(tmp_path, capsys):
    cases = [scenes.merge_case(Outcome.YIELD, i=0), scenes.merge_case(Outcome.PASS, i=1)]
    write_ngsim(cases, tmp_path / "a.txt")
    write_ngsim(cases, tmp_path / "b.csv", form="combined", location="i-80")
    out = tmp_path / "out"
    rc = main(["extract", str(tmp_path / "a.txt"), str(tmp_path / "b.csv"), "--location", "i-80",
               "--out", str(out), "--no-progress"])
    assert rc == 0
    summary = _json_out(capsys)
    assert summary["cases"] == 4 and summary["by_outcome"] == {"yield": 2, "pass": 2}
    assert sorted(p.name for p in out.glob("*.parquet")) == ["cases-000-a.parquet",
                                                             "cases-001-b.parquet"]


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
    assert sorted(p.name for p in out.iterdir()) == ["cases-000-b.parquet", "summary.json"]
    got = [c for p in out.glob("*.parquet") for c in read_cases(p)]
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
