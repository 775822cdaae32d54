"""Tests for the CommonRoad reader: scenarios written with commonroad-io from synthetic cases."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("commonroad")

from eval.cli import main
from merge_env.config import Outcome
from merge_env.data.cases import read_cases
from merge_env.data.commonroad import (
    CommonRoadFormatError,
    extract_commonroad,
    read_commonroad,
    write_commonroad,
)
from merge_env.road import RoadGeometry

_spec = importlib.util.spec_from_file_location(
    "data_scenes", Path(__file__).parent / "fixtures" / "scenes.py")
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)


def _check(case, got, tol=2e-4):
    assert got.outcome == case.outcome
    assert got.merge_frame == case.merge_frame - case.first_frame
    assert got.meta["host_id"] == case.host.vehicle_id + 100
    assert got.meta["target_id"] == case.target.vehicle_id + 100
    assert got.meta["front_id"] == case.front.vehicle_id + 100
    for a, b in zip(case.roles, got.roles):
        idx = a.index(b.frames + case.first_frame)
        assert np.max(np.abs(a.x[idx] - b.x)) < tol  # 4 decimals in the XML
        assert np.max(np.abs(a.y[idx] - b.y)) < tol
        assert np.max(np.abs(a.v[idx] - b.v)) < tol


@pytest.mark.parametrize("outcome", [Outcome.YIELD, Outcome.PASS])
def test_handmade_scene_round_trip(tmp_path, outcome):
    case = scenes.merge_case(outcome, f0=30)
    p = write_commonroad(case, tmp_path / "scene.xml")
    assert [q.name for q in tmp_path.iterdir()] == ["scene.xml"]
    data = read_commonroad(p)
    tracks, lane_map = data.tracks, data.lane_map
    assert data.dt == pytest.approx(0.1) and data.skipped == {} and data.problems == ()
    # six main lanes (1 leftmost), auxiliary lane 7 and on-ramp 8, like NGSIM US-101's 5/6/7
    assert (lane_map.merge_lane, lane_map.aux_lane, lane_map.ramp_lane) == (6, 7, 8)
    assert lane_map.road.gore == pytest.approx(117.8) and lane_map.road.ramp_end == pytest.approx(
        202.3)
    # the taper lanelet (narrowing from ramp_end) reads back as the taper
    assert lane_map.road.taper_end == pytest.approx(RoadGeometry.i80().taper_end)
    assert lane_map.lane_width == pytest.approx(3.66)
    host = next(t for t in tracks if t.vehicle_id == 101)
    # host centre starts on the on-ramp lanelet (just before the gore), runs into the
    # auxiliary lanelet and ends in the merge lane
    assert host.lane[0] == 8 and host.lane[-1] == 6
    assert list(dict.fromkeys(host.lane.tolist())) == [8, 7, 6]
    cases, summary = extract_commonroad(p)
    assert summary["cases"] == 1 and summary["by_outcome"][outcome.value] == 1
    _check(case, cases[0])


def test_simulated_cases_round_trip(tmp_path):
    sim = pytest.importorskip("merge_env.sim.simulator")
    cases, _ = sim.simulate_cases(range(12))
    checked = 0
    for c in cases:
        if c.interaction_start >= c.merge_frame:
            continue
        if c.front.x[0] <= c.host.x[0] - c.host.length + 2.0:
            continue  # the simulator's target is not the host's lag vehicle (see test_extract)
        p = write_commonroad(c, tmp_path / f"{c.meta['seed']}.xml", RoadGeometry.i80())
        got, summary = extract_commonroad(p)
        assert summary["cases"] == 1, summary
        _check(c, got[0])
        checked += 1
        if checked == 4:
            break
    assert checked == 4


def test_short_tracks_counted(tmp_path):
    case = scenes.merge_case(Outcome.YIELD)
    from merge_env.tracks import Case

    short = case.others[0].window(case.others[0].first_frame, case.others[0].first_frame + 2)
    c2 = Case(case.case_id, case.host, case.target, case.front, case.merge_frame,
              case.interaction_start, case.outcome, others=(short,))
    p = write_commonroad(c2, tmp_path / "s.xml")
    assert read_commonroad(p).skipped == {"short_track": 1}
    _, summary = extract_commonroad(p)
    assert summary["read_skipped"] == {"short_track": 1} and summary["cases"] == 1


def test_bad_files(tmp_path):
    p = tmp_path / "junk.xml"
    p.write_text("<notcommonroad/>")
    with pytest.raises(CommonRoadFormatError, match=r"junk\.xml"):
        read_commonroad(p)
    with pytest.raises(FileNotFoundError):
        read_commonroad(tmp_path / "missing.xml")


def test_split_on_ramp_and_auxiliary_lane(tmp_path):
    case = scenes.merge_case(Outcome.YIELD)
    p = write_commonroad(case, tmp_path / "split.xml", aux_segments=3, ramp_segments=2)
    lane_map = read_commonroad(p).lane_map
    assert (lane_map.merge_lane, lane_map.aux_lane, lane_map.ramp_lane) == (6, 7, 8)
    assert lane_map.road.gore == pytest.approx(117.8)
    assert lane_map.road.ramp_end == pytest.approx(202.3)
    assert sorted(set(lane_map.lane_of_lanelet.values())) == [1, 2, 3, 4, 5, 6, 7, 8]
    cases, summary = extract_commonroad(p)
    assert summary["cases"] == 1
    _check(case, cases[0])


# ------------------------------------------------------------------ hostile input (issue 14)
_spec_xml = importlib.util.spec_from_file_location(
    "commonroad_xml", Path(__file__).parent / "fixtures" / "commonroad_xml.py")
crxml = importlib.util.module_from_spec(_spec_xml)
sys.modules.setdefault("commonroad_xml", crxml)  # its dataclass looks its module up
_spec_xml.loader.exec_module(crxml)


def _cli_json(capsys):
    out = capsys.readouterr().out
    return json.loads(out[out.index("{"):])


def test_scripted_scene_extracts_one_yield(tmp_path):
    p = tmp_path / "s.xml"
    p.write_text(crxml.scene_xml(dt=0.1))
    cases, summary = extract_commonroad(p)
    assert summary["cases"] == 1 and summary["by_outcome"]["yield"] == 1
    c = cases[0]
    assert (c.host.vehicle_id, c.target.vehicle_id, c.front.vehicle_id) == (101, 102, 103)
    assert summary["problems"] == [] and summary["read_skipped"] == {}


@pytest.mark.parametrize("dt", [0.04, 0.05, 0.2])
def test_time_step_size_is_honoured(tmp_path, capsys, dt):
    """Issue 14: a 0.04 s scenario was stored as if its steps were 0.1 s apart."""
    ref, p = tmp_path / "ref.xml", tmp_path / f"dt{dt}.xml"
    ref.write_text(crxml.scene_xml(dt=0.1))
    p.write_text(crxml.scene_xml(dt=dt))
    assert main(["extract", str(ref), "--out", str(tmp_path / "a"), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["extract", str(p), "--out", str(tmp_path / "b"), "--no-progress"]) == 0
    assert _cli_json(capsys)["cases"] == 1
    (want,), (got,) = read_cases(tmp_path / "a"), read_cases(tmp_path / "b")
    assert got.dt == pytest.approx(0.1)
    assert got.merge_frame == want.merge_frame and got.outcome == want.outcome
    host = got.host
    t = host.frames * 0.1  # time step 0 at t = 0 in the script
    tol = 0.02 if dt > 0.1 else 2e-3  # linear interpolation between samples
    np.testing.assert_allclose(host.x, 120.0 + 5.0 * t + 0.05 * t**2, atol=tol)
    np.testing.assert_allclose(host.v, 5.0 + 0.1 * t, atol=2e-4)
    np.testing.assert_allclose(host.a, 0.1, atol=2e-4)
    np.testing.assert_allclose(got.target.v, 5.5 - 0.16 * got.target.frames * 0.1, atol=2e-4)


@pytest.mark.parametrize("dt", ["0", "-0.1", "nan", "inf", "abc", None])
def test_bad_time_step_size_names_the_file(tmp_path, capsys, dt):
    p = tmp_path / "bad_dt.xml"
    text = crxml.scene_xml(dt=dt if dt is not None else 0.1)
    if dt is None:
        text = text.replace('timeStepSize="0.1" ', "")
    p.write_text(text)
    with pytest.raises(CommonRoadFormatError, match=r"bad_dt\.xml: timeStepSize must be a "
                                                    r"positive, finite number of seconds"):
        read_commonroad(p)
    assert main(["extract", str(p), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(p) in err[0] and repr(dt) in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("edit", "what"), [
    (lambda k, v: [float("nan"), v[1], v[2], v[3]] if k == 30 else v, r"position \[nan, "),
    (lambda k, v: [v[0], float("inf"), v[2], v[3]] if k == 30 else v, r"position \[[-\d.]+, inf"),
    (lambda k, v: [v[0], v[1], float("nan"), v[3]] if k == 30 else v, r"velocity nan$"),
])
def test_non_finite_state_is_reported(tmp_path, edit, what):
    p = tmp_path / "nan.xml"
    p.write_text(crxml.scene_xml(edit={104: edit}))
    data = read_commonroad(p)
    assert data.skipped == {"non_finite_value": 1}
    assert sorted(t.vehicle_id for t in data.tracks) == [101, 102, 103, 105]
    assert len(data.problems) == 1
    assert re.fullmatch(rf"{re.escape(str(p))}: obstacle 104: time step 30: non-finite {what}.*",
                        data.problems[0])
    _, summary = extract_commonroad(p)
    assert summary["cases"] == 1 and summary["read_skipped"] == {"non_finite_value": 1}
    assert summary["problems"] == list(data.problems)
    with pytest.raises(CommonRoadFormatError, match=r"nan\.xml: obstacle 104: time step 30"):
        read_commonroad(p, strict=True)


@pytest.mark.parametrize("angle", ["1e20", "-1e12", "nan", "inf", "10001"])
def test_absurd_orientation_is_rejected_not_looped_on(tmp_path, capsys, angle):
    """commonroad-io wraps orientations by subtracting 2 pi in a loop (forever for 1e20): the
    reader rejects such a file first, naming it and the value (found by CI's fuzzing)."""
    p = tmp_path / "turn.xml"
    text = crxml.scene_xml()
    first = text.index("<orientation><exact>") + len("<orientation><exact>")
    p.write_text(text[:first] + angle + text[text.index("</exact>", first):])
    with pytest.raises(CommonRoadFormatError, match=rf"turn\.xml: orientation {angle} rad is not "
                                                    r"a finite angle within \+-10000 rad"):
        read_commonroad(p)
    assert main(["extract", str(p), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(p) in err[0]


def test_large_but_finite_orientation_reads(tmp_path):
    p = tmp_path / "turns.xml"
    text = crxml.scene_xml()
    first = text.index("<orientation><exact>") + len("<orientation><exact>")
    p.write_text(text[:first] + "628.3" + text[text.index("</exact>", first):])
    assert len(read_commonroad(p).tracks) == 5


def test_2018b_header_on_2020a_body_is_explained(tmp_path, capsys):
    p = tmp_path / "old.xml"
    p.write_text(crxml.scene_xml(version="2018b"))
    with pytest.raises(CommonRoadFormatError, match=r"old\.xml: the header says "
                                                    r"commonRoadVersion 2018b but has no 'tags'"):
        read_commonroad(p)
    q = tmp_path / "future.xml"
    q.write_text(crxml.scene_xml(version="2031x"))
    with pytest.raises(CommonRoadFormatError, match=r"future\.xml: commonRoadVersion '2031x' is "
                                                    r"not supported \(supported: 2018b, 2020a\)"):
        read_commonroad(q)
    r = tmp_path / "cut.xml"
    r.write_text(crxml.scene_xml()[:5000])
    with pytest.raises(CommonRoadFormatError, match=r"cut\.xml: not a readable CommonRoad"):
        read_commonroad(r)
    assert main(["extract", str(p), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "NoneType" not in err and len(err.strip().splitlines()) == 1


def test_batch_skips_scenes_without_a_ramp_merge(tmp_path, capsys):
    """Issue 14: a batch aborted at the first scene without an on-ramp lanelet."""
    files = [tmp_path / "a.xml", tmp_path / "plain.xml", tmp_path / "b.xml"]
    files[0].write_text(crxml.scene_xml())
    files[1].write_text(crxml.scene_xml(ramp=False))
    # another merge (other vehicles): the same one at another time step is a duplicate_merge
    other = [dataclasses.replace(s, obstacle_id=s.obstacle_id + 50) for s in crxml.yield_scene()]
    files[2].write_text(crxml.scene_xml(other, dt=0.05))
    args = ["extract", *map(str, files), "--out", str(tmp_path / "o"), "--no-progress"]
    assert main(args) == 0
    summary = _cli_json(capsys)
    assert summary["cases"] == 2 and summary["read_skipped"] == {"scene_no_ramp_merge": 1}
    assert len(read_cases(tmp_path / "o")) == 2
    per_file = json.loads((tmp_path / "o" / "_meta" / "summary.json").read_text())["per_file"]
    assert [f["cases"] for f in per_file] == [1, 0, 1]
    assert per_file[1]["problems"] == [f"{files[1]}: no ramp merge found (need an on-ramp "
                                       "lanelet without a left neighbour whose successor is an "
                                       "auxiliary lanelet right of a main lanelet)"]
    proc = subprocess.run([sys.executable, "-m", "eval.cli", *args[:-2], str(tmp_path / "s"),
                           "--strict", "--no-progress"], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(
                              Path(__file__).resolve().parents[3]) + os.pathsep
                              + os.environ.get("PYTHONPATH", "")})
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"mergebench extract: error: {files[1]}: no ramp merge found (need an on-ramp lanelet "
        "without a left neighbour whose successor is an auxiliary lanelet right of a main "
        "lanelet)"]
    assert not (tmp_path / "s").exists()
