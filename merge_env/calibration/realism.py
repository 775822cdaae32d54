"""Issue 24's realism tolerances: how near a simulated quantile must lie to a real one.

One definition, used by ``tools/realism_table.py`` (which counts the quantiles within tolerance)
and by the calibration loss scaled by it (:class:`merge_env.calibration.fit.LossScale`):

* the merge-moment speed differences (``merger_minus_follower_speed``,
  ``leader_minus_merger_speed``): 0.5 m/s, with the target's sign;
* the I-80 accepted lead time gap p25 / p75 (the spread of ``accepted_lead_gap_s``): 0.2 s;
* other speeds (unit m/s: ``state_speed``, ``merger_speed``, ``state_lag_dv``,
  ``state_lead_dv``): 1 m/s, absolute;
* shares (``let_by_share``): 10 percentage points;
* everything else (gaps, distances, times): 25 % of the target.
"""

from __future__ import annotations

import math

from merge_env.data.stats import UNITS

__all__ = ["RELATIVE_TOLERANCE", "SPEED_DIFFS", "TOLERANCE_FLOOR", "tolerance", "within"]

SPEED_DIFFS = ("merger_minus_follower_speed", "leader_minus_merger_speed")
"""The merge-moment speed differences: 0.5 m/s and the target's sign."""

RELATIVE_TOLERANCE = 0.25
"""Tolerance of gaps, distances and times, relative to the target [-]."""

TOLERANCE_FLOOR = {"s": 0.1, "m": 0.5, "m/s^2": 0.05, "-": 0.025}
"""Smallest relative tolerance per unit (a target near 0 still has a positive tolerance)."""


def tolerance(key: str, stat: str, target: float) -> float:
    """The tolerance of quantity ``key``'s statistic ``stat`` (``p10`` ... ``p90``, ``mean``)
    around ``target``, in the quantity's unit (module docstring). Positive: a relative
    tolerance is floored at :data:`TOLERANCE_FLOOR`, so it can scale a loss."""
    if key in SPEED_DIFFS:
        return 0.5
    if key == "accepted_lead_gap_s" and stat in ("p25", "p75"):
        return 0.2
    unit = UNITS.get(key, "-")
    if unit == "m/s":
        return 1.0
    if unit == "share":
        return 0.1
    return max(RELATIVE_TOLERANCE * abs(target), TOLERANCE_FLOOR[unit])


def within(key: str, stat: str, target: float, sim: float) -> bool:
    """Whether ``sim`` lies within :func:`tolerance` of ``target`` (and, for the speed
    differences, has its sign); False for a missing (NaN) value."""
    if not math.isfinite(sim):
        return False
    if key in SPEED_DIFFS and (sim > 0) != (target > 0):
        return False
    return abs(sim - target) <= tolerance(key, stat, target)
