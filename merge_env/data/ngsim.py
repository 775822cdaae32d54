"""NGSIM trajectory files: reader (three forms) and writer (docs/DESIGN.md section 3).

**Forms read** (detected from the first non-empty line):

* ``txt``: the original whitespace-separated files (``trajectories-0400-0415.txt``), 18 columns,
  no header.
* ``csv``: comma-separated with a header row (header spelling varies; see :data:`ALIASES`).
* ``combined``: the combined CSV of data.transportation.gov with the extra columns ``O_Zone,
  D_Zone, Int_ID, Section_ID, Direction, Movement, Location``; rows are filtered by ``Location``
  (``i-80``, ``us-101``; matched case-insensitively).

Columns (units as recorded): Vehicle_ID, Frame_ID, Total_Frames, Global_Time [ms], Local_X,
Local_Y [ft, front centre], Global_X, Global_Y [ft], v_Length, v_Width [ft], v_Class (1
motorcycle, 2 auto, 3 truck), v_Vel [ft/s], v_Acc [ft/s^2], Lane_ID, Preceding, Following (0 =
none), Space_Headway [ft], Time_Headway [s] (9999.99 = none).

**Conversion** to the road frame in SI: ``x = Local_Y * 0.3048`` (longitudinal), ``y = Local_X *
0.3048`` (lateral, toward the ramp), 1 ft = 0.3048 m exactly.

**Defects handled**: repeated rows (same vehicle and frame; the first is kept, the rest counted
as ``duplicate_rows``); Vehicle_ID reused (vehicles are keyed by (file, recording period,
Vehicle_ID), the period being ``Global_Time - Frame_ID * dt``, constant within one 15-minute
recording, so the combined file's periods stay apart; a Vehicle_ID whose frames jump by more
than ``split_gap`` frames is split into separate vehicles too); noisy positions (smoothed
before speeds and accelerations are derived, see :class:`Smoothing`).

**Smoothing**: Savitzky-Golay on ``x`` and ``y``, with speed and acceleration taken as the first
and second derivative of the same local polynomial fit. :func:`savgol_segments` computes exactly
what :func:`scipy.signal.savgol_filter` (``mode="interp"``) gives per vehicle, vectorised over
all vehicles at once (a per-vehicle scipy loop took ~10 s on a 1.2-million-row file). It was chosen over the Thiemann-Treiber-Kesting moving average because (1) it preserves the
level and curvature of genuine manoeuvres (stop-and-go braking, the lane-change S curve) that a
moving average flattens, (2) position, speed and acceleration come from one fit and so stay
mutually consistent, and (3) ``mode="interp"`` treats the track ends without the shrinking
window of TTK. Defaults: a 2.1 s window (21 frames, the order of TTK's recommended 1 s
position / 2 s acceleration kernels) and polynomial order 3. Speeds below zero after smoothing
(standstill noise) are clipped to 0.

**Bad input** (the policy, tested in ``tests/merge_env/data/test_ngsim.py`` and fuzzed in
``test_fuzz_readers.py``): a file-level problem raises :class:`NgsimFormatError` with one line
naming the file, the line (physical line number, blank lines counted) and, where there is one,
the column; nothing is skipped silently and nothing is wrapped:

* an empty file, not NGSIM, a missing or repeated column in the header;
* a row with the wrong number of fields (a missing last field, extra fields: one or a million);
* a byte that is not UTF-8 (``line N: byte 0xff at character C is not UTF-8 text``);
* a non-numeric or missing value in a numeric column;
* an integer column out of range or not integral (never wrapped): Vehicle_ID 0..2^53,
  Frame_ID 0..2^31-1, Lane_ID 0..32767, v_Class 0..127; a non-finite Global_Time;
* a combined file holding several locations when none is chosen (``--location`` at the CLI).

A bad vehicle in a good file is skipped, counted by reason in :attr:`NgsimData.skipped` and
described in :attr:`NgsimData.problems` (file, vehicle, line or frame); with ``strict=True``
it raises instead. Reasons: ``non_finite_value`` (``inf`` / ``1e400`` in Local_X, Local_Y,
v_Length, v_Width, v_Vel or v_Acc, or values too large to smooth), ``conflicting_rows`` (two
rows for one vehicle and frame that disagree, e.g. a Vehicle_ID reused by two vehicles in one
recording period), ``frames_out_of_order``, ``frame_gap``, ``position_jump`` (more than
``max_jump``), ``impossible_speed``, ``bad_dimensions``, ``too_short``. Identical repeated
rows are dropped and counted as ``duplicate_rows`` (rows, not vehicles; no message).

Reading is chunked (pandas' C parser with explicit float64 dtypes, ``chunksize`` rows at a
time, only the needed columns kept), so a 15-minute file of ~1.2 million rows is read with a
few hundred MB of memory. Every column is parsed (no ``usecols``), so a row with extra fields
is rejected as soon as it is read: memory stays within a small multiple of the file size
(with ``usecols`` pandas accepted such rows, at ~46 kB per extra field). The slow path that
describes a failure reads one line at a time.
"""

from __future__ import annotations

import csv
import enum
import os
import re
import warnings
from array import array
from collections.abc import Iterator, Sequence
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from merge_env.data.errors import one_line
from merge_env.io import Location, atomic_path
from merge_env.io import location as resolve_location
from merge_env.tracks import MAX_SPEED, Case, Track

__all__ = [
    "ALIASES",
    "FT",
    "NGSIM_COLUMNS",
    "NO_SMOOTHING",
    "CaseLayout",
    "NgsimData",
    "NgsimForm",
    "NgsimFormatError",
    "NgsimNoise",
    "Smoothing",
    "SmoothingMethod",
    "layout_cases",
    "ngsim_columns",
    "read_ngsim",
    "savgol_segments",
    "write_ngsim",
    "write_ngsim_columns",
]

FT = 0.3048
"""One foot in metres (exact)."""

NGSIM_COLUMNS: tuple[str, ...] = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
)
"""The 18 columns of the original files, in order (canonical spelling)."""

COMBINED_EXTRA: tuple[str, ...] = (
    "O_Zone",
    "D_Zone",
    "Int_ID",
    "Section_ID",
    "Direction",
    "Movement",
    "Location",
)
"""Extra columns of the combined CSV."""

ALIASES: dict[str, str] = {
    **{c.lower(): c for c in NGSIM_COLUMNS + COMBINED_EXTRA},
    "veh_id": "Vehicle_ID",
    "vehicleid": "Vehicle_ID",
    "vehicle id": "Vehicle_ID",
    "frame": "Frame_ID",
    "frameid": "Frame_ID",
    "frame id": "Frame_ID",
    "total_frame": "Total_Frames",
    "globaltime": "Global_Time",
    "epoch_ms": "Global_Time",
    "v_len": "v_Length",
    "vehicle_length": "v_Length",
    "v_wid": "v_Width",
    "vehicle_width": "v_Width",
    "vehicle_class": "v_Class",
    "v_velocity": "v_Vel",
    "vehicle_velocity": "v_Vel",
    "v_acceleration": "v_Acc",
    "vehicle_acceleration": "v_Acc",
    "lane": "Lane_ID",
    "laneid": "Lane_ID",
    "preceeding": "Preceding",
    "preceding_vehicle": "Preceding",
    "following_vehicle": "Following",
    "space_hdwy": "Space_Headway",
    "spacing": "Space_Headway",
    "time_hdwy": "Time_Headway",
    "headway": "Time_Headway",
}
"""Lower-cased header spellings seen in circulation -> canonical column name."""

