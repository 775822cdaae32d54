"""Fused numba kernels of the simulator's hot loop (bit-identical to the numpy reference).

:func:`sim_step_kernel` is the implementation of :func:`merge_env.sim.simulator.sim_step`: driver
models (fixed leaders of a sampled scene or leaders searched each step, :data:`LEADER_SEARCH`),
action / kinematic overrides, dynamics (the formulas of :func:`merge_env.sim.dynamics.step`,
actuation noise passed in) and the merge / interaction bookkeeping, in the phases below;
:func:`roll_out_kernel` loops it over the steps of a roll-out of host plans (one call for a
branch). :func:`observe_kernel` and :func:`events_kernel` compute what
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

**The driver model, phase by phase.** :func:`sim_step_kernel` runs, for a block of scenario
rows, the phases below in this order (each an ``@njit(inline="always")`` function ``*_rows`` that loops over
the rows and passes its results to the next phases in arrays by row, :func:`phase_buffers`;
the numpy oracle has one function per phase, of the same name without ``_rows``, and
``tests/merge_env/sim/test_kernels.py`` compares them phase by phase). Slot 0 is the host,
slot 1 the target; the fixed numbers are the named model constants below (``MIN_SPEED``,
``YIELD_DECEL``, ...), the calibrated ones preset fields packed into :data:`CONSTANTS`.

0. *Virtual leaders* (:func:`virtual_leaders_rows`): each main lane's first vehicle follows a
   virtual leader standing for the downstream bottleneck, at the lane speed modulated by a
   stop-and-go wave (relative amplitude ``stop_and_go``); its position is the wave's exact
   integral, so position and speed agree.
1. *Leaders and car following* (:func:`leaders_rows`, :func:`car_following_rows`): every vehicle
   follows the IDM behind its fixed leader (the scene's order, or the lane's virtual leader),
   or behind the host where the host's body reaches into its lane band (``intrude`` inside
   either lane line) ahead of it. The host counts in the merge lane once its body is over the
   line by any amount, or while it moves toward the line faster than ``signal_speed`` and
   would reach it within ``signal_time`` (:func:`host_in_merge_lane`): followers react to a
   lane change that has begun, not only once the host has intruded. An inattentive target
   (:func:`target_inattentive`, ``TargetModel.inattentive_share``; none by default) sees the host
   in its lane only once the host's whole body is over the line. Without fixed leaders
   (:data:`LEADER_SEARCH`, a replayed log) the nearest present vehicle ahead whose body reaches
   into the follower's lane is searched each step.
2. *Target decision* (:func:`target_decision_rows`): the interactive target weighs a yield
   utility (logit units: bias, the host's time gap ahead of it clipped to ``+-TG_CLIP``, the
   speed difference, the host's urgency near the ramp end, its nudge toward the line, the
   side-by-side time clipped to ``STANDOFF_CLIP``, the driver's courtesy and an AR(1) noise)
   with hysteresis (``enter`` to decide, ``switch`` to change its mind) while the host is past
   the gore and within ``interact_gap``. A host that fell ``PASS_MARGIN`` behind it has been
   passed; a merged host ahead has been yielded to. Passing, it closes up (shorter headway,
   more acceleration, at most ``pass_accel_gain``, by default ``PASS_ACCEL_GAIN``, above its car
   following, and ``pass_alongside_gain`` more while alongside the host, issue 24); yielding, it
   follows the host's rear with its IDM (braking at most ``YIELD_DECEL``), and with a
   ``yield_headway`` below 1 keeps doing so after the merge, relaxing back to its own headway
   (:func:`seek_headway_factor`).
3. *Host decision and gap acceptance* (:func:`merge_lane_neighbours_rows`,
   :func:`gap_acceptance_rows`): the host's lead and lag in the merge lane are the nearest
   vehicles ahead / behind by body centres. A target that refuses longer than the host's
   ``patience`` is dropped behind (the host aims behind it; with ``drop_speed`` > 0 a passing
   target still alongside is dropped behind at ``drop_speed`` below its speed, issue 24; with
   ``drop_reach`` > 0 only once the target's front is within ``drop_reach`` behind the host's
   rear, issue 24); a
   yielding target slightly ahead is passed in front of. Seeking, the host keeps station one desired gap behind its lead at
   the lead's speed plus ``seek_speed_gain`` (proportional gain ``SEEK_GAIN`` on the gap error
   clipped to ``SEEK_GAP_CLIP``, braking at most ``SEEK_DECEL``), with a squeezed headway
   (``seek_headway``) and jam distance (``seek_jam``, issue 24) that relax after the merge frame. It accepts a gap when the lead and
   lag time gaps exceed its critical gaps, both spaces exceed ``min_space`` (a time gap alone
   is meaningless at crawling speeds), and the new follower's and its own IDM braking stay
   above the safe deceleration (MOBIL-style); near the ramp end (``forced_time``,
   ``forced_margin``) the merge is forced: gaps scaled by ``forced_factor``, a harder safe
   deceleration. A lane change whose space closes before the host is over the line is
   abandoned.
4. *Lane change* (:func:`lane_change_rows`): an accepted lane change follows the quintic
   minimum-jerk profile (:func:`quintic`) from where it started to the merge lane's centre over
   the driver's duration (``FORCED_LC_FACTOR`` of it when forced, at most ``LC_END_FACTOR`` x the
   time to the ramp end, within ``LC_DUR_MIN``-``LC_DUR_MAX``); a seeking host nudges toward the
   line (``nudge``, at most ``nudge_speed``); a merged host settles on the lane centre.
5. *Cooperation and lane keeping* (:func:`cooperation_rows`): the host's lag, if not the target,
   lets a seeking host in by following its rear, braking at most ``coop``; main-lane vehicles
   steer back to their lane centre at most ``KEEP_VY``.
6. *Integration* (:func:`integrate_rows`): overriding actions (a policy) replace the models'
   commands, actuation noise is added, the jerk / acceleration / lateral limits and the
   stop-at-zero-speed rule of :func:`merge_env.sim.dynamics.step` apply, absent vehicles stay
   put, imposed kinematics (a log) replace the result.
7. *Bookkeeping* (:func:`bookkeeping_rows`): a policy- or log-driven host's phase from its
   position (``MERGED_Y_TOL`` of the merge lane's centre: merged), the merge step (the host's
   reference point over the line), the interaction step, the side-by-side count.

Scalars are passed packed in one float64 array (indices :data:`KC` below, filled by
:func:`merge_env.sim.packing.pack_constants`), which keeps the dispatch signature short and the compiled code shared by
every preset. Compiled once per machine (``cache=True``; about 20 s of CPU for all of them on the
2-core development machine, the threaded kernel another ~10 s on first use) and then loaded from
the on-disk cache (about 1 s).
"""

from __future__ import annotations

import math
import types
from collections import namedtuple
from typing import Any

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from merge_env.config import (
    N_NEIGHBOURS,
    OBS_DIM,
    OBS_EGO,
    OBS_NEIGHBOUR_WIDTH,
    OBS_NEIGHBOURS,
    OBS_PARTNER_WIDTH,
    OBS_PARTNERS,
    OBS_ROAD,
)

__all__ = [
    "EVENTS",
    "FORCED_LC_FACTOR",
    "IDM_MIN_GAP",
    "KC",
    "KEEP_VY",
    "LC_DUR_MAX",
    "LC_DUR_MIN",
    "LC_END_FACTOR",
    "LEADER_SEARCH",
    "MERGED_Y_TOL",
    "MIN_SPEED",
    "N_CONST",
    "N_REWARD_TERMS",
    "N_REWARD_WEIGHTS",
    "PASS_ACCEL_GAIN",
    "PASS_MARGIN",
    "REWARD_TERMS",
    "SEEK_ACCEL",
    "SEEK_DECEL",
    "SEEK_GAIN",
    "SEEK_GAP_CLIP",
    "SEEK_IDM_DECEL",
    "STANDOFF_CLIP",
    "STOP_S0",
    "SYNC_BLEND",
    "TG_CLIP",
    "YIELD_DECEL",
    "KernelEpisode",
    "KernelInputs",
    "KernelOverrides",
    "KernelState",
    "ResetRows",
    "VectorActions",
    "VectorSpec",
    "alongside",
    "aux_free_weight",
    "bodies_overlap",
    "bookkeeping_rows",
    "car_following_rows",
    "cooperation_rows",
    "event_code",
    "event_codes",
    "events_kernel",
    "floor_bounds",
    "gap_acceptance_rows",
    "host_in_merge_lane",
    "integrate_rows",
    "lane_change_rows",
    "leaders_rows",
    "libm_trig_is_numpy",
    "merge_lane_neighbours_rows",
    "observe_kernel",
    "overlap_matrix",
    "pair_ttc",
    "pair_ttc_rows",
    "phase_buffers",
    "quintic",
    "ramp_width",
    "reward_row",
    "reward_rows",
    "road_flag_rows",
    "road_flags",
    "roll_events_kernel",
    "roll_out_kernel",
    "seek_headway_factor",
    "sim_step_kernel",
    "target_decision_rows",
    "target_inattentive",
    "vector_outputs_kernel",
    "vector_reset_kernel",
    "vector_step_kernel",
    "vector_step_kernel_parallel",
    "virtual_leaders_rows",
    "wave_inputs_kernel",
    "wave_phase",
]

