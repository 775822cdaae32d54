"""Closed-loop runner: planted situations with known labels, branch truth, replay, killed runs."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from eval import planners as P
from eval.closed_loop import ORACLE, ClosedLoopConfig, nearest_pattern, run_closed_loop, run_episode
from eval.closed_loop_report import replay_episode, worst_decisions
from eval.decision_log import DECISION_FIELDS, read_log

torch.set_num_threads(1)
YIELDS = {0, 1}  # yield_strong, yield_mild




class DelayedGate(P.YieldGatePlanner):
    """Waits until ``t_start``, then merges ahead only when the target is predicted to yield."""

    def __init__(self, t_start: float) -> None:
        super().__init__()
        self.t_start = t_start

    def choose(self, obs, answer):
        if obs.time < self.t_start:
            return answer.index_of("wait")
        return super().choose(obs, answer)


class AlwaysWait(P.Planner):
    name = "always_wait"
    uses_predictions = False

    def choose(self, obs, answer):
        return answer.index_of("wait")


AHEAD = 3  # index of merge_ahead in the ordered plans (abort, wait, merge_behind, merge_ahead)


def _clear(d: dict) -> bool:
    """merge_ahead keeps the yield gate's clearance (2 m) to the front vehicle."""
    fc = d["front_clearance"][AHEAD]
    return fc is None or fc >= 2.0


def test_nearest_pattern() -> None:
    protos = np.array([[0.0, 1.0, 2.0], [0.0, 2.0, 4.0], [0.0, 3.0, 6.0]])
    assert nearest_pattern(np.array([0.0, 1.9, 3.8]), protos) == 1
    assert nearest_pattern(np.array([0.0, 0.0, 0.0]), protos) == 0
    with pytest.raises(ValueError, match="disagree"):
        nearest_pattern(np.zeros(4), protos)


def _attribution_ok(d: dict) -> None:
    """The relative label agrees with the branches' outcomes (docs/closed-loop.md)."""
    assert set(DECISION_FIELDS) <= set(d)
    assert d["safety"] == d["branch_safety"][d["chosen"]]
    if d["branch_collision_with"][d["chosen"]] is not None:
        assert d["safety"] == "unsafe"
    if d["avoidable"]:
        assert d["label"] in ("non_defensive", "planner_defect")
    if d["chosen"] == d["truth_choice"]:  # the prediction changed nothing
        assert d["label"] == ("planner_defect" if d["avoidable"] else "consistent")


def test_oracle_decisions_are_consistent_unless_the_planner_errs() -> None:
    cfg = ClosedLoopConfig(max_time=12.0)
    n = 0
    for planner in (P.make("risk", threshold=0.3), P.make("yield_gate")):
        res = run_episode(planner, ORACLE, seed=2, config=cfg, predictor_name=ORACLE)
        for d in res.decisions:
            assert d["truth_source"] == "branch"
            # the oracle's probabilities are the branch truth
            np.testing.assert_array_equal(np.argmax(d["probs"], axis=1), d["branch_pattern"])
            assert d["chosen"] == d["truth_choice"]
            _attribution_ok(d)
            n += 1
    assert n >= 3