_OPTIONAL = ("Total_Frames", "Global_Time", "Global_X", "Global_Y", "Preceding", "Following",
             "Space_Headway", "Time_Headway")  # a header may leave these out
_REQUIRED = tuple(c for c in NGSIM_COLUMNS if c not in _OPTIONAL)
_NO_PRECEDING_TIME = 9999.99


class NgsimForm(str, enum.Enum):
    """The three forms of NGSIM trajectory files."""

    TXT = "txt"
    """Original whitespace-separated text, 18 columns, no header."""
    CSV = "csv"
    """Comma-separated with a header row."""
    COMBINED = "combined"
    """Combined CSV with O_Zone ... Location columns (several locations in one file)."""


class NgsimFormatError(ValueError):
    """A file is not a usable NGSIM trajectory file; the message names file, line and problem."""


class SmoothingMethod(str, enum.Enum):
    """How positions are smoothed before speeds and accelerations are derived."""

    SAVGOL = "savgol"
    """Savitzky-Golay filter; v and a are the derivatives of the local polynomial fit."""
    NONE = "none"
    """Positions kept as recorded; v and a taken from the v_Vel / v_Acc columns."""


@dataclass(frozen=True)
class Smoothing:
    """Smoothing of recorded positions.

    Attributes:
        method: :class:`SmoothingMethod`.
        window: Savitzky-Golay window length [s]; rounded to an odd number of frames and
            shrunk for shorter tracks.
        polyorder: order of the local polynomial (must be < the window in frames).
    """

    method: SmoothingMethod = SmoothingMethod.SAVGOL
    window: float = 2.1
    polyorder: int = 3

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", SmoothingMethod(self.method))
        if not (np.isfinite(self.window) and self.window > 0):
            raise ValueError(f"Smoothing.window: must be a positive time in s, got {self.window}")
        if not (isinstance(self.polyorder, int) and 1 <= self.polyorder <= 5):
            raise ValueError(f"Smoothing.polyorder: must be an int in 1..5, got {self.polyorder}")


NO_SMOOTHING = Smoothing(method=SmoothingMethod.NONE)


@dataclass(frozen=True, eq=False)
class NgsimData:
    """The vehicles of one NGSIM file in SI units, one row per vehicle per frame.

    Attributes:
        file: the source file path.
        form: the detected :class:`NgsimForm`.
        location: the ``Location`` kept (combined form), else ``None``.
        table: columns ``key`` (int64, vehicle key unique within the file), ``vehicle_id``
            (int64, NGSIM Vehicle_ID), ``frame`` (int64), ``x``, ``y`` [m], ``v`` [m/s],
            ``a`` [m/s^2] (float64), ``lane`` (int16), ``length``, ``width`` [m] (float64),
            ``vehicle_class`` (int8); sorted by ``key`` then ``frame``, frames consecutive
            within a key.
        starts: ``(V,)`` first row of each vehicle key in ``table``.
        ends: ``(V,)`` one past the last row of each vehicle key.
        n_rows: data rows read (after the location filter, before de-duplication).
        skipped: vehicles (or rows, for ``duplicate_rows``) dropped, by reason.
        problems: one message per skipped vehicle naming file, vehicle and problem.
        dt: frame period [s] (0.1 for NGSIM).
    """

    file: str
    form: NgsimForm
    location: str | None
    table: Any
    starts: NDArray[np.int64]
    ends: NDArray[np.int64]
    n_rows: int
    skipped: dict[str, int] = field(default_factory=dict)
    problems: tuple[str, ...] = ()
    dt: float = 0.1

    @property
    def n_vehicles(self) -> int:
        """Number of distinct vehicles read."""
        return int(self.starts.shape[0])

    def track(self, i: int) -> Track:
        """The :class:`Track` of the ``i``-th vehicle key."""
        s, e = int(self.starts[i]), int(self.ends[i])
        t = self.table
        return Track(
            vehicle_id=int(t["vehicle_id"].iat[s]),
            frames=t["frame"].to_numpy()[s:e],
            x=t["x"].to_numpy()[s:e],
            y=t["y"].to_numpy()[s:e],
            v=t["v"].to_numpy()[s:e],
            a=t["a"].to_numpy()[s:e],
            lane=t["lane"].to_numpy()[s:e],
            length=float(t["length"].iat[s]),
            width=float(t["width"].iat[s]),
            vehicle_class=int(t["vehicle_class"].iat[s]),
        )

    def tracks(self) -> list[Track]:
        """All vehicles as :class:`Track` objects, in key order."""
        return [self.track(i) for i in range(self.n_vehicles)]


# ---------------------------------------------------------------------------- lines
_FIELD = re.compile(r"[^ \t]+")
_NOT_UTF8 = re.compile("[\udc80-\udcff]")
_MAX_HEADER_FIELDS = 200
"""A first line with more fields than this is not an NGSIM header or row (not split further)."""


def _lines(path: Path) -> Iterator[tuple[int, str]]:
    """Physical lines ``(number from 1, text without terminator)``, split where pandas' parser
    splits them (``\\n``, ``\\r\\n`` or ``\\r``). Bytes that are not UTF-8 are kept as lone
    surrogates (see :func:`_not_utf8`). One line at a time: memory is bounded by the longest
    line."""
    with open(path, encoding="utf-8", errors="surrogateescape", newline=None) as fh:
        for i, line in enumerate(fh, start=1):
            text = line.rstrip("\n")
            yield i, (text.lstrip("\ufeff") if i == 1 else text)


def _blank(text: str) -> bool:
    """Whether pandas skips the line as blank (spaces and tabs only)."""
    return not text.strip(" \t")


def _not_utf8(text: str) -> str | None:
    """Description of the first byte of ``text`` that is not UTF-8, or None."""
    m = _NOT_UTF8.search(text)
    if m is None:
        return None
    return (f"byte 0x{ord(m.group()) - 0xDC00:02x} at character {m.start() + 1} is not UTF-8 "
            "text")


def _fields(text: str, sep: str) -> list[str]:
    """The fields of one line as pandas splits them (``sep`` = ``r"\\s+"``, ``","`` or tab)."""
    if sep == r"\s+":
        return _FIELD.findall(text)
    if '"' in text:
        return next(csv.reader([text], delimiter=sep))
    return text.split(sep)


def _count_fields(text: str, sep: str) -> int:
    """``len(_fields(text, sep))`` without building the list for an unquoted line."""
    if sep == r"\s+":
        return sum(1 for _ in _FIELD.finditer(text))
    if '"' in text:
        return len(_fields(text, sep))
    return text.count(sep) + 1


