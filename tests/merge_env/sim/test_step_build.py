"""The per-call shortcuts of :func:`merge_env.sim.step.sim_step`: states built without the frozen
dataclasses' ``__init__`` and the wave inputs from one kernel call give what the plain
constructors and numpy give."""

from dataclasses import fields

import numpy as np
import pytest

import merge_env.sim.kernels as kernels
from merge_env.sim.packing import (
    drivers_from_blocks,
    frozen_from_fields,
    packed_drivers,
    packed_kinematics,
    scene_from_kernel,
    state_blocks,
)
from merge_env.sim.sampling import sample_scenarios
from merge_env.sim.scenario import N_NOISE, SimState
from merge_env.sim.state import PACKED_KEY, DriverState, SceneState
from merge_env.sim.step import sim_step


def _batch(n=5, preset="i80_congested"):
    sim, params, _ = sample_scenarios(list(range(n)), preset, n_steps=20)
    eps = np.random.default_rng(3).standard_normal((n, N_NOISE))
    return sim, params, eps


def test_frozen_from_fields_is_the_constructors_object():
    sim, _, _ = _batch()
    ds = sim.drivers
    vals = {f.name: getattr(ds, f.name) for f in fields(DriverState)}
    fast, plain = frozen_from_fields(DriverState, vals), DriverState(**vals)
    assert type(fast) is DriverState and list(vars(fast)) == list(vars(plain))
    assert all(vars(fast)[k] is vars(plain)[k] for k in vars(plain))
    with pytest.raises(AttributeError):  # still frozen
        fast.noise = ds.noise


def test_drivers_from_blocks_rows_in_field_order():
    sim, _, _ = _batch()
    ds = sim.drivers
    dflt, dint, dsm = state_blocks(ds)
    out = drivers_from_blocks(dflt, dint, dsm, ds.forced)
    assert list(vars(out)) == [f.name for f in fields(DriverState)]
    for f in fields(DriverState):
        np.testing.assert_array_equal(getattr(out, f.name), getattr(ds, f.name))
    assert packed_drivers(out) is None
    att = drivers_from_blocks(dflt, dint, dsm, ds.forced, attach=True)
    assert packed_drivers(att) == (dflt, dint, dsm) and list(vars(att))[-1] == PACKED_KEY
    assert np.shares_memory(att.lc_y0, dflt) and att.forced is ds.forced


def test_scene_from_kernel_rows_read_only_block_writable():
    sim, _, _ = _batch()
    sc = sim.scene
    kin = np.stack([sc.x, sc.y, sc.v, sc.a, sc.vy])
    t = sc.t.copy()
    out = scene_from_kernel(t, kin, sc.length, sc.width, sc.present)
    assert list(vars(out)) == [f.name for f in fields(SceneState)] + [PACKED_KEY]
    for k, name in enumerate(kernels.KIN_FIELDS):
        arr = getattr(out, name)
        np.testing.assert_array_equal(arr, kin[k])
        assert np.shares_memory(arr, kin[k]) and not arr.flags.writeable
    assert out.t is t and not t.flags.writeable
    assert packed_kinematics(out) is kin and kin.flags.writeable
    out.validate()


def test_wave_inputs_kernel_is_numpys_phase():
    _, params, _ = _batch(7)
    t = np.arange(7, dtype=np.int64) * 13
    om = np.asarray(params.wave_omega, np.float64).reshape(-1)
    ph0 = params.drivers.wave_phase
    ref = params.wave_omega * (t * params.time.dt)[:, None] + ph0  # sim_step's numpy phase
    ph, c, s = kernels.wave_inputs_kernel(t, om, ph0, params.time.dt, True)
    np.testing.assert_array_equal(ph, ref)
    if kernels.libm_trig_is_numpy():
        np.testing.assert_array_equal(c, np.cos(ref))
        np.testing.assert_array_equal(s, np.sin(ref))
    ph2, c2, s2 = kernels.wave_inputs_kernel(t, om, ph0, params.time.dt, False)
    np.testing.assert_array_equal(ph2, ref)
    assert c2.shape == (0, ph0.shape[1]) and s2.shape == (0, ph0.shape[1])


def _roll(sim, params, eps, n=25):
    out = []
    for _ in range(n):
        sim = sim_step(sim, params, eps)
        out.append(sim)
    return out


def test_sim_step_numpy_trig_fallback_identical(monkeypatch):
    """With libm's cos / sin taken as different from numpy's, sim_step uses numpy's: the same
    states (where they are equal, as on the development machine)."""
    sim, params, eps = _batch(6)
    fast = _roll(sim, params, eps)
    monkeypatch.setattr(kernels, "_TRIG_OK", [False])
    ref = _roll(sim, params, eps)
    for a, b in zip(fast, ref):
        for f in fields(SceneState):
            np.testing.assert_array_equal(getattr(a.scene, f.name), getattr(b.scene, f.name))
        for f in fields(DriverState):
            np.testing.assert_array_equal(getattr(a.drivers, f.name), getattr(b.drivers, f.name))
    assert isinstance(fast[-1], SimState) and list(vars(fast[-1])) == ["scene", "drivers"]
