"""Decision labels, per-decision C/D, the JSON Lines log (truncation), Parquet copies, summary."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from eval.decision_log import (
    DecisionLabel,
    DecisionLogWriter,
    format_summary,
    label_decision,
    per_sample_cd,
    read_log,
    resume_log,
    summarise,
    write_parquet,
)


def test_labels() -> None:
    assert label_decision(1, 3) is DecisionLabel.CONSERVATIVE
    assert label_decision(3, 1) is DecisionLabel.NON_DEFENSIVE
    assert label_decision(2, 2) is DecisionLabel.CONSISTENT
    assert label_decision(2, None) is DecisionLabel.UNKNOWN


def test_per_sample_cd_known_values() -> None:
    crit = np.array([[0.0, 1.0, 2.0, 3.0]])
    # gt = 1: weights |Cr_j - Cr_g| = 1, 1, 2 -> S = 4
    probs = np.array([[0.1, 0.2, 0.3, 0.4]])
    c, d = per_sample_cd(probs, np.array([1]), crit)
    assert c[0] == pytest.approx((1 / 4) * 0.09 + (2 / 4) * 0.16)
    assert d[0] == pytest.approx((1 / 4) * 0.01)
    # all weights zero -> 0
    c, d = per_sample_cd(np.full((1, 4), 0.25), np.array([0]), np.zeros((1, 4)))
    assert c[0] == 0.0 and d[0] == 0.0
    # perfect prediction -> 0
    c, d = per_sample_cd(np.array([[0, 0, 1.0, 0]]), np.array([2]), crit)
    assert c[0] == 0.0 and d[0] == 0.0
    with pytest.raises(ValueError, match="gt must lie"):
        per_sample_cd(probs, np.array([4]), crit)


def test_per_sample_cd_matches_metrics_module() -> None:
    metrics = pytest.importorskip("eval.metrics")
    rng = np.random.default_rng(0)
    probs = rng.dirichlet(np.ones(4), size=5)
    crit = np.sort(rng.uniform(0, 2, (5, 4)), axis=1)
    gt = rng.integers(0, 4, 5)
    c, d = per_sample_cd(probs, gt, crit)
    for i in range(5):
        res = metrics.brier_decomposition(probs[i : i + 1], gt[i : i + 1], crit[i : i + 1], normalisation="per_sample")
        assert res["C"] == pytest.approx(c[i], abs=1e-12)
        assert res["D"] == pytest.approx(d[i], abs=1e-12)


def _dec(i: int, label: str, planner: str = "gap") -> dict:
    return {"record": "decision", "planner": planner, "predictor": "uniform", "decision": i,
            "label": label, "C": 0.1 * i, "D": 0.0, "min_ttc": None, "probs": [[0.5, 0.5]],
            "state": {"time": float(i), "host_v": np.float64(3.0)}}


def test_writer_reader_roundtrip_and_truncation(tmp_path) -> None:
    path = tmp_path / "decisions.jsonl"
    with DecisionLogWriter(path, fsync_every=2) as w:
        w.write({"record": "run", "seed": 0})
        for i, lab in enumerate(["consistent", "conservative", "non_defensive"]):
            w.write(_dec(i, lab))
        w.write({"record": "episode", "planner": "gap", "predictor": "uniform", "merged": True,
                 "time_to_merge": 7.0, "collision": False, "x": float("inf")})
    log = read_log(tmp_path)
    assert len(log.runs) == 1 and len(log.decisions) == 3 and len(log.episodes) == 1
    assert not log.truncated
    assert log.episodes[0]["x"] is None  # non-finite floats are written as null
    # a process killed mid-line leaves a partial last line: it is skipped
    with open(path, "a") as fh:
        fh.write('{"record": "decision", "planner": "ga')
    log2 = read_log(path)
    assert log2.truncated and len(log2.decisions) == 3
    # a corrupt line in the middle is an error naming the line
    lines = path.read_text().splitlines()
    lines.insert(2, "{not json")
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="line 3"):
        read_log(path)
    with pytest.raises(FileNotFoundError):
        read_log(tmp_path / "missing.jsonl")
    with pytest.raises(ValueError, match="record"):
        DecisionLogWriter(tmp_path / "x.jsonl").write({"a": 1})


def test_parquet_copy(tmp_path) -> None:
    recs = [_dec(i, "consistent") for i in range(3)]
    p = write_parquet(recs, tmp_path / "d.parquet")
    t = pq.read_table(p)
    assert t.num_rows == 3
    assert t.column("decision").to_pylist() == [0, 1, 2]
    assert t.column("state").to_pylist()[1]["time"] == 1.0


def test_summary_rates() -> None:
    decs = [_dec(0, "consistent"), _dec(1, "conservative"), _dec(2, "conservative"),
            _dec(3, "non_defensive"), _dec(4, "unknown")]
    eps = [
        {"planner": "gap", "predictor": "uniform", "merged": True, "time_to_merge": 6.0, "collision": False},
        {"planner": "gap", "predictor": "uniform", "merged": True, "time_to_merge": 8.0, "collision": True},
        {"planner": "gap", "predictor": "uniform", "merged": False, "time_to_merge": None, "collision": False},
    ]
    s = summarise(decs, eps)["gap/uniform"]
    assert s["n_decisions"] == 5 and s["n_labelled"] == 4 and s["unknown"] == 1
    assert s["conservative"] == 0.5 and s["non_defensive"] == 0.25 and s["consistent"] == 0.25
    assert s["merge_success"] == pytest.approx(2 / 3)
    assert s["collision_rate"] == pytest.approx(1 / 3)
    assert s["time_to_merge_mean"] == 7.0
    assert s["mean_C"] == pytest.approx(0.2)
    assert "| gap | uniform | 3 | 5 | 50.0% |" in format_summary(summarise(decs, eps))
    json.dumps(s)


def test_resume_log_keeps_completed_episodes_and_cuts_the_rest(tmp_path):
    run = {"record": "run", "seed": 1, "planners": {"gap": {}}, "predictors": ("cv",)}
    lines = [
        '{"record":"run","seed":1,"planners":{"gap":{}},"predictors":["cv"]}',
        '{"record":"decision","planner":"gap","predictor":"cv","episode":0}',
        '{"record":"episode","planner":"gap","predictor":"cv","episode":0}',
        '{"record":"decision","planner":"gap","predictor":"cv","episode":1}',
    ]
    log = tmp_path / "decisions.jsonl"
    log.write_text("\n".join(lines) + '\n{"record":"decis')  # killed while writing a line
    assert resume_log(log, run) == {(0, "gap", "cv")}
    assert log.read_text() == "\n".join(lines[:3]) + "\n"
    assert resume_log(log, run) == {(0, "gap", "cv")}  # idempotent
    with pytest.raises(ValueError, match=r"other settings \(seed differ\)"):
        resume_log(log, {**run, "seed": 2})
    only_run = tmp_path / "run_only.jsonl"
    only_run.write_text(lines[0] + "\n")
    assert resume_log(only_run, run) == set() and only_run.read_text() == lines[0] + "\n"
    bad = tmp_path / "bad.jsonl"
    bad.write_text(lines[1] + "\n")
    with pytest.raises(ValueError, match="does not start with a run record"):
        resume_log(bad, run)
