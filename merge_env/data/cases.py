"""The on-disk case format: Parquet shards of merge cases and case directories
(docs/DESIGN.md section 3).

The full schema (columns, dtypes, units, frames, versions) is documented in
``docs/data-format.md``; this docstring is the short form.

**Shard** (one Parquet file, any number of :class:`~merge_env.tracks.Case` objects): the
*tracks table*, one row per vehicle per frame, rows grouped by case, then track, then frame,
with the columns :data:`CASE_COLUMNS` (``case_index`` int32, ``case_id`` string, ``track_index``
int32, ``role`` string, ``vehicle_id`` int64, ``frame`` int64, ``x`` / ``y`` [m], ``v`` [m/s],
``a`` [m/s^2] float64, ``lane`` int16, ``length`` / ``width`` [m] float64, ``vehicle_class``
int8). The case-level fields live in the file's key-value metadata under ``mergebench.cases``
(a JSON list, one object per case in ``case_index`` order), so a shard is self-contained;
``mergebench.format`` is ``"cases"`` and ``mergebench.schema_version`` the version.

**Case directory** (schema version 2, written by :func:`write_case_dir`)::

    DIR/cases.parquet        the case table: one row per case (case_id, shard, outcome,
                             merge_frame, interaction_start, dt, source, meta fields)
    DIR/tracks/*.parquet     the shards (the tracks table, split in files)
    DIR/_meta/...            manifests and summaries (pyarrow's dataset discovery skips it)

so that ``pandas.read_parquet(DIR / "tracks")``, ``pandas.read_parquet(DIR / "cases.parquet")``
and ``pyarrow.dataset.dataset(DIR / "tracks")`` read the tables as they are. The case table is
written last, from the shards; :func:`read_cases` checks it against them.

**Versions.** :data:`SCHEMA_VERSION` (2) is written; :data:`READABLE_VERSIONS` (1 and 2) are
read. Version 1 is the flat layout: shards directly in ``DIR`` with ``manifest.json`` /
``summary.json`` beside them and no case table; its shards have the same columns.

**Reading is validating**: every column must have its documented kind (integer, float, string)
and range, no nulls, per-track constants constant, roles matching track indices, and the case
records well-typed; anything else raises :class:`CaseFormatError` naming the file, the column
(or case) and the problem. Files whose footer claims more rows or decoded bytes than the file
size allows are refused before anything is decoded, so memory stays bounded by a small multiple
of the file size.

Writes are atomic (:func:`merge_env.io.atomic_path`): an interrupted write never leaves a
partial ``*.parquet`` under its final name. Every path argument may also be a URI
(``file://``, ``s3://``, ``gs://``, ...; :func:`merge_env.io.location`): reads, listings and
writes go through the same :mod:`pyarrow.fs` layer for every filesystem.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import Outcome
from merge_env.data.errors import one_line
from merge_env.io import Location, atomic_path, location
from merge_env.tracks import Case, Track

__all__ = [
    "CASE_COLUMNS",
    "CASE_TABLE",
    "CASE_TABLE_COLUMNS",
    "META_DIR",
    "READABLE_VERSIONS",
    "SCHEMA_VERSION",
    "TRACKS_DIR",
    "CaseFormatError",
    "case_shards",
    "cases_to_table",
    "is_case_dir",
    "read_case_table",
    "read_cases",
    "table_to_cases",
    "write_case_dir",
    "write_case_table",
    "write_cases",
]

SCHEMA_VERSION = 2
"""Version of the case schema written by :func:`write_cases` and :func:`write_case_dir`."""
READABLE_VERSIONS: tuple[int, ...] = (1, 2)
"""Schema versions :func:`read_cases` accepts (1: flat directories of shards, no case table)."""

TRACKS_DIR = "tracks"
"""Sub-directory of a case directory holding the shards."""
CASE_TABLE = "cases.parquet"
"""File name of the case table in a case directory."""
META_DIR = "_meta"
"""Sub-directory of a case directory for manifests and summaries (ignored by pyarrow)."""

_KEY_VERSION = b"mergebench.schema_version"
_KEY_FORMAT = b"mergebench.format"
_KEY_CASES = b"mergebench.cases"
_FORMAT_SHARD = b"cases"
_FORMAT_TABLE = b"case_table"

_ROLE_NAMES = ("host", "target", "front", "other")
_INT62 = 1 << 62

# bounds checked on the footer before decoding: a real shard needs ~30 bytes per row
_MIN_ROWS = 65_536
_MAX_ROWS_PER_BYTE = 0.5
_MAX_INFLATION = 64
_INFLATION_SLACK = 1 << 24

CASE_COLUMNS: tuple[str, ...] = (
    "case_index",
    "case_id",
    "track_index",
    "role",
    "vehicle_id",
    "frame",
    "x",
    "y",
    "v",
    "a",
    "lane",
    "length",
    "width",
    "vehicle_class",
)
"""Columns of the tracks table, in file order."""

CASE_TABLE_COLUMNS: tuple[str, ...] = (
    "case_id",
    "shard",
    "outcome",
    "merge_frame",
    "interaction_start",
    "dt",
    "source",
)
"""Leading columns of the case table; the case's meta fields follow, one column per key."""

