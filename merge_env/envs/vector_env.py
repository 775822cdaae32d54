"""Natively batched Gymnasium ``VectorEnv``: ``num_envs`` ramp-merge scenarios in one numpy step.

Each sub-environment is the host-only env of :mod:`merge_env.envs.gym_env` in ``"simulate"`` mode
(target and traffic by their driver models): the same observation ``(35,)``, action ``(2,)``,
reward, termination and truncation (env card in :mod:`merge_env.envs.parallel_env`), but all
scenarios advance together as one batch, through the step kernel of
:func:`merge_env.sim.step.sim_step` (the fused step, or the episode engine: below).

Autoreset follows Gymnasium's default ``NEXT_STEP`` mode: the step after a sub-environment
terminated or truncated resets it (its action is ignored) and returns its first observation with
reward 0 and ``terminated = truncated = False``. With ``autoreset_mode="same_step"``
(``AutoresetMode.SAME_STEP``) a sub-environment that ends is reset at the end of that same step:
the step returns its new episode's first observation, and its last one in
``infos["final_obs"]`` (``(num_envs, 35)``, valid where ``infos["_final_obs"]``); ``reward``,
``terminated``, ``truncated``, ``event`` and ``reward_terms`` are those of the step that ended
it (what stable-baselines3 expects; :class:`merge_env.envs.sb3.SB3VecEnv` uses this mode).

``infos`` holds ``"event"``: ``(num_envs,)`` int8 codes (:data:`EVENTS`: 0 none, 1 collision,
2 off_road, 3 ramp_end, 4 merged) and ``"reward_terms"``: ``{name: (num_envs,)}``.

Seeding: ``reset(seed=s)`` seeds a generator that draws every scenario seed (initial and
autoreset ones) and another for the per-step random innovations; the same seed and actions give
bit-identical trajectories. It also re-seeds :attr:`np_random`, from which a ``reset()`` without
a seed draws its seed ``s`` (:mod:`merge_env.envs.seeding`), so seeded runs stay reproducible.

Performance: a step is one call of
:func:`merge_env.sim.kernels.vector_step_kernel` (action checks, driver models, dynamics, autoreset,
events, rewards, observations, and, where libm's ``cos`` / ``sin`` agree with numpy's
(:func:`merge_env.sim.kernels.libm_trig_is_numpy`), the next wave phase's; else numpy computes them)
and the noise draw for the next step; it is called through the compiled entry point of its
arguments' types (:func:`merge_env.sim.kernels.compiled_entry`, one per buffer set, actions'
flags and pool layout), which skips numba's typing of the ~60 arrays on every step. Unlike the rest of the simulator (where
:func:`merge_env.sim.simulator.sim_step` returns a new immutable state every step), the env keeps the state and parameters in env-private
packed buffers: the kernel steps the state from one buffer into a second (the two alternate) and
writes autoreset scenarios, parameters included, in place into the rows they replace. Nothing
outside the env sees these buffers: :attr:`RampMergeVectorEnv.sim` and
:attr:`RampMergeVectorEnv.params` are read-only snapshots (copies) built on access. Autoreset
scenarios come from a pool of 256 (the same seed stream, so the same scenarios); on the kernel
path the pool is kept packed (the kernel reads its rows directly) and its scenarios are sampled
ahead in batches of 1,024 (the sampler has a large cost per call); the noise innovations of step
``k`` are drawn at the end of step ``k - 1`` (the same stream of values; on the kernel path by
:func:`merge_env.sim.pcg64.standard_normals`, numpy's generator's values in a compiled loop).

The episode engine: scenarios the fused step does not cover (searched leaders, actuation noise)
are one batched group of :class:`merge_env.sim.episodes.EpisodeBatch`
(:meth:`~merge_env.sim.episodes.EpisodeBatch.start_group`, stepped by
:func:`merge_env.sim.step.sim_step`, the same step kernel; autoreset through
:meth:`~merge_env.sim.episodes.EpisodeBatch.restart`), with their outputs from
:func:`merge_env.sim.kernels.vector_outputs_kernel` and
:func:`merge_env.sim.kernels.observe_kernel` (the fused step's own output functions). The fused
step is the engine's batched fast path: the same values, tested bit for bit against the engine
path (``tests/merge_env/envs/test_vector_env.py``,
``test_same_step_autoreset_identical_on_fused_and_batch_paths``; the ``numpy_path`` tests of
``tests/merge_env/sim/test_kernels.py``, which also switch the fused step off).

Threads: ``MERGEBENCH_VECTOR_THREADS=N`` (``0``: numba's thread count) steps batches of at least
:data:`PARALLEL_MIN_ENVS` scenarios in ``N`` blocks of rows on numba's threads
(:func:`merge_env.sim.kernels.vector_step_kernel_parallel`, compiled on first use; identical values,
the rows are independent). Off by default: on the shared 2-core development machine (1,000
scenarios, OpenMP layer) it gave about 1.2 M scenario-steps/s wall against 0.9-1.0 M serial
while the other core was mostly idle (load ~1.1; at twice the CPU time per step), but with
three other busy processes (load ~3.5) the OpenMP threads' spin-waiting collapsed it to 14-290 k
(``OMP_WAIT_POLICY=passive``: ~1.0 M; the workqueue layer: ~0.6 M). GNU OpenMP is also not
fork-safe. Worth trying on a machine with free cores.
"""

