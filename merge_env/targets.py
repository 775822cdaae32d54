"""Which vehicle is the target of a merge: one definition for recorded and simulated merges.

Used by the extractor (:mod:`merge_env.data.extract`, recorded tracks) and by the simulator's
case builder (:mod:`merge_env.sim.simulator`), so that a simulated case written as an NGSIM file
and extracted again keeps its roles and outcome. ``docs/extraction.md`` explains the choice.

All positions are front-centre longitudinal positions ``x`` [m]; a body spans
``[x - length, x]``. Frames are rows of dense ``(S, N)`` arrays (``S`` frames, ``N`` vehicles;
``NaN`` / lane 0 where a vehicle is not recorded). At the merge frame ``m`` (the host's first
frame in the merge lane):

* **F** (new follower): the merge-lane vehicle with the largest ``x < x_host``;
  **L** (new leader): the merge-lane vehicle with the smallest ``x >= x_host``.
* **Interaction window**: the frames of the host's unbroken run in the ramp lanes that ends at
  ``m - 1`` (at most ``lookback`` seconds), restricted to frames with the host past the gore.
* F **yielded** if, at a window frame where F is in the merge lane, its front was more than
  ``beside_margin`` ahead of the host's rear (beside or ahead of the host), and it ended behind.
  L **passed** if, at such a frame, its rear was more than ``beside_margin`` behind the host's
  front (beside or behind), and it ended ahead.
* **Target**: F if it yielded (the host merged in front of a vehicle that had been alongside:
  that vehicle's reaction decided the merge, even if the host let others by before); else L if
  it passed (the last vehicle the host let by: vehicles further ahead passed earlier); else, in
  a **free gap** (neither was alongside), F as a yield if F came within ``interaction_gap`` of
  the host during the window (the lag vehicle that let the host in), else no target
  (``no_interaction``).
* **Outcome**: ``yield`` for F, ``pass`` for L.
* **Front**: the target's leader in the merge lane at ``m``, the host excluded.
* **Interaction start**: the first window frame at which the time gap between the two bodies
  (bumper clearance, 0 while they overlap, over ``max(v_target, 1 m/s)``) is below
  ``interaction_gap``; for a target chosen by the rules above such a frame always exists.

Skip reasons: ``no_target`` (no merge-lane vehicle at ``m``), ``no_interaction`` (a free gap
with no follower within the interaction gap), ``no_front`` (the target has no leader at ``m``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import Outcome

__all__ = ["MergeRoles", "TargetRule", "merge_roles", "ramp_run_start"]


@dataclass(frozen=True)
class TargetRule:
    """Thresholds of the target definition (see the module docstring).

    Attributes:
        beside_margin: longitudinal body overlap beyond which two vehicles count as side by
            side [m] (a vehicle tailgating the host's rear by less is not alongside).
        interaction_gap: time gap below which host and target interact [s].
        lookback: longest interaction window before the merge frame [s].
    """

    beside_margin: float = 1.0
    interaction_gap: float = 3.0
    lookback: float = 20.0

    def __post_init__(self) -> None:
        for f in ("beside_margin", "interaction_gap", "lookback"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"TargetRule.{f}: must be a non-negative number, got {v!r}")


@dataclass(frozen=True)
class MergeRoles:
    """The roles :func:`merge_roles` found (column indices and row indices of its arrays).

    Attributes:
        target: target column, or -1. front: front column, or -1.
        outcome: :class:`Outcome` (``None`` when skipped).
        window_start: first row of the host's ramp run within the lookback.
        interaction_start: row of the interaction start, or -1.
        reason: skip reason, or ``None`` for a usable case.
        slack: how far the quantities that decided the target lay from the thresholds whose
            other side would give another target [m] (the smallest of them; a time gap counts
            as its distance at the target's speed). Positions that move by less cannot
            change the target.
    """

    target: int
    front: int
    outcome: Outcome | None
    window_start: int
    interaction_start: int
    reason: str | None
    slack: float = np.inf


def ramp_run_start(in_ramp: NDArray[np.bool_], merge_row: int, lookback: int) -> int:
    """First row of the unbroken ``in_ramp`` run that ends at ``merge_row - 1``, but not more
    than ``lookback`` rows before ``merge_row`` (rows before 0 do not exist)."""
    lo = max(0, merge_row - lookback)
    off = np.flatnonzero(~in_ramp[lo:merge_row])
    return lo + (int(off[-1]) + 1 if off.size else 0)


def merge_roles(
    x: NDArray[np.float64],
    v: NDArray[np.float64],
    lane: NDArray[Any],
    length: NDArray[np.float64],
    host: int,
    merge_row: int,
    *,
    ramp_lanes: tuple[int, ...],
    merge_lane: int,
    gore: float,
    dt: float,
    rule: TargetRule = TargetRule(),
) -> MergeRoles:
    """Target, front, outcome and interaction start of the host's merge at ``merge_row``.

    Args:
        x: ``(S, N)`` front positions [m] (``NaN`` where not recorded).
        v: ``(S, N)`` speeds [m/s].
        lane: ``(S, N)`` lane numbers (0 where not recorded).
        length: ``(N,)`` body lengths [m].
        host: host column. merge_row: row of the merge frame (host in the merge lane, in a
            ramp lane the row before).
        ramp_lanes, merge_lane: lane numbers. gore: first position where merging is allowed [m].
        dt: frame period [s]. rule: :class:`TargetRule`.

    Returns:
        :class:`MergeRoles` (``reason`` set and ``target`` -1 when the merge has no target).
    """
    m = int(merge_row)
    xh, lh = x[:, host], float(length[host])
    r = ramp_run_start(np.isin(lane[:, host], ramp_lanes), m, round(rule.lookback / dt))
    cand = (lane[m] == merge_lane) & np.isfinite(x[m])
    cand[host] = False
    xm = np.where(cand, x[m], np.nan)
    behind = cand & (xm < xh[m])
    ahead = cand & (xm >= xh[m])
    f = int(np.nanargmax(np.where(behind, xm, np.nan))) if behind.any() else -1
    ld = int(np.nanargmin(np.where(ahead, xm, np.nan))) if ahead.any() else -1

    rows = np.arange(r, m)
    rows = rows[xh[rows] >= gore]
    margin = rule.beside_margin
    # which vehicle is F and which L: decided by the front positions at the merge frame
    slack = float(np.min(np.abs(xm[cand] - xh[m]))) if cand.any() else np.inf

    def fail(reason: str, target: int = -1) -> MergeRoles:
        return MergeRoles(target, -1, None, r, -1, reason, slack)

    if f < 0 and ld < 0:
        return fail("no_target")

    def overlap(k: int, sign: float) -> float:
        """Largest overlap past the host's rear (F) / front (L) in the window [m]."""
        if k < 0 or not rows.size:
            return -np.inf
        in_lane = lane[rows, k] == merge_lane
        if sign > 0:  # F: front ahead of the host's rear
            over = x[rows, k] - (xh[rows] - lh)
        else:  # L: rear behind the host's front
            over = xh[rows] - (x[rows, k] - float(length[k]))
        over = over[in_lane & np.isfinite(over)]
        return float(over.max()) if over.size else -np.inf

    of, ol = overlap(f, 1.0), overlap(ld, -1.0)
    # the slack counts only the thresholds whose other side would give another target
    if of > margin:
        target, outcome = f, Outcome.YIELD
        if ol > margin:
            slack = min(slack, of - margin)
    elif ol > margin:
        target, outcome = ld, Outcome.PASS
        slack = min(slack, margin - of, ol - margin)
    elif f >= 0:
        target, outcome = f, Outcome.YIELD
        slack = min(slack, margin - ol)
    else:
        slack = min(slack, margin - ol)
        return fail("no_interaction")
    lt = float(length[target])
    xt = x[rows, target]
    clear = np.maximum(np.maximum(xh[rows] - lh - xt, xt - lt - xh[rows]), 0.0)
    reach = rule.interaction_gap * np.maximum(v[rows, target], 1.0)
    ok = (lane[rows, target] == merge_lane) & np.isfinite(clear)
    near = np.flatnonzero(ok & (clear < reach))
    if not (of > margin or ol > margin) and ok.any():  # a free gap: decided by the gap
        slack = min(slack, float(np.min(np.abs(clear[ok] - reach[ok]))) if not near.size
                    else float(np.max(reach[near] - clear[near])))
    if not near.size:
        return fail("no_interaction", target)
    istart = int(rows[near[0]])
    in_front = cand & (xm > xm[target])
    if not in_front.any():
        return MergeRoles(target, -1, outcome, r, istart, "no_front", slack)
    front = int(np.nanargmin(np.where(in_front, xm, np.nan)))
    return MergeRoles(target, front, outcome, r, istart, None, slack)