# column -> (kind, low, high, numpy dtype) ; kind "int" | "float" | "str"
_TRACK_SPEC: dict[str, tuple[str, int | None, int | None, Any]] = {
    "case_index": ("int", 0, (1 << 31) - 1, np.int64),
    "case_id": ("str", None, None, None),
    "track_index": ("int", 0, (1 << 31) - 1, np.int64),
    "role": ("str", None, None, None),
    "vehicle_id": ("int", -(1 << 63), (1 << 63) - 1, np.int64),
    "frame": ("int", -_INT62, _INT62, np.int64),
    "x": ("float", None, None, np.float64),
    "y": ("float", None, None, np.float64),
    "v": ("float", None, None, np.float64),
    "a": ("float", None, None, np.float64),
    "lane": ("int", 0, (1 << 15) - 1, np.int16),
    "length": ("float", None, None, np.float64),
    "width": ("float", None, None, np.float64),
    "vehicle_class": ("int", 0, 127, np.int64),
}
_TABLE_SPEC: dict[str, tuple[str, int | None, int | None, Any]] = {
    "case_id": ("str", None, None, None),
    "shard": ("str", None, None, None),
    "outcome": ("str", None, None, None),
    "merge_frame": ("int", -_INT62, _INT62, np.int64),
    "interaction_start": ("int", -_INT62, _INT62, np.int64),
    "dt": ("float", None, None, np.float64),
    "source": ("str", None, None, None),
}
_PER_TRACK = ("vehicle_id", "length", "width", "vehicle_class")


class CaseFormatError(ValueError):
    """A file is not a readable mergebench case shard (wrong format, version or contents)."""


def _short(val: Any, limit: int = 60) -> str:
    r = repr(val)
    return r if len(r) <= limit else r[: limit - 3] + "..."


# ----------------------------------------------------------------------------- writing
def _schema() -> Any:
    import pyarrow as pa

    return pa.schema(
        [
            ("case_index", pa.int32()),
            ("case_id", pa.dictionary(pa.int32(), pa.string())),
            ("track_index", pa.int32()),
            ("role", pa.dictionary(pa.int8(), pa.string())),
            ("vehicle_id", pa.int64()),
            ("frame", pa.int64()),
            ("x", pa.float64()),
            ("y", pa.float64()),
            ("v", pa.float64()),
            ("a", pa.float64()),
            ("lane", pa.int16()),
            ("length", pa.float64()),
            ("width", pa.float64()),
            ("vehicle_class", pa.int8()),
        ]
    )


def _json_value(case_id: str, key: str, val: Any) -> Any:
    if isinstance(val, (bool, np.bool_)):
        return bool(val)
    if isinstance(val, (int, np.integer)):
        return int(val)
    if isinstance(val, (float, np.floating)):
        f = float(val)
        if not np.isfinite(f):
            raise ValueError(f"case {case_id!r}: meta[{key!r}] = {f} is not finite (JSON)")
        return f
    if isinstance(val, str):
        return val
    raise ValueError(
        f"case {case_id!r}: meta[{key!r}] has type {type(val).__name__}; "
        "meta values must be str, int, float or bool"
    )


def _case_record(case: Case) -> dict[str, Any]:
    meta = {str(k): _json_value(case.case_id, str(k), v) for k, v in case.meta.items()}
    return {
        "case_id": case.case_id,
        "merge_frame": int(case.merge_frame),
        "interaction_start": int(case.interaction_start),
        "outcome": Outcome(case.outcome).value,
        "dt": float(case.dt),
        "source": str(case.source),
        "meta": meta,
    }


def _file_metadata(fmt: bytes, extra: Mapping[bytes, bytes] | None = None) -> dict[bytes, bytes]:
    return {_KEY_FORMAT: fmt, _KEY_VERSION: str(SCHEMA_VERSION).encode(), **(extra or {})}


