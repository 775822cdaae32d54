"""Fused numba kernels of the simulator's hot loop (bit-identical to the numpy reference).

:func:`sim_step_kernel` is the implementation of :func:`merge_env.sim.simulator.sim_step`: driver
models (fixed leaders of a sampled scene or leaders searched each step, :data:`LEADER_SEARCH`),
action / kinematic overrides, dynamics (the formulas of :func:`merge_env.sim.dynamics.step`,
actuation noise passed in) and the merge / interaction bookkeeping, looping over ``(B, V)``
once. :func:`observe_kernel` and :func:`events_kernel` compute what
the environments need after a step (observations, collision / road events, time to collision and
reward terms) in one pass. :func:`vector_step_kernel` is a whole step of
:class:`merge_env.envs.vector_env.RampMergeVectorEnv` in one call (action checks, the step, autoreset
from a sampled pool into env-owned buffers, events, rewards, observations); the kernels share
row-range helpers (``_step_rows``, ``_events_rows``, ``_outputs_rows``, ``_observe_rows``), so each
formula exists once. :func:`vector_step_kernel_parallel` runs blocks of rows on numba's threads
(opt-in, see :mod:`merge_env.envs.vector_env`).

Every formula repeats the numpy oracle (``tests/merge_env/sim/reference.py``, for the step and
the environments' outputs; the kernels are the only production implementation) operation by operation (same association order, the
``np.maximum`` / ``np.minimum`` NaN semantics, no fused multiply-add: ``@njit`` without
``fastmath``; ``error_model="numpy"``: a division by zero gives inf / NaN as in numpy), so
results are IEEE-identical to the oracle. The ``cos`` / ``sin`` of the virtual leaders'
stop-and-go wave phase are computed by numpy in the caller, since numpy's vectorised ``sin`` /
``cos`` need not round like libm's (the vector env lets the kernel compute them where
:func:`libm_trig_is_numpy` finds them equal).

Scalars are passed packed in one float64 array (indices ``K_*`` below, filled by
:func:`pack_constants`), which keeps the dispatch signature short and the compiled code shared by
every preset. Compiled once per machine (``cache=True``; about 20 s of CPU for all of them on the
2-core development machine, the threaded kernel another ~10 s on first use) and then loaded from
the on-disk cache (about 1 s).
"""

from __future__ import annotations

import math
import types
from typing import Any

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

__all__ = [
    "EVENTS",
    "LEADER_SEARCH",
    "N_CONST",
    "N_REWARD_TERMS",
    "N_REWARD_WEIGHTS",
    "REWARD_TERMS",
    "SYNC_BLEND",
    "aux_free_weight",
    "bodies_overlap",
    "event_code",
    "event_codes",
    "events_kernel",
    "floor_bounds",
    "host_in_merge_lane",
    "libm_trig_is_numpy",
    "observe_kernel",
    "overlap_matrix",
    "pack_constants",
    "pair_ttc",
    "pair_ttc_rows",
    "quintic",
    "ramp_width",
    "reward_row",
    "reward_rows",
    "road_flag_rows",
    "road_flags",
    "roll_events_kernel",
    "seek_headway_factor",
    "sim_step_kernel",
    "vector_outputs_kernel",
    "vector_reset_kernel",
    "vector_step_kernel",
    "vector_step_kernel_parallel",
]

# ---------------------------------------------------------------- the kernel interface
# Everything the kernels read is declared here once; packing (merge_env.sim.simulator.kernel_args,
# pack_constants, the vector env's pools and buffers) and unpacking (the vector env's snapshots)
# iterate these lists. A new driver parameter: a field of DriverParams (or SimParams), its
# sampler, its name in one list below, and a row index where the kernel reads it.
VEHICLE_PARAMS = ("v0", "T", "a", "b", "s0", "home_center", "idm_scale")
"""Rows of ``pf (n, B, V)`` float64: per-vehicle parameters (a :class:`DriverParams` field,
else a :class:`SimParams` field; ``idm_scale`` = ``2 sqrt(a b)`` is derived by
:class:`SimParams`)."""
SCENARIO_PARAMS = ("crit_lead", "crit_lag", "lc_dur", "nudge", "host_desired", "patience", "courtesy")
"""Rows of ``pb (n, B)`` float64: per-scenario driver parameters (:class:`DriverParams`)."""
LANE_PARAMS = ("vl_x0", "lane_speed", "cos_phase0")
"""Rows of ``pl (n, B, L)`` float64: per-main-lane parameters (``cos_phase0`` is derived by
:class:`SimParams` from ``wave_phase``)."""
INDEX_PARAMS = ("leader0", "lane_idx")
"""Rows of ``pi (n, B, V)`` int64: fixed leader slot (-1: virtual leader, :data:`LEADER_SEARCH`:
the nearest vehicle ahead in the follower's lane, searched every step) and clipped lane index."""
LEADER_SEARCH = -3
"""``leader0`` entry of a vehicle without a fixed leader (any lane layout, e.g. a replayed log):
its leader is the nearest present vehicle ahead whose body reaches into its lane, or the lane's
virtual leader if nearer (:func:`_nearest_leader`)."""
KIN_FIELDS = ("x", "y", "v", "a", "vy")
"""Rows of ``kin (5, B, V)`` float64 (:class:`merge_env.sim.state.SceneState`)."""
STATE_FLOAT = ("lc_t0", "lc_y0", "lc_dur", "noise")
"""Rows of ``dflt (n, B)`` float64 (:class:`merge_env.sim.state.DriverState`)."""
STATE_INT = ("n_changes", "pass_steps", "standoff_steps", "interaction_step", "merge_step")
"""Rows of ``dint (n, B)`` int64 (:class:`merge_env.sim.state.DriverState`)."""
STATE_SMALL = ("host_mode", "decision")
"""Rows of ``dsmall (n, B)`` int8 (:class:`merge_env.sim.state.DriverState`; ``forced`` is its
own ``(B,)`` bool array)."""

P_V0, P_T, P_A, P_B, P_S0, P_HOME, P_SCALE = (
    VEHICLE_PARAMS.index(n) for n in ("v0", "T", "a", "b", "s0", "home_center", "idm_scale"))
S_CRIT_LEAD, S_CRIT_LAG, S_LC_DUR, S_NUDGE, S_HOST_DESIRED, S_PATIENCE, S_COURTESY = (
    SCENARIO_PARAMS.index(n)
    for n in ("crit_lead", "crit_lag", "lc_dur", "nudge", "host_desired", "patience", "courtesy"))
L_VL_X0, L_SPEED, L_COS0 = (LANE_PARAMS.index(n) for n in ("vl_x0", "lane_speed", "cos_phase0"))
I_LEADER, I_LANE = (INDEX_PARAMS.index(n) for n in ("leader0", "lane_idx"))
D_LC_T0, D_LC_Y0, D_LC_DUR, D_NOISE = (STATE_FLOAT.index(n) for n in ("lc_t0", "lc_y0", "lc_dur", "noise"))
D_N_CHANGES, D_PASS, D_STANDOFF, D_INTERACTION, D_MERGE = (
    STATE_INT.index(n) for n in ("n_changes", "pass_steps", "standoff_steps", "interaction_step", "merge_step"))
D_MODE, D_DECISION = (STATE_SMALL.index(n) for n in ("host_mode", "decision"))

CONSTANTS = (
    ("dt", "time.dt"),  # driver-model step [s]
    ("ddt", "dyn.dt"),  # dynamics step [s]
    ("w", "road.lane_width"),  # [m]
    ("merge", "road.merge_lane"),  # merge lane number (float)
    ("gore", "road.gore"),
    ("ramp_end", "road.ramp_end"),
    ("stop_x", "stop_x"),
    ("ramp_c", "ramp_center"),  # ramp lane centre [m]
    ("merge_c", "merge_center"),  # merge lane centre [m]
    ("merge_edge", "road.merge_edge"),
    ("noise_gain", "noise_gain"),
    ("delta", "drivers.delta"),
    ("bias", "preset.target.bias"),
    ("cgap", "preset.target.c_gap"),
    ("cdv", "preset.target.c_dv"),
    ("curg", "preset.target.c_urgency"),
    ("cnudge", "preset.target.c_nudge"),
    ("cstand", "preset.target.c_standoff"),
    ("rho", "preset.target.noise_rho"),
    ("enter", "preset.target.enter"),
    ("switch", "preset.target.switch"),
    ("urange", "preset.target.urgency_range"),
    ("igap", "preset.target.interact_gap"),
    ("phead", "preset.target.pass_headway"),
    ("pgain", "preset.target.pass_speed_gain"),
    ("ygap", "preset.target.yield_gap"),
    ("minsp", "preset.host.min_space"),
    ("nspeed", "preset.host.nudge_speed"),
    ("ftime", "preset.host.forced_time"),
    ("fmargin", "preset.host.forced_margin"),
    ("ffactor", "preset.host.forced_factor"),
    ("sdec", "preset.host.safe_decel"),
    ("sdecf", "preset.host.safe_decel_forced"),
    ("amin", "dyn.a_min"),
    ("amax", "dyn.a_max"),
    ("jerk", "dyn.jerk_max"),
    ("vymax", "dyn.vy_max"),
    ("aymax", "dyn.ay_max"),
    ("intrude", "=intrude"),  # an argument of pack_constants
    ("coop", "=coop_decel"),  # an argument of pack_constants
    ("taper_end", "road.taper_end"),
    ("left_edge", "road.left_edge"),
    ("horizon", "time.horizon_steps"),  # (float)
    ("amp", "preset.stop_and_go"),  # relative stop-and-go amplitude of the virtual leaders
    ("seek_head", "preset.host.seek_headway"),  # squeezing host's headway factor
    ("seek_dv", "preset.host.seek_speed_gain"),  # [m/s]
    ("relax", "preset.host.relax_time"),  # [s]
    ("yhead", "preset.target.yield_headway"),  # yielding follower's headway factor
    ("merge_y_lo", "=merge_y_lo"),  # merge lane by position: merge_y_lo <= y < merge_y_hi [m]
    ("merge_y_hi", "=merge_y_hi"),  # (floor_bounds of road.lane_width, road.merge_lane - 1)
    ("sig_v", "=signal_speed"),  # lateral speed of a host's lane change seen by followers [m/s]
    ("sig_t", "=signal_time"),  # how far ahead followers project it [s] (host_in_merge_lane)
    ("sync_dist", "preset.host.sync_distance"),  # [m] issue 24: aux-lane free driving (0: off)
    ("aux_dv", "preset.host.aux_speed_gain"),  # [m/s] its speed above the chosen lead
)
"""The packed scalar constants ``c (N_CONST,)``: ``(name, source)`` in index order; the source
is an attribute path on :class:`merge_env.sim.simulator.SimParams` or ``=name``, an argument of
:func:`pack_constants` or a value it derives (``merge_y_lo``, ``merge_y_hi``). ``K_<NAME>`` is the index of each (the kernels read ``c[K_<NAME>]``)."""
_K = [name for name, _ in CONSTANTS]
(K_DT, K_DDT, K_W, K_MERGE, K_GORE, K_RAMP_END, K_STOP_X, K_RAMP_C, K_MERGE_C, K_MERGE_EDGE,
 K_NOISE_GAIN, K_DELTA, K_BIAS, K_CGAP, K_CDV, K_CURG, K_CNUDGE, K_CSTAND, K_RHO, K_ENTER,
 K_SWITCH, K_URANGE, K_IGAP, K_PHEAD, K_PGAIN, K_YGAP, K_MINSP, K_NSPEED, K_FTIME, K_FMARGIN,
 K_FFACTOR, K_SDEC, K_SDECF, K_AMIN, K_AMAX, K_JERK, K_VYMAX, K_AYMAX, K_INTRUDE, K_COOP,
 K_TAPER_END, K_LEFT_EDGE, K_HORIZON, K_AMP, K_SEEK_HEAD, K_SEEK_DV, K_RELAX,
 K_YHEAD, K_MERGE_Y_LO, K_MERGE_Y_HI, K_SIG_V, K_SIG_T, K_SYNC_DIST, K_AUX_DV) = (
    _K.index(n) for n in _K)
