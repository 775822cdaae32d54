"""Planner plug-ins as a third party ships them: an installed distribution (dist-info with
entry_points.txt on sys.path) whose planner runs through ``mergebench closed-loop``, with its
parameters and per-decision reasons in the log; ``module:Class`` works too; a class that misses
part of the contract gets a one-line message."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from eval.cli import main
from eval.decision_log import read_log

ROOT = Path(__file__).resolve().parents[2]

PLUGIN = '''
from eval.planners import Decision, Planner, PlanKind


class CautiousPlanner(Planner):
    """Waits until the target has passed, then merges behind it."""

    name = "cautious"
    uses_predictions = False

    def __init__(self, margin: float = 2.5) -> None:
        self.margin = margin

    def choose(self, obs, answer):
        if obs.behind_gap > self.margin:
            return Decision(answer.index_of(PlanKind.MERGE_BEHIND), f"target passed by {obs.behind_gap:.1f} m")
        return Decision(answer.index_of(PlanKind.WAIT), "waiting for the target to pass")


class NoChoose(Planner):
    pass


class NotAPlanner:
    def choose(self, obs, answer):
        return 0


class HiddenParams(Planner):
    def __init__(self, k: int = 1) -> None:
        self._k = k

    def choose(self, obs, answer):
        return 0
'''


@pytest.fixture
def plugin_dir(install_distribution):
    return install_distribution(
        "mb_planner_mod", PLUGIN,
        "[mergebench.planners]\ncautious = mb_planner_mod:CautiousPlanner\n"
        "nochoose = mb_planner_mod:NoChoose\nbroken = mb_planner_mod:DoesNotExist\n",
    )


def test_installed_planner_runs_through_the_cli(plugin_dir, tmp_path) -> None:
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir), str(ROOT)])}
    # module:Class is logged by the class's registered name; its parameters set from the CLI
    cmd = [sys.executable, "-m", "eval.cli", "closed-loop", "--planner", "mb_planner_mod:CautiousPlanner",
           "gap", "--predictor", "oracle", "--episodes", "1", "--out", str(out), "--no-progress",
           "--planner-param", "cautious.margin=3.0"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    log = read_log(out / "decisions.jsonl")
    assert log.runs[0]["planners"]["cautious"] == {"margin": 3.0}
    assert log.runs[0]["planner_specs"] == {"cautious": "mb_planner_mod:CautiousPlanner", "gap": "gap"}
    by = {}
    for d in log.decisions:
        by.setdefault(d["planner"], []).append(d)
    assert set(by) == {"cautious", "gap"}
    by.pop("gap")
    for recs in by.values():
        assert recs and all(r["reason"] in ("waiting for the target to pass",) or
                            r["reason"].startswith("target passed by") for r in recs)
        assert all((r["chosen_name"] == "wait") == r["reason"].startswith("waiting") for r in recs)


def test_plugin_contract_errors_are_one_line(plugin_dir, tmp_path, capsys) -> None:
    def run(spec: str) -> str:
        rc = main(["closed-loop", "--planner", spec, "--predictor", "oracle", "--episodes", "1",
                   "--out", str(tmp_path / spec.replace(":", "_")), "--no-progress"])  # fmt: skip
        err = capsys.readouterr().err
        assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        return err

    assert "NoChoose does not implement choose(obs, answer)" in run("nochoose")
    assert "NoChoose does not implement choose(obs, answer)" in run("mb_planner_mod:NoChoose")
    assert "is not a subclass of eval.planners.Planner" in run("mb_planner_mod:NotAPlanner")
    assert "constructor argument 'k' is not stored as self.k" in run("mb_planner_mod:HiddenParams")
    assert "failed to load" in run("broken")
    err = run("nope")
    assert "unknown planner 'nope'" in err and "cautious" in err
    assert "has no attribute 'Nope'" in run("mb_planner_mod:Nope")
    assert "cannot import module 'no_such_mod'" in run("no_such_mod:X")
    # the installed name and module:Class name the same planner: one name, one line
    rc = main(["closed-loop", "--planner", "cautious", "mb_planner_mod:CautiousPlanner", "--predictor", "oracle",
               "--episodes", "1", "--out", str(tmp_path / "twice"), "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "two planners named 'cautious'" in err and len(err.strip().splitlines()) == 1