def _is_number(tok: str) -> bool:
    """Whether pandas' C parser reads ``tok`` as a float64 (no ``nan``, no ``1_000``)."""
    t = tok.strip()
    if not t or "_" in t or t.lstrip("+-").lower() == "nan":
        return False
    try:
        float(t)
    except ValueError:
        return False
    return True


class _DataLines:
    """Physical line number of each data row (pandas skips blank lines, so ``row + offset``
    is wrong after one). Built on first use only: messages are rare, files are long."""

    def __init__(self, path: Path, header_line: int) -> None:
        self.path, self.header_line = path, header_line
        self._numbers: NDArray[np.int64] | None = None

    def __call__(self, row: int) -> int:
        if self._numbers is None:
            nums = array("q", (n for n, text in _lines(self.path)
                               if n > self.header_line and not _blank(text)))
            self._numbers = np.frombuffer(nums, dtype=np.int64) if nums else np.zeros(0, np.int64)
        r = int(row)
        return int(self._numbers[r]) if r < self._numbers.shape[0] else r + self.header_line + 1


# ---------------------------------------------------------------------------- detection
def _detect(path: Path) -> tuple[NgsimForm, list[str], str, int]:
    """Form, canonical column names, separator, header line number (0 = no header).

    Also checks the first data row's field count: pandas would take one extra field there
    as the row index (or drop it), silently shifting every column.
    """
    with closing(_lines(path)) as lines:
        first = next(((n, t) for n, t in lines if not _blank(t) or n > 1000), None)
        if first is None or _blank(first[1]):
            raise NgsimFormatError(f"{path}: empty file (no data rows)")
        lineno, line = first
        bad = _not_utf8(line)
        if bad:
            raise NgsimFormatError(f"{path}: line {lineno}: {bad}")
        line = line.strip()
        sep = "," if "," in line else ("\t" if "\t" in line else r"\s+")
        n = _count_fields(line, sep)
        if n > _MAX_HEADER_FIELDS:
            raise NgsimFormatError(
                f"{path}: line {lineno}: not an NGSIM trajectory file (the first line has "
                f"{n:,} fields; NGSIM has {len(NGSIM_COLUMNS)}, the combined CSV "
                f"{len(NGSIM_COLUMNS) + len(COMBINED_EXTRA)})")
        tokens = [t.strip().strip('"') for t in _fields(line, sep)]
        if all(_is_number(t) for t in tokens if t):
            if n != len(NGSIM_COLUMNS):
                raise NgsimFormatError(
                    f"{path}: line {lineno}: not an NGSIM trajectory file: a headerless row has "
                    f"{n} fields, the original format has {len(NGSIM_COLUMNS)}"
                )
            return (NgsimForm.TXT if sep == r"\s+" else NgsimForm.CSV), list(NGSIM_COLUMNS), sep, 0
        names = [ALIASES.get(t.lower().strip(), t) for t in tokens]
        known = [c for c in names if c in NGSIM_COLUMNS]
        if len(known) < 3:
            raise NgsimFormatError(
                f"{path}: line {lineno}: not an NGSIM trajectory file (header has none of the "
                f"NGSIM columns such as Vehicle_ID, Frame_ID, Local_Y; got {line[:80]!r})"
            )
        missing = [c for c in _REQUIRED if c not in names]
        if missing:
            raise NgsimFormatError(
                f"{path}: line {lineno}: missing column(s) {', '.join(missing)} in the header"
            )
        dup = sorted({c for c in names if names.count(c) > 1})
        if dup:
            raise NgsimFormatError(
                f"{path}: line {lineno}: column(s) {', '.join(map(repr, dup))} given twice")
        for dl, text in lines:
            if not _blank(text):
                m = _count_fields(text, sep)
                if m != len(names):
                    raise NgsimFormatError(f"{path}: line {dl}: {m:,} fields, the header on line "
                                           f"{lineno} has {len(names)}")
                break
    form = NgsimForm.COMBINED if "Location" in names else NgsimForm.CSV
    return form, names, sep, lineno


# ---------------------------------------------------------------------------- reading
_KEEP = ("Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "v_Length", "v_Width", "v_Class",
         "v_Vel", "v_Acc", "Lane_ID")
_INT_RANGES: dict[str, tuple[int, int]] = {
    "Vehicle_ID": (0, 2**53),
    "Frame_ID": (0, 2**31 - 1),
    "Lane_ID": (0, int(np.iinfo(np.int16).max)),
    "v_Class": (0, int(np.iinfo(np.int8).max)),
}
"""Integer columns and their accepted ranges (the stored dtypes: lane int16, class int8; IDs
exact in float64); values outside are rejected, never wrapped."""
_FINITE = ("Local_X", "Local_Y", "v_Length", "v_Width", "v_Vel", "v_Acc")
"""Columns whose non-finite values (``inf``, ``1e400``) skip the vehicle."""


class _Malformed(Exception):
    """A chunk has a missing field: find and describe it on the slow path."""


def _locate_problem(path: Path, names: list[str], sep: str, header_line: int) -> str | None:
    """Slow path after a parse failure: the first line that is not UTF-8, has the wrong
    number of fields, or a missing / non-numeric value; ``"line N: ..."`` or None."""
    numeric = {j for j, c in enumerate(names) if c in NGSIM_COLUMNS}
    needed = {j for j, c in enumerate(names) if c in (*_KEEP, "Global_Time")} | {len(names) - 1}
    with closing(_lines(path)) as lines:
        for lineno, text in lines:
            if lineno <= header_line or _blank(text):
                continue
            bad = _not_utf8(text)
            if bad:
                return f"line {lineno}: {bad}"
            n = _count_fields(text, sep)
            if n != len(names):
                return f"line {lineno}: {n:,} fields, expected {len(names)}"
            for j, tok in enumerate(_fields(text, sep)):
                tok = tok.strip()
                if not tok:
                    if j in needed:
                        return f"line {lineno}: column {names[j]}: missing value"
                elif j in numeric and not _is_number(tok):
                    return f"line {lineno}: column {names[j]}: non-numeric value {tok[:40]!r}"
    return None