N_CONST = len(CONSTANTS)
if any(globals().get(f"K_{n.upper()}") != k for k, n in enumerate(_K)):  # pragma: no cover
    raise ImportError("merge_env.sim.kernels: the K_* indices do not match CONSTANTS")

# plain-int copies of the enums (merge_env.sim.state)
_APPROACH, _SEEK, _CHANGING, _MERGED = 0, 1, 2, 3
_UNDECIDED, _YIELD, _PASS = 0, 1, 2


def floor_bounds(w: float, k: float) -> tuple[float, float]:
    """The doubles ``(lo, hi)`` with ``math.floor(y / w) == k`` exactly when ``lo <= y < hi``,
    for every double ``y`` (``w`` finite and positive, ``k`` a small integer; NaN and infinite
    ``y`` fail both sides).

    Correctly rounded division is monotonic in ``y``, so ``{y : y / w >= q}`` is ``[first(q),
    inf)`` for the smallest double ``first(q)`` it holds for, found by stepping from ``q * w``
    one ulp at a time. The kernels test a vehicle's lane this way (two compares instead of a
    division, the same answer as ``floor(y / w) + 1 == lane`` of the numpy path)."""
    if not (math.isfinite(w) and w > 0 and float(k).is_integer()):
        raise ValueError(f"floor_bounds: need a finite w > 0 and an integer k, got {w!r}, {k!r}")

    def first(q: float) -> float:
        y = q * w
        while y / w >= q:
            y = math.nextafter(y, -math.inf)
        while y / w < q:
            y = math.nextafter(y, math.inf)
        return y

    return first(float(k)), first(float(k) + 1.0)


def pack_constants(params: Any, intrude: float, coop_decel: float, signal_speed: float,
                   signal_time: float) -> NDArray[np.float64]:
    """``(N_CONST,)`` float64 scalars of a :class:`merge_env.sim.simulator.SimParams` for the
    kernels, in the order of :data:`CONSTANTS` (``intrude`` [m], ``coop_decel`` [m/s^2],
    ``signal_speed`` [m/s] and ``signal_time`` [s]: the model constants of
    :mod:`merge_env.sim.simulator`)."""
    road = params.road
    lo, hi = floor_bounds(road.lane_width, road.merge_lane - 1)
    args = {"intrude": intrude, "coop_decel": coop_decel, "merge_y_lo": lo, "merge_y_hi": hi,
            "signal_speed": signal_speed, "signal_time": signal_time}
    c = np.zeros(N_CONST)
    for k, (_, src) in enumerate(CONSTANTS):
        if src.startswith("="):
            c[k] = args[src[1:]]
            continue
        val: Any = params
        for part in src.split("."):
            val = getattr(val, part)
        c[k] = val
    return c


# ---------------------------------------------------------------- scalar helpers
@njit(cache=True, error_model="numpy")
def _mx(a: float, b: float) -> float:
    """``np.maximum`` of two scalars (NaN propagates)."""
    if a != a:
        return a
    return a if a >= b else b


@njit(cache=True, error_model="numpy")
def _mn(a: float, b: float) -> float:
    """``np.minimum`` of two scalars (NaN propagates)."""
    if a != a:
        return a
    return a if a <= b else b


@njit(cache=True, error_model="numpy")
def _idm(v: float, gap: float, dv: float, v0: float, T: float, a: float, b: float, s0: float,
         delta: float) -> float:
    """:func:`merge_env.sim.drivers.idm_accel` for scalars (same operation order)."""
    return _idm_scaled(v, gap, dv, v0, T, a, 2.0 * math.sqrt(a * b), s0, delta)


@njit(cache=True, error_model="numpy")
def _idm_scaled(v: float, gap: float, dv: float, v0: float, T: float, a: float, scale: float,
                s0: float, delta: float) -> float:
    """:func:`_idm` given ``scale = 2 sqrt(a b)`` (a vehicle's own parameters: the packed
    ``idm_scale`` row, computed once per episode instead of a square root per call)."""
    s_star = s0 + _mx(0.0, v * T + v * dv / scale)
    q = s_star / _mx(gap, 0.1)
    r = v / v0
    if delta == 4.0:
        r = r * r
        free = r * r
    else:
        free = r**delta
    return a * (1.0 - free - q * q)


@njit(cache=True, error_model="numpy", inline="always")
def _idm_row(v, gap, dv, v0, T, a, scale, s0, delta, out):
    """``out[i] = _idm_scaled(...)`` of slots ``1 <= i < V`` of one scenario's rows: a loop
    without branches over contiguous arrays, which LLVM vectorises (the usual ``delta = 4``
    as a constant, so that no lane calls ``pow``)."""
    if delta == 4.0:
        for i in range(1, v.shape[0]):
            out[i] = _idm_scaled(v[i], gap[i], dv[i], v0[i], T[i], a[i], scale[i], s0[i], 4.0)
    else:
        for i in range(1, v.shape[0]):
            out[i] = _idm_scaled(v[i], gap[i], dv[i], v0[i], T[i], a[i], scale[i], s0[i], delta)


@njit(cache=True, error_model="numpy", inline="always")
def _nearest_leader(b, i, x, y, v, length, width, present, over, lanes, vlx, vlv, c):
    """Leader gap [m] and speed [m/s] of follower ``i`` of scenario ``b`` without a fixed leader:
    the nearest present vehicle ahead whose body reaches into the follower's lane (band
    ``floor(y / w) + 1`` less ``intrude`` at each side; a host with ``over``,
    :func:`host_in_merge_lane`, counts in the merge lane), else vehicle 0's speed at an infinite gap; the lane's virtual leader (``vlx, vlv``)
    where nearer."""
    w, intrude = c[K_W], c[K_INTRUDE]
    xi = x[b, i]
    fl = math.floor(y[b, i] / w) + 1.0
    lo = (fl - 1.0) * w + intrude
    hi = fl * w - intrude
    in_merge = fl == c[K_MERGE]
    best = np.inf
    jb = 0
    for j in range(x.shape[1]):
        if j == i or not present[b, j] or not x[b, j] > xi:
            continue
        hw = 0.5 * width[b, j]
        occ = (y[b, j] + hw) > lo and (y[b, j] - hw) < hi
        if j == 0 and over and in_merge:
            occ = True
        if occ:
            g = (x[b, j] - length[b, j]) - xi
            if g < best:
                best, jb = g, j
    gap, vl = best, v[b, jb]
    li = fl - lanes[0]
    if li >= 0.0 and li < lanes.shape[0]:
        g_vl = vlx[int(li)] - xi
        if g_vl < gap:
            gap, vl = g_vl, vlv[int(li)]
    return gap, vl


@njit(cache=True, error_model="numpy", inline="always")
def ramp_width(x, lane_width, ramp_end, taper_end):
    """:meth:`merge_env.road.RoadGeometry.ramp_width` for a scalar [m]: the full lane width up
    to ``ramp_end``, a linear taper to 0 at ``taper_end``."""
    taper = max(taper_end - ramp_end, 1e-9)
    frac = _mn(_mx((taper_end - x) / taper, 0.0), 1.0)
    return lane_width * frac


@njit(cache=True, error_model="numpy")
def _ramp_width(x: float, c: NDArray[np.float64]) -> float:
    """:func:`ramp_width` with the road of the packed constants ``c``."""
    return ramp_width(x, c[K_W], c[K_RAMP_END], c[K_TAPER_END])