# ---------------------------------------------------------------- the kernel interface
# Everything the kernels read is declared here once; packing (merge_env.sim.simulator.kernel_args,
# merge_env.sim.packing.pack_constants, the vector env's pools and buffers) and unpacking (the vector env's snapshots)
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
    "dt",  # driver-model step [s]
    "ddt",  # dynamics step [s]
    "w",  # [m]
    "merge",  # merge lane number (float)
    "gore",  # [m]
    "ramp_end",  # [m]
    "stop_x",  # where a host without a gap stops [m]
    "ramp_c",  # ramp lane centre [m]
    "merge_c",  # merge lane centre [m]
    "merge_edge",  # [m]
    "noise_gain",  # innovation gain of the AR(1) utility noise [logit]
    "delta",  # IDM acceleration exponent [-]
    "bias",
    "cgap",
    "cdv",
    "curg",
    "cnudge",
    "cstand",
    "rho",
    "enter",
    "switch",
    "urange",
    "igap",
    "phead",
    "pgain",
    "ygap",
    "minsp",
    "nspeed",
    "ftime",
    "fmargin",
    "ffactor",
    "sdec",
    "sdecf",
    "amin",  # [m/s^2]
    "amax",  # [m/s^2]
    "jerk",  # [m/s^3]
    "vymax",  # [m/s]
    "aymax",  # [m/s^2]
    "intrude",  # [m]
    "coop",  # [m/s^2]
    "taper_end",  # [m]
    "left_edge",  # [m]
    "horizon",  # episode length [steps] (float)
    "amp",  # relative stop-and-go amplitude of the virtual leaders
    "seek_head",  # squeezing host's headway factor
    "seek_dv",  # [m/s]
    "relax",  # [s]
    "yhead",  # yielding follower's headway factor
    "merge_y_lo",  # merge lane by position: merge_y_lo <= y < merge_y_hi [m]
    "merge_y_hi",  # (floor_bounds of road.lane_width, road.merge_lane - 1)
    "sig_v",  # lateral speed of a host's lane change seen by followers [m/s]
    "sig_t",  # how far ahead followers project it [s] (host_in_merge_lane)
    "sync_dist",  # [m] issue 24: aux-lane free driving (0: off)
    "aux_dv",  # [m/s] its speed above the chosen lead
    "drop_dv",  # [m/s] issue 24: speed below a passing target the host drops behind (0: off)
    "seek_jam",  # squeezing host's jam-distance factor (issue 24; 1: off)
    "drop_reach",  # [m] issue 24: reach behind the host of a passing target it drops behind (0: off)
    "aux_spread",  # [-] issue 24: aux_speed_gain per m/s of host desired speed above aux_vmid (0: off)
    "aux_vmid",  # [m/s] middle of the host's desired-speed range (HostModel.aux_gain_spread)
    "aux_floor",  # [-] issue 24: free aux-lane aim at least this fraction of desired speed (0: off)
    "pass_cut",  # [m/s] issue 24: free aux-lane gain lowered while the target behind passes (0: off)
    "inatt",  # share of inattentive targets [-] (issue 22; 0: none)
    "inatt_c",  # courtesy below which a target is inattentive [logit units] (target_inattentive)
    "drop_floor",  # [-] issue 24: the drop behind a passing target aims at least this share of desired speed (0: off)
    "pacc",  # [m/s^2] issue 24: a passing target's acceleration above its car following (PASS_ACCEL_GAIN)
    "palong",  # [m/s^2] issue 24: a passing target's extra acceleration gain alongside the host (0: off)
)
"""The packed scalar constants ``c (N_CONST,)`` by name, in index order (the kernels read
``c[KC.<name>]``, :data:`KC`). Where each value comes from is declared once
in :data:`merge_env.sim.packing.CONSTANT_SOURCES` (an accessor per name on
:class:`merge_env.sim.scenario.SimParams`, checked at import to list exactly these names in this
order); the comments give the units."""
KC = namedtuple("KC", CONSTANTS)(*range(len(CONSTANTS)))
"""The index of each packed constant by name, built from :data:`CONSTANTS` at import (the
kernels read ``c[KC.dt]``, ``c[KC.ramp_end]``, ...; no list of indices kept by hand). numba
compiles a global namedtuple's fields as constants, so ``c[KC.gore]`` is the same machine code
as a literal index (an ``IntEnum`` was 10x slower)."""
N_CONST = len(CONSTANTS)

# ---------------------------------------------------------------- model constants
# The driver model's fixed numbers (modelling choices, not calibrated: the calibrated ones are
# preset fields packed into CONSTANTS). Module-level floats, so numba compiles them as literals
# (the same machine code as before they were named); the numpy oracle reads the same names.
MIN_SPEED = 1.0
"""Speed floor of every time gap and time-to-ramp-end quotient [m/s] (a time gap is
meaningless at a standstill: the target's time gap to the host, the critical gaps, the lane
change's time to the ramp end, the interaction test)."""
TG_CLIP = 4.0
"""The host-target time gap enters the target's utility clipped to ``+-TG_CLIP`` [s] (beyond
4 s the host is no longer a question of yielding)."""
STANDOFF_CLIP = 10.0
"""The side-by-side (standoff) time enters the target's utility clipped to ``STANDOFF_CLIP``
[s] (the pressure of a host alongside saturates)."""
PASS_MARGIN = 1.0
"""A host whose front is this far behind the target's rear [m] has been passed: the decision
resolves to pass."""
PASS_ACCEL_GAIN = 1.0
"""A passing target accelerates (its IDM with ``pass_headway`` / ``pass_speed_gain``) at most
this much above its own car following [m/s^2] (closing a gap, not a sprint): the default of
``TargetModel.pass_accel_gain`` (issue 24), which the kernels read (``c[KC.pacc]``)."""
YIELD_DECEL = 3.5
"""Hardest braking of a yielding target following the host's rear [m/s^2] (a yield, not an
emergency stop: the IDM's unbounded braking is floored here)."""
STOP_S0 = 0.5
"""Jam distance of the host's stop at the ramp end [m] (the IDM toward ``stop_x``)."""
SEEK_GAIN = 0.2
"""Gain of the seeking host's station keeping on its gap error [1/s]: desired speed = lead
speed + ``seek_speed_gain`` + ``SEEK_GAIN`` x (gap - desired gap)."""
SEEK_GAP_CLIP = 8.0
"""The station keeping's gap error is clipped to ``+-SEEK_GAP_CLIP`` [m] (a lead far ahead or
alongside is approached / dropped behind gently)."""
SEEK_DECEL = 2.5
"""Hardest braking of the station keeping [m/s^2] (a lead alongside is dropped behind gently,
not by hard braking)."""
SEEK_ACCEL = 1.5
"""Floor of the station keeping's acceleration bound [m/s^2] (the bound is ``max(a,
SEEK_ACCEL)``, so a driver with a low IDM ``a`` can still close up)."""
SEEK_IDM_DECEL = 3.0
"""While seeking, the IDM braking behind the chosen lead is floored at ``-SEEK_IDM_DECEL``
[m/s^2] before the station keeping caps it."""
FORCED_LC_FACTOR = 0.6
"""A forced lane change (short ramp left) takes this fraction of the driver's duration [-]."""
LC_END_FACTOR = 2.0
"""A lane change lasts at most ``LC_END_FACTOR`` x the time to the ramp end at the current speed
[-] (its lateral progress must be well under way before the ramp runs out)."""
LC_DUR_MIN = 2.0
"""Shortest lane change [s] (docs/DESIGN.md 4a: durations within 2-10 s)."""
LC_DUR_MAX = 10.0
"""Longest lane change [s]."""
KEEP_VY = 0.5
"""Lateral speed limit of lane keeping [m/s]: main-lane vehicles steering back to their lane
centre, the merged host settling on the merge lane's centre."""
MERGED_Y_TOL = 0.3
"""A policy- or log-driven host within this distance of the merge lane's centre [m] is in the
MERGED phase (its phase from its position)."""
IDM_MIN_GAP = 0.1
"""The IDM's gap floor [m] (:func:`merge_env.sim.drivers.idm_accel`): a touching or overlapping
leader gives a large finite braking, not a division by zero."""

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


# ---------------------------------------------------------------- scalar helpers
@njit(cache=True, error_model="numpy", inline="always")
def _mx(a: float, b: float) -> float:
    """``np.maximum`` of two scalars (NaN propagates): one select, inlined (a call per use
    kept the loops around it from vectorising)."""
    return a if (a != a) | (a >= b) else b


@njit(cache=True, error_model="numpy", inline="always")
def _mn(a: float, b: float) -> float:
    """``np.minimum`` of two scalars (NaN propagates), as :func:`_mx`."""
    return a if (a != a) | (a <= b) else b


@njit(cache=True, error_model="numpy")
def _idm(v: float, gap: float, dv: float, v0: float, T: float, a: float, b: float, s0: float,
         delta: float) -> float:
    """:func:`merge_env.sim.drivers.idm_accel` for scalars (same operation order)."""
    return _idm_scaled(v, gap, dv, v0, T, a, 2.0 * math.sqrt(a * b), s0, delta)


@njit(cache=True, error_model="numpy", inline="always")
def _idm_scaled(v: float, gap: float, dv: float, v0: float, T: float, a: float, scale: float,
                s0: float, delta: float) -> float:
    """:func:`_idm` given ``scale = 2 sqrt(a b)`` (a vehicle's own parameters: the packed
    ``idm_scale`` row, computed once per episode instead of a square root per call)."""
    s_star = s0 + _mx(0.0, v * T + v * dv / scale)
    q = s_star / _mx(gap, IDM_MIN_GAP)
    r = v / v0
    if delta == 4.0:
        r = r * r
        free = r * r
    else:
        free = r**delta
    return a * (1.0 - free - q * q)


@njit(cache=True, error_model="numpy", inline="always")
def _idm_span(v, gap, dv, v0, T, a, scale, s0, delta, out):
    """``out[j] = _idm_scaled(...)`` over 1-D spans of equal length: a loop without branches
    over contiguous arrays, which LLVM vectorises (the usual ``delta = 4`` as a constant, so
    that no lane calls ``pow``)."""
    if delta == 4.0:
        for j in range(v.shape[0]):
            out[j] = _idm_scaled(v[j], gap[j], dv[j], v0[j], T[j], a[j], scale[j], s0[j], 4.0)
    else:
        for j in range(v.shape[0]):
            out[j] = _idm_scaled(v[j], gap[j], dv[j], v0[j], T[j], a[j], scale[j], s0[j], delta)


def _span(arr, j0, j1):
    """Entries ``j0 <= j < j1`` of ``arr`` flattened (a view; the kernels' arrays are
    C-contiguous)."""
    return arr.reshape(arr.size)[j0:j1]


_span = njit(cache=True, error_model="numpy", inline="always")(_span)


@njit(cache=True, error_model="numpy", inline="always")
def _run_end(b, hi, skip):
    """The end of the run of rows ``b, b + 1, ... < hi`` that ``skip`` does not flag (an empty
    ``skip``: none): the phases that vectorise over vehicles take such a run of whole rows as
    one span of the flattened ``(B, V)`` arrays."""
    use_skip = skip.shape[0] > 0
    e = b + 1
    while e < hi and not (use_skip and skip[e]):
        e += 1
    return e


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
    return ramp_width(x, c[KC.w], c[KC.ramp_end], c[KC.taper_end])


@njit(cache=True, error_model="numpy", inline="always")
def alongside(xi, li, xj, lj):
    """Whether the bodies ``[x - length, x]`` of vehicles ``i`` and ``j`` overlap along the road
    (front positions ``x``, lengths ``l`` [m]; touching ends do not count): the longitudinal
    half of :func:`bodies_overlap`, and what "side by side" means for the standoff count and a
    passing target alongside the host. Without branches (``&``)."""
    return (xi > xj - lj) & (xi - li < xj)


@njit(cache=True, error_model="numpy", inline="always")
def bodies_overlap(xi, yi, li, wi, xj, yj, lj, wj):
    """Whether the bodies ``[x - length, x] x [y - width / 2, y + width / 2]`` of vehicles ``i``
    and ``j`` overlap (touching edges do not count): the one collision test of every caller
    (the kernels, :mod:`merge_env.sim.dynamics`). Without branches (``&``)."""
    return alongside(xi, li, xj, lj) & (abs(yi - yj) < 0.5 * wi + 0.5 * wj)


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


