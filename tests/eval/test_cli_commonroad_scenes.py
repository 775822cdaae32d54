"""Extracted CommonRoad scenes keep their own road through every command (no ``--road``), and a
merge that several scene variants repeat is extracted once.

The batch: four scripted merges on a road that is no preset (gore 100.7 m, ramp end 243.2 m)
written as CommonRoad scenes, plus three variants (other scenes repeating the merges of s0
and s1 with fewer surrounding vehicles). Scene s2 has the same host ID and merge frame as s0
but tracks 0.6 m apart: another merge, kept.
"""

from __future__ import annotations

import importlib.util
import json
from dataclasses import replace
from pathlib import Path

import pyarrow.parquet as pq
import pytest

pytest.importorskip("commonroad")

from eval.cli import main
from merge_env.config import Outcome
from merge_env.data.commonroad import write_commonroad
from merge_env.road import RoadGeometry

_spec = importlib.util.spec_from_file_location(
    "data_scenes", Path(__file__).parents[1] / "merge_env" / "data" / "fixtures" / "scenes.py")
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)

ROAD = RoadGeometry(gore=100.7, ramp_end=243.2, taper_end=270.0, ramp_start=20.0,
                    section_length=400.0, name="scene")
# scene name -> (outcome, i (host shifted 0.3 i m), obstacle id offset, others kept)
SCENES = {
    "s0": (Outcome.YIELD, 0, 100, 2), "s0_v2": (Outcome.YIELD, 0, 100, 1),
    "s0_v3": (Outcome.YIELD, 0, 100, 0), "s1": (Outcome.PASS, 1, 110, 2),
    "s1_v2": (Outcome.PASS, 1, 110, 1), "s2": (Outcome.YIELD, 2, 100, 2),
    "s3": (Outcome.PASS, 3, 130, 2),
}


