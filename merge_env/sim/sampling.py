"""Scenario sampling: initial scenes, driver parameters and innovations of one scenario per seed.

One batched sampler (:func:`draw_scenes`, behind :func:`sample_scenarios` for any batch, one
scenario included): each seed's generator (``np.random.default_rng(seed)``'s stream, drawn for
all seeds in one compiled call, :mod:`merge_env.sim.pcg64`) draws the fields of
:class:`merge_env.sim.drivers.DriverParams` and then :data:`SCENE_DRAWS`, in declaration order
(:func:`merge_env.sim.draws.draw`); the placement arithmetic then runs on ``(B,)`` columns.

Scene (``V = 13`` vehicle slots, :mod:`merge_env.sim.state`): slot 0 the host on the ramp lane, slot 1
the target in the merge lane approaching from behind, slot 2 the target's front vehicle, slots 3-4
two merge-lane vehicles ahead of the front, slots 5-6 two merge-lane vehicles behind the target,
slots 7-12 six vehicles in the next main lane.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import DEFAULT_TIME, TimeConfig
from merge_env.road import RoadGeometry
from merge_env.sim.draws import (
    ClippedNormal,
    Dims,
    Layout,
    Per,
    Sampled,
    ScaledNormal,
    StandardNormal,
    Uniform,
    draw,
)
from merge_env.sim.drivers import DRIVER_DRAWS, DriverParams, DriverPreset, get_preset
from merge_env.sim.dynamics import DynamicsParams
from merge_env.sim.scenario import N_NOISE, SimParams, SimState
from merge_env.sim.state import DriverState, SceneState

__all__ = [
    "DESIRED_OVER_TRAFFIC",
    "N_PLACE",
    "N_VEHICLES",
    "SCENARIO_DRAWS",
    "SCENE_DRAWS",
    "SCENE_LEADERS",
    "VEHICLE_LENGTH",
    "VEHICLE_WIDTH",
    "SampledScenes",
    "bind_desired_speed",
    "draw_scenes",
    "place_bounds",
    "place_vehicles",
    "sample_scenarios",
]

N_VEHICLES = 13
"""Vehicle slots per scenario: host, target, front and 10 others."""
SCENE_LEADERS = np.array([-2, 2, 3, 4, -1, 1, 5, 8, 9, 10, 11, 12, -1], dtype=np.int64)
"""Fixed leader slot of each vehicle of a sampled scene (-1: virtual leader; host: unused)."""
VEHICLE_LENGTH = (4.6, 0.4, 3.8, 5.6)
"""``(mean, sd, lo, hi)`` of a vehicle's length, a clipped normal [m] (modelling choice)."""
VEHICLE_WIDTH = (1.85, 0.1, 1.6, 2.1)
"""``(mean, sd, lo, hi)`` of a vehicle's width, a clipped normal [m] (modelling choice)."""
DESIRED_OVER_TRAFFIC = 1.2
"""Each vehicle's IDM desired speed is at least this factor times the traffic speed, so that
leaders bind (modelling choice)."""
N_PLACE = 27
"""Uniforms of the initial placement (:func:`place_vehicles`), in draw order."""


def place_bounds(preset: DriverPreset) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Bounds of the :data:`N_PLACE` placement uniforms of :func:`place_vehicles`, in draw order
    (gore offset [m], speed ratios, gap offsets [m] and factors of the equilibrium gap)."""
    lo, hi = preset.gap_factor
    sr0, sr1 = preset.host.speed_ratio
    pairs = [(5.0, 20.0), (sr0, sr1), (0.95, 1.08), (-2.0, 16.0), (0.95, 1.05), (1.2, 2.2)]
    pairs += [(0.95, 1.05), (lo, hi)] * 2 + [(0.95, 1.05), (1.2, 2.4)] * 2 + [(0.0, 10.0)]
    pairs += [(0.95, 1.05), (lo, hi)] * 6
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


SCENE_DRAWS: tuple[tuple[str, Sampled], ...] = (
    ("length", Sampled(ClippedNormal(lambda p: VEHICLE_LENGTH), Per.VEHICLE)),
    ("width", Sampled(ClippedNormal(lambda p: VEHICLE_WIDTH), Per.VEHICLE)),
    ("place", Sampled(Uniform(place_bounds), Per.GIVEN)),
    ("leader_gap", Sampled(Uniform(lambda p: p.gap_factor), Per.GIVEN)),  # one per occupied lane
    ("noise0", Sampled(ScaledNormal(lambda p: p.target.noise_sd))),
    ("eps", Sampled(StandardNormal(), Per.GIVEN)),
)
"""The scene's own draws, after the driver parameters' (:data:`merge_env.sim.drivers.DRIVER_DRAWS`):
lengths and widths, the placement uniforms, one gap factor per virtual leader of an occupied
lane, the target's initial utility noise [logit units], then the innovations of every step."""


