"""The closed loop's decision and episode records are JSON values as they are built, so the log
writes them without a cleaning copy (``DecisionLogWriter.write(..., is_json=True)``): every
shipped planner, the oracle and a fitted predictor, the batched engine, one episode at a time
and replay mode; and a record that is not one is refused, never written half."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from eval import planners as planner_registry
from eval.closed_loop import ORACLE, ClosedLoopConfig, run_episode_block, train_predictor
from eval.decision_log import DecisionLogWriter, read_log
from merge_env.config import Mode
from merge_env.sim.cases import simulate_cases


def _json_problems(value, path="record"):
    """Where ``value`` is not a JSON value as ``json.loads`` gives one back."""
    t = type(value)
    if t is dict:
        out = []
        for k, v in value.items():
            if type(k) is not str:
                out.append(f"{path}: key {k!r}")
            out += _json_problems(v, f"{path}.{k}")
        return out
    if t is list:
        return [p for i, v in enumerate(value) for p in _json_problems(v, f"{path}[{i}]")]
    if t is float:
        return [] if math.isfinite(value) else [f"{path}: {value}"]
    if t in (str, int, bool) or value is None:
        return []
    return [f"{path}: {t.__name__}"]


@pytest.fixture(scope="module")
def cv():
    return train_predictor("cv", n_cases=20, preset="i80_congested")


@pytest.mark.parametrize("batch", [16, 1])
def test_simulated_records_are_json_values(cv, batch):
    planners = [(name, planner_registry.make(name)) for name in planner_registry.available()]
    assert len(planners) >= 5
    records = run_episode_block((0, 6), planners=planners, predictors=[(ORACLE, ORACLE), ("cv", cv)],
                                config=ClosedLoopConfig(preset="i80_congested"), seed=0, cases=None,
                                batch=batch)
    kinds = {r["record"] for r in records}
    assert kinds == {"decision", "episode"} and len(records) > 100
    problems = [p for r in records for p in _json_problems(r)]
    assert problems == []


def test_replayed_records_are_json_values(cv):
    cfg = replace(ClosedLoopConfig(preset="i80_congested"), mode=Mode.REPLAY)
    cases, _ = simulate_cases(np.arange(3) + 500, "i80_congested", None, cfg.time)
    records = run_episode_block((0, 3), planners=[("risk_bounded", planner_registry.make("risk_bounded"))],
                                predictors=[("cv", cv)], config=cfg, seed=0, cases=cases)
    assert {r["record"] for r in records} == {"decision", "episode"}
    assert [p for r in records for p in _json_problems(r)] == []


def test_is_json_writes_and_keeps_the_record_as_read_back(tmp_path):
    rec = {"record": "decision", "x": [1.5, None, 2], "s": {"a": True}}
    ep = {"record": "episode", "episode": 0}
    with DecisionLogWriter(tmp_path / "a.jsonl", keep=True) as w:
        w.write(rec, is_json=True)
        w.write(ep, is_json=True)
    assert "log_sha256" not in ep  # the caller's record is left as it is
    back = read_log(tmp_path / "a.jsonl")
    assert back.decisions == w.contents.decisions == [rec]
    assert back.episodes == w.contents.episodes
    with DecisionLogWriter(tmp_path / "b.jsonl") as w:
        with pytest.raises(ValueError):
            w.write({"record": "decision", "x": float("nan")}, is_json=True)
        with pytest.raises(TypeError):
            w.write({"record": "decision", "x": np.int64(1)}, is_json=True)
    assert (tmp_path / "b.jsonl").read_text() == ""  # nothing half-written
