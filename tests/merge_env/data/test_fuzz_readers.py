"""Property-based fuzzing of the NGSIM and CommonRoad readers (issue 14).

Random corruptions of small valid files (NGSIM in all three forms, CommonRoad 2020a XML):
byte flips, inserted and deleted bytes, truncation, deleted / repeated / swapped lines, blank
lines, fields replaced by hostile tokens (``nan``, ``inf``, ``1e400``, ``70000``, ``0xff``
bytes ...), fields added (up to thousands) or dropped; for XML also numbers, attributes and
elements replaced, repeated or removed. Properties:

* the reader either returns data that passes the package's own invariants (every
  :class:`~merge_env.tracks.Track` validates) or raises its documented error class
  (:class:`~merge_env.data.ngsim.NgsimFormatError`,
  :class:`~merge_env.data.commonroad.CommonRoadFormatError`) with a one-line message naming
  the file: never another exception type;
* it does not hang: each test runs under the ``hang_guard`` marker (tests/conftest.py), which
  fails a test still running after :data:`HANG_S` with a traceback of where it hung (no per-example deadline: speed is not
  asserted here);
* it stays within a memory bound: the peak resident set (``VmHWM``, reset before each example
  through ``/proc/self/clear_refs``) grows by less than 64 MB + 20 x the file size on a
  moderate NGSIM file (2,000 rows) with a line of up to 50,000 extra fields, and on a
  moderate CommonRoad scene (~0.6 MB), each randomly corrupted.

Settings come from a hypothesis profile: ``readers-fuzz`` (default: 50 examples per property,
a third of that for the memory properties, derandomized so that every run of the test suite
draws the same examples; seconds, not minutes) or ``readers-fuzz-ci`` (300 fresh examples per
run, for deliberate fuzzing); pick one with ``MERGEBENCH_FUZZ_PROFILE=readers-fuzz-ci``.
Corruptions that once broke a reader are kept as explicit ``@example`` cases (a fresh draw once
found an orientation of ``1e20``, on which commonroad-io loops forever).
"""

from __future__ import annotations

import importlib.util
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import event, example, given, settings
from hypothesis import strategies as st

from merge_env.data.ngsim import NgsimData, NgsimFormatError, read_ngsim

FUZZ = settings.get_profile(os.environ.get("MERGEBENCH_FUZZ_PROFILE", "readers-fuzz"))
HANG_S = 600.0
"""Seconds after which a test of this module counts as hung (the ci profile takes ~1 min)."""
pytestmark = pytest.mark.hang_guard(HANG_S)

HOSTILE = ["", "nan", "NaN", "inf", "-inf", "1e400", "-1", "0", "70000", "300", "1e20", "2.5",
           "x", "\udcff", '"', "1_0", "0x10", "9" * 40, "-0", " ", ",", "\t", "1e-400"]


# ------------------------------------------------------------------ valid inputs
def _ngsim_text(form: str) -> str:
    """A small valid recording (written here field by field): vehicles 1-4, 25 frames each,
    in lanes 1 and 2 at 25-40 ft/s, staggered starts."""
    rows = []
    for i in range(1, 5):
        speed = 25.0 + 5.0 * (i % 4)
        for k in range(25):
            f = 100 + 3 * i + k
            rows.append([i, f, 25, 1113433135300 + 100 * f, 6.0 + 12.0 * (i % 2),
                         20.0 * i + speed * 0.1 * k, 6451000.5, 1873000.25, 14.5 + i, 6.2,
                         2 + (i == 4), speed, 0.0, 1 + (i % 2), 0, 0, 0.0, 9999.99])
    fmt = [f"{r[0]} {r[1]} {r[2]} {r[3]} {r[4]:.3f} {r[5]:.3f} {r[6]} {r[7]} {r[8]:.2f} "
           f"{r[9]:.2f} {r[10]} {r[11]:.2f} {r[12]:.2f} {r[13]} {r[14]} {r[15]} {r[16]:.2f} "
           f"{r[17]}" for r in rows]
    if form == "txt":
        return "\n".join(fmt) + "\n"
    header = ["Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y",
              "Global_X", "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc",
              "Lane_ID", "Preceding", "Following", "Space_Hdwy", "Time_Hdwy"]
    if form == "csv":
        return ",".join(header) + "\n" + "\n".join(",".join(r.split()) for r in fmt) + "\n"
    header += ["O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement", "Location"]
    return (",".join(header) + "\n"
            + "\n".join(",".join([*r.split(), "", "", "", "", "", "", "i-80"]) for r in fmt)
            + "\n")