def _read_columns(path: Path, names: list[str], sep: str, header_line: int,
                  location: str | None, chunksize: int) -> dict[str, Any]:
    """The needed columns as float64 (``Location`` filtered), plus ``row``: data-row index.

    Every column is parsed (no ``usecols``): pandas then rejects a row with too many fields
    as soon as it reads it, instead of accepting it (with ``usecols``, and with memory
    growing by tens of kB per extra field). A row with too few fields leaves the last
    column empty; that and any other problem is described by :func:`_locate_problem`.
    """
    # imported here: pandas loads with the first file read (`import merge_env` stays light)
    import pandas as pd

    keep = (*_KEEP, *[c for c in ("Global_Time",) if c in names])
    kw: dict[str, Any] = {
        "sep": sep,
        "names": names,
        "dtype": {c: (np.float64 if c in NGSIM_COLUMNS else str) for c in names},
        "chunksize": chunksize,
        "skip_blank_lines": True,
        "na_values": [""],
        "keep_default_na": False,
        "index_col": False,
        "encoding": "utf-8",
        "engine": "c",
    }
    if header_line:
        kw.update(header=0, skiprows=header_line - 1)
    else:
        kw.update(header=None)
    parts: dict[str, list[Any]] = {c: [] for c in (*keep, "row")}
    locations: set[str] = set()
    seen = 0
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", pd.errors.ParserWarning)
            for chunk in pd.read_csv(path, **kw):
                rows = np.arange(seen, seen + len(chunk), dtype=np.int64)
                seen += len(chunk)
                for c in (*keep, names[-1]):
                    if chunk[c].isna().any():
                        raise _Malformed(c)
                if "Location" in chunk:
                    loc = chunk["Location"].str.strip().str.lower()
                    if location is None:
                        locations.update(loc.unique().tolist())
                    else:
                        at_loc = (loc == location).to_numpy()
                        chunk = chunk.loc[at_loc]
                        rows = rows[at_loc]
                for c in keep:
                    parts[c].append(chunk[c].to_numpy(dtype=np.float64))
                parts["row"].append(rows)
    except (_Malformed, ValueError, OverflowError, pd.errors.ParserError,
            pd.errors.ParserWarning) as exc:
        where = _locate_problem(path, names, sep, header_line)
        raise NgsimFormatError(f"{path}: {where or 'unreadable content (' + one_line(exc) + ')'}"
                               ) from None
    if location is None and len(locations) > 1:
        raise NgsimFormatError(
            f"{path}: combined file holds several locations {sorted(locations)}; choose one "
            "with --location (mergebench extract) or location=... (read_ngsim)"
        )
    return {c: (np.concatenate(v) if v else np.zeros(0)) for c, v in parts.items()}


def _num(v: float) -> str:
    """A field value as the user wrote it, near enough (``70000``, ``1e+20``, ``inf``)."""
    return str(int(v)) if np.isfinite(v) and v == np.round(v) and abs(v) < 1e15 else f"{v:g}"


def _check_integers(path: Path, raw: dict[str, Any], lines: _DataLines) -> None:
    """Raise for an integer column outside its range (never wrap) or a non-finite time."""
    for c, (lo, hi) in _INT_RANGES.items():
        v = raw[c]
        bad = ~((v >= lo) & (v <= hi) & (v == np.round(v)))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            what = ("expected an integer" if np.isfinite(v[i]) and lo <= v[i] <= hi
                    else "out of range")
            raise NgsimFormatError(f"{path}: line {lines(raw['row'][i])}: column {c}: {what} "
                                   f"(allowed {lo}..{hi}), got {_num(v[i])}")
    if "Global_Time" in raw:
        bad = ~np.isfinite(raw["Global_Time"])
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise NgsimFormatError(f"{path}: line {lines(raw['row'][i])}: column Global_Time: "
                                   f"not a finite time, got {_num(raw['Global_Time'][i])}")


def _vehicle_keys(vid: NDArray[np.int64], frame: NDArray[np.int64],
                  global_time: NDArray[np.float64] | None, dt: float) -> NDArray[np.int64]:
    """Dense key per row for (Vehicle_ID, recording period), ordered by ID then period.

    The period is ``Global_Time - Frame_ID * dt`` [s], constant within one 15-minute
    recording, so a combined file holding several periods with reused IDs and restarting
    frame numbers keeps their vehicles apart. Ranked, not packed into one integer, so no
    value can overflow.
    """
    if global_time is None:
        period = np.zeros(vid.shape[0])
    else:
        period = np.round((global_time - frame * dt * 1000.0) / 1000.0)
    o = np.lexsort((period, vid))
    vo, po = vid[o], period[o]
    new = np.r_[True, (vo[1:] != vo[:-1]) | (po[1:] != po[:-1])]
    key = np.empty(vid.shape[0], dtype=np.int64)
    key[o] = np.cumsum(new) - 1
    return key


def _window_frames(window_s: float, dt: float, n: int, polyorder: int) -> int:
    w = round(window_s / dt)
    w = min(w, n)
    if w % 2 == 0:
        w -= 1
    return w if w > polyorder else 0


def read_ngsim(
    path: str | os.PathLike[str],
    *,
    location: str | None = None,
    smoothing: Smoothing = Smoothing(),
    max_jump: float = 10.0,
    split_gap: int = 50,
    min_frames: int = 5,
    strict: bool = False,
    chunksize: int = 250_000,
    dt: float = 0.1,
) -> NgsimData:
    """Read one NGSIM trajectory file (any of the three forms) into SI vehicle tracks.

    Args:
        path: the file.
        location: for the combined form, the ``Location`` to keep (``"i-80"``, ``"us-101"``,
            case-insensitive); required if the file holds several locations. Ignored for the
            other forms.
        smoothing: position smoothing (see :class:`Smoothing`); ``NO_SMOOTHING`` keeps the
            recorded positions, speeds and accelerations.
        max_jump: largest plausible displacement between consecutive frames [m]; a vehicle
            that moves more is skipped (``position_jump``).
        split_gap: a Vehicle_ID whose frames jump by more than this many frames is split into
            separate vehicles (reused IDs); smaller gaps skip the vehicle (``frame_gap``).
        min_frames: vehicles with fewer frames are skipped (``too_short``); with smoothing at
            least ``polyorder + 2``.
        strict: raise :class:`NgsimFormatError` for a bad vehicle instead of skipping it.
        chunksize: rows parsed per chunk.
        dt: frame period [s].

    Returns:
        :class:`NgsimData`.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        NgsimFormatError: for a file-level problem (see the module docstring), or a bad
            vehicle with ``strict``.
    """
    # imported here: pandas loads with the first file read (`import merge_env` stays light)

    p = Path(path)
    if p.is_dir():
        raise NgsimFormatError(f"{p}: is a directory, not an NGSIM trajectory file")
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such NGSIM file")
    loc = location.strip().lower() if location else None
    form, names, sep, header_line = _detect(p)
    lines = _DataLines(p, header_line)
    raw = _read_columns(p, names, sep, header_line, loc, chunksize)
    n_rows = int(raw["Vehicle_ID"].shape[0])
    if n_rows == 0:
        what = f" for location {loc!r}" if loc and form is NgsimForm.COMBINED else ""
        raise NgsimFormatError(f"{p}: no data rows{what}")
    _check_integers(p, raw, lines)
    vid = raw["Vehicle_ID"].astype(np.int64)
    frame = raw["Frame_ID"].astype(np.int64)
    row = raw["row"]
    vkey = _vehicle_keys(vid, frame, raw.get("Global_Time"), dt)
    skip = _Skips(p, strict=strict)
    _skip_bad_rows(raw, vkey, lines, skip, check_order=form is not NgsimForm.COMBINED)
    order = _unique_rows(raw, vkey, lines, skip)
    sk, sv, sf = vkey[order], vid[order], frame[order]
    # split reused IDs at long gaps; short gaps are defects
    step = np.r_[0, np.diff(sf)]
    new_id = np.r_[sk[:1] == sk[:1], sk[1:] != sk[:-1]]  # (no rows left: empty)
    new_seg = new_id | (step > split_gap)
    segs = _Segments(np.cumsum(new_seg) - 1, np.flatnonzero(new_seg), skip)
    starts = segs.starts
    ends = np.r_[starts[1:], sv.shape[0]]
    x = raw["Local_Y"][order] * FT
    y = raw["Local_X"][order] * FT
    segs.skip_rows(np.flatnonzero(~new_seg & (step > 1)), "frame_gap",
                   lambda i: f"vehicle {int(sv[i])}: frames jump from {int(sf[i - 1])} to "
                             f"{int(sf[i])} (gap in the track)")
    with np.errstate(over="ignore", invalid="ignore"):
        jump = np.r_[0.0, np.hypot(np.diff(x), np.diff(y))]
    segs.skip_rows(np.flatnonzero(~new_seg & ~(jump <= max_jump)), "position_jump",
                   lambda i: f"vehicle {int(sv[i])}: line {lines(row[order[i]])}: position jumps "
                             f"{jump[i]:.1f} m between frames {int(sf[i - 1])} and {int(sf[i])} "
                             f"(more than {max_jump} m)")
    lengths = ends - starts
    if smoothing.method is SmoothingMethod.SAVGOL:
        min_frames = max(min_frames, smoothing.polyorder + 2)  # the fit needs a window > order
    ok = segs.ok
    for s in np.flatnonzero(ok & (lengths < min_frames)).tolist():
        ok[s] = False
        skip("too_short", f"vehicle {int(sv[starts[s]])}: only {int(lengths[s])} frame(s) from "
             f"frame {int(sf[starts[s]])} (fewer than {min_frames})")
    x, y, v, acc = _kinematics(raw, order, x, y, segs, ends, smoothing=smoothing, dt=dt)
    table = _vehicle_table(raw, order, segs, x, y, v, acc)
    k = table["key"].to_numpy()
    kst = np.flatnonzero(np.r_[True, k[1:] != k[:-1]]) if k.size else np.zeros(0, np.int64)
    ken = np.r_[kst[1:], k.size].astype(np.int64)
    return NgsimData(
        file=str(p),
        form=form,
        location=loc if form is NgsimForm.COMBINED else None,
        table=table,
        starts=kst.astype(np.int64),
        ends=ken,
        n_rows=n_rows,
        skipped=skip.counts,
        problems=tuple(skip.problems),
        dt=dt,
    )