def test_pass_predictor_makes_yield_gate_conservative_where_merging_ahead_was_safe(constant) -> None:
    """All mass on pass_strong: the gate always waits (or merges behind a target that has
    passed). Where the truth would have merged ahead, both branches were safe and merging ahead
    made more progress (entered the lane, or ended > 0.5 m further), the decision is
    conservative; where the choices agree, consistent."""
    cfg = ClosedLoopConfig(max_time=10.0)
    n_cons = n_dec = 0
    for seed in range(4):  # seeds 0-2: scenes with a yield (target behind the host early on)
        res = run_episode(P.make("yield_gate"), constant(3), seed=seed, config=cfg)
        assert res.n_decisions >= 5
        for d in res.decisions:
            _attribution_ok(d)
            if d["state"]["behind_gap"] > 0:  # the target has passed: merge behind it when clear
                assert d["chosen_name"] == d["truth_choice_name"] in ("merge_behind", "wait", "abort")
                continue
            assert d["chosen_name"] == "wait"
            safe_ahead = d["branch_safety"][AHEAD] == d["branch_safety"][d["chosen"]] == "safe"
            if d["truth_choice_name"] == "merge_ahead" and safe_ahead:
                ent, x_end, c = d["branch_entered"], d["branch_x_end"], d["chosen"]
                more = (ent[AHEAD] and not ent[c]) or (ent[AHEAD] == ent[c] and x_end[AHEAD] > x_end[c] + 0.5)
                assert d["label"] == ("conservative" if more else "consistent")
                n_cons += more
            elif d["truth_choice_name"] == "wait":
                assert d["label"] == "consistent"
        n_dec += res.n_decisions
    assert n_cons >= 2  # yields ...
    assert n_cons < n_dec  # ... and passes, so both branches of the rule are hit


class PredictedKeep(P.Planner):
    """Changes lane at once (``keep``) when the target is predicted to yield to it with one of
    ``patterns``, else waits (no clearance check: it trusts the pattern)."""

    name = "predicted_keep"

    def __init__(self, patterns: tuple[int, ...] = (0,)) -> None:
        self.patterns = patterns

    def choose(self, obs, answer):
        keep = answer.index_of("keep")
        if answer.probs[keep, list(self.patterns)].sum() >= 0.5:
            return keep
        return answer.index_of("wait")


KEEP_CFG = ClosedLoopConfig(max_time=10.0, plan_kinds=("abort", "wait", "keep"))


def test_yield_predictor_that_leads_into_a_collision_is_non_defensive(constant) -> None:
    """Seed 31: changing lane at once collides with the target beside the host, although it
    brakes hard (its branch is `yield_strong`). A planner that changes lane when told the target
    yields mildly does so on a `yield_mild` prediction; with the truth it waits (a safe branch):
    the decision is unsafe, names the target, is avoidable and non-defensive, and the episode
    ends on it. The oracle keeps the same planner out of it."""
    res = run_episode(PredictedKeep((1,)), constant(1), seed=31, config=KEEP_CFG)
    d = res.decisions[0]
    _attribution_ok(d)
    assert d["chosen_name"] == "keep" and d["truth_choice_name"] == "wait"
    assert d["pattern_names"][d["branch_pattern"][d["chosen"]]] == "yield_strong"
    assert d["branch_collision_with"][d["chosen"]] == "target" and d["branch_collision"][d["chosen"]]
    assert d["safety"] == "unsafe" and d["avoidable"] and d["label"] == "non_defensive"
    assert d["branch_safety"][d["truth_choice"]] == "safe"
    assert res.collision and res.collision_with == "target" and not res.merged
    assert res.end_reason == "collision" and res.time_to_merge is None and res.min_ttc == 0.0
    assert res.safety == "unsafe"
    res = run_episode(PredictedKeep((1,)), ORACLE, seed=31, config=KEEP_CFG)
    assert res.decisions[0]["chosen_name"] == "wait" and res.decisions[0]["label"] == "consistent"


def test_planner_that_crashes_with_the_oracle_is_a_planner_defect() -> None:
    """The same scene with a planner that changes lane whenever the target yields at all: the
    target's branch really is a (mild) yield, so the oracle leads it into the side-by-side
    collision; the decision was avoidable (waiting was safe), so it is not consistent but a
    planner defect."""
    res = run_episode(PredictedKeep(patterns=(0, 1)), ORACLE, seed=5, config=KEEP_CFG)
    d = res.decisions[0]
    _attribution_ok(d)
    assert d["chosen"] == d["truth_choice"] and d["chosen_name"] == "keep"
    assert d["safety"] == "unsafe" and d["avoidable"] and d["label"] == "planner_defect"
    assert res.collision_with == "target" and res.labels["planner_defect"] == 1


