"""Family members named on the command line as users type them: ``evaluate`` and ``closed-loop``
take ``BASE+KIND:VALUE`` like any predictor name (``mix_oracle`` gets the truth there)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from eval.decision_log import read_log

ROOT = Path(__file__).resolve().parents[2]


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], capture_output=True, text=True,
                          env=env, timeout=600)  # fmt: skip


def test_evaluate_scores_members(data_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    p = cli("evaluate", "--predictor", "cv", "cv+temp:1", "cv+shift:-0.5", "cv+mix_oracle:1",
            "--data", str(data_dir), "--out", str(out), "--bootstrap", "0", "--test-fraction", "0.5",
            "--no-progress")  # fmt: skip
    assert p.returncode == 0, p.stderr
    r = json.loads(out.read_text())["predictors"]
    for k in ("B", "C", "D"):
        assert r["cv+temp:1"][k] == pytest.approx(r["cv"][k], rel=1e-9)  # the identity
    assert r["cv+shift:-0.5"]["D"] > r["cv"]["D"] and r["cv+shift:-0.5"]["C"] < r["cv"]["C"]
    assert r["cv+mix_oracle:1"]["B"] == 0.0  # the truth itself
    p = cli("evaluate", "--predictor", "cv+temp:-1", "--data", str(data_dir), "--out", str(out))
    assert p.returncode == 2 and "temperature must be > 0" in p.stderr


def test_closed_loop_member_mixed_fully_with_the_oracle_acts_as_it(tmp_path: Path) -> None:
    out = tmp_path / "cl"
    p = cli("closed-loop", "--planner", "risk", "--predictor", "cv+mix_oracle:1", "oracle",
            "--episodes", "2", "--train-cases", "6", "--out", str(out), "--no-progress")  # fmt: skip
    assert p.returncode == 0, p.stderr
    log = read_log(out)
    by = {}
    for d in log.decisions:
        by.setdefault(d["predictor"], []).append((d["episode"], d["chosen"], d["label"]))
    assert by["cv+mix_oracle:1"] == by["oracle"] and by["oracle"]
