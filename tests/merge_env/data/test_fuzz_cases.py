"""Fuzz suite for the case Parquet reader: random corruptions of bytes, schema, dtypes, values
and metadata never crash with an unexpected exception type, never hang and stay within a
memory bound.

Every read either returns cases or raises :class:`CaseFormatError` (or ``FileNotFoundError``)
whose message names the file. A hang is caught by the ``hang_guard`` marker (tests/conftest.py:
a test still running after :data:`HANG_S` fails with a traceback of where it hung); memory is
bounded per example through ``tracemalloc`` (numpy / Python allocations) and pyarrow's memory
pool peak. By default a fixed set of 120 examples per property (40 for directories) runs in
seconds; ``MERGEBENCH_FUZZ_PROFILE=readers-fuzz-ci`` (any name ending ``-ci``) draws 800 fresh
ones per property.
"""

from __future__ import annotations

import json
import os
import tracemalloc

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from merge_env.config import Outcome
from merge_env.data.cases import (
    CASE_COLUMNS,
    CASE_TABLE,
    TRACKS_DIR,
    CaseFormatError,
    read_case_table,
    read_cases,
    write_case_dir,
    write_cases,
)
from merge_env.tracks import Case, Track

HANG_S = 600.0
"""Seconds after which a test of this module counts as hung (the ci profile takes minutes)."""
pytestmark = pytest.mark.hang_guard(HANG_S)
MEMORY_BOUND = 64 << 20  # bytes, per read of a file of ~30 KB
ALLOWED = (CaseFormatError, FileNotFoundError)
# a fixed, quick set by default; MERGEBENCH_FUZZ_PROFILE=...-ci (as for the readers' suite):
# 800 fresh random examples per property (minutes)
_DEEP = os.environ.get("MERGEBENCH_FUZZ_PROFILE", "").endswith("-ci")
FUZZ = settings(max_examples=800 if _DEEP else 120, deadline=None, derandomize=not _DEEP,
                database=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                      HealthCheck.too_slow])


def _track(vid, f0, n, x0, v, lane):
    k = np.arange(n)
    return Track(vid, f0 + k, x0 + v * 0.1 * k, np.full(n, 3.66 * lane - 1.83), np.full(n, v),
                 np.zeros(n), np.full(n, lane), length=4.5, width=1.8, vehicle_class=2)


