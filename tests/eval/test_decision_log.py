"""Decision labels, per-decision C/D, the JSON Lines log (truncation), Parquet copies, summary."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

import eval.decision_log as dl
from eval.bootstrap import wilson_interval
from eval.decision_log import (
    DecisionLabel,
    DecisionLogWriter,
    format_summary,
    label_decision,
    paired_outcomes,
    per_sample_cd,
    read_log,
    resume_log,
    summarise,
    write_parquet,
)

S, N, U = "safe", "near_miss", "unsafe"
# four plans, least to most progressive: abort, wait, merge_behind, merge_ahead
ENTERED = [False, False, True, True]
X_END = [80.0, 95.0, 100.0, 110.0]


def test_labels_are_defined_on_outcomes() -> None:
    def lab(chosen, truth, safety, entered=ENTERED, x_end=X_END):
        return label_decision(chosen, truth, safety, entered, x_end)

    # both safe; the prediction's choice (wait) does not enter the lane the truth's choice did
    assert lab(1, 3, [S, S, S, S]) is DecisionLabel.CONSERVATIVE
    # both safe, the same lane outcome, 15 m less progress (> 0.5 m tolerance)
    assert lab(0, 1, [S, S, S, S]) is DecisionLabel.CONSERVATIVE
    assert lab(0, 1, [S, S, S, S], x_end=[94.8, 95.0, 100.0, 110.0]) is DecisionLabel.CONSISTENT
    # more progressive than the truth's choice and still safe: nothing to attribute
    assert lab(3, 2, [S, S, S, S]) is DecisionLabel.CONSISTENT
    # a less progressive plan is not safer by its index: abort collided where merge_ahead was safe
    assert lab(0, 3, [U, S, S, S]) is DecisionLabel.NON_DEFENSIVE
    assert lab(3, 1, [S, S, S, U]) is DecisionLabel.NON_DEFENSIVE
    assert lab(3, 1, [S, S, S, N]) is DecisionLabel.NON_DEFENSIVE  # a near miss is worse than safe
    # avoidable, but the planner would have chosen it with the truth too: the planner's defect
    assert lab(3, 3, [S, S, S, U]) is DecisionLabel.PLANNER_DEFECT
    assert lab(2, 3, [S, N, N, U]) is DecisionLabel.PLANNER_DEFECT
    # no candidate was safe and the prediction's choice was no worse than the truth's
    assert lab(2, 3, [U, U, N, U]) is DecisionLabel.CONSISTENT
    assert lab(3, 3, [U, U, U, U]) is DecisionLabel.CONSISTENT
    assert lab(2, 2, [S, S, S, S]) is DecisionLabel.CONSISTENT
    assert label_decision(2, None) is DecisionLabel.UNKNOWN
    with pytest.raises(ValueError, match="needs the branches"):
        label_decision(2, 3)


def test_an_avoidable_decision_is_never_consistent_or_conservative() -> None:
    rng = np.random.default_rng(0)
    for _ in range(2000):
        safety = list(rng.choice([S, N, U], size=4))
        chosen, truth = (int(i) for i in rng.integers(0, 4, 2))
        label = label_decision(chosen, truth, safety, rng.random(4) < 0.5, rng.uniform(0, 100, 4))
        avoidable = safety[chosen] != S and S in safety
        if avoidable:
            assert label in (DecisionLabel.NON_DEFENSIVE, DecisionLabel.PLANNER_DEFECT)
        if label is DecisionLabel.CONSERVATIVE:
            assert safety[chosen] == safety[truth] == S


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


def test_writer_keeps_the_records_as_read_back(tmp_path) -> None:
    """``keep=True``: the records the writer kept are what ``read_log`` reads (numpy values,
    tuples, non-finite floats, the episode digest), and only those it wrote itself."""
    path = tmp_path / "decisions.jsonl"
    with DecisionLogWriter(path) as w:
        w.write({"record": "run", "seed": 0})
    with DecisionLogWriter(path, keep=True) as w:
        for i, lab in enumerate(["consistent", "conservative"]):
            w.write({**_dec(i, lab), "x": np.float32(0.1), "v": np.array([1.0, np.inf]), "t": (1, 2),
                     "n": np.int64(3), "b": np.bool_(True), "z": -0.0})
        w.write({"record": "episode", "planner": "gap", "predictor": "uniform", "min_ttc": float("nan")})
        w.write({"record": "other"})
    kept, back = w.contents, read_log(path)
    assert kept is not None and kept.runs == [] and len(back.runs) == 1
    assert kept.decisions == back.decisions and kept.episodes == back.episodes
    assert kept.decisions[0]["v"] == [1.0, None] and kept.decisions[0]["t"] == [1, 2]
    assert kept.episodes[0]["min_ttc"] is None and len(kept.episodes[0]["log_sha256"]) == 64
    assert DecisionLogWriter(tmp_path / "y.jsonl").contents is None
    # their Parquet copy, written without cleaning them again, is the same file
    write_parquet(kept.decisions, tmp_path / "kept.parquet", plain=True)
    write_parquet(back.decisions, tmp_path / "back.parquet")
    assert (tmp_path / "kept.parquet").read_bytes() == (tmp_path / "back.parquet").read_bytes()
    assert pq.read_table(tmp_path / "kept.parquet").column("v").to_pylist() == [[1.0, None]] * 2


def test_writer_at_episodes_syncs_only_at_episode_ends(tmp_path, monkeypatch) -> None:
    """``at_episodes``: a due ``fsync`` waits for an episode record (and ``SYNC_EVERY_S``);
    every line is still flushed as written, and closing syncs."""
    synced: list[int] = []
    monkeypatch.setattr(dl.os, "fsync", lambda fd: synced.append(fd))
    monkeypatch.setattr(dl, "SYNC_EVERY_S", 0.0)
    path = tmp_path / "decisions.jsonl"
    with DecisionLogWriter(path, fsync_every=1, at_episodes=True) as w:
        for ep in range(2):
            for i in range(3):
                w.write(_dec(i, "consistent"))
            assert len(synced) == ep  # the decisions are not synced ...
            assert len(path.read_text().splitlines()) == 4 * ep + 3  # ... but flushed
            w.write({"record": "episode", "planner": "gap", "predictor": "uniform"})
            assert len(synced) == ep + 1  # the episode's end is
        monkeypatch.setattr(dl, "SYNC_EVERY_S", 1e9)
        w.write({"record": "episode", "planner": "gap", "predictor": "uniform"})
        assert len(synced) == 2  # within SYNC_EVERY_S of the last sync: not yet
    assert len(synced) == 3  # closed
    synced.clear()
    with DecisionLogWriter(tmp_path / "b.jsonl", fsync_every=2) as w:  # default: every 2 lines
        for i in range(4):
            w.write(_dec(i, "consistent"))
        assert len(synced) == 2


def test_parquet_copy(tmp_path) -> None:
    recs = [_dec(i, "consistent") for i in range(3)]
    p = write_parquet(recs, tmp_path / "d.parquet")
    t = pq.read_table(p)
    assert t.num_rows == 3
    assert t.column("decision").to_pylist() == [0, 1, 2]
    assert t.column("state").to_pylist()[1]["time"] == 1.0


def _ep(i: int, merged: bool, ttm: float | None, partner: str | None = None, safety: str = "safe",
        predictor: str = "uniform") -> dict:
    return {"planner": "gap", "predictor": predictor, "episode": i, "merged": merged, "time_to_merge": ttm,
            "collision": partner is not None, "collision_with": partner, "safety": safety}


def test_summary_rates_with_intervals() -> None:
    decs = [_dec(0, "consistent"), _dec(1, "conservative"), _dec(2, "conservative"),
            _dec(3, "non_defensive"), _dec(4, "unknown")]
    for d in decs[:4]:
        d.update(episode=0, safety="safe", avoidable=False)
    decs[4]["episode"] = 0  # replay-like: no branch outcome, not judged
    decs[3].update(safety="unsafe", avoidable=True)
    eps = [_ep(0, True, 6.0), _ep(1, True, 8.0, safety="near_miss"), _ep(2, False, None, "traffic:4", "unsafe")]
    s = summarise(decs, eps)["gap/uniform"]
    assert s["n_decisions"] == 5 and s["n_labelled"] == 4 and s["unknown"] == 1
    assert s["conservative"] == 0.5 and s["non_defensive"] == 0.25 and s["consistent"] == 0.25
    assert s["planner_defect"] == 0.0
    assert s["merge_rate"] == pytest.approx(2 / 3) and s["collision_rate"] == pytest.approx(1 / 3)
    assert s["near_miss_rate"] == pytest.approx(1 / 3)
    assert s["collisions_by_partner"] == {"traffic:4": 1}
    # Wilson 95 % interval of 2 of 3: (0.208, 0.939)
    assert s["merge_rate_ci"] == pytest.approx([0.2077, 0.9385], abs=1e-4)
    assert s["unsafe_rate"] == 0.25 and s["avoidable_rate"] == 0.25  # 1 of the 4 judged decisions
    assert s["time_to_merge_mean"] == 7.0 and s["time_to_merge_median"] == 7.0
    lo, hi = s["time_to_merge_mean_ci"]
    assert 6.0 <= lo <= 7.0 <= hi <= 8.0
    assert s["mean_C"] == pytest.approx(0.2)
    text = format_summary(summarise(decs, eps))
    assert "| gap | uniform | 3 | 5 | 66.7% [20.8, 93.9] | 33.3% [6.1, 79.2] | traffic:4 1 |" in text
    json.dumps(s)


def test_wilson_interval_known_values() -> None:
    assert wilson_interval(0, 1000) == pytest.approx((0.0, 0.003827), abs=1e-6)
    assert wilson_interval(50, 100) == pytest.approx((0.4038, 0.5962), abs=1e-4)
    assert wilson_interval(0, 0) is None


def test_paired_outcomes_on_shared_episodes() -> None:
    # oracle merges every episode in 5 s; uniform in 7 s, and collides in episode 3; episode 4
    # ran only under uniform and is left out of the pairing
    eps = [_ep(i, True, 5.0, predictor="oracle") for i in range(4)]
    eps += [_ep(i, i != 3, 7.0 if i != 3 else None, "target" if i == 3 else None) for i in range(5)]
    out = paired_outcomes(eps, n_boot=200)
    row = out["gap: oracle - uniform"]
    assert row["merge_rate"]["diff"] == pytest.approx(0.25) and row["merge_rate"]["n"] == 4
    assert row["collision_rate"]["diff"] == pytest.approx(-0.25)
    assert row["time_to_merge_mean"]["diff"] == pytest.approx(-2.0)
    assert row["time_to_merge_mean"]["ci"] == pytest.approx([-2.0, -2.0])  # every replicate
    assert row["time_to_merge_mean"]["p_a_lower"] == 1.0
    assert "| gap: oracle - uniform | 4 |" in format_summary(summarise([], eps), out)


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
