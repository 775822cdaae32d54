"""PettingZoo ``ParallelEnv`` of the ramp merge: agents ``host`` and ``target``.

Env card
========

**Scenario.** An I-80-like ramp merge (:mod:`merge_env.road`): the ``host`` drives on the ramp
(lane 7) and must merge into lane 6, where the ``target`` approaches from behind with its
``front`` vehicle ahead, plus 10 other vehicles in lanes 5 and 6 driven by the IDM
(:mod:`merge_env.sim.drivers`). ``dt`` = 0.1 s (one env step = one simulator step).

**Modes** (``mode=``): ``"simulate"`` (default) draws initial conditions and drivers from the
preset (``preset=``, default ``"i80_congested"``: I-80 congestion fitted to NGSIM merge
statistics, docs/calibration.md); ``reset(options={"case": case})`` (or
``mode="replay"`` with ``case=``) replays a :class:`merge_env.tracks.Case`: every vehicle follows
its log; the controlled agents leave the log from reset; a logged vehicle hands over to its IDM
driver model when its log would run into a deviating vehicle.

**Agents.** ``host`` (vehicle slot 0) and ``target`` (slot 1). Both act every step.

**Actions** (continuous, default; ``float32`` Box, values outside the box raise ``ValueError``):

====== ===== ============================================= ======= ===========
agent  index meaning                                       unit    range
====== ===== ============================================= ======= ===========
host   0     longitudinal acceleration command             m/s^2   [-8, 4]
host   1     lateral speed command (+ toward the ramp)     m/s     [-2.5, 2.5]
target 0     longitudinal acceleration command             m/s^2   [-8, 4]
====== ===== ============================================= ======= ===========

The dynamics further limit jerk (15 m/s^3) and the rate of lateral speed (4 m/s^2).
With ``meta_actions=True`` the spaces are ``Discrete``: host 0 keep (a=0, vy=0), 1 accelerate
(+1.5), 2 brake (-2.0), 3 steer toward the merge lane (vy=-1.0), 4 steer back (vy=+1.0);
target 0 keep, 1 accelerate (+1.5), 2 brake (-2.0).

**Observations** (``float32`` vector of 35, the same layout for both agents; ego = the agent,
other = the other agent, front = the target's front vehicle; ``d*`` = other minus ego):

===== ============================================== ====== ==============
index meaning                                        unit   range
===== ============================================== ====== ==============
0     ego x - ramp end                               m      [-1000, 1000]
1     ego y - merge-lane/ramp boundary (+ = ramp)    m      [-20, 20]
2     ego speed                                      m/s    [0, 60]
3     ego acceleration                               m/s^2  [-20, 20]
4     ego lateral speed                              m/s    [-5, 5]
5-9   other agent dx, dy, dv, a, present(0/1)        SI     see below
10-14 front dx, dy, dv, a, present                   SI     see below
15-30 4 nearest others by abs(dx): dx, dy, dv,       SI     see below
      present each (absent vehicle = 0)
31    ego x - gore                                   m      [-1000, 1000]
32    ramp width at ego x                            m      [0, 10]
33    ego reference point in the merge lane (0/1)    1      [0, 1]
34    elapsed fraction of the time limit             1      [0, 1]
===== ============================================== ====== ==============

Bounds: dx in [-1000, 1000] m, dy in [-20, 20] m, dv in [-60, 60] m/s, a in [-20, 20] m/s^2.

**Rewards** (per step; the named terms are in ``infos[agent]["reward_terms"]`` and sum to the
reward; weights of the default ``"v1"`` preset, :mod:`merge_env.envs.rewards`): ``progress``
+0.01 per metre travelled; ``comfort`` -0.005 a^2; ``lateral`` -0.01 vy^2 (host); ``merge`` +1
on the step the host's reference point enters the merge lane (host); ``headway`` -0.1 while the
host-target time to collision is below 2 s; ``collision`` -10 if the agent's body overlaps
another; ``off_road`` -10 if the host leaves the road or runs out of ramp; ``time`` -0.01 per
step (host); ``no_merge`` -5 on the step the episode ends if the host never merged (host). The
``"v0"`` preset (``reward_weights="v0"``) has no time and no no-merge terms.

**Termination** (both agents together): a collision involving either agent; the host off the
road or at the ramp end without merging; the merge completed and ``horizon`` (3 s) past
(``infos[agent]["event"]`` names it: ``collision``, ``off_road``, ``ramp_end``, ``merged``).
**Truncation**: ``max_cycles`` (default 300 steps = 30 s; ``max_steps`` in the Gymnasium envs) or
the end of a replayed log.

**State** (``state()``, ``state_space``): ``(x, y, v, a)`` of every vehicle slot, flattened
(``4 V`` float64: ``V`` = 13 when simulating, the case's vehicle count when replaying; absent
vehicles are parked far behind the road at ``x`` < -10,000 m). Bounds: ``x`` in [-1e6, 1e6] m,
``y`` in [-1e3, 1e3] m, ``v`` in [0, 1e3] m/s, ``a`` in [-100, 100] m/s^2 (no vehicle reaches
them; logged accelerations may exceed the dynamics' limits).

**Seeding**: ``reset(seed=s)`` re-seeds ``np_random`` and starts the episode of seed ``s`` (the
scenario that ``RampMergeVectorEnv(1).reset(seed=s)`` starts); ``reset()`` continues from
``np_random`` (:mod:`merge_env.envs.seeding`).

**Arguments** (keyword only): the fields of :class:`EnvConfig`, shared with the Gymnasium env
(``mode``, ``preset``, ``road``, ``time``, ``render_mode``, ``meta_actions``, ``case``, ``dyn``,
``end_on_merge``, ``reward_weights``, ``action_clip``), given one by one or as
``config=EnvConfig(...)``, and
``max_cycles`` (``max_steps``: deprecated alias).

Extras: ``road``, ``time``, ``sim_state`` / ``sim_params`` (the pure simulator state and
constants, for :func:`merge_env.sim.simulator.branch`), ``branch(host_plans, rng)``,
``scene_history()``, ``what_if(host_plans, predictor)``.

PettingZoo-style factories: :func:`parallel_env` (this env) and :func:`env` (its AEC conversion),
e.g. for ``pettingzoo.test.max_cycles_test(merge_env.envs.parallel_env)``.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from numpy.typing import NDArray
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from merge_env.config import DEFAULT_TIME, N_NEIGHBOURS, OBS_DIM, Mode, TimeConfig
from merge_env.envs.rewards import REWARD_TERMS, RewardWeights
from merge_env.envs.seeding import (
    check_options,
    check_seed,
    episode_sequences,
    legacy_scenario_seed,
    next_episode_seed,
    scenario_seeds,
)
from merge_env.road import RoadGeometry
from merge_env.sim.branching import BranchResult, branch
from merge_env.sim.drivers import DriverPreset, get_preset
from merge_env.sim.dynamics import DynamicsParams
from merge_env.sim.episodes import EpisodeBatch
from merge_env.sim.kernels import (
    EVENTS,
    event_code,
    events_kernel,
    observe_kernel,
    reward_row,
    reward_rows,
)
from merge_env.sim.packing import kernel_consts
from merge_env.sim.replay import ReplayLog, replay_scenario
from merge_env.sim.sampling import N_VEHICLES, sample_scenarios
from merge_env.sim.scenario import N_NOISE, SimParams, SimState
from merge_env.sim.state import HOST, TARGET, SceneState
from merge_env.tracks import Case

__all__ = [
    "AGENTS",
    "OBS_DIM",
    "EnvConfig",
    "RampMergeParallelEnv",
    "action_space",
    "env",
    "observation_space",
    "observe",
    "parallel_env",
    "real_actions",
    "reward_terms",
    "state_space",
]

AGENTS = ("host", "target")
SLOT = {"host": HOST, "target": TARGET}
_DX, _DY, _DV, _A = 1000.0, 20.0, 60.0, 20.0
OBS_LOW = np.array(
    [-_DX, -_DY, 0.0, -_A, -5.0]
    + [-_DX, -_DY, -_DV, -_A, 0.0] * 2
    + [-_DX, -_DY, -_DV, 0.0] * N_NEIGHBOURS
    + [-_DX, 0.0, 0.0, 0.0],
    dtype=np.float32,
)
OBS_HIGH = np.array(
    [_DX, _DY, 60.0, _A, 5.0]
    + [_DX, _DY, _DV, _A, 1.0] * 2
    + [_DX, _DY, _DV, 1.0] * N_NEIGHBOURS
    + [_DX, 10.0, 1.0, 1.0],
    dtype=np.float32,
)
if OBS_LOW.shape != (OBS_DIM,) or OBS_HIGH.shape != (OBS_DIM,):  # pragma: no cover
    raise ImportError("merge_env.envs.parallel_env: the bounds do not match merge_env.config.OBS_DIM")
HOST_META = np.array([[0.0, 0.0], [1.5, 0.0], [-2.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
TARGET_META = np.array([[0.0], [1.5], [-2.0]])


def observation_space() -> gymnasium.spaces.Box:
    """The ``(35,)`` float32 observation space (see the env card)."""
    return gymnasium.spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)


def action_space(agent: str, dyn: DynamicsParams, meta: bool = False) -> gymnasium.spaces.Space:
    """Action space of ``agent`` (``"host"``: (accel, lateral speed); ``"target"``: (accel,))."""
    if agent == "host":
        if meta:
            return gymnasium.spaces.Discrete(len(HOST_META))
        return gymnasium.spaces.Box(np.array([dyn.a_min, -dyn.vy_max], np.float32),
                                    np.array([dyn.a_max, dyn.vy_max], np.float32), dtype=np.float32)
    if agent == "target":
        if meta:
            return gymnasium.spaces.Discrete(len(TARGET_META))
        return gymnasium.spaces.Box(np.array([dyn.a_min], np.float32), np.array([dyn.a_max], np.float32),
                                    dtype=np.float32)
    raise ValueError(f"agent: unknown agent {agent!r}; agents are {AGENTS}")


STATE_LOW = np.array([-1e6, -1e3, 0.0, -100.0])
STATE_HIGH = np.array([1e6, 1e3, 1e3, 100.0])


def state_space(n_vehicles: int) -> gymnasium.spaces.Box:
    """The ``(4 n_vehicles,)`` float64 space of :meth:`RampMergeParallelEnv.state` (env card)."""
    return gymnasium.spaces.Box(np.tile(STATE_LOW, n_vehicles), np.tile(STATE_HIGH, n_vehicles),
                                dtype=np.float64)


OBS_LOW64 = OBS_LOW.astype(np.float64)
OBS_HIGH64 = OBS_HIGH.astype(np.float64)


def observe(
    scene: SceneState, road: RoadGeometry, ego: int, other: int, frac: NDArray[np.float64],
    consts: NDArray[np.float64],
) -> NDArray[np.float32]:
    """Observation vectors ``(B, 35)`` of vehicle slot ``ego`` (see the env card), computed by
    :func:`merge_env.sim.kernels.observe_kernel`.

    Args:
        scene: ``(B, V)`` scene. road: geometry. ego / other: vehicle slots of the agent and of
        the other agent. frac: ``(B,)`` elapsed fraction of the time limit.
        consts: packed constants of the episode's ``SimParams``
            (:func:`merge_env.sim.simulator.kernel_consts`, for ``road``: the kernel reads the
            road's geometry from them).
    """
    return observe_kernel(scene.x, scene.y, scene.v, scene.a, scene.vy, scene.present, ego, other,
                          np.asarray(frac, dtype=np.float64), OBS_LOW64, OBS_HIGH64, consts)


def reward_terms(
    prev: SceneState, scene: SceneState, ego: int, collided: NDArray[np.bool_],
    host_bad: NDArray[np.bool_], merged_now: NDArray[np.bool_], ttc: NDArray[np.float64],
    weights: RewardWeights | dict[str, float] | str | None = None,
    unmerged_end: NDArray[np.bool_] | bool = False,
) -> dict[str, NDArray[np.float64]]:
    """Named reward terms ``{name: (B,)}`` of vehicle slot ``ego`` for one step (env card;
    :func:`merge_env.sim.kernels.reward_row` with ``weights``, default
    :data:`merge_env.envs.rewards.DEFAULT_REWARD_WEIGHTS`); ``unmerged_end``: ``(B,)`` the
    episode ends with this step and the host never merged."""
    w = RewardWeights.coerce(weights).packed()
    B = scene.batch_size

    def col(z: Any, dtype: Any) -> NDArray[Any]:
        return np.ascontiguousarray(np.broadcast_to(np.asarray(z, dtype), (B,)))

    terms, _ = reward_rows(col(scene.x[:, ego] - prev.x[:, ego], np.float64), col(scene.a[:, ego], np.float64),
                           col(scene.vy[:, ego], np.float64), col(merged_now, np.bool_),
                           col(ttc, np.float64), col(collided, np.bool_), col(host_bad, np.bool_),
                           col(unmerged_end, np.bool_), ego == HOST, w)
    return dict(zip(REWARD_TERMS, terms))


def real_actions(act: Any, where: str) -> NDArray[np.float64]:
    """``act`` as a float64 array, refusing what ``np.asarray(act, float)`` would silently
    change: complex numbers (the imaginary part dropped), strings, booleans, objects.

    Raises:
        ValueError: naming ``where`` and the kind of value.
    """
    arr = np.asarray(act)
    if arr.dtype.kind not in "iuf":
        kinds = {"c": "complex", "b": "boolean", "U": "string", "S": "bytes", "O": "object"}
        raise ValueError(f"{where}: expected real numbers, got {kinds.get(arr.dtype.kind, str(arr.dtype))} "
                         f"values")
    return arr.astype(np.float64, copy=False)


def check_action(agent: str, act: Any, space: gymnasium.spaces.Space, meta: bool,
                 clip: bool = False) -> NDArray[np.float64]:
    """Validate one agent's action; return the continuous command ``(2,)`` (``clip``: a
    continuous action outside the box is clipped into it instead of raising)."""
    if meta:
        try:
            if np.iscomplexobj(act) or isinstance(act, str | bytes | bool | np.bool_):
                raise TypeError
            k = int(act)
        except (TypeError, ValueError):
            raise ValueError(f"actions[{agent!r}]: expected an integer meta-action, got {act!r}") from None
        if np.ndim(act) != 0 or k != act or not 0 <= k < space.n:
            raise ValueError(f"actions[{agent!r}]: meta-action {act!r} outside 0..{space.n - 1}")
        table = HOST_META if agent == "host" else TARGET_META
        cmd = table[k]
    else:
        arr = real_actions(act, f"actions[{agent!r}]")
        if arr.shape != space.shape:
            raise ValueError(f"actions[{agent!r}]: expected shape {space.shape}, got {arr.shape}")
        vals = arr.tolist()  # python floats: cheaper than numpy reductions on 1-2 numbers
        if not all(math.isfinite(z) for z in vals):
            raise ValueError(f"actions[{agent!r}]: non-finite value in {vals}")
        lo_t, hi_t = _tolerant_bounds(space)
        if clip:
            vals = [min(max(z, lo), hi) for z, lo, hi in
                    zip(vals, space.low.tolist(), space.high.tolist())]
        elif any(z < lo or z > hi for z, lo, hi in zip(vals, lo_t, hi_t)):
            lo, hi = space.low, space.high
            raise ValueError(f"actions[{agent!r}]: {vals} outside the action space "
                             f"[{lo.tolist()}, {hi.tolist()}]")
        return np.array([vals[0], vals[1] if len(vals) > 1 else 0.0])
    return np.array([cmd[0], cmd[1] if cmd.shape[0] > 1 else 0.0])


@dataclass(frozen=True, eq=False)
class EnvConfig:
    """The arguments the ramp-merge envs share (:class:`RampMergeParallelEnv`,
    :class:`merge_env.envs.gym_env.RampMergeEnv`), validated on construction.

    The envs take these as keyword arguments (``RampMergeEnv(preset="us101_moderate")``,
    ``gymnasium.make(id, reward_weights={...})``) or whole (``config=EnvConfig(...)``).

    Attributes:
        mode: ``"simulate"`` (sampled scenes) or ``"replay"`` (a case's log; needs ``case`` or
            ``reset(options={"case": ...})``); a :class:`merge_env.config.Mode` after validation.
        preset: driver preset (name or :class:`merge_env.sim.drivers.DriverPreset`).
        road: road geometry (default: the preset's road).
        time: time configuration (step ``dt`` [s], history and horizon).
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        meta_actions: ``Discrete(5)`` meta actions instead of the continuous ``(2,)`` Box.
        case: the case ``reset()`` replays by default in replay mode.
        dyn: vehicle dynamics limits (default ``DynamicsParams(dt=time.dt)``).
        end_on_merge: terminate ``horizon`` after the merge (default: True when simulating,
            False when replaying, so a replay runs to the end of its log).
        reward_weights: :class:`merge_env.envs.rewards.RewardWeights`, a preset name
            (``"v1"``, the default; ``"v0"``: the weights before the time cost and the no-merge
            penalty) or a dict of overrides of the env's default weights.
        action_clip: clip continuous actions into the action space instead of raising
            ``ValueError`` for values outside it (non-finite values still raise); for wrappers
            that pad or rescale actions.

    Compared by identity (a case holds arrays).

    Raises:
        ValueError: an unknown mode or render mode, or replay mode without a case.
    """

    mode: str | Mode = "simulate"
    preset: str | DriverPreset = "i80_congested"
    road: RoadGeometry | None = None
    time: TimeConfig = DEFAULT_TIME
    render_mode: str | None = None
    meta_actions: bool = False
    case: Case | None = None
    dyn: DynamicsParams | None = None
    end_on_merge: bool | None = None
    reward_weights: RewardWeights | dict[str, float] | str | None = None
    action_clip: bool = False

    def __post_init__(self) -> None:
        try:
            m = Mode(self.mode)
        except ValueError:
            raise ValueError(f"mode: must be 'simulate' or 'replay', got {self.mode!r}") from None
        if m is Mode.REPLAY and self.case is None:
            raise ValueError("case: replay mode needs a Case (or pass options={'case': ...} to reset)")
        if self.render_mode not in (None, "rgb_array", "human"):
            raise ValueError(
                f"render_mode: must be None, 'rgb_array' or 'human', got {self.render_mode!r}")
        object.__setattr__(self, "mode", m)
        object.__setattr__(self, "meta_actions", bool(self.meta_actions))
        object.__setattr__(self, "action_clip", bool(self.action_clip))

    @classmethod
    def of(cls, config: EnvConfig | None = None, **options: Any) -> EnvConfig:
        """``config`` (default: all defaults) with the fields in ``options`` replaced.

        Raises:
            ValueError: ``config`` is not an :class:`EnvConfig`, or an invalid field.
            TypeError: an ``options`` key that is not a field (as for any unexpected keyword).
        """
        if config is None:
            return cls(**options)
        if not isinstance(config, cls):
            raise ValueError(f"config: expected an EnvConfig, got {type(config).__name__}")
        return replace(config, **options)


def _tolerant_bounds(space: gymnasium.spaces.Box) -> tuple[list[float], list[float]]:
    """``(low - 1e-6, high + 1e-6)`` of a Box as python floats (computed in the Box's dtype, as
    the array comparison did), cached on the space."""
    b = space.__dict__.get("_mb_tol")
    if b is None or b[0] is not space.low or b[1] is not space.high:
        b = (space.low, space.high, (space.low - 1e-6).tolist(), (space.high + 1e-6).tolist())
        space.__dict__["_mb_tol"] = b
    return b[2], b[3]


class MergeEpisode:
    """One episode (batch 1) of the ramp merge with a set of policy-controlled agents: a shell
    over the episode engine (:class:`merge_env.sim.episodes.EpisodeBatch`, episode 0 of an
    action-driven one), adding the env's seeding, events, observations, rewards and frames.

    The engine shared by :class:`RampMergeParallelEnv` and :class:`merge_env.envs.gym_env.RampMergeEnv`.
    """

    def __init__(self, preset: str | DriverPreset, road: RoadGeometry | None, time: TimeConfig,
                 dyn: DynamicsParams | None, controlled: tuple[str, ...], max_steps: int,
                 end_on_merge: bool | None = None,
                 reward_weights: RewardWeights | dict[str, float] | str | None = None,
                 legacy_seeds: bool = False) -> None:
        self.preset = get_preset(preset)
        self.road = self.preset.road if road is None else road
        if not isinstance(self.road, RoadGeometry):
            raise ValueError(f"road: expected a RoadGeometry, got {type(self.road).__name__}")
        if not isinstance(time, TimeConfig):
            raise ValueError(f"time: expected a TimeConfig, got {type(time).__name__}")
        self.time = time
        self.dyn = DynamicsParams(dt=time.dt) if dyn is None else dyn
        if abs(self.dyn.dt - time.dt) > 1e-12:
            raise ValueError(f"dyn.dt: {self.dyn.dt} differs from time.dt {time.dt}")
        if not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps: must be a positive int, got {max_steps!r}")
        self.max_steps = max_steps
        self.reward_weights = RewardWeights.coerce(reward_weights)
        self._rw = tuple(self.reward_weights.packed().tolist())  # python floats: a cheap scalar path
        self.controlled = controlled
        self.end_on_merge = end_on_merge
        self.legacy_seeds = legacy_seeds  # mergebench/RampMerge-v0's scenario of a seed
        self.engine = EpisodeBatch(self.preset, time, max_steps=max_steps)
        # the engine's current state, constants and step count of episode 0, as of the last
        # reset / step (references, refreshed by them: what the outputs read several times a step)
        self.sim: SimState | None = None
        self.params: SimParams | None = None
        self.t = 0
        self.rng = np.random.default_rng()
        self.case: Case | None = None
        self.log: ReplayLog | None = None
        self.last_event = ""
        self.frames: list[SceneState] = []
        self.keep_frames = True  # False: only the last history_steps + 1 (bounded memory)
        self._consts = np.zeros(0)  # packed constants of the params (set by reset)

    @property
    def released(self) -> NDArray[np.bool_] | None:
        """``(V,)`` the replayed case's vehicles handed over to their driver models (``None``
        when simulating)."""
        return self.engine.released(0) if 0 in self.engine else None

    def release(self, slots: list[int]) -> None:
        """Hand the replayed vehicles ``slots`` to their driver models from now on."""
        self.engine.release(0, slots)

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None, case: Case | None) -> None:
        if seed is not None and (not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"seed: must be a non-negative int or None, got {seed!r}")
        s_scn, s_run = episode_sequences(seed)
        self.rng = np.random.default_rng(s_run)
        self.case = case
        if case is None:
            scn_seed = (legacy_scenario_seed(s_scn) if self.legacy_seeds
                        else int(scenario_seeds(np.random.default_rng(s_scn), 1)[0]))
            sim, params, _ = sample_scenarios([scn_seed], self.preset, self.road, self.time, self.dyn)
            log = None
        else:
            self._check_case(case)
            sim, params, log = replay_scenario(case, self.preset, self.road, self.time, self.dyn,
                                               np.random.default_rng(s_scn), where="options['case']")
        self.engine.remove([0])
        self.engine.start(0, sim, params, rng=self.rng, log=log)
        self.sim, self.params, self.t = self.engine.live_state(0), self.engine.params_of(0), 0
        self.log = log
        self.last_event = ""
        self.frames = [sim.scene]
        # packed constants of the params for the output kernels (observations, events)
        self._consts = kernel_consts(params)

    def _check_case(self, case: Case) -> None:
        if not isinstance(case, Case):
            raise ValueError(f"options['case']: expected a Case, got {type(case).__name__}")
        if abs(case.dt - self.time.dt) > 1e-9:
            raise ValueError(f"options['case']: case dt {case.dt} s differs from the env's {self.time.dt} s")
        if case.n_frames < 2:
            raise ValueError(f"options['case']: case {case.case_id!r} has fewer than 2 frames")
        case.validate()

    # ------------------------------------------------------------------ step
    def step(self, cmds: dict[str, NDArray[np.float64]]) -> dict[str, Any]:
        """Advance one step with validated commands ``{agent: (2,)}``; returns step events."""
        assert self.sim is not None, "reset() first"
        eng = self.engine
        prev = self.sim.scene
        eps = self.rng.standard_normal(N_NOISE)  # the env's stream: innovations, then noise
        eng.step(actions={0: {SLOT[agent]: cmd for agent, cmd in cmds.items()}}, eps={0: eps})
        self.sim = nxt = eng.live_state(0)
        self.t = t = eng.step_of(0)
        sc = nxt.scene
        col_h, col_t, offr_a, rend_a, ttc = events_kernel(sc.x, sc.y, sc.v, sc.length, sc.width, sc.present,
                                                          self._consts)
        col_h, col_t, offr, rend = bool(col_h[0]), bool(col_t[0]), bool(offr_a[0]), bool(rend_a[0])
        ms = int(nxt.drivers.merge_step[0])
        end_merge = (self.log is None) if self.end_on_merge is None else self.end_on_merge
        done_merge = end_merge and ms >= 0 and t >= ms + self.time.horizon_steps
        event = EVENTS[event_code(col_h or col_t, offr, rend, done_merge)]
        limit = self.max_steps if self.log is None else min(self.max_steps, self.log.n_frames - 1)
        self.last_event = event
        self.frames.append(sc)
        if not self.keep_frames and len(self.frames) > self.time.history_steps + 1:
            del self.frames[0]  # what scene_history reads is kept; ~2 KB a step otherwise
        truncated = (not event) and t >= limit
        return {"prev": prev, "col": (col_h, col_t), "bad": offr or rend, "merged_now": ms == t,
                "event": event, "terminated": bool(event), "truncated": truncated, "ttc": ttc,
                "unmerged_end": (bool(event) or truncated) and ms < 0}

    def observe(self, agent: str) -> NDArray[np.float32]:
        ego = SLOT[agent]
        other = TARGET if ego == HOST else HOST
        return observe(self.sim.scene, self.road, ego, other, np.array([self.t / self.max_steps]),
                       self._consts)[0]

    def rewards(self, agent: str, ev: dict[str, Any]) -> tuple[float, dict[str, float]]:
        """``(reward, {term: value})`` of ``agent`` for the step of events ``ev``."""
        ego = SLOT[agent]
        sc, px = self.sim.scene, ev["prev"].x
        is_host = ego == HOST
        r = reward_row(float(sc.x[0, ego]) - float(px[0, ego]), float(sc.a[0, ego]),
                       float(sc.vy[0, ego]), bool(ev["merged_now"]), float(ev["ttc"][0]),
                       bool(ev["col"][0] if is_host else ev["col"][1]), bool(ev["bad"]),
                       ev["unmerged_end"], is_host, self._rw)
        n = len(REWARD_TERMS)
        return r[n], dict(zip(REWARD_TERMS, r[:n]))

    def scene_history(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        h1 = self.time.history_steps + 1
        frames = self.frames[-h1:]
        frames = [frames[0]] * (h1 - len(frames)) + frames
        hist = np.stack([np.stack([f.x[0, :3], f.y[0, :3], f.v[0, :3], f.a[0, :3]], axis=-1)
                         for f in frames], axis=1)  # (3, H1, 4)
        sc = self.sim.scene
        dims = np.stack([sc.length[0, :3], sc.width[0, :3]], axis=-1)
        return hist, dims


class EnvExtras:
    """Accessors shared by the environments (``road``, ``time``, state, branching, what-if)."""

    _ep: MergeEpisode

    def _setup(self, config: EnvConfig, controlled: tuple[str, ...], max_steps: int,
               reward_base: RewardWeights | None = None, legacy_seeds: bool = False) -> None:
        """Keep ``config`` and start the episode engine for the ``controlled`` agents
        (``reward_base``: the weights a dict of overrides applies to, default the ``"v1"``
        preset; ``legacy_seeds``: ``mergebench/RampMerge-v0``'s scenario of a seed)."""
        self.config = config
        self.mode = config.mode
        self.render_mode = config.render_mode
        self.meta_actions = config.meta_actions
        self.action_clip = config.action_clip
        self.default_case = config.case
        self._ep = MergeEpisode(config.preset, config.road, config.time, config.dyn, controlled,
                                max_steps, config.end_on_merge,
                                RewardWeights.coerce(config.reward_weights, reward_base), legacy_seeds)
        self._ep.keep_frames = config.render_mode is not None

    @property
    def road(self) -> RoadGeometry:
        """The road geometry."""
        return self._ep.road

    @property
    def time(self) -> TimeConfig:
        """The time configuration."""
        return self._ep.time

    @property
    def sim_state(self) -> SimState:
        """Current pure simulator state (batch 1); raises before ``reset``."""
        if self._ep.sim is None:
            raise RuntimeError("call reset() first")
        return self._ep.sim

    @property
    def sim_params(self) -> SimParams:
        """Constants of the current episode (batch 1), for :func:`merge_env.sim.simulator.branch`."""
        if self._ep.params is None:
            raise RuntimeError("call reset() first")
        return self._ep.params

    @property
    def episode_frames(self) -> list[SceneState]:
        """Scene states of the episode so far, from reset (for
        :func:`merge_env.envs.render.render_episode_gif`). Kept whole where the env renders
        (``render_mode`` set); with ``render_mode=None`` only the last ``history_steps + 1``
        (what the observations and what-if queries read), so long episodes take bounded
        memory."""
        return list(self._ep.frames)

    def branch(self, host_plans: NDArray[np.float64], rng: np.random.Generator | int = 0) -> BranchResult:
        """:func:`merge_env.sim.simulator.branch` from the current state (nothing is mutated)."""
        return branch(self.sim_state, self.sim_params, host_plans, rng)

    def scene_history(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(history (3, H1, 4), dims (3, 2))`` of host, target, front: ``(x, y, v, a)`` over
        the last ``H1 = time.history_steps + 1`` steps (the last is now; padded by repeating the
        first state when the episode is younger) and ``(length, width)`` [m]."""
        if self._ep.sim is None:
            raise RuntimeError("call reset() first")
        return self._ep.scene_history()

    def what_if(self, host_plans: NDArray[np.float64], predictor: Any) -> Any:
        """Reaction probabilities for ``K`` candidate host plans ``(K, T, 2)`` (or the
        :class:`~merge_env.prediction.prototypes.HostPlans` of ``make_host_plans``) from the
        current state, without advancing the env: :func:`merge_env.prediction.whatif.what_if`
        with the scene's other merge-lane vehicles, so the answer carries every clearance and
        the ramp margin (``WhatIfAnswer.from_result`` hands them to planners)."""
        # imported here: a module-level import would load the prediction stack with every env
        from merge_env.prediction import clearances, whatif

        sc = self.sim_state.scene
        others = clearances.merge_lane_others(sc.kinematics()[0], sc.length[0], sc.present[0], self.road)
        return whatif.what_if(*self.scene_history(), host_plans, predictor, road=self.road,
                              time=self.time, others=others)

    def render(self) -> NDArray[np.uint8] | None:
        """An RGB frame ``(H, W, 3)`` uint8 (``"rgb_array"``) or a window update (``"human"``)."""
        if self._ep.sim is None:
            raise RuntimeError("call reset() before render()")
        return self._render()

    def close(self) -> None:
        """Close the ``"human"`` render window, if one is open."""
        from merge_env.envs import render  # matplotlib: loaded only when rendering

        render.close_human()

    def _render(self) -> NDArray[np.uint8] | None:
        from merge_env.envs import render  # matplotlib: loaded only when rendering

        if self.render_mode is None:  # type: ignore[attr-defined]
            return None
        frame = render.render_frame(self._ep.sim.scene, self.road, t=self._ep.t * self.time.dt)
        if self.render_mode == "human":  # type: ignore[attr-defined]
            render.show_human(frame)
            return None
        return frame


class RampMergeParallelEnv(EnvExtras, ParallelEnv):
    """PettingZoo ParallelEnv of the ramp merge (see the module docstring, the env card)."""

    metadata: ClassVar[dict[str, Any]] = {"name": "mergebench_ramp_merge_v1", "render_modes": ["rgb_array", "human"],
                "render_fps": 10, "is_parallelizable": True}

    def __init__(
        self,
        *,
        config: EnvConfig | None = None,
        max_cycles: int = 300,
        max_steps: int | None = None,
        **options: Any,
    ) -> None:
        if max_steps is not None:
            warnings.warn("RampMergeParallelEnv: max_steps is deprecated, use max_cycles "
                          "(the PettingZoo name)", DeprecationWarning, stacklevel=2)
            max_cycles = max_steps
        self._setup(EnvConfig.of(config, **options), AGENTS, max_cycles)
        self.max_cycles = max_cycles
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        self._obs_space = observation_space()
        self._act_spaces = {a: action_space(a, self._ep.dyn, self.meta_actions) for a in AGENTS}
        case = self.default_case
        self.state_space = state_space(N_VEHICLES if case is None else 3 + len(case.others))
        self._np_random: np.random.Generator | None = None

    @property
    def np_random(self) -> np.random.Generator:
        """The env's generator: re-seeded by ``reset(seed=s)``, drawn from by ``reset()``
        (from OS entropy on first use when never seeded)."""
        if self._np_random is None:
            self._np_random, _ = seeding.np_random()
        return self._np_random

    @functools.cache  # noqa: B019 - spaces must be the same object each call
    def observation_space(self, agent: str) -> gymnasium.spaces.Space:
        if agent not in AGENTS:
            raise ValueError(f"agent: unknown agent {agent!r}; agents are {AGENTS}")
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> gymnasium.spaces.Space:
        if agent not in AGENTS:
            raise ValueError(f"agent: unknown agent {agent!r}; agents are {AGENTS}")
        return self._act_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, NDArray[np.float32]], dict[str, dict[str, Any]]]:
        """Start an episode; ``options={"case": case}`` replays a case (else simulate mode).

        Other option keys are ignored (PettingZoo's API test passes arbitrary options).
        ``seed`` re-seeds :attr:`np_random` and starts the episode of that seed; without it the
        episode seed is drawn from :attr:`np_random` (:mod:`merge_env.envs.seeding`).
        """
        check_seed(seed)
        if seed is not None:
            self._np_random, _ = seeding.np_random(int(seed))
        options = check_options(options)
        case = options.get("case", self.default_case if self.mode is Mode.REPLAY else None)
        self._ep.reset(next_episode_seed(seed, self.np_random), case)
        n_veh = self._ep.sim.scene.n_vehicles
        if self.state_space.shape != (4 * n_veh,):
            self.state_space = state_space(n_veh)
        self.agents = list(AGENTS)
        obs = {a: self._ep.observe(a) for a in self.agents}
        infos = {a: {"reward_terms": dict.fromkeys(REWARD_TERMS, 0.0), "event": ""} for a in self.agents}
        return obs, infos

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Advance one step; ``actions`` must hold an action for every live agent."""
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        if not isinstance(actions, dict):
            raise ValueError(f"actions: expected a dict {{agent: action}}, got {type(actions).__name__}")
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ValueError(f"actions: unknown agent(s) {sorted(unknown)}; live agents {self.agents}")
        missing = set(self.agents) - set(actions)
        if missing:
            raise ValueError(f"actions: missing action(s) for {sorted(missing)}")
        cmds = {a: check_action(a, actions[a], self._act_spaces[a], self.meta_actions, self.action_clip)
                for a in self.agents}
        ev = self._ep.step(cmds)
        obs, rew, term, trunc, infos = {}, {}, {}, {}, {}
        for a in self.agents:
            obs[a] = self._ep.observe(a)
            rew[a], terms = self._ep.rewards(a, ev)
            term[a] = ev["terminated"]
            trunc[a] = ev["truncated"]
            infos[a] = {"reward_terms": terms, "event": ev["event"]}
        if ev["terminated"] or ev["truncated"]:
            self.agents = []
        return obs, rew, term, trunc, infos

    def state(self) -> NDArray[np.float64]:
        """Global state: ``(V, 4)`` kinematics of every vehicle, flattened (in :attr:`state_space`)."""
        return self.sim_state.scene.kinematics()[0].ravel()


def parallel_env(**kwargs: Any) -> RampMergeParallelEnv:
    """PettingZoo-style factory: ``RampMergeParallelEnv(**kwargs)``."""
    return RampMergeParallelEnv(**kwargs)


def env(**kwargs: Any) -> AECEnv:
    """PettingZoo-style factory: the AEC conversion of ``RampMergeParallelEnv(**kwargs)``."""
    return parallel_to_aec(RampMergeParallelEnv(**kwargs))