def _cases():
    out = []
    for i in range(3):
        f0 = 10 * i
        out.append(Case(
            f"fuzz/{i}", _track(1, f0, 40, 100.0, 5.0, 7), _track(2, f0, 40, 92.0, 6.0, 6),
            _track(3, f0, 40, 120.0, 6.0, 6), merge_frame=f0 + 30, interaction_start=f0 + 5,
            outcome=Outcome.YIELD if i % 2 else Outcome.PASS,
            others=(_track(9, f0 + 5, 20, 80.0, 6.5, 5),), source="fuzz",
            meta={"road": "i80", "seed": i, "p": 0.25}))
    return out


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The bytes and the table of a valid three-case shard."""
    path = write_cases(_cases(), tmp_path_factory.mktemp("base") / "base.parquet")
    return path.read_bytes(), pq.read_table(path)


@pytest.fixture(scope="module", autouse=True)
def _memory_tracing():
    tracemalloc.start()
    yield
    tracemalloc.stop()


def _read(path, reader=read_cases):
    """Read ``path`` under the memory bound; returns the result or error."""
    pool = pa.default_memory_pool()
    arrow_peak, arrow_now = pool.max_memory(), pool.bytes_allocated()
    tracemalloc.reset_peak()
    try:
        result = reader(path)
    except ALLOWED as exc:
        result = exc
    except Exception as exc:  # an unexpected type: the property fails
        raise AssertionError(f"unexpected {type(exc).__name__}: {exc}") from exc
    peak = tracemalloc.get_traced_memory()[1]
    assert peak <= MEMORY_BOUND, f"read used {peak} bytes (Python / numpy)"
    assert pool.max_memory() <= max(arrow_peak, arrow_now + MEMORY_BOUND), \
        "pyarrow's peak over the bound"
    if isinstance(result, CaseFormatError):
        assert str(path) in str(result), f"error does not name the file: {result}"
        assert "\n" not in str(result).strip()
    return result


def _write(tmp_path, table, name="f.parquet", **kw):
    path = tmp_path / name
    pq.write_table(table, path, **kw)
    return path


# ----------------------------------------------------------------------------- bytes
_byte_ops = st.lists(
    st.one_of(
        st.tuples(st.just("flip"), st.floats(0, 1), st.integers(1, 255)),
        st.tuples(st.just("tail"), st.integers(1, 400), st.integers(0, 255)),  # footer area
        st.tuples(st.just("cut"), st.floats(0, 1), st.just(0)),
        st.tuples(st.just("insert"), st.floats(0, 1), st.binary(min_size=1, max_size=64)),
        st.tuples(st.just("zero"), st.floats(0, 1), st.integers(1, 4096)),
    ),
    min_size=1, max_size=4,
)


def _apply_bytes(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for op, where, arg in ops:
        if not b:
            break
        pos = min(int(where * len(b)), len(b) - 1) if op != "tail" else max(0, len(b) - where)
        if op in ("flip", "tail"):
            b[pos] ^= arg or 1
        elif op == "cut":
            del b[pos:]
        elif op == "insert":
            b[pos:pos] = arg
        else:
            b[pos:pos + arg] = bytes(len(b[pos:pos + arg]))
    return bytes(b)


@FUZZ
@given(ops=_byte_ops)
def test_corrupted_bytes(tmp_path, base, ops):
    path = tmp_path / "bytes.parquet"
    path.write_bytes(_apply_bytes(base[0], ops))
    got = _read(path)
    assert isinstance(got, (list, *ALLOWED))


# ----------------------------------------------------------------------------- schema, dtypes
_TYPES = [pa.int8(), pa.int16(), pa.int32(), pa.int64(), pa.uint8(), pa.uint64(), pa.float16(),
          pa.float32(), pa.float64(), pa.string(), pa.large_string(), pa.bool_(),
          pa.binary(), pa.dictionary(pa.int32(), pa.string()), pa.timestamp("s"),
          pa.list_(pa.float64())]


def _cast(col, typ):
    """``col`` as ``typ`` where pyarrow can, else a column of that type (same length)."""
    try:
        if pa.types.is_list(typ):
            return pa.array([[v] for v in col.to_pylist()], typ)
        if pa.types.is_dictionary(typ):
            return col.cast(pa.string()).dictionary_encode()
        return col.cast(typ, safe=False)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return pa.nulls(len(col), typ)


_schema_ops = st.lists(
    st.one_of(
        st.tuples(st.just("drop"), st.sampled_from(CASE_COLUMNS), st.just(None)),
        st.tuples(st.just("rename"), st.sampled_from(CASE_COLUMNS), st.text(max_size=8)),
        st.tuples(st.just("cast"), st.sampled_from(CASE_COLUMNS), st.sampled_from(_TYPES)),
        st.tuples(st.just("dup"), st.sampled_from(CASE_COLUMNS), st.just(None)),
        st.tuples(st.just("rows"), st.just(""), st.sampled_from(["reverse", "half", "none",
                                                                  "shuffle", "repeat"])),
    ),
    min_size=1, max_size=3,
)


def _apply_schema(table, ops):
    for op, name, arg in ops:
        names = table.column_names
        if op == "rows":
            n = table.num_rows
            idx = {"reverse": np.arange(n)[::-1], "half": np.arange(n // 2),
                   "none": np.arange(0), "shuffle": np.random.default_rng(0).permutation(n),
                   "repeat": np.r_[np.arange(n), np.arange(n)]}[arg]
            table = table.take(pa.array(idx, pa.int64()))
            continue
        if name not in names:
            continue
        i = names.index(name)
        if op == "drop":
            table = table.remove_column(i)
        elif op == "rename":
            table = table.rename_columns([arg if j == i else c for j, c in enumerate(names)])
        elif op == "cast":
            table = table.set_column(i, name, _cast(table.column(i).combine_chunks(), arg))
        else:
            table = table.append_column(name, table.column(i))
    return table


@FUZZ
@given(ops=_schema_ops)
def test_corrupted_schema_and_dtypes(tmp_path, base, ops):
    table = base[1]
    mutated = _apply_schema(table, ops).replace_schema_metadata(table.schema.metadata)
    got = _read(_write(tmp_path, mutated))
    assert isinstance(got, (list, *ALLOWED))


# ----------------------------------------------------------------------------- values
_values = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
)


@FUZZ
@given(column=st.sampled_from(CASE_COLUMNS),
       edits=st.lists(st.tuples(st.floats(0, 1), _values), min_size=1, max_size=5))
def test_corrupted_values(tmp_path, base, column, edits):
    table = base[1]
    i = table.column_names.index(column)
    vals = table.column(i).to_pylist()
    for where, val in edits:
        vals[min(int(where * len(vals)), len(vals) - 1)] = val
    try:
        col = pa.array(vals, table.schema.field(i).type
                       if not pa.types.is_dictionary(table.schema.field(i).type) else None)
    except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError, TypeError):
        col = pa.array([None if v is None else str(v) for v in vals], pa.string())
    mutated = table.set_column(i, column, col).replace_schema_metadata(table.schema.metadata)
    got = _read(_write(tmp_path, mutated))
    assert isinstance(got, (list, *ALLOWED))


# ----------------------------------------------------------------------------- metadata
_json = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner,
                                                                 max_size=3),
    max_leaves=8,
)
_RECORD_KEYS = ["case_id", "merge_frame", "interaction_start", "outcome", "dt", "source",
                "meta"]


@FUZZ
@given(
    version=st.one_of(st.none(), st.sampled_from([b"1", b"2", b"3", b"-1", b"", b"2.0"]),
                      st.binary(max_size=8)),
    fmt=st.one_of(st.sampled_from([b"cases", b"case_table", b""]), st.binary(max_size=8)),
    record_edits=st.lists(st.tuples(st.integers(0, 3), st.sampled_from(_RECORD_KEYS), _json),
                          max_size=4),
    raw=st.one_of(st.none(), st.binary(max_size=64), _json.map(lambda v: json.dumps(v).encode())),
)
def test_corrupted_metadata(tmp_path, base, version, fmt, record_edits, raw):
    table = base[1]
    md = dict(table.schema.metadata)
    if version is None:
        md.pop(b"mergebench.schema_version")
    else:
        md[b"mergebench.schema_version"] = version
    md[b"mergebench.format"] = fmt
    records = json.loads(md[b"mergebench.cases"])
    for idx, key, val in record_edits:
        if idx < len(records):
            records[idx][key] = val
        else:
            records.append({key: val})
    md[b"mergebench.cases"] = raw if raw is not None else json.dumps(records).encode()
    got = _read(_write(tmp_path, table.replace_schema_metadata(md)))
    assert isinstance(got, (list, *ALLOWED))
    got = _read(tmp_path / "f.parquet", read_case_table)
    assert isinstance(got, (pa.Table, *ALLOWED))


# ----------------------------------------------------------------------------- directories
@settings(FUZZ, max_examples=200 if _DEEP else 40)
@given(target=st.sampled_from([CASE_TABLE, f"{TRACKS_DIR}/cases-000.parquet",
                               f"{TRACKS_DIR}/cases-001.parquet"]),
       ops=_byte_ops)
def test_corrupted_case_directory(tmp_path_factory, target, ops):
    out = tmp_path_factory.mktemp("dir")
    cases = _cases()
    write_case_dir(out, {"cases-000.parquet": cases[:2], "cases-001.parquet": cases[2:]})
    p = out / target
    p.write_bytes(_apply_bytes(p.read_bytes(), ops))
    for reader in (read_cases, read_case_table):
        got = _read(out, reader)
        assert isinstance(got, (list, pa.Table, *ALLOWED))