@njit(cache=True, error_model="numpy", inline="always")
def bodies_overlap(xi, yi, li, wi, xj, yj, lj, wj):
    """Whether the bodies ``[x - length, x] x [y - width / 2, y + width / 2]`` of vehicles ``i``
    and ``j`` overlap (touching edges do not count): the one collision test of every caller
    (the kernels, :mod:`merge_env.sim.dynamics`). Without branches (``&``)."""
    return (xi > xj - lj) & (xi - li < xj) & (abs(yi - yj) < 0.5 * wi + 0.5 * wj)


@njit(cache=True, error_model="numpy", inline="always")
def road_flags(y, width, ramp_w, merge_edge, left_edge):
    """``(off_road, ramp_end)`` of a body of ``width`` at lateral position ``y`` where the ramp
    lane is ``ramp_w`` wide: the body is laterally outside the road (left of ``left_edge`` or
    right of the ramp's right edge, 1e-9 m tolerance); the reference point is in the ramp lane
    where the ramp has become narrower than the body."""
    half = width / 2.0
    right = _mx(merge_edge + ramp_w, merge_edge)
    on = ((y - half) >= left_edge - 1e-9) and ((y + half) <= right + 1e-9)
    return not on, (y >= merge_edge) and (ramp_w < width)


@njit(cache=True, error_model="numpy")
def overlap_matrix(x, y, length, width, present):
    """``(B, V, V)`` bool :func:`bodies_overlap` of every pair of present vehicles (diagonal
    False) of ``(B, V)`` scene arrays."""
    B, V = x.shape
    m = np.zeros((B, V, V), np.bool_)
    for b in range(B):
        for i in range(V):
            if not present[b, i]:
                continue
            for j in range(V):
                if j != i and present[b, j]:
                    m[b, i, j] = bodies_overlap(x[b, i], y[b, i], length[b, i], width[b, i],
                                                x[b, j], y[b, j], length[b, j], width[b, j])
    return m


@njit(cache=True, error_model="numpy")
def road_flag_rows(x, y, width, present, lane_width, ramp_end, taper_end, merge_edge, left_edge):
    """:func:`road_flags` of ``(B, V)`` scene arrays: ``(off_road, ramp_end)``, both ``(B, V)``
    bool (False for absent vehicles)."""
    B, V = x.shape
    off = np.zeros((B, V), np.bool_)
    rend = np.zeros((B, V), np.bool_)
    for b in range(B):
        for i in range(V):
            if present[b, i]:
                off[b, i], rend[b, i] = road_flags(y[b, i], width[b, i],
                                                   ramp_width(x[b, i], lane_width, ramp_end, taper_end),
                                                   merge_edge, left_edge)
    return off, rend


# ---------------------------------------------------------------- formulas shared with array code
# Written once here and used by the kernels and by the array code of the simulator, the envs, the
# closed loop and the oracles: those call the compiled functions (or, for :func:`quintic`, the
# plain-Python source on arrays). They live in this file because numba's
# on-disk cache is invalidated only by changes to the file of the function compiled.
EVENTS = ("", "collision", "off_road", "ramp_end", "merged")
"""Event names by integer code (:func:`event_code`)."""

REWARD_TERMS = ("progress", "comfort", "lateral", "merge", "headway", "collision", "off_road", "time",
                "no_merge")
"""Names of the reward terms, in the order of :func:`reward_row`."""

N_REWARD_TERMS = 9
"""Number of reward terms (``len(REWARD_TERMS)``: the rows of the kernels' term arrays)."""

N_REWARD_WEIGHTS = 10
"""Length of a packed reward-weight vector (:meth:`merge_env.envs.rewards.RewardWeights.packed`)."""


def quintic(t: Any) -> Any:
    """Minimum-jerk blend ``10 t^3 - 15 t^4 + 6 t^5`` of ``t`` in ``[0, 1]`` (no clipping;
    plain arithmetic, so the same source serves numpy arrays and, compiled, the kernels)."""
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


_quintic = njit(cache=True, error_model="numpy", inline="always")(quintic)


def seek_headway_factor(seek_headway: Any, since: Any, relax_time: Any) -> Any:
    """Factor on the host's time headway: ``seek_headway`` while it seeks and changes lane
    (``since`` = 0), relaxing toward 1 after the merge like ``1 - (1 - seek_headway) /
    (1 + since / relax_time)`` (``since``: time since the merge frame [s]; a rational relaxation,
    no ``exp``, so the numpy and numba paths round alike). Plain arithmetic: the same source
    serves numpy arrays and, compiled, the kernels."""
    return 1.0 - (1.0 - seek_headway) / (1.0 + since / relax_time)


_seek_headway_factor = njit(cache=True, error_model="numpy", inline="always")(seek_headway_factor)

SYNC_BLEND = 20.0
"""Length of road over which a seeking host's free auxiliary-lane driving hands over to
synchronising with its chosen gap [m] (:func:`aux_free_weight`; issue 24, a modelling choice)."""


def aux_free_weight(d_end: Any, sync_distance: Any) -> Any:
    """Weight in ``[0, 1]`` of free auxiliary-lane driving of a seeking host (issue 24): 1 while
    its distance to the ramp end ``d_end`` [m] exceeds ``sync_distance + SYNC_BLEND`` [m], 0
    within ``sync_distance``, linear between. The host then drives its own speed relative to the
    lane (``HostModel.aux_speed_gain`` above its chosen lead, capped by its desired speed) and
    only synchronises with the gap it will take (lead tracking and ramp-end anticipation) within
    ``sync_distance`` of the end. Plain arithmetic on scalars or arrays (numpy and, compiled, the
    kernels)."""
    return np.minimum(np.maximum((d_end - sync_distance) / SYNC_BLEND, 0.0), 1.0)


_aux_free_weight = njit(cache=True, error_model="numpy", inline="always")(aux_free_weight)


def host_in_merge_lane(y_edge: Any, vy: Any, merge_edge: Any, signal_speed: Any, signal_time: Any) -> Any:
    """Whether the host counts as a vehicle of the merge lane for the merge lane's followers
    (they follow its rear when it is ahead of them): its body reaches over the merge line by any
    amount, in any phase (``y_edge = y - width / 2 < merge_edge`` [m]), or it moves toward the
    line faster than ``signal_speed`` [m/s] (a lane change, not a nudge) and at its lateral
    speed ``vy`` [m/s] (negative: toward the merge lane) reaches it within ``signal_time`` [s].
    A follower so reacts to a host stopped half in its lane and to one that has begun to change
    lanes in front of it, not only once the host has intruded. Plain arithmetic (``&``, ``|``):
    the same source serves numpy arrays and, compiled, the kernels."""
    return (y_edge < merge_edge) | ((vy < -signal_speed) & (y_edge + vy * signal_time < merge_edge))


_host_in_merge_lane = njit(cache=True, error_model="numpy", inline="always")(host_in_merge_lane)


@njit(cache=True, error_model="numpy")
def pair_ttc(xh, yh, vh, lh, wh, xt, yt, vt, lt, wt):
    """Host-target time to collision [s] from their front positions, lateral positions, speeds
    and body sizes: the gap between the bodies over the closing speed while they overlap
    laterally; 0 when the bodies overlap longitudinally, ``inf`` when not closing in or not
    overlapping laterally."""
    if not abs(yh - yt) < 0.5 * (wh + wt):
        return np.inf
    if xh > xt:
        gap = xh - lh - xt
        closing = vt - vh
    else:
        gap = xt - lt - xh
        closing = vh - vt
    if gap <= 0:
        return 0.0
    if closing > 1e-9:
        return gap / _mx(closing, 1e-9)
    return np.inf


@njit(cache=True, error_model="numpy")
def pair_ttc_rows(xh, yh, vh, lh, wh, xt, yt, vt, lt, wt):
    """:func:`pair_ttc` of 1-D arrays (same length; ``(n,)`` float64)."""
    n = xh.shape[0]
    out = np.empty(n)
    for i in range(n):
        out[i] = pair_ttc(xh[i], yh[i], vh[i], lh[i], wh[i], xt[i], yt[i], vt[i], lt[i], wt[i])
    return out


def event_code(collided: Any, off_road: Any, ramp_end: Any, merged: Any) -> int:
    """Episode-ending event by priority (index into :data:`EVENTS`): 1 a collision of host or
    target, 2 the host off the road, 3 the host at the ramp end, 4 the merge completed, else 0.

    Plain Python (cheap to call per step from Python); the kernels use it compiled."""
    if collided:
        return 1
    if off_road:
        return 2
    if ramp_end:
        return 3
    if merged:
        return 4
    return 0


_event_code = njit(cache=True, error_model="numpy", inline="always")(event_code)


@njit(cache=True, error_model="numpy")
def event_codes(collided, off_road, ramp_end, merged):
    """:func:`event_code` of 1-D bool arrays, ``(n,)`` int8."""
    n = collided.shape[0]
    out = np.empty(n, np.int8)
    for i in range(n):
        out[i] = _event_code(collided[i], off_road[i], ramp_end[i], merged[i])
    return out


