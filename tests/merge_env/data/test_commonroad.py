"""Tests for the CommonRoad reader: scenarios written with commonroad-io from synthetic cases."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("commonroad")

from merge_env.config import Outcome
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
