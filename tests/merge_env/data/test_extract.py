"""Tests for merge-case extraction, including NGSIM-format round trips."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from merge_env.config import Outcome
from merge_env.data.extract import ExtractConfig, count_samples, extract_cases, merge_summaries
from merge_env.data.ngsim import FT, NO_SMOOTHING, NgsimNoise, read_ngsim, write_ngsim
from merge_env.road import RoadGeometry
from merge_env.tracks import Case, Track

_spec = importlib.util.spec_from_file_location(
    "data_scenes", Path(__file__).parent / "fixtures" / "scenes.py")
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)
merge_case = scenes.merge_case


def _by_host(cases):
    return {c.meta["host_id"]: c for c in cases}


def _assert_same(orig: Case, got: Case, layout, tol):
    ids = layout.vehicle_ids
    assert got.meta["host_id"] == ids[0]
    assert got.meta["target_id"] == ids[1]
    assert got.meta["front_id"] == ids[2]
    assert got.outcome == orig.outcome
    assert got.merge_frame == orig.merge_frame + layout.frame_offset
    for a, b in zip(orig.roles, got.roles):
        f = b.frames - layout.frame_offset
        ia = a.index(f)
        assert np.max(np.abs(a.x[ia] - b.x)) <= tol
        assert np.max(np.abs(a.y[ia] - b.y)) <= tol
        assert np.array_equal(a.lane[ia], b.lane)
        assert abs(a.length - b.length) <= 0.005 * FT + 1e-9


def test_handmade_round_trip_exact_precision(tmp_path):
    cases = [merge_case(Outcome.YIELD, i=0), merge_case(Outcome.PASS, i=1),
             merge_case(Outcome.YIELD, i=2, merge_at=60), merge_case(Outcome.PASS, i=3, n=110)]
    layouts = write_ngsim(cases, tmp_path / "rt.txt")
    got, summary = extract_cases(read_ngsim(tmp_path / "rt.txt", smoothing=NO_SMOOTHING))
    assert summary["cases"] == 4 and summary["skipped"] == {}
    assert summary["by_outcome"] == {"yield": 2, "pass": 2}
    assert summary["samples"] == sum(count_samples(c) for c in got) > 0
    by = _by_host(got)
    for c, lay in zip(cases, layouts):
        g = by[lay.vehicle_ids[0]]
        _assert_same(c, g, lay, tol=0.0005 * FT + 1e-9)
        assert g.first_frame == c.first_frame + lay.frame_offset  # whole case kept
        # kept until keep_after = 5 s after the merge, where the recording allows
        assert g.last_frame == min(c.last_frame, c.merge_frame + 50) + lay.frame_offset
        # interaction start: first frame with time gap < 3 s past the gore -> frame 0
        assert g.interaction_start == g.first_frame
        assert {t.vehicle_id for t in g.others} == set(lay.vehicle_ids[3:])


def test_round_trip_with_noise_and_smoothing(tmp_path):
    cases = [merge_case(Outcome.YIELD, i=0), merge_case(Outcome.PASS, i=1)]
    layouts = write_ngsim(cases, tmp_path / "n.csv", form="csv", noise=NgsimNoise(0.2, 0.05),
                          rng=3)
    got, summary = extract_cases(read_ngsim(tmp_path / "n.csv"))
    assert summary["cases"] == 2
    by = _by_host(got)
    for c, lay in zip(cases, layouts):
        _assert_same(c, by[lay.vehicle_ids[0]], lay, tol=0.35)


def test_simulator_round_trip(tmp_path):
    sim = pytest.importorskip("merge_env.sim.simulator")
    cases, _ = sim.simulate_cases(range(40))
    assert len(cases) >= 30
    layouts = write_ngsim(cases, tmp_path / "sim.txt")
    got, summary = extract_cases(read_ngsim(tmp_path / "sim.txt", smoothing=NO_SMOOTHING))
    by = _by_host(got)
    # the simulator chooses its roles with the extractor's definition: every case comes back
    assert summary["cases"] == len(cases) and summary["skipped"] == {}
    for c, lay in zip(cases, layouts):
        _assert_same(c, by[lay.vehicle_ids[0]], lay, tol=0.0005 * FT + 1e-9)
    assert set(summary["by_outcome"]) == {"yield", "pass"}


def _tracks(case: Case):
    return [*case.roles, *case.others]


def test_skip_reasons_counted():
    base = merge_case(Outcome.YIELD, others=False)
    host, target, front = base.roles
    m = base.merge_frame
    cases = {}
    # no front: drop it
    cases["no_front"] = [host, target]
    # no target: no merge-lane vehicle at all
    cases["no_target"] = [host]
    # short future: cut every track 10 frames after the merge
    cases["short_future"] = [t.window(t.first_frame, m + 10) for t in base.roles]
    # no interaction: target 60 m behind (time gap > 3 s)
    far = Track(2, target.frames, target.x - 60, target.y, target.v, target.a, target.lane, 4.8, 1.8)
    cases["no_interaction"] = [host, far, front]
    for reason, tracks in cases.items():
        got, summary = extract_cases(tracks)
        assert got == [], reason
        assert summary["skipped"] == {reason: 1}, reason
        assert summary["skip_examples"] == {reason: [f"tracks/v1/f{m}"]}, reason
        assert summary["hosts"] == 1
    # short history: the case starts 5 frames before the merge
    cut = [t.window(m - 5, t.last_frame) for t in base.roles]
    got, summary = extract_cases(cut)
    assert summary["skipped"] == {"short_history": 1}


def test_gappy_host_dropped_by_reader_and_reported(tmp_path):
    from merge_env.data.ngsim import ngsim_columns, tracks_columns, write_ngsim_columns

    c = merge_case(Outcome.PASS, others=False)
    cols = tracks_columns(list(c.roles))
    keep = np.ones(cols["vid"].shape[0], bool)
    keep[30:33] = False  # host loses 3 frames
    write_ngsim_columns(ngsim_columns({k: v[keep] for k, v in cols.items()}), tmp_path / "g.txt")
    got, summary = extract_cases(read_ngsim(tmp_path / "g.txt"))
    assert got == [] and summary["hosts"] == 0
    assert summary["read_skipped"] == {"frame_gap": 1}


def test_us101_lanes_configurable():
    base = merge_case(Outcome.PASS, others=False)
    shifted = [Track(t.vehicle_id, t.frames, t.x + 100.0, t.y - 3.66, t.v, t.a, t.lane - 1,
                     t.length, t.width) for t in base.roles]
    road = RoadGeometry.us101()  # main lanes 4-5, auxiliary lane 6
    got, summary = extract_cases(shifted, road, ExtractConfig(ramp_lanes=(6, 7)))
    assert summary["cases"] == 1 and got[0].outcome is Outcome.PASS
    assert got[0].merge_frame == base.merge_frame
    # with I-80 lanes nothing is a host
    _, s2 = extract_cases(shifted)
    assert s2["hosts"] == 0


def test_config_validation_and_merge_summaries():
    with pytest.raises(ValueError, match=r"ExtractConfig\.keep_after"):
        ExtractConfig(keep_after=-1)
    with pytest.raises(ValueError, match="merge lane 6 is also a ramp lane"):
        ExtractConfig(ramp_lanes=(6, 7)).lanes_for(RoadGeometry.i80())
    s = merge_summaries([
        {"files": ["a"], "hosts": 2, "cases": 1, "samples": 5, "by_outcome": {"yield": 1},
         "skipped": {"no_front": 1}, "read_skipped": {}},
        {"files": ["b"], "hosts": 1, "cases": 1, "samples": 3, "by_outcome": {"pass": 1},
         "skipped": {"no_front": 2}, "read_skipped": {"frame_gap": 1}},
    ])
    assert s["cases"] == 2 and s["samples"] == 8 and s["skipped"] == {"no_front": 3}
    assert s["by_outcome"] == {"yield": 1, "pass": 1} and s["files"] == ["a", "b"]