def cases_to_table(cases: Sequence[Case]) -> Any:
    """The tracks table of ``cases`` as a :class:`pyarrow.Table` with the shard metadata.

    Args:
        cases: the cases, in the order they will be stored.

    Returns:
        A ``pyarrow.Table`` with :data:`CASE_COLUMNS` and the schema metadata described in the
        module docstring.

    Raises:
        ValueError: if an element is not a :class:`Case` or its meta is not JSON-serialisable.
    """
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow as pa

    tracks: list[Track] = []
    case_idx: list[int] = []
    track_idx: list[int] = []
    role_code: list[int] = []
    records = []
    for ci, case in enumerate(cases):
        if not isinstance(case, Case):
            raise ValueError(f"write_cases: element {ci} is a {type(case).__name__}, not a Case")
        records.append(_case_record(case))
        for ti, tr in enumerate((*case.roles, *case.others)):
            tracks.append(tr)
            case_idx.append(ci)
            track_idx.append(ti)
            role_code.append(min(ti, 3))
    counts = np.array([tr.n_frames for tr in tracks], dtype=np.int64)

    def cat(name: str, dtype: Any) -> Any:
        if not tracks:
            return np.zeros(0, dtype=dtype)
        return np.concatenate([getattr(tr, name) for tr in tracks]).astype(dtype, copy=False)

    def rep(vals: Iterable[Any], dtype: Any) -> Any:
        return np.repeat(np.asarray(list(vals), dtype=dtype), counts)

    ids = [c.case_id for c in cases]
    case_index = rep(case_idx, np.int32)
    role_index = rep(role_code, np.int8)
    columns = {
        "case_index": pa.array(case_index, pa.int32()),
        "case_id": pa.DictionaryArray.from_arrays(
            pa.array(case_index, pa.int32()), pa.array(ids, pa.string())
        ),
        "track_index": pa.array(rep(track_idx, np.int32), pa.int32()),
        "role": pa.DictionaryArray.from_arrays(
            pa.array(role_index, pa.int8()), pa.array(list(_ROLE_NAMES), pa.string())
        ),
        "vehicle_id": pa.array(rep((t.vehicle_id for t in tracks), np.int64)),
        "frame": pa.array(cat("frames", np.int64)),
        "x": pa.array(cat("x", np.float64)),
        "y": pa.array(cat("y", np.float64)),
        "v": pa.array(cat("v", np.float64)),
        "a": pa.array(cat("a", np.float64)),
        "lane": pa.array(cat("lane", np.int16)),
        "length": pa.array(rep((t.length for t in tracks), np.float64)),
        "width": pa.array(rep((t.width for t in tracks), np.float64)),
        "vehicle_class": pa.array(rep((t.vehicle_class for t in tracks), np.int8)),
    }
    meta = _file_metadata(
        _FORMAT_SHARD, {_KEY_CASES: json.dumps(records, separators=(",", ":")).encode()}
    )
    return pa.table(columns, schema=_schema().with_metadata(meta))


def _write_table(table: Any, path: str | os.PathLike[str] | Location) -> Path | Location:
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow.parquet as pq

    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    return location(path).plain()


def write_cases(cases: Sequence[Case], path: str | os.PathLike[str] | Location
                ) -> Path | Location:
    """Write ``cases`` to one self-contained Parquet shard at ``path``, atomically.

    The file is written under a hidden temporary name in the same directory, then renamed onto
    ``path`` with :func:`os.replace`; the parent directory is created if needed. The same cases
    always give the same bytes (no timestamps are stored).

    Args:
        cases: the cases to store (may be empty).
        path: destination file (a path or URI); should end in ``.parquet`` to be found by
            directory reads.

    Returns:
        The destination (a ``Path`` for a plain path, else its ``Location``).

    Raises:
        ValueError: if an element is not a Case or its meta cannot be stored.
    """
    return _write_table(cases_to_table(list(cases)), path)


def _meta_column(key: str, values: list[Any]) -> Any:
    """One case-table column for meta ``key`` (``None`` where a case lacks it)."""
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow as pa

    kinds = {type(v) for v in values if v is not None}
    if kinds == {bool}:
        return pa.array(values, pa.bool_())
    if kinds <= {int} and all(v is None or -(1 << 63) <= v < (1 << 63) for v in values):
        return pa.array(values, pa.int64())
    if kinds <= {int, float}:
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    if kinds == {str}:
        return pa.array(values, pa.string())
    # mixed kinds (or ints beyond int64): JSON text, still one readable column
    return pa.array([None if v is None else json.dumps(v) for v in values], pa.string())


def _case_table(rows: Sequence[tuple[str, Mapping[str, Any]]]) -> Any:
    """The case table of ``(shard, record)`` rows (records as stored in shard metadata)."""
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow as pa

    recs = [r for _, r in rows]
    columns: dict[str, Any] = {
        "case_id": pa.array([r["case_id"] for r in recs], pa.string()),
        "shard": pa.array([s for s, _ in rows], pa.string()),
        "outcome": pa.array([r["outcome"] for r in recs], pa.string()),
        "merge_frame": pa.array([r["merge_frame"] for r in recs], pa.int64()),
        "interaction_start": pa.array([r["interaction_start"] for r in recs], pa.int64()),
        "dt": pa.array([float(r["dt"]) for r in recs], pa.float64()),
        "source": pa.array([r.get("source", "") for r in recs], pa.string()),
    }
    keys = sorted({k for r in recs for k in r.get("meta", {})})
    for key in keys:
        if key in columns:
            cid = next(r["case_id"] for r in recs if key in r.get("meta", {}))
            raise ValueError(
                f"case {cid!r}: meta key {key!r} clashes with the case table's column {key!r}"
            )
        columns[key] = _meta_column(key, [r.get("meta", {}).get(key) for r in recs])
    return pa.table(columns).replace_schema_metadata(_file_metadata(_FORMAT_TABLE))