def reward_row(dx: float, a: float, vy: float, merged_now: bool, ttc: float, collided: bool, bad: bool,
               unmerged_end: bool, is_host: bool, w: Any) -> tuple[float, ...]:
    """One agent's reward terms for one step, in the order of :data:`REWARD_TERMS`, and their
    sum (from 0): ``(progress, comfort, lateral, merge, headway, collision, off_road, time,
    no_merge, total)``.

    ``dx``: distance travelled [m]; ``a``, ``vy``: acceleration [m/s^2] and lateral speed [m/s]
    after the step; ``merged_now``: the host entered the merge lane this step; ``ttc``: host-target
    time to collision [s]; ``collided``: the agent's body overlaps another; ``bad``: the host
    left the road or ran out of ramp; ``unmerged_end``: the episode ends with this step
    (terminated or truncated) and the host never entered the merge lane; ``w``: packed weights
    (``progress, comfort, lateral, merge, headway, headway_ttc, collision, off_road, time,
    no_merge``; an array or a tuple). The lateral, merge, off-road, time and no-merge terms are
    the host's only (0 for the target).

    Plain Python (cheap to call per step from Python on floats); the kernels use it compiled.
    """
    r0 = w[0] * dx
    r1 = w[1] * (a * a)
    r2 = w[2] * (vy * vy) if is_host else 0.0
    r3 = w[3] * (1.0 if merged_now else 0.0) if is_host else 0.0
    r4 = w[4] * (1.0 if ttc < w[5] else 0.0)
    r5 = w[6] * (1.0 if collided else 0.0)
    r6 = w[7] * (1.0 if bad else 0.0) if is_host else 0.0
    r7 = w[8] if is_host else 0.0
    r8 = w[9] * (1.0 if unmerged_end else 0.0) if is_host else 0.0
    return r0, r1, r2, r3, r4, r5, r6, r7, r8, 0.0 + r0 + r1 + r2 + r3 + r4 + r5 + r6 + r7 + r8


_reward_row = njit(cache=True, error_model="numpy", inline="always")(reward_row)


@njit(cache=True, error_model="numpy")
def reward_rows(dx, a, vy, merged_now, ttc, collided, bad, unmerged_end, is_host, w):
    """:func:`reward_row` of 1-D arrays: ``(terms (N_REWARD_TERMS, n), total (n,))``."""
    n = dx.shape[0]
    terms = np.empty((N_REWARD_TERMS, n))
    total = np.empty(n)
    for i in range(n):
        r = _reward_row(dx[i], a[i], vy[i], merged_now[i], ttc[i], collided[i], bad[i], unmerged_end[i],
                        is_host, w)
        for k in range(N_REWARD_TERMS):
            terms[k, i] = r[k]
        total[i] = r[N_REWARD_TERMS]
    return terms, total


# ---------------------------------------------------------------- the step
_NO_SKIP = np.zeros(0, np.bool_)


