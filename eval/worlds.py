"""The worlds a closed-loop episode runs in (:mod:`eval.closed_loop`).

A world holds the scene of one episode and advances it one step at a time with the host placed
at the next point of the plan being executed (or, once handed over, driven by itself):

* :class:`SimWorld` (simulate mode): the model-driven scene of a sampled scenario, the host
  following plans kinematically (:func:`merge_env.sim.simulator.plan_kinematics`); it can
  branch the simulator for candidate plans with the episode's own random innovations. It is
  one episode of :class:`merge_env.sim.episodes.EpisodeBatch`, the engine of the batched
  closed loop and of :class:`eval.rl.PlanChoiceVecEnv`.
* :class:`ReplayWorld` (replay mode): every vehicle but the host follows a recorded case.

Both expose ``road``, ``length``, ``width`` ``(V,)`` [m], ``max_steps``, ``handed_over`` and
``kinematics()`` ``(V, 4)``, ``present()`` ``(V,)``, ``merge_lane_others()``, ``merged()``, ``merge_step()``,
``branch(plans)``, ``step(host_xy)``, ``hand_over()``, ``terminal()``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from merge_env.road import RoadGeometry, merge_lane_others
from merge_env.sim.branching import BranchResult, plan_kinematics
from merge_env.sim.dynamics import host_end_reasons
from merge_env.sim.episodes import EpisodeBatch
from merge_env.sim.scenario import SimState
from merge_env.sim.state import HOST, SceneState
from merge_env.tracks import Case

if TYPE_CHECKING:  # a type only: eval.closed_loop imports this module
    from eval.closed_loop import ClosedLoopConfig

__all__ = ["ReplayWorld", "SimWorld", "merge_lane_others", "scene_history"]


def scene_history(log: Sequence[NDArray[np.float64]] | NDArray[np.float64], h: int) -> NDArray[np.float64]:
    """``(3, h + 1, 4)`` host / target / front history from a kinematics log of ``(V, 4)``
    frames, given as a list or as one ``(S, V, 4)`` array (the last ``h + 1`` frames; padded by
    repeating the first frame when the log is shorter)."""
    idx = np.maximum(np.arange(len(log) - 1 - h, len(log)), 0)
    if isinstance(log, np.ndarray):  # one array: the rows picked at once, no stacking of frames
        return log[idx, :3].transpose(1, 0, 2)
    return np.stack([log[i][:3] for i in idx], axis=1)


class SimWorld:
    """Simulate mode: the model-driven scene of a sampled scenario, the host following plans
    kinematically; episode 0 of a one-episode :class:`merge_env.sim.episodes.EpisodeBatch`,
    the engine the batched closed loop and the plan-choice vector env run (so an episode here
    is exactly one of theirs).

    Args:
        seed: simulator seed of the scenario.
        cfg: the episode configuration (preset, time, time limit ``max_time``).
    """

    def __init__(self, seed: int, cfg: ClosedLoopConfig) -> None:
        self.cfg = cfg
        self.max_steps = round(cfg.max_time / cfg.time.dt)
        self.engine = EpisodeBatch(cfg.preset, cfg.time, max_steps=self.max_steps,
                                   extra_steps=cfg.time.horizon_steps + 1)
        self.engine.reset({0: int(seed)})
        self.road = self.engine.road
        self.length, self.width = self.engine.bodies(0)

    @property
    def k(self) -> int:
        """Steps taken since the start."""
        return self.engine.step_of(0)

    @property
    def handed_over(self) -> bool:
        """Whether the host is driven by its model."""
        return self.engine.handed_over(0)

    @property
    def sim(self) -> SimState:
        """The current simulator state (a batch of one; a copy)."""
        return self.engine.state(0)

    def kinematics(self) -> NDArray[np.float64]:
        """``(V, 4)`` current ``(x, y, v, a)``."""
        return self.engine.kinematics(0)

    def present(self) -> NDArray[np.bool_]:
        """``(V,)`` which vehicle slots hold a vehicle now."""
        return self.engine.present(0)

    def merge_lane_others(self) -> NDArray[np.float64]:
        """``(V', 3)`` current ``(x, v, length)`` of the merge-lane vehicles but host and target."""
        return self.engine.merge_lane_others(0)

    def merged(self) -> bool:
        """Whether the host's reference point has entered the merge lane."""
        return self.engine.merge_step(0) >= 0

    def merge_step(self) -> int:
        """The merge step (-1 before)."""
        return int(self.engine.merge_step(0))

    def branch(self, plans: NDArray[np.float64]) -> BranchResult:
        """:func:`merge_env.sim.simulator.branch` of ``plans (K, T, 2)`` from now, with the
        innovations the episode itself will use."""
        return self.engine.branch({0: plans})[0]

    def step(self, host_xy: NDArray[np.float64] | None) -> None:
        """One step, the host at ``host_xy (2,)`` (``None``: handed over to its driver model;
        once handed over, the point is ignored)."""
        self.engine.step({0: host_xy})

    def hand_over(self) -> None:
        """The host's driver model takes over: it completes the lane change to the lane centre
        (:func:`merge_env.sim.episodes.handed_over_drivers`)."""
        self.engine.hand_over([0])

    def terminal(self) -> str | None:
        """What ends the episode now (:func:`merge_env.sim.dynamics.host_end_reasons`)."""
        return self.engine.terminal(0)


class ReplayWorld:
    """Replay mode: every vehicle but the host follows a recorded case."""

    def __init__(self, case: Case, cfg: ClosedLoopConfig, road: RoadGeometry) -> None:
        self.cfg = cfg
        self.road = road
        tracks = case.vehicles
        self.frames = np.arange(case.first_frame, case.last_frame + 1)
        self.log, self.present_log = case.scene_log()
        self.length = np.array([tr.length for tr in tracks])
        self.width = np.array([tr.width for tr in tracks])
        self.max_steps = min(self.frames.size - 1, round(cfg.max_time / cfg.time.dt))
        self.k = 0
        self.cur = self.log[0].copy()
        self._merge_step = -1
        self.handed_over = False

    def kinematics(self) -> NDArray[np.float64]:
        """``(V, 4)`` current ``(x, y, v, a)``."""
        return self.cur.copy()

    def present(self) -> NDArray[np.bool_]:
        """``(V,)`` which vehicles of the case are recorded now (the host always)."""
        pres = np.array(self.present_log[self.k], dtype=bool)
        pres[HOST] = True
        return pres

    def merge_lane_others(self) -> NDArray[np.float64]:
        """``(V', 3)`` current ``(x, v, length)`` of the merge-lane vehicles but host and target."""
        return merge_lane_others(self.cur, self.length, self.present_log[self.k], self.road)

    def merged(self) -> bool:
        """Whether the host's reference point has entered the merge lane."""
        return self._merge_step >= 0

    def merge_step(self) -> int:
        """The merge step (-1 before)."""
        return self._merge_step

    def hand_over(self) -> None:
        """From now on the host holds its speed and steers to the merge-lane centre."""
        self.handed_over = True

    def step(self, host_xy: NDArray[np.float64] | None) -> None:
        """One step of the log, the host at ``host_xy (2,)`` (``None`` or handed over: holding
        its speed and steering to the merge-lane centre at 0.5 m/s)."""
        dt = self.cfg.time.dt
        h = self.cur[HOST]
        if host_xy is None or self.handed_over:
            y_goal = float(self.road.lane_center(self.road.merge_lane))
            xy = np.array([h[0] + h[2] * dt, h[1] + float(np.clip(y_goal - h[1], -0.5 * dt, 0.5 * dt))])
        else:
            xy = np.array([float(host_xy[0]), float(host_xy[1])])
        kin = plan_kinematics(xy, h[0], h[2], h[1], dt)
        self.k += 1
        nxt = self.log[self.k].copy()
        nxt[HOST] = kin[:4]
        self.cur = nxt
        if self._merge_step < 0 and kin[1] < self.road.merge_edge:
            self._merge_step = self.k

    def branch(self, plans: NDArray[np.float64]) -> Any:
        """No branch truth in replay mode: ``None``."""
        return None

    def terminal(self) -> str | None:
        """What ends the episode now (:func:`merge_env.sim.dynamics.host_end_reasons`)."""
        pres = self.present()
        c = self.cur
        sc = SceneState.create(
            x=c[None, :, 0], y=c[None, :, 1], v=np.maximum(c[None, :, 2], 0.0),
            length=self.length[None], width=self.width[None], present=pres[None],
        )
        return host_end_reasons(sc, self.road)[0]