SCENARIO_DRAWS = DRIVER_DRAWS + SCENE_DRAWS
"""Everything one scenario draws, in draw order."""


def bind_desired_speed(v0: Any, traffic_speed: Any) -> Any:
    """IDM desired speeds raised to at least :data:`DESIRED_OVER_TRAFFIC` x the traffic speed [m/s]."""
    return np.maximum(v0, DESIRED_OVER_TRAFFIC * traffic_speed)


def place_vehicles(
    u: Any, vt: Any, lr: Any, s_eq: Callable[[int, Any], Any], road: RoadGeometry
) -> tuple[list[Any], list[Any]]:
    """Initial positions and speeds of the 13 scene vehicles from the 27 placement uniforms.

    Args:
        u: the 27 uniforms in draw order (each a ``(B,)`` array).
        vt: ``(B,)`` traffic speed [m/s]. lr: the 13 vehicle lengths, ``(B,)`` each [m].
        s_eq: ``s_eq(i, v)``, vehicle i's IDM equilibrium gap at speed v [m].
        road: geometry (gore, ramp start).

    Returns:
        ``(x, v)``: lists of the 13 front positions [m] and speeds [m/s], ``(B,)`` each.
    """
    V = N_VEHICLES
    x: list[Any] = [0.0] * V
    v: list[Any] = [0.0] * V
    # host on the ramp, shortly upstream of the gore
    x[0] = np.maximum(road.gore - u[0], road.ramp_start + lr[0])
    v[0] = vt * u[1]
    # target: behind the host's rear by rel0 (negative = alongside / ahead)
    v[1] = vt * u[2]
    x[1] = x[0] - lr[0] - u[3]
    # front, and two more ahead of it; the front starts ahead of the host (its rear at least at
    # the host's front), so that the target, not the front, is the vehicle the host meets
    v[2] = vt * u[4]
    x[2] = np.maximum(x[1] + lr[2] + s_eq(1, v[1]) * u[5], x[0] + lr[2])
    k = 6
    for i in (3, 4):
        v[i] = vt * u[k]
        x[i] = x[i - 1] + lr[i] + s_eq(i - 1, v[i - 1]) * u[k + 1]
        k += 2
    # two followers behind the target, with room for a merge behind it
    for i, ahead in ((5, 1), (6, 5)):
        v[i] = vt * u[k]
        x[i] = x[ahead] - lr[ahead] - s_eq(i, v[i]) * u[k + 1]
        k += 2
    # next lane: a platoon spanning the scene
    xs = x[6] - lr[6] - u[k]
    k += 1
    for i in range(7, 13):
        v[i] = vt * u[k]
        xs = xs + u[k + 1] * s_eq(i, v[i]) + lr[i]
        x[i] = xs
        k += 2
    return x, v


@dataclass(frozen=True, eq=False)
class SampledScenes:
    """What :func:`draw_scenes` draws for ``B`` scenarios (``V`` slots, ``L`` main lanes).

    Attributes:
        x, y, v, length, width: ``(B, V)`` initial positions [m], speeds [m/s] and sizes [m].
        drivers: the driver parameters (desired speeds bound by :func:`bind_desired_speed`).
        vl_x0: ``(B, L)`` initial virtual-leader positions [m].
        noise0: ``(B,)`` initial utility noise of the target [logit units].
        lane_idx, leader0: ``(B, V)`` int64 lane index and fixed leader slot of each vehicle.
        home_center: ``(B, V)`` lateral position of each vehicle's own lane centre [m].
        eps: ``(B, n_steps, n_noise)`` standard-normal innovations.
    """

    x: NDArray[np.float64]
    y: NDArray[np.float64]
    v: NDArray[np.float64]
    length: NDArray[np.float64]
    width: NDArray[np.float64]
    drivers: DriverParams
    vl_x0: NDArray[np.float64]
    noise0: NDArray[np.float64]
    lane_idx: NDArray[np.int64]
    leader0: NDArray[np.int64]
    home_center: NDArray[np.float64]
    eps: NDArray[np.float64]


