"""Merge statistics on a hand-scripted case whose gaps are worked out by hand below."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from eval.cli import main
from merge_env.calibration.fit import finite_targets
from merge_env.config import Outcome
from merge_env.data.cases import write_cases
from merge_env.data.stats import (
    StatsConfig,
    compare,
    comparison_table,
    load_reference,
    merge_samples,
    stats_document,
    summary,
)
from merge_env.tracks import Case, Track

_spec = importlib.util.spec_from_file_location(
    "data_scenes", Path(__file__).parent / "fixtures" / "scenes.py")
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)

DT = 0.1
N = 41  # frames 0..40, t = 0..4 s
T = np.arange(N) * DT


def _track(vid, x0, v, lane, y, length=4.5):
    lane_arr = np.full(N, lane) if np.isscalar(lane) else lane
    y_arr = np.full(N, y) if np.isscalar(y) else y
    return Track(vid, np.arange(N), x0 + v * T, y_arr, np.full(N, float(v)), np.zeros(N), lane_arr,
                 length, 1.8)


def scripted_case(follower_speed=6.0):
    """I-80 geometry (lane width 3.66 m, merge lane 6, ramp lane 7, gore 117.8 m, ramp end 202.3 m).

    Host: x = 130 + 5 t, length 5, on lane 7 until frame 19, lane 6 from frame 20 (merge frame,
    t = 2 s); y moves linearly from 23.79 to 20.13 between frames 10 and 30 (2.0 s).
    Front (new leader): lane 6, x = 155 + 4 t, length 4.5 -> at t = 2: x = 163.
    Target (new follower): lane 6, x = 120 + 6 t -> at t = 2: x = 132.
    Other: lane 6, x = 125 + 20 t: behind the host's front at t = 0 (125 < 130, host on the ramp
    past the gore), at t = 2 at 165 (ahead of the host and of the front): a let-by.
    Lane 5 vehicle at x = 135 + 5 t: not in the target lane, must be ignored.
    """
    lane = np.where(np.arange(N) < 20, 7, 6)
    y = np.interp(np.arange(N), [10, 30], [23.79, 20.13])
    host = _track(0, 130.0, 5.0, lane, y, length=5.0)
    target = _track(1, 120.0 + (6.0 - follower_speed) * 2.0, follower_speed, 6, 20.13)
    front = _track(2, 155.0, 4.0, 6, 20.13)
    other = _track(3, 125.0, 20.0, 6, 20.13)
    side = _track(4, 135.0, 5.0, 5, 16.47)
    return Case("hand/1", host, target, front, merge_frame=20, interaction_start=5,
                outcome=Outcome.YIELD, others=(other, side), dt=DT, source="test",
                meta={"road": "i80"})


def test_merge_frame_quantities_match_the_hand_computation():
    s = merge_samples([scripted_case()])
    assert s["accepted_lead_gap_m"] == pytest.approx([163 - 4.5 - 140])  # 18.5
    assert s["accepted_lead_gap_s"] == pytest.approx([18.5 / 5])
    assert s["accepted_lag_gap_m"] == pytest.approx([140 - 5 - 132])  # 3.0
    assert s["accepted_lag_gap_s"] == pytest.approx([3.0 / 6])
    assert s["merger_minus_follower_speed"] == pytest.approx([5 - 6])
    assert s["leader_minus_merger_speed"] == pytest.approx([4 - 5])
    assert s["merger_speed"] == pytest.approx([5.0])
    assert s["merge_position"] == pytest.approx([(140 - 117.8) / (202.3 - 117.8)])
    assert s["lane_change_duration"] == pytest.approx([2.0])
    assert s["let_by_share"] == pytest.approx([1.0])


def test_per_frame_states_match_the_hand_computation():
    s = merge_samples([scripted_case()])
    # frames 0..19 on the ramp before the merge frame
    for k in ("state_speed", "state_accel", "state_dist_to_ramp_end", "state_lag_dx", "state_lead_dx"):
        assert s[k].size == 20, k
    assert np.all(s["state_speed"] == 5.0) and np.all(s["state_accel"] == 0.0)
    assert np.median(s["state_dist_to_ramp_end"]) == pytest.approx(202.3 - 130 - 0.5 * 9.5)
    # lag: the fast 'other' (dx = -5 + 15 t) while behind (frames 0-3), then the target
    # (dx = -10 + t); lead: the front (dx = 25 - t) at frames 0-3 and 19, the other in between
    lag = np.array([-5 + 15 * t for t in T[:4]] + [-10 + t for t in T[4:20]])
    lead = np.array([25 - t for t in T[:4]] + [-5 + 15 * t for t in T[4:19]] + [25 - T[19]])
    assert s["state_lag_dx"] == pytest.approx(lag)
    assert s["state_lead_dx"] == pytest.approx(lead)
    assert s["state_lag_dv"] == pytest.approx([15.0] * 4 + [1.0] * 16)
    assert s["state_lead_dv"] == pytest.approx([-1.0] * 4 + [15.0] * 15 + [-1.0])


def test_time_gap_left_out_behind_a_standing_follower():
    s = merge_samples([scripted_case(follower_speed=0.2)], config=StatsConfig(min_speed=0.5))
    assert s["accepted_lag_gap_s"].size == 0
    assert s["accepted_lag_gap_m"] == pytest.approx([3.0])  # same position at the merge frame
    st = summary(s)
    assert st["accepted_lag_gap_s"]["n"] == 0 and st["accepted_lag_gap_m"]["n"] == 1


def test_summary_quantiles_and_comparison():
    st = summary({"merger_speed": np.arange(11.0)})
    assert st["merger_speed"] == {"p10": 1.0, "p25": 2.5, "p50": 5.0, "p75": 7.5, "p90": 9.0,
                                  "mean": 5.0, "n": 11}
    ref = {"quantities": {"merger_speed": {"p50": 4.0}},
           "samples": {"merger_speed": np.array([0.0, 4.0, 5.0, 6.0, 10.0])}}
    c = compare(st, ref, {"merger_speed": np.array([5.0])})
    assert c["merger_speed"]["ratio_of_medians"] == pytest.approx(5.0 / 4.0)
    assert c["merger_speed"]["median_diff"] == pytest.approx(1.0)
    # reference IQR 4..6 keeps {4, 5, 6}; W1 of a point mass at 5 to them = (1 + 0 + 1) / 3
    assert c["merger_speed"]["wasserstein_iqr"] == pytest.approx(2.0 / 3.0)


def test_shipped_references_hold_the_issue_figures():
    i80, us = load_reference("ngsim_i80"), load_reference("ngsim_us101")
    assert i80["quantities"]["accepted_lead_gap_s"]["p50"] == 1.35
    assert i80["quantities"]["leader_minus_merger_speed"]["p50"] == 0.15
    assert us["quantities"]["accepted_lag_gap_m"] == {"p10": 6.9, "p50": 14.3}
    assert "NGSIM" in i80["source"] and "NGSIM" in us["source"]
    # issue 24: the US-101 approach states and the I-80 accepted lead-gap spread
    assert {k: us["quantities"]["state_lag_dv"][k] for k in ("p10", "p50", "p90")} == {
        "p10": -5.6, "p50": -2.0, "p90": 0.9}
    assert us["quantities"]["state_speed"]["p25"] == 13.4
    assert us["quantities"]["state_dist_to_ramp_end"]["p10"] == 80.0
    assert (i80["quantities"]["accepted_lead_gap_s"]["p25"],
            i80["quantities"]["accepted_lead_gap_s"]["p75"]) == (0.88, 2.06)


def test_cli_writes_json_table_and_plot(tmp_path, capsys):
    write_cases([scripted_case()], tmp_path / "cases" / "c.parquet")
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps({"source": "hand", "quantities": {"accepted_lag_gap_s": {"p50": 0.4}},
                               "samples": {"accepted_lag_gap_s": [0.0, 0.4, 0.5, 0.6, 1.0]}}))
    out = tmp_path / "st" / "stats.json"
    assert main(["stats", str(tmp_path / "cases"), "--out", str(out), "--reference", str(ref)]) == 0
    doc = json.loads(out.read_text())
    assert doc["n_cases"] == 1
    assert doc["quantities"]["accepted_lead_gap_s"]["p50"] == pytest.approx(3.7)
    assert set(doc["quantities"]["merger_speed"]) == {"p10", "p25", "p50", "p75", "p90", "mean", "n"}
    row = doc["comparison"]["accepted_lag_gap_s"]
    assert row["ratio_of_medians"] == pytest.approx(0.5 / 0.4)
    assert row["wasserstein_iqr"] == pytest.approx(0.2 / 3)  # {0.4, 0.5, 0.6} vs 0.5
    md = out.with_suffix(".md").read_text()
    assert "| accepted_lag_gap_s | s |" in md and "hand" in md
    assert out.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    # a stats.json is itself a valid reference
    assert load_reference(out)["samples"]["accepted_lead_gap_s"] == pytest.approx([3.7])


def test_cli_bad_reference_is_one_line_error(tmp_path, capsys):
    write_cases([scripted_case()], tmp_path / "cases" / "c.parquet")
    bad = tmp_path / "bad.json"
    bad.write_text('{"quantities": {"nonsense": {"p50": 1}}}')
    assert main(["stats", str(tmp_path / "cases"), "--reference", str(bad), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "bad.json" in err and "nonsense" in err and len(err.strip().splitlines()) == 1


def test_shares_are_compared_as_shares_not_by_a_median():
    """Issue 24: 36.5 % against 0 % showed as 'diff p50 0' (the medians of 0/1 values)."""
    stats = {"let_by_share": {"p10": 0.0, "p25": 0.0, "p50": 0.0, "p75": 0.0, "p90": 0.0,
                              "mean": 0.0, "n": 100}}
    ref = {"source": "real", "quantities": {"let_by_share": {"p50": 0.0, "mean": 0.365, "n": 200}}}
    row = compare(stats, ref)["let_by_share"]
    assert "median_diff" not in row
    assert row["share_diff_points"] == pytest.approx(-36.5)
    half = 100 * 1.959964 * (0.365 * 0.635 / 200) ** 0.5
    assert row["share_diff_ci_points"] == pytest.approx([-36.5 - half, -36.5 + half])
    table = comparison_table(stats, {"let_by_share": row}, ref)
    assert "-36.5 pts [-43.2, -29.8]" in table and "share 0.365" in table


def test_stats_document_is_strict_json_and_reads_back_as_targets(tmp_path):
    """Issue 24: stats.json held bare NaN for quantities without values (not strict JSON)."""
    case = scenes.merge_case(Outcome.YIELD)
    # the host never on the ramp lane (7) before the merge: no per-frame state rows
    host = dataclasses.replace(case.host, lane=np.where(case.host.lane == 7, 8, case.host.lane))
    case = dataclasses.replace(case, host=host, meta={"road": "i80"})
    doc = stats_document([case], "one case")
    text = json.dumps(doc, allow_nan=False)
    assert doc["quantities"]["state_speed"] == {"p10": None, "p25": None, "p50": None,
                                                "p75": None, "p90": None, "mean": None, "n": 0}
    (tmp_path / "stats.json").write_text(text)
    ref = load_reference(tmp_path / "stats.json")
    targets, dropped = finite_targets(ref)
    assert dropped == [k for k in doc["quantities"] if doc["quantities"][k]["n"] == 0]
    assert "state_speed" in dropped and "merger_speed" in targets["quantities"]