NGSIM_BASE = {form: _ngsim_text(form).encode() for form in ("txt", "csv", "combined")}

_spec = importlib.util.spec_from_file_location(
    "commonroad_xml", Path(__file__).parent / "fixtures" / "commonroad_xml.py")
crxml = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("commonroad_xml", crxml)  # its dataclass looks its module up
_spec.loader.exec_module(crxml)


# ------------------------------------------------------------------ corruptions
def _encode(tok: str) -> bytes:
    return tok.encode("utf-8", errors="surrogateescape")


@st.composite
def line_ops(draw: st.DrawFn, n_lines: int, sep: bytes) -> tuple:
    """One line-level corruption of a file with ``n_lines`` lines and separator ``sep``."""
    i = draw(st.integers(0, max(n_lines - 1, 0)))
    kind = draw(st.sampled_from(["token", "extra", "drop_fields", "del_line", "dup_line",
                                 "swap", "blank", "cr"]))
    if kind == "token":
        return (kind, i, draw(st.integers(0, 30)), _encode(draw(st.sampled_from(HOSTILE))))
    if kind == "extra":
        return (kind, i, draw(st.sampled_from([1, 2, 7, 3000])), sep)
    if kind == "drop_fields":
        return (kind, i, draw(st.integers(1, 17)), sep)
    if kind == "swap":
        return (kind, i, draw(st.integers(0, max(n_lines - 1, 0))), sep)
    return (kind, i, 0, sep)


def _apply_line_op(lines: list[bytes], op: tuple) -> list[bytes]:
    kind, i, arg, extra = op
    if not lines:
        return lines
    i %= len(lines)
    out = list(lines)
    sep = extra if kind in ("extra", "drop_fields") else None
    if kind == "token":
        fields = re.split(rb"([ ,]+)", out[i])
        j = (2 * arg) % max(len(fields), 1)
        fields[j] = extra
        out[i] = b"".join(fields)
    elif kind == "extra":
        out[i] += (sep + b"1") * arg
    elif kind == "drop_fields":
        parts = out[i].split(sep) if sep != b" " else out[i].split()
        out[i] = sep.join(parts[: max(len(parts) - arg, 0)])
    elif kind == "del_line":
        del out[i]
    elif kind == "dup_line":
        out.insert(i, out[i])
    elif kind == "swap":
        j = arg % len(out)
        out[i], out[j] = out[j], out[i]
    elif kind == "blank":
        out.insert(i, b"   ")
    elif kind == "cr":
        out[i] = out[i].replace(b" ", b"\r", 1)
    return out


@st.composite
def byte_ops(draw: st.DrawFn) -> tuple:
    kind = draw(st.sampled_from(["flip", "insert", "delete", "truncate"]))
    return (kind, draw(st.floats(0.0, 1.0)), draw(st.binary(min_size=1, max_size=6)),
            draw(st.integers(1, 40)))


def _apply_byte_op(data: bytes, op: tuple) -> bytes:
    kind, where, blob, n = op
    i = int(where * len(data)) if data else 0
    if kind == "flip":
        return data[:i] + blob[:1] + data[i + 1:]
    if kind == "insert":
        return data[:i] + blob + data[i:]
    if kind == "delete":
        return data[:i] + data[i + n:]
    return data[:i]


@st.composite
def corrupted_ngsim(draw: st.DrawFn) -> tuple[str, bytes]:
    form = draw(st.sampled_from(sorted(NGSIM_BASE)))
    data = NGSIM_BASE[form]
    sep = b" " if form == "txt" else b","
    lines = data.split(b"\n")
    for op in draw(st.lists(line_ops(len(lines), sep), min_size=0, max_size=3)):
        lines = _apply_line_op(lines, op)
    data = b"\n".join(lines)
    for op in draw(st.lists(byte_ops(), min_size=0, max_size=2)):
        data = _apply_byte_op(data, op)
    return form, data


def _check_ngsim(path: Path, **kw) -> None:
    try:
        d = read_ngsim(path, location="i-80", **kw)
    except NgsimFormatError as exc:
        msg = str(exc)
        assert msg.startswith(str(path)) and "\n" not in msg, msg
        event("NgsimFormatError: " + re.sub(r"\d+", "N", msg[len(str(path)) + 2:])[:40])
        return
    assert isinstance(d, NgsimData)
    event(f"read, skipped {sorted(d.skipped)}")
    for t in d.tracks():  # each validates: finite, consecutive frames, speed in range
        assert t.n_frames >= 1
    assert sum(d.skipped.values()) >= len(d.problems)