def target_inattentive(courtesy: Any, share: Any, threshold: Any) -> Any:
    """Whether a target driver is inattentive (issue 22,
    :attr:`merge_env.sim.drivers.TargetModel.inattentive_share`): every target with a ``share``
    of 1 or more, none with 0, else those whose latent ``courtesy`` [logit units] lies below
    ``threshold`` (the share's quantile of the courtesy law,
    :meth:`merge_env.sim.drivers.TargetModel.inattentive_courtesy`; no new random draw). An
    inattentive target sees the host in its lane only once the host's whole body is over the
    line (:func:`leaders_rows`), not while it changes lanes or intrudes. Plain arithmetic on
    scalars or arrays, as :func:`host_in_merge_lane`."""
    return (share >= 1.0) | ((share > 0.0) & (courtesy < threshold))


_target_inattentive = njit(cache=True, error_model="numpy", inline="always")(target_inattentive)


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

KernelState = namedtuple("KernelState", ("t", "kin", "dflt", "dint", "dsmall", "forced"))
"""The state block of the step kernels: ``t (B,)`` int64 steps since reset, ``kin (5, B, V)``
(rows :data:`KIN_FIELDS`), ``dflt`` / ``dint`` / ``dsmall`` (rows :data:`STATE_FLOAT`,
:data:`STATE_INT`, :data:`STATE_SMALL`) and ``forced (B,)`` bool; the step reads one and writes
another."""
KernelEpisode = namedtuple("KernelEpisode", ("length", "width", "present", "pf", "pb", "pi", "lanes",
                                             "pl", "om"))
"""Episode arrays of the step kernels: body ``length, width (B, V)`` [m], ``present (B, V)`` bool,
the packed parameters ``pf, pb, pi, pl`` (rows :data:`VEHICLE_PARAMS`, :data:`SCENARIO_PARAMS`,
:data:`INDEX_PARAMS`, :data:`LANE_PARAMS`), ``lanes (L,)`` main-lane numbers (float) and ``om (B,)``
the wave's angular frequency [rad/s]."""
KernelInputs = namedtuple("KernelInputs", ("cph", "sph", "eps"))
"""Per-step inputs: ``cph, sph (B, L)`` cosine and sine of the virtual leaders' wave phase now
(numpy's, see the module docstring) and ``eps (B,)`` the target's utility innovations."""
KernelOverrides = namedtuple("KernelOverrides", ("act_mask", "act", "use_act", "kin_mask", "kin",
                                                 "use_kin", "noise_a", "use_noise", "host_external"))
"""What overrides the driver models: ``act_mask (B, V)`` bool / ``act (B, V, 2)`` actions (used if
``use_act``), ``kin_mask (B, V)`` / ``kin (B, V, 5)`` kinematics imposed after the step (used if
``use_kin``), ``noise_a (B, V)`` actuation noise [m/s^2] (used if ``use_noise``) and
``host_external``: every host is driven from outside (the host model is skipped). Built with
keywords (the flags are named)."""


@njit(cache=True, error_model="numpy", inline="always")
def _nearest_leader(b, i, kin, ep, over, vl, c):
    """Leader gap [m] and speed [m/s] of follower ``i`` of scenario ``b`` without a fixed leader:
    the nearest present vehicle ahead whose body reaches into the follower's lane (band
    ``floor(y / w) + 1`` less ``intrude`` at each side; a host with ``over``,
    :func:`host_in_merge_lane`, counts in the merge lane), else vehicle 0's speed at an infinite
    gap; the lane's virtual leader (``vl = (vlx, vlv)``, row ``b``) where nearer."""
    x, y, v = kin[0], kin[1], kin[2]
    length, width, present, lanes = ep.length, ep.width, ep.present, ep.lanes
    vlx, vlv = vl
    w, intrude = c[KC.w], c[KC.intrude]
    xi = x[b, i]
    fl = math.floor(y[b, i] / w) + 1.0
    lo = (fl - 1.0) * w + intrude
    hi = fl * w - intrude
    in_merge = fl == c[KC.merge]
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
    gap, vlead = best, v[b, jb]
    li = fl - lanes[0]
    if li >= 0.0 and li < lanes.shape[0]:
        g_vl = vlx[b, int(li)] - xi
        if g_vl < gap:
            gap, vlead = g_vl, vlv[b, int(li)]
    return gap, vlead


# Each phase below loops over the rows ``lo <= b < hi`` itself (rows with ``skip[b]`` skipped; an
# empty ``skip``: none) and passes its results to the next phases in arrays indexed by row (a row
# loop calling a function of arrays per row would pay numba's reference counting of every array
# argument once per row).
@njit(cache=True, error_model="numpy", inline="always")
def virtual_leaders_rows(lo, hi, skip, st, ep, inp, c, vl):
    """Phase 0, virtual leaders: positions [m] and speeds [m/s] of every main lane's virtual
    leader now into ``vl = (vlx, vlv)``, ``(B, L)`` each (the stop-and-go wave of relative
    amplitude ``stop_and_go``: the position is the speed's exact integral)."""
    pl, om, cph, sph = ep.pl, ep.om, inp.cph, inp.sph
    vlx, vlv = vl
    dt, amp = c[KC.dt], c[KC.amp]
    use_skip = skip.shape[0] > 0
    for b in range(lo, hi):
        if use_skip and skip[b]:
            continue
        t_sec = st.t[b] * dt
        for k in range(vlx.shape[1]):
            vlx[b, k] = pl[L_VL_X0, b, k] + pl[L_SPEED, b, k] * (t_sec + amp * (pl[L_COS0, b, k] - cph[b, k]) / om[b])
            vlv[b, k] = pl[L_SPEED, b, k] * (1.0 + amp * sph[b, k])


@njit(cache=True, error_model="numpy", inline="always")
def leaders_rows(lo, hi, skip, st, ep, c, vl, fol):
    """Phase 1a, leaders: gap [m] and approach rate [m/s] of every follower ``1 <= i < V`` to its
    leader into ``fol = (gaps, dvs)``, ``(B, V)`` each (column 0, the host, untouched): its fixed
    leader (or the lane's virtual leader, ``vl``), or the host where the host's body reaches
    into its lane band ahead of it (the host counts in the merge lane by
    :func:`host_in_merge_lane`); without a fixed leader (:data:`LEADER_SEARCH`) the nearest
    vehicle ahead in its lane (:func:`_nearest_leader`). An inattentive target
    (:func:`target_inattentive`) in the merge lane sees the host there only once the host's
    whole body is over the line (``y + width / 2 < merge_edge``), not while it changes lanes or
    intrudes (fixed leaders only: a searched leader, a replayed log, is unchanged)."""
    kin = st.kin
    x, y, v, vy = kin[0], kin[1], kin[2], kin[4]
    length, width, lanes = ep.length, ep.width, ep.lanes
    leader0, vl_idx = ep.pi[I_LEADER], ep.pi[I_LANE]
    vlx, vlv = vl
    gaps, dvs = fol
    w, intrude = c[KC.w], c[KC.intrude]
    L = lanes.shape[0]
    occ = np.empty(L, np.bool_)
    use_skip = skip.shape[0] > 0
    for b in range(lo, hi):
        if use_skip and skip[b]:
            continue
        xh, yh, vh, lh = x[b, 0], y[b, 0], v[b, 0], length[b, 0]
        hwh = 0.5 * width[b, 0]
        for k in range(L):
            occ[k] = ((yh + hwh) > (lanes[k] - 1.0) * w + intrude) and ((yh - hwh) < lanes[k] * w - intrude)
        # the host seen in the merge lane: over the line, or changing lanes toward it
        over = _host_in_merge_lane(yh - hwh, vy[b, 0], c[KC.merge_edge], c[KC.sig_v], c[KC.sig_t])
        if over:
            occ[L - 1] = True
        # an inattentive target sees the host in the merge lane only once it is wholly over the line
        inatt = _target_inattentive(ep.pb[S_COURTESY, b], c[KC.inatt], c[KC.inatt_c])
        full = (yh + hwh) < c[KC.merge_edge]
        for i in range(1, x.shape[1]):
            li = vl_idx[b, i]
            ld = leader0[b, i]
            xi = x[b, i]
            if ld == LEADER_SEARCH:
                g, vlead = _nearest_leader(b, i, kin, ep, over, vl, c)
                gaps[b, i] = g
                dvs[b, i] = v[b, i] - vlead
                continue
            if ld < 0:
                g = vlx[b, li] - xi
                vlead = vlv[b, li]
            else:
                g = (x[b, ld] - length[b, ld]) - xi
                vlead = v[b, ld]
            seen = occ[li]
            if i == 1 and inatt and li == L - 1:
                seen = full
            if seen and xh > xi:
                gh = (xh - lh) - xi
                if gh < g:
                    g = gh
                    vlead = vh
            gaps[b, i] = g
            dvs[b, i] = v[b, i] - vlead


@njit(cache=True, error_model="numpy", inline="always")
def car_following_rows(lo, hi, skip, st, ep, c, fol, acc):
    """Phase 1b, car following: the IDM acceleration [m/s^2] of every follower ``1 <= i < V``
    behind its leader (``fol`` of :func:`leaders_rows`) into ``acc (B, V)`` (column 0: 0)."""
    pf, v = ep.pf, st.kin[2]
    gaps, dvs = fol
    delta, V = c[KC.delta], v.shape[1]
    use_skip = skip.shape[0] > 0
    b = lo
    while b < hi:  # runs of whole rows as one span (the host's slot computed, then set to 0)
        if use_skip and skip[b]:
            b += 1
            continue
        e = _run_end(b, hi, skip)
        j0, j1 = b * V, e * V
        _idm_span(_span(v, j0, j1), _span(gaps, j0, j1), _span(dvs, j0, j1), _span(pf[P_V0], j0, j1),
                  _span(pf[P_T], j0, j1), _span(pf[P_A], j0, j1), _span(pf[P_SCALE], j0, j1),
                  _span(pf[P_S0], j0, j1), delta, _span(acc, j0, j1))
        for r in range(b, e):
            acc[r, 0] = 0.0
        b = e