class _Skips:
    """The vehicles :func:`read_ngsim` skips: ``counts`` by reason, the ``problems`` (one
    message each) and the vehicle keys already skipped (a key is counted once); with
    ``strict`` the first one raises :class:`NgsimFormatError`."""

    def __init__(self, p: Path, *, strict: bool) -> None:
        self.p, self.strict = p, strict
        self.counts: dict[str, int] = {}
        self.problems: list[str] = []
        self.bad_keys: set[int] = set()

    def __call__(self, reason: str, msg: str, key: int | None = None) -> None:
        if self.strict:
            raise NgsimFormatError(f"{self.p}: {msg}")
        if key is not None:
            if key in self.bad_keys:
                return
            self.bad_keys.add(key)
        self.counts[reason] = self.counts.get(reason, 0) + 1
        self.problems.append(f"{self.p}: {msg}")


def _skip_bad_rows(raw: dict[str, NDArray[Any]], vkey: NDArray[np.int64], lines: Any, skip: _Skips, *,
                   check_order: bool) -> None:
    """Skip the vehicles with a non-finite position, size or speed (the vehicle is unusable:
    reported, not silently lost) and, with ``check_order``, those whose frames go backwards in
    file order (the combined file is unordered: sorted instead)."""
    vid = raw["Vehicle_ID"].astype(np.int64)
    frame = raw["Frame_ID"].astype(np.int64)
    row = raw["row"]
    nonfinite = np.zeros(vid.shape[0], dtype=bool)
    for c in _FINITE:
        nonfinite |= ~np.isfinite(raw[c])
    if nonfinite.any():
        at = np.flatnonzero(nonfinite)
        _, first = np.unique(vkey[at], return_index=True)
        for i in at[np.sort(first)].tolist():
            c = next(c for c in _FINITE if not np.isfinite(raw[c][i]))
            skip("non_finite_value", f"vehicle {int(vid[i])}: line {lines(row[i])}: column {c}: "
                 f"{_num(raw[c][i])} is not a finite number", int(vkey[i]))
    if check_order:
        order = np.argsort(vkey, kind="stable")
        sk, sf = vkey[order], frame[order]
        back = np.r_[False, sk[1:] == sk[:-1]] & (np.r_[0, np.diff(sf)] < 0)
        for i in np.flatnonzero(back)[:10_000].tolist():
            skip("frames_out_of_order",
                 f"vehicle {int(vid[order[i]])}: line {lines(row[order[i]])}: frame "
                 f"{int(sf[i])} comes after frame {int(sf[i - 1])} (frames out of order)",
                 int(sk[i]))


def _unique_rows(raw: dict[str, NDArray[Any]], vkey: NDArray[np.int64], lines: Any, skip: _Skips
                 ) -> NDArray[np.intp]:
    """The rows to keep, by vehicle key then frame: repeated identical rows are counted
    (``duplicate_rows``) and dropped; rows that disagree mean two vehicles share the ID (or the
    file is corrupt): the vehicle is skipped, reported; skipped vehicles' rows are dropped."""
    vid = raw["Vehicle_ID"].astype(np.int64)
    frame = raw["Frame_ID"].astype(np.int64)
    row = raw["row"]
    order = np.lexsort((frame, vkey))
    sk, sf = vkey[order], frame[order]
    dup = np.r_[False, (sk[1:] == sk[:-1]) & (sf[1:] == sf[:-1])]
    if dup.any():
        head = np.maximum.accumulate(np.where(dup, 0, np.arange(dup.shape[0])))
        di = np.flatnonzero(dup)
        hi = head[di]
        differs = np.zeros(di.shape[0], dtype=bool)
        for c in _KEEP[2:]:
            col = raw[c][order]
            differs |= col[di] != col[hi]
        for j in np.flatnonzero(differs).tolist():
            a, b = int(order[hi[j]]), int(order[di[j]])
            c = next(c for c in _KEEP[2:] if raw[c][a] != raw[c][b])
            skip("conflicting_rows",
                 f"vehicle {int(vid[a])}: frame {int(frame[a])}: lines {lines(row[a])} and "
                 f"{lines(row[b])} disagree ({c} {_num(raw[c][a])} vs {_num(raw[c][b])}); "
                 "two vehicles may share the Vehicle_ID", int(vkey[a]))
            if len(skip.bad_keys) >= 10_000:
                break
        n_dup = int((~differs).sum())
        if n_dup:
            skip.counts["duplicate_rows"] = n_dup
    order = order[~dup]
    if skip.bad_keys:
        order = order[~np.isin(vkey[order], np.fromiter(skip.bad_keys, np.int64))]
    return order


