"""Tests for the synthetic generator (seeded, sharded, resumable)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("merge_env.sim.simulator")

from merge_env.data import synthetic
from merge_env.data.cases import read_cases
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
    names = sorted(p.name for p in tmp_path.iterdir())
    assert all(n.startswith("cases-") or n in ("manifest.json", "summary.json") for n in names)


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
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == ["cases-00000.parquet", "cases-00001.parquet", "manifest.json"]
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert sorted(manifest["shards"]) == ["0", "1"] and not manifest["complete"]
    mtime = (tmp_path / "cases-00000.parquet").stat().st_mtime_ns
    calls.clear()
    synthetic.generate(N, 3, tmp_path, workers=1, shard_size=SHARD, progress=False)
    assert 0 not in calls and 1 not in calls  # finished shards kept
    assert (tmp_path / "cases-00000.parquet").stat().st_mtime_ns == mtime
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