@njit(cache=True, error_model="numpy", inline="always")
def target_decision_rows(lo, hi, skip, st, ep, inp, c, fol, acc, tgt):
    """Phase 2, the interactive target: its yield utility, decision (hysteresis), acceleration
    (from its car following ``acc[:, 1]``, leader ``fol``) into ``tgt = (decision, n_changes,
    noise, acc_t, since, pass_steps)``, ``(B,)`` each (``since``: time since the merge frame
    [s], 0 before; ``pass_steps``: steps it has refused so far)."""
    x, y, v = st.kin[0], st.kin[1], st.kin[2]
    length, pf, pb = ep.length, ep.pf, ep.pb
    gaps, dvs = fol
    dec_o, nch_o, nz_o, acct_o, since_o, ps_o = tgt
    dt, w, delta = c[KC.dt], c[KC.w], c[KC.delta]
    use_skip = skip.shape[0] > 0
    for b in range(lo, hi):
        if use_skip and skip[b]:
            continue
        xh, yh, vh, lh = x[b, 0], y[b, 0], v[b, 0], length[b, 0]
        xt, vt, lt = x[b, 1], v[b, 1], length[b, 1]
        gap_t, dv_t = gaps[b, 1], dvs[b, 1]
        acc_t = acc[b, 1]
        mode = st.dsmall[D_MODE, b]
        tg = (xh - lh - xt) / _mx(vt, MIN_SPEED)
        d_end = c[KC.ramp_end] - xh
        nz = c[KC.rho] * st.dflt[D_NOISE, b] + c[KC.noise_gain] * inp.eps[b]
        urg = _mn(_mx(1.0 - d_end / c[KC.urange], 0.0), 1.0)
        nudge_l = (c[KC.ramp_c] - yh) / w
        standoff = st.dint[D_STANDOFF, b] * dt
        u = (c[KC.bias] + c[KC.cgap] * _mn(_mx(tg, -TG_CLIP), TG_CLIP) + c[KC.cdv] * (vh - vt)
             + c[KC.curg] * urg + c[KC.cnudge] * _mn(_mx(nudge_l, 0.0), 1.0)
             + c[KC.cstand] * _mn(_mx(standoff, 0.0), STANDOFF_CLIP) + pb[S_COURTESY, b] + nz)
        not_merged = mode != _MERGED
        passed = xh < xt - lt - PASS_MARGIN
        active = (xh >= c[KC.gore]) and (abs(tg) < c[KC.igap]) and not_merged and not passed
        d_old = st.dsmall[D_DECISION, b]
        dec = d_old
        if active:
            if (d_old == _UNDECIDED and u > c[KC.enter]) or (d_old == _PASS and u > c[KC.switch]):
                dec = _YIELD
            if (d_old == _UNDECIDED and u < -c[KC.enter]) or (d_old == _YIELD and u < -c[KC.switch]):
                dec = _PASS
        if passed and not_merged and d_old != _UNDECIDED:
            dec = _PASS
        if (not not_merged) and (xh - lh > xt):
            dec = _YIELD
        n_ch = st.dint[D_N_CHANGES, b]
        if dec != d_old and d_old != _UNDECIDED and dec != _UNDECIDED:
            n_ch += 1
        T1, a1, b1, s01, v01 = pf[P_T, b, 1], pf[P_A, b, 1], pf[P_B, b, 1], pf[P_S0, b, 1], pf[P_V0, b, 1]
        if dec == _PASS:
            acc_pass = _idm(vt, gap_t, dv_t, v01, T1 * c[KC.phead], a1 * c[KC.pgain], b1, s01, delta)
            gain = c[KC.pacc]
            # issue 24 (TargetModel.pass_alongside_gain; 0 = off): alongside the host (its
            # front past the host's rear, its rear not yet past the host's front) it may
            # accelerate that much more (completing the pass)
            if c[KC.palong] > 0.0 and not_merged and alongside(xt, lt, xh, lh):
                gain = gain + c[KC.palong]
            acc_t = _mn(acc_pass, acc_t + gain)
        ms = st.dint[D_MERGE, b]
        since = (st.t[b] - ms) * dt if ms >= 0 else 0.0
        if dec == _YIELD and (not_merged or (xh - lh > xt and c[KC.yhead] != 1.0 and xh - lh - xt <= gap_t)):
            T_y = T1 * _seek_headway_factor(c[KC.yhead], since, c[KC.relax])
            acc_y = _idm_scaled(vt, xh - lh - xt - c[KC.ygap], vt - vh, v01, T_y, a1, pf[P_SCALE, b, 1], s01,
                                delta)
            if not_merged:
                acc_t = _mn(acc_t, _mx(acc_y, -YIELD_DECEL))
            else:
                acc_t = _mx(acc_y, -YIELD_DECEL)
        dec_o[b], nch_o[b], nz_o[b], acct_o[b], since_o[b] = dec, n_ch, nz, acc_t, since
        ps_o[b] = st.dint[D_PASS, b] + 1 if dec == _PASS else 0


@njit(cache=True, error_model="numpy", inline="always")
def merge_lane_neighbours_rows(lo, hi, skip, st, ep, c, nb):
    """Phase 3a: the host's merge-lane neighbours by body centres into ``nb = (lead, lead2, lag,
    lag2, d_lead, d_lead2, d_lag, d_lag2)``, ``(B,)`` each: the slots of the nearest vehicles
    ahead / behind and of the nearest ones that are not the target (``*2``; 0 for none), and
    their distances [m] (``inf`` for none)."""
    x, y, length, present = st.kin[0], st.kin[1], ep.length, ep.present
    lead_o, lead2_o, lag_o, lag2_o, ba_o, ba2_o, bb_o, bb2_o = nb
    y_lo, y_hi = c[KC.merge_y_lo], c[KC.merge_y_hi]
    inf = np.inf
    use_skip = skip.shape[0] > 0
    for b in range(lo, hi):
        if use_skip and skip[b]:
            continue
        relh = x[b, 0] - 0.5 * length[b, 0]
        lead, lead2, lag, lag2 = 0, 0, 0, 0
        ba, ba2, bb, bb2 = inf, inf, inf, inf
        for i in range(1, x.shape[1]):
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
        lead_o[b], lead2_o[b], lag_o[b], lag2_o[b] = lead, lead2, lag, lag2
        ba_o[b], ba2_o[b], bb_o[b], bb2_o[b] = ba, ba2, bb, bb2


@njit(cache=True, error_model="numpy", inline="always")
def gap_acceptance_rows(lo, hi, skip, st, ep, ov, c, tgt, nb, ga):
    """Phase 3b, the host's lead and lag (the target dropped behind after ``patience``, passed
    in front of when it yields), longitudinal command and gap acceptance into ``ga = (acc_h,
    accept, abort, forced, lag, has_lag)``, ``(B,)`` each (acceleration [m/s^2]; start /
    abandon a lane change; forced merge; the lag slot, 0 and False for none). With
    ``ov.host_external`` only the lag is chosen (acceleration 0, no lane change)."""
    x, y, v = st.kin[0], st.kin[1], st.kin[2]
    length, pf, pb = ep.length, ep.pf, ep.pb
    dec_a, since_a, ps_a = tgt[0], tgt[4], tgt[5]
    lead_a, lead2_a, lag_a, lag2_a, ba_a, ba2_a, bb_a, bb2_a = nb
    acch_o, accept_o, abort_o, frc_o, lag_o, haslag_o = ga
    dt, delta, inf = c[KC.dt], c[KC.delta], np.inf
    use_skip = skip.shape[0] > 0
    for b in range(lo, hi):
        if use_skip and skip[b]:
            continue
        lead, lag = lead_a[b], lag_a[b]
        has_lead, has_lag = ba_a[b] < inf, bb_a[b] < inf
        if ov.host_external:
            acch_o[b], accept_o[b], abort_o[b], frc_o[b] = 0.0, False, False, st.forced[b]
            lag_o[b], haslag_o[b] = lag, has_lag
            continue
        dec = dec_a[b]
        mode = st.dsmall[D_MODE, b]
        seeking = mode == _SEEK
        xh, yh, vh, lh = x[b, 0], y[b, 0], v[b, 0], length[b, 0]
        d_end = c[KC.ramp_end] - xh
        hT, ha, hs0, hdes = pf[P_T, b, 0], pf[P_A, b, 0], pf[P_S0, b, 0], pb[S_HOST_DESIRED, b]
        hsc = pf[P_SCALE, b, 0]
        a_free = _idm_scaled(vh, inf, 0.0, hdes, hT, ha, hsc, hs0, delta)
        a_end = _idm_scaled(vh, c[KC.stop_x] - xh, vh, hdes, hT, ha, hsc, STOP_S0, delta)
        # issue 24 (HostModel.drop_reach; 0 = off): a passing target farther behind the host's
        # rear than drop_reach is not dropped behind (yet): the host keeps seeking ahead of it
        near = c[KC.drop_reach] <= 0.0 or (xh - lh - x[b, 1]) < c[KC.drop_reach]
        if has_lag and lag == 1 and dec == _PASS and (ps_a[b] * dt > pb[S_PATIENCE, b]) and near:
            lead = 1
            has_lead = True
            lag = lag2_a[b]
            has_lag = bb2_a[b] < inf
        if has_lead and lead == 1 and dec == _YIELD:
            lead = lead2_a[b]
            has_lead = ba2_a[b] < inf
            lag = 1
            has_lag = True
        lead_gap = ((x[b, lead] - length[b, lead]) - xh) if has_lead else inf
        lag_gap = (xh - lh - x[b, lag]) if has_lag else inf
        v_lag = v[b, lag] if has_lag else 0.0
        v_ld = v[b, lead] if has_lead else vh
        hTe = hT * _seek_headway_factor(c[KC.seek_head], since_a[b], c[KC.relax])
        # issue 24 (HostModel.seek_jam; 1 = off): the squeeze shortens the jam distance too
        hs0e = hs0 * _seek_headway_factor(c[KC.seek_jam], since_a[b], c[KC.relax])
        a_idm = _idm_scaled(vh, lead_gap, vh - v_ld, hdes, hTe, ha, hsc, hs0e, delta)
        v_des = v_ld + c[KC.seek_dv] + SEEK_GAIN * _mn(_mx(lead_gap - (hs0e + vh * hTe), -SEEK_GAP_CLIP),
                                                      SEEK_GAP_CLIP)
        # issue 24 (HostModel.drop_speed; 0 = off): a host whose chosen lead is a passing target
        # still alongside drops behind it drop_speed below its speed, not by station keeping
        dropping = c[KC.drop_dv] > 0.0 and has_lead and lead == 1 and dec == _PASS and lead_gap < 0.0
        if dropping:
            v_des = v_ld - c[KC.drop_dv]
            # issue 24 (HostModel.drop_floor; 0 = off): not below a share of its desired speed
            if c[KC.drop_floor] > 0.0:
                v_des = _mx(v_des, c[KC.drop_floor] * hdes)
        a_ctrl = _mn(_mx(v_des - vh, -SEEK_DECEL), _mx(ha, SEEK_ACCEL))
        if lead_gap > 0.0:
            a_aim = _mn(_mx(a_idm, -SEEK_IDM_DECEL), a_ctrl)
        else:
            a_aim = a_ctrl
        if not has_lead:
            a_aim = a_free
        frc = st.forced[b] or (seeking and (d_end < c[KC.ftime] * vh + c[KC.fmargin]))
        f = c[KC.ffactor] if frc else 1.0
        lg = lag if has_lag else 0
        a_lag = _idm_scaled(v_lag, lag_gap, v_lag - vh, pf[P_V0, b, lg], pf[P_T, b, lg], pf[P_A, b, lg],
                            pf[P_SCALE, b, lg], pf[P_S0, b, lg], delta)
        if not has_lag:
            a_lag = 0.0
        minsp = c[KC.minsp]
        safe = -(c[KC.sdecf] if frc else c[KC.sdec])
        lag_space = lag_gap + _mn(vh - v_lag, 0.0)
        accept = (
            seeking
            and (lead_gap >= _mx(pb[S_CRIT_LEAD, b] * _mx(vh, MIN_SPEED), minsp) * f)
            and (lag_gap >= _mx(pb[S_CRIT_LAG, b] * _mx(v_lag, MIN_SPEED), minsp) * f)
            and (lag_space >= minsp * f)
            and (a_lag >= safe)
            and (a_idm >= safe)
        )
        # a lane change whose space closes before the host is over the line is abandoned
        abort = (mode == _CHANGING and yh >= c[KC.merge_edge]
                 and (lead_gap < minsp * f or lag_space < minsp * f))
        if seeking:
            acc_h = _mn(_mn(a_free, a_end), a_aim)
            # issue 24, free auxiliary-lane driving (HostModel.sync_distance; 0 = off): beyond
            # sync_distance of the ramp end the host drives aux_speed_gain above its chosen lead
            # (capped by its desired speed: a_free), with the same controller limits as a_ctrl
            if c[KC.sync_dist] > 0.0:
                wf = 0.0 if dropping else _aux_free_weight(d_end, c[KC.sync_dist])
                # issue 24 (HostModel.aux_gain_spread; 0 = off): the gain spread by the host's
                # desired-speed draw
                gain = c[KC.aux_dv]
                if c[KC.aux_spread] != 0.0:
                    gain = gain + c[KC.aux_spread] * (hdes - c[KC.aux_vmid])
                # issue 24 (HostModel.pass_gain_cut; 0 = off): eases off while the target
                # behind it has decided to pass
                if c[KC.pass_cut] > 0.0 and has_lag and lag == 1 and dec == _PASS:
                    gain = gain - c[KC.pass_cut]
                # issue 24 (HostModel.aux_speed_floor; 0 = off): not below a share of its
                # desired speed where the lane beside it slows
                if c[KC.aux_floor] > 0.0:
                    dv_aim = _mx(v_ld + gain, c[KC.aux_floor] * hdes) - vh
                else:
                    dv_aim = v_ld + gain - vh
                a_rel = _mn(_mx(dv_aim, -SEEK_DECEL), _mx(ha, SEEK_ACCEL))
                acc_h = (1.0 - wf) * acc_h + wf * _mn(a_free, a_rel)
        elif mode == _APPROACH:
            acc_h = _mn(a_free, a_end)
        else:
            acc_h = a_idm
        acch_o[b], accept_o[b], abort_o[b], frc_o[b], lag_o[b], haslag_o[b] = acc_h, accept, abort, frc, lag, has_lag