@njit(cache=True, error_model="numpy")
def _step_rows(lo, hi, skip, t, kin, length, width, present, dflt, dint, dsmall, forced, pf, pb, pi, lanes, pl, om, cph,
              sph, eps, act_mask, act, use_act, kin_mask, kin_over, use_kin, noise_a, use_noise,
              host_ext_all, c, acc, cmd_vy, occ, vlx, vlv, t_n, kin_n, dflt_n, dint_n, dsmall_n,
              forced_n):
    """Scenarios ``lo <= b < hi`` of :func:`sim_step_kernel`, except those with ``skip[b]`` (an
    empty ``skip``: none): reads rows ``b`` of the inputs, writes rows ``b`` of the outputs
    ``t_n ... forced_n`` (scratch ``acc, cmd_vy (V,)``, ``occ, vlx, vlv (L,)``); returns whether
    an applied action was non-finite. Rows are independent of each other."""
    x, y, v, a, vy = kin[0], kin[1], kin[2], kin[3], kin[4]
    lc_t0, lc_y0, lc_dur, noise = dflt[D_LC_T0], dflt[D_LC_Y0], dflt[D_LC_DUR], dflt[D_NOISE]
    n_changes, pass_steps, standoff_steps, interaction_step, merge_step = (
        dint[D_N_CHANGES], dint[D_PASS], dint[D_STANDOFF], dint[D_INTERACTION], dint[D_MERGE])
    host_mode, decision = dsmall[D_MODE], dsmall[D_DECISION]
    p_v0, p_T, p_a, p_b, p_s0, home_center = pf[P_V0], pf[P_T], pf[P_A], pf[P_B], pf[P_S0], pf[P_HOME]
    p_scale = pf[P_SCALE]
    crit_lead, crit_lag, p_lc_dur, p_nudge, host_desired, patience, courtesy = (
        pb[S_CRIT_LEAD], pb[S_CRIT_LAG], pb[S_LC_DUR], pb[S_NUDGE], pb[S_HOST_DESIRED],
        pb[S_PATIENCE], pb[S_COURTESY])
    leader0, vl_idx = pi[I_LEADER], pi[I_LANE]
    V = x.shape[1]
    L = lanes.shape[0]
    dt, ddt, w = c[K_DT], c[K_DDT], c[K_W]
    gore, ramp_end, delta = c[K_GORE], c[K_RAMP_END], c[K_DELTA]
    intrude, inf = c[K_INTRUDE], np.inf
    amp = c[K_AMP]
    y_lo, y_hi = c[K_MERGE_Y_LO], c[K_MERGE_Y_HI]
    gaps = np.empty(V)  # car-following gaps and approach rates of the row
    dvs = np.empty(V)
    x_n, y_n, v_n, a_n, vy_n = kin_n[0], kin_n[1], kin_n[2], kin_n[3], kin_n[4]
    bad = False
    use_skip = skip.shape[0] > 0
    for b in range(lo, hi):
        if use_skip and skip[b]:
            continue
        t_sec = t[b] * dt
        for k in range(L):  # virtual leaders (the numpy oracle's formulas)
            vlx[k] = pl[L_VL_X0, b, k] + pl[L_SPEED, b, k] * (t_sec + amp * (pl[L_COS0, b, k] - cph[b, k]) / om[b])
            vlv[k] = pl[L_SPEED, b, k] * (1.0 + amp * sph[b, k])
        mode = host_mode[b]
        xh, yh, vh, lh = x[b, 0], y[b, 0], v[b, 0], length[b, 0]
        xt, vt, lt = x[b, 1], v[b, 1], length[b, 1]
        # ---- car following behind the fixed leader (or the host reaching into the lane)
        hwh = 0.5 * width[b, 0]
        for k in range(L):
            occ[k] = ((yh + hwh) > (lanes[k] - 1.0) * w + intrude) and ((yh - hwh) < lanes[k] * w - intrude)
        # the host seen in the merge lane: over the line, or changing lanes toward it
        over = _host_in_merge_lane(yh - hwh, vy[b, 0], c[K_MERGE_EDGE], c[K_SIG_V], c[K_SIG_T])
        if over:
            occ[L - 1] = True
        gap_t = inf
        dv_t = 0.0
        acc[0] = 0.0
        for i in range(1, V):
            li = vl_idx[b, i]
            ld = leader0[b, i]
            xi = x[b, i]
            if ld == LEADER_SEARCH:
                g, vl = _nearest_leader(b, i, x, y, v, length, width, present, over, lanes, vlx, vlv, c)
                gaps[i] = g
                dvs[i] = v[b, i] - vl
                continue
            if ld < 0:
                g = vlx[li] - xi
                vl = vlv[li]
            else:
                g = (x[b, ld] - length[b, ld]) - xi
                vl = v[b, ld]
            if occ[li] and xh > xi:
                gh = (xh - lh) - xi
                if gh < g:
                    g = gh
                    vl = vh
            gaps[i] = g
            dvs[i] = v[b, i] - vl
        if V > 1:
            gap_t, dv_t = gaps[1], dvs[1]
        _idm_row(v[b], gaps, dvs, p_v0[b], p_T[b], p_a[b], p_scale[b], p_s0[b], delta, acc)
        # ---- interactive target
        tg = (xh - lh - xt) / _mx(vt, 1.0)
        d_end = ramp_end - xh
        nz = c[K_RHO] * noise[b] + c[K_NOISE_GAIN] * eps[b]
        urg = _mn(_mx(1.0 - d_end / c[K_URANGE], 0.0), 1.0)
        nudge_l = (c[K_RAMP_C] - yh) / w
        standoff = standoff_steps[b] * dt
        u = (c[K_BIAS] + c[K_CGAP] * _mn(_mx(tg, -4.0), 4.0) + c[K_CDV] * (vh - vt)
             + c[K_CURG] * urg + c[K_CNUDGE] * _mn(_mx(nudge_l, 0.0), 1.0)
             + c[K_CSTAND] * _mn(_mx(standoff, 0.0), 10.0) + courtesy[b] + nz)
        not_merged = mode != _MERGED
        passed = xh < xt - lt - 1.0
        active = (xh >= gore) and (abs(tg) < c[K_IGAP]) and not_merged and not passed
        d_old = decision[b]
        dec = d_old
        if active:
            if (d_old == _UNDECIDED and u > c[K_ENTER]) or (d_old == _PASS and u > c[K_SWITCH]):
                dec = _YIELD
            if (d_old == _UNDECIDED and u < -c[K_ENTER]) or (d_old == _YIELD and u < -c[K_SWITCH]):
                dec = _PASS
        if passed and not_merged and d_old != _UNDECIDED:
            dec = _PASS
        if (not not_merged) and (xh - lh > xt):
            dec = _YIELD
        n_ch = n_changes[b]
        if dec != d_old and d_old != _UNDECIDED and dec != _UNDECIDED:
            n_ch += 1
        is_pass, is_yield = dec == _PASS, dec == _YIELD
        T1, a1, b1, s01, v01 = p_T[b, 1], p_a[b, 1], p_b[b, 1], p_s0[b, 1], p_v0[b, 1]
        acc_t = acc[1]
        if is_pass:
            acc_pass = _idm(vt, gap_t, dv_t, v01, T1 * c[K_PHEAD], a1 * c[K_PGAIN], b1, s01, delta)
            acc_t = _mn(acc_pass, acc_t + 1.0)
        since = (t[b] - merge_step[b]) * dt if merge_step[b] >= 0 else 0.0
        if is_yield and (not_merged or (xh - lh > xt and c[K_YHEAD] != 1.0 and xh - lh - xt <= gap_t)):
            T_y = T1 * _seek_headway_factor(c[K_YHEAD], since, c[K_RELAX])
            acc_y = _idm_scaled(vt, xh - lh - xt - c[K_YGAP], vt - vh, v01, T_y, a1, p_scale[b, 1], s01,
                                delta)
            if not_merged:
                acc_t = _mn(acc_t, _mx(acc_y, -3.5))
            else:
                acc_t = _mx(acc_y, -3.5)
        # ---- merging host: merge-lane lead / lag by body centres
        relh = xh - 0.5 * lh
        lead, lead2, lag, lag2 = 0, 0, 0, 0
        ba, ba2, bb, bb2 = inf, inf, inf, inf
        for i in range(1, V):
            yi = y[b, i]  # in the merge lane: floor(yi / w) + 1 == merge (floor_bounds)
            if present[b, i] and yi >= y_lo and yi < y_hi:
                rel = (x[b, i] - 0.5 * length[b, i]) - relh
                if rel > 0:
                    if rel < ba:
                        ba, lead = rel, i
                    if i != 1 and rel < ba2:
                        ba2, lead2 = rel, i
                elif rel <= 0:
                    if -rel < bb:
                        bb, lag = -rel, i
                    if i != 1 and -rel < bb2:
                        bb2, lag2 = -rel, i
        has_lead = ba < inf
        has_lag = bb < inf
        ps = pass_steps[b] + 1 if is_pass else 0
        seeking = mode == _SEEK
        f_old = forced[b]
        if host_ext_all:
            lg = lag if has_lag else 0
            lag_gap = (xh - lh - x[b, lag]) if has_lag else inf
            v_lag = v[b, lag] if has_lag else 0.0
            acc_h = 0.0
            vy_h = 0.0
            lct0, lcy0, lcd, nmode, frc = lc_t0[b], lc_y0[b], lc_dur[b], mode, f_old
        else:
            hT, ha, hs0, hdes = p_T[b, 0], p_a[b, 0], p_s0[b, 0], host_desired[b]
            hsc = p_scale[b, 0]
            a_free = _idm_scaled(vh, inf, 0.0, hdes, hT, ha, hsc, hs0, delta)
            a_end = _idm_scaled(vh, c[K_STOP_X] - xh, vh, hdes, hT, ha, hsc, 0.5, delta)
            drop = has_lag and lag == 1 and is_pass and (ps * dt > patience[b])
            if drop:
                lead = 1
                has_lead = True
                lag = lag2
                has_lag = bb2 < inf
            go = has_lead and lead == 1 and is_yield
            if go:
                lead = lead2
                has_lead = ba2 < inf
                lag = 1
                has_lag = True
            lead_gap = ((x[b, lead] - length[b, lead]) - xh) if has_lead else inf
            lag_gap = (xh - lh - x[b, lag]) if has_lag else inf
            v_lag = v[b, lag] if has_lag else 0.0
            v_ld = v[b, lead] if has_lead else vh
            hTe = hT * _seek_headway_factor(c[K_SEEK_HEAD], since, c[K_RELAX])
            a_idm = _idm_scaled(vh, lead_gap, vh - v_ld, hdes, hTe, ha, hsc, hs0, delta)
            v_des = v_ld + c[K_SEEK_DV] + 0.2 * _mn(_mx(lead_gap - (hs0 + vh * hTe), -8.0), 8.0)
            a_ctrl = _mn(_mx(v_des - vh, -2.5), _mx(ha, 1.5))
            if lead_gap > 0.0:
                a_aim = _mn(_mx(a_idm, -3.0), a_ctrl)
            else:
                a_aim = a_ctrl
            if not has_lead:
                a_aim = a_free
            frc = f_old or (seeking and (d_end < c[K_FTIME] * vh + c[K_FMARGIN]))
            f = c[K_FFACTOR] if frc else 1.0
            lg = lag if has_lag else 0
            a_lag = _idm_scaled(v_lag, lag_gap, v_lag - vh, p_v0[b, lg], p_T[b, lg], p_a[b, lg],
                                p_scale[b, lg], p_s0[b, lg], delta)
            if not has_lag:
                a_lag = 0.0
            minsp = c[K_MINSP]
            safe = -(c[K_SDECF] if frc else c[K_SDEC])
            lag_space = lag_gap + _mn(vh - v_lag, 0.0)
            accept = (
                seeking
                and (lead_gap >= _mx(crit_lead[b] * _mx(vh, 1.0), minsp) * f)
                and (lag_gap >= _mx(crit_lag[b] * _mx(v_lag, 1.0), minsp) * f)
                and (lag_space >= minsp * f)
                and (a_lag >= safe)
                and (a_idm >= safe)
            )
            # a lane change whose space closes before the host is over
            # the line is abandoned
            abort = (mode == _CHANGING and yh >= c[K_MERGE_EDGE]
                     and (lead_gap < minsp * f or lag_space < minsp * f))
            if seeking:
                acc_h = _mn(_mn(a_free, a_end), a_aim)
                # --- issue 24: aux-lane free driving (HostModel.sync_distance; 0 = off) ---
                if c[K_SYNC_DIST] > 0.0:
                    wf = _aux_free_weight(d_end, c[K_SYNC_DIST])
                    a_rel = _mn(_mx(v_ld + c[K_AUX_DV] - vh, -2.5), _mx(ha, 1.5))
                    acc_h = (1.0 - wf) * acc_h + wf * _mn(a_free, a_rel)
                # --- end issue 24 ---
            elif mode == _APPROACH:
                acc_h = _mn(a_free, a_end)
            else:
                acc_h = a_idm
            start = accept or (mode == _CHANGING and math.isnan(lc_t0[b]))
            lct0 = t_sec if start else lc_t0[b]
            lcy0 = yh if start else lc_y0[b]
            dur = _mn(_mx(_mn(p_lc_dur[b] * (0.6 if frc else 1.0),
                              2.0 * _mx(d_end, 0.0) / _mx(vh, 1.0)), 2.0), 10.0)
            lcd = dur if start else lc_dur[b]
            nmode = _CHANGING if accept else (_SEEK if abort else mode)
            y_goal = c[K_MERGE_C]
            tau_next = (t_sec + dt - lct0) / lcd
            changing = nmode == _CHANGING
            if changing:
                prof = _quintic(_mn(_mx(tau_next, 0.0), 1.0))
                vy_h = (lcy0 + (y_goal - lcy0) * prof - yh) / dt
            elif nmode == _SEEK:
                vy_h = _mn(_mx((c[K_RAMP_C] - p_nudge[b] - yh) / dt, -c[K_NSPEED]), c[K_NSPEED])
            else:
                vy_h = 0.0
            if changing and tau_next >= 1.0:
                nmode = _MERGED
            if nmode == _APPROACH and xh >= gore:
                nmode = _SEEK
            if mode == _MERGED:
                vy_h = _mn(_mx((y_goal - yh) / dt, -0.5), 0.5)
        # ---- a cooperative lag (not the target) lets a seeking host in
        if seeking and has_lag and lag != 1 and lag_gap > 0.0:
            a_c = _idm_scaled(v_lag, lag_gap, v_lag - vh, p_v0[b, lg], p_T[b, lg], p_a[b, lg],
                              p_scale[b, lg], p_s0[b, lg], delta)
            acc[lg] = _mn(acc[lg], _mx(a_c, -c[K_COOP]))
        acc[1] = acc_t
        acc[0] = acc_h
        cmd_vy[0] = vy_h
        for i in range(1, V):
            dy = home_center[b, i] - y[b, i]  # in its lane (dy = +-0): dy / dt is dy, no division
            cmd_vy[i] = _mn(_mx(dy / dt if dy != 0.0 else dy, -0.5), 0.5)
        side = seeking and (xh > xt - lt) and (xh - lh < xt)
        # ---- overrides and dynamics
        dj = c[K_JERK] * ddt
        dvy = c[K_AYMAX] * ddt
        amin, amax, vymax = c[K_AMIN], c[K_AMAX], c[K_VYMAX]
        for i in range(V):
            ca, cv = acc[i], cmd_vy[i]
            if use_act and act_mask[b, i]:
                ca, cv = act[b, i, 0], act[b, i, 1]
            if not (math.isfinite(ca) and math.isfinite(cv)):
                bad = True
            if use_noise:  # actuation noise (drawn by the caller: dynamics.step's draw)
                ca = ca + noise_a[b, i]
            ai, vyi, vi, xi = a[b, i], vy[b, i], v[b, i], x[b, i]
            an = _mn(_mx(ca, ai - dj), ai + dj)
            an = _mn(_mx(an, amin), amax)
            vyn = _mn(_mx(cv, vyi - dvy), vyi + dvy)
            vyn = _mn(_mx(vyn, -vymax), vymax)
            vn = vi + an * ddt
            xn = xi + vi * ddt + 0.5 * an * ddt * ddt
            if vn < 0.0:
                xn = xi + vi * vi / _mx(-2.0 * an, 1e-12)
                vn = 0.0
            yn = y[b, i] + vyn * ddt
            if not present[b, i]:
                xn, yn, vn, an, vyn = xi, y[b, i], vi, 0.0, 0.0
            if use_kin and kin_mask[b, i]:
                xn, yn, vn = kin_over[b, i, 0], kin_over[b, i, 1], kin_over[b, i, 2]
                an, vyn = kin_over[b, i, 3], kin_over[b, i, 4]
            x_n[b, i], y_n[b, i], v_n[b, i], a_n[b, i], vy_n[b, i] = xn, yn, vn, an, vyn
        tn = t[b] + 1
        t_n[b] = tn
        # ---- host phase from its position when a policy drives it
        xhn, yhn = x_n[b, 0], y_n[b, 0]
        if (use_act and act_mask[b, 0]) or (use_kin and kin_mask[b, 0]):
            gm = _APPROACH if xhn < gore else _SEEK
            if yhn - hwh < c[K_MERGE_EDGE] - intrude:
                gm = _CHANGING
            if abs(yhn - c[K_MERGE_C]) < 0.3 or (nmode == _MERGED and yhn < c[K_MERGE_EDGE]):
                gm = _MERGED
            nmode = gm
        # ---- bookkeeping on the new state
        ms = merge_step[b]
        if ms < 0 and yhn < c[K_MERGE_EDGE]:
            ms = tn
        tg2 = (xhn - lh - x_n[b, 1]) / _mx(v_n[b, 1], 1.0)
        ist = interaction_step[b]
        if ist < 0 and xhn >= gore and abs(tg2) < c[K_IGAP]:
            ist = tn
        dsmall_n[D_MODE, b], dsmall_n[D_DECISION, b] = nmode, dec
        dflt_n[D_LC_T0, b], dflt_n[D_LC_Y0, b], dflt_n[D_LC_DUR, b], dflt_n[D_NOISE, b] = lct0, lcy0, lcd, nz
        forced_n[b] = frc
        dint_n[D_N_CHANGES, b], dint_n[D_PASS, b] = n_ch, ps
        dint_n[D_STANDOFF, b] = standoff_steps[b] + (1 if side else 0)
        dint_n[D_INTERACTION, b], dint_n[D_MERGE, b] = ist, ms
    return bad


