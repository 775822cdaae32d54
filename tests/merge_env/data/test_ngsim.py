"""Tests for the NGSIM reader and writer."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eval.cli import main
from merge_env.data.ngsim import (
    FT,
    NGSIM_COLUMNS,
    NO_SMOOTHING,
    NgsimForm,
    NgsimFormatError,
    NgsimNoise,
    Smoothing,
    read_ngsim,
    write_ngsim,
)
from merge_env.tracks import Track


def _tracks(n_veh=4, n=80, f0=10):
    out = []
    for i in range(n_veh):
        t = np.arange(n) * 0.1
        x = 20.0 * i + 8.0 * t + 0.2 * t**2
        out.append(Track(i + 1, np.arange(f0 + i, f0 + i + n), x, np.full(n, 20.13 + 0.01 * i),
                         8.0 + 0.4 * t, np.full(n, 0.4), np.full(n, 6), 4.5, 1.9))
    return out


# a hand-written original-format file: 2 vehicles x 3 frames, whitespace aligned, no header
TXT = """\
    1     12   3  1113433136100   16.467   35.381  6451137.641  1873344.962  14.5  4.9  2  40.00   0.00  2     0     0   0.00   0.00
    1     13   3  1113433136200   16.447   39.381  6451140.329  1873342.000  14.5  4.9  2  40.00   0.00  2     0     0   0.00   0.00
    1     14   3  1113433136300   16.426   43.381  6451143.018  1873339.038  14.5  4.9  2  40.00   0.00  2     0     0   0.00   0.00
    2     13   3  1113433136200   16.000   10.000  6451137.641  1873344.962  15.0  6.0  3  30.00   1.00  2     1     0  29.38   0.98
    2     14   3  1113433136300   16.000   13.000  6451140.329  1873342.000  15.0  6.0  3  30.00   1.00  2     1     0  30.38   1.01
    2     15   3  1113433136400   16.000   16.000  6451143.018  1873339.038  15.0  6.0  3  30.00   1.00  2     1     0  31.38   1.04
