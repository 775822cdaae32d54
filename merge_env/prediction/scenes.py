"""Random valid merge scenes for property tests and benchmarks of the prototype machinery.

A scene is what a prediction query starts from: the history of host, target and front and one
host plan. The host drives on the ramp and changes lane into the merge lane with a quintic
profile (start time and duration random), the target is behind or alongside it in the merge
lane, the front vehicle 8-30 m ahead of the target; all at constant speed over the history.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from merge_env.config import DEFAULT_TIME, TimeConfig
from merge_env.prediction.host_plans import lane_change_path
from merge_env.road import RoadGeometry

__all__ = ["close_slow_fronts", "random_merge_scenes"]


def random_merge_scenes(
    n: int,
    seed: int | np.random.Generator = 0,
    road: RoadGeometry | None = None,
    time: TimeConfig = DEFAULT_TIME,
    host_x: tuple[float, float] = (130.0, 190.0),
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``n`` random merge scenes.

    Args:
        n: number of scenes.
        seed: seed or generator; the same seed gives the same scenes.
        road: geometry (default I-80): lane centres of the ramp and merge lanes.
        time: time configuration (history and horizon lengths, dt).
        host_x: range of the host's current front position [m] (default: along the I-80
            acceleration lane, between its gore at 117.8 m and its end at 202.3 m).

    Returns:
        ``(history (n, 3, H1, 4), dims (n, 3, 2), host_plans (n, T, 2))`` in the layout of
        :class:`merge_env.samples.QueryBatch` (host, target, front; x, y, v, a) [m, m/s, m/s^2].
    """
    road = RoadGeometry.i80() if road is None else road
    h, t, dt = time.history_steps, time.horizon_steps, time.dt
    merge, ramp = road.merge_lane, road.ramp_lane
    rng = np.random.default_rng(seed)
    vh, vt = rng.uniform(2, 15, n), rng.uniform(2, 15, n)
    xh = rng.uniform(host_x[0], host_x[1], n)
    xt = xh + rng.uniform(-25, 5, n)
    xf = xt + rng.uniform(8, 30, n)
    vf = np.maximum(vt + rng.uniform(-2, 2, n), 0)
    yh = road.lane_center(ramp) + rng.uniform(-0.3, 0.3, n)
    yt = np.full(n, road.lane_center(merge))
    hist = np.zeros((n, 3, h + 1, 4))
    ts = np.arange(-h, 1) * dt
    for r, (x, y, v) in enumerate([(xh, yh, vh), (xt, yt, vt), (xf, yt, vf)]):
        hist[:, r, :, 0] = x[:, None] + v[:, None] * ts
        hist[:, r, :, 1] = y[:, None]
        hist[:, r, :, 2] = v[:, None]
    hist[:, 1, :, 3] = rng.uniform(-1, 1, n)[:, None]
    dims = np.tile(np.array([[4.5, 1.8], [4.8, 1.9], [4.2, 1.8]]), (n, 1, 1))
    steps = np.arange(1, t + 1) * dt
    lc, ls = rng.uniform(1.5, 8, n), rng.uniform(-2, 2, n)
    ah = rng.uniform(-0.5, 0.5, n)
    plans = np.stack(
        [
            xh[:, None] + vh[:, None] * steps + 0.5 * ah[:, None] * steps**2,
            lane_change_path(yh[:, None], road.lane_center(merge), ls[:, None], lc[:, None], steps[None]),
        ],
        -1,
    )
    return hist, dims, plans


def close_slow_fronts(hist: NDArray[np.float64], dims: NDArray[np.float64], seed: int = 3) -> None:
    """Make the scenes of ``hist (n, 3, H1, 4)`` harsh, in place: each front 0.5-12 m ahead of
    its target and up to 5 m/s slower, target speeds 0-20 m/s and accelerations -4..3 m/s^2
    (stresses the prototypes' slack / OSQP fallbacks)."""
    n = hist.shape[0]
    rng = np.random.default_rng(seed)
    gap = rng.uniform(0.5, 12, n)
    hist[:, 2, :, 0] = hist[:, 1, :, 0] + dims[:, 2, 0][:, None] + gap[:, None]
    v = rng.uniform(0, 20, n)
    hist[:, 1, :, 2] = v[:, None]
    hist[:, 1, :, 3] = rng.uniform(-4, 3, n)[:, None]
    hist[:, 2, :, 2] = np.maximum(v + rng.uniform(-5, 2, n), 0)[:, None]
