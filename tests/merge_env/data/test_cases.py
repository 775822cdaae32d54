"""Tests for the Parquet case format."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from merge_env.config import Outcome
from merge_env.data.cases import (
    SCHEMA_VERSION,
    CaseFormatError,
    case_shards,
    cases_to_table,
    read_cases,
    write_cases,
)
from merge_env.tracks import Case, Track


def _track(vid: int, f0: int, n: int, x0: float, v: float, lane: int, rng) -> Track:
    frames = np.arange(f0, f0 + n)
    x = x0 + v * 0.1 * np.arange(n) + rng.normal(0, 1e-3, n)
    return Track(
        vid, frames, x, np.full(n, 3.66 * (lane - 0.5)) + rng.normal(0, 0.01, n),
        np.full(n, v) + rng.random(n) * 1e-6, rng.normal(0, 0.3, n), np.full(n, lane),
        length=4.0 + rng.random(), width=1.8 + 0.1 * rng.random(), vehicle_class=2,
    )


def make_case(i: int, seed: int = 0, n_others: int = 2) -> Case:
    rng = np.random.default_rng(seed + i)
    f0, n = 100 + i, 60
    host = _track(1, f0, n, 120.0, 5.0, 7, rng)
    target = _track(2, f0, n, 110.0, 6.0, 6, rng)
    front = _track(3, f0, n, 135.0, 6.0, 6, rng)
    others = tuple(_track(10 + k, f0 + 5 * k, 20, 90.0 + k, 6.0, 5, rng) for k in range(n_others))
    return Case(
        f"test/{i}", host, target, front, merge_frame=f0 + 40, interaction_start=f0 + 12,
        outcome=Outcome.YIELD if i % 2 else Outcome.PASS, others=others, dt=0.1,
        source="unit-test", meta={"seed": seed + i, "preset": "x", "p": 0.1 + 1e-17 * i,
                                  "flag": True, "third": 1 / 3},
    )


def test_round_trip_exact(tmp_path):
    cases = [make_case(i, n_others=i % 3) for i in range(5)]
    path = write_cases(cases, tmp_path / "shard-000.parquet")
    back = read_cases(path)
    assert len(back) == 5
    for a, b in zip(cases, back):
        assert a.equals(b, atol=0.0)
        assert dict(a.meta) == dict(b.meta)
        assert a.source == b.source and a.dt == b.dt
        assert [t.vehicle_id for t in a.others] == [t.vehicle_id for t in b.others]
        assert b.host.length == a.host.length  # exact float
    # leftover temp files: none
    assert [p.name for p in tmp_path.iterdir()] == ["shard-000.parquet"]


def test_empty_shard_round_trip(tmp_path):
    write_cases([], tmp_path / "e.parquet")
    assert read_cases(tmp_path / "e.parquet") == []


def test_directory_reads_sorted_shards_and_skips_hidden(tmp_path):
    write_cases([make_case(3)], tmp_path / "b.parquet")
    write_cases([make_case(1), make_case(2)], tmp_path / "a.parquet")
    (tmp_path / ".a.parquet.123.tmp").write_bytes(b"junk")
    (tmp_path / "manifest.json").write_text("{}")
    ids = [c.case_id for c in read_cases(tmp_path)]
    assert ids == ["test/1", "test/2", "test/3"]
    assert [p.name for p in case_shards(tmp_path)] == ["a.parquet", "b.parquet"]


def test_schema_documented_columns_and_roles(tmp_path):
    table = cases_to_table([make_case(0, n_others=1)])
    md = table.schema.metadata
    assert md[b"mergebench.schema_version"] == str(SCHEMA_VERSION).encode()
    roles = table.column("role").to_pylist()
    assert roles[:60] == ["host"] * 60 and roles[-20:] == ["other"] * 20
    assert set(roles) == {"host", "target", "front", "other"}
    recs = json.loads(md[b"mergebench.cases"])
    assert recs[0]["outcome"] == "pass" and recs[0]["merge_frame"] == 140


def _rewrite_meta(src, dst, **changes):
    t = pq.read_table(src)
    md = dict(t.schema.metadata)
    for k, v in changes.items():
        key = f"mergebench.{k}".encode()
        if v is None:
            md.pop(key, None)
        else:
            md[key] = v
    pq.write_table(t.replace_schema_metadata(md), dst)


def test_wrong_or_missing_version_is_an_error(tmp_path):
    src = write_cases([make_case(0)], tmp_path / "ok.parquet")
    _rewrite_meta(src, tmp_path / "v2.parquet", schema_version=b"2")
    with pytest.raises(CaseFormatError, match=r"v2\.parquet.*version 2"):
        read_cases(tmp_path / "v2.parquet")
    _rewrite_meta(src, tmp_path / "nov.parquet", schema_version=None)
    with pytest.raises(CaseFormatError, match=r"nov\.parquet.*missing 'mergebench.schema_version"):
        read_cases(tmp_path / "nov.parquet")


def test_not_a_case_file(tmp_path):
    (tmp_path / "text.parquet").write_text("hello")
    with pytest.raises(CaseFormatError, match=r"text\.parquet: not a Parquet case file"):
        read_cases(tmp_path / "text.parquet")
    pq.write_table(pa.table({"a": [1, 2]}), tmp_path / "other.parquet")
    with pytest.raises(CaseFormatError, match=r"other\.parquet: not a mergebench case file"):
        read_cases(tmp_path / "other.parquet")
    with pytest.raises(FileNotFoundError):
        read_cases(tmp_path / "missing.parquet")


def test_bad_meta_value_rejected(tmp_path):
    c = make_case(0)
    bad = Case(c.case_id, c.host, c.target, c.front, c.merge_frame, c.interaction_start,
               c.outcome, meta={"arr": [1, 2]})
    with pytest.raises(ValueError, match=r"meta\['arr'\]"):
        write_cases([bad], tmp_path / "x.parquet")
    assert not any(tmp_path.iterdir())


def test_atomic_write_leaves_nothing_on_failure(tmp_path, monkeypatch):
    import merge_env.data.cases as mod

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(pq, "write_table", boom)
    with pytest.raises(OSError):
        mod.write_cases([make_case(0)], tmp_path / "s.parquet")
    assert list(tmp_path.iterdir()) == []

_meta_values = st.one_of(st.booleans(), st.integers(-2**62, 2**62), st.text(max_size=8),
                         st.floats(allow_nan=False, allow_infinity=False))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), n_others=st.integers(0, 3),
       meta=st.dictionaries(st.text(min_size=1, max_size=6), _meta_values, max_size=4))
def test_round_trip_property(tmp_path_factory, seed, n_others, meta):
    c = make_case(0, seed=seed, n_others=n_others)
    c = Case(c.case_id, c.host, c.target, c.front, c.merge_frame, c.interaction_start, c.outcome,
             others=c.others, meta=meta, source="prop")
    path = tmp_path_factory.mktemp("prop") / "p.parquet"
    (back,) = read_cases(write_cases([c], path))
    assert back.equals(c) and dict(back.meta) == meta
    assert all(type(back.meta[k]) is type(v) for k, v in meta.items())
