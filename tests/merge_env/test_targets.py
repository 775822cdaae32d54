"""Known answers of the merge-target definition on hand-built dense tracks."""

from __future__ import annotations

import numpy as np
import pytest

from merge_env.config import Outcome
from merge_env.targets import TargetRule, merge_roles, ramp_run_start

S, M = 60, 50  # frames, merge row
GORE = 100.0


def _scene(*others):
    """Host at 110 + 2 t (ramp lane 7 until row M, then lane 6), others in lane 6 at their own
    constant speed: ``others`` = ``(x0, v)`` pairs (positions in m at row 0)."""
    t = np.arange(S) * 0.1
    xs = [110.0 + 2.0 * t] + [x0 + v * t for x0, v in others]
    x = np.stack(xs, axis=1)
    v = np.stack([np.full(S, 2.0)] + [np.full(S, v) for _, v in others], axis=1)
    lane = np.full(x.shape, 6)
    lane[:M, 0] = 7
    return x, v, lane, np.full(x.shape[1], 4.0)


def _roles(x, v, lane, length, **kw):
    return merge_roles(x, v, lane, length, 0, M, ramp_lanes=(7,), merge_lane=6, gore=GORE,
                       dt=0.1, **kw)


def test_yield_of_a_follower_that_was_alongside():
    # vehicle 1 starts beside the host (front 1 m ahead of the host's front), slower: ends behind
    x, v, lane, ln = _scene((111.0, 1.0), (130.0, 2.0))
    r = _roles(x, v, lane, ln)
    assert (r.target, r.front, r.outcome, r.reason) == (1, 2, Outcome.YIELD, None)
    assert r.interaction_start == 0 and r.window_start == 0
    # the overlap decides vehicle 1 only if vehicle 2 would be the alternative: it is not
    assert r.slack == pytest.approx(np.min(np.abs(x[M, 1:] - x[M, 0])))


def test_pass_of_a_leader_that_was_alongside():
    # vehicle 1 beside the host, faster: ends ahead; vehicle 2 far behind; vehicle 3 leads
    x, v, lane, ln = _scene((109.0, 3.0), (60.0, 2.0), (150.0, 3.0))
    r = _roles(x, v, lane, ln)
    assert (r.target, r.front, r.outcome) == (1, 3, Outcome.PASS)


def test_free_gap_follower_within_the_gap_or_no_interaction():
    # follower 3 m behind the host's rear at 2 m/s (1.5 s), leader far ahead
    x, v, lane, ln = _scene((103.0, 2.0), (160.0, 2.0))
    r = _roles(x, v, lane, ln)
    assert (r.target, r.outcome, r.reason) == (1, Outcome.YIELD, None)
    # the same follower 20 m back (10 s): no interaction
    x, v, lane, ln = _scene((86.0, 2.0), (160.0, 2.0))
    r = _roles(x, v, lane, ln)
    assert r.reason == "no_interaction" and r.outcome is None
    # with a wider interaction gap it interacts again
    assert _roles(x, v, lane, ln, rule=TargetRule(interaction_gap=12.0)).target == 1


def test_no_target_no_front_and_gore():
    x, v, lane, ln = _scene()
    assert _roles(x, v, lane, ln).reason == "no_target"
    x, v, lane, ln = _scene((111.0, 1.0))  # a yield with nobody ahead of the target
    r = _roles(x, v, lane, ln)
    assert (r.target, r.reason) == (1, "no_front")
    # the same vehicle alongside only before the gore: a free gap, decided by the time gap
    x, v, lane, ln = _scene((111.0, 1.0), (140.0, 2.0))
    r = _roles(x, v, lane, ln)
    assert r.outcome is Outcome.YIELD
    r = merge_roles(x, v, lane, ln, 0, M, ramp_lanes=(7,), merge_lane=6, gore=118.0, dt=0.1)
    assert r.target == 1 and r.interaction_start == 40  # host past 118 m from row 40


def test_ramp_run_start():
    in_ramp = np.array([True, False, True, True, True, False])
    assert ramp_run_start(in_ramp, 5, 10) == 2
    assert ramp_run_start(in_ramp, 5, 2) == 3


def test_rule_validation():
    with pytest.raises(ValueError, match=r"TargetRule\.beside_margin"):
        TargetRule(beside_margin=-1.0)