def _parquet_files(d: Location) -> list[Location]:
    """``d``'s ``*.parquet`` files, names starting with ``.`` or ``_`` skipped, sorted."""
    return [q for q in d.glob("*.parquet") if q.name[0] not in "._" and q.is_file()]


def _tracks_shards(out: Location) -> list[Location]:
    return _parquet_files(out / TRACKS_DIR)


def write_case_table(out_dir: str | os.PathLike[str] | Location) -> Path | Location:
    """(Re)write ``out_dir/cases.parquet`` from the shards in ``out_dir/tracks/``, atomically.

    Only the shards' footers are read. Call this after the last shard is written; until then
    the directory reads as unfinished.

    Args:
        out_dir: a case directory, path or URI (its ``tracks/`` may be empty or missing: an
            empty table).

    Returns:
        The case table's path (a ``Path`` for a plain path, else its ``Location``).

    Raises:
        CaseFormatError: if a shard is unreadable (the message names it).
        ValueError: if a meta key clashes with a case-table column.
    """
    out = location(out_dir)
    rows: list[tuple[str, Mapping[str, Any]]] = []
    for shard in _tracks_shards(out):
        _, meta = _open(shard)
        _check_format(meta, str(shard), _FORMAT_SHARD)
        rel = f"{TRACKS_DIR}/{shard.name}"
        rows.extend((rel, rec) for rec in _records(meta, str(shard)))
    return _write_table(_case_table(rows), out / CASE_TABLE)


def write_case_dir(
    out_dir: str | os.PathLike[str] | Location,
    shards: Mapping[str, Sequence[Case]] | Sequence[tuple[str, Sequence[Case]]],
    *,
    replace: bool = False,
) -> Path | Location:
    """Write a case directory: ``tracks/<name>`` per shard, then ``cases.parquet``.

    The case table is removed first and written last, so an interrupted call leaves a
    directory that :func:`read_cases` reports as unfinished, never a mix.

    Args:
        out_dir: the directory, path or URI (created if needed).
        shards: ``{file name: cases}`` (or ``(name, cases)`` pairs), names like
            ``cases-000.parquet`` (no directories, no leading ``.`` or ``_``), in read order.
        replace: remove shards already in ``tracks/`` that are not in ``shards``; without it
            such shards (from another run) are an error, so runs never mix.

    Returns:
        The path of the case table.

    Raises:
        ValueError: on a bad shard name, a directory holding other shards (and not
            ``replace``), one in the flat version-1 layout, or cases that cannot be stored.
    """
    out = location(out_dir)
    items = list(shards.items()) if isinstance(shards, Mapping) else list(shards)
    names = [name for name, _ in items]
    for name in names:
        if (not isinstance(name, str) or "/" in name or "\\" in name or not name
                or name[0] in "._" or not name.endswith(".parquet")):
            raise ValueError(f"shard name {name!r}: expected a plain file name ending .parquet")
    if len(set(names)) != len(names):
        raise ValueError("shard names: each name may appear once")
    flat = [q.name for q in _parquet_files(out) if q.name != CASE_TABLE]
    if flat:
        raise ValueError(
            f"{out}: holds case shards in the flat version-1 layout ({', '.join(flat[:3])}); "
            "write into another directory"
        )
    others = [q for q in _tracks_shards(out) if q.name not in set(names)]
    if others and not replace:
        raise ValueError(
            f"{out}: already holds other case shards ({', '.join(q.name for q in others[:3])}"
            f"{', ...' if len(others) > 3 else ''}); use an empty directory"
        )
    (out / CASE_TABLE).unlink(missing_ok=True)
    for q in others:
        q.unlink()
    for name, cases in items:
        write_cases(cases, out / TRACKS_DIR / name)
    return write_case_table(out)


# ----------------------------------------------------------------------------- reading
def is_case_dir(path: str | os.PathLike[str] | Location) -> bool:
    """Whether ``path`` (a path or URI) is a case directory of version 2 (it has a ``tracks/``
    folder)."""
    return (location(path) / TRACKS_DIR).is_dir()


