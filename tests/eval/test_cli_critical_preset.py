"""The critical plan-choice preset by name (``--preset i80_critical``): the run logs the
registered preset (the RL env's :data:`eval.rl.CRITICAL_PRESET`), an unknown name lists it among
the known ones, and on one of its scenes a wrong prediction has a consequence (docs/study.md)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

from eval.closed_loop import ORACLE, ClosedLoopConfig, run_closed_loop, train_predictor
from eval.planners import RiskBoundedPlanner
from eval.rl import CRITICAL_PRESET
from merge_env.sim.drivers import PRESETS

ROOT = Path(__file__).resolve().parents[2]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], capture_output=True, text=True,
                          env=env, timeout=300)  # fmt: skip


def test_closed_loop_runs_the_critical_preset_by_name(tmp_path):
    out = tmp_path / "cl"
    proc = _cli("closed-loop", "--preset", "i80_critical", "--planner", "trusting", "--predictor",
                "oracle", "--episodes", "2", "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    run = json.loads((out / "decisions.jsonl").read_text().splitlines()[0])
    assert run["record"] == "run"
    assert run["config"]["preset"] == "i80_critical"  # a registered preset is logged by name
    # with the true reactions the prediction-trusting planner merges at once, without collision
    ep = pd.read_parquet(out / "episodes.parquet")
    assert ep["merged"].all() and not ep["collision"].any()
    assert ep["time_to_merge"].round(6).tolist() == [2.3, 2.3]


def test_an_unknown_preset_names_the_critical_one(tmp_path):
    proc = _cli("closed-loop", "--preset", "i80_critcal", "--planner", "trusting", "--predictor",
                "oracle", "--episodes", "1", "--out", str(tmp_path / "cl"), "--no-progress")
    assert proc.returncode == 2
    assert "i80_critical" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_the_rl_preset_is_the_registered_one():
    assert CRITICAL_PRESET is PRESETS["i80_critical"]
    base = PRESETS["i80_congested"]
    assert CRITICAL_PRESET.idm == base.idm and CRITICAL_PRESET.host == base.host
    assert CRITICAL_PRESET.road.gore == base.road.gore and CRITICAL_PRESET.road.ramp_end == base.road.gore + 35.0


def test_an_under_estimating_member_is_non_defensive_in_a_critical_scene(tmp_path):
    # scene 260 of i80_critical (docs/study.md): with the true reactions the reference planner
    # merges behind the target; a member that moves mass toward the least critical reactions
    # (under-estimating the threat, raising D) merges ahead into a near miss: non-defensive
    members = [(s, train_predictor(s, n_cases=10, preset="i80_critical")) for s in ("cv", "cv+shift:-0.6")]
    run_closed_loop([("risk_bounded", RiskBoundedPlanner())], [(ORACLE, ORACLE), *members], 1, tmp_path,
                    config=ClosedLoopConfig(preset="i80_critical"), first_episode=260, progress=False)  # fmt: skip
    decs = pd.read_parquet(tmp_path / "decisions.parquet")
    first = decs[decs.decision == 0].set_index("predictor")
    assert (first.episode_seed == 260).all()
    assert first.loc[ORACLE, ["chosen_name", "label", "safety"]].tolist() == ["merge_behind", "consistent", "safe"]
    assert first.loc["cv", "chosen_name"] == "merge_behind"
    assert first.loc["cv+shift:-0.6", ["chosen_name", "truth_choice_name", "label", "safety"]].tolist() == [
        "merge_ahead", "merge_behind", "non_defensive", "near_miss"]
    assert (decs[decs.predictor != "cv+shift:-0.6"].label != "non_defensive").all()
