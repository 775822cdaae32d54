"""A batched episode engine: many episodes of sampled scenarios stepped and branched together.

One :class:`EpisodeBatch` holds the live episodes of a run, each under a caller-chosen integer
id, and advances **all of them** with one :func:`merge_env.sim.simulator.sim_step` call per
host regime and step (the kernel steps a batch ``B`` of scenes; a scene's next state does not
depend on the other scenes of its batch), and branches the candidate plans of many episodes
in **one** batched roll-out. Episodes join (:meth:`EpisodeBatch.reset`, any time: autoreset)
and leave (:meth:`EpisodeBatch.remove`) independently; each keeps its own step counter and its
own pre-drawn random innovations, so an episode evolves exactly as it would alone
(:class:`eval.worlds.SimWorld`, one episode per simulator) whatever else is in the batch.

Host regimes: an episode's host either follows the points it is given at every
:meth:`EpisodeBatch.step` (``"plan"``, the host placed kinematically,
:func:`merge_env.sim.simulator.host_override`) or, once handed over
(:meth:`EpisodeBatch.hand_over`, or a step given ``None``), is driven by its driver model,
which completes the lane change (``"model"``). The kernel skips the host model only when every
host of its batch is plan-driven, so the two regimes are stepped as separate batches.

Action-driven episodes (:meth:`EpisodeBatch.start`, the engine of
:class:`merge_env.envs.parallel_env.RampMergeParallelEnv` and
:class:`merge_env.envs.gym_env.RampMergeEnv`): a given scene whose policy-driven vehicle slots
(host and/or target) take the actions given at each :meth:`EpisodeBatch.step`, with the
innovations the caller gives (its own generator's stream) and actuation noise from the
caller's generator; with a case's log (:mod:`merge_env.sim.replay`) the other vehicles follow
it until they hand over to their models. Each is stepped as a batch of its own (its road,
dynamics, vehicle count and log are its own).

Batched action-driven groups (:meth:`EpisodeBatch.start_group`, the engine of
:class:`merge_env.envs.vector_env.RampMergeVectorEnv`'s batch-by-batch step): ``B`` scenes
started together under a caller-chosen group name, stepped as **one** batch with per-row
commands and innovations (:class:`RowInputs`); the rows keep their order, and autoreset is
:meth:`EpisodeBatch.restart`: ended episodes leave their rows and fresh scenes take them (a
row's next state does not depend on the other rows, so restarting one changes no other).
The vector env's fused step (:func:`merge_env.sim.kernels.vector_step_kernel`: step, outputs
and autoreset in one compiled call, the state in env-private buffers) is this engine's batched
fast path: the same step kernel, tested bit for bit against this path
(``tests/merge_env/envs/test_vector_env.py``, the ``_init_buffers`` switch;
``tests/merge_env/sim/test_kernels.py``'s ``numpy_path``).

Typical use (the closed loop, :func:`eval.closed_loop.run_episodes`)::

    eng = EpisodeBatch("i80_congested", max_steps=600, extra_steps=31)
    eng.reset({0: 100_000, 1: 100_001})          # id -> simulator seed
    res = eng.branch({0: plans0})                 # id -> BranchResult of plans (K, T, 2)
    eng.step({0: xy0, 1: None})                   # (2,) host point, or None: model-driven
    eng.terminal(0), eng.kinematics(1)            # per-episode views after the step
    eng.remove([0])

    env_eng = EpisodeBatch("i80_congested", max_steps=300)   # the single envs' engine
    env_eng.start(0, sim, params, rng=gen)        # an action-driven scene (batch 1)
    eps = gen.standard_normal(N_NOISE)             # the caller's innovations
    env_eng.step(actions={0: {0: cmd}}, eps={0: eps})  # slot 0 (the host): cmd (2,)

    vec = EpisodeBatch("i80_congested", max_steps=300)       # the vector env's engine
    vec.start_group("envs", range(B), sim, params, rng=gen)  # B scenes, one batch
    vec.step(groups={"envs": RowInputs(mask, act, eps)})    # (B, V), (B, V, 2), (B, N)
    vec.restart([3], [B], new_sim, new_params)  # episode 3 ends, episode B takes its row

Units: positions [m], speeds [m/s], time steps of ``time.dt`` [s].
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, is_dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import DEFAULT_TIME, TimeConfig
from merge_env.road import RoadGeometry, merge_lane_mask, others_of_mask
from merge_env.sim.branching import BranchResult, host_override, plan_kinematics, roll_out_plans
from merge_env.sim.drivers import DriverParams, DriverPreset, get_preset
from merge_env.sim.dynamics import host_end_reasons
from merge_env.sim.kernels import KIN_FIELDS, STATE_FLOAT, STATE_INT, STATE_SMALL
from merge_env.sim.packing import (
    EXTRA_DRIVER_FIELDS,
    attach_kernel_args,
    attach_kinematics,
    joined_kernel_args,
    kernel_args,
    packed_drivers,
    packed_kernel_args,
    packed_kinematics,
    params_from_blocks,
    take_params,
)
from merge_env.sim.replay import ReplayLog, replay_step
from merge_env.sim.sampling import sample_scenarios
from merge_env.sim.scenario import N_NOISE, Override, SimParams, SimState
from merge_env.sim.state import HOST, DriverState, HostMode, SceneState
from merge_env.sim.step import sim_step

__all__ = ["EpisodeBatch", "RowInputs", "cat_batches", "handed_over_drivers"]

_PLAN, _MODEL, _ACT, _GROUP = "plan", "model", "act", "group"


def cat_batches(parts: list[Any]) -> Any:
    """Concatenate batched frozen dataclasses along their batch axis: :class:`SimState`,
    :class:`SimParams`, :class:`~merge_env.sim.state.SceneState`, ... (every ``ndarray``
    field has a leading batch axis, as their ``take`` assumes; other fields are taken from the
    first part). The inverse of ``take``: ``cat_batches([s.take(a), s.take(b)])`` equals
    ``s.take(a + b)``."""
    first = parts[0]
    if len(parts) == 1:
        return first
    kw: dict[str, Any] = {}
    for f in fields(first):
        vals = [getattr(p, f.name) for p in parts]
        v0 = vals[0]
        if isinstance(v0, np.ndarray):
            arr = np.concatenate(vals)
            arr.setflags(write=v0.flags.writeable)
            kw[f.name] = arr
        elif is_dataclass(v0) and not isinstance(v0, type) and _batched(v0):
            kw[f.name] = cat_batches(vals)
        else:
            kw[f.name] = v0
    return type(first)(**kw)


def cat_params(parts: list[SimParams]) -> SimParams:
    """:func:`cat_batches` of parameter batches, with the kernel arguments joined from the
    parts' packed ones (:func:`merge_env.sim.packing.joined_kernel_args`) when they have them,
    so the joined batch is not packed again."""
    out = cat_batches(parts)
    if len(parts) == 1:
        return out
    kargs = joined_kernel_args(parts)
    if kargs is not None:
        attach_kernel_args(out, kargs)
    return out


def _batched(obj: Any) -> bool:
    """Whether a dataclass holds batched arrays (drivers, scene) rather than constants."""
    return any(isinstance(getattr(obj, f.name), np.ndarray) for f in fields(obj))


def handed_over_drivers(sim: SimState, road: RoadGeometry, dt: float) -> SimState:
    """``sim`` with every host handed to its driver model, which completes the lane change to
    the merge-lane centre in 2 s from where the host is: ``MERGED`` within 0.3 m of the lane
    centre, ``CHANGING`` while the body is not yet half a width past the merge edge, else
    ``SEEK`` (:meth:`eval.worlds.SimWorld.hand_over`; ``dt`` [s])."""
    ds, sc = sim.drivers, sim.scene
    y = np.asarray(sc.y[:, HOST], np.float64)
    y_goal = float(road.lane_center(road.merge_lane))
    mode = np.where(np.abs(y - y_goal) < 0.3, int(HostMode.MERGED),
                    np.where(y < road.merge_edge + 0.5 * np.asarray(sc.width[:, HOST]),
                             int(HostMode.CHANGING), int(HostMode.SEEK))).astype(np.int8)
    t_now = np.asarray(sc.t, np.float64) * dt
    return replace(sim, drivers=replace(ds, host_mode=mode, lc_t0=t_now, lc_y0=y.copy(),
                                        lc_dur=np.full(y.shape, 2.0)))


def _splice_rows(full: Any, part: Any, src: NDArray[np.int64], idx: NDArray[np.int64],
                 names: list[str]) -> dict[str, Any]:
    """Copies of the array fields ``names`` of ``full`` (the others, e.g. ``None``, left out)
    with rows ``idx`` set to rows ``src`` of ``part``."""
    out = {}
    for name in names:
        arr = getattr(full, name)
        if isinstance(arr, np.ndarray):
            new = arr.copy()
            new[idx] = getattr(part, name)[src]
            out[name] = new
    return out


def _splice(sim: SimState, params: SimParams, new_sim: SimState, new_params: SimParams,
            src: NDArray[np.int64], idx: NDArray[np.int64]) -> tuple[SimState, SimParams]:
    """Rows ``idx`` of a batch replaced by the scenes ``src`` of ``new_sim`` / ``new_params``
    (one per row, in order): new arrays throughout (nothing of ``sim`` / ``params`` is
    written)."""
    def rows(full: Any, part: Any, names: list[str]) -> dict[str, Any]:
        return _splice_rows(full, part, src, idx, names)

    sc = SceneState(**rows(sim.scene, new_sim.scene, [f.name for f in fields(SceneState)]))
    ds = DriverState(**rows(sim.drivers, new_sim.drivers, [f.name for f in fields(DriverState)]))
    dp = replace(params.drivers, **rows(params.drivers, new_params.drivers, [f.name for f in fields(DriverParams)]))
    pk = rows(params, new_params, ["vl_x0", "seeds", "home_center", "lane_idx", "leader0"])
    return SimState(sc, ds), replace(params, drivers=dp, **pk)


def _splice_stepped(sim: SimState, params: SimParams, src_sim: SimState, src_params: SimParams,
                    src: NDArray[np.int64], idx: NDArray[np.int64]) -> tuple[SimState, SimParams]:
    """:func:`_splice` for a state the engine's last step built (its packed blocks belong to
    the engine alone).

    Rows ``idx`` are written in place into its packed blocks (the arrays behind ``x, y, v, a,
    vy`` and the driver state); the arrays the state shares with earlier states (``t`` is
    rebuilt, ``length``, ``width``, ``present``) and every params array are copied, and the
    packed kernel arguments are spliced instead of re-stacked. Rows ``idx`` of the batch get
    rows ``src`` of ``src_sim`` / ``src_params`` (e.g. a sampled pool, read without building a
    sub-batch). Falls back to :func:`_splice` for states without blocks.
    """
    sc, ds = sim.scene, sim.drivers
    kin, dblk, kargs = packed_kinematics(sc), packed_drivers(ds), packed_kernel_args(params)
    if kin is None or dblk is None or kargs is None:
        return _splice(sim, params, src_sim, src_params, src, idx)
    ns, nd = src_sim.scene, src_sim.drivers
    for k, name in enumerate(KIN_FIELDS):
        kin[k, idx] = getattr(ns, name)[src]
    for names, blk in zip((STATE_FLOAT, STATE_INT, STATE_SMALL), dblk):
        for k, name in enumerate(names):
            blk[k, idx] = getattr(nd, name)[src]
    ds.forced[idx] = nd.forced[src]
    shared = _splice_rows(sc, ns, src, idx, ["t", "length", "width", "present"])
    for arr in shared.values():
        arr.setflags(write=False)
    scene = SceneState(x=sc.x, y=sc.y, v=sc.v, a=sc.a, vy=sc.vy, **shared)
    attach_kinematics(scene, kin)
    # params: splice the packed kernel arguments and make the per-driver fields views of them
    # (one copy per block instead of one per field)
    pf, pb, pi, pl, om, lanes, consts = kargs
    npf, npb, npi, npl, nom, _, _ = kernel_args(src_params)
    pf, pb, pi, pl, om = pf.copy(), pb.copy(), pi.copy(), pl.copy(), om.copy()
    pf[:, idx], pb[:, idx], pi[:, idx] = npf[:, src], npb[:, src], npi[:, src]
    pl[:, idx], om[idx] = npl[:, src], nom[src]
    small = _splice_rows(params.drivers, src_params.drivers, src, idx, list(EXTRA_DRIVER_FIELDS))
    pk = _splice_rows(params, src_params, src, idx, ["seeds", "lane_idx"])
    new_p = params_from_blocks(params, pf, pb, pl, pi, **small, **pk)
    attach_kernel_args(new_p, (pf, pb, pi, pl, om, lanes, consts))
    return SimState(scene, ds), new_p


@dataclass(frozen=True, eq=False)
class RowInputs:
    """One step's inputs of a batched action-driven group (:meth:`EpisodeBatch.start_group`):
    its ``B`` rows in the group's order (:meth:`EpisodeBatch.group_ids`), ``V`` vehicle slots.
    Read during the step only (a caller may reuse the arrays for the next step).

    Attributes:
        act_mask: ``(B, V)`` bool, the policy-driven slots (the others: their driver models).
        actions: ``(B, V, 2)`` float64 commands, (longitudinal acceleration [m/s^2], lateral
            speed [m/s]), read where ``act_mask``.
        eps: ``(B, N_NOISE)`` float64 standard-normal innovations of this step (the caller's
            own stream).
    """

    act_mask: NDArray[np.bool_]
    actions: NDArray[np.float64]
    eps: NDArray[np.float64]


@dataclass(eq=False)
class _Group:
    """Episodes of one host regime, stepped as one batch: state, constants, innovations
    ``(B, S, N_NOISE)`` (``None``: an action-driven episode, its innovations given at each
    step), step counters ``(B,)`` and the episode ids of the rows; an action-driven batch (a
    single episode, or a group: ``batched``) also keeps its actuation-noise generator, a single
    episode its log and its ``(V,)`` handed-over vehicles when it replays a case. ``stepped``:
    the state is the one the engine's last step built (its packed blocks the engine's alone, so
    :meth:`EpisodeBatch.restart` may write rows into them)."""

    sim: SimState
    params: SimParams
    eps: NDArray[np.float64] | None
    k: NDArray[np.int64]
    ids: list[int]
    rng: np.random.Generator | None = None
    log: ReplayLog | None = None
    released: NDArray[np.bool_] | None = None
    batched: bool = False
    stepped: bool = False

    def take(self, rows: Any) -> _Group:
        # a single action-driven episode is never taken (it ends with its batch)
        assert self.eps is not None or self.batched
        rows = np.asarray(rows, np.int64)
        return _Group(self.sim.take(rows), take_params(self.params, rows),
                      None if self.eps is None else self.eps[rows], self.k[rows],
                      [self.ids[r] for r in rows.tolist()], self.rng, batched=self.batched)


def _cat_groups(parts: list[_Group]) -> _Group:
    parts = [p for p in parts if p.ids]
    if len(parts) == 1:
        return parts[0]
    return _Group(cat_batches([p.sim for p in parts]), cat_params([p.params for p in parts]),
                  np.concatenate([p.eps for p in parts]), np.concatenate([p.k for p in parts]),
                  [i for p in parts for i in p.ids])


class EpisodeBatch:
    """Live episodes of sampled scenarios (one preset and time config), stepped and branched
    as batches.

    Args:
        preset: simulator preset (name or :class:`~merge_env.sim.drivers.DriverPreset`).
        time: time discretisation (``dt`` [s]).
        max_steps: the most steps an episode may take (innovations are pre-drawn for
            ``max_steps + extra_steps`` steps, as :class:`eval.worlds.SimWorld` draws them).
        extra_steps: further innovations per episode (a branch at the last step reads
            ``horizon`` more).

    Per-episode views (``kinematics``, ``present``, ...) describe the episode's current state
    (after its last :meth:`step`); they are valid until the next :meth:`step`.
    """

    def __init__(self, preset: str | DriverPreset, time: TimeConfig = DEFAULT_TIME, *,
                 max_steps: int, extra_steps: int = 0) -> None:
        self.preset = get_preset(preset)
        self.time = time
        self.road: RoadGeometry = self.preset.road
        self.max_steps = int(max_steps)
        self.n_eps = int(max_steps) + int(extra_steps)
        self._groups: dict[str, _Group | None] = {_PLAN: None, _MODEL: None}
        self._where: dict[int, tuple[str, int]] = {}
        self._cache: dict[str, dict[str, Any]] = {}

    # ------------------------------------------------------------------ membership
    @property
    def ids(self) -> list[int]:
        """The live episodes' ids (plan-driven first, then model-driven)."""
        return [i for g in self._groups.values() if g is not None for i in g.ids]

    def __len__(self) -> int:
        return len(self._where)

    def __contains__(self, episode: int) -> bool:
        return episode in self._where

    def reset(self, seeds: Mapping[int, int]) -> None:
        """Start new episodes ``{id: simulator seed}`` at step 0 (plan-driven hosts); the seed
        alone decides each scenario (:func:`merge_env.sim.simulator.sample_scenarios`).

        Raises:
            ValueError: an id that is already live, or an invalid seed.
        """
        new = [int(i) for i in seeds]
        if not new:
            return
        dup = [i for i in new if i in self._where]
        if dup:
            raise ValueError(f"EpisodeBatch.reset: episode ids {dup} are already live")
        sim, params, eps = sample_scenarios([int(seeds[i]) for i in new], self.preset, None,
                                            self.time, n_steps=self.n_eps)
        kernel_args(params)  # packed for the new rows only; the joined batch concatenates them
        g = _Group(sim, params, eps, np.zeros(len(new), np.int64), new)
        self._set(_PLAN, g if self._groups[_PLAN] is None else _cat_groups([self._groups[_PLAN], g]))

    def start(self, episode: int, sim: SimState, params: SimParams, *,
              rng: np.random.Generator | None = None, log: ReplayLog | None = None) -> None:
        """Start an action-driven episode ``episode`` at step 0 from a given scene (a batch of
        one: e.g. :func:`merge_env.sim.sampling.sample_scenarios` of one seed, or
        :func:`merge_env.sim.replay.replay_scenario` of a case), stepped as a batch of its own.

        At each :meth:`step` the caller gives its vehicles' actions (``actions``: the slots
        driven by a policy, the others by their models) and its innovations (``eps``); with
        ``log``, every other vehicle follows the log until it hands over to its model
        (:func:`merge_env.sim.replay.replay_step`).

        Args:
            episode: the new episode's id. sim, params: its scene and constants (batch 1;
                their road, dynamics and vehicle count may differ from the batch's).
            rng: the generator of the actuation noise (needed when ``params.dyn.accel_noise``
                > 0; :func:`merge_env.sim.step.sim_step`).
            log: the case's log, frame 0 the scene's first (replay).

        Raises:
            ValueError: an id that is already live, or a batch other than one scene.
        """
        i = int(episode)
        if i in self._where:
            raise ValueError(f"EpisodeBatch.start: episode id {i} is already live")
        if sim.scene.batch_size != 1:
            raise ValueError(f"EpisodeBatch.start: expected one scene, got a batch of {sim.scene.batch_size}")
        released = None if log is None else np.zeros(sim.scene.n_vehicles, bool)
        self._set(f"{_ACT}:{i}", _Group(sim, params, None, np.zeros(1, np.int64), [i], rng, log, released))

    def start_group(self, name: str, episodes: Iterable[int], sim: SimState, params: SimParams, *,
                    rng: np.random.Generator | None = None) -> None:
        """Start a batched action-driven group ``name``: episodes ``episodes`` (``B`` ids, row
        ``r`` of the batch is episode ``episodes[r]``) at step 0 from the scenes ``sim`` /
        ``params`` (batch ``B``; their road, dynamics and vehicle count may differ from the
        engine's), stepped together as **one** batch by :meth:`step`'s ``groups`` (per-row
        commands and innovations: :class:`RowInputs`). Rows keep their order;
        :meth:`restart` replaces ended episodes in place, :meth:`remove` drops rows.

        Args:
            name: the group's name (one live group per name). episodes: the new ids.
            sim, params: the scenes and their constants.
            rng: the generator of the actuation noise (needed when ``params.dyn.accel_noise``
                > 0; drawn ``(B, V)`` at each step by :func:`merge_env.sim.step.sim_step`).

        Raises:
            ValueError: a group ``name`` already live, an id already live or given twice, or
                not as many ids as scenes.
        """
        key = f"{_GROUP}:{name}"
        ids = [int(i) for i in episodes]
        B = sim.scene.batch_size
        if self._groups.get(key) is not None:
            raise ValueError(f"EpisodeBatch.start_group: group {name!r} is already live")
        if len(ids) != B or len(set(ids)) != B:
            raise ValueError(f"EpisodeBatch.start_group: expected {B} distinct ids, got {len(ids)}")
        dup = [i for i in ids if i in self._where]
        if dup:
            raise ValueError(f"EpisodeBatch.start_group: episode ids {dup[:10]} are already live")
        self._set(key, _Group(sim, params, None, np.zeros(B, np.int64), ids, rng, batched=True))

    def restart(self, ended: Iterable[int], episodes: Iterable[int], sim: SimState,
                params: SimParams, src: NDArray[np.int64] | None = None) -> None:
        """Autoreset in a batched group: the live episodes ``ended`` (``n`` ids, all of one
        :meth:`start_group` group) leave their rows and new episodes ``episodes`` (``n`` ids)
        start at step 0 in those rows, from scenes ``src`` (``(n,)`` row indices, default
        ``0..n-1``) of the batch ``sim`` / ``params`` (e.g. a pool sampled ahead; the same road
        and vehicle count as the group's). The other rows are left as they are.

        Where the group's state is the one its last :meth:`step` built, the new rows are
        written into that state's packed arrays in place (a state obtained through
        :meth:`group_state` since that step sees them; earlier states are never written), else
        into copies.

        Raises:
            ValueError: counts that differ, ended episodes not all of one group, or new ids
                that repeat or are already live.
        """
        old, new = [int(i) for i in ended], [int(i) for i in episodes]
        if len(old) != len(new):
            raise ValueError(f"EpisodeBatch.restart: {len(old)} ended episodes, {len(new)} new ids")
        if not old:
            return
        where = [self._where.get(i) for i in old]
        key = where[0][0] if where[0] is not None else ""
        if not key.startswith(f"{_GROUP}:") or any(w is None or w[0] != key for w in where):
            raise ValueError(f"EpisodeBatch.restart: episodes {old[:10]} are not live episodes of one group")
        gone = set(old)
        if len(gone) != len(old) or len(set(new)) != len(new) or any(
                i in self._where and i not in gone for i in new):
            raise ValueError(f"EpisodeBatch.restart: new ids {new[:10]} repeat or are already live")
        g = self._groups[key]
        assert g is not None
        rows = np.array([w[1] for w in where if w is not None], np.int64)
        src = np.arange(len(new), dtype=np.int64) if src is None else np.asarray(src, np.int64)
        if g.stepped:
            g.sim, g.params = _splice_stepped(g.sim, g.params, sim, params, src, rows)
        else:
            g.sim, g.params = _splice(g.sim, g.params, sim, params, src, rows)
        g.k = g.k.copy()
        g.k[rows] = 0
        for i in old:
            del self._where[i]
        for r, i in zip(rows.tolist(), new):
            g.ids[r] = i
            self._where[i] = (key, r)
        self._cache.pop(key, None)

    def _group(self, name: str) -> _Group:
        g = self._groups.get(f"{_GROUP}:{name}")
        if g is None:
            raise KeyError(f"EpisodeBatch: no live group {name!r}")
        return g

    def group_ids(self, name: str) -> list[int]:
        """The episode ids of group ``name``'s rows, in row order (a copy)."""
        return list(self._group(name).ids)

    def group_state(self, name: str) -> SimState:
        """Group ``name``'s current simulator state (batch ``B``, rows in :meth:`group_ids`'
        order): the engine's own object, no copy, read-only by contract; the next
        :meth:`step` replaces it with a new one and leaves it as it is (a :meth:`restart`
        before that step writes the restarted rows into it: take a copy to keep it)."""
        return self._group(name).sim

    def group_params(self, name: str) -> SimParams:
        """Group ``name``'s constants (batch ``B``; the engine's own object, read-only)."""
        return self._group(name).params

    def remove(self, episodes: Iterable[int]) -> None:
        """End episodes (their rows leave the batch)."""
        gone = {int(i) for i in episodes}
        for name, g in list(self._groups.items()):
            if g is None or not gone.intersection(g.ids):
                continue
            keep = [r for r, i in enumerate(g.ids) if i not in gone]
            self._set(name, g.take(keep) if keep else None)

    def _set(self, name: str, g: _Group | None) -> None:
        old = self._groups.get(name)
        if old is not None:
            for i in old.ids:
                if self._where.get(i, (None,))[0] == name:
                    del self._where[i]
        if g is None and name not in (_PLAN, _MODEL):
            self._groups.pop(name, None)  # an action-driven batch ends with its last episode
        else:
            self._groups[name] = g
        if g is not None:
            for r, i in enumerate(g.ids):
                self._where[i] = (name, r)
        self._cache.pop(name, None)

    def _row(self, episode: int) -> tuple[_Group, int]:
        try:
            name, r = self._where[episode]
        except KeyError:
            raise KeyError(f"EpisodeBatch: no live episode {episode}") from None
        g = self._groups[name]
        assert g is not None
        return g, r

    def _view(self, name: str) -> dict[str, Any]:
        c = self._cache.get(name)
        if c is None:
            g = self._groups[name]
            assert g is not None
            sc = g.sim.scene
            c = {"kin": sc.kinematics(), "present": np.array(sc.present, dtype=bool)}
            self._cache[name] = c
        return c

    # ------------------------------------------------------------------ per-episode views
    def kinematics(self, episode: int) -> NDArray[np.float64]:
        """``(V, 4)`` current ``(x, y, v, a)`` of every vehicle slot."""
        name, r = self._where[episode]
        return self._view(name)["kin"][r]

    def present(self, episode: int) -> NDArray[np.bool_]:
        """``(V,)`` which vehicle slots hold a vehicle now."""
        name, r = self._where[episode]
        return self._view(name)["present"][r].copy()

    def bodies(self, episode: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(length, width)``, each ``(V,)`` [m]."""
        g, r = self._row(episode)
        return np.array(g.sim.scene.length[r]), np.array(g.sim.scene.width[r])

    def state(self, episode: int) -> SimState:
        """The episode's current simulator state, a batch of one (a copy: for rendering and
        inspection; stepping goes through :meth:`step`)."""
        g, r = self._row(episode)
        return g.sim.take([r])

    def live_state(self, episode: int) -> SimState:
        """The episode's current simulator state (a batch of one): the batch's own object where
        the episode is stepped alone (an action-driven episode: no copy; read-only by contract,
        the next :meth:`step` replaces it with a new one and leaves it as it is), else a copy
        (:meth:`state`)."""
        g, r = self._row(episode)
        return g.sim if len(g.ids) == 1 else g.sim.take([r])

    def params_of(self, episode: int) -> SimParams:
        """The episode's constants (a batch of one; the batch's own where it is stepped alone)."""
        g, r = self._row(episode)
        return g.params if len(g.ids) == 1 else take_params(g.params, np.array([r]))

    def released(self, episode: int) -> NDArray[np.bool_] | None:
        """``(V,)`` the logged vehicles of a replaying episode that its log no longer drives
        (handed over to their driver models; the episode's own array), or ``None`` (no log)."""
        g, _ = self._row(episode)
        return g.released

    def release(self, episode: int, slots: Iterable[int]) -> None:
        """Hand the logged vehicles ``slots`` of a replaying episode to their driver models.

        Raises:
            ValueError: the episode replays no log.
        """
        g, _ = self._row(episode)
        if g.released is None:
            raise ValueError(f"EpisodeBatch.release: episode {episode} replays no log")
        g.released[list(slots)] = True

    def step_of(self, episode: int) -> int:
        """Steps the episode has taken."""
        g, r = self._row(episode)
        return int(g.k[r])

    def handed_over(self, episode: int) -> bool:
        """Whether the episode's host is driven by its model."""
        return self._where[episode][0] == _MODEL

    def merge_step(self, episode: int) -> int:
        """The step the host's reference point entered the merge lane (-1 before; read once
        per step for the batch)."""
        try:
            name, r = self._where[episode]
        except KeyError:
            raise KeyError(f"EpisodeBatch: no live episode {episode}") from None
        return self._merge_steps(name)[r]

    def merge_lane_others(self, episode: int) -> NDArray[np.float64]:
        """``(V', 3)`` ``(x, v, length)`` of the merge-lane vehicles but host and target
        (:func:`merge_env.road.merge_lane_others`; the lanes of the batch looked up once per step)."""
        g, r = self._row(episode)
        name = self._where[episode][0]
        c = self._view(name)
        mask = c.get("merge_lane")
        if mask is None:
            mask = c["merge_lane"] = merge_lane_mask(c["kin"], c["present"], g.params.road)
        return others_of_mask(c["kin"][r], g.sim.scene.length[r], mask[r])

    def terminal(self, episode: int) -> str | None:
        """What ends the episode now: ``"collision"``, ``"ramp_end"`` or ``None``
        (:func:`merge_env.sim.dynamics.host_end_reasons`, computed once per step for the batch)."""
        name, r = self._where[episode]
        return self._terminals(name)[r]

    def _merge_steps(self, name: str) -> list[int]:
        """Group ``name``'s merge steps now (read once per step, in its view)."""
        c = self._view(name)
        ms = c.get("merge_step")
        if ms is None:
            g = self._groups[name]
            assert g is not None
            ms = c["merge_step"] = g.sim.drivers.merge_step.tolist()
        return ms

    def _terminals(self, name: str) -> list[str | None]:
        """Group ``name``'s :func:`~merge_env.sim.dynamics.host_end_reasons` now (once per step)."""
        c = self._view(name)
        term = c.get("terminal")
        if term is None:
            g = self._groups[name]
            assert g is not None
            term = c["terminal"] = host_end_reasons(g.sim.scene, g.params.road)
        return term

    def observations(self) -> dict[int, tuple[NDArray[np.float64], NDArray[np.bool_], int, str | None]]:
        """Every live episode's ``(kinematics (V, 4), present (V,), merge step, terminal)``
        now, for all at once: the values of :meth:`kinematics`, :meth:`present`,
        :meth:`merge_step` and :meth:`terminal` (the arrays are read-only-by-contract views of
        the batch's, valid until the next :meth:`step`)."""
        out: dict[int, tuple[NDArray[np.float64], NDArray[np.bool_], int, str | None]] = {}
        for name, g in self._groups.items():
            if g is None:
                continue
            c = self._view(name)
            kin, present = c["kin"], c["present"]
            ms, term = self._merge_steps(name), self._terminals(name)
            for r, i in enumerate(g.ids):
                out[i] = (kin[r], present[r], ms[r], term[r])
        return out

    # ------------------------------------------------------------------ dynamics
    def hand_over(self, episodes: Iterable[int]) -> None:
        """Hand the hosts of ``episodes`` to their driver models (:func:`handed_over_drivers`);
        already handed-over episodes are left as they are."""
        plan = self._groups[_PLAN]
        move = [i for i in episodes if self._where.get(i, ("",))[0] == _PLAN]
        if not move or plan is None:
            return
        rows = [self._where[i][1] for i in move]
        moved = plan.take(rows)
        moved.sim = handed_over_drivers(moved.sim, self.road, self.time.dt)
        gone = set(rows)
        keep = [r for r in range(len(plan.ids)) if r not in gone]
        model = self._groups[_MODEL]
        self._set(_PLAN, plan.take(keep) if keep else None)
        self._set(_MODEL, moved if model is None else _cat_groups([model, moved]))

    def step(
        self,
        host_points: Mapping[int, NDArray[np.float64] | None] | None = None,
        *,
        actions: Mapping[int, Mapping[int, NDArray[np.float64]]] | None = None,
        eps: Mapping[int, NDArray[np.float64]] | None = None,
        groups: Mapping[str, RowInputs] | None = None,
    ) -> None:
        """Advance every live episode one step.

        Args:
            host_points: ``{id: (2,) host front (x, y) [m]}`` for plan-driven hosts; an id
                given ``None`` or not given is handed over first (:meth:`hand_over`) and its host
                model drives it.
            actions: ``{id: {slot: (2,) command}}`` for action-driven episodes (:meth:`start`):
                the (longitudinal acceleration [m/s^2], lateral speed [m/s]) commands of the
                policy-driven vehicle slots (an episode not given, or given ``{}``: every
                vehicle its model's or its log's).
            eps: ``{id: (N_NOISE,)}`` standard-normal innovations of this step for every
                action-driven episode (the caller's own stream); pre-drawn for the others.
            groups: ``{name: RowInputs}``: every live batched group's (:meth:`start_group`)
                per-row commands and innovations.

        Raises:
            ValueError: an action-driven episode or group without its innovations, a
                group's inputs of the wrong shape, or inputs for a group that is not live.
        """
        points = {} if host_points is None else host_points
        unknown = [n for n in (groups or {}) if f"{_GROUP}:{n}" not in self._groups]
        if unknown:
            raise ValueError(f"EpisodeBatch.step: no live group {unknown[0]!r}")
        plan = self._groups[_PLAN]
        if plan is not None:  # handed-over episodes stay so: only plan-driven ones can move
            idle = [i for i in plan.ids if points.get(i) is None]
            if idle:
                self.hand_over(idle)
                plan = self._groups[_PLAN]
        dt = self.time.dt
        if plan is not None:
            sc = plan.sim.scene
            xy = np.stack([np.asarray(points[i], np.float64) for i in plan.ids])
            kin = plan_kinematics(xy, sc.x[:, HOST], sc.v[:, HOST], sc.y[:, HOST], dt)
            ov = host_override(kin, sc.n_vehicles)
            plan.sim = sim_step(plan.sim, plan.params, self._eps_now(plan), ov)
            plan.k = plan.k + 1
            self._cache.pop(_PLAN, None)
        model = self._groups[_MODEL]
        if model is not None:
            model.sim = sim_step(model.sim, model.params, self._eps_now(model), None)
            model.k = model.k + 1
            self._cache.pop(_MODEL, None)
        for name, g in self._groups.items():
            if g is not None and g.batched:
                self._step_group(name, g, None if groups is None else groups.get(name[len(_GROUP) + 1:]))
            elif g is not None and g.eps is None:
                self._step_driven(name, g, {} if actions is None else actions.get(g.ids[0], {}), eps)

    def _step_group(self, name: str, g: _Group, inp: RowInputs | None) -> None:
        """One step of the batched group ``g`` with its rows' inputs."""
        B, V = g.sim.scene.batch_size, g.sim.scene.n_vehicles
        label = name[len(_GROUP) + 1:]
        if inp is None:
            raise ValueError(f"EpisodeBatch.step: group {label!r} needs its inputs (groups)")
        if inp.act_mask.shape != (B, V) or inp.actions.shape != (B, V, 2) or inp.eps.shape != (B, N_NOISE):
            raise ValueError(f"EpisodeBatch.step: group {label!r} expects act_mask ({B}, {V}), actions "
                             f"({B}, {V}, 2) and eps ({B}, {N_NOISE}), got {inp.act_mask.shape}, "
                             f"{inp.actions.shape} and {inp.eps.shape}")
        ov = Override(act_mask=inp.act_mask, actions=inp.actions)
        g.sim = sim_step(g.sim, g.params, inp.eps, ov, g.rng)
        g.k = g.k + 1
        g.stepped = True
        self._cache.pop(name, None)

    def _step_driven(self, name: str, g: _Group, cmds: Mapping[int, NDArray[np.float64]],
                     eps: Mapping[int, NDArray[np.float64]] | None) -> None:
        """One step of the action-driven episode of batch ``g`` with the commands ``{slot: (2,)}``."""
        i = g.ids[0]
        e = None if eps is None else eps.get(i)
        if e is None:
            raise ValueError(f"EpisodeBatch.step: action-driven episode {i} needs its innovations (eps)")
        e = np.asarray(e, np.float64).reshape(1, N_NOISE)
        V = g.sim.scene.n_vehicles
        mask = np.zeros((1, V), bool)
        act = np.zeros((1, V, 2))
        for slot, cmd in cmds.items():
            mask[0, slot] = True
            act[0, slot] = cmd
        ov = Override(act_mask=mask, actions=act)
        if g.log is None:
            g.sim = sim_step(g.sim, g.params, e, ov, g.rng)
        else:
            assert g.released is not None
            g.sim = replay_step(g.sim, g.params, e, ov, log=g.log, frame=int(g.k[0]) + 1,
                                released=g.released, rng=g.rng)
        g.k += 1  # the batch's own counter (never shared: action-driven batches are not taken)
        self._cache.pop(name, None)

    @staticmethod
    def _eps_now(g: _Group) -> NDArray[np.float64]:
        return np.ascontiguousarray(g.eps[np.arange(len(g.ids)), g.k])

    def branch(self, plans: Mapping[int, NDArray[np.float64]]) -> dict[int, BranchResult]:
        """Roll out candidate host plans of many plan-driven episodes from now, in one batch.

        Each episode's ``(K, T, 2)`` host plans (front ``(x, y)`` at its steps ``1..T`` [m])
        are followed kinematically while every other vehicle is driven by its model with that
        episode's own next ``T`` innovations, exactly as
        :func:`merge_env.sim.simulator.branch` with ``eps`` (the episode's innovations from
        its current step) does for one episode. Nothing is mutated.

        Returns:
            ``{id: BranchResult}``.

        Raises:
            ValueError: an episode that is handed over or not live, or a malformed plan array.
        """
        if not plans:
            return {}
        g = self._groups[_PLAN]
        ids = list(plans)
        arrs = [np.asarray(plans[i], np.float64) for i in ids]
        T = arrs[0].shape[1] if arrs[0].ndim == 3 else -1
        for i, p in zip(ids, arrs):
            if self._where.get(i, ("",))[0] != _PLAN or g is None:
                raise ValueError(f"EpisodeBatch.branch: episode {i} is not a live plan-driven episode")
            if p.ndim != 3 or p.shape[2] != 2 or p.shape[0] < 1 or p.shape[1] != T or T < 1:
                raise ValueError(f"EpisodeBatch.branch: episode {i}'s plans must be (K, {T}, 2), got {p.shape}")
            if not np.isfinite(p).all():
                raise ValueError(f"EpisodeBatch.branch: episode {i}'s plans hold a non-finite value")
        assert g is not None
        rows = np.array([self._where[i][1] for i in ids], np.int64)
        ks = np.array([p.shape[0] for p in arrs], np.int64)
        rep = np.repeat(rows, ks)
        k0 = g.k[rep]
        if np.any(k0 + T > g.eps.shape[1]):
            raise ValueError(f"EpisodeBatch.branch: {T} steps from step {int(k0.max())} pass the "
                             f"{g.eps.shape[1]} pre-drawn innovations")
        eps = g.eps[rep[:, None], k0[:, None] + np.arange(T)[None]]  # (N, T, N_NOISE)
        res = roll_out_plans(g.sim.take(rep), take_params(g.params, rep), np.concatenate(arrs), eps)
        out: dict[int, BranchResult] = {}
        lo = 0
        for i, kk in zip(ids, ks.tolist()):
            out[i] = res.rows(lo, lo + kk)
            lo += kk
        return out
