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
    CASE_COLUMNS,
    CASE_TABLE,
    META_DIR,
    SCHEMA_VERSION,
    TRACKS_DIR,
    CaseFormatError,
    case_shards,
    cases_to_table,
    read_case_table,
    read_cases,
    write_case_dir,
    write_case_table,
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
    _rewrite_meta(src, tmp_path / "v3.parquet", schema_version=b"3")
    with pytest.raises(CaseFormatError, match=r"v3\.parquet.*version 3.*reads versions 1, 2"):
        read_cases(tmp_path / "v3.parquet")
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


# ----------------------------------------------------------------------------- hand-built files
# Built from the documented schema with plain pyarrow, independently of cases_to_table.
_TYPES = {
    "case_index": pa.int32(), "case_id": pa.string(), "track_index": pa.int32(),
    "role": pa.string(), "vehicle_id": pa.int64(), "frame": pa.int64(), "x": pa.float64(),
    "y": pa.float64(), "v": pa.float64(), "a": pa.float64(), "lane": pa.int16(),
    "length": pa.float64(), "width": pa.float64(), "vehicle_class": pa.int8(),
}
_ROWS_PER_TRACK = 5


def _hand_columns() -> dict:
    cols = {k: [] for k in _TYPES}
    for ti, (role, vid, x0, lane) in enumerate(
            [("host", 11, 100.0, 7), ("target", 12, 92.0, 6), ("front", 13, 121.0, 6)]):
        for k in range(_ROWS_PER_TRACK):
            for name, val in (("case_index", 0), ("case_id", "hand/0"), ("track_index", ti),
                              ("role", role), ("vehicle_id", vid), ("frame", 40 + k),
                              ("x", x0 + 1.5 * k), ("y", 3.66 * lane - 1.83), ("v", 15.0),
                              ("a", 0.0), ("lane", lane), ("length", 4.5), ("width", 1.8),
                              ("vehicle_class", 2)):
                cols[name].append(val)
    return cols


_HAND_RECORD = {"case_id": "hand/0", "merge_frame": 43, "interaction_start": 41,
                "outcome": "yield", "dt": 0.1, "source": "hand", "meta": {"road": "i80"}}


def _hand_file(path, version=b"2", records=None, **cols):
    """A one-case shard; ``cols`` replace columns: ``name=(values, pyarrow type)``."""
    data = _hand_columns()
    arrays = {k: pa.array(v, _TYPES[k]) for k, v in data.items()}
    for name, (vals, typ) in cols.items():
        arrays[name] = pa.array(vals, typ)
    md = {b"mergebench.format": b"cases", b"mergebench.schema_version": version,
          b"mergebench.cases": json.dumps([_HAND_RECORD] if records is None else records).encode()}
    pq.write_table(pa.table(arrays).replace_schema_metadata(md), path)
    return path


def test_version_1_flat_directory_still_reads(tmp_path):
    _hand_file(tmp_path / "cases-00000.parquet", version=b"1")
    (tmp_path / "manifest.json").write_text("{}")
    (tmp_path / "summary.json").write_text("{}")
    (case,) = read_cases(tmp_path)
    assert case.case_id == "hand/0" and case.outcome is Outcome.YIELD
    assert case.merge_frame == 43 and case.host.vehicle_id == 11
    assert case.target.x.tolist() == [92.0, 93.5, 95.0, 96.5, 98.0]
    assert list(case.host.lane) == [7] * 5 and case.meta["road"] == "i80"
    table = read_case_table(tmp_path).to_pandas()
    assert table.loc[0, "shard"] == "cases-00000.parquet" and table.loc[0, "road"] == "i80"


@pytest.mark.parametrize(("column", "values", "typ", "message"), [
    ("x", [str(v) for v in _hand_columns()["x"]], pa.string(),
     r"bad\.parquet: column 'x' has type string, expected a float type"),
    ("x", ["abc"] * 15, pa.string(), r"bad\.parquet: column 'x' has type string"),
    ("frame", [40.5 + k % 5 for k in range(15)], pa.float64(),
     r"bad\.parquet: column 'frame' has type double, expected an integer type"),
    ("lane", [70000] * 15, pa.int32(),
     r"bad\.parquet: column 'lane': value 70000 at row 0 outside 0\.\.32767"),
    ("vehicle_class", [-5] * 15, pa.int8(),
     r"bad\.parquet: column 'vehicle_class': value -5 at row 0 outside 0\.\.127"),
    ("vehicle_id", [2**63 + 5] * 15, pa.uint64(), r"column 'vehicle_id': value 9223372036854775813"),
    ("y", [1.0] * 7 + [None] + [1.0] * 7, pa.float64(), r"column 'y': null value at row 7"),
    ("role", ["host"] * 5 + ["front"] * 5 + ["target"] * 5, pa.string(),
     r"column 'role': 'front' at row 5 for track_index 1 \(expected 'target'\)"),
    ("case_id", ["hand/0"] * 14 + ["other"], pa.string(),
     r"column 'case_id': 'other' at row 14, but case index 0 is 'hand/0'"),
    ("length", [4.5] * 4 + [9.0] + [4.5] * 10, pa.float64(),
     r"column 'length': changes within track 0 of case index 0 at row 4"),
    ("v", [15.0] * 3 + [float("nan")] + [15.0] * 11, pa.float64(),
     r"case index 0, track 0: .*\.v: non-finite value at frame 43"),
])
def test_bad_column_is_named(tmp_path, column, values, typ, message):
    _hand_file(tmp_path / "bad.parquet", **{column: (values, typ)})
    with pytest.raises(CaseFormatError, match=message):
        read_cases(tmp_path / "bad.parquet")