@njit(cache=True, error_model="numpy", inline="always")
def lane_change_rows(lo, hi, skip, st, ep, ov, c, ga, lc):
    """Phase 4, the host's lateral motion into ``lc = (lc_t0, lc_y0, lc_dur, mode, vy)``,
    ``(B,)`` each (the lane change's start [s], start position [m], duration [s]; the next
    phase; the lateral command [m/s]): a lane change started on ``accept`` follows the quintic
    profile, a seeking host nudges, a merged one settles on the lane centre. With
    ``ov.host_external`` the state is kept (lateral command 0)."""
    x, y, v = st.kin[0], st.kin[1], st.kin[2]
    accept_a, abort_a, frc_a = ga[1], ga[2], ga[3]
    t0_o, y0_o, dur_o, mode_o, vy_o = lc
    dt, gore = c[KC.dt], c[KC.gore]
    use_skip = skip.shape[0] > 0
    for b in range(lo, hi):
        if use_skip and skip[b]:
            continue
        mode = st.dsmall[D_MODE, b]
        lc_t0, lc_y0, lc_dur = st.dflt[D_LC_T0, b], st.dflt[D_LC_Y0, b], st.dflt[D_LC_DUR, b]
        if ov.host_external:
            t0_o[b], y0_o[b], dur_o[b], mode_o[b], vy_o[b] = lc_t0, lc_y0, lc_dur, mode, 0.0
            continue
        t_sec = st.t[b] * dt
        xh, yh, vh = x[b, 0], y[b, 0], v[b, 0]
        d_end = c[KC.ramp_end] - xh
        start = accept_a[b] or (mode == _CHANGING and math.isnan(lc_t0))
        lct0 = t_sec if start else lc_t0
        lcy0 = yh if start else lc_y0
        dur = _mn(_mx(_mn(ep.pb[S_LC_DUR, b] * (FORCED_LC_FACTOR if frc_a[b] else 1.0),
                          LC_END_FACTOR * _mx(d_end, 0.0) / _mx(vh, MIN_SPEED)), LC_DUR_MIN), LC_DUR_MAX)
        lcd = dur if start else lc_dur
        nmode = _CHANGING if accept_a[b] else (_SEEK if abort_a[b] else mode)
        y_goal = c[KC.merge_c]
        tau_next = (t_sec + dt - lct0) / lcd
        changing = nmode == _CHANGING
        if changing:
            prof = _quintic(_mn(_mx(tau_next, 0.0), 1.0))
            vy_h = (lcy0 + (y_goal - lcy0) * prof - yh) / dt
        elif nmode == _SEEK:
            vy_h = _mn(_mx((c[KC.ramp_c] - ep.pb[S_NUDGE, b] - yh) / dt, -c[KC.nspeed]), c[KC.nspeed])
        else:
            vy_h = 0.0
        if changing and tau_next >= 1.0:
            nmode = _MERGED
        if nmode == _APPROACH and xh >= gore:
            nmode = _SEEK
        if mode == _MERGED:
            vy_h = _mn(_mx((y_goal - yh) / dt, -KEEP_VY), KEEP_VY)
        t0_o[b], y0_o[b], dur_o[b], mode_o[b], vy_o[b] = lct0, lcy0, lcd, nmode, vy_h


@njit(cache=True, error_model="numpy", inline="always")
def cooperation_rows(lo, hi, skip, st, ep, c, tgt, ga, lc, cmd):
    """Phase 5, the commands ``cmd = (acc, vy)``, ``(B, V)`` each (``acc`` holding the car
    following of :func:`car_following_rows`): a cooperative lag (not the target) lets a seeking
    host in (braking at most ``coop``), main-lane vehicles steer back to their lane centre, and
    the target's and host's commands of phases 2-4."""
    x, y, v = st.kin[0], st.kin[1], st.kin[2]
    pf, dt, delta = ep.pf, c[KC.dt], c[KC.delta]
    home = pf[P_HOME]
    acc, cmd_vy = cmd
    acct_a, acch_a, lag_a, haslag_a, vyh_a = tgt[3], ga[0], ga[4], ga[5], lc[4]
    use_skip = skip.shape[0] > 0
    V = x.shape[1]
    b = lo
    while b < hi:  # lane keeping: runs of whole rows as one span (the host's slot set below)
        if use_skip and skip[b]:
            b += 1
            continue
        e = _run_end(b, hi, skip)
        j0, j1 = b * V, e * V
        hm, yy, cv = _span(home, j0, j1), _span(y, j0, j1), _span(cmd_vy, j0, j1)
        for j in range(j1 - j0):
            dy = hm[j] - yy[j]
            q = dy / dt  # in its lane (dy = +-0): dy itself (a select: both sides computed)
            cv[j] = _mn(_mx(q if dy != 0.0 else dy, -KEEP_VY), KEEP_VY)
        b = e
    for b in range(lo, hi):
        if use_skip and skip[b]:
            continue
        xh, vh, lh = x[b, 0], v[b, 0], ep.length[b, 0]
        lag, has_lag = lag_a[b], haslag_a[b]
        lg = lag if has_lag else 0
        lag_gap = (xh - lh - x[b, lag]) if has_lag else np.inf
        v_lag = v[b, lag] if has_lag else 0.0
        if st.dsmall[D_MODE, b] == _SEEK and has_lag and lag != 1 and lag_gap > 0.0:
            a_c = _idm_scaled(v_lag, lag_gap, v_lag - vh, pf[P_V0, b, lg], pf[P_T, b, lg], pf[P_A, b, lg],
                              pf[P_SCALE, b, lg], pf[P_S0, b, lg], delta)
            acc[b, lg] = _mn(acc[b, lg], _mx(a_c, -c[KC.coop]))
        acc[b, 1] = acct_a[b]
        acc[b, 0] = acch_a[b]
        cmd_vy[b, 0] = vyh_a[b]


@njit(cache=True, error_model="numpy", inline="always")
def _integrate_span(j0, j1, st, ep, ov, c, cmd, out, with_act, with_noise):
    """Vehicles ``j0 <= j < j1`` of the flattened ``(B, V)`` arrays (whole rows) of
    :func:`integrate_rows` without imposed kinematics; ``with_act`` / ``with_noise`` are
    constants where it is inlined, so the loop has no branch and LLVM vectorises it over the
    span (each select computes both sides: the same bits as the branches it replaces; the
    loop indexes from 0, so no negative-index wraparound stops it); returns whether an applied
    action was non-finite."""
    kin, kin_n = st.kin, out.kin
    x, y, v, a, vy = (_span(kin[0], j0, j1), _span(kin[1], j0, j1), _span(kin[2], j0, j1),
                      _span(kin[3], j0, j1), _span(kin[4], j0, j1))
    x_n, y_n, v_n, a_n, vy_n = (_span(kin_n[0], j0, j1), _span(kin_n[1], j0, j1), _span(kin_n[2], j0, j1),
                                _span(kin_n[3], j0, j1), _span(kin_n[4], j0, j1))
    present, acc, cmd_vy = _span(ep.present, j0, j1), _span(cmd[0], j0, j1), _span(cmd[1], j0, j1)
    if with_act:
        act_mask, act = _span(ov.act_mask, j0, j1), _span(ov.act, 2 * j0, 2 * j1)
    else:
        act_mask, act = ov.act_mask.reshape(ov.act_mask.size), ov.act.reshape(ov.act.size)
    noise_a = _span(ov.noise_a, j0, j1) if with_noise else ov.noise_a.reshape(ov.noise_a.size)
    ddt = c[KC.ddt]
    dj = c[KC.jerk] * ddt
    dvy = c[KC.aymax] * ddt
    amin, amax, vymax = c[KC.amin], c[KC.amax], c[KC.vymax]
    bad = False
    for j in range(j1 - j0):
        ca, cv = acc[j], cmd_vy[j]
        if with_act:
            m, act_a, act_vy = act_mask[j], act[2 * j], act[2 * j + 1]  # loaded unconditionally
            ca = act_a if m else ca
            cv = act_vy if m else cv
        bad |= not (math.isfinite(ca) & math.isfinite(cv))
        if with_noise:  # actuation noise (drawn by the caller: dynamics.step's draw)
            ca = ca + noise_a[j]
        ai, vyi, vi, xi, yi = a[j], vy[j], v[j], x[j], y[j]
        an = _mn(_mx(ca, ai - dj), ai + dj)
        an = _mn(_mx(an, amin), amax)
        vyn = _mn(_mx(cv, vyi - dvy), vyi + dvy)
        vyn = _mn(_mx(vyn, -vymax), vymax)
        vn = vi + an * ddt
        xn = xi + vi * ddt + 0.5 * an * ddt * ddt
        x_stop = xi + vi * vi / _mx(-2.0 * an, 1e-12)  # stopped within the step
        stop = vn < 0.0
        p = present[j]  # absent vehicles stay put
        x_n[j] = xi if not p else (x_stop if stop else xn)
        y_n[j] = yi if not p else yi + vyn * ddt
        v_n[j] = vi if not p else (0.0 if stop else vn)
        a_n[j] = an if p else 0.0
        vy_n[j] = vyn if p else 0.0
    return bad


