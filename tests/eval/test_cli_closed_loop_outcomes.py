"""``mergebench closed-loop`` as typed: the experiment flags (planner parameters, plan set, time
limit, near-miss threshold, critical scenarios) and the outcome-grounded outputs (episode
partners, intervals, paired differences), read back with pandas."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from eval.cli import main
from eval.decision_log import read_log
from eval.scenarios import initial_conflict

REPO = Path(__file__).resolve().parents[2]


def test_experiment_flags_and_outcomes_through_the_cli(tmp_path) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "eval.cli", "closed-loop", "--planner", "risk_bounded", "gap",
           "--predictor", "oracle", "uniform", "--episodes", "1", "--out", str(out), "--no-progress",
           "--planner-param", "risk_bounded.bound=0.1", "--planner-param", "gap.min_space=4",
           "--plan-kinds", "abort", "wait", "merge_behind", "keep", "merge_ahead", "--max-time", "25",
           "--near-miss-ttc", "2.0", "--scenarios", "critical", "--critical-ttc", "1.0", "--train-cases", "4"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(REPO)}, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| risk_bounded | oracle | 1 |" in proc.stdout
    run = read_log(out).runs[0]
    assert run["planners"]["risk_bounded"]["bound"] == 0.1 and run["planners"]["gap"]["min_space"] == 4.0
    assert run["planner_params"] == {"risk_bounded": {"bound": 0.1}, "gap": {"min_space": 4}}
    assert run["config"]["plan_kinds"] == ["abort", "wait", "merge_behind", "keep", "merge_ahead"]
    assert run["config"]["max_time"] == 25.0 and run["config"]["near_miss_ttc"] == 2.0
    assert run["scenarios"] == "critical" and run["scenario_filter"] == {"max_gap": 0.0, "max_ttc": 1.0}

    eps = pd.read_parquet(out / "episodes.parquet")
    assert len(eps) == 4 and {"collision_with", "merged", "time_to_merge", "min_ttc", "safety"} <= set(eps)
    gap, ttc = initial_conflict(sorted(set(eps.episode_seed)), "i80_congested")
    assert ((gap <= 0.0) | (ttc <= 1.0)).all()  # only critical scenes ran
    assert sorted(set(eps.episode_seed)) != [0]
    assert (eps.duration <= 25.0 + 1e-9).all()
    assert not (eps.merged & eps.collision_with.notna()).any()  # merged means without a collision
    assert (eps.collision == eps.collision_with.notna()).all()
    decs = pd.read_parquet(out / "decisions.parquet")
    assert decs.plan_names.map(len).eq(5).all()
    assert set(decs.safety) <= {"safe", "near_miss", "unsafe"}
    ttc_any = decs.apply(lambda d: d.branch_min_ttc_any[d.chosen], axis=1)
    assert ((decs.safety == "near_miss") == (ttc_any.notna() & (ttc_any < 2.0) & (decs.safety != "unsafe"))).all()

    summary = json.loads((out / "summary.json").read_text())
    s = summary["risk_bounded/oracle"]
    assert s["n_episodes"] == 1 and len(s["merge_rate_ci"]) == 2
    assert s["merge_rate_ci"][0] <= s["merge_rate"] <= s["merge_rate_ci"][1]
    paired = json.loads((out / "paired.json").read_text())
    assert set(paired) == {"risk_bounded: oracle - uniform", "gap: oracle - uniform"}
    assert paired["gap: oracle - uniform"]["merge_rate"]["n"] == 1
    assert "Paired differences" in (out / "summary.md").read_text()
    report = (out / "report.html").read_text()
    assert "Worst decisions" in report and "Paired differences" in report
    assert report.count("<img") >= 1 and "| risk_bounded | oracle |" not in report  # tables are HTML


@pytest.mark.parametrize(("extra", "message"), [
    (["--planner-param", "risk_bounded.nope=1"], "planner 'risk_bounded' has no parameter 'nope'; its parameters: bound"),
    (["--planner-param", "risk.bound=1"], "--planner-param: 'risk' is not a chosen planner"),
    (["--planner-param", "risk_bounded=1"], "--planner-param: expected NAME.KEY=VALUE"),
    (["--planner-param", "risk_bounded.bound=2"], "RiskBoundedPlanner.bound: must lie in [0, 1]"),
    (["--threshold", "0.3"], "--threshold: none of the planners risk_bounded has a threshold parameter"),
    (["--plan-kinds", "wait", "jump"], "--plan-kinds:"),
    (["--max-time", "2"], "--max-time: ClosedLoopConfig.max_time: must exceed the horizon"),
    (["--near-miss-ttc", "-1"], "--near-miss-ttc:"),
    (["--critical-ttc", "1"], "--critical-gap / --critical-ttc: only with --scenarios critical"),
    (["--scenarios", "critical", "--mode", "replay"], "--scenarios critical: needs --mode simulate"),
])
def test_bad_experiment_flags_are_one_line_errors_that_write_nothing(tmp_path, capsys, extra, message) -> None:
    out = tmp_path / "run"
    rc = main(["closed-loop", "--planner", "risk_bounded", "--predictor", "oracle", "--episodes", "1",
               "--out", str(out), "--no-progress", *extra])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (out / "decisions.jsonl").exists()



def test_trusting_planner_follows_the_prediction_in_closed_loop(tmp_path) -> None:
    # the prediction-trusting planner on the same two critical episodes: with the oracle it merges
    # in both without a conservative decision; a member that shifts mass toward the more critical
    # reactions (over-estimating the threat) keeps it waiting: conservative decisions, no merge
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "eval.cli", "closed-loop", "--planner", "trusting", "--predictor",
           "oracle", "cv+shift:0.6", "--episodes", "2", "--scenarios", "critical", "--train-cases", "4",
           "--out", str(out), "--no-progress"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(REPO)}, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert read_log(out).runs[0]["planners"]["trusting"]["bound"] == 0.5
    eps = pd.read_parquet(out / "episodes.parquet").set_index(["predictor", "episode"])
    assert eps.loc["oracle", "merged"].all() and not eps.loc["cv+shift:0.6", "merged"].any()
    assert (eps.loc["oracle", "episode_seed"] == eps.loc["cv+shift:0.6", "episode_seed"]).all()
    decs = pd.read_parquet(out / "decisions.parquet")
    conservative = decs[decs.label == "conservative"].groupby("predictor").size()
    assert conservative.get("oracle", 0) == 0 and conservative.get("cv+shift:0.6", 0) > 10
    assert decs.reason.str.startswith(("predicted risk", "no plan below", "target passed")).all()