from __future__ import annotations

import os
from typing import Any, ClassVar

import gymnasium
import numba
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from merge_env.config import DEFAULT_TIME, TimeConfig
from merge_env.envs.parallel_env import (
    OBS_HIGH64,
    OBS_LOW64,
    action_space,
    observation_space,
    observe,
    real_actions,
)
from merge_env.envs.rewards import REWARD_TERMS, RewardWeights
from merge_env.envs.seeding import (
    check_options,
    check_seed,
    episode_sequences,
    next_episode_seed,
    scenario_seeds,
)
from merge_env.road import RoadGeometry
from merge_env.sim.drivers import DriverPreset, get_preset
from merge_env.sim.dynamics import DynamicsParams
from merge_env.sim.episodes import EpisodeBatch, RowInputs, cat_batches
from merge_env.sim.kernels import (
    EVENTS,
    KIN_FIELDS,
    KernelEpisode,
    KernelInputs,
    KernelState,
    ResetRows,
    VectorActions,
    VectorSpec,
    compiled_entry,
    libm_trig_is_numpy,
    observe_kernel,
    vector_outputs_kernel,
    vector_reset_kernel,
    vector_step_kernel,
    vector_step_kernel_parallel,
    wave_inputs_kernel,
)
from merge_env.sim.packing import (
    EXTRA_DRIVER_FIELDS,
    cached,
    drivers_from_blocks,
    kernel_args,
    kernel_consts,
    params_from_blocks,
    state_blocks,
)
from merge_env.sim.pcg64 import generator_words, standard_normals
from merge_env.sim.sampling import sample_scenarios
from merge_env.sim.scenario import N_NOISE, SimParams, SimState
from merge_env.sim.state import HOST, TARGET, SceneState

__all__ = ["EVENTS", "EXTRA_DRIVER_FIELDS", "RampMergeVectorEnv"]

GROUP = "envs"
"""The name of the env's scenarios' group in its :class:`merge_env.sim.episodes.EpisodeBatch`."""


def _pack_pool(sim: SimState, params: SimParams) -> tuple[NDArray[Any], ...]:
    """Packed arrays of a sampled batch for :func:`merge_env.sim.kernels.vector_step_kernel` (cached
    on ``params``): ``t, kin, dflt, dint, dsm, forced, length, width, present, pf, pb, pi, pl,
    om, ext_f, ext_i`` (``ext_f (B, 2 + L)``: traffic speed, wave period, wave phase; ``ext_i
    (B, 1 + V)``: seed, lane index)."""
    def pack() -> tuple[NDArray[Any], ...]:
        sc, ds, d = sim.scene, sim.drivers, params.drivers
        pf, pb, pi, pl, om, _, _ = kernel_args(params)
        c = np.ascontiguousarray
        return (
            c(sc.t, np.int64),
            np.stack([getattr(sc, n) for n in KIN_FIELDS]).astype(np.float64, copy=False),
            *state_blocks(ds),
            c(ds.forced, np.bool_), c(sc.length, np.float64), c(sc.width, np.float64),
            c(sc.present, np.bool_), c(pf), c(pb), c(pi), c(pl), c(om),
            np.concatenate([np.asarray(getattr(d, n), np.float64).reshape(d.v0.shape[0], -1)
                            for n in EXTRA_DRIVER_FIELDS if n != "lane_speed"], axis=1),
            np.concatenate([params.seeds[:, None], params.lane_idx], axis=1).astype(np.int64),
        )

    return cached(params, "vector_pool", pack)


POOL_AXES = (0, 1, 1, 1, 1, 0, 0, 0, 0, 1, 1, 1, 1, 0, 0, 0)
"""The scenario axis of each array of a packed pool (:func:`_pack_pool`'s order)."""


def _pool_len(pool: tuple[NDArray[Any], ...]) -> int:
    return int(pool[0].shape[0])


