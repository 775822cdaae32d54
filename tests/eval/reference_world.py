"""A test reference for :class:`eval.worlds.SimWorld` and the episode engine
(:class:`merge_env.sim.episodes.EpisodeBatch`): one simulate-mode episode written directly on
:func:`merge_env.sim.step.sim_step` and :func:`merge_env.sim.branching.branch`, without the
engine (its own sampling, innovations, step counter and hand-over), so that the engine's and
the worlds' tests compare against code that does not share theirs. Loaded by file path
(``importlib``), as ``tests/merge_env/sim/reference.py`` is."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.road import merge_lane_others
from merge_env.sim.branching import BranchResult, branch, host_override, plan_kinematics
from merge_env.sim.dynamics import host_end_reasons
from merge_env.sim.episodes import handed_over_drivers
from merge_env.sim.sampling import sample_scenarios
from merge_env.sim.state import HOST
from merge_env.sim.step import sim_step


class ReferenceWorld:
    """Simulate mode: the model-driven scene, the host following plans kinematically."""

    def __init__(self, seed: int, cfg: Any) -> None:
        self.cfg = cfg
        self.max_steps = round(cfg.max_time / cfg.time.dt)
        t = cfg.time.horizon_steps
        self.sim, self.params, eps = sample_scenarios(
            [int(seed)], cfg.preset, None, cfg.time, n_steps=self.max_steps + t + 1
        )
        self.eps = eps[0]
        self.road = self.params.road
        sc = self.sim.scene
        self.length = np.array(sc.length[0])
        self.width = np.array(sc.width[0])
        self.k = 0
        self.handed_over = False

    def kinematics(self) -> NDArray[np.float64]:
        """``(V, 4)`` current ``(x, y, v, a)``."""
        return self.sim.scene.kinematics()[0]

    def present(self) -> NDArray[np.bool_]:
        """``(V,)`` which vehicle slots hold a vehicle now."""
        return np.array(self.sim.scene.present[0], dtype=bool)

    def merge_lane_others(self) -> NDArray[np.float64]:
        """``(V', 3)`` current ``(x, v, length)`` of the merge-lane vehicles but host and target."""
        return merge_lane_others(self.kinematics(), self.length, np.asarray(self.sim.scene.present[0]), self.road)

    def merged(self) -> bool:
        """Whether the host's reference point has entered the merge lane."""
        return bool(self.sim.drivers.merge_step[0] >= 0)

    def merge_step(self) -> int:
        """The merge step (-1 before)."""
        return int(self.sim.drivers.merge_step[0])

    def branch(self, plans: NDArray[np.float64]) -> BranchResult:
        """:func:`merge_env.sim.simulator.branch` of ``plans (K, T, 2)`` from now, with the
        innovations the episode itself will use."""
        t = plans.shape[1]
        return branch(self.sim, self.params, plans, eps=self.eps[self.k : self.k + t])

    def step(self, host_xy: NDArray[np.float64] | None) -> None:
        """One step, the host at ``host_xy (2,)`` (``None``: handed over to its driver model)."""
        sc = self.sim.scene
        ov = None
        if host_xy is not None and not self.handed_over:
            kin = plan_kinematics(host_xy[None], sc.x[:, HOST], sc.v[:, HOST], sc.y[:, HOST], self.cfg.time.dt)
            ov = host_override(kin, sc.n_vehicles)
        elif not self.handed_over:
            self.hand_over()
        self.sim = sim_step(self.sim, self.params, self.eps[self.k][None], ov)
        self.k += 1

    def hand_over(self) -> None:
        """The host's driver model takes over: it completes the lane change to the lane centre
        (:func:`merge_env.sim.episodes.handed_over_drivers`)."""
        if self.handed_over:
            return
        self.sim = handed_over_drivers(self.sim, self.road, self.cfg.time.dt)
        self.handed_over = True

    def terminal(self) -> str | None:
        """What ends the episode now (:func:`merge_env.sim.dynamics.host_end_reasons`)."""
        return host_end_reasons(self.sim.scene, self.road)[0]