def test_other_integer_and_float_widths_are_accepted(tmp_path):
    n = 3 * _ROWS_PER_TRACK
    cols = _hand_columns()
    _hand_file(tmp_path / "w.parquet", lane=(cols["lane"], pa.int64()),
               frame=(cols["frame"], pa.int32()), x=(cols["x"], pa.float32()),
               vehicle_class=(cols["vehicle_class"], pa.uint8()), a=([0] * n, pa.int64()))
    (case,) = read_cases(tmp_path / "w.parquet")
    assert case.host.frames.tolist() == [40, 41, 42, 43, 44] and case.host.x[1] == 101.5


@pytest.mark.parametrize(("record", "message"), [
    ({"merge_frame": 43.7}, r"case 0 \('hand/0'\): merge_frame must be an integer frame number, got 43\.7"),
    ({"interaction_start": True}, r"interaction_start must be an integer"),
    ({"dt": -0.1}, r"dt must be a positive number of seconds, got -0\.1"),
    ({"dt": "0.1"}, r"dt must be a positive number"),
    ({"outcome": "maybe"}, r"outcome must be one of yield, pass, got 'maybe'"),
    ({"case_id": ""}, r"case record 0: case_id must be a non-empty string"),
    ({"meta": {"k": [1]}}, r"meta\['k'\] must be a str, int, finite float or bool"),
    ({"meta": 5}, r"meta must be a JSON object"),
    ({"source": 3}, r"source must be a string"),
])
def test_bad_case_record_is_named(tmp_path, record, message):
    _hand_file(tmp_path / "r.parquet", records=[{**_HAND_RECORD, **record}])
    with pytest.raises(CaseFormatError, match=r"r\.parquet: (.*: )?" + message):
        read_cases(tmp_path / "r.parquet")


def test_bad_records_container(tmp_path):
    _hand_file(tmp_path / "a.parquet", records={"x": 1})
    with pytest.raises(CaseFormatError, match=r"a\.parquet: 'mergebench.cases' metadata is a "
                                              r"JSON dict, not a list"):
        read_cases(tmp_path / "a.parquet")
    _hand_file(tmp_path / "b.parquet", records=[5])
    with pytest.raises(CaseFormatError, match=r"b\.parquet: case record 0 is a JSON int"):
        read_cases(tmp_path / "b.parquet")
    t = pq.read_table(_hand_file(tmp_path / "c.parquet"))
    md = dict(t.schema.metadata)
    md[b"mergebench.cases"] = b"[" * 100_000 + b"]" * 100_000
    pq.write_table(t.replace_schema_metadata(md), tmp_path / "c.parquet")
    with pytest.raises(CaseFormatError, match=r"c\.parquet: unreadable 'mergebench.cases'"):
        read_cases(tmp_path / "c.parquet")


def test_footer_claiming_too_many_rows_is_refused_before_decoding(tmp_path):
    n = 300_000  # constant columns: a few KB on disk, ~25 MB decoded
    arrays = {k: pa.array(np.zeros(n, dtype=typ.to_pandas_dtype()), typ)
              for k, typ in _TYPES.items() if k not in ("case_id", "role")}
    arrays["case_id"] = pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, np.int32)),
                                                       pa.array(["c"]))
    arrays["role"] = pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, np.int8)),
                                                    pa.array(["host"]))
    md = {b"mergebench.format": b"cases", b"mergebench.schema_version": b"2",
          b"mergebench.cases": b"[]"}
    path = tmp_path / "bomb.parquet"
    pq.write_table(pa.table(arrays).replace_schema_metadata(md), path, compression="zstd")
    assert path.stat().st_size < n / 4
    with pytest.raises(CaseFormatError, match=rf"bomb\.parquet: the footer claims {n} rows"):
        read_cases(path)


