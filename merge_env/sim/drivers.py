"""Driver models for the vehicles no policy controls, and their calibrated presets.

Three models, all pure vectorised functions over ``(B,)`` or ``(B, V)`` arrays:

* **Main-lane IDM** (:func:`idm_accel`): the Intelligent Driver Model (Treiber, Hennecke &
  Helbing 2000) with heterogeneous per-driver parameters, plus lane keeping. Each lane's first
  vehicle follows a *virtual leader* that stands for the downstream bottleneck (its speed is the
  preset's traffic speed, with a stop-and-go oscillation in congestion), so main-lane speeds match
  the measured ones although the IDM desired speeds are motorway speeds.
* **Interactive target** (:func:`target_utility`, :func:`update_decision`): a logistic choice
  between yielding and passing with hysteresis (see :class:`TargetModel` for every coefficient).
* **Merging host** (:class:`HostModel`, :func:`lane_change_profile`): gap acceptance with
  log-normal critical lead / lag gaps, a lateral nudge toward the merge lane while seeking, a
  forced merge (relaxed thresholds) near the ramp end, and a quintic (minimum-jerk) lane change of
  log-normal duration.

Presets (:data:`PRESETS`, :func:`get_preset`) take their inputs from docs/DESIGN.md section 4a (facts
measured on NGSIM by published analyses); values marked *inferred* there are modelling choices.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.road import RoadGeometry
from merge_env.sim.draws import (
    ClippedLogNormal,
    ClippedNormal,
    Dims,
    Layout,
    Per,
    Sampled,
    ScaledNormal,
    Uniform,
    draw,
    sampled,
)
from merge_env.sim.kernels import IDM_MIN_GAP, PASS_ACCEL_GAIN, STANDOFF_CLIP, TG_CLIP, quintic
from merge_env.sim.preset_files import load_preset
from merge_env.sim.state import TargetDecision

__all__ = [
    "DRIVER_DRAWS",
    "INATTENTIVE_SHARE",
    "PRESETS",
    "DriverParams",
    "DriverPreset",
    "HostModel",
    "IDMDistribution",
    "TargetModel",
    "get_preset",
    "idm_accel",
    "lane_change_profile",
    "preset_from_file",
    "preset_label",
    "sample_driver_params",
    "target_utility",
    "update_decision",
]


def _check(cls: str, obj: Any) -> None:
    """Every number field (and tuple item) of ``obj`` is a real number and finite."""
    for f in fields(obj):
        val = getattr(obj, f.name)
        items = val if isinstance(val, tuple) else (val,)
        for v in items:
            if isinstance(v, str | bool) or not isinstance(v, float | int | np.floating | np.integer):
                if isinstance(val, tuple) or f.type in ("float", "int"):
                    raise ValueError(f"{cls}.{f.name}: must be a number, got {v!r}")
                continue
            if not math.isfinite(v):
                raise ValueError(f"{cls}.{f.name}: must be finite, got {val!r}")


def _check_range(cls: str, name: str, pair: tuple[float, float], positive: bool = True) -> None:
    """A ``(lo, hi)`` range: ``lo <= hi`` (and ``lo > 0`` where ``positive``, else ``lo >= 0``)."""
    if len(pair) != 2:
        raise ValueError(f"{cls}.{name}: must be (lo, hi), got {pair!r}")
    lo, hi = pair
    if not ((lo > 0) if positive else (lo >= 0)) or not lo <= hi:
        need = "0 < lo <= hi" if positive else "0 <= lo <= hi"
        raise ValueError(f"{cls}.{name}: need {need}, got {pair}")


def _check_signs(cls: str, obj: Any, positive: tuple[str, ...], nonneg: tuple[str, ...]) -> None:
    for name in positive:
        if not getattr(obj, name) > 0:
            raise ValueError(f"{cls}.{name}: must be positive, got {getattr(obj, name)!r}")
    for name in nonneg:
        if not getattr(obj, name) >= 0:
            raise ValueError(f"{cls}.{name}: must be >= 0, got {getattr(obj, name)!r}")


# ----------------------------------------------------------------------------- IDM
def idm_accel(
    v: NDArray[np.float64],
    gap: NDArray[np.float64],
    dv: NDArray[np.float64],
    v0: NDArray[np.float64],
    T: NDArray[np.float64],
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    s0: NDArray[np.float64],
    delta: float | NDArray[np.float64] = 4.0,
) -> NDArray[np.float64]:
    """Intelligent Driver Model acceleration (broadcasting over any shape).

    ``a_IDM = a [1 - (v/v0)^delta - (s*/s)^2]``, ``s* = s0 + max(0, v T + v dv / (2 sqrt(a b)))``.

    Args:
        v: own speed [m/s].
        gap: bumper-to-bumper gap to the leader [m] (``inf`` for a free road); floored at
            :data:`merge_env.sim.kernels.IDM_MIN_GAP` (0.1 m).
        dv: approach rate ``v - v_leader`` [m/s].
        v0: desired speed [m/s]. T: desired time headway [s]. a: maximum acceleration [m/s^2].
        b: comfortable deceleration [m/s^2]. s0: jam distance [m]. delta: free-road exponent.

    Returns:
        Acceleration [m/s^2] (unbounded below; the dynamics apply the physical limits).
    """
    s_star = s0 + np.maximum(0.0, v * T + v * dv / (2.0 * np.sqrt(a * b)))
    q = s_star / np.maximum(gap, IDM_MIN_GAP)
    r = v / v0
    if isinstance(delta, float | int) and delta == 4:
        r = r * r
        free = r * r  # (v/v0)^4 by two multiplications (np.power is slow)
    else:
        free = r**delta
    return a * (1.0 - free - q * q)


@dataclass(frozen=True)
class IDMDistribution:
    """Per-driver IDM parameter distribution: independent normals truncated by clipping.

    Defaults are the NGSIM US-101 fit quoted in docs/DESIGN.md section 4a (v0 32 ± 6 m/s,
    T 1.29 ± 0.45 s, a 1.11 ± 0.40 m/s^2, b 1.69 ± 0.87 m/s^2, s0 2.02 ± 0.91 m, delta 4);
    the clip ranges are modelling choices that keep every sampled driver plausible.

    Attributes:
        v0, T, a, b, s0: ``(mean, sd, lo, hi)`` of desired speed [m/s], time headway [s],
            maximum acceleration [m/s^2], comfortable deceleration [m/s^2], jam distance [m].
        delta: free-road exponent (fixed).
    """

    v0: tuple[float, float, float, float] = (32.0, 6.0, 20.0, 44.0)
    T: tuple[float, float, float, float] = (1.29, 0.45, 0.6, 2.5)
    a: tuple[float, float, float, float] = (1.11, 0.40, 0.5, 2.5)
    b: tuple[float, float, float, float] = (1.69, 0.87, 0.8, 4.0)
    s0: tuple[float, float, float, float] = (2.02, 0.91, 1.0, 4.0)
    delta: float = 4.0

    def __post_init__(self) -> None:
        _check("IDMDistribution", self)
        for name in ("v0", "T", "a", "b", "s0"):
            val = getattr(self, name)
            if len(val) != 4:
                raise ValueError(f"IDMDistribution.{name}: must be (mean, sd, lo, hi), got {val!r}")
            mean, sd, lo, hi = val
            if not (0 < lo <= mean <= hi and sd >= 0):
                raise ValueError(f"IDMDistribution.{name}: need 0 < lo <= mean <= hi and sd >= 0, "
                                 f"got {val}")
        if not 0 < self.delta <= 20:
            raise ValueError(f"IDMDistribution.delta: must lie in (0, 20], got {self.delta!r}")

    def sample(self, rng: np.random.Generator, shape: tuple[int, ...]) -> dict[str, NDArray[np.float64]]:
        """Draw ``{v0, T, a, b, s0}`` arrays of ``shape``."""
        out = {}
        for name in ("v0", "T", "a", "b", "s0"):
            mean, sd, lo, hi = getattr(self, name)
            out[name] = np.clip(mean + sd * rng.standard_normal(shape), lo, hi)
        return out


# ----------------------------------------------------------------------------- target
@dataclass(frozen=True)
class TargetModel:
    """Interactive target: logistic yield/pass choice with hysteresis. Every number here is a
    **modelling choice** (the decision is not published in a copyable form, docs/DESIGN.md 4a).

    Utility of yielding (logit units)::

        u = bias + c_gap * tg + c_dv * (v_host - v_target) + c_urgency * urgency
            + c_nudge * nudge + c_standoff * standoff + courtesy + noise

    * ``tg`` = (host rear - target front) / max(v_target, 1) [s]: positive when the host is
      already ahead; clipped to ``[-4, 4]`` s.
    * ``urgency`` = ``clip(1 - d_end / urgency_range, 0, 1)`` with ``d_end`` the host's
      distance to the ramp end [m].
    * ``nudge`` = lateral displacement of the host from its ramp-lane centre toward the merge
      lane, in lane widths, clipped to ``[0, 1]``.
    * ``standoff`` = time the host has spent side by side with the target while seeking [s]
      (drivers give in to a persistent merger), clipped to ``[0, 10]`` s.
    * ``courtesy`` ~ N(0, courtesy_sd) per target driver (latent).
    * ``noise``: AR(1) with coefficient ``noise_rho`` per step and stationary sd ``noise_sd``.

    Hysteresis: undecided -> yield if ``u > enter``; -> pass if ``u < -enter``; a yielding
    target switches to pass only if ``u < -switch`` and a passing one to yield only if
    ``u > switch`` (``switch > enter``); between, the decision persists (standoffs and late
    yields arise when the utility hovers near zero while the host nudges).

    Attributes:
        bias, c_gap [1/s], c_dv [s/m], c_urgency, c_nudge, c_standoff [1/s], courtesy_sd, noise_sd, noise_rho,
        enter, switch: see above.
        urgency_range: distance to the ramp end over which urgency grows from 0 to 1 [m].
        interact_gap: the target starts deciding when ``|tg|`` is below this [s] and the host is
            past the gore.
        pass_headway: factor on the target's time headway while passing (closing the gap).
        pass_speed_gain: factor on its speed-limited acceleration while passing.
        yield_gap: extra distance the yielding target wants behind the host's rear [m].
        yield_headway: factor on the yielding target's time headway behind the host (< 1: the
            new follower accepts a short gap); after the merge it relaxes toward 1 with the
            host's ``relax_time`` (:func:`merge_env.sim.kernels.seek_headway_factor`).
        inattentive_share: share of target drivers in [0, 1] who do not see a cut-in (a
            modelling choice: inattentive / distracted drivers): such a target does not brake
            for a host that is changing lanes or partly over the line, only for one whose whole
            body is in its lane; otherwise it keeps its own decision's acceleration and follows
            its own leader (:func:`merge_env.sim.kernels.target_inattentive`). Which targets
            are inattentive is not a new draw (that would shift every preset's scenario
            draws): the targets whose latent ``courtesy`` lies below its ``inattentive_share``
            quantile (the least courteous drivers are the ones that do not give way;
            :meth:`merge_env.sim.drivers.TargetModel.inattentive_courtesy`). 0 (every shipped calibration): today's model exactly.
        pass_accel_gain: how much a passing target's acceleration (its IDM with ``pass_headway``
            / ``pass_speed_gain``) may exceed its own car following [m/s^2] (issue 24; >= 0, 0:
            a passing target drives no harder than its car following). The default
            :data:`merge_env.sim.kernels.PASS_ACCEL_GAIN` (1.0, every shipped calibration) is
            the model as it was before the field existed.
        pass_alongside_gain: how much more a passing target may accelerate while alongside the
            host (its front past the host's rear, its rear not yet past the host's front, the host
            not merged) [m/s^2] (issue 24; >= 0): its acceleration is at most ``pass_accel_gain
            + pass_alongside_gain`` above its car following there (and at most its passing
            IDM's, ``pass_speed_gain``), so that a pass, once alongside, is completed rather than
            prolonged. 0 (every shipped calibration): off, the model as before.
    """

    bias: float = 0.0
    c_gap: float = 1.4
    c_dv: float = 0.35
    c_urgency: float = 2.0
    c_nudge: float = 1.5
    c_standoff: float = 0.5
    courtesy_sd: float = 0.9
    noise_sd: float = 0.8
    noise_rho: float = 0.97
    enter: float = 0.4
    switch: float = 1.0
    urgency_range: float = 60.0
    interact_gap: float = 2.0
    pass_headway: float = 0.5
    pass_speed_gain: float = 1.3
    yield_gap: float = 1.0
    yield_headway: float = 1.0
    inattentive_share: float = 0.0
    pass_accel_gain: float = PASS_ACCEL_GAIN
    pass_alongside_gain: float = 0.0

    def __post_init__(self) -> None:
        _check("TargetModel", self)
        if not 0 <= self.inattentive_share <= 1:
            raise ValueError(f"TargetModel.inattentive_share: must lie in [0, 1], got {self.inattentive_share!r}")
        if not self.switch >= self.enter >= 0:
            raise ValueError("TargetModel.switch: need switch >= enter >= 0 (hysteresis)")
        if not 0 <= self.noise_rho < 1:
            raise ValueError("TargetModel.noise_rho: must lie in [0, 1)")
        for name in ("urgency_range", "interact_gap", "pass_headway", "pass_speed_gain", "yield_headway"):
            if getattr(self, name) <= 0:
                raise ValueError(f"TargetModel.{name}: must be positive")
        _check_signs("TargetModel", self, (), ("courtesy_sd", "noise_sd", "yield_gap", "pass_accel_gain",
                                               "pass_alongside_gain"))

    def inattentive_courtesy(self) -> float:
        """The ``inattentive_share`` quantile of the courtesy law N(0, ``courtesy_sd``) [logit
        units]: a target whose courtesy lies below it is inattentive (with a share strictly
        between 0 and 1; a share of 0 makes none, 1 every target inattentive,
        :func:`merge_env.sim.kernels.target_inattentive`). Finite: 0.0 where the share is 0 or 1
        or ``courtesy_sd`` is 0 (no driver lies strictly below the degenerate law's quantile)."""
        if not 0 < self.inattentive_share < 1 or self.courtesy_sd == 0:
            return 0.0
        return NormalDist(0.0, self.courtesy_sd).inv_cdf(self.inattentive_share)


def target_utility(
    model: TargetModel,
    tg: NDArray[np.float64],
    dv: NDArray[np.float64],
    d_end: NDArray[np.float64],
    nudge: NDArray[np.float64],
    courtesy: NDArray[np.float64],
    noise: NDArray[np.float64],
    standoff: NDArray[np.float64] | float = 0.0,
) -> NDArray[np.float64]:
    """Yield utility ``u`` (logit units) of :class:`TargetModel`, all inputs ``(B,)``.

    Args:
        tg: time gap of the host's rear ahead of the target's front [s].
        dv: host speed minus target speed [m/s].
        d_end: host's distance to the ramp end [m].
        nudge: host's lateral displacement toward the merge lane [lane widths].
        standoff: side-by-side time so far [s].
        courtesy: latent courtesy [logit units]. noise: current utility noise [logit units].
    """
    urg = np.minimum(np.maximum(1.0 - d_end / model.urgency_range, 0.0), 1.0)
    return (
        model.bias
        + model.c_gap * np.minimum(np.maximum(tg, -TG_CLIP), TG_CLIP)
        + model.c_dv * dv
        + model.c_urgency * urg
        + model.c_nudge * np.minimum(np.maximum(nudge, 0.0), 1.0)
        + model.c_standoff * np.minimum(np.maximum(standoff, 0.0), STANDOFF_CLIP)
        + courtesy
        + noise
    )


def update_decision(
    model: TargetModel, decision: NDArray[np.int8], u: NDArray[np.float64], active: NDArray[np.bool_]
) -> NDArray[np.int8]:
    """Apply the hysteresis rule of :class:`TargetModel` where ``active``; ``(B,)`` int8."""
    y, p, und = _YIELD, _PASS, _UNDECIDED
    is_u, is_y, is_p = decision == und, decision == y, decision == p
    to_y = active & ((is_u & (u > model.enter)) | (is_p & (u > model.switch)))
    to_p = active & ((is_u & (u < -model.enter)) | (is_y & (u < -model.switch)))
    new = np.where(to_y, np.int8(y), decision)
    return np.where(to_p, np.int8(p), new)


_UNDECIDED, _YIELD, _PASS = (int(m) for m in TargetDecision)


# ----------------------------------------------------------------------------- host
@dataclass(frozen=True)
class HostModel:
    """Merging host: gap acceptance, nudging and forced merge.

    Critical gaps are log-normal per driver (docs/DESIGN.md 4a: I-80 medians lead 0.24 s, lag 0.34 s,
    log-sd about 1.1; US-101 0.29 s / 0.45 s; free flow about 0.5-0.6 s). A gap is accepted
    when the lead time gap (lead's rear minus host front, over host speed) and the lag time gap
    (host rear minus lag's front, over the lag's speed) both exceed the driver's critical gaps
    **and** both space gaps exceed ``min_space`` (a modelling choice: a time gap alone is
    meaningless at crawling speeds). Lane-change durations are log-normal (median 4.5 s on I-80 /
    US-101, 5 s in free flow, within 2-10 s).

    Attributes:
        crit_lead_median, crit_lag_median: critical gap medians [s].
        crit_log_sd: log-sd of the critical gaps; clip range ``crit_range`` [s].
        lc_median, lc_log_sd, lc_range: lane-change duration distribution [s].
        min_space: minimum accepted space gap, lead and lag [m] (modelling choice).
        nudge_max: range of the per-driver lateral nudge toward the merge line while seeking [m]
            (uniform in ``[0.2, nudge_max]``; modelling choice).
        nudge_speed: lateral speed of the nudge [m/s] (modelling choice).
        forced_time: the forced-merge regime starts when the distance to the ramp end is below
            ``forced_time * v + forced_margin`` (modelling choice) [s].
        forced_margin: see above [m].
        forced_factor: factor on critical gaps and ``min_space`` in the forced regime.
        safe_decel: MOBIL-style safety criterion (Kesting, Treiber & Helbing 2007): a gap is
            accepted only if the new follower's IDM deceleration after the insertion stays below
            this [m/s^2] (modelling choice). safe_decel_forced: the same in the forced regime.
        patience: ``(lo, hi)`` uniform range of how long the host keeps trying to merge ahead
            of a target that refuses before dropping behind it [s] (modelling choice; a patient
            host produces side-by-side standoffs and, with growing urgency, late yields).
        speed_ratio: range of the host's initial speed relative to the main-lane traffic speed.
        desired_ratio: range of the host's desired speed on the ramp relative to traffic speed.
        seek_headway: factor on the host's time headway while it seeks a gap and changes lane
            (< 1: a "rolling squeeze" into a short lead gap, as measured on NGSIM; 1 = its own
            headway). After the merge frame the factor relaxes toward 1 with time scale
            ``relax_time`` (:func:`merge_env.sim.kernels.seek_headway_factor`).
        seek_speed_gain: speed above its chosen lead the seeking host aims at [m/s] (a merger
            that accelerates through the lane; its desired speed still caps it).
        relax_time: relaxation time of the headway after the merge [s] (docs/DESIGN.md 4a: gaps relax
            with a time constant of about 7.5 s on US-101).
        sync_distance: distance to the ramp end within which the seeking host synchronises with
            its chosen gap [m] (issue 24: real auxiliary-lane mergers run faster than the
            congested lane beside them). Farther from the end it drives its own speed,
            ``aux_speed_gain`` above its chosen lead and capped by its desired speed, without
            station keeping behind the lead or anticipating the ramp end; the two hand over
            linearly over :data:`merge_env.sim.kernels.SYNC_BLEND` metres
            (:func:`merge_env.sim.kernels.aux_free_weight`). 0 (default): off, the host
            synchronises all along the ramp.
        aux_speed_gain: speed above its chosen merge-lane lead at which the seeking host drives
            beyond ``sync_distance`` [m/s] (no effect while ``sync_distance`` is 0).
        drop_speed: speed below a passing target at which the seeking host drops behind it [m/s]
            (issue 24): while its chosen lead is the target, the target passes and the target's
            rear is not yet ahead of the host's front (alongside, or after ``patience``), the
            host aims ``drop_speed`` below the target's speed (braking at most
            :data:`merge_env.sim.kernels.SEEK_DECEL`) instead of keeping station, and its free
            auxiliary-lane driving pauses. Without it the station keeping's speed offsets
            (``seek_speed_gain`` above the lead, at most ``SEEK_GAIN * SEEK_GAP_CLIP`` below)
            let a host drop behind a passing target at a few tenths of a m/s, so it rode
            alongside toward the ramp end. 0 (default): off, as before.
        seek_jam: factor on the host's jam distance ``s0`` while it seeks and changes lane,
            relaxing toward 1 after the merge frame like ``seek_headway``
            (:func:`merge_env.sim.kernels.seek_headway_factor`; issue 24). At crawling speeds
            the host's desired gap ``s0 + v T`` is mostly ``s0`` (I-80: about 2 m against
            ``v T seek_headway`` under 1 m at 4 m/s), so ``seek_headway`` alone cannot make the
            short accepted lead gaps of congested merges. 1 (default): off, bit for bit as
            before.
        drop_reach: how far behind the host's rear a passing target's front may be for the
            host, its ``patience`` spent, to give up and aim behind it [m] (issue 24). A target
            farther behind stays the host's lag: the host keeps seeking ahead of it (and its
            free auxiliary-lane driving), and drops behind it only once it has come within
            ``drop_reach``. Without it a host whose patience ran out dropped behind the target
            wherever it was (10-20 m behind in the traced US-101 cases), ``drop_speed`` below
            it for several seconds: approach frames with the target as the merger's lag at
            ``state_lag_dv`` = ``drop_speed``, the upper tail that real mergers do not show
            (docs/calibration.md, round 7). 0 (default): off, any distance, as before.
        aux_gain_spread: per-driver spread of ``aux_speed_gain`` [m/s] (issue 24, round 10),
            tied to the host's desired-speed draw (no new draw): the host drives
            ``aux_speed_gain + aux_gain_spread * u`` above its chosen lead beyond
            ``sync_distance``, with ``u = (host_desired - m) / h`` its desired speed's deviation
            from the middle ``m`` of ``desired_ratio`` times the preset's mean traffic speed, in
            units of the half width ``h`` of that range (``u`` in about ``[-1, 1]``, wider by the
            per-scenario traffic speed). Drivers who want to go faster run faster on the free
            auxiliary lane beside a congested lane; a uniform gain made every merger the same few
            m/s faster than its lag (docs/calibration.md, round 10). 0 (default): off, bit for bit
            as before.
        aux_speed_floor: fraction of its desired speed below which the seeking host's free
            auxiliary-lane driving does not aim [-] (issue 24, round 10): beyond
            ``sync_distance`` it aims at ``max(v_lead + gain, aux_speed_floor * host_desired)``
            (the gain as above), so where the merge lane beside it slows (a stop-and-go trough,
            a queue) a driver on the free auxiliary lane keeps its own speed instead of
            following the lane down: mergers much faster than a slow lag, more so for drivers
            who want to go faster, without a faster upper tail. 0 (default): off, bit for bit as
            before.
        pass_gain_cut: how much the seeking host lowers its free auxiliary-lane speed gain
            while its lag is the target and the target has decided to pass [m/s] (issue 24,
            round 10): a driver who sees the vehicle behind it close in to pass eases off and
            lets it by, so the pass takes less relative travel at the host's speed above the
            lane (the gain may fall below 0: the host then drives below its chosen lead's
            speed). 0 (default): off, bit for bit as before.
        drop_floor: fraction of its desired speed below which the host dropping behind a
            passing target alongside (``drop_speed``) does not aim [-] (issue 24, round 14):
            the drop aims at ``max(v_target - drop_speed, drop_floor * host_desired)``. A driver
            letting the car beside it by eases off to slot in behind it, but does not brake far
            below its own pace where the lane beside it is slow (``drop_speed`` below a slow
            target left the merger far below the lane: round 12's tails of the approach speed
            and of the lead's speed difference). 0 (default): off, bit for bit as before.
    """

    crit_lead_median: float = 0.24
    crit_lag_median: float = 0.34
    crit_log_sd: float = 1.1
    crit_range: tuple[float, float] = (0.1, 3.0)
    lc_median: float = 4.5
    lc_log_sd: float = 0.35
    lc_range: tuple[float, float] = (2.0, 10.0)
    min_space: float = 2.5
    nudge_max: float = 0.9
    nudge_speed: float = 0.3
    forced_time: float = 2.0
    forced_margin: float = 10.0
    forced_factor: float = 0.4
    safe_decel: float = 3.0
    safe_decel_forced: float = 5.0
    patience: tuple[float, float] = (0.0, 5.0)
    speed_ratio: tuple[float, float] = (0.6, 0.95)
    desired_ratio: tuple[float, float] = (0.9, 1.2)
    seek_headway: float = 1.0
    seek_speed_gain: float = 0.0
    relax_time: float = 7.5
    sync_distance: float = 0.0
    aux_speed_gain: float = 0.0
    drop_speed: float = 0.0
    seek_jam: float = 1.0
    drop_reach: float = 0.0
    aux_gain_spread: float = 0.0
    aux_speed_floor: float = 0.0
    pass_gain_cut: float = 0.0
    drop_floor: float = 0.0

    def __post_init__(self) -> None:
        _check("HostModel", self)
        for name in ("crit_lead_median", "crit_lag_median", "lc_median", "min_space", "seek_headway",
                     "seek_jam", "relax_time"):
            if getattr(self, name) <= 0:
                raise ValueError(f"HostModel.{name}: must be positive")
        for name in ("crit_range", "lc_range", "speed_ratio", "desired_ratio", "patience"):
            _check_range("HostModel", name, getattr(self, name), positive=name != "patience")
        _check_signs("HostModel", self, ("nudge_speed", "forced_factor", "safe_decel",
                                         "safe_decel_forced"),
                     ("crit_log_sd", "lc_log_sd", "forced_time", "forced_margin",
                      "seek_speed_gain", "sync_distance", "aux_speed_gain", "drop_speed",
                      "drop_reach", "aux_gain_spread", "aux_speed_floor",
                      "pass_gain_cut", "drop_floor"))
        if not self.nudge_max >= 0.2:  # the per-driver nudge is uniform in [0.2, nudge_max]
            raise ValueError(f"HostModel.nudge_max: must be >= 0.2 m, got {self.nudge_max!r}")


def lane_change_profile(tau: NDArray[np.float64]) -> NDArray[np.float64]:
    """Quintic minimum-jerk profile ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` on ``[0, 1]``."""
    return quintic(np.minimum(np.maximum(tau, 0.0), 1.0))


# ----------------------------------------------------------------------------- presets
@dataclass(frozen=True)
class DriverPreset:
    """Traffic, driver and road calibration of one scenario family (docs/DESIGN.md section 4a).

    Attributes:
        name: preset key.
        road: road geometry preset.
        traffic_speed: ``(mean, sd, lo, hi)`` of the main-lane traffic speed per scenario [m/s].
        stop_and_go: relative amplitude of the bottleneck speed oscillation (0 = steady).
        wave_period: ``(lo, hi)`` of its period [s].
        idm: per-driver IDM distribution.
        gap_factor: ``(lo, hi)`` spread of initial headways relative to the IDM equilibrium.
        host: merging-host model. target: interactive-target model.
    """

    name: str
    road: RoadGeometry
    traffic_speed: tuple[float, float, float, float]
    stop_and_go: float = 0.0
    wave_period: tuple[float, float] = (30.0, 60.0)
    idm: IDMDistribution = field(default_factory=IDMDistribution)
    gap_factor: tuple[float, float] = (0.9, 1.6)
    host: HostModel = field(default_factory=HostModel)
    target: TargetModel = field(default_factory=TargetModel)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"DriverPreset.name: must be a non-empty string, got {self.name!r}")
        for name, cls in (("road", RoadGeometry), ("idm", IDMDistribution), ("host", HostModel),
                          ("target", TargetModel)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"DriverPreset.{name}: must be a {cls.__name__}, got "
                                 f"{type(getattr(self, name)).__name__}")
        _check("DriverPreset", self)
        if len(self.traffic_speed) != 4:
            raise ValueError(f"DriverPreset.traffic_speed: must be (mean, sd, lo, hi), got "
                             f"{self.traffic_speed!r}")
        _check_range("DriverPreset", "wave_period", self.wave_period)
        _check_range("DriverPreset", "gap_factor", self.gap_factor)
        mean, sd, lo, hi = self.traffic_speed
        if not (0 < lo <= mean <= hi and sd >= 0):
            raise ValueError(f"DriverPreset.traffic_speed: need 0 < lo <= mean <= hi, sd >= 0, got {self.traffic_speed}")
        if not 0 <= self.stop_and_go < 1:
            raise ValueError("DriverPreset.stop_and_go: must lie in [0, 1)")

    def aux_desired_middle(self) -> float:
        """The middle of the host's desired-speed range at the mean traffic speed [m/s]: the
        ``m`` of :attr:`HostModel.aux_gain_spread` (``desired_ratio``'s middle times
        ``traffic_speed``'s mean)."""
        lo, hi = self.host.desired_ratio
        return 0.5 * (lo + hi) * self.traffic_speed[0]

    def aux_gain_slope(self) -> float:
        """Extra auxiliary-lane speed gain per m/s of host desired speed above
        :meth:`aux_desired_middle` [-]: :attr:`HostModel.aux_gain_spread` over the half width of
        the desired-speed range at the mean traffic speed. 0.0 where the spread is 0 (off) or
        the range is a single value."""
        lo, hi = self.host.desired_ratio
        half = 0.5 * (hi - lo) * self.traffic_speed[0]
        if self.host.aux_gain_spread == 0.0 or half <= 0.0:
            return 0.0
        return self.host.aux_gain_spread / half


def _shipped(name: str) -> DriverPreset:
    """The calibrated preset ``name`` as ``mergebench calibrate`` wrote it (merge_env/sim/calibrations/)."""
    return load_preset(resources.files("merge_env.sim").joinpath("calibrations", f"{name}.json"))


CRITICAL_TAPER = 30.0
"""Length of the critical presets' taper after their acceleration lane [m] (:func:`_critical`)."""


def _critical(base: DriverPreset, name: str, *, accel_lane: float) -> DriverPreset:
    """The critical variant ``name`` of ``base`` (``i80_critical`` of ``i80_congested``,
    ``us101_critical`` of ``us101_moderate``): a modelling choice, the critical scenarios of
    ``mergebench/PlanChoiceCritical-v0`` (:data:`eval.rl.CRITICAL_PRESET`,
    docs/environments/plan-choice.md). Targets whose choice to yield or pass depends mostly on the
    driver (``courtesy_sd`` 3.0, ``bias`` -2.0) and hardly on the host's urgency, nudging or
    persistence (``c_urgency`` 0.5, ``c_nudge`` 0.5, ``c_standoff`` 0.1); a short ramp
    (``accel_lane`` [m] of acceleration lane from the gore, then :data:`CRITICAL_TAPER` of taper);
    smaller initial gaps (``gap_factor`` 0.6-1.1 of the IDM equilibrium). Everything else
    (traffic, drivers, host, the road's other geometry) is ``base``'s.

    ``accel_lane`` [m] is the one site-dependent choice: 35 m on I-80 (hosts start at about
    1-3 m/s), 60 m on US-101 (hosts start near the 15 m/s traffic): with 35 m (about 2.3 s of
    travel there) the hosts ran off the road end whatever the prediction, the oracle's too
    (docs/study.md, "US-101")."""
    road = base.road
    target = dataclasses.replace(base.target, bias=-2.0, courtesy_sd=3.0, c_urgency=0.5, c_nudge=0.5,
                                 c_standoff=0.1)
    short = dataclasses.replace(road, ramp_end=road.gore + accel_lane,
                                taper_end=road.gore + (accel_lane + CRITICAL_TAPER))
    return dataclasses.replace(base, name=name, road=short, target=target, gap_factor=(0.6, 1.1))


INATTENTIVE_SHARE = 0.6
"""``inattentive_share`` of the inattentive presets (``i80_inattentive``, ``us101_inattentive``;
a modelling choice, issue 22)."""


def _inattentive(base: DriverPreset, name: str) -> DriverPreset:
    """The inattentive variant ``name`` of ``base`` (``i80_inattentive`` of ``i80_critical``,
    ``us101_inattentive`` of ``us101_critical``): a modelling choice (issue 22), the same
    scenarios with :data:`INATTENTIVE_SHARE` of the targets inattentive
    (:attr:`merge_env.sim.drivers.TargetModel.inattentive_share`: the least courteous ones do not
    brake for a host cutting in until its whole body is in their lane). The draws are those of
    ``base`` (the share adds no draw), so a wrong prediction of such a target's choice can cost
    safety."""
    target = dataclasses.replace(base.target, inattentive_share=INATTENTIVE_SHARE)
    return dataclasses.replace(base, name=name, target=target)


PRESETS: dict[str, DriverPreset] = {
    # I-80 5:00-5:30 pm and US-101 7:50-8:05 am: the behaviour parameters are fitted by
    # ``mergebench calibrate`` to NGSIM merge statistics (merge_env/data/references/ngsim_*.json);
    # the fitted values and their provenance live once, in merge_env/sim/calibrations/<name>.json
    # (docs/calibration.md). Inputs of the fit: docs/DESIGN.md section 4a.
    "i80_congested": _shipped("i80_congested"),
    "us101_moderate": _shipped("us101_moderate"),
    # candidate refits of both (issue 24): the host's free auxiliary-lane driving switched on
    # (HostModel.sync_distance, aux_speed_gain) and refitted; closer to the real approach states,
    # not yet the defaults (docs/calibration.md says what they reach and what they miss)
    "i80_congested_aux": _shipped("i80_congested_aux"),
    "us101_moderate_aux": _shipped("us101_moderate_aux"),
    # issue 24 round 10's candidate: us101_moderate_aux with the round-10 host terms
    # (aux_gain_spread, aux_speed_floor, pass_gain_cut) and the target's yield gap searched
    # under the acceptance rule (docs/calibration.md, round 10); not the default
    "us101_moderate_r10": _shipped("us101_moderate_r10"),
    # issue 24 round 11's candidate: us101_moderate_r10 moved for margin on the acceptance rule
    # (the accepted lag gap and the new leader - merger sign; docs/calibration.md, round 11);
    # not the default
    "us101_moderate_r11": _shipped("us101_moderate_r11"),
    # issue 24 round 13's candidate: us101_moderate_r11 with a narrower free auxiliary-lane
    # speed (aux_gain_spread, aux_speed_gain, desired_ratio) that brings state speed p90 in
    # (docs/calibration.md, round 13); not the default
    "us101_moderate_r13": _shipped("us101_moderate_r13"),
    # issue 24 round 15's candidate: us101_moderate_r13 with round 14's target terms
    # (pass_accel_gain, pass_alongside_gain), a shorter patience and a gentler drop, searched
    # under the acceptance rule (docs/calibration.md, round 15); not the default
    "us101_moderate_r15": _shipped("us101_moderate_r15"),
    "free_flow": DriverPreset(
        # Free flow (inferred): ~29 m/s main-lane speed, ramp 15-28 m/s, Treiber's IDM defaults
        # with narrower spreads, critical gaps ~0.5-0.6 s (I-24 free-flow class), LC median 5 s.
        name="free_flow",
        road=RoadGeometry.free_flow(),
        traffic_speed=(27.0, 1.5, 24.0, 30.0),
        stop_and_go=0.0,
        idm=IDMDistribution(
            v0=(33.0, 2.0, 29.0, 38.0), T=(1.5, 0.2, 1.0, 2.0), a=(1.0, 0.15, 0.7, 1.5),
            b=(1.5, 0.2, 1.0, 2.0), s0=(2.0, 0.3, 1.5, 3.0),
        ),
        host=HostModel(crit_lead_median=0.55, crit_lag_median=0.6, crit_log_sd=0.6,
                       lc_median=5.0, speed_ratio=(0.75, 1.0), forced_time=3.0),
        # modelling choice: at motorway speeds time gaps are larger; bias tuned to ~47 % yield
        target=TargetModel(bias=1.4),
    ),
}
PRESETS["i80_critical"] = _critical(PRESETS["i80_congested"], "i80_critical", accel_lane=35.0)
PRESETS["i80_inattentive"] = _inattentive(PRESETS["i80_critical"], "i80_inattentive")
PRESETS["us101_critical"] = _critical(PRESETS["us101_moderate"], "us101_critical", accel_lane=60.0)
PRESETS["us101_inattentive"] = _inattentive(PRESETS["us101_critical"], "us101_inattentive")
"""Registered presets, keyed by name (docs/DESIGN.md section 4a). ``i80_congested`` and
``us101_moderate`` are fitted to NGSIM merge statistics by ``mergebench calibrate``
(docs/calibration.md) and read from the shipped calibration files; ``free_flow`` is set by hand;
``i80_critical`` is ``i80_congested`` made critical by hand (targets that often refuse, a short
ramp, small gaps: the preset of :data:`eval.rl.CRITICAL_PRESET`) and ``us101_critical``
``us101_moderate`` made critical the same way (:func:`_critical`); ``i80_inattentive`` and
``us101_inattentive`` are those with inattentive targets (:func:`_inattentive`; issue 22:
targets that do not brake for a cut-in)."""


def preset_label(preset: DriverPreset) -> str:
    """The label of a preset in simulated case IDs (``sim/<label>/s<seed>``): its name for a
    registered preset as shipped, else ``<name>-<8 hex digits of its contents>``, so presets
    that differ (a calibrated file that kept a shipped name, say) never share case IDs."""
    if PRESETS.get(preset.name) == preset:
        return preset.name
    text = json.dumps(dataclasses.asdict(preset), sort_keys=True, default=str)
    return f"{preset.name}-{hashlib.sha256(text.encode()).hexdigest()[:8]}"


def preset_from_file(path: str | os.PathLike[str]) -> DriverPreset:
    """The preset of a preset file (:func:`merge_env.sim.preset_files.load_preset`) named after
    the file (``cal/us101_v2.json`` -> ``us101_v2``): the file's name labels its cases, not the
    name of the preset it was calibrated from.

    Raises:
        FileNotFoundError, ValueError: as :func:`~merge_env.sim.preset_files.load_preset`.
    """
    return dataclasses.replace(load_preset(path), name=Path(path).stem)


def get_preset(name: str | DriverPreset) -> DriverPreset:
    """Look up a preset by name (a :class:`DriverPreset` is returned unchanged).

    Raises:
        ValueError: for an unknown name, listing the known ones.
    """
    if isinstance(name, DriverPreset):
        return name
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(f"preset: unknown preset {name!r}; known: {sorted(PRESETS)}") from None


# ----------------------------------------------------------------------------- parameters
def _idm(name: str) -> ClippedNormal:
    """The clipped normal of IDM parameter ``name`` of :class:`IDMDistribution`."""
    return ClippedNormal(lambda p: getattr(p.idm, name))


@dataclass(frozen=True, eq=False)
class DriverParams:
    """Sampled per-driver parameters of ``B`` scenarios with ``V`` vehicles.

    Every array field declares its law (:func:`merge_env.sim.draws.sampled`, read from the
    preset) and the fields are drawn in declaration order (:func:`sample_driver_params`, and the
    scene sampler :func:`merge_env.sim.sampling.draw_scenes` after them): a new sampled
    parameter is one field here, plus its name in one kernel list (or the vector env's
    ``EXTRA_DRIVER_FIELDS`` where the kernels do not read it). Declared last, it keeps every
    driver draw before it; the scene's draws (placement, innovations) come after the driver
    parameters' in each stream, so they change: a model change.

    Attributes:
        v0, T, a, b, s0: ``(B, V)`` IDM parameters (see :func:`idm_accel`).
        traffic_speed: ``(B,)`` main-lane bottleneck speed [m/s].
        crit_lead, crit_lag: ``(B,)`` host critical gaps [s].
        lc_dur: ``(B,)`` host lane-change duration [s].
        nudge: ``(B,)`` host lateral nudge amplitude [m].
        host_desired: ``(B,)`` host desired speed on the ramp [m/s].
        patience: ``(B,)`` host patience with a refusing target [s].
        courtesy: ``(B,)`` latent courtesy of the target [logit units].
        wave_period: ``(B,)`` stop-and-go period [s]. wave_phase: ``(B, L)`` phase per main lane.
        lane_speed: ``(B, L)`` bottleneck speed per main lane [m/s].
        delta: IDM exponent (not sampled).
    """

    v0: NDArray[np.float64] = field(metadata=sampled(_idm("v0"), Per.VEHICLE))
    T: NDArray[np.float64] = field(metadata=sampled(_idm("T"), Per.VEHICLE))
    a: NDArray[np.float64] = field(metadata=sampled(_idm("a"), Per.VEHICLE))
    b: NDArray[np.float64] = field(metadata=sampled(_idm("b"), Per.VEHICLE))
    s0: NDArray[np.float64] = field(metadata=sampled(_idm("s0"), Per.VEHICLE))
    traffic_speed: NDArray[np.float64] = field(metadata=sampled(ClippedNormal(lambda p: p.traffic_speed)))
    crit_lead: NDArray[np.float64] = field(metadata=sampled(ClippedLogNormal(
        lambda p: (p.host.crit_lead_median, p.host.crit_log_sd, p.host.crit_range))))
    crit_lag: NDArray[np.float64] = field(metadata=sampled(ClippedLogNormal(
        lambda p: (p.host.crit_lag_median, p.host.crit_log_sd, p.host.crit_range))))
    lc_dur: NDArray[np.float64] = field(metadata=sampled(ClippedLogNormal(
        lambda p: (p.host.lc_median, p.host.lc_log_sd, p.host.lc_range))))
    nudge: NDArray[np.float64] = field(metadata=sampled(Uniform(lambda p: (0.2, p.host.nudge_max))))
    host_desired: NDArray[np.float64] = field(metadata=sampled(
        Uniform(lambda p: p.host.desired_ratio), scale="traffic_speed"))
    patience: NDArray[np.float64] = field(metadata=sampled(Uniform(lambda p: p.host.patience)))
    courtesy: NDArray[np.float64] = field(metadata=sampled(ScaledNormal(lambda p: p.target.courtesy_sd)))
    wave_period: NDArray[np.float64] = field(metadata=sampled(Uniform(lambda p: p.wave_period)))
    wave_phase: NDArray[np.float64] = field(metadata=sampled(Uniform(lambda p: (0.0, 2 * np.pi)), Per.LANE))
    lane_speed: NDArray[np.float64] = field(metadata=sampled(
        Uniform(lambda p: (0.95, 1.05)), Per.LANE, scale="traffic_speed"))
    delta: float

    def take(self, idx: Any) -> DriverParams:
        """Sub-batch (or repeated batch) of scenarios ``idx``."""
        idx = np.asarray(idx)
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        return DriverParams(**{k: (v[idx] if isinstance(v, np.ndarray) else v) for k, v in kw.items()})

    def scenario_dict(self, b: int) -> dict[str, float]:
        """Flat ``{name: float}`` of scenario ``b``'s host/target/traffic parameters (for meta)."""
        out = {}
        for name in ("crit_lead", "crit_lag", "lc_dur", "nudge", "host_desired", "patience", "courtesy",
                     "traffic_speed", "wave_period"):
            out[name] = float(getattr(self, name)[b])
        for name in ("v0", "T", "a", "b", "s0"):
            arr = getattr(self, name)
            out[f"host_{name}"] = float(arr[b, 0])
            out[f"target_{name}"] = float(arr[b, 1])
        return out


DRIVER_DRAWS: tuple[tuple[str, Sampled], ...] = tuple(
    (f.name, f.metadata["sampled"]) for f in fields(DriverParams) if "sampled" in f.metadata)
"""The sampled fields of :class:`DriverParams` with their laws, in draw order."""


def sample_driver_params(
    preset: DriverPreset, rng: np.random.Generator, batch: int, n_vehicles: int, n_lanes: int
) -> DriverParams:
    """Draw the heterogeneous parameters of ``batch`` scenarios from one generator.

    The fields of :class:`DriverParams` in declaration order, each drawing its ``batch x count``
    values at once (:data:`merge_env.sim.draws.Layout.FIELD_MAJOR`; with ``batch = 1`` the
    stream of one scenario of :func:`merge_env.sim.sampling.draw_scenes`).

    Args:
        preset: calibration. rng: generator (same state -> bit-identical draws).
        batch: ``B``. n_vehicles: ``V``. n_lanes: number of main lanes ``L``.
    """
    vals = draw(DRIVER_DRAWS, preset, Dims(batch, n_vehicles, n_lanes), rng, Layout.FIELD_MAJOR)
    return DriverParams(**vals, delta=preset.idm.delta)