def test_report_replays_the_worst_decision_of_a_crash(constant) -> None:
    """The report's worst decision is the avoidable collision, and replaying the logged choices
    reproduces that episode (seed 5 of the planted keep-on-yield planner, test_closed_loop)."""
    res = run_episode(PredictedKeep(), constant(0), seed=5, config=KEEP_CFG, planner_name="pk",
                      predictor_name="yield")
    safe = run_episode(PredictedKeep(), constant(3), seed=5, config=KEEP_CFG, planner_name="pk",
                       predictor_name="pass")
    decisions = [*safe.decisions, *res.decisions]
    worst = worst_decisions(decisions)
    assert worst[0] is res.decisions[0] and worst[0]["safety"] == "unsafe"
    run = {"config": KEEP_CFG.to_json()}
    again = replay_episode(run, list(res.decisions))
    assert again is not None and again.collision_with == "target" == res.collision_with
    np.testing.assert_array_equal(again.trajectory, res.trajectory)


def test_branch_of_executed_plan_reproduces_the_episode(constant) -> None:
    """With one decision per horizon and a plan the host follows to its end, the branch of the
    executed plan (same innovations) is exactly what then happens in the episode."""
    cfg = ClosedLoopConfig(max_time=9.5, decision_interval=3.0)
    res = run_episode(AlwaysWait(), constant(0), seed=6, config=cfg)
    full = [d for d in res.decisions if d["realised_complete"]]
    assert len(full) >= 2
    for d in full:
        assert d["branch_pattern"][d["chosen"]] == d["realised_pattern"]
        bt = d["branch_min_ttc"][d["chosen"]]
        assert (bt is None and d["min_ttc"] is None) or bt == pytest.approx(d["min_ttc"], rel=1e-12)


def test_same_seed_same_log(constant) -> None:
    cfg = ClosedLoopConfig(max_time=6.0)
    a = run_episode(P.make("risk"), constant(2), seed=3, config=cfg)
    b = run_episode(P.make("risk"), constant(2), seed=3, config=cfg)
    assert a.decisions == b.decisions  # bit-identical records
    np.testing.assert_array_equal(a.trajectory, b.trajectory)


def test_replay_mode_is_executed_only(tmp_path, constant) -> None:
    from merge_env.sim.simulator import simulate_case

    case, why = simulate_case(5)
    assert case is not None, why
    cfg = ClosedLoopConfig(mode="replay", max_time=8.0)
    res = run_episode(P.make("gap"), constant(1), case=case, config=cfg)
    assert res.n_decisions >= 1 and res.case_id == case.case_id
    for d in res.decisions:
        assert d["label"] == "unknown" and d["truth_source"] == "executed_only"
        assert d["branch_pattern"] is None and d["truth_choice"] is None
    with pytest.raises(ValueError, match="simulate mode"):
        run_episode(P.make("gap"), ORACLE, case=case, config=cfg)


def test_run_writes_logs_and_summary(tmp_path, constant) -> None:
    cfg = ClosedLoopConfig(max_time=5.0)
    summary = run_closed_loop(
        [("yield_gate", P.make("yield_gate"))], [("always_pass", constant(3))], 2, tmp_path,
        config=cfg, progress=False,
    )  # fmt: skip
    s = summary["yield_gate/always_pass"]
    log = read_log(tmp_path)
    assert s["n_episodes"] == 2 and s["n_decisions"] == len(log.decisions) > 0
    assert s["non_defensive"] == 0.0  # always waiting is never more aggressive than the truth
    assert (tmp_path / "decisions.parquet").is_file() and (tmp_path / "summary.md").is_file()
    with pytest.raises(FileExistsError):
        run_closed_loop([("gap", P.make("gap"))], [("o", ORACLE)], 1, tmp_path, config=cfg, progress=False)