def case_shards(path: str | os.PathLike[str] | Location) -> list[Path] | list[Location]:
    """The shard files :func:`read_cases` would read from ``path`` (a file or a directory).

    A case directory gives its ``tracks/*.parquet``; another directory (version-1 layout, or
    any folder of shards) its ``*.parquet`` files; names starting with ``.`` or ``_`` are
    skipped; sorted by name. ``Path`` objects for a plain path, ``Location`` objects for a URI.
    """
    return [q.plain() for q in _case_shards(location(path))]  # type: ignore[return-value]


def _case_shards(p: Location) -> list[Location]:
    if p.is_dir():
        if is_case_dir(p):
            return _tracks_shards(p)
        return _parquet_files(p)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such case file or directory")
    return [p]


def _open(path: Location) -> tuple[Any, dict[bytes, bytes]]:
    """Open ``path`` as Parquet and check its footer against the size bounds."""
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow.parquet as pq

    if path.is_dir():
        raise CaseFormatError(f"{path}: is a directory, not a Parquet case file")
    try:
        size = path.size()
        pf = pq.ParquetFile(path.path, filesystem=path.fs)
        md = pf.metadata
        rows = int(md.num_rows)
        inflated = sum(int(md.row_group(i).total_byte_size) for i in range(md.num_row_groups))
        meta = dict(pf.schema_arrow.metadata or {})
    except FileNotFoundError:
        raise
    except Exception as exc:
        raise CaseFormatError(f"{path}: not a Parquet case file ({one_line(exc)})") from exc
    if rows < 0 or rows > max(_MIN_ROWS, size * _MAX_ROWS_PER_BYTE):
        raise CaseFormatError(
            f"{path}: the footer claims {rows} rows in a file of {size} bytes; corrupt or "
            "not a case file"
        )
    if inflated < 0 or inflated > _MAX_INFLATION * size + _INFLATION_SLACK:
        raise CaseFormatError(
            f"{path}: the footer claims {inflated} decoded bytes in a file of {size} bytes; "
            "corrupt or not a case file"
        )
    return pf, meta


def _check_format(meta: Mapping[bytes, bytes], where: str, expect: bytes) -> int:
    """Check format and schema version keys; returns the version."""
    fmt = meta.get(_KEY_FORMAT)
    if fmt != expect:
        if fmt == _FORMAT_TABLE:
            raise CaseFormatError(
                f"{where}: is the case table of a case directory; read the directory instead"
            )
        raise CaseFormatError(
            f"{where}: not a mergebench {'case' if expect == _FORMAT_SHARD else 'case-table'} "
            f"file (no 'mergebench.format={expect.decode()}' metadata)"
        )
    version = meta.get(_KEY_VERSION)
    if version is None:
        raise CaseFormatError(f"{where}: missing 'mergebench.schema_version' metadata")
    try:
        ver = int(version.decode("ascii"))
    except ValueError as exc:
        raise CaseFormatError(f"{where}: unreadable schema version {_short(version)}") from exc
    if ver not in READABLE_VERSIONS:
        raise CaseFormatError(
            f"{where}: case schema version {ver}, this mergebench reads versions "
            f"{', '.join(map(str, READABLE_VERSIONS))}"
        )
    return ver


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and -_INT62 <= v <= _INT62


def _check_record(rec: Any, i: int, where: str) -> dict[str, Any]:
    """A validated case record (the JSON object stored per case)."""
    if not isinstance(rec, dict):
        raise CaseFormatError(
            f"{where}: case record {i} is a JSON {type(rec).__name__}, not an object"
        )
    cid = rec.get("case_id")
    if not isinstance(cid, str) or not cid:
        raise CaseFormatError(f"{where}: case record {i}: case_id must be a non-empty string, "
                              f"got {_short(cid)}")
    who = f"{where}: case {i} ({_short(cid)})"
    for key in ("merge_frame", "interaction_start"):
        if not _is_int(rec.get(key)):
            raise CaseFormatError(f"{who}: {key} must be an integer frame number, "
                                  f"got {_short(rec.get(key))}")
    outcome = rec.get("outcome")
    if outcome not in [o.value for o in Outcome]:
        raise CaseFormatError(f"{who}: outcome must be one of "
                              f"{', '.join(o.value for o in Outcome)}, got {_short(outcome)}")
    dt = rec.get("dt")
    if (not isinstance(dt, (int, float)) or isinstance(dt, bool) or not math.isfinite(dt)
            or dt <= 0):
        raise CaseFormatError(f"{who}: dt must be a positive number of seconds, got {_short(dt)}")
    source = rec.get("source", "")
    if not isinstance(source, str):
        raise CaseFormatError(f"{who}: source must be a string, got {_short(source)}")
    meta = rec.get("meta", {})
    if not isinstance(meta, dict):
        raise CaseFormatError(f"{who}: meta must be a JSON object, got {_short(meta)}")
    for k, v in meta.items():
        ok = isinstance(v, (str, bool, int)) or (isinstance(v, float) and math.isfinite(v))
        if not ok:
            raise CaseFormatError(f"{who}: meta[{_short(k)}] must be a str, int, finite float "
                                  f"or bool, got {_short(v)}")
    return rec


