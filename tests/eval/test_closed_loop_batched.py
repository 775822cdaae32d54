"""The batched closed loop (merge_env.sim.episodes.EpisodeBatch, eval.closed_loop.run_episodes)
writes exactly the logs and summaries of the one-episode-at-a-time path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import torch

from eval import planners as P
from eval.closed_loop import (
    ORACLE,
    ClosedLoopConfig,
    EpisodeView,
    branch_outcomes,
    run_closed_loop,
    run_episode,
)
from eval.worlds import SimWorld
from merge_env.sim.episodes import EpisodeBatch
from merge_env.sim.simulator import branch
from merge_env.sim.state import FRONT, HOST, TARGET

torch.set_num_threads(1)


def test_branch_partners_from_the_roll_outs_events_equal_the_recomputed_ones() -> None:
    """The closed loop names a branch's collision partner from the overlaps and road events its
    roll-out recorded; recomputed from the branch's kinematics (eval.outcomes.first_collision)
    they are the same, for a safe plan, one off the road, one into the target, one into the
    front vehicle, of two episodes branched at once."""
    cfg = ClosedLoopConfig(preset="i80_congested")
    t_h, dt = cfg.time.horizon_steps, cfg.time.dt
    eng = EpisodeBatch(cfg.preset, cfg.time, max_steps=600, extra_steps=t_h + 1)
    eng.reset({0: 11, 1: 12})
    views = {i: EpisodeView(eng, i, 600) for i in (0, 1)}
    steps = np.arange(1, t_h + 1)[:, None]
    plans = {}
    def along(kin: np.ndarray, slot: int, dy: float = 0.0) -> np.ndarray:  # a vehicle's lane at its speed
        x, y, v = kin[slot, :3]
        return np.hstack([x + v * dt * steps, y + dy * steps])

    for i, w in views.items():
        kin = w.kinematics()
        plans[i] = np.stack([along(kin, HOST), along(kin, HOST, dy=0.4), along(kin, TARGET), along(kin, FRONT)])
    got = eng.branch(plans)
    assert all(got[i].host_overlaps is not None for i in got)
    items = [(views[i], got[i]) for i in (0, 1)]
    recorded = branch_outcomes(items)
    recomputed = branch_outcomes([(w, replace(b, host_overlaps=None, target_overlaps=None, host_road=None))
                                  for w, b in items])
    for rec, ref in zip(recorded, recomputed):
        assert rec[0] == ref[0] == [None, "road", "target", "front"]
        np.testing.assert_array_equal(rec[1], ref[1])




def test_batched_run_writes_the_logs_of_the_one_at_a_time_run(tmp_path, constant) -> None:
    cfg = ClosedLoopConfig(preset="us101_moderate", max_time=20.0)
    planners = [("risk_bounded", P.make("risk_bounded")), ("yield_gate", P.make("yield_gate"))]
    predictors = [("oracle", ORACLE), ("always_yield", constant(0)), ("always_pass", constant(3))]
    outs = {}
    for b in (1, 5):  # 5 live episodes of 18 tasks: slots are refilled many times (autoreset)
        outs[b] = tmp_path / f"b{b}"
        run_closed_loop(planners, predictors, 3, outs[b], config=cfg, seed=1, progress=False, batch=b)
    for name in ("decisions.jsonl", "summary.json", "paired.json", "summary.md"):
        assert (outs[1] / name).read_bytes() == (outs[5] / name).read_bytes(), name
    eps = pd.read_parquet(outs[5] / "episodes.parquet")
    assert len(eps) == 18 and eps["n_decisions"].sum() > 18  # real episodes, several decisions each
    assert set(eps["end_reason"]) & {"merged", "collision"}


def test_engine_steps_each_episode_as_a_world_alone(reference_world) -> None:
    """Each episode of the engine is stepped, handed over and branched exactly as the
    reference world (sim_step and branch on one episode, tests/eval/reference_world.py) and
    :class:`eval.worlds.SimWorld` do alone."""
    cfg = ClosedLoopConfig(preset="i80_congested")
    t_h = cfg.time.horizon_steps
    seeds = {0: 11, 1: 12, 2: 13}
    worlds = {i: reference_world(s, cfg) for i, s in seeds.items()}
    alone = {i: SimWorld(s, cfg) for i, s in seeds.items()}
    eng = EpisodeBatch(cfg.preset, cfg.time, max_steps=worlds[0].max_steps, extra_steps=t_h + 1)
    eng.reset({0: 11, 1: 12})
    rng = np.random.default_rng(0)
    for k in range(40):
        if k == 7:
            eng.reset({2: 13})  # joins late: its own step counter and innovations
        live = [i for i in eng.ids]
        if k == 15:  # a branch of two episodes at once equals each one's own branch
            plans = {i: worlds[i].kinematics()[0, :2] + np.cumsum(
                np.tile([[1.0, 0.0]], (3, t_h, 1)) * rng.uniform(0.5, 1.5, (3, 1, 1)), axis=1)
                for i in (0, 2)}
            got = eng.branch(plans)
            for i, p in plans.items():
                ref = worlds[i].branch(p)
                np.testing.assert_array_equal(got[i].states, ref.states)
                np.testing.assert_array_equal(got[i].min_ttc, ref.min_ttc)
                np.testing.assert_array_equal(alone[i].branch(p).states, ref.states)
        cmds = {}
        for i in live:
            w = worlds[i]
            # episode 1 is handed over to its host model at step 20 (the other two stay plan-driven)
            cmds[i] = None if (i == 1 and k >= 20) else w.kinematics()[0, :2] + [w.kinematics()[0, 2] * 0.1, 0.0]
        for i in live:
            worlds[i].step(cmds[i])
            alone[i].step(cmds[i])
        eng.step(cmds)
        seen = eng.observations()  # every episode's views at once: the same values
        assert sorted(seen) == sorted(live)
        for i in live:
            np.testing.assert_array_equal(eng.kinematics(i), worlds[i].kinematics())
            assert eng.terminal(i) == worlds[i].terminal()
            assert eng.handed_over(i) == worlds[i].handed_over
            kin, present, merge_step, terminal = seen[i]
            np.testing.assert_array_equal(kin, worlds[i].kinematics())
            np.testing.assert_array_equal(present, worlds[i].present())
            assert merge_step == worlds[i].merge_step() and terminal == worlds[i].terminal()
            np.testing.assert_array_equal(alone[i].kinematics(), worlds[i].kinematics())
            assert alone[i].k == worlds[i].k and alone[i].handed_over == worlds[i].handed_over
            assert alone[i].terminal() == worlds[i].terminal()
            np.testing.assert_array_equal(alone[i].merge_lane_others(), worlds[i].merge_lane_others())
    assert eng.step_of(2) == 33 and eng.handed_over(1)
    eng.remove([0, 1])
    assert eng.ids == [2] and len(eng) == 1
    # the reference branch of the simulator, for a world alone
    w = worlds[2]
    p = w.kinematics()[0, :2] + np.cumsum(np.tile([[1.0, 0.0]], (2, t_h, 1)), axis=1)
    ref = branch(w.sim, w.params, p, eps=w.eps[w.k: w.k + t_h])
    np.testing.assert_array_equal(eng.branch({2: p})[2].target, ref.target)


class CountingPlanner(P.Planner):
    """A stateful planner that cannot be copied (as a torch policy with non-leaf tensors):
    merges ahead on its third call of an episode (the runner asks twice per decision, on the
    prediction and on the truth: the second decision's choice), else waits."""

    name = "counting"
    uses_predictions = False

    def __init__(self) -> None:
        self.n = 0

    def reset(self) -> None:
        self.n = 0

    def choose(self, obs, answer):
        self.n += 1
        return answer.index_of("merge_ahead" if self.n == 3 else "wait")

    def __deepcopy__(self, memo):
        raise TypeError("CountingPlanner cannot be copied")


def test_a_planner_that_cannot_be_copied_drives_one_episode_at_a_time(tmp_path) -> None:
    cfg = ClosedLoopConfig(max_time=15.0)
    counting = CountingPlanner()
    planners = [("counting", counting), ("gap", P.make("gap"))]
    for b in (1, 4):
        run_closed_loop(planners, [("oracle", ORACLE)], 4, tmp_path / f"b{b}", config=cfg, progress=False, batch=b)
    assert (tmp_path / "b1/decisions.jsonl").read_bytes() == (tmp_path / "b4/decisions.jsonl").read_bytes()
    dec = pd.read_parquet(tmp_path / "b4/decisions.parquet")
    mine = dec[dec["planner"] == "counting"]
    assert (mine.groupby("episode")["decision"].min() == 0).all()
    # the count restarts every episode (one instance, never shared by two live episodes): the
    # first decision of each episode waits, the second merges ahead
    assert (mine[mine["decision"] == 0]["chosen_name"] == "wait").all()
    second = mine[mine["decision"] == 1]
    assert len(second) >= 2 and (second["chosen_name"] == "merge_ahead").all()


CALLS: list[str] = []


class _CountedRiskBounded(P.RiskBoundedPlanner):
    """risk_bounded with its choose calls counted (stateless, as the built-in)."""

    def choose(self, obs, answer):
        CALLS.append(type(self).__name__)
        return super().choose(obs, answer)


class _StatefulRiskBounded(_CountedRiskBounded):
    stateless = False


def test_a_stateless_planner_is_asked_once_per_oracle_decision_with_the_same_records() -> None:
    """With the oracle the truth's answer is the prediction's: a stateless planner is asked
    once per decision and its choice is the truth's; one that may keep memory is asked twice;
    the records are the same."""
    cfg = ClosedLoopConfig(max_time=20.0)
    assert all(P.make(n).stateless for n in ("gap", "risk", "risk_bounded", "trusting", "yield_gate"))
    assert not P.Planner.stateless and not CountingPlanner.stateless
    got = {}
    for cls in (_CountedRiskBounded, _StatefulRiskBounded):
        CALLS.clear()
        got[cls] = run_episode(cls(), ORACLE, seed=5, config=cfg, planner_name="rb")  # 15 decisions
        n = got[cls].n_decisions
        assert n >= 3 and len(CALLS) == (n if cls is _CountedRiskBounded else 2 * n)
    assert got[_CountedRiskBounded].decisions == got[_StatefulRiskBounded].decisions
