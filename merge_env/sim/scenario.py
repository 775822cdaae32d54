"""The episode's types: the constants of ``B`` scenarios (:class:`SimParams`), their state
(:class:`SimState`), an externally imposed motion (:class:`Override`), and the scene model's
constants the kernels read (:func:`merge_env.sim.packing.kernel_consts`)."""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import TimeConfig
from merge_env.road import RoadGeometry
from merge_env.sim.drivers import DriverParams, DriverPreset
from merge_env.sim.dynamics import DynamicsParams
from merge_env.sim.state import DriverState, SceneState

__all__ = [
    "COOP_DECEL",
    "INTRUDE",
    "N_NOISE",
    "SIGNAL_SPEED",
    "SIGNAL_TIME",
    "Override",
    "SimParams",
    "SimState",
]

N_NOISE = 1
"""Random numbers drawn per scenario and step (the target's utility-noise innovation)."""

INTRUDE = 0.3
"""A body occupies a lane for car following when it reaches this far into the lane band [m]."""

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