@njit(cache=True, error_model="numpy")
def sim_step_kernel(t, kin, length, width, present, dflt, dint, dsmall, forced, pf, pb, pi, lanes,
                    pl, om, cph, sph, eps, act_mask, act, use_act, kin_mask, kin_over, use_kin,
                    noise_a, use_noise, host_ext_all, c):
    """One step of every scenario (see :func:`merge_env.sim.simulator.sim_step`).

    Args (``B`` scenarios, ``V`` vehicles, ``L`` main lanes):
        t: ``(B,)`` int64 steps since reset. kin: ``(5, B, V)`` ``x, y, v, a, vy`` of the
            :class:`merge_env.sim.state.SceneState`. length, width: ``(B, V)`` [m]. present:
            ``(B, V)`` bool.
        dflt: ``(4, B)`` driver state ``lc_t0, lc_y0, lc_dur, noise``; dint: ``(5, B)`` int64
            ``n_changes, pass_steps, standoff_steps, interaction_step, merge_step``; dsmall:
            ``(2, B)`` int8 ``host_mode, decision``; forced: ``(B,)`` bool
            (:class:`merge_env.sim.state.DriverState`).
        pf: ``(6, B, V)`` IDM ``v0, T, a, b, s0`` and lane-keeping ``home_center``. pb:
            ``(7, B)`` ``crit_lead, crit_lag, lc_dur, nudge, host_desired, patience, courtesy``.
            pi: ``(2, B, V)`` int64 fixed leader slot (-1: virtual) and clipped lane index.
            lanes: ``(L,)`` lane numbers (float). pl: ``(3, B, L)`` virtual leaders'
            ``vl_x0`` [m], ``lane_speed`` [m/s] and ``cos(wave_phase)``; om: ``(B,)`` wave
            angular frequency [rad/s]; cph, sph: ``(B, L)`` cos and sin of the wave phase now
            (numpy's, so that the virtual leaders match the numpy path). eps: ``(B,)`` innovations. act_mask: ``(B, V)`` bool, act:
            ``(B, V, 2)`` overriding actions (used if ``use_act``). kin_mask: ``(B, V)`` bool,
            kin_over: ``(B, V, 5)`` kinematics ``x, y, v, a, vy`` imposed after the step (used if
            ``use_kin``). noise_a: ``(B, V)`` actuation noise [m/s^2] added to the applied
            accelerations (used if ``use_noise``). host_ext_all: every host is externally
            driven (skip the host model).
            c: packed constants (:func:`pack_constants`).

    Returns:
        ``(t, kin, dflt, dint, dsmall, forced, bad)``: the next state in the same layout and
        whether any applied action was non-finite.
    """
    B, V = kin.shape[1], kin.shape[2]
    L = lanes.shape[0]
    t_n = np.empty(B, np.int64)
    kin_n = np.empty((5, B, V))
    dflt_n = np.empty((len(STATE_FLOAT), B))
    dint_n = np.empty((len(STATE_INT), B), np.int64)
    dsmall_n = np.empty((len(STATE_SMALL), B), np.int8)
    forced_n = np.empty(B, np.bool_)
    acc = np.empty(V)
    cmd_vy = np.empty(V)
    occ = np.empty(L, np.bool_)
    vlx = np.empty(L)
    vlv = np.empty(L)
    bad = _step_rows(B - B, B, np.zeros(0, np.bool_), t, kin, length, width, present, dflt, dint, dsmall, forced, pf, pb, pi, lanes,
                     pl, om, cph, sph, eps, act_mask, act, use_act, kin_mask, kin_over, use_kin,
                     noise_a, use_noise, host_ext_all, c, acc, cmd_vy, occ, vlx, vlv, t_n, kin_n, dflt_n, dint_n,
                     dsmall_n, forced_n)
    return t_n, kin_n, dflt_n, dint_n, dsmall_n, forced_n, bad


# ---------------------------------------------------------------- environment outputs
@njit(cache=True, error_model="numpy", inline="always")
def _observe_rows(lo, hi, x, y, v, a, vy, present, ego, other, frac, low, high, c, out):
    """Rows ``lo <= b < hi`` of :func:`observe_kernel` into ``out``."""
    V = x.shape[1]
    row = np.zeros(35)  # each row writes the same entries; the others (neighbours past n) stay 0
    keys = np.empty(4)
    order = np.empty(4, np.int64)
    kall = np.empty(max(V - 3, 0))  # the sort keys of a row
    n = min(4, V - 3) if V > 3 else 0
    for b in range(lo, hi):
        xe, ye, ve, ae = x[b, ego], y[b, ego], v[b, ego], a[b, ego]
        az = ae * 0.0
        row[0] = xe - c[K_RAMP_END]
        row[1] = ye - c[K_MERGE_EDGE]
        row[2] = ve
        row[3] = ae
        row[4] = vy[b, ego]
        for k in range(2):
            s = other if k == 0 else 2
            p = 1.0 if present[b, s] else 0.0
            o = 5 + 5 * k
            row[o] = (x[b, s] - xe) * p
            row[o + 1] = (y[b, s] - ye) * p
            row[o + 2] = (v[b, s] - ve) * p
            row[o + 3] = (a[b, s] - az) * p
            row[o + 4] = p
        if n > 0:
            m = V - 3
            fast = n == 4
            for j in range(m):
                s = j + 3
                key = abs(x[b, s] - xe) if present[b, s] else np.inf
                kall[j] = key
                fast &= key == key
            cnt = 0  # the n first of a stable insertion sort of |dx| (absent: inf), kept alone:
            blocked = False  # a later key enters them only past the n-th (and no NaN dropped)
            for j in range(0 if fast else m):
                s = j + 3
                key = kall[j]
                if cnt == n:
                    if blocked or not (keys[n - 1] > key):  # (NaN: does not enter)
                        blocked = blocked or key != key  # a NaN stops every later key
                        continue
                    pos = n - 1  # the n-th drops out
                else:
                    pos = cnt
                    cnt += 1
                while pos > 0 and keys[pos - 1] > key:
                    keys[pos] = keys[pos - 1]
                    order[pos] = order[pos - 1]
                    pos -= 1
                keys[pos] = key
                order[pos] = s
            if fast:  # no NaN key and n = 4: the same insertions without branches. The kept
                # keys are sorted, so c0 => c1 => c2 => c3 (key j moves left past those greater
                # than it; while filling, j <= i marks slot i as not yet taken, passed alike)
                k0 = k1 = k2 = k3 = np.inf
                o0 = o1 = o2 = o3 = 0
                for j in range(m):
                    q, s = kall[j], j + 3
                    c0, c1 = (k0 > q) | (j <= 0), (k1 > q) | (j <= 1)
                    c2, c3 = (k2 > q) | (j <= 2), (k3 > q) | (j <= 3)
                    k3, o3 = (k2, o2) if c2 else ((q, s) if c3 else (k3, o3))
                    k2, o2 = (k1, o1) if c1 else ((q, s) if c2 else (k2, o2))
                    k1, o1 = (k0, o0) if c0 else ((q, s) if c1 else (k1, o1))
                    k0, o0 = (q, s) if c0 else (k0, o0)
                order[0], order[1], order[2], order[3] = o0, o1, o2, o3
            for j in range(n):
                s = order[j]
                p = 1.0 if present[b, s] else 0.0
                o = 15 + 4 * j
                row[o] = (x[b, s] - xe) * p
                row[o + 1] = (y[b, s] - ye) * p
                row[o + 2] = (v[b, s] - ve) * p
                row[o + 3] = p
        row[31] = xe - c[K_GORE]
        row[32] = _ramp_width(xe, c)
        row[33] = 1.0 if ye < c[K_MERGE_EDGE] else 0.0
        row[34] = frac[b]
        for k in range(35):
            out[b, k] = np.float32(_mn(_mx(row[k], low[k]), high[k]))


@njit(cache=True, error_model="numpy")
def observe_kernel(x, y, v, a, vy, present, ego, other, frac, low, high, c):
    """Observation vectors ``(B, 35)`` float32 of slot ``ego`` (:func:`merge_env.envs.parallel_env.observe`).

    Args:
        x, y, v, a, vy, present: ``(B, V)`` scene arrays. ego / other: slots of the agent and of
        the other agent. frac: ``(B,)`` elapsed fraction of the time limit. low, high: ``(35,)``
        float64 bounds. c: packed constants.
    """
    B = x.shape[0]
    out = np.zeros((B, 35), np.float32)
    _observe_rows(0, B, x, y, v, a, vy, present, ego, other, frac, low, high, c, out)
    return out