@pytest.fixture(scope="module")
def extracted(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenes")
    files = []
    for name, (outcome, i, offset, n_others) in SCENES.items():
        case = scenes.merge_case(outcome, i=i)
        case = replace(case, others=case.others[:n_others])
        files.append(str(write_commonroad(case, d / f"{name}.xml", ROAD, id_offset=offset)))
    out = d / "cases"
    assert main(["extract", *files, "--out", str(out), "--no-progress"]) == 0
    return out


def test_repeated_merges_are_extracted_once(extracted):
    summary = json.loads((extracted / "_meta" / "summary.json").read_text())
    assert summary["hosts"] == 7 and summary["cases"] == 4
    assert summary["skipped"] == {"duplicate_merge": 3}
    assert summary["by_outcome"] == {"yield": 2, "pass": 2}
    assert sorted(summary["skip_examples"]["duplicate_merge"]) == [
        "s0_v2/v101/f70 = s0/v101/f70", "s0_v3/v101/f70 = s0/v101/f70",
        "s1_v2/v111/f70 = s1/v111/f70"]
    per = {Path(p["file"]).stem: p for p in summary["per_file"]}
    assert per["s0_v2"]["cases"] == 0 and per["s0_v2"]["skipped"] == {"duplicate_merge": 1}
    assert per["s0"]["samples"] == summary["samples"] // 4
    table = pq.read_table(extracted / "cases.parquet").to_pandas()
    assert sorted(table["case_id"]) == ["s0/v101/f70", "s1/v111/f70", "s2/v101/f70",
                                        "s3/v131/f70"]
    # the scene's own road travels with every case
    assert set(table["road"]) == {"commonroad"}
    assert table["road_gore"].tolist() == pytest.approx([100.7] * 4)
    assert table["road_ramp_end"].tolist() == pytest.approx([243.2] * 4)


def test_stats_on_the_scenes_road_and_a_disagreeing_road_is_an_error(extracted, tmp_path,
                                                                       capsys):
    out = tmp_path / "stats.json"
    assert main(["stats", str(extracted), "--out", str(out), "--no-plots"]) == 0
    q = json.loads(out.read_text())["quantities"]
    # host front at the merge frame (t = 7.0 s): 120 + 5 t + 0.05 t^2 + 0.3 i, i = 0..3
    pos = sorted((120.0 + 35.0 + 2.45 + 0.3 * i - 100.7) / (243.2 - 100.7) for i in range(4))
    assert q["merge_position"]["n"] == 4
    assert q["merge_position"]["p50"] == pytest.approx((pos[1] + pos[2]) / 2, abs=2e-3)
    for key in ("state_speed", "state_lag_dx", "state_lead_dx", "state_dist_to_ramp_end"):
        assert q[key]["n"] > 100, key
    capsys.readouterr()
    assert main(["stats", str(extracted), "--out", str(tmp_path / "b.json"), "--no-plots",
                 "--road", "us101"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "carry their own road geometry" in err
    assert "drop --road" in err and not (tmp_path / "b.json").exists()


def test_render_bench_train_evaluate_closed_loop_and_calibrate_need_no_road(extracted, tmp_path, capsys):
    assert main(["render", str(extracted), "--out", str(tmp_path / "a.gif"), "--step",
                 "20"]) == 0
    assert main(["render", str(extracted), "--out", str(tmp_path / "b.gif"), "--road",
                 "i80"]) == 2
    assert "carry their own road geometry" in capsys.readouterr().err
    assert main(["bench", "--data", str(extracted), "--out", str(tmp_path / "bench"),
                 "--predictors", "uniform", "cv", "--bootstrap", "10", "--no-progress"]) == 0
    res = json.loads((tmp_path / "bench" / "results.json").read_text())
    assert res["data"]["n_cases"] == 4 and res["data"]["n_samples"] > 0
    assert main(["train", "--predictor", "cv", "--data", str(extracted), "--out",
                 str(tmp_path / "cv.npz"), "--no-progress"]) == 0
    assert main(["evaluate", "--predictor", str(tmp_path / "cv.npz"), "--data", str(extracted),
                 "--out", str(tmp_path / "ev.json"), "--no-split", "--bootstrap", "10",
                 "--no-progress"]) == 0
    assert main(["closed-loop", "--planner", "gap", "--predictor", "cv", "--episodes", "2",
                 "--mode", "replay", "--data", str(extracted), "--out", str(tmp_path / "cl"),
                 "--train-cases", "10", "--no-progress"]) == 0
    assert main(["calibrate", "--data", str(extracted), "--trials", "2", "--cases", "10",
                 "--out", str(tmp_path / "cal" / "p.json"), "--no-progress"]) == 0
    doc = json.loads((tmp_path / "cal" / "p.json").read_text())
    assert doc["calibration"]["trials"] == 2
    assert f"stats of {extracted}" in doc["calibration"]["targets"]


def test_scenes_cut_differently_keep_their_own_roads(tmp_path, capsys):
    """Scenes of one site cut at different points give different geometries: every command
    labels and measures each case on its own scene's road."""
    other = RoadGeometry(gore=90.0, ramp_end=230.0, taper_end=260.0, ramp_start=10.0,
                         section_length=380.0, name="scene")
    files = []
    for name, road, (outcome, i, offset) in (("a", ROAD, (Outcome.YIELD, 0, 100)),
                                              ("b", other, (Outcome.PASS, 1, 110)),
                                              ("c", ROAD, (Outcome.PASS, 3, 130))):
        files.append(str(write_commonroad(scenes.merge_case(outcome, i=i), tmp_path / f"{name}.xml",
                                          road, id_offset=offset)))
    out = tmp_path / "cases"
    assert main(["extract", *files, "--out", str(out), "--no-progress"]) == 0
    table = pq.read_table(out / "cases.parquet").to_pandas().set_index("case_id")
    assert table["road_gore"].to_dict() == pytest.approx(
        {"a/v101/f70": 100.7, "b/v111/f70": 90.0, "c/v131/f70": 100.7})
    assert main(["stats", str(out), "--out", str(tmp_path / "s.json"), "--no-plots"]) == 0
    q = json.loads((tmp_path / "s.json").read_text())["quantities"]["merge_position"]
    host_x = [120.0 + 35.0 + 2.45 + 0.3 * i for i in (0, 1, 3)]
    pos = [(host_x[0] - 100.7) / 142.5, (host_x[1] - 90.0) / 140.0, (host_x[2] - 100.7) / 142.5]
    assert q["p50"] == pytest.approx(sorted(pos)[1], abs=2e-3)
    assert main(["bench", "--data", str(out), "--out", str(tmp_path / "bench"), "--predictors",
                 "cv", "--bootstrap", "10", "--no-progress"]) == 0
    assert json.loads((tmp_path / "bench" / "results.json").read_text())["data"]["n_cases"] == 3
    capsys.readouterr()
    assert main(["train", "--predictor", "cv", "--data", str(out), "--out",
                 str(tmp_path / "cv.npz"), "--no-progress", "--road", "us101"]) == 2
    assert "carry their own road geometry" in capsys.readouterr().err