def draw_scenes(
    preset: DriverPreset, road: RoadGeometry, seeds: NDArray[np.int64], n_steps: int, n_noise: int
) -> SampledScenes:
    """Initial conditions, driver parameters and ``n_steps`` innovations of one scenario per seed.

    Scenario ``b`` depends only on ``seeds[b]`` (its own generator draws :data:`DRIVER_DRAWS`
    then :data:`SCENE_DRAWS`); the same values for any batch that holds the seed.
    """
    V, L, B = N_VEHICLES, len(road.main_lanes), len(seeds)
    w = road.lane_width
    merge, other = road.merge_lane, road.main_lanes[-2] if L > 1 else road.merge_lane
    c_merge, c_other = (merge - 0.5) * w, (other - 0.5) * w
    y_row = [(road.ramp_lane - 0.5) * w] + [c_merge] * 6 + [c_other] * 6
    vl_slots = [[i for i in range(1, V) if y_row[i] == (lane - 0.5) * w] for lane in road.main_lanes]
    sizes = {"place": N_PLACE, "leader_gap": sum(1 for idx in vl_slots if idx),
             "eps": n_steps * n_noise}
    got = draw(SCENARIO_DRAWS, preset, Dims(B, V, L, sizes), seeds, Layout.PER_SCENARIO)
    dv = {name: got[name] for name, _ in DRIVER_DRAWS}
    traffic, s0, T = dv["traffic_speed"], dv["s0"], dv["T"]
    dv["v0"] = bind_desired_speed(dv["v0"], traffic[:, None])
    dp = DriverParams(**dv, delta=preset.idm.delta)
    length = got["length"]
    lr = [length[:, i] for i in range(V)]

    def s_eq(i: int, vi: NDArray[np.float64]) -> NDArray[np.float64]:  # IDM equilibrium gap
        return s0[:, i] + vi * T[:, i]

    x, v = place_vehicles(got["place"].T, traffic, lr, s_eq, road)
    X, Vv = np.stack(x, axis=1), np.stack(v, axis=1)
    # virtual leaders: one equilibrium gap ahead of each lane's first vehicle
    vl = np.zeros((B, L))
    gap, j = got["leader_gap"], 0
    rows = np.arange(B)
    for kk, idx in enumerate(vl_slots):
        if idx:
            first = np.asarray(idx)[np.argmax(X[:, idx], axis=1)]
            vf = Vv[rows, first]
            vl[:, kk] = X[rows, first] + (s0[rows, first] + vf * T[rows, first]) * gap[:, j]
            j += 1
        else:
            vl[:, kk] = X.max(axis=1) + 50.0
    lane_idx = np.full(V, L - 1)
    lane_idx[7:] = max(L - 2, 0)
    Y = np.tile(np.array(y_row), (B, 1))
    return SampledScenes(
        x=X, y=Y, v=Vv, length=length, width=got["width"], drivers=dp, vl_x0=vl,
        noise0=got["noise0"], lane_idx=np.tile(lane_idx, (B, 1)), leader0=np.tile(SCENE_LEADERS, (B, 1)),
        home_center=Y, eps=got["eps"].reshape(B, n_steps, n_noise),
    )


def sample_scenarios(
    seeds: Sequence[int] | NDArray[np.int64],
    preset: str | DriverPreset = "i80_congested",
    road: RoadGeometry | None = None,
    time: TimeConfig = DEFAULT_TIME,
    dyn: DynamicsParams | None = None,
    n_steps: int = 0,
) -> tuple[SimState, SimParams, NDArray[np.float64]]:
    """Draw initial conditions and driver parameters for one scenario per seed.

    Args:
        seeds: ``B`` non-negative integer seeds; scenario ``b`` depends only on ``seeds[b]``.
        preset: preset name or object. road: geometry (default: the preset's road).
        time: time config (``dt``). dyn: physical limits (default: ``DynamicsParams(dt)``).
        n_steps: number of steps of random innovations to pre-draw per scenario.

    Returns:
        ``(state, params, eps)`` with ``eps`` of shape ``(B, n_steps, N_NOISE)``: standard
        normal innovations drawn from each scenario's own generator after its initial conditions.

    Raises:
        ValueError: for an empty or negative seed list, an unknown preset or mismatched dt.
    """
    preset = get_preset(preset)
    road = preset.road if road is None else road
    if not isinstance(road, RoadGeometry):
        raise ValueError(f"road: expected a RoadGeometry, got {type(road).__name__}")
    dyn = DynamicsParams(dt=time.dt) if dyn is None else dyn
    if abs(dyn.dt - time.dt) > 1e-12:
        raise ValueError(f"dyn.dt: {dyn.dt} differs from time.dt {time.dt}")
    seeds_arr = np.asarray(seeds, dtype=np.int64).reshape(-1)
    if seeds_arr.size == 0:
        raise ValueError("seeds: need at least one seed")
    if np.any(seeds_arr < 0):
        raise ValueError("seeds: must be non-negative integers")
    p = draw_scenes(preset, road, seeds_arr, n_steps, N_NOISE)
    scene = SceneState.create(x=p.x, y=p.y, v=p.v, length=p.length, width=p.width)
    drv = replace(DriverState.initial(seeds_arr.size), noise=p.noise0)
    params = SimParams(preset=preset, road=road, dyn=dyn, time=time, drivers=p.drivers,
                       vl_x0=p.vl_x0, seeds=seeds_arr, home_center=p.home_center,
                       lane_idx=p.lane_idx, leader0=p.leader0 if len(road.main_lanes) > 1 else None)
    return SimState(scene, drv), params, p.eps