def _records(meta: Mapping[bytes, bytes], where: str) -> list[dict[str, Any]]:
    raw = meta.get(_KEY_CASES)
    if raw is None:
        raise CaseFormatError(f"{where}: missing 'mergebench.cases' metadata")
    try:
        records = json.loads(raw.decode("utf-8"))
    except (ValueError, RecursionError) as exc:
        raise CaseFormatError(
            f"{where}: unreadable 'mergebench.cases' metadata ({one_line(exc, 120)})"
        ) from exc
    if not isinstance(records, list):
        raise CaseFormatError(
            f"{where}: 'mergebench.cases' metadata is a JSON {type(records).__name__}, not a list"
        )
    return [_check_record(rec, i, where) for i, rec in enumerate(records)]


def _kind_ok(typ: Any, kind: str) -> bool:
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow as pa

    t = pa.types
    if kind == "str":
        if t.is_dictionary(typ):
            typ = typ.value_type
        return bool(t.is_string(typ) or t.is_large_string(typ))
    if kind == "int":
        return bool(t.is_integer(typ))
    return bool(t.is_floating(typ) or t.is_integer(typ))


_KIND_WORDS = {"int": "an integer type", "float": "a float type", "str": "strings"}


def _checked_columns(
    table: Any, spec: Mapping[str, tuple[str, int | None, int | None, Any]], where: str
) -> dict[str, Any]:
    """Type / null / range check of ``spec``'s columns; numeric ones come back as numpy."""
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow.compute as pc

    names = table.column_names
    missing = [c for c in spec if c not in names]
    if missing:
        raise CaseFormatError(f"{where}: missing column(s) {', '.join(missing)}")
    out: dict[str, Any] = {}
    for name, (kind, lo, hi, dtype) in spec.items():
        if names.count(name) > 1:
            raise CaseFormatError(f"{where}: column {name!r} appears {names.count(name)} times")
        col = table.column(name)
        if not _kind_ok(col.type, kind):
            raise CaseFormatError(
                f"{where}: column {name!r} has type {col.type}, expected {_KIND_WORDS[kind]}"
            )
        if col.null_count:
            row = pc.index(pc.is_null(col), True).as_py()
            raise CaseFormatError(f"{where}: column {name!r}: null value at row {row}")
        if kind == "str":
            out[name] = col
            continue
        if kind == "int" and len(col):
            mm = pc.min_max(col)
            vmin, vmax = mm["min"].as_py(), mm["max"].as_py()
            if vmin < lo or vmax > hi:
                bad = vmin if vmin < lo else vmax
                row = pc.index(col, bad).as_py()
                raise CaseFormatError(
                    f"{where}: column {name!r}: value {bad} at row {row} outside {lo}..{hi}"
                )
        out[name] = np.asarray(col.to_numpy()).astype(dtype, copy=False)
    return out


def _first_mismatch(col: Any, values: Sequence[str], want: NDArray[np.int64]) -> int | None:
    """First row whose string is not ``values[want[row]]``, or ``None``.

    Rows are matched to the first position of their string in ``values`` (-1 if absent), in
    pyarrow, without decoding the strings into Python objects.
    """
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow as pa
    import pyarrow.compute as pc

    is_dict = pa.types.is_dictionary(col.type)
    value_set = pa.array(list(values), col.type.value_type if is_dict else col.type)

    def codes(arr: Any) -> NDArray[np.int64]:
        found = pc.fill_null(pc.index_in(arr, value_set=value_set), -1)
        return np.asarray(found.to_numpy(zero_copy_only=False), dtype=np.int64)

    parts = [codes(ch.dictionary)[ch.indices.to_numpy(zero_copy_only=False)] if is_dict
             else codes(ch) for ch in col.chunks]  # indices were validated (full=True)
    got = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
    bad = np.flatnonzero(got != want)
    return int(bad[0]) if bad.size else None


def _constant_per_track(arrays: Mapping[str, Any], starts: NDArray[np.int64], where: str,
                        ci: NDArray[np.int64], ti: NDArray[np.int64]) -> None:
    n = len(ci)
    if n < 2:
        return
    inner = np.ones(n - 1, dtype=bool)
    inner[starts[1:] - 1] = False  # pairs (r-1, r) where r starts a new track
    for name in _PER_TRACK:
        arr = arrays[name]
        same = arr[1:] == arr[:-1]
        if arr.dtype.kind == "f":
            same |= np.isnan(arr[1:]) & np.isnan(arr[:-1])
        bad = np.flatnonzero(inner & ~same)
        if bad.size:
            r = int(bad[0]) + 1
            raise CaseFormatError(
                f"{where}: column {name!r}: changes within track {int(ti[r])} of case index "
                f"{int(ci[r])} at row {r} ({arr[r - 1]} then {arr[r]})"
            )


