"""Hand-made merge scenes shared by the data tests (not a test module)."""

from __future__ import annotations

import numpy as np

from merge_env.config import Outcome
from merge_env.tracks import Case, Track

W = 3.66


def _lane_y(lane):
    return (np.asarray(lane, dtype=float) - 0.5) * W


def make_track(vid, frames, x, lane, y=None, length=4.5, width=1.8):
    frames = np.asarray(frames)
    x = np.asarray(x, dtype=float)
    v = np.gradient(x, 0.1)
    a = np.gradient(v, 0.1)
    if y is None:
        y = _lane_y(lane) * np.ones_like(x)
    return Track(vid, frames, x, y, np.maximum(v, 0), a, np.broadcast_to(lane, x.shape), length, width)


def merge_case(outcome: Outcome, *, i: int = 0, n: int = 120, merge_at: int = 70,
               f0: int = 0, others: bool = True) -> Case:
    """A smooth merge: host on lane 7 moves to lane 6 at frame f0+merge_at.

    yield: target starts alongside/behind and stays behind the host.
    pass: target starts behind the host and overtakes it before the merge.
    """
    t = np.arange(n) * 0.1
    frames = np.arange(f0, f0 + n)
    host_x = 120.0 + 5.0 * t + 0.05 * t**2 + 0.3 * i
    # lateral: sigmoid lane change centred on merge_at
    s = 1 / (1 + np.exp(-(np.arange(n) - merge_at + 0.5) / 4.0))
    host_y = _lane_y(7) + (_lane_y(6) - _lane_y(7)) * s
    host_lane = np.where(host_y < 6 * W, 6, 7)
    if outcome is Outcome.YIELD:
        target_x = 112.0 + 5.5 * t - 0.08 * t**2
        front_x = 150.0 + 6.0 * t
    else:
        target_x = 110.0 + 7.5 * t
        front_x = 135.0 + 7.0 * t + 0.02 * t**2
    host = Track(1, frames, host_x, host_y, np.gradient(host_x, 0.1),
                 np.gradient(np.gradient(host_x, 0.1), 0.1), host_lane, 4.6, 1.9)
    target = make_track(2, frames, target_x, 6, length=4.8)
    front = make_track(3, frames, front_x, 6, length=5.0)
    oth = ()
    if others:
        oth = (
            make_track(4, frames[10:90], 100.0 + 6.0 * t[10:90], 5),
            make_track(5, frames, 60.0 + 6.2 * t, 6),  # far behind, still within 80 m at start
        )
    return Case(f"scene/{outcome.value}/{i}", host, target, front,
                merge_frame=int(frames[np.argmax(host_lane == 6)]),
                interaction_start=f0 + 20, outcome=outcome, others=oth, source="hand")
