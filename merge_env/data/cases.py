"""The on-disk case format: Parquet shards of merge cases (docs/DESIGN.md section 3).

One shard is one Parquet file holding any number of :class:`~merge_env.tracks.Case` objects.

**Tracks table** (one row per vehicle per frame; rows grouped by case, then track, then frame):

==================  ========  =================================================================
column              type      meaning
==================  ========  =================================================================
``case_index``      int32     position of the case in the shard (0-based)
``case_id``         string    the case's identifier (dictionary encoded)
``track_index``     int32     0 host, 1 target, 2 front, 3.. the case's ``others`` in order
``role``            string    ``host`` / ``target`` / ``front`` / ``other`` (dictionary encoded)
``vehicle_id``      int64     the vehicle's identifier in its source
``frame``           int64     frame number (consecutive within a track)
``x``               float64   longitudinal position of the front centre [m]
``y``               float64   lateral position of the front centre [m]
``v``               float64   longitudinal speed [m/s]
``a``               float64   longitudinal acceleration [m/s^2]
``lane``            int16     NGSIM lane number (0 = off the modelled lanes)
``length``          float64   body length [m] (constant per track)
``width``           float64   body width [m] (constant per track)
``vehicle_class``   int8      NGSIM v_Class (1 motorcycle, 2 auto, 3 truck)
==================  ========  =================================================================

**Case-level fields** live in the file's key-value metadata under ``mergebench.cases`` as a JSON
list, one object per case in ``case_index`` order, with keys ``case_id``, ``merge_frame``,
``interaction_start``, ``outcome`` (``yield`` / ``pass``), ``dt`` [s], ``source`` and ``meta``
(a JSON object of str / int / float / bool values). The key ``mergebench.schema_version`` holds
:data:`SCHEMA_VERSION` as a decimal string and ``mergebench.format`` holds ``"cases"``.

Floats are stored as float64 and meta floats through JSON's shortest round-trip repr, so
``read_cases(write_cases(cases))`` gives back equal cases exactly (``Case.equals(atol=0)``).

Writes are atomic: the shard is written under a hidden temporary name in the target directory
and moved into place with :func:`os.replace`, so an interrupted write never leaves a partial
``*.parquet`` file. :func:`read_cases` on a directory reads every ``*.parquet`` shard (hidden
files excluded) in sorted name order.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from merge_env.config import Outcome
from merge_env.io import atomic_path
from merge_env.tracks import Case, Track

__all__ = [
    "CASE_COLUMNS",
    "SCHEMA_VERSION",
    "CaseFormatError",
    "case_shards",
    "cases_to_table",
    "read_cases",
    "table_to_cases",
    "write_cases",
]

SCHEMA_VERSION = 1
"""Version of the case schema written by :func:`write_cases`; readers reject other versions."""

_KEY_VERSION = b"mergebench.schema_version"
_KEY_FORMAT = b"mergebench.format"
_KEY_CASES = b"mergebench.cases"

_ROLE_NAMES = ("host", "target", "front")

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


class CaseFormatError(ValueError):
    """A file is not a readable mergebench case shard (wrong format, version or contents)."""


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
            pa.array(role_index, pa.int8()), pa.array([*_ROLE_NAMES, "other"], pa.string())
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
    meta = {
        _KEY_FORMAT: b"cases",
        _KEY_VERSION: str(SCHEMA_VERSION).encode(),
        _KEY_CASES: json.dumps(records, separators=(",", ":")).encode(),
    }
    return pa.table(columns, schema=_schema().with_metadata(meta))


def write_cases(cases: Sequence[Case], path: str | os.PathLike[str]) -> Path:
    """Write ``cases`` to one Parquet shard at ``path``, atomically.

    The file is written under a hidden temporary name in the same directory, then renamed onto
    ``path`` with :func:`os.replace`; the parent directory is created if needed.

    Args:
        cases: the cases to store (may be empty).
        path: destination file; should end in ``.parquet`` to be found by directory reads.

    Returns:
        The destination path.

    Raises:
        ValueError: if an element is not a Case or its meta cannot be stored.
    """
    import pyarrow.parquet as pq

    path = Path(path)
    table = cases_to_table(list(cases))
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    return path


def case_shards(path: str | os.PathLike[str]) -> list[Path]:
    """The shard files :func:`read_cases` would read from ``path`` (a file or a directory)."""
    p = Path(path)
    if p.is_dir():
        return sorted(q for q in p.glob("*.parquet") if not q.name.startswith(".") and q.is_file())
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such case file or directory")
    return [p]


def _metadata(path: Path) -> tuple[dict[bytes, bytes], Any]:
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(path)
    except Exception as exc:
        raise CaseFormatError(f"{path}: not a Parquet case file ({exc})") from exc
    meta = pf.schema_arrow.metadata or {}
    return meta, pf


def table_to_cases(table: Any, where: str = "<table>") -> list[Case]:
    """Rebuild the cases of a tracks table carrying shard metadata (see :func:`cases_to_table`).

    Args:
        table: a ``pyarrow.Table`` as written by :func:`write_cases`.
        where: name used in error messages (the file).

    Raises:
        CaseFormatError: on a missing / wrong schema version, missing columns or inconsistent
            contents (the message names the file, the case and the problem).
    """
    meta = table.schema.metadata or {}
    if meta.get(_KEY_FORMAT) != b"cases":
        raise CaseFormatError(
            f"{where}: not a mergebench case file (no 'mergebench.format=cases' metadata)"
        )
    version = meta.get(_KEY_VERSION)
    if version is None:
        raise CaseFormatError(f"{where}: missing 'mergebench.schema_version' metadata")
    try:
        ver = int(version.decode())
    except ValueError as exc:
        raise CaseFormatError(f"{where}: unreadable schema version {version!r}") from exc
    if ver != SCHEMA_VERSION:
        raise CaseFormatError(
            f"{where}: case schema version {ver}, this mergebench reads version {SCHEMA_VERSION}"
        )
    missing = [c for c in CASE_COLUMNS if c not in table.column_names]
    if missing:
        raise CaseFormatError(f"{where}: missing column(s) {', '.join(missing)}")
    try:
        records = json.loads(meta.get(_KEY_CASES, b"").decode())
        if not isinstance(records, list):
            raise TypeError("not a list")
    except (ValueError, TypeError) as exc:
        raise CaseFormatError(f"{where}: unreadable 'mergebench.cases' metadata ({exc})") from exc

    def col(name: str, dtype: Any) -> Any:
        return table.column(name).to_numpy().astype(dtype, copy=False)

    n = table.num_rows
    ci = col("case_index", np.int64)
    ti = col("track_index", np.int64)
    if n:
        key = ci * (1 << 31) + ti
        if np.any(np.diff(key) < 0):
            raise CaseFormatError(f"{where}: rows are not grouped by case_index, track_index")
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    else:
        starts = np.zeros(0, dtype=np.int64)
    ends = np.r_[starts[1:], n].astype(np.int64)
    arrays = {
        "vehicle_id": col("vehicle_id", np.int64),
        "frame": col("frame", np.int64),
        "x": col("x", np.float64),
        "y": col("y", np.float64),
        "v": col("v", np.float64),
        "a": col("a", np.float64),
        "lane": col("lane", np.int16),
        "length": col("length", np.float64),
        "width": col("width", np.float64),
        "vehicle_class": col("vehicle_class", np.int64),
    }
    if n and (ci[-1] >= len(records) or ci[0] < 0):
        raise CaseFormatError(
            f"{where}: case_index {int(ci[-1])} but only {len(records)} case record(s)"
        )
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
                    merge_frame=int(rec["merge_frame"]),
                    interaction_start=int(rec["interaction_start"]),
                    outcome=Outcome(rec["outcome"]),
                    dt=float(rec["dt"]),
                    source=str(rec.get("source", "")),
                    meta=dict(rec.get("meta", {})),
                )
            )
        except (ValueError, KeyError, TypeError) as exc:
            cid = rec.get("case_id", "?") if isinstance(rec, dict) else "?"
            raise CaseFormatError(f"{where}: case {c} ({cid!r}): {exc}") from exc
    return out


def read_cases(path: str | os.PathLike[str]) -> list[Case]:
    """Read the cases of one shard, or of every ``*.parquet`` shard in a directory.

    Args:
        path: a shard file, or a directory whose ``*.parquet`` files (hidden ones excluded) are
            read in sorted name order.

    Returns:
        The cases, shard by shard, in stored order.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        CaseFormatError: (a ``ValueError``) if a file is not a case shard, has no or another
            schema version, or its contents are inconsistent; the message names the file.
    """
    out: list[Case] = []
    for shard in case_shards(path):
        meta, pf = _metadata(shard)
        if meta.get(_KEY_FORMAT) != b"cases":
            raise CaseFormatError(
                f"{shard}: not a mergebench case file (no 'mergebench.format=cases' metadata)"
            )
        out.extend(table_to_cases(pf.read(), where=str(shard)))
    return out