@njit(cache=True, error_model="numpy", inline="always")
def integrate_rows(lo, hi, skip, st, ep, ov, c, cmd, out):
    """Phase 6, overrides and dynamics: the commands ``cmd = (acc, vy)`` (or the overriding
    actions, plus actuation noise) through the jerk / acceleration / lateral limits of
    :func:`merge_env.sim.dynamics.step` into ``out.kin``, then imposed kinematics; returns
    whether an applied action was non-finite. Runs of consecutive rows not skipped are
    integrated as one span of vehicles (:func:`_integrate_span`)."""
    V = st.kin.shape[2]
    use_act, use_noise = ov.use_act, ov.use_noise
    use_skip = skip.shape[0] > 0
    bad = False
    b = lo
    while b < hi:
        if use_skip and skip[b]:
            b += 1
            continue
        e = _run_end(b, hi, skip)
        if use_act:
            if use_noise:
                bad |= _integrate_span(b * V, e * V, st, ep, ov, c, cmd, out, with_act=True, with_noise=True)
            else:
                bad |= _integrate_span(b * V, e * V, st, ep, ov, c, cmd, out, with_act=True, with_noise=False)
        elif use_noise:
            bad |= _integrate_span(b * V, e * V, st, ep, ov, c, cmd, out, with_act=False, with_noise=True)
        else:
            bad |= _integrate_span(b * V, e * V, st, ep, ov, c, cmd, out, with_act=False, with_noise=False)
        b = e
    if ov.use_kin:  # imposed kinematics (a log) replace the result
        kin_mask, kin_o, kin_n = ov.kin_mask, ov.kin, out.kin
        for b in range(lo, hi):
            if use_skip and skip[b]:
                continue
            for i in range(V):
                if kin_mask[b, i]:
                    for k in range(5):
                        kin_n[k, b, i] = kin_o[b, i, k]
    return bad


@njit(cache=True, error_model="numpy", inline="always")
def bookkeeping_rows(lo, hi, skip, st, ep, ov, c, tgt, ga, lc, out):
    """Phase 7, bookkeeping on the new state ``out`` (whose ``kin`` the integration wrote): the
    host's phase from its position where a policy or a log drives it, the merge and
    interaction steps, the side-by-side (standoff) count, and the driver state of the step's
    decisions (``tgt``, ``ga``, ``lc`` of phases 2-4)."""
    x, length = st.kin[0], ep.length
    dec_a, nch_a, nz_a, ps_a = tgt[0], tgt[1], tgt[2], tgt[5]
    frc_a = ga[3]
    t0_a, y0_a, dur_a, mode_a = lc[0], lc[1], lc[2], lc[3]
    act_mask, kin_mask, use_act, use_kin = ov.act_mask, ov.kin_mask, ov.use_act, ov.use_kin
    kin_n, dsmall_n, dflt_n, dint_n = out.kin, out.dsmall, out.dflt, out.dint
    gore, edge = c[KC.gore], c[KC.merge_edge]
    use_skip = skip.shape[0] > 0
    for b in range(lo, hi):
        if use_skip and skip[b]:
            continue
        nmode = mode_a[b]
        xh, lh, xt, lt = x[b, 0], length[b, 0], x[b, 1], length[b, 1]
        side = st.dsmall[D_MODE, b] == _SEEK and alongside(xh, lh, xt, lt)
        tn = st.t[b] + 1
        out.t[b] = tn
        xhn, yhn = kin_n[0, b, 0], kin_n[1, b, 0]
        if (use_act and act_mask[b, 0]) or (use_kin and kin_mask[b, 0]):
            gm = _APPROACH if xhn < gore else _SEEK
            if yhn - 0.5 * ep.width[b, 0] < edge - c[KC.intrude]:
                gm = _CHANGING
            if abs(yhn - c[KC.merge_c]) < MERGED_Y_TOL or (nmode == _MERGED and yhn < edge):
                gm = _MERGED
            nmode = gm
        ms = st.dint[D_MERGE, b]
        if ms < 0 and yhn < edge:
            ms = tn
        tg2 = (xhn - lh - kin_n[0, b, 1]) / _mx(kin_n[2, b, 1], MIN_SPEED)
        ist = st.dint[D_INTERACTION, b]
        if ist < 0 and xhn >= gore and abs(tg2) < c[KC.igap]:
            ist = tn
        dsmall_n[D_MODE, b], dsmall_n[D_DECISION, b] = nmode, dec_a[b]
        dflt_n[D_LC_T0, b], dflt_n[D_LC_Y0, b], dflt_n[D_LC_DUR, b] = t0_a[b], y0_a[b], dur_a[b]
        dflt_n[D_NOISE, b] = nz_a[b]
        out.forced[b] = frc_a[b]
        dint_n[D_N_CHANGES, b], dint_n[D_PASS, b] = nch_a[b], ps_a[b]
        dint_n[D_STANDOFF, b] = st.dint[D_STANDOFF, b] + (1 if side else 0)
        dint_n[D_INTERACTION, b], dint_n[D_MERGE, b] = ist, ms


@njit(cache=True, error_model="numpy", inline="always")
def phase_buffers(n, V, L):
    """Scratch arrays of the phases for rows ``0 <= b < n`` (``V`` vehicles, ``L`` main lanes):
    ``(vl, fol, acc, tgt, nb, ga, lc, cmd)`` in the layouts the phase functions document (rows
    of five allocations, so that a step of one scenario does not pay thirty)."""
    f2 = np.empty((4, n, V))
    fl = np.empty((2, n, L))
    f1 = np.empty((12, n))
    i1 = np.empty((9, n), np.int64)
    b1 = np.empty((4, n), np.bool_)
    vl = (fl[0], fl[1])
    fol = (f2[0], f2[1])
    acc = f2[2]
    tgt = (i1[0], i1[1], f1[0], f1[1], f1[2], i1[2])
    nb = (i1[3], i1[4], i1[5], i1[6], f1[3], f1[4], f1[5], f1[6])
    ga = (f1[7], b1[0], b1[1], b1[2], i1[7], b1[3])
    lc = (f1[8], f1[9], f1[10], i1[8], f1[11])
    cmd = (acc, f2[3])
    return vl, fol, acc, tgt, nb, ga, lc, cmd


@njit(cache=True, error_model="numpy")
def _step_rows(lo, hi, skip, st, ep, inp, ov, c, out):
    """Scenarios ``lo <= b < hi`` of :func:`sim_step_kernel`, except those with ``skip[b]`` (an
    empty ``skip``: none): reads rows ``b`` of ``st`` (:data:`KernelState`), ``ep``
    (:data:`KernelEpisode`), ``inp`` (:data:`KernelInputs`) and ``ov`` (:data:`KernelOverrides`),
    writes rows ``b`` of ``out`` (a :data:`KernelState`) through the phases of the module
    docstring, in order; returns whether an applied action was non-finite. Rows are
    independent of each other."""
    vl, fol, acc, tgt, nb, ga, lc, cmd = phase_buffers(hi, st.kin.shape[2], ep.lanes.shape[0])
    virtual_leaders_rows(lo, hi, skip, st, ep, inp, c, vl)
    leaders_rows(lo, hi, skip, st, ep, c, vl, fol)
    car_following_rows(lo, hi, skip, st, ep, c, fol, acc)
    target_decision_rows(lo, hi, skip, st, ep, inp, c, fol, acc, tgt)
    merge_lane_neighbours_rows(lo, hi, skip, st, ep, c, nb)
    gap_acceptance_rows(lo, hi, skip, st, ep, ov, c, tgt, nb, ga)
    lane_change_rows(lo, hi, skip, st, ep, ov, c, ga, lc)
    cooperation_rows(lo, hi, skip, st, ep, c, tgt, ga, lc, cmd)
    bad = integrate_rows(lo, hi, skip, st, ep, ov, c, cmd, out)
    bookkeeping_rows(lo, hi, skip, st, ep, ov, c, tgt, ga, lc, out)
    return bad


@njit(cache=True, error_model="numpy")
def sim_step_kernel(st, ep, inp, ov, c):
    """One step of every scenario (see :func:`merge_env.sim.simulator.sim_step`); ``B``
    scenarios, ``V`` vehicles, ``L`` main lanes.

    Args:
        st: :data:`KernelState`, the state now: ``t (B,)`` int64 steps since reset, ``kin (5, B, V)``
            ``x, y, v, a, vy`` of the :class:`merge_env.sim.state.SceneState`; ``dflt (4, B)``
            ``lc_t0, lc_y0, lc_dur, noise``, ``dint (5, B)`` int64 ``n_changes, pass_steps,
            standoff_steps, interaction_step, merge_step``, ``dsmall (2, B)`` int8 ``host_mode,
            decision``, ``forced (B,)`` bool (:class:`merge_env.sim.state.DriverState`).
        ep: :data:`KernelEpisode`: ``length, width (B, V)`` [m], ``present (B, V)`` bool;
            ``pf (7, B, V)`` IDM ``v0, T, a, b, s0``, lane-keeping ``home_center`` and ``idm_scale``;
            ``pb (7, B)`` ``crit_lead, crit_lag, lc_dur, nudge, host_desired, patience,
            courtesy``; ``pi (2, B, V)`` int64 fixed leader slot (-1: virtual,
            :data:`LEADER_SEARCH`: searched) and clipped lane index; ``lanes (L,)`` lane numbers
            (float); ``pl (3, B, L)`` virtual leaders' ``vl_x0`` [m], ``lane_speed`` [m/s] and
            ``cos(wave_phase)``; ``om (B,)`` wave angular frequency [rad/s].
        inp: :data:`KernelInputs`: ``cph, sph (B, L)`` cos and sin of the wave phase now
            (numpy's, so that the virtual leaders match the numpy path); ``eps (B,)``
            innovations.
        ov: :data:`KernelOverrides` (overriding actions, imposed kinematics, actuation noise,
            an externally driven host).
        c: packed constants (:func:`merge_env.sim.packing.pack_constants`).

    Returns:
        ``(t, kin, dflt, dint, dsmall, forced, bad)``: the next state in the same layout and
        whether any applied action was non-finite.
    """
    B, V = st.kin.shape[1], st.kin.shape[2]
    out = KernelState(np.empty(B, np.int64), np.empty((5, B, V)), np.empty((len(STATE_FLOAT), B)),
                      np.empty((len(STATE_INT), B), np.int64), np.empty((len(STATE_SMALL), B), np.int8),
                      np.empty(B, np.bool_))
    bad = _step_rows(B - B, B, np.zeros(0, np.bool_), st, ep, inp, ov, c, out)
    return out.t, out.kin, out.dflt, out.dint, out.dsmall, out.forced, bad