@njit(cache=True, error_model="numpy", inline="always")
def _events_rows(lo, hi, skip, x, y, v, length, width, present, c, col, offr, rend, ttc):
    """Rows ``lo <= b < hi`` of :func:`events_kernel` (except ``skip[b]``; empty: none) into
    ``col (B, 2)``, ``offr``, ``rend``, ``ttc`` (``offr`` / ``rend`` untouched for an absent host)."""
    V = x.shape[1]
    me, le = c[K_MERGE_EDGE], c[K_LEFT_EDGE]
    use_skip = skip.shape[0] > 0
    for b in range(lo, hi):
        if use_skip and skip[b]:
            continue
        for k in range(2):
            if not present[b, k]:
                col[b, k] = False
                continue
            xs, ys, ls, ws = x[b, k], y[b, k], length[b, k], width[b, k]
            hit = False
            for j in range(V):  # no branches: & of the tests, | over the others
                hit |= ((j != k) & present[b, j]
                        & bodies_overlap(xs, ys, ls, ws, x[b, j], y[b, j], length[b, j], width[b, j]))
            col[b, k] = hit
        xh, yh, wh = x[b, 0], y[b, 0], width[b, 0]
        if present[b, 0]:
            offr[b], rend[b] = road_flags(yh, wh, _ramp_width(xh, c), me, le)
        ttc[b] = pair_ttc(xh, yh, v[b, 0], length[b, 0], wh, x[b, 1], y[b, 1], v[b, 1],
                          length[b, 1], width[b, 1])


@njit(cache=True, error_model="numpy", inline="always")
def _events_all(x, y, v, length, width, present, c):
    """:func:`_events_rows` of every row into new ``(col (B, 2), offr, rend, ttc)``."""
    B = x.shape[0]
    col = np.zeros((B, 2), np.bool_)
    offr = np.zeros(B, np.bool_)
    rend = np.zeros(B, np.bool_)
    ttc = np.empty(B)
    _events_rows(0, B, _NO_SKIP, x, y, v, length, width, present, c, col, offr, rend, ttc)
    return col, offr, rend, ttc


@njit(cache=True, error_model="numpy")
def events_kernel(x, y, v, length, width, present, c):
    """Per-scenario events after a step: ``(col_host, col_target, off_road, ramp_end, ttc)``.

    ``col_*``: ``(B,)`` bool, the host / target body overlaps any other present vehicle
    (:func:`merge_env.sim.dynamics.collisions_of`); ``off_road`` / ``ramp_end``: ``(B,)`` bool for the
    host (:func:`merge_env.sim.dynamics.off_road`, :func:`merge_env.sim.dynamics.ramp_end_reached`);
    ``ttc``: ``(B,)`` host-target time to collision [s] (:func:`pair_ttc`).
    """
    col, offr, rend, ttc = _events_all(x, y, v, length, width, present, c)
    return col[:, 0].copy(), col[:, 1].copy(), offr, rend, ttc


@njit(cache=True, error_model="numpy")
def roll_events_kernel(x, y, length, width, present, c):
    """Per-scenario ``(any_collision, host_bad)``, both ``(B,)`` bool, for the case generator.

    ``any_collision``: some pair of present bodies overlaps (``collision_matrix(...).any()``);
    ``host_bad``: the host is off the road or ran out of ramp (``off_road | ramp_end_reached``).
    """
    B, V = x.shape
    col = np.zeros(B, np.bool_)
    bad = np.zeros(B, np.bool_)
    me, le = c[K_MERGE_EDGE], c[K_LEFT_EDGE]
    for b in range(B):
        hit = False
        for i in range(V):
            if not present[b, i]:
                continue
            xi, yi, li, wi = x[b, i], y[b, i], length[b, i], width[b, i]
            for j in range(i + 1, V):
                if present[b, j] and bodies_overlap(xi, yi, li, wi, x[b, j], y[b, j], length[b, j], width[b, j]):
                    hit = True
                    break
            if hit:
                break
        col[b] = hit
        if present[b, 0]:
            off, rend = road_flags(y[b, 0], width[b, 0], _ramp_width(x[b, 0], c), me, le)
            bad[b] = off or rend
    return col, bad


@njit(cache=True, error_model="numpy", inline="always")
def _outputs_rows(lo, hi, skip, px, x, a, vy, t, merge_step, max_steps, c, rw, col, offr, rend, ttc,
                  terms, reward, event, term, trunc):
    """Rows ``lo <= b < hi`` of :func:`vector_outputs_kernel` from the events of
    :func:`_events_rows`; rows with ``skip[b]`` (empty: none) get zeros and ``False``."""
    hz = np.int64(c[K_HORIZON])
    use_skip = skip.shape[0] > 0
    for b in range(lo, hi):
        if use_skip and skip[b]:
            for k in range(N_REWARD_TERMS):
                terms[k, b] = 0.0
            reward[b] = 0.0
            event[b] = 0
            term[b] = False
            trunc[b] = False
            continue
        ms = merge_step[b]
        ev = _event_code(col[b, 0] or col[b, 1], offr[b], rend[b], ms >= 0 and t[b] >= ms + hz)
        event[b] = ev
        term[b] = ev > 0
        trunc[b] = (ev == 0) and t[b] >= max_steps
        r = _reward_row(x[b, 0] - px[b, 0], a[b, 0], vy[b, 0], ms == t[b], ttc[b], col[b, 0],
                        offr[b] or rend[b], (term[b] or trunc[b]) and ms < 0, True, rw)
        for k in range(N_REWARD_TERMS):
            terms[k, b] = r[k]
        reward[b] = r[N_REWARD_TERMS]


@njit(cache=True, error_model="numpy")
def vector_outputs_kernel(px, x, y, v, a, vy, length, width, present, t, merge_step, max_steps, c, rw):
    """Host-env outputs of every scenario after a step (:class:`merge_env.envs.vector_env.RampMergeVectorEnv`).

    Args:
        px: ``(B, V)`` positions before the step [m]. x ... present: the new scene. t: ``(B,)``
        steps. merge_step: ``(B,)`` merge step (-1 before). max_steps: truncation limit.
        c: packed constants.

    Returns:
        ``(terms (N_REWARD_TERMS, B), reward (B,), event (B,) int8, terminated (B,), truncated (B,))``: the
        reward terms of :func:`merge_env.envs.parallel_env.reward_terms` for the host (in the order of
        ``REWARD_TERMS``), their sum (same order, from 0), the event code (``vector_env.EVENTS``)
        and the end flags.
    """
    B = x.shape[0]
    col, offr, rend, ttc = _events_all(x, y, v, length, width, present, c)
    terms = np.empty((N_REWARD_TERMS, B))
    reward = np.empty(B)
    event = np.zeros(B, np.int8)
    term = np.zeros(B, np.bool_)
    trunc = np.zeros(B, np.bool_)
    _outputs_rows(0, B, _NO_SKIP, px, x, a, vy, t, merge_step, max_steps, c, rw, col, offr, rend, ttc,
                  terms, reward, event, term, trunc)
    return terms, reward, event, term, trunc


@njit(cache=True, error_model="numpy")
def _vector_check(act, act_lo, act_hi, full):
    """``(code, row)`` of the first bad host action (0: none), then the actions into ``full``."""
    B = act.shape[0]
    for b in range(B):
        if not (math.isfinite(act[b, 0]) and math.isfinite(act[b, 1])):
            return 1, b
    for b in range(B):
        if (act[b, 0] < act_lo[0] or act[b, 1] < act_lo[1] or act[b, 0] > act_hi[0]
                or act[b, 1] > act_hi[1]):
            return 2, b
    for b in range(B):
        full[b, 0, 0] = act[b, 0]
        full[b, 0, 1] = act[b, 1]
    return 0, 0


@njit(cache=True, error_model="numpy")
def _vector_reset(need, src0, t_n, kin_n, dflt_n, dint_n, dsm_n, forced_n, length, width, present,
                  pf, pb, pi, pl, om, ext_f, ext_i, q_t, q_kin, q_dflt, q_dint, q_dsm, q_forced,
                  q_len, q_wid, q_pres, q_pf, q_pb, q_pi, q_pl, q_om, q_ext_f, q_ext_i):
    """Rows ``src0, src0 + 1, ...`` of the pool ``q_*`` into the rows flagged in ``need``."""
    B, V = kin_n.shape[1], kin_n.shape[2]
    L = pl.shape[2]
    j = 0
    for b in range(B):
        if not need[b]:
            continue
        s = src0 + j
        j += 1
        t_n[b] = q_t[s]
        for k in range(5):
            for i in range(V):
                kin_n[k, b, i] = q_kin[k, s, i]
        for k in range(dflt_n.shape[0]):
            dflt_n[k, b] = q_dflt[k, s]
        for k in range(dint_n.shape[0]):
            dint_n[k, b] = q_dint[k, s]
        for k in range(dsm_n.shape[0]):
            dsm_n[k, b] = q_dsm[k, s]
        forced_n[b] = q_forced[s]
        for i in range(V):
            length[b, i], width[b, i], present[b, i] = q_len[s, i], q_wid[s, i], q_pres[s, i]
            for k in range(pf.shape[0]):
                pf[k, b, i] = q_pf[k, s, i]
            for k in range(pi.shape[0]):
                pi[k, b, i] = q_pi[k, s, i]
        for k in range(pb.shape[0]):
            pb[k, b] = q_pb[k, s]
        for k in range(pl.shape[0]):
            for i in range(L):
                pl[k, b, i] = q_pl[k, s, i]
        om[b] = q_om[s]
        for k in range(ext_f.shape[1]):
            ext_f[b, k] = q_ext_f[s, k]
        for k in range(ext_i.shape[1]):
            ext_i[b, k] = q_ext_i[s, k]