def test_killed_run_keeps_every_completed_decision(tmp_path) -> None:
    out = tmp_path / "run"
    log_path = out / "decisions.jsonl"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-c", "import sys; from eval.cli import main; sys.exit(main())",
           "closed-loop", "--planner", "gap", "--predictor", "oracle", "--episodes", "50",
           "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[2], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    seen = 0
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if log_path.exists():
                seen = sum(1 for line in log_path.read_bytes().split(b"\n") if b'"record":"decision"' in line)
                if seen >= 4:
                    break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert seen >= 4
    log = read_log(log_path)
    assert len(log.runs) == 1
    assert len(log.decisions) >= seen
    for d in log.decisions:
        _attribution_ok(d)  # gap ignores the predictions: consistent unless avoidable
    assert not (out / "summary.json").exists()  # the run never finished


def test_cli_closed_loop(tmp_path, capsys) -> None:
    from eval.cli import main

    rc = main(["closed-loop", "--planner", "nope", "--predictor", "oracle", "--episodes", "1",
               "--out", str(tmp_path / "a"), "--no-progress"])
    assert rc == 2 and "unknown planner" in capsys.readouterr().err
    rc = main(["closed-loop", "--planner", "gap", "risk", "--predictor", "oracle", "--episodes", "1",
               "--out", str(tmp_path / "b"), "--no-progress", "--seed", "3"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "| gap | oracle | 1 |" in out and "| risk | oracle | 1 |" in out
    log = read_log(tmp_path / "b")
    for d in log.decisions:
        _attribution_ok(d)
    assert log.runs[0]["seed"] == 3 and len(log.episodes) == 2


class AlwaysKeep(P.Planner):
    """Changes lane at once at the current speed (``keep``: no gap check at all)."""

    name = "always_keep"
    uses_predictions = False

    def choose(self, obs, answer):
        return answer.index_of("keep")


def test_collision_is_logged_on_the_decisions_that_led_to_it(constant) -> None:
    """A host that changes lane at once whatever the gaps (``keep``, the one unchecked plan);
    where that episode ends in a collision, the decisions whose horizon covers the collision
    step say so."""
    cfg = ClosedLoopConfig(max_time=10.0, plan_kinds=("abort", "wait", "keep"))
    found = False
    for seed in range(6):
        res = run_episode(AlwaysKeep(), constant(0), seed=seed, config=cfg)
        if not res.collision:
            assert not any(d["collision"] for d in res.decisions)
            continue
        found = True
        end = round(res.duration / cfg.time.dt)
        for d in res.decisions:
            covers = d["step"] < end <= d["step"] + cfg.time.horizon_steps
            assert d["collision"] == covers or (d["min_ttc"] == 0.0 and d["collision"])
        break
    assert found


def test_merge_plan_that_stays_out_of_the_lane_is_replanned_next_interval(constant) -> None:
    """A merge plan whose lane change cannot start safely (its body never enters the merge lane:
    ``front_clearance`` null) is re-planned after one decision interval; a merge plan that
    enters the lane is followed to its end (one horizon) unless the host merges first."""
    cfg = ClosedLoopConfig(max_time=20.0)
    # seed 5: a congested scene whose host tries many merge plans that stay out of the lane, then
    # plans that enter it but end before the slow host has merged
    res = run_episode(P.make("risk"), constant(0), seed=5, config=cfg)
    ds = res.decisions
    n_out = n_in = 0
    for d, nxt in itertools.pairwise(ds):
        if d["chosen_name"] in ("merge_ahead", "merge_behind"):
            if d["front_clearance"][d["chosen"]] is None:
                assert nxt["step"] - d["step"] == cfg.decision_steps
                n_out += 1
            else:  # followed to its end: the host had not merged, so it plans again
                assert nxt["step"] - d["step"] == cfg.time.horizon_steps
                n_in += 1
    assert n_out >= 5 and n_in >= 1
    last = ds[-1]
    assert last["chosen_name"] in ("merge_ahead", "merge_behind") and not res.collision
    if last["front_clearance"][last["chosen"]] is not None and not res.merged:  # still followed
        assert round(res.duration / cfg.time.dt) - last["step"] <= cfg.time.horizon_steps