@njit(cache=True, error_model="numpy")
def roll_out_kernel(st, ep, phase0, dt, eps_t, host_kin, host, c):
    """``T`` steps of :func:`sim_step_kernel` in one call: every scene with its vehicle ``host``
    placed at ``host_kin[:, k] (n, 5)`` (``x, y, v, a, vy``, its actions the implied ``a, vy``)
    at step ``k``, as :func:`merge_env.sim.step.sim_step` with
    :func:`merge_env.sim.branching.host_override` steps it, every other vehicle driven by its model
    with the innovations ``eps_t[k] (n, N_NOISE)``; the wave's cosine and sine from
    :func:`wave_inputs_kernel` (the caller checks :func:`libm_trig_is_numpy`), no actuation
    noise. The state ``st`` (writable C arrays) is not changed.

    Returns:
        ``(kin_t (T, 5, n, V), bad)``: the kinematics after every step and whether any applied
        action was non-finite.
    """
    T = eps_t.shape[0]
    n, V = st.kin.shape[1], st.kin.shape[2]
    mask = np.zeros((n, V), np.bool_)
    mask[:, host] = True
    kin_ov = np.zeros((n, V, 5))
    act_ov = np.zeros((n, V, 2))
    no_noise = np.zeros((1, 1))
    out = np.empty((T, 5, n, V))
    bad_any = False
    # the flags as run-time booleans, so the step is the one sim_step calls (one compilation of
    # sim_step_kernel for both: its argument types are sim_step's; a literal would be a new type)
    on = T >= 0
    off = not on
    for k in range(T):
        for b in range(n):
            for j in range(5):
                kin_ov[b, host, j] = host_kin[b, k, j]
            act_ov[b, host, 0] = host_kin[b, k, 3]
            act_ov[b, host, 1] = host_kin[b, k, 4]
        _, cph, sph = wave_inputs_kernel(st.t, ep.om, phase0, dt, trig=on)
        eps = np.empty(n)
        for b in range(n):
            eps[b] = eps_t[k, b, 0]
        ov = KernelOverrides(act_mask=mask, act=act_ov, use_act=on, kin_mask=mask, kin=kin_ov,
                             use_kin=on, noise_a=no_noise, use_noise=off, host_external=on)
        t_n, kin_n, dflt, dint, dsm, forced, bad = sim_step_kernel(st, ep, KernelInputs(cph, sph, eps), ov, c)
        bad_any = bad_any or bad
        out[k] = kin_n
        st = KernelState(t_n, kin_n, dflt, dint, dsm, forced)
    return out, bad_any

# ---------------------------------------------------------------- environment outputs
@njit(cache=True, error_model="numpy", inline="always")
def _observe_rows(lo, hi, scene, ego, other, frac, low, high, c, out):
    """Rows ``lo <= b < hi`` of :func:`observe_kernel` into ``out`` (``scene = (x, y, v, a, vy,
    present)``)."""
    x, y, v, a, vy, present = scene
    V = x.shape[1]
    row = np.zeros(OBS_DIM)  # each row writes the same entries; the others (neighbours past n) stay 0
    keys = np.empty(N_NEIGHBOURS)
    order = np.empty(N_NEIGHBOURS, np.int64)
    kall = np.empty(max(V - 3, 0))  # the sort keys of a row
    n = min(N_NEIGHBOURS, V - 3) if V > 3 else 0
    for b in range(lo, hi):
        xe, ye, ve, ae = x[b, ego], y[b, ego], v[b, ego], a[b, ego]
        az = ae * 0.0
        row[OBS_EGO] = xe - c[KC.ramp_end]
        row[OBS_EGO + 1] = ye - c[KC.merge_edge]
        row[OBS_EGO + 2] = ve
        row[OBS_EGO + 3] = ae
        row[OBS_EGO + 4] = vy[b, ego]
        for k in range(2):
            s = other if k == 0 else 2
            p = 1.0 if present[b, s] else 0.0
            o = OBS_PARTNERS + OBS_PARTNER_WIDTH * k
            row[o] = (x[b, s] - xe) * p
            row[o + 1] = (y[b, s] - ye) * p
            row[o + 2] = (v[b, s] - ve) * p
            row[o + 3] = (a[b, s] - az) * p
            row[o + 4] = p
        if n > 0:
            m = V - 3
            fast = n == 4  # the branch-free insertion below is written for 4 neighbours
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
                o = OBS_NEIGHBOURS + OBS_NEIGHBOUR_WIDTH * j
                row[o] = (x[b, s] - xe) * p
                row[o + 1] = (y[b, s] - ye) * p
                row[o + 2] = (v[b, s] - ve) * p
                row[o + 3] = p
        row[OBS_ROAD] = xe - c[KC.gore]
        row[OBS_ROAD + 1] = _ramp_width(xe, c)
        row[OBS_ROAD + 2] = 1.0 if ye < c[KC.merge_edge] else 0.0
        row[OBS_ROAD + 3] = frac[b]
        for k in range(OBS_DIM):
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
    out = np.zeros((B, OBS_DIM), np.float32)
    _observe_rows(0, B, (x, y, v, a, vy, present), ego, other, frac, low, high, c, out)
    return out


@njit(cache=True, error_model="numpy", inline="always")
def _events_rows(lo, hi, skip, scene, c, ev):
    """Rows ``lo <= b < hi`` of :func:`events_kernel` (except ``skip[b]``; empty: none) of ``scene
    = (x, y, v, length, width, present)`` into ``ev = (col (B, 2), offr, rend, ttc)`` (``offr`` /
    ``rend`` untouched for an absent host)."""
    x, y, v, length, width, present = scene
    col, offr, rend, ttc = ev
    V = x.shape[1]
    me, le = c[KC.merge_edge], c[KC.left_edge]
    use_skip = skip.shape[0] > 0
    for b in range(lo, hi):
        if use_skip and skip[b]:
            continue
        # host (slot 0) and target (slot 1) against every other present vehicle, in one loop
        # over the others (no branches: & of the tests, counted over the others: an integer
        # sum vectorises better than a chain of bool |, about 6 ns less per row; any = count > 0)
        x0, y0, l0, w0 = x[b, 0], y[b, 0], length[b, 0], width[b, 0]
        x1, y1, l1, w1 = x[b, 1], y[b, 1], length[b, 1], width[b, 1]
        n0, n1 = 0, 0
        for j in range(V):
            xj, yj, lj, wj, pj = x[b, j], y[b, j], length[b, j], width[b, j], present[b, j]
            n0 += np.int64((j != 0) & pj & bodies_overlap(x0, y0, l0, w0, xj, yj, lj, wj))
            n1 += np.int64((j != 1) & pj & bodies_overlap(x1, y1, l1, w1, xj, yj, lj, wj))
        col[b, 0] = (n0 > 0) & present[b, 0]
        col[b, 1] = (n1 > 0) & present[b, 1]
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
    _events_rows(0, B, _NO_SKIP, (x, y, v, length, width, present), c, (col, offr, rend, ttc))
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
    me, le = c[KC.merge_edge], c[KC.left_edge]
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
def _outputs_rows(lo, hi, skip, px, host, max_steps, c, rw, ev, res):
    """Rows ``lo <= b < hi`` of :func:`vector_outputs_kernel` from ``host = (x, a, vy, t,
    merge_step)`` and the events ``ev = (col, offr, rend, ttc)`` of :func:`_events_rows` into
    ``res = (terms, reward, event, term, trunc)``; rows with ``skip[b]`` (empty: none) get zeros
    and ``False``."""
    x, a, vy, t, merge_step = host
    col, offr, rend, ttc = ev
    terms, reward, event, term, trunc = res
    hz = np.int64(c[KC.horizon])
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
                        offr[b] or rend[b], (term[b] or trunc[b]) and ms < 0, is_host=True, w=rw)
        for k in range(N_REWARD_TERMS):
            terms[k, b] = r[k]
        reward[b] = r[N_REWARD_TERMS]


@njit(cache=True, error_model="numpy")
def vector_outputs_kernel(px, kin, length, width, present, t, merge_step, max_steps, c, rw):
    """Host-env outputs of every scenario after a step (:class:`merge_env.envs.vector_env.RampMergeVectorEnv`).

    Args:
        px: ``(B, V)`` positions before the step [m].
        kin: ``(5, B, V)`` the new scene's kinematics in the order of :data:`KIN_FIELDS`.
        length: ``(B, V)`` body lengths [m].
        width: ``(B, V)`` body widths [m].
        present: ``(B, V)`` presence flags.
        t: ``(B,)`` steps.
        merge_step: ``(B,)`` merge step (-1 before).
        max_steps: truncation limit.
        c: packed constants.
        rw: reward weights.

    Returns:
        ``(terms (N_REWARD_TERMS, B), reward (B,), event (B,) int8, terminated (B,), truncated (B,))``: the
        reward terms of :func:`merge_env.envs.parallel_env.reward_terms` for the host (in the order of
        ``REWARD_TERMS``), their sum (same order, from 0), the event code (``vector_env.EVENTS``)
        and the end flags.
    """
    x, y, v, a, vy = kin[0], kin[1], kin[2], kin[3], kin[4]
    B = x.shape[0]
    col, offr, rend, ttc = _events_all(x, y, v, length, width, present, c)
    terms = np.empty((N_REWARD_TERMS, B))
    reward = np.empty(B)
    event = np.zeros(B, np.int8)
    term = np.zeros(B, np.bool_)
    trunc = np.zeros(B, np.bool_)
    _outputs_rows(0, B, _NO_SKIP, px, (x, a, vy, t, merge_step), max_steps, c, rw, (col, offr, rend, ttc),
                  (terms, reward, event, term, trunc))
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


VectorActions = namedtuple("VectorActions", ("act", "lo", "hi", "full", "mask"))
"""The host actions of a vector-env step: ``act (B, 2)`` as given, the action space's bounds
``lo, hi (2,)``, and the step's action override ``full (B, V, 2)`` / ``mask (B, V)`` bool (host
column True) that the checked actions are copied into."""
ResetRows = namedtuple("ResetRows", (*KernelState._fields, "length", "width", "present", "pf", "pb", "pi",
                                    "pl", "om", "ext_f", "ext_i"))