# ------------------------------------------------------------------ NGSIM properties
@FUZZ
@given(corrupted_ngsim(), st.booleans(), st.booleans())
def test_ngsim_corruptions_raise_only_the_format_error(tmp_path, case, strict, smooth):
    from merge_env.data.ngsim import NO_SMOOTHING, Smoothing

    form, data = case
    p = tmp_path / f"fuzz.{'txt' if form == 'txt' else 'csv'}"
    p.write_bytes(data)
    _check_ngsim(p, strict=strict, smoothing=Smoothing() if smooth else NO_SMOOTHING,
                 min_frames=3)


def test_ngsim_base_files_read():
    """The uncorrupted inputs are valid (so the corruptions above are what is tested)."""
    import tempfile

    for form, data in NGSIM_BASE.items():
        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / f"base.{'txt' if form == 'txt' else 'csv'}"
            p.write_bytes(data)
            d = read_ngsim(p, location="i-80")
            assert d.n_vehicles == 4 and d.skipped == {} and d.problems == ()


def _peak_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM")


def _rss_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def _can_reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _assert_memory_bounded(path: Path, read) -> None:
    """``read()`` (of ``path``) grows the peak RSS by less than 64 MB + 20 x the file size."""
    size_mb = path.stat().st_size / 2**20
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")  # reset VmHWM to the current RSS
    before = _rss_mb()
    read()
    grew = _peak_mb() - before
    assert grew < 64 + 20 * size_mb, f"peak RSS grew by {grew:.0f} MB on a {size_mb:.2f} MB file"


