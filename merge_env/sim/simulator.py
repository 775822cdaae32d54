"""The ramp-merge simulator: scenario sampling, the model-driven step, case generation, branching.

Scene (``V = 13`` vehicle slots, :mod:`merge_env.sim.state`): slot 0 the host on the ramp lane, slot 1
the target in the merge lane approaching from behind, slot 2 the target's front vehicle, slots 3-4
two merge-lane vehicles ahead of the front, slots 5-6 two merge-lane vehicles behind the target,
slots 7-12 six vehicles in the next main lane. Each main lane's first vehicle follows a virtual
leader standing for the downstream bottleneck (:mod:`merge_env.sim.drivers`).

Public API:

* :func:`sample_scenarios` -> ``(SimState, SimParams)`` for a list of seeds (one generator per
  seed, so a scenario does not depend on the others in its batch).
* :func:`sim_step` -> next :class:`SimState` (driver models, dynamics and bookkeeping in the
  kernel :func:`merge_env.sim.kernels.sim_step_kernel`), with optional overrides of actions
  (policy-controlled agents) and kinematics (logged vehicles).
* :func:`simulate_case`, :func:`simulate_cases` -> :class:`merge_env.tracks.Case` objects.
* :func:`branch` -> counterfactual roll-outs of ``K`` host plans from one state.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import DEFAULT_TIME, TimeConfig
from merge_env.road import RoadGeometry
from merge_env.sim.drivers import (
    DriverParams,
    DriverPreset,
    get_preset,
    preset_label,
    sample_driver_params,
)
from merge_env.sim.dynamics import (
    DynamicsParams,
    collisions_of,
    host_target_ttc,
)
from merge_env.sim.kernels import (
    INDEX_PARAMS,
    LANE_PARAMS,
    LEADER_SEARCH,
    SCENARIO_PARAMS,
    STATE_FLOAT,
    STATE_INT,
    STATE_SMALL,
    VEHICLE_PARAMS,
    KernelEpisode,
    KernelInputs,
    KernelOverrides,
    KernelState,
    pack_constants,
    roll_events_kernel,
    sim_step_kernel,
)
from merge_env.sim.state import HOST, TARGET, DriverState, HostMode, SceneState, TargetDecision
from merge_env.targets import merge_roles
from merge_env.tracks import Case, Track

__all__ = [
    "N_VEHICLES",
    "BranchResult",
    "Override",
    "SimParams",
    "SimState",
    "branch",
    "drivers_from_blocks",
    "geometric_host_mode",
    "host_override",
    "kernel_args",
    "kernel_consts",
    "params_from_blocks",
    "plan_kinematics",
    "sample_scenarios",
    "sim_step",
    "simulate_case",
    "simulate_cases",
    "state_blocks",
]

N_VEHICLES = 13
"""Vehicle slots per scenario: host, target, front and 10 others."""
N_NOISE = 1
"""Random numbers drawn per scenario and step (the target's utility-noise innovation)."""
INTRUDE = 0.3
"""A body occupies a lane for car following when it reaches this far into the lane band [m]."""
POST_MERGE = 4.5
"""Simulated time kept after the merge frame in a case [s] (>= horizon + 0.5 s)."""
SCENE_LEADERS = np.array([-2, 2, 3, 4, -1, 1, 5, 8, 9, 10, 11, 12, -1], dtype=np.int64)
"""Fixed leader slot of each vehicle of a sampled scene (-1: virtual leader; host: unused)."""
COOP_DECEL = 1.5
"""Strongest braking of a cooperative merge-lane vehicle letting a seeking host in [m/s^2]
(modelling choice)."""
SIGNAL_SPEED = 0.5
"""Lateral speed toward the merge lane above which merge-lane followers see a host's lane change
before its body is over the line [m/s] (above the host model's nudge speed, 0.3 m/s in the
presets: a nudge is not a lane change; modelling choice, :func:`merge_env.sim.kernels.host_in_merge_lane`)."""
SIGNAL_TIME = 1.5
"""How far ahead merge-lane followers project such a lane change toward their lane [s]
(modelling choice)."""
ROLE_SLACK = 0.75
"""Least slack of a simulated merge's roles (:attr:`merge_env.targets.MergeRoles.slack`) [m]:
closer calls are dropped as ``"ambiguous_target"`` (an NGSIM file's rounded, smoothed, noisy
positions could decide them the other way; modelling choice)."""
MAX_TIME = 90.0
"""Time limit of a simulated case; a host that has not merged by then is ``"no_merge"`` [s]."""


@dataclass(frozen=True, eq=False)
class SimParams:
    """Everything constant during an episode, for ``B`` scenarios.

    Attributes:
        preset: driver calibration. road: geometry. dyn: physical limits. time: time config.
        drivers: sampled per-driver parameters.
        vl_x0: ``(B, L)`` initial position of each main lane's virtual leader [m].
        seeds: ``(B,)`` int64 scenario seeds (-1 if not seeded individually).
        home_center: ``(B, V)`` lateral position of each vehicle's own lane centre [m] (lane
            keeping; the host's entry is unused).
        lane_idx: ``(B, V)`` int64 index into ``road.main_lanes`` of each vehicle's lane (host:
            the merge lane's index; used for virtual leaders).
        leader0: ``(B, V)`` int64 fixed leader slot of each lane-keeping vehicle (-1 = the lane's
            virtual leader), or None to search leaders pairwise every step (any layout).

    Derived (computed on construction): ``rows (B, 1)``, ``lane_numbers (L,)``,
    ``wave_omega (B, 1)``, ``cos_phase0 (B, L)``, ``ramp_center``, ``merge_center``, ``stop_x``
    (where a host that finds no gap stops: 10 m into the taper, at most 20 % of it) and
    ``noise_gain``.
    """

    preset: DriverPreset
    road: RoadGeometry
    dyn: DynamicsParams
    time: TimeConfig
    drivers: DriverParams
    vl_x0: NDArray[np.float64]
    seeds: NDArray[np.int64]
    home_center: NDArray[np.float64]
    lane_idx: NDArray[np.int64]
    leader0: NDArray[np.int64] | None = None

    def __post_init__(self) -> None:
        road, d, tm = self.road, self.drivers, self.preset.target
        B = self.vl_x0.shape[0]
        set_ = object.__setattr__
        set_(self, "rows", np.arange(B)[:, None])
        set_(self, "lane_numbers", np.asarray(road.main_lanes, dtype=np.float64))
        set_(self, "wave_omega", 2.0 * np.pi / d.wave_period[:, None])
        set_(self, "cos_phase0", np.cos(d.wave_phase))
        set_(self, "ramp_center", float(road.lane_center(road.ramp_lane)))
        set_(self, "merge_center", float(road.lane_center(road.merge_lane)))
        set_(self, "stop_x", road.ramp_end + min(10.0, 0.2 * (road.taper_end - road.ramp_end)))
        set_(self, "noise_gain", float(np.sqrt(1.0 - tm.noise_rho**2) * tm.noise_sd))

    @functools.cached_property
    def idm_scale(self) -> NDArray[np.float64]:
        """``(B, V)`` ``2 sqrt(a b)`` of each vehicle's IDM parameters [m/s^2] (the denominator
        of :func:`merge_env.sim.drivers.idm_accel`'s braking term, the same expression; the
        kernels read it packed instead of taking a square root per call)."""
        d = self.drivers
        return 2.0 * np.sqrt(np.asarray(d.a, np.float64) * np.asarray(d.b, np.float64))

    @functools.cached_property
    def vl_flat(self) -> NDArray[np.int64]:
        """``(B V,)`` flat index into ``(B, L)`` lane arrays of each vehicle's lane (numpy path)."""
        L = len(self.road.main_lanes)
        return (self.rows * L + np.clip(self.lane_idx, 0, L - 1)).ravel()

    @functools.cached_property
    def leader_flat(self) -> NDArray[np.int64]:
        """``(B V,)`` flat index into ``(B, V)`` arrays of each vehicle's fixed leader."""
        return (self.rows * self.home_center.shape[1] + np.maximum(self.leader0, 0)).ravel()

    @functools.cached_property
    def virtual(self) -> NDArray[np.bool_]:
        """``(B, V)`` bool: the fixed leader is the lane's virtual leader."""
        return self.leader0 < 0

    def take(self, idx: Any) -> SimParams:
        """Sub-batch (or repeated batch) of scenarios ``idx``."""
        idx = np.asarray(idx)
        return replace(self, drivers=self.drivers.take(idx), vl_x0=self.vl_x0[idx],
                       seeds=self.seeds[idx], home_center=self.home_center[idx],
                       lane_idx=self.lane_idx[idx],
                       leader0=None if self.leader0 is None else self.leader0[idx])


@dataclass(frozen=True, eq=False)
class SimState:
    """Kinematics plus driver-model state of ``B`` scenarios."""

    scene: SceneState
    drivers: DriverState

    def take(self, idx: Any) -> SimState:
        """Sub-batch (or repeated batch) of scenarios ``idx``."""
        return SimState(self.scene.take(idx), self.drivers.take(idx))


@dataclass(frozen=True, eq=False)
class Override:
    """Externally imposed motion for one step.

    Attributes:
        act_mask: ``(B, V)`` bool, vehicles whose actions come from ``actions`` (policies).
        actions: ``(B, V, 2)`` (acceleration [m/s^2], lateral speed [m/s]) for those vehicles.
        kin_mask: ``(B, V)`` bool, vehicles placed at ``kin`` after the step (logged vehicles).
        kin: ``(B, V, 5)`` next ``(x, y, v, a, vy)`` for those vehicles.
        present: ``(B, V)`` presence after the step, or None to keep it.
    """

    act_mask: NDArray[np.bool_] | None = None
    actions: NDArray[np.float64] | None = None
    kin_mask: NDArray[np.bool_] | None = None
    kin: NDArray[np.float64] | None = None
    present: NDArray[np.bool_] | None = None


# ----------------------------------------------------------------------------- sampling
def _place_vehicles(
    u: Any, vt: Any, lr: Any, s_eq: Any, road: RoadGeometry, maximum: Any
) -> tuple[list[Any], list[Any]]:
    """Initial positions and speeds of the 13 scene vehicles from the 27 initial uniforms.

    Shared by the one-scenario reference (:func:`_sample_one`, Python floats, ``maximum=max``)
    and the batched sampler (:func:`_sample_batch`, ``(B,)`` arrays, ``np.maximum``): the same
    operations in the same order, so both give the same values.

    Args:
        u: the 27 uniforms in draw order (each a float or a ``(B,)`` array).
        vt: traffic speed [m/s]. lr: the 13 vehicle lengths [m].
        s_eq: ``s_eq(i, v)``, vehicle i's IDM equilibrium gap at speed v [m].
        road: geometry (gore, ramp start). maximum: elementwise maximum of two values.

    Returns:
        ``(x, v)``: lists of the 13 front positions [m] and speeds [m/s].
    """
    V = N_VEHICLES
    x: list[Any] = [0.0] * V
    v: list[Any] = [0.0] * V
    # host on the ramp, shortly upstream of the gore
    x[0] = maximum(road.gore - u[0], road.ramp_start + lr[0])
    v[0] = vt * u[1]
    # target: behind the host's rear by rel0 (negative = alongside / ahead)
    v[1] = vt * u[2]
    x[1] = x[0] - lr[0] - u[3]
    # front, and two more ahead of it; the front starts ahead of the host (its rear at least at
    # the host's front), so that the target, not the front, is the vehicle the host meets
    v[2] = vt * u[4]
    x[2] = maximum(x[1] + lr[2] + s_eq(1, v[1]) * u[5], x[0] + lr[2])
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


def _sample_one(preset: DriverPreset, road: RoadGeometry, rng: np.random.Generator) -> dict[str, Any]:
    """Initial conditions of one scenario (arrays with a leading batch axis of 1).

    The uniforms of the initial positions and speeds are drawn in one ``rng.uniform`` call with
    array bounds (the same stream and the same values as one call per draw).
    """
    V, L = N_VEHICLES, len(road.main_lanes)
    dp = sample_driver_params(preset, rng, 1, V, L)
    z = rng.standard_normal(2 * V)
    length = np.minimum(np.maximum(4.6 + 0.4 * z[:V], 3.8), 5.6)
    width = np.minimum(np.maximum(1.85 + 0.1 * z[V:], 1.6), 2.1)
    lo, hi = preset.gap_factor
    sr0, sr1 = preset.host.speed_ratio
    lows, highs = _init_bounds(lo, hi, sr0, sr1)
    u = rng.uniform(lows, highs).tolist()
    vt = float(dp.traffic_speed[0])
    s0r, Tr, lr = dp.s0[0].tolist(), dp.T[0].tolist(), length.tolist()
    merge, other = road.merge_lane, road.main_lanes[-2] if L > 1 else road.merge_lane
    c_merge = (merge - 0.5) * road.lane_width
    c_other = (other - 0.5) * road.lane_width

    def s_eq(i: int, v: float) -> float:  # IDM equilibrium gap (free term negligible)
        return s0r[i] + v * Tr[i]

    x, v = _place_vehicles(u, vt, lr, s_eq, road, max)
    ramp_y = (road.ramp_lane - 0.5) * road.lane_width
    y = [ramp_y] + [c_merge] * 6 + [c_other] * 6
    # virtual leaders: one equilibrium gap ahead of each lane's first vehicle
    vl = np.zeros(L)
    for kk, lane in enumerate(road.main_lanes):
        cy = (lane - 0.5) * road.lane_width
        idx = [i for i in range(1, V) if y[i] == cy]
        if idx:
            first = max(idx, key=lambda i: x[i])
            vl[kk] = x[first] + s_eq(first, v[first]) * rng.uniform(lo, hi)
        else:
            vl[kk] = max(x) + 50.0
    # each vehicle's IDM desired speed is at least 20 % above traffic so leaders bind
    dp = replace(dp, v0=np.maximum(dp.v0, 1.2 * vt))
    noise0 = preset.target.noise_sd * rng.standard_normal(1)
    lane_idx = np.full(V, L - 1)
    lane_idx[7:] = max(L - 2, 0)
    ya = np.array(y)[None]
    return {"x": np.array(x)[None], "y": ya, "v": np.array(v)[None], "length": length[None],
            "width": width[None], "dp": dp, "vl": vl[None], "noise0": noise0,
            "lane_idx": lane_idx[None], "leader0": SCENE_LEADERS[None], "home": ya}


def _init_bounds(lo: float, hi: float, sr0: float, sr1: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Bounds of the 27 initial-condition uniforms of :func:`_sample_one`, in draw order."""
    key = (lo, hi, sr0, sr1)
    got = _BOUNDS.get(key)
    if got is None:
        pairs = [(5.0, 20.0), (sr0, sr1), (0.95, 1.08), (-2.0, 16.0), (0.95, 1.05), (1.2, 2.2)]
        pairs += [(0.95, 1.05), (lo, hi)] * 2 + [(0.95, 1.05), (1.2, 2.4)] * 2 + [(0.0, 10.0)]
        pairs += [(0.95, 1.05), (lo, hi)] * 6
        got = (np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]))
        _BOUNDS[key] = got
    return got


_BOUNDS: dict[tuple[float, ...], tuple[NDArray[np.float64], NDArray[np.float64]]] = {}


def _uniform_is_affine() -> bool:
    """Whether ``rng.uniform(lo, hi)`` equals ``lo + (hi - lo) * rng.random()`` bit for bit here
    (numpy's C routine computes exactly that; a build that fused it into an FMA would differ)."""
    lo = np.tile([0.95, 1.2, -2.0, 5.0, 0.0, 30.0, 0.2, 0.6], 128)
    hi = np.tile([1.05, 2.2, 16.0, 20.0, 2 * np.pi, 60.0, 0.9, 0.95], 128)
    a = np.random.default_rng(12345).uniform(lo, hi)
    return bool(np.array_equal(a, lo + (hi - lo) * np.random.default_rng(12345).random(lo.size)))


_AFFINE_UNIFORM = _uniform_is_affine()

_M32 = 0xFFFFFFFF
_PCG_MULT = (0x2360ED051FC65DA4 << 64) + 0x4385DF649FCCF645
_M128 = (1 << 128) - 1


def _pcg64_states(seeds: NDArray[np.int64]) -> list[tuple[int, int]]:
    """``(state, inc)`` of ``PCG64(SeedSequence(s))`` (``np.random.default_rng(s)``) for every
    non-negative seed ``s`` below ``2**64``, without building the generators.

    Repeats numpy's ``SeedSequence`` (pool of 4 32-bit words mixed from the seed's two 32-bit
    words, ``generate_state(4, uint64)``) over all seeds at once on uint32 arrays (wrapping
    arithmetic, the hash constants do not depend on the data), then PCG64's seeding
    (``pcg_setseq_128_srandom_r``) on Python ints. Guarded by :func:`_fast_seeding_ok`."""
    u = np.asarray(seeds).astype(np.uint64)
    ent = [(u & np.uint64(_M32)).astype(np.uint32), (u >> np.uint64(32)).astype(np.uint32)]
    hc = [0x43B0D7E5]

    def hashmix(val: NDArray[np.uint32]) -> NDArray[np.uint32]:
        val = val ^ np.uint32(hc[0])
        hc[0] = (hc[0] * 0x931E8875) & _M32
        val = val * np.uint32(hc[0])
        return val ^ (val >> np.uint32(16))

    def mix(x: NDArray[np.uint32], y: NDArray[np.uint32]) -> NDArray[np.uint32]:
        r = np.uint32(0xCA01F9DD) * x - np.uint32(0x4973F715) * y
        return r ^ (r >> np.uint32(16))

    zero = np.zeros_like(ent[0])
    pool = [hashmix(ent[i] if i < 2 else zero) for i in range(4)]
    for i_src in range(4):
        for i_dst in range(4):
            if i_src != i_dst:
                pool[i_dst] = mix(pool[i_dst], hashmix(pool[i_src]))
    hb = 0x8B51F9DD
    words = []
    for i in range(8):
        val = pool[i % 4] ^ np.uint32(hb)
        hb = (hb * 0x58F38DED) & _M32
        val = val * np.uint32(hb)
        words.append((val ^ (val >> np.uint32(16))).astype(np.uint64))
    w64 = [(words[2 * k + 1] << np.uint64(32)) | words[2 * k] for k in range(4)]
    out = []
    for v0, v1, v2, v3 in zip(*(w.tolist() for w in w64)):
        initstate, initseq = (v0 << 64) | v1, (v2 << 64) | v3
        inc = ((initseq << 1) | 1) & _M128
        st = (inc * 1) & _M128  # state 0, one step: 0 * mult + inc
        st = ((st + initstate) * _PCG_MULT + inc) & _M128
        out.append((st, inc))
    return out


def _fast_seeding_ok() -> bool:
    """Whether :func:`_pcg64_states` reproduces ``np.random.default_rng`` here (a numpy with
    another seeding would fail this and keep the per-seed generators)."""
    try:
        seeds = np.array([0, 1, 7, 2**31, 2**32 - 1, 2**32, 12345678901234, 2**62 - 1, 2**63 - 1])
        got = _pcg64_states(seeds)
        for s, (st, inc) in zip(seeds.tolist(), got):
            ref = np.random.default_rng(s).bit_generator.state
            if ref["bit_generator"] != "PCG64" or ref["state"] != {"state": st, "inc": inc}:
                return False
        return True
    except Exception:  # pragma: no cover - a numpy without these internals
        return False


_FAST_SEEDING = _fast_seeding_ok()


def _sample_batch(
    preset: DriverPreset, road: RoadGeometry, seeds: NDArray[np.int64], n_steps: int
) -> dict[str, Any]:
    """:func:`_sample_one` for every seed at once (and the innovations ``eps``), bit-identical.

    Each seed's generator produces the same stream as in :func:`_sample_one` and
    :func:`merge_env.sim.drivers.sample_driver_params` (consecutive draws of one kind merged into one
    call, uniforms as ``lo + (hi - lo) * random()``, see :func:`_uniform_is_affine`); the
    arithmetic is then done on ``(B,)`` columns with the same operations as the scalar code.
    """
    V, L, B = N_VEHICLES, len(road.main_lanes), len(seeds)
    h, idm = preset.host, preset.idm
    w = road.lane_width
    merge, other = road.merge_lane, road.main_lanes[-2] if L > 1 else road.merge_lane
    c_merge, c_other = (merge - 0.5) * w, (other - 0.5) * w
    y_row = [(road.ramp_lane - 0.5) * w] + [c_merge] * 6 + [c_other] * 6
    vl_slots = [[i for i in range(1, V) if y_row[i] == (lane - 0.5) * w] for lane in road.main_lanes]
    n_vl = sum(1 for idx in vl_slots if idx)
    nA, nU2, nU3 = 5 * V + 4, 1 + 2 * L, 27 + n_vl
    zA, u1, zc = np.empty((B, nA)), np.empty((B, 3)), np.empty((B, 1))
    u2, zB, u3 = np.empty((B, nU2)), np.empty((B, 2 * V)), np.empty((B, nU3))
    z0 = np.empty((B, 1 + n_steps))
    if _FAST_SEEDING:  # one generator, re-seeded per scenario (same streams as default_rng(s))
        rng = np.random.default_rng(0)
        bg = rng.bit_generator
        st = {"bit_generator": "PCG64", "state": {"state": 0, "inc": 0}, "has_uint32": 0,
              "uinteger": 0}
        rngs = ((rng, bg, st, pair) for pair in _pcg64_states(seeds))
    else:
        rngs = ((np.random.default_rng(s), None, None, None) for s in seeds.tolist())
    for b, (rng, bg, st, pair) in enumerate(rngs):
        if bg is not None:
            st["state"]["state"], st["state"]["inc"] = pair
            bg.state = st
        rng.standard_normal(out=zA[b])
        rng.random(out=u1[b])
        rng.standard_normal(out=zc[b])
        rng.random(out=u2[b])
        rng.standard_normal(out=zB[b])
        rng.random(out=u3[b])
        rng.standard_normal(out=z0[b])
    # driver parameters (sample_driver_params)
    out: dict[str, Any] = {}
    for k, name in enumerate(("v0", "T", "a", "b", "s0")):
        mean, sd, lo, hi = getattr(idm, name)
        out[name] = np.minimum(np.maximum(mean + sd * zA[:, k * V:(k + 1) * V], lo), hi)
    mean, sd, lo, hi = preset.traffic_speed
    traffic = np.minimum(np.maximum(mean + sd * zA[:, 5 * V], lo), hi)

    def lognormal(k: int, median: float, log_sd: float, clip: tuple[float, float]) -> NDArray[np.float64]:
        zz = np.ascontiguousarray(zA[:, 5 * V + 1 + k])
        return np.minimum(np.maximum(median * np.exp(log_sd * zz), clip[0]), clip[1])

    def unif(u: NDArray[np.float64], lo: float, hi: float) -> NDArray[np.float64]:
        return lo + (hi - lo) * u

    wp0, wp1 = preset.wave_period
    dr0, dr1 = h.desired_ratio
    pa0, pa1 = h.patience
    v0 = np.maximum(out.pop("v0"), 1.2 * traffic[:, None])
    dp = DriverParams(
        v0=v0, **out, delta=idm.delta,
        crit_lead=lognormal(0, h.crit_lead_median, h.crit_log_sd, h.crit_range),
        crit_lag=lognormal(1, h.crit_lag_median, h.crit_log_sd, h.crit_range),
        lc_dur=lognormal(2, h.lc_median, h.lc_log_sd, h.lc_range),
        nudge=unif(u1[:, 0], 0.2, h.nudge_max),
        host_desired=traffic * unif(u1[:, 1], dr0, dr1),
        patience=unif(u1[:, 2], pa0, pa1),
        courtesy=preset.target.courtesy_sd * zc[:, 0],
        traffic_speed=traffic,
        wave_period=unif(u2[:, 0], wp0, wp1),
        wave_phase=unif(u2[:, 1:1 + L], 0.0, 2 * np.pi),
        lane_speed=traffic[:, None] * unif(u2[:, 1 + L:], 0.95, 1.05),
    )
    # initial conditions (_sample_one)
    length = np.minimum(np.maximum(4.6 + 0.4 * zB[:, :V], 3.8), 5.6)
    width = np.minimum(np.maximum(1.85 + 0.1 * zB[:, V:], 1.6), 2.1)
    lo, hi = preset.gap_factor
    lows, highs = _init_bounds(lo, hi, *h.speed_ratio)
    u = unif(u3[:, :27], lows, highs).T  # (27, B): row k = the k-th draw of every seed
    vt = traffic
    s0, T = out["s0"], out["T"]
    lr = [length[:, i] for i in range(V)]

    def s_eq(i: int, vi: NDArray[np.float64]) -> NDArray[np.float64]:
        return s0[:, i] + vi * T[:, i]

    x, v = _place_vehicles(u, vt, lr, s_eq, road, np.maximum)
    X, Vv = np.stack(x, axis=1), np.stack(v, axis=1)
    vl = np.zeros((B, L))
    j = 27
    rows = np.arange(B)
    for kk, idx in enumerate(vl_slots):
        if idx:
            first = np.asarray(idx)[np.argmax(X[:, idx], axis=1)]
            vf = Vv[rows, first]
            vl[:, kk] = X[rows, first] + (s0[rows, first] + vf * T[rows, first]) * unif(u3[:, j], lo, hi)
            j += 1
        else:
            vl[:, kk] = X.max(axis=1) + 50.0
    lane_idx = np.full(V, L - 1)
    lane_idx[7:] = max(L - 2, 0)
    Y = np.tile(np.array(y_row), (B, 1))
    return {"x": X, "y": Y, "v": Vv, "length": length, "width": width, "dp": dp, "vl": vl,
            "noise0": preset.target.noise_sd * z0[:, 0], "lane_idx": np.tile(lane_idx, (B, 1)),
            "leader0": np.tile(SCENE_LEADERS, (B, 1)), "home": Y,
            "eps": np.ascontiguousarray(z0[:, 1:])[:, :, None]}


def _cat_params(dps: Sequence[DriverParams]) -> DriverParams:
    first = dps[0]
    kw: dict[str, Any] = {}
    for name in first.__dataclass_fields__:
        val = getattr(first, name)
        kw[name] = np.concatenate([getattr(d, name) for d in dps]) if isinstance(val, np.ndarray) else val
    return DriverParams(**kw)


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
    if _AFFINE_UNIFORM and N_NOISE == 1:
        p = _sample_batch(preset, road, seeds_arr, n_steps)
        scene = SceneState.create(x=p["x"], y=p["y"], v=p["v"], length=p["length"], width=p["width"])
        drv = replace(DriverState.initial(seeds_arr.size), noise=p["noise0"])
        params = SimParams(preset=preset, road=road, dyn=dyn, time=time, drivers=p["dp"],
                           vl_x0=p["vl"], seeds=seeds_arr, home_center=p["home"],
                           lane_idx=p["lane_idx"],
                           leader0=p["leader0"] if len(road.main_lanes) > 1 else None)
        return SimState(scene, drv), params, p["eps"]
    parts, eps = [], np.zeros((seeds_arr.size, n_steps, N_NOISE))
    for b, s in enumerate(seeds_arr):
        rng = np.random.default_rng(int(s))
        parts.append(_sample_one(preset, road, rng))
        if n_steps:
            eps[b] = rng.standard_normal((n_steps, N_NOISE))
    cat = lambda k: np.concatenate([p[k] for p in parts])  # noqa: E731
    scene = SceneState.create(x=cat("x"), y=cat("y"), v=cat("v"), length=cat("length"),
                              width=cat("width"))
    drv = DriverState.initial(seeds_arr.size)
    drv = replace(drv, noise=cat("noise0"))
    params = SimParams(preset=preset, road=road, dyn=dyn, time=time,
                       drivers=_cat_params([p["dp"] for p in parts]), vl_x0=cat("vl"),
                       seeds=seeds_arr, home_center=cat("home"), lane_idx=cat("lane_idx"),
                       leader0=cat("leader0") if len(road.main_lanes) > 1 else None)
    return SimState(scene, drv), params, eps


# ----------------------------------------------------------------------------- host phase
# plain-int copies of the enums (comparing numpy arrays with IntEnum members is slow)
_APPROACH, _SEEK, _CHANGING, _MERGED = (int(m) for m in HostMode)


def geometric_host_mode(scene: SceneState, road: RoadGeometry, prev: NDArray[np.int8]) -> NDArray[np.int8]:
    """Host phase inferred from its position when a policy (not the model) drives it."""
    xh, yh, hwh = scene.x[:, HOST], scene.y[:, HOST], 0.5 * scene.width[:, HOST]
    c6 = float(road.lane_center(road.merge_lane))
    intr = yh - hwh < road.merge_edge - INTRUDE
    mode = np.where(xh < road.gore, _APPROACH, _SEEK)
    mode = np.where(intr, _CHANGING, mode)
    mode = np.where((np.abs(yh - c6) < 0.3) | (prev == _MERGED) & (yh < road.merge_edge),
                    _MERGED, mode)
    return mode.astype(np.int8)


_DRIVER_FIELDS = frozenset(f.name for f in fields(DriverParams))
_PARAM_FIELDS = frozenset(f.name for f in fields(SimParams))


def _param_field(params: SimParams, name: str) -> Any:
    """Parameter ``name`` of ``params``: a :class:`DriverParams` field, else a :class:`SimParams`
    attribute."""
    return getattr(params.drivers, name) if name in _DRIVER_FIELDS else getattr(params, name)


def kernel_args(params: SimParams) -> tuple[Any, ...]:
    """The constant kernel arguments of ``params`` (``pf, pb, pi, pl, om, lanes, consts``, the
    rows in the order of :data:`merge_env.sim.kernels.VEHICLE_PARAMS`, ``SCENARIO_PARAMS``,
    ``INDEX_PARAMS``, ``LANE_PARAMS``; computed once per params object)."""
    cached = params.__dict__.get("_kargs")
    if cached is None:
        B, V = params.home_center.shape
        L = len(params.road.main_lanes)
        f64 = np.float64
        pf = np.stack([np.broadcast_to(np.asarray(_param_field(params, n), f64), (B, V))
                       for n in VEHICLE_PARAMS])
        pb = np.stack([np.asarray(_param_field(params, n), f64).reshape(B) for n in SCENARIO_PARAMS])
        leader0 = np.full((B, V), LEADER_SEARCH) if params.leader0 is None else params.leader0
        index = {"leader0": np.asarray(leader0, np.int64).reshape(B, V),
                 "lane_idx": np.clip(params.lane_idx, 0, L - 1).astype(np.int64).reshape(B, V)}
        pi = np.stack([index[n] for n in INDEX_PARAMS])
        pl = np.stack([np.asarray(_param_field(params, n), f64).reshape(B, L) for n in LANE_PARAMS])
        om = np.ascontiguousarray(np.asarray(params.wave_omega, f64).reshape(B))
        cached = (pf, pb, pi, pl, om, np.ascontiguousarray(params.lane_numbers, f64), kernel_consts(params))
        object.__setattr__(params, "_kargs", cached)
    return cached


def params_from_blocks(params: SimParams, pf: NDArray[np.float64], pb: NDArray[np.float64],
                       pl: NDArray[np.float64], pi: NDArray[np.int64], **extra: Any) -> SimParams:
    """``params`` with its kernel-read parameters taken from the packed blocks of
    :func:`kernel_args` (as views of them); ``extra``: further :class:`DriverParams` or
    :class:`SimParams` fields to set (they win). Derived fields are recomputed."""
    dkw: dict[str, Any] = {}
    pkw: dict[str, Any] = {}
    for names, blk in ((VEHICLE_PARAMS, pf), (SCENARIO_PARAMS, pb), (LANE_PARAMS, pl)):
        for k, name in enumerate(names):
            if name in _DRIVER_FIELDS:
                dkw[name] = blk[k]
            elif name in _PARAM_FIELDS:
                pkw[name] = blk[k]  # else derived (cos_phase0, idm_scale)
    if params.leader0 is not None:
        pkw["leader0"] = pi[INDEX_PARAMS.index("leader0")]
    for name, val in extra.items():
        (dkw if name in _DRIVER_FIELDS else pkw)[name] = val
    return replace(params, drivers=replace(params.drivers, **dkw), **pkw)


def state_blocks(ds: DriverState) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int8]]:
    """The driver state packed for the kernels: ``(dflt, dint, dsmall)`` with the rows of
    :data:`merge_env.sim.kernels.STATE_FLOAT`, ``STATE_INT``, ``STATE_SMALL``."""
    return (np.stack([getattr(ds, n) for n in STATE_FLOAT]).astype(np.float64, copy=False),
            np.stack([getattr(ds, n) for n in STATE_INT]).astype(np.int64, copy=False),
            np.stack([getattr(ds, n) for n in STATE_SMALL]).astype(np.int8, copy=False))


_STATE_ROWS = tuple((n, j, k) for j, names in enumerate((STATE_FLOAT, STATE_INT, STATE_SMALL))
                    for k, n in enumerate(names))


def drivers_from_blocks(dflt: NDArray[np.float64], dint: NDArray[np.int64], dsmall: NDArray[np.int8],
                        forced: NDArray[np.bool_]) -> DriverState:
    """The :class:`DriverState` whose fields are the rows of the packed blocks (views)."""
    blocks = (dflt, dint, dsmall)
    return DriverState(forced=forced, **{n: blocks[j][k] for n, j, k in _STATE_ROWS})


def kernel_consts(params: SimParams) -> NDArray[np.float64]:
    """Packed scalar constants of ``params`` for :mod:`merge_env.sim.kernels` (cached on it)."""
    c = params.__dict__.get("_kconst")
    if c is None:
        c = pack_constants(params, INTRUDE, COOP_DECEL, SIGNAL_SPEED, SIGNAL_TIME)
        object.__setattr__(params, "_kconst", c)
    return c


def _override_pair(mask: Any, values: Any, names: tuple[str, str], B: int, V: int, width: int
                   ) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """An override's mask ``(B, V)`` and values ``(B, V, width)`` as contiguous arrays, checked."""
    m = np.ascontiguousarray(mask, dtype=np.bool_)
    a = np.ascontiguousarray(values, dtype=np.float64)
    if m.shape != (B, V) or a.shape != (B, V, width):
        raise ValueError(f"sim_step.override: expected {names[0]} {(B, V)} and {names[1]} {(B, V, width)}, "
                         f"got {m.shape} and {a.shape}")
    return m, a


def sim_step(
    sim: SimState,
    params: SimParams,
    eps: NDArray[np.float64],
    override: Override | None = None,
    rng: np.random.Generator | None = None,
) -> SimState:
    """One step of the whole scene: driver models, overrides, dynamics, bookkeeping.

    Runs the kernel :func:`merge_env.sim.kernels.sim_step_kernel` (every layout: fixed leaders of
    sampled scenes or, with ``params.leader0`` None, the nearest leader searched each step;
    action and kinematic overrides; actuation noise, drawn here from ``rng`` as
    :func:`merge_env.sim.dynamics.step` draws it).

    Args:
        sim: current state. params: episode constants.
        eps: ``(B, N_NOISE)`` standard-normal innovations for this step.
        override: actions for policy-controlled vehicles and/or kinematics of logged vehicles.
        rng: source of the actuation noise (needed only when ``params.dyn.accel_noise > 0``).

    Returns:
        The next :class:`SimState`.

    Raises:
        ValueError: wrongly shaped ``eps`` or override arrays, a non-finite applied action, or
            actuation noise without ``rng``.
    """
    sc, ds = sim.scene, sim.drivers
    B, V = sc.x.shape
    eps = np.asarray(eps, dtype=np.float64)
    if eps.ndim != 2 or eps.shape[0] != B or eps.shape[1] < 1:
        raise ValueError(f"sim_step.eps: expected shape ({B}, {N_NOISE}), got {eps.shape}")
    pf, pb, pi, pl, om, lanes, const = kernel_args(params)
    if override is not None and override.act_mask is not None:
        mask, act = _override_pair(override.act_mask, override.actions, ("act_mask", "actions"), B, V, 2)
        use, ext = True, bool(mask[:, HOST].all())
    else:
        mask, act, use, ext = _NO_MASK, _NO_ACT, False, False
    if override is not None and override.kin_mask is not None:
        kmask, kin_o = _override_pair(override.kin_mask, override.kin, ("kin_mask", "kin"), B, V, 5)
        use_kin = True
        ext = ext or bool(kmask[:, HOST].all())
    else:
        kmask, kin_o, use_kin = _NO_MASK, _NO_KIN, False
    noise_sd = params.dyn.accel_noise
    if noise_sd > 0:
        if rng is None:
            raise ValueError("step.rng: a Generator is required when accel_noise > 0")
        noise_a, use_noise = noise_sd * rng.standard_normal((B, V)), True
    else:
        noise_a, use_noise = _NO_NOISE, False
    # phase of the virtual leaders' stop-and-go wave: numpy's sin / cos (see merge_env.sim.kernels)
    ph = params.wave_omega * (sc.t * params.time.dt)[:, None] + params.drivers.wave_phase
    # states made by the kernel carry their packed blocks; others are packed here
    kin = sc.__dict__.get("_blk")
    if kin is None:
        kin = np.stack([sc.x, sc.y, sc.v, sc.a, sc.vy]).astype(np.float64, copy=False)
    dblk = ds.__dict__.get("_blk")
    if dblk is None:
        dblk = state_blocks(ds)
    t_n, kin_n, dflt, dint, dsm, forced, bad = sim_step_kernel(
        KernelState(sc.t, kin, dblk[0], dblk[1], dblk[2], np.asarray(ds.forced, np.bool_)),
        KernelEpisode(sc.length, sc.width, sc.present, pf, pb, pi, lanes, pl, om),
        KernelInputs(np.cos(ph), np.sin(ph), np.ascontiguousarray(eps[:, 0])),
        KernelOverrides(act_mask=mask, act=act, use_act=use, kin_mask=kmask, kin=kin_o, use_kin=use_kin,
                        noise_a=noise_a, use_noise=use_noise, host_external=ext),
        const,
    )
    if bad:
        raise ValueError("step.actions: non-finite (NaN or inf) action")
    x, y, v, a, vy = kin_n
    for arr in (t_n, x, y, v, a, vy):
        arr.setflags(write=False)
    present = sc.present
    if override is not None and override.present is not None:
        present = np.array(override.present, dtype=np.bool_)
        present.setflags(write=False)
    scene = SceneState(t=t_n, x=x, y=y, v=v, a=a, vy=vy, length=sc.length, width=sc.width,
                       present=present)
    object.__setattr__(scene, "_blk", kin_n)
    drivers = drivers_from_blocks(dflt, dint, dsm, forced)
    object.__setattr__(drivers, "_blk", (dflt, dint, dsm))
    return SimState(scene, drivers)


_NO_MASK = np.zeros((1, 1), np.bool_)
_NO_ACT = np.zeros((1, 1, 2))
_NO_KIN = np.zeros((1, 1, 5))
_NO_NOISE = np.zeros((1, 1))


# ----------------------------------------------------------------------------- cases
def _roll(
    sim: SimState, params: SimParams, eps: NDArray[np.float64], max_steps: int, post_steps: int
) -> tuple[NDArray[np.float64], NDArray[np.int64], list[str], list[DriverState], SimState]:
    """Run model-driven scenarios; returns kinematics (B, S+1, V, 4), end step, reason, final."""
    B, V = sim.scene.x.shape
    traj = np.zeros((B, max_steps + 1, V, 4))
    traj[:, 0] = sim.scene.kinematics()
    done = np.zeros(B, bool)
    end = np.full(B, max_steps, np.int64)
    reason = np.array(["no_merge"] * B, dtype=object)
    snap: list[DriverState | None] = [None] * B
    for k in range(max_steps):
        sim = sim_step(sim, params, eps[:, k])
        sc = sim.scene
        kin = sc.__dict__.get("_blk")  # sim_step's packed kinematics (x, y, v, a, vy)
        traj[:, k + 1] = sc.kinematics() if kin is None else kin[:4].transpose(1, 2, 0)
        col, bad = roll_events_kernel(sc.x, sc.y, sc.length, sc.width, sc.present, kernel_consts(params))
        ms = sim.drivers.merge_step
        fin = (ms >= 0) & (sc.t >= ms + post_steps)
        for b in np.flatnonzero(~done & (col | bad | fin)):
            done[b] = True
            end[b] = k + 1
            reason[b] = "collision" if col[b] else ("ramp_end" if bad[b] else "ok")
            snap[b] = sim.drivers.take([b])
        if done.all():
            break
    for b in np.flatnonzero(~done):
        snap[b] = sim.drivers.take([b])
    return traj, end, list(reason), snap, sim  # type: ignore[return-value]


def _track(vid: int, frames: NDArray[np.int64], kin: NDArray[np.float64], length: float,
           width: float, road: RoadGeometry, lane: NDArray[np.int16] | None = None) -> Track:
    if lane is None:
        lane = road.lane_of(kin[:, 0], kin[:, 1]).astype(np.int16)
    else:
        lane = np.ascontiguousarray(lane)
    return Track(vid, frames, kin[:, 0], kin[:, 1], np.maximum(kin[:, 2], 0.0), kin[:, 3], lane,
                 length, width)


def _build_case(
    b: int, traj: NDArray[np.float64], end: int, ds: DriverState, params: SimParams,
    sim0: SimState, preset_name: str, label: str,
) -> tuple[Case | None, str]:
    """The case of scenario ``b`` with its roles chosen by :func:`merge_env.targets.merge_roles`
    (the definition the extractor uses), or ``(None, skip reason)`` when that finds none.
    ``preset_name`` goes in ``meta["preset"]``, ``label`` (:func:`preset_label`) in the case ID."""
    road = params.road
    kin = traj[b, : end + 1]  # (S, V, 4)
    frames = np.arange(end + 1, dtype=np.int64)
    sc = sim0.scene
    lanes = road.lane_of(kin[:, :, 0], kin[:, :, 1]).astype(np.int16)  # (S, V), one call
    merge_frame = int(ds.merge_step[0])
    roles = merge_roles(kin[:, :, 0], kin[:, :, 2], lanes, sc.length[b], HOST, merge_frame,
                        ramp_lanes=(road.ramp_lane,), merge_lane=road.merge_lane, gore=road.gore,
                        dt=params.time.dt)
    if roles.reason is not None:
        return None, roles.reason
    if roles.slack < ROLE_SLACK:
        return None, "ambiguous_target"
    tracks = [
        _track(i, frames, kin[:, i], float(sc.length[b, i]), float(sc.width[b, i]), road,
               lanes[:, i])
        for i in range(sc.n_vehicles)
    ]
    target, front = roles.target, roles.front
    inter = int(ds.interaction_step[0]) if target == TARGET else roles.interaction_start
    inter = merge_frame if inter < 0 or inter > merge_frame else inter
    seed = int(params.seeds[b])
    meta: dict[str, Any] = {
        "seed": seed, "preset": preset_name, "road": road.name,
        "standoff": bool(ds.standoff_steps[0] >= 10), "standoff_steps": int(ds.standoff_steps[0]),
        "decision_changes": int(ds.n_changes[0]), "forced_merge": bool(ds.forced[0]),
        "final_decision": TargetDecision(int(ds.decision[0])).name.lower(),
        "target_slot": int(target), "front_slot": int(front),
    }
    meta.update({f"param_{k}": v for k, v in params.drivers.scenario_dict(b).items()})
    others = tuple(tracks[i] for i in range(sc.n_vehicles) if i not in (HOST, target, front))
    return Case(
        case_id=f"sim/{label}/s{seed}", host=tracks[HOST], target=tracks[target],
        front=tracks[front], merge_frame=merge_frame, interaction_start=inter,
        outcome=roles.outcome, others=others, dt=params.time.dt, source="simulator", meta=meta,
    ), "ok"


def simulate_cases(
    seeds: Sequence[int] | NDArray[np.int64],
    preset: str | DriverPreset = "i80_congested",
    road: RoadGeometry | None = None,
    time: TimeConfig = DEFAULT_TIME,
    batch_size: int = 256,
) -> tuple[list[Case], dict[str, int]]:
    """Simulate one interactive merge per seed, vectorised over scenarios.

    Each scenario depends only on its seed (``simulate_case(s)`` gives the same case as
    ``simulate_cases([s, ...])``). A case keeps the whole episode from the first frame to
    :data:`POST_MERGE` seconds after the merge frame.

    Args:
        seeds: non-negative integer seeds. preset: preset name. road: geometry (default: the
        preset's). time: time config. batch_size: scenarios stepped together.

    Returns:
        ``(cases, counts)``: the successful cases in seed order and a count per outcome reason
        (``"ok"``, ``"no_merge"``, ``"collision"``, ``"ramp_end"``, and the skip reasons of
        :func:`merge_env.targets.merge_roles` for merges without a target by its definition, and
        ``"ambiguous_target"`` for merges whose roles it decides by less than
        :data:`ROLE_SLACK`).
    """
    pr = get_preset(preset)
    label = preset_label(pr)
    seeds_arr = np.asarray(seeds, dtype=np.int64).reshape(-1)
    max_steps = round(MAX_TIME / time.dt)
    post = round(POST_MERGE / time.dt)
    cases: list[Case] = []
    counts = {"ok": 0, "no_merge": 0, "collision": 0, "ramp_end": 0}
    for s0 in range(0, seeds_arr.size, batch_size):
        chunk = seeds_arr[s0 : s0 + batch_size]
        sim0, params, eps = sample_scenarios(chunk, pr, road, time, n_steps=max_steps)
        traj, end, reason, snaps, _ = _roll(sim0, params, eps, max_steps, post)
        for b in range(chunk.size):
            why = reason[b]
            if why == "ok":
                case, why = _build_case(b, traj, int(end[b]), snaps[b], params, sim0, pr.name,
                                        label)
                if case is not None:
                    cases.append(case)
            counts[why] = counts.get(why, 0) + 1
    return cases, counts


def simulate_case(
    seed: int,
    preset: str | DriverPreset = "i80_congested",
    road: RoadGeometry | None = None,
    time: TimeConfig = DEFAULT_TIME,
) -> tuple[Case | None, str]:
    """Simulate one interactive merge: ``(case, "ok")`` or ``(None, reason)``.

    Reasons: ``"no_merge"`` (time limit), ``"collision"`` (two model vehicles collided),
    ``"ramp_end"`` (host left the road / ran out of ramp), or a skip reason of
    :func:`merge_env.targets.merge_roles` (``"no_interaction"`` ...: the merge has no target by
    the extraction definition) or ``"ambiguous_target"``. Deterministic in ``seed``.
    """
    cases, counts = simulate_cases([int(seed)], preset, road, time)
    if cases:
        return cases[0], "ok"
    return None, next(k for k, n in counts.items() if n)


# ----------------------------------------------------------------------------- branching
@dataclass(frozen=True, eq=False)
class BranchResult:
    """Counterfactual roll-outs of ``K`` host plans over ``T`` steps.

    Attributes:
        target: ``(K, T, 4)`` target ``(x, y, v, a)`` at steps 1..T.
        collision: ``(K,)`` bool, any collision involving the host or target.
        min_ttc: ``(K,)`` minimum time to collision between host and target [s] (``inf`` if
            they never close in on each other while laterally overlapping).
        states: ``(K, T, V, 4)`` kinematics of every vehicle.
    """

    target: NDArray[np.float64]
    collision: NDArray[np.bool_]
    min_ttc: NDArray[np.float64]
    states: NDArray[np.float64]


def plan_kinematics(xy: NDArray[np.float64], x_prev: Any, v_prev: Any, y_prev: Any, dt: float) -> NDArray[np.float64]:
    """``(..., 5)`` kinematics ``x, y, v, a, vy`` of a host moved to the plan points ``xy
    (..., 2)`` [m] from ``x_prev, v_prev, y_prev`` by finite differences over ``dt`` [s] (the
    speed is clipped at 0)."""
    x, y = xy[..., 0], xy[..., 1]
    v = np.maximum((x - x_prev) / dt, 0.0)
    a = (v - v_prev) / dt
    return np.stack([x, y, v, a, (y - y_prev) / dt], axis=-1)


def host_override(host_kin: NDArray[np.float64], n_vehicles: int) -> Override:
    """Override placing the host of each scenario at ``host_kin (B, 5)`` (:func:`plan_kinematics`).

    The host's model actions are replaced by the implied (acceleration, lateral speed) too, so
    a host-model state that does not fit a plan-driven host (a lane change it never started)
    cannot produce invalid actions.
    """
    B = host_kin.shape[0]
    mask = np.zeros((B, n_vehicles), bool)
    mask[:, HOST] = True
    kin = np.zeros((B, n_vehicles, 5))
    kin[:, HOST] = host_kin
    return Override(act_mask=mask, actions=kin[..., [3, 4]], kin_mask=mask, kin=kin)


def branch(
    sim: SimState,
    params: SimParams,
    host_plans: NDArray[np.float64],
    rng: np.random.Generator | int | None = None,
    *,
    eps: NDArray[np.float64] | None = None,
) -> BranchResult:
    """Roll out ``K`` candidate host plans from one scene, the others driven by their models.

    The host follows each plan kinematically (speed and acceleration by finite differences);
    every other vehicle, the target included, is driven by its model with the **same** random
    innovations in every branch (drawn once from ``rng``), vectorised over ``K``. Nothing is
    mutated.

    Args:
        sim: a state with batch size 1. params: its constants (batch size 1).
        host_plans: ``(K, T, 2)`` host ``(x, y)`` at steps 1..T [m].
        rng: generator or seed for the innovations (ignored when ``eps`` is given).
        eps: ``(T, N_NOISE)`` the innovations to use, e.g. an episode's own next ``T`` draws,
            so that the branch of the plan the host then follows reproduces the episode.

    The host's model actions are replaced by the plan's implied (acceleration, lateral speed)
    as well as its position, so a host-model state that does not fit a plan-driven host (a
    lane change it never started) cannot produce invalid actions.

    Returns:
        :class:`BranchResult`.

    Raises:
        ValueError: for a batch size other than 1 or a malformed / non-finite plan array.
    """
    plans = np.asarray(host_plans, dtype=np.float64)
    if sim.scene.batch_size != 1:
        raise ValueError(f"branch.sim: expected a single scenario, got batch {sim.scene.batch_size}")
    if plans.ndim != 3 or plans.shape[2] != 2 or plans.shape[0] < 1 or plans.shape[1] < 1:
        raise ValueError(f"branch.host_plans: expected shape (K, T, 2), got {plans.shape}")
    if not np.isfinite(plans).all():
        raise ValueError("branch.host_plans: non-finite value")
    K, T, _ = plans.shape
    if eps is None:
        if rng is None:
            raise ValueError("branch: give rng (a generator or seed) or eps")
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        eps = gen.standard_normal((T, N_NOISE))
    else:
        eps = np.asarray(eps, dtype=np.float64)
        if eps.shape != (T, N_NOISE) or not np.isfinite(eps).all():
            raise ValueError(f"branch.eps: expected finite values of shape ({T}, {N_NOISE}), got {eps.shape}")
    dt = params.time.dt
    st = sim.take(np.zeros(K, np.int64))
    pr = params.take(np.zeros(K, np.int64))
    V = st.scene.n_vehicles
    x_prev, v_prev = st.scene.x[:, HOST], st.scene.v[:, HOST]
    states = np.zeros((K, T, V, 4))
    collided = np.zeros(K, bool)
    min_ttc = np.full(K, np.inf)
    for k in range(T):
        hk = plan_kinematics(plans[:, k], x_prev, v_prev, st.scene.y[:, HOST], dt)
        over = host_override(hk, V)
        st = sim_step(st, pr, np.broadcast_to(eps[k], (K, N_NOISE)), over)
        x_prev, v_prev = hk[:, 0], hk[:, 2]
        sc = st.scene
        states[:, k] = sc.kinematics()
        cm = collisions_of(sc, (HOST, TARGET))
        collided |= cm[:, 0] | cm[:, 1]
        min_ttc = np.minimum(min_ttc, host_target_ttc(sc))
    return BranchResult(states[:, :, TARGET].copy(), collided, min_ttc, states)