"""

CSV_HEADER = ("Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,"
              "v_Length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID,Preceding,Following,Space_Hdwy,"
              "Time_Hdwy")
COMBINED_HEADER = ("Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,"
                   "Global_Y,v_length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,"
                   "Section_ID,Direction,Movement,Preceding,Following,Space_Headway,"
                   "Time_Headway,Location")


def _rows(text):
    return [ln.split() for ln in text.strip().splitlines()]


def _csv(text, header=CSV_HEADER, lower=False):
    h = header.lower() if lower else header
    return h + "\n" + "\n".join(",".join(r) for r in _rows(text)) + "\n"


def _combined(text, location="i-80", extra_rows=()):
    lines = [COMBINED_HEADER]
    for r in list(_rows(text)) + list(extra_rows):
        lines.append(",".join([*r[:14], "", "", "", "", "", "", *r[14:], location]))
    return "\n".join(lines) + "\n"


def _check_hand_file(d):
    assert d.n_vehicles == 2
    t1, t2 = d.tracks()
    assert t1.vehicle_id == 1 and list(t1.frames) == [12, 13, 14]
    assert t1.x[0] == pytest.approx(35.381 * 0.3048, abs=1e-12)
    assert t1.y[0] == pytest.approx(16.467 * 0.3048, abs=1e-12)
    assert t1.v[0] == pytest.approx(40.0 * FT)
    assert t1.length == pytest.approx(14.5 * 0.3048) and t1.width == pytest.approx(4.9 * 0.3048)
    assert t2.vehicle_class == 3 and t2.a[0] == pytest.approx(0.3048)
    assert list(t2.lane) == [2, 2, 2]


def test_reads_original_txt(tmp_path):
    p = tmp_path / "trajectories-0400-0415.txt"
    p.write_text(TXT)
    d = read_ngsim(p, smoothing=NO_SMOOTHING, min_frames=3)
    assert d.form is NgsimForm.TXT and d.n_rows == 6
    _check_hand_file(d)


@pytest.mark.parametrize("lower", [False, True])
def test_reads_csv_with_header_aliases(tmp_path, lower):
    p = tmp_path / "t.csv"
    p.write_text(_csv(TXT, lower=lower))
    d = read_ngsim(p, smoothing=NO_SMOOTHING, min_frames=3)
    assert d.form is NgsimForm.CSV
    _check_hand_file(d)


def test_reads_combined_filters_location_and_dedups(tmp_path):
    rows = _rows(TXT)
    us101 = [["7", *r[1:]] for r in rows[:3]]  # another vehicle at another location
    text = _combined(TXT)
    # append us-101 rows, and repeat two i-80 rows (the combined file's duplicates)
    lines = text.strip().splitlines()
    lines += [",".join([*r[:14], "", "", "", "", "", "", *r[14:], "us-101"]) for r in us101]
    lines += [lines[2], lines[5]]
    p = tmp_path / "combined.csv"
    p.write_text("\n".join(lines) + "\n")
    d = read_ngsim(p, location="I-80", smoothing=NO_SMOOTHING, min_frames=3)
    assert d.form is NgsimForm.COMBINED and d.location == "i-80"
    assert d.skipped == {"duplicate_rows": 2}
    _check_hand_file(d)
    d2 = read_ngsim(p, location="us-101", smoothing=NO_SMOOTHING, min_frames=3)
    assert d2.n_vehicles == 1 and d2.track(0).vehicle_id == 7
    with pytest.raises(NgsimFormatError, match="several locations"):
        read_ngsim(p)
    with pytest.raises(NgsimFormatError, match="no data rows for location 'peachtree'"):
        read_ngsim(p, location="peachtree")


@pytest.mark.parametrize("form", list(NgsimForm))
def test_writer_round_trip_each_form(tmp_path, form):
    tracks = _tracks()
    p = tmp_path / f"out.{form.value}"
    write_ngsim(tracks, p, form=form)
    d = read_ngsim(p, smoothing=NO_SMOOTHING)
    assert d.form is form
    back = d.tracks()
    assert len(back) == len(tracks)
    for a, b in zip(tracks, back):
        assert np.array_equal(a.frames, b.frames) and np.array_equal(a.lane, b.lane)
        # 3 decimals in ft for positions, 2 for speeds
        assert np.max(np.abs(a.x - b.x)) <= 0.0005 * FT + 1e-9
        assert np.max(np.abs(a.y - b.y)) <= 0.0005 * FT + 1e-9
        assert np.max(np.abs(a.v - b.v)) <= 0.005 * FT + 1e-9
        assert abs(a.length - b.length) <= 0.005 * FT + 1e-9
    assert [p.name for p in tmp_path.iterdir()] == [p.name]


def test_writer_headways_and_neighbours(tmp_path):
    p = tmp_path / "h.txt"
    write_ngsim(_tracks(n_veh=2, n=5, f0=1), p)
    rows = np.array([ln.split() for ln in p.read_text().splitlines()], dtype=float)
    assert rows.shape[1] == 18
    col = {c: i for i, c in enumerate(NGSIM_COLUMNS)}
    # vehicle 2 starts 20 m ahead of vehicle 1, one frame later: at frame 2 it precedes 1
    r = rows[(rows[:, col["Vehicle_ID"]] == 1) & (rows[:, col["Frame_ID"]] == 2)][0]
    assert r[col["Preceding"]] == 2 and r[col["Following"]] == 0
    gap = 20.0 - (0.8 + 0.2 * 0.01)  # vehicle 2 at t=0 vs vehicle 1 at t=0.1 s
    assert r[col["Space_Headway"]] == pytest.approx(gap / FT, abs=0.01)
    assert r[col["Time_Headway"]] == pytest.approx(gap / (r[col["v_Vel"]] * FT), abs=0.01)
    lead = rows[rows[:, col["Vehicle_ID"]] == 2]
    assert np.all(lead[:, col["Preceding"]] == 0) and np.all(lead[:, col["Time_Headway"]] == 9999.99)
    first = rows[(rows[:, col["Vehicle_ID"]] == 1) & (rows[:, col["Frame_ID"]] == 1)][0]
    assert first[col["Global_Time"]] + 100 == r[col["Global_Time"]]


def test_noise_is_seeded_and_smoothing_recovers_speed(tmp_path):
    tracks = _tracks(n_veh=2, n=150)
    noise = NgsimNoise(sd_x=0.3, sd_y=0.1)
    write_ngsim(tracks, tmp_path / "a.txt", noise=noise, rng=5)
    write_ngsim(tracks, tmp_path / "b.txt", noise=noise, rng=5)
    write_ngsim(tracks, tmp_path / "c.txt", noise=noise, rng=6)
    assert (tmp_path / "a.txt").read_bytes() == (tmp_path / "b.txt").read_bytes()
    assert (tmp_path / "a.txt").read_bytes() != (tmp_path / "c.txt").read_bytes()
    raw = read_ngsim(tmp_path / "a.txt", smoothing=NO_SMOOTHING).tracks()
    sm = read_ngsim(tmp_path / "a.txt", smoothing=Smoothing()).tracks()
    for truth, r, s in zip(tracks, raw, sm):
        err_raw = np.sqrt(np.mean((r.v - truth.v) ** 2))
        err_sm = np.sqrt(np.mean((s.v - truth.v) ** 2))
        assert err_raw > 2.0  # finite differences of 0.3 m noise at 10 Hz
        assert err_sm < 0.35 * err_raw and err_sm < 0.8
        assert np.sqrt(np.mean((s.x - truth.x) ** 2)) < 0.3


def test_reused_vehicle_id_is_split(tmp_path):
    t = _tracks(n_veh=1, n=30, f0=10)[0]
    later = Track(1, t.frames + 500, t.x, t.y, t.v, t.a, t.lane, 4.5, 1.9)
    write_ngsim([t, later], tmp_path / "r.txt")
    d = read_ngsim(tmp_path / "r.txt", smoothing=NO_SMOOTHING)
    assert d.n_vehicles == 2
    assert [tr.first_frame for tr in d.tracks()] == [10, 510]


# ------------------------------------------------------------------ bad input
def _edit(text: str, line: int, old: str, new: str) -> str:
    """``text`` with ``old`` replaced by ``new`` on line ``line`` (0-based)."""
    lines = text.splitlines()
    lines[line] = lines[line].replace(old, new)
    return "\n".join(lines) + "\n"


_ROW_3 = TXT.splitlines()[2]


@pytest.mark.parametrize(("name", "text", "match"), [
    ("empty.txt", "\n\n", r"empty\.txt: empty file"),
    ("notes.txt", "Dear diary,\ntoday I drove on the I-80.\n", r"notes\.txt: line 1: not an NGSIM"),
    ("numbers.txt", "1 2 3\n4 5 6\n", r"numbers\.txt: line 1: not an NGSIM.*3 fields"),
    ("other.csv", "a,b,c\n1,2,3\n", r"other\.csv: line 1: not an NGSIM"),
    ("m.csv", _csv(TXT).replace("Local_Y", "Local_Q", 1), r"m\.csv: line 1: missing column\(s\) Local_Y"),
    ("n.txt", _edit(TXT, 4, "13.000", "13.0x0"),
     r"n\.txt: line 5: column Local_Y: non-numeric value '13\.0x0'"),
    ("n.csv", _edit(_csv(TXT), 2, ",40.00,", ",fast,"), r"n\.csv: line 3: column v_Vel: non-numeric value 'fast'"),
    ("s.txt", _edit(TXT, 2, _ROW_3, " ".join(_ROW_3.split()[:11])),  # a truncated row
     r"s\.txt: line 3: 11 fields, expected 18"),
    ("s.csv", _edit(_csv(TXT), 2, ",40.00,", ",,"),  # an empty field
     r"s\.csv: line 3: column v_Vel: missing value"),
])  # fmt: skip
def test_bad_file_is_a_one_line_error(tmp_path, name, text, match):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(NgsimFormatError, match=match):
        read_ngsim(p)


def test_frames_out_of_order_skips_vehicle(tmp_path):
    lines = TXT.splitlines()
    lines[0], lines[1] = lines[1], lines[0]  # vehicle 1: frame 13 before 12
    p = tmp_path / "o.txt"
    p.write_text("\n".join(lines) + "\n")
    d = read_ngsim(p, smoothing=NO_SMOOTHING, min_frames=2)
    assert d.skipped == {"frames_out_of_order": 1}
    assert [t.vehicle_id for t in d.tracks()] == [2]
    assert "o.txt: vehicle 1: line 2: frame 12 comes after frame 13" in d.problems[0]
    with pytest.raises(NgsimFormatError, match=r"vehicle 1: line 2: frame 12 comes after"):
        read_ngsim(p, strict=True, min_frames=2)


def test_position_jump_skips_vehicle(tmp_path):
    tracks = _tracks(n_veh=3, n=40)
    bad = tracks[1]
    x = bad.x.copy()
    x[20:] += 100.0
    tracks[1] = Track(bad.vehicle_id, bad.frames, x, bad.y, bad.v, bad.a, bad.lane, 4.5, 1.9)
    p = tmp_path / "j.txt"
    write_ngsim(tracks, p)
    d = read_ngsim(p)
    assert d.skipped == {"position_jump": 1}
    assert [t.vehicle_id for t in d.tracks()] == [1, 3]
    assert "vehicle 2:" in d.problems[0] and "jumps 10" in d.problems[0]
    with pytest.raises(NgsimFormatError, match=r"j\.txt: vehicle 2: line \d+: position jumps"):
        read_ngsim(p, strict=True)


def test_gap_and_short_vehicle_counted(tmp_path):
    tracks = _tracks(n_veh=3, n=40)
    t = tracks[0]
    from merge_env.data.ngsim import ngsim_columns, tracks_columns, write_ngsim_columns

    cols = tracks_columns([t, tracks[1], tracks[2].window(tracks[2].first_frame,
                                                            tracks[2].first_frame + 2)])
    n0 = t.n_frames
    drop = np.zeros(len(cols["vid"]), bool)
    drop[10:13] = True  # vehicle 1 loses frames in the middle
    cols = {k: v[~drop] for k, v in cols.items()}
    assert n0 == 40
    write_ngsim_columns(ngsim_columns(cols), tmp_path / "g.txt")
    d = read_ngsim(tmp_path / "g.txt")
    assert d.skipped == {"frame_gap": 1, "too_short": 1}
    assert [tr.vehicle_id for tr in d.tracks()] == [2]
    assert any("vehicle 1: frames jump from" in m for m in d.problems)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_ngsim(tmp_path / "nope.txt")


def test_vectorised_savgol_matches_scipy():
    from scipy.signal import savgol_filter

    from merge_env.data.ngsim import savgol_segments

    rng = np.random.default_rng(0)
    lens = [30, 21, 22, 20, 7, 6, 100]
    x = rng.normal(size=sum(lens)).cumsum()
    y = rng.normal(size=sum(lens))
    ends = np.cumsum(lens)
    starts = ends - np.array(lens)
    xs, v, a, ys = savgol_segments(x, y, starts, ends, Smoothing(window=2.1, polyorder=3), 0.1)
    for s, e in zip(starts, ends):
        n = e - s
        w = min(21, n if n % 2 else n - 1)
        for d, got in enumerate((xs, v, a)):
            ref = savgol_filter(x[s:e], w, 3, deriv=d, delta=0.1, mode="interp")
            np.testing.assert_allclose(got[s:e], ref, atol=1e-9, rtol=0)
        np.testing.assert_allclose(ys[s:e], savgol_filter(y[s:e], w, 3, mode="interp"), atol=1e-9)


def test_impossible_speed_skips_vehicle(tmp_path):
    p = tmp_path / "fast.txt"
    p.write_text(_edit(TXT, 4, "30.00   1.00", "300.00   1.00"))  # 91 m/s
    d = read_ngsim(p, smoothing=NO_SMOOTHING, min_frames=3)
    assert d.skipped == {"impossible_speed": 1}
    assert [t.vehicle_id for t in d.tracks()] == [1]
    assert "vehicle 2: speed 91.4 m/s at frame 14" in d.problems[0]


def test_combined_periods_with_reused_ids_stay_apart(tmp_path):
    from merge_env.data.ngsim import ngsim_columns, tracks_columns, write_ngsim_columns

    a = _tracks(n_veh=2, n=40, f0=10)
    b = [Track(t.vehicle_id, t.frames, t.x + 50.0, t.y, t.v, t.a, t.lane, 4.5, 1.9) for t in a]
    ca = ngsim_columns(tracks_columns(a), start_time_ms=1113433135300)
    cb = ngsim_columns(tracks_columns(b), start_time_ms=1113433135300 + 3_600_000)  # 1 h later
    both = {k: np.concatenate([ca[k], cb[k]]) for k in ca}
    write_ngsim_columns(both, tmp_path / "c.csv", form="combined")
    d = read_ngsim(tmp_path / "c.csv", location="i-80", smoothing=NO_SMOOTHING)
    assert d.n_vehicles == 4 and d.skipped == {}
    got = d.tracks()
    assert [t.vehicle_id for t in got] == [1, 1, 2, 2]
    assert got[1].x[0] - got[0].x[0] == pytest.approx(50.0, abs=1e-3)


# ------------------------------------------------------------------ hostile input (issue 14)
def _txt_rows(n_veh=3, n=40):
    """Original-format rows written field by field (independent of the writer): vehicle i
    drives at 30 ft/s in lane 2 from Local_Y = 50 i ft; rows grouped by vehicle."""
    rows = []
    for i in range(1, n_veh + 1):
        for k in range(n):
            f = 10 + k
            rows.append(f"{i} {f} {n} {1113433135300 + 100 * f} 18.000 {50.0 * i + 3.0 * k:.3f} "
                        f"6451000.000 1873000.000 15.00 6.00 2 30.00 0.00 2 0 0 0.00 9999.99")
    return rows


def _write(path, rows, form="txt"):
    text = "\n".join(rows) + "\n"
    if form == "csv":
        text = _csv(text)
    elif form == "combined":
        text = _combined(text)
    path.write_text(text)
    return path


def _row_line(form, i):
    """Physical line number of data row ``i`` (0-based) in a file made by :func:`_write`."""
    return i + (1 if form == "txt" else 2)


@pytest.mark.parametrize("form", ["txt", "csv", "combined"])
@pytest.mark.parametrize("change", ["drop_last", "extra_5000", "extra_1"])
def test_wrong_field_count_is_an_error(tmp_path, form, change):
    rows = _txt_rows()
    sep = "," if form != "txt" else " "
    p = _write(tmp_path / f"f.{form}", rows, form)
    lines = p.read_text().splitlines()
    j = _row_line(form, 7) - 1
    if change == "drop_last":
        lines[j] = lines[j].rsplit(sep, 1)[0]
    else:
        lines[j] += (sep + "1") * int(change.split("_")[1])
    p.write_text("\n".join(lines) + "\n")
    n_fields = len(lines[j].split(sep))
    expected = 18 if form != "combined" else 25
    with pytest.raises(NgsimFormatError, match=rf"f\.{form}: line {j + 1}: {n_fields:,} fields, "
                                               rf"expected {expected}"):
        read_ngsim(p, location="i-80")


@pytest.mark.parametrize(("form", "n"), [("csv", 18), ("combined", 25)])
def test_extra_field_on_first_data_row_is_an_error(tmp_path, form, n):
    # pandas would take the first field as the row index and shift every column silently
    p = _write(tmp_path / f"g.{form}", _txt_rows(), form)
    lines = p.read_text().splitlines()
    lines[1] = "99," + lines[1]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(NgsimFormatError, match=rf"line 2: {n + 1} fields, the header on line 1 "
                                               rf"has {n}$"):
        read_ngsim(p, location="i-80")


_PEAK = """
import json, sys
def peak_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
from eval.cli import main
import merge_env.data.ngsim, merge_env.data.extract, merge_env.data.cases, pandas, pyarrow
before = peak_mb()
rc = main(sys.argv[1:])
vm = [ln for ln in open("/proc/self/status") if ln.startswith("VmPeak:")][0].split()[1]
print(json.dumps({"rc": rc, "before": before, "after": peak_mb(), "vm_peak_mb": int(vm) / 1024}))
"""


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc (VmHWM)")
def test_line_with_many_extra_fields_bounded_memory(tmp_path):
    """Issue 14: a line with 20,000 extra fields took 1-3.6 GB and was accepted; 1,000,000
    drove extract to the OOM killer. Now: an error naming the line, memory bounded."""
    rows = _txt_rows(n_veh=20, n=100)
    rows[1500] += " 1" * 20_000
    p = _write(tmp_path / "wide.txt", rows)
    size_mb = p.stat().st_size / 2**20

    def limit():  # keep a regression from taking the machine down with it
        resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))

    out = subprocess.run([sys.executable, "-c", _PEAK, "extract", str(p), "--out",
                          str(tmp_path / "cases"), "--no-progress"], capture_output=True,
                         text=True, preexec_fn=limit, timeout=300, env=_env())
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["rc"] == 2
    err = out.stderr.strip().splitlines()
    assert err == [f"mergebench extract: error: {p}: line 1501: 20,018 fields, expected 18"]
    assert got["after"] - got["before"] < 64 + 20 * size_mb, got
    assert not (tmp_path / "cases").exists()


def _env():
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[3])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.mark.parametrize(("col", "value", "shown"), [
    (13, "70000", r"Lane_ID: out of range \(allowed 0..32767\), got 70000"),
    (10, "300", r"v_Class: out of range \(allowed 0..127\), got 300"),
    (0, "1e20", r"Vehicle_ID: out of range \(allowed 0..9007199254740992\), got 1e\+20"),
    (1, "-3", r"Frame_ID: out of range \(allowed 0..2147483647\), got -3"),
    (13, "inf", "Lane_ID: out of range .*got inf"),
    (13, "2.5", r"Lane_ID: expected an integer .*got 2.5"),
])
@pytest.mark.parametrize("strict", [False, True])
def test_integers_out_of_range_are_rejected(tmp_path, col, value, shown, strict):
    rows = _txt_rows()
    fields = rows[30].split()
    fields[col] = value
    rows[30] = " ".join(fields)
    p = _write(tmp_path / "ints.txt", rows)
    with pytest.raises(NgsimFormatError, match=rf"ints\.txt: line 31: column {shown}"):
        read_ngsim(p, strict=strict)


@pytest.mark.parametrize(("col", "name"), [(5, "Local_Y"), (4, "Local_X"), (8, "v_Length")])
def test_non_finite_vehicle_is_reported(tmp_path, col, name):
    rows = _txt_rows()
    for j in range(40, 80):  # vehicle 2, its whole track
        f = rows[j].split()
        f[col] = "inf"
        rows[j] = " ".join(f)
    p = _write(tmp_path / "inf.txt", rows)
    d = read_ngsim(p)
    assert d.skipped == {"non_finite_value": 1}
    assert [t.vehicle_id for t in d.tracks()] == [1, 3]
    assert d.problems == (f"{p}: vehicle 2: line 41: column {name}: inf is not a finite number",)
    with pytest.raises(NgsimFormatError, match=rf"vehicle 2: line 41: column {name}: inf"):
        read_ngsim(p, strict=True)


def test_conflicting_rows_of_a_reused_id_are_reported(tmp_path):
    rows = _txt_rows()
    same = rows[45]  # vehicle 2, frame 15: repeated exactly (the combined file does that)
    other = rows[47].split()
    other[0] = "3"  # vehicle 3's frame 17 row again, from another vehicle: Local_Y differs
    p = _write(tmp_path / "c.csv", [*rows, same, " ".join(other)], "combined")
    d = read_ngsim(p, location="i-80", smoothing=NO_SMOOTHING)
    assert d.skipped == {"conflicting_rows": 1, "duplicate_rows": 1}
    assert [t.vehicle_id for t in d.tracks()] == [1, 2]
    # vehicle 3's own frame-17 row is data row 87 (line 89, after the header), the copy line 123
    assert d.problems == (f"{p}: vehicle 3: frame 17: lines 89 and 123 disagree (Local_Y "
                          "171 vs 121); two vehicles may share the Vehicle_ID",)
    with pytest.raises(NgsimFormatError, match="vehicle 3: frame 17: lines 89 and 123 disagree"):
        read_ngsim(p, location="i-80", strict=True)


@pytest.mark.parametrize("form", ["txt", "csv", "combined"])
def test_non_utf8_bytes_name_file_and_line(tmp_path, form):
    p = _write(tmp_path / f"u.{form}", _txt_rows(), form)
    lines = p.read_bytes().split(b"\n")
    j = _row_line(form, 12) - 1
    lines[j] = lines[j].replace(b"18.000", b"18.0\xff0", 1)
    p.write_bytes(b"\n".join(lines))
    with pytest.raises(NgsimFormatError, match=rf"u\.{form}: line {j + 1}: byte 0xff at "
                                               r"character \d+ is not UTF-8 text"):
        read_ngsim(p, location="i-80")


def test_blank_lines_keep_line_numbers(tmp_path):
    rows = _txt_rows()
    rows[50] = rows[50].replace(" 30.00 ", " x ")
    text = "\n\n" + "\n".join(rows[:20]) + "\n   \n\r\n" + "\n".join(rows[20:]) + "\n"
    p = tmp_path / "b.txt"
    p.write_text(text)
    with pytest.raises(NgsimFormatError, match=r"b\.txt: line 55: column v_Vel: non-numeric"):
        read_ngsim(p)
    rows = _txt_rows()
    rows[45] = rows[45].replace(" 2 0 0 0.00", " 2 0 0 0.00").replace("18.000", "inf", 1)
    p.write_text("\n\n" + "\n".join(rows[:20]) + "\n   \n\n" + "\n".join(rows[20:]) + "\n")
    d = read_ngsim(p)
    assert d.problems == (f"{p}: vehicle 2: line 50: column Local_X: inf is not a finite number",)


def test_several_locations_names_the_cli_option(tmp_path, capsys):
    rows = _txt_rows()
    text = _combined("\n".join(rows[:40]))
    text += "\n".join(",".join([*r.split()[:14], "", "", "", "", "", "", *r.split()[14:],
                                "us-101"]) for r in rows[40:]) + "\n"
    p = tmp_path / "both.csv"
    p.write_text(text)
    assert main(["extract", str(p), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "several locations ['i-80', 'us-101']" in err[0]
    assert "--location" in err[0] and str(p) in err[0]
    assert main(["extract", str(p), "--out", str(tmp_path / "o"), "--location", "us-101",
                 "--no-progress"]) == 0


def test_cli_reports_skips_and_strict_fails(tmp_path, capsys):
    rows = _txt_rows()
    rows[100] = rows[100].replace("15.00 6.00", "inf 6.00")  # vehicle 3's v_Length
    p = _write(tmp_path / "t.txt", rows)
    assert main(["extract", str(p), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert json.loads(out[out.index("{"):])["read_skipped"] == {"non_finite_value": 1}
    summary = json.loads((tmp_path / "o" / "_meta" / "summary.json").read_text())
    assert summary["per_file"][0]["problems"] == [
        f"{p}: vehicle 3: line 101: column v_Length: inf is not a finite number"]
    proc = subprocess.run([sys.executable, "-m", "eval.cli", "extract", str(p), "--out",
                           str(tmp_path / "o2"), "--strict", "--no-progress"],
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"mergebench extract: error: {p}: vehicle 3: line 101: column v_Length: inf is not a "
        "finite number"]
    assert not (tmp_path / "o2").exists()