@pytest.mark.skipif(not _can_reset_peak(), reason="needs /proc/self/clear_refs (Linux)")
@settings(FUZZ, max_examples=max(FUZZ.max_examples // 3, 5))
@given(st.sampled_from(["txt", "csv", "combined"]), st.integers(0, 1999),
       st.sampled_from([0, 500, 5_000, 50_000]), st.sampled_from(HOSTILE), st.integers(0, 24))
def test_ngsim_memory_stays_bounded(tmp_path, form, row, n_extra, token, col):
    """A moderate file (2,000 rows) with one hostile token and one line of extra fields."""
    base = NGSIM_BASE[form].split(b"\n")
    head, body = (base[:1], base[1:-1]) if form != "txt" else ([], base[:-1])
    lines = head + body * 20  # 2,000 rows (vehicle IDs repeat: periods and order aside)
    sep = b" " if form == "txt" else b","
    i = len(head) + row
    lines = _apply_line_op(lines, ("token", i, col, _encode(token)))
    lines[i % len(lines)] += (sep + b"7") * n_extra
    p = tmp_path / f"moderate.{'txt' if form == 'txt' else 'csv'}"
    p.write_bytes(b"\n".join(lines) + b"\n")
    _assert_memory_bounded(p, lambda: _check_ngsim(p))


# ------------------------------------------------------------------ CommonRoad properties
CR_BASE = crxml.scene_xml(duration=1.2).encode()
CR_MODERATE = crxml.scene_xml(dt=0.04, duration=20.0).encode()

_NUMBER = re.compile(rb">(-?[0-9][0-9.e+-]*)<")
_ELEMENT = re.compile(rb"<(lanelet|dynamicObstacle|state|point|leftBound|rightBound|"
                      rb"adjacentLeft|adjacentRight|successor|predecessor|shape|position|"
                      rb"velocity|initialState|trajectory|location|scenarioTags)\b")


@st.composite
def xml_ops(draw: st.DrawFn) -> tuple:
    kind = draw(st.sampled_from(["number", "element_del", "element_dup", "attribute",
                                 "bytes"]))
    if kind == "number":
        return (kind, draw(st.integers(0, 10_000)), _encode(draw(st.sampled_from(
            [*HOSTILE, "-5", "1e6", "3.999999", "12345678901234567890"]))))
    if kind in ("element_del", "element_dup"):
        return (kind, draw(st.integers(0, 10_000)), b"")
    if kind == "attribute":
        name = draw(st.sampled_from([b"timeStepSize", b"commonRoadVersion", b"ref", b"id"]))
        return (kind, name, _encode(draw(st.sampled_from(
            [*HOSTILE, "2018b", "2020a", "2031x", "0.04", "1", "101"]))))
    return (kind, draw(byte_ops()), b"")


def _apply_xml_op(data: bytes, op: tuple) -> bytes:
    kind, arg, tok = op
    if kind == "number":
        ms = list(_NUMBER.finditer(data))
        if not ms:
            return data
        m = ms[arg % len(ms)]
        return data[: m.start(1)] + tok + data[m.end(1):]
    if kind in ("element_del", "element_dup"):
        ms = list(_ELEMENT.finditer(data))
        if not ms:
            return data
        m = ms[arg % len(ms)]
        name = m.group(1)
        end_tag = b"</" + name + b">"
        close = data.find(end_tag, m.end())
        self_close = data.find(b"/>", m.end())
        gt = data.find(b">", m.end())
        end = (self_close + 2 if self_close != -1 and self_close < gt + 1 and
               (close == -1 or self_close < close) and data[gt - 1:gt] == b"/" else
               (close + len(end_tag) if close != -1 else len(data)))
        piece = data[m.start():end]
        return (data[: m.start()] + data[end:] if kind == "element_del"
                else data[:end] + piece + data[end:])
    if kind == "attribute":
        pat = re.compile(rb'(\b' + arg + rb'=")([^"]*)(")')
        ms = list(pat.finditer(data))
        if not ms:
            return data
        m = ms[len(tok) % len(ms)]
        return data[: m.start(2)] + tok.replace(b'"', b"&quot;") + data[m.end(2):]
    return _apply_byte_op(data, arg)


def _write_corrupted(base: bytes, ops: list[tuple], path: Path) -> Path:
    for op in ops:
        base = _apply_xml_op(base, op)
    path.write_bytes(base)
    return path


@pytest.mark.filterwarnings("ignore")
@FUZZ
@given(st.lists(xml_ops(), min_size=1, max_size=3), st.booleans())
@example(ops=[("number", 3, b"nan")], strict=False)  # found: NaN lanelet vertex (shapely)
@example(ops=[("number", 710, b"9" * 40)], strict=False)  # found: huge time step (overflow)
@example(ops=[("number", 88, b"1e20")], strict=False)  # found: huge orientation (CI hang)
def test_commonroad_corruptions_raise_only_the_format_error(tmp_path, ops, strict):
    pytest.importorskip("commonroad")
    from merge_env.data.commonroad import CommonRoadFormatError, read_commonroad

    p = _write_corrupted(CR_BASE, ops, tmp_path / "fuzz.xml")
    try:
        got = read_commonroad(p, strict=strict)
    except CommonRoadFormatError as exc:
        msg = str(exc)
        assert msg.startswith(str(p)) and "\n" not in msg, msg
        event(f"{type(exc).__name__}: " + re.sub(r"\d+", "N", msg[len(str(p)) + 2:])[:40])
        return
    event(f"read, skipped {sorted(got.skipped)}")
    for t in got.tracks:
        assert t.n_frames >= 5 and np.all(np.isfinite(t.x))
    assert got.dt > 0 and np.isfinite(got.dt)


@pytest.mark.filterwarnings("ignore")
@pytest.mark.skipif(not _can_reset_peak(), reason="needs /proc/self/clear_refs (Linux)")
@settings(FUZZ, max_examples=max(FUZZ.max_examples // 3, 5))
@given(st.lists(xml_ops(), min_size=0, max_size=2))
def test_commonroad_memory_stays_bounded(tmp_path, ops):
    """A moderate scene (20 s at 0.04 s steps, ~0.6 MB), randomly corrupted."""
    pytest.importorskip("commonroad")
    from merge_env.data.commonroad import CommonRoadFormatError, read_commonroad

    p = _write_corrupted(CR_MODERATE, ops, tmp_path / "moderate.xml")

    def read() -> None:
        try:
            read_commonroad(p)
        except CommonRoadFormatError:
            pass

    _assert_memory_bounded(p, read)


def test_commonroad_base_file_reads(tmp_path):
    pytest.importorskip("commonroad")
    from merge_env.data.commonroad import read_commonroad

    p = tmp_path / "base.xml"
    p.write_bytes(CR_BASE)
    got = read_commonroad(p)
    assert len(got.tracks) == 5 and got.skipped == {} and got.dt == pytest.approx(0.1)