def _pool_join(parts: list[tuple[NDArray[Any], ...]]) -> tuple[NDArray[Any], ...]:
    """The scenarios of packed pools ``parts`` in order, as one packed pool of new contiguous
    arrays (``parts`` may be row ranges of pools: :func:`_pool_rows`), read-only where
    :func:`_pack_pool`'s are (the kernels' compiled signatures stay the same)."""
    out = []
    for arrs, ax in zip(zip(*parts), POOL_AXES):
        new = np.concatenate(arrs, axis=ax)
        new.flags.writeable = arrs[0].flags.writeable
        out.append(new)
    return tuple(out)


def _pool_rows(pool: tuple[NDArray[Any], ...], lo: int, hi: int) -> tuple[NDArray[Any], ...]:
    """Scenarios ``lo <= s < hi`` of a packed pool (views)."""
    return tuple(arr[lo:hi] if ax == 0 else arr[:, lo:hi] for arr, ax in zip(pool, POOL_AXES))


def _array_key(arrays: tuple[NDArray[Any], ...]) -> tuple[Any, ...]:
    """What numba's type of each of ``arrays`` depends on (dtype, dimensions, layout, writeable
    and aligned flags): equal keys, equal compiled signatures."""
    return tuple((a.dtype.str, a.ndim, a.flags.c_contiguous, a.flags.f_contiguous, a.flags.writeable,
                  a.flags.aligned) for a in arrays)


def _ro_view(arr: NDArray[Any]) -> NDArray[Any]:
    """A read-only view of ``arr`` (which stays writable)."""
    view = arr.view()
    view.flags.writeable = False
    return view


MAX_ENVS = 1_000_000
"""Most scenarios of one :class:`RampMergeVectorEnv` (about 2 KB of state each)."""

PARALLEL_MIN_ENVS = 256
"""Smallest batch that :envvar:`MERGEBENCH_VECTOR_THREADS` steps on several threads."""


def _threads(num_envs: int) -> int:
    """Threads for the kernel step: ``MERGEBENCH_VECTOR_THREADS`` (default 1: serial; ``0``:
    numba's thread count) for batches of at least :data:`PARALLEL_MIN_ENVS` scenarios."""
    raw = os.environ.get("MERGEBENCH_VECTOR_THREADS", "1").strip() or "1"
    if not raw.isdigit() or len(raw) > 6:
        raise ValueError(f"MERGEBENCH_VECTOR_THREADS: must be a thread count >= 0 (0: numba's), "
                         f"got {raw[:40]!r}")
    want = int(raw)
    if want == 1 or num_envs < PARALLEL_MIN_ENVS:
        return 1

    return max(1, min(want if want > 0 else numba.get_num_threads(), numba.get_num_threads()))


class RampMergeVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` host-only ramp-merge scenarios stepped together (see the module docstring).

    Args:
        num_envs: number of scenarios ``B``.
        preset: driver preset. road: geometry (default: the preset's). time: time config.
        max_steps: truncation limit per episode [steps]. dyn: physical limits.
        reward_weights: :class:`merge_env.envs.rewards.RewardWeights`, a preset name or a dict
            of overrides of the default (``"v1"``) weights.
        autoreset_mode: ``"next_step"`` (default) or ``"same_step"`` (see the module docstring).
        action_clip: clip actions into the action space instead of raising ``ValueError`` for
            values outside it (non-finite values still raise).
    """

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.NEXT_STEP,
                                          "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1000,
        preset: str | DriverPreset = "i80_congested",
        road: RoadGeometry | None = None,
        time: TimeConfig = DEFAULT_TIME,
        max_steps: int = 300,
        dyn: DynamicsParams | None = None,
        reward_weights: RewardWeights | dict[str, float] | str | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        action_clip: bool = False,
    ) -> None:
        self.autoreset_mode = autoreset_mode
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or not 1 <= num_envs <= MAX_ENVS:
            raise ValueError(f"num_envs: must be an int in [1, {MAX_ENVS}], got {num_envs!r}")
        if not isinstance(max_steps, int) or isinstance(max_steps, bool) or max_steps < 1:
            raise ValueError(f"max_steps: must be a positive int, got {max_steps!r}")
        self.preset = get_preset(preset)
        self.road = self.preset.road if road is None else road
        if not isinstance(self.road, RoadGeometry):
            raise ValueError(f"road: expected a RoadGeometry, got {type(self.road).__name__}")
        self.time = time
        self.dyn = DynamicsParams(dt=time.dt) if dyn is None else dyn
        self.num_envs = num_envs
        self.max_steps = max_steps
        self.reward_weights = RewardWeights.coerce(reward_weights)
        self._rw = self.reward_weights.packed()
        self.single_observation_space = observation_space()
        self.single_action_space = action_space("host", self.dyn)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.action_clip = bool(action_clip)
        self._box_lo = self.single_action_space.low.astype(np.float64)
        self._box_hi = self.single_action_space.high.astype(np.float64)
        self._lo = self.single_action_space.low.astype(np.float64) - 1e-6
        self._hi = self.single_action_space.high.astype(np.float64) + 1e-6
        # batch-by-batch step (no fused step): the scenarios are a group of an episode engine,
        # its rows' episode ids (EpisodeBatch.group_ids), new ones from self._next_id at each
        # autoreset
        self._eng: EpisodeBatch | None = None
        self._next_id = num_envs
        self._params: SimParams | None = None  # fused step: the params snapshot's template
        self._fast = False  # fused step: state and parameters in the buffers below
        self._threads = _threads(num_envs)
        self._buf: dict[str, Any] = {}
        self._needs_reset = np.zeros(num_envs, bool)
        self._mask: NDArray[np.bool_] | None = None
        self._pool: tuple[SimState, SimParams, int] | None = None
        self._pool_pos = 0
        self._pool_size = 256
        # kernel path: the pool packed (its next row), and scenarios sampled ahead of the pool
        self._ppool: tuple[NDArray[Any], ...] | None = None
        self._ppos = 0
        self._ahead: tuple[NDArray[Any], ...] | None = None
        self._apos = 0
        self._ahead_size = 1024
        self._full: NDArray[np.float64] | None = None

    @property
    def autoreset_mode(self) -> AutoresetMode:
        """``NEXT_STEP`` or ``SAME_STEP`` (settable, as the enum, its value or ``"next_step"`` /
        ``"same_step"``; also ``metadata["autoreset_mode"]``)."""
        return self.metadata["autoreset_mode"]

    @autoreset_mode.setter
    def autoreset_mode(self, value: str | AutoresetMode) -> None:
        names = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP}
        try:
            mode = names.get(value, None) if isinstance(value, str) else None
            mode = mode or AutoresetMode(value)
        except ValueError:
            mode = None
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode: must be 'next_step' or 'same_step', got {value!r}")
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self._same_step = mode is AutoresetMode.SAME_STEP

    def _draw(self, n: int) -> tuple[SimState, SimParams, NDArray[np.int64]]:
        """The next ``n`` scenarios of the seed stream, as rows ``idx`` of a sampled batch.

        Autoresets take them from a pool sampled ahead in one batch (sampling has a large fixed
        cost per call). The seeds are the same as drawing them ``n`` at a time (``integers``
        over a power-of-two range uses one 64-bit draw per value) and a scenario depends only on
        its seed, so pooling changes no value.
        """
        if n >= self._pool_size:
            seeds = scenario_seeds(self._seed_rng, n)
            sim, params, _ = sample_scenarios(seeds, self.preset, self.road, self.time, self.dyn)
            return sim, params, np.arange(n)
        if self._pool is None or self._pool_pos + n > self._pool[2]:
            left = None
            if self._pool is not None and self._pool_pos < self._pool[2]:
                left = np.arange(self._pool_pos, self._pool[2])
                left = (self._pool[0].take(left), self._pool[1].take(left))
            seeds = scenario_seeds(self._seed_rng, self._pool_size)
            sim, params, _ = sample_scenarios(seeds, self.preset, self.road, self.time, self.dyn)
            if left is not None:  # keep the order of the stream: leftovers first
                sim = cat_batches([left[0], sim])
                params = cat_batches([left[1], params])
            self._pool, self._pool_pos = (sim, params, sim.scene.batch_size), 0
        idx = np.arange(self._pool_pos, self._pool_pos + n)
        self._pool_pos += n
        return self._pool[0], self._pool[1], idx

    def _new(self, n: int) -> tuple[SimState, SimParams]:
        """The next ``n`` scenarios of the seed stream as their own batch."""
        sim, params, idx = self._draw(n)
        if idx.size == sim.scene.batch_size:
            return sim, params
        return sim.take(idx), params.take(idx)

    @property
    def sim(self) -> SimState | None:
        """The current state of every scenario (kernel path: a read-only copy of the env's
        buffers, made on each access)."""
        if not self._fast:
            return None if self._eng is None else self._eng.group_state(GROUP)
        bf = self._buf
        t, kin, dflt, dint, dsm, forced, _ = bf["state"]

        def ro(arr: NDArray[Any]) -> NDArray[Any]:
            arr = arr.copy()
            arr.setflags(write=False)
            return arr

        scene = SceneState(t=ro(t), **{n: ro(kin[k]) for k, n in enumerate(KIN_FIELDS)},
                           length=ro(bf["length"]), width=ro(bf["width"]), present=ro(bf["present"]))
        drivers = drivers_from_blocks(dflt.copy(), dint.copy(), dsm.copy(), forced.copy())
        return SimState(scene, drivers)

    @property
    def params(self) -> SimParams | None:
        """The episode constants of every scenario (kernel path: a copy of the env's buffers,
        made on each access)."""
        if not self._fast:
            return None if self._eng is None else self._eng.group_params(GROUP)
        bf = self._buf
        pf, pb, pi, pl = (bf[k].copy() for k in ("pf", "pb", "pi", "pl"))
        ef, ei = bf["ext_f"], bf["ext_i"]
        L = pl.shape[2]
        return params_from_blocks(self._params, pf, pb, pl, pi, traffic_speed=ef[:, 0].copy(),
                                  wave_period=ef[:, 1].copy(), wave_phase=ef[:, 2:2 + L].copy(),
                                  seeds=ei[:, 0].copy(), lane_idx=ei[:, 1:].copy())

    def _fetch_packed(self, n: int) -> tuple[NDArray[Any], ...]:
        """The next ``n`` scenarios of the seed stream, packed (kernel path). They are sampled
        ahead in batches of ``_ahead_size`` (one call of the sampler per batch, which has a
        large fixed cost; the seeds are the same as drawing them ``n`` at a time, see
        :meth:`_draw`)."""
        parts = []
        while n > 0:
            if self._ahead is None or self._apos >= _pool_len(self._ahead):
                seeds = scenario_seeds(self._seed_rng, self._ahead_size)
                sim, params, _ = sample_scenarios(seeds, self.preset, self.road, self.time, self.dyn)
                self._ahead, self._apos = _pack_pool(sim, params), 0
            k = min(n, _pool_len(self._ahead) - self._apos)
            parts.append(_pool_rows(self._ahead, self._apos, self._apos + k))
            self._apos += k
            n -= k
        return _pool_join(parts)

    def _draw_packed(self, n: int) -> tuple[tuple[NDArray[Any], ...], int]:
        """:meth:`_draw` on packed arrays (kernel path): a packed pool and the first of ``n``
        consecutive rows of it (the same scenarios, in the same order)."""
        if n >= self._pool_size:
            return self._fetch_packed(n), 0
        pool = self._ppool
        if pool is None or self._ppos + n > _pool_len(pool):
            parts = [] if pool is None else [_pool_rows(pool, self._ppos, _pool_len(pool))]
            self._ppool = pool = _pool_join([*parts, self._fetch_packed(self._pool_size)])
            self._ppos = 0
        src0 = self._ppos
        self._ppos += n
        return pool, src0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset every scenario; returns ``(obs (num_envs, 35), infos)``.

        ``seed`` re-seeds :attr:`np_random` and starts the scenarios of that seed; without it
        the seed is drawn from :attr:`np_random` (:mod:`merge_env.envs.seeding`).
        """
        check_seed(seed)
        check_options(options)
        super().reset(seed=seed)
        a, b = episode_sequences(next_episode_seed(seed, self.np_random))
        self._seed_rng = np.random.default_rng(a)
        self._pool = None
        self._pool_pos = 0
        self._ppool, self._ppos, self._ahead, self._apos = None, 0, None, 0
        self._rng = np.random.default_rng(b)
        self._fast = False
        sim, p = self._new(self.num_envs)
        self._eng = EpisodeBatch(self.preset, self.time, max_steps=self.max_steps)
        self._next_id = self.num_envs
        self._eng.start_group(GROUP, range(self.num_envs), sim, p, rng=self._rng)
        self._needs_reset[:] = False
        if p.leader0 is not None and p.dyn.accel_noise == 0:
            self._init_buffers()
        return self._obs(), {}

    def _init_buffers(self) -> None:
        """Kernel path: copy the initial batch (the engine's group) into the env-private
        buffers."""
        assert self._eng is not None
        sim, self._params = self._eng.group_state(GROUP), self._eng.group_params(GROUP)
        B, V = sim.scene.x.shape
        first = _pack_pool(sim, self._params)
        (t, kin, dflt, dint, dsm, forced, length, width, present, pf, pb, pi, pl, om, ef,
         ei) = (arr.copy() for arr in first)
        t2 = np.empty_like(t)
        other = (t2, *(np.empty_like(arr) for arr in (kin, dflt, dint, dsm, forced)), _ro_view(t2))
        bf = {"state": (t, kin, dflt, dint, dsm, forced, _ro_view(t)), "next": other,
              "ro": tuple(_ro_view(arr) for arr in (length, width, present)), "length": length,
              "width": width, "present": present, "pf": pf, "pb": pb, "pi": pi, "pl": pl,
              "om": om, "ext_f": ef, "ext_i": ei, "lanes": np.ascontiguousarray(
                  self._params.lane_numbers, np.float64), "consts": kernel_consts(self._params)}
        bf["mask"] = np.zeros((B, V), bool)
        bf["mask"][:, HOST] = True
        bf["full"] = np.zeros((B, V, 2))
        bf["eps"] = np.empty(B)
        # the wave phase now (merge_env.sim.kernels.wave_phase, the kernel's formula)
        bf["ph"] = wave_inputs_kernel(t, om, np.ascontiguousarray(ef[:, 2:]), self.time.dt, trig=False)[0]
        bf["cph"], bf["sph"] = np.cos(bf["ph"]), np.sin(bf["ph"])
        bf["trig"] = bool(libm_trig_is_numpy())
        bf["n_end"] = 0
        bf["pool"], bf["pool_rows"], bf["pool_key"] = first, ResetRows(*first), _array_key(first)
        bf["entries"] = {}  # compiled kernel entries by argument types (_step_kernel)
        bf["args"], bf["parity"] = self._kernel_args(bf), 0
        if self._pool is not None:  # what is left of the first pool continues, packed
            self._ppool, self._ppos = _pack_pool(self._pool[0], self._pool[1]), self._pool_pos
            self._pool = None
        self._buf = bf
        self._rng.standard_normal(out=bf["eps"])  # the first step's innovations
        # the later steps' innovations continue its stream in a compiled loop (merge_env.sim.pcg64:
        # the same values, a third of the time); the generator itself is not advanced from here
        bf["eps_words"] = generator_words(self._rng)
        self._fast = True
        self._eng = None  # the buffers hold the state from now on

    def _kernel_args(self, bf: dict[str, Any]) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        """The kernel's argument blocks for a step from buffer set 0 into set 1 and for one from
        set 1 into set 0 (the two alternate; the arrays are written in place, so the blocks are
        built once): ``(state, dst, episode, inputs, spec, next wave phase)``."""
        ep = KernelEpisode(*bf["ro"], bf["pf"], bf["pb"], bf["pi"], bf["lanes"], bf["pl"], bf["om"])
        inp = KernelInputs(bf["cph"], bf["sph"], bf["eps"])
        spec = VectorSpec(max_steps=self.max_steps, low=OBS_LOW64, high=OBS_HIGH64, c=bf["consts"],
                          rw=self._rw, trig=bf["trig"])
        phs = (np.empty_like(bf["ph"]), bf["ph"])  # set 0 steps while bf["ph"] is current

        def blocks(src: tuple[Any, ...], dst: tuple[Any, ...], ph_n: NDArray[np.float64]) -> tuple[Any, ...]:
            _, kin, dflt, dint, dsm, forced, ro_t = src
            t_n, kin_n, dflt_n, dint_n, dsm_n, forced_n, _ = dst
            return (KernelState(ro_t, kin, dflt, dint, dsm, forced),
                    ResetRows(t_n, kin_n, dflt_n, dint_n, dsm_n, forced_n, bf["length"], bf["width"],
                              bf["present"], bf["pf"], bf["pb"], bf["pi"], bf["pl"], bf["om"],
                              bf["ext_f"], bf["ext_i"]), ep, inp, spec, ph_n)

        return blocks(bf["state"], bf["next"], phs[0]), blocks(bf["next"], bf["state"], phs[1])

    def agent_kinematics(self) -> NDArray[np.float64]:
        """``(num_envs, 3, 4)`` current ``(x, y, v, a)`` of host, target and front (vehicle slots
        0-2, the rows of the single env's ``scene_history()``) [m, m, m/s, m/s^2]: a new array
        (cheap: it reads three slots, unlike :attr:`sim`)."""
        if self._fast:
            kin = self._buf["state"][1]
            return np.ascontiguousarray(kin[:4, :, :3].transpose(1, 2, 0))
        sc = self._scene()
        return np.stack([sc.x[:, :3], sc.y[:, :3], sc.v[:, :3], sc.a[:, :3]], axis=-1)

    def agent_dims(self) -> NDArray[np.float64]:
        """``(num_envs, 3, 2)`` body ``(length, width)`` of host, target and front [m]."""
        if self._fast:
            bf = self._buf
            return np.stack([bf["length"][:, :3], bf["width"][:, :3]], axis=-1)
        sc = self._scene()
        return np.stack([sc.length[:, :3], sc.width[:, :3]], axis=-1)

    def _scene(self) -> SceneState:
        """Batch-by-batch step: the engine's current scene of every scenario."""
        if self._eng is None:
            raise RuntimeError("call reset() first")
        return self._eng.group_state(GROUP).scene

    def _consts(self) -> NDArray[np.float64]:
        """Batch-by-batch step: packed kernel constants of the current params."""
        assert self._eng is not None
        return kernel_consts(self._eng.group_params(GROUP))

    def _obs(self) -> NDArray[np.float32]:
        if self._fast:
            bf = self._buf
            t, kin = bf["state"][0], bf["state"][1]
            return observe_kernel(kin[0], kin[1], kin[2], kin[3], kin[4], bf["present"], HOST, TARGET,
                                  t / self.max_steps, OBS_LOW64, OBS_HIGH64, bf["consts"])
        sc = self._scene()
        return observe(sc, self.road, HOST, TARGET, sc.t / self.max_steps, self._consts())

    def step(self, actions: Any) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_],
                                         NDArray[np.bool_], dict[str, Any]]:
        """Step every scenario with host actions ``(num_envs, 2)`` (autoreset: see the module
        docstring); an action outside the space raises ``ValueError`` (``action_clip``: is
        clipped)."""
        if self._eng is None and not self._fast:
            raise RuntimeError("call reset() first")
        act = real_actions(actions, "actions")
        B = self.num_envs
        if act.shape != (B, 2):
            raise ValueError(f"actions: expected shape ({B}, 2), got {act.shape}")
        if self.action_clip:  # NaN stays NaN (and raises below)
            act = np.clip(act, self._box_lo, self._box_hi)
        if self._fast:
            out = self._step_kernel(np.ascontiguousarray(act))
        else:
            out = self._step_sim(act)
        if self._same_step:
            return self._reset_ended(*out)
        return out

    def _step_sim(self, act: NDArray[np.float64]) -> tuple[
            NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """:meth:`step` through the episode engine (its group's batch stepped by
        :func:`merge_env.sim.step.sim_step`), the outputs (events, rewards, observations) from
        the kernels."""
        B = self.num_envs
        if not np.isfinite(act).all():
            bad = int(np.argwhere(~np.isfinite(act))[0, 0])
            raise ValueError(f"actions: non-finite value for sub-environment {bad}")
        out = (act < self._lo) | (act > self._hi)
        if out.any():
            bad = int(np.argwhere(out)[0, 0])
            raise ValueError(f"actions: sub-environment {bad} action {act[bad].tolist()} outside "
                             f"the action space [{self._lo + 1e-6}, {self._hi - 1e-6}]")
        eng = self._eng
        assert eng is not None
        prev = eng.group_state(GROUP).scene
        V = prev.n_vehicles
        if self._mask is None or self._mask.shape != (B, V):
            self._mask = np.zeros((B, V), bool)
            self._mask[:, HOST] = True
            self._full = np.zeros((B, V, 2))
        full = self._full  # read by the step only, never kept: reused across steps
        full[:, HOST] = act
        eps = self._rng.standard_normal((B, N_NOISE))  # before the step's actuation noise
        eng.step(groups={GROUP: RowInputs(self._mask, full, eps)})
        sim = eng.group_state(GROUP)
        sc = sim.scene
        tb, reward, event, terminated, truncated = vector_outputs_kernel(
            prev.x, np.stack([getattr(sc, n) for n in KIN_FIELDS]), sc.length, sc.width, sc.present, sc.t,
            sim.drivers.merge_step, self.max_steps, self._consts(), self._rw)
        terms = dict(zip(REWARD_TERMS, tb))
        # NEXT_STEP autoreset: scenarios that ended last step start afresh now
        rs = np.flatnonzero(self._needs_reset)
        if rs.size:
            self._restart(rs)
            reward[rs] = 0.0
            terminated[rs] = False
            truncated[rs] = False
            event[rs] = 0
            for v in terms.values():
                v[rs] = 0.0
        self._needs_reset = terminated | truncated
        return self._obs(), reward, terminated, truncated, {"event": event, "reward_terms": terms}

    def _restart(self, rows: NDArray[np.int64]) -> None:
        """Batch-by-batch step: the episodes of ``rows`` end and the next scenarios of the seed
        stream start in their rows (:meth:`merge_env.sim.episodes.EpisodeBatch.restart`)."""
        assert self._eng is not None
        src_sim, src_params, src = self._draw(rows.size)
        ids = self._eng.group_ids(GROUP)
        new = range(self._next_id, self._next_id + rows.size)
        self._next_id += rows.size
        self._eng.restart([ids[r] for r in rows.tolist()], new, src_sim, src_params, src)

    def _reset_ended(self, obs: NDArray[np.float32], reward: NDArray[np.float64],
                     terminated: NDArray[np.bool_], truncated: NDArray[np.bool_], infos: dict[str, Any]
                     ) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_],
                                NDArray[np.bool_], dict[str, Any]]:
        """``SAME_STEP`` autoreset: reset the scenarios that just ended, now (the same scenarios
        of the seed stream, in the same order, as ``NEXT_STEP`` would on the next step)."""
        ended = terminated | truncated
        infos["final_obs"] = obs.copy()
        infos["_final_obs"] = ended
        rs = np.flatnonzero(ended)
        if not rs.size:
            return obs, reward, terminated, truncated, infos
        if self._fast:
            bf = self._buf
            pool, src0 = self._draw_packed(rs.size)
            t, kin, dflt, dint, dsm, forced, _ = bf["state"]
            vector_reset_kernel(ended, src0, ResetRows(
                t, kin, dflt, dint, dsm, forced, bf["length"], bf["width"], bf["present"], bf["pf"],
                bf["pb"], bf["pi"], bf["pl"], bf["om"], bf["ext_f"], bf["ext_i"]), ResetRows(*pool))
            om, ef = bf["om"], bf["ext_f"]
            ph = wave_inputs_kernel(t[rs], om[rs], ef[rs, 2:], self.time.dt, trig=False)[0]
            bf["ph"][rs] = ph
            if bf["trig"]:  # the kernel computes the next step's cos / sin: update those rows
                bf["cph"][rs], bf["sph"][rs] = np.cos(ph), np.sin(ph)
            bf["n_end"] = 0
            obs[rs] = observe_kernel(
                kin[0, rs], kin[1, rs], kin[2, rs], kin[3, rs], kin[4, rs], bf["present"][rs],
                HOST, TARGET, t[rs] / self.max_steps, OBS_LOW64, OBS_HIGH64, bf["consts"])
        else:
            self._restart(rs)
            obs = self._obs()
        self._needs_reset = np.zeros(self.num_envs, bool)
        return obs, reward, terminated, truncated, infos

    def _step_kernel(self, act: NDArray[np.float64]) -> tuple[
            NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """:meth:`step` through :func:`merge_env.sim.kernels.vector_step_kernel` (same values)."""
        bf = self._buf
        if not bf["trig"]:  # else the last kernel call computed them
            np.cos(bf["ph"], out=bf["cph"])
            np.sin(bf["ph"], out=bf["sph"])
        n = bf["n_end"]
        if n:
            pool, src0 = self._draw_packed(n)
            if pool is not bf["pool"]:
                bf["pool"], bf["pool_rows"], bf["pool_key"] = pool, ResetRows(*pool), _array_key(pool)
        else:
            src0 = 0  # the pool is unused: no scenario restarts
        nxt = bf["next"]
        st, dst, ep, inp, spec, ph_n = bf["args"][bf["parity"]]
        chunk = self.num_envs
        if self._threads > 1:
            chunk = -(-self.num_envs // self._threads)
        args = (VectorActions(act=act, lo=self._lo, hi=self._hi, full=bf["full"], mask=bf["mask"]),
                self._needs_reset, src0, st, ep, inp, dst, bf["pool_rows"], spec, ph_n, chunk)
        # the compiled entry for these argument types (compiled_entry: the dispatcher's typing
        # skipped); only the actions' and the pool's flags can change the types between steps
        fl = act.flags
        key = (bf["parity"], fl.writeable, fl.aligned, bf["pool_key"])
        entry = bf["entries"].get(key)
        if entry is None:
            kernel = vector_step_kernel_parallel if self._threads > 1 else vector_step_kernel
            entry = bf["entries"][key] = compiled_entry(kernel, args)
        code, row, tb, reward, event, terminated, truncated, obs, n_end = entry(*args)
        if code == 1:
            raise ValueError(f"actions: non-finite value for sub-environment {row}")
        if code == 2:
            raise ValueError(f"actions: sub-environment {row} action {act[row].tolist()} outside "
                             f"the action space [{self._lo + 1e-6}, {self._hi - 1e-6}]")
        if code == 3:
            raise ValueError("step.actions: non-finite (NaN or inf) action")
        bf["state"], bf["next"] = nxt, bf["state"]
        bf["ph"], bf["n_end"], bf["parity"] = ph_n, n_end, 1 - bf["parity"]
        self._needs_reset = terminated | truncated
        if bf["eps_words"] is None:  # the next step's innovations
            self._rng.standard_normal(out=bf["eps"])
        else:
            standard_normals(bf["eps_words"], bf["eps"])
        terms = dict(zip(REWARD_TERMS, tb))
        return obs, reward, terminated, truncated, {"event": event, "reward_terms": terms}
