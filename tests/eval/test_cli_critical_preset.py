"""The critical plan-choice preset by name from the CLI (``--preset i80_critical``): the run
logs the registered preset (the RL env's :data:`eval.rl.CRITICAL_PRESET`), its episodes are the
critical ones (short ramp, small gaps), and an unknown name lists it among the known ones."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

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
