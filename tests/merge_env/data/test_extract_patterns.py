"""Scripted merge patterns (fixtures/patterns.py) through ``mergebench extract``, every file form,
with NGSIM-like noise: each host gives its expected target, outcome and merge frame."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from eval.cli import main
from merge_env.data.cases import read_cases

_spec = importlib.util.spec_from_file_location(
    "data_patterns", Path(__file__).parent / "fixtures" / "patterns.py")
patterns = importlib.util.module_from_spec(_spec)
sys.modules["data_patterns"] = patterns  # dataclasses look their module up
_spec.loader.exec_module(patterns)

PATTERNS = patterns.all_patterns()
LOCATIONS = {"i-80": [p for p in PATTERNS if p.location == "i-80"],
             "us-101": [p for p in PATTERNS if p.location == "us-101"]}


def _extract(files, out: Path, *extra: str) -> dict:
    assert main(["extract", *map(str, files), "--out", str(out), "--no-progress", *extra]) == 0
    return json.loads((out / "summary.json").read_text())


def _check(pats, out: Path, summary: dict) -> None:
    got = {}
    for shard in sorted(out.glob("*.parquet")):
        for c in read_cases(shard):
            got[c.meta["host_id"]] = c
    merging = [p for p in pats if p.merge_frame is not None]
    assert summary["hosts"] == len(merging)  # the host that never merges is no host
    expected_cases = [p for p in merging if p.target is not None]
    assert summary["cases"] == len(expected_cases) == len(got)
    for p in pats:
        if p.target is None:
            assert p.host_id not in got, p.name
            continue
        c = got[p.host_id]
        assert c.meta["target_id"] == p.vehicle_id(p.target), p.name
        assert c.outcome.value == p.outcome, p.name
        assert c.merge_frame == p.merge_frame, p.name
        assert c.first_frame <= c.interaction_start < c.merge_frame, p.name
        assert c.target.lane[c.target.index([c.merge_frame])][0] == p.merge_lane, p.name
    skips = [p for p in merging if p.skip]
    assert summary["skipped"] == {r: sum(p.skip == r for p in skips) for r in {p.skip for p in skips}}
    for p in skips:
        assert any(f"/v{p.host_id}/f{p.merge_frame}" in e
                   for e in summary["skip_examples"][p.skip]), p.name
    want = {o: sum(p.outcome == o for p in expected_cases) for o in ("yield", "pass")}
    assert summary["by_outcome"] == want


@pytest.mark.parametrize("form", ["txt", "csv"])
@pytest.mark.parametrize("noise", [True, False], ids=["noise", "clean"])
def test_patterns_each_location(tmp_path, form, noise):
    for loc, pats in LOCATIONS.items():
        f = patterns.write_patterns(tmp_path / f"{loc}.{'txt' if form == 'txt' else 'csv'}", pats,
                                    form, noise=noise, seed=7)
        out = tmp_path / f"out-{loc}"
        summary = _extract([f], out, *(["--location", loc] if loc == "us-101" else []))
        _check(pats, out, summary)


@pytest.mark.parametrize("noise", [True, False], ids=["noise", "clean"])
def test_patterns_combined_file(tmp_path, noise):
    f = patterns.write_patterns(tmp_path / "combined.csv", PATTERNS, "combined", noise=noise,
                                seed=11)
    for loc, pats in LOCATIONS.items():
        out = tmp_path / f"out-{loc}"
        _check(pats, out, _extract([f], out, "--location", loc))


def test_patterns_cli_as_typed(tmp_path):
    pats = LOCATIONS["i-80"]
    f = patterns.write_patterns(tmp_path / "i80.txt", pats, "txt", noise=True, seed=3)
    r = subprocess.run([sys.executable, "-m", "eval.cli", "extract", str(f), "--out",
                        str(tmp_path / "out"), "--no-progress"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["skip_examples"]["no_interaction"]
    _check(pats, tmp_path / "out", json.loads((tmp_path / "out" / "summary.json").read_text()))