# ----------------------------------------------------------------------------- case directories
def test_case_directory_reads_with_pandas_and_pyarrow(tmp_path):
    pd = pytest.importorskip("pandas")
    ds = pytest.importorskip("pyarrow.dataset")
    cases = [make_case(i, n_others=i % 3) for i in range(5)]
    out = tmp_path / "d"
    write_case_dir(out, {"cases-000.parquet": cases[:3], "cases-001.parquet": cases[3:]})
    (out / META_DIR).mkdir()
    (out / META_DIR / "summary.json").write_text("{}")
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == [
        "_meta/summary.json", "cases.parquet", "tracks/cases-000.parquet",
        "tracks/cases-001.parquet"]
    tracks = pd.read_parquet(out / TRACKS_DIR)
    n_rows = sum(t.n_frames for c in cases for t in (*c.roles, *c.others))
    assert len(tracks) == n_rows and list(tracks.columns) == list(CASE_COLUMNS)
    assert ds.dataset(out / TRACKS_DIR).count_rows() == n_rows
    host = tracks[(tracks.case_id == "test/4") & (tracks.role == "host")]
    assert host.x.tolist() == cases[4].host.x.tolist()
    table = pd.read_parquet(out / CASE_TABLE)
    assert table.case_id.tolist() == [f"test/{i}" for i in range(5)]
    assert table.shard.tolist() == ["tracks/cases-000.parquet"] * 3 + ["tracks/cases-001.parquet"] * 2
    assert table.outcome.tolist() == ["pass", "yield", "pass", "yield", "pass"]
    assert table.merge_frame.tolist() == [140, 141, 142, 143, 144]
    assert table.interaction_start.tolist() == [112, 113, 114, 115, 116]
    assert table.dt.tolist() == [0.1] * 5 and set(table.source) == {"unit-test"}
    assert table.seed.tolist() == [0, 1, 2, 3, 4] and table.flag.dtype == bool
    assert ds.dataset(out / CASE_TABLE).to_table().num_rows == 5
    back = read_cases(out)
    assert all(a.equals(b) for a, b in zip(cases, back)) and len(back) == 5
    assert read_case_table(out).equals(pq.read_table(out / CASE_TABLE))
    assert [p.name for p in case_shards(out)] == ["cases-000.parquet", "cases-001.parquet"]


def test_case_directory_consistency_is_checked(tmp_path):
    out = tmp_path / "d"
    write_case_dir(out, {"cases-000.parquet": [make_case(0), make_case(1)]})
    table = pq.read_table(out / CASE_TABLE)
    edited = table.set_column(2, "outcome", pa.array(["yield", "yield"]))
    pq.write_table(edited.replace_schema_metadata(table.schema.metadata), out / CASE_TABLE)
    with pytest.raises(CaseFormatError, match=r"cases\.parquet: row 0 \('test/0'\): outcome is "
                                              r"'yield' but tracks/cases-000\.parquet holds 'pass'"):
        read_cases(out)
    pq.write_table(table.slice(0, 1).replace_schema_metadata(table.schema.metadata),
                   out / CASE_TABLE)
    with pytest.raises(CaseFormatError, match=r"lists 1 case\(s\) but tracks/ holds 2"):
        read_cases(out)
    (out / CASE_TABLE).unlink()
    with pytest.raises(FileNotFoundError, match=r"has tracks/ but no cases\.parquet: an unfinished"):
        read_cases(out)
    write_case_table(out)
    assert len(read_cases(out)) == 2
    with pytest.raises(CaseFormatError, match=r"is the case table of a case directory"):
        read_cases(out / CASE_TABLE)


def test_write_case_dir_never_mixes_runs(tmp_path):
    out = tmp_path / "d"
    write_case_dir(out, {"cases-000-a.parquet": [make_case(0)]})
    write_case_dir(out, {"cases-000-a.parquet": [make_case(1)]})  # the same run again
    assert [c.case_id for c in read_cases(out)] == ["test/1"]
    with pytest.raises(ValueError, match=r"already holds other case shards \(cases-000-a"):
        write_case_dir(out, {"cases-000-b.parquet": [make_case(2)]})
    write_case_dir(out, {"cases-000-b.parquet": [make_case(2)]}, replace=True)
    assert [c.case_id for c in read_cases(out)] == ["test/2"]
    flat = tmp_path / "flat"
    write_cases([make_case(0)], flat / "old.parquet")
    with pytest.raises(ValueError, match=r"flat version-1 layout \(old\.parquet\)"):
        write_case_dir(flat, {"cases-000.parquet": [make_case(0)]})
    with pytest.raises(ValueError, match=r"shard name '_x.parquet'"):
        write_case_dir(tmp_path / "e", {"_x.parquet": []})
    c = make_case(0)
    clash = Case(c.case_id, c.host, c.target, c.front, c.merge_frame, c.interaction_start,
                 c.outcome, meta={"outcome": "x"})
    with pytest.raises(ValueError, match=r"meta key 'outcome' clashes with the case table"):
        write_case_dir(tmp_path / "f", {"cases-000.parquet": [clash]})


def test_case_table_meta_columns_of_mixed_kinds(tmp_path):
    base = make_case(0)
    metas = [{"k": 1, "m": "a"}, {"k": 2.5, "m": 3}, {"j": True}]
    cases = [Case(f"m/{i}", base.host, base.target, base.front, base.merge_frame,
                  base.interaction_start, base.outcome, meta=m) for i, m in enumerate(metas)]
    write_case_dir(tmp_path, {"cases-000.parquet": cases})
    t = pq.read_table(tmp_path / CASE_TABLE)
    assert t.column("k").to_pylist() == [1.0, 2.5, None]
    assert t.column("m").to_pylist() == ['"a"', "3", None]  # mixed kinds: JSON text
    assert t.column("j").to_pylist() == [None, None, True]
    assert [dict(c.meta) for c in read_cases(tmp_path)] == metas  # the shards stay exact