class _Segments:
    """The track segments of the kept rows: ``seg`` the segment of each row, ``starts`` the
    first row of each, ``ok`` whether each is still kept (:meth:`skip_rows`)."""

    def __init__(self, seg: NDArray[np.int64], starts: NDArray[np.intp], skip: _Skips) -> None:
        self.seg, self.starts, self.skip = seg, starts, skip
        self.ok = np.ones(starts.shape[0], dtype=bool)

    def skip_rows(self, rows_: NDArray[np.intp], reason: str, describe: Any) -> None:
        """Skip the segment of each of ``rows_`` (once; ``describe(row)`` the message)."""
        for i in rows_.tolist():
            s = int(self.seg[i])
            if self.ok[s]:
                self.ok[s] = False
                self.skip(reason, describe(i))


def _kinematics(raw: dict[str, NDArray[Any]], order: NDArray[np.intp], x: NDArray[np.float64],
                y: NDArray[np.float64], segs: _Segments, ends: NDArray[np.intp], *, smoothing: Smoothing,
                dt: float) -> tuple[NDArray[np.float64], ...]:
    """``(x, y, v, a)`` of the kept rows [SI]: smoothed per kept segment, or as recorded; the
    segments with non-finite or impossible values skipped."""
    sv, sf, seg, ok = raw["Vehicle_ID"].astype(np.int64)[order], raw["Frame_ID"].astype(np.int64)[order], segs.seg, segs.ok
    if smoothing.method is SmoothingMethod.SAVGOL:
        sel = np.flatnonzero(ok)
        with np.errstate(over="ignore", invalid="ignore"):
            x, v, acc, y = savgol_segments(x, y, segs.starts[sel], ends[sel], smoothing, dt)
        v = np.maximum(v, 0.0)
    else:
        v = raw["v_Vel"][order] * FT
        acc = raw["v_Acc"][order] * FT
    segs.skip_rows(np.flatnonzero(ok[seg] & ~(np.isfinite(x) & np.isfinite(y) & np.isfinite(v)
                                            & np.isfinite(acc))), "non_finite_value",
                   lambda i: f"vehicle {int(sv[i])}: positions too large to smooth (non-finite "
                             f"position, speed or acceleration at frame {int(sf[i])})")
    segs.skip_rows(np.flatnonzero(ok[seg] & (v > MAX_SPEED)), "impossible_speed",
                   lambda i: f"vehicle {int(sv[i])}: speed {v[i]:.1f} m/s at frame {int(sf[i])} "
                             f"(allowed 0..{MAX_SPEED})")
    segs.skip_rows(np.flatnonzero(ok[seg] & (v < 0)), "impossible_speed",
                   lambda i: f"vehicle {int(sv[i])}: negative speed {v[i]:.2f} m/s at frame "
                             f"{int(sf[i])}")
    return x, y, v, acc


def _vehicle_table(raw: dict[str, NDArray[Any]], order: NDArray[np.intp], segs: _Segments,
                   x: NDArray[np.float64], y: NDArray[np.float64], v: NDArray[np.float64],
                   acc: NDArray[np.float64]) -> Any:
    """The :class:`NgsimData` table (a pandas DataFrame) of the kept segments' rows; the
    per-vehicle constants from each vehicle's first row, segments with non-positive sizes
    skipped first."""
    # imported here: pandas loads with the first file read (`import merge_env` stays light)
    import pandas as pd

    seg, ok = segs.seg, segs.ok
    sv, sf = raw["Vehicle_ID"].astype(np.int64)[order], raw["Frame_ID"].astype(np.int64)[order]
    first_of_seg = segs.starts[seg]
    length = raw["v_Length"][order][first_of_seg] * FT
    width = raw["v_Width"][order][first_of_seg] * FT
    vclass = raw["v_Class"][order][first_of_seg]
    segs.skip_rows(np.flatnonzero(ok[seg] & ~((length > 0) & (width > 0))), "bad_dimensions",
                   lambda i: f"vehicle {int(sv[i])}: non-positive v_Length/v_Width")
    keep_rows = ok[seg]
    new_key = np.cumsum(ok) - 1
    return pd.DataFrame(
        {
            "key": new_key[seg][keep_rows].astype(np.int64),
            "vehicle_id": sv[keep_rows],
            "frame": sf[keep_rows],
            "x": x[keep_rows],
            "y": y[keep_rows],
            "v": v[keep_rows],
            "a": acc[keep_rows],
            "lane": raw["Lane_ID"][order][keep_rows].astype(np.int16),
            "length": length[keep_rows],
            "width": width[keep_rows],
            "vehicle_class": vclass[keep_rows].astype(np.int8),
        }
    )