def table_to_cases(table: Any, where: str = "<table>") -> list[Case]:
    """Rebuild the cases of a tracks table carrying shard metadata (see :func:`cases_to_table`).

    Args:
        table: a ``pyarrow.Table`` as written by :func:`write_cases`.
        where: name used in error messages (the file).

    Raises:
        CaseFormatError: on a missing / unknown schema version, a missing column, a column of
            the wrong kind, a null, a value out of range (``lane`` 0..32767, ``vehicle_class``
            0..127, indices >= 0), ill-typed case records, or inconsistent contents; the
            message names the file, the column or case and the problem.
    """
    meta = table.schema.metadata or {}
    _check_format(meta, where, _FORMAT_SHARD)
    records = _records(meta, where)
    try:
        table.validate(full=True)  # e.g. dictionary indices out of range in corrupt pages
    except Exception as exc:
        raise CaseFormatError(f"{where}: corrupt column data ({one_line(exc)})") \
            from exc
    arrays = _checked_columns(table, _TRACK_SPEC, where)
    n = table.num_rows
    ci, ti = arrays["case_index"], arrays["track_index"]
    if n:
        key = ci * (1 << 31) + ti
        if np.any(np.diff(key) < 0):
            raise CaseFormatError(f"{where}: rows are not grouped by case_index, track_index")
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        if int(ci[-1]) >= len(records):
            raise CaseFormatError(
                f"{where}: column 'case_index': value {int(ci[-1])} but only {len(records)} "
                "case record(s)"
            )
    else:
        starts = np.zeros(0, dtype=np.int64)
    ends = np.r_[starts[1:], n].astype(np.int64)
    ids = [r["case_id"] for r in records]
    first = {cid: i for i, cid in reversed(list(enumerate(ids)))}
    if n:
        want = np.array([first[cid] for cid in ids], dtype=np.int64)[ci]
        r = _first_mismatch(arrays["case_id"], ids, want)
        if r is not None:
            raise CaseFormatError(
                f"{where}: column 'case_id': {_short(arrays['case_id'][r].as_py())} at row {r}, "
                f"but case index {int(ci[r])} is {_short(ids[ci[r]])} in the case records"
            )
        want = np.minimum(ti, 3)
        r = _first_mismatch(arrays["role"], _ROLE_NAMES, want)
        if r is not None:
            raise CaseFormatError(
                f"{where}: column 'role': {_short(arrays['role'][r].as_py())} at row {r} for "
                f"track_index {int(ti[r])} (expected {_ROLE_NAMES[want[r]]!r})"
            )
    _constant_per_track(arrays, starts, where, ci, ti)
    by_case: list[list[Track]] = [[] for _ in records]
    for s, e in zip(starts.tolist(), ends.tolist()):
        c = int(ci[s])
        try:
            tr = Track(
                vehicle_id=int(arrays["vehicle_id"][s]),
                frames=arrays["frame"][s:e],
                x=arrays["x"][s:e],
                y=arrays["y"][s:e],
                v=arrays["v"][s:e],
                a=arrays["a"][s:e],
                lane=arrays["lane"][s:e],
                length=float(arrays["length"][s]),
                width=float(arrays["width"][s]),
                vehicle_class=int(arrays["vehicle_class"][s]),
            )
        except ValueError as exc:
            raise CaseFormatError(f"{where}: case index {c}, track {int(ti[s])}: {exc}") from exc
        if int(ti[s]) != len(by_case[c]):
            raise CaseFormatError(
                f"{where}: case index {c}: track_index {int(ti[s])} out of sequence"
            )
        by_case[c].append(tr)
    out = []
    for c, (rec, trs) in enumerate(zip(records, by_case)):
        try:
            if len(trs) < 3:
                raise ValueError(f"needs host, target and front tracks, found {len(trs)}")
            out.append(
                Case(
                    case_id=rec["case_id"],
                    host=trs[0],
                    target=trs[1],
                    front=trs[2],
                    others=tuple(trs[3:]),
                    merge_frame=rec["merge_frame"],
                    interaction_start=rec["interaction_start"],
                    outcome=Outcome(rec["outcome"]),
                    dt=float(rec["dt"]),
                    source=rec.get("source", ""),
                    meta=dict(rec.get("meta", {})),
                )
            )
        except ValueError as exc:
            raise CaseFormatError(f"{where}: case {c} ({rec['case_id']!r}): {exc}") from exc
    return out


