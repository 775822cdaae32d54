"""The fused numba kernels agree bit for bit with the numpy reference path."""

import importlib.util
import math
import sys
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest

import merge_env.envs.parallel_env as parallel_mod
import merge_env.envs.vector_env as vector_mod
import merge_env.sim.cases as cases_mod
import merge_env.sim.kernels as kernels_mod
import merge_env.sim.simulator as sim_mod
from merge_env.envs.gym_env import RampMergeEnv
from merge_env.envs.parallel_env import OBS_HIGH64, OBS_LOW64, RampMergeParallelEnv, observe
from merge_env.envs.vector_env import RampMergeVectorEnv
from merge_env.sim import draws, scenario, seeding
from merge_env.sim.drivers import get_preset
from merge_env.sim.dynamics import collisions_of, host_target_ttc, off_road, ramp_end_reached
from merge_env.sim.packing import CONSTANT_SOURCES, pack_constants
from merge_env.sim.simulator import (
    Override,
    SimState,
    kernel_consts,
    sample_scenarios,
    sim_step,
    simulate_cases,
)
from merge_env.sim.state import HOST, TARGET, HostMode, SceneState, TargetDecision


def _load_reference():
    """The numpy oracle ``reference.py`` beside this file (tests are not a package)."""
    spec = importlib.util.spec_from_file_location("merge_sim_reference", Path(__file__).with_name("reference.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


reference = _load_reference()


_ORACLE_OUTPUTS = ("observe_kernel", "events_kernel", "roll_events_kernel", "vector_outputs_kernel")


@pytest.fixture
def numpy_path():
    """Context: inside it, every step takes the numpy oracle (:func:`reference.sim_step`, in
    every module that imported ``sim_step``), the environments' outputs (observations, events,
    rewards) the numpy oracles of the output kernels, and the vector env steps batch by batch
    (no fused step)."""

    class _Ctx:
        def __enter__(self):
            self.patched = [m for m in list(sys.modules.values())
                            if getattr(m, "sim_step", None) is sim_mod.sim_step]
            for m in self.patched:
                m.sim_step = reference.sim_step
            self.mp = pytest.MonkeyPatch()
            for mod in (parallel_mod, vector_mod, sim_mod, cases_mod):
                for name in _ORACLE_OUTPUTS:
                    if hasattr(mod, name):
                        self.mp.setattr(mod, name, getattr(reference, name))
            self.mp.setattr(RampMergeVectorEnv, "_init_buffers", lambda env: None)

        def __exit__(self, *exc):
            for m in self.patched:
                m.sim_step = _KERNEL_STEP
            self.mp.undo()

    return _Ctx()


_KERNEL_STEP = sim_mod.sim_step


def _same(a, b, path=""):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _same(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, tuple | list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.shape == b.shape and a.dtype == b.dtype, path
        assert np.array_equal(a, b, equal_nan=True), path
    else:
        assert a == b or (a != a and b != b), (path, a, b)


def _state_equal(s1, s2):
    for part in ("scene", "drivers"):
        for f in fields(getattr(s1, part)):
            _same(getattr(getattr(s1, part), f.name), getattr(getattr(s2, part), f.name), f.name)


def _cases_on_both_paths(seeds, preset, numpy_path, more_than: int = -1):
    """``simulate_cases`` on the fused kernels and on the numpy reference path: the counts equal,
    more than ``more_than`` cases, each bit for bit the same; returns the kernels' cases."""
    fast, c_fast = simulate_cases(seeds, preset)
    with numpy_path:
        ref, c_ref = simulate_cases(seeds, preset)
    assert c_fast == c_ref and len(fast) == len(ref) > more_than
    for a, b in zip(fast, ref):
        assert a.equals(b) and a.meta == b.meta
    return fast


@pytest.mark.parametrize("preset", ["i80_congested", "us101_moderate", "free_flow", "us101_moderate_aux",
                                    "us101_moderate_r10", "us101_moderate_r11",
                                    "us101_moderate_r13", "us101_moderate_r15"])
def test_simulate_cases_identical(preset, numpy_path):
    _cases_on_both_paths([3, 17, 101, 2024], preset, numpy_path)


def test_squeezing_host_identical(numpy_path):
    """A host with the squeeze / relaxation parameters away from their neutral defaults."""
    base = get_preset("i80_congested")
    preset = replace(base, host=replace(base.host, seek_headway=0.45, seek_speed_gain=0.8,
                                        relax_time=5.0),
                     target=replace(base.target, yield_headway=0.5))
    seeds = list(range(40))
    fast = _cases_on_both_paths(seeds, preset, numpy_path, more_than=20)
    plain, _ = simulate_cases(seeds, base)
    assert not all(a.equals(b) for a, b in zip(fast, plain))  # the parameters act


def test_aux_lane_free_driving_identical(numpy_path):
    """Issue 24's free auxiliary-lane driving (``sync_distance``, ``aux_speed_gain``) switched
    on: both paths still agree bit for bit, and the term acts."""
    base = get_preset("us101_moderate")
    base = replace(base, host=replace(base.host, sync_distance=0.0, aux_speed_gain=0.0))
    preset = replace(base, host=replace(base.host, sync_distance=120.0, aux_speed_gain=3.0))
    seeds = list(range(40))
    fast = _cases_on_both_paths(seeds, preset, numpy_path, more_than=30)
    plain, _ = simulate_cases(seeds, base)
    assert not all(a.equals(b) for a, b in zip(fast, plain))  # the parameters act


HOST_TERMS = [  # (name, the base's host fields, the term's field and value)
    ("drop_speed, no free aux driving", {"sync_distance": 0.0, "drop_speed": 0.0}, "drop_speed", 3.0),
    ("drop_speed, free aux driving", {"sync_distance": 100.0, "drop_speed": 0.0}, "drop_speed", 3.0),
    ("drop_reach, drop_speed off", {"drop_speed": 0.0}, "drop_reach", 6.0),
    ("drop_reach, drop_speed on", {"drop_speed": 3.0}, "drop_reach", 6.0),
    ("aux_gain_spread 1.5", {}, "aux_gain_spread", 1.5),
    ("aux_gain_spread 4", {}, "aux_gain_spread", 4.0),
    ("aux_speed_floor, spread off", {"aux_gain_spread": 0.0}, "aux_speed_floor", 0.6),
    ("aux_speed_floor, spread on", {"aux_gain_spread": 2.0}, "aux_speed_floor", 0.6),
    ("pass_gain_cut, spread off", {"aux_gain_spread": 0.0}, "pass_gain_cut", 2.0),
    ("pass_gain_cut, spread on", {"aux_gain_spread": 2.0}, "pass_gain_cut", 2.0),
    ("drop_floor, drop_speed on", {"drop_speed": 5.0}, "drop_floor", 0.5),
]
"""Issue 24's host terms on ``us101_moderate_aux``: ``drop_speed`` (dropping behind a passing
target alongside), ``drop_reach`` (a passing target farther behind than that is not dropped
behind yet), ``aux_gain_spread`` (the free auxiliary-lane speed gain spread by the host's
desired-speed draw), ``aux_speed_floor`` (free auxiliary-lane driving at least that share of
the host's desired speed), ``pass_gain_cut`` (that gain lowered while the target behind the
host passes) and ``drop_floor`` (the drop behind a passing target at least that share of the
host's desired speed), each alone or with another term."""


@pytest.mark.parametrize("base_fields, field, value", [t[1:] for t in HOST_TERMS],
                         ids=[t[0] for t in HOST_TERMS])
def test_host_terms_identical(base_fields, field, value, numpy_path):
    """Each of :data:`HOST_TERMS`: both paths agree bit for bit with it on, and the term acts
    (the host's tracks differ from the base's); the shipped candidate has every term but
    ``drop_speed`` off (0), so that it simulates as before they existed."""
    shipped = get_preset("us101_moderate_aux")
    assert (shipped.host.drop_reach, shipped.host.aux_gain_spread, shipped.host.aux_speed_floor,
            shipped.host.pass_gain_cut, shipped.aux_gain_slope(), shipped.host.drop_floor) == (0.0,) * 6
    base = replace(shipped, host=replace(shipped.host, **base_fields))
    preset = replace(base, host=replace(base.host, **{field: value}))
    if field == "aux_gain_spread":
        assert preset.aux_gain_slope() > 0.0
    seeds = list(range(40))
    fast = _cases_on_both_paths(seeds, preset, numpy_path, more_than=30)
    plain, _ = simulate_cases(seeds, base)
    assert not all(a.host.equals(b.host) for a, b in zip(fast, plain))  # the term acts


TARGET_TERMS = [  # (name, the base's target fields, the term's fields)
    ("pass_accel_gain 0", {}, {"pass_accel_gain": 0.0}),
    ("pass_accel_gain 2.5", {"pass_speed_gain": 4.0}, {"pass_accel_gain": 2.5}),
    ("pass_alongside_gain", {"pass_speed_gain": 6.0}, {"pass_alongside_gain": 4.0}),
    ("pass_alongside_gain, pass_accel_gain 0.5", {"pass_speed_gain": 6.0},
     {"pass_accel_gain": 0.5, "pass_alongside_gain": 4.0}),
]
"""Issue 24's target terms on ``us101_moderate_r13`` (round 14, target side): ``pass_accel_gain``
(a passing target's acceleration above its car following, the former constant
``PASS_ACCEL_GAIN``) and ``pass_alongside_gain`` (that much more while alongside the host), each
alone or with the other."""


@pytest.mark.parametrize("base_fields, fields", [t[1:] for t in TARGET_TERMS], ids=[t[0] for t in TARGET_TERMS])
def test_target_terms_identical(base_fields, fields, numpy_path):
    """Each of :data:`TARGET_TERMS`: both paths agree bit for bit with it on, and the term acts
    (the target's tracks differ from the base's); every shipped preset but round 15's
    candidate (which uses them) has both at their defaults (``PASS_ACCEL_GAIN``, 0), so that it
    simulates as before they existed."""
    from merge_env.sim.drivers import PRESETS
    from merge_env.sim.kernels import PASS_ACCEL_GAIN

    uses_them = {"us101_moderate_r15"}
    for name in PRESETS:
        tm = get_preset(name).target
        off = (tm.pass_accel_gain, tm.pass_alongside_gain) == (PASS_ACCEL_GAIN, 0.0)
        assert off != (name in uses_them), name
    shipped = get_preset("us101_moderate_r13")
    base = replace(shipped, target=replace(shipped.target, **base_fields))
    preset = replace(base, target=replace(base.target, **fields))
    seeds = list(range(40))
    fast = _cases_on_both_paths(seeds, preset, numpy_path, more_than=30)
    plain, _ = simulate_cases(seeds, base)
    assert not all(a.target.equals(b.target) for a, b in zip(fast, plain))  # the term acts


def test_target_terms_checked():
    """``pass_accel_gain`` and ``pass_alongside_gain`` must be finite and >= 0."""
    from merge_env.sim.drivers import TargetModel

    for name in ("pass_accel_gain", "pass_alongside_gain"):
        with pytest.raises(ValueError, match=name):
            TargetModel(**{name: -0.1})
        with pytest.raises(ValueError, match=name):
            TargetModel(**{name: float("inf")})


def test_squeezed_jam_distance_identical(numpy_path):
    """Issue 24's ``seek_jam`` (the squeezing host's jam distance shortened while it seeks and
    changes lane, relaxing after the merge): both paths agree bit for bit with it on, and the
    term acts; at its default 1 the preset simulates bit for bit as one without the field."""
    base = get_preset("i80_congested")
    assert base.host.seek_jam == 1.0
    preset = replace(base, host=replace(base.host, seek_jam=0.3))
    seeds = list(range(40))
    fast = _cases_on_both_paths(seeds, preset, numpy_path, more_than=30)
    plain, _ = simulate_cases(seeds, base)
    assert not all(a.host.equals(b.host) for a, b in zip(fast, plain))  # the parameter acts


def test_inattentive_targets_identical(numpy_path):
    """Issue 22's inattentive targets (``i80_inattentive``: ``TargetModel.inattentive_share``
    0.6 on ``i80_critical``): both paths agree bit for bit; only scenarios whose target is
    inattentive (courtesy below the share's quantile) differ from ``i80_critical``, and some do."""
    preset = get_preset("i80_inattentive")
    seeds = list(range(40))
    fast = _cases_on_both_paths(seeds, preset, numpy_path, more_than=20)
    plain, _ = simulate_cases(seeds, "i80_critical")
    thr = preset.target.inattentive_courtesy()
    differ = [not a.equals(replace(b, case_id=a.case_id)) for a, b in zip(fast, plain)]  # IDs name the preset
    inatt = [a.meta["param_courtesy"] < thr for a in fast]
    assert any(differ) and all(i for i, d in zip(inatt, differ) if d), (differ, inatt)


@pytest.mark.parametrize("preset", ["i80_congested", "us101_moderate"])
def test_abandoned_lane_changes_identical(preset, numpy_path):
    """Step by step through lane changes the host abandons (CHANGING -> SEEK): both paths."""
    sim0, params, eps = sample_scenarios(range(60), preset, n_steps=200)
    a, b = sim0, sim0
    aborts = 0
    for k in range(200):
        prev = a.drivers.host_mode
        a = sim_step(a, params, eps[:, k])
        with numpy_path:
            b = sim_step(b, params, eps[:, k])
        _state_equal(a, b)
        aborts += int(np.sum((prev == int(HostMode.CHANGING)) & (a.drivers.host_mode == int(HostMode.SEEK))))
    assert aborts >= 1


def test_sim_step_with_overrides_identical(numpy_path):
    sim0, params, eps = sample_scenarios(range(8), n_steps=80)
    B, V = sim0.scene.x.shape
    rng = np.random.default_rng(0)
    for masks in ([HOST], [HOST, TARGET], [TARGET], []):
        mask = np.zeros((B, V), bool)
        mask[:, masks] = True
        mask[0] = False  # one scenario model-driven
        a, b = sim0, sim0
        for k in range(80):
            act = np.stack([rng.uniform(-4, 3, (B, V)), rng.uniform(-1.5, 1.0, (B, V))], -1)
            ov = Override(act_mask=mask, actions=act)
            a = sim_step(a, params, eps[:, k], ov)
            with numpy_path:
                b = sim_step(b, params, eps[:, k], ov)
            _state_equal(a, b)


def test_sim_step_with_kinematic_overrides_identical(numpy_path):
    """Host placed kinematically (as branch, the closed loop and eval.rl do), with and without
    a presence override and action overrides of the target."""
    sim0, params, eps = sample_scenarios(range(6), n_steps=60)
    B, V = sim0.scene.x.shape
    for act_target, rows in ((False, slice(None)), (True, slice(1, None))):
        kmask = np.zeros((B, V), bool)
        kmask[rows, HOST] = True
        amask = np.zeros((B, V), bool)
        amask[:, TARGET] = act_target
        a = b = sim0
        for k in range(60):
            sc = a.scene
            kin = np.zeros((B, V, 5))
            kin[:, HOST] = np.stack([sc.x[:, HOST] + 0.6 + 0.01 * k, sc.y[:, HOST] - 0.03, sc.v[:, HOST],
                                     np.full(B, 0.1), np.full(B, -0.3)], -1)
            act = np.zeros((B, V, 2))
            act[:, TARGET, 0] = -0.5
            pres = np.ones((B, V), bool) if k % 2 else None
            ov = Override(act_mask=amask if act_target else None, actions=act if act_target else None,
                          kin_mask=kmask, kin=kin, present=pres)
            a = sim_step(a, params, eps[:, k], ov)
            with numpy_path:
                b = sim_step(b, params, eps[:, k], ov)
            _state_equal(a, b)


@pytest.mark.parametrize("preset", ["i80_congested", "free_flow"])
def test_searched_leaders_identical(preset, numpy_path):
    """Scenes without fixed leaders (``leader0`` None: the nearest leader searched every step, as
    in a replayed log or a one-lane road), model-driven and with the host driven from outside."""
    sim0, params, eps = sample_scenarios(range(40), preset, n_steps=220)
    params = replace(params, leader0=None)
    B, V = sim0.scene.x.shape
    rng = np.random.default_rng(5)
    for ext in (False, True):
        mask = np.zeros((B, V), bool)
        mask[1:, HOST] = ext
        a = b = sim0
        changed = 0
        for k in range(220):
            act = np.stack([rng.uniform(-4, 3, (B, V)), rng.uniform(-1.5, 1.0, (B, V))], -1)
            ov = Override(act_mask=mask, actions=act) if ext else None
            a = sim_step(a, params, eps[:, k], ov)
            with numpy_path:
                b = sim_step(b, params, eps[:, k], ov)
            _state_equal(a, b)
            changed += int(np.sum(a.drivers.host_mode == int(HostMode.MERGED)))
        assert changed > 0  # hosts do merge, so the merge-lane leader search is exercised


def test_one_main_lane_road_identical(numpy_path):
    """A road with one main lane samples scenes without fixed leaders: whole cases agree."""
    road = replace(get_preset("us101_moderate").road, main_lanes=(5,), ramp_lane=6)
    seeds = list(range(12))
    assert sample_scenarios(seeds, "us101_moderate", road=road)[1].leader0 is None
    fast, c_fast = simulate_cases(seeds, "us101_moderate", road=road)
    with numpy_path:
        ref, c_ref = simulate_cases(seeds, "us101_moderate", road=road)
    assert c_fast == c_ref and len(fast) == len(ref) > 0
    for a, b in zip(fast, ref):
        assert a.equals(b) and a.meta == b.meta


def test_searched_leaders_follow_the_nearest_vehicle_ahead():
    """A known answer of the leader search: a follower brakes behind a slow car 15 m ahead in its
    lane, not for one in the next lane, and drives freely with nobody ahead."""
    sim0, params, eps = sample_scenarios([0], n_steps=1)
    params = replace(params, leader0=None, vl_x0=np.full_like(params.vl_x0, 1e6))
    road = params.road
    V = sim0.scene.x.shape[1]
    x = np.full((1, V), -500.0) - np.arange(V) * 30.0
    y = np.full((1, V), road.lane_center(road.main_lanes[0]))
    v = np.full((1, V), 20.0)
    x[0, 2], x[0, 3], v[0, 3] = 100.0, 115.0 + 4.5, 5.0  # slot 3: 15 m ahead of slot 2, slow
    x[0, 4], y[0, 4], v[0, 4] = 300.0, road.lane_center(road.main_lanes[-1]), 20.0
    x[0, 5], y[0, 5], v[0, 5] = 305.0, road.lane_center(road.main_lanes[0]), 1.0  # other lane
    x[0, 0], y[0, 0] = -2000.0, road.lane_center(road.ramp_lane)
    scene = SceneState.create(x=x, y=y, v=v, length=4.5, width=1.8)
    nxt = sim_step(replace(sim0, scene=scene), params, eps[:, 0]).scene
    assert nxt.a[0, 2] < -1.0  # brakes for its slow leader
    assert nxt.a[0, 4] > 0.0  # free road ahead in its own lane


def test_accel_noise_identical(numpy_path):
    """Actuation noise: the step draws it from ``rng`` as dynamics.step does (same values)."""
    sim0, params, eps = sample_scenarios(range(10), n_steps=60)
    params = replace(params, dyn=replace(params.dyn, accel_noise=0.4))
    ra, rb = np.random.default_rng(9), np.random.default_rng(9)
    a = b = sim0
    for k in range(60):
        a = sim_step(a, params, eps[:, k], rng=ra)
        with numpy_path:
            b = sim_step(b, params, eps[:, k], rng=rb)
        _state_equal(a, b)
    quiet = sim0
    for k in range(60):
        quiet = sim_step(quiet, replace(params, dyn=replace(params.dyn, accel_noise=0.0)), eps[:, k])
    assert not np.array_equal(quiet.scene.x, a.scene.x)  # the noise acts
    with pytest.raises(ValueError, match="rng"):
        sim_step(sim0, params, eps[:, 0])


def test_presence_override_without_kinematics_identical(numpy_path):
    """A presence override alone sets the presence after the step (both paths)."""
    sim0, params, eps = sample_scenarios(range(6), n_steps=40)
    B, V = sim0.scene.x.shape
    a = b = sim0
    for k in range(40):
        pres = np.ones((B, V), bool)
        pres[:, 5 + k % 4] = False
        ov = Override(present=pres)
        a = sim_step(a, params, eps[:, k], ov)
        with numpy_path:
            b = sim_step(b, params, eps[:, k], ov)
        _state_equal(a, b)
        assert np.array_equal(a.scene.present, pres)


def _run_replay(case):
    rng = np.random.default_rng(2)
    out = []
    env = RampMergeParallelEnv()
    out.append(env.reset(seed=0, options={"case": case})[0])
    for _ in range(case.n_frames - 1):
        res = env.step({"host": np.array([rng.uniform(-3, 2), rng.uniform(-1.5, 0.5)]),
                        "target": np.array([rng.uniform(-2, 1)])})
        out.append(res)
        if not env.agents:
            break
    return out


def test_replay_identical(numpy_path):
    """A replayed log (no fixed leaders, kinematic and presence overrides, hand-overs)."""
    cases, _ = simulate_cases([3, 17], "us101_moderate")
    for case in cases:
        fast = _run_replay(case)
        with numpy_path:
            ref = _run_replay(case)
        _same(fast, ref)


def test_observation_and_event_kernels_identical():
    sim, params, eps = sample_scenarios(range(50), n_steps=60)
    c = kernel_consts(params)
    for k in range(60):
        sim = sim_step(sim, params, eps[:, k])
        sc = sim.scene
        frac = sc.t / 300
        for ego, other in ((HOST, TARGET), (TARGET, HOST)):
            _same(observe(sc, params.road, ego, other, frac, c),
                  reference.observe_kernel(sc.x, sc.y, sc.v, sc.a, sc.vy, sc.present, ego, other, frac,
                                           OBS_LOW64, OBS_HIGH64, c))
        col_h, col_t, offr, rend, ttc = kernels_mod.events_kernel(
            sc.x, sc.y, sc.v, sc.length, sc.width, sc.present, c)
        cm = collisions_of(sc, (HOST, TARGET))
        _same((col_h, col_t), (cm[:, 0], cm[:, 1]))
        _same(offr, off_road(sc, params.road)[:, HOST])
        _same(rend, ramp_end_reached(sc, params.road)[:, HOST])
        _same(ttc, host_target_ttc(sc))
        _same((col_h, col_t, offr, rend, ttc),
              reference.events_kernel(sc.x, sc.y, sc.v, sc.length, sc.width, sc.present, c))
        _same(kernels_mod.roll_events_kernel(sc.x, sc.y, sc.length, sc.width, sc.present, c),
              reference.roll_events_kernel(sc.x, sc.y, sc.length, sc.width, sc.present, c))


def test_dynamics_event_tests_match_the_oracle():
    """The event tests of :mod:`merge_env.sim.dynamics` (built on the kernels' scalar
    ``bodies_overlap`` / ``road_flags``) against the array-by-array oracle, on dense random
    scenes (many overlaps, bodies across the road edges and the taper, absent vehicles)."""
    from merge_env.sim.dynamics import collision_matrix

    rng = np.random.default_rng(4)
    _, params, _ = sample_scenarios([0])
    road, c = params.road, kernel_consts(params)
    B, V = 300, 9
    sc = SceneState.create(x=rng.uniform(road.ramp_end - 80, road.taper_end + 20, (B, V)),
                           y=rng.uniform(road.left_edge - 2, road.merge_edge + road.lane_width + 2, (B, V)),
                           v=rng.uniform(0, 30, (B, V)), length=rng.choice([4.0, 4.5, 12.0], (B, V)),
                           width=rng.choice([1.8, 2.0, 2.5], (B, V)), present=rng.random((B, V)) > 0.2)
    cm = collision_matrix(sc)
    _same(cm, reference.collision_matrix(sc))
    assert cm.any() and not cm.all()
    cr = reference.ConstRoad(c)
    _same(off_road(sc, road), reference.off_road(sc, cr))
    _same(ramp_end_reached(sc, road), reference.ramp_end_reached(sc, cr))
    _same(collisions_of(sc, (HOST, TARGET, 5)), reference.collisions_of(sc, (HOST, TARGET, 5)))
    assert off_road(sc, road).any() and ramp_end_reached(sc, road).any()


@pytest.mark.parametrize("off", [((draws, "AFFINE_UNIFORM"),), ((draws, "NUMBA_STREAMS"),),
                                 ((draws, "NUMBA_STREAMS"), (seeding, "FAST_SEEDING"))])
def test_batched_sampling_identical(monkeypatch, off):
    """The fast paths (the compiled streams, uniforms as scaled ``random()``, one re-seeded
    generator) against numpy's generators, ``uniform`` and ``default_rng`` per seed."""
    seeds = [0, 5, 99, 2**40 + 1]
    a = sample_scenarios(seeds, "us101_moderate", n_steps=7)
    for module, flag in off:
        monkeypatch.setattr(module, flag, False)
    b = sample_scenarios(seeds, "us101_moderate", n_steps=7)
    _state_equal(a[0], b[0])
    _same(a[2], b[2])
    for f in fields(a[1].drivers):
        _same(getattr(a[1].drivers, f.name), getattr(b[1].drivers, f.name), f.name)
    for name in ("vl_x0", "seeds", "home_center", "lane_idx", "leader0"):
        _same(getattr(a[1], name), getattr(b[1], name), name)


def _run_envs():
    rng = np.random.default_rng(1)
    out = []
    env = RampMergeEnv()
    out.append(env.reset(seed=3)[0])
    for k in range(150):
        res = env.step(np.array([rng.uniform(-3, 2), rng.uniform(-1.5, 0.5)], np.float32))
        out.append(res)
        if res[2] or res[3]:
            out.append(env.reset(seed=k)[0])
    penv = RampMergeParallelEnv()
    out.append(penv.reset(seed=4)[0])
    for k in range(150):
        out.append(penv.step({"host": np.array([rng.uniform(-3, 2), rng.uniform(-1.5, 0.5)], np.float32),
                              "target": np.array([rng.uniform(-2, 1)], np.float32)}))
        if not penv.agents:
            out.append(penv.reset(seed=k)[0])
    venv = RampMergeVectorEnv(24, max_steps=40)
    out.append(venv.reset(seed=2)[0])
    for _ in range(100):
        out.append(venv.step(np.stack([rng.uniform(-3, 2, 24), rng.uniform(-1.5, 0.5, 24)], 1)))
    return out


def test_envs_identical(numpy_path):
    fast = _run_envs()
    with numpy_path:
        ref = _run_envs()
    _same(fast, ref)


def _run_vector(pool_size, ahead=1024):
    rng = np.random.default_rng(7)
    env = RampMergeVectorEnv(12, max_steps=15)
    env._pool_size = pool_size
    env._ahead_size = ahead  # kernel path: scenarios sampled ahead per batch
    out = [env.reset(seed=5)[0]]
    snaps = []
    for k in range(70):
        act = np.stack([rng.uniform(-3, 2, 12), rng.uniform(-1.5, 0.5, 12)], 1)
        if k == 20:  # a rejected step changes nothing
            bad = act.copy()
            bad[4, 0] = 9.0
            with pytest.raises(ValueError, match="sub-environment 4"):
                env.step(bad)
        out.append(env.step(act))
        if k % 9 == 0:
            snaps.append((env.sim, env.params))
    return out, snaps


@pytest.mark.parametrize(("pool_size", "ahead"), [(256, 1024), (5, 7), (5, 2)])
def test_vector_env_kernel_path_identical(pool_size, ahead, numpy_path):
    """The fused vector-env step (env-private buffers, in-place autoreset, packed pools
    sampled ahead in batches of ``ahead``, across batch boundaries) against the numpy path:
    outputs, and the ``sim`` / ``params`` snapshots, with many autoresets."""
    fast, snaps_f = _run_vector(pool_size, ahead)
    with numpy_path:
        ref, snaps_r = _run_vector(pool_size)
    _same(fast, ref)
    for (sa, pa), (sb, pb) in zip(snaps_f, snaps_r):
        _state_equal(sa, sb)
        for f in fields(pa.drivers):
            _same(getattr(pa.drivers, f.name), getattr(pb.drivers, f.name), f.name)
        for name in ("vl_x0", "seeds", "home_center", "lane_idx", "leader0", "wave_omega", "cos_phase0",
                     "idm_scale"):
            _same(getattr(pa, name), getattr(pb, name), name)


def test_vector_env_threads_identical(monkeypatch):
    """The threaded vector-env kernel (blocks of rows) gives the serial kernel's values."""

    def run():
        env = RampMergeVectorEnv(300, max_steps=12)
        rng = np.random.default_rng(3)
        out = [env.reset(seed=1)[0]]
        for _ in range(30):
            out.append(env.step(np.stack([rng.uniform(-3, 2, 300), rng.uniform(-1.5, 0.5, 300)], 1)))
        return out, env._threads

    serial, n1 = run()
    monkeypatch.setenv("MERGEBENCH_VECTOR_THREADS", "2")
    threaded, n2 = run()
    assert n1 == 1 and n2 == min(2, __import__("numba").get_num_threads())
    _same(serial, threaded)


def test_vector_env_numpy_trig_fallback_identical(monkeypatch):
    """Where libm's cos / sin would differ from numpy's, the env takes numpy's: same values."""
    import merge_env.sim.kernels as kernels

    fast, _ = _run_vector(256)
    monkeypatch.setattr(kernels, "_TRIG_OK", [False])
    ref, _ = _run_vector(256)
    _same(fast, ref)


def test_libm_trig_check_detects_a_one_ulp_difference(monkeypatch):
    """The trig check compares the kernels' trig values with numpy's bit for bit: a kernel trig
    equal to numpy's is accepted, one whose cosine is one ulp off at a single phase is not."""
    import merge_env.sim.kernels as kernels

    def numpy_trig(v):
        return np.cos(v), np.sin(v)

    def one_ulp_off(v):
        c, s = np.cos(v), np.sin(v)
        c[7] = np.nextafter(c[7], np.inf)
        return c, s

    for trig, expected in ((numpy_trig, True), (one_ulp_off, False)):
        monkeypatch.setattr(kernels, "_libm_trig", trig)
        monkeypatch.setattr(kernels, "_TRIG_OK", [])
        assert kernels.libm_trig_is_numpy() is expected


def test_constant_indices_derive_from_the_declared_names() -> None:
    """The kernels' index of every packed constant (``kernels.KC``) is built from
    ``CONSTANTS`` (no list of indices kept by hand remains), and reading a packed array by it
    gives each constant's declared source value for the name."""
    import merge_env.sim.kernels as kernels

    assert kernels.KC._fields == kernels.CONSTANTS
    assert [getattr(kernels.KC, n) for n in kernels.CONSTANTS] == list(range(kernels.N_CONST))
    assert not [n for n in vars(kernels) if n.startswith("K_")]
    for preset in ("i80_congested", "free_flow"):
        _, params, _ = sample_scenarios([5], preset)
        c = pack_constants(params)
        for name, source in CONSTANT_SOURCES.items():
            assert c[getattr(kernels.KC, name)] == np.float64(source(params)), (preset, name)
    assert c[kernels.KC.ramp_end] == params.road.ramp_end and c[kernels.KC.ddt] == params.dyn.dt


def test_kernel_interface_lists_cover_every_field() -> None:
    """Every sampled driver parameter and driver-state field travels through a declared list
    (so adding one to a list is all the packing / unpacking needs)."""
    import merge_env.sim.kernels as kernels
    from merge_env.envs.vector_env import EXTRA_DRIVER_FIELDS
    from merge_env.sim.drivers import DriverParams
    from merge_env.sim.state import DriverState

    listed = set(kernels.VEHICLE_PARAMS + kernels.SCENARIO_PARAMS + kernels.LANE_PARAMS + EXTRA_DRIVER_FIELDS)
    assert {f.name for f in fields(DriverParams)} - {"delta"} <= listed
    state = set(kernels.STATE_FLOAT + kernels.STATE_INT + kernels.STATE_SMALL) | {"forced"}
    assert state == {f.name for f in fields(DriverState)}
    _, params, _ = sample_scenarios([3, 4], "us101_moderate")
    c = pack_constants(params)
    assert c.shape == (kernels.N_CONST,) and np.isfinite(c).all()
    assert tuple(CONSTANT_SOURCES) == kernels.CONSTANTS
    assert (c[kernels.KC.intrude], c[kernels.KC.coop], c[kernels.KC.sig_v], c[kernels.KC.sig_t]) == (
        scenario.INTRUDE, scenario.COOP_DECEL, scenario.SIGNAL_SPEED, scenario.SIGNAL_TIME) == (0.3, 1.5, 0.5, 1.5)
    assert c[kernels.KC.gore] == params.road.gore and c[kernels.KC.bias] == params.preset.target.bias
    assert c[kernels.KC.seek_head] == params.preset.host.seek_headway
    assert c[kernels.KC.horizon] == params.time.horizon_steps and c[kernels.KC.dt] == params.time.dt
    lo, hi = kernels.floor_bounds(params.road.lane_width, params.road.merge_lane - 1)
    assert (c[kernels.KC.merge_y_lo], c[kernels.KC.merge_y_hi]) == (lo, hi)
    pf, pb, pi, pl, _, _, _ = sim_mod.kernel_args(params)
    back = sim_mod.params_from_blocks(params, pf, pb, pl, pi)
    for k, name in enumerate(kernels.VEHICLE_PARAMS):
        src = back.drivers if hasattr(back.drivers, name) else back
        np.testing.assert_array_equal(getattr(src, name), pf[k])
    for k, name in enumerate(kernels.SCENARIO_PARAMS):
        np.testing.assert_array_equal(getattr(back.drivers, name), pb[k])
    np.testing.assert_array_equal(back.cos_phase0, params.cos_phase0)


@pytest.mark.parametrize("w", [3.7, 3.5, 0.1, 3.0, 1e-3])
@pytest.mark.parametrize("k", [-2, 0, 1, 5, 6])
def test_floor_bounds_match_floor_division(w, k) -> None:
    """``lo <= y < hi`` (the kernels' lane test) is ``floor(y / w) == k`` for every double
    near both bounds (ulp by ulp), far from them, and for inf / NaN."""
    import merge_env.sim.kernels as kernels

    lo, hi = kernels.floor_bounds(w, k)
    ys = [math.nan, math.inf, -math.inf, 0.0, -0.0]
    for edge in (lo, hi, k * w, (k + 1) * w):
        y = edge
        for _ in range(6):
            y = math.nextafter(y, -math.inf)
        for _ in range(13):
            ys.append(y)
            y = math.nextafter(y, math.inf)
    ys += list(np.random.default_rng(1).uniform((k - 3) * w, (k + 4) * w, 2000))
    for y in ys:
        want = math.isfinite(y) and math.floor(y / w) == k
        assert (lo <= y < hi) == want, (w, k, y)
    assert lo / w >= k > math.nextafter(lo, -math.inf) / w
    with pytest.raises(ValueError, match="floor_bounds"):
        kernels.floor_bounds(0.0, 1)


def _first4_insertion(keys):
    """Slots (from 3) of the 4 first of a stable insertion sort of ``keys`` (the kernels'
    documented order; NaN keys stop later keys from passing them)."""
    lst = []
    for j, key in enumerate(keys):
        pos = len(lst)
        while pos > 0 and lst[pos - 1][0] > key:
            pos -= 1
        lst.insert(pos, (key, j + 3))
    return [s for _, s in lst[:4]]


def test_observation_neighbours_ties_absent_and_nan():
    """The 4 nearest others in the observation: ties in ``|dx|`` keep slot order (as numpy's
    stable argsort), absent vehicles come last; with a NaN position the kernel keeps the
    insertion-sort order it documents."""
    rng = np.random.default_rng(11)
    B, V = 400, 13
    xe = rng.uniform(-50, 50, B)
    d = rng.choice([0.0, 2.5, 5.0, 7.5, 10.0], (B, V))  # many equal |dx|, both signs
    x = xe[:, None] + d * rng.choice([-1.0, 1.0], (B, V))
    x[:, 0] = xe
    pres = rng.random((B, V)) > 0.3
    pres[:, 0] = True
    sc = SceneState.create(x=x, y=rng.uniform(-4, 8, (B, V)), v=rng.uniform(0, 20, (B, V)),
                           length=4.5, width=1.8, present=pres)
    _, params, _ = sample_scenarios([0])
    c = kernel_consts(params)
    frac = np.zeros(B)
    _same(observe(sc, params.road, HOST, TARGET, frac, c),
          reference.observe_kernel(sc.x, sc.y, sc.v, sc.a, sc.vy, pres, HOST, TARGET, frac, OBS_LOW64,
                                   OBS_HIGH64, c))
    # NaN positions (not reachable by a step, which rejects non-finite actions): the kernel's order
    xn = x.copy()
    xn[rng.random((B, V)) < 0.15] = np.nan
    xn[:, 0] = xe
    obs = kernels_mod.observe_kernel(
        xn, sc.y, sc.v, sc.a, sc.vy, pres, HOST, TARGET, frac, OBS_LOW64, OBS_HIGH64, c)
    for b in range(B):
        keys = [abs(xn[b, s] - xe[b]) if pres[b, s] else math.inf for s in range(3, V)]
        want = [1.0 if pres[b, s] else 0.0 for s in _first4_insertion(keys)]
        assert obs[b, 18:31:4].tolist() == want, b
        dy = [np.float32(np.clip((sc.y[b, s] - sc.y[b, 0]) * pres[b, s], OBS_LOW64[16 + 4 * j],
                                 OBS_HIGH64[16 + 4 * j])) for j, s in enumerate(_first4_insertion(keys))]
        assert obs[b, 16:31:4].tolist() == dy, b


# ---------------------------------------------------------------- phase by phase
def _kernel_blocks(sim, params, eps, ov=None):
    """The kernels' argument blocks of a state (as :func:`merge_env.sim.simulator.sim_step`
    packs them)."""
    pf, pb, pi, pl, om, lanes, c = sim_mod.kernel_args(params)
    dflt, dint, dsm = sim_mod.state_blocks(sim.drivers)
    sc = sim.scene
    st = kernels_mod.KernelState(sc.t, np.stack([sc.x, sc.y, sc.v, sc.a, sc.vy]), dflt, dint, dsm,
                                 np.asarray(sim.drivers.forced, np.bool_))
    ep = kernels_mod.KernelEpisode(sc.length, sc.width, sc.present, pf, pb, pi, lanes, pl, om)
    ph = params.wave_omega * (sc.t * params.time.dt)[:, None] + params.drivers.wave_phase
    inp = kernels_mod.KernelInputs(np.cos(ph), np.sin(ph), np.ascontiguousarray(eps[:, 0]))
    if ov is None:
        mask, act, use = np.zeros((1, 1), bool), np.zeros((1, 1, 2)), False
    else:
        mask, act, use = ov.act_mask, ov.actions, True
    kov = kernels_mod.KernelOverrides(act_mask=mask, act=act, use_act=use, kin_mask=np.zeros((1, 1), bool),
                                      kin=np.zeros((1, 1, 5)), use_kin=False, noise_a=np.zeros((1, 1)),
                                      use_noise=False, host_external=False)
    return st, ep, inp, kov, c


def _values(got, want, name):
    """Equal values (NaN equal to NaN), the kernel's dtypes being wider than the oracle's
    (int64 decisions and phases)."""
    for k, (g, w) in enumerate(zip(got, want, strict=True)):
        assert np.array_equal(np.asarray(g, np.float64), np.asarray(w, np.float64), equal_nan=True), (name, k)


def _compare_phases(sim, params, eps, ov, seen):
    """Every phase of the kernel's step against the oracle's phase of the same name, each on
    the oracle's inputs (the previous phases' outputs), on the whole batch; counts in ``seen``
    which branches the rows took."""
    K = kernels_mod
    st, ep, inp, kov, c = _kernel_blocks(sim, params, eps, ov)
    sc, ds = sim.scene, sim.drivers
    B, V = sc.x.shape
    L = len(params.road.main_lanes)
    rows = (0, B, np.zeros(0, bool))
    i64 = np.int64
    d = params.drivers
    vl, fol, acc_k, tgt_k, nb_k, ga_k, lc_k, _ = K.phase_buffers(B, V, L)
    # the oracle, phase by phase
    vlx_all, vlv_all = reference.virtual_leaders(sim, params)
    gap, v_lead = reference.leaders(sim, params, vlx_all, vlv_all)
    dv = sc.v - v_lead
    acc = reference.idm_accel(sc.v, gap, dv, d.v0, d.T, d.a, d.b, d.s0, d.delta)
    dec, n_ch, noise, acc_t, since = reference.target_decision(sim, params, eps, acc, gap, dv)
    ps = np.where(dec == int(TargetDecision.PASS), ds.pass_steps + 1, 0)
    tgt = (dec.astype(i64), n_ch.astype(i64), noise, acc_t, since, ps.astype(i64))
    nb = reference.merge_lane_neighbours(sim, params)
    ga = reference.gap_acceptance(sim, params, nb, dec, since, ps)
    lc = reference.lane_change(sim, params, ga[1], ga[2], ga[3])
    acc_c, vy_c = reference.cooperation(sim, params, ga[4], ga[5], acc)
    actions = np.stack([acc_c, vy_c], -1)
    actions[:, TARGET, 0], actions[:, HOST, 0], actions[:, HOST, 1] = acc_t, ga[0], lc[4]
    scene_n = reference.integrate(sim, actions, params, ov, None)
    drivers = replace(ds, host_mode=lc[3].astype(np.int8), lc_t0=lc[0], lc_y0=lc[1], lc_dur=lc[2],
                      forced=ga[3], decision=dec, n_changes=n_ch, noise=noise, pass_steps=ps)
    booked = reference.bookkeeping(sim, scene_n, drivers, params, None if ov is None else ov.act_mask[:, HOST])
    # the kernel's phases on the same inputs
    K.virtual_leaders_rows(*rows, st, ep, inp, c, vl)
    _values(vl, (vlx_all, vlv_all), "virtual_leaders")
    K.leaders_rows(*rows, st, ep, c, (vlx_all, vlv_all), fol)
    _values((fol[0][:, 1:], fol[1][:, 1:]), (gap[:, 1:], dv[:, 1:]), "leaders")
    K.car_following_rows(*rows, st, ep, c, (gap, dv), acc_k)
    _values((acc_k[:, 1:],), (acc[:, 1:],), "car_following")
    K.target_decision_rows(*rows, st, ep, inp, c, (gap, dv), acc, tgt_k)
    _values(tgt_k, tgt, "target_decision")
    K.merge_lane_neighbours_rows(*rows, st, ep, c, nb_k)
    _values(nb_k, nb, "merge_lane_neighbours")
    K.gap_acceptance_rows(*rows, st, ep, kov, c, tgt, nb, ga_k)
    _values(ga_k, ga, "gap_acceptance")
    K.lane_change_rows(*rows, st, ep, kov, c, ga, lc_k)
    _values(lc_k, lc, "lane_change")
    cmd = (acc.copy(), np.empty((B, V)))
    K.cooperation_rows(*rows, st, ep, c, tgt, ga, lc, cmd)
    _values(cmd, (actions[..., 0], actions[..., 1]), "cooperation")
    out = K.KernelState(np.empty(B, i64), np.empty((5, B, V)), np.empty((4, B)), np.empty((5, B), i64),
                        np.empty((2, B), np.int8), np.empty(B, bool))
    assert not K.integrate_rows(*rows, st, ep, kov, c, (actions[..., 0].copy(), actions[..., 1].copy()), out)
    _values(tuple(out.kin), (scene_n.x, scene_n.y, scene_n.v, scene_n.a, scene_n.vy), "integrate")
    K.bookkeeping_rows(*rows, st, ep, kov, c, tgt, ga, lc, out)
    _same(out.t, scene_n.t, "bookkeeping.t")
    _state_equal(SimState(scene_n, sim_mod.drivers_from_blocks(out.dflt, out.dint, out.dsmall, out.forced)),
                 SimState(scene_n, booked))
    seen["accept"] += int(ga[1].sum())
    seen["abort"] += int(ga[2].sum())
    seen["yield"] += int((dec == int(TargetDecision.YIELD)).sum())
    seen["pass"] += int((dec == int(TargetDecision.PASS)).sum())
    seen["coop"] += int((acc_c[:, 2:] != acc[:, 2:]).any(axis=1).sum())


@pytest.mark.parametrize(("preset", "search", "policy"), [("i80_congested", False, False),
                                                            ("us101_moderate", True, False),
                                                            ("i80_inattentive", False, False),
                                                            ("i80_congested", False, True),
                                                            ("i80_congested_jam", False, False),
                                                            ("us101_spread", False, False),
                                                            ("us101_floor", False, False)])
def test_phases_identical(preset, search, policy):
    """Each phase of the kernel's step (``*_rows`` in :mod:`merge_env.sim.kernels`) equals the
    oracle's phase of the same name bit for bit on the same inputs, on states along sampled
    runs (fixed and searched leaders; a policy-driven host with action overrides), and the
    rows take the branches that matter (accepted and abandoned lane changes, yields, passes,
    cooperative lags)."""
    if preset == "i80_congested_jam":  # issue 24's seek_jam on
        base = get_preset("i80_congested")
        preset = replace(base, host=replace(base.host, seek_jam=0.3))
    if preset == "us101_spread":  # issue 24's aux_gain_spread on (free aux-lane driving on)
        base = get_preset("us101_moderate_aux")
        preset = replace(base, host=replace(base.host, aux_gain_spread=3.0))
    if preset == "us101_floor":  # issue 24's aux_speed_floor on, with the spread
        base = get_preset("us101_moderate_aux")
        preset = replace(base, host=replace(base.host, aux_gain_spread=2.0, aux_speed_floor=0.6,
                                            pass_gain_cut=2.0))
    sim, params, eps = sample_scenarios(range(40), preset, n_steps=200)
    if search:
        params = replace(params, leader0=None)
    B, V = sim.scene.x.shape
    rng = np.random.default_rng(8)
    seen = dict.fromkeys(("accept", "abort", "yield", "pass", "coop"), 0)
    for k in range(200):
        ov = None
        if policy:
            mask = np.zeros((B, V), bool)
            mask[::2, HOST] = True
            ov = Override(act_mask=mask, actions=np.stack([rng.uniform(-3, 2, (B, V)),
                                                           rng.uniform(-1.0, 0.5, (B, V))], -1))
        if k % 4 == 0:
            _compare_phases(sim, params, eps[:, k], ov, seen)
        sim = sim_step(sim, params, eps[:, k], ov)
    assert seen["accept"] > 0 and seen["yield"] > 0 and seen["pass"] > 0 and seen["coop"] > 0, seen