def _sg_operators(w: int, po: int, dt: float) -> tuple[NDArray[np.float64], int]:
    """Savitzky-Golay operators: ``ops[d, j, :]`` maps a window of ``w`` samples to the
    ``d``-th derivative (d = 0, 1, 2) of the local polynomial fit at window position ``j``."""
    half = w // 2
    u = np.arange(w, dtype=np.float64) - half
    A = u[:, None] ** np.arange(po + 1)[None, :]  # (w, po+1)
    pinv = np.linalg.pinv(A)  # (po+1, w): polynomial coefficients from samples
    k = np.arange(po + 1, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        d0 = u[:, None] ** k[None, :]
        d1 = np.where(k >= 1, k * u[:, None] ** np.maximum(k - 1, 0), 0.0) / dt
        d2 = np.where(k >= 2, k * (k - 1) * u[:, None] ** np.maximum(k - 2, 0), 0.0) / dt**2
    ops = np.stack([d0 @ pinv, d1 @ pinv, d2 @ pinv])  # (3, w, w)
    return ops, half


def savgol_segments(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    starts: NDArray[np.int64],
    ends: NDArray[np.int64],
    smoothing: Smoothing,
    dt: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Savitzky-Golay smoothing of many tracks at once.

    Equivalent to ``scipy.signal.savgol_filter(seg, w, polyorder, deriv=d, delta=dt,
    mode="interp")`` on every segment ``starts[i]:ends[i]`` (tested against it), but vectorised
    over all rows: interior points by one sliding-window product over the concatenated array,
    the ``w // 2`` points at each end of a segment by the same polynomial fitted to the
    segment's first / last ``w`` samples. Segments shorter than the window use the largest odd
    window that fits (or are left unsmoothed if that is not above the polynomial order).

    Args:
        x: ``(R,)`` longitudinal positions [m]; y: ``(R,)`` lateral positions [m].
        starts, ends: ``(V,)`` row ranges of the segments to smooth (other rows unchanged;
            speed and acceleration there are 0).
        smoothing: window [s] and polynomial order.
        dt: sample period [s].

    Returns:
        ``(x_smooth, v, a, y_smooth)``, each ``(R,)``; ``v``, ``a`` are the first and second
        derivatives of the fit of ``x`` [m/s, m/s^2].
    """
    po = smoothing.polyorder
    xs, ys = x.copy(), y.copy()
    v = np.zeros_like(x)
    a = np.zeros_like(x)
    n = ends - starts
    w_full = _window_frames(smoothing.window, dt, 10**9, po)
    by_w: dict[int, NDArray[np.int64]] = {}
    for i, ni in enumerate(n.tolist()):
        wi = min(w_full, ni if ni % 2 else ni - 1)
        if wi > po:
            by_w.setdefault(wi, []).append(i)  # type: ignore[attr-defined]

    for w, idx_list in by_w.items():
        idx = np.asarray(idx_list, dtype=np.int64)
        ops, half = _sg_operators(w, po, dt)
        s0, e0 = starts[idx], ends[idx]
        if w == w_full and x.shape[0] >= w:
            # interior of every segment: centred windows over the concatenated rows
            win_x = sliding_window_view(x, w)  # (R-w+1, w)
            centre = np.stack([ops[0, half], ops[1, half], ops[2, half]], axis=1)  # (w, 3)
            seg_id = np.zeros(x.shape[0] + 1, dtype=np.int64)
            np.add.at(seg_id, s0 + half, 1)
            np.add.at(seg_id, np.maximum(e0 - half, s0 + half), -1)
            rows = np.cumsum(seg_id)[:-1] > 0  # rows with a full centred window in-segment
            r = np.flatnonzero(rows)
            vals = win_x[r - half] @ centre
            xs[r], v[r], a[r] = vals[:, 0], vals[:, 1], vals[:, 2]
            ys[r] = sliding_window_view(y, w)[r - half] @ ops[0, half]
        # edges (and, for short segments, everything not covered above)
        left = s0[:, None] + np.arange(w)[None, :]  # (k, w) first-w windows
        right = e0[:, None] - w + np.arange(w)[None, :]
        if w == w_full:
            jl = np.arange(half)
            jr = np.arange(w - half, w)
        else:  # a segment exactly one window long (or shortened window): all positions
            jl = np.arange(half)
            jr = np.arange(half, w)
        for win, js in ((left, jl), (right, jr)):
            wx, wy = x[win], y[win]  # (k, w)
            tgt = win[:, js]  # (k, len(js)) rows to fill
            xs[tgt] = wx @ ops[0, js].T
            v[tgt] = wx @ ops[1, js].T
            a[tgt] = wx @ ops[2, js].T
            ys[tgt] = wy @ ops[0, js].T
        if w != w_full:
            # segments longer than w cannot reach here (w == min(w_full, n)); rows between
            # the two edge blocks exist only when n > w, i.e. n even: fill the centre window
            mid = np.flatnonzero(n[idx] > w)
            for i in mid.tolist():
                s_i, e_i = int(s0[i]), int(e0[i])
                for r_ in range(s_i + half, e_i - half):
                    wx = x[r_ - half : r_ + half + 1]
                    xs[r_], v[r_], a[r_] = wx @ ops[0, half], wx @ ops[1, half], wx @ ops[2, half]
                    ys[r_] = y[r_ - half : r_ + half + 1] @ ops[0, half]
    return xs, v, a, ys


# ---------------------------------------------------------------------------- writing
@dataclass(frozen=True)
class NgsimNoise:
    """NGSIM-like measurement noise added by :func:`write_ngsim`.

    NGSIM positions come from video tracking and carry noise of the order of 0.1-1 m; its
    recorded speeds and accelerations were differentiated from those positions, which makes
    v_Acc especially noisy. This model adds white Gaussian noise to positions and (if
    ``derive_speeds``) writes v_Vel / v_Acc as finite differences of the noisy positions.

    Attributes:
        sd_x: longitudinal position noise standard deviation [m].
        sd_y: lateral position noise standard deviation [m].
        derive_speeds: write v_Vel, v_Acc from finite differences of the noisy positions.
    """

    sd_x: float = 0.3
    sd_y: float = 0.1
    derive_speeds: bool = True

    def __post_init__(self) -> None:
        for f in ("sd_x", "sd_y"):
            v = getattr(self, f)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"NgsimNoise.{f}: must be a non-negative length in m, got {v}")


@dataclass(frozen=True)
class CaseLayout:
    """Where :func:`layout_cases` put a case in a combined NGSIM-style recording.

    Attributes:
        case_id: the case.
        frame_offset: added to the case's frames to get Frame_IDs.
        vehicle_ids: NGSIM Vehicle_ID of host, target, front, then the others, in case order.
    """

    case_id: str
    frame_offset: int
    vehicle_ids: tuple[int, ...]


def layout_cases(
    cases: Sequence[Case], *, gap_frames: int = 100, first_frame: int = 1
) -> tuple[list[Track], list[CaseLayout]]:
    """Place cases one after another in time with fresh vehicle IDs, as one recording.

    Case ``i`` is shifted so that its first frame comes ``gap_frames`` after the previous
    case's last frame (the first case starts at ``first_frame``); vehicles get IDs 1, 2, ...
    in order (host, target, front, others) so no two vehicles share an ID.

    Returns:
        ``(tracks, layouts)``: the shifted, renumbered tracks and one :class:`CaseLayout` per
        case.

    Raises:
        ValueError: if a case lists the same vehicle twice.
    """
    tracks: list[Track] = []
    layouts: list[CaseLayout] = []
    next_frame, next_id = first_frame, 1
    for case in cases:
        members = (*case.roles, *case.others)
        ids = [t.vehicle_id for t in members]
        if len(set(ids)) != len(ids):
            raise ValueError(f"case {case.case_id!r}: a vehicle appears twice ({ids})")
        off = next_frame - case.first_frame
        new_ids = tuple(range(next_id, next_id + len(members)))
        for t, nid in zip(members, new_ids):
            tracks.append(Track(nid, t.frames + off, t.x, t.y, t.v, t.a, t.lane, t.length,
                                t.width, t.vehicle_class))
        layouts.append(CaseLayout(case.case_id, off, new_ids))
        next_frame = case.last_frame + off + 1 + gap_frames
        next_id += len(members)
    return tracks, layouts


def tracks_columns(tracks: Sequence[Track]) -> dict[str, NDArray[Any]]:
    """Concatenated per-frame columns of ``tracks`` (the input of :func:`ngsim_columns`)."""
    counts = np.array([t.n_frames for t in tracks], dtype=np.int64)

    def cat(name: str) -> NDArray[Any]:
        return np.concatenate([getattr(t, name) for t in tracks])

    def rep(vals: list[Any], dtype: Any) -> NDArray[Any]:
        return np.repeat(np.asarray(vals, dtype=dtype), counts)

    return {
        "vid": rep([t.vehicle_id for t in tracks], np.int64),
        "frame": cat("frames").astype(np.int64),
        "x": cat("x"),
        "y": cat("y"),
        "v": cat("v"),
        "a": cat("a"),
        "lane": cat("lane").astype(np.int64),
        "length": rep([t.length for t in tracks], np.float64),
        "width": rep([t.width for t in tracks], np.float64),
        "cls": rep([t.vehicle_class for t in tracks], np.int64),
        "total": rep([t.n_frames for t in tracks], np.int64),
    }


def ngsim_columns(
    cols: dict[str, NDArray[Any]],
    *,
    dt: float = 0.1,
    noise: NgsimNoise | None = None,
    rng: np.random.Generator | int | None = None,
    start_time_ms: int = 1113433135300,
    global_origin: tuple[float, float] = (6042000.0, 2133000.0),
) -> dict[str, NDArray[Any]]:
    """The 18 NGSIM columns (feet, rounded as written) from SI per-row arrays.

    Args:
        cols: per-row arrays ``vid, frame, x, y, v, a, lane, length, width, cls, total`` (SI),
            rows grouped by vehicle with consecutive frames.
        dt: frame period [s].
        noise: optional measurement noise.
        rng: generator or seed for the noise.
        start_time_ms: Global_Time of frame 0 [ms].
        global_origin: Global_X, Global_Y of the local origin [ft] (an I-80-like offset).

    Returns:
        Column name -> array, in :data:`NGSIM_COLUMNS` order.
    """
    vid, frame = cols["vid"], cols["frame"]
    x, y, v, a = cols["x"], cols["y"], cols["v"], cols["a"]
    n = vid.shape[0]
    if noise is not None and n:
        g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        x = x + g.normal(0.0, noise.sd_x, n)
        y = y + g.normal(0.0, noise.sd_y, n)
        if noise.derive_speeds:
            same_prev = np.r_[False, vid[1:] == vid[:-1]]
            dx = np.r_[0.0, np.diff(x)] / dt
            # backward difference, first frame of a vehicle copies its second
            v = np.where(same_prev, dx, np.r_[dx[1:], 0.0])
            v = np.maximum(v, 0.0)
            dv = np.r_[0.0, np.diff(v)] / dt
            a = np.where(same_prev, dv, 0.0)
    lane = cols["lane"]
    order = np.lexsort((x, lane, frame))
    fo, lo = frame[order], lane[order]
    nxt_same = np.r_[(fo[1:] == fo[:-1]) & (lo[1:] == lo[:-1]), False]
    prv_same = np.r_[False, nxt_same[:-1]]
    vo = vid[order]
    prec_o = np.where(nxt_same, np.r_[vo[1:], 0], 0)
    foll_o = np.where(prv_same, np.r_[0, vo[:-1]], 0)
    xo = x[order]
    sh_o = np.where(nxt_same, np.r_[xo[1:], 0.0] - xo, 0.0)
    preceding = np.empty(n, np.int64)
    following = np.empty(n, np.int64)
    space = np.empty(n, np.float64)
    preceding[order], following[order], space[order] = prec_o, foll_o, sh_o
    with np.errstate(divide="ignore", invalid="ignore"):
        th = np.where((preceding > 0) & (v > 0.01), space / np.maximum(v, 1e-9), _NO_PRECEDING_TIME)
    th = np.minimum(th, _NO_PRECEDING_TIME)
    lx, ly = y / FT, x / FT
    return {
        "Vehicle_ID": vid,
        "Frame_ID": frame,
        "Total_Frames": cols["total"],
        "Global_Time": start_time_ms + np.round(frame * dt * 1000.0).astype(np.int64),
        "Local_X": np.round(lx, 3),
        "Local_Y": np.round(ly, 3),
        "Global_X": np.round(global_origin[0] + lx, 3),
        "Global_Y": np.round(global_origin[1] + ly, 3),
        "v_Length": np.round(cols["length"] / FT, 2),
        "v_Width": np.round(cols["width"] / FT, 2),
        "v_Class": cols["cls"],
        "v_Vel": np.round(v / FT, 2),
        "v_Acc": np.round(a / FT, 2),
        "Lane_ID": lane,
        "Preceding": preceding,
        "Following": following,
        "Space_Headway": np.round(space / FT, 2),
        "Time_Headway": np.round(th, 2),
    }


def write_ngsim_columns(
    columns: dict[str, NDArray[Any]],
    path: str | os.PathLike[str] | Location,
    *,
    form: NgsimForm | str = NgsimForm.TXT,
    location: str = "i-80",
) -> Path | Location:
    """Write the 18 NGSIM columns to ``path`` (a path or URI) in ``form``, atomically
    (:func:`merge_env.io.atomic_path`).

    ``txt`` writes space-separated rows without header; ``csv`` a header row with canonical
    names; ``combined`` adds the extra columns (``O_Zone`` ... empty, ``Location`` =
    ``location``) with the header spelling of the data.transportation.gov file
    (``v_length``, ``v_Width``, ...).
    """
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow as pa
    import pyarrow.csv as pacsv

    form = NgsimForm(form)
    names = list(NGSIM_COLUMNS)
    arrays = [pa.array(columns[c]) for c in NGSIM_COLUMNS]
    if form is NgsimForm.COMBINED:
        n = len(columns["Vehicle_ID"])
        names = [("v_length" if c == "v_Length" else c) for c in names]
        for c in COMBINED_EXTRA:
            names.append(c)
            arrays.append(pa.array([location] * n if c == "Location" else [None] * n, pa.string()))
    table = pa.table(arrays, names=names)
    opts = pacsv.WriteOptions(
        include_header=form is not NgsimForm.TXT,
        delimiter=" " if form is NgsimForm.TXT else ",",
        quoting_style="none",
    )
    with atomic_path(path) as tmp:
        pacsv.write_csv(table, tmp, write_options=opts)
    return resolve_location(path).plain()


def write_ngsim(
    data: Sequence[Case] | Sequence[Track],
    path: str | os.PathLike[str] | Location,
    *,
    form: NgsimForm | str = NgsimForm.TXT,
    noise: NgsimNoise | None = None,
    rng: np.random.Generator | int | None = None,
    location: str = "i-80",
    dt: float = 0.1,
    gap_frames: int = 100,
) -> list[CaseLayout]:
    """Write cases or tracks as an NGSIM trajectory file (feet, 10 Hz), atomically.

    Cases are laid out one after another in time with fresh vehicle IDs (see
    :func:`layout_cases`); tracks are written as given (their IDs must be unique per frame).
    Preceding / Following are the nearest vehicles ahead / behind in the same lane at each
    frame (0 = none), Space_Headway the front-to-front distance to the preceding vehicle [ft]
    (0 = none) and Time_Headway that distance over the vehicle's speed [s] (9999.99 = none or
    standing). Positions are written with 3 decimals (0.001 ft), speeds, accelerations, sizes
    and headways with 2.

    Args:
        data: cases, or tracks.
        path: destination file (a path or URI).
        form: ``txt`` (original), ``csv`` (header) or ``combined``.
        noise: optional :class:`NgsimNoise`.
        rng: generator or seed for the noise (same seed, same file).
        location: ``Location`` value of the combined form.
        dt: frame period [s].
        gap_frames: frames between consecutive cases.

    Returns:
        One :class:`CaseLayout` per case (empty when tracks were given).

    Raises:
        ValueError: for empty input or mixed cases and tracks.
    """
    items = list(data)
    if not items:
        raise ValueError(f"write_ngsim({path}): nothing to write")
    if all(isinstance(i, Case) for i in items):
        tracks, layouts = layout_cases(items, gap_frames=gap_frames)  # type: ignore[arg-type]
    elif all(isinstance(i, Track) for i in items):
        tracks, layouts = items, []  # type: ignore[assignment]
    else:
        raise ValueError(f"write_ngsim({path}): give either Case or Track objects, not a mix")
    cols = ngsim_columns(tracks_columns(tracks), dt=dt, noise=noise, rng=rng)
    write_ngsim_columns(cols, path, form=form, location=location)
    return layouts