@njit(cache=True, error_model="numpy")
def _vector_after(lo, hi, need, px, t_n, kin_n, dint_n, length, width, present, om, ext_f,
                  max_steps, low, high, c, rw, col, offr, rend, ttc, terms, reward, event, term, trunc,
                  obs, ph_n, trig, cph, sph):
    """Rows ``lo <= b < hi`` after the step: events, reward terms, end flags (rows flagged in
    ``need``: zeros), observations and the next wave phase (with ``trig``, also its cosine and
    sine into ``cph``, ``sph``); returns how many rows ended."""
    L = ph_n.shape[1]
    x, y, v, a, vy = kin_n[0], kin_n[1], kin_n[2], kin_n[3], kin_n[4]
    _events_rows(lo, hi, need, x, y, v, length, width, present, c, col, offr, rend, ttc)
    _outputs_rows(lo, hi, need, px, x, a, vy, t_n, dint_n[D_MERGE], max_steps, c, rw, col, offr, rend, ttc,
                  terms, reward, event, term, trunc)
    frac = np.empty(hi)  # rows lo.. used
    n_end = 0
    dt = c[K_DT]
    for b in range(lo, hi):
        frac[b] = t_n[b] / max_steps
        if term[b] or trunc[b]:
            n_end += 1
        for k in range(L):
            ph = om[b] * (t_n[b] * dt) + ext_f[b, 2 + k]
            ph_n[b, k] = ph
            if trig:
                cph[b, k] = math.cos(ph)
                sph[b, k] = math.sin(ph)
    _observe_rows(lo, hi, x, y, v, a, vy, present, 0, 1, frac, low, high, c, obs)
    return n_end


def _vector_step(act, act_lo, act_hi, full, mask, need, src0,
                 t, kin, dflt, dint, dsm, forced, t_n, kin_n, dflt_n, dint_n, dsm_n, forced_n,
                 length, width, present, pf, pb, pi, pl, om, ext_f, ext_i,
                 ro_t, ro_len, ro_wid, ro_pres, q_t, q_kin, q_dflt, q_dint, q_dsm, q_forced, q_len, q_wid, q_pres, q_pf, q_pb,
                 q_pi, q_pl, q_om, q_ext_f, q_ext_i,
                 lanes, cph, sph, eps, ph_n, max_steps, low, high, c, rw, chunk, trig):
    """One step of :class:`merge_env.envs.vector_env.RampMergeVectorEnv` in one call.

    Checks the host actions ``act (B, 2)`` (finite, within ``[act_lo, act_hi]``), steps every
    scenario not flagged in ``need`` from the state ``t ... forced`` into the env-owned buffers
    ``t_n ... forced_n`` (:func:`_step_rows`, host actions through ``full (B, V, 2)`` /
    ``mask``), then (NEXT_STEP autoreset) writes rows ``src0, src0 + 1, ...`` of the sampled pool
    ``q_*`` into the flagged rows, in order: the new state and, in place, the episode arrays
    ``length, width, present``, the packed parameters ``pf, pb, pi, pl, om`` and the extra
    parameters ``ext_f (B, 2 + L)`` (traffic speed, wave period, wave phase) and ``ext_i
    (B, 1 + V)`` (seed, lane index). Computes events, reward terms, end flags (reset rows: zeros
    and ``False``), observations of the new state and the wave phase ``ph_n (B, L)`` of the
    next step (with ``trig``: its cosine and sine, in place into ``cph``, ``sph``; for a libm whose
    ``cos`` / ``sin`` equal numpy's, see :func:`libm_trig_is_numpy`). Nothing is written before
    the checks pass, and nothing but ``t_n ... forced_n``
    before the step is known to have applied only finite actions. ``ro_t, ro_len, ro_wid,
    ro_pres`` are read-only views of ``t, length, width, present`` (so that the step shares the
    compiled :func:`_step_rows` of :func:`sim_step_kernel`, which gets read-only state). Rows are processed in blocks
    of ``chunk`` (in parallel in :func:`vector_step_kernel_parallel`; the values do not depend
    on the blocks).

    Returns:
        ``(code, row, terms (N_REWARD_TERMS, B), reward, event, terminated, truncated, obs (B, 35) float32,
        n_ended)``: ``code`` 0 on success, 1 non-finite action of scenario ``row``, 2 action of
        ``row`` outside the bounds, 3 a non-finite applied (model) action; ``n_ended`` counts the
        scenarios that terminated or were truncated (reset on the next step).
    """
    B, V = kin.shape[1], kin.shape[2]
    L = lanes.shape[0]
    # every entry is written below (restarted rows: zeros) unless a check fails (then unused)
    terms = np.empty((N_REWARD_TERMS, B))
    reward = np.empty(B)
    event = np.empty(B, np.int8)
    term = np.empty(B, np.bool_)
    trunc = np.empty(B, np.bool_)
    obs = np.empty((B, 35), np.float32)
    code, row = _vector_check(act, act_lo, act_hi, full)
    if code:
        return code, row, terms, reward, event, term, trunc, obs, 0
    nch = (B + chunk - 1) // chunk
    bad = np.zeros(nch, np.bool_)
    yes = B > 0  # a run-time bool: the same _step_rows specialisation as sim_step_kernel's
    for ch in prange(nch):
        lo = ch * chunk
        bad[ch] = _step_rows(lo, min(B, lo + chunk), need, ro_t, kin, ro_len, ro_wid, ro_pres,
                             dflt, dint, dsm, forced, pf, pb, pi, lanes, pl, om, cph, sph, eps, mask,
                             full, yes, np.zeros((1, 1), np.bool_), np.zeros((1, 1, 5)), not yes,
                             np.zeros((1, 1)), not yes, yes,
                             c, np.empty(V), np.empty(V),
                             np.empty(L, np.bool_), np.empty(L), np.empty(L), t_n, kin_n, dflt_n,
                             dint_n, dsm_n, forced_n)
    if bad.any():
        return 3, 0, terms, reward, event, term, trunc, obs, 0
    _vector_reset(need, src0, t_n, kin_n, dflt_n, dint_n, dsm_n, forced_n, length, width, present,
                  pf, pb, pi, pl, om, ext_f, ext_i, q_t, q_kin, q_dflt, q_dint, q_dsm, q_forced,
                  q_len, q_wid, q_pres, q_pf, q_pb, q_pi, q_pl, q_om, q_ext_f, q_ext_i)
    col = np.zeros((B, 2), np.bool_)
    offr = np.zeros(B, np.bool_)
    rend = np.zeros(B, np.bool_)
    ttc = np.empty(B)
    ends = np.zeros(nch, np.int64)
    for ch in prange(nch):
        lo = ch * chunk
        ends[ch] = _vector_after(lo, min(B, lo + chunk), need, kin[0], t_n, kin_n, dint_n, length,
                                 width, present, om, ext_f, max_steps, low, high, c, rw, col, offr, rend,
                                 ttc, terms, reward, event, term, trunc, obs, ph_n, trig, cph, sph)
    return 0, 0, terms, reward, event, term, trunc, obs, ends.sum()


vector_reset_kernel = _vector_reset
"""The autoreset writes of :func:`_vector_step` on their own: rows ``src0, src0 + 1, ...`` of the
pool ``q_*`` into the rows flagged in ``need`` of a state and its episode arrays, in place (for
:class:`merge_env.envs.vector_env.RampMergeVectorEnv`'s ``SAME_STEP`` autoreset)."""


def _named(fn: Any, name: str) -> Any:
    """A copy of function ``fn`` called ``name`` (its own entry in numba's on-disk cache, which is
    keyed by the function's name)."""
    f = types.FunctionType(fn.__code__, fn.__globals__, name, fn.__defaults__, fn.__closure__)
    f.__qualname__, f.__doc__, f.__module__ = name, fn.__doc__, fn.__module__
    return f


vector_step_kernel = njit(cache=True, error_model="numpy")(_named(_vector_step, "vector_step_kernel"))
"""Serial :func:`_vector_step` (``prange`` runs as ``range``)."""
vector_step_kernel_parallel = njit(cache=True, error_model="numpy", parallel=True)(
    _named(_vector_step, "vector_step_kernel_parallel"))
"""Threaded :func:`_vector_step`: blocks of rows over numba's threads (compiled on first use)."""


@njit(cache=True, error_model="numpy")
def _libm_trig(x):
    c = np.empty_like(x)
    s = np.empty_like(x)
    for i in range(x.shape[0]):
        c[i] = math.cos(x[i])
        s[i] = math.sin(x[i])
    return c, s


_TRIG_OK: list[bool] = []


def libm_trig_is_numpy() -> bool:
    """Whether the kernels' ``math.cos`` / ``math.sin`` equal ``np.cos`` / ``np.sin`` bit for bit
    on a sample of wave phases (checked once per process; the simulator's reference path uses
    numpy's, which a numpy with its own vectorised float64 ``sin`` / ``cos`` would not match)."""
    if not _TRIG_OK:
        rng = np.random.default_rng(2024)
        x = np.concatenate([rng.uniform(0.0, 2.0 * np.pi, 40000), rng.uniform(0.0, 2000.0, 40000),
                            np.arange(4000) * (np.pi / 256)])
        c, s = _libm_trig(x)
        _TRIG_OK.append(bool(np.array_equal(c, np.cos(x)) and np.array_equal(s, np.sin(x))))
    return _TRIG_OK[0]