"""A state (the fields of :data:`KernelState`) with the episode arrays an autoreset replaces
(the fields of :data:`KernelEpisode` but ``lanes``) and the vector env's extra parameters ``ext_f
(B, 2 + L)`` (traffic speed, wave period, wave phase) and ``ext_i (B, 1 + V)`` (seed, lane
index): the env-owned buffers written in place and, with the same layout, the sampled pool
read from."""
VectorSpec = namedtuple("VectorSpec", ("max_steps", "low", "high", "c", "rw", "trig"))
"""Constants of a vector env: truncation limit ``max_steps``, observation bounds ``low, high
(35,)``, packed constants ``c`` and reward weights ``rw``, and ``trig``: the kernel computes the
next wave phase's cosine and sine (:func:`libm_trig_is_numpy`)."""


@njit(cache=True, error_model="numpy")
def _vector_reset(need, src0, dst, pool):
    """Rows ``src0, src0 + 1, ...`` of the pool into the rows flagged in ``need`` of ``dst``
    (both :data:`ResetRows`)."""
    B, V = dst.kin.shape[1], dst.kin.shape[2]
    L = dst.pl.shape[2]
    j = 0
    for b in range(B):
        if not need[b]:
            continue
        s = src0 + j
        j += 1
        dst.t[b] = pool.t[s]
        for k in range(5):
            for i in range(V):
                dst.kin[k, b, i] = pool.kin[k, s, i]
        for k in range(dst.dflt.shape[0]):
            dst.dflt[k, b] = pool.dflt[k, s]
        for k in range(dst.dint.shape[0]):
            dst.dint[k, b] = pool.dint[k, s]
        for k in range(dst.dsmall.shape[0]):
            dst.dsmall[k, b] = pool.dsmall[k, s]
        dst.forced[b] = pool.forced[s]
        for i in range(V):
            dst.length[b, i], dst.width[b, i], dst.present[b, i] = pool.length[s, i], pool.width[s, i], pool.present[s, i]
            for k in range(dst.pf.shape[0]):
                dst.pf[k, b, i] = pool.pf[k, s, i]
            for k in range(dst.pi.shape[0]):
                dst.pi[k, b, i] = pool.pi[k, s, i]
        for k in range(dst.pb.shape[0]):
            dst.pb[k, b] = pool.pb[k, s]
        for k in range(dst.pl.shape[0]):
            for i in range(L):
                dst.pl[k, b, i] = pool.pl[k, s, i]
        dst.om[b] = pool.om[s]
        for k in range(dst.ext_f.shape[1]):
            dst.ext_f[b, k] = pool.ext_f[s, k]
        for k in range(dst.ext_i.shape[1]):
            dst.ext_i[b, k] = pool.ext_i[s, k]


@njit(cache=True, error_model="numpy", inline="always")
def wave_phase(om, t, dt, phase0):
    """The virtual leaders' wave phase [rad] at step ``t`` of a lane: ``om * (t * dt) + phase0``
    (angular frequency ``om`` [rad/s], step length ``dt`` [s], the lane's phase ``phase0``; the
    operations and their order of numpy's ``wave_omega * (t * dt)[:, None] + wave_phase``)."""
    return om * (t * dt) + phase0


@njit(cache=True, error_model="numpy")
def wave_inputs_kernel(t, om, phase0, dt, trig):
    """The wave phase ``(B, L)`` of every lane now (:func:`wave_phase` of steps ``t (B,)``,
    frequencies ``om (B,)``, phases ``phase0 (B, L)``) and, with ``trig``, its cosine and sine
    (``math.cos`` / ``math.sin``: numpy's values only where :func:`libm_trig_is_numpy`; without
    ``trig`` they are ``(0, L)``, for the caller's numpy)."""
    B, L = phase0.shape
    ph = np.empty((B, L))
    n = B if trig else 0
    cph = np.empty((n, L))
    sph = np.empty((n, L))
    for b in range(B):
        for k in range(L):
            p = wave_phase(om[b], t[b], dt, phase0[b, k])
            ph[b, k] = p
            if trig:
                cph[b, k] = math.cos(p)
                sph[b, k] = math.sin(p)
    return ph, cph, sph


@njit(cache=True, error_model="numpy")
def _vector_after(lo, hi, need, px, dst, spec, ev, res, ph_n, inp):
    """Rows ``lo <= b < hi`` after the step of the new state ``dst`` (:data:`ResetRows`):
    events ``ev = (col, offr, rend, ttc)``, reward terms and end flags (rows flagged in
    ``need``: zeros) and observations into ``res = (terms, reward, event, term, trunc, obs)``,
    the next wave phase into ``ph_n`` (with ``spec.trig``, also its cosine and sine into
    ``inp.cph``, ``inp.sph``); returns how many rows ended."""
    terms, reward, event, term, trunc, obs = res
    c, max_steps = spec.c, spec.max_steps
    kin_n, t_n, om, ext_f = dst.kin, dst.t, dst.om, dst.ext_f
    L = ph_n.shape[1]
    x, y, v, a, vy = kin_n[0], kin_n[1], kin_n[2], kin_n[3], kin_n[4]
    _events_rows(lo, hi, need, (x, y, v, dst.length, dst.width, dst.present), c, ev)
    _outputs_rows(lo, hi, need, px, (x, a, vy, t_n, dst.dint[D_MERGE]), max_steps, c, spec.rw, ev,
                  (terms, reward, event, term, trunc))
    frac = np.empty(hi)  # rows lo.. used
    n_end = 0
    dt = c[KC.dt]
    for b in range(lo, hi):
        frac[b] = t_n[b] / max_steps
        if term[b] or trunc[b]:
            n_end += 1
        for k in range(L):
            ph = wave_phase(om[b], t_n[b], dt, ext_f[b, 2 + k])
            ph_n[b, k] = ph
            if spec.trig:
                inp.cph[b, k] = math.cos(ph)
                inp.sph[b, k] = math.sin(ph)
    _observe_rows(lo, hi, (x, y, v, a, vy, dst.present), 0, 1, frac, spec.low, spec.high, c, obs)
    return n_end


def _vector_step(acts, need, src0, st, ep, inp, dst, pool, spec, ph_n, chunk):
    """One step of :class:`merge_env.envs.vector_env.RampMergeVectorEnv` in one call.

    Checks the host actions ``acts`` (:data:`VectorActions`: finite, within the bounds), steps
    every scenario not flagged in ``need`` from the state ``st`` (:data:`KernelState`, episode
    ``ep``, :data:`KernelEpisode`, inputs ``inp``, :data:`KernelInputs`) into the state fields
    of the env-owned buffers ``dst`` (:data:`ResetRows`; :func:`_step_rows`, the host actions
    through ``acts.full`` / ``acts.mask``), then (NEXT_STEP autoreset) writes rows ``src0, src0 +
    1, ...`` of the sampled ``pool`` (:data:`ResetRows`) into the flagged rows of ``dst``, in
    order: the new state and, in place, the episode arrays and the extra parameters. Computes
    events, reward terms, end flags (reset rows: zeros and ``False``), observations of the new
    state and the wave phase ``ph_n (B, L)`` of the next step (with ``spec.trig``: its cosine and
    sine, in place into ``inp.cph``, ``inp.sph``; for a libm whose ``cos`` / ``sin`` equal
    numpy's, see :func:`libm_trig_is_numpy`). Nothing is written before the checks pass, and
    nothing but the state fields of ``dst`` before the step is known to have applied only
    finite actions. ``st.t`` and ``ep.length, width, present`` are read-only views of ``dst``'s
    (so that the step shares the compiled :func:`_step_rows` of :func:`sim_step_kernel`, which
    gets read-only state). Rows are processed in blocks of ``chunk`` (in parallel in
    :func:`vector_step_kernel_parallel`; the values do not depend on the blocks).

    Returns:
        ``(code, row, terms (N_REWARD_TERMS, B), reward, event, terminated, truncated, obs (B, 35) float32,
        n_ended)``: ``code`` 0 on success, 1 non-finite action of scenario ``row``, 2 action of
        ``row`` outside the bounds, 3 a non-finite applied (model) action; ``n_ended`` counts the
        scenarios that terminated or were truncated (reset on the next step).
    """
    B = st.kin.shape[1]
    # every entry is written below (restarted rows: zeros) unless a check fails (then unused)
    terms = np.empty((N_REWARD_TERMS, B))
    reward = np.empty(B)
    event = np.empty(B, np.int8)
    term = np.empty(B, np.bool_)
    trunc = np.empty(B, np.bool_)
    obs = np.empty((B, OBS_DIM), np.float32)
    code, row = _vector_check(acts.act, acts.lo, acts.hi, acts.full)
    if code:
        return code, row, terms, reward, event, term, trunc, obs, 0
    nch = (B + chunk - 1) // chunk
    bad = np.zeros(nch, np.bool_)
    yes = B > 0  # a run-time bool: the same _step_rows specialisation as sim_step_kernel's
    ov = KernelOverrides(act_mask=acts.mask, act=acts.full, use_act=yes, kin_mask=np.zeros((1, 1), np.bool_),
                         kin=np.zeros((1, 1, 5)), use_kin=not yes, noise_a=np.zeros((1, 1)),
                         use_noise=not yes, host_external=yes)
    out = KernelState(dst.t, dst.kin, dst.dflt, dst.dint, dst.dsmall, dst.forced)
    c = spec.c
    for ch in prange(nch):
        lo = ch * chunk
        bad[ch] = _step_rows(lo, min(B, lo + chunk), need, st, ep, inp, ov, c, out)
    if bad.any():
        return 3, 0, terms, reward, event, term, trunc, obs, 0
    _vector_reset(need, src0, dst, pool)
    ev = (np.zeros((B, 2), np.bool_), np.zeros(B, np.bool_), np.zeros(B, np.bool_), np.empty(B))
    res = (terms, reward, event, term, trunc, obs)
    ends = np.zeros(nch, np.int64)
    px = st.kin[0]
    for ch in prange(nch):
        lo = ch * chunk
        ends[ch] = _vector_after(lo, min(B, lo + chunk), need, px, dst, spec, ev, res, ph_n, inp)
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


def compiled_entry(kernel: Any, args: tuple[Any, ...]) -> Any:
    """The compiled entry point of numba dispatcher ``kernel`` for arguments of the types of
    ``args`` (compiled or loaded on the way), or ``kernel`` itself where there is none to take
    (``NUMBA_DISABLE_JIT``, or no overload of exactly these types).

    Calling the entry point skips the dispatcher's typing of the arguments (about 13 us for
    the vector step's ~60 arrays in namedtuples) but checks nothing: a caller may only pass it
    arguments of the same numba types as ``args`` (the same dtypes, dimensions, layouts and
    writeable / aligned flags; the same Python scalar kinds), so it keeps one per set of types
    (:class:`merge_env.envs.vector_env.RampMergeVectorEnv` keys them by its buffers and the
    flags of the arrays that change)."""
    overloads = getattr(kernel, "overloads", None)
    if overloads is None:  # NUMBA_DISABLE_JIT: a plain function
        return kernel
    sig = tuple(kernel.typeof_pyval(a) for a in args)
    if sig not in overloads:
        kernel.compile(sig)
    cres = overloads.get(sig)
    return kernel if cres is None else cres.entry_point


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