def _read_shard(shard: Location) -> list[Case]:
    pf, meta = _open(shard)
    _check_format(meta, str(shard), _FORMAT_SHARD)
    names = pf.schema_arrow.names
    missing = [c for c in CASE_COLUMNS if c not in names]
    if missing:
        raise CaseFormatError(f"{shard}: missing column(s) {', '.join(missing)}")
    try:
        table = pf.read(columns=list(CASE_COLUMNS))
    except Exception as exc:
        raise CaseFormatError(f"{shard}: unreadable Parquet data ({one_line(exc)})") \
            from exc
    return table_to_cases(table, where=str(shard))


def _read_table_file(path: Location) -> Any:
    """The validated case table of a case directory (``cases.parquet``)."""
    pf, meta = _open(path)
    _check_format(meta, str(path), _FORMAT_TABLE)
    try:
        table = pf.read()
        table.validate(full=True)
    except Exception as exc:
        raise CaseFormatError(f"{path}: unreadable Parquet data ({one_line(exc)})") \
            from exc
    _checked_columns(table, _TABLE_SPEC, str(path))
    return table


def read_case_table(path: str | os.PathLike[str] | Location) -> Any:
    """The case table (one row per case) of a case directory, a folder of shards or a shard.

    For a case directory this is its ``cases.parquet`` (validated); otherwise it is built
    from the shards' case records (footers only, nothing else decoded). Columns:
    :data:`CASE_TABLE_COLUMNS`, then one per meta key (see ``docs/data-format.md``).

    Returns:
        A ``pyarrow.Table`` (``.to_pandas()`` for a DataFrame).

    Raises:
        FileNotFoundError: if ``path`` does not exist, or a case directory has no case table.
        CaseFormatError: if a file is unreadable or malformed (the message names it).
    """
    p = location(path)
    if p.is_dir() and is_case_dir(p):
        table_path = p / CASE_TABLE
        if not table_path.is_file():
            raise FileNotFoundError(
                f"{p}: has {TRACKS_DIR}/ but no {CASE_TABLE}: an unfinished write (run the "
                "command that wrote it again)"
            )
        return _read_table_file(table_path)
    rows: list[tuple[str, Mapping[str, Any]]] = []
    for shard in _case_shards(p):
        _, meta = _open(shard)
        _check_format(meta, str(shard), _FORMAT_SHARD)
        rows.extend((shard.name, rec) for rec in _records(meta, str(shard)))
    try:
        return _case_table(rows)
    except ValueError as exc:
        raise CaseFormatError(f"{p}: {exc}") from exc


def _check_against_table(cases: Sequence[tuple[str, Case]], table: Any, where: str) -> None:
    cols = {c: table.column(c).to_pylist() for c in CASE_TABLE_COLUMNS}
    if len(cols["case_id"]) != len(cases):
        raise CaseFormatError(
            f"{where}: lists {len(cols['case_id'])} case(s) but {TRACKS_DIR}/ holds "
            f"{len(cases)}; the case table does not match the shards"
        )
    for i, (shard, case) in enumerate(cases):
        got = (case.case_id, shard, case.outcome.value, case.merge_frame,
               case.interaction_start, case.dt, case.source)
        for col, val in zip(CASE_TABLE_COLUMNS, got):
            if cols[col][i] != val:
                raise CaseFormatError(
                    f"{where}: row {i} ({_short(cols['case_id'][i])}): {col} is "
                    f"{_short(cols[col][i])} but {shard} holds {_short(val)}; the case table "
                    "does not match the shards"
                )


def read_cases(path: str | os.PathLike[str] | Location) -> list[Case]:
    """Read the cases of a case directory, a folder of shards, or one shard.

    Args:
        path: a path or URI: a case directory (``tracks/`` + ``cases.parquet``: its shards are read in name
            order and checked against the case table), any other directory (its ``*.parquet``
            shards, names starting with ``.`` or ``_`` skipped, in name order; the version-1
            layout) or a shard file.

    Returns:
        The cases, shard by shard, in stored order.

    Raises:
        FileNotFoundError: if ``path`` does not exist, or a case directory has no case table
            (an unfinished write).
        CaseFormatError: (a ``ValueError``) if a file is not a case shard, has an unknown
            schema version, a column of the wrong type or range, or inconsistent contents;
            the message names the file and the column or case.
    """
    p = location(path)
    table = read_case_table(p) if p.is_dir() and is_case_dir(p) else None
    pairs: list[tuple[str, Case]] = []
    for shard in _case_shards(p):
        rel = f"{TRACKS_DIR}/{shard.name}" if table is not None else shard.name
        pairs.extend((rel, c) for c in _read_shard(shard))
    if table is not None:
        _check_against_table(pairs, table, str(p / CASE_TABLE))
    return [c for _, c in pairs]
